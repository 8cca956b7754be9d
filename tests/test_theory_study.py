"""Segment springs from the muscle law, the analytic models against a simulated segment, the theory study.

The formulas themselves (eq. 3 against jax.grad of the static force, eq. 3
at equilibrium = eq. 4, eqs. 6 and 9, eq. 7) are tested against their
derivations in tests/test_theory_single_segment.py; here they meet the
arm model.
"""

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import xarray as xr
from scipy.optimize import brentq

from octoarm.cli import main
from octoarm.experiments.common import reuse_or_compute, run_study
from octoarm.experiments.registry import get_study
from octoarm.experiments.theory import MODELS
from octoarm.io.config import build_params, parse_config
from octoarm.model.forces import force_breakdown
from octoarm.model.layout import DORSAL, VENTRAL, n_muscles
from octoarm.model.muscle import LinearMuscleLaw
from octoarm.model.params import StaticPressureLoad, square_arm, tapered_arm
from octoarm.model.posture import ArmState
from octoarm.stiffness.interface import OctopusArmModel, ProbeableModel
from octoarm.stiffness.probe import ProbeSettings, measure_stiffness, stiffness_field
from octoarm.theory import segment_springs as sp
from octoarm.theory import single_segment as ss

# Central difference with a step of 1e-6 of the length on a smooth curve: truncation ~1e-12,
# round-off ~eps / 1e-6 ~ 1e-10 relative; 1e-7 leaves margin.
FD_RTOL = 1e-7
# Sums and means of float64 numbers, no iteration: a few eps; 1e-12 leaves margin.
IDENTITY_RTOL = 1e-12
# Bisection to float64 resolution plus a Newton step (as in test_theory_single_segment).
ROOT_RTOL = 1e-10
# The probe's own one-sigma error of t^T K t, from the fit's K_std (octoarm.stiffness.fit);
# the simulated stiffness must match the formula within this many sigmas.
N_SIGMA = 3.0
# Equilibrium of the simulated segment found by brentq to 1e-16 m on its static force.
EQ_XTOL_M = 1e-16

SEGMENT_M = 0.01  # a 10 mm square segment (MODEL.md 13, item 4)


def _probe_sigma_tangential(K_std, t):
    """One-sigma error (N/m) of t^T K t from independent entry errors K_std (fit covariance)."""
    t = np.asarray(t)
    return float(np.sqrt(np.sum((np.outer(t, t) * np.asarray(K_std)) ** 2)))


# --------------------------------------------------------------------------- spring constants


def _perturbed_tapered():
    params = tapered_arm(3, 0.036, 0.012, 0.008)
    rest = np.asarray(params.rest_positions)
    # stretch along the arm, squeeze across it, and shear the dorsal side: every muscle off lambda = 0.8
    pos = rest * np.array([1.07, 0.95])
    pos[:, DORSAL, 0] += np.array([0.0, 0.4e-3, -0.3e-3, 0.2e-3])
    act = np.linspace(0.15, 1.0, n_muscles(3))
    return params, jnp.asarray(pos), jnp.asarray(act)


def test_muscle_slopes_equal_finite_differences_of_the_muscle_law():
    params, pos, act = _perturbed_tapered()
    ms = sp.muscle_springs(params, pos, act)
    lam = np.asarray(ms.length / params.muscle_optimal_length)
    assert np.all((lam > 0.45) & (lam < 1.55)) and np.ptp(lam) > 0.1  # smooth part of the curves
    law = params.muscle_law

    def tension(length):
        static, _ = law.tension(length, jnp.zeros_like(length), act, params.muscle_area,
                                params.muscle_optimal_length, params.muscle_rest_length)
        return np.asarray(static)

    h = 1e-6 * np.asarray(ms.length)
    fd = (tension(ms.length + h) - tension(ms.length - h)) / (2 * h)
    np.testing.assert_allclose(ms.stiffness, fd, rtol=FD_RTOL)
    np.testing.assert_allclose(ms.tension, tension(ms.length), rtol=IDENTITY_RTOL)

    # The linear law of MODEL.md 4.6: slope (A / l_r)(T_p + a T_a), intercept l_0 = fraction l_r.
    linear = LinearMuscleLaw()
    lin_params = tapered_arm(3, 0.036, 0.012, 0.008, muscle_law=linear)
    sym = jnp.asarray(np.asarray(lin_params.rest_positions) * np.array([1.07, 0.95]))  # V = D
    lin = sp.muscle_springs(lin_params, sym, act)
    expected = (lin_params.muscle_area / lin_params.muscle_rest_length) * (
        linear.passive_modulus + act * linear.active_modulus)
    np.testing.assert_allclose(lin.stiffness, expected, rtol=IDENTITY_RTOL)
    springs = sp.segment_springs(lin_params, sym, act, rest_length=sp.RestLengthChoice.TANGENT)
    l_r = np.asarray(lin_params.muscle_rest_length)
    np.testing.assert_allclose(  # both longitudinal muscles of a segment share l_r
        springs.l_x0, float(linear.zero_force_fraction) * l_r[:3], rtol=1e-9)


def test_segment_springs_combine_the_muscles_of_each_segment():
    params, pos, act = _perturbed_tapered()
    ms = sp.muscle_springs(params, pos, act)
    k, T, L = (np.asarray(v) for v in (ms.stiffness, ms.tension, ms.length))
    springs = sp.segment_springs(params, pos, act)
    n = 3
    np.testing.assert_allclose(springs.k_x, (k[:n] + k[n:2 * n]) / 2, rtol=IDENTITY_RTOL)
    np.testing.assert_allclose(springs.l_x, (L[:n] + L[n:2 * n]) / 2, rtol=IDENTITY_RTOL)
    # equal segments: boundary muscles 0 and 3 serve one segment, 1 and 2 are split in half
    kt, tt = k[2 * n:], T[2 * n:]
    share_prox, share_dist = np.array([1.0, 0.5, 0.5]), np.array([0.5, 0.5, 1.0])
    np.testing.assert_allclose(springs.k_y, (share_prox * kt[:-1] + share_dist * kt[1:]) / 2,
                               rtol=IDENTITY_RTOL)
    whole = sp.segment_springs(params, pos, act, transverse_share=sp.TransverseShare.WHOLE)
    np.testing.assert_allclose(whole.k_y, (kt[:-1] + kt[1:]) / 2, rtol=IDENTITY_RTOL)
    # tangent rest lengths: each linear spring carries the muscles' actual mean force
    np.testing.assert_allclose(springs.k_x * (springs.l_x - springs.l_x0), (T[:n] + T[n:2 * n]) / 2,
                               rtol=1e-10)
    np.testing.assert_allclose(springs.k_y * (springs.l_y - springs.l_y0),
                               (share_prox * tt[:-1] + share_dist * tt[1:]) / 2, rtol=1e-10)
    np.testing.assert_allclose(springs.l_x * springs.l_y, params.rest_area, rtol=IDENTITY_RTOL)


def test_placeholder_tangent_passes_through_zero_at_the_rest_point():
    # f_a = 1 - ((lambda - 1)/0.6)^2 at lambda = 0.8: f_a / f_a' = 0.8 = lambda, so the tangent
    # meets zero force at zero length: zero and tangent rest lengths coincide at rest.
    params = square_arm(4, 0.04)
    act = jnp.full(n_muscles(4), 0.6)
    springs = sp.segment_springs(params, params.rest_positions, act)
    assert np.max(np.abs(springs.l_x0)) < 1e-12 * SEGMENT_M
    assert np.max(np.abs(springs.l_y0)) < 1e-12 * SEGMENT_M
    np.testing.assert_allclose(
        sp.segment_stiffness(springs, sp.TheoryModel.REST_LENGTH_EQUILIBRIUM),
        sp.segment_stiffness(springs, sp.TheoryModel.ZERO_REST_EQUILIBRIUM), rtol=ROOT_RTOL)
    rest = sp.segment_springs(params, params.rest_positions, act, rest_length=sp.RestLengthChoice.REST)
    np.testing.assert_allclose(rest.l_x0, SEGMENT_M, rtol=IDENTITY_RTOL)  # l_r of the square


def test_equilibrium_length_for_any_rest_lengths():
    A = 1.0e-4
    for k_x, k_y, l_x0, l_y0 in [(10.0, 10.0, 0.008, 0.009), (5.0, 40.0, 0.0, 0.012),
                                 (25.0, 60.0, 0.006, 0.006)]:
        np.testing.assert_allclose(sp.equilibrium_length(A, k_x, k_y, l_x0, l_y0),
                                   ss.equilibrium_length_rest_length(A, k_x, k_y, l_x0, l_y0),
                                   rtol=ROOT_RTOL)
    # negative tangent intercepts (a muscle far up its curve): outside the bracket of
    # single_segment's solver, still a stable root here
    for l_x0, l_y0 in [(0.002, -0.006), (-0.004, -0.02)]:
        l_eq = float(sp.equilibrium_length(A, 30.0, 20.0, l_x0, l_y0))
        assert abs(float(ss.static_force_rest_length(l_eq, A, 30.0, 20.0, l_x0, l_y0))) < (
            ROOT_RTOL * 30.0 * l_eq)
        assert float(ss.k_xx_rest_length_exact(l_eq, A, 30.0, 20.0, l_x0, l_y0)) > 0
    assert math.isnan(float(sp.equilibrium_length(A, 0.0, 20.0, 0.0, 0.0)))


# --------------------------------------------------------------------------- against simulation


class MirrorLoadedSegment(ProbeableModel):
    """A free single segment pushed symmetrically: the rectangle of Held et al. Appendix A.

    The paper's segment has no fixed point: all forces are internal and, by
    symmetry, its centre stays put while the two two-node mass groups move
    apart (V-A, Fig. 7). A free arm pushed on one group alone would mostly
    translate. Here the distal group (the probe site, boundary 1) gets the
    probe force and the proximal group its mirror image in the segment's
    transverse axis, so the motion is the paper's: ``l_x`` changes by twice
    the site's displacement, the segment stays a rectangle. The site's
    static force is the mean of its two nodes' (the octopus model's own
    definition), half the group's F of eq. 9: the probed stiffness is
    ``(F/2) / (dl_x/2) = k_xx`` of eqs. 3, 4, 6.
    """

    arm: OctopusArmModel

    @property
    def n_sites(self):
        return 1

    def site_point(self, state, site):
        return self.arm.site_point(state, 0)

    def site_tangent(self, state, site):
        return self.arm.site_tangent(state, 0)

    def zero_load(self):
        return self.arm.zero_load()

    def point_load(self, site, force):
        f = jnp.asarray(force)
        mirrored = f * jnp.asarray([-1.0, 1.0])
        load = self.zero_load().at[1].set(jnp.stack([f, f]))
        return load.at[0].set(jnp.stack([mirrored, mirrored]))

    def static_site_force(self, state, activation, load, site):
        return self.arm.static_site_force(state, activation, load, 0)

    def static_site_force_variants(self, state, activation, load, site):
        return self.arm.static_site_force_variants(state, activation, load, 0)

    def run(self, state, activation, load, duration_s):
        return self.arm.run(state, activation, load, duration_s)

    def run_batch(self, state, activation, loads, duration_s):
        return self.arm.run_batch(state, activation, loads, duration_s)


def _free_segment():
    return square_arm(1, SEGMENT_M, clamp_base=False, gravity=0.0, c_tan=0.0, c_per=0.0,
                      static_pressure_load=StaticPressureLoad.CONFIGURATION_ONLY)


def _rectangle(params, l_x):
    """The rectangle of area A and length l_x centred on the origin, (2, 2, 2) m."""
    l_y = float(params.rest_area[0]) / l_x
    pos = np.zeros((2, 2, 2))
    for b, x in ((0, -l_x / 2), (1, l_x / 2)):
        pos[b, VENTRAL] = (x, -l_y / 2)
        pos[b, DORSAL] = (x, l_y / 2)
    return jnp.asarray(pos)


def _static_equilibrium(params, act):
    """The symmetric rectangle where the model's own static force vanishes (brentq on l_x)."""

    def group_force_x(l_x):
        fb = force_breakdown(params, _rectangle(params, l_x), jnp.zeros((2, 2, 2)), act)
        return float(jnp.sum(fb.static()[1, :, 0]))

    l_x = brentq(group_force_x, 0.5 * SEGMENT_M, 2.0 * SEGMENT_M, xtol=EQ_XTOL_M)
    return _rectangle(params, l_x)


def test_simulated_single_segment_matches_the_appendix_formulas():
    """A free segment at static equilibrium, probed: t^T K t equals eq. 6 (and eq. 4 at the square).

    Case A: longitudinal muscles at a = 1, transverse at 0.5: the equilibrium is a
    rectangle with every muscle off lambda = 0.8, non-zero tangent rest lengths, eq. 9's
    root at the actual length; eq. 6 must match, the zero-rest-length models must not.
    Case B: every muscle at 0.7: the rest square is the equilibrium, lambda = 0.8, the
    tangent rest lengths vanish and eqs. 3, 4 and 6 all give 8 k_x k_y / (k_x + k_y).
    Both cases run as one batch (one compilation).
    """
    params = _free_segment()
    acts = [jnp.asarray([1.0, 1.0, 0.5, 0.5]), jnp.full(4, 0.7)]
    positions = [_static_equilibrium(params, acts[0]), params.rest_positions]
    for pos, act in zip(positions, acts):  # both are static equilibria of the model itself
        fb = force_breakdown(params, pos, jnp.zeros_like(pos), act)
        assert float(jnp.max(jnp.abs(fb.static()))) < 1e-12

    model = MirrorLoadedSegment(OctopusArmModel(params))
    states = ArmState(jnp.stack(positions), jnp.zeros((2, 2, 2, 2)))
    field = measure_stiffness(model, states, jnp.stack(acts), np.array([0]),
                              ProbeSettings(force_n=1e-3), progress=False)
    with_external = stiffness_field(field.probes, variant=1)  # the other static-pressure definition

    for case, (pos, act) in enumerate(zip(positions, acts)):
        springs = sp.segment_springs(params, pos, act)
        assert bool(springs.defined[0])
        k = {m: float(sp.segment_stiffness(springs, m)[0]) for m in sp.TheoryModel}
        probed = float(field.ellipse.tangential_stiffness[case, 0])
        tangent = np.asarray(field.probes.tangent[case, 0])
        sigma = _probe_sigma_tangential(field.fit.K_std[case, 0], tangent)
        assert sigma < 1e-4 * probed  # a clean fit: one degree of freedom, linear response
        for m in (sp.TheoryModel.REST_LENGTH_ACTUAL, sp.TheoryModel.REST_LENGTH_EQUILIBRIUM,
                  sp.TheoryModel.REST_LENGTH_EXACT):
            assert abs(probed - k[m]) <= N_SIGMA * sigma, (case, m, probed, k[m], sigma)
        # the probe's K is the formula's along the arm and nothing across it
        K = np.asarray(field.K[case, 0])
        assert abs(K[0, 1]) + abs(K[1, 0]) + abs(K[1, 1]) < 1e-6 * probed
        # the pressure's response to the probe force is no part of eqs. 3-9
        assert float(with_external.ellipse.tangential_stiffness[case, 0]) > 10 * probed
        # eq. 9's root is the simulated equilibrium (the linear springs carry the muscles' forces)
        l_eq = float(sp.equilibrium_length(springs.area, springs.k_x, springs.k_y,
                                           springs.l_x0, springs.l_y0)[0])
        np.testing.assert_allclose(l_eq, float(springs.l_x[0]), rtol=ROOT_RTOL)
        zero = (sp.TheoryModel.ZERO_REST_EQUILIBRIUM, sp.TheoryModel.ZERO_REST_ACTUAL)
        if case == 0:
            assert min(abs(probed - k[m]) for m in zero) > 100 * N_SIGMA * sigma
        else:
            kx, ky = float(springs.k_x[0]), float(springs.k_y[0])
            for m in zero:
                assert abs(probed - k[m]) <= N_SIGMA * sigma
            assert abs(probed - 8 * kx * ky / (kx + ky)) <= N_SIGMA * sigma


def test_clamped_segment_is_stiffer_than_the_free_rectangle():
    """Fig. 8 ("left end held fixed") against the model's fully clamped base (MODEL.md 7).

    Square segment, side w, every muscle at the same activation, so at the rest square
    every muscle has slope k and its tangent passes through the origin (T = k l). With
    the base nodes fixed, a symmetric stretch l of the tip keeps the area with a tip width
    h = 2A/l - w (the base width cannot follow), and the group force on the tip is
    F = -2kl + 4k l b h / (b^2 + l^2), b = A/l (static pressure with only the tip nodes
    free). dF/dl = -6k at the square: 1.5 times eq. 4's 4k for the free rectangle, whose
    two widths both follow. (A probe of this segment in node-mean units: 3k.)
    """
    params = square_arm(1, SEGMENT_M, gravity=0.0,
                        static_pressure_load=StaticPressureLoad.CONFIGURATION_ONLY)
    act = jnp.full(4, 0.7)
    A, w = float(params.rest_area[0]), SEGMENT_M

    def tip_group_force_x(l):
        h = 2 * A / l - w
        pos = params.rest_positions
        pos = pos.at[1, VENTRAL].set(jnp.stack([l, -h / 2])).at[1, DORSAL].set(jnp.stack([l, h / 2]))
        fb = force_breakdown(params, pos, jnp.zeros_like(pos), act)
        return jnp.sum(fb.static()[1, :, 0])

    stiffness = -float(jax.jit(jax.grad(tip_group_force_x))(jnp.asarray(SEGMENT_M)))
    springs = sp.segment_springs(params, params.rest_positions, act)
    k = float(springs.k_x[0])
    np.testing.assert_allclose(float(springs.k_y[0]), k, rtol=IDENTITY_RTOL)
    np.testing.assert_allclose(stiffness, 6 * k, rtol=1e-9)
    eq4 = float(sp.segment_stiffness(springs, sp.TheoryModel.ZERO_REST_EQUILIBRIUM)[0])
    np.testing.assert_allclose(stiffness / eq4, 1.5, rtol=1e-9)


# --------------------------------------------------------------------------- along the arm


def test_site_stiffness_chain_rules_and_undefined_segments():
    k = jnp.asarray([2.0, 4.0, 4.0])
    np.testing.assert_allclose(
        sp.site_stiffness(k, sp.ChainRule.SERIES_PARALLEL, sp.SiteForce.GROUP_SUM),
        [2.0 + 4.0, 1 / (1 / 2 + 1 / 4) + 4.0, 2.0], rtol=IDENTITY_RTOL)
    np.testing.assert_allclose(
        sp.site_stiffness(k, sp.ChainRule.SERIES_PROXIMAL, sp.SiteForce.NODE_MEAN),
        0.5 * np.array([2.0, 1 / (1 / 2 + 1 / 4), 1 / (1 / 2 + 1 / 4 + 1 / 4)]), rtol=IDENTITY_RTOL)

    # a relaxed muscle below l_m has no elastic slope (f_p = 0 there): its segment is undefined
    params = square_arm(3, 0.03)
    act = np.full(n_muscles(3), 0.8)
    act[2] = 0.0  # ventral longitudinal muscle of the last segment
    springs = sp.segment_springs(params, params.rest_positions, jnp.asarray(act))
    np.testing.assert_array_equal(np.asarray(springs.defined), [True, True, True])  # dorsal still pulls
    act[5] = 0.0  # and the dorsal one
    springs = sp.segment_springs(params, params.rest_positions, jnp.asarray(act))
    np.testing.assert_array_equal(np.asarray(springs.defined), [True, True, False])
    for model in sp.TheoryModel:
        seg = np.asarray(sp.segment_stiffness(springs, model))
        assert np.all(np.isfinite(seg[:2])) and np.isnan(seg[2])
        site = np.asarray(sp.site_stiffness(jnp.asarray(seg)))
        np.testing.assert_array_equal(np.isfinite(site), [True, False, False])  # eq. 7 uses k[2]
        mape, covered = sp.mean_absolute_percent_error(site, 1.25 * np.nan_to_num(site, nan=1.0))
        np.testing.assert_array_equal(covered, [True, False, False])
        np.testing.assert_allclose(mape, 20.0, rtol=IDENTITY_RTOL)

    with pytest.raises(ValueError, match="no site"):
        sp.mean_absolute_percent_error([np.nan, 1.0], [1.0, -1.0])
    with pytest.raises(ValueError, match="shape"):
        sp.mean_absolute_percent_error([1.0, 2.0], [1.0])
    with pytest.raises(ValueError, match="bogus"):
        sp.segment_stiffness(springs, "bogus")
    with pytest.raises(ValueError, match="bogus"):
        sp.segment_springs(params, params.rest_positions, jnp.asarray(act), rest_length="bogus")


# --------------------------------------------------------------------------- the study


TINY_CONFIG = {
    "arm": {"shape": "tapered", "n_segments": 3, "length_m": 0.036, "width_base_m": 0.012,
            "width_tip_m": 0.008},
    "activation": {"kind": "wave", "travel_time_s": 0.2},
    "simulation": {"duration_s": 0.3, "output_dt_s": 0.1},
}
def _synthetic_reaching(path):
    """A reaching-shaped dataset for the tiny arm, without the cost of simulating and probing it.

    Last time: the rest arm stretched 3 % along its axis, every muscle at 0.9, and
    made-up positive "probed" stiffnesses (N/m) under both static-pressure definitions.
    """
    cfg = parse_config(TINY_CONFIG)
    params = build_params(cfg)
    pos = np.asarray(params.rest_positions) * np.array([1.03, 1.0 / 1.03])
    act = np.full(n_muscles(3), 0.9)
    times = np.array([0.0, 0.3])
    sim = np.array([[1.0, 1.0, 1.0], [900.0, 400.0, 150.0]])
    ds = xr.Dataset(
        {
            "positions": (("time", "boundary", "side", "component"),
                          np.stack([np.asarray(params.rest_positions), pos]), {"units": "m"}),
            "velocities": (("time", "boundary", "side", "component"),
                           np.zeros((2, *np.shape(pos))), {"units": "m/s"}),
            "activations": (("time", "muscle"), np.stack([np.zeros_like(act), act]), {"units": "1"}),
            "tangential_stiffness": (("time", "site"), 10 * sim, {"units": "N/m"}),
            "tangential_stiffness_alt": (("time", "site"), sim, {"units": "N/m"}),
        },
        coords={"time": times, "site": np.arange(3)},
        attrs={"static_pressure_load": "with_external",
               "static_pressure_load_alt": "configuration_only"},
    )
    # written as the reaching study writes it (its configuration and the code version)
    reuse_or_compute(path, cfg.to_dict(), lambda: ds)
    return path, params, pos, act, sim[-1]


def test_run_theory_study_end_to_end(tmp_path, capsys):
    reaching, params, pos, act, sim = _synthetic_reaching(tmp_path / "reaching_tiny.nc")
    out = tmp_path / "theory"
    result = run_study(get_study("theory"), out, reaching_dataset=reaching, progress=False)
    assert not result.reused
    for name in ("theory.nc", "fig11_theory_vs_simulation.png", "fig12_model_errors.png",
                 "theory_summary.json"):
        assert (out / name).stat().st_size > 0, name
    ds = xr.open_dataset(out / "theory.nc", engine="h5netcdf")
    assert ds.sizes["site"] == 3 and ds.sizes["model"] == len(MODELS)
    for name in ("predicted_tangential_stiffness", "simulated_tangential_stiffness", "k_x", "k_y",
                 "mape", "mape_other", "alternative_mape"):
        assert np.all(np.isfinite(ds[name].values)), name
        assert "units" in ds[name].attrs, name
    assert np.all(ds["prediction_defined"].values == 1) and np.all(ds["mape_sites"].values == 3)
    assert np.all(ds["k_x"].values > 0) and np.all(ds["k_y"].values > 0)
    # the configuration-only stiffness is the primary comparison, the other one is kept beside it
    np.testing.assert_array_equal(ds["simulated_tangential_stiffness"].values, sim)
    np.testing.assert_array_equal(ds["simulated_tangential_stiffness_other"].values, 10 * sim)
    pred = ds["predicted_tangential_stiffness"].values
    np.testing.assert_allclose(ds["mape"].values, np.mean(100 * np.abs(pred - sim) / sim, axis=1),
                               rtol=IDENTITY_RTOL)
    np.testing.assert_allclose(ds["mape_other"].values,
                               np.mean(100 * np.abs(pred - 10 * sim) / (10 * sim), axis=1),
                               rtol=IDENTITY_RTOL)
    # eq. 7 with the node-mean factor on the stored segment k_xx, and the springs of the arm
    k_seg = ds["segment_stiffness"].values
    np.testing.assert_allclose(pred[:, 0], 0.5 * (k_seg[:, 0] + k_seg[:, 1]), rtol=IDENTITY_RTOL)
    np.testing.assert_allclose(pred[:, 2], 0.5 / (1 / k_seg[:, 1] + 1 / k_seg[:, 2]),
                               rtol=IDENTITY_RTOL)
    springs = sp.segment_springs(params, jnp.asarray(pos), jnp.asarray(act))
    np.testing.assert_allclose(ds["k_x"].values, springs.k_x, rtol=IDENTITY_RTOL)
    np.testing.assert_allclose(ds["k_y"].values, springs.k_y, rtol=IDENTITY_RTOL)
    assert ds.attrs["time_s"] == 0.3
    ds.close()
    summary = json.loads((out / "theory_summary.json").read_text())
    assert summary["n_sites"] == 3 and len(summary["comparisons"]) == 7
    assert summary["primary_static_pressure_load"] == "configuration_only"
    # the same reaching data again: theory.nc is reused, through the command line too
    mtime = (out / "theory.nc").stat().st_mtime_ns
    assert run_study(get_study("theory"), out, reaching_dataset=reaching, progress=False).reused
    assert main(["theory", "-o", str(out), "--reaching-dataset", str(reaching), "--no-progress"]) == 0
    assert "reused" in capsys.readouterr().out
    assert (out / "theory.nc").stat().st_mtime_ns == mtime
    # a missing reaching file is one clear error line
    assert main(["theory", "-o", str(out), "--reaching-dataset", str(tmp_path / "none.nc"),
                 "--no-progress"]) == 2
    assert "none.nc" in capsys.readouterr().err
