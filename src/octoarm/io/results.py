"""Reading an octoarm result with a clear error for anything else, and checking an output location.

:func:`read_result` is the one way the command line and the studies read a
result file (``octoarm plot-arm``, ``--reaching-dataset``, reuse of a cached
result): it recognises an octoarm result by its provenance attributes
(``octoarm_version``, ``config_toml``), the variables the caller needs and
the checksum of its data (:data:`~octoarm.io.netcdf.CHECKSUM_ATTR`), and
raises one :class:`~octoarm.io.errors.ResultError` saying what the file is
instead (a folder, a text or TOML file, binary data, a damaged netCDF file,
a netCDF file from elsewhere).

:func:`check_output_folder` and :func:`check_output_file` run before any
computation, so a path error costs no computed minute; they also remove the
temporary files that killed runs left behind (:func:`remove_stale_temporaries`).
"""

from __future__ import annotations

import logging
import os
import shutil
import time
import tomllib
from collections.abc import Iterable
from pathlib import Path

import xarray as xr

from octoarm.io.errors import OutputError, ResultError, output_error
from octoarm.io.netcdf import CHECKSUM_ATTR, TMP_MARK, data_checksum, load_whole

log = logging.getLogger(__name__)

#: Attributes every octoarm result carries (written by :func:`octoarm.io.netcdf.write_dataset`).
RESULT_ATTRIBUTES = ("octoarm_version", "config_toml")

#: Free space (bytes) an output folder must have before a computation starts.
MIN_FREE_BYTES = 20 * 1024 * 1024

#: A temporary file whose name carries no live process id is stale after this many seconds.
STALE_AFTER_S = 600.0

_HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"


def _what_it_is(path: Path) -> str:
    """What a file that is not a readable netCDF4 result holds, in words."""
    with open(path, "rb") as handle:
        head = handle.read(4096)
    if not head:
        return "an empty file"
    if head.startswith(_HDF5_SIGNATURE):
        return "a damaged or truncated netCDF4 (HDF5) file"
    if head.startswith(b"CDF\x01") or head.startswith(b"CDF\x02"):
        return "a netCDF3 file (octoarm writes netCDF4)"
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (UnicodeDecodeError, ValueError):
        return "a binary file that is not netCDF"
    try:
        if tomllib.loads(text):
            return "a TOML file (a configuration?)"
    except tomllib.TOMLDecodeError:
        pass
    return "a text file"


def _read_every_object(path: Path) -> None:
    """Read every attribute and dataset of an HDF5 file with h5py, closing it on any error.

    A damaged file left half-open inside h5netcdf can crash the interpreter
    when the garbage collector closes it; read here first, it raises instead.
    """
    import h5py

    def visit(_name, obj):
        for key in obj.attrs:
            obj.attrs[key]
        if isinstance(obj, h5py.Dataset):
            obj[()]

    with h5py.File(path, "r") as handle:
        for key in handle.attrs:
            handle.attrs[key]
        handle.visititems(visit)


def verify_checksum(ds: xr.Dataset, path: str | os.PathLike[str]) -> None:
    """Raise :class:`ResultError` if ``ds``'s data no longer match the checksum written with it.

    A result written before the checksum existed (no attribute) passes.
    """
    stored = ds.attrs.get(CHECKSUM_ATTR)
    if stored is not None and str(stored) != data_checksum(ds):
        raise ResultError(f"{path}: its data do not match the checksum written with them (the "
                          "file is corrupted); delete it or recompute it")


def read_result(path: str | os.PathLike[str], *, variables: Iterable[str] = (),
                needed_by: str = "octoarm", hint: str = "") -> xr.Dataset:
    """Load an octoarm result fully into memory, or say exactly what is wrong with the file.

    Args:
        path: a result file written by :func:`octoarm.io.netcdf.write_dataset`.
        variables: the variables the caller needs.
        needed_by: who needs them, for the message (e.g. ``"plot-arm"``).
        hint: what to do instead, appended to the message (e.g. which command writes the file).

    Returns:
        The in-memory dataset (the file is closed).

    Raises:
        FileNotFoundError: ``path`` does not exist.
        ResultError: ``path`` is a folder, not a netCDF4 file (text, TOML,
            binary), a damaged one, a netCDF file without octoarm's
            provenance, lacks one of ``variables``, or its data do not
            match their checksum.
    """
    path = Path(path)
    tail = f"; {hint}" if hint else ""
    if not path.exists():
        raise FileNotFoundError(f"{path} does not exist{tail}")
    if path.is_dir():
        raise ResultError(f"{path} is a folder, not a result file (.nc){tail}")
    try:
        _read_every_object(path)  # h5py first: a damaged file is never handed to a reader
        ds = load_whole(path)
    except Exception as error:  # h5py raises OSError, KeyError, ValueError, RuntimeError...
        if isinstance(error, PermissionError):
            raise PermissionError(f"{path}: permission denied; make it readable") from None
        what = _what_it_is(path)
        detail = (f" (HDF5 says: {' '.join(str(error).split())[:160]})"
                  if what.startswith("a damaged") else "")
        raise ResultError(f"{path} is {what}, not an octoarm result{detail}{tail}") from None
    missing_attrs = [a for a in RESULT_ATTRIBUTES if a not in ds.attrs]
    if missing_attrs:
        raise ResultError(f"{path} is a netCDF file but not an octoarm result (no "
                          f"{' or '.join(missing_attrs)} attribute){tail}")
    missing = [v for v in variables if v not in ds.variables]
    if missing:
        raise ResultError(f"{path} is an octoarm result without the variable(s) "
                          f"{', '.join(missing)} that {needed_by} needs{tail}")
    verify_checksum(ds, path)
    return ds


# --------------------------------------------------------------------------- outputs


def _pid_of(name: str) -> int | None:
    """The writer's process id in a temporary file name ``.NAME.PID.XXXX.tmp.SUFFIX``, or None."""
    parts = name.split(".")
    marks = [i for i, part in enumerate(parts) if part == TMP_MARK.strip(".")]
    if not marks or marks[-1] < 2 or not parts[marks[-1] - 2].isdigit():
        return None
    return int(parts[marks[-1] - 2])


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:
        return True  # it exists, owned by someone else
    return True


def remove_stale_temporaries(folder: str | os.PathLike[str]) -> list[Path]:
    """Remove the temporary files of atomic writes that a killed run left in ``folder``.

    A temporary file (``.*.tmp*``, :func:`octoarm.io.netcdf.atomic_path`)
    is stale when the process named in it is gone, or (a name without one)
    when it is older than :data:`STALE_AFTER_S`; a live writer's is kept, so
    two runs into one folder do not remove each other's. Returns the removed paths.
    """
    folder = Path(folder)
    removed = []
    now = time.time()
    try:
        candidates = [p for p in folder.iterdir() if p.name.startswith(".") and TMP_MARK in p.name]
    except OSError:
        return removed
    for path in candidates:
        try:
            if not path.is_file():
                continue
            pid = _pid_of(path.name)
            stale = (not _alive(pid)) if pid is not None and pid != os.getpid() else (
                pid is None and now - path.stat().st_mtime > STALE_AFTER_S)
            if stale:
                path.unlink()
                removed.append(path)
        except OSError:
            continue
    if removed:
        log.info("removed %d temporary file(s) left in %s by an interrupted run", len(removed),
                 folder)
    return removed


def check_output_folder(folder: str | os.PathLike[str], *,
                        min_free_bytes: int = MIN_FREE_BYTES) -> Path:
    """Make sure results can be written into ``folder`` before anything is computed.

    Creates the folder (and its parents), writes and removes a probe file,
    checks that ``min_free_bytes`` are free, and removes stale temporary
    files (:func:`remove_stale_temporaries`).

    Raises:
        OutputError: naming ``folder``: a file where a folder is needed, no
            permission, a read-only file system, or too little free space.
    """
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise OutputError(f"cannot write into {folder}: it is a file, and a folder is needed "
                          "here; give another output folder")
    for parent in folder.parents:
        if parent.exists() and not parent.is_dir():
            raise OutputError(f"cannot write into {folder}: {parent} is a file, not a folder; "
                              "give another output folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / f".octoarm-write-check.{os.getpid()}.probe{TMP_MARK}"
        probe.write_bytes(b"0")
        probe.unlink()
    except OSError as error:
        raise output_error(folder, error) from None
    free = shutil.disk_usage(folder).free
    if free < min_free_bytes:
        raise OutputError(f"cannot write into {folder}: only {free / 2**20:.1f} MiB free, and "
                          f"octoarm needs at least {min_free_bytes / 2**20:.0f} MiB; free some "
                          "space or choose another location")
    remove_stale_temporaries(folder)
    return folder


def check_output_file(path: str | os.PathLike[str], *,
                      min_free_bytes: int = MIN_FREE_BYTES) -> Path:
    """:func:`check_output_folder` for a result file's folder, and ``path`` not a folder itself.

    Raises:
        OutputError: naming ``path``.
    """
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"cannot write {path}: it is a folder, and a file is needed here "
                          "(e.g. OUT.nc)")
    try:
        check_output_folder(path.parent, min_free_bytes=min_free_bytes)
    except OutputError as error:
        raise OutputError(f"cannot write {path}: {str(error).split(': ', 1)[-1]}") from None
    return path


__all__ = [
    "MIN_FREE_BYTES",
    "RESULT_ATTRIBUTES",
    "check_output_file",
    "check_output_folder",
    "read_result",
    "remove_stale_temporaries",
    "verify_checksum",
]
