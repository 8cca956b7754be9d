"""Initial postures: the straight rest arm and the bent reaching posture (MODEL.md 9.1).

The reaching posture [REC, the paper's could not be read] is built
geometrically and then projected onto the constant-area constraint:

1. centreline straight along +x for s < s_b, an arc of radius R turning
   towards +y (dorsal concave) through theta_b, straight after;
2. nodes at +-w_i/2 along the centreline normal at s = x_i (dorsal on the +normal side);
3. mass-weighted Newton projection onto A(q) = A_0 with the base fixed:
   dq = -M^-1 G^T (G M^-1 G^T)^-1 (A - A_0), iterated to 1e-12 relative;
4. zero velocities. (MODEL.md 9.1's optional relaxation step is not applied.)
"""

from __future__ import annotations

import dataclasses
import math

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from octoarm.batching import as_jax, to_jax, traced
from octoarm.runtime import kernel
from octoarm.model import geometry
from octoarm.model.forces import _pressure_solve
from octoarm.model.layout import DORSAL, VENTRAL
from octoarm.model.params import ArmParams, BaseCondition


class ArmState(eqx.Module):
    """Positions (m) and velocities (m/s) of every node, each (N+1, 2, 2)."""

    positions: Float[Array, "N+1 2 2"]
    velocities: Float[Array, "N+1 2 2"]

    def flat(self) -> Float[Array, " n"]:
        """The state as one vector [positions.ravel(), velocities.ravel()]."""
        if traced((self.positions, self.velocities)):
            return jnp.concatenate([self.positions.ravel(), self.velocities.ravel()])
        return as_jax(np.concatenate([np.ravel(self.positions), np.ravel(self.velocities)]))

    @classmethod
    def from_flat(cls, y, shape) -> ArmState:
        """Inverse of :meth:`flat` for node arrays of ``shape`` (N+1, 2, 2)."""
        half = y.shape[-1] // 2
        return cls(y[..., :half].reshape(y.shape[:-1] + shape), y[..., half:].reshape(y.shape[:-1] + shape))


class BentPosture(eqx.Module):
    """Parameters of the bent reaching posture (MODEL.md 9.1 defaults)."""

    straight_length_m: float = 0.024  # s_b: two segments
    radius_m: float = 0.02  # R, must exceed half the local width
    bend_angle_deg: float = 135.0  # theta_b
    rotation_deg: float = 0.0  # rotation of the whole posture about the base (MODEL.md 12.17)


def _rotate(points, angle_rad):
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    r = np.array([[c, -s], [s, c]])
    return points @ r.T


@kernel
def _newton_projection_step(params: ArmParams, pos):
    """One mass-weighted Newton step towards A(q) = A_0; returns (new positions, max relative area error)."""
    grads = geometry.corner_area_gradients(pos)
    resid = geometry.segment_areas(pos) - params.rest_area
    lam = _pressure_solve(params, grads, resid[:, None])[:, 0]
    dq = -geometry.scatter_corners(grads * lam[:, None, None]) * params.inverse_mass[..., None]
    return pos + dq, jnp.max(jnp.abs(resid) / params.rest_area)


def project_onto_constraint(
    params: ArmParams, positions, tol: float = 1e-12, max_iter: int = 50
) -> Float[Array, "N+1 2 2"]:
    """Mass-weighted Newton projection of positions onto A(q) = A_0, base fixed (m).

    The Newton step is compiled once per arm size and reused by every call.
    A pinned base is held where it is too (a projection that moved it would
    have to keep its bar constraint as well): give base nodes that satisfy it.
    """
    if params.base_condition is BaseCondition.PINNED:
        params = dataclasses.replace(params, base_condition=BaseCondition.CLAMPED)
    pos = to_jax(positions)
    for _ in range(max_iter):
        pos, err = _newton_projection_step(params, pos)
        if float(err) < tol:
            break
    final = float(_newton_projection_step(params, pos)[1])  # the returned positions' error
    if not final < max(tol, 1e-11):
        raise RuntimeError(f"projection onto the constant-area constraint did not converge: {final:.3e}")
    return pos


def straight_state(params: ArmParams) -> ArmState:
    """The straight rest arm at rest."""
    return ArmState(params.rest_positions, as_jax(np.zeros(params.rest_positions.shape)))


def bent_state(params: ArmParams, posture: BentPosture = BentPosture()) -> ArmState:
    """The bent initial posture of MODEL.md 9.1, projected onto the constraint, at rest."""
    rest = np.asarray(params.rest_positions)
    x = 0.5 * (rest[:, VENTRAL, 0] + rest[:, DORSAL, 0])
    w = rest[:, DORSAL, 1] - rest[:, VENTRAL, 1]
    s_b, r, theta_b = posture.straight_length_m, posture.radius_m, math.radians(posture.bend_angle_deg)
    for name, value in (("straight_length_m", s_b), ("radius_m", r)):
        if not (math.isfinite(value) and value >= 0):
            raise ValueError(f"BentPosture.{name} must be finite and >= 0, got {value!r}")
    if not (math.isfinite(theta_b) and 0 <= theta_b < 2 * math.pi):
        raise ValueError(f"BentPosture.bend_angle_deg must be in [0, 360), got {posture.bend_angle_deg!r}")
    s_e = s_b + r * theta_b
    # The width is linear between boundaries, so its largest value on the arc [s_b, s_e] (within
    # the arm) is at an end of the arc or at a boundary inside it, not only at the boundaries.
    if theta_b > 0 and s_b <= x[-1]:
        ends = np.array([s_b, min(s_e, x[-1])])
        inside = x[(x >= s_b) & (x <= s_e)]
        where = np.concatenate([ends, inside])
        half = np.interp(where, x, w) / 2
        if np.any(half >= r):
            k = int(np.argmax(half))
            raise ValueError(
                f"BentPosture.radius_m = {r} must exceed half the local width ({half[k]:.4g} m at "
                f"arc position {where[k]:.4g} m along the arm); give a larger radius_m"
            )
    centre = np.zeros((x.size, 2))
    normal = np.zeros((x.size, 2))
    for i, s in enumerate(x):
        if s < s_b or theta_b == 0:
            centre[i] = (s, 0.0)
            phi = 0.0
        elif s <= s_e:
            phi = (s - s_b) / r
            centre[i] = (s_b + r * math.sin(phi), r * (1 - math.cos(phi)))
        else:
            phi = theta_b
            end = np.array([s_b + r * math.sin(theta_b), r * (1 - math.cos(theta_b))])
            centre[i] = end + (s - s_e) * np.array([math.cos(theta_b), math.sin(theta_b)])
        normal[i] = (-math.sin(phi), math.cos(phi))
    pos = np.zeros_like(rest)
    pos[:, VENTRAL] = centre - 0.5 * w[:, None] * normal
    pos[:, DORSAL] = centre + 0.5 * w[:, None] * normal
    pos = _rotate(pos.reshape(-1, 2), math.radians(posture.rotation_deg)).reshape(pos.shape)
    # keep the clamped base exactly where the rest arm has it, rotated
    projected = project_onto_constraint(params, as_jax(pos))
    return ArmState(projected, as_jax(np.zeros(projected.shape)))
