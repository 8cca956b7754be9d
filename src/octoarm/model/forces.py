"""Forces on the nodes of the arm, by origin (MODEL.md sections 4 to 7, 8a).

:func:`force_breakdown` is the one force function of octoarm. It returns
every contribution separately (a :class:`ForceBreakdown`): muscle elastic and
damping parts, gravity-buoyancy, drag, external point forces, and the
constraint (pressure) force split into its static part, its response to the
external forces, its dynamic (velocity) part and the Baumgarte drift
correction. The integrator uses :meth:`ForceBreakdown.total`; the stiffness
method uses :meth:`ForceBreakdown.static` (STIFFNESS.md 1).

Pressure (MODEL.md 5.4, Lagrange multipliers, C = G^T)::

    S p = rhs,   S = G M^-1 G^T   (N x N, symmetric positive definite, tridiagonal)
    p_static   = S^-1 ( - G M^-1 (f_muscle,static + f_gravity) )
    p_external = S^-1 ( - G M^-1 f_external )
    p_dynamic  = S^-1 ( gamma - G M^-1 (f_muscle,damping + f_drag) )
    p_baumgarte= S^-1 ( - 2 zeta omega G qd - omega^2 (A(q) - A_0) )      (MODEL.md 5.5)
    M qdd = f + G^T (p_static + p_external + p_dynamic + p_baumgarte)

p is a 2D pressure (N/m, force per unit edge length); the 3D pressure is
P_k = p_k / d_k (Pa). M^-1 is zero at the clamped base nodes (MODEL.md 7).
The tridiagonal system is solved in O(N) (:func:`symmetric_tridiagonal_solve`).

A pinned base (``BaseCondition.PINNED``, :mod:`octoarm.model.base`) adds the
pin's reaction J^T mu on the base nodes (``ForceBreakdown.base``), split into
the same four parts; its multipliers are eliminated into segment 0's row of
the pressure system, which stays tridiagonal.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from octoarm.model import base as pin
from octoarm.model import geometry
from octoarm.model.layout import DORSAL, VENTRAL, Y
from octoarm.model.params import (
    ArmParams,
    BaseCondition,
    DragArea,
    DragVelocity,
    StaticPressureLoad,
)


class MuscleState(eqx.Module):
    """Kinematics and tensions of every muscle (layout in :mod:`octoarm.model.layout`)."""

    length: Float[Array, " M"]  # m
    velocity: Float[Array, " M"]  # m/s, > 0 lengthening
    unit: Float[Array, "M 2"]  # unit vector from node 1 to node 2
    tension_static: Float[Array, " M"]  # N
    tension_damping: Float[Array, " M"]  # N

    @property
    def tension(self) -> Float[Array, " M"]:
        """Full tension (N), >= 0."""
        return self.tension_static + self.tension_damping


class ForceBreakdown(eqx.Module):
    """Nodal forces by origin, each (N+1, 2, 2) in N, and the 2D pressures (N,) in N/m.

    ``base``: the pinned base's reaction by part (:class:`octoarm.model.base.BaseReaction`),
    None unless the base is pinned.
    """

    muscle_elastic: Float[Array, "N+1 2 2"]
    muscle_damping: Float[Array, "N+1 2 2"]
    gravity: Float[Array, "N+1 2 2"]
    drag: Float[Array, "N+1 2 2"]
    external: Float[Array, "N+1 2 2"]
    pressure_static: Float[Array, "N+1 2 2"]
    pressure_external: Float[Array, "N+1 2 2"]
    pressure_dynamic: Float[Array, "N+1 2 2"]
    pressure_baumgarte: Float[Array, "N+1 2 2"]
    p_static: Float[Array, " N"]
    p_external: Float[Array, " N"]
    p_dynamic: Float[Array, " N"]
    p_baumgarte: Float[Array, " N"]
    muscles: MuscleState
    static_includes_external_pressure: bool = eqx.field(static=True, default=True)
    base: pin.BaseReaction | None = None

    def total(self) -> Float[Array, "N+1 2 2"]:
        """Sum of every contribution (N): what accelerates the nodes."""
        f = (
            self.muscle_elastic
            + self.muscle_damping
            + self.gravity
            + self.drag
            + self.external
            + self.pressure_static
            + self.pressure_external
            + self.pressure_dynamic
            + self.pressure_baumgarte
        )
        if self.base is not None:
            f = f + self.base.total()
        return f

    def static(self, include_external_pressure: bool | None = None) -> Float[Array, "N+1 2 2"]:
        """Static force (N), STIFFNESS.md 1: muscle elastic + gravity + static pressure.

        Excludes drag, muscle damping, the dynamic and Baumgarte pressure and
        the external force itself. Whether the pressure's response to the
        external force counts as static is ``ArmParams.static_pressure_load``
        (``include_external_pressure`` overrides it, e.g. to evaluate both
        definitions from one breakdown). A pinned base's reaction counts like
        the pressure: its static part always, its response to the external
        force with the pressure's.
        """
        if include_external_pressure is None:
            include_external_pressure = self.static_includes_external_pressure
        f = self.muscle_elastic + self.gravity + self.pressure_static
        if include_external_pressure:
            f = f + self.pressure_external
        if self.base is not None:
            f = f + self.base.static
            if include_external_pressure:
                f = f + self.base.external
        return f

    @property
    def p_total(self) -> Float[Array, " N"]:
        """Total 2D pressure (N/m)."""
        return self.p_static + self.p_external + self.p_dynamic + self.p_baumgarte


def _muscle_endpoints(x: Float[Array, "N+1 2 2"]) -> tuple[Array, Array]:
    """Node-1 and node-2 vectors of every muscle, (M, 2) each, in layout order."""
    v = x[:, VENTRAL]
    d = x[:, DORSAL]
    first = jnp.concatenate([v[:-1], d[:-1], v], axis=0)
    second = jnp.concatenate([v[1:], d[1:], d], axis=0)
    return first, second


def _scatter_muscles(n: int, force_on_first: Float[Array, "M 2"]) -> Float[Array, "N+1 2 2"]:
    """Nodal forces of muscles pulling with ``force_on_first`` on node 1 and its negative on node 2."""
    f = force_on_first
    fv, fd, ft = f[:n], f[n : 2 * n], f[2 * n :]
    zero = jnp.zeros((1, 2), dtype=f.dtype)
    ventral = jnp.concatenate([fv, zero]) - jnp.concatenate([zero, fv]) + ft
    dorsal = jnp.concatenate([fd, zero]) - jnp.concatenate([zero, fd]) - ft
    return jnp.stack([ventral, dorsal], axis=1)


def muscle_state(params: ArmParams, pos, vel, activation) -> MuscleState:
    """Lengths (m), lengthening speeds (m/s), directions and tensions (N) of every muscle."""
    p1, p2 = _muscle_endpoints(pos)
    v1, v2 = _muscle_endpoints(vel)
    return muscle_state_from_spans(params, p2 - p1, v2 - v1, activation)


def muscle_state_from_spans(params: ArmParams, delta, delta_vel, activation) -> MuscleState:
    """:func:`muscle_state` from every muscle's span node 2 - node 1 (M, 2) (m) and its rate (m/s)."""
    length = jnp.linalg.norm(delta, axis=-1)
    unit = delta / length[:, None]
    speed = jnp.sum(delta_vel * unit, axis=-1)
    static, damping = params.muscle_law.tension(
        length,
        speed,
        activation,
        params.muscle_area,
        params.muscle_optimal_length,
        params.muscle_rest_length,
    )
    return MuscleState(length, speed, unit, static, damping)


def gravity_force(params: ArmParams, pos=None) -> Float[Array, "N+1 2 2"]:
    """Gravity minus buoyancy on every node (N), MODEL.md 6.1: -(rho_arm - rho_sea)(m/rho_arm) g e_y.

    With ``params.surface_height_m`` set, a node at positions ``pos`` (m)
    whose y is at or above the surface gets no buoyancy: -m g e_y ([RL]).
    The force is then discontinuous in y at the surface.
    """
    if params.surface_height_m is None:
        fy = -(params.rho_arm - params.rho_sea) * params.node_mass / params.rho_arm * params.gravity
        return jnp.zeros(params.rest_positions.shape).at[..., Y].set(fy)
    if pos is None:
        raise ValueError("gravity_force needs the positions when ArmParams.surface_height_m is set")
    submerged = pos[..., Y] < params.surface_height_m
    rho_below = jnp.where(submerged, params.rho_sea, 0.0)
    fy = -(params.rho_arm - rho_below) * params.node_mass / params.rho_arm * params.gravity
    return jnp.zeros(params.rest_positions.shape).at[..., Y].set(fy)


def _quadratic_drag(vel_tan, vel_per, t, n, area_tan, area_per, params):
    return -0.5 * params.rho_sea * (
        (area_tan * params.c_tan * vel_tan * jnp.abs(vel_tan))[..., None] * t
        + (area_per * params.c_per * vel_per * jnp.abs(vel_per))[..., None] * n
    )


def drag_force(params: ArmParams, pos, vel) -> Float[Array, "N+1 2 2"]:
    """Water drag on every node (N), MODEL.md 6.2, water at rest.

    Per segment k: axis t_k, normal n_k = t_k rotated +90 deg, and
    F = -1/2 rho_sea [S_tan C_tan (v.t)|v.t| t + S_per C_per (v.n)|v.n| n].
    ``DragArea.SIDE``: S_tan = S_per = l_k(t) d_k (mean current longitudinal
    length times depth). ``DragArea.PROJECTED_SURFACE``: S_per = axis length
    times mean transverse length, S_tan = 2 A_k + 2 l_k(t) w_k(t).
    ``DragVelocity.CENTROID``: v is the mean corner velocity and F/4 goes to
    each corner. ``DragVelocity.NODE``: each corner feels the law with its own
    velocity and a quarter of the areas.
    """
    return geometry.scatter_corners(
        drag_corner_forces(params, geometry.segment_corners(pos), geometry.segment_corners(vel))
    )


def drag_corner_forces(params: ArmParams, corners, cvel) -> Float[Array, "N 4 2"]:
    """:func:`drag_force` per segment corner (N), from the corner positions (m) and velocities (m/s).

    ``corners`` and ``cvel`` are (N, 4, 2) in the order of
    :func:`octoarm.model.geometry.segment_corners`; segment k's forces depend
    on its own corners only.
    """
    a = (corners[:, 1] - corners[:, 0]) + (corners[:, 2] - corners[:, 3])  # MODEL.md 6.2 axis
    t = a / jnp.linalg.norm(a, axis=-1, keepdims=True)
    n = jnp.stack([-t[:, 1], t[:, 0]], axis=-1)
    long_len = 0.5 * (
        jnp.linalg.norm(corners[:, 1] - corners[:, 0], axis=-1)
        + jnp.linalg.norm(corners[:, 2] - corners[:, 3], axis=-1)
    )
    if params.drag_area is DragArea.SIDE:
        area_tan = area_per = long_len * params.segment_depth
    else:
        axis_len = jnp.linalg.norm(
            0.5 * (corners[:, 1] + corners[:, 2] - corners[:, 0] - corners[:, 3]), axis=-1
        )
        trans_len = 0.5 * (
            jnp.linalg.norm(corners[:, 3] - corners[:, 0], axis=-1)
            + jnp.linalg.norm(corners[:, 2] - corners[:, 1], axis=-1)
        )
        area_per = axis_len * trans_len
        area_tan = 2.0 * geometry.corner_polygon_areas(corners) + 2.0 * long_len * trans_len
    if params.drag_velocity is DragVelocity.CENTROID:
        vc = jnp.mean(cvel, axis=1)
        f = _quadratic_drag(
            jnp.sum(vc * t, -1), jnp.sum(vc * n, -1), t, n, area_tan, area_per, params
        )
        per_corner = jnp.repeat(0.25 * f[:, None, :], 4, axis=1)
    else:
        tt = t[:, None, :]
        nn = n[:, None, :]
        per_corner = _quadratic_drag(
            jnp.sum(cvel * tt, -1),
            jnp.sum(cvel * nn, -1),
            tt,
            nn,
            0.25 * area_tan[:, None],
            0.25 * area_per[:, None],
            params,
        )
    return per_corner


def pressure_matrix(params: ArmParams, grads) -> tuple[Array, Array]:
    """Diagonal (N,) and off-diagonal (N-1,) of S = G M^-1 G^T (m^2/kg)."""
    inv_m = params.inverse_mass  # (N+1, 2)
    inv_corner = jnp.stack(
        [inv_m[:-1, VENTRAL], inv_m[1:, VENTRAL], inv_m[1:, DORSAL], inv_m[:-1, DORSAL]], axis=1
    )  # (N, 4)
    diag = jnp.sum(inv_corner * jnp.sum(grads**2, axis=-1), axis=1)
    # segments k and k+1 share v_(k+1) (corner 1 of k, corner 0 of k+1) and d_(k+1) (2 of k, 3 of k+1)
    off = inv_m[1:-1, VENTRAL] * jnp.sum(grads[:-1, 1] * grads[1:, 0], -1) + inv_m[
        1:-1, DORSAL
    ] * jnp.sum(grads[:-1, 2] * grads[1:, 3], -1)
    return diag, off


def _pressure_solve(params: ArmParams, grads, rhs, base_shift=None):
    """Solve (G M^-1 G^T) p = rhs for several right-hand sides rhs (N, R), in O(N).

    ``base_shift``: a pinned base's change of S[0, 0] (m^2/kg,
    :func:`octoarm.model.base.pressure_correction`), or None.
    """
    diag, off = pressure_matrix(params, grads)
    if base_shift is not None:
        diag = diag.at[0].add(base_shift)
    return symmetric_tridiagonal_solve(diag, off, rhs)


def pinned_pressure_system(params: ArmParams, pos, vel, grads, rhs, part_forces):
    """A pinned base's share of the pressure system (:mod:`octoarm.model.base`).

    ``rhs`` (N, 4): the four parts' right-hand sides without the pin;
    ``part_forces`` (4,) nodal forces (N+1, 2, 2) per part (static, external,
    dynamic, Baumgarte: the non-pressure forces each part answers). Returns
    (the pin's system, the shift of S[0, 0], rhs with the pin's row-0 terms,
    the parts' base forces (4, 4), the parts' beta (3, 4)).
    """
    system = pin.pin_system(params, pin.base_coordinates(pos), pin.base_coordinates(vel))
    base_force = jnp.stack([pin.base_coordinates(f) for f in part_forces], axis=1)  # (4, 4)
    zero = jnp.zeros(3, dtype=pos.dtype)
    beta = jnp.stack([zero, zero, system.beta_dynamic, system.beta_baumgarte], axis=1)  # (3, 4)
    g_base = jnp.concatenate([grads[0, 0], grads[0, 3]])  # segment 0's corners v_0 and d_0
    shift, rhs0 = pin.pressure_correction(system, g_base, base_force, beta)
    return system, shift, rhs.at[0].add(rhs0), base_force, beta


def _pinned_reaction(system, grads, p, base_force, beta, shape) -> pin.BaseReaction:
    """The pin's reaction J^T mu by part, given the solved pressures p (N, 4)."""
    g_base = jnp.concatenate([grads[0, 0], grads[0, 3]])
    mu = system.multipliers(base_force + g_base[:, None] * p[0][None, :], beta)  # (3, 4)
    reaction = system.jac.T @ mu  # (4, 4): base coordinates by part

    def nodal(r):
        return jnp.zeros(shape, dtype=r.dtype).at[0].set(r.reshape(2, 2))

    return pin.BaseReaction(
        static=nodal(reaction[:, 0]),
        external=nodal(reaction[:, 1]),
        dynamic=nodal(reaction[:, 2]),
        baumgarte=nodal(reaction[:, 3]),
        multipliers=mu,
    )


def symmetric_tridiagonal_solve(diag, off, rhs):
    """Solve a symmetric positive definite tridiagonal system (Thomas algorithm, O(N)).

    ``diag`` (N,), ``off`` (N-1,) the sub/super-diagonal, ``rhs`` (N, R).
    No pivoting (the matrix is SPD). The forward and back sweeps are two
    ``lax.scan`` loops of elementwise operations: forward-mode derivatives
    and ``vmap`` batch them into wide vector operations (a library
    tridiagonal solve, one small call per tangent, made the Jacobian 60x the
    cost of one force evaluation), and the compiled program stays small. An
    unrolled Python loop ran no faster and took 2-4 times as long to compile
    (XLA CPU, N = 20).
    """
    zero = jnp.zeros(1, dtype=diag.dtype)
    upper = jnp.concatenate([off, zero])  # s_(i,i+1); none for the last row
    lower = jnp.concatenate([zero, off])  # s_(i,i-1); none for the first row

    def forward(carry, row):
        c_prev, r_prev = carry
        d, up, lo, r = row
        m = d - lo * c_prev
        c, r_new = up / m, (r - lo * r_prev) / m
        return (c, r_new), (c, r_new)

    start = (jnp.zeros((), dtype=diag.dtype), jnp.zeros_like(rhs[0]))
    _, (c_prime, r_prime) = jax.lax.scan(forward, start, (diag, upper, lower, rhs))

    def backward(x_next, row):
        c, r = row
        x = r - c * x_next
        return x, x

    _, x = jax.lax.scan(backward, jnp.zeros_like(rhs[0]), (c_prime, r_prime), reverse=True)
    return x


def _g_minv(params: ArmParams, grads, f):
    """G M^-1 f for nodal forces f (N+1, 2, 2): (N,)."""
    a = f * params.inverse_mass[..., None]
    return jnp.sum(grads * geometry.segment_corners(a), axis=(-1, -2))


def unconstrained_parts(params: ArmParams, pos, vel, activation, external):
    """Everything before the pressure solve (MODEL.md 8a steps 1-4).

    Returns (muscle state, muscle elastic, muscle damping, gravity, drag nodal
    forces, area gradients (N, 4, 2), and the (N, 4) right-hand sides of the
    pressure system for its static, external, dynamic and Baumgarte parts).
    """
    n = params.n_segments
    ms = muscle_state(params, pos, vel, activation)
    f_elastic = _scatter_muscles(n, ms.tension_static[:, None] * ms.unit)
    f_damping = _scatter_muscles(n, ms.tension_damping[:, None] * ms.unit)
    f_gravity = gravity_force(params, pos)
    f_drag = drag_force(params, pos, vel)
    grads = geometry.corner_area_gradients(pos)
    gamma = geometry.area_gamma(vel)
    rate = jnp.sum(grads * geometry.segment_corners(vel), axis=(-1, -2))
    area_err = geometry.segment_areas(pos) - params.rest_area
    omega = params.baumgarte_omega
    rhs = jnp.stack(
        [
            -_g_minv(params, grads, f_elastic + f_gravity),
            -_g_minv(params, grads, external),
            gamma - _g_minv(params, grads, f_damping + f_drag),
            -2.0 * params.baumgarte_zeta * omega * rate - omega**2 * area_err,
        ],
        axis=1,
    )
    return ms, f_elastic, f_damping, f_gravity, f_drag, grads, rhs


def force_breakdown(
    params: ArmParams,
    pos: Float[Array, "N+1 2 2"],
    vel: Float[Array, "N+1 2 2"],
    activation: Float[Array, " M"],
    external: Float[Array, "N+1 2 2"] | None = None,
) -> ForceBreakdown:
    """Every force on every node at one instant (MODEL.md 8a steps 1-5).

    ``pos`` (m) and ``vel`` (m/s) have shape (N+1, 2, 2); ``activation`` is
    the (3N+1,) vector of muscle activations in [0, 1] (not checked here:
    schedules check it on concrete values); ``external`` optional nodal point
    forces (N). Vectorise over copies with ``jax.vmap``.
    """
    if external is None:
        external = jnp.zeros_like(pos)
    ms, f_elastic, f_damping, f_gravity, f_drag, grads, rhs = unconstrained_parts(
        params, pos, vel, activation, external
    )
    base_reaction = None
    if params.base_condition is BaseCondition.PINNED:
        parts = (f_elastic + f_gravity, external, f_damping + f_drag, jnp.zeros_like(pos))
        system, shift, rhs, base_force, beta = pinned_pressure_system(params, pos, vel, grads, rhs,
                                                                      parts)
        p = _pressure_solve(params, grads, rhs, shift)
        base_reaction = _pinned_reaction(system, grads, p, base_force, beta, pos.shape)
    else:
        p = _pressure_solve(params, grads, rhs)

    def nodal(pk):
        return geometry.scatter_corners(grads * pk[:, None, None])

    return ForceBreakdown(
        muscle_elastic=f_elastic,
        muscle_damping=f_damping,
        gravity=f_gravity,
        drag=f_drag,
        external=external,
        pressure_static=nodal(p[:, 0]),
        pressure_external=nodal(p[:, 1]),
        pressure_dynamic=nodal(p[:, 2]),
        pressure_baumgarte=nodal(p[:, 3]),
        p_static=p[:, 0],
        p_external=p[:, 1],
        p_dynamic=p[:, 2],
        p_baumgarte=p[:, 3],
        muscles=ms,
        static_includes_external_pressure=(
            params.static_pressure_load is StaticPressureLoad.WITH_EXTERNAL
        ),
        base=base_reaction,
    )


def acceleration(params: ArmParams, pos, vel, activation, external=None) -> Float[Array, "N+1 2 2"]:
    """Node accelerations qdd = M^-1 (f + G^T p) (m/s^2), zero at the clamped base (MODEL.md 8a step 6).

    At a pinned base f includes the pin's reaction J^T mu (:mod:`octoarm.model.base`).
    """
    fb = force_breakdown(params, pos, vel, activation, external)
    return fb.total() * params.inverse_mass[..., None]


def static_force(params: ArmParams, pos, activation, external=None) -> Float[Array, "N+1 2 2"]:
    """Static nodal force (N) at a configuration (velocities zero), STIFFNESS.md 1."""
    return force_breakdown(params, pos, jnp.zeros_like(pos), activation, external).static()


_GL_NODES, _GL_WEIGHTS = np.polynomial.legendre.leggauss(16)


def elastic_energy(params: ArmParams, pos, activation) -> Float[Array, ""]:
    """Muscle elastic energy (J): sum over muscles of the integral of static tension from l_m to l.

    Reference length l_m (lambda = 1) for every muscle; 16-point
    Gauss-Legendre quadrature, exact to rounding where the static tension is
    smooth between l_m and l (for the placeholder curves: lambda in (0.4, 1.6)).
    Only differences are physical.
    """
    ms = muscle_state(params, pos, jnp.zeros_like(pos), activation)
    lm = params.muscle_optimal_length
    half = 0.5 * (ms.length - lm)
    mid = 0.5 * (ms.length + lm)
    nodes = mid[:, None] + half[:, None] * jnp.asarray(_GL_NODES)[None, :]
    m = lm.shape[0]

    def static_at(lengths):
        s, _ = params.muscle_law.tension(
            lengths,
            jnp.zeros(m),
            activation,
            params.muscle_area,
            params.muscle_optimal_length,
            params.muscle_rest_length,
        )
        return s

    vals = jax.vmap(static_at, in_axes=1, out_axes=1)(nodes)
    return jnp.sum(half * jnp.sum(vals * jnp.asarray(_GL_WEIGHTS)[None, :], axis=1))


def energies(params: ArmParams, pos, vel, activation) -> dict[str, Array]:
    """Kinetic, muscle elastic and gravitational-buoyant potential energy (J).

    With a surface level h (``surface_height_m``) the potential is
    sum m g y - rho_sea (m/rho_arm) g min(y, h): continuous, minus its gradient the
    force of :func:`gravity_force` away from the surface.
    """
    kinetic = 0.5 * jnp.sum(params.node_mass[..., None] * vel**2)
    if params.surface_height_m is None:
        weight = (params.rho_arm - params.rho_sea) * params.node_mass / params.rho_arm * params.gravity
        potential = jnp.sum(weight * pos[..., Y])
    else:
        volume_g = params.node_mass / params.rho_arm * params.gravity
        potential = jnp.sum(params.rho_arm * volume_g * pos[..., Y]
                            - params.rho_sea * volume_g * jnp.minimum(pos[..., Y], params.surface_height_m))
    return {
        "kinetic": kinetic,
        "elastic": elastic_energy(params, pos, activation),
        "gravitational": potential,
    }
