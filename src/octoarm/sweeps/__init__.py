"""Sweeps: any simulation or study over a grid of configurations, serially or on Dask.

:mod:`~octoarm.sweeps.spec` reads a sweep file and resolves its points;
:mod:`~octoarm.sweeps.engine` runs them on any ``concurrent.futures.Executor``,
each point's result written atomically and reused; :mod:`~octoarm.sweeps.combine`
gathers them into one dataset; :mod:`~octoarm.sweeps.cluster` gives the Dask
executors. Nothing is imported from JAX or Dask until it is used.
"""
