"""MAVLink FTP (sans-IO): QGroundControl's parameter download, ArduPilot's NAK codes, logs."""

from __future__ import annotations

import struct
import zlib

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot.parameters import default_store
from mavlink_bridge.services.ftp_service import (
    DATA_BYTES,
    ERR_EOF,
    ERR_FAIL,
    ERR_FAIL_ERRNO,
    ERR_FILE_NOT_FOUND,
    ERR_INVALID_DATA_SIZE,
    ERR_INVALID_SESSION,
    HEADER,
    OP_ACK,
    OP_BURST_READ_FILE,
    OP_CALC_FILE_CRC32,
    OP_CREATE_DIRECTORY,
    OP_CREATE_FILE,
    OP_LIST_DIRECTORY,
    OP_NAK,
    OP_NONE,
    OP_OPEN_FILE_RO,
    OP_OPEN_FILE_WO,
    OP_READ_FILE,
    OP_REMOVE_FILE,
    OP_RENAME,
    OP_RESET_SESSIONS,
    OP_TERMINATE_SESSION,
    OP_TRUNCATE_FILE,
    OP_WRITE_FILE,
    PARAM_MAGIC,
    PARAM_MAGIC_DEFAULTS,
    FtpService,
    pack_params,
    unpack_params,
)
from mavlink_bridge.services.log_service import LogFile
from mavlink_bridge.wire.codec import Frame
from mavlink_bridge.wire.messages import FileTransferProtocol

LINK = "udpin:0.0.0.0:14550<127.0.0.1:5000"


class Reply:
    def __init__(self, message: FileTransferProtocol, to: str | None) -> None:
        raw = bytes(message.payload)
        (
            self.seq,
            self.session,
            self.opcode,
            self.size,
            self.req_opcode,
            self.burst_complete,
            _,
            self.offset,
        ) = HEADER.unpack_from(raw)
        self.data = raw[HEADER.size : HEADER.size + self.size]
        self.target = (message.target_system, message.target_component)
        self.to = to

    @property
    def nak(self) -> tuple[int, ...] | None:
        return tuple(self.data) if self.opcode == OP_NAK else None


class Logs:
    def __init__(self, files: dict[str, bytes]) -> None:
        self.files = files

    def logs(self) -> list[LogFile]:
        return [LogFile(name=n, size_bytes=len(d), mtime_s=0) for n, d in self.files.items()]

    def read(self, name: str, offset: int, size: int) -> bytes:
        return self.files[name][offset : offset + size]

    def erase(self) -> int:
        return 0


class Client:
    """A ground station's side: one request at a time, replies drained at each deadline."""

    def __init__(self, service: FtpService) -> None:
        self.service = service
        self.seq = 0
        self.now = 0.0

    def send(
        self,
        opcode: int,
        *,
        session: int = 0,
        size: int | None = None,
        offset: int = 0,
        data: bytes = b"",
        seq: int | None = None,
    ) -> list[Reply]:
        self.seq = self.seq + 1 if seq is None else seq
        payload = HEADER.pack(
            self.seq, session, opcode, len(data) if size is None else size, 0, 0, 0, offset
        )
        payload = (payload + data).ljust(251, b"\x00")
        message = FileTransferProtocol(
            target_network=0, target_system=1, target_component=1, payload=tuple(payload)
        )
        self.service.receive(
            Frame(src_system=255, src_component=190, message=message, signed=False), LINK, self.now
        )
        return self.drain()

    def drain(self) -> list[Reply]:
        replies: list[Reply] = []
        for _ in range(100_000):
            for out in self.service.messages_to_send(self.now):
                assert isinstance(out.message, FileTransferProtocol)
                replies.append(Reply(out.message, out.to))
            deadline = self.service.next_deadline()
            if deadline is None:
                break
            self.now = max(self.now, deadline)
        return replies


def service_with(files: dict[str, bytes] | None = None) -> FtpService:
    service = FtpService(default_store(), 1, 1)
    if files is not None:
        service.logs = Logs(files)
    return service


def one(replies: list[Reply]) -> Reply:
    assert len(replies) == 1, [(r.opcode, r.data) for r in replies]
    return replies[0]


def test_qgroundcontrols_parameter_download() -> None:
    """OpenFileRO, BurstReadFile until the EOF NAK, ResetSessions (QGC's FTPManager)."""
    store = default_store()
    store.set("WP_RADIUS", 3.5)
    service = FtpService(store, 1, 1)
    client = Client(service)
    path = b"@PARAM/param.pck?withdefaults=1"
    opened = one(client.send(OP_OPEN_FILE_RO, data=path))
    assert (opened.opcode, opened.size, opened.seq, opened.to) == (OP_ACK, 4, 2, LINK)
    assert opened.target == (255, 190)
    (announced,) = struct.unpack("<I", opened.data)
    burst = client.send(OP_BURST_READ_FILE, session=opened.session, size=DATA_BYTES)
    *acks, eof = burst
    assert [r.seq for r in burst] == list(range(client.seq + 1, client.seq + 1 + len(burst)))
    assert all(r.opcode == OP_ACK for r in acks)
    assert [r.burst_complete for r in acks] == [0] * (len(acks) - 1) + [1]
    assert eof.nak == (ERR_EOF,)
    data = b"".join(r.data for r in acks)
    assert [r.offset for r in acks] == [i * DATA_BYTES for i in range(len(acks))]
    assert len(data) == announced  # the exact size, where ArduPilot gives an estimate
    assert data[:2] == struct.pack("<H", PARAM_MAGIC_DEFAULTS)
    total, params = unpack_params(data)
    assert total == len(store.specs) == len(params)
    assert params["WP_RADIUS"] == (3.5, 2.0)
    assert params["FS_ACTION"][1] is None  # a default only where the value differs
    reset = one(client.send(OP_RESET_SESSIONS))
    assert reset.opcode == OP_ACK
    assert one(client.send(OP_READ_FILE, size=DATA_BYTES)).nak == (ERR_FILE_NOT_FOUND,)


def test_gaps_are_refilled_with_reads_of_the_same_size() -> None:
    client = Client(service_with())
    one(client.send(OP_OPEN_FILE_RO, data=b"@PARAM/param.pck"))
    whole = b"".join(
        r.data for r in client.send(OP_BURST_READ_FILE, size=DATA_BYTES) if r.opcode == OP_ACK
    )
    again = one(client.send(OP_READ_FILE, size=DATA_BYTES, offset=DATA_BYTES))
    assert (again.offset, again.data) == (DATA_BYTES, whole[DATA_BYTES : 2 * DATA_BYTES])
    # Another size would move the padding: ArduPilot refuses it with EINVAL.
    assert one(client.send(OP_READ_FILE, size=100)).nak == (ERR_FAIL_ERRNO, 22)
    assert one(client.send(OP_READ_FILE, size=DATA_BYTES, offset=10**6)).nak == (ERR_EOF,)
    assert whole[:2] == struct.pack("<H", PARAM_MAGIC)


def test_nak_codes_are_ardupilots_choices() -> None:
    client = Client(service_with({"run-0001.tlog": b"abc"}))
    assert one(client.send(OP_READ_FILE, size=10)).nak == (ERR_FILE_NOT_FOUND,)
    assert one(client.send(OP_BURST_READ_FILE, size=10)).nak == (ERR_FILE_NOT_FOUND,)
    assert one(client.send(OP_READ_FILE, size=240)).nak == (ERR_INVALID_DATA_SIZE,)
    assert one(client.send(OP_OPEN_FILE_RO, data=b"/nothere")).nak == (ERR_FILE_NOT_FOUND,)
    assert one(client.send(OP_OPEN_FILE_RO, size=0, data=b"x")).nak == (ERR_INVALID_DATA_SIZE,)
    assert one(client.send(OP_OPEN_FILE_RO, size=3, data=b"/abcd")).nak == (ERR_INVALID_DATA_SIZE,)
    assert one(client.send(OP_LIST_DIRECTORY, data=b"@PARAM")).nak == (ERR_FILE_NOT_FOUND,)
    assert one(client.send(OP_NONE)).opcode == OP_ACK
    assert one(client.send(77)).nak == (ERR_FAIL,)
    assert one(client.send(OP_TRUNCATE_FILE, data=b"logs/run-0001.tlog")).nak == (ERR_FAIL,)
    assert one(client.send(OP_WRITE_FILE, data=b"abc")).nak == (ERR_FILE_NOT_FOUND,)
    erofs = (ERR_FAIL_ERRNO, 30)
    assert one(client.send(OP_CREATE_FILE, data=b"@PARAM/param.pck")).nak == erofs
    assert one(client.send(OP_CREATE_FILE, data=b"logs/new.tlog")).nak == erofs
    assert one(client.send(OP_CREATE_DIRECTORY, data=b"logs/d")).nak == erofs
    assert one(client.send(OP_REMOVE_FILE, data=b"logs/run-0001.tlog")).nak == erofs
    assert one(client.send(OP_REMOVE_FILE, data=b"logs/none.tlog")).nak == (ERR_FILE_NOT_FOUND,)
    assert one(client.send(OP_OPEN_FILE_WO, data=b"@PARAM/param.pck")).nak == erofs
    assert one(client.send(OP_RENAME, data=b"logs/run-0001.tlog\x00logs/x\x00")).nak == erofs
    # ACK and NAK from a client are never answered.
    assert client.send(OP_ACK) == [] and client.send(OP_NAK) == []


def test_one_session_at_a_time_as_ardupilot() -> None:
    client = Client(service_with())
    assert one(client.send(OP_OPEN_FILE_RO, data=b"@PARAM/param.pck")).opcode == OP_ACK
    assert one(client.send(OP_OPEN_FILE_RO, data=b"@PARAM/param.pck")).nak == (ERR_FAIL,)
    other = one(client.send(OP_OPEN_FILE_RO, session=1, data=b"@PARAM/param.pck"))
    assert (other.session, other.nak) == (1, (ERR_INVALID_SESSION,))
    assert one(client.send(OP_READ_FILE, session=5, size=10)).nak == (ERR_INVALID_SESSION,)
    # Listing and terminating another session leave the open file alone.
    assert one(client.send(OP_LIST_DIRECTORY, session=3, data=b"/")).opcode == OP_ACK
    assert one(client.send(OP_TERMINATE_SESSION, session=3)).opcode == OP_ACK
    assert one(client.send(OP_READ_FILE, size=DATA_BYTES)).opcode == OP_ACK
    # After 3 s without traffic, a new session takes the file's place.
    client.now += 3.5
    taken = one(client.send(OP_OPEN_FILE_RO, session=2, data=b"@PARAM/param.pck"))
    assert (taken.session, taken.opcode) == (2, OP_ACK)
    assert one(client.send(OP_TERMINATE_SESSION, session=2)).opcode == OP_ACK
    assert one(client.send(OP_READ_FILE, session=2, size=10)).nak == (ERR_FILE_NOT_FOUND,)


def test_a_repeated_request_gets_the_last_reply_again() -> None:
    client = Client(service_with())
    first = one(client.send(OP_OPEN_FILE_RO, data=b"@PARAM/param.pck", seq=40))
    again = one(client.send(OP_OPEN_FILE_RO, data=b"@PARAM/param.pck", seq=40))
    assert (again.seq, again.opcode, again.data) == (first.seq, OP_ACK, first.data)
    assert client.service.resent == 1


def test_listing_root_and_logs_as_ardupilot_formats_it() -> None:
    client = Client(service_with({"run-0001.tlog": b"x" * 5, "board-0001.tlog": b"y" * 7}))
    root = one(client.send(OP_LIST_DIRECTORY, data=b"/"))
    assert root.data == b"D.\x00\x00D..\x00\x00Dlogs\x00\x00"
    logs = one(client.send(OP_LIST_DIRECTORY, data=b"logs/"))
    entries = [e for e in logs.data.split(b"\x00") if e]
    assert entries == [b"D.", b"D..", b"Frun-0001.tlog\t5", b"Fboard-0001.tlog\t7"]
    skipped = one(client.send(OP_LIST_DIRECTORY, data=b"logs", offset=3))
    assert [e for e in skipped.data.split(b"\x00") if e] == [b"Fboard-0001.tlog\t7"]
    assert one(client.send(OP_LIST_DIRECTORY, data=b"logs", offset=4)).nak == (ERR_EOF,)


def test_a_log_downloads_in_paced_bursts_with_its_crc() -> None:
    data = bytes(range(256)) * 4000  # 1 MB
    service = service_with({"run-0002.tlog": data})
    client = Client(service)
    opened = one(client.send(OP_OPEN_FILE_RO, data=b"/logs/run-0002.tlog"))
    assert struct.unpack("<I", opened.data) == (len(data),)
    got = bytearray()
    calls = 0
    while True:
        burst = client.send(OP_BURST_READ_FILE, size=DATA_BYTES, offset=len(got))
        calls += 1
        acks = [r for r in burst if r.opcode == OP_ACK]
        for reply in acks:
            assert reply.offset == len(got)
            got += reply.data
        if burst[-1].nak == (ERR_EOF,):
            break
        assert acks[-1].burst_complete == 1 and len(acks) == 2000
    assert bytes(got) == data
    assert calls == -(-len(data) // (2000 * DATA_BYTES))
    # The pace: 1 MB at 1.5 MB/s of vehicle time, never more than a batch per wake.
    assert 0.5 < client.now < 1.0
    crc = one(client.send(OP_CALC_FILE_CRC32, data=b"logs/run-0002.tlog"))
    assert struct.unpack("<I", crc.data) == (zlib.crc32(data, 0xFFFFFFFF) ^ 0xFFFFFFFF,)


def test_requests_during_a_burst_wait_for_its_end() -> None:
    service = service_with({"run-0001.tlog": bytes(500_000)})
    client = Client(service)
    one(client.send(OP_OPEN_FILE_RO, data=b"logs/run-0001.tlog"))
    client.seq += 1
    payload = HEADER.pack(client.seq, 0, OP_BURST_READ_FILE, DATA_BYTES, 0, 0, 0, 0)
    message = FileTransferProtocol(
        target_network=0,
        target_system=1,
        target_component=1,
        payload=tuple(payload.ljust(251, b"\0")),
    )
    frame = Frame(src_system=255, src_component=190, message=message, signed=False)
    service.receive(frame, LINK, 0.0)
    first = service.messages_to_send(0.0)
    assert 0 < len(first) < 100  # one batch, not the whole burst
    client.seq += 1
    none = FileTransferProtocol(
        target_network=0,
        target_system=1,
        target_component=1,
        payload=tuple(HEADER.pack(client.seq, 0, OP_NONE, 0, 0, 0, 0, 0).ljust(251, b"\0")),
    )
    service.receive(Frame(src_system=255, src_component=190, message=none, signed=False), LINK, 0.0)
    replies = client.drain()
    assert [r.req_opcode for r in replies][-1] == OP_NONE
    assert all(r.req_opcode == OP_BURST_READ_FILE for r in replies[:-1])


@settings(max_examples=60, deadline=None)
@given(read_size=st.integers(min_value=8, max_value=DATA_BYTES), defaults=st.booleans())
def test_no_value_crosses_a_read_boundary(read_size: int, defaults: bool) -> None:
    store = default_store()
    store.set("WP_RADIUS", 7.25)
    data = pack_params(store, read_size, with_defaults=defaults)
    total, params = unpack_params(data)
    assert total == len(params) == len(store.specs)
    assert params["WP_RADIUS"][0] == 7.25
    # Walk the entries: every value's bytes lie within one block of read_size.
    offset, last = 6, b""
    sizes = {1: 1, 2: 2, 3: 4, 4: 4}
    while offset < len(data):
        if data[offset] == 0:
            offset += 1
            continue
        code, flags = data[offset] & 0x0F, data[offset] >> 4
        length = (data[offset + 1] >> 4) + 1
        start = offset + 2 + length
        size = sizes[code] * (2 if flags & 1 else 1)
        end = start + size
        if sizes[code] > 1:
            last_value = end - sizes[code]
            assert last_value // read_size == (end - 1) // read_size
        offset = end
        last = data[offset - 1 : offset]
    assert last is not None


def test_bad_queries_are_refused() -> None:
    client = Client(service_with())
    bad = one(client.send(OP_OPEN_FILE_RO, data=b"@PARAM/param.pck?withdefaults=2"))
    assert bad.nak == (ERR_FAIL_ERRNO, 22)
    part = one(client.send(OP_OPEN_FILE_RO, data=b"@PARAM/param.pck?start=2&count=3"))
    assert part.opcode == OP_ACK
    data = b"".join(
        r.data for r in client.send(OP_BURST_READ_FILE, size=DATA_BYTES) if r.opcode == OP_ACK
    )
    total, params = unpack_params(data)
    names = [spec.name for spec in default_store().specs]
    assert (total, list(params)) == (len(names), names[2:5])


@pytest.mark.parametrize("bad", [b"", b"\x00\x01\x02", b"\x1bg\x05\x00\x05\x00\x09\x00"])
def test_unpack_refuses_what_is_not_a_param_file(bad: bytes) -> None:
    with pytest.raises(ValueError):
        unpack_params(bad)


def test_a_file_left_open_for_3_s_gives_way_to_a_new_open() -> None:
    """A client that vanished mid-download (no TerminateSession) does not lock FTP out."""
    client = Client(service_with())
    assert one(client.send(OP_OPEN_FILE_RO, data=b"@PARAM/param.pck")).opcode == OP_ACK
    client.now += 2.0
    assert one(client.send(OP_OPEN_FILE_RO, data=b"@PARAM/param.pck")).nak == (ERR_FAIL,)
    client.now += 3.5
    assert one(client.send(OP_OPEN_FILE_RO, data=b"@PARAM/param.pck")).opcode == OP_ACK
