"""The batched sweep: points that differ only in numbers run as vmapped batches, each written alone.

Its combined dataset equals the per-point sweep's to rounding (the batched
kernels round differently; tests/test_batch.py), resume and reuse work
point by point, and points of other arm sizes never share a batch.
"""

import json

import numpy as np
import xarray as xr

from octoarm.sweeps.combine import combine, write_combined
from octoarm.sweeps.engine import OUTCOME_FILE, batch_key, batches, point_folder, run_sweep
from octoarm.sweeps.spec import parse_sweep

from tiny import TINY_SWEEP as TINY
from tiny import TINY_SWEEP_REACH as REACH
STIFFNESS = ["K", "tangential_stiffness", "perpendicular_stiffness", "size", "positions"]


def _sweep(axes):
    return parse_sweep({"base": {"run": "reaching", "set": REACH}, "axes": axes,
                        "summary": {"quantities": STIFFNESS}})


def test_only_points_that_differ_in_floats_share_a_batch():
    sweep = _sweep({"activation.travel_time_s": [0.1, 0.2], "probe.force_n": [0.01, 0.02],
                    "arm.n_segments": [3, 4]})
    keys = [batch_key(p) for p in sweep.points]
    # C order over (travel time, force, segments): a batch shares its force and its arm size
    groups = [[p.index for p in b] for b in batches(list(sweep.points), 8)]
    assert groups == [[0, 4], [1, 5], [2, 6], [3, 7]]
    assert len(set(keys)) == 4
    assert [[p.index for p in b] for b in batches(list(sweep.points)[:1] + [sweep.points[4]], 1)] \
        == [[0], [4]]
    simulate = parse_sweep({"base": {"config": "reaching", "run": "simulate", "set": TINY},
                            "axes": {"simulation.duration_s": [0.05, 0.06]}})
    assert batch_key(simulate.points[0]) != batch_key(simulate.points[1])  # 6 or 7 output times


def test_batched_sweep_equals_the_per_point_sweep_and_resumes(tmp_path):
    # three points as one batch: the shapes of tests/test_batch.py (3 runs, 3 probe times), so
    # the compiled kernels are shared within a test session
    sweep = parse_sweep({"base": {"run": "reaching", "set": REACH},
                         "zip": [{"activation.travel_time_s": [0.1, 0.2, 0.3],
                                  "arm.width_tip_m": [0.008, 0.006, 0.007]}],
                         "summary": {"quantities": STIFFNESS}})
    alone = run_sweep(sweep, tmp_path / "alone", progress=False, figures=False)
    batched = run_sweep(sweep, tmp_path / "batched", progress=False, figures=False,
                        batch_size=3)
    assert batched.summary["computed"] == 3 and alone.summary["computed"] == 3
    a = xr.open_dataset(alone.dataset_path, engine="h5netcdf").load()
    b = xr.open_dataset(batched.dataset_path, engine="h5netcdf").load()
    worst = {}
    for name in STIFFNESS:
        ref = a[name].values
        worst[name] = float(np.max(np.abs(b[name].values - ref)) / np.max(np.abs(ref)))
    # positions to ~1e-15 m on a 0.04 m arm; K through dx ~1e-7 m, so ~1e-12 relative. These
    # 0.05 s reaches do not amplify rounding; a longer reach that does carries its amplification
    # into both runs alike (docs/sweeps.md, "Batched points": 1.3e-8 in the benchmark's sweep)
    assert max(worst.values()) < 1e-9, worst
    assert worst["positions"] < 1e-12, worst
    # the points really differ by more than rounding
    tan = a["tangential_stiffness"].values
    assert np.max(np.abs(tan[0] - tan[1])) > 1e-3 * np.max(np.abs(tan))
    np.testing.assert_array_equal(a["config_toml"].values, b["config_toml"].values)
    assert not b["failed"].values.any()
    # combined from what the batch returned, it is the dataset combined from the points' files
    reread = write_combined(combine(sweep, tmp_path / "batched"), tmp_path / "reread")
    xr.testing.assert_identical(xr.open_dataset(reread, engine="h5netcdf").load(), b)

    # each point has its own result and outcome: a lost outcome is taken from its result
    # (reused), a lost result is recomputed (alone), a rerun computes nothing
    out = tmp_path / "batched"
    (point_folder(out, sweep.points[2]) / OUTCOME_FILE).unlink()
    (point_folder(out, sweep.points[0]) / "reaching.nc").unlink()
    again = run_sweep(sweep, out, progress=False, figures=False, batch_size=3)
    assert again.submitted == 2
    assert [again.outcomes[i].status for i in (0, 2)] == ["computed", "reused"]
    record = json.loads((point_folder(out, sweep.points[0]) / OUTCOME_FILE).read_text())
    assert record["config"] == sweep.points[0].config.to_dict()
    assert run_sweep(sweep, out, progress=False, figures=False, batch_size=3).submitted == 0
