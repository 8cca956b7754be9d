"""Geometry of the segmented arm (MODEL.md sections 1, 2, 5.1-5.3, 10).

Segment k is the quadrilateral with corners, counter-clockwise,
``(v_k, v_(k+1), d_(k+1), d_k)`` (MODEL.md 1). Its shoelace area::

    A_k = 1/2 sum_j (x_j y_(j+1) - x_(j+1) y_j)                 (MODEL.md 5.1)

its gradient with respect to corner j (MODEL.md 5.2)::

    dA/dx_j = (y_(j+1) - y_(j-1))/2,   dA/dy_j = (x_(j-1) - x_(j+1))/2

and, since A is quadratic, the velocity term of its second derivative
(MODEL.md 5.3)::

    gamma_k = - sum_j (xd_j yd_(j+1) - xd_(j+1) yd_j)

All functions take positions of shape (..., N+1, 2, 2) (m) and work on any
leading batch shape.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

from octoarm.model.layout import DORSAL, VENTRAL


def segment_corners(pos: Float[Array, "... N+1 2 2"]) -> Float[Array, "... N 4 2"]:
    """Corners (v_k, v_(k+1), d_(k+1), d_k) of every segment, counter-clockwise (m)."""
    v = pos[..., :, VENTRAL, :]
    d = pos[..., :, DORSAL, :]
    return jnp.stack([v[..., :-1, :], v[..., 1:, :], d[..., 1:, :], d[..., :-1, :]], axis=-2)


def _cross(a, b):
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def segment_areas(pos: Float[Array, "... N+1 2 2"]) -> Float[Array, "... N"]:
    """Shoelace area A_k of every segment (m^2), positive for the rest orientation."""
    return corner_polygon_areas(segment_corners(pos))


def corner_polygon_areas(c: Float[Array, "... N 4 2"]) -> Float[Array, "... N"]:
    """Shoelace area (m^2) of quadrilaterals given by their corners (..., N, 4, 2), counter-clockwise."""
    return 0.5 * jnp.sum(_cross(c, jnp.roll(c, -1, axis=-2)), axis=-1)


def corner_area_gradients(pos: Float[Array, "... N+1 2 2"]) -> Float[Array, "... N 4 2"]:
    """dA_k / d(corner j) for the four corners of every segment (m), MODEL.md 5.2."""
    return corner_gradient_form(segment_corners(pos))


def corner_gradient_form(c: Float[Array, "... N 4 2"]) -> Float[Array, "... N 4 2"]:
    """The area-gradient formula of MODEL.md 5.2 applied to any corner vectors c (..., N, 4, 2).

    Returns g_j = ((c_(j+1),y - c_(j-1),y)/2, (c_(j-1),x - c_(j+1),x)/2): for corner
    positions, dA/d(corner j). Since G is linear in the positions, sum_j G_j(dq) . a_j
    = sum_j g_j(a) . dq_j for any corner vectors a.
    """
    nxt = jnp.roll(c, -1, axis=-2)
    prv = jnp.roll(c, 1, axis=-2)
    gx = 0.5 * (nxt[..., 1] - prv[..., 1])
    gy = 0.5 * (prv[..., 0] - nxt[..., 0])
    return jnp.stack([gx, gy], axis=-1)


def scatter_corners(corner_values: Float[Array, "... N 4 2"]) -> Float[Array, "... N+1 2 2"]:
    """Sum per-corner vectors of every segment onto the nodes (the transpose of :func:`segment_corners`)."""
    c = corner_values
    batch = c.shape[:-3]
    n = c.shape[-3]
    zeros = jnp.zeros(batch + (1, 2), dtype=c.dtype)
    v = jnp.concatenate([c[..., 0, :], zeros], axis=-2) + jnp.concatenate(
        [zeros, c[..., 1, :]], axis=-2
    )
    d = jnp.concatenate([c[..., 3, :], zeros], axis=-2) + jnp.concatenate(
        [zeros, c[..., 2, :]], axis=-2
    )
    del n
    return jnp.stack([v, d], axis=-2)


def area_rates(pos, vel) -> Float[Array, "... N"]:
    """dA_k/dt = G_k qd (m^2/s)."""
    g = corner_area_gradients(pos)
    cv = segment_corners(vel)
    return jnp.sum(g * cv, axis=(-1, -2))


def area_gamma(vel: Float[Array, "... N+1 2 2"]) -> Float[Array, "... N"]:
    """gamma_k = -sum_j (xd_j yd_(j+1) - xd_(j+1) yd_j) (m^2/s^2), MODEL.md 5.3."""
    cv = segment_corners(vel)
    return -jnp.sum(_cross(cv, jnp.roll(cv, -1, axis=-2)), axis=-1)


def centreline(pos: Float[Array, "... N+1 2 2"]) -> Float[Array, "... N+1 2"]:
    """Centreline points c_i = (v_i + d_i)/2 of every boundary (m), MODEL.md 10."""
    return 0.5 * (pos[..., VENTRAL, :] + pos[..., DORSAL, :])


def boundary_tangents(pos: Float[Array, "... N+1 2 2"]) -> Float[Array, "... N+1 2"]:
    """Unit arm tangent at every boundary: proximal to distal neighbour centreline point.

    STIFFNESS.md 3 ("direction from the proximal to the distal neighbour
    point"); one-sided at the base and the tip.
    """
    c = centreline(pos)
    prox = jnp.concatenate([c[..., :1, :], c[..., :-1, :]], axis=-2)
    dist = jnp.concatenate([c[..., 1:, :], c[..., -1:, :]], axis=-2)
    t = dist - prox
    return t / jnp.linalg.norm(t, axis=-1, keepdims=True)


def segment_axes(pos: Float[Array, "... N+1 2 2"]) -> Float[Array, "... N 2"]:
    """Unit axis of every segment, of (v_(k+1) - v_k) + (d_(k+1) - d_k) (MODEL.md 6.2)."""
    a = (pos[..., 1:, VENTRAL, :] - pos[..., :-1, VENTRAL, :]) + (
        pos[..., 1:, DORSAL, :] - pos[..., :-1, DORSAL, :]
    )
    return a / jnp.linalg.norm(a, axis=-1, keepdims=True)
