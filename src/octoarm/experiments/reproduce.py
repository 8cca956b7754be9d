"""``octoarm reproduce``: every study of the paper, then one self-contained HTML report.

The studies run in order (reaching, bending, theory, robustness,
probe-interval), each into the same folder through its runner
(:mod:`octoarm.experiments.common`). ``quick`` runs coarse versions of the
paper's four studies (:data:`QUICK_STUDIES`); the probe-interval study (our
measurement of the paper's unstated probe interval, not one of its
experiments) runs in the full reproduction, or with ``studies``: compiling
its own kernels took 29 s of a one-process cold quick run's 107 s. With
``workers=2`` (the default) the studies of :data:`SECOND_PROCESS` (bending,
theory, probe-interval) run in a second Python process beside the others:
one process alone keeps the 2 cores only about 1.3-1.5 busy on average
(tracing, single-threaded compilation and figure drawing leave one idle), so
the pair finishes sooner. When the reaching study is to be computed, the
second process first compiles its probe kernel
(:func:`octoarm.experiments.reaching.compile_reaching_probe`) while the
first simulates the reach; with JAX's persistent compilation cache on (the
command line's default) the first then loads the kernel instead of compiling
it again, and bending, in the second, reuses it (and loads the reach's
integrator, which the wave and the constant bending activations share).
Bending needs nothing from the others; theory and probe-interval start once
the reaching study has written its file. The second process shows no
progress bars of its own (they would interleave); its studies print one line
each when they finish. The results are the same as in one process (each
study's computation does not depend on where it runs;
tests/test_reproduce.py compares a study run both ways). A study whose
netCDF file is current (same configuration, settings and ``quick``) is read
back, not recomputed; so a run interrupted part way keeps the studies it
finished, and the next run resumes with the first one missing. ``force``
recomputes all of them.
Progress is printed per study; the long studies show their own bars.

Then :func:`octoarm.report.html.write_report` writes ``report.html``, and
``reproduce_summary.json`` keeps every comparison row and the run times.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path

from octoarm.experiments.common import StudyOutput, finite_json
from octoarm.io.atomic import write_text_atomic

#: The studies in the order they run; each takes (out_dir, quick, force, progress, reaching).
STUDY_NAMES = ("reaching", "bending", "theory", "robustness", "probe_interval")
#: What ``quick`` runs by default: the paper's four studies. The probe-interval study (not one
#: of the paper's experiments) compiles kernels no other study uses (module docstring).
QUICK_STUDIES = ("reaching", "bending", "theory", "robustness")
#: Studies that run in the second process when ``workers=2``; the others run in this one.
SECOND_PROCESS = ("bending", "theory", "probe_interval")
#: Studies that take the reaching study's dataset (and so start after it).
NEEDS_REACHING = ("theory", "robustness", "probe_interval")


def _runner(name: str) -> Callable[..., StudyOutput]:
    """The runner of study ``name`` as f(out_dir, quick, force, progress, reaching_dataset)."""
    import importlib

    module = importlib.import_module(f"octoarm.experiments.{name}")
    run = getattr(module, f"run_{name}_study")
    if name not in NEEDS_REACHING:
        return lambda out, q, f, p, r: run(out, quick=q, force=f, progress=p)
    return lambda out, q, f, p, r: run(out, quick=q, force=f, progress=p, reaching_dataset=r)


def _worker_setup(cache_dir: str | None) -> None:
    """The second process: same JAX settings as the first (float64, CPU devices, compile cache)."""
    import octoarm  # noqa: F401  (float64 and one CPU device per core, as in the first)
    from octoarm.cli import enable_compile_cache

    if cache_dir:
        enable_compile_cache(cache_dir)


def second_process_pool():
    """A one-process pool for studies run beside this process, with this process's JAX settings.

    Spawned, not forked: this process already runs XLA's threads. Its
    ``submit(_run_timed, name, out, quick, force, progress, reaching)``
    returns a future of (StudyOutput, wall time s).
    """
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    import jax

    return ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"),
                               initializer=_worker_setup,
                               initargs=(jax.config.jax_compilation_cache_dir,))


def _run_timed(name: str, out: Path, quick: bool, force: bool, progress: bool, reaching):
    """Run study ``name`` (in either process); return (output, wall time s)."""
    start = time.perf_counter()
    res = _runner(name)(out, quick, force, progress, reaching)
    return res, time.perf_counter() - start


def reproduce(out_dir, *, quick: bool = False, force: bool = False, progress: bool = True,
              studies: tuple[str, ...] | None = None, workers: int = 2) -> dict[str, StudyOutput]:
    """Run (or reuse) every study into ``out_dir`` and write ``report.html``; return the outputs.

    ``studies``: a subset of :data:`STUDY_NAMES` (the report covers those
    run); default all of them, or :data:`QUICK_STUDIES` with ``quick``.
    ``workers``: 1 runs every study in this process, one after the
    other; 2 runs :data:`SECOND_PROCESS` in a second process beside the
    rest (module docstring). Wall times (s) per study are in
    ``reproduce_summary.json``.
    """
    from octoarm.experiments.reaching import compile_reaching_probe, reaching_is_current
    from octoarm.io.netcdf import read_dataset
    from octoarm.report.html import write_report

    if studies is None:
        studies = QUICK_STUDIES if quick else STUDY_NAMES
    studies = tuple(studies)
    unknown = [s for s in studies if s not in STUDY_NAMES]
    if unknown:
        raise ValueError(f"unknown studies {unknown}; known: {list(STUDY_NAMES)}")
    if workers not in (1, 2):
        raise ValueError(f"workers must be 1 or 2, got {workers!r}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    outputs: dict[str, StudyOutput] = {}
    wall: dict[str, float] = {}
    number = {name: i for i, name in enumerate(studies, 1)}
    total = len(studies)

    def done(name, res, seconds, where=""):
        outputs[name], wall[name] = res, seconds
        state = "reused" if res.reused else "computed"
        print(f"[{number[name]}/{total}] {name}: {state}{where} in {seconds:.1f} s -> "
              f"{res.dataset_path.name}", flush=True)

    second = [s for s in studies if workers == 2 and s in SECOND_PROCESS]
    pool = second_process_pool() if second else None
    futures = {}

    def submit(name, reaching_path):
        print(f"[{number[name]}/{total}] {name} ... (second process)", flush=True)
        futures[name] = pool.submit(_run_timed, name, out, quick, force, False, reaching_path)

    try:
        reaching_ds = None
        warm_up = None
        reaching_to_compute = "reaching" in studies and (
            force or not reaching_is_current(out, quick=quick))
        if pool is not None and reaching_to_compute:
            warm_up = pool.submit(compile_reaching_probe, quick=quick)  # for the first to load
        for name in second:  # those needing the reach wait for it
            if name not in NEEDS_REACHING or "reaching" not in studies:
                submit(name, None)
        for name in studies:
            if name in second:
                continue
            print(f"[{number[name]}/{total}] {name} ...", flush=True)
            res, seconds = _run_timed(name, out, quick, force, progress, reaching_ds)
            done(name, res, seconds)
            if name == "reaching":
                reaching_ds = read_dataset(res.dataset_path)
                for other in second:
                    if other not in futures:
                        submit(other, res.dataset_path)
        for name in second:
            res, seconds = futures[name].result()
            done(name, res, seconds, " (second process)")
        if warm_up is not None:
            warm_up.result()  # its errors too
    finally:
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)
    outputs = {name: outputs[name] for name in studies}
    report = write_report(out / "report.html", outputs, quick=quick, wall_s=wall)
    payload = {
        "quick": bool(quick),
        "wall_s": wall,
        "studies": {n: {"dataset": str(o.dataset_path.name), "reused": o.reused,
                        "figures": {k: str(Path(p).name) for k, p in o.figures.items()},
                        "comparisons": [c.to_dict() for c in o.comparisons]}
                    for n, o in outputs.items()},
        "report": report.name,
    }
    write_text_atomic(out / "reproduce_summary.json", json.dumps(finite_json(payload), indent=2))
    print(f"wrote {report}")
    return outputs
