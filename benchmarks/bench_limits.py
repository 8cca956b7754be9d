"""Exact-limit benchmark: the small-force limit of the whole reaching map against the 16-direction estimator.

Run: ``.venv/bin/python benchmarks/bench_limits.py``.

1. Simulates the reach (default configuration) and keeps the state at 100
   times 0, 0.015, ..., 1.485 s (as ``bench_probes.py``; timed apart).
2. The exact small-force limit (:func:`octoarm.stiffness.linear.linear_response_stiffness`,
   2 forward-mode tangents per site through the shared-matrix probe run) for
   the 100 times x 20 sites: a first call on one chunk of times (compilation
   included), a first whole map (it compiles the post-processing of 100
   times, about 0.5 s), then the whole map again, timed after compilation.
   Importing octoarm gives JAX one CPU device per core and the map splits
   each chunk's times over them; the same map is also timed in a second
   process with one device (``JAX_NUM_CPU_DEVICES=1``) for the ratio.
3. The 16-direction estimator (:func:`octoarm.stiffness.probe.measure_stiffness`,
   17 runs per site) on the same states in the same run: a first call on one
   time (compilation), then the whole map.
4. The instantaneous and relaxed limits (:mod:`octoarm.stiffness.limits`) of the
   same map, first call on one time, then the whole map.
5. Agreement: the largest relative difference between the small-force limit
   and the 16-direction estimate at F_ext = 0.01 N (O(F_ext^2)) over the sites
   whose muscles are activated (mean activation > 0.5; an unactivated site's
   stiffness is near zero and its relative difference meaningless). The largest
   differences are at the thin tip just after the wave has activated it, where
   0.01 N is beyond the linear range (the 16-direction fit's minor-eigenvalue
   error is 60-140 % there); the table gives the 99th percentile and the median
   too.

Prints the machine, the load average (the machine may be shared) and a
Markdown table; writes ``benchmarks/results/limits.json``, or
``limits_openblas<N>.json`` when run with ``OPENBLAS_NUM_THREADS=<N>`` set: on
a shared machine OpenBLAS's threads spin against other processes and the
estimator's multi-right-hand-side triangular solves (LAPACK, one per stage
for every pushed copy) slow down several-fold; the small-force limit applies
its stage inverse as a matrix product in XLA and is barely affected.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import jax
import numpy as np

import octoarm

octoarm.enable_x64()
octoarm.use_all_cpu_cores()  # as the command line does
from octoarm.experiments.reaching import site_activation
from octoarm.io.config import build_control, build_run, packaged_config, parse_config
from octoarm.model.posture import ArmState
from octoarm.sim.simulate import simulate
from octoarm.stiffness.interface import OctopusArmModel
from octoarm.stiffness.limits import instantaneous_limit, relaxed_limit
from octoarm.stiffness.linear import DEFAULT_TIME_CHUNK, linear_response_stiffness
from octoarm.stiffness.probe import ProbeSettings, measure_stiffness

N_TIMES = 100
ACTIVE = 0.5


def _take(states, acts, idx):
    return ArmState(states.positions[idx], states.velocities[idx]), acts[idx]


def _timed(fn):
    t0 = time.perf_counter()
    out = fn()
    jax.block_until_ready(jax.tree_util.tree_leaves(out))
    return out, time.perf_counter() - t0


def _time_limit_map(model, states, acts, sites):
    """(result, first call on one chunk, first whole map, whole map after compilation) (s)."""
    chunk = np.arange(DEFAULT_TIME_CHUNK)
    _, first = _timed(lambda: linear_response_stiffness(model, *_take(states, acts, chunk), sites))
    # a first whole map compiles the rest (the (T, S) post-processing of T = 100 times)
    _, map_first = _timed(lambda: linear_response_stiffness(model, states, acts, sites))
    lin, warm = _timed(lambda: linear_response_stiffness(model, states, acts, sites))
    return lin, first, map_first, warm


def _limit_map_on_one_device(states, acts) -> dict:
    """The same map timed in a second process with one CPU device (``JAX_NUM_CPU_DEVICES=1``)."""
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "states.npz"
        np.savez(path, positions=np.asarray(states.positions), velocities=np.asarray(states.velocities),
                 activations=np.asarray(acts))
        env = dict(os.environ, JAX_NUM_CPU_DEVICES="1")
        out = subprocess.run([sys.executable, __file__, "--one-device-map", str(path)], env=env,
                             check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def _one_device_map(path: str) -> None:
    data = np.load(path)
    params, _, _, _ = build_run(parse_config(packaged_config("reaching")))
    model = OctopusArmModel(params)
    states = ArmState(jax.numpy.asarray(data["positions"]), jax.numpy.asarray(data["velocities"]))
    _, first, _, warm = _time_limit_map(model, states, jax.numpy.asarray(data["activations"]),
                                        np.arange(model.n_sites))
    print(json.dumps({"devices": len(jax.devices()), "first_call_s": first, "map_s": warm}))


def main():
    threads = os.environ.get("OPENBLAS_NUM_THREADS")
    load = os.getloadavg()
    print(f"octoarm {octoarm.__version__}, jax {jax.__version__}, {platform.machine()}, "
          f"{os.cpu_count()} cores, load average {load[0]:.1f}")
    cfg = parse_config(packaged_config("reaching"))
    params, state0, schedule, _ = build_run(cfg)
    times = np.round(0.015 * np.arange(N_TIMES), 12)
    t0 = time.perf_counter()
    traj = simulate(params, state0, schedule, times, control=build_control(cfg, params))
    sim_wall = time.perf_counter() - t0
    print(f"nominal reach to {times[-1]} s: {sim_wall:.1f} s")
    states = ArmState(traj.positions, traj.velocities)
    acts = traj.activations
    model = OctopusArmModel(params)
    sites = np.arange(model.n_sites)
    lin, lin_first, lin_map_first, lin_warm = _time_limit_map(model, states, acts, sites)
    print(f"small-force limit map on {len(jax.devices())} CPU devices: first call ({DEFAULT_TIME_CHUNK} "
          f"times) {lin_first:.1f} s, first whole map {lin_map_first:.2f} s, whole map after "
          f"compilation {lin_warm:.2f} s")
    one_device = _limit_map_on_one_device(states, acts)
    print(f"same on one CPU device (a second process): first call {one_device['first_call_s']:.1f} s, "
          f"whole map after compilation {one_device['map_s']:.2f} s")

    settings = ProbeSettings()
    one = np.arange(1)
    _, est_first = _timed(lambda: measure_stiffness(model, *_take(states, acts, one), sites, settings,
                                                    progress=False).K)
    est, est_warm = _timed(lambda: measure_stiffness(model, states, acts, sites, settings,
                                                     progress=False))
    print(f"16-direction estimator: first call (1 time) {est_first:.1f} s, whole map {est_warm:.1f} s")

    _, inst_first = _timed(lambda: instantaneous_limit(model, *_take(states, acts, one), sites).K)
    _, inst_warm = _timed(lambda: instantaneous_limit(model, states, acts, sites).K)
    _, rel_first = _timed(lambda: relaxed_limit(model, *_take(states, acts, one), sites).K)
    _, rel_warm = _timed(lambda: relaxed_limit(model, states, acts, sites).K)

    active = site_activation(params, np.asarray(acts)) > ACTIVE
    k_lin = np.asarray(lin.stiffness())
    k_est = np.asarray(est.K)
    scale = np.abs(k_lin).max(axis=(-1, -2))
    diff = np.abs(k_est - k_lin).max(axis=(-1, -2)) / scale
    worst = np.unravel_index(np.argmax(np.where(active, diff, -1.0)), diff.shape)
    rows = {
        "map_times": N_TIMES,
        "map_sites": int(sites.size),
        "cpu_devices": len(jax.devices()),
        "small_force_limit_first_call_s": lin_first,
        "small_force_limit_first_map_s": lin_map_first,
        "small_force_limit_map_s": lin_warm,
        "small_force_limit_one_device_first_call_s": one_device["first_call_s"],
        "small_force_limit_one_device_map_s": one_device["map_s"],
        "speedup_devices_vs_one_device": one_device["map_s"] / lin_warm,
        "estimator_16_directions_first_call_s": est_first,
        "estimator_16_directions_map_s": est_warm,
        "speedup_small_force_vs_estimator": est_warm / lin_warm,
        "instantaneous_limit_first_call_s": inst_first,
        "instantaneous_limit_map_s": inst_warm,
        "relaxed_limit_first_call_s": rel_first,
        "relaxed_limit_map_s": rel_warm,
        "max_relative_K_difference_active_sites": float(diff[active].max()),
        "max_difference_at_time_s": float(times[worst[0]]),
        "max_difference_at_site": int(sites[worst[1]]),
        "p99_relative_K_difference_active_sites": float(np.percentile(diff[active], 99)),
        "median_relative_K_difference_active_sites": float(np.median(diff[active])),
        "nominal_simulation_s": sim_wall,
        "load_average_1min_at_start": load[0],
        "load_average_1min_at_end": os.getloadavg()[0],
        "openblas_num_threads": threads or "unset",
    }
    out = Path(__file__).with_name("results")
    out.mkdir(exist_ok=True)
    name = "limits.json" if threads is None else f"limits_openblas{threads}.json"
    (out / name).write_text(json.dumps(rows, indent=2))
    print("\n| quantity | value |\n|---|---|")
    for k, v in rows.items():
        print(f"| {k} | {v:.4g} |" if isinstance(v, float) else f"| {k} | {v} |")


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--one-device-map":
        _one_device_map(sys.argv[2])
    else:
        main()
