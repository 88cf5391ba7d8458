"""Mission files: QGroundControl ``.plan`` (JSON) and ``QGC WPL 110`` text.

:func:`read_mission_file`, :func:`parse_plan` and :func:`parse_wpl` return a complete,
validated :class:`~autopilot.mission.Mission` or raise :class:`MissionFileError`;
:func:`write_mission_file`, :func:`format_plan` and :func:`format_wpl` write one. The
numbering, ``doJumpId`` and home are in docs/architecture.md (mission files).
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import NoReturn

from autopilot.files import FileLoadError, read_bytes
from autopilot.mavlink_enums import MavAutopilot, MavType
from autopilot.mission import (
    GLOBAL_FRAMES,
    MavCmd,
    MavFrame,
    Mission,
    MissionError,
    MissionItem,
    home_item,
    validate_item,
)
from autopilot.storage import atomic_write_text

__all__ = [
    "PLAN_SUFFIXES",
    "WPL_HEADER",
    "WPL_SUFFIXES",
    "MissionFileError",
    "format_plan",
    "format_wpl",
    "parse_plan",
    "parse_wpl",
    "read_mission_file",
    "write_mission_file",
]

WPL_HEADER = "QGC WPL 110"
PLAN_SUFFIXES = frozenset({".plan"})
WPL_SUFFIXES = frozenset({".waypoints", ".txt"})

# Values QGroundControl expects in the plan it reads back (see format_plan).
_PLAN_FILE_TYPE = "Plan"
_PLAN_VERSION = 1
_PLAN_MISSION_VERSION = 2
_PLAN_FENCE_VERSION = 2
_PLAN_RALLY_VERSION = 2
_MAV_AUTOPILOT_ARDUPILOTMEGA = MavAutopilot.ARDUPILOTMEGA
_MAV_TYPE_GROUND_ROVER = MavType.GROUND_ROVER
# Only used by QGroundControl for its time estimates: Rover's WP_SPEED default.
_PLAN_CRUISE_SPEED = 2.0
_PLAN_HOVER_SPEED = 5.0

# QGroundControl's AltMode enum. Writing the mode that matches the frame keeps
# QGroundControl from showing (and, once edited, re-framing) an absolute or
# terrain altitude as a relative one.
_ALT_MODE_RELATIVE = 1
_ALT_MODE_ABSOLUTE = 2
_ALT_MODE_TERRAIN_FRAME = 4
_ALT_MODE_BY_FRAME: dict[int, int] = {
    MavFrame.GLOBAL: _ALT_MODE_ABSOLUTE,
    MavFrame.GLOBAL_INT: _ALT_MODE_ABSOLUTE,
    MavFrame.GLOBAL_RELATIVE_ALT: _ALT_MODE_RELATIVE,
    MavFrame.GLOBAL_RELATIVE_ALT_INT: _ALT_MODE_RELATIVE,
    MavFrame.GLOBAL_TERRAIN_ALT: _ALT_MODE_TERRAIN_FRAME,
    MavFrame.GLOBAL_TERRAIN_ALT_INT: _ALT_MODE_TERRAIN_FRAME,
}

_WPL_FIELD_NAMES = (
    "seq",
    "current",
    "frame",
    "command",
    "param1",
    "param2",
    "param3",
    "param4",
    "x",
    "y",
    "z",
    "autocontinue",
)
# MAVProxy writes tabs; people editing by hand write spaces.
_WPL_SEPARATOR = re.compile(r"[ \t]+")
_WPL_BLANK = " \t\r"
# Explicit grammars: int() and float() would also take "1_000" and non-ASCII digits.
_WPL_INT = re.compile(r"[0-9]+")
_WPL_FLOAT = re.compile(
    r"[+-]?(?:(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]+)?|nan|inf|infinity)",
    re.IGNORECASE,
)
_MAX_SHOWN = 40


class MissionFileError(MissionError):
    """A mission file that cannot be read or written.

    The message names the file and, when one is at fault, the 1-based line (WPL)
    or the item index (plan; home is item 0), e.g.
    ``"route.waypoints: line 5: expected 12 tab-separated fields, got 9"``.
    The parts are kept as attributes for callers that present them differently.
    """

    def __init__(
        self, source: str, detail: str, line: int | None = None, item: int | None = None
    ) -> None:
        if line is not None:
            place = f"{source}: line {line}"
        elif item is not None:
            place = f"{source}: item {item}"
        else:
            place = source
        super().__init__(f"{place}: {detail}")
        self.source = source
        self.detail = detail
        self.line = line
        self.item = item

    def __reduce__(self) -> tuple[type[MissionFileError], tuple[str, str, int | None, int | None]]:
        # The default would call __init__ with the formatted message alone.
        return (type(self), (self.source, self.detail, self.line, self.item))


class _ParseError(Exception):
    """A problem found by the parsers before they know the file's name."""

    def __init__(self, detail: str, *, line: int | None = None, item: int | None = None) -> None:
        super().__init__(detail)
        self.detail = detail
        self.line = line
        self.item = item


def _fail(detail: str, *, line: int | None = None, item: int | None = None) -> NoReturn:
    raise _ParseError(detail, line=line, item=item)


def _parsing(parse: Callable[[str], Mission], text: str, source: str) -> Mission:
    try:
        return parse(text)
    except _ParseError as fault:
        # A fault raised while handling a lower-level error (JSON, MissionError)
        # carries it as its context; keep it as the cause for tracebacks.
        raise MissionFileError(source, fault.detail, fault.line, fault.item) from fault.__context__


def _shown(value: str) -> str:
    return repr(value if len(value) <= _MAX_SHOWN else value[:_MAX_SHOWN] + "...")


# --------------------------------------------------------------------------
# QGroundControl .plan


class _NotJson:
    """A NaN/Infinity token: Python's json takes them, JSON (and QGroundControl) does not."""

    def __init__(self, token: str) -> None:
        self.token = token


def _describe(value: object) -> str:
    if isinstance(value, _NotJson):
        return f"{value.token} (not JSON; QGroundControl writes null)"
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, str):
        return f"the string {_shown(value)}"
    if isinstance(value, list):
        return "an array"
    return "an object"


def _json_number(value: object) -> float | None:
    """``value`` as a float if it is a JSON number, else None."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    try:
        return float(value)
    except OverflowError:
        # An integer too large for a float; validation reports it as infinite.
        return math.inf


def _json_integer(value: object) -> int | None:
    """``value`` if it is a JSON number with an integral value, else None."""
    if isinstance(value, bool):
        return None
    if isinstance(value, int):
        return value
    if isinstance(value, float) and value.is_integer():
        return int(value)
    return None


def _member(
    container: dict[str, object], key: str, where: str, *, item: int | None = None
) -> object:
    if key not in container:
        _fail(f"{where}{key} is missing", item=item)
    return container[key]


def _object(value: object, what: str, *, item: int | None = None) -> dict[str, object]:
    if not isinstance(value, dict):
        _fail(f"{what} must be a JSON object, got {_describe(value)}", item=item)
    return value


def _require_integer(
    container: dict[str, object], key: str, where: str, *, item: int | None = None
) -> int:
    value = _member(container, key, where, item=item)
    number = _json_integer(value)
    if number is None:
        _fail(f"{where}{key} must be a whole number, got {_describe(value)}", item=item)
    return number


def _require_version(container: dict[str, object], where: str, expected: int) -> None:
    version = _require_integer(container, "version", where)
    if version != expected:
        _fail(f"{where}version is {version}, only version {expected} is supported")


def parse_plan(text: str, source: str) -> Mission:
    """Read a QGroundControl ``.plan`` (fileType Plan, version 1, mission version 2).

    ``source`` names the file in error messages. Raises :class:`MissionFileError`.
    """
    return _parsing(_parse_plan, text, source)


def _parse_plan(text: str) -> Mission:
    try:
        document: object = json.loads(text, parse_constant=_NotJson)
    except json.JSONDecodeError as exc:
        _fail(f"not JSON: {exc.msg} (column {exc.colno})", line=exc.lineno)
    except RecursionError:
        _fail("not a plan: JSON nested too deeply")
    plan = _object(document, "the top level")
    file_type = _member(plan, "fileType", "")
    if file_type != _PLAN_FILE_TYPE:
        _fail(f"fileType is {_describe(file_type)}, expected {_PLAN_FILE_TYPE!r}")
    _require_version(plan, "", _PLAN_VERSION)
    mission = _object(_member(plan, "mission", ""), "mission")
    _require_version(mission, "mission.", _PLAN_MISSION_VERSION)
    raw_items = _member(mission, "items", "mission.")
    if not isinstance(raw_items, list):
        _fail(f"mission.items must be an array, got {_describe(raw_items)}")

    items: list[MissionItem] = []
    jump_ids: dict[int, int] = {}
    for index, raw in enumerate(raw_items, start=1):
        item, jump_id = _plan_item(raw, index)
        if jump_id is not None:
            if jump_id in jump_ids:
                _fail(f"doJumpId {jump_id} is also used by item {jump_ids[jump_id]}", item=index)
            jump_ids[jump_id] = index
        items.append(item)
    items = [_resolve_jump(item, index, jump_ids) for index, item in enumerate(items, start=1)]
    for index, item in enumerate(items, start=1):
        try:
            validate_item(item, index)
        except MissionError as exc:
            _fail(exc.detail, item=index)

    if "plannedHomePosition" in mission:
        home = _planned_home(mission["plannedHomePosition"])
        home_origin = "plannedHomePosition"
    else:
        # Files written by hand or by other tools may leave home out; the
        # first place the rover is sent to is the best stand-in.
        first = next((index for index, item in enumerate(items, 1) if item.has_position), None)
        if first is None:
            _fail("no plannedHomePosition and no item with a position to take home from")
        source_item = items[first - 1]
        home = home_item(source_item.x, source_item.y, source_item.z)
        home_origin = f"home taken from item {first}"
    try:
        return Mission.from_items((home, *items))
    except MissionError as exc:
        at, detail = exc.index, exc.detail
        if at == 0:
            detail = f"{home_origin}: {detail}"
        _fail(detail, item=at)


def _plan_item(raw: object, index: int) -> tuple[MissionItem, int | None]:
    """One entry of mission.items as an item (DO_JUMP still by doJumpId) and its doJumpId."""
    entry = _object(raw, "a mission item", item=index)
    kind = _member(entry, "type", "", item=index)
    if kind == "ComplexItem":
        name = entry.get("complexItemType")
        label = _shown(name) if isinstance(name, str) else "without complexItemType"
        _fail(
            f"complex item {label} is not supported "
            "(upload it from QGroundControl, which sends it as simple items)",
            item=index,
        )
    if kind != "SimpleItem":
        _fail(f"unknown item type {_describe(kind)}", item=index)
    command = _require_integer(entry, "command", "", item=index)
    frame = _require_integer(entry, "frame", "", item=index)
    autocontinue = _member(entry, "autoContinue", "", item=index)
    if not isinstance(autocontinue, bool):
        _fail(f"autoContinue must be true or false, got {_describe(autocontinue)}", item=index)
    jump_id: int | None = None
    if "doJumpId" in entry:
        jump_id = _require_integer(entry, "doJumpId", "", item=index)
    params = _member(entry, "params", "", item=index)
    if not isinstance(params, list) or len(params) != 7:
        shape = f"{len(params)} entries" if isinstance(params, list) else _describe(params)
        _fail(f"params must be an array of 7 numbers or nulls, got {shape}", item=index)
    values: list[float | None] = []
    for position, value in enumerate(params):
        number = _json_number(value)
        if number is None and value is not None:
            _fail(
                f"params[{position}] must be a number or null, got {_describe(value)}", item=index
            )
        values.append(number)
    p1, p2, p3, p4, x, y, z = (math.nan if v is None else v for v in values)
    item = MissionItem(
        command=command,
        frame=frame,
        param1=p1,
        param2=p2,
        param3=p3,
        param4=p4,
        x=x,
        y=y,
        z=z,
        autocontinue=autocontinue,
    )
    if not item.has_position:
        lat, lon, alt = (0.0 if v is None else v for v in values[4:])
        item = replace(item, x=lat, y=lon, z=alt)
    return item, jump_id


def _resolve_jump(item: MissionItem, index: int, jump_ids: dict[int, int]) -> MissionItem:
    if item.command != MavCmd.DO_JUMP:
        return item
    target = item.param1
    key = int(target) if math.isfinite(target) and target.is_integer() else None
    if key is None or key not in jump_ids:
        shown = "null" if math.isnan(target) else repr(target)
        _fail(f"DO_JUMP target doJumpId {shown} is not in the mission", item=index)
    return replace(item, param1=float(jump_ids[key]))


def _planned_home(value: object) -> MissionItem:
    if not isinstance(value, list) or len(value) != 3:
        got = f"{len(value)} entries" if isinstance(value, list) else _describe(value)
        _fail(f"plannedHomePosition must be [latitude, longitude, altitude], got {got}", item=0)
    numbers: list[float] = []
    for position, entry in enumerate(value):
        number = _json_number(entry)
        if number is None:
            _fail(
                f"plannedHomePosition[{position}] must be a number, got {_describe(entry)}",
                item=0,
            )
        numbers.append(number)
    return home_item(*numbers)


def format_plan(mission: Mission) -> str:
    """The mission as a QGroundControl ``.plan`` for an ArduPilot rover.

    Raises :class:`MissionError` if there is no home (empty mission) or item 0
    has no global position to write as ``plannedHomePosition``.
    """
    home = mission.home
    if home is None:
        raise MissionError("an empty mission has no home to write as plannedHomePosition")
    if home.frame not in GLOBAL_FRAMES or not all(
        math.isfinite(v) for v in (home.x, home.y, home.z)
    ):
        raise MissionError("item 0: home has no global position to write as plannedHomePosition")
    document = {
        "fileType": _PLAN_FILE_TYPE,
        "geoFence": {"circles": [], "polygons": [], "version": _PLAN_FENCE_VERSION},
        "groundStation": "QGroundControl",
        "mission": {
            "cruiseSpeed": _PLAN_CRUISE_SPEED,
            "firmwareType": _MAV_AUTOPILOT_ARDUPILOTMEGA,
            "hoverSpeed": _PLAN_HOVER_SPEED,
            "items": [_plan_entry(item, index) for index, item in enumerate(mission.items[1:], 1)],
            "plannedHomePosition": [float(home.x), float(home.y), float(home.z)],
            "vehicleType": _MAV_TYPE_GROUND_ROVER,
            "version": _PLAN_MISSION_VERSION,
        },
        "rallyPoints": {"points": [], "version": _PLAN_RALLY_VERSION},
        "version": _PLAN_VERSION,
    }
    # Sorted keys and 4-space indent are what QGroundControl writes, so the
    # two tools' files diff cleanly; allow_nan=False guards the null rule.
    return json.dumps(document, indent=4, sort_keys=True, allow_nan=False) + "\n"


def _plan_entry(item: MissionItem, index: int) -> dict[str, object]:
    params = (item.param1, item.param2, item.param3, item.param4, item.x, item.y, item.z)
    return {
        "AMSLAltAboveTerrain": None,
        "Altitude": _nullable(item.z),
        "AltitudeMode": _ALT_MODE_BY_FRAME.get(item.frame, _ALT_MODE_RELATIVE),
        "autoContinue": bool(item.autocontinue),
        "command": int(item.command),
        "doJumpId": index,
        "frame": int(item.frame),
        "params": [_nullable(v) for v in params],
        "type": "SimpleItem",
    }


def _nullable(value: float) -> float | None:
    return None if math.isnan(value) else float(value)


# --------------------------------------------------------------------------
# QGC WPL 110


def parse_wpl(text: str, source: str) -> Mission:
    """Read ``QGC WPL 110`` text (MAVProxy, Mission Planner, QGroundControl).

    ``source`` names the file in error messages. Raises :class:`MissionFileError`.
    """
    return _parsing(_parse_wpl, text, source)


def _parse_wpl(text: str) -> Mission:
    lines = text.split("\n")
    header = lines[0].rstrip()
    if header != WPL_HEADER:
        if header.startswith("QGC WPL"):
            _fail(f"unsupported version {_shown(header)}, only {WPL_HEADER!r} is read", line=1)
        _fail(f"expected the header {WPL_HEADER!r}, got {_shown(header)}", line=1)
    body = lines[1:]
    while body and not body[-1].strip(_WPL_BLANK):
        body.pop()
    items: list[MissionItem] = []
    for number, raw in enumerate(body, start=2):
        item = _wpl_item(raw, number, expected_seq=len(items))
        try:
            validate_item(item, len(items))
        except MissionError as exc:
            _fail(str(exc), line=number)
        items.append(item)
    try:
        return Mission.from_items(items)
    except MissionError as exc:
        index = exc.index
        _fail(str(exc), line=None if index is None else index + 2)


def _wpl_item(raw: str, number: int, *, expected_seq: int) -> MissionItem:
    line = raw.strip(_WPL_BLANK)
    if not line:
        _fail("blank line before the end of the file", line=number)
    fields = _WPL_SEPARATOR.split(line)
    if len(fields) != len(_WPL_FIELD_NAMES):
        _fail(
            f"expected {len(_WPL_FIELD_NAMES)} tab-separated fields, got {len(fields)}",
            line=number,
        )
    seq, current, frame, command = (_wpl_int(fields, column, number) for column in range(4))
    p1, p2, p3, p4, x, y, z = (_wpl_float(fields, column, number) for column in range(4, 11))
    autocontinue = _wpl_int(fields, 11, number)
    if seq != expected_seq:
        _fail(f"sequence number {seq}, expected {expected_seq}", line=number)
    for column, flag in ((1, current), (11, autocontinue)):
        if flag not in (0, 1):
            _fail(f"field {column + 1} ({_WPL_FIELD_NAMES[column]}) must be 0 or 1", line=number)
    return MissionItem(
        command=command,
        frame=frame,
        param1=p1,
        param2=p2,
        param3=p3,
        param4=p4,
        x=x,
        y=y,
        z=z,
        autocontinue=autocontinue == 1,
    )


def _wpl_int(fields: Sequence[str], column: int, number: int) -> int:
    text = fields[column]
    if _WPL_INT.fullmatch(text):
        try:
            return int(text)
        except ValueError:
            pass  # more digits than int() accepts
    _fail(
        f"field {column + 1} ({_WPL_FIELD_NAMES[column]}) must be a whole number, "
        f"got {_shown(text)}",
        line=number,
    )


def _wpl_float(fields: Sequence[str], column: int, number: int) -> float:
    text = fields[column]
    if not _WPL_FLOAT.fullmatch(text):
        _fail(
            f"field {column + 1} ({_WPL_FIELD_NAMES[column]}) is not a number: {_shown(text)}",
            line=number,
        )
    return float(text)


def format_wpl(mission: Mission) -> str:
    """The mission as ``QGC WPL 110`` text; every number reads back exactly."""
    lines = [WPL_HEADER]
    for index, item in enumerate(mission.items):
        params = (item.param1, item.param2, item.param3, item.param4, item.x, item.y, item.z)
        fields = (
            str(index),
            # MAVProxy and QGroundControl mark home as the current item.
            "1" if index == 0 else "0",
            str(int(item.frame)),
            str(int(item.command)),
            *(repr(float(v)) for v in params),
            "1" if item.autocontinue else "0",
        )
        lines.append("\t".join(fields))
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------
# Files


def read_mission_file(path: Path) -> Mission:
    """Read a ``.plan`` or ``QGC WPL 110`` file, recognised by content, else by suffix.

    Raises :class:`MissionFileError` for anything wrong, including a file that
    cannot be read or is not UTF-8.
    """
    source = str(path)
    try:  # a regular file of at most LIMITS["mission"]: never /dev/zero or a FIFO
        data = read_bytes(path, "mission")
    except FileLoadError as exc:
        raise MissionFileError(source, exc.reason) from None
    # Windows editors like to start UTF-8 files with a byte order mark.
    data = data.removeprefix(b"\xef\xbb\xbf")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        bad = data[exc.start]
        raise MissionFileError(source, f"not UTF-8 text (byte 0x{bad:02x})", line) from exc
    parse = _parser_for(text, path)
    if parse is None:
        raise MissionFileError(
            source,
            f"not a mission file: neither {WPL_HEADER!r} nor a QGroundControl plan, "
            "and the name does not end in .plan, .waypoints or .txt",
            1,
        )
    return parse(text, source)


def _parser_for(text: str, path: Path) -> Callable[[str, str], Mission] | None:
    # "QGC WPL" rather than the full header so that other versions reach
    # parse_wpl and get its precise message.
    if text.startswith("QGC WPL"):
        return parse_wpl
    if text.lstrip().startswith("{"):
        return parse_plan
    suffix = path.suffix.lower()
    if suffix in PLAN_SUFFIXES:
        return parse_plan
    if suffix in WPL_SUFFIXES:
        return parse_wpl
    return None


def write_mission_file(path: Path, mission: Mission) -> None:
    """Write ``mission`` atomically, as a plan for ``.plan``, as WPL for ``.waypoints``/``.txt``.

    Raises :class:`MissionFileError` (and leaves any existing file untouched) if
    the suffix is unknown, the mission cannot be written in that format, or
    the file system refuses.
    """
    source = str(path)
    suffix = path.suffix.lower()
    if suffix in PLAN_SUFFIXES:
        formatter = format_plan
    elif suffix in WPL_SUFFIXES:
        formatter = format_wpl
    else:
        raise MissionFileError(
            source, f"unknown mission file suffix {suffix!r}: use .plan, .waypoints or .txt"
        )
    try:
        text = formatter(mission)
    except MissionError as exc:
        index, detail = exc.index, exc.detail
        raise MissionFileError(source, detail, item=index) from exc
    try:
        atomic_write_text(path, text)
    except OSError as exc:
        raise MissionFileError(source, f"cannot write: {exc.strerror or exc}") from exc
