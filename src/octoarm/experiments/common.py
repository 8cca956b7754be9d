"""One shape for every study, and one runner that reuses, writes and summarises it.

A study of the paper (reaching, bending, theory, robustness, probe-interval)
is an :class:`AbstractStudy`: a name, the packaged configuration its
defaults come from (``configs/<config_name>.toml``, table
``[study.<name>]``), what its result is keyed on (:meth:`~AbstractStudy.identity`),
the computation of its dataset, its summary, its rows of the
paper-against-octoarm table and its figures. :func:`run_study` does the rest
for all of them: it resolves the configuration (packaged defaults, the user's
file, the ``quick`` profile, overrides), brings the reaching dataset a study
needs, reuses a current result or computes and writes it atomically, writes
``<name>_summary.json`` and draws the figures. The registry of studies is
:data:`octoarm.experiments.registry.STUDIES`; the command line and
``octoarm reproduce`` both go through :func:`run_study`.

:class:`Comparison` is one row of the paper-against-octoarm table of the
report: what the paper reports, what octoarm measures, and the explanation
where they differ.
"""

from __future__ import annotations

import abc
import dataclasses
import hashlib
import json
import logging
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any, ClassVar

import equinox as eqx
import xarray as xr

from octoarm.io.atomic import write_text_atomic
from octoarm.io.config import (
    Config,
    ConfigError,
    apply_profile,
    merge,
    nest,
    packaged_config,
    parse_config,
    read_toml,
)
from octoarm.experiments.registry import StudyEntry
from octoarm.io.errors import ResultError
from octoarm.io.netcdf import read_config, write_and_load
from octoarm.io.results import check_output_folder, read_result

log = logging.getLogger(__name__)

#: The name of the profile ``quick`` selects in a configuration (``[profile.quick]``).
QUICK_PROFILE = "quick"


@dataclasses.dataclass(frozen=True)
class Comparison:
    """One reported number of the paper against octoarm's.

    ``figure``: the paper's figure or section (e.g. "Fig. 5", "Sec. VI").
    ``quantity``: what is compared, in words with its unit.
    ``paper``: the paper's value as the paper states it (text, e.g. "< 0.6 %").
    ``octoarm``: our measured value as text, with its unit.
    ``value``: our value as a number (None if not a single number).
    ``agrees``: whether ours agrees with the paper's claim (None: no claim to test).
    ``explanation``: where they differ, by how much and the documented model
    choice that most plausibly explains it; empty when they agree.

    A row of an ensemble (:mod:`octoarm.experiments.ensemble`) also has
    ``members`` (more than 1), ``value`` the median over them, ``low`` and
    ``high`` the 5th and 95th percentiles, and ``undecided`` True (with
    ``agrees`` None) where some members agree with the paper and some do not.
    """

    figure: str
    quantity: str
    paper: str
    octoarm: str
    value: float | None = None
    agrees: bool | None = None
    explanation: str = ""
    low: float | None = None
    high: float | None = None
    members: int = 1
    undecided: bool = False

    def __post_init__(self):
        for name in ("value", "low", "high"):
            v = getattr(self, name)
            if v is not None and not math.isfinite(float(v)):
                raise ValueError(f"Comparison {self.quantity!r}: {name} must be finite, got {v}")

    def to_dict(self) -> dict[str, Any]:
        """The row as a JSON-able dict (a single run's without the ensemble's fields)."""
        row = dataclasses.asdict(self)
        if self.members == 1:
            for name in ("low", "high", "members", "undecided"):
                row.pop(name)
        return row


@dataclasses.dataclass(frozen=True)
class StudyOutput:
    """The files and findings of one study run.

    ``dataset_path``: the study's netCDF file. ``figures``: figure key (e.g.
    "fig5") -> PNG path. ``summary``: the JSON-able summary (also written as
    ``<name>_summary.json``). ``comparisons``: rows for the report's table.
    ``reused``: True when the netCDF file was already current and was read
    back instead of recomputed. ``config``: the resolved configuration.
    ``dataset``: the study's dataset as a reader of ``dataset_path`` loads it
    (in memory, so a caller that needs it, such as a sweep, need not read
    the file back), or None.
    """

    name: str
    dataset_path: Path
    figures: Mapping[str, Path]
    summary: Mapping[str, Any]
    comparisons: tuple[Comparison, ...]
    reused: bool = False
    config: Config | None = None
    dataset: xr.Dataset | None = dataclasses.field(default=None, repr=False, compare=False)


@dataclasses.dataclass(frozen=True)
class StudyInputs:
    """What a study reads besides its configuration: the reaching study's dataset, if it needs it."""

    reaching: xr.Dataset | None = None


class AbstractStudy(eqx.Module):
    """Strategy: one of the paper's studies (see the module docstring). Subclasses are final.

    Its name, title and flags come from its registry entry (``entry``,
    :class:`~octoarm.experiments.registry.StudyEntry`): ``name`` (the command
    and file name), ``config_name`` (the packaged configuration holding its
    defaults), ``needs_reaching`` (it reads the reaching study's dataset),
    ``in_quick`` (part of ``reproduce --quick``), ``second_process`` (runs in
    ``reproduce``'s second process).
    """

    entry: ClassVar[StudyEntry]

    @property
    def name(self) -> str:
        return self.entry.name

    @property
    def title(self) -> str:
        return self.entry.title

    @property
    def config_name(self) -> str:
        return self.entry.config_name

    @property
    def needs_reaching(self) -> bool:
        return self.entry.needs_reaching

    @property
    def in_quick(self) -> bool:
        return self.entry.in_quick

    @property
    def second_process(self) -> bool:
        return self.entry.second_process

    @abc.abstractmethod
    def identity(self, cfg: Config, inputs: StudyInputs) -> dict[str, Any]:
        """The JSON-able configuration the result is keyed on (and stored with)."""

    @abc.abstractmethod
    def compute(self, cfg: Config, inputs: StudyInputs, *, progress: bool) -> xr.Dataset:
        """The study's dataset."""

    @abc.abstractmethod
    def summarise(self, ds: xr.Dataset, extra: Mapping[str, Any]) -> dict[str, Any]:
        """The JSON-able summary of a dataset (``extra``: what :meth:`supplement` returned)."""

    @abc.abstractmethod
    def comparisons(self, summary: Mapping[str, Any]) -> tuple[Comparison, ...]:
        """The study's rows of the paper-against-octoarm table."""

    @abc.abstractmethod
    def figures(self, ds: xr.Dataset, out: Path) -> dict[str, Path]:
        """Draw the study's figures into ``out``; figure key -> PNG (or GIF) path."""

    def nonfinite_variables(self, ds: xr.Dataset) -> list[str]:
        """Variables of a computed dataset allowed to hold NaN (default: none)."""
        return []

    def supplement(self, cfg: Config, inputs: StudyInputs, out: Path, *, recompute: bool,
                   progress: bool) -> dict[str, Any]:
        """Further results the summary needs, computed or reused beside the dataset (default none)."""
        return {}

    @property
    def file_name(self) -> str:
        """The study's netCDF file name."""
        return f"{self.name}.nc"

    def default_config(self, *, quick: bool = False) -> Config:
        """The study's packaged configuration (with its ``quick`` profile if asked)."""
        return parse_config(packaged_config(self.config_name),
                            profile=QUICK_PROFILE if quick else None)


# --------------------------------------------------------------------------- configuration


ConfigLike = Config | Mapping[str, Any] | str | os.PathLike[str] | None


def study_config(study: AbstractStudy, config: ConfigLike = None, *, quick: bool = False,
                 overrides: Mapping[str, Any] | None = None) -> Config:
    """The resolved configuration of ``study``.

    The study's packaged configuration, with ``config`` merged over it (a
    TOML path or a mapping; a :class:`Config` is taken as already
    resolved), then (``quick``) its ``[profile.quick]``, then ``overrides``
    (dotted keys, e.g. ``{"probe.force_n": 0.1}``).
    """
    packaged = packaged_config(study.config_name)
    where = f"{config}: " if isinstance(config, (str, os.PathLike)) else ""
    user = read_toml(config) if where else None  # its own errors name the file
    try:
        if isinstance(config, Config):
            data = config.to_dict()
            if quick:  # the packaged quick profile, over the given configuration
                data = merge(data, packaged.get("profile", {}).get(QUICK_PROFILE, {}))
        else:
            merged = merge(packaged, user if user is not None else dict(config or {}))
            data = apply_profile(merged, QUICK_PROFILE if quick else None)
        return parse_config(merge(data, nest(overrides or {})))
    except ConfigError as err:
        raise ConfigError(f"{where}{err}") from None


# --------------------------------------------------------------------------- reuse


#: The code a result depends on (package-relative): the physics, the stiffness engine, the
#: theory, the configuration and file layers and the studies' computations. Figures, the report,
#: the command line and reproduce's scheduling are left out: changing them keeps every result.
COMPUTING_CODE = ("model", "sim", "stiffness", "theory", "io", "batching.py", "runtime.py",
                  "experiments")
#: Files inside COMPUTING_CODE that compute nothing a result holds.
NOT_COMPUTING = ("experiments/reproduce.py", "experiments/registry.py", "experiments/ensemble.py",
                 "experiments/identify.py")


def code_version(root: Path | None = None) -> str:
    """octoarm's version plus a hash of the code that computes results (:data:`COMPUTING_CODE`).

    Stored with every study result, so a result is reused only by the code
    that computed it; a change of the figures, the report or the command line
    keeps it. ``root``: the package folder (default: this installation's).
    """
    import octoarm

    root = Path(octoarm.__file__).resolve().parent if root is None else Path(root)
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        rel = path.relative_to(root).as_posix()
        if rel.split("/")[0] not in COMPUTING_CODE or rel in NOT_COMPUTING:
            continue
        digest.update(rel.encode())
        digest.update(path.read_bytes())
    return f"{octoarm.__version__}+{digest.hexdigest()[:12]}"


def reusable(path: Path, config: Mapping[str, Any]) -> xr.Dataset | None:
    """The result at ``path`` read into memory if it was written from exactly ``config``, else None.

    A file that cannot be read back whole, lacks octoarm's provenance or whose
    data do not match their checksum is reported (a logged warning) and
    treated as absent: it is recomputed, never a crash.
    """
    path = Path(path)
    if not path.is_file():
        return None
    try:
        ds = read_result(path)
        if read_config(ds) == json.loads(json.dumps(dict(config))):
            return ds
    except (ResultError, OSError, ValueError) as error:
        log.warning("warning: %s cannot be reused (%s); recomputing it",
                    path, " ".join(str(error).split()))
    return None


def holds_config(path: Path, config: Mapping[str, Any]) -> bool:
    """Whether ``path`` is a readable result written from exactly ``config``."""
    path = Path(path)
    if not path.is_file():
        return False
    try:
        with xr.open_dataset(path, engine="h5netcdf") as ds:
            return read_config(ds) == json.loads(json.dumps(dict(config)))
    except (OSError, ValueError, KeyError, RuntimeError):  # h5py's errors on damaged files
        return False


def is_current(path: Path, config: Mapping[str, Any]) -> bool:
    """Whether :func:`reuse_or_compute` would reuse ``path`` for ``config`` (same code version too)."""
    return holds_config(path, {**dict(config), "code_version": code_version()})


def reuse_or_compute(path: Path, config: Mapping[str, Any], compute, *, recompute: bool = False,
                     allow_nonfinite=None, title: str | None = None) -> tuple[xr.Dataset, bool]:
    """The dataset at ``path`` if it was written from ``config``, else ``compute()`` written there.

    Returns ``(dataset, reused)``. ``config`` must be JSON-able and include
    everything the result depends on; :func:`code_version` is added to it,
    so a change of the code recomputes. ``allow_nonfinite(ds)``: the
    variables of the computed dataset allowed to hold NaN. ``title``: the
    file's CF ``title`` where the dataset sets none. The write is
    atomic, so an interrupted run leaves either the old file or none.
    """
    path = Path(path)
    keyed = {**dict(config), "code_version": code_version()}
    if not recompute:
        ds = reusable(path, keyed)
        if ds is not None:
            return ds, True
    ds = compute()
    if title is not None:
        ds.attrs.setdefault("title", title)
    allowed = allow_nonfinite(ds) if allow_nonfinite is not None else ()
    # the dataset as a later reuse reads it (its fill values, attributes), without the reading
    return write_and_load(ds, path, keyed, allow_nonfinite=allowed), False


def write_summary(out_dir: Path, name: str, summary: Mapping[str, Any],
                  comparisons: tuple[Comparison, ...]) -> Path:
    """Write ``<name>_summary.json`` (the summary plus the comparison rows) atomically."""
    payload = {**finite_json(dict(summary)), "comparisons": [c.to_dict() for c in comparisons]}
    return write_text_atomic(Path(out_dir) / f"{name}_summary.json", json.dumps(payload, indent=2))


def finite_json(obj: Any) -> Any:
    """``obj`` with non-finite floats replaced by None (JSON has no NaN)."""
    if isinstance(obj, Mapping):
        return {k: finite_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [finite_json(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


# --------------------------------------------------------------------------- inputs


def load_reaching_dataset(source: xr.Dataset | str | os.PathLike[str]) -> xr.Dataset:
    """A reaching study's dataset from a Dataset or the path of its ``reaching.nc``."""
    if isinstance(source, xr.Dataset):
        return source
    if isinstance(source, (str, os.PathLike)):
        return read_result(source, variables=("positions", "velocities", "activations"),
                           needed_by="a study reading the reach",
                           hint="give the reaching.nc written by 'octoarm reaching'")
    raise ValueError(f"reaching_dataset must be an xarray Dataset, a path or None, got "
                     f"{type(source).__name__}")


def check_reaching_dataset(ds: xr.Dataset, variables=("positions", "velocities", "activations"),
                           attributes=("config_toml",)) -> None:
    """Raise ValueError naming what a reaching dataset lacks (variables, attributes, times)."""
    missing = [v for v in variables if v not in ds]
    if missing:
        raise ValueError(f"the reaching dataset lacks the variable(s) {missing}: write it with "
                         "'octoarm reaching'")
    for key in attributes:
        if key not in ds.attrs:
            raise ValueError(f"the reaching dataset lacks the attribute {key!r}")
    if ds.sizes.get("time", 0) < 1:
        raise ValueError("the reaching dataset has no time")


def reaching_config_of(ds: xr.Dataset) -> Config:
    """The configuration a reaching dataset was written from (its ``config_toml``), resolved."""
    stored = read_config(ds)
    config = stored.get("config", stored)
    missing = [s for s in ("arm", "activation") if s not in config]
    if missing:
        raise ValueError(f"the reaching dataset carries no configuration (missing {missing})")
    return parse_config({k: v for k, v in config.items() if k not in ("code_version",)})


# --------------------------------------------------------------------------- the runner


def run_study(
    study: AbstractStudy,
    out_dir: str | os.PathLike[str],
    *,
    config: ConfigLike = None,
    quick: bool = False,
    overrides: Mapping[str, Any] | None = None,
    reaching_dataset: xr.Dataset | str | os.PathLike[str] | None = None,
    recompute: bool = False,
    progress: bool = True,
    figures: bool = True,
    dataset: xr.Dataset | None = None,
) -> StudyOutput:
    """Run (or reuse) ``study`` into ``out_dir``: its netCDF file, summary JSON and figures.

    ``config``, ``quick``, ``overrides``: see :func:`study_config`.
    ``reaching_dataset``: for a study that needs the reaching study's
    dataset, a Dataset or a path; None runs (or reuses) the reaching study
    into ``out_dir`` with the same configuration (its figures not drawn).
    ``recompute``: recompute even if the file is current (the reaching study
    this call runs is reused as usual). ``figures=False`` skips the figures.
    ``dataset``: the study's dataset already computed from exactly this
    configuration (the batched sweep path, :mod:`octoarm.sweeps.engine`),
    written in place of computing it.
    """
    out = check_output_folder(out_dir)  # before a minute is computed
    cfg = study_config(study, config, quick=quick, overrides=overrides)
    inputs = StudyInputs()
    if study.needs_reaching:
        if reaching_dataset is None:
            from octoarm.experiments.registry import get_study

            reaching = run_study(get_study("reaching"), out, config=cfg, progress=progress,
                                 figures=False)
            reaching_dataset = reaching.dataset_path
        inputs = StudyInputs(reaching=load_reaching_dataset(reaching_dataset))
    identity = study.identity(cfg, inputs)
    path = out / study.file_name

    def compute():
        if dataset is not None:
            return dataset
        log.info("%s: computing %s", study.name, path)  # a sign of life, also without progress
        return study.compute(cfg, inputs, progress=progress)

    ds, reused = reuse_or_compute(path, identity, compute,
                                  recompute=recompute, allow_nonfinite=study.nonfinite_variables,
                                  title=f"octoarm {study.name} study: {study.title}")
    extra = study.supplement(cfg, inputs, out, recompute=recompute, progress=progress)
    summary = study.summarise(ds, extra)
    comparisons = study.comparisons(summary)
    write_summary(out, study.name, summary, comparisons)
    figs = {}
    if figures:
        figs = (_drawn_figures(out, study.name, ds, path) if reused and not recompute
                else None) or study.figures(ds, out)
        _record_figures(out, study.name, ds, figs)
    return StudyOutput(study.name, path, figs, summary, comparisons, reused, cfg, ds)


# --------------------------------------------------------------------------- figures reused


def _figures_record(out: Path, name: str) -> Path:
    return out / f".{name}_figures.json"


def _plot_code_version() -> str:
    """A hash of the figure code (``octoarm/plot``): a change redraws the figures."""
    import octoarm

    digest = hashlib.sha256()
    for file in sorted((Path(octoarm.__file__).resolve().parent / "plot").rglob("*.py")):
        digest.update(file.name.encode())
        digest.update(file.read_bytes())
    return digest.hexdigest()[:12]


def _drawn_figures(out: Path, name: str, ds: xr.Dataset, dataset: Path) -> dict[str, Path] | None:
    """The figures already drawn from exactly ``ds`` by this figure code, if every one is there.

    A figure counts when the record written with it names the dataset's data
    checksum and the figure code, and its file is newer than the dataset.
    """
    from octoarm.io.netcdf import CHECKSUM_ATTR

    try:
        record = json.loads(_figures_record(out, name).read_text(encoding="utf-8"))
        if (record.get("dataset_sha256") != ds.attrs.get(CHECKSUM_ATTR)
                or record.get("plot_code") != _plot_code_version()):
            return None
        figs = {key: out / file for key, file in record["figures"].items()}
        since = dataset.stat().st_mtime
        if figs and all(p.is_file() and p.stat().st_mtime >= since for p in figs.values()):
            log.info("%s: figures already drawn from %s, kept", name, dataset.name)
            return figs
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        pass
    return None


def _record_figures(out: Path, name: str, ds: xr.Dataset, figs: Mapping[str, Path]) -> None:
    from octoarm.io.netcdf import CHECKSUM_ATTR

    record = {"dataset_sha256": ds.attrs.get(CHECKSUM_ATTR), "plot_code": _plot_code_version(),
              "figures": {key: Path(p).name for key, p in figs.items()}}
    write_text_atomic(_figures_record(out, name), json.dumps(record, indent=2))


# --------------------------------------------------------------------------- text helpers


def fmt(value, unit: str = "", digits: int = 3) -> str:
    """``value`` to ``digits`` significant digits with its unit; "n/a" for None."""
    if value is None:
        return "n/a"
    return f"{value:.{digits}g}{(' ' + unit) if unit else ''}"


def pct(value) -> str:
    """A signed percentage to two decimals; "n/a" for None."""
    return "n/a" if value is None else f"{value:+.2f} %"
