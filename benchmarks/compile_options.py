"""XLA CPU's loop emitters against its MLIR fusion emitters on octoarm's two main kernels.

Run: ``.venv/bin/python benchmarks/compile_options.py [--rounds 2] [--probe-times 20]``
(after ``bench_probes.py``, whose saved reach states, ``results/probe_states.npz``, it probes).

octoarm compiles every kernel with ``octoarm.runtime.XLA_OPTIONS``
(``xla_cpu_use_fusion_emitters = False``). Each round runs two fresh processes in turns, one
with those options and one with them removed (XLA's default, the fusion emitters), both with
one CPU device per core as the command line sets up, and measures in each:

1. the default reach (tapered arm N = 20, bent posture, wave, 1.5 s, output every 5 ms): the
   XLA compilation of the simulation kernel (``jit(_advance)``, from JAX's compile log), the
   first call, the second call and its accepted and rejected steps (so the cost per step
   attempt, which does not depend on how many steps rounding leads the reach to take);
2. the reaching probe kernel (``jit(_probe_times)``) on ``--probe-times`` saved states of the
   reach, every site, the default probes: its compilation, the first and second call;
3. the two emitters' trajectories over the reach's first 0.15 s, before the reach amplifies
   rounding (docs/model.md): the largest position difference (m).

Prints the machine, the load and a Markdown table; writes ``results/compile_options.json``.
The suite never runs this.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _baseline import ROOT, load, machine

HERE = Path(__file__).resolve()
RESULTS = HERE.with_name("results")
STATES = RESULTS / "probe_states.npz"
COMPILED = re.compile(r"Finished XLA compilation of (.*?) in ([0-9.e+-]+) s")
EARLY_S = 0.15  # the reach is not sensitive before about 0.2 s (issue 22)


def _measure(variant: str, probe_times: int, early_out: str) -> dict:
    """In this process: the figures above with ``variant`` "loop" (octoarm's options) or
    "fusion" (the options removed before any kernel is defined)."""
    import octoarm.runtime as runtime

    if variant == "fusion":
        runtime.XLA_OPTIONS.pop("xla_cpu_use_fusion_emitters")
        runtime.RUN_FEW_TIMES.pop("xla_cpu_use_fusion_emitters")
    import jax
    import numpy as np

    import octoarm

    octoarm.enable_x64()
    octoarm.use_all_cpu_cores()
    compiles: dict[str, float] = {}

    class Log(logging.Handler):
        def emit(self, record):
            if m := COMPILED.search(record.getMessage()):
                compiles[m.group(1)] = compiles.get(m.group(1), 0.0) + float(m.group(2))

    jax.config.update("jax_log_compiles", True)
    logger = logging.getLogger("jax")
    logger.addHandler(Log())
    logger.propagate = False

    from octoarm.io.config import build_control, build_run, packaged_config, parse_config
    from octoarm.model.posture import ArmState
    from octoarm.stiffness.interface import OctopusArmModel
    from octoarm.stiffness.probe import ProbeSettings, measure_stiffness

    cfg = parse_config(packaged_config("reaching"))
    params, state0, schedule, _ = build_run(cfg)
    control = build_control(cfg, params)
    out: dict = {"variant": variant, "load_before": os.getloadavg()[0]}

    early = octoarm.simulate(params, state0, schedule, np.arange(0.0, EARLY_S + 1e-9, 0.005),
                             control=control, progress=False)
    np.save(early_out, np.asarray(early.positions))
    times = np.arange(0.0, 1.5 + 1e-9, 0.005)
    walls = []
    for _ in range(2):
        t0 = time.perf_counter()
        reach = octoarm.simulate(params, state0, schedule, times, control=control,
                                 progress=False)
        walls.append(time.perf_counter() - t0)
    attempts = reach.n_accepted_steps + reach.n_rejected_steps
    out.update(advance_compile_s=compiles.get("jit(_advance)"), reach_first_s=walls[0],
               reach_second_s=walls[1], reach_accepted=int(reach.n_accepted_steps),
               reach_rejected=int(reach.n_rejected_steps),
               us_per_attempt=walls[1] / attempts * 1e6)

    d = np.load(STATES)
    idx = np.linspace(0, len(d["times"]) - 1, probe_times).astype(int)
    states = ArmState(jax.numpy.asarray(d["positions"][idx]),
                      jax.numpy.asarray(d["velocities"][idx]))
    acts = jax.numpy.asarray(d["activations"][idx])
    model = OctopusArmModel(params)
    sites = np.arange(model.n_sites)
    walls = []
    for _ in range(2):
        t0 = time.perf_counter()
        K = np.asarray(measure_stiffness(model, states, acts, sites, ProbeSettings(),
                                         progress=False).K)
        walls.append(time.perf_counter() - t0)
    out.update(probe_compile_s=compiles.get("jit(_probe_times)"), probe_first_s=walls[0],
               probe_second_s=walls[1], probe_times=probe_times,
               probe_s_per_time=walls[1] / probe_times, K_abs_max=float(np.abs(K).max()),
               load_after=os.getloadavg()[0])
    return out


def _run(variant: str, probe_times: int, early_out: str) -> dict:
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src"))
    env.pop("XLA_FLAGS", None)
    proc = subprocess.run(
        [sys.executable, str(HERE), "--measure", variant, "--probe-times", str(probe_times),
         "--early-out", early_out], env=env, cwd=HERE.parent, capture_output=True, text=True)
    if proc.returncode:
        raise SystemExit(f"{variant} failed: {proc.stderr[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=2, help="rounds of the two variants in turns")
    ap.add_argument("--probe-times", type=int, default=20, help="probe times of the probe row")
    ap.add_argument("--measure", choices=("loop", "fusion"), help=argparse.SUPPRESS)
    ap.add_argument("--early-out", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.measure:
        print(json.dumps(_measure(args.measure, args.probe_times, args.early_out)))
        return
    if not STATES.is_file():
        raise SystemExit(f"{STATES} is missing: run benchmarks/bench_probes.py first")
    import numpy as np

    print(machine(), "|", load())
    runs: dict[str, list[dict]] = {"loop": [], "fusion": []}
    with tempfile.TemporaryDirectory() as tmp:
        early = {}
        for r in range(args.rounds):
            for variant in ("fusion", "loop"):
                early[variant] = str(Path(tmp) / f"{variant}.npy")
                runs[variant].append(_run(variant, args.probe_times, early[variant]))
                print(f"round {r + 1} {variant}: {runs[variant][-1]}", flush=True)
        diff = float(np.abs(np.load(early["loop"]) - np.load(early["fusion"])).max())
    rows = [
        ("simulation kernel compilation, jit(_advance) (s)", "advance_compile_s"),
        ("default reach, first call (s)", "reach_first_s"),
        ("default reach, second call (s)", "reach_second_s"),
        ("default reach, us per step attempt", "us_per_attempt"),
        ("probe kernel compilation, jit(_probe_times) (s)", "probe_compile_s"),
        (f"probe map of {args.probe_times} times, first call (s)", "probe_first_s"),
        (f"probe map of {args.probe_times} times, second call (s)", "probe_second_s"),
    ]
    summary = {}
    print(f"\n| quantity (median of {args.rounds}) | fusion emitters (XLA default) | "
          "loop emitters (octoarm) | ratio |")
    print("|---|---|---|---|")
    for label, key in rows:
        f, lo = (statistics.median(r[key] for r in runs[v] if r[key] is not None)
                 for v in ("fusion", "loop"))
        summary[key] = {"fusion": f, "loop": lo, "ratio": f / lo if f and lo else None}
        print(f"| {label} | {f:.3g} | {lo:.3g} | {f / lo:.2f}x |")
    print(f"| reach steps (accepted + rejected) | "
          f"{runs['fusion'][0]['reach_accepted']} + {runs['fusion'][0]['reach_rejected']} | "
          f"{runs['loop'][0]['reach_accepted']} + {runs['loop'][0]['reach_rejected']} | |")
    print(f"| largest position difference over the first {EARLY_S} s (m) | | {diff:.2g} | |")
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "compile_options.json").write_text(json.dumps({
        "machine": machine(), "load_end": load(), "rounds": runs, "summary": summary,
        "early_position_difference_m": diff, "early_s": EARLY_S}, indent=2))


if __name__ == "__main__":
    main()
