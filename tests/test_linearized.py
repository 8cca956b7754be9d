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


def _tangents(seed, shape):
    """N_COLUMNS tangent columns for positions (m), velocities (m/s) and loads (N), columns first."""
    rng = np.random.default_rng(seed)
    return [jnp.asarray(rng.standard_normal((N_COLUMNS,) + shape)) * s for s in (1e-3, 1e-2, 1e-2)]


def _apply(lin, *columns_first):
    """``lin.apply`` (node-major, columns last) on columns-first tangents, result columns first."""
    out = lin.apply(*(jnp.moveaxis(t, 0, -1) for t in columns_first))
    return jnp.moveaxis(out, -1, 0)


@pytest.mark.parametrize("drag_area", list(DragArea))
@pytest.mark.parametrize("drag_velocity", list(DragVelocity))
@pytest.mark.parametrize("law", [HillMuscleLaw(), LinearMuscleLaw()], ids=["hill", "linear"])
def test_linearized_equals_jvp(drag_area, drag_velocity, law, random_arm_state):
    params = tapered_arm(5, length_m=0.06, width_tip_m=0.008, drag_area=drag_area,
                         drag_velocity=drag_velocity, muscle_law=law)
    pos, vel, act, load = random_arm_state(params, 3, position_noise_m=3e-4)
    dq, dv, dl = _tangents(3, pos.shape)

    def one(a, b, c):
        return jax.jvp(lambda q, w, f: acceleration(params, q, w, act, f), (pos, vel, load), (a, b, c))[1]

    expected = jax.vmap(one)(dq, dv, dl)
    got = _apply(linearize_acceleration(params, pos, vel, act, load), dq, dv, dl)
    scale = float(jnp.max(jnp.abs(expected)))
    assert scale > 0
    assert float(jnp.max(jnp.abs(got - expected))) <= RTOL * scale
    assert float(jnp.max(jnp.abs(got[:, 0]))) == 0.0  # the clamped base does not move


def test_linearized_matches_finite_difference(random_arm_state):
    """Independent of AD: central differences of the acceleration along one tangent."""
    params = tapered_arm(4, length_m=0.048, width_tip_m=0.008)
    pos, vel, act, load = random_arm_state(params, 11, position_noise_m=3e-4)
    dq, dv, dl = _tangents(11, pos.shape)
    lin = _apply(linearize_acceleration(params, pos, vel, act, load), dq[:1], dv[:1], dl[:1])[0]
    eps = 1e-6

    def acc(s):
        return acceleration(params, pos + s * dq[0], vel + s * dv[0], act, load + s * dl[0])

    fd = (acc(eps) - acc(-eps)) / (2 * eps)
    assert float(jnp.max(jnp.abs(lin - fd))) <= 1e-5 * float(jnp.max(jnp.abs(fd)))
