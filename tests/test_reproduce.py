"""``octoarm reproduce --quick`` end to end: every study's file and figure, every table row finite."""

import argparse
import json
import math
import re
import shutil

import numpy as np
import pytest
import xarray as xr

from octoarm.cli import main
from octoarm.experiments.registry import ENTRIES, STUDY_NAMES
from octoarm.report.html import PAPER_FIGURES

#: What --quick runs: the paper's four studies.
QUICK_STUDIES = tuple(e.name for e in ENTRIES if e.in_quick)


def without_exact_limit(ds) -> bool:
    """Whether a robustness file skipped the exact limit (its stored configuration says so)."""
    from octoarm.io.netcdf import read_config

    return read_config(ds)["study"]["robustness"]["linear"] == "none"


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce")
    assert main(["reproduce", "--quick", "-o", str(out), "--no-progress"]) == 0
    return out


def test_every_study_file_and_figure_is_written(quick_run):
    summary = json.loads((quick_run / "reproduce_summary.json").read_text())
    assert set(summary["studies"]) == set(QUICK_STUDIES)  # --quick: the paper's four studies
    # drawn by the second process while the first went on (reproduce's module docstring)
    assert {"fig1", "fig2", "fig3", "animation"} <= set(summary["studies"]["reaching"]["figures"])
    for name, study in summary["studies"].items():
        nc = quick_run / study["dataset"]
        assert nc.stat().st_size > 0, name
        with xr.open_dataset(nc, engine="h5netcdf") as ds:
            assert "config_toml" in ds.attrs and "octoarm_version" in ds.attrs
            skip = set()
            if name == "robustness" and without_exact_limit(ds):
                skip = {v for v in ds.data_vars if "_linear" in v}  # --quick skips the exact limit
            for var in ds.data_vars:
                if var not in skip and np.issubdtype(ds[var].dtype, np.floating):
                    # NaN only where a variable documents it (a mask or flag beside it)
                    assert np.isfinite(ds[var].values).any(), f"{name}: {var} has no finite value"
        for key, fig in study["figures"].items():
            assert (quick_run / fig).stat().st_size > 0, f"{name}: {key}"
        assert (quick_run / f"{name}_summary.json").is_file()


def test_report_has_every_paper_figure_and_complete_finite_rows(quick_run):
    page = (quick_run / "report.html").read_text()
    for number, *_ in PAPER_FIGURES:
        assert re.search(rf"<figure id='fig{number}'><img", page), f"Figure {number} missing"
    summary = json.loads((quick_run / "reproduce_summary.json").read_text())
    rows = [c for s in summary["studies"].values() for c in s["comparisons"]]
    assert page.count("<tr class='row'>") == len(rows) >= 15
    for c in rows:
        assert c["figure"] and c["quantity"] and c["paper"] and c["octoarm"], c
        if c["value"] is not None:
            assert math.isfinite(c["value"]), c


def test_second_run_reuses_every_study(quick_run, capsys):
    assert main(["reproduce", "--quick", "-o", str(quick_run), "--no-progress"]) == 0
    printed = capsys.readouterr().out
    for name in QUICK_STUDIES:
        assert f"{name}: reused" in printed, printed


def test_reaching_is_current_only_where_the_quick_run_wrote_it(quick_run, tmp_path):
    """What decides whether ``reproduce`` compiles the probe kernel in its second process first."""
    from octoarm.experiments.common import StudyInputs, is_current, study_config
    from octoarm.experiments.registry import get_study

    study = get_study("reaching")

    def current(folder, quick):
        identity = study.identity(study_config(study, quick=quick), StudyInputs())
        return is_current(folder / "reaching.nc", identity)

    assert current(quick_run, True)
    assert not current(quick_run, False)  # a full run would recompute it
    assert not current(tmp_path, True)


def test_probe_interval_study_joins_a_quick_run(quick_run, tmp_path, capsys):
    """``--studies all`` adds the probe-interval study to the quick run, reusing the other four."""
    out = tmp_path / "all"
    shutil.copytree(quick_run, out)
    assert main(["reproduce", "--quick", "--studies", "all", "--workers", "1", "-o", str(out),
                 "--no-progress"]) == 0
    printed = capsys.readouterr().out
    for name in QUICK_STUDIES:
        assert f"{name}: reused" in printed, printed
    assert "probe_interval: computed" in printed, printed
    summary = json.loads((out / "reproduce_summary.json").read_text())
    assert set(summary["studies"]) == set(STUDY_NAMES)
    rows = summary["studies"]["probe_interval"]["comparisons"]
    assert rows and all(c["octoarm"] for c in rows)
    with xr.open_dataset(out / "probe_interval.nc", engine="h5netcdf") as ds:
        for var in ("small_force_tangential_stiffness", "finite_tangential_stiffness",
                    "relaxed_tangential_stiffness", "divergence_tangential"):
            assert np.all(np.isfinite(ds[var].values)), var
    page = (out / "report.html").read_text()
    assert "was not run here" not in page and "relaxed limit" in page
    assert "was not run here" in (quick_run / "report.html").read_text()


def test_study_list_of_the_command_line():
    from octoarm.cli import _study_list

    assert _study_list("all") == STUDY_NAMES
    assert _study_list("probe-interval, reaching") == ("reaching", "probe_interval")  # run order
    for bad in ("", "reach", "reaching,,nope"):
        with pytest.raises(argparse.ArgumentTypeError, match="known: reaching"):
            _study_list(bad)


def test_study_in_second_process_equals_in_process(quick_run, tmp_path):
    """The second process of ``reproduce`` computes exactly what this one does (theory study)."""
    from octoarm.experiments.reproduce import _run_timed, second_process_pool

    reach = quick_run / "reaching.nc"
    here, there = tmp_path / "here", tmp_path / "there"
    local, _ = _run_timed("theory", here, None, True, True, False, reach)
    with second_process_pool() as pool:
        remote, _ = pool.submit(_run_timed, "theory", there, None, True, True, False,
                                reach).result()
    assert not remote.reused and remote.dataset_path.parent == there
    with xr.open_dataset(local.dataset_path, engine="h5netcdf") as a, \
            xr.open_dataset(remote.dataset_path, engine="h5netcdf") as b:
        assert set(a.data_vars) == set(b.data_vars)
        for var in a.data_vars:
            np.testing.assert_array_equal(a[var].values, b[var].values, err_msg=var)
    assert [c.to_dict() for c in local.comparisons] == [c.to_dict() for c in remote.comparisons]


def test_identify_at_the_spec_default_is_the_quick_run_row_for_row(quick_run, tmp_path):
    """The identification study's point at the spec default is the quick run itself: with the
    run's four files in the point's folder, ``octoarm identify`` reuses them (rewrites none) and
    its 19 rows are the report's verdict rows, value for value; every verdict row of the report
    but the alternative-definition one is among them. The report then has the study's section."""
    from octoarm.experiments.identify import POINTS_FOLDER, ROWS, identify_sweep
    from octoarm.report.html import write_report
    from octoarm.sweeps.spec import point_folder

    grid = tmp_path / "grid.toml"
    grid.write_text('[base]\nrun = "verdicts"\nprofile = "quick"\n[[points]]\n')
    out = tmp_path / "identify"
    folder = point_folder(out / POINTS_FOLDER, identify_sweep(path=grid).points[0])
    folder.mkdir(parents=True)
    for name in QUICK_STUDIES:
        shutil.copy(quick_run / f"{name}.nc", folder)
    written = {p.name: p.stat().st_mtime_ns for p in folder.glob("*.nc")}
    assert main(["identify", "--sweep", str(grid), "-o", str(out), "--serial",
                 "--no-progress"]) == 0
    assert {n: (folder / n).stat().st_mtime_ns for n in written} == written  # all reused

    summary = json.loads((quick_run / "reproduce_summary.json").read_text())
    verdicts = [(s, c) for s, st in summary["studies"].items() for c in st["comparisons"]
                if c["agrees"] is not None]
    with xr.open_dataset(out / "identify.nc", engine="h5netcdf") as ds:
        for spec in ROWS:
            (c,) = [c for s, c in verdicts if s == spec.study and c["figure"] == spec.figure
                    and c["quantity"].startswith(spec.quantity)]
            row = ds.sel(row=spec.id).isel(point=0)
            assert float(row["row_agrees"]) == float(c["agrees"]), spec.id
            if c["value"] is None:
                assert np.isnan(float(row["row_value"])), spec.id
            else:
                assert float(row["row_value"]) == c["value"], spec.id
    unmatched = [c["figure"] for s, c in verdicts
                 if not any(s == r.study and c["figure"] == r.figure
                            and c["quantity"].startswith(r.quantity) for r in ROWS)]
    assert unmatched == ["Fig. 2 (alt.)"]

    ident = json.loads((out / "identify_summary.json").read_text())
    assert ident["consistency"]["selected"] == "spec default"  # the only point
    page = write_report(tmp_path / "report.html", {}, identify=ident,
                        identify_figure=out / "fig_identify.png").read_text()
    assert "id='identify'" in page and page.count("class='identify-row'") == len(ROWS)
    assert "<figure id='identify-figure'><img" in page


def test_the_second_process_gets_one_job_at_a_time_and_the_first_takes_back_the_last():
    """reproduce hands its second process one job at a time, so that the first process, out of
    studies of its own, runs the last job still waiting itself (a thread stands in for the
    second process here)."""
    import threading
    from concurrent.futures import ThreadPoolExecutor

    from octoarm.experiments.reproduce import _Handover

    release = threading.Event()
    with ThreadPoolExecutor(1) as pool:
        handover = _Handover(pool)
        first = handover.submit(release.wait, 30.0)
        warm_up = handover.submit(pow, 2, 3)  # not movable: stays with the second process
        theory = handover.submit(pow, 2, 5, movable=True)
        figures = handover.submit(pow, 2, 7, movable=True)
        dropped = handover.submit(pow, 2, 9, movable=True)
        assert first.running() and not warm_up.running()
        future, fn, args = handover.take_back()
        assert future is dropped and fn(*args) == 512
        handover.cancel()  # what is still waiting: warm_up, theory and figures
        assert warm_up.cancelled() and theory.cancelled() and figures.cancelled()
        assert handover.take_back() is None
        again = handover.submit(pow, 3, 2, movable=True)
        future, fn, args = handover.take_back()
        future.set_result(fn(*args))
        assert again.result() == 9
        withdrawn = handover.submit(pow, 3, 1)
        later = handover.submit(pow, 3, 3)
        assert withdrawn.cancel()  # by its owner, while it waits: skipped
        release.set()
        assert first.result(timeout=30) is True and later.result(timeout=30) == 27
        assert withdrawn.cancelled()
    stopped = ThreadPoolExecutor(1)
    stopped.shutdown()
    with pytest.raises(RuntimeError, match="shutdown"):  # a stopped pool: the job says so
        _Handover(stopped).submit(pow, 2, 2).result(timeout=30)
