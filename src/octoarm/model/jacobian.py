"""Exact Jacobian of the node accelerations, from the arm's banded linearisation.

qdd = M^-1 (f(y) + G(y)^T p(y)), with p solving S(y) p = b(y), y = (q, qd).
By the chain rule, with p_bar = p(y) held fixed,

    d qdd = M^-1 [ d(f + G^T p_bar) + G^T dp ],   dp = S^-1 d(b - S p_bar)

The two bracketed functions are *local*: the nodal part at boundary i depends
only on boundaries i-1..i+1 (muscles, drag and area gradients of the two
adjacent segments), the segment part k only on boundaries k-1..k+2.
:func:`octoarm.model.linearized.linearize_acceleration` holds them as banded
blocks, and :meth:`~octoarm.model.linearized.LinearizedAcceleration.apply`
evaluates d qdd for many tangent columns at once as banded stencils and one
product with a dense S^-1. The Jacobian is that map applied to the 2n unit tangents:
each of its stencils is then one wide vector loop over 2n = 8(N+1) columns,
cheaper on XLA CPU than recovering the local parts from 32 coloured
directional derivatives and scattering them into the dense matrix (the
decompression's gathers cost more than the 5x wider stencils). The result
equals ``jax.jacfwd`` of :func:`octoarm.model.forces.acceleration` to
rounding (tested), at a fraction of its cost.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

from octoarm.model.linearized import LinearizedAcceleration, linearize_acceleration
from octoarm.model.params import ArmParams


def acceleration_jacobian(
    params: ArmParams, pos, vel, activation, external=None
) -> Float[Array, "n 2n"]:
    """d qdd / d (q, qd) of the flattened state (n = 4(N+1)), exact (forward-mode AD)."""
    if external is None:
        external = jnp.zeros_like(pos)
    return jacobian_from_linearization(linearize_acceleration(params, pos, vel, activation, external))


def jacobian_from_linearization(lin: LinearizedAcceleration) -> Float[Array, "n 2n"]:
    """:func:`acceleration_jacobian` (1/s^2 and 1/s) from the arm's linearisation at the state.

    For callers that also apply ``lin`` to tangent columns at the same state
    (:mod:`octoarm.stiffness.linear`): the blocks are then built once.
    Columns: the n positions, then the n velocities, in flattened order.
    """
    shape = lin.inverse_mass.shape + (2,)  # (N+1, 2, 2)
    n = lin.inverse_mass.size * 2
    eye = jnp.eye(2 * n, dtype=lin.grads.dtype)  # unit tangents of (q, qd), one per column
    d_pos, d_vel = eye[:n].reshape(shape + (2 * n,)), eye[n:].reshape(shape + (2 * n,))
    return lin.apply(d_pos, d_vel, jnp.zeros_like(d_pos)).reshape(n, 2 * n)
