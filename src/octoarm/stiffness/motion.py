"""Impedance-controlled motion: a co-contraction gain so that the stiffness follows a target (issue 17).

A reach is an activation schedule a_r(t) (e.g. a travelling wave,
:mod:`octoarm.sim.schedules`). The modulated reach multiplies every muscle's
activation by one co-contraction gain g(t) >= 0,

    a(t) = g(t) a_r(t)        (:class:`~octoarm.sim.schedules.CoContractionGain`),

piecewise-linear in time between knots t_i. Why a common gain: at a fixed
posture the static force along the constraint manifold is affine in the
activation, E a + e (:mod:`octoarm.stiffness.reachable`); with e = 0 (no
gravity, no passive force) g a holds the posture that a holds and the whole
relaxed 3x3 K scales by g exactly. So a gain changes the stiffness while
keeping the path, to the extent gravity and the passive forces allow.

Measures (:class:`StiffnessMeasure`, each of degree 1 in K): at a site, from
the exact relaxed impedance of :func:`~octoarm.stiffness.impedance.point_impedance`
(the relaxed limit at the state's configuration, velocities ignored),

* ``TANGENTIAL``: t^T K_t t (N/m), K_t the translational stiffness in the
  probe's convention (rotation free, mean nodal force), t the arm tangent at
  the site (:meth:`OctopusArmModel.site_tangent`): the paper's tangential
  stiffness;
* ``PERPENDICULAR``: n^T K_t n (N/m), n = t rotated by +90 deg;
* ``ROTATIONAL``: K_theta_theta (N m/rad).

Quasi-static design (:func:`quasi_static_gains`): at each knot t_i, treat the
arm as held at the static equilibrium q*(g a_r(t_i)) (Newton's method,
continued from the previous knot's posture) and solve the scalar equation

    m(q*(g a_r(t_i)), g a_r(t_i)) = m*_i

for g in (0, 1 / max a_r(t_i)] (so that a <= 1). Since m is nearly
proportional to g, the iteration is the secant method on log m against
log g, started from the scaling estimate g_1 = g_0 m*_i / m(g_0) (exact when
e = 0: then it converges in one step). It stops when ``abs(log(m / m*)) < tol``.

What the design neglects: the arm in motion is not at q*(a(t)). It lags
behind the quasi-static posture (inertia, water drag, the muscles' damping),
and the exact limit measured along the simulated run
(:func:`stiffness_along` on the trajectory) is that of the lagging
configuration, so the achieved profile misses the target while the arm moves
fast and meets it as the arm settles (``docs/impedance.md``).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

from octoarm.model import geometry
from octoarm.model.equilibrium import EquilibriumError, solve_equilibrium
from octoarm.model.params import ArmParams
from octoarm.model.posture import ArmState
from octoarm.runtime import require_x64
from octoarm.stiffness.impedance import point_impedance, probe_convention
from octoarm.stiffness.interface import OctopusArmModel


class StiffnessMeasure(enum.Enum):
    """The scalar stiffness a motion is designed for (module docstring): ``TANGENTIAL`` and
    ``PERPENDICULAR`` (N/m, probe convention), ``ROTATIONAL`` (N m/rad)."""

    TANGENTIAL = "tangential"
    PERPENDICULAR = "perpendicular"
    ROTATIONAL = "rotational"

    @property
    def units(self) -> str:
        """UDUNITS string of the measure."""
        return "N m rad-1" if self is StiffnessMeasure.ROTATIONAL else "N m-1"


def _measure_of(k3, tangent, measure: StiffnessMeasure) -> np.ndarray:
    """The measure from K (T, 3, 3) at one site and the arm tangent there (T, 2)."""
    k3 = np.asarray(k3)
    if measure is StiffnessMeasure.ROTATIONAL:
        return k3[:, 2, 2]
    kt = np.asarray(probe_convention(k3[:, :2, :2] - k3[:, :2, 2:] @ k3[:, 2:, :2]
                                     / k3[:, 2:, 2:]))
    t = np.asarray(tangent)
    if measure is StiffnessMeasure.PERPENDICULAR:
        t = np.stack([-t[:, 1], t[:, 0]], axis=1)
    return np.einsum("ti,tij,tj->t", t, kt, t)


def stiffness_along(
    params: ArmParams,
    positions,
    velocities,
    activations,
    site: int,
    measure: StiffnessMeasure,
) -> np.ndarray:
    """The measure at ``site`` (0..N-1) from the exact relaxed impedance at each of T states:
    ``positions``, ``velocities`` (T, N+1, 2, 2) m, m/s, ``activations`` (T, 3N+1). Returns
    (T,) in the measure's units; NaN where the relaxed limit is singular (a state whose
    static-force Hessian is not positive definite on the constraint manifold).

    Evaluated for every site (one compiled :func:`point_impedance` per arm size, shared with
    the studies and the reachable set) and the chosen one returned."""
    require_x64("stiffness_along")
    n = params.n_segments
    if not (isinstance(site, (int, np.integer)) and 0 <= site < n):
        raise ValueError(f"site must be an integer in 0..{n - 1}, got {site!r}")
    pos = jnp.asarray(positions, dtype=jnp.float64)
    imp = point_impedance(OctopusArmModel(params), ArmState(pos, jnp.asarray(velocities)),
                          jnp.asarray(activations), list(range(n)))
    tangent = np.asarray(geometry.boundary_tangents(pos))[:, site + 1]
    return _measure_of(imp.K[:, site], tangent, measure)


@dataclass(frozen=True)
class QuasiStaticGains:
    """The quasi-static design of a co-contraction gain (module docstring), per knot (K,):

    ``times_s`` s; ``gain`` (1); ``activation`` (K, 3N+1) = gain a_r; ``positions``
    (K, N+1, 2, 2) m: the held postures q*; ``target`` and ``achieved`` in the measure's units
    (the exact limit at the held posture); ``relative_error`` achieved / target - 1;
    ``at_bound`` (K,): the gain sits on a bound (g_max = 1 / max a_r, or ``min_gain``) with the
    target beyond it, i.e. outside what a common gain reaches; ``evaluations`` (K,)."""

    times_s: np.ndarray
    gain: np.ndarray
    activation: np.ndarray
    positions: np.ndarray
    target: np.ndarray
    achieved: np.ndarray
    relative_error: np.ndarray
    at_bound: np.ndarray
    evaluations: np.ndarray
    measure: StiffnessMeasure
    site: int


def quasi_static_gains(
    params: ArmParams,
    times_s,
    reach_activations,
    target,
    site: int,
    measure: StiffnessMeasure,
    initial_positions,
    *,
    min_gain: float = 0.05,
    tol: float = 1e-10,
    max_iter: int = 30,
) -> QuasiStaticGains:
    """Design the gain g_i at each knot ``times_s`` (K,) s for the reach's activations there,
    ``reach_activations`` (K, 3N+1), so that the measure at ``site`` at the held equilibrium
    of g_i a_r(t_i) equals ``target`` (K,) (units of ``measure``). ``initial_positions``
    ((N+1, 2, 2) m) starts Newton's method at the first knot; each knot starts from the last
    posture. ``min_gain`` > 0 and 1 / max a_r(t_i) bound the gain; ``tol`` on
    ``abs(log(m / m*))``. Raises :class:`~octoarm.model.equilibrium.EquilibriumError` naming the
    knot and gain where the arm holds no posture."""
    require_x64("quasi_static_gains")
    times = np.asarray(times_s, dtype=np.float64)
    acts = np.asarray(reach_activations, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    n_k = times.size
    if times.ndim != 1 or np.any(np.diff(times) <= 0):
        raise ValueError(f"times_s must be a 1-D strictly increasing array, got {times_s!r}")
    if acts.shape != (n_k, 3 * params.n_segments + 1):
        raise ValueError(f"reach_activations must have shape ({n_k}, {3 * params.n_segments + 1})"
                         f", got {acts.shape}")
    if target.shape != (n_k,) or not np.all(np.isfinite(target)) or np.any(target <= 0):
        raise ValueError(f"target must be {n_k} finite values > 0 ({measure.units}), got "
                         f"{target!r}")
    if np.any(acts < 0) or np.any(acts > 1) or np.any(acts.max(axis=1) <= 0):
        raise ValueError("reach_activations must lie in [0, 1], with some muscle active at "
                         "every knot")
    if not (isinstance(min_gain, float) and min_gain > 0):
        raise ValueError(f"min_gain must be a float > 0, got {min_gain!r}")
    pos = np.asarray(initial_positions, dtype=np.float64)

    def evaluate(g, a_r, start, i):
        a = g * a_r
        try:
            eq = solve_equilibrium(params, jnp.asarray(a), jnp.asarray(start))
        except EquilibriumError as err:
            raise EquilibriumError(
                f"quasi_static_gains: at knot {i} (t = {times[i]:g} s) the arm holds no static "
                f"equilibrium at gain {g:.6g} ({err}); raise min_gain or the target") from None
        p = np.asarray(eq.positions)
        m = float(stiffness_along(params, p[None], np.zeros_like(p)[None], a[None], site,
                                  measure)[0])
        if not (np.isfinite(m) and m > 0):
            raise EquilibriumError(f"quasi_static_gains: at knot {i} (t = {times[i]:g} s), gain "
                                   f"{g:.6g}: the held posture has no positive {measure.value} "
                                   f"stiffness ({m})")
        return m, p

    out = {k: [] for k in ("gain", "positions", "achieved", "at_bound", "evaluations")}
    g_prev = 1.0
    for i in range(n_k):
        g_max = 1.0 / acts[i].max()
        lo, hi = np.log(min_gain), np.log(g_max)
        u0 = float(np.clip(np.log(g_prev), lo, hi))
        m0, p0 = evaluate(np.exp(u0), acts[i], pos, i)
        f0 = np.log(m0 / target[i])
        u, f, m, p, evals = u0, f0, m0, p0, 1
        if abs(f0) >= tol:
            u1 = float(np.clip(u0 - f0, lo, hi))  # the scaling step: m proportional to g
            while evals < max_iter:
                if u1 == u:  # pinned on a bound, the target beyond it
                    break
                m1, p1 = evaluate(np.exp(u1), acts[i], p, i)
                evals += 1
                f1 = np.log(m1 / target[i])
                u_prev, f_prev = u, f
                u, f, m, p = u1, f1, m1, p1
                if abs(f1) < tol:
                    break
                slope = (f1 - f_prev) / (u - u_prev)
                u1 = float(np.clip(u - f1 / slope, lo, hi)) if slope != 0 else u
        bound = abs(f) >= tol and (u <= lo or u >= hi)
        out["gain"].append(np.exp(u))
        out["positions"].append(p)
        out["achieved"].append(m)
        out["at_bound"].append(bool(bound))
        out["evaluations"].append(evals)
        pos, g_prev = p, np.exp(u)
    gain = np.asarray(out["gain"])
    achieved = np.asarray(out["achieved"])
    return QuasiStaticGains(
        times_s=times, gain=gain, activation=gain[:, None] * acts,
        positions=np.stack(out["positions"]), target=target, achieved=achieved,
        relative_error=achieved / target - 1.0, at_bound=np.asarray(out["at_bound"]),
        evaluations=np.asarray(out["evaluations"]), measure=measure, site=int(site))
