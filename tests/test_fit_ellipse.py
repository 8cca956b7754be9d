"""Stiffness fit, stiffness ellipse and bend point against hand derivations.

Covers ``octoarm.stiffness.fit`` (STIFFNESS.md 2.5-2.6), ``octoarm.stiffness.ellipse``
(STIFFNESS.md 3) and ``octoarm.stiffness.bendpoint`` (MODEL.md 10).
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from octoarm.stiffness.bendpoint import (
    boundary_turns,
    detect_bend,
    segment_orientations,
)
from octoarm.stiffness.ellipse import (
    ellipse_metrics,
    ellipse_outline,
    symmetric_eig_2x2,
)
from octoarm.stiffness.fit import fit_stiffness

# Float64 round-off through a 2x2 least-squares solve with condition number ~10:
# errors are a few eps (2.2e-16) times the condition number; 1e-12 leaves margin.
EXACT_RTOL = 1e-12
# Closed-form eigenvalues are accurate to ~eps * |lambda_major| (ellipse module docstring).
EIG_RTOL = 1e-12
# Angles built from arctan2 / degrees of float64 data: ~1e-13 deg of round-off.
ANGLE_ATOL_DEG = 1e-9
# Coverage target of the stated 2-sigma eigenvalue error (the brief): a Student t
# with 14 d.o.f. gives P(|t| < 2) = 0.935; 85 % leaves ~4 binomial sigmas over 200 trials.
TWO_SIGMA_COVERAGE_MIN = 0.85
# P(|t_14| < 1) = 0.667; over 200 trials the binomial sigma is 0.033: accept +-4 sigma.
ONE_SIGMA_COVERAGE_RANGE = (0.53, 0.80)
# Mean stated K_std against the empirical std of K over 200 trials: the empirical std
# has ~5 % sampling error and E[s]/sigma = 0.98 for 14 d.o.f.; accept 20 %.
K_STD_RATIO_RANGE = (0.8, 1.2)
N_TRIALS = 200
N_DIRECTIONS = 16

K_NONSYMMETRIC = np.array([[120.0, 15.0], [-5.0, 40.0]])  # N/m, positive-definite symmetric part


def probe_data(K, force_n=0.01, n_directions=N_DIRECTIONS):
    """Noiseless probe of a linear spring: force F_ext at k pi/8 moves the point by K^-1 F_ext.

    Returns (dx, dF) with dF = -K dx (the restoring static force).
    """
    angles = np.arange(n_directions) * (2.0 * np.pi / n_directions)
    f_ext = force_n * np.stack([np.cos(angles), np.sin(angles)], axis=-1)
    dx = np.linalg.solve(K, f_ext.T).T
    dF = -dx @ K.T
    return dx, dF


def rotation(angle):
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s], [s, c]])


# ---------------------------------------------------------------- fit


def test_fit_recovers_nonsymmetric_K_exactly():
    dx, dF = probe_data(K_NONSYMMETRIC)
    fit = fit_stiffness(jnp.asarray(dx), jnp.asarray(dF))
    np.testing.assert_allclose(fit.K, K_NONSYMMETRIC, rtol=EXACT_RTOL)
    force_scale = np.sqrt(np.mean(np.sum(dF**2, axis=-1)))
    assert float(fit.residual_rms) < EXACT_RTOL * force_scale
    assert float(fit.relative_residual) < EXACT_RTOL
    # Positive stiffness for a restoring force (sign convention -dF = K dx).
    assert float(fit.eig_minor) > 0
    expected_anti = abs(15.0 - (-5.0)) / math.sqrt(2.0) / np.linalg.norm(K_NONSYMMETRIC)
    np.testing.assert_allclose(fit.antisymmetric_norm, expected_anti, rtol=EXACT_RTOL)


def test_fit_batched_equals_loop():
    rng = np.random.default_rng(0)
    Ks = rng.normal(size=(3, 4, 2, 2)) * 10.0 + np.eye(2) * 60.0
    data = [[probe_data(Ks[a, b]) for b in range(4)] for a in range(3)]
    dx = np.array([[d[0] for d in row] for row in data])
    dF = np.array([[d[1] for d in row] for row in data])
    dF = dF + 1e-5 * rng.normal(size=dF.shape)  # noise so that every field is non-trivial
    batched = fit_stiffness(jnp.asarray(dx), jnp.asarray(dF))
    for a in range(3):
        for b in range(4):
            single = fit_stiffness(jnp.asarray(dx[a, b]), jnp.asarray(dF[a, b]))
            for name in ("K", "K_std", "residual_rms", "eig_error_major", "eig_error_minor"):
                np.testing.assert_allclose(
                    getattr(batched, name)[a, b], getattr(single, name), rtol=EXACT_RTOL
                )


def test_fit_with_known_orthogonal_residual():
    """Residuals orthogonal to dx: K exact, and every error statistic by hand.

    dx_k = delta (cos t_k, sin t_k), extra force eps (cos 2t_k, sin 2t_k) over 16
    equispaced t_k: sum cos(2t) cos(t) = 0 etc., so the fit is unchanged and the
    residual is exactly the extra force. X^T X = 8 delta^2 I, R^T R = 8 eps^2 I,
    hence K_std = eig_std = sqrt((8 eps^2 / 14) / (8 delta^2)) = eps / (delta sqrt 14).
    """
    delta, eps = 1e-4, 3e-5
    angles = np.arange(N_DIRECTIONS) * (2.0 * np.pi / N_DIRECTIONS)
    dx = delta * np.stack([np.cos(angles), np.sin(angles)], axis=-1)
    extra = eps * np.stack([np.cos(2 * angles), np.sin(2 * angles)], axis=-1)
    dF = -dx @ K_NONSYMMETRIC.T + extra
    fit = fit_stiffness(jnp.asarray(dx), jnp.asarray(dF))
    np.testing.assert_allclose(fit.K, K_NONSYMMETRIC, rtol=EXACT_RTOL)
    np.testing.assert_allclose(fit.residual_rms, eps, rtol=EXACT_RTOL)
    force_rms = np.sqrt(np.mean(np.sum(dF**2, axis=-1)))
    np.testing.assert_allclose(fit.relative_residual, eps / force_rms, rtol=EXACT_RTOL)
    expected_std = eps / (delta * math.sqrt(N_DIRECTIONS - 2))
    np.testing.assert_allclose(fit.K_std, np.full((2, 2), expected_std), rtol=EXACT_RTOL)
    np.testing.assert_allclose(fit.eig_std_major, expected_std, rtol=EXACT_RTOL)
    np.testing.assert_allclose(fit.eig_std_minor, expected_std, rtol=EXACT_RTOL)
    np.testing.assert_allclose(fit.eig_error_major, expected_std / fit.eig_major, rtol=EXACT_RTOL)
    np.testing.assert_allclose(fit.eig_error_minor, expected_std / fit.eig_minor, rtol=EXACT_RTOL)


def test_stated_eigenvalue_errors_cover_true_errors():
    rng = np.random.default_rng(20120514)
    dx, dF = probe_data(K_NONSYMMETRIC)
    noise_n = 0.03 * np.sqrt(np.mean(np.sum(dF**2, axis=-1)))  # 3 % force noise
    dF_noisy = dF[None] + noise_n * rng.normal(size=(N_TRIALS,) + dF.shape)
    fit = fit_stiffness(jnp.asarray(np.broadcast_to(dx, dF_noisy.shape)), jnp.asarray(dF_noisy))

    true = np.linalg.eigvalsh(0.5 * (K_NONSYMMETRIC + K_NONSYMMETRIC.T))  # ascending
    for fitted, stated, lam in (
        (fit.eig_major, fit.eig_error_major, true[1]),
        (fit.eig_minor, fit.eig_error_minor, true[0]),
    ):
        true_relative_error = np.abs(np.asarray(fitted) - lam) / lam
        stated = np.asarray(stated)
        assert np.mean(true_relative_error < 2.0 * stated) >= TWO_SIGMA_COVERAGE_MIN
        lo, hi = ONE_SIGMA_COVERAGE_RANGE
        assert lo <= np.mean(true_relative_error < stated) <= hi

    ratio = np.mean(np.asarray(fit.K_std), axis=0) / np.std(np.asarray(fit.K), axis=0)
    lo, hi = K_STD_RATIO_RANGE
    assert np.all((ratio > lo) & (ratio < hi)), ratio


def test_fit_rejects_bad_shapes():
    dx, dF = probe_data(K_NONSYMMETRIC)
    with pytest.raises(ValueError, match="dF_static has shape"):
        fit_stiffness(jnp.asarray(dx), jnp.asarray(dF[:-1]))
    with pytest.raises(ValueError, match="n_dir=2"):
        fit_stiffness(jnp.asarray(dx[:2]), jnp.asarray(dF[:2]))


# ---------------------------------------------------------------- ellipse


def test_circle_ellipse():
    k = 37.5
    metrics = ellipse_metrics(jnp.asarray(k * np.eye(2)), jnp.asarray([0.6, 0.8]))
    assert float(metrics.shape) == 1.0  # exactly: r = hypot(0, 0) = 0
    np.testing.assert_allclose(metrics.size, math.pi * k**2, rtol=EIG_RTOL)
    assert float(metrics.eig_major) == k and float(metrics.eig_minor) == k
    assert float(metrics.orientation_deg) == 0.0  # deterministic: atan2(0, 0) = 0
    np.testing.assert_allclose(
        metrics.delta_orientation_deg, -math.degrees(math.atan2(0.8, 0.6)), atol=ANGLE_ATOL_DEG
    )
    np.testing.assert_allclose(metrics.tangential_stiffness, k, rtol=EIG_RTOL)
    np.testing.assert_allclose(metrics.perpendicular_stiffness, k, rtol=EIG_RTOL)
    assert float(metrics.antisymmetric_norm) == 0.0


@pytest.mark.parametrize("kxx, kyy, orientation", [(80.0, 20.0, 0.0), (20.0, 80.0, 90.0)])
def test_diagonal_K_along_x(kxx, kyy, orientation):
    metrics = ellipse_metrics(jnp.asarray(np.diag([kxx, kyy])), jnp.asarray([2.0, 0.0]))
    assert float(metrics.tangential_stiffness) == kxx
    assert float(metrics.perpendicular_stiffness) == kyy
    assert float(metrics.eig_major) == max(kxx, kyy)
    assert float(metrics.eig_minor) == min(kxx, kyy)
    assert float(metrics.orientation_deg) == orientation  # 90, never -90: range (-90, 90]
    assert float(metrics.delta_orientation_deg) == orientation
    np.testing.assert_allclose(metrics.shape, max(kxx, kyy) / min(kxx, kyy), rtol=EIG_RTOL)
    np.testing.assert_allclose(metrics.size, math.pi * kxx * kyy, rtol=EIG_RTOL)


def test_orientation_range_with_negative_zero():
    # atan2(-0.0, negative) = -pi would give -90 deg; the wrap must return +90.
    metrics = ellipse_metrics(jnp.asarray([[1.0, -0.0], [-0.0, 2.0]]), jnp.asarray([1.0, 0.0]))
    assert float(metrics.orientation_deg) == 90.0


@pytest.mark.parametrize("angle_deg", [0.0, 30.0, 89.0, 135.0, -100.0, 250.0])
def test_rotation_covariance(angle_deg):
    alpha = math.radians(angle_deg)
    R = rotation(alpha)
    t = np.array([math.cos(0.4), math.sin(0.4)])
    base = ellipse_metrics(jnp.asarray(K_NONSYMMETRIC), jnp.asarray(t))
    rotated = ellipse_metrics(jnp.asarray(R @ K_NONSYMMETRIC @ R.T), jnp.asarray(R @ t))
    np.testing.assert_allclose(
        rotated.delta_orientation_deg, base.delta_orientation_deg, atol=ANGLE_ATOL_DEG
    )
    for name in (
        "tangential_stiffness",
        "perpendicular_stiffness",
        "eig_major",
        "eig_minor",
        "size",
        "shape",
        "antisymmetric_norm",
    ):
        np.testing.assert_allclose(getattr(rotated, name), getattr(base, name), rtol=EIG_RTOL)
    shift = float(rotated.orientation_deg) - float(base.orientation_deg) - angle_deg
    wrapped = (shift + 90.0) % 180.0 - 90.0  # an axis angle is defined modulo 180 deg
    assert abs(wrapped) < ANGLE_ATOL_DEG
    assert -90.0 < float(rotated.orientation_deg) <= 90.0


def test_closed_form_eig_matches_eigh():
    rng = np.random.default_rng(1)
    magnitudes = np.array([1.0, 1e-3, 1e3])[rng.integers(0, 3, 500)]
    K = rng.normal(size=(500, 2, 2)) * magnitudes[:, None, None]
    S = 0.5 * (K + np.swapaxes(K, -1, -2))
    eig = symmetric_eig_2x2(jnp.asarray(K))
    values, vectors = np.linalg.eigh(S)
    scale = np.max(np.abs(values), axis=-1)
    assert np.all(np.abs(np.asarray(eig.major) - values[:, 1]) <= EIG_RTOL * scale)
    assert np.all(np.abs(np.asarray(eig.minor) - values[:, 0]) <= EIG_RTOL * scale)
    # Eigenvector of the major eigenvalue, up to sign.
    alignment = np.abs(np.sum(np.asarray(eig.major_axis) * vectors[:, :, 1], axis=-1))
    separated = (values[:, 1] - values[:, 0]) > 1e-6 * scale  # direction defined
    np.testing.assert_allclose(alignment[separated], 1.0, atol=1e-9)


def test_ellipse_metrics_jit_and_vmap_match_loop():
    rng = np.random.default_rng(2)
    Ks = rng.normal(size=(6, 2, 2)) * 5.0 + 30.0 * np.eye(2)
    ts = rng.normal(size=(6, 2))
    batched = jax.jit(ellipse_metrics)(jnp.asarray(Ks), jnp.asarray(ts))
    mapped = jax.vmap(ellipse_metrics)(jnp.asarray(Ks), jnp.asarray(ts))
    for i in range(6):
        single = ellipse_metrics(jnp.asarray(Ks[i]), jnp.asarray(ts[i]))
        for name in (
            "eig_major",
            "orientation_deg",
            "delta_orientation_deg",
            "tangential_stiffness",
        ):
            np.testing.assert_allclose(
                getattr(batched, name)[i], getattr(single, name), rtol=EXACT_RTOL
            )
            np.testing.assert_allclose(
                getattr(mapped, name)[i], getattr(single, name), rtol=EXACT_RTOL
            )


def test_ellipse_outline_lies_on_ellipse():
    center = np.array([0.1, -0.02])
    scale = 1e-4
    points = np.asarray(
        ellipse_outline(jnp.asarray(K_NONSYMMETRIC), jnp.asarray(center), scale, 32)
    )
    assert points.shape == (32, 2)
    eig = symmetric_eig_2x2(jnp.asarray(K_NONSYMMETRIC))
    rel = points - center
    u = rel @ np.asarray(eig.major_axis) / (scale * float(eig.major))
    v = rel @ np.asarray(eig.minor_axis) / (scale * float(eig.minor))
    np.testing.assert_allclose(u**2 + v**2, 1.0, rtol=EXACT_RTOL)


# ---------------------------------------------------------------- bend point

SEGMENT_M = 0.012  # MODEL.md 2: rest segment length L/N for N = 20
WIDTH_M = 0.008


def arm_from_centreline(c, width=WIDTH_M):
    """Nodes at +-width/2 along the bisector normal of each centreline point: (N+1, 2, 2)."""
    chords = np.diff(c, axis=0)
    heading = np.unwrap(np.arctan2(chords[:, 1], chords[:, 0]))
    boundary_heading = np.concatenate(
        [heading[:1], 0.5 * (heading[:-1] + heading[1:]), heading[-1:]]
    )
    normal = np.stack([-np.sin(boundary_heading), np.cos(boundary_heading)], axis=-1)
    positions = np.empty((len(c), 2, 2))
    positions[:, 0] = c - 0.5 * width * normal  # VENTRAL
    positions[:, 1] = c + 0.5 * width * normal  # DORSAL
    return positions


def arm_from_turns(turns_deg, heading0=0.3, length=SEGMENT_M, origin=(0.01, -0.02)):
    """Centreline polyline with turn turns_deg[i-1] at interior boundary i = 1..N-1."""
    heading = heading0 + np.concatenate([[0.0], np.cumsum(np.radians(turns_deg))])
    chords = length * np.stack([np.cos(heading), np.sin(heading)], axis=-1)
    c = np.concatenate([[origin], origin + np.cumsum(chords, axis=0)])
    return arm_from_centreline(c)


# Interior turns (deg) at boundaries 1..11 of a 12-segment arm; the running heading passes
# 180 deg, so the orientations must be unwrapped. Regions above 45: {3, 4} and {8}.
TURNS_DEG = [0.0, 10.0, 50.0, 70.0, 40.0, 5.0, 0.0, 60.0, 20.0, 0.0, -30.0]


def test_orientations_and_turns_of_hand_built_arm():
    positions = jnp.asarray(arm_from_turns(TURNS_DEG))
    theta = np.asarray(segment_orientations(positions))
    expected_theta = 0.3 + np.concatenate([[0.0], np.cumsum(np.radians(TURNS_DEG))])
    np.testing.assert_allclose(theta, expected_theta, atol=1e-12)
    turns = np.degrees(np.asarray(boundary_turns(positions)))
    np.testing.assert_allclose(turns, [0.0] + TURNS_DEG + [0.0], atol=ANGLE_ATOL_DEG)


def test_bend_most_proximal_region():
    rest = SEGMENT_M * np.arange(len(TURNS_DEG) + 2)
    bend = detect_bend(jnp.asarray(arm_from_turns(TURNS_DEG)), rest_arc_positions=jnp.asarray(rest))
    assert bool(bend.has_bend)
    assert int(bend.n_regions) == 2
    assert (int(bend.region_start), int(bend.region_end)) == (3, 4)
    assert int(bend.boundary) == 4
    np.testing.assert_allclose(bend.max_turn_deg, 70.0, atol=ANGLE_ATOL_DEG)
    np.testing.assert_allclose(bend.turn_deg, 70.0, atol=ANGLE_ATOL_DEG)
    # Parabola through (3, 50), (4, 70), (5, 40): vertex at 4 + (50-40)/(2(50-140+40)) = 3.9.
    np.testing.assert_allclose(bend.arc_position, 3.9 * SEGMENT_M, rtol=1e-9)
    # Threshold-free maximum curvature: equal chords, so the largest |turn| (boundary 4).
    assert int(bend.max_curvature_boundary) == 4
    np.testing.assert_allclose(bend.max_curvature, math.radians(70.0) / SEGMENT_M, rtol=1e-9)


def test_bend_nearest_the_front_and_current_arc_length():
    positions = jnp.asarray(arm_from_turns(TURNS_DEG))
    # No rest positions: current centreline arc length, equal to i * SEGMENT_M here.
    bend = detect_bend(positions, front_arc_position=7.5 * SEGMENT_M)
    assert int(bend.boundary) == 8
    assert (int(bend.region_start), int(bend.region_end)) == (8, 8)
    # Parabola through (7, 0), (8, 60), (9, 20): vertex at 8 + (0-20)/(2(0-120+20)) = 8.1.
    np.testing.assert_allclose(bend.arc_position, 8.1 * SEGMENT_M, rtol=1e-9)
    # The point in space lies a tenth of the way from c_8 to c_9.
    c = np.asarray(positions).mean(axis=1)
    np.testing.assert_allclose(bend.point, c[8] + 0.1 * (c[9] - c[8]), rtol=1e-9)


def test_bend_on_circular_arc():
    """Straight, a circular arc of two 70-deg chords, straight along its end tangent.

    Chords of equal length l on a radius R = l / (2 sin 35 deg): the turns are 35 deg at
    the two junctions (boundaries 3 and 5) and 70 deg at boundary 4. The arm is then
    rotated by 150 deg, so the segment headings run from 150 to 290 deg through 180.
    """
    l = SEGMENT_M
    R = l / (2.0 * math.sin(math.radians(35.0)))
    straight = [(i * l, 0.0) for i in range(3)]
    arc = [
        (3 * l + R * math.sin(math.radians(70.0 * m)), R - R * math.cos(math.radians(70.0 * m)))
        for m in range(3)
    ]
    direction = np.array([math.cos(math.radians(140.0)), math.sin(math.radians(140.0))])
    tail = [tuple(np.array(arc[-1]) + (i + 1) * l * direction) for i in range(7)]
    c = np.array(straight + arc + tail) @ rotation(math.radians(150.0)).T
    positions = jnp.asarray(arm_from_centreline(c))
    turns = np.degrees(np.asarray(boundary_turns(positions)))
    np.testing.assert_allclose(turns, [0, 0, 0, 35, 70, 35] + [0] * 7, atol=ANGLE_ATOL_DEG)
    bend = detect_bend(positions, rest_arc_positions=jnp.asarray(l * np.arange(13.0)))
    assert int(bend.n_regions) == 1
    assert (int(bend.region_start), int(bend.region_end)) == (4, 4)
    assert int(bend.boundary) == 4
    # Symmetric parabola through (3, 35), (4, 70), (5, 35): vertex at 4.
    np.testing.assert_allclose(bend.arc_position, 4.0 * l, rtol=1e-9)
    np.testing.assert_allclose(bend.max_turn_deg, 70.0, atol=ANGLE_ATOL_DEG)
    # A 30-deg threshold takes in the junctions: region 3..5, same bend boundary.
    low = detect_bend(positions, threshold_deg=30.0)
    assert (int(low.region_start), int(low.region_end), int(low.boundary)) == (3, 5, 4)


def test_no_bend_and_edge_of_arm():
    straight = detect_bend(jnp.asarray(arm_from_turns([0.0] * 11)))
    assert not bool(straight.has_bend)
    assert int(straight.boundary) == -1 and float(straight.arc_position) == -1.0
    assert int(straight.n_regions) == 0 and float(straight.max_turn_deg) == 0.0
    # A bend at the first interior boundary: no parabola (the base's 0 is not measured).
    first = detect_bend(jnp.asarray(arm_from_turns([-60.0, 10.0] + [0.0] * 9)))
    assert int(first.boundary) == 1
    np.testing.assert_allclose(first.arc_position, SEGMENT_M, rtol=1e-12)
    np.testing.assert_allclose(first.turn_deg, -60.0, atol=ANGLE_ATOL_DEG)


def test_bend_invariant_under_rigid_motion_and_vectorised_over_times():
    R = rotation(2.0)
    shift = np.array([0.3, -0.1])
    arms = np.stack(
        [
            arm_from_turns(TURNS_DEG),
            arm_from_turns([-t for t in TURNS_DEG]),
            arm_from_turns(TURNS_DEG) @ R.T + shift,
            arm_from_turns([0.0] * 11),
        ]
    )
    fronts = np.array([7.5, 0.0, 7.5, 3.0]) * SEGMENT_M
    batched = detect_bend(jnp.asarray(arms), front_arc_position=jnp.asarray(fronts))
    expected_boundary = [8, 4, 8, -1]
    np.testing.assert_array_equal(batched.boundary, expected_boundary)
    np.testing.assert_allclose(batched.turn_deg[:3], [60.0, -70.0, 60.0], atol=ANGLE_ATOL_DEG)
    for i in range(4):
        single = detect_bend(jnp.asarray(arms[i]), front_arc_position=float(fronts[i]))
        for name in (
            "boundary",
            "arc_position",
            "max_turn_deg",
            "n_regions",
            "max_curvature_boundary",
        ):
            np.testing.assert_allclose(getattr(batched, name)[i], getattr(single, name), rtol=1e-12)
