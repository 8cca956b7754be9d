"""What every study returns, and how a study reuses a result already on disk.

Each study (reaching, bending, theory, robustness, probe-interval) has a
runner ``run_<name>_study(out_dir, *, quick=False, force=False,
progress=True, ...) -> StudyOutput`` that computes (or reuses) its netCDF
file, draws its figures and writes its summary JSON into ``out_dir``. The
command line (``octoarm <name>``) and ``octoarm reproduce`` both call the
runners, so a study run either way gives the same files.

:class:`Comparison` is one row of the paper-against-octoarm table of the
report: what the paper reports, what octoarm measures, and the explanation
where they differ.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import xarray as xr

from octoarm.io.atomic import write_text_atomic
from octoarm.io.netcdf import read_config, read_dataset, write_dataset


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
    """

    figure: str
    quantity: str
    paper: str
    octoarm: str
    value: float | None = None
    agrees: bool | None = None
    explanation: str = ""

    def __post_init__(self):
        if self.value is not None and not math.isfinite(float(self.value)):
            raise ValueError(f"Comparison {self.quantity!r}: value must be finite, got {self.value}")

    def to_dict(self) -> dict[str, Any]:
        """The row as a JSON-able dict."""
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class StudyOutput:
    """The files and findings of one study run.

    ``dataset_path``: the study's netCDF file. ``figures``: figure key (e.g.
    "fig5") -> PNG path. ``summary``: the JSON-able summary (also written as
    ``<name>_summary.json``). ``comparisons``: rows for the report's table.
    ``reused``: True when the netCDF file was already current and was read
    back instead of recomputed.
    """

    name: str
    dataset_path: Path
    figures: Mapping[str, Path]
    summary: Mapping[str, Any]
    comparisons: tuple[Comparison, ...]
    reused: bool = False


def code_version() -> str:
    """octoarm's version plus a hash of its Python sources: any change of the code changes it.

    Stored with every study result, so a result is reused only by the code
    that computed it.
    """
    import hashlib

    import octoarm

    root = Path(octoarm.__file__).resolve().parent
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        digest.update(str(path.relative_to(root)).encode())
        digest.update(path.read_bytes())
    return f"{octoarm.__version__}+{digest.hexdigest()[:12]}"


def holds_config(path: Path, config: Mapping[str, Any]) -> bool:
    """Whether ``path`` is a readable result written from exactly ``config``."""
    path = Path(path)
    if not path.is_file():
        return False
    try:
        with xr.open_dataset(path, engine="h5netcdf") as ds:
            return read_config(ds) == dict(config)
    except (OSError, ValueError):
        return False


def reuse_or_compute(
    path: Path,
    config: Mapping[str, Any],
    compute: Callable[[], xr.Dataset],
    *,
    force: bool = False,
) -> tuple[xr.Dataset, bool]:
    """The dataset at ``path`` if it was written from ``config``, else ``compute()`` written there.

    Returns ``(dataset, reused)``. ``config`` must be JSON-able and include
    everything the result depends on (the model configuration and the study
    settings, and ``quick``); :func:`code_version` is added to it, so a
    change of the code recomputes. The write is atomic, so an interrupted
    run leaves either the old file or none, never a half-written one.
    """
    path = Path(path)
    if not force and is_current(path, config):
        return read_dataset(path), True
    ds = compute()
    write_dataset(ds, path, {**dict(config), "code_version": code_version()})
    return read_dataset(path), False


def is_current(path: Path, config: Mapping[str, Any]) -> bool:
    """Whether :func:`reuse_or_compute` would reuse ``path`` for ``config`` (same code version too)."""
    return holds_config(path, {**dict(config), "code_version": code_version()})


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
