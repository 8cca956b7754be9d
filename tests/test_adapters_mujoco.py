"""The MuJoCo adapter (octoarm.adapters.mujoco) on a planar two-link arm with closed forms.

examples/mujoco_two_link.py: joint springs Kq, point masses at the elbow and
the hand. At a static equilibrium the hand stiffness is
J^-T (Kq + K_g) J^-1, K_g = -d(J^T W)/dq the geometric stiffness of the
weights W (zero with gravity off). The probe (pushed through xfrc_applied,
static force pinv(J^T) tau_s) and the finite-difference relaxed limit must
give it; a process pool must give the serial numbers.
"""

from __future__ import annotations

import concurrent.futures as cf
import importlib.util
import multiprocessing
import pathlib
import sys

import numpy as np
import pytest

pytest.importorskip("mujoco")

from octoarm.adapters.mujoco import MujocoModel
from octoarm.stiffness.host import Push, host_relaxed_limit, probe_host
from octoarm.stiffness.probe import ProbeSettings

EXAMPLES = pathlib.Path(__file__).resolve().parents[1] / "examples"


@pytest.fixture(scope="module")
def two_link():
    spec = importlib.util.spec_from_file_location("mujoco_two_link", EXAMPLES / "mujoco_two_link.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules["mujoco_two_link"] = module
    spec.loader.exec_module(module)
    yield module
    del sys.modules["mujoco_two_link"]


# 16-direction probe of 10 mN: the +-F pairs cancel the O(F) nonlinearity, what is left is
# O(F^2) ~ (dq ~ 1e-4 rad)^2; measured 5e-10 relative
PROBE_RTOL = 1e-8
# central differences with step 1e-6 rad of torques ~10 N m: round-off ~2e-16 * 10 / 1e-6 = 2e-9
# N m/rad on stiffnesses ~10-500; measured 7e-10 relative
FD_RTOL = 1e-8


def _rel(a, b):
    return float(np.abs(a - b).max() / np.abs(b).max())


def test_example_hand_stiffness_matches_closed_form(two_link):
    out = two_link.main(verbose=False)
    for name, (k_probe, k_rel, k_exact) in out.items():
        assert _rel(k_probe, k_exact) < PROBE_RTOL, (name, k_probe, k_exact)
        assert _rel(k_rel, k_exact) < FD_RTOL, (name, k_rel, k_exact)
    # the geometric term matters: the loaded closed form without K_g is off by 5.6 %
    arm, q = two_link.TwoLinkArm(gravity=True), np.array([0.4, 1.2])
    j_inv = np.linalg.inv(arm.kinematics(q)[3])
    without = j_inv.T @ np.diag([arm.k1, arm.k2]) @ j_inv
    assert _rel(without, out["gravity"][2]) > 0.05


def test_other_postures_and_the_equilibrium(two_link):
    """Three postures under gravity through the relaxed limit; each state is a static equilibrium
    (tau_s = 0), and the point stiffness of this conservative arm is symmetric."""
    arm = two_link.TwoLinkArm(gravity=True)
    for q in (np.array([-0.3, 0.9]), np.array([1.1, 0.5]), np.array([0.2, 2.2])):
        model, state = arm.model(q)
        rel = host_relaxed_limit(model, [state], [np.zeros(0)], [0])
        assert _rel(np.asarray(rel.stiffness()[0, 0]), arm.hand_stiffness(q)) < FD_RTOL, q
        assert float(rel.equilibrium_residual[0]) < 1e-12
        assert float(rel.antisymmetric_norm[0, 0, 0]) < 1e-8


def test_push_acts_at_the_site_not_the_centre_of_mass(two_link):
    """A hand site 5 cm beyond link 2's mass: a slow, long push (damped to rest) must displace
    the site by the closed-form compliance K^-1 F of that site, which needs the torque
    (p_site - p_com) x F that the adapter adds to xfrc_applied."""
    arm = two_link.TwoLinkArm(damping=2.0)
    q = np.array([0.4, 1.2])
    xml = arm.xml(tuple(q)).replace(f'<site name="hand" pos="{arm.l2!r} 0 0"/>',
                            f'<site name="hand" pos="{arm.l2 + 0.05!r} 0 0"/>')
    model = MujocoModel(xml, ("hand",))
    far = two_link.TwoLinkArm(l2=arm.l2 + 0.05)  # the site's kinematics
    state = model.initial_state(q)
    force = np.array([0.02, -0.01])
    end = model.run(state, np.zeros(0), Push(0, tuple(force)), 3.0)
    disp = model.site_point(end, 0) - model.site_point(state, 0)
    expected = np.linalg.solve(far.hand_stiffness(q), force)
    # O(F) nonlinearity: dq ~ 2e-3 rad, measured 6e-4 of |dx|; applied at the centre of mass
    # instead, the push would move the site by ~20 % less
    assert np.linalg.norm(disp - expected) < 2e-3 * np.linalg.norm(expected), (disp, expected)
    assert np.abs(end.qvel).max() < 1e-7  # at rest: 8e-9 rad/s measured


def test_process_pool_and_errors(two_link, monkeypatch):
    monkeypatch.syspath_prepend(str(EXAMPLES))
    model, state = two_link.TwoLinkArm(gravity=True).model(np.array([0.4, 1.2]))
    probe = ProbeSettings(0.01, 0.005)
    serial = probe_host(model, [state], [np.zeros(0)], [0], probe)
    # one spawned worker: the model pickles as its MJCF text and is compiled again there
    with cf.ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
        parallel = probe_host(model, [state], [np.zeros(0)], [0], probe, executor=pool)
    np.testing.assert_array_equal(np.asarray(parallel.dx), np.asarray(serial.dx))
    np.testing.assert_array_equal(np.asarray(parallel.dF_static), np.asarray(serial.dF_static))
    with pytest.raises(ValueError, match="not a whole number of MuJoCo time steps"):
        model.run(state, np.zeros(0), None, 1.5e-4)
    with pytest.raises(ValueError, match="no site named \\['wrist'\\]"):
        MujocoModel(model.xml, ("wrist",))
