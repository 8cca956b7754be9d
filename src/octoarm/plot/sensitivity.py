"""The growth of small differences along a motion (issue 22): rates through time, where along the arm."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from octoarm.plot._style import new_figure


def _moving_mean(x: np.ndarray, width: int) -> np.ndarray:
    if width <= 1:
        return x
    kernel = np.ones(width) / width
    return np.convolve(x, kernel, mode="same")


def growth_figure(growth, arc_positions_m, *, window_s: float = 0.02, twin=None) -> Figure:
    """Two panels: the leading growth rate through the motion, and where along the arm it acts.

    ``growth``: a :class:`octoarm.sim.sensitivity.GrowthRates`; ``arc_positions_m``: (N + 1,)
    rest arc position of each boundary (m). ``window_s``: the moving window (s) over which the
    leading direction's local rate is averaged (a complex pair makes it oscillate within one
    period). ``twin``: optional ``(times_s, actual, predicted)``, the weighted norm of the
    difference of two runs and of the tangent model's prediction, drawn on a log axis.
    """
    t = np.asarray(growth.times_s)
    dt = float(np.median(np.diff(t))) if t.size > 1 else window_s
    width = max(1, int(round(window_s / dt)))
    fig = new_figure((8.0, 7.5))
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    ax1.plot(t, _moving_mean(growth.local_rate_per_s[:, 0], width), color="C0",
             label=f"leading direction, {window_s * 1e3:.0f} ms mean")
    ax1.plot(t, growth.ftle_per_s[:, 0], color="C1", label="finite-time exponent from t = 0")
    ax1.plot(t, growth.max_real_eigenvalue_per_s, color="0.5", lw=0.8,
             label="max Re eig of the frozen linearisation")
    ax1.axhline(0.0, color="k", lw=0.6)
    ax1.set_ylabel("growth rate (1/s)")
    ax1.legend(loc="upper right", fontsize=8)
    if twin is not None:
        tt, actual, predicted = twin
        ax1b = ax1.twinx()
        ax1b.semilogy(tt, actual, color="C3", lw=0.8, label="two runs: |difference|")
        ax1b.semilogy(tt, predicted, color="C3", lw=0.8, ls="--", label="tangent model")
        top = float(np.nanmax(actual))
        ax1b.set_ylim(float(np.nanmin(actual)) / 10.0, top * 1e4)  # the prediction leaves the
        ax1b.set_ylabel("weighted difference (1)")                 # axis when the runs saturate
        ax1b.legend(loc="lower right", fontsize=8)
    share = np.asarray(growth.leading_share)
    mesh = ax2.pcolormesh(t, np.asarray(arc_positions_m) * 1e3, share.T, shading="nearest",
                          cmap="viridis", vmin=0.0, vmax=max(float(share.max()), 1e-12))
    fig.colorbar(mesh, ax=ax2, label="share of the leading direction (1)")
    ax2.set_ylabel("arc position from the base (mm)")
    ax2.set_xlabel("time (s)")
    fig.suptitle("Growth of small differences along the motion")
    return fig
