"""Configuration loading, the run dataset and the command line (STYLE.md test rules 11, 12).

The command line is run in-process on a 3-segment arm: one compiled run is
shared by the tests through a module-scoped fixture.
"""

from __future__ import annotations

import inspect
import logging
import tomllib
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
from PIL import Image

from octoarm.cli import EXIT_ERROR, EXIT_OK, EXIT_UNSTABLE, main
from octoarm.io.config import (
    ConfigError,
    build_params,
    build_run,
    load_config,
    output_times,
    parse_config,
)
from octoarm.io.netcdf import config_to_toml, read_config
from octoarm.io.trajectory import dataset_segment_activation, dataset_to_positions
from octoarm.model.layout import DORSAL, VENTRAL
from octoarm.model.params import build_arm

CONFIGS = Path(__file__).resolve().parents[1] / "configs"

TINY_ACTIVATION = 0.3
TINY_TOML = f"""
[arm]
n_segments = 3
length_m = 0.06
width_base_m = 0.01
width_tip_m = 0.004

[activation]
kind = "constant"
values = {TINY_ACTIVATION}

[simulation]
duration_s = 0.02
output_dt_s = 0.005
"""
TINY_TIMES = 5  # 0.02 s / 0.005 s + 1

#: MODEL.md 5.5: the worst relative area error of a run must stay below 1e-6 in tests.
AREA_ERROR_LIMIT = 1e-6
#: P = p / d is one division: agreement to rounding (a few ulp of float64).
RELATIVE_ROUNDING = 1e-12


_BUILD_ARM_DEFAULTS = {
    name: p.default for name, p in inspect.signature(build_arm).parameters.items()
}


def _config_error(data) -> str:
    with pytest.raises(ConfigError) as info:
        parse_config(data)
    return str(info.value)


# --------------------------------------------------------------------------- config errors


@pytest.mark.parametrize(
    ("data", "expected"),
    [
        ({"arm": {"lenght_m": 0.1}}, ["arm.lenght_m", "unknown key", "'length_m'"]),
        ({"amr": {"length_m": 0.1}}, ["amr", "unknown section"]),
        ({"muscle": {"law": "linear", "sigma_max": 8e4}}, ["muscle.sigma_max", "unknown key"]),
        ({"initial": {"radius_m": 0.02}}, ["initial.radius_m", "unknown key"]),
        ({"arm": {"shape": "square", "width_tip_m": 0.01}}, ["arm.width_tip_m", "square"]),
        ({"arm": {"length_m": -0.1}}, ["arm.length_m", "-0.1"]),
        ({"arm": {"width_tip_m": 0.0}}, ["arm.width_tip_m", "0.0"]),
        ({"arm": {"n_segments": 3.5}}, ["arm.n_segments", "3.5", "integer"]),
        ({"arm": {"n_segments": "3"}}, ["arm.n_segments", "'3'", "integer"]),
        ({"arm": {"gravity": True}}, ["arm.gravity", "True", "number"]),
        ({"arm": {"gravity": float("inf")}}, ["arm.gravity", "inf", "finite"]),
        ({"arm": {"drag_area": "huge"}}, ["arm.drag_area", "'huge'", "'side'"]),
        ({"arm": 3}, ["arm", "table"]),
        ({"muscle": {"sigma_max": -1.0}}, ["muscle.sigma_max", "-1.0"]),
        ({"muscle": {"curves": "exponential"}}, ["muscle.curves", "'exponential'"]),
        (
            {"activation": {"kind": "constant", "values": 1.5}},
            ["activation.values", "1.5", "[0, 1]"],
        ),
        (
            {"activation": {"kind": "constant", "values": [0.2] * 60 + [-0.1]}},
            ["activation.values[60]", "-0.1", "[0, 1]"],
        ),
        ({"activation": {"kind": "constant"}}, ["activation.values", "required"]),
        (
            {"activation": {"kind": "bend", "dorsal": 1.2, "ventral": 0.3}},
            ["activation.dorsal", "1.2", "less than or equal to 1"],
        ),
        ({"activation": {"kind": "wave", "tau_s": 0.0}}, ["activation.tau_s", "0.0"]),
        (
            {
                "activation": {
                    "kind": "tabulated",
                    "times_s": [1.0, 0.0],
                    "values": [[0.0] * 61] * 2,
                }
            },
            ["activation.times_s", "increasing"],
        ),
        ({"activation": {"kind": "wafe"}}, ["activation.kind", "'wafe'", "'wave'"]),
        ({"simulation": {"output_dt_s": 0.3}}, ["simulation.output_dt_s", "0.3", "whole number"]),
        ({"simulation": {"rtol": 0.0}}, ["simulation.rtol", "0.0"]),
    ],
)
def test_config_error_names_key_and_value(data, expected):
    message = _config_error(data)
    for text in expected:
        assert text in message


def test_load_config_names_the_dotted_key_of_an_unknown_key(tmp_path: Path):
    path = tmp_path / "typo.toml"
    path.write_text("[arm]\nlenght_m = 0.1\n")
    with pytest.raises(ConfigError, match=r"arm\.lenght_m"):
        load_config(path)


def test_bent_posture_checked_against_the_arm_names_the_key():
    cfg = parse_config({"initial": {"posture": "bent", "radius_m": 0.005}})
    with pytest.raises(ConfigError, match=r"initial\.radius_m = 0\.005"):
        build_run(cfg)  # the radius must exceed half the 15 mm base width


# --------------------------------------------------------------------------- defaults, round trip


def test_defaults_resolve_to_model_values():
    resolved = parse_config({}).to_dict()
    assert resolved == {
        "arm": {  # MODEL.md 2, 3, 4.4, 5.5, 6, 7, 11
            "shape": "tapered",
            "n_segments": 20,
            "length_m": 0.24,
            "width_base_m": 0.015,
            "width_tip_m": 0.001,
            "rest_over_optimal": 0.8,
            "rho_arm": 1042.0,
            "rho_sea": 1022.0,
            "gravity": 9.81,
            "c_tan": 0.0256,
            "c_per": 1.013,
            "baumgarte_zeta": 1.0,
            "baumgarte_omega": 200.0,
            "drag_area": "side",
            "drag_velocity": "centroid",
            "base_condition": "clamped",
        },
        "muscle": {  # MODEL.md 4.2-4.5, 4.7
            "law": "hill",
            "sigma_max": 8e4,
            "v_max_per_lm": 10.0,
            "fv_smoothing": 0.02,
            "c_visc": 0.0,
            "velocity_dependent": True,
            "curves": "placeholder",
        },
        "initial": {"posture": "straight"},
        "activation": {  # MODEL.md 9.1
            "kind": "wave",
            "a_max": 1.0,
            "tau_s": 0.02,
            "t0_s": 0.0,
            "travel_time_s": 1.0,
            "gain_ventral": 1.0,
            "gain_dorsal": 1.0,
            "gain_transverse": 1.0,
        },
        "simulation": {  # MODEL.md 8
            "duration_s": 1.0,
            "output_dt_s": 0.001,
            "rtol": 1e-6,
            "atol_position_m": 1e-9,
            "atol_velocity_m_s": 1e-7,
            "max_step_s": 0.01,  # the integrator's step ceiling (StepControl.h_max)
        },
        "probe": {  # STIFFNESS.md 2, the paper's F_ext and 16 directions
            "force_n": 0.01,
            "interval_s": 0.002,
            "n_directions": 16,
            "steps": 16,
            "force_split": "each",
            # Not a MODEL.md value: the package's choice for the stiffness method
            # (see StaticPressureLoad); the config follows the builder's default.
            "static_pressure_load": _BUILD_ARM_DEFAULTS["static_pressure_load"].value,
        },
    }
    params = build_params(parse_config({}))
    # MODEL.md 2: total mass 20.09 g for the default tapered arm (two nodes per boundary).
    assert float(params.node_mass.sum()) == pytest.approx(20.09e-3, abs=0.005e-3)


def test_bent_default_posture_is_model_9_1():
    cfg = parse_config({"initial": {"posture": "bent"}})
    assert cfg.to_dict()["initial"] == {
        "posture": "bent",
        "straight_length_m": 0.024,
        "radius_m": 0.02,
        "bend_angle_deg": 135.0,
        "rotation_deg": 0.0,
    }


VARIANTS = {
    "arm": {"shape": "square", "n_segments": 4, "length_m": 0.04, "drag_velocity": "node"},
    "muscle": {
        "law": "hill",
        "velocity_dependent": False,
        "curves": {
            "active_lambda": [0.4, 1.0, 1.6],
            "active_value": [0.0, 1.0, 0.0],
            "passive_lambda": [1.0, 1.6],
            "passive_value": [0.0, 1.0],
        },
    },
    "activation": {"kind": "tabulated", "times_s": [0.0, 0.5], "values": [[0.0] * 13, [1.0] * 13]},
}


@pytest.mark.parametrize(
    "source",
    [
        CONFIGS / "reaching.toml",
        CONFIGS / "bending.toml",
        VARIANTS,
        {"muscle": {"law": "linear"}, "activation": {"kind": "constant", "values": [0.5] * 61}},
    ],
    ids=["reaching", "bending", "variants", "linear"],
)
def test_to_dict_round_trips_through_parse_config_and_toml(source):
    cfg = load_config(source) if isinstance(source, Path) else parse_config(source)
    resolved = cfg.to_dict()
    assert parse_config(resolved) == cfg
    assert parse_config(tomllib.loads(config_to_toml(resolved))).to_dict() == resolved


def test_shipped_configs_hold_what_they_promise():
    reaching = load_config(CONFIGS / "reaching.toml").to_dict()
    assert reaching["arm"]["shape"] == "tapered"
    assert reaching["initial"]["posture"] == "bent"
    assert reaching["activation"]["kind"] == "wave"
    times = output_times(load_config(CONFIGS / "reaching.toml").simulation)
    assert times.size == 301 and times[-1] == 1.5 and np.allclose(np.diff(times), 0.005)
    bending = load_config(CONFIGS / "bending.toml").to_dict()
    assert bending["arm"]["shape"] == "square" and bending["initial"]["posture"] == "straight"
    assert bending["activation"] == {
        "kind": "bend",
        "dorsal": 0.33,
        "ventral": 0.3,
        "transverse": 0.5,
    }
    assert bending["simulation"]["duration_s"] == 1.0


# --------------------------------------------------------------------------- command line


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """(exit status, config path, result path) of ``octoarm simulate`` on the tiny config."""
    folder = tmp_path_factory.mktemp("cli")
    config = folder / "tiny.toml"
    config.write_text(TINY_TOML)
    out = folder / "tiny.nc"
    status = main(["simulate", str(config), "-o", str(out), "--no-progress"])
    return status, config, out


def test_simulate_writes_a_complete_dataset(tiny_run):
    status, config, out = tiny_run
    assert status == EXIT_OK
    with xr.open_dataset(out) as ds:
        assert dict(ds.sizes) == {
            "time": TINY_TIMES,
            "boundary": 4,
            "side": 2,
            "component": 2,
            "muscle": 10,
            "segment": 3,
        }
        assert list(ds["side"].values) == ["ventral", "dorsal"]
        assert list(ds["component"].values) == ["x", "y"]
        assert ds["positions"].dims == ("time", "boundary", "side", "component")
        for name, variable in ds.variables.items():
            # every variable has units, except CF flag variables (flag_values, no unit)
            assert "units" in variable.attrs or "flag_values" in variable.attrs, name
        assert ds["force_gravity"].attrs["units"] == "N"
        assert ds["P_total"].attrs["units"] == "Pa"
        for key in ("n_accepted_steps", "n_rejected_steps", "wall_time_s", "max_area_error"):
            assert key in ds.attrs
        assert ds.attrs["n_accepted_steps"] > 0
        assert ds.attrs["max_area_error"] < AREA_ERROR_LIMIT
        assert float(np.abs(ds["area_relative_error"]).max()) < AREA_ERROR_LIMIT
        np.testing.assert_allclose(ds["activations"].values, TINY_ACTIVATION)
        np.testing.assert_allclose(
            ds["P_total"] * ds["segment_depth"], ds["p_total"], rtol=RELATIVE_ROUNDING
        )
        # The resolved configuration is stored and equals the one loaded from the file.
        assert parse_config(read_config(ds)) == load_config(config)
        # The straight rest arm at t = 0: base at x = 0, ventral at -w/2, dorsal at +w/2.
        positions = dataset_to_positions(ds)
        assert positions.shape == (TINY_TIMES, 4, 2, 2)
        np.testing.assert_allclose(positions[0, :, VENTRAL, 0], [0.0, 0.02, 0.04, 0.06])
        np.testing.assert_allclose(positions[0, :, DORSAL, 1], [0.005, 0.004, 0.003, 0.002])
        np.testing.assert_allclose(dataset_segment_activation(ds), TINY_ACTIVATION)


def test_simulate_keeps_a_finished_result_unless_recomputed(tiny_run, capsys):
    _, config, out = tiny_run
    before = out.stat().st_mtime_ns
    assert main(["simulate", str(config), "-o", str(out), "--no-progress"]) == EXIT_OK
    assert "already holds" in capsys.readouterr().out
    assert out.stat().st_mtime_ns == before
    assert main(["simulate", str(config), "-o", str(out), "--no-progress", "--recompute"]) == EXIT_OK
    assert "wrote" in capsys.readouterr().out
    assert out.stat().st_mtime_ns != before


def test_quiet_shows_only_warnings_and_errors(tiny_run, capsys):
    _, config, out = tiny_run
    # -q: neither the reuse note nor, on a recomputation, the 'simulating'/'wrote' lines
    assert main(["-q", "simulate", str(config), "-o", str(out)]) == EXIT_OK
    assert capsys.readouterr() == ("", "")
    assert main(["-q", "simulate", str(config), "-o", str(out), "--recompute"]) == EXIT_OK
    assert capsys.readouterr() == ("", "")
    # ... while the library's warnings still come through
    logging.getLogger("octoarm.sim").warning("a warning under -q")
    assert capsys.readouterr().out == "a warning under -q\n"
    logging.getLogger("octoarm.sim").info("an info line under -q")
    assert capsys.readouterr().out == ""
    # without -q the same command says what it did
    assert main(["simulate", str(config), "-o", str(out)]) == EXIT_OK
    assert "already holds" in capsys.readouterr().out
    with pytest.raises(SystemExit):  # -q and -v contradict each other
        main(["-q", "-v", "simulate", str(config), "-o", str(out)])


def test_plot_arm_writes_pngs_and_a_gif(tiny_run, tmp_path: Path):
    _, _, out = tiny_run
    args = ["plot-arm", str(out), "-o", str(tmp_path), "--snapshots", "2", "--max-frames", "3"]
    assert main(args) == EXIT_OK
    pngs = sorted(p.name for p in tmp_path.glob("*.png"))
    assert pngs == ["arm_snapshot_00.png", "arm_snapshot_01.png", "arm_snapshots.png"]
    with Image.open(tmp_path / "arm.gif") as gif:
        assert gif.format == "GIF" and gif.n_frames == 3


def _assert_failed_cleanly(status, capsys, folder: Path, out: Path, *expected,
                           code: int = EXIT_ERROR) -> None:
    assert status == code
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    for text in expected:
        assert text in err
    assert not out.exists()
    assert not any(".tmp" in p.name for p in folder.iterdir())


def test_bad_config_exits_2_naming_the_key(tmp_path: Path, capsys):
    config = tmp_path / "typo.toml"
    config.write_text(TINY_TOML.replace("length_m", "lenght_m"))
    out = tmp_path / "typo.nc"
    status = main(["simulate", str(config), "-o", str(out)])
    _assert_failed_cleanly(status, capsys, tmp_path, out, "arm.lenght_m")


def test_unstable_run_exits_3_and_writes_nothing(tmp_path: Path, capsys):
    # Baumgarte gain 1e150 rad/s: omega^2 ~ 1e300 turns the area drift of the first
    # step into an overflowing pressure, so every step is rejected until the step
    # size underflows at t = 0 (a finite value that passes validation).
    config = tmp_path / "unstable.toml"
    config.write_text(TINY_TOML.replace("[arm]", "[arm]\nbaumgarte_omega = 1e150"))
    out = tmp_path / "unstable.nc"
    status = main(["simulate", str(config), "-o", str(out), "--no-progress"])
    _assert_failed_cleanly(status, capsys, tmp_path, out, "unstable", "segment", code=EXIT_UNSTABLE)
