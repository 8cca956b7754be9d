"""Figures of the stiffness studies (Held et al. 2012, Figures 1-3), from a study Dataset.

Every figure is written atomically as PNG; units are on every axis. Ellipses
are drawn with semi-axes proportional to the eigenvalues of the symmetrised
stiffness along their eigenvectors, each scaled so its major semi-axis has a
fixed length on the page ("scaled to appear roughly the same size, shape and
angle preserved", the paper's Figure 2). Negative minor eigenvalues (a site
that is unstable in that direction, e.g. the floppy unactivated distal arm)
are drawn as a degenerate ellipse of zero minor axis.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import xarray as xr
from matplotlib.figure import Figure

from octoarm.plot._style import new_figure
from octoarm.plot.arm import ACTIVATION_CMAP, ACTIVATION_LABEL, animate_arm, arm_limits_mm, draw_arm

MM_PER_M = 1e3


def ellipse_points_mm(center_mm, eig_major, eig_minor, orientation_deg, major_mm, n=48):
    """Outline (n, 2) in mm of a stiffness ellipse scaled to a major semi-axis of ``major_mm``."""
    ratio = 0.0 if eig_major <= 0 else max(eig_minor, 0.0) / eig_major
    th = np.linspace(0, 2 * np.pi, n)
    a = np.deg2rad(orientation_deg)
    u = np.array([np.cos(a), np.sin(a)])
    v = np.array([-np.sin(a), np.cos(a)])
    pts = major_mm * (np.cos(th)[:, None] * u + ratio * np.sin(th)[:, None] * v)
    return np.asarray(center_mm) + pts


def draw_ellipses(ax, ds: xr.Dataset, ti: int, major_mm: float, color="#7b1fa2"):
    """Draw the ellipses of every site at time index ``ti`` on ``ax`` (mm)."""
    for s in range(ds.sizes["site"]):
        c = MM_PER_M * ds["site_point"].values[ti, s]
        pts = ellipse_points_mm(
            c,
            float(ds["eig_major"].values[ti, s]),
            float(ds["eig_minor"].values[ti, s]),
            float(ds["orientation"].values[ti, s]),
            major_mm,
        )
        ax.plot(pts[:, 0], pts[:, 1], color=color, linewidth=1.3, zorder=5)


def _mark_bend(ax, ds, ti):
    if not bool(ds["has_bend"].values[ti]):
        return
    b = int(ds["bend_site"].values[ti])
    p = MM_PER_M * ds["site_point"].values[ti, b]
    t = ds["site_tangent"].values[ti, b]
    n = np.array([-t[1], t[0]])
    tail = p - 25 * n
    ax.annotate("", xy=p, xytext=tail, arrowprops=dict(color="blue", width=1.5, headwidth=6), zorder=6)


def _nearest(values, target):
    return int(np.argmin(np.abs(np.asarray(values) - target)))


def figure1(ds: xr.Dataset, time_s: float = 0.125, arc_m: float = 0.095, angle_deg: float = 45.0) -> Figure:
    """Figure 1: the arm at ``time_s`` with the probed site nearest ``arc_m`` from the base and a force arrow."""
    ti = _nearest(ds["time"].values, time_s)
    si = _nearest(ds["site_arc_position"].values, arc_m)
    fig = new_figure((7, 5))
    ax = fig.add_subplot()
    draw_arm(ax, ds["positions"].values[ti], ds["segment_activation"].values[ti])
    p = MM_PER_M * ds["site_point"].values[ti, si]
    ax.plot(*p, "o", color="white", markeredgecolor="black", markersize=9, zorder=6)
    d = np.array([np.cos(np.deg2rad(angle_deg)), np.sin(np.deg2rad(angle_deg))])
    ax.annotate("F_ext", xy=p, xytext=p - 30 * d, arrowprops=dict(color="black", width=1.2, headwidth=7),
                zorder=7)
    ax.set_title(
        f"Probe at t = {ds['time'].values[ti]:.3f} s, site {si} "
        f"({ds['site_arc_position'].values[si] * 1e3:.0f} mm from the base)"
    )
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize
    fig.colorbar(ScalarMappable(norm=Normalize(0, 1), cmap=ACTIVATION_CMAP), ax=ax, label=ACTIVATION_LABEL)
    return fig


def figure2(ds: xr.Dataset, times_s=(0.125, 0.3, 0.45, 0.6, 0.75, 1.5), major_mm: float = 7.0) -> Figure:
    """Figure 2: ellipses on the arm at several times, segments coloured by activation, bend marked."""
    idx = [_nearest(ds["time"].values, t) for t in times_s]
    limits = arm_limits_mm(ds["positions"].values[idx])
    fig = new_figure((15, 9))
    axes = fig.subplots(2, 3, squeeze=False).ravel()
    for ax, ti in zip(axes, idx):
        draw_arm(ax, ds["positions"].values[ti], ds["segment_activation"].values[ti])
        draw_ellipses(ax, ds, ti, major_mm)
        _mark_bend(ax, ds, ti)
        ax.set_xlim(limits[0][0] - 10, limits[0][1] + 10)
        ax.set_ylim(limits[1][0] - 10, limits[1][1] + 10)
        ax.set_title(f"t = {ds['time'].values[ti]:.3f} s")
    fig.suptitle("Stiffness ellipses (purple) during reaching, each scaled to the same major axis "
                 "with shape and angle kept; blue arrow: bend point")
    return fig


def figure3(ds: xr.Dataset, x: str = "time") -> Figure:
    """Figure 3: ellipse size, shape and delta orientation against time, one curve per site."""
    fig = new_figure((9, 10))
    axes = fig.subplots(3, 1, sharex=True)
    t = ds[x].values
    import matplotlib as mpl
    cmap = mpl.colormaps["viridis"]
    n_s = ds.sizes["site"]
    for s in range(n_s):
        col = cmap(s / max(n_s - 1, 1))
        size = ds["size"].values[:, s]
        axes[0].semilogy(t, np.where(size > 0, size, np.nan), color=col, lw=1)
        shape = ds["shape"].values[:, s]
        axes[1].semilogy(t, np.where(shape > 0, shape, np.nan), color=col, lw=1)
        axes[2].plot(t, ds["delta_orientation"].values[:, s], color=col, lw=1)
    if "has_bend" in ds:
        has = ds["has_bend"].values.astype(bool)
        for ax in axes:
            ax.grid(alpha=0.3)
        axes[2].scatter(t[has], np.zeros(has.sum()), s=4, color="blue", label="bend present")
    axes[0].set_ylabel("size = pi l_max l_min ((N/m)^2)")
    axes[1].set_ylabel("shape = l_max / l_min (-)")
    axes[2].set_ylabel("delta orientation (deg)")
    axes[2].set_xlabel("time (s)" if x == "time" else x)
    sm = mpl.cm.ScalarMappable(norm=mpl.colors.Normalize(1, n_s), cmap=cmap)
    fig.colorbar(sm, ax=list(axes), label="site (boundary index from the base)")
    fig.suptitle("Stiffness ellipse size, shape and orientation relative to the arm tangent")
    return fig


def animate_ellipses(ds: xr.Dataset, path, major_mm: float = 5.0, max_frames: int = 101):
    """GIF of the ellipses on the moving arm."""

    def overlay(ax, ti):
        draw_ellipses(ax, ds, ti, major_mm)
        _mark_bend(ax, ds, ti)

    return animate_arm(
        ds["time"].values,
        ds["positions"].values,
        ds["segment_activation"].values,
        path,
        fps=10,
        max_frames=max_frames,
        overlay=overlay,
    )


def _sym_ellipse(m2):
    """(eig_major, eig_minor, orientation_deg) of the symmetric part of a 2x2 matrix."""
    s = 0.5 * (np.asarray(m2) + np.asarray(m2).T)
    if not np.all(np.isfinite(s)):
        return np.nan, np.nan, np.nan
    lam, vec = np.linalg.eigh(s)
    return float(lam[1]), float(lam[0]), float(np.degrees(np.arctan2(vec[1, 1], vec[0, 1])))


def figure_impedance(ds: xr.Dataset, time_s: float | None = None, major_mm: float = 5.0) -> Figure:
    """The point impedance (issue 17) beside the probe's K: at the time nearest ``time_s``
    (default: the last, where the reach has activated the whole arm; the relaxed K is missing
    where the static forces' Hessian is singular or indefinite, as on a partly activated arm), the
    ellipses on the arm of the probe's K (purple), the exact relaxed translational K (orange,
    rotation free), the damping B (symmetric part of its translational block, green) and the
    effective inertia (blue), each scaled to one major axis with shape and angle kept; and the
    rotational stiffness K_theta, damping B_theta and inertia along the arm at every time."""
    import matplotlib as mpl

    ti = ds.sizes["time"] - 1 if time_s is None else _nearest(ds["time"].values, time_s)
    limits = arm_limits_mm(ds["positions"].values[[ti]])
    fig = new_figure((15, 9))
    axes = fig.subplots(2, 3, squeeze=False)
    sp = MM_PER_M * ds["site_point"].values[ti]
    panels = (
        (axes[0, 0], (("eig_major", "K"), ("impedance_K_translational", "#ef6c00")),
         "stiffness: probe K (purple), exact relaxed K (orange)"),
        (axes[0, 1], (("impedance_B_xy", "#2e7d32"),), "damping B (translational, symmetric part)"),
        (axes[0, 2], (("impedance_inertia_xy", "#1565c0"),), "effective inertia (translational)"),
    )
    for ax, layers, title in panels:
        draw_arm(ax, ds["positions"].values[ti], ds["segment_activation"].values[ti])
        for var, color in layers:
            if var == "eig_major":
                draw_ellipses(ax, ds, ti, major_mm)
                continue
            for s in range(ds.sizes["site"]):
                major, minor, ori = _sym_ellipse(ds[var].values[ti, s])
                if np.isfinite(major):
                    pts = ellipse_points_mm(sp[s], major, minor, ori, major_mm)
                    ax.plot(pts[:, 0], pts[:, 1], color=color, linewidth=1.1, zorder=6)
        ax.set_xlim(limits[0][0] - 10, limits[0][1] + 10)
        ax.set_ylim(limits[1][0] - 10, limits[1][1] + 10)
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        ax.set_title(f"{title}\nt = {ds['time'].values[ti]:.3f} s", fontsize=9)
    arc = MM_PER_M * ds["site_arc_position"].values
    cmap = mpl.colormaps["viridis"]
    n_t = ds.sizes["time"]
    rows = (("impedance_K_theta", "rotational stiffness K_theta (N m/rad)"),
            ("impedance_B_theta", "rotational damping B_theta (N m s/rad)"),
            ("impedance_inertia_theta", "rotational inertia (kg m^2/rad^2)"))
    for ax, (var, label) in zip(axes[1], rows):
        for k in range(n_t):
            y = ds[var].values[k]
            ax.semilogy(arc, np.where(y > 0, y, np.nan), color=cmap(k / max(n_t - 1, 1)), lw=1)
        ax.set_xlabel("rest arc position of the site (mm)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    sm = mpl.cm.ScalarMappable(norm=mpl.colors.Normalize(ds["time"].values[0],
                                                         ds["time"].values[-1]), cmap=cmap)
    fig.colorbar(sm, ax=list(axes[1]), label="time (s)")
    fig.suptitle("Point impedance of the boundaries (exact limits; issue 17) beside the probe's "
                 "stiffness ellipses")
    return fig
