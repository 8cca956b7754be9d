"""The exact limits of the probe estimate: instantaneous (dt -> 0) and relaxed (dt -> infinity).

A chain of springs has closed forms for both; the arm (N = 4) is checked
against its own probe estimate, which must tend to each limit: at O(dt) as
the interval shrinks, and to round-off once the transients of a long probe
from a static equilibrium have decayed.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from octoarm.model.equilibrium import solve_equilibrium
from octoarm.model.options import StaticPressureLoad
from octoarm.model.params import tapered_arm
from octoarm.model.posture import ArmState, BentPosture, bent_state
from octoarm.sim.integrators import integrate_fixed
from octoarm.sim.schedules import TravellingWave
from octoarm.sim.simulate import simulate
from octoarm.stiffness.interface import OctopusArmModel, ProbeableModel
from octoarm.stiffness.limits import (
    MechanicalModel,
    instantaneous_limit,
    relaxed_limit,
)
from octoarm.stiffness.linear import linear_response_stiffness
from octoarm.stiffness.probe import ProbeSettings, measure_stiffness, stiffness_field

# ---- a chain of linear springs with closed-form limits -------------------


class SpringState(eqx.Module):
    positions: jax.Array  # (n, 2) m
    velocities: jax.Array  # (n, 2) m/s


class SpringNetwork(ProbeableModel, MechanicalModel):
    """Point masses joined by linear springs, to each other (j >= 0) or to fixed anchors (j = -1),
    with viscous damping ``damping`` (N s/m) of every mass to ground. Springs at rest length make
    the system exactly linear to first order: K = sum k e e^T per spring, assembled.

    ``circulation`` C (2n, 2n) N/m adds a force -C (q - ``reference``): zero for the plain
    network; a C that is not symmetric is a force field with no potential (a follower load, a
    muscle whose force field is not a gradient), and the static stiffness of all coordinates is
    then K_springs + C, not symmetric. (One class for both, so the tests share compilations.)"""

    mass: jax.Array  # (n,) kg
    ends: jax.Array = eqx.field(static=True)  # ((i, j), ...)
    anchors: jax.Array  # (springs, 2) m, used where j = -1
    stiffness: jax.Array  # (springs,) N/m
    rest_length: jax.Array  # (springs,) m
    circulation: jax.Array  # (2n, 2n) N/m
    reference: jax.Array  # (n, 2) m
    damping: float = 2.0
    probe_steps: int = eqx.field(static=True, default=200)

    @property
    def n_sites(self):
        return int(self.mass.shape[0])

    def _forces(self, pos):
        f = self._extra_forces(pos)
        for s, (i, j) in enumerate(self.ends):
            other = self.anchors[s] if j < 0 else pos[j]
            d = pos[i] - other
            length = jnp.linalg.norm(d)
            pull = self.stiffness[s] * (length - self.rest_length[s]) * d / length
            f = f.at[i].add(-pull)
            if j >= 0:
                f = f.at[j].add(pull)
        return f

    def _extra_forces(self, pos):
        return -(self.circulation @ (pos - self.reference).ravel()).reshape(pos.shape)

    # ProbeableModel
    def site_point(self, state, site):
        return state.positions[site]

    def site_tangent(self, state, site):
        return jnp.array([1.0, 0.0])

    def zero_load(self):
        return jnp.zeros((self.n_sites, 2))

    def point_load(self, site, force):
        return self.zero_load().at[site].set(force)

    def static_site_force(self, state, activation, load, site):
        return self._forces(state.positions)[site]

    def run(self, state, activation, load, duration_s):
        shape = state.positions.shape

        def acc(t, q, v):
            return self.acceleration(SpringState(q.reshape(shape), v.reshape(shape)), activation, load)

        y0 = jnp.concatenate([state.positions.ravel(), state.velocities.ravel()])
        y, _ = integrate_fixed(acc, 0.0, y0, duration_s / self.probe_steps, self.probe_steps, True)
        n = y.shape[0] // 2
        return SpringState(y[:n].reshape(shape), y[n:].reshape(shape))

    # MechanicalModel
    def configuration(self, state):
        return state.positions.ravel()

    def at_rest(self, state, q):
        pos = q.reshape(state.positions.shape)
        return SpringState(pos, jnp.zeros_like(pos))

    def acceleration(self, state, activation, load):
        f = self._forces(state.positions) - self.damping * state.velocities + load
        return (f / self.mass[:, None]).ravel()

    def static_force_field(self, state, activation):
        return self._forces(state.positions).ravel()

    def generalised_force(self, state, load):
        return jnp.ravel(load)

    def free_coordinates(self):
        return np.ones(2 * self.n_sites, dtype=bool)


def _unit(deg):
    a = np.deg2rad(deg)
    return np.array([np.cos(a), np.sin(a)])


def _chain():
    """Mass 0 at the origin, mass 1 at 1 m along 10 deg; every spring 1 m long at rest.

    Mass 0: anchors along 200 deg (k 300) and 100 deg (k 80), and the coupling to mass 1 (k 150).
    Mass 1: anchors along 70 deg (k 60) and -30 deg (k 40), seen from mass 1.
    """
    x1 = _unit(10.0)
    springs = [  # (i, j, anchor, k)
        (0, -1, -_unit(200.0), 300.0),
        (0, -1, -_unit(100.0), 80.0),
        (0, 1, np.zeros(2), 150.0),
        (1, -1, x1 - _unit(70.0), 60.0),
        (1, -1, x1 - _unit(-30.0), 40.0),
    ]
    model = SpringNetwork(
        mass=jnp.array([0.01, 0.02]),
        ends=tuple((i, j) for i, j, _, _ in springs),
        anchors=jnp.asarray(np.stack([a for _, _, a, _ in springs])),
        stiffness=jnp.array([k for *_, k in springs]),
        rest_length=jnp.ones(len(springs)),
        circulation=jnp.zeros((4, 4)),
        reference=jnp.zeros((2, 2)),
    )
    state = SpringState(jnp.asarray(np.stack([np.zeros(2), x1]))[None],
                        jnp.zeros((1, 2, 2)))

    def block(deg, k):
        e = _unit(deg)
        return k * np.outer(e, e)

    k0 = block(200.0, 300.0) + block(100.0, 80.0)  # mass 0 to ground
    k01 = block(10.0, 150.0)  # the coupling spring
    k1 = block(70.0, 60.0) + block(-30.0, 40.0)  # mass 1 to ground
    return model, state, k0, k01, k1


# closed-form checks: rounding of 2x2 inverses of matrices with entries ~1e2 N/m
SPRING_EXACT_RTOL = 1e-10
# small-force estimate at dt = 1e-7 s against the instantaneous limit: damping c/m * dt = 2e-5
# and the spring chain's omega^2 dt^2 = 1e-10, so 1e-4 leaves a margin of five
SPRING_SHORT_RTOL = 1e-4
# long probe (5 s, damping ratios >= 0.08: transients below e^-20) against the relaxed limit
SPRING_LONG_RTOL = 1e-7


def test_spring_chain_limits_match_closed_forms():
    """Instantaneous: only the pushed mass moves, K = its own springs k0 + k01. Relaxed: mass 1
    settles, K = Schur complement k0 + k01 - k01 (k01 + k1)^-1 k01. The small-force estimate
    tends to each as the interval shrinks and grows."""
    model, state, k0, k01, k1 = _chain()
    act = jnp.ones((1,))
    inst = instantaneous_limit(model, state, act, [0])
    rel = relaxed_limit(model, state, act, [0, 1])
    k_inst = k0 + k01
    k_rel0 = k0 + k01 - k01 @ np.linalg.solve(k01 + k1, k01)
    k_rel1 = k1 + k01 - k01 @ np.linalg.solve(k01 + k0, k01)
    scale = np.abs(k_inst).max()
    np.testing.assert_allclose(np.asarray(inst.stiffness()[0, 0]), k_inst, atol=SPRING_EXACT_RTOL * scale)
    np.testing.assert_allclose(np.asarray(rel.stiffness()[0, 0]), k_rel0, atol=SPRING_EXACT_RTOL * scale)
    np.testing.assert_allclose(np.asarray(rel.stiffness()[0, 1]), k_rel1, atol=SPRING_EXACT_RTOL * scale)
    assert bool(inst.finite.all()) and not bool(rel.singular.any()) and bool(rel.stable.all())
    np.testing.assert_allclose(np.asarray(inst.divergence), 0.0, atol=0.0)
    # S a B = 1/m0 (no constraint): the pushed mass's own acceleration
    np.testing.assert_allclose(np.asarray(inst.site_acceleration[0, 0]), np.eye(2) / 0.01, rtol=1e-12)

    short = linear_response_stiffness(model, state, act, [0], 1e-7)
    np.testing.assert_allclose(np.asarray(short.stiffness()[0, 0]), k_inst, atol=SPRING_SHORT_RTOL * scale)
    long = linear_response_stiffness(model, state, act, [0], 5.0)
    np.testing.assert_allclose(np.asarray(long.stiffness()[0, 0]), k_rel0, atol=SPRING_LONG_RTOL * scale)


def _circulatory_chain():
    model, state, k0, k01, k1 = _chain()
    # mass 1 pulls mass 0 sideways (+90 deg of its displacement) with no reaction, and mass 0
    # feels a follower-like term of its own displacement: C is far from symmetric
    c = np.zeros((4, 4))
    c[0:2, 2:4] = 60.0 * np.array([[0.0, -1.0], [1.0, 0.0]])
    c[0:2, 0:2] = 40.0 * np.array([[0.0, 1.0], [-1.0, 0.0]])
    circ = eqx.tree_at(lambda m: (m.circulation, m.reference), model,
                       (jnp.asarray(c), state.positions[0]))
    k_all = np.block([[k0 + k01, -k01], [-k01, k1 + k01]]) + c
    return circ, state, k_all


# 2x2 inverses and a Schur complement of matrices with entries ~1e2 N/m; the old symmetrised
# relaxed limit was off by 10 % on this chain
CIRCULATORY_RTOL = 1e-10
# long probe (5 s) against the relaxed limit: the transients decay as on the conservative chain
CIRCULATORY_LONG_RTOL = 1e-7


def test_limits_keep_the_asymmetric_part_of_a_non_conservative_model():
    """Instantaneous K = the pushed mass's own block of K_springs + C; relaxed K = its Schur
    complement, both not symmetric. The relaxed limit, the instantaneous limit and the long and
    short probe agree with these closed forms, and the reported asymmetry is the closed form's."""
    model, state, k_all = _circulatory_chain()
    act = jnp.ones((1,))
    schur = [k_all[:2, :2] - k_all[:2, 2:] @ np.linalg.solve(k_all[2:, 2:], k_all[2:, :2]),
             k_all[2:, 2:] - k_all[2:, :2] @ np.linalg.solve(k_all[:2, :2], k_all[:2, 2:])]
    rel = relaxed_limit(model, state, act, [0, 1])
    inst = instantaneous_limit(model, state, act, [0, 1])
    scale = np.abs(k_all).max()
    for s in (0, 1):
        np.testing.assert_allclose(np.asarray(rel.stiffness()[0, s]), schur[s],
                                   atol=CIRCULATORY_RTOL * scale)
        np.testing.assert_allclose(np.asarray(inst.stiffness()[0, s]),
                                   k_all[2 * s:2 * s + 2, 2 * s:2 * s + 2], atol=CIRCULATORY_RTOL * scale)
        np.testing.assert_allclose(np.asarray(rel.compliance[0, s]), np.linalg.inv(schur[s]),
                                   rtol=CIRCULATORY_RTOL)
        k_a = 0.5 * (schur[s] - schur[s].T)
        np.testing.assert_allclose(float(rel.antisymmetric_norm[0, s, 0]),
                                   np.linalg.norm(k_a) / np.linalg.norm(schur[s]), rtol=1e-8)
    assert float(rel.antisymmetric_norm[0, 0, 0]) > 0.05  # the asymmetry is not small here
    h = np.asarray(rel.hessian_antisymmetric_norm[0])
    assert h > 0.05 and bool(rel.stable.all()) and not bool(rel.singular.any())
    long = linear_response_stiffness(model, state, act, [0], 5.0)
    np.testing.assert_allclose(np.asarray(long.stiffness()[0, 0]), schur[0],
                               atol=CIRCULATORY_LONG_RTOL * scale)


def test_conservative_chain_reports_no_asymmetry():
    model, state, *_ = _chain()
    rel = relaxed_limit(model, state, jnp.ones((1,)), [0, 1])
    np.testing.assert_allclose(np.asarray(rel.antisymmetric_norm), 0.0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(rel.hessian_antisymmetric_norm), 0.0, atol=1e-12)


def test_limits_need_equations_of_motion():
    class Opaque(ProbeableModel):
        n_sites = 1

        def site_point(self, state, site):
            return state

        def site_tangent(self, state, site):
            return state

        def zero_load(self):
            return jnp.zeros(2)

        def point_load(self, site, force):
            return force

        def static_site_force(self, state, activation, load, site):
            return -state

        def run(self, state, activation, load, duration_s):
            return state

    with pytest.raises(TypeError, match="Opaque exposes no equations of motion"):
        instantaneous_limit(Opaque(), jnp.zeros((1, 2)), jnp.zeros((1,)), [0])


# ---- the arm ---------------------------------------------------------------

# The arm of tests/test_probe_interval_study.py (N = 3, same dimensions and site count), so
# that a session running both compiles each function once.
N = 3
SITES = [0, 1]


@pytest.fixture(scope="module")
def arm():
    """A small bent arm, not at equilibrium, gravity off; its primary static-force definition
    (variant 0) the spec's literal WITH_EXTERNAL, variant 1 the default CONFIGURATION_ONLY."""
    params = tapered_arm(N, length_m=0.036, width_base_m=0.012, width_tip_m=0.008, gravity=0.0,
                         static_pressure_load=StaticPressureLoad.WITH_EXTERNAL)
    state = bent_state(params, BentPosture(straight_length_m=0.012, radius_m=0.02,
                                           bend_angle_deg=30.0))
    act = jnp.full(3 * N + 1, 0.6, dtype=jnp.float64)  # not weakly typed: as a simulated reach's
    model = OctopusArmModel(params)
    return model, ArmState(state.positions[None], state.velocities[None]), act[None]


# O(dt) convergence: each decade of dt divides the distance to the limit by 10 (measured
# 9.95-10.0 between 1e-6 and 1e-8 s); the band allows for the next order
DECADE_RATIO_BAND = (8.0, 12.0)
# distance to the limit at dt = 1e-8 s, measured 3e-5 (CONFIGURATION_ONLY) and 1.6e-4 (dt^2 K of
# WITH_EXTERNAL against C) on sites 0 and 2
INSTANT_AT_1E8_RTOL = 5e-4


def _rel_err(a, b):
    return float(np.abs(a - b).max() / np.abs(b).max())


def test_short_probe_tends_to_instantaneous_limit(arm):
    """CONFIGURATION_ONLY: the small-force estimate tends to K_inst at O(dt). WITH_EXTERNAL (the
    spec read literally): it diverges, dt^2 K(dt) tends to the coefficient C at O(dt), so K grows ~100-fold
    per decade of dt while the other variant converges."""
    model, states, acts = arm
    sites = SITES
    inst = instantaneous_limit(model, states, acts, sites)
    assert not bool(inst.finite[..., 0].any()) and bool(inst.finite[..., 1].all())
    assert bool(jnp.isnan(inst.K[..., 0, :, :]).all())
    k_co = np.asarray(inst.K[0, :, 1])
    c_we = np.asarray(inst.divergence[0, :, 0])
    err_co, err_we, k_we = [], [], []
    for dt in (1e-6, 1e-7, 1e-8):
        k = np.asarray(linear_response_stiffness(model, states, acts, sites, dt).K[0])
        err_co.append(_rel_err(k[:, 1], k_co))
        err_we.append(_rel_err(dt**2 * k[:, 0], c_we))
        k_we.append(np.abs(k[:, 0]).max())
    for errs in (err_co, err_we):
        ratios = np.array(errs[:-1]) / np.array(errs[1:])
        assert np.all((ratios > DECADE_RATIO_BAND[0]) & (ratios < DECADE_RATIO_BAND[1])), errs
    assert err_co[-1] < INSTANT_AT_1E8_RTOL and err_we[-1] < INSTANT_AT_1E8_RTOL, (err_co, err_we)
    growth = np.array(k_we[1:]) / np.array(k_we[:-1])
    np.testing.assert_allclose(growth, 100.0, rtol=0.05)  # 97.7 and 99.8 measured: the O(dt) term


# 16-direction estimate at dt = 1e-6 s and F_ext = 1 N (displacements ~1e-10 m, still linear:
# O(F^2) relative ~1e-8): its distance to K_inst is the O(dt) term, 4e-3 measured
FINITE_SHORT_RTOL = 1e-2


def test_finite_estimate_tends_to_instantaneous_limit(arm):
    model, states, acts = arm
    inst = instantaneous_limit(model, states, acts, SITES)
    fields = [measure_stiffness(model, states, acts, SITES, ProbeSettings(force_n=1.0, interval_s=dt),
                                progress=False) for dt in (1e-5, 1e-6)]
    errs = [_rel_err(np.asarray(stiffness_field(f.probes, variant=1).K[0]),
                     np.asarray(inst.K[0, :, 1])) for f in fields]
    assert errs[1] < FINITE_SHORT_RTOL and errs[0] / errs[1] > DECADE_RATIO_BAND[0], errs


@pytest.fixture(scope="module")
def equilibrium(arm):
    model, states, acts = arm
    eq = solve_equilibrium(model.params, acts[0], states.positions[0])
    return ArmState(eq.positions[None], jnp.zeros_like(eq.positions)[None])


# long probe (2 s, the estimator's 16 steps) from a static equilibrium: transients decayed,
# measured 4e-9
RELAXED_LONG_RTOL = 1e-6


def test_long_probe_from_equilibrium_tends_to_relaxed_limit(arm, equilibrium):
    """Both static-force definitions; and for WITH_EXTERNAL the static force balances the probe
    force exactly, dF = -F at the site, so K_rel is the inverse compliance (ForceSplit.EACH)."""
    model, _, acts = arm
    rel = relaxed_limit(model, equilibrium, acts, SITES)
    assert not bool(rel.singular.any()) and bool(rel.stable.all())
    assert float(rel.equilibrium_residual[0]) < 1e-9
    k_long = np.asarray(linear_response_stiffness(model, equilibrium, acts, SITES, 2.0).K[0])
    for v in (0, 1):
        assert _rel_err(k_long[:, v], np.asarray(rel.K[0, :, v])) < RELAXED_LONG_RTOL, v
    k_we = np.asarray(rel.K[0, :, 0])
    np.testing.assert_allclose(k_we, np.linalg.inv(np.asarray(rel.compliance[0])),
                               atol=1e-9 * np.abs(k_we).max())
    # a conservative system at equilibrium: the point stiffness is symmetric
    np.testing.assert_allclose(k_we, np.swapaxes(k_we, -1, -2), atol=1e-9 * np.abs(k_we).max())


def test_relaxed_limit_singular_for_unactivated_arm(arm):
    """Zero activation: muscles at lambda = 0.8 < 1 exert no force, so nothing resists a push once
    the arm has moved: H vanishes, the limit does not exist and is NaN, flagged ``singular``."""
    model, states, acts = arm
    rel = relaxed_limit(model, states, jnp.zeros_like(acts), SITES)
    assert bool(rel.singular.all())
    assert bool(jnp.isnan(rel.K).all()) and bool(jnp.isnan(rel.compliance).all())
    active = relaxed_limit(model, states, acts, SITES)
    assert not bool(active.singular.any()) and bool(jnp.isfinite(active.K).all())
    with pytest.raises(ValueError, match="rcond.*2.0"):
        relaxed_limit(model, states, acts, SITES, rcond=2.0)


# ---- each static-force definition's limit as the interval shrinks, on a reach (issue 16) ------


@pytest.fixture(scope="module")
def reaching(arm):
    """The ``arm`` fixture's arm 0.1 s into a reach: from its 30 deg bent posture under a 0.2 s
    travelling wave (MODEL.md 9.1), so the arm moves (nodes up to 0.17 m/s) and the wave is
    half-way (longitudinal activation 0.97 at the base, 0.5 in the middle, 0.03 at the tip)."""
    model, states, _ = arm
    params = model.params
    schedule = TravellingWave.build(params, travel_time_s=0.2)
    start = ArmState(states.positions[0], states.velocities[0])
    traj = simulate(params, start, schedule, np.array([0.0, 0.05, 0.1]), progress=False)
    return model, ArmState(traj.positions[-1:], traj.velocities[-1:]), traj.activations[-1:]


def _tangential(model, states, k):
    """t^T K t (N/m) of K (T, S, 2, 2) at every site, t the local unit tangent (T, S)."""
    sites = jnp.arange(k.shape[1])
    tangent = jax.vmap(lambda st: jax.vmap(lambda s: model.site_tangent(st, s))(sites))(states)
    return np.einsum("tsi,tsij,tsj->ts", np.asarray(tangent), np.asarray(k), np.asarray(tangent))


REACH_SITES = SITES  # the base and middle sites: the shapes, so the compilations, of the tests above
# issue 16's criterion: the converging definition within 1 % of the instantaneous limit at 1 us.
# Measured relative gaps of the small-force tangential estimate, sites 0, 1 (and the tip site 2):
# 1e-4 s 0.054, 0.128 (0.024); 1e-5 s 7.2e-3, 2.9e-2 (6.2e-3); 1e-6 s 7.3e-4, 3.2e-3 (7.2e-4);
# 1e-7 s 7.3e-5, 3.3e-4 (7.3e-5); the 16-direction estimate at 0.01 N equals the small-force
# one to 4.5e-7
REACH_INSTANT_AT_1E6_RTOL = 1e-2
# gap per decade of dt from 1e-5 to 1e-6 s: the O(dt) term (measured 9.95, 8.9 (8.6); 10.0, 9.9
# (9.8) a decade lower); from 1e-4 to 1e-5 s the next orders still count (measured 7.4, 4.4
# (3.8)), so only "shrinks" is asserted there
REACH_DECADE_BAND = (8.0, 12.0)


def test_configuration_only_estimate_converges_on_a_reach(reaching):
    """CONFIGURATION_ONLY: the static force is a function of the configuration alone, so the
    probe force changes it only through the displacement it causes, dF = J dx, and the
    tangential estimate tends to the instantaneous limit at O(dt) (module docstring of
    octoarm.stiffness.limits) on a moving, activated arm too: the velocities and the wave
    enter only at O(dt^3) in dx."""
    model, states, acts = reaching
    co = model.static_variants.index(StaticPressureLoad.CONFIGURATION_ONLY)
    inst = instantaneous_limit(model, states, acts, REACH_SITES)
    assert bool(inst.finite[..., co].all())
    k_inst = _tangential(model, states, inst.K[:, :, co])
    assert np.all(k_inst > 0)
    gaps = []
    for dt in (1e-4, 1e-5, 1e-6):
        k = linear_response_stiffness(model, states, acts, REACH_SITES, dt).K[:, :, co]
        gaps.append(np.abs(_tangential(model, states, k) / k_inst - 1.0))
    assert np.all(gaps[0] > gaps[1]), gaps
    ratio = gaps[1] / gaps[2]
    assert np.all((ratio > REACH_DECADE_BAND[0]) & (ratio < REACH_DECADE_BAND[1])), gaps
    assert np.all(gaps[2] < REACH_INSTANT_AT_1E6_RTOL), gaps
    # the paper's 16-direction estimator at its own small force (0.01 N) agrees
    field = measure_stiffness(model, states, acts, REACH_SITES,
                              ProbeSettings(force_n=0.01, interval_s=1e-6), progress=False)
    k16 = _tangential(model, states, stiffness_field(field.probes, variant=co).K)
    assert np.all(np.abs(k16 / k_inst - 1.0) < REACH_INSTANT_AT_1E6_RTOL), k16 / k_inst


# log-log slope of the with-external tangential estimate against dt, per decade, measured on
# this reach at sites 0, 1 (and the tip site 2): 1e-5..1e-4 s -1.51, -1.75 (-1.93) (the O(1/dt)
# term is still large there: dt^2 K_t / C_t = 3.85, 1.97 (1.20) at 1e-4 s); 1e-6..1e-5 s
# -1.92, -1.96 (-1.99); 1e-7..1e-6 s -1.991, -1.996 (-1.999)
C_OVER_DT2_SLOPE_TOL = 0.1
# dt^2 K_t against C_t at 1 us: the O(dt) relative term (measured 1.023, 1.010 (1.002))
C_OVER_DT2_AT_1E6_RTOL = 5e-2


def test_with_external_estimate_grows_as_c_over_dt_squared_on_a_reach(reaching):
    """WITH_EXTERNAL: the static force counts the pressure's response to the probe force. The
    multiplier answers the force at once, before anything moves (MODEL.md 5.4), so dF stays
    finite (E B F) as dt -> 0 while dx ~ (dt^2/2) S a B F: the tangential estimate grows as
    C_t/dt^2 with C_t = t^T C t of InstantaneousLimit.divergence. The slope is -2
    asymptotically; on this arm the O(1/dt) term still bends it over 1e-5..1e-4 s (measured
    -1.51 at the base site, see the constants), so -2 within 0.1 is asserted over 1e-6..1e-5 s,
    and the slope's distance to -2 shrinks decade by decade."""
    model, states, acts = reaching
    we = model.static_variants.index(StaticPressureLoad.WITH_EXTERNAL)
    inst = instantaneous_limit(model, states, acts, REACH_SITES)
    assert not bool(inst.finite[..., we].any())
    c_t = _tangential(model, states, inst.divergence[:, :, we])
    assert np.all(c_t > 0)
    dts = np.array([1e-4, 1e-5, 1e-6, 1e-7])
    k_t = np.stack([_tangential(model, states, linear_response_stiffness(
        model, states, acts, REACH_SITES, dt).K[:, :, we]) for dt in dts])
    assert np.all(k_t > 0)
    slopes = np.diff(np.log(k_t), axis=0) / np.diff(np.log(dts))[:, None, None]
    off = np.abs(slopes + 2.0)
    assert np.all(off[1] < C_OVER_DT2_SLOPE_TOL), slopes
    assert np.all(off[0] > off[1]) and np.all(off[1] > off[2]), slopes
    np.testing.assert_allclose(dts[2] ** 2 * k_t[2], c_t, rtol=C_OVER_DT2_AT_1E6_RTOL)
