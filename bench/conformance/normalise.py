"""What a ground station sees in a message: fields by meaning, measurements abstracted.

Each function turns one received message (or its absence) into a short text that two
vehicles behaving the same way give identically: result and enum names instead of
numbers, mission item fields with coordinates rounded to a metre, STATUSTEXT with its
measurements replaced by ``N``, latencies and rates as classes rather than values.
"""

from __future__ import annotations

import math
import re
from typing import Any

from bench.conformance.client import mavlink

NONE = "no reply"

_RATE_CLASSES = (0.5, 1.0, 2.0, 3.0, 4.0, 5.0, 10.0, 20.0, 50.0)


def enum_name(enum: str, value: int) -> str:
    """The name of ``value`` in MAVLink enum ``enum`` (the number if it has none)."""
    entries = mavlink.enums.get(enum, {})
    entry = entries.get(value)
    if entry is None:
        return str(value)
    name: str = entry.name
    for prefix in ("MAV_RESULT_", "MAV_MISSION_", "MAV_FRAME_", "MAV_CMD_", "MAV_PARAM_TYPE_"):
        name = name.removeprefix(prefix)
    return name


def result(value: int) -> str:
    return enum_name("MAV_RESULT", value)


def latency(seconds: float) -> str:
    """Reply timing as a class: immediate (≤ 0.5 s), within a second, or late."""
    if seconds <= 0.5:
        return "immediate"
    if seconds <= 1.5:
        return "within 1 s"
    return "late"


def rate_class(count: int, duration_s: float) -> str:
    """A message rate as the nearest of the usual stream rates ("~4 Hz"), or "none"."""
    if count == 0 or duration_s <= 0:
        return "none"
    rate = count / duration_s
    if rate < 0.3:
        return "rare"
    nearest = min(_RATE_CLASSES, key=lambda r: abs(math.log(rate / r)))
    return f"~{nearest:g} Hz"


#: A measurement in a text: a number with a fraction, or one with a unit after it
#: ("dist 3m", "12.6V", "50%"). Other integers (item numbers, counts) are kept.
def interval_rate_class(stamps: list[float], window_s: float) -> str:
    """:func:`rate_class` of messages received at ``stamps`` (s) within ``window_s``.

    With three or more, the rate is from the mean interval between them; with fewer, it
    is the count over the window.
    """
    if len(stamps) >= 3 and stamps[-1] > stamps[0]:
        span = stamps[-1] - stamps[0]
        return rate_class(len(stamps) - 1, span)
    return rate_class(len(stamps), window_s)


_NUMBER = re.compile(r"(?<![#\w.])-?(?:\d+\.\d+|\d+(?=\s?(?:m/s|mAh|ms|m|s|V|A|%|deg|Hz)\b|%))")


def text(message: Any) -> str:
    """A STATUSTEXT: severity and text, with its measurements as N."""
    severity = enum_name("MAV_SEVERITY", message.severity).removeprefix("MAV_SEVERITY_")
    return f"{severity}: {_NUMBER.sub('N', message.text.strip())}"


def ack(message: Any | None) -> str:
    """A COMMAND_ACK's result."""
    if message is None:
        return NONE
    return result(message.result)


def mission_ack(message: Any | None) -> str:
    if message is None:
        return NONE
    kind = enum_name("MAV_MISSION_RESULT", message.type)
    return f"MISSION_ACK {kind} type={message.mission_type}"


def request(message: Any | None) -> str:
    """What the vehicle asked for next in an upload: the message type, seq and plan type."""
    if message is None:
        return NONE
    if message.get_type() == "MISSION_ACK":
        return mission_ack(message)
    return f"{message.get_type()} seq={message.seq} type={message.mission_type}"


def item(message: Any | None) -> str:
    """A mission item as a ground station reads it back."""
    if message is None:
        return NONE
    if message.get_type() == "MISSION_ACK":
        return mission_ack(message)
    frame = enum_name("MAV_FRAME", message.frame)
    command = enum_name("MAV_CMD", message.command)
    if message.get_type() == "MISSION_ITEM_INT":
        scale = 1e7 if message.frame not in (2,) else 1.0
        x, y = message.x / scale, message.y / scale
    else:
        x, y = message.x, message.y
    params = ",".join(
        f"{p:g}" for p in (message.param1, message.param2, message.param3, message.param4)
    )
    return (
        f"{message.get_type()} seq={message.seq} {command} {frame} current={message.current} "
        f"auto={message.autocontinue} p={params} x={x:.5f} y={y:.5f} z={message.z:.1f} "
        f"type={message.mission_type}"
    )


def count(message: Any | None) -> str:
    if message is None:
        return NONE
    return f"MISSION_COUNT type={message.mission_type}"


def param(message: Any | None, value: bool = True) -> str:
    """A PARAM_VALUE: name, type and value (its index is :func:`param_index`'s)."""
    if message is None:
        return NONE
    kind = enum_name("MAV_PARAM_TYPE", message.param_type)
    shown = f" {message.param_value:g}" if value else ""
    return f"PARAM_VALUE {message.param_id} {kind}{shown}"


def param_index(message: Any) -> str:
    """A PARAM_VALUE's index: -1 (65535, "not said") or the parameter's real one."""
    return "-1" if message.param_index == 65535 else "real"


def heartbeat_mode(message: Any | None) -> str:
    if message is None:
        return NONE
    armed = "armed" if message.base_mode & 128 else "disarmed"
    return f"mode {message.custom_mode} {armed}"
