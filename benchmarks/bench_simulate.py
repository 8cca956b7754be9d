"""Simulator benchmark: simulated arm-seconds per wall-second, batched, against the NumPy reference.

Run: ``.venv/bin/python benchmarks/bench_simulate.py [--quick]`` (``make bench``).

For arms of N = 10, 20, 40 segments the reaching motion (bent posture,
travelling wave) is integrated for a short horizon from t = 0 by octoarm's
compiled Rodas4 (default rtol 1e-6), as one copy and as vmapped batches, and
by the plain-NumPy reference (scipy ``solve_ivp`` BDF on the NumPy
right-hand side, finite-difference Jacobian) in the same run. Compile time is
measured apart (first call minus second call). The trajectory error of
octoarm at these settings is measured against scipy Radau at rtol 1e-10 on
the same (JAX) equations with the exact Jacobian. Prints a Markdown table and
writes ``benchmarks/results/simulate.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from scipy.integrate import solve_ivp

import octoarm

octoarm.enable_x64()
octoarm.use_all_cpu_cores()  # as the command line does
from octoarm.model.params import tapered_arm
from octoarm.model.posture import bent_state
from octoarm.reference import numpy_arm
from octoarm.sim.schedules import TravellingWave
from octoarm.sim.simulate import advance, arm_acceleration_fn, default_control


def _octoarm_batch(params, schedule, y0, horizon, batch, control):
    ys = jnp.tile(y0, (batch, 1))
    targets = jnp.asarray([horizon])

    @eqx.filter_jit
    def run(ys):
        return jax.vmap(lambda y: advance(params, schedule, None, 0.0, y, targets, control.h_initial,
                                          control))(ys)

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


def _reference(n, y0_pos, horizon):
    arm = numpy_arm.build_tapered_arm(n)
    params = tapered_arm(n)
    wave = TravellingWave.build(params)
    act = jax.jit(lambda t: wave(t))
    act_fn = lambda t: np.asarray(act(t))  # noqa: E731
    pos0 = np.asarray(y0_pos)
    t0 = time.perf_counter()
    res = numpy_arm.simulate(arm, pos0, np.zeros_like(pos0), act_fn, np.array([0.0, horizon]),
                             method="BDF", rtol=1e-6, atol=1e-9)
    return time.perf_counter() - t0, res


def _radau_error(params, schedule, y0, horizon, y_end):
    acc = jax.jit(arm_acceleration_fn(params, schedule))
    n = y0.shape[0] // 2

    @jax.jit
    def rhs(t, y):
        return jnp.concatenate([y[n:], acc(t, y[:n], y[n:])])

    jac = jax.jit(jax.jacfwd(rhs, argnums=1))
    sol = solve_ivp(lambda t, y: np.asarray(rhs(t, y)), (0.0, horizon), np.asarray(y0), method="Radau",
                    rtol=1e-10, atol=1e-13, jac=lambda t, y: np.asarray(jac(t, y)))
    ref = sol.y[:, -1]
    pos_err = np.abs(y_end[:n] - ref[:n]).max() / np.abs(ref[:n]).max()
    return float(pos_err)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="N = 20 only, batches 1 and 17")
    ap.add_argument("--horizon", type=float, default=0.01, help="simulated seconds per copy")
    ap.add_argument("--rtol", type=float, default=1e-6)
    args = ap.parse_args(argv)
    sizes = [20] if args.quick else [10, 20, 40]
    batches = [1, 17] if args.quick else [1, 17, 340, 3400]
    rows = []
    print(f"octoarm {octoarm.__version__}, jax {jax.__version__}, numpy {np.__version__}, "
          f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores")
    for n in sizes:
        params = tapered_arm(n)
        schedule = TravellingWave.build(params)
        state0 = bent_state(params)
        y0 = state0.flat()
        control = default_control(params, rtol=args.rtol)
        ref_wall, ref_res = _reference(n, state0.positions, args.horizon)
        ref_rate = args.horizon / ref_wall
        y_end = None
        for b in batches:
            horizon = args.horizon if b <= 340 else args.horizon / 10
            out, wall, compile_s, steps = _octoarm_batch(params, schedule, y0, horizon, b, control)
            if y_end is None:
                y_end = out[0]
            rate = b * horizon / wall
            rows.append(dict(n_segments=n, batch=b, horizon_s=horizon, wall_s=wall, compile_s=compile_s,
                             arm_s_per_wall_s=rate, steps_per_s=steps / wall,
                             speedup_vs_numpy=rate / ref_rate, numpy_arm_s_per_wall_s=ref_rate))
            print(f"N={n:3d} batch={b:5d} horizon={horizon:.4f}s wall={wall:8.2f}s compile={compile_s:6.1f}s "
                  f"arm-s/wall-s={rate:9.4f} steps/s={steps / wall:10.0f} x NumPy={rate / ref_rate:8.1f}",
                  flush=True)
        err = _radau_error(params, schedule, y0, args.horizon, y_end)
        for r in rows:
            if r["n_segments"] == n:
                r["relative_position_error_vs_radau"] = err
        print(f"N={n}: relative position error vs Radau(rtol 1e-10) at t = {args.horizon} s: {err:.2e}; "
              f"NumPy reference: {ref_rate:.5f} arm-s/wall-s ({ref_res.get('nfev', 'n/a')} RHS evaluations)")
    out = Path(__file__).with_name("results")
    out.mkdir(exist_ok=True)
    (out / "simulate.json").write_text(json.dumps(rows, indent=2))
    print("\n| N | batch | arm-s / wall-s | steps / s | compile (s) | x NumPy reference | rel. error vs Radau |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['n_segments']} | {r['batch']} | {r['arm_s_per_wall_s']:.4f} | {r['steps_per_s']:.0f} | "
              f"{r['compile_s']:.1f} | {r['speedup_vs_numpy']:.1f} | {r['relative_position_error_vs_radau']:.1e} |")


if __name__ == "__main__":
    main()
