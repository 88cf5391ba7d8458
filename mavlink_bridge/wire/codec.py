"""The MAVLink codec: typed records (``mavlink_bridge.wire.messages``) to bytes and back.

The only module of the vehicle that imports pymavlink, and only at import, to lay out
each generated record once. :class:`Codec` (one per link: the parse buffer and the
sequence number belong to a link) encodes a record as MAVLink 2, byte for byte what
pymavlink packs, signed when it has a :class:`Signer`, and refuses a record that does
not fit the wire; :meth:`Codec.parse` frames a byte stream into :class:`Frame` records without
letting a corrupt frame swallow the good ones behind it. It is pure: no sockets, no
clock; signatures are verified by the shell, not here.

See docs/architecture.md, the codec.
"""

from __future__ import annotations

import dataclasses
import operator
import re
import struct
from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum, auto
from typing import Any, Protocol

from pymavlink.dialects.v20 import ardupilotmega as _mav
from pymavlink.generator.mavcrc import x25crc as _x25crc

from mavlink_bridge.wire.messages import BY_ID, Message

_STX_V1 = 0xFE
_STX_V2 = 0xFD
_START = re.compile(b"[\xfd\xfe]")
_HEADER_V1 = 6
_HEADER_V2 = 10
_CHECKSUM = 2
_SIGNATURE = 13
_IFLAG_SIGNED = 0x01
# The MAVLink 2 header after its start marker: length, incompatibility and compatibility
# flags (both 0), sequence, system, component, message id (24 bits, little endian).
_HEADER_V2_REST = struct.Struct("<BxxBBBHB")
# The same, signed: the incompatibility flags byte is given (0x01).
_HEADER_V2_REST_FLAGS = struct.Struct("<BBxBBBHB")
_CRC = struct.Struct("<H")

# struct codes of MAVLink's C types (a char[N] field is N bytes, "Ns").
_STRUCT_CODES = {
    "char": "s",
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

# CRC_EXTRA of every message the dialect defines, generated or not: a frame is checked
# before its message id is looked up among ours.
_CRC_EXTRA: dict[int, int] = {
    int(msg_id): int(cls.crc_extra) for msg_id, cls in _mav.mavlink_map.items()
}


class Signer(Protocol):
    """What signs a link's frames (``mavlink_bridge.wire.signing.LinkSigner``)."""

    def signature(self, frame: bytes) -> bytes:
        """The 13 bytes after ``frame`` (start marker through checksum, flag 0x01 set)."""
        ...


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
    position: int  # its place among the fields in wire order
    start: int  # its first value in the payload's unpacked tuple (an array has several)
    stop: int


@dataclass(frozen=True, slots=True, kw_only=True)
class _Layout:
    """One record class on the wire, read once from its pymavlink message class.

    ``payload.size`` is the full payload length (before MAVLink 2 truncation); each
    field's ``position`` (among the fields) and ``start``/``stop`` (among the unpacked
    values) map the record's order to the wire's.
    """

    name: str
    msg_id: int
    build: Callable[..., Message]
    fields: tuple[_Field, ...]  # the record's order (the XML order)
    wire_fields: tuple[_Field, ...]  # the wire order
    wire_names: tuple[str, ...]  # the wire order
    read: Callable[[Message], tuple[Any, ...]]  # the record's values in wire order
    checked: tuple[_Field, ...]  # char and array fields, the record's order
    char_names: tuple[str, ...]
    has_arrays: bool
    payload: struct.Struct  # the full payload, wire order, arrays flattened
    crc_extra: bytes  # one byte


def _chars(value: object) -> str:
    """A char field's value: up to the first NUL, as ASCII (``str`` taken as it is)."""
    if isinstance(value, str):
        return value.split("\x00", 1)[0]
    if isinstance(value, bytes | bytearray):
        return bytes(value).split(b"\x00", 1)[0].decode("ascii", errors="replace")
    raise TypeError(f"{value!r} is not a char field's value")


def _kind(wire_type: str, length: int) -> _Kind:
    if wire_type == "char":
        return _Kind.CHARS
    if wire_type in ("float", "double"):
        return _Kind.FLOAT_ARRAY if length else _Kind.FLOAT
    return _Kind.INT_ARRAY if length else _Kind.INT


def _reader(names: tuple[str, ...]) -> Callable[[Message], tuple[Any, ...]]:
    if len(names) == 1:  # attrgetter of one name gives the value, not a tuple
        (name,) = names
        return lambda message: (getattr(message, name),)
    getter: Callable[[Message], tuple[Any, ...]] = operator.attrgetter(*names)
    return getter


def _layout(record: type[Message]) -> _Layout:
    """Match a generated record class against the dialect; refuse a stale messages.py."""
    cls = _mav.mavlink_map.get(record.MSG_ID)
    fieldnames = [str(name) for name in cls.fieldnames] if cls is not None else []
    names = [f.name for f in dataclasses.fields(record)]
    if cls is None or str(cls.msgname) != record.NAME or fieldnames != names:
        raise ImportError(
            f"mavlink_bridge/wire/messages.py does not match pymavlink's {record.NAME}; "
            "regenerate it with: python -m mavlink_bridge.wire.gen_messages "
            "> mavlink_bridge/wire/messages.py"
        )
    # array_lengths is in wire order (ordered_fieldnames), fieldtypes in fieldnames order.
    wire_order = [str(name) for name in cls.ordered_fieldnames]
    lengths = {name: int(n) for name, n in zip(wire_order, cls.array_lengths, strict=True)}
    types = {name: str(t) for name, t in zip(fieldnames, cls.fieldtypes, strict=True)}
    if sorted(wire_order) != sorted(names) or any(
        types[name] not in _STRUCT_CODES or (types[name] == "char" and not lengths[name])
        for name in names
    ):
        raise ImportError(f"pymavlink's {record.NAME} has a layout the codec cannot carry")
    by_name: dict[str, _Field] = {}
    codes = ["<"]
    start = 0
    for position, name in enumerate(wire_order):
        wire_type, length = types[name], lengths[name]
        # "50s" is one bytes value; "10H" is ten values, an array flattened.
        codes.append(f"{length or ''}{_STRUCT_CODES[wire_type]}")
        stop = start + (1 if wire_type == "char" else max(length, 1))
        by_name[name] = _Field(
            name=name,
            kind=_kind(wire_type, length),
            wire_type=wire_type,
            length=length,
            position=position,
            start=start,
            stop=stop,
        )
        start = stop
    fields = tuple(by_name[name] for name in names)
    wire_fields = tuple(by_name[name] for name in wire_order)
    return _Layout(
        name=record.NAME,
        msg_id=record.MSG_ID,
        build=record,
        fields=fields,
        wire_fields=wire_fields,
        wire_names=tuple(wire_order),
        read=_reader(tuple(wire_order)),
        checked=tuple(f for f in fields if f.kind is _Kind.CHARS or f.length),
        char_names=tuple(f.name for f in fields if f.kind is _Kind.CHARS),
        has_arrays=any(f.length and f.kind is not _Kind.CHARS for f in fields),
        payload=struct.Struct("".join(codes)),
        crc_extra=bytes((int(cls.crc_extra),)),
    )


_LAYOUTS: dict[type[Message], _Layout] = {record: _layout(record) for record in BY_ID.values()}
_LAYOUTS_BY_ID: dict[int, _Layout] = {record.MSG_ID: _LAYOUTS[record] for record in BY_ID.values()}


# ---------------------------------------------------------------------------------------
# Records out.


def _to_wire(layout: _Layout, field: _Field, value: object) -> object:
    """A char or array field's value as struct takes it; what struct checks, it skips."""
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


def _wire_values(layout: _Layout, message: Message) -> tuple[Any, ...] | list[Any]:
    """The values ``layout.payload`` packs: wire order, chars as bytes, arrays flattened."""
    values = layout.read(message)
    if not layout.checked:
        return values
    converted = list(values)
    for field in layout.checked:  # the record's order, so the first bad field is named
        converted[field.position] = _to_wire(layout, field, converted[field.position])
    if not layout.has_arrays:
        return converted
    flat: list[Any] = []
    for field, value in zip(layout.wire_fields, converted, strict=True):
        if field.length and field.kind is not _Kind.CHARS:
            flat.extend(value)
        else:
            flat.append(value)
    return flat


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


# ---------------------------------------------------------------------------------------
# Records in.


def _record(layout: _Layout, values: tuple[Any, ...]) -> Message:
    """The record from its full payload's unpacked values (wire order, arrays flat)."""
    if not layout.has_arrays:
        fields = dict(zip(layout.wire_names, values, strict=True))
        for name in layout.char_names:
            fields[name] = _chars(fields[name])
        return layout.build(**fields)
    fields = {}
    for field in layout.wire_fields:
        if field.kind is _Kind.CHARS:
            fields[field.name] = _chars(values[field.start])
        elif field.length:
            fields[field.name] = values[field.start : field.stop]
        else:
            fields[field.name] = values[field.start]
    return layout.build(**fields)


class Codec:
    """Encoder and stream parser for one link, sending as ``system_id``/``component_id``.

    ``system_id`` is 1…255 (0 is the broadcast address); ``component_id`` 0…255. A
    vehicle announces itself as component 1, as QGroundControl and MAVSDK require.
    """

    def __init__(self, system_id: int, component_id: int, signer: Signer | None = None) -> None:
        if not isinstance(system_id, int) or not 1 <= system_id <= 255:
            raise ValueError(f"system_id must be 1…255, not {system_id!r}")
        if not isinstance(component_id, int) or not 0 <= component_id <= 255:
            raise ValueError(f"component_id must be 0…255, not {component_id!r}")
        self._system_id = system_id
        self._component_id = component_id
        self._seq = 0
        self._signer = signer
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
    def signer(self) -> Signer | None:
        """Who signs what this codec encodes; None: unsigned. Settable at any time."""
        return self._signer

    @signer.setter
    def signer(self, signer: Signer | None) -> None:
        self._signer = signer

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
            raise TypeError(f"not a mavlink_bridge.wire.messages record: {message!r}")
        values = _wire_values(layout, message)
        try:
            payload = layout.payload.pack(*values)
        except (struct.error, OverflowError) as error:
            raise ValueError(_misfit(layout, message)) from error
        payload = payload.rstrip(b"\x00") or b"\x00"  # MAVLink 2 truncation
        if self._signer is not None:
            return self._encode_signed(layout, payload, self._signer)
        body = (
            _HEADER_V2_REST.pack(
                len(payload),
                self._seq,
                self._system_id,
                self._component_id,
                layout.msg_id & 0xFFFF,
                layout.msg_id >> 16,
            )
            + payload
        )
        crc: int = _x25crc(body + layout.crc_extra).crc
        self._seq = (self._seq + 1) % 256
        return b"\xfd" + body + _CRC.pack(crc)

    def _encode_signed(self, layout: _Layout, payload: bytes, signer: Signer) -> bytes:
        body = (
            _HEADER_V2_REST_FLAGS.pack(
                len(payload),
                _IFLAG_SIGNED,
                self._seq,
                self._system_id,
                self._component_id,
                layout.msg_id & 0xFFFF,
                layout.msg_id >> 16,
            )
            + payload
        )
        crc: int = _x25crc(body + layout.crc_extra).crc
        self._seq = (self._seq + 1) % 256
        frame = b"\xfd" + body + _CRC.pack(crc)
        return frame + signer.signature(frame)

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
        """Check and decode one candidate frame; False if it cannot be trusted."""
        checksum = len(candidate) - _CHECKSUM - (_SIGNATURE if signed else 0)
        if candidate[0] == _STX_V2:
            header = _HEADER_V2
            system, component = candidate[5], candidate[6]
            msg_id = candidate[7] | candidate[8] << 8 | candidate[9] << 16
        else:
            header = _HEADER_V1
            system, component, msg_id = candidate[3], candidate[4], candidate[5]
        crc_extra = _CRC_EXTRA.get(msg_id)
        if crc_extra is None:
            return False  # a message id the dialect lacks: its checksum cannot be checked
        covered = candidate[1:checksum]
        covered.append(crc_extra)
        crc: int = _x25crc(covered).crc
        if crc != candidate[checksum] | candidate[checksum + 1] << 8:
            return False
        if header == _HEADER_V1:
            self._v1 += 1
        layout = _LAYOUTS_BY_ID.get(msg_id)
        if layout is None:
            self._unknown += 1
            return True
        payload = candidate[header:checksum]
        missing = layout.payload.size - len(payload)
        if missing > 0:  # a truncated MAVLink 2 payload, or a short MAVLink 1 one
            payload += bytes(missing)
        frames.append(
            Frame(
                src_system=system,
                src_component=component,
                message=_record(layout, layout.payload.unpack_from(payload)),
                signed=signed,
                raw=bytes(candidate),
            )
        )
        self._frames += 1
        return True
