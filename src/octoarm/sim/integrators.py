"""Stiff time integration: the Rodas4 Rosenbrock method with an exact Jacobian.

The arm is stiff (MODEL.md 4.7, 8: active-muscle viscous time constants near
1e-7 s at the tip against a motion of about 1 s), so an explicit method at an
elastic-resolving step is unstable. octoarm integrates the first-order system
y' = f(t, y) with Rodas4 (Hairer & Wanner, *Solving ODEs II*, 2nd ed., 1996,
section IV.7; coefficients of their code RODAS): a 6-stage, order-4,
L-stable, stiffly accurate Rosenbrock method with an embedded order-3
solution. Each step needs the exact Jacobian J = df/dy, computed by forward
mode automatic differentiation (``jax.jacfwd``), one LU factorisation of
(I/(h gamma) - J) and six solves; there is no Newton iteration to diverge.

Stages (k_i are increments, W = I/(h gamma) - J)::

    W k_i = f(t + c_i h, y + sum_j a_ij k_j) + sum_j (C_ij / h) k_j + h d_i df/dt
    y_new = y + sum_j a_6j k_j + k_6,  error estimate = k_6

The step size is adapted with the standard controller
h_new = h min(fac_max, max(fac_min, safety err^(-1/4))) on the RMS of the
error scaled by ``atol + rtol max(|y|, |y_new|)``.

The same step function runs in :func:`integrate_adaptive` (``simulate``) and
:func:`integrate_fixed` (stiffness probes, where every copy of a batch must
take identical steps so that perturbed-minus-unperturbed differences are
smooth in the applied force). Both are pure, ``jit``- and ``vmap``-able.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np
from jaxtyping import Array, Float

# Rodas4 coefficients (Hairer & Wanner 1996, RODAS; gamma = 1/4).
GAMMA = 0.25
A = {
    (2, 1): 1.544,
    (3, 1): 0.9466785280815826,
    (3, 2): 0.2557011698983284,
    (4, 1): 3.314825187068521,
    (4, 2): 2.896124015972201,
    (4, 3): 0.9986419139977817,
    (5, 1): 1.221224509226641,
    (5, 2): 6.019134481288629,
    (5, 3): 12.53708332932087,
    (5, 4): -0.6878860361058950,
}
C = {
    (2, 1): -5.6688,
    (3, 1): -2.430093356833875,
    (3, 2): -0.2063599157091915,
    (4, 1): -0.1073529058151375,
    (4, 2): -9.594562251023355,
    (4, 3): -20.47028614809616,
    (5, 1): 7.496443313967647,
    (5, 2): -10.24680431464352,
    (5, 3): -33.99990352819905,
    (5, 4): 11.70890893206160,
    (6, 1): 8.083246795921522,
    (6, 2): -7.981132988064893,
    (6, 3): -31.52159432874371,
    (6, 4): 16.31930543123136,
    (6, 5): -6.058818238834054,
}
CT = {2: 0.386, 3: 0.21, 4: 0.63, 5: 1.0, 6: 1.0}
D = {1: 0.25, 2: -0.1043, 3: 0.1035, 4: -0.0362, 5: 0.0, 6: 0.0}

ORDER = 4

# An acceleration function acc(t, q, v) -> (n,) of a second-order system q'' = acc.
AccelerationFn = Callable[[Array, Array, Array], Array]


def _tableau() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Rodas4 as uniform stage arrays: u_i = y + a[i] @ k, rhs_i = f(t + c_i h, u_i) + h d_i f_t + c[i] @ k / h.

    Stage 6 starts from y5 + k5 (a[5] = a[4] with a_65 = 1); y_new = u_6 + k_6.
    """
    a = np.zeros((6, 6))
    c = np.zeros((6, 6))
    for (i, j), v in A.items():
        a[i - 1, j - 1] = v
    a[5, :4] = a[4, :4]
    a[5, 4] = 1.0
    for (i, j), v in C.items():
        c[i - 1, j - 1] = v
    ct = np.array([0.0] + [CT[i] for i in range(2, 7)])
    d = np.array([D[i] for i in range(1, 7)])
    return a, c, ct, d


_A_MAT, _C_MAT, _C_T, _D_VEC = _tableau()


class RosenbrockMatrix(eqx.Module):
    """The factorised stage matrix of one step: LU of (alpha I - A_v - A_q/alpha), A_q, alpha."""

    lu: tuple
    a_q: Array
    alpha: Array

    def solve(self, r: Float[Array, " 2n"]) -> Float[Array, " 2n"]:
        """Solve (I/(h gamma) - J) k = r for k, J = [[0, I], [A_q, A_v]]."""
        n = r.shape[0] // 2
        return jnp.concatenate(self.solve_split(r[:n], r[n:]))

    def solve_split(self, r_q, r_v) -> tuple[Array, Array]:
        """:meth:`solve` with r = (r_q, r_v) given and k = (k_q, k_v) returned in halves.

        Each half is (n,) or (n, C) for C right-hand sides at once.
        """
        k_v = self.solve_reduced(r_v + self.a_q @ r_q / self.alpha)
        return (r_q + k_v) / self.alpha, k_v

    def solve_reduced(self, b: Float[Array, " n"]) -> Float[Array, " n"]:
        """Solve (alpha I - A_v - A_q/alpha) x = b with the LU factors."""
        return jsl.lu_solve(self.lu, b)


def _row_lower_inverse(lower) -> Array:
    """Inverse of a small lower-triangular matrix by forward substitution, one row per iteration."""
    n = lower.shape[0]
    eye = jnp.eye(n, dtype=lower.dtype)

    def row(i, x):  # x_i = (e_i - L_i x) / L_ii: rows from i on are still zero
        return x.at[i].set((eye[i] - lower[i] @ x) / lower[i, i])

    return jax.lax.fori_loop(0, n, row, jnp.zeros_like(lower))


def triangular_inverse(lower, levels: int = 2) -> Array:
    """Inverse of lower-triangular matrices (..., n, n) with non-zero diagonal, blockwise.

    The diagonal blocks of size n / 2^levels are inverted together (one
    ``fori_loop`` of n / 2^levels rows, ``vmap``-ed over the blocks), then
    merged pairwise, [[A, 0], [C, B]]^-1 = [[A^-1, 0], [-B^-1 C A^-1, B^-1]],
    with matrix products: n / 2^levels sequential steps instead of n. Falls
    back to fewer levels where n is not divisible.
    """
    n = lower.shape[-1]
    while levels > 0 and (n % 2**levels or n // 2**levels < 2):
        levels -= 1
    size = n // 2**levels
    starts = range(0, n, size)
    leaves = jnp.stack([lower[..., r : r + size, r : r + size] for r in starts], axis=-3)
    flat = leaves.reshape((-1, size, size))
    blocks = list(jnp.moveaxis(jax.vmap(_row_lower_inverse)(flat).reshape(leaves.shape), -3, 0))
    while len(blocks) > 1:
        merged = []
        for j in range(0, len(blocks), 2):
            a_inv, b_inv = blocks[j], blocks[j + 1]
            r = j * size
            c = lower[..., r + size : r + 2 * size, r : r + size]
            zero = jnp.zeros_like(a_inv)
            top = jnp.concatenate([a_inv, zero], axis=-1)
            bottom = jnp.concatenate([-(b_inv @ (c @ a_inv)), b_inv], axis=-1)
            merged.append(jnp.concatenate([top, bottom], axis=-2))
        blocks = merged
        size *= 2
    return blocks[0]


def lu_inverse(lu) -> Array:
    """A^-1 from the LAPACK factors (lu, pivots) of ``jax.scipy.linalg.lu_factor`` (P A = L U).

    A^-1 = U^-1 L^-1 P, with both triangular inverses from
    :func:`triangular_inverse` (U^-1 as the flipped inverse of the lower
    triangular J U J, J the reversal, both computed together), in plain XLA
    operations. LAPACK's multi-right-hand-side triangular solve (``lu_solve``
    of an identity) ran 50-100 times slower on the shared 2-core machine
    (OpenBLAS threads spinning against other processes), and a row-by-row
    substitution (2n sequential steps) cost 18 % of the exact small-force
    limit; the inverse is then applied to every tangent column as one matrix
    product (:class:`InverseRosenbrockMatrix`).
    """
    factors, pivots = lu
    n = factors.shape[0]
    eye = jnp.eye(n, dtype=factors.dtype)
    unit_lower = jnp.tril(factors, -1) + eye
    flipped_upper = jnp.triu(factors)[::-1, ::-1]  # lower triangular
    inv = triangular_inverse(jnp.stack([unit_lower, flipped_upper]))
    l_inv, u_inv = inv[0], inv[1][::-1, ::-1]
    # P = I[perm] (LAPACK's row interchanges, row i swapped with pivots[i], in order), so
    # L^-1 P = L^-1[:, perm^-1]: a column gather instead of a matrix product
    perm = jax.lax.linalg.lu_pivots_to_permutation(pivots, n)
    inv_perm = jnp.zeros_like(perm).at[perm].set(jnp.arange(n, dtype=perm.dtype))
    return u_inv @ l_inv[:, inv_perm]


class InverseRosenbrockMatrix(RosenbrockMatrix):
    """A :class:`RosenbrockMatrix` that also holds the explicit inverse of its reduced matrix.

    :meth:`solve` applies the inverse as a matrix product instead of two
    triangular solves: the same k to rounding (the reduced matrix
    alpha I - A_v - A_q/alpha is well conditioned for the small fixed steps of
    a probe), and a ``vmap`` over many right-hand sides becomes one matrix
    product (LAPACK's many-right-hand-side triangular solve was the slowest
    part of a batched probe on the 2-core machine).
    """

    inverse: Array

    def solve_reduced(self, b: Float[Array, " n"]) -> Float[Array, " n"]:
        """x = inverse @ b."""
        return self.inverse @ b

    @classmethod
    def of(cls, matrix: RosenbrockMatrix) -> InverseRosenbrockMatrix:
        """Add the explicit inverse (:func:`lu_inverse`) to a factorised matrix."""
        return cls(matrix.lu, matrix.a_q, matrix.alpha, lu_inverse(matrix.lu))


def rosenbrock_matrix(acc: AccelerationFn, t, y, h, jac_fn=None, *,
                      lu_factor=jsl.lu_factor) -> RosenbrockMatrix:
    """Exact Jacobian of acc at (t, y), reduced and factorised for step h.

    ``jac_fn(t, q, v) -> (n, 2n)`` supplies d acc / d(q, v) (e.g. the arm's
    structured :func:`octoarm.model.jacobian.acceleration_jacobian`); by
    default it is ``jax.jacfwd`` of ``acc``. ``lu_factor``: see
    :func:`rosenbrock_matrix_from_jacobian`.
    """
    n = y.shape[0] // 2
    if jac_fn is None:
        jac = jax.jacfwd(lambda yy: acc(t, yy[:n], yy[n:]))(y)
    else:
        jac = jac_fn(t, y[:n], y[n:])
    return rosenbrock_matrix_from_jacobian(jac, h, lu_factor=lu_factor)


def _blas_controller():
    """The BLAS libraries loaded now (about 2 ms to find): a library loaded after an earlier call
    (SciPy's second OpenBLAS, say) is limited too, which a controller built once would miss."""
    from threadpoolctl import ThreadpoolController

    return ThreadpoolController()


@contextlib.contextmanager
def one_lapack_thread() -> Iterator[None]:
    """Run the enclosed (compiled) calls with one BLAS/LAPACK thread, restoring the count after.

    jaxlib's CPU LU (``getrf``) and triangular solves call the OpenBLAS that
    ships with SciPy, which splits a factorisation over its threads once the
    matrix has 10^4 entries or more: the arm's reduced stage matrix from N = 24
    segments on. On the shared 2-core machine those threads spin against the
    other processes: a default-reach step at N = 40 took 140-250 ms instead of
    3-9 ms (4-7 against 115-330 steps/s measured in the same hour, at every
    commit from the first benchmark on; issue 19). The integrators' matrices
    are small enough that one thread is always faster. The limit applies to
    the whole process while the block runs (OpenBLAS has one thread setting).
    """
    with _blas_controller().limit(limits=1, user_api="blas"):
        yield


@jax.custom_batching.custom_vmap
def lu_factor_each(a: Float[Array, "n n"]):
    """``jax.scipy.linalg.lu_factor`` of one matrix per LAPACK call, also under ``vmap``.

    Under ``vmap`` the batch is factorised by a sequential ``lax.map`` instead
    of one batched LAPACK call (same factors). jaxlib's batched LAPACK kernels
    (0.10.2) split the batch over XLA's intra-op thread pool and block a pool
    thread until the pieces finish; two programs doing that at once on a
    2-thread pool wait on each other forever (seen in ``gdb`` with a
    computation sharded over two CPU devices; calling one compiled program
    from two Python threads hung the same way). A single matrix per call
    runs inline. On one device it costs about 4 % of the small-force
    limit, which uses it (:mod:`octoarm.stiffness.linear`).
    """
    return jsl.lu_factor(a)


@lu_factor_each.def_vmap
def _lu_factor_each_vmap(axis_size, in_batched, a):
    del axis_size
    if not in_batched[0]:
        return jsl.lu_factor(a), (False, False)
    return jax.lax.map(lu_factor_each, a), (True, True)


def rosenbrock_matrix_from_jacobian(jac: Float[Array, "n 2n"], h, *,
                                    lu_factor=jsl.lu_factor) -> RosenbrockMatrix:
    """:func:`rosenbrock_matrix` from a given d acc / d(q, v) (n, 2n) (1/s^2, 1/s), step h (s).

    ``lu_factor``: the factorisation, ``jax.scipy.linalg.lu_factor`` or
    :func:`lu_factor_each` (for programs that may run concurrently).
    """
    n = jac.shape[0]
    a_q, a_v = jac[:, :n], jac[:, n:]
    alpha = 1.0 / (h * GAMMA)
    lu = lu_factor(alpha * jnp.eye(n, dtype=jac.dtype) - a_v - a_q / alpha)
    return RosenbrockMatrix(lu, a_q, alpha)


def rodas4_stages(acc: AccelerationFn, t, y, h, matrix: RosenbrockMatrix, dfdt):
    """The six Rodas4 stages with a given factorised matrix; returns (y_new, k_6)."""
    n = y.shape[0] // 2
    a_mat = jnp.asarray(_A_MAT, dtype=y.dtype)
    c_mat = jnp.asarray(_C_MAT, dtype=y.dtype)
    c_t = jnp.asarray(_C_T, dtype=y.dtype)
    d_vec = jnp.asarray(_D_VEC, dtype=y.dtype)

    def stage(i, ks):
        u = y + a_mat[i] @ ks
        field = jnp.concatenate([u[n:], acc(t + c_t[i] * h, u[:n], u[n:])])
        r = field + (h * d_vec[i]) * dfdt + (c_mat[i] @ ks) / h
        return ks.at[i].set(matrix.solve(r))

    # the stages start as zeros batched like y (exactly +0 for a finite y): under vmap a loop
    # whose carry starts batched is batched in one pass, not two (20 % of the probe's tracing)
    ks0 = jnp.zeros((6,) + y.shape, dtype=y.dtype) + 0.0 * y
    ks = jax.lax.fori_loop(0, 6, stage, ks0)
    return y + a_mat[5] @ ks + ks[5], ks[5]


def rodas4_step(
    acc: AccelerationFn,
    t: Array,
    y: Float[Array, " 2n"],
    h: Array,
    autonomous: bool = False,
    jac_fn=None,
) -> tuple[Float[Array, " 2n"], Float[Array, " 2n"]]:
    """One Rodas4 step of size ``h`` (s) for y = (q, v), y' = (v, acc(t, q, v)).

    Returns (y_new, error estimate k_6). The Jacobian is
    J = [[0, I], [A_q, A_v]] with A_q, A_v = d acc / d(q, v) by forward-mode
    AD, and the stage systems (I/(h gamma) - J) k = r are reduced exactly to
    the half-size system (alpha I - A_v - A_q/alpha) k_v = r_v + A_q r_q/alpha,
    k_q = (r_q + k_v)/alpha with alpha = 1/(h gamma): one n x n LU per step.
    The six stages run in a ``fori_loop`` so the vector field is traced once
    (short compile times). ``autonomous=True`` skips the df/dt term (e.g. an
    activation held constant during a probe).
    """
    jac, dfdt = rodas4_derivatives(acc, t, y, autonomous, jac_fn)
    return rodas4_step_from(acc, t, y, h, jac, dfdt)


def rodas4_derivatives(acc: AccelerationFn, t: Array, y: Float[Array, " 2n"],
                       autonomous: bool = False, jac_fn=None):
    """``(d acc / d(q, v), df/dt)`` at (t, y): what a Rodas4 step takes from the vector field
    besides its stages, shapes (n, 2n) and (2n,).

    Neither depends on the step size, so the retry of a rejected step (same t and y, smaller
    h) reuses them (:func:`integrate_adaptive`). ``autonomous``, ``jac_fn``: see
    :func:`rodas4_step`.
    """
    n = y.shape[0] // 2
    if jac_fn is None:
        jac = jax.jacfwd(lambda yy: acc(t, yy[:n], yy[n:]))(y)
    else:
        jac = jac_fn(t, y[:n], y[n:])
    if autonomous:
        dfdt = jnp.zeros_like(y)
    else:
        _, dacc_dt = jax.jvp(lambda tt: acc(tt, y[:n], y[n:]), (t,), (jnp.ones_like(t),))
        dfdt = jnp.concatenate([jnp.zeros(n, dtype=y.dtype), dacc_dt])
    return jac, dfdt


def rodas4_step_from(acc: AccelerationFn, t: Array, y: Float[Array, " 2n"], h: Array, jac,
                     dfdt):
    """:func:`rodas4_step` with the derivatives of :func:`rodas4_derivatives` given."""
    return rodas4_stages(acc, t, y, h, rosenbrock_matrix_from_jacobian(jac, h), dfdt)


#: Default controller coefficients of :class:`StepControl`: the integral controller. The PI
#: pairs diffrax's PIDController suggests for mildly stiff problems ((0.4, 0.3), (0.3, 0.3),
#: (0.2, 0.4); also (0.3, 0.4), (0.2, 0.3)) cut the rejected share of the default reach's first
#: 0.25 s from 30 % to 17-20 % but took 26-34 % more accepted steps, 11-14 % more attempts in
#: all (4,107-4,215 against 3,701; issue 19). Over the whole reach the step count varies by
#: +-40 % between rtol 0.9e-6 and 1e-6 (the sensitive whip, issue 22), with no PI gain beyond it.
DEFAULT_PCOEFF = 0.0
DEFAULT_ICOEFF = 1.0


def _f64(x) -> Array:
    return jnp.asarray(x, dtype=jnp.float64)


class StepControl(eqx.Module):
    """Adaptive step-size settings (MODEL.md 8 [REC]: rtol 1e-6, atol 1e-9 m and 1e-7 m/s).

    ``atol`` is a per-component vector (same shape as the state) or a scalar.
    ``h_max`` (s) is the step ceiling. The step size follows a PI controller
    (Soederlind 2002; Hairer & Wanner IV.2): after an accepted step with scaled
    error e_n, preceded by the accepted step with error e_(n-1),

        h_new = h clip(safety e_n^(-(pcoeff + icoeff)/4) e_(n-1)^(pcoeff/4), fac_min, fac_max)

    and after a rejected step h_new = h clip(safety e_n^(-1/4), fac_min, 1).
    ``pcoeff = 0, icoeff = 1`` (the default, see :data:`DEFAULT_PCOEFF`) is the
    classical integral controller.
    """

    # float64 array leaves (not Python floats, which jit would treat as constants): another
    # tolerance, or a default against a configured control, reuses the same compilation
    rtol: Array = eqx.field(converter=_f64, default=1e-6)
    atol: Array = eqx.field(converter=_f64, default=1e-9)
    h_initial: Array = eqx.field(converter=_f64, default=1e-5)  # s
    h_min: Array = eqx.field(converter=_f64, default=1e-12)  # s; a smaller accepted step is a failure
    h_max: Array = eqx.field(converter=_f64, default=1e-2)  # s
    safety: Array = eqx.field(converter=_f64, default=0.9)
    fac_min: Array = eqx.field(converter=_f64, default=0.2)
    fac_max: Array = eqx.field(converter=_f64, default=5.0)
    pcoeff: Array = eqx.field(converter=_f64, default=DEFAULT_PCOEFF)
    icoeff: Array = eqx.field(converter=_f64, default=DEFAULT_ICOEFF)
    max_steps: int = eqx.field(static=True, default=200_000)


class IntegrationStats(eqx.Module):
    """Counters of an adaptive integration and its failure state."""

    n_accepted: Array
    n_rejected: Array
    status: Array  # 0 ok, 1 step size underflow, 2 too many steps, 3 non-finite state
    fail_time: Array  # s, time of the failure (last successful time)
    worst_component: Array  # state index with the largest scaled error at the last step


STATUS_OK = 0
STATUS_STEP_UNDERFLOW = 1
STATUS_MAX_STEPS = 2
STATUS_NONFINITE = 3


ERROR_FLOOR = 1e-10  # scaled errors below this count as this (bounds the step growth factor)


def _error_norm(err, y, y_new, ctrl: StepControl):
    scale = ctrl.atol + ctrl.rtol * jnp.maximum(jnp.abs(y), jnp.abs(y_new))
    ratio = err / scale
    return jnp.sqrt(jnp.mean(ratio**2)), ratio


def integrate_adaptive(
    acc: AccelerationFn,
    t0: Array,
    y0: Float[Array, " n"],
    t_targets: Float[Array, " n_targets"],
    h0: Array,
    ctrl: StepControl,
    jac_fn=None,
    reuse_on_retry: bool = True,
) -> tuple[Float[Array, "n_targets n"], Array, IntegrationStats]:
    """Integrate from (t0, y0) through the increasing ``t_targets`` (s), landing on each exactly.

    Returns the states at the targets, the step size to continue with, and
    :class:`IntegrationStats`. After a failure the state is frozen at the
    last good step (never non-finite) and ``stats.status`` says why. ``reuse_on_retry``: the
    retry of a rejected step reuses the Jacobian and df/dt of its (t, y)
    (:func:`rodas4_derivatives`); ``False`` evaluates them at every attempt, for runs
    ``vmap``-ed in lockstep (the bending study's), where the choice becomes a select of the
    whole Jacobian per lane that cost more than it saved (5 % at N = 20 and 340 copies).
    """

    def to_target(carry, t1):
        def cond(c):
            t, status = c[0], c[5]
            return (t < t1) & (status == STATUS_OK)

        def body(c):
            t, y, h, n_acc, n_rej, status, worst, rej, e_prev, jac, dfdt = c
            h_try = jnp.minimum(h, t1 - t)
            # a rejected step's retry starts from the same (t, y): its derivatives are these
            if reuse_on_retry:
                jac, dfdt = jax.lax.cond(rej, lambda: (jac, dfdt),
                                         lambda: rodas4_derivatives(acc, t, y, jac_fn=jac_fn))
            else:
                jac, dfdt = rodas4_derivatives(acc, t, y, jac_fn=jac_fn)
            y_new, err = rodas4_step_from(acc, t, y, h_try, jac, dfdt)
            enorm, ratio = _error_norm(err, y, y_new, ctrl)
            finite = jnp.all(jnp.isfinite(y_new)) & jnp.isfinite(enorm)
            accept = finite & (enorm <= 1.0)
            e_now = jnp.maximum(enorm, ERROR_FLOOR)
            pi = e_now ** (-(ctrl.pcoeff + ctrl.icoeff) / ORDER) * e_prev ** (ctrl.pcoeff / ORDER)
            fac = jnp.where(accept, pi, e_now ** (-1.0 / ORDER))
            fac = jnp.where(finite, jnp.clip(ctrl.safety * fac, ctrl.fac_min, ctrl.fac_max),
                            ctrl.fac_min)
            # no step growth on or right after a rejection (Hairer & Wanner IV.8): fewer repeated
            # rejections
            fac = jnp.where(rej | ~accept, jnp.minimum(fac, 1.0), fac)
            e_prev = jnp.where(accept, e_now, e_prev)
            h_next = jnp.minimum(h_try * fac, ctrl.h_max)
            # After landing on a target with a truncated step, keep the larger proposal.
            h_next = jnp.where(accept & (h_try < h), jnp.maximum(h_next, h), h_next)
            t_new = jnp.where(accept, t + h_try, t)
            y_out = jnp.where(accept, y_new, y)
            n_acc = n_acc + accept.astype(n_acc.dtype)
            n_rej = n_rej + (~accept).astype(n_rej.dtype)
            worst_new = jnp.argmax(jnp.where(jnp.isfinite(ratio), jnp.abs(ratio), jnp.inf))
            status = jnp.where(h_next < ctrl.h_min, STATUS_STEP_UNDERFLOW, status)
            status = jnp.where(n_acc + n_rej >= ctrl.max_steps, STATUS_MAX_STEPS, status)
            return (t_new, y_out, h_next, n_acc, n_rej, status, worst_new.astype(worst.dtype),
                    ~accept, e_prev, jac, dfdt)

        carry = jax.lax.while_loop(cond, body, carry)
        return carry, carry[1]

    zero = jnp.zeros((), dtype=jnp.int64)
    init = (
        jnp.asarray(t0, dtype=y0.dtype),
        y0,
        jnp.asarray(h0, dtype=y0.dtype),
        zero,
        zero,
        zero,
        zero,
        jnp.zeros((), dtype=bool),
        jnp.ones((), dtype=y0.dtype),  # the error of the step before the first: neutral
        # d acc / d(q, v) (n, 2n) and df/dt of the step before: none yet (rej False)
        jnp.zeros((y0.shape[0] // 2, y0.shape[0]), dtype=y0.dtype),
        jnp.zeros_like(y0),
    )
    carry, ys = jax.lax.scan(to_target, init, t_targets)
    t, y, h, n_acc, n_rej, status, worst, _, _, _, _ = carry
    status = jnp.where((status == STATUS_OK) & ~jnp.all(jnp.isfinite(ys)), STATUS_NONFINITE, status)
    return ys, h, IntegrationStats(n_acc, n_rej, status, t, worst)


def integrate_fixed(
    acc: AccelerationFn,
    t0: Array,
    y0: Float[Array, " n"],
    h: Array,
    n_steps: int,
    autonomous: bool = False,
    jac_fn=None,
) -> tuple[Float[Array, " n"], Float[Array, ""]]:
    """``n_steps`` Rodas4 steps of size ``h`` (s); returns the final state and the max error norm.

    The error norm of each step is the RMS of the embedded error estimate
    relative to ``atol 1e-12 + |y|``, so that callers can report it.
    """

    def body(carry, _):
        t, y, emax = carry
        y_new, err = rodas4_step(acc, t, y, h, autonomous, jac_fn)
        enorm = jnp.sqrt(jnp.mean((err / (1e-12 + jnp.abs(y_new))) ** 2))
        return (t + h, y_new, jnp.maximum(emax, enorm)), None

    init = (jnp.asarray(t0, dtype=y0.dtype), y0, jnp.zeros((), dtype=y0.dtype))
    (t, y, emax), _ = jax.lax.scan(body, init, None, length=n_steps)
    return y, emax


#: Loaded copies per group in :func:`integrate_fixed_shared`: a group's stage arrays stay in the
#: cache (f of the N = 20 arm cost 6-12 us per copy vmapped over 16-32 copies against 21-25 us
#: over 320 on the 2-core machine; the probe map's 320 copies per time ran 1.5x faster in
#: groups of 16 than in one batch, issue 19).
COPY_GROUP = 16


def integrate_fixed_shared(
    acc_of_load: Callable,
    y0: Float[Array, " n"],
    loads,
    h: Array,
    n_steps: int | Array,
    jac_fn=None,
    group: int = COPY_GROUP,
    lu_factor=lu_factor_each,
) -> tuple[Float[Array, " n"], Float[Array, "B n"]]:
    """Autonomous fixed-step Rodas4 of a reference copy and B loaded copies sharing its Jacobian.

    ``acc_of_load(load)`` returns the acceleration function acc(t, q, v)
    under an external ``load``; ``loads`` is a pytree with a leading batch
    axis B. The reference runs unloaded (``acc_of_load(None)``) with its exact
    Jacobian; each loaded copy starts from the same ``y0`` and uses the
    reference's factorised matrix at every step. For copies that stay within
    a small perturbation of the reference (stiffness probes: displacements of
    order 1e-7 m) this is a Rosenbrock step with a Jacobian that is off by
    O(perturbation); it saves B Jacobians and factorisations per step. The
    exact per-copy alternative is ``vmap`` of :func:`integrate_fixed`.
    ``jac_fn`` is the reference's Jacobian (see :func:`rosenbrock_matrix`).
    The copies run ``vmap``-ed in groups of ``group`` (the last group padded
    with repeats of the last load), one group after another (see
    :data:`COPY_GROUP`). The reference's matrix is factorised by ``lu_factor``
    (default :func:`lu_factor_each`: one matrix per LAPACK call even when
    several probe times are ``vmap``-ed, so that the times may be split over
    CPU devices, see :func:`octoarm.stiffness.probe.probe_runs`). ``n_steps``
    may be a traced integer (a ``while`` loop then; forward-mode differentiable
    only), so that one compiled probe serves every step count. Returns
    (reference final state, copies' final states).
    """
    acc_ref = acc_of_load(None)
    zero_dfdt = jnp.zeros_like(y0)
    batch = jax.tree_util.tree_leaves(loads)[0].shape[0]
    group = max(1, min(group, batch))
    n_groups = -(-batch // group)
    pick = np.minimum(np.arange(n_groups * group), batch - 1).reshape(n_groups, group)
    grouped_loads = jax.tree_util.tree_map(lambda a: a[pick], loads)

    def body(_, carry):
        y_ref, ys = carry
        matrix = InverseRosenbrockMatrix.of(rosenbrock_matrix(acc_ref, 0.0, y_ref, h, jac_fn,
                                                              lu_factor=lu_factor))
        y_ref_new, _ = rodas4_stages(acc_ref, 0.0, y_ref, h, matrix, zero_dfdt)

        def copy(y, load):
            return rodas4_stages(acc_of_load(load), 0.0, y, h, matrix, zero_dfdt)[0]

        def one_group(args):
            return jax.vmap(copy)(*args)

        return y_ref_new, jax.lax.map(one_group, (ys, grouped_loads))

    ys0 = jnp.broadcast_to(y0, (n_groups, group) + y0.shape)
    y_ref, ys = jax.lax.fori_loop(0, n_steps, body, (y0, ys0))  # a scan for a Python int
    return y_ref, ys.reshape((n_groups * group,) + y0.shape)[:batch]
