"""The documentation's examples run: every ```python block of docs/*.md, and every command named.

Each Markdown file's ``python`` blocks run in order in one fresh namespace, in
a temporary working directory, so a file's later blocks may use what its
earlier ones defined. A block opened with ```` ```python no-test ```` is shown
but not run (the docs say how long such a run takes). Shell blocks (bash,
console) are not run; instead every ``octoarm <subcommand>`` the docs name
must be a registered subcommand (``octoarm.cli.COMMANDS``).

The examples use tiny arms (3 segments) and short runs, so that the whole
file stays well under a minute.
"""

from __future__ import annotations

import re
import sys
import types
from pathlib import Path

import pytest

from octoarm.cli import COMMANDS

DOCS = Path(__file__).resolve().parents[1] / "docs"
DOC_FILES = sorted(DOCS.glob("*.md"))

#: An opening fence with its info string, the body, and the closing fence.
FENCE = re.compile(r"^```([^\n`]*)\n(.*?)^```[ \t]*$", re.MULTILINE | re.DOTALL)
#: ``octoarm <subcommand>`` in code (shell blocks and inline code spans), after an optional path
#: such as ``.venv/bin/``; options such as ``--help`` are not subcommands.
COMMAND = re.compile(r"(?:^|(?<=[\s/`]))octoarm[ \t]+([a-z][a-z0-9-]*)", re.MULTILINE)
INLINE_CODE = re.compile(r"`([^`\n]+)`")
SHELL = {"bash", "console", "sh", "shell"}
#: A comment in a shell block (prose, not a command).
SHELL_COMMENT = re.compile(r"(?:^|[ \t])#.*$", re.MULTILINE)


def python_blocks(text: str) -> list[str]:
    """The runnable ``python`` blocks of a Markdown text, in order (``no-test`` ones left out)."""
    blocks = []
    for info, body in FENCE.findall(text):
        words = info.strip().split()
        if words[:1] == ["python"] and "no-test" not in words[1:]:
            blocks.append(body)
    return blocks


def named_commands(text: str) -> set[str]:
    """Every ``octoarm <subcommand>`` named in a Markdown text's shell blocks and inline code."""
    code = [SHELL_COMMENT.sub("", body) for info, body in FENCE.findall(text)
            if info.strip().split()[:1] and info.strip().split()[0] in SHELL]
    prose = FENCE.sub("", text)
    code += INLINE_CODE.findall(prose)
    return {name for chunk in code for name in COMMAND.findall(chunk)}


def test_docs_exist():
    names = {p.name for p in DOC_FILES}
    for required in ("index.md", "installation.md", "quickstart.md", "model.md", "stiffness.md",
                     "configuration.md", "probe_your_model.md", "outputs.md", "figures.md"):
        assert required in names, f"docs/{required} is missing"


def test_fence_parser_on_a_sample():
    sample = "a\n```python\nx = 1\n```\n```python no-test\nslow()\n```\n```bash\nls\n```\n"
    assert python_blocks(sample) == ["x = 1\n"]
    assert named_commands("run `octoarm simulate a.toml`, then octoarm draws it\n"
                          "```bash\n.venv/bin/octoarm plot-arm x  # octoarm writes PNGs\n```\n") == {
        "simulate", "plot-arm"}


def test_every_named_command_exists():
    known = {c.name for c in COMMANDS}
    named = {}
    for path in DOC_FILES:
        for name in named_commands(path.read_text(encoding="utf-8")):
            named.setdefault(name, []).append(path.name)
    unknown = {name: files for name, files in named.items() if name not in known}
    assert not unknown, f"the docs name subcommands that octoarm.cli.COMMANDS lacks: {unknown}"
    assert named, "the docs name no subcommand at all"


def test_index_links_every_page():
    index = (DOCS / "index.md").read_text(encoding="utf-8")
    for path in DOC_FILES:
        if path.name not in ("index.md", "contents.md"):  # contents.md: the site's root
            assert f"({path.name})" in index, f"docs/index.md does not link {path.name}"


@pytest.mark.parametrize("path", DOC_FILES, ids=[p.name for p in DOC_FILES])
def test_python_examples_run(path, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    # a real module, so that classes defined in the examples (dataclasses, equinox modules) work
    module = types.ModuleType(f"octoarm_docs_{path.stem}")
    monkeypatch.setitem(sys.modules, module.__name__, module)
    namespace = module.__dict__
    for i, block in enumerate(python_blocks(path.read_text(encoding="utf-8"))):
        code = compile(block, f"{path.name}[python block {i}]", "exec")
        exec(code, namespace)  # noqa: S102 - the docs' own examples


#: The tutorials: jupytext percent scripts, rendered in the site (docs/conf.py) and run here.
TUTORIALS = sorted((DOCS / "tutorials").glob("*.py"))


def test_site_lists_every_page_and_tutorial():
    contents = (DOCS / "contents.md").read_text(encoding="utf-8")
    for path in DOC_FILES:
        if path.name != "contents.md":
            assert f"\n{path.stem}\n" in contents, f"docs/contents.md does not list {path.name}"
    for path in TUTORIALS:
        assert f"tutorials/_pages/{path.stem}\n" in contents, path.name


@pytest.mark.parametrize("path", TUTORIALS, ids=[p.stem for p in TUTORIALS])
def test_tutorial_runs(path, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    module = types.ModuleType(f"octoarm_tutorial_{path.stem}")
    monkeypatch.setitem(sys.modules, module.__name__, module)
    exec(compile(path.read_text(encoding="utf-8"), str(path), "exec"), module.__dict__)  # noqa: S102

