"""Ensembles of a study: every reported row as a median with its 5-95 % range over members.

The reach amplifies tiny differences (docs/model.md, "How small differences
grow along a motion"): a change of the initial state at rounding level moves
the distal arm by millimetres half-way through the reach, and the rows of
the paper-against-octoarm table that depend on it by up to 10 %. A single
run's row cannot show that. An ensemble of ``members`` runs does: member
``i`` is the study's configuration with ``[perturbation] relative =
level, seed = seed + i`` (:class:`~octoarm.io.config.PerturbationConfig`:
the initial nodes displaced by ``level * arm.length_m`` times a standard
normal, reproducible from the seed; with ``parameters`` also the arm's and
muscles' physical constants, ``perturbation.parameters_relative``), so the
members differ only in numbers.
Their reaches run as one batch
(:func:`~octoarm.experiments.reaching.reaching_datasets`, the sweep
engine's batched path); every other study runs per member, reading its
member's reach. Each member is an ordinary study result in
``DIR/ensemble/member-NNN/`` (reused when current, like any other).

Each row of the table is then computed per member and reported
(:func:`ensemble_comparison`) as the median over members, with the 5th and
95th percentiles (NumPy's linear interpolation) as its range; its verdict
is "agrees" or "disagrees" only where every member's verdict is the same,
and "undecided" otherwise. (Every member, not only those inside the 5-95 %
range: a verdict that one member in sixteen contradicts is not given.)

With one member (the default) nothing here runs: :func:`run_ensemble` is
:func:`~octoarm.experiments.common.run_study` itself, unperturbed.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from octoarm.experiments.common import (
    AbstractStudy,
    Comparison,
    ConfigLike,
    StudyInputs,
    StudyOutput,
    fmt,
    is_current,
    run_study,
    study_config,
    write_summary,
)
from octoarm.io.config import MAX_PERTURBATION_RELATIVE, Config
from octoarm.io.results import check_output_folder

log = logging.getLogger(__name__)

#: The default relative perturbation of an ensemble's initial nodes: rounding level.
DEFAULT_RELATIVE = 1e-12
#: The percentiles (%) of a row's range over the members.
LOW_PCT, HIGH_PCT = 5.0, 95.0
#: The folder, inside a study's output folder, holding the members.
ENSEMBLE_FOLDER = "ensemble"


def _is_level(value: float) -> bool:
    return (isinstance(value, (int, float, np.floating)) and not isinstance(value, bool)
            and math.isfinite(value) and 0 <= value <= MAX_PERTURBATION_RELATIVE)


def check_ensemble(members: int, relative: float, parameters: float = 0.0) -> None:
    """Raise ValueError (one line, naming the culprit) unless ``members`` >= 1 and
    ``relative`` and ``parameters`` lie in [0,
    :data:`~octoarm.io.config.MAX_PERTURBATION_RELATIVE`]."""
    if isinstance(members, bool) or not isinstance(members, (int, np.integer)) or members < 1:
        raise ValueError(f"ensemble size {members!r}: must be a whole number >= 1 (1: a single "
                         "unperturbed run)")
    if not _is_level(relative):
        raise ValueError(f"perturbation level {relative!r}: must be a number from 0 to "
                         f"{MAX_PERTURBATION_RELATIVE:g} (relative to the arm's length; 1e-12 is "
                         "rounding level)")
    if not _is_level(parameters):
        raise ValueError(f"parameter perturbation level {parameters!r}: must be a number from 0 "
                         f"to {MAX_PERTURBATION_RELATIVE:g} (relative to each constant; 0: none)")


def member_folder(out_dir: str | os.PathLike[str], index: int) -> Path:
    """The folder of member ``index`` (0-based) of an ensemble written into ``out_dir``."""
    return Path(out_dir) / ENSEMBLE_FOLDER / f"member-{index:03d}"


def member_overrides(index: int, relative: float, seed: int = 0,
                     parameters: float = 0.0) -> dict[str, Any]:
    """The configuration keys (dotted) that make member ``index``: its perturbation
    (``parameters``: ``perturbation.parameters_relative``, left out when 0)."""
    keys: dict[str, Any] = {"perturbation.relative": float(relative),
                            "perturbation.seed": int(seed) + int(index)}
    if parameters:
        keys["perturbation.parameters_relative"] = float(parameters)
    return keys


def spread(values: Sequence[float]) -> tuple[float, float, float]:
    """(median, 5th percentile, 95th percentile) of ``values`` (NumPy's linear interpolation)."""
    x = np.asarray(values, dtype=np.float64)
    if x.size == 0:
        raise ValueError("spread of no values")
    low, high = np.percentile(x, [LOW_PCT, HIGH_PCT])
    return float(np.median(x)), float(low), float(high)


def _unit(row: Comparison) -> str | None:
    """The unit of a row's text when it is its value and one word ("19.93 %", "-0.243 points",
    "1"), else None."""
    if row.value is None:
        return None
    number, _, unit = row.octoarm.strip().partition(" ")
    try:
        shown = float(number)
    except ValueError:
        return None
    if " " in unit or not math.isclose(shown, row.value, rel_tol=0.01, abs_tol=1e-12):
        return None
    return unit


def ensemble_comparison(rows: Sequence[Comparison]) -> Comparison:
    """One row of the table from the same row of every member (same figure and quantity).

    ``value``: the median of the members' values, ``low``/``high`` their 5th
    and 95th percentiles (None where no member has a number); ``agrees``:
    True or False where every member's verdict is that, None where no member
    tests a claim; otherwise None with ``undecided`` True.
    """
    if not rows:
        raise ValueError("an ensemble row needs at least one member's row")
    first = rows[0]
    n = len(rows)
    values = [r.value for r in rows if r.value is not None]
    verdicts = [r.agrees for r in rows]
    agreeing = sum(v is True for v in verdicts)
    if all(v is None for v in verdicts):
        agrees, undecided = None, False
    elif agreeing == n or all(v is False for v in verdicts):
        agrees, undecided = verdicts[0], False
    else:
        agrees, undecided = None, True
    median = low = high = None
    if values:
        median, low, high = spread(values)
        unit = _unit(first)
        text = (f"{fmt(median, unit or '')} (5-95 %: {fmt(low)} to {fmt(high)}; {n} members)"
                if unit is not None else
                f"median {fmt(median)} (5-95 %: {fmt(low)} to {fmt(high)}; {n} members; "
                f"member 0: {first.octoarm})")
        if len(values) < n:
            text += f"; {n - len(values)} members without a value"
    else:
        texts = {r.octoarm for r in rows}
        text = first.octoarm if len(texts) == 1 else (
            f"{first.octoarm} (member 0; {len(texts)} different values over {n} members)")
    if undecided:
        explanation = (f"undecided: {agreeing} of {n} members agree with the paper, the others "
                       "do not (the ensemble's range straddles the paper's claim)")
    elif agrees is False:
        explanation = next(r.explanation for r in rows if r.agrees is False)
    else:
        explanation = first.explanation if agrees is None else ""
    return Comparison(first.figure, first.quantity, first.paper, text, median, agrees, explanation,
                      low, high, n, undecided)


def ensemble_comparisons(member_rows: Sequence[Sequence[Comparison]]) -> tuple[Comparison, ...]:
    """The table's rows of an ensemble from each member's rows (:func:`ensemble_comparison`).

    Rows are matched by (figure, quantity), in the order of the first member
    that has them; a row some members lack counts only those that have it.
    """
    order: dict[tuple[str, str], list[Comparison]] = {}
    for rows in member_rows:
        for row in rows:
            order.setdefault((row.figure, row.quantity), []).append(row)
    return tuple(ensemble_comparison(rows) for rows in order.values())


def member_configs(study: AbstractStudy, members: int, relative: float = DEFAULT_RELATIVE,
                   seed: int = 0, *, config: ConfigLike = None, quick: bool = False,
                   overrides: Mapping[str, Any] | None = None,
                   parameters: float = 0.0) -> list[Config]:
    """The resolved configuration of each member (:func:`member_overrides` over ``overrides``)."""
    return [study_config(study, config, quick=quick,
                         overrides={**dict(overrides or {}),
                                    **member_overrides(i, relative, seed, parameters)})
            for i in range(members)]


def _reaching_members(out: Path, cfgs: Sequence[Config], *, recompute: bool, progress: bool,
                      figures: bool) -> list[StudyOutput]:
    """Run (or reuse) the reaching study of every member, those not current as one batch."""
    from octoarm.experiments.reaching import reaching_datasets
    from octoarm.experiments.registry import get_study

    study = get_study("reaching")
    pending = [i for i, cfg in enumerate(cfgs) if recompute or not is_current(
        member_folder(out, i) / study.file_name, study.identity(cfg, StudyInputs()))]
    computed: dict[int, Any] = {}
    if len(pending) > 1:
        log.info("reaching: %d ensemble members as one batch", len(pending))
        for i, ds in zip(pending, reaching_datasets([cfgs[i] for i in pending],
                                                    progress=progress)):
            if isinstance(ds, Exception):
                log.error("reaching: ensemble member %d (perturbation.seed %d) failed", i,
                          cfgs[i].perturbation.seed)
                raise ds
            computed[i] = ds
    return [run_study(study, member_folder(out, i), config=cfg, recompute=recompute,
                      progress=progress, figures=figures and i == 0, dataset=computed.get(i))
            for i, cfg in enumerate(cfgs)]


def run_ensemble(
    study: AbstractStudy,
    out_dir: str | os.PathLike[str],
    members: int = 1,
    relative: float = DEFAULT_RELATIVE,
    seed: int = 0,
    *,
    config: ConfigLike = None,
    quick: bool = False,
    overrides: Mapping[str, Any] | None = None,
    reaching_dataset=None,
    recompute: bool = False,
    progress: bool = True,
    figures: bool = True,
    parameters: float = 0.0,
) -> StudyOutput:
    """Run (or reuse) ``study`` as an ensemble of ``members`` into ``out_dir`` (module docstring).

    ``relative``: the perturbation of the initial nodes relative to the
    arm's length (default 1e-12, rounding level; at most 1e-3); ``seed``:
    member ``i`` uses seed ``seed + i``; ``parameters``: the relative
    perturbation of the arm's and muscles' physical constants
    (:class:`~octoarm.io.config.PerturbationConfig`; default 0, none; at
    most 1e-3). The other arguments are
    :func:`~octoarm.experiments.common.run_study`'s. With ``members`` 1
    this is :func:`run_study`, unperturbed. Otherwise the members are
    written into ``out_dir/ensemble/member-NNN/`` (member 0's figures
    drawn there), ``out_dir/<name>_summary.json`` holds the rows with their
    spreads and every member's value, and the returned output's
    ``dataset_path`` and ``figures`` are member 0's. A study that reads the
    reach reads its own member's: ``reaching_dataset`` must then be None.
    """
    check_ensemble(members, relative, parameters)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"ensemble seed {seed!r}: must be a whole number >= 0")
    if members == 1:
        return run_study(study, out_dir, config=config, quick=quick, overrides=overrides,
                         reaching_dataset=reaching_dataset, recompute=recompute,
                         progress=progress, figures=figures)
    if reaching_dataset is not None:
        raise ValueError("a reaching dataset cannot be given to an ensemble of more than one "
                         "member: each member reads its own reach (leave it out)")
    out = check_output_folder(out_dir)  # before a minute is computed
    cfgs = member_configs(study, members, relative, seed, config=config, quick=quick,
                          overrides=overrides, parameters=parameters)
    if study.name == "reaching" or study.needs_reaching:
        reaches = _reaching_members(out, cfgs, recompute=recompute and study.name == "reaching",
                                    progress=progress, figures=figures and study.name == "reaching")
    if study.name == "reaching":
        outputs = reaches
    else:
        outputs = [run_study(study, member_folder(out, i), config=cfg, recompute=recompute,
                             progress=progress, figures=figures and i == 0,
                             reaching_dataset=reaches[i].dataset_path if study.needs_reaching
                             else None)
                   for i, cfg in enumerate(cfgs)]
    rows = ensemble_comparisons([o.comparisons for o in outputs])
    by_row: dict[tuple[str, str], dict[str, list]] = {}
    for o in outputs:
        for r in o.comparisons:
            entry = by_row.setdefault((r.figure, r.quantity), {"values": [], "agrees": []})
            entry["values"].append(r.value)
            entry["agrees"].append(r.agrees)
    summary = {
        "ensemble": {
            "members": members,
            "perturbation_relative": float(relative),
            "parameters_relative": float(parameters),
            "seed": int(seed),
            "percentiles": [LOW_PCT, HIGH_PCT],
            "verdict": "agrees/disagrees only where every member's verdict is the same; "
                       "undecided otherwise",
            "member_folders": [str(member_folder(Path("."), i)) for i in range(members)],
            "rows": [{"figure": f, "quantity": q, **v} for (f, q), v in by_row.items()],
        },
    }
    write_summary(out, study.name, summary, rows)
    first = outputs[0]
    return StudyOutput(study.name, first.dataset_path, first.figures, summary, rows,
                       all(o.reused for o in outputs), first.config)


__all__ = [
    "DEFAULT_RELATIVE",
    "ENSEMBLE_FOLDER",
    "HIGH_PCT",
    "LOW_PCT",
    "check_ensemble",
    "ensemble_comparison",
    "ensemble_comparisons",
    "member_configs",
    "member_folder",
    "member_overrides",
    "run_ensemble",
    "spread",
]
