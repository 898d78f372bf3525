"""The Python snippets of README.md and docs/getting_started.rst run as written.

Every ```` ```python ```` block of a Markdown file and every ``.. code-block:: python``
(or ``.. code:: python``) block of a reStructuredText file is executed, in the
order of the file and in one namespace per file (a later snippet may continue
an earlier one, as a reader pasting them in turn would). Tracebacks point at the
file's own line numbers. (tests/test_docs.py runs the tutorial scripts of
examples/; it has no snippet extractor to reuse.)
"""
import re
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SNIPPET_FILES = ["README.md", "docs/getting_started.rst"]

_MD_FENCE = re.compile(r"^(?P<indent>[ \t]*)(?P<fence>`{3,}|~{3,})[ \t]*(?P<lang>[\w+-]*)")
_RST_DIRECTIVE = re.compile(r"^(?P<indent>[ \t]*)\.\.[ \t]+(?:code-block|code|sourcecode)::[ \t]*(?P<lang>\S*)")
_PYTHON = {"python", "python3", "py"}


def markdown_python_blocks(text: str) -> list:
    """The ```` ```python ```` fenced blocks of Markdown ``text``.

    Parameters
    ----------
    text : str
        Markdown source.

    Returns
    -------
    list of tuple of (int, str)
        For each block, the 1-based line number of its first code line and its
        dedented code.

    Raises
    ------
    ValueError
        If a fence is never closed.
    """
    lines = text.splitlines()
    blocks, i = [], 0
    while i < len(lines):
        m = _MD_FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        fence, start = m["fence"], i + 1
        end = next((j for j in range(start, len(lines))
                    if lines[j].strip().startswith(fence[0] * len(fence)) and not lines[j].strip().strip(fence[0])),
                   None)
        if end is None:
            raise ValueError(f"the code fence opened at line {i + 1} is never closed")
        if m["lang"].lower() in _PYTHON:
            blocks.append((start + 1, textwrap.dedent("\n".join(lines[start:end]))))
        i = end + 1
    return blocks


def rst_python_blocks(text: str) -> list:
    """The ``.. code-block:: python`` blocks of reStructuredText ``text``.

    Parameters
    ----------
    text : str
        reStructuredText source.

    Returns
    -------
    list of tuple of (int, str)
        For each block, the 1-based line number of its first code line and its
        dedented code (directive options such as ``:caption:`` skipped).
    """
    lines = text.splitlines()
    blocks = []
    for i, line in enumerate(lines):
        m = _RST_DIRECTIVE.match(line)
        if not m or m["lang"].lower() not in _PYTHON:
            continue
        indent = len(m["indent"].expandtabs())
        body = []
        j = i + 1
        while j < len(lines) and (not lines[j].strip() or len(lines[j]) - len(lines[j].lstrip()) > indent):
            body.append((j, lines[j]))
            j += 1
        while body and (not body[0][1].strip() or body[0][1].strip().startswith(":")):
            body.pop(0)                         # the blank line and the directive's options
        if body:
            first = body[0][0]
            blocks.append((first + 1, textwrap.dedent("\n".join(ln for _, ln in body)).rstrip() + "\n"))
    return blocks


def python_blocks(path: Path) -> list:
    """The Python snippets of a Markdown (``.md``) or reStructuredText file, as ``(line, code)``."""
    text = path.read_text(encoding="utf-8")
    return markdown_python_blocks(text) if path.suffix == ".md" else rst_python_blocks(text)


def test_extractors_find_the_blocks_and_their_lines():
    md = "intro\n\n```python\nx = 1\n  y = 2\n```\n\n```\nnot python\n```\n~~~py\nz = 3\n~~~\n"
    assert markdown_python_blocks(md) == [(4, "x = 1\n  y = 2"), (12, "z = 3")]
    with pytest.raises(ValueError, match="line 3"):
        markdown_python_blocks("a\n\n```python\nx = 1\n")
    rst = ("Title\n=====\n\n.. code-block:: python\n   :caption: c\n\n   a = 1\n\n   if a:\n       b = 2\n"
           "\nText.\n\n.. code-block:: console\n\n   $ ls\n\n* item\n\n  .. code:: python\n\n     c = 3\n")
    assert rst_python_blocks(rst) == [(7, "a = 1\n\nif a:\n    b = 2\n"), (22, "c = 3\n")]


@pytest.mark.parametrize("name", SNIPPET_FILES)
def test_snippets_run_as_written(name, tmp_path, monkeypatch):
    path = ROOT / name
    blocks = python_blocks(path)
    assert blocks, f"{name} has no Python snippet (did the extractor miss them?)"
    monkeypatch.chdir(tmp_path)                 # whatever a snippet writes lands here
    namespace = {"__name__": f"snippets_of_{path.stem}"}
    for line, code in blocks:
        # leading newlines: a traceback names the file's own line
        exec(compile("\n" * (line - 1) + code, str(path), "exec"), namespace)
        res = namespace.get("res")
        if res is not None and hasattr(res, "success"):
            assert res.success, f"{name}, snippet at line {line}: the solve it shows failed"
