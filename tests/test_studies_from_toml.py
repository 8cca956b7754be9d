"""Every study runs from a TOML file alone, through the command line, and records every key set.

One tiny configuration file (a 3-segment arm, short reach, small sweeps) holds the simulation,
the probes and every study's table; each study's subcommand runs on it into one folder (theory,
robustness and probe-interval read the reaching study's file there). The 3-segment arm shares its
compiled kernels with the other study tests.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import xarray as xr

from octoarm.cli import main
from octoarm.io.config import load_config
from octoarm.io.netcdf import read_config

TINY = """
[arm]
shape = "tapered"
n_segments = 3
length_m = 0.036
width_base_m = 0.012
width_tip_m = 0.008
c_tan = 0.03
[initial]
posture = "bent"
straight_length_m = 0.012
radius_m = 0.02
bend_angle_deg = 30.0
[activation]
kind = "wave"
travel_time_s = 0.2
[simulation]
duration_s = 0.3
output_dt_s = 0.1
rtol = 1e-4
max_step_s = 0.005
[probe]
force_n = 0.012
[study.reaching]
probe_dt_s = 0.3
figure1_time_s = 0.1
[study.robustness]
forces_n = [0.01, 0.1]
intervals_s = [0.002]
baseline_force_n = 0.01
large_force_n = 0.1
baseline_interval_s = 0.002
interval_forces_n = "all"
steps_check_factor = 0
linear = "none"
[study.probe_interval]
intervals_s = [1e-4, 2e-3]
finite_intervals_s = [2e-3]
reaching_times_s = [0.3]
site_fractions = [0.5]
long_probe_steps = 16
include_bent_arm = false
bend_settle_s = 0.1
"""

BEND = """
[arm]
shape = "square"
n_segments = 3
length_m = 0.036
[study.bending]
bend_angles_deg = [0.0, 10.0]
settle_s = 0.2
settle_output_dt_s = 0.1
simulate_approach = false
verify_s = 0.02
alternatives = false
"""

#: Keys the tiny file sets, with their values: each must be in every result's stored configuration.
SET_KEYS = {("arm", "c_tan"): 0.03, ("simulation", "max_step_s"): 0.005,
            ("simulation", "rtol"): 1e-4, ("probe", "force_n"): 0.012}


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    root = tmp_path_factory.mktemp("from_toml")
    (root / "tiny.toml").write_text(TINY)
    (root / "bend.toml").write_text(BEND)
    return root


def _stored(path):
    with xr.open_dataset(path, engine="h5netcdf") as ds:
        return read_config(ds)


def _lookup(stored: dict, section: str, key: str):
    if section in stored:
        return stored[section].get(key)
    return stored.get("reaching", {}).get(section, {}).get(key)  # a study keyed on the reach


@pytest.mark.parametrize("study", ["reaching", "theory", "robustness", "probe-interval"])
def test_study_runs_from_the_file_alone(folder, study):
    out = folder / "out"
    argv = [study, "--config", str(folder / "tiny.toml"), "-o", str(out), "--no-progress"]
    assert main(argv + (["--no-figures"] if study != "reaching" else [])) == 0
    name = study.replace("-", "_")
    summary = json.loads((out / f"{name}_summary.json").read_text())
    assert summary["comparisons"], name
    stored = _stored(out / f"{name}.nc")
    # the study's own table as the file set it
    user = load_config(folder / "tiny.toml").to_dict()
    table = stored.get("study", {}).get(name)
    assert table is not None and all(table[k] == v for k, v in user["study"][name].items()
                                     if k in table), name
    if name == "reaching":
        for (section, key), value in SET_KEYS.items():
            assert stored[section][key] == value, (section, key)
        with xr.open_dataset(out / "reaching.nc", engine="h5netcdf") as ds:
            assert ds.attrs["probe_force_n"] == 0.012
            np.testing.assert_allclose(ds["time"].values, [0.0, 0.1, 0.3])
    else:  # keyed on the reaching result, whose stored configuration holds every key set
        reach = _stored(out / "reaching.nc")
        for (section, key), value in SET_KEYS.items():
            assert reach[section][key] == value, (section, key)


def test_bending_runs_from_the_file_alone(folder):
    out = folder / "bend_out"
    assert main(["bending", "--config", str(folder / "bend.toml"), "-o", str(out),
                 "--no-progress", "--no-figures"]) == 0
    stored = _stored(out / "bending.nc")
    assert stored["arm"]["n_segments"] == 3
    assert stored["study"]["bending"]["bend_angles_deg"] == [0.0, 10.0]
    with xr.open_dataset(out / "bending.nc", engine="h5netcdf") as ds:
        np.testing.assert_allclose(ds["bend_angle"].values, [0.0, 10.0], atol=1e-3)
