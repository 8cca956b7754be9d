"""A MuJoCo model through MJX, as a JAX ProbeableModel and MechanicalModel (issue 18).

Needs the ``mjx`` extra (``mujoco-mjx``; version 4.1.0 runs on the
project's JAX 0.10.2). Same conventions as :mod:`octoarm.adapters.mujoco`
(hinge or slide joints, nq = nv; probe sites are MuJoCo sites in the plane
``plane``; the push through ``xfrc_applied`` with the torque that moves it
from the body's centre of mass to the site, refreshed every step; the static
site force pinv(J^T) tau_s with tau_s = qfrc_passive + qfrc_actuator -
qfrc_bias at zero velocity), but every method is pure JAX, so the JAX
probe engine batches the pushed copies with ``vmap`` and
:func:`~octoarm.stiffness.limits.instantaneous_limit` and
:func:`~octoarm.stiffness.limits.relaxed_limit` differentiate the model
exactly (forward mode through MJX) instead of by finite differences.

The load pytree is an (n_sites, 2) array of forces (N), one per site. A probe
run is ``probe_steps`` MJX steps of duration_s / probe_steps each (the
model's integrator; the time step is replaced for the run), identical for
every copy.
"""

from __future__ import annotations

import functools
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from octoarm.stiffness.interface import ProbeableModel
from octoarm.stiffness.limits import MechanicalModel


def _mjx():
    """The ``mujoco.mjx`` module, imported on first use (importing this module needs no MJX)."""
    try:
        from mujoco import mjx
    except ImportError as exc:  # pragma: no cover - depends on the installation
        raise ImportError("octoarm.adapters.mjx needs MJX: pip install 'octoarm[mjx]'") from exc
    return mjx


def _standard_promotion(method):
    """Trace ``method`` under JAX's standard dtype promotion: MJX mixes bool and float arrays,
    which a caller's ``jax_numpy_dtype_promotion = strict`` (octoarm's tests) would refuse. The
    setting is scoped to the call; nothing global changes."""

    @functools.wraps(method)
    def wrapped(*args, **kwargs):
        with jax.numpy_dtype_promotion("standard"):
            return method(*args, **kwargs)

    return wrapped


class MjxState(eqx.Module):
    """qpos (nq,) and qvel (nv,) of an MJX model."""

    qpos: jax.Array
    qvel: jax.Array


class MjxModel(ProbeableModel, MechanicalModel):
    """A planar MuJoCo model through MJX (module docstring). Build with :func:`mjx_model`."""

    model: Any  # mujoco.mjx.Model
    site_ids: tuple[int, ...] = eqx.field(static=True)
    site_bodies: tuple[int, ...] = eqx.field(static=True)
    plane: tuple[int, int] = eqx.field(static=True, default=(0, 1))
    probe_steps: int = eqx.field(static=True, default=20)

    @property
    def n_sites(self) -> int:
        return len(self.site_ids)

    def _data(self, model, state: MjxState, activation):
        d = _mjx().make_data(model)
        d = d.replace(qpos=state.qpos, qvel=state.qvel)
        if model.nu:
            d = d.replace(ctrl=jnp.asarray(activation).reshape(model.nu))
        return d

    @_standard_promotion
    def _site_xy(self, qpos, site):
        d = _mjx().kinematics(self.model, _mjx().make_data(self.model).replace(qpos=qpos))
        ids = jnp.asarray(self.site_ids)
        return d.site_xpos[ids[site]][jnp.asarray(self.plane)]

    @_standard_promotion
    def _xfrc(self, d, load):
        """xfrc_applied (nbody, 6) of the site forces ``load`` (S, 2) at the sites' positions."""
        f3 = jnp.zeros((self.n_sites, 3), dtype=load.dtype).at[:, jnp.asarray(self.plane)].set(load)
        bodies = jnp.asarray(self.site_bodies)
        arm = d.site_xpos[jnp.asarray(self.site_ids)] - d.xipos[bodies]
        torque = jnp.cross(arm, f3)
        xfrc = jnp.zeros((self.model.nbody, 6), dtype=load.dtype)
        return xfrc.at[bodies, :3].add(f3).at[bodies, 3:].add(torque)

    # ProbeableModel
    def site_point(self, state: MjxState, site):
        return self._site_xy(state.qpos, site)

    @_standard_promotion
    def site_tangent(self, state: MjxState, site):
        d = _mjx().kinematics(self.model, _mjx().make_data(self.model).replace(qpos=state.qpos))
        ids = jnp.asarray(self.site_ids)
        axis = d.site_xmat[ids[site]][jnp.asarray(self.plane), 0]
        return axis / jnp.linalg.norm(axis)

    def zero_load(self):
        return jnp.zeros((self.n_sites, 2))

    def point_load(self, site, force):
        return self.zero_load().at[site].set(force)

    def _jacobian(self, qpos, site):
        return jax.jacfwd(lambda q: self._site_xy(q, site))(qpos)

    def static_site_force(self, state: MjxState, activation, load, site):
        tau = self.static_force_field(state, activation)
        return jnp.linalg.pinv(self._jacobian(state.qpos, site).T) @ tau

    @_standard_promotion
    def run(self, state: MjxState, activation, load, duration_s):
        model = self.model.tree_replace({"opt.timestep": duration_s / self.probe_steps})

        def step(d, _):
            d = _mjx().kinematics(model, d)
            return _mjx().step(model, d.replace(xfrc_applied=self._xfrc(d, load))), None

        d, _ = jax.lax.scan(step, self._data(model, state, activation), None, length=self.probe_steps)
        return MjxState(d.qpos, d.qvel)

    # MechanicalModel
    def configuration(self, state: MjxState):
        return state.qpos

    def at_rest(self, state: MjxState, q):
        return MjxState(q, jnp.zeros_like(state.qvel))

    @_standard_promotion
    def acceleration(self, state: MjxState, activation, load):
        d = _mjx().kinematics(self.model, self._data(self.model, state, activation))
        d = _mjx().forward(self.model, d.replace(xfrc_applied=self._xfrc(d, load)))
        return d.qacc

    @_standard_promotion
    def static_force_field(self, state: MjxState, activation):
        d = self._data(self.model, MjxState(state.qpos, jnp.zeros_like(state.qvel)), activation)
        d = _mjx().forward(self.model, d)
        return d.qfrc_passive + d.qfrc_actuator - d.qfrc_bias

    def generalised_force(self, state: MjxState, load):
        jac = jax.vmap(lambda s: self._jacobian(state.qpos, s))(jnp.arange(self.n_sites))
        return jnp.einsum("sij,si->j", jac, load)

    def free_coordinates(self) -> np.ndarray:
        return np.ones(self.model.nv, dtype=bool)


def mjx_model(xml: str, sites: tuple[str, ...], plane: tuple[int, int] = (0, 1),
              probe_steps: int = 20) -> MjxModel:
    """An :class:`MjxModel` of an MJCF text probed at the named sites."""
    import mujoco  # present wherever mujoco.mjx is

    _mjx()
    m = mujoco.MjModel.from_xml_string(xml)
    if m.nq != m.nv:
        raise ValueError(f"MjxModel needs hinge or slide joints only (nq = nv), got nq = {m.nq}, "
                         f"nv = {m.nv}")
    ids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, name) for name in sites]
    missing = [n for n, i in zip(sites, ids) if i < 0]
    if missing or not sites:
        raise ValueError(f"mjx_model: no site named {missing or '(none given)'} in the model")
    return MjxModel(_mjx().put_model(m), tuple(ids), tuple(int(m.site_bodyid[i]) for i in ids),
                    tuple(plane), probe_steps)
