"""Probe benchmark: the standard reaching map (100 times x 20 sites x 17 runs) against the NumPy reference.

Run: ``.venv/bin/python benchmarks/bench_probes.py`` (``make bench``).

1. Simulates the reach (default configuration) and saves the state at 100
   times 0, 0.015, ..., 1.485 s (timed apart; not part of the map).
2. octoarm: measures the whole map with the batched engine (16 pushed runs
   per site and one unpushed run per time shared by its 20 sites, as 17
   runs per site), first call (compilation included) and second call.
3. Baseline: a one-probe-at-a-time loop over the plain-NumPy reference
   (scipy BDF on the NumPy right-hand side, activation held, the probe force
   as an external load) for the 17 runs of a few (time, site) pairs; its
   rate is extrapolated to the map. The K it gives is compared with
   octoarm's at the same pairs (an end-to-end check of the probe pipeline).

Prints a Markdown table and writes ``benchmarks/results/probes.json``.
"""

from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path

import jax
import numpy as np

import octoarm

octoarm.enable_x64()
octoarm.use_all_cpu_cores()  # as the command line does
from octoarm.io.config import build_control, build_run, packaged_config, parse_config
from octoarm.model.posture import ArmState
from octoarm.reference import numpy_arm
from octoarm.sim.simulate import simulate
from octoarm.stiffness.fit import fit_stiffness
from octoarm.stiffness.interface import OctopusArmModel
from octoarm.stiffness.probe import ProbeSettings, measure_stiffness, probe_directions

N_TIMES = 100
PAIRS = [(8, 7), (60, 3)]  # (time index, site) probed by the NumPy loop


def numpy_probe(arm, pos, vel, act, site, settings):
    """17 one-at-a-time NumPy reference runs at one (state, site): returns K (2, 2) and wall time."""
    boundary = site + 1
    act_fn = lambda t: act  # noqa: E731
    # the clamped base nodes carry round-off motion (~1e-18 m/s) from the stage solves
    pos, vel = pos.copy(), vel.copy()
    pos[0] = arm.rest_positions[0]
    vel[0] = 0.0

    def run(force):
        ext = np.zeros_like(pos)
        ext[boundary, :, :] = force  # each node gets F_ext (ForceSplit.EACH)
        res = numpy_arm.simulate(arm, pos, vel, act_fn, np.array([0.0, settings.interval_s]),
                                 method="BDF", rtol=1e-9, atol=1e-13, external=ext)
        end_pos, end_vel = res["pos"][-1], res["vel"][-1]
        f = numpy_arm.forces(arm, end_pos, end_vel, act, ext)
        static = f["muscle_elastic"] + f["gravity"] + f["pressure_static"]
        return end_pos[boundary].mean(axis=0), static[boundary].mean(axis=0)

    t0 = time.perf_counter()
    x0, f0 = run(np.zeros(2))
    dirs = np.asarray(probe_directions(settings.n_directions)) * settings.force_n
    dx, df = [], []
    for d in dirs:
        x, f = run(d)
        dx.append(x - x0)
        df.append(f - f0)
    wall = time.perf_counter() - t0
    fit = fit_stiffness(np.asarray(dx)[None], np.asarray(df)[None])
    return np.asarray(fit.K[0]), wall


def main():
    print(f"octoarm {octoarm.__version__}, jax {jax.__version__}, {platform.machine()}, "
          f"{os.cpu_count()} cores")
    cfg = parse_config(packaged_config("reaching"))
    params, state0, schedule, _ = build_run(cfg)
    times = np.round(0.015 * np.arange(N_TIMES), 12)
    t0 = time.perf_counter()
    traj = simulate(params, state0, schedule, times, control=build_control(cfg, params))
    sim_wall = time.perf_counter() - t0
    print(f"nominal reach to {times[-1]} s: {sim_wall:.1f} s ({traj.n_accepted_steps} steps)")
    states = ArmState(traj.positions, traj.velocities)
    model = OctopusArmModel(params)
    sites = np.arange(model.n_sites)
    settings = ProbeSettings()
    n_runs = N_TIMES * len(sites) * (settings.n_directions + 1)

    t0 = time.perf_counter()
    field = measure_stiffness(model, states, traj.activations, sites, settings, progress=False)
    jax.block_until_ready(field.K)
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    field = measure_stiffness(model, states, traj.activations, sites, settings, progress=False)
    jax.block_until_ready(field.K)
    warm = time.perf_counter() - t0

    arm = numpy_arm.build_tapered_arm(params.n_segments)
    ref_walls, k_err = [], []
    for ti, site in PAIRS:
        k_ref, wall = numpy_probe(arm, np.asarray(traj.positions[ti]), np.asarray(traj.velocities[ti]),
                                  np.asarray(traj.activations[ti]), site, settings)
        ref_walls.append(wall)
        k_oct = np.asarray(field.K[ti, site])
        k_err.append(float(np.abs(k_oct - k_ref).max() / np.abs(k_ref).max()))
        print(f"t = {times[ti]:.3f} s, site {site}: NumPy K = {k_ref.ravel()}, octoarm K = "
              f"{k_oct.ravel()}, max rel. diff {k_err[-1]:.2e}, NumPy loop {wall:.1f} s / 17 runs")
    ref_rate = 17 * len(PAIRS) / sum(ref_walls)
    rows = {
        "map_runs": n_runs,
        "octoarm_first_call_s": first,
        "octoarm_warm_s": warm,
        "octoarm_runs_per_s_warm": n_runs / warm,
        "octoarm_runs_per_s_first": n_runs / first,
        "numpy_loop_runs_per_s": ref_rate,
        "numpy_loop_map_estimate_s": n_runs / ref_rate,
        "speedup_warm": (n_runs / warm) / ref_rate,
        "speedup_first_call": (n_runs / first) / ref_rate,
        "max_relative_K_difference_vs_numpy": max(k_err),
        "nominal_simulation_s": sim_wall,
    }
    out = Path(__file__).with_name("results")
    out.mkdir(exist_ok=True)
    (out / "probes.json").write_text(json.dumps(rows, indent=2))
    print("\n| quantity | value |\n|---|---|")
    for k, v in rows.items():
        print(f"| {k} | {v:.4g} |")


if __name__ == "__main__":
    main()
