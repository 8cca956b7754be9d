"""The reaching probe map's cost per probe time against the copy group size and the devices.

Run: ``.venv/bin/python benchmarks/probe_groups.py [--group 16] [--times 10] [--devices 1|2]``
after ``bench_probes.py`` (it reads the states that one saved, ``results/probe_states.npz``).

``--times`` probe times evenly spaced over the reach, every site, the default probe settings;
the pushed copies of each time run ``vmap``-ed in groups of ``--group``
(``integrate_fixed_shared``'s ``group``; octoarm's is ``COPY_GROUP``, 16), on one CPU device
or with the times split over two (``--devices 2``, as the command line sets up). Prints the
first call (compilation included) and the second call, and the second call per probe time
(issue 19).
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import jax.numpy as jnp
import numpy as np

import octoarm

STATES = Path(__file__).resolve().with_name("results") / "probe_states.npz"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--group", type=int, default=16, help="pushed copies per vmapped group")
    ap.add_argument("--times", type=int, default=10, help="probe times")
    ap.add_argument("--devices", type=int, choices=(1, 2), default=1)
    args = ap.parse_args()
    octoarm.enable_x64()
    if args.devices == 2:
        os.environ.setdefault("JAX_NUM_CPU_DEVICES", "2")
        octoarm.use_all_cpu_cores()
    from octoarm.io.config import build_run, packaged_config, parse_config
    from octoarm.model.posture import ArmState
    from octoarm.sim import integrators
    from octoarm.stiffness.interface import OctopusArmModel
    from octoarm.stiffness.probe import ProbeSettings, measure_stiffness

    names = integrators.integrate_fixed_shared.__code__.co_varnames
    defaults = list(integrators.integrate_fixed_shared.__defaults__)
    n_pos = integrators.integrate_fixed_shared.__code__.co_argcount
    defaults[names.index("group") - (n_pos - len(defaults))] = args.group
    integrators.integrate_fixed_shared.__defaults__ = tuple(defaults)  # this process only

    params, _, _, _ = build_run(parse_config(packaged_config("reaching")))
    d = np.load(STATES)
    idx = np.linspace(0, len(d["times"]) - 1, args.times).astype(int)
    states = ArmState(jnp.asarray(d["positions"][idx]), jnp.asarray(d["velocities"][idx]))
    acts = jnp.asarray(d["activations"][idx])
    model = OctopusArmModel(params)
    sites = np.arange(model.n_sites)
    walls = []
    for _ in range(2):
        t0 = time.perf_counter()
        np.asarray(measure_stiffness(model, states, acts, sites, ProbeSettings(),
                                     progress=False).K)
        walls.append(time.perf_counter() - t0)
    print(f"group {args.group}, {args.times} times, {args.devices} device(s): first call "
          f"{walls[0]:.2f} s, second {walls[1]:.2f} s ({walls[1] / args.times:.3f} s a time); "
          f"load {' '.join(f'{v:.2f}' for v in os.getloadavg())}")


if __name__ == "__main__":
    main()
