"""The paper's reaching study on another simulator: a tapered PyElastica rod unrolled by a wave.

Held et al. (2012) probe the octopus arm model of Yekutieli et al. (2005)
during a reach: a wave of muscle activation travels from base to tip, the
bent arm unrolls behind it and a bend point travels outwards. This example
runs the same study on a Cosserat rod of PyElastica
(:mod:`octoarm.adapters.pyelastica`): tapered, clamped at the base, curled
when relaxed (rest curvature ``curl_per_m``), and driven by a sigmoid wave of
activation a(s, t) = 1 / (1 + exp(-(t - s / v) / tau)) per element that
straightens and stiffens (x ``1 + active_stiffening``) each element it
reaches. At every probe time the driver (:mod:`octoarm.stiffness.host`)
pushes every node with the paper's 16 forces of 10 mN for 2 ms, and the fit,
the ellipse metrics, the dataset and Figures 2-3 are octoarm's own.

    python examples/elastica_reach.py OUTPUT_DIR     # writes reach.nc, fig2, fig3 (~1 min)
"""

from __future__ import annotations

import sys
import types
from pathlib import Path

import numpy as np
import xarray as xr

import octoarm
from octoarm.adapters.pyelastica import ElasticaRod, RodSpec
from octoarm.experiments.reaching import stiffness_dataset
from octoarm.model.layout import DORSAL, VENTRAL
from octoarm.stiffness.host import measure_host_stiffness
from octoarm.stiffness.probe import ProbeSettings

octoarm.enable_x64()  # a program using octoarm turns on 64-bit floats itself

#: The rod: 0.24 m like the reaching arm (configs/reaching.toml), 12 elements, radius 7.5 mm at
#: the base to 2 mm at the tip, soft tissue (E = 100 kPa, density of water), curled through
#: 150 deg when relaxed, ten times stiffer when fully active, damped at 5 /s (a stand-in for the
#: water's drag, which PyElastica's rod does not have).
REACH_ROD = RodSpec(
    n_elements=12, length_m=0.24, radius_base_m=0.0075, radius_tip_m=0.002,
    density_kg_m3=1000.0, youngs_modulus_pa=1e5, damping_per_s=5.0, timestep_s=1e-4,
    active_stiffening=9.0, curl_per_m=np.deg2rad(150.0) / 0.24,
)
WAVE_SPEED_M_S = 0.24  # the front crosses the rod in 1 s, as the paper's wave
WAVE_RISE_S = 0.02  # tau of the sigmoid front (configs/reaching.toml)
PROBE = ProbeSettings(force_n=0.01, interval_s=0.002)  # the paper's force, octoarm's interval


def activation_at(spec: RodSpec, t_s: float) -> np.ndarray:
    """Activation (n,) of every element at time ``t_s``: the front at s = v t."""
    centres = (np.arange(spec.n_elements) + 0.5) * spec.element_length_m
    return 1.0 / (1.0 + np.exp(-(t_s - centres / WAVE_SPEED_M_S) / WAVE_RISE_S))


def rod_outline(spec: RodSpec, positions: np.ndarray) -> np.ndarray:
    """Octoarm's arm layout (N+1, 2 sides, 2) for drawing: each node offset by its radius along
    the normal (DORSAL to the left of the tangent, +90 deg), from rod node positions (3, N+1)."""
    c = positions[:2].T
    d = np.diff(c, axis=0)
    t_elem = d / np.linalg.norm(d, axis=1, keepdims=True)
    t_node = np.concatenate([t_elem[:1], t_elem[:-1] + t_elem[1:], t_elem[-1:]])
    t_node /= np.linalg.norm(t_node, axis=1, keepdims=True)
    normal = np.stack([-t_node[:, 1], t_node[:, 0]], axis=1)
    r = spec.radii_m
    r_node = np.concatenate([r[:1], 0.5 * (r[1:] + r[:-1]), r[-1:]])
    out = np.empty((spec.n_elements + 1, 2, 2))
    out[:, DORSAL] = c + r_node[:, None] * normal
    out[:, VENTRAL] = c - r_node[:, None] * normal
    return out


def bend_site(spec: RodSpec, positions: np.ndarray) -> int:
    """The bend point of the unrolling rod: the most proximal interior node whose turn (the angle
    between its two elements) exceeds half the relaxed rod's turn per node, as a site index
    (node - 1); -1 where the rod is straight. (octoarm's ``detect_bend`` picks the largest
    turn of a region, which on the rod's uniformly curled part is a tie decided by noise.)"""
    d = np.diff(positions[:2], axis=1)
    turn = np.abs(np.diff(np.unwrap(np.arctan2(d[1], d[0]))))  # at nodes 1..n-1
    over = np.flatnonzero(turn > 0.5 * spec.curl_per_m * spec.element_length_m)
    return int(over[0]) if over.size else -1  # node over[0] + 1 is site over[0]


def reach_dataset(spec: RodSpec, times_s, sites=None, executor=None) -> xr.Dataset:
    """Simulate the reach, probe every site at ``times_s`` and return the study's Dataset.

    The variables are those of octoarm's reaching study (``stiffness_dataset``) plus what
    Figures 2-3 draw: ``positions`` (time, boundary, side, xy) m, ``segment_activation``
    (time, segment) and ``bend_site`` (time,) (:func:`bend_site`).
    """
    rod = ElasticaRod(spec)
    sites = np.arange(rod.n_sites) if sites is None else np.asarray(sites)
    states, acts = rod.simulate(rod.curled_state(activation_at(spec, 0.0)),
                                lambda t: activation_at(spec, t), times_s)
    field = measure_host_stiffness(rod, states, acts, sites, PROBE, executor=executor)
    arc = types.SimpleNamespace(rest_arc_positions=spec.node_arc_m)  # all stiffness_dataset reads
    ds = stiffness_dataset(arc, field, np.asarray(times_s), sites)
    positions = np.stack([rod_outline(spec, st.positions) for st in states])
    ds["positions"] = (("time", "boundary", "side", "xy"), positions, {"units": "m"})
    ds["segment_activation"] = (("time", "segment"), np.stack(acts), {"units": "1"})
    # as an index into the probed sites (the figures' convention), missing where there is none
    where = {int(s): i for i, s in enumerate(sites)}
    site = np.array([where.get(bend_site(spec, st.positions), -1) for st in states], dtype=np.int64)
    ds["has_bend"] = ("time", (site >= 0).astype(np.int8),
                      {"long_name": "the rod has a bend point", "flag_values": np.array([0, 1], np.int8),
                       "flag_meanings": "no_bend bend"})
    ds["bend_site"] = ("time", site, {"units": "1", "_FillValue": -1,
                                      "long_name": "site of the bend point (missing where has_bend is 0)"})
    ds.attrs.update(simulator="PyElastica", probe_force_n=PROBE.force_n,
                    probe_interval_s=PROBE.interval_s, probe_directions=PROBE.n_directions)
    return ds


def main(out_dir: Path, times_s=None) -> xr.Dataset:
    """The study at 21 times over 1.2 s (every site), saved with Figures 2 and 3."""
    from octoarm.plot._style import save_figure
    from octoarm.plot.stiffness import figure2, figure3

    times_s = np.round(np.linspace(0.0, 1.2, 21), 4) if times_s is None else times_s
    ds = reach_dataset(REACH_ROD, times_s)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    ds.to_netcdf(out_dir / "reach.nc", engine="h5netcdf")
    picks = tuple(float(t) for t in np.asarray(times_s)[np.linspace(0, len(times_s) - 1, 6).astype(int)])
    save_figure(figure2(ds, times_s=picks, major_mm=7.0), out_dir / "elastica_fig2_ellipses.png")
    save_figure(figure3(ds), out_dir / "elastica_fig3_metrics.png")
    return ds


if __name__ == "__main__":
    main(Path(sys.argv[1] if len(sys.argv) > 1 else "elastica-reach"))
