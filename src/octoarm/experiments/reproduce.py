"""``octoarm reproduce``: every study of the paper, then one self-contained HTML report.

The studies run in order (reaching, bending, theory, robustness,
probe-interval), each into the same folder through its runner
(:mod:`octoarm.experiments.common`). A study whose netCDF file is current
(same configuration, settings and ``quick``) is read back, not recomputed;
so a run interrupted part way keeps the studies it finished, and the next
run resumes with the first one missing. ``force`` recomputes all of them.
Progress is printed per study; the long studies show their own bars.

Then :func:`octoarm.report.html.write_report` writes ``report.html``, and
``reproduce_summary.json`` keeps every comparison row and the run times.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path

from octoarm.experiments.common import StudyOutput, finite_json
from octoarm.io.atomic import write_text_atomic

#: The studies in the order they run; each takes (out_dir, quick, force, progress, reaching).
STUDY_NAMES = ("reaching", "bending", "theory", "robustness", "probe_interval")


def _runner(name: str) -> Callable[..., StudyOutput]:
    """The runner of study ``name`` as f(out_dir, quick, force, progress, reaching_dataset)."""
    import importlib

    module = importlib.import_module(f"octoarm.experiments.{name}")
    run = getattr(module, f"run_{name}_study")
    if name in ("reaching", "bending"):
        return lambda out, q, f, p, r: run(out, quick=q, force=f, progress=p)
    return lambda out, q, f, p, r: run(out, quick=q, force=f, progress=p, reaching_dataset=r)


def reproduce(out_dir, *, quick: bool = False, force: bool = False, progress: bool = True,
              studies: tuple[str, ...] = STUDY_NAMES) -> dict[str, StudyOutput]:
    """Run (or reuse) every study into ``out_dir`` and write ``report.html``; return the outputs.

    ``studies``: a subset of :data:`STUDY_NAMES` (the report covers those
    run). Wall times (s) per study are in ``reproduce_summary.json``.
    """
    from octoarm.io.netcdf import read_dataset
    from octoarm.report.html import write_report

    unknown = [s for s in studies if s not in STUDY_NAMES]
    if unknown:
        raise ValueError(f"unknown studies {unknown}; known: {list(STUDY_NAMES)}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    outputs: dict[str, StudyOutput] = {}
    wall: dict[str, float] = {}
    reaching_ds = None
    for i, name in enumerate(studies, 1):
        print(f"[{i}/{len(studies)}] {name} ...", flush=True)
        start = time.perf_counter()
        res = _runner(name)(out, quick, force, progress, reaching_ds)
        wall[name] = time.perf_counter() - start
        outputs[name] = res
        if name == "reaching":
            reaching_ds = read_dataset(res.dataset_path)
        state = "reused" if res.reused else "computed"
        print(f"[{i}/{len(studies)}] {name}: {state} in {wall[name]:.1f} s -> {res.dataset_path.name}",
              flush=True)
    report = write_report(out / "report.html", outputs, quick=quick, wall_s=wall)
    payload = {
        "quick": bool(quick),
        "wall_s": wall,
        "studies": {n: {"dataset": str(o.dataset_path.name), "reused": o.reused,
                        "figures": {k: str(Path(p).name) for k, p in o.figures.items()},
                        "comparisons": [c.to_dict() for c in o.comparisons]}
                    for n, o in outputs.items()},
        "report": report.name,
    }
    write_text_atomic(out / "reproduce_summary.json", json.dumps(finite_json(payload), indent=2))
    print(f"wrote {report}")
    return outputs
