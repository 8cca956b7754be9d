"""The octoarm command line (console script ``octoarm``).

Usage::

    octoarm simulate CONFIG.toml -o OUT.nc [--force] [--no-progress]
    octoarm plot-arm OUT.nc -o DIR [--snapshots N] [--fps FPS] [--max-frames M]

``simulate`` loads a configuration (:mod:`octoarm.io.config`), runs
:func:`~octoarm.sim.simulate.simulate` with its progress bar, and writes the
run (:mod:`octoarm.io.trajectory`) atomically as netCDF with the full
resolved configuration and provenance (:func:`~octoarm.io.netcdf.write_dataset`).
An existing OUT.nc written from the same resolved configuration is kept
(DESIGN.md, "Results on disk") unless ``--force`` is given.

``plot-arm`` draws a written run: PNG snapshots and a GIF of the arm, each
segment coloured by the mean activation of its four muscles (red high, green
low; :mod:`octoarm.plot.arm`).

Subcommands are registered in one place, :data:`COMMANDS`: each is a
:class:`Command` with a name, a help line, a function adding its arguments
and a function running it (returning the exit status). Expected failures
(:data:`EXPECTED_ERRORS`: a bad configuration, an activation outside [0, 1],
an unstable run, a missing input file) print one line to stderr and exit
with status :data:`EXIT_ERROR`, having written nothing.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from octoarm import __version__
from octoarm.experiments.common import holds_config
from octoarm.io.config import ConfigError, build_control, build_run, load_config
from octoarm.io.netcdf import read_dataset, write_dataset
from octoarm.io.trajectory import (
    activation_front,
    dataset_segment_activation,
    dataset_to_positions,
    trajectory_to_dataset,
)
from octoarm.sim.schedules import ActivationError
from octoarm.sim.simulate import SimulationUnstable, simulate

EXIT_OK = 0
#: Exit status of an expected failure (bad input, unstable run); argparse uses it too.
EXIT_ERROR = 2
#: Failures reported as one line on stderr rather than a traceback.
EXPECTED_ERRORS = (ConfigError, ActivationError, SimulationUnstable, FileNotFoundError, ValueError)


@dataclass(frozen=True)
class Command:
    """One subcommand: ``add_arguments(parser)`` declares it, ``run(args)`` returns the exit status."""

    name: str
    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]


# --------------------------------------------------------------------------- simulate


def _add_simulate_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("config", type=Path, help="configuration file (TOML)")
    parser.add_argument("-o", "--output", type=Path, required=True, help="result file (.nc)")
    parser.add_argument(
        "--force", action="store_true", help="recompute even if OUTPUT holds this configuration"
    )
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")


_holds_config = holds_config


def run_simulate(args: argparse.Namespace) -> int:
    """``octoarm simulate``: configuration -> simulation -> netCDF file."""
    cfg = load_config(args.config)
    config = cfg.to_dict()
    if not args.force and _holds_config(args.output, config):
        print(f"{args.output} already holds this configuration; --force recomputes it")
        return EXIT_OK
    params, state0, schedule, times = build_run(cfg)
    traj = simulate(
        params,
        state0,
        schedule,
        times,
        control=build_control(cfg, params),
        progress=not args.no_progress,
    )
    ds = trajectory_to_dataset(
        traj, params, config, front_arc_position=activation_front(schedule, times)
    )
    write_dataset(ds, args.output, config)
    print(
        f"wrote {args.output}: {times.size} output times, {traj.n_accepted_steps} steps "
        f"({traj.n_rejected_steps} rejected), max area error {traj.max_area_error:.2e}, "
        f"{traj.wall_time_s:.1f} s"
    )
    return EXIT_OK


# --------------------------------------------------------------------------- plot-arm


def _add_plot_arm_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("result", type=Path, help="result file written by 'octoarm simulate'")
    parser.add_argument("-o", "--output", type=Path, required=True, help="folder for the images")
    parser.add_argument("--snapshots", type=int, default=6, help="number of PNG snapshots")
    parser.add_argument("--fps", type=int, default=20, help="GIF frames per second")
    parser.add_argument("--max-frames", type=int, default=120, help="most GIF frames")
    parser.add_argument("--prefix", default="arm", help="file name prefix")


def run_plot_arm(args: argparse.Namespace) -> int:
    """``octoarm plot-arm``: PNG snapshots and a GIF of a simulated run."""
    # Imported here: matplotlib is only needed by this subcommand.
    from octoarm.plot.arm import animate_arm, plot_snapshots

    ds = read_dataset(args.result)
    times = ds["time"].values
    positions = dataset_to_positions(ds)
    activation = dataset_segment_activation(ds)
    written = plot_snapshots(
        times, positions, activation, args.output, n_snapshots=args.snapshots, prefix=args.prefix
    )
    written.append(
        animate_arm(
            times,
            positions,
            activation,
            args.output / f"{args.prefix}.gif",
            fps=args.fps,
            max_frames=args.max_frames,
        )
    )
    for path in written:
        print(f"wrote {path}")
    return EXIT_OK


# --------------------------------------------------------------------------- studies


def _add_study_arguments(parser: argparse.ArgumentParser, name: str) -> None:
    """The arguments every study command shares: -o DIR, --quick, --force, --no-progress."""
    parser.add_argument("-o", "--output", type=Path, required=True, help="output folder")
    parser.add_argument("--quick", action="store_true", help="a coarse, fast version of the study")
    parser.add_argument("--force", action="store_true",
                        help=f"recompute even if DIR/{name}.nc is current")
    parser.add_argument("--no-progress", action="store_true", help="hide progress bars")


def _report_study(output) -> int:
    """Print what a study runner wrote (a :class:`~octoarm.experiments.common.StudyOutput`)."""
    state = "reused" if output.reused else "wrote"
    names = ", ".join(p.name for p in output.figures.values())
    print(f"{output.name}: {state} {output.dataset_path}; figures {names}; "
          f"{output.name}_summary.json")
    return EXIT_OK


def _add_reaching_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", type=Path, default=None,
                        help="simulation configuration (TOML); default: configs/reaching.toml's content")
    parser.add_argument("--force-n", type=float, default=None, help="probe force F_ext (N), default 0.01")
    parser.add_argument("--probe-interval-s", type=float, default=None,
                        help="probe interval dt_probe (s), default 0.002")
    _add_study_arguments(parser, "reaching")


def run_reaching(args: argparse.Namespace) -> int:
    """``octoarm reaching``: the paper's Section IV-A study into DIR (netCDF, figures, summary)."""
    from octoarm.experiments.reaching import run_reaching_study

    cfg = load_config(args.config) if args.config is not None else None
    return _report_study(run_reaching_study(
        args.output, quick=args.quick, force=args.force, progress=not args.no_progress,
        config=cfg, force_n=args.force_n, probe_interval_s=args.probe_interval_s,
    ))


def _add_bending_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", type=Path, default=None,
                        help="arm configuration (TOML); default: configs/bending.toml's arm")
    _add_study_arguments(parser, "bending")


def run_bending(args: argparse.Namespace) -> int:
    """``octoarm bending``: the paper's Section IV-B sweep into DIR (netCDF, Figures 4-6, summary)."""
    from octoarm.experiments.bending import run_bending_study

    cfg = load_config(args.config) if args.config is not None else None
    return _report_study(run_bending_study(
        args.output, quick=args.quick, force=args.force, progress=not args.no_progress, config=cfg))


def _add_theory_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--reaching-dataset", type=Path, default=None,
                        help="a reaching.nc to compare with; default: run (or reuse) the reaching "
                        "study in DIR")
    _add_study_arguments(parser, "theory")


def run_theory(args: argparse.Namespace) -> int:
    """``octoarm theory``: the paper's Section V-B comparison into DIR (netCDF, Figures 11-12, summary)."""
    from octoarm.experiments.theory import run_theory_study

    return _report_study(run_theory_study(
        args.output, quick=args.quick, force=args.force, progress=not args.no_progress,
        reaching_dataset=args.reaching_dataset))


def _add_reproduce_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("-o", "--output", type=Path, required=True, help="output folder")
    parser.add_argument("--quick", action="store_true",
                        help="coarse, fast versions of the paper's four studies (reaching, bending, "
                             "theory, robustness); the probe-interval study only with --studies")
    parser.add_argument("--studies", type=_study_list, default=None, metavar="NAMES",
                        help="comma-separated studies to run, or 'all' (default: all, or the "
                             "paper's four with --quick)")
    parser.add_argument("--force", action="store_true", help="recompute every study even if current")
    parser.add_argument("--no-progress", action="store_true", help="hide progress bars")
    parser.add_argument("--workers", type=int, choices=(1, 2), default=2,
                        help="2 (default): bending, theory and probe-interval run in a second "
                             "process beside the other studies; 1: every study here, one after "
                             "the other")


def _study_list(text: str) -> tuple[str, ...]:
    """``--studies``: 'all' or comma-separated names among the reproduction's studies."""
    from octoarm.experiments.reproduce import STUDY_NAMES

    names = STUDY_NAMES if text.strip() == "all" else tuple(
        n.strip().replace("-", "_") for n in text.split(",") if n.strip())
    unknown = [n for n in names if n not in STUDY_NAMES]
    if not names or unknown:
        raise argparse.ArgumentTypeError(
            f"unknown studies {unknown or [text]}; known: {', '.join(STUDY_NAMES)} or 'all'")
    return tuple(n for n in STUDY_NAMES if n in names)


def run_reproduce(args: argparse.Namespace) -> int:
    """``octoarm reproduce``: every study of the paper into DIR, then DIR/report.html."""
    from octoarm.experiments.reproduce import reproduce

    reproduce(args.output, quick=args.quick, force=args.force, progress=not args.no_progress,
              studies=args.studies, workers=args.workers)
    return EXIT_OK


def _add_robustness_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--reaching-dataset", type=Path, default=None,
                        help="a reaching.nc whose last time is probed; default: run (or reuse) "
                        "the reaching study in DIR")
    _add_study_arguments(parser, "robustness")


def run_robustness(args: argparse.Namespace) -> int:
    """``octoarm robustness``: the paper's Section VI study into DIR (netCDF, Figure 13, summary)."""
    from octoarm.experiments.robustness import run_robustness_study

    return _report_study(run_robustness_study(
        args.output, quick=args.quick, force=args.force, progress=not args.no_progress,
        reaching_dataset=args.reaching_dataset))


def _add_probe_interval_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--reaching-dataset", type=Path, default=None,
                        help="a reaching.nc whose states are probed; default: simulate the reach")
    parser.add_argument("--reaching-config", type=Path, default=None,
                        help="reach to simulate without --reaching-dataset (TOML); default: "
                        "configs/reaching.toml's content")
    parser.add_argument("--bending-config", type=Path, default=None,
                        help="bent arm (TOML); default: configs/bending.toml's content")
    _add_study_arguments(parser, "probe_interval")


def run_probe_interval(args: argparse.Namespace) -> int:
    """``octoarm probe-interval``: the estimate against dt_probe with its two limits, into DIR."""
    from octoarm.experiments.probe_interval import run_probe_interval_study

    return _report_study(run_probe_interval_study(
        args.output, quick=args.quick, force=args.force, progress=not args.no_progress,
        reaching_dataset=args.reaching_dataset,
        reaching_config=None if args.reaching_config is None else load_config(args.reaching_config),
        bending_config=None if args.bending_config is None else load_config(args.bending_config)))


# --------------------------------------------------------------------------- registry and entry


#: Every subcommand, in the order ``octoarm --help`` lists them.
COMMANDS: tuple[Command, ...] = (
    Command(
        "reproduce",
        "every study of the paper (reaching, bending, theory, robustness, probe interval) and report.html",
        _add_reproduce_arguments,
        run_reproduce,
    ),
    Command(
        "simulate",
        "simulate one configuration and write the run as netCDF",
        _add_simulate_arguments,
        run_simulate,
    ),
    Command(
        "plot-arm",
        "draw a simulated run: PNG snapshots and a GIF coloured by activation",
        _add_plot_arm_arguments,
        run_plot_arm,
    ),
    Command(
        "reaching",
        "the paper's reaching study: stiffness ellipses at every site and time (Figs. 1-3)",
        _add_reaching_arguments,
        run_reaching,
    ),
    Command(
        "bending",
        "the paper's bending sweep: steady bends from -63 to +63 deg, ellipses at every site (Figs. 4-6)",
        _add_bending_arguments,
        run_bending,
    ),
    Command(
        "theory",
        "the paper's analytic models against the simulated stiffness at the end of reaching (Figs. 11-12)",
        _add_theory_arguments,
        run_theory,
    ),
    Command(
        "robustness",
        "the paper's robustness check: tangential stiffness at 0.1 N vs 0.01 N per segment, and "
        "force and probe-interval sweeps (Fig. 13)",
        _add_robustness_arguments,
        run_robustness,
    ),
    Command(
        "probe-interval",
        "the stiffness estimate against the probe interval, with its instantaneous and relaxed "
        "limits (issue 5)",
        _add_probe_interval_arguments,
        run_probe_interval,
    ),
)


#: Where compiled kernels are kept between runs (JAX persistent compilation cache).
DEFAULT_COMPILE_CACHE = Path.home() / ".cache" / "octoarm" / "jax"
#: Kernels that compile faster than this (s) are not kept: the per-shape NumPy-like helpers.
#: ``reproduce``'s second process loads what the first wrote (the probe, the fits, the ellipses).
COMPILE_CACHE_MIN_S = 0.3


def enable_compile_cache(folder: str) -> None:
    """Keep compiled kernels in ``folder`` so a later run skips compilation ('none': off)."""
    if folder.lower() == "none":
        return
    import jax

    Path(folder).mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", folder)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", COMPILE_CACHE_MIN_S)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with one subparser per entry of :data:`COMMANDS`."""
    parser = argparse.ArgumentParser(
        prog="octoarm", description="Simulate a 2D octopus arm and analyse its stiffness."
    )
    parser.add_argument("--version", action="version", version=f"octoarm {__version__}")
    parser.add_argument(
        "--compile-cache",
        default=str(DEFAULT_COMPILE_CACHE),
        help="folder for JAX's persistent compilation cache, reused by later runs "
        f"('none' disables; default {DEFAULT_COMPILE_CACHE})",
    )
    subparsers = parser.add_subparsers(dest="command_name", required=True, metavar="COMMAND")
    for command in COMMANDS:
        sub = subparsers.add_parser(command.name, help=command.help, description=command.help)
        command.add_arguments(sub)
        sub.set_defaults(command=command)
    return parser


def _one_line(error: BaseException) -> str:
    return " ".join(str(error).split()) or type(error).__name__


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line on ``argv`` (default ``sys.argv[1:]``); return the exit status."""
    args = build_parser().parse_args(argv)
    enable_compile_cache(args.compile_cache)
    try:
        return args.command.run(args)
    except EXPECTED_ERRORS as error:
        print(f"octoarm {args.command.name}: error: {_one_line(error)}", file=sys.stderr)
        return EXIT_ERROR


if __name__ == "__main__":
    sys.exit(main())
