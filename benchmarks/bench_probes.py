"""Probe benchmark: the standard reaching probe map against the baseline code, and the NumPy loop.

Run: ``.venv/bin/python benchmarks/bench_probes.py [--numpy]`` (``make bench``).

1. Simulates the reach (default configuration, current code) and saves the state at 100
   times 0, 0.015, ..., 1.485 s (timed apart; not part of the map).
2. The whole map (100 times x 20 sites x 17 runs: 16 pushed runs per site and one unpushed run
   per time shared by its 20 sites) by ``measure_stiffness``, in a fresh process with no
   compile cache: first call (compilation included; issue 19's target is under 30 s) and
   second call, for the current code and the baseline commit ``f2a6f1d`` in the same run, on
   the same states; the largest K difference between the two.
3. One probe time on a small arm (N = 4, every site): the first and the second call, current
   against baseline (issue 19: the baseline padded one time up to its chunk of times).
4. ``--numpy``: a one-probe-at-a-time loop over the plain-NumPy reference (scipy BDF on the
   NumPy right-hand side, activation held, the probe force as an external load) for the 17
   runs of two (time, site) pairs; its rate is extrapolated to the map, and its K compared with
   octoarm's at the same pairs.

Prints the machine and load with every figure, a Markdown table, and writes
``benchmarks/results/probes.json``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from _baseline import probe_interval_s, load, machine, measure_in_process, measurement_main

HERE = Path(__file__).resolve()
RESULTS = HERE.with_name("results")
N_TIMES = 100
PAIRS = [(8, 7), (60, 3)]  # (time index, site) probed by the NumPy loop


# ----------------------------------------------------------------------------- measurements


def measure_map(states_file: str, save: str) -> dict:
    """The reaching probe map on saved states: first call (compilation included), second call."""
    from _baseline import reaching_config
    from octoarm.io.config import build_run, parse_config
    from octoarm.model.posture import ArmState
    from octoarm.stiffness.interface import OctopusArmModel
    from octoarm.stiffness.probe import ProbeSettings, measure_stiffness

    params, _, _, _ = build_run(parse_config(reaching_config()))
    d = np.load(states_file)
    states = ArmState(jnp.asarray(d["positions"]), jnp.asarray(d["velocities"]))
    model = OctopusArmModel(params)
    sites = np.arange(model.n_sites)
    t0 = time.perf_counter()
    field = measure_stiffness(
        model, states, jnp.asarray(d["activations"]), sites, ProbeSettings(), progress=False
    )
    jax.block_until_ready(field.K)
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    field = measure_stiffness(
        model, states, jnp.asarray(d["activations"]), sites, ProbeSettings(), progress=False
    )
    jax.block_until_ready(field.K)
    warm = time.perf_counter() - t0
    np.save(save, np.asarray(field.K))
    return dict(first_call_s=first, warm_s=warm, runs=int(len(d["positions"]) * len(sites) * 17))


def measure_single_time() -> dict:
    """One probe time, every site, on a small arm (N = 4): first and second call."""
    from octoarm.model.params import tapered_arm
    from octoarm.model.posture import ArmState, BentPosture, bent_state
    from octoarm.stiffness.interface import OctopusArmModel
    from octoarm.stiffness.probe import ProbeSettings, measure_stiffness

    n = 4
    extra = {}
    try:  # the static force the baseline had (its only one); the current default differs (issue 16)
        from octoarm.model.options import StaticPressureLoad

        extra["static_pressure_load"] = StaticPressureLoad.WITH_EXTERNAL
    except ImportError:
        pass
    params = tapered_arm(n, length_m=0.048, width_base_m=0.015, width_tip_m=0.012, gravity=0.0,
                         **extra)
    state = bent_state(
        params, BentPosture(straight_length_m=0.012, radius_m=0.02, bend_angle_deg=40.0)
    )
    states = ArmState(state.positions[None], state.velocities[None])
    act = jnp.full((1, 3 * n + 1), 0.6)
    model = OctopusArmModel(params)
    walls = []
    for _ in range(3):
        t0 = time.perf_counter()
        field = measure_stiffness(model, states, act, np.arange(n), ProbeSettings(), progress=False)
        jax.block_until_ready(field.K)
        walls.append(time.perf_counter() - t0)
    return dict(first_call_s=walls[0], warm_s=min(walls[1:]), K=np.asarray(field.K[0]).tolist())


MEASUREMENTS = {"map": measure_map, "single_time": measure_single_time}


# ----------------------------------------------------------------------------- NumPy loop


def numpy_probe(arm, pos, vel, act, site, settings):
    """17 one-at-a-time NumPy reference runs at one (state, site): returns K (2, 2) and wall time."""
    from octoarm.reference import numpy_arm
    from octoarm.stiffness.fit import fit_stiffness
    from octoarm.stiffness.probe import probe_directions

    boundary = site + 1
    act_fn = lambda t: act  # noqa: E731
    # the clamped base nodes carry round-off motion (~1e-18 m/s) from the stage solves
    pos, vel = pos.copy(), vel.copy()
    pos[0] = arm.rest_positions[0]
    vel[0] = 0.0

    def run(force):
        ext = np.zeros_like(pos)
        ext[boundary, :, :] = force  # each node gets F_ext (ForceSplit.EACH)
        res = numpy_arm.simulate(
            arm,
            pos,
            vel,
            act_fn,
            np.array([0.0, probe_interval_s(settings)]),
            method="BDF",
            rtol=1e-9,
            atol=1e-13,
            external=ext,
        )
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


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--numpy", action="store_true", help="also the one-at-a-time NumPy loop")
    args = ap.parse_args(argv)
    from _baseline import reaching_config, setup_octoarm
    from octoarm.io.config import build_control, build_run, parse_config
    from octoarm.sim.simulate import simulate
    from octoarm.stiffness.probe import ProbeSettings

    setup_octoarm()  # x64 (the configuration is checked in 64-bit floats) and every core

    print(f"machine: {machine()}; {load()}", flush=True)
    RESULTS.mkdir(exist_ok=True)
    cfg = parse_config(reaching_config())
    params, state0, schedule, _ = build_run(cfg)
    times = np.round(0.015 * np.arange(N_TIMES), 12)
    t0 = time.perf_counter()
    traj = simulate(
        params, state0, schedule, times, control=build_control(cfg, params), progress=False
    )
    sim_wall = time.perf_counter() - t0
    print(
        f"nominal reach to {times[-1]} s: {sim_wall:.1f} s ({traj.n_accepted_steps} steps; {load()})"
    )
    states_file = RESULTS / "probe_states.npz"
    np.savez(
        states_file,
        times=times,
        positions=np.asarray(traj.positions),
        velocities=np.asarray(traj.velocities),
        activations=np.asarray(traj.activations),
    )

    rows = {"machine": machine(), "nominal_simulation_s": sim_wall}
    ks = {}
    for baseline in (True, False):
        tag = "baseline" if baseline else "current"
        r = measure_in_process(
            HERE,
            "map",
            dict(states_file=str(states_file), save=str(RESULTS / f"probe_K_{tag}.npy")),
            baseline,
        )
        ks[tag] = np.load(RESULTS / f"probe_K_{tag}.npy")
        rows[f"map_{tag}"] = r
        print(
            f"probe map ({r['code']}): first call {r['first_call_s']:.1f} s (compilation included, no "
            f"cache), second call {r['warm_s']:.1f} s, {r['runs']} runs; {r['load_before']}",
            flush=True,
        )
    scale = np.abs(ks["baseline"]).max(axis=(-1, -2), keepdims=True)
    rows["map_max_relative_K_difference_current_vs_baseline"] = float(
        np.max(np.abs(ks["current"] - ks["baseline"]) / scale)
    )
    rows["map_speedup_first_call"] = (
        rows["map_baseline"]["first_call_s"] / rows["map_current"]["first_call_s"]
    )
    rows["map_speedup_warm"] = rows["map_baseline"]["warm_s"] / rows["map_current"]["warm_s"]
    for baseline in (True, False):
        tag = "baseline" if baseline else "current"
        r = measure_in_process(HERE, "single_time", {}, baseline)
        rows[f"single_time_{tag}"] = r
        print(
            f"one probe time, N = 4 ({r['code']}): first call {r['first_call_s']:.2f} s, second call "
            f"{r['warm_s']:.3f} s; {r['load_before']}",
            flush=True,
        )
    rows["single_time_speedup_warm"] = (
        rows["single_time_baseline"]["warm_s"] / rows["single_time_current"]["warm_s"]
    )
    k_b = np.asarray(rows["single_time_baseline"]["K"])
    k_c = np.asarray(rows["single_time_current"]["K"])
    rows["single_time_max_relative_K_difference"] = float(
        np.abs(k_c - k_b).max() / np.abs(k_b).max()
    )

    if args.numpy:
        from octoarm.reference import numpy_arm

        k_cur = ks["current"]
        arm = numpy_arm.build_tapered_arm(params.n_segments)
        ref_walls, k_err = [], []
        for ti, site in PAIRS:
            k_ref, wall = numpy_probe(
                arm,
                np.asarray(traj.positions[ti]),
                np.asarray(traj.velocities[ti]),
                np.asarray(traj.activations[ti]),
                site,
                ProbeSettings(),
            )
            ref_walls.append(wall)
            k_err.append(float(np.abs(k_cur[ti, site] - k_ref).max() / np.abs(k_ref).max()))
            print(
                f"t = {times[ti]:.3f} s, site {site}: NumPy K = {k_ref.ravel()}, octoarm K = "
                f"{k_cur[ti, site].ravel()}, max rel. diff {k_err[-1]:.2e}, NumPy loop {wall:.1f} s"
            )
        ref_rate = 17 * len(PAIRS) / sum(ref_walls)
        runs = rows["map_current"]["runs"]
        rows.update(
            numpy_loop_runs_per_s=ref_rate,
            numpy_loop_map_estimate_s=runs / ref_rate,
            speedup_warm_vs_numpy=(runs / rows["map_current"]["warm_s"]) / ref_rate,
            max_relative_K_difference_vs_numpy=max(k_err),
        )
    (RESULTS / "probes.json").write_text(json.dumps(rows, indent=2))
    b, c = rows["map_baseline"], rows["map_current"]
    sb, sc = rows["single_time_baseline"], rows["single_time_current"]
    print("\n| quantity | baseline f2a6f1d | current | ratio |\n|---|---|---|---|")
    print(
        f"| probe map, first call incl. compilation (s) | {b['first_call_s']:.1f} | {c['first_call_s']:.1f} | "
        f"{rows['map_speedup_first_call']:.2f}x |"
    )
    print(
        f"| probe map, second call (s) | {b['warm_s']:.1f} | {c['warm_s']:.1f} | "
        f"{rows['map_speedup_warm']:.2f}x |"
    )
    print(
        f"| one probe time N = 4, second call (s) | {sb['warm_s']:.3f} | {sc['warm_s']:.3f} | "
        f"{rows['single_time_speedup_warm']:.1f}x |"
    )
    print(
        f"| one probe time N = 4, first call (s) | {sb['first_call_s']:.1f} | {sc['first_call_s']:.1f} | "
        f"{sb['first_call_s'] / sc['first_call_s']:.1f}x |"
    )
    print(
        f"max relative K difference current vs baseline: map "
        f"{rows['map_max_relative_K_difference_current_vs_baseline']:.1e}, single time "
        f"{rows['single_time_max_relative_K_difference']:.1e}"
    )


if __name__ == "__main__":
    if not measurement_main(MEASUREMENTS):
        main()
