"""Where the time of a lockstep batched step goes: issue 19's batched run, part by part.

Run: ``.venv/bin/python benchmarks/profile_batch.py [--copies 170] [--reps 20]``.

The batched benchmark (``bench_simulate.py``: 340 copies of the reach from rest, N = 20)
splits its copies over the two CPU devices, so each device steps ``--copies`` = 170 of them in
one ``vmap``-ed loop, solving one matrix per LAPACK call (``per_matrix``). Each part of that
step (the vector field, the exact Jacobian, the LU of the reduced stage matrices, one stage
solve, the six stages, one whole Rodas4 step) is compiled alone for the batch, as the package
compiles its kernels (:func:`octoarm.runtime.kernel`), and run ``--reps`` times inside one
``fori_loop`` on one device. Prints microseconds per copy for each part, beside the single-copy
figure of the same part measured in the same run (so the batch's gain per part shows), and the
load.
"""

from __future__ import annotations

import argparse
import functools
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

import octoarm  # noqa: F401
from _baseline import setup_octoarm

setup_octoarm()
from octoarm.model.params import tapered_arm
from octoarm.model.posture import bent_state
from octoarm.runtime import kernel
from octoarm.sim import integrators as ig
from octoarm.sim.integrators import one_lapack_thread
from octoarm.sim.schedules import TravellingWave
from octoarm.sim.simulate import advance, arm_acceleration_fn, arm_jacobian_fn, default_control


def load() -> str:
    return "load %.2f" % os.getloadavg()[0]


def timed_loop(fn, x0, reps):
    """Seconds per call of ``fn(x)`` inside one compiled fori_loop (input nudged per iteration)."""

    @functools.partial(kernel, jit=jax.jit)
    def many(x):
        def body(i, acc):
            out = fn(x + 1e-16 * i.astype(x.dtype) * jnp.ones_like(x))
            return acc + jnp.sum(out) * 1e-30

        return jax.lax.fori_loop(0, reps, body, jnp.zeros((), x.dtype))

    jax.block_until_ready(many(x0))
    best = np.inf
    for _ in range(3):
        t0 = time.perf_counter()
        jax.block_until_ready(many(x0))
        best = min(best, time.perf_counter() - t0)
    return best / reps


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

    def matrix_of(x):
        m = ig.rosenbrock_matrix_from_jacobian(jac_fn(t, x[:n], x[n:]), hh,
                                               lu_factor=ig.lu_factor_each)
        return ig.EachRosenbrockMatrix(m.lu, m.a_q, m.alpha)

    jac0 = jac_fn(t, y[:n], y[n:])

    def inverse_of(x):
        return ig.InverseRosenbrockMatrix.of(matrix_of(x))

    parts = {
        "vector field f": lambda x: acc(t, x[:n], x[n:]),
        "exact Jacobian": lambda x: jac_fn(t, x[:n], x[n:]),
        "LU of the reduced stage matrix": lambda x: ig.rosenbrock_matrix_from_jacobian(
            jac0 + x[0], hh, lu_factor=ig.lu_factor_each).lu[0],
        "one stage solve": lambda x: matrix_of(y).solve(x),
        "six stages (6 f + 6 solves)": lambda x: ig.rodas4_stages(acc, t, x, hh, matrix_of(y),
                                                                   dfdt)[0],
        "LU and its explicit inverse (lu_inverse)": lambda x: ig.lu_inverse(
            ig.rosenbrock_matrix_from_jacobian(jac0 + x[0], hh, lu_factor=ig.lu_factor_each).lu),
        "one stage solve by the inverse": lambda x: inverse_of(y).solve(x),
        "six stages by the inverse": lambda x: ig.rodas4_stages(acc, t, x, hh, inverse_of(y),
                                                                 dfdt)[0],
        "Jacobian and df/dt (rodas4_derivatives)": lambda x: ig.rodas4_derivatives(
            acc, t, x, jac_fn=jac_fn)[0],
        "step from given derivatives (LU + stages)": lambda x: ig.rodas4_step_from(
            acc, t, x, hh, jac0, dfdt, per_matrix=True)[0],
        "whole Rodas4 step": lambda x: ig.rodas4_step(acc, t, x, hh, jac_fn=jac_fn,
                                                      per_matrix=True)[0],
    }
    batch = jnp.tile(y, (args.copies, 1)) * (1.0 + 1e-9 * jnp.arange(args.copies)[:, None])
    print(f"N = 20, {args.copies} copies on one device, jax {jax.__version__}, {load()}")
    print(f"{'part':40s} {'one copy (us)':>14s} {'batched, per copy (us)':>24s} {'gain':>6s}")
    rows = []
    with one_lapack_thread():
        for name, fn in parts.items():
            one = timed_loop(fn, y, 10 * args.reps)
            many = timed_loop(jax.vmap(fn), batch, args.reps) / args.copies
            rows.append((name, one, many))
            print(f"{name:40s} {1e6 * one:14.1f} {1e6 * many:24.1f} {one / many:6.2f}  ({load()})",
                  flush=True)


if __name__ == "__main__":
    main()
