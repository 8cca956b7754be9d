"""The two limits that bracket the probe interval: instantaneous and relaxed stiffness.

The paper's estimate (:mod:`octoarm.stiffness.probe`, STIFFNESS.md 2) pushes
a site with a constant force F for a finite interval dt and divides the
change of the static force by the displacement it caused. Its F -> 0 limit
at a given dt is :mod:`octoarm.stiffness.linear`. This module gives the
dt -> 0 and dt -> infinity limits of that estimate exactly, by
differentiating the model's static force.

Notation (one state, one site). q (n,) are the generalised positions, L the
nodal load of the probe (``model.point_load(site, F)``: F on each of the two
nodes of the boundary, or F/2 with ``ForceSplit.HALF``), B the linear map
F -> L, S the site point (the midpoint of the two nodes) as a linear
function of q, F_v(q, L) the static site force under definition v (the mean
of the two nodes' static forces, ``model.static_site_force_variants``).

Instantaneous limit (dt -> 0)
-----------------------------
Pushed and unpushed runs start from the same state (q0, v0). Their
difference obeys the linearised equations of motion
dq'' = A_q dq + A_v dq' + a L with dq(0) = dq'(0) = 0, where

    a = d qdd / d L = M^-1 (I - G^T (G M^-1 G^T)^-1 G M^-1)      (MODEL.md 5.4)

is the constrained acceleration per unit load: the pushed nodes accelerate
and the constant-area constraint drags the rest of the arm with them
(a L satisfies G a L = 0: it is tangent to the constraint manifold). So
dq(t) = (t^2 / 2) a L + O(t^3). The velocities v0, the muscle damping, the
drag and the Baumgarte terms only enter A_q, A_v and the motion of the
reference run, hence only the O(t^3) terms: the limit does not depend on
them. With J_v = d F_v / d q and E_v = d F_v / d L,

    dx = (t^2/2) S a B F + O(t^3),     dF_v = E_v B F + (t^2/2) J_v a B F + O(t^3)

* If F_v does not depend on the load (``CONFIGURATION_ONLY``: E = 0),
  K(t) -> K_inst = -(J a B)(S a B)^-1 with an O(t) error.
* If it does (``WITH_EXTERNAL``: the pressure's instant response
  -G^T (G M^-1 G^T)^-1 G M^-1 L to the probe force counts as static,
  E != 0), the estimate diverges: K(t) = C / t^2 + O(1/t) with
  C = -2 (E B)(S a B)^-1 (N s^2/m). E B is mostly along the arm tangent
  (pushing a cross-section along the axis compresses the neighbouring
  segments), so it is the tangential stiffness that diverges.
  :class:`InstantaneousLimit` reports C, and K = NaN for such a variant.

The limit holds for dt below the fastest time scale of the linearised
dynamics (for the arm's thin tip, well under a microsecond: the transverse
muscles' viscous times, MODEL.md 4.7); the probe-interval study shows where.

Relaxed limit (dt -> infinity, with damping)
--------------------------------------------
Hold the site displaced and let every other free coordinate (the base is
clamped) reach static equilibrium under the constraints. Virtual work:
with Z (m x r) an orthonormal basis of the admissible displacements
(G Z = 0, free coordinates only), a loaded equilibrium satisfies
Z^T (f(q) + L) = 0. With Phi(q) the configuration-only static force of every
coordinate (muscle elastic + gravity + static pressure, the pressure being
the multiplier p_s(q) of MODEL.md 5.4), Z^T f = Z^T Phi, and linearising
about a state where Z^T Phi = 0::

    H u = Z^T L,   dq = Z u,   H = -Z^T (d Phi / d q) Z       (r x r, N/m)

H is the reduced (Schur-complement) stiffness of the constrained static
system: -dPhi/dq = -df/dq - sum_k p_s,k d^2 A_k / dq^2 projected onto the
manifold, symmetric for conservative forces (Phi the gradient of a potential:
the arm's muscles at zero velocity, gravity, the static pressure). It is kept
as it is, not symmetrised: a static force field with no potential
(circulatory springs, follower loads, a muscle model whose force field is not
a gradient) has an H with an antisymmetric part, and so has its point
stiffness (``RelaxedLimit.antisymmetric_norm`` reports it, as the fit
reports that of the probe estimate). Then dx = S dq and
dF_v = J_v dq + E_v L, and K_rel = -dF_v dx^-1. For ``WITH_EXTERNAL`` at a
static equilibrium dF = -L at the site (the static force balances the load
exactly), so K_rel is the plain point stiffness; ``CONFIGURATION_ONLY``
differs by the pressure's response to the load, -E B F.

The relaxed limit exists where H is positive definite (u^T H u > 0 for every
admissible u: the symmetric part H_s = (H + H^T)/2 is, which for a
non-conservative H is sufficient for H u = Z^T L to have one solution, and
makes it restoring). Where it is not, :func:`relaxed_limit` returns NaN with
``singular`` set, rather than a meaningless inverse: the smallest eigenvalue
of H_s is below ``rcond`` times its largest. Two cases occur on the arm. (i) Zero stiffness: an unactivated
muscle below its optimal length exerts no force at all (MODEL.md 4.2, 4.5;
the placeholder f_p is zero for lambda <= 1), so an unactivated arm (or
part of one) is a mechanism held only by the constant-area constraint, H
has (near-)zero eigenvalues, and a push is resisted by nothing once
transients decay. (ii) Negative stiffness: during the reach the pressure
term of H makes it indefinite (``stable`` False), so there is no stable
equilibrium nearby for a long probe to settle into. Away from an equilibrium
(a moving arm) the formula is the linearisation with the current static
pressure, and ``equilibrium_residual`` says how far the state is from
equilibrium: there, a long probe does not measure it, because the unpushed
arm itself moves on.

Models
------
The limits need the equations of motion, which :class:`ProbeableModel` does
not expose: a :class:`MechanicalModel` supplies them (the arm's is
:class:`ArmMechanics`, built automatically for an :class:`OctopusArmModel`;
``tests/test_stiffness_limits.py`` has a chain of springs).
"""

from __future__ import annotations

import abc

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from octoarm.batching import take
from octoarm.runtime import kernel, require_x64
from octoarm.model import geometry
from octoarm.model.base import base_coordinates, pin_constraint
from octoarm.model.forces import acceleration, force_breakdown
from octoarm.model.params import ArmParams, BaseCondition
from octoarm.model.posture import ArmState
from octoarm.stiffness.ellipse import antisymmetric_norm
from octoarm.stiffness.interface import OctopusArmModel, ProbeableModel
from octoarm.stiffness.probe import check_sites

# A static site force counts as independent of the load when |dF_v/dL| (N/N) stays below this:
# exactly zero for the arm's CONFIGURATION_ONLY force, O(0.1-1) for WITH_EXTERNAL.
LOAD_INDEPENDENT_TOL = 1e-12
# Relaxed limit: the reduced stiffness H counts as singular when its smallest eigenvalue is
# below DEFAULT_RCOND times its largest (the reaching arm after the wave: 3e-6; with every
# muscle at zero activation below its optimal length, H is zero to round-off).
DEFAULT_RCOND = 1e-10


class MechanicalModel(eqx.Module):
    """Strategy: the equations of motion of a probeable model, as the exact limits need them.

    ``n`` generalised positions q (m), flattened. Implementations:
    :class:`ArmMechanics`, and the spring chain of the tests.
    """

    @abc.abstractmethod
    def configuration(self, state) -> Float[Array, " n"]:
        """Generalised positions q of ``state`` (m), flattened."""

    @abc.abstractmethod
    def at_rest(self, state, q: Float[Array, " n"]):
        """A state like ``state`` with positions ``q`` (m) and zero velocities."""

    @abc.abstractmethod
    def acceleration(self, state, activation, load) -> Float[Array, " n"]:
        """Accelerations q'' (m/s^2) under ``load`` (the model's load pytree, N)."""

    @abc.abstractmethod
    def static_force_field(self, state, activation) -> Float[Array, " n"]:
        """Configuration-only static force on every coordinate (N): elastic, gravity and the
        constraint force of the static multipliers; no damping, drag or external load."""

    @abc.abstractmethod
    def generalised_force(self, state, load) -> Float[Array, " n"]:
        """The load pytree (N) as a force on every generalised coordinate at ``state``,
        flattened: for nodal coordinates the load itself; for joint coordinates J(q)^T F, which
        needs the state's configuration q."""

    @abc.abstractmethod
    def free_coordinates(self) -> np.ndarray:
        """Boolean mask (n,) of the coordinates that are not clamped (concrete NumPy)."""

    def constraints(self, q: Float[Array, " n"]) -> Float[Array, " c"]:
        """Holonomic constraint residuals c(q) (zero on the manifold); default none."""
        return jnp.zeros((0,), dtype=q.dtype)

    def loaded_static_force(self, state, activation, load) -> Float[Array, " n"]:
        """Static force on every coordinate (N) under ``load``, including the constraint
        forces' instant answer to the load (the arm's ``WITH_EXTERNAL`` static force), not
        the load itself. Default: :meth:`static_force_field` (no constraint answers a load)."""
        del load
        return self.static_force_field(state, activation)

    def velocity_force_field(self, state, activation) -> Float[Array, " n"]:
        """The velocity-dependent physical forces on every coordinate (N) at ``state``: muscle
        damping, drag, the constraint's dynamic part; not numerical drift corrections. The
        damping of :mod:`octoarm.stiffness.impedance` differentiates it. No default."""
        raise NotImplementedError(
            f"{type(self).__name__} does not define velocity_force_field (its damping forces): "
            "implement it to measure damping"
        )


class ArmMechanics(MechanicalModel):
    """The arm of MODEL.md as a :class:`MechanicalModel` (positions (N+1, 2, 2) flattened).

    Constraints: the segment areas A_k(q) - A_k0 (m^2, MODEL.md 5.1), and at
    a pinned base the bar's three (:func:`octoarm.model.base.pin_constraint`). Free
    coordinates: every node but the clamped base pair (MODEL.md 7). Static
    force field: ``force_breakdown(...).static(False)`` (muscle elastic,
    gravity, static pressure).
    """

    params: ArmParams

    def configuration(self, state: ArmState):
        return state.positions.ravel()

    def at_rest(self, state: ArmState, q):
        pos = q.reshape(self.params.rest_positions.shape)
        return ArmState(pos, jnp.zeros_like(pos))

    def acceleration(self, state: ArmState, activation, load):
        return acceleration(self.params, state.positions, state.velocities, activation, load).ravel()

    def static_force_field(self, state: ArmState, activation):
        pos = state.positions
        fb = force_breakdown(self.params, pos, jnp.zeros_like(pos), activation)
        return fb.static(False).ravel()

    def generalised_force(self, state: ArmState, load):
        return jnp.ravel(load)

    def free_coordinates(self) -> np.ndarray:
        free = np.ones(self.params.rest_positions.shape, dtype=bool)
        if self.params.clamp_base:
            free[0] = False
        return free.ravel()

    def loaded_static_force(self, state: ArmState, activation, load):
        pos = state.positions
        fb = force_breakdown(self.params, pos, jnp.zeros_like(pos), activation, load)
        return fb.static(True).ravel()

    def velocity_force_field(self, state: ArmState, activation):
        """Muscle damping + drag + dynamic pressure (and a pinned base's dynamic reaction);
        the Baumgarte drift correction is numerical and left out."""
        fb = force_breakdown(self.params, state.positions, state.velocities, activation)
        f = fb.muscle_damping + fb.drag + fb.pressure_dynamic
        if fb.base is not None:
            f = f + fb.base.dynamic
        return f.ravel()

    def constraints(self, q):
        pos = q.reshape(self.params.rest_positions.shape)
        areas = geometry.segment_areas(pos) - self.params.rest_area
        if self.params.base_condition is BaseCondition.PINNED:
            return jnp.concatenate([areas, pin_constraint(self.params, base_coordinates(pos))[0]])
        return areas


def mechanics_of(model: ProbeableModel, mechanics: MechanicalModel | None = None) -> MechanicalModel:
    """The :class:`MechanicalModel` of ``model``: ``mechanics`` if given, the model itself if it
    is one, :class:`ArmMechanics` for an :class:`OctopusArmModel`; else a ``TypeError``."""
    if mechanics is not None:
        return mechanics
    if isinstance(model, MechanicalModel):
        return model
    if isinstance(model, OctopusArmModel):
        return ArmMechanics(model.params)
    raise TypeError(
        f"{type(model).__name__} exposes no equations of motion: pass mechanics=, a "
        "MechanicalModel for it"
    )


class InstantaneousLimit(eqx.Module):
    """The dt -> 0 limit of the probe estimate (module docstring). Shapes: T, S, V variants.

    ``K`` (N/m): -(J a B)(S a B)^-1 where the variant's static force does not
    depend on the load, NaN where it does (the estimate diverges there).
    ``divergence`` (N s^2/m): C = lim dt^2 K(dt) = -2 (E B)(S a B)^-1, zero
    for a load-independent variant. ``finite`` (T, S, V): which case holds.
    ``site_acceleration`` ((m/s^2)/N): S a B, the site point's acceleration
    per unit probe force (columns: force along x, along y). ``K_displacement``
    (N/m): -(J a B)(S a B)^-1 for every variant, the part of the estimate
    that the displacement causes (equal to ``K`` where finite).
    """

    K: Float[Array, "T S V 2 2"]
    divergence: Float[Array, "T S V 2 2"]
    finite: Bool[Array, "T S V"]
    site_acceleration: Float[Array, "T S 2 2"]
    K_displacement: Float[Array, "T S V 2 2"]

    def stiffness(self, variant: int = 0) -> Float[Array, "T S 2 2"]:
        """K_inst (N/m) under the model's static-force definition ``variant`` (NaN: diverges)."""
        return self.K[..., variant, :, :]


class RelaxedLimit(eqx.Module):
    """The relaxed (static-equilibrium) limit of the probe estimate. Shapes: T, S, V, R = rank.

    ``K`` (N/m): -dF_v dx^-1 of the relaxed equilibrium, NaN where
    ``singular``. ``compliance`` (m/N): d x_site / dF, the site point's
    relaxed displacement per unit probe force F as ``model.point_load``
    applies it (with ``ForceSplit.EACH``, F on each node; NaN where
    singular). ``singular`` (T, S): the reduced stiffness H of the state is
    not positive definite to within rcond (smallest eigenvalue of its
    symmetric part <= rcond times the largest). ``stable`` (T,): H positive
    definite. ``hessian_eigenvalues`` (T, R), N/m: the spectrum of the
    symmetric part (H + H^T)/2 (ascending; that of H for a conservative
    model). ``hessian_antisymmetric_norm`` (T,): ``||(H - H^T)/2||_F / ||H||_F``,
    zero to round-off for a conservative model. ``antisymmetric_norm``
    (T, S, V): ``||(K - K^T)/2||_F / ||K||_F`` of the relaxed point stiffness
    (the fit's measure, :mod:`octoarm.stiffness.fit`).
    ``equilibrium_residual`` (T,), N: ``max |Z^T Phi|`` over admissible
    directions, zero at a static equilibrium.
    """

    K: Float[Array, "T S V 2 2"]
    compliance: Float[Array, "T S 2 2"]
    singular: Bool[Array, "T S"]
    stable: Bool[Array, " T"]
    hessian_eigenvalues: Float[Array, "T R"]
    hessian_antisymmetric_norm: Float[Array, " T"]
    antisymmetric_norm: Float[Array, "T S V"]
    equilibrium_residual: Float[Array, " T"]

    def stiffness(self, variant: int = 0) -> Float[Array, "T S 2 2"]:
        """K_rel (N/m) under the model's static-force definition ``variant`` (NaN: singular)."""
        return self.K[..., variant, :, :]


def _site_columns(model: ProbeableModel, sites):
    """Loads of every (site, direction) column: site s along x, then along y; and the column sites."""
    col_site = jnp.repeat(sites, 2)
    col_dir = jnp.tile(jnp.eye(2, dtype=jnp.float64), (sites.shape[0], 1))
    return col_site, jax.vmap(model.point_load)(col_site, col_dir)


def _site_outputs(model: ProbeableModel, mech: MechanicalModel, state, activation, site, dq, dload):
    """Directional derivative of (site point, static site force variants) along (dq, dload)."""
    q0 = mech.configuration(state)

    def f(q, load):
        st = mech.at_rest(state, q)
        return model.site_point(st, site), model.static_site_force_variants(st, activation, load, site)

    return jax.jvp(f, (q0, model.zero_load()), (dq, dload))[1]


def _columns_to_matrices(dx, df, n_s):
    """(2S, 2), (2S, V, 2) column results -> (S, 2, 2) and (S, V, 2, 2) with force direction last."""
    j_x = jnp.moveaxis(dx.reshape(n_s, 2, 2), 1, -1)
    j_f = jnp.moveaxis(df.reshape(n_s, 2, df.shape[1], 2), 1, -1)
    return j_x, j_f


@kernel(few_times=True)  # one state per call
def _instantaneous_one(model, mech, state, activation, sites):
    n_s = sites.shape[0]
    col_site, dloads = _site_columns(model, sites)
    zero_load = model.zero_load()
    zero_q = jnp.zeros_like(mech.configuration(state))

    def column(site, dload):
        a_col = jax.jvp(lambda load: mech.acceleration(state, activation, load), (zero_load,),
                        (dload,))[1]
        sa, ja = _site_outputs(model, mech, state, activation, site, a_col, jax.tree_util.tree_map(
            jnp.zeros_like, dload))
        _, el = _site_outputs(model, mech, state, activation, site, zero_q, dload)
        return sa, ja, el

    sa, ja, el = jax.vmap(column)(col_site, dloads)
    s_a, j_a = _columns_to_matrices(sa, ja, n_s)
    _, e_l = _columns_to_matrices(sa, el, n_s)
    inv = jnp.linalg.inv(s_a)
    k_disp = -jnp.einsum("svij,sjk->svik", j_a, inv)
    divergence = -2.0 * jnp.einsum("svij,sjk->svik", e_l, inv)
    finite = jnp.max(jnp.abs(e_l), axis=(-1, -2)) <= LOAD_INDEPENDENT_TOL
    k = jnp.where(finite[..., None, None], k_disp, jnp.nan)
    return k, divergence, finite, s_a, k_disp



def _stack_times(fn, states, activations):
    """``fn(state, activation)`` at every time (leading axis), outputs stacked along a new axis 0."""
    n_t = jax.tree_util.tree_leaves(states)[0].shape[0]
    outs = []
    for i in range(n_t):
        outs.append([np.asarray(r) for r in fn(take(states, i), take(activations, i))])
    return [jnp.asarray(np.stack([o[j] for o in outs])) for j in range(len(outs[0]))]


def instantaneous_limit(
    model: ProbeableModel,
    states,
    activations,
    sites,
    mechanics: MechanicalModel | None = None,
) -> InstantaneousLimit:
    """The dt_probe -> 0 limit of the perturbation estimate at every (time, site), exactly.

    Same arguments as :func:`octoarm.stiffness.probe.probe` (``states`` and
    ``activations`` with a leading time axis T; ``sites`` integer indices),
    plus the model's equations of motion (:func:`mechanics_of`). The limit
    is also that of the small-force estimate, so it does not depend on
    F_ext, nor on how the force is split between the two nodes. Returns
    :class:`InstantaneousLimit` (N/m; N s^2/m for the divergence).
    """
    require_x64("instantaneous_limit")
    sites_j = jnp.asarray(check_sites(model, sites))
    mech = mechanics_of(model, mechanics)
    k, div, fin, s_a, k_disp = _stack_times(
        lambda st, act: _instantaneous_one(model, mech, st, act, sites_j), states, activations
    )
    return InstantaneousLimit(k, div, fin, s_a, k_disp)


class ReducedStatics(eqx.Module):
    """The constrained static system of one state (free coordinates only; module docstring).

    ``force`` (m,) N: Phi at the free coordinates. ``jacobian`` (m, m) N/m:
    dPhi/dq. ``constraint_jacobian`` (c, m). ``basis`` (m, r): Z, orthonormal,
    G Z = 0. ``hessian`` (r, r) N/m: H = -Z^T dPhi/dq Z, not symmetrised.
    ``residual`` (c,): the constraint residuals c(q).
    """

    force: Float[Array, " m"]
    jacobian: Float[Array, "m m"]
    constraint_jacobian: Float[Array, "c m"]
    basis: Float[Array, "m r"]
    hessian: Float[Array, "r r"]
    residual: Float[Array, " c"]


def reduced_statics(mech: MechanicalModel, state, activation) -> ReducedStatics:
    """Linearise the static force on the constraint manifold at ``state`` (see module docstring).

    Differentiates ``mech.static_force_field`` and ``mech.constraints`` with
    respect to the free coordinates (forward mode); Z from a complete QR of
    G^T. Traceable (``jit``/``vmap``).
    """
    free = np.flatnonzero(mech.free_coordinates())
    q0 = mech.configuration(state)

    def full(q_free):
        return q0.at[free].set(q_free)

    def phi(q_free):
        return mech.static_force_field(mech.at_rest(state, full(q_free)), activation)[free]

    def cons(q_free):
        return mech.constraints(full(q_free))

    q_free0 = q0[free]
    force = phi(q_free0)
    jac = jax.jacfwd(phi)(q_free0)
    res = cons(q_free0)
    n_c = res.shape[0]
    if n_c:
        g = jax.jacfwd(cons)(q_free0)
        qmat, _ = jnp.linalg.qr(g.T, mode="complete")
        basis = qmat[:, n_c:]
    else:
        g = jnp.zeros((0, free.size), dtype=q0.dtype)
        basis = jnp.eye(free.size, dtype=q0.dtype)
    h = -basis.T @ jac @ basis
    return ReducedStatics(force, jac, g, basis, h, res)


@kernel(few_times=True)  # one state per call
def _relaxed_one(model, mech, state, activation, sites, rcond):
    n_s = sites.shape[0]
    free = np.flatnonzero(mech.free_coordinates())
    rs = reduced_statics(mech, state, activation)
    h = rs.hessian
    lam = jnp.linalg.eigvalsh(0.5 * (h + h.T))  # ascending
    scale = jnp.max(jnp.abs(lam))
    singular = lam[0] <= rcond * scale
    # where singular, solve a harmless stand-in and mask the result below
    h_solve = jnp.where(singular, jnp.eye(h.shape[0], dtype=h.dtype), h)
    col_site, dloads = _site_columns(model, sites)
    n = mech.configuration(state).shape[0]

    def column(site, dload):
        b = rs.basis.T @ mech.generalised_force(state, dload)[free]
        u = jnp.linalg.solve(h_solve, b)  # H itself, with its antisymmetric part
        dq = jnp.zeros(n, dtype=b.dtype).at[free].set(rs.basis @ u)
        return _site_outputs(model, mech, state, activation, site, dq, dload)

    dx, df = jax.vmap(column)(col_site, dloads)
    comp, j_f = _columns_to_matrices(dx, df, n_s)
    k = -jnp.einsum("svij,sjk->svik", j_f, jnp.linalg.inv(comp))
    nan = jnp.full_like(k, jnp.nan)
    k = jnp.where(singular, nan, k)
    comp = jnp.where(singular, jnp.full_like(comp, jnp.nan), comp)
    eq_res = jnp.max(jnp.abs(rs.basis.T @ rs.force))
    h_norm = jnp.linalg.norm(h)
    h_anti = jnp.linalg.norm(0.5 * (h - h.T)) / jnp.where(h_norm > 0, h_norm, 1.0)
    return (k, comp, jnp.broadcast_to(singular, (n_s,)), lam[0] > 0, lam, h_anti,
            antisymmetric_norm(k), eq_res)


def relaxed_limit(
    model: ProbeableModel,
    states,
    activations,
    sites,
    mechanics: MechanicalModel | None = None,
    *,
    rcond: float = DEFAULT_RCOND,
) -> RelaxedLimit:
    """The relaxed limit (rest of the arm in static equilibrium, base clamped) at every (time, site).

    Same arguments as :func:`instantaneous_limit`; ``rcond``: H counts as
    singular when its smallest eigenvalue is below ``rcond`` times its
    largest absolute eigenvalue (zero or negative stiffness directions). Returns
    :class:`RelaxedLimit` (N/m, m/N).
    """
    require_x64("relaxed_limit")
    if not (isinstance(rcond, float) and 0.0 < rcond < 1.0):
        raise ValueError(f"rcond must be a float in (0, 1), got {rcond!r}")
    sites_j = jnp.asarray(check_sites(model, sites))
    mech = mechanics_of(model, mechanics)
    k, comp, sing, stable, lam, h_anti, k_anti, eq_res = _stack_times(
        lambda st, act: _relaxed_one(model, mech, st, act, sites_j, rcond), states, activations
    )
    return RelaxedLimit(k, comp, sing, stable, lam, h_anti, k_anti, eq_res)
