"""Baselines for the benchmarks: the same measurement run on an earlier commit, in the same run.

A measurement is a function of this package's public API that both the current code and the
baseline commit offer. :func:`measure_in_process` runs it in a fresh Python process (an empty
in-memory compile cache; JAX's persistent cache is never enabled here) on either the working
tree or the source of ``BASELINE_COMMIT`` taken with ``git archive``, and returns its JSON.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: The code issue 19 started from (main before the speed work).
BASELINE_COMMIT = "f2a6f1d"


def load() -> str:
    """The machine's load averages (1, 5, 15 min), as ``uptime`` prints them."""
    return "load %.2f %.2f %.2f" % os.getloadavg()


def machine() -> str:
    import jax
    import numpy as np

    return (
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, jax {jax.__version__}, "
        f"numpy {np.__version__}, python {platform.python_version()}"
    )


def baseline_source(commit: str = BASELINE_COMMIT) -> Path:
    """``src/`` of ``commit`` unpacked into a temporary folder (once per folder name)."""
    dest = Path(tempfile.gettempdir()) / f"octoarm-baseline-{commit}"
    if not (dest / "src" / "octoarm").is_dir():
        dest.mkdir(parents=True, exist_ok=True)
        archive = subprocess.run(
            ["git", "-C", str(ROOT), "archive", commit, "src"], check=True, capture_output=True
        ).stdout
        subprocess.run(["tar", "-x", "-C", str(dest)], input=archive, check=True)
    return dest / "src"


def setup_octoarm() -> None:
    """64-bit floats and every CPU core, as the command line sets them. The baseline set them
    at import; the current package sets nothing at import (issue 14) and offers the calls."""
    import octoarm

    if hasattr(octoarm, "enable_x64"):
        octoarm.enable_x64()
        octoarm.use_all_cpu_cores()


def reaching_config() -> dict:
    """The default reaching configuration as a dict, in the current or the baseline layout."""
    try:
        from octoarm.io.config import packaged_config
    except ImportError:  # baseline: the defaults lived in the study module
        from octoarm.experiments.reaching import REACHING_DEFAULT_CONFIG

        return REACHING_DEFAULT_CONFIG
    return packaged_config("reaching")


def probe_interval_s(settings) -> float:
    """The probe interval of ``ProbeSettings`` (``duration_s`` in the baseline)."""
    return float(getattr(settings, "interval_s", None) or settings.duration_s)


def measure_in_process(script: Path, name: str, args: dict, baseline: bool) -> dict:
    """Run ``script --measure name --args JSON`` in a fresh process; the code under test is the
    working tree, or the baseline commit's source when ``baseline``. Returns the JSON it prints
    last, with the load before and after."""
    env = dict(os.environ)
    src = baseline_source() if baseline else ROOT / "src"
    env["PYTHONPATH"] = str(src) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    before = load()
    proc = subprocess.run(
        [sys.executable, str(script), "--measure", name, "--args", json.dumps(args)],
        env=env,
        capture_output=True,
        text=True,
    )
    if proc.returncode != 0:
        raise RuntimeError(
            f"measurement {name} ({'baseline' if baseline else 'current'}) failed:\n"
            f"{proc.stderr[-4000:]}"
        )
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    out.update(
        code=f"baseline {BASELINE_COMMIT}" if baseline else "current",
        load_before=before,
        load_after=load(),
    )
    return out


def measurement_main(measurements: dict, argv=None) -> bool:
    """If called as ``--measure NAME --args JSON``, run that measurement, print its JSON, return True."""
    argv = sys.argv[1:] if argv is None else argv
    if "--measure" not in argv:
        return False
    name = argv[argv.index("--measure") + 1]
    args = json.loads(argv[argv.index("--args") + 1])
    setup_octoarm()
    import octoarm

    result = measurements[name](**args)
    result["octoarm_file"] = str(Path(octoarm.__file__).parent)
    print(json.dumps(result))
    return True
