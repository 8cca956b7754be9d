"""Sweeps run serially in process: failures recorded, resume, reuse, point lists, the command.

The tiny arm (3 segments, 0.05 s) keeps every run short (one compilation, shared).
"""

import json

import numpy as np
import xarray as xr

from octoarm.io.config import build_control, build_run
from octoarm.sim.simulate import simulate
from octoarm.sweeps.combine import combine, write_combined
from octoarm.sweeps.engine import FAILED, OUTCOME_FILE, point_folder, run_sweep
from octoarm.sweeps.spec import parse_sweep

from tiny import TINY_SWEEP as TINY


def test_serial_sweep_records_failures_resumes_and_reuses(tmp_path):
    # radius 0.004 m is below half the arm's width at the bend (0.005 m): a bad combination that
    # only building the run finds; those two points fail, are recorded, and the sweep goes on
    sweep = parse_sweep({
        "base": {"config": "reaching", "run": "simulate", "set": TINY},
        "axes": {"activation.travel_time_s": [0.1, 0.2], "initial.radius_m": [0.02, 0.004]},
        "summary": {"quantities": ["tip_position", "area_relative_error"]},
    })
    first = run_sweep(sweep, tmp_path, progress=False)
    assert first.submitted == 4
    assert [o.status for o in first.outcomes] == ["computed", FAILED, "computed", FAILED]
    assert first.summary["failed"] == 2
    (message, indices), = first.summary["failures"].items()
    assert indices == [1, 3] and "initial.radius_m = 0.004 must exceed half the local width" in message

    ds = xr.open_dataset(tmp_path / "sweep.nc", engine="h5netcdf").load()
    # combined from what the points returned, it is the dataset combined from their files
    reread = write_combined(combine(sweep, tmp_path), tmp_path / "reread")
    xr.testing.assert_identical(xr.open_dataset(reread, engine="h5netcdf").load(), ds)
    assert ds["tip_position"].dims[:2] == ("activation.travel_time_s", "initial.radius_m")
    assert ds["tip_position"].shape == (2, 2, 6, 2)
    assert ds["failed"].values.tolist() == [[False, True], [False, True]]
    assert np.all(np.isnan(ds["tip_position"].sel({"initial.radius_m": 0.004}).values))
    # a computed point equals the same simulation run directly
    point = sweep.points[2]
    params, state0, schedule, times = build_run(point.config)
    traj = simulate(params, state0, schedule, times, control=build_control(point.config, params),
                    progress=False)
    got = ds["tip_position"].sel({"activation.travel_time_s": 0.2, "initial.radius_m": 0.02})
    np.testing.assert_allclose(got.values, np.asarray(traj.positions)[:, -1].mean(axis=1),
                               rtol=0, atol=1e-12)
    stored = json.loads((point_folder(tmp_path, point) / OUTCOME_FILE).read_text())
    assert stored["config"] == point.config.to_dict()
    assert "[arm]" in str(ds["config_toml"].values[1, 0])
    assert (tmp_path / "figures" / "sweep_activation_travel_time_s.png").stat().st_size > 0

    # a rerun computes nothing (the failures are kept: the same configuration fails alike)
    assert run_sweep(sweep, tmp_path, progress=False).submitted == 0
    # an interrupted sweep (one point's outcome lost) computes only that point
    (point_folder(tmp_path, sweep.points[0]) / OUTCOME_FILE).unlink()
    again = run_sweep(sweep, tmp_path, progress=False, retry_failed=False)
    assert again.submitted == 1 and again.outcomes[0].status == "reused"  # its result file is kept
    assert run_sweep(sweep, tmp_path, progress=False, retry_failed=True).submitted == 2


def test_point_list_has_a_point_dimension_with_the_values_as_coordinates(tmp_path):
    sweep = parse_sweep({
        "base": {"config": "reaching", "run": "simulate", "set": TINY},
        "points": [{"activation.travel_time_s": 0.1}, {"activation.travel_time_s": 0.2,
                                                        "activation.a_max": 0.5}],
        "summary": {"quantities": ["tip_position"]},
    })
    result = run_sweep(sweep, tmp_path, progress=False, zarr=True)
    ds = xr.open_dataset(tmp_path / "sweep.nc", engine="h5netcdf").load()
    assert ds["tip_position"].dims[0] == "point" and ds.sizes["point"] == 2
    assert ds["activation.a_max"].values.tolist() == [1.0, 0.5]  # the unswept value is filled in
    zarr = xr.open_zarr(tmp_path / "sweep.zarr", consolidated=False).load()
    np.testing.assert_array_equal(zarr["tip_position"].values, ds["tip_position"].values)
    assert len(result.figures) == 2


def test_sweep_command_serial_and_its_errors(tmp_path, capsys):
    from octoarm.cli import EXIT_ERROR, EXIT_POINTS_FAILED, main

    base = "".join(f'"{k}" = {v}\n' for k, v in TINY.items())
    good = tmp_path / "good.toml"
    good.write_text('[base]\nconfig = "reaching"\nrun = "simulate"\n[base.set]\n' + base +
                    '[axes]\n"initial.radius_m" = [0.02, 0.004]\n'
                    '[summary]\nquantities = ["tip_position"]\n')
    args = ["--compile-cache", "none", "sweep", str(good), "-o", str(tmp_path / "out"), "--serial",
            "--no-progress", "--no-figures"]
    assert main(args) == EXIT_POINTS_FAILED  # one point fails: recorded, the other is written
    printed = capsys.readouterr().out
    assert "1 computed, 0 reused, 1 failed" in printed and "must exceed half the local width" in printed
    assert (tmp_path / "out" / "sweep.nc").is_file()
    bad = tmp_path / "bad.toml"
    bad.write_text(good.read_text().replace("[0.02, 0.004]", "[0.02, -1.0]"))
    bad_args = args[:3] + [str(bad), "-o", str(tmp_path / "bad_out")] + args[6:]
    assert main(bad_args) == EXIT_ERROR
    assert "bad.toml: point 1 (initial.radius_m = -1.0)" in capsys.readouterr().err
    assert not (tmp_path / "bad_out").exists()  # rejected before anything ran
