"""The JAX model against the independent NumPy reference (src/octoarm/reference), force by force.

The reference was written from MODEL.md alone; agreement of every
contribution separately means a failure names the force at fault.
"""

import jax.numpy as jnp
import numpy as np
import pytest

from octoarm.model.forces import acceleration, force_breakdown
from octoarm.model.params import square_arm, tapered_arm
from octoarm.reference import numpy_arm

# Same equations in float64 evaluated in a different order (loops vs vector
# ops, a dense vs a tridiagonal pressure solve): agreement to ~1e-12 of the
# largest force of each kind.
FORCE_RTOL = 1e-10


def _state(pos0, n, seed):
    rng = np.random.default_rng(seed)
    pos = np.array(pos0) + 3e-4 * rng.standard_normal(pos0.shape)
    pos[0] = pos0[0]
    vel = 0.05 * rng.standard_normal(pos0.shape)
    vel[0] = 0.0
    act = rng.uniform(0.0, 1.0, 3 * n + 1)
    ext = 0.01 * rng.standard_normal(pos0.shape)
    return pos, vel, act, ext


@pytest.mark.parametrize("shape,n", [("tapered", 20), ("tapered", 4), ("square", 5)])
def test_forces_match_reference_by_origin(shape, n):
    if shape == "tapered":
        ref, params = numpy_arm.build_tapered_arm(n), tapered_arm(n)
    else:
        ref, params = numpy_arm.build_square_arm(n), square_arm(n)
    np.testing.assert_allclose(np.asarray(params.rest_positions), ref.rest_positions, atol=1e-15)
    np.testing.assert_allclose(np.asarray(params.node_mass), ref.node_mass, rtol=1e-13)
    np.testing.assert_allclose(np.asarray(params.muscle_area), ref.muscle_area, rtol=1e-13)
    np.testing.assert_allclose(np.asarray(params.muscle_optimal_length), ref.muscle_optimal_length,
                               rtol=1e-13)
    for seed in range(3):
        pos, vel, act, ext = _state(ref.rest_positions, n, seed)
        r = numpy_arm.forces(ref, pos, vel, act, ext)
        fb = force_breakdown(params, jnp.asarray(pos), jnp.asarray(vel), jnp.asarray(act),
                             jnp.asarray(ext))
        ours = {
            "muscle_elastic": fb.muscle_elastic,
            "muscle_damping": fb.muscle_damping,
            "gravity": fb.gravity,
            "drag": fb.drag,
            "external": fb.external,
            # the reference's static pressure includes the external load (MODEL.md 5.4)
            "pressure_static": fb.pressure_static + fb.pressure_external,
            "pressure_dynamic": fb.pressure_dynamic,
            "pressure_baumgarte": fb.pressure_baumgarte,
        }
        for name, value in ours.items():
            scale = max(np.abs(r[name]).max(), 1e-300)
            np.testing.assert_allclose(np.asarray(value) / scale, r[name] / scale,
                                       atol=FORCE_RTOL, err_msg=f"{name} (seed {seed})")
        np.testing.assert_allclose(np.asarray(fb.p_static + fb.p_external), r["p_static"],
                                   rtol=FORCE_RTOL, atol=FORCE_RTOL * np.abs(r["p_static"]).max())
        acc_ref = numpy_arm.acceleration(ref, pos, vel, act, ext)
        acc = acceleration(params, jnp.asarray(pos), jnp.asarray(vel), jnp.asarray(act),
                           jnp.asarray(ext))
        scale = np.abs(acc_ref).max()
        np.testing.assert_allclose(np.asarray(acc) / scale, acc_ref / scale, atol=FORCE_RTOL)
