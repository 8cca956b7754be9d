"""Simulator benchmark: issue 19's targets against the baseline code, and the scaling table.

Run: ``.venv/bin/python benchmarks/bench_simulate.py [--quick] [--no-table]`` (``make bench``).

Targets (each measured in a fresh process, for the current code and for the baseline commit
``f2a6f1d``'s code in the same run, see ``_baseline.py``):

1. one default reach (tapered arm N = 20, bent posture, wave; 1.5 s, output every 5 ms) by
   ``simulate``: first call (compilation included) and second call (after compilation),
   accepted and rejected steps; the trajectory against SciPy Radau at rtol 1e-10
   (``results/radau_reach.npz`` from ``radau_reach.py``) at t <= 0.2 s and at 1.5 s, and
   against the baseline's trajectory;
2. batched simulation, N = 20, 340 copies of the reach from rest for 10 ms: simulated
   arm-seconds per wall-second, with the relative position error against Radau (rtol 1e-10);
   the current code splits the copies over the CPU devices (``advance_batch_split``, the path of
   ``simulate_batch``), the baseline ``vmap``-s them on one;
3. the N = 40 row that caught the slowdown of issue 19: one copy, 5 ms of the reach, steps
   per second with one BLAS thread (as ``simulate`` runs) and with OpenBLAS's default threads,
   against N = 20 in the same process (the cost per step should grow about as the LU, ~6x,
   not 30x).

The scaling table (``--no-table`` skips it): simulated arm-seconds per wall-second and steps
per second for N = 10, 20, 40 and batches of 1, 17, 340, 3400 copies (compile time apart),
against the plain-NumPy reference in the same run, with the trajectory error against SciPy
Radau at rtol 1e-10. Prints the machine, versions and load with every figure, Markdown
tables, and writes ``benchmarks/results/simulate.json`` and ``simulate_targets.json``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import time
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from scipy.integrate import solve_ivp

from _baseline import load, machine, measure_in_process, measurement_main

HERE = Path(__file__).resolve()
RESULTS = HERE.with_name("results")
SENSITIVE_AFTER_S = 0.2  # the reach is not sensitive before this time (issue 22)


def _one_blas_thread():
    """The current code's BLAS limit (absent in the baseline: a no-op there)."""
    from octoarm.sim import integrators

    return getattr(integrators, "one_lapack_thread", contextlib.nullcontext)()


def _split_devices(batch) -> int:
    """CPU devices the current code splits a batch over (1: the baseline, or no split)."""
    try:
        from octoarm.batching import time_sharding
        from octoarm.sim.simulate import advance_batch_split  # noqa: F401
    except ImportError:
        return 1
    sharding = time_sharding()
    n = 1 if sharding is None else sharding.num_devices
    return n if n > 1 and batch % n == 0 else 1


def _octoarm_batch(params, schedule, y0, horizon, batch, control):
    from octoarm.sim.simulate import advance

    ys = jnp.tile(y0, (batch, 1))
    targets = jnp.asarray([horizon])

    if _split_devices(batch) > 1:  # the library's batched path: the copies split over devices
        from octoarm.batching import stack
        from octoarm.sim.simulate import advance_batch_split

        p_b, s_b, c_b = (stack([x] * batch) for x in (params, schedule, control))
        t0_b = jnp.zeros(batch)
        targets_b = jnp.tile(targets, (batch, 1))
        h0_b = jnp.full(batch, control.h_initial)

        def run(ys):
            return advance_batch_split(p_b, s_b, None, t0_b, ys, targets_b, h0_b, c_b)
    else:
        @eqx.filter_jit
        def run(ys):
            return jax.vmap(
                lambda y: advance(params, schedule, None, 0.0, y, targets, control.h_initial,
                                  control)
            )(ys)

    with _one_blas_thread():
        t0 = time.perf_counter()
        out, _, stats = run(ys)
        jax.block_until_ready(out)
        first = time.perf_counter() - t0
        t0 = time.perf_counter()
        out, _, stats = run(ys)
        jax.block_until_ready(out)
        wall = time.perf_counter() - t0
    steps = int(np.asarray(stats.n_accepted).sum() + np.asarray(stats.n_rejected).sum())
    return np.asarray(out)[:, -1], wall, max(first - wall, 0.0), steps


def _reach_setup(n_segments=20):
    from octoarm.model.params import tapered_arm
    from octoarm.model.posture import bent_state
    from octoarm.sim.schedules import TravellingWave
    from octoarm.sim.simulate import default_control

    params = tapered_arm(n_segments)
    schedule = TravellingWave.build(params)
    schedule = schedule.kernel_form() if hasattr(schedule, "kernel_form") else schedule
    state0 = bent_state(params)
    return params, schedule, state0, default_control(params)


def _radau_end(params, schedule, y0, horizon):
    """State at ``horizon`` by SciPy Radau (rtol 1e-10, atol 1e-13) on the same equations."""
    from octoarm.sim.simulate import arm_acceleration_fn

    acc = jax.jit(arm_acceleration_fn(params, schedule))
    n = y0.shape[0] // 2

    @jax.jit
    def rhs(t, y):
        return jnp.concatenate([y[n:], acc(t, y[:n], y[n:])])

    jac = jax.jit(jax.jacfwd(rhs, argnums=1))
    sol = solve_ivp(
        lambda t, y: np.asarray(rhs(t, y)),
        (0.0, horizon),
        np.asarray(y0),
        method="Radau",
        rtol=1e-10,
        atol=1e-13,
        jac=lambda t, y: np.asarray(jac(t, y)),
    )
    return sol.y[:, -1]


def _relative_position_error(y_end, ref):
    n = ref.shape[0] // 2
    return float(np.abs(y_end[..., :n] - ref[:n]).max() / np.abs(ref[:n]).max())


# ----------------------------------------------------------------------------- measurements
# Each runs in its own process, on the current or the baseline code (public API of both).


def measure_reach(save: str) -> dict:
    """One default reach by simulate: first call, then the call after compilation."""
    from _baseline import reaching_config
    from octoarm.io.config import build_control, build_run, parse_config
    from octoarm.sim.simulate import simulate

    cfg = parse_config(reaching_config())
    params, state0, schedule, times = build_run(cfg)
    control = build_control(cfg, params)
    t0 = time.perf_counter()
    simulate(params, state0, schedule, times, control=control, progress=False)
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    traj = simulate(params, state0, schedule, times, control=control, progress=False)
    warm = time.perf_counter() - t0
    np.savez(
        save,
        times=np.asarray(traj.times),
        positions=np.asarray(traj.positions),
        velocities=np.asarray(traj.velocities),
    )
    return dict(
        first_call_s=first,
        after_compilation_s=warm,
        accepted=traj.n_accepted_steps,
        rejected=traj.n_rejected_steps,
        max_area_error=traj.max_area_error,
    )


def measure_batch(n_segments: int, batch: int, horizon: float) -> dict:
    """``batch`` copies of the reach from rest for ``horizon`` s, vmapped over ``advance``."""
    params, schedule, state0, control = _reach_setup(n_segments)
    out, wall, compile_s, steps = _octoarm_batch(
        params, schedule, state0.flat(), horizon, batch, control
    )
    return dict(
        n_segments=n_segments,
        batch=batch,
        horizon_s=horizon,
        wall_s=wall,
        compile_s=compile_s,
        steps=steps,
        arm_s_per_wall_s=batch * horizon / wall,
        devices=_split_devices(batch),
        steps_per_s=steps / wall,
        y_end=out[0].tolist(),
    )


def measure_threads(horizon: float) -> dict:
    """Steps per second of one copy at N = 20 and N = 40, with one BLAS thread and with the default."""
    from octoarm.sim.simulate import advance

    rows = {}
    for n in (20, 40):
        params, schedule, state0, control = _reach_setup(n)
        targets = jnp.asarray([horizon])

        def run():
            out, _, st = advance(
                params, schedule, None, 0.0, state0.flat(), targets, control.h_initial, control
            )
            jax.block_until_ready(out)
            return int(st.n_accepted) + int(st.n_rejected)

        run()
        for label, ctx in (
            ("one_thread", _one_blas_thread),
            ("default_threads", contextlib.nullcontext),
        ):
            best = np.inf
            for _ in range(3):
                with ctx():
                    t0 = time.perf_counter()
                    steps = run()
                    best = min(best, time.perf_counter() - t0)
            rows[f"N{n}_{label}_steps_per_s"] = steps / best
            rows[f"N{n}_{label}_load"] = load()
    return rows


MEASUREMENTS = dict(reach=measure_reach, batch=measure_batch, threads=measure_threads)


# ----------------------------------------------------------------------------- the targets


def targets(quick: bool) -> dict:
    out = {"machine": machine()}
    print(f"machine: {out['machine']}; {load()}", flush=True)
    RESULTS.mkdir(exist_ok=True)

    # 1. one default reach
    reach = {}
    for baseline in (True, False):
        tag = "baseline" if baseline else "current"
        r = measure_in_process(
            HERE, "reach", dict(save=str(RESULTS / f"reach_{tag}.npz")), baseline
        )
        reach[tag] = r
        print(
            f"reach ({r['code']}): first call {r['first_call_s']:.1f} s, after compilation "
            f"{r['after_compilation_s']:.1f} s, {r['accepted']} accepted + {r['rejected']} rejected "
            f"steps ({100 * r['rejected'] / (r['accepted'] + r['rejected']):.1f} %), "
            f"{r['load_before']}",
            flush=True,
        )
    reach["speedup_after_compilation"] = (
        reach["baseline"]["after_compilation_s"] / reach["current"]["after_compilation_s"]
    )
    reach["accuracy"] = _reach_accuracy()
    out["reach"] = reach

    # 2. batched simulation N = 20 x 340 copies
    batch = 17 if quick else 340
    horizon = 0.01
    params, schedule, state0, _ = _reach_setup(20)
    ref = _radau_end(params, schedule, state0.flat(), horizon)
    rows = {}
    for baseline in (True, False):
        r = measure_in_process(
            HERE, "batch", dict(n_segments=20, batch=batch, horizon=horizon), baseline
        )
        r["relative_position_error_vs_radau"] = _relative_position_error(
            np.asarray(r.pop("y_end")), ref
        )
        rows["baseline" if baseline else "current"] = r
        print(
            f"batched N=20 x {batch} ({r['code']}, split over {r.get('devices', 1)} "
            f"device(s)): {r['arm_s_per_wall_s']:.3f} arm-s/wall-s "
            f"({r['wall_s']:.2f} s for {horizon} s, compile {r['compile_s']:.1f} s), rel. position "
            f"error vs Radau {r['relative_position_error_vs_radau']:.1e}, {r['load_before']}",
            flush=True,
        )
    rows["speedup"] = rows["current"]["arm_s_per_wall_s"] / rows["baseline"]["arm_s_per_wall_s"]
    out["batched"] = rows

    # 3. the N = 40 row (current code: one BLAS thread against the default threads)
    thr = measure_in_process(HERE, "threads", dict(horizon=0.005), False)
    thr["N40_thread_speedup"] = (
        thr["N40_one_thread_steps_per_s"] / thr["N40_default_threads_steps_per_s"]
    )
    thr["N40_over_N20_cost_per_step"] = (
        thr["N20_one_thread_steps_per_s"] / thr["N40_one_thread_steps_per_s"]
    )
    print(
        f"N=40 one copy: {thr['N40_one_thread_steps_per_s']:.0f} steps/s with one BLAS thread, "
        f"{thr['N40_default_threads_steps_per_s']:.0f} with the default threads "
        f"({thr['N40_thread_speedup']:.1f}x); cost per step N=40 / N=20: "
        f"{thr['N40_over_N20_cost_per_step']:.1f}; {thr['load_before']}",
        flush=True,
    )
    out["n40"] = thr
    (RESULTS / "simulate_targets.json").write_text(json.dumps(out, indent=2))

    c, b = reach["current"], reach["baseline"]
    print("\n| target | baseline f2a6f1d | current | ratio |\n|---|---|---|---|")
    print(
        f"| one reach after compilation (s) | {b['after_compilation_s']:.1f} | "
        f"{c['after_compilation_s']:.1f} | {reach['speedup_after_compilation']:.2f}x |"
    )
    print(
        f"| reach steps accepted + rejected | {b['accepted']} + {b['rejected']} | "
        f"{c['accepted']} + {c['rejected']} | "
        f"{(b['accepted'] + b['rejected']) / (c['accepted'] + c['rejected']):.2f}x fewer |"
    )
    print(
        f"| batched N=20 x {batch}, arm-s / wall-s | {rows['baseline']['arm_s_per_wall_s']:.3f} | "
        f"{rows['current']['arm_s_per_wall_s']:.3f} | {rows['speedup']:.2f}x |"
    )
    return out


def _reach_accuracy() -> dict:
    """Current and baseline reach against Radau (rtol 1e-10) where the reach is not sensitive."""
    radau = RESULTS / "radau_reach.npz"
    cur = np.load(RESULTS / "reach_current.npz")
    base = np.load(RESULTS / "reach_baseline.npz")
    n = cur["positions"][0].size
    acc = {}

    def pos(d):
        return d["positions"].reshape(len(d["times"]), n)

    early = cur["times"] <= SENSITIVE_AFTER_S + 1e-12
    diff = np.abs(pos(cur) - pos(base)).max(axis=1)
    acc["current_vs_baseline_max_m_t<=0.2"] = float(diff[early].max())
    acc["current_vs_baseline_max_m_mid_reach"] = float(diff.max())
    acc["current_vs_baseline_time_of_max_s"] = float(cur["times"][diff.argmax()])
    acc["current_vs_baseline_end_m"] = float(diff[-1])
    if radau.exists():
        ref = np.load(radau)
        k = len(ref["times"])
        for tag, d in (("current", cur), ("baseline", base)):
            e = np.abs(pos(d)[:k] - ref["states"][:, :n]).max(axis=1)
            acc[f"{tag}_vs_radau_max_m_t<=0.2"] = float(e[early[:k]].max())
            if np.isclose(ref["times"][-1], d["times"][-1]):
                acc[f"{tag}_vs_radau_end_m"] = float(e[-1])
    print(
        "reach accuracy (max position difference, m): "
        + ", ".join(f"{k} {v:.2e}" for k, v in acc.items()),
        flush=True,
    )
    return acc


# ----------------------------------------------------------------------------- scaling table


def _reference(n, y0_pos, horizon):
    from octoarm.model.params import tapered_arm
    from octoarm.reference import numpy_arm
    from octoarm.sim.schedules import TravellingWave

    arm = numpy_arm.build_tapered_arm(n)
    params = tapered_arm(n)
    wave = TravellingWave.build(params)
    act = jax.jit(lambda t: wave(t))
    act_fn = lambda t: np.asarray(act(t))  # noqa: E731
    pos0 = np.asarray(y0_pos)
    t0 = time.perf_counter()
    res = numpy_arm.simulate(
        arm,
        pos0,
        np.zeros_like(pos0),
        act_fn,
        np.array([0.0, horizon]),
        method="BDF",
        rtol=1e-6,
        atol=1e-9,
    )
    return time.perf_counter() - t0, res


def table(quick: bool, horizon: float) -> list:
    sizes = [20] if quick else [10, 20, 40]
    batches = [1, 17] if quick else [1, 17, 340, 3400]
    rows = []
    for n in sizes:
        params, schedule, state0, control = _reach_setup(n)
        y0 = state0.flat()
        ref_wall, ref_res = _reference(n, state0.positions, horizon)
        ref_rate = horizon / ref_wall
        y_end = None
        for b in batches:
            h = horizon if b <= 340 else horizon / 10
            out, wall, compile_s, steps = _octoarm_batch(params, schedule, y0, h, b, control)
            if y_end is None:
                y_end = out[0]
            rate = b * h / wall
            rows.append(
                dict(
                    n_segments=n,
                    batch=b,
                    horizon_s=h,
                    wall_s=wall,
                    compile_s=compile_s,
                    arm_s_per_wall_s=rate,
                    steps_per_s=steps / wall,
                    speedup_vs_numpy=rate / ref_rate,
                    numpy_arm_s_per_wall_s=ref_rate,
                    load=load(),
                )
            )
            print(
                f"N={n:3d} batch={b:5d} horizon={h:.4f}s wall={wall:8.2f}s compile={compile_s:6.1f}s "
                f"arm-s/wall-s={rate:9.4f} steps/s={steps / wall:10.0f} x NumPy={rate / ref_rate:8.1f} "
                f"({load()})",
                flush=True,
            )
        err = _relative_position_error(y_end, _radau_end(params, schedule, y0, horizon))
        for r in rows:
            if r["n_segments"] == n:
                r["relative_position_error_vs_radau"] = err
        print(
            f"N={n}: relative position error vs Radau(rtol 1e-10) at t = {horizon} s: {err:.2e}; "
            f"NumPy reference: {ref_rate:.5f} arm-s/wall-s ({ref_res.get('nfev', 'n/a')} RHS evaluations)"
        )
    (RESULTS / "simulate.json").write_text(json.dumps(rows, indent=2))
    print(
        "\n| N | batch | arm-s / wall-s | steps / s | compile (s) | x NumPy reference | rel. error vs Radau "
        "| load |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['n_segments']} | {r['batch']} | {r['arm_s_per_wall_s']:.4f} | {r['steps_per_s']:.0f} | "
            f"{r['compile_s']:.1f} | {r['speedup_vs_numpy']:.1f} | "
            f"{r['relative_position_error_vs_radau']:.1e} | {r['load']} |"
        )
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument(
        "--quick", action="store_true", help="17 copies for the batch target; table N = 20 only"
    )
    ap.add_argument("--no-table", action="store_true", help="the targets only")
    ap.add_argument("--no-targets", action="store_true", help="the scaling table only")
    ap.add_argument(
        "--horizon", type=float, default=0.01, help="simulated seconds per copy (table)"
    )
    args = ap.parse_args(argv)
    from _baseline import setup_octoarm

    setup_octoarm()

    if not args.no_targets:
        targets(args.quick)
    if not args.no_table:
        table(args.quick, args.horizon)


if __name__ == "__main__":
    if not measurement_main(MEASUREMENTS):
        main()
