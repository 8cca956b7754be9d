"""Where the default reach's integration steps go: every step attempt of the adaptive loop, logged.

Run: ``.venv/bin/python benchmarks/reach_steps.py [--variant none|fp-smooth|fv-wide] [--t-end 1.5]``.

A copy of :func:`octoarm.sim.integrators.integrate_adaptive`'s integral controller (the
default: safety 0.9, factors 0.2-5, no growth on or right after a rejection, step ceiling
0.01 s) runs the default reach (``configs/reaching.toml``) to ``--t-end`` without landing on
output times, and records each attempt's step size, acceptance, scaled error norm and the
state component with the largest scaled error. It prints the accepted and rejected steps per
0.1 s with the median accepted step, where the rejected steps' largest errors are (position or
velocity, boundary), the quantiles of the rejected steps' errors, and how much the step had
grown into each rejection that followed an accepted step (issue 19).

``--variant`` changes the model for this measurement only, to test what causes the rejections:
``fp-smooth`` rounds off the placeholder passive curve's kink at lambda = 1 (the stretch
max(lambda - 1, 0) becomes softplus(200 (lambda - 1))/200); ``fv-wide`` widens the
force-velocity law's C^1 blends tenfold (0.02 to 0.2 in v*), which also changes the damping.
Neither is octoarm's model.
"""

from __future__ import annotations

import argparse
import collections
import os
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import octoarm

MAX_ATTEMPTS = 60_000


def build(variant: str):
    """The default reach's acceleration, Jacobian, initial state and step control."""
    from octoarm.model import muscle
    from octoarm.sim.schedules import as_schedule
    from octoarm.sim.simulate import arm_acceleration_fn, arm_jacobian_fn, default_control

    params, state0, schedule, _ = octoarm.build_run(octoarm.load_config("configs/reaching.toml"))
    if variant == "fv-wide":
        params = eqx.tree_at(lambda p: p.muscle_law.fv_smoothing, params, jnp.asarray(0.2))
    elif variant == "fp-smooth":
        def passive(self, lam):
            stretch = jax.nn.softplus(200.0 * (lam - 1.0)) / 200.0
            k = self.passive_shape
            return (jnp.exp(k * stretch / self.active_half_width) - 1.0) / (jnp.exp(k) - 1.0)

        muscle.PlaceholderCurves.passive = passive  # this process only
    sch = as_schedule(params, schedule).kernel_form()
    return (arm_acceleration_fn(params, sch), arm_jacobian_fn(params, sch),
            jnp.asarray(state0.flat()), default_control(params), params)


def run(acc, jac, y0, ctrl, t_end: float):
    """Every attempt of the integral controller from 0 to ``t_end``: (h, accepted, worst, error)."""
    from octoarm.sim import integrators as ig

    @jax.jit
    def loop(y0):
        def cond(c):
            return (c[0] < t_end) & (c[4] < MAX_ATTEMPTS)

        def body(c):
            t, y, h, rej, k, log_h, log_a, log_w, log_e = c
            h_try = jnp.minimum(h, t_end - t)
            y_new, err = ig.rodas4_step(acc, t, y, h_try, jac_fn=jac)
            enorm, ratio = ig._error_norm(err, y, y_new, ctrl)
            accept = jnp.isfinite(enorm) & (enorm <= 1.0)
            fac = jnp.clip(ctrl.safety * jnp.maximum(enorm, ig.ERROR_FLOOR) ** (-1 / ig.ORDER),
                           ctrl.fac_min, ctrl.fac_max)
            fac = jnp.where(rej | ~accept, jnp.minimum(fac, 1.0), fac)
            return (jnp.where(accept, t + h_try, t), jnp.where(accept, y_new, y),
                    jnp.minimum(h_try * fac, ctrl.h_max), ~accept, k + 1,
                    log_h.at[k].set(h_try), log_a.at[k].set(accept),
                    log_w.at[k].set(jnp.argmax(jnp.abs(ratio))), log_e.at[k].set(enorm))

        init = (jnp.float64(0.0), y0, jnp.asarray(ctrl.h_initial), jnp.bool_(False), 0,
                jnp.zeros(MAX_ATTEMPTS), jnp.zeros(MAX_ATTEMPTS, bool),
                jnp.zeros(MAX_ATTEMPTS, int), jnp.zeros(MAX_ATTEMPTS))
        return jax.lax.while_loop(cond, body, init)

    with ig.one_lapack_thread():
        out = jax.block_until_ready(loop(y0))
    k = int(out[4])
    return tuple(np.asarray(a)[:k] for a in out[5:])


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variant", choices=("none", "fp-smooth", "fv-wide"), default="none")
    ap.add_argument("--t-end", type=float, default=1.5, help="simulated time, s")
    args = ap.parse_args()
    octoarm.enable_x64()
    print(f"variant {args.variant}; load {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    acc, jac, y0, ctrl, params = build(args.variant)
    t0 = time.perf_counter()
    h, acc_, worst, err = run(acc, jac, y0, ctrl, args.t_end)
    print(f"{acc_.sum()} accepted + {(~acc_).sum()} rejected steps to {args.t_end} s "
          f"({time.perf_counter() - t0:.1f} s with compilation)")
    t_at = np.concatenate([[0.0], np.cumsum(np.where(acc_, h, 0.0))])[:-1]
    for lo in np.arange(0.0, args.t_end - 1e-12, 0.1):
        m = (t_at >= lo) & (t_at < lo + 0.1)
        ha = h[m & acc_]
        print(f"  t {lo:.1f}-{lo + 0.1:.1f} s: {int((m & acc_).sum()):6d} accepted, "
              f"{int((m & ~acc_).sum()):5d} rejected, median accepted step "
              f"{np.median(ha) * 1e6 if ha.size else 0:.0f} us")
    n = params.rest_positions.size
    rej = ~acc_
    kinds = collections.Counter(np.where(worst[rej] < n, "position", "velocity"))
    boundaries = collections.Counter(((worst[rej] % n) // 4).tolist())
    total = max(int(rej.sum()), 1)
    print(f"rejected steps' largest error: {dict(kinds)}; by boundary (share): "
          + ", ".join(f"{b}: {c / total:.0%}" for b, c in boundaries.most_common(6)))
    q = np.quantile(err[rej], [0.25, 0.5, 0.75, 0.9, 0.99])
    print("rejected steps' scaled error, quantiles 25/50/75/90/99 %: "
          + ", ".join(f"{v:.3g}" for v in q))
    idx = np.flatnonzero(rej)
    idx = idx[idx > 0]
    after = idx[acc_[idx - 1]]
    growth = h[after] / h[after - 1]
    print(f"{after.size / total:.0%} of the rejections followed an accepted step; the step had "
          f"grown by a median factor {np.median(growth):.3f} into them")


if __name__ == "__main__":
    main()
