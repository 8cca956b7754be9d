"""Every study runs from a TOML file alone, through the command line, and records every key set.

One tiny configuration file (a 3-segment arm, short reach, small sweeps) holds the simulation,
the probes and every study's table; each study's subcommand runs on it into one folder (theory,
robustness and probe-interval read the reaching study's file there). The 3-segment arm shares its
compiled kernels with the other study tests.
"""

from __future__ import annotations

import json
import re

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
    assert table is not None, name
    assert all(table[k] == v for k, v in user.get("study", {}).get(name, {}).items()), name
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


def test_a_reused_study_keeps_its_figures(folder, capsys):
    # run_study's promise: a reused result keeps the figures drawn from it, untouched, while
    # every one is there; a missing one has them all drawn again
    out = folder / "out"
    argv = ["reaching", "--config", str(folder / "tiny.toml"), "-o", str(out), "--no-progress"]
    if not (out / "reaching.nc").is_file():  # run alone
        assert main(argv) == 0
    images = sorted(p for p in out.iterdir() if p.suffix in (".png", ".gif"))
    assert images
    drawn = {p: (p.read_bytes(), p.stat().st_mtime_ns) for p in images}
    capsys.readouterr()
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "reaching: reused" in printed and "figures already drawn" in printed, printed
    assert {p: (p.read_bytes(), p.stat().st_mtime_ns) for p in images} == drawn
    images[0].unlink()
    assert main(argv) == 0
    assert "figures already drawn" not in capsys.readouterr().out
    assert all(p.is_file() for p in images)
    assert all(p.stat().st_mtime_ns > drawn[p][1] for p in images[1:])


def test_bending_runs_from_the_file_alone(folder):
    out = folder / "bend_out"
    assert main(["bending", "--config", str(folder / "bend.toml"), "-o", str(out),
                 "--no-progress", "--no-figures"]) == 0
    stored = _stored(out / "bending.nc")
    assert stored["arm"]["n_segments"] == 3
    assert stored["study"]["bending"]["bend_angles_deg"] == [0.0, 10.0]
    with xr.open_dataset(out / "bending.nc", engine="h5netcdf") as ds:
        np.testing.assert_allclose(ds["bend_angle"].values, [0.0, 10.0], atol=1e-3)


#: Every file the tiny runs write: the five studies' and ``octoarm simulate``'s.
FILES = {"reaching": "out", "theory": "out", "robustness": "out", "probe_interval": "out",
         "bending": "bend_out", "simulate": "out"}


def _write(folder, name):
    """Run (or reuse, after the tests above) the command that writes ``name``'s file."""
    out = folder / FILES[name]
    if name == "simulate":
        argv = ["simulate", str(folder / "tiny.toml"), "-o", str(out / "simulate.nc")]
    elif name == "bending":
        argv = ["bending", "--config", str(folder / "bend.toml"), "-o", str(out), "--no-figures"]
    else:
        argv = [name.replace("_", "-"), "--config", str(folder / "tiny.toml"), "-o", str(out),
                "--no-figures"]
    assert main(argv + ["--no-progress"]) == 0
    return out / f"{name}.nc"


@pytest.mark.parametrize("name", list(FILES))
def test_every_file_follows_cf(folder, name):
    """CF-1.11: a long_name on every variable, UDUNITS units, the global attributes, flags."""
    cf_units = pytest.importorskip("cf_units")
    pytest.importorskip("cf_xarray")
    path = _write(folder, name)
    with xr.open_dataset(path, engine="h5netcdf") as ds:
        assert ds.attrs["Conventions"] == "CF-1.11"
        assert ds.attrs["title"] and ds.attrs["institution"] and ds.attrs["history"]
        assert ds.attrs["source"].startswith("octoarm ")
        assert "ICRA 2012" in ds.attrs["references"]
        assert "94:1443-1458" in ds.attrs["references"]
        unlabelled = [v for v in ds.variables if not ds[v].attrs.get("long_name")]
        assert not unlabelled, f"{name}: no long_name on {unlabelled}"
        for v in ds.variables:
            units = ds[v].attrs.get("units")
            if units is not None:
                cf_units.Unit(units)  # raises ValueError on a string UDUNITS cannot parse
            if "flag_values" in ds[v].attrs:
                meanings = ds[v].attrs["flag_meanings"].split()
                assert len(meanings) == len(np.atleast_1d(ds[v].attrs["flag_values"])), v
        # cf-xarray finds the variables by their CF attributes
        if "time" in ds.variables:
            assert ds.cf.standard_names["time"] == ["time"]
            assert ds.cf["time"].name == "time"
        if name == "reaching":
            has = ds["has_bend"].values.astype(bool)
            np.testing.assert_array_equal((ds["has_bend"].cf == "bend").values, has)
            # missing values: NaN exactly where there is no bend, the site a declared fill value
            arc = ds["bend_arc_position"].values
            assert np.all(np.isnan(arc) == ~has) and np.all(arc[has] >= 0)
            assert np.all(np.isnan(ds["bend_site"].values) == ~has)
    if name == "reaching":
        with xr.open_dataset(path, engine="h5netcdf", mask_and_scale=False) as raw:
            assert raw["bend_site"].dtype.kind == "i"
            assert raw["bend_site"].attrs["_FillValue"] == -1


def test_report_model_choices_are_the_configuration_run(folder):
    """A non-default run (1 ms probes, another drag coefficient, 3 segments) shows in the report."""
    from octoarm.experiments.common import run_study
    from octoarm.experiments.registry import get_study
    from octoarm.report.html import model_choices, write_report

    custom = {"probe.interval_s": 0.001, "arm.c_tan": 0.05}
    reach = run_study(get_study("reaching"), folder / "custom", config=folder / "tiny.toml",
                      overrides=custom, progress=False, figures=False)
    bend = run_study(get_study("bending"), folder / "bend_out", config=folder / "bend.toml",
                     progress=False, figures=False)
    assert reach.config.probe.interval_s == 0.001
    with xr.open_dataset(reach.dataset_path, engine="h5netcdf") as ds:
        assert read_config(ds)["probe"]["interval_s"] == 0.001  # the file was computed with it
    outputs = {"reaching": reach, "bending": bend}
    page = write_report(folder / "custom" / "report.html", outputs, quick=True).read_text()
    table = {item: value for item, _, value in model_choices(outputs)}
    expected = {
        "octoarm: probe interval": "1 ms in 16 fixed Rodas4 steps, F_ext 0.012 N in 16 directions",
        "12.2 drag": "C_tan 0.05",
        "12.6 drift control and integrator": "rtol 0.0001, step ceiling 0.005 s",
        "12.14 segment count": "N = 3",
        "12.16 bending-arm size": "square segments, N = 3, L = 0.036 m, w = l = L/N = 12 mm",
        "12.5 initial bent posture": "straight 0.012 m, arc radius 0.02 m through 30.0 deg",
    }
    for item, text in expected.items():
        assert text in table[item], (item, table[item])
        assert text in page.replace("&#x27;", "'"), item
    # the defaults read otherwise: the table follows the run, not the packaged configuration
    default = {item: value for item, _, value in model_choices({})}
    assert "2 ms in 16" in default["octoarm: probe interval"]
    assert all(text not in default[item] for item, text in expected.items()), default


#: Each study's figure functions (module, names), drawn from its tiny file.
FIGURES = {
    "reaching": ("octoarm.plot.stiffness", ("figure1", "figure2", "figure3")),
    "theory": ("octoarm.plot.theory", ("figure11", "figure12")),
    "robustness": ("octoarm.plot.robustness", ("figure13", "sweep_figure")),
    "probe_interval": ("octoarm.plot.probe_interval", ("figure_probe_interval",)),
    "bending": ("octoarm.plot.bending", ("figure4", "figure5", "figure6")),
}
_UNIT = re.compile(r"\(([^()]|\([^()]*\))+\)\s*$")  # "... (unit)" at the end of a label


def _categorical(ticks) -> bool:
    """Whether an axis' tick labels are names (a category axis), not numbers."""
    texts = [t.get_text().replace("\u2212", "-") for t in ticks if t.get_text()]
    if not texts:
        return False
    try:
        [float(t) for t in texts]
    except ValueError:
        return True
    return False


@pytest.mark.parametrize("name", list(FIGURES))
def test_figures_are_returned_with_units_on_every_axis(folder, name, tmp_path):
    """figureN(ds) -> Figure, drawn without pyplot; every labelled axis says its unit."""
    import importlib
    import sys

    from matplotlib.figure import Figure

    from octoarm.plot._style import save_figure

    module, names = FIGURES[name]
    ds = xr.load_dataset(_write(folder, name), engine="h5netcdf")
    plot = importlib.import_module(module)
    for fname in names:
        fig = getattr(plot, fname)(ds)
        assert isinstance(fig, Figure), fname
        axes = [ax for ax in fig.axes if ax.get_visible() and ax.axison]
        assert axes, fname
        for ax in axes:
            for label, ticks in ((ax.get_xlabel(), ax.get_xticklabels()),
                                 (ax.get_ylabel(), ax.get_yticklabels())):
                if label and not _categorical(ticks):  # a category axis has no unit
                    assert _UNIT.search(label), (fname, label)
            assert ax.get_xlabel() or ax.get_ylabel(), (fname, ax.get_title())
        path = save_figure(fig, tmp_path / f"{fname}.png")
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "matplotlib.pyplot" not in sys.modules or not sys.modules["matplotlib.pyplot"].get_fignums()
