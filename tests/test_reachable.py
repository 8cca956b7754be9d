"""The reachable set of stiffness ellipses (issue 17): exact structure, not numbers to match.

A 2-segment arm (the design tests' arm, so the compiled equilibrium and impedance are shared),
gravity off so that the straight arm is an equilibrium of symmetric activations and the set is
mirror-symmetric.
"""

import jax.numpy as jnp
import numpy as np
import pytest

from octoarm.model.equilibrium import solve_equilibrium
from octoarm.model.params import tapered_arm
from octoarm.model.posture import straight_state
from octoarm.stiffness.design import Parameterisation, activation_basis
from octoarm.stiffness.impedance import point_impedance, probe_convention
from octoarm.stiffness.interface import OctopusArmModel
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
