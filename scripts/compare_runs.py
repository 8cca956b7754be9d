"""Compare two ``octoarm reproduce`` output folders: every report row and every dataset variable.

    python scripts/compare_runs.py OLD_DIR NEW_DIR [--rtol 1e-6]

Prints, per study, each paper-comparison row whose value or text differs (old -> new,
relative change) and, per netCDF file, the largest relative difference of every floating
variable present in both (variables only in one are listed). Exits 0; it reports, it does
not judge: say in a closing note which rows moved and why.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
import xarray as xr


def _rows(folder: Path) -> dict[tuple[str, str], dict]:
    summary = json.loads((folder / "reproduce_summary.json").read_text())
    return {(study, row["quantity"]): row
            for study, s in summary["studies"].items() for row in s["comparisons"]}


def _relative(a, b) -> float:
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    both = np.isfinite(a) & np.isfinite(b)
    if not both.any():
        return 0.0 if np.array_equal(np.isnan(a), np.isnan(b)) else math.inf
    scale = np.maximum(np.abs(a[both]).max(), 1e-300)
    diff = float(np.abs(a[both] - b[both]).max() / scale)
    if not np.array_equal(np.isfinite(a), np.isfinite(b)):
        return math.inf
    return diff


def compare(old: Path, new: Path, rtol: float) -> None:
    old_rows, new_rows = _rows(old), _rows(new)
    print(f"rows: {len(old_rows)} old, {len(new_rows)} new")
    for key in sorted(set(old_rows) | set(new_rows)):
        a, b = old_rows.get(key), new_rows.get(key)
        if a is None or b is None:
            print(f"  {key[0]}: {key[1]!r} only in {'new' if a is None else 'old'}")
            continue
        va, vb = a.get("value"), b.get("value")
        moved = (va is None) != (vb is None) or (
            va is not None and abs(vb - va) > rtol * max(abs(va), 1e-300))
        if moved or a["octoarm"] != b["octoarm"] or a.get("agrees") != b.get("agrees"):
            rel = "" if va in (None, 0) or vb is None else f" ({(vb - va) / abs(va):+.2e})"
            print(f"  {key[0]}: {key[1]}: {a['octoarm']} -> {b['octoarm']}{rel}; agrees "
                  f"{a.get('agrees')} -> {b.get('agrees')}")
    for path in sorted(old.glob("**/*.nc")):
        other = new / path.relative_to(old)
        if not other.is_file():
            print(f"{path.relative_to(old)}: not in {new}")
            continue
        with xr.open_dataset(path, engine="h5netcdf") as a, \
                xr.open_dataset(other, engine="h5netcdf") as b:
            worst = []
            for var in sorted(set(a.data_vars) & set(b.data_vars)):
                if np.issubdtype(a[var].dtype, np.floating) and a[var].shape == b[var].shape:
                    worst.append((_relative(a[var].values, b[var].values), var))
                elif a[var].shape != b[var].shape:
                    worst.append((math.inf, f"{var} (shape {a[var].shape} -> {b[var].shape})"))
            only = sorted(set(a.data_vars) ^ set(b.data_vars))
        worst.sort(reverse=True)
        top = ", ".join(f"{v} {d:.1e}" for d, v in worst[:4])
        print(f"{path.relative_to(old)}: largest relative differences: {top}"
              + (f"; only in one: {only}" if only else ""))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("old", type=Path)
    parser.add_argument("new", type=Path)
    parser.add_argument("--rtol", type=float, default=1e-6, help="rows that moved more than this")
    args = parser.parse_args()
    compare(args.old, args.new, args.rtol)


if __name__ == "__main__":
    main()
