"""One dataset out of a sweep's points, and a summary figure per swept axis.

:func:`combine` reads every point's result (``DIR/points/<key>/``) and stacks
the sweep's quantities (all numeric variables when none are named): one
dimension per swept axis for a product grid (a zipped group is one
dimension, named by its first key, its other keys coordinates along it), or
one ``point`` dimension with every swept key's value as a coordinate for a
point list. Beside them: ``failed`` and ``error`` (a failed point's values
are NaN) and ``config_toml``, every point's resolved configuration as
stored with its result. :func:`write_combined` writes it atomically to
``DIR/sweep.nc`` (and ``DIR/sweep.zarr``).
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import xarray as xr

from octoarm.sweeps.spec import FAILED, OUTCOME_FILE, Point, Sweep, point_folder

POINT = "point"

#: Units of a dotted key read from its name's suffix (the configuration's convention).
_KEY_UNITS = (("_m_s", "m/s"), ("_deg", "deg"), ("_s", "s"), ("_m", "m"), ("_n", "N"))


def key_units(key: str) -> str:
    """The unit of a configuration key from its suffix (``travel_time_s`` -> ``s``), or ``""``."""
    for suffix, unit in _KEY_UNITS:
        if key.endswith(suffix):
            return unit
    return ""


def config_value(config: Mapping[str, Any], key: str) -> Any:
    """The value at a dotted key of a configuration mapping (None when absent)."""
    node: Any = config
    for part in key.split("."):
        if not isinstance(node, Mapping) or part not in node:
            return None
        node = node[part]
    return node


def _kept_names(ds: xr.Dataset, quantities: tuple[str, ...] | list[str]) -> list[str]:
    """The variables a sweep keeps of a point's result: ``quantities``, or every numeric one."""
    return list(quantities) or [str(n) for n, v in ds.data_vars.items() if v.dtype.kind in "biuf"]


def point_data(ds: xr.Dataset, quantities: tuple[str, ...] | list[str]) -> xr.Dataset:
    """What a sweep keeps of a point's result ``ds``: its kept variables and ``config_toml``.

    Where ``ds`` lacks one of ``quantities``, ``ds`` whole (its attributes
    but ``config_toml`` dropped), so that :func:`combine` names what it has.
    """
    names = _kept_names(ds, quantities)
    kept = ds if any(q not in ds.data_vars for q in names) else ds[names]
    kept = kept.copy()
    kept.attrs = {"config_toml": ds.attrs.get("config_toml", "")}
    return kept


def _point_dataset(sweep: Sweep, point: Point, out: Path,
                   given: Mapping[int, xr.Dataset]) -> tuple[xr.Dataset | None, str]:
    """A point's kept variables (None if it failed) and its error message."""
    from octoarm.io.results import read_result

    if point.index in given:
        ds = given[point.index]
    else:
        folder = point_folder(out, point)
        try:
            record = json.loads((folder / OUTCOME_FILE).read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None, "not run"
        if record.get("status") == FAILED:
            return None, record.get("error") or "failed"
        ds = read_result(folder / record["result"])  # checked, then read by netCDF-C
    names = _kept_names(ds, sweep.quantities)
    missing = [q for q in names if q not in ds.data_vars]
    if missing:
        raise ValueError(f"summary.quantities names {missing}, which the {sweep.run} result "
                         f"lacks; its variables: {sorted(str(v) for v in ds.data_vars)}")
    return point_data(ds, names), ""


def combine(sweep: Sweep, out: str | os.PathLike[str],
            results: Mapping[int, xr.Dataset] | None = None) -> xr.Dataset:
    """The combined dataset of the sweep's points in ``out`` (see the module docstring).

    ``results``: point index -> that point's result as its file reads
    (:func:`point_data` of it will do), for the points just computed; every
    other point is read from ``out`` (its ``outcome.json`` and result file).
    """
    out = Path(out)
    given = {} if results is None else results
    read = [_point_dataset(sweep, p, out, given) for p in sweep.points]
    template = next((ds for ds, _ in read if ds is not None), None)
    parts = []
    for (ds, _), point in zip(read, sweep.points):
        if ds is None:
            ds = (xr.Dataset() if template is None else
                  template.astype(float, keep_attrs=True).where(False))
            ds.attrs = {"config_toml": ""}
        parts.append(ds.assign(config_toml=ds.attrs["config_toml"]))
    combined = xr.concat(parts, dim=POINT, join="outer", coords="different", compat="equals",
                         data_vars="all", combine_attrs="override")
    combined["failed"] = (POINT, np.array([ds is None for ds, _ in read]))
    combined["error"] = (POINT, np.array([why for _, why in read], dtype=object))
    if "config_toml" not in combined:
        combined["config_toml"] = (POINT, np.array([""] * len(parts), dtype=object))
    for key in sweep.swept_keys:
        values = [config_value(p.config.to_dict(), key) for p in sweep.points]
        combined = combined.assign_coords({key: (POINT, _array(values))})
    combined.attrs = {"run": sweep.run, "sweep_toml": _toml(sweep.source),
                      "n_failed": int(combined["failed"].sum())}
    if not sweep.is_product:
        return combined
    names = [d.name for d in sweep.dimensions]
    index = pd.MultiIndex.from_product([range(len(d)) for d in sweep.dimensions],
                                       names=[f"_{n}_index" for n in names])
    swept = list(sweep.swept_keys)
    grid = (combined.drop_vars(swept)
            .assign_coords(xr.Coordinates.from_pandas_multiindex(index, POINT))
            .unstack(POINT)
            .rename({f"_{n}_index": n for n in names}))
    for d in sweep.dimensions:
        for k, key in enumerate(d.keys):
            grid = grid.assign_coords({key: (d.name, _array([v[k] for v in d.values]))})
    return grid.transpose(*names, ...)


def _array(values: list[Any]) -> np.ndarray:
    if all(isinstance(v, str) for v in values):
        return np.array(values, dtype=object)
    return np.asarray(values)


def _toml(data: Mapping[str, Any]) -> str:
    from octoarm.io.netcdf import config_to_toml

    return config_to_toml(data)


def write_combined(ds: xr.Dataset, out: str | os.PathLike[str], *, zarr: bool = False) -> Path:
    """Write ``ds`` to ``out/sweep.nc`` atomically (and, ``zarr``, to ``out/sweep.zarr``)."""
    from octoarm.io.netcdf import atomic_path

    out = Path(out)
    path = out / "sweep.nc"
    # strings as variable-length text (not fixed-width), which both formats specify
    ds = ds.copy()
    for name, variable in list(ds.variables.items()):
        if variable.dtype.kind == "U" and name not in ds.indexes:
            ds[name] = variable.astype(object)
    with atomic_path(path) as tmp:
        ds.to_netcdf(tmp, engine="h5netcdf")
    if zarr:
        target = out / "sweep.zarr"
        tmp_dir = out / ".sweep.zarr.tmp"
        shutil.rmtree(tmp_dir, ignore_errors=True)
        ds.to_zarr(tmp_dir, mode="w", consolidated=False)
        old = out / ".sweep.zarr.old"
        shutil.rmtree(old, ignore_errors=True)
        if target.exists():
            target.rename(old)
        tmp_dir.rename(target)
        shutil.rmtree(old, ignore_errors=True)
    return path


def _reduced(da: xr.DataArray, sweep_dims: set[str], how: str) -> xr.DataArray:
    own = [d for d in da.dims if d not in sweep_dims]
    return getattr(da, how)(dim=own) if own else da


def _label(name: str, da: xr.DataArray, how: str, sweep_dims: set[str]) -> str:
    own = [d for d in da.dims if d not in sweep_dims]
    units = da.attrs.get("units", "")
    over = f"{how} over {', '.join(map(str, own))} of " if own else ""
    return f"{over}{name}" + (f" ({units})" if units else "")


def summary_figures(sweep: Sweep, ds: xr.Dataset, out: str | os.PathLike[str]) -> list[Path]:
    """One PNG per swept axis: each quantity (reduced over its own dimensions) against the axis.

    For a product grid, one line per value of the other axes (their mean
    when there are more than 8 combinations); for a point list, one marker
    per point. Written to ``out/figures/sweep_<axis>.png``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(sweep.quantities) or [n for n, v in ds.data_vars.items()
                                       if v.dtype.kind in "biuf" and n != "failed"][:4]
    if not names:
        return []
    folder = Path(out) / "figures"
    folder.mkdir(parents=True, exist_ok=True)
    sweep_dims = {d.name for d in sweep.dimensions} if sweep.is_product else {POINT}
    axes_keys = [d.name for d in sweep.dimensions] if sweep.is_product else list(sweep.swept_keys)
    written = []
    for key in axes_keys:
        fig, axs = plt.subplots(len(names), 1, figsize=(6, 3 * len(names)), squeeze=False)
        for ax, name in zip(axs[:, 0], names):
            da = _reduced(ds[name], sweep_dims, sweep.reduce)
            if sweep.is_product:
                others = [d for d in da.dims if d != key]
                if others and int(np.prod([da.sizes[d] for d in others])) <= 8:
                    stacked = da.stack(_other=others)
                    for j in range(stacked.sizes["_other"]):
                        line = stacked.isel(_other=j)
                        label = ", ".join(f"{d} = {line[d].item():g}" if np.ndim(line[d]) == 0
                                          and isinstance(line[d].item(), float)
                                          else f"{d} = {line[d].item()}" for d in others)
                        ax.plot(ds[key].values, line.values, "o-", label=label)
                    ax.legend(fontsize=7)
                else:
                    ax.plot(ds[key].values, (da.mean(others) if others else da).values, "o-")
            else:
                ax.plot(ds[key].values, da.values, "o")
            ax.set_ylabel(_label(name, ds[name], sweep.reduce, sweep_dims), fontsize=8)
            units = key_units(key)
            ax.set_xlabel(key + (f" ({units})" if units else ""))
        fig.tight_layout()
        path = folder / f"sweep_{key.replace('.', '_')}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written


__all__ = ["POINT", "combine", "config_value", "key_units", "point_data", "summary_figures",
           "write_combined"]
