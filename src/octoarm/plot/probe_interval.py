"""Figure of the probe-interval study, from its Dataset.

:func:`figure_probe_interval`: one column per case (states of the reach and
the bent arm), rows tangential stiffness, ellipse size and orientation of
the major axis relative to the arm tangent, against the probe interval on a
logarithmic axis. Per site (colour): the small-force estimate (lines; solid
with the configuration-only static force, dashed with the external-load
pressure counted as static), the 16-direction estimate at F_ext (markers),
the instantaneous limit (dotted horizontal line; with the external-load
pressure the estimate diverges instead and the thin dotted curve is its
asymptote C / dt^2), the relaxed limits (dash-dot horizontal: configuration
only; long dashes: with the external-load pressure), and the default
interval of the reproduction (grey vertical line). Non-positive values have
no place on a logarithmic axis and are left out. Written atomically as PNG.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib as mpl
import numpy as np
import xarray as xr
from matplotlib.figure import Figure
from matplotlib.ticker import LogLocator

from octoarm.plot._style import new_figure

CO = "configuration_only"
WE = "with_external"
MAX_SITES_DRAWN = 2
STYLE = {CO: "-", WE: "--"}
MARKER = {CO: "o", WE: "x"}
RELAXED_STYLE = {CO: "-.", WE: (0, (8, 3))}
ROWS = (
    ("tangential_stiffness", "tangential stiffness t^T K t (N/m)", True),
    ("size", "ellipse size pi l_max l_min ((N/m)^2)", True),
    ("delta_orientation", "major axis - arm tangent (deg)", False),
)


def _drawn_sites(n_sites: int) -> list[int]:
    """Indices (into the site dim) of the sites drawn: a proximal and a distal one."""
    if n_sites <= MAX_SITES_DRAWN:
        return list(range(n_sites))
    return [n_sites // 4, (3 * n_sites) // 4]


def _positive(values, log: bool):
    values = np.asarray(values, dtype=np.float64)
    return np.where(values > 0, values, np.nan) if log else values


def figure_probe_interval(ds: xr.Dataset) -> Figure:
    """The estimate against dt_probe with both limits, per case (see the module docstring)."""
    cases = list(ds["case"].values)
    variants = [str(v) for v in ds["static_pressure_load"].values]
    dts = ds["probe_interval_s"].values
    fdts = ds["finite_probe_interval_s"].values
    sites = _drawn_sites(ds.sizes["site"])
    colours = mpl.colormaps["tab10"]
    fig = new_figure((max(13.0, 4.2 * len(cases)), 10))
    axes = fig.subplots(len(ROWS), len(cases), squeeze=False, sharex=True)
    default = float(ds.attrs.get("default_probe_interval_s", 0.002))
    for ci, case in enumerate(cases):
        for ri, (metric, label, log) in enumerate(ROWS):
            ax = axes[ri, ci]
            for k, si in enumerate(sites):
                colour = colours(k)
                for vi, var in enumerate(variants):
                    small = ds[f"small_force_{metric}"].values[ci, si, vi]
                    valid = ds["small_force_valid"].values[ci, si, vi]
                    ax.plot(dts, _positive(np.where(valid, small, np.nan), log), STYLE.get(var, ":"),
                            color=colour, lw=1.4)
                    fin = ds[f"finite_{metric}"].values[ci, si, vi]
                    ax.plot(fdts, _positive(fin, log), MARKER.get(var, "s"), color=colour,
                            ms=5, mfc="none" if var == WE else colour)
                    if not ds["relaxed_singular"].values[ci, si]:
                        ax.axhline(float(ds[f"relaxed_{metric}"].values[ci, si, vi]), color=colour,
                                   ls=RELAXED_STYLE.get(var, ":"), lw=0.9)
                    if ds["instantaneous_exists"].values[ci, si, vi]:
                        ax.axhline(float(ds[f"instantaneous_{metric}"].values[ci, si, vi]),
                                   color=colour, ls=":", lw=1.2)
                    elif metric == "tangential_stiffness":
                        c_tt = float(ds["divergence_tangential"].values[ci, si, vi])
                        short = dts[dts <= 1e-3]
                        ax.plot(short, _positive(c_tt / short**2, log), ":", color=colour, lw=0.8)
            ax.axvline(default, color="0.5", lw=0.8)
            ax.set_xscale("log")
            if log:
                ax.set_yscale("log")
            for axis in (ax.xaxis, ax.yaxis) if log else (ax.xaxis,):
                # at most ~8 labelled decades and minor ticks at 2 and 5: the C/dt^2 asymptote spans
                # up to 20 decades, and every minor tick there made the figure take seconds to draw
                axis.set_major_locator(LogLocator(numticks=8))
                axis.set_minor_locator(LogLocator(subs=(2.0, 5.0), numticks=8))
            ax.grid(alpha=0.3, which="both")
            if ci == 0:
                ax.set_ylabel(label)
            if ri == len(ROWS) - 1:
                ax.set_xlabel("probe interval dt_probe (s)")
        axes[0, ci].set_title(str(ds["case_description"].values[ci]))
    handles = _legend_handles(ds, sites, variants, colours, default)
    fig.legend(handles=handles, loc="outside lower center", ncol=3, fontsize=8)
    fig.suptitle("Stiffness estimate against the probe interval, with its instantaneous (dt -> 0) "
                 "and relaxed (dt -> infinity) limits")
    return fig


def _legend_handles(ds, sites, variants, colours, default):
    from matplotlib.lines import Line2D

    handles = [
        Line2D([], [], color=colours(k), lw=2,
               label=f"site at {1e3 * float(ds['site_arc_position'].values[si]):.0f} mm")
        for k, si in enumerate(sites)
    ]
    names = {CO: "configuration-only static force", WE: "with external-load pressure"}
    for var in variants:
        handles.append(Line2D([], [], color="k", ls=STYLE.get(var, ":"),
                              label=f"small-force estimate, {names.get(var, var)}"))
        handles.append(Line2D([], [], color="k", ls="none", marker=MARKER.get(var, "s"),
                              mfc="none" if var == WE else "k",
                              label=f"16-direction estimate, F_ext = {ds.attrs.get('probe_force_n', 0.01):g} N"))
        handles.append(Line2D([], [], color="k", ls=RELAXED_STYLE.get(var, ":"), lw=0.9,
                              label=f"relaxed limit, {names.get(var, var)}"))
    handles.append(Line2D([], [], color="k", ls=":", lw=1.2,
                          label="instantaneous limit (configuration-only); thin: C/dt^2 asymptote"))
    handles.append(Line2D([], [], color="0.5", lw=0.8, label=f"default dt_probe = {default * 1e3:g} ms"))
    return handles
