"""Run a script in a fresh Python with two CPU devices (one per core, as the command line asks)."""

import json
import os
import pathlib
import subprocess
import sys

TESTS = str(pathlib.Path(__file__).resolve().parent)


def run_on_two_cpu_devices(script: str) -> dict:
    """Run ``script`` (``python -c``, ``tests/`` on its ``sys.path``) with ``JAX_NUM_CPU_DEVICES=2``
    and the caller's XLA settings removed; return the JSON object it prints last."""
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAX_ENABLE_X64")}
    env["JAX_NUM_CPU_DEVICES"] = "2"
    env["PYTHONPATH"] = TESTS + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    proc = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])
