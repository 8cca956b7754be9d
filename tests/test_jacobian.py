"""The structured exact Jacobian equals forward-mode AD of the accelerations (finite differences too)."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from octoarm.model.forces import acceleration
from octoarm.model.jacobian import acceleration_jacobian
from octoarm.model.params import tapered_arm

# Both are exact derivatives of the same function evaluated in float64; they
# differ only by summation order, so agreement to ~1e-13 of the largest entry.
JACOBIAN_RTOL = 1e-12
# Central differences with step 1e-7 (m or m/s) have truncation error O(step^2)
# relative to the curvature scale (~mm) plus rounding ~1e-16 / 1e-7.
FD_RTOL = 1e-5


def _flat_acceleration(params, y, act, ext):
    """The accelerations (m/s^2) of the stacked state y = (positions m, velocities m/s), flat."""
    n = y.size // 2
    shape = (n // 4, 2, 2)
    return acceleration(params, y[:n].reshape(shape), y[n:].reshape(shape), act, ext).ravel()


# Compiled (one kernel per arm size): run op by op they took 3x longer, with the same numbers.
_dense_jacobian = eqx.filter_jit(jax.jacfwd(_flat_acceleration, argnums=1))
_structured_jacobian = eqx.filter_jit(acceleration_jacobian)
_flat_acceleration_jit = eqx.filter_jit(_flat_acceleration)


@pytest.mark.parametrize("n_segments", [1, 3, 6])
def test_structured_jacobian_equals_jacfwd(n_segments, random_arm_state):
    params = tapered_arm(n_segments, length_m=0.012 * n_segments, width_tip_m=0.008)
    pos, vel, act, ext = random_arm_state(params, n_segments)
    n = pos.size
    assert pos.shape == (n // 4, 2, 2)

    def flat_acc(y):
        return _flat_acceleration_jit(params, y, act, ext)

    y = jnp.concatenate([pos.ravel(), vel.ravel()])
    dense = _dense_jacobian(params, y, act, ext)
    structured = _structured_jacobian(params, pos, vel, act, ext)
    scale = float(jnp.abs(dense).max())
    np.testing.assert_allclose(np.asarray(structured) / scale, np.asarray(dense) / scale,
                               atol=JACOBIAN_RTOL)
    # and both against central finite differences in a few directions
    rng = np.random.default_rng(1)
    for _ in range(3):
        d = jnp.asarray(rng.standard_normal(y.shape)).at[:4].set(0.0).at[n : n + 4].set(0.0)
        step = 1e-7
        fd = (flat_acc(y + step * d) - flat_acc(y - step * d)) / (2 * step)
        np.testing.assert_allclose(np.asarray(structured @ d), np.asarray(fd),
                                   rtol=FD_RTOL, atol=FD_RTOL * float(jnp.abs(fd).max()))
