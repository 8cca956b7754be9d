"""The identification study's logic (issue 16): the choice of the consistent setting on the
declared rows, the held-out count, the contradictions, the grid's validation and the points'
configurations. The study run end to end on a quick reproduction's files is in test_reproduce.py."""

from importlib.resources import files
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from octoarm.experiments.common import Comparison
from octoarm.experiments.identify import (
    ROW_IDS,
    ROWS,
    SELECTION,
    analyse,
    bending_config,
    identify_sweep,
    robustness_at_probe_interval,
    verdict_rows,
)
from octoarm.io.config import ConfigError, apply_profile, merge, packaged_config, parse_config

LABELS = ["spec default", "a=1", "b=2", "c=3"]


def _dataset(agrees: np.ndarray, failed=(False, False, False, False), value=None) -> xr.Dataset:
    n_points = agrees.shape[0]
    if value is None:
        value = np.arange(agrees.size, dtype=float).reshape(agrees.shape)
    return xr.Dataset(
        {"row_value": (("point", "row"), value),
         "row_agrees": (("point", "row"), agrees.astype(float)),
         "failed": ("point", np.array(failed[:n_points])),
         "error": ("point", np.array(["" if not f else "boom" for f in failed[:n_points]],
                                     dtype=object))},
        coords={"row": list(ROW_IDS), "change": ("point", LABELS[:n_points])})


def _rows(*names):
    return [ROW_IDS.index(n) for n in names]


def test_the_setting_is_chosen_on_the_selection_rows_only_and_the_first_best_wins():
    sel = _rows(*SELECTION)
    held = [i for i in range(len(ROW_IDS)) if i not in sel]
    agrees = np.zeros((4, len(ROW_IDS)))
    agrees[0, sel[:2]] = 1          # the default: 2 of the selection
    agrees[1, sel[:3]] = 1          # a: 3 of the selection, 2 held-out rows
    agrees[1, held[:2]] = 1
    agrees[2, sel[1:]] = 1          # b: 3 of the selection too (listed later), every held-out row
    agrees[2, held] = 1
    agrees[3, :] = 1                # c: everything, but the point failed
    # the selection rows' values exactly at the paper's claims (0 deg, 30 deg, 0 %, 41 %)
    value = np.zeros(agrees.shape)
    value[:, sel] = [0.0, 30.0, 0.0, 41.0]
    s = analyse(_dataset(agrees, failed=(False, False, False, True), value=value))
    c = s["consistency"]
    # the held-out rows play no part in the choice: b's 15 held-out agreements do not win the
    # tie (equally near the paper's claims: the first listed)
    assert c["selected"] == "a=1" and c["selected_index"] == 1
    assert c["selection_miss"] == 0.0
    assert (c["selection_agree"], c["selection_total"]) == (3, len(SELECTION))
    assert (c["held_out_agree"], c["held_out_total"]) == (2, len(ROW_IDS) - len(SELECTION))
    assert (c["default_selection_agree"], c["default_held_out_agree"]) == (2, 0)
    assert c["every_row_holds_at"] == []  # the failed point does not count
    assert c["most_rows_at"] == "b=2" and c["most_rows_agree"] == len(ROW_IDS) - 1
    assert s["failed_points"] == {"c=3": "boom"}


def test_a_tie_goes_to_the_setting_nearest_the_papers_claims_on_the_selection_rows():
    sel = _rows(*SELECTION)
    agrees = np.zeros((3, len(ROW_IDS)))
    agrees[1:, sel[:3]] = 1  # a and b: the same three selection rows agree
    value = np.zeros(agrees.shape)
    value[:, sel] = [4.0, 25.0, 0.5, 80.0]   # misses 0.8 + 0.5 + 0.5 + 39/10.25
    value[2, sel] = [1.0, 29.0, 0.2, 80.0]   # b: nearer on the first three
    c = analyse(_dataset(agrees, value=value))["consistency"]
    assert c["selected"] == "b=2"
    assert c["selection_miss"] == pytest.approx(0.2 + 0.1 + 0.2 + 39 / 10.25)
    value[2, sel[3]] = np.nan  # a selection row without a value is infinitely far
    assert analyse(_dataset(agrees, value=value))["consistency"]["selected"] == "a=1"


def test_rows_that_never_agree_together_are_named_with_their_points():
    agrees = np.zeros((3, len(ROW_IDS)))
    first, second = _rows("bend_area", "robust_tip")
    agrees[1, first] = 1
    agrees[2, second] = 1
    c = analyse(_dataset(agrees))["consistency"]
    assert c["contradicting_pairs"] == [{"rows": ["bend_area", "robust_tip"],
                                         "agrees_first_at": ["a=1"], "agrees_second_at": ["b=2"]}]
    assert set(c["never_agree"]) == set(ROW_IDS) - {"bend_area", "robust_tip"}
    agrees[2, first] = 1  # now they agree together at b: no contradiction left
    assert analyse(_dataset(agrees))["consistency"]["contradicting_pairs"] == []


def test_a_point_where_every_row_agrees_is_found():
    agrees = np.zeros((3, len(ROW_IDS)))
    agrees[2, :] = 1
    c = analyse(_dataset(agrees))["consistency"]
    assert c["every_row_holds_at"] == ["b=2"] and c["never_agree"] == []


def test_sensitivity_records_each_change_and_flip_against_the_default():
    agrees = np.zeros((2, len(ROW_IDS)))
    agrees[0, 0] = 1  # the default agrees on the first row, "a" does not
    s = analyse(_dataset(agrees))["sensitivity"]
    first = s[ROW_IDS[0]]
    assert first["default_agrees"] is True and first["flipped_by"] == ["a=1"]
    assert first["points"]["a=1"]["change"] == len(ROW_IDS)  # values 0.. by row, point-major
    assert s[ROW_IDS[1]]["flipped_by"] == []


def test_verdict_rows_are_matched_by_study_figure_and_the_start_of_the_quantity():
    spec = ROWS[0]
    comparisons = {spec.study: [Comparison(spec.figure, spec.quantity + ", median (deg)", "p",
                                           "1.5 deg", 1.5, True)],
                   "bending": [Comparison("Fig. 99", ROWS[8].quantity, "p", "x", 2.0, False)]}
    rows = verdict_rows(comparisons)
    assert rows[spec.id]["value"] == 1.5 and rows[spec.id]["agrees"] is True
    assert rows[ROWS[8].id]["value"] is None  # another figure: not the row
    assert len(rows) == len(ROWS) == 19


def _sweep_file(tmp_path, text):
    path = tmp_path / "grid.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("text, says", [
    ('[base]\nrun = "reaching"\nprofile = "quick"\n[[points]]\n', "runs 'verdicts' points"),
    ('[base]\nrun = "verdicts"\n[[points]]\n"probe.interval_s" = 0.001\n', "no point without"),
    ('[base]\nrun = "verdicts"\n[axes]\n"probe.interval_s" = [0.001]\n', "as [[points]]"),
    ('[base]\nrun = "verdicts"\n[[points]]\n[[points]]\n"probe.interval" = 0.001\n',
     "probe.interval"),
])
def test_a_bad_grid_is_one_error_naming_it(tmp_path, text, says):
    with pytest.raises(ConfigError) as err:
        identify_sweep(path=_sweep_file(tmp_path, text))
    assert says in str(err.value) and "grid.toml" in str(err.value)


def test_the_packaged_grids_start_from_the_spec_default():
    for quick in (True, False):
        sweep = identify_sweep(quick=quick)
        assert sweep.points[0].values == {}
        assert len(sweep.points) >= 6


def _reaching(**changes):
    """A point's configuration: the quick reaching one with the bending study's settings."""
    bending = apply_profile(packaged_config("bending"), "quick")["study"]["bending"]
    cfg = parse_config(merge(apply_profile(packaged_config("reaching"), "quick"),
                             {"study": {"bending": bending}}))
    return cfg.replace(changes) if changes else cfg


def test_the_robustness_rows_follow_the_probe_interval():
    at_2ms = _reaching()
    assert robustness_at_probe_interval(at_2ms) is at_2ms  # baseline already the probe's
    moved = robustness_at_probe_interval(_reaching(**{"probe.interval_s": 5e-4}))
    rob = moved.study.robustness
    assert rob.baseline_interval_s == 5e-4 and list(rob.intervals_s) == [5e-4]
    assert moved.probe.interval_s == 5e-4


def test_the_bending_point_takes_the_probe_muscle_and_bending_settings_not_the_arm():
    cfg = _reaching(**{"probe.static_pressure_load": "configuration_only",
                       "probe.interval_s": 1e-3, "arm.width_tip_m": 0.002,
                       "study.bending.level": "weaker_fixed"})
    bend = bending_config(cfg)
    assert bend.probe == cfg.probe
    assert bend.muscle == cfg.muscle
    assert bend.study.bending.level.value == "weaker_fixed"
    packaged = parse_config(packaged_config("bending"))
    assert bend.arm == packaged.arm and bend.activation == packaged.activation


def test_identify_nc_keeps_a_key_some_points_leave_unset(tmp_path):
    """A key only some points set (the force-length family's) is NaN at the others, and
    identify.nc is still written and reads back, with each point's change from the default."""
    from octoarm.experiments.identify import identify_dataset, write_identify
    from octoarm.sweeps.combine import combine

    sweep = identify_sweep(path=_sweep_file(tmp_path, '[base]\nrun = "verdicts"\nprofile = '
                                            '"quick"\n[[points]]\n[[points]]\n'
                                            '"muscle.active_zero_low" = 0.1\n'))
    agrees = np.zeros((2, len(ROW_IDS)))
    results = {i: _dataset(agrees[i:i + 1]).isel(point=0).drop_vars(["failed", "error", "change"])
               .assign_attrs(config_toml="") for i in range(2)}
    ds = write_identify(identify_dataset(sweep, combine(sweep, tmp_path, results)),
                        tmp_path / "identify.nc")
    zero = ds["muscle.active_zero_low"].values
    assert np.isnan(zero[0]) and zero[1] == 0.1
    assert list(ds["change"].values) == ["spec default", "active_zero_low=0.1"]
    assert list(ds["row"].values) == list(ROW_IDS) and ds["row_agrees"].shape == (2, len(ROW_IDS))


def test_the_paper_consistent_configuration_is_a_point_of_the_grid_and_fits_every_study():
    """configs/paper-consistent.toml is the grid's 0.5 ms point (the spec's static force), and
    merges over every study's packaged configuration, full and quick, with the robustness
    baseline at the probe interval."""
    from octoarm.experiments.common import study_config
    from octoarm.experiments.registry import STUDY_NAMES, get_study

    path = Path(str(files("octoarm.configs").joinpath("paper-consistent.toml")))
    grid = identify_sweep()
    point = next(p for p in grid.points if p.values == {"probe.interval_s": 5e-4})
    for name in STUDY_NAMES:
        for quick in (False, True):
            cfg = study_config(get_study(name), path, quick=quick)
            assert cfg.probe == point.config.probe, (name, quick)
            rob = cfg.study.robustness
            assert rob.baseline_interval_s == 5e-4 and 5e-4 in rob.intervals_s, (name, quick)


def test_a_grid_whose_every_point_fails_ends_in_one_line(tmp_path, monkeypatch, capsys):
    """Each failed point is recorded; when none is left to analyse, ``octoarm identify`` says
    so in one line naming the first error and where the tracebacks are (exit status 2)."""
    import octoarm.experiments.verdicts as verdicts
    from octoarm.cli import main

    def fail(*args, **kwargs):
        raise ValueError("no static equilibrium found (a stand-in failure)")

    monkeypatch.setattr(verdicts, "run_verdicts", fail)
    grid = _sweep_file(tmp_path, '[base]\nrun = "verdicts"\nprofile = "quick"\n[[points]]\n')
    assert main(["identify", "--sweep", str(grid), "-o", str(tmp_path / "out"), "--serial",
                 "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert "all 1 points failed" in err and "a stand-in failure" in err and "traceback.txt" in err
