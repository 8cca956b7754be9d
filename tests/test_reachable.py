"""The reachable set of stiffness ellipses (issue 17): exact structure, not numbers to match;
and the co-contraction gain of an impedance-controlled motion designed on that structure.

A 2-segment arm (the design tests' arm, so the compiled equilibrium and impedance are shared),
gravity off so that the straight arm is an equilibrium of symmetric activations and the set is
mirror-symmetric.
"""

import jax.numpy as jnp
import numpy as np
import pytest

from octoarm.model.equilibrium import solve_equilibrium
from octoarm.model.forces import muscle_state
from octoarm.model.params import tapered_arm
from octoarm.model.posture import straight_state
from octoarm.sim.schedules import CoContractionGain, SigmoidProfile
from octoarm.stiffness.design import Parameterisation, activation_basis
from octoarm.stiffness.impedance import point_impedance, probe_convention
from octoarm.stiffness.interface import OctopusArmModel
from octoarm.stiffness.motion import StiffnessMeasure, quasi_static_gains, stiffness_along
from octoarm.stiffness.reachable import posture_holding_map, reachable_impedance, sample_thetas

N = 2


@pytest.fixture(scope="module")
def arm():
    return tapered_arm(N, length_m=0.024, width_base_m=0.012, width_tip_m=0.009, gravity=0.0)


def test_at_a_held_posture_co_contraction_scales_the_stiffness(arm):
    """The static force along the manifold at a fixed posture is affine in the activation,
    E a + e (the same E and e from any activation: exact). With gravity off and every muscle at
    or below its optimal length (no passive force) e = 0, so the force is linear in a: the
    activation a holding the posture is a null vector of E, and so is alpha a. Scaling the
    co-contraction by alpha holds the same posture and scales the whole 3x3 K (the reduced
    Hessian is linear in a, K its shorted operator) by alpha, exactly. The base transverse
    muscle joins the two clamped nodes: its column of E is zero."""
    from octoarm.model.posture import ArmState

    act = np.array([0.6, 0.6, 0.5, 0.5, 0.5, 0.5, 0.5])
    eq = solve_equilibrium(arm, jnp.asarray(act), straight_state(arm).positions)
    e_mat, e_vec = posture_holding_map(arm, eq.positions, act)
    scale = np.abs(e_mat).max()
    rng = np.random.default_rng(0)
    e_b, f_b = posture_holding_map(arm, eq.positions, rng.uniform(0.2, 0.9, act.size))
    np.testing.assert_allclose(e_b, e_mat, atol=1e-12 * scale)  # the same E at any activation
    np.testing.assert_allclose(f_b, e_vec, atol=1e-12 * scale)
    assert np.abs(e_mat[:, 2 * N]).max() == 0.0
    assert np.abs(e_vec).max() < 1e-12 * scale  # no passive force, no gravity
    alpha = 1.5
    assert np.abs(e_mat @ (alpha * act)).max() < 1e-9  # alpha a holds it (Newton's tolerance)
    pos = jnp.stack([eq.positions, eq.positions])
    imp = point_impedance(OctopusArmModel(arm), ArmState(pos, jnp.zeros_like(pos)),
                          jnp.asarray(np.stack([act, alpha * act])), [0, 1])
    k = np.asarray(imp.K[:, 1])
    np.testing.assert_allclose(k[1], alpha * k[0], rtol=1e-9, atol=1e-9 * np.abs(k[0]).max())
    assert float(imp.equilibrium_residual.max()) < 1e-9


def test_reachable_set_holds_its_postures_and_is_mirror_symmetric(arm):
    """Sobol samples of the per-segment-group activations and their mirror images (ventral and
    dorsal swapped): every sample's posture is an equilibrium; the ellipses are those of the
    exact limit at that posture; with gravity off the mirror image of a sample gives the mirrored
    posture, so the same size, shape and rotational stiffness and the opposite orientation from
    the arm tangent (exact up to Newton's tolerance)."""
    basis = activation_basis(N, Parameterisation.SEGMENT_GROUP)
    thetas = sample_thetas(basis.matrix.shape[1], 4, min_activation=0.3, seed=1)
    mirrored = thetas[:, [2, 3, 0, 1, 4, 5]]  # (ventral_0, ventral_1, dorsal_0, dorsal_1, ...)
    rs = reachable_impedance(arm, basis, np.concatenate([thetas, mirrored]), [0, 1])
    assert np.all(rs.held) and np.all(rs.residual_n < 1e-9) and np.all(rs.stable)
    assert np.all((rs.activation >= 0.3 - 1e-15) & (rs.activation <= 1.0))
    n = len(thetas)
    for name in ("size", "shape", "K_rotational", "eig_major", "eig_minor"):
        v = getattr(rs, name)
        np.testing.assert_allclose(v[n:], v[:n], rtol=1e-7, err_msg=name)
    np.testing.assert_allclose(rs.delta_orientation_deg[n:], -rs.delta_orientation_deg[:n],
                               atol=1e-6)
    # the mirrored posture: x kept, y negated, ventral and dorsal nodes swapped
    np.testing.assert_allclose(rs.positions[n:, :, :, 0], rs.positions[:n, :, ::-1, 0], atol=1e-10)
    np.testing.assert_allclose(rs.positions[n:, :, :, 1], -rs.positions[:n, :, ::-1, 1], atol=1e-10)
    # the ellipses are the exact limit's at each held posture (an independent evaluation)
    from octoarm.model.posture import ArmState

    k0 = point_impedance(OctopusArmModel(arm), ArmState(jnp.asarray(rs.positions[:1]),
                                                        jnp.zeros_like(jnp.asarray(rs.positions[:1]))),
                         jnp.asarray(rs.activation[:1]), [0, 1])
    np.testing.assert_allclose(rs.K_translational[0], np.asarray(probe_convention(
        k0.K_translational[0])), rtol=1e-12)
    # the samples spread: the set is not a point (a range of sizes and orientations)
    assert np.ptp(np.log(rs.size[:, 1])) > 0.1 and np.ptp(rs.delta_orientation_deg[:, 1]) > 1.0


# ---- the impedance-controlled motion (issue 17, 3): a common co-contraction gain -------------
# The quasi-static design of octoarm.stiffness.motion rests on the scaling above: with gravity
# off and no passive force the posture held by a is held by g a and K(g a) = g K(a), so the
# gain for a target m* of any measure of degree 1 in K is g = m* / m(a), reached in one step.
# Here (not in a file of their own) so that they reuse this module's compiled kernels.

# the designer's stopping tolerance on |log(m / m*)|; the gain it returns is a root to this
DESIGN_TOL = 1e-10
# Newton's equilibrium tolerance (solve_equilibrium: 1e-9 N residual, 1e-13 m step) propagates
# to K through its Hessian: relative ~1e-9 on these arms
EQUILIBRIUM_RTOL = 1e-8


def _groups(v, d, t):
    return np.concatenate([np.full(N, v), np.full(N, d), np.full(N + 1, t)])


# three instants of a reach: a ventral bias giving way to a balanced co-contraction
REACH = np.stack([_groups(0.55, 0.45, 0.45), _groups(0.5, 0.5, 0.5), _groups(0.45, 0.45, 0.4)])


def _arm(gravity):
    return tapered_arm(N, length_m=0.024, width_base_m=0.012, width_tip_m=0.009, gravity=gravity)


@pytest.mark.parametrize("measure", [StiffnessMeasure.TANGENTIAL, StiffnessMeasure.ROTATIONAL])
def test_without_gravity_and_passive_force_the_gain_is_the_stiffness_ratio(measure):
    """Closed form (the comment above): g_i = m*_i / m(q*(a_i), a_i), the posture that of a_i."""
    arm = _arm(0.0)
    start = np.asarray(straight_state(arm).positions)
    eqs = [solve_equilibrium(arm, jnp.asarray(a), start).positions for a in REACH]
    for a, pos in zip(REACH, eqs):  # the closed form's premise: no muscle past optimal length
        lam = np.asarray(muscle_state(arm, pos, jnp.zeros_like(pos), jnp.asarray(a)).length) \
            / np.asarray(arm.muscle_optimal_length)
        assert lam.max() <= 1.0, lam
    pos = jnp.stack(eqs)
    m_unit = stiffness_along(arm, pos, jnp.zeros_like(pos), jnp.asarray(REACH), 1, measure)
    target = m_unit[0] * np.array([1.3, 1.0, 0.8])  # a profile unlike the reach's own
    qs = quasi_static_gains(arm, np.array([0.0, 0.1, 0.2]), REACH, target, 1, measure, start,
                            tol=DESIGN_TOL)
    np.testing.assert_allclose(qs.gain, target / m_unit, rtol=EQUILIBRIUM_RTOL)
    np.testing.assert_allclose(qs.positions, np.asarray(pos), atol=1e-9)
    assert np.all(qs.evaluations <= 2)  # the scaling step is exact: one check evaluation
    assert not qs.at_bound.any()


def test_with_gravity_the_designed_gain_meets_the_target_at_its_held_posture():
    """With gravity the posture moves with the gain and the ratio is no longer exact; the
    designed gain must still be a root: an independent evaluation (the exact limit at the
    returned posture, which must be an equilibrium of g a) meets the target to the design
    tolerance, and the gain differs from the plain ratio (gravity's share)."""
    arm = _arm(9.81)
    start = np.asarray(straight_state(arm).positions)
    measure = StiffnessMeasure.TANGENTIAL
    plain = jnp.asarray(np.stack([np.asarray(solve_equilibrium(arm, jnp.asarray(a), start)
                                             .positions) for a in REACH]))
    m_plain = stiffness_along(arm, plain, jnp.zeros_like(plain), jnp.asarray(REACH), 1, measure)
    target = np.array([1.4, 1.0, 0.7]) * m_plain[0]
    qs = quasi_static_gains(arm, np.array([0.0, 0.1, 0.2]), REACH, target, 1, measure, start,
                            tol=DESIGN_TOL)
    act = qs.gain[:, None] * REACH
    np.testing.assert_allclose(qs.activation, act, rtol=1e-15)
    for a, p in zip(act, qs.positions):
        again = solve_equilibrium(arm, jnp.asarray(a), jnp.asarray(p))
        assert again.residual_force_n < 1e-9
        np.testing.assert_allclose(np.asarray(again.positions), p, atol=1e-12)
    pos = jnp.asarray(qs.positions)
    m = stiffness_along(arm, pos, jnp.zeros_like(pos), jnp.asarray(act), 1, measure)
    np.testing.assert_allclose(m, target, rtol=EQUILIBRIUM_RTOL + DESIGN_TOL)
    np.testing.assert_allclose(qs.achieved, m, rtol=1e-12)
    assert np.max(np.abs(qs.relative_error)) < 2 * DESIGN_TOL
    assert np.max(np.abs(qs.gain - target / m_plain)) > 1e-6  # gravity moves the posture


def test_identity_gain_leaves_the_reach_unchanged_and_the_gain_scales_it():
    """g = 1 gives the reach's activations bit for bit; any g scales them at every instant,
    piecewise-linearly in time between the gain's knots."""
    arm = _arm(0.0)
    m = 3 * N + 1
    rng = np.random.default_rng(3)
    base = SigmoidProfile(jnp.asarray(rng.uniform(0.1, 0.3, m)), jnp.asarray(rng.uniform(0, 0.3, m)),
                          jnp.asarray(rng.uniform(0, 0.2, m)), jnp.full(m, 0.02))
    times = np.linspace(0.0, 0.3, 31)
    knots = np.array([0.0, 0.1, 0.25])
    ident = CoContractionGain.build(arm, base, knots, np.ones(3))
    a_base = np.stack([np.asarray(base(jnp.asarray(t))) for t in times])
    a_id = np.stack([np.asarray(ident(jnp.asarray(t))) for t in times])
    assert np.array_equal(a_id, a_base)
    gain = np.array([1.5, 0.5, 2.0])
    mod = CoContractionGain.build(arm, base, knots, gain)
    a_mod = np.stack([np.asarray(mod(jnp.asarray(t))) for t in times])
    np.testing.assert_allclose(a_mod, np.interp(times, knots, gain)[:, None] * a_base,
                               rtol=1e-15)


def test_bad_gain_is_named():
    arm = _arm(0.0)
    m = 3 * N + 1
    base = SigmoidProfile(jnp.full(m, 0.2), jnp.zeros(m), jnp.zeros(m), jnp.ones(m))
    with pytest.raises(ValueError, match="gain"):
        CoContractionGain.build(arm, base, [0.0, 1.0], [1.0, -0.5])
    with pytest.raises(ValueError, match="times_s"):
        CoContractionGain.build(arm, base, [1.0, 0.0], [1.0, 1.0])
    with pytest.raises(ValueError, match="target"):
        quasi_static_gains(arm, np.array([0.0]), REACH[:1], np.array([-1.0]), 1,
                           StiffnessMeasure.TANGENTIAL, np.asarray(straight_state(arm).positions))
