"""Stiffness of one state over a grid of probe forces and intervals, tolerant of unstable sites.

:func:`probe_sweep` probes one state at every site for each (interval,
force) pair of a grid with the batched probe engine
(:func:`~octoarm.stiffness.probe.probe_runs`), and computes the exact
F -> 0 limit (:func:`~octoarm.stiffness.linear.linear_response_stiffness`)
at each interval. Force and interval are traced values, so the whole sweep
compiles once (and the limit once). A site whose runs go non-finite at a
pair is NaN there and marked ``unstable``; the others are kept.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from octoarm.batching import as_jax, traced
from octoarm.progress import ProgressBar
from octoarm.stiffness.ellipse import ellipse_metrics
from octoarm.stiffness.interface import ProbeableModel
from octoarm.stiffness.linear import linear_response_stiffness
from octoarm.stiffness.probe import (
    DEFAULT_DIRECTIONS,
    ProbeSettings,
    ProbeUnstable,
    check_sites,
    probe_runs,
    stiffness_field,
)


class ProbeSweep(eqx.Module):
    """Stiffness of one state over a grid of probe intervals I and forces F. S sites, V variants.

    ``K``: (I, F, S, V, 2, 2) N/m, the 16-direction fit per static-force
    definition V (:meth:`ProbeableModel.static_site_force_variants`; 0 the
    model's default); NaN where ``unstable``. ``K_linear``: (I, S, V, 2, 2)
    N/m, the exact F -> 0 limit at each interval; NaN where
    ``linear_unstable``. ``relative_residual``: (I, F, S, V) fit residual
    (dimensionless). ``tangent``, ``point``: (S, 2) unit tangent and site
    point (m) at t0. ``unstable``: (I, F, S) whether that site's probes went
    non-finite at that pair; ``linear_unstable``: (I, S) the same for the limit;
    ``probed``: (I, F) which pairs were probed (the others are NaN).
    """

    forces_n: Float[Array, " F"]
    intervals_s: Float[Array, " I"]
    sites: Array
    K: Float[Array, "I F S V 2 2"]
    relative_residual: Float[Array, "I F S V"]
    K_linear: Float[Array, "I S V 2 2"]
    tangent: Float[Array, "S 2"]
    point: Float[Array, "S 2"]
    unstable: Bool[Array, "I F S"]
    linear_unstable: Bool[Array, "I S"]
    probed: Bool[Array, "I F"]

    def at_sites(self, sites) -> ProbeSweep:
        """The sweep at some of its sites (site indices, each one of ``sites``), in that order."""
        wanted = np.asarray(sites).reshape(-1)
        have = np.asarray(self.sites)
        missing = wanted[~np.isin(wanted, have)]
        if missing.size:
            raise ValueError(f"site {int(missing[0])} is not one of the sweep's sites "
                             f"{have.tolist()}")
        i = jnp.asarray([int(np.flatnonzero(have == w)[0]) for w in wanted])
        return ProbeSweep(
            self.forces_n, self.intervals_s, self.sites[i], self.K[:, :, i],
            self.relative_residual[:, :, i], self.K_linear[:, i], self.tangent[i],
            self.point[i], self.unstable[:, :, i], self.linear_unstable[:, i], self.probed,
        )

    def tangential(self, variant: int = 0) -> Float[Array, "I F S"]:
        """Tangential stiffness t^T K t (N/m) of the finite-force fits, under ``variant``."""
        return ellipse_metrics(np.asarray(self.K)[..., variant, :, :], self.tangent).tangential_stiffness

    def perpendicular(self, variant: int = 0) -> Float[Array, "I F S"]:
        """Perpendicular stiffness n^T K n (N/m) of the finite-force fits, under ``variant``."""
        return ellipse_metrics(np.asarray(self.K)[..., variant, :, :],
                               self.tangent).perpendicular_stiffness

    def tangential_linear(self, variant: int = 0) -> Float[Array, "I S"]:
        """Tangential stiffness (N/m) of the exact F -> 0 limit, under ``variant``."""
        return ellipse_metrics(np.asarray(self.K_linear)[..., variant, :, :],
                               self.tangent).tangential_stiffness


def percent_change(k, k_ref):
    """100 (k - k_ref) / k_ref (%), elementwise; ``k`` and ``k_ref`` broadcast (same unit)."""
    k, k_ref = np.asarray(k, dtype=np.float64), np.asarray(k_ref, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        return 100.0 * (k - k_ref) / k_ref


def _positive_sorted(values, name: str) -> np.ndarray:
    arr = np.asarray(values, dtype=np.float64).reshape(-1)
    if arr.size == 0:
        raise ValueError(f"{name} is empty")
    bad = arr[~(np.isfinite(arr) & (arr > 0))]
    if bad.size:
        raise ValueError(f"{name} must be finite numbers > 0, got {float(bad[0])!r}")
    if np.any(np.diff(arr) <= 0):
        raise ValueError(f"{name} must be strictly increasing, got {arr.tolist()}")
    return arr


def _strong_batch(a):
    if traced(a):
        a = jnp.asarray(a)
        return jnp.asarray(a, dtype=a.dtype)[None]
    return as_jax(np.asarray(a)[None])  # on the host: no compilation


def probe_sweep(
    model: ProbeableModel,
    state,
    activation,
    sites,
    forces_n,
    intervals_s,
    *,
    n_directions: int = DEFAULT_DIRECTIONS,
    pairs=None,
    linear=True,
    progress: bool = True,
) -> ProbeSweep:
    """Probe one state at ``sites`` for (interval, force) pairs, and the F -> 0 limit.

    ``state`` and ``activation``: the model's pytrees at t0 (no time axis).
    ``forces_n``: probe forces F_ext (N), ``intervals_s``: probe intervals
    dt_probe (s), each finite, > 0 and strictly increasing. ``pairs``: (I, F)
    bool, the pairs to probe (default all; the others are NaN and not
    ``probed``). Every pair is one batched call of
    :func:`~octoarm.stiffness.probe.probe` (S x D pushed copies); the force
    and the interval are traced, so nothing recompiles between pairs. Sites
    whose probes go unstable at a pair are NaN there with ``unstable`` set
    (the finite mask of :func:`~octoarm.stiffness.probe.probe_runs`: one
    batch per pair, nothing rerun); a site unstable at one force is recorded
    unstable at the larger forces of the same interval too (a harder push of
    the same state). ``linear``: compute the exact
    limit at every interval (True), at none (False) or at those of an (I,)
    bool mask; elsewhere ``K_linear`` is NaN and ``linear_unstable`` False.
    """
    forces = _positive_sorted(forces_n, "forces_n")
    intervals = _positive_sorted(intervals_s, "intervals_s")
    sites_np = check_sites(model, sites)
    # a time axis of one, and strong dtypes: a weak-typed input (jnp.full(n, 0.6)) would
    # compile a second copy of the probe function for an otherwise identical call
    states = jax.tree_util.tree_map(_strong_batch, state)
    acts = jax.tree_util.tree_map(_strong_batch, activation)
    n_i, n_f, n_s = intervals.size, forces.size, sites_np.size
    probed = np.ones((n_i, n_f), dtype=bool) if pairs is None else np.array(pairs, dtype=bool)
    if probed.shape != (n_i, n_f):
        raise ValueError(f"pairs must have shape (intervals, forces) = {(n_i, n_f)}, "
                         f"got {probed.shape}")
    with_linear = np.broadcast_to(np.asarray(linear, dtype=bool), (n_i,)).copy()
    zero = jax.tree_util.tree_map(lambda a: jnp.asarray(a)[None], model.zero_load())
    n_v = int(jax.eval_shape(
        lambda st, ac, ld: model.static_site_force_variants(st, ac, ld, 0),
        state, activation, jax.tree_util.tree_map(lambda a: a[0], zero),
    ).shape[0])
    k = np.full((n_i, n_f, n_s, n_v, 2, 2), np.nan)
    resid = np.full((n_i, n_f, n_s, n_v), np.nan)
    k_lin = np.full((n_i, n_s, n_v, 2, 2), np.nan)
    unstable = np.zeros((n_i, n_f, n_s), dtype=bool)
    lin_unstable = np.zeros((n_i, n_s), dtype=bool)
    tangent = point = None
    total = int(probed.sum()) + int(with_linear.sum())
    with ProgressBar(total=total, unit="sweep point", disable=not progress) as bar:
        for i, dt in enumerate(intervals):
            known_bad = np.zeros(n_s, dtype=bool)
            for j, f in enumerate(forces):
                if not probed[i, j]:
                    continue
                # one chunk = this one state's S x D copies (a larger chunk would pad the
                # single time with copies of itself)
                settings = ProbeSettings(force_n=float(f), interval_s=float(dt),
                                         n_directions=n_directions, chunk_size=n_s * n_directions)
                result, finite = probe_runs(model, states, acts, sites_np, settings,
                                            progress=False)
                bad = ~finite[0] | known_bad
                unstable[i, j] = bad
                known_bad = bad.copy()
                if bad.all():
                    bar.update(1)
                    continue
                for v in range(n_v):
                    fit = stiffness_field(result, variant=v).fit
                    k[i, j, :, v] = np.where(bad[:, None, None], np.nan, np.asarray(fit.K)[0])
                    resid[i, j, :, v] = np.where(bad, np.nan, np.asarray(fit.relative_residual)[0])
                if tangent is None:
                    tangent = np.asarray(result.tangent)[0]
                    point = np.asarray(result.point)[0]
                bar.update(1)
            if with_linear[i]:
                k_i = np.asarray(linear_response_stiffness(model, states, acts, sites_np, float(dt)).K)[0]
                finite = np.isfinite(k_i).all(axis=(-3, -2, -1))
                k_lin[i] = np.where(finite[:, None, None, None], k_i, np.nan)
                lin_unstable[i] = ~finite
                bar.update(1)
    if tangent is None:
        raise ProbeUnstable(
            "every probe of the sweep went unstable (non-finite); use more probe steps or "
            "gentler probes", time_index=0, site=int(sites_np[0]),
        )
    return ProbeSweep(*(as_jax(a) for a in (
        forces, intervals, sites_np, k, resid, k_lin, tangent, point, unstable, lin_unstable,
        probed)))


__all__ = ["ProbeSweep", "percent_change", "probe_sweep"]
