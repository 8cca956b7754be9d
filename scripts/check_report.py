"""Check a written report as a user would: open it in headless Chromium, screenshot it.

    python scripts/check_report.py out/report.html [--screenshot out/report.png]

Loads the page in headless Chromium (Debian package ``chromium``), reads the
count of figures the browser decoded (the page records it on load), checks
that every comparison row has all its cells, and writes a full-page PNG
screenshot. Exits non-zero, naming the problem, if a figure failed to load
or a row is incomplete.
"""

from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path


def chromium() -> str | None:
    """The Chromium executable on PATH, or None."""
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    return None


def _run(args: list[str], timeout: float = 120.0) -> str:
    # A closed network: without the background-networking flags Chromium keeps trying (and
    # failing) to reach Google's hosts; a fresh profile each run.
    with tempfile.TemporaryDirectory(prefix="octoarm-chromium-") as profile:
        base = [chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
                "--disable-quic", "--no-first-run", "--disable-background-networking",
                "--disable-component-update", "--disable-sync", f"--user-data-dir={profile}",
                "--virtual-time-budget=10000"]
        proc = subprocess.run(base + args, check=False, capture_output=True, text=True,
                              timeout=timeout)
    if proc.returncode != 0:
        raise RuntimeError(f"chromium failed ({proc.returncode}): {proc.stderr[-2000:]}")
    return proc.stdout


def check_report(report: Path, screenshot: Path | None = None, height_px: int = 9000) -> dict:
    """Load ``report`` in Chromium; return {'images': (ok, total), 'rows': n}; raise on a problem."""
    if chromium() is None:
        raise FileNotFoundError("chromium is not installed (Debian: apt-get install chromium)")
    url = Path(report).resolve().as_uri()
    dom = _run(["--dump-dom", url])
    m = re.search(r'data-images-loaded="(\d+)/(\d+)"', dom)
    if not m:
        raise RuntimeError("the page did not record its figures (its load script did not run)")
    ok, total = int(m.group(1)), int(m.group(2))
    if total == 0 or ok != total:
        raise RuntimeError(f"only {ok} of {total} figures loaded in the browser")
    rows = re.findall(r"<tr class=\"row\">(.*?)</tr>", dom, flags=re.DOTALL)
    for r in rows:
        cells = re.findall(r"<td[^>]*>(.*?)</td>", r, flags=re.DOTALL)
        if len(cells) != 6 or not all(c.strip() for c in cells[:5]):
            raise RuntimeError(f"incomplete comparison row: {r[:200]}")
    if not rows:
        raise RuntimeError("the comparison table has no rows")
    if screenshot is not None:
        screenshot = Path(screenshot)
        screenshot.parent.mkdir(parents=True, exist_ok=True)
        _run([f"--screenshot={screenshot.resolve()}", f"--window-size=1280,{height_px}", url])
        if not screenshot.is_file() or screenshot.stat().st_size == 0:
            raise RuntimeError("chromium wrote no screenshot")
    return {"images": (ok, total), "rows": len(rows)}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("report", type=Path)
    parser.add_argument("--screenshot", type=Path, default=None)
    args = parser.parse_args(argv)
    result = check_report(args.report, args.screenshot)
    print(f"{args.report}: {result['images'][0]}/{result['images'][1]} figures loaded in Chromium, "
          f"{result['rows']} comparison rows complete"
          + (f"; screenshot {args.screenshot}" if args.screenshot else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
