"""Parameters of the arm (MODEL.md sections 2, 3, 4.4, 5.5, 6, 7, 11, 12).

:class:`ArmParams` is the frozen object holding everything constant during a
run; :func:`tapered_arm` builds the reaching arm of MODEL.md 2 (20 segments,
0.24 m, 15 mm to 1 mm, linear taper) and :func:`square_arm` the bending arm
of MODEL.md 9.2 (square segments w = l = L/N). Values are checked on concrete
inputs here, before any ``jit``; errors name the field and the value.

Gap-filling choices of MODEL.md marked [REC] are fields with their
recommended defaults:

* ``taper`` linear (12.10); rest shape straight with equal segment lengths;
* ``segment_depth`` d_k = V_k / A_k0 (12.9), used for 3D pressures and drag;
* longitudinal muscle area V_k / (2 l) and tributary transverse area
  w_i (l_(i-1) + l_i) / 2 (4.4, 12.3);
* l_r / l_m = ``rest_over_optimal`` = 0.8 for every muscle (12.13);
* Baumgarte gains ``baumgarte_zeta`` = 1, ``baumgarte_omega`` = 200 rad/s (5.5);
* drag: ``drag_velocity`` centroid, ``drag_area`` side (6.2, 12.2);
* base clamped (``base_condition``, 7, 12.7; ``BaseCondition.PINNED`` is the
  RL benchmark's rotating base);
* no added mass, no rotational inertia (3);
* always submerged (``surface_height_m`` None, 6.1; a surface level is [RL]);
* ``static_pressure_load``: which loads the static pressure answers (STIFFNESS.md 1).
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from octoarm.batching import as_jax
from octoarm.runtime import require_x64
from octoarm.model.layout import DORSAL, VENTRAL
from octoarm.model.muscle import HillMuscleLaw, MuscleLaw, _as_f64  # one converter for both
from octoarm.model.options import BaseCondition, DragArea, DragVelocity, StaticPressureLoad


def _optional_f64(value) -> Array | None:
    return None if value is None else _as_f64(value)


class ArmParams(eqx.Module):
    """Everything constant during one run of the arm (SI units).

    Shapes: N = ``n_segments``, M = 3N + 1 muscles (layout in
    :mod:`octoarm.model.layout`).
    """

    n_segments: int = eqx.field(static=True)
    rest_positions: Float[Array, "N+1 2 2"]  # m
    node_mass: Float[Array, "N+1 2"]  # kg
    rest_area: Float[Array, " N"]  # m^2, shoelace area of the rest quadrilaterals
    segment_volume: Float[Array, " N"]  # m^3
    segment_depth: Float[Array, " N"]  # m, d_k = V_k / A_k0
    muscle_area: Float[Array, " M"]  # m^2
    muscle_rest_length: Float[Array, " M"]  # m
    muscle_optimal_length: Float[Array, " M"]  # m
    muscle_law: MuscleLaw
    rho_arm: Array = eqx.field(converter=_as_f64)  # kg/m^3
    rho_sea: Array = eqx.field(converter=_as_f64)  # kg/m^3
    gravity: Array = eqx.field(converter=_as_f64)  # m/s^2 (0 switches gravity and buoyancy off)
    c_tan: Array = eqx.field(converter=_as_f64)  # tangential drag coefficient (0 switches it off)
    c_per: Array = eqx.field(converter=_as_f64)  # perpendicular drag coefficient
    baumgarte_zeta: Array = eqx.field(converter=_as_f64)
    baumgarte_omega: Array = eqx.field(converter=_as_f64)  # rad/s
    drag_area: DragArea = eqx.field(static=True)
    drag_velocity: DragVelocity = eqx.field(static=True)
    static_pressure_load: StaticPressureLoad = eqx.field(static=True)
    base_condition: BaseCondition = eqx.field(static=True)
    # m: nodes above it get no buoyancy ([RL]); None: always submerged (MODEL.md 6.1)
    surface_height_m: Array | None = eqx.field(default=None, converter=_optional_f64)

    @property
    def clamp_base(self) -> bool:
        """True when both base nodes are fixed (``BaseCondition.CLAMPED``)."""
        return self.base_condition is BaseCondition.CLAMPED

    @property
    def shape_name(self) -> str:
        """'square' when every rest segment is the same square, else 'tapered' (output metadata).

        Derived from the rest geometry rather than stored, so that two arms of
        the same size share every compiled function. Needs concrete arrays
        (not inside ``jit``).
        """
        pos = np.asarray(self.rest_positions)
        width = np.linalg.norm(pos[:, 1] - pos[:, 0], axis=-1)
        centre = 0.5 * (pos[:, 0] + pos[:, 1])
        seg = np.linalg.norm(np.diff(centre, axis=0), axis=-1)
        square = np.allclose(width, width[0], rtol=1e-9) and np.allclose(seg, width[0], rtol=1e-9)
        return "square" if square else "tapered"

    @property
    def n_boundaries(self) -> int:
        """Number of boundaries (cross-sections), N + 1."""
        return self.n_segments + 1

    @property
    def inverse_mass(self) -> Float[Array, "N+1 2"]:
        """1/m per node (1/kg), zero at the clamped base nodes (MODEL.md 7).

        At a pinned base it is 1/m: the pin acts through its reaction force
        (:mod:`octoarm.model.base`).
        """
        inv = 1.0 / self.node_mass
        if self.clamp_base:
            inv = inv.at[0].set(0.0)
        return inv

    @property
    def rest_arc_positions(self) -> Float[Array, " N+1"]:
        """Rest arc position of each boundary from the base (m)."""
        traced = isinstance(self.rest_positions, jax.core.Tracer)
        xp = jnp if traced else np  # on the host: no compilation per arm size
        rest = self.rest_positions if traced else np.asarray(self.rest_positions)
        c = 0.5 * (rest[:, VENTRAL] + rest[:, DORSAL])
        seg = xp.linalg.norm(xp.diff(c, axis=0), axis=-1)
        arc = xp.concatenate([xp.zeros(1), xp.cumsum(seg)])
        return arc if traced else as_jax(arc)


def _check_positive(name: str, value: float) -> float:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return float(value)


def _check_nonnegative(name: str, value: float) -> float:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
        raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
    return float(value)


def _check_override(name: str, value, shapes: tuple[tuple[int, ...], ...]) -> np.ndarray:
    """A user's override array as float64, of one of ``shapes``, every entry finite and > 0."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape not in shapes:
        wanted = " or ".join(str(s) for s in shapes)
        raise ValueError(f"{name} must have shape {wanted}, got shape {arr.shape}")
    flat = arr.ravel()
    bad = np.flatnonzero(~(np.isfinite(flat) & (flat > 0)))
    if bad.size:
        index = np.unravel_index(bad[0], arr.shape)
        where = index[0] if arr.ndim == 1 else index
        raise ValueError(f"every entry of {name} must be finite and > 0; entry {where} is {flat[bad[0]]}")
    return arr


def build_arm(
    widths: np.ndarray,
    segment_lengths: np.ndarray,
    volumes: np.ndarray,
    *,
    node_mass_kg: np.ndarray | None = None,
    muscle_area_m2: np.ndarray | None = None,
    muscle_law: MuscleLaw | None = None,
    rest_over_optimal: float = 0.8,
    rho_arm: float = 1042.0,
    rho_sea: float = 1022.0,
    gravity: float = 9.81,
    c_tan: float = 0.0256,
    c_per: float = 1.013,
    baumgarte_zeta: float = 1.0,
    baumgarte_omega: float = 200.0,
    drag_area: DragArea = DragArea.SIDE,
    drag_velocity: DragVelocity = DragVelocity.CENTROID,
    static_pressure_load: StaticPressureLoad = StaticPressureLoad.CONFIGURATION_ONLY,
    clamp_base: bool = True,
    base_condition: BaseCondition | str | None = None,
    surface_height_m: float | None = None,
) -> ArmParams:
    """Build :class:`ArmParams` from boundary widths (m), segment lengths (m) and volumes (m^3).

    Masses: each segment's rho_arm V_k is split equally among its four
    corners (MODEL.md 3). Muscle areas: longitudinal V_k / (2 l_k), transverse
    w_i (l_(i-1) + l_i) / 2 (MODEL.md 4.4). Rest lengths: the muscles'
    lengths in the rest shape (longitudinal sqrt(l_k^2 + ((w_(k+1) - w_k)/2)^2),
    transverse w_i); optimal lengths l_r / ``rest_over_optimal``.

    Overrides, for matching another implementation (e.g. the RL-benchmark
    arm): ``node_mass_kg`` replaces the masses, either per boundary (N+1,)
    (both nodes of a boundary alike) or per node (N+1, 2) [boundary, side];
    ``muscle_area_m2`` (3N+1,) replaces the cross-sections, in the muscle
    order of :mod:`octoarm.model.layout`. Every entry must be finite and > 0.
    A node's buoyancy follows its mass: it displaces m / rho_arm of water
    (MODEL.md 6.1), so its net weight stays (rho_arm - rho_sea)(m/rho_arm) g.
    Default ``None``: the masses and areas above.

    Base: ``base_condition`` (:class:`BaseCondition`, or its value
    "clamped" / "pinned" / "free"); when not given, ``clamp_base`` decides
    (True: clamped, False: free), the older switch kept for compatibility.
    ``clamp_base=False`` with any ``base_condition`` other than free is an error.

    ``surface_height_m`` (m, along +y, the opposite of gravity): a node whose
    y is at or above it gets no buoyancy (the RL benchmark cancels gravity by
    buoyancy only below its surface level); default None, always submerged
    (MODEL.md 6.1). The force on a node then jumps by rho_sea (m/rho_arm) g as
    it crosses the surface: the right-hand side is discontinuous there, which
    an adaptive integrator meets with rejected steps (and the Jacobian, zero
    in y on either side, does not see).
    """
    require_x64("build_arm")
    widths = np.asarray(widths, dtype=np.float64)
    lengths = np.asarray(segment_lengths, dtype=np.float64)
    volumes = np.asarray(volumes, dtype=np.float64)
    n = lengths.size
    if n < 1:
        raise ValueError(f"n_segments must be >= 1, got {n}")
    if widths.shape != (n + 1,) or volumes.shape != (n,):
        raise ValueError(
            f"widths must have N+1 = {n + 1} entries and volumes N = {n}, "
            f"got {widths.shape} and {volumes.shape}"
        )
    for name, arr in (("width", widths), ("segment length", lengths), ("volume", volumes)):
        bad = np.flatnonzero(~(np.isfinite(arr) & (arr > 0)))
        if bad.size:
            raise ValueError(f"every {name} must be finite and > 0; entry {bad[0]} is {arr[bad[0]]}")
    rho_arm = _check_positive("rho_arm", rho_arm)
    rho_sea = _check_nonnegative("rho_sea", rho_sea)
    gravity = _check_nonnegative("gravity", gravity)
    c_tan = _check_nonnegative("c_tan", c_tan)
    c_per = _check_nonnegative("c_per", c_per)
    baumgarte_zeta = _check_nonnegative("baumgarte_zeta", baumgarte_zeta)
    baumgarte_omega = _check_nonnegative("baumgarte_omega", baumgarte_omega)
    rest_over_optimal = _check_positive("rest_over_optimal", rest_over_optimal)
    if surface_height_m is not None:
        if not (isinstance(surface_height_m, (int, float, np.floating, np.integer))
                and math.isfinite(surface_height_m)):
            raise ValueError(f"surface_height_m must be a finite number (m) or None, got {surface_height_m!r}")
        surface_height_m = float(surface_height_m)
    if base_condition is None:
        base = BaseCondition.CLAMPED if clamp_base else BaseCondition.FREE
    else:
        try:
            base = BaseCondition(base_condition)
        except ValueError:
            names = ", ".join(repr(b.value) for b in BaseCondition)
            raise ValueError(f"base_condition must be one of {names}, got {base_condition!r}") from None
        if not clamp_base and base is not BaseCondition.FREE:
            raise ValueError(
                f"clamp_base=False conflicts with base_condition={base.value!r}: give base_condition only"
            )

    x = np.concatenate([[0.0], np.cumsum(lengths)])
    pos = np.zeros((n + 1, 2, 2))
    pos[:, VENTRAL, 0] = x
    pos[:, DORSAL, 0] = x
    pos[:, VENTRAL, 1] = -widths / 2
    pos[:, DORSAL, 1] = widths / 2
    rest_area = lengths * (widths[:-1] + widths[1:]) / 2
    depth = volumes / rest_area

    seg_mass = rho_arm * volumes
    node_mass_b = np.zeros(n + 1)
    node_mass_b[:-1] += seg_mass / 4
    node_mass_b[1:] += seg_mass / 4
    node_mass = np.repeat(node_mass_b[:, None], 2, axis=1)
    if node_mass_kg is not None:
        node_mass = _check_override("node_mass_kg", node_mass_kg, ((n + 1,), (n + 1, 2)))
        if node_mass.ndim == 1:
            node_mass = np.repeat(node_mass[:, None], 2, axis=1)

    long_area = volumes / (2 * lengths)
    tributary = np.zeros(n + 1)
    tributary[:-1] += lengths / 2
    tributary[1:] += lengths / 2
    trans_area = widths * tributary
    muscle_area = np.concatenate([long_area, long_area, trans_area])
    if muscle_area_m2 is not None:
        muscle_area = _check_override("muscle_area_m2", muscle_area_m2, ((3 * n + 1,),))
    # rest length = the muscle's length in the rest shape (MODEL.md 4.4), so that
    # lambda = rest_over_optimal exactly at rest; on a tapered arm the sides slope
    # and the longitudinal rest length is sqrt(l^2 + (dw/2)^2), not l.
    side = np.sqrt(lengths**2 + (0.5 * np.diff(widths)) ** 2)
    rest_length = np.concatenate([side, side, widths])

    return ArmParams(
        n_segments=n,
        rest_positions=as_jax(pos),
        node_mass=as_jax(node_mass),
        rest_area=as_jax(rest_area),
        segment_volume=as_jax(volumes),
        segment_depth=as_jax(depth),
        muscle_area=as_jax(muscle_area),
        muscle_rest_length=as_jax(rest_length),
        muscle_optimal_length=as_jax(rest_length / rest_over_optimal),
        muscle_law=muscle_law if muscle_law is not None else HillMuscleLaw(),
        rho_arm=rho_arm,
        rho_sea=rho_sea,
        gravity=gravity,
        c_tan=c_tan,
        c_per=c_per,
        baumgarte_zeta=baumgarte_zeta,
        baumgarte_omega=baumgarte_omega,
        drag_area=DragArea(drag_area),
        drag_velocity=DragVelocity(drag_velocity),
        static_pressure_load=StaticPressureLoad(static_pressure_load),
        base_condition=base,
        surface_height_m=surface_height_m,
    )


def tapered_arm(
    n_segments: int = 20,
    length_m: float = 0.24,
    width_base_m: float = 0.015,
    width_tip_m: float = 0.001,
    **kwargs,
) -> ArmParams:
    """The tapered reaching arm of MODEL.md 2 (defaults: 20 segments, 0.24 m, 15 mm to 1 mm).

    Linear taper w(x) = w_0 + (w_N - w_0) x / L [REC], depth equal to width,
    equal rest segment lengths L/N, frustum volumes
    V_k = (l/3)(w_k^2 + w_k w_(k+1) + w_(k+1)^2). Keyword arguments go to
    :func:`build_arm`.
    """
    if isinstance(n_segments, (bool, np.bool_)) or not isinstance(n_segments, (int, np.integer)) \
            or n_segments < 1:
        raise ValueError(f"n_segments must be an integer >= 1, got {n_segments!r}")
    length_m = _check_positive("length_m", length_m)
    width_base_m = _check_positive("width_base_m", width_base_m)
    width_tip_m = _check_positive("width_tip_m", width_tip_m)
    n = int(n_segments)
    x = np.linspace(0.0, length_m, n + 1)
    w = width_base_m + (width_tip_m - width_base_m) * x / length_m
    seg = np.full(n, length_m / n)
    vol = seg / 3 * (w[:-1] ** 2 + w[:-1] * w[1:] + w[1:] ** 2)
    return build_arm(w, seg, vol, **kwargs)


def square_arm(n_segments: int = 20, length_m: float = 0.24, **kwargs) -> ArmParams:
    """The straight square-segment bending arm of MODEL.md 9.2 (w = l = L/N, V = w^2 l)."""
    if isinstance(n_segments, (bool, np.bool_)) or not isinstance(n_segments, (int, np.integer)) \
            or n_segments < 1:
        raise ValueError(f"n_segments must be an integer >= 1, got {n_segments!r}")
    length_m = _check_positive("length_m", length_m)
    n = int(n_segments)
    l = length_m / n
    return build_arm(
        np.full(n + 1, l), np.full(n, l), np.full(n, l**3), **kwargs
    )
