"""The octoarm command line (console script ``octoarm``).

Usage::

    octoarm simulate CONFIG.toml -o OUT.nc [--recompute] [--profile NAME] [--set KEY=VALUE]
    octoarm plot-arm OUT.nc -o DIR [--snapshots N] [--fps FPS] [--max-frames M]
    octoarm reproduce -o DIR [--quick] [--studies NAMES] [--config FILE] [--workers 1|2]
    octoarm STUDY -o DIR [--config FILE] [--quick] [--set KEY=VALUE] [--no-figures] ...
    octoarm STUDY|reproduce ... [--ensemble N] [--perturbation LEVEL]
        [--perturb-parameters LEVEL] [--ensemble-seed S]
    octoarm sweep SWEEP.toml -o DIR [--serial | --scheduler ADDRESS] [--workers N] [--zarr]

``simulate`` loads a configuration (:mod:`octoarm.io.config`), runs
:func:`~octoarm.sim.simulate.simulate` with its progress bar, and writes the
run (:mod:`octoarm.io.trajectory`) atomically as netCDF with the full
resolved configuration and provenance. An existing OUT.nc written from the
same resolved configuration is kept unless ``--recompute`` is given.
``plot-arm`` draws a written run: PNG snapshots and a GIF of the arm, each
segment coloured by the mean activation of its four muscles.

One subcommand per study of the registry
(:data:`octoarm.experiments.registry.ENTRIES`), all with the same options,
each run by :func:`~octoarm.experiments.common.run_study`; ``reproduce`` runs
them all and writes the report. ``sweep`` runs a simulation or a study over
the points of a sweep file (:mod:`octoarm.sweeps`) on a local Dask cluster,
an existing one (``--scheduler``) or in process (``--serial``), and exits
with :data:`EXIT_POINTS_FAILED` when some points failed.

This module imports no JAX until a command runs (``octoarm --help`` is
fast); :func:`main` then sets what octoarm needs in JAX
(:func:`octoarm.runtime.configure_process`: 64-bit floats, one CPU device per
core, the compile cache). Every expected failure prints one line to stderr,
``octoarm COMMAND: error: ...``, naming the file, key or value and what to
do, and exits with the status of its kind (:data:`EXIT_CODES`, docs/errors.md):
a bad input (configuration, argument, an input file that is missing or not an
octoarm result) :data:`EXIT_ERROR`, an unstable simulation
:data:`EXIT_UNSTABLE`, an output that cannot be written :data:`EXIT_OUTPUT`,
an interruption (SIGINT, SIGTERM) :data:`EXIT_INTERRUPTED`. Anything else is
a bug and shows its traceback (status 1); ``--debug`` or ``OCTOARM_DEBUG=1``
shows the traceback of expected failures too.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import signal
import sys
import threading
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import NoReturn

from octoarm import __version__
from octoarm.experiments.registry import ENTRIES, STUDY_NAMES, StudyEntry

log = logging.getLogger("octoarm.cli")

EXIT_OK = 0
#: An internal error (a bug): Python's traceback, status 1.
EXIT_INTERNAL = 1
#: Bad input: configuration, argument (argparse uses it too), an input file missing or foreign.
EXIT_ERROR = 2
#: The simulation went unstable (the message names the time and segment).
EXIT_UNSTABLE = 3
#: An output cannot be written: a file where a folder is needed, permission, full disk.
EXIT_OUTPUT = 4
#: Interrupted by SIGINT (Ctrl-C) or SIGTERM; finished results are kept and reused on a rerun.
EXIT_INTERRUPTED = 130

#: Exit status -> what it means (docs/errors.md and the epilog list the same).
EXIT_CODES = {
    EXIT_OK: "success",
    EXIT_INTERNAL: "internal error (a bug: please report it with the traceback)",
    EXIT_ERROR: "bad input: configuration, argument, or an input file missing or not an octoarm "
                "result",
    EXIT_UNSTABLE: "the simulation went unstable",
    EXIT_OUTPUT: "an output cannot be written (file where a folder is needed, permission, full "
                 "disk)",
    EXIT_INTERRUPTED: "interrupted (SIGINT or SIGTERM); rerun the same command to resume",
}

#: Environment variable that, set to 1, shows the traceback of expected failures (as --debug).
DEBUG_ENV = "OCTOARM_DEBUG"


class Interrupted(KeyboardInterrupt):
    """SIGTERM, turned into the same clean stop as Ctrl-C."""


def _loaded(module: str, name: str) -> type[BaseException] | None:
    """Class ``name`` of ``module`` if that module is imported (else no error can be one)."""
    return getattr(sys.modules.get(module), name, None)


def _expected_errors() -> tuple[type[BaseException], ...]:
    """Failures reported as one line on stderr rather than a traceback.

    Imports nothing that loads JAX: a configuration refused before JAX is
    imported is reported without importing it.
    """
    from octoarm.io.config import ConfigError

    jax_side = (_loaded("octoarm.sim.schedules", "ActivationError"),
                _loaded("octoarm.sim.simulate", "SimulationUnstable"),
                _loaded("octoarm.runtime", "Float64Required"))
    return (ConfigError, *(e for e in jax_side if e is not None), OSError, ValueError)


def exit_code(error: BaseException) -> int:
    """The documented exit status of a failure (:data:`EXIT_CODES`); 1 for a bug."""
    from octoarm.io.errors import OutputError, describe_os_error

    unstable = _loaded("octoarm.sim.simulate", "SimulationUnstable")
    if isinstance(error, KeyboardInterrupt):
        return EXIT_INTERRUPTED
    if unstable is not None and isinstance(error, unstable):
        return EXIT_UNSTABLE
    if isinstance(error, OutputError) or (
            isinstance(error, OSError) and describe_os_error(error).startswith("the disk is full")):
        return EXIT_OUTPUT
    if isinstance(error, _expected_errors()):
        return EXIT_ERROR
    return EXIT_INTERNAL


@dataclass(frozen=True)
class Command:
    """One subcommand: ``add_arguments(parser)`` declares it, ``run(args)`` returns the exit status."""

    name: str
    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]


def _setting(text: str) -> tuple[str, object]:
    """``--set KEY=VALUE``: a dotted key and a TOML value (a bare word is a string)."""
    import tomllib

    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE (e.g. probe.force_n=0.1), got {text!r}")
    try:
        parsed = tomllib.loads(f"v = {value.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        parsed = value.strip()
    return key.strip(), parsed


def _add_set_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--set", dest="settings", action="append", type=_setting, default=[],
                        metavar="KEY=VALUE",
                        help="override one configuration key (dotted, TOML value), e.g. "
                             "--set probe.force_n=0.1 --set study.reaching.probe_dt_s=0.1")


# --------------------------------------------------------------------------- simulate


def _add_simulate_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("config", type=Path, help="configuration file (TOML)")
    parser.add_argument("-o", "--output", type=Path, required=True, metavar="OUT.nc",
                        help="result file (.nc)")
    parser.add_argument("--profile", default=None, metavar="NAME",
                        help="apply the configuration's [profile.NAME] (e.g. quick)")
    _add_set_argument(parser)
    parser.add_argument("--recompute", action="store_true",
                        help="recompute even if OUT.nc holds this configuration")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def run_simulate(args: argparse.Namespace) -> int:
    """``octoarm simulate``: configuration -> simulation -> netCDF file."""
    from octoarm.experiments.common import reusable
    from octoarm.io.config import build_control, build_run, load_config, nest
    from octoarm.io.netcdf import write_dataset
    from octoarm.io.results import check_output_file
    from octoarm.io.trajectory import activation_front, trajectory_to_dataset
    from octoarm.sim.simulate import simulate

    from octoarm.io.config import ConfigError, read_toml

    if not read_toml(args.config):
        raise ConfigError(f"{args.config}: holds no configuration (the file is empty); give at "
                          "least an [arm] or [simulation] table, e.g. a copy of configs/reaching.toml")
    cfg = load_config(args.config, profile=args.profile)
    if args.settings:
        cfg = cfg.replace(nest(dict(args.settings)))
    config = cfg.to_dict()
    check_output_file(args.output)  # before a minute is computed
    if not args.recompute and reusable(args.output, config) is not None:
        log.info(f"{args.output} already holds this configuration; --recompute recomputes it")
        return EXIT_OK
    params, state0, schedule, times = build_run(cfg)
    log.info("simulating %.4g s of a %d-segment arm (%d output times) into %s; Ctrl-C stops "
             "without writing", float(times[-1]), params.n_segments, times.size, args.output)
    traj = simulate(params, state0, schedule, times, control=build_control(cfg, params),
                    progress=not args.no_progress)
    ds = trajectory_to_dataset(traj, params, config,
                               front_arc_position=activation_front(schedule, times))
    write_dataset(ds, args.output, config)
    log.info(
        f"wrote {args.output}: {times.size} output times, {traj.n_accepted_steps} steps "
        f"({traj.n_rejected_steps} rejected), max area error {traj.max_area_error:.2e}, "
        f"{traj.wall_time_s:.1f} s"
    )
    return EXIT_OK


# --------------------------------------------------------------------------- plot-arm


def _add_plot_arm_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("result", type=Path, help="result file written by 'octoarm simulate'")
    parser.add_argument("-o", "--output", type=Path, required=True, metavar="DIR",
                        help="folder for the images")
    parser.add_argument("--snapshots", type=int, default=6, help="number of PNG snapshots")
    parser.add_argument("--fps", type=int, default=20, help="GIF frames per second")
    parser.add_argument("--max-frames", type=int, default=120, help="most GIF frames")
    parser.add_argument("--prefix", default="arm", help="file name prefix")


def run_plot_arm(args: argparse.Namespace) -> int:
    """``octoarm plot-arm``: PNG snapshots and a GIF of a simulated run."""
    from octoarm.io.results import check_output_folder, read_result
    from octoarm.io.trajectory import dataset_segment_activation, dataset_to_positions
    from octoarm.plot.arm import animate_arm, plot_snapshots

    ds = read_result(args.result, variables=("time", "positions", "activations"),
                     needed_by="plot-arm", hint="give a file written by 'octoarm simulate'")
    check_output_folder(args.output)
    times = ds["time"].values
    positions = dataset_to_positions(ds)
    activation = dataset_segment_activation(ds)
    written = plot_snapshots(times, positions, activation, args.output,
                             n_snapshots=args.snapshots, prefix=args.prefix)
    written.append(animate_arm(times, positions, activation, args.output / f"{args.prefix}.gif",
                               fps=args.fps, max_frames=args.max_frames))
    for path in written:
        log.info(f"wrote {path}")
    return EXIT_OK


# --------------------------------------------------------------------------- studies


def _add_common_study_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("-o", "--output", type=Path, required=True, metavar="DIR",
                        help="output folder")
    parser.add_argument("--config", type=Path, default=None, metavar="FILE",
                        help="configuration (TOML) merged over the study's packaged one "
                             "(configs/<name>.toml)")
    parser.add_argument("--quick", action="store_true",
                        help="a coarse, fast version (the configuration's [profile.quick])")
    parser.add_argument("--recompute", action="store_true",
                        help="recompute even if the result in DIR is current")
    parser.add_argument("--no-progress", action="store_true", help="hide progress bars")
    parser.add_argument("--ensemble", type=_ensemble_size, default=1, metavar="N",
                        help="run N members whose initial nodes are perturbed (--perturbation) "
                             "and give every row as its median and 5-95 %% range over them, "
                             "with a verdict only where all members agree (default 1: one "
                             "unperturbed run)")
    parser.add_argument("--perturbation", type=_perturbation_level, default=None,
                        metavar="LEVEL",
                        help="the ensemble's perturbation of the initial nodes, relative to the "
                             "arm's length (default 1e-12, rounding level; at most 1e-3; 5e-6 is "
                             "about 1 um on the 0.24 m arm)")
    parser.add_argument("--perturb-parameters", type=_parameter_level, default=0.0,
                        metavar="LEVEL",
                        help="also perturb each member's physical constants (the arm's geometry, "
                             "density and drag, the muscles' material) by LEVEL relative "
                             "(default 0: none; at most 1e-3)")
    parser.add_argument("--ensemble-seed", type=_seed, default=0, metavar="S",
                        help="member i is perturbed with seed S + i (default 0)")


def _ensemble_size(text: str) -> int:
    """``--ensemble``: a whole number >= 1."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1 or str(value) != text.strip():
        raise argparse.ArgumentTypeError(f"{text!r}: the number of members must be a whole "
                                         "number >= 1 (1: a single unperturbed run)")
    return value


def _level_of(what: str, relative_to: str) -> Callable[[str], float]:
    """An argparse type: a number from 0 to MAX_PERTURBATION_RELATIVE, else one line naming it."""

    def level(text: str) -> float:
        import math

        from octoarm.io.config import MAX_PERTURBATION_RELATIVE

        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not (math.isfinite(value) and 0 <= value <= MAX_PERTURBATION_RELATIVE):
            raise argparse.ArgumentTypeError(
                f"{text!r}: the {what} must be a number from 0 to "
                f"{MAX_PERTURBATION_RELATIVE:g} ({relative_to})")
        return value

    return level


#: ``--perturbation`` and ``--perturb-parameters``
_perturbation_level = _level_of("perturbation level",
                                "relative to the arm's length; 1e-12 is rounding level")
_parameter_level = _level_of("parameter perturbation level", "relative to each constant; 0: none")


def _seed(text: str) -> int:
    """``--ensemble-seed``: a whole number >= 0."""
    if not text.strip().isdigit():
        raise argparse.ArgumentTypeError(f"{text!r}: the seed must be a whole number >= 0")
    return int(text)


def _ensemble_of(args: argparse.Namespace) -> dict[str, object]:
    """The ensemble keywords of :func:`~octoarm.experiments.ensemble.run_ensemble` from ``args``."""
    from octoarm.experiments.ensemble import DEFAULT_RELATIVE

    if args.ensemble == 1 and (args.perturbation is not None or args.perturb_parameters):
        raise ValueError("--perturbation and --perturb-parameters perturb the members of an "
                         "ensemble: add --ensemble N with N >= 2 (one member is the "
                         "unperturbed run)")
    level = DEFAULT_RELATIVE if args.perturbation is None else args.perturbation
    keys: dict[str, object] = {"members": args.ensemble, "relative": level,
                               "seed": args.ensemble_seed}
    if args.perturb_parameters:
        keys["parameters"] = args.perturb_parameters
    return keys


def _study_arguments(entry: StudyEntry) -> Callable[[argparse.ArgumentParser], None]:
    def add(parser: argparse.ArgumentParser) -> None:
        _add_common_study_arguments(parser)
        _add_set_argument(parser)
        parser.add_argument("--probe-force-n", type=float, default=None, metavar="N",
                            help="probe force F_ext (N); the same as --set probe.force_n=N")
        parser.add_argument("--probe-interval-s", type=float, default=None, metavar="S",
                            help="probe interval dt_probe (s); the same as --set probe.interval_s=S")
        parser.add_argument("--no-figures", action="store_true", help="write no figures")
        if entry.needs_reaching:
            parser.add_argument("--reaching-dataset", type=Path, default=None, metavar="FILE",
                                help="a reaching.nc to read; default: run (or reuse) the reaching "
                                     "study in DIR")
    return add


def _overrides(args: argparse.Namespace) -> dict[str, object]:
    out = dict(args.settings)
    if args.probe_force_n is not None:
        out["probe.force_n"] = args.probe_force_n
    if args.probe_interval_s is not None:
        out["probe.interval_s"] = args.probe_interval_s
    return out


def _study_runner(entry: StudyEntry) -> Callable[[argparse.Namespace], int]:
    def run(args: argparse.Namespace) -> int:
        from octoarm.experiments.ensemble import run_ensemble
        from octoarm.experiments.registry import get_study

        output = run_ensemble(  # with --ensemble 1 (the default): run_study itself
            get_study(entry.name), args.output, **_ensemble_of(args), config=args.config,
            quick=args.quick, overrides=_overrides(args), recompute=args.recompute,
            progress=not args.no_progress, figures=not args.no_figures,
            reaching_dataset=getattr(args, "reaching_dataset", None),
        )
        state = "reused" if output.reused else "wrote"
        names = ", ".join(p.name for p in output.figures.values()) or "none"
        log.info(f"{output.name}: {state} {output.dataset_path}; figures {names}; "
                 f"{output.name}_summary.json")
        return EXIT_OK

    run.__doc__ = f"``octoarm {entry.name.replace('_', '-')}``: {entry.title}."
    return run


# --------------------------------------------------------------------------- reproduce


def _study_list(text: str) -> tuple[str, ...]:
    """``--studies``: 'all' or comma-separated names among the registry's studies."""
    names = STUDY_NAMES if text.strip() == "all" else tuple(
        n.strip().replace("-", "_") for n in text.split(",") if n.strip())
    unknown = [n for n in names if n not in STUDY_NAMES]
    if not names or unknown:
        raise argparse.ArgumentTypeError(
            f"unknown studies {unknown or [text]}; known: {', '.join(STUDY_NAMES)} or 'all'")
    return tuple(n for n in STUDY_NAMES if n in names)


def _add_reproduce_arguments(parser: argparse.ArgumentParser) -> None:
    _add_common_study_arguments(parser)
    parser.add_argument("--studies", type=_study_list, default=None, metavar="NAMES",
                        help="comma-separated studies to run, or 'all' (default: all, or the "
                             "paper's four with --quick)")
    parser.add_argument("--workers", type=int, choices=(1, 2), default=2,
                        help="2 (default): bending, theory and probe-interval run in a second "
                             "process beside the other studies; 1: every study here, one after "
                             "the other")
    parser.add_argument("--identify", action="store_true",
                        help="then also the identification study (octoarm identify; with --quick "
                             "its small grid) on --workers processes, with its report section")


def run_reproduce(args: argparse.Namespace) -> int:
    """``octoarm reproduce``: every study of the paper into DIR, then DIR/report.html."""
    from octoarm.experiments.reproduce import reproduce

    reproduce(args.output, quick=args.quick, recompute=args.recompute,
              progress=not args.no_progress, studies=args.studies, workers=args.workers,
              config=args.config, ensemble=_ensemble_of(args), identify=args.identify)
    return EXIT_OK


# --------------------------------------------------------------------------- sweep

#: Exit status of a sweep that finished with some points failed (each recorded in DIR).
EXIT_POINTS_FAILED = 1


def _add_executor_arguments(parser: argparse.ArgumentParser) -> None:
    """Where and how a sweep's points run (``octoarm sweep``, ``octoarm identify``)."""
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--scheduler", default=None, metavar="ADDRESS",
                       help="run on the Dask cluster of this scheduler (e.g. tcp://host:8786); "
                            "DIR must be on a file system its workers share")
    where.add_argument("--serial", action="store_true",
                       help="run the points one after the other in this process")
    parser.add_argument("--workers", type=int, default=None, metavar="N",
                        help="worker processes of the local cluster (default: one per core)")
    parser.add_argument("--recompute", action="store_true", help="recompute every point")
    parser.add_argument("--retry-failed", action="store_true",
                        help="rerun the points recorded as failed")
    parser.add_argument("--no-figures", action="store_true", help="write no figures")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def _add_sweep_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("sweep", type=Path, help="sweep file (TOML): base, axes, summary")
    parser.add_argument("-o", "--output", type=Path, required=True, metavar="DIR",
                        help="output folder: points/, sweep.nc, sweep_summary.json, figures/")
    _add_executor_arguments(parser)
    parser.add_argument("--zarr", action="store_true", help="also write DIR/sweep.zarr")
    parser.add_argument("--batch", type=int, default=None, metavar="N",
                        help="run points that differ only in numbers as vmapped batches of at "
                             "most N points, one task each (docs/sweeps.md)")


def _sweep_executor(args: argparse.Namespace, clients: list):
    """A callable making the executor of ``--serial`` / ``--scheduler`` / a local cluster (the
    client it starts is appended to ``clients``, for the caller to close)."""
    from octoarm.runtime import default_compile_cache

    cache = args.compile_cache if args.compile_cache is not None else default_compile_cache()
    cache = None if str(cache).lower() == "none" else str(cache)

    def executor():
        if args.serial:
            return None
        from octoarm.sweeps.cluster import connect, local_client

        client = (connect(args.scheduler, compile_cache=cache) if args.scheduler else
                  local_client(args.workers, compile_cache=cache))
        clients.append(client)
        log.info(f"{args.command_name}: {len(client.scheduler_info(n_workers=-1)['workers'])} "
                 f"Dask workers at {client.scheduler.address}")
        return client.get_executor()

    return executor


def _add_identify_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("-o", "--output", type=Path, required=True, metavar="DIR",
                        help="output folder: identify.nc, identify_summary.json, "
                             "fig_identify.png, identify_points/ (the sweep)")
    parser.add_argument("--quick", action="store_true",
                        help="the small grid on the studies' quick runs (configs/identify-quick.toml)")
    parser.add_argument("--sweep", type=Path, default=None, metavar="FILE",
                        help="the grid as a sweep file of [[points]] running 'verdicts' "
                             "(default: configs/identify.toml, or identify-quick.toml)")
    _add_executor_arguments(parser)


def run_identify_command(args: argparse.Namespace) -> int:
    """``octoarm identify``: the paper's verdict rows over the unstated choices (docs/identify.md)."""
    from octoarm.experiments.identify import identify_sweep, run_identify

    identify_sweep(quick=args.quick, path=args.sweep)  # every point validated before anything
    clients: list = []
    try:
        result = run_identify(args.output, quick=args.quick, sweep_file=args.sweep,
                              executor=_sweep_executor(args, clients), recompute=args.recompute,
                              retry_failed=args.retry_failed, progress=not args.no_progress,
                              figures=not args.no_figures)
    finally:
        if clients:
            from octoarm.sweeps.cluster import close

            close(clients[0])
    s, c = result.sweep, result.summary["consistency"]
    log.info(f"identify: {s['points']} points: {s['computed']} computed, {s['reused']} reused, "
             f"{s['failed']} failed; wrote {result.dataset_path}")
    for message, indices in s["failures"].items():
        log.warning(f"  {len(indices)} failed (points {', '.join(map(str, indices))}): {message}")
    log.info(f"identify: chosen on {c['selection_total']} rows: {c['selected']} "
             f"({c['selection_agree']} agree); held-out rows agreeing there: "
             f"{c['held_out_agree']} of {c['held_out_total']} (spec default "
             f"{c['default_held_out_agree']})")
    return EXIT_POINTS_FAILED if s["failed"] else EXIT_OK


def run_sweep_command(args: argparse.Namespace) -> int:
    """``octoarm sweep``: every point of a sweep file on Dask (or serially), then DIR/sweep.nc."""
    from octoarm.sweeps.engine import run_sweep
    from octoarm.sweeps.spec import load_sweep

    sweep = load_sweep(args.sweep)  # every point validated before anything starts
    if args.batch is not None and args.batch < 1:
        from octoarm.io.config import ConfigError

        raise ConfigError(f"--batch {args.batch}: give the most points per batch, >= 1")
    clients: list = []
    executor = _sweep_executor(args, clients)
    try:
        result = run_sweep(sweep, args.output, executor, recompute=args.recompute,
                           retry_failed=args.retry_failed, progress=not args.no_progress,
                           figures=not args.no_figures, zarr=args.zarr, batch_size=args.batch)
    finally:
        if clients:
            from octoarm.sweeps.cluster import close

            close(clients[0])
    s = result.summary
    log.info(f"sweep: {s['points']} points: {s['computed']} computed, {s['reused']} reused, "
             f"{s['failed']} failed; wrote {result.dataset_path}")
    for message, indices in s["failures"].items():
        points = ", ".join(map(str, indices))
        log.warning(f"  {len(indices)} failed (points {points}): {message}")
    return EXIT_POINTS_FAILED if s["failed"] else EXIT_OK


# --------------------------------------------------------------------------- configuration first


def _check_config_first(args: argparse.Namespace) -> None:
    """Refuse a malformed configuration (the file, ``--config``, ``--set``) before JAX loads.

    Against the schema alone (:func:`octoarm.io.config.check_schema`), with the
    messages the command itself would give; the value checks that need the
    model's builders (and JAX) run with the command.
    """
    from octoarm.io.config import (
        ConfigError,
        apply_profile,
        check_schema,
        merge,
        nest,
        packaged_config,
        read_toml,
    )

    if args.command_name == "simulate":
        data = read_toml(args.config)
        if not data:
            return  # run_simulate says the file holds no configuration
        try:
            check_schema(data, profile=args.profile)
        except ConfigError as err:
            raise ConfigError(f"{args.config}: {err}") from None
        if args.settings:
            check_schema(merge(apply_profile(data, args.profile), nest(dict(args.settings))))
        return
    by_name = {e.name: e for e in ENTRIES}
    if args.command_name == "reproduce":
        names = args.studies or tuple(e.name for e in ENTRIES if e.in_quick or not args.quick)
        overrides: dict[str, object] = {}
    elif args.command_name.replace("-", "_") in by_name:
        names = (args.command_name.replace("-", "_"),)
        overrides = _overrides(args)
    else:
        return
    user = read_toml(args.config) if args.config is not None else {}
    where = f"{args.config}: " if args.config is not None else ""
    for config_name in dict.fromkeys(by_name[n].config_name for n in names):
        merged = merge(packaged_config(config_name), user)
        try:
            check_schema(merge(apply_profile(merged, "quick" if args.quick else None),
                               nest(overrides)))
        except ConfigError as err:
            raise ConfigError(f"{where}{err}") from None


# --------------------------------------------------------------------------- design


def _add_design_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("target", type=Path, help="design target file (TOML), e.g. "
                        "configs/design-stiffen.toml")
    parser.add_argument("-o", "--output", type=Path, required=True, metavar="DIR",
                        help="output folder: design.nc, design_summary.json")


def run_design_command(args: argparse.Namespace) -> int:
    """``octoarm design``: activations for a target stiffness (docs/impedance.md)."""
    from octoarm.experiments.design import run_design

    s = run_design(args.target, args.output)
    for site, errs in s["errors"].items():
        log.info(f"design: {site}: " + ", ".join(f"{k} error {v:.2e}" for k, v in errs.items())
              + f"; probe check {s['probe_check']['relative_difference'][site]:.2e}")
    log.info(f"design: {'met' if s['met'] else 'NOT met'} (tolerance {s['tolerance']:g}) in "
          f"{s['evaluations']} evaluations, {s['design_time_s']:.1f} s; wrote {args.output}")
    if not s["met"]:
        log.warning(f"design: {s['reason_not_met']}")
    return EXIT_OK


# --------------------------------------------------------------------------- registry and entry


#: Every subcommand, in the order ``octoarm --help`` lists them.
COMMANDS: tuple[Command, ...] = (
    Command("reproduce", "every study of the paper (reaching, bending, theory, robustness, probe "
            "interval) and report.html", _add_reproduce_arguments, run_reproduce),
    Command("simulate", "simulate one configuration and write the run as netCDF",
            _add_simulate_arguments, run_simulate),
    Command("plot-arm", "draw a simulated run: PNG snapshots and a GIF coloured by activation",
            _add_plot_arm_arguments, run_plot_arm),
    Command("sweep", "run a simulation or a study over a grid of configurations (Dask) into "
            "one dataset", _add_sweep_arguments, run_sweep_command),
    Command("design", "activations for a target stiffness at chosen sites of a held arm",
            _add_design_arguments, run_design_command),
    Command("identify", "which unstated model choices reproduce the paper's verdicts: every "
            "verdict row over a grid of settings (Dask)", _add_identify_arguments,
            run_identify_command),
    *(Command(e.name.replace("_", "-"), e.title, _study_arguments(e), _study_runner(e))
      for e in ENTRIES),
)

EPILOG = """examples:
  octoarm reproduce --quick -o out/quick        the paper's four studies, coarse, and report.html
  octoarm reaching -o out --set probe.interval_s=0.001
  octoarm simulate configs/reaching.toml -o out/reach.nc
  octoarm sweep configs/sweep_travel_time.toml -o out/sweep   on a local Dask cluster

exit status (docs/errors.md):
""" + "".join(f"  {code:<4} {text}\n" for code, text in EXIT_CODES.items()) + f"""
an error prints one line; --debug (or {DEBUG_ENV}=1) shows its traceback too.
"""


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with one subparser per entry of :data:`COMMANDS`."""
    parser = argparse.ArgumentParser(
        prog="octoarm", description="Simulate a 2D octopus arm and analyse its stiffness.",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"octoarm {__version__}")
    cache_help = ("folder for JAX's persistent compilation cache, reused by later runs ('none' "
                  "disables; default: the user cache folder's octoarm/jax)")
    parser.add_argument("--compile-cache", default=None, metavar="DIR", help=cache_help)
    loudness = parser.add_mutually_exclusive_group()
    loudness.add_argument("-v", "--verbose", action="store_true", help="log more (debug level)")
    loudness.add_argument("-q", "--quiet", action="store_true",
                          help="log only warnings and errors (no progress bars or info lines)")
    debug_help = f"show the traceback of an error (as {DEBUG_ENV}=1)"
    parser.add_argument("--debug", action="store_true", help=debug_help)
    subparsers = parser.add_subparsers(dest="command_name", required=True, metavar="COMMAND")
    for command in COMMANDS:
        sub = subparsers.add_parser(command.name, help=command.help, description=command.help)
        command.add_arguments(sub)
        sub.add_argument("--compile-cache", default=argparse.SUPPRESS, metavar="DIR",
                         help=cache_help)
        sub.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                         help=debug_help)
        sub.set_defaults(command=command)
    return parser


class _CurrentStdout(logging.StreamHandler):
    """Log lines to whatever ``sys.stdout`` is when they are written (a redirected one too)."""

    def __init__(self):
        super().__init__(sys.stdout)

    @property
    def stream(self):
        return sys.stdout

    @stream.setter
    def stream(self, value):
        pass


def _configure_logging(verbose: bool, quiet: bool = False) -> None:
    """The library's log lines (``octoarm.*``), as plain lines on standard output."""
    logger = logging.getLogger("octoarm")
    if not any(isinstance(h, _CurrentStdout) for h in logger.handlers):
        handler = _CurrentStdout()
        handler.setFormatter(logging.Formatter("%(message)s"))
        logger.addHandler(handler)
    logger.propagate = False
    logger.setLevel(logging.DEBUG if verbose else logging.WARNING if quiet else logging.INFO)


def _one_line(error: BaseException) -> str:
    """The failure as one line: an OSError as 'FILE: what it means', others their message."""
    if isinstance(error, KeyboardInterrupt):
        note = " ".join(str(error).split())  # e.g. reproduce's "finished studies: ..."
        if note:
            return f"interrupted; {note}; rerun the same command to resume"
        return ("interrupted; finished results are kept: rerun the same command to resume "
                "(they are reused)")
    if isinstance(error, OSError) and error.filename and error.strerror:
        from octoarm.io.errors import describe_os_error

        return f"{error.filename}: {describe_os_error(error)}"
    return " ".join(str(error).split()) or type(error).__name__


def _raise_interrupted(signum, frame):
    raise Interrupted()


def _quiet_interrupts(previous_hook):
    """An ``sys.unraisablehook`` that drops interruptions and passes on everything else.

    A signal that arrives while Python runs a callback whose exceptions cannot
    propagate (a weakref callback, ``__del__``) would otherwise print "Exception
    ignored ... Traceback" and the command would go on; dropped, the watchdog
    ends the command within :data:`INTERRUPT_GRACE_S` with the one-line message.
    """
    def hook(unraisable):
        if unraisable.exc_type is not None and issubclass(unraisable.exc_type, KeyboardInterrupt):
            return
        previous_hook(unraisable)

    return hook


def _end_process(code: int) -> None:
    """End this process now with status ``code``, after its exit handlers (at most 2 s).

    The handlers run (multiprocessing's releases the semaphores its resource
    tracker would otherwise report as leaked), but not Python's teardown of
    its modules, which can crash (SIGSEGV) while XLA's threads are still
    compiling: an interrupted command ends here.
    """
    import atexit

    handlers = threading.Thread(target=atexit._run_exitfuncs, daemon=True,
                                name="octoarm-exit-handlers")
    handlers.start()
    handlers.join(2.0)
    _exit_now(code)


def _leave(code: int) -> NoReturn:
    """End the program with status ``code`` once its command has finished: its exit handlers
    run (in this thread, to the end), then the process ends without Python's teardown of its
    modules, which after a reproduction took 1.1 s freeing XLA's compiled programs and arrays one
    by one. Every result is written and every file closed by then. JAX's own exit handler,
    which only clears its caches and clients for that teardown (0.3 s), is skipped."""
    import atexit

    jax_api = sys.modules.get("jax._src.api")
    if jax_api is not None and callable(getattr(jax_api, "clean_up", None)):
        atexit.unregister(jax_api.clean_up)
    atexit._run_exitfuncs()
    _exit_now(code)


def _exit_now(code: int) -> NoReturn:
    """Flush the standard streams and end the process with ``code``, without Python's teardown."""
    with contextlib.suppress(OSError, ValueError):
        sys.stdout.flush()
        sys.stderr.flush()
    os._exit(code)


#: Seconds an interrupted command has to stop by itself before the watchdog ends it.
INTERRUPT_GRACE_S = 3.0


class _InterruptWatchdog:
    """Ends the process promptly after SIGINT/SIGTERM even while Python cannot run the handler.

    Python runs signal handlers only between bytecodes of the main thread, so
    an interruption during a long compiled call (an XLA compilation, one
    integration chunk) would wait for it. ``signal.set_wakeup_fd`` makes the
    C-level handler write the signal number to a pipe at once; this thread
    reads it and, if the command has not stopped within
    :data:`INTERRUPT_GRACE_S`, removes this process's unfinished temporary
    files, prints the one-line message and exits with :data:`EXIT_INTERRUPTED`.
    """

    def __init__(self, command_name: str):
        self.command_name = command_name
        self.done = threading.Event()
        self._claim_lock = threading.Lock()
        self._claimed = False
        self.read_fd, self.write_fd = os.pipe()
        os.set_blocking(self.write_fd, False)
        self.previous_fd = signal.set_wakeup_fd(self.write_fd, warn_on_full_buffer=False)
        self.thread = threading.Thread(target=self._watch, daemon=True,
                                       name="octoarm-interrupt-watchdog")
        self.thread.start()

    def _watch(self) -> None:
        while True:
            data = os.read(self.read_fd, 64)
            if not data or self.done.is_set():
                return
            if {signal.SIGINT, signal.SIGTERM} & set(data):
                break
        if self.done.wait(INTERRUPT_GRACE_S) or not self.claim():
            return
        from octoarm.io.errors import run_forced_exit_cleanups

        notes = run_forced_exit_cleanups()  # e.g. reproduce stops its second process
        netcdf = sys.modules.get("octoarm.io.netcdf")
        for tmp in list(getattr(netcdf, "LIVE_TEMPORARIES", ())):
            with contextlib.suppress(OSError):
                tmp.unlink()
        print(f"octoarm {self.command_name}: error: "
              f"{_one_line(KeyboardInterrupt('; '.join(notes)))}", file=sys.stderr, flush=True)
        _end_process(EXIT_INTERRUPTED)

    def claim(self) -> bool:
        """Whether the caller is the first to report the end (the main thread or this one)."""
        with self._claim_lock:
            claimed, self._claimed = self._claimed, True
            return not claimed

    def close(self) -> None:
        self.done.set()
        signal.set_wakeup_fd(self.previous_fd)
        with contextlib.suppress(OSError):
            os.write(self.write_fd, b"\0")
        self.thread.join(timeout=1.0)
        for fd in (self.read_fd, self.write_fd):
            with contextlib.suppress(OSError):
                os.close(fd)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line on ``argv`` (default ``sys.argv[1:]``); return the exit status.

    Every expected failure is one line on stderr and its status of
    :data:`EXIT_CODES`; a bug raises (its traceback, status 1). The program (``argv`` None)
    ends its process when its command has finished, after the exit handlers and without
    Python's teardown of its modules (:func:`_leave`).
    """
    args = build_parser().parse_args(argv)
    debug = args.debug or os.environ.get(DEBUG_ENV, "").strip() not in ("", "0")
    _configure_logging(args.verbose, args.quiet)
    if args.quiet:
        args.no_progress = True  # -q: no progress bars either
    previous = watchdog = None
    if sys.platform != "win32" and threading.current_thread() is threading.main_thread():
        # SIGTERM stops as cleanly as Ctrl-C (only the main thread may set handlers)
        previous = signal.signal(signal.SIGTERM, _raise_interrupted)
        watchdog = _InterruptWatchdog(args.command_name)
    previous_hook = sys.unraisablehook
    sys.unraisablehook = _quiet_interrupts(previous_hook)
    try:
        _check_config_first(args)  # a malformed configuration is refused before JAX loads
        from octoarm.runtime import configure_process, default_compile_cache

        cache = args.compile_cache if args.compile_cache is not None else default_compile_cache()
        configure_process(cache)
        code = args.command.run(args)
        if argv is None:  # the program, not a caller in Python
            _leave(code)
        return code
    except (Exception, KeyboardInterrupt) as error:
        code = exit_code(error)
        if watchdog is not None:
            watchdog.done.set()  # this message, not the watchdog's
            if not watchdog.claim():  # the watchdog is ending the process with its own
                threading.Event().wait(INTERRUPT_GRACE_S)
                return code
        if code == EXIT_INTERNAL:
            raise
        if debug:
            traceback.print_exception(error, file=sys.stderr)
        print(f"octoarm {args.command_name}: error: {_one_line(error)}", file=sys.stderr,
              flush=True)
        if code == EXIT_INTERRUPTED and argv is None:  # the program, not a caller in Python
            _end_process(code)
        return code
    finally:
        sys.unraisablehook = previous_hook
        if watchdog is not None:
            watchdog.close()
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
