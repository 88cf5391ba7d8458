"""The log download against a model of MAVProxy over UDP: a client slower than the pace.

MAVProxy's ``log download`` (``mavproxy_log.py``) asks for the whole log at once, writes
each LOG_DATA at its offset, and after 0.7 s without any asks for the gaps below the
highest chunk it has, 20 at most (or, with none, for what follows it). Over UDP what its
socket cannot hold while it is busy is lost. The model here: a socket of
``SOCKET_DATAGRAMS`` datagrams of 12 LOG_DATA (a 212 KB buffer), read at ``read_rate``
bytes of log a second, on the vehicle's simulated time in 1 ms steps. It measures the
service's own rules (pace, halving, gap queue, going back), not a real MAVProxy: the
bench (``python -m bench.log_download``) does that.
"""

from __future__ import annotations

from collections import deque

import pytest
from test_log_service import MemoryLogs, content

from mavlink_bridge.services import log_service
from mavlink_bridge.services.log_service import CHUNK_BYTES, LogService
from mavlink_bridge.wire.codec import Frame
from mavlink_bridge.wire.messages import LogData, LogRequestData

LINK = "udpout:127.0.0.1:14550"
SOCKET_DATAGRAMS = 92
FRAMES_PER_DATAGRAM = 12
STEP_S = 0.001


def request(ofs: int, count: int) -> Frame:
    message = LogRequestData(target_system=1, target_component=1, id=1, ofs=ofs, count=count)
    return Frame(src_system=255, src_component=190, message=message, signed=False)


def download_time(size: int, read_rate: float, limit_s: float = 600.0) -> tuple[float, int]:
    """Seconds of the vehicle's time until the model client has every chunk; its retries."""
    service = LogService(1, 1)
    service.files = MemoryLogs({"run-0001.tlog": content(size)})
    chunks = -(-size // CHUNK_BYTES)
    have: set[int] = set()
    socket: deque[list[int]] = deque()
    credit = 0.0
    quiet_since = 0.0
    retries = 0
    now = 0.0
    service.receive(request(0, 0xFFFFFFFF), LINK, now)
    while now < limit_s:
        sent = [
            o.message.ofs // CHUNK_BYTES
            for o in service.messages_to_send(now)
            if isinstance(o.message, LogData) and o.message.count
        ]
        for first in range(0, len(sent), FRAMES_PER_DATAGRAM):
            if len(socket) < SOCKET_DATAGRAMS:
                socket.append(sent[first : first + FRAMES_PER_DATAGRAM])
        credit = min(credit + read_rate * STEP_S, 2 * FRAMES_PER_DATAGRAM * CHUNK_BYTES)
        while socket and credit >= len(socket[0]) * CHUNK_BYTES:
            datagram = socket.popleft()
            credit -= len(datagram) * CHUNK_BYTES
            have.update(datagram)
            quiet_since = now
        if len(have) == chunks:
            return now, retries
        if now - quiet_since > 0.7:
            quiet_since = now
            highest = max(have)
            missing = sorted(set(range(highest)) - have)
            if not missing:
                service.receive(request((highest + 1) * CHUNK_BYTES, 0xFFFFFFFF), LINK, now)
                retries += 1
            ranges: list[tuple[int, int]] = []
            for index in missing:
                if ranges and ranges[-1][1] == index:
                    ranges[-1] = (ranges[-1][0], index + 1)
                elif len(ranges) < 20:
                    ranges.append((index, index + 1))
                else:
                    break
            for start, end in ranges:
                service.receive(
                    request(start * CHUNK_BYTES, (end - start) * CHUNK_BYTES), LINK, now
                )
                retries += 1
        now = round(now + STEP_S, 6)
    raise AssertionError(f"not done in {limit_s} s: {len(have)} of {chunks} chunks")


def test_a_client_that_keeps_up_loses_nothing() -> None:
    size = 1_000_000
    took, retries = download_time(size, read_rate=800_000.0)
    assert retries == 0
    assert took == pytest.approx(size / log_service.INITIAL_DATAGRAM_RATE_BYTES_PER_S, rel=0.1)


@pytest.mark.slow
@pytest.mark.parametrize("read_rate", [150_000.0, 250_000.0, 400_000.0])
def test_going_back_after_a_dense_round_beats_gap_rounds(
    read_rate: float, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A client that reads slower than the pace (here 500 kB/s) loses part of the first
    pass: its gaps, 20 per 0.7 s round, take longer than sending the rest again (in the
    model 54, 69 and 31 s against 28, 12 and 12 s for 2 MB)."""
    size = 2_000_000
    going_back, _ = download_time(size, read_rate)
    monkeypatch.setattr(log_service, "GAP_ROUND", 10**9)  # never a full round
    gaps_only, _ = download_time(size, read_rate)
    assert going_back < 0.6 * gaps_only
    assert going_back < 3.0 * size / read_rate
