"""Stiffness by perturbation: the paper's method, batched (Held et al. 2012, III; STIFFNESS.md 2).

For each requested time t0 and site l:

1. take the full state of the nominal run at t0;
2. hold the activation at u(t0) and run the model for ``interval_s``
   (dt_probe) unpushed, and 16 times pushed by a constant force of magnitude
   ``force_n`` (F_ext) at angles k pi/8 applied at the site;
3. at the end of the interval, dx_k = x_per,k - x_unper of the site point and
   dF_k = F_static,per,k - F_static,unper of the static force there;
4. fit -dF_k = K dx_k (:mod:`octoarm.stiffness.fit`).

The unpushed run depends on t0 only, so one unpushed copy per time serves
every site (the same numbers as one per site, computed once). All pushed
copies for all times and sites run as one batch through ``jax.vmap``,
chunked to bound memory; the compiled chunk function is reused for every
chunk, time and site (no recompilation per probe).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from octoarm.batching import as_jax, stack, take, time_sharding
from octoarm.progress import ProgressBar
from octoarm.runtime import kernel, require_x64
from octoarm.sim.integrators import one_lapack_thread
from octoarm.stiffness.ellipse import EllipseMetrics, ellipse_metrics
from octoarm.stiffness.fit import StiffnessFit, fit_stiffness
from octoarm.stiffness.interface import OctopusArmModel, ProbeableModel
from octoarm.stiffness.options import DEFAULT_PROBE_STEPS

DEFAULT_FORCE_N = 0.01  # the paper's baseline F_ext (Section III, VI)
DEFAULT_INTERVAL_S = 0.002  # the probe interval dt_probe; see ProbeSettings
DEFAULT_DIRECTIONS = 16  # angles k pi / 8, the paper's


class ProbeSettings(eqx.Module):
    """Settings of the perturbation probes.

    * ``force_n``: F_ext, magnitude of the probe force (N), default 0.01 (the paper's);
    * ``interval_s``: dt_probe, the probe interval (s). The paper does not
      state it. Default 0.002 s: short against the 1 s motion (the wave
      front moves 0.5 mm) and against the ~0.1 s viscoelastic relaxation
      time of an active muscle (l_m / (v_max f_a'(0.8)), MODEL.md 4.2-4.3),
      so the rest of the arm has barely moved and K is the arm's
      configuration stiffness at t0 (on the reaching arm at 0.125 s the
      proximal K changes by under 2 % between 1 and 3 ms);
      ``octoarm probe-interval`` shows the dependence;
    * ``n_directions``: number of force directions, equally spaced (16);
    * ``chunk_size``: pushed copies per compiled batch (memory bound).
    """

    force_n: float = DEFAULT_FORCE_N
    interval_s: float = DEFAULT_INTERVAL_S
    n_directions: int = eqx.field(static=True, default=DEFAULT_DIRECTIONS)
    chunk_size: int = eqx.field(static=True, default=512)

    def __check_init__(self):
        f, d = self.force_n, self.interval_s
        if isinstance(f, (int, float)) and not (math.isfinite(f) and f > 0):
            raise ValueError(f"probe force_n must be a finite number > 0, got {f!r}")
        if isinstance(d, (int, float)) and not (math.isfinite(d) and d > 0):
            raise ValueError(f"probe interval_s must be a finite number > 0, got {d!r}")
        if self.n_directions < 3:
            raise ValueError(f"probe n_directions must be >= 3, got {self.n_directions!r}")
        if self.chunk_size < 1:
            raise ValueError(f"probe chunk_size must be >= 1, got {self.chunk_size!r}")


class ProbeUnstable(FloatingPointError):
    """A probe run produced non-finite values; names the time index and the site."""

    def __init__(self, message: str, time_index: int, site: int):
        super().__init__(message)
        self.time_index = time_index
        self.site = site


def _unit_directions(n_directions: int) -> np.ndarray:
    angles = 2.0 * np.pi * np.arange(n_directions, dtype=np.float64) / n_directions
    return np.stack([np.cos(angles), np.sin(angles)], axis=-1)


def probe_directions(n_directions: int = DEFAULT_DIRECTIONS) -> Float[Array, "D 2"]:
    """Unit force directions at angles k 2 pi / n (k pi / 8 for n = 16)."""
    return as_jax(_unit_directions(n_directions))  # on the host: no compilation


def probe_forces(force_n: float, n_directions: int = DEFAULT_DIRECTIONS) -> Float[Array, "D 2"]:
    """The probe forces (N): ``force_n`` along each of :func:`probe_directions`."""
    return as_jax(force_n * _unit_directions(n_directions))  # on the host: no compilation


class ProbeResult(eqx.Module):
    """Raw probe data. Shapes: T times, S sites, D directions."""

    dx: Float[Array, "T S D 2"]  # m, displacement of the site point, pushed - unpushed
    dF_static: Float[Array, "T S D 2"]  # N, change of the static force at the site
    dF_static_variants: Float[Array, "T S D V 2"]  # N, the same under each model definition
    point: Float[Array, "T S 2"]  # m, site point at t0
    tangent: Float[Array, "T S 2"]  # local unit tangent at t0
    forces: Float[Array, "D 2"]  # N, the applied forces

    @classmethod
    def from_arrays(
        cls, dx, dF_static, point, tangent, forces, dF_static_variants=None
    ) -> ProbeResult:
        """A probe result from plain arrays, for a simulator that can only export them.

        ``dx`` (T, S, D, 2) m and ``dF_static`` (T, S, D, 2) N: pushed minus
        unpushed site point and static force at the end of each probe run;
        ``point`` and ``tangent`` (T, S, 2): the site point (m) and unit
        tangent at t0; ``forces`` (D, 2) N: the applied probe forces;
        ``dF_static_variants`` (T, S, D, V, 2), optional, with row 0 equal to
        ``dF_static`` (default: that one definition). Checks shapes and
        finiteness and names the culprit. Feed the result to
        :func:`stiffness_field`.
        """
        require_x64("ProbeResult.from_arrays")
        arrs = {name: np.asarray(v, dtype=np.float64) for name, v in (
            ("dx", dx), ("dF_static", dF_static), ("point", point), ("tangent", tangent),
            ("forces", forces))}
        d = arrs["dx"]
        if d.ndim != 4 or d.shape[-1] != 2:
            raise ValueError(f"dx must have shape (T, S, D, 2), got {d.shape}")
        n_t, n_s, n_d, _ = d.shape
        want = {"dF_static": (n_t, n_s, n_d, 2), "point": (n_t, n_s, 2),
                "tangent": (n_t, n_s, 2), "forces": (n_d, 2)}
        for name, shape in want.items():
            if arrs[name].shape != shape:
                raise ValueError(f"{name} must have shape {shape} (from dx {d.shape}), "
                                 f"got {arrs[name].shape}")
        if dF_static_variants is None:
            variants = arrs["dF_static"][..., None, :]
        else:
            variants = np.asarray(dF_static_variants, dtype=np.float64)
            if variants.ndim != 5 or variants.shape[:3] != (n_t, n_s, n_d) or variants.shape[-1] != 2:
                raise ValueError(f"dF_static_variants must have shape ({n_t}, {n_s}, {n_d}, V, 2), "
                                 f"got {variants.shape}")
            if not np.array_equal(variants[..., 0, :], arrs["dF_static"]):
                raise ValueError("dF_static_variants[..., 0, :] must equal dF_static")
        for name, v in {**arrs, "dF_static_variants": variants}.items():
            if not np.isfinite(v).all():
                first = tuple(int(i) for i in np.argwhere(~np.isfinite(v))[0])
                raise ValueError(f"{name} is not finite at index {first}")
        return cls(jnp.asarray(d), jnp.asarray(arrs["dF_static"]), jnp.asarray(variants),
                   jnp.asarray(arrs["point"]), jnp.asarray(arrs["tangent"]),
                   jnp.asarray(arrs["forces"]))


class StiffnessField(eqx.Module):
    """Fitted stiffness and ellipse metrics at every (time, site)."""

    fit: StiffnessFit  # K (T, S, 2, 2) N/m and fit errors
    ellipse: EllipseMetrics
    probes: ProbeResult

    @property
    def K(self) -> Float[Array, "T S 2 2"]:
        """Stiffness matrices (N/m)."""
        return self.fit.K



def _probe_one(model: ProbeableModel, state, act, sites, forces, duration_s, n_steps=None):
    """dx, dF, point and tangent of every site and direction at one time (one state);
    ``n_steps``: the traced step count of :func:`traced_steps`, or None."""
    n_s, n_d = sites.shape[0], forces.shape[0]
    site_flat = jnp.repeat(sites, n_d)
    force_flat = jnp.tile(forces, (n_s, 1))
    loads = jax.vmap(model.point_load)(site_flat, force_flat)
    steps = {} if n_steps is None else {"n_steps": n_steps}
    ref_end, ends = model.run_batch(state, act, loads, duration_s, **steps)
    zero = model.zero_load()
    x_unp = jax.vmap(lambda s: model.site_point(ref_end, s))(sites)
    f_unp = jax.vmap(lambda s: model.static_site_force_variants(ref_end, act, zero, s))(sites)
    x_per = jax.vmap(model.site_point)(ends, site_flat).reshape(n_s, n_d, 2)
    f_per = jax.vmap(lambda e, load, s: model.static_site_force_variants(e, act, load, s))(
        ends, loads, site_flat
    ).reshape(n_s, n_d, -1, 2)
    point0 = jax.vmap(lambda s: model.site_point(state, s))(sites)
    tangent0 = jax.vmap(lambda s: model.site_tangent(state, s))(sites)
    return x_per - x_unp[:, None], f_per - f_unp[:, None], point0, tangent0


@kernel
def _probe_times(model: ProbeableModel, states, activations, sites, forces, duration_s,
                 n_steps=None):
    """dx, dF, point and tangent for a chunk of times: every site and direction at each time."""
    return jax.vmap(lambda state, act: _probe_one(model, state, act, sites, forces, duration_s,
                                                  n_steps))(states, activations)


@kernel
def _probe_pairs(models: ProbeableModel, states, activations, sites, forces, duration_s,
                 n_steps=None):
    """:func:`_probe_times` for a chunk of (model, time) pairs: ``models`` has a leading axis too."""
    return jax.vmap(lambda model, state, act: _probe_one(model, state, act, sites, forces,
                                                         duration_s, n_steps))(
        models, states, activations)


def traced_steps(model: ProbeableModel):
    """``(model, n_steps)`` as the compiled probe takes them.

    The arm's shared-Jacobian runs take their step count as a traced integer
    ``n_steps``, and the model goes in with the default count in its static
    field: one compilation then serves every ``probe_steps`` (the robustness
    study's step check, the probe-interval study's long intervals; about 12 s
    each on 2 cores). Other models go in as they are, ``n_steps`` None.
    """
    if isinstance(model, OctopusArmModel) and model.shared_jacobian:
        return (dataclasses.replace(model, probe_steps=DEFAULT_PROBE_STEPS),
                as_jax(np.int32(model.probe_steps)))
    return model, None


def check_sites(model: ProbeableModel, sites) -> np.ndarray:
    """Validate site indices (integers in 0..n_sites-1); return them as an int array."""
    sites_np = np.asarray(sites).reshape(-1)
    if sites_np.size == 0:
        raise ValueError("no probe sites requested")
    if not np.issubdtype(sites_np.dtype, np.integer):
        raise ValueError(f"probe sites must be integers, got {sites_np!r}")
    bad = sites_np[(sites_np < 0) | (sites_np >= model.n_sites)]
    if bad.size:
        raise ValueError(f"probe site {int(bad[0])} does not exist: sites are 0..{model.n_sites - 1}")
    return sites_np.astype(np.int64)


def check_probe_inputs(states, activations) -> int:
    """Validate a batch of states and activations; return its length T.

    Every leaf of ``states`` and ``activations`` must have the same leading
    (time) length T >= 1, and every activation must be finite and in [0, 1]
    (the muscle activations of MODEL.md 4, the spring gain of the examples).
    Raises ``ValueError`` naming the mismatch or the first bad activation.
    """
    state_leaves = jax.tree_util.tree_leaves(states)
    act_leaves = [np.asarray(a) for a in jax.tree_util.tree_leaves(activations)]
    if not state_leaves or not act_leaves:
        raise ValueError("states and activations must be non-empty batches (leading dim T)")
    lengths = {np.shape(leaf)[0] if np.ndim(leaf) else None for leaf in state_leaves}
    if len(lengths) != 1 or None in lengths or 0 in lengths:
        raise ValueError(f"every state array must have the same leading (time) length T >= 1, "
                         f"got leading lengths {sorted(map(str, lengths))}")
    (n_t,) = lengths
    for act in act_leaves:
        if act.ndim == 0 or act.shape[0] != n_t:
            raise ValueError(
                f"activations have leading length {act.shape[0] if act.ndim else 'none (scalar)'} "
                f"but states have {n_t}: give one activation row per state (no broadcasting)")
        bad = ~np.isfinite(act) | (act < 0) | (act > 1)
        if bad.any():
            i = tuple(int(j) for j in np.argwhere(bad)[0])
            raise ValueError(f"activation {float(act[i])!r} at index {i} is outside [0, 1]; "
                             "activations are fractions of full muscle activation")
    return int(n_t)


def _splits_times(model: ProbeableModel) -> bool:
    """Whether a chunk of probe times may be split over CPU devices (:func:`time_sharding`).

    Only the arm's shared-Jacobian path is known to be safe: its one LU per
    step and time is factorised one matrix per LAPACK call
    (:func:`octoarm.sim.integrators.lu_factor_each`), while jaxlib's batched
    LU deadlocks when two devices call it at once. Other models run on one
    device.
    """
    return isinstance(model, OctopusArmModel) and model.shared_jacobian


def device_split(model: ProbeableModel, chunk: int):
    """``(chunk, place)``: a call's batch size rounded up to a multiple of the CPU devices it is
    split over (one share per device), and ``place(tree)`` putting a batch's leaves there; the
    chunk as it is and ``place`` the identity where it is not split (:func:`_splits_times`)."""
    sharding = time_sharding() if _splits_times(model) else None
    if sharding is None:
        return chunk, lambda tree: tree
    n = sharding.num_devices
    return -(-chunk // n) * n, lambda tree: jax.device_put(tree, sharding)


def probe_runs(
    model: ProbeableModel,
    states,
    activations,
    sites,
    settings: ProbeSettings = ProbeSettings(),
    *,
    progress: bool = True,
) -> tuple[ProbeResult, np.ndarray]:
    """:func:`probe` that keeps unstable runs: ``(result, finite)``.

    ``finite`` (T, S) bool marks the (time, site) pairs whose unpushed and
    pushed runs all stayed finite; the others hold non-finite values in
    ``result``. Nothing is rerun: one batch for every site.
    """
    require_x64("probe")
    sites_np = check_sites(model, sites)
    n_t = check_probe_inputs(states, activations)
    sites_j = as_jax(sites_np)
    forces = probe_forces(settings.force_n, settings.n_directions)
    dur = as_jax(np.float64(settings.interval_s))
    per_time = sites_np.size * settings.n_directions
    t_chunk = max(1, settings.chunk_size // per_time)
    t_chunk = min(t_chunk, 1 << max(n_t - 1, 0).bit_length())  # no padding beyond the next 2^k
    t_chunk, place = device_split(model, t_chunk)
    kmodel, n_steps = traced_steps(model)
    outs = []
    with (ProgressBar(total=n_t * per_time, unit="probe", delay=3.0, disable=not progress) as bar,
          one_lapack_thread()):
        for start in range(0, n_t, t_chunk):
            idx = np.arange(start, start + t_chunk).clip(max=n_t - 1)
            res = _probe_times(
                kmodel, place(take(states, idx)),
                place(take(activations, idx)), sites_j, forces, dur, n_steps,
            )
            m = min(t_chunk, n_t - start)
            outs.append([np.asarray(r)[:m] for r in res])
            bar.update(m * per_time)
    dx, dF, point0, tangent0 = (np.concatenate([o[i] for o in outs]) for i in range(4))
    finite = (np.isfinite(dx).all(axis=(-1, -2)) & np.isfinite(dF).all(axis=(-1, -2, -3)))
    result = ProbeResult(
        as_jax(dx), as_jax(dF[..., 0, :]), as_jax(dF), as_jax(point0), as_jax(tangent0), forces,
    )
    return result, finite


def probe(
    model: ProbeableModel,
    states,
    activations,
    sites,
    settings: ProbeSettings = ProbeSettings(),
    *,
    progress: bool = True,
) -> ProbeResult:
    """Run every probe for states at T times and the given sites, as batches.

    ``states`` and ``activations`` are the model's pytrees with a leading
    time axis T (e.g. ``ArmState`` of a trajectory at the probe times and the
    activations u(t0)); ``sites`` an integer array (S,) of site indices.
    Each compiled call runs a chunk of times with all S x D pushed copies
    of each (``settings.chunk_size`` copies per call, at least one time).
    Raises :class:`ProbeUnstable` when a run goes non-finite
    (:func:`probe_runs` keeps them instead).
    """
    sites_np = check_sites(model, sites)
    result, _ = probe_runs(model, states, activations, sites_np, settings, progress=progress)
    unstable = _unstable(result, sites_np)
    if unstable is not None:
        raise unstable
    return result


def _unstable(result: ProbeResult, sites_np: np.ndarray) -> ProbeUnstable | None:
    """The :class:`ProbeUnstable` of a result holding non-finite runs, or None."""
    dx, dF = np.asarray(result.dx), np.asarray(result.dF_static_variants)
    bad = ~(np.isfinite(dx).all(axis=-1) & np.isfinite(dF).all(axis=(-1, -2)))
    if not bad.any():
        return None
    ti, si, di = (int(v) for v in np.argwhere(bad)[0])
    return ProbeUnstable(
        f"{int(bad.sum())} probe runs went unstable (non-finite), the first at time index "
        f"{ti}, site {int(sites_np[si])}, direction {di}; use more probe steps "
        f"([probe] steps, OctopusArmModel.probe_steps) or a shorter or gentler probe",
        time_index=ti, site=int(sites_np[si]),
    )


def stiffness_field(result: ProbeResult, variant: int = 0) -> StiffnessField:
    """Fit K at every (time, site) and compute the ellipse metrics against the local tangent.

    ``variant`` picks the model's static-force definition
    (:meth:`ProbeableModel.static_site_force_variants`; 0 is the default one).
    """
    n_var = result.dF_static_variants.shape[-2]
    if not 0 <= variant < n_var:
        raise ValueError(f"static-force variant {variant} does not exist: the model offers {n_var}")
    fit = fit_stiffness(result.dx, np.asarray(result.dF_static_variants)[..., variant, :])
    return StiffnessField(fit, ellipse_metrics(fit.K, result.tangent), result)


def measure_stiffness(
    model: ProbeableModel,
    states,
    activations,
    sites,
    settings: ProbeSettings = ProbeSettings(),
    *,
    progress: bool = True,
) -> StiffnessField:
    """Probe and fit: the paper's stiffness at every (time, site)."""
    return stiffness_field(probe(model, states, activations, sites, settings, progress=progress))


def measure_stiffness_batch(
    models: Sequence[ProbeableModel],
    states: Sequence,
    activations: Sequence,
    sites,
    settings: ProbeSettings = ProbeSettings(),
    *,
    progress: bool = True,
    return_failures: bool = False,
) -> list[StiffnessField | ProbeUnstable]:
    """:func:`measure_stiffness` of B models that differ only in numbers, as one batch.

    ``models``: B probeable models of one structure (e.g. ``OctopusArmModel``
    of arms of one size with other widths or muscle strengths; a
    ``ValueError`` names the first that differs); ``states[b]``,
    ``activations[b]``: model b's states and activations at its T probe
    times (the same T for every model; the times themselves may differ);
    ``sites``: the site indices (S,), shared. Every (model, time) pair runs
    all S x D pushed copies, ``settings.chunk_size`` copies per compiled call
    as in :func:`probe` (at least one pair), the pairs of all models in one
    sequence of calls. Each field equals :func:`measure_stiffness` of its
    model alone to rounding (another compiled kernel; see
    ``tests/test_batch.py``). A model whose probes go non-finite gets its
    :class:`ProbeUnstable` in the list (``return_failures``), or the first
    is raised. Returns one :class:`StiffnessField` per model, in order.
    """
    require_x64("measure_stiffness_batch")
    models, states, activations = list(models), list(states), list(activations)
    n = len(models)
    if n < 1 or len(states) != n or len(activations) != n:
        raise ValueError(f"measure_stiffness_batch needs as many states ({len(states)}) and "
                         f"activations ({len(activations)}) as models ({n}), at least one")
    sites_np = check_sites(models[0], sites)
    lengths = set()
    for b in range(n):
        try:
            lengths.add(check_probe_inputs(states[b], activations[b]))
        except ValueError as err:
            raise ValueError(f"model {b}: {err}") from None
    if len(lengths) != 1:
        raise ValueError(f"every model needs the same number of probe times, got {sorted(lengths)}")
    (n_t,) = lengths
    # NumPy leaves: a chunk's pairs are gathered on the host, not by one dispatch per leaf
    models_b, n_steps = traced_steps(jax.tree_util.tree_map(np.asarray, stack(models, "model")))
    states_b = jax.tree_util.tree_map(np.asarray, stack(states, "model's states"))
    acts_b = jax.tree_util.tree_map(np.asarray, stack(activations, "model's activations"))
    sites_j = jnp.asarray(sites_np)
    forces = probe_forces(settings.force_n, settings.n_directions)
    dur = as_jax(np.float64(settings.interval_s))
    per_pair = sites_np.size * settings.n_directions
    n_pairs = n * n_t
    p_chunk = max(1, settings.chunk_size // per_pair)
    p_chunk = min(p_chunk, 1 << max(n_pairs - 1, 0).bit_length())
    p_chunk, place = device_split(models[0], p_chunk)  # the pairs as probe_runs's times
    outs = []
    with (ProgressBar(total=n_pairs * per_pair, unit="probe", delay=3.0, disable=not progress) as bar,
          one_lapack_thread()):
        for start in range(0, n_pairs, p_chunk):
            idx = np.arange(start, start + p_chunk).clip(max=n_pairs - 1)
            member, time = idx // n_t, idx % n_t
            res = _probe_pairs(
                place(take(models_b, member)),
                place(jax.tree_util.tree_map(lambda a: a[member, time], states_b)),
                place(jax.tree_util.tree_map(lambda a: a[member, time], acts_b)),
                sites_j, forces, dur, n_steps,
            )
            m = min(p_chunk, n_pairs - start)
            outs.append([np.asarray(r)[:m] for r in res])
            bar.update(m * per_pair)
    dx, dF, point0, tangent0 = (np.concatenate([o[i] for o in outs]).reshape(
        (n, n_t) + outs[0][i].shape[1:]) for i in range(4))
    fields: list[StiffnessField | ProbeUnstable] = []
    for b in range(n):
        result = ProbeResult(
            jnp.asarray(dx[b]), jnp.asarray(dF[b, ..., 0, :]), jnp.asarray(dF[b]),
            jnp.asarray(point0[b]), jnp.asarray(tangent0[b]), forces,
        )
        unstable = _unstable(result, sites_np)
        fields.append(unstable if unstable is not None else stiffness_field(result))
    failed = [f for f in fields if isinstance(f, ProbeUnstable)]
    if failed and not return_failures:
        raise failed[0]
    return fields
