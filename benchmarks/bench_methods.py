"""The adaptive integrator's methods on the default reach: Rodas4 against Rodas5P, in turns.

Run: ``.venv/bin/python benchmarks/bench_methods.py [--rtol 1e-6 1e-8] [--rounds 2]``.

For each rtol, both methods (``[simulation] method``, :data:`octoarm.sim.integrators.METHODS`)
integrate the default reach (``configs/reaching.toml``, 1.5 s) in one process, each compiled
first, then timed ``--rounds`` times in turns. Each prints its accepted and rejected steps and
its largest position error at t <= 0.2 s (before the reach becomes sensitive to rounding,
issue 22) against a Rodas4 run at rtol 1e-10. Writes ``results/methods.json``.
"""

from __future__ import annotations

import argparse
import copy
import json
import time
from pathlib import Path

import numpy as np

from _baseline import load, machine, reaching_config, setup_octoarm

RESULTS = Path(__file__).resolve().parent / "results"
EARLY_S = 0.2


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--rtol", type=float, nargs="+", default=[1e-6, 1e-8])
    ap.add_argument("--rounds", type=int, default=2)
    args = ap.parse_args(argv)
    setup_octoarm()
    from octoarm.io.config import build_control, build_run, parse_config
    from octoarm.sim.simulate import simulate

    def run(method: str, rtol: float):
        raw = copy.deepcopy(reaching_config())
        raw.setdefault("simulation", {}).update(method=method, rtol=rtol)
        cfg = parse_config(raw)
        params, state0, schedule, times = build_run(cfg)
        control = build_control(cfg, params)
        return lambda: simulate(params, state0, schedule, times, control=control, progress=False)

    print(machine(), load())
    reference = run("rodas4", 1e-10)()
    early = np.asarray(reference.times) <= EARLY_S + 1e-12
    ref_pos = np.asarray(reference.positions)[early]
    rows = []
    for rtol in args.rtol:
        calls = {m: run(m, rtol) for m in ("rodas4", "rodas5p")}
        walls = {m: [] for m in calls}
        trajs = {m: calls[m]() for m in calls}  # compiles
        for _ in range(args.rounds):
            for m, call in calls.items():
                t0 = time.perf_counter()
                trajs[m] = call()
                walls[m].append(time.perf_counter() - t0)
        for m, traj in trajs.items():
            err = float(np.abs(np.asarray(traj.positions)[early] - ref_pos).max())
            row = dict(method=m, rtol=rtol, walls_s=walls[m], median_s=float(np.median(walls[m])),
                       accepted=traj.n_accepted_steps, rejected=traj.n_rejected_steps,
                       position_error_t_le_0_2_m=err, load=load())
            rows.append(row)
            print(f"rtol {rtol:g} {m:8s} {row['median_s']:6.2f} s (rounds {', '.join(f'{w:.2f}' for w in walls[m])}) "
                  f"steps {row['accepted']} + {row['rejected']}, position error at t <= {EARLY_S} s "
                  f"{err:.2e} m ({row['load']})", flush=True)
        r4, r5 = (np.median(walls[m]) for m in ("rodas4", "rodas5p"))
        print(f"rtol {rtol:g}: Rodas5P / Rodas4 time {r5 / r4:.2f}")
    print("\n| rtol | method | median s | steps accepted + rejected | position error t <= 0.2 s (m) |")
    print("|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['rtol']:g} | {r['method']} | {r['median_s']:.2f} | {r['accepted']} + {r['rejected']} "
              f"| {r['position_error_t_le_0_2_m']:.2e} |")
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "methods.json").write_text(json.dumps(dict(machine=machine(), rows=rows), indent=1))


if __name__ == "__main__":
    main()
