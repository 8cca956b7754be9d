"""Figures of the theory study (Held et al. 2012, Figures 11 and 12), from its Dataset.

Figure 11: the analytic tangential stiffness of the paper's four models and
the probed one along the arm at the end of reaching. Figure 12: each
model's mean absolute percent error. Written atomically as PNG, units on
every axis.
"""

from __future__ import annotations

import numpy as np
import xarray as xr
from matplotlib.figure import Figure

from octoarm.plot._style import new_figure
from octoarm.plot.stiffness import MM_PER_M

MODEL_STYLE = {
    "zero_rest_equilibrium": ("zero rest length, equilibrium (eq. 4)", "#1f77b4", "--"),
    "zero_rest_actual": ("zero rest length, actual (eq. 3)", "#1f77b4", "-"),
    "rest_length_equilibrium": ("non-zero rest length, equilibrium (eqs. 9, 6)", "#d62728", "--"),
    "rest_length_actual": ("non-zero rest length, actual (eq. 6)", "#d62728", "-"),
    "rest_length_exact": ("non-zero rest length, exact -dF/dl (not the paper's)", "#7f7f7f", ":"),
}
PAPER_ORDER = ("zero_rest_equilibrium", "zero_rest_actual", "rest_length_equilibrium",
               "rest_length_actual")


def _label(model: str) -> str:
    return MODEL_STYLE.get(model, (model, None, None))[0]


def figure11(ds: xr.Dataset) -> Figure:
    """Figure 11: predicted and probed tangential stiffness (N/m) against rest arc position (mm)."""
    fig = new_figure((8, 5.5))
    ax = fig.add_subplot()
    arc = MM_PER_M * ds["site_arc_position"].values
    models = ds["model"].values.tolist()
    for model in PAPER_ORDER:
        if model not in models:
            continue
        i = models.index(model)
        ok = ds["prediction_defined"].values[i] > 0
        label, color, style = MODEL_STYLE[model]
        ax.plot(arc[ok], ds["predicted_tangential_stiffness"].values[i][ok], style, color=color,
                lw=1.6, label=f"{label}: MAPE {float(ds['mape'].values[i]):.3g} %")
    if "alternative_mape" in ds and "rest_length_actual" in models:
        # the alternative mapping that fits best, drawn for the paper's full model
        i = models.index("rest_length_actual")
        j = int(np.argmin(ds["alternative_mape"].values[:, i]))
        name = str(ds["alternative"].values[j])
        if name != "default":
            ok = ds["alternative_prediction_defined"].values[j, i] > 0
            ax.plot(arc[ok], ds["alternative_predicted_tangential_stiffness"].values[j, i][ok],
                    ":", color="#2ca02c", lw=2.0,
                    label=f"non-zero rest length, actual, with {name}: MAPE "
                    f"{float(ds['alternative_mape'].values[j, i]):.3g} %")
    sim = ds["simulated_tangential_stiffness"]
    other = ds["simulated_tangential_stiffness_other"]
    pos = sim.values > 0
    ax.plot(arc[pos], sim.values[pos], "o", color="black",
            label=f"simulation, probed ({sim.attrs.get('static_pressure_load', '')} static pressure)")
    pos_o = other.values > 0
    ax.plot(arc[pos_o], other.values[pos_o], "s", mfc="none", color="#555555",
            label=f"simulation, probed ({other.attrs.get('static_pressure_load', '')} static pressure)")
    ax.set_yscale("log")
    ax.set_xlabel("rest arc position of the site from the base (mm)")
    ax.set_ylabel("tangential stiffness t^T K t (N/m)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7.5, loc="best")
    ax.set_title(f"Analytic vs simulated tangential stiffness at the end of reaching "
                 f"(t = {float(ds.attrs['time_s']):.3g} s)")
    return fig


def figure12(ds: xr.Dataset) -> Figure:
    """Figure 12: mean absolute percent error (%) of each of the paper's four models."""
    fig = new_figure((8, 5))
    ax = fig.add_subplot()
    models = ds["model"].values.tolist()
    shown = [m for m in PAPER_ORDER if m in models]
    idx = [models.index(m) for m in shown]
    x = np.arange(len(shown))
    width = 0.38
    primary = ds["mape"].values[idx]
    other = ds["mape_other"].values[idx]
    load = ds["simulated_tangential_stiffness"].attrs.get("static_pressure_load", "primary")
    load_o = ds["simulated_tangential_stiffness_other"].attrs.get("static_pressure_load", "other")
    colors = [MODEL_STYLE[m][1] for m in shown]
    bars = ax.bar(x - width / 2, primary, width, color=colors, label=f"against the {load} probe")
    bars_o = ax.bar(x + width / 2, other, width, color=colors, alpha=0.35, hatch="//",
                    label=f"against the {load_o} probe")
    for b in (*bars, *bars_o):
        ax.annotate(f"{b.get_height():.3g}", (b.get_x() + b.get_width() / 2, b.get_height()),
                    ha="center", va="bottom", fontsize=8)
    ax.set_xticks(x, [_label(m).replace(", ", ",\n", 1) for m in shown], fontsize=8)
    ax.set_ylabel("mean absolute percent error over the sites (%)")
    ax.set_xlabel("analytical model")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, axis="y")
    ax.set_title("Error of the analytical models against the simulated tangential stiffness")
    return fig
