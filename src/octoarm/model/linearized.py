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
* dS p = dG M^-1 G^T p + G M^-1 dG^T p, and S^-1 is one dense N x N
  matrix for all columns.

:func:`linearize_acceleration` evaluates the element blocks once (6
forward-mode derivatives of per-element functions: 2 + 2 for the muscles, 16
for drag, all elements at once), assembles them into banded nodal blocks
(boundary i from boundaries i-1, i, i+1) and explicit segment rows, and
solves for the primal pressure and S^-1 together.
:meth:`LinearizedAcceleration.apply` then costs a few banded stencils and a
N x N matrix product per batch of columns: with the column axis last, each
stencil is one vector loop over the columns on XLA CPU. It equals
``jax.jvp`` of :func:`acceleration` to rounding (tests/test_linearized.py) at
a fraction of its cost per column, which is what makes the exact small-force
limit (:mod:`octoarm.stiffness.linear`) fast: that recursion needs the
derivative at 6 stage points per step for the 2 S tangent columns of S probe
sites. The exact Jacobian (:mod:`octoarm.model.jacobian`) is ``apply`` on
the 2n unit tangents.

A pinned base (:mod:`octoarm.model.base`) replaces M^-1 at the base boundary
by its constrained form: there qdd_b = h(z, zd, F_b) = M_b^-1 (F_b + J^T mu),
so d qdd_b = W_b dF_b + (dh/dz) dz + (dh/dzd) dzd with W_b = dh/dF_b, three
4 x 4 blocks (:class:`PinnedBaseBlocks`, forward-mode AD of h); the
stencils see a zero inverse mass there and the blocks add the base's part,
to segment 0's row of d(b - S p) and to the base's d qdd.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from octoarm.model import base as pin
from octoarm.model import geometry
from octoarm.model.forces import (
    _muscle_endpoints,
    _pressure_solve,
    drag_corner_forces,
    muscle_state_from_spans,
    pinned_pressure_system,
    unconstrained_parts,
)
from octoarm.model.params import ArmParams, BaseCondition


def _segment_pattern() -> np.ndarray:
    """Where the longitudinal muscles' blocks and the pressure enter a segment's (8, 16) block.

    Row 8 g + 4 a + b (g = 0 ventral, 1 dorsal muscle of the segment; a output,
    b input of the muscle's (2, 4) block d(T u)/d(span, span rate)) and row 16
    (the pressure p) of a (17, 128) matrix whose columns are the flattened
    (8, 16) segment block. The ventral muscle pulls corner 0 towards corner 1
    (v_k -> v_(k+1)), the dorsal one corner 3 towards corner 2 (d_k ->
    d_(k+1)): d(T u) on the first corner, its negative on the second, with
    span = second - first. The pressure-held area-gradient force p dG^T(dq)
    is linear in the corner positions, with G_j(q) = ((y_(j+1) - y_(j-1))/2,
    (x_(j-1) - x_(j+1))/2) (MODEL.md 5.2).
    """
    pat = np.zeros((17, 8, 16))
    for group, (first, second) in enumerate(((0, 1), (3, 2))):
        for a in range(2):
            for b in range(4):
                row = 8 * group + 4 * a + b
                col = (8 if b >= 2 else 0) + b % 2  # position or velocity input, component
                for corner, sign in ((first, 1.0), (second, -1.0)):
                    pat[row, 2 * corner + a, col + 2 * second] += sign
                    pat[row, 2 * corner + a, col + 2 * first] -= sign
    for j in range(4):
        nxt, prv = (j + 1) % 4, (j - 1) % 4
        pat[16, 2 * j, 2 * nxt + 1] += 0.5
        pat[16, 2 * j, 2 * prv + 1] -= 0.5
        pat[16, 2 * j + 1, 2 * prv] += 0.5
        pat[16, 2 * j + 1, 2 * nxt] -= 0.5
    return pat.reshape(17, 128)


# a segment's corners (v_k, v_(k+1), d_(k+1), d_k) as boundary coordinates m = 2 side + component:
# rows of the first boundary k (v_k = corner 0, d_k = corner 3), of the second boundary k + 1
# (static slices, not index arrays: XLA CPU gathers cost more than the rest of the assembly)
_FIRST = (slice(0, 2), slice(6, 8))
_SECOND = (slice(2, 6),)


def _take(a, parts, axis: int):
    """The corner coordinates ``parts`` (_FIRST or _SECOND) of ``a`` along ``axis``."""
    pieces = [a[(slice(None),) * axis + (sl,)] for sl in parts]
    return pieces[0] if len(pieces) == 1 else jnp.concatenate(pieces, axis=axis)


def _pad_nodes(a, before: int, after: int):
    """Zero rows added before and after the leading (node or segment) axis."""
    return jnp.pad(a, [(before, after)] + [(0, 0)] * (a.ndim - 1))


class PinnedBaseBlocks(eqx.Module):
    """d qdd at a pinned base boundary (coordinates z = (x_v, y_v, x_d, y_d)): 4 x 4 blocks."""

    force: Float[Array, "4 4"]  # 1/kg: W_b = d qdd_b / d F_b (F_b the base force, pin excluded)
    position: Float[Array, "4 4"]  # 1/s^2: d qdd_b / d z, F_b held
    velocity: Float[Array, "4 4"]  # 1/s: d qdd_b / d zd, F_b held
    gradient: Float[Array, " 4"]  # m: segment 0's area gradient at (v_0, d_0)

    def tangent(self, nodal0, dz, dzd):
        """d qdd_b (4, C) for the base force change nodal0 and base moves dz, dzd (4, C) each."""
        return (jnp.tensordot(self.force, nodal0, 1) + jnp.tensordot(self.position, dz, 1)
                + jnp.tensordot(self.velocity, dzd, 1))


class LinearizedAcceleration(eqx.Module):
    """d qdd / d(q, qd, load) of the arm at one state, as banded blocks. Shapes: N segments.

    Node coordinates are m = 2 side + component (the flattened (2, 2) of a
    boundary). With p held at its value, the nodal force derivative at
    boundary i is sum over o = -1, 0, 1 of ``band_pos[o + 1, i] dq_(i+o) +
    band_vel[o + 1, i] dqd_(i+o)`` (N/m and N s/m): drag, every muscle and the
    pressure-held area gradient p dG^T, all local. The segment part
    d(b - S p)_k is ``seg_pos[0, k] . dq_k + seg_pos[1, k] . dq_(k+1)`` (and
    likewise for the velocities) minus G M^-1 applied to the nodal part
    (``g_minv``, first then second boundary of the segment). ``gt_nodes``
    maps a segment's pressure change onto its boundaries (G^T, padded to N+1).
    """

    band_pos: Float[Array, "3 N+1 4 4"]  # N/m
    band_vel: Float[Array, "3 N+1 4 4"]  # N s/m
    seg_pos: Float[Array, "2 N 4"]  # m/s^2 per m: d(b - S p) / d boundary position
    seg_vel: Float[Array, "2 N 4"]  # m/s per m/s
    g_minv: Float[Array, "2 N 4"]  # m/kg: G M^-1 at the segment's first and second boundary
    gt_nodes: Float[Array, "2 N+1 4"]  # m: G^T of segment i (first) and segment i - 1 (second)
    pressure: Float[Array, " N"]  # N/m: total 2D pressure p
    grads: Float[Array, "N 4 2"]  # m: dA_k / d corner
    s_inverse: Float[Array, "N N"]  # kg/m^2: S^-1 (S is N x N tridiagonal)
    inverse_mass: Float[Array, "N+1 2"]  # 1/kg, zero at the clamped (and the pinned) base
    acceleration: Float[Array, "N+1 2 2"]  # m/s^2: qdd itself at this state
    base: PinnedBaseBlocks | None = None  # the pinned base's blocks, None otherwise

    def local_tangent(self, dq, dqd, dload) -> tuple[Float[Array, "N+1 2 2 C"], Float[Array, "N C"]]:
        """The pressure-held parts of the derivative for C columns, node-major (each (N+1, 2, 2, C)).

        The column axis is the last one (the contiguous one). Every output
        is a banded stencil: products of a block entry (broadcast over the
        columns) with a shifted slice of the inputs, which XLA fuses into one
        vector loop per output (the scatters and the reductions over short
        inner axes of a corner-by-corner form ran 3-8 times slower per
        element on XLA CPU). Returns (d[f + G^T p] (N), d[b - S p]
        (m^2/s^2)) with p held at its value, which :meth:`apply` completes with
        the pressure response.
        """
        nb = dq.shape[0]
        xp = dq.reshape(nb, 4, -1)
        xv = dqd.reshape(nb, 4, -1)
        xp_pad, xv_pad = _pad_nodes(xp, 1, 1), _pad_nodes(xv, 1, 1)
        bp, bv = self.band_pos, self.band_vel
        nodal = dload.reshape(nb, 4, -1)
        for o in range(3):
            for m in range(4):
                nodal = (nodal + bp[o, :, :, m, None] * xp_pad[o : o + nb, None, m]
                         + bv[o, :, :, m, None] * xv_pad[o : o + nb, None, m])
        sp, sv, gm = self.seg_pos, self.seg_vel, self.g_minv
        d_seg = 0.0
        for side, sl in enumerate((slice(0, nb - 1), slice(1, nb))):
            for m in range(4):
                d_seg = (d_seg + sp[side, :, m, None] * xp[sl, m] + sv[side, :, m, None] * xv[sl, m]
                         - gm[side, :, m, None] * nodal[sl, m])
        if self.base is not None:  # G_b . d qdd_b, p held, for segment 0 (g_minv is zero there)
            d_base = self.base.tangent(nodal[0], xp[0], xv[0])
            d_seg = d_seg.at[0].add(-jnp.tensordot(self.base.gradient, d_base, 1))
        return nodal.reshape(dq.shape), d_seg

    def apply(self, dq, dqd, dload) -> Float[Array, "N+1 2 2 C"]:
        """d qdd (m/s^2) for C tangent columns dq (m), dqd (m/s), dload (N), each (N+1, 2, 2, C).

        Node-major with the column axis last, as :meth:`local_tangent`.
        """
        nb = dq.shape[0]
        d_nodal, d_seg = self.local_tangent(dq, dqd, dload)
        # S^-1 as a dense matrix product: a tridiagonal solve per call would be a sequential
        # scan over the segments for every column batch (and a transpose under vmap)
        dp = _pad_nodes(self.s_inverse @ d_seg, 1, 1)  # (N+2, C)
        gt = self.gt_nodes
        total = (d_nodal.reshape(nb, 4, -1) + gt[0, :, :, None] * dp[1 : nb + 1, None]
                 + gt[1, :, :, None] * dp[0:nb, None])
        minv = jnp.repeat(self.inverse_mass, 2, axis=1)  # (N+1, 4)
        out = total * minv[:, :, None]
        if self.base is not None:  # minv is zero at the pinned base: its blocks give d qdd_b
            out = out.at[0].add(self.base.tangent(total[0], dq.reshape(nb, 4, -1)[0],
                                                  dqd.reshape(nb, 4, -1)[0]))
        return out.reshape(dq.shape)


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
    (pos, vel, load) at this state, and its ``acceleration`` equals that
    function's value to rounding (the pressure's four parts are summed
    before G^T p is formed instead of after).
    """
    if load is None:
        load = jnp.zeros_like(pos)
    p1, p2 = _muscle_endpoints(pos)
    v1, v2 = _muscle_endpoints(vel)

    def pull(span, rate):
        m = muscle_state_from_spans(params, span, rate, activation)
        return m.tension[:, None] * m.unit

    muscle = _element_jacobian(pull, (p2 - p1, v2 - v1), 2)  # (M, 2 out, 4 in)
    cpos = geometry.segment_corners(pos)
    cvel = geometry.segment_corners(vel)
    drag = _element_jacobian(lambda c, w: drag_corner_forces(params, c, w), (cpos, cvel), 8)
    _, f_el, f_damp, f_grav, f_drag, grads, rhs = unconstrained_parts(params, pos, vel, activation, load)
    n = grads.shape[0]
    pinned = params.base_condition is BaseCondition.PINNED
    shift = None
    if pinned:
        parts = (f_el + f_grav, load, f_damp + f_drag, jnp.zeros_like(pos))
        system, shift, rhs, _, _ = pinned_pressure_system(params, pos, vel, grads, rhs, parts)
    # the primal pressure's four parts and S^-1 from one solve
    solved = _pressure_solve(params, grads, jnp.concatenate([rhs, jnp.eye(n, dtype=rhs.dtype)], 1),
                             shift)
    pressure = jnp.sum(solved[:, : rhs.shape[1]], axis=1)

    pattern = jnp.asarray(_segment_pattern(), dtype=pos.dtype)  # (17, 128)
    entries = jnp.concatenate([muscle[:n].reshape(n, 8), muscle[n : 2 * n].reshape(n, 8),
                               pressure[:, None]], axis=1)  # (N, 17)
    block = drag + (entries @ pattern).reshape(n, 8, 16)

    # d(b - S p) = -G(dq) M^-1 (f + G^T p) - G M^-1 d[f + G^T p] - 2 G(qd) dqd
    #              - 2 zeta omega (G(dq) qd + G dqd) - omega^2 G dq   (corner by corner)
    total = f_el + f_damp + f_grav + f_drag + load + geometry.scatter_corners(grads * pressure[:, None, None])
    inverse_mass = params.inverse_mass
    base_blocks = None
    if pinned:
        inverse_mass = inverse_mass.at[0].set(0.0)  # the pinned base's M^-1 is in its blocks

        def base_acc(z, zd, force):
            return pin.pin_system(params, z, zd).acceleration(force)

        z, zd, f_b = pin.base_coordinates(pos), pin.base_coordinates(vel), pin.base_coordinates(total)
        d_z, d_zd, d_f = jax.jacfwd(base_acc, argnums=(0, 1, 2))(z, zd, f_b)
        base_blocks = PinnedBaseBlocks(d_f, d_z, d_zd, jnp.concatenate([grads[0, 0], grads[0, 3]]))
        del system
    acc = total * inverse_mass[..., None]
    if pinned:
        acc = acc.at[0].set(base_acc(z, zd, f_b).reshape(2, 2))
    accel_corners = geometry.segment_corners(acc)
    zw = params.baumgarte_zeta * params.baumgarte_omega
    seg_pos = (-geometry.corner_gradient_form(accel_corners) - 2.0 * zw * geometry.corner_gradient_form(cvel)
               - params.baumgarte_omega**2 * grads)
    seg_vel = -2.0 * geometry.corner_area_gradients(vel) - 2.0 * zw * grads
    g_minv = (grads * geometry.segment_corners(inverse_mass[..., None])).reshape(n, 8)

    # the banded nodal blocks: segment k couples its first boundary k and second k + 1
    pos_blk, vel_blk = block[:, :, :8], block[:, :, 8:]

    def part(blk, rows, cols):
        return _take(_take(blk, rows, 1), cols, 2)  # (N, 4, 4)

    cross = muscle[2 * n :]  # (N+1, 2 out, 4 in): transverse muscle v_i -> d_i of every boundary
    bands = []
    for blk, cr in ((pos_blk, cross[..., :2]), (vel_blk, cross[..., 2:])):
        # pull on v_i = cr (x_d - x_v), on d_i its negative
        cross_blk = jnp.concatenate([jnp.concatenate([-cr, cr], axis=2),
                                     jnp.concatenate([cr, -cr], axis=2)], axis=1)  # (N+1, 4, 4)
        lower = _pad_nodes(part(blk, _SECOND, _FIRST), 1, 0)  # boundary i from i - 1
        middle = (_pad_nodes(part(blk, _FIRST, _FIRST), 0, 1)
                  + _pad_nodes(part(blk, _SECOND, _SECOND), 1, 0) + cross_blk)
        upper = _pad_nodes(part(blk, _FIRST, _SECOND), 0, 1)  # boundary i from i + 1
        bands.append(jnp.stack([lower, middle, upper]))
    def by_boundary(corner_values):  # (N, 8) -> (2, N, 4): first, second boundary of each segment
        return jnp.stack([_take(corner_values, _FIRST, 1), _take(corner_values, _SECOND, 1)])

    g_first, g_second = by_boundary(grads.reshape(n, 8))
    return LinearizedAcceleration(
        band_pos=bands[0],
        band_vel=bands[1],
        seg_pos=by_boundary(seg_pos.reshape(n, 8)),
        seg_vel=by_boundary(seg_vel.reshape(n, 8)),
        g_minv=by_boundary(g_minv),
        gt_nodes=jnp.stack([_pad_nodes(g_first, 0, 1), _pad_nodes(g_second, 1, 0)]),
        pressure=pressure,
        grads=grads,
        s_inverse=solved[:, rhs.shape[1] :],
        inverse_mass=inverse_mass,
        acceleration=acc,
        base=base_blocks,
    )
