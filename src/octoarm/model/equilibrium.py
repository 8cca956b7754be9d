"""Static equilibrium of the arm under constant activations (the steady state of a bend).

A steady state of the simulation is a state at rest (all velocities zero)
whose acceleration is zero. With v = 0 the constrained acceleration of
MODEL.md 5.4 is ``M^-1 (f(q) + G(q)^T p)``, with the pressure p solved so
that the areas' second derivative plus the Baumgarte terms vanish; at v = 0
and a = 0 those terms reduce to ``omega^2 (A(q) - A_0) = 0``. So
``acc(q, v=0) = 0`` on the free nodes (boundaries 1..N; the clamped base
boundary does not move) is exactly the static equilibrium: every free node's
muscle, pressure, gravity-buoyancy and external forces balance and every
segment keeps its rest area.

:func:`solve_equilibrium` finds it by damped Newton iteration on the free
nodes' positions, with the exact acceleration Jacobian of
:mod:`octoarm.model.jacobian`. One compiled Newton step per arm size serves
every activation vector (the activations are an argument, not a constant).
:func:`linear_stability` reports the largest real part of the eigenvalues of
the linearised first-order dynamics about the equilibrium (<= 0: no growing
mode).
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from octoarm.batching import to_jax
from octoarm.runtime import kernel, require_x64
from octoarm.model import geometry
from octoarm.model.forces import acceleration
from octoarm.model.jacobian import acceleration_jacobian
from octoarm.model.params import ArmParams, BaseCondition


class EquilibriumError(RuntimeError):
    """Newton's method found no static equilibrium; the message gives the residual."""


def _require_clamped(params: ArmParams, what: str) -> None:
    """The Newton iteration and the stability analysis hold boundary 0 fixed: a clamped base."""
    if params.base_condition is BaseCondition.PINNED:
        raise ValueError(
            f"{what} supports a clamped base only (it holds boundary 0 fixed); this arm has "
            "base_condition=BaseCondition.PINNED: simulate it to rest instead"
        )


class Equilibrium(eqx.Module):
    """A static equilibrium: positions (N+1, 2, 2) m, and how well it holds.

    ``residual_force_n``: the largest ``|m a|`` over the free nodes (N) at the
    solution. ``area_relative_error``: the largest ``|A - A_0| / A_0``.
    ``iterations``: Newton iterations used.
    """

    positions: Float[Array, "N+1 2 2"]
    residual_force_n: float
    area_relative_error: float
    iterations: int


@kernel(few_times=True)  # tens of calls per equilibrium, each ~1 ms
def _newton_step(params: ArmParams, pos, activation, max_step_m):
    """One damped Newton step on acc(q, 0) = 0 over the free nodes (boundaries 1..N)."""
    shape = pos.shape
    zero_v = jnp.zeros_like(pos)
    n = pos.size
    free = slice(4, n)  # boundary 0's four coordinates are clamped
    acc = acceleration(params, pos, zero_v, activation).ravel()
    jac = acceleration_jacobian(params, pos, zero_v, activation, None)[:, :n]
    step = jnp.linalg.solve(jac[free, free], -acc[free])
    # limit the largest node move, so a poor start cannot throw the arm far away
    scale = jnp.minimum(1.0, max_step_m / jnp.maximum(jnp.max(jnp.abs(step)), 1e-300))
    new = pos.ravel().at[free].add(scale * step).reshape(shape)
    mass = jnp.repeat(params.node_mass.ravel(), 2)  # (N+1)*2 nodes, x and y
    force_res = jnp.max(jnp.abs(mass[free] * acc[free]))
    return new, force_res, jnp.max(jnp.abs(scale * step))


def solve_equilibrium(
    params: ArmParams,
    activation,
    initial_positions,
    *,
    step_tol_m: float = 1e-13,
    force_tol_n: float = 1e-9,
    max_step_m: float = 2e-3,
    max_iter: int = 100,
) -> Equilibrium:
    """The static equilibrium nearest (by Newton's method) to ``initial_positions`` (m).

    ``activation``: the constant (3N+1,) activations. Converged when the
    last Newton step moved no node by more than ``step_tol_m`` (m) and the
    largest residual nodal force is below ``force_tol_n`` (N); each step
    moves no node by more than ``max_step_m`` (m). Raises
    :class:`EquilibriumError` naming the residual when it does not converge.
    """
    require_x64("solve_equilibrium")
    _require_clamped(params, "solve_equilibrium")
    if not (step_tol_m > 0 and force_tol_n > 0 and max_step_m > 0 and max_iter >= 1):
        raise ValueError(
            f"tolerances must be positive (step_tol_m={step_tol_m}, force_tol_n={force_tol_n}, "
            f"max_step_m={max_step_m}) and max_iter >= 1 (got {max_iter})"
        )
    pos = jnp.asarray(initial_positions, dtype=jnp.float64)
    act = jnp.asarray(activation, dtype=jnp.float64)
    if pos.shape != params.rest_positions.shape:
        raise ValueError(f"initial_positions has shape {pos.shape}, expected {params.rest_positions.shape}")
    if not np.all(np.isfinite(np.asarray(pos))):
        raise ValueError("initial_positions contains non-finite values")
    res = moved = float("inf")
    for it in range(1, max_iter + 1):
        new, res_j, moved_j = _newton_step(params, pos, act, jnp.asarray(max_step_m))
        res, moved = float(res_j), float(moved_j)
        if not np.isfinite(moved):
            raise EquilibriumError(f"Newton's method produced a non-finite step at iteration {it}")
        pos = new
        if moved < step_tol_m:
            break
    # the residual of the final positions (the compiled step evaluates it; its step is discarded)
    _, res_j, _ = _newton_step(params, pos, act, jnp.asarray(max_step_m))
    res = float(res_j)
    area = float(_area_error(params, pos))
    if not (res < force_tol_n and moved < max(step_tol_m, 1e-11)):
        raise EquilibriumError(
            f"no static equilibrium found: residual force {res:.3e} N (tolerance {force_tol_n:.1e}), "
            f"last step {moved:.3e} m after {it} iterations"
        )
    return Equilibrium(pos, res, area, it)


@kernel(few_times=True)  # once per arm size: one compilation, not one per operation
def _area_error(params: ArmParams, pos):
    """Largest relative area error |A - A_0| / A_0 of the segments at ``pos``."""
    return jnp.max(jnp.abs(geometry.segment_areas(pos) - params.rest_area) / params.rest_area)


@kernel(few_times=True)  # once per equilibrium
def _rest_jacobian(params: ArmParams, pos, activation):
    return acceleration_jacobian(params, pos, jnp.zeros_like(pos), activation, None)


def linear_stability(params: ArmParams, positions, activation) -> float:
    """Largest real part (1/s) of the eigenvalues of the linearised dynamics at rest at ``positions``.

    The first-order system y = (q, v) of the free nodes, y' = (v, acc(q, v)),
    linearised at (positions, 0). A value <= 0 (to round-off) means no
    growing mode; > 0 means the equilibrium is unstable.
    """
    _require_clamped(params, "linear_stability")
    pos, act = to_jax(positions), to_jax(activation)
    n = pos.size
    jac = np.asarray(_rest_jacobian(params, pos, act))
    free = np.arange(4, n)
    jq = jac[np.ix_(free, free)]
    jv = jac[np.ix_(free, n + free)]
    m = free.size
    a = np.block([[np.zeros((m, m)), np.eye(m)], [jq, jv]])
    return float(np.max(np.linalg.eigvals(a).real))

