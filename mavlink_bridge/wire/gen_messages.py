"""Generator of ``mavlink_bridge/wire/messages.py``: typed records of the vehicle's messages.

A tool, not part of the running vehicle: it reads pymavlink's ardupilotmega dialect and
prints the module
(``python -m mavlink_bridge.wire.gen_messages > mavlink_bridge/wire/messages.py``);
a test compares its output with the committed file. See docs/architecture.md (the message
generator).
"""

from __future__ import annotations

import inspect
import keyword
import re
import textwrap
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as _mav

# What the vehicle sends and receives, in the order of the generated file.
MESSAGE_NAMES: tuple[str, ...] = (
    "HEARTBEAT",
    "SYS_STATUS",
    "SYSTEM_TIME",
    "PARAM_REQUEST_READ",
    "PARAM_REQUEST_LIST",
    "PARAM_VALUE",
    "PARAM_SET",
    "GPS_RAW_INT",
    "SCALED_IMU",
    "ATTITUDE",
    "LOCAL_POSITION_NED",
    "GLOBAL_POSITION_INT",
    "SERVO_OUTPUT_RAW",
    "MISSION_ITEM",
    "MISSION_REQUEST",
    "MISSION_SET_CURRENT",
    "MISSION_CURRENT",
    "MISSION_REQUEST_LIST",
    "MISSION_COUNT",
    "MISSION_CLEAR_ALL",
    "MISSION_ITEM_REACHED",
    "MISSION_ACK",
    "MISSION_REQUEST_INT",
    "MISSION_ITEM_INT",
    "MISSION_WRITE_PARTIAL_LIST",
    "REQUEST_DATA_STREAM",
    "MANUAL_CONTROL",
    "NAV_CONTROLLER_OUTPUT",
    "VFR_HUD",
    "COMMAND_INT",
    "COMMAND_LONG",
    "COMMAND_ACK",
    "SET_MODE",
    "SET_POSITION_TARGET_LOCAL_NED",
    "SET_POSITION_TARGET_GLOBAL_INT",
    "SET_ACTUATOR_CONTROL_TARGET",
    "FILE_TRANSFER_PROTOCOL",
    "BATTERY_STATUS",
    "AUTOPILOT_VERSION",
    "DISTANCE_SENSOR",
    "HOME_POSITION",
    "EXTENDED_SYS_STATE",
    "STATUSTEXT",
    "WHEEL_DISTANCE",
    "OBSTACLE_DISTANCE",
    "EKF_STATUS_REPORT",
    "ESTIMATOR_STATUS",
    "SETUP_SIGNING",
    "TIMESYNC",
    "PING",
    "MESSAGE_INTERVAL",
    "LOG_REQUEST_LIST",
    "LOG_ENTRY",
    "LOG_REQUEST_DATA",
    "LOG_DATA",
    "LOG_ERASE",
    "LOG_REQUEST_END",
    "RAW_IMU",
    "SCALED_IMU2",
    "SCALED_IMU3",
    "SCALED_PRESSURE",
    "SCALED_PRESSURE2",
    "RC_CHANNELS",
    "RC_CHANNELS_SCALED",
    "RC_CHANNELS_OVERRIDE",
    "AHRS",
    "AHRS2",
    "SIMSTATE",
    "SIM_STATE",
    "VIBRATION",
    "POWER_STATUS",
    "MEMINFO",
    "POSITION_TARGET_LOCAL_NED",
    "POSITION_TARGET_GLOBAL_INT",
    "SET_ATTITUDE_TARGET",
    "MISSION_REQUEST_PARTIAL_LIST",
)

COMMAND = "python -m mavlink_bridge.wire.gen_messages > mavlink_bridge/wire/messages.py"

INT_TYPES = frozenset(
    {"uint8_t", "int8_t", "uint16_t", "int16_t", "uint32_t", "int32_t", "uint64_t", "int64_t"}
)
FLOAT_TYPES = frozenset({"float", "double"})

_LINE = 100
_INDENT = "    "
# A sentence ends at . ! or ? followed by a space and a capital ("e.g. fused" goes on).
_SENTENCE_END = re.compile(r"(?<=[.!?])\s+(?=[A-Z])")


@dataclass(frozen=True, slots=True, kw_only=True)
class FieldSpec:
    """One field as the dialect defines it."""

    name: str
    wire_type: str  # "uint8_t" … "double", or "char"
    array_length: int  # 0 for a scalar; for char, the string's maximum length
    extension: bool
    units: str
    enum: str
    bitmask: bool

    @property
    def python_type(self) -> str:
        if self.wire_type == "char":
            return "str"
        scalar = "int" if self.wire_type in INT_TYPES else "float"
        return f"tuple[{scalar}, ...]" if self.array_length else scalar

    @property
    def default(self) -> str:
        if self.wire_type == "char":
            return '""'
        zero = "0" if self.wire_type in INT_TYPES else "0.0"
        return f"({zero},) * {self.array_length}" if self.array_length else zero


@dataclass(frozen=True, slots=True, kw_only=True)
class MessageSpec:
    """One message as the dialect defines it."""

    name: str
    msg_id: int
    description: str
    fields: tuple[FieldSpec, ...]

    @property
    def class_name(self) -> str:
        return "".join(part.capitalize() for part in self.name.split("_"))


def _dialect_class(name: str) -> Any:
    return getattr(_mav, f"MAVLink_{name.lower()}_message", None)


def missing_messages() -> tuple[str, ...]:
    """The names of MESSAGE_NAMES that the installed dialect does not define."""
    return tuple(name for name in MESSAGE_NAMES if _dialect_class(name) is None)


def message_spec(name: str) -> MessageSpec:
    """Read one message's definition out of pymavlink's generated class."""
    cls = _dialect_class(name)
    if cls is None:
        raise KeyError(name)
    fieldnames = [str(f) for f in cls.fieldnames]
    fieldtypes = [str(t) for t in cls.fieldtypes]
    # array_lengths follows the wire order, not the fieldnames order.
    array_lengths = {
        str(f): int(n) for f, n in zip(cls.ordered_fieldnames, cls.array_lengths, strict=True)
    }
    units = {str(k): str(v) for k, v in cls.fieldunits_by_name.items()}
    enums = {str(k): str(v) for k, v in cls.fieldenums_by_name.items()}
    displays = {str(k): str(v) for k, v in cls.fielddisplays_by_name.items()}
    parameters = inspect.signature(cls.__init__).parameters
    if list(parameters)[1:] != fieldnames:
        raise ValueError(f"{name}: constructor arguments are not the fieldnames")
    fields = []
    for field, wire_type in zip(fieldnames, fieldtypes, strict=True):
        if keyword.iskeyword(field) or not field.isidentifier():
            raise ValueError(f"{name}.{field} is not a usable Python name")
        if wire_type not in INT_TYPES | FLOAT_TYPES | {"char"}:
            raise ValueError(f"{name}.{field}: unknown wire type {wire_type}")
        length = array_lengths[field]
        if length == 1:
            # pymavlink decodes a one-element array as a scalar; the codec relies on not
            # meeting one.
            raise ValueError(f"{name}.{field} is a one-element array")
        fields.append(
            FieldSpec(
                name=field,
                wire_type=wire_type,
                array_length=length,
                extension=parameters[field].default is not inspect.Parameter.empty,
                units=units.get(field, ""),
                enum=enums.get(field, ""),
                bitmask=displays.get(field) == "bitmask",
            )
        )
    extensions = [f.extension for f in fields]
    if extensions != sorted(extensions):
        raise ValueError(f"{name}: an extension field comes before a base field")
    return MessageSpec(
        name=str(cls.msgname),
        msg_id=int(cls.id),
        description=" ".join(str(cls.__doc__ or "").split()),
        fields=tuple(fields),
    )


def _summary(description: str, name: str) -> str:
    sentence = _SENTENCE_END.split(description, maxsplit=1)[0].strip() or f"{name}."
    if not sentence.endswith((".", "!", "?")):
        sentence += "."
    # Keep the docstring a plain string literal.
    return sentence.replace("\\", "\\\\").replace('"""', "'''")


def _docstring(text: str) -> list[str]:
    one_line = f'{_INDENT}"""{text}"""'
    if len(one_line) <= _LINE:
        return [one_line]
    lines = textwrap.wrap(text, width=_LINE - len(_INDENT) - 3, break_on_hyphens=False)
    if len(lines) == 1:
        # Too long with its closing quotes, short enough without: ruff format would put
        # a lone closing line back on it, so break it before the last word instead.
        lines = textwrap.wrap(text, width=len(text) - 1, break_on_hyphens=False)
    lines[0] = '"""' + lines[0]
    return [_INDENT + line for line in lines] + [f'{_INDENT}"""']


def _comment(field: FieldSpec) -> str:
    """The field's C type (which bounds its values), then its units and enum."""
    parts = [f"{field.wire_type}[{field.array_length}]" if field.array_length else field.wire_type]
    if field.units:
        parts.append(field.units)
    if field.enum:
        parts.append(f"{field.enum} bitmask" if field.bitmask else field.enum)
    elif field.bitmask:
        parts.append("bitmask")
    return ", ".join(parts)


def _field_lines(field: FieldSpec) -> list[str]:
    line = f"{_INDENT}{field.name}: {field.python_type}"
    if field.extension:
        line += f" = {field.default}"
    comment = _comment(field)
    if len(line) + len("  # ") + len(comment) <= _LINE:
        return [f"{line}  # {comment}"]
    return [f"{_INDENT}# {comment}", line]


def _class_source(spec: MessageSpec) -> list[str]:
    lines = [
        "",
        "",
        "@dataclass(frozen=True, slots=True, kw_only=True)",
        f"class {spec.class_name}:",
        *_docstring(_summary(spec.description, spec.name)),
        "",
        f"{_INDENT}MSG_ID: ClassVar[int] = {spec.msg_id}",
        f'{_INDENT}NAME: ClassVar[str] = "{spec.name}"',
        "",
    ]
    for i, field in enumerate(spec.fields):
        if field.extension and (i == 0 or not spec.fields[i - 1].extension):
            lines.append(f"{_INDENT}# MAVLink 2 extensions")
        lines += _field_lines(field)
    return lines


_HEADER = f'''\
# Generated by `{COMMAND}`
# from pymavlink's MAVLink 2 ardupilotmega dialect. Do not edit by hand.
"""Typed records of the MAVLink messages the vehicle sends and receives.

One frozen record per message, with the dialect's field names in its order. Each field's
comment gives its C type on the wire, then its units and enum. Integers are ``int`` and
must fit their C type; ``float`` fields come back rounded to float32 (``double`` ones
exactly); ``char[N]`` fields are ``str`` of at most N ASCII characters, no NUL; other
arrays are tuples of exactly N values. MAVLink 2 extension fields come last, defaulting
to zero, so a record can be built without them (a MAVLink 1 sender never fills them in).

Only ``mavlink_bridge.wire.codec`` converts these records to and from bytes; nothing here
knows about pymavlink.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, TypeAlias'''


def render() -> str:
    """The full text of ``mavlink_bridge/wire/messages.py``."""
    specs = [message_spec(name) for name in MESSAGE_NAMES if _dialect_class(name) is not None]
    lines = _HEADER.splitlines()
    for spec in specs:
        lines += _class_source(spec)
    lines += [
        "",
        "",
        "Message: TypeAlias = (",
        *(f"{_INDENT}{'| ' if i else ''}{spec.class_name}" for i, spec in enumerate(specs)),
        ")",
        '"""Any record of this module."""',
        "",
        "BY_ID: dict[int, type[Message]] = {",
        *(f"{_INDENT}{spec.msg_id}: {spec.class_name}," for spec in specs),
        "}",
        '"""Record class by MAVLink message id."""',
    ]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    print(render(), end="")
