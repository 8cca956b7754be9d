"""Physics tests of the time integration (MODEL.md 5.5, 8, 13.4): Rodas4 and ``simulate``.

The integrator is checked on closed-form linear oscillators (convergence order, L-stability,
tolerance proportionality, landing on output times, failure handling); the simulator on
small arms (N = 1 and 3) against the invariants of MODEL.md 5.5 and 8 (areas, energy,
momentum), against scipy's Radau on the same equations, and against MODEL.md 13.4.

``simulate`` compiles its chunk function once per arm layout and step control; to keep the
suite fast the arms are module-scoped and the runs that share a layout share a compilation
(tolerances and gravity are passed as float64 arrays, which are traced, not static).
"""

import functools
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import octoarm.sim.simulate as simulate_module
from octoarm.model import geometry
from octoarm.model.forces import acceleration
from octoarm.model.layout import DORSAL, VENTRAL, X, Y, n_muscles
from octoarm.model.muscle import HillMuscleLaw
from octoarm.model.params import square_arm
from octoarm.model.posture import ArmState, project_onto_constraint, straight_state
from octoarm.sim.integrators import (
    ORDER,
    STATUS_OK,
    StepControl,
    integrate_adaptive,
    integrate_fixed,
    rodas4_step,
)
from octoarm.sim.schedules import ActivationError, CallableActivation, ConstantActivation
from octoarm.sim.simulate import (
    POSITION_ATOL_M,
    VELOCITY_ATOL_M_S,
    SimulationUnstable,
    simulate,
)

# ----------------------------------------------------------------------------- tolerances

# Fitted log-log slope of the global error against h for an order-4 method (task brief:
# 4 +- 0.3; diffrax test_ode_order uses a similar band). Measured: 4.00.
ORDER_SLOPE_TOL = 0.3
# Error per step with local extrapolation (order-4 solution, order-3 estimate): steps scale
# as tol^(1/4) and the global error as h^4, i.e. proportionally to the tolerance, slope 1.
# Measured slope 1.00 over seven decades; 0.1 allows for the controller's discrete choices.
PROPORTIONALITY_SLOPE_TOL = 0.1
# ... and the constant: the controller aims at a scaled error of 1 per step (safety 0.9);
# the measured global error is ~1.1 rtol on the oscillator. A factor 10 bounds it.
GLOBAL_ERROR_FACTOR = 10.0
# Quantities that are exact in exact arithmetic for the method (a linear function of t, a
# linear invariant) accumulate only round-off: ~eps per step over ~1e3 steps.
ROUNDING_RTOL = 1e-12
# MODEL.md 5.5: the worst relative area error of every test run must stay below 1e-6.
AREA_RTOL = 1e-6
# Radau (rtol 1e-10, atol 1e-13) is 1e4 times tighter than simulate (rtol 1e-6, atol 1e-9 m,
# 1e-7 m/s), so their difference is simulate's global error, which is GLOBAL_ERROR_FACTOR
# times its per-component tolerance atol + rtol max|y| at most.
RADAU_RTOL = 1e-10
RADAU_ATOL = 1e-13

# Before the blow-up of q'' = q^3 the relative error grows like q/q0 (perturbations of a
# zero-energy orbit shift the blow-up time): ~12 at the last target before it (q = 124),
# times GLOBAL_ERROR_FACTOR rtol (1e-6) gives ~1e-4.
BLOW_UP_RTOL = 1e-4

MM = 1e-3


def f64(x):
    """A strongly typed float64 scalar array (traced by jit, unlike a Python float)."""
    return jnp.asarray(x, dtype=jnp.float64)


def arm_control(params, rtol: float, atol_scale: float = 1.0) -> StepControl:
    """MODEL.md 8 step control: rtol, atol 1e-9 m and 1e-7 m/s (times ``atol_scale``).

    rtol and the initial step are float64 arrays, so runs at several tolerances share one
    compilation. (A Python-float ``h_initial`` reaches ``advance`` as a weakly typed array
    on the first chunk and as a strongly typed one afterwards, which makes ``simulate``
    compile its chunk function twice per run.)
    """
    n = params.rest_positions.size
    atol = atol_scale * jnp.concatenate(
        [jnp.full(n, POSITION_ATOL_M), jnp.full(n, VELOCITY_ATOL_M_S)]
    )
    return StepControl(rtol=f64(rtol), atol=atol, h_initial=f64(1e-5))


# ============================================================================ Rodas4 on closed forms


def oscillator_exact(k, c, q0, v0, t):
    """q'' = -k q - c q' from (q0, v0): q = a e^(l1 t) + b e^(l2 t), l1,2 roots of l^2 + c l + k."""
    l1, l2 = np.roots([1.0, c, k]).astype(complex)
    a = (v0 - l2 * q0) / (l1 - l2)
    b = q0 - a
    t = np.asarray(t, dtype=float)
    q = a * np.exp(l1 * t) + b * np.exp(l2 * t)
    v = a * l1 * np.exp(l1 * t) + b * l2 * np.exp(l2 * t)
    return np.real(q), np.real(v)


def _linear_acc(kc):
    return lambda t, q, v: -kc[0] * q - kc[1] * v


@functools.partial(jax.jit, static_argnums=3)
def fixed_run(kc, y0, h, n_steps):
    return integrate_fixed(_linear_acc(kc), f64(0.0), y0, h, n_steps)[0]


@jax.jit
def one_step(kc, y0, h):
    return rodas4_step(_linear_acc(kc), f64(0.0), y0, h)[0]


STEP_COUNTS = (20, 40, 80, 160)


def fixed_step_errors(k, c, q0, v0, t_end):
    q_ref, v_ref = oscillator_exact(k, c, q0, v0, t_end)
    errors = []
    for n in STEP_COUNTS:
        y = np.asarray(fixed_run(jnp.array([k, c]), jnp.array([q0, v0]), f64(t_end / n), n))
        errors.append(max(abs(y[0] - q_ref), abs(y[1] - v_ref)))
    return np.array(errors)


def loglog_slope(x, y):
    return float(np.polyfit(np.log(x), np.log(y), 1)[0])


def test_rodas4_convergence_order_on_damped_oscillator():
    """q'' = -10 q - 0.5 q' (omega_0 = 3.16 rad/s, zeta = 0.08) over 2 s with h = 0.1 .. 0.0125 s:
    the global error falls as h^4 (Hairer & Wanner IV.7: Rodas4 has order 4)."""
    t_end = 2.0
    errors = fixed_step_errors(10.0, 0.5, 1.0, 1.0, t_end)
    assert errors[-1] > 1e3 * np.finfo(float).eps  # premise: still above round-off
    slope = loglog_slope(t_end / np.array(STEP_COUNTS), errors)
    assert abs(slope - ORDER) <= ORDER_SLOPE_TOL, (slope, errors)


# A stiff oscillator with roots -1 and -L: c = 1 + L, k = L.
STIFF_L = 1e4


def test_rodas4_stiff_oscillator_is_accurate_at_large_h_lambda():
    """q'' = -L q - (1 + L) q', L = 1e4, with h lambda_fast = 1000 .. 125 (an explicit method
    needs h lambda < ~3). L-stability damps the fast mode to nothing in one step, so the
    error is that of the slow mode e^-t alone: order 4, and equal to the error of Rodas4 on
    q'' = -q' (roots 0 and -1, whose velocity is the same e^-t) to the slow amplitude
    a = 1 + 2/(L - 1)."""
    t_end = 2.0
    stiff = fixed_step_errors(STIFF_L, 1.0 + STIFF_L, 1.0, 1.0, t_end)
    assert np.all(np.isfinite(stiff))
    slope = loglog_slope(t_end / np.array(STEP_COUNTS), stiff)
    assert abs(slope - ORDER) <= ORDER_SLOPE_TOL, (slope, stiff)
    # the slow mode alone: q'' = -q', v = v0 e^-t, from v0 = a
    amplitude = 1.0 + 2.0 / (STIFF_L - 1.0)
    slow = []
    for n in STEP_COUNTS:
        y = np.asarray(
            fixed_run(jnp.array([0.0, 1.0]), jnp.array([0.0, amplitude]), f64(t_end / n), n)
        )
        slow.append(abs(y[1] - amplitude * math.exp(-t_end)))
    # equal up to the fast mode's remnant R(h lambda)^n (< 1e-40) and round-off on ~0.1
    np.testing.assert_allclose(stiff, slow, rtol=1e-4, atol=1e-15)


@pytest.mark.parametrize("z_pair", [(-1e4, -1e6), (-1e6, -1e8)])
def test_rodas4_stability_function_vanishes_at_infinity(z_pair):
    """L-stability: R(z) -> 0 as z -> -inf, as c/z for a stiffly accurate method.

    One step of h = 1 on the pure fast mode (q0, v0) = (1, -L) of q'' = -L q - (1+L) q'
    multiplies it by R(-L) exactly (the Jacobian is exact and the system linear). z R(z)
    must settle to a constant, so |R| falls 100-fold when |z| rises 100-fold."""
    values = []
    for z in z_pair:
        lam = -z
        y1 = np.asarray(one_step(jnp.array([lam, 1.0 + lam]), jnp.array([1.0, -lam]), f64(1.0)))
        values.append(y1[0])
        # still the fast mode, up to round-off on the O(L) initial velocity
        np.testing.assert_allclose(y1[1], -lam * y1[0], rtol=0, atol=1e-8 * lam)
    r1, r2 = values
    assert abs(r2) < 1e-4
    np.testing.assert_allclose(z_pair[0] * r1, z_pair[1] * r2, rtol=0.02)


# ============================================================================ adaptive stepping

OSC_K, OSC_C = 10.0, 0.5
ODD_TARGETS = (0.1, 0.25, 0.7, 1.3, 1.9, 2.0, 3.14159)  # s: no natural step lands on them


# (pcoeff, icoeff): the classical integral controller (the default) and a PI controller
# (StepControl docstring; one of the pairs measured in issue 19)
CONTROLLERS = {"integral": (0.0, 1.0), "PI": (0.3, 0.4)}


@jax.jit
def adaptive_oscillator(rtol, targets, pcoeff=f64(0.0), icoeff=f64(1.0)):
    ctrl = StepControl(rtol=rtol, atol=1e-2 * rtol, h_max=f64(1.0), pcoeff=pcoeff, icoeff=icoeff)
    return integrate_adaptive(
        _linear_acc(jnp.array([OSC_K, OSC_C])),
        f64(0.0),
        jnp.array([1.0, 1.0]),
        targets,
        f64(1e-3),
        ctrl,
    )


@pytest.mark.parametrize("controller", list(CONTROLLERS))
def test_adaptive_error_is_proportional_to_rtol(controller):
    """The damped oscillator through seven odd targets, rtol = 1e-3 .. 1e-10 (atol 1e-2 rtol,
    h_max 1 s so that the tolerance, not the step cap, sets the step): the error against the
    closed form falls at every tightening, about as rtol (slope 1) and below 10 rtol, with
    either step-size controller."""
    pcoeff, icoeff = (f64(c) for c in CONTROLLERS[controller])
    targets = jnp.asarray(ODD_TARGETS)
    q_ref, v_ref = oscillator_exact(OSC_K, OSC_C, 1.0, 1.0, np.asarray(ODD_TARGETS))
    ref = np.stack([q_ref, v_ref], axis=1)
    rtols = 10.0 ** -np.arange(3, 11)
    errors = []
    for rtol in rtols:
        ys, _, stats = adaptive_oscillator(f64(rtol), targets, pcoeff, icoeff)
        assert int(stats.status) == STATUS_OK
        errors.append(float(np.max(np.abs(np.asarray(ys) - ref))))
    errors = np.array(errors)
    assert np.all(np.diff(errors) < 0), errors
    slope = loglog_slope(rtols, errors)
    assert abs(slope - 1.0) <= PROPORTIONALITY_SLOPE_TOL, (slope, errors)
    assert np.all(errors <= GLOBAL_ERROR_FACTOR * rtols * np.max(np.abs(ref))), errors


def test_adaptive_lands_exactly_on_targets():
    """q'' = 0 from (0, 1): every method step is exact, q(t) = t, so q at each output equals
    the output time to round-off, and the integration ends exactly at the last target.
    q'' = cos t from rest: q = 1 - cos t at every target, to the requested tolerance."""
    targets = jnp.asarray(ODD_TARGETS)
    ys, _, stats = integrate_adaptive(
        lambda t, q, v: jnp.zeros_like(q),
        f64(0.0),
        jnp.array([0.0, 1.0]),
        targets,
        f64(1e-3),
        StepControl(),
    )
    assert int(stats.status) == STATUS_OK
    assert float(stats.fail_time) == ODD_TARGETS[-1]  # the final time, reported exactly
    np.testing.assert_allclose(np.asarray(ys[:, 0]), ODD_TARGETS, rtol=4 * np.finfo(float).eps)
    np.testing.assert_array_equal(np.asarray(ys[:, 1]), 1.0)

    rtol = 1e-10
    ys, _, stats = integrate_adaptive(
        lambda t, q, v: jnp.cos(t) * jnp.ones_like(q),
        f64(0.0),
        jnp.zeros(2),
        targets,
        f64(1e-3),
        StepControl(rtol=rtol, atol=1e-12),
    )
    t = np.asarray(ODD_TARGETS)
    np.testing.assert_allclose(
        np.asarray(ys[:, 0]), 1 - np.cos(t), rtol=0, atol=GLOBAL_ERROR_FACTOR * rtol
    )
    np.testing.assert_allclose(
        np.asarray(ys[:, 1]), np.sin(t), rtol=0, atol=GLOBAL_ERROR_FACTOR * rtol
    )


def test_adaptive_blow_up_freezes_a_finite_state():
    """q'' = q^3 from q0 = 10, v0 = q0^2/sqrt 2 (zero energy v^2/2 = q^4/4): q' = q^2/sqrt 2,
    q(t) = 1/(1/q0 - t/sqrt 2), infinite at t* = sqrt 2/q0 = 0.1414 s. The integrator must
    follow q before t*, stop there with status != 0, and return the last good (finite)
    state at every later target, never NaN."""
    q0 = 10.0
    t_star = math.sqrt(2.0) / q0
    targets = np.array([0.05, 0.1, 0.13, 0.2, 0.5, 1.0])
    ys, _, stats = integrate_adaptive(
        lambda t, q, v: q**3,
        f64(0.0),
        jnp.array([q0, q0**2 / math.sqrt(2.0)]),
        jnp.asarray(targets),
        f64(1e-4),
        StepControl(),
    )
    ys = np.asarray(ys)
    assert int(stats.status) != STATUS_OK
    assert np.all(np.isfinite(ys))
    before = targets < t_star
    q_exact = 1.0 / (1.0 / q0 - targets[before] / math.sqrt(2.0))
    # StepControl() default rtol 1e-6; the error grows like q near the singularity (the
    # solution's sensitivity to the initial state is (q/q0)^2), a factor ~1.5e2 at 0.13 s
    np.testing.assert_allclose(ys[before, 0], q_exact, rtol=BLOW_UP_RTOL)
    # frozen: every target after the failure holds the same state
    after = ~before
    np.testing.assert_array_equal(ys[after], np.broadcast_to(ys[after][0], ys[after].shape))
    # it stopped at the singularity, resolved to about the tolerance (q there ~ 1e10)
    np.testing.assert_allclose(float(stats.fail_time), t_star, rtol=1e-5)
    assert ys[after][0, 0] > 1e6


# ============================================================================ small arms: fixtures

BEND_N = 3  # three 12 mm square segments (MODEL.md 9.2 geometry, N = 3)
BEND_TIMES = np.linspace(0.0, 0.05, 26)  # s, outputs every 2 ms


def bend_activation(n, ventral, dorsal, transverse):
    values = np.zeros(n_muscles(n))
    values[:n] = ventral
    values[n : 2 * n] = dorsal
    values[2 * n :] = transverse
    return values


@pytest.fixture(scope="module")
def bend_arm():
    """The full model (Hill law with f_v, drag, gravity, clamped base) on 3 square segments."""
    return square_arm(BEND_N, 0.012 * BEND_N)


@pytest.fixture(scope="module")
def bend_schedule(bend_arm):
    # a_D > a_V: a dorsal bend (MODEL.md 9.2)
    return ConstantActivation.build(bend_arm, bend_activation(BEND_N, 0.2, 1.0, 0.5))


@pytest.fixture(scope="module")
def bend_control(bend_arm):
    return arm_control(bend_arm, 1e-6)


@pytest.fixture(scope="module")
def bend_run(bend_arm, bend_schedule, bend_control):
    return simulate(
        bend_arm,
        straight_state(bend_arm),
        bend_schedule,
        BEND_TIMES,
        control=bend_control,
        progress=False,
    )


def tip_angle(pos):
    """Orientation (rad) of the last segment's centreline, MODEL.md 10."""
    c = geometry.centreline(pos)
    d = c[..., -1, :] - c[..., -2, :]
    return jnp.arctan2(d[..., 1], d[..., 0])


def test_bending_run_keeps_areas_and_bends_dorsally(bend_run):
    """MODEL.md 5.5: relative area error < 1e-6 at every saved step of the full model; and
    a_D > a_V bends the arm dorsally (towards +y, positive angle; MODEL.md 9.2)."""
    err = np.abs(np.asarray(bend_run.area_relative_error))
    assert err.max() < AREA_RTOL, err.max()
    # the area reported is the shoelace of the saved positions
    np.testing.assert_allclose(
        bend_run.areas, geometry.segment_areas(bend_run.positions), rtol=1e-15
    )
    angle = np.asarray(tip_angle(bend_run.positions))
    assert angle[-1] > math.radians(30), math.degrees(angle[-1])
    # clamped base (MODEL.md 7): its accelerations are exactly 0, but the stage solves of
    # Rodas4 mix it with the other rows through pivoting, so it moves by round-off
    # (measured ~1e-19 m) -- to ROUNDING_RTOL of the arm's length
    base = np.asarray(bend_run.positions[:, 0])
    np.testing.assert_allclose(
        base, np.broadcast_to(base[0], base.shape), rtol=0, atol=ROUNDING_RTOL * 0.012 * BEND_N
    )


# ============================================================================ against scipy Radau

RADAU_END_S = 0.02


def test_simulate_matches_scipy_radau(bend_arm, bend_run):
    """The same equations (octoarm's compiled acceleration as the right-hand side, its
    forward-mode Jacobian) integrated by scipy's Radau IIA at rtol 1e-10: simulate's
    trajectory (rtol 1e-6) agrees to its own tolerance over the first 20 ms of bending."""
    n = bend_arm.rest_positions.size
    shape = bend_arm.rest_positions.shape
    act = jnp.asarray(bend_activation(BEND_N, 0.2, 1.0, 0.5))

    def field(y):
        q, v = y[:n], y[n:]
        return jnp.concatenate(
            [v, acceleration(bend_arm, q.reshape(shape), v.reshape(shape), act).ravel()]
        )

    y0 = np.asarray(straight_state(bend_arm).flat())
    rhs = jax.jit(field).lower(jnp.asarray(y0)).compile()
    jac = jax.jit(jax.jacfwd(field)).lower(jnp.asarray(y0)).compile()
    keep = BEND_TIMES <= RADAU_END_S + 1e-12
    t_eval = BEND_TIMES[keep]
    sol = solve_ivp(
        lambda t, y: np.asarray(rhs(y)),
        (0.0, t_eval[-1]),
        y0,
        method="Radau",
        t_eval=t_eval,
        rtol=RADAU_RTOL,
        atol=RADAU_ATOL,
        jac=lambda t, y: np.asarray(jac(y)),
    )
    assert sol.success
    ref = sol.y.T
    q_ref, v_ref = ref[:, :n], ref[:, n:]
    q = np.asarray(bend_run.positions[keep]).reshape(-1, n)
    v = np.asarray(bend_run.velocities[keep]).reshape(-1, n)
    q_err, v_err = np.abs(q - q_ref).max(), np.abs(v - v_ref).max()
    q_bound = GLOBAL_ERROR_FACTOR * (POSITION_ATOL_M + 1e-6 * np.abs(q_ref).max())
    v_bound = GLOBAL_ERROR_FACTOR * (VELOCITY_ATOL_M_S + 1e-6 * np.abs(v_ref).max())
    print(
        f"Radau comparison: max position error {q_err:.3g} m "
        f"({q_err / np.abs(q_ref).max():.3g} relative), max velocity error {v_err:.3g} m/s "
        f"({v_err / np.abs(v_ref).max():.3g} relative)"
    )
    assert q_err <= q_bound, (q_err, q_bound)
    assert v_err <= v_bound, (v_err, v_bound)
    assert np.abs(q_ref[-1] - q_ref[0]).max() > 1e3 * q_bound  # premise: the arm moved


# ============================================================================ conservative free arm


@pytest.fixture(scope="module")
def free_arm():
    """3 square segments, base free, no drag, f_v = 1 (conservative muscles); gravity traced."""
    arm = square_arm(
        BEND_N,
        0.012 * BEND_N,
        clamp_base=False,
        c_tan=0.0,
        c_per=0.0,
        muscle_law=HillMuscleLaw(velocity_dependent=False),
    )
    return eqx.tree_at(lambda p: p.gravity, arm, f64(9.81))


def with_gravity(arm, g):
    return eqx.tree_at(lambda p: p.gravity, arm, f64(g))


FREE_ACTIVATION = bend_activation(BEND_N, 0.3, 0.6, 0.5)
FREE_TIMES = np.linspace(0.0, 0.1, 51)


def total_energy(traj):
    return np.asarray(traj.energy_kinetic + traj.energy_elastic + traj.energy_gravitational)


def momentum(arm, traj):
    return np.einsum("ij,tijk->tk", np.asarray(arm.node_mass), np.asarray(traj.velocities))


# Energy drift is integration error: proportional to the tolerance (measured 7.8e-7 K_max at
# rtol 1e-6 and 6e-9 K_max at rtol 1e-8 with atol scaled alike, ~0.8 rtol per 0.1 s). A bound
# of 10 rtol K_max at each tolerance; a model error (a wrong energy, a force that does work)
# would not shrink with the tolerance, which the ratio check catches.
ENERGY_DRIFT_FACTOR = 10.0


@pytest.fixture(scope="module")
def energy_runs(free_arm):
    sched = ConstantActivation.build(free_arm, FREE_ACTIVATION)
    runs = {}
    for rtol in (1e-6, 1e-8):
        runs[rtol] = simulate(
            free_arm,
            straight_state(free_arm),
            sched,
            FREE_TIMES,
            control=arm_control(free_arm, rtol, atol_scale=rtol / 1e-6),
            progress=False,
        )
    return runs


def test_energy_conserved_without_dissipation(free_arm, energy_runs):
    """Drag off, f_v = 1, constant activations: kinetic + muscle elastic + gravitational-buoyant
    energy is constant (MODEL.md 8); the pressure does no work on a constant area (Baumgarte on,
    area error < 1e-6). The drift shrinks with the tolerance."""
    drift = {}
    for rtol, traj in energy_runs.items():
        e = total_energy(traj)
        k_max = float(np.max(traj.energy_kinetic))
        assert k_max > 1e-3  # premise: the arm swings (J, against ~5e-3 J elastic swings)
        lam = np.asarray(traj.forces.muscles.length / free_arm.muscle_optimal_length)
        assert lam.min() > 0.4 and lam.max() < 1.6  # where the energy quadrature is exact
        drift[rtol] = float(np.max(np.abs(e - e[0]))) / k_max
        print(f"energy drift at rtol {rtol:g}: {drift[rtol]:.3g} of max kinetic energy")
        assert drift[rtol] <= ENERGY_DRIFT_FACTOR * rtol, (rtol, drift[rtol])
        assert traj.max_area_error < AREA_RTOL
        # premise: gravity does work, more than the drift
        u = np.asarray(traj.energy_gravitational)
        assert np.abs(u - u[0]).max() > 10 * drift[rtol] * k_max
    assert drift[1e-6] > 10 * drift[1e-8]


def test_free_arm_momentum_changes_only_by_the_net_weight(free_arm, energy_runs):
    """Free arm under gravity: dP/dt = -(rho_arm - rho_sea)/rho_arm M g e_y exactly, so
    P(t) = -W t e_y from rest (a linear function of t, exact for the method up to round-off)."""
    traj = energy_runs[1e-6]
    mass = float(jnp.sum(free_arm.node_mass))
    weight = (free_arm.rho_arm - free_arm.rho_sea) / free_arm.rho_arm * mass * 9.81
    p = momentum(free_arm, traj)
    expected = np.stack([np.zeros_like(FREE_TIMES), -weight * FREE_TIMES], axis=1)
    scale = np.max(
        np.einsum(
            "ij,tij->t",
            np.asarray(free_arm.node_mass),
            np.linalg.norm(np.asarray(traj.velocities), axis=-1),
        )
    )
    np.testing.assert_allclose(p, expected, rtol=0, atol=ROUNDING_RTOL * scale)


def constrained_velocity(arm, pos, vel):
    """Remove the part of vel that changes the areas: v - M^-1 G^T (G M^-1 G^T)^-1 G v."""
    from octoarm.model.forces import _pressure_solve

    grads = geometry.corner_area_gradients(pos)
    rate = jnp.sum(grads * geometry.segment_corners(vel), axis=(-1, -2))
    lam = _pressure_solve(arm, grads, rate[:, None])[:, 0]
    return vel - geometry.scatter_corners(grads * lam[:, None, None]) * arm.inverse_mass[..., None]


# Angular momentum is quadratic in the state, so it is kept only to the integration
# tolerance: its drift is bounded by the global error (< GLOBAL_ERROR_FACTOR rtol of the
# state) times the scale sum m |x| |v|; measured 1.1e-9 of that scale at rtol 1e-6.
ANGULAR_MOMENTUM_FACTOR = 1.0


def test_free_arm_conserves_momentum_without_external_forces(free_arm):
    """Base free, gravity 0, drag 0: linear momentum constant (to round-off: it is a linear
    invariant, kept exactly by a Rosenbrock method with an exact Jacobian), the centre of
    mass moves uniformly, angular momentum about the origin constant to the tolerance.
    Start: the straight arm translating, spinning at 2 rad/s about (0, 0.01) and deforming."""
    arm = with_gravity(free_arm, 0.0)
    pos = straight_state(arm).positions
    rng = np.random.default_rng(5)
    rel = pos - jnp.array([0.0, 0.01])
    spin = 2.0 * jnp.stack([-rel[..., 1], rel[..., 0]], axis=-1)
    deform = constrained_velocity(arm, pos, jnp.asarray(0.1 * rng.normal(size=pos.shape)))
    vel = jnp.array([0.05, -0.03]) + spin + deform
    sched = ConstantActivation.build(arm, FREE_ACTIVATION)
    rtol = 1e-6
    traj = simulate(
        arm, ArmState(pos, vel), sched, FREE_TIMES, control=arm_control(arm, rtol), progress=False
    )
    m = np.asarray(arm.node_mass)
    mass = m.sum()
    x, v = np.asarray(traj.positions), np.asarray(traj.velocities)
    p = momentum(arm, traj)
    scale = np.max(np.einsum("ij,tij->t", m, np.linalg.norm(v, axis=-1)))
    np.testing.assert_allclose(
        p, np.broadcast_to(p[0], p.shape), rtol=0, atol=ROUNDING_RTOL * scale
    )
    com = np.einsum("ij,tijk->tk", m, x) / mass
    np.testing.assert_allclose(
        com,
        com[0] + FREE_TIMES[:, None] * p[0] / mass,
        rtol=0,
        atol=ROUNDING_RTOL * (np.abs(x).max() + scale / mass * FREE_TIMES[-1]),
    )
    ang = np.einsum("ij,tij->t", m, x[..., X] * v[..., Y] - x[..., Y] * v[..., X])
    ang_scale = np.max(
        np.einsum("ij,tij->t", m, np.linalg.norm(x, axis=-1) * np.linalg.norm(v, axis=-1))
    )
    print(f"angular momentum drift: {np.abs(ang - ang[0]).max() / ang_scale:.3g} of its scale")
    assert np.abs(ang - ang[0]).max() <= ANGULAR_MOMENTUM_FACTOR * rtol * ang_scale
    e = total_energy(traj)
    k_max = float(np.max(traj.energy_kinetic))
    assert np.abs(e - e[0]).max() <= ENERGY_DRIFT_FACTOR * rtol * k_max
    assert traj.max_area_error < AREA_RTOL
    # premise: the internal motion is real (the arm deforms, not only a rigid motion)
    lengths = np.asarray(traj.forces.muscles.length)
    assert np.abs(lengths - lengths[0]).max() > 1e-3


# ============================================================================ MODEL.md 13.4

SEGMENT_TIMES = np.linspace(0.0, 0.3, 31)
# MODEL.md 13.4 (printed, mm): ventral / dorsal side lengths at 0.1, 0.2, 0.3 s
SEGMENT_CHECK = ((10, 10.17, 9.84, 2), (20, 10.014, 9.987, 3), (30, 10.001, 9.999, 3))


def side_lengths(pos):
    ventral = np.linalg.norm(pos[:, 1, VENTRAL] - pos[:, 0, VENTRAL], axis=-1)
    dorsal = np.linalg.norm(pos[:, 1, DORSAL] - pos[:, 0, DORSAL], axis=-1)
    return ventral, dorsal


@pytest.fixture(scope="module")
def segment_arm():
    return square_arm(1, 0.01, clamp_base=False, gravity=0.0, c_tan=0.0, c_per=0.0)


def trapezoid(arm, shift_dorsal_mm: float):
    """Ventral side 12 mm, dorsal 8 mm, 10 mm apart (area 100 mm^2 = A_0), projected onto A = A_0.

    Boundary 0 at x = 0 (v_0 = (0, -5), d_0 = (0, 5) mm); d_0 and d_1 shifted by
    ``shift_dorsal_mm`` along x (0: a right trapezoid, 2: the symmetric one).
    """
    pos = np.zeros((2, 2, 2))
    pos[0, VENTRAL] = (0.0, -5.0)
    pos[1, VENTRAL] = (12.0, -5.0)
    pos[1, DORSAL] = (8.0 + shift_dorsal_mm, 5.0)
    pos[0, DORSAL] = (shift_dorsal_mm, 5.0)
    return project_onto_constraint(arm, jnp.asarray(pos * MM))


def test_single_segment_straightens_as_model_13_4(segment_arm):
    """MODEL.md 13.4: a free 10 x 10 mm segment, no gravity or drag, all four muscles at a = 1,
    from rest as a trapezoid (ventral 12 mm, dorsal 8 mm, same area) becomes the square.

    MODEL.md does not say where the short side sits. Its printed numbers are reproduced by
    the right trapezoid (boundary 0 as at rest, v_1 at x = 12 mm, d_1 at x = 8 mm); the
    symmetric trapezoid gives 10.180 / 9.850 mm at 0.1 s and 10.015 / 9.988 at 0.2 s instead
    (also found for the NumPy reference in tests/test_reference_numpy.py).
    """
    pos0 = trapezoid(segment_arm, 0.0)
    np.testing.assert_allclose(geometry.segment_areas(pos0), [1e-4], rtol=1e-14)
    sched = ConstantActivation.build(segment_arm, np.ones(4))
    traj = simulate(
        segment_arm,
        ArmState(pos0, jnp.zeros_like(pos0)),
        sched,
        SEGMENT_TIMES,
        control=arm_control(segment_arm, 1e-8),
        progress=False,
    )
    ventral, dorsal = side_lengths(np.asarray(traj.positions))
    print(
        "13.4 side lengths (mm):",
        [(SEGMENT_TIMES[i], ventral[i] / MM, dorsal[i] / MM) for i, *_ in SEGMENT_CHECK],
    )
    for i, v_mm, d_mm, decimals in SEGMENT_CHECK:
        half = 0.5 * 10.0**-decimals
        assert abs(ventral[i] / MM - v_mm) <= half, (SEGMENT_TIMES[i], ventral[i] / MM, v_mm)
        assert abs(dorsal[i] / MM - d_mm) <= half, (SEGMENT_TIMES[i], dorsal[i] / MM, d_mm)
    # monotone convergence, e-folding time ~0.04 s (one printed digit: 0.035 .. 0.045 s)
    assert np.all(np.diff(ventral) < 0) and np.all(np.diff(dorsal) > 0)
    tau = 0.2 / math.log((ventral[10] - 0.01) / (ventral[30] - 0.01))
    assert 0.035 <= tau <= 0.045, tau
    # the end shape is the square: transverse sides 10 mm too
    pos_end = np.asarray(traj.positions[-1])
    transverse = np.linalg.norm(pos_end[:, DORSAL] - pos_end[:, VENTRAL], axis=-1)
    np.testing.assert_allclose(transverse / MM, 10.0, atol=0.005)
    # internal forces only: the centre of mass stays where it was (momentum zero)
    m = np.asarray(segment_arm.node_mass)
    com = np.einsum("ij,tijk->tk", m, np.asarray(traj.positions)) / m.sum()
    np.testing.assert_allclose(
        com, np.broadcast_to(com[0], com.shape), rtol=0, atol=ROUNDING_RTOL * 0.01
    )
    # MODEL.md 5.5 (13.4 quotes < 1e-11 for its Radau run at rtol 1e-8; with octoarm's
    # atol of 1e-9 m on a 10 mm segment the Baumgarte-held error is ~1e-8)
    print(f"13.4 area error: {traj.max_area_error:.3g}")
    assert traj.max_area_error < AREA_RTOL


# ============================================================================ failures


def test_unstable_run_raises_naming_time_and_segment(bend_arm, bend_schedule, bend_control):
    """An absurd parameter: the tip transverse muscle pushes (negative area). Its passive
    curve grows exponentially with stretch, so the tip boundary blows apart in finite time
    (like q'' = e^q) within milliseconds; simulate must raise SimulationUnstable naming the
    time and the tip segment (boundary N is reported as segment N - 1), not return NaN."""
    area = bend_arm.muscle_area.at[3 * BEND_N].multiply(-1.0)
    bad = eqx.tree_at(lambda p: p.muscle_area, bend_arm, area)
    with pytest.raises(SimulationUnstable) as info:
        simulate(
            bad,
            straight_state(bad),
            bend_schedule,
            BEND_TIMES,
            control=bend_control,
            progress=False,
        )
    err = info.value
    assert 0.0 < err.time_s < BEND_TIMES[-1]
    assert err.segment == BEND_N - 1
    message = str(err)
    assert f"t = {err.time_s:.6g} s" in message
    assert f"segment {BEND_N - 1}" in message


def test_schedule_outside_unit_interval_raises_before_integrating(bend_arm, monkeypatch):
    """MODEL.md 9.3: activations outside [0, 1] are an error, checked at the output times
    before any integration (the chunk integrator is never called)."""
    calls = []
    monkeypatch.setattr(simulate_module, "advance", lambda *a, **k: calls.append(a))
    m = n_muscles(BEND_N)
    bad = CallableActivation(lambda t: jnp.where(jnp.arange(m) == 4, 0.5 + 50.0 * t, 0.5))
    with pytest.raises(ActivationError, match=r"muscle 4\b"):
        simulate(bend_arm, straight_state(bend_arm), bad, BEND_TIMES, progress=False)
    with pytest.raises(ActivationError, match=r"muscle 2\b.*-0\.5"):
        simulate(
            bend_arm,
            straight_state(bend_arm),
            np.where(np.arange(m) == 2, -0.5, 0.2),
            BEND_TIMES,
            progress=False,
        )
    assert calls == []
