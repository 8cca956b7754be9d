"""Growth of small differences along a motion (issue 22): closed forms, an arm at rest, twin runs.

The general part (``lyapunov_spectrum``) is checked on two linear systems whose exponents are
known in closed form: an undamped oscillator (both exponents zero) and the saddle of an
inverted pendulum (+a and -a). The arm part is checked against the spectral abscissa of the
arm's own linearisation at a rest state (a constant state: the finite-time exponent must tend
to the largest real part of the eigenvalues), for second-order convergence in the output
interval on a tiny reach, and against the actual difference of two simulated runs.
"""

import tomllib
from types import SimpleNamespace

import jax.numpy as jnp
import numpy as np
import pytest

from octoarm.io.config import build_run, parse_config
from octoarm.model.equilibrium import solve_equilibrium
from octoarm.model.jacobian import acceleration_jacobian
from octoarm.model.params import tapered_arm
from octoarm.model.posture import ArmState
from octoarm.sim.sensitivity import lyapunov_spectrum, tangent_propagators, trajectory_growth
from octoarm.sim.simulate import default_control, simulate
from tiny import TINY_REACH_TOML


def _oscillator(omega, dt):
    """Exact propagator of x'' = -omega^2 x over dt, in (x, v)."""
    c, s = np.cos(omega * dt), np.sin(omega * dt)
    return np.array([[c, s / omega], [-omega * s, c]])


def _saddle(a, dt):
    """Exact propagator of x'' = a^2 x over dt (eigenvalues +a, -a), in (x, v)."""
    c, s = np.cosh(a * dt), np.sinh(a * dt)
    return np.array([[c, s / a], [a * s, c]])


def _ftle(rates, dt):
    return rates.sum(axis=0) * dt / (dt * len(rates))


def test_undamped_oscillator_has_zero_exponents_converging_as_one_over_time():
    # |x| and |v|/omega stay bounded, so the norm of any difference stays within a factor
    # omega (omega > 1) of its start: |ftle(T)| <= log(omega) / T for both exponents.
    omega, dt = 3.0, 0.01
    for steps in (1_000, 10_000):
        props = np.broadcast_to(_oscillator(omega, dt), (steps, 2, 2))
        rates, _ = lyapunov_spectrum(props, dt, 2)
        ftle = _ftle(rates, dt)
        assert np.all(np.abs(ftle) <= np.log(omega) / (steps * dt) + 1e-12)


def test_inverted_pendulum_saddle_gives_plus_and_minus_a():
    a, dt, steps = 2.5, 0.01, 2_000  # T = 20 s
    rates, directions = lyapunov_spectrum(np.broadcast_to(_saddle(a, dt), (steps, 2, 2)), dt, 2)
    ftle = _ftle(rates, dt)
    T = steps * dt
    # the transient from the start direction decays as O(1/T)
    assert abs(ftle[0] - a) < 2.0 / T
    assert abs(ftle[1] + a) < 2.0 / T
    # after the transient the local rates are the exponents themselves
    np.testing.assert_allclose(rates[-1], [a, -a], rtol=1e-9)
    # and the leading direction is the unstable eigenvector (1, a) / |(1, a)|
    lead = directions[-1][:, 0]
    np.testing.assert_allclose(np.abs(lead), np.array([1.0, a]) / np.hypot(1.0, a), rtol=1e-9)


def test_lyapunov_spectrum_refuses_bad_input():
    with pytest.raises(ValueError, match="n_exponents"):
        lyapunov_spectrum(np.eye(2)[None], 0.1, 3)
    with pytest.raises(ValueError, match="dt_s"):
        lyapunov_spectrum(np.eye(2)[None], 0.0, 1)
    with pytest.raises(ValueError, match="non-finite"):
        lyapunov_spectrum(np.full((1, 2, 2), np.nan), 0.1, 1)


@pytest.fixture(scope="module")
def tiny():
    params, state0, schedule, _ = build_run(parse_config(tomllib.loads(TINY_REACH_TOML)))
    return params, state0, schedule


def test_arm_at_rest_tends_to_its_spectral_abscissa():
    # A straight arm without gravity, every muscle held at activation 0.3, at its static
    # equilibrium: the state does not move, so A is constant and the finite-time exponent
    # tends to max Re eig(A) (a damped, activated arm: negative). (The unactivated arm has a
    # zero eigenvalue: its passive muscles have no stiffness at rest length.)
    params = tapered_arm(3, length_m=0.036, width_base_m=0.012, width_tip_m=0.008, gravity=0.0)
    act = np.full(3 * 3 + 1, 0.3)
    eq = solve_equilibrium(params, act, params.rest_positions)
    steps, dt = 200, 0.01  # 2 s
    pos = np.broadcast_to(np.asarray(eq.positions), (steps + 1,) + params.rest_positions.shape)
    run = SimpleNamespace(times=np.arange(steps + 1) * dt, positions=pos,
                          velocities=np.zeros_like(pos),
                          activations=np.broadcast_to(act, (steps + 1, act.size)))
    g = trajectory_growth(params, run, n_exponents=4)
    # the spectrum of A, independently of the propagators: the exact Jacobian's eigenvalues on
    # the nodes that can move (boundary 0 is clamped)
    jac = np.asarray(acceleration_jacobian(params, jnp.asarray(eq.positions),
                                           jnp.zeros_like(eq.positions), jnp.asarray(act)))
    n = jac.shape[0]
    full = np.block([[np.zeros((n, n)), np.eye(n)], [jac]])
    keep = np.concatenate([np.arange(4, n), n + np.arange(4, n)])
    lam = np.linalg.eigvals(full[np.ix_(keep, keep)])
    lam = lam[np.argsort(-lam.real)]
    assert lam[0].real < 0 and abs(lam[0].imag) > 0  # damped, oscillating: a complex pair
    np.testing.assert_allclose(g.max_real_eigenvalue_per_s, lam[0].real, rtol=1e-10)
    # after the transient: the first two directions span the pair's plane (their local rates
    # sum to 2 Re), the next ones the next real eigenvalues
    late = g.local_rate_per_s[-1]
    np.testing.assert_allclose(late[0] + late[1], 2 * lam[0].real, rtol=1e-6)
    np.testing.assert_allclose(late[2], lam[2].real, rtol=1e-4)  # gap 5/s: converged by 2 s
    # the running means approach Re(lambda_1) as the time grows (an O(1/T) transient)
    err = np.abs(g.ftle_per_s[:, :2] - lam[0].real).max(axis=1)
    assert err[-1] < 0.1 * abs(lam[0].real) and err[-1] < err[len(err) // 4]
    np.testing.assert_allclose(g.leading_share.sum(axis=1), 1.0, rtol=1e-12)
    assert np.all(g.leading_share[:, 0] == 0)  # the clamped base cannot move


_RUNS = {}


def _run(params, state0, schedule, dt, rtol=1e-10):
    """The tiny reach sampled every ``dt`` (s); unperturbed runs are shared by the tests."""
    key = (dt, rtol, float(np.asarray(state0.positions).sum()))
    if key not in _RUNS:
        times = np.round(np.arange(0.0, 0.3 + dt / 2, dt), 12)
        _RUNS[key] = simulate(params, state0, schedule, times,
                              control=default_control(params, rtol=rtol), progress=False)
    return _RUNS[key]


def test_exponents_converge_at_second_order_in_the_output_interval(tiny):
    params, state0, schedule = tiny
    final = {}
    for dt in (0.001, 0.0005, 0.00025):
        final[dt] = trajectory_growth(params, _run(params, state0, schedule, dt)).ftle_per_s[-1, 0]
    e1 = abs(final[0.001] - final[0.00025])
    e2 = abs(final[0.0005] - final[0.00025])
    # Richardson: with error C dt^2, (e(4) - e(1)) / (e(2) - e(1)) = (16 - 1) / (4 - 1) = 5
    assert 3.5 < e1 / e2 < 7.0, (final, e1 / e2)


def _tangent_error(params, state0, schedule, dt):
    """Largest relative error, over the run, of the propagated initial difference of two runs
    against their actual difference (node positions)."""
    base = _run(params, state0, schedule, dt)
    kick = np.zeros(state0.positions.shape)
    kick[-1, :, 1] = 1e-7  # both tip nodes 0.1 um along y
    moved = _run(params, ArmState(state0.positions + kick, state0.velocities), schedule, dt)
    n = kick.size
    mid = lambda a: 0.5 * (np.asarray(a)[1:] + np.asarray(a)[:-1])  # noqa: E731
    props, _, free = tangent_propagators(params, mid(base.positions), mid(base.velocities),
                                         mid(base.activations), np.diff(base.times),
                                         weights=np.ones(2 * n))  # unweighted: m and m/s
    predicted = [np.concatenate([kick.ravel(), np.zeros(n)])[free]]
    for m in props:
        predicted.append(m @ predicted[-1])
    pos = free[: len(free) // 2]  # the position components
    actual = (np.asarray(moved.positions) - np.asarray(base.positions)).reshape(len(base.times), -1)
    predicted = np.array(predicted)[:, : len(pos)]
    err = np.linalg.norm(actual[:, pos] - predicted, axis=1) / np.linalg.norm(predicted, axis=1)
    return err.max()


def test_tangent_model_predicts_the_difference_of_two_runs(tiny):
    # Two runs from states 1e-7 m apart at the tip (a linear regime on a 36 mm arm; the same
    # relative errors at 1e-8 m): their difference must follow the product of the propagators
    # applied to the initial difference, converging as the output interval shrinks.
    params, state0, schedule = tiny
    coarse = _tangent_error(params, state0, schedule, 0.001)
    fine = _tangent_error(params, state0, schedule, 0.00025)
    assert fine < 0.05, fine  # measured 3.6 %
    assert coarse / fine > 4.0, (coarse, fine)  # at least first order (measured: 8.4)
