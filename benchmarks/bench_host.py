"""Host-probe benchmark: the probe cost per (time, site) of each adapter against octoarm's own arm.

Run: ``.venv/bin/python benchmarks/bench_host.py [--mjx] [--workers 2]`` (needs the
``elastica`` and ``mujoco`` extras; ``--mjx`` also the ``mjx`` extra, and ~5 more minutes).

One probe of one (time, site) is the paper's 17 runs (16 pushed, 1 unpushed; the JAX engine
and the host driver share the unpushed run among the sites of a time, so a (time, site)
costs 16 + 1/S runs) of F_ext = 10 mN for dt_probe = 2 ms. The runs are timed alone
(``probe`` / ``probe_host``); the fit and ellipse metrics, the same function for every model,
are timed once apart. In the same run:

1. octoarm's arm (JAX engine, ``probe``): the reaching arm of
   ``configs/reaching.toml`` (N = 20, 16 Rodas4 steps per probe), bent, half activated,
   4 times x 20 sites; first call (compilation) and warm call apart.
2. PyElastica (``octoarm.adapters.pyelastica``): the tapered reach rod of
   ``examples/elastica_reach.py`` (12 elements, 20 PositionVerlet steps of 0.1 ms per probe)
   at 4 states of its reach x 12 sites, serially and on a process pool.
3. MuJoCo (``octoarm.adapters.mujoco``): the two-link arm of
   ``examples/mujoco_two_link.py`` (20 implicitfast steps of 0.1 ms), 4 times x 1 site.
4. A plain-NumPy model (``examples/host_springs.py``, 20 RK4 steps of 0.1 ms), 4 x 2.
5. With ``--mjx``: the two-link arm through MJX (JAX engine), first and warm call, and its K
   against MuJoCo's.

Also the cantilever convergence study of tests/test_adapters_elastica.py carried to
n = 128 elements (relaxed limit by finite differences).

Prints the machine, versions, load and a Markdown table; writes
``benchmarks/results/host.json``.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import json
import math
import multiprocessing
import os
import platform
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import octoarm
from octoarm.model.params import tapered_arm
from octoarm.model.posture import ArmState, BentPosture, bent_state
from octoarm.stiffness.host import host_relaxed_limit, measure_host_stiffness, probe_host
from octoarm.stiffness.interface import OctopusArmModel
from octoarm.stiffness.probe import ProbeSettings, probe, stiffness_field

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "examples"))

PROBE = ProbeSettings(force_n=0.01, interval_s=0.002)
N_TIMES = 4


def _timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def octoarm_arm():
    params = tapered_arm(20, length_m=0.24, width_base_m=0.015, width_tip_m=0.001)
    state = bent_state(params, BentPosture(straight_length_m=0.024, radius_m=0.02,
                                           bend_angle_deg=135.0))
    states = ArmState(jnp.stack([state.positions] * N_TIMES), jnp.stack([state.velocities] * N_TIMES))
    acts = jnp.full((N_TIMES, 3 * 20 + 1), 0.5)
    model = OctopusArmModel(params)
    sites = np.arange(20)

    def go():
        r = probe(model, states, acts, sites, PROBE, progress=False)
        jax.block_until_ready(r.dx)
        return r

    _, first = _timed(go)
    result, warm = _timed(go)
    stiffness_field(result)  # compile the fit once
    _, fit = _timed(lambda: jax.block_until_ready(stiffness_field(result).K))
    n = N_TIMES * len(sites)
    return {"pairs": n, "first_call_s": first, "warm_s": warm, "per_pair_ms": 1e3 * warm / n,
            "fit_s": fit}


def elastica_rod(workers: int):
    import elastica_reach as er

    from octoarm.adapters.pyelastica import ElasticaRod

    rod = ElasticaRod(er.REACH_ROD)
    times = [0.0, 0.3, 0.6, 0.9]
    states, acts = rod.simulate(rod.curled_state(er.activation_at(er.REACH_ROD, 0.0)),
                                lambda t: er.activation_at(er.REACH_ROD, t), times)
    sites = np.arange(rod.n_sites)
    measure_host_stiffness(rod, states[:1], acts[:1], [0], PROBE)  # numba and fit warm-up
    serial, t_serial = _timed(lambda: probe_host(rod, states, acts, sites, PROBE))
    with cf.ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        list(pool.map(abs, range(workers)))  # start the workers
        measure_host_stiffness(rod, states[:1], acts[:1], [0], PROBE, executor=pool)  # warm-up
        par, t_par = _timed(lambda: probe_host(rod, states, acts, sites, PROBE, executor=pool))
    assert np.array_equal(np.asarray(par.dx), np.asarray(serial.dx))
    n = len(times) * len(sites)
    return {"pairs": n, "serial_s": t_serial, "pool_s": t_par, "workers": workers,
            "per_pair_ms": 1e3 * t_serial / n, "per_pair_pool_ms": 1e3 * t_par / n}


def mujoco_arm():
    import mujoco_two_link as mt

    arm = mt.TwoLinkArm(gravity=True)
    q = np.array([0.4, 1.2])
    model, state = arm.model(q)
    n = 4 * N_TIMES
    states, acts = [state] * n, [np.zeros(0)] * n
    measure_host_stiffness(model, states[:1], acts[:1], [0], PROBE)
    result, wall = _timed(lambda: probe_host(model, states, acts, [0], PROBE))
    k = np.asarray(stiffness_field(result).K[0, 0])
    k_exact = arm.hand_stiffness(q)
    return {"pairs": n, "serial_s": wall, "per_pair_ms": 1e3 * wall / n,
            "K_rel_err_vs_closed_form": float(np.abs(k - k_exact).max() / np.abs(k_exact).max()),
            "K": k.tolist()}


def numpy_springs():
    import dataclasses

    import host_springs as hs

    model, state, _ = hs.two_mass_chain(hs.CIRCULATION)
    model = dataclasses.replace(model, step_s=1e-4)
    states, acts = [state] * N_TIMES, [1.0] * N_TIMES
    _, wall = _timed(lambda: probe_host(model, states, acts, [0, 1], PROBE))
    n = 2 * N_TIMES
    return {"pairs": n, "serial_s": wall, "per_pair_ms": 1e3 * wall / n}


def mjx_arm(mujoco_k):
    import mujoco_two_link as mt

    from octoarm.adapters.mjx import MjxState, mjx_model
    from octoarm.stiffness.limits import instantaneous_limit, relaxed_limit

    arm = mt.TwoLinkArm(gravity=True)
    q = np.array([0.4, 1.2])
    model = mjx_model(arm.xml(tuple(arm.springref_for_equilibrium(q))), ("hand",), probe_steps=20)
    states = MjxState(jnp.asarray(np.stack([q] * N_TIMES)), jnp.zeros((N_TIMES, 2)))
    acts = jnp.zeros((N_TIMES, 0))

    def go():
        r = probe(model, states, acts, [0], PROBE, progress=False)
        jax.block_until_ready(r.dx)
        return r

    _, first = _timed(go)
    result, warm = _timed(go)
    k = np.asarray(stiffness_field(result).K[0, 0])
    k_exact = arm.hand_stiffness(q)
    one = MjxState(states.qpos[:1], states.qvel[:1])
    rel, t_rel = _timed(lambda: relaxed_limit(model, one, acts[:1], [0]))
    inst, t_inst = _timed(lambda: instantaneous_limit(model, one, acts[:1], [0]))
    err = lambda a: float(np.abs(np.asarray(a) - k_exact).max() / np.abs(k_exact).max())
    return {"pairs": N_TIMES, "first_call_s": first, "warm_s": warm,
            "per_pair_ms": 1e3 * warm / N_TIMES, "K_rel_err_vs_closed_form": err(k),
            "K_rel_diff_vs_mujoco": float(np.abs(k - mujoco_k).max() / np.abs(mujoco_k).max()),
            "relaxed_limit_first_call_s": t_rel, "relaxed_rel_err": err(rel.stiffness()[0, 0]),
            "instantaneous_first_call_s": t_inst, "instantaneous_rel_err": err(inst.stiffness()[0, 0])}


def cantilever_convergence():
    from octoarm.adapters.pyelastica import SHEAR_FACTOR, ElasticaRod, RodSpec, cantilever_stiffness

    rows = []
    for n in (8, 16, 32, 64, 128):
        spec = RodSpec(n, 1.0, 0.05)
        rod = ElasticaRod(spec)
        rel, wall = _timed(lambda rod=rod, n=n: host_relaxed_limit(
            rod, [rod.straight_state()], [np.zeros(n)], [n - 1]))
        k = np.asarray(rel.stiffness()[0, 0])
        eb, tim, axial = cantilever_stiffness(spec, n)
        dl = spec.element_length_m
        area, inertia = math.pi * 0.05**2, math.pi * 0.05**4 / 4
        refined = 1.0 / ((1.0 - dl / 2) ** 3 / (3 * spec.youngs_modulus_pa * inertia)
                         + 1.0 / (SHEAR_FACTOR * spec.shear_modulus * area))
        rows.append({"n": n, "tip_K_yy": float(k[1, 1]), "rel_err_euler_bernoulli": k[1, 1] / eb - 1,
                     "rel_err_timoshenko": k[1, 1] / tim - 1,
                     "rel_err_clamped_half_element": k[1, 1] / refined - 1,
                     "rel_err_axial": k[0, 0] / axial - 1, "fd_wall_s": wall})
    return rows


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--mjx", action="store_true", help="also the MJX adapter (slow to compile)")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    octoarm.enable_x64()
    load = os.getloadavg()
    print(f"octoarm {octoarm.__version__}, jax {jax.__version__}, numpy {np.__version__}, "
          f"{platform.machine()}, {os.cpu_count()} cores, load average {load[0]:.2f} at the start")
    res = {"load_average_start": load[0], "probe": {"force_n": PROBE.force_n,
                                                   "interval_s": PROBE.interval_s}}
    res["octoarm_arm"] = octoarm_arm()
    res["pyelastica"] = elastica_rod(args.workers)
    res["mujoco"] = mujoco_arm()
    res["numpy_springs"] = numpy_springs()
    if args.mjx:
        res["mjx"] = mjx_arm(np.asarray(res["mujoco"]["K"]))
    res["cantilever_convergence"] = cantilever_convergence()
    res["load_average_end"] = os.getloadavg()[0]
    base = res["octoarm_arm"]["per_pair_ms"]
    print("\n| model | probe cost per (time, site), ms | ratio to octoarm's arm (warm) |")
    print("| --- | --- | --- |")
    print(f"| octoarm arm N=20, JAX, warm (first call {res['octoarm_arm']['first_call_s']:.1f} s) "
          f"| {base:.2f} | 1 |")
    e = res["pyelastica"]
    print(f"| PyElastica rod n=12, serial | {e['per_pair_ms']:.2f} | {e['per_pair_ms'] / base:.2f} |")
    print(f"| PyElastica rod n=12, {e['workers']} processes | {e['per_pair_pool_ms']:.2f} | "
          f"{e['per_pair_pool_ms'] / base:.2f} |")
    m = res["mujoco"]
    print(f"| MuJoCo two-link, serial | {m['per_pair_ms']:.2f} | {m['per_pair_ms'] / base:.2f} |")
    s = res["numpy_springs"]
    print(f"| NumPy springs, serial | {s['per_pair_ms']:.2f} | {s['per_pair_ms'] / base:.2f} |")
    if "mjx" in res:
        x = res["mjx"]
        print(f"| MJX two-link, JAX, warm (first call {x['first_call_s']:.1f} s) | "
              f"{x['per_pair_ms']:.2f} | {x['per_pair_ms'] / base:.2f} |")
        print(f"MJX K vs closed form {x['K_rel_err_vs_closed_form']:.1e}, vs MuJoCo "
              f"{x['K_rel_diff_vs_mujoco']:.1e}; relaxed limit {x['relaxed_rel_err']:.1e} "
              f"({x['relaxed_limit_first_call_s']:.1f} s), instantaneous "
              f"{x['instantaneous_rel_err']:.1e} ({x['instantaneous_first_call_s']:.1f} s)")
    print(f"MuJoCo K vs closed form: {m['K_rel_err_vs_closed_form']:.1e}; the fit and ellipse "
          f"metrics of the arm's {res['octoarm_arm']['pairs']} pairs: "
          f"{res['octoarm_arm']['fit_s'] * 1e3:.1f} ms")
    print("\n| n | tip K_yy (N/m) | vs Euler-Bernoulli | vs Timoshenko | vs clamped-half-element |"
          " axial vs EA/L |")
    print("| --- | --- | --- | --- | --- | --- |")
    for r in res["cantilever_convergence"]:
        print(f"| {r['n']} | {r['tip_K_yy']:.6g} | {r['rel_err_euler_bernoulli']:.3e} | "
              f"{r['rel_err_timoshenko']:.3e} | {r['rel_err_clamped_half_element']:.3e} | "
              f"{r['rel_err_axial']:.1e} |")
    print(f"load average at the end {res['load_average_end']:.2f}")
    out = ROOT / "benchmarks" / "results" / "host.json"
    out.write_text(json.dumps(res, indent=2, default=float))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
