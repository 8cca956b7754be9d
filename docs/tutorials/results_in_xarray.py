# %% [markdown]
# # Opening results in xarray
#
# Every result of octoarm is one netCDF file following the CF-1.11
# conventions: each variable has a `long_name` and UDUNITS `units`, the
# configuration that made it is stored in the file, and missing values are
# declared. Here `octoarm simulate` writes a 50 ms run of a three-segment arm
# and xarray (with cf-xarray's accessors, when installed) reads it.

# %%
import pathlib

import numpy as np
import xarray as xr

from octoarm.cli import main
from octoarm.io.netcdf import read_config

pathlib.Path("tiny.toml").write_text("""
[arm]
shape = "tapered"
n_segments = 3
length_m = 0.036
width_base_m = 0.012
width_tip_m = 0.008
[initial]
posture = "bent"
straight_length_m = 0.012
radius_m = 0.02
bend_angle_deg = 30.0
[simulation]
duration_s = 0.05
output_dt_s = 0.01
""")
assert main(["--compile-cache", "none", "simulate", "tiny.toml", "-o", "tiny.nc",
             "--no-progress"]) == 0

# %% [markdown]
# Open the file: dimensions, one variable with its attributes, the global
# attributes, and the configuration read back.

# %%
with xr.open_dataset("tiny.nc") as ds:
    print(dict(ds.sizes))
    tip = ds["positions"].isel(boundary=-1).mean("side")  # the tip's centreline point, m
    print(tip.attrs["long_name"], "in", tip.attrs.get("units", ds["positions"].attrs["units"]))
    print((1e3 * tip.sel(time=0.05, method="nearest")).values, "mm")
    print(ds.attrs["Conventions"], "|", ds.attrs["source"])
    print(ds.attrs["references"])
    print(read_config(ds)["arm"]["n_segments"], "segments")
    # where there is no bend, the bend position is missing (NaN), flagged by bend_has_bend
    has = ds["bend_has_bend"].values.astype(bool)
    assert np.all(np.isnan(ds["bend_arc_position"].values) == ~has)
    try:
        import cf_xarray  # noqa: F401

        print(ds.cf.standard_names)  # {'time': ['time']}
        assert ds.cf["time"].name == "time"
    except ImportError:
        pass
