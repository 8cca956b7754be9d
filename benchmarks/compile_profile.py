"""Where `octoarm reproduce` spends its compilation: XLA compile seconds per study and kernel.

Run: ``.venv/bin/python benchmarks/compile_profile.py [--quick] [--baseline COMMIT]``.

Runs ``octoarm reproduce --workers 1`` (every study in one process, one after the other, so
that each compilation is charged to the study that caused it) on an empty compile cache with
JAX's compile log on (``JAX_LOG_COMPILES=1``), and sums the log's "Finished XLA compilation"
and "Finished tracing" seconds per study and per kernel. With ``--baseline COMMIT`` the same
run follows on that commit's ``src/`` (``git archive``) in the same invocation, for a ratio.
Prints the machine, the load and a Markdown table; writes ``results/compile_profile.json``.
The suite never runs this.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _baseline import ROOT, baseline_source, load, machine

STUDY = re.compile(r"^\[\d+/\d+\] (\w+) \.\.\.")
COMPILED = re.compile(r"Finished XLA compilation of (.*?) in ([0-9.e+-]+) s")
TRACED = re.compile(r"Finished tracing (.*?) for jit in ([0-9.e+-]+) s")


def profile(src: Path | None, quick: bool) -> dict:
    """One ``reproduce --workers 1`` run on ``src`` (None: the working tree); its tallies."""
    env = dict(os.environ, JAX_LOG_COMPILES="1")
    if src is not None:
        env["PYTHONPATH"] = str(src)
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-c", "import sys; from octoarm.cli import main; "
               "sys.exit(main(sys.argv[1:]))", "--compile-cache", str(Path(tmp) / "cache"),
               "reproduce", "--workers", "1", "--no-progress", "-o", str(Path(tmp) / "out")]
        if quick:
            cmd.append("--quick")
        start = time.perf_counter()
        run = subprocess.run(cmd, env=env, cwd=ROOT, stdout=subprocess.PIPE,
                             stderr=subprocess.STDOUT, text=True)  # the log and the study lines
        wall = time.perf_counter() - start
    if run.returncode:
        raise SystemExit(f"reproduce failed ({run.returncode}): {run.stdout[-2000:]}")
    study = "setup"
    compile_s = collections.defaultdict(float)
    trace_s = collections.defaultdict(float)
    kernels = collections.defaultdict(lambda: [0, 0.0])
    for line in run.stdout.splitlines():
        if m := STUDY.match(line):
            study = m.group(1)
        elif m := COMPILED.search(line):
            compile_s[study] += float(m.group(2))
            kernel = kernels[f"{study}: {m.group(1)}"]
            kernel[0] += 1
            kernel[1] += float(m.group(2))
        elif m := TRACED.search(line):
            trace_s[study] += float(m.group(2))
    top = sorted(kernels.items(), key=lambda kv: -kv[1][1])[:15]
    return {"wall_s": wall, "compile_s": dict(compile_s), "trace_s": dict(trace_s),
            "compilations": sum(k[0] for k in kernels.values()),
            "top_kernels": [{"kernel": k, "count": c, "compile_s": s} for k, (c, s) in top]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="reproduce --quick")
    parser.add_argument("--baseline", metavar="COMMIT", help="also profile this commit's code")
    args = parser.parse_args()
    print(f"{machine()}; {load()}")
    runs = {"current": profile(None, args.quick)}
    print(f"current done; {load()}")
    if args.baseline:
        runs[args.baseline] = profile(baseline_source(args.baseline), args.quick)
        print(f"{args.baseline} done; {load()}")
    names = list(runs)
    studies = sorted({s for r in runs.values() for s in r["compile_s"]})
    print("\n| study | " + " | ".join(f"{n}: compile s / trace s" for n in names) + " |")
    print("|---|" + "---|" * len(names))
    for s in studies:
        cells = [f"{r['compile_s'].get(s, 0):.1f} / {r['trace_s'].get(s, 0):.1f}"
                 for r in runs.values()]
        print(f"| {s} | " + " | ".join(cells) + " |")
    print("| **total** | " + " | ".join(
        f"{sum(r['compile_s'].values()):.1f} / {sum(r['trace_s'].values()):.1f} "
        f"({r['compilations']} compilations, wall {r['wall_s']:.1f} s)" for r in runs.values())
        + " |")
    for name, r in runs.items():
        print(f"\n{name}: largest compilations")
        for k in r["top_kernels"][:10]:
            print(f"  {k['compile_s']:6.2f} s  {k['count']}x  {k['kernel']}")
    out = ROOT / "benchmarks" / "results" / "compile_profile.json"
    out.write_text(json.dumps({"machine": machine(), "load_after": load(), "quick": args.quick,
                               "runs": runs}, indent=2))
    print(f"\nwrote {out}")


if __name__ == "__main__":
    main()
