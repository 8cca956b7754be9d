"""The errors octoarm raises about files: a foreign input and an unusable output location.

Both carry a message that names the file and says what to do; the command
line prints it as one line (docs/errors.md lists the exit status of each).
"""

from __future__ import annotations

import errno
import os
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


__all__ = ["OutputError", "ResultError", "describe_os_error", "output_error"]
