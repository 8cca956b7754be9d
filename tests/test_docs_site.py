"""The documentation site builds with warnings as errors, with its API reference and tutorials.

One Sphinx build (``-W --keep-going``, as ``make docs`` and CI run it) into a
temporary folder: any docstring Sphinx cannot read (an ``|x|`` taken for a
substitution, a bad indentation, an ambiguous cross-reference), any page left
out of the contents, fails it. The build reads the sources (sphinx-autoapi
imports nothing) and does not run the tutorials (tests/test_docs.py runs
them), so it takes under a minute on two cores.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

for _module in ("sphinx", "myst_parser", "autoapi", "jupytext"):
    pytest.importorskip(_module, reason="the docs extra: pip install -e '.[docs]'")

DOCS = Path(__file__).resolve().parents[1] / "docs"
TUTORIALS = sorted((DOCS / "tutorials").glob("*.py"))


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("site")
    html, doctrees = out / "html", out / "doctrees"
    result = subprocess.run(
        [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html",
         "-d", str(doctrees), str(DOCS), str(html)],
        capture_output=True, text=True, check=False,
    )
    assert result.returncode == 0, f"sphinx -W failed:\n{result.stderr}\n{result.stdout}"
    assert result.stderr.strip() == "", result.stderr
    return html


def test_site_builds_without_warnings(site):
    assert (site / "contents.html").is_file()
    for page in sorted(DOCS.glob("*.md")):
        assert (site / f"{page.stem}.html").is_file(), page.name


#: API pages, each with an object its docstrings document (an anchor ``id="name"`` on the page).
API_PAGES = [
    ("octoarm.stiffness", None),
    ("octoarm.stiffness.probe", "octoarm.stiffness.probe.measure_stiffness"),
    ("octoarm.io.config", "octoarm.io.config.Config"),
    ("octoarm.model.params", "octoarm.model.params.ArmParams"),
]


@pytest.mark.parametrize(("module", "documented"), API_PAGES, ids=[m for m, _ in API_PAGES])
def test_api_reference_pages(site, module, documented):
    page = site / "api" / Path(*module.split(".")) / "index.html"
    assert page.is_file(), f"no API page for {module}"
    text = page.read_text(encoding="utf-8")
    assert module in text
    if documented is not None:
        assert f'id="{documented}"' in text, f"{documented} is not documented on {module}'s page"


@pytest.mark.parametrize("script", TUTORIALS, ids=[p.stem for p in TUTORIALS])
def test_tutorial_rendered(site, script):
    page = site / "tutorials" / "_pages" / f"{script.stem}.html"
    assert page.is_file(), f"tutorial {script.name} is not rendered in the site"
    # its code cells are shown as code
    assert 'class="highlight' in page.read_text(encoding="utf-8"), f"{page.name} shows no code"
