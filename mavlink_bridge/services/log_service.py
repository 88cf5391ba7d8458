"""Log download over MAVLink (LOG_REQUEST_LIST ... LOG_REQUEST_END), sans-IO, as ArduPilot.

:class:`LogService` serves the state directory's logs through a :class:`LogFiles` port
(:class:`LogDirectory` on the disk) at the pace a :class:`Pacer` sets. What it answers is
in docs/mavlink.md (logs and MAVLink FTP); the pace, the window and the resend after a
full round of gaps are in docs/architecture.md (the log service).
"""

from __future__ import annotations

import contextlib
import math
import os
import re
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar, Protocol

from autopilot.mavlink_enums import MavSeverity
from mavlink_bridge.services.service import Outgoing, addressed_to_us
from mavlink_bridge.services.statustext import StatusTextSender
from mavlink_bridge.wire.codec import Frame
from mavlink_bridge.wire.messages import (
    LogData,
    LogEntry,
    LogErase,
    LogRequestData,
    LogRequestEnd,
    LogRequestList,
    Message,
)

__all__ = ["CHUNK_BYTES", "LogDirectory", "LogFile", "LogFiles", "LogService", "Pacer"]

#: LOG_DATA's data field.
CHUNK_BYTES = 90
#: ArduPilot SITL's ceiling: 40 LOG_DATA per GCS update at 400 Hz.
DEFAULT_RATE_BYTES_PER_S = 1_500_000.0
#: The pace a download starts at on a datagram link (``udpin:``, ``udpout:``), where
#: nothing holds back what the client cannot read in time. MAVProxy asks for a whole log
#: at once and reads a datagram (a dozen LOG_DATA, see ``links.MAX_DATAGRAM_BYTES``) per
#: turn of its loop; what it cannot take is lost and comes back as gap requests (and, when
#: much is lost, makes the rest go again at half the pace: see "Going back").
INITIAL_DATAGRAM_RATE_BYTES_PER_S = 500_000.0
#: The least a download slows down to.
MIN_RATE_BYTES_PER_S = 50_000.0
#: Losses (re-requests) within this long of a slow-down count as the same loss.
SLOW_DOWN_INTERVAL_S = 0.5
DEFAULT_BATCH_S = 0.005
#: Batches a late wake may send at once (see :class:`Pacer`).
PACER_CARRY = 2
_LOG_NAME = re.compile(r"(run|board)-(\d+)\.tlog")
_KIND_ORDER = {"run": 0, "board": 1}
_ERASE_JOURNAL = ".erase"
#: Requests of the log being sent that wait for their turn (MAVProxy sends 20 at once).
MAX_QUEUED = 64
#: MAVProxy's gap requests per round (it asks for at most 20 gaps after 0.7 s of silence).
GAP_ROUND = 20
#: Re-requests less than this apart are one round.
ROUND_S = 0.25
#: MAVProxy's round: the silence after which it asks for the gaps.
ROUND_PACE_S = 0.7
#: The most one LOG_DATA takes on a link: a signed MAVLink 2 frame of its 97-byte payload.
LOG_DATA_WIRE_BYTES = 122
#: What a download leaves of a link's room (see ``LogService.room``) for everything else
#: the vehicle sends on it meanwhile: telemetry, replies, texts.
ROOM_KEPT_BYTES = 32 * 1024
#: LOG_DATA a new request gets at once, at the ceiling's pace (in proportion below it):
#: MAVSDK's whole chunk (128 of them), a quarter of QGroundControl's.
WINDOW_CHUNKS = 128


@dataclass(frozen=True, slots=True, kw_only=True)
class LogFile:
    """One log as listed: its file name in the logs directory, size, time, whether in use."""

    name: str
    size_bytes: int
    mtime_s: int
    in_use: bool = False


class LogFiles(Protocol):
    """Where the logs are (the disk, or memory in tests)."""

    def logs(self) -> list[LogFile]:
        """Every log, oldest first (the order of the ids)."""
        ...

    def read(self, name: str, offset: int, size: int) -> bytes:
        """Up to ``size`` bytes of log ``name`` from ``offset`` (fewer at its end);
        ``OSError`` if it cannot be read."""
        ...

    def erase(self) -> int:
        """Remove every log not in use, all or none; how many. ``OSError`` if refused."""
        ...


class Pacer:
    """A byte budget that refills at ``rate`` per second of ``now``, up to ``carry``
    batches; due again when it holds one batch.

    With ``carry`` 1 a wake later than its deadline loses the lateness: the runner's wakes
    come about a millisecond late, which took 12 % off a 5 ms batch's pace. With 2 the
    next wake sends what fell due meanwhile (at most two batches in one wake).
    """

    def __init__(self, rate_bytes_per_s: float, batch_s: float, *, carry: int = 1) -> None:
        if not rate_bytes_per_s > 0 or not batch_s > 0 or carry < 1:
            raise ValueError("the rate and the batch must be positive, the carry at least 1")
        self.rate = rate_bytes_per_s
        self.carry = carry
        self.batch_bytes = max(1.0, rate_bytes_per_s * batch_s)
        self._budget = self.batch_bytes
        self._at: float | None = None

    def set_rate(self, rate_bytes_per_s: float, batch_s: float) -> None:
        """A new rate from now on (what is in the budget stays, up to the new batch)."""
        self.rate = rate_bytes_per_s
        self.batch_bytes = max(1.0, rate_bytes_per_s * batch_s)
        self._budget = min(self._budget, self.carry * self.batch_bytes)

    def start(self, now: float, burst_bytes: float = 0.0) -> None:
        """A transfer starts: a full batch is due at once, or ``burst_bytes`` if more."""
        self._budget = max(self.batch_bytes, burst_bytes)
        self._at = now

    def take(self, now: float, cost: float) -> int:
        """How many items of ``cost`` bytes may go now (the budget is spent for them)."""
        if self._at is None:
            self.start(now)
        assert self._at is not None
        cap = self.carry * self.batch_bytes
        if now > self._at and self._budget < cap:
            self._budget = min(cap, self._budget + (now - self._at) * self.rate)
        self._at = max(self._at, now)
        count = int(self._budget // cost)
        self._budget -= count * cost
        return count

    def next_due(self, cost: float) -> float:
        """When the budget holds one batch again (or at least one item)."""
        assert self._at is not None
        want = max(cost, self.batch_bytes)
        return self._at + max(0.0, want - self._budget) / self.rate


@dataclass(slots=True)
class _Flow:
    """The pace of one link's downloads of one log (docs/architecture.md, the log service)."""

    link: str
    log_id: int
    rate: float
    end: int = 0
    highest: int = -1
    slowed_at: float = -math.inf
    #: The highest offset sent when the pace last slowed: a request for what lies below
    #: was lost at the pace before, and counts no more (one slow-down per loss, however
    #: many rounds the client takes to ask for all it lost).
    loss_mark: int = -1
    #: The re-requests of the current round (those less than ``ROUND_S`` apart): how
    #: many, when the last came, the lowest offset asked and the end of the highest.
    round_count: int = 0
    round_at: float = -math.inf
    round_start: int = 0
    round_end: int = 0


@dataclass(slots=True)
class _Transfer:
    link: str
    log_id: int
    name: str
    size: int
    offset: int
    remaining: int
    listing: list[LogFile] | None = None
    next_entry: int = 0
    last_entry: int = 0


class LogService:
    """Serves the logs of a :class:`LogFiles` port (none: no logs) on the link that asks."""

    HANDLES: ClassVar[tuple[type[Message], ...]] = (
        LogRequestList,
        LogRequestData,
        LogErase,
        LogRequestEnd,
    )

    def __init__(
        self,
        system_id: int,
        component_id: int,
        *,
        texts: StatusTextSender | None = None,
        armed: Callable[[], bool] = lambda: False,
        rate_bytes_per_s: float = DEFAULT_RATE_BYTES_PER_S,
        batch_s: float = DEFAULT_BATCH_S,
    ) -> None:
        self.system_id = system_id
        self.component_id = component_id
        self.files: LogFiles | None = None
        self._texts = texts or StatusTextSender()
        self._armed = armed
        self._max_rate = rate_bytes_per_s
        self._batch_s = batch_s
        self._pacer = Pacer(rate_bytes_per_s, batch_s, carry=PACER_CARRY)
        self._flow: _Flow | None = None
        self._sending: _Transfer | None = None
        #: Further requests (ofs, count) of the same log on the same link, served in turn.
        self._queued: deque[tuple[int, int]] = deque()
        self._listing: _Transfer | None = None
        self._out: list[Outgoing] = []
        self._warned_armed = False
        #: Counters: chunks sent, bytes sent, lists answered, erases, read failures.
        self.chunks_sent = 0
        self.bytes_sent = 0
        self.lists = 0
        self.erased = 0
        self.read_errors = 0
        #: Rounds of gap requests answered by sending again what followed (see _go_back).
        self.go_backs = 0
        #: The bytes a link would still take now (None: no limit but the pace). A download
        #: sends no more than that, less ``ROOM_KEPT_BYTES``, as ArduPilot sends LOG_DATA
        #: only while the link has space: on a stream (TCP, serial) whose reader is slower
        #: than the pace, nothing is lost, so nothing is asked for again.
        self.room: Callable[[str], int] | None = None

    @property
    def in_progress(self) -> bool:
        return self._sending is not None or self._listing is not None

    # -- the Service shape ------------------------------------------------------------

    def receive(self, frame: Frame, link: str, now: float) -> None:
        message = frame.message
        if not isinstance(message, LogRequestList | LogRequestData | LogErase | LogRequestEnd):
            return
        if not addressed_to_us(
            message.target_system, message.target_component, self.system_id, self.component_id
        ):
            return
        if self._armed():
            if not self._warned_armed:
                self._warned_armed = True
                self._say(MavSeverity.ERROR, "Disarm for log download", link)
            return
        self._warned_armed = False
        if isinstance(message, LogRequestList):
            self.handle_log_request_list(message, link, now)
        elif isinstance(message, LogRequestData):
            self.handle_log_request_data(message, link, now)
        elif isinstance(message, LogErase):
            self.handle_log_erase(link)
        else:
            self._sending = None
            self._listing = None
            self._queued.clear()

    def messages_to_send(self, now: float) -> list[Outgoing]:
        if self._armed():
            out, self._out = self._out, []
            return out
        if self._listing is not None:
            self._send_listing()
        if self._sending is not None:
            self._send_data(now)
        out, self._out = self._out, []
        return out

    def next_deadline(self) -> float | None:
        if self._sending is None or self._armed():
            return None
        return self._pacer.next_due(CHUNK_BYTES)

    def on_timer(self, now: float) -> None:
        """Nothing: what is due goes out in :meth:`messages_to_send`."""

    def remove_link(self, link: str) -> None:
        """A link is gone: so is any transfer to it."""
        if self._sending is not None and self._sending.link == link:
            self._sending = None
            self._queued.clear()
        if self._listing is not None and self._listing.link == link:
            self._listing = None

    # -- handlers -----------------------------------------------------------------------

    def _busy_elsewhere(self, link: str) -> bool:
        busy = self._sending or self._listing
        return busy is not None and busy.link != link

    def handle_log_request_list(self, message: LogRequestList, link: str, now: float) -> None:
        if self._sending is not None or self._listing is not None:
            self._say(MavSeverity.INFO, "Log download in progress", link)
            return
        listing = self._logs()
        self.lists += 1
        count = len(listing)
        if count == 0:
            first = last = 0
        else:
            first = max(1, message.start)
            last = min(message.end, count)
        self._listing = _Transfer(
            link=link,
            log_id=0,
            name="",
            size=0,
            offset=0,
            remaining=0,
            listing=listing,
            next_entry=first,
            last_entry=last,
        )

    def handle_log_request_data(self, message: LogRequestData, link: str, now: float) -> None:
        current = self._sending
        if self._busy_elsewhere(link):
            self._say(MavSeverity.INFO, "Log download in progress", link)
            return
        self._adapt(message, link, now)
        self._request_data(message, link, now, current)
        self._go_back()

    def _request_data(
        self, message: LogRequestData, link: str, now: float, current: _Transfer | None
    ) -> None:
        if current is not None and current.log_id == message.id and current.remaining > 0:
            # A gap of the download in progress (MAVProxy asks for up to 20 at once): it
            # waits its turn. ArduPilot drops it, so that only the first is served per round.
            if len(self._queued) < MAX_QUEUED:
                self._queued.append((message.ofs, message.count))
            return
        self._queued.clear()
        if current is not None and current.log_id == message.id:
            name, size = current.name, current.size
        else:
            listing = self._logs()
            if not 1 <= message.id <= len(listing):
                self._sending = None
                self._listing = None
                return
            entry = listing[message.id - 1]
            name, size = entry.name, entry.size_bytes
        offset = message.ofs
        remaining = min(max(0, size - offset), message.count)
        self._listing = None
        self._sending = _Transfer(
            link=link,
            log_id=message.id,
            name=name,
            size=size,
            offset=offset,
            remaining=remaining,
        )
        # The first window goes in the reply itself (docs/architecture.md, the log service:
        # a client that asks chunk by chunk waits for each, and the runner's next wake may
        # be the cycle),
        # unless this asks again for what was sent: a client that lost it gets no burst
        # (MAVProxy's 20 gaps, a window each, would overflow its socket again).
        window = 0.0
        if self._flow is None or offset > self._flow.highest:
            window = WINDOW_CHUNKS * CHUNK_BYTES * self._pacer.rate / self._max_rate
        self._pacer.start(now, min(remaining, window))

    def _go_back(self) -> None:
        """After a full round of gap requests (MAVProxy's 20) whose gaps lie closer
        together than the pace sends in one of its rounds, send again everything from the
        last of them to the highest offset sent, at the pace now slowed: the client takes
        the copies of what it has (it writes each chunk at its offset) and its other gaps
        are filled in one pass, not 20 every 0.7 s."""
        flow, sending = self._flow, self._sending
        if flow is None or sending is None or flow.round_count != GAP_ROUND:
            return
        flow.round_count = 0  # one go-back per round
        top = min(sending.size, flow.highest + CHUNK_BYTES)
        if flow.round_end >= top or flow.round_end - flow.round_start >= ROUND_PACE_S * flow.rate:
            return
        # What is sent again from there on and asked for again was lost at this pace.
        flow.loss_mark = flow.round_end - 1
        self.go_backs += 1
        request = (flow.round_end, top - flow.round_end)
        if sending.remaining > 0:
            if len(self._queued) < MAX_QUEUED:
                self._queued.append(request)
            return
        offset, count = request
        self._sending = _Transfer(
            link=sending.link,
            log_id=sending.log_id,
            name=sending.name,
            size=sending.size,
            offset=offset,
            remaining=count,
        )

    def _adapt(self, message: LogRequestData, link: str, now: float) -> None:
        """The pace for this request: halved when it asks again for what was sent (it was
        lost: the client or its link cannot take the pace), doubled when it asks for what
        follows the last request (a client that asks chunk by chunk keeps up)."""
        flow = self._flow
        if flow is None or flow.link != link or flow.log_id != message.id:
            initial = self._max_rate
            if link.startswith("udp"):
                initial = min(initial, INITIAL_DATAGRAM_RATE_BYTES_PER_S)
            flow = self._flow = _Flow(link=link, log_id=message.id, rate=initial)
        elif message.ofs <= flow.highest:
            if message.ofs > flow.loss_mark and now - flow.slowed_at >= SLOW_DOWN_INTERVAL_S:
                flow.rate = max(MIN_RATE_BYTES_PER_S, flow.rate / 2)
                flow.slowed_at = now
                flow.loss_mark = flow.highest
            if now - flow.round_at > ROUND_S:
                flow.round_count, flow.round_start, flow.round_end = 0, message.ofs, 0
            flow.round_count += 1
            flow.round_at = now
            flow.round_start = min(flow.round_start, message.ofs)
            flow.round_end = max(flow.round_end, message.ofs + min(message.count, 1 << 31))
        elif message.ofs == flow.end:
            flow.rate = min(self._max_rate, flow.rate * 2)
        self._pacer.set_rate(flow.rate, self._batch_s)

    def handle_log_erase(self, link: str) -> None:
        if self.files is None:
            return
        self._sending = None
        self._listing = None
        try:
            self.erased += self.files.erase()
        except OSError as exc:
            self._say(MavSeverity.ERROR, f"Log erase failed: {exc.strerror or exc}", link)

    # -- sending ------------------------------------------------------------------------

    def _logs(self) -> list[LogFile]:
        if self.files is None:
            return []
        try:
            return self.files.logs()
        except OSError:
            self.read_errors += 1
            return []

    def _send_listing(self) -> None:
        listing = self._listing
        assert listing is not None and listing.listing is not None
        self._listing = None
        logs = listing.listing
        entry_id = listing.next_entry
        # ArduPilot sends one entry per GCS update; here they are all due at once (a few
        # dozen small messages), in order, ending with the last one asked for.
        while True:
            if entry_id == 0:
                size = time_utc = 0
            else:
                log = logs[entry_id - 1]
                size, time_utc = log.size_bytes, log.mtime_s
            self._out.append(
                Outgoing(
                    message=LogEntry(
                        id=entry_id,
                        num_logs=len(logs),
                        last_log_num=listing.last_entry,
                        time_utc=min(max(time_utc, 0), 0xFFFFFFFF),
                        size=min(size, 0xFFFFFFFF),
                    ),
                    to=listing.link,
                )
            )
            if entry_id >= listing.last_entry:
                break
            entry_id += 1

    def _send_data(self, now: float) -> None:
        budget = self._pacer.take(now, CHUNK_BYTES)
        if self.room is not None and self._sending is not None:
            space = self.room(self._sending.link) - ROOM_KEPT_BYTES
            budget = min(budget, max(0, space) // LOG_DATA_WIRE_BYTES)
        while budget > 0 and self._sending is not None:
            transfer = self._sending
            want = min(transfer.remaining, budget * CHUNK_BYTES)
            data = b""
            if want > 0 and self.files is not None:
                try:
                    data = self.files.read(transfer.name, transfer.offset, want)
                except OSError:
                    self.read_errors += 1  # reported as the end of the log, as ArduPilot does
            position = 0
            while budget > 0:
                piece = data[position : position + CHUNK_BYTES]
                position += len(piece)
                count = len(piece)
                budget -= 1
                self._out.append(
                    Outgoing(
                        message=LogData(
                            id=transfer.log_id,
                            ofs=transfer.offset,
                            count=count,
                            data=tuple(piece.ljust(CHUNK_BYTES, b"\x00")),
                        ),
                        to=transfer.link,
                    )
                )
                self.chunks_sent += 1
                self.bytes_sent += count
                flow = self._flow
                if flow is not None and count:
                    flow.highest = max(flow.highest, transfer.offset)
                    flow.end = transfer.offset + count
                transfer.offset += count
                transfer.remaining -= count
                if count < CHUNK_BYTES or transfer.remaining == 0:
                    self._sending = self._next_queued(transfer)
                    break

    def _next_queued(self, done: _Transfer) -> _Transfer | None:
        if not self._queued:
            return None
        offset, count = self._queued.popleft()
        return _Transfer(
            link=done.link,
            log_id=done.log_id,
            name=done.name,
            size=done.size,
            offset=offset,
            remaining=min(max(0, done.size - offset), count),
        )

    def _say(self, severity: int, text: str, link: str) -> None:
        for message in self._texts.messages(severity, text):
            self._out.append(Outgoing(message=message, to=link))


class LogDirectory:
    """The logs of a state directory's ``logs/`` on the disk.

    Their names and numbering: docs/architecture.md, the state directory.

    ``first_own_number``: the run number from which on the logs belong to this process's
    run (written now, never erased); None: every log there is erasable.

    The erase is atomic as a journal makes it: the names to remove are written first
    (``logs/.erase``, atomically: temporary file, fsync, rename), then removed one by
    one, then the journal. Once the journal is there the erase is decided: listed logs
    skip its names, and the next listing (or erase) finishes a removal that a crash cut
    short. So a listing shows the logs before the erase or after it, never a half.
    """

    def __init__(self, path: Path, first_own_number: int | None = None) -> None:
        self.path = path
        self.first_own_number = first_own_number

    def _number(self, name: str) -> tuple[int, int] | None:
        matched = _LOG_NAME.fullmatch(name)
        if matched is None:
            return None
        return int(matched.group(2)), _KIND_ORDER[matched.group(1)]

    def _in_use(self, number: int) -> bool:
        return self.first_own_number is not None and number >= self.first_own_number

    def logs(self) -> list[LogFile]:
        pending = self._finish_erase()
        found: list[tuple[tuple[int, int], LogFile]] = []
        try:
            entries = list(os.scandir(self.path))
        except FileNotFoundError:
            return []
        for entry in entries:
            key = self._number(entry.name)
            if key is None or entry.name in pending:
                continue
            try:
                info = entry.stat(follow_symlinks=False)
            except OSError:
                continue
            if not entry.is_file(follow_symlinks=False):
                continue
            found.append(
                (
                    key,
                    LogFile(
                        name=entry.name,
                        size_bytes=info.st_size,
                        mtime_s=math.floor(info.st_mtime),
                        in_use=self._in_use(key[0]),
                    ),
                )
            )
        found.sort(key=lambda item: item[0])
        return [log for _, log in found]

    def path_of(self, name: str) -> Path:
        """The file of log ``name`` (``FileNotFoundError`` for a name that is no log)."""
        if self._number(name) is None:
            raise FileNotFoundError(name)
        return self.path / name

    def read(self, name: str, offset: int, size: int) -> bytes:
        flags = os.O_RDONLY | os.O_CLOEXEC | os.O_NOFOLLOW
        fd = os.open(self.path_of(name), flags)
        try:
            return os.pread(fd, size, offset)
        finally:
            os.close(fd)

    def erase(self) -> int:
        from autopilot.storage import atomic_write_text

        names = [log.name for log in self.logs() if not log.in_use]
        if not names:
            return 0
        atomic_write_text(self.path / _ERASE_JOURNAL, "".join(f"{n}\n" for n in names))
        self._finish_erase()
        return len(names)

    def _finish_erase(self) -> set[str]:
        """Remove what the journal names; the names that could not be removed yet."""
        journal = self.path / _ERASE_JOURNAL
        try:
            text = journal.read_text(encoding="ascii", errors="replace")
        except FileNotFoundError:
            return set()
        left: set[str] = set()
        for name in text.splitlines():
            key = self._number(name)
            if key is None or self._in_use(key[0]):
                continue  # never a log of this run, whatever the journal says
            try:
                (self.path / name).unlink()
            except FileNotFoundError:
                continue
            except OSError:
                left.add(name)
        if not left:
            with contextlib.suppress(FileNotFoundError):
                journal.unlink()
        return left
