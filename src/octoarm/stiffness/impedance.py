"""The full point impedance of a boundary: 3x3 stiffness K, damping B and inertia over (x, y, theta).

Issue 17; STIFFNESS.md 5 ("rotational stiffness; damping"). A *site* is a
boundary between two segments, i.e. a pair of nodes, ventral v and dorsal d.
Its coordinates are

    xi = (x, y, theta),   (x, y) = (v + d)/2,   theta = angle of d - v from +y (rad, CCW),

and the boundary's width w = ``abs(d - v)`` completes them to the four coordinates
of the two nodes. The generalised forces conjugate to xi (virtual work
F . dc + M dtheta) are the *total* force on the two nodes and the *couple*
about the midpoint: a couple M is the pair of equal and opposite forces
+-(M/w) n on d and v, n the unit normal to the boundary (d - v rotated
+90 deg). So a load w = (F_x, F_y, M) is the nodal load J^T w, J = dxi/dq:
F/2 on each node plus the couple. (The 2x2 engine's site force is the *mean*
of the two nodes' static forces, half their total: its K is half the
translational stiffness here, whatever its ``ForceSplit``;
:func:`probe_convention` converts.)

Stiffness (the relaxed limit, exact)
------------------------------------
Hold the generalised load w at the site and let the arm settle into static
equilibrium (base clamped, constant areas): the relaxed limit of
:mod:`octoarm.stiffness.limits`, extended to the couple. With A = -dPhi/dq
(free coordinates; Phi the configuration-only static force) and G = dc/dq
the constraint Jacobian, the loaded equilibrium's first-order change solves
the bordered (KKT) system

    [A  G^T] [dq]   [J^T w]
    [G   0 ] [nu] = [  0  ],     C = J dq / w  (3x3 compliance),   K = C^-1,

which is H u = Z^T J^T w of :mod:`octoarm.stiffness.limits` without forming
the null-space basis Z (so K is differentiable, for design). K is the
Hessian of the potential on the constraint manifold in the coordinates xi:
symmetric for conservative static forces. Its translational block with theta
held is ``K[:2, :2]``; with theta free (no couple, as the 2x2 engine
pushes) the translational stiffness is the Schur complement
``K_translational = K_tt - K_tr K_rr^-1 K_rt``, the 2x2 relaxed limit for the
total force. Flags as :class:`~octoarm.stiffness.limits.RelaxedLimit`.

Damping (exact by automatic differentiation)
--------------------------------------------
The velocity-dependent physical forces f_v(q, v) of the model
(``MechanicalModel.velocity_force_field``: muscle damping, water drag, the
dynamic pressure; not the numerical Baumgarte term), their generalised force
at the site Q_v = L^T f_v, and the site velocity lifted to the arm as the
boundary's rigid motion (its two nodes move with xi' at constant width, the
rest of the arm keeps its velocity): v = v0 + L xi', L = (dxi4/dq_nodes)^-1
restricted to xi. Then

    B = -dQ_v / dxi' = -L^T (df_v/dv) L     (N s/m, N s/rad, N m s/rad),

at the state's own velocity v0 (at rest the quadratic drag contributes
nothing; on a moving arm it does). :func:`velocity_perturbation_damping` is
the same by central differences of the site velocity.

Inertia
-------
The effective (operational-space) inertia of the site: with a = dq''/dQ the
constrained acceleration per unit generalised force (the pressure answering
the push, MODEL.md 5.4), Lambda = (J a J^T)^-1 (kg, kg m/rad, kg m^2/rad^2):
the site's acceleration xi'' = Lambda^-1 w under a load w from rest.

Perturbation estimate of K
--------------------------
:func:`probe_impedance` pushes the site from the state with loads of force
F_ext in ``n_directions`` directions and with couples +-M_ext, runs the model
(``ProbeableModel.run_batch``) over the interval, and fits
-dQ_static = K dxi by least squares (dQ_static: the generalised static force
at the site, ``MechanicalModel.loaded_static_force``, pushed minus unpushed),
as the 2x2 engine does. From a static equilibrium with a long interval it
tends to the exact K (the transients decay); ``tests/test_impedance.py``.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from octoarm.batching import as_jax, take
from octoarm.model.layout import DORSAL, VENTRAL
from octoarm.model.params import ArmParams
from octoarm.runtime import kernel, require_x64
from octoarm.stiffness.ellipse import antisymmetric_norm
from octoarm.stiffness.interface import OctopusArmModel, ProbeableModel
from octoarm.stiffness.limits import (
    DEFAULT_RCOND,
    MechanicalModel,
    mechanics_of,
    reduced_statics,
)
from octoarm.stiffness.probe import check_sites, probe_directions


def arm_boundary_nodes(params: ArmParams) -> np.ndarray:
    """(N, 2) node indices (ventral, dorsal) of sites 0..N-1 (boundaries 1..N) in the arm's
    positions viewed as (2(N+1), 2) nodes (layout of :mod:`octoarm.model.layout`)."""
    b = np.arange(1, params.n_segments + 1)
    return np.stack([2 * b + VENTRAL, 2 * b + DORSAL], axis=1)


def site_nodes_of(model: ProbeableModel, nodes=None) -> np.ndarray:
    """The (n_sites, 2) node pairs of ``model``'s sites: ``nodes`` if given, the boundaries
    of an :class:`OctopusArmModel`; else a ``TypeError`` asking for them."""
    if nodes is not None:
        nodes = np.asarray(nodes, dtype=np.int64)
        if nodes.shape != (model.n_sites, 2):
            raise ValueError(f"nodes must have shape ({model.n_sites}, 2) (ventral, dorsal node of "
                             f"every site), got {nodes.shape}")
        return nodes
    if isinstance(model, OctopusArmModel):
        return arm_boundary_nodes(model.params)
    raise TypeError(f"{type(model).__name__}: pass nodes=, the (ventral, dorsal) node indices of "
                    "every site in the configuration viewed as (n_nodes, 2)")


def site_coordinates(q: Float[Array, " n"], pair) -> Float[Array, " 4"]:
    """(x, y, theta, w) of the boundary with node pair ``pair`` = (ventral, dorsal) indices:
    midpoint (m), angle of d - v from +y (rad, counter-clockwise), width ``abs(d - v)`` (m)."""
    p = q.reshape(-1, 2)
    pv, pd = p[pair[0]], p[pair[1]]
    c = 0.5 * (pv + pd)
    b = pd - pv
    return jnp.stack([c[0], c[1], jnp.arctan2(-b[0], b[1]), jnp.linalg.norm(b)])


def _site_maps(q, pair):
    """J = dxi/dq (3, n) and the rigid lift L (n, 3): the velocity of the two nodes moving the
    boundary with xi' at constant width (L^T is the generalised-force map: total force and
    couple about the midpoint)."""
    j4 = jax.jacfwd(site_coordinates)(q, pair)  # (4, n)
    idx = jnp.stack([2 * pair[0], 2 * pair[0] + 1, 2 * pair[1], 2 * pair[1] + 1])
    lift_nodes = jnp.linalg.inv(j4[:, idx])[:, :3]  # (4, 3)
    lift = jnp.zeros((q.shape[0], 3), dtype=q.dtype).at[idx].set(lift_nodes)
    return j4[:3], lift


def _as_load(model: ProbeableModel, vec):
    zero = model.zero_load()
    return vec.reshape(zero.shape)


def _check_nodal(model: ProbeableModel, mech: MechanicalModel, state) -> None:
    n = int(np.size(mech.configuration(state)))
    if int(np.size(model.zero_load())) != n:
        raise ValueError(f"{type(model).__name__}: the impedance needs nodal coordinates (a load "
                         f"of {n} values, one per coordinate), its load has "
                         f"{int(np.size(model.zero_load()))}")


def relaxed_site_compliance(mech: MechanicalModel, state, activation, pairs) -> Float[Array, "S 3 3"]:
    """The relaxed 3x3 compliances (m/N, rad/(N m), ...) of the sites with node pairs ``pairs``
    (S, 2), by one KKT system of the module docstring with a right-hand side per site.
    Differentiable in the state and the activation."""
    free = np.flatnonzero(mech.free_coordinates())
    q0 = mech.configuration(state)

    def full(q_free):
        return q0.at[free].set(q_free)

    def phi(q_free):
        return mech.static_force_field(mech.at_rest(state, full(q_free)), activation)[free]

    q_free0 = q0[free]
    a = -jax.jacfwd(phi)(q_free0)
    g = jax.jacfwd(lambda qf: mech.constraints(full(qf)))(q_free0)
    return _kkt_compliance(q0, free, a, g, pairs)


def _kkt_compliance(q0, free, a, g, pairs) -> Float[Array, "S 3 3"]:
    """:func:`relaxed_site_compliance` from the configuration ``q0``, the free coordinates'
    indices ``free``, ``a`` = -dPhi/dq (m, m) N/m and the constraint Jacobian ``g`` (c, m)."""
    j_free = jax.vmap(lambda pr: _site_maps(q0, pr)[0][:, free])(pairs)  # (S, 3, m)
    m, c = a.shape[0], g.shape[0]
    n_s = j_free.shape[0]
    kkt = jnp.block([[a, g.T], [g, jnp.zeros((c, c), dtype=a.dtype)]])
    cols = jnp.transpose(j_free, (2, 0, 1)).reshape(m, n_s * 3)  # column (s, i): J_s[i]^T
    rhs = jnp.concatenate([cols, jnp.zeros((c, n_s * 3), dtype=a.dtype)])
    dq = jnp.linalg.solve(kkt, rhs)[:m].reshape(m, n_s, 3)
    return jnp.einsum("sim,msj->sij", j_free, dq)


def schur_translational(k: Float[Array, "... 3 3"]) -> Float[Array, "... 2 2"]:
    """Translational stiffness with theta free: K_tt - K_tr K_rr^-1 K_rt (N/m, total force)."""
    return k[..., :2, :2] - k[..., :2, 2:] @ k[..., 2:, :2] / k[..., 2:, 2:]


def probe_convention(k_translational: Float[Array, "... 2 2"]) -> Float[Array, "... 2 2"]:
    """The 2x2 stiffness in the 2x2 engine's convention (N/m): its site force is the *mean* of
    the two nodes' static forces (STIFFNESS.md 2.4), half their total, so its K is half the
    total-force stiffness, whichever ``ForceSplit`` pushes (``tests/test_impedance.py``)."""
    return 0.5 * k_translational


class PointImpedance(eqx.Module):
    """The 3x3 point impedance over (x, y, theta) at every (time, site); module docstring.

    ``K`` (T, S, 3, 3): relaxed stiffness, N/m (translation), N/rad (coupling), N m/rad
    (rotation); NaN where ``singular``. ``compliance``: its inverse. ``K_translational``
    (T, S, 2, 2) N/m: theta free, total force. ``B`` (T, S, 3, 3): damping, N s/m, N s/rad,
    N m s/rad. ``inertia`` (T, S, 3, 3): kg, kg m/rad, kg m^2/rad^2. ``singular`` (T, S),
    ``stable`` (T,), ``equilibrium_residual`` (T,) N, as
    :class:`~octoarm.stiffness.limits.RelaxedLimit`. ``antisymmetric_norm`` (T, S):
    ||(K - K^T)/2||_F / ||K||_F with K scaled to unit diagonal (mixed units).
    """

    K: Float[Array, "T S 3 3"]
    compliance: Float[Array, "T S 3 3"]
    K_translational: Float[Array, "T S 2 2"]
    B: Float[Array, "T S 3 3"]
    inertia: Float[Array, "T S 3 3"]
    singular: Bool[Array, "T S"]
    stable: Bool[Array, " T"]
    equilibrium_residual: Float[Array, " T"]
    antisymmetric_norm: Float[Array, "T S"]


def _unit_diagonal(k):
    d = jnp.sqrt(jnp.abs(jnp.diagonal(k, axis1=-2, axis2=-1)))
    d = jnp.where(d > 0, d, 1.0)
    return k / (d[..., :, None] * d[..., None, :])


@kernel(few_times=True)  # one time per call
def _impedance_one(model, mech, state, activation, pairs, rcond):
    rs = reduced_statics(mech, state, activation)
    h = rs.hessian
    lam = jnp.linalg.eigvalsh(0.5 * (h + h.T))
    singular = lam[0] <= rcond * jnp.max(jnp.abs(lam))
    q0 = mech.configuration(state)
    # the KKT system of relaxed_site_compliance from the statics' own Jacobians, not again
    comps = _kkt_compliance(q0, np.flatnonzero(mech.free_coordinates()), -rs.jacobian,
                            rs.constraint_jacobian, pairs)

    def per_site(pair, comp):
        k = jnp.linalg.inv(comp)
        j, lift = _site_maps(q0, pair)

        def f_v(xi_dot):
            return mech.velocity_force_field(_with_velocity_added(mech, state, lift @ xi_dot),
                                             activation)

        b = -lift.T @ jax.jacfwd(f_v)(jnp.zeros(3, dtype=q0.dtype))

        def acc(load_vec):
            return mech.acceleration(state, activation, _as_load(model, load_vec))

        zero = jnp.zeros(q0.shape[0], dtype=q0.dtype)
        a_cols = jax.vmap(lambda col: jax.jvp(acc, (zero,), (col,))[1], in_axes=1,
                          out_axes=1)(j.T)
        inertia = jnp.linalg.inv(j @ a_cols)
        return k, comp, b, inertia

    k, comp, b, inertia = jax.vmap(per_site)(pairs, comps)
    nan = jnp.full_like(k, jnp.nan)
    k = jnp.where(singular, nan, k)
    comp = jnp.where(singular, nan, comp)
    eq_res = jnp.max(jnp.abs(rs.basis.T @ rs.force))
    return (k, comp, schur_translational(k), b, inertia,
            jnp.broadcast_to(singular, (pairs.shape[0],)), lam[0] > 0, eq_res,
            antisymmetric_norm(_unit_diagonal(k)))


def _with_velocity_added(mech: MechanicalModel, state, dv):
    """``state`` with its velocities increased by ``dv`` (n,), for nodal-coordinate models whose
    state has ``positions`` and ``velocities`` fields of the configuration's shape."""
    vel = state.velocities
    return eqx.tree_at(lambda s: s.velocities, state, vel + dv.reshape(vel.shape))



def _n_times(states) -> int:
    return int(jax.tree_util.tree_leaves(states)[0].shape[0])


def point_impedance(
    model: ProbeableModel,
    states,
    activations,
    sites,
    mechanics: MechanicalModel | None = None,
    *,
    nodes=None,
    rcond: float = DEFAULT_RCOND,
) -> PointImpedance:
    """K, B and the inertia of every site in ``sites`` at every time (leading axis T of
    ``states`` and ``activations``), exactly (module docstring).

    ``nodes``: the (n_sites, 2) (ventral, dorsal) node indices, needed for models other than
    the arm. The state must carry ``velocities`` of the configuration's shape (B is taken at
    them). Returns :class:`PointImpedance`.
    """
    require_x64("point_impedance")
    sites_np = check_sites(model, sites)
    mech = mechanics_of(model, mechanics)
    pairs = jnp.asarray(site_nodes_of(model, nodes)[sites_np])
    outs = []
    for i in range(_n_times(states)):
        st = take(states, i)
        if i == 0:
            _check_nodal(model, mech, st)
        outs.append([np.asarray(o) for o in _impedance_one(model, mech, st,
                                                           take(activations, i), pairs, rcond)])
    stacked = [as_jax(np.stack([o[j] for o in outs])) for j in range(len(outs[0]))]
    return PointImpedance(*stacked)


@kernel
def _fd_damping_one(mech, state, activation, pairs, step):
    q0 = mech.configuration(state)

    def per_site(pair):
        _, lift = _site_maps(q0, pair)

        def column(e):
            plus = mech.velocity_force_field(_with_velocity_added(mech, state, lift @ (step * e)),
                                             activation)
            minus = mech.velocity_force_field(_with_velocity_added(mech, state, -lift @ (step * e)),
                                              activation)
            return -lift.T @ (plus - minus) / (2.0 * step)

        return jax.vmap(column, out_axes=1)(jnp.eye(3, dtype=q0.dtype))

    return jax.vmap(per_site)(pairs)


def velocity_perturbation_damping(
    model: ProbeableModel,
    states,
    activations,
    sites,
    mechanics: MechanicalModel | None = None,
    *,
    step: float = 1e-4,
    nodes=None,
) -> Float[Array, "T S 3 3"]:
    """B by perturbing the site velocity: central differences of the site's velocity-dependent
    generalised force, step ``step`` (m/s and rad/s) in each of x', y', theta' (module docstring)."""
    require_x64("velocity_perturbation_damping")
    if not (isinstance(step, float) and step > 0.0):
        raise ValueError(f"step must be a positive float (m/s, rad/s), got {step!r}")
    sites_np = check_sites(model, sites)
    mech = mechanics_of(model, mechanics)
    pairs = jnp.asarray(site_nodes_of(model, nodes)[sites_np])
    return jnp.stack([_fd_damping_one(mech, take(states, i), take(activations, i), pairs,
                                      jnp.asarray(step)) for i in range(_n_times(states))])


class ImpedanceEstimate(eqx.Module):
    """The perturbation estimate of the 3x3 K at every (time, site).

    ``K`` (T, S, 3, 3) in the units of :class:`PointImpedance`. ``fit_residual`` (T, S):
    ||dxi K^T + dQ||_F / ||dQ||_F over the pushes.
    """

    K: Float[Array, "T S 3 3"]
    fit_residual: Float[Array, "T S"]


@kernel
def _probe_one(model, mech, state, activation, pair, gen_loads, interval_s):
    q0 = mech.configuration(state)
    j, _ = _site_maps(q0, pair)
    loads = jax.vmap(lambda w: _as_load(model, j.T @ w))(gen_loads)
    zero = model.zero_load()
    ref, ends = model.run_batch(state, activation, loads, interval_s)

    def site_measures(st, load):
        q = mech.configuration(st)
        _, lift = _site_maps(q, pair)
        xi = site_coordinates(q, pair)[:3]
        f = mech.loaded_static_force(st, activation, load)
        return xi, lift.T @ f

    xi_ref, q_ref = site_measures(ref, zero)
    xi, qs = jax.vmap(site_measures)(ends, loads)
    dxi = xi - xi_ref
    dq = qs - q_ref
    kt, *_ = jnp.linalg.lstsq(dxi, -dq)
    k = kt.T
    res = jnp.linalg.norm(dxi @ kt + dq) / jnp.linalg.norm(dq)
    return k, res


def probe_impedance(
    model: ProbeableModel,
    states,
    activations,
    sites,
    mechanics: MechanicalModel | None = None,
    *,
    force_n: float = 0.01,
    moment_nm: float = 1e-4,
    interval_s: float = 2e-3,
    n_directions: int = 16,
    nodes=None,
) -> ImpedanceEstimate:
    """The 3x3 K by the perturbation method: ``n_directions`` pushes of ``force_n`` (N, total on
    the boundary) at angles 2 pi k / n and two couples of +-``moment_nm`` (N m), each held for
    ``interval_s`` (s) from the state; least squares -dQ = K dxi (module docstring)."""
    require_x64("probe_impedance")
    for name, value in (("force_n", force_n), ("moment_nm", moment_nm), ("interval_s", interval_s)):
        if not (isinstance(value, float) and value > 0.0):
            raise ValueError(f"{name} must be a positive float, got {value!r}")
    if not (isinstance(n_directions, int) and n_directions >= 3):
        raise ValueError(f"n_directions must be an integer >= 3, got {n_directions!r}")
    sites_np = check_sites(model, sites)
    mech = mechanics_of(model, mechanics)
    pairs = site_nodes_of(model, nodes)[sites_np]
    forces = force_n * probe_directions(n_directions)
    gen = jnp.concatenate([
        jnp.concatenate([forces, jnp.zeros((n_directions, 1))], axis=1),
        jnp.array([[0.0, 0.0, moment_nm], [0.0, 0.0, -moment_nm]]),
    ])
    ks, rs = [], []
    for i in range(_n_times(states)):
        st, act = take(states, i), take(activations, i)
        if i == 0:
            _check_nodal(model, mech, st)
        row = [_probe_one(model, mech, st, act, jnp.asarray(p), gen, jnp.asarray(interval_s))
               for p in pairs]
        ks.append(np.stack([np.asarray(k) for k, _ in row]))
        rs.append(np.stack([np.asarray(r) for _, r in row]))
    return ImpedanceEstimate(jnp.asarray(np.stack(ks)), jnp.asarray(np.stack(rs)))
