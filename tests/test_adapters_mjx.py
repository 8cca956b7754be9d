"""The MJX adapter (octoarm.adapters.mjx): the two-link arm of examples/mujoco_two_link.py as a JAX
ProbeableModel and MechanicalModel, through the exact relaxed limit (forward-mode derivatives
through MJX, no finite differences) against the closed form J^-T (Kq + K_g) J^-1.

Skipped without the ``mjx`` extra. Slow: compiling MJX's forward pass under ``jacfwd`` takes
about 70 s on one loaded core (benchmarks/bench_host.py runs the probe engine and the
instantaneous limit on it too).
"""

from __future__ import annotations

import importlib.util
import pathlib
import sys

import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("mujoco.mjx")

from octoarm.adapters.mjx import MjxState, mjx_model
from octoarm.stiffness.limits import relaxed_limit

EXAMPLE = pathlib.Path(__file__).resolve().parents[1] / "examples" / "mujoco_two_link.py"

# forward-mode derivatives of the same statics: rounding only (measured 2e-15 relative)
MJX_EXACT_RTOL = 1e-10


@pytest.mark.slow
def test_mjx_relaxed_limit_matches_closed_form():
    spec = importlib.util.spec_from_file_location("mujoco_two_link_mjx", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    arm, q = module.TwoLinkArm(gravity=True), np.array([0.4, 1.2])
    model = mjx_model(arm.xml(tuple(arm.springref_for_equilibrium(q))), ("hand",))
    states = MjxState(jnp.asarray(np.stack([q]), dtype=jnp.float64), jnp.zeros((1, 2)))
    rel = relaxed_limit(model, states, jnp.zeros((1, 0)), [0])
    k_exact = arm.hand_stiffness(q)
    k = np.asarray(rel.stiffness()[0, 0])
    assert np.abs(k - k_exact).max() < MJX_EXACT_RTOL * np.abs(k_exact).max(), (k, k_exact)
    assert float(rel.equilibrium_residual[0]) < 1e-12
    del sys.modules[spec.name]
