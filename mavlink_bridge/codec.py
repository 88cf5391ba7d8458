"""The MAVLink codec: typed records (``mavlink_bridge.messages``) to bytes and back.

Theory of operation. This is the only module of the vehicle that imports pymavlink, and
it keeps pymavlink's loose types inside: records go in and out, every value read from a
pymavlink object is checked and converted here (char fields, ``str`` or ``bytes``
depending on the pymavlink version, become NUL-free ``str``; arrays become tuples). It is
pure: no sockets, no clock, no randomness. The shell feeds it whatever bytes arrive and
sends what it returns. Use one :class:`Codec` per link: the parse buffer and the
outgoing sequence number belong to a link.

Encoding always produces MAVLink 2 (0xFD), unsigned, with this codec's system and
component ids and its own sequence counter (mod 256, one step per encoded frame). The
bytes come from pymavlink's ``pack`` (its struct layouts, CRC_EXTRA and checksum); a
record that does not fit the wire (an integer outside its C type, a float beyond float32,
a string longer than its field or not ASCII, an array of the wrong length) is refused
with ``ValueError`` instead of being truncated, so whatever ``encode`` accepts comes back
from ``parse`` equal, floats rounded to float32.

Parsing frames the stream itself and hands each candidate frame to pymavlink's
``decode``, which checks the checksum and unpacks it. pymavlink's own stream parser,
after a corrupt frame or a false start marker in noise, skips the whole length the bad
header claimed and so swallows the good frames behind it (measured: the first frame
after 100 B or 1 KB of random bytes is lost about half the time). Here a candidate that
fails is given up only one byte past its start marker and the search resumes there, so
a bad frame never costs a good one (barring a 1-in-65536 checksum collision). The price:
a false start near the end of the input holds back the frames behind it until enough
bytes arrive to refute it (at most 280).

A frame whose message id the dialect does not define cannot be checked (the checksum
covers a per-message CRC_EXTRA), so it is treated as corrupt, as the MAVLink C library
does. Good frames of dialect messages outside the generated list are counted and
dropped. MAVLink 1 frames are accepted (old clients still send them). Signatures are
not verified: the codec holds no key, and ``Frame.signed`` only says that a signature
block was present.
"""

from __future__ import annotations

import dataclasses
import re
import struct
from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum, auto
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as _mav

from mavlink_bridge.messages import BY_ID, Message

_STX_V1 = 0xFE
_STX_V2 = 0xFD
_START = re.compile(b"[\xfd\xfe]")
_HEADER_V1 = 6
_HEADER_V2 = 10
_CHECKSUM = 2
_SIGNATURE = 13
_IFLAG_SIGNED = 0x01

# struct codes of MAVLink's C types, to name the field a record fails on.
_STRUCT_CODES = {
    "uint8_t": "B",
    "int8_t": "b",
    "uint16_t": "H",
    "int16_t": "h",
    "uint32_t": "I",
    "int32_t": "i",
    "uint64_t": "Q",
    "int64_t": "q",
    "float": "f",
    "double": "d",
}

_FieldValue = int | float | str | tuple[int, ...] | tuple[float, ...]


@dataclass(frozen=True, slots=True, kw_only=True)
class Frame:
    """One decoded frame: who sent it and what it says.

    ``signed`` means the frame carried a MAVLink 2 signature block; the codec does not
    verify signatures, so it is no proof of who sent it. ``raw`` is the frame exactly as
    it arrived (header to checksum or signature), for a router to forward unchanged.
    """

    src_system: int
    src_component: int
    message: Message
    signed: bool
    raw: bytes = b""


@dataclass(frozen=True, slots=True, kw_only=True)
class Stats:
    """Counters since the codec was made (a snapshot; the codec keeps counting).

    ``frames``: frames returned by ``parse``. ``bad_crc``: candidate frames dropped as
    corrupt (checksum mismatch, unknown incompatibility flags, or a message id the
    dialect does not define, whose checksum cannot be checked). ``unknown``: good frames
    of dialect messages outside the generated list, dropped. ``v1``: good MAVLink 1
    frames, returned or dropped as unknown. ``bytes``: bytes fed to ``parse``.
    """

    frames: int
    bad_crc: int
    unknown: int
    v1: int
    bytes: int


class _Kind(Enum):
    INT = auto()
    FLOAT = auto()
    CHARS = auto()
    INT_ARRAY = auto()
    FLOAT_ARRAY = auto()


@dataclass(frozen=True, slots=True, kw_only=True)
class _Field:
    name: str
    kind: _Kind
    wire_type: str
    length: int  # array length, or a char field's capacity; 0 for a scalar


@dataclass(frozen=True, slots=True, kw_only=True)
class _Layout:
    """How one record class maps onto its pymavlink message class."""

    name: str
    build: Callable[..., Message]
    pymavlink_class: Any
    fields: tuple[_Field, ...]


# ---------------------------------------------------------------------------------------
# pymavlink values in: each checked and converted, so nothing typed Any goes further.


def _int(value: object) -> int:
    if isinstance(value, int):
        return int(value)
    raise TypeError(f"pymavlink gave {value!r} for an integer field")


def _float(value: object) -> float:
    if isinstance(value, float | int):
        return float(value)
    raise TypeError(f"pymavlink gave {value!r} for a float field")


def _chars(value: object) -> str:
    if isinstance(value, str):
        return value.split("\x00", 1)[0]
    if isinstance(value, bytes | bytearray):
        return bytes(value).split(b"\x00", 1)[0].decode("ascii", errors="replace")
    raise TypeError(f"pymavlink gave {value!r} for a char field")


def _int_array(value: object) -> tuple[int, ...]:
    if isinstance(value, list | tuple | bytes | bytearray):
        return tuple(_int(v) for v in value)
    raise TypeError(f"pymavlink gave {value!r} for an integer array")


def _float_array(value: object) -> tuple[float, ...]:
    if isinstance(value, list | tuple):
        return tuple(_float(v) for v in value)
    raise TypeError(f"pymavlink gave {value!r} for a float array")


_FROM_WIRE: dict[_Kind, Callable[[object], _FieldValue]] = {
    _Kind.INT: _int,
    _Kind.FLOAT: _float,
    _Kind.CHARS: _chars,
    _Kind.INT_ARRAY: _int_array,
    _Kind.FLOAT_ARRAY: _float_array,
}


def _kind(wire_type: str, length: int) -> _Kind:
    if wire_type == "char":
        return _Kind.CHARS
    if wire_type in ("float", "double"):
        return _Kind.FLOAT_ARRAY if length else _Kind.FLOAT
    return _Kind.INT_ARRAY if length else _Kind.INT


def _layout(record: type[Message]) -> _Layout:
    """Match a generated record class against the dialect; refuse a stale messages.py."""
    cls = _mav.mavlink_map.get(record.MSG_ID)
    fieldnames = [str(name) for name in cls.fieldnames] if cls is not None else []
    names = [f.name for f in dataclasses.fields(record)]
    if cls is None or str(cls.msgname) != record.NAME or fieldnames != names:
        raise ImportError(
            f"mavlink_bridge/messages.py does not match pymavlink's {record.NAME}; "
            "regenerate it with: python -m mavlink_bridge.gen_messages "
            "> mavlink_bridge/messages.py"
        )
    # array_lengths is in wire order (ordered_fieldnames), fieldtypes in fieldnames order.
    lengths = {
        str(f): int(n) for f, n in zip(cls.ordered_fieldnames, cls.array_lengths, strict=True)
    }
    fields = tuple(
        _Field(name=name, kind=_kind(str(t), lengths[name]), wire_type=str(t), length=lengths[name])
        for name, t in zip(fieldnames, cls.fieldtypes, strict=True)
    )
    return _Layout(name=record.NAME, build=record, pymavlink_class=cls, fields=fields)


_LAYOUTS: dict[type[Message], _Layout] = {record: _layout(record) for record in BY_ID.values()}
_LAYOUTS_BY_ID: dict[int, _Layout] = {record.MSG_ID: _LAYOUTS[record] for record in BY_ID.values()}


# ---------------------------------------------------------------------------------------
# Records out.


def _to_wire(layout: _Layout, field: _Field, value: object) -> object:
    """A record's value as pymavlink's constructor takes it; what struct checks, it skips."""
    if field.kind is _Kind.CHARS:
        if not isinstance(value, str):
            raise TypeError(f"{layout.name}.{field.name} must be a str, not {value!r}")
        try:
            raw = value.encode("ascii")
        except UnicodeEncodeError:
            raise ValueError(f"{layout.name}.{field.name} is not ASCII: {value!r}") from None
        if len(raw) > field.length or b"\x00" in raw:
            raise ValueError(
                f"{layout.name}.{field.name} takes up to {field.length} characters "
                f"and no NUL: {value!r}"
            )
        return raw
    if field.length and (not isinstance(value, tuple) or len(value) != field.length):
        raise ValueError(
            f"{layout.name}.{field.name} must be a tuple of {field.length} values: {value!r}"
        )
    return value


def _misfit(layout: _Layout, message: Message) -> str:
    """Which field does not fit its C type (struct's own message does not say)."""
    for field in layout.fields:
        if field.kind is _Kind.CHARS:
            continue
        value = getattr(message, field.name)
        values = value if field.length else (value,)
        try:
            for v in values:
                struct.pack("<" + _STRUCT_CODES[field.wire_type], v)
        except (struct.error, OverflowError):
            return f"{layout.name}.{field.name} = {value!r} does not fit {field.wire_type}"
    return f"{layout.name} does not fit the wire"


class Codec:
    """Encoder and stream parser for one link, sending as ``system_id``/``component_id``.

    ``system_id`` is 1…255 (0 is the broadcast address); ``component_id`` 0…255. A
    vehicle announces itself as component 1, as QGroundControl and MAVSDK require.
    """

    def __init__(self, system_id: int, component_id: int) -> None:
        if not isinstance(system_id, int) or not 1 <= system_id <= 255:
            raise ValueError(f"system_id must be 1…255, not {system_id!r}")
        if not isinstance(component_id, int) or not 0 <= component_id <= 255:
            raise ValueError(f"component_id must be 0…255, not {component_id!r}")
        if _mav.MAVLINK_IGNORE_CRC:
            # pymavlink reads MAV_IGNORE_CRC from the environment at import and then
            # accepts any checksum: a vehicle must not.
            raise RuntimeError("MAV_IGNORE_CRC is set: pymavlink would accept corrupt frames")
        self._system_id = system_id
        self._component_id = component_id
        self._mav: Any = _mav.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._seq = 0
        self._buffer = bytearray()
        self._frames = 0
        self._bad_crc = 0
        self._unknown = 0
        self._v1 = 0
        self._bytes = 0

    @property
    def system_id(self) -> int:
        return self._system_id

    @property
    def component_id(self) -> int:
        return self._component_id

    @property
    def stats(self) -> Stats:
        return Stats(
            frames=self._frames,
            bad_crc=self._bad_crc,
            unknown=self._unknown,
            v1=self._v1,
            bytes=self._bytes,
        )

    def encode(self, message: Message) -> bytes:
        """One MAVLink 2 frame carrying ``message``, with the next sequence number."""
        layout = _LAYOUTS.get(type(message))
        if layout is None:
            raise TypeError(f"not a mavlink_bridge.messages record: {message!r}")
        args = [_to_wire(layout, f, getattr(message, f.name)) for f in layout.fields]
        self._mav.seq = self._seq
        try:
            data: object = layout.pymavlink_class(*args).pack(self._mav)
        except (struct.error, OverflowError) as error:
            raise ValueError(_misfit(layout, message)) from error
        if not isinstance(data, bytes):
            raise TypeError(f"pymavlink packed {type(data).__name__}, not bytes")
        self._seq = (self._seq + 1) % 256
        return data

    def parse(self, data: bytes) -> list[Frame]:
        """Feed any chunk of the incoming stream; return the frames it completed, in order."""
        self._bytes += len(data)
        buffer = self._buffer
        buffer += data
        frames: list[Frame] = []
        start = 0
        end = len(buffer)
        while True:
            found = _START.search(buffer, start)
            if found is None:
                start = end
                break
            start = found.start()
            available = end - start
            if buffer[start] == _STX_V2:
                if available < 3:
                    break
                flags = buffer[start + 2]
                signed = bool(flags & _IFLAG_SIGNED)
                length = _HEADER_V2 + buffer[start + 1] + _CHECKSUM + (_SIGNATURE if signed else 0)
            else:
                if available < 2:
                    break
                flags = 0
                signed = False
                length = _HEADER_V1 + buffer[start + 1] + _CHECKSUM
            if available < length:
                break
            candidate = buffer[start : start + length]
            if flags & ~_IFLAG_SIGNED or not self._accept(candidate, signed, frames):
                self._bad_crc += 1
                start += 1
            else:
                start += length
        del buffer[:start]
        return frames

    def _accept(self, candidate: bytearray, signed: bool, frames: list[Frame]) -> bool:
        """Decode one candidate frame; False if it cannot be trusted."""
        try:
            decoded: Any = self._mav.decode(candidate)
        except _mav.MAVError:
            return False
        if isinstance(decoded, _mav.MAVLink_unknown):
            return False  # a message id the dialect lacks: its checksum cannot be checked
        if candidate[0] == _STX_V1:
            self._v1 += 1
        layout = _LAYOUTS_BY_ID.get(_int(decoded.get_msgId()))
        if layout is None:
            self._unknown += 1
            return True
        values = {f.name: _FROM_WIRE[f.kind](getattr(decoded, f.name)) for f in layout.fields}
        frames.append(
            Frame(
                src_system=_int(decoded.get_srcSystem()),
                src_component=_int(decoded.get_srcComponent()),
                message=layout.build(**values),
                signed=signed,
                raw=bytes(candidate),
            )
        )
        self._frames += 1
        return True
