"""Figure of the identification study (:mod:`octoarm.experiments.identify`), from ``identify.nc``.

:func:`figure_identify`: the paper's verdict rows (one line each) against the
study's points (one column each, labelled by what they change from the spec
default): green where the row agrees with the paper, red where it does not,
grey where the point gives no verdict (failed, or the row has none); each
cell shows octoarm's value (3 significant digits). The rows the consistent
setting was chosen on are marked with an asterisk, the chosen column framed.
Written atomically as PNG.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import xarray as xr
from matplotlib.colors import ListedColormap
from matplotlib.patches import Rectangle

from octoarm.plot._style import new_figure, save_figure

_COLOURS = ListedColormap(["#f4a6a6", "#a8dba8"])  # 0: disagrees, 1: agrees


def figure_identify(ds: xr.Dataset, path: str | Path, *, chosen: int | None = None) -> Path:
    """Draw the rows x points verdict map of ``ds`` to ``path`` (PNG) and return the path.

    ``chosen``: the index of the point to frame (the consistent setting).
    """
    agrees = np.asarray(ds["row_agrees"].values, dtype=float).T  # row x point
    value = np.asarray(ds["row_value"].values, dtype=float).T
    rows = [str(r) for r in ds["row"].values]
    selection = set(str(ds.attrs.get("selection_rows", "")).split())
    labels = [str(c) for c in ds["change"].values]
    n_rows, n_points = agrees.shape
    fig = new_figure((max(6.0, 1.2 + 0.9 * n_points), 1.4 + 0.32 * n_rows))
    ax = fig.add_subplot()
    ax.set_facecolor("#dddddd")
    ax.imshow(np.ma.masked_invalid(agrees), cmap=_COLOURS, vmin=0, vmax=1, aspect="auto",
              interpolation="nearest")
    for i in range(n_rows):
        for p in range(n_points):
            v = value[i, p]
            ax.text(p, i, "" if np.isnan(v) else f"{v:.3g}", ha="center", va="center", fontsize=6)
    ax.set_yticks(range(n_rows), [f"{r} *" if r in selection else r for r in rows], fontsize=7)
    ax.set_xticks(range(n_points), [lab.replace(", ", "\n") for lab in labels], fontsize=6,
                  rotation=40, ha="right")
    if chosen is not None:
        ax.add_patch(Rectangle((chosen - 0.5, -0.5), 1, n_rows, fill=False, lw=2, ec="black"))
    ax.set_title("The paper's verdict rows at each setting (green: agrees, red: does not, grey: no "
                 "verdict;\ncell: octoarm's value in the row's unit; *: rows the setting is chosen on"
                 + ("; framed: the chosen setting)" if chosen is not None else ")"), fontsize=8)
    ax.set_xlabel("setting (change from the spec default)", fontsize=8)
    return save_figure(fig, path)


__all__ = ["figure_identify"]
