"""Mission items and the mission list.

:class:`MissionItem` and :class:`Mission` (item 0 the home slot) speak MAVLink's own
command and frame numbers (:class:`MavCmd`, :class:`MavFrame`); :func:`validate_item`
is the one validation every stored item passes, raising :class:`MissionError`. See
docs/architecture.md (mission items).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, replace
from enum import IntEnum

from autopilot import mavlink_enums as mav


class MavCmd(IntEnum):
    """The MAV_CMD numbers this autopilot knows (of :class:`autopilot.mavlink_enums.MavCmd`)."""

    NAV_WAYPOINT = mav.MavCmd.NAV_WAYPOINT
    NAV_LOITER_UNLIM = mav.MavCmd.NAV_LOITER_UNLIM
    NAV_LOITER_TURNS = mav.MavCmd.NAV_LOITER_TURNS
    NAV_LOITER_TIME = mav.MavCmd.NAV_LOITER_TIME
    NAV_RETURN_TO_LAUNCH = mav.MavCmd.NAV_RETURN_TO_LAUNCH
    NAV_DELAY = mav.MavCmd.NAV_DELAY
    CONDITION_DELAY = mav.MavCmd.CONDITION_DELAY
    CONDITION_DISTANCE = mav.MavCmd.CONDITION_DISTANCE
    CONDITION_YAW = mav.MavCmd.CONDITION_YAW
    DO_SET_MODE = mav.MavCmd.DO_SET_MODE
    DO_JUMP = mav.MavCmd.DO_JUMP
    DO_CHANGE_SPEED = mav.MavCmd.DO_CHANGE_SPEED
    DO_SET_HOME = mav.MavCmd.DO_SET_HOME
    DO_SET_RELAY = mav.MavCmd.DO_SET_RELAY
    DO_SET_SERVO = mav.MavCmd.DO_SET_SERVO
    NAV_FENCE_RETURN_POINT = mav.MavCmd.NAV_FENCE_RETURN_POINT
    NAV_FENCE_POLYGON_VERTEX_INCLUSION = mav.MavCmd.NAV_FENCE_POLYGON_VERTEX_INCLUSION
    NAV_FENCE_POLYGON_VERTEX_EXCLUSION = mav.MavCmd.NAV_FENCE_POLYGON_VERTEX_EXCLUSION
    NAV_FENCE_CIRCLE_INCLUSION = mav.MavCmd.NAV_FENCE_CIRCLE_INCLUSION
    NAV_FENCE_CIRCLE_EXCLUSION = mav.MavCmd.NAV_FENCE_CIRCLE_EXCLUSION
    NAV_RALLY_POINT = mav.MavCmd.NAV_RALLY_POINT


class MavFrame(IntEnum):
    """MAV_FRAME numbers accepted for mission items (of the generated ``MavFrame``)."""

    GLOBAL = mav.MavFrame.GLOBAL
    MISSION = mav.MavFrame.MISSION
    GLOBAL_RELATIVE_ALT = mav.MavFrame.GLOBAL_RELATIVE_ALT
    GLOBAL_INT = mav.MavFrame.GLOBAL_INT
    GLOBAL_RELATIVE_ALT_INT = mav.MavFrame.GLOBAL_RELATIVE_ALT_INT
    GLOBAL_TERRAIN_ALT = mav.MavFrame.GLOBAL_TERRAIN_ALT
    GLOBAL_TERRAIN_ALT_INT = mav.MavFrame.GLOBAL_TERRAIN_ALT_INT


GLOBAL_FRAMES = frozenset(
    {
        MavFrame.GLOBAL,
        MavFrame.GLOBAL_RELATIVE_ALT,
        MavFrame.GLOBAL_INT,
        MavFrame.GLOBAL_RELATIVE_ALT_INT,
        MavFrame.GLOBAL_TERRAIN_ALT,
        MavFrame.GLOBAL_TERRAIN_ALT_INT,
    }
)

#: Commands below this number are navigation commands (MAVLink's own split).
NAV_CMD_LAST = 95
#: Commands that need a position from x/y (besides DO_SET_HOME with p1 == 0).
POSITION_COMMANDS = frozenset(
    {
        MavCmd.NAV_WAYPOINT,
        MavCmd.NAV_LOITER_UNLIM,
        MavCmd.NAV_LOITER_TURNS,
        MavCmd.NAV_LOITER_TIME,
    }
)


class MissionError(ValueError):
    """A mission item or list that cannot be stored; the message says which and why.

    ``index`` is the offending item's position in the list (``None`` when the
    fault is not one item's), ``detail`` the reason without the position, and
    ``field`` what is at fault: ``"frame"``, ``"command"``, ``"position"``,
    ``"param1"`` … ``"param4"``, or ``None`` (wire protocols map it to their
    result codes without reading the words).
    """

    def __init__(self, detail: str, index: int | None = None, field: str | None = None) -> None:
        super().__init__(detail if index is None else f"item {index}: {detail}")
        self.detail = detail
        self.index = index
        self.field = field


@dataclass(frozen=True, slots=True, kw_only=True)
class MissionItem:
    """One mission item, as MAVLink's MISSION_ITEM_INT describes it.

    Attributes
    ----------
    command : int
        MAV_CMD number.
    frame : int
        MAV_FRAME number.
    param1, param2, param3, param4 : float
        Command parameters, in the units MAVLink defines for ``command``.
    x, y : float
        Latitude and longitude in degrees for the global frames; raw values
        in frame 2 (MISSION).
    z : float
        Altitude in metres (kept and returned unchanged; a rover ignores it).
    autocontinue : bool
        Go on to the next item when this one completes.
    """

    command: int
    frame: int = MavFrame.GLOBAL_RELATIVE_ALT
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    autocontinue: bool = True

    @property
    def is_nav(self) -> bool:
        return self.command <= NAV_CMD_LAST

    @property
    def has_position(self) -> bool:
        if self.command in POSITION_COMMANDS:
            return True
        return self.command == MavCmd.DO_SET_HOME and self.param1 == 0


#: The number fields of an item, in MAVLink's order (param5/6/7 are x/y/z).
_FIELDS = ("param1", "param2", "param3", "param4", "x", "y", "z")
_POSITION_LABELS = {"x": "latitude", "y": "longitude", "z": "altitude"}


def validate_item(item: MissionItem, index: int) -> None:
    """Raise :class:`MissionError` naming ``index`` if ``item`` cannot be stored.

    Every refusal names the field at fault (``field``: ``param1`` … ``param4``,
    ``x``, ``y``, ``z``, ``frame``, ``command``, or ``position`` for the 0,0 point)
    and says so in its text ("latitude 91 out of range", "param2 is infinite").
    """
    frame_known = item.frame in {int(f) for f in MavFrame}
    global_frame = frame_known and MavFrame(item.frame) in GLOBAL_FRAMES
    for name in _FIELDS:
        value = getattr(item, name)
        # NaN parameters are MAVLink's "no change" marker for some commands
        # (e.g. DO_SET_HOME p4 yaw); only infinities are never meaningful.
        if math.isinf(value):
            label = _POSITION_LABELS[name] if global_frame and name in _POSITION_LABELS else name
            raise MissionError(f"{label} is infinite", index, name)
    try:
        frame = MavFrame(item.frame)
    except ValueError:
        raise MissionError(f"unsupported frame {item.frame}", index, "frame") from None
    if not 0 <= item.command <= 65535:
        raise MissionError(f"command {item.command} out of range", index, "command")
    if item.has_position or (frame in GLOBAL_FRAMES and index == 0):
        if frame not in GLOBAL_FRAMES:
            raise MissionError(f"command {item.command} needs a global frame", index, "frame")
        for name, label in _POSITION_LABELS.items():
            if math.isnan(getattr(item, name)):
                raise MissionError(f"{label} is not a number", index, name)
        if not -90.0 <= item.x <= 90.0:
            raise MissionError(f"latitude {item.x} out of range", index, "x")
        if not -180.0 <= item.y <= 180.0:
            raise MissionError(f"longitude {item.y} out of range", index, "y")
        if index > 0 and item.has_position and item.x == 0.0 and item.y == 0.0:
            raise MissionError("position 0,0 is not a waypoint", index, "position")
    if item.command == MavCmd.DO_JUMP:
        target = item.param1
        if math.isnan(target) or target != int(target) or not target >= 1:
            raise MissionError(f"DO_JUMP target {target} is not an item", index, "param1")
        if math.isnan(item.param2) or item.param2 != int(item.param2) or item.param2 < -1:
            raise MissionError(f"DO_JUMP repeat count {item.param2} is invalid", index, "param2")
    if (
        item.command in POSITION_COMMANDS
        and item.command != MavCmd.NAV_LOITER_UNLIM
        and (math.isnan(item.param1) or item.param1 < 0)
    ):
        raise MissionError(f"negative or missing time {item.param1}", index, "param1")


def check_speeds(mission: Mission, top_mps: float) -> None:
    """Raise :class:`MissionError` for a DO_CHANGE_SPEED the vehicle cannot drive.

    Its speed (param2) must be a number no higher than ``top_mps`` (the frame's top
    speed); zero or negative means "no change" (MAVLink's -1), as ArduPilot reads it.
    A speed of 1e30 would otherwise be announced and driven as "top speed".
    """
    for index, item in enumerate(mission.items):
        if index == 0 or item.command != MavCmd.DO_CHANGE_SPEED:
            continue
        speed = item.param2
        if math.isnan(speed):
            raise MissionError("speed is not a number", index, "param2")
        if speed > top_mps:
            raise MissionError(f"speed {speed:g} above the top {top_mps:g} m/s", index, "param2")


@dataclass(frozen=True, slots=True)
class Mission:
    """A validated mission: ``items[0]`` is home, ``items[1:]`` are executed.

    An empty mission (no items at all) is the cleared state.
    """

    items: tuple[MissionItem, ...] = ()

    @classmethod
    def from_items(cls, items: Iterable[MissionItem]) -> Mission:
        """Validate every item and the DO_JUMP targets; raise :class:`MissionError`."""
        listed = tuple(items)
        for index, item in enumerate(listed):
            validate_item(item, index)
        for index, item in enumerate(listed):
            if item.command == MavCmd.DO_JUMP and int(item.param1) >= len(listed):
                target = int(item.param1)
                detail = f"DO_JUMP target {target} is past the last item"
                raise MissionError(detail, index, "param1")
        return cls(listed)

    def __len__(self) -> int:
        return len(self.items)

    @property
    def home(self) -> MissionItem | None:
        return self.items[0] if self.items else None

    def with_home(self, home: MissionItem) -> Mission:
        """The same mission with ``home`` in slot 0 (added if the list was empty)."""
        rest: Sequence[MissionItem] = self.items[1:] if self.items else ()
        return Mission.from_items((home, *rest))

    def has_nav_items(self) -> bool:
        return any(item.is_nav for item in self.items[1:])


def home_item(lat_deg: float, lon_deg: float, alt_m: float) -> MissionItem:
    """The home slot as ArduPilot stores it: a NAV_WAYPOINT in the GLOBAL frame."""
    return MissionItem(
        command=MavCmd.NAV_WAYPOINT, frame=MavFrame.GLOBAL, x=lat_deg, y=lon_deg, z=alt_m
    )


def renumbered_jump(item: MissionItem, offset: int) -> MissionItem:
    """A DO_JUMP with its target moved by ``offset`` (for lists without a home slot)."""
    if item.command != MavCmd.DO_JUMP:
        return item
    return replace(item, param1=item.param1 + offset)
