"""The telemetry's three modules import downwards only: scheduler, encoders, snapshot.

Read from the sources (every import statement, at any depth, ``TYPE_CHECKING`` blocks
included) and closed over the project's own modules: what the snapshot module reaches
holds neither the encoders nor the scheduler, what the encoders reach does not hold the
scheduler, so no import cycle runs through them.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("autopilot", "mavlink_bridge")
SNAPSHOT = "mavlink_bridge.services.telemetry_snapshot"
MESSAGES = "mavlink_bridge.services.telemetry_messages"
SERVICE = "mavlink_bridge.services.telemetry_service"


def source_of(module: str) -> Path | None:
    """The file of one of the project's modules (None: not one)."""
    if module.split(".")[0] not in PACKAGES:
        return None
    base = ROOT.joinpath(*module.split("."))
    for path in (base.with_suffix(".py"), base / "__init__.py"):
        if path.is_file():
            return path
    return None


def imports_of(module: str) -> set[str]:
    path = source_of(module)
    assert path is not None, module
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            # ``from package import module`` names a module too.
            names = [node.module, *(f"{node.module}.{alias.name}" for alias in node.names)]
        else:
            continue
        found.update(name for name in names if source_of(name) is not None)
    return found


def reach(module: str) -> set[str]:
    """Every project module ``module`` imports, directly or through others."""
    seen: set[str] = set()
    todo = [module]
    while todo:
        for name in imports_of(todo.pop()):
            if name not in seen:
                seen.add(name)
                todo.append(name)
    return seen


def test_the_snapshot_imports_neither_the_encoders_nor_the_scheduler() -> None:
    reached = reach(SNAPSHOT)
    assert "autopilot.estimator" in reached  # the reader sees its imports
    assert {MESSAGES, SERVICE}.isdisjoint(reached)
    assert SNAPSHOT not in reached


def test_the_encoders_import_the_snapshot_and_not_the_scheduler() -> None:
    reached = reach(MESSAGES)
    assert SNAPSHOT in reached
    assert SERVICE not in reached and MESSAGES not in reached


def test_the_scheduler_builds_with_the_encoders_and_nothing_imports_it_back() -> None:
    reached = reach(SERVICE)
    assert {MESSAGES, SNAPSHOT} <= reached
    assert SERVICE not in reached
