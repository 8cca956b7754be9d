"""Dask distributed for sweeps: a local cluster or an existing one, set up by a worker plugin.

:class:`OctoarmWorkerSetup` is a ``distributed.WorkerPlugin``: on every
worker (also one the nanny restarts after a crash) it calls
:func:`octoarm.runtime.configure_process` (64-bit floats, the compile
cache). Each worker runs one point at a time (one Dask thread), so N
workers keep N cores busy. XLA's own thread pool is left as it is by
default: capping it (``single_thread=True``) changes the rounding of the
stiffness fits (measured: 3.4e-12 relative in ``K``), so a point's result
would depend on where it ran; its threads are idle on arms this small
anyway. :func:`local_client` starts a ``distributed.LocalCluster`` (one
worker process per core by default); :func:`connect` attaches to a running scheduler. The
sweep driver takes ``client.get_executor()``.
"""

from __future__ import annotations

import os
from typing import Any

from distributed import Client, LocalCluster, WorkerPlugin

#: XLA flags that keep one JAX computation on one CPU thread (``single_thread=True``).
SINGLE_THREAD_XLA_FLAGS = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"


class OctoarmWorkerSetup(WorkerPlugin):
    """Worker setup for octoarm points: 64-bit floats, the compile cache, one CPU thread.

    ``compile_cache``: a folder the workers keep compiled kernels in (shared
    between them: a second worker loads what the first compiled), or None.
    ``single_thread``: cap XLA's CPU threads (``XLA_FLAGS``, only when the
    user set none and only before JAX's backend starts in that worker); off
    by default, see the module docstring.
    """

    name = "octoarm-setup"

    def __init__(self, compile_cache: str | None = None, *, single_thread: bool = False):
        self.compile_cache = None if compile_cache is None else str(compile_cache)
        self.single_thread = single_thread

    def setup(self, worker: Any) -> None:
        if self.single_thread and "XLA_FLAGS" not in os.environ:
            os.environ["XLA_FLAGS"] = SINGLE_THREAD_XLA_FLAGS
        from octoarm.runtime import configure_process

        configure_process(self.compile_cache, all_cores=False)


def local_client(n_workers: int | None = None, *, threads_per_worker: int = 1,
                 compile_cache: str | os.PathLike[str] | None = None,
                 dashboard: bool = False, **cluster_kwargs: Any) -> Client:
    """A client of a new ``LocalCluster``: ``n_workers`` processes (default: one per core).

    ``threads_per_worker``: points run at once per worker (1: JAX gets its
    core to itself). Close the client and its cluster with ``client.close();
    client.cluster.close()`` (or use :func:`close`).
    """
    from octoarm.runtime import usable_cores

    n = n_workers if n_workers is not None else usable_cores()
    if n < 1:
        raise ValueError(f"n_workers must be >= 1, got {n}")
    cluster = LocalCluster(n_workers=n, threads_per_worker=threads_per_worker, processes=True,
                           dashboard_address=":0" if dashboard else None, **cluster_kwargs)
    client = Client(cluster)
    register_setup(client, compile_cache)
    return client


def connect(address: str, *, compile_cache: str | os.PathLike[str] | None = None) -> Client:
    """A client of the running scheduler at ``address`` (e.g. ``tcp://host:8786``), set up."""
    client = Client(address)
    register_setup(client, compile_cache)
    return client


def register_setup(client: Client, compile_cache: str | os.PathLike[str] | None) -> None:
    """Register :class:`OctoarmWorkerSetup` on every worker (present and future)."""
    client.register_plugin(OctoarmWorkerSetup(None if compile_cache is None else str(compile_cache)))


def close(client: Client) -> None:
    """Close ``client`` and, when this process started it, its local cluster."""
    cluster = client.cluster
    client.close()
    if isinstance(cluster, LocalCluster):
        cluster.close()


__all__ = ["OctoarmWorkerSetup", "SINGLE_THREAD_XLA_FLAGS", "close", "connect", "local_client",
           "register_setup"]
