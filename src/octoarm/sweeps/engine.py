"""The sweep driver: every point on a ``concurrent.futures.Executor``, nothing lost or repeated.

Each point runs in :func:`run_point` (on a worker, or in process with
:class:`SerialExecutor`) into its own folder ``DIR/points/<key>/`` (the key
hashes what it runs and its resolved configuration, :func:`~octoarm.sweeps.spec.point_key`):
a study point through :func:`~octoarm.experiments.common.run_study`, a
``simulate`` point through :func:`~octoarm.experiments.common.reuse_or_compute`;
both write atomically and reuse a result computed from the same
configuration by the same code. The point then writes ``outcome.json``
(atomically): its status, the result file, the code version and, for a
failure, the error message. :func:`run_sweep` submits only the points
without a current outcome, so an interrupted or partly failed sweep resumes
with what is missing; a failing point is recorded and the sweep goes on.
"""

from __future__ import annotations

import collections
import concurrent.futures
import dataclasses
import json
import os
import time
import traceback
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from octoarm.io.atomic import write_text_atomic
from octoarm.sweeps.spec import (
    COMPUTED,
    FAILED,
    OUTCOME_FILE,
    REUSED,
    SIMULATE,
    Point,
    Sweep,
    point_folder,
)

#: The result file of a ``simulate`` point.
SIMULATE_FILE = "simulate.nc"


class SerialExecutor(concurrent.futures.Executor):
    """Runs each submitted call at once, in this process (for tests and debugging)."""

    def submit(self, fn, /, *args, **kwargs) -> concurrent.futures.Future:
        """Run ``fn(*args, **kwargs)`` now; return a Future holding its result or its exception."""
        future: concurrent.futures.Future = concurrent.futures.Future()
        try:
            future.set_result(fn(*args, **kwargs))
        except BaseException as err:  # noqa: BLE001 - handed to the caller through the future
            future.set_exception(err)
        return future


@dataclasses.dataclass(frozen=True)
class PointTask:
    """What a worker needs to run one point (small and picklable).

    ``config``: the point's resolved configuration (``Config.to_dict()``);
    ``folder``: its result folder (on a file system the worker sees).
    """

    index: int
    run: str
    config: dict[str, Any]
    folder: str
    recompute: bool = False


@dataclasses.dataclass(frozen=True)
class PointOutcome:
    """What became of one point: ``status`` (computed, reused, failed), its result file, its error."""

    index: int
    status: str
    result: str | None = None
    error: str | None = None
    seconds: float = 0.0
    code_version: str = ""

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _simulate_point(cfg, folder: Path, recompute: bool) -> tuple[Path, bool]:
    """One simulation (what ``octoarm simulate`` runs) into ``folder/simulate.nc``, or reused."""
    from octoarm.experiments.common import reuse_or_compute
    from octoarm.io.config import build_control, build_run
    from octoarm.io.trajectory import activation_front, trajectory_to_dataset
    from octoarm.sim.simulate import simulate

    config = cfg.to_dict()

    def compute():
        params, state0, schedule, times = build_run(cfg)
        traj = simulate(params, state0, schedule, times, control=build_control(cfg, params),
                        progress=False)
        return trajectory_to_dataset(traj, params, config,
                                     front_arc_position=activation_front(schedule, times))

    path = folder / SIMULATE_FILE
    _, reused = reuse_or_compute(path, config, compute, recompute=recompute)
    return path, reused


def run_point(task: PointTask) -> PointOutcome:
    """Run (or reuse) one point into its folder and record its outcome there.

    Any ``Exception`` of the point (a bad combination, an unstable run) is
    recorded as a failure with its message, not raised; only a process set
    up without 64-bit floats (:class:`~octoarm.runtime.Float64Required`)
    raises, since every point would fail alike.
    """
    from octoarm.experiments.common import code_version
    from octoarm.io.config import parse_config
    from octoarm.runtime import Float64Required

    start = time.perf_counter()
    folder = Path(task.folder)
    folder.mkdir(parents=True, exist_ok=True)
    try:
        cfg = parse_config(task.config)
        if task.run == SIMULATE:
            path, reused = _simulate_point(cfg, folder, task.recompute)
        else:
            from octoarm.experiments.common import run_study
            from octoarm.experiments.registry import get_study

            out = run_study(get_study(task.run), folder, config=cfg, recompute=task.recompute,
                            progress=False, figures=False)
            path, reused = out.dataset_path, out.reused
        outcome = PointOutcome(task.index, REUSED if reused else COMPUTED, path.name,
                               seconds=time.perf_counter() - start, code_version=code_version())
    except Float64Required:
        raise
    except Exception as err:  # noqa: BLE001 - a failing point is recorded, the sweep goes on
        message = " ".join(f"{type(err).__name__}: {err}".split())
        outcome = PointOutcome(task.index, FAILED, error=message,
                               seconds=time.perf_counter() - start, code_version=code_version())
        write_text_atomic(folder / "traceback.txt", traceback.format_exc())
    record = {**outcome.to_dict(), "run": task.run, "config": task.config}
    write_text_atomic(folder / OUTCOME_FILE, json.dumps(record, indent=2))
    return outcome


def read_outcome(out: Path, point: Point) -> dict[str, Any] | None:
    """The point's recorded outcome if it was written for this configuration, else None."""
    path = point_folder(out, point) / OUTCOME_FILE
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if record.get("run") != point.run or record.get("config") != point.config.to_dict():
        return None
    return record


def is_done(out: Path, point: Point, code: str, *, retry_failed: bool = False) -> bool:
    """Whether the point needs no work: a current outcome by this code (and its result file)."""
    record = read_outcome(out, point)
    if record is None or record.get("code_version") != code:
        return False
    if record["status"] == FAILED:
        return not retry_failed
    return (point_folder(out, point) / str(record.get("result"))).is_file()


def pending_points(sweep: Sweep, out: str | os.PathLike[str], *, recompute: bool = False,
                   retry_failed: bool = False) -> list[Point]:
    """The points of ``sweep`` that still need running into ``out``."""
    from octoarm.experiments.common import code_version

    if recompute:
        return list(sweep.points)
    code = code_version()
    return [p for p in sweep.points if not is_done(Path(out), p, code, retry_failed=retry_failed)]


@dataclasses.dataclass(frozen=True)
class SweepResult:
    """What a sweep did: one outcome per point (in order), the combined file, the summary.

    ``submitted``: how many points were sent to the executor (0 on a rerun
    of a finished sweep).
    """

    outcomes: tuple[PointOutcome, ...]
    submitted: int
    dataset_path: Path | None
    summary: dict[str, Any]
    figures: tuple[Path, ...] = ()

    @property
    def failed(self) -> tuple[PointOutcome, ...]:
        return tuple(o for o in self.outcomes if o.status == FAILED)


def _recorded(out: Path, point: Point) -> PointOutcome:
    """The outcome of a point not run this time: its recorded failure, or its result reused."""
    record = read_outcome(out, point) or {}
    status = FAILED if record.get("status", FAILED) == FAILED else REUSED
    return PointOutcome(point.index, status, record.get("result"),
                        record.get("error") if status == FAILED else None, 0.0,
                        record.get("code_version", ""))


def _progress(futures: Iterable, total: int, show: bool):
    done = concurrent.futures.as_completed(list(futures))
    if not show:
        return done
    from tqdm.auto import tqdm

    return tqdm(done, total=total, desc="sweep points", unit="point")


def execute(sweep: Sweep, out: str | os.PathLike[str],
            executor: concurrent.futures.Executor | None = None, *, points: list[Point] | None = None,
            recompute: bool = False, progress: bool = True) -> dict[int, PointOutcome]:
    """Run ``points`` (default: every point) of ``sweep`` on ``executor``; index -> outcome.

    A point whose future raises (a worker lost more often than the
    scheduler retries, ``KilledWorker``) is recorded as failed with that
    message; only :class:`~octoarm.runtime.Float64Required` propagates.
    """
    from octoarm.runtime import Float64Required

    out = Path(out)
    executor = executor if executor is not None else SerialExecutor()
    points = list(sweep.points) if points is None else points
    futures = {}
    for p in points:
        task = PointTask(p.index, p.run, p.config.to_dict(), str(point_folder(out, p)), recompute)
        futures[executor.submit(run_point, task)] = p
    outcomes: dict[int, PointOutcome] = {}
    for future in _progress(futures, len(futures), progress):
        p = futures[future]
        try:
            outcomes[p.index] = future.result()
        except Float64Required:
            raise
        except Exception as err:  # noqa: BLE001 - the point is lost, the sweep goes on
            message = " ".join(f"{type(err).__name__}: {err}".split())
            outcomes[p.index] = PointOutcome(p.index, FAILED, error=message)
    return outcomes


def summarise(outcomes: Iterable[PointOutcome], submitted: int) -> dict[str, Any]:
    """Counts by status and the failures grouped by message (message -> point indices)."""
    outcomes = list(outcomes)
    counts = collections.Counter(o.status for o in outcomes)
    why: dict[str, list[int]] = collections.defaultdict(list)
    for o in outcomes:
        if o.status == FAILED:
            why[o.error or "unknown error"].append(o.index)
    return {
        "points": len(outcomes),
        "submitted": submitted,
        "computed": counts.get(COMPUTED, 0),
        "reused": counts.get(REUSED, 0),
        "failed": counts.get(FAILED, 0),
        "failures": dict(why),
        "compute_seconds": sum(o.seconds for o in outcomes if o.status == COMPUTED),
    }


def run_sweep(
    sweep: Sweep,
    out: str | os.PathLike[str],
    executor: concurrent.futures.Executor | Callable[[], concurrent.futures.Executor] | None = None,
    *,
    recompute: bool = False,
    retry_failed: bool = False,
    progress: bool = True,
    figures: bool = True,
    zarr: bool = False,
) -> SweepResult:
    """Run ``sweep`` into ``out``: the missing points, then ``sweep.nc``, the summary and figures.

    ``executor``: a ``concurrent.futures.Executor`` (e.g. a Dask client's
    ``get_executor()``), or a callable making one, called only when some
    point needs running; None runs in this process (:class:`SerialExecutor`).
    ``recompute``: rerun every point (each still reuses nothing).
    ``retry_failed``: rerun the points recorded as failed by this code (by
    default a failure is kept: the same configuration fails alike).
    ``zarr``: also write ``sweep.zarr``. Returns a :class:`SweepResult`; the
    summary (``sweep_summary.json``) says how many points failed and why.
    """
    from octoarm.sweeps.combine import combine, summary_figures, write_combined

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    todo = pending_points(sweep, out, recompute=recompute, retry_failed=retry_failed)
    outcomes: dict[int, PointOutcome] = {}
    if todo:
        if callable(executor) and not isinstance(executor, concurrent.futures.Executor):
            executor = executor()
        outcomes = execute(sweep, out, executor, points=todo, recompute=recompute,
                           progress=progress)
    every = tuple(outcomes.get(p.index) or _recorded(out, p) for p in sweep.points)
    summary = summarise(every, len(todo))
    ds = combine(sweep, out)
    path = write_combined(ds, out, zarr=zarr)
    figs = tuple(summary_figures(sweep, ds, out)) if figures and summary["failed"] < len(every) else ()
    summary = {**summary, "dataset": str(path), "figures": [str(f) for f in figs]}
    write_text_atomic(out / "sweep_summary.json", json.dumps(summary, indent=2))
    return SweepResult(every, len(todo), path, summary, figs)


__all__ = ["COMPUTED", "FAILED", "PointOutcome", "PointTask", "REUSED", "SerialExecutor",
           "SweepResult", "execute", "pending_points", "point_folder", "run_point", "run_sweep",
           "summarise"]
