"""Single-segment and chain stiffness (Held et al. 2012, V and App. A-B) against derivations."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from octoarm.theory.single_segment import (
    equilibrium_length_rest_length,
    equilibrium_length_zero_rest,
    k_series_parallel,
    k_xx_equilibrium_rest_length,
    k_xx_equilibrium_zero_rest,
    k_xx_rest_length,
    k_xx_rest_length_exact,
    k_xx_zero_rest,
    static_force_rest_length,
    static_force_zero_rest,
)

# Closed forms against jax.grad of the same float64 expression: a few eps of round-off
# amplified by cancellation between terms of size ~k; 1e-11 relative leaves margin.
DERIVATIVE_RTOL = 1e-11
# Algebraic identities evaluated in float64 (no iteration): ~1e-15 relative, 1e-12 margin.
IDENTITY_RTOL = 1e-12
# Bisection to float64 resolution plus one Newton step: the root is good to ~eps relative;
# quantities evaluated at it (ratios, stiffnesses) lose a factor ~condition; 1e-10 margin.
ROOT_RTOL = 1e-10
# Central finite difference with step 1e-6 relative: truncation ~1e-12, round-off ~eps/1e-6.
FD_RTOL = 1e-7

AREA_M2 = 1.0e-4  # a 10 mm x 10 mm segment (MODEL.md 13, item 4)
STIFFNESS_PAIRS = [(10.0, 10.0), (5.0, 40.0), (80.0, 3.0), (25.0, 60.0)]  # (k_x, k_y), N/m
# Rest lengths (m) for a 10 x 10 mm segment. With every k pair above, eq. 9 has a single
# positive root (the test checks it against numpy.roots of the quartic).
REST_LENGTHS = [(0.008, 0.009), (0.0, 0.012), (0.011, 0.0), (0.006, 0.006)]


def minus_grad(force, l_x, *args):
    return -jax.grad(force)(l_x, *args)


@pytest.mark.parametrize("k_x, k_y", STIFFNESS_PAIRS)
def test_eq3_is_minus_derivative_of_static_force_everywhere(k_x, k_y):
    l_eq = float(equilibrium_length_zero_rest(AREA_M2, k_x, k_y))
    for l_x in np.array([0.3, 0.8, 1.0, 1.4, 2.5]) * l_eq:
        expected = minus_grad(static_force_zero_rest, float(l_x), AREA_M2, k_x, k_y)
        np.testing.assert_allclose(
            k_xx_zero_rest(l_x, AREA_M2, k_x, k_y), expected, rtol=DERIVATIVE_RTOL
        )


@pytest.mark.parametrize("k_x, k_y", STIFFNESS_PAIRS)
def test_zero_rest_equilibrium_and_eq4(k_x, k_y):
    l_eq = equilibrium_length_zero_rest(AREA_M2, k_x, k_y)
    np.testing.assert_allclose(l_eq, math.sqrt(AREA_M2) * (k_y / k_x) ** 0.25, rtol=IDENTITY_RTOL)
    force_scale = k_x * float(l_eq)
    assert abs(float(static_force_zero_rest(l_eq, AREA_M2, k_x, k_y))) < IDENTITY_RTOL * force_scale
    expected = 8.0 * k_x * k_y / (k_x + k_y)
    np.testing.assert_allclose(k_xx_equilibrium_zero_rest(k_x, k_y), expected, rtol=IDENTITY_RTOL)
    np.testing.assert_allclose(
        k_xx_zero_rest(l_eq, AREA_M2, k_x, k_y), expected, rtol=IDENTITY_RTOL
    )
    # Paper V-A: the equilibrium stiffness is symmetric in k_x and k_y.
    np.testing.assert_allclose(k_xx_equilibrium_zero_rest(k_y, k_x), expected, rtol=IDENTITY_RTOL)


@pytest.mark.parametrize("k_x, k_y", STIFFNESS_PAIRS)
@pytest.mark.parametrize("l_x0, l_y0", REST_LENGTHS)
def test_eq9_root_satisfies_printed_equilibrium_ratio(k_x, k_y, l_x0, l_y0):
    l_x = float(equilibrium_length_rest_length(AREA_M2, k_x, k_y, l_x0, l_y0))
    l_y = AREA_M2 / l_x
    # Independent root: eq. 9's numerator / (2 l_x) is the quartic
    # -k_x l^4 + k_x l_x0 l^3 - k_y l_y0 A l + k_y A^2.
    quartic = np.roots([-k_x, k_x * l_x0, 0.0, -k_y * l_y0 * AREA_M2, k_y * AREA_M2**2])
    positive = quartic[(np.abs(quartic.imag) < 1e-12) & (quartic.real > 0)].real
    assert positive.shape == (1,)
    np.testing.assert_allclose(l_x, positive[0], rtol=ROOT_RTOL)
    force_scale = k_x * l_x
    assert abs(float(static_force_rest_length(l_x, AREA_M2, k_x, k_y, l_x0, l_y0))) < (
        ROOT_RTOL * force_scale
    )
    # Appendix B: l_x (l_x - l_x0) / (l_y (l_y - l_y0)) = k_y / k_x, written without division.
    lhs = k_x * l_x * (l_x - l_x0)
    rhs = k_y * l_y * (l_y - l_y0)
    assert abs(lhs - rhs) < ROOT_RTOL * k_x * l_x**2
    # A stable equilibrium: positive stiffness, and eq. 6 equals -dF/dl_x there.
    exact = k_xx_rest_length_exact(l_x, AREA_M2, k_x, k_y, l_x0, l_y0)
    assert float(exact) > 0
    np.testing.assert_allclose(
        k_xx_rest_length(l_x, AREA_M2, k_x, k_y, l_x0), exact, rtol=ROOT_RTOL
    )
    np.testing.assert_allclose(
        k_xx_equilibrium_rest_length(AREA_M2, k_x, k_y, l_x0, l_y0), exact, rtol=ROOT_RTOL
    )


def test_equilibrium_solver_returns_a_stable_root_when_there_are_three():
    # k_x = k_y = 1 N/m, rest 30 x 30 mm squeezed to 1 cm^2: the quartic
    # -(l - 0.03) l^3 + 1e-4 (1e-4 - 0.03 l) = -(l^2 - 1e-4)(l^2 - 0.03 l + 1e-4) has the
    # positive roots (3 -+ sqrt 5)/200 m (stable) and 0.01 m (the square, unstable).
    args = (AREA_M2, 1.0, 1.0, 0.03, 0.03)
    l_x = float(equilibrium_length_rest_length(*args))
    stable = [(3.0 - math.sqrt(5.0)) / 200.0, (3.0 + math.sqrt(5.0)) / 200.0]
    assert min(abs(l_x - r) for r in stable) < ROOT_RTOL * 0.03
    assert float(k_xx_rest_length_exact(l_x, *args)) > 0
    assert float(k_xx_rest_length_exact(0.01, *args)) < 0  # the square is unstable


def test_rest_length_formulas_reduce_to_zero_rest():
    for k_x, k_y in STIFFNESS_PAIRS:
        l_eq = equilibrium_length_zero_rest(AREA_M2, k_x, k_y)
        np.testing.assert_allclose(
            equilibrium_length_rest_length(AREA_M2, k_x, k_y, 0.0, 0.0), l_eq, rtol=ROOT_RTOL
        )
        # Eq. 6 with l_x0 = 0 at the equilibrium is eq. 4.
        np.testing.assert_allclose(
            k_xx_rest_length(l_eq, AREA_M2, k_x, k_y, 0.0),
            k_xx_equilibrium_zero_rest(k_x, k_y),
            rtol=IDENTITY_RTOL,
        )
        for l_x in np.array([0.5, 1.0, 1.7]) * float(l_eq):
            np.testing.assert_allclose(
                static_force_rest_length(l_x, AREA_M2, k_x, k_y, 0.0, 0.0),
                static_force_zero_rest(l_x, AREA_M2, k_x, k_y),
                rtol=IDENTITY_RTOL,
                atol=IDENTITY_RTOL * k_x * l_x,  # F vanishes at l_eq: compare to k_x l_x
            )
            np.testing.assert_allclose(
                k_xx_rest_length_exact(l_x, AREA_M2, k_x, k_y, 0.0, 0.0),
                k_xx_zero_rest(l_x, AREA_M2, k_x, k_y),
                rtol=IDENTITY_RTOL,
            )


@pytest.mark.parametrize("k_x, k_y", STIFFNESS_PAIRS)
@pytest.mark.parametrize("l_x0, l_y0", REST_LENGTHS)
def test_exact_rest_length_stiffness_and_eq6_away_from_equilibrium(k_x, k_y, l_x0, l_y0):
    """-dF/dl_x of eq. 9 by jax.grad; eq. 6 differs from it by 2F(l^4 - A^2)/(l(A^2 + l^4))."""
    l_eq = float(equilibrium_length_rest_length(AREA_M2, k_x, k_y, l_x0, l_y0))
    for l_x in (0.7 * l_eq, 1.3 * l_eq):
        args = (AREA_M2, k_x, k_y, l_x0, l_y0)
        exact = k_xx_rest_length_exact(l_x, *args)
        np.testing.assert_allclose(
            exact, minus_grad(static_force_rest_length, l_x, *args), rtol=DERIVATIVE_RTOL
        )
        force = static_force_rest_length(l_x, *args)
        correction = 2.0 * force * (l_x**4 - AREA_M2**2) / (l_x * (AREA_M2**2 + l_x**4))
        eq6 = k_xx_rest_length(l_x, AREA_M2, k_x, k_y, l_x0)
        np.testing.assert_allclose(eq6 + correction, exact, rtol=IDENTITY_RTOL)


def test_eq6_is_not_the_tangent_stiffness_away_from_equilibrium():
    # Zero rest lengths, k_x = k_y = 10 N/m: l_eq = 10 mm, eq. 4 gives 40 N/m. At 1.3 l_eq,
    # eq. 3 (exact) and eq. 6 differ by the correction term, here tens of percent.
    k = 10.0
    l_x = 1.3 * math.sqrt(AREA_M2)
    exact = float(k_xx_zero_rest(l_x, AREA_M2, k, k))
    eq6 = float(k_xx_rest_length(l_x, AREA_M2, k, k, 0.0))
    r4 = 1.3**4
    np.testing.assert_allclose(
        exact, 2.0 * k * (r4**2 + 8.0 * r4 - 1.0) / (1.0 + r4) ** 2, rtol=IDENTITY_RTOL
    )
    np.testing.assert_allclose(eq6, k * (6.0 * r4 + 2.0) / (1.0 + r4), rtol=IDENTITY_RTOL)
    assert abs(eq6 - exact) / exact > 0.1


def test_equilibrium_solver_vmap_and_implicit_gradient():
    k_x = jnp.asarray([p[0] for p in STIFFNESS_PAIRS])
    k_y = jnp.asarray([p[1] for p in STIFFNESS_PAIRS])
    l_x0 = jnp.asarray([r[0] for r in REST_LENGTHS])
    l_y0 = jnp.asarray([r[1] for r in REST_LENGTHS])
    area = jnp.full((4,), AREA_M2)
    mapped = jax.vmap(equilibrium_length_rest_length)(area, k_x, k_y, l_x0, l_y0)
    broadcast = equilibrium_length_rest_length(area, k_x, k_y, l_x0, l_y0)
    for i in range(4):
        single = equilibrium_length_rest_length(AREA_M2, k_x[i], k_y[i], l_x0[i], l_y0[i])
        np.testing.assert_allclose(mapped[i], single, rtol=IDENTITY_RTOL)
        np.testing.assert_allclose(broadcast[i], single, rtol=IDENTITY_RTOL)

    # Zero rest length: d l_eq / d k_y = l_eq / (4 k_y) from l_eq = sqrt(A) (k_y/k_x)^(1/4).
    def l_eq_of_ky(ky):
        return equilibrium_length_rest_length(AREA_M2, 5.0, ky, 0.0, 0.0)

    ky = 40.0
    np.testing.assert_allclose(
        jax.grad(l_eq_of_ky)(ky), float(l_eq_of_ky(ky)) / (4.0 * ky), rtol=ROOT_RTOL
    )

    # Non-zero rest lengths: implicit gradient against a central finite difference.
    def l_eq_of_kx(kx):
        return equilibrium_length_rest_length(AREA_M2, kx, 60.0, 0.006, 0.006)

    kx, h = 25.0, 25.0e-6
    fd = (float(l_eq_of_kx(kx + h)) - float(l_eq_of_kx(kx - h))) / (2.0 * h)
    np.testing.assert_allclose(jax.grad(l_eq_of_kx)(kx), fd, rtol=FD_RTOL)


def test_series_parallel_by_hand():
    k = jnp.asarray([1.0, 2.0, 3.0, 4.0])
    expected = [
        math.inf,  # clamped base
        1.0 + 2.0,  # first boundary: segment 0 (to the clamp) parallel with segment 1
        1.0 / (1.0 / 1.0 + 1.0 / 2.0) + 3.0,
        1.0 / (1.0 / 2.0 + 1.0 / 3.0) + 4.0,
        1.0 / (1.0 / 3.0 + 1.0 / 4.0),  # free tip: no distal segment
    ]
    np.testing.assert_allclose(k_series_parallel(k), expected, rtol=IDENTITY_RTOL)
    # Uniform chain, batched: 2k, 1.5k inside, k/2 at the tip.
    uniform = k_series_parallel(jnp.asarray([[10.0] * 5, [4.0] * 5]))
    np.testing.assert_allclose(
        uniform[:, 1:], [[20, 15, 15, 15, 5], [8, 6, 6, 6, 2]], rtol=IDENTITY_RTOL
    )
    # One segment: its only boundary is the tip, held by segment 0 alone.
    np.testing.assert_allclose(k_series_parallel(jnp.asarray([7.0]))[1], 7.0, rtol=IDENTITY_RTOL)
