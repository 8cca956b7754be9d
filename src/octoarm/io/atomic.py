"""Atomic writing of small text files (JSON summaries, reports): temporary file, then rename."""

from __future__ import annotations

from pathlib import Path

from octoarm.io.netcdf import atomic_path


def write_text_atomic(path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically; parent folders are created."""
    path = Path(path)
    with atomic_path(path) as tmp:
        Path(tmp).write_text(text, encoding="utf-8")
    return path
