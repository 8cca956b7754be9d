"""The host-side probe driver (octoarm.stiffness.host) on a plain-NumPy model with closed forms.

examples/host_springs.py: two masses on springs plus a circulatory force (a
static force field with no potential), so the point stiffness is not
symmetric. A short probe must give the pushed mass's own block of the static
stiffness, a long one its Schur complement, and host_relaxed_limit the same
by finite differences; a ProcessPoolExecutor must give the serial numbers.
"""

from __future__ import annotations

import concurrent.futures as cf
import importlib.util
import multiprocessing
import pathlib
import sys

import numpy as np
import pytest

from octoarm.stiffness.host import (
    Push,
    SerialExecutor,
    host_relaxed_limit,
    measure_host_stiffness,
    probe_host,
)
from octoarm.stiffness.probe import ProbeResult, ProbeSettings, ProbeUnstable, stiffness_field

EXAMPLES = pathlib.Path(__file__).resolve().parents[1] / "examples"


@pytest.fixture(scope="module")
def springs():
    """The example as an importable module ``host_springs`` (so that its classes pickle)."""
    spec = importlib.util.spec_from_file_location("host_springs", EXAMPLES / "host_springs.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules["host_springs"] = module
    spec.loader.exec_module(module)
    yield module
    del sys.modules["host_springs"]


# short probe (1 N, 1 us) against the instantaneous closed form: the other mass moves at
# O(omega^2 t^2) ~ 5e-8 relative (damping slows the pushed mass but not dF/dx), and dx ~ 5e-11 m
# on coordinates ~1 m carries round-off up to ~4e-6 relative; measured 3e-7
SHORT_RTOL = 1e-5
# long probe (0.5 s): transients decay faster than e^-20; what is left is the O(F) nonlinearity of
# the springs at 1 mN (dx ~ 1e-5 m on 1 m springs: ~1e-8)
LONG_RTOL = 1e-7
# finite differences (step 1e-6 m) of an exactly linear force field up to O(dq^2) geometry:
# round-off 2e-16 * 300 N/m * 1 m / 1e-6 m ~ 1e-7 N/m
FD_RTOL = 1e-9


def _rel(a, b):
    return float(np.abs(a - b).max() / np.abs(b).max())


def test_example_matches_closed_forms(springs):
    out = springs.main(verbose=False)
    assert _rel(*out["short"]) < SHORT_RTOL, out["short"]
    assert _rel(*out["long"]) < LONG_RTOL, out["long"]
    assert _rel(*out["relaxed"]) < FD_RTOL, out["relaxed"]
    k = out["relaxed"][1]
    assert abs(k[0, 1] - k[1, 0]) > 0.2 * abs(k[0, 1])  # the closed form is far from symmetric


def test_relaxed_limit_of_both_masses_and_its_asymmetry(springs):
    model, state, k_all = springs.two_mass_chain(springs.CIRCULATION)
    rel = host_relaxed_limit(model, [state, state], [1.0, 0.5], [0, 1])
    for s in (0, 1):
        _, k_rel = springs.closed_forms(k_all, s)
        assert _rel(np.asarray(rel.stiffness()[0, s]), k_rel) < FD_RTOL
        np.testing.assert_allclose(np.asarray(rel.compliance[0, s]), np.linalg.inv(k_rel),
                                   rtol=1e-8)
        k_a = 0.5 * (k_rel - k_rel.T)
        np.testing.assert_allclose(float(rel.antisymmetric_norm[0, s, 0]),
                                   np.linalg.norm(k_a) / np.linalg.norm(k_rel), rtol=1e-7)
    # half activation halves the springs but not the circulation
    half = k_all - 0.5 * (k_all - springs.CIRCULATION)
    assert _rel(np.asarray(rel.stiffness()[1, 0]), springs.closed_forms(half, 0)[1]) < FD_RTOL
    assert bool(rel.stable.all()) and not bool(rel.singular.any())
    assert float(rel.hessian_antisymmetric_norm[0]) > 0.05
    np.testing.assert_allclose(np.asarray(rel.equilibrium_residual), 0.0, atol=1e-12)


def test_conservative_chain_is_symmetric(springs):
    model, state, k_all = springs.two_mass_chain()
    rel = host_relaxed_limit(model, [state], [1.0], [0, 1])
    for s in (0, 1):
        assert _rel(np.asarray(rel.stiffness()[0, s]), springs.closed_forms(k_all, s)[1]) < FD_RTOL
    np.testing.assert_allclose(np.asarray(rel.antisymmetric_norm), 0.0, atol=1e-9)


def test_process_pool_gives_the_serial_numbers(springs, monkeypatch):
    """Work items pickle; a process pool (spawned, so no fork of a JAX process) returns what the
    serial executor does, bit for bit (the same NumPy arithmetic)."""
    monkeypatch.syspath_prepend(str(EXAMPLES))  # the spawned workers import host_springs
    model, state, _ = springs.two_mass_chain(springs.CIRCULATION)
    moved = springs.SpringState(state.positions + 1e-3, np.full((2, 2), 0.01))
    args = (model, [state, moved], [1.0, 0.7], [0, 1], ProbeSettings(1e-3, 0.02))
    serial = probe_host(*args)
    with cf.ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as pool:
        parallel = probe_host(*args, executor=pool)
    for name in ("dx", "dF_static", "point", "tangent", "forces"):
        np.testing.assert_array_equal(np.asarray(getattr(parallel, name)),
                                      np.asarray(getattr(serial, name)), err_msg=name)
    assert serial.dx.shape == (2, 2, 16, 2) and serial.dF_static_variants.shape == (2, 2, 16, 1, 2)


def test_from_arrays_recovers_a_known_stiffness():
    rng = np.random.default_rng(3)
    k = np.array([[300.0, 40.0], [-20.0, 120.0]])
    dx = rng.standard_normal((2, 3, 16, 2)) * 1e-5
    dF = -np.einsum("ij,tsdj->tsdi", k, dx)
    point = rng.standard_normal((2, 3, 2))
    tangent = np.broadcast_to([0.0, 1.0], (2, 3, 2))
    forces = rng.standard_normal((16, 2))
    field = stiffness_field(ProbeResult.from_arrays(dx, dF, point, tangent, forces))
    np.testing.assert_allclose(np.asarray(field.K), np.broadcast_to(k, (2, 3, 2, 2)), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(field.ellipse.tangential_stiffness), 120.0, rtol=1e-12)
    with pytest.raises(ValueError, match=r"point must have shape \(2, 3, 2\)"):
        ProbeResult.from_arrays(dx, dF, point[:, :2], tangent, forces)
    with pytest.raises(ValueError, match=r"dx must have shape \(T, S, D, 2\)"):
        ProbeResult.from_arrays(dx[0], dF, point, tangent, forces)
    bad = dF.copy()
    bad[1, 2, 5, 0] = np.nan
    with pytest.raises(ValueError, match=r"dF_static is not finite at index \(1, 2, 5, 0\)"):
        ProbeResult.from_arrays(dx, bad, point, tangent, forces)


class _Blows:
    """A host model whose pushed runs blow up at site 1, and whose site 2 raises."""

    n_sites = 3

    def run(self, state, activation, push, duration_s):
        if push is not None and push.site == 2:
            raise RuntimeError("simulator refused")
        return np.full(2, np.nan) if push is not None and push.site == 1 else state

    def site_point(self, state, site):
        return np.asarray(state, dtype=float)

    def site_tangent(self, state, site):
        return np.array([1.0, 0.0])

    def static_site_force(self, state, activation, site):
        return -np.asarray(state, dtype=float)


def test_driver_errors_name_the_culprit(springs):
    model = _Blows()
    state = np.zeros(2)
    with pytest.raises(ProbeUnstable, match="time index 0, site 1") as info:
        probe_host(model, [state], [0.0], [0, 1])
    assert info.value.site == 1
    with pytest.raises(RuntimeError, match="simulator refused") as info:
        probe_host(model, [state], [0.0], [2], executor=SerialExecutor())
    assert any("time index 0, site 2" in note for note in info.value.__notes__)
    with pytest.raises(ValueError, match="probe site 3 does not exist: sites are 0..2"):
        probe_host(model, [state], [0.0], [3])
    with pytest.raises(ValueError, match="2 states but 1 activations"):
        probe_host(model, [state, state], [0.0], [0])
    with pytest.raises(TypeError, match="int does not implement HostProbeable"):
        measure_host_stiffness(3, [state], [0.0], [0])
    with pytest.raises(TypeError, match="_Blows exposes no statics"):
        host_relaxed_limit(model, [state], [0.0], [0])
    with pytest.raises(ValueError, match="Push.force_n must be two finite numbers"):
        Push(0, (1.0, float("nan")))
