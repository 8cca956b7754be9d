"""One impedance-controlled reach: the tip's tangential stiffness held at a target (issue 17, 3).

    .venv/bin/python scripts/impedance_motion.py [FIGURE.png] [NUMBERS.json] [--slow]

Defaults: docs/images/impedance_motion.png and docs/data/impedance_motion.json.

The arm of configs/design-*.toml (4 segments, 48 mm, 12 -> 6 mm, gravity on) is held bent by
a dorsal bias (ventral 0.15, dorsal 0.45, transverse 0.3); a sigmoid wave (tau 20 ms) travels
base to tip in 0.4 s from t = 0.05 s, taking every segment to a co-contraction of 0.5: the
arm unrolls and straightens, and the tip's tangential stiffness rises about fourfold. The
modulated reach multiplies every activation by a common gain g(t)
(octoarm.sim.schedules.CoContractionGain), designed quasi-statically at knots every 20 ms
(octoarm.stiffness.motion.quasi_static_gains) so that the tip's tangential stiffness stays at
TARGET_N_M. Both reaches are simulated (Rodas4, rtol 1e-6); the achieved stiffness along them
is the exact relaxed limit at the simulated states (stiffness_along), checked at three times by
the independent 16-direction probe (1e-4 N, 1 s interval from the moving state, activation
held). Then one correction pass: g <- g m* / m_achieved at the knots, rerun. ``--slow`` also
runs the reach at half the speed (the wave in 0.8 s), to show how the quasi-static miss scales.
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp
import numpy as np

from octoarm.model.equilibrium import solve_equilibrium
from octoarm.model.forces import muscle_state
from octoarm.model.params import StaticPressureLoad, tapered_arm
from octoarm.model.posture import ArmState, straight_state
from octoarm.sim.schedules import CoContractionGain, SigmoidProfile
from octoarm.sim.simulate import simulate
from octoarm.stiffness.interface import OctopusArmModel
from octoarm.stiffness.motion import (
    StiffnessMeasure,
    quasi_static_gains,
    stiffness_along,
)
from octoarm.stiffness.probe import ProbeSettings, measure_stiffness

N = 4
SITE = 3  # the tip boundary
MEASURE = StiffnessMeasure.TANGENTIAL
TARGET_N_M = 40.0  # held through the reach (the unmodulated reach: 26 -> 114 N/m)
START = (0.15, 0.45, 0.30)  # ventral, dorsal, transverse: held bent
END = (0.5, 0.5, 0.5)
T0_S, TAU_S, TRAVEL_S = 0.05, 0.02, 0.4
KNOT_DT_S, OUTPUT_DT_S = 0.02, 0.01
PROBE_TIMES_S = (0.2, 0.36, 0.8)
PROBE = ProbeSettings(force_n=1e-4, interval_s=1.0)


def groups(v, d, t):
    return np.concatenate([np.full(N, v), np.full(N, d), np.full(N + 1, t)])


def reach_schedule(params, slow):
    """The wave from START to END, every time scaled by ``slow``: a SigmoidProfile, per muscle
    delayed by its arc position."""
    s_b = np.asarray(params.rest_arc_positions)
    s_mid = 0.5 * (s_b[:-1] + s_b[1:])
    arc = np.concatenate([s_mid, s_mid, s_b])
    a0, a1 = groups(*START), groups(*END)
    return SigmoidProfile(jnp.asarray(a0), jnp.asarray(a1 - a0),
                          jnp.asarray(slow * (T0_S + arc / s_b[-1] * TRAVEL_S)),
                          jnp.full(arc.size, slow * TAU_S))


def one_speed(params, slow: float, *, correct: bool, probe: bool, identity: bool):
    """The reach slowed by ``slow`` (every time of the schedule and the knots times it)."""
    travel_s = slow * TRAVEL_S
    duration = 2.0 * travel_s
    times = np.round(np.arange(0.0, duration + 1e-9, OUTPUT_DT_S), 10)
    knots = np.round(np.arange(0.0, duration + 1e-9, slow * KNOT_DT_S), 10)
    reach = reach_schedule(params, slow)
    a_knots = np.asarray(jax.vmap(reach)(jnp.asarray(knots)))
    held0 = solve_equilibrium(params, jnp.asarray(a_knots[0]), straight_state(params).positions)
    rec: dict = {"slow_factor": slow, "travel_time_s": travel_s, "tau_s": slow * TAU_S,
                 "duration_s": duration}
    clock = time.perf_counter()

    def run(schedule, start_positions):
        p = jnp.asarray(start_positions)
        tr = simulate(params, ArmState(p, jnp.zeros_like(p)), schedule, times, progress=False)
        m = stiffness_along(params, tr.positions, tr.velocities, tr.activations, SITE, MEASURE)
        return tr, m

    tr_plain, m_plain = run(reach, held0.positions)
    rec["unmodulated_s"] = time.perf_counter() - clock
    target_k = np.full(knots.size, TARGET_N_M)
    clock = time.perf_counter()
    qs = quasi_static_gains(params, knots, a_knots, target_k, SITE, MEASURE,
                            np.asarray(held0.positions))
    rec["design_s"] = time.perf_counter() - clock
    clock = time.perf_counter()
    sched = CoContractionGain.build(params, reach, knots, qs.gain)
    tr_mod, m_mod = run(sched, qs.positions[0])
    past = [np.asarray(muscle_state(params, jnp.asarray(p), jnp.zeros_like(jnp.asarray(p)),
                                    jnp.asarray(a)).length) / np.asarray(
                                        params.muscle_optimal_length)
            for p, a in zip(qs.positions, qs.activation)]
    rec["modulated_s"] = time.perf_counter() - clock
    on_knot = np.isin(times, knots)
    idx_knot = np.searchsorted(knots, times[on_knot])
    tip = lambda pos: 0.5 * (np.asarray(pos)[..., -1, 0, :] + np.asarray(pos)[..., -1, 1, :])
    lag_mm = 1e3 * np.linalg.norm(tip(tr_mod.positions)[on_knot] - tip(qs.positions)[idx_knot],
                                  axis=-1)
    err = m_mod / TARGET_N_M - 1.0
    moving = times <= slow * (T0_S + TRAVEL_S + 5 * TAU_S)
    rec.update({
        "times_s": times.tolist(), "knots_s": knots.tolist(), "gain": qs.gain.tolist(),
        "gain_at_bound": qs.at_bound.tolist(), "design_evaluations": int(qs.evaluations.sum()),
        "design_relative_error_max": float(np.max(np.abs(qs.relative_error))),
        "design_muscles_past_optimal_length": [int(np.sum(lam > 1.0)) for lam in past],
        "design_muscle_length_nearest_onset": [float(lam[np.argmin(np.abs(lam - 1))])
                                               for lam in past],
        "target_n_m": TARGET_N_M,
        "unmodulated_n_m": m_plain.tolist(), "modulated_n_m": m_mod.tolist(),
        "modulated_relative_error": err.tolist(),
        "modulated_error_max_moving": float(np.max(np.abs(err[moving]))),
        "modulated_error_rms_moving": float(np.sqrt(np.mean(err[moving] ** 2))),
        "modulated_error_end": float(err[-1]),
        "unmodulated_error_max_moving": float(np.max(np.abs(m_plain[moving] / TARGET_N_M - 1))),
        "lag_times_s": times[on_knot].tolist(), "tip_lag_mm": lag_mm.tolist(),
        "tip_lag_mm_max": float(lag_mm.max()),
        "tip_path_difference_mm_max": float(1e3 * np.max(np.linalg.norm(
            tip(tr_mod.positions) - tip(tr_plain.positions), axis=-1))),
        "max_speed_m_s": float(np.max(np.abs(np.asarray(tr_mod.velocities)))),
        "max_area_error": tr_mod.max_area_error,
        "positions_unmodulated": np.asarray(tr_plain.positions)[::10].tolist(),
        "positions_modulated": np.asarray(tr_mod.positions)[::10].tolist(),
    })
    if identity:
        tr_id, m_id = run(CoContractionGain.build(params, reach, knots, np.ones(knots.size)),
                          held0.positions)
        rec["identity_gain_position_difference_m"] = float(np.max(np.abs(
            np.asarray(tr_id.positions) - np.asarray(tr_plain.positions))))
        rec["identity_gain_stiffness_difference_rel"] = float(np.max(np.abs(m_id / m_plain - 1)))
    if correct:
        m_at_knots = m_mod[np.searchsorted(times, knots)]
        g2 = np.minimum(qs.gain * TARGET_N_M / m_at_knots, 1.0 / a_knots.max(axis=1))
        _, m_c = run(CoContractionGain.build(params, reach, knots, g2), qs.positions[0])
        err_c = m_c / TARGET_N_M - 1.0
        rec.update({"corrected_gain": g2.tolist(), "corrected_n_m": m_c.tolist(),
                    "corrected_error_max_moving": float(np.max(np.abs(err_c[moving]))),
                    "corrected_error_rms_moving": float(np.sqrt(np.mean(err_c[moving] ** 2))),
                    "corrected_error_end": float(err_c[-1])})
    if probe:
        clock = time.perf_counter()
        model = OctopusArmModel(params)
        checks = []
        for t in PROBE_TIMES_S:
            i = int(np.argmin(np.abs(times - t)))
            k = int(np.argmin(np.abs(knots - t)))
            field = measure_stiffness(model, ArmState(tr_mod.positions[i:i + 1],
                                                      tr_mod.velocities[i:i + 1]),
                                      tr_mod.activations[i:i + 1], [SITE], PROBE, progress=False)
            kp = np.asarray(field.K[0, 0])
            # the probe's arm settles at the held equilibrium: compare along its tangent there
            tangent = np.asarray(OctopusArmModel(params).site_tangent(
                ArmState(jnp.asarray(qs.positions[k]), jnp.zeros_like(jnp.asarray(
                    qs.positions[k]))), SITE))
            checks.append({"time_s": float(times[i]), "probe_n_m": float(tangent @ kp @ tangent),
                           "quasi_static_design_n_m": float(qs.achieved[k]),
                           "exact_instantaneous_n_m": float(m_mod[i]),
                           "probe_K_translational": kp.tolist()})
        rec["probe_checks"] = checks
        rec["probe_settings"] = {"force_n": PROBE.force_n, "interval_s": PROBE.interval_s}
        rec["probe_s"] = time.perf_counter() - clock
    return rec


def figure(recs, path):
    import matplotlib

    matplotlib.use("Agg")
    from octoarm.plot._style import new_figure, save_figure

    r = recs[0]
    t = np.asarray(r["times_s"])
    fig = new_figure((11.0, 7.5))
    ax = fig.subplots(2, 2)
    a = ax[0, 0]
    a.plot(t, r["unmodulated_n_m"], color="0.5", label="unmodulated reach")
    a.axhline(TARGET_N_M, color="k", ls="--", label="target")
    a.plot(t, r["modulated_n_m"], color="C0", label="modulated (quasi-static design)")
    if "corrected_n_m" in r:
        a.plot(t, r["corrected_n_m"], color="C2", label="modulated, one correction pass")
    for c in r.get("probe_checks", []):
        a.plot(c["time_s"], c["probe_n_m"], "rx", ms=8)
    a.plot([], [], "rx", label="16-direction probe (1 s, settles)")
    a.set(xlabel="time (s)", ylabel="tip tangential stiffness (N/m)", yscale="log",
          title="exact relaxed limit along the simulated reach")
    a.legend(fontsize=8)
    a = ax[0, 1]
    a.plot(r["knots_s"], r["gain"], "o-", ms=3, color="C0", label="quasi-static gain")
    if "corrected_gain" in r:
        a.plot(r["knots_s"], r["corrected_gain"], "s-", ms=3, color="C2", label="corrected")
    a.set(xlabel="time (s)", ylabel="co-contraction gain g (1)", title="a(t) = g(t) a_reach(t)")
    a.legend(fontsize=8)
    a = ax[1, 0]
    for rr, ls in zip(recs, ("-", ":")):
        lab = f"wave {rr['travel_time_s']:g} s"
        a.plot(np.asarray(rr["times_s"]) / rr["travel_time_s"],
               100 * np.asarray(rr["modulated_relative_error"]), ls, color="C0",
               label=f"stiffness error (%), {lab}")
    a.axhline(0, color="k", lw=0.5)
    a.set(xlabel="time / wave travel time (1)", ylabel="achieved / target - 1 (%)",
          title="where the quasi-static design misses")
    b = a.twinx()
    for rr, ls in zip(recs, ("-", ":")):
        b.plot(np.asarray(rr["lag_times_s"]) / rr["travel_time_s"], rr["tip_lag_mm"], ls,
               color="C3", label=f"tip lag behind q*(a(t)) (mm), wave {rr['travel_time_s']:g} s")
    b.set_ylabel("tip lag (mm)", color="C3")
    h1, l1 = a.get_legend_handles_labels()
    h2, l2 = b.get_legend_handles_labels()
    a.legend(h1 + h2, l1 + l2, fontsize=7)
    a = ax[1, 1]
    for key, color in (("positions_unmodulated", "0.6"), ("positions_modulated", "C0")):
        for pos in np.asarray(r[key]):
            c = 0.5 * (pos[:, 0] + pos[:, 1])
            a.plot(1e3 * c[:, 0], 1e3 * c[:, 1], "-", color=color, lw=1)
    a.plot([], [], color="0.6", label="unmodulated")
    a.plot([], [], color="C0", label="modulated")
    a.set(xlabel="x (mm)", ylabel="y (mm)", aspect="equal", title="centreline every 0.1 s (the two paths within 0.2 mm)")
    a.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)


def main(argv):
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("figure", nargs="?", type=Path,
                        default=Path("docs/images/impedance_motion.png"), help="the PNG to write")
    parser.add_argument("numbers", nargs="?", type=Path,
                        default=Path("docs/data/impedance_motion.json"), help="the JSON to write")
    parser.add_argument("--slow", action="store_true",
                        help="also run the reach at half the speed")
    args = parser.parse_args(argv)
    slow, fig_path, json_path = args.slow, args.figure, args.numbers
    load = os.getloadavg()
    clock = time.perf_counter()
    # the probe checks fit the with-external static force, as when docs/data/impedance_motion.json
    # was measured (the default became configuration-only in issue 16)
    params = tapered_arm(N, length_m=0.048, width_base_m=0.012, width_tip_m=0.006, gravity=9.81,
                         static_pressure_load=StaticPressureLoad.WITH_EXTERNAL)
    recs = [one_speed(params, 1.0, correct=True, probe=True, identity=True)]
    if slow:
        recs.append(one_speed(params, 2.0, correct=False, probe=False, identity=False))
    figure(recs, fig_path)
    slim = [{k: v for k, v in r.items() if not k.startswith("positions")} for r in recs]
    out = {"site": SITE, "measure": MEASURE.value, "units": MEASURE.units,
           "start_activation": START, "end_activation": END, "t0_s": T0_S, "tau_s": TAU_S,
           "runs": slim, "wall_s": time.perf_counter() - clock,
           "load_average_at_start": load, "load_average_at_end": os.getloadavg()}
    json_path.parent.mkdir(parents=True, exist_ok=True)
    json_path.write_text(json.dumps(out, indent=1))
    for r in slim:
        keys = [k for k in r if k.endswith(("_max_moving", "_rms_moving", "_end", "_max",
                                            "difference_m", "difference_rel", "_s"))
                and not isinstance(r[k], list)]
        print({k: r[k] for k in keys})
        for c in r.get("probe_checks", []):
            print({k: v for k, v in c.items() if k != "probe_K_translational"})
    print(f"wall {out['wall_s']:.1f} s, load {load} -> {out['load_average_at_end']}")


if __name__ == "__main__":
    main(sys.argv[1:])
