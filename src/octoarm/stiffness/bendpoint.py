"""Segment orientations, turns and the bend point of the arm (MODEL.md 10; [H12] IV-A).

[H12]: Held, Yekutieli & Flash 2012.

With node positions ``positions[i, side, xy]`` (``side`` = VENTRAL, DORSAL,
:mod:`octoarm.model.layout`), for boundaries ``i = 0..N`` and segments
``k = 0..N-1``::

    c_i      = (v_i + d_i) / 2          centreline point (m)
    theta_k  = angle of c_(k+1) - c_k   segment orientation, unwrapped along the arm (rad)
    Delta_i  = theta_i - theta_(i-1)    turn at interior boundary i = 1..N-1 (rad);
                                        0 at the base (i = 0) and the tip (i = N)
    kappa_i  = Delta_i / ((|c_i - c_(i-1)| + |c_(i+1) - c_i|) / 2)      curvature (1/m)

Bend point ([H12] IV-A; MODEL.md 10 [REC]): the boundaries whose turn exceeds
the threshold, ``|Delta_i| > threshold`` (adjacent segment orientations differ
by more than 45 deg by default), form connected regions (runs of consecutive
boundaries). The region used is the one nearest the activation front when
``front_arc_position`` is given (the region containing the boundary whose arc
position is nearest the front; ties go to the proximal one), else the most
proximal region. Within it, the bend boundary ``j`` is the one with the
largest ``|Delta|`` (ties: the most proximal), and its sub-segment arc
position is the vertex of the parabola through ``(s_(j-1), |Delta_(j-1)|),
(s_j, |Delta_j|), (s_(j+1), |Delta_(j+1)|)``. Since ``|Delta_j|`` is the largest of the three (its
neighbours are in the region, or below the threshold), the vertex lies in
``[s_(j-1), s_(j+1)]``. When a neighbour is the base or tip (where Delta is 0
by convention, not measured) or the three values are equal, the estimate is
``s_j`` itself.

Arc positions ``s_i`` are the rest arc positions of the boundaries when given
(MODEL.md 10: "arc position along the arm (rest arc length)"), else the current
centreline arc length from the base, ``s_0 = 0``, ``s_i = sum |c_(k+1) - c_k|``.
``front_arc_position`` is in the same measure.

Also reported, without threshold: the interior boundary of largest
``|kappa|`` (the classical "bend point", Gutfreund et al. 1996, is the middle
of the bend).

Everything is written in JAX without branches on values; :func:`detect_bend`
accepts positions with any leading (time) dims and vectorises over them.
Results carry ``has_bend`` instead of NaNs: with no bend, ``boundary = -1``,
``arc_position = -1``, ``region_start = region_end = -1``, ``point = c_0``
and the turn fields are 0.
"""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from octoarm.runtime import kernel
from octoarm.model import geometry

DEFAULT_BEND_THRESHOLD_DEG = 45.0  # [H12] IV-A: adjacent segments differing by more than 45 deg


def centreline(
    positions: Float[Array, "... n_boundaries 2 2"],
) -> Float[Array, "... n_boundaries 2"]:
    """Centreline points ``c_i = (v_i + d_i)/2`` (m), shape (..., N + 1, 2) (one definition:
    :func:`octoarm.model.geometry.centreline`)."""
    return geometry.centreline(jnp.asarray(positions))


def segment_orientations(positions: Float[Array, "... n_boundaries 2 2"]) -> Float[Array, "... N"]:
    """Orientation ``theta_k`` (rad) of ``c_(k+1) - c_k``, unwrapped along the arm, shape (..., N).

    ``positions``: (..., N + 1, 2, 2) node positions ``[boundary, side, xy]``, m.
    ``theta_0`` is in (-pi, pi]; successive values differ by less than pi.
    """
    chords = jnp.diff(centreline(positions), axis=-2)
    return jnp.unwrap(jnp.arctan2(chords[..., 1], chords[..., 0]), axis=-1)


def boundary_turns(
    positions: Float[Array, "... n_boundaries 2 2"],
) -> Float[Array, "... n_boundaries"]:
    """Turn ``Delta_i = theta_i - theta_(i-1)`` (rad) at each boundary, shape (..., N + 1).

    Interior boundaries ``i = 1..N-1`` carry the turn (in (-pi, pi), positive
    counter-clockwise); the base and tip entries are 0.
    """
    theta = segment_orientations(positions)
    interior = jnp.diff(theta, axis=-1)
    pad = jnp.zeros(theta.shape[:-1] + (1,), dtype=theta.dtype)
    return jnp.concatenate([pad, interior, pad], axis=-1)


def boundary_curvatures(
    positions: Float[Array, "... n_boundaries 2 2"],
) -> Float[Array, "... n_boundaries"]:
    """Curvature ``kappa_i = Delta_i / mean(adjacent chord lengths)`` (1/m), shape (..., N + 1).

    MODEL.md 10; 0 at the base and tip.
    """
    chord_lengths = jnp.linalg.norm(jnp.diff(centreline(positions), axis=-2), axis=-1)
    turns = boundary_turns(positions)
    mean_chord = 0.5 * (chord_lengths[..., :-1] + chord_lengths[..., 1:])
    pad = jnp.zeros(turns.shape[:-1] + (1,), dtype=turns.dtype)
    return turns / jnp.concatenate([pad + 1.0, mean_chord, pad + 1.0], axis=-1)


def centreline_arc_positions(
    positions: Float[Array, "... n_boundaries 2 2"],
) -> Float[Array, "... n_boundaries"]:
    """Current centreline arc length from the base to each boundary (m), shape (..., N + 1)."""
    chord_lengths = jnp.linalg.norm(jnp.diff(centreline(positions), axis=-2), axis=-1)
    pad = jnp.zeros(chord_lengths.shape[:-1] + (1,), dtype=chord_lengths.dtype)
    return jnp.concatenate([pad, jnp.cumsum(chord_lengths, axis=-1)], axis=-1)


class BendPoint(eqx.Module):
    """Bend point of one arm configuration (fields gain the leading dims of the input).

    - ``has_bend``: some interior boundary turns by more than the threshold.
    - ``boundary``: bend boundary ``j`` (largest ``|Delta|`` in the chosen region), -1 if none.
    - ``arc_position``: sub-segment arc position of the bend (m), -1 if none.
    - ``point``: centreline point (m) at the fractional boundary of
      ``arc_position`` (linear between centreline points); ``c_0`` if none.
    - ``max_turn_deg``: ``|Delta_j|`` (deg), 0 if none.
    - ``turn_deg``: signed ``Delta_j`` (deg, positive counter-clockwise), 0 if none.
    - ``region_start``, ``region_end``: first and last boundary of the chosen region, -1 if none.
    - ``n_regions``: number of connected above-threshold regions.
    - ``max_curvature_boundary``: interior boundary of largest ``|kappa|``
      (threshold-free); 0 for a one-segment arm.
    - ``max_curvature``: signed ``kappa`` there (1/m).
    - ``max_curvature_arc_position``: its arc position (m).
    """

    has_bend: Bool[Array, "..."]
    boundary: Int[Array, "..."]
    arc_position: Float[Array, "..."]
    point: Float[Array, "... 2"]
    max_turn_deg: Float[Array, "..."]
    turn_deg: Float[Array, "..."]
    region_start: Int[Array, "..."]
    region_end: Int[Array, "..."]
    n_regions: Int[Array, "..."]
    max_curvature_boundary: Int[Array, "..."]
    max_curvature: Float[Array, "..."]
    max_curvature_arc_position: Float[Array, "..."]


def _parabola_vertex_offset(s_prev, s_mid, s_next, f_prev, f_mid, f_next):
    """Vertex abscissa minus ``s_mid`` of the parabola through three points (0 if degenerate)."""
    h_prev = s_mid - s_prev
    h_next = s_next - s_mid
    slope_prev = (f_mid - f_prev) / h_prev
    slope_next = (f_next - f_mid) / h_next
    # Derivative of the interpolating parabola at s_mid and its (constant) second derivative.
    curvature = 2.0 * (slope_next - slope_prev) / (h_prev + h_next)
    slope_mid = (slope_prev * h_next + slope_next * h_prev) / (h_prev + h_next)
    degenerate = curvature >= 0.0  # flat or convex: no maximum in between
    offset = -slope_mid / jnp.where(degenerate, -1.0, curvature)
    offset = jnp.clip(offset, -h_prev, h_next)
    return jnp.where(degenerate, 0.0, offset)


def _detect_bend_one(positions, threshold_rad, front, use_front, rest_arc_positions):
    """:func:`detect_bend` for one configuration: ``positions`` (N + 1, 2, 2)."""
    n_boundaries = positions.shape[-3]
    index = jnp.arange(n_boundaries)
    turns = boundary_turns(positions)
    magnitude = jnp.abs(turns)
    curvature = boundary_curvatures(positions)
    c = centreline(positions)
    s = centreline_arc_positions(positions) if rest_arc_positions is None else rest_arc_positions

    interior = (index > 0) & (index < n_boundaries - 1)
    above = interior & (magnitude > threshold_rad)
    previous_above = jnp.concatenate([jnp.zeros((1,), dtype=bool), above[:-1]])
    starts = above & ~previous_above
    label = jnp.where(above, jnp.cumsum(starts), 0)  # region 1, 2, ... ; 0 = not in a region
    n_regions = jnp.sum(starts)
    has_bend = n_regions > 0

    if use_front:
        distance = jnp.where(above, jnp.abs(s - front), jnp.inf)
        chosen = label[jnp.argmin(distance)]
    else:
        chosen = jnp.ones((), dtype=label.dtype)
    in_region = above & (label == chosen)
    j = jnp.argmax(jnp.where(in_region, magnitude, -1.0))
    region_start = jnp.argmax(in_region)
    region_end = n_boundaries - 1 - jnp.argmax(in_region[::-1])

    # Sub-segment estimate needs both neighbours to be interior boundaries.
    j_prev = jnp.clip(j - 1, 0, n_boundaries - 1)
    j_next = jnp.clip(j + 1, 0, n_boundaries - 1)
    fit_ok = (j_prev > 0) & (j_next < n_boundaries - 1)
    offset = _parabola_vertex_offset(
        s[j_prev], s[j], s[j_next], magnitude[j_prev], magnitude[j], magnitude[j_next]
    )
    offset = jnp.where(fit_ok, offset, 0.0)
    arc_position = s[j] + offset
    # Point in space: linear interpolation between centreline points at the fractional boundary.
    h = jnp.where(offset >= 0, s[j_next] - s[j], s[j] - s[j_prev])
    fraction = jnp.where(h > 0, jnp.abs(offset) / jnp.where(h > 0, h, 1.0), 0.0)
    neighbour = jnp.where(offset >= 0, j_next, j_prev)
    point = c[j] + fraction * (c[neighbour] - c[j])

    kappa_magnitude = jnp.where(interior, jnp.abs(curvature), -1.0)
    j_kappa = jnp.argmax(kappa_magnitude)

    minus_one = jnp.asarray(-1, dtype=j.dtype)
    zero = jnp.zeros((), dtype=turns.dtype)
    return BendPoint(
        has_bend=has_bend,
        boundary=jnp.where(has_bend, j, minus_one),
        arc_position=jnp.where(has_bend, arc_position, -1.0),
        point=jnp.where(has_bend, point, c[0]),
        max_turn_deg=jnp.where(has_bend, jnp.degrees(magnitude[j]), zero),
        turn_deg=jnp.where(has_bend, jnp.degrees(turns[j]), zero),
        region_start=jnp.where(has_bend, region_start, minus_one),
        region_end=jnp.where(has_bend, region_end, minus_one),
        n_regions=n_regions,
        max_curvature_boundary=j_kappa,
        max_curvature=curvature[j_kappa],
        max_curvature_arc_position=s[j_kappa],
    )


def detect_bend(
    positions: Float[Array, "... n_boundaries 2 2"],
    threshold_deg: float = DEFAULT_BEND_THRESHOLD_DEG,
    front_arc_position: float | Float[Array, "..."] | None = None,
    rest_arc_positions: Float[Array, " n_boundaries"] | None = None,
) -> BendPoint:
    """Bend point of the arm (MODEL.md 10; module docstring), vectorised over leading dims.

    ``positions``: (..., N + 1, 2, 2) node positions, m (e.g. every saved time
    of a run). ``threshold_deg``: turn threshold, deg ([H12]: 45).
    ``front_arc_position``: activation-front arc position, m, scalar or
    broadcastable to the leading dims ``...``; None selects the most proximal
    region. ``rest_arc_positions``: (N + 1,) rest arc positions of the
    boundaries, m; None uses the current centreline arc length.
    Returns a :class:`BendPoint` whose fields have leading dims ``...``.
    """
    positions = jnp.asarray(positions)
    if positions.ndim < 3 or positions.shape[-2:] != (2, 2):
        raise ValueError(f"positions must have shape (..., N + 1, 2, 2), got {positions.shape}")
    n_boundaries = positions.shape[-3]
    if n_boundaries < 2:
        raise ValueError(f"positions must hold at least 2 boundaries, got {n_boundaries}")
    if rest_arc_positions is not None:
        rest_arc_positions = jnp.asarray(rest_arc_positions, dtype=positions.dtype)
        if rest_arc_positions.shape != (n_boundaries,):
            raise ValueError(
                f"rest_arc_positions must have shape ({n_boundaries},), "
                f"got {rest_arc_positions.shape}"
            )
    batch = positions.shape[:-3]
    flat = positions.reshape((-1,) + positions.shape[-3:])
    use_front = front_arc_position is not None
    front = 0.0 if front_arc_position is None else front_arc_position
    front = jnp.broadcast_to(jnp.asarray(front, dtype=positions.dtype), batch).reshape(-1)
    threshold_rad = jnp.asarray(math.radians(1.0), dtype=positions.dtype) * threshold_deg
    result = _detect_bend_flat(flat, threshold_rad, front, rest_arc_positions, use_front)
    return jax.tree.map(lambda leaf: leaf.reshape(batch + leaf.shape[1:]), result)


@kernel(few_times=True, jit=jax.jit, static_argnames="use_front")  # once per study
def _detect_bend_flat(flat, threshold_rad, front, rest_arc_positions, use_front):
    """:func:`_detect_bend_one` mapped over the flattened leading dims, compiled once per shape."""

    def one(p, f):
        return _detect_bend_one(p, threshold_rad, f, use_front, rest_arc_positions)

    return jax.vmap(one)(flat, front)
