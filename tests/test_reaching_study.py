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
                 "fig3_size_shape_orientation.png", "reaching_ellipses.gif",
                 "impedance_ellipses.png"):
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
    _check_impedance_variables(ds)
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


def _check_impedance_variables(ds):
    """The 3x3 K, B and inertia of issue 17 as written: the blocks reassemble the exact
    impedance of the stored states (read back from the file, so the layout x, y, theta and
    the row/column order of the off-diagonal blocks are those of :func:`point_impedance`); the
    translational stiffness with the rotation free is the Schur complement of the blocks in
    the probe's convention (half the total-force stiffness); the inertia is symmetric positive
    definite at every state (J a J^T, a = M^-1/2 P M^-1/2 with P a projector)."""
    import jax.numpy as jnp

    from octoarm.experiments.common import reaching_config_of
    from octoarm.io.config import build_params
    from octoarm.model.posture import ArmState
    from octoarm.stiffness.impedance import point_impedance
    from octoarm.stiffness.interface import OctopusArmModel

    def full(name):
        return np.concatenate([
            np.concatenate([ds[f"impedance_{name}_xy"].values,
                            ds[f"impedance_{name}_xy_theta"].values[..., None]], axis=-1),
            np.concatenate([ds[f"impedance_{name}_theta_xy"].values,
                            ds[f"impedance_{name}_theta"].values[..., None]], axis=-1)[..., None, :],
        ], axis=-2)

    units = {"K": ("N m-1", "N rad-1", "N", "N m rad-1"), "B": ("N s m-1", "N s rad-1", "N s",
             "N m s rad-1"), "inertia": ("kg", "kg m rad-1", "kg m", "kg m2 rad-2")}
    for name, (u_xy, u_xt, u_tx, u_tt) in units.items():
        for suffix, u in (("xy", u_xy), ("xy_theta", u_xt), ("theta_xy", u_tx), ("theta", u_tt)):
            assert ds[f"impedance_{name}_{suffix}"].attrs["units"] == u
    params = build_params(reaching_config_of(ds))
    states = ArmState(jnp.asarray(ds["positions"].values), jnp.asarray(ds["velocities"].values))
    imp = point_impedance(OctopusArmModel(params), states, jnp.asarray(ds["activations"].values),
                          np.arange(ds.sizes["site"]))
    for name in units:
        exact = np.asarray(getattr(imp, name))
        np.testing.assert_allclose(full(name), exact, rtol=1e-12, atol=1e-12 * np.nanmax(np.abs(exact)))
    k = full("K")
    schur = k[..., :2, :2] - np.einsum("...i,...j->...ij", k[..., :2, 2], k[..., 2, :2]) \
        / k[..., 2, 2, None, None]
    kt = ds["impedance_K_translational"].values
    np.testing.assert_allclose(kt, 0.5 * schur, atol=1e-10 * np.nanmax(np.abs(kt)))
    lam = full("inertia")
    np.testing.assert_allclose(lam, np.swapaxes(lam, -1, -2), atol=1e-9 * np.abs(lam).max())
    assert np.all(np.linalg.eigvalsh(lam) > 0)
    # K is missing exactly where the relaxed limit is singular (a partly activated arm)
    singular = ds["impedance_singular"].values.astype(bool)
    assert np.array_equal(np.isnan(k).any(axis=(-1, -2)), singular)
    assert np.all(np.isfinite(full("B"))) and not singular.all()
