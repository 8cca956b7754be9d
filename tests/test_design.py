"""Design of activations for a target impedance (issue 17): the round trip, the bases."""

import jax.numpy as jnp
import numpy as np
import pytest

from octoarm.model.equilibrium import solve_equilibrium
from octoarm.model.params import tapered_arm
from octoarm.model.posture import ArmState, straight_state
from octoarm.stiffness.design import (
    DesignProblem,
    Parameterisation,
    SiteTarget,
    activation_basis,
    design_activations,
)
from octoarm.stiffness.impedance import point_impedance
from octoarm.stiffness.interface import OctopusArmModel

N = 2
# Gauss-Newton on a zero-residual problem converges quadratically; the activations are
# recovered to the optimiser's tolerance (1e-12 on the step) times the conditioning of
# dK/dtheta (~1e3 here): 1e-6 is the figure with a margin
ROUND_TRIP_ATOL = 1e-6


def test_bases_are_convex_weights():
    for kind in Parameterisation:
        b = activation_basis(5, kind, knots=3)
        assert b.matrix.shape[0] == 16 and b.matrix.shape[1] == len(b.names)
        assert np.all(b.matrix >= 0)
        np.testing.assert_allclose(b.matrix.sum(axis=1), 1.0, atol=1e-15)
    with pytest.raises(ValueError, match="knots"):
        activation_basis(5, Parameterisation.PROFILE, knots=1)


def test_round_trip_recovers_known_activations():
    """theta* -> equilibrium -> exact 3x3 K at both sites (point_impedance) -> design from
    theta = 0.5 recovers theta* (per segment and group: 6 unknowns, 12 target entries)."""
    params = tapered_arm(N, length_m=0.024, width_base_m=0.012, width_tip_m=0.009)
    basis = activation_basis(N, Parameterisation.SEGMENT_GROUP)
    theta_true = np.array([0.75, 0.4, 0.35, 0.6, 0.55, 0.8])
    act = jnp.asarray(basis.matrix @ theta_true)
    start = straight_state(params).positions
    eq = solve_equilibrium(params, act, start)
    state = ArmState(eq.positions[None], jnp.zeros_like(eq.positions)[None])
    k_true = np.asarray(point_impedance(OctopusArmModel(params), state, act[None], [0, 1]).K[0])
    problem = DesignProblem(params, np.asarray(start),
                            (SiteTarget(0, K=k_true[0]), SiteTarget(1, K=k_true[1])), basis)
    result = design_activations(problem)
    np.testing.assert_allclose(result.theta, theta_true, atol=ROUND_TRIP_ATOL)
    assert max(e["K"] for e in result.errors.values()) < 1e-9, result.errors
    np.testing.assert_allclose(result.positions, np.asarray(eq.positions), atol=1e-9)


def test_bad_targets_are_named():
    params = tapered_arm(N, length_m=0.024, width_base_m=0.012, width_tip_m=0.009)
    basis = activation_basis(N, Parameterisation.SEGMENT_GROUP)
    with pytest.raises(ValueError, match="site 5"):
        DesignProblem(params, np.asarray(params.rest_positions), (SiteTarget(5, K_rotational=1.0),),
                      basis)
    with pytest.raises(ValueError, match="K_translational"):
        SiteTarget(0, K_translational=np.eye(3))
