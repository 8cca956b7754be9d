"""The bending study: steady states by static equilibrium, their checks, and the study end to end."""

import json
import pathlib

import jax.numpy as jnp
import numpy as np
import pytest
import xarray as xr

from octoarm.experiments.bending import (
    bend_activations,
    bend_angle_deg,
    run_bending,
)
from octoarm.experiments.common import run_study
from octoarm.experiments.registry import get_study
from octoarm.io.config import BendingLevel, ConfigError, load_config
from octoarm.model import geometry
from octoarm.model.equilibrium import EquilibriumError, linear_stability, solve_equilibrium
from octoarm.model.forces import acceleration
from octoarm.model.params import square_arm
from octoarm.model.posture import ArmState, straight_state
from octoarm.sim.simulate import simulate

ROOT = pathlib.Path(__file__).resolve().parents[1]


def BendingSettings(**changes):
    """The packaged [study.bending] with ``changes`` (validated)."""
    cfg = get_study("bending").default_config()
    changes = {f"study.bending.{k}": (list(v) if isinstance(v, tuple) else
                                      v.value if isinstance(v, BendingLevel) else v)
               for k, v in changes.items()}
    return cfg.replace(changes).study.bending


def _arm(gravity=9.81):
    return square_arm(n_segments=4, length_m=0.048, gravity=gravity)


def _settle(params, act, t=0.3):
    """A simulated state near the steady state (Newton's starting point)."""
    tr = simulate(params, straight_state(params), act, np.array([0.0, t]), progress=False)
    return tr.positions[-1]


def test_default_bending_config_is_configs_bending_toml():
    shipped = load_config(ROOT / "configs" / "bending.toml")
    assert get_study("bending").default_config() == shipped


def test_bend_activations_mean_fixed_and_weaker_fixed():
    params = _arm()
    n = params.n_segments
    for level in BendingLevel:
        st = BendingSettings(level=level)
        for s in (-0.1, 0.0, 0.07):
            a = bend_activations(params, s, st)
            a_v, a_d = a[0], a[n]
            assert np.log(a_d / a_v) == pytest.approx(s, abs=1e-14)
            assert np.all(a[2 * n:] == 0.5)
            if level is BendingLevel.MEAN_FIXED:
                assert 0.5 * (a_d + a_v) == pytest.approx(0.3, abs=1e-14)
            else:
                assert min(a_d, a_v) == pytest.approx(0.3, abs=1e-14)
    with pytest.raises(ValueError, match="out of reach"):
        bend_activations(params, 2.0, BendingSettings(level=BendingLevel.WEAKER_FIXED))


def test_equilibrium_is_at_rest_with_zero_acceleration_and_constant_area():
    params = _arm()
    act = bend_activations(params, 0.05, BendingSettings())
    eq = solve_equilibrium(params, act, _settle(params, act))
    acc = np.asarray(acceleration(params, eq.positions, jnp.zeros_like(eq.positions), jnp.asarray(act)))
    assert np.max(np.abs(acc[1:] * np.asarray(params.node_mass)[1:, :, None])) < 1e-9
    area = np.asarray(geometry.segment_areas(eq.positions))
    np.testing.assert_allclose(area, np.asarray(params.rest_area), rtol=1e-10)
    # a steady state: simulated from it at rest, it stays at rest (MODEL.md 9.2: speeds < 1e-6 m/s)
    tr = simulate(params, ArmState(eq.positions, jnp.zeros_like(eq.positions)), act,
                  np.linspace(0, 0.05, 6), progress=False)
    assert np.max(np.abs(np.asarray(tr.velocities))) < 1e-9
    assert np.max(np.abs(np.asarray(tr.positions) - np.asarray(eq.positions))) < 1e-10
    # linearly stable: no growing mode (the sway is damped by the active force-velocity term)
    assert linear_stability(params, eq.positions, act) < 0


def test_without_gravity_uniform_activation_is_straight_and_bends_are_mirror_images():
    params = _arm(gravity=0.0)
    st = BendingSettings()
    act0 = bend_activations(params, 0.0, st)
    eq0 = solve_equilibrium(params, act0, _settle(params, act0))
    assert abs(float(bend_angle_deg(eq0.positions))) < 1e-9
    angles = []
    for s in (0.04, -0.04):
        act = bend_activations(params, s, st)
        angles.append(float(bend_angle_deg(solve_equilibrium(params, act, eq0.positions).positions)))
    assert angles[0] > 1.0
    assert angles[1] == pytest.approx(-angles[0], rel=1e-9)


def test_newton_failure_is_reported():
    params = _arm()
    act = bend_activations(params, 0.0, BendingSettings())
    with pytest.raises(EquilibriumError, match="residual force"):
        solve_equilibrium(params, act, straight_state(params).positions, max_iter=2)


def test_settings_reject_bad_values():
    with pytest.raises(ConfigError, match=r"study\.bending\.bend_angles_deg"):
        BendingSettings(bend_angles_deg=(10.0, 0.0))
    with pytest.raises(ConfigError, match=r"study\.bending\.transverse = 1\.5"):
        BendingSettings(transverse=1.5)


def test_sweep_hits_targets_and_mirror_symmetry_of_stiffness_without_gravity():
    params = _arm(gravity=0.0)
    st = BendingSettings(bend_angles_deg=(-20.0, 0.0, 20.0), settle_s=0.3, simulate_approach=False,
                         verify_s=0.02)
    ds = run_bending(params, straight_state(params), st, progress=False)
    np.testing.assert_allclose(ds["bend_angle"].values, [-20.0, 0.0, 20.0], atol=1e-3)
    assert np.all(ds["verify_max_speed"].values < 1e-6)
    k = ds["tangential_stiffness"].values
    # the mirror image of a bend has the same stiffness (dorsal and ventral swap)
    np.testing.assert_allclose(k[0], k[2], rtol=1e-6)
    np.testing.assert_allclose(ds["delta_orientation"].values[0], -ds["delta_orientation"].values[2],
                               atol=1e-6)


TINY = """
[arm]
shape = "square"
n_segments = 4
length_m = 0.048
[initial]
posture = "straight"
[simulation]
duration_s = 0.3
output_dt_s = 0.1
"""


def test_bending_study_end_to_end_and_reuse(tmp_path):
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(TINY)
    settings = {"study.bending.bend_angles_deg": [-10.0, 0.0, 10.0], "study.bending.settle_s": 0.3,
                "study.bending.settle_output_dt_s": 0.1, "study.bending.verify_s": 0.02,
                "study.bending.alternatives": False}
    out = tmp_path / "bend"
    study = get_study("bending")
    res = run_study(study, out, config=cfg, overrides=settings, progress=False)
    assert not res.reused
    for name in ("bending.nc", "bending_summary.json", "fig4_bent_arms.png", "fig5_axes_vs_bend.png",
                 "fig6_size_shape_orientation_vs_bend.png"):
        assert (out / name).stat().st_size > 0, name
    ds = xr.open_dataset(out / "bending.nc", engine="h5netcdf")
    assert ds.sizes["bend_angle"] == 3 and ds.sizes["site"] == 4
    assert ds["bend_angle"].attrs["units"] == "degree"
    for var in ("K", "size", "shape", "delta_orientation", "tangential_stiffness", "size_alt",
                "approach_bend_angle", "verify_max_speed"):
        assert np.all(np.isfinite(ds[var].values)), var
    ds.close()
    summary = json.loads((out / "bending_summary.json").read_text())
    assert len(summary["comparisons"]) >= 5
    again = run_study(study, out, config=cfg, overrides=settings, progress=False)
    assert again.reused
