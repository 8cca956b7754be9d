"""MuJoCo models probed on the host (issue 18; needs the ``mujoco`` extra).

A :class:`MujocoModel` wraps an MJCF model whose probe sites are MuJoCo
sites moving in a plane (world axes ``plane``, x and y by default) and whose
degrees of freedom are hinge or slide joints (nq = nv: the configuration is
qpos itself). It implements :class:`~octoarm.stiffness.host.HostProbeable`
and :class:`~octoarm.stiffness.host.HostMechanics`.

* State: :class:`MujocoState` (qpos, qvel, act); activation: ``ctrl`` (nu,).
* Push: the force F (in the plane) on the site's body through
  ``xfrc_applied``, with the torque (p_site - p_com) x F that moves it from
  the body's centre of mass (where MuJoCo applies it) to the site, refreshed
  every step between ``mj_step1`` and ``mj_step2`` so that it acts at the
  site's current position.
* Static site force: the generalised forces that do not depend on velocity,
  tau_s = qfrc_passive + qfrc_actuator - qfrc_bias evaluated at zero
  velocity (joint springs, actuator forces at zero velocity, gravity; the
  joint dampers, Coriolis and centrifugal terms vanish there; constraint
  forces such as joint limits and contacts are not included), mapped to the
  site through its Jacobian: J^T F = tau_s, F = pinv(J^T) tau_s (exact when
  J, 2 x nv, is square and regular; the least-norm force otherwise).
* The run: ``round(duration_s / timestep)`` fixed steps of the model's own
  integrator (Euler or implicit: ``mj_step1``/``mj_step2`` do not support
  RK4), identical for every copy.

For a two-link arm with joint stiffness Kq this gives the classical hand
stiffness K = J^-T (Kq + K_g) J^-1, with K_g = -d(J^T W)/dq the geometric
stiffness of the loads W (zero at an unloaded equilibrium);
``examples/mujoco_two_link.py`` and ``tests/test_adapters_mujoco.py``
check it.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from octoarm.stiffness.host import Push


def _mujoco():
    """The ``mujoco`` module, imported on first use (importing this module needs no MuJoCo)."""
    try:
        import mujoco
    except ImportError as exc:  # pragma: no cover - depends on the installation
        raise ImportError("octoarm.adapters.mujoco needs MuJoCo: pip install "
                          "'octoarm[mujoco]'") from exc
    return mujoco

#: One MjModel and MjData per MJCF text and process: built on first use, so that a model pickles
#: as its text and each worker of a process pool builds its own copy once.
_COMPILED: dict[str, tuple[object, object]] = {}


def compiled(xml: str):
    """(MjModel, MjData) of an MJCF text, cached per process."""
    if xml not in _COMPILED:
        model = _mujoco().MjModel.from_xml_string(xml)
        _COMPILED[xml] = (model, _mujoco().MjData(model))
    return _COMPILED[xml]


@dataclasses.dataclass(frozen=True)
class MujocoState:
    """A saved MuJoCo state: qpos (nq,), qvel (nv,), act (na,) in the model's units."""

    qpos: np.ndarray
    qvel: np.ndarray
    act: np.ndarray


@dataclasses.dataclass(frozen=True, eq=False)
class MujocoModel:
    """A MuJoCo model probed at the named sites (module docstring).

    ``xml``: MJCF text; ``sites``: names of its probe sites, in site order;
    ``plane``: the two world axes of the probe plane (default x, y).
    """

    xml: str
    sites: tuple[str, ...]
    plane: tuple[int, int] = (0, 1)

    def __post_init__(self):
        m, _ = compiled(self.xml)
        if m.nq != m.nv:
            raise ValueError(f"MujocoModel needs hinge or slide joints only (nq = nv), got nq = "
                             f"{m.nq}, nv = {m.nv}")
        mj = _mujoco()
        ids = [mj.mj_name2id(m, mj.mjtObj.mjOBJ_SITE, name) for name in self.sites]
        missing = [n for n, i in zip(self.sites, ids) if i < 0]
        if missing or not self.sites:
            raise ValueError(f"MujocoModel: no site named {missing or '(none given)'} in the model")
        if len(set(self.plane)) != 2 or not set(self.plane) <= {0, 1, 2}:
            raise ValueError(f"plane must be two distinct world axes of 0, 1, 2, got {self.plane!r}")
        object.__setattr__(self, "_site_ids", tuple(ids))

    def _compiled(self):
        return compiled(self.xml)

    @property
    def timestep_s(self) -> float:
        """The model's time step (s)."""
        return float(self._compiled()[0].opt.timestep)

    @property
    def n_sites(self) -> int:
        return len(self.sites)

    def initial_state(self, qpos=None) -> MujocoState:
        """The model's reference state, or ``qpos`` at rest (zero velocities, activations)."""
        m, _ = self._compiled()
        q = m.qpos0.copy() if qpos is None else np.asarray(qpos, dtype=np.float64)
        return MujocoState(q, np.zeros(m.nv), np.zeros(m.na))

    def _load(self, state: MujocoState, activation, velocities: bool = True):
        m, d = self._compiled()
        _mujoco().mj_resetData(m, d)
        d.qpos[:] = state.qpos
        d.qvel[:] = state.qvel if velocities else 0.0
        d.act[:] = state.act
        if m.nu:
            d.ctrl[:] = np.asarray(activation, dtype=np.float64).reshape(m.nu)
        return m, d

    def _force3(self, push: Push) -> np.ndarray:
        f = np.zeros(3)
        f[list(self.plane)] = push.force
        return f

    def run(self, state: MujocoState, activation, push: Push | None, duration_s: float):
        m, d = self._load(state, activation)
        n_steps = round(duration_s / m.opt.timestep)
        if n_steps < 1 or abs(n_steps * m.opt.timestep - duration_s) > 1e-9 * duration_s:
            raise ValueError(f"probe duration {duration_s!r} s is not a whole number of MuJoCo "
                             f"time steps ({m.opt.timestep!r} s)")
        step1, step2 = _mujoco().mj_step1, _mujoco().mj_step2
        if push is None:  # the same split step as the pushed copies, so they differ by the push only
            for _ in range(n_steps):
                step1(m, d)
                step2(m, d)
            return MujocoState(d.qpos.copy(), d.qvel.copy(), d.act.copy())
        site = self._site_ids[push.site]
        body = int(m.site_bodyid[site])
        fx, fy, fz = (float(v) for v in self._force3(push))
        xfrc, p_site, p_com = d.xfrc_applied[body], d.site_xpos[site], d.xipos[body]
        xfrc[:3] = fx, fy, fz
        for _ in range(n_steps):
            step1(m, d)  # positions and velocities: site_xpos, xipos of this step
            # torque (p_site - p_com) x F, written out (np.cross costs more than the step)
            ax, ay, az = p_site[0] - p_com[0], p_site[1] - p_com[1], p_site[2] - p_com[2]
            xfrc[3], xfrc[4], xfrc[5] = ay * fz - az * fy, az * fx - ax * fz, ax * fy - ay * fx
            step2(m, d)
        return MujocoState(d.qpos.copy(), d.qvel.copy(), d.act.copy())

    def site_point(self, state: MujocoState, site: int) -> np.ndarray:
        m, d = self._load(state, np.zeros(self._compiled()[0].nu))
        _mujoco().mj_kinematics(m, d)
        return d.site_xpos[self._site_ids[site], list(self.plane)].copy()

    def site_tangent(self, state: MujocoState, site: int) -> np.ndarray:
        """The site frame's local x axis in the plane, normalised."""
        m, d = self._load(state, np.zeros(self._compiled()[0].nu))
        _mujoco().mj_kinematics(m, d)
        axis = d.site_xmat[self._site_ids[site]].reshape(3, 3)[list(self.plane), 0]
        return axis / np.linalg.norm(axis)

    def _jacobian(self, m, d, site: int) -> np.ndarray:
        jacp = np.zeros((3, m.nv))
        _mujoco().mj_jacSite(m, d, jacp, None, self._site_ids[site])
        return jacp[list(self.plane)]

    def static_generalised_force(self, state: MujocoState, activation) -> np.ndarray:
        """tau_s (nv,): qfrc_passive + qfrc_actuator - qfrc_bias at zero velocity (N, N m)."""
        m, d = self._load(state, activation, velocities=False)
        _mujoco().mj_forward(m, d)
        return d.qfrc_passive + d.qfrc_actuator - d.qfrc_bias

    def static_site_force(self, state: MujocoState, activation, site: int) -> np.ndarray:
        tau = self.static_generalised_force(state, activation)
        m, d = self._compiled()  # kinematics of the same state, from the forward pass above
        return np.linalg.lstsq(self._jacobian(m, d, site).T, tau, rcond=None)[0]

    # HostMechanics
    def configuration(self, state: MujocoState) -> np.ndarray:
        return state.qpos.copy()

    def at_rest(self, state: MujocoState, q) -> MujocoState:
        return MujocoState(np.asarray(q, dtype=np.float64).copy(), np.zeros_like(state.qvel),
                           state.act.copy())

    def static_force_field(self, state: MujocoState, activation) -> np.ndarray:
        return self.static_generalised_force(state, activation)

    def generalised_force(self, state: MujocoState, site: int, force) -> np.ndarray:
        m, d = self._load(state, np.zeros(self._compiled()[0].nu))
        _mujoco().mj_kinematics(m, d)
        _mujoco().mj_comPos(m, d)
        return self._jacobian(m, d, site).T @ np.asarray(force, dtype=np.float64)

    def free_coordinates(self) -> np.ndarray:
        return np.ones(self._compiled()[0].nv, dtype=bool)
