"""docs/parameters.md is generated from the tables and must not drift from them."""

from __future__ import annotations

from pathlib import Path

from autopilot.param_docs import markdown
from autopilot.parameters import default_store

DOC = Path(__file__).resolve().parent.parent / "docs" / "parameters.md"


def test_committed_reference_matches_the_tables() -> None:
    assert DOC.read_text(encoding="utf-8") == markdown(), (
        "regenerate with: python -m autopilot.param_docs > docs/parameters.md"
    )


def test_every_parameter_is_documented_once() -> None:
    text = markdown()
    for spec in default_store().specs:
        assert text.count(f"| `{spec.name}` |") == 1, spec.name
