"""The reaching study end to end on a tiny arm, and its default configuration."""

import json
import pathlib

import numpy as np
import xarray as xr

from octoarm.cli import main
from octoarm.experiments.registry import get_study
from octoarm.io.config import load_config
from tiny import TINY_REACH_TOML as TINY

ROOT = pathlib.Path(__file__).resolve().parents[1]

def test_default_reaching_config_is_configs_reaching_toml():
    # the packaged file is the study's default (configs/ is a link to the package data)
    shipped = load_config(ROOT / "configs" / "reaching.toml")
    assert get_study("reaching").default_config() == shipped
    assert get_study("reaching").default_config(quick=True) == load_config(
        ROOT / "configs" / "reaching.toml", profile="quick")


def test_reaching_cli_writes_every_output(tmp_path):
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(TINY)
    out = tmp_path / "study"
    assert main(["reaching", "--quick", "--config", str(cfg), "-o", str(out), "--no-progress"]) == 0
    for name in ("reaching.nc", "reaching_summary.json", "fig1_probe.png", "fig2_ellipses.png",
                 "fig3_size_shape_orientation.png", "reaching_ellipses.gif"):
        assert (out / name).stat().st_size > 0, name
    ds = xr.open_dataset(out / "reaching.nc", engine="h5netcdf")
    assert ds.sizes["time"] == 3 and ds.sizes["site"] == 3  # 0, 0.3 s (quick grid) and the Figure 1 instant 0.125 s
    for var in ("K", "size", "shape", "orientation", "delta_orientation", "tangential_stiffness",
                "perpendicular_stiffness", "eig_error_major", "eig_error_minor"):
        assert np.all(np.isfinite(ds[var].values)), var
    has = ds["has_bend"].values.astype(bool)  # bend_site: missing (NaN read back) where no bend
    assert np.all(np.isfinite(ds["bend_site"].values[has]))
    assert np.all(np.isnan(ds["bend_site"].values[~has]))
    assert ds["K"].attrs["units"] == "N/m"
    np.testing.assert_allclose(ds["site_arc_position"].values, [0.012, 0.024, 0.036])
    assert "probe_force_n" in ds.attrs and "config_toml" in ds.attrs
    ds.close()
    summary = json.loads((out / "reaching_summary.json").read_text())
    assert summary["n_times"] == 3 and summary["n_sites"] == 3
    # a second run with the same configuration reuses the file
    mtime = (out / "reaching.nc").stat().st_mtime_ns
    assert main(["reaching", "--quick", "--config", str(cfg), "-o", str(out), "--no-progress"]) == 0
    assert (out / "reaching.nc").stat().st_mtime_ns == mtime


def test_reaching_cli_rejects_bad_probe_force(tmp_path, capsys):
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(TINY)
    code = main(["reaching", "--quick", "--config", str(cfg), "-o", str(tmp_path / "x"),
                 "--probe-force-n", "-1", "--no-progress"])
    assert code == 2
    assert "force_n" in capsys.readouterr().err
    assert not (tmp_path / "x" / "reaching.nc").exists()
