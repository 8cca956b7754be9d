"""The perturbation stiffness engine (STIFFNESS.md 2-3; issue 3's tests).

Small arms (N = 4) keep compile times short; every test asserts a number
against a derivation: a closed-form stiffness, a symmetry of the physics, or
a convergence rate.
"""

import importlib.util
import pathlib
import sys

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

from octoarm.model.params import tapered_arm
from octoarm.model.posture import ArmState, BentPosture, bent_state
from octoarm.sim.schedules import ConstantActivation
from octoarm.sim.simulate import simulate
from octoarm.stiffness.interface import OctopusArmModel
from octoarm.stiffness.probe import ProbeSettings, measure_stiffness, probe

EXAMPLE = pathlib.Path(__file__).resolve().parents[1] / "examples" / "spring_mass.py"

# Closed-form recovery: the only approximation is the springs' geometric
# nonlinearity, O(dx / L) with dx ~ 1e-6 m and L = 1 m, and the integrator's
# rounding; 1e-6 relative leaves a wide margin.
CLOSED_FORM_RTOL = 1e-6
# Symmetry tests (rotation): same physics, the only differences are rounding
# in different coordinates, amplified by the ill-conditioned minor axis.
SYMMETRY_RTOL = 1e-6


def _load_example():
    spec = importlib.util.spec_from_file_location("spring_mass", EXAMPLE)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses resolve annotations through sys.modules
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def example():
    return _load_example()


def test_engine_recovers_closed_form_spring_stiffness(example):
    model = example.single_mass(k_x=300.0, k_y=40.0, angle_deg=25.0)
    state = example.SpringState(jnp.zeros((1, 1, 2)), jnp.zeros((1, 1, 2)))
    field = measure_stiffness(
        model, state, jnp.ones((1,)), [0], ProbeSettings(force_n=1e-3, duration_s=0.05),
        progress=False,
    )
    expected = example.closed_form_stiffness(model)
    np.testing.assert_allclose(np.asarray(field.K[0, 0]), expected, rtol=CLOSED_FORM_RTOL,
                               atol=CLOSED_FORM_RTOL * 300)
    # ellipse: eigenvalues are the two spring constants, the major axis is spring 1's direction
    np.testing.assert_allclose(float(field.ellipse.eig_major[0, 0]), 300.0, rtol=CLOSED_FORM_RTOL)
    np.testing.assert_allclose(float(field.ellipse.eig_minor[0, 0]), 40.0, rtol=CLOSED_FORM_RTOL)
    np.testing.assert_allclose(float(field.ellipse.orientation_deg[0, 0]), 25.0, atol=1e-4)


def test_activation_scales_spring_stiffness(example):
    """Activation multiplies every spring constant, so K scales with it exactly (linear springs)."""
    model = example.single_mass()
    state = example.SpringState(jnp.zeros((2, 1, 2)), jnp.zeros((2, 1, 2)))
    field = measure_stiffness(
        model, state, jnp.array([1.0, 0.25]), [0], ProbeSettings(force_n=1e-3, duration_s=0.05),
        progress=False,
    )
    np.testing.assert_allclose(np.asarray(field.K[1, 0]), 0.25 * np.asarray(field.K[0, 0]),
                               rtol=CLOSED_FORM_RTOL, atol=1e-4)


# ---- the arm -------------------------------------------------------------

N_SMALL = 4


@pytest.fixture(scope="module")
def small_arm():
    params = tapered_arm(N_SMALL, length_m=0.048, width_base_m=0.015, width_tip_m=0.012,
                         gravity=0.0)
    state = bent_state(params, BentPosture(straight_length_m=0.012, radius_m=0.02,
                                           bend_angle_deg=40.0))
    act = np.full(3 * N_SMALL + 1, 0.6)
    return params, state, jnp.asarray(act)


def _field(params, state, act, settings=ProbeSettings(), sites=None, **model_kw):
    model = OctopusArmModel(params, **model_kw)
    states = ArmState(state.positions[None], state.velocities[None])
    sites = np.arange(model.n_sites) if sites is None else sites
    return measure_stiffness(model, states, act[None], sites, settings, progress=False)


@pytest.fixture(scope="module")
def base_field(small_arm):
    params, state, act = small_arm
    return _field(params, state, act)


def _rotate_state(state, angle):
    c, s = np.cos(angle), np.sin(angle)
    r = jnp.asarray([[c, -s], [s, c]])
    return ArmState(state.positions @ r.T, state.velocities @ r.T), np.asarray(r)


def test_rotation_gives_rotated_stiffness(small_arm, base_field):
    """With gravity off the arm's physics is rotation invariant: K' = R K R^T."""
    params, state, act = small_arm
    angle = np.deg2rad(37.0)
    rotated, r = _rotate_state(state, angle)
    field = _field(params, rotated, act)
    k0 = np.asarray(base_field.K[0])
    k1 = np.asarray(field.K[0])
    expected = np.einsum("ij,sjk,lk->sil", r, k0, r)
    scale = np.abs(k0).max(axis=(1, 2), keepdims=True)
    np.testing.assert_allclose(k1 / scale, expected / scale, atol=SYMMETRY_RTOL * 10)
    np.testing.assert_allclose(np.asarray(field.ellipse.delta_orientation_deg),
                               np.asarray(base_field.ellipse.delta_orientation_deg), atol=1e-4)


def test_batched_probes_equal_one_at_a_time(small_arm, base_field):
    params, state, act = small_arm
    for site in (0, N_SMALL - 1):
        single = _field(params, state, act, sites=[site])
        np.testing.assert_allclose(np.asarray(single.K[0, 0]), np.asarray(base_field.K[0, site]),
                                   rtol=1e-10, atol=1e-9)


# Sharing the unpushed copy's Jacobian across pushed copies perturbs the
# stage matrix by O(dx / length) ~ 1e-4 relative; the effect on K, measured
# here, must stay far below the fit errors (percent level).
SHARED_JACOBIAN_RTOL = 1e-3


def test_shared_jacobian_matches_exact_per_copy_runs(small_arm, base_field):
    params, state, act = small_arm
    exact = _field(params, state, act, shared_jacobian=False)
    k_shared = np.asarray(base_field.ellipse.tangential_stiffness)
    k_exact = np.asarray(exact.ellipse.tangential_stiffness)
    np.testing.assert_allclose(k_shared, k_exact, rtol=SHARED_JACOBIAN_RTOL)


def test_stiffness_converges_as_force_shrinks(small_arm):
    """The finite-force estimate converges to its F -> 0 limit at second order in F.

    The 16 directions come in opposite pairs (+F, -F), so in the least-squares
    fit the even (quadratic) terms of dF(dx) cancel between the pair and the
    first surviving nonlinearity is cubic: K(F) = K(0) + O(F^2).
    """
    params, state, act = small_arm
    forces = [0.04, 0.02, 0.01, 0.005]
    k = np.array([
        np.asarray(_field(params, state, act, ProbeSettings(force_n=f), sites=[1]).ellipse
                   .tangential_stiffness)[0, 0]
        for f in forces
    ])
    diffs = np.abs(np.diff(k))
    order = np.log2(diffs[:-1] / diffs[1:])
    assert np.all(np.abs(order - 2.0) < 0.3), (k, order)


def test_stiffness_converges_as_interval_shrinks(small_arm):
    """K(dt_probe) approaches its dt -> 0 (instantaneous) limit at first order in dt."""
    params, state, act = small_arm
    durations = [0.004, 0.002, 0.001, 0.0005]
    k = np.array([
        np.asarray(_field(params, state, act, ProbeSettings(duration_s=d), sites=[1]).ellipse
                   .tangential_stiffness)[0, 0]
        for d in durations
    ])
    diffs = np.abs(np.diff(k))
    order = np.log2(diffs[:-1] / diffs[1:])
    assert np.all(order > 0.7), (k, order)


def test_probe_on_muscle_scale(small_arm, base_field):
    """Scaling every muscle force by c (sigma_max) scales K by c, up to inertia.

    With gravity off, scaling muscle forces (and with them the f_v damping
    and the pressure) by c makes the overdamped probe response dx scale by
    1/c at an unchanged dF, so K scales by c; the node inertia (time scale
    sqrt(m / k) ~ 0.1 ms against the 2 ms probe) breaks this at the percent
    level, which the tolerance allows.
    """
    params, state, act = small_arm
    c = 2.0
    law = params.muscle_law
    scaled = eqx.tree_at(lambda p: p.muscle_law, params, eqx.tree_at(lambda m: m.sigma_max, law,
                                                                      c * law.sigma_max))
    field = _field(scaled, state, act)
    ratio = np.asarray(field.ellipse.tangential_stiffness) / np.asarray(
        base_field.ellipse.tangential_stiffness)
    np.testing.assert_allclose(ratio, c, rtol=0.05)


def test_bad_probe_settings_raise(small_arm):
    params, state, act = small_arm
    with pytest.raises(ValueError, match="force_n.*-0.01"):
        ProbeSettings(force_n=-0.01)
    with pytest.raises(ValueError, match="force_n.*0"):
        ProbeSettings(force_n=0.0)
    with pytest.raises(ValueError, match="duration_s.*0"):
        ProbeSettings(duration_s=0.0)
    model = OctopusArmModel(params)
    states = ArmState(state.positions[None], state.velocities[None])
    with pytest.raises(ValueError, match="site 7 does not exist"):
        probe(model, states, act[None], [7], progress=False)
    with pytest.raises(ValueError, match="site -1 does not exist"):
        probe(model, states, act[None], [-1], progress=False)


def test_probe_time_outside_trajectory_raises(small_arm):
    from octoarm.experiments.reaching import probe_trajectory

    params, state, act = small_arm
    traj = simulate(params, state, ConstantActivation(act), np.array([0.0, 0.001]), progress=False)
    model = OctopusArmModel(params)
    with pytest.raises(ValueError, match="probe time 0.5 s is outside"):
        probe_trajectory(model, traj, [0.5], [0], ProbeSettings(), progress=False)
    with pytest.raises(ValueError, match="not a saved time"):
        probe_trajectory(model, traj, [0.0005], [0], ProbeSettings(), progress=False)
