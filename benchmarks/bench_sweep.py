"""Sweep benchmark: one 16-point reaching sweep serial, on a 2-worker LocalCluster, and batched.

Run: ``.venv/bin/python benchmarks/bench_sweep.py [--segments 3] [--duration 0.2]`` (``make bench``).

The sweep: the reaching study (its simulation and probe map at every probe
time and site) of a small arm over 4 wave travel times x 4 tip widths,
with the same structure in every point, so that they can share a ``vmap``-ed
batch. Each mode first runs a warm-up sweep of the same shape with other
numbers (its compilation, and on the cluster the workers' start and their
compilation or loading from the shared compile cache, is timed apart), then
the timed sweep into a fresh folder (every point computed and written, the
combined dataset written; no figures). Modes, all in this one run:

1. serial: ``octoarm sweep --serial`` (every point in this process, one after another);
2. cluster: a ``distributed.LocalCluster`` of 2 worker processes, one point per task;
3. batch: one ``vmap``-ed batch of 16 points in this process (``--batch 16``);
4. cluster + batch: 2 batches of 8 on the 2 workers (``--batch 8``);
5. cluster, 1 XLA thread: mode 2 with each worker's XLA capped at one CPU thread.

After every mode's warm-up, the timed sweeps of modes 1-4 run in turns (serial, batch, cluster,
cluster + batch, then again), ``--rounds`` times each (default 5), and each mode's median round
is reported: the same sweep's wall time drifted by up to 25 % over a few minutes on the idle
machine, and taking the modes in turns spreads that drift over all of them instead of charging
it to the mode whose block it fell in. Mode 5 runs its rounds after, on its own cluster.

This process is set up as ``octoarm sweep`` sets up its own: 64-bit floats and one CPU device
per core, over which the serial and batched modes split their probe times, batched runs and
probe pairs (the cluster's workers have one device each).

Prints the machine, the load average before and after each mode, and a
Markdown table of points per minute and the ratio to serial; checks that
every mode's combined dataset equals the serial one (largest relative
difference of ``K``); writes ``benchmarks/results/sweep.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import tempfile
import time
from pathlib import Path

import jax
import numpy as np
import xarray as xr

import octoarm

octoarm.enable_x64()
octoarm.use_all_cpu_cores()  # this process as the command line sets it up: a CPU device per core
from octoarm.sweeps.engine import run_sweep
from octoarm.sweeps.spec import parse_sweep

QUANTITIES = ["K", "tangential_stiffness", "perpendicular_stiffness", "size"]


def sweep_of(segments: int, duration_s: float, travel_times, tip_widths):
    """The reaching sweep of a small arm: (travel time) x (tip width), its probe map at 5 times."""
    length = 0.012 * segments
    base = {
        "arm.n_segments": segments, "arm.length_m": length, "arm.width_base_m": 0.012,
        "arm.width_tip_m": 0.008, "initial.straight_length_m": 0.010,
        "initial.bend_angle_deg": 90.0, "initial.radius_m": 0.02,
        "simulation.duration_s": duration_s, "simulation.rtol": 1e-4,
        "study.reaching.probe_dt_s": duration_s / 4, "study.reaching.figure1_time_s": 0.0,
    }
    return parse_sweep({"base": {"run": "reaching", "set": base},
                        "axes": {"activation.travel_time_s": list(travel_times),
                                 "arm.width_tip_m": list(tip_widths)},
                        "summary": {"quantities": QUANTITIES}})


def load() -> str:
    return " ".join(f"{v:.2f}" for v in os.getloadavg())


def warm_up(label, warm, folder: Path, executor=None, batch_size=None) -> float:
    """Run the warm-up sweep ``warm`` of a mode (its compilation); its seconds."""
    t0 = time.perf_counter()
    run_sweep(warm, folder / f"{label}-warm", executor, progress=False, figures=False,
              batch_size=batch_size)
    return time.perf_counter() - t0


def timed_round(label, sweep, folder: Path, k: int, executor=None, batch_size=None):
    """Time round ``k`` of ``sweep`` in a mode (into a fresh folder, every point computed);
    ``(seconds, the combined dataset's path)``."""
    t0, c0 = time.perf_counter(), time.process_time()
    result = run_sweep(sweep, folder / f"{label}-{k}", executor, progress=False, figures=False,
                       batch_size=batch_size)
    wall = time.perf_counter() - t0
    CORES_BUSY.setdefault(label, []).append((time.process_time() - c0) / wall)
    assert result.summary["computed"] == len(sweep.points), result.summary
    return wall, result.dataset_path


#: Per mode and round: this process's CPU seconds over the round's wall seconds (the cores it
#: kept busy; for a cluster mode only the client's share).
CORES_BUSY: dict[str, list[float]] = {}


def row_of(label, n_points: int, walls, warm_s: float, load_before: str) -> dict:
    """A mode's row: the median of its rounds, points per minute, warm-up, load; printed."""
    wall = float(np.median(walls))
    row = {"mode": label, "points": n_points, "wall_s": wall,
           "round_walls_s": list(walls), "points_per_minute": 60.0 * n_points / wall,
           "warm_up_s": warm_s, "load_before": load_before, "load_after": load(),
           "this_process_cores_busy": float(np.median(CORES_BUSY.get(label, [np.nan])))}
    print(f"{label}: {wall:.2f} s median of {len(walls)} "
          f"({', '.join(f'{w:.2f}' for w in walls)}; {row['points_per_minute']:.1f} points/min), "
          f"warm-up {warm_s:.1f} s; this process kept {row['this_process_cores_busy']:.2f} "
          f"cores busy; load {row['load_before']} -> {row['load_after']}", flush=True)
    return row


def one_thread_client(cache: Path):
    """A 2-worker LocalCluster whose workers cap XLA at one CPU thread (``single_thread``)."""
    from distributed import Client, LocalCluster

    from octoarm.sweeps.cluster import OctoarmWorkerSetup

    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                           dashboard_address=None)
    client = Client(cluster)
    client.register_plugin(OctoarmWorkerSetup(str(cache), single_thread=True))
    return client


def in_turns(attr: str, run, repeats: int) -> dict[str, float]:
    """Median seconds of ``run()`` with ``octoarm.io.netcdf``'s engine ``attr`` (``WRITER`` or
    ``READER``) netCDF-C, and with it unknown so that h5netcdf (the fallback, the engine
    before) does the work, in turns; the two medians and their ratio."""
    from octoarm.io import netcdf

    chosen = getattr(netcdf, attr)
    times: dict[str, list[float]] = {"netcdf4": [], "h5netcdf": []}
    try:
        for _ in range(repeats):
            for engine in times:
                setattr(netcdf, attr, engine if engine == "netcdf4" else "no-such-engine")
                t0 = time.perf_counter()
                run()
                times[engine].append(time.perf_counter() - t0)
    finally:
        setattr(netcdf, attr, chosen)
    out = {f"{k}_s": float(np.median(v)) for k, v in times.items()}
    out["ratio"] = out["h5netcdf_s"] / out["netcdf4_s"]
    return out


def encode_times(path: Path, repeats: int = 7) -> dict:
    """Seconds to encode one point's result (``octoarm.io.netcdf._encode``: the checks, the
    netCDF bytes and the dataset they decode to) by netCDF-C and by h5netcdf (:func:`in_turns`)."""
    from octoarm.io import netcdf

    ds = netcdf.read_dataset(path)
    out = in_turns("WRITER", lambda: netcdf._encode(ds, None, ()), repeats)
    out["variables"] = len(ds.variables)
    print(f"encoding one point's result ({out['variables']} variables): netCDF-C "
          f"{out['netcdf4_s']:.3f} s, h5netcdf {out['h5netcdf_s']:.3f} s ({out['ratio']:.1f}x)",
          flush=True)
    return out


def rerun_times(sweep, folder: Path, repeats: int = 5) -> dict:
    """Seconds to rerun the finished sweep in ``folder`` (nothing computed: every point's result
    checked and read back, combined and written), its results read by netCDF-C and by h5netcdf
    (:func:`in_turns`)."""

    def rerun():
        result = run_sweep(sweep, folder, progress=False, figures=False)
        assert result.submitted == 0, result.summary

    out = in_turns("READER", rerun, repeats)
    print(f"rerunning the finished sweep (nothing computed): netCDF-C {out['netcdf4_s']:.2f} s, "
          f"h5netcdf {out['h5netcdf_s']:.2f} s ({out['ratio']:.1f}x)", flush=True)
    return out


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--segments", type=int, default=3, help="arm segments (default 3)")
    parser.add_argument("--duration", type=float, default=0.2, help="reach duration, s")
    parser.add_argument("--no-cluster-batch", action="store_true",
                        help="skip mode 4 (2 batches of 8 on the cluster)")
    parser.add_argument("--rounds", type=int, default=5,
                        help="timed sweeps per mode, the modes in turns; the median is reported")
    args = parser.parse_args()
    print(f"octoarm {octoarm.__version__}, jax {jax.__version__}, {platform.machine()}, "
          f"{os.cpu_count()} cores; load average {load()}", flush=True)
    sweep = sweep_of(args.segments, args.duration, [0.1, 0.2, 0.3, 0.4],
                     [0.005, 0.006, 0.007, 0.008])
    warm = sweep_of(args.segments, args.duration, [0.15, 0.25, 0.35, 0.45],
                    [0.0055, 0.0065, 0.0075, 0.0085])
    print(f"sweep: the reaching study of a {args.segments}-segment arm over {args.duration} s, "
          f"16 points (4 travel times x 4 tip widths)", flush=True)
    folder = Path(tempfile.mkdtemp(prefix="bench_sweep_"))
    cache = folder / "jax_cache"
    octoarm.enable_compile_cache(cache)
    rows, paths = [], {}
    try:
        n = args.rounds
        from octoarm.sweeps.cluster import close, local_client

        load_before = load()
        t0 = time.perf_counter()
        client = local_client(2, compile_cache=cache)
        start_s = time.perf_counter() - t0
        try:
            executor = client.get_executor()
            modes = [("serial", None, None), ("batch", None, 16), ("cluster", executor, None)]
            if not args.no_cluster_batch:
                modes.append(("cluster+batch", executor, 8))
            warm_s = {label: warm_up(label, warm, folder, ex, bs) for label, ex, bs in modes}
            print("warm-ups: " + ", ".join(f"{k} {v:.1f} s" for k, v in warm_s.items()),
                  flush=True)
            walls = {label: [] for label, _, _ in modes}
            for k in range(n):  # the modes in turns (module docstring)
                for label, ex, bs in modes:
                    wall, paths[label] = timed_round(label, sweep, folder, k, ex, bs)
                    walls[label].append(wall)
            for label, _, _ in modes:
                rows.append(row_of(label, len(sweep.points), walls[label], warm_s[label],
                                   load_before))
            rows[2]["cluster_start_s"] = start_s
        finally:
            close(client)
        # 5. the cluster with XLA capped at one thread per worker (OctoarmWorkerSetup's
        # single_thread): no idle pool threads spinning against the other worker, at the price
        # of another rounding of K than the serial sweep's (cluster.py's docstring)
        client = one_thread_client(cache)
        try:
            label, load_before = "cluster, 1 XLA thread", load()
            ex = client.get_executor()
            warm_s = warm_up(label, warm, folder, ex)
            walls = []
            for k in range(n):
                wall, paths[label] = timed_round(label, sweep, folder, k, ex)
                walls.append(wall)
            rows.append(row_of(label, len(sweep.points), walls, warm_s, load_before))
        finally:
            close(client)
        ref = xr.open_dataset(paths["serial"], engine="h5netcdf").load()
        for row in rows:
            ds = xr.open_dataset(paths[row["mode"]], engine="h5netcdf").load()
            row["K_max_relative_difference_to_serial"] = float(
                np.max(np.abs(ds["K"].values - ref["K"].values)) / np.max(np.abs(ref["K"].values)))
        encode = encode_times(next((folder / "serial-0" / "points").glob("*/reaching.nc")))
        rerun = rerun_times(sweep, folder / "serial-0")
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    serial = rows[0]["points_per_minute"]
    for row in rows:
        row["ratio_to_serial"] = row["points_per_minute"] / serial
        # the serial round and this mode's round of the same turn, one after the other
        row["ratio_to_serial_per_round"] = [
            s / w for s, w in zip(rows[0]["round_walls_s"], row["round_walls_s"])]
    print("\n| mode | wall (s) | points/min | ratio to serial | ratio per round (median) | "
          "warm-up (s) | K vs serial | load before -> after |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['mode']} | {r['wall_s']:.2f} | {r['points_per_minute']:.1f} | "
              f"{r['ratio_to_serial']:.2f} | {np.median(r['ratio_to_serial_per_round']):.2f} | "
              f"{r['warm_up_s']:.1f} | "
              f"{r['K_max_relative_difference_to_serial']:.1e} | {r['load_before']} -> "
              f"{r['load_after']} |")
    out = Path(__file__).parent / "results"
    out.mkdir(exist_ok=True)
    payload = {"segments": args.segments, "duration_s": args.duration,
               "machine": f"{platform.machine()}, {os.cpu_count()} cores", "rows": rows,
               "encode_one_point": encode, "rerun_finished_sweep": rerun}
    (out / "sweep.json").write_text(json.dumps(payload, indent=2))


if __name__ == "__main__":
    main()
