"""The probe-interval study end to end on a tiny arm (N = 3), through the runner and the CLI.

The reach and the bent arm use the same arm, so every compiled function serves both (and the
arm of tests/test_stiffness_limits.py). The reach comes as a reaching dataset, the way
``octoarm reproduce`` hands it over; to save a simulation here its "states" are the initial
posture under the wave's activations at each time. The physics asserted on the output: at
the bent arm's static equilibrium the long probe has settled on the relaxed limit and the
shortest one is within its O(dt) error of the instantaneous limit (or of the C / dt^2
asymptote); the 16-direction estimate equals the small-force one to O(F_ext^2).
"""

import json
import tomllib

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import xarray as xr

from octoarm.cli import main
from octoarm.experiments.common import run_study
from octoarm.experiments.probe_interval import site_indices
from octoarm.experiments.registry import get_study
from octoarm.io.config import ConfigError, build_run, parse_config
from octoarm.io.netcdf import write_dataset
from tiny import TINY_REACH_TOML

ARM = """
[arm]
shape = "tapered"
n_segments = 3
length_m = 0.036
width_base_m = 0.012
width_tip_m = 0.008
"""
#: the spec's literal static force first, as in the reproduction's configurations: variant 0
#: with-external, 1 configuration-only
PROBE_VARIANTS = '\n[probe]\nstatic_pressure_load = "with_external"\n'
REACH = TINY_REACH_TOML + PROBE_VARIANTS  # the same 3-segment arm, bent, under a 0.2 s wave
BEND = ARM + """
[initial]
posture = "straight"
[activation]
kind = "bend"
dorsal = 0.33
ventral = 0.3
transverse = 0.5
[simulation]
duration_s = 0.5
output_dt_s = 0.1
""" + PROBE_VARIANTS

# long probe (10 s, 16 steps) from the static equilibrium against the relaxed limit: transients
# decayed (the N = 4 arm of tests/test_stiffness_limits.py: 4e-8)
RELAXED_RTOL = 1e-4
# shortest probe (1 us) against the instantaneous limit: the O(dt) term (N = 4 arm: 4e-3, 1e-2)
INSTANT_RTOL = 5e-2
# 16-direction estimate at 0.01 N against its small-force limit: O(F^2) (tests/test_stiffness_linear.py)
FINITE_RTOL = 1e-3


#: The quick profile's [study.probe_interval] (what the tests run).
QUICK_SETTINGS = get_study("probe_interval").default_config(quick=True).study.probe_interval


def _reaching_dataset(path):
    """A reaching.nc holding the initial posture at the quick study's times, with the wave's
    activations there, and the configuration it came from."""
    cfg = parse_config(tomllib.loads(REACH))
    _, state0, schedule, _ = build_run(cfg)
    times = np.asarray(QUICK_SETTINGS.reaching_times_s)
    acts = np.asarray(jax.vmap(schedule)(jnp.asarray(times)))
    pos = np.repeat(np.asarray(state0.positions)[None], times.size, axis=0)
    dims = ("time", "boundary", "side", "component")
    ds = xr.Dataset({"positions": (dims, pos), "velocities": (dims, np.zeros_like(pos)),
                     "activations": (("time", "muscle"), acts)}, coords={"time": times})
    write_dataset(ds, path, cfg.to_dict())
    return path


def _with_bent_arm(root) -> dict:
    """Overrides: the quick settings plus the bent arm of BEND."""
    (root / "bend.toml").write_text(BEND)
    return {"study.probe_interval.include_bent_arm": True,
            "study.probe_interval.bent_arm_config": str(root / "bend.toml")}


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """The quick settings with the bent arm added, through the runner; the paths it used."""
    root = tmp_path_factory.mktemp("probe_interval")
    reaching = _reaching_dataset(root / "reaching.nc")
    out = root / "out"
    result = run_study(get_study("probe_interval"), out, quick=True, overrides=_with_bent_arm(root),
                       progress=False, reaching_dataset=reaching)
    assert not result.reused and set(result.figures) == {"fig_probe_interval"}
    return root, out


def test_writes_every_output(study):
    _, out = study
    for name in ("probe_interval.nc", "fig_probe_interval.png", "probe_interval_summary.json"):
        assert (out / name).stat().st_size > 0, name
    ds = xr.open_dataset(out / "probe_interval.nc", engine="h5netcdf")
    n_cases = len(QUICK_SETTINGS.reaching_times_s) + 1
    assert ds.sizes["case"] == n_cases and ds.sizes["static_pressure_load"] == 2
    assert ds.sizes["probe_interval_s"] == len(QUICK_SETTINGS.intervals_s)
    np.testing.assert_array_equal(ds["site"].values, site_indices(3, QUICK_SETTINGS.site_fractions))
    assert ds["small_force_tangential_stiffness"].attrs["units"] == "N/m"
    assert ds["small_force_size"].attrs["units"] == "(N/m)^2"
    assert ds["probe_interval_s"].attrs["units"] == "s"
    assert list(ds["static_pressure_load"].values) == ["with_external", "configuration_only"]
    # the external-load pressure makes the instantaneous limit infinite, the other does not
    assert not ds["instantaneous_exists"].values[..., 0].any()
    assert ds["instantaneous_exists"].values[..., 1].all()
    ds.close()
    summary = json.loads((out / "probe_interval_summary.json").read_text())
    assert summary["default_probe_interval_s"] == 0.002
    rows = {c["quantity"]: c for c in summary["comparisons"]}
    used = rows["probe interval dt_probe used by the reproduction (s)"]
    assert used["value"] == 0.002 and "relaxed limit" in used["explanation"]


def test_cli_quick_writes_then_reuses(study):
    """``octoarm probe-interval --quick``: the reach only; a second run reuses the file."""
    root, _ = study
    out = root / "cli"
    argv = ["probe-interval", "--quick", "-o", str(out), "--no-progress",
            "--reaching-dataset", str(root / "reaching.nc")]
    assert main(argv) == 0
    with xr.open_dataset(out / "probe_interval.nc", engine="h5netcdf") as ds:
        assert list(ds["case"].values) == ["reach_0.6s", "reach_1.5s"]
    mtime = (out / "probe_interval.nc").stat().st_mtime_ns
    assert main(argv) == 0
    assert (out / "probe_interval.nc").stat().st_mtime_ns == mtime


def _rel(a, b):
    return float(np.max(np.abs(np.asarray(a) / np.asarray(b) - 1.0)))


def test_bent_equilibrium_estimates_reach_both_limits(study):
    _, out = study
    ds = xr.load_dataset(out / "probe_interval.nc", engine="h5netcdf")
    c = list(ds["case"].values).index("bent_equilibrium")
    assert float(ds["equilibrium_residual"].values[c]) < 1e-9
    assert not ds["relaxed_singular"].values[c].any() and bool(ds["relaxed_stable"].values[c])
    small = ds["small_force_tangential_stiffness"].values[c]  # (site, variant, interval)
    dts = ds["probe_interval_s"].values
    for v in (0, 1):
        assert _rel(small[:, v, -1], ds["relaxed_tangential_stiffness"].values[c, :, v]) < RELAXED_RTOL
    assert _rel(small[:, 1, 0], ds["instantaneous_tangential_stiffness"].values[c, :, 1]) < INSTANT_RTOL
    assert _rel(dts[0] ** 2 * small[:, 0, 0], ds["divergence_tangential"].values[c, :, 0]) < INSTANT_RTOL
    j = list(dts).index(0.002)
    fin = ds["finite_tangential_stiffness"].values[c, :, :, 0]
    assert _rel(fin, small[:, :, j]) < FINITE_RTOL


def test_bad_settings_raise():
    cfg = get_study("probe_interval").default_config()
    key = "study.probe_interval"
    with pytest.raises(ConfigError, match="finite_intervals_s.*must be among"):
        cfg.replace({f"{key}.intervals_s": [1e-3, 2e-3], f"{key}.finite_intervals_s": [5e-3]})
    with pytest.raises(ConfigError, match=r"intervals_s\[0\] = -1.0"):
        cfg.replace({f"{key}.intervals_s": [-1.0, 2e-3]})
    with pytest.raises(ConfigError, match=r"site_fractions\[0\] = 1.5"):
        cfg.replace({f"{key}.site_fractions": [1.5]})


def test_missing_reaching_dataset_is_one_line_error(tmp_path, capsys):
    code = main(["probe-interval", "-o", str(tmp_path / "x"), "--no-progress",
                 "--reaching-dataset", str(tmp_path / "absent.nc")])
    assert code == 2
    assert "absent.nc" in capsys.readouterr().err
    assert not (tmp_path / "x" / "probe_interval.nc").exists()
