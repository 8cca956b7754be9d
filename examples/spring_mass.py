"""Probing your own model: a point mass on springs, written against octoarm's probe interface.

Held et al. (2012) say their perturbation method works "for any motion for
any dynamic model". In octoarm that means: implement
:class:`octoarm.stiffness.interface.ProbeableModel` (six small methods) and
hand the model to :func:`octoarm.stiffness.probe.measure_stiffness`.

This example is a planar system of point masses, each tied to fixed anchors
by linear springs (k_i, rest length r_i) with viscous damping c to ground.
Each mass is one probe site. For a single mass whose springs are at their
rest lengths, the stiffness has a closed form,

    K = sum_i k_i e_i e_i^T          (e_i: unit vector of spring i)

so the engine's estimate can be checked against it (tests/test_stiffness.py
does). Run this file to see it:

    python examples/spring_mass.py
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import octoarm
from octoarm.sim.integrators import integrate_fixed
from octoarm.stiffness.interface import ProbeableModel
from octoarm.stiffness.probe import ProbeSettings, measure_stiffness

octoarm.enable_x64()  # a program using octoarm turns on 64-bit floats itself


class SpringState(eqx.Module):
    """Positions (n, 2) m and velocities (n, 2) m/s of the masses."""

    positions: jax.Array
    velocities: jax.Array


class AnchoredSprings(ProbeableModel):
    """Masses tied to fixed anchors by springs; the activation scales every spring stiffness.

    ``spring_mass[j]`` is the mass a spring acts on, ``anchors`` (n_springs, 2) m,
    ``stiffness`` (n_springs,) N/m, ``rest_length`` (n_springs,) m,
    ``mass`` (n,) kg, ``damping`` N s/m. The activation is a scalar gain in [0, 1].
    """

    mass: jax.Array
    spring_mass: jax.Array
    anchors: jax.Array
    stiffness: jax.Array
    rest_length: jax.Array
    damping: float = 1.0
    probe_steps: int = eqx.field(static=True, default=20)

    @property
    def n_sites(self) -> int:
        return int(self.mass.shape[0])

    def _spring_forces(self, positions, activation):
        d = positions[self.spring_mass] - self.anchors
        length = jnp.linalg.norm(d, axis=-1)
        tension = activation * self.stiffness * (length - self.rest_length)
        f = -(tension / length)[:, None] * d
        return jnp.zeros_like(positions).at[self.spring_mass].add(f)

    def site_point(self, state, site):
        return state.positions[site]

    def site_tangent(self, state, site):
        return jnp.array([1.0, 0.0])

    def zero_load(self):
        return jnp.zeros((self.n_sites, 2))

    def point_load(self, site, force):
        return self.zero_load().at[site].set(force)

    def static_site_force(self, state, activation, load, site):
        return self._spring_forces(state.positions, activation)[site]

    def run(self, state, activation, load, duration_s):
        shape = state.positions.shape

        def acc(t, q, v):
            pos, vel = q.reshape(shape), v.reshape(shape)
            f = self._spring_forces(pos, activation) - self.damping * vel + load
            return (f / self.mass[:, None]).ravel()

        y0 = jnp.concatenate([state.positions.ravel(), state.velocities.ravel()])
        y, _ = integrate_fixed(acc, 0.0, y0, duration_s / self.probe_steps, self.probe_steps, True)
        n = y.shape[0] // 2
        return SpringState(y[:n].reshape(shape), y[n:].reshape(shape))


def single_mass(k_x: float = 200.0, k_y: float = 50.0, angle_deg: float = 30.0) -> AnchoredSprings:
    """One 10 g mass at the origin with springs k_x, k_y (N/m) along axes rotated by ``angle_deg``."""
    a = np.deg2rad(angle_deg)
    e1 = np.array([np.cos(a), np.sin(a)])
    e2 = np.array([-np.sin(a), np.cos(a)])
    return AnchoredSprings(
        mass=jnp.array([0.01]),
        spring_mass=jnp.array([0, 0]),
        anchors=jnp.asarray(np.stack([-e1, -e2])),  # 1 m away, springs at rest length
        stiffness=jnp.array([k_x, k_y]),
        rest_length=jnp.array([1.0, 1.0]),
    )


def closed_form_stiffness(model: AnchoredSprings, activation: float = 1.0) -> np.ndarray:
    """K = activation * sum_i k_i e_i e_i^T for springs at rest length (N/m)."""
    d = -np.asarray(model.anchors)  # mass at the origin
    e = d / np.linalg.norm(d, axis=1, keepdims=True)
    k = activation * np.asarray(model.stiffness)
    return np.einsum("i,ij,ik->jk", k, e, e)


if __name__ == "__main__":
    model = single_mass()
    state = SpringState(jnp.zeros((1, 1, 2)), jnp.zeros((1, 1, 2)))  # one time, one mass
    field = measure_stiffness(
        model, state, jnp.ones((1,)), [0], ProbeSettings(force_n=1e-3, interval_s=0.05),
        progress=False,
    )
    print("probed K (N/m):\n", np.asarray(field.K[0, 0]))
    print("closed form K (N/m):\n", closed_form_stiffness(model))
