"""The pinned base (BaseCondition.PINNED, src/octoarm/model/base.py): its physics and its Jacobian.

The two base nodes form a rigid bar turning about its fixed midpoint (the RL
benchmark's base). Tests: the accelerations keep the bar's stabilised
constraint and the areas'; the pin's reaction exerts no torque about the bar's
midpoint; the structured Jacobian and linearisation stay exact; over a rollout
with gravity, drag and every external force off, angular momentum about the
pin and energy (f_v = 1) are conserved and the bar keeps its length and
midpoint. N = 3 segments, 40 ms runs.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from octoarm.model import geometry
from octoarm.model.forces import _pressure_solve, acceleration, force_breakdown
from octoarm.model.jacobian import acceleration_jacobian
from octoarm.model.layout import DORSAL, VENTRAL, X, Y, n_muscles
from octoarm.model.linearized import linearize_acceleration
from octoarm.model.muscle import HillMuscleLaw
from octoarm.model.params import BaseCondition, square_arm, tapered_arm
from octoarm.model.posture import ArmState, straight_state
from octoarm.sim.integrators import StepControl
from octoarm.sim.schedules import ConstantActivation
from octoarm.sim.simulate import simulate

N = 3
SEG_M = 0.012
# Sums of O(1) products after a small, well-conditioned solve: ~1e-13 of the largest term.
CANCELLATION_RTOL = 1e-11
# Both exact derivatives in float64, differing in summation order (as tests/test_jacobian.py).
JACOBIAN_RTOL = 1e-12
# Angular momentum and energy are kept to the integration tolerance only: as
# tests/test_simulate.py (drift ~rtol of the scale m |x| |v|; energy within 10 rtol K_max).
ANGULAR_MOMENTUM_FACTOR = 1.0
ENERGY_DRIFT_FACTOR = 10.0
# The bar's length and midpoint are held by Baumgarte's term (omega = 200 rad/s) against an
# integration error of ~rtol: their residual stays at the level of the position tolerance.
BAR_TOL_M = 1e-9
AREA_RTOL = 1e-6


def pinned(arm_fn=square_arm, **kwargs):
    return arm_fn(N, SEG_M * N, base_condition=BaseCondition.PINNED, **kwargs)


def _rotate_about(points, centre, angle):
    c, s = np.cos(angle), np.sin(angle)
    rot = np.array([[c, -s], [s, c]])
    return (points - centre) @ rot.T + centre


def base_centre(params):
    rest = np.asarray(params.rest_positions)
    return 0.5 * (rest[0, VENTRAL] + rest[0, DORSAL])


def pinned_state(params, seed, angle=0.5, spin=4.0, drift_m=0.0):
    """The arm rotated by ``angle`` about the pin, perturbed, spinning at ``spin`` rad/s about it
    and moving, the base bar on its constraint unless ``drift_m`` (m) moves its nodes off it."""
    rng = np.random.default_rng(seed)
    c = base_centre(params)
    rest = np.asarray(params.rest_positions)
    pos = _rotate_about(rest, c, angle)
    pos[1:] += 2e-4 * rng.standard_normal(pos[1:].shape)
    rel = pos - c
    vel = spin * np.stack([-rel[..., 1], rel[..., 0]], axis=-1)
    vel[1:] += 0.05 * rng.standard_normal(vel[1:].shape)
    if drift_m:
        pos[0] += drift_m * rng.standard_normal((2, 2))
        vel[0] += 1e3 * drift_m * rng.standard_normal((2, 2))
    act = rng.uniform(0.0, 1.0, n_muscles(params.n_segments))
    return jnp.asarray(pos), jnp.asarray(vel), jnp.asarray(act)


def bar_constraint(params, pos, vel):
    """(phi, dphi/dt): midpoint offset (2) and (|r|^2 - w^2)/(2w) of the bar, written out here."""
    rest = np.asarray(params.rest_positions)
    w = np.linalg.norm(rest[0, DORSAL] - rest[0, VENTRAL])
    v, d = np.asarray(pos)[..., 0, VENTRAL, :], np.asarray(pos)[..., 0, DORSAL, :]
    vd, dd = np.asarray(vel)[..., 0, VENTRAL, :], np.asarray(vel)[..., 0, DORSAL, :]
    r, rd = d - v, dd - vd
    phi = np.concatenate([0.5 * (v + d) - base_centre(params), (np.sum(r * r, -1) - w**2)[..., None] / (2 * w)],
                         axis=-1)
    dphi = np.concatenate([0.5 * (vd + dd), np.sum(r * rd, -1)[..., None] / w], axis=-1)
    return phi, dphi


@pytest.mark.parametrize("drift_m", [0.0, 1e-5])
def test_accelerations_keep_the_stabilised_bar_and_area_constraints(drift_m):
    """phi'' = -2 zeta omega phi' - omega^2 phi for the bar (midpoint and length), and
    A'' = -2 zeta omega A' - omega^2 (A - A_0) for every area (MODEL.md 5.5), exactly."""
    params = pinned(tapered_arm, width_tip_m=0.008)
    pos, vel, act = pinned_state(params, 0, drift_m=drift_m)
    ext = jnp.asarray(0.01 * np.random.default_rng(9).standard_normal(pos.shape))
    acc = np.asarray(acceleration(params, pos, vel, act, ext))
    zeta, omega = float(params.baumgarte_zeta), float(params.baumgarte_omega)
    w = float(np.linalg.norm(np.asarray(params.rest_positions[0, DORSAL] - params.rest_positions[0, VENTRAL])))
    phi, dphi = bar_constraint(params, pos, vel)
    v, d = np.asarray(pos)[0]
    vd, dd = np.asarray(vel)[0]
    ddphi = np.concatenate([0.5 * (acc[0, VENTRAL] + acc[0, DORSAL]),
                            [((d - v) @ (acc[0, DORSAL] - acc[0, VENTRAL]) + (dd - vd) @ (dd - vd)) / w]])
    expected = -2 * zeta * omega * dphi - omega**2 * phi
    scale = np.abs(acc[0]).max()
    np.testing.assert_allclose(ddphi, expected, rtol=0, atol=CANCELLATION_RTOL * scale)
    # the area constraint of every segment, segment 0 (shared with the bar) included
    grads = geometry.corner_area_gradients(pos)
    a_dd = np.asarray(jnp.sum(grads * geometry.segment_corners(jnp.asarray(acc)), axis=(-1, -2))
                      - geometry.area_gamma(vel))
    rate = np.asarray(geometry.area_rates(pos, vel))
    err = np.asarray(geometry.segment_areas(pos) - params.rest_area)
    expected_a = -2 * zeta * omega * rate - omega**2 * err
    np.testing.assert_allclose(a_dd, expected_a, rtol=0,
                               atol=CANCELLATION_RTOL * float(np.abs(np.asarray(grads)).max()) * scale)
    # premise: the base accelerates (it is not clamped)
    assert scale > 1.0


def test_pin_reaction_exerts_no_torque_about_the_bar_midpoint():
    """J^T mu: equal midpoint forces on both nodes plus a tension along the bar, so its torque
    about the bar's own midpoint vanishes in every part (static, external, dynamic, Baumgarte)."""
    params = pinned(tapered_arm, width_tip_m=0.008)
    pos, vel, act = pinned_state(params, 1, drift_m=1e-5)
    ext = jnp.asarray(0.01 * np.random.default_rng(2).standard_normal(pos.shape))
    fb = force_breakdown(params, pos, vel, act, ext)
    mid = 0.5 * (np.asarray(pos)[0, VENTRAL] + np.asarray(pos)[0, DORSAL])
    for name in ("static", "external", "dynamic", "baumgarte"):
        f = np.asarray(getattr(fb.base, name))
        rel = np.asarray(pos)[0] - mid
        torque = np.sum(rel[:, X] * f[0, :, Y] - rel[:, Y] * f[0, :, X])
        scale = np.abs(f).max() * np.abs(rel).max()
        assert scale > 0, name
        assert abs(torque) <= CANCELLATION_RTOL * scale, (name, torque, scale)
        np.testing.assert_array_equal(f[1:], 0.0)
    # the static force counts the pin's static part, and it is velocity-free
    fb0 = force_breakdown(params, pos, 3.0 * vel, act, ext)
    np.testing.assert_allclose(np.asarray(fb0.static()), np.asarray(fb.static()), rtol=0,
                               atol=CANCELLATION_RTOL * float(np.abs(np.asarray(fb.static())).max()))


@eqx.filter_jit
def _derivatives(params, pos, vel, act, ext, dq, dv, dl):
    """jacfwd's dense Jacobian, the structured one, the linearisation's acceleration, the
    acceleration itself, and jvp's and the linearisation's tangents (dq, dv, dl: columns last).

    Compiled once for both drifts (same shapes): op by op it took 3x longer, same numbers.
    """
    n = pos.size

    def flat_acc(y):
        return acceleration(params, y[:n].reshape(pos.shape), y[n:].reshape(pos.shape), act, ext).ravel()

    def one(a, b, c):
        return jax.jvp(lambda q, w, f: acceleration(params, q, w, act, f), (pos, vel, ext), (a, b, c))[1]

    y = jnp.concatenate([pos.ravel(), vel.ravel()])
    lin = linearize_acceleration(params, pos, vel, act, ext)
    return (jax.jacfwd(flat_acc)(y), acceleration_jacobian(params, pos, vel, act, ext),
            lin.acceleration, flat_acc(y).reshape(pos.shape),
            jax.vmap(one, in_axes=-1, out_axes=-1)(dq, dv, dl), lin.apply(dq, dv, dl))


@pytest.mark.parametrize("drift_m", [0.0, 1e-5])
def test_structured_jacobian_equals_jacfwd_with_a_pinned_base(drift_m):
    params = pinned(tapered_arm, width_tip_m=0.008)
    pos, vel, act = pinned_state(params, 3, drift_m=drift_m)
    ext = jnp.asarray(0.01 * np.random.default_rng(4).standard_normal(pos.shape))
    # the load columns too (the linearisation's third input)
    rng = np.random.default_rng(6)
    dq, dv, dl = (jnp.asarray(rng.standard_normal(pos.shape + (5,))) * s for s in (1e-3, 1e-2, 1e-2))
    dense, structured, lin_acc, acc, expected, got = (
        np.asarray(a) for a in _derivatives(params, pos, vel, act, ext, dq, dv, dl))
    scale = np.abs(dense).max()
    np.testing.assert_allclose(structured / scale, dense / scale, rtol=0, atol=JACOBIAN_RTOL)
    assert np.abs(dense[:4]).max() > 1e-3 * scale  # premise: the base rows are not zero
    np.testing.assert_allclose(lin_acc, acc, rtol=0, atol=JACOBIAN_RTOL * float(np.abs(lin_acc).max()))
    np.testing.assert_allclose(got, expected, rtol=0, atol=JACOBIAN_RTOL * np.abs(expected).max())


def _clamped_copy_velocity(params, pos, vel):
    """Remove from vel the part that changes the areas, the base held: v - M^-1 G^T S^-1 G v."""
    clamped = square_arm(N, SEG_M * N, muscle_law=params.muscle_law, gravity=0.0, c_tan=0.0, c_per=0.0)
    grads = geometry.corner_area_gradients(pos)
    rate = jnp.sum(grads * geometry.segment_corners(vel), axis=(-1, -2))
    lam = _pressure_solve(clamped, grads, rate[:, None])[:, 0]
    return vel - geometry.scatter_corners(grads * lam[:, None, None]) * clamped.inverse_mass[..., None]


ROLL_TIMES = np.linspace(0.0, 0.04, 21)
ROLL_RTOL = 1e-7


@pytest.fixture(scope="module")
def pinned_run():
    """Pinned, gravity, drag and loads off, f_v = 1; the straight arm spinning at 5 rad/s about
    the pin, deforming, with a bending activation (dorsal 0.6, ventral 0.2, transverse 0.4)."""
    params = pinned(muscle_law=HillMuscleLaw(velocity_dependent=False), gravity=0.0, c_tan=0.0,
                    c_per=0.0)
    pos = straight_state(params).positions
    c = base_centre(params)
    rel = pos - c
    spin = 5.0 * jnp.stack([-rel[..., 1], rel[..., 0]], axis=-1)
    noise = jnp.asarray(0.1 * np.random.default_rng(7).normal(size=pos.shape)).at[0].set(0.0)
    vel = spin + _clamped_copy_velocity(params, pos, noise)
    act = np.concatenate([np.full(N, 0.2), np.full(N, 0.6), np.full(N + 1, 0.4)])
    n = pos.size
    atol = jnp.concatenate([jnp.full(n, 1e-9 * ROLL_RTOL / 1e-6), jnp.full(n, 1e-7 * ROLL_RTOL / 1e-6)])
    control = StepControl(rtol=jnp.asarray(ROLL_RTOL), atol=atol, h_initial=jnp.asarray(1e-5))
    traj = simulate(params, ArmState(pos, vel), ConstantActivation.build(params, act), ROLL_TIMES,
                    control=control, progress=False)
    return params, traj


def test_pinned_rollout_conserves_angular_momentum_about_the_pin(pinned_run):
    """Muscles and pressure are internal and torque-free, the pin's force acts at the midpoint:
    L = sum m (x - c) x v about the pin is constant (to the integration tolerance)."""
    params, traj = pinned_run
    m = np.asarray(params.node_mass)
    x = np.asarray(traj.positions) - base_centre(params)
    v = np.asarray(traj.velocities)
    ang = np.einsum("ij,tij->t", m, x[..., X] * v[..., Y] - x[..., Y] * v[..., X])
    scale = np.max(np.einsum("ij,tij->t", m, np.linalg.norm(x, axis=-1) * np.linalg.norm(v, axis=-1)))
    drift = np.abs(ang - ang[0]).max() / scale
    print(f"angular momentum drift about the pin: {drift:.3g} of its scale")
    assert drift <= ANGULAR_MOMENTUM_FACTOR * ROLL_RTOL
    # premise: the base bar turns, and not at a constant rate (it trades momentum with the arm)
    bar = x[:, 0, DORSAL] - x[:, 0, VENTRAL]
    angle = np.unwrap(np.arctan2(bar[:, 1], bar[:, 0]))
    assert abs(angle[-1] - angle[0]) > 0.05
    rate = np.diff(angle) / np.diff(ROLL_TIMES)
    assert np.ptp(rate) > 0.1 * np.abs(rate).max()
    # and linear momentum is not conserved: the pin pushes (a check that the pin is there)
    p = np.einsum("ij,tijk->tk", m, v)
    assert np.abs(p - p[0]).max() > 1e3 * ROLL_RTOL * np.abs(p).max()


def test_pinned_rollout_holds_the_bar_and_conserves_energy(pinned_run):
    """The bar keeps its length and its midpoint; kinetic + muscle elastic energy is constant
    (the pin's reaction does no work on a motion that keeps the constraint)."""
    params, traj = pinned_run
    phi, _ = bar_constraint(params, traj.positions, traj.velocities)
    assert np.abs(phi).max() < BAR_TOL_M, np.abs(phi).max()
    e = np.asarray(traj.energy_kinetic + traj.energy_elastic + traj.energy_gravitational)
    k_max = float(np.max(traj.energy_kinetic))
    drift = np.abs(e - e[0]).max() / k_max
    print(f"energy drift: {drift:.3g} of max kinetic energy")
    assert drift <= ENERGY_DRIFT_FACTOR * ROLL_RTOL
    assert traj.max_area_error < AREA_RTOL
    # premise: elastic energy is exchanged, far more than the drift
    el = np.asarray(traj.energy_elastic)
    assert np.ptp(el) > 100 * drift * k_max


def test_base_condition_values_and_conflicts():
    assert square_arm(2, 0.02).base_condition is BaseCondition.CLAMPED
    assert square_arm(2, 0.02).clamp_base
    assert square_arm(2, 0.02, clamp_base=False).base_condition is BaseCondition.FREE
    arm = square_arm(2, 0.02, base_condition="pinned")
    assert arm.base_condition is BaseCondition.PINNED and not arm.clamp_base
    np.testing.assert_array_equal(np.asarray(arm.inverse_mass), 1.0 / np.asarray(arm.node_mass))
    with pytest.raises(ValueError, match="clamp_base=False conflicts"):
        square_arm(2, 0.02, clamp_base=False, base_condition=BaseCondition.PINNED)
    with pytest.raises(ValueError, match="base_condition must be one of.*'hinged'"):
        square_arm(2, 0.02, base_condition="hinged")


def test_relaxed_statics_of_a_pinned_arm_move_the_base_only_by_turning_it():
    """The exact relaxed limit (stiffness/limits.py) relaxes over admissible displacements: with
    a pinned base, 4(N+1) coordinates less N areas less the bar's 3 constraints, and every one
    of them moves the base nodes as a turn about the midpoint (dv_0 = -dd_0, normal to the bar)."""
    from octoarm.stiffness.limits import ArmMechanics, reduced_statics

    params = pinned()
    state = straight_state(params)
    rs = reduced_statics(ArmMechanics(params), state, jnp.full(n_muscles(N), 0.3))
    basis = np.asarray(rs.basis)
    assert basis.shape == (4 * (N + 1), 4 * (N + 1) - N - 3)
    base = basis[:4]  # (x_v, y_v, x_d, y_d) of boundary 0 per admissible direction
    np.testing.assert_allclose(base[:2] + base[2:], 0.0, atol=1e-14)
    r = np.asarray(params.rest_positions[0, DORSAL] - params.rest_positions[0, VENTRAL])
    np.testing.assert_allclose(r @ (base[2:] - base[:2]), 0.0, atol=1e-14 * np.abs(r).max())
    assert np.abs(base).max() > 0.1  # premise: the base does turn in some direction
