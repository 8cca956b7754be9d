"""Figures of the robustness study (Held et al. 2012, Section VI, Figure 13), from its Dataset.

* :func:`figure13`: percent change of the tangential stiffness per segment,
  probe force 0.1 N against the 0.01 N baseline (the paper's Figure 13), on
  a linear and a logarithmic axis (the proximal changes are orders of
  magnitude below the distal ones);
* :func:`sweep_figure`: for a few segments, the error against the exact
  F -> 0 limit versus the probe force (log-log, with an F^2 guide), the
  stiffness against the probe interval relative to its 2 ms value (with a
  1/dt guide), and the 0.1-vs-0.01 N change of segments 1-15 and 16-20 at
  each interval.

Segment n is site n - 1 (the boundary at the distal end of segment n).
Written atomically as PNG; units on every axis.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib as mpl
import numpy as np
import xarray as xr
from matplotlib.figure import Figure

from octoarm.plot._style import new_figure

PAPER_PROXIMAL_PCT = 1.0
PAPER_DISTAL_PCT = 41.0
N_PROXIMAL = 15


def _index(values, target) -> int:
    return int(np.argmin(np.abs(np.asarray(values) - target)))


def figure13(ds: xr.Dataset) -> Figure:
    """Figure 13: percent change per segment of the tangential stiffness, 0.1 N vs 0.01 N."""
    ji = _index(ds["probe_interval_s"].values, ds.attrs["baseline_interval_s"])
    jl = _index(ds["force_n"].values, ds.attrs["large_force_n"])
    seg = ds["segment"].values
    change = ds["percent_change"].values[ji, jl]
    fig = new_figure((9, 7))
    ax_lin, ax_log = fig.subplots(2, 1, sharex=True)
    colors = np.where(seg <= N_PROXIMAL, "#1565c0", "#c62828")
    ax_lin.bar(seg, np.nan_to_num(change), color=colors)
    ax_lin.axhline(0.0, color="black", lw=0.8)
    ax_lin.set_ylabel("change of tangential stiffness (%)")
    ax_log.semilogy(seg, np.abs(change), "o-", color="black", label="octoarm |change|")
    if "percent_change_alt" in ds:
        alt = ds["percent_change_alt"].values[ji, jl]
        ax_log.semilogy(seg, np.abs(alt), "s--", color="#6a1b9a", ms=4, alpha=0.8,
                        label=f"static pressure: {ds.attrs.get('static_pressure_load_alt')}")
    ax_log.axhline(PAPER_PROXIMAL_PCT, color="#1565c0", ls=":",
                   label=f"paper: < {PAPER_PROXIMAL_PCT:g} % for segments 1-{N_PROXIMAL}")
    ax_log.axhline(PAPER_DISTAL_PCT, color="#c62828", ls=":",
                   label=f"paper: up to {PAPER_DISTAL_PCT:g} % for the last 5")
    ax_log.set_ylabel("|change| (%)")
    ax_log.set_xlabel("segment number (1 = base; site at its distal end)")
    ax_log.set_xticks(seg)
    ax_log.legend(fontsize=8)
    for ax in (ax_lin, ax_log):
        ax.grid(alpha=0.3)
    fig.suptitle(
        f"Tangential stiffness at the end of reaching (t = {ds.attrs['reaching_time_s']:g} s): "
        f"F_ext = {ds.attrs['large_force_n']:g} N against {ds.attrs['baseline_force_n']:g} N, "
        f"dt_probe = {ds['probe_interval_s'].values[ji] * 1e3:g} ms"
    )
    return fig


def _sweep_segments(n_sites: int) -> list[int]:
    """A few segments spread along the arm (for N = 20: 5, 10, 15, 18, 20)."""
    picks = np.round(np.array([0.25, 0.5, 0.75, 0.9, 1.0]) * n_sites).astype(int)
    return sorted({int(max(p, 1)) for p in picks})


def sweep_figure(ds: xr.Dataset) -> Figure:
    """Error vs probe force, change vs probe interval, and the Figure 13 change vs interval."""
    forces = ds["force_n"].values
    intervals = ds["probe_interval_s"].values
    ji = _index(intervals, ds.attrs["baseline_interval_s"])
    jf = _index(forces, ds.attrs["baseline_force_n"])
    jl = _index(forces, ds.attrs["large_force_n"])
    segs = _sweep_segments(ds.sizes["site"])
    cmap = mpl.colormaps["viridis"]
    fig = new_figure((15, 5))
    ax_f, ax_i, ax_r = fig.subplots(1, 3)
    exact = bool(np.isfinite(ds["tangential_stiffness_linear"].values[ji]).any())
    if exact:
        err = np.abs(ds["percent_error_vs_linear"].values)  # (I, F, S)
        ref_text = "k(F -> 0)"
    else:  # no exact limit in this run (--quick): against the smallest swept force
        tan = ds["tangential_stiffness"].values
        err = np.abs(100.0 * (tan - tan[:, :1]) / tan[:, :1])
        ref_text = f"k({forces[0]:g} N)"
    for n, seg in enumerate(segs):
        col = cmap(n / max(len(segs) - 1, 1))
        s = seg - 1
        e = err[ji, :, s]
        ax_f.loglog(forces, np.where(e > 0, e, np.nan), "o-", color=col, label=f"segment {seg}")
        ratio = 1.0 + ds["interval_percent_change"].values[:, s] / 100.0
        ax_i.loglog(intervals * 1e3, np.where(ratio > 0, ratio, np.nan), "o-", color=col,
                    label=f"segment {seg}")
    # F^2 guide through the median error at the largest force
    top = np.nanmedian(err[ji, -1, [s - 1 for s in segs]])
    if np.isfinite(top) and top > 0:
        ax_f.loglog(forces, top * (forces / forces[-1]) ** 2, "k:", label="slope 2 (F^2)")
    ax_f.axvline(forces[jf], color="grey", lw=0.8)
    ax_f.set_xlabel("probe force F_ext (N)")
    ax_f.set_ylabel(f"|k(F) - {ref_text}| / {ref_text} (%)")
    ax_f.set_title(("error against the exact limit" if exact else
                    f"change against {forces[0]:g} N (no exact limit: --quick)")
                   + f", dt_probe = {intervals[ji] * 1e3:g} ms", fontsize=9)
    ax_i.loglog(intervals * 1e3, intervals[ji] / intervals, "k:", label="1 / dt_probe")
    ax_i.axvline(intervals[ji] * 1e3, color="grey", lw=0.8)
    ax_i.set_xlabel("probe interval dt_probe (ms)")
    ax_i.set_ylabel(f"k(dt_probe) / k({intervals[ji] * 1e3:g} ms) (-)")
    ax_i.set_title(f"tangential stiffness vs interval, F_ext = {forces[jf]:g} N")
    change = np.abs(ds["percent_change"].values[:, jl])  # (I, S)
    seg_all = ds["segment"].values
    for mask, label, col in ((seg_all <= N_PROXIMAL, f"segments 1-{N_PROXIMAL}", "#1565c0"),
                             (seg_all > N_PROXIMAL, f"segments {N_PROXIMAL + 1}-", "#c62828")):
        if mask.any():
            sub = change[:, mask]
            # an interval whose probes all went unstable in this group has no maximum
            worst = np.where(np.isfinite(sub).any(axis=1),
                             np.max(np.where(np.isfinite(sub), sub, -np.inf), axis=1), np.nan)
            ax_r.loglog(intervals * 1e3, worst, "o-", color=col, label=label)
    ax_r.axhline(PAPER_PROXIMAL_PCT, color="#1565c0", ls=":", label="paper, segments 1-15")
    ax_r.axhline(PAPER_DISTAL_PCT, color="#c62828", ls=":", label="paper, last 5")
    ax_r.set_xlabel("probe interval dt_probe (ms)")
    ax_r.set_ylabel("max |change|, 0.1 N vs 0.01 N (%)")
    ax_r.set_title("Figure 13's change at each interval")
    for ax in (ax_f, ax_i, ax_r):
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    for ax in (ax_i, ax_r):  # the swept intervals as plain tick labels
        ax.set_xticks(intervals * 1e3, [f"{v * 1e3:g}" for v in intervals])
        ax.xaxis.set_minor_locator(mpl.ticker.NullLocator())
    fig.suptitle("Where the perturbation estimate is trustworthy (end of reaching)")
    return fig
