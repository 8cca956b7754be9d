"""Drawing the arm: one frame, snapshot series and GIF animations.

The arm is drawn as the paper's figures draw it (Held, Yekutieli & Flash,
ICRA 2012, figs. 1 and 5-7; Yekutieli et al. 2005): segment ``k`` is the
filled quadrilateral ``(v_k, v_k+1, d_k+1, d_k)`` of its four nodes,
coloured by a per-segment value, by default its activation on a
green (0, relaxed) -> yellow -> red (1, fully active) scale.

Positions follow :mod:`octoarm.model.layout`: ``(N+1, 2, 2)`` arrays
``[boundary, side (VENTRAL, DORSAL), (x, y)]`` in metres.  Every plot here is
drawn in millimetres (axis labels ``x (mm)``, ``y (mm)``), with equal aspect.

Figures are built with :class:`matplotlib.figure.Figure` on the Agg canvas
(no display, no pyplot global state) and every file is written atomically
(temporary file, then rename: :func:`octoarm.io.netcdf.atomic_path`).
GIFs are written by Pillow, frame by frame as :class:`matplotlib.animation.PillowWriter`
writes them; no ffmpeg is needed.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np
from PIL import Image
from matplotlib.axes import Axes
from matplotlib.cm import ScalarMappable
from matplotlib.collections import PolyCollection
from matplotlib.colors import Colormap, LinearSegmentedColormap, Normalize
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from octoarm.io.netcdf import atomic_path
from octoarm.model.layout import DORSAL, VENTRAL
from octoarm.plot._style import new_figure, save_figure

#: Activation colour scale of the paper's figures: green (0) -> yellow -> red (1).
ACTIVATION_CMAP: Colormap = LinearSegmentedColormap.from_list(
    "octoarm_activation", ["#1a9641", "#ffff33", "#d7191c"]
)

#: Millimetres per metre: every plot is drawn in mm.
MM_PER_M = 1.0e3

#: Colorbar label of activation plots.
ACTIVATION_LABEL = "activation (0-1)"

#: Fraction of the arm's extent added around it as axis margin.
AXIS_MARGIN_FRACTION = 0.05

#: Axis margin (mm) when the arm has no extent at all (every node at one point).
MIN_AXIS_MARGIN_MM = 1.0

#: Type of the per-frame overlay callback of :func:`animate_arm`.
Overlay = Callable[[Axes, int], object]


class ArmArtists(NamedTuple):
    """The artists :func:`draw_arm` adds to an axes.

    Attributes:
        segments: one filled quadrilateral per segment, coloured by value; also
            a :class:`~matplotlib.cm.ScalarMappable` usable for a colorbar.
        outline: the arm's outline (ventral side, tip, dorsal side, base) as
            one closed line, or ``None`` when ``outline=False``.
    """

    segments: PolyCollection
    outline: Line2D | None


# --------------------------------------------------------------------------- checks


def _arm_positions(positions: object, name: str = "positions") -> np.ndarray:
    """``positions`` as a float array of shape (N+1, 2, 2), N >= 1."""
    array = np.asarray(positions, dtype=float)
    if array.ndim != 3 or array.shape[1:] != (2, 2) or array.shape[0] < 2:
        raise ValueError(
            f"{name} must have shape (N+1, 2 sides, 2 xy) with N >= 1 segments, "
            f"got shape {array.shape}"
        )
    return array


def _series(
    times: object, positions: object, segment_values: object
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Validated (T,), (T, N+1, 2, 2), (T, N) float arrays of one trajectory."""
    t = np.asarray(times, dtype=float)
    x = np.asarray(positions, dtype=float)
    a = np.asarray(segment_values, dtype=float)
    if t.ndim != 1 or t.size < 1:
        raise ValueError(f"times must have shape (T,) with T >= 1, got shape {t.shape}")
    if x.ndim != 4 or x.shape[0] != t.size or x.shape[2:] != (2, 2) or x.shape[1] < 2:
        raise ValueError(
            f"positions must have shape (T={t.size}, N+1, 2, 2) with N >= 1, got shape {x.shape}"
        )
    n_segments = x.shape[1] - 1
    if a.shape != (t.size, n_segments):
        raise ValueError(
            f"segment_values must have shape (T={t.size}, N={n_segments}), got shape {a.shape}"
        )
    for name, values in (("times", t), ("positions", x)):
        if not np.all(np.isfinite(values)):
            raise ValueError(f"{name} holds non-finite (NaN or inf) values")
    return t, x, a


def frame_indices(n_times: int, n_frames: int) -> np.ndarray:
    """Indices of ``n_frames`` times evenly spread over ``n_times`` (first and last included).

    Args:
        n_times: number of available times T >= 1.
        n_frames: number wanted, >= 1; at most T are returned.

    Returns:
        Sorted unique ``int`` indices into the time axis, shape ``(min(n_frames, T),)``.
    """
    if n_times < 1 or n_frames < 1:
        raise ValueError(f"need n_times >= 1 and n_frames >= 1, got {n_times}, {n_frames}")
    count = min(n_frames, n_times)
    return np.unique(np.round(np.linspace(0, n_times - 1, count)).astype(int))


def arm_limits_mm(positions: np.ndarray) -> tuple[tuple[float, float], tuple[float, float]]:
    """Axis limits (mm) holding every node of ``positions`` with a margin.

    Args:
        positions: node positions (..., N+1, 2, 2) in m (any leading shape,
            e.g. (T, N+1, 2, 2) for fixed limits over a whole motion).

    Returns:
        ``((x_min, x_max), (y_min, y_max))`` in mm, widened on each side by
        :data:`AXIS_MARGIN_FRACTION` of the larger extent (or
        :data:`MIN_AXIS_MARGIN_MM` if the extent is zero).
    """
    xy = np.asarray(positions, dtype=float).reshape(-1, 2) * MM_PER_M
    low, high = xy.min(axis=0), xy.max(axis=0)
    extent = float(np.max(high - low))
    margin = AXIS_MARGIN_FRACTION * extent if extent > 0 else MIN_AXIS_MARGIN_MM
    return (
        (float(low[0] - margin), float(high[0] + margin)),
        (float(low[1] - margin), float(high[1] + margin)),
    )


# --------------------------------------------------------------------------- drawing


def segment_polygons_mm(positions: np.ndarray) -> np.ndarray:
    """Segment quadrilaterals (v_k, v_k+1, d_k+1, d_k) in mm.

    Args:
        positions: node positions (N+1, 2, 2) in m.

    Returns:
        Array (N, 4, 2) of polygon vertices in mm.
    """
    p = _arm_positions(positions) * MM_PER_M
    v, d = p[:, VENTRAL], p[:, DORSAL]
    return np.stack([v[:-1], v[1:], d[1:], d[:-1]], axis=1)


def draw_arm(
    ax: Axes,
    positions: object,
    segment_values: object,
    cmap: Colormap | str | None = None,
    vmin: float = 0.0,
    vmax: float = 1.0,
    outline: bool = True,
) -> ArmArtists:
    """Draw one arm configuration as coloured segment quadrilaterals.

    Args:
        ax: the axes to draw on; its aspect is set equal and its axes labelled
            ``x (mm)`` and ``y (mm)``; limits are autoscaled to the data (set
            them afterwards for fixed limits).
        positions: node positions (N+1, 2, 2) in m, layout of
            :mod:`octoarm.model.layout`.
        segment_values: one value per segment, shape (N,) (typically the
            segment's activation, 0-1), mapped to colour through
            ``Normalize(vmin, vmax)``.
        cmap: colormap or its name; default :data:`ACTIVATION_CMAP`
            (green low, yellow, red high).
        vmin, vmax: values mapped to the ends of the colour scale.
        outline: draw thin black edges around each segment and a closed
            outline of the whole arm.

    Returns:
        :class:`ArmArtists` ``(segments, outline)``; ``segments`` is the
        :class:`~matplotlib.collections.PolyCollection` (usable for a colorbar).

    Raises:
        ValueError: shapes disagree.
    """
    p = _arm_positions(positions)
    values = np.asarray(segment_values, dtype=float)
    n_segments = p.shape[0] - 1
    if values.shape != (n_segments,):
        raise ValueError(
            f"segment_values must have shape (N={n_segments},), got shape {values.shape}"
        )
    polygons = segment_polygons_mm(p)
    segments = PolyCollection(
        list(polygons),
        array=values,
        cmap=ACTIVATION_CMAP if cmap is None else cmap,
        norm=Normalize(vmin=vmin, vmax=vmax),
        edgecolors="black" if outline else "face",
        linewidths=0.4 if outline else 0.0,
        zorder=2,
    )
    ax.add_collection(segments, autolim=True)
    outline_line = None
    if outline:
        mm = p * MM_PER_M
        ring = np.concatenate([mm[:, VENTRAL], mm[::-1, DORSAL], mm[:1, VENTRAL]], axis=0)
        (outline_line,) = ax.plot(ring[:, 0], ring[:, 1], color="black", linewidth=1.0, zorder=3)
    ax.autoscale_view()
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    return ArmArtists(segments, outline_line)


def _single_figsize(limits: tuple[tuple[float, float], tuple[float, float]]) -> tuple[float, float]:
    """Figure size (in) of one arm panel plus colorbar, following the limits' aspect."""
    (x0, x1), (y0, y1) = limits
    aspect = (y1 - y0) / (x1 - x0)
    width = 7.0
    return width, float(np.clip(width * 0.8 * aspect + 1.2, 3.0, 7.0))


def _colorbar(
    figure: Figure,
    axes: Axes | Sequence[Axes],
    cmap: Colormap | str,
    vmin: float,
    vmax: float,
    label: str,
) -> None:
    mappable = ScalarMappable(norm=Normalize(vmin=vmin, vmax=vmax), cmap=cmap)
    figure.colorbar(mappable, ax=axes, label=label)


def _set_limits(ax: Axes, limits: tuple[tuple[float, float], tuple[float, float]]) -> None:
    ax.set_xlim(*limits[0])
    ax.set_ylim(*limits[1])
    ax.set_aspect("equal", adjustable="box")


def plot_snapshots(
    times: object,
    positions: object,
    segment_values: object,
    out_dir: str | os.PathLike[str],
    n_snapshots: int = 6,
    prefix: str = "arm",
    *,
    cmap: Colormap | str | None = None,
    vmin: float = 0.0,
    vmax: float = 1.0,
    colorbar_label: str = ACTIVATION_LABEL,
    dpi: float = 100.0,
) -> list[Path]:
    """PNG snapshots of a motion: one file per chosen time and one with all of them.

    The ``n_snapshots`` times are spread evenly over the trajectory, first and
    last included.  Every panel has the same axis limits (fitting the arm over
    the whole trajectory, not just the chosen times), a title ``t = ... s``
    and a colorbar labelled ``colorbar_label``.

    Args:
        times: output times (T,) in s.
        positions: node positions (T, N+1, 2, 2) in m.
        segment_values: per-segment values (T, N), typically activations 0-1.
        out_dir: folder for the PNGs (created if missing).
        n_snapshots: number of times to draw (>= 1; at most T are drawn).
        prefix: file name prefix.
        cmap, vmin, vmax: colour scale, as in :func:`draw_arm`.
        colorbar_label: colorbar label.
        dpi: resolution (dots per inch).

    Returns:
        Paths written: ``{prefix}_snapshot_{j:02d}.png`` for each chosen time
        ``j = 0..n-1`` in time order, then ``{prefix}_snapshots.png`` (all
        snapshots side by side on a grid of at most 3 columns).  Each is
        written atomically.

    Raises:
        ValueError: shapes disagree, times or positions are not finite, or
            ``n_snapshots < 1``.
    """
    t, x, a = _series(times, positions, segment_values)
    if n_snapshots < 1:
        raise ValueError(f"n_snapshots must be >= 1, got {n_snapshots}")
    cmap = ACTIVATION_CMAP if cmap is None else cmap
    out_dir = Path(out_dir)
    chosen = frame_indices(t.size, n_snapshots)
    limits = arm_limits_mm(x)
    written: list[Path] = []

    for j, index in enumerate(chosen):
        figure = new_figure(_single_figsize(limits), dpi)
        ax = figure.add_subplot()
        draw_arm(ax, x[index], a[index], cmap=cmap, vmin=vmin, vmax=vmax)
        _set_limits(ax, limits)
        ax.set_title(f"t = {t[index]:.3f} s")
        _colorbar(figure, ax, cmap, vmin, vmax, colorbar_label)
        written.append(save_figure(figure, out_dir / f"{prefix}_snapshot_{j:02d}.png", dpi=dpi))

    n_cols = min(3, chosen.size)
    n_rows = -(-chosen.size // n_cols)
    panel_w, panel_h = _single_figsize(limits)
    figure = new_figure((panel_w * 0.75 * n_cols, (panel_h * 0.75) * n_rows + 0.5), dpi)
    grid = figure.subplots(n_rows, n_cols, squeeze=False, sharex=True, sharey=True)
    for j, ax in enumerate(grid.flat):
        if j >= chosen.size:
            ax.set_visible(False)
            continue
        index = chosen[j]
        draw_arm(ax, x[index], a[index], cmap=cmap, vmin=vmin, vmax=vmax)
        _set_limits(ax, limits)
        ax.set_title(f"t = {t[index]:.3f} s")
        ax.label_outer()
    _colorbar(figure, list(grid.flat), cmap, vmin, vmax, colorbar_label)
    written.append(save_figure(figure, out_dir / f"{prefix}_snapshots.png", dpi=dpi))
    return written


def animate_arm(
    times: object,
    positions: object,
    segment_values: object,
    path: str | os.PathLike[str],
    fps: int = 20,
    max_frames: int = 120,
    overlay: Overlay | None = None,
    *,
    cmap: Colormap | str | None = None,
    vmin: float = 0.0,
    vmax: float = 1.0,
    colorbar_label: str = ACTIVATION_LABEL,
    dpi: float = 80.0,
) -> Path:
    """GIF animation of a motion, written atomically with Pillow (no ffmpeg).

    At most ``max_frames`` frames are drawn, at times spread evenly over the
    trajectory (first and last included); the axis limits are fixed over the
    whole motion and each frame is titled ``t = ... s``.

    Args:
        times: output times (T,) in s.
        positions: node positions (T, N+1, 2, 2) in m.
        segment_values: per-segment values (T, N), typically activations 0-1.
        path: destination ``.gif`` file (parent folders are created).
        fps: frames per second of the GIF (>= 1).
        max_frames: most frames drawn (>= 1).
        overlay: optional callable ``overlay(ax, frame_index)`` called after
            the arm is drawn on each frame, ``frame_index`` being the index
            into ``times`` (0..T-1) of that frame, to draw extra artists (e.g.
            stiffness ellipses) in mm data coordinates.  Its artists last only
            for that frame: the axes are cleared before the next one.
        cmap, vmin, vmax: colour scale, as in :func:`draw_arm`.
        colorbar_label: colorbar label.
        dpi: resolution (dots per inch).

    Returns:
        ``Path(path)``.

    Raises:
        ValueError: shapes disagree, times or positions are not finite,
            ``fps < 1`` or ``max_frames < 1``.
    """
    t, x, a = _series(times, positions, segment_values)
    if fps < 1 or max_frames < 1:
        raise ValueError(
            f"need fps >= 1 and max_frames >= 1, got fps={fps}, max_frames={max_frames}"
        )
    cmap = ACTIVATION_CMAP if cmap is None else cmap
    path = Path(path)
    chosen = frame_indices(t.size, max_frames)
    limits = arm_limits_mm(x)

    figure = new_figure(_single_figsize(limits), dpi)
    ax = figure.add_subplot()
    _colorbar(figure, ax, cmap, vmin, vmax, colorbar_label)
    frames = []
    drawn: list = []
    for index in chosen:
        # the axes, their ticks and limits stay; only the last frame's artists go (clearing
        # the axes rebuilt every tick per frame: 60 % of a frame's cost)
        for artist in drawn:
            artist.remove()
        kept = set(ax.get_children())
        draw_arm(ax, x[index], a[index], cmap=cmap, vmin=vmin, vmax=vmax)
        _set_limits(ax, limits)
        ax.set_title(f"t = {t[index]:.3f} s")
        if overlay is not None:
            overlay(ax, int(index))
        drawn = [artist for artist in ax.get_children() if artist not in kept]
        figure.canvas.draw()  # once (savefig drew twice: a layout pass, then the pixels)
        frame = Image.fromarray(np.asarray(figure.canvas.buffer_rgba()).copy(), "RGBA")
        # opaque frames as RGB, which GIF's palette conversion takes better (as PillowWriter)
        frames.append(frame if frame.getextrema()[3][0] < 255 else frame.convert("RGB"))
        # the limits are fixed, so the first frame's constrained layout holds for every frame;
        # keeping it saves re-solving the layout per frame
        figure.set_layout_engine("none")
    with atomic_path(path) as tmp:  # as matplotlib's PillowWriter writes its frames
        frames[0].save(tmp, format="GIF", save_all=True, append_images=frames[1:],
                       duration=int(1000 / fps), loop=0)
    return path


__all__ = [
    "ACTIVATION_CMAP",
    "ACTIVATION_LABEL",
    "ArmArtists",
    "Overlay",
    "animate_arm",
    "arm_limits_mm",
    "draw_arm",
    "frame_indices",
    "plot_snapshots",
    "segment_polygons_mm",
]
