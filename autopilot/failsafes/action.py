"""What a failsafe tells the vehicle to do: the types every failsafe module shares."""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum, IntEnum

from autopilot import mavlink_enums as mav


class FailsafeAction(IntEnum):
    """FS_ACTION and FENCE_ACTION values (ArduPilot Rover's; SmartRTL falls back)."""

    NONE = 0
    RTL = 1
    HOLD = 2
    SMARTRTL_OR_RTL = 3
    SMARTRTL_OR_HOLD = 4


class Do(Enum):
    """What the vehicle does for an :class:`Action` before it says the action's text."""

    #: Nothing: the text only.
    ANNOUNCE = "announce"
    #: Switch to HOLD.
    HOLD = "hold"
    #: Take :attr:`Action.mode_action` (a :class:`FailsafeAction` value): its modes in
    #: turn, then HOLD; nothing for NONE.
    MODE = "mode"
    #: Disarm.
    DISARM = "disarm"
    #: Drop the guided target, velocity or heading (the vehicle stops).
    STOP = "stop"


@dataclass(frozen=True, slots=True, kw_only=True)
class Action:
    """One failsafe event: what to do, and the STATUSTEXT that says so.

    When the vehicle ends up in a mode (or disarmed) because of it, ``, <MODE>`` (or
    ``, disarmed``) follows the text, as in "Failsafe: board link lost, HOLD".
    """

    text: str
    severity: mav.MavSeverity = mav.MavSeverity.CRITICAL
    do: Do = Do.ANNOUNCE
    #: For :attr:`Do.MODE`: the FS_ACTION-style value to take.
    mode_action: int = FailsafeAction.NONE


def announce(text: str, severity: mav.MavSeverity = mav.MavSeverity.CRITICAL) -> Action:
    """An action that only says ``text``."""
    return Action(text=text, severity=severity)


def cleared(text: str) -> Action:
    """The end of a failsafe: an INFO text, nothing done."""
    return Action(text=text, severity=mav.MavSeverity.INFO)
