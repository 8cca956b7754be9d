"""The one way octoarm's figures are made and saved.

Figures are :class:`matplotlib.figure.Figure` objects with an Agg canvas
attached, never pyplot's global figures: drawing needs no display and leaves
no state behind, and a caller may restyle, show or save a figure returned by
a ``figureN(ds) -> Figure`` function.  :func:`save_figure` writes one
atomically (:func:`octoarm.io.netcdf.atomic_path`), so a reader sees the
previous file or the complete new one.
"""

from __future__ import annotations

import os
from pathlib import Path

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from octoarm.io.netcdf import atomic_path

#: Resolution (dots per inch) of the study figures.
FIGURE_DPI = 110.0


def new_figure(figsize: tuple[float, float], dpi: float = FIGURE_DPI) -> Figure:
    """A new figure of ``figsize`` (in) at ``dpi``, with constrained layout and an Agg canvas."""
    figure = Figure(figsize=figsize, dpi=dpi, layout="constrained")
    FigureCanvasAgg(figure)
    return figure


def save_figure(figure: Figure, path: str | os.PathLike[str], *, dpi: float | None = None) -> Path:
    """Write ``figure`` atomically to ``path`` as PNG and return the path.

    Args:
        figure: the figure (from :func:`new_figure` or any
            :class:`~matplotlib.figure.Figure`).
        path: destination file; parent directories are created.
        dpi: resolution; ``None`` keeps the figure's own.
    """
    path = Path(path)
    with atomic_path(path) as tmp:
        figure.savefig(tmp, format="png", dpi=dpi if dpi is not None else "figure")
    return path


__all__ = ["FIGURE_DPI", "new_figure", "save_figure"]
