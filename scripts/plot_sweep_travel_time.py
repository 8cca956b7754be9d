"""The figure and numbers of the travel-time sweep (docs/sweeps.md) from its ``sweep.nc``.

Run after ``octoarm sweep configs/sweep_travel_time.toml -o DIR``::

    .venv/bin/python scripts/plot_sweep_travel_time.py DIR/sweep.nc docs/images/sweep_travel_time.png

Left: the tangential stiffness at three sites (proximal, middle, distal)
against the phase t / T of the reach, one colour per travel time T. Right: the tangential and perpendicular stiffness along the
arm at the end of the run (t = 1.5 T). Prints the numbers the docs quote.
"""

from __future__ import annotations

import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import xarray as xr

KEY = "activation.travel_time_s"
SITES = (4, 9, 14)  # boundaries 5, 10 and 15 of the 20-segment arm: proximal, middle, distal


def main(path: str, out: str) -> None:
    ds = xr.open_dataset(path, engine="h5netcdf").load()
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4))
    print("| T (s) | failed | mean K_tan activated, t = T/2 | t = T | t = 1.5 T | K_tan base/tip at 1.5 T | K_perp mean at 1.5 T |")
    print("|---|---|---|---|---|---|---|")
    for T in ds[KEY].values:
        p = ds.sel({KEY: T})
        if bool(p["failed"]):
            print(f"| {T:g} | {str(p['error'].values)[:80]} |")
            continue
        ok = np.isfinite(p["time"]) & np.isfinite(p["tangential_stiffness"].isel(site=0))
        p = p.sel(time=p["time"][ok.values])
        phase = p["time"].values / T
        tan = p["tangential_stiffness"].values
        active = p["site_activation"].values > 0.5 if "site_activation" in p else np.ones_like(tan, bool)
        mean_active = np.array([tan[i][active[i]].mean() if active[i].any() else np.nan
                                for i in range(len(phase))])
        for site, style in zip(SITES, ("o-", "s--", "^:")):
            ax1.plot(phase, tan[:, site], style, color=f"C{list(ds[KEY].values).index(T)}",
                     label=f"T = {T:g} s" if site == SITES[0] else None)
        end = p.isel(time=-1)
        arc = end["site_arc_position"].values
        line, = ax2.plot(arc, end["tangential_stiffness"].values, "-", label=f"T = {T:g} s")
        ax2.plot(arc, end["perpendicular_stiffness"].values, "--", color=line.get_color())

        def at(f):
            i = int(np.argmin(np.abs(phase - f)))
            return mean_active[i]

        print(f"| {T:g} | no | {at(0.45):.4g} | {at(0.9):.4g} | {mean_active[-1]:.4g} | "
              f"{end['tangential_stiffness'].values[0]:.4g} / {end['tangential_stiffness'].values[-1]:.4g} | "
              f"{np.mean(end['perpendicular_stiffness'].values):.4g} |")
    ax1.set(xlabel="phase of the reach t / T", ylabel="tangential stiffness (N/m)",
            yscale="log", title="sites 4 (o), 9 (s), 14 (^) against the wave's phase")
    ax2.set(xlabel="rest arc position of the site (m)", ylabel="stiffness at t = 1.5 T (N/m)",
            yscale="log", title="t = 1.5 T: tangential (solid), perpendicular (dashed)")
    ax1.legend()
    ax2.legend()
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    print(f"wrote {out}")


if __name__ == "__main__":
    main(*sys.argv[1:3])
