"""The robustness study (Held et al. 2012, Section VI, Figure 13; STIFFNESS.md 4d).

The paper repeats the tangential-stiffness measurement at the end of the
reach with a probe force F_ext = 0.1 N against the 0.01 N baseline and
reports the change per segment: under 1 % for segments 1 to 15, up to 41 %
for the last five (the thin tip). This study does that, and maps where the
estimate is trustworthy:

* the end-of-reaching state (positions, velocities and activations at the
  last time of the reaching study's dataset) is probed at every site with
  every probe force F of the sweep (default 0.001 ... 0.1 N) at the default
  interval dt_probe = 2 ms, and with 0.001, 0.01 and 0.1 N at the other
  intervals (default 0.5 ... 8 ms; ``[study.robustness] interval_forces_n``);
* the exact small-force limit K_lin (:mod:`octoarm.stiffness.linear`) at each
  interval is the F -> 0 reference;
* per site, with the tangential stiffness k = t^T K t (t the local tangent at
  t0)::

      percent change            = 100 (k(F, dt) - k(0.01 N, dt)) / k(0.01 N, dt)
      percent error vs limit    = 100 (k(F, dt) - k_lin(dt)) / k_lin(dt)
      interval percent change   = 100 (k(0.01 N, dt) - k(0.01 N, 2 ms)) / k(0.01 N, 2 ms)

Segments are numbered 1..N from the base as in the paper's Figure 13:
site s is boundary s + 1, the distal end of segment s + 1, so "segment n"
is site n - 1 (the clamped base boundary 0 is not probed).

The 16 probe directions come in opposite pairs, so the even terms of the
probe response cancel in the least-squares fit and k(F) = k_lin + c F^2 +
O(F^4) (tests/test_stiffness_linear.py); where that law holds, the percent
change between 0.1 N and 0.01 N is about 99 % of the error at 0.1 N.

Every probe run of one (interval, force) pair is one call of the batched
probe engine (all sites x 16 directions); force and interval enter the
compiled function as traced values, so the whole sweep compiles once (and
the linear limit once). A site whose probes go unstable at some pair
(non-finite runs, :func:`~octoarm.stiffness.probe.probe_runs`) is recorded as NaN with
``unstable`` set, not raised, and the other sites of that pair are kept.
Figure 13's pair is rerun at segments 15 to N with 4 times the fixed probe
steps (``steps_check``), to show how much of the distal change is the
fixed-step integration of the large tip motion rather than the force.

Alternatives of the documented choices, from the same runs: the other
static-pressure definition (``*_alt``, StaticPressureLoad); the force split
ForceSplit.HALF (each node F/2), which is EACH at F/2, read off the sweep
(0.05 vs 0.005 N); and every swept probe interval.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import xarray as xr

from octoarm.experiments.common import (
    AbstractStudy,
    Comparison,
    StudyInputs,
    check_reaching_dataset,
    fmt,
    reaching_config_of,
)
from octoarm.experiments.registry import entry as registry_entry
from octoarm.io.config import Config, LinearLimitWhere, RobustnessStudyConfig, build_params
from octoarm.model.posture import ArmState
from octoarm.stiffness.interface import ForceSplit, OctopusArmModel
from octoarm.stiffness.probe import DEFAULT_DIRECTIONS
from octoarm.stiffness.sweep import ProbeSweep, percent_change, probe_sweep

#: The paper's Section VI numbers.
PAPER_ROBUSTNESS = {
    "baseline_force_n": 0.01,
    "large_force_n": 0.1,
    "n_proximal_segments": 15,
    "proximal_max_change_pct": 1.0,  # "less than 1 percent" for segments 1-15
    "distal_max_change_pct": 41.0,  # "up to 41%" for the last 5 segments
}
#: An estimate counts as trustworthy where it is within this of the exact F -> 0 limit (%).
TRUST_PCT = 1.0
#: Relative errors below this are rounding, not the O(F^2) nonlinearity, and are
#: left out of the convergence-order fit (float64 probe differences of ~1e-7 m).
ORDER_FIT_FLOOR = 1e-9


def grid_index(grid, value: float) -> int:
    """Index of ``value`` in a sweep grid (to 1e-12 relative)."""
    return int(np.flatnonzero(np.isclose(grid, value, rtol=1e-12, atol=0.0))[0])


def probed_pairs(settings: RobustnessStudyConfig) -> np.ndarray:
    """(intervals, forces) bool: the pairs the study probes."""
    forces = np.asarray(settings.forces_n, dtype=np.float64)
    out = np.zeros((len(settings.intervals_s), forces.size), dtype=bool)
    out[grid_index(settings.intervals_s, settings.baseline_interval_s)] = True
    if settings.interval_forces_n == "all":
        out[:] = True
    else:
        out[:, np.isclose(forces[:, None], np.asarray(settings.interval_forces_n)[None],
                          rtol=1e-12, atol=0.0).any(axis=1)] = True
    return out


def linear_intervals(settings: RobustnessStudyConfig) -> np.ndarray:
    """(intervals,) bool: where the study computes the exact F -> 0 limit."""
    out = np.full(len(settings.intervals_s), settings.linear is LinearLimitWhere.EVERY_INTERVAL)
    if settings.linear is LinearLimitWhere.BASELINE_INTERVAL:
        out[grid_index(settings.intervals_s, settings.baseline_interval_s)] = True
    return out


def steps_check_sites(n_sites: int) -> np.ndarray:
    """Sites of the step-convergence check: segments 15 to N (the last proximal one and the tip)."""
    n_prox = min(PAPER_ROBUSTNESS["n_proximal_segments"], n_sites)
    return np.arange(n_prox - 1, n_sites)


def reaching_end_state(reaching: xr.Dataset) -> tuple[OctopusArmModel, ArmState, jax.Array, float]:
    """The probeable arm and its state at the last time of a reaching study dataset.

    Rebuilds the :class:`~octoarm.model.params.ArmParams` from the stored
    configuration and takes positions (m), velocities (m/s) and activations
    at the last time. The model uses the reaching study's probe steps and
    force split. Returns ``(model, state, activation, time_s)``.
    """
    check_reaching_dataset(reaching)
    cfg = reaching_config_of(reaching)
    params = build_params(cfg)
    probe_steps = int(reaching.attrs.get("probe_steps", cfg.probe.steps))
    split = ForceSplit(str(reaching.attrs.get("probe_force_split", cfg.probe.force_split.value)))
    model = OctopusArmModel(params, probe_steps=probe_steps, force_split=split)
    last = reaching.isel(time=-1)
    state = ArmState(jnp.asarray(last["positions"].values), jnp.asarray(last["velocities"].values))
    activation = jnp.asarray(last["activations"].values)
    return model, state, activation, float(last["time"].values)


def compile_end_state_limit(cfg: Config) -> None:
    """Compile the exact small-force limit of one state at every site, by taking it at the
    initial state of ``cfg``: the kernel that this study's sweep and the probe-interval study
    call (:func:`~octoarm.stiffness.linear.linear_response_stiffness`; the step count is
    traced, so one kernel serves both). With the persistent compilation cache on, ``octoarm
    reproduce`` compiles it in its second process while the first finishes the reach
    (:mod:`octoarm.experiments.reproduce`)."""
    from octoarm.experiments.reaching import initial_probe_inputs
    from octoarm.stiffness.linear import linear_response_stiffness

    model, states, activation = initial_probe_inputs(cfg)
    linear_response_stiffness(model, states, activation, np.arange(model.n_sites),
                              cfg.probe.interval_s)


def robustness_dataset(model: OctopusArmModel, sweep: ProbeSweep, settings: RobustnessStudyConfig,
                       time_s: float, check: ProbeSweep | None = None,
                       check_steps: int = 0) -> xr.Dataset:
    """The study's Dataset over (probe_interval_s, force_n, site) from a :class:`ProbeSweep`.

    ``check``: optional sweep of the baseline and large forces at the
    baseline interval with ``check_steps`` probe steps (the step-convergence
    check of Figure 13).
    """
    params = model.params
    sites = np.asarray(sweep.sites)
    jf = grid_index(settings.forces_n, settings.baseline_force_n)
    ji = grid_index(settings.intervals_s, settings.baseline_interval_s)
    d3 = ("probe_interval_s", "force_n", "site")
    data = {}
    for v, suffix in enumerate(("", "_alt")[: sweep.K.shape[3]]):
        tan = np.asarray(sweep.tangential(v))
        tan_lin = np.asarray(sweep.tangential_linear(v))
        load = model.static_variants[v].value
        data[f"tangential_stiffness{suffix}"] = (d3, tan, {
            "units": "N/m", "long_name": "tangential stiffness t^T K t", "static_pressure_load": load})
        data[f"tangential_stiffness_linear{suffix}"] = (("probe_interval_s", "site"), tan_lin, {
            "units": "N/m", "long_name": "tangential stiffness of the exact F -> 0 limit",
            "static_pressure_load": load})
        data[f"percent_change{suffix}"] = (d3, percent_change(tan, tan[:, jf : jf + 1]), {
            "units": "%", "static_pressure_load": load,
            "long_name": f"100 (k(F) - k({settings.baseline_force_n} N)) / k({settings.baseline_force_n} N)"
                         " at the same interval"})
        data[f"percent_error_vs_linear{suffix}"] = (d3, percent_change(tan, tan_lin[:, None]), {
            "units": "%", "static_pressure_load": load,
            "long_name": "100 (k(F) - k_lin) / k_lin at the same interval"})
        data[f"interval_percent_change{suffix}"] = (("probe_interval_s", "site"),
                                                    percent_change(tan[:, jf], tan[ji, jf][None]), {
            "units": "%", "static_pressure_load": load,
            "long_name": f"100 (k(dt) - k({settings.baseline_interval_s} s)) / "
                         f"k({settings.baseline_interval_s} s) at {settings.baseline_force_n} N"})
    data["perpendicular_stiffness"] = (d3, np.asarray(sweep.perpendicular(0)), {"units": "N/m"})
    data["K"] = (d3 + ("row", "col"), np.asarray(sweep.K)[:, :, :, 0], {
        "units": "N/m", "long_name": "stiffness matrix, -dF_static = K dx"})
    data["K_linear"] = (("probe_interval_s", "site", "row", "col"), np.asarray(sweep.K_linear)[:, :, 0],
                        {"units": "N/m", "long_name": "exact F -> 0 limit of K"})
    data["relative_residual"] = (d3, np.asarray(sweep.relative_residual)[..., 0], {"units": "1"})
    data["unstable"] = (d3, np.asarray(sweep.unstable), {
        "long_name": "this site's probes went non-finite at this (interval, force); values NaN"})
    data["probed"] = (("probe_interval_s", "force_n"), np.asarray(sweep.probed), {
        "long_name": "this (interval, force) was probed; values NaN where not"})
    data["linear_unstable"] = (("probe_interval_s", "site"), np.asarray(sweep.linear_unstable), {
        "long_name": "the F -> 0 limit at this interval and site is non-finite; values NaN"})
    if check is not None:
        tan_c = np.asarray(check.tangential(0))[0]  # (2, C): baseline and large force
        dims_c = ("check_force_n", "check_site")
        data["tangential_stiffness_steps_check"] = (dims_c, tan_c, {
            "units": "N/m", "probe_steps": int(check_steps),
            "long_name": f"tangential stiffness at {settings.baseline_interval_s} s with "
                         f"{check_steps} probe steps instead of {model.probe_steps}"})
        data["percent_change_steps_check"] = (("check_site",), percent_change(tan_c[1], tan_c[0]), {
            "units": "%", "probe_steps": int(check_steps),
            "long_name": "Figure 13's change with the finer probe steps"})
        data["unstable_steps_check"] = (dims_c, np.asarray(check.unstable)[0])
    data["site_point"] = (("site", "component"), np.asarray(sweep.point), {"units": "m"})
    data["site_tangent"] = (("site", "component"), np.asarray(sweep.tangent), {"units": "1"})
    ds = xr.Dataset(
        data,
        coords={
            "probe_interval_s": ("probe_interval_s", np.asarray(sweep.intervals_s),
                                 {"units": "s", "long_name": "probe interval dt_probe"}),
            "force_n": ("force_n", np.asarray(sweep.forces_n),
                        {"units": "N", "long_name": "probe force F_ext"}),
            "site": sites,
            "segment": ("site", sites + 1, {"long_name": "segment number (site s: distal end of "
                                                         "segment s + 1)"}),
            "site_boundary": ("site", sites + 1),
            "site_arc_position": ("site", np.asarray(params.rest_arc_positions)[sites + 1],
                                  {"units": "m", "long_name": "rest arc position"}),
            "row": ["x", "y"], "col": ["x", "y"], "component": ["x", "y"],
        },
    )
    if check is not None:
        check_sites = np.asarray(check.sites)
        ds = ds.assign_coords(
            check_force_n=("check_force_n", np.asarray(check.forces_n), {"units": "N"}),
            check_site=("check_site", check_sites, {"long_name": "site of the step check"}),
            check_segment=("check_site", check_sites + 1),
        )
    ds.attrs.update(
        reaching_time_s=float(time_s),
        baseline_force_n=float(settings.baseline_force_n),
        large_force_n=float(settings.large_force_n),
        baseline_interval_s=float(settings.baseline_interval_s),
        probe_steps=int(model.probe_steps),
        probe_force_split=model.force_split.value,
        probe_directions=DEFAULT_DIRECTIONS,
        static_pressure_load=model.static_variants[0].value,
        static_pressure_load_alt=model.static_variants[1].value,
    )
    return ds


#: Variables that hold NaN where a probe went unstable.
NAN_VARIABLES = ("tangential_stiffness", "percent_change", "percent_error_vs_linear",
                 "interval_percent_change", "perpendicular_stiffness", "K", "relative_residual")
# (prefixes: tangential_stiffness covers tangential_stiffness_linear and the _alt and
# _steps_check variants, K covers K_linear)


def _max_abs(x) -> float | None:
    x = np.abs(np.asarray(x, dtype=np.float64))
    x = x[np.isfinite(x)]
    return float(x.max()) if x.size else None


def _regions(n_sites: int) -> dict[str, np.ndarray]:
    """Site indices of the paper's segments 1-15 and of the rest (16-20 for N = 20)."""
    n_prox = min(PAPER_ROBUSTNESS["n_proximal_segments"], n_sites)
    return {"proximal": np.arange(n_prox), "distal": np.arange(n_prox, n_sites)}


def _convergence_order(ds: xr.Dataset, ji: int, sites: np.ndarray) -> float | None:
    """Median over ``sites`` of the log-log slope of |k(F) - k_lin| against F at interval ``ji``."""
    err = np.abs(ds["percent_error_vs_linear"].values[ji]) / 100.0  # (F, S)
    logf = np.log(ds["force_n"].values)
    slopes = []
    for s in sites:
        ok = np.isfinite(err[:, s]) & (err[:, s] > ORDER_FIT_FLOOR)
        if ok.sum() >= 2:
            slopes.append(np.polyfit(logf[ok], np.log(err[ok, s]), 1)[0])
    return float(np.median(slopes)) if slopes else None


def robustness_summary(ds: xr.Dataset) -> dict:
    """Figure 13 against the paper, the alternatives, and where the estimate is trustworthy.

    Definitions: segments are site + 1; *proximal* = segments 1-15, *distal*
    = the rest; changes are 100 (k(F) - k(0.01 N)) / k(0.01 N) of the
    tangential stiffness at the same interval; *errors* are against the
    exact F -> 0 limit at the same interval; the *trustworthy force* of a
    region is the largest swept force whose error is below
    :data:`TRUST_PCT` at every site of the region (None: none is); the
    ForceSplit.HALF alternative at F equals the default EACH at F / 2
    (the load is linear in the force), read off the sweep where F / 2 and
    0.005 N are swept.
    """
    forces = ds["force_n"].values
    intervals = ds["probe_interval_s"].values
    base_f = ds.attrs["baseline_force_n"]
    large_f = ds.attrs["large_force_n"]
    base_i = ds.attrs["baseline_interval_s"]
    jf = int(np.flatnonzero(np.isclose(forces, base_f))[0])
    jl = int(np.flatnonzero(np.isclose(forces, large_f))[0])
    ji = int(np.flatnonzero(np.isclose(intervals, base_i))[0])
    n_s = ds.sizes["site"]
    regions = _regions(n_s)
    segments = ds["segment"].values

    def fig13(var: str, i: int = ji, j_large: int = jl, j_base: int | None = None) -> dict:
        if j_base is None:
            change = ds[var].values[i, j_large]
        else:
            tan = ds[var].values
            change = percent_change(tan[i, j_large], tan[i, j_base])
        out = {"percent_change_per_segment": [None if not np.isfinite(c) else float(c) for c in change]}
        for name, idx in regions.items():
            a = np.abs(change[idx])
            ok = np.isfinite(a)
            out[f"{name}_max_abs_pct"] = float(a[ok].max()) if ok.any() else None
            out[f"{name}_argmax_segment"] = int(segments[idx][ok][np.argmax(a[ok])]) if ok.any() else None
        return out

    summary: dict = {
        "definition": "percent change of the tangential stiffness t^T K t at every site at the end "
        f"of reaching (t = {ds.attrs['reaching_time_s']:g} s), probe force {large_f:g} N against "
        f"{base_f:g} N, probe interval {base_i * 1e3:g} ms; segment n is site n - 1, the boundary at "
        "the distal end of segment n",
        "segments_proximal": [int(segments[i]) for i in regions["proximal"]],
        "segments_distal": [int(segments[i]) for i in regions["distal"]],
        "fig13": fig13("percent_change"),
        "paper": PAPER_ROBUSTNESS,
        "unstable_probes": [
            {"probe_interval_s": float(intervals[i]), "force_n": float(forces[j]),
             "segments": [int(x) for x in segments[ds["unstable"].values[i, j]]]}
            for i, j in np.argwhere(ds["unstable"].values.any(axis=-1))
        ],
        "linear_unstable": [
            {"probe_interval_s": float(intervals[i]),
             "segments": [int(x) for x in segments[ds["linear_unstable"].values[i]]]}
            for i in np.flatnonzero(ds["linear_unstable"].values.any(axis=-1))
        ],
    }
    if "percent_change_steps_check" in ds:
        steps = int(ds["percent_change_steps_check"].attrs["probe_steps"])
        check = {"probe_steps": steps, "probe_steps_default": int(ds.attrs["probe_steps"])}
        change_c = ds["percent_change_steps_check"].values
        tan_c = ds["tangential_stiffness_steps_check"].values
        c_sites = ds["check_site"].values
        tan = ds["tangential_stiffness"].values[ji][:, c_sites]  # (F, C)
        check["segments"] = [int(x) for x in c_sites + 1]
        for name, idx in regions.items():
            sel = np.isin(c_sites, idx)
            if not sel.any():
                continue
            check[f"{name}_max_abs_pct"] = _max_abs(change_c[sel])
            check[f"{name}_max_abs_step_effect_baseline_pct"] = _max_abs(
                percent_change(tan[jf, sel], tan_c[0, sel]))
            check[f"{name}_max_abs_step_effect_large_pct"] = _max_abs(
                percent_change(tan[jl, sel], tan_c[1, sel]))
        check["percent_change_per_segment"] = [None if not np.isfinite(c) else float(c)
                                               for c in change_c]
        check["definition"] = ("Figure 13's pair rerun with more fixed probe steps; step effect = "
                               "100 (k(default steps) - k(more steps)) / k(more steps)")
        summary["fig13_steps_check"] = check
    alts = {}
    if "percent_change_alt" in ds:
        alts["static_pressure_load_" + str(ds.attrs["static_pressure_load_alt"])] = fig13("percent_change_alt")
    half_large = np.flatnonzero(np.isclose(forces, large_f / 2))
    half_base = np.flatnonzero(np.isclose(forces, base_f / 2))
    if half_large.size and half_base.size and ds.attrs.get("probe_force_split") == ForceSplit.EACH.value:
        alts["force_split_half"] = fig13("tangential_stiffness", j_large=int(half_large[0]),
                                         j_base=int(half_base[0]))
    alts["probe_interval"] = {
        f"{dt * 1e3:g} ms": {k: v for k, v in fig13("percent_change", i=i).items()
                             if k != "percent_change_per_segment"}
        for i, dt in enumerate(intervals)
    }
    summary["alternatives"] = alts

    err = ds["percent_error_vs_linear"].values  # (I, F, S)
    trust = {}
    for name, idx in regions.items():
        if idx.size == 0:
            continue
        per_force = [_max_abs(err[ji, j][idx]) for j in range(forces.size)]
        ok = [f for f, e in zip(forces, per_force) if e is not None and e < TRUST_PCT]
        trust[name] = {
            "max_abs_error_vs_limit_pct_per_force": dict(zip([f"{f:g} N" for f in forces], per_force)),
            "largest_trustworthy_force_n": float(max(ok)) if ok else None,
            "convergence_order_in_force": _convergence_order(ds, ji, idx),
            "max_abs_error_vs_limit_pct_per_interval_at_baseline_force": {
                f"{dt * 1e3:g} ms": _max_abs(err[i, jf][idx]) for i, dt in enumerate(intervals)},
            "max_abs_interval_change_pct": {
                f"{dt * 1e3:g} ms": _max_abs(ds["interval_percent_change"].values[i][idx])
                for i, dt in enumerate(intervals)},
        }
        if "interval_percent_change_alt" in ds:
            trust[name]["max_abs_interval_change_pct_alt"] = {
                f"{dt * 1e3:g} ms": _max_abs(ds["interval_percent_change_alt"].values[i][idx])
                for i, dt in enumerate(intervals)}
    summary["sweep"] = {
        "exact_limit_computed": bool(np.isfinite(ds["tangential_stiffness_linear"].values).any()),
        "trust_threshold_pct": TRUST_PCT,
        "forces_n": [float(f) for f in forces],
        "probe_intervals_s": [float(t) for t in intervals],
        **trust,
        "definition": "error = 100 (k(F) - k_lin) / k_lin against the exact F -> 0 limit at the "
        "same interval; interval change = 100 (k(dt) - k(baseline dt)) / k(baseline dt) at the "
        "baseline force (a change of the quantity measured, not an error of the estimator)",
    }
    return summary


def _below(fig13: dict, threshold: float) -> str:
    """The segments of 1-15 whose |change| is below ``threshold`` (%), as a compact list."""
    change = fig13["percent_change_per_segment"][: PAPER_ROBUSTNESS["n_proximal_segments"]]
    segs = [n + 1 for n, c in enumerate(change) if c is not None and abs(c) < threshold]
    return ", ".join(str(x) for x in segs) if segs else "none"


DISTAL_AGREEMENT_RTOL = 0.25


def _paper_match(alts: dict) -> list[str]:
    """The swept intervals at which both of the paper's Figure 13 numbers hold."""
    paper = PAPER_ROBUSTNESS
    out = []
    for key, v in alts["probe_interval"].items():
        p, d = v["proximal_max_abs_pct"], v.get("distal_max_abs_pct")
        if p is not None and d is not None and p < paper["proximal_max_change_pct"] and abs(
                d / paper["distal_max_change_pct"] - 1.0) <= DISTAL_AGREEMENT_RTOL:
            out.append(key)
    return out


def robustness_comparisons(summary: dict) -> tuple[Comparison, ...]:
    """The rows of the paper-against-octoarm table for Section VI (from :func:`robustness_summary`).

    Every number in the explanations is read from ``summary``; the model
    choices named are those of MODEL.md 12 and STIFFNESS.md 2 that this
    study varies (probe interval, static-pressure definition, force split)
    and the probe's fixed step count.
    """
    paper = PAPER_ROBUSTNESS
    f13 = summary["fig13"]
    alts = summary["alternatives"]
    sweep = summary["sweep"]
    prox, dist = f13["proximal_max_abs_pct"], f13.get("distal_max_abs_pct")
    rows = []
    prox_ok = prox is not None and prox < paper["proximal_max_change_pct"]
    alt_text = "; ".join(
        f"{name}: {fmt(a['proximal_max_abs_pct'], '%')} (segments 1-15), "
        f"{fmt(a.get('distal_max_abs_pct'), '%')} (16-20)"
        for name, a in alts.items() if name != "probe_interval"
    )
    interval_text = ", ".join(
        f"{k}: {fmt(v['proximal_max_abs_pct'], '%')} / {fmt(v.get('distal_max_abs_pct'), '%')}"
        for k, v in alts["probe_interval"].items()
    )
    match = _paper_match(alts)
    match_text = (f"Both of the paper's numbers hold at dt_probe = {', '.join(match)} (a value of "
                  "the preset sweep, not fitted). " if match else
                  "No swept interval reproduces both of the paper's numbers. ")
    steps = summary.get("fig13_steps_check")
    steps_text = ""
    if steps:
        steps_text = (
            f"With {steps['probe_steps']} instead of {steps['probe_steps_default']} fixed probe "
            f"steps (segments {steps['segments'][0]}-{steps['segments'][-1]}), the distal maximum is "
            f"{fmt(steps.get('distal_max_abs_pct'), '%')}, and the step count moves the distal "
            f"stiffness by up to {fmt(steps.get('distal_max_abs_step_effect_baseline_pct'), '%')} at "
            f"{paper['baseline_force_n']:g} N and "
            f"{fmt(steps.get('distal_max_abs_step_effect_large_pct'), '%')} at "
            f"{paper['large_force_n']:g} N, against "
            f"{fmt(steps.get('proximal_max_abs_step_effect_large_pct'), '%')} at segment "
            f"{steps['segments'][0]}: the tip's numbers at this interval are not converged in the "
            "probe's time step. ")
    why = (
        "Most plausible cause: the probe interval dt_probe, which the paper does not state "
        "(octoarm's default 2 ms, ProbeSettings): the change grows with dt_probe because the "
        "displacement, and with it the nonlinearity of the response, grows with it. Largest "
        f"|change| by interval (segments 1-15 / 16-20): {interval_text}. {match_text}"
        f"Other documented choices at 2 ms: {alt_text}. {steps_text}The tip width and taper "
        "(MODEL.md 12.10, linear to 1 mm) set how floppy the last segments are. No parameter was "
        "tuned."
    )
    rows.append(Comparison(
        "Fig. 13", "largest |change| of tangential stiffness, 0.1 N vs 0.01 N, segments 1-15 (%)",
        "< 1 %", fmt(prox, "%"), prox, prox_ok if prox is not None else None,
        "" if prox_ok else (
            f"{fmt(prox, '%')} against the paper's < 1 % ({fmt(prox - 1.0 if prox else None)} "
            f"points above), at segment {f13['proximal_argmax_segment']}; segments below 1 %: "
            f"{_below(f13, paper['proximal_max_change_pct'])}. " + why),
    ))
    if dist is not None:
        ratio = dist / paper["distal_max_change_pct"]
        dist_ok = abs(ratio - 1.0) <= DISTAL_AGREEMENT_RTOL
        rows.append(Comparison(
            "Fig. 13", "largest |change| of tangential stiffness, 0.1 N vs 0.01 N, segments 16-20 (%)",
            "up to 41 %", fmt(dist, "%"), dist, dist_ok,
            "" if dist_ok else (
                f"{fmt(dist, '%')} against the paper's 41 % ({fmt(dist - 41.0)} points; agreement "
                f"taken as within {DISTAL_AGREEMENT_RTOL:.0%} of it), at segment "
                f"{f13['distal_argmax_segment']}. " + why),
        ))
    for name, label in (("proximal", "segments 1-15"), ("distal", "segments 16-20")):
        if name not in sweep:
            continue
        t = sweep[name]
        f_ok = t["largest_trustworthy_force_n"] if sweep["exact_limit_computed"] else None
        rows.append(Comparison(
            "Sec. VI", f"largest swept probe force within {TRUST_PCT:g} % of the exact F -> 0 limit, "
            f"{label} (N)",
            "0.1 N suffices for segments 1-15; a smaller force is needed near the tip",
            fmt(f_ok, "N"), f_ok, None,
            (f"error convergence order in F: {fmt(t['convergence_order_in_force'])} (opposite-pair "
             "directions cancel the even terms: order 2 expected)") if sweep["exact_limit_computed"]
            else "the exact limit was not computed in this run (--quick)",
        ))
        iv = t["max_abs_interval_change_pct"]
        big = max((v for v in iv.values() if v is not None), default=None)
        rows.append(Comparison(
            "Sec. VI", f"largest |change| of tangential stiffness over the probe intervals "
            f"{', '.join(iv)} against 2 ms, at 0.01 N, {label} (%)",
            "interval not stated", fmt(big, "%"), big, None,
            "the quantity itself depends on dt_probe (a definition, not an estimator error); with "
            "the reproduction's static pressure (StaticPressureLoad.WITH_EXTERNAL) the estimate "
            "scales roughly as 1/dt_probe; configuration-only: "
            + ", ".join(f"{k}: {fmt(v, '%')}" for k, v in t.get("max_abs_interval_change_pct_alt", {}).items()),
        ))
    return tuple(rows)


def _end_state_digest(reaching: xr.Dataset) -> str:
    """SHA-256 of the probed state (positions, velocities, activations at the last time)."""
    digest = hashlib.sha256()
    for var in ("positions", "velocities", "activations"):
        digest.update(np.ascontiguousarray(reaching[var].values[-1], dtype=np.float64).tobytes())
    return digest.hexdigest()


def run_robustness(reaching: xr.Dataset, settings: RobustnessStudyConfig, *,
                   progress: bool = True) -> xr.Dataset:
    """Probe the reach's end state over the sweep of ``settings`` (``[study.robustness]``)."""
    model, state, activation, time_s = reaching_end_state(reaching)
    sites = np.arange(model.n_sites)
    sweep = probe_sweep(model, state, activation, sites, settings.forces_n, settings.intervals_s,
                        pairs=probed_pairs(settings), linear=linear_intervals(settings),
                        progress=progress)
    check, check_steps = None, settings.steps_check_factor * model.probe_steps
    if check_steps:
        fine = OctopusArmModel(model.params, probe_steps=check_steps, force_split=model.force_split)
        # every site, then the check's: the compiled probe of the reaching study and of the
        # sweep above (the step count is traced), not a compilation of its own (12 s on 2 cores)
        check = probe_sweep(fine, state, activation, sites,
                            [settings.baseline_force_n, settings.large_force_n],
                            [settings.baseline_interval_s], linear=False,
                            progress=progress).at_sites(steps_check_sites(model.n_sites))
    return robustness_dataset(model, sweep, settings, time_s, check, check_steps)


class RobustnessStudy(AbstractStudy):
    """Section VI: the tangential stiffness at 0.1 N against 0.01 N per segment (Fig. 13), and
    the force and probe-interval sweeps."""

    entry = registry_entry("robustness")

    def identity(self, cfg: Config, inputs: StudyInputs) -> dict:
        reaching = inputs.reaching
        check_reaching_dataset(reaching)
        return {
            "study": {"robustness": cfg.to_dict(study=self.name)["study"]["robustness"]},
            "reaching": {
                "config_toml": str(reaching.attrs.get("config_toml", "")),
                "end_state_sha256": _end_state_digest(reaching),
                "time_s": float(reaching["time"].values[-1]),
            },
        }

    def compute(self, cfg: Config, inputs: StudyInputs, *, progress: bool) -> xr.Dataset:
        return run_robustness(inputs.reaching, cfg.study.robustness, progress=progress)

    def nonfinite_variables(self, ds: xr.Dataset) -> list[str]:
        # NaN is allowed only where probes went unstable or pairs (or limits) were not computed
        gaps = (bool(ds["unstable"].any()) or bool(ds["linear_unstable"].any())
                or not bool(ds["probed"].all())
                or not bool(np.isfinite(ds["K_linear"].values).all())
                or ("unstable_steps_check" in ds and bool(ds["unstable_steps_check"].any())))
        return [n for n in ds.data_vars if n.startswith(NAN_VARIABLES)] if gaps else []

    def summarise(self, ds: xr.Dataset, extra) -> dict:
        return robustness_summary(ds)

    def comparisons(self, summary) -> tuple[Comparison, ...]:
        return robustness_comparisons(summary)

    def figures(self, ds: xr.Dataset, out: Path) -> dict[str, Path]:
        from octoarm.plot import robustness as rplot
        from octoarm.plot._style import save_figure

        return {
            "fig13": save_figure(rplot.figure13(ds), out / "fig13_robustness.png"),
            "sweep": save_figure(rplot.sweep_figure(ds), out / "fig_robustness_sweep.png"),
        }


__all__ = [
    "PAPER_ROBUSTNESS",
    "RobustnessStudy",
    "probed_pairs",
    "reaching_end_state",
    "robustness_comparisons",
    "robustness_dataset",
    "robustness_summary",
    "run_robustness",
]
