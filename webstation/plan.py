"""The page's mission editor list to and from a :class:`~autopilot.mission.Mission`.

:func:`mission_from_editor` turns the editor's rows (waypoints with an optional speed,
rtl, jump, raw items) into a mission with home at item 0; :func:`editor_from_mission`
does the reverse and returns home apart. Pure: no I/O.

See docs/web.md, "How it works" (``plan.py``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from autopilot.mavlink_enums import MavMissionType
from autopilot.mission import MavCmd, MavFrame, Mission, MissionError, MissionItem, home_item

__all__ = [
    "EditorError",
    "editor_from_mission",
    "editor_from_plan",
    "mission_from_editor",
    "plan_from_editor",
]

_GROUND_SPEED = 1.0
_THROTTLE_UNCHANGED = -1.0
_MAX_ROWS = 1000
_ROW_KINDS = ("waypoint", "rtl", "jump", "raw")


class EditorError(ValueError):
    """A row of the editor that cannot become a mission item (names the row)."""


def _number(row: dict[str, Any], key: str, index: int, default: float | None = None) -> float:
    value = row.get(key, default)
    if value is None and default is not None:
        value = default
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise EditorError(f"row {index}: {key} must be a number, not {value!r}")
    return float(value)


def mission_from_editor(
    rows: list[dict[str, Any]], home: tuple[float, float, float] | None
) -> Mission:
    """The mission for ``rows`` with ``home`` (lat, lon, alt) as item 0.

    Without a home (the vehicle has not said where it is) the first position stands in;
    a vehicle fills its home slot itself, whatever is uploaded there.
    """
    if not isinstance(rows, list) or len(rows) > _MAX_ROWS:
        raise EditorError(f"the plan must be a list of at most {_MAX_ROWS} rows")
    row_item: list[int] = []  # row number (from 1) - 1 -> its first item's index
    items: list[MissionItem] = []
    pending_jumps: list[tuple[int, int, int, float]] = []  # item slot, row, target, repeat
    next_index = 1
    for number, row in enumerate(rows, start=1):
        if not isinstance(row, dict) or row.get("kind") not in _ROW_KINDS:
            raise EditorError(f"row {number}: kind must be one of {', '.join(_ROW_KINDS)}")
        kind = row["kind"]
        speed = row.get("speed_mps")
        row_item.append(next_index)
        if kind == "waypoint" and speed is not None:
            mps = _number(row, "speed_mps", number)
            if mps <= 0:
                raise EditorError(f"row {number}: speed must be positive, not {mps:g}")
            items.append(
                MissionItem(
                    command=MavCmd.DO_CHANGE_SPEED,
                    frame=MavFrame.MISSION,
                    param1=_GROUND_SPEED,
                    param2=mps,
                    param3=_THROTTLE_UNCHANGED,
                )
            )
            next_index += 1
        if kind == "waypoint":
            items.append(
                MissionItem(
                    command=MavCmd.NAV_WAYPOINT,
                    frame=MavFrame.GLOBAL_RELATIVE_ALT,
                    param1=_number(row, "hold_s", number, 0.0),
                    param2=_number(row, "radius_m", number, 0.0),
                    x=_number(row, "lat", number),
                    y=_number(row, "lon", number),
                    z=_number(row, "alt_m", number, 0.0),
                )
            )
        elif kind == "rtl":
            items.append(MissionItem(command=MavCmd.NAV_RETURN_TO_LAUNCH, frame=MavFrame.MISSION))
        elif kind == "jump":
            target = int(_number(row, "target", number))
            repeat = _number(row, "repeat", number, 1.0)
            pending_jumps.append((len(items), number, target, repeat))
            items.append(MissionItem(command=MavCmd.DO_JUMP, frame=MavFrame.MISSION))
        else:
            items.append(_raw_item(row, number, frame=MavFrame.MISSION, autocontinue=True))
        next_index += 1
    for slot, number, target, repeat in pending_jumps:
        if not 1 <= target <= len(rows):
            raise EditorError(f"row {number}: jump target {target} is not a row")
        items[slot] = MissionItem(
            command=MavCmd.DO_JUMP,
            frame=MavFrame.MISSION,
            param1=float(row_item[target - 1]),
            param2=repeat,
        )
    if home is None:
        first = next((i for i in items if i.has_position), None)
        on_earth = first is not None and abs(first.x) <= 90 and abs(first.y) <= 180
        home = (first.x, first.y, 0.0) if first is not None and on_earth else (0.0, 0.0, 0.0)
    try:
        return Mission.from_items([home_item(*home), *items])
    except MissionError as error:
        raise EditorError(_row_error(error, row_item)) from error


def _row_error(error: MissionError, row_item: list[int]) -> str:
    """The fault of item ``error.index`` named by its row (the last row starting at or
    before it)."""
    if error.index is None or error.index < 1:
        return str(error)
    row = max(number for number, first in enumerate(row_item, start=1) if first <= error.index)
    return f"row {row}: {error.detail}"


def editor_from_mission(mission: Mission) -> dict[str, Any]:
    """``{"home": {...} | None, "rows": [...]}`` for a mission whose item 0 is home."""
    items = mission.items
    home = items[0] if items else None
    rows: list[dict[str, Any]] = []
    item_row: dict[int, int] = {}  # item index -> row number (from 1)
    jumps: list[tuple[int, float]] = []  # row slot, item index targeted
    index = 1
    while index < len(items):
        item = items[index]
        following = items[index + 1] if index + 1 < len(items) else None
        if (
            item.command == MavCmd.DO_CHANGE_SPEED
            and item.param2 > 0
            and following is not None
            and following.command == MavCmd.NAV_WAYPOINT
        ):
            item_row[index] = len(rows) + 1
            item_row[index + 1] = len(rows) + 1
            rows.append(_waypoint_row(following, item.param2))
            index += 2
            continue
        item_row[index] = len(rows) + 1
        if item.command == MavCmd.NAV_WAYPOINT:
            rows.append(_waypoint_row(item, None))
        elif item.command == MavCmd.NAV_RETURN_TO_LAUNCH:
            rows.append({"kind": "rtl"})
        elif item.command == MavCmd.DO_JUMP:
            jumps.append((len(rows), item.param1))
            rows.append({"kind": "jump", "target": 0, "repeat": item.param2})
        else:
            rows.append(_raw_row(item, item.has_position))
        index += 1
    for slot, target in jumps:
        rows[slot]["target"] = item_row.get(int(target), 0)
    home_json = None
    if home is not None:
        home_json = {"lat": home.x, "lon": home.y, "alt_m": home.z}
    return {"home": home_json, "rows": [_json_safe(r) for r in rows]}


def _waypoint_row(item: MissionItem, speed_mps: float | None) -> dict[str, Any]:
    return {
        "kind": "waypoint",
        "lat": item.x,
        "lon": item.y,
        "alt_m": item.z,
        "hold_s": item.param1,
        "radius_m": item.param2,
        "speed_mps": speed_mps,
    }


def _raw_item(row: dict[str, Any], number: int, *, frame: int, autocontinue: bool) -> MissionItem:
    """A *raw* row as the item it came from (``frame`` and ``autocontinue``: when the
    row has none)."""
    return MissionItem(
        command=int(_number(row, "command", number)),
        frame=int(_number(row, "frame", number, float(frame))),
        param1=_number(row, "p1", number, 0.0),
        param2=_number(row, "p2", number, 0.0),
        param3=_number(row, "p3", number, 0.0),
        param4=_number(row, "p4", number, 0.0),
        x=_number(row, "lat", number, 0.0),
        y=_number(row, "lon", number, 0.0),
        z=_number(row, "alt_m", number, 0.0),
        autocontinue=bool(row.get("autocontinue", autocontinue)),
    )


def _raw_row(item: MissionItem, has_position: bool) -> dict[str, Any]:
    """An item the editor does not edit, kept as it came (``has_position``: the page
    draws it on the map)."""
    return {
        "kind": "raw",
        "command": item.command,
        "frame": item.frame,
        "p1": item.param1,
        "p2": item.param2,
        "p3": item.param3,
        "p4": item.param4,
        "lat": item.x,
        "lon": item.y,
        "alt_m": item.z,
        "autocontinue": item.autocontinue,
        "has_position": has_position,
    }


def _json_safe(row: dict[str, Any]) -> dict[str, Any]:
    """NaN (an unset param) as None: JSON has no NaN."""
    return {
        k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in row.items()
    }


# -- fence and rally plans ------------------------------------------------------------

_FENCE = MavMissionType.FENCE


@dataclass(frozen=True, slots=True, kw_only=True)
class _PointKind:
    """The one kind of point the editor edits in a fence or rally plan."""

    row: str  # the row's kind
    command: int
    frame: int


#: By plan type: a fence's inclusion polygon vertices, rally points.
_POINTS = {
    1: _PointKind(
        row="vertex", command=MavCmd.NAV_FENCE_POLYGON_VERTEX_INCLUSION, frame=MavFrame.GLOBAL
    ),
    2: _PointKind(row="rally", command=MavCmd.NAV_RALLY_POINT, frame=MavFrame.GLOBAL_RELATIVE_ALT),
}


def plan_from_editor(rows: list[dict[str, Any]], plan: int) -> Mission:
    """A fence (``plan`` 1) or rally (2) list from the editor's rows (no home slot).

    Fence: consecutive *vertex* rows are one inclusion polygon (each vertex's param1 the
    polygon's vertex count, as MAVLink numbers them); *raw* rows (exclusion polygons,
    circles, the return point, as downloaded) go back unchanged. Rally: one
    NAV_RALLY_POINT per *rally* row.
    """
    point = _POINTS[plan]
    kinds = (point.row, "raw")
    if not isinstance(rows, list) or len(rows) > _MAX_ROWS:
        raise EditorError(f"the plan must be a list of at most {_MAX_ROWS} rows")
    items: list[MissionItem] = []
    polygon: list[MissionItem] = []

    def close_polygon() -> None:
        if polygon and len(polygon) < 3:
            raise EditorError(f"a fence polygon needs 3 vertices or more, not {len(polygon)}")
        count = float(len(polygon))
        items.extend(MissionItem(**{**_fields(v), "param1": count}) for v in polygon)
        polygon.clear()

    for number, row in enumerate(rows, start=1):
        if not isinstance(row, dict) or row.get("kind") not in kinds:
            raise EditorError(f"row {number}: kind must be one of {', '.join(kinds)}")
        if row["kind"] == "raw":
            close_polygon()
            items.append(_raw_item(row, number, frame=MavFrame.GLOBAL, autocontinue=False))
            continue
        item = MissionItem(
            command=point.command,
            frame=point.frame,
            autocontinue=False,
            x=_number(row, "lat", number),
            y=_number(row, "lon", number),
        )
        (polygon if plan == _FENCE else items).append(item)
    close_polygon()
    try:
        return Mission.from_items(items)
    except MissionError as error:
        raise EditorError(str(error).replace("item ", "row ", 1)) from error


def _fields(item: MissionItem) -> dict[str, Any]:
    return {name: getattr(item, name) for name in MissionItem.__dataclass_fields__}


def editor_from_plan(mission: Mission, plan: int) -> dict[str, Any]:
    """Rows for a downloaded fence (``plan`` 1) or rally (2) list: inclusion polygon
    vertices and rally points editable, anything else kept as *raw* rows."""
    point = _POINTS[plan]
    rows = [
        {"kind": point.row, "lat": item.x, "lon": item.y}
        if item.command == point.command
        else _raw_row(item, True)  # every fence and rally item has a position
        for item in mission.items
    ]
    return {"home": None, "rows": [_json_safe(r) for r in rows]}
