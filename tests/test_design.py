"""Design of activations for a target impedance (issue 17): the round trip, the bases."""

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

from octoarm.model.equilibrium import solve_equilibrium
from octoarm.model.params import tapered_arm
from octoarm.model.posture import ArmState, straight_state
from octoarm.stiffness.design import (
    DesignProblem,
    Parameterisation,
    SiteTarget,
    activation_basis,
    design_activations,
)
from octoarm.stiffness.impedance import point_impedance
from octoarm.stiffness.interface import OctopusArmModel

N = 2
# Gauss-Newton on a zero-residual problem converges quadratically; the activations are
# recovered to the optimiser's tolerance (1e-12 on the step) times the conditioning of
# dK/dtheta (~1e3 here): 1e-6 is the figure with a margin
ROUND_TRIP_ATOL = 1e-6


def test_bases_are_convex_weights():
    for kind in Parameterisation:
        b = activation_basis(5, kind, knots=3)
        assert b.matrix.shape[0] == 16 and b.matrix.shape[1] == len(b.names)
        assert np.all(b.matrix >= 0)
        np.testing.assert_allclose(b.matrix.sum(axis=1), 1.0, atol=1e-15)
    with pytest.raises(ValueError, match="knots"):
        activation_basis(5, Parameterisation.PROFILE, knots=1)


def test_round_trip_recovers_known_activations():
    """theta* -> equilibrium -> exact 3x3 K at both sites (point_impedance) -> design from
    theta = 0.5 recovers theta* (per segment and group: 6 unknowns, 12 target entries)."""
    params = tapered_arm(N, length_m=0.024, width_base_m=0.012, width_tip_m=0.009)
    basis = activation_basis(N, Parameterisation.SEGMENT_GROUP)
    theta_true = np.array([0.75, 0.4, 0.35, 0.6, 0.55, 0.8])
    act = jnp.asarray(basis.matrix @ theta_true)
    start = straight_state(params).positions
    eq = solve_equilibrium(params, act, start)
    state = ArmState(eq.positions[None], jnp.zeros_like(eq.positions)[None])
    k_true = np.asarray(point_impedance(OctopusArmModel(params), state, act[None], [0, 1]).K[0])
    problem = DesignProblem(params, np.asarray(start),
                            (SiteTarget(0, K=k_true[0]), SiteTarget(1, K=k_true[1])), basis)
    result = design_activations(problem)
    np.testing.assert_allclose(result.theta, theta_true, atol=ROUND_TRIP_ATOL)
    assert max(e["K"] for e in result.errors.values()) < 1e-9, result.errors
    np.testing.assert_allclose(result.positions, np.asarray(eq.positions), atol=1e-9)


def test_bad_targets_are_named():
    params = tapered_arm(N, length_m=0.024, width_base_m=0.012, width_tip_m=0.009)
    basis = activation_basis(N, Parameterisation.SEGMENT_GROUP)
    with pytest.raises(ValueError, match="site 5"):
        DesignProblem(params, np.asarray(params.rest_positions), (SiteTarget(5, K_rotational=1.0),),
                      basis)
    with pytest.raises(ValueError, match="K_translational"):
        SiteTarget(0, K_translational=np.eye(3))


# ---- octoarm design ------------------------------------------------------------------------

TINY_DESIGN = """
[arm]
shape = "tapered"
n_segments = 2
length_m = 0.024
width_base_m = 0.012
width_tip_m = 0.009

[design]
parameterisation = "segment_group"
effort_weight = 1e-4
tolerance = 0.05
max_evaluations = 40

[[design.target]]
site = 0
K_translational = [[1500.0, 0.0], [0.0, 100.0]]

[[design.target]]
site = 1
K_rotational = 0.018

[check]
force_n = 1e-4
interval_s = 2.0
"""


def test_design_command_writes_result_and_summary(tmp_path):
    """The achieved K of the summary is the design's; the independent 16-direction probe from
    the held posture agrees with its translational part (relaxed: 2 s from equilibrium, a
    1e-4 N push: O(F) nonlinearity ~1e-4), except where a muscle sits at the kink of its
    force-length law (lambda = 1, passive onset): there the stiffness is one-sided and the
    probe measures the mean of both sides (measured: 3 % at the tip, with the transverse
    muscle of boundary 1 at lambda = 1.000000), which the summary reports."""
    import json

    import xarray as xr

    from octoarm.cli import EXIT_OK, main

    target = tmp_path / "target.toml"
    target.write_text(TINY_DESIGN)
    assert main(["design", str(target), "-o", str(tmp_path / "out")]) == EXIT_OK
    s = json.loads((tmp_path / "out" / "design_summary.json").read_text())
    assert s["met"] and s["reason_not_met"] is None
    assert s["errors"]["site 0"]["K_translational"] < 0.05
    assert s["errors"]["site 1"]["K_rotational"] < 0.05
    diff = s["probe_check"]["relative_difference"]
    assert diff["site 0"] < 1e-2
    assert diff["site 1"] < 1e-2 or s["muscles_at_passive_onset"], (diff, s)
    with xr.open_dataset(tmp_path / "out" / "design.nc") as ds:
        assert ds["K_achieved_rotational"].attrs["units"] == "N m rad-1"
        assert all("long_name" in ds[v].attrs for v in ds.data_vars)
        np.testing.assert_allclose(ds["K_achieved_rotational"].values[1], 0.018, rtol=0.05)
        assert np.all((ds["activation"].values >= 0) & (ds["activation"].values <= 1))


def test_design_file_errors_name_the_key(tmp_path):
    from octoarm.experiments.design import load_design
    from octoarm.io.config import ConfigError

    for text, key in ((TINY_DESIGN.replace("site = 1", "site = 7"), "design.target\\[1\\].site"),
                      (TINY_DESIGN.replace("knots", "knotz").replace(
                          "tolerance = 0.05", "tolerance = 0.05\nspeed = 1"), "design.speed"),
                      (TINY_DESIGN.replace("K_rotational = 0.018", "K_rotational = -1.0"),
                       "K_rotational")):
        bad = tmp_path / "bad.toml"
        bad.write_text(text)
        with pytest.raises(ConfigError, match=key):
            load_design(bad)


@pytest.mark.parametrize("name", ["design-stiffen.toml", "design-rotational.toml"])
def test_shipped_design_targets_load(name):
    from pathlib import Path

    from octoarm.experiments.design import load_design

    spec = load_design(Path(__file__).parents[1] / "src" / "octoarm" / "configs" / name)
    assert spec["design"]["targets"]


# ---- the claim end to end: the designer's K predicts the arm's response to a step force ------

STEP_FORCE_N = 1e-3  # total force on the tip boundary, N (0.5 mN on each of its two nodes)
STEP_INTERVAL_S = 1.0  # the force held this long from the held posture


def test_step_force_displacement_is_the_designed_compliance_at_two_co_contraction_levels():
    """Issue 17, 3: the arm held at the posture of a slight ventral bias (ventral c + 0.1,
    dorsal and transverse c) at two co-contraction levels c = 0.3 and 0.8; the designer
    (:func:`evaluate_design`: the held equilibrium and its exact K) says K1, K2 at the tip
    site. A step force F (no couple) is applied to the tip boundary and held for T = 1 s in
    simulation (the model's Rodas4 run, 16 steps); the displacement of the site's
    (x, y, theta) must be K^-1 (F, 0).

    Tolerance, derived: the transient left at T is exp(-sigma T) of the step (sigma the
    slowest decay rate of the linearised arm, :func:`linear_stability`, ~12-18 1/s here:
    < 1e-5); the first neglected term of the expansion in the load is the geometric one,
    relative O(dtheta) + O(dx / w) (the boundary turns by dtheta, moves by dx against its
    width w; measured dtheta / 2), so the relative error must stay below
    2 (|dtheta| + |dx| / w) + exp(-sigma T). The higher co-contraction is the stiffer:
    K2 - K1 positive definite in translation, the measured displacement smaller."""
    from octoarm.model.equilibrium import linear_stability
    from octoarm.stiffness.design import evaluate_design
    from octoarm.stiffness.impedance import arm_boundary_nodes, site_coordinates

    params = tapered_arm(N, length_m=0.024, width_base_m=0.012, width_tip_m=0.009)
    basis = activation_basis(N, Parameterisation.SEGMENT_GROUP)
    model = OctopusArmModel(params)
    pair = arm_boundary_nodes(params)[1]
    w = np.array([np.cos(1.0), np.sin(1.0), 0.0]) * STEP_FORCE_N  # (F_x, F_y, M = 0)
    load = np.zeros(params.rest_positions.shape)
    load[2, :, :] = 0.5 * w[:2]  # F/2 on the tip boundary's ventral and dorsal nodes
    ks, moved = [], []
    for c in (0.3, 0.8):
        theta = np.array([c + 0.1, c + 0.1, c, c, c, c])
        problem = DesignProblem(params, np.asarray(straight_state(params).positions),
                                (SiteTarget(0, K=np.eye(3)), SiteTarget(1, K=np.eye(3))), basis)
        _, _, k_sites, pos = evaluate_design(problem, theta)
        act = jnp.asarray(basis.matrix @ theta)
        predicted = np.linalg.solve(k_sites[1], w)
        held = ArmState(jnp.asarray(pos), jnp.zeros_like(jnp.asarray(pos)))
        end = _run(model, held, act, jnp.asarray(load), jnp.asarray(STEP_INTERVAL_S))
        xi0, xi1 = (np.asarray(site_coordinates(jnp.asarray(p).ravel(), pair))
                    for p in (pos, end.positions))
        measured = (xi1 - xi0)[:3]
        sigma = -linear_stability(params, pos, act)
        width = xi0[3]
        tol = (2.0 * (abs(predicted[2]) + np.linalg.norm(predicted[:2]) / width)
               + np.exp(-sigma * STEP_INTERVAL_S))
        # theta (rad) on its own scale; (x, y) together on theirs (m)
        err_theta = abs(measured[2] - predicted[2]) / abs(predicted[2])
        err_xy = np.linalg.norm(measured[:2] - predicted[:2]) / np.linalg.norm(predicted[:2])
        assert sigma > 0 and err_theta < tol and err_xy < tol, (c, measured, predicted, tol)
        ks.append(k_sites[1])
        moved.append(measured)
    kt1, kt2 = (schur_translational_np(k) for k in ks)
    assert np.all(np.linalg.eigvalsh(kt2 - kt1) > 0)
    assert np.linalg.norm(moved[1][:2]) < np.linalg.norm(moved[0][:2])
    assert abs(moved[1][2]) < abs(moved[0][2])


@eqx.filter_jit
def _run(model, state, activation, load, duration_s):
    """``model.run`` compiled once for both levels (its integrator closes over the load)."""
    return model.run(state, activation, load, duration_s)


def schur_translational_np(k):
    return k[:2, :2] - np.outer(k[:2, 2], k[2, :2]) / k[2, 2]
