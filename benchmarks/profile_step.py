"""Where the time of one integrator step goes: a per-part profile of the default reach.

Run: ``.venv/bin/python benchmarks/profile_step.py [--n-segments 20] [--reps 400]``.

Each part of a Rodas4 step (the vector field, the exact Jacobian, the LU of
the reduced stage matrix, a stage solve, the six stages, df/dt, one whole
step) is compiled alone and run ``reps`` times inside one ``fori_loop`` (the
input nudged by the loop counter so that nothing is hoisted), so the time per
call excludes Python dispatch. The state is the default reach's (tapered
arm, bent posture, wave) at t = 0.3 s, mid-reach. The whole adaptive step
(``advance``, with step control) is timed on the reach from 0.3 s, and the
Python around ``simulate`` as its wall time minus the compiled integration
calls. Prints the machine load with every figure.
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

setup_octoarm()  # x64 and every core, as the command line sets them
from octoarm.model.forces import _pressure_solve, unconstrained_parts
from octoarm.model.params import tapered_arm
from octoarm.model.posture import bent_state
from octoarm.runtime import kernel
from octoarm.sim import integrators as ig
from octoarm.sim.schedules import TravellingWave
from octoarm.sim.simulate import (
    advance,
    arm_acceleration_fn,
    arm_jacobian_fn,
    default_control,
    simulate,
)


def load() -> str:
    return "load %.2f" % os.getloadavg()[0]


def timed_loop(fn, x0, reps):
    """Seconds per call of ``fn(x) -> array`` inside one compiled fori_loop of ``reps`` calls.

    Compiled as the package compiles its kernels (:func:`octoarm.runtime.kernel`, XLA's loop
    emitters), not with ``jax.jit``'s defaults. The two gave the same times within the noise
    (0.95-1.12x for the Jacobian, the LU, the six stages and the whole step; medians of 7
    rounds in turns), but the profile should measure the code the package runs."""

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
    ap.add_argument("--n-segments", type=int, default=20)
    ap.add_argument("--reps", type=int, default=400)
    args = ap.parse_args(argv)
    n_seg, reps = args.n_segments, args.reps
    params = tapered_arm(n_seg)
    wave = TravellingWave.build(params)
    control = default_control(params)
    y0 = bent_state(params).flat()
    out, h, _ = advance(
        params, wave.kernel_form(), None, 0.0, y0, jnp.asarray([0.3]), control.h_initial, control
    )
    y = out[-1]
    t = jnp.asarray(0.3)
    n = y.shape[0] // 2
    shape = params.rest_positions.shape
    acc = arm_acceleration_fn(params, wave)
    jac_fn = arm_jacobian_fn(params, wave)
    hh = jnp.asarray(1e-4)
    jac = jac_fn(t, y[:n], y[n:])
    matrix = ig.rosenbrock_matrix_from_jacobian(jac, hh)
    dfdt = jnp.zeros_like(y)
    act = wave(t)

    parts = {
        "vector field f (one acceleration)": lambda x: acc(t, x[:n], x[n:]),
        "  muscles, drag, area terms (unconstrained_parts)": lambda x: unconstrained_parts(
            params, x[:n].reshape(shape), x[n:].reshape(shape), act, jnp.zeros(shape)
        )[-1],
        "  pressure solve (tridiagonal, 4 rhs)": lambda x: _pressure_solve(
            params,
            jnp.broadcast_to(x[: 8 * n_seg].reshape(n_seg, 4, 2), (n_seg, 4, 2)) + 1.0,
            jnp.ones((n_seg, 4)) + x[0],
        ),
        "exact Jacobian (acceleration_jacobian)": lambda x: jac_fn(t, x[:n], x[n:]),
        "jax.jacfwd Jacobian (for comparison)": lambda x: jax.jacfwd(
            lambda z: acc(t, z[:n], z[n:])
        )(x),
        "LU of the reduced stage matrix": lambda x: ig.rosenbrock_matrix_from_jacobian(
            jac + x[0], hh
        ).lu[0],
        "one stage solve (lu_solve)": lambda x: matrix.solve(x),
        "six stages (6 f + 6 solves)": lambda x: ig.rodas4_stages(acc, t, x, hh, matrix, dfdt)[0],
        "df/dt (jvp in t)": lambda x: jax.jvp(
            lambda tt: acc(tt, x[:n], x[n:]), (t,), (jnp.ones_like(t),)
        )[1],
        "whole Rodas4 step": lambda x: ig.rodas4_step(acc, t, x, hh, jac_fn=jac_fn)[0],
    }
    print(f"N = {n_seg} (state {2 * n}), jax {jax.__version__}, {os.cpu_count()} cores, {load()}")
    rows = []
    for name, fn in parts.items():
        s = timed_loop(fn, y, reps)
        rows.append((name, s))
        print(f"{name:55s} {1e6 * s:9.1f} us   ({load()})", flush=True)

    # the adaptive loop itself (step + control) on the reach from 0.3 s to 0.35 s
    kform = wave.kernel_form()
    targets = jnp.asarray([0.35])
    res = advance(params, kform, None, 0.3, y, targets, h, control)
    jax.block_until_ready(res[0])
    t0 = time.perf_counter()
    res = advance(params, kform, None, 0.3, y, targets, h, control)
    jax.block_until_ready(res[0])
    wall = time.perf_counter() - t0
    st = res[2]
    attempts = int(st.n_accepted) + int(st.n_rejected)
    print(
        f"adaptive loop (advance) 0.3-0.35 s: {attempts} attempts ({int(st.n_rejected)} rejected), "
        f"{1e6 * wall / attempts:.1f} us per attempt ({load()})"
    )

    # Python around the compiled integration: simulate on 0.3-0.35 s at 5 ms outputs
    from octoarm.model.posture import ArmState

    s0 = ArmState.from_flat(y, shape)
    times = 0.3 + 0.005 * np.arange(11)
    simulate(params, s0, wave, times, progress=False)
    t0 = time.perf_counter()
    calls = []
    real_advance = advance

    import octoarm.sim.simulate as sm

    def timed_advance(*a, **k):
        t1 = time.perf_counter()
        r = real_advance(*a, **k)
        jax.block_until_ready(r)
        calls.append(time.perf_counter() - t1)
        return r

    sm.advance = timed_advance
    try:
        t0 = time.perf_counter()
        tr = simulate(params, s0, wave, times, progress=False)
        total = time.perf_counter() - t0
    finally:
        sm.advance = real_advance
    print(
        f"simulate 0.3-0.35 s (10 outputs): {total:.3f} s wall, of which {sum(calls):.3f} s in "
        f"advance ({tr.n_accepted_steps} + {tr.n_rejected_steps} steps); Python and diagnostics "
        f"{total - sum(calls):.3f} s ({load()})"
    )


if __name__ == "__main__":
    main()
