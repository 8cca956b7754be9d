"""What importing octoarm sets in JAX: 64-bit floats and one CPU device per usable core."""

import os
import subprocess
import sys

import pytest

PROBE = ("import octoarm, jax; print(jax.config.jax_enable_x64, len(jax.devices('cpu')))")


def _run(code, **env):
    environ = {k: v for k, v in os.environ.items() if k not in ("JAX_NUM_CPU_DEVICES", "XLA_FLAGS")}
    environ.update(env)
    out = subprocess.run([sys.executable, "-c", code], env=environ, check=True,
                         capture_output=True, text=True).stdout.split()
    return out[0] == "True", int(out[1])


def test_import_enables_x64_and_one_cpu_device_per_core():
    x64, devices = _run(PROBE)
    assert x64
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    assert devices == cores


@pytest.mark.parametrize("env", [{"JAX_NUM_CPU_DEVICES": "1"},
                                 {"XLA_FLAGS": "--xla_force_host_platform_device_count=1"}])
def test_user_choice_of_cpu_devices_is_kept(env):
    assert _run(PROBE, **env) == (True, 1)


def test_jax_already_initialised_keeps_its_devices():
    # a computation before the import fixes the backend: octoarm must not fail, and adds no device
    assert _run("import jax, jax.numpy as jnp; jnp.ones(1).block_until_ready(); " + PROBE) == (True, 1)
