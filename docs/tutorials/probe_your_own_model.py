# %% [markdown]
# # Probing your own model
#
# The perturbation method works on any model that implements
# `octoarm.stiffness.interface.ProbeableModel`: where its sites are, how a
# load is applied, what the static force at a site is, and how to run it for
# a probe interval. Here a single 10 g mass hangs between two springs at right
# angles (200 N/m along 30 degrees, 50 N/m across), whose stiffness matrix is
# known in closed form; the probe recovers it.

# %%
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import octoarm

octoarm.enable_x64()
from octoarm.sim.integrators import integrate_fixed
from octoarm.stiffness.interface import ProbeableModel
from octoarm.stiffness.probe import ProbeSettings, measure_stiffness


class MassState(eqx.Module):
    positions: jax.Array   # (1, 2) m
    velocities: jax.Array  # (1, 2) m/s


class TwoSprings(ProbeableModel):
    directions: jax.Array   # (2, 2) unit vectors from the mass to its anchors' opposite
    stiffness: jax.Array    # (2,) N/m
    mass: float = 0.01      # kg
    damping: float = 1.0    # N s/m
    probe_steps: int = eqx.field(static=True, default=20)

    @property
    def n_sites(self) -> int:
        return 1

    def _force(self, positions, activation):
        # linear springs about the origin: F = -sum_i k_i e_i (e_i . x)
        x = positions[0]
        f = -jnp.einsum("i,ij,i->j", activation * self.stiffness, self.directions,
                        self.directions @ x)
        return f[None]

    def site_point(self, state, site):
        return state.positions[site]

    def site_tangent(self, state, site):
        return jnp.array([1.0, 0.0])

    def zero_load(self):
        return jnp.zeros((1, 2))

    def point_load(self, site, force):
        return self.zero_load().at[site].set(force)

    def static_site_force(self, state, activation, load, site):
        return self._force(state.positions, activation)[site]

    def run(self, state, activation, load, duration_s):
        def acc(t, q, v):
            f = self._force(q.reshape(1, 2), activation) - self.damping * v.reshape(1, 2) + load
            return (f / self.mass).ravel()

        y0 = jnp.concatenate([state.positions.ravel(), state.velocities.ravel()])
        y, _ = integrate_fixed(acc, 0.0, y0, duration_s / self.probe_steps, self.probe_steps, True)
        return MassState(y[:2].reshape(1, 2), y[2:].reshape(1, 2))


a = np.deg2rad(30.0)
e = np.array([[np.cos(a), np.sin(a)], [-np.sin(a), np.cos(a)]])
k = np.array([200.0, 50.0])
model = TwoSprings(directions=jnp.asarray(e), stiffness=jnp.asarray(k))
states = MassState(jnp.zeros((1, 1, 2)), jnp.zeros((1, 1, 2)))  # leading time axis T = 1
field = measure_stiffness(model, states, jnp.ones((1,)), sites=[0],
                          settings=ProbeSettings(force_n=1e-3, interval_s=0.05), progress=False)

# %% [markdown]
# The closed form is K = sum_i k_i e_i e_i^T: eigenvalues 200 and 50 N/m, the
# major axis at 30 degrees.

# %%
K_exact = np.einsum("i,ij,ik->jk", k, e, e)
K = np.asarray(field.K[0, 0])
print("probed K (N/m):\n", K)
assert np.allclose(K, K_exact, rtol=1e-3)
print("major axis from +x (deg):", float(field.ellipse.orientation_deg[0, 0]))
assert abs(float(field.ellipse.orientation_deg[0, 0]) - 30.0) < 0.1
