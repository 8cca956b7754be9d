"""Impedance-controlled motion (issue 17, 3): a co-contraction gain designed quasi-statically.

A 2-segment arm (the design tests' arm, so the compiled equilibrium and impedance are shared).
The closed form: with gravity off and no passive force (every muscle at or below its optimal
length) the static force along the constraint manifold is linear in the activation, so the
posture held by a is held by g a and K(g a) = g K(a) exactly (``tests/test_reachable.py``).
The quasi-static gain for a target m* of any stiffness measure m (degree 1 in K) is then
g = m* / m(a), reached by the designer's first (scaling) step.
"""

import jax.numpy as jnp
import numpy as np
import pytest

from octoarm.model.equilibrium import solve_equilibrium
from octoarm.model.forces import muscle_state
from octoarm.model.params import tapered_arm
from octoarm.model.posture import straight_state
from octoarm.sim.schedules import CoContractionGain, SigmoidProfile
from octoarm.stiffness.motion import StiffnessMeasure, quasi_static_gains, stiffness_along

N = 2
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
    """Closed form (module docstring): g_i = m*_i / m(q*(a_i), a_i), the posture that of a_i."""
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
