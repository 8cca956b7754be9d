"""Physics tests of the arm model (MODEL.md sections 1-7, 8a): geometry, masses, forces, pressure.

Every test asserts a number against a derivation written next to it. Small
arms (N = 1..4) are used wherever the physics allows; the N = 20 arm only for
the check values MODEL.md prints for it. JAX compiles once per shape, so the
arms are module-scoped fixtures shared between tests.
"""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from octoarm.model import geometry
from octoarm.model.forces import (
    acceleration,
    elastic_energy,
    energies,
    force_breakdown,
    gravity_force,
    static_force,
)
from octoarm.model.layout import DORSAL, VENTRAL, X, Y
from octoarm.model.muscle import HillMuscleLaw, LinearMuscleLaw
from octoarm.model.params import StaticPressureLoad, square_arm, tapered_arm
from octoarm.model.posture import ArmState
from octoarm.sim.schedules import (
    ActivationError,
    ConstantActivation,
    DifferentialBend,
    SigmoidProfile,
    TabulatedActivation,
    TravellingWave,
)
from octoarm.sim.simulate import simulate

# ----------------------------------------------------------------------------- tolerances

# Shoelace areas, their gradients and gamma are sums of a few products of O(1) numbers:
# exact to a few float64 ulps. 1e-14 relative leaves a factor ~50 over eps.
EXACT_RTOL = 1e-14
# Rotating by a non-trivial angle rounds every coordinate (~eps each); areas are
# differences of products of such numbers, so a few eps times (size^2 / area).
RIGID_MOTION_RTOL = 1e-12
# The area is quadratic in q, so a central difference is exact up to round-off:
# eps * |A| / h with h = 1e-6 on O(1) coordinates gives ~2e-10; 1e-8 leaves margin.
FD_STEP = 1e-6
FD_RTOL = 1e-8
# Sums of O(1 N) nodal forces (and torques) that must cancel: each term carries a relative
# rounding error of a few eps after the tridiagonal solve (condition number of the small,
# well-conditioned G M^-1 G^T ~ 1e2), so the residual is ~1e-13 of the largest term.
CANCELLATION_RTOL = 1e-11
# Autodiff gradient of the 16-point Gauss-Legendre elastic energy against the tension:
# the quadrature is exact for the quadratic f_a and the linear law, and accurate to
# ~1e-25 relative for the exponential f_p on the short intervals used here, so only
# round-off remains (~1e-14 of the largest tension); 1e-10 leaves margin.
GRADIENT_RTOL = 1e-10
# jit against eager execution: XLA may fuse and reorder float operations, so the two agree
# to rounding (a few eps amplified by the small pressure solve), not bit for bit.
TRANSFORM_RTOL = 1e-12

# MODEL.md prints check values rounded; a value printed with d decimals is compared to
# half a unit of its last digit.
MM = 1e-3
MM2 = 1e-6
MM3 = 1e-9
MG = 1e-6


def half_unit(decimals: int) -> float:
    """Tolerance of a value printed with ``decimals`` decimals."""
    return 0.5 * 10.0 ** (-decimals)


# MODEL.md 3 prints node masses to 0.1 mg. Three of them (827.848, 553.448 and 401.149 mg
# exactly) appear rounded up (827.9, 553.5, 401.2): rounded twice, via two decimals. Half a
# unit plus 0.01 mg admits exactly this double rounding and nothing coarser.
NODE_MASS_TOL_MG = half_unit(1) + 0.01

MODEL_NODE_MASSES_MG = [
    671.0, 1279.5, 1157.4, 1041.4, 931.6, 827.9, 730.3, 638.8, 553.5, 474.2, 401.2,
    334.2, 273.4, 218.7, 170.1, 127.6, 91.3, 61.1, 37.0, 19.1, 5.8,
]  # fmt: skip


# ----------------------------------------------------------------------------- helpers

# Compiled once per arm layout: jax.jit traces the float parameters, so arms that differ
# only in values (gravity, damping, areas) share one compilation; eager execution would
# compile every primitive for every new shape, which is slower. ``test_jit_equals_no_jit``
# checks that compiling changes nothing. The external force is always passed (zeros when
# unused) so that every call of a layout hits the same compilation.
_breakdown = jax.jit(force_breakdown)
_accel = jax.jit(acceleration)


def breakdown(params, pos, vel, act, external=None):
    return _breakdown(params, pos, vel, act, jnp.zeros_like(pos) if external is None else external)


def accel(params, pos, vel, act, external=None):
    return _accel(params, pos, vel, act, jnp.zeros_like(pos) if external is None else external)


def rotation(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])


def rigid_motion(pos, theta, shift):
    """Rotate node positions (..., 2) by ``theta`` about the origin, then translate."""
    return np.asarray(pos) @ rotation(theta).T + np.asarray(shift)


def perturbed_state(params, seed, amplitude=0.15, speed=0.2, turn=0.3):
    """A non-rest configuration with velocities (m, m/s), deterministic in ``seed``.

    Each node moves by up to ``amplitude`` of the local width, the arm is then turned
    by ``turn`` rad and shifted, and every node gets a random velocity of ``speed`` m/s.
    """
    rng = np.random.default_rng(seed)
    rest = np.asarray(params.rest_positions)
    width = rest[:, DORSAL, Y] - rest[:, VENTRAL, Y]
    pos = rest + amplitude * width[:, None, None] * rng.uniform(-1, 1, rest.shape)
    pos = rigid_motion(pos, turn, [0.003, -0.002])
    vel = speed * rng.uniform(-1, 1, rest.shape)
    return jnp.asarray(pos), jnp.asarray(vel)


def random_activation(params, seed):
    rng = np.random.default_rng(seed)
    return jnp.asarray(rng.uniform(0.1, 0.9, 3 * params.n_segments + 1))


def corner_dot(grads, nodal):
    """G x for a nodal array x (N+1, 2, 2): sum over the four corners of dA_k/dc . x_c."""
    return jnp.sum(grads * geometry.segment_corners(nodal), axis=(-1, -2))


def scale_of(*arrays) -> float:
    return max(float(jnp.max(jnp.abs(a))) for a in arrays)


# ----------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def arm20():
    """The N = 20 tapered reaching arm of MODEL.md 2 with every default."""
    return tapered_arm()


@pytest.fixture(scope="module")
def arm4():
    """A short tapered arm (4 segments of 15 mm, 15 mm to 1 mm wide), clamped, gravity and drag on."""
    return tapered_arm(n_segments=4, length_m=0.06)


@pytest.fixture(scope="module")
def free4():
    """The same arm with the base free, no gravity, no drag and passive viscosity switched on."""
    return tapered_arm(
        n_segments=4,
        length_m=0.06,
        clamp_base=False,
        gravity=0.0,
        c_tan=0.0,
        c_per=0.0,
        muscle_law=HillMuscleLaw(c_visc=0.05),
    )


# ============================================================================ geometry (MODEL.md 1, 2, 5)


def unit_square():
    """One segment: v_0 = (0, 0), v_1 = (1, 0), d_1 = (1, 1), d_0 = (0, 1)."""
    pos = np.zeros((2, 2, 2))
    pos[0, VENTRAL] = (0.0, 0.0)
    pos[1, VENTRAL] = (1.0, 0.0)
    pos[1, DORSAL] = (1.0, 1.0)
    pos[0, DORSAL] = (0.0, 1.0)
    return jnp.asarray(pos)


def test_unit_square_area_and_corner_gradients():
    """Shoelace area 1; dA/dc_j = ((y_j+1 - y_j-1)/2, (x_j-1 - x_j+1)/2) = outward half-diagonals."""
    pos = unit_square()
    np.testing.assert_allclose(geometry.segment_areas(pos), [1.0], rtol=EXACT_RTOL)
    # corners (v_0, v_1, d_1, d_0): each gradient points away from the centre (1/2, 1/2)
    expected = np.array([[[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]]])
    np.testing.assert_allclose(geometry.corner_area_gradients(pos), expected, atol=EXACT_RTOL)
    # the nodal gradient of a rigid translation vanishes: sum of corner gradients is zero
    np.testing.assert_allclose(
        np.sum(geometry.corner_area_gradients(pos), axis=1), 0.0, atol=EXACT_RTOL
    )


def test_hand_built_quadrilateral_area():
    """Corners (0,0), (3,0), (2,2), (0,1): shoelace (0 + 6 + 2 + 0)/2 = 4 exactly."""
    pos = np.zeros((2, 2, 2))
    pos[0, VENTRAL] = (0.0, 0.0)
    pos[1, VENTRAL] = (3.0, 0.0)
    pos[1, DORSAL] = (2.0, 2.0)
    pos[0, DORSAL] = (0.0, 1.0)
    np.testing.assert_allclose(geometry.segment_areas(jnp.asarray(pos)), [4.0], rtol=EXACT_RTOL)
    # mirrored in y the orientation reverses and the signed area is -4
    pos[..., Y] *= -1
    np.testing.assert_allclose(geometry.segment_areas(jnp.asarray(pos)), [-4.0], rtol=EXACT_RTOL)


def closed_form_gradients(pos: np.ndarray) -> np.ndarray:
    """MODEL.md 5.2 written out per segment in plain NumPy (independent of octoarm)."""
    n = pos.shape[0] - 1
    out = np.zeros((n, 4, 2))
    for k in range(n):
        c = [pos[k, VENTRAL], pos[k + 1, VENTRAL], pos[k + 1, DORSAL], pos[k, DORSAL]]
        for j in range(4):
            nxt, prv = c[(j + 1) % 4], c[(j - 1) % 4]
            out[k, j] = ((nxt[1] - prv[1]) / 2, (prv[0] - nxt[0]) / 2)
    return out


def test_corner_gradients_against_closed_form_autodiff_and_finite_differences():
    """At an irregular 3-segment configuration: octoarm's G = MODEL.md 5.2 = jax.grad = central FD."""
    rng = np.random.default_rng(7)
    pos = np.zeros((4, 2, 2))
    pos[:, VENTRAL] = np.stack([np.arange(4.0), -0.5 * np.ones(4)], axis=1)
    pos[:, DORSAL] = np.stack([np.arange(4.0), 0.5 * np.ones(4)], axis=1)
    pos = pos + 0.2 * rng.uniform(-1, 1, pos.shape)
    grads = np.asarray(geometry.corner_area_gradients(jnp.asarray(pos)))
    np.testing.assert_allclose(grads, closed_form_gradients(pos), rtol=EXACT_RTOL, atol=EXACT_RTOL)

    # scatter the per-segment corner gradients onto the nodes: row k of G as a nodal array
    rows = np.stack(
        [
            np.asarray(
                geometry.scatter_corners(jnp.asarray(grads * (np.arange(3) == k)[:, None, None]))
            )
            for k in range(3)
        ]
    )
    jac = np.asarray(jax.jacfwd(geometry.segment_areas)(jnp.asarray(pos)))  # (N, N+1, 2, 2)
    np.testing.assert_allclose(jac, rows, rtol=EXACT_RTOL, atol=EXACT_RTOL)

    area_of = jax.jit(geometry.segment_areas)
    fd = np.zeros_like(jac)
    for idx in np.ndindex(pos.shape):
        plus, minus = pos.copy(), pos.copy()
        plus[idx] += FD_STEP
        minus[idx] -= FD_STEP
        fd[(slice(None),) + idx] = (np.asarray(area_of(plus)) - np.asarray(area_of(minus))) / (
            2 * FD_STEP
        )
    np.testing.assert_allclose(fd, rows, rtol=0, atol=FD_RTOL)


def test_gamma_of_a_rigid_rotation_is_minus_two_omega_squared_area(arm4):
    """Rigid rotation at w about any centre, plus any translation u: v_j = w J (x_j - c) + u.

    The velocity polygon is the position polygon turned by 90 deg and scaled by w (the
    u terms cancel around the closed polygon), so sum_j (xd_j yd_j+1 - xd_j+1 yd_j) =
    2 w^2 A and gamma = -2 w^2 A. Consistency (MODEL.md 5.3): A is constant, dA/dt = G qd
    = 0, and the centripetal acceleration qdd_j = -w^2 (x_j - c) gives G qdd = gamma,
    since G x = 2 A for A homogeneous of degree 2.
    """
    pos, _ = perturbed_state(arm4, seed=1)
    omega = 3.7  # rad/s
    centre = jnp.array([0.01, -0.02])
    u = jnp.array([0.4, -0.25])
    rel = pos - centre
    vel = omega * jnp.stack([-rel[..., 1], rel[..., 0]], axis=-1) + u
    area = geometry.segment_areas(pos)
    np.testing.assert_allclose(geometry.area_gamma(vel), -2 * omega**2 * area, rtol=EXACT_RTOL)
    grads = geometry.corner_area_gradients(pos)
    rate_scale = float(
        jnp.max(jnp.sum(jnp.abs(grads * geometry.segment_corners(vel)), axis=(-1, -2)))
    )
    assert float(jnp.max(jnp.abs(geometry.area_rates(pos, vel)))) <= EXACT_RTOL * rate_scale
    np.testing.assert_allclose(
        corner_dot(grads, -(omega**2) * rel), -2 * omega**2 * area, rtol=EXACT_RTOL
    )


@pytest.mark.parametrize(
    "theta, shift", [(0.7, (0.1, -0.3)), (-2.9, (5.0, 2.0)), (math.pi, (0.0, 0.0))]
)
def test_areas_invariant_under_rigid_motions(arm4, theta, shift):
    """Rotations and translations preserve every signed area; a reflection flips its sign."""
    pos, _ = perturbed_state(arm4, seed=2)
    area = geometry.segment_areas(pos)
    moved = jnp.asarray(rigid_motion(pos, theta, shift))
    scale = float(jnp.max(jnp.abs(moved))) ** 2 / float(jnp.min(jnp.abs(area)))
    np.testing.assert_allclose(geometry.segment_areas(moved), area, rtol=RIGID_MOTION_RTOL * scale)
    mirrored = moved.at[..., Y].multiply(-1.0)
    np.testing.assert_allclose(
        geometry.segment_areas(mirrored), -area, rtol=RIGID_MOTION_RTOL * scale
    )


def test_rest_areas_are_the_trapezoids(arm4):
    """MODEL.md 2: rest area A_k0 = l (w_k + w_k+1)/2, and the shoelace of the rest shape equals it."""
    l = 0.015
    w = np.linspace(0.015, 0.001, 5)
    expected = l * (w[:-1] + w[1:]) / 2
    np.testing.assert_allclose(arm4.rest_area, expected, rtol=EXACT_RTOL)
    np.testing.assert_allclose(
        geometry.segment_areas(arm4.rest_positions), expected, rtol=EXACT_RTOL
    )


@pytest.mark.parametrize("theta", [0.0, 0.4, -2.2])
def test_boundary_tangents_and_axes_of_a_straight_arm(arm4, theta):
    """A straight arm turned by theta: every boundary tangent and segment axis is (cos, sin) theta.

    The centreline points are c_i = (v_i + d_i)/2 = R(theta) (x_i, 0) (MODEL.md 10).
    """
    pos = jnp.asarray(rigid_motion(arm4.rest_positions, theta, (0.0, 0.0)))
    direction = np.array([math.cos(theta), math.sin(theta)])
    np.testing.assert_allclose(
        geometry.boundary_tangents(pos), np.tile(direction, (5, 1)), atol=EXACT_RTOL
    )
    np.testing.assert_allclose(
        geometry.segment_axes(pos), np.tile(direction, (4, 1)), atol=EXACT_RTOL
    )
    x = np.linspace(0.0, 0.06, 5)
    np.testing.assert_allclose(
        geometry.centreline(pos), x[:, None] * direction[None, :], atol=EXACT_RTOL
    )


# ============================================================================ MODEL.md check values


def test_model_md_node_masses(arm20):
    """MODEL.md 3: m(v_i) = m(d_i) = rho_arm (V_i-1 + V_i)/4, printed for N = 20 in mg."""
    masses = np.asarray(arm20.node_mass)
    np.testing.assert_array_equal(masses[:, VENTRAL], masses[:, DORSAL])
    np.testing.assert_allclose(
        masses[:, VENTRAL] / MG, MODEL_NODE_MASSES_MG, rtol=0, atol=NODE_MASS_TOL_MG
    )


def test_model_md_segment_check_values(arm20):
    """MODEL.md 2: A_00 = 175.8, A_19,0 = 16.2 mm^2; V_0 = 2576, V_19 = 22.4 mm^3; d_0, d_19."""
    area = np.asarray(arm20.rest_area) / MM2
    vol = np.asarray(arm20.segment_volume) / MM3
    depth = np.asarray(arm20.segment_depth) / MM
    assert abs(area[0] - 175.8) <= half_unit(1)
    assert abs(area[19] - 16.2) <= half_unit(1)
    assert abs(vol[0] - 2576) <= half_unit(0)
    assert abs(vol[19] - 22.4) <= half_unit(1)
    assert abs(depth[0] - 14.65) <= half_unit(2)
    assert abs(depth[19] - 1.38) <= half_unit(2)


def test_model_md_muscle_areas(arm20):
    """MODEL.md 4.4: A_long,0 = 107.3, A_long,19 = 0.932; A_T,0 = 90, A_T,10 = 96, A_T,20 = 6 mm^2.

    Also F_max = sigma_max A (8.59 N, 74.5 mN, 7.2 N, 7.68 N, 0.48 N) and rest/optimal lengths.
    """
    n = 20
    a = np.asarray(arm20.muscle_area) / MM2
    sigma_max = arm20.muscle_law.sigma_max
    for k in (0, 19):  # ventral and dorsal longitudinal muscles of a segment share the area
        assert a[k] == a[n + k]
    assert abs(a[0] - 107.3) <= half_unit(1)
    assert abs(a[19] - 0.932) <= half_unit(3)
    assert abs(a[2 * n] - 90) <= half_unit(0)
    assert abs(a[2 * n + 10] - 96) <= half_unit(0)
    assert abs(a[3 * n] - 6) <= half_unit(0)
    f_max = sigma_max * a * MM2
    assert abs(f_max[0] - 8.59) <= half_unit(2)
    assert abs(f_max[19] / 1e-3 - 74.5) <= half_unit(1)
    assert abs(f_max[2 * n] - 7.2) <= half_unit(1)
    assert abs(f_max[2 * n + 10] - 7.68) <= half_unit(2)
    assert abs(f_max[3 * n] - 0.48) <= half_unit(2)
    # rest length = the muscle's length in the rest shape and l_m = l_r / 0.8, so that
    # lambda = 0.8 exactly at rest (MODEL.md 4.4); the longitudinal sides of the tapered
    # arm slope by (w_k - w_k+1)/2 = 0.35 mm over l = 12 mm, so l_r = l (1 + 4.3e-4)
    rest = np.asarray(arm20.rest_positions)
    v, d = rest[:, VENTRAL], rest[:, DORSAL]
    lengths = np.concatenate(
        [
            np.linalg.norm(np.diff(v, axis=0), axis=-1),
            np.linalg.norm(np.diff(d, axis=0), axis=-1),
            np.linalg.norm(d - v, axis=-1),
        ]
    )
    np.testing.assert_allclose(lengths / arm20.muscle_optimal_length, 0.8, rtol=EXACT_RTOL)
    slope = 0.5 * (0.015 - 0.001) / n
    np.testing.assert_allclose(
        arm20.muscle_rest_length[: 2 * n], math.hypot(0.012, slope), rtol=EXACT_RTOL
    )
    np.testing.assert_allclose(
        arm20.muscle_rest_length[2 * n :], np.linspace(0.015, 0.001, 21), rtol=EXACT_RTOL
    )


@pytest.mark.parametrize("n_segments", [20, 5, 1])
def test_total_volume_mass_and_net_weight(n_segments):
    """MODEL.md 2, 6.1: V = L (w_0^2 + w_0 w_N + w_N^2)/3 = 19.28 cm^3, M = 20.09 g, 3.78 mN, any N.

    The frustum volumes of a linear taper add up to the whole frustum for every N; the net
    weight is (rho_arm - rho_sea) V g = 20 * 19.28e-6 * 9.81 N along -y.
    """
    arm = tapered_arm(n_segments=n_segments)
    total_volume = 0.24 * (0.015**2 + 0.015 * 0.001 + 0.001**2) / 3
    np.testing.assert_allclose(float(jnp.sum(arm.segment_volume)), total_volume, rtol=EXACT_RTOL)
    assert abs(total_volume / 1e-6 - 19.28) <= half_unit(2)
    mass = float(jnp.sum(arm.node_mass))
    np.testing.assert_allclose(mass, 1042.0 * total_volume, rtol=EXACT_RTOL)
    assert abs(mass / 1e-3 - 20.09) <= half_unit(2)
    f = np.asarray(gravity_force(arm))
    np.testing.assert_array_equal(f[..., X], 0.0)
    weight = -float(np.sum(f[..., Y]))
    np.testing.assert_allclose(weight, 20.0 * total_volume * 9.81, rtol=EXACT_RTOL)
    assert abs(weight / 1e-3 - 3.78) <= half_unit(2)


# ============================================================================ forces against energies


@pytest.mark.parametrize("law", [HillMuscleLaw(), LinearMuscleLaw()], ids=["hill", "linear"])
def test_muscle_elastic_force_is_minus_gradient_of_elastic_energy(law):
    """f_elastic = -dE/dq, E = sum over muscles of the integral of the static tension from l_m.

    Node 1 of a muscle feels +T e, node 2 -T e, and dl/dx_1 = -e, dl/dx_2 = +e, so
    -dE/dx = T(l) (+e, -e). The configuration stretches the longitudinal muscles past
    l_m (lambda ~ 1.1) so that the passive curve f_p contributes, and keeps every lambda
    inside (0.4, 1.6), where the placeholder curves are smooth.
    """
    arm = tapered_arm(n_segments=4, length_m=0.06, muscle_law=law)
    rest = np.asarray(arm.rest_positions)
    width = rest[:, DORSAL, Y] - rest[:, VENTRAL, Y]
    pos = rest.copy()
    pos[..., X] *= 1.38  # 0.8 * 1.38 = 1.10 l_m for the longitudinal muscles
    # nodes moved by up to 3 % of the local width: transverse lambda within 0.8 (1 +- 0.06)
    pos = pos + 0.03 * width[:, None, None] * np.random.default_rng(3).uniform(-1, 1, pos.shape)
    pos = jnp.asarray(rigid_motion(pos, 0.5, (0.01, 0.0)))
    act = random_activation(arm, seed=4)
    fb = breakdown(arm, pos, jnp.zeros_like(pos), act)
    lam = np.asarray(fb.muscles.length / arm.muscle_optimal_length)
    assert lam.max() > 1.05 and lam.min() > 0.45 and lam.max() < 1.55  # premise of the test
    if isinstance(law, HillMuscleLaw):
        # f_p(1.1) = (e^(4 * 0.1/0.6) - 1)/(e^4 - 1) = 0.018: the passive curve is engaged
        assert float(jnp.max(arm.muscle_law.curves.passive(jnp.asarray(lam)))) > 0.01
    grad = jax.jit(jax.grad(lambda q: elastic_energy(arm, q, act)))(pos)
    scale = scale_of(fb.muscle_elastic)
    np.testing.assert_allclose(-grad, fb.muscle_elastic, rtol=0, atol=GRADIENT_RTOL * scale)


def test_gravity_is_minus_gradient_of_potential(arm4):
    """f_g = -dU/dq with U = sum_n (rho_arm - rho_sea)(m_n/rho_arm) g y_n (MODEL.md 6.1)."""
    pos, vel = perturbed_state(arm4, seed=5)
    act = random_activation(arm4, seed=5)
    grad = jax.jit(jax.grad(lambda q: energies(arm4, q, vel, act)["gravitational"]))(pos)
    fb = breakdown(arm4, pos, vel, act)
    np.testing.assert_allclose(-grad, fb.gravity, rtol=EXACT_RTOL, atol=0)
    assert float(jnp.min(-fb.gravity[..., Y])) > 0  # and it points down for every node


def test_kinetic_energy(arm4):
    """T = sum_n m_n |v_n|^2 / 2 with the node masses of MODEL.md 3."""
    pos, vel = perturbed_state(arm4, seed=6)
    act = random_activation(arm4, seed=6)
    expected = 0.5 * np.sum(np.asarray(arm4.node_mass)[..., None] * np.asarray(vel) ** 2)
    kinetic = jax.jit(lambda q, v, a: energies(arm4, q, v, a)["kinetic"])(pos, vel, act)
    np.testing.assert_allclose(kinetic, expected, rtol=EXACT_RTOL)


# ============================================================================ internal forces


@pytest.mark.parametrize("seed", [11, 12])
def test_internal_forces_have_no_net_force_or_torque(free4, seed):
    """Muscles act in equal and opposite pairs along their line; pressure forces p_k grad A_k.

    A_k is invariant under translations and rotations, so sum_j grad_j A = 0 and
    sum_j x_j x grad_j A = 0: each pressure part (including the pressure's response to an
    external probe force) has zero net force and torque. With the base free, no gravity
    and no drag, the total force minus the external force is therefore zero and so is its
    torque about the origin, at any configuration and velocity.
    """
    pos, vel = perturbed_state(free4, seed=seed, speed=0.5)
    act = random_activation(free4, seed=seed)
    external = jnp.zeros_like(pos).at[2, DORSAL].set(jnp.array([0.003, -0.01]))
    fb = breakdown(free4, pos, vel, act, external)
    parts = {
        "muscle_elastic": fb.muscle_elastic,
        "muscle_damping": fb.muscle_damping,
        "pressure_static": fb.pressure_static,
        "pressure_external": fb.pressure_external,
        "pressure_dynamic": fb.pressure_dynamic,
        "pressure_baumgarte": fb.pressure_baumgarte,
    }
    for name, f in parts.items():  # premise: every part is present
        assert float(jnp.max(jnp.abs(f))) > 1e-4, name
    np.testing.assert_array_equal(fb.gravity, 0.0)
    np.testing.assert_array_equal(fb.drag, 0.0)
    lever = float(jnp.max(jnp.abs(pos)))
    # the external probe force is the only non-internal part: the total minus it is internal
    for name, f in list(parts.items()) + [("total - external", fb.total() - external)]:
        scale = scale_of(*parts.values())
        net = np.asarray(jnp.sum(f, axis=(0, 1)))
        torque = float(jnp.sum(pos[..., X] * f[..., Y] - pos[..., Y] * f[..., X]))
        assert np.all(np.abs(net) <= CANCELLATION_RTOL * scale), (name, net)
        assert abs(torque) <= CANCELLATION_RTOL * scale * lever, (name, torque)


# ============================================================================ the constraint (MODEL.md 5)


@pytest.mark.parametrize("arm_name", ["arm4", "free4"])
@pytest.mark.parametrize("seed", [21, 22, 23])
def test_accelerations_satisfy_the_stabilised_constraint(request, arm_name, seed):
    """G qdd = gamma - 2 zeta omega G qd - omega^2 (A - A_0) for the returned accelerations.

    MODEL.md 5.3 and 5.5: the pressure is solved for exactly this right-hand side, and the
    clamped base nodes have zero acceleration (MODEL.md 7) while keeping their place in G.
    """
    arm = request.getfixturevalue(arm_name)
    pos, vel = perturbed_state(arm, seed=seed, speed=0.5)
    act = random_activation(arm, seed=seed)
    external = 1e-2 * jnp.asarray(np.random.default_rng(seed).normal(size=pos.shape))
    qdd = accel(arm, pos, vel, act, external)
    grads = geometry.corner_area_gradients(pos)
    zeta, omega = arm.baumgarte_zeta, arm.baumgarte_omega
    gamma = geometry.area_gamma(vel)
    baumgarte = -2 * zeta * omega * corner_dot(grads, vel) - omega**2 * (
        geometry.segment_areas(pos) - arm.rest_area
    )
    lhs = corner_dot(grads, qdd)
    # each term of the right-hand side, and G qdd itself, is a sum of |g| |qdd| products
    scale = float(
        jnp.max(jnp.sum(jnp.abs(grads) * jnp.abs(geometry.segment_corners(qdd)), axis=(-1, -2)))
    )
    scale = max(scale, scale_of(gamma, baumgarte))
    np.testing.assert_allclose(lhs, gamma + baumgarte, rtol=0, atol=CANCELLATION_RTOL * scale)
    assert float(jnp.max(jnp.abs(gamma + baumgarte))) > 1e3 * CANCELLATION_RTOL * scale
    if arm.clamp_base:
        np.testing.assert_array_equal(qdd[0], 0.0)


def test_rest_arm_without_gravity_stays_at_rest():
    """The straight rest arm, zero activation, no gravity, at rest: no force, no pressure.

    Active tension a f_a = 0, passive f_p(0.8) = 0, no drag at zero speed, gamma = 0: the
    muscle, static and dynamic pressure forces vanish exactly. Only the Baumgarte term
    answers the rounding of the rest areas (|A - A_0| ~ eps A_0), which accelerates a node
    by at most ~omega^2 |A - A_0| / |grad A|.
    """
    arm = tapered_arm(n_segments=4, length_m=0.06, gravity=0.0)
    zero = jnp.zeros_like(arm.rest_positions)
    fb = breakdown(arm, arm.rest_positions, zero, jnp.zeros(13))
    for f in (
        fb.muscle_elastic,
        fb.muscle_damping,
        fb.drag,
        fb.gravity,
        fb.pressure_static,
        fb.pressure_dynamic,
    ):
        np.testing.assert_array_equal(f, 0.0)
    qdd = accel(arm, arm.rest_positions, zero, jnp.zeros(13))
    rounding = float(jnp.max(jnp.abs(geometry.segment_areas(arm.rest_positions) - arm.rest_area)))
    grad_min = float(
        jnp.min(jnp.linalg.norm(geometry.corner_area_gradients(arm.rest_positions), axis=-1))
    )
    # factor 10: the tridiagonal solve spreads a segment's correction to its neighbours
    assert float(jnp.max(jnp.abs(qdd))) <= 10 * arm.baumgarte_omega**2 * rounding / grad_min


# ============================================================================ static forces


@pytest.mark.parametrize("load", list(StaticPressureLoad), ids=lambda m: m.value)
def test_static_breakdown_does_not_depend_on_velocities(load):
    """ForceBreakdown.static() (STIFFNESS.md 1) at velocities scaled by 0, 1 and 7.

    Static = muscle elastic + gravity + static pressure (+ the pressure's response to the
    external force with ``StaticPressureLoad.WITH_EXTERNAL``); none depends on qd. The
    total does (drag, f_v, gamma), which the test checks too, so that a velocity leaking
    into the static part cannot hide. With ``CONFIGURATION_ONLY`` the static force is also
    independent of the external force.
    """
    arm = tapered_arm(n_segments=4, length_m=0.06, static_pressure_load=load)
    pos, vel = perturbed_state(arm, seed=31, speed=0.3)
    act = random_activation(arm, seed=31)
    external = jnp.zeros_like(pos).at[-1, DORSAL, Y].set(0.01)
    out = {s: breakdown(arm, pos, s * vel, act, external) for s in (0.0, 1.0, 7.0)}
    ref = out[0.0].static()
    scale = scale_of(ref)
    for s in (1.0, 7.0):
        np.testing.assert_allclose(out[s].static(), ref, rtol=0, atol=EXACT_RTOL * scale)
        np.testing.assert_allclose(out[s].p_static, out[0.0].p_static, rtol=EXACT_RTOL)
        assert float(jnp.max(jnp.abs(out[s].total() - out[0.0].total()))) > 1e-3 * scale
    np.testing.assert_allclose(
        static_force(arm, pos, act, external), ref, rtol=0, atol=EXACT_RTOL * scale
    )
    fb = out[0.0]
    with_external = fb.muscle_elastic + fb.gravity + fb.pressure_static + fb.pressure_external
    without = fb.muscle_elastic + fb.gravity + fb.pressure_static
    assert float(jnp.max(jnp.abs(fb.pressure_external))) > 1e-4  # premise: it matters
    expected = with_external if load is StaticPressureLoad.WITH_EXTERNAL else without
    np.testing.assert_allclose(ref, expected, rtol=0, atol=EXACT_RTOL * scale)


# ============================================================================ single segment, H12 Appendix A
#
# H12 (Held, Yekutieli & Flash 2012, App. A; MODEL.md 5.4) studies a rectangle l_x by l_y
# with four masses m and zero-rest-length springs: two of stiffness k_x along l_x and two of
# k_y along l_y. Its "x" is the transverse direction (its k_x are the transverse muscles,
# l_x0 in App. B is "the rest length of the transverse muscles"). In octoarm's frame
# (arm along +x, dorsal +y) the same segment is
#
#     v_0 = (0, -l_x/2), v_1 = (l_y, -l_x/2), d_1 = (l_y, l_x/2), d_0 = (0, l_x/2),
#
# l_x = width (transverse muscles, boundaries 0 and 1), l_y = segment length (ventral and
# dorsal longitudinal muscles), and H12's "right mass pair" (+l_x/2) is the dorsal pair,
# its x-force octoarm's y-force on d_0 and d_1.
#
# Derivation with octoarm's conventions: corner v_0 has grad A = (-l_x/2, -l_y/2) and feels
# the muscle force (k_y l_y, k_x l_x); every corner alike, so G M^-1 f = -2 l_x l_y (k_x+k_y)/m,
# G M^-1 G^T = (l_x^2 + l_y^2)/m and
#
#     p_static = -(G M^-1 G^T)^-1 G M^-1 f = 2 l_x l_y (k_x + k_y) / (l_x^2 + l_y^2),
#
# H12's eq. 8 without the velocity term, with the same sign: p > 0 pushes outward (the nodal
# pressure force is p grad A, H12's C p with C = G^T). The velocity term: the corner
# velocities (+-l_yd/2, +-l_xd/2) span a rectangle of area l_xd l_yd, so gamma = -2 l_xd l_yd
# and p_dynamic = m gamma / (l_x^2 + l_y^2). The dorsal pair feels
# -2 k_x l_x + l_y p_static, which with l_y = A/l_x is H12's
# F = 2 l_x (-k_x l_x^4 + k_y A^2)/(A^2 + l_x^4); by the x <-> y symmetry the distal pair
# feels 2 l_y (-k_y l_y^4 + k_x A^2)/(A^2 + l_y^4) along +x. Zero at l_x = sqrt(A)(k_y/k_x)^(1/4).

HELD_AREA = 1e-4  # m^2: the 10 x 10 mm rest square
HELD_KX = 40.0  # N/m, transverse
HELD_KY = 10.0  # N/m, longitudinal
HELD_MASS = 1e-4  # kg per node
HELD_MODULI = (2.0, 6.0, 0.5)  # T_p, T_a (N/m^2), activation: T_p + a T_a = 5 N/m^2
# Muscle damping alpha_0 (N s/m^2): divided by T_p + a T_a it is a 0.2 ms time constant;
# with k_xx_eq = 8 k_x k_y/(k_x + k_y) = 64 N/m and m = 0.1 g the segment rings at
# ~800 rad/s and the damping removes it in a few ms.
HELD_DAMPING = 1e-3
HELD_L_EQ = math.sqrt(HELD_AREA) * (HELD_KY / HELD_KX) ** 0.25  # 7.07 mm


def held_segment(damping: float):
    """One free segment with zero-rest-length linear springs k_x (transverse), k_y (longitudinal)."""
    t_p, t_a, a = HELD_MODULI
    law = LinearMuscleLaw(
        active_modulus=t_a,
        passive_modulus=t_p,
        damping_coefficient=damping,
        zero_force_fraction=0.0,
    )
    arm = square_arm(1, 0.01, clamp_base=False, gravity=0.0, c_tan=0.0, c_per=0.0, muscle_law=law)
    # stiffness k = (A_m / l_r)(T_p + a T_a): A_m = k l_r / (T_p + a T_a), l_r = 10 mm for all four
    modulus = t_p + a * t_a
    k = np.array([HELD_KY, HELD_KY, HELD_KX, HELD_KX])  # ventral, dorsal, transverse 0, 1
    arm = eqx.tree_at(lambda p: p.muscle_area, arm, jnp.asarray(k * 0.01 / modulus))
    arm = eqx.tree_at(lambda p: p.node_mass, arm, jnp.full((2, 2), HELD_MASS))
    return arm


HELD_ACTIVATION = jnp.full(4, HELD_MODULI[2])


def held_rectangle(l_x: float, l_y: float, l_xd: float = 0.0, l_yd: float = 0.0):
    pos = np.zeros((2, 2, 2))
    vel = np.zeros((2, 2, 2))
    for i, side, sx, sy in (
        (0, VENTRAL, -1, -1),
        (1, VENTRAL, 1, -1),
        (1, DORSAL, 1, 1),
        (0, DORSAL, -1, 1),
    ):
        pos[i, side] = (l_y * (1 + sx) / 2, sy * l_x / 2)
        vel[i, side] = (sx * l_yd / 2, sy * l_xd / 2)
    return jnp.asarray(pos), jnp.asarray(vel)


@pytest.fixture(scope="module")
def held_arm():
    return held_segment(HELD_DAMPING)


@pytest.mark.parametrize("ratio", [0.6, 0.85, 1.0, 1.3, 1.7])
def test_single_segment_static_pressure_and_force_h12(held_arm, ratio):
    """p_static = (m/(l_x^2+l_y^2))(l_x l_y/m)(2k_x+2k_y) and F = 2 l_x(-k_x l_x^4+k_y A^2)/(A^2+l_x^4)."""
    kx, ky, a_ = HELD_KX, HELD_KY, HELD_AREA
    l_x = ratio * HELD_L_EQ
    l_y = a_ / l_x
    pos, vel = held_rectangle(l_x, l_y, l_xd=0.3, l_yd=-0.2)
    fb = breakdown(held_arm, pos, vel, HELD_ACTIVATION)
    # the muscles are the springs: tension k l (static) for zero rest length
    np.testing.assert_allclose(
        fb.muscles.tension_static, [ky * l_y, ky * l_y, kx * l_x, kx * l_x], rtol=EXACT_RTOL
    )
    m = HELD_MASS
    p_expected = (m / (l_x**2 + l_y**2)) * (l_x * l_y / m) * (2 * kx + 2 * ky)
    np.testing.assert_allclose(fb.p_static, [p_expected], rtol=EXACT_RTOL)
    static = fb.static()
    f_dorsal = float(jnp.sum(static[:, DORSAL, Y]))
    f_expected = 2 * l_x * (-kx * l_x**4 + ky * a_**2) / (a_**2 + l_x**4)
    force_scale = kx * l_x + ky * l_y
    assert abs(f_dorsal - f_expected) <= EXACT_RTOL * 10 * force_scale
    assert abs(float(jnp.sum(static[:, VENTRAL, Y])) + f_expected) <= EXACT_RTOL * 10 * force_scale
    f_distal = float(jnp.sum(static[1, :, X]))
    f_distal_expected = 2 * l_y * (-ky * l_y**4 + kx * a_**2) / (a_**2 + l_y**4)
    assert abs(f_distal - f_distal_expected) <= EXACT_RTOL * 10 * force_scale
    if ratio == 1.0:  # the equilibrium of App. A
        assert abs(f_dorsal) <= EXACT_RTOL * 10 * force_scale


def test_single_segment_dynamic_pressure_h12():
    """H12 eq. 8 in full (no muscle damping): p = (m/(l_x^2+l_y^2))[-2 l_xd l_yd + (l_x l_y/m)(2k_x+2k_y)].

    The velocities (l_xd, l_yd) = (0.3, 0.5) m/s violate dA/dt = 0, which the Baumgarte
    part of the pressure answers separately (MODEL.md 5.5): p_static + p_dynamic is H12's p.
    """
    arm = held_segment(damping=0.0)
    kx, ky, m = HELD_KX, HELD_KY, HELD_MASS
    l_x, l_y, l_xd, l_yd = 0.008, 0.0125, 0.3, 0.5
    pos, vel = held_rectangle(l_x, l_y, l_xd, l_yd)
    fb = breakdown(arm, pos, vel, HELD_ACTIVATION)
    np.testing.assert_allclose(geometry.area_gamma(vel), [-2 * l_xd * l_yd], rtol=EXACT_RTOL)
    expected = (m / (l_x**2 + l_y**2)) * (-2 * l_xd * l_yd + (l_x * l_y / m) * (2 * kx + 2 * ky))
    np.testing.assert_allclose(fb.p_static + fb.p_dynamic, [expected], rtol=EXACT_RTOL)
    np.testing.assert_array_equal(fb.muscle_damping, 0.0)


# Relaxation. With the same damping-to-stiffness ratio tau = alpha_0/(T_p + a T_a) in every
# muscle, the Rayleigh dissipation is tau (k_x l_xd^2 + k_y l_yd^2) (x2), and along the
# constraint (l_yd = -A l_xd / l_x^2, effective mass m (1 + k_x/k_y) at equilibrium) the
# l_x mode has stiffness k_xx_eq = 8 k_x k_y/(k_x + k_y) = 64 N/m on mass m (H12 eq. 4):
# omega = 800 rad/s and decay rate 2 tau k_x / (m (1 + k_x/k_y)) = 480 1/s for tau = 3 ms.
HELD_RELAX_DAMPING = 1.5e-2  # alpha_0, N s/m^2: tau = 3 ms, damping ratio ~0.6
HELD_RELAX_START = 1.15  # initial width / l_x,eq: small enough that no tension reaches 0
# After 0.1 s the initial 1 mm offset is down by e^-48; what remains is the integration
# error (rtol 1e-6, atol 1e-9 m on ~10 mm) and the Baumgarte area drift (< 1e-6 relative,
# which moves l_x by half as much): 1e-5 relative leaves margin.
RELAXED_RTOL = 1e-5
RELAXED_SPEED_ATOL = 1e-6  # m/s, against a peak speed ~0.4 m/s


def test_single_segment_relaxes_to_h12_equilibrium():
    """A free damped segment started as a rectangle 15 % wider than equilibrium (same area,
    at rest) settles into l_x = sqrt(A)(k_y/k_x)^(1/4) = 7.07 mm wide and A/l_x = 14.1 mm
    long (H12 App. A, zero rest length), ventral and dorsal alike."""
    arm = held_segment(HELD_RELAX_DAMPING)
    l_x0 = HELD_RELAX_START * HELD_L_EQ
    pos0, vel0 = held_rectangle(l_x0, HELD_AREA / l_x0)
    times = np.linspace(0.0, 0.1, 11)
    traj = simulate(arm, ArmState(pos0, vel0), HELD_ACTIVATION, times, progress=False)
    assert float(jnp.min(traj.forces.muscles.tension)) > 0  # the F >= 0 clip never acts
    pos = np.asarray(traj.positions[-1])
    width = np.linalg.norm(pos[:, DORSAL] - pos[:, VENTRAL], axis=-1)
    length = np.linalg.norm(pos[1] - pos[0], axis=-1)
    np.testing.assert_allclose(width, HELD_L_EQ, rtol=RELAXED_RTOL)
    np.testing.assert_allclose(length, HELD_AREA / HELD_L_EQ, rtol=RELAXED_RTOL)
    assert float(np.max(np.abs(traj.velocities[-1]))) <= RELAXED_SPEED_ATOL
    assert abs(l_x0 - HELD_L_EQ) > 0.1 * HELD_L_EQ  # premise: it started well off equilibrium
    assert traj.max_area_error < 1e-6  # MODEL.md 5.5


# ============================================================================ transforms


def _states_batch(params, seeds):
    states = [perturbed_state(params, seed=s, speed=0.4) for s in seeds]
    return jnp.stack([s[0] for s in states]), jnp.stack([s[1] for s in states])


def test_vmap_of_force_breakdown_equals_a_loop(arm4):
    pos, vel = _states_batch(arm4, [41, 42, 43])
    act = jnp.stack([random_activation(arm4, s) for s in (41, 42, 43)])
    batched = jax.jit(jax.vmap(lambda q, v, a: force_breakdown(arm4, q, v, a)))(pos, vel, act)
    for b in range(3):
        single = breakdown(arm4, pos[b], vel[b], act[b])
        for leaf_b, leaf in zip(jax.tree.leaves(batched), jax.tree.leaves(single)):
            scale = max(float(jnp.max(jnp.abs(leaf))), 1e-300)
            np.testing.assert_allclose(leaf_b[b], leaf, rtol=0, atol=TRANSFORM_RTOL * scale)


def test_jit_equals_no_jit(arm4):
    pos, vel = perturbed_state(arm4, seed=44, speed=0.4)
    act = random_activation(arm4, 44)
    eager = force_breakdown(arm4, pos, vel, act)
    compiled = breakdown(arm4, pos, vel, act)  # external = zeros, the same as None
    for leaf_j, leaf in zip(jax.tree.leaves(compiled), jax.tree.leaves(eager)):
        scale = max(float(jnp.max(jnp.abs(leaf))), 1e-300)
        np.testing.assert_allclose(leaf_j, leaf, rtol=0, atol=TRANSFORM_RTOL * scale)


# ============================================================================ bad input


def test_negative_length_names_field_and_value():
    with pytest.raises(ValueError, match=r"length_m.*-1"):
        tapered_arm(length_m=-1)


def test_zero_segments_rejected():
    with pytest.raises(ValueError, match=r"n_segments.*0"):
        tapered_arm(n_segments=0)
    with pytest.raises(ValueError, match=r"n_segments.*0"):
        square_arm(n_segments=0)


def test_wave_amplitude_above_one_names_a_max(arm4):
    with pytest.raises(ActivationError, match=r"a_max.*1\.2"):
        TravellingWave.build(arm4, a_max=1.2)


def test_constant_activation_out_of_range_names_the_muscle(arm4):
    values = np.full(13, 0.5)
    values[7] = 1.5
    with pytest.raises(ActivationError, match=r"muscle 7\b.*1\.5"):
        ConstantActivation.build(arm4, values)


def test_differential_bend_negative_transverse(arm4):
    with pytest.raises(ActivationError, match=r"transverse.*-0\.1"):
        DifferentialBend.build(arm4, dorsal=0.6, ventral=0.4, transverse=-0.1)


def test_kernel_form_is_the_same_function_of_time(arm4):
    """simulate integrates wave and constant schedules as one SigmoidProfile type: same a(t), a'(t).

    The constants exactly (amplitude 0); the waves to rounding (1e-14: the
    wave's float parameters are compile-time constants that XLA folds, the
    profile's are arrays).
    """
    times = jnp.linspace(-0.1, 1.6, 341)
    cases = [
        (TravellingWave.build(arm4), False),  # to rounding: XLA folds the wave's constants
        (TravellingWave.build(arm4, a_max=0.7, tau_s=0.05, t0_s=0.2, travel_time_s=0.5,
                              gain_dorsal=0.3), False),
        (ConstantActivation.build(arm4, np.linspace(0.0, 1.0, 13)), True),
        (DifferentialBend.build(arm4, dorsal=0.6, ventral=0.4), True),
    ]
    for schedule, exact in cases:
        form = schedule.kernel_form()
        assert isinstance(form, SigmoidProfile)
        for fn in (lambda s: jax.vmap(s)(times),
                   lambda s: jax.vmap(lambda t: jax.jvp(s, (t,), (jnp.ones_like(t),))[1])(times)):
            want, got = np.asarray(fn(schedule)), np.asarray(fn(form))
            if exact:
                np.testing.assert_array_equal(got, want)
            else:
                np.testing.assert_allclose(got, want, rtol=1e-14, atol=1e-14)
    tab = TabulatedActivation.build(arm4, [0.0, 1.0], np.full((2, 13), 0.5))
    assert tab.kernel_form() is tab
