"""The errors octoarm raises about files: a foreign input and an unusable output location.

Both carry a message that names the file and says what to do; the command
line prints it as one line (docs/errors.md lists the exit status of each).
"""

from __future__ import annotations

import contextlib
import errno
import os
import threading
from collections.abc import Callable, Iterator
from pathlib import Path


class ResultError(ValueError):
    """An input file that is not a readable octoarm result (foreign, damaged, incomplete)."""


class OutputError(OSError):
    """An output that cannot be written: a file where a folder is needed, no permission, full disk."""


def describe_os_error(error: OSError) -> str:
    """What an :class:`OSError` means for the user, without its errno prefix."""
    code = error.errno
    text = str(error)
    if code == errno.ENOSPC or "No space left" in text or "errno = 28" in text:
        return "the disk is full; free some space or choose another location"
    if code == errno.EROFS or "Read-only file system" in text or "errno = 30" in text:
        return "the file system is read-only; choose another location"
    if code in (errno.EACCES, errno.EPERM) or "Permission denied" in text or "errno = 13" in text:
        return "permission denied; choose a location you can write to"
    if code == errno.ENOTDIR:
        return "a part of the path is a file, not a folder"
    if code == errno.EISDIR:
        return "it is a folder, not a file"
    if error.strerror:
        return error.strerror.lower()
    return " ".join(text.split()) or type(error).__name__


def output_error(path: str | os.PathLike[str], error: OSError) -> OutputError:
    """An :class:`OutputError` naming ``path`` (not a hidden temporary file) for ``error``."""
    out = OutputError(f"cannot write {Path(path)}: {describe_os_error(error)}")
    out.errno = error.errno
    return out


#: Cleanups to run if an interrupted command is ended before it could stop by itself.
_FORCED_EXIT_CLEANUPS: list[Callable[[], str | None]] = []
_FORCED_EXIT_LOCK = threading.Lock()


@contextlib.contextmanager
def cleanup_on_forced_exit(cleanup: Callable[[], str | None]) -> Iterator[None]:
    """Register ``cleanup`` while the block runs, for :func:`run_forced_exit_cleanups`.

    The command line's interrupt watchdog ends a process that does not stop
    within a few seconds of SIGINT/SIGTERM (it may be inside a compiled
    call); it first runs these, from its own thread, so that what the
    interrupted code would have done in its ``except`` (stop a worker
    process, remove its unfinished files) is done anyway. ``cleanup`` must
    be safe to call twice and from another thread; it may return a note for
    the one-line message (e.g. which studies finished).
    """
    with _FORCED_EXIT_LOCK:
        _FORCED_EXIT_CLEANUPS.append(cleanup)
    try:
        yield
    finally:
        with _FORCED_EXIT_LOCK:
            _FORCED_EXIT_CLEANUPS.remove(cleanup)


def run_forced_exit_cleanups() -> list[str]:
    """Run every registered cleanup (newest first); their notes. A failing one is skipped."""
    with _FORCED_EXIT_LOCK:
        cleanups = list(reversed(_FORCED_EXIT_CLEANUPS))
    notes = []
    for cleanup in cleanups:
        try:
            note = cleanup()
        except Exception:  # noqa: BLE001 - the process is ending; the others still run
            continue
        if note:
            notes.append(note)
    return notes


__all__ = ["OutputError", "ResultError", "cleanup_on_forced_exit", "describe_os_error",
           "output_error", "run_forced_exit_cleanups"]
