"""How fast do small differences grow along the default reach, where, and is it the model or the solver?

    python scripts/reach_sensitivity.py [--output-dt 0.001] [--quick]

Simulates the default reach (the packaged reaching configuration) three times: at the study's
tolerance (rtol 1e-6), at rtol 1e-8, and at rtol 1e-8 from a state whose tip nodes are moved
1e-9 m. Along the first two it computes the finite-time Lyapunov exponents of the tangent
linear model (:mod:`octoarm.sim.sensitivity`); it compares them (if they agree, the growth is
the model's, not the solver's), and compares the actual difference of the twin runs with the
tangent model's prediction. Writes ``docs/images/reach_sensitivity.png`` and
``docs/data/reach_sensitivity.json`` (``--out DIR`` elsewhere). ``--quick``: a 0.6 s reach.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--output-dt", type=float, default=0.001, help="output interval (s)")
    ap.add_argument("--quick", action="store_true", help="0.6 s of the reach only")
    ap.add_argument("--out", type=Path, default=None, help="folder for the figure and JSON")
    args = ap.parse_args(argv)

    import octoarm

    octoarm.enable_x64()
    from octoarm.io.config import build_run, packaged_config, parse_config
    from octoarm.model.posture import ArmState
    from octoarm.plot._style import save_figure
    from octoarm.plot.sensitivity import growth_figure
    from octoarm.sim.sensitivity import tangent_propagators, trajectory_growth
    from octoarm.sim.simulate import POSITION_ATOL_M, VELOCITY_ATOL_M_S, default_control, simulate

    cfg = parse_config(packaged_config("reaching"))
    params, state0, schedule, _ = build_run(cfg)
    end = 0.6 if args.quick else float(cfg.simulation.duration_s)
    times = np.round(np.arange(0.0, end + args.output_dt / 2, args.output_dt), 12)
    report: dict = dict(load_start="%.2f %.2f %.2f" % os.getloadavg(), cores=os.cpu_count(),
                        output_dt_s=args.output_dt, duration_s=end)

    def run(state, rtol):
        t0 = time.perf_counter()
        traj = simulate(params, state, schedule, times, control=default_control(params, rtol=rtol),
                        progress=True)
        print(f"reach rtol {rtol:g}: {time.perf_counter() - t0:.1f} s", flush=True)
        return traj

    a = run(state0, float(cfg.simulation.rtol))
    b = run(state0, 1e-8)
    kick = np.zeros(state0.positions.shape)
    kick[-1, :, 1] = 1e-9  # both tip nodes 1 nm along y
    c = run(ArmState(state0.positions + kick, state0.velocities), 1e-8)

    t0 = time.perf_counter()
    ga = trajectory_growth(params, a)
    report["growth_wall_s"] = time.perf_counter() - t0
    mid = lambda x: 0.5 * (np.asarray(x)[1:] + np.asarray(x)[:-1])  # noqa: E731
    along_b = tangent_propagators(params, mid(b.positions), mid(b.velocities),
                                  mid(b.activations), np.diff(times))
    gb = trajectory_growth(params, b, propagators=along_b)

    # the tangent model's prediction of the twin difference, in the weighted norm
    n = kick.size
    w = np.concatenate([np.full(n, POSITION_ATOL_M), np.full(n, VELOCITY_ATOL_M_S)])
    props, _, free = along_b
    d = (np.concatenate([kick.ravel(), np.zeros(n)]) / w)[free]
    predicted = [np.linalg.norm(d)]
    for m in props:
        d = m @ d
        predicted.append(np.linalg.norm(d))
    flat = lambda tr: np.concatenate([np.asarray(tr.positions).reshape(len(times), -1),  # noqa: E731
                                      np.asarray(tr.velocities).reshape(len(times), -1)], axis=1)
    actual = np.linalg.norm(((flat(c) - flat(b)) / w)[:, free], axis=1)
    tip = np.linalg.norm(np.asarray(c.positions)[:, -1] - np.asarray(b.positions)[:, -1], axis=(1, 2))
    tip_ab = np.linalg.norm(np.asarray(a.positions)[:, -1] - np.asarray(b.positions)[:, -1],
                            axis=(1, 2))

    lead_a, lead_b = ga.ftle_per_s[:, 0], gb.ftle_per_s[:, 0]
    window = max(1, int(round(0.02 / args.output_dt)))
    smooth = np.convolve(gb.local_rate_per_s[:, 0], np.ones(window) / window, mode="same")
    arc = np.asarray(params.rest_arc_positions)
    positive = smooth > 0
    report.update(
        steps_rtol_1e6=a.n_accepted_steps, steps_rtol_1e8=b.n_accepted_steps,
        ftle_final_per_s=dict(rtol_1e6=float(lead_a[-1]), rtol_1e8=float(lead_b[-1])),
        ftle_max_abs_difference_per_s=float(np.abs(lead_a - lead_b).max()),
        ftle_max_per_s=float(lead_b.max()), ftle_max_time_s=float(gb.times_s[lead_b.argmax()]),
        leading_rate_20ms_max_per_s=float(smooth.max()),
        leading_rate_20ms_max_time_s=float(gb.times_s[smooth.argmax()]),
        leading_rate_positive_fraction_of_time=float(positive.mean()),
        leading_rate_positive_from_to_s=[float(gb.times_s[positive].min()) if positive.any() else None,
                                         float(gb.times_s[positive].max()) if positive.any() else None],
        leading_share_arc_mean_m=float((gb.leading_share @ arc).mean()),
        leading_share_arc_when_positive_m=float((gb.leading_share[positive] @ arc).mean())
        if positive.any() else None,
        twin_kick_m=1e-9,
        twin_max_growth_actual=float(actual.max() / actual[0]),
        twin_max_growth_predicted=float(max(predicted) / predicted[0]),
        twin_time_of_max_s=float(times[actual.argmax()]),
        twin_tip_max_m=float(tip.max()), twin_tip_end_m=float(tip[-1]),
        tip_rtol_1e6_vs_1e8_max_m=float(tip_ab.max()),
        tip_rtol_1e6_vs_1e8_time_of_max_s=float(times[tip_ab.argmax()]),
        tip_rtol_1e6_vs_1e8_end_m=float(tip_ab[-1]),
        load_end="%.2f %.2f %.2f" % os.getloadavg(),
    )
    out = args.out or ROOT / "docs"
    img = out / "images" if args.out is None else out
    data = out / "data" if args.out is None else out
    img.mkdir(parents=True, exist_ok=True)
    data.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(data / ("reach_sensitivity_quick.npz" if args.quick else "reach_sensitivity.npz"),
                        times_s=gb.times_s, local_rate_per_s=gb.local_rate_per_s,
                        ftle_per_s=gb.ftle_per_s, leading_share=gb.leading_share,
                        max_real_eigenvalue_per_s=gb.max_real_eigenvalue_per_s,
                        ftle_rtol_1e6_per_s=ga.ftle_per_s, output_times_s=times,
                        twin_actual=actual, twin_predicted=np.asarray(predicted), arc_m=arc)
    fig = growth_figure(gb, arc, twin=(times, actual, np.asarray(predicted)))
    save_figure(fig, img / ("reach_sensitivity_quick.png" if args.quick else "reach_sensitivity.png"))
    path = data / ("reach_sensitivity_quick.json" if args.quick else "reach_sensitivity.json")
    path.write_text(json.dumps(report, indent=2) + "\n")
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
