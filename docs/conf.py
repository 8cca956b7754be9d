"""Sphinx configuration of octoarm's documentation site (``make docs``).

The Markdown pages are read by myst-parser as they are; the API reference is
generated from the docstrings by sphinx-autoapi (which reads the sources and
imports nothing, so building the site needs no JAX device); the tutorials,
jupytext percent scripts in ``tutorials/``, are turned into Markdown pages
by jupytext when the site is built (their code is run by the tests).
"""

from __future__ import annotations

import logging
import pathlib
import sys

HERE = pathlib.Path(__file__).resolve().parent

project = "octoarm"
author = "octoarm contributors"
copyright = "octoarm contributors, MIT licence"
root_doc = "contents"
extensions = ["myst_parser", "autoapi.extension", "sphinx.ext.napoleon"]  # napoleon: Args: sections
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}  # autoapi writes .rst
exclude_patterns = ["_build", "tutorials/*.py", "images/*.txt"]
myst_heading_anchors = 4
# links to files outside docs/ (../src, shared/); the registry's STUDIES is a lazy module
# attribute (registry.__getattr__), which autoapi, reading the sources, cannot resolve
suppress_warnings = ["myst.xref_missing", "autoapi.python_import_resolution"]

autoapi_type = "python"
autoapi_dirs = [str(HERE.parent / "src" / "octoarm")]
autoapi_root = "api"
autoapi_add_toctree_entry = False
autoapi_keep_files = False
autoapi_options = ["members", "undoc-members", "show-inheritance", "show-module-summary"]
autoapi_python_class_content = "both"
# "Attributes:" sections as :ivar: fields: as .. attribute:: entries they would describe
# each attribute a second time beside the entry autoapi writes for it
napoleon_use_ivar = True



class _LazyAttributeFilter(logging.Filter):
    """Drop autoapi's note on the placeholder it keeps for the unresolved lazy STUDIES import."""

    def filter(self, record: logging.LogRecord) -> bool:
        return "Unknown type: placeholder" not in record.getMessage()


logging.getLogger("sphinx.autoapi._mapper").addFilter(_LazyAttributeFilter())

def _astroid_reads_only_octoarm() -> None:
    """Keep autoapi's parser (astroid) from following imports out of octoarm and the stdlib.

    astroid infers through every import it meets, and so parsed jax, numpy,
    xarray and the rest from their sources: about half of the build's time. The
    API pages are written from octoarm's own sources (and the standard library,
    for ``abc.abstractmethod``, ``dataclasses`` and ``enum``); a name imported
    from elsewhere is shown as written (``equinox.Module``), as it was before.
    """
    from astroid.exceptions import AstroidImportError
    from astroid.manager import AstroidManager

    original = AstroidManager.ast_from_module_name

    def ast_from_module_name(self, modname, *args, **kwargs):
        top = (modname or "").partition(".")[0]
        if top and top != "octoarm" and top not in sys.stdlib_module_names:
            raise AstroidImportError(f"{modname}: not read for octoarm's API pages (docs/conf.py)")
        return original(self, modname, *args, **kwargs)

    AstroidManager.ast_from_module_name = ast_from_module_name


_astroid_reads_only_octoarm()

html_theme = "alabaster"
html_title = "octoarm"
# the docstrings' formula blocks are up to 100 columns: a page wide enough to show them whole
html_theme_options = {"page_width": "1240px", "sidebar_width": "240px", "body_max_width": "none"}
# an unmarked literal block (a docstring's "::" formulas) is text, not Python to colour
highlight_language = "none"


def _render_tutorials(app) -> None:
    """Write each tutorial script as a MyST Markdown page in tutorials/_pages/."""
    import jupytext

    out = HERE / "tutorials" / "_pages"
    out.mkdir(exist_ok=True)
    scripts = sorted((HERE / "tutorials").glob("*.py"))
    for stale in set(out.glob("*.md")) - {out / f"{s.stem}.md" for s in scripts}:
        stale.unlink()  # the page of a tutorial since removed or renamed
    for script in scripts:
        notebook = jupytext.read(script)
        text = jupytext.writes(notebook, fmt="md")
        target = out / f"{script.stem}.md"
        if not target.exists() or target.read_text() != text:
            target.write_text(text)


def setup(app):
    app.connect("builder-inited", _render_tutorials)
