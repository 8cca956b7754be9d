"""The probe-interval study: how the paper's stiffness estimate depends on dt_probe.

The paper approximates K = -dF_static/dx (STIFFNESS.md 1) by pushing a site
with a finite force for a finite interval and fitting 16 directions
(STIFFNESS.md 2), and does not state its interval. This study measures, at a
few states of the reaching motion and of a bent arm, the estimate against
the interval, from far below the arm's fastest time scales to far beyond its
slowest, together with the exact quantities it approximates:

* the *small-force estimate* (:mod:`octoarm.stiffness.linear`): the
  F_ext -> 0 limit of the estimate at each interval, exact;
* the *finite estimate*: the paper's 16-direction fit at F_ext = 0.01 N, at
  the intervals where it is cheap. It differs from the small-force estimate
  by O(F_ext^2): on the reach at 2 ms, below 5e-3 relative at boundaries 1-16 and
  1e-5 at the median, but up to order one on the thin last four (17-20)
  just after the wave activates them, where 0.01 N is beyond the linear
  range (benchmarks/bench_limits.py; the paper's Section VI sees the same at
  0.1 N);
* the *instantaneous limit* (dt -> 0) and the *relaxed limit* (dt -> infinity:
  the rest of the arm in static equilibrium), :mod:`octoarm.stiffness.limits`.

Both static-force definitions (``StaticPressureLoad``) are reported: under
``WITH_EXTERNAL`` (the spec's literal definition, which the reproduction names) the
estimate diverges as dt -> 0, K ~ C / dt^2, so its instantaneous limit is
the coefficient C (stored, and drawn as the asymptote C / dt^2); under
``CONFIGURATION_ONLY`` it converges to a finite K_inst.

Cases: the reaching motion at 0.3, 0.6 and 1.5 s (from the reaching study's
dataset when given, else simulated here; ``--quick``: 0.6 and 1.5 s only,
two sites, five intervals), and (not with ``--quick``) the bent arm of
``configs/bending.toml`` (square segments, dorsal 0.33, ventral 0.3,
transverse 0.5): simulated for 1 s from straight, then taken to the static
equilibrium it is swaying towards (:func:`octoarm.model.equilibrium.solve_equilibrium`),
so that a long probe settles there and the relaxed limit is what it tends to.

Probe runs up to 2 ms use the estimator's 16 Rodas4 steps (the reaching
study's); longer ones use ``long_probe_steps`` (64; at the reach's end state
the small-force estimate then differs from 128 steps by < 1e-3 relative at
every interval, and the L-stable method settles exactly on the static
response; ``--quick``: 16 steps throughout). During the motion (0.3, 0.6 s)
a probe longer than ~10 ms is no longer about the state at t0: with the
activation frozen the unpushed arm itself moves far, the fixed-step runs are
not converged there and may diverge (``small_force_valid`` False); the
relaxed limit does not exist there either (``relaxed_singular``).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import xarray as xr

from octoarm.experiments.common import (
    AbstractStudy,
    Comparison,
    StudyInputs,
    reaching_config_of,
)
from octoarm.experiments.registry import entry as registry_entry
from octoarm.io.config import (
    Config,
    ProbeConfig,
    ProbeIntervalStudyConfig,
    build_control,
    build_run,
    parse_config,
    resolve_reference,
)
from octoarm.io.netcdf import read_config
from octoarm.model import geometry
from octoarm.model.equilibrium import solve_equilibrium
from octoarm.model.params import ArmParams
from octoarm.model.posture import ArmState
from octoarm.progress import ProgressBar
from octoarm.sim.simulate import simulate
from octoarm.stiffness.ellipse import ellipse_metrics
from octoarm.stiffness.interface import OctopusArmModel
from octoarm.stiffness.limits import instantaneous_limit, relaxed_limit
from octoarm.stiffness.linear import linear_response_stiffness
from octoarm.stiffness.probe import ProbeSettings, measure_stiffness, stiffness_field

#: A distance of the estimate to a limit counts as "within" below this (relative).
WITHIN = 0.1


def probe_steps_at(settings: ProbeIntervalStudyConfig, probe: ProbeConfig, interval_s: float) -> int:
    """Fixed Rodas4 steps of a probe of ``interval_s`` (s): the ``[probe]`` steps up to the
    ``[probe]`` interval, ``long_probe_steps`` beyond."""
    return probe.steps if interval_s <= probe.interval_s else settings.long_probe_steps


@dataclasses.dataclass(frozen=True)
class ProbeCase:
    """One probed state: its name, arm, state at rest or in motion, and activation."""

    name: str
    description: str
    params: ArmParams
    state: ArmState
    activation: np.ndarray
    time_s: float


def site_indices(n_segments: int, fractions) -> np.ndarray:
    """Probe sites (boundary - 1) at the given fractions of the arm: boundary max(1, round(f N))."""
    boundaries = np.maximum(1, np.rint(np.asarray(fractions) * n_segments)).astype(np.int64)
    return np.unique(np.minimum(boundaries, n_segments)) - 1


def reaching_cases(times_s, *, dataset: xr.Dataset | None = None,
                   config: Config | None = None, progress: bool = True) -> list[ProbeCase]:
    """States of the reach at ``times_s`` (s): from ``dataset`` (nearest saved time; variables
    positions, velocities, activations) or simulated from ``config``."""
    if dataset is not None:
        cfg = reaching_config_of(dataset)
        params, *_ = build_run(cfg)
        saved = dataset["time"].values
        cases = []
        for t in times_s:
            i = int(np.argmin(np.abs(saved - t)))
            state = ArmState(jnp.asarray(dataset["positions"].values[i]),
                             jnp.asarray(dataset["velocities"].values[i]))
            cases.append(ProbeCase(f"reach_{saved[i]:.3g}s", f"reach, t = {saved[i]:.3g} s", params,
                                   state, np.asarray(dataset["activations"].values[i]), float(saved[i])))
        return cases
    if config is None:
        raise ValueError("reaching_cases needs a reaching dataset or a configuration")
    cfg = config
    params, state0, schedule, _ = build_run(cfg)
    out_times = np.unique(np.concatenate([[0.0], np.asarray(times_s, dtype=np.float64)]))
    traj = simulate(params, state0, schedule, out_times, control=build_control(cfg, params),
                    progress=progress)
    cases = []
    for t in times_s:
        i = int(np.argmin(np.abs(out_times - t)))
        cases.append(ProbeCase(f"reach_{t:.3g}s", f"reach, t = {t:.3g} s", params,
                               traj.state_at(i), np.asarray(traj.activations[i]), float(t)))
    return cases


def bent_case(config: Config, settle_s: float, *, progress: bool = True) -> ProbeCase:
    """The bent arm: simulated for ``settle_s`` (s) from ``config``'s initial state under its
    constant activations, then solved to the static equilibrium it is approaching."""
    params, state0, schedule, _ = build_run(config)
    traj = simulate(params, state0, schedule, np.array([0.0, settle_s]),
                    control=build_control(config, params), progress=progress)
    act = np.asarray(traj.activations[-1])
    eq = solve_equilibrium(params, act, traj.positions[-1])
    state = ArmState(eq.positions, jnp.zeros_like(eq.positions))
    return ProbeCase("bent_equilibrium", "bent arm, static equilibrium", params, state, act,
                     float(settle_s))


def _metrics(K, tangent):
    """(tangential stiffness N/m, size (N/m)^2, orientation deg, delta orientation deg) of K."""
    em = ellipse_metrics(jnp.asarray(K), jnp.asarray(tangent))
    return (np.asarray(em.tangential_stiffness), np.asarray(em.size),
            np.asarray(em.orientation_deg), np.asarray(em.delta_orientation_deg))


METRICS = ("tangential_stiffness", "size", "orientation", "delta_orientation")
METRIC_ATTRS = {
    "tangential_stiffness": {"units": "N/m", "long_name": "t^T K t, t the local arm tangent"},
    "size": {"units": "(N/m)^2", "long_name": "ellipse area pi eig_major eig_minor"},
    "orientation": {"units": "degree", "long_name": "angle of the major axis from +x"},
    "delta_orientation": {"units": "degree", "long_name": "major axis minus local tangent, in (-90, 90]"},
}


def _case_results(case: ProbeCase, settings: ProbeIntervalStudyConfig, probe_cfg: ProbeConfig,
                  sites: np.ndarray, bar) -> dict:
    """Every estimate and limit at one case, as NumPy arrays (variants in model.static_variants order:
    the study's ``[probe]`` definition first, for every case alike, whatever the case's own
    configuration names)."""
    params = dataclasses.replace(case.params, static_pressure_load=probe_cfg.static_pressure_load)
    model = OctopusArmModel(params, probe_steps=probe_cfg.steps, force_split=probe_cfg.force_split)
    states = ArmState(case.state.positions[None], case.state.velocities[None])
    acts = jnp.asarray(case.activation)[None]
    tangent = np.asarray(geometry.boundary_tangents(case.state.positions))[sites + 1]
    out = {"tangent": tangent, "variants": [v.value for v in model.static_variants]}

    small = []
    every = np.arange(model.n_sites)
    for dt in settings.intervals_s:
        m = OctopusArmModel(case.params, probe_steps=probe_steps_at(settings, probe_cfg, dt),
                            force_split=probe_cfg.force_split)
        # every site, then the requested ones: the robustness study's compiled limit, for
        # every interval's step count (traced), not one compilation per count (13 s each)
        small.append(np.asarray(linear_response_stiffness(m, states, acts, every, dt).K[0])[sites])
        bar.update(1)
    out["small_K"] = np.stack(small, axis=-3)  # (S, V, I, 2, 2)

    finite, err_major = [], []
    for dt in settings.finite_intervals_s:
        m = OctopusArmModel(case.params, probe_steps=probe_steps_at(settings, probe_cfg, dt),
                            force_split=probe_cfg.force_split)
        # every site with the default batching, then the requested ones: the same compiled probe
        # as the reaching and bending studies' (one compilation less in `octoarm reproduce`)
        probe = ProbeSettings(force_n=probe_cfg.force_n, interval_s=dt,
                              n_directions=probe_cfg.n_directions)
        field = measure_stiffness(m, states, acts, every, probe, progress=False)
        fits = [stiffness_field(field.probes, variant=v) for v in range(len(out["variants"]))]
        finite.append(np.stack([np.asarray(f.K[0])[sites] for f in fits], axis=1))  # (S, V, 2, 2)
        err_major.append(np.stack([np.asarray(f.fit.eig_error_major[0])[sites] for f in fits], axis=1))
        bar.update(1)
    out["finite_K"] = np.stack(finite, axis=-3)
    out["finite_eig_error_major"] = np.stack(err_major, axis=-1)

    inst = instantaneous_limit(model, states, acts, sites)
    out["inst_K"] = np.asarray(inst.K_displacement[0])  # (S, V, 2, 2)
    out["inst_finite"] = np.asarray(inst.finite[0])
    out["inst_divergence"] = np.asarray(inst.divergence[0])
    rel = relaxed_limit(model, states, acts, sites)
    out["rel_K"] = np.asarray(rel.K[0])
    out["rel_singular"] = np.asarray(rel.singular[0])
    out["rel_stable"] = bool(rel.stable[0])
    out["rel_min_eig"] = float(rel.hessian_eigenvalues[0, 0])
    out["rel_max_eig"] = float(rel.hessian_eigenvalues[0, -1])
    out["rel_residual"] = float(rel.equilibrium_residual[0])
    bar.update(1)
    return out


def _finite_or_zero(values, valid):
    return np.where(valid, values, 0.0)


def probe_interval_dataset(cases: list[ProbeCase], settings: ProbeIntervalStudyConfig,
                           probe_cfg: ProbeConfig, *, progress: bool = True) -> xr.Dataset:
    """Compute every estimate and limit at every case and return the study's Dataset.

    Dims: case, site, static_pressure_load (the two static-force
    definitions), probe_interval_s, finite_probe_interval_s, row, col.
    Values that do not exist (the relaxed limit where ``relaxed_singular``,
    the WITH_EXTERNAL instantaneous limit) are stored as 0 and flagged, so
    that the file holds only finite numbers.
    """
    n_segments = {c.params.n_segments for c in cases}
    if len(n_segments) != 1:
        raise ValueError(f"every case must have the same number of segments, got {sorted(n_segments)}")
    sites = site_indices(n_segments.pop(), settings.site_fractions)
    n_steps = len(cases) * (len(settings.intervals_s) + len(settings.finite_intervals_s) + 1)
    with ProgressBar(total=n_steps, unit="probe set", delay=3.0, disable=not progress) as bar:
        res = [_case_results(c, settings, probe_cfg, sites, bar) for c in cases]
    variants = res[0]["variants"]

    def stack(key):
        return np.stack([r[key] for r in res])

    tangent = stack("tangent")  # (C, S, 2)
    t_b = tangent[:, :, None, None, :]
    data = {}
    for prefix, key, dim in (("small_force", "small_K", "probe_interval_s"),
                             ("finite", "finite_K", "finite_probe_interval_s")):
        K = stack(key)  # (C, S, V, I, 2, 2)
        dims = ("case", "site", "static_pressure_load", dim)
        valid = np.all(np.isfinite(K), axis=(-1, -2))
        for name, values in zip(METRICS, _metrics(np.where(valid[..., None, None], K, 0.0), t_b)):
            data[f"{prefix}_{name}"] = (dims, _finite_or_zero(values, valid), METRIC_ATTRS[name])
        data[f"{prefix}_K"] = (dims + ("row", "col"), _finite_or_zero(K, valid[..., None, None]),
                               {"units": "N/m", "long_name": "-dF_static = K dx"})
        data[f"{prefix}_valid"] = (dims, valid, {"long_name": "the probe runs stayed finite"})
    data["finite_eig_error_major"] = (("case", "site", "static_pressure_load",
                                       "finite_probe_interval_s"), stack("finite_eig_error_major"),
                                      {"units": "1", "long_name": "relative error of the larger eigenvalue"})

    t_l = tangent[:, :, None, :]
    inst_K, inst_fin = stack("inst_K"), stack("inst_finite")
    for name, values in zip(METRICS, _metrics(inst_K, t_l)):
        data[f"instantaneous_{name}"] = (("case", "site", "static_pressure_load"),
                                         _finite_or_zero(values, inst_fin), METRIC_ATTRS[name])
    data["instantaneous_K"] = (("case", "site", "static_pressure_load", "row", "col"),
                               _finite_or_zero(inst_K, inst_fin[..., None, None]), {"units": "N/m"})
    data["instantaneous_exists"] = (("case", "site", "static_pressure_load"), inst_fin,
                                    {"long_name": "the dt -> 0 limit is finite (else K ~ C / dt^2)"})
    div = stack("inst_divergence")
    data["divergence_C"] = (("case", "site", "static_pressure_load", "row", "col"), div,
                            {"units": "N s^2/m", "long_name": "C = lim dt^2 K(dt)"})
    data["divergence_tangential"] = (("case", "site", "static_pressure_load"),
                                     np.einsum("csi,csvij,csj->csv", tangent, div, tangent),
                                     {"units": "N s^2/m", "long_name": "t^T C t"})

    rel_K, rel_sing = stack("rel_K"), stack("rel_singular")
    rel_ok = ~rel_sing[:, :, None]
    safe = np.where(rel_ok[..., None, None], rel_K, 0.0)
    for name, values in zip(METRICS, _metrics(safe, t_l)):
        data[f"relaxed_{name}"] = (("case", "site", "static_pressure_load"),
                                   _finite_or_zero(values, rel_ok), METRIC_ATTRS[name])
    data["relaxed_K"] = (("case", "site", "static_pressure_load", "row", "col"), safe, {"units": "N/m"})
    data["relaxed_singular"] = (("case", "site"), rel_sing,
                                {"long_name": "no positive-definite reduced stiffness: no relaxed limit"})
    data["relaxed_stable"] = (("case",), np.array([r["rel_stable"] for r in res]))
    data["relaxed_min_eigenvalue"] = (("case",), np.array([r["rel_min_eig"] for r in res]),
                                      {"units": "N/m", "long_name": "smallest eigenvalue of H"})
    data["relaxed_max_eigenvalue"] = (("case",), np.array([r["rel_max_eig"] for r in res]),
                                      {"units": "N/m"})
    data["equilibrium_residual"] = (("case",), np.array([r["rel_residual"] for r in res]),
                                    {"units": "N", "long_name": "max |Z^T F_static|: 0 at a static equilibrium"})
    data["site_tangent"] = (("case", "site", "component"), tangent, {"units": "1"})
    data["probe_steps"] = (("probe_interval_s",),
                           np.array([probe_steps_at(settings, probe_cfg, dt)
                                     for dt in settings.intervals_s]))
    params = cases[0].params
    arc = np.asarray(params.rest_arc_positions)[sites + 1]
    ds = xr.Dataset(
        data,
        coords={
            "case": [c.name for c in cases],
            "case_description": ("case", [c.description for c in cases]),
            "case_time_s": ("case", [c.time_s for c in cases], {"units": "s"}),
            "site": sites,
            "site_boundary": ("site", sites + 1),
            "site_arc_position": ("site", arc, {"units": "m", "long_name": "rest arc position"}),
            "static_pressure_load": variants,
            "probe_interval_s": ("probe_interval_s", np.asarray(settings.intervals_s),
                                 {"units": "s", "long_name": "dt_probe"}),
            "finite_probe_interval_s": ("finite_probe_interval_s",
                                        np.asarray(settings.finite_intervals_s), {"units": "s"}),
            "row": ["x", "y"], "col": ["x", "y"], "component": ["x", "y"],
        },
    )
    ds.attrs.update(probe_force_n=float(probe_cfg.force_n),
                    default_probe_interval_s=float(probe_cfg.interval_s),
                    short_probe_steps=int(probe_cfg.steps),
                    long_probe_steps=int(settings.long_probe_steps))
    return ds


def _first_within(dts, values, target, *, from_end: bool) -> float | None:
    """The interval nearest the limit's end beyond which every estimate is within WITHIN of target."""
    ok = np.abs(values / target - 1.0) <= WITHIN
    if from_end:  # longest run of ok intervals reaching the longest interval
        if not ok[-1]:
            return None
        i = len(ok) - 1
        while i > 0 and ok[i - 1]:
            i -= 1
        return float(dts[i])
    if not ok[0]:
        return None
    i = 0
    while i < len(ok) - 1 and ok[i + 1]:
        i += 1
    return float(dts[i])


def probe_interval_summary(ds: xr.Dataset) -> dict:
    """Per case and static-force definition: the 2 ms estimate against both limits (tangential
    stiffness, median over the sites where the limit exists) and the intervals within
    ``WITHIN`` (10 %) of each limit, plus where the relaxed limit is singular."""
    dts = ds["probe_interval_s"].values
    default_dt = float(ds.attrs["default_probe_interval_s"])
    i2 = int(np.argmin(np.abs(dts - default_dt)))
    f2 = int(np.argmin(np.abs(ds["finite_probe_interval_s"].values - default_dt)))
    cases = {}
    for ci, case in enumerate(ds["case"].values):
        per_var = {}
        for vi, var in enumerate(ds["static_pressure_load"].values):
            est = ds["finite_tangential_stiffness"].values[ci, :, vi, f2]
            small = ds["small_force_tangential_stiffness"].values[ci, :, vi]
            inst = ds["instantaneous_tangential_stiffness"].values[ci, :, vi]
            has_inst = ds["instantaneous_exists"].values[ci, :, vi]
            rel = ds["relaxed_tangential_stiffness"].values[ci, :, vi]
            has_rel = ~ds["relaxed_singular"].values[ci]
            entry = {
                "estimate_2ms_tangential_N_per_m": est.tolist(),
                "small_force_2ms_tangential_N_per_m": small[:, i2].tolist(),
                "instantaneous_tangential_N_per_m": [float(v) if h else None for v, h in zip(inst, has_inst)],
                "relaxed_tangential_N_per_m": [float(v) if h else None for v, h in zip(rel, has_rel)],
                "divergence_tangential_N_s2_per_m": ds["divergence_tangential"].values[ci, :, vi].tolist(),
            }
            if has_inst.any():
                entry["median_estimate_over_instantaneous"] = float(np.median(est[has_inst] / inst[has_inst]))
                entry["intervals_within_10pct_of_instantaneous_up_to_s"] = [
                    _first_within(dts, small[s], inst[s], from_end=False) if has_inst[s] else None
                    for s in range(small.shape[0])]
            if has_rel.any():
                entry["median_estimate_over_relaxed"] = float(np.median(est[has_rel] / rel[has_rel]))
                entry["intervals_within_10pct_of_relaxed_from_s"] = [
                    _first_within(dts, small[s], rel[s], from_end=True) if has_rel[s] else None
                    for s in range(small.shape[0])]
            per_var[str(var)] = entry
        cases[str(case)] = {
            "description": str(ds["case_description"].values[ci]),
            "relaxed_limit_exists_at_sites": (~ds["relaxed_singular"].values[ci]).tolist(),
            "relaxed_stable": bool(ds["relaxed_stable"].values[ci]),
            "relaxed_min_eigenvalue_N_per_m": float(ds["relaxed_min_eigenvalue"].values[ci]),
            "equilibrium_residual_N": float(ds["equilibrium_residual"].values[ci]),
            "variants": per_var,
        }
    return {
        "default_probe_interval_s": default_dt,
        "probe_force_n": float(ds.attrs["probe_force_n"]),
        "short_probe_steps": int(ds.attrs["short_probe_steps"]),
        "sites": ds["site"].values.tolist(),
        "site_arc_position_m": ds["site_arc_position"].values.tolist(),
        "probe_intervals_s": dts.tolist(),
        "finite_probe_intervals_s": ds["finite_probe_interval_s"].values.tolist(),
        "cases": cases,
        "definitions": "tangential stiffness t^T K t (N/m); estimate = the 16-direction fit at "
        "F_ext = probe_force_n; within 10 %: |small-force estimate / limit - 1| <= 0.1 at every "
        "interval up to (instantaneous) or from (relaxed) the stated one",
    }


def _reference_case(summary: dict) -> str:
    """The case the comparison rows quote: the reach's last state (nearest equilibrium)."""
    reach = [name for name in summary["cases"] if name.startswith("reach")]
    return reach[-1] if reach else next(iter(summary["cases"]))


def probe_interval_comparisons(summary: dict) -> tuple[Comparison, ...]:
    """Rows for the report: the interval used and why, and how far its estimate is from each limit."""
    ref = _reference_case(summary)
    case = summary["cases"][ref]
    co = case["variants"].get("configuration_only", {})
    we = case["variants"].get("with_external", {})
    r_co = co.get("median_estimate_over_relaxed")
    r_we = we.get("median_estimate_over_relaxed")
    i_co = co.get("median_estimate_over_instantaneous")
    desc = case["description"]

    def fmt(x):
        return "n/a" if x is None else f"{x:.3g}"

    rows = [
        Comparison(
            "Sec. III", "probe interval dt_probe used by the reproduction (s)", "not stated",
            f"{summary['default_probe_interval_s']:g} s ([probe] interval_s), "
            f"{summary['short_probe_steps']} Rodas4 steps",
            value=summary["default_probe_interval_s"], agrees=None,
            explanation=(
                "Chosen short against the 1 s motion (the wave front moves 0.5 mm) and against "
                "the ~0.1 s viscoelastic relaxation of an active muscle, so that K describes the "
                "configuration at t0. The estimate is not converged in dt: it lies between the "
                "instantaneous limit (dt -> 0, only the pushed nodes and what the constraint drags "
                "move) and the relaxed limit (dt -> infinity, the rest of the arm in equilibrium); "
                f"at {desc} the 2 ms estimate / relaxed limit is {fmt(r_co)} (configuration-only "
                f"static force) and {fmt(r_we)} (with the external-load pressure), and the "
                f"configuration-only estimate / instantaneous limit is {fmt(i_co)}. Figure "
                "fig_probe_interval.png shows the whole dependence."),
        ),
    ]
    for var, entry in (("configuration_only", co), ("with_external", we)):
        if entry.get("median_estimate_over_relaxed") is not None:
            rows.append(Comparison(
                "beyond the paper", f"2 ms estimate / relaxed limit, tangential, {var}, {desc} (median over sites)",
                "(no limit computed)", fmt(entry["median_estimate_over_relaxed"]),
                value=entry["median_estimate_over_relaxed"], agrees=None))
        if entry.get("median_estimate_over_instantaneous") is not None:
            rows.append(Comparison(
                "beyond the paper", f"2 ms estimate / instantaneous limit, tangential, {var}, {desc} (median over sites)",
                "(no limit computed)", fmt(entry["median_estimate_over_instantaneous"]),
                value=entry["median_estimate_over_instantaneous"], agrees=None))
    missing = [summary["cases"][c]["description"] for c in summary["cases"]
               if not all(summary["cases"][c]["relaxed_limit_exists_at_sites"])]
    rows.append(Comparison(
        "beyond the paper", "states without a relaxed limit", "(not discussed)",
        ", ".join(missing) if missing else "none", agrees=None,
        explanation=("The reduced stiffness of the constrained static system is not positive "
                     "definite there: during the reach the arm is moving and the constraint's "
                     "pressure term makes it indefinite, and the barely activated distal arm has "
                     "almost no stiffness; no equilibrium for a long probe to settle into.")
        if missing else ""))
    rows.append(Comparison(
        "beyond the paper", "instantaneous limit with the external-load pressure counted as static",
        "(not discussed)", "infinite: K ~ C / dt^2", agrees=None,
        explanation=("With StaticPressureLoad.WITH_EXTERNAL the pressure answers the probe force "
                     "before anything moves, so dF stays finite while dx ~ dt^2; the tangential "
                     "estimate grows without bound as dt shrinks (tests/test_stiffness_limits.py).")))
    return tuple(rows)


class ProbeIntervalStudy(AbstractStudy):
    """The stiffness estimate against the probe interval, with its instantaneous and relaxed limits.

    The states of the reach come from the reaching study's dataset; the bent
    arm (``include_bent_arm``) from ``bent_arm_config`` (a packaged
    configuration's name, or a TOML path).
    """

    entry = registry_entry("probe_interval")

    def _bent_config(self, cfg: Config) -> Config:
        return parse_config(resolve_reference(cfg.study.probe_interval.bent_arm_config))

    def identity(self, cfg: Config, inputs: StudyInputs) -> dict:
        settings = cfg.study.probe_interval
        bent = self._bent_config(cfg).simulation_dict() if settings.include_bent_arm else None
        return {
            "study": {"probe_interval": cfg.to_dict(study=self.name)["study"]["probe_interval"]},
            "probe": cfg.to_dict()["probe"],
            "reaching": {"dataset": read_config(inputs.reaching)},
            **({"bending": bent} if bent is not None else {}),
        }

    def compute(self, cfg: Config, inputs: StudyInputs, *, progress: bool) -> xr.Dataset:
        settings = cfg.study.probe_interval
        cases = reaching_cases(settings.reaching_times_s, dataset=inputs.reaching,
                               progress=progress)
        if settings.include_bent_arm:
            cases.append(bent_case(self._bent_config(cfg), settings.bend_settle_s,
                                   progress=progress))
        return probe_interval_dataset(cases, settings, cfg.probe, progress=progress)

    def summarise(self, ds: xr.Dataset, extra) -> dict:
        return probe_interval_summary(ds)

    def comparisons(self, summary) -> tuple[Comparison, ...]:
        return probe_interval_comparisons(summary)

    def figures(self, ds: xr.Dataset, out: Path) -> dict[str, Path]:
        from octoarm.plot.probe_interval import figure_probe_interval
        from octoarm.plot._style import save_figure

        return {"fig_probe_interval": save_figure(figure_probe_interval(ds),
                                                 out / "fig_probe_interval.png")}
