"""The reachable set of stiffness ellipses at a site (issue 17; :mod:`octoarm.stiffness.reachable`)."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from octoarm.plot._style import new_figure


def figure_reachable(rs, site_index: int = 0, site_label: str = "", designed=None) -> Figure:
    """Three panels for the site ``site_index`` (its column in ``rs``): shape against size of the
    translational stiffness ellipse, coloured by its orientation from the arm tangent; the
    rotational stiffness against the ellipse size; and the ellipses themselves at their true
    size (the image K u of the unit circle, N/m per m, in the arm's tangent frame: x along the
    tangent). ``designed``: an optional (2, 2) N/m to mark."""
    import matplotlib as mpl

    j = int(site_index)
    size, shape = rs.size[:, j], rs.shape[:, j]
    dori, krot = rs.delta_orientation_deg[:, j], rs.K_rotational[:, j]
    ok = np.isfinite(size) & (size > 0) & np.isfinite(shape) & (shape > 0)
    fig = new_figure((15, 4.8))
    ax1, ax2, ax3 = fig.subplots(1, 3)
    norm = mpl.colors.Normalize(-30, 30)
    sc = ax1.scatter(size[ok], shape[ok], c=dori[ok], cmap="coolwarm", norm=norm, s=12)
    ax1.set_xscale("log")
    ax1.set_yscale("log")
    ax1.set_xlabel("ellipse size pi l_max l_min ((N/m)^2)")
    ax1.set_ylabel("ellipse shape l_max / l_min (-)")
    fig.colorbar(sc, ax=ax1, label="major axis from the arm tangent (deg)", extend="both")
    ax2.scatter(size[ok], krot[ok], c=dori[ok], cmap="coolwarm", norm=norm, s=12)
    ax2.set_xscale("log")
    ax2.set_yscale("log")
    ax2.set_xlabel("ellipse size ((N/m)^2)")
    ax2.set_ylabel("rotational stiffness K_theta (N m/rad)")
    phi = np.linspace(0, 2 * np.pi, 97)
    u = np.stack([np.cos(phi), np.sin(phi)], axis=1)
    for i in np.flatnonzero(ok):
        k = 0.5 * (rs.K_translational[i, j] + rs.K_translational[i, j].T)
        a = np.deg2rad(rs.delta_orientation_deg[i, j] - rs.orientation_deg[i, j])
        rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])  # world -> tangent
        kt = rot @ k @ rot.T
        e = u @ kt.T
        ax3.plot(e[:, 0], e[:, 1], color=mpl.colormaps["coolwarm"](norm(dori[i])),
                 lw=0.6, alpha=0.7)
    if designed is not None:
        e = u @ np.asarray(designed).T
        ax3.plot(e[:, 0], e[:, 1], color="k", lw=1.5, label="design target")
        ax3.legend(loc="upper right", fontsize=8)
    ax3.set_aspect("equal")
    ax3.set_xlabel("K u along the arm tangent (N/m)")
    ax3.set_ylabel("K u across the arm (N/m)")
    ax3.set_title("stiffness ellipses K u, |u| = 1", fontsize=9)
    fig.suptitle(f"Reachable stiffness at {site_label or f'site column {j}'}: {int(ok.sum())} "
                 "sampled activations, each at the posture it holds (exact limits)")
    return fig
