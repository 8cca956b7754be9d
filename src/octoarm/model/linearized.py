"""The arm's acceleration linearised at one state, applied to many tangent columns at once.

:func:`octoarm.model.forces.acceleration` is qdd = M^-1 (f + G^T p) with
S p = b, S = G M^-1 G^T (see that module). Its derivative along a tangent
(dq, dqd, dload) is, with p held at its value,

    d qdd = M^-1 [ df + dG^T p + G^T dp ],     dp = S^-1 ( db - dS p )

where f = f_muscle + f_gravity + f_drag + load is every non-pressure force.
Each piece has a small, local derivative:

* muscle m pulls its first node with T_m u_m, a function of its own span
  delta_m = x_2 - x_1 and span rate: two 2 x 2 blocks per muscle;
* drag on segment k depends on its own four corners: an 8 x 16 block;
* the area gradients G are *linear* in the positions (MODEL.md 5.2), so
  dG = G(dq); gamma = -2 A(qd) is quadratic in the velocities (MODEL.md
  5.3), so d gamma = -2 G(qd) . dqd;
* dS p = dG M^-1 G^T p + G M^-1 dG^T p, and S^-1 is one tridiagonal solve
  for all columns.

:func:`linearize_acceleration` evaluates the blocks once (6 forward-mode
derivatives of per-element functions: 2 + 2 for the muscles, 16 for drag, all
elements at once) and the primal pressure;
:meth:`LinearizedAcceleration.apply` then costs a few small products per
column. It equals ``jax.jvp`` of :func:`acceleration` to rounding
(tests/test_linearized.py) at less than half its cost per column, which is
what makes the exact small-force limit (:mod:`octoarm.stiffness.linear`)
fast: that recursion needs the derivative at 6 stage points per step for the
2 S tangent columns of S probe sites.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from octoarm.model import geometry
from octoarm.model.forces import (
    _muscle_endpoints,
    _scatter_muscles,
    drag_corner_forces,
    muscle_state_from_spans,
    pressure_matrix,
    symmetric_tridiagonal_solve,
    unconstrained_parts,
)
from octoarm.model.params import ArmParams


class LinearizedAcceleration(eqx.Module):
    """d qdd / d(q, qd, load) of the arm at one state, as blocks. Shapes: N segments, M muscles."""

    muscle_span: Float[Array, "M 2 2"]  # N/m: d(T u) / d delta (force on node 1)
    muscle_rate: Float[Array, "M 2 2"]  # N s/m: d(T u) / d delta_rate
    drag: Float[Array, "N 8 16"]  # per corner force (N) / (corner positions m, velocities m/s)
    pressure: Float[Array, " N"]  # N/m: total 2D pressure p
    grads: Float[Array, "N 4 2"]  # m: dA_k / d corner
    vel_grads: Float[Array, "N 4 2"]  # m/s: G evaluated at the velocities
    cvel: Float[Array, "N 4 2"]  # m/s: corner velocities
    f_nonpressure: Float[Array, "N+1 2 2"]  # N: every force but the pressure
    gt_p: Float[Array, "N+1 2 2"]  # N: G^T p
    s_diag: Float[Array, " N"]  # m^2/kg: diagonal of S
    s_off: Float[Array, " N-1"]  # m^2/kg: off-diagonal of S
    inverse_mass: Float[Array, "N+1 2"]  # 1/kg, zero at the clamped base
    baumgarte_zeta: Float[Array, ""]
    baumgarte_omega: Float[Array, ""]  # 1/s

    def _g_minv(self, g, f):
        return jnp.sum(g * geometry.segment_corners(f * self.inverse_mass[..., None]), axis=(-1, -2))

    def local_tangent(self, dq, dqd, dload) -> tuple[Float[Array, "C N+1 2 2"], Float[Array, "C N"]]:
        """The pressure-held parts of the derivative, for C columns (each (C, N+1, 2, 2)).

        Returns (d[f + G^T p] (N), d[b - S p] (m^2/s^2)) with p held at its
        value: the nodal and segment parts that
        :func:`octoarm.model.jacobian.acceleration_jacobian` decompresses and
        :meth:`apply` completes with the pressure response.
        """
        n_cols = dq.shape[0]
        n_seg = self.pressure.shape[0]
        a1, a2 = jax.vmap(_muscle_endpoints)(dq)
        b1, b2 = jax.vmap(_muscle_endpoints)(dqd)
        span, rate = a2 - a1, b2 - b1  # (C, M, 2)
        ms, mr = self.muscle_span, self.muscle_rate
        d_pull = (
            ms[None, :, :, 0] * span[..., :1]
            + ms[None, :, :, 1] * span[..., 1:]
            + mr[None, :, :, 0] * rate[..., :1]
            + mr[None, :, :, 1] * rate[..., 1:]
        )
        df = jax.vmap(lambda f: _scatter_muscles(n_seg, f))(d_pull)
        dcp = geometry.segment_corners(dq)
        dcv = geometry.segment_corners(dqd)
        d_in = jnp.concatenate([dcp.reshape(n_cols, n_seg, 8), dcv.reshape(n_cols, n_seg, 8)], -1)
        d_drag = jnp.einsum("kij,ckj->cki", self.drag, d_in).reshape(n_cols, n_seg, 4, 2)
        df = df + geometry.scatter_corners(d_drag) + dload
        d_grads = geometry.corner_area_gradients(dq)  # G is linear in q
        zw = self.baumgarte_zeta * self.baumgarte_omega
        g_dcv = jnp.sum(self.grads * dcv, axis=(-1, -2))
        db = (
            -self._g_minv(d_grads, self.f_nonpressure)
            - self._g_minv(self.grads, df)
            - 2.0 * jnp.sum(self.vel_grads * dcv, axis=(-1, -2))  # d gamma
            - 2.0 * zw * (jnp.sum(d_grads * self.cvel, axis=(-1, -2)) + g_dcv)
            - self.baumgarte_omega**2 * jnp.sum(self.grads * dcp, axis=(-1, -2))
        )
        dgt_p = geometry.scatter_corners(d_grads * self.pressure[:, None, None])
        d_sp = self._g_minv(d_grads, self.gt_p) + self._g_minv(self.grads, dgt_p)
        return df + dgt_p, db - d_sp

    def apply(self, dq, dqd, dload) -> Float[Array, "C N+1 2 2"]:
        """d qdd (m/s^2) for C tangent columns dq (m), dqd (m/s), dload (N), each (C, N+1, 2, 2)."""
        d_nodal, d_seg = self.local_tangent(dq, dqd, dload)
        dp = symmetric_tridiagonal_solve(self.s_diag, self.s_off, d_seg.T).T  # (C, N)
        gt_dp = geometry.scatter_corners(self.grads[None] * dp[:, :, None, None])
        return (d_nodal + gt_dp) * self.inverse_mass[..., None]


def _element_jacobian(fn, primals, n_out):
    """Per-element Jacobian of ``fn`` (elements independent along axis 0): (elements, n_out, inputs).

    Input coordinate j of every element is perturbed at once (one tangent per
    coordinate, all batched in one ``vmap`` of ``jax.jvp``); since element e's
    output depends on element e's inputs only, output e of tangent j is
    column j of element e's Jacobian.
    """
    n_el = primals[0].shape[0]
    sizes = [p.size // n_el for p in primals]
    eye = jnp.eye(sum(sizes), dtype=primals[0].dtype)
    tangents = []
    start = 0
    for p, size in zip(primals, sizes):
        block = eye[:, start : start + size]  # (inputs, size): one-hot per tangent
        tangents.append(jnp.broadcast_to(block[:, None, :], (eye.shape[0], n_el, size)).reshape(
            (eye.shape[0],) + p.shape))
        start += size
    out = jax.vmap(lambda *t: jax.jvp(fn, tuple(primals), t)[1])(*tangents)  # (inputs, elements, ...)
    return jnp.moveaxis(out.reshape(eye.shape[0], n_el, n_out), 0, -1)


def linearize_acceleration(
    params: ArmParams, pos, vel, activation, load=None
) -> LinearizedAcceleration:
    """The blocks of d qdd at positions ``pos`` (m), velocities ``vel`` (m/s), point loads ``load`` (N).

    Shapes (N+1, 2, 2); ``activation`` (3N+1,). ``apply`` of the result
    equals ``jax.jvp`` of :func:`octoarm.model.forces.acceleration` in
    (pos, vel, load) at this state.
    """
    if load is None:
        load = jnp.zeros_like(pos)
    p1, p2 = _muscle_endpoints(pos)
    v1, v2 = _muscle_endpoints(vel)

    def pull(span, rate):
        m = muscle_state_from_spans(params, span, rate, activation)
        return m.tension[:, None] * m.unit

    muscle = _element_jacobian(pull, (p2 - p1, v2 - v1), 2)  # (M, 2, 4)
    cpos = geometry.segment_corners(pos)
    cvel = geometry.segment_corners(vel)
    drag = _element_jacobian(lambda c, w: drag_corner_forces(params, c, w), (cpos, cvel), 8)
    _, f_el, f_damp, f_grav, f_drag, grads, rhs = unconstrained_parts(params, pos, vel, activation, load)
    diag, off = pressure_matrix(params, grads)
    pressure = jnp.sum(symmetric_tridiagonal_solve(diag, off, rhs), axis=1)
    return LinearizedAcceleration(
        muscle_span=muscle[..., :2],
        muscle_rate=muscle[..., 2:],
        drag=drag,
        pressure=pressure,
        grads=grads,
        vel_grads=geometry.corner_area_gradients(vel),
        cvel=cvel,
        f_nonpressure=f_el + f_damp + f_grav + f_drag + load,
        gt_p=geometry.scatter_corners(grads * pressure[:, None, None]),
        s_diag=diag,
        s_off=off,
        inverse_mass=params.inverse_mass,
        baumgarte_zeta=jnp.asarray(params.baumgarte_zeta, dtype=pos.dtype),
        baumgarte_omega=jnp.asarray(params.baumgarte_omega, dtype=pos.dtype),
    )
