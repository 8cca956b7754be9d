"""Ensembles of a study: members perturbed at a stated level, rows as medians with 5-95 % ranges.

The arithmetic (median and percentiles of a known set, the verdict over
members) is checked by hand; the reach of tests/test_sweep_batch.py (3
segments, 0.05 s, three probe times: its batched kernels are shared) checks
that members are the single perturbed runs to rounding, that a perturbation
of 0 collapses every range onto the single unperturbed run's value, and that
this short reach from a bent rest (not chaotic) spreads its members at the
level of their perturbation.
"""

import json

import numpy as np
import pytest
import xarray as xr

from octoarm.cli import main
from octoarm.experiments.common import Comparison, run_study
from octoarm.experiments.ensemble import (
    ensemble_comparison,
    ensemble_comparisons,
    member_folder,
    member_overrides,
    run_ensemble,
    spread,
)
from octoarm.experiments.registry import get_study
from octoarm.io.config import (
    PERTURBED_PARAMETERS,
    build_params,
    build_run,
    merge,
    nest,
    packaged_config,
    parse_config,
    perturbed_parameters,
)
from octoarm.io.netcdf import config_to_toml

from tiny import TINY_SWEEP as TINY
from tiny import TINY_SWEEP_REACH as REACH

LEVEL = 1e-9
CONFIG = nest(REACH)


def _row(value, agrees, explanation=""):
    return Comparison("Fig. 3", "a share (1)", "> 0.5", f"{value:.3g}", value, agrees, explanation)


def test_spread_of_a_known_set():
    # 1..21: the median is 11; linear interpolation puts the p-th percentile at 1 + p/100 * 20
    median, low, high = spread(np.arange(1.0, 22.0))
    assert (median, low, high) == (11.0, 2.0, 20.0)
    # an even count: the median is the mean of the middle two; 4 values, 5 % at index 0.15
    median, low, high = spread([0.0, 1.0, 3.0, 10.0])
    assert median == 2.0
    assert low == pytest.approx(0.15) and high == pytest.approx(10.0 - 0.15 * 7.0)
    median, low, high = spread([0.7])
    assert median == low == high == 0.7


def test_a_verdict_only_where_every_member_agrees():
    threshold = 0.5  # the row's claim: the value exceeds 0.5
    straddling = [0.40, 0.45, 0.52, 0.60]
    row = ensemble_comparison([_row(v, v > threshold) for v in straddling])
    assert row.undecided and row.agrees is None and row.members == 4
    assert row.low < threshold < row.high
    assert row.value == pytest.approx(0.485) and "2 of 4 members agree" in row.explanation
    above = ensemble_comparison([_row(v, v > threshold) for v in (0.51, 0.6, 0.9)])
    assert above.agrees is True and not above.undecided and above.explanation == ""
    below = ensemble_comparison([_row(v, v > threshold, "too early") for v in (0.1, 0.2)])
    assert below.agrees is False and not below.undecided and below.explanation == "too early"
    untested = ensemble_comparison([_row(v, None) for v in (0.1, 0.2)])
    assert untested.agrees is None and not untested.undecided
    # a member without a verdict (no value) keeps the others' verdict from standing
    partly = ensemble_comparison([_row(0.6, True), Comparison("Fig. 3", "a share (1)", "> 0.5",
                                                              "n/a", None, None)])
    assert partly.undecided and partly.value == 0.6


def test_rows_are_matched_by_figure_and_quantity():
    a = [_row(0.6, True), Comparison("Fig. 2", "angle (deg)", "30", "31 deg", 31.0, True)]
    b = [Comparison("Fig. 2", "angle (deg)", "30", "45 deg", 45.0, False), _row(0.7, True)]
    rows = ensemble_comparisons([a, b])
    assert [r.quantity for r in rows] == ["a share (1)", "angle (deg)"]
    assert rows[1].value == 38.0 and rows[1].undecided
    assert rows[1].octoarm.startswith("38 deg (5-95 %: 31.7 to 44.3; 2 members)")


def test_a_single_run_row_keeps_its_fields():
    # N = 1: the summary JSON's rows have exactly the keys they had before ensembles
    assert set(_row(0.6, True).to_dict()) == {"figure", "quantity", "paper", "octoarm", "value",
                                              "agrees", "explanation"}
    assert {"low", "high", "members", "undecided"} <= set(
        ensemble_comparison([_row(0.6, True), _row(0.7, True)]).to_dict())


def test_the_perturbation_moves_every_node_but_the_base_by_its_level():
    cfg = parse_config(merge(packaged_config("reaching"), nest(REACH)))
    _, plain, _, _ = build_run(cfg)
    _, moved, _, _ = build_run(cfg.replace(member_overrides(2, 1e-6)))
    _, again, _, _ = build_run(cfg.replace(member_overrides(2, 1e-6)))
    d = np.asarray(moved.positions) - np.asarray(plain.positions)
    assert np.all(d[0] == 0.0)  # the clamped base boundary stays
    assert 0.5e-6 < np.std(d[1:]) / 0.036 < 2e-6  # 12 standard normals times 1e-6 L
    np.testing.assert_array_equal(np.asarray(again.positions), np.asarray(moved.positions))
    np.testing.assert_array_equal(np.asarray(moved.velocities), np.asarray(plain.velocities))


def test_the_parameter_perturbation_changes_each_constant_by_its_level():
    cfg = parse_config(merge(packaged_config("reaching"), nest(REACH)))
    level = 1e-6
    moved = cfg.replace(member_overrides(2, 0.0, parameters=level))
    arm, muscle = perturbed_parameters(moved)
    assert perturbed_parameters(cfg) == (cfg.arm, cfg.muscle)  # nothing without it
    assert perturbed_parameters(moved) == (arm, muscle)  # the same seed, the same draw
    ratios = []
    for name, old, new in (("arm", cfg.arm, arm), ("muscle", cfg.muscle, muscle)):
        for key in type(old).model_fields:
            before, after = np.ravel(getattr(old, key)), np.ravel(getattr(new, key))
            if key in PERTURBED_PARAMETERS[name] and getattr(old, key) is not None:
                zero = before == 0.0  # a constant that is 0 (no damping) stays 0
                assert np.all(after[zero] == 0.0), key
                ratios.extend((after[~zero] / before[~zero] - 1.0) / level)
            else:  # surroundings and numerical settings stay as they were
                assert getattr(new, key) == getattr(old, key), key
    ratios = np.asarray(ratios)
    assert len(ratios) >= 8 and np.all(ratios != 0.0) and np.all(np.abs(ratios) < 6)
    assert 0.3 < np.std(ratios) < 3  # standard normals times the level
    # the arm is built from the changed constants: its straight rest length is the changed length
    straight = moved.replace({"initial.posture": "straight"})
    rest = np.asarray(build_params(straight).rest_positions)
    assert np.max(rest[:, :, 0]) == pytest.approx(arm.length_m, rel=1e-14)
    assert abs(arm.length_m / cfg.arm.length_m - 1.0) > 1e-9
    # the nodes' own draw does not change when the constants are perturbed as well
    _, plain, _, _ = build_run(cfg.replace(member_overrides(2, 1e-6)))
    _, both, _, _ = build_run(cfg.replace(member_overrides(2, 1e-6, parameters=level)))
    p_plain, p_both = build_params(cfg), build_params(moved)
    np.testing.assert_allclose(
        np.asarray(both.positions) - np.asarray(bent_rest(moved, p_both)),
        np.asarray(plain.positions) - np.asarray(bent_rest(cfg, p_plain)), rtol=0, atol=1e-17)


def bent_rest(cfg, params):
    """The unperturbed bent posture of ``cfg``'s ``[initial]`` for ``params``."""
    from octoarm.io.config import build_initial_state

    return build_initial_state(cfg.replace({"perturbation.relative": 0.0}), params).positions


@pytest.fixture(scope="module")
def ensemble(tmp_path_factory):
    out = tmp_path_factory.mktemp("ensemble")
    res = run_ensemble(get_study("reaching"), out, 3, LEVEL, config=CONFIG, progress=False,
                       figures=False)
    return out, res


def test_members_are_the_single_perturbed_runs(ensemble, tmp_path):
    out, res = ensemble
    alone = run_study(get_study("reaching"), tmp_path, config=CONFIG,
                      overrides=member_overrides(1, LEVEL), progress=False, figures=False)
    with (xr.open_dataset(member_folder(out, 1) / "reaching.nc", engine="h5netcdf") as member,
          xr.open_dataset(alone.dataset_path, engine="h5netcdf") as one):
        scale = float(np.max(np.abs(one["positions"].values)))
        # the batched kernels round differently (tests/test_batch.py): ~1e-12 of the arm,
        # a hundredth of the members' own differences (LEVEL * L = 1e-9 of the arm)
        np.testing.assert_allclose(member["positions"].values, one["positions"].values,
                                   rtol=0, atol=1e-11 * scale)
        np.testing.assert_allclose(member["K"].values, one["K"].values, rtol=1e-7,
                                   atol=1e-9 * float(np.max(np.abs(one["K"].values))))
    summary = json.loads((out / "reaching_summary.json").read_text())
    assert summary["ensemble"]["members"] == 3
    rows = {(r["figure"], r["quantity"]): r for r in summary["comparisons"]}
    for c in alone.comparisons:  # the member's own value is among the ensemble's
        values = next(v for v in summary["ensemble"]["rows"]
                      if (v["figure"], v["quantity"]) == (c.figure, c.quantity))["values"]
        if c.value is not None:
            assert values[1] == pytest.approx(c.value, rel=1e-6, abs=1e-9)
            r = rows[(c.figure, c.quantity)]
            assert r["low"] <= r["value"] <= r["high"] and r["members"] == 3


def test_a_short_reach_spreads_at_the_level_of_its_perturbation(ensemble):
    out, _ = ensemble
    ends = []
    for i in range(3):
        with xr.open_dataset(member_folder(out, i) / "reaching.nc", engine="h5netcdf") as ds:
            ends.append(ds["positions"].values[-1])
    spread_m = np.max(np.abs(np.asarray(ends) - np.mean(ends, axis=0)))
    level_m = LEVEL * 0.036  # a displacement of relative * arm length, per coordinate
    # the initial displacement is ~level_m; 50 ms of a damped, non-chaotic reach neither grows it
    # by orders of magnitude nor removes it
    assert 0.1 * level_m < spread_m < 30 * level_m


def test_a_short_reach_spreads_at_the_level_of_its_parameter_perturbation(tmp_path):
    res = run_ensemble(get_study("reaching"), tmp_path, 3, 0.0, config=CONFIG, progress=False,
                       figures=False, parameters=LEVEL)
    assert res.summary["ensemble"]["parameters_relative"] == LEVEL
    ends = []
    for i in range(3):
        with xr.open_dataset(member_folder(tmp_path, i) / "reaching.nc", engine="h5netcdf") as ds:
            ends.append(ds["positions"].values[-1])
    spread_m = np.max(np.abs(np.asarray(ends) - np.mean(ends, axis=0)))
    level_m = LEVEL * 0.036  # a relative change of the arm's length moves its tip by this much
    # the members' arms differ in length, density, drag and muscle strength by ~LEVEL each, so
    # their postures after 50 ms of a damped reach differ by about LEVEL of the arm's size
    assert 0.1 * level_m < spread_m < 30 * level_m


def test_no_perturbation_collapses_every_range_onto_the_unperturbed_run(tmp_path):
    plain = run_study(get_study("reaching"), tmp_path / "one", config=CONFIG, progress=False,
                      figures=False)
    res = run_ensemble(get_study("reaching"), tmp_path / "many", 3, 0.0, config=CONFIG,
                       progress=False, figures=False)
    assert len(res.comparisons) == len(plain.comparisons)
    for many, one in zip(res.comparisons, plain.comparisons):
        assert (many.figure, many.quantity, many.agrees, many.undecided) == (
            one.figure, one.quantity, one.agrees, False)
        if one.value is not None:
            assert many.low == many.value == many.high  # identical members
            assert many.value == pytest.approx(one.value, rel=1e-9, abs=1e-12)


@pytest.mark.parametrize("option, value, culprit", [
    ("--ensemble", "0", "--ensemble"), ("--ensemble", "2.5", "--ensemble"),
    ("--perturbation", "1", "--perturbation"), ("--perturbation", "nan", "--perturbation"),
    ("--perturb-parameters", "0.01", "--perturb-parameters"),
    ("--perturb-parameters", "x", "--perturb-parameters"),
])
def test_bad_ensemble_options_are_one_line_before_anything_runs(tmp_path, capsys, option, value,
                                                                 culprit):
    out = tmp_path / "x"
    with pytest.raises(SystemExit) as stop:
        main(["reaching", "-o", str(out), option, value, "--no-progress"])
    assert stop.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert culprit in err[-1] and value in err[-1]
    assert not out.exists()


@pytest.mark.parametrize("option, value", [("--perturbation", "1e-9"),
                                           ("--perturb-parameters", "1e-6")])
def test_a_perturbation_without_an_ensemble_is_one_line_before_anything_runs(
        tmp_path, capsys, option, value):
    out = tmp_path / "x"
    assert main(["reaching", "-o", str(out), option, value, "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and option in err[0] and "--ensemble N" in err[0]
    assert not out.exists()


def test_an_ensemble_refuses_a_shared_reach(tmp_path):
    with pytest.raises(ValueError, match="each member reads its own reach"):
        run_ensemble(get_study("theory"), tmp_path, 2, config=CONFIG,
                     reaching_dataset=tmp_path / "reaching.nc")


def test_reproduce_runs_a_study_per_member_on_its_own_reach(ensemble, tmp_path):
    # the theory study reads each member's own reach: its members differ as the reaches do
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(config_to_toml(CONFIG))  # the tiny reach as a file
    out = tmp_path / "run"
    assert main(["reproduce", "--studies", "theory", "--workers", "1", "--config",
                 str(cfg), "-o", str(out), "--ensemble", "3", "--perturbation", str(LEVEL),
                 "--no-progress"]) == 0
    payload = json.loads((out / "reproduce_summary.json").read_text())
    assert payload["ensemble"] == {"members": 3, "relative": LEVEL, "seed": 0}
    rows = payload["studies"]["theory"]["comparisons"]
    assert rows and all(r["members"] == 3 for r in rows)
    for i in range(3):  # each member's reach (one batch), then its theory
        for name in ("reaching", "theory"):
            assert (member_folder(out, i) / f"{name}.nc").is_file()
    # the reaching members are those of run_ensemble with the same configuration
    with (xr.open_dataset(member_folder(out, 2) / "reaching.nc", engine="h5netcdf") as a,
          xr.open_dataset(member_folder(ensemble[0], 2) / "reaching.nc", engine="h5netcdf") as b):
        np.testing.assert_array_equal(a["positions"].values, b["positions"].values)
    theory = [json.loads((member_folder(out, i) / "theory_summary.json").read_text())
              for i in range(3)]
    assert theory[0] != theory[1]  # each read its own, perturbed reach
    page = (out / "report.html").read_text()
    assert "ensemble of 3 members" in page and "3 members)" in page


@pytest.mark.parametrize("members, relative, culprit", [
    (0, 1e-12, "ensemble size 0"), (2.0, 1e-12, "ensemble size 2.0"),
    (2, -1e-9, "perturbation level -1e-09"), (2, 0.01, "perturbation level 0.01"),
    (2, float("inf"), "perturbation level inf"),
])
def test_bad_ensembles_from_python_are_refused_before_anything_runs(tmp_path, members, relative,
                                                                   culprit):
    from octoarm.experiments.reproduce import reproduce

    with pytest.raises(ValueError, match=culprit):
        run_ensemble(get_study("reaching"), tmp_path / "a", members, relative)
    with pytest.raises(ValueError, match=culprit):
        reproduce(tmp_path / "b", ensemble={"members": members, "relative": relative})
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_a_bad_parameter_perturbation_is_refused_naming_it(tmp_path):
    from octoarm.experiments.reproduce import reproduce
    from octoarm.io.config import ConfigError

    with pytest.raises(ValueError, match="parameter perturbation level 0.01"):
        run_ensemble(get_study("reaching"), tmp_path / "a", 2, 1e-12, parameters=0.01)
    with pytest.raises(ValueError, match="parameter perturbation level -1"):
        reproduce(tmp_path / "b", ensemble={"members": 2, "relative": 0.0, "parameters": -1.0})
    with pytest.raises(ConfigError, match="perturbation.parameters_relative"):
        parse_config(merge(packaged_config("reaching"),
                           nest({"perturbation.parameters_relative": 0.5})))
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_a_row_keeps_its_unit_when_its_text_is_its_value():
    rows = [Comparison("Fig. 5", "variation (%)", "< 0.6 %", f"{v:.2f} %", v, False, "larger")
            for v in (19.93, 19.95)]
    assert ensemble_comparison(rows).octoarm == "19.9 % (5-95 %: 19.9 to 19.9; 2 members)"
    worded = [Comparison("Fig. 6", "angle (deg)", "< 4 deg", f"{v:.2f} deg (all sites 2.5 deg)", v,
                         True) for v in (1.18, 1.19)]
    assert ensemble_comparison(worded).octoarm.startswith("median 1.19 (5-95 %: 1.18 to 1.19; "
                                                          "2 members; member 0: 1.18 deg (all")
