"""Plain-NumPy reference implementation of the 2D octopus-arm model (MODEL.md).

This module is the test oracle and the benchmark baseline for octoarm's JAX
model.  It was written from ``MODEL.md`` alone (sections 1-8a, 11, 12),
independently of the JAX code, and favours clarity over speed: loops where
they read more clearly (drag, builders), plain index gathers elsewhere, a
dense ``np.linalg.solve`` for the pressure, SciPy's ``solve_ivp``.

Model summary (section numbers refer to MODEL.md):

* Geometry (1, 2): N quadrilateral segments, N + 1 boundaries, each boundary
  carrying a ventral node v_i (-y side at rest) and a dorsal node d_i (+y).
  Segment k has corners, counter-clockwise, (v_k, v_k+1, d_k+1, d_k); its
  area is held constant (2D stand-in for constant volume).
* Masses (3): rho_arm V_k split equally to the four corners of segment k.
* Muscles (4): 3N + 1 straight Hill-type elements (ventral and dorsal
  longitudinal per segment, one transverse per boundary),

      F = A sigma_max (a f_a(lambda) f_v(v*) + f_p(lambda))   (+ optional c_visc term, 4.7)

  with lambda = l / l_m, l_m = l_rest / 0.8 and v* = (dl/dt) / (10 l_m / s).
* Constraint and pressure (5): G qdd = gamma, M qdd = f + G^T p, solved for
  the 2D pressure p (N/m) with Baumgarte stabilisation (5.5).
* External forces (6): gravity minus buoyancy on every node, quadratic water
  drag per segment at its centroid, split 1/4 to its corners.
* Boundary condition (7): both base nodes clamped by zeroing their inverse
  masses (they still appear in G).

Arrays follow ``octoarm.model.layout``: node positions and velocities are
``(N+1, 2, 2)`` = ``[boundary, side (VENTRAL, DORSAL), component (X, Y)]``;
activations and muscle quantities are ``(3N+1,)`` ordered ventral
longitudinal, dorsal longitudinal, transverse.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import numpy as np
from scipy.integrate import solve_ivp

from octoarm.model.layout import DORSAL, VENTRAL, X, Y, n_muscles

# MODEL.md 4.4: every muscle rests at 0.8 of its optimal length [PR].
REST_OVER_OPTIMAL = 0.8

# MODEL.md 4.5 placeholder curves: half-width of the active parabola in lambda
# (zero at 0.4 and 1.6) and the passive exponential's shape constant.
_FA_HALF_WIDTH = 0.6
_FP_SHAPE = 4.0

# MODEL.md 4.3: kinks of the piecewise force-velocity curve.
_FV_SHORTENING_LIMIT = -1.0
_FV_PLATEAU_START = 0.8
_FV_PLATEAU = 1.8


# --------------------------------------------------------------------------
# Parameters
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class RefArm:
    """All constant parameters of one arm, SI units (MODEL.md 2-7, 11).

    N = ``n_segments``, M = 3N + 1 muscles.

    Fields (an RST definition list: each field, then its units and meaning):

    ``n_segments``
        int, N >= 1.
    ``rest_positions``
        (N+1, 2, 2) m, rest node positions [boundary, side, xy].
    ``node_mass``
        (N+1, 2) kg, point mass of every node (MODEL.md 3).
    ``rest_area``
        (N,) m^2, shoelace area A_k0 of the rest quadrilaterals (5.1).
    ``segment_volume``
        (N,) m^3, V_k (2; 12.18 for the square arm).
    ``segment_depth``
        (N,) m, d_k = V_k / A_k0 (2, 12.9).
    ``muscle_nodes``
        (M, 2, 2) int, for each muscle [[boundary, side] of node 1,
        [boundary, side] of node 2]; order as ``octoarm.model.layout``.
    ``muscle_area``
        (M,) m^2, cross-sectional areas (4.4).
    ``muscle_optimal_length``
        (M,) m, l_m = l_rest / 0.8 (4.4).
    ``sigma_max``
        Pa, maximal isometric stress (4.2).
    ``v_max_per_lm``
        1/s, v_max = v_max_per_lm * l_m (4.2).
    ``rho_arm``, ``rho_sea``
        kg/m^3 (3, 6.1).
    ``g``
        m/s^2 (6.1), acting along -y (1).
    ``c_tan``, ``c_per``
        dimensionless drag coefficients (6.2).
    ``baumgarte_zeta``, ``baumgarte_omega``
        dimensionless and rad/s (5.5).
    ``fv_smoothing``
        width in v* of the C^1 smoothing of f_v's kinks; 0 gives the exact
        piecewise form (4.3, 12.12).
    ``c_visc``
        dimensionless optional passive muscle damping, force
        c_visc sigma_max A v* (4.7, 12.11); 0 by default.
    ``gravity``, ``drag``
        switch gravity-buoyancy (6.1) and drag (6.2) on or off.
    ``clamp_base``
        clamp both base nodes (7); False frees them (single-segment tests,
        momentum checks).  Addition to the brief's API.
    ``force_velocity``
        use f_v (4.3); False sets f_v = 1 so that muscles are conservative
        (energy tests of 8).  Addition to the brief's API.
    """

    n_segments: int
    rest_positions: np.ndarray
    node_mass: np.ndarray
    rest_area: np.ndarray
    segment_volume: np.ndarray
    segment_depth: np.ndarray
    muscle_nodes: np.ndarray
    muscle_area: np.ndarray
    muscle_optimal_length: np.ndarray
    sigma_max: float = 8e4
    v_max_per_lm: float = 10.0
    rho_arm: float = 1042.0
    rho_sea: float = 1022.0
    g: float = 9.81
    c_tan: float = 0.0256
    c_per: float = 1.013
    baumgarte_zeta: float = 1.0
    baumgarte_omega: float = 200.0
    fv_smoothing: float = 0.02
    c_visc: float = 0.0
    gravity: bool = True
    drag: bool = True
    clamp_base: bool = True
    force_velocity: bool = True

    def __post_init__(self):
        n = self.n_segments
        if not (isinstance(n, (int, np.integer)) and n >= 1):
            raise ValueError(f"n_segments must be an integer >= 1, got {n!r}")
        m = n_muscles(n)
        expected = {
            "rest_positions": (n + 1, 2, 2),
            "node_mass": (n + 1, 2),
            "rest_area": (n,),
            "segment_volume": (n,),
            "segment_depth": (n,),
            "muscle_nodes": (m, 2, 2),
            "muscle_area": (m,),
            "muscle_optimal_length": (m,),
        }
        for name, shape in expected.items():
            value = np.asarray(getattr(self, name))
            if value.shape != shape:
                raise ValueError(f"{name} must have shape {shape}, got {value.shape}")
        for name in (
            "node_mass",
            "rest_area",
            "segment_volume",
            "segment_depth",
            "muscle_area",
            "muscle_optimal_length",
        ):
            value = np.asarray(getattr(self, name))
            if np.any(value <= 0):
                raise ValueError(f"{name} must be positive, got min {value.min()!r}")
        if self.fv_smoothing < 0:
            raise ValueError(f"fv_smoothing must be >= 0, got {self.fv_smoothing!r}")

    @property
    def inverse_mass(self) -> np.ndarray:
        """(N+1, 2) 1/kg; base entries 0 when the base is clamped (MODEL.md 7)."""
        inv = 1.0 / np.asarray(self.node_mass, dtype=float)
        if self.clamp_base:
            inv = inv.copy()
            inv[0, :] = 0.0
        return inv


# --------------------------------------------------------------------------
# Builders
# --------------------------------------------------------------------------


def _segment_corners(k: int) -> list[tuple[int, int]]:
    """Corners (boundary, side) of segment k, counter-clockwise (MODEL.md 1)."""
    return [(k, VENTRAL), (k + 1, VENTRAL), (k + 1, DORSAL), (k, DORSAL)]


def _muscle_topology(n: int) -> np.ndarray:
    """(3N+1, 2, 2) int node pairs of every muscle, layout.py order (MODEL.md 4.1)."""
    nodes = np.zeros((n_muscles(n), 2, 2), dtype=int)
    for k in range(n):
        nodes[k] = [[k, VENTRAL], [k + 1, VENTRAL]]
        nodes[n + k] = [[k, DORSAL], [k + 1, DORSAL]]
    for i in range(n + 1):
        nodes[2 * n + i] = [[i, VENTRAL], [i, DORSAL]]
    return nodes


def _build_arm(x: np.ndarray, widths: np.ndarray, volumes: np.ndarray, **kw) -> RefArm:
    """Assemble a RefArm from boundary positions x_i (m), widths w_i (m), volumes V_k (m^3).

    Implements MODEL.md 2 (rest nodes, areas, depths), 3 (masses) and 4.4
    (rest/optimal lengths and areas, tributary transverse areas).
    """
    n = len(x) - 1
    if n < 1:
        raise ValueError(f"n_segments must be >= 1, got {n}")
    if np.any(widths <= 0):
        raise ValueError(f"widths must be positive, got {widths!r}")
    rho_arm = kw.get("rho_arm", RefArm.rho_arm)

    rest = np.zeros((n + 1, 2, 2))
    rest[:, VENTRAL, X] = x
    rest[:, VENTRAL, Y] = -widths / 2
    rest[:, DORSAL, X] = x
    rest[:, DORSAL, Y] = +widths / 2

    boundary, side = _corner_index(n)
    rest_area = 0.5 * _cross_sum(rest[boundary, side])  # shoelace, MODEL.md 5.1
    depth = volumes / rest_area

    # MODEL.md 3: each segment's mass rho V_k split equally over its 4 corners.
    node_mass = np.zeros((n + 1, 2))
    for k in range(n):
        for b, s in _segment_corners(k):
            node_mass[b, s] += rho_arm * volumes[k] / 4.0

    seg_len = np.diff(x)  # rest segment lengths l_k
    nodes = _muscle_topology(n)
    m = n_muscles(n)
    area = np.zeros(m)
    for k in range(n):
        # MODEL.md 4.4: longitudinal muscles take half the mean cross-section.
        area[k] = volumes[k] / (2.0 * seg_len[k])
        area[n + k] = volumes[k] / (2.0 * seg_len[k])
    for i in range(n + 1):
        # MODEL.md 4.4: tributary length (l_(i-1) + l_i)/2, with l_(-1) = l_N = 0.
        left = seg_len[i - 1] if i >= 1 else 0.0
        right = seg_len[i] if i < n else 0.0
        area[2 * n + i] = widths[i] * (left + right) / 2.0

    rest_len = np.array(
        [np.linalg.norm(rest[tuple(nodes[j, 1])] - rest[tuple(nodes[j, 0])]) for j in range(m)]
    )
    optimal = rest_len / REST_OVER_OPTIMAL

    return RefArm(
        n_segments=n,
        rest_positions=rest,
        node_mass=node_mass,
        rest_area=rest_area,
        segment_volume=np.asarray(volumes, dtype=float),
        segment_depth=depth,
        muscle_nodes=nodes,
        muscle_area=area,
        muscle_optimal_length=optimal,
        **kw,
    )


def build_tapered_arm(
    n_segments: int = 20,
    length: float = 0.24,
    width_base: float = 0.015,
    width_tip: float = 0.001,
    **kw,
) -> RefArm:
    """The reaching arm: straight, linearly tapered, depth = width (MODEL.md 2, 3, 4.4).

    Parameters
    ----------
    n_segments
        N, number of segments (equal rest length L/N).
    length
        L, m.
    width_base, width_tip
        w_0, w_N, m (linear taper, 12.10).
    **kw
        any other RefArm field (``sigma_max``, ``gravity``, ``drag``, ``clamp_base``, ...).

    Volumes are frustums of square pyramids, V_k = (l/3)(w_k^2 + w_k w_k+1 + w_k+1^2).
    """
    x = np.linspace(0.0, length, n_segments + 1)
    w = width_base + (width_tip - width_base) * x / length
    l = np.diff(x)
    volumes = l / 3.0 * (w[:-1] ** 2 + w[:-1] * w[1:] + w[1:] ** 2)
    return _build_arm(x, w, volumes, **kw)


def build_square_arm(n_segments: int = 20, length: float = 0.24, **kw) -> RefArm:
    """The bending arm: square segments w = depth = l = L/N (MODEL.md 9.2, 12.16, 12.18).

    V_k = w^2 l, longitudinal areas w^2/2, transverse w l (w l/2 at base and tip).
    ``**kw`` as in :func:`build_tapered_arm`.
    """
    x = np.linspace(0.0, length, n_segments + 1)
    seg = length / n_segments
    w = np.full(n_segments + 1, seg)
    volumes = np.full(n_segments, seg * seg * seg)
    return _build_arm(x, w, volumes, **kw)


# --------------------------------------------------------------------------
# Muscle law (MODEL.md 4)
# --------------------------------------------------------------------------


def f_active(lam):
    """Active force-length curve f_a(lambda), dimensionless (MODEL.md 4.5 placeholder).

    f_a = max(0, 1 - ((lambda - 1)/0.6)^2): 1 at lambda = 1, 0 outside (0.4, 1.6).
    ``lam`` is any array of normalised lengths l / l_m; returns the same shape.
    """
    lam = np.asarray(lam, dtype=float)
    return np.maximum(0.0, 1.0 - ((lam - 1.0) / _FA_HALF_WIDTH) ** 2)


def f_passive(lam):
    """Passive force-length curve f_p(lambda), dimensionless (MODEL.md 4.5 placeholder).

    0 for lambda <= 1, (exp(4 (lambda-1)/0.6) - 1)/(e^4 - 1) above (1 at 1.6).
    """
    lam = np.asarray(lam, dtype=float)
    stretch = np.maximum(lam - 1.0, 0.0)
    return (np.exp(_FP_SHAPE * stretch / _FA_HALF_WIDTH) - 1.0) / (np.exp(_FP_SHAPE) - 1.0)


def f_velocity(vstar, smoothing=0.0):
    """Force-velocity factor f_v(v*), dimensionless (MODEL.md 4.3, 12.12).

    v* = (dl/dt)/v_max, positive when lengthening.  Exact form: 0 for v* <= -1,
    1 + v* between, 1.8 for v* >= 0.8.  With ``smoothing`` = w > 0 each kink
    is replaced by a parabola over a band of width w centred on it::

        |v* + 1|   < w/2:  f_v = (v* + 1 + w/2)^2 / (2w)
        |v* - 0.8| < w/2:  f_v = 1.8 - (0.8 + w/2 - v*)^2 / (2w)

    which is C^1 and equals the exact form outside the two bands.
    ``vstar`` is any array; returns the same shape.
    """
    v = np.asarray(vstar, dtype=float)
    out = np.clip(1.0 + v, 0.0, _FV_PLATEAU)  # exact piecewise form
    w = float(smoothing)
    if w > 0:
        low = np.abs(v - _FV_SHORTENING_LIMIT) < w / 2
        high = np.abs(v - _FV_PLATEAU_START) < w / 2
        out = np.where(low, (v - _FV_SHORTENING_LIMIT + w / 2) ** 2 / (2 * w), out)
        out = np.where(high, _FV_PLATEAU - (_FV_PLATEAU_START + w / 2 - v) ** 2 / (2 * w), out)
    return out


def _f_active_integral(lam):
    """Integral of f_a from 0 to lambda (dimensionless), for the elastic energy."""
    lam = np.asarray(lam, dtype=float)
    u = np.clip((lam - 1.0) / _FA_HALF_WIDTH, -1.0, 1.0)
    return _FA_HALF_WIDTH * (u - u**3 / 3.0 + 2.0 / 3.0)


def _f_passive_integral(lam):
    """Integral of f_p from 0 to lambda (dimensionless), for the elastic energy."""
    lam = np.asarray(lam, dtype=float)
    s = np.maximum(lam - 1.0, 0.0)
    c = _FP_SHAPE / _FA_HALF_WIDTH
    return ((np.exp(c * s) - 1.0) / c - s) / (np.exp(_FP_SHAPE) - 1.0)


def muscle_state(arm: RefArm, pos: np.ndarray, vel: np.ndarray) -> dict:
    """Kinematics of every muscle (MODEL.md 4.2).

    pos, vel : (N+1, 2, 2) node positions (m) and velocities (m/s).
    Returns dict with ``length`` (M,) m, ``velocity`` (M,) m/s = dl/dt
    (> 0 lengthening) and ``unit`` (M, 2), the unit vector e from node 1 to
    node 2.
    """
    b1, s1 = arm.muscle_nodes[:, 0, 0], arm.muscle_nodes[:, 0, 1]
    b2, s2 = arm.muscle_nodes[:, 1, 0], arm.muscle_nodes[:, 1, 1]
    d = pos[b2, s2] - pos[b1, s1]  # (M, 2), node 1 -> node 2
    length = np.sqrt(d[:, X] ** 2 + d[:, Y] ** 2)
    unit = d / length[:, None]
    velocity = np.sum((vel[b2, s2] - vel[b1, s1]) * unit, axis=1)
    return {"length": length, "velocity": velocity, "unit": unit}


def _check_activation(arm: RefArm, act) -> np.ndarray:
    act = np.asarray(act, dtype=float)
    m = n_muscles(arm.n_segments)
    if act.shape != (m,):
        raise ValueError(f"activation must have shape ({m},), got {act.shape}")
    if np.any(act < 0) or np.any(act > 1) or not np.all(np.isfinite(act)):
        bad = np.flatnonzero((act < 0) | (act > 1) | ~np.isfinite(act))
        raise ValueError(f"activation must lie in [0, 1]; muscle {bad[0]} has {act[bad[0]]!r}")
    return act


def muscle_tensions(arm: RefArm, pos: np.ndarray, vel: np.ndarray, act) -> dict:
    """Scalar muscle tensions (N) split into elastic and damping parts (MODEL.md 4.2-4.7).

    Returns dict with ``elastic`` (M,) = A sigma_max (a f_a + f_p) and
    ``damping`` (M,) = A sigma_max a f_a (f_v - 1) + c_visc sigma_max A v*,
    plus the muscle_state entries and ``lam``, ``vstar``.
    """
    act = _check_activation(arm, act)
    st = muscle_state(arm, pos, vel)
    lm = arm.muscle_optimal_length
    lam = st["length"] / lm
    vstar = st["velocity"] / (arm.v_max_per_lm * lm)
    fa = f_active(lam)
    fp = f_passive(lam)
    fv = f_velocity(vstar, arm.fv_smoothing) if arm.force_velocity else np.ones_like(vstar)
    scale = arm.muscle_area * arm.sigma_max
    elastic = scale * (act * fa + fp)
    damping = scale * act * fa * (fv - 1.0) + arm.c_visc * scale * vstar
    # Tension >= 0 (MODEL.md 4.1): elastic + damping = scale (a f_a f_v + f_p) + c_visc term,
    # and f_a, f_p, f_v >= 0, so the Hill part is never negative and needs no clipping.
    # Only the optional c_visc term (4.7, off by default) can make a fast-shortening
    # muscle push; it is left unclipped, as a plain linear damper.
    return dict(st, elastic=elastic, damping=damping, lam=lam, vstar=vstar)


def _scatter_muscles(arm: RefArm, tension: np.ndarray, unit: np.ndarray) -> np.ndarray:
    """Nodal forces (N+1, 2, 2) N of scalar tensions: +F e on node 1, -F e on node 2 (4.2)."""
    out = np.zeros((arm.n_segments + 1, 2, 2))
    force = tension[:, None] * unit  # (M, 2)
    # np.add.at accumulates over muscles sharing a node
    np.add.at(out, (arm.muscle_nodes[:, 0, 0], arm.muscle_nodes[:, 0, 1]), force)
    np.add.at(out, (arm.muscle_nodes[:, 1, 0], arm.muscle_nodes[:, 1, 1]), -force)
    return out


# --------------------------------------------------------------------------
# Area constraint (MODEL.md 5)
# --------------------------------------------------------------------------


# Cyclic neighbours j+1 and j-1 of corner j = 0..3 within a segment.
_NEXT_CORNER = [1, 2, 3, 0]
_PREV_CORNER = [3, 0, 1, 2]


@cache
def _corner_index(n: int) -> tuple[np.ndarray, np.ndarray]:
    """(N, 4) boundary and side indices of every segment's corners, CCW (MODEL.md 1).

    Cached per N (read-only arrays): the topology never changes.
    """
    k = np.arange(n)[:, None]
    boundary = np.concatenate([k, k + 1, k + 1, k], axis=1)
    side = np.tile(np.array([VENTRAL, VENTRAL, DORSAL, DORSAL]), (n, 1))
    boundary.flags.writeable = False
    side.flags.writeable = False
    return boundary, side


def _corners(arm: RefArm, nodal: np.ndarray) -> np.ndarray:
    """(N, 4, 2) corner values (positions or velocities) of every segment, CCW."""
    boundary, side = _corner_index(arm.n_segments)
    return nodal[boundary, side]


def _cross_sum(a: np.ndarray) -> np.ndarray:
    """sum_j (x_j y_j+1 - x_j+1 y_j) around each polygon of a (N, 4, 2) corner array."""
    b = a[:, _NEXT_CORNER]  # corner j+1 (cyclic)
    return np.sum(a[..., X] * b[..., Y] - b[..., X] * a[..., Y], axis=1)


def segment_areas(arm: RefArm, pos: np.ndarray) -> np.ndarray:
    """Shoelace areas A_k(q) of the N segments, m^2, shape (N,) (MODEL.md 5.1).

    A_k = (1/2) sum_j (x_j y_j+1 - x_j+1 y_j) over corners (v_k, v_k+1, d_k+1, d_k).
    """
    return 0.5 * _cross_sum(_corners(arm, pos))


def area_jacobian(arm: RefArm, pos: np.ndarray) -> np.ndarray:
    """Constraint Jacobian G = dA_k/dq, m, shape (N, N+1, 2, 2) (MODEL.md 5.2).

    For corner j of segment k (neighbours j-1, j+1 within that segment):
    dA_k/dx_j = (y_j+1 - y_j-1)/2,  dA_k/dy_j = (x_j-1 - x_j+1)/2.
    Reshape to (N, 4(N+1)) for the matrix form.
    """
    n = arm.n_segments
    c = _corners(arm, pos)
    nxt = c[:, _NEXT_CORNER]
    prv = c[:, _PREV_CORNER]
    local = np.stack(
        [(nxt[..., Y] - prv[..., Y]) / 2.0, (prv[..., X] - nxt[..., X]) / 2.0], axis=-1
    )  # (N, 4, 2)
    jac = np.zeros((n, n + 1, 2, 2))
    boundary, side = _corner_index(n)
    # the four corners of one segment are distinct nodes, so plain assignment suffices
    jac[np.arange(n)[:, None], boundary, side] = local
    return jac


def gamma(arm: RefArm, vel: np.ndarray) -> np.ndarray:
    """Velocity term of the twice-differentiated constraint, m^2/s^2, shape (N,) (MODEL.md 5.3).

    gamma_k = -sum_j (xd_j yd_j+1 - xd_j+1 yd_j) over the corners of segment k,
    so that G qdd = gamma keeps d2A_k/dt2 = 0.
    """
    return -_cross_sum(_corners(arm, vel))


# --------------------------------------------------------------------------
# External forces (MODEL.md 6)
# --------------------------------------------------------------------------


def _gravity_forces(arm: RefArm) -> np.ndarray:
    """Gravity minus buoyancy, (N+1, 2, 2) N: -(rho_arm - rho_sea)(m/rho_arm) g e_y (6.1)."""
    out = np.zeros((arm.n_segments + 1, 2, 2))
    if arm.gravity:
        out[:, :, Y] = -(arm.rho_arm - arm.rho_sea) * (arm.node_mass / arm.rho_arm) * arm.g
    return out


def _drag_forces(arm: RefArm, pos: np.ndarray, vel: np.ndarray) -> np.ndarray:
    """Quadratic water drag per segment, split 1/4 to its corners, (N+1, 2, 2) N (6.2).

    vc = mean corner velocity, t_k = unit((v_k+1 - v_k) + (d_k+1 - d_k)),
    n_k = t_k rotated +90 deg, S_k = l_k(t) d_k with l_k(t) the mean current
    length of the two longitudinal sides,
    ``F_k = -0.5 rho_sea S_k [C_tan (vc.t)|vc.t| t + C_per (vc.n)|vc.n| n]``.
    """
    n = arm.n_segments
    out = np.zeros((n + 1, 2, 2))
    if not arm.drag:
        return out
    for k in range(n):
        corners = _segment_corners(k)
        vc = np.mean([vel[c] for c in corners], axis=0)
        side_v = pos[k + 1, VENTRAL] - pos[k, VENTRAL]
        side_d = pos[k + 1, DORSAL] - pos[k, DORSAL]
        axis = side_v + side_d
        t = axis / np.linalg.norm(axis)
        nrm = np.array([-t[Y], t[X]])
        length_now = 0.5 * (np.linalg.norm(side_v) + np.linalg.norm(side_d))
        s_k = length_now * arm.segment_depth[k]
        vt = np.dot(vc, t)
        vn = np.dot(vc, nrm)
        f_k = (
            -0.5
            * arm.rho_sea
            * s_k
            * (arm.c_tan * vt * abs(vt) * t + arm.c_per * vn * abs(vn) * nrm)
        )
        for c in corners:
            out[c] += f_k / 4.0
    return out


# --------------------------------------------------------------------------
# Force breakdown, accelerations (MODEL.md 5.4, 8a)
# --------------------------------------------------------------------------


def _pressure(jac_flat: np.ndarray, minv_flat: np.ndarray, rhs_vec: np.ndarray):
    """Solve (G M^-1 G^T) p = rhs_vec densely (MODEL.md 5.4).

    jac_flat : (N, 4(N+1)) m; minv_flat : (4(N+1),) 1/kg; rhs_vec : (N,) or (N, r).
    Returns p in N/m with the shape of ``rhs_vec``.
    """
    schur = jac_flat @ (minv_flat[:, None] * jac_flat.T)
    return np.linalg.solve(schur, rhs_vec)


def forces(arm: RefArm, pos: np.ndarray, vel: np.ndarray, act, external=None) -> dict:
    """Every nodal force by origin, each (N+1, 2, 2) in N (MODEL.md 4, 5.4, 5.5, 6, 8a).

    pos, vel : (N+1, 2, 2) m, m/s.  act : (3N+1,) activations in [0, 1].
    external : optional (N+1, 2, 2) nodal point forces, N.

    Keys (nodal forces, N)::

      muscle_elastic   A sigma_max (a f_a + f_p) along each muscle (f_v = 1)
      muscle_damping   A sigma_max a f_a (f_v - 1) + c_visc sigma_max A v*
      gravity          gravity + buoyancy (6.1), zero if arm.gravity is False
      drag             water drag (6.2), zero if arm.drag is False
      external         the given external forces (zeros if None)
      pressure_static  G^T p_static,  p_static = S^-1 (-G Minv f_static)
      pressure_dynamic G^T p_dynamic, p_dynamic = S^-1 (gamma - G Minv f_dyn)
      pressure_baumgarte G^T p_baumgarte,
                       p_baumgarte = S^-1 (-2 zeta omega G qd - omega^2 (A - A0))

    with S = G Minv G^T, Minv the inverse mass with clamped base entries zero,
    f_static = muscle_elastic + gravity + external, f_dyn = muscle_damping + drag.
    Also the (N,) 2D pressures ``p_static``, ``p_dynamic``, ``p_baumgarte`` in N/m
    (physical pressure P_k = p_k / d_k in Pa, 5.4).
    """
    n = arm.n_segments
    pos = np.asarray(pos, dtype=float)
    vel = np.asarray(vel, dtype=float)
    if pos.shape != (n + 1, 2, 2) or vel.shape != (n + 1, 2, 2):
        raise ValueError(
            f"pos and vel must have shape {(n + 1, 2, 2)}, got {pos.shape} and {vel.shape}"
        )
    if external is None:
        external = np.zeros((n + 1, 2, 2))
    else:
        external = np.asarray(external, dtype=float)
        if external.shape != (n + 1, 2, 2):
            raise ValueError(f"external must have shape {(n + 1, 2, 2)}, got {external.shape}")

    ten = muscle_tensions(arm, pos, vel, act)
    muscle_elastic = _scatter_muscles(arm, ten["elastic"], ten["unit"])
    muscle_damping = _scatter_muscles(arm, ten["damping"], ten["unit"])
    grav = _gravity_forces(arm)
    drag = _drag_forces(arm, pos, vel)

    jac = area_jacobian(arm, pos)
    jac_flat = jac.reshape(n, -1)
    minv_flat = np.repeat(arm.inverse_mass.reshape(-1), 2)  # same for x and y
    qd = vel.reshape(-1)

    f_static = (muscle_elastic + grav + external).reshape(-1)
    f_dyn = (muscle_damping + drag).reshape(-1)

    zeta, omega = arm.baumgarte_zeta, arm.baumgarte_omega
    area_error = segment_areas(arm, pos) - arm.rest_area
    # The three right-hand sides of (G Minv G^T) p = r, one per pressure part (5.4, 5.5).
    r_static = -jac_flat @ (minv_flat * f_static)
    r_dynamic = gamma(arm, vel) - jac_flat @ (minv_flat * f_dyn)
    r_baum = -2.0 * zeta * omega * (jac_flat @ qd) - omega**2 * area_error
    p_static, p_dynamic, p_baum = _pressure(
        jac_flat, minv_flat, np.stack([r_static, r_dynamic, r_baum], axis=1)
    ).T

    def nodal(p):
        return (jac_flat.T @ p).reshape(n + 1, 2, 2)

    return {
        "muscle_elastic": muscle_elastic,
        "muscle_damping": muscle_damping,
        "gravity": grav,
        "drag": drag,
        "external": external.copy(),
        "pressure_static": nodal(p_static),
        "pressure_dynamic": nodal(p_dynamic),
        "pressure_baumgarte": nodal(p_baum),
        "p_static": p_static,
        "p_dynamic": p_dynamic,
        "p_baumgarte": p_baum,
    }


_NODAL_FORCE_KEYS = (
    "muscle_elastic",
    "muscle_damping",
    "gravity",
    "drag",
    "external",
    "pressure_static",
    "pressure_dynamic",
    "pressure_baumgarte",
)


def acceleration(arm: RefArm, pos: np.ndarray, vel: np.ndarray, act, external=None) -> np.ndarray:
    """Node accelerations qdd = Minv (sum of all nodal forces), m/s^2, (N+1, 2, 2) (MODEL.md 5.4, 8a).

    The base boundary rows are exactly 0 when the base is clamped (MODEL.md 7).
    Arguments as in :func:`forces`.
    """
    fs = forces(arm, pos, vel, act, external)
    total = sum(fs[key] for key in _NODAL_FORCE_KEYS)
    return arm.inverse_mass[:, :, None] * total


def rhs(arm: RefArm, t: float, y: np.ndarray, act_fn, external=None) -> np.ndarray:
    """First-order right-hand side dy/dt for scipy's solve_ivp (MODEL.md 8, 8a).

    y : flat (8(N+1),) = concat(pos.ravel(), vel.ravel()), m and m/s.
    act_fn : callable t (s) -> (3N+1,) activations.  external as in :func:`forces`.
    Returns flat dy/dt = concat(vel.ravel(), acc.ravel()).
    """
    n = arm.n_segments
    half = 4 * (n + 1)
    pos = y[:half].reshape(n + 1, 2, 2)
    vel = y[half:].reshape(n + 1, 2, 2)
    acc = acceleration(arm, pos, vel, act_fn(t), external)
    return np.concatenate([vel.ravel(), acc.ravel()])


def energies(arm: RefArm, pos: np.ndarray, vel: np.ndarray, act) -> dict:
    """Kinetic, muscle elastic and gravitational-buoyant energies, J (MODEL.md 8, 10).

    kinetic = ``sum m |v|^2 / 2``; elastic = sum over muscles of the integral from
    l = 0 to l of the static force A sigma_max (a f_a + f_p), i.e.
    A sigma_max l_m (a int_0^lambda f_a + int_0^lambda f_p); gravitational =
    sum (rho_arm - rho_sea)(m/rho_arm) g y (0 if gravity is off).  Their sum is
    conserved only with f_v = 1, no drag, constant activations (Baumgarte work
    aside).  Returns dict of floats.
    """
    act = _check_activation(arm, act)
    st = muscle_state(arm, pos, vel)
    lm = arm.muscle_optimal_length
    lam = st["length"] / lm
    elastic = np.sum(
        arm.muscle_area
        * arm.sigma_max
        * lm
        * (act * _f_active_integral(lam) + _f_passive_integral(lam))
    )
    kinetic = 0.5 * np.sum(arm.node_mass[:, :, None] * vel**2)
    grav = 0.0
    if arm.gravity:
        grav = np.sum(
            (arm.rho_arm - arm.rho_sea) * (arm.node_mass / arm.rho_arm) * arm.g * pos[:, :, Y]
        )
    return {"kinetic": float(kinetic), "elastic": float(elastic), "gravitational": float(grav)}


def simulate(
    arm: RefArm,
    pos0: np.ndarray,
    vel0: np.ndarray,
    act_fn,
    t_eval,
    method: str = "Radau",
    rtol: float = 1e-8,
    atol: float = 1e-11,
    external=None,
) -> dict:
    """Integrate the arm with scipy.integrate.solve_ivp (MODEL.md 8).

    pos0, vel0 : (N+1, 2, 2) initial state (m, m/s); with a clamped base the
    base velocities must be zero.  act_fn : t -> (3N+1,) activations.
    t_eval : (T,) output times in s, increasing; integration runs from
    t_eval[0] to t_eval[-1].  Returns dict t (T,), pos (T, N+1, 2, 2),
    vel (T, N+1, 2, 2), plus ``nfev`` (RHS evaluations).
    Raises RuntimeError if the solver fails.
    """
    n = arm.n_segments
    pos0 = np.asarray(pos0, dtype=float)
    vel0 = np.asarray(vel0, dtype=float)
    if arm.clamp_base and np.any(vel0[0] != 0):
        raise ValueError(f"base velocities must be zero with a clamped base, got {vel0[0]!r}")
    t_eval = np.asarray(t_eval, dtype=float)
    y0 = np.concatenate([pos0.ravel(), vel0.ravel()])
    sol = solve_ivp(
        lambda t, y: rhs(arm, t, y, act_fn, external),
        (t_eval[0], t_eval[-1]),
        y0,
        method=method,
        t_eval=t_eval,
        rtol=rtol,
        atol=atol,
    )
    if not sol.success:
        raise RuntimeError(f"solve_ivp ({method}) failed: {sol.message}")
    half = 4 * (n + 1)
    ys = sol.y.T
    return {
        "t": sol.t,
        "pos": ys[:, :half].reshape(-1, n + 1, 2, 2),
        "vel": ys[:, half:].reshape(-1, n + 1, 2, 2),
        "nfev": sol.nfev,
    }


def project_onto_constraint(
    arm: RefArm, pos: np.ndarray, tol: float = 1e-12, max_iter: int = 50
) -> np.ndarray:
    """Mass-weighted Newton projection of positions onto A(q) = A_0 (MODEL.md 9.1 step 3).

    Iterates dq = -Minv G^T (G Minv G^T)^-1 (A(q) - A_0) until
    ``max_k |A_k - A_k0| / A_k0 <= tol``; clamped base nodes do not move.
    pos : (N+1, 2, 2) m.  Returns the projected (N+1, 2, 2) positions.
    Raises RuntimeError if it does not converge in ``max_iter`` steps.
    """
    n = arm.n_segments
    q = np.array(pos, dtype=float).reshape(-1)
    minv_flat = np.repeat(arm.inverse_mass.reshape(-1), 2)
    for _ in range(max_iter):
        p = q.reshape(n + 1, 2, 2)
        err = segment_areas(arm, p) - arm.rest_area
        if np.max(np.abs(err) / arm.rest_area) <= tol:
            return p
        jac_flat = area_jacobian(arm, p).reshape(n, -1)
        mult = _pressure(jac_flat, minv_flat, err)
        q = q - minv_flat * (jac_flat.T @ mult)
    raise RuntimeError(
        f"projection did not reach relative area error {tol} "
        f"in {max_iter} iterations (last {np.max(np.abs(err) / arm.rest_area)})"
    )
