"""The pinned base: the two base nodes as a rigid bar turning about its fixed midpoint (issue 14).

MODEL.md 7 clamps both base nodes; the RL-benchmark arm ([RL], MODEL.md 7)
instead lets the base pair rotate rigidly about its midpoint.
``BaseCondition.PINNED`` is that base. Derivation (the same Lagrange-multiplier
construction as the area constraint, MODEL.md 5.4-5.5):

Coordinates of the base boundary z = (v_0, d_0) = (x_v, y_v, x_d, y_d), masses
M_b = diag(m_v, m_v, m_d, m_d), r = d_0 - v_0, c the rest midpoint, w the rest
base width. Three holonomic constraints leave one (rotational) degree of freedom::

    phi_mid = (v_0 + d_0)/2 - c              = 0      (2 rows, m)
    phi_len = (|r|^2 - w^2) / (2 w)          = 0      (1 row,  m; divided by w so that
                                                       every row of J is O(1))
    J = d phi / d z = [[ I/2,     I/2   ],
                       [ -r^T/w,  r^T/w ]]             (3 x 4)

Differentiating twice, J zdd + Jd zd = 0 with ``Jd zd = (0, 0, |rd|^2 / w)``: the
velocity-dependent (centripetal) term. As for the areas (MODEL.md 5.5) the
drift is stabilised by Baumgarte's form with the same gains zeta, omega::

    J zdd = beta,   beta = (0, 0, -|rd|^2 / w) - 2 zeta omega J zd - omega^2 phi(z)

The pin acts on the base nodes by a reaction J^T mu (mu: 2 force components
at the midpoint and a bar tension, N). With F_b the sum of every other force
on the base nodes (muscles, gravity, drag, loads, and the pressure of
segment 0, G_b^T p_0), zdd = M_b^-1 (F_b + J^T mu), and the constraint gives::

    H mu = beta - J M_b^-1 F_b,    H = J M_b^-1 J^T  (3 x 3, SPD while r != 0)

The area multipliers p and mu are coupled only through segment 0 (whose
corners 0 and 3 are v_0 and d_0; G_b is its area gradient there, a 4-vector).
Eliminating mu (Schur complement) keeps the pressure system tridiagonal: with
K = M_b^-1 J^T H^-1 (4 x 3) and W_b = M_b^-1 - K J M_b^-1 (the base's
constrained inverse mass, M_b^-1 times the M-orthogonal projection onto the
bar's rotation; on the constraint W_b = b b^T / (m_v + m_d) with
b = (-n, n), n the unit normal of the bar), the only changes are::

    S[0, 0]   += - G_b . K J M_b^-1 G_b          (so S[0, 0] holds G_b W_b G_b)
    rhs[0]    += - G_b . K (beta - J M_b^-1 f_b)  (f_b: the non-pressure force on the base)

after which mu follows from the line above. This is exact (no penalty): the
pin's reaction has no component along the bar's rotation, so it does no work
on a motion that keeps the constraint, and it exerts no torque about the bar's
midpoint (its midpoint part pulls both nodes equally, its length part acts
along the bar), so with every external influence off the angular momentum
about the midpoint is conserved (tests/test_pinned_base.py).

The split into static, external, dynamic and Baumgarte parts follows the
pressure's (MODEL.md 5.4): beta's centripetal term goes with the dynamic
part, its Baumgarte terms with the Baumgarte part, and each part of mu answers
its own part of f_b and p.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from octoarm.model.layout import DORSAL, VENTRAL
from octoarm.model.params import ArmParams

#: Parts of the constraint forces, in the column order of the pressure solve (forces.py).
N_PARTS = 4  # static, external, dynamic, baumgarte


class PinSystem(eqx.Module):
    """The pin's constraint at one state (base coordinates z = (x_v, y_v, x_d, y_d))."""

    jac: Float[Array, "3 4"]  # J, dimensionless
    h: Float[Array, "3 3"]  # H = J M_b^-1 J^T (1/kg)
    k: Float[Array, "4 3"]  # K = M_b^-1 J^T H^-1 (dimensionless)
    inverse_mass: Float[Array, " 4"]  # diag M_b^-1 (1/kg)
    beta_dynamic: Float[Array, " 3"]  # (0, 0, -|rd|^2/w) (m/s^2)
    beta_baumgarte: Float[Array, " 3"]  # -2 zeta omega J zd - omega^2 phi (m/s^2)

    def multipliers(self, base_force: Float[Array, "4 R"], beta: Float[Array, "3 R"]) -> Array:
        """mu = H^-1 (beta - J M_b^-1 F_b) (N) for R columns of base force F_b (N) and beta."""
        return jnp.linalg.solve(self.h, beta - self.jac @ (self.inverse_mass[:, None] * base_force))

    def acceleration(self, base_force: Float[Array, " 4"]) -> Float[Array, " 4"]:
        """zdd = M_b^-1 (F_b + J^T mu) (m/s^2) for the total force F_b on the base nodes (N)."""
        beta = self.beta_dynamic + self.beta_baumgarte
        mu = self.multipliers(base_force[:, None], beta[:, None])[:, 0]
        return self.inverse_mass * (base_force + self.jac.T @ mu)


class BaseReaction(eqx.Module):
    """The pin's reaction J^T mu on the base nodes (N), each (N+1, 2, 2), zero off boundary 0.

    Split as the pressure is (MODEL.md 5.4): ``static`` answers the muscle
    elastic forces and gravity, ``external`` the external forces, ``dynamic``
    the velocity terms (muscle damping, drag, the area's gamma and the bar's
    centripetal term), ``baumgarte`` the drift corrections. ``multipliers``
    (3, 4): mu per part (midpoint force x, y and bar tension, N).
    """

    static: Float[Array, "N+1 2 2"]
    external: Float[Array, "N+1 2 2"]
    dynamic: Float[Array, "N+1 2 2"]
    baumgarte: Float[Array, "N+1 2 2"]
    multipliers: Float[Array, "3 4"]

    def total(self) -> Float[Array, "N+1 2 2"]:
        """The whole reaction (N)."""
        return self.static + self.external + self.dynamic + self.baumgarte


def base_coordinates(x: Float[Array, "N+1 2 2"]) -> Float[Array, " 4"]:
    """z = (x_v, y_v, x_d, y_d) of the base boundary from node positions (or velocities, forces)."""
    return jnp.concatenate([x[0, VENTRAL], x[0, DORSAL]])


def pin_constraint(params: ArmParams, z: Float[Array, " 4"]) -> tuple[Array, Array]:
    """(phi (3,) in m, J (3, 4)) of the pin at base coordinates z (m): see the module docstring."""
    rest = params.rest_positions[0]
    centre = 0.5 * (rest[VENTRAL] + rest[DORSAL])
    width = jnp.linalg.norm(rest[DORSAL] - rest[VENTRAL])
    v, d = z[:2], z[2:]
    r = d - v
    phi = jnp.concatenate([0.5 * (v + d) - centre, ((r @ r - width**2) / (2.0 * width))[None]])
    half = 0.5 * jnp.eye(2, dtype=z.dtype)
    jac = jnp.concatenate([jnp.concatenate([half, half], axis=1),
                           jnp.concatenate([-r, r])[None, :] / width], axis=0)
    return phi, jac


def pin_system(params: ArmParams, z: Float[Array, " 4"], zd: Float[Array, " 4"]) -> PinSystem:
    """The pin's constraint rows, K and beta at base positions z (m) and velocities zd (m/s)."""
    phi, jac = pin_constraint(params, z)
    width = jnp.linalg.norm(params.rest_positions[0, DORSAL] - params.rest_positions[0, VENTRAL])
    inv_m = jnp.repeat(1.0 / params.node_mass[0], 2)  # (m_v, m_v, m_d, m_d)^-1
    h = jac @ (inv_m[:, None] * jac.T)
    k = jnp.linalg.solve(h, jac * inv_m[None, :]).T  # (H^-1 J M^-1)^T = M^-1 J^T H^-1
    rd = zd[2:] - zd[:2]
    zero = jnp.zeros(2, dtype=z.dtype)
    beta_dyn = jnp.concatenate([zero, -(rd @ rd / width)[None]])
    omega = params.baumgarte_omega
    beta_baum = -2.0 * params.baumgarte_zeta * omega * (jac @ zd) - omega**2 * phi
    return PinSystem(jac, h, k, inv_m, beta_dyn, beta_baum)


def pressure_correction(
    pin: PinSystem, g_base: Float[Array, " 4"], base_force: Float[Array, "4 R"], beta: Float[Array, "3 R"]
) -> tuple[Array, Array]:
    """The Schur-complement changes of the pressure system for the pin (module docstring).

    ``g_base``: segment 0's area gradient at (v_0, d_0) (m); ``base_force``:
    the non-pressure force on the base nodes per column (N); ``beta`` per
    column. Returns (the shift of S[0, 0] (m^2/kg), the shift of rhs[0] per
    column (m^2/s^2)).
    """
    minv_g = pin.inverse_mass * g_base
    shift = -g_base @ (pin.k @ (pin.jac @ minv_g))
    rhs0 = -g_base @ (pin.k @ (beta - pin.jac @ (pin.inverse_mass[:, None] * base_force)))
    return shift, rhs0
