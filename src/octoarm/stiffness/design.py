"""Design: the activations that give a target stiffness at chosen sites of a held arm (issue 17).

The arm holds the static equilibrium q*(a) of its constant activations a
(base clamped; :func:`octoarm.model.equilibrium.solve_equilibrium`). At each
chosen site the exact relaxed impedance K(q*(a), a) of
:mod:`octoarm.stiffness.impedance` is compared with the target; the
activations are a = P theta, theta in [0, 1]^p, with P an
:class:`ActivationBasis` whose rows are convex weights (so 0 <= a <= 1).

Objective (a sum of squares, solved with ``scipy.optimize.least_squares``,
trust-region reflective with the bounds; chosen over L-BFGS-B because the
problem *is* a sum of squared residuals: Gauss-Newton steps converge
quadratically where the target is reachable, which the 1e-6 round trip needs)::

    r = [ w_s (K_s - K*_s) / scale_s   for each target at each site ;
          sqrt(effort_weight / M) a ]

Targets per site: ``K`` the full 3x3 over (x, y, theta), scaled entry by
entry by ``sqrt(abs(K*_ii K*_jj))``; ``K_translational`` the 2x2 translational
stiffness in the probe engine's convention (mean nodal force, theta free:
:func:`~octoarm.stiffness.impedance.probe_convention`), scaled by its
Frobenius norm; ``K_rotational`` K_theta_theta (N m/rad), relative.

Gradients through the equilibrium by implicit differentiation: with R(q, a)
the free nodes' static residual force (zero at q*), dq*/da = -R_q^-1 R_a, so
dr/dtheta = (dr/da + dr/dq dq*/da) P, every partial derivative by JAX
forward mode in one compiled function.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np
import scipy.optimize

from octoarm.model.equilibrium import EquilibriumError, solve_equilibrium
from octoarm.model.forces import acceleration
from octoarm.model.params import ArmParams
from octoarm.model.posture import ArmState
from octoarm.runtime import kernel, require_x64
from octoarm.stiffness.impedance import (
    arm_boundary_nodes,
    probe_convention,
    relaxed_site_compliance,
    schur_translational,
)
from octoarm.stiffness.limits import ArmMechanics


class Parameterisation(enum.Enum):
    """How the design variables theta set the 3N + 1 activations.

    ``SEGMENT_GROUP``: one value per segment and muscle group (ventral, dorsal, transverse;
    boundary i's transverse muscle belongs to segment max(i - 1, 0)): 3N values.
    ``PROFILE``: per group a piecewise-linear profile along the arm through ``knots`` equally
    spaced knots (longitudinal muscles at their segment's middle, transverse at their
    boundary): 3 x knots values.
    """

    SEGMENT_GROUP = "segment_group"
    PROFILE = "profile"


GROUPS = ("ventral", "dorsal", "transverse")


@dataclass(frozen=True)
class ActivationBasis:
    """a = ``matrix`` @ theta: (3N + 1, p), rows of convex weights; ``names`` (p,)."""

    matrix: np.ndarray
    names: tuple[str, ...]


def activation_basis(n_segments: int, kind: Parameterisation, knots: int = 3) -> ActivationBasis:
    """The :class:`ActivationBasis` of ``kind`` for an arm of ``n_segments`` segments."""
    n = int(n_segments)
    m = 3 * n + 1
    if kind is Parameterisation.SEGMENT_GROUP:
        p = np.zeros((m, 3 * n))
        for k in range(n):
            p[k, k] = 1.0  # ventral of segment k
            p[n + k, n + k] = 1.0  # dorsal
        for i in range(n + 1):
            p[2 * n + i, 2 * n + max(i - 1, 0)] = 1.0  # transverse of boundary i
        names = tuple(f"{g}_segment_{k}" for g in GROUPS for k in range(n))
        return ActivationBasis(p, names)
    if not (isinstance(knots, int) and knots >= 2):
        raise ValueError(f"a profile needs knots >= 2 (an integer), got {knots!r}")
    xk = np.linspace(0.0, 1.0, knots)

    def hats(s):
        return np.stack([np.interp(s, xk, np.eye(knots)[j]) for j in range(knots)], axis=1)

    s_long = (np.arange(n) + 0.5) / n
    s_trans = np.arange(n + 1) / n
    p = np.zeros((m, 3 * knots))
    p[:n, :knots] = hats(s_long)
    p[n:2 * n, knots:2 * knots] = hats(s_long)
    p[2 * n:, 2 * knots:] = hats(s_trans)
    names = tuple(f"{g}_knot_{j}" for g in GROUPS for j in range(knots))
    return ActivationBasis(p, names)


@dataclass(frozen=True)
class SiteTarget:
    """Target at one site (0..N-1: boundary site + 1). Any of: ``K`` (3, 3) over (x, y, theta);
    ``K_translational`` (2, 2) N/m in the probe's convention; ``K_rotational`` N m/rad.
    ``weight`` multiplies its residuals."""

    site: int
    K: np.ndarray | None = None
    K_translational: np.ndarray | None = None
    K_rotational: float | None = None
    weight: float = 1.0

    def __post_init__(self):
        if self.K is None and self.K_translational is None and self.K_rotational is None:
            raise ValueError(f"site {self.site}: give K, K_translational or K_rotational")
        for name, shape in (("K", (3, 3)), ("K_translational", (2, 2))):
            value = getattr(self, name)
            if value is not None and np.shape(value) != shape:
                raise ValueError(f"site {self.site}: {name} must be {shape}, got {np.shape(value)}")
        if self.K_rotational is not None and not self.K_rotational > 0:
            raise ValueError(f"site {self.site}: K_rotational must be > 0, got {self.K_rotational}")
        if not self.weight > 0:
            raise ValueError(f"site {self.site}: weight must be > 0, got {self.weight}")


@dataclass(frozen=True)
class DesignProblem:
    """Everything a design needs: the arm, its starting posture (positions (N+1, 2, 2) m, the
    Newton start), the targets, the parameterisation, the effort weight (dimensionless, on
    the mean squared activation) and the starting theta."""

    params: ArmParams
    initial_positions: np.ndarray
    targets: tuple[SiteTarget, ...]
    basis: ActivationBasis
    effort_weight: float = 0.0
    initial_theta: np.ndarray | None = None
    max_evaluations: int = 200
    min_activation: float = 0.0

    def __post_init__(self):
        n = self.params.n_segments
        for t in self.targets:
            if not (isinstance(t.site, (int, np.integer)) and 0 <= t.site < n):
                raise ValueError(f"target site {t.site!r} does not exist: sites are 0..{n - 1}")
        if self.basis.matrix.shape[0] != 3 * n + 1:
            raise ValueError(f"the activation basis has {self.basis.matrix.shape[0]} rows, the arm "
                             f"{3 * n + 1} muscles")
        if not 0.0 <= self.min_activation < 1.0:
            raise ValueError(f"min_activation must be in [0, 1), got {self.min_activation}")
        if not self.effort_weight >= 0:
            raise ValueError(f"effort_weight must be >= 0, got {self.effort_weight}")


@dataclass
class DesignResult:
    """The designed theta and activations, the held posture, the achieved impedance per
    target site (K (S, 3, 3), K_translational in the probe's convention (S, 2, 2)), the
    relative error of each target, and the optimiser's report."""

    theta: np.ndarray
    activation: np.ndarray
    positions: np.ndarray
    K: np.ndarray
    K_translational: np.ndarray
    errors: dict = field(default_factory=dict)
    cost: float = 0.0
    evaluations: int = 0
    status: str = ""
    at_bounds: tuple[str, ...] = ()


def _scale3(k):
    d = np.sqrt(np.abs(np.diag(k)))
    return np.outer(d, d)


def _pack_targets(targets):
    """Concrete arrays (for the compiled residual) of every target kind; NaN where absent."""
    s = len(targets)
    k3 = np.full((s, 3, 3), np.nan)
    k2 = np.full((s, 2, 2), np.nan)
    kr = np.full(s, np.nan)
    w = np.array([t.weight for t in targets], dtype=np.float64)
    for i, t in enumerate(targets):
        if t.K is not None:
            k3[i] = np.asarray(t.K, dtype=np.float64)
        if t.K_translational is not None:
            k2[i] = np.asarray(t.K_translational, dtype=np.float64)
        if t.K_rotational is not None:
            kr[i] = float(t.K_rotational)
    return k3, k2, kr, w


def _site_impedances(mech, pos, act, pairs):
    state = ArmState(pos, jnp.zeros_like(pos))
    return jnp.linalg.inv(relaxed_site_compliance(mech, state, act, pairs))


def _residual(mech, pos, act, pairs, k3, k2, kr, w, effort):
    """The residual vector (dimensionless); absent targets give zero rows (fixed length)."""
    k = _site_impedances(mech, pos, act, pairs)
    has3 = ~jnp.isnan(k3[:, 0, 0])
    has2 = ~jnp.isnan(k2[:, 0, 0])
    hasr = ~jnp.isnan(kr)
    k3s = jnp.where(has3[:, None, None], k3, 1.0)
    scale3 = jnp.sqrt(jnp.abs(jnp.einsum("sii->si", k3s)))
    r3 = (k - k3s) / (scale3[:, :, None] * scale3[:, None, :])
    iu = jnp.triu_indices(3)
    r3 = jnp.where(has3[:, None], r3[:, iu[0], iu[1]], 0.0)
    kt = probe_convention(schur_translational(k))
    k2s = jnp.where(has2[:, None, None], k2, 1.0)
    r2 = (kt - k2s) / jnp.linalg.norm(k2s, axis=(1, 2))[:, None, None]
    ju = jnp.triu_indices(2)
    r2 = jnp.where(has2[:, None], r2[:, ju[0], ju[1]], 0.0)
    krs = jnp.where(hasr, kr, 1.0)
    rr = jnp.where(hasr, (k[:, 2, 2] - krs) / krs, 0.0)
    fit = jnp.concatenate([(w[:, None] * r3).ravel(), (w[:, None] * r2).ravel(), w * rr])
    return jnp.concatenate([fit, jnp.sqrt(effort / act.shape[0]) * act]), k


def _static_residual(params, pos, act):
    """Free nodes' m qdd at rest (N), zero at a static equilibrium (equilibrium.py)."""
    acc = acceleration(params, pos, jnp.zeros_like(pos), act)
    return (acc * params.node_mass[..., None]).ravel()[4:]


@kernel
def _residual_and_jacobian(params, mech, pos, act, pairs, k3, k2, kr, w, effort):
    """r, dr/da (implicit through q*), and the achieved K at the sites."""
    shape = pos.shape
    q = pos.ravel()

    def r_of(q_free, a):
        return _residual(mech, q.at[4:].set(q_free).reshape(shape), a, pairs, k3, k2, kr, w,
                         effort)[0]

    def eq_of(q_free, a):
        return _static_residual(params, q.at[4:].set(q_free).reshape(shape), a)

    q_free = q[4:]
    r, k = _residual(mech, pos, act, pairs, k3, k2, kr, w, effort)
    r_q, r_a = jax.jacfwd(r_of, argnums=(0, 1))(q_free, act)
    e_q, e_a = jax.jacfwd(eq_of, argnums=(0, 1))(q_free, act)
    dq_da = -jnp.linalg.solve(e_q, e_a)
    return r, r_a + r_q @ dq_da, k


def _check_clamped(params: ArmParams) -> None:
    if not params.clamp_base:
        raise ValueError("design holds the arm at a static equilibrium with its base clamped; "
                         "this arm's base is not clamped")


def evaluate_design(problem: DesignProblem, theta: np.ndarray, positions=None):
    """(residual, d residual/d theta, K (S, 3, 3), equilibrium positions) at ``theta``."""
    require_x64("design")
    _check_clamped(problem.params)
    mech = ArmMechanics(problem.params)
    pairs = jnp.asarray(arm_boundary_nodes(problem.params)[[t.site for t in problem.targets]])
    k3, k2, kr, w = (jnp.asarray(x) for x in _pack_targets(problem.targets))
    act = jnp.asarray(problem.basis.matrix @ np.asarray(theta, dtype=np.float64))
    try:
        eq = solve_equilibrium(problem.params, act, jnp.asarray(
            problem.initial_positions if positions is None else positions))
    except EquilibriumError:
        try:  # the last posture may be far from this one: start again from the initial one
            eq = solve_equilibrium(problem.params, act, jnp.asarray(problem.initial_positions))
        except EquilibriumError as err:
            raise EquilibriumError(
                f"design: the arm holds no static equilibrium near its posture at activations "
                f"{np.round(np.asarray(act), 4).tolist()} ({err}); the targets may need "
                "activations too low to hold a posture: raise min_activation or check that "
                "the targets are reachable") from None
    r, j_a, k = _residual_and_jacobian(problem.params, mech, eq.positions, act, pairs, k3, k2, kr,
                                       w, jnp.asarray(float(problem.effort_weight)))
    return (np.asarray(r), np.asarray(j_a) @ problem.basis.matrix, np.asarray(k),
            np.asarray(eq.positions))


def achieved_errors(targets, k: np.ndarray) -> dict:
    """Relative error of every target given the achieved K (S, 3, 3): {"site S": {kind: err}}:
    3x3: max entry error scaled by ``sqrt(abs(K*_ii K*_jj))``; 2x2: Frobenius norm relative;
    rotational: relative."""
    out = {}
    kt = np.asarray(probe_convention(schur_translational(jnp.asarray(k))))
    for i, t in enumerate(targets):
        e = {}
        if t.K is not None:
            e["K"] = float(np.max(np.abs(k[i] - t.K) / _scale3(np.asarray(t.K))))
        if t.K_translational is not None:
            ref = np.asarray(t.K_translational)
            e["K_translational"] = float(np.linalg.norm(kt[i] - ref) / np.linalg.norm(ref))
        if t.K_rotational is not None:
            e["K_rotational"] = float(abs(k[i, 2, 2] - t.K_rotational) / t.K_rotational)
        out[f"site {t.site}"] = e
    return out


def design_activations(problem: DesignProblem, *, tol: float = 1e-12) -> DesignResult:
    """Solve the design (module docstring): bounded least squares on theta in
    [min_activation, 1]^p (``tol``: least_squares' xtol, ftol and gtol). Raises
    :class:`~octoarm.model.equilibrium.EquilibriumError` where the optimiser reaches
    activations at which the arm holds no posture."""
    require_x64("design_activations")
    p = problem.basis.matrix.shape[1]
    theta0 = (np.full(p, 0.5) if problem.initial_theta is None
              else np.asarray(problem.initial_theta, dtype=np.float64))
    lo = problem.min_activation
    if theta0.shape != (p,) or np.any(theta0 < lo) or np.any(theta0 > 1):
        raise ValueError(f"initial theta must be {p} values in [{lo}, 1], got {theta0!r}")
    cache: dict = {"positions": np.asarray(problem.initial_positions)}

    def evaluate(theta):
        key = theta.tobytes()
        if cache.get("key") != key:
            r, j, k, pos = evaluate_design(problem, theta, cache["positions"])
            cache.update(key=key, r=r, j=j, k=k, positions=pos)
        return cache

    sol = scipy.optimize.least_squares(
        lambda th: evaluate(th)["r"], theta0, jac=lambda th: evaluate(th)["j"],
        bounds=(lo, 1.0), method="trf", xtol=tol, ftol=tol, gtol=tol,
        max_nfev=problem.max_evaluations, x_scale=1.0)
    c = evaluate(sol.x)
    theta = sol.x
    at_bounds = tuple(n for n, v in zip(problem.basis.names, theta)
                      if v <= lo + 1e-9 or v >= 1 - 1e-9)
    return DesignResult(
        theta=theta, activation=problem.basis.matrix @ theta, positions=c["positions"],
        K=c["k"], K_translational=np.asarray(probe_convention(schur_translational(
            jnp.asarray(c["k"])))), errors=achieved_errors(problem.targets, c["k"]),
        cost=float(sol.cost), evaluations=int(sol.nfev), status=str(sol.message),
        at_bounds=at_bounds)
