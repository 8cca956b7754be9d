"""``octoarm reproduce``: every study of the paper, then one self-contained HTML report.

The studies of the registry (:data:`octoarm.experiments.registry.STUDIES`)
run in order, each through :func:`~octoarm.experiments.common.run_study`
into the same folder; ``quick`` runs the coarse versions (each
configuration's ``[profile.quick]``) of the studies marked ``in_quick`` (the
paper's four; the probe-interval study is our measurement of the paper's
unstated interval, not one of its experiments). With ``workers=2`` (the
default) the studies marked ``second_process`` run in a second Python process
beside the others: one process keeps the 2 cores only about 1.3-1.5 busy
(tracing, single-threaded compilation and figure drawing leave one idle).
While the first process simulates the reach, the second compiles the reach's
probe kernel (:func:`~octoarm.experiments.reaching.compile_reaching_probe`);
with the persistent compilation cache on (the command line's default) the
first then loads it instead of compiling it; next it compiles the exact
small-force limit that the robustness and probe-interval studies take after the
reach (:func:`~octoarm.experiments.robustness.compile_end_state_limit`). A
study that reads the reaching dataset starts once the reaching study has
written it; the second process then also draws the reaching study's figures
(a run of the study that reuses the file just written), while the first goes on
to the next study. The second process is handed one job at a time, and the first,
out of studies of its own, runs the last job still waiting itself (:class:`_Handover`).
The results are the same in either process. A current
result is read back, not recomputed, so an interrupted run resumes with the
first study missing; ``recompute`` recomputes all of them.

Then :func:`octoarm.report.html.write_report` writes ``report.html``, and
``reproduce_summary.json`` keeps every comparison row and the run times.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import threading
import time
from concurrent.futures import CancelledError, Future
from pathlib import Path

from octoarm.experiments.common import (
    ConfigLike,
    StudyOutput,
    finite_json,
    is_current,
    run_study,
    study_config,
)
from octoarm.experiments.registry import STUDIES, get_study
from octoarm.io.atomic import write_text_atomic
from octoarm.io.errors import cleanup_on_forced_exit
from octoarm.io.results import check_output_folder, remove_stale_temporaries

log = logging.getLogger(__name__)


#: Seconds between the second process's checks that the first is still alive.
PARENT_POLL_S = 0.5


def _exit_when_orphaned(parent_pid: int) -> None:
    """Exit this process at once when ``parent_pid`` is gone (killed, e.g. by SIGKILL)."""
    while True:
        time.sleep(PARENT_POLL_S)
        if os.getppid() != parent_pid:
            os._exit(1)  # its temporary files are removed by the next run


def _worker_setup(cache_dir: str | None, parent_pid: int | None = None) -> None:
    """The second process: the first's JAX settings (float64, CPU devices, compile cache).

    A daemon thread watches the first process, so the second never outlives it. Ctrl-C
    (SIGINT, sent to the whole process group) is left to the first, which stops this one.
    """
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if hasattr(signal, "pthread_sigmask"):  # blocked by second_process_pool while it started
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    if parent_pid is not None:
        threading.Thread(target=_exit_when_orphaned, args=(parent_pid,), daemon=True,
                         name="octoarm-parent-watch").start()
    import atexit

    from octoarm.runtime import configure_process

    configure_process(cache_dir)
    # The pool's shutdown waited 1.8 s for this process to tear down its JAX runtime at exit.
    # Its results and files are complete by then (multiprocessing has flushed its queues
    # before the interpreter exits), so it leaves at once, before JAX's exit handlers run
    # (they were registered before this one, so they would run after it).
    atexit.register(os._exit, 0)


def second_process_pool():
    """A one-process pool for studies run beside this process, with this process's JAX settings.

    Spawned, not forked: this process already runs XLA's threads. Its process
    starts here with SIGINT blocked (the mask is inherited), so a Ctrl-C sent
    to the whole process group while it is still starting up cannot end it
    with a traceback; its initializer then ignores SIGINT for good, and this
    process stops it (:func:`stop_pool`). A SIGINT to this process meanwhile
    waits, blocked, until the start returns.
    """
    import multiprocessing
    import signal
    from concurrent.futures import ProcessPoolExecutor

    import jax

    pool = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"),
                               initializer=_worker_setup,
                               initargs=(jax.config.jax_compilation_cache_dir, os.getpid()))
    if not hasattr(signal, "pthread_sigmask"):
        return pool
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        pool.submit(os.getpid)  # spawns the process now, from this thread
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)
    return pool


class _Handover:
    """Jobs for the second process, handed to its pool one at a time.

    The pool itself would take two jobs ahead of the one running, out of reach. A job not
    handed over yet can be taken back instead (:meth:`take_back`, the last queued first): the
    first process runs it itself once it has run out of studies of its own.
    """

    def __init__(self, pool):
        self.pool = pool
        self._lock = threading.Lock()
        self._waiting: list = []  # [future, fn, args, movable], the next first
        self._busy = False

    def submit(self, fn, *args, movable: bool = False) -> Future:
        """``fn(*args)`` in the second process after the jobs before it; its future.
        ``movable``: the first process may take it back."""
        job = Future()
        with self._lock:
            self._waiting.append((job, fn, args, movable))
        self._hand_over()
        return job

    def _hand_over(self) -> None:
        while True:
            with self._lock:
                if self._busy or not self._waiting:
                    return
                job, fn, args, _ = self._waiting.pop(0)
                self._busy = True
            if job.set_running_or_notify_cancel():
                break
            with self._lock:  # cancelled by its owner while it waited: the next one
                self._busy = False
        try:
            running = self.pool.submit(fn, *args)
        except BaseException as error:  # the pool has stopped
            with self._lock:
                self._busy = False
            job.set_exception(error)
            return
        running.add_done_callback(lambda done: self._finished(job, done))

    def _finished(self, job: Future, done: Future) -> None:
        with self._lock:
            self._busy = False
        if done.cancelled():
            job.set_exception(CancelledError())
        elif done.exception() is not None:
            job.set_exception(done.exception())
        else:
            job.set_result(done.result())
        self._hand_over()

    def take_back(self):
        """The last movable job not handed over yet, ``(future, fn, args)``, for this process to
        run and settle; None when there is none."""
        with self._lock:
            for i in range(len(self._waiting) - 1, -1, -1):
                if self._waiting[i][3]:
                    job, fn, args, _ = self._waiting.pop(i)
                    break
            else:
                return None
        job.set_running_or_notify_cancel()
        return job, fn, args

    def cancel(self) -> None:
        """Cancel every job not handed over yet (the pool is stopping)."""
        with self._lock:
            waiting, self._waiting = self._waiting, []
        for job, _, _, _ in waiting:
            job.cancel()


def stop_pool(pool) -> None:
    """Stop a pool at once: its processes terminated (SIGTERM), pending work cancelled."""
    processes = list((getattr(pool, "_processes", None) or {}).values())
    for process in processes:
        if process.is_alive():
            process.terminate()
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        process.join(timeout=5.0)
        if process.is_alive():
            process.kill()


def _run_timed(name: str, out: Path, config, quick: bool, recompute: bool, progress: bool,
               reaching, ensemble=None, figures: bool = True):
    """Run study ``name`` (in either process); return (output, wall time s).

    ``ensemble``: :func:`~octoarm.experiments.ensemble.run_ensemble`'s keywords (members,
    relative, seed); with more than one member each member reads its own reach, not ``reaching``.
    ``figures=False``: its figures not drawn (a later run that reuses its file draws them).
    """
    start = time.perf_counter()
    if ensemble and ensemble.get("members", 1) > 1:
        from octoarm.experiments.ensemble import run_ensemble

        res = run_ensemble(get_study(name), out, **ensemble, config=config, quick=quick,
                           recompute=recompute, progress=progress, figures=True)
    else:
        res = run_study(get_study(name), out, config=config, quick=quick, recompute=recompute,
                        progress=progress, reaching_dataset=reaching, figures=figures)
    return res, time.perf_counter() - start


def _warm_up(config, quick: bool) -> None:
    from octoarm.experiments.reaching import compile_reaching_probe

    compile_reaching_probe(study_config(get_study("reaching"), config, quick=quick))


def _uses_end_state_limit(studies, config, quick: bool) -> bool:
    """Whether the robustness or probe-interval study of this run takes the exact small-force
    limit of one state (:func:`~octoarm.experiments.robustness.compile_end_state_limit`)."""
    from octoarm.experiments.robustness import linear_intervals

    if "probe_interval" in studies:
        return True
    return "robustness" in studies and bool(linear_intervals(
        study_config(get_study("robustness"), config, quick=quick).study.robustness).any())


def _warm_up_limit(config, quick: bool) -> None:
    from octoarm.experiments.robustness import compile_end_state_limit

    compile_end_state_limit(study_config(get_study("robustness"), config, quick=quick))


def _identify(out: Path, *, quick: bool, recompute: bool, progress: bool, workers: int):
    """The identification study into ``out`` (its packaged grid) on a local Dask cluster of
    ``workers`` processes (1: in this process); its :class:`~octoarm.experiments.identify.IdentifyResult`."""
    import jax

    from octoarm.experiments.identify import run_identify

    clients: list = []

    def executor():
        if workers == 1:
            return None
        from octoarm.sweeps.cluster import local_client

        clients.append(local_client(workers, compile_cache=jax.config.jax_compilation_cache_dir))
        return clients[0].get_executor()

    try:
        return run_identify(out, quick=quick, executor=executor, recompute=recompute,
                            progress=progress)
    finally:
        if clients:
            from octoarm.sweeps.cluster import close

            close(clients[0])


def reproduce(out_dir, *, quick: bool = False, recompute: bool = False, progress: bool = True,
              studies: tuple[str, ...] | None = None, workers: int = 2,
              config: ConfigLike = None,
              ensemble: dict | None = None, identify: bool = False) -> dict[str, StudyOutput]:
    """Run (or reuse) every study into ``out_dir`` and write ``report.html``; return the outputs.

    ``studies``: names among the registry's (the report covers those run);
    default all of them, or those ``in_quick`` with ``quick``. ``workers``:
    1 runs every study in this process, one after the other; 2 runs the
    ``second_process`` studies in a second process (module docstring).
    ``config``: a configuration merged over every study's packaged one
    (e.g. an arm of fewer segments). ``ensemble``: ``{"members": N, "relative":
    level, "seed": S, "parameters": level}`` (``parameters`` optional) runs every study as an ensemble
    (:func:`~octoarm.experiments.ensemble.run_ensemble`; default one
    unperturbed run). ``identify``: then also the identification study
    (:mod:`octoarm.experiments.identify`; its packaged grid, with ``quick`` the small one;
    ``config`` and ``ensemble`` do not apply to it) on ``workers`` processes, with its section
    in the report. Wall times (s) per study are in ``reproduce_summary.json``.
    """
    from octoarm.experiments.ensemble import check_ensemble
    from octoarm.report.html import write_report

    ensemble = dict(ensemble or {})
    check_ensemble(ensemble.get("members", 1), ensemble.get("relative", 0.0),
                   ensemble.get("parameters", 0.0))
    members = ensemble.get("members", 1)

    if studies is None:
        studies = tuple(s.name for s in STUDIES if s.in_quick or not quick)
    order = [s.name for s in STUDIES]
    studies = tuple(sorted({get_study(n).name for n in studies}, key=order.index))
    if workers not in (1, 2):
        raise ValueError(f"workers must be 1 or 2, got {workers!r}")
    out = check_output_folder(out_dir)  # before a minute is computed
    outputs: dict[str, StudyOutput] = {}
    wall: dict[str, float] = {}
    number = {name: i for i, name in enumerate(studies, 1)}
    total = len(studies)

    def done(name, res, seconds, where=""):
        outputs[name], wall[name] = res, seconds
        state = "reused" if res.reused else "computed"
        log.info("[%d/%d] %s: %s%s in %.1f s -> %s", number[name], total, name, state, where,
                 seconds, res.dataset_path.name)

    second = [s for s in studies if workers == 2 and get_study(s).second_process]
    pool = second_process_pool() if second else None
    handover = _Handover(pool) if pool is not None else None
    futures = {}
    here = set()  # the second process's studies this process took back
    stop_lock = threading.Lock()

    def submit(name, reaching_path):
        log.info("[%d/%d] %s ... (second process)", number[name], total, name)
        futures[name] = handover.submit(_run_timed, name, out, config, quick, recompute, False,
                                        reaching_path, ensemble, movable=True)

    def stop() -> str:
        """Stop the second process now and remove its unfinished writes; what finished.

        Safe twice and from another thread (the interrupt watchdog's, when this
        process cannot stop by itself in time).
        """
        nonlocal pool
        with stop_lock:
            if pool is not None:
                handover.cancel()
                stop_pool(pool)
                pool = None
                remove_stale_temporaries(out)
        return (f"finished studies: {', '.join(outputs) or 'none'} (kept in {out}, reused by a "
                "rerun)")

    with cleanup_on_forced_exit(stop):
        try:
            warm_up = warm_up_limit = reaching_figures = None
            reaching_study = get_study("reaching")
            if pool is not None and members == 1 and "reaching" in studies and (
                    recompute or not is_current(
                    out / reaching_study.file_name,
                    reaching_study.identity(study_config(reaching_study, config, quick=quick),
                                            None))):
                warm_up = handover.submit(_warm_up, config, quick)  # for the first to load
                if _uses_end_state_limit(studies, config, quick):
                    # and the limit that the studies after the reach take, before they start
                    warm_up_limit = handover.submit(_warm_up_limit, config, quick)
            for name in second:  # those needing the reach wait for it
                if not get_study(name).needs_reaching or "reaching" not in studies:
                    submit(name, None)
            for name in studies:
                if name in second:
                    continue
                log.info("[%d/%d] %s ...", number[name], total, name)
                reaching = outputs["reaching"].dataset_path if "reaching" in outputs else None
                # the second process draws the reaching figures while this one goes on
                later = name == "reaching" and pool is not None and members == 1
                res, seconds = _run_timed(name, out, config, quick, recompute, progress, reaching,
                                          ensemble, figures=not later)
                done(name, res, seconds)
                if name == "reaching":
                    if later:  # its file is current now: the run reuses it and draws
                        reaching_figures = handover.submit(_run_timed, name, out, config, quick,
                                                           False, False, None, movable=True)
                    for other in second:
                        if other not in futures:
                            submit(other, res.dataset_path)
            # out of studies of its own, this process takes back what the second has not
            # started, the last queued first (the results are the same in either process)
            while handover is not None and (job := handover.take_back()) is not None:
                future, fn, args = job
                name = args[0]
                what = "reaching figures" if future is reaching_figures else name
                log.info("%s ... (in this process: the second is busy)", what)
                here.add(what)
                try:
                    future.set_result(fn(*args))
                except BaseException as error:
                    future.set_exception(error)
                    raise
            for name in second:
                res, seconds = futures[name].result()
                done(name, res, seconds, "" if name in here else " (second process)")
            if reaching_figures is not None:
                drawn, seconds = reaching_figures.result()
                outputs["reaching"] = dataclasses.replace(outputs["reaching"],
                                                          figures=drawn.figures)
                wall["reaching"] += seconds
                log.info("reaching: figures drawn%s in %.1f s",
                         "" if "reaching figures" in here else " (second process)", seconds)
            for job in (warm_up, warm_up_limit):
                if job is not None:
                    job.result()  # its errors too
        except KeyboardInterrupt as error:  # one line, naming what finished
            raise type(error)(stop()) from None
        except BaseException:  # failed: the second process stops now too
            log.info("stopped; %s", stop())
            raise
        finally:
            with stop_lock:
                if pool is not None:
                    pool.shutdown(wait=True, cancel_futures=True)
    outputs = {name: outputs[name] for name in studies}
    ident = None
    if identify:
        log.info("identify ...")
        start = time.perf_counter()
        ident = _identify(out, quick=quick, recompute=recompute, progress=progress,
                          workers=workers)
        wall["identify"] = time.perf_counter() - start
        log.info("identify: %d points in %.1f s -> %s", ident.sweep["points"], wall["identify"],
                 ident.dataset_path.name)
    report = write_report(out / "report.html", outputs, quick=quick, wall_s=wall,
                          identify=None if ident is None else ident.summary,
                          identify_figure=None if ident is None else
                          ident.figures.get("identify"))
    payload = {
        "quick": bool(quick),
        **({"ensemble": ensemble} if members > 1 else {}),
        "wall_s": wall,
        "studies": {n: {"dataset": str(o.dataset_path.name), "reused": o.reused,
                        "figures": {k: str(Path(p).name) for k, p in o.figures.items()},
                        "comparisons": [c.to_dict() for c in o.comparisons]}
                    for n, o in outputs.items()},
        "report": report.name,
        **({"identify": {"dataset": ident.dataset_path.name,
                         "comparisons": [c.to_dict() for c in ident.comparisons]}}
           if ident is not None else {}),
    }
    write_text_atomic(out / "reproduce_summary.json", json.dumps(finite_json(payload), indent=2))
    log.info("wrote %s", report)
    return outputs
