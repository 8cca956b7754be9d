"""The identification study: which unstated choices reproduce the paper's verdicts (issue 16).

The paper leaves choices unstated that octoarm must make (MODEL.md 12): the
probe interval, the static-force definition (MODEL.md 5.4), the split of the
probe force, the active force-length curve (MODEL.md 4.5), the bending
study's activation level, the tip width. This study varies them and records
every verdict row of the paper's comparison (the report's table: 19 rows, a
claim of the paper each, with octoarm's value and whether it agrees) at each
setting, all rows of one setting evaluated on the same runs.

**A point** (``run = "verdicts"`` in a sweep file,
:func:`octoarm.experiments.verdicts.run_verdicts`) runs
the reaching, theory and robustness studies on one reaching configuration
and the bending study on the bending configuration with the same probe,
muscle and ``[study.bending]`` settings (the bending arm is square, so the
reaching arm's taper and tip width do not apply to it), into the point's
folder, and keeps each row's value and verdict (:data:`ROWS`). The grid is a
sweep file (:mod:`octoarm.sweeps.spec`), run by the sweep engine: serially,
on a local Dask cluster or on a given scheduler; an interrupted study resumes
with the points (and, inside a point, the studies) it lacks.

**Two results** (:func:`analyse`):

* *sensitivity*: each row's value and verdict at every point against the
  spec default (the point with no swept values), the figure a rows x points
  map;
* *consistency*: the setting chosen on a declared subset of the rows
  (:data:`SELECTION`: the Section IV-A alignment of the reaching ellipses and
  the Section VI robustness of Fig. 13): the most of them agreeing, ties to
  the one nearest the paper's claims on those rows (:data:`SELECTION_MISS`),
  then to the point listed first; the other rows are then reported at that setting as
  they come out, a test and not a fit. Whether one point of the grid makes
  every row agree at once, and if not, which rows never agree together
  while each agrees somewhere, with the points as evidence.

``identify.nc`` holds ``row_value`` and ``row_agrees`` (1 agrees, 0 not, NaN
no value) over ``point`` x ``row``, each point's swept values as coordinates
and its change from the default as ``change``; ``identify_summary.json`` the
two results.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from octoarm.experiments.verdicts import (
    ROW_IDS,
    ROWS,
    VERDICTS_FILE,
    RowSpec,
    bending_config,
    robustness_at_probe_interval,
    run_verdicts,
    verdict_rows,
)

#: The combined sweep of the points, inside the study's folder.
POINTS_FOLDER = "identify_points"
#: The packaged sweep files of the study (full, ``--quick``).
SWEEP_FILES = {False: "identify.toml", True: "identify-quick.toml"}


#: The rows the consistent setting is chosen on, declared before any point ran: the Section
#: IV-A alignment of the reaching ellipses (Fig. 2) and the Section VI robustness (Fig. 13).
SELECTION: tuple[str, ...] = ("reach_alignment", "reach_bend_orientation", "robust_proximal",
                              "robust_tip")

#: How far a selection row's value is from the paper's claim, in units of the band the study
#: accepts (< 1 agrees): the tie-break between settings where as many selection rows agree
#: (the smallest sum wins). Alignment: median |delta| over the 5 deg the reaching study accepts;
#: bend orientation: distance from 30 deg over 10 deg; Fig. 13 proximal: the change over 1 %;
#: Fig. 13 tip: distance from 41 % over the 25 % of it the robustness study accepts.
SELECTION_MISS = {
    "reach_alignment": lambda v: abs(v) / 5.0,
    "reach_bend_orientation": lambda v: abs(v - 30.0) / 10.0,
    "robust_proximal": lambda v: abs(v) / 1.0,
    "robust_tip": lambda v: abs(v - 41.0) / (0.25 * 41.0),
}

# --------------------------------------------------------------------------- the sweep


def identify_sweep(*, quick: bool = False, path: str | os.PathLike[str] | None = None):
    """The study's grid: the sweep file at ``path``, or the packaged one (``--quick``: the small
    grid). Every point is validated; the sweep must run ``"verdicts"`` and list, as its first
    point or anywhere, one point with no swept values (the spec default)."""
    from importlib.resources import files

    from octoarm.io.config import ConfigError
    from octoarm.sweeps.spec import VERDICTS, load_sweep

    if path is None:
        path = files("octoarm.configs").joinpath(SWEEP_FILES[bool(quick)])
    sweep = load_sweep(Path(str(path)))
    if sweep.run != VERDICTS:
        raise ConfigError(f"{path}: base.run = {sweep.run!r}: the identification study runs "
                          f"{VERDICTS!r} points")
    if sweep.is_product:
        raise ConfigError(f"{path}: give the settings as [[points]] (one of them empty: the spec "
                          "default), not as [axes]")
    if not any(not p.values for p in sweep.points):
        raise ConfigError(f"{path}: no point without swept values: list an empty [[points]] "
                          "table, the spec default the others are compared with")
    return sweep


def _change_label(values: Mapping[str, Any], default: Mapping[str, Any]) -> str:
    from octoarm.sweeps.combine import config_value

    changed = [f"{k.split('.')[-1]}={v}" for k, v in values.items()
               if config_value(default, k) != v]
    return ", ".join(changed) or "spec default"


def _agree_sets(agrees: np.ndarray) -> list[set[int]]:
    return [set(np.flatnonzero(agrees[p] == 1.0)) for p in range(agrees.shape[0])]


def analyse(ds: xr.Dataset) -> dict[str, Any]:
    """Sensitivity and consistency of the rows over the points of ``ds`` (``identify.nc``)."""
    value = ds["row_value"].values
    agrees = ds["row_agrees"].values
    labels = [str(c) for c in ds["change"].values]
    failed = ds["failed"].values.astype(bool)
    d = labels.index("spec default")
    rows = [str(r) for r in ds["row"].values]
    sel = [rows.index(r) for r in SELECTION]
    held = [i for i in range(len(rows)) if i not in sel]

    def count(p, idx):
        return int(np.sum(agrees[p, idx] == 1.0))

    sensitivity = {}
    for i, r in enumerate(rows):
        per = {}
        for p, lab in enumerate(labels):
            if p == d:
                continue
            v, v0 = value[p, i], value[d, i]
            per[lab] = {"value": None if np.isnan(v) else float(v),
                        "change": None if np.isnan(v) or np.isnan(v0) else float(v - v0),
                        "agrees": None if np.isnan(agrees[p, i]) else bool(agrees[p, i]),
                        "flips": bool(not np.isnan(agrees[p, i]) and not np.isnan(agrees[d, i])
                                      and agrees[p, i] != agrees[d, i])}
        moved_by = sorted(lab for lab, e in per.items() if e["flips"])
        sensitivity[r] = {"default_value": None if np.isnan(value[d, i]) else float(value[d, i]),
                          "default_agrees": None if np.isnan(agrees[d, i]) else bool(agrees[d, i]),
                          "points": per, "flipped_by": moved_by}

    def miss(p):  # the tie-break: the selection rows' summed distance from the paper's claims
        total = 0.0
        for r, i in zip(SELECTION, sel):
            total += np.inf if np.isnan(value[p, i]) else float(SELECTION_MISS[r](value[p, i]))
        return total

    ok = [p for p in range(len(labels)) if not failed[p]]
    # most selection rows agreeing; then the smallest summed miss; then the first listed
    chosen = min(ok, key=lambda p: (-count(p, sel), miss(p), p)) if ok else d
    everywhere = [labels[p] for p in ok if count(p, list(range(len(rows)))) == len(rows)]
    sets = _agree_sets(agrees)
    somewhere = [i for i in range(len(rows)) if any(i in s for s in sets)]
    never = [rows[i] for i in range(len(rows)) if i not in somewhere]
    contradictions = []
    for a_i, a in enumerate(somewhere):
        for b in somewhere[a_i + 1:]:
            if not any(a in s and b in s for s in sets):
                contradictions.append({
                    "rows": [rows[a], rows[b]],
                    "agrees_first_at": [labels[p] for p in range(len(labels)) if a in sets[p]],
                    "agrees_second_at": [labels[p] for p in range(len(labels)) if b in sets[p]]})
    best_all = max(ok, key=lambda p: count(p, list(range(len(rows))))) if ok else d

    def at(p):
        return {rows[i]: {"value": None if np.isnan(value[p, i]) else float(value[p, i]),
                          "agrees": None if np.isnan(agrees[p, i]) else bool(agrees[p, i])}
                for i in range(len(rows))}

    return {
        "points": labels,
        "failed_points": {labels[p]: str(ds["error"].values[p]) for p in range(len(labels))
                          if failed[p]},
        "rows": rows,
        "selection_rows": list(SELECTION),
        "sensitivity": sensitivity,
        "consistency": {
            "selected": labels[chosen], "selected_index": int(chosen), "default_index": int(d),
            "selection_agree": count(chosen, sel), "selection_total": len(sel),
            "selection_miss": miss(chosen), "default_selection_miss": miss(d),
            "held_out_agree": count(chosen, held), "held_out_total": len(held),
            "default_selection_agree": count(d, sel), "default_held_out_agree": count(d, held),
            "at_selected": at(chosen), "at_default": at(d),
            "every_row_holds_at": everywhere,
            "most_rows_at": labels[best_all], "most_rows_agree": count(best_all,
                                                                       list(range(len(rows)))),
            "never_agree": never,
            "contradicting_pairs": contradictions,
        },
    }


def identify_comparisons(summary: Mapping[str, Any]):
    """The study's rows for the report's table (beyond the paper: no verdict of its own)."""
    from octoarm.experiments.common import Comparison

    c = summary["consistency"]
    n = len(summary["rows"])
    pairs = c["contradicting_pairs"]
    rows = [
        Comparison("identify", f"setting chosen on the rows {', '.join(SELECTION)} (most agreeing; "
                   "ties to the nearest to the paper's claims on them)", "(not stated)",
                   f"{c['selected']}: {c['selection_agree']} of {c['selection_total']} agree "
                   f"(spec default {c['default_selection_agree']})", agrees=None),
        Comparison("identify", "held-out rows that agree at the chosen setting, no parameter "
                   "changed after seeing them", "(all)",
                   f"{c['held_out_agree']} of {c['held_out_total']} (spec default "
                   f"{c['default_held_out_agree']})", value=float(c["held_out_agree"]),
                   agrees=None),
        Comparison("identify", f"a point of the grid where all {n} rows agree", "(one model)",
                   ", ".join(c["every_row_holds_at"]) or
                   f"none; at most {c['most_rows_agree']} of {n} ({c['most_rows_at']})",
                   agrees=None,
                   explanation="" if c["every_row_holds_at"] else (
                       f"never agreeing anywhere in the grid: {', '.join(c['never_agree']) or 'none'}"
                       f"; pairs each agreeing somewhere but never together: {len(pairs)}"
                       + (f" (e.g. {pairs[0]['rows'][0]} / {pairs[0]['rows'][1]})" if pairs
                          else ""))),
    ]
    return tuple(rows)


@dataclasses.dataclass(frozen=True)
class IdentifyResult:
    """What :func:`run_identify` wrote: ``identify.nc``, the summary, the figure, the sweep's
    point counts (``sweep``: its summary), and the report rows."""

    dataset_path: Path
    summary: Mapping[str, Any]
    figures: Mapping[str, Path]
    sweep: Mapping[str, Any]
    comparisons: tuple


def identify_dataset(sweep, combined: xr.Dataset, *, quick: bool = False) -> xr.Dataset:
    """``identify.nc``'s dataset from the sweep's combined one: each point's change from the spec
    default (``change``), the rows' figure, study and quantity, the declared selection rows."""
    default = next(p for p in sweep.points if not p.values).config.to_dict()
    ds = combined.assign_coords(change=("point", np.array(
        [_change_label(p.values, default) for p in sweep.points], dtype=object)))
    ds.attrs.update({"title": "octoarm identification study: the paper's verdict rows over the "
                              "unstated choices",
                     "selection_rows": " ".join(SELECTION), "quick": int(bool(quick))})
    for name in ("figure", "study", "quantity"):
        ds[f"row_{name}"] = ("row", np.array([getattr(r, name) for r in ROWS], dtype=object))
    # a swept key a point leaves unset (the force-length family's, say) is NaN there: the
    # configuration's default applies
    for key in sweep.swept_keys:
        if key in ds.coords and ds[key].dtype.kind == "f" and np.isnan(ds[key].values).any():
            ds[key].attrs["comment"] = "NaN: not set at that point (the configuration's default)"
    return ds


def write_identify(ds: xr.Dataset, path: str | os.PathLike[str]) -> xr.Dataset:
    """Write ``identify.nc`` atomically (NaN allowed: no verdict, no value, a key not set) and
    return the dataset as it reads back."""
    from octoarm.io.netcdf import write_and_load

    return write_and_load(ds, path, allow_nonfinite=[v for v in ds.variables
                                                     if ds[v].dtype.kind == "f"])


def run_identify(out_dir: str | os.PathLike[str], *, quick: bool = False,
                 sweep_file: str | os.PathLike[str] | None = None, executor=None,
                 recompute: bool = False, retry_failed: bool = False, progress: bool = True,
                 figures: bool = True) -> IdentifyResult:
    """Run (or resume) the study into ``out_dir``; see the module docstring.

    ``executor``: as :func:`octoarm.sweeps.engine.run_sweep` (None: in this process).
    Writes ``identify.nc``, ``identify_summary.json`` and ``fig_identify.png``.
    """
    from octoarm.experiments.common import finite_json, write_summary
    from octoarm.io.netcdf import read_dataset
    from octoarm.io.results import check_output_folder
    from octoarm.sweeps.spec import point_folder
    from octoarm.sweeps.engine import run_sweep

    out = check_output_folder(out_dir)
    sweep = identify_sweep(quick=quick, path=sweep_file)
    result = run_sweep(sweep, out / POINTS_FOLDER, executor, recompute=recompute,
                       retry_failed=retry_failed, progress=progress, figures=False)
    ds = read_dataset(result.dataset_path)
    if "row_value" not in ds:  # every point failed: nothing to analyse
        first = next(iter(result.summary["failures"]), "no point ran")
        raise ValueError(f"all {len(sweep.points)} points failed (their tracebacks: "
                           f"{out / POINTS_FOLDER}/points/*/traceback.txt); the first error: {first}")
    ds = write_identify(identify_dataset(sweep, ds, quick=quick), out / "identify.nc")
    path = out / "identify.nc"
    summary = {**analyse(ds), "sweep": {k: v for k, v in result.summary.items()
                                        if k != "figures"}}
    c = summary["consistency"]
    for key, index in (("at_selected", c["selected_index"]), ("at_default", c["default_index"])):
        texts = _row_texts(point_folder(out / POINTS_FOLDER, sweep.points[index]))
        for r, entry in c[key].items():
            entry["text"] = texts.get(r, "not run")
    comparisons = identify_comparisons(summary)
    write_summary(out, "identify", finite_json(summary), comparisons)
    figs: dict[str, Path] = {}
    if figures:
        from octoarm.plot.identify import figure_identify

        figs["identify"] = figure_identify(ds, out / "fig_identify.png",
                                           chosen=summary["consistency"]["selected_index"])
    return IdentifyResult(path, summary, figs, result.summary, comparisons)


def _row_texts(folder: Path) -> dict[str, str]:
    """Each row's text (octoarm's value as the report writes it) at one point, from its file."""
    from octoarm.io.netcdf import read_dataset

    try:
        ds = read_dataset(folder / VERDICTS_FILE)
    except (OSError, ValueError):
        return {}
    return {str(r): str(t) for r, t in zip(ds["row"].values, ds["row_text"].values)}


def read_identify(folder: str | os.PathLike[str]) -> dict[str, Any] | None:
    """The summary an earlier :func:`run_identify` wrote into ``folder``, or None."""
    path = Path(folder) / "identify_summary.json"
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


__all__ = ["IdentifyResult", "ROWS", "ROW_IDS", "RowSpec", "SELECTION", "SELECTION_MISS",
           "VERDICTS_FILE", "analyse", "bending_config", "identify_comparisons",
           "identify_dataset", "identify_sweep", "read_identify", "robustness_at_probe_interval",
           "run_identify", "run_verdicts", "verdict_rows", "write_identify"]
