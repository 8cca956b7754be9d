"""The blockwise linearised acceleration equals forward-mode AD of the acceleration itself.

Both are exact derivatives of the same float64 function; they differ only by
summation order, so they agree to ~1e-13 of the largest entry, for every
model variant whose forces it differentiates by hand (drag area and velocity
rules, muscle laws) and with a non-zero point load.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from octoarm.model.forces import acceleration
from octoarm.model.linearized import linearize_acceleration
from octoarm.model.muscle import HillMuscleLaw, LinearMuscleLaw
from octoarm.model.params import DragArea, DragVelocity, tapered_arm

RTOL = 1e-12
N_COLUMNS = 7


def _state(params, seed):
    rng = np.random.default_rng(seed)
    pos = params.rest_positions + 3e-4 * rng.standard_normal(params.rest_positions.shape)
    pos = pos.at[0].set(params.rest_positions[0])
    vel = jnp.asarray(0.05 * rng.standard_normal(pos.shape)).at[0].set(0.0)
    act = jnp.asarray(rng.uniform(0.0, 1.0, 3 * params.n_segments + 1))
    load = jnp.asarray(0.01 * rng.standard_normal(pos.shape))
    tangents = [jnp.asarray(rng.standard_normal((N_COLUMNS,) + pos.shape)) * s for s in (1e-3, 1e-2, 1e-2)]
    return pos, vel, act, load, tangents


@pytest.mark.parametrize("drag_area", list(DragArea))
@pytest.mark.parametrize("drag_velocity", list(DragVelocity))
@pytest.mark.parametrize("law", [HillMuscleLaw(), LinearMuscleLaw()], ids=["hill", "linear"])
def test_linearized_equals_jvp(drag_area, drag_velocity, law):
    params = tapered_arm(5, length_m=0.06, width_tip_m=0.008, drag_area=drag_area,
                         drag_velocity=drag_velocity, muscle_law=law)
    pos, vel, act, load, (dq, dv, dl) = _state(params, 3)

    def one(a, b, c):
        return jax.jvp(lambda q, w, f: acceleration(params, q, w, act, f), (pos, vel, load), (a, b, c))[1]

    expected = jax.vmap(one)(dq, dv, dl)
    got = linearize_acceleration(params, pos, vel, act, load).apply(dq, dv, dl)
    scale = float(jnp.max(jnp.abs(expected)))
    assert scale > 0
    assert float(jnp.max(jnp.abs(got - expected))) <= RTOL * scale
    assert float(jnp.max(jnp.abs(got[:, 0]))) == 0.0  # the clamped base does not move


def test_linearized_matches_finite_difference():
    """Independent of AD: central differences of the acceleration along one tangent."""
    params = tapered_arm(4, length_m=0.048, width_tip_m=0.008)
    pos, vel, act, load, (dq, dv, dl) = _state(params, 11)
    lin = linearize_acceleration(params, pos, vel, act, load).apply(dq[:1], dv[:1], dl[:1])[0]
    eps = 1e-6

    def acc(s):
        return acceleration(params, pos + s * dq[0], vel + s * dv[0], act, load + s * dl[0])

    fd = (acc(eps) - acc(-eps)) / (2 * eps)
    assert float(jnp.max(jnp.abs(lin - fd))) <= 1e-5 * float(jnp.max(jnp.abs(fd)))
