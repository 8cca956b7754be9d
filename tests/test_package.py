"""The package as a library: importing it changes nothing, its entry points explain float64, its
public API is complete, and the command line answers --help without loading JAX."""

import os
import subprocess
import sys

import pytest

import octoarm

#: Prints the JAX configuration a process sees: x64, CPU devices, whether jax was imported.
PROBE = ("import sys, octoarm; loaded = 'jax' in sys.modules; import jax; "
         "print(loaded, jax.config.jax_enable_x64, jax.config.jax_num_cpu_devices, "
         "len(jax.devices('cpu')))")


def _run(code, **env):
    environ = {k: v for k, v in os.environ.items()
               if k not in ("JAX_NUM_CPU_DEVICES", "XLA_FLAGS", "JAX_ENABLE_X64")}
    environ.update(env)
    return subprocess.run([sys.executable, "-c", code], env=environ, check=True,
                          capture_output=True, text=True).stdout.split()


def test_import_changes_no_jax_setting():
    # a fresh process: octoarm imports no JAX and JAX keeps its own defaults
    before = _run("import jax; print(jax.config.jax_enable_x64, jax.config.jax_num_cpu_devices, "
                  "len(jax.devices('cpu')))")
    loaded, *after = _run(PROBE)
    assert loaded == "False"
    assert after == before == ["False", "-1", "1"]


def test_public_api_loads_lazily_and_completely():
    missing = [name for name in octoarm.__all__ if not hasattr(octoarm, name)]
    assert not missing
    assert octoarm.simulate.__module__ == "octoarm.sim.simulate"
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        octoarm.nope  # noqa: B018


def test_library_call_without_float64_raises_the_explaining_error():
    code = ("import octoarm\n"
            "try:\n    octoarm.tapered_arm(3)\n"
            "except octoarm.Float64Required as e:\n    print('RAISED', e)\n")
    out = " ".join(_run(code))
    assert out.startswith("RAISED") and "octoarm.enable_x64()" in out and "JAX_ENABLE_X64=1" in out


def test_enable_x64_and_opt_in_cores():
    out = _run("import octoarm, jax; octoarm.enable_x64(); print(octoarm.use_all_cpu_cores()); "
               "print(jax.config.jax_enable_x64, len(jax.devices('cpu')), "
               "octoarm.tapered_arm(3).rest_positions.dtype)")
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    assert out == [str(cores > 1), "True", str(cores), "float64"]


@pytest.mark.parametrize("env", [{"JAX_NUM_CPU_DEVICES": "1"},
                                 {"XLA_FLAGS": "--xla_force_host_platform_device_count=1"}])
def test_user_choice_of_cpu_devices_is_kept(env):
    out = _run("import octoarm, jax; print(octoarm.use_all_cpu_cores(), len(jax.devices('cpu')))",
               **env)
    assert out == ["False", "1"]


def test_help_imports_no_jax():
    code = ("import sys, contextlib, io\nfrom octoarm.cli import main\n"
            "with contextlib.redirect_stdout(io.StringIO()):\n"
            "    try:\n        main(['--help'])\n    except SystemExit:\n        pass\n"
            "print('jax' in sys.modules, 'xarray' in sys.modules, 'pydantic' in sys.modules)")
    assert _run(code) == ["False", "False", "False"]


def test_package_ships_its_configurations_and_typing_marker():
    from importlib import resources

    root = resources.files("octoarm")
    assert (root / "py.typed").is_file()
    for name in ("reaching", "bending"):
        assert (root / "configs" / f"{name}.toml").is_file()


def _module_imports():
    """Module -> the octoarm modules it imports anywhere (functions too; not under TYPE_CHECKING)."""
    import ast
    from pathlib import Path

    root = Path(octoarm.__file__).resolve().parent
    graph = {}
    for path in root.rglob("*.py"):
        parts = path.relative_to(root.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        tree = ast.parse(path.read_text())
        skip = {id(n) for node in ast.walk(tree) if isinstance(node, ast.If)
                and "TYPE_CHECKING" in ast.unparse(node.test) for n in ast.walk(node)}
        deps = set()
        for node in ast.walk(tree):
            if id(node) in skip:
                continue
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("octoarm"):
                deps.add(node.module)
            elif isinstance(node, ast.Import):
                deps.update(a.name for a in node.names if a.name.startswith("octoarm"))
        deps.discard(name)
        graph[name] = deps
    return graph


def test_no_import_cycles():
    graph = _module_imports()
    state, cycles = {}, []

    def visit(node, stack):
        state[node] = "open"
        for dep in sorted(graph.get(node, ())):
            if dep not in graph:
                continue
            if state.get(dep) == "open":
                cycles.append(stack[stack.index(dep):] + [dep])
            elif dep not in state:
                visit(dep, stack + [dep])
        state[node] = "done"

    for module in sorted(graph):
        if module not in state:
            visit(module, [module])
    assert not cycles, cycles


def test_importing_every_module_builds_no_array_and_starts_no_backend():
    # with 64-bit floats off: an array built at import would be float32 (a warning, made an
    # error here) and would start JAX's backends, fixing its devices for the whole process
    code = ("import warnings, pkgutil, importlib\nwarnings.simplefilter('error')\n"
            "import octoarm\n"
            "for m in pkgutil.walk_packages(octoarm.__path__, 'octoarm.'):\n"
            "    importlib.import_module(m.name)\n"
            "from jax._src import xla_bridge\nprint(len(xla_bridge._backends))\n")
    assert _run(code) == ["0"]


def test_host_arrays_become_jax_arrays_without_compiling(caplog):
    """JAX 0.10 compiles a small program for every new shape that ``jnp.asarray`` of a NumPy
    array or an eager indexing meets (20-40 ms each); the host-side conversions of a study
    compile nothing, and give the values, dtypes and strong types those gave."""
    import logging

    import jax
    import numpy as np

    from octoarm.batching import as_jax, take
    from octoarm.model.params import tapered_arm
    from octoarm.model.posture import ArmState, straight_state

    params = tapered_arm(7)  # an arm size no other test builds: nothing of it is compiled yet
    rng = np.random.default_rng(3)
    host = rng.normal(size=(5, 8, 2, 2))
    with jax.log_compiles(True), caplog.at_level(logging.WARNING, logger="jax"):
        a = as_jax(host)
        rows = take((a, host[:, 0]), np.array([4, 0, 2]))
        state = straight_state(params)
        flat = ArmState(as_jax(host[0]), as_jax(host[1])).flat()
        arc = params.rest_arc_positions
    compiled = [r.getMessage() for r in caplog.records if "Compiling" in r.getMessage()]
    assert compiled == []
    flat_before = np.concatenate([host[0].ravel(), host[1].ravel()])
    host[0, 0, 0, 0] += 1.0  # a copy, not a view of the host array
    assert np.asarray(a)[0, 0, 0, 0] == host[0, 0, 0, 0] - 1.0
    # device_put alone aliased about half of these buffers (their alignment decides)
    for size in range(1, 41):
        source = rng.normal(size=(size, 3))
        converted = as_jax(source)
        source += 1.0
        assert not np.array_equal(np.asarray(converted), source), size
    assert a.dtype == np.float64 and not a.weak_type
    np.testing.assert_array_equal(rows[0], np.asarray(a)[[4, 0, 2]])
    np.testing.assert_array_equal(rows[1], np.asarray(a)[[4, 0, 2], 0])
    np.testing.assert_array_equal(flat, flat_before)
    assert not np.asarray(state.velocities).any()
    # the rest arc positions: 0 at the base, the summed centreline chords (m)
    rest = np.asarray(params.rest_positions)
    chords = np.diff(rest.mean(axis=1), axis=0)
    np.testing.assert_allclose(arc, np.concatenate([[0.0], np.cumsum(np.hypot(*chords.T))]),
                               rtol=1e-15, atol=1e-18)
    assert float(arc[-1]) == pytest.approx(0.24, rel=1e-12)  # the arm's length


def test_kernel_takes_its_options_at_top_level_and_drops_them_nested():
    """JAX refuses compiler options on a jit nested in another: a kernel called inside a jit,
    a scan body or a vmap runs without them, with the value it has at top level."""
    import jax
    import jax.numpy as jnp

    from octoarm.runtime import kernel

    def f(x, k=2.0):
        return jnp.tanh(x) * k + jnp.exp(-x * x)

    top = kernel(f)
    few = kernel(f, few_times=True)
    static = kernel(f, jit=jax.jit, static_argnames="k")
    x = jnp.linspace(-2.0, 2.0, 5)
    want = f(x)
    for g in (top, few, static):
        assert jnp.allclose(g(x), want, rtol=1e-14, atol=0)
        assert jnp.allclose(jax.jit(lambda v: g(v))(x), want, rtol=1e-14, atol=0)
        assert jnp.allclose(jax.vmap(g)(x), want, rtol=1e-14, atol=0)
        total, _ = jax.lax.scan(lambda c, v: (c + g(v), None), 0.0, x)
        assert jnp.isclose(total, want.sum(), rtol=1e-14)


def test_kernel_options_are_accepted_and_a_refused_one_falls_back_to_xla_defaults(monkeypatch):
    """The pinned XLA takes octoarm's options without a word; one that lacks an option (another
    JAX version) warns once and compiles every kernel with its defaults, same values."""
    import warnings

    import jax.numpy as jnp

    from octoarm import runtime

    monkeypatch.setattr(runtime, "_OPTIONS_REFUSED", [])
    x = jnp.linspace(-1.0, 1.0, 4)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert runtime.XLA_OPTIONS
        runtime.kernel(lambda v: v * 3.0)(x)
        runtime.kernel(lambda v: v * 4.0, few_times=True)(x)
    assert not runtime._OPTIONS_REFUSED
    with pytest.warns(RuntimeWarning, match="refuses octoarm's compiler options"):
        y = runtime.kernel(lambda v: v * 5.0, options={"xla_cpu_no_such_option": True})(x)
    assert jnp.array_equal(y, x * 5.0) and runtime._OPTIONS_REFUSED
    with warnings.catch_warnings():  # said once; the next kernels take XLA's defaults quietly
        warnings.simplefilter("error")
        assert jnp.array_equal(runtime.kernel(lambda v: v - 1.0)(x), x - 1.0)
