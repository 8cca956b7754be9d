"""The reachable set: the stiffness ellipses the activations can give at a site (issue 17).

*At a held posture.* A posture q (positions of a clamped arm) is a static
equilibrium of the activations a when the static force has no component
along the constraint manifold, Z(q)^T Phi(q, a) = 0
(:mod:`octoarm.stiffness.limits`). The muscle forces are linear in the
activation (MODEL.md 4: the active force is a T_a f_a(lambda) at zero
velocity) and the static pressure is the multiplier of those forces, so at a
fixed q the condition is affine in a:

    E a + e = 0,    E = Z^T dPhi/da  (3N x (3N + 1)),   e = Z^T Phi(q, 0)

(:func:`posture_holding_map`). The activations that hold the posture are
the null space of E shifted by one of them, within [0, 1]. The base
boundary's transverse muscle joins the two clamped base nodes: its column
of E is zero. Where neither gravity nor a passive force acts (every muscle
at or below its optimal length) e = 0: the posture is held by every multiple
alpha a of an activation that holds it, and since the reduced Hessian is
then linear in a, K(alpha a) = alpha K(a) exactly (co-contraction scales the
stiffness without moving the arm). Gravity or passive forces break this
(e != 0; E's smallest singular values ~1e-5 of its largest on the
2-segment arm with gravity): then changing the stiffness moves the
posture, and the reachable set is taken over the postures the activations
hold.

*The reachable set.* For activations a = P theta (an
:class:`~octoarm.stiffness.design.ActivationBasis`, theta in
[min_activation, 1]^p), the arm held at the static equilibrium q*(a) reached
by Newton's method from one starting posture, and the exact relaxed
impedance there (:func:`~octoarm.stiffness.impedance.point_impedance`):
:func:`reachable_impedance` returns, for sampled theta, the translational
stiffness ellipse (size, shape, orientation from the arm tangent) and the
rotational stiffness at the chosen sites, i.e. the range of ellipses the
activations can give. ``tests/test_reachable.py`` checks the affine
structure, that every sample holds its posture, and the mirror symmetry of
the set (with gravity off, swapping ventral and dorsal activations mirrors
the posture: same size and shape, opposite orientation).
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from octoarm.model.params import ArmParams
from octoarm.model.posture import ArmState
from octoarm.runtime import kernel, require_x64
from octoarm.stiffness.ellipse import ellipse_metrics
from octoarm.stiffness.impedance import point_impedance, probe_convention
from octoarm.stiffness.interface import OctopusArmModel
from octoarm.stiffness.limits import ArmMechanics, reduced_statics


def _manifold_force(mech, state, activation):
    rs = reduced_statics(mech, state, activation)
    return rs.basis.T @ rs.force


@kernel
def _affine_statics(mech, state, activation):
    """(E, e): the static force along the manifold at ``state``'s posture is E a + e."""
    f = _manifold_force(mech, state, activation)
    e_mat = jax.jacfwd(lambda a: _manifold_force(mech, state, a))(activation)
    return e_mat, f - e_mat @ activation


def posture_holding_map(params: ArmParams, positions, activation) -> tuple[np.ndarray, np.ndarray]:
    """(E (3N, 3N+1) N, e (3N,) N): the static force along the constraint manifold at the
    posture ``positions`` ((N+1, 2, 2) m) is E a + e for every activation a (module
    docstring), linearised at ``activation`` (exact: the force is affine in a)."""
    require_x64("posture_holding_map")
    pos = jnp.asarray(positions, dtype=jnp.float64)
    e_mat, e_vec = _affine_statics(ArmMechanics(params), ArmState(pos, jnp.zeros_like(pos)),
                                   jnp.asarray(activation, dtype=jnp.float64))
    return np.asarray(e_mat), np.asarray(e_vec)


@dataclass(frozen=True)
class ReachableSet:
    """The exact impedance at sites ``sites`` (S,) of the arm held by each sampled activation.

    ``theta`` (n, p), ``activation`` (n, 3N+1), ``positions`` (n, N+1, 2, 2) m: the held
    postures; ``K`` (n, S, 3, 3) over (x, y, theta) (N/m, N/rad, N m/rad; NaN where singular);
    ``K_translational`` (n, S, 2, 2) N/m in the probe's convention (rotation free, mean nodal
    force); its ellipse: ``eig_major``, ``eig_minor`` N/m, ``size`` (N/m)^2, ``shape``,
    ``orientation_deg`` (from +x) and ``delta_orientation_deg`` (from the arm tangent)
    (n, S); ``K_rotational`` (n, S) N m/rad; ``residual_n`` (n,) N: the equilibrium's largest
    residual force; ``stable`` (n,); ``held`` (n,): an equilibrium was found (else NaN)."""

    theta: np.ndarray
    activation: np.ndarray
    positions: np.ndarray
    K: np.ndarray
    K_translational: np.ndarray
    eig_major: np.ndarray
    eig_minor: np.ndarray
    size: np.ndarray
    shape: np.ndarray
    orientation_deg: np.ndarray
    delta_orientation_deg: np.ndarray
    K_rotational: np.ndarray
    residual_n: np.ndarray
    stable: np.ndarray
    held: np.ndarray


def sample_thetas(n_parameters: int, n_samples: int, *, min_activation: float = 0.0,
                  seed: int = 0) -> np.ndarray:
    """``n_samples`` points (n, p) of a scrambled Sobol sequence (``scipy.stats.qmc``) in
    [``min_activation``, 1]^p: an even cover of the activation box."""
    from scipy.stats import qmc

    if not 0.0 <= min_activation < 1.0:
        raise ValueError(f"min_activation must be in [0, 1), got {min_activation}")
    u = qmc.Sobol(d=int(n_parameters), scramble=True, seed=seed).random(int(n_samples))
    return min_activation + (1.0 - min_activation) * u


def _continued_equilibrium(params, activation, start, steps):
    """The equilibrium of ``activation`` by continuation from the mean activation's (held near
    ``start``) in ``steps`` equal steps of the activation; None where Newton's method fails."""
    from octoarm.model.equilibrium import EquilibriumError, solve_equilibrium

    a = np.asarray(activation)
    base = np.full_like(a, a.mean())
    pos = start
    try:
        for t in np.linspace(0.0, 1.0, steps + 1):
            pos = solve_equilibrium(params, jnp.asarray(base + t * (a - base)), pos).positions
        return solve_equilibrium(params, jnp.asarray(a), pos)
    except EquilibriumError:
        return None


def reachable_impedance(params: ArmParams, basis, thetas, sites, initial_positions=None, *,
                        continuation_steps: int = 4) -> ReachableSet:
    """The :class:`ReachableSet` of the activations ``basis.matrix @ theta`` for each row of
    ``thetas`` (n, p) at ``sites``: each held at the static equilibrium reached by Newton's
    method with continuation (``continuation_steps`` steps from the uniform mean activation,
    starting at ``initial_positions`` ((N+1, 2, 2) m; default the straight rest arm)). A sample
    with no equilibrium found this way has ``held`` False and NaN values."""
    from octoarm.model.posture import straight_state

    require_x64("reachable_impedance")
    thetas = np.atleast_2d(np.asarray(thetas, dtype=np.float64))
    if thetas.shape[1] != basis.matrix.shape[1]:
        raise ValueError(f"thetas must have {basis.matrix.shape[1]} columns (the basis), got "
                         f"{thetas.shape[1]}")
    if np.any(thetas < 0) or np.any(thetas > 1):
        raise ValueError("thetas must lie in [0, 1]")
    start = (straight_state(params).positions if initial_positions is None
             else jnp.asarray(initial_positions, dtype=jnp.float64))
    acts = thetas @ basis.matrix.T
    held, residual, found = [], [], []
    for a in acts:
        eq = _continued_equilibrium(params, a, start, continuation_steps)
        found.append(eq is not None)
        held.append(np.asarray(start) if eq is None else np.asarray(eq.positions))
        residual.append(np.nan if eq is None else float(eq.residual_force_n))
    found = np.asarray(found)
    pos = jnp.asarray(np.stack(held))
    model = OctopusArmModel(params)
    sites = np.asarray(sites)
    imp = point_impedance(model, ArmState(pos, jnp.zeros_like(pos)), jnp.asarray(acts), sites)
    kt = probe_convention(imp.K_translational)
    tangent = jnp.stack([jnp.stack([model.site_tangent(ArmState(p, jnp.zeros_like(p)), int(k))
                                    for k in sites]) for p in pos])
    el = ellipse_metrics(kt, tangent)

    def masked(x):
        x = np.array(x, dtype=np.float64)
        x[~found] = np.nan
        return x

    return ReachableSet(
        theta=thetas, activation=acts, positions=masked(pos), K=masked(imp.K),
        K_translational=masked(kt), eig_major=masked(el.eig_major),
        eig_minor=masked(el.eig_minor), size=masked(el.size), shape=masked(el.shape),
        orientation_deg=masked(el.orientation_deg),
        delta_orientation_deg=masked(el.delta_orientation_deg),
        K_rotational=masked(imp.K[..., 2, 2]), residual_n=np.asarray(residual),
        stable=np.asarray(imp.stable) & found, held=found)
