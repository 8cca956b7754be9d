"""`octoarm reproduce` and `reproduce --quick` on an empty compile cache: current code against a
baseline commit, in the same run (issue 19's targets: under 2 min and under 30 s).

Run: ``.venv/bin/python benchmarks/bench_reproduce.py [--baseline COMMIT] [--rounds 1]
[--no-full] [--no-quick]``.

Each run is the command line in a fresh process with its own empty compile cache and output
folder (so nothing is reused), the two studies' processes as ``octoarm reproduce`` starts them;
the baseline's ``src/`` is unpacked with ``git archive`` (``_baseline.py``; default
``BASELINE_COMMIT``, main before issue 19). With several rounds the codes alternate, so a change
of the machine's speed falls on both. Prints wall and CPU seconds per run, each study's wall
time, the load before each run, and the medians' ratio; writes ``results/reproduce.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _baseline import BASELINE_COMMIT, ROOT, baseline_source, load, machine


def run_once(src: Path | None, quick: bool) -> dict:
    """One ``octoarm reproduce`` in a fresh process: wall and CPU seconds, per-study seconds."""
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    if src is not None:
        env["PYTHONPATH"] = str(src)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "out"
        cmd = [sys.executable, "-c", "import sys; from octoarm.cli import main; "
               "sys.exit(main(sys.argv[1:]))", "--compile-cache", str(Path(tmp) / "cache"),
               "reproduce", "--no-progress", "-o", str(out)] + (["--quick"] if quick else [])
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        loaded = load()
        start = time.perf_counter()
        run = subprocess.run(cmd, env=env, cwd=ROOT, capture_output=True, text=True)
        wall = time.perf_counter() - start
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        if run.returncode:
            raise SystemExit(f"reproduce failed ({run.returncode}): {run.stderr[-2000:]}")
        studies = json.loads((out / "reproduce_summary.json").read_text())["wall_s"]
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {"wall_s": wall, "cpu_s": cpu, "studies_s": studies, "load_before": loaded}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", default=BASELINE_COMMIT, metavar="COMMIT")
    parser.add_argument("--rounds", type=int, default=1, help="runs per code and mode")
    parser.add_argument("--no-full", action="store_true", help="skip the full reproduction")
    parser.add_argument("--no-quick", action="store_true", help="skip reproduce --quick")
    args = parser.parse_args()
    print(f"{machine()}; {load()}")
    codes = {"current": None, args.baseline: baseline_source(args.baseline)}
    modes = [m for m, skip in (("full", args.no_full), ("quick", args.no_quick)) if not skip]
    results: dict = {m: {c: [] for c in codes} for m in modes}
    for mode in modes:
        for _ in range(args.rounds):
            for code, src in codes.items():
                r = run_once(src, mode == "quick")
                results[mode][code].append(r)
                studies = ", ".join(f"{k} {v:.1f}" for k, v in r["studies_s"].items())
                print(f"{mode:5s} {code:8s} wall {r['wall_s']:6.1f} s  cpu {r['cpu_s']:6.1f} s  "
                      f"({r['load_before']} before; studies s: {studies})", flush=True)
    print("\n| reproduce, empty compile cache | " + " | ".join(codes) + " | ratio |")
    print("|---|" + "---|" * (len(codes) + 1))
    for mode in modes:
        med = {c: statistics.median(r["wall_s"] for r in results[mode][c]) for c in codes}
        cells = " | ".join(f"{med[c]:.1f} s" for c in codes)
        print(f"| {mode} (target {'120' if mode == 'full' else '30'} s) | {cells} | "
              f"{med[args.baseline] / med['current']:.2f}x |")
    out = ROOT / "benchmarks" / "results" / "reproduce.json"
    out.write_text(json.dumps({"machine": machine(), "baseline": args.baseline,
                               "load_after": load(), "runs": results}, indent=2))
    print(f"\nwrote {out}")


if __name__ == "__main__":
    main()
