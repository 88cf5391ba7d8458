"""Logs and MAVLink FTP against a running ``rover sitl``, with real clients, and ArduPilot.

The state directory starts with the logs of an earlier run (``run-0001.tlog`` of random
bytes, ``board-0001.tlog``); the vehicle adds its own run 2. Each client downloads what
a user would: MAVProxy's ``log list`` / ``log download``, ``ftp list``, ``ftp get
@PARAM/param.pck`` and ``param ftp``; MAVSDK's log_files and ftp plugins; pymavlink by
hand, with QGroundControl's FTP request pattern. Where ArduPilot's Rover SITL is there,
the same pymavlink session runs against it and the replies are compared.
"""

from __future__ import annotations

import asyncio
import os
import random
import re
import socket
import struct
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from MAVProxy.modules.lib import param_ftp  # type: ignore[import-untyped]
from sitl_process import (
    connect,
    free_port,
    running_mavproxy,
    running_sitl,
)

from bench.conformance.peers import ardupilot, ardupilot_binary
from mavlink_bridge.services.ftp_service import unpack_params

pytestmark = pytest.mark.slow

WAIT_S = 60.0
OLD_LOG_BYTES = 300_000
ARDUPILOT_INSTANCE = 62

HEADER = struct.Struct("<HBBBBBBI")


@dataclass(frozen=True, slots=True, kw_only=True)
class Vehicle:
    state: Path
    udp_port: int
    tcp_port: int
    old_log: bytes
    old_board: bytes


@pytest.fixture(scope="module")
def vehicle(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Vehicle]:
    work = tmp_path_factory.mktemp("logs_ftp")
    logs = work / "state" / "logs"
    logs.mkdir(parents=True)
    rng = random.Random(7)
    old_log, old_board = rng.randbytes(OLD_LOG_BYTES), rng.randbytes(4_321)
    (logs / "run-0001.tlog").write_bytes(old_log)
    (logs / "board-0001.tlog").write_bytes(old_board)
    udp_port, tcp_port = free_port(), free_port(socket.SOCK_STREAM)
    args = ["--scenario", "square_ideal", "--gcs", f"udpout:127.0.0.1:{udp_port}"]
    args += ["--gcs", f"tcpin:127.0.0.1:{tcp_port}"]
    with running_sitl(work / "state", *args):
        yield Vehicle(
            state=work / "state",
            udp_port=udp_port,
            tcp_port=tcp_port,
            old_log=old_log,
            old_board=old_board,
        )


# -- pymavlink by hand ---------------------------------------------------------------------


class Ftp:
    """A bare MAVLink FTP client on a pymavlink connection (one request at a time)."""

    def __init__(self, conn: Any) -> None:
        self.conn = conn
        self.seq = 0

    def request(
        self,
        opcode: int,
        *,
        session: int = 0,
        size: int | None = None,
        offset: int = 0,
        data: bytes = b"",
        timeout_s: float = 5.0,
    ) -> list[tuple[int, int, int, int, int, int, bytes]]:
        """(seq, session, opcode, req_opcode, burst_complete, offset, data) of the replies."""
        self.seq += 1
        header = HEADER.pack(
            self.seq, session, opcode, len(data) if size is None else size, 0, 0, 0, offset
        )
        payload = (header + data).ljust(251, b"\x00")
        self.conn.mav.file_transfer_protocol_send(0, 1, 1, list(payload))
        got: list[tuple[int, int, int, int, int, int, bytes]] = []
        base = self.seq
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            message = self.conn.recv_match(
                type="FILE_TRANSFER_PROTOCOL", blocking=True, timeout=0.1
            )
            if message is None:
                continue
            raw = bytes(message.payload)
            seq, sess, op, n, req, burst, _, off = HEADER.unpack_from(raw)
            if seq <= base:
                continue  # a late reply to an earlier request
            got.append((seq, sess, op, req, burst, off, raw[12 : 12 + n]))
            if opcode != 15 or op == 129:
                break
            if burst:
                # after the last ACK of a burst, a NAK EOF may follow at once
                deadline = min(deadline, time.monotonic() + 0.3)
        if got:
            self.seq = max(self.seq, max(reply[0] for reply in got))
        return got


def qgc_param_download(ftp: Ftp) -> tuple[bytes, float]:
    """QGroundControl's pattern: OpenFileRO, BurstReadFile until EOF, gaps by ReadFile,
    ResetSessions. The file and the time it took."""
    start = time.perf_counter()
    opened = ftp.request(4, data=b"@PARAM/param.pck?withdefaults=1")
    assert opened and opened[0][2] == 128, opened
    session = opened[0][1]
    data = bytearray()
    missing: list[tuple[int, int]] = []
    while True:
        burst = ftp.request(15, session=session, size=239, offset=len(data))
        assert burst, "no burst reply"
        done = False
        for _seq, _sess, op, _req, _complete, off, chunk in burst:
            if op == 129:
                assert chunk[:1] == b"\x06", burst[-1]  # EOF
                done = True
                break
            if off > len(data):
                missing.append((len(data), off - len(data)))
                data.extend(bytes(off - len(data)))
            data[off : off + len(chunk)] = chunk
        if done:
            break
    for off, count in missing:
        while count > 0:
            reply = ftp.request(5, session=session, size=min(239, count), offset=off)
            chunk = reply[0][6]
            data[off : off + len(chunk)] = chunk
            off, count = off + len(chunk), count - len(chunk)
    reset = ftp.request(2)
    assert reset and reset[0][2] == 128
    return bytes(data), time.perf_counter() - start


def log_list(conn: Any) -> list[Any]:
    conn.mav.log_request_list_send(1, 1, 0, 0xFFFF)
    entries: list[Any] = []
    deadline = time.monotonic() + 3
    while time.monotonic() < deadline:
        entry = conn.recv_match(type="LOG_ENTRY", blocking=True, timeout=0.5)
        if entry is None:
            continue
        entries.append(entry)
        if entry.id >= entry.last_log_num:
            break
    return entries


def log_download(conn: Any, log_id: int, size: int) -> bytes:
    conn.mav.log_request_data_send(1, 1, log_id, 0, 0xFFFFFFFF)
    data = bytearray(size)
    seen = 0
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        chunk = conn.recv_match(type="LOG_DATA", blocking=True, timeout=1.0)
        if chunk is None:
            break
        data[chunk.ofs : chunk.ofs + chunk.count] = bytes(chunk.data[: chunk.count])
        seen += chunk.count
        if chunk.count < 90:
            break
    assert seen == size
    return bytes(data)


def test_pymavlink_lists_and_downloads_the_logs(vehicle: Vehicle) -> None:
    conn = connect(f"tcp:127.0.0.1:{vehicle.tcp_port}")
    try:
        entries = log_list(conn)
        assert [e.id for e in entries] == [1, 2, 3, 4]
        assert {(e.num_logs, e.last_log_num) for e in entries} == {(4, 4)}
        assert [e.size for e in entries[:2]] == [OLD_LOG_BYTES, len(vehicle.old_board)]
        assert all(e.time_utc > 1_600_000_000 for e in entries)
        assert log_download(conn, 1, OLD_LOG_BYTES) == vehicle.old_log
        assert log_download(conn, 2, len(vehicle.old_board)) == vehicle.old_board
    finally:
        conn.close()


def test_pymavlink_fetches_param_pck_as_qgroundcontrol_does(vehicle: Vehicle) -> None:
    conn = connect(f"tcp:127.0.0.1:{vehicle.tcp_port}")
    try:
        data, _elapsed = qgc_param_download(Ftp(conn))
        total, params = unpack_params(data)
        decoded = param_ftp.ftp_param_decode(data)
        assert decoded is not None and len(decoded.params) == total == len(params)
        assert params["MAV_SYSID"][0] == 1
        conn.mav.param_request_read_send(1, 1, b"WP_RADIUS", -1)
        value = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=5)
        assert value is not None and value.param_count == total
        assert params["WP_RADIUS"][0] == pytest.approx(value.param_value)
    finally:
        conn.close()


def test_mavproxy_log_and_ftp_commands(vehicle: Vehicle, tmp_path: Path) -> None:
    # param_ftp is on (MAVProxy's default): it fetches the parameters over FTP at once.
    with running_mavproxy(f"tcp:127.0.0.1:{vehicle.tcp_port}", tmp_path, "set moddebug 0") as mp:
        found = mp.expect(r"Received (\d+) parameters \(ftp\)", WAIT_S)
        count = int(found.group(1))
        assert count > 100
        mp.send("log list")
        lines = [
            mp.expect(r"Log (\d+)\s+numLogs (\d+) lastLog (\d+) size (\d+)", WAIT_S)
            for _ in range(4)
        ]
        assert [tuple(int(g) for g in m.groups()) for m in lines[:2]] == [
            (1, 4, 4, OLD_LOG_BYTES),
            (2, 4, 4, len(vehicle.old_board)),
        ]
        out = tmp_path / "log1.bin"
        mp.send(f"log download 1 {out}")
        mp.expect(rf"Finished downloading {re.escape(str(out))} \({OLD_LOG_BYTES} bytes", WAIT_S)
        assert out.read_bytes() == vehicle.old_log
        mp.send("ftp list logs")
        mp.expect(r"run-0001\.tlog\s+300000", WAIT_S)
        pck = tmp_path / "param.pck"
        mp.send(f"ftp get @PARAM/param.pck {pck}")
        mp.expect(rf"Wrote \d+ bytes to {re.escape(str(pck))}", WAIT_S)
        mp.send("param ftp")
        mp.expect(rf"Received {count} parameters \(ftp\)", WAIT_S)
        # (MAVProxy closes the file it got after saying so: read it once the next is done)
        total, params = unpack_params(pck.read_bytes())
        assert total == len(params) == count


def test_mavsdk_log_files_and_ftp(vehicle: Vehicle, tmp_path: Path) -> None:
    from mavsdk.asyncio import (  # type: ignore[import-untyped]
        ComponentType,
        Configuration,
        Mavsdk,
    )
    from mavsdk.asyncio.plugins.ftp import FtpAsync, FtpError  # type: ignore[import-untyped]
    from mavsdk.asyncio.plugins.log_files import (  # type: ignore[import-untyped]
        LogFilesAsync,
    )

    async def session() -> tuple[list[Any], bytes, list[str], bytes]:
        mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        try:
            await asyncio.wait_for(
                mavsdk.add_any_connection(f"udpin://0.0.0.0:{vehicle.udp_port}"), 10
            )
            system = await mavsdk.first_autopilot(timeout_s=WAIT_S)
            assert system is not None
            logs = LogFilesAsync(system)
            entries = await asyncio.wait_for(logs.get_entries(), WAIT_S)
            out = tmp_path / "mavsdk1.bin"
            async for _progress in logs.download_log_file(entries[0], str(out)):
                pass
            ftp = FtpAsync(system)
            # MAVSDK 4.1 lists with opcode 16 (ListDirectoryWithTime), which ArduPilot 4.7
            # does not know either (NAK Fail): it gives up with PROTOCOL_ERROR on both.
            try:
                await asyncio.wait_for(ftp.list_directory("logs"), WAIT_S)
                names = ["listed"]
            except FtpError as error:
                names = [error.result.name]
            async for _progress in ftp.download("@PARAM/param.pck", str(tmp_path), False):
                pass
            return entries, out.read_bytes(), names, (tmp_path / "param.pck").read_bytes()
        finally:
            mavsdk.destroy()

    entries, data, names, pck = asyncio.run(asyncio.wait_for(session(), 3 * WAIT_S))
    assert [e.id for e in entries][:2] == [1, 2]
    assert entries[0].size_bytes == OLD_LOG_BYTES
    assert data == vehicle.old_log
    assert names == ["PROTOCOL_ERROR"], names
    total, params = unpack_params(pck)
    assert total == len(params)


def test_erase_spares_the_run_in_progress(tmp_path: Path) -> None:
    logs = tmp_path / "state" / "logs"
    logs.mkdir(parents=True)
    for name in ("run-0001.tlog", "board-0001.tlog", "run-0002.tlog"):
        (logs / name).write_bytes(b"x" * 1000)
    tcp_port = free_port(socket.SOCK_STREAM)
    with running_sitl(tmp_path / "state", "--gcs", f"tcpin:127.0.0.1:{tcp_port}"):
        conn = connect(f"tcp:127.0.0.1:{tcp_port}")
        try:
            assert len(log_list(conn)) == 5
            conn.mav.log_erase_send(1, 1)
            entries = log_list(conn)
            assert [(e.id, e.num_logs) for e in entries] == [(1, 2), (2, 2)]
        finally:
            conn.close()
        assert sorted(p.name for p in logs.iterdir()) == ["board-0003.tlog", "run-0003.tlog"]


# -- against ArduPilot ------------------------------------------------------------------

BAD_REQUESTS: list[tuple[str, dict[str, Any]]] = [
    ("read, nothing open", {"opcode": 5, "size": 10}),
    ("burst, nothing open", {"opcode": 15, "size": 10}),
    ("size above 239", {"opcode": 5, "size": 240}),
    ("open a missing file", {"opcode": 4, "data": b"/nothere/x"}),
    ("open, size 0", {"opcode": 4, "size": 0, "data": b"x"}),
    ("list @PARAM", {"opcode": 3, "data": b"@PARAM"}),
    ("unknown opcode", {"opcode": 77}),
    ("write, nothing open", {"opcode": 7, "data": b"abc"}),
    ("open param.pck", {"opcode": 4, "data": b"@PARAM/param.pck"}),
    ("open it again", {"opcode": 4, "data": b"@PARAM/param.pck"}),
    ("open from another session", {"opcode": 4, "session": 1, "data": b"@PARAM/param.pck"}),
    ("read 239", {"opcode": 5, "size": 239}),
    ("read another size", {"opcode": 5, "size": 100}),
    ("read past the end", {"opcode": 5, "size": 239, "offset": 10**6}),
    ("read from another session", {"opcode": 5, "session": 5, "size": 239}),
    ("truncate", {"opcode": 12, "data": b"@PARAM/param.pck"}),
    ("terminate", {"opcode": 1}),
    ("read after terminate", {"opcode": 5, "size": 10}),
]


def nak_table(conn: Any) -> list[tuple[str, int, tuple[int, ...]]]:
    ftp = Ftp(conn)
    ftp.request(2)
    table = []
    for name, request in BAD_REQUESTS:
        reply = ftp.request(**request)
        assert reply, f"no reply to {name}"
        _seq, _session, op, _req, _burst, _off, data = reply[0]
        table.append((name, op, tuple(data) if op == 129 else ()))
    return table


def burst_shape(conn: Any) -> tuple[object, ...]:
    """What a burst read of param.pck looks like, sizes aside: sequence numbers one
    apart, the flags of the last ACK, the NAK that ends it and where."""
    ftp = Ftp(conn)
    ftp.request(2)
    opened = ftp.request(4, data=b"@PARAM/param.pck")
    burst = ftp.request(15, size=239)
    seqs = [reply[0] for reply in burst]
    acks = [reply for reply in burst if reply[2] == 128]
    nak = burst[-1]
    size = sum(len(reply[6]) for reply in acks)
    ftp.request(1)
    return (
        opened[0][2],
        seqs == list(range(seqs[0], seqs[0] + len(seqs))),
        [reply[4] for reply in acks[:-1]] == [0] * (len(acks) - 1),
        acks[-1][4],
        len(acks[-1][6]) < 239,
        nak[2],
        tuple(nak[6]),
        nak[4],
        nak[5] == size,
        [reply[5] for reply in acks] == [239 * i for i in range(len(acks))],
    )


def ardupilot_connection(port: int) -> Any:
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(
        f"tcp:127.0.0.1:{port}", source_system=255, source_component=190
    )
    assert conn.wait_heartbeat(timeout=30) is not None
    conn.mav.heartbeat_send(6, 8, 0, 0, 0)
    return conn


@pytest.mark.skipif(
    ardupilot_binary() is None,
    reason="ArduPilot's Rover SITL is not installed here",
)
def test_the_same_ftp_and_log_sessions_against_ardupilot(vehicle: Vehicle, tmp_path: Path) -> None:
    ours = connect(f"tcp:127.0.0.1:{vehicle.tcp_port}")
    try:
        our_naks = nak_table(ours)
        our_burst = burst_shape(ours)
        our_pck, _ = qgc_param_download(Ftp(ours))
    finally:
        ours.close()
    with ardupilot(speedup=1, instance=ARDUPILOT_INSTANCE, workdir=tmp_path) as peer:
        theirs = ardupilot_connection(peer.port)
        try:
            their_naks = nak_table(theirs)
            their_burst = burst_shape(theirs)
            their_pck, _ = qgc_param_download(Ftp(theirs))
            # It ignores log requests while it initialises (in its "mavlink delay").
            entries: list[Any] = []
            deadline = time.monotonic() + 30
            while not entries and time.monotonic() < deadline:
                entries = log_list(theirs)
        finally:
            theirs.close()
    assert our_naks == their_naks
    assert our_burst == their_burst
    assert our_burst == (128, True, True, 1, True, 129, (6,), 1, True, True)
    for pck in (our_pck, their_pck):
        total, params = unpack_params(pck)
        assert total == len(params)
        assert pck[:2] == struct.pack("<H", 0x671C)
    # ArduPilot, with no log yet (it logs while armed), lists the empty case.
    assert [(e.id, e.num_logs, e.last_log_num) for e in entries] == [(0, 0, 0)]
    assert os.path.exists(tmp_path)
