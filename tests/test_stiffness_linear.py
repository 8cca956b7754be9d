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


def test_step_counts_share_one_compilation_and_converge(arm):
    """The probe's step count is traced: the finite probe and the exact limit compile once for
    8, 16 and 32 steps (the robustness and probe-interval studies change it; each compilation
    costs 10-14 s at N = 20). The count is honoured: K moves less from 16 to 32 steps than from
    8 to 16, and at every count the 0.01 N estimate stays within its O(F^2) distance of the
    limit of the same steps (1e-4 relative at 0.01 N)."""
    import logging

    import jax

    params, states, acts = arm
    sites = [0, 2]
    compiled = []

    class Compilations(logging.Handler):
        def emit(self, record):
            message = record.getMessage()
            if message.startswith("Finished XLA compilation of"):
                compiled.append(message.split()[4])

    handler = Compilations()
    logging.getLogger("jax").addHandler(handler)
    k_lin, k_fin = [], []
    try:
        with jax.log_compiles(True):
            for steps in (8, 16, 32):
                model = OctopusArmModel(params, probe_steps=steps)
                k_lin.append(np.asarray(linear_response_stiffness(model, states, acts, sites)
                                        .stiffness()))
                k_fin.append(np.asarray(measure_stiffness(model, states, acts, sites,
                                                          ProbeSettings(), progress=False).K))
    finally:
        logging.getLogger("jax").removeHandler(handler)
    for kernel in ("jit(_arm_linear_times)", "jit(_probe_times)"):
        assert compiled.count(kernel) <= 1, compiled
    scale = np.abs(k_lin[-1]).max()
    coarse, fine = np.abs(k_lin[0] - k_lin[1]).max(), np.abs(k_lin[1] - k_lin[2]).max()
    assert fine < 0.5 * coarse, (coarse / scale, fine / scale)
    assert fine > 1e-9 * scale  # 32 steps are not 16
    for lin, fin in zip(k_lin, k_fin):
        assert np.abs(fin - lin).max() < 1e-3 * scale  # 1e-4 measured at every count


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
    with pytest.raises(ValueError, match="interval_s.*-1"):
        linear_response_stiffness(OctopusArmModel(params), states, acts, [0], -1.0)


def test_lu_factor_each_equals_batched_lapack_lu():
    import jax
    import jax.scipy.linalg as jsl

    from octoarm.sim.integrators import lu_factor_each

    rng = np.random.default_rng(3)
    a = jnp.asarray(rng.standard_normal((2, 3, 6, 6)))
    for got, want in [(jax.vmap(lu_factor_each)(a[0]), jsl.lu_factor(a[0])),
                      (jax.vmap(jax.vmap(lu_factor_each))(a), jsl.lu_factor(a)),
                      (lu_factor_each(a[0, 0]), jsl.lu_factor(a[0, 0]))]:
        np.testing.assert_array_equal(got[0], want[0])
        np.testing.assert_array_equal(got[1], want[1])


def test_fast_path_split_over_devices_equals_generic_linearization(arm):
    """The arm's tangent recursion, chunked, padded and split over the CPU devices, against
    ``jax.linearize`` of the estimator's own batched probe run, one time per call."""
    import jax

    from octoarm.stiffness.linear import _linear_one_time, time_sharding

    params, states, acts = arm
    if len(jax.devices()) > 1:  # the command line asks for one CPU device per core
        assert time_sharding().num_devices == len(jax.devices())
    rng = np.random.default_rng(5)
    n_t = 3
    pos = states.positions + 1e-4 * rng.standard_normal((n_t,) + states.positions.shape[1:])
    pos = pos.at[:, 0].set(states.positions[0, 0])
    vel = jnp.asarray(0.02 * rng.standard_normal(pos.shape)).at[:, 0].set(0.0)
    many = ArmState(pos, vel)
    act = jnp.asarray(rng.uniform(0.2, 0.9, (n_t, acts.shape[1])))
    model = OctopusArmModel(params)
    sites = np.array([1, 3])
    fast = linear_response_stiffness(model, many, act, sites, time_chunk=2)  # 2 chunks, 1 padded
    for i in range(n_t):
        j_x, j_f = _linear_one_time(model, ArmState(pos[i], vel[i]), act[i], jnp.asarray(sites),
                                    jnp.asarray(0.002))
        np.testing.assert_allclose(fast.J_x[i], j_x, rtol=1e-9, atol=1e-9 * np.abs(j_x).max())
        np.testing.assert_allclose(fast.J_F[i], j_f, rtol=1e-9, atol=1e-9 * np.abs(j_f).max())
