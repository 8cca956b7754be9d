"""``octoarm design TARGET.toml -o DIR``: activations for a target stiffness, checked by the probe.

The target file (``configs/design-*.toml``)::

    [arm]      shape = "tapered" | "square", n_segments, length_m, width_base_m,
               width_tip_m (tapered), gravity (m/s^2)
    [design]   parameterisation = "segment_group" | "profile", knots (profile),
               effort_weight, initial_activation, tolerance (relative, every target),
               max_evaluations, min_activation (lower bound, default 0)
    [[design.target]]  site, and any of K (3x3), K_translational (2x2, N/m, the probe's
               convention), K_rotational (N m/rad); weight
    [check]    force_n (N), interval_s (s): the independent 16-direction probe estimate
               from the designed equilibrium (a long interval measures the relaxed K)

Writes ``DIR/design.nc`` (activations, held posture, target and achieved K, the probe's K)
and ``DIR/design_summary.json`` (achieved against target, the probe check, timings, and
for a target not met the reason: the optimum sits on the bounds, i.e. outside the reachable
set of the parameterisation).
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from octoarm.io.config import ConfigError, read_toml

ARM_KEYS = {"shape", "n_segments", "length_m", "width_base_m", "width_tip_m", "gravity"}
DESIGN_KEYS = {"parameterisation", "knots", "effort_weight", "initial_activation", "tolerance",
               "max_evaluations", "min_activation", "target"}
TARGET_KEYS = {"site", "K", "K_translational", "K_rotational", "weight"}
CHECK_KEYS = {"force_n", "interval_s"}
# a muscle within this of lambda = 1 (the passive onset, a kink of the placeholder curves) is
# reported: the optimiser tends to settle on kinks of a piecewise-smooth objective
KINK_TOL = 1e-6
# optimiser tolerance (xtol, ftol, gtol of least_squares): far below any stated target tolerance
DESIGN_TOL = 1e-8


def _table(data, key, allowed, where):
    table = data.get(key, {})
    if not isinstance(table, dict):
        raise ConfigError(f"{where}{key}: must be a table")
    unknown = set(table) - allowed
    if unknown:
        raise ConfigError(f"{where}{key}.{sorted(unknown)[0]}: unknown key (known: "
                          f"{', '.join(sorted(allowed))})")
    return table


def _number(table, key, default, where, *, positive=False, nonneg=False):
    value = table.get(key, default)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
        raise ConfigError(f"{where}{key}: must be a number, got {value!r}")
    if positive and not value > 0:
        raise ConfigError(f"{where}{key}: must be > 0, got {value!r}")
    if nonneg and not value >= 0:
        raise ConfigError(f"{where}{key}: must be >= 0, got {value!r}")
    return float(value)


def load_design(path: str | Path) -> dict[str, Any]:
    """Read and validate a target file; :class:`ConfigError` names the key and the value."""
    data = read_toml(path)
    unknown = set(data) - {"arm", "design", "check"}
    if unknown:
        raise ConfigError(f"{path}: unknown table {sorted(unknown)[0]!r} (known: arm, design, "
                          "check)")
    arm = _table(data, "arm", ARM_KEYS, "")
    design = _table(data, "design", DESIGN_KEYS, "")
    check = _table(data, "check", CHECK_KEYS, "")
    shape = arm.get("shape", "tapered")
    if shape not in ("tapered", "square"):
        raise ConfigError(f"arm.shape: 'tapered' or 'square', got {shape!r}")
    n = arm.get("n_segments", 4)
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ConfigError(f"arm.n_segments: an integer >= 1, got {n!r}")
    kind = design.get("parameterisation", "segment_group")
    if not 0 <= design.get("min_activation", 0.0) < min(design.get("initial_activation", 0.5),
                                                        1.0) + 1e-12:
        raise ConfigError(f"design.min_activation: in [0, initial_activation], got "
                          f"{design.get('min_activation')!r}")
    if kind not in ("segment_group", "profile"):
        raise ConfigError(f"design.parameterisation: 'segment_group' or 'profile', got {kind!r}")
    targets = design.get("target", [])
    if not isinstance(targets, list) or not targets:
        raise ConfigError("design.target: give at least one [[design.target]] table")
    parsed = []
    for i, t in enumerate(targets):
        where = f"design.target[{i}]."
        if not isinstance(t, dict):
            raise ConfigError(f"design.target[{i}]: must be a table")
        bad = set(t) - TARGET_KEYS
        if bad:
            raise ConfigError(f"{where}{sorted(bad)[0]}: unknown key (known: "
                              f"{', '.join(sorted(TARGET_KEYS))})")
        site = t.get("site")
        if isinstance(site, bool) or not isinstance(site, int) or not 0 <= site < n:
            raise ConfigError(f"{where}site: an integer in 0..{n - 1}, got {site!r}")
        entry: dict[str, Any] = {"site": site, "weight": _number(t, "weight", 1.0, where,
                                                                 positive=True)}
        for key, shp in (("K", (3, 3)), ("K_translational", (2, 2))):
            if key in t:
                try:
                    arr = np.asarray(t[key], dtype=np.float64)
                except (TypeError, ValueError):
                    raise ConfigError(f"{where}{key}: a {shp[0]}x{shp[1]} array of numbers, got "
                                      f"{t[key]!r}") from None
                if arr.shape != shp or not np.all(np.isfinite(arr)):
                    raise ConfigError(f"{where}{key}: a finite {shp[0]}x{shp[1]} array, got "
                                      f"{t[key]!r}")
                entry[key] = arr
        if "K_rotational" in t:
            entry["K_rotational"] = _number(t, "K_rotational", None, where, positive=True)
        if len(entry) == 2:
            raise ConfigError(f"{where}: give K, K_translational or K_rotational")
        parsed.append(entry)
    return {
        "arm": {
            "shape": shape, "n_segments": n,
            "length_m": _number(arm, "length_m", 0.048, "arm.", positive=True),
            "width_base_m": _number(arm, "width_base_m", 0.012, "arm.", positive=True),
            "width_tip_m": _number(arm, "width_tip_m", 0.006, "arm.", positive=True),
            "gravity": _number(arm, "gravity", 9.81, "arm.", nonneg=True),
        },
        "design": {
            "parameterisation": kind,
            "knots": int(_number(design, "knots", 3, "design.", positive=True)),
            "effort_weight": _number(design, "effort_weight", 0.0, "design.", nonneg=True),
            "initial_activation": _number(design, "initial_activation", 0.5, "design.",
                                          positive=True),
            "tolerance": _number(design, "tolerance", 0.02, "design.", positive=True),
            "min_activation": _number(design, "min_activation", 0.0, "design.", nonneg=True),
            "max_evaluations": int(_number(design, "max_evaluations", 100, "design.",
                                           positive=True)),
            "targets": parsed,
        },
        "check": {
            "force_n": _number(check, "force_n", 0.01, "check.", positive=True),
            "interval_s": _number(check, "interval_s", 2.0, "check.", positive=True),
        },
    }


def _config_record(spec: dict[str, Any]) -> dict[str, Any]:
    """The validated spec as plain TOML-storable values (arrays as nested lists)."""
    targets = [{k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in t.items()}
               for t in spec["design"]["targets"]]
    return {"arm": dict(spec["arm"]), "design": {**{k: v for k, v in spec["design"].items()
                                                    if k != "targets"}, "target": targets},
            "check": dict(spec["check"])}


def run_design(path: str | Path, out_dir: str | Path) -> dict[str, Any]:
    """Solve the design of ``path``, check it with the probe, write DIR/design.nc and
    DIR/design_summary.json; returns the summary."""
    import jax.numpy as jnp
    import xarray as xr

    from octoarm.io.atomic import write_text_atomic
    from octoarm.io.netcdf import write_dataset
    from octoarm.io.results import check_output_folder
    from octoarm.model.params import StaticPressureLoad, square_arm, tapered_arm
    from octoarm.model.posture import ArmState, straight_state
    from octoarm.stiffness.design import (
        DesignProblem,
        Parameterisation,
        SiteTarget,
        activation_basis,
        design_activations,
    )
    from octoarm.stiffness.interface import OctopusArmModel
    from octoarm.stiffness.probe import ProbeSettings, measure_stiffness

    spec = load_design(path)
    out = check_output_folder(out_dir)
    a, d, c = spec["arm"], spec["design"], spec["check"]
    # the held arm is in a static equilibrium, where the with-external static force is the actual
    # one and balances the load: its long-probe (relaxed) estimate is the quasi-static stiffness
    # F/dx the design targets (the configuration-only force's is not, docs/identify.md)
    we = StaticPressureLoad.WITH_EXTERNAL
    if a["shape"] == "tapered":
        params = tapered_arm(a["n_segments"], length_m=a["length_m"], width_base_m=a["width_base_m"],
                             width_tip_m=a["width_tip_m"], gravity=a["gravity"],
                             static_pressure_load=we)
    else:
        params = square_arm(a["n_segments"], length_m=a["length_m"], gravity=a["gravity"],
                            static_pressure_load=we)
    basis = activation_basis(a["n_segments"], Parameterisation(d["parameterisation"]), d["knots"])
    targets = tuple(SiteTarget(t["site"], K=t.get("K"), K_translational=t.get("K_translational"),
                               K_rotational=t.get("K_rotational"), weight=t["weight"])
                    for t in d["targets"])
    p = basis.matrix.shape[1]
    problem = DesignProblem(params, np.asarray(straight_state(params).positions), targets, basis,
                            effort_weight=d["effort_weight"],
                            initial_theta=np.full(p, min(d["initial_activation"], 1.0)),
                            max_evaluations=d["max_evaluations"],
                            min_activation=d["min_activation"])
    t0 = time.perf_counter()
    result = design_activations(problem, tol=DESIGN_TOL)
    design_s = time.perf_counter() - t0
    sites = [t.site for t in targets]
    state = ArmState(jnp.asarray(result.positions)[None], jnp.zeros_like(jnp.asarray(
        result.positions))[None])
    t1 = time.perf_counter()
    field = measure_stiffness(OctopusArmModel(params), state, jnp.asarray(result.activation)[None],
                              sites, ProbeSettings(force_n=c["force_n"], interval_s=c["interval_s"]),
                              progress=False)
    check_s = time.perf_counter() - t1
    k_probe = np.asarray(field.K[0])
    probe_err = [float(np.linalg.norm(k_probe[i] - result.K_translational[i])
                       / np.linalg.norm(result.K_translational[i])) for i in range(len(sites))]
    from octoarm.model.forces import muscle_state

    lam = np.asarray(muscle_state(params, jnp.asarray(result.positions),
                                  jnp.zeros_like(jnp.asarray(result.positions)),
                                  jnp.asarray(result.activation)).length) / np.asarray(
        params.muscle_optimal_length)
    kinked = [int(i) for i in np.flatnonzero(np.abs(lam - 1.0) < KINK_TOL)]
    tol = d["tolerance"]
    met = all(e <= tol for errs in result.errors.values() for e in errs.values())
    reason = None
    if not met:
        reason = ("outside the reachable set of this parameterisation: the optimum has "
                  f"{len(result.at_bounds)} activation parameter(s) on a bound "
                  f"({', '.join(result.at_bounds) or 'none'}); "
                  if result.at_bounds else
                  "no activations of this parameterisation reach it: the optimiser stopped at "
                  "an interior stationary point (a compromise between the targets and the "
                  "effort cost); ") + result.status
    summary = {
        "target_file": str(path),
        "met": met, "tolerance": tol, "reason_not_met": reason,
        "errors": result.errors,
        "targets": [{k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in t.items()}
                    for t in d["targets"]],
        "achieved": [{"site": s, "K": result.K[i].tolist(),
                      "K_translational": result.K_translational[i].tolist(),
                      "K_rotational": float(result.K[i, 2, 2])} for i, s in enumerate(sites)],
        "probe_check": {"force_n": c["force_n"], "interval_s": c["interval_s"],
                        "K_translational": k_probe.tolist(),
                        "relative_difference": dict(zip((f"site {s}" for s in sites), probe_err))},
        "muscles_at_passive_onset": kinked,
        "note_passive_onset": (
            "these muscles sit at lambda = 1 where the passive force starts (MODEL.md 4.5): the "
            "force-length law has a kink there, the stiffness is one-sided, and the probe, "
            "which pushes both ways, measures the mean of the two sides" if kinked else None),
        "activation_parameters": dict(zip(basis.names, map(float, result.theta))),
        "at_bounds": list(result.at_bounds),
        "evaluations": result.evaluations, "optimiser": result.status, "cost": result.cost,
        "design_time_s": design_s, "check_time_s": check_s,
    }
    n = params.n_segments
    target_k = np.full((len(sites), 3, 3), np.nan)
    target_kt = np.full((len(sites), 2, 2), np.nan)
    target_kr = np.full(len(sites), np.nan)
    for i, t in enumerate(targets):
        if t.K is not None:
            target_k[i] = t.K
        if t.K_translational is not None:
            target_kt[i] = t.K_translational
        if t.K_rotational is not None:
            target_kr[i] = t.K_rotational
    fill = {"_FillValue": np.nan}

    def blocks(prefix, k, what, extra):
        """The 3x3 K split into blocks of one unit each (UDUNITS has no mixed units)."""
        return {
            f"{prefix}_xy": (("site", "i", "j"), k[:, :2, :2],
                             {"units": "N m-1", "long_name": f"{what} impedance: translational "
                              "block (theta held)", **extra}),
            f"{prefix}_coupling": (("site", "i"), k[:, :2, 2],
                                   {"units": "N rad-1", "long_name": f"{what} impedance: "
                                    "force per rotation", **extra}),
            f"{prefix}_rotational": (("site",), k[:, 2, 2],
                                     {"units": "N m rad-1", "long_name": f"{what} impedance: "
                                      "rotational stiffness", **extra}),
        }

    target_k[:, 2, 2] = np.where(np.isnan(target_k[:, 2, 2]), target_kr, target_k[:, 2, 2])
    ds = xr.Dataset(
        {
            "activation": (("muscle",), result.activation,
                           {"units": "1", "long_name": "designed muscle activation"}),
            "activation_parameter": (("parameter",), result.theta,
                                     {"units": "1", "long_name": "designed activation parameter"}),
            "positions": (("boundary", "side", "component"), result.positions,
                          {"units": "m", "long_name": "held posture: node positions"}),
            **blocks("K_achieved", result.K, "achieved relaxed", {}),
            **blocks("K_target", target_k, "target", fill),
            "K_translational_achieved": (("site", "i", "j"), result.K_translational,
                                         {"units": "N m-1", "long_name": "achieved translational "
                                          "stiffness (probe convention)"}),
            "K_translational_target": (("site", "i", "j"), target_kt,
                                       {"units": "N m-1", "long_name": "target translational "
                                        "stiffness (probe convention)", **fill}),
            "K_translational_probe": (("site", "i", "j"), k_probe,
                                      {"units": "N m-1", "long_name": "16-direction probe "
                                       "estimate of the translational stiffness"}),
        },
        coords={"site": ("site", np.asarray(sites), {"long_name": "probe site (boundary site + 1)",
                                                       "units": "1"}),
                "muscle": ("muscle", np.arange(3 * n + 1), {"long_name": "muscle index",
                                                            "units": "1"}),
                "parameter": ("parameter", list(basis.names),
                              {"long_name": "activation parameter name"})},
        attrs={"title": "octoarm design: activations for a target stiffness"},
    )
    write_dataset(ds, out / "design.nc", _config_record(spec),
                  allow_nonfinite=("K_target_xy", "K_target_coupling", "K_target_rotational",
                                   "K_translational_target"))
    write_text_atomic(out / "design_summary.json", json.dumps(summary, indent=2))
    return summary
