"""The Python examples of the documentation run as written.

Every ```python block of README.md, docs/library.md and python/README.md is executed, each in a fresh namespace,
from the repository root (the examples read the shipped data in data/oopao-vlt/ and
data/loop-vlt/). A block fenced as ```python-norun is shown but not run. Run with
    python -m pytest python/tests/test_docs.py
"""

import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
DOCS = ["README.md", "docs/library.md", "python/README.md"]
FENCE = re.compile(r"^```python[ \t]*\n(.*?)^```[ \t]*$", re.DOTALL | re.MULTILINE)


def python_blocks(relpath):
    """The runnable Python blocks of one Markdown file: [(line number, code)]."""
    text = (REPO / relpath).read_text(encoding="utf-8")
    return [(text.count("\n", 0, m.start()) + 1, m.group(1)) for m in FENCE.finditer(text)]


CASES = [(doc, line, code) for doc in DOCS for line, code in python_blocks(doc)]


def test_the_documents_have_python_examples():
    found = {doc: len(python_blocks(doc)) for doc in DOCS}
    assert found["README.md"] >= 1, found
    assert found["docs/library.md"] >= 3, found
    assert found["python/README.md"] >= 1, found


@pytest.mark.parametrize(
    "doc,line,code", CASES, ids=[f"{doc}:{line}" for doc, line, _ in CASES]
)
def test_example_runs(doc, line, code, monkeypatch, capsys):
    monkeypatch.chdir(REPO)
    compiled = compile(code, f"{doc}:{line}", "exec")
    exec(compiled, {"__name__": f"docs_example_{line}"})
    capsys.readouterr()  # the examples print; keep the test output quiet
