"""Tests of the plain-NumPy reference model against MODEL.md's numbers and derivations.

The reference (``octoarm.reference.numpy_arm``) is the oracle for the JAX
model, so it is itself checked here against: the check values printed in
MODEL.md (sections 2, 3, 4.4, 6.1 and 13.4), the closed-form single-segment
pressure of H12 Appendix A (MODEL.md 5.4), finite differences, and the
invariants of MODEL.md 5 and 8 (internal forces sum to zero, constraint
kept, energy conserved when the model is conservative).
"""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from octoarm.model.layout import DORSAL, VENTRAL, X, Y
from octoarm.reference import numpy_arm as ref

# Printed check values are compared to half a unit of their last printed digit.
MM2 = 1e-6  # m^2 per mm^2
MM3 = 1e-9  # m^3 per mm^3
MM = 1e-3
MG = 1e-6  # kg per mg


def half_unit(decimals: int) -> float:
    """Tolerance of a value printed with ``decimals`` decimals: half a unit of the last digit."""
    return 0.5 * 10.0 ** (-decimals)


# MODEL.md 3 prints node masses to 0.1 mg; three of them (827.848, 553.448, 401.149 mg
# exactly) are printed rounded up (827.9, 553.5, 401.2), i.e. rounded twice (via two
# decimals). Half a unit (0.05 mg) plus 0.01 mg admits exactly this double rounding.
NODE_MASS_TOL_MG = half_unit(1) + 0.01

# Relative finite-difference tolerance for central differences with step 1e-7 m on
# quantities quadratic in q (exact up to round-off) or smooth (O(h^2) ~ 1e-10).
FD_REL_TOL = 1e-6

# Round-off level for sums of O(1 N) forces in float64.
FORCE_ROUNDOFF_N = 1e-12


@pytest.fixture(scope="module")
def arm20():
    return ref.build_tapered_arm(n_segments=20)


def random_state(arm, rng, scale_pos=1e-3, scale_vel=0.05):
    """A perturbed rest state (positions m, velocities m/s) with a still base."""
    pos = arm.rest_positions + scale_pos * rng.standard_normal(arm.rest_positions.shape)
    vel = scale_vel * rng.standard_normal(arm.rest_positions.shape)
    if arm.clamp_base:
        pos[0] = arm.rest_positions[0]
        vel[0] = 0.0
    return pos, vel


# ---------------------------------------------------------------- MODEL.md 2, 3, 4.4, 6.1


def test_geometry_check_values_n20(arm20):
    """MODEL.md 2: volumes, areas and depths for N = 20."""
    assert abs(arm20.segment_volume.sum() / 1e-6 - 19.28) <= half_unit(2)  # cm^3
    assert abs(arm20.rest_area[0] / MM2 - 175.8) <= half_unit(1)
    assert abs(arm20.rest_area[19] / MM2 - 16.2) <= half_unit(1)
    assert abs(arm20.segment_volume[0] / MM3 - 2576) <= half_unit(0)
    assert abs(arm20.segment_volume[19] / MM3 - 22.4) <= half_unit(1)
    assert abs(arm20.segment_depth[0] / MM - 14.65) <= half_unit(2)
    assert abs(arm20.segment_depth[19] / MM - 1.38) <= half_unit(2)
    # total volume is L (w0^2 + w0 wN + wN^2)/3 for any N (exact formula)
    for n in (1, 7, 40):
        arm = ref.build_tapered_arm(n_segments=n)
        exact = 0.24 * (0.015**2 + 0.015 * 0.001 + 0.001**2) / 3
        assert arm.segment_volume.sum() == pytest.approx(exact, rel=1e-13)


def test_rest_geometry_layout(arm20):
    """MODEL.md 1-2: v_i = (x_i, -w_i/2), d_i = (x_i, +w_i/2), positive CCW areas."""
    pos = arm20.rest_positions
    x = np.linspace(0, 0.24, 21)
    w = 0.015 + (0.001 - 0.015) * x / 0.24
    np.testing.assert_allclose(pos[:, VENTRAL, X], x, atol=1e-15)
    np.testing.assert_allclose(pos[:, DORSAL, Y], w / 2, atol=1e-15)
    np.testing.assert_allclose(pos[:, VENTRAL, Y], -w / 2, atol=1e-15)
    areas = ref.segment_areas(arm20, pos)
    np.testing.assert_allclose(areas, 0.012 * (w[:-1] + w[1:]) / 2, rtol=1e-12)
    np.testing.assert_array_equal(areas, arm20.rest_area)


def test_node_masses_n20(arm20):
    """MODEL.md 3: the 21 node masses in mg, equal on both sides, total 20.09 g."""
    printed_mg = [
        671.0,
        1279.5,
        1157.4,
        1041.4,
        931.6,
        827.9,
        730.3,
        638.8,
        553.5,
        474.2,
        401.2,
        334.2,
        273.4,
        218.7,
        170.1,
        127.6,
        91.3,
        61.1,
        37.0,
        19.1,
        5.8,
    ]
    np.testing.assert_array_equal(arm20.node_mass[:, VENTRAL], arm20.node_mass[:, DORSAL])
    np.testing.assert_allclose(
        arm20.node_mass[:, VENTRAL] / MG, printed_mg, rtol=0, atol=NODE_MASS_TOL_MG
    )
    assert abs(arm20.node_mass.sum() / 1e-3 - 20.09) <= half_unit(2)
    assert arm20.node_mass.sum() == pytest.approx(1042 * arm20.segment_volume.sum(), rel=1e-14)


def test_muscle_check_values_n20(arm20):
    """MODEL.md 4.4: areas, maximal forces, rest and optimal lengths for N = 20."""
    n = 20
    a = arm20.muscle_area
    fmax = arm20.sigma_max * a
    assert abs(a[0] / MM2 - 107.3) <= half_unit(1)
    assert abs(fmax[0] - 8.59) <= half_unit(2)
    assert abs(a[n] / MM2 - 107.3) <= half_unit(1)  # dorsal equals ventral
    assert abs(a[19] / MM2 - 0.932) <= half_unit(3)
    assert abs(fmax[19] / 1e-3 - 74.5) <= half_unit(1)
    assert abs(a[2 * n + 0] / MM2 - 90) <= half_unit(0)
    assert abs(fmax[2 * n + 0] - 7.2) <= half_unit(1)
    assert abs(a[2 * n + 10] / MM2 - 96) <= half_unit(0)
    assert abs(fmax[2 * n + 10] - 7.68) <= half_unit(2)
    assert abs(a[2 * n + 20] / MM2 - 6) <= half_unit(0)
    assert abs(fmax[2 * n + 20] - 0.48) <= half_unit(2)
    # l_m = 1.25 l_r with l_r the muscle's length in the rest shape (4.4).  The tapered
    # sides are slanted, so l_r = sqrt(l^2 + (dw/2)^2) = 12.005 mm, not l = 12 mm (0.04 %).
    dw = 0.014 / 20
    np.testing.assert_allclose(
        arm20.muscle_optimal_length[: 2 * n], np.hypot(0.012, dw / 2) / 0.8, rtol=1e-12
    )
    assert arm20.muscle_optimal_length[0] == pytest.approx(0.015, rel=5e-4)
    np.testing.assert_allclose(
        arm20.muscle_optimal_length[2 * n :], (0.015 - 0.014 * np.arange(21) / 20) / 0.8, rtol=1e-12
    )
    # v_max = 10 l_m/s: 150 mm/s and 12.5 mm/s at the tip transverse muscle (4.4)
    assert abs(10 * arm20.muscle_optimal_length[0] / MM - 150) <= half_unit(0)
    assert 10 * arm20.muscle_optimal_length[-1] == pytest.approx(0.0125, rel=1e-12)
    # topology (layout.py)
    np.testing.assert_array_equal(arm20.muscle_nodes[3], [[3, VENTRAL], [4, VENTRAL]])
    np.testing.assert_array_equal(arm20.muscle_nodes[n + 3], [[3, DORSAL], [4, DORSAL]])
    np.testing.assert_array_equal(arm20.muscle_nodes[2 * n + 3], [[3, VENTRAL], [3, DORSAL]])


def test_net_weight(arm20):
    """MODEL.md 6.1: net weight (gravity - buoyancy) 3.78 mN, independent of N."""
    for n in (20, 5, 40):
        arm = arm20 if n == 20 else ref.build_tapered_arm(n_segments=n)
        zero = np.zeros_like(arm.rest_positions)
        f = ref.forces(arm, arm.rest_positions, zero, np.zeros(3 * n + 1))["gravity"]
        assert abs(-f[..., Y].sum() / 1e-3 - 3.78) <= half_unit(2)
        assert np.all(f[..., X] == 0)


def test_square_arm():
    """MODEL.md 9.2, 12.16, 12.18: w = depth = l = L/N, V = w^2 l, areas w^2/2, w l (w l/2 at ends)."""
    arm = ref.build_square_arm(n_segments=20)
    w = 0.012
    np.testing.assert_allclose(arm.segment_volume, w**3, rtol=1e-12)
    np.testing.assert_allclose(arm.rest_area, w**2, rtol=1e-12)
    np.testing.assert_allclose(arm.segment_depth, w, rtol=1e-12)
    np.testing.assert_allclose(arm.muscle_area[:40], w**2 / 2, rtol=1e-12)
    np.testing.assert_allclose(arm.muscle_area[41:60], w**2, rtol=1e-12)
    np.testing.assert_allclose(arm.muscle_area[[40, 60]], w**2 / 2, rtol=1e-12)
    np.testing.assert_allclose(arm.node_mass[1:-1], 1042 * w**3 / 2, rtol=1e-12)
    np.testing.assert_allclose(arm.node_mass[[0, -1]], 1042 * w**3 / 4, rtol=1e-12)


def test_drag_on_translating_segment():
    """MODEL.md 6.2: F = -0.5 rho_sea S C v|v| per axis, S = l d, 1/4 to each corner; rotates with the arm."""
    arm = ref.build_square_arm(n_segments=1, length=0.01, clamp_base=False)
    pos = arm.rest_positions
    area_side = 0.01 * 0.01  # S = l_k(t) d_k, rest square 10 x 10 mm
    for c, u in ((arm.c_tan, np.array([0.1, 0.0])), (arm.c_per, np.array([0.0, -0.2]))):
        vel = np.broadcast_to(u, pos.shape).copy()
        f = ref.forces(arm, pos, vel, np.zeros(4))["drag"]
        expected = -0.5 * arm.rho_sea * area_side * c * u * np.abs(u)
        np.testing.assert_allclose(f, np.broadcast_to(expected / 4, f.shape), rtol=1e-12)
    # rigid rotation by 0.7 rad of positions and velocities rotates the drag force
    rot = np.array([[np.cos(0.7), -np.sin(0.7)], [np.sin(0.7), np.cos(0.7)]])
    rng = np.random.default_rng(7)
    vel = 0.1 * rng.standard_normal(pos.shape)
    f = ref.forces(arm, pos, vel, np.zeros(4))["drag"]
    f_rot = ref.forces(arm, pos @ rot.T, vel @ rot.T, np.zeros(4))["drag"]
    np.testing.assert_allclose(f_rot, f @ rot.T, rtol=1e-12, atol=1e-18)


# ---------------------------------------------------------------- MODEL.md 4.3, 4.5 curves


def test_force_length_curves():
    """MODEL.md 4.5: f_a = 1 at 1, 0.889 at rest (0.8), 0 at 0.4/1.6; f_p = 0 below 1, 1 at 1.6."""
    assert ref.f_active(1.0) == 1.0
    assert abs(ref.f_active(0.8) - 0.889) <= half_unit(3)
    assert ref.f_active(0.4) == pytest.approx(0.0, abs=1e-15)
    assert ref.f_active(1.6) == pytest.approx(0.0, abs=1e-15)
    assert ref.f_active(0.3) == 0.0 and ref.f_active(1.7) == 0.0
    np.testing.assert_array_equal(ref.f_passive([0.0, 0.5, 1.0]), 0.0)
    assert ref.f_passive(1.6) == pytest.approx(1.0, rel=1e-14)


def test_force_velocity_exact_and_smoothed():
    """MODEL.md 4.3: exact piecewise f_v; the smoothed one equals it outside the bands, is C^1."""
    v = np.array([-2.0, -1.0, -0.5, 0.0, 0.5, 0.8, 1.5])
    np.testing.assert_allclose(ref.f_velocity(v, 0.0), [0, 0, 0.5, 1, 1.5, 1.8, 1.8])
    w = 0.02
    outside = np.array([-1.5, -1 - w / 2, -1 + w / 2, 0.0, 0.8 - w / 2, 0.8 + w / 2, 2.0])
    np.testing.assert_allclose(ref.f_velocity(outside, w), ref.f_velocity(outside, 0.0), atol=1e-15)
    # band centres: parabola values (w/2)^2 ... = w/8 above 0 and below 1.8
    assert ref.f_velocity(-1.0, w) == pytest.approx(w / 8, rel=1e-12)
    assert ref.f_velocity(0.8, w) == pytest.approx(1.8 - w / 8, rel=1e-12)
    # C^1: one-sided slopes agree at the band edges (slope 0 or 1)
    h = 1e-7
    for edge, slope in (
        (-1 - w / 2, 0.0),
        (-1 + w / 2, 1.0),
        (0.8 - w / 2, 1.0),
        (0.8 + w / 2, 0.0),
    ):
        left = (ref.f_velocity(edge, w) - ref.f_velocity(edge - h, w)) / h
        right = (ref.f_velocity(edge + h, w) - ref.f_velocity(edge, w)) / h
        assert left == pytest.approx(slope, abs=1e-4)
        assert right == pytest.approx(slope, abs=1e-4)


# ---------------------------------------------------------------- MODEL.md 5


def test_area_jacobian_finite_difference():
    """MODEL.md 5.2: G = dA/dq against central differences on a perturbed tapered arm."""
    arm = ref.build_tapered_arm(n_segments=5)
    rng = np.random.default_rng(0)
    pos, _ = random_state(arm, rng)
    jac = ref.area_jacobian(arm, pos)
    h = 1e-7
    fd = np.zeros_like(jac)
    for idx in np.ndindex(pos.shape):
        plus, minus = pos.copy(), pos.copy()
        plus[idx] += h
        minus[idx] -= h
        fd[(slice(None),) + idx] = (
            ref.segment_areas(arm, plus) - ref.segment_areas(arm, minus)
        ) / (2 * h)
    scale = np.abs(jac).max()
    np.testing.assert_allclose(jac, fd, rtol=0, atol=FD_REL_TOL * scale)


def test_gamma_is_minus_second_derivative_along_straight_motion():
    """MODEL.md 5.3: A is quadratic, so d2A/dt2 along q + t qd equals -gamma exactly."""
    arm = ref.build_tapered_arm(n_segments=4)
    rng = np.random.default_rng(1)
    pos, vel = random_state(arm, rng, scale_vel=1.0)
    h = 1e-3
    second = (
        ref.segment_areas(arm, pos + h * vel)
        - 2 * ref.segment_areas(arm, pos)
        + ref.segment_areas(arm, pos - h * vel)
    ) / h**2
    np.testing.assert_allclose(second, -ref.gamma(arm, vel), rtol=1e-6)


@pytest.mark.parametrize("clamp_base", [True, False])
def test_acceleration_satisfies_stabilised_constraint(clamp_base):
    """MODEL.md 5.4-5.5: G qdd = gamma - 2 zeta omega G qd - omega^2 (A - A0); base rows 0 if clamped."""
    arm = ref.build_tapered_arm(n_segments=6, clamp_base=clamp_base)
    rng = np.random.default_rng(2)
    pos, vel = random_state(arm, rng)
    act = rng.uniform(0, 1, 19)
    ext = 0.01 * rng.standard_normal(pos.shape)
    acc = ref.acceleration(arm, pos, vel, act, ext)
    jac = ref.area_jacobian(arm, pos).reshape(6, -1)
    z, w = arm.baumgarte_zeta, arm.baumgarte_omega
    target = (
        ref.gamma(arm, vel)
        - 2 * z * w * jac @ vel.ravel()
        - w**2 * (ref.segment_areas(arm, pos) - arm.rest_area)
    )
    np.testing.assert_allclose(
        jac @ acc.ravel(), target, rtol=1e-9, atol=1e-9 * np.abs(target).max()
    )
    if clamp_base:
        assert np.all(acc[0] == 0.0)


def test_internal_forces_sum_to_zero_with_free_base():
    """MODEL.md 4.2, 5.4: muscle and pressure forces are internal: zero net force and torque."""
    arm = ref.build_tapered_arm(n_segments=5, clamp_base=False, gravity=False, drag=False)
    rng = np.random.default_rng(3)
    pos, vel = random_state(arm, rng, scale_vel=0.2)
    act = rng.uniform(0, 1, 16)
    f = ref.forces(arm, pos, vel, act)
    internal = sum(
        f[k]
        for k in (
            "muscle_elastic",
            "muscle_damping",
            "pressure_static",
            "pressure_dynamic",
            "pressure_baumgarte",
        )
    )
    scale = max(np.abs(f["muscle_elastic"]).max(), 1.0)
    np.testing.assert_allclose(internal.sum(axis=(0, 1)), 0.0, atol=FORCE_ROUNDOFF_N * scale)
    torque = np.sum(pos[..., X] * internal[..., Y] - pos[..., Y] * internal[..., X])
    assert abs(torque) <= FORCE_ROUNDOFF_N * scale
    # each pressure part alone is internal too (G^T p sums to zero per segment)
    for key in ("pressure_static", "pressure_dynamic", "pressure_baumgarte"):
        np.testing.assert_allclose(
            f[key].sum(axis=(0, 1)), 0.0, atol=FORCE_ROUNDOFF_N * max(np.abs(f[key]).max(), 1.0)
        )


def test_static_forces_do_not_depend_on_velocity(arm20):
    """STYLE.md / MODEL.md 5.4: the static breakdown is unchanged when velocities are scaled."""
    rng = np.random.default_rng(4)
    pos, vel = random_state(arm20, rng)
    act = rng.uniform(0, 1, 61)
    ext = 0.01 * rng.standard_normal(pos.shape)
    f1 = ref.forces(arm20, pos, vel, act, ext)
    f2 = ref.forces(arm20, pos, 3.0 * vel, act, ext)
    for key in ("muscle_elastic", "gravity", "external", "pressure_static", "p_static"):
        np.testing.assert_array_equal(f1[key], f2[key])
    f0 = ref.forces(arm20, pos, 0.0 * vel, act, ext)
    for key in ("muscle_damping", "drag", "pressure_dynamic", "p_dynamic"):
        assert np.all(f0[key] == 0.0)
    # the muscle split adds up to the full Hill force A sigma (a f_a f_v + f_p) >= 0
    t = ref.muscle_tensions(arm20, pos, vel, act)
    full = (
        arm20.muscle_area
        * arm20.sigma_max
        * (
            act * ref.f_active(t["lam"]) * ref.f_velocity(t["vstar"], arm20.fv_smoothing)
            + ref.f_passive(t["lam"])
        )
    )
    np.testing.assert_allclose(t["elastic"] + t["damping"], full, rtol=1e-12, atol=1e-15)
    assert np.all(full >= 0)


def test_elastic_energy_gradient_is_static_force():
    """MODEL.md 8: muscle elastic + gravitational energy have gradient -(muscle_elastic + gravity)."""
    arm = ref.build_tapered_arm(n_segments=3)
    rng = np.random.default_rng(5)
    pos = arm.rest_positions * np.array([1.3, 1.0]) + 2e-4 * rng.standard_normal((4, 2, 2))
    vel = np.zeros_like(pos)
    act = rng.uniform(0, 1, 10)
    f = ref.forces(arm, pos, vel, act)
    target = f["muscle_elastic"] + f["gravity"]

    def potential(p):
        e = ref.energies(arm, p, vel, act)
        return e["elastic"] + e["gravitational"]

    h = 1e-8
    grad = np.zeros_like(pos)
    for idx in np.ndindex(pos.shape):
        plus, minus = pos.copy(), pos.copy()
        plus[idx] += h
        minus[idx] -= h
        grad[idx] = (potential(plus) - potential(minus)) / (2 * h)
    np.testing.assert_allclose(-grad, target, rtol=0, atol=FD_REL_TOL * np.abs(target).max())


def _rectangle(arm, lx, ly):
    """One-segment positions: a lx x ly rectangle with v_0 at the origin."""
    pos = np.zeros((2, 2, 2))
    pos[1, VENTRAL] = [lx, 0]
    pos[1, DORSAL] = [lx, ly]
    pos[0, DORSAL] = [0, ly]
    return pos


def _zero_rest_length_springs(pos, kx, ky):
    """Nodal forces (N) of two x-springs kx (ventral, dorsal sides) and two y-springs ky."""
    f = np.zeros_like(pos)
    for n1, n2, k in (
        ((0, VENTRAL), (1, VENTRAL), kx),
        ((0, DORSAL), (1, DORSAL), kx),
        ((0, VENTRAL), (0, DORSAL), ky),
        ((1, VENTRAL), (1, DORSAL), ky),
    ):
        d = pos[n2] - pos[n1]
        f[n1] += k * d
        f[n2] -= k * d
    return f


def test_rectangle_pressure_h12_appendix_a():
    """MODEL.md 5.4 check (H12 App. A): p = m/(lx^2+ly^2) [-2 lxd lyd + (lx ly/m)(2kx+2ky)].

    The zero-rest-length springs are supplied as ``external`` forces; the muscles
    are relaxed (a = 0) and shorter than l_m, so they exert no force.
    """
    arm = ref.build_square_arm(
        n_segments=1, length=0.01, clamp_base=False, gravity=False, drag=False
    )
    m = arm.node_mass[0, 0]
    area = arm.rest_area[0]
    lx = 0.012
    ly = area / lx
    kx, ky = 7.0, 3.0
    lxd = 0.05
    lyd = -ly * lxd / lx  # dA/dt = ly lxd + lx lyd = 0: on the constraint, no Baumgarte term
    pos = _rectangle(arm, lx, ly)
    centre = pos.mean(axis=(0, 1))
    vel = np.zeros_like(pos)
    for idx in np.ndindex(2, 2):
        vel[idx] = (pos[idx] - centre) * [lxd / lx, lyd / ly]  # corners at +-l/2 move at +-ld/2
    act = np.zeros(4)
    f = ref.forces(arm, pos, vel, act, _zero_rest_length_springs(pos, kx, ky))
    assert np.all(f["muscle_elastic"] == 0) and np.all(f["muscle_damping"] == 0)
    p_static = (lx * ly) * (2 * kx + 2 * ky) / (lx**2 + ly**2)
    p_dynamic = m / (lx**2 + ly**2) * (-2 * lxd * lyd)
    assert f["p_static"][0] == pytest.approx(p_static, rel=1e-12)
    assert f["p_dynamic"][0] == pytest.approx(p_dynamic, rel=1e-9)
    assert abs(f["p_baumgarte"][0]) <= 1e-9 * p_static

    # equilibrium lx = sqrt(A) (ky/kx)^(1/4): at rest there, the accelerations vanish
    lx_eq = np.sqrt(area) * (ky / kx) ** 0.25
    pos_eq = _rectangle(arm, lx_eq, area / lx_eq)
    ext = _zero_rest_length_springs(pos_eq, kx, ky)
    acc = ref.acceleration(arm, pos_eq, np.zeros_like(pos_eq), act, ext)
    typical = np.abs(ext).max() / m
    assert np.abs(acc).max() <= 1e-12 * typical


def test_projection_onto_constraint(arm20):
    """MODEL.md 9.1 step 3: projected areas equal A_0 to 1e-12 relative; base does not move."""
    rng = np.random.default_rng(6)
    pos, _ = random_state(arm20, rng, scale_pos=5e-4)
    out = ref.project_onto_constraint(arm20, pos, tol=1e-12)
    rel = np.abs(ref.segment_areas(arm20, out) - arm20.rest_area) / arm20.rest_area
    assert rel.max() <= 1e-12
    np.testing.assert_array_equal(out[0], pos[0])


def test_activation_out_of_range_raises(arm20):
    """MODEL.md 9.3: activations outside [0, 1] are an error, not clipped."""
    zero = np.zeros_like(arm20.rest_positions)
    act = np.zeros(61)
    act[7] = 1.2
    with pytest.raises(ValueError, match="muscle 7"):
        ref.forces(arm20, arm20.rest_positions, zero, act)


# ---------------------------------------------------------------- MODEL.md 8, 13.4 dynamics


def _side_lengths(pos):
    ventral = np.linalg.norm(pos[:, 1, VENTRAL] - pos[:, 0, VENTRAL], axis=-1)
    dorsal = np.linalg.norm(pos[:, 1, DORSAL] - pos[:, 0, DORSAL], axis=-1)
    return ventral, dorsal


def _trapezoid_segment():
    """MODEL.md 13.4 set-up: free 10 x 10 mm square segment, no gravity or drag, a = 1.

    Initial shape: a trapezoid of the same area, ventral side 12 mm, dorsal 8 mm.
    MODEL.md does not say where the short side sits; its printed numbers are
    reproduced by keeping boundary 0 as at rest (v_0 = (0, -5), d_0 = (0, 5) mm)
    and moving v_1 to x = 12 mm, d_1 to x = 8 mm (a right trapezoid).  A
    symmetric trapezoid gives 10.18 / 9.85 mm at 0.1 s instead.
    """
    arm = ref.build_square_arm(
        n_segments=1, length=0.01, clamp_base=False, gravity=False, drag=False
    )
    pos0 = _rectangle(arm, 0.01, 0.01) - [0, 0.005]
    pos0[1, VENTRAL, X] = 0.012
    pos0[1, DORSAL, X] = 0.008
    assert ref.segment_areas(arm, pos0)[0] == pytest.approx(1e-4, rel=1e-14)
    return arm, pos0


# MODEL.md 5.5: the worst relative area error of a test run must stay below 1e-6.
AREA_ERROR_TEST_BOUND = 1e-6
# MODEL.md 13.4: relative area error < 1e-11 with Radau at rtol 1e-8.
AREA_ERROR_RADAU_13_4 = 1e-11


def test_single_segment_straightens_model_13_4():
    """MODEL.md 13.4: equal activation of all four muscles drives the segment to a square.

    Integrated with LSODA at rtol 1e-8 for speed.  Radau at rtol 1e-8 (the
    spec's integrator) gives the same digits (10.17004 / 9.84343 mm at 0.1 s,
    10.01423 / 9.98738 at 0.2 s, 10.00126 / 9.99905 at 0.3 s) but needs ~160 000
    right-hand-side evaluations: once the sides have converged, the corners keep
    oscillating in the segment's shear mode (period ~1.7 ms, corner speeds
    ~50 mm/s at 0.3 s), which at a rectangle changes no muscle length to first
    order and so is barely damped by f_v.  Radau's area error is checked in
    :func:`test_single_segment_area_error_radau`.
    """
    arm, pos0 = _trapezoid_segment()
    t = np.linspace(0.0, 0.3, 31)
    out = ref.simulate(
        arm, pos0, np.zeros_like(pos0), lambda _t: np.ones(4), t, method="LSODA", rtol=1e-8
    )
    ventral, dorsal = _side_lengths(out["pos"])
    # printed (mm): 10.17 / 9.84 at 0.1 s, 10.014 / 9.987 at 0.2 s, 10.001 / 9.999 at 0.3 s
    for i, v_mm, d_mm, dec in (
        (10, 10.17, 9.84, 2),
        (20, 10.014, 9.987, 3),
        (30, 10.001, 9.999, 3),
    ):
        assert abs(ventral[i] / MM - v_mm) <= half_unit(dec)
        assert abs(dorsal[i] / MM - d_mm) <= half_unit(dec)
    # monotone convergence (at the 10 ms output spacing)
    assert np.all(np.diff(ventral) < 0) and np.all(np.diff(dorsal) > 0)
    # e-folding time ~0.04 s (printed with one significant digit: 0.035-0.045 s)
    tau = 0.2 / np.log((ventral[10] - 0.01) / (ventral[30] - 0.01))
    assert 0.035 <= tau <= 0.045
    rel = np.array([abs(ref.segment_areas(arm, p)[0] - 1e-4) / 1e-4 for p in out["pos"]])
    assert rel.max() < AREA_ERROR_TEST_BOUND
    # internal forces only: the centre of mass stays put
    com = np.einsum("ij,tijk->tk", arm.node_mass, out["pos"]) / arm.node_mass.sum()
    np.testing.assert_allclose(com, np.broadcast_to(com[0], com.shape), rtol=0, atol=1e-12)
    # the end shape is the 10 x 10 mm square: transverse sides also 10 mm
    transverse = np.linalg.norm(out["pos"][-1, :, DORSAL] - out["pos"][-1, :, VENTRAL], axis=-1)
    np.testing.assert_allclose(transverse / MM, 10.0, atol=half_unit(2))


def test_single_segment_area_error_radau():
    """MODEL.md 13.4: relative area error < 1e-11 with Radau at rtol 1e-8.

    Checked at Radau's own steps over the first 30 ms (the full 0.3 s costs
    ~160 000 RHS evaluations, see above).  In a full run the worst error at
    the steps, ~6.5e-12, is reached before 30 ms and falls below 1e-12 after
    0.07 s.  Radau's dense-output interpolant between steps is less accurate:
    sampled every 10 us it reaches 3.7e-11, so the bound holds for the
    integrator's solution, not for interpolated output times.
    """
    arm, pos0 = _trapezoid_segment()
    y0 = np.concatenate([pos0.ravel(), np.zeros(8)])
    sol = solve_ivp(
        lambda t, y: ref.rhs(arm, t, y, lambda _t: np.ones(4)),
        (0.0, 0.03),
        y0,
        method="Radau",
        rtol=1e-8,
        atol=1e-11,
    )
    assert sol.success
    rel = np.array(
        [abs(ref.segment_areas(arm, y[:8].reshape(2, 2, 2))[0] - 1e-4) / 1e-4 for y in sol.y.T]
    )
    assert rel.max() < AREA_ERROR_RADAU_13_4


def test_energy_conserved_without_force_velocity():
    """MODEL.md 8: drag off, f_v = 1, constant activations: kinetic + elastic + gravity conserved."""
    arm = ref.build_square_arm(
        n_segments=1, length=0.01, clamp_base=False, drag=False, force_velocity=False
    )
    pos0 = _rectangle(arm, 0.01, 0.01)
    pos0[1, VENTRAL, X] = 0.0105
    pos0[1, DORSAL, X] = 0.0095
    act = np.full(4, 0.7)
    t = np.linspace(0.0, 0.02, 41)
    # without f_v the segment is a conservative oscillator (not stiff): DOP853 is fine
    out = ref.simulate(
        arm, pos0, np.zeros_like(pos0), lambda _t: act, t, method="DOP853", rtol=1e-10, atol=1e-14
    )
    e = [ref.energies(arm, p, v, act) for p, v in zip(out["pos"], out["vel"])]
    total = np.array([sum(x.values()) for x in e])
    kinetic = np.array([x["kinetic"] for x in e])
    assert kinetic.max() > 1e-5  # it does move
    # integrator tolerance 1e-10 relative on O(1e-4 J) swings
    assert np.abs(total - total[0]).max() <= 1e-8 * kinetic.max()
