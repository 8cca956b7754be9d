"""JAX process settings that octoarm needs, set only when asked (never at import).

Importing :mod:`octoarm` changes nothing in JAX. What octoarm needs, and who
sets it:

* **64-bit floats** (``jax_enable_x64``): the constant-area constraint is held
  to 1e-9 relative and the stiffness probes difference displacements of order
  1e-7 m, both beyond float32. The library's entry points (building an arm,
  :func:`~octoarm.sim.simulate.simulate`, the probes and limits) call
  :func:`require_x64`, which raises :class:`Float64Required` saying how to
  turn it on; :func:`enable_x64` does so. The command line turns it on itself.
* **one CPU device per core** (``jax_num_cpu_devices``): only the exact
  small-force limit (:func:`~octoarm.stiffness.linear.linear_response_stiffness`)
  splits its times over devices. It is an opt-in, :func:`use_all_cpu_cores`,
  because it changes what ``jax.devices("cpu")`` returns for every library
  in the process; the command line opts in.
* **the persistent compilation cache** (:func:`enable_compile_cache`): kept
  compiled kernels, so a later process skips compilation; the command line
  keeps them in :func:`default_compile_cache`.

:func:`configure_process` does all three, as the command line and its worker
processes do.
"""

from __future__ import annotations

import os
from pathlib import Path

#: Kernels that compile faster than this (s) are not kept in the compile cache: the
#: per-shape NumPy-like helpers. reproduce's second process loads what the first wrote.
COMPILE_CACHE_MIN_S = 0.3


class Float64Required(RuntimeError):
    """octoarm was called while JAX computes in 32-bit floats."""


def x64_enabled() -> bool:
    """Whether JAX computes in 64-bit floats (``jax_enable_x64``)."""
    import jax

    return bool(jax.config.jax_enable_x64)


def require_x64(what: str = "octoarm") -> None:
    """Raise :class:`Float64Required` unless 64-bit floats are on; ``what`` names the caller."""
    if not x64_enabled():
        raise Float64Required(
            f"{what} needs 64-bit floats in JAX, which are off: call octoarm.enable_x64() "
            "(or jax.config.update('jax_enable_x64', True)) before any JAX computation, or set "
            "the environment variable JAX_ENABLE_X64=1"
        )


def enable_x64() -> None:
    """Turn on 64-bit floats in JAX for this process (``jax_enable_x64``)."""
    import jax

    jax.config.update("jax_enable_x64", True)


def usable_cores() -> int:
    """CPU cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def use_all_cpu_cores() -> bool:
    """Ask JAX for one CPU device per usable core (opt-in); return whether it was set.

    Only possible before JAX's backends start (the first computation); after
    that, and when the user chose already (``JAX_NUM_CPU_DEVICES`` or
    ``--xla_force_host_platform_device_count`` in ``XLA_FLAGS``), the devices
    are kept as they are (False). Starts nothing itself.
    """
    import jax

    chosen = jax.config.jax_num_cpu_devices != -1 or (
        "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", ""))
    cores = usable_cores()
    if chosen or cores < 2:
        return False
    try:
        jax.config.update("jax_num_cpu_devices", cores)
    except RuntimeError:
        return False  # the backends are running already: keep their devices
    return True


def default_compile_cache() -> Path:
    """Where the command line keeps compiled kernels: the user cache folder's ``octoarm/jax``."""
    import platformdirs

    return Path(platformdirs.user_cache_dir("octoarm")) / "jax"


def enable_compile_cache(folder: str | os.PathLike[str] | None) -> None:
    """Keep compiled kernels in ``folder`` so a later process skips compilation.

    ``None`` or ``"none"``: no cache. Raises ``NotADirectoryError`` when
    ``folder`` exists and is not a folder.
    """
    if folder is None or str(folder).lower() == "none":
        return
    import jax

    path = Path(folder)
    if path.exists() and not path.is_dir():
        raise NotADirectoryError(f"compile cache {path} exists and is not a folder; give a folder "
                                 "or 'none'")
    path.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", COMPILE_CACHE_MIN_S)


def configure_process(compile_cache: str | os.PathLike[str] | None = None, *,
                      all_cores: bool = True) -> None:
    """What the command line sets: 64-bit floats, the compile cache and (``all_cores``) the cores."""
    enable_x64()
    enable_compile_cache(compile_cache)
    if all_cores:
        use_all_cpu_cores()


__all__ = [
    "COMPILE_CACHE_MIN_S",
    "RUN_FEW_TIMES",
    "XLA_OPTIONS",
    "Float64Required",
    "configure_process",
    "default_compile_cache",
    "enable_compile_cache",
    "enable_x64",
    "kernel",
    "require_x64",
    "use_all_cpu_cores",
    "usable_cores",
    "x64_enabled",
]


#: XLA options of every compiled kernel of octoarm (:func:`kernel`): XLA CPU's loop emitters
#: instead of its MLIR fusion emitters (``xla_cpu_use_fusion_emitters``). The fusion emitters
#: compile the arm's kernels about twice as slowly and run them no faster: the simulation
#: kernel 3.2 s against 1.6 s, the reaching probe kernel 6.1 s against 3.2 s, and the same cost
#: per step attempt within the machine's noise (2-core machine, medians of 2 rounds of
#: ``benchmarks/compile_options.py``). The arithmetic is the same to rounding: the default
#: reach agrees to 1e-12 m over its first 0.15 s, before the reach amplifies rounding
#: (docs/model.md). An option of XLA's CPU back end; not measured on a GPU.
XLA_OPTIONS: dict = {"xla_cpu_use_fusion_emitters": False}

#: XLA options of the kernels a study calls a few times, whose compilation costs more than
#: their runs (the impedance and the relaxed and instantaneous limits of one state):
#: :data:`XLA_OPTIONS` and LLVM's optimisation off. The reaching study's impedance at 102
#: times took 4.5 s with its compilation instead of 7.8 s, its runs 0.98 s instead of 0.75 s
#: (2-core machine; ``benchmarks/compile_profile.py`` gives every kernel's compile time).
RUN_FEW_TIMES: dict = {**XLA_OPTIONS, "xla_backend_optimization_level": 0}


def _staging() -> bool:
    """Whether JAX is tracing into another compiled function or a control-flow body now."""
    try:
        from jax._src import core  # private; without it every call takes the nested path
    except ImportError:  # pragma: no cover
        return True
    clean = getattr(core, "trace_state_clean", None)
    return True if clean is None else not clean()


def kernel(fn=None, /, *, few_times: bool = False, options: dict | None = None,
           jit=None, **jit_kwargs):
    """``equinox.filter_jit`` (or ``jit``, e.g. ``jax.jit``) of ``fn`` with octoarm's XLA options.

    :data:`XLA_OPTIONS`, with ``few_times`` :data:`RUN_FEW_TIMES`, then ``options`` over them.
    JAX takes compiler options only on a top-level call: called while another function is
    traced (inside a ``jax.jit``, a ``lax.scan`` body), the kernel is the same jit without
    them, compiled as part of the caller. An XLA that lacks one of the options (another JAX
    version) gets one ``RuntimeWarning``, and every kernel then compiles with XLA's defaults.
    Usable as ``@kernel`` or ``@kernel(few_times=True)``.
    """
    if fn is None:
        return lambda f: kernel(f, few_times=few_times, options=options, jit=jit, **jit_kwargs)
    import functools

    if jit is None:
        import equinox as eqx

        jit = eqx.filter_jit
    compiler_options = {**(RUN_FEW_TIMES if few_times else XLA_OPTIONS), **(options or {})}
    top = jit(fn, compiler_options=compiler_options, **jit_kwargs)
    nested = jit(fn, **jit_kwargs)

    @functools.wraps(fn)
    def call(*args, **kwargs):
        if _staging() or _OPTIONS_REFUSED:
            return nested(*args, **kwargs)
        try:
            return top(*args, **kwargs)
        except Exception as error:  # an XLA that lacks one of the options: its defaults
            if "No such compile option" not in str(error):
                raise
            _refuse_options(compiler_options, error)
            return nested(*args, **kwargs)

    return call


#: Set once an XLA refused one of octoarm's compiler options (:func:`kernel`).
_OPTIONS_REFUSED: list = []


def _refuse_options(options: dict, error: Exception) -> None:
    """From now on every kernel compiles with XLA's defaults; say so once."""
    import warnings

    if not _OPTIONS_REFUSED:
        _OPTIONS_REFUSED.append(sorted(options))
        reason = str(error).strip().splitlines()[0]
        warnings.warn(f"this XLA refuses octoarm's compiler options ({reason}): every kernel "
                      "now compiles with XLA's defaults, which gives the same results to "
                      "rounding but compiles more slowly", RuntimeWarning, stacklevel=3)
