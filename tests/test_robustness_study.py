"""The robustness study (Held et al. 2012, Section VI, Figure 13; STIFFNESS.md 4d).

Each test asserts a number against a derivation: how the finite-force
estimate approaches its exact F -> 0 limit, a system whose stiffness does
not depend on the force at all, and the study's files on a tiny reach.
"""

import importlib.util
import json
import pathlib
import sys
import tomllib

import jax.numpy as jnp
import numpy as np
import pytest
import xarray as xr

from octoarm.experiments.common import run_study
from octoarm.experiments.registry import get_study
from octoarm.io.config import ConfigError, build_run, parse_config
from octoarm.io.netcdf import write_dataset
from octoarm.model.posture import ArmState
from octoarm.stiffness.interface import OctopusArmModel
from octoarm.stiffness.probe import ProbeSettings, measure_stiffness, probe_runs
from octoarm.stiffness.sweep import percent_change, probe_sweep
from tiny import TINY_REACH_TOML as TINY

ROOT = pathlib.Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "spring_mass.py"
N = 3  # segments of TINY

# The opposite-pair directions cancel the even terms of the probe response, so
# k(F) - k_lin = c2 F^2 + c4 F^4 + ...: the log-log slope of the error against
# F is 2. Measured on this arm over F = 0.005-0.04 N: 2.00, 1.91, 1.99 at the
# three sites (the middle site's c2 is small, 1e-3 % at 0.01 N, so c4 shows);
# 0.15 covers that.
QUADRATIC_SLOPE_TOL = 0.15
# Figure 13's statistic, the largest |change| over sites between 2F and F, is
# dominated by the base site, whose ratios measure 4.00 and 3.99; 5 % margin.
QUADRATIC_RATIO_RTOL = 0.05
# Anchored linear springs at rest length: the only force dependence is the
# springs' geometric nonlinearity, |dK|/K ~ (dx / L)^2 with dx <= F / k_min =
# 2.5 mm at F = 0.1 N, L = 1 m: ~1e-5, i.e. ~1e-3 % (measured 5.2e-3 % at 0.1 N
# and 50 ms, 7e-5 % at 20 ms); 2e-2 % leaves margin and is 2000 times below
# the paper's 41 %.
SPRING_CHANGE_PCT = 2e-2
# Sweep against a direct probe: the same computation in the same compiled function.
SAME_COMPUTATION_RTOL = 1e-10
# One time's copies per compiled batch, as probe_sweep uses (the same compiled function).
ONE_TIME_CHUNK = N * 16


def _sweep(**changes) -> dict:
    """``[study.robustness]`` overrides (dotted keys) for :func:`run_study`."""
    return {f"study.robustness.{k}": (list(v) if isinstance(v, tuple) else v)
            for k, v in changes.items()}


def _load_example():
    spec = importlib.util.spec_from_file_location("spring_mass_robustness", EXAMPLE)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses resolve annotations through sys.modules
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def example():
    return _load_example()


@pytest.fixture(scope="module")
def small_arm():
    """The 3-segment arm of TINY, bent, all muscles at 0.6 (its compiled probes serve the
    end-to-end test too: same shapes and static structure)."""
    params, state, _, _ = build_run(parse_config(tomllib.loads(TINY)))
    return OctopusArmModel(params), state, jnp.full(3 * N + 1, 0.6, dtype=jnp.float64)


def test_force_sweep_error_shrinks_quadratically_to_the_exact_limit(small_arm):
    """On a 3-segment arm the change between two forces and the error against K_lin are O(F^2).

    (Not O(F): the 16 directions are 8 opposite pairs, so the quadratic term of
    the response cancels in the least-squares fit; tests/test_stiffness_linear.py.)
    """
    model, state, act = small_arm
    forces = np.array([0.005, 0.01, 0.02, 0.04])
    sweep = probe_sweep(model, state, act, np.arange(N), forces, [0.002], progress=False)
    assert not np.asarray(sweep.unstable).any()
    k = np.asarray(sweep.tangential())[0]  # (F, S)
    k_lin = np.asarray(sweep.tangential_linear())[0]  # (S,)
    err = np.abs(percent_change(k, k_lin))  # (F, S)
    slopes = np.polyfit(np.log(forces), np.log(err), 1)[0]  # (S,)
    np.testing.assert_allclose(slopes, 2.0, atol=QUADRATIC_SLOPE_TOL, err_msg=str(slopes))
    # Figure 13's quantity, the change against a baseline, shrinks the same way:
    # k(2F) - k(F) = 3 c2 F^2, so halving both forces divides it by 4.
    change = np.abs(percent_change(k[1:], k[:-1])).max(axis=1)  # 2F vs F, F = 0.005, 0.01, 0.02
    np.testing.assert_allclose(change[1:] / change[:-1], 4.0, rtol=QUADRATIC_RATIO_RTOL)
    # the sweep's baseline is exactly a direct probe of the same state
    states = ArmState(state.positions[None], state.velocities[None])
    direct = measure_stiffness(model, states, act[None], np.arange(N),
                               ProbeSettings(force_n=0.01, chunk_size=ONE_TIME_CHUNK),
                               progress=False)
    np.testing.assert_allclose(k[1], np.asarray(direct.ellipse.tangential_stiffness)[0],
                               rtol=SAME_COMPUTATION_RTOL)
    # some of its sites, in another order (how the study's step check takes its distal ones)
    part = sweep.at_sites([2, 0])
    np.testing.assert_array_equal(np.asarray(part.sites), [2, 0])
    np.testing.assert_array_equal(np.asarray(part.tangential()),
                                  np.asarray(sweep.tangential())[..., [2, 0]])
    np.testing.assert_array_equal(np.asarray(part.K_linear), np.asarray(sweep.K_linear)[:, [2, 0]])
    with pytest.raises(ValueError, match="site 5 is not one of the sweep's sites"):
        sweep.at_sites([0, 5])


def test_spring_system_stiffness_does_not_change_with_force_and_unstable_sites_are_recorded(example):
    """Linear springs at rest length: K is the closed form at every force and interval.

    Mass 0 is the closed-form single mass; mass 1 (the same springs, 5 m away)
    is made fragile: its runs go non-finite when it is pushed harder than
    0.05 N. That site is NaN and flagged at 0.1 N, and nothing else changes.
    """

    class FragileSecondMass(type(example.single_mass())):
        """Two anchored masses; runs blow up when mass 1 is pushed harder than 0.05 N."""

        def run(self, state, activation, load, duration_s):
            end = super().run(state, activation, load, duration_s)
            blow = jnp.linalg.norm(load[1]) > 0.05
            return example.SpringState(jnp.where(blow, jnp.nan, end.positions), end.velocities)

    one = example.single_mass(k_x=300.0, k_y=40.0, angle_deg=25.0)
    model = FragileSecondMass(
        mass=jnp.array([0.01, 0.01]), spring_mass=jnp.array([0, 0, 1, 1]),
        anchors=jnp.concatenate([one.anchors, one.anchors + jnp.array([5.0, 0.0])]),
        stiffness=jnp.array([300.0, 40.0, 300.0, 40.0]), rest_length=jnp.ones(4),
    )
    state = example.SpringState(jnp.array([[0.0, 0.0], [5.0, 0.0]]), jnp.zeros((2, 2)))
    forces = [0.001, 0.01, 0.1]
    # (the exact limit on these springs is tested in tests/test_stiffness_linear.py)
    sweep = probe_sweep(model, state, jnp.ones(()), [0, 1], forces, [0.02, 0.05], linear=False,
                        progress=False)
    k = np.asarray(sweep.tangential())  # (I, F, S); tangent (1, 0): k = K_xx
    expected = example.closed_form_stiffness(one)[0, 0]
    change = percent_change(k[..., 0], k[:, 1:2, 0])  # site 0 against 0.01 N
    assert np.abs(change).max() < SPRING_CHANGE_PCT, change
    # what change there is, is the O(F^2) nonlinearity: (F^2 - F0^2) scaling to 1e-3
    np.testing.assert_allclose(change[:, 0] / change[:, 2],
                               (0.001**2 - 0.01**2) / (0.1**2 - 0.01**2), rtol=1e-3)
    np.testing.assert_allclose(k[..., 0], expected, rtol=SPRING_CHANGE_PCT / 100)
    # the fragile site: flagged and NaN at 0.1 N only, the closed form below it
    np.testing.assert_array_equal(np.asarray(sweep.unstable)[..., 1], [[False, False, True]] * 2)
    assert not np.asarray(sweep.unstable)[..., 0].any()
    assert np.isnan(k[:, 2, 1]).all()
    np.testing.assert_allclose(k[:, :2, 1], expected, rtol=SPRING_CHANGE_PCT / 100)
    # probe_runs alone: the failing site is masked, the stable one kept, in one batch
    states = example.SpringState(state.positions[None], state.velocities[None])
    result, finite = probe_runs(model, states, jnp.ones((1,)), np.array([0, 1]),
                                ProbeSettings(force_n=0.1, interval_s=0.05, chunk_size=2 * 16),
                                progress=False)
    np.testing.assert_array_equal(finite, [[True, False]])
    assert np.all(np.isfinite(np.asarray(result.dx)[0, 0]))


def test_bad_sweep_values_raise(small_arm):
    model, state, act = small_arm
    with pytest.raises(ValueError, match="forces_n.*-0.01"):
        probe_sweep(model, state, act, [0], [-0.01, 0.01], [0.002], progress=False)
    with pytest.raises(ValueError, match="intervals_s must be strictly increasing"):
        probe_sweep(model, state, act, [0], [0.01], [0.002, 0.001], progress=False)
    cfg = get_study("robustness").default_config()
    with pytest.raises(ConfigError, match=r"study\.robustness\.large_force_n = 0\.1: not in"):
        cfg.replace(_sweep(forces_n=(0.001, 0.01), interval_forces_n="all"))
    with pytest.raises(ConfigError, match=r"study\.robustness\.interval_forces_n = .*must include"):
        cfg.replace(_sweep(interval_forces_n=(0.001, 0.01)))
    with pytest.raises(ValueError, match="pairs must have shape"):
        probe_sweep(model, state, act, [0], [0.01], [0.002], pairs=np.ones((2, 1)), progress=False)




def _tiny_reaching_dataset(path, small_arm) -> xr.Dataset:
    """A reaching-study-like file for TINY: its bent initial posture held at activation 0.6.

    Carries what the robustness study reads from a reaching result: positions,
    velocities and activations over time, and the configuration with its
    probe settings (as the reaching study writes it). Simulating the reach would only add compile time here; the
    reaching study itself is tested in tests/test_reaching_study.py.
    """
    model, state, act = small_arm
    config = parse_config(tomllib.loads(TINY)).to_dict()
    ds = xr.Dataset(
        {
            "positions": (("time", "boundary", "side", "component"),
                          np.asarray(state.positions)[None], {"units": "m"}),
            "velocities": (("time", "boundary", "side", "component"),
                           np.asarray(state.velocities)[None], {"units": "m/s"}),
            "activations": (("time", "muscle"), np.asarray(act)[None], {"units": "1"}),
        },
        coords={"time": [0.3]},
        attrs={"probe_steps": model.probe_steps, "probe_force_split": model.force_split.value},
    )
    write_dataset(ds, path, config)
    return xr.load_dataset(path, engine="h5netcdf")


def test_robustness_study_end_to_end_on_a_tiny_reach(tmp_path, small_arm):
    out = tmp_path / "study"
    reaching = _tiny_reaching_dataset(out / "reaching.nc", small_arm)
    study = get_study("robustness")
    # every force at 2 ms, the Figure 13 pair only at 1 ms
    settings = _sweep(forces_n=(0.001, 0.005, 0.01, 0.1), intervals_s=(0.001, 0.002),
                      interval_forces_n=(0.01, 0.1), steps_check_factor=0)
    result = run_study(study, out, progress=False, overrides=settings,
                       reaching_dataset=out / "reaching.nc")
    assert not result.reused
    for name in ("robustness.nc", "robustness_summary.json", "fig13_robustness.png",
                 "fig_robustness_sweep.png"):
        assert (out / name).stat().st_size > 0, name
    ds = xr.open_dataset(out / "robustness.nc", engine="h5netcdf")
    assert ds.sizes["site"] == N and ds.sizes["force_n"] == 4 and ds.sizes["probe_interval_s"] == 2
    assert ds["tangential_stiffness"].dims == ("probe_interval_s", "force_n", "site")
    assert ds["tangential_stiffness"].attrs["units"] == "N/m"
    assert ds["force_n"].attrs["units"] == "N" and ds["probe_interval_s"].attrs["units"] == "s"
    np.testing.assert_array_equal(ds["segment"].values, np.arange(1, N + 1))
    probed = ds["probed"].values
    np.testing.assert_array_equal(probed, [[False, False, True, True], [True] * 4])
    for var in ("tangential_stiffness", "percent_change", "percent_error_vs_linear",
                "tangential_stiffness_alt"):
        values = ds[var].values
        assert np.all(np.isfinite(values[probed])) and np.all(np.isnan(values[~probed])), var
    for var in ("tangential_stiffness_linear", "interval_percent_change"):
        assert np.all(np.isfinite(ds[var].values)), var
    assert not ds["unstable"].values.any()
    # the arm rebuilt from the stored configuration is the same arm: the baseline
    # (0.01 N, 2 ms) equals a direct probe of the state
    model, state, act = small_arm
    direct = measure_stiffness(model, ArmState(state.positions[None], state.velocities[None]),
                               act[None], np.arange(N), ProbeSettings(chunk_size=ONE_TIME_CHUNK),
                               progress=False)
    np.testing.assert_allclose(ds["tangential_stiffness"].sel(force_n=0.01, probe_interval_s=0.002),
                               np.asarray(direct.ellipse.tangential_stiffness)[0],
                               rtol=SAME_COMPUTATION_RTOL)
    np.testing.assert_allclose(ds["percent_change"].sel(force_n=0.01).values, 0.0, atol=1e-12)
    ds.close()
    summary = json.loads((out / "robustness_summary.json").read_text())
    assert len(summary["fig13"]["percent_change_per_segment"]) == N
    assert {c["figure"] for c in summary["comparisons"]} >= {"Fig. 13", "Sec. VI"}
    # a second call with the same reaching result and sweep reuses the file
    mtime = (out / "robustness.nc").stat().st_mtime_ns
    again = run_study(study, out, progress=False, reaching_dataset=reaching,
                      overrides=settings)
    assert again.reused and (out / "robustness.nc").stat().st_mtime_ns == mtime
    # another sweep is another result; without the exact limit (as --quick) it is NaN, not 0
    other = _sweep(forces_n=(0.01, 0.1), intervals_s=(0.002,), interval_forces_n="all",
                   steps_check_factor=0, linear="none")
    result = run_study(study, out, progress=False, reaching_dataset=reaching, overrides=other,
                       figures=False)
    assert not result.reused and not result.summary["sweep"]["exact_limit_computed"]
    ds = xr.load_dataset(out / "robustness.nc", engine="h5netcdf")
    assert np.isnan(ds["tangential_stiffness_linear"].values).all()
    assert np.isfinite(ds["percent_change"].values).all()


def test_robustness_cli_rejects_a_missing_reaching_dataset(tmp_path, capsys):
    from octoarm.cli import main

    missing = tmp_path / "no_such_reaching.nc"
    code = main(["--compile-cache", "none", "robustness", "-o", str(tmp_path / "out"),
                 "--reaching-dataset", str(missing), "--quick", "--no-progress"])
    assert code == 2
    assert str(missing) in capsys.readouterr().err
    assert not (tmp_path / "out" / "robustness.nc").exists()
