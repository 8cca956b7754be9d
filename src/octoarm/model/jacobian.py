"""Exact Jacobian of the node accelerations, exploiting the arm's banded structure.

qdd = M^-1 (f(y) + G(y)^T p(y)), with p solving S(y) p = b(y), y = (q, qd).
By the chain rule, with p_bar = p(y) held fixed,

    d qdd = M^-1 [ d(f + G^T p_bar) + G^T dp ],   dp = S^-1 d(b - S p_bar)

The two bracketed functions are *local*: the nodal part at boundary i depends
only on boundaries i-1..i+1 (muscles, drag and area gradients of the two
adjacent segments), the segment part k only on boundaries k-1..k+2. Their
Jacobians are therefore recovered exactly from 4 x 8 = 32 directional
derivatives (boundaries coloured modulo 4, 8 coordinates per boundary)
instead of 8(N+1), each a few products with the element blocks of
:func:`octoarm.model.linearized.linearize_acceleration`; the dense coupling through the pressure is one
tridiagonal solve with 8(N+1) right-hand sides. The result equals
``jax.jacfwd`` of :func:`octoarm.model.forces.acceleration` to rounding
(tested), at a fraction of its cost.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

from octoarm.model import geometry
from octoarm.model.forces import symmetric_tridiagonal_solve
from octoarm.model.linearized import linearize_acceleration
from octoarm.model.params import ArmParams

N_COLORS = 4  # segment rows reach boundaries k-1..k+2: four consecutive boundaries
COORDS = 8  # per boundary: 2 nodes x 2 components, for positions and for velocities


def acceleration_jacobian(
    params: ArmParams, pos, vel, activation, external=None
) -> Float[Array, "n 2n"]:
    """d qdd / d (q, qd) of the flattened state (n = 4(N+1)), exact (forward-mode AD)."""
    if external is None:
        external = jnp.zeros_like(pos)
    nb = params.n_boundaries
    n = 4 * nb
    # the local parts' derivatives, from the element blocks of the linearisation
    lin = linearize_acceleration(params, pos, vel, activation, external)
    grads = lin.grads

    # tangents: colour c perturbs every boundary j = c (mod 4) in coordinate m
    colour = jnp.arange(nb) % N_COLORS
    eye8 = jnp.eye(COORDS, dtype=pos.dtype)
    tangent = (colour[None, None, :, None] == jnp.arange(N_COLORS)[:, None, None, None]).astype(
        pos.dtype
    ) * eye8[None, :, None, :]  # (4, 8, nb, 8)
    tangent = tangent.reshape(N_COLORS * COORDS, nb, COORDS)
    t_pos = tangent[..., :4].reshape(-1, nb, 2, 2)
    t_vel = tangent[..., 4:].reshape(-1, nb, 2, 2)
    d_nodal, d_seg = lin.local_tangent(t_pos, t_vel, jnp.zeros_like(t_pos))
    d_nodal = d_nodal.reshape(N_COLORS, COORDS, nb, 4)  # [colour, m, out boundary, out coord]
    d_seg = d_seg.reshape(N_COLORS, COORDS, nb - 1)  # [colour, m, out segment]

    # decompress: block (i, j) of the nodal Jacobian comes from colour j % 4
    i = jnp.arange(nb)
    j_nodal = jnp.zeros((nb, 4, nb, COORDS), dtype=pos.dtype)
    for o in (-1, 0, 1):
        j = i + o
        valid = (j >= 0) & (j < nb)
        jc = jnp.clip(j, 0, nb - 1)
        block = jnp.transpose(d_nodal[jc % N_COLORS, :, i, :], (0, 2, 1))  # (nb, 4, 8)
        j_nodal = j_nodal.at[i, :, jc, :].add(jnp.where(valid[:, None, None], block, 0.0))
    k = jnp.arange(nb - 1)
    j_seg = jnp.zeros((nb - 1, nb, COORDS), dtype=pos.dtype)
    for o in (-1, 0, 1, 2):
        j = k + o
        valid = (j >= 0) & (j < nb)
        jc = jnp.clip(j, 0, nb - 1)
        block = d_seg[jc % N_COLORS, :, k]  # (nseg, 8)
        j_seg = j_seg.at[k, jc, :].add(jnp.where(valid[:, None], block, 0.0))

    # pressure coupling: dp = S^-1 J_seg; nodal force G^T dp
    dp = symmetric_tridiagonal_solve(lin.s_diag, lin.s_off, j_seg.reshape(nb - 1, nb * COORDS))
    gt_dp = geometry.scatter_corners(grads[None] * dp.T[:, :, None, None])  # (cols, nb, 2, 2)
    total = j_nodal.reshape(n, nb * COORDS) + gt_dp.reshape(nb * COORDS, n).T
    acc_jac = total * jnp.repeat(params.inverse_mass.reshape(-1), 2)[:, None]
    # columns (j, m): m < 4 -> position coordinate 4 j + m, m >= 4 -> velocity n + 4 j + m - 4
    cols = acc_jac.reshape(n, nb, 2, 4)
    return jnp.concatenate([cols[:, :, 0, :].reshape(n, n), cols[:, :, 1, :].reshape(n, n)], axis=1)
