"""The reaching study (Held et al. 2012, Section IV-A, Figures 1-3; STIFFNESS.md 4a).

Simulate the reach (tapered arm, bent initial posture, travelling activation
wave of 1 s), probe every site (boundaries 1..N; the clamped base boundary 0
cannot be displaced) at ``n_times`` times over the motion, fit the stiffness
ellipses, locate the bend point at each time, and summarise against the
paper's reported findings.
"""

from __future__ import annotations

from pathlib import Path

import jax.numpy as jnp
import numpy as np
import xarray as xr

from octoarm.batching import take
from octoarm.experiments.common import (
    AbstractStudy,
    Comparison,
    StudyInputs,
    finite_json,
    fmt,
)
from octoarm.experiments.impedance import impedance_variables
from octoarm.experiments.registry import entry as registry_entry
from octoarm.io.config import Config, build_control, build_probe, build_run
from octoarm.io.trajectory import activation_front, segment_activation
from octoarm.model.params import ArmParams
from octoarm.model.posture import ArmState
from octoarm.sim.simulate import Trajectory, simulate
from octoarm.stiffness.bendpoint import detect_bend
from octoarm.stiffness.interface import DEFAULT_PROBE_STEPS, ForceSplit, OctopusArmModel
from octoarm.stiffness.probe import (
    ProbeSettings,
    StiffnessField,
    measure_stiffness,
    stiffness_field,
)

PAPER_REACHING = {
    "delta_orientation_at_bend_deg": 30.0,
    "eig_error_major_away_pct": 3.2,
    "eig_error_minor_away_pct": 8.0,
    "eig_error_major_bend_pct": 4.2,
    "eig_error_minor_bend_pct": 150.0,
}

ALT_VARIABLES = ("K", "size", "shape", "delta_orientation", "tangential_stiffness",
                 "perpendicular_stiffness", "eig_error_major", "eig_error_minor")

#: ``bend_site`` where the arm has no bend: the variable's declared fill value (``_FillValue``).
NO_BEND_SITE = -1
ACTIVE_THRESHOLD = 0.5  # a site counts as activated when its muscles' mean activation exceeds this


def probe_times(cfg: Config) -> np.ndarray:
    """The reaching study's probe times (s): every ``probe_dt_s`` over the run, and the Figure 1
    instant when it lies within the run (``[study.reaching]``)."""
    settings = cfg.study.reaching
    duration = float(cfg.simulation.duration_s)
    n_probe = round(duration / settings.probe_dt_s) + 1
    grid = np.round(settings.probe_dt_s * np.arange(n_probe), 12)
    extra = [settings.figure1_time_s] if 0.0 <= settings.figure1_time_s <= duration else []
    return np.unique(np.concatenate([grid, extra]))


def probed_model(cfg: Config, params: ArmParams) -> OctopusArmModel:
    """The probeable arm of ``[probe]``: its fixed probe steps and force split."""
    return OctopusArmModel(params, probe_steps=cfg.probe.steps, force_split=cfg.probe.force_split)


def site_activation(params: ArmParams, activations) -> np.ndarray:
    """Mean activation around each site (boundaries 1..N): (..., N)."""
    seg = segment_activation(activations, params.n_segments)
    nxt = np.concatenate([seg[..., 1:], seg[..., -1:]], axis=-1)
    return 0.5 * (seg + nxt)


def probe_trajectory(
    model: OctopusArmModel,
    trajectory: Trajectory,
    probe_times_s,
    sites,
    settings: ProbeSettings,
    *,
    progress: bool = True,
) -> StiffnessField:
    """Probe a trajectory at some of its saved times (each must be one of them, to 1e-12 s)."""
    times = np.asarray(trajectory.times)
    want = np.asarray(probe_times_s, dtype=np.float64).reshape(-1)
    idx = np.searchsorted(times, want).clip(0, times.size - 1)
    for t, i in zip(want, idx):
        if not (t >= times[0] - 1e-12 and t <= times[-1] + 1e-12):
            raise ValueError(
                f"probe time {t} s is outside the trajectory [{times[0]}, {times[-1]}] s"
            )
        if abs(times[i] - t) > 1e-12:
            raise ValueError(f"probe time {t} s is not a saved time of the trajectory")
    states, acts = take((ArmState(trajectory.positions, trajectory.velocities),
                         trajectory.activations), idx)
    return measure_stiffness(model, states, acts, sites, settings, progress=progress)


def stiffness_dataset(
    params: ArmParams, field: StiffnessField, times, sites, dim: str = "time"
) -> xr.Dataset:
    """The stiffness variables of a study as an xarray Dataset over (dim, site)."""
    fit, el = field.fit, field.ellipse
    arc = np.asarray(params.rest_arc_positions)[np.asarray(sites) + 1]
    d2 = (dim, "site")
    data = {
        "K": ((dim, "site", "row", "col"), np.asarray(fit.K), {"units": "N/m",
              "long_name": "stiffness matrix, -dF_static = K dx"}),
        "K_std": ((dim, "site", "row", "col"), np.asarray(fit.K_std), {"units": "N/m"}),
        "eig_major": (d2, np.asarray(el.eig_major), {"units": "N/m"}),
        "eig_minor": (d2, np.asarray(el.eig_minor), {"units": "N/m"}),
        "size": (d2, np.asarray(el.size), {"units": "(N/m)^2",
                 "long_name": "ellipse area pi eig_major eig_minor"}),
        "shape": (d2, np.asarray(el.shape), {"units": "1", "long_name": "eig_major / eig_minor"}),
        "orientation": (d2, np.asarray(el.orientation_deg), {"units": "degree"}),
        "delta_orientation": (d2, np.asarray(el.delta_orientation_deg), {"units": "degree",
                              "long_name": "major axis minus local tangent, in (-90, 90]"}),
        "tangential_stiffness": (d2, np.asarray(el.tangential_stiffness), {"units": "N/m"}),
        "perpendicular_stiffness": (d2, np.asarray(el.perpendicular_stiffness), {"units": "N/m"}),
        "eig_error_major": (d2, np.asarray(fit.eig_error_major), {"units": "1",
                            "long_name": "relative one-sigma error of the larger eigenvalue"}),
        "eig_error_minor": (d2, np.asarray(fit.eig_error_minor), {"units": "1"}),
        "relative_residual": (d2, np.asarray(fit.relative_residual), {"units": "1"}),
        "antisymmetric_norm": (d2, np.asarray(fit.antisymmetric_norm), {"units": "1"}),
        "site_point": ((dim, "site", "component"), np.asarray(field.probes.point), {"units": "m"}),
        "site_tangent": ((dim, "site", "component"), np.asarray(field.probes.tangent), {"units": "1"}),
    }
    ds = xr.Dataset(
        {k: (v[0], v[1], v[2]) for k, v in data.items()},
        coords={
            dim: np.asarray(times),
            "site": np.asarray(sites),
            "site_arc_position": ("site", arc, {"units": "m", "long_name": "rest arc position"}),
            "site_boundary": ("site", np.asarray(sites) + 1),
            "row": ["x", "y"],
            "col": ["x", "y"],
            "component": ["x", "y"],
        },
    )
    if dim == "time":
        ds["time"].attrs.update(units="s", long_name="probe time t0")
    ds["site"].attrs.update(units="1", long_name="site index; the site is boundary site + 1")
    ds["site_boundary"].attrs.update(units="1", long_name="boundary index of the site")
    return ds


def probed_dataset(
    params: ArmParams, model: OctopusArmModel, field: StiffnessField, coords, sites,
    probe: ProbeSettings, probe_steps: int, *, dim: str = "time", alt_names=ALT_VARIABLES,
) -> xr.Dataset:
    """:func:`stiffness_dataset` of ``field`` plus its ``*_alt`` variables and the probe attributes.

    The ``*_alt`` variables are the same probe runs fitted under the other
    definition of the static pressure (StaticPressureLoad): the dynamics do
    not depend on it, only dF_static does.
    """
    ds = stiffness_dataset(params, field, coords, sites, dim=dim)
    alt_load = model.static_variants[1]
    alt = stiffness_dataset(params, stiffness_field(field.probes, variant=1), coords, sites, dim=dim)
    # one assignment, not one per variable: each aligns the whole dataset (a small sweep
    # point's dataset took about a fifth of its time that way)
    ds = ds.assign({f"{name}_alt": xr.Variable(alt[name].dims, alt[name].values, {
        **alt[name].attrs, "static_pressure_load": alt_load.value}) for name in alt_names})
    ds.attrs.update(
        probe_force_n=float(probe.force_n),
        probe_interval_s=float(probe.interval_s),
        probe_directions=int(probe.n_directions),
        probe_steps=int(probe_steps),
        probe_force_split=model.force_split.value,
        static_pressure_load=params.static_pressure_load.value,
        static_pressure_load_alt=alt_load.value,
    )
    return ds


def run_reaching(
    params: ArmParams,
    state0: ArmState,
    schedule,
    times_s,
    probe: ProbeSettings = ProbeSettings(),
    *,
    probe_steps: int = DEFAULT_PROBE_STEPS,
    force_split: ForceSplit = ForceSplit.EACH,
    control=None,
    front_arc_position_m=None,
    progress: bool = True,
) -> tuple[xr.Dataset, Trajectory]:
    """Simulate the reach, probe every site at ``times_s`` (s), and return the study Dataset.

    ``probe``, ``probe_steps``, ``force_split``: the probes (``[probe]``).
    ``control``: the simulation's step control (default rtol 1e-6).
    ``front_arc_position_m``: the activation front's arc position (m) at each
    probe time, for bend detection (the bend region nearest the front,
    MODEL.md 10); None takes the most proximal bend region.
    """
    times = np.asarray(times_s, dtype=np.float64)
    traj = simulate(params, state0, schedule, times, control=control, progress=progress)
    model = OctopusArmModel(params, probe_steps=probe_steps, force_split=force_split)
    sites = np.arange(model.n_sites)
    field = probe_trajectory(model, traj, times, sites, probe, progress=progress)
    return reaching_dataset(params, model, traj, field, probe, front_arc_position_m), traj


def reaching_dataset(params: ArmParams, model: OctopusArmModel, traj: Trajectory,
                     field: StiffnessField, probe: ProbeSettings,
                     front_arc_position_m=None) -> xr.Dataset:
    """The reaching study's dataset of a reach ``traj`` probed at every saved time and site.

    ``field``: the stiffness at every time of ``traj`` and every site of
    ``model`` (:func:`probe_trajectory`, or a member of
    :func:`~octoarm.stiffness.probe.measure_stiffness_batch`); the bend and
    the trajectory's variables are added here (see :func:`run_reaching`).
    """
    times = np.asarray(traj.times)
    sites = np.arange(model.n_sites)
    probe_steps = model.probe_steps
    ds = probed_dataset(params, model, field, times, sites, probe, probe_steps)

    front = None if front_arc_position_m is None else jnp.asarray(front_arc_position_m)
    bend = detect_bend(
        traj.positions, front_arc_position=front, rest_arc_positions=params.rest_arc_positions
    )
    has = np.asarray(bend.has_bend)
    bend_site = np.where(has, np.asarray(bend.boundary) - 1, NO_BEND_SITE)
    motion = ("time", "boundary", "side", "component")
    ds = ds.assign({  # one assignment (see probed_dataset)
        "has_bend": ("time", has.astype(np.int8), {
            "long_name": "whether the arm has a bend point",
            "flag_values": np.array([0, 1], np.int8), "flag_meanings": "no_bend bend"}),
        "bend_site": ("time", bend_site.astype(np.int64), {
            "units": "1", "long_name": "probe site of the bend point (missing where has_bend is 0)",
            "_FillValue": NO_BEND_SITE}),
        "bend_arc_position": ("time", np.where(has, np.asarray(bend.arc_position), np.nan), {
            "units": "m",
            "long_name": "rest arc position of the bend point (NaN where has_bend is 0)",
            "_FillValue": np.nan}),
        "bend_max_turn": ("time", np.asarray(bend.max_turn_deg), {"units": "degree"}),
        "positions": (motion, np.asarray(traj.positions), {"units": "m"}),
        "velocities": (motion, np.asarray(traj.velocities), {"units": "m/s"}),
        "activations": (("time", "muscle"), np.asarray(traj.activations), {"units": "1"}),
        "segment_activation": (("time", "segment"),
                               segment_activation(traj.activations, params.n_segments),
                               {"units": "1"}),
        "site_activation": (("time", "site"), site_activation(params, traj.activations),
                            {"units": "1"}),
        "area_relative_error": (("time", "segment"), np.asarray(traj.area_relative_error),
                                {"units": "1"}),
        # the exact point impedance (3x3 K, B, inertia) of every site: issue 17
        **impedance_variables(
            params, ArmState(jnp.asarray(traj.positions), jnp.asarray(traj.velocities)),
            jnp.asarray(traj.activations), sites),
    }).assign_coords(side=["ventral", "dorsal"])
    ds.attrs.update(
        simulation_accepted_steps=int(traj.n_accepted_steps),
        simulation_rejected_steps=int(traj.n_rejected_steps),
        max_area_error=float(traj.max_area_error),
    )
    return ds


def reaching_datasets(cfgs: list[Config], *, progress: bool = True) -> list[xr.Dataset | Exception]:
    """The reaching study's dataset of each configuration, computed as one batch.

    The configurations must differ only in numbers (one arm size, the same
    probe settings, steps and force split, as many probe times): the reaches
    run as one :func:`~octoarm.sim.simulate.simulate_batch`, their probes as
    one :func:`~octoarm.stiffness.probe.measure_stiffness_batch`; each
    dataset equals :meth:`ReachingStudy.compute` of its configuration to
    rounding. A configuration that fails (building its run, an unstable
    reach or probe) gets its exception in the list; the others go on. A
    ``ValueError`` is raised when the configurations cannot share a batch.
    """
    from octoarm.runtime import Float64Required
    from octoarm.sim.simulate import simulate_batch
    from octoarm.stiffness.probe import measure_stiffness_batch

    results: list[xr.Dataset | Exception | None] = [None] * len(cfgs)
    runs = {}
    for i, cfg in enumerate(cfgs):
        try:
            params, state0, schedule, _ = build_run(cfg)
            times = probe_times(cfg)
            runs[i] = (params, state0, schedule, times, build_control(cfg, params),
                       activation_front(schedule, times))
        except Float64Required:
            raise
        except Exception as err:  # noqa: BLE001 - this configuration fails, the others go on
            results[i] = err
    if runs:
        settings = build_probe(cfgs[next(iter(runs))])

        def probe_of(cfg):
            p = build_probe(cfg)
            return (p.force_n, p.interval_s, p.n_directions, cfg.probe.steps, cfg.probe.force_split)

        if len({probe_of(cfgs[i]) for i in runs}) > 1:
            raise ValueError("the configurations' probes differ (force, interval, directions, "
                             "steps or force split): they cannot share a batch")
        order = list(runs)
        trajs = simulate_batch([runs[i][0] for i in order], [runs[i][1] for i in order],
                               [runs[i][2] for i in order], np.stack([runs[i][3] for i in order]),
                               controls=[runs[i][4] for i in order], progress=progress,
                               return_failures=True)
        probed = [(i, t) for i, t in zip(order, trajs) if not isinstance(t, Exception)]
        for i, t in zip(order, trajs):
            if isinstance(t, Exception):
                results[i] = t
        if probed:
            models = [probed_model(cfgs[i], runs[i][0]) for i, _ in probed]
            fields = measure_stiffness_batch(
                models, [ArmState(t.positions, t.velocities) for _, t in probed],
                [t.activations for _, t in probed], np.arange(models[0].n_sites), settings,
                progress=progress, return_failures=True)
            for (i, traj), model, field in zip(probed, models, fields):
                results[i] = field if isinstance(field, Exception) else reaching_dataset(
                    runs[i][0], model, traj, field, settings, runs[i][5])
    return results  # type: ignore[return-value]


def bend_sites(ds: xr.Dataset) -> np.ndarray:
    """The bend site at each time as integers, :data:`NO_BEND_SITE` (-1) where there is no bend.

    Reads ``has_bend`` and ``bend_site`` whether ``bend_site`` is the
    integer variable as computed or as read back by xarray (decoded to float
    with NaN at the declared fill value).
    """
    has = np.asarray(ds["has_bend"].values).astype(bool)
    site = np.asarray(ds["bend_site"].values)
    return np.where(has, np.nan_to_num(site, nan=NO_BEND_SITE), NO_BEND_SITE).astype(np.int64)


def _nanmedian(x):
    x = np.asarray(x, dtype=np.float64)
    return float(np.median(x)) if x.size else float("nan")


def reaching_summary(ds: xr.Dataset) -> dict:
    """Compare the study with the paper's Section IV-A findings (every number measured here).

    Definitions: a site is *activated* when the mean activation of its
    neighbouring muscles exceeds 0.5 (unactivated muscles have no elastic
    force below their optimal length, so the distal arm ahead of the wave
    is floppy and its ellipse undefined); *at the bend* means the bend site
    at that time; *away from the bend* means activated sites more than two
    sites from it (or any activated site when there is no bend). The
    fraction of stiffening after the bend passes a site is the share of the
    rise of log(size) (from t = 0 to its maximum, size floored at 1e-6 of its
    maximum) that happens after the first time the bend's rest arc position
    exceeds the site's; the linear share is the same for size itself.
    """
    bend = bend_sites(ds)
    has = np.asarray(ds["has_bend"].values).astype(bool)
    n_t, n_s = ds.sizes["time"], ds.sizes["site"]
    sites = np.arange(n_s)[None, :]
    active = ds["site_activation"].values > ACTIVE_THRESHOLD
    has_bend = bend[:, None] >= 0
    at_bend = has_bend & (sites == bend[:, None])
    away = active & (~has_bend | (np.abs(sites - bend[:, None]) > 2))
    dori = ds["delta_orientation"].values
    err_maj = 100 * ds["eig_error_major"].values
    err_min = 100 * ds["eig_error_minor"].values
    turn_sign = np.sign(ds["bend_max_turn"].values)[:, None] * np.ones((1, n_s))
    outward = -turn_sign * dori  # > 0: the major axis tilts toward the bend's convex side

    size = ds["size"].values
    times = ds["time"].values
    onset = np.full(n_s, np.nan)
    after_bend_fraction = np.full(n_s, np.nan)
    after_bend_fraction_linear = np.full(n_s, np.nan)
    arc = ds["site_arc_position"].values
    bend_arc = ds["bend_arc_position"].values
    for s in range(n_s):
        col = size[:, s]
        final = np.max(col)
        if final > 0:
            above = np.flatnonzero(col >= 0.5 * final)
            onset[s] = times[above[0]] if above.size else np.nan
        passed = np.flatnonzero((has & (bend_arc > arc[s])) | (~has & (times > 0.5)))
        if passed.size and final > col[0]:
            t_pass = passed[0]
            # floor at 1e-6 of the final size: an unactivated site's ellipse can have
            # a zero or negative minor eigenvalue (floppy), whose log is meaningless
            log_size = np.log(np.maximum(col, 1e-6 * final))
            total = log_size.max() - log_size[0]
            after = log_size.max() - log_size[t_pass]
            after_bend_fraction[s] = float(np.clip(after / total, 0, 1)) if total > 0 else np.nan
            rise = final - col[0]
            after_bend_fraction_linear[s] = (
                float(np.clip((final - col[t_pass]) / rise, 0, 1)) if rise > 0 else np.nan
            )
    valid = np.isfinite(onset)
    order_pairs = np.diff(onset[valid])
    summary = {
        "alignment_away_from_bend": {
            "median_abs_delta_orientation_deg": _nanmedian(np.abs(dori[away])),
            "p90_abs_delta_orientation_deg": float(np.percentile(np.abs(dori[away]), 90)) if away.any() else None,
            "n_points": int(away.sum()),
            "paper": "ellipses generally aligned with the tangent",
        },
        "deviation_at_bend": {
            "median_abs_delta_orientation_deg": _nanmedian(np.abs(dori[at_bend])),
            "median_outward_delta_orientation_deg": _nanmedian(outward[at_bend]),
            "median_shape_at_bend": _nanmedian(ds["shape"].values[at_bend]),
            "median_shape_away": _nanmedian(ds["shape"].values[away]),
            "n_points": int(at_bend.sum()),
            "paper_deg": PAPER_REACHING["delta_orientation_at_bend_deg"],
            "paper": "elongated, pointing outward about 30 deg from the arm",
        },
        "proximal_before_distal": {
            "stiffening_onset_time_s": [None if not np.isfinite(v) else float(v) for v in onset],
            "fraction_of_site_pairs_in_order": float(np.mean(order_pairs >= 0)) if order_pairs.size else None,
            "median_fraction_of_log_size_increase_after_bend_passes": _nanmedian(  # see docstring
                after_bend_fraction[np.isfinite(after_bend_fraction)]
            ),
            "median_fraction_of_size_increase_after_bend_passes": _nanmedian(
                after_bend_fraction_linear[np.isfinite(after_bend_fraction_linear)]
            ),
            "paper": "proximal sites stiffen first; most stiffening after the bend has passed",
        },
        "fit_errors_pct": {
            "away_p90_major": float(np.percentile(err_maj[away], 90)) if away.any() else None,
            "away_p90_minor": float(np.percentile(err_min[away], 90)) if away.any() else None,
            "away_median_major": _nanmedian(err_maj[away]),
            "away_median_minor": _nanmedian(err_min[away]),
            "bend_max_major": float(np.max(err_maj[at_bend])) if at_bend.any() else None,
            "bend_max_minor": float(np.max(err_min[at_bend])) if at_bend.any() else None,
            "bend_median_major": _nanmedian(err_maj[at_bend]),
            "bend_median_minor": _nanmedian(err_min[at_bend]),
            "paper_away_major": PAPER_REACHING["eig_error_major_away_pct"],
            "paper_away_minor": PAPER_REACHING["eig_error_minor_away_pct"],
            "paper_bend_major": PAPER_REACHING["eig_error_major_bend_pct"],
            "paper_bend_minor": PAPER_REACHING["eig_error_minor_bend_pct"],
            "definition": "relative one-sigma eigenvalue error from the least-squares covariance "
            "(octoarm.stiffness.fit); 'away' = 90th percentile over activated sites more than "
            "two sites from the bend",
        },
        "n_times": int(n_t),
        "n_sites": int(n_s),
        "static_pressure_load": ds.attrs.get("static_pressure_load"),
    }
    if "delta_orientation_alt" in ds:
        d_alt = ds["delta_orientation_alt"].values
        end_tan = ds["tangential_stiffness_alt"].values[-1]
        end_perp = ds["perpendicular_stiffness_alt"].values[-1]
        summary["alternative_static_pressure_load"] = {
            "static_pressure_load": ds.attrs.get("static_pressure_load_alt"),
            "median_abs_delta_orientation_away_deg": _nanmedian(np.abs(d_alt[away])),
            "median_abs_delta_orientation_at_bend_deg": _nanmedian(np.abs(d_alt[at_bend])),
            "median_outward_delta_orientation_at_bend_deg": _nanmedian((-turn_sign * d_alt)[at_bend]),
            "fraction_of_sites_tangential_above_perpendicular_at_end": float(np.mean(end_tan > end_perp)),
            "fit_errors_pct_away_p90_major": float(np.percentile(100 * ds["eig_error_major_alt"].values[away], 90)) if away.any() else None,
            "fit_errors_pct_away_p90_minor": float(np.percentile(100 * ds["eig_error_minor_alt"].values[away], 90)) if away.any() else None,
        }
    summary["fraction_of_sites_tangential_above_perpendicular_at_end"] = float(
        np.mean(ds["tangential_stiffness"].values[-1] > ds["perpendicular_stiffness"].values[-1])
    )
    if "impedance_K_theta" in ds:  # issue 17; a file written before it has none
        summary["impedance"] = impedance_summary(ds, active)
    return finite_json(summary)


def _spread(values) -> dict:
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    if not v.size:
        return {"median": None, "min": None, "max": None}
    return {"median": float(np.median(v)), "min": float(v.min()), "max": float(v.max())}


def impedance_summary(ds: xr.Dataset, active) -> dict:
    """The point impedance over the reach (issue 17): the spread (median, min, max over the
    activated (time, site) points, ``active`` (T, S)) of the rotational stiffness, damping and
    inertia, of the exact relaxed translational stiffness's major eigenvalue over the probe's
    (the relaxed limit is quasi-static, the probe a 2 ms push of a moving arm), and the largest
    static residual force (how far the states are from equilibria)."""
    kt = ds["impedance_K_translational"].values
    kt_major = np.linalg.eigvalsh(np.nan_to_num(0.5 * (kt + np.swapaxes(kt, -1, -2))))[..., 1]
    ratio = np.where(np.isfinite(kt[..., 0, 0]), kt_major / ds["eig_major"].values, np.nan)
    return {
        "K_theta_N_m_per_rad": _spread(ds["impedance_K_theta"].values[active]),
        "B_theta_N_m_s_per_rad": _spread(ds["impedance_B_theta"].values[active]),
        "inertia_theta_kg_m2_per_rad2": _spread(ds["impedance_inertia_theta"].values[active]),
        "relaxed_over_probe_major_eigenvalue": _spread(ratio[active]),
        "max_equilibrium_residual_n": float(np.max(ds["impedance_equilibrium_residual"].values)),
        "n_points": int(np.sum(active)),
        "definition": "exact point impedance of the boundaries (octoarm.stiffness.impedance) at "
        "the activated (time, site) points of the reach",
    }


def reaching_comparisons(summary: dict) -> tuple[Comparison, ...]:
    """The rows of the paper-against-octoarm table for Section IV-A (from :func:`reaching_summary`)."""
    align = summary["alignment_away_from_bend"]
    bend = summary["deviation_at_bend"]
    order = summary["proximal_before_distal"]
    err = summary["fit_errors_pct"]
    alt = summary.get("alternative_static_pressure_load", {})
    rows = []
    med = align["median_abs_delta_orientation_deg"]
    rows.append(Comparison(
        "Fig. 2", "ellipse major axis against the arm tangent away from the bend, median |delta| (deg)",
        "aligned with the tangent", fmt(med, "deg"), med,
        None if med is None else med < 5.0,
        "" if med is not None and med < 5.0 else "not aligned: see the static-pressure definition "
        "(StaticPressureLoad) in the reaching summary",
    ))
    out = bend["median_outward_delta_orientation_deg"]
    ok = out is not None and abs(out - PAPER_REACHING["delta_orientation_at_bend_deg"]) < 10.0
    rows.append(Comparison(
        "Fig. 2", "orientation of the ellipse at the bend point, outward from the tangent (deg)",
        "about 30 deg outward", fmt(out, "deg"), out, ok,
        "" if ok else "differs by more than 10 deg from the paper's value",
    ))
    frac = order["fraction_of_site_pairs_in_order"]
    rows.append(Comparison(
        "Fig. 3", "fraction of neighbouring site pairs whose stiffening onset is proximal first",
        "proximal sites stiffen first", fmt(frac), frac,
        None if frac is None else frac >= 0.8,
        "" if frac is not None and frac >= 0.8 else "the onset is not ordered proximal to distal",
    ))
    after = order["median_fraction_of_log_size_increase_after_bend_passes"]
    rows.append(Comparison(
        "Fig. 3", "median share of a site's stiffening (log size) after the bend has passed it",
        "most of the stiffening happens after the bend passes", fmt(after), after,
        None if after is None else after > 0.5,
        "" if after is not None and after > 0.5 else "most stiffening happens before the bend passes",
    ))
    for key, paper_key, label in (
        ("away_p90_major", "paper_away_major", "major eigenvalue error away from the bend, 90th pct (%)"),
        ("away_p90_minor", "paper_away_minor", "minor eigenvalue error away from the bend, 90th pct (%)"),
        ("bend_max_major", "paper_bend_major", "major eigenvalue error at the bend, max (%)"),
        ("bend_max_minor", "paper_bend_minor", "minor eigenvalue error at the bend, max (%)"),
    ):
        v, p = err[key], err[paper_key]
        ok = v is not None and v <= p
        rows.append(Comparison(
            "Sec. IV-A", label, f"< {p:g} %", fmt(v, "%"), v, ok,
            "" if ok else "our least-squares error is larger than the paper's bound; the error "
            "definition (one-sigma from the fit covariance, octoarm.stiffness.fit) is ours, the "
            "paper does not define it",
        ))
    if alt:
        a = alt["median_abs_delta_orientation_away_deg"]
        name = str(alt.get("static_pressure_load") or "configuration_only")
        rows.append(Comparison(
            "Fig. 2 (alt.)", f"as row 1 with the {name.replace('_', '-')} static pressure (deg)",
            "aligned with the tangent", fmt(a, "deg"), a, None if a is None else a < 5.0,
            "" if a is not None and a < 5.0 else
            f"the other definition of the static force (MODEL.md 5.4, StaticPressureLoad."
            f"{name.upper()}) turns the ellipses away from the arm at this probe interval (the "
            "identification study, docs/identify.md, maps both definitions over the interval)",
        ))
    return tuple(rows)


def compile_reaching_probe(cfg: Config) -> None:
    """Compile the reaching study's probe kernel by probing the initial state of ``cfg`` once.

    Every site, the study's probe settings and steps: the same compiled
    function (one time of all sites x 16 directions per call) that the
    reaching and bending studies call. With JAX's persistent compilation
    cache on (the command line's default), the kernel is written there, and
    another process that needs it loads it instead of compiling it:
    ``octoarm reproduce`` calls this first in its second process, while the
    first simulates the reach (:mod:`octoarm.experiments.reproduce`).
    """
    from octoarm.stiffness.probe import probe as run_probes

    model, states, activation = initial_probe_inputs(cfg)
    run_probes(model, states, activation, np.arange(model.n_sites), build_probe(cfg),
               progress=False)


def initial_probe_inputs(cfg: Config) -> tuple[OctopusArmModel, ArmState, jnp.ndarray]:
    """The probeable arm of ``cfg`` and its initial state and activation, each with a time
    axis of one: what the compile warm-ups of ``octoarm reproduce`` probe."""
    params, state0, schedule, _ = build_run(cfg)
    states = ArmState(state0.positions[None], state0.velocities[None])
    activation = schedule(jnp.asarray(0.0, dtype=jnp.float64))[None]
    return probed_model(cfg, params), states, activation


class ReachingStudy(AbstractStudy):
    """Section IV-A: stiffness ellipses at every site and time of the reach (Figs. 1-3)."""

    entry = registry_entry("reaching")

    def identity(self, cfg: Config, inputs: StudyInputs) -> dict:
        return cfg.to_dict(study=self.name)

    def compute(self, cfg: Config, inputs: StudyInputs, *, progress: bool) -> xr.Dataset:
        params, state0, schedule, _ = build_run(cfg)
        times = probe_times(cfg)
        ds, _ = run_reaching(
            params, state0, schedule, times, build_probe(cfg),
            probe_steps=cfg.probe.steps, force_split=cfg.probe.force_split,
            control=build_control(cfg, params),
            front_arc_position_m=activation_front(schedule, times),
            progress=progress,
        )
        return ds

    def summarise(self, ds: xr.Dataset, extra) -> dict:
        return reaching_summary(ds)

    def comparisons(self, summary) -> tuple[Comparison, ...]:
        return reaching_comparisons(summary)

    def figures(self, ds: xr.Dataset, out: Path) -> dict[str, Path]:
        from octoarm.plot import stiffness as splot
        from octoarm.plot._style import save_figure

        figures = {
            "fig1": save_figure(splot.figure1(ds), out / "fig1_probe.png"),
            "fig2": save_figure(splot.figure2(ds), out / "fig2_ellipses.png"),
            "fig3": save_figure(splot.figure3(ds), out / "fig3_size_shape_orientation.png"),
            "animation": splot.animate_ellipses(ds, out / "reaching_ellipses.gif"),
        }
        if "impedance_K_xy" in ds:  # a file written before issue 17 has no impedance
            figures["impedance"] = save_figure(splot.figure_impedance(ds),
                                               out / "impedance_ellipses.png")
        return figures
