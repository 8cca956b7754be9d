"""The small-force limit of the paper's stiffness estimator, by forward-mode differentiation.

The perturbation estimate (:mod:`octoarm.stiffness.probe`) fits
-dF_k = K dx_k over 16 finite forces f_k. As F_ext -> 0 the probe responses
become linear in the force, dx_k = J_x f_k and dF_k = J_F f_k, with the 2x2
response matrices

    J_x = d x_site(end of probe) / d f,    J_F = d F_static,site(end of probe) / d f

of the very same probe computation, and the least-squares fit becomes exact:

    K_lin = - J_F J_x^-1

Two forward-mode directional derivatives (force along x and along y) through
the probe run give J_x and J_F without any fitting error (``jax.linearize``
of the batched probe run: one primal pass, two tangents). The finite
estimate converges to K_lin at second order in F_ext (the probe directions
come in opposite pairs; tests/test_stiffness_linear.py).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from octoarm.stiffness.interface import ProbeableModel
from octoarm.stiffness.probe import DEFAULT_DURATION_S, check_sites


class LinearResponse(eqx.Module):
    """Probe response matrices and the small-force stiffness. Shapes: T times, S sites, V variants."""

    J_x: Float[Array, "T S 2 2"]  # m/N: d x_site / d f (columns: force along x, along y)
    J_F: Float[Array, "T S V 2 2"]  # N/N: d F_static,site / d f, per static-force variant
    K: Float[Array, "T S V 2 2"]  # N/m: -J_F J_x^-1

    def stiffness(self, variant: int = 0) -> Float[Array, "T S 2 2"]:
        """K_lin (N/m) under the model's static-force definition ``variant``."""
        return self.K[..., variant, :, :]


@eqx.filter_jit
def _linear_one_time(model: ProbeableModel, state, activation, sites, duration_s):
    def outputs(forces):
        loads = jax.vmap(model.point_load)(sites, forces)
        _, ends = model.run_batch(state, activation, loads, duration_s)
        x = jax.vmap(model.site_point)(ends, sites)
        f = jax.vmap(lambda e, load, s: model.static_site_force_variants(e, activation, load, s))(
            ends, loads, sites
        )
        return x, f

    zeros = jnp.zeros((sites.shape[0], 2))
    _, push = jax.linearize(outputs, zeros)
    unit = jnp.eye(2)
    dx, df = jax.vmap(lambda d: push(jnp.broadcast_to(d, zeros.shape)))(unit)  # (2, S, 2), (2, S, V, 2)
    j_x = jnp.moveaxis(dx, 0, -1)  # (S, 2, 2)
    j_f = jnp.moveaxis(df, 0, -1)  # (S, V, 2, 2)
    k = -jnp.einsum("svij,sjk->svik", j_f, jnp.linalg.inv(j_x))
    return j_x, j_f, k


def linear_response_stiffness(
    model: ProbeableModel, states, activations, sites, duration_s: float = DEFAULT_DURATION_S
) -> LinearResponse:
    """The F_ext -> 0 limit of the perturbation estimate at every (time, site), exactly.

    Same arguments as :func:`octoarm.stiffness.probe.probe` (states and
    activations with a leading time axis); ``duration_s`` is dt_probe (s).
    One compiled function serves every time.
    """
    sites_np = check_sites(model, sites)
    if not (np.isfinite(duration_s) and duration_s > 0):
        raise ValueError(f"duration_s must be a finite number > 0, got {duration_s!r}")
    n_t = jax.tree_util.tree_leaves(states)[0].shape[0]
    dur = jnp.asarray(duration_s, dtype=jnp.float64)
    sites_j = jnp.asarray(sites_np)
    outs = []
    for i in range(n_t):
        state = jax.tree_util.tree_map(lambda a: a[i], states)
        act = jax.tree_util.tree_map(lambda a: a[i], activations)
        outs.append([np.asarray(r) for r in _linear_one_time(model, state, act, sites_j, dur)])
    j_x, j_f, k = (jnp.asarray(np.stack([o[j] for o in outs])) for j in range(3))
    return LinearResponse(j_x, j_f, k)
