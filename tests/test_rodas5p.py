"""The adaptive integrator's second method, Rodas5P (Steinebach 2023), against closed forms.

Each property is stated for both methods where both have it (Rodas4's own tests are in
tests/test_simulate.py): the global error's order on a nonlinear problem with a known
solution, L-stability, accuracy on a stiff oscillator far beyond an explicit method's step,
and the adaptive loop ending on a closed form with the method's controller.
"""

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from octoarm.sim.integrators import (
    METHODS,
    RODAS4,
    RODAS5P,
    StepControl,
    integrate_adaptive,
    rodas4_derivatives,
    rodas4_step_from,
)


def f64(x):
    return jnp.asarray(x, dtype=jnp.float64)


# A manufactured solution: q(t) = (sin 2t + 0.5 cos t, cos 3t) solves
# q'' = q_exact''(t) + g(q, q') - g(q_exact, q_exact') for the nonlinear g below, so a
# method's error on this nonlinear, non-autonomous system is measured against a closed form.
def _exact(t):
    q = jnp.stack([jnp.sin(2 * t) + 0.5 * jnp.cos(t), jnp.cos(3 * t)])
    v = jnp.stack([2 * jnp.cos(2 * t) - 0.5 * jnp.sin(t), -3 * jnp.sin(3 * t)])
    a = jnp.stack([-4 * jnp.sin(2 * t) - 0.5 * jnp.cos(t), -9 * jnp.cos(3 * t)])
    return q, v, a


def _g(q, v):
    return jnp.stack([-q[0] ** 3 - q[0] * v[1], -2.0 * q[1] - 0.3 * v[0] * v[1] + q[0] * q[1]])


def _manufactured(t, q, v):
    qe, ve, ae = _exact(t)
    return ae + _g(q, v) - _g(qe, ve)


@functools.partial(jax.jit, static_argnums=(1, 2))
def _fixed_end(h, n_steps, name):
    tableau = METHODS[name]
    q0, v0, _ = _exact(f64(0.0))

    def body(i, y):
        t = i * h
        jac, dfdt = rodas4_derivatives(_manufactured, t, y)
        return rodas4_step_from(_manufactured, t, y, h, jac, dfdt, tableau=tableau)[0]

    return jax.lax.fori_loop(0, n_steps, body, jnp.concatenate([q0, v0]))


STEP_COUNTS = (20, 40, 80, 160)
T_END = 2.0  # s


@pytest.mark.parametrize("tableau", [RODAS4, RODAS5P], ids=lambda t: t.name)
def test_the_global_error_falls_at_the_methods_order_on_a_nonlinear_problem(tableau):
    """Fixed steps h = 0.1 .. 0.0125 s on the manufactured nonlinear system: the error at 2 s
    against the closed form falls as h^4 for Rodas4 and h^5 for Rodas5P (the solution is
    u_s + k_s; the embedded u_s alone would be one order lower). The coarsest halving is
    still approaching the asymptote (Rodas4: 4.3 there), the finest is on it."""
    qe, ve, _ = _exact(f64(T_END))
    exact = np.concatenate([qe, ve])
    errors = np.array([np.abs(np.asarray(_fixed_end(f64(T_END / n), n, tableau.name)) - exact).max()
                       for n in STEP_COUNTS])
    assert errors[-1] > 1e3 * np.finfo(float).eps  # premise: still above round-off
    slopes = np.log2(errors[:-1] / errors[1:])
    order = {"rodas4": 4, "rodas5p": 5}[tableau.name]
    assert np.all(slopes > order - 0.2) and abs(slopes[-1] - order) < 0.15, (slopes, errors)


def _linear(kc):
    return lambda t, q, v: -kc[0] * q - kc[1] * v


@jax.jit
def _one_step_5p(kc, y0, h):
    acc = _linear(kc)
    jac, dfdt = rodas4_derivatives(acc, f64(0.0), y0)
    return rodas4_step_from(acc, f64(0.0), y0, h, jac, dfdt, tableau=RODAS5P)


@pytest.mark.parametrize("z_pair", [(-1e4, -1e6), (-1e5, -1e7)])
def test_rodas5p_stability_function_vanishes_at_infinity(z_pair):
    """L-stability: one step of h = 1 on the pure fast mode (q0, v0) = (1, -L) of
    q'' = -L q - (1 + L) q' multiplies it by R(-L) exactly (exact Jacobian, linear system);
    R(z) -> 0 as z -> -inf like c/z for a stiffly accurate method (z R(z) is 12.47 at -1e4
    and 12.52 from -1e6 on in exact rational arithmetic). Up to |z| = 1e7 only: Rodas5P's
    coefficients reach 147 (Rodas4's 34), and at z = -1e8 the round-off on the O(L)
    velocity is a fifth of R itself."""
    values = []
    for z in z_pair:
        lam = -z
        y1, _ = _one_step_5p(jnp.array([lam, 1.0 + lam]), jnp.array([1.0, -lam]), f64(1.0))
        y1 = np.asarray(y1)
        values.append(y1[0])
        np.testing.assert_allclose(y1[1], -lam * y1[0], rtol=0, atol=1e-8 * lam)
    r1, r2 = values
    assert abs(r2) < 1e-4
    np.testing.assert_allclose(z_pair[0] * r1, z_pair[1] * r2, rtol=0.01)


@functools.partial(jax.jit, static_argnums=3)
def _fixed_linear_5p(kc, y0, h, n_steps):
    acc = _linear(kc)

    def body(i, y):
        jac, dfdt = rodas4_derivatives(acc, i * h, y)
        return rodas4_step_from(acc, i * h, y, h, jac, dfdt, tableau=RODAS5P)[0]

    return jax.lax.fori_loop(0, n_steps, body, y0)


def test_rodas5p_is_accurate_on_a_stiff_oscillator_at_large_h_lambda():
    """q'' = -L q - (1 + L) q' with roots -1 and -L = -1e4 from (1, 1), h lambda_fast = 5000 ..
    625: the fast mode is damped to nothing each step, so the velocity's error is the slow
    mode's alone, of order 5, and equals the error on q'' = -q' (roots 0 and -1) started on
    the same slow velocity -a, a = (1 + L)/(L - 1)."""
    big = 1e4
    a = (1.0 + big) / (big - 1.0)
    v_end = -a * math.exp(-T_END)  # the fast mode's part, L/(L - 1) e^(-L t), is below 1e-8000
    stiff, slow, remnant = [], [], []
    for n in (4, 8, 16, 32):
        # the fast mode's velocity (about 2) times R(-h L)^n, |z R(z)| < 12.6 (exact: 12.47-12.52)
        remnant.append(2.0 * (12.6 / (T_END / n * big)) ** n)
        h = f64(T_END / n)
        y = np.asarray(_fixed_linear_5p(jnp.array([big, 1.0 + big]), jnp.array([1.0, 1.0]), h, n))
        y_slow = np.asarray(_fixed_linear_5p(jnp.array([0.0, 1.0]), jnp.array([0.0, -a]), h, n))
        stiff.append(abs(y[1] - v_end))
        slow.append(abs(y_slow[1] - v_end))
    stiff, slow = np.array(stiff), np.array(slow)
    assert np.all(np.isfinite(stiff)) and stiff[-1] > 100 * np.finfo(float).eps  # above round-off
    slopes = np.log2(stiff[:-1] / stiff[1:])
    assert np.all(slopes > 4.8), (slopes, stiff)
    # and round-off on the 0.14 m/s velocity (1e-15)
    assert np.all(np.abs(stiff - slow) <= np.array(remnant) + 1e-15), (stiff, slow, remnant)


def _oscillator_exact(w, zeta, t):
    wd = w * np.sqrt(1.0 - zeta**2)
    return np.exp(-zeta * w * t) * (np.cos(wd * t) + zeta * w / wd * np.sin(wd * t))


def test_the_adaptive_loop_with_rodas5p_ends_on_the_closed_form_in_fewer_steps():
    """The damped oscillator q'' = -w^2 q - 2 zeta w q' (w = 40 rad/s, zeta = 0.1) from
    (1, 0), adaptive at rtol 1e-10: both methods land on the closed form at every target to
    the tolerance, and the order-5 method needs fewer accepted steps (steps grow like
    rtol^(-1/5) against rtol^(-1/4))."""
    w, zeta = 40.0, 0.1

    def acc(t, q, v):
        return -w**2 * q - 2.0 * zeta * w * v

    targets = jnp.array([0.05, 0.2, 0.5, 1.0])  # s
    exact = _oscillator_exact(w, zeta, np.asarray(targets))
    steps = {}
    for name in METHODS:
        ys, _, stats = integrate_adaptive(acc, 0.0, jnp.array([1.0, 0.0]), targets,
                                          jnp.asarray(1e-4),
                                          StepControl(rtol=1e-10, atol=1e-14, method=name))
        assert int(stats.status) == 0
        np.testing.assert_allclose(np.asarray(ys)[:, 0], exact, rtol=0, atol=1e-8)
        steps[name] = int(stats.n_accepted)
    assert steps["rodas5p"] < steps["rodas4"], steps


def test_an_unknown_method_is_refused_with_the_choices():
    with pytest.raises(ValueError, match="'rodas4', 'rodas5p'"):
        StepControl(method="rodas6")


def test_the_configuration_chooses_the_method(tmp_path):
    from octoarm.io.config import ConfigError, build_control, build_run, parse_config

    cfg = parse_config({"arm": {"n_segments": 2}, "simulation": {"method": "rodas5p"}})
    params = build_run(cfg)[0]
    assert build_control(cfg, params).tableau is RODAS5P
    assert build_control(parse_config({}), params).method == "rodas4"
    with pytest.raises(ConfigError, match="simulation.method"):
        parse_config({"simulation": {"method": "euler"}})
