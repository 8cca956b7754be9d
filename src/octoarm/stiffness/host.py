"""Probing simulators that are not JAX: a host-side model protocol and its driver (issue 18).

Held et al. (2012) say their perturbation method "can be applied to any
motion for any dynamic model". The JAX engine (:mod:`octoarm.stiffness.probe`)
needs a model written as pure, ``vmap``-able JAX (``ProbeableModel``); the
simulators of the field (PyElastica, MuJoCo, SOFA) are NumPy, Numba or C.
This module probes them on the host, one simulator run at a time.

The protocol (:class:`HostProbeable`, NumPy arrays)
---------------------------------------------------
A *state* is a picklable value the adapter saves and restores (its
simulator's positions, velocities, directors, ...); an *activation* is its
control input u, held constant during a probe; sites are 0..n_sites-1.

* ``run(state, activation, push, duration_s) -> state``: restore ``state``,
  hold ``activation`` and the :class:`Push` (``None``: unpushed), advance
  ``duration_s`` and save the end state. Deterministic, with the same fixed
  steps for every copy (so pushed-minus-unpushed differences are smooth in
  the force; ``docs/probe_your_model.md``, rule 1);
* ``site_point(state, site) -> (2,)`` m and ``site_tangent(state, site) -> (2,)``;
* ``static_site_force(state, activation, site) -> (2,)`` N: the body's own
  static (restoring) force at the site, STIFFNESS.md 1: no damping, drag or
  other velocity-dependent force, and not the applied push.

The driver (:func:`probe_host`)
-------------------------------
For every time t0 (a saved state of the nominal run) it runs one unpushed
copy (shared by every site, as in the JAX engine) and, for every site, the
``n_directions`` pushed copies at angles 2 pi k / n, and returns the same
:class:`~octoarm.stiffness.probe.ProbeResult` as the JAX engine:
dx_k = x_per,k - x_unp and dF_k = F_per,k - F_unp at the end of the interval,
so :func:`~octoarm.stiffness.probe.stiffness_field`, the fit, the ellipse
metrics, the datasets and figures work unchanged.

The work items (one unpushed task per time, one task of ``n_directions``
pushed runs per (time, site)) are plain picklable calls of module-level
functions, submitted to a :class:`concurrent.futures.Executor`: serial in
this process by default (:class:`SerialExecutor`), a
``ProcessPoolExecutor`` for local cores, or a Dask
``Client.get_executor()`` for a cluster. Only ``submit`` and
``Future.result`` are used.

Exact limits of a host model (:func:`host_relaxed_limit`)
---------------------------------------------------------
A host model that also exposes its statics (:class:`HostMechanics`:
generalised coordinates q without constraints, the configuration-only static
force Phi(q) on every coordinate, and the generalised force of a push, J^T F)
gets the relaxed limit of :mod:`octoarm.stiffness.limits`:
H = -dPhi/dq on the free coordinates, H dq = J^T F, dx = S dq,
dF = (dF_site/dq) dq and K_rel = -dF dx^-1, not symmetrised. The derivatives
are central finite differences of the host model with step ``step`` (in the
units of q, default :data:`DEFAULT_FD_STEP`): truncation error
``O(step^2 |Phi'''|)``, round-off ``O(eps |Phi| / step)``.
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
from collections.abc import Sequence
from typing import Any, Protocol, runtime_checkable

import jax.numpy as jnp
import numpy as np

from octoarm.progress import ProgressBar
from octoarm.runtime import require_x64
from octoarm.stiffness.limits import DEFAULT_RCOND, RelaxedLimit
from octoarm.stiffness.probe import (
    ProbeResult,
    ProbeSettings,
    ProbeUnstable,
    StiffnessField,
    check_sites,
    probe_forces,
    stiffness_field,
)

# Central-difference step of host_relaxed_limit, in the units of q (m, rad): for coordinates of
# order 0.1-1 and forces of order 1 N the truncation (~step^2 = 1e-12) and round-off
# (~2e-16 / step = 2e-10) errors stay near 1e-10 relative.
DEFAULT_FD_STEP = 1e-6


@dataclasses.dataclass(frozen=True)
class Push:
    """A probe push: constant force ``force_n`` (2,) N at probe site ``site``."""

    site: int
    force_n: tuple[float, float]

    def __post_init__(self):
        f = np.asarray(self.force_n, dtype=np.float64)
        if f.shape != (2,) or not np.isfinite(f).all():
            raise ValueError(f"Push.force_n must be two finite numbers (N), got {self.force_n!r}")
        object.__setattr__(self, "force_n", (float(f[0]), float(f[1])))

    @property
    def force(self) -> np.ndarray:
        """The force as a (2,) array (N)."""
        return np.asarray(self.force_n, dtype=np.float64)


@runtime_checkable
class HostProbeable(Protocol):
    """A simulator probed on the host (module docstring). States and activations are picklable."""

    @property
    def n_sites(self) -> int:
        """Number of probe sites."""

    def run(self, state: Any, activation: Any, push: Push | None, duration_s: float) -> Any:
        """State after ``duration_s`` (s) from ``state`` with the activation and push held."""

    def site_point(self, state: Any, site: int) -> np.ndarray:
        """Position (2,) m of probe site ``site``."""

    def site_tangent(self, state: Any, site: int) -> np.ndarray:
        """Unit tangent (2,) of the body at ``site``."""

    def static_site_force(self, state: Any, activation: Any, site: int) -> np.ndarray:
        """Static force (2,) N at ``site`` (STIFFNESS.md 1; not the push)."""


@runtime_checkable
class HostMechanics(Protocol):
    """The statics of a host model, for :func:`host_relaxed_limit` (n unconstrained coordinates)."""

    def configuration(self, state: Any) -> np.ndarray:
        """Generalised coordinates q (n,) of ``state`` (m, rad)."""

    def at_rest(self, state: Any, q: np.ndarray) -> Any:
        """A state like ``state`` with coordinates ``q`` and zero velocities."""

    def static_force_field(self, state: Any, activation: Any) -> np.ndarray:
        """Configuration-only static generalised force (n,) on every coordinate (N, N m)."""

    def generalised_force(self, state: Any, site: int, force: np.ndarray) -> np.ndarray:
        """A push ``force`` (2,) N at ``site`` as a generalised force (n,): J(q)^T F."""

    def free_coordinates(self) -> np.ndarray:
        """Boolean mask (n,) of the coordinates that are not clamped."""


class SerialExecutor(cf.Executor):
    """An executor that runs each call at ``submit``, in this process (the driver's default)."""

    def submit(self, fn, /, *args, **kwargs) -> cf.Future:
        """Run ``fn(*args, **kwargs)`` now; return a Future holding its result or its exception."""
        future: cf.Future = cf.Future()
        try:
            future.set_result(fn(*args, **kwargs))
        except BaseException as exc:  # noqa: BLE001 - handed to the caller through the future
            future.set_exception(exc)
        return future


def unpushed_task(model: HostProbeable, state, activation, sites: tuple[int, ...], duration_s: float):
    """One time's unpushed run: (x_unp, F_unp, point0, tangent0), each (S, 2)."""
    end = model.run(state, activation, None, duration_s)
    return (
        np.stack([np.asarray(model.site_point(end, s), dtype=np.float64) for s in sites]),
        np.stack([np.asarray(model.static_site_force(end, activation, s), dtype=np.float64)
                  for s in sites]),
        np.stack([np.asarray(model.site_point(state, s), dtype=np.float64) for s in sites]),
        np.stack([np.asarray(model.site_tangent(state, s), dtype=np.float64) for s in sites]),
    )


def pushed_task(model: HostProbeable, state, activation, site: int, forces: np.ndarray,
                duration_s: float):
    """One (time, site): the pushed runs, one per force (D, 2) N: (x_per, F_per), each (D, 2)."""
    xs, fs = [], []
    for f in np.asarray(forces, dtype=np.float64):
        end = model.run(state, activation, Push(int(site), (float(f[0]), float(f[1]))), duration_s)
        xs.append(np.asarray(model.site_point(end, site), dtype=np.float64))
        fs.append(np.asarray(model.static_site_force(end, activation, site), dtype=np.float64))
    return np.stack(xs), np.stack(fs)


def _result(future: cf.Future, where: str):
    try:
        return future.result()
    except Exception as exc:
        exc.add_note(f"in the host probe run {where}")
        raise


def probe_host(
    model: HostProbeable,
    states: Sequence,
    activations: Sequence,
    sites,
    settings: ProbeSettings = ProbeSettings(),
    *,
    executor: cf.Executor | None = None,
    progress: bool = False,
) -> ProbeResult:
    """Run every probe of a host model at T saved states and the given sites (module docstring).

    ``states`` and ``activations``: sequences of length T (the model's saved
    states at the probe times t0 and the activations u(t0)); ``sites``:
    integer site indices (S,). ``settings``: force (N), interval (s) and
    number of directions, as for the JAX engine (``chunk_size`` unused).
    ``executor``: where the runs go (default :class:`SerialExecutor`).
    Returns a :class:`ProbeResult` with one static-force definition (V = 1).
    Raises :class:`ProbeUnstable` where a run ends non-finite.
    """
    require_x64("probe_host")
    if not isinstance(model, HostProbeable):
        raise TypeError(f"{type(model).__name__} does not implement HostProbeable (run, "
                        "site_point, site_tangent, static_site_force, n_sites)")
    states, activations = list(states), list(activations)
    if len(states) != len(activations):
        raise ValueError(f"{len(states)} states but {len(activations)} activations: one each per time")
    if not states:
        raise ValueError("no probe times: states is empty")
    sites_np = check_sites(model, sites)
    site_tuple = tuple(int(s) for s in sites_np)
    forces = np.asarray(probe_forces(settings.force_n, settings.n_directions))
    duration = float(settings.interval_s)
    ex = SerialExecutor() if executor is None else executor
    unpushed = [ex.submit(unpushed_task, model, st, act, site_tuple, duration)
                for st, act in zip(states, activations)]
    pushed = [[ex.submit(pushed_task, model, st, act, s, forces, duration) for s in site_tuple]
              for st, act in zip(states, activations)]
    n_t, n_s, n_d = len(states), len(site_tuple), forces.shape[0]
    dx = np.empty((n_t, n_s, n_d, 2))
    dF = np.empty((n_t, n_s, n_d, 2))
    point = np.empty((n_t, n_s, 2))
    tangent = np.empty((n_t, n_s, 2))
    with ProgressBar(total=n_t * n_s, unit="site", delay=3.0, disable=not progress) as bar:
        for ti in range(n_t):
            x_unp, f_unp, point[ti], tangent[ti] = _result(unpushed[ti], f"at time index {ti} (unpushed)")
            for si, s in enumerate(site_tuple):
                x_per, f_per = _result(pushed[ti][si], f"at time index {ti}, site {s}")
                dx[ti, si] = x_per - x_unp[si]
                dF[ti, si] = f_per - f_unp[si]
                bar.update(1)
    bad = ~(np.isfinite(dx).all(axis=-1) & np.isfinite(dF).all(axis=-1))
    if bad.any():
        ti, si, di = (int(v) for v in np.argwhere(bad)[0])
        raise ProbeUnstable(
            f"{int(bad.sum())} host probe runs went unstable (non-finite), the first at time index "
            f"{ti}, site {site_tuple[si]}, direction {di}; use a smaller time step in the "
            f"simulator or a shorter or gentler probe",
            time_index=ti, site=site_tuple[si],
        )
    return ProbeResult.from_arrays(dx, dF, point, tangent, forces)


def measure_host_stiffness(
    model: HostProbeable,
    states: Sequence,
    activations: Sequence,
    sites,
    settings: ProbeSettings = ProbeSettings(),
    *,
    executor: cf.Executor | None = None,
    progress: bool = False,
) -> StiffnessField:
    """Probe a host model and fit: the paper's stiffness at every (time, site) (:func:`probe_host`)."""
    return stiffness_field(probe_host(model, states, activations, sites, settings,
                                      executor=executor, progress=progress))


def _central(fn, x0: np.ndarray, direction: np.ndarray, step: float) -> np.ndarray:
    """Directional derivative D fn(x0) . direction by a central difference whose largest
    coordinate step is ``step``."""
    scale = float(np.max(np.abs(direction)))
    if scale == 0.0:
        return np.zeros_like(np.asarray(fn(x0), dtype=np.float64))
    h = step / scale
    return (np.asarray(fn(x0 + h * direction)) - np.asarray(fn(x0 - h * direction))) / (2.0 * h)


def _relaxed_one(model, mech, state, activation, sites, step, rcond):
    q0 = np.asarray(mech.configuration(state), dtype=np.float64)
    free = np.flatnonzero(np.asarray(mech.free_coordinates(), dtype=bool))
    if free.size == 0:
        raise ValueError(f"{type(mech).__name__}.free_coordinates() frees no coordinate")

    def full(q_free):
        q = q0.copy()
        q[free] = q_free
        return q

    def phi(q_free):
        return np.asarray(mech.static_force_field(mech.at_rest(state, full(q_free)), activation),
                          dtype=np.float64)[free]

    m = free.size
    qf0 = q0[free]
    eye = np.eye(m)
    jac = np.stack([_central(phi, qf0, eye[j], step) for j in range(m)], axis=1)
    h = -jac
    lam = np.linalg.eigvalsh(0.5 * (h + h.T))
    singular = bool(lam[0] <= rcond * np.max(np.abs(lam)))
    n_s = len(sites)
    k = np.full((n_s, 1, 2, 2), np.nan)
    comp = np.full((n_s, 2, 2), np.nan)
    if not singular:
        for si, s in enumerate(sites):
            b = np.stack([np.asarray(mech.generalised_force(state, s, e), dtype=np.float64)[free]
                          for e in np.eye(2)], axis=1)
            dq = np.linalg.solve(h, b)  # (m, 2), H with its antisymmetric part

            def outputs(q_free, s=s):
                st = mech.at_rest(state, full(q_free))
                return np.concatenate([np.asarray(model.site_point(st, s), dtype=np.float64),
                                       np.asarray(model.static_site_force(st, activation, s),
                                                  dtype=np.float64)])

            cols = np.stack([_central(outputs, qf0, dq[:, c], step) for c in range(2)],
                            axis=1)  # (4, 2): d(point, force)/dF, force along x then y
            comp[si] = cols[:2]
            k[si, 0] = -cols[2:] @ np.linalg.inv(cols[:2])
    h_norm = np.linalg.norm(h)
    h_anti = np.linalg.norm(0.5 * (h - h.T)) / h_norm if h_norm > 0 else 0.0
    k_norm = np.linalg.norm(k, axis=(-1, -2))
    k_anti = np.abs(k[..., 0, 1] - k[..., 1, 0]) / np.sqrt(2.0) / np.where(k_norm > 0, k_norm, 1.0)
    return k, comp, np.full(n_s, singular), lam[0] > 0, lam, h_anti, k_anti, np.max(np.abs(phi(qf0)))


def host_relaxed_limit(
    model: HostProbeable,
    states: Sequence,
    activations: Sequence,
    sites,
    *,
    step: float = DEFAULT_FD_STEP,
    rcond: float = DEFAULT_RCOND,
) -> RelaxedLimit:
    """The relaxed limit (the rest of the body in static equilibrium) of a host model, by finite
    differences (module docstring). ``model`` must also implement :class:`HostMechanics`.

    ``states``, ``activations``: sequences of length T; ``sites``: (S,)
    indices; ``step``: central-difference step in the units of q;
    ``rcond``: as :func:`octoarm.stiffness.limits.relaxed_limit`. Returns
    the JAX limits' :class:`RelaxedLimit` (one static-force definition, V = 1).
    """
    require_x64("host_relaxed_limit")
    if not isinstance(model, HostMechanics):
        raise TypeError(f"{type(model).__name__} exposes no statics: implement HostMechanics "
                        "(configuration, at_rest, static_force_field, generalised_force, "
                        "free_coordinates) for host_relaxed_limit")
    if not (isinstance(step, float) and step > 0.0 and np.isfinite(step)):
        raise ValueError(f"step must be a finite float > 0 (units of q), got {step!r}")
    if not (isinstance(rcond, float) and 0.0 < rcond < 1.0):
        raise ValueError(f"rcond must be a float in (0, 1), got {rcond!r}")
    states, activations = list(states), list(activations)
    if len(states) != len(activations) or not states:
        raise ValueError(f"need one activation per state, got {len(states)} states and "
                         f"{len(activations)} activations")
    sites_t = tuple(int(s) for s in check_sites(model, sites))
    outs = [_relaxed_one(model, model, st, act, sites_t, step, rcond)
            for st, act in zip(states, activations)]
    k, comp, sing, stable, lam, h_anti, k_anti, eq_res = (
        jnp.asarray(np.stack([o[i] for o in outs])) for i in range(8))
    return RelaxedLimit(k, comp, sing, stable, lam, h_anti, k_anti, eq_res)
