"""The PyElastica adapter (octoarm.adapters.pyelastica) against Euler-Bernoulli and Timoshenko.

A clamped uniform rod (L/r = 20, E = 1 MPa, G = E/3, PyElastica's shear factor 27/28): the
stiffness at a node of arc x is that of the clamped sub-beam of length x,

    axial EA/x,   transverse  1 / (x_b^3 / (3EI) + x / (alpha G A))     (Timoshenko)

with x_b = x for the continuum. The rod's discretisation clamps element 0's director, so the
inner half of that element does not bend: at a node i elements from the base (x = i dl) the
discrete rod follows the same formula with the bending length x_b = x - dl/2 to second order,
error ~0.3 / i^2, and the continuum formula to first order, error 3 / (2 i) at leading order. Against Euler-Bernoulli 3EI/x^3 the shear
term adds 3EI/(alpha G A x^2) (0.58 % at the tip). The exact-limit path is the
finite-difference relaxed limit (octoarm.stiffness.host.host_relaxed_limit, step 1e-6 m/rad);
a long damped probe through the driver must reach it.
"""

from __future__ import annotations

import importlib.util
import math
import pathlib
import sys

import numpy as np
import pytest

pytest.importorskip("elastica")

from octoarm.adapters.pyelastica import (
    SHEAR_FACTOR,
    ElasticaRod,
    RodSpec,
    cantilever_stiffness,
)
from octoarm.stiffness.host import host_relaxed_limit, measure_host_stiffness
from octoarm.stiffness.probe import ProbeSettings

EXAMPLES = pathlib.Path(__file__).resolve().parents[1] / "examples"

# The rod of the closed-form checks: 1 m, radius 5 cm
LENGTH, RADIUS = 1.0, 0.05
# Finite differences (step 1e-6) of forces ~1e3 N: round-off ~2e-16 * 1e4 / 1e-6 relative to
# EA/x ~ 1e4 N/m; the axial response of the discrete rod is exact (a chain of linear springs)
AXIAL_RTOL = 1e-7
# Second-order agreement with the clamped-half-element formula at a node i elements from the
# base: error i^2 measured 0.28-0.40 at x/L = 1/4, 1/2, 3/4, 1 for n = 8, so 0.5 / i^2
REFINED_ERR_I2 = 0.5
# First-order agreement with the continuum at the tip: error n measured 1.5-1.8 (3/2 at leading
# order), so 2 / n
CONTINUUM_ERR_I = 2.0


def _timoshenko(x_bend, x_shear, spec):
    area, inertia = math.pi * RADIUS**2, math.pi * RADIUS**4 / 4
    e, g = spec.youngs_modulus_pa, spec.shear_modulus
    return 1.0 / (x_bend**3 / (3 * e * inertia) + x_shear / (SHEAR_FACTOR * g * area))


@pytest.fixture(scope="module")
def cantilevers():
    """Relaxed-limit stiffness at the nodes of x/L = 1/4, 1/2, 3/4, 1 for n = 8, 16, 32."""
    out = {}
    for n in (8, 16, 32):
        spec = RodSpec(n, LENGTH, RADIUS)
        rod = ElasticaRod(spec)
        nodes = [n // 4, n // 2, 3 * n // 4, n]
        rel = host_relaxed_limit(rod, [rod.straight_state()], [np.zeros(n)], [k - 1 for k in nodes])
        out[n] = (spec, nodes, np.asarray(rel.stiffness()[0]), rel)
    return out


def test_cantilever_axial_stiffness_is_ea_over_x(cantilevers):
    for n, (spec, nodes, k, rel) in cantilevers.items():
        for i, node in enumerate(nodes):
            _, _, axial = cantilever_stiffness(spec, node)
            assert abs(k[i, 0, 0] / axial - 1) < AXIAL_RTOL, (n, node)
            # straight rod: axial and transverse decouple
            assert abs(k[i, 0, 1]) < 1e-6 * axial and abs(k[i, 1, 0]) < 1e-6 * axial
        assert bool(rel.stable.all()) and float(rel.equilibrium_residual[0]) < 1e-9
        assert float(rel.hessian_antisymmetric_norm[0]) < 1e-9  # elastic forces: conservative


def test_cantilever_transverse_stiffness_converges_to_timoshenko(cantilevers):
    """At every checked node (i elements from the base) the error against the clamped-half-element
    formula is within 0.5 / i^2 and falls as n^-2 at a fixed arc x; against the continuum
    Timoshenko beam it falls as n^-1 and is within 2 / n at the tip (near the base, where i is
    small, it is (1 - 1/(2i))^-3 - 1 to leading order: 137 % at i = 2); Euler-Bernoulli differs
    from Timoshenko by the shear term only."""
    refined, continuum = {}, {}
    for n, (spec, nodes, k, _) in cantilevers.items():
        dl = spec.element_length_m
        refined[n] = np.array([k[i, 1, 1] / _timoshenko(nd * dl - dl / 2, nd * dl, spec) - 1
                               for i, nd in enumerate(nodes)])
        continuum[n] = np.array([k[i, 1, 1] / _timoshenko(nd * dl, nd * dl, spec) - 1
                                 for i, nd in enumerate(nodes)])
        i = np.asarray(nodes)
        assert np.all(np.abs(refined[n]) * i**2 < REFINED_ERR_I2), (n, refined[n] * i**2)
        assert 0 < continuum[n][-1] * n < CONTINUUM_ERR_I, (n, continuum[n])  # the tip, i = n
    # observed orders of convergence between n = 16 and 32 (each node at a fixed arc x)
    for errs, order in ((refined, 2.0), (continuum, 1.0)):
        slopes = np.log2(np.abs(errs[16]) / np.abs(errs[32]))
        assert np.all(np.abs(slopes - order) < 0.35), (order, slopes)
    spec = cantilevers[32][0]
    eb, tim, _ = cantilever_stiffness(spec, 32)
    shear = 3 * spec.youngs_modulus_pa * math.pi * RADIUS**4 / 4 / (
        SHEAR_FACTOR * spec.shear_modulus * math.pi * RADIUS**2 * LENGTH**2)
    np.testing.assert_allclose(eb / tim - 1, shear, rtol=1e-12)
    assert 0.005 < shear < 0.006


def test_long_damped_probe_reaches_the_relaxed_limit():
    """A stubby damped rod (4 elements, 0.3 m, near-critical damping of its first mode
    omega_1 = 31 rad/s): after 0.25 s the transients have decayed to ~1e-4, the probe estimate at
    the tip equals the relaxed limit to that, and the static force balances the push, dF = -F
    (the damping, which PyElastica 1.0 keeps out of internal_forces, does not count)."""
    spec = RodSpec(4, 0.3, RADIUS, damping_per_s=60.0, timestep_s=1e-3)
    rod = ElasticaRod(spec)
    state, act = rod.straight_state(), np.zeros(4)
    rel = host_relaxed_limit(rod, [state], [act], [3])
    field = measure_host_stiffness(rod, [state], [act], [3], ProbeSettings(0.01, 0.25))
    k, k_rel = np.asarray(field.K[0, 0]), np.asarray(rel.stiffness()[0, 0])
    assert np.abs(k - k_rel).max() < 5e-4 * np.abs(k_rel).max(), (k, k_rel)  # measured 8e-5
    forces = np.asarray(field.probes.forces)
    assert np.abs(np.asarray(field.probes.dF_static[0, 0]) + forces).max() < 1e-3 * 0.01


def test_static_force_ignores_velocities_and_activation_scales_stiffness():
    spec = RodSpec(6, 0.3, 0.02, youngs_modulus_pa=1e5, damping_per_s=5.0, active_stiffening=3.0,
                   curl_per_m=4.0)
    rod = ElasticaRod(spec)
    a = np.linspace(0.0, 1.0, 6)
    state = rod.curled_state(a)
    f_eq = np.array([rod.static_site_force(state, a, s) for s in range(6)])
    np.testing.assert_allclose(f_eq, 0.0, atol=1e-12)  # the curled state is an equilibrium
    rng = np.random.default_rng(0)
    moving = type(state)(state.positions + 1e-4 * rng.standard_normal(state.positions.shape) *
                         np.array([1, 1, 0])[:, None],
                         rng.standard_normal(state.velocities.shape), state.directors,
                         rng.standard_normal(state.omegas.shape))
    still = type(state)(moving.positions, 0 * moving.velocities, moving.directors, 0 * moving.omegas)
    for s in (0, 3, 5):
        np.testing.assert_array_equal(rod.static_site_force(moving, a, s),
                                      rod.static_site_force(still, a, s))
    # uniform activation 1 scales every stiffness by 1 + active_stiffening (a straight rod with
    # no curl, where the rest shape does not change)
    plain = ElasticaRod(RodSpec(6, 0.3, 0.02, youngs_modulus_pa=1e5, active_stiffening=3.0))
    straight = plain.straight_state()
    k0 = np.asarray(host_relaxed_limit(plain, [straight], [np.zeros(6)], [2, 5]).K)
    k1 = np.asarray(host_relaxed_limit(plain, [straight], [np.ones(6)], [2, 5]).K)
    np.testing.assert_allclose(k1, 4.0 * k0, rtol=1e-8, atol=1e-8 * np.abs(k0).max())
    with pytest.raises(ValueError, match=r"rod activation must have shape \(6,\)"):
        rod.static_site_force(state, np.zeros(5), 0)
    with pytest.raises(ValueError, match="RodSpec.n_elements must be an integer >= 3"):
        RodSpec(2, 0.3, 0.02)


def test_reach_example_builds_the_study_dataset(tmp_path):
    """The reach of examples/elastica_reach.py, shortened: two probe times, three sites; the
    dataset has the study's variables and the figures draw from it. Behind the activation front
    the rod is stiffer: at the base site the transverse (minor) stiffness grows as the wave
    passes, by about the activated material's factor of ten (the site's stiffness is set by the
    rod on both sides of it, so a bound of 4 is asserted)."""
    spec_ = importlib.util.spec_from_file_location("elastica_reach", EXAMPLES / "elastica_reach.py")
    reach = importlib.util.module_from_spec(spec_)
    sys.modules[spec_.name] = reach
    spec_.loader.exec_module(reach)
    ds = reach.reach_dataset(reach.REACH_ROD, [0.0, 0.3], sites=[0, 5, 11])
    for name in ("K", "eig_major", "eig_minor", "size", "shape", "delta_orientation",
                 "site_point", "site_tangent", "positions", "segment_activation", "bend_site"):
        assert name in ds, name
    assert ds["positions"].shape == (2, 13, 2, 2) and ds["K"].shape == (2, 3, 2, 2)
    assert float(ds["relative_residual"].max()) < 0.05  # 16 directions, fit close to linear
    minor = ds["eig_minor"].values
    assert minor[1, 0] > 4.0 * minor[0, 0], minor
    from octoarm.plot._style import save_figure
    from octoarm.plot.stiffness import figure2, figure3
    assert save_figure(figure2(ds, times_s=(0.0, 0.3)), tmp_path / "f2.png").stat().st_size > 0
    assert save_figure(figure3(ds), tmp_path / "f3.png").stat().st_size > 0
    del sys.modules[spec_.name]
