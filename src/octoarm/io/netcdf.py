"""Atomic netCDF result files with the configuration and provenance as metadata.

Every result of octoarm is an :class:`xarray.Dataset` written as one netCDF4
file, encoded by the netCDF-C library (xarray's ``engine="netcdf4"``; h5netcdf where that
fails). :func:`read_dataset` reads with ``engine="h5netcdf"``;
:func:`octoarm.io.results.read_result` checks every HDF5 object with h5py, then loads with
netCDF-C (:func:`load_whole`). Either engine reads the files.

Writing is atomic (DESIGN.md, "Results on
disk"; STYLE.md, "Packaging and tooling"): the file is written to a
temporary file in the destination directory, flushed to disk with
``fsync`` and moved into place with :func:`os.replace`, so a reader sees
either the previous file or the complete new one, never a partial file.

Before writing, every floating-point variable is checked to be finite:
results must never contain NaN or inf (STYLE.md, test rule 11), except
missing values a variable declares (a NaN ``_FillValue``) and variables
listed in ``allow_nonfinite``.

Every file follows the CF-1.11 conventions (:mod:`octoarm.io.cf`): the
variables get their ``long_name`` from :func:`octoarm.io.cf.annotate`, and
the global attributes ``Conventions``, ``title``, ``institution``,
``source``, ``references`` and ``history`` are set here.

Metadata written as global attributes:

* ``config_toml``: the run configuration as a TOML document (read back with
  :func:`read_config`);
* ``config_json``: the same configuration as JSON, for tools without TOML;
* the keys of :func:`provenance`: ``octoarm_version``,
  ``octoarm_git_revision``, ``octoarm_created_utc``, ``version_python``,
  ``version_jax``, ``version_numpy``, ``version_scipy``, ``version_xarray``,
  ``version_h5netcdf``, ``version_netcdf4``.

Users open results with ``xarray.open_dataset(path)`` or :func:`read_dataset`.
"""

from __future__ import annotations

import contextlib
import datetime
import functools
import hashlib
import importlib.metadata
import io
import json
import os
import platform
import re
import subprocess
import tempfile
import threading
import tomllib
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any

import h5netcdf
import numpy as np
import tomli_w
import xarray as xr

import octoarm
from octoarm.io import cf
from octoarm.io.errors import OutputError, output_error

#: Seconds to wait for ``git rev-parse HEAD`` before giving up on the revision.
GIT_TIMEOUT_S = 5.0

#: Permission bits of files written by :func:`atomic_path` (rw-r--r--); the
#: temporary file is created 0600 by :func:`tempfile.mkstemp`.
RESULT_FILE_MODE = 0o644

#: Text stored in place of ``None`` in netCDF attributes and TOML (neither has a null).
NONE_TEXT = "none"

#: Value of a provenance entry that could not be determined.
UNKNOWN = "unknown"

#: Marks the temporary files of :func:`atomic_path` (``.NAME.PID.XXXX.tmp.SUFFIX``).
TMP_MARK = ".tmp"

#: The xarray engine that encodes a plain result (:func:`_encode`): the netCDF-C library. Either
#: engine reads either's files.
WRITER = "netcdf4"

#: The xarray engine that loads a checked result (:func:`load_whole`).
READER = "netcdf4"

#: Held while this process's threads encode with netCDF-C (:func:`_encoded_bytes`).
_NETCDF_C = threading.Lock()

#: Global attribute holding :func:`data_checksum` of the data variables, written by
#: :func:`prepare_dataset` and checked when a result is read back.
CHECKSUM_ATTR = "octoarm_data_sha256"

#: The temporary files of :func:`atomic_path` being written now in this process (removed by the
#: command line's interruption watchdog when it has to end the process at once).
LIVE_TEMPORARIES: set[Path] = set()

_GIT_SHA = re.compile(r"^[0-9a-f]{40}([0-9a-f]{24})?$")


# --------------------------------------------------------------------------- provenance


def _git_revision() -> str:
    """Git commit of the tree holding the octoarm sources, or ``"unknown"``; never raises."""
    package_dir = Path(octoarm.__file__).resolve().parent
    try:
        done = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=package_dir,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            timeout=GIT_TIMEOUT_S,
            check=False,
            text=True,
        )
    except (OSError, subprocess.SubprocessError, ValueError):
        return UNKNOWN
    revision = (done.stdout or "").strip()
    if done.returncode != 0 or not _GIT_SHA.match(revision):
        return UNKNOWN
    return revision


@functools.cache  # the package this process imported (each lookup reads the metadata: ~1 ms)
def _distribution_version(name: str) -> str:
    """Installed version of distribution ``name``, or ``"unknown"``; never raises."""
    try:
        return importlib.metadata.version(name)
    except Exception:  # noqa: BLE001 - provenance must never fail a run
        return UNKNOWN


def provenance() -> dict[str, str]:
    """Where a result came from: package and library versions, git revision, time.

    Returns:
        ``dict[str, str]`` with keys ``octoarm_version`` (``octoarm.__version__``),
        ``octoarm_git_revision`` (``git rev-parse HEAD`` run in the package
        directory, or ``"unknown"`` when git, the repository or the commit is
        missing or git takes longer than :data:`GIT_TIMEOUT_S` seconds),
        ``octoarm_created_utc`` (ISO 8601 UTC timestamp, seconds resolution,
        e.g. ``"2025-01-31T12:00:00+00:00"``), and ``version_python``,
        ``version_jax``, ``version_numpy``, ``version_scipy``,
        ``version_xarray``, ``version_h5netcdf``, ``version_netcdf4``.  Never raises; an entry
        that cannot be determined is ``"unknown"``.
    """
    return {
        "octoarm_version": str(getattr(octoarm, "__version__", UNKNOWN)),
        "octoarm_git_revision": _git_revision(),
        "octoarm_created_utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "version_python": platform.python_version(),
        "version_jax": _distribution_version("jax"),
        "version_numpy": _distribution_version("numpy"),
        "version_scipy": _distribution_version("scipy"),
        "version_xarray": _distribution_version("xarray"),
        "version_h5netcdf": _distribution_version("h5netcdf"),
        "version_netcdf4": _distribution_version("netCDF4"),
    }


# --------------------------------------------------------------------------- atomic files


def _fsync_path(path: Path) -> None:
    """Flush a file's (or a directory's) contents to disk."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Context manager giving a temporary path that replaces ``path`` on success.

    The caller writes the whole file to the yielded temporary path (created
    empty in the same directory as ``path``, with the same suffix so that
    writers choosing a format by extension, such as Pillow, still work).
    When the ``with`` block ends normally the temporary file is fsynced,
    given mode :data:`RESULT_FILE_MODE` and moved onto ``path`` with
    :func:`os.replace` (atomic on POSIX and Windows); the directory is then
    fsynced where the platform allows.  When the block raises (any
    exception, ``KeyboardInterrupt`` included) the temporary file is
    removed, ``path`` is left as it was (absent, or the previous file) and
    the exception propagates.  Parent directories are created.

    Args:
        path: final file path.

    Yields:
        The temporary :class:`~pathlib.Path` to write to.
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        # The writer's process id in the name tells a later run which ones are stale.
        fd, tmp_name = tempfile.mkstemp(
            dir=path.parent, prefix=f".{path.name}.{os.getpid()}.", suffix=f"{TMP_MARK}{path.suffix}"
        )
    except OSError as error:
        raise output_error(path, error) from error
    os.close(fd)
    tmp = Path(tmp_name)
    LIVE_TEMPORARIES.add(tmp)
    try:
        yield tmp
        _fsync_path(tmp)
        os.chmod(tmp, RESULT_FILE_MODE)
        os.replace(tmp, path)
        LIVE_TEMPORARIES.discard(tmp)
    except BaseException as error:
        LIVE_TEMPORARIES.discard(tmp)
        with contextlib.suppress(OSError):
            tmp.unlink()
        if isinstance(error, OSError) and not isinstance(error, OutputError):
            raise output_error(path, error) from error  # names path, not the temporary file
        raise
    # Persist the rename itself; directories cannot be opened on every platform.
    with contextlib.suppress(OSError):
        _fsync_path(path.parent)


# --------------------------------------------------------------------------- attributes


def _plain(value: Any, *, none: Any) -> Any:
    """Config value as plain Python (dict, list, str, int, float, bool, ``none``).

    NumPy scalars and arrays become Python numbers and lists, tuples become
    lists, paths become strings, and ``None`` becomes ``none``.
    """
    if value is None:
        return none
    if isinstance(value, Mapping):
        return {str(key): _plain(item, none=none) for key, item in value.items()}
    if isinstance(value, np.ndarray):
        return _plain(value.tolist(), none=none)
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, list | tuple):
        return [_plain(item, none=none) for item in value]
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    return value


def _json_default(value: Any) -> str:
    """JSON fallback for values JSON lacks (dates and times, as in TOML): their text."""
    return str(value)


def netcdf_attr(value: Any) -> str | int | float | np.ndarray:
    """One attribute value made netCDF-legal.

    Args:
        value: any attribute value.

    Returns:
        ``str``, ``int``, ``float`` or a 1-D numeric :class:`numpy.ndarray`:
        booleans become ``0``/``1`` (also inside sequences), ``None`` becomes
        ``"none"``, paths become strings, NumPy scalars Python numbers,
        non-empty 1-D numeric sequences a 1-D array; mappings, nested or
        non-numeric or empty sequences become a JSON string; anything else
        its ``str``.
    """
    if value is None:
        return NONE_TEXT
    if isinstance(value, bool | np.bool_):
        return int(value)
    if isinstance(value, np.generic):
        return value.item() if not isinstance(value, np.str_ | np.bytes_) else str(value)
    if isinstance(value, str | int | float):
        return value
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    if isinstance(value, Mapping):
        return json.dumps(_plain(value, none=None), default=_json_default)
    if isinstance(value, list | tuple | np.ndarray):
        array = np.asarray(value)
        if array.dtype == np.bool_:
            array = array.astype(np.int8)
        if array.ndim == 1 and array.size > 0 and array.dtype.kind in "iuf":
            return array
        return json.dumps(_plain(value, none=None), default=_json_default)
    return str(value)


def _netcdf_attrs(attrs: Mapping[Any, Any]) -> dict[str, Any]:
    return {str(key): netcdf_attr(value) for key, value in attrs.items()}


def config_to_toml(config: Mapping[str, Any]) -> str:
    """A configuration mapping as a TOML document.

    Args:
        config: nested mapping of str keys to tables, lists, str, int, float,
            bool or dates; NumPy values and tuples are converted to plain
            Python, ``None`` to ``"none"`` (TOML has no null).

    Returns:
        The TOML text; ``tomllib.loads`` of it equals the converted mapping.
    """
    return tomli_w.dumps(_plain(config, none=NONE_TEXT))


def config_to_json(config: Mapping[str, Any]) -> str:
    """A configuration mapping as JSON text (``None`` kept as ``null``)."""
    return json.dumps(_plain(config, none=None), default=_json_default, sort_keys=False)


# --------------------------------------------------------------------------- checks


def _nonfinite_count(values: np.ndarray) -> int:
    return int(values.size - np.count_nonzero(np.isfinite(values)))


def declared_fill(variable: xr.Variable) -> Any:
    """The missing value a variable declares (``_FillValue`` in its attributes or encoding), or None."""
    for source in (variable.attrs, variable.encoding):
        if "_FillValue" in source and source["_FillValue"] is not None:
            return source["_FillValue"]
    return None


def _declares_nan(variable: xr.Variable) -> bool:
    """Whether NaN stands for a declared missing value: a NaN ``_FillValue``, or any fill value of
    a variable read back from the file (xarray decodes an integer fill to NaN and keeps the fill
    in the encoding, where writing it again restores it)."""
    return declared_fill(variable) is not None


def check_finite(ds: xr.Dataset, allow_nonfinite: Iterable[str] = ()) -> None:
    """Raise if any floating (or complex) variable of ``ds`` holds NaN or inf.

    A variable that declares a missing value (``_FillValue``, in its
    attributes or its encoding) may hold NaN, but not inf.

    Args:
        ds: the dataset; data variables and coordinates are checked.
        allow_nonfinite: names of variables allowed to hold NaN/inf.  Each
            must be a variable of ``ds``.

    Raises:
        ValueError: naming the first variable holding non-finite values (with
            the count and the variable's shape), or a name in
            ``allow_nonfinite`` that is not a variable of ``ds``.
    """
    allowed = set(allow_nonfinite)
    unknown = sorted(str(name) for name in allowed - set(ds.variables))
    if unknown:
        raise ValueError(
            f"allow_nonfinite names {unknown}, which are not variables of the dataset "
            f"(variables: {sorted(str(name) for name in ds.variables)})"
        )
    for name, variable in ds.variables.items():
        if name in allowed or variable.dtype.kind not in "fc":
            continue
        values = np.asarray(variable.values)
        if _declares_nan(variable):
            values = values[~np.isnan(values)]
        count = _nonfinite_count(values)
        if count:
            raise ValueError(
                f"variable {name!r} (dims {variable.dims}, shape {variable.shape}) holds "
                f"{count} non-finite (NaN or inf) value(s); results must be finite "
                "(list it in allow_nonfinite if this is intended)"
            )


def data_checksum(ds: xr.Dataset) -> str:
    """SHA-256 (hex) of every data variable's name, dimensions and values, in name order.

    Written as the attribute :data:`CHECKSUM_ATTR` and compared when a result
    is reused, so a damaged data chunk is found even where HDF5 reads it.
    """
    digest = hashlib.sha256()
    for name in sorted(str(n) for n in ds.data_vars):
        variable = ds[name].variable
        values = np.asarray(variable.values)
        digest.update(f"{name}|{','.join(map(str, variable.dims))}|{values.shape}|".encode())
        if values.dtype.kind in "biufc":
            digest.update(np.ascontiguousarray(values, dtype=values.dtype.newbyteorder("<")
                                               if values.dtype.kind != "b" else np.uint8))
        else:
            digest.update(repr(values.tolist()).encode())
    return digest.hexdigest()


# --------------------------------------------------------------------------- write / read


def prepare_dataset(ds: xr.Dataset, config: Mapping[str, Any] | None = None) -> xr.Dataset:
    """A shallow copy of ``ds`` with netCDF-legal attributes, config and provenance.

    Args:
        ds: the dataset (not modified).
        config: the run configuration, or ``None``.  With ``None`` any
            ``config_toml``/``config_json`` already on ``ds`` (a result read
            back and written again) are kept, and otherwise set to an empty
            configuration.

    Returns:
        The copy, with every variable's and the global attributes converted by
        :func:`netcdf_attr`, the CF attributes of :func:`octoarm.io.cf.annotate`
        and :func:`octoarm.io.cf.global_attributes`, ``config_toml``,
        ``config_json`` and the :func:`provenance` entries set.  A
        ``_FillValue`` attribute moves to the variable's encoding (xarray
        writes it from there).
    """
    out = cf.annotate(ds)
    for variable in out.variables.values():
        attrs = dict(variable.attrs)
        if "_FillValue" in attrs:  # xarray's encoder takes the fill value from the encoding
            variable.encoding = {**variable.encoding, "_FillValue": attrs.pop("_FillValue")}
        variable.attrs = _netcdf_attrs(attrs)
    attrs = _netcdf_attrs(out.attrs)
    if config is not None:
        attrs["config_toml"] = config_to_toml(config)
        attrs["config_json"] = config_to_json(config)
    else:
        attrs.setdefault("config_toml", "")
        attrs.setdefault("config_json", "{}")
    origin = provenance()
    attrs.update(origin)
    attrs.update(cf.global_attributes(ds, version=origin["octoarm_version"],
                                      created_utc=origin["octoarm_created_utc"]))
    out.attrs = attrs
    return out


def _local_locks():
    """A context in which xarray takes local locks, not Dask-distributed ones (no-op without dask)."""
    try:
        import dask
    except ImportError:  # pragma: no cover - dask is a dependency
        return contextlib.nullcontext()
    return dask.config.set(scheduler="synchronous")


def write_dataset(
    ds: xr.Dataset,
    path: str | os.PathLike[str],
    config: Mapping[str, Any] | None = None,
    *,
    allow_nonfinite: Iterable[str] = (),
) -> Path:
    """Write ``ds`` atomically as a netCDF4 file with its configuration and provenance.

    The checks run before anything touches the disk; the file is encoded
    (:func:`_encoded_bytes`) and written to a temporary file next to ``path``, fsynced
    and renamed over ``path`` (see :func:`atomic_path`).  On any error no
    file is left at ``path`` when there was none, and a previous file there
    is left untouched.

    Args:
        ds: the result (not modified).  Variables of any shape; floating
            variables must be finite.
        path: destination file (conventionally ``*.nc``); parent directories
            are created.
        config: the run configuration (nested mapping), stored as TOML in
            attribute ``config_toml`` and as JSON in ``config_json``.
        allow_nonfinite: names of variables allowed to hold NaN/inf.

    Returns:
        ``Path(path)``.

    Raises:
        ValueError: a floating variable not in ``allow_nonfinite`` holds NaN or
            inf (the message names it), or ``allow_nonfinite`` names an
            unknown variable.
        TypeError: the configuration holds a value TOML cannot store.
    """
    write_and_load(ds, path, config, allow_nonfinite=allow_nonfinite)
    return Path(path)


def write_and_load(
    ds: xr.Dataset,
    path: str | os.PathLike[str],
    config: Mapping[str, Any] | None = None,
    *,
    allow_nonfinite: Iterable[str] = (),
) -> xr.Dataset:
    """:func:`write_dataset`, returning the dataset as :func:`read_dataset` would load it.

    The encoded file is decoded in memory once anyway (for its checksum), so
    the caller gets the written values, fill values and attributes without
    reading the file back (on a small result, reading is most of the cost).
    Same arguments and errors as :func:`write_dataset`.
    """
    encoded, decoded = _encode(ds, config, allow_nonfinite)
    with atomic_path(Path(path)) as tmp:
        tmp.write_bytes(encoded)
    return decoded


def _encode(ds: xr.Dataset, config: Mapping[str, Any] | None,
            allow_nonfinite: Iterable[str]) -> tuple[bytes, xr.Dataset]:
    """Check and encode ``ds`` as netCDF4 bytes: ``(the bytes, the dataset they decode to)``."""
    check_finite(ds, allow_nonfinite)
    prepared = _index_coordinates_first(prepare_dataset(ds, config))
    # Encoded in memory, then written with plain file I/O: a full disk is then a clean OSError,
    # not an HDF5 file left half-open (whose later garbage collection can crash the interpreter).
    # In memory, xarray must not take a Dask-distributed lock named after a BytesIO (inside a
    # sweep's worker it would): the synchronous scheduler gives it a plain threading lock.
    with _local_locks():
        # the dataset a reader decodes, by xarray's own coders without HDF5 (h5netcdf costs
        # about 10 ms a variable to decode, as much again as to encode); the checksum of its
        # values is then written with the file, which is encoded once, by the netCDF-C library
        # (netCDF4): this whole encoding 4x faster than with h5netcdf on a reaching result of 58
        # variables (0.06-0.08 against 0.22-0.35 s, benchmarks/bench_sweep.py), which was the
        # larger part of a small sweep point's time
        decoded = _as_read(prepared) if _decodes_in_memory(prepared) else None
        if decoded is not None:
            checksum = data_checksum(decoded)
            encoded = _encoded_bytes(prepared.assign_attrs({CHECKSUM_ATTR: checksum}))
            decoded.attrs[CHECKSUM_ATTR] = checksum
            return encoded, decoded
        # the checksum of the values as a reader decodes them (declared fill values become NaN),
        # added to the encoded file in place: encoding again would double the cost
        buffer = io.BytesIO(prepared.to_netcdf(engine="h5netcdf"))
        decoded = xr.load_dataset(buffer, engine="h5netcdf")
        checksum = data_checksum(decoded)
        buffer.seek(0)
        with h5netcdf.File(buffer, "r+") as encoded_file:
            encoded_file.attrs[CHECKSUM_ATTR] = checksum
    decoded.attrs[CHECKSUM_ATTR] = checksum
    return buffer.getvalue(), decoded


def _encoded_bytes(prepared: xr.Dataset) -> bytes:
    """``prepared`` as the bytes of a netCDF4 file, encoded by netCDF-C (:data:`WRITER`).

    netCDF-C writes into a scratch file of the system's temporary folder, read back whole: in
    memory (``to_netcdf()`` without a path) it does not record the variables' creation order,
    and a reader would list them alphabetically. Where that fails (no room in the temporary
    folder, no netCDF4 package) h5netcdf encodes in memory, as before (slower, same dataset)."""
    try:
        # netCDF-C is not thread-safe, and xarray does not keep two threads out of it
        # (tests/test_errors.py: two writers at once crashed the interpreter)
        with _NETCDF_C, tempfile.TemporaryDirectory(prefix="octoarm-encode-") as scratch:
            path = Path(scratch) / "result.nc"
            prepared.to_netcdf(path, engine=WRITER)
            return path.read_bytes()
    except Exception:  # noqa: BLE001 - the fallback below raises what is really wrong
        return bytes(prepared.to_netcdf(engine="h5netcdf"))


#: Encoding keys a variable may carry for :func:`_as_read` to decode it in memory, with the
#: values that ask for nothing beyond a plain contiguous variable (None: any value); the keys
#: xarray's reader sets on a variable it read, so that a result read back and written again
#: qualifies. Anything else (compression, chunks, scale and offset, time units) is decoded from
#: the encoded file itself.
_PLAIN_ENCODING: dict[str, Any] = {
    "dtype": None, "_FillValue": None, "coordinates": None, "source": None,
    "original_shape": None, "preferred_chunks": None, "contiguous": True, "chunksizes": None,
    "zlib": False, "szip": False, "bzip2": False, "blosc": False, "zstd": False,
    "shuffle": False, "fletcher32": False,
}


def _plain_attr(value: Any) -> bool:
    return (isinstance(value, str | int | float)
            or (isinstance(value, np.ndarray) and value.ndim == 1 and value.dtype.kind in "iuf"))


def _decodes_in_memory(ds: xr.Dataset) -> bool:
    """Whether :func:`_as_read` gives what reading ``ds``'s file gives: numbers, booleans and
    unicode text in plain contiguous variables, attributes as :func:`netcdf_attr` makes them."""
    if not all(_plain_attr(v) for v in ds.attrs.values()):
        return False
    for variable in ds.variables.values():
        if variable.dtype.kind not in "biufU":
            return False
        if not all(_plain_attr(v) for v in variable.attrs.values()):
            return False
        for key, value in variable.encoding.items():
            if key not in _PLAIN_ENCODING or (_PLAIN_ENCODING[key] is not None
                                              and value != _PLAIN_ENCODING[key]):
                return False
        if "dtype" in variable.encoding and np.dtype(variable.encoding["dtype"]).kind not in "biufU":
            return False
    return True


def _as_stored_attr(value: Any) -> Any:
    """An attribute value as h5netcdf reads it back: Python numbers and one-element arrays
    become NumPy scalars."""
    if isinstance(value, np.ndarray) and value.size == 1:
        return value.reshape(())[()]
    if isinstance(value, bool):  # pragma: no cover - netcdf_attr makes booleans integers
        return np.int8(value)
    if isinstance(value, int):
        return np.int64(value)
    if isinstance(value, float):
        return np.float64(value)
    return value


def _as_read(prepared: xr.Dataset) -> xr.Dataset | None:
    """The dataset xarray's h5netcdf reader loads from the file of ``prepared``, made in memory.

    The steps of the write (``to_netcdf``: coordinates, CF encoding, the
    netCDF4 string coding, the fill value stored in the variable's type)
    and of the read (CF decoding, data variables then coordinates in file
    order) by xarray's own functions; HDF5 stores numbers bit for bit, so
    only its cost is left out. For the datasets of :func:`_decodes_in_memory`;
    ``tests/test_io_plot.py`` checks it against reading the file. None when
    this xarray lacks the (internal) functions: the file is decoded instead.
    """
    try:
        from xarray import conventions
        from xarray.backends.common import ensure_dtype_not_object
        from xarray.backends.netCDF4_ import _encode_nc4_variable
    except ImportError:  # pragma: no cover - another xarray than constraints.txt pins
        return None

    variables, attrs = conventions.encode_dataset_coordinates(prepared)
    variables, attrs = conventions.cf_encoder(variables, attrs)
    stored = {}
    for name, variable in variables.items():
        variable = _encode_nc4_variable(ensure_dtype_not_object(variable, name=name), name=name)
        values = np.asarray(variable.values)
        var_attrs = {k: _as_stored_attr(v) for k, v in variable.attrs.items()}
        if "_FillValue" in var_attrs:
            var_attrs["_FillValue"] = np.asarray(var_attrs["_FillValue"], dtype=values.dtype)[()]
        dtype = values.dtype
        if values.dtype.kind in "OU":  # stored as variable-length text, which h5py reads as objects
            values, dtype = values.astype(object), str
        stored[name] = xr.Variable(variable.dims, values, var_attrs,
                                   {"dtype": dtype, "contiguous": True, "chunksizes": None,
                                    "original_shape": values.shape})
    decoded, global_attrs, coord_names = conventions.decode_cf_variables(
        stored, {k: _as_stored_attr(v) for k, v in attrs.items()})
    data_vars = {k: v for k, v in decoded.items()
                 if k not in coord_names and v.dims != (k,)}
    coords = {k: v for k, v in decoded.items() if k not in data_vars}
    out = xr.Dataset(data_vars, coords=coords, attrs=global_attrs)
    out.encoding = {"unlimited_dims": set()}
    return out


def _index_coordinates_first(ds: xr.Dataset) -> xr.Dataset:
    """``ds`` with its dimension coordinates first among its variables (the same dataset).

    h5netcdf writes a dimension as a placeholder scale until its coordinate
    variable comes, then detaches it from every variable already written
    and attaches the coordinate instead; written first, the coordinates are
    attached once (measured: the write of a reaching result 15 to 25 % faster).
    A reader gets the same dataset either way.
    """
    first = [name for name in ds.variables if name in ds.dims]
    if list(ds.variables)[:len(first)] == first:
        return ds
    order = first + [name for name in ds.variables if name not in ds.dims]
    out = xr.Dataset({name: ds.variables[name] for name in order}, attrs=ds.attrs)
    return out.set_coords([name for name in ds.coords if name in out.data_vars])


def load_whole(path: str | os.PathLike[str]) -> xr.Dataset:
    """Load a netCDF4 file into memory with netCDF-C (:data:`READER`; 8x faster than h5netcdf on
    a reaching result: 0.023 against 0.186 s), h5netcdf where that fails.

    Only for files checked first, as :func:`octoarm.io.results.read_result` checks them (every
    HDF5 object read with h5py): on a damaged file a reader may crash instead of raising."""
    try:
        with _NETCDF_C:  # netCDF-C is not thread-safe (see _encoded_bytes)
            return xr.load_dataset(Path(path), engine=READER)
    except Exception:  # noqa: BLE001 - h5netcdf raises what is really wrong, or reads it
        return xr.load_dataset(Path(path), engine="h5netcdf")


def read_dataset(path: str | os.PathLike[str]) -> xr.Dataset:
    """Load a result file fully into memory and close it.

    Args:
        path: a netCDF file written by :func:`write_dataset` (any netCDF4 file
            readable with ``engine="h5netcdf"``).

    Returns:
        The in-memory :class:`xarray.Dataset`; the file is closed, so it may be
        replaced or deleted while the dataset is in use.
    """
    return xr.load_dataset(Path(path), engine="h5netcdf")


def read_config(ds: xr.Dataset) -> dict[str, Any]:
    """The configuration stored in a result's ``config_toml`` attribute.

    Args:
        ds: a dataset written by :func:`write_dataset` (and read back).

    Returns:
        The configuration as nested ``dict`` (``{}`` when it was written
        without one).  ``None`` values were stored as ``"none"``.

    Raises:
        ValueError: ``ds`` has no ``config_toml`` attribute.
    """
    try:
        text = ds.attrs["config_toml"]
    except KeyError:
        raise ValueError(
            "dataset has no 'config_toml' attribute; was it written by "
            "octoarm.io.netcdf.write_dataset?"
        ) from None
    return tomllib.loads(str(text))


__all__ = [
    "CHECKSUM_ATTR",
    "TMP_MARK",
    "data_checksum",
    "load_whole",
    "write_and_load",
    "GIT_TIMEOUT_S",
    "NONE_TEXT",
    "RESULT_FILE_MODE",
    "atomic_path",
    "check_finite",
    "config_to_json",
    "config_to_toml",
    "declared_fill",
    "netcdf_attr",
    "prepare_dataset",
    "provenance",
    "read_config",
    "read_dataset",
    "write_dataset",
]
