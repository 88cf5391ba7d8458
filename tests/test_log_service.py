"""The log download service (sans-IO): ArduPilot's LOG_* semantics, its pace, the disk port."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from mavlink_bridge.services.log_service import (
    CHUNK_BYTES,
    LOG_DATA_WIRE_BYTES,
    ROOM_KEPT_BYTES,
    WINDOW_CHUNKS,
    LogDirectory,
    LogFile,
    LogService,
)
from mavlink_bridge.services.service import Outgoing
from mavlink_bridge.wire.codec import Frame
from mavlink_bridge.wire.messages import (
    LogData,
    LogEntry,
    LogErase,
    LogRequestData,
    LogRequestEnd,
    LogRequestList,
    Message,
    Statustext,
)

LINK = "tcpin:0.0.0.0:5760<127.0.0.1:5000"
OTHER = "udpin:0.0.0.0:14550<127.0.0.1:6000"


class MemoryLogs:
    """Logs in memory: name -> bytes, oldest first; ``in_use`` names are never erased."""

    def __init__(self, logs: dict[str, bytes], in_use: tuple[str, ...] = ()) -> None:
        self.data = dict(logs)
        self.in_use = set(in_use)
        self.reads = 0

    def logs(self) -> list[LogFile]:
        return [
            LogFile(name=n, size_bytes=len(d), mtime_s=1_700_000_000 + i, in_use=n in self.in_use)
            for i, (n, d) in enumerate(self.data.items())
        ]

    def read(self, name: str, offset: int, size: int) -> bytes:
        self.reads += 1
        return self.data[name][offset : offset + size]

    def erase(self) -> int:
        gone = [n for n in self.data if n not in self.in_use]
        for name in gone:
            del self.data[name]
        return len(gone)


def frame(message: Message, system: int = 255) -> Frame:
    return Frame(src_system=system, src_component=190, message=message, signed=False)


def content(size: int, seed: int = 1) -> bytes:
    return bytes((i * 7 + seed) % 251 for i in range(size))


def make(logs: dict[str, bytes] | None = None, armed: list[bool] | None = None) -> LogService:
    state = armed if armed is not None else [False]
    service = LogService(1, 1, armed=lambda: state[0])
    if logs is not None:
        service.files = MemoryLogs(logs)
    return service


def messages(out: list[Outgoing], kind: type[Message]) -> list[Message]:
    return [o.message for o in out if isinstance(o.message, kind)]


def download(
    service: LogService, log_id: int, ofs: int = 0, count: int = 0xFFFFFFFF, link: str = LINK
) -> tuple[bytes, list[LogData], float]:
    """Request and drain a download, jumping ``now`` to each deadline; (bytes, chunks, end)."""
    now = 0.0
    service.receive(
        frame(LogRequestData(target_system=1, target_component=1, id=log_id, ofs=ofs, count=count)),
        link,
        now,
    )
    chunks: list[LogData] = []
    for _ in range(100_000):
        out = service.messages_to_send(now)
        assert all(o.to == link for o in out)
        chunks += [m for m in messages(out, LogData) if isinstance(m, LogData)]
        deadline = service.next_deadline()
        if deadline is None:
            break
        assert deadline > now
        now = deadline
    data = bytearray()
    for chunk in chunks:
        assert chunk.ofs == ofs + len(data)
        data += bytes(chunk.data[: chunk.count])
        assert not any(chunk.data[chunk.count :])  # zero-filled past count
    return bytes(data), chunks, now


def listing(service: LogService, start: int = 0, end: int = 0xFFFF) -> list[LogEntry]:
    service.receive(
        frame(LogRequestList(target_system=1, target_component=1, start=start, end=end)), LINK, 0.0
    )
    out = service.messages_to_send(0.0)
    assert all(o.to == LINK for o in out)
    return [m for m in messages(out, LogEntry) if isinstance(m, LogEntry)]


def test_no_logs_is_one_entry_id_zero() -> None:
    assert listing(make()) == [LogEntry(id=0, num_logs=0, last_log_num=0, time_utc=0, size=0)]
    assert listing(make({})) == [LogEntry(id=0, num_logs=0, last_log_num=0, time_utc=0, size=0)]


def test_list_ids_one_to_n_oldest_first_with_ardupilot_clamping() -> None:
    service = make({"run-0001.tlog": b"a" * 10, "board-0001.tlog": b"b" * 20, "run-0002.tlog": b""})
    entries = listing(service)
    assert [(e.id, e.num_logs, e.last_log_num, e.size) for e in entries] == [
        (1, 3, 3, 10),
        (2, 3, 3, 20),
        (3, 3, 3, 0),
    ]
    assert entries[0].time_utc == 1_700_000_000
    assert [(e.id, e.last_log_num) for e in listing(service, 2, 2)] == [(2, 2)]
    # start 0 means 1, an end past the last is the last (what MAVProxy and QGC send).
    assert [(e.id, e.last_log_num) for e in listing(service, 0, 9)] == [(1, 3), (2, 3), (3, 3)]


@pytest.mark.parametrize("size", [0, 1, 89, 90, 91, 900, 12_345])
def test_download_is_the_file_in_90_byte_chunks_ending_short(size: int) -> None:
    data = content(size)
    service = make({"run-0001.tlog": data})
    got, chunks, _ = download(service, 1)
    assert got == data
    assert all(c.id == 1 for c in chunks)
    assert all(c.count == CHUNK_BYTES for c in chunks[:-1])
    if size % CHUNK_BYTES == 0:
        # the count ran out on a full chunk: the transfer ends there, as ArduPilot's
        assert len(chunks) == size // CHUNK_BYTES or chunks[-1].count == 0
    else:
        assert chunks[-1].count == size % CHUNK_BYTES
    # MAVProxy's end-of-file probe after a full last chunk: one LOG_DATA with count 0.
    _, tail, _ = download(service, 1, ofs=size)
    assert [(c.ofs, c.count) for c in tail] == [(size, 0)]


def test_count_limits_the_download_and_gaps_are_refilled_on_the_same_link() -> None:
    data = content(2000)
    service = make({"run-0001.tlog": data})
    got, chunks, _ = download(service, 1, ofs=180, count=270)
    assert got == data[180:450]
    assert [c.ofs for c in chunks] == [180, 270, 360]


def test_unknown_id_ends_the_transfer_silently() -> None:
    service = make({"run-0001.tlog": content(900)})
    for bad in (0, 2, 65535):
        got, chunks, _ = download(service, bad)
        assert (got, chunks) == (b"", [])
    assert not service.in_progress


def test_pace_is_bounded_per_wake_and_near_the_rate() -> None:
    size = 3_000_000
    service = make({"run-0001.tlog": content(size)})
    service.receive(
        frame(LogRequestData(target_system=1, target_component=1, id=1, ofs=0, count=size)),
        LINK,
        0.0,
    )
    now, most, calls = 0.0, 0, 0
    total = 0
    first = len(service.messages_to_send(now))  # the window, in the reply to the request
    total += first * CHUNK_BYTES
    while True:
        deadline = service.next_deadline()
        if deadline is None:
            break
        now = deadline
        out = service.messages_to_send(now)
        most = max(most, len(out))
        total += sum(m.count for m in messages(out, LogData) if isinstance(m, LogData))
        calls += 1
    assert total == size
    batch = service._pacer.batch_bytes // CHUNK_BYTES
    assert first == WINDOW_CHUNKS
    assert most <= batch  # then never more than a batch in one wake
    rate = size / now
    assert 0.9 * service._pacer.rate < rate < 1.1 * service._pacer.rate


def test_a_link_without_room_gets_no_more_than_it_can_take_and_loses_nothing() -> None:
    """A reader slower than the pace (MAVProxy over TCP, a radio): what is sent never goes
    past the link's room, less what is kept for telemetry; with none, nothing is sent, and
    the download goes on from where it stopped once the reader has caught up."""
    size = 200 * CHUNK_BYTES
    service = make({"run-0001.tlog": content(size)})
    room = {LINK: ROOM_KEPT_BYTES + 10 * LOG_DATA_WIRE_BYTES + LOG_DATA_WIRE_BYTES // 2}
    service.room = lambda link: room[link]
    service.receive(
        frame(LogRequestData(target_system=1, target_component=1, id=1, ofs=0, count=size)),
        LINK,
        0.0,
    )
    chunks: list[LogData] = []
    now = 0.0
    for wake in range(200):
        if wake == 3:
            room[LINK] = ROOM_KEPT_BYTES  # the reader stopped: the link is full
        elif wake == 6:
            room[LINK] = 1 << 20  # and caught up
        out = [m for m in messages(service.messages_to_send(now), LogData)]
        # 10 while there is room for 10 and a half (the window of the reply too), none
        # while there is none.
        assert len(out) == {0: 10, 1: 10, 2: 10, 3: 0, 4: 0, 5: 0}.get(wake, len(out))
        chunks += [m for m in out if isinstance(m, LogData)]
        deadline = service.next_deadline()
        if deadline is None:
            break
        now = deadline
    assert service.next_deadline() is None
    assert [c.ofs for c in chunks] == [i * CHUNK_BYTES for i in range(200)]
    assert b"".join(bytes(c.data[: c.count]) for c in chunks) == content(size)


def test_late_wakes_keep_the_pace_with_at_most_two_batches_a_wake() -> None:
    """The runner wakes about a millisecond after a deadline: what fell due meanwhile goes
    at the next wake (a budget of one batch lost it: 5 ms batches ran at 5/6 of the pace)."""
    size = 1_000_000
    service = make({"run-0001.tlog": content(size)})
    request = LogRequestData(target_system=1, target_component=1, id=1, ofs=0, count=size)
    service.receive(frame(request), OTHER, 0.0)
    now, most, total = 0.0, 0, 0
    while True:
        out = service.messages_to_send(now)
        most = max(most, len(out))
        total += sum(m.count for m in messages(out, LogData) if isinstance(m, LogData))
        deadline = service.next_deadline()
        if deadline is None:
            break
        now = deadline + 0.001
    assert total == size
    assert most <= 2 * service._pacer.batch_bytes // CHUNK_BYTES
    assert size / now > 0.97 * service._pacer.rate


def test_another_link_is_told_a_download_is_in_progress() -> None:
    service = make({"run-0001.tlog": content(100_000)})
    service.receive(
        frame(LogRequestData(target_system=1, target_component=1, id=1, ofs=0, count=10**6)),
        LINK,
        0.0,
    )
    service.receive(
        frame(LogRequestList(target_system=1, target_component=1, start=0, end=0xFFFF)),
        OTHER,
        0.0,
    )
    service.receive(
        frame(LogRequestData(target_system=1, target_component=1, id=1, ofs=0, count=90)),
        OTHER,
        0.0,
    )
    out = service.messages_to_send(0.0)
    texts = [o for o in out if isinstance(o.message, Statustext)]
    assert [(o.to, o.message.text) for o in texts if isinstance(o.message, Statustext)] == [
        (OTHER, "Log download in progress"),
        (OTHER, "Log download in progress"),
    ]
    assert all(o.to == LINK for o in out if isinstance(o.message, LogData))


def test_request_end_stops_the_stream() -> None:
    service = make({"run-0001.tlog": content(100_000)})
    service.receive(
        frame(LogRequestData(target_system=1, target_component=1, id=1, ofs=0, count=10**6)),
        LINK,
        0.0,
    )
    assert messages(service.messages_to_send(0.0), LogData)
    service.receive(frame(LogRequestEnd(target_system=1, target_component=1)), LINK, 0.01)
    assert service.next_deadline() is None
    assert not messages(service.messages_to_send(1.0), LogData)


def test_armed_vehicle_says_disarm_once_and_pauses_a_transfer() -> None:
    armed = [False]
    service = make({"run-0001.tlog": content(50_000)}, armed)
    service.receive(
        frame(LogRequestData(target_system=1, target_component=1, id=1, ofs=0, count=10**6)),
        LINK,
        0.0,
    )
    first = messages(service.messages_to_send(0.0), LogData)
    armed[0] = True
    assert service.next_deadline() is None
    assert service.messages_to_send(1.0) == []
    for _ in range(3):
        service.receive(
            frame(LogRequestList(target_system=1, target_component=1, start=0, end=9)), LINK, 1.0
        )
    out = service.messages_to_send(1.0)
    assert [o.message.text for o in out if isinstance(o.message, Statustext)] == [
        "Disarm for log download"
    ]
    armed[0] = False
    rest = messages(service.messages_to_send(2.0), LogData)
    assert rest and isinstance(rest[0], LogData) and isinstance(first[-1], LogData)
    assert rest[0].ofs == first[-1].ofs + CHUNK_BYTES


def test_erase_keeps_the_run_in_progress() -> None:
    service = LogService(1, 1)
    logs = MemoryLogs(
        {"run-0001.tlog": b"x", "board-0001.tlog": b"y", "run-0002.tlog": b"z"},
        in_use=("run-0002.tlog",),
    )
    service.files = logs
    service.receive(frame(LogErase(target_system=1, target_component=1)), LINK, 0.0)
    assert list(logs.data) == ["run-0002.tlog"]
    assert [(e.id, e.num_logs) for e in listing(service)] == [(1, 1)]


def test_messages_for_another_system_are_ignored() -> None:
    service = make({"run-0001.tlog": b"x"})
    service.receive(
        frame(LogRequestList(target_system=7, target_component=1, start=0, end=9)), LINK, 0.0
    )
    assert service.messages_to_send(0.0) == []


# -- the disk -----------------------------------------------------------------------


def _write(path: Path, data: bytes, mtime: int) -> None:
    path.write_bytes(data)
    os.utime(path, (mtime, mtime))


def test_log_directory_lists_runs_in_order_and_marks_its_own(tmp_path: Path) -> None:
    _write(tmp_path / "board-0010.tlog", b"bb", 1_700_000_010)
    _write(tmp_path / "run-0010.tlog", b"r10", 1_700_000_011)
    _write(tmp_path / "run-0009.tlog", b"r9", 1_700_000_009)
    _write(tmp_path / "notes.txt", b"not a log", 1)
    (tmp_path / "run-0011.tlog").mkdir()  # not a file: not a log
    directory = LogDirectory(tmp_path, first_own_number=10)
    assert [(f.name, f.size_bytes, f.mtime_s, f.in_use) for f in directory.logs()] == [
        ("run-0009.tlog", 2, 1_700_000_009, False),
        ("run-0010.tlog", 3, 1_700_000_011, True),
        ("board-0010.tlog", 2, 1_700_000_010, True),
    ]
    assert directory.read("run-0010.tlog", 1, 10) == b"10"
    with pytest.raises(FileNotFoundError):
        directory.read("../etc/passwd", 0, 10)


def test_log_directory_erase_is_journaled_and_spares_its_own(tmp_path: Path) -> None:
    for name in ("run-0001.tlog", "board-0001.tlog", "run-0002.tlog", "run-0003.tlog"):
        _write(tmp_path / name, b"data", 1_700_000_000)
    directory = LogDirectory(tmp_path, first_own_number=3)
    assert directory.erase() == 3
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run-0003.tlog"]
    assert directory.erase() == 0


def test_a_cut_erase_is_finished_by_the_next_listing(tmp_path: Path) -> None:
    for name in ("run-0001.tlog", "run-0002.tlog", "run-0003.tlog"):
        _write(tmp_path / name, b"data", 1_700_000_000)
    # What a crash right after the journal was written leaves (it even names the run in
    # progress, which must survive whatever the journal says).
    (tmp_path / ".erase").write_text("run-0001.tlog\nrun-0003.tlog\n../x\n")
    directory = LogDirectory(tmp_path, first_own_number=3)
    assert [f.name for f in directory.logs()] == ["run-0002.tlog", "run-0003.tlog"]
    assert not (tmp_path / ".erase").exists()
    assert (tmp_path / "run-0003.tlog").exists()


def test_gap_requests_sent_at_once_are_all_served_in_turn() -> None:
    """MAVProxy's gap filling: up to 20 LOG_REQUEST_DATA at once, each answered."""
    data = content(90 * 50)
    service = make({"run-0001.tlog": data})
    service.receive(
        frame(LogRequestData(target_system=1, target_component=1, id=1, ofs=0, count=900)),
        LINK,
        0.0,
    )
    for ofs in (1800, 3600, 4410):
        service.receive(
            frame(LogRequestData(target_system=1, target_component=1, id=1, ofs=ofs, count=180)),
            LINK,
            0.0,
        )
    got: dict[int, bytes] = {}
    now = 0.0
    while True:
        for m in messages(service.messages_to_send(now), LogData):
            assert isinstance(m, LogData)
            got[m.ofs] = bytes(m.data[: m.count])
        deadline = service.next_deadline()
        if deadline is None:
            break
        now = deadline
    # the last one asked past the end: what the log has (its last chunk, no more)
    assert sorted(got) == [*range(0, 900, 90), 1800, 1890, 3600, 3690, 4410]
    assert all(got[ofs] == data[ofs : ofs + 90] for ofs in got)


def test_a_link_that_goes_ends_its_transfer() -> None:
    service = make({"run-0001.tlog": content(100_000)})
    request = LogRequestData(target_system=1, target_component=1, id=1, ofs=0, count=10**6)
    service.receive(frame(request), LINK, 0.0)
    assert messages(service.messages_to_send(0.0), LogData)
    service.remove_link(LINK)
    assert service.next_deadline() is None and not service.in_progress


def test_the_pace_follows_the_client() -> None:
    """Asking chunk after chunk doubles the pace (to the ceiling); asking again for what
    was sent (it was lost) halves it, once per loss."""
    service = make({"run-0001.tlog": content(400_000)})
    rates = []
    ofs = 0
    for _ in range(5):  # MAVSDK and QGroundControl ask chunk by chunk
        got, _, _ = download(service, 1, ofs=ofs, count=9000, link=OTHER)
        assert got == content(400_000)[ofs : ofs + 9000]
        rates.append(service._pacer.rate)
        ofs += 9000
    assert rates == [500_000.0, 1_000_000.0, 1_500_000.0, 1_500_000.0, 1_500_000.0]
    # MAVProxy's gap requests after a loss: one halving for the whole round.
    for gap in (900, 1800, 2700):
        gap_request(service, gap, 10.0)
    assert service._pacer.rate == 750_000.0
    # Its next rounds ask for more of what was lost before that halving: no more halving.
    gap_request(service, 3600, 11.0)
    gap_request(service, 44_910, 12.0)
    assert service._pacer.rate == 750_000.0
    # What is sent from now on and lost again halves it again.
    service.receive(frame(LogRequestEnd(target_system=1, target_component=1)), OTHER, 12.0)
    got, _, _ = download(service, 1, ofs=45_000, count=9000, link=OTHER)
    assert len(got) == 9000
    assert service._pacer.rate == 1_500_000.0  # asked for what follows
    gap_request(service, 45_090, 13.0)
    assert service._pacer.rate == 750_000.0
    # Another log starts again at the initial pace.
    service = make({"run-0001.tlog": content(900), "run-0002.tlog": content(900)})
    download(service, 1, link=OTHER)
    download(service, 2, link=OTHER)
    assert service._pacer.rate == 500_000.0


def gap_request(service: LogService, ofs: int, now: float) -> None:
    request = LogRequestData(target_system=1, target_component=1, id=1, ofs=ofs, count=90)
    service.receive(frame(request), OTHER, now)


def test_a_datagram_link_starts_slower() -> None:
    service = make({"run-0001.tlog": content(900)})
    download(service, 1, link=OTHER)
    assert service._pacer.rate == 500_000.0
    download(service, 1, link=LINK)  # a stream link: from the ceiling
    assert service._pacer.rate == 1_500_000.0


def test_a_chunk_asked_for_goes_out_in_the_reply_itself() -> None:
    """MAVSDK asks for 128 chunks and waits for them: at the ceiling's pace they all go in
    the reply to the request (the runner may not wake again before the next cycle), and a
    request for more gets the same window, then the pace."""
    data = content(200_000)
    service = make({"run-0001.tlog": data})
    request = LogRequestData(
        target_system=1, target_component=1, id=1, ofs=0, count=WINDOW_CHUNKS * CHUNK_BYTES
    )
    service.receive(frame(request), LINK, 0.0)
    sent = messages(service.messages_to_send(0.0), LogData)
    assert len(sent) == WINDOW_CHUNKS
    assert b"".join(bytes(m.data) for m in sent if isinstance(m, LogData)) == data[:11_520]
    assert service.next_deadline() is None  # all of it: nothing left to pace
    more = LogRequestData(target_system=1, target_component=1, id=1, ofs=11_520, count=90_000)
    service.receive(frame(more), LINK, 1.0)
    assert len(service.messages_to_send(1.0)) == WINDOW_CHUNKS
    assert service.messages_to_send(1.0) == []  # the rest at the pace
    deadline = service.next_deadline()
    assert deadline is not None and deadline > 1.0


def test_the_window_shrinks_with_the_pace_and_gaps_waiting_their_turn_get_none() -> None:
    """A datagram link starts at a third of the ceiling: a third of the window. Gap requests
    queued behind the transfer in progress are paced, never a window each."""
    service = make({"run-0001.tlog": content(400_000)})
    request = LogRequestData(target_system=1, target_component=1, id=1, ofs=0, count=11_520)
    service.receive(frame(request), OTHER, 0.0)
    first = messages(service.messages_to_send(0.0), LogData)
    assert len(first) == int(WINDOW_CHUNKS / 3)
    service.receive(frame(LogRequestEnd(target_system=1, target_component=1)), OTHER, 0.0)
    whole = LogRequestData(target_system=1, target_component=1, id=1, ofs=0, count=0xFFFFFFFF)
    service.receive(frame(whole), LINK, 1.0)
    assert len(service.messages_to_send(1.0)) == WINDOW_CHUNKS
    for ofs in range(200_000, 200_000 + 20 * 900, 900):  # MAVProxy's 20 gaps at once
        gap = LogRequestData(target_system=1, target_component=1, id=1, ofs=ofs, count=900)
        service.receive(frame(gap), LINK, 1.0)
    now, most = 1.0, 0
    while (deadline := service.next_deadline()) is not None:
        now = deadline
        most = max(most, len(service.messages_to_send(now)))
    assert most <= 2 * service._pacer.batch_bytes // CHUNK_BYTES
    # Asked again after the stream ended (lost): one batch at once, not a window.
    again = LogRequestData(target_system=1, target_component=1, id=1, ofs=0, count=11_520)
    service.receive(frame(again), LINK, now + 1.0)
    assert len(service.messages_to_send(now + 1.0)) == service._pacer.batch_bytes // CHUNK_BYTES


def drain(service: LogService, now: float) -> tuple[dict[int, int], float]:
    """Every LOG_DATA due from ``now`` on, jumping to each deadline: {ofs: times sent}."""
    sent: dict[int, int] = {}
    while True:
        for m in messages(service.messages_to_send(now), LogData):
            assert isinstance(m, LogData)
            sent[m.ofs] = sent.get(m.ofs, 0) + 1
        deadline = service.next_deadline()
        if deadline is None:
            return sent, now
        now = deadline


def test_a_full_round_of_close_gaps_sends_the_rest_again_at_the_slower_pace() -> None:
    """MAVProxy over UDP, having lost every fifth datagram of a whole-log stream, asks for
    20 gaps per round, one round per 0.7 s: 200 gaps would take 10 rounds. A full round
    of gaps closer together than the pace sends in 0.7 s is answered with the gaps, then
    everything from the last one to the end of what was sent, at the halved pace."""
    size = 90 * 12 * 1000  # a thousand datagrams of 12 chunks
    service = make({"run-0001.tlog": content(size)})
    whole = LogRequestData(target_system=1, target_component=1, id=1, ofs=0, count=0xFFFFFFFF)
    service.receive(frame(whole), OTHER, 0.0)
    first, now = drain(service, 0.0)
    assert len(first) == size // 90
    rate = service._pacer.rate
    gaps = [(ofs, 90 * 12) for ofs in range(90 * 12 * 3, 90 * 12 * 103, 90 * 12 * 5)]
    now += 0.7
    for ofs, count in gaps:  # the first round: 20 gaps at once
        gap = LogRequestData(target_system=1, target_component=1, id=1, ofs=ofs, count=count)
        service.receive(frame(gap), OTHER, now)
    again, end = drain(service, now)
    last_end = gaps[-1][0] + gaps[-1][1]
    assert service._pacer.rate == rate / 2
    assert service.go_backs == 1
    assert all(again.get(ofs) == 1 for ofs, _ in gaps)
    assert sorted(o for o in again if o >= last_end) == list(range(last_end, size, 90))
    assert len(again) == 20 * 12 + (size - last_end) // 90  # and nothing else
    assert (end - now) * service._pacer.rate == pytest.approx(len(again) * 90, rel=0.05)
    # A round of gaps in what was sent again halves the pace again and goes back again.
    second = [(ofs, 90) for ofs in range(last_end + 900, last_end + 900 + 20 * 1800, 1800)]
    now = end + 0.7
    for ofs, count in second:
        gap = LogRequestData(target_system=1, target_component=1, id=1, ofs=ofs, count=count)
        service.receive(frame(gap), OTHER, now)
    third, _ = drain(service, now)
    assert service._pacer.rate == rate / 4
    assert service.go_backs == 2
    assert min(o for o in third if o > second[-1][0]) == second[-1][0] + 90


def test_sparse_or_few_gaps_are_only_served() -> None:
    """Fewer than a full round, or gaps further apart than 0.7 s of the pace: only the gaps
    (their rounds cost less than sending everything again)."""
    size = 90 * 12 * 1000
    for gaps in (
        [(ofs, 90) for ofs in range(0, 19 * 900, 900)],  # 19: the client's last round
        [(ofs, 90) for ofs in range(0, 20 * 50_000, 50_000)],  # 20, 1 MB apart
    ):
        service = make({"run-0001.tlog": content(size)})
        whole = LogRequestData(target_system=1, target_component=1, id=1, ofs=0, count=0xFFFFFFFF)
        service.receive(frame(whole), OTHER, 0.0)
        _, now = drain(service, 0.0)
        for ofs, count in gaps:
            gap = LogRequestData(target_system=1, target_component=1, id=1, ofs=ofs, count=count)
            service.receive(frame(gap), OTHER, now + 0.7)
        again, _ = drain(service, now + 0.7)
        assert sorted(again) == [ofs for ofs, _ in gaps]
        assert service.go_backs == 0
