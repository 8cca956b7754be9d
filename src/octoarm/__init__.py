"""octoarm: a 2D muscular-hydrostat (octopus) arm simulator and stiffness analyser.

The arm model is that of Yekutieli et al. (2005), specified in MODEL.md; the
stiffness method is that of Held, Yekutieli & Flash (ICRA 2012).

Importing octoarm sets two JAX options:

* 64-bit floats (``jax_enable_x64``): the constant-area constraint is held to
  1e-9 relative and the stiffness probes difference displacements of order
  1e-7 m, both beyond float32.
* one CPU device per usable core (``jax_num_cpu_devices``), so that the exact
  small-force limit (:func:`octoarm.stiffness.linear.linear_response_stiffness`)
  can split its times over the cores; everything else runs on the first
  device as before. This is skipped when JAX has already run a computation
  (the option can then no longer change) or when the option was set already,
  e.g. ``JAX_NUM_CPU_DEVICES=1`` in the environment to keep one device.
"""

import os

import jax

jax.config.update("jax_enable_x64", True)


def _one_cpu_device_per_core() -> None:
    if jax.config.jax_num_cpu_devices != -1 or "xla_force_host_platform_device_count" in os.environ.get(
        "XLA_FLAGS", ""
    ):
        return  # the user chose
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        cores = os.cpu_count() or 1
    if cores > 1:
        try:
            jax.config.update("jax_num_cpu_devices", cores)
        except RuntimeError:
            pass  # JAX's backends are initialised already: keep their devices


_one_cpu_device_per_core()

__version__ = "0.1.0"
