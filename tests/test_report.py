"""The HTML report: self-contained, every paper figure slot, every comparison row; Chromium renders it."""

import base64
import importlib.util
import pathlib
import re

import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from octoarm.experiments.common import Comparison, StudyOutput, reuse_or_compute
from octoarm.report.html import PAPER_FIGURES, model_choices, write_report

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _png(path):
    fig = Figure(figsize=(2, 1.5))
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    ax.plot([0, 1], [0, 1])
    ax.set_xlabel("x (m)")
    fig.savefig(path, format="png")
    return path


def _outputs(tmp_path):
    outs = {}
    for _, study, key, _ in PAPER_FIGURES:
        o = outs.setdefault(study, {"figures": {}, "rows": []})
        o["figures"][key] = _png(tmp_path / f"{study}_{key}.png")
        o["rows"].append(Comparison(f"Fig. {key[3:]}", f"{study} quantity (unit)", "< 1 %", "0.5 %",
                                    0.5, True, ""))
    return {s: StudyOutput(s, tmp_path / f"{s}.nc", o["figures"], {}, tuple(o["rows"]))
            for s, o in outs.items()}


def test_report_embeds_every_figure_and_row(tmp_path):
    outputs = _outputs(tmp_path)
    page = write_report(tmp_path / "report.html", outputs, quick=True).read_text()
    # self-contained: no external resource, every image inline and a valid PNG
    assert "src=\"http" not in page and "href=\"http" not in page
    images = re.findall(r'src="data:image/png;base64,([^"]+)"', page)
    assert len(images) == len(PAPER_FIGURES)
    for data in images:
        assert base64.b64decode(data)[:8] == b"\x89PNG\r\n\x1a\n"
    for number, *_ in PAPER_FIGURES:
        assert f"id='fig{number}'" in page
    n_rows = sum(len(o.comparisons) for o in outputs.values())
    assert page.count("<tr class='row'>") == n_rows
    # every gap-filling choice of MODEL.md 12 is listed with a value
    choices = model_choices(outputs)
    assert [c[0].split()[0] for c in choices[:18]] == [f"12.{i}" for i in range(1, 19)]
    assert all(c[2] for c in choices)


def test_report_marks_missing_studies(tmp_path):
    outputs = _outputs(tmp_path)
    del outputs["theory"]
    page = write_report(tmp_path / "report.html", outputs).read_text()
    assert "<b>Figure 11</b>: not run (theory)" in page


def test_comparison_rejects_nonfinite_value():
    with pytest.raises(ValueError, match="finite"):
        Comparison("Fig. 1", "q", "p", "o", float("nan"))


def test_reuse_or_compute_reuses_only_the_same_config(tmp_path):
    import numpy as np
    import xarray as xr

    calls = []

    def compute():
        calls.append(1)
        return xr.Dataset({"a": ("x", np.arange(3.0), {"units": "m"})})

    path = tmp_path / "s.nc"
    _, reused = reuse_or_compute(path, {"k": 1}, compute)
    assert not reused
    _, reused = reuse_or_compute(path, {"k": 1}, compute)
    assert reused and len(calls) == 1
    _, reused = reuse_or_compute(path, {"k": 2}, compute)
    assert not reused and len(calls) == 2
    _, reused = reuse_or_compute(path, {"k": 2}, compute, recompute=True)
    assert not reused and len(calls) == 3


def _check_report_module():
    spec = importlib.util.spec_from_file_location("check_report", ROOT / "scripts" / "check_report.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_report_renders_in_headless_chromium(tmp_path):
    mod = _check_report_module()
    if mod.chromium() is None:
        pytest.skip("chromium not installed (Debian package 'chromium'); scripts/check_report.py needs it")
    outputs = _outputs(tmp_path)
    report = write_report(tmp_path / "report.html", outputs)
    shot = tmp_path / "report.png"
    result = mod.check_report(report, shot, height_px=3000)
    assert result["images"] == (len(PAPER_FIGURES), len(PAPER_FIGURES))
    assert result["rows"] == sum(len(o.comparisons) for o in outputs.values())
    assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_report_gives_an_ensemble_row_its_range_and_undecided_verdict(tmp_path):
    from octoarm.experiments.ensemble import ensemble_comparisons

    outputs = _outputs(tmp_path)
    members = [(Comparison("Fig. 3", "share after the bend (1)", "> 0.5", f"{v:g}", v, v > 0.5),)
               for v in (0.41, 0.46, 0.55)]
    rows = ensemble_comparisons(members)
    outputs["reaching"] = StudyOutput(
        "reaching", tmp_path / "reaching.nc", outputs["reaching"].figures,
        {"ensemble": {"members": 3, "perturbation_relative": 1e-12, "seed": 0}}, rows)
    page = write_report(tmp_path / "report.html", outputs, quick=True).read_text()
    assert '<td class="undecided">undecided</td>' in page
    assert "0.46 (5-95 %: 0.415 to 0.541; 3 members)" in page
    assert "ensemble of 3 members" in page
    # without an ensemble, no such paragraph and no undecided verdict
    plain = write_report(tmp_path / "plain.html", _outputs(tmp_path), quick=True).read_text()
    assert "undecided</td>" not in plain and "<b>Ensemble.</b>" not in plain
