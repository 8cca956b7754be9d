"""Figures of the bending study (Held et al. 2012, Figures 4-6), from ``bending.nc``.

Written atomically as PNG, units on every axis; ellipses drawn as in the
reaching figures (:mod:`octoarm.plot.stiffness`).
"""

from __future__ import annotations

import numpy as np
import xarray as xr
from matplotlib.figure import Figure

from octoarm.stiffness.sites import interior_sites
from octoarm.plot.arm import arm_limits_mm, draw_arm
from octoarm.plot._style import new_figure
from octoarm.plot.stiffness import draw_ellipses


def _pick(angles, targets):
    return [int(np.argmin(np.abs(angles - t))) for t in targets]


def figure4(ds: xr.Dataset, angles_deg=(31.5, 63.0), major_mm: float = 5.0) -> Figure:
    """Figure 4: two steady bent arms with the stiffness ellipse at every site."""
    angles = ds["bend_angle"].values
    idx = _pick(angles, angles_deg)
    limits = arm_limits_mm(ds["positions"].values[idx])
    fig = new_figure((12, 5.5))
    axes = fig.subplots(1, len(idx), squeeze=False).ravel()
    for ax, i in zip(axes, idx):
        draw_arm(ax, ds["positions"].values[i], ds["segment_activation"].values[i])
        draw_ellipses(ax, ds, i, major_mm)
        ax.set_xlim(limits[0][0] - 10, limits[0][1] + 10)
        ax.set_ylim(limits[1][0] - 10, limits[1][1] + 10)
        ax.set_title(f"steady bend {angles[i]:.1f} deg (a_D = {ds['dorsal_activation'].values[i]:.3f}, "
                     f"a_V = {ds['ventral_activation'].values[i]:.3f})")
    fig.suptitle("Stiffness ellipses (purple, each scaled to the same major axis) on bent arms")
    return fig


def _mean_sd(ds, name, sites):
    v = ds[name].values[:, sites]
    return v.mean(axis=1), v.std(axis=1)


def figure5(ds: xr.Dataset) -> Figure:
    """Figure 5: major and minor eigenvalues against bend angle; error bars = spread along the arm."""
    angles = ds["bend_angle"].values
    sites = interior_sites(ds.sizes["site"])
    fig = new_figure((11, 4.5))
    axes = fig.subplots(1, 2, squeeze=False).ravel()
    for ax, name, label in ((axes[0], "eig_major", "major"), (axes[1], "eig_minor", "minor")):
        m, sd = _mean_sd(ds, name, sites)
        ax.errorbar(angles, m, yerr=sd, fmt="o-", capsize=3)
        ax.set_xlabel("bend angle (deg)")
        ax.set_ylabel(f"{label} eigenvalue (N/m)")
        ax.set_title(f"{label} axis: mean over sites {sites[0]}-{sites[-1]}, bars = 1 s.d. along the arm")
        ax.grid(alpha=0.3)
    return fig


def figure6(ds: xr.Dataset) -> Figure:
    """Figure 6: ellipse size, shape and orientation error against bend angle (mean and s.d. along the arm)."""
    angles = ds["bend_angle"].values
    sites = interior_sites(ds.sizes["site"])
    fig = new_figure((15, 4.5))
    axes = fig.subplots(1, 3, squeeze=False).ravel()
    for ax, name, ylabel in (
        (axes[0], "size", "size = pi eig_major eig_minor ((N/m)^2)"),
        (axes[1], "shape", "shape = eig_major / eig_minor (1)"),
        (axes[2], "delta_orientation", "major axis - tangent (deg)"),
    ):
        m, sd = _mean_sd(ds, name, sites)
        ax.errorbar(angles, m, yerr=sd, fmt="o-", capsize=3)
        ax.set_xlabel("bend angle (deg)")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    fig.suptitle(f"Ellipse size, shape and orientation against bend angle (sites {sites[0]}-{sites[-1]}; "
                 "bars = 1 s.d. along the arm)")
    return fig
