"""The sweep file: a base configuration, the axes to vary, the quantities to summarise.

A sweep file (TOML) reads::

    [base]
    config = "reaching"        # a packaged configuration or a TOML path (relative to this file)
    run = "reaching"           # "simulate", a study's name (octoarm.experiments.registry) or
                               # "verdicts" (every verdict row: octoarm.experiments.verdicts)
    profile = "quick"          # optional: the configuration's [profile.NAME]
    [base.set]                 # optional: dotted overrides applied to every point
    "arm.n_segments" = 5

    [axes]                     # a product: one dimension per key
    "activation.travel_time_s" = [0.5, 1.0, 2.0]

    [[zip]]                    # optional: keys varied together, one dimension per group
    "arm.width_base_m" = [0.015, 0.02]
    "arm.width_tip_m" = [0.001, 0.002]

    [summary]
    quantities = ["tangential_stiffness"]   # variables of a point's result to keep and plot
    reduce = "mean"            # over each quantity's own dimensions, for the figures

``[axes]`` and the ``[[zip]]`` groups form a product grid (a zip group is one
dimension, named by its first key, with the other keys as coordinates along
it). Instead, ``[[points]]`` lists the points explicitly (each a table of
dotted keys); the result then has one ``point`` dimension.

:func:`load_sweep` resolves every point to a full :class:`~octoarm.io.config.Config`
and validates it before anything runs: a bad key or value is one
:class:`~octoarm.io.config.ConfigError` naming the point, its values and the key.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from octoarm.io.config import (
    Config,
    ConfigError,
    apply_profile,
    merge,
    nest,
    packaged_config,
    parse_config,
    read_toml,
    resolve_reference,
)

#: What a point may run besides a study: one simulation (``octoarm simulate``).
SIMULATE = "simulate"
#: ... or every verdict row of the paper on one configuration (the identification study's point,
#: :func:`octoarm.experiments.verdicts.run_verdicts`): the reaching configuration, with the
#: bending study's settings as its ``[study.bending]`` table.
VERDICTS = "verdicts"

#: Reductions the summary figures may take over a quantity's own dimensions.
REDUCTIONS = ("mean", "max", "min", "median")

_TOP = ("base", "axes", "zip", "points", "summary")

#: A point's record of what it did (``DIR/points/<key>/outcome.json``), beside its result.
OUTCOME_FILE = "outcome.json"
#: A point's outcome status.
COMPUTED, REUSED, FAILED = "computed", "reused", "failed"


@dataclasses.dataclass(frozen=True)
class Dimension:
    """One dimension of a product grid: ``keys`` (dotted) varied together over ``values``.

    ``values[i]`` holds one value per key. ``name`` is the first key.
    """

    keys: tuple[str, ...]
    values: tuple[tuple[Any, ...], ...]

    @property
    def name(self) -> str:
        return self.keys[0]

    def __len__(self) -> int:
        return len(self.values)


@dataclasses.dataclass(frozen=True)
class Point:
    """One point of a sweep: its index, its swept values (dotted key -> value) and its configuration.

    ``key``: a hash of what the point runs and its resolved configuration; its
    result lives in ``DIR/points/<key>/``.
    """

    index: int
    values: Mapping[str, Any]
    config: Config
    run: str

    @property
    def key(self) -> str:
        return point_key(self.run, self.config)

    def label(self) -> str:
        """``key = value, ...`` of its swept values."""
        return ", ".join(f"{k} = {v!r}" for k, v in self.values.items())


@dataclasses.dataclass(frozen=True)
class Sweep:
    """A resolved sweep: what every point runs, its dimensions (empty for a point list), its points.

    ``run``: ``"simulate"`` or a study's name. ``dimensions``: the product
    grid's dimensions in order (points are in C order over them), or ``()``
    when the points were listed (``[[points]]``). ``quantities``: result
    variables to keep in the combined dataset and to plot; ``reduce``: how
    the figures reduce them over their own dimensions. ``source``: the
    sweep file's mapping, as read.
    """

    run: str
    dimensions: tuple[Dimension, ...]
    points: tuple[Point, ...]
    quantities: tuple[str, ...]
    reduce: str = "mean"
    source: Mapping[str, Any] = dataclasses.field(default_factory=dict)

    @property
    def is_product(self) -> bool:
        return bool(self.dimensions)

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(len(d) for d in self.dimensions) if self.dimensions else (len(self.points),)

    @property
    def swept_keys(self) -> tuple[str, ...]:
        """Every swept dotted key, in order."""
        if self.dimensions:
            return tuple(k for d in self.dimensions for k in d.keys)
        keys: dict[str, None] = {}
        for p in self.points:
            keys.update(dict.fromkeys(p.values))
        return tuple(keys)


def point_key(run: str, config: Config) -> str:
    """The folder name of a point's result: a hash of what it runs and its resolved configuration."""
    text = json.dumps({"run": run, "config": config.to_dict()}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def point_folder(out: str | os.PathLike[str], point: Point) -> Path:
    """``out/points/<key>``: where a point's result and outcome live."""
    return Path(out) / "points" / point.key


def _table(data: Mapping[str, Any], key: str, where: str) -> dict[str, Any]:
    value = data.get(key, {})
    if not isinstance(value, Mapping):
        raise ConfigError(f"{where}{key} = {value!r}: expected a table")
    return dict(value)


def _flat(table: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Dotted keys of a table written either way (``"a.b" = 1`` or ``[x.a] b = 1``)."""
    out: dict[str, Any] = {}
    for key, value in table.items():
        full = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(_flat(value, f"{full}."))
        else:
            out[full] = value
    return out


def _value_list(key: str, values: Any, where: str) -> tuple[Any, ...]:
    if not isinstance(values, list) or not values:
        raise ConfigError(f"{where}{key} = {values!r}: expected a non-empty list of values")
    return tuple(values)


def _dimensions(data: Mapping[str, Any], where: str) -> tuple[Dimension, ...]:
    dims = [Dimension((key,), tuple((v,) for v in _value_list(key, values, f"{where}axes.")))
            for key, values in _flat(_table(data, "axes", where)).items()]
    groups = data.get("zip", [])
    if not isinstance(groups, list):
        raise ConfigError(f"{where}zip: expected [[zip]] tables")
    for g, group in enumerate(groups):
        if not isinstance(group, Mapping) or not group:
            raise ConfigError(f"{where}zip[{g}]: expected a table of dotted keys and value lists")
        flat = {k: _value_list(k, v, f"{where}zip[{g}].") for k, v in _flat(group).items()}
        lengths = {k: len(v) for k, v in flat.items()}
        if len(set(lengths.values())) != 1:
            raise ConfigError(f"{where}zip[{g}]: the zipped lists differ in length ({lengths}); "
                              "give every key of a group as many values")
        dims.append(Dimension(tuple(flat), tuple(zip(*flat.values()))))
    keys = [k for d in dims for k in d.keys]
    repeated = sorted({k for k in keys if keys.count(k) > 1})
    if repeated:
        raise ConfigError(f"{where}{repeated[0]}: swept twice (in [axes] and/or [[zip]] groups)")
    return tuple(dims)


def _base_data(base: Mapping[str, Any], run: str, folder: Path | None, where: str) -> dict[str, Any]:
    """The base configuration mapping: the study's packaged file, the named one over it."""
    from octoarm.experiments.registry import entry

    data: dict[str, Any] = {}
    if run == VERDICTS:  # the reaching configuration, with the bending study's own settings
        data = packaged_config("reaching")
        bending = apply_profile(packaged_config("bending"), base.get("profile")
                                if isinstance(base.get("profile"), str) else None)
        data = merge(data, {"study": {"bending": bending["study"]["bending"]}})
    elif run != SIMULATE:
        try:
            data = packaged_config(entry(run).config_name)
        except ValueError as err:
            raise ConfigError(f"{where}base.run = {run!r}: {err}, {SIMULATE!r} or "
                              f"{VERDICTS!r}") from None
    ref = base.get("config")
    if ref is not None:
        if not isinstance(ref, str):
            raise ConfigError(f"{where}base.config = {ref!r}: expected a packaged configuration "
                              "name or a TOML path")
        data = merge(data, resolve_reference(ref, folder))
    profile = base.get("profile")
    if profile is not None and not isinstance(profile, str):
        raise ConfigError(f"{where}base.profile = {profile!r}: expected a profile name")
    try:
        return apply_profile(data, profile)
    except ConfigError as err:
        raise ConfigError(f"{where}base.profile: {err}") from None


def _resolve(base: Mapping[str, Any], values: Mapping[str, Any], index: int, where: str) -> Config:
    try:
        return parse_config(merge(base, nest(values)))
    except ConfigError as err:
        shown = ", ".join(f"{k} = {v!r}" for k, v in values.items()) or "no swept values"
        raise ConfigError(f"{where}point {index} ({shown}): {err}") from None


def parse_sweep(data: Mapping[str, Any], *, folder: str | os.PathLike[str] | None = None,
                where: str = "") -> Sweep:
    """Check a sweep mapping (as read from TOML) and resolve and validate every point.

    ``folder``: where relative configuration paths are found (the sweep
    file's folder). ``where``: a prefix for error messages (the file name).
    Raises :class:`ConfigError` for the first problem, naming it; for a bad
    point, its index, its swept values and the key.
    """
    unknown = sorted(set(data) - set(_TOP))
    if unknown:
        raise ConfigError(f"{where}{unknown[0]}: unknown table of a sweep file (known: "
                          f"{', '.join(_TOP)})")
    base = _table(data, "base", where)
    extra = sorted(set(base) - {"config", "run", "profile", "set"})
    if extra:
        raise ConfigError(f"{where}base.{extra[0]}: unknown key (known: config, run, profile, set)")
    run = base.get("run", SIMULATE)
    if not isinstance(run, str):
        raise ConfigError(f"{where}base.run = {run!r}: expected {SIMULATE!r} or a study's name")
    run = run.strip().replace("-", "_")
    if run == SIMULATE and "config" not in base:
        raise ConfigError(f"{where}base.config: required for run = {SIMULATE!r} (a packaged "
                          "configuration name or a TOML path)")
    base_data = _base_data(base, run, Path(folder) if folder is not None else None, where)
    base_data = merge(base_data, nest(_flat(_table(base, "set", f"{where}base."))))

    dims = _dimensions(data, where)
    listed = data.get("points")
    if listed is not None and dims:
        raise ConfigError(f"{where}points: give either [axes]/[[zip]] or [[points]], not both")
    if listed is not None:
        if not isinstance(listed, list) or not listed or not all(isinstance(p, Mapping)
                                                                 for p in listed):
            raise ConfigError(f"{where}points: expected [[points]] tables of dotted keys")
        point_values = [_flat(p) for p in listed]
    elif dims:
        point_values = [{k: v for d, combo in zip(dims, combos) for k, v in zip(d.keys, combo)}
                        for combos in itertools.product(*(d.values for d in dims))]
    else:
        raise ConfigError(f"{where}axes: the sweep varies nothing; give [axes], [[zip]] or "
                          "[[points]]")
    points = tuple(Point(i, values, _resolve(base_data, values, i, where), run)
                   for i, values in enumerate(point_values))

    summary = _table(data, "summary", where)
    extra = sorted(set(summary) - {"quantities", "reduce"})
    if extra:
        raise ConfigError(f"{where}summary.{extra[0]}: unknown key (known: quantities, reduce)")
    quantities = summary.get("quantities", [])
    if not isinstance(quantities, list) or not all(isinstance(q, str) for q in quantities):
        raise ConfigError(f"{where}summary.quantities = {quantities!r}: expected a list of "
                          "variable names of a point's result")
    reduce = summary.get("reduce", "mean")
    if reduce not in REDUCTIONS:
        raise ConfigError(f"{where}summary.reduce = {reduce!r}: expected one of "
                          f"{', '.join(REDUCTIONS)}")
    keys = [p.key for p in points]
    if len(set(keys)) != len(keys):
        first = next(i for i, k in enumerate(keys) if keys.count(k) > 1)
        twin = keys.index(keys[first], first + 1)
        raise ConfigError(f"{where}points {first} and {twin} resolve to the same configuration "
                          f"({points[first].label()} / {points[twin].label()})")
    return Sweep(run, dims, points, tuple(quantities), reduce, dict(data))


def load_sweep(path: str | os.PathLike[str]) -> Sweep:
    """Read a sweep file (schema in the module docstring); errors name the file."""
    path = Path(path)
    return parse_sweep(read_toml(path), folder=path.parent, where=f"{path}: ")


__all__ = ["COMPUTED", "Dimension", "FAILED", "OUTCOME_FILE", "Point", "REDUCTIONS", "REUSED",
           "SIMULATE", "VERDICTS", "Sweep", "load_sweep", "parse_sweep", "point_folder", "point_key"]

