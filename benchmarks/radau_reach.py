"""Reference trajectory of the default reach by SciPy's Radau IIA at rtol 1e-10 (atol 1e-13).

Run: ``.venv/bin/python benchmarks/radau_reach.py [--end 1.5]`` (slow: minutes).

The right-hand side is octoarm's compiled acceleration of the default reaching configuration
(the same equations as ``simulate``), with its exact Jacobian (``jax.jacfwd``). Writes the
states at the configuration's output times up to ``--end`` to
``benchmarks/results/radau_reach.npz`` (times, states (T, 2n), wall time, load), which
``bench_simulate.py`` compares the simulator's trajectories against at t <= 0.2 s and at the
end, where the reach is not sensitive (issue 22).
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from scipy.integrate import solve_ivp

import octoarm  # noqa: F401
from _baseline import setup_octoarm

setup_octoarm()  # x64 and every core, as the command line sets them
from _baseline import reaching_config
from octoarm.io.config import build_run, parse_config
from octoarm.sim.simulate import arm_acceleration_fn

RTOL, ATOL = 1e-10, 1e-13


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--end", type=float, default=1.5)
    args = ap.parse_args(argv)
    params, state0, schedule, times = build_run(parse_config(reaching_config()))
    times = times[times <= args.end + 1e-12]
    acc = arm_acceleration_fn(params, schedule)
    y0 = np.asarray(state0.flat())
    n = y0.size // 2

    @jax.jit
    def rhs(t, y):
        return jnp.concatenate([y[n:], acc(t, y[:n], y[n:])])

    jac = jax.jit(jax.jacfwd(rhs, argnums=1))
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    sol = solve_ivp(
        lambda t, y: np.asarray(rhs(t, y)),
        (times[0], times[-1]),
        y0,
        method="Radau",
        t_eval=times,
        rtol=RTOL,
        atol=ATOL,
        jac=lambda t, y: np.asarray(jac(t, y)),
    )
    wall = time.perf_counter() - t0
    assert sol.success, sol.message
    out = Path(__file__).with_name("results") / "radau_reach.npz"
    out.parent.mkdir(exist_ok=True)
    np.savez(
        out,
        times=sol.t,
        states=sol.y.T,
        wall_s=wall,
        nfev=sol.nfev,
        load=load0,
        rtol=RTOL,
        atol=ATOL,
    )
    print(
        f"Radau rtol {RTOL} to {times[-1]} s: {wall:.0f} s, {sol.nfev} evaluations, load {load0:.1f} "
        f"-> {out}"
    )


if __name__ == "__main__":
    main()
