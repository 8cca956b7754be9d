"""What a lockstep ``vmap`` of the integrator buys per copy on XLA CPU, part by part.

Run: ``.venv/bin/python benchmarks/profile_batch.py [--copies 170] [--reps 20]``.

Until e3120cd, ``simulate_batch`` stepped its runs in lockstep inside one ``vmap``-ed loop
(the batched benchmark of ``bench_simulate.py``, 340 reaches at N = 20 split over two CPU
devices: ``--copies`` = 170 per device); it now runs them one after another (``lax.map``).
This is the measurement behind that. Each part of a Rodas4 step (the vector field, the exact
Jacobian, the LU of the reduced stage matrix, one stage solve, the six stages, one whole
step) is compiled alone, as the package compiles its kernels (:func:`octoarm.runtime.kernel`),
for one copy and ``vmap``-ed over the copies, and run inside one ``fori_loop`` on one device.
Each part is also ``lax.map``-ed over the copies (one copy after another in one compiled
loop, as ``simulate_batch`` now runs them). Prints microseconds per copy for each, and the
load. A gain below 1 means the batch costs more per copy than one copy alone. Under ``vmap``
the stage solves here are one batched LAPACK call (one program on one device, which cannot
deadlock).
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp

import octoarm  # noqa: F401
from _baseline import setup_octoarm

setup_octoarm()
from octoarm.model.params import tapered_arm
from octoarm.model.posture import bent_state
from octoarm.sim import integrators as ig
from octoarm.sim.integrators import one_lapack_thread
from octoarm.sim.schedules import TravellingWave
from octoarm.sim.simulate import advance, arm_acceleration_fn, arm_jacobian_fn, default_control
from profile_step import load, timed_loop  # the same timing loop, compiled as the package does


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--copies", type=int, default=170)
    ap.add_argument("--reps", type=int, default=20)
    args = ap.parse_args(argv)
    params = tapered_arm(20)
    wave = TravellingWave.build(params).kernel_form()
    control = default_control(params)
    y0 = bent_state(params).flat()
    out, _, _ = advance(params, wave, None, 0.0, y0, jnp.asarray([0.005]), control.h_initial,
                        control)
    y = out[-1]  # 5 ms into the reach from rest, inside the batched benchmark's 10 ms
    t = jnp.asarray(0.005)
    n = y.shape[0] // 2
    acc = arm_acceleration_fn(params, wave)
    jac_fn = arm_jacobian_fn(params, wave)
    hh = jnp.asarray(1e-4)
    dfdt = jnp.zeros_like(y)

    def matrix_of(x):  # one LAPACK call per matrix under vmap, as the split batch did
        return ig.rosenbrock_matrix_from_jacobian(jac_fn(t, x[:n], x[n:]), hh,
                                                  lu_factor=ig.lu_factor_each)

    jac0 = jac_fn(t, y[:n], y[n:])
    parts = {
        "vector field f": lambda x: acc(t, x[:n], x[n:]),
        "exact Jacobian": lambda x: jac_fn(t, x[:n], x[n:]),
        "LU of the reduced stage matrix": lambda x: ig.rosenbrock_matrix_from_jacobian(
            jac0 + x[0], hh, lu_factor=ig.lu_factor_each).lu[0],
        "one stage solve": lambda x: matrix_of(y).solve(x),
        "six stages (6 f + 6 solves)": lambda x: ig.rodas4_stages(acc, t, x, hh, matrix_of(y),
                                                                   dfdt)[0],
        "whole Rodas4 step": lambda x: ig.rodas4_step(acc, t, x, hh, jac_fn=jac_fn)[0],
    }
    batch = jnp.tile(y, (args.copies, 1)) * (1.0 + 1e-9 * jnp.arange(args.copies)[:, None])
    print(f"N = 20, {args.copies} copies on one device, jax {jax.__version__}, {load()}")
    print(f"{'part':40s} {'one copy (us)':>14s} {'vmap, per copy':>15s} {'gain':>6s} "
          f"{'lax.map, per copy':>18s}")
    rows = []
    with one_lapack_thread():
        for name, fn in parts.items():
            one = timed_loop(fn, y, 10 * args.reps)
            many = timed_loop(jax.vmap(fn), batch, args.reps) / args.copies
            mapped = timed_loop(lambda xs, fn=fn: jax.lax.map(fn, xs), batch,
                                args.reps) / args.copies
            rows.append((name, one, many, mapped))
            print(f"{name:40s} {1e6 * one:14.1f} {1e6 * many:15.1f} {one / many:6.2f} "
                  f"{1e6 * mapped:18.1f}  ({load()})", flush=True)


if __name__ == "__main__":
    main()
