"""One point of the identification study: every verdict row of the paper on one configuration.

:func:`run_verdicts` runs the reaching, theory and robustness studies on one
reaching configuration and the bending study on the bending arm with the same
probe, muscle and ``[study.bending]`` settings, into one folder, and keeps the
19 rows of :data:`ROWS` (value and verdict) in ``verdicts.nc``. What a
point's result holds is decided here (this module is computing code, its
version part of every cached result); the grid, the analysis and the
figure are :mod:`octoarm.experiments.identify`'s.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from octoarm.io.config import Config, merge, packaged_config, parse_config

#: A point's own result file (beside its four studies' files).
VERDICTS_FILE = "verdicts.nc"


@dataclasses.dataclass(frozen=True)
class RowSpec:
    """One verdict row of the paper: ``id``; the ``study`` and ``figure`` that report it; the
    start of its ``quantity`` text in that study's comparisons (the rest may hold numbers)."""

    id: str
    study: str
    figure: str
    quantity: str


#: Every row of the paper's comparison with a verdict, as the studies word them. The
#: reaching study's alternative-definition row ("Fig. 2 (alt.)") is left out: the static-force
#: definition is an axis of this study.
ROWS: tuple[RowSpec, ...] = (
    RowSpec("reach_alignment", "reaching", "Fig. 2", "ellipse major axis against the arm tangent"),
    RowSpec("reach_bend_orientation", "reaching", "Fig. 2", "orientation of the ellipse at the bend"),
    RowSpec("reach_proximal_first", "reaching", "Fig. 3", "fraction of neighbouring site pairs"),
    RowSpec("reach_after_bend", "reaching", "Fig. 3", "median share of a site's stiffening"),
    RowSpec("fit_major_away", "reaching", "Sec. IV-A", "major eigenvalue error away from the bend"),
    RowSpec("fit_minor_away", "reaching", "Sec. IV-A", "minor eigenvalue error away from the bend"),
    RowSpec("fit_major_bend", "reaching", "Sec. IV-A", "major eigenvalue error at the bend"),
    RowSpec("fit_minor_bend", "reaching", "Sec. IV-A", "minor eigenvalue error at the bend"),
    RowSpec("bend_variation", "bending", "Fig. 5", "variation of the eigenvalues along the arm"),
    RowSpec("bend_area", "bending", "Fig. 6", "ellipse area change from"),
    RowSpec("bend_shape", "bending", "Fig. 6", "ellipse shape (major/minor) change"),
    RowSpec("bend_trend", "bending", "Fig. 5", "tangential / perpendicular stiffness change"),
    RowSpec("bend_orientation", "bending", "Fig. 6", "largest |major axis - tangent|"),
    RowSpec("bend_range", "bending", "Sec. IV-B", "range of steady bend angles"),
    RowSpec("theory_best", "theory", "Fig. 11", "tangential stiffness along the arm at the end"),
    RowSpec("theory_rest_length", "theory", "Fig. 12", "best MAPE with zero rest length"),
    RowSpec("theory_equilibrium", "theory", "Fig. 12", "MAPE of the non-zero-rest-length model"),
    RowSpec("robust_proximal", "robustness", "Fig. 13",
            "largest |change| of tangential stiffness, 0.1 N vs 0.01 N, segments 1-15"),
    RowSpec("robust_tip", "robustness", "Fig. 13",
            "largest |change| of tangential stiffness, 0.1 N vs 0.01 N, segments 16-20"),
)
ROW_IDS: tuple[str, ...] = tuple(r.id for r in ROWS)

#: The studies a point runs; the bending study on its own configuration.
STUDIES = ("reaching", "theory", "robustness", "bending")


def is_row(spec: RowSpec, study: str, comparison) -> bool:
    """Whether ``comparison`` (a study's ``Comparison`` row) of ``study`` is the row ``spec``."""
    return (study == spec.study and comparison.figure == spec.figure
            and comparison.quantity.startswith(spec.quantity))


def _match(spec: RowSpec, comparisons) -> Any | None:
    return next((c for c in comparisons if is_row(spec, spec.study, c)), None)


def verdict_rows(comparisons: Mapping[str, Sequence[Any]]) -> dict[str, dict[str, Any]]:
    """Each row of :data:`ROWS` found in ``comparisons`` (study name -> its ``Comparison`` rows):
    id -> ``{"value", "agrees", "octoarm", "paper", "quantity"}`` (value/agrees None if absent)."""
    out = {}
    for spec in ROWS:
        c = _match(spec, comparisons.get(spec.study, ()))
        out[spec.id] = ({"value": c.value, "agrees": c.agrees, "octoarm": c.octoarm,
                         "paper": c.paper, "quantity": c.quantity} if c is not None else
                        {"value": None, "agrees": None, "octoarm": "not reported", "paper": "",
                         "quantity": spec.quantity})
    return out


def bending_config(cfg: Config) -> Config:
    """The bending study's configuration of a point: its packaged file, with the point's
    ``[probe]``, ``[muscle]`` and ``[study.bending]`` tables (the arm, the activations and the
    simulation are the bending study's own)."""
    data = cfg.to_dict()
    over: dict[str, Any] = {"probe": data["probe"], "muscle": data["muscle"]}
    if "bending" in data.get("study", {}):
        over["study"] = {"bending": data["study"]["bending"]}
    base = packaged_config("bending")
    base.pop("profile", None)
    base.pop("muscle", None)  # the point's muscle table whole (a linear law has other keys)
    return parse_config(merge(base, over))


def robustness_at_probe_interval(cfg: Config) -> Config:
    """``cfg`` with the robustness study's baseline interval at the point's ``[probe]`` interval.

    The Fig. 13 rows compare 0.1 N with 0.01 N at the robustness study's
    ``baseline_interval_s`` (2 ms in the packaged file); a point that changes
    the probe interval must change it there too for those rows to follow.
    A baseline already equal to the probe interval is kept as it is; else the
    study probes that one interval.
    """
    rob = cfg.study.robustness
    dt = cfg.probe.interval_s
    if rob is None or rob.baseline_interval_s == dt:
        return cfg
    return cfg.replace({"study.robustness.intervals_s": [dt],
                        "study.robustness.baseline_interval_s": dt})


def _rows_dataset(rows: Mapping[str, Mapping[str, Any]], config: Mapping[str, Any]) -> xr.Dataset:
    from octoarm.io.netcdf import config_to_toml

    value = np.array([np.nan if rows[i]["value"] is None else float(rows[i]["value"])
                      for i in ROW_IDS])
    agrees = np.array([np.nan if rows[i]["agrees"] is None else float(bool(rows[i]["agrees"]))
                       for i in ROW_IDS])
    ds = xr.Dataset(
        {"row_value": ("row", value, {"long_name": "octoarm's value of the row (its unit is in "
                                      "the row's quantity)"}),
         "row_agrees": ("row", agrees, {"long_name": "1: agrees with the paper, 0: does not, "
                                        "NaN: no verdict", "units": "1"}),
         "row_text": ("row", np.array([rows[i]["octoarm"] for i in ROW_IDS], dtype=object))},
        coords={"row": np.array(ROW_IDS, dtype=object)},
        attrs={"config_toml": config_to_toml(config)},
    )
    return ds


def run_verdicts(cfg: Config, folder: str | os.PathLike[str], *,
                 recompute: bool = False) -> tuple[Path, bool, xr.Dataset]:
    """One point of the study: the four studies into ``folder`` (each reused when current), then
    ``folder/verdicts.nc`` with every row of :data:`ROWS`. Returns ``(path, reused, dataset)``.

    Theory and robustness run on ``cfg`` with the robustness baseline at the probe interval
    (:func:`robustness_at_probe_interval`), bending on :func:`bending_config`.
    """
    from octoarm.experiments.common import reuse_or_compute, run_study
    from octoarm.experiments.registry import get_study

    folder = Path(folder)
    config = cfg.to_dict()
    bend_cfg = bending_config(cfg)
    study_cfg = robustness_at_probe_interval(cfg)

    def compute():
        reach = run_study(get_study("reaching"), folder, config=cfg, recompute=recompute,
                          progress=False, figures=False)
        comparisons = {"reaching": reach.comparisons}
        for name in ("theory", "robustness"):
            comparisons[name] = run_study(get_study(name), folder, config=study_cfg,
                                          reaching_dataset=reach.dataset_path,
                                          recompute=recompute, progress=False,
                                          figures=False).comparisons
        comparisons["bending"] = run_study(get_study("bending"), folder, config=bend_cfg,
                                           recompute=recompute, progress=False,
                                           figures=False).comparisons
        return _rows_dataset(verdict_rows(comparisons), config)

    path = folder / VERDICTS_FILE
    ds, reused = reuse_or_compute(path, {"run": "verdicts", "config": config}, compute,
                                  recompute=recompute, allow_nonfinite=lambda d: ["row_value",
                                                                                  "row_agrees"],
                                  title="octoarm identification study: one point's verdicts")
    return path, reused, ds


__all__ = ["ROWS", "ROW_IDS", "RowSpec", "STUDIES", "VERDICTS_FILE", "bending_config", "is_row",
           "robustness_at_probe_interval", "run_verdicts", "verdict_rows"]
