"""The theory study: analytic stiffness against simulation (Held et al. 2012, V-B, Figures 11-12).

At the end of the reaching movement (the last time of the reaching study's
dataset: every muscle active, the arm nearly straight, the paper's Fig. 9)
every segment is mapped onto the paper's rectangle with spring constants
from the model's own muscle law (:mod:`octoarm.theory.segment_springs`),
each of the paper's four single-segment models gives every segment's
``k_xx``, eq. 7 combines them into a tangential stiffness at every site
(boundaries 1..N), and the prediction is compared with the tangential
stiffness the probes measured there, as the mean absolute percent error
(MAPE) over the sites (Fig. 12).

**Which simulated stiffness.** The reaching dataset holds the tangential
stiffness under both definitions of the static pressure
(:class:`~octoarm.model.params.StaticPressureLoad`). The primary
comparison is with ``CONFIGURATION_ONLY``: the single-segment formulas are
derivatives of a static force that is a function of the configuration
(eqs. 3, 9), and a simulated single segment probed under that definition
reproduces them to the probe's precision (tests/test_theory_study.py),
whereas ``WITH_EXTERNAL`` adds the pressure's instantaneous response to the
probe force, which has no counterpart in the formulas. Both are reported.

**Alternatives** (each one choice changed from the defaults, MAPE of every
model against the primary simulation): the muscles' rest lengths
(:class:`~octoarm.theory.segment_springs.RestLengthChoice`), the split of
the shared transverse muscles (MODEL.md 12.3), the force the stiffness
refers to (:class:`~octoarm.theory.segment_springs.SiteForce`) and the chain
rule (eq. 7 or every proximal segment in series).

Outputs in ``out_dir``: ``theory.nc``, ``fig11_theory_vs_simulation.png``,
``fig12_model_errors.png``, ``theory_summary.json``.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import xarray as xr

from octoarm.runtime import kernel
from octoarm.experiments.common import (
    AbstractStudy,
    Comparison,
    StudyInputs,
    check_reaching_dataset,
    pct,
    reaching_config_of,
)
from octoarm.experiments.registry import entry as registry_entry
from octoarm.io.config import Config, build_params
from octoarm.io.netcdf import read_config
from octoarm.model.layout import n_muscles
from octoarm.model.params import ArmParams, StaticPressureLoad
from octoarm.theory import segment_springs as sp

#: The paper's findings on Figs. 11 and 12 (V-B). Its bar heights are not in the available text.
PAPER_THEORY = {
    "agreement": "the analytical predictions agree well with the stiffnesses computed from the simulation",
    "rest_length": "a non-zero rest length must be included to obtain an accurate model",
    "equilibrium": "assuming the segments to be at equilibrium gives roughly the same accuracy",
    "fig12_values": "bar chart; its values are not given in the available text of the paper",
}
#: "Agree well" read as a MAPE of the best of the four models below this (%): our reading.
AGREE_WELL_MAPE_PCT = 20.0
#: "Roughly the same accuracy" read as MAPEs within this many percentage points: our reading.
SAME_ACCURACY_POINTS = 5.0

#: The models written to theory.nc: the paper's four, then the exact derivative of eq. 9.
MODELS = (*sp.PAPER_MODELS, sp.TheoryModel.REST_LENGTH_EXACT)

#: The default mapping; every alternative changes one entry.
DEFAULT_MAPPING = {
    "rest_length": sp.RestLengthChoice.TANGENT,
    "transverse_share": sp.TransverseShare.TRIBUTARY,
    "site_force": sp.SiteForce.NODE_MEAN,
    "chain": sp.ChainRule.SERIES_PARALLEL,
}
ALTERNATIVES: tuple[tuple[str, dict], ...] = (
    ("default", {}),
    ("rest_length=rest", {"rest_length": sp.RestLengthChoice.REST}),
    ("rest_length=optimal", {"rest_length": sp.RestLengthChoice.OPTIMAL}),
    ("transverse_share=whole", {"transverse_share": sp.TransverseShare.WHOLE}),
    ("site_force=group_sum", {"site_force": sp.SiteForce.GROUP_SUM}),
    ("chain=series_proximal", {"chain": sp.ChainRule.SERIES_PROXIMAL}),
    ("chain=series_proximal,site_force=group_sum",
     {"chain": sp.ChainRule.SERIES_PROXIMAL, "site_force": sp.SiteForce.GROUP_SUM}),
)

REQUIRED_REACHING_VARIABLES = ("positions", "activations", "tangential_stiffness",
                               "tangential_stiffness_alt")


# --------------------------------------------------------------------------- inputs


def _reaching_params(ds: xr.Dataset) -> ArmParams:
    """The arm of a reaching dataset, rebuilt from its stored configuration."""
    return build_params(reaching_config_of(ds))


def _check_reaching(ds: xr.Dataset) -> None:
    check_reaching_dataset(ds, REQUIRED_REACHING_VARIABLES,
                           ("config_toml", "static_pressure_load", "static_pressure_load_alt"))


def simulated_variants(ds: xr.Dataset) -> dict[StaticPressureLoad, str]:
    """Variable name of the tangential stiffness under each static-pressure definition."""
    names = {
        StaticPressureLoad(ds.attrs["static_pressure_load"]): "tangential_stiffness",
        StaticPressureLoad(ds.attrs["static_pressure_load_alt"]): "tangential_stiffness_alt",
    }
    if len(names) != len(StaticPressureLoad):
        raise ValueError(
            "reaching dataset must hold both static-pressure definitions, got static_pressure_load="
            f"{ds.attrs['static_pressure_load']!r} and static_pressure_load_alt="
            f"{ds.attrs['static_pressure_load_alt']!r}")
    return names


def reaching_identity(ds: xr.Dataset, time_index: int) -> dict[str, str]:
    """SHA-256 of the reaching configuration and of the data the theory uses (hex)."""
    data = hashlib.sha256()
    for name in REQUIRED_REACHING_VARIABLES:
        data.update(np.ascontiguousarray(ds[name].values[time_index], dtype=np.float64).tobytes())
    return {
        "config_sha256": hashlib.sha256(str(ds.attrs["config_toml"]).encode()).hexdigest(),
        "data_sha256": data.hexdigest(),
    }


# --------------------------------------------------------------------------- computation


def _mapping(**changes) -> dict:
    return {**DEFAULT_MAPPING, **changes}


def predict_all(params: ArmParams, positions, activation, mapping: dict):
    """Springs, per-segment ``k_xx`` (models, N) and site predictions (models, N), N/m, of one mapping."""
    springs = sp.segment_springs(params, positions, activation,
                                 rest_length=mapping["rest_length"],
                                 transverse_share=mapping["transverse_share"])
    k_seg = jnp.stack([sp.segment_stiffness(springs, m) for m in MODELS])
    return springs, k_seg, sp.site_stiffness(k_seg, mapping["chain"], mapping["site_force"])


@kernel(few_times=True)  # once per study
def _all_predictions(params: ArmParams, positions, activation):
    """The default mapping's springs, k_xx (models, N), equilibrium l_x (N) and the site
    predictions of every alternative (alternatives, models, N): one compilation."""
    segments = {}  # (rest_length, transverse_share) -> (springs, k_seg): shared by alternatives
    sites = []
    for _, changes in ALTERNATIVES:
        m = _mapping(**changes)
        key = (m["rest_length"], m["transverse_share"])
        if key not in segments:
            segments[key] = predict_all(params, positions, activation, m)[:2]
        sites.append(sp.site_stiffness(segments[key][1], m["chain"], m["site_force"]))
    d = _mapping()
    springs, k_seg = segments[(d["rest_length"], d["transverse_share"])]
    l_eq = sp.equilibrium_length(springs.area, springs.k_x, springs.k_y, springs.l_x0, springs.l_y0)
    return springs, k_seg, l_eq, jnp.stack(sites)


def _mape_row(predicted: np.ndarray, simulated: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    values, covered = [], []
    for row in predicted:
        v, c = sp.mean_absolute_percent_error(row, simulated)
        values.append(v)
        covered.append(c)
    return np.asarray(values), np.asarray(covered)


def theory_dataset(reaching: xr.Dataset, time_index: int = -1) -> xr.Dataset:
    """The study's Dataset from a reaching dataset at one of its times (default: the last).

    Dimensions ``model`` (:data:`MODELS`), ``site`` (boundaries 1..N),
    ``segment`` and ``alternative`` (:data:`ALTERNATIVES`). Predictions
    undefined at a site (a spring of zero slope, see
    :mod:`octoarm.theory.segment_springs`) are stored as 0 with
    ``prediction_defined = 0`` (netCDF results hold no NaN); every MAPE
    covers the sites counted in ``mape_sites``.
    """
    _check_reaching(reaching)
    params = _reaching_params(reaching)
    n = params.n_segments
    n_t = reaching.sizes["time"]
    if not -n_t <= time_index < n_t:
        raise ValueError(f"time_index {time_index} is outside the reaching dataset's {n_t} times")
    positions = reaching["positions"].values[time_index]
    activation = reaching["activations"].values[time_index]
    if positions.shape != (n + 1, 2, 2) or activation.shape != (n_muscles(n),):
        raise ValueError(f"reaching dataset shapes {positions.shape}, {activation.shape} do not fit "
                         f"its {n}-segment arm")
    names = simulated_variants(reaching)
    primary = reaching[names[StaticPressureLoad.CONFIGURATION_ONLY]].values[time_index]
    other = reaching[names[StaticPressureLoad.WITH_EXTERNAL]].values[time_index]

    springs, k_seg, l_eq, alt_predicted = _all_predictions(
        params, jnp.asarray(positions), jnp.asarray(activation))
    springs = jax.tree_util.tree_map(np.asarray, springs)
    k_seg, l_eq, alt_predicted = np.asarray(k_seg), np.asarray(l_eq), np.asarray(alt_predicted)
    predicted = alt_predicted[[name for name, _ in ALTERNATIVES].index("default")]
    mape, covered = _mape_row(predicted, primary)
    mape_other, covered_other = _mape_row(predicted, other)
    alt_mape = np.stack([_mape_row(p, primary)[0] for p in alt_predicted])
    alt_defined = np.isfinite(alt_predicted)
    defined = np.isfinite(predicted)
    seg_defined = np.isfinite(k_seg)

    model_names = [m.value for m in MODELS]
    site_arc = np.asarray(params.rest_arc_positions)[1:]
    m_s, m_k = ("model", "site"), ("model", "segment")

    def seg(values, units, long_name):
        return ("segment", np.asarray(values), {"units": units, "long_name": long_name})

    ds = xr.Dataset(
        {
            "predicted_tangential_stiffness": (m_s, np.where(defined, predicted, 0.0), {
                "units": "N/m", "long_name": "analytic tangential stiffness at the site "
                "(eq. 7 of the segment k_xx, times the site-force factor); 0 where undefined"}),
            "prediction_defined": (m_s, defined.astype(np.int8), {"units": "1"}),
            "simulated_tangential_stiffness": ("site", primary, {
                "units": "N/m", "static_pressure_load": StaticPressureLoad.CONFIGURATION_ONLY.value,
                "long_name": "probed tangential stiffness t^T K t (the primary comparison)"}),
            "simulated_tangential_stiffness_other": ("site", other, {
                "units": "N/m", "static_pressure_load": StaticPressureLoad.WITH_EXTERNAL.value,
                "long_name": "probed tangential stiffness under the other static-pressure definition"}),
            "segment_stiffness": (m_k, np.where(seg_defined, k_seg, 0.0), {
                "units": "N/m", "long_name": "single-segment k_xx = -dF/dl_x of the two-node group "
                "(eqs. 3, 4, 6); 0 where undefined"}),
            "mape": ("model", mape, {"units": "%", "long_name": "mean absolute percent error "
                     "against simulated_tangential_stiffness over the covered sites"}),
            "mape_other": ("model", mape_other, {"units": "%", "long_name": "the same against "
                           "simulated_tangential_stiffness_other"}),
            "mape_sites": ("model", covered.sum(axis=1).astype(np.int64), {
                "units": "1", "long_name": "number of sites the MAPE covers"}),
            "mape_sites_other": ("model", covered_other.sum(axis=1).astype(np.int64), {"units": "1"}),
            "alternative_predicted_tangential_stiffness": (
                ("alternative", "model", "site"), np.where(alt_defined, alt_predicted, 0.0), {
                    "units": "N/m", "long_name": "as predicted_tangential_stiffness with one "
                    "mapping choice changed; 0 where undefined"}),
            "alternative_prediction_defined": (("alternative", "model", "site"),
                                               alt_defined.astype(np.int8), {"units": "1"}),
            "alternative_mape": (("alternative", "model"), alt_mape, {
                "units": "%", "long_name": "MAPE against the primary simulation with one mapping "
                "choice changed"}),
            "k_x": seg(springs.k_x, "N/m", "stiffness of each longitudinal spring (mean of the "
                       "ventral and dorsal muscle slopes dT/dl)"),
            "k_y": seg(springs.k_y, "N/m", "stiffness of each transverse spring (tributary shares "
                       "of the two boundary muscles' slopes)"),
            "l_x": seg(springs.l_x, "m", "segment length (mean longitudinal muscle length)"),
            "l_y": seg(springs.l_y, "m", "rectangle width A / l_x"),
            "area": seg(springs.area, "m^2", "segment area A"),
            "l_x0": seg(springs.l_x0, "m", "longitudinal rest length (tangent intercept)"),
            "l_y0": seg(springs.l_y0, "m", "transverse rest length (tangent intercept)"),
            "equilibrium_l_x": seg(np.where(np.isfinite(l_eq), l_eq, 0.0), "m",
                                   "root of eq. 9 (0 where undefined)"),
        },
        coords={
            "model": model_names,
            "site": np.arange(n),
            "site_boundary": ("site", np.arange(1, n + 1)),
            "site_arc_position": ("site", site_arc, {"units": "m", "long_name": "rest arc position"}),
            "segment": np.arange(n),
            "alternative": [name for name, _ in ALTERNATIVES],
        },
        attrs={
            "time_s": float(reaching["time"].values[time_index]),
            "paper_models": ",".join(m.value for m in sp.PAPER_MODELS),
            **{f"mapping_{k}": v.value for k, v in DEFAULT_MAPPING.items()},
            "velocity_handling": "static tension (zero lengthening velocity, f_v = 1)",
        },
    )
    return ds


# --------------------------------------------------------------------------- summary


def _median_ratio(predicted, defined, simulated) -> float | None:
    ok = (defined > 0) & (simulated > 0)
    return float(np.median(predicted[ok] / simulated[ok])) if ok.any() else None


def theory_summary(ds: xr.Dataset) -> dict[str, Any]:
    """The numbers behind Figs. 11-12 and the paper's claims, from :func:`theory_dataset`."""
    mape = dict(zip(ds["model"].values.tolist(), ds["mape"].values.tolist()))
    other = dict(zip(ds["model"].values.tolist(), ds["mape_other"].values.tolist()))
    paper = [m.value for m in sp.PAPER_MODELS]
    zero = [m for m in paper if m.startswith("zero_rest")]
    rest = [m for m in paper if m.startswith("rest_length")]
    alternatives = {
        alt: dict(zip(ds["model"].values.tolist(), ds["alternative_mape"].values[i].tolist()))
        for i, alt in enumerate(ds["alternative"].values.tolist())
    }
    best_alt = min(((min(v[m] for m in paper), alt) for alt, v in alternatives.items()))
    best_i = ds["model"].values.tolist().index(min(paper, key=lambda m: mape[m]))
    sim = ds["simulated_tangential_stiffness"].values
    pred = ds["predicted_tangential_stiffness"].values
    ratio = np.where(ds["prediction_defined"].values > 0, pred / sim, np.nan)
    l0_rel = np.abs(ds["l_x0"].values / ds["l_x"].values)
    return {
        "time_s": float(ds.attrs["time_s"]),
        "n_sites": int(ds.sizes["site"]),
        "primary_static_pressure_load": ds["simulated_tangential_stiffness"].attrs["static_pressure_load"],
        "mape_pct": mape,
        "mape_pct_other_static_pressure_load": other,
        "mape_sites": dict(zip(ds["model"].values.tolist(), ds["mape_sites"].values.tolist())),
        "best_paper_model": min(paper, key=lambda m: mape[m]),
        "best_paper_model_mape_pct": min(mape[m] for m in paper),
        "zero_rest_best_mape_pct": min(mape[m] for m in zero),
        "rest_length_best_mape_pct": min(mape[m] for m in rest),
        "equilibrium_minus_actual_rest_length_mape_points":
            mape["rest_length_equilibrium"] - mape["rest_length_actual"],
        "alternatives_mape_pct": alternatives,
        "best_alternative": best_alt[1],
        "best_alternative_mape_pct": best_alt[0],
        "prediction_over_simulation_first_last_site": {
            m: [float(ratio[i, 0]), float(ratio[i, -1])] for i, m in enumerate(ds["model"].values.tolist())
        },
        "simulated_first_over_last_site": float(sim[0] / sim[-1]) if sim[-1] > 0 else None,
        "median_prediction_over_simulation_best_model": {
            alt: _median_ratio(ds["alternative_predicted_tangential_stiffness"].values[i, best_i],
                               ds["alternative_prediction_defined"].values[i, best_i], sim)
            for i, alt in enumerate(ds["alternative"].values.tolist())
        },
        "median_abs_tangent_rest_length_over_length": float(np.median(l0_rel)),
        "mapping": {k: ds.attrs[f"mapping_{k}"] for k in DEFAULT_MAPPING},
        "definitions": {
            "mape": "mean over the covered sites of 100 |predicted - simulated| / simulated",
            "agree_well_threshold_pct": AGREE_WELL_MAPE_PCT,
            "same_accuracy_points": SAME_ACCURACY_POINTS,
        },
        "paper": PAPER_THEORY,
    }


def pct(v) -> str:
    return "n/a" if v is None else f"{v:.3g} %"


#: Below this median |l_x0 / l_x| the tangent rest lengths count as "near zero".
NEAR_ZERO_REST_LENGTH = 0.05


def _rest_length_explanation(summary: dict[str, Any]) -> str:
    alts = summary["alternatives_mape_pct"]
    rest_models = ("rest_length_equilibrium", "rest_length_actual")
    diff = summary["rest_length_best_mape_pct"] - summary["zero_rest_best_mape_pct"]
    ratio = summary["median_abs_tangent_rest_length_over_length"]
    if ratio < NEAR_ZERO_REST_LENGTH:
        why = (
            "the tangent of the muscle law at the actual lengths nearly passes through zero force "
            f"at zero length (median |l_x0/l_x| = {ratio:.2g}): with the placeholder force-length "
            "curve (MODEL.md 4.5, 12.1) it does so exactly at the rest point lambda = 0.8, where "
            "every muscle sits at the end of reaching, so the two kinds of model coincide; the "
            "paper's data-driven curves evidently lack this property. The alternative MODEL.md "
            "12.1 lists, the linear muscle law (MODEL.md 4.6, rest length 0.8 l_r), needs a "
            "reaching run of its own: `octoarm reaching --config FILE` with [muscle] law = "
            "\"linear\", then `octoarm theory --reaching-dataset`"
        )
    else:
        why = f"the tangent rest lengths are far from zero (median |l_x0/l_x| = {ratio:.2g})"
    return (
        f"the best non-zero-rest-length model differs from the best zero-rest one by {diff:+.3g} "
        f"points: {why}. Rest lengths that keep the muscles' slope but not their force: l_r gives "
        f"{min(alts['rest_length=rest'][m] for m in rest_models):.3g} %, l_m "
        f"{min(alts['rest_length=optimal'][m] for m in rest_models):.3g} %"
    )


def theory_comparisons(summary: dict[str, Any]) -> tuple[Comparison, ...]:
    """The rows of the paper-against-octoarm table for Section V-B (Figs. 11-12)."""
    mape, other = summary["mape_pct"], summary["mape_pct_other_static_pressure_load"]
    alts = summary["alternatives_mape_pct"]
    best, best_v = summary["best_paper_model"], summary["best_paper_model_mape_pct"]
    alt_text = "; ".join(
        f"{name}: best of the four {min(v[m.value] for m in sp.PAPER_MODELS):.3g} %"
        for name, v in alts.items() if name != "default"
    )
    ratio = summary["prediction_over_simulation_first_last_site"][best]
    med = {k: (float("nan") if v is None else v)
           for k, v in summary["median_prediction_over_simulation_best_model"].items()}
    rows = []
    ok = best_v < AGREE_WELL_MAPE_PCT
    rows.append(Comparison(
        "Fig. 11", "tangential stiffness along the arm at the end of reaching, analytic vs "
        f"probed: MAPE of the best of the four models ({best}) (%)",
        "agree well", pct(best_v), best_v, ok,
        "" if ok else (
            f"MAPE {best_v:.3g} % against the configuration-only probe ({other[best]:.3g} % against "
            f"the with-external one); prediction/simulation is {ratio[0]:.3g} at the first site, "
            f"{ratio[1]:.3g} at the tip and {med['default']:.3g} in the median, against "
            f"{med['chain=series_proximal']:.3g} when every proximal segment is put in series "
            "instead of eq. 7. The probed point is not held by two proximal springs and one distal "
            "one: the constant-area constraint (MODEL.md 5) couples the segments, so the probe "
            "deforms the whole proximal arm, and the clamped base (MODEL.md "
            "12.7) fixes the first segment's width, which stiffens it beyond the rectangle of "
            f"eq. 4 (see octoarm.theory.segment_springs). Alternatives: {alt_text}. The "
            "static-pressure definition (StaticPressureLoad, MODEL.md 5.4) moves the simulated "
            "values by orders of magnitude at the base."
        ),
    ))
    zero_b, rest_b = summary["zero_rest_best_mape_pct"], summary["rest_length_best_mape_pct"]
    ok = rest_b < zero_b and max(mape[m.value] for m in sp.PAPER_MODELS
                                 if m.value.startswith("rest_length")) < min(
        mape[m.value] for m in sp.PAPER_MODELS if m.value.startswith("zero_rest"))
    rows.append(Comparison(
        "Fig. 12", "best MAPE with zero rest length vs with non-zero rest length (%)",
        PAPER_THEORY["rest_length"], f"zero {zero_b:.3g} %, non-zero {rest_b:.3g} %",
        rest_b, ok,
        "" if ok else _rest_length_explanation(summary),
    ))
    d = summary["equilibrium_minus_actual_rest_length_mape_points"]
    ok = abs(d) <= SAME_ACCURACY_POINTS
    rows.append(Comparison(
        "Fig. 12", "MAPE of the non-zero-rest-length model at equilibrium minus at the actual "
        "configuration (percentage points)", PAPER_THEORY["equilibrium"], f"{d:+.3g} points",
        d, ok,
        "" if ok else "the segments at the end of reaching are far from their single-segment "
        "equilibria (see equilibrium_l_x against l_x in theory.nc)",
    ))
    for m in sp.PAPER_MODELS:
        rows.append(Comparison(
            "Fig. 12", f"MAPE of the {m.value.replace('_', ' ')} model (%)",
            PAPER_THEORY["fig12_values"], f"{pct(mape[m.value])} (with-external probe "
            f"{pct(other[m.value])})", mape[m.value], None,
        ))
    return tuple(rows)


# --------------------------------------------------------------------------- the study


class TheoryStudy(AbstractStudy):
    """Section V-B: the analytic models against the simulated stiffness at the end of reaching."""

    entry = registry_entry("theory")

    def _time_index(self, cfg: Config, reaching: xr.Dataset) -> int:
        index = cfg.study.theory.time_index
        n_t = reaching.sizes["time"]
        if not -n_t <= index < n_t:
            raise ValueError(f"study.theory.time_index = {index}: the reaching dataset has "
                             f"{n_t} times")
        return index % n_t

    def identity(self, cfg: Config, inputs: StudyInputs) -> dict:
        reaching = inputs.reaching
        _check_reaching(reaching)
        time_index = self._time_index(cfg, reaching)
        hashes = reaching_identity(reaching, time_index)
        return {
            "study": {"theory": cfg.to_dict(study=self.name).get("study", {}).get("theory", {})},
            "theory": {
                "time_s": float(reaching["time"].values[time_index]),
                "reaching_config_sha256": hashes["config_sha256"],
                "reaching_data_sha256": hashes["data_sha256"],
                **{f"mapping_{k}": v.value for k, v in DEFAULT_MAPPING.items()},
            },
            "reaching": read_config(reaching),
        }

    def compute(self, cfg: Config, inputs: StudyInputs, *, progress: bool) -> xr.Dataset:
        return theory_dataset(inputs.reaching, self._time_index(cfg, inputs.reaching))

    def summarise(self, ds: xr.Dataset, extra) -> dict:
        return theory_summary(ds)

    def comparisons(self, summary) -> tuple[Comparison, ...]:
        return theory_comparisons(summary)

    def figures(self, ds: xr.Dataset, out: Path) -> dict[str, Path]:
        from octoarm.plot import theory as tplot
        from octoarm.plot._style import save_figure

        return {
            "fig11": save_figure(tplot.figure11(ds), out / "fig11_theory_vs_simulation.png"),
            "fig12": save_figure(tplot.figure12(ds), out / "fig12_model_errors.png"),
        }
