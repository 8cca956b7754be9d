"""The perturbation stiffness engine (STIFFNESS.md 2-3; issue 3's tests).

Small arms (N = 4) keep compile times short; every test asserts a number
against a derivation: a closed-form stiffness, a symmetry of the physics, or
a convergence rate.
"""

import dataclasses
import importlib.util
import pathlib
import sys

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

from octoarm.model.params import StaticPressureLoad, tapered_arm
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
        model, state, jnp.ones((1,)), [0], ProbeSettings(force_n=1e-3, interval_s=0.05),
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
        model, state, jnp.array([1.0, 0.25]), [0], ProbeSettings(force_n=1e-3, interval_s=0.05),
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


def test_stiffness_against_probe_interval(small_arm):
    """How K depends on dt_probe with the configuration-only static force.

    Numerically the probe runs are converged (8 and 32 fixed steps agree).
    Physically, the perpendicular stiffness stays within a few percent over
    2 ms to 0.25 ms (site 1 of this arm: 603, 612, 598, 584 N/m), while the
    tangential stiffness keeps rising (277, 325, 383, 453 N/m): a tangential
    push drags a spreading pattern of width changes through the area
    constraint whose viscous relaxation times span decades, so there is no
    plateau in the millisecond range. ``octoarm probe-interval`` (issue 5)
    maps this; here we assert both behaviours so a change in either shows.
    """
    params, state, act = small_arm
    params = dataclasses.replace(params, static_pressure_load=StaticPressureLoad.CONFIGURATION_ONLY)
    durations = [0.002, 0.001, 0.0005, 0.00025]
    tan, perp = [], []
    for d in durations:
        el = _field(params, state, act, ProbeSettings(interval_s=d), sites=[1]).ellipse
        tan.append(float(el.tangential_stiffness[0, 0]))
        perp.append(float(el.perpendicular_stiffness[0, 0]))
    fine = _field(params, state, act, ProbeSettings(interval_s=durations[-1]), sites=[1],
                  probe_steps=32).ellipse
    np.testing.assert_allclose(float(fine.tangential_stiffness[0, 0]), tan[-1], rtol=1e-4)
    assert (max(perp) - min(perp)) / np.mean(perp) < 0.05, perp  # measured spread 4.6 %
    assert np.all(np.diff(tan) > 0) and tan[-1] > 1.3 * tan[0], tan


def test_with_external_tangential_stiffness_scales_as_inverse_interval(small_arm):
    """With the pressure's response to the probe force counted as static (MODEL.md 5.4 read
    literally; not the default since issue 16), dF keeps
    a displacement-free part -G^T S^-1 G M^-1 F_ext while dx -> 0 between linearly (overdamped)
    and quadratically (inertial) in dt, so the tangential estimate diverges as dt^-p with
    1 <= p <= 2: halving dt multiplies K by 2 to 4 (measured here: 2.93, p = 1.55)."""
    params, state, act = small_arm
    params = dataclasses.replace(params, static_pressure_load=StaticPressureLoad.WITH_EXTERNAL)
    durations = [0.001, 0.0005, 0.00025]
    k = np.array([
        np.asarray(_field(params, state, act, ProbeSettings(interval_s=d), sites=[1]).ellipse
                   .tangential_stiffness)[0, 0]
        for d in durations
    ])
    ratios = k[1:] / k[:-1]
    assert np.all((ratios > 2.0) & (ratios < 4.0)), ratios


def test_scaling_muscle_forces_scales_stiffness(small_arm):
    """Scaling every muscle force by c scales K by c.

    With drag and gravity off, multiplying sigma_max (muscle elastic forces,
    their f_v damping and so the pressures) by c and the node masses by c
    multiplies every term of M qdd = f + G^T p by c, so the unpushed motion
    is unchanged and the response to the unscaled probe force is the base
    response divided by c: dx -> dx / c at the same dF_static (to first order
    in F_ext), hence K -> c K. Scaling the forces alone would also change the
    inertial part of the probe response, which at dt_probe = 2 ms is not
    negligible (measured: ratios 1.2-2.0 along the arm).
    """
    params, state, act = small_arm
    params = eqx.tree_at(lambda p: (p.c_tan, p.c_per), params, (0.0, 0.0))
    c = 2.0
    law = params.muscle_law
    scaled = eqx.tree_at(
        lambda p: (p.muscle_law, p.node_mass),
        params,
        (eqx.tree_at(lambda m: m.sigma_max, law, c * law.sigma_max), c * params.node_mass),
    )
    base = _field(params, state, act).ellipse
    field = _field(scaled, state, act).ellipse
    for name in ("tangential_stiffness", "perpendicular_stiffness", "eig_major"):
        ratio = np.asarray(getattr(field, name)) / np.asarray(getattr(base, name))
        # exact up to the O(F_ext) nonlinearity of the probe response (see the F test: ~1e-4)
        np.testing.assert_allclose(ratio, c, rtol=1e-3, err_msg=name)


def test_bad_probe_settings_raise(small_arm):
    params, state, act = small_arm
    with pytest.raises(ValueError, match="force_n.*-0.01"):
        ProbeSettings(force_n=-0.01)
    with pytest.raises(ValueError, match="force_n.*0"):
        ProbeSettings(force_n=0.0)
    with pytest.raises(ValueError, match="interval_s.*0"):
        ProbeSettings(interval_s=0.0)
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


def test_static_variants_fit_the_other_definition(small_arm):
    """One set of probe runs fitted under variant 1 equals a run whose default is that definition."""
    from octoarm.stiffness.probe import stiffness_field

    params, state, act = small_arm
    field = _field(params, state, act, sites=[1, 2])
    kind = next(k for k in StaticPressureLoad if k is not params.static_pressure_load)
    other = dataclasses.replace(params, static_pressure_load=kind)
    direct = _field(other, state, act, sites=[1, 2])
    refit = stiffness_field(field.probes, variant=1)
    np.testing.assert_allclose(np.asarray(refit.K), np.asarray(direct.K), rtol=1e-10, atol=1e-8)
    with pytest.raises(ValueError, match="variant 2 does not exist"):
        stiffness_field(field.probes, variant=2)


_SPLIT_SCRIPT = r"""
import json, sys
import jax, jax.numpy as jnp, numpy as np
import octoarm
octoarm.enable_x64()
import octoarm.stiffness.probe as probe_mod
from octoarm.batching import time_sharding
from octoarm.model.params import tapered_arm
from octoarm.model.posture import ArmState, BentPosture, bent_state
from octoarm.stiffness.interface import OctopusArmModel
from octoarm.stiffness.probe import ProbeSettings, probe

params = tapered_arm(3, length_m=0.036, width_base_m=0.012, width_tip_m=0.008, gravity=0.0)
state = bent_state(params, BentPosture(straight_length_m=0.012, radius_m=0.02,
                                       bend_angle_deg=30.0))
rng = np.random.default_rng(11)
n_t = 3  # odd: the second chunk of 2 is padded
pos = state.positions + 1e-4 * rng.standard_normal((n_t,) + state.positions.shape)
pos = pos.at[:, 0].set(state.positions[0])
vel = jnp.asarray(0.01 * rng.standard_normal(pos.shape)).at[:, 0].set(0.0)
act = jnp.asarray(rng.uniform(0.2, 0.9, (n_t, 3 * 3 + 1)))
model = OctopusArmModel(params)
# 3 sites x 16 directions = 48 copies a time: chunk_size 48 gives one time a call, rounded up to
# one time per device
settings = ProbeSettings(chunk_size=48)
split = probe(model, ArmState(pos, vel), act, np.arange(3), settings, progress=False)
probe_mod._splits_times = lambda m: False
whole = probe(model, ArmState(pos, vel), act, np.arange(3), settings, progress=False)
print(json.dumps(dict(devices=len(jax.devices()), split=time_sharding() is not None,
                      dx=np.asarray(split.dx).tolist(), dx_one=np.asarray(whole.dx).tolist(),
                      dF=np.asarray(split.dF_static).tolist(),
                      dF_one=np.asarray(whole.dF_static).tolist())))
"""


def test_probe_times_split_over_two_cpu_devices_equal_one_device():
    """The arm's probe times split over two CPU devices (one per core, as the command line asks)
    give the single-device numbers to rounding, each time its own (three distinct states)."""
    from two_devices import run_on_two_cpu_devices

    out = run_on_two_cpu_devices(_SPLIT_SCRIPT)
    assert out["devices"] == 2 and out["split"]
    dx, dx_one = np.asarray(out["dx"]), np.asarray(out["dx_one"])
    d_f, d_f_one = np.asarray(out["dF"]), np.asarray(out["dF_one"])
    assert dx.shape == (3, 3, 16, 2)
    # the three times differ from one another by far more than the tolerance
    assert np.abs(dx[1] - dx[0]).max() > 1e-3 * np.abs(dx).max()
    np.testing.assert_allclose(dx, dx_one, rtol=0, atol=1e-9 * np.abs(dx_one).max())
    np.testing.assert_allclose(d_f, d_f_one, rtol=0, atol=1e-9 * np.abs(d_f_one).max())
