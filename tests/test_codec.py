"""Tests of mavlink_bridge.wire.codec and the generated mavlink_bridge.wire.messages.

The round trips draw every field of every message across its whole wire range (ranges
read from pymavlink's ``fieldtypes``, independently of the codec's own tables). What the
codec writes is also read back by pymavlink's own stream parser, field by field, so that
a mistake the codec's encoder and decoder share (two fields swapped both ways) shows.
Stream tests feed the same bytes in different cuttings, with noise, bit errors, foreign
messages, signed and MAVLink 1 frames.
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import math
import re
import struct
from pathlib import Path
from typing import Any, TypeVar

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v10 import ardupilotmega as mav1
from pymavlink.dialects.v20 import ardupilotmega as mav

from mavlink_bridge.wire import gen_messages
from mavlink_bridge.wire.codec import _LAYOUTS, Codec, Frame, Stats, _chars
from mavlink_bridge.wire.messages import (
    BY_ID,
    Attitude,
    BatteryStatus,
    Heartbeat,
    Message,
    MissionItemInt,
    Statustext,
)

ROOT = Path(__file__).resolve().parent.parent

# Deterministic: every run draws the same examples, and nothing is written to disk.
PROPERTY = settings(max_examples=40)
STREAM = settings(max_examples=100)

RECORDS: list[type[Message]] = list(BY_ID.values())
M = TypeVar("M", bound=Message)
FLT_MAX = struct.unpack("<f", b"\xff\xff\x7f\x7f")[0]
# No start marker (0xFD, 0xFE) in here: after it, every false start in earlier noise has
# been refuted (the longest possible frame is 280 bytes).
FLUSH = bytes(280)

HEARTBEAT = Heartbeat(
    type=10, autopilot=3, base_mode=1, custom_mode=4, system_status=4, mavlink_version=3
)


# ---------------------------------------------------------------------------------------
# The wire layout, read from pymavlink for the test's own use.


def _wire_fields(record: type[Message] | type[M]) -> list[tuple[str, str, int]]:
    """(name, C type, array length) per field, in the record's order."""
    cls: Any = mav.mavlink_map[record.MSG_ID]
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    return [
        (str(n), str(t), int(lengths[n]))
        for n, t in zip(cls.fieldnames, cls.fieldtypes, strict=True)
    ]


def _int_range(c_type: str) -> tuple[int, int]:
    match = re.fullmatch(r"(u?)int(8|16|32|64)_t", c_type)
    assert match is not None, c_type
    bits = int(match.group(2))
    if match.group(1):
        return 0, 2**bits - 1
    return -(2 ** (bits - 1)), 2 ** (bits - 1) - 1


def _f32(v: float) -> float:
    result: float = struct.unpack("<f", struct.pack("<f", v))[0]
    return result


def _scalar(c_type: str) -> st.SearchStrategy[Any]:
    if c_type == "float":
        # Any float64 that float32 can hold (it comes back rounded), and the specials.
        return st.floats(min_value=-FLT_MAX, max_value=FLT_MAX) | st.sampled_from(
            [math.nan, -math.nan, math.inf, -math.inf]
        )
    if c_type == "double":
        return st.floats(allow_nan=True, allow_infinity=True)
    lo, hi = _int_range(c_type)
    return st.integers(lo, hi)


def _field_values(c_type: str, length: int) -> st.SearchStrategy[Any]:
    if c_type == "char":
        return st.text(st.characters(min_codepoint=1, max_codepoint=127), max_size=length)
    if length:
        return st.lists(_scalar(c_type), min_size=length, max_size=length).map(tuple)
    return _scalar(c_type)


def records_of(record: type[Message]) -> st.SearchStrategy[Message]:
    fields = {name: _field_values(t, n) for name, t, n in _wire_fields(record)}
    return st.fixed_dictionaries(fields).map(lambda values: record(**values))


any_record = st.sampled_from(RECORDS).flatmap(records_of)


def _zero_record(record: type[M]) -> M:
    """The record with every base field zero; extension fields left to their defaults."""
    values: dict[str, Any] = {}
    for field in dataclasses.fields(record):
        if field.default is not dataclasses.MISSING:
            continue
        name, c_type, length = next(w for w in _wire_fields(record) if w[0] == field.name)
        zero: Any = "" if c_type == "char" else 0.0 if c_type in ("float", "double") else 0
        values[name] = (zero,) * length if length and c_type != "char" else zero
    return record(**values)


def _expected(message: Message) -> Message:
    """What must come back: float32 fields rounded as float32."""
    changes: dict[str, Any] = {}
    for name, c_type, length in _wire_fields(type(message)):
        if c_type == "float":
            value = getattr(message, name)
            changes[name] = tuple(_f32(v) for v in value) if length else _f32(value)
    return dataclasses.replace(message, **changes)


def _value_key(value: object) -> object:
    """Equality that treats NaN as equal to NaN and tells -0.0 from 0.0, with the type."""
    if isinstance(value, tuple):
        return tuple(_value_key(v) for v in value)
    if isinstance(value, float):
        if math.isnan(value):
            return ("float", "nan")
        return ("float", value, math.copysign(1.0, value))
    return (type(value).__name__, value)


def key(message: Message) -> object:
    return (
        type(message).__name__,
        tuple(_value_key(getattr(message, f.name)) for f in dataclasses.fields(message)),
    )


def frame_key(frame: Frame) -> object:
    return (frame.src_system, frame.src_component, frame.signed, key(frame.message))


def _pymavlink_frame(message: Any, system: int = 42, component: int = 7) -> bytes:
    sender = mav.MAVLink(None, srcSystem=system, srcComponent=component)
    data: bytes = message.pack(sender)
    return data


# ---------------------------------------------------------------------------------------
# Round trips.


@pytest.mark.slow
@pytest.mark.parametrize("record", RECORDS, ids=lambda r: r.NAME)
@PROPERTY
@given(data=st.data())
def test_every_message_round_trips_over_its_wire_range(
    record: type[Message], data: st.DataObject
) -> None:
    message = data.draw(records_of(record))
    tx = Codec(1, 1)
    rx = Codec(255, 190)
    encoded = tx.encode(message)
    assert encoded[0] == 0xFD
    frames = rx.parse(encoded)
    assert [key(f.message) for f in frames] == [key(_expected(message))]
    assert (frames[0].src_system, frames[0].src_component, frames[0].signed) == (1, 1, False)
    assert rx.stats == Stats(frames=1, bad_crc=0, unknown=0, v1=0, bytes=len(encoded))


def _extreme_record(record: type[Message], high: bool) -> Message:
    """Fields near one end of their ranges, each different from the others (so that two
    fields swapped on the way would show): integers within 100 of their minimum or
    maximum, floats exactly representable, strings filling their field."""
    values: dict[str, Any] = {}
    for i, (name, c_type, length) in enumerate(_wire_fields(record)):
        if c_type == "char":
            values[name] = chr((ord("A") if high else ord("a")) + i % 26) * length
            continue
        elements = []
        for j in range(max(length, 1)):
            k = (i + j) % 100
            if c_type == "float":
                elements.append(-FLT_MAX / 2**k if high else 2.0**-20 * (k + 1))
            elif c_type == "double":
                elements.append(-1.7e308 / 2**k if high else 0.1 * (k + 1))
            else:
                lo, hi = _int_range(c_type)
                elements.append(hi - k if high else lo + k)
        values[name] = tuple(elements) if length else elements[0]
    return record(**values)


@pytest.mark.parametrize("high", [False, True], ids=["low", "high"])
@pytest.mark.parametrize("record", RECORDS, ids=lambda r: r.NAME)
def test_pymavlink_reads_what_the_codec_writes(record: type[Message], high: bool) -> None:
    message = _extreme_record(record, high)
    peer: Any = mav.MAVLink(None)
    peer.robust_parsing = True
    decoded = peer.parse_buffer(Codec(3, 1).encode(message))
    assert decoded is not None and len(decoded) == 1
    assert decoded[0].get_type() == record.NAME
    assert (decoded[0].get_srcSystem(), decoded[0].get_srcComponent()) == (3, 1)
    for name, c_type, length in _wire_fields(record):
        theirs = getattr(decoded[0], name)
        if length and c_type != "char":
            theirs = tuple(theirs)
        assert theirs == getattr(message, name), name


@pytest.mark.parametrize("record", RECORDS, ids=lambda r: r.NAME)
def test_extension_fields_and_only_they_default_to_zero(record: type[Message]) -> None:
    cls: Any = mav.mavlink_map[record.MSG_ID]
    params = inspect.signature(cls.__init__).parameters
    pymavlink_defaults = {
        n: (tuple(p.default) if isinstance(p.default, list | tuple) else p.default)
        for n, p in params.items()
        if p.default is not inspect.Parameter.empty
    }
    ours = {
        f.name: f.default
        for f in dataclasses.fields(record)
        if f.default is not dataclasses.MISSING
    }
    assert ours == pymavlink_defaults
    # And a record built without them travels.
    message = _zero_record(record)
    assert [key(f.message) for f in Codec(1, 1).parse(Codec(1, 1).encode(message))] == [
        key(message)
    ]


def test_mavlink1_frame_is_decoded_and_counted() -> None:
    sender = mav1.MAVLink(None, srcSystem=255, srcComponent=190)
    legacy = sender.mission_item_int_encode(
        1, 1, 3, 6, 16, 0, 1, 0.0, 2.0, 0.0, 0.0, 473977420, 85455940, 30.0
    )
    data = legacy.pack(sender)
    assert data[0] == 0xFE
    rx = Codec(1, 1)
    frames = rx.parse(data + Codec(9, 1).encode(HEARTBEAT))
    assert [f.message for f in frames] == [
        MissionItemInt(
            target_system=1,
            target_component=1,
            seq=3,
            frame=6,
            command=16,
            current=0,
            autocontinue=1,
            param1=0.0,
            param2=2.0,
            param3=0.0,
            param4=0.0,
            x=473977420,
            y=85455940,
            z=30.0,
            mission_type=0,  # not in MAVLink 1: the default
        ),
        HEARTBEAT,
    ]
    assert (frames[0].src_system, frames[0].src_component) == (255, 190)
    assert rx.stats == Stats(frames=2, bad_crc=0, unknown=0, v1=1, bytes=len(data) + 21)
    # The v2 dialect's own MAVLink 1 mode gives the same.
    forced = mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(
        mav.MAVLink(None, 255, 190), force_mavlink1=True
    )
    assert forced[0] == 0xFE
    assert [f.message.NAME for f in rx.parse(forced)] == ["HEARTBEAT"]
    assert rx.stats.v1 == 2


def test_signed_frame_is_decoded_and_marked_signed() -> None:
    sender = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    sender.signing.secret_key = bytes(range(32))
    sender.signing.sign_outgoing = True
    sender.signing.timestamp = 1
    data = mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(sender)
    assert data[2] & 0x01
    (frame,) = Codec(1, 1).parse(data)
    assert frame.signed
    assert frame.message == Heartbeat(
        type=6, autopilot=8, base_mode=0, custom_mode=0, system_status=0, mavlink_version=3
    )


# ---------------------------------------------------------------------------------------
# pymavlink as the reference. The codec packs, checks and unpacks by itself, from layouts
# it reads out of pymavlink once at import; pymavlink's own pack and decode must agree
# with it byte for byte and value for value.

DIALECT_IDS = sorted(int(i) for i in mav.mavlink_map)
OTHER_DIALECT_IDS = [i for i in DIALECT_IDS if i not in BY_ID]


def _zero_value(c_type: str, length: int) -> Any:
    zero: Any = "" if c_type == "char" else 0.0 if c_type in ("float", "double") else 0
    return (zero,) * length if length and c_type != "char" else zero


def sparse_records_of(record: type[Message]) -> st.SearchStrategy[Message]:
    """Like ``records_of``, but each field is zero about half the time, so that MAVLink 2
    payload truncation (trailing zero bytes cut) cuts anything from nothing to all."""
    fields = {
        name: st.just(_zero_value(t, n)) | _field_values(t, n)
        for name, t, n in _wire_fields(record)
    }
    return st.fixed_dictionaries(fields).map(lambda values: record(**values))


def _pymavlink_message(message: Message) -> Any:
    """pymavlink's message object of the same values (chars as bytes, arrays as lists)."""
    args: list[Any] = []
    for name, c_type, length in _wire_fields(type(message)):
        value = getattr(message, name)
        if c_type == "char":
            value = value.encode("ascii")
        elif length:
            value = list(value)
        args.append(value)
    return mav.mavlink_map[message.MSG_ID](*args)


def _pymavlink_key(decoded: Any, record: type[Message]) -> object:
    """A message pymavlink decoded, compared as ``key`` compares a record."""
    values: list[object] = []
    for name, c_type, length in _wire_fields(record):
        value = getattr(decoded, name)
        if c_type == "char" and isinstance(value, bytes):  # older pymavlink gives bytes
            value = value.split(b"\x00", 1)[0].decode("ascii", errors="replace")
        elif length and c_type != "char":
            value = tuple(value)
        values.append(value)
    return (record.__name__, tuple(_value_key(v) for v in values))


def _frame_of(
    msg_id: int,
    payload: bytes,
    crc_extra: int,
    *,
    v1: bool = False,
    signature: bytes = b"",
    seq: int = 0,
    system: int = 9,
    component: int = 1,
) -> bytes:
    """A frame with a good checksum (pymavlink's CRC) around any payload, signed or not."""
    if v1:
        header = bytes([0xFE, len(payload), seq, system, component, msg_id])
    else:
        flags = 0x01 if signature else 0
        header = bytes([0xFD, len(payload), flags, 0, seq, system, component])
        header += msg_id.to_bytes(3, "little")
    crc = mav.x25crc(header[1:] + payload)
    crc.accumulate(bytes([crc_extra]))
    return header + payload + int(crc.crc).to_bytes(2, "little") + signature


@pytest.mark.parametrize("record", RECORDS, ids=lambda r: r.NAME)
def test_the_precomputed_layout_is_pymavlinks(record: type[Message]) -> None:
    cls: Any = mav.mavlink_map[record.MSG_ID]
    layout = _LAYOUTS[record]
    assert (layout.name, layout.msg_id) == (record.NAME, record.MSG_ID)
    assert layout.payload.format == cls.unpacker.format
    assert layout.payload.size == cls.unpacker.size  # the full payload length
    assert layout.crc_extra == bytes([cls.crc_extra])
    assert list(layout.wire_names) == list(cls.ordered_fieldnames)
    # Extensions are on the wire after the base fields, in XML order, not sorted by size.
    fields = dataclasses.fields(record)
    extensions = [f.name for f in fields if f.default is not dataclasses.MISSING]
    assert list(layout.wire_names[len(layout.wire_names) - len(extensions) :]) == extensions
    assert [f.name for f in layout.fields] == [f.name for f in fields]


@pytest.mark.slow
@pytest.mark.parametrize("record", RECORDS, ids=lambda r: r.NAME)
@PROPERTY
@given(data=st.data())
def test_encode_is_pymavlinks_pack_and_parse_its_decode(
    record: type[Message], data: st.DataObject
) -> None:
    message = data.draw(sparse_records_of(record))
    system = data.draw(st.integers(1, 255))
    component = data.draw(st.integers(0, 255))
    seq = data.draw(st.integers(0, 255))
    tx = Codec(system, component)
    for _ in range(seq):
        tx.encode(HEARTBEAT)
    ours = tx.encode(message)
    sender = mav.MAVLink(None, srcSystem=system, srcComponent=component)
    sender.seq = seq
    assert ours == _pymavlink_message(message).pack(sender)
    decoded: Any = mav.MAVLink(None).decode(bytearray(ours))
    (frame,) = Codec(1, 1).parse(ours)
    assert key(frame.message) == _pymavlink_key(decoded, record)
    assert (frame.src_system, frame.src_component, frame.raw) == (system, component, ours)
    assert (decoded.get_srcSystem(), decoded.get_srcComponent(), decoded.get_seq()) == (
        system,
        component,
        seq,
    )


@pytest.mark.slow
def test_all_zero_payloads_keep_one_byte_as_pymavlink_does() -> None:
    for record in RECORDS:
        message = _zero_record(record)
        ours = Codec(1, 1).encode(message)
        assert ours == _pymavlink_message(message).pack(mav.MAVLink(None, 1, 1)), record.NAME
        assert ours[1] == 1 and ours[10] == 0, record.NAME


@pytest.mark.parametrize("record", RECORDS, ids=lambda r: r.NAME)
@PROPERTY
@given(data=st.data())
def test_parse_agrees_with_pymavlinks_decode_on_any_payload(
    record: type[Message], data: st.DataObject
) -> None:
    # Any payload bytes (NaNs, non-ASCII chars), any length: truncated, empty, full, or
    # longer than the message (pymavlink ignores the excess); MAVLink 1 and 2, signed.
    full = int(mav.mavlink_map[record.MSG_ID].unpacker.size)
    payload = data.draw(st.binary(max_size=min(255, full + 8)))
    v1 = record.MSG_ID < 256 and data.draw(st.booleans())
    signature = b"" if v1 else data.draw(st.sampled_from([b"", bytes(range(13))]))
    system = data.draw(st.integers(0, 255))
    component = data.draw(st.integers(0, 255))
    extra = int(mav.mavlink_map[record.MSG_ID].crc_extra)
    frame = _frame_of(
        record.MSG_ID,
        payload,
        extra,
        v1=v1,
        signature=signature,
        system=system,
        component=component,
    )
    decoded: Any = mav.MAVLink(None).decode(bytearray(frame))
    rx = Codec(1, 1)
    (ours,) = rx.parse(frame)
    assert key(ours.message) == _pymavlink_key(decoded, record)
    assert (ours.src_system, ours.src_component) == (system, component)
    assert (ours.signed, ours.raw) == (bool(signature), frame)
    assert rx.stats == Stats(frames=1, bad_crc=0, unknown=0, v1=int(v1), bytes=len(frame))


def test_a_short_mavlink1_payload_is_zero_padded_as_pymavlink_does() -> None:
    # HEARTBEAT on the wire: custom_mode (uint32), type, autopilot, base_mode,
    # system_status, mavlink_version. MAVLink 1 does not truncate, but a short payload
    # is still read zero-padded, by pymavlink and so by the codec.
    frame = _frame_of(0, b"\x04\x00\x00\x00\x0a", 50, v1=True, system=255, component=190)
    assert mav.MAVLink_heartbeat_message.crc_extra == 50
    decoded: Any = mav.MAVLink(None).decode(bytearray(frame))
    expected = Heartbeat(
        type=10, autopilot=0, base_mode=0, custom_mode=4, system_status=0, mavlink_version=0
    )
    assert _pymavlink_key(decoded, Heartbeat) == key(expected)
    rx = Codec(1, 1)
    assert [f.message for f in rx.parse(frame)] == [expected]
    assert rx.stats == Stats(frames=1, bad_crc=0, unknown=0, v1=1, bytes=len(frame))


@STREAM
@given(
    msg_id=st.sampled_from(OTHER_DIALECT_IDS),
    payload=st.binary(max_size=255),
    v1=st.booleans(),
)
def test_good_frames_of_other_dialect_messages_are_counted_unknown(
    msg_id: int, payload: bytes, v1: bool
) -> None:
    v1 = v1 and msg_id < 256
    frame = _frame_of(msg_id, payload, int(mav.mavlink_map[msg_id].crc_extra), v1=v1)
    decoded: Any = mav.MAVLink(None).decode(bytearray(frame))
    assert decoded.get_type() == mav.mavlink_map[msg_id].msgname  # pymavlink takes it
    rx = Codec(1, 1)
    assert rx.parse(frame) == []
    assert rx.stats == Stats(frames=0, bad_crc=0, unknown=1, v1=int(v1), bytes=len(frame))


@pytest.mark.slow
@STREAM
@given(
    msg_id=st.integers(0, 2**24 - 1).filter(lambda i: i not in mav.mavlink_map),
    crc_extra=st.integers(0, 255),
    payload=st.binary(max_size=255),
)
def test_frames_of_ids_the_dialect_lacks_are_counted_bad_crc(
    msg_id: int, crc_extra: int, payload: bytes
) -> None:
    frame = _frame_of(msg_id, payload, crc_extra)
    assert isinstance(mav.MAVLink(None).decode(bytearray(frame)), mav.MAVLink_unknown)
    rx = Codec(1, 1)
    good = Codec(1, 1).encode(HEARTBEAT)
    assert [f.message for f in rx.parse(frame + good + FLUSH)] == [HEARTBEAT]
    assert rx.stats.bad_crc >= 1
    assert (rx.stats.frames, rx.stats.unknown) == (1, 0)


def test_encode_and_parse_make_no_pymavlink_objects(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(*args: object, **kwargs: object) -> None:
        raise AssertionError("a pymavlink object was made at run time")

    monkeypatch.setattr(mav.MAVLink_message, "__init__", refuse)
    monkeypatch.setattr(mav.MAVLink, "__init__", refuse)
    messages = [_zero_record(r) for r in RECORDS] + [_extreme_record(r, True) for r in RECORDS]
    tx = Codec(1, 1)
    rx = Codec(1, 1)
    frames = rx.parse(b"".join(tx.encode(m) for m in messages))
    assert [key(f.message) for f in frames] == [key(_expected(m)) for m in messages]


# ---------------------------------------------------------------------------------------
# Encoding.


def test_frames_carry_our_ids_and_sequence_mod_256() -> None:
    tx = Codec(7, 1)
    frames = [tx.encode(HEARTBEAT) for _ in range(600)]
    assert all(f[0] == 0xFD for f in frames)
    assert [f[4] for f in frames] == [i % 256 for i in range(600)]
    assert {(f[5], f[6]) for f in frames} == {(7, 1)}


@pytest.mark.parametrize(
    "message",
    [
        dataclasses.replace(HEARTBEAT, custom_mode=-1),
        dataclasses.replace(HEARTBEAT, custom_mode=2**32),
        dataclasses.replace(HEARTBEAT, type=1.5),  # type: ignore[arg-type]
        Statustext(severity=2, text="x" * 51),
        Statustext(severity=2, text="température"),
        Statustext(severity=2, text="a\x00b"),
        dataclasses.replace(_zero_record(Attitude), roll=1e39),
        dataclasses.replace(_zero_record(BatteryStatus), voltages=(0,) * 9),
        dataclasses.replace(_zero_record(BatteryStatus), voltages=(0,) * 11),
    ],
    ids=[
        "uint32-negative",
        "uint32-too-big",
        "float-in-int",
        "text-too-long",
        "text-not-ascii",
        "text-with-nul",
        "float32-overflow",
        "array-short",
        "array-long",
    ],
)
def test_encode_refuses_what_the_wire_cannot_carry(message: Message) -> None:
    tx = Codec(1, 1)
    with pytest.raises(ValueError, match=message.NAME):
        tx.encode(message)
    assert tx.encode(HEARTBEAT)[4] == 0  # a refused record uses no sequence number


def test_the_longest_text_fits_exactly() -> None:
    message = Statustext(severity=6, text="y" * 50)
    (frame,) = Codec(1, 1).parse(Codec(1, 1).encode(message))
    assert frame.message == message


def test_encode_refuses_anything_but_a_record() -> None:
    with pytest.raises(TypeError):
        Codec(1, 1).encode(object())  # type: ignore[arg-type]


@pytest.mark.parametrize(("system", "component"), [(0, 1), (256, 1), (1, -1), (1, 256), (-5, 0)])
def test_ids_are_validated(system: int, component: int) -> None:
    with pytest.raises(ValueError):
        Codec(system, component)


def test_extreme_ids_are_accepted() -> None:
    assert (Codec(255, 0).system_id, Codec(1, 255).component_id) == (255, 255)


# ---------------------------------------------------------------------------------------
# Parsing a stream.


def _stream(messages: list[Message]) -> bytes:
    tx = Codec(1, 1)
    return b"".join(tx.encode(m) for m in messages)


def test_byte_at_a_time_gives_the_same_frames_as_one_chunk() -> None:
    messages = [_zero_record(r) for r in RECORDS]
    data = _stream(messages)
    whole = Codec(1, 1)
    one_chunk = whole.parse(data)
    trickle = Codec(1, 1)
    byte_by_byte = [f for i in range(len(data)) for f in trickle.parse(data[i : i + 1])]
    assert [frame_key(f) for f in byte_by_byte] == [frame_key(f) for f in one_chunk]
    assert [key(f.message) for f in one_chunk] == [key(m) for m in messages]
    assert (
        trickle.stats
        == whole.stats
        == Stats(frames=len(RECORDS), bad_crc=0, unknown=0, v1=0, bytes=len(data))
    )


@pytest.mark.slow
@STREAM
@given(messages=st.lists(any_record, min_size=1, max_size=6), data=st.data())
def test_a_stream_cut_anywhere_gives_the_same_frames(
    messages: list[Message], data: st.DataObject
) -> None:
    stream = _stream(messages)
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=12)))
    rx = Codec(1, 1)
    frames = [
        f
        for a, b in zip([0, *cuts], [*cuts, len(stream)], strict=True)
        for f in rx.parse(stream[a:b])
    ]
    assert [key(f.message) for f in frames] == [key(_expected(m)) for m in messages]
    assert rx.stats.bytes == len(stream)


@pytest.mark.slow
@STREAM
@given(noise=st.binary(max_size=4096))
def test_arbitrary_bytes_never_raise(noise: bytes) -> None:
    rx = Codec(1, 1)
    rx.parse(noise)
    rx.parse(noise[::-1])
    rx.parse(FLUSH)
    assert rx.stats.bytes == 2 * len(noise) + len(FLUSH)


@pytest.mark.slow
@STREAM
@given(frames=st.lists(any_record, min_size=1, max_size=4), data=st.data())
def test_frames_with_arbitrary_byte_errors_never_raise(
    frames: list[Message], data: st.DataObject
) -> None:
    stream = bytearray(_stream(frames))
    for _ in range(data.draw(st.integers(1, 8))):
        stream[data.draw(st.integers(0, len(stream) - 1))] = data.draw(st.integers(0, 255))
    Codec(1, 1).parse(bytes(stream) + FLUSH)


@pytest.mark.slow
@STREAM
@given(
    pieces=st.lists(st.tuples(st.binary(max_size=600), any_record), min_size=1, max_size=4),
    tail=st.binary(max_size=600),
)
def test_frames_embedded_in_noise_are_recovered(
    pieces: list[tuple[bytes, Message]], tail: bytes
) -> None:
    tx = Codec(1, 1)
    stream = b"".join(noise + tx.encode(m) for noise, m in pieces) + tail + FLUSH
    rx = Codec(1, 1)
    frames = rx.parse(stream)
    assert [key(f.message) for f in frames] == [key(_expected(m)) for _, m in pieces]


def test_pymavlinks_own_parser_loses_frames_behind_noise() -> None:
    """Why the codec frames the stream itself (a record of pymavlink's behaviour)."""
    noise = b"\xfd\xff" + bytes(10)  # a start marker claiming a 255-byte payload
    good = Codec(1, 1).encode(HEARTBEAT)
    stream = noise + good * 20 + FLUSH
    peer: Any = mav.MAVLink(None)
    peer.robust_parsing = True
    theirs = [m.get_type() for m in peer.parse_buffer(stream) or []]
    assert theirs.count("HEARTBEAT") < 20
    assert [f.message for f in Codec(1, 1).parse(stream)] == [HEARTBEAT] * 20


def test_every_single_bit_error_drops_that_frame_and_only_it() -> None:
    tx = Codec(1, 1)
    victim = tx.encode(Statustext(severity=4, text="Lost GPS"))
    after = tx.encode(HEARTBEAT)
    for i in range(len(victim)):
        for bit in range(8):
            corrupted = bytearray(victim)
            corrupted[i] ^= 1 << bit
            rx = Codec(1, 1)
            frames = rx.parse(bytes(corrupted) + after + FLUSH)
            assert [f.message for f in frames] == [HEARTBEAT], (i, bit)
            if corrupted[0] in (0xFD, 0xFE):
                assert rx.stats.bad_crc >= 1, (i, bit)


def test_a_flipped_payload_byte_is_counted_in_bad_crc() -> None:
    tx = Codec(1, 1)
    frame = bytearray(tx.encode(HEARTBEAT))
    assert not {0xFD, 0xFE} & set(frame[1:])  # so the count below is exact
    frame[12] ^= 0x10
    rx = Codec(1, 1)
    good = tx.encode(HEARTBEAT)
    assert rx.parse(bytes(frame) + good) == [
        Frame(src_system=1, src_component=1, message=HEARTBEAT, signed=False, raw=good)
    ]
    assert rx.stats == Stats(frames=1, bad_crc=1, unknown=0, v1=0, bytes=2 * len(frame))


def test_a_message_outside_the_list_is_counted_unknown() -> None:
    assert mav.MAVLINK_MSG_ID_WIND not in BY_ID
    wind = _pymavlink_frame(mav.MAVLink_wind_message(90.0, 3.0, 0.0))
    rx = Codec(1, 1)
    frames = rx.parse(wind + Codec(1, 1).encode(HEARTBEAT))
    assert [f.message for f in frames] == [HEARTBEAT]
    assert rx.stats == Stats(frames=1, bad_crc=0, unknown=1, v1=0, bytes=len(wind) + 21)


def test_a_message_id_the_dialect_lacks_cannot_be_checked_and_is_dropped() -> None:
    good = bytearray(Codec(1, 1).encode(HEARTBEAT))
    alien = bytearray(good)
    alien[7:10] = (0xABCDEF).to_bytes(3, "little")  # no such message in the dialect
    rx = Codec(1, 1)
    assert [f.message for f in rx.parse(bytes(alien + good))] == [HEARTBEAT]
    assert (rx.stats.bad_crc, rx.stats.unknown) == (1, 0)


def test_a_frame_with_unknown_incompatibility_flags_is_dropped() -> None:
    # MAVLink 2 receivers must drop frames with incompat flags they do not know, even
    # with a good checksum (made here with pymavlink's own CRC).
    good = bytearray(Codec(1, 1).encode(HEARTBEAT))
    odd = bytearray(good)
    odd[2] = 0x02
    crc = mav.x25crc(bytes(odd[1:-2]))
    crc.accumulate(bytes([mav.MAVLink_heartbeat_message.crc_extra]))
    odd[-2:] = crc.crc.to_bytes(2, "little")
    peer: Any = mav.MAVLink(None)
    assert peer.decode(odd).get_type() == "HEARTBEAT"  # the checksum is good
    rx = Codec(1, 1)
    assert [f.message for f in rx.parse(bytes(odd + good))] == [HEARTBEAT]
    assert rx.stats.bad_crc == 1


def test_stats_are_a_frozen_snapshot() -> None:
    rx = Codec(1, 1)
    before = rx.stats
    rx.parse(Codec(1, 1).encode(HEARTBEAT))
    assert before == Stats(frames=0, bad_crc=0, unknown=0, v1=0, bytes=0)
    assert rx.stats.frames == 1
    with pytest.raises(dataclasses.FrozenInstanceError):
        before.frames = 3  # type: ignore[misc]


@pytest.mark.parametrize(
    ("raw", "text"),
    [("GPS\x00\x00", "GPS"), (b"GPS\x00\x00", "GPS"), (bytearray(b"A\x00B"), "A"), (b"", "")],
)
def test_char_fields_become_nul_free_str_from_str_or_bytes(raw: object, text: str) -> None:
    # pymavlink hands char fields over as str or as bytes depending on its version.
    assert _chars(raw) == text


# ---------------------------------------------------------------------------------------
# The generated module and the import boundary.


def test_committed_messages_match_the_generator() -> None:
    committed = (ROOT / "mavlink_bridge" / "wire" / "messages.py").read_text()
    assert committed == gen_messages.render(), f"regenerate with: {gen_messages.COMMAND}"


def test_every_listed_message_is_generated() -> None:
    assert gen_messages.missing_messages() == ()
    assert [r.NAME for r in RECORDS] == list(gen_messages.MESSAGE_NAMES)
    for msg_id, record in BY_ID.items():
        assert record.MSG_ID == msg_id == mav.mavlink_map[msg_id].id
        assert all(f.kw_only for f in dataclasses.fields(record))
        message = _zero_record(record)
        assert not hasattr(message, "__dict__")  # slots
        with pytest.raises(dataclasses.FrozenInstanceError):
            setattr(message, dataclasses.fields(record)[0].name, 0)


def _imports_pymavlink(path: Path) -> bool:
    tree = ast.parse(path.read_text(), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            names = [node.module or ""]
        elif isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant):
            names = [str(node.args[0].value)]  # importlib.import_module("pymavlink…")
        else:
            continue
        if any(n == "pymavlink" or n.startswith("pymavlink.") for n in names):
            return True
    return False


@pytest.mark.slow
def test_only_the_codec_and_its_generators_import_pymavlink() -> None:
    allowed = {
        ROOT / "mavlink_bridge" / "wire" / "codec.py",
        ROOT / "mavlink_bridge" / "wire" / "gen_messages.py",
        ROOT / "mavlink_bridge" / "wire" / "gen_enums.py",
    }
    assert all(_imports_pymavlink(path) for path in allowed)  # the scan does see imports
    offenders = [
        str(path.relative_to(ROOT))
        for package in ("autopilot", "sitl", "rover", "mavlink_bridge")
        for path in sorted((ROOT / package).rglob("*.py"))
        if path not in allowed and _imports_pymavlink(path)
    ]
    assert offenders == []


def test_raw_is_the_frame_as_it_arrived_for_forwarding() -> None:
    tx = Codec(7, 3)
    sent = tx.encode(Statustext(severity=4, text="forward me"))
    (frame,) = Codec(1, 1).parse(b"\x00noise" + sent + FLUSH)
    assert frame.raw == sent
    (again,) = Codec(1, 1).parse(frame.raw + FLUSH)
    assert again.message == frame.message and again.src_system == 7
