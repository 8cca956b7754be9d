"""The bending study (Held et al. 2012, Section IV-B, Figures 4-6; STIFFNESS.md 4b).

A straight arm of square segments (MODEL.md 9.2), transverse muscles at
0.5, uniform differential dorsal/ventral longitudinal activation. For each
target bend angle the activation ratio is found that holds the arm at that
steady bend, every site is probed at the steady state, and the ellipses are
summarised against the paper.

**Activation ratio and level.** The paper sets the bend by the ratio
a_D / a_V and gives neither the level nor how it changes across the sweep
(a gap, filled by the key ``[study.bending] level``). One
signed number ``s = ln(a_D / a_V)`` sets both longitudinal activations with
``a_ref = [study.bending] longitudinal_reference`` (0.3 [REC]):

* ``level = "mean_fixed"`` (default): the mean longitudinal
  activation stays a_ref, ``a_D = 2 a_ref r / (1 + r)``,
  ``a_V = 2 a_ref / (1 + r)`` with ``r = e^s``: activation is shifted from
  one side to the other, so the sweep changes the bend and not the overall
  activation level;
* ``level = "weaker_fixed"``: the weaker side stays at a_ref and the
  stronger one rises, ``a_D = a_ref e^max(s, 0)``, ``a_V = a_ref e^max(-s, 0)``,
  so the mean activation grows with the bend.

A negative ``s`` bends ventrally as a positive one bends dorsally.

**Steady state (the criterion).** MODEL.md 9.2 asks for speeds below
1e-6 m/s. Simulated from the straight rest shape, the arm reaches the
neighbourhood of its bend within about 1 s but then sways slowly about it
(period about 4 s; only drag, quadratic in speed, and the active muscles'
force-velocity term damp it), so speeds fall below 1e-6 m/s only after
minutes of simulated time. The steady state is therefore computed as what
that sway decays to: the static equilibrium under the same activations
(:func:`octoarm.model.equilibrium.solve_equilibrium`, Newton's method on the
constrained acceleration, residual nodal force < 1e-9 N), reached from the
simulated state (first angle) and then by continuation in ``s``. Each steady
state is checked three ways, all stored in ``bending.nc``: simulated for
``verify_s`` from it, the largest node speed stays below ``speed_tol_m_s``;
the linearised dynamics about it have no growing mode
(:func:`~octoarm.model.equilibrium.linear_stability`); and (default run, not
``--quick``) the simulation from the straight rest shape under the same
activations, sampled over ``settle_s``, sways about the equilibrium's angle.

**Bend angle** (MODEL.md 9.2): the total tangent turn from the first to the
last segment, theta_N - theta_1 (deg), dorsal positive.
"""

from __future__ import annotations

import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import xarray as xr

from octoarm.batching import as_jax
from octoarm.experiments.common import (
    AbstractStudy,
    Comparison,
    StudyInputs,
    pct,
    reuse_or_compute,
)
from octoarm.experiments.reaching import ALT_VARIABLES, probed_dataset
from octoarm.experiments.registry import entry as registry_entry
from octoarm.io.config import (
    BendingLevel,
    BendingStudyConfig,
    Config,
    build_control,
    build_probe,
    build_run,
)
from octoarm.io.trajectory import segment_activation
from octoarm.model.equilibrium import linear_stability, solve_equilibrium
from octoarm.model.params import ArmParams
from octoarm.model.posture import ArmState
from octoarm.progress import ProgressBar
from octoarm.runtime import kernel
from octoarm.sim.schedules import DifferentialBend
from octoarm.sim.simulate import advance, simulate
from octoarm.stiffness.bendpoint import segment_orientations
from octoarm.stiffness.interface import DEFAULT_PROBE_STEPS, ForceSplit, OctopusArmModel
from octoarm.stiffness.probe import ProbeSettings, measure_stiffness
from octoarm.stiffness.sites import interior_sites

#: What the paper reports for the bending sweep (Section IV-B; STIFFNESS.md 4b).
PAPER_BENDING = {
    "variation_along_arm_pct": 0.6,
    "area_change_0_to_63_pct": -25.0,
    "orientation_error_deg": 4.0,
    "max_angle_deg": 63.0,
}

@kernel(few_times=True)  # a few shapes per study: one compilation each, not one per operation
def _segment_orientations(positions):
    return segment_orientations(positions)


def bend_angle_deg(positions) -> np.ndarray:
    """Bend angle (deg) of MODEL.md 9.2: theta_N - theta_1, for positions (..., N+1, 2, 2) in m."""
    th = np.asarray(_segment_orientations(as_jax(positions)))
    return np.rad2deg(th[..., -1] - th[..., 0])


def bend_activations(params: ArmParams, log_ratio: float, settings: BendingStudyConfig) -> np.ndarray:
    """The (3N+1,) activations for log activation ratio ``s = ln(a_D / a_V)`` (see the module doc)."""
    a_ref = settings.longitudinal_reference
    if settings.level is BendingLevel.MEAN_FIXED:
        r = math.exp(log_ratio)
        dorsal, ventral = 2 * a_ref * r / (1 + r), 2 * a_ref / (1 + r)
    else:
        dorsal = a_ref * math.exp(max(log_ratio, 0.0))
        ventral = a_ref * math.exp(max(-log_ratio, 0.0))
    if dorsal > 1.0 or ventral > 1.0:
        raise ValueError(
            f"log activation ratio {log_ratio:.4f} needs a longitudinal activation "
            f"{max(dorsal, ventral):.3f} > 1 (a_ref = {a_ref}): that bend angle is out of reach"
        )
    return np.asarray(DifferentialBend.build(params, dorsal, ventral, settings.transverse).values)


def _find_ratio(params, settings, target_deg, s0, f0, eq0, slope):
    """Secant iteration on s for the steady angle ``target_deg``, continued from (s0, eq0).

    ``f0``: eq0's angle minus the target (deg); ``slope``: an estimate of
    d(angle)/ds (deg). Each trial moves s by at most 0.02 (about 13 deg) from
    the last equilibrium, and a trial where Newton fails is halved, so every
    Newton solve starts near its solution. Returns ``(s, equilibrium, slope)``.
    """
    from octoarm.model.equilibrium import EquilibriumError

    s_cur, f_cur, eq_cur = s0, f0, eq0
    for _ in range(60):
        if abs(f_cur) < settings.angle_tol_deg:
            return s_cur, eq_cur, slope
        step = float(np.clip(-f_cur / slope, -0.02, 0.02))
        for _halving in range(8):
            try:
                eq = solve_equilibrium(params, bend_activations(params, s_cur + step, settings),
                                       eq_cur.positions)
                break
            except EquilibriumError:
                step *= 0.5
        else:
            raise RuntimeError(f"continuation toward the bend angle {target_deg:.2f} deg failed at "
                               f"log activation ratio {s_cur:.4f}")
        f_new = float(bend_angle_deg(eq.positions)) - target_deg
        if f_new != f_cur:
            slope = (f_new - f_cur) / step
        s_cur, f_cur, eq_cur = s_cur + step, f_new, eq
    raise RuntimeError(
        f"no activation ratio found for the bend angle {target_deg:.2f} deg (last log ratio "
        f"{s_cur:.4f} gives {f_cur + target_deg:.3f} deg)"
    )


def steady_states(params: ArmParams, state0: ArmState, settings: BendingStudyConfig, control,
                  *, progress: bool = True):
    """Log ratios and steady-state positions for every target angle (see the module doc).

    Returns ``(log_ratios (A,), positions (A, N+1, 2, 2) m, info dict)``.
    """
    targets = np.asarray(settings.bend_angles_deg, dtype=np.float64)
    # the uniform-activation steady state, from a simulation of the straight arm
    act0 = bend_activations(params, 0.0, settings)
    tr = simulate(params, state0, act0, np.array([0.0, settings.settle_s]), control=control,
                  progress=progress)
    eq_uniform = solve_equilibrium(params, act0, np.asarray(tr.positions)[-1])
    angle_uniform = float(bend_angle_deg(eq_uniform.positions))
    ratios = np.full(targets.size, np.nan)
    positions = [None] * targets.size
    order_pos = [i for i in np.argsort(targets) if targets[i] >= angle_uniform]
    order_neg = [i for i in np.argsort(-targets) if targets[i] < angle_uniform]
    bar = ProgressBar(total=targets.size, desc="bending: steady states", disable=not progress,
                      delay=3.0)
    for order in (order_pos, order_neg):
        s_prev, eq_prev, slope = 0.0, eq_uniform, 600.0  # deg per unit log ratio, refined as it goes
        for i in order:
            f0 = float(bend_angle_deg(eq_prev.positions)) - float(targets[i])
            s, eq, slope = _find_ratio(params, settings, float(targets[i]), s_prev, f0, eq_prev, slope)
            ratios[i], positions[i] = s, np.asarray(eq.positions)
            s_prev, eq_prev = s, eq
            bar.update(1)
    bar.close()
    info = {"uniform_activation_bend_angle_deg": angle_uniform}
    return ratios, np.stack(positions), info


def _verify(params, positions, acts, settings, control):
    """Largest node speed (m/s) over ``verify_s`` simulated from each steady state at rest."""
    out = []
    for pos, act in zip(positions, acts):
        st = ArmState(as_jax(pos), as_jax(np.zeros_like(pos)))
        ts = np.linspace(0.0, settings.verify_s, 11)
        tr = simulate(params, st, act, ts, control=control, progress=False)
        out.append(float(np.max(np.abs(np.asarray(tr.velocities)))))
    return np.asarray(out)


def _approach(params, state0, acts, settings, control):
    """Bend angle (deg) over ``settle_s`` simulated from the straight rest shape, all angles batched."""
    ts = np.round(np.arange(0.0, settings.settle_s + 1e-12, settings.settle_output_dt_s), 12)
    y0 = jnp.asarray(state0.flat())
    h0 = jnp.asarray(control.h_initial, dtype=jnp.float64)

    def one(act):
        sched = DifferentialBend(act).kernel_form()  # as simulate integrates it
        out, _, stats = advance(params, sched, None, 0.0, y0, jnp.asarray(ts[1:]), h0, control,
                                reuse_on_retry=False)  # vmap-ed in lockstep below
        return out, stats.status

    out, status = jax.vmap(one)(as_jax(acts))
    n = params.rest_positions.size
    pos = np.asarray(out)[:, :, :n].reshape(acts.shape[0], ts.size - 1, *params.rest_positions.shape)
    angles = np.concatenate([np.zeros((acts.shape[0], 1)), bend_angle_deg(pos)], axis=1)
    return ts, angles, np.asarray(status)


def run_bending(params: ArmParams, state0: ArmState, settings: BendingStudyConfig,
                probe: ProbeSettings = ProbeSettings(), *, probe_steps: int = DEFAULT_PROBE_STEPS,
                force_split: ForceSplit = ForceSplit.EACH, control=None,
                progress: bool = True) -> xr.Dataset:
    """Find the steady state of every target angle, probe every site there, and return the Dataset.

    ``settings``: ``[study.bending]``; ``probe``, ``probe_steps``,
    ``force_split``: the probes (``[probe]``). ``control``: the simulations'
    step control (default rtol 1e-6). The Dataset has dimensions
    ``bend_angle`` (deg, the steady angles found) and ``site`` and the
    reaching study's stiffness variables (and ``*_alt``).
    """
    from octoarm.sim.simulate import default_control

    control = control if control is not None else default_control(params)
    ratios, positions, info = steady_states(params, state0, settings, control, progress=progress)
    acts = np.stack([bend_activations(params, s, settings) for s in ratios])
    angles = bend_angle_deg(positions)
    max_speed = _verify(params, positions, acts, settings, control)
    stability = np.asarray([linear_stability(params, p, a) for p, a in zip(positions, acts)])

    model = OctopusArmModel(params, probe_steps=probe_steps, force_split=force_split)
    sites = np.arange(model.n_sites)
    positions = np.asarray(positions)
    states = ArmState(as_jax(positions), as_jax(np.zeros_like(positions)))
    field = measure_stiffness(model, states, as_jax(acts), sites, probe, progress=progress)
    ds = probed_dataset(params, model, field, angles, sites, probe, probe_steps,
                        dim="bend_angle", alt_names=(*ALT_VARIABLES, "eig_major", "eig_minor"))
    ds["bend_angle"].attrs.update(units="degree", long_name="steady bend angle theta_N - theta_1")
    ds["target_bend_angle"] = ("bend_angle", np.asarray(settings.bend_angles_deg), {"units": "degree"})
    ds["log_activation_ratio"] = ("bend_angle", ratios, {"units": "1", "long_name": "ln(a_D / a_V)"})
    ds["dorsal_activation"] = ("bend_angle", acts[:, params.n_segments], {"units": "1"})
    ds["ventral_activation"] = ("bend_angle", acts[:, 0], {"units": "1"})
    ds["activations"] = (("bend_angle", "muscle"), acts, {"units": "1"})
    ds["segment_activation"] = (("bend_angle", "segment"), segment_activation(acts, params.n_segments),
                                {"units": "1"})
    ds["positions"] = (("bend_angle", "boundary", "side", "component"), positions, {"units": "m"})
    ds["verify_max_speed"] = ("bend_angle", max_speed, {
        "units": "m/s", "long_name": f"largest node speed over {settings.verify_s} s simulated from the steady state"})
    ds["max_growth_rate"] = ("bend_angle", stability, {
        "units": "1/s", "long_name": "largest real part of the linearised dynamics' eigenvalues"})
    if settings.simulate_approach:
        ts, approach, status = _approach(params, state0, acts, settings, control)
        ds = ds.assign_coords(settle_time=("settle_time", ts, {"units": "s"}))
        ds["approach_bend_angle"] = (("bend_angle", "settle_time"), approach, {
            "units": "degree", "long_name": "bend angle simulated from the straight rest shape"})
        ds["approach_status"] = ("bend_angle", status.astype(np.int64), {"long_name": "0: ok"})
    ds = ds.assign_coords(side=["ventral", "dorsal"])
    ds.attrs.update(
        longitudinal_reference=settings.longitudinal_reference,
        activation_level=settings.level.value,
        gravity_m_s2=float(params.gravity),
        transverse_activation=settings.transverse,
        speed_tol_m_s=settings.speed_tol_m_s,
        **info,
    )
    return ds


# --------------------------------------------------------------------------- summary


def along_arm_variationpct(values: np.ndarray, sites: np.ndarray) -> np.ndarray:
    """Coefficient of variation (%) over ``sites`` of ``values`` (angle, site).

    For each angle: 100 std / abs(mean) over the sites.
    """
    v = np.asarray(values)[:, sites]
    return 100.0 * np.std(v, axis=1) / np.abs(np.mean(v, axis=1))


def _nearest_index(values, target) -> int:
    return int(np.argmin(np.abs(np.asarray(values) - target)))


def _trends(ds: xr.Dataset, sites: np.ndarray, suffix: str = "") -> dict:
    """Change (%) from the straightest to the most bent steady state, per quantity, median over sites."""
    angles = ds["bend_angle"].values
    i0 = _nearest_index(angles, 0.0)
    out = {}
    for sign, tag in ((1.0, "positive"), (-1.0, "negative")):
        i1 = int(np.argmax(sign * angles))
        if sign * angles[i1] <= 0:
            continue
        row = {"from_angle_deg": float(angles[i0]), "to_angle_deg": float(angles[i1])}
        for name in ("size", "shape", "tangential_stiffness", "perpendicular_stiffness", "eig_major",
                     "eig_minor"):
            v = ds[name + suffix].values[:, sites]
            row[f"{name}_change_pct"] = float(np.median(100 * (v[i1] - v[i0]) / np.abs(v[i0])))
        out[tag] = row
    return out


def bending_summary(ds: xr.Dataset) -> dict:
    """Compare the sweep with the paper's Section IV-B findings (every number measured here).

    *Variation along the arm*: the coefficient of variation (100 std/mean,
    %) of each eigenvalue over the interior sites (:func:`interior_sites`)
    and over all sites, at each angle. *Change from 0 to 63 deg*: the median
    over interior sites of the relative change between the steady state
    nearest 0 deg and the most bent one, for each sign of the bend.
    *Orientation error*: the largest absolute angle between major axis and tangent (deg) over
    interior sites (and over all sites) at bends below 63 deg in magnitude.
    """
    n_s = ds.sizes["site"]
    interior = interior_sites(n_s)
    every = np.arange(n_s)
    angles = ds["bend_angle"].values
    below = np.abs(angles) < PAPER_BENDING["max_angle_deg"] + 0.5
    out = {"n_angles": int(angles.size), "n_sites": int(n_s),
           "bend_angles_deg": [float(a) for a in angles],
           "interior_sites": [int(s) for s in interior]}

    def block(suffix):
        dori = np.abs(ds["delta_orientation" + suffix].values)
        return {
            "variation_along_arm_pct": {
                f"{name}_{where}": [float(v) for v in along_arm_variationpct(ds[name + suffix].values, sites)]
                for name in ("eig_major", "eig_minor") for where, sites in (("interior", interior),
                                                                            ("all", every))
            },
            "max_variation_along_arm_interior_pct": float(max(
                np.max(along_arm_variationpct(ds["eig_major" + suffix].values, interior)),
                np.max(along_arm_variationpct(ds["eig_minor" + suffix].values, interior)))),
            "trend": _trends(ds, interior, suffix),
            "max_orientation_error_interior_deg": float(np.max(dori[below][:, interior])),
            "max_orientation_error_all_deg": float(np.max(dori[below])),
            "tangential_is_major_fraction": float(np.mean(
                ds["tangential_stiffness" + suffix].values > ds["perpendicular_stiffness" + suffix].values)),
        }

    out["default"] = block("")
    out["default"]["static_pressure_load"] = ds.attrs.get("static_pressure_load")
    if "size_alt" in ds:
        out["alternative_static_pressure_load"] = block("_alt")
        out["alternative_static_pressure_load"]["static_pressure_load"] = ds.attrs.get("static_pressure_load_alt")
    out["steady_state"] = {
        "max_verify_speed_m_s": float(np.max(ds["verify_max_speed"].values)),
        "speed_tol_m_s": float(ds.attrs.get("speed_tol_m_s", np.nan)),
        "max_growth_rate_1_s": float(np.max(ds["max_growth_rate"].values)),
        "max_angle_error_deg": float(np.max(np.abs(angles - ds["target_bend_angle"].values))),
        "uniform_activation_bend_angle_deg": float(ds.attrs.get("uniform_activation_bend_angle_deg", np.nan)),
    }
    if "approach_bend_angle" in ds:
        app = ds["approach_bend_angle"].values
        out["steady_state"]["approach_final_minus_steady_deg"] = [
            float(v) for v in app[:, -1] - angles]
        out["steady_state"]["approach_time_s"] = float(ds["settle_time"].values[-1])
    return out


def bending_comparisons(summary: dict, alternatives: dict | None = None) -> tuple[Comparison, ...]:
    """The paper-against-octoarm rows for Section IV-B (from :func:`bending_summary`)."""
    d = summary["default"]
    alt = alternatives or {}
    rows = []

    def alt_text(key_fn):
        parts = [f"{name}: {key_fn(s)}" for name, s in alt.items()]
        return ("; alternatives tried: " + "; ".join(parts)) if parts else ""

    var = d["max_variation_along_arm_interior_pct"]
    rows.append(Comparison(
        "Fig. 5", "variation of the eigenvalues along the arm (interior sites), largest over angles (%)",
        "< 0.6 %", f"{var:.2f} %", var, var < PAPER_BENDING["variation_along_arm_pct"],
        "" if var < 0.6 else
        "the tangential eigenvalue falls from base to tip even on the straight arm without gravity: "
        "over the 2 ms probe the longitudinal push reaches several segments (longitudinal wave "
        "about 3 segments per 2 ms), so the clamped base and the free tip are felt; the paper's "
        "probe interval is not stated: a 0.5 ms interval cuts the variation about 3.5-fold (see "
        "the probe-interval study); gravity and the activation level hardly matter"
        + alt_text(lambda s: f"{s['default']['max_variation_along_arm_interior_pct']:.2f} %"),
    ))
    pos = d["trend"].get("positive", {})
    area = pos.get("size_change_pct")
    ok = area is not None and area < 0 and abs(area - PAPER_BENDING["area_change_0_to_63_pct"]) < 10
    rows.append(Comparison(
        "Fig. 6", f"ellipse area change from {pos.get('from_angle_deg', 0):.0f} to "
        f"{pos.get('to_angle_deg', 63):.0f} deg (median over interior sites, %)",
        "-25 %", pct(area), area, ok,
        "" if ok else ("same sign (the ellipse shrinks) but about ten times smaller. Bending lengthens "
        "one side and shortens the other by about w theta / N per segment, so the change of the "
        "longitudinal stiffness with the bend is set by the curvature of the active force-length "
        "curve f_a, which the papers do not give (MODEL.md 12.1: octoarm uses the placeholder "
        "curves of MODEL.md 4.5). The identification study (octoarm identify, docs/identify.md) "
        "tried a family of such curves (the lower zero at 0.1 instead of 0.4, exponents 1.5 and 3 "
        "instead of the parabola's 2), the activation level across the sweep, the probe "
        "interval and the static-force definition: none brings the change near -25 %"
        if (area or 0) < 0 else "the area does not fall as the paper's does")
        + alt_text(lambda s: pct(s["default"]["trend"].get("positive", {}).get("size_change_pct"))),
    ))
    shp = pos.get("shape_change_pct")
    rows.append(Comparison(
        "Fig. 6", "ellipse shape (major/minor) change from 0 to 63 deg (%)", "rounder (shape falls)",
        pct(shp), shp, None if shp is None else shp < 0,
        "" if (shp or 0) < 0 else "the ellipse does not grow rounder",
    ))
    tan, per = pos.get("tangential_stiffness_change_pct"), pos.get("perpendicular_stiffness_change_pct")
    ok = tan is not None and per is not None and tan < 0 and per > 0
    rows.append(Comparison(
        "Fig. 5", "tangential / perpendicular stiffness change from 0 to 63 deg (%)",
        "tangential falls, perpendicular rises", f"{pct(tan)} / {pct(per)}", None, ok,
        "" if ok else "the trend differs from the paper's",
    ))
    ori = d["max_orientation_error_interior_deg"]
    rows.append(Comparison(
        "Fig. 6", "largest |major axis - tangent| at bends under 63 deg, interior sites (deg)",
        "< 4 deg", f"{ori:.2f} deg (all sites {d['max_orientation_error_all_deg']:.2f} deg)", ori,
        ori < PAPER_BENDING["orientation_error_deg"], "",
    ))
    rng = summary["bend_angles_deg"]
    rows.append(Comparison(
        "Sec. IV-B", "range of steady bend angles reached (deg)", "about -63 to +63 deg",
        f"{min(rng):.1f} to {max(rng):.1f} deg ({len(rng)} angles)", None,
        min(rng) <= -62.5 and max(rng) >= 62.5, "",
    ))
    return tuple(rows)


# --------------------------------------------------------------------------- the study


def bending_alternatives(cfg: Config) -> dict[str, Config]:
    """The named alternative model choices swept beside the default: name -> configuration.

    Each is the one model or method choice that most plausibly moves the
    numbers the paper reports: gravity (MODEL.md 12.17: the plane is
    vertical, so the horizontal arm sags), the activation level across the
    sweep (not given by the paper), and the probe interval (not given). Each
    is swept at ``alternative_angles_deg`` without the approach simulation.
    """
    common = {"study.bending.bend_angles_deg": list(cfg.study.bending.alternative_angles_deg),
              "study.bending.simulate_approach": False}
    return {
        "no gravity (arm.gravity = 0)": cfg.replace({**common, "arm.gravity": 0.0}),
        "weaker side fixed (level = weaker_fixed)": cfg.replace(
            {**common, "study.bending.level": BendingLevel.WEAKER_FIXED.value}),
        "probe interval 0.5 ms": cfg.replace({**common, "probe.interval_s": 5e-4}),
    }


def _compute(cfg: Config, progress: bool) -> xr.Dataset:
    params, state0, _, _ = build_run(cfg)
    return run_bending(params, state0, cfg.study.bending, build_probe(cfg),
                       probe_steps=cfg.probe.steps, force_split=cfg.probe.force_split,
                       control=build_control(cfg, params), progress=progress)


def _slug(name: str) -> str:
    return "".join(ch if ch.isalnum() else "_" for ch in name.split("(")[0].strip().lower()).strip("_")


class BendingStudy(AbstractStudy):
    """Section IV-B: steady bends from -63 to +63 deg, ellipses at every site (Figs. 4-6).

    The arm and probes come from the configuration; its activation and
    duration are not used (the sweep sets them). With ``alternatives`` the
    alternative model choices of :func:`bending_alternatives` are swept too,
    into ``bending_alternatives/*.nc``, and summarised beside the default.
    """

    entry = registry_entry("bending")

    def identity(self, cfg: Config, inputs: StudyInputs) -> dict:
        return cfg.to_dict(study=self.name)

    def compute(self, cfg: Config, inputs: StudyInputs, *, progress: bool) -> xr.Dataset:
        return _compute(cfg, progress)

    def supplement(self, cfg: Config, inputs: StudyInputs, out: Path, *, recompute: bool,
                   progress: bool) -> dict:
        if not cfg.study.bending.alternatives:
            return {}
        summaries = {}
        for name, alt in bending_alternatives(cfg).items():
            path = out / "bending_alternatives" / f"{_slug(name)}.nc"
            ds, _ = reuse_or_compute(path, self.identity(alt, inputs),
                                     lambda alt=alt: _compute(alt, progress), recompute=recompute)
            summaries[name] = bending_summary(ds)
        return {"alternatives": summaries}

    def summarise(self, ds: xr.Dataset, extra) -> dict:
        summary = bending_summary(ds)
        if extra.get("alternatives"):
            summary["alternatives"] = extra["alternatives"]
        return summary

    def comparisons(self, summary) -> tuple[Comparison, ...]:
        return bending_comparisons(summary, summary.get("alternatives"))

    def figures(self, ds: xr.Dataset, out: Path) -> dict[str, Path]:
        from octoarm.plot import bending as bplot
        from octoarm.plot._style import save_figure

        return {
            "fig4": save_figure(bplot.figure4(ds), out / "fig4_bent_arms.png"),
            "fig5": save_figure(bplot.figure5(ds), out / "fig5_axes_vs_bend.png"),
            "fig6": save_figure(bplot.figure6(ds), out / "fig6_size_shape_orientation_vs_bend.png"),
        }
