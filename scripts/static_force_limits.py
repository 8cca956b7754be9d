"""Each static-force definition's estimate as the probe interval shrinks, on a reach (issue 16).

    .venv/bin/python scripts/static_force_limits.py REACHING.nc [--times 0.495 1.5]
        [--sites 0 5 10 15 19] [--json OUT.json]

Reads the states (positions, velocities, activations) and the configuration of a reaching
study's dataset (``octoarm reaching`` or ``make reproduce``: out/reaching.nc), and at the
reach times nearest ``--times`` and the sites ``--sites`` prints the tangential small-force
estimate t^T K t of each definition (octoarm.stiffness.linear, the F_ext -> 0 limit of the
16-direction probe) at dt_probe = 2e-3 ... 1e-7 s, against the exact instantaneous limit
(octoarm.stiffness.limits):

* CONFIGURATION_ONLY: the relative gap |K_t(dt) / K_t,inst - 1| (O(dt));
* WITH_EXTERNAL: the log-log slope of K_t against dt between neighbouring intervals (-2 once
  the C/dt^2 asymptote is reached) and dt^2 K_t / C_t, C_t = t^T C t of
  ``InstantaneousLimit.divergence`` (1 there).

tests/test_stiffness_limits.py asserts the same on a 3-segment reach; this runs the 20-segment
arm, whose fastest time scales are far shorter (about 20 s on 2 cores, compilation included).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp
import numpy as np
import xarray as xr

from octoarm.io.config import SECTIONS, ConfigError, build_params, parse_config
from octoarm.io.netcdf import read_config
from octoarm.io.trajectory import COMPONENTS, SIDES
from octoarm.model.options import StaticPressureLoad
from octoarm.model.posture import ArmState
from octoarm.stiffness.interface import OctopusArmModel
from octoarm.stiffness.limits import instantaneous_limit
from octoarm.stiffness.linear import linear_response_stiffness

INTERVALS_S = (2e-3, 1e-3, 1e-4, 1e-5, 1e-6, 1e-7)


def _states(ds: xr.Dataset, times_s):
    """(indices, ArmState (T, N+1, 2, 2), activations (T, M)) at the saved times nearest ``times_s``."""
    saved = ds["time"].values
    pick = [int(np.argmin(np.abs(saved - t))) for t in times_s]

    def nodes(name):
        v = ds[name].transpose("time", "boundary", "side", "component")
        return jnp.asarray(v.sel(side=list(SIDES), component=list(COMPONENTS)).values[pick])

    acts = jnp.asarray(ds["activations"].transpose("time", "muscle").values[pick])
    return pick, ArmState(nodes("positions"), nodes("velocities")), acts


def limit_table(ds: xr.Dataset, times_s, sites) -> dict:
    """The numbers of the module docstring, as plain lists (times x sites, intervals first)."""
    data = {k: v for k, v in read_config(ds).items() if k in (*SECTIONS, "probe")}
    data.get("arm", {}).pop("clamp_base", None)  # written by older versions (base_condition now)
    cfg = parse_config(data)
    model = OctopusArmModel(build_params(cfg))
    pick, states, acts = _states(ds, times_s)
    co = model.static_variants.index(StaticPressureLoad.CONFIGURATION_ONLY)
    we = model.static_variants.index(StaticPressureLoad.WITH_EXTERNAL)
    site_idx = jnp.asarray(sites)
    tangent = np.asarray(jax.vmap(lambda st: jax.vmap(lambda s: model.site_tangent(st, s))(
        site_idx))(states))

    def tangential(k):
        return np.einsum("tsi,tsij,tsj->ts", tangent, np.asarray(k), tangent)

    inst = instantaneous_limit(model, states, acts, sites)
    k_inst, c_t = tangential(inst.K[:, :, co]), tangential(inst.divergence[:, :, we])
    dts = np.asarray(INTERVALS_S)
    k_co, k_we = [], []
    for dt in dts:
        k = linear_response_stiffness(model, states, acts, sites, float(dt)).K
        k_co.append(tangential(k[:, :, co]))
        k_we.append(tangential(k[:, :, we]))
    k_co, k_we = np.stack(k_co), np.stack(k_we)
    slopes = np.diff(np.log(np.abs(k_we)), axis=0) / np.diff(np.log(dts))[:, None, None]
    return {
        "times_s": [float(ds["time"].values[i]) for i in pick], "sites": list(map(int, sites)),
        "intervals_s": dts.tolist(),
        "instantaneous_tangential_n_m": k_inst.tolist(),
        "divergence_tangential_n_s2_m": c_t.tolist(),
        "configuration_only_gap": np.abs(k_co / k_inst - 1.0).tolist(),
        "with_external_slope": slopes.tolist(),
        "with_external_dt2_k_over_c": (dts[:, None, None] ** 2 * k_we / c_t).tolist(),
    }


def _print(table: dict) -> None:
    np.set_printoptions(linewidth=120, precision=4)
    dts = table["intervals_s"]
    for i, t in enumerate(table["times_s"]):
        print(f"t = {t:g} s, sites {table['sites']}")
        print("  K_t,inst (N/m)       ", np.asarray(table["instantaneous_tangential_n_m"][i]))
        for j, dt in enumerate(dts):
            gap = np.asarray(table["configuration_only_gap"][j][i])
            ratio = np.asarray(table["with_external_dt2_k_over_c"][j][i])
            line = f"  dt {dt:7.0e} s  configuration-only gap {gap}  with-external dt^2 K/C {ratio}"
            if j:
                line += f"  slope {np.asarray(table['with_external_slope'][j - 1][i])}"
            print(line)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("reaching", type=Path, help="a reaching study's dataset (reaching.nc)")
    parser.add_argument("--times", type=float, nargs="+", default=[0.495, 1.5],
                        help="reach times (s); the nearest saved ones are used")
    parser.add_argument("--sites", type=int, nargs="+", default=[0, 5, 10, 15, 19],
                        help="probe sites (site s is boundary s + 1)")
    parser.add_argument("--json", type=Path, help="also write the numbers here")
    args = parser.parse_args(argv)
    try:
        with xr.open_dataset(args.reaching, engine="h5netcdf") as ds:
            table = limit_table(ds.load(), args.times, args.sites)
    except (OSError, ConfigError, KeyError, ValueError) as err:
        print(f"static_force_limits: {args.reaching}: {err}", file=sys.stderr)
        return 2
    _print(table)
    if args.json is not None:
        args.json.write_text(json.dumps(table, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
