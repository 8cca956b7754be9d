"""The small-force limit of the paper's stiffness estimator, by forward-mode differentiation.

The perturbation estimate (:mod:`octoarm.stiffness.probe`) fits
-dF_k = K dx_k over 16 finite forces f_k. As F_ext -> 0 the probe responses
become linear in the force, dx_k = J_x f_k and dF_k = J_F f_k, with the 2x2
response matrices

    J_x = d x_site(end of probe) / d f,    J_F = d F_static,site(end of probe) / d f

of the very same probe computation, and the least-squares fit becomes exact:

    K_lin = - J_F J_x^-1

Two forward-mode directional derivatives (force along x and along y) through
the probe run give J_x and J_F without any fitting error. The finite
estimate converges to K_lin at second order in F_ext (the probe directions
come in opposite pairs; tests/test_stiffness_linear.py).

Which estimator this is the limit of. For the arm with
``OctopusArmModel.shared_jacobian`` (the default), the pushed copies of a
probe reuse the unpushed copy's Rodas4 matrix W_n = I/(h gamma) - J(y_n) at
every step (:func:`octoarm.sim.integrators.integrate_fixed_shared`). W_n
does not depend on the force, so the tangent of a pushed copy with respect
to the force is the linear recursion, per step n and stage i (Rodas4
coefficients a, c of :mod:`octoarm.sim.integrators`),

    du_i  = dy_n + sum_j a_ij dk_j
    dk_i  = W_n^-1 [ J_f(u_i) du_i + b(u_i) + sum_j c_ij dk_j / h ]
    dy_n+1 = dy_n + sum_j a_6j dk_j + dk_6,     dy_0 = 0

with u_i the unpushed copy's stage points, J_f(u_i) du_i the directional
derivative of the vector field there (:mod:`octoarm.model.linearized`,
equal to ``jax.jvp`` of the acceleration at a fraction of its cost) and
b(u_i) = (0, d acc / d load . dload) the force's direct effect.
:func:`linear_response_stiffness` evaluates this recursion directly:

* one unpushed primal run per time, the 2 S tangents of its S sites batched
  as the trailing (contiguous) axis of one (n, 2 S) array per half of the
  state, every time of a chunk ``vmap``-ed in one compiled call;
* one linearisation per stage point gives the primal vector field (equal to
  the estimator's :func:`octoarm.model.forces.acceleration` to rounding: the
  pressure's parts are summed in another order), the tangent field and, at
  stage 1 (u_1 = y_n), the step's exact Jacobian
  (one nested ``filter_jit``, so JAX traces it once, not six times: 2 s of
  tracing instead of 5.4 s in every new process);
* the six stages are unrolled, so the tableau's coefficients are constants
  and its zeros cost nothing (a ``fori_loop`` over stacked stage arrays
  re-read all six arrays per stage: 25 % slower, 6 s less compilation);
* W_n^-1 is applied as a dense matrix product (``InverseRosenbrockMatrix``);
* a chunk's times are split over the CPU devices (:func:`time_sharding`),
  one per core, which run their shares at once (1.45x on 2 cores: the
  batched matrix products of one program run on one core). W_n is then
  factorised one matrix per LAPACK call (:func:`octoarm.sim.integrators.lu_factor_each`):
  jaxlib's batched LU deadlocks when two devices call it together.

No pushed primal copy is run (at zero force it equals the unpushed one). Other models,
and the arm with ``shared_jacobian=False`` (where the exact per-copy matrix
does depend on the force), go through ``jax.linearize`` of the model's own
``run_batch``, which gives the limit of whatever that method computes.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from octoarm.batching import take, time_sharding
from octoarm.runtime import kernel, require_x64
from octoarm.model.jacobian import jacobian_from_linearization
from octoarm.model.linearized import linearize_acceleration
from octoarm.model.posture import ArmState
from octoarm.sim import integrators
from octoarm.stiffness.interface import OctopusArmModel, ProbeableModel
from octoarm.stiffness.probe import DEFAULT_INTERVAL_S, check_sites, device_split, traced_steps

DEFAULT_TIME_CHUNK = 50  # times per compiled call of the arm's fast path (memory ~ 40 MB per time)
# XLA CPU: hand only the matrix products to YNNPACK, not the elementwise work around them
# (10 % faster for the tangent recursion; jaxlib pinned in pyproject.toml)
XLA_CPU_OPTIONS = {"xla_cpu_experimental_ynn_fusion_type": "LIBRARY_FUSION_TYPE_INDIVIDUAL_DOT"}


class LinearResponse(eqx.Module):
    """Probe response matrices and the small-force stiffness. Shapes: T times, S sites, V variants."""

    J_x: Float[Array, "T S 2 2"]  # m/N: d x_site / d f (columns: force along x, along y)
    J_F: Float[Array, "T S V 2 2"]  # N/N: d F_static,site / d f, per static-force variant
    K: Float[Array, "T S V 2 2"]  # N/m: -J_F J_x^-1

    def stiffness(self, variant: int = 0) -> Float[Array, "T S 2 2"]:
        """K_lin (N/m) under the model's static-force definition ``variant``."""
        return self.K[..., variant, :, :]


def _stiffness_from_response(j_x, j_f):
    """K = -J_F J_x^-1 for J_x (..., 2, 2) and J_F (..., V, 2, 2)."""
    return -jnp.einsum("...vij,...jk->...vik", j_f, jnp.linalg.inv(j_x))


@kernel
def _linear_one_time(model: ProbeableModel, state, activation, sites, duration_s):
    """Generic path: ``jax.linearize`` of the model's batched probe run at one time."""

    def outputs(forces):
        loads = jax.vmap(model.point_load)(sites, forces)
        _, ends = model.run_batch(state, activation, loads, duration_s)
        x = jax.vmap(model.site_point)(ends, sites)
        f = jax.vmap(lambda e, load, s: model.static_site_force_variants(e, activation, load, s))(
            ends, loads, sites
        )
        return x, f

    zeros = jnp.zeros((sites.shape[0], 2))
    _, push = jax.linearize(outputs, zeros)
    unit = jnp.eye(2)
    dx, df = jax.vmap(lambda d: push(jnp.broadcast_to(d, zeros.shape)))(unit)  # (2, S, 2), (2, S, V, 2)
    j_x = jnp.moveaxis(dx, 0, -1)  # (S, 2, 2)
    j_f = jnp.moveaxis(df, 0, -1)  # (S, V, 2, 2)
    return j_x, j_f


def _arm_tangent_probe(model: OctopusArmModel, state: ArmState, activation, sites, duration_s,
                       n_steps):
    """The shared-matrix tangent recursion of the module docstring at one time: (J_x, J_F);
    ``n_steps`` the number of steps (a traced integer: one compilation for every count)."""
    params = model.params
    shape = params.rest_positions.shape
    n = params.rest_positions.size
    n_s = sites.shape[0]
    h = duration_s / jnp.asarray(n_steps, dtype=jnp.float64)
    zero_load = model.zero_load()

    # tangent columns: site s pushed along x (column 2 s) and along y (column 2 s + 1)
    col_site = jnp.repeat(sites, 2)
    col_dir = jnp.tile(jnp.eye(2, dtype=jnp.float64), (n_s, 1))
    dloads = jax.vmap(model.point_load)(col_site, col_dir)  # (C, N+1, 2, 2)
    # the tangents are node-major with the column axis last (2n, C): every operation of the
    # recursion is then a wide vector operation or a matrix product over the columns
    dloads_cols = jnp.moveaxis(dloads, 0, -1)  # (N+1, 2, 2, C)

    @eqx.filter_jit  # traced once, called at all six stages (JAX tracing of the unrolled steps)
    def evaluate(params, u, du_q, du_v, activation, dloads_cols):
        # one linearisation at stage point u: the vector field (v, acc) there, the tangent field
        # d acc = J_f(u) du + b of every column (= jax.jvp, cheaper), and the linearisation itself
        lin = linearize_acceleration(params, u[:n].reshape(shape), u[n:].reshape(shape),
                                     activation, zero_load)
        cols = du_q.shape[-1]
        dacc = lin.apply(du_q.reshape(shape + (cols,)), du_v.reshape(shape + (cols,)), dloads_cols)
        return lin, jnp.concatenate([u[n:], lin.acceleration.ravel()]), dacc.reshape(n, cols)

    a_mat = integrators._A_MAT
    c_mat = integrators._C_MAT

    def combine(coeffs, terms, start, scale=1.0):
        # start + scale sum_j coeffs[j] terms[j], the tableau's zeros skipped (static coefficients)
        out = start
        for c, t in zip(coeffs, terms):
            if c != 0.0:
                out = out + (c * scale) * t
        return out

    def step(_, carry):
        y, dy_q, dy_v = carry
        ks, dkq, dkv = [], [], []
        for i in range(6):  # unrolled: static tableau coefficients, no stage bookkeeping arrays
            u = combine(a_mat[i, :i], ks, y)
            du_q = combine(a_mat[i, :i], dkq, dy_q)
            du_v = combine(a_mat[i, :i], dkv, dy_v)
            lin, field, dacc = evaluate(params, u, du_q, du_v, activation, dloads_cols)
            if i == 0:
                # u_1 = y_n: the estimator's own stage matrix (integrate_fixed_shared), from the
                # same exact Jacobian, applied to every column
                matrix = integrators.InverseRosenbrockMatrix.of(
                    integrators.rosenbrock_matrix_from_jacobian(
                        jacobian_from_linearization(lin), h, lu_factor=integrators.lu_factor_each))
            r = combine(c_mat[i, :i], ks, field, 1.0 / h)  # autonomous: no df/dt term
            dr_q = combine(c_mat[i, :i], dkq, du_v, 1.0 / h)
            dr_v = combine(c_mat[i, :i], dkv, dacc, 1.0 / h)
            ks.append(matrix.solve(r))
            k_q, k_v = matrix.solve_split(dr_q, dr_v)
            dkq.append(k_q)
            dkv.append(k_v)
        y_new = combine(a_mat[5, :5], ks, y) + ks[5]
        dy_q_new = combine(a_mat[5, :5], dkq, dy_q) + dkq[5]
        dy_v_new = combine(a_mat[5, :5], dkv, dy_v) + dkv[5]
        return y_new, dy_q_new, dy_v_new

    y0 = state.flat()
    dy0 = jnp.zeros((n, 2 * n_s), dtype=y0.dtype)
    y_end, dy_q_end, dy_v_end = jax.lax.fori_loop(0, n_steps, step, (y0, dy0, dy0))
    dy_end = jnp.concatenate([dy_q_end, dy_v_end], axis=0)

    end = ArmState.from_flat(y_end, shape)
    d_end = ArmState.from_flat(dy_end.T, shape)  # batched over the columns

    def outputs(s, d_state, dload):
        def f(st, load):
            return model.site_point(st, s), model.static_site_force_variants(st, activation, load, s)

        return jax.jvp(f, (end, zero_load), (d_state, dload))[1]

    dx, df = jax.vmap(outputs)(col_site, d_end, dloads)  # (C, 2), (C, V, 2)
    j_x = jnp.moveaxis(dx.reshape(n_s, 2, 2), 1, -1)  # [site, component, force direction]
    j_f = jnp.moveaxis(df.reshape(n_s, 2, df.shape[1], 2), 1, -1)
    return j_x, j_f


@kernel(options=XLA_CPU_OPTIONS)
def _arm_linear_times(model: OctopusArmModel, states: ArmState, activations, sites, duration_s,
                      n_steps):
    """The arm's fast path for a chunk of times (leading axis), one compiled call; ``model``
    and ``n_steps`` as :func:`~octoarm.stiffness.probe.traced_steps` gives them."""
    return jax.vmap(lambda st, act: _arm_tangent_probe(model, st, act, sites, duration_s,
                                                       n_steps))(states, activations)



def linear_response_stiffness(
    model: ProbeableModel,
    states,
    activations,
    sites,
    interval_s: float = DEFAULT_INTERVAL_S,
    *,
    time_chunk: int = DEFAULT_TIME_CHUNK,
) -> LinearResponse:
    """The F_ext -> 0 limit of the perturbation estimate at every (time, site), exactly.

    Same arguments as :func:`octoarm.stiffness.probe.probe` (states and
    activations with a leading time axis T; ``sites`` integer indices);
    ``interval_s`` is the probe interval dt_probe (s), a traced value (a new interval does not
    recompile). For an :class:`OctopusArmModel` with ``shared_jacobian``
    (the default) the tangent recursion of the module docstring runs
    ``time_chunk`` times per compiled call (the last chunk padded), split
    over the CPU devices (:func:`time_sharding`; the chunk is rounded up to
    a multiple of their number); any
    other model goes through ``jax.linearize`` of its ``run_batch``, one
    time per call. Returns :class:`LinearResponse`: J_x (m/N), J_F (N/N) and
    K = -J_F J_x^-1 (N/m) for every static-force variant of the model.
    """
    require_x64("linear_response_stiffness")
    sites_np = check_sites(model, sites)
    try:
        dur_value = float(interval_s)
    except (TypeError, ValueError):
        dur_value = math.nan
    if not (math.isfinite(dur_value) and dur_value > 0):
        raise ValueError(f"interval_s must be a finite number > 0, got {interval_s!r}")
    if not (isinstance(time_chunk, (int, np.integer)) and time_chunk >= 1):
        raise ValueError(f"time_chunk must be an integer >= 1, got {time_chunk!r}")
    n_t = jax.tree_util.tree_leaves(states)[0].shape[0]
    dur = jnp.asarray(dur_value, dtype=jnp.float64)
    sites_j = jnp.asarray(sites_np)
    outs = []
    if isinstance(model, OctopusArmModel) and model.shared_jacobian:
        chunk, place = device_split(model, min(int(time_chunk), n_t))  # as the probes split
        kmodel, n_steps = traced_steps(model)  # one compilation for every probe_steps
        for start in range(0, n_t, chunk):
            idx = jnp.asarray(np.arange(start, start + chunk).clip(max=n_t - 1))
            res = _arm_linear_times(kmodel, place(take(states, idx)),
                                    place(take(activations, idx)), sites_j, dur, n_steps)
            m = min(chunk, n_t - start)
            outs.append([np.asarray(r)[:m] for r in res])
    else:
        for i in range(n_t):
            res = _linear_one_time(model, take(states, i), take(activations, i), sites_j, dur)
            outs.append([np.asarray(r)[None] for r in res])
    j_x, j_f = (jnp.asarray(np.concatenate([o[j] for o in outs])) for j in range(2))
    return LinearResponse(j_x, j_f, _stiffness_from_response(j_x, j_f))
