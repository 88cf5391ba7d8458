"""The MAVLink bridge's sub-packages, and the order they import each other in."""

from __future__ import annotations

import ast
from pathlib import Path

BRIDGE = Path(__file__).resolve().parents[1] / "mavlink_bridge"

#: What each sub-package may import of the others (docs/architecture.md, the bridge).
ALLOWED = {
    "wire": set(),
    "links": {"wire"},
    "services": {"wire"},
    "board": {"wire", "links", "services"},
    "clients": {"wire", "services"},
    "node": {"wire", "links", "services", "board"},
}


def _imports(path: Path) -> set[str]:
    """The bridge's sub-packages ``path`` imports from."""
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        names = []
        if isinstance(node, ast.ImportFrom) and node.module:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        for name in names:
            parts = name.split(".")
            if parts[0] == "mavlink_bridge" and len(parts) > 1:
                found.add(parts[1])
    return found


def test_every_module_is_in_a_sub_package_that_says_its_kind() -> None:
    top = sorted(p.name for p in BRIDGE.glob("*.py") if p.name != "__init__.py")
    assert top == []
    packages = sorted(p.name for p in BRIDGE.iterdir() if (p / "__init__.py").exists())
    assert packages == sorted(ALLOWED)


def test_sub_packages_import_only_those_below_them() -> None:
    wrong = []
    for kind, allowed in ALLOWED.items():
        for path in sorted((BRIDGE / kind).glob("*.py")):
            extra = _imports(path) - allowed - {kind}
            if extra:
                wrong.append(f"{kind}/{path.name} imports {sorted(extra)}")
    assert wrong == []


def test_the_check_sees_an_import_across_the_layers(tmp_path: Path) -> None:
    module = tmp_path / "m.py"
    module.write_text("from mavlink_bridge.node import shell\nimport mavlink_bridge.wire.codec\n")
    assert _imports(module) == {"node", "wire"}
