"""The MAVLink vocabulary: ``autopilot/mavlink_enums.py`` is generated from the dialect the
message records come from, imports nothing, and no MAV_* number is typed by hand."""

from __future__ import annotations

import ast
import re
from pathlib import Path

from autopilot import mavlink_enums
from mavlink_bridge.wire import gen_enums

ROOT = Path(__file__).resolve().parent.parent
GENERATED = ROOT / "autopilot" / "mavlink_enums.py"
#: ``NAME = 123`` where NAME is a MAVLink enum entry's name (or it with a leading _).
HAND_TYPED = re.compile(r"^\s*_?(MAV_[A-Z0-9_]+)\s*(?::\s*\w+)?\s*=\s*\d+\b", re.MULTILINE)
#: MAV_ names that are not enum entries: a parameter's bit and a parameter's default.
NOT_ENUMS = {"MAV_OPTIONS_GCS_ONLY", "MAV_GCS_SYSID_DEFAULT"}


def test_the_committed_module_is_what_the_dialect_generates() -> None:
    committed = GENERATED.read_text(encoding="utf-8")
    assert committed == gen_enums.render(), f"regenerate with: {gen_enums.COMMAND}"


def test_the_values_are_the_dialects() -> None:
    from pymavlink.dialects.v20 import ardupilotmega as mav

    assert mavlink_enums.MavSeverity.WARNING == mav.MAV_SEVERITY_WARNING
    assert mavlink_enums.MavCmd.REQUEST_MESSAGE == mav.MAV_CMD_REQUEST_MESSAGE
    assert mavlink_enums.MavMissionResult.INVALID_SEQUENCE == mav.MAV_MISSION_INVALID_SEQUENCE
    assert mavlink_enums.MavModeFlag.SAFETY_ARMED == mav.MAV_MODE_FLAG_SAFETY_ARMED
    for enum in gen_enums.ENUM_NAMES:
        cls = getattr(mavlink_enums, gen_enums.class_name(enum))
        assert {int(m) for m in cls} <= set(mav.enums[enum]), enum


def test_the_generated_module_imports_nothing_heavy() -> None:
    tree = ast.parse(GENERATED.read_text(encoding="utf-8"))
    imported = {
        node.module if isinstance(node, ast.ImportFrom) else alias.name
        for node in ast.walk(tree)
        if isinstance(node, ast.Import | ast.ImportFrom)
        for alias in node.names
    }
    assert imported == {"__future__", "enum"}


def test_no_mavlink_enum_number_is_typed_by_hand() -> None:
    found = []
    for path in sorted(ROOT.glob("*/**/*.py")):
        relative = path.relative_to(ROOT)
        if relative.parts[0] in ("tests", ".git") or path == GENERATED:
            continue
        for match in HAND_TYPED.finditer(path.read_text(encoding="utf-8")):
            if match.group(1) not in NOT_ENUMS:
                found.append(f"{relative}: {match.group(0).strip()}")
    assert found == []
