"""Test configuration: 64-bit floats and strict dtype promotion, as STYLE.md asks; shared fixtures."""

import os
import tempfile

import jax
import jax.numpy as jnp
import numpy as np
import pytest

# The command line keeps compiled kernels in the user cache folder (platformdirs, so
# XDG_CACHE_HOME on Linux). The tests get a fresh one, shared by their subprocesses: they
# must neither read kernels another program left in the user's cache (a stale or foreign
# entry made deserialisation segfault here) nor fill it.
os.environ["XDG_CACHE_HOME"] = tempfile.mkdtemp(prefix="octoarm-tests-cache-")

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_dtype_promotion", "strict")


@pytest.fixture(autouse=True, scope="module")
def _compiled_kernels_freed_after_each_module():
    """Free JAX's compiled kernels after each test module.

    Each kept kernel holds memory mappings (LLVM's code and data): 7,700 after the
    first 25 of the suite's 540 tests. Kept for the whole run they near Linux's limit
    on a process's mappings (``vm.max_map_count``, 65530 here), and a full run
    segfaulted in a late compilation or kernel serialisation (in CI, and here twice).
    Modules share few kernels, so little is compiled twice.
    """
    yield
    import gc

    jax.clear_caches()
    gc.collect()


@pytest.fixture(autouse=True)
def _compile_cache_stays_off():
    """Turn the persistent compile cache off again after a test that turned it on.

    The command line, called in this process, turns JAX's cache on for the whole
    process; kept on, every later test would write its kernels into it (time, disk,
    and more memory mappings). Tests that want the cache turn it on themselves.
    """
    yield
    if jax.config.jax_compilation_cache_dir is not None:
        from jax.experimental.compilation_cache import compilation_cache

        jax.config.update("jax_compilation_cache_dir", None)
        compilation_cache.reset_cache()


def _random_arm_state(params, seed, position_noise_m=2e-4):
    """A perturbed, moving, activated and loaded arm state: (pos m, vel m/s, activations, load N).

    The base boundary stays at rest where it is clamped.
    """
    rng = np.random.default_rng(seed)
    pos = params.rest_positions + position_noise_m * rng.standard_normal(params.rest_positions.shape)
    pos = pos.at[0].set(params.rest_positions[0])
    vel = jnp.asarray(0.05 * rng.standard_normal(pos.shape)).at[0].set(0.0)
    act = jnp.asarray(rng.uniform(0.0, 1.0, 3 * params.n_segments + 1))
    load = jnp.asarray(0.01 * rng.standard_normal(pos.shape))
    return pos, vel, act, load


@pytest.fixture
def random_arm_state():
    """``make(params, seed, position_noise_m=2e-4) -> (pos, vel, act, load)``, see :func:`_random_arm_state`."""
    return _random_arm_state
