"""How fast small differences grow along a simulated motion: finite-time Lyapunov exponents.

The reach amplifies tiny differences (issue 22): two runs that differ at rounding level can be
centimetres apart at the tip half-way through the reach and agree again at its end. This
module measures that from the tangent linear model. Along a stored trajectory ``y(t)`` (node
positions and velocities), a small difference obeys ``d'(t) = A(t) d(t)`` with ``A`` the exact
Jacobian of the arm's first-order equations (``[[0, I], [dqdd/dq, dqdd/dqd]]``, from
:func:`octoarm.model.jacobian.acceleration_jacobian`). Over each output interval the
propagator is taken as ``expm(A(t_mid) dt)`` at the interval's midpoint (state and activation
averaged over its ends: the exponential midpoint rule, second order in ``dt``), and the
leading ``k`` directions are carried with repeated QR factorisations (Benettin et al. 1980):
``log |R_ii| / dt`` is the i-th local growth rate of the interval, and their running mean
from the start is the finite-time Lyapunov exponent.

Differences are measured in a weighted norm: positions in units of ``position_scale_m`` and
velocities in units of ``velocity_scale_m_s`` (by default the integrator's absolute
tolerances, 1e-9 m and 1e-7 m/s, MODEL.md 8), so a unit difference is one the integrator
treats as just resolved. Exponents over long times do not depend on the weights; finite-time
ones do, slightly. Clamped base nodes (zero inverse mass) are left out: they cannot move.

:func:`lyapunov_spectrum` is the general part (any sequence of propagators);
:func:`trajectory_growth` applies it to an arm :class:`~octoarm.sim.simulate.Trajectory`.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from octoarm.runtime import kernel
from octoarm.batching import apply_in_chunks
from octoarm.model.jacobian import acceleration_jacobian
from octoarm.sim.simulate import POSITION_ATOL_M, VELOCITY_ATOL_M_S

__all__ = ["GrowthRates", "lyapunov_spectrum", "trajectory_growth", "tangent_propagators"]


class GrowthRates(NamedTuple):
    """Growth rates of small differences along a trajectory (NumPy arrays).

    Shapes: K output intervals, k exponents, N + 1 boundaries.
    """

    #: (K,) s, the midpoint of each output interval.
    times_s: np.ndarray
    #: (K, k) 1/s, the local growth rate of each direction over each interval, largest first.
    local_rate_per_s: np.ndarray
    #: (K, k) 1/s, the finite-time Lyapunov exponents from the start to the end of each interval.
    ftle_per_s: np.ndarray
    #: (K, N + 1), the share of the leading direction's squared weighted norm at each boundary
    #: (its two nodes, positions and velocities), after each interval; rows sum to 1.
    leading_share: np.ndarray
    #: (K,) 1/s, the largest real part of the eigenvalues of A at each interval's midpoint:
    #: the growth rate the frozen linearisation would give.
    max_real_eigenvalue_per_s: np.ndarray


def _start_basis(n: int, k: int, seed: int) -> np.ndarray:
    """k orthonormal columns in R^n, from a fixed-seed Gaussian (not an invariant subspace)."""
    q, _ = np.linalg.qr(np.random.default_rng(seed).standard_normal((n, k)))
    return q


def lyapunov_spectrum(propagators, dt_s, n_exponents: int, *, seed: int = 0):
    """Local growth rates and the directions they act on, by repeated QR.

    ``propagators``: (K, n, n), the map of a small difference over each of K intervals;
    ``dt_s``: (K,) s, the interval lengths (positive). Returns ``(local_rate_per_s (K, k),
    directions (K, n, k))``: after interval j, ``log |R_ii| / dt_j`` and the orthonormal
    directions Q (the first the direction of fastest growth from the start).
    """
    m = np.asarray(propagators, dtype=np.float64)
    dt = np.broadcast_to(np.asarray(dt_s, dtype=np.float64), m.shape[:1])
    if m.ndim != 3 or m.shape[1] != m.shape[2]:
        raise ValueError(f"propagators must be (K, n, n), got shape {m.shape}")
    if not 1 <= n_exponents <= m.shape[1]:
        raise ValueError(f"n_exponents must be in 1..{m.shape[1]}, got {n_exponents}")
    if np.any(~(dt > 0)):
        raise ValueError("dt_s must be positive and finite")
    if not np.all(np.isfinite(m)):
        raise ValueError("propagators contain non-finite values (an unstable linearisation?)")
    q = _start_basis(m.shape[1], n_exponents, seed)
    rates = np.empty((m.shape[0], n_exponents))
    directions = np.empty((m.shape[0], m.shape[1], n_exponents))
    for j in range(m.shape[0]):
        q, r = np.linalg.qr(m[j] @ q)
        d = np.abs(np.diagonal(r))
        if np.any(d == 0):
            raise ValueError(f"interval {j}: a propagator maps a direction to zero")
        q = q * np.sign(np.diagonal(r))  # a continuous choice of signs
        rates[j] = np.log(d) / dt[j]
        directions[j] = q
    # the QR order is not sorted by rate within an interval; the exponents are (over time)
    return rates, directions


def _free_dofs(params) -> np.ndarray:
    """Indices of the flattened state (positions, then velocities) of the nodes that can move."""
    inv = np.asarray(params.inverse_mass)  # (N+1, 2): 0 at clamped base nodes
    movable = np.repeat((inv != 0).ravel(), 2)  # each node's x and y
    pos = np.flatnonzero(movable)
    return np.concatenate([pos, pos + movable.size])


@kernel
def _propagators(params, q, v, a, dt, ext, free, w):
    """The batched propagators and scaled Jacobians (one compilation per arm size and chunk)."""
    n = q.shape[-3] * 4

    def one(q, v, a, dt):
        jac = acceleration_jacobian(params, q, v, a, ext)  # (n, 2n)
        full = jnp.concatenate([jnp.eye(n, 2 * n, k=n, dtype=jac.dtype), jac], axis=0)
        scaled = full[jnp.ix_(free, free)] * (w[None, :] / w[:, None])  # diag(1/w) A diag(w)
        return jax.scipy.linalg.expm(scaled * dt), scaled

    return jax.vmap(one)(q, v, a, dt)


def tangent_propagators(params, positions, velocities, activations, dt_s, *, external=None,
                        weights=None, chunk: int = 16):
    """``expm(A dt)`` in weighted coordinates at each given state (midpoints), and A's spectrum.

    ``positions``, ``velocities``: (K, N+1, 2, 2) m and m/s; ``activations``: (K, 3N+1);
    ``dt_s``: (K,) s; ``weights``: (2n,) the unit of each state component (default: the
    integrator's absolute tolerances). Returns ``(propagators (K, f, f), max_real_eig (K,),
    free (f,))`` over the ``f`` components that can move (``free`` their flat indices).
    """
    n = int(np.prod(params.rest_positions.shape))
    free = _free_dofs(params)
    if weights is None:
        weights = np.concatenate([np.full(n, POSITION_ATOL_M), np.full(n, VELOCITY_ATOL_M_S)])
    w = jnp.asarray(np.asarray(weights, dtype=np.float64)[free])
    ext = jnp.zeros(params.rest_positions.shape) if external is None else jnp.asarray(external)
    free_j = jnp.asarray(free)
    props, scaled = apply_in_chunks(
        lambda q, v, a, dt: _propagators(params, q, v, a, dt, ext, free_j, w),
        (positions, velocities, activations, np.asarray(dt_s, dtype=np.float64)),
        (3, 3, 1, 0), chunk)
    scaled = np.asarray(scaled)
    max_real = np.array([np.linalg.eigvals(s).real.max() for s in scaled])
    return np.asarray(props), max_real, free


def trajectory_growth(params, trajectory, *, external=None, n_exponents: int = 4,
                      position_scale_m: float | None = None,
                      velocity_scale_m_s: float | None = None, seed: int = 0,
                      propagators=None) -> GrowthRates:
    """Growth rates of small differences along ``trajectory`` (a simulated run of ``params``).

    The accuracy is that of the exponential midpoint rule on the output grid (second order in
    the output interval): sample the run finely enough (about 1-2 ms for the default reach).
    ``position_scale_m``, ``velocity_scale_m_s``: the weighted norm's units (default the
    integrator's absolute tolerances). See the module docstring for the method.
    ``propagators``: optionally, what :func:`tangent_propagators` returned for this
    trajectory's interval midpoints with the same weights (to reuse it; it is most of the cost).
    """
    times = np.asarray(trajectory.times, dtype=np.float64)
    if times.size < 2:
        raise ValueError("trajectory_growth needs a trajectory with at least two output times")
    pos = np.asarray(trajectory.positions)
    vel = np.asarray(trajectory.velocities)
    act = np.asarray(trajectory.activations)
    n = pos[0].size
    weights = np.concatenate([
        np.full(n, POSITION_ATOL_M if position_scale_m is None else position_scale_m),
        np.full(n, VELOCITY_ATOL_M_S if velocity_scale_m_s is None else velocity_scale_m_s),
    ])
    mid = lambda a: 0.5 * (a[1:] + a[:-1])  # noqa: E731
    dt = np.diff(times)
    if propagators is None:
        propagators = tangent_propagators(params, mid(pos), mid(vel), mid(act), dt,
                                          external=external, weights=weights)
    props, max_real, free = propagators
    if props.shape[0] != dt.size:
        raise ValueError(f"propagators has {props.shape[0]} intervals, the trajectory {dt.size}")
    rates, directions = lyapunov_spectrum(props, dt, n_exponents, seed=seed)
    ftle = np.cumsum(rates * dt[:, None], axis=0) / (times[1:] - times[0])[:, None]
    # the leading direction's squared components, summed per boundary (4 nodes coordinates
    # x 2 for positions and velocities)
    lead = np.zeros((len(dt), 2 * n))
    lead[:, free] = directions[:, :, 0] ** 2
    per_node = lead[:, :n] + lead[:, n:]
    share = per_node.reshape(len(dt), pos.shape[1], -1).sum(axis=-1)
    return GrowthRates(times_s=mid(times), local_rate_per_s=rates, ftle_per_s=ftle,
                       leading_share=share, max_real_eigenvalue_per_s=max_real)
