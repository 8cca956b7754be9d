"""Calling a compiled function on batches of any size with one compilation: fixed-size chunks.

JAX compiles a function once per argument shape. Functions that act
independently on each element of a batch (2x2 stiffness fits, ellipse
metrics, per-state diagnostics) are called here in chunks of a fixed size,
the last one padded, so that one compilation serves every batch size (and,
through the persistent compile cache, every process).
"""

from __future__ import annotations

import jax
import numpy as np


def as_jax(a) -> jax.Array:
    """A host array (NumPy, or anything ``np.asarray`` takes) as a JAX array of the same dtype.

    It copies the values to the default device with ``jax.device_put``, which compiles
    nothing: ``jnp.asarray`` of a NumPy array compiles a small program for every new shape in
    JAX 0.10 (about 20 ms each, 78 of them in a quick reproduction). The copy is made on the
    host first: on the CPU ``device_put`` may alias a suitably aligned NumPy buffer (``may_alias``
    notwithstanding, JAX 0.10), and a caller changing its array would change the JAX one.
    """
    return jax.device_put(np.array(a, copy=True))


def to_jax(a) -> jax.Array:
    """``a`` itself if it is a JAX array (or a tracer), else :func:`as_jax` of it."""
    return a if isinstance(a, jax.Array) else as_jax(a)


def traced(tree) -> bool:
    """Whether a leaf of ``tree`` is being traced by JAX (``jit``, ``vmap``): host (NumPy) work
    on its values is then impossible, and the caller stays in ``jax.numpy``."""
    return any(isinstance(a, jax.core.Tracer) for a in jax.tree_util.tree_leaves(tree))


def take(tree, index):
    """Every leaf of ``tree`` at ``index`` along its leading axis, as JAX arrays.

    It indexes on the host (NumPy) and gives the same values as ``leaf[index]``, so a host
    loop over times compiles no gather per shape (JAX compiles an eager indexing for each new
    shape). Under a JAX trace, and for a weakly typed leaf (whose type a NumPy round trip
    would make strong), it is plain ``leaf[index]``.
    """
    if traced(tree):
        return jax.tree_util.tree_map(lambda a: a[index], tree)
    index = np.asarray(index)

    def one(a):
        if getattr(a, "weak_type", False):
            return a[index]
        return as_jax(np.asarray(a)[index])

    return jax.tree_util.tree_map(one, tree)


def apply_in_chunks(fn, arrays, core_ndims, chunk: int):
    """``fn(*arrays)`` for a jitted ``fn`` that is independent along the leading (batch) axes.

    Each of ``arrays`` has ``core_ndims[i]`` trailing axes that ``fn`` acts
    on; the leading axes broadcast together and are flattened and cut into
    calls of ``chunk`` elements (the last padded with its final element), so
    ``fn`` compiles once for any batch shape. Under a JAX trace (``jit``,
    ``vmap``) ``fn`` is called directly. Returns ``fn``'s pytree with the
    broadcast leading axes restored.
    """
    if traced(arrays):
        return fn(*arrays)
    arrays = [np.asarray(a) for a in arrays]
    lead = np.broadcast_shapes(*(a.shape[: a.ndim - k] for a, k in zip(arrays, core_ndims)))
    flat = [np.broadcast_to(a, lead + a.shape[a.ndim - k :]).reshape((-1,) + a.shape[a.ndim - k :])
            for a, k in zip(arrays, core_ndims)]
    n = flat[0].shape[0]
    parts = []
    for start in range(0, max(n, 1), chunk):
        idx = np.arange(start, start + chunk).clip(min=0, max=max(n - 1, 0))
        out = fn(*(as_jax(f[idx]) if n else as_jax(np.zeros((chunk,) + f.shape[1:], f.dtype))
                   for f in flat))
        m = min(chunk, n - start)
        parts.append(jax.tree_util.tree_map(lambda a, m=m: np.asarray(a)[:m], out))
    return jax.tree_util.tree_map(
        lambda *a: as_jax(np.concatenate(a).reshape(lead + a[0].shape[1:])), *parts)


def stack(items, what: str = "member"):
    """Stack pytrees of one structure along a new leading (batch) axis, as NumPy-backed JAX arrays.

    Every item must have the same tree structure (static fields included:
    arm size, enums, step counts) and leaf shapes as the first; otherwise a
    ``ValueError`` names the first ``what`` that differs and how. Only
    numeric leaves may differ between members: that is what ``jax.vmap``
    can batch.
    """
    items = list(items)
    if not items:
        raise ValueError(f"a batch needs at least one {what}")
    leaves0, treedef0 = jax.tree_util.tree_flatten(items[0])
    for i, item in enumerate(items[1:], start=1):
        leaves, treedef = jax.tree_util.tree_flatten(item)
        if treedef != treedef0:
            raise ValueError(
                f"{what} {i} differs from {what} 0 in structure (arm size, a static option or "
                f"the kind of an object), not only in numbers: it cannot share a batch")
        for k, (a, b) in enumerate(zip(leaves0, leaves)):
            if np.shape(a) != np.shape(b):
                raise ValueError(f"{what} {i} has an array of shape {np.shape(b)} where {what} 0 "
                                 f"has {np.shape(a)} (leaf {k}): it cannot share a batch")
    return jax.tree_util.tree_map(lambda *a: as_jax(np.stack([np.asarray(x) for x in a])),
                                  *items)


def time_sharding():
    """How a batch (probe times, probe pairs, runs) is split over devices: every CPU device, or ``None``.

    ``None`` (one device, no split) unless JAX's default backend is the CPU
    with more than one device. JAX has one CPU device unless asked for more:
    the command line asks for one per core (:func:`octoarm.runtime.use_all_cpu_cores`,
    which a library user may call too). Each device then runs its share of the
    times on its own thread, which a single-device program cannot: its
    batched operations run on one core. Used by the exact small-force limit
    (:mod:`octoarm.stiffness.linear`), the perturbation probes of the arm
    (:func:`octoarm.stiffness.probe.probe_runs`, ``measure_stiffness_batch``) and
    :func:`octoarm.sim.simulate.simulate_batch`.
    """
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    if jax.default_backend() != "cpu":
        return None
    devices = jax.local_devices()
    if len(devices) < 2:
        return None
    return NamedSharding(Mesh(np.array(devices), ("time",)), PartitionSpec("time"))
