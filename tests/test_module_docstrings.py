"""Module docstrings say what a module is for in a few lines; the rest is in docs/."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("autopilot", "mavlink_bridge", "sitl", "rover", "campaign", "webstation", "bench")
#: The most lines a module docstring may take.
MAX_LINES = 15


def _docstrings() -> dict[str, str | None]:
    found: dict[str, str | None] = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            tree = ast.parse(path.read_text(encoding="utf-8"))
            found[path.relative_to(ROOT).as_posix()] = ast.get_docstring(tree, clean=False)
    return found


def test_every_module_says_what_it_is_for_in_a_few_lines() -> None:
    docstrings = _docstrings()
    assert len(docstrings) > 100
    missing = [path for path, doc in docstrings.items() if not doc or not doc.strip()]
    long = {
        path: doc.count("\n") + 1
        for path, doc in docstrings.items()
        if doc and doc.count("\n") + 1 > MAX_LINES
    }
    assert missing == []
    assert long == {}
