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

import xarray as xr

from octoarm import __version__
from octoarm.io.config import ConfigError, build_control, build_run, load_config
from octoarm.io.netcdf import read_config, read_dataset, write_dataset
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


def _holds_config(path: Path, config: dict) -> bool:
    """Whether ``path`` is a readable result written from exactly ``config``."""
    if not path.is_file():
        return False
    try:
        with xr.open_dataset(path, engine="h5netcdf") as ds:
            return read_config(ds) == config
    except (OSError, ValueError):
        return False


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


# --------------------------------------------------------------------------- reaching

#: The reaching study's default configuration (the same as configs/reaching.toml; a test checks it).
REACHING_DEFAULT_CONFIG: dict = {
    "arm": {"shape": "tapered", "n_segments": 20, "length_m": 0.24, "width_base_m": 0.015,
            "width_tip_m": 0.001},
    "muscle": {"law": "hill", "curves": "placeholder"},
    "initial": {"posture": "bent", "straight_length_m": 0.024, "radius_m": 0.02,
                "bend_angle_deg": 135.0},
    "activation": {"kind": "wave", "a_max": 1.0, "tau_s": 0.02, "travel_time_s": 1.0},
    "simulation": {"duration_s": 1.5, "output_dt_s": 0.005},
}
#: Probe-time spacing of the full study (s): 101 times over the 1.5 s reach.
REACHING_PROBE_DT_S = 0.015
#: The instant of the paper's Figure 1 (s), always among the probe times.
REACHING_FIGURE1_TIME_S = 0.125
#: --quick: probe every 0.15 s (11 times, plus the Figure 1 instant) and integrate at rtol 1e-4.
REACHING_QUICK_PROBE_DT_S = 0.15
REACHING_QUICK_RTOL = 1e-4


def _add_reaching_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", type=Path, default=None,
                        help="simulation configuration (TOML); default: configs/reaching.toml's content")
    parser.add_argument("--quick", action="store_true",
                        help=f"coarse grid: probe every {REACHING_QUICK_PROBE_DT_S} s, rtol {REACHING_QUICK_RTOL}")
    parser.add_argument("--force-n", type=float, default=None, help="probe force F_ext (N), default 0.01")
    parser.add_argument("--probe-interval-s", type=float, default=None,
                        help="probe interval dt_probe (s), default 0.002")
    parser.add_argument("-o", "--output", type=Path, required=True, help="output folder")
    parser.add_argument("--force", action="store_true", help="recompute even if DIR/reaching.nc is current")
    parser.add_argument("--no-progress", action="store_true", help="hide progress bars")


def run_reaching(args: argparse.Namespace) -> int:
    """``octoarm reaching``: the paper's Section IV-A study into DIR (netCDF, figures, summary)."""
    import json

    import numpy as np

    from octoarm.experiments.reaching import ReachingSettings, reaching_summary
    from octoarm.experiments.reaching import run_reaching as study
    from octoarm.io.atomic import write_text_atomic
    from octoarm.io.config import parse_config
    from octoarm.plot import stiffness as splot
    from octoarm.stiffness.probe import ProbeSettings

    cfg = load_config(args.config) if args.config is not None else parse_config(REACHING_DEFAULT_CONFIG)
    if args.quick:
        cfg = parse_config({**cfg.to_dict(), "simulation": {**cfg.to_dict()["simulation"],
                                                             "rtol": REACHING_QUICK_RTOL}})
    params, state0, schedule, times = build_run(cfg)
    dt = REACHING_QUICK_PROBE_DT_S if args.quick else REACHING_PROBE_DT_S
    duration = float(times[-1] - times[0])
    n_probe = int(round(duration / dt)) + 1
    grid = np.round(times[0] + dt * np.arange(n_probe), 12)
    # the paper's Figure 1 instant, probed exactly when it lies within the run
    extra = [REACHING_FIGURE1_TIME_S] if times[0] <= REACHING_FIGURE1_TIME_S <= times[-1] else []
    probe_times = tuple(np.unique(np.concatenate([grid, extra])))
    probe_kw = {}
    if args.force_n is not None:
        probe_kw["force_n"] = args.force_n
    if args.probe_interval_s is not None:
        probe_kw["duration_s"] = args.probe_interval_s
    settings = ReachingSettings(probe_times_s=probe_times, probe=ProbeSettings(**probe_kw))
    config = {**cfg.to_dict(), "study": {
        "name": "reaching", "quick": bool(args.quick), "probe_times_s": list(probe_times),
        "probe_force_n": float(settings.probe.force_n),
        "probe_duration_s": float(settings.probe.duration_s),
        "probe_directions": int(settings.probe.n_directions),
        "probe_steps": int(settings.probe_steps),
    }}
    out = Path(args.output)
    nc = out / "reaching.nc"
    if not args.force and _holds_config(nc, config):
        print(f"{nc} already holds this study; --force recomputes it")
        ds = read_dataset(nc)
    else:
        ds, _ = study(
            params, state0, schedule, settings,
            control=build_control(cfg, params),
            front_arc_position_m=activation_front(schedule, probe_times),
            progress=not args.no_progress,
        )
        write_dataset(ds, nc, config)
    summary = reaching_summary(ds)
    write_text_atomic(out / "reaching_summary.json", json.dumps(summary, indent=2))
    splot.figure1(ds, out / "fig1_probe.png")
    splot.figure2(ds, out / "fig2_ellipses.png")
    splot.figure3(ds, out / "fig3_size_shape_orientation.png")
    splot.animate_ellipses(ds, out / "reaching_ellipses.gif")
    print(f"wrote {nc}, reaching_summary.json, fig1_probe.png, fig2_ellipses.png, "
          f"fig3_size_shape_orientation.png, reaching_ellipses.gif into {out}")
    return EXIT_OK


# --------------------------------------------------------------------------- registry and entry


#: Every subcommand, in the order ``octoarm --help`` lists them.
COMMANDS: tuple[Command, ...] = (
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
)


#: Where compiled kernels are kept between runs (JAX persistent compilation cache).
DEFAULT_COMPILE_CACHE = Path.home() / ".cache" / "octoarm" / "jax"


def enable_compile_cache(folder: str) -> None:
    """Keep compiled kernels in ``folder`` so a later run skips compilation ('none': off)."""
    if folder.lower() == "none":
        return
    import jax

    Path(folder).mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", folder)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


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
