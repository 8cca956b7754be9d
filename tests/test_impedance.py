"""The 3x3 point impedance of a boundary (issue 17): stiffness K, damping B, inertia Lambda.

Closed forms for a single segment of linear springs (derived by hand below, in the manner of
the paper's Appendices A and B: Lagrangian with the constant-area constraint); K symmetric at
an equilibrium of a conservative arm; the translational part of K equal to the 2x2 relaxed
limit of :mod:`octoarm.stiffness.limits`; the perturbation (probe) estimate converging to the
exact limit; the velocity-perturbation estimate of B converging to the exact B.
"""

import jax.numpy as jnp
import numpy as np
import pytest

from octoarm.model.equilibrium import solve_equilibrium
from octoarm.model.muscle import LinearMuscleLaw
from octoarm.model.params import build_arm, tapered_arm
from octoarm.model.posture import ArmState, straight_state
from octoarm.stiffness.impedance import (
    arm_boundary_nodes,
    point_impedance,
    probe_convention,
    probe_impedance,
    velocity_perturbation_damping,
)
from octoarm.stiffness.interface import OctopusArmModel
from octoarm.model.options import StaticPressureLoad
from octoarm.stiffness.limits import ArmMechanics, relaxed_limit

# ---- the single segment of linear springs -----------------------------------------------

W_M = 0.010  # boundary width (both boundaries), m
L_M = 0.015  # segment length, m
ACTIVATION = 0.6  # every muscle; with depth = width the rectangle is the equilibrium (below)
T_A, T_P, ALPHA = 1.32e5, 2e3, 9.0  # LinearMuscleLaw moduli (N/m^2) and damping (N s/m^2)


def _segment(zero_force_fraction):
    law = LinearMuscleLaw(active_modulus=T_A, passive_modulus=T_P, damping_coefficient=ALPHA,
                          zero_force_fraction=zero_force_fraction)
    return build_arm(np.array([W_M, W_M]), np.array([L_M]), np.array([L_M * W_M * W_M]),
                     muscle_law=law, gravity=0.0)


def _springs(params, f):
    """Each muscle j of the linear law is a spring k_j = (A_j / l_r,j)(T_p + a T_a) of rest
    length f l_r,j and damping c_j = (A_j / l_r,j) alpha. Returns the longitudinal (ventral =
    dorsal) k_l, tension T, damping c_l; the tip transverse k_t; the tip node mass m."""
    area = np.asarray(params.muscle_area)
    l_r = np.asarray(params.muscle_rest_length)
    k = area / l_r * (T_P + ACTIVATION * T_A)
    k_l, k_t = k[0], k[3]  # layout for N = 1: ventral, dorsal, transverse 0, transverse 1
    tension = k_l * (L_M - f * l_r[0])
    c_l = area[0] / l_r[0] * ALPHA
    return k_l, tension, c_l, k_t, float(np.asarray(params.node_mass)[1, 0])


def closed_form_segment(k_l, tension, c_l, k_t, m):
    """K, B and Lambda over (x, y, theta) of the tip boundary of one clamped segment.

    Derivation. Base nodes v0 = (0, -W/2), d0 = (0, W/2) fixed. Tip boundary: midpoint
    c = (x, y), angle theta of d1 - v1 from +y, width w: v1 = c + (w/2)(sin th, -cos th),
    d1 = c - (w/2)(sin th, -cos th). At the rectangle x = L, y = 0, th = 0, w = W; write
    dx, dy, dth, dw for the increments. Springs: ventral and dorsal k_l of rest length L0
    (tension T = k_l (L - L0) each), tip transverse k_t of tension T_t.

    Lengths to second order: l_V = L + a + b^2/(2L) with a = dx + (W/2) dth + (dw/2) dth,
    b = dy - dw/2 + (W/4) dth^2; l_D likewise with a' = dx - (W/2) dth - (dw/2) dth,
    b' = dy + dw/2 - (W/4) dth^2. So (a + a' = 2 dx, b^2 + b'^2 = 2 dy^2 + dw^2/2)

        V = const + 2T dx + (T/L)(dy^2 + dw^2/4) + k_l dx^2 + k_l W^2 dth^2 / 4
                  + T_t dw + (k_t/2) dw^2.

    Area (shoelace v0 v1 d1 d0): A = (W/2) x + (w/2)(x cos th + y sin th)
        = WL + W dx + (L/2) dw + dw dx / 2 - W L dth^2 / 4 + W dy dth / 2 + ...

    Equilibrium (grad V = p grad A at first order): dx gives p = 2T/W (2D pressure), dw gives
    T_t = T L / W (here: with depth = width, equal activations satisfy it). The relaxed
    stiffness is the Hessian of V - p (A - A0) on the tangent space W dx + (L/2) dw = 0, i.e.
    dw = -(2W/L) dx (the curvature of the manifold enters through grad(V - pA) = 0 only):

        K_xx = 2 k_l + 4 k_t W^2/L^2 + 4T/L + 2T W^2/L^3,   K_yy = 2T/L,
        K_thth = k_l W^2/2 + T L,   K_yth = -T,   K_xy = K_xth = 0.

    Damping, the boundary moved rigidly (dw/dt = 0) with the rest at rest: the longitudinal
    muscles lengthen at xdot +- (W/2) thdot, their damping c_l times that pulls the tip nodes
    along -x: Q_x = -2 c_l xdot, Q_th = -(c_l W^2/2) thdot. The dynamic pressure answers the
    damping force, p = -S^-1 G M^-1 f with G = (W/2, -L/2; W/2, L/2) on (v1, d1),
    S = (W^2 + L^2)/(2m): p = 2 W c_l xdot / (W^2 + L^2), Q_x += W p. Hence

        B_xx = 2 c_l L^2 / (L^2 + W^2),   B_thth = c_l W^2 / 2,   the rest 0
        (drag is quadratic in the velocity: no linear damping at rest).

    Inertia (J a J^T)^-1, a = M^-1 - M^-1 G^T S^-1 G M^-1, J the site map (c: 1/2 per node;
    theta: -+n/W): J J^T = diag(1/2, 1/2, 2/W^2), J G^T = (W/2, 0, 0), G G^T = (W^2+L^2)/2:

        Lambda = m diag(2 (W^2 + L^2)/L^2, 2, W^2/2).
    """
    w, l, t = W_M, L_M, tension
    k = np.zeros((3, 3))
    k[0, 0] = 2 * k_l + 4 * k_t * w**2 / l**2 + 4 * t / l + 2 * t * w**2 / l**3
    k[1, 1] = 2 * t / l
    k[2, 2] = k_l * w**2 / 2 + t * l
    k[1, 2] = k[2, 1] = -t
    b = np.diag([2 * c_l * l**2 / (l**2 + w**2), 0.0, c_l * w**2 / 2])
    lam = m * np.diag([2 * (w**2 + l**2) / l**2, 2.0, w**2 / 2])
    return k, b, lam


# closed form against AD of float64 physics: entries ~1e2..1e3, round-off ~1e-13 relative,
# amplified by the inverse of the 3x3 compliance (condition ~1e4 in mixed units): 1e-9
CLOSED_FORM_RTOL = 1e-9


def _scaled_err(a, b):
    """Largest entry error, each entry scaled by sqrt(|b_ii b_jj|) (mixed units N/m, N/rad,
    N m/rad): a dimensionless relative error of the matrix."""
    d = np.sqrt(np.abs(np.diag(b)))
    d = np.where(d > 0, d, 1.0)
    return float(np.max(np.abs(a - b) / np.outer(d, d)))


@pytest.mark.parametrize("zero_force_fraction", [0.0, 0.8], ids=["appendix_A", "appendix_B"])
def test_single_segment_impedance_matches_closed_form(zero_force_fraction):
    """Appendix A (zero rest length) and B (rest length 0.8 l_r) springs."""
    params = _segment(zero_force_fraction)
    act = jnp.full(4, ACTIVATION)
    state = ArmState(params.rest_positions[None], jnp.zeros_like(params.rest_positions)[None])
    model = OctopusArmModel(params)
    imp = point_impedance(model, state, act[None], [0])
    k_cf, b_cf, lam_cf = closed_form_segment(*_springs(params, zero_force_fraction))
    assert float(imp.equilibrium_residual[0]) < 1e-12  # the rectangle is the equilibrium
    assert bool(imp.stable[0]) and not bool(imp.singular[0, 0])
    errs = [_scaled_err(np.asarray(x[0, 0]), cf)
            for x, cf in ((imp.K, k_cf), (imp.B, b_cf), (imp.inertia, lam_cf))]
    assert max(errs) < CLOSED_FORM_RTOL, errs


# ---- a bent conservative arm (N = 3) -------------------------------------------------------

N = 3
SITES = [0, 1, 2]


@pytest.fixture(scope="module")
def bent_equilibrium():
    """A 3-segment arm bent by differential activation, at its static equilibrium, gravity on."""
    params = tapered_arm(N, length_m=0.036, width_base_m=0.012, width_tip_m=0.008)
    act = jnp.concatenate([jnp.full(N, 0.7), jnp.full(N, 0.5), jnp.full(N + 1, 0.6)])
    eq = solve_equilibrium(params, act, straight_state(params).positions)  # bent 24 deg at tip
    state = ArmState(eq.positions[None], jnp.zeros_like(eq.positions)[None])
    return params, state, act[None]


# symmetry and Schur-complement identity at a Newton equilibrium (residual 1e-9 N): the
# residual enters K through the pressure term at ~1e-9 N / 1e-3 m relative to ~1e2 N/m
SYMMETRY_RTOL = 1e-7


def test_bent_arm_k_symmetric_and_translational_part_is_the_relaxed_limit(bent_equilibrium):
    """Conservative static forces (muscle elastic, gravity, static pressure) at an equilibrium:
    K is a Hessian, symmetric. With theta free, the translational stiffness is the Schur
    complement K_tt - K_tr K_rr^-1 K_rt, the stiffness for the total force; the 2x2 relaxed limit
    takes the mean of the two nodes' static forces as the site force (STIFFNESS.md 2.4), half the
    total, so it is half the Schur complement, with either force split."""
    params, state, acts = bent_equilibrium
    model = OctopusArmModel(params)
    imp = point_impedance(model, state, acts, SITES)
    k = np.asarray(imp.K[0])
    scale = np.abs(k).max()
    np.testing.assert_allclose(k, np.swapaxes(k, -1, -2), atol=SYMMETRY_RTOL * scale)
    assert float(np.max(np.asarray(imp.antisymmetric_norm))) < SYMMETRY_RTOL
    schur = k[:, :2, :2] - np.einsum("si,sj->sij", k[:, :2, 2], k[:, 2, :2]) / k[:, 2, 2, None, None]
    rel = relaxed_limit(model, state, acts, SITES)  # ForceSplit.EACH; HALF gives the same K
    # the with-external static force balances the load in the equilibrium, so its relaxed limit
    # is the load over the displacement; the configuration-only one's is not
    we = model.static_variants.index(StaticPressureLoad.WITH_EXTERNAL)
    np.testing.assert_allclose(0.5 * schur, np.asarray(rel.stiffness(we)[0]), atol=SYMMETRY_RTOL * scale)
    np.testing.assert_allclose(np.asarray(probe_convention(imp.K_translational[0])), 0.5 * schur,
                               atol=SYMMETRY_RTOL * scale)
    np.testing.assert_allclose(np.asarray(imp.K_translational[0]), schur, atol=SYMMETRY_RTOL * scale)
    # the inertia is symmetric positive definite (J a J^T with a = M^-1/2 P M^-1/2, P an
    # orthogonal projector). B is not symmetric in general: the dynamic pressure answers the
    # damping forces of the neighbouring nodes with mass weights (an oblique projection).
    lam = np.asarray(imp.inertia[0])
    np.testing.assert_allclose(lam, np.swapaxes(lam, -1, -2), atol=1e-9 * np.abs(lam).max())
    assert np.all(np.linalg.eigvalsh(lam) > 0)
    assert np.all(np.isfinite(np.asarray(imp.B)))


# Perturbation estimate (18 pushes: 16 force directions, 2 couples) from the equilibrium
# against the exact relaxed K. Intervals 0.05 s and 2 s: the transients (slowest decay rate
# ~ tens of 1/s on this arm) have not / have decayed. Measured (F = 1e-3 N): 0.23 at 0.05 s,
# 1.3e-3 at 0.2 s, 1.7e-5 at 2 s; at 2 s the rest is the nonlinearity, O(F^2) because the
# pushes come in opposite pairs (1.7e-3 at F = 1e-2 N, 1.7e-7 at 1e-4 N)
PROBE_LONG_RTOL = 2e-3


def test_probe_estimate_converges_to_the_exact_limit(bent_equilibrium):
    params, state, acts = bent_equilibrium
    model = OctopusArmModel(params)
    k_exact = np.asarray(point_impedance(model, state, acts, SITES).K[0, 1])
    errs = []
    for interval in (0.05, 2.0):
        est = probe_impedance(model, state, acts, [1], force_n=1e-3, moment_nm=1e-3 * 0.004,
                              interval_s=interval)
        errs.append(_scaled_err(np.asarray(est.K[0, 0]), k_exact))
    assert errs[1] < PROBE_LONG_RTOL and errs[0] > 3 * errs[1], errs


# central difference in the site velocity, step 1e-4 (m/s, rad/s): the drag and gamma terms are
# quadratic in the velocity (central differences exact for them) and the muscle damping smooth;
# measured 2.6e-13 (step 1e-4) and 2.1e-14 (step 1e-3) of the largest entry
VELOCITY_FD_RTOL = 1e-6


def test_damping_by_velocity_perturbation_matches_ad_on_a_moving_arm(bent_equilibrium):
    """At a moving state drag (quadratic) and the dynamic pressure's gamma contribute too."""
    params, state, acts = bent_equilibrium
    model = OctopusArmModel(params)
    rng = np.random.default_rng(3)
    vel = jnp.asarray(0.05 * rng.standard_normal(state.positions.shape)).at[:, 0].set(0.0)
    moving = ArmState(state.positions, vel)
    b_ad = np.asarray(point_impedance(model, moving, acts, SITES).B[0])
    b_fd = np.asarray(velocity_perturbation_damping(model, moving, acts, SITES, step=1e-4)[0])
    scale = np.abs(b_ad).max()
    np.testing.assert_allclose(b_fd, b_ad, atol=VELOCITY_FD_RTOL * scale)
    # the moving state's drag and gamma change B (measured 4e-4 of its largest entry at 5 cm/s)
    assert np.abs(b_ad - np.asarray(point_impedance(model, state, acts, SITES).B[0])).max() \
        > 1e-4 * scale


def test_arm_boundary_nodes_and_bad_sites():
    params = _segment(0.8)
    np.testing.assert_array_equal(arm_boundary_nodes(params), [[2, 3]])
    model = OctopusArmModel(params)
    state = ArmState(params.rest_positions[None], jnp.zeros_like(params.rest_positions)[None])
    with pytest.raises(ValueError, match="site"):
        point_impedance(model, state, jnp.full((1, 4), 0.5), [1])
