"""The parameter reference (docs/parameters.md), generated from the declarative tables.

Pure: it formats the tables into Markdown text. ``python -m autopilot.param_docs``
prints it; a test checks that the committed file matches.
"""

from __future__ import annotations

from autopilot.param_tables import SECTIONS
from autopilot.parameters import ParamSpec


def _value(v: float) -> str:
    return f"{v:g}"


def _row(spec: ParamSpec) -> str:
    if spec.values:
        allowed = ", ".join(f"{_value(v)}: {meaning}" for v, meaning in spec.values)
    else:
        allowed = f"{_value(spec.min)} … {_value(spec.max)}"
    units = spec.units or ""
    return (
        f"| `{spec.name}` | {spec.type.value} | {_value(spec.default)} | {units} | "
        f"{allowed} | {spec.description} |"
    )


def markdown() -> str:
    lines = [
        "# Parameters",
        "",
        "Generated from the tables `autopilot/param_tables.py` assembles, by",
        "`python -m autopilot.param_docs`; do not edit by hand. Names follow",
        "ArduPilot Rover's where the meaning is the same. A value out of range, or",
        "not one of a parameter's listed values, is refused and the old value kept.",
    ]
    for title, table in SECTIONS:
        lines += [
            "",
            f"## {title}",
            "",
            "| name | type | default | units | range or values | description |",
            "|---|---|---|---|---|---|",
        ]
        lines += [_row(spec) for spec in table]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    print(markdown(), end="")
