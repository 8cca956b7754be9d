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

import numpy as np

from octoarm.io.atomic import write_text_atomic
from octoarm.sweeps.spec import (
    COMPUTED,
    FAILED,
    OUTCOME_FILE,
    REUSED,
    SIMULATE,
    VERDICTS,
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
    ``quantities``: the result variables the sweep keeps, returned with the
    outcome (:attr:`PointOutcome.data`) so that combining the sweep need not
    read the file back (``()``: every numeric variable; None: return none).
    """

    index: int
    run: str
    config: dict[str, Any]
    folder: str
    recompute: bool = False
    quantities: tuple[str, ...] | None = None


@dataclasses.dataclass(frozen=True)
class PointOutcome:
    """What became of one point: ``status`` (computed, reused, failed), its result file, its error.

    ``data``: the kept variables of the point's result as its file reads
    (:func:`~octoarm.sweeps.combine.point_data`), when the task asked for
    them (:attr:`PointTask.quantities`) and the point did not fail; not part
    of the recorded outcome.
    """

    index: int
    status: str
    result: str | None = None
    error: str | None = None
    seconds: float = 0.0
    code_version: str = ""
    data: Any = dataclasses.field(default=None, repr=False, compare=False)

    def to_dict(self) -> dict[str, Any]:
        """The recorded outcome (``outcome.json``): every field but ``data``."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "data"}


def _simulate_point(cfg, folder: Path, recompute: bool):
    """One simulation (what ``octoarm simulate`` runs) into ``folder/simulate.nc``, or reused.

    Returns ``(path, reused, dataset)``, the dataset as the file reads."""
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
    ds, reused = reuse_or_compute(path, config, compute, recompute=recompute)
    return path, reused, ds


def _data(task: PointTask, ds) -> Any:
    """What the outcome of ``task`` carries of its result ``ds`` (None: nothing asked)."""
    if task.quantities is None or ds is None:
        return None
    from octoarm.sweeps.combine import point_data

    return point_data(ds, task.quantities)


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
            path, reused, ds = _simulate_point(cfg, folder, task.recompute)
        elif task.run == VERDICTS:
            from octoarm.experiments.verdicts import run_verdicts

            path, reused, ds = run_verdicts(cfg, folder, recompute=task.recompute)
        else:
            from octoarm.experiments.common import run_study
            from octoarm.experiments.registry import get_study

            out = run_study(get_study(task.run), folder, config=cfg, recompute=task.recompute,
                            progress=False, figures=False)
            path, reused, ds = out.dataset_path, out.reused, out.dataset
        outcome = PointOutcome(task.index, REUSED if reused else COMPUTED, path.name,
                               seconds=time.perf_counter() - start, code_version=code_version(),
                               data=_data(task, ds))
    except Float64Required:
        raise
    except Exception as err:  # noqa: BLE001 - a failing point is recorded, the sweep goes on
        outcome = _failure(task, err, time.perf_counter() - start)
    return _record(task, outcome)


def _failure(task: PointTask, err: BaseException, seconds: float) -> PointOutcome:
    """The failed outcome of ``task`` (its message), its traceback written beside it."""
    from octoarm.experiments.common import code_version

    message = " ".join(f"{type(err).__name__}: {err}".split())
    text = "".join(traceback.format_exception(type(err), err, err.__traceback__))
    write_text_atomic(Path(task.folder) / "traceback.txt", text)
    return PointOutcome(task.index, FAILED, error=message, seconds=seconds,
                        code_version=code_version())


def _record(task: PointTask, outcome: PointOutcome) -> PointOutcome:
    """Write the point's ``outcome.json`` (atomically) and return the outcome."""
    record = {**outcome.to_dict(), "run": task.run, "config": task.config}
    write_text_atomic(Path(task.folder) / OUTCOME_FILE, json.dumps(record, indent=2))
    return outcome


# --------------------------------------------------------------------------- batches

#: What a point may run for it to share a batch with others (:func:`run_batch`).
BATCHABLE = (SIMULATE, "reaching")


def _numbers_masked(value: Any) -> Any:
    """``value`` (a configuration mapping) with every float replaced by None."""
    if isinstance(value, dict):
        return {k: _numbers_masked(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_numbers_masked(v) for v in value]
    return None if isinstance(value, float) else value


def batch_key(point: Point) -> str | None:
    """Points with equal keys may share a batch; None: the point runs alone.

    The key is what the point runs and its configuration with every float
    masked (integers, such as the arm's segment count or the probe steps,
    and every choice kept), the number of its output (or probe) times, and
    its ``[probe]`` table whole (one batch shares its probe settings). Two
    points with one key differ only in floating-point numbers, which become
    array leaves of one structure; :func:`run_batch` checks that structure
    again and runs the points alone when it differs.
    """
    if point.run not in BATCHABLE:
        return None
    try:
        if point.run == SIMULATE:
            from octoarm.io.config import output_times

            config = {k: v for k, v in point.config.to_dict().items() if k != "study"}
            n_times = len(output_times(point.config.simulation))
        else:
            from octoarm.experiments.reaching import probe_times

            config = point.config.to_dict(study=point.run)
            n_times = len(probe_times(point.config))
    except Exception:  # noqa: BLE001 - a point that cannot even say its times runs (and fails) alone
        return None
    masked = {**_numbers_masked(config), "probe": config.get("probe")}
    return json.dumps({"run": point.run, "config": masked, "n_times": n_times}, sort_keys=True)


def batches(points: list[Point], batch_size: int) -> list[list[Point]]:
    """``points`` in batches of at most ``batch_size`` that may share a batch (:func:`batch_key`).

    Points of one key are split into the fewest batches of at most
    ``batch_size``, of near-equal sizes; unbatchable points are batches of
    one. In the order of each batch's first point.
    """
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    groups: dict[Any, list[Point]] = {}
    for p in points:
        key = batch_key(p)
        groups.setdefault(("alone", p.index) if key is None else key, []).append(p)
    out = []
    for group in groups.values():
        n = -(-len(group) // batch_size)
        size, extra = divmod(len(group), n)
        start = 0
        for i in range(n):
            stop = start + size + (i < extra)
            out.append(group[start:stop])
            start = stop
    return sorted(out, key=lambda b: b[0].index)


def _result_path(task: PointTask) -> Path:
    return Path(task.folder) / (SIMULATE_FILE if task.run == SIMULATE else f"{task.run}.nc")


def _is_current(task: PointTask, cfg) -> bool:
    """Whether the point's result is already there, from this configuration and code."""
    from octoarm.experiments.common import is_current

    identity = cfg.to_dict() if task.run == SIMULATE else cfg.to_dict(study=task.run)
    return is_current(_result_path(task), identity)


def _simulate_datasets(cfgs: list, *, progress: bool) -> list:
    """The ``simulate`` result of each configuration, as one batch (exceptions in place)."""
    from octoarm.io.config import build_control, build_run
    from octoarm.io.trajectory import activation_front, trajectory_to_dataset
    from octoarm.runtime import Float64Required
    from octoarm.sim.simulate import simulate_batch

    results: list = [None] * len(cfgs)
    runs = {}
    for i, cfg in enumerate(cfgs):
        try:
            params, state0, schedule, times = build_run(cfg)
            runs[i] = (params, state0, schedule, times, build_control(cfg, params))
        except Float64Required:
            raise
        except Exception as err:  # noqa: BLE001 - this point fails, the others go on
            results[i] = err
    if runs:
        order = list(runs)
        trajs = simulate_batch([runs[i][0] for i in order], [runs[i][1] for i in order],
                               [runs[i][2] for i in order], np.stack([runs[i][3] for i in order]),
                               controls=[runs[i][4] for i in order], progress=progress,
                               return_failures=True)
        for i, traj in zip(order, trajs):
            params, _, schedule, times, _ = runs[i]
            results[i] = traj if isinstance(traj, Exception) else trajectory_to_dataset(
                traj, params, cfgs[i].to_dict(),
                front_arc_position=activation_front(schedule, times))
    return results


def run_batch(tasks: tuple[PointTask, ...]) -> list[PointOutcome]:
    """Run (or reuse) points that differ only in numbers as one batch.

    Each point is still written into its own folder, atomically, exactly
    as :func:`run_point` writes it (its result, then ``outcome.json``), so
    resuming and reusing work alike; a point whose result is current is
    reused, a point that fails is recorded and the others go on. Points
    that turn out not to share one structure (:func:`batch_key` is a
    screen) run one by one. Each computed point's ``seconds`` is its share
    of the batch's time.
    """
    from octoarm.experiments.common import code_version
    from octoarm.io.config import parse_config
    from octoarm.runtime import Float64Required

    tasks = tuple(tasks)
    if len(tasks) == 1 or len({t.run for t in tasks}) > 1 or tasks[0].run not in BATCHABLE:
        return [run_point(t) for t in tasks]
    start = time.perf_counter()
    outcomes: dict[int, PointOutcome] = {}
    pending = []
    for task in tasks:
        Path(task.folder).mkdir(parents=True, exist_ok=True)
        try:
            cfg = parse_config(task.config)
            if not task.recompute and _is_current(task, cfg):
                outcomes[task.index] = run_point(task)  # reused as run alone
                continue
        except Exception:  # noqa: BLE001 - run alone, it records its own failure
            outcomes[task.index] = run_point(task)
            continue
        pending.append((task, cfg))
    if len(pending) == 1:
        outcomes[pending[0][0].index] = run_point(pending[0][0])
        pending = []
    datasets: list = []
    if pending:
        cfgs = [cfg for _, cfg in pending]
        try:
            if tasks[0].run == SIMULATE:
                datasets = _simulate_datasets(cfgs, progress=False)
            else:
                from octoarm.experiments.reaching import reaching_datasets

                datasets = reaching_datasets(cfgs, progress=False)
        except Float64Required:
            raise
        except ValueError as err:
            if "cannot share a batch" not in str(err):
                raise
            for task, _ in pending:  # not one structure after all: one by one
                outcomes[task.index] = run_point(task)
            pending = []
    share = (time.perf_counter() - start) / max(len(pending), 1)
    for (task, cfg), ds in zip(pending, datasets):
        try:
            if isinstance(ds, Exception):
                raise ds
            path = _result_path(task)
            if task.run == SIMULATE:
                from octoarm.experiments.common import reuse_or_compute

                written, _ = reuse_or_compute(path, cfg.to_dict(), lambda ds=ds: ds,
                                              recompute=True)
            else:
                from octoarm.experiments.common import run_study
                from octoarm.experiments.registry import get_study

                study = run_study(get_study(task.run), task.folder, config=cfg, recompute=True,
                                  progress=False, figures=False, dataset=ds)
                path, written = study.dataset_path, study.dataset
            outcome = PointOutcome(task.index, COMPUTED, path.name, seconds=share,
                                   code_version=code_version(), data=_data(task, written))
        except Float64Required:
            raise
        except Exception as err:  # noqa: BLE001 - a failing point is recorded, the sweep goes on
            outcome = _failure(task, err, share)
        outcomes[task.index] = _record(task, outcome)
    return [outcomes[t.index] for t in tasks]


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
            recompute: bool = False, progress: bool = True,
            batch_size: int | None = None) -> dict[int, PointOutcome]:
    """Run ``points`` (default: every point) of ``sweep`` on ``executor``; index -> outcome.

    ``batch_size``: None runs every point as its own task; an integer
    groups the points that differ only in numbers into batches
    of at most that many (:func:`batches`), one task each (:func:`run_batch`).
    A task whose future raises (a worker lost more often than the
    scheduler retries, ``KilledWorker``) has its points recorded as failed
    with that message; only :class:`~octoarm.runtime.Float64Required` propagates.
    """
    from octoarm.runtime import Float64Required

    out = Path(out)
    executor = executor if executor is not None else SerialExecutor()
    points = list(sweep.points) if points is None else points
    units = [[p] for p in points] if batch_size is None else batches(points, batch_size)
    futures = {}
    for unit in units:
        tasks = tuple(PointTask(p.index, p.run, p.config.to_dict(), str(point_folder(out, p)),
                                recompute, tuple(sweep.quantities)) for p in unit)
        if len(tasks) == 1:
            futures[executor.submit(run_point, tasks[0])] = unit
        else:
            futures[executor.submit(run_batch, tasks)] = unit
    outcomes: dict[int, PointOutcome] = {}
    for future in _progress(futures, len(futures), progress):
        unit = futures[future]
        try:
            got = future.result()
            for o in (got if isinstance(got, list) else [got]):
                outcomes[o.index] = o
        except Float64Required:
            raise
        except Exception as err:  # noqa: BLE001 - the points are lost, the sweep goes on
            message = " ".join(f"{type(err).__name__}: {err}".split())
            for p in unit:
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
    batch_size: int | None = None,
) -> SweepResult:
    """Run ``sweep`` into ``out``: the missing points, then ``sweep.nc``, the summary and figures.

    ``executor``: a ``concurrent.futures.Executor`` (e.g. a Dask client's
    ``get_executor()``), or a callable making one, called only when some
    point needs running; None runs in this process (:class:`SerialExecutor`).
    ``recompute``: rerun every point (each still reuses nothing).
    ``retry_failed``: rerun the points recorded as failed by this code (by
    default a failure is kept: the same configuration fails alike).
    ``zarr``: also write ``sweep.zarr``. ``batch_size``: run the points that
    differ only in numbers as batches of at most this many, one
    per task (None: every point its own task; see :func:`execute`). Returns a :class:`SweepResult`; the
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
                           progress=progress, batch_size=batch_size)
    # the points run now are combined from what their workers returned (the very values their
    # files hold, decoded once when written); only the points reused from disk are read
    data = {i: o.data for i, o in outcomes.items() if o.data is not None}
    every = tuple(dataclasses.replace(outcomes[p.index], data=None) if p.index in outcomes
                  else _recorded(out, p) for p in sweep.points)
    summary = summarise(every, len(todo))
    ds = combine(sweep, out, data)
    del data
    path = write_combined(ds, out, zarr=zarr)
    figs = tuple(summary_figures(sweep, ds, out)) if figures and summary["failed"] < len(every) else ()
    summary = {**summary, "dataset": str(path), "figures": [str(f) for f in figs]}
    write_text_atomic(out / "sweep_summary.json", json.dumps(summary, indent=2))
    return SweepResult(every, len(todo), path, summary, figs)


__all__ = ["BATCHABLE", "COMPUTED", "FAILED", "PointOutcome", "PointTask", "REUSED",
           "SerialExecutor", "SweepResult", "batch_key", "batches", "execute", "pending_points",
           "point_folder", "run_batch", "run_point", "run_sweep", "summarise"]
