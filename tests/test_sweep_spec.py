"""The sweep file: expansion of axes, zipped groups and point lists, and its errors (no simulation)."""

import pytest

from octoarm.io.config import ConfigError, packaged_config, parse_config
from octoarm.sweeps.spec import load_sweep, parse_sweep, point_key

TINY = {"arm.n_segments": 3, "simulation.duration_s": 0.05, "simulation.output_dt_s": 0.01}


def sweep(**tables):
    data = {"base": {"config": "reaching", "run": "simulate", "set": dict(TINY)}}
    data.update(tables)
    return parse_sweep(data)


def test_product_of_axes_in_c_order_each_point_fully_resolved():
    s = sweep(axes={"activation.travel_time_s": [0.5, 1.0, 2.0], "arm.width_tip_m": [0.001, 0.002]})
    assert s.is_product and s.shape == (3, 2) and len(s.points) == 6
    assert [(p.config.activation.travel_time_s, p.config.arm.width_tip_m) for p in s.points] == [
        (0.5, 0.001), (0.5, 0.002), (1.0, 0.001), (1.0, 0.002), (2.0, 0.001), (2.0, 0.002)]
    # everything else is the packaged reaching configuration with the base overrides
    expected = parse_config(packaged_config("reaching"), profile=None).replace(
        {**TINY, "activation.travel_time_s": 2.0, "arm.width_tip_m": 0.002})
    assert s.points[-1].config == expected
    assert len({p.key for p in s.points}) == 6


def test_zip_group_is_one_dimension_with_its_keys_together():
    s = sweep(axes={"activation.travel_time_s": [0.5, 1.0]},
              zip=[{"arm.width_base_m": [0.015, 0.02, 0.03], "arm.width_tip_m": [0.001, 0.002, 0.004]}])
    assert s.shape == (2, 3)
    assert [d.name for d in s.dimensions] == ["activation.travel_time_s", "arm.width_base_m"]
    pairs = {(p.config.arm.width_base_m, p.config.arm.width_tip_m) for p in s.points}
    assert pairs == {(0.015, 0.001), (0.02, 0.002), (0.03, 0.004)}


def test_point_list_and_nested_tables():
    s = sweep(points=[{"activation": {"travel_time_s": 0.5}}, {"arm.width_tip_m": 0.002}])
    assert not s.is_product and s.shape == (2,)
    assert s.points[0].config.activation.travel_time_s == 0.5
    assert s.points[1].config.arm.width_tip_m == 0.002
    assert s.swept_keys == ("activation.travel_time_s", "arm.width_tip_m")


def test_study_base_starts_from_its_packaged_configuration_and_profile():
    s = parse_sweep({"base": {"run": "reaching", "profile": "quick", "set": TINY},
                     "axes": {"probe.force_n": [0.01, 0.02]}})
    assert s.run == "reaching"
    assert s.points[0].config.study.reaching.probe_dt_s == 0.3  # [profile.quick]
    assert s.points[0].config.simulation.rtol == 1e-4
    assert s.points[1].config.probe.force_n == 0.02
    # the key depends on what runs, not only on the configuration
    assert point_key("reaching", s.points[0].config) != point_key("simulate", s.points[0].config)


def test_bad_value_names_point_key_and_value():
    with pytest.raises(ConfigError) as err:
        sweep(axes={"activation.travel_time_s": [0.5, -1.0]})
    text = str(err.value)
    assert "point 1" in text and "activation.travel_time_s = -1.0" in text
    assert "greater than 0" in text


def test_unknown_key_is_one_error_naming_it():
    with pytest.raises(ConfigError, match=r"point 0 \(arm.widht_tip_m = 0.001\).*arm.widht_tip_m"):
        sweep(axes={"arm.widht_tip_m": [0.001]})


def test_bad_combination_is_caught_before_running():
    # a square arm has no widths: the combination is invalid although each value is fine
    with pytest.raises(ConfigError, match=r"point 1 \(arm.shape = 'square'\)"):
        sweep(axes={"arm.shape": ["tapered", "square"]})


@pytest.mark.parametrize("tables, match", [
    ({}, "varies nothing"),
    ({"axes": {"arm.n_segments": []}}, "non-empty list"),
    ({"axes": {"arm.n_segments": 3}}, "non-empty list"),
    ({"zip": [{"arm.width_base_m": [0.01, 0.02], "arm.width_tip_m": [0.001]}]}, "differ in length"),
    ({"axes": {"arm.width_tip_m": [0.001]}, "zip": [{"arm.width_tip_m": [0.002]}]}, "swept twice"),
    ({"axes": {"arm.width_tip_m": [0.001]}, "points": [{"arm.width_tip_m": 0.002}]}, "not both"),
    ({"axes": {"arm.width_tip_m": [0.001, 0.001]}}, "same configuration"),
    ({"axes": {"arm.width_tip_m": [0.001]}, "summary": {"reduce": "sum"}}, "summary.reduce"),
    ({"axes": {"arm.width_tip_m": [0.001]}, "sumary": {}}, "unknown table"),
])
def test_malformed_sweep_files(tables, match):
    with pytest.raises(ConfigError, match=match):
        sweep(**tables)


def test_bad_base():
    with pytest.raises(ConfigError, match="base.run = 'reach'"):
        parse_sweep({"base": {"run": "reach"}, "axes": {"probe.force_n": [0.01]}})
    with pytest.raises(ConfigError, match="base.config: required"):
        parse_sweep({"base": {"run": "simulate"}, "axes": {"probe.force_n": [0.01]}})
    with pytest.raises(ConfigError, match="base.profile"):
        parse_sweep({"base": {"run": "reaching", "profile": "slow"},
                     "axes": {"probe.force_n": [0.01]}})


def test_load_sweep_reads_relative_config_and_names_the_file(tmp_path):
    (tmp_path / "arm.toml").write_text("[arm]\nn_segments = 3\n")
    (tmp_path / "s.toml").write_text('[base]\nconfig = "arm.toml"\n'
                                     '[axes]\n"activation.travel_time_s" = [0.5, 1.0]\n')
    s = load_sweep(tmp_path / "s.toml")
    assert [p.config.arm.n_segments for p in s.points] == [3, 3]
    (tmp_path / "bad.toml").write_text('[base]\nconfig = "arm.toml"\n'
                                       '[axes]\n"activation.travel_time_s" = [0.0]\n')
    with pytest.raises(ConfigError, match=r"bad.toml: point 0"):
        load_sweep(tmp_path / "bad.toml")
