"""The exact small-force limit (forward-mode derivative of the probe run) of the 16-direction estimate."""

import importlib.util
import pathlib
import sys

import jax.numpy as jnp
import numpy as np
import pytest

from octoarm.model.params import tapered_arm
from octoarm.model.posture import ArmState, BentPosture, bent_state
from octoarm.stiffness.interface import OctopusArmModel
from octoarm.stiffness.linear import linear_response_stiffness
from octoarm.stiffness.probe import ProbeSettings, measure_stiffness

EXAMPLE = pathlib.Path(__file__).resolve().parents[1] / "examples" / "spring_mass.py"
N = 4


@pytest.fixture(scope="module")
def arm():
    params = tapered_arm(N, length_m=0.048, width_base_m=0.015, width_tip_m=0.012, gravity=0.0)
    state = bent_state(params, BentPosture(straight_length_m=0.012, radius_m=0.02,
                                           bend_angle_deg=40.0))
    act = jnp.full(3 * N + 1, 0.6)
    return params, ArmState(state.positions[None], state.velocities[None]), act[None]


def test_finite_estimate_converges_to_linear_limit_at_second_order(arm):
    params, states, acts = arm
    model = OctopusArmModel(params)
    sites = [0, 2]
    k_lin = np.asarray(linear_response_stiffness(model, states, acts, sites).stiffness())
    errors = []
    for force in (0.02, 0.01, 0.005):
        k = np.asarray(measure_stiffness(model, states, acts, sites, ProbeSettings(force_n=force),
                                         progress=False).K)
        errors.append(np.abs(k - k_lin).max() / np.abs(k_lin).max())
    errors = np.array(errors)
    # O(F^2): halving the force quarters the distance to the limit
    np.testing.assert_allclose(errors[:-1] / errors[1:], 4.0, rtol=0.15)
    assert errors[-1] < 1e-4, errors


def test_linear_limit_recovers_closed_form_springs():
    spec = importlib.util.spec_from_file_location("spring_mass_lin", EXAMPLE)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    model = mod.single_mass(k_x=120.0, k_y=30.0, angle_deg=-20.0)
    state = mod.SpringState(jnp.zeros((1, 1, 2)), jnp.zeros((1, 1, 2)))
    k = np.asarray(linear_response_stiffness(model, state, jnp.ones((1,)), [0], 0.05).stiffness())
    # springs at rest length: exact linear system, so K_lin is the closed form to rounding
    np.testing.assert_allclose(k[0, 0], mod.closed_form_stiffness(model), rtol=1e-9, atol=1e-9)


def test_linear_limit_rejects_bad_interval(arm):
    params, states, acts = arm
    with pytest.raises(ValueError, match="duration_s.*-1"):
        linear_response_stiffness(OctopusArmModel(params), states, acts, [0], -1.0)
