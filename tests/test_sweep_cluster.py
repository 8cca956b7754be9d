"""A 2 x 2 sweep of a short reach and its stiffness on a real 2-worker LocalCluster.

Its combined dataset equals the points run one by one in this process (to 1e-12);
a second run with one worker process killed mid-point still completes every point;
a rerun computes nothing.
"""

import os
import signal
import threading
import time

import numpy as np
import pytest
import xarray as xr

from octoarm.experiments.common import run_study
from octoarm.experiments.registry import get_study
from octoarm.sweeps.engine import run_sweep
from octoarm.sweeps.spec import parse_sweep

from tiny import TINY_SWEEP as TINY
from tiny import TINY_SWEEP_REACH as REACH

STIFFNESS = ("K", "tangential_stiffness", "perpendicular_stiffness", "size", "positions")


@pytest.fixture(scope="module")
def reach_sweep():
    return parse_sweep({
        "base": {"run": "reaching", "set": REACH},
        "axes": {"activation.travel_time_s": [0.1, 0.2], "probe.force_n": [0.01, 0.02]},
        "summary": {"quantities": list(STIFFNESS)},
    })


def _one_by_one(sweep, folder):
    """Every point run directly with run_study, in this process."""
    out = {}
    for p in sweep.points:
        result = run_study(get_study("reaching"), folder / str(p.index), config=p.config,
                           progress=False, figures=False)
        out[p.index] = xr.open_dataset(result.dataset_path, engine="h5netcdf").load()
    return out


def _assert_equal_to(ds, reference, sweep):
    for p in sweep.points:
        where = {k: v for k, v in p.values.items()}
        for name in STIFFNESS:
            np.testing.assert_allclose(ds[name].sel(where).values, reference[p.index][name].values,
                                       rtol=1e-12, atol=1e-12, err_msg=f"{name} at {p.label()}")
    assert not ds["failed"].values.any()


def _kill_a_busy_worker(client, killed):
    """Kill (SIGKILL) the process of the first worker seen running a point; record it."""
    pids = client.run(os.getpid)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        busy = [w for w, tasks in client.processing().items() if tasks]
        if busy:
            time.sleep(0.1)  # into the point (its compilation or its run), if it is still on
            tasks = client.processing().get(busy[0], ())
            if tasks:
                killed.append((busy[0], tasks))
                os.kill(pids[busy[0]], signal.SIGKILL)
                return
        time.sleep(0.02)


@pytest.fixture
def compile_cache(tmp_path):
    """A persistent compile cache for this test: the reference run fills it, the workers load it.

    Without it each worker process would compile the reach and its probes again (about 57 s
    of CPU each, against 14 s loading them).
    """
    import jax
    from jax.experimental.compilation_cache import compilation_cache

    from octoarm.runtime import enable_compile_cache

    keys = ("jax_compilation_cache_dir", "jax_persistent_cache_min_compile_time_secs")
    before = {k: getattr(jax.config, k) for k in keys}
    folder = tmp_path / "jax_cache"
    compilation_cache.reset_cache()
    enable_compile_cache(folder)
    yield folder
    for key, value in before.items():
        jax.config.update(key, value)
    compilation_cache.reset_cache()


def test_sweep_on_a_local_cluster_survives_a_killed_worker(reach_sweep, compile_cache, tmp_path):
    from octoarm.sweeps.cluster import close, local_client

    reference = _one_by_one(reach_sweep, tmp_path / "one_by_one")
    client = local_client(2, compile_cache=str(compile_cache))
    try:
        executor = client.get_executor()
        first = run_sweep(reach_sweep, tmp_path / "a", executor, progress=False, figures=False)
        assert first.submitted == 4 and first.summary["computed"] == 4
        ds = xr.open_dataset(tmp_path / "a" / "sweep.nc", engine="h5netcdf").load()
        _assert_equal_to(ds, reference, reach_sweep)

        killed = []
        killer = threading.Thread(target=_kill_a_busy_worker, args=(client, killed))
        killer.start()
        second = run_sweep(reach_sweep, tmp_path / "b", executor, progress=False, figures=False)
        killer.join()
        assert killed and killed[0][1], "no worker was killed while running a point"
        assert second.summary["computed"] == 4 and second.summary["failed"] == 0
        ds = xr.open_dataset(tmp_path / "b" / "sweep.nc", engine="h5netcdf").load()
        _assert_equal_to(ds, reference, reach_sweep)

        rerun = run_sweep(reach_sweep, tmp_path / "b", executor, progress=False, figures=False)
        assert rerun.submitted == 0 and rerun.summary["reused"] == 4
    finally:
        close(client)
