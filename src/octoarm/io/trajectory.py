"""A simulated run as an :class:`xarray.Dataset` (MODEL.md 10 observables), and back.

Dimensions: ``time`` (s), ``boundary`` (i = 0..N), ``side`` (ventral, dorsal),
``component`` (x, y), ``muscle`` (the 3N+1 muscles in the order of
:mod:`octoarm.model.layout`, labelled by the coordinate ``muscle_group``) and
``segment`` (k = 0..N-1). Every variable and coordinate carries a ``units``
attribute (``"1"`` for dimensionless numbers, indices and labels).

Variables, per time unless noted:

* ``positions``, ``velocities`` (boundary, side, component): m, m/s;
  ``tip_position`` (component), the tip centreline point c_N, m;
* ``activations`` (muscle); ``muscle_length`` (m), ``muscle_normalised_length``
  (l / l_m), ``muscle_velocity`` (m/s, > 0 lengthening), ``muscle_tension``,
  ``muscle_tension_static``, ``muscle_tension_damping`` (N);
* ``force_<origin>`` (boundary, side, component), N: every nodal force of
  :class:`~octoarm.model.forces.ForceBreakdown` (muscle_elastic,
  muscle_damping, gravity, drag, external, pressure_static,
  pressure_external, pressure_dynamic, pressure_baumgarte; with a pinned
  base also ``force_base_<part>``, the pin's reaction, part as the pressure's)
  and their sum ``force_total``;
* ``p_<part>`` (segment): 2D pressures, N/m (static, external, dynamic,
  baumgarte, total); ``P_<part>``: the 3D pressures P = p / d_k, Pa (MODEL.md 5.4);
* ``areas`` (segment, m^2), ``area_relative_error`` ((A - A_0)/A_0);
* ``energy_kinetic``, ``energy_elastic``, ``energy_gravitational`` (J);
* ``turn_deg`` (boundary): the turn Delta_i between adjacent segments, deg;
  ``bend_*``: the bend point of :func:`octoarm.stiffness.bendpoint.detect_bend`
  ([H12] 45 deg threshold, rest arc positions, following the activation front
  when one is given); ``max_curvature*``: the threshold-free maximum-curvature point;
* constant over time: ``segment_depth`` (m), ``rest_area`` (m^2), ``node_mass``
  (kg), ``muscle_area`` (m^2), ``muscle_optimal_length`` (m).

Attributes: ``n_accepted_steps``, ``n_rejected_steps``, ``wall_time_s``,
``max_area_error``, the arm's shape and muscle law, the bend threshold, and
the configuration (``config_toml``, ``config_json``).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import xarray as xr

from octoarm.io.netcdf import config_to_json, config_to_toml
from octoarm.model.layout import (
    DORSAL,
    VENTRAL,
    X,
    Y,
    dorsal_slice,
    n_muscles,
    transverse_slice,
    ventral_slice,
)
from octoarm.model.muscle import HillMuscleLaw
from octoarm.model.params import ArmParams
from octoarm.sim.schedules import ActivationSchedule, TravellingWave
from octoarm.sim.simulate import Trajectory
from octoarm.stiffness.bendpoint import DEFAULT_BEND_THRESHOLD_DEG, boundary_turns, detect_bend

_SIDE_NAMES = {VENTRAL: "ventral", DORSAL: "dorsal"}
_COMPONENT_NAMES = {X: "x", Y: "y"}
#: Labels of the ``side`` and ``component`` dimensions, in the index order of the layout.
SIDES = tuple(_SIDE_NAMES[i] for i in range(2))
COMPONENTS = tuple(_COMPONENT_NAMES[i] for i in range(2))
NODE_DIMS = ("time", "boundary", "side", "component")

#: Nodal force fields of ForceBreakdown, written as ``force_<name>``.
FORCE_FIELDS = (
    "muscle_elastic",
    "muscle_damping",
    "gravity",
    "drag",
    "external",
    "pressure_static",
    "pressure_external",
    "pressure_dynamic",
    "pressure_baumgarte",
)
#: Parts of the pressure, written as ``p_<part>`` (N/m) and ``P_<part>`` (Pa).
PRESSURE_PARTS = ("static", "external", "dynamic", "baumgarte")


def muscle_groups(n_segments: int) -> np.ndarray:
    """Label of every muscle: ventral_longitudinal, dorsal_longitudinal or transverse."""
    labels = np.empty(n_muscles(n_segments), dtype=object)
    labels[ventral_slice(n_segments)] = "ventral_longitudinal"
    labels[dorsal_slice(n_segments)] = "dorsal_longitudinal"
    labels[transverse_slice(n_segments)] = "transverse"
    return labels.astype(str)


def activation_front(schedule: ActivationSchedule, times_s) -> np.ndarray | None:
    """Arc position (m) of a travelling wave's front, v_w (t - t_0), at ``times_s``; else None."""
    if not isinstance(schedule, TravellingWave):
        return None
    speed = schedule.length_m / schedule.travel_time_s
    return speed * (np.asarray(times_s, dtype=np.float64) - schedule.t0_s)


def segment_activation(activations, n_segments: int) -> np.ndarray:
    """Mean activation (..., N) of each segment's four muscles.

    Segment k's muscles: its ventral and dorsal longitudinal muscles and the
    transverse muscles of its two boundaries k and k+1.
    """
    a = np.asarray(activations, dtype=np.float64)
    transverse = a[..., transverse_slice(n_segments)]
    return 0.25 * (
        a[..., ventral_slice(n_segments)]
        + a[..., dorsal_slice(n_segments)]
        + transverse[..., :-1]
        + transverse[..., 1:]
    )


#: Value of the integer bend variables (``bend_boundary``, ``bend_region_*``) with no bend:
#: their declared ``_FillValue``.
NO_BEND = -1


def _var(dims, values, units: str, long_name: str, extra: Mapping[str, Any] | None = None) -> tuple:
    return (dims, np.asarray(values), {"units": units, "long_name": long_name, **(extra or {})})


def trajectory_to_dataset(
    traj: Trajectory,
    params: ArmParams,
    config_dict: Mapping[str, Any] | None = None,
    *,
    front_arc_position=None,
    bend_threshold_deg: float = DEFAULT_BEND_THRESHOLD_DEG,
) -> xr.Dataset:
    """The run ``traj`` of the arm ``params`` as a Dataset (variables in the module docstring).

    ``config_dict``: the resolved configuration, stored as the ``config_toml``
    and ``config_json`` attributes. ``front_arc_position``: the activation
    front (m) per output time (:func:`activation_front`) for the bend
    detector to follow; None picks the most proximal bend region.
    """
    n = params.n_segments
    forces = traj.forces
    muscles = forces.muscles
    positions = np.asarray(traj.positions)
    depth = np.asarray(params.segment_depth)
    seg = ("time", "segment")
    mus = ("time", "muscle")
    data: dict[str, tuple] = {
        "positions": _var(NODE_DIMS, positions, "m", "node position"),
        "velocities": _var(NODE_DIMS, traj.velocities, "m/s", "node velocity"),
        "tip_position": _var(
            ("time", "component"),
            0.5 * (positions[:, -1, VENTRAL] + positions[:, -1, DORSAL]),
            "m",
            "tip centreline point",
        ),
        "activations": _var(mus, traj.activations, "1", "muscle activation"),
        "muscle_length": _var(mus, muscles.length, "m", "muscle length"),
        "muscle_normalised_length": _var(
            mus,
            np.asarray(muscles.length) / np.asarray(params.muscle_optimal_length),
            "1",
            "muscle length over optimal length (lambda)",
        ),
        "muscle_velocity": _var(mus, muscles.velocity, "m/s", "muscle lengthening speed"),
        "muscle_tension": _var(mus, muscles.tension, "N", "muscle tension"),
        "muscle_tension_static": _var(mus, muscles.tension_static, "N", "static muscle tension"),
        "muscle_tension_damping": _var(
            mus, muscles.tension_damping, "N", "velocity-dependent muscle tension"
        ),
    }
    for name in FORCE_FIELDS:
        data[f"force_{name}"] = _var(
            NODE_DIMS, getattr(forces, name), "N", f"nodal force: {name.replace('_', ' ')}"
        )
    if forces.base is not None:  # a pinned base's reaction (octoarm.model.base), by part
        for part in PRESSURE_PARTS:
            data[f"force_base_{part}"] = _var(
                NODE_DIMS, getattr(forces.base, part), "N", f"nodal force: pinned base reaction ({part})"
            )
    data["force_total"] = _var(NODE_DIMS, forces.total(), "N", "total nodal force")
    for part in (*PRESSURE_PARTS, "total"):
        p = np.asarray(getattr(forces, f"p_{part}"))
        data[f"p_{part}"] = _var(seg, p, "N/m", f"2D pressure ({part})")
        data[f"P_{part}"] = _var(seg, p / depth, "Pa", f"3D pressure p / d ({part})")
    data |= {
        "areas": _var(seg, traj.areas, "m^2", "segment area"),
        "area_relative_error": _var(
            seg, traj.area_relative_error, "1", "relative segment area error (A - A0)/A0"
        ),
        "energy_kinetic": _var(("time",), traj.energy_kinetic, "J", "kinetic energy"),
        "energy_elastic": _var(
            ("time",), traj.energy_elastic, "J", "muscle elastic energy (reference lambda = 1)"
        ),
        "energy_gravitational": _var(
            ("time",), traj.energy_gravitational, "J", "gravitational-buoyant potential energy"
        ),
    }

    rest_arc = np.asarray(params.rest_arc_positions)
    bend = detect_bend(
        positions,
        threshold_deg=bend_threshold_deg,
        front_arc_position=front_arc_position,
        rest_arc_positions=rest_arc,
    )
    t = ("time",)
    has = np.asarray(bend.has_bend, dtype=bool)
    no_bend = {"_FillValue": NO_BEND}  # the integer variables' declared missing value
    data |= {
        "turn_deg": _var(
            ("time", "boundary"),
            np.degrees(np.asarray(boundary_turns(positions))),
            "degree",
            "turn between adjacent segments at each boundary",
        ),
        "bend_has_bend": (t, has.astype(np.int8), {
            "long_name": "whether a turn exceeds the threshold (a bend point exists)",
            "flag_values": np.array([0, 1], dtype=np.int8), "flag_meanings": "no_bend bend"}),
        "bend_boundary": _var(t, bend.boundary, "1", "bend boundary (missing: no bend)", no_bend),
        "bend_arc_position": _var(
            t, np.where(has, np.asarray(bend.arc_position), np.nan), "m",
            "bend rest arc position, sub-segment (NaN: no bend)", {"_FillValue": np.nan},
        ),
        "bend_point": _var(("time", "component"), bend.point, "m", "bend point (c_0: no bend)"),
        "bend_turn_deg": _var(t, bend.turn_deg, "degree", "signed turn at the bend boundary"),
        "bend_region_start": _var(
            t, bend.region_start, "1", "first boundary of the bend region (missing: no bend)", no_bend
        ),
        "bend_region_end": _var(
            t, bend.region_end, "1", "last boundary of the bend region (missing: no bend)", no_bend
        ),
        "bend_n_regions": _var(t, bend.n_regions, "1", "number of above-threshold regions"),
        "max_curvature_boundary": _var(
            t, bend.max_curvature_boundary, "1", "interior boundary of largest |curvature|"
        ),
        "max_curvature": _var(t, bend.max_curvature, "1/m", "signed curvature there"),
        "max_curvature_arc_position": _var(
            t, bend.max_curvature_arc_position, "m", "rest arc position of the max curvature"
        ),
        "segment_depth": _var(("segment",), depth, "m", "segment depth d_k = V_k / A_k0"),
        "rest_area": _var(("segment",), params.rest_area, "m^2", "rest segment area A_k0"),
        "node_mass": _var(("boundary", "side"), params.node_mass, "kg", "node mass"),
        "muscle_area": _var(("muscle",), params.muscle_area, "m^2", "muscle cross-section"),
        "muscle_optimal_length": _var(
            ("muscle",), params.muscle_optimal_length, "m", "muscle optimal length l_m"
        ),
    }
    coords = {
        "time": _var(("time",), traj.times, "s", "time"),
        "boundary": _var(("boundary",), np.arange(n + 1), "1", "boundary index"),
        "boundary_arc_position": _var(("boundary",), rest_arc, "m", "rest arc position"),
        "side": _var(("side",), np.asarray(SIDES), "1", "side of the arm"),
        "component": _var(("component",), np.asarray(COMPONENTS), "1", "vector component"),
        "muscle": _var(("muscle",), np.arange(n_muscles(n)), "1", "muscle index"),
        "muscle_group": _var(("muscle",), muscle_groups(n), "1", "muscle group"),
        "segment": _var(("segment",), np.arange(n), "1", "segment index"),
    }
    law = params.muscle_law
    attrs: dict[str, Any] = {
        "title": f"octoarm simulation of a {n}-segment {params.shape_name} arm",
        "n_segments": n,
        "arm_shape": params.shape_name,
        "muscle_law": law.name,
        "force_length_curves": law.curves.name if isinstance(law, HillMuscleLaw) else "none",
        "bend_threshold_deg": float(bend_threshold_deg),
        "bend_follows_activation_front": int(front_arc_position is not None),
        "n_accepted_steps": int(traj.n_accepted_steps),
        "n_rejected_steps": int(traj.n_rejected_steps),
        "wall_time_s": float(traj.wall_time_s),
        "max_area_error": float(traj.max_area_error),
    }
    if config_dict is not None:
        attrs["config_toml"] = config_to_toml(config_dict)
        attrs["config_json"] = config_to_json(config_dict)
    return xr.Dataset(data_vars=data, coords=coords, attrs=attrs)


def dataset_to_positions(ds: xr.Dataset) -> np.ndarray:
    """Node positions (T, N+1, 2, 2) in m, in the layout of :mod:`octoarm.model.layout`."""
    positions = ds["positions"].transpose(*NODE_DIMS)
    return np.asarray(positions.sel(side=list(SIDES), component=list(COMPONENTS)).values)


def dataset_segment_activation(ds: xr.Dataset) -> np.ndarray:
    """Mean activation (T, N) of each segment's four muscles (:func:`segment_activation`)."""
    activations = ds["activations"].transpose("time", "muscle").values
    return segment_activation(activations, ds.sizes["segment"])


__all__ = [
    "COMPONENTS",
    "FORCE_FIELDS",
    "PRESSURE_PARTS",
    "SIDES",
    "activation_front",
    "dataset_segment_activation",
    "dataset_to_positions",
    "muscle_groups",
    "segment_activation",
    "trajectory_to_dataset",
]
