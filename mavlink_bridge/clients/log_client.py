"""The ground-station side of MAVLink's log protocol (LOG_REQUEST_LIST … LOG_REQUEST_END), sans-IO.

:class:`LogLister` lists a vehicle's logs and :class:`LogFetcher` downloads one, asking
again for the holes a lossy link leaves; each has the
:class:`~mavlink_bridge.services.service.Service` shape and ends ``done`` with ``error``
None or one line (the vehicle's STATUSTEXT when it refuses).

See docs/architecture.md, the ground-station clients (logs).
"""

from __future__ import annotations

from autopilot.mavlink_enums import MavSeverity
from mavlink_bridge.services.service import Outgoing
from mavlink_bridge.wire.codec import Frame
from mavlink_bridge.wire.messages import (
    LogData,
    LogEntry,
    LogRequestData,
    LogRequestEnd,
    LogRequestList,
    Message,
    Statustext,
)

__all__ = ["GAP_S", "MAX_LOG_BYTES", "MAX_TRIES", "TIMEOUT_S", "LogFetcher", "LogLister"]

TIMEOUT_S = 1.5
GAP_S = 0.5
MAX_TRIES = 5
CHUNK = 90
#: The largest log fetched (held in memory: the web station sends it to a page whole).
MAX_LOG_BYTES = 64 * 1024 * 1024
_ALL = 0xFFFF
_TO_END = 0xFFFFFFFF
_SEVERITY_WARNING = MavSeverity.WARNING


def _printable(text: str) -> str:
    return "".join(c if " " <= c <= "~" else "?" for c in text).strip()


class _LogTransfer:
    def __init__(self, target_system: int, target_component: int, now: float) -> None:
        self.target_system = target_system
        self.target_component = target_component
        self.done = False
        self.error: str | None = None
        self.reason: str | None = None  # the vehicle's last warning, if any
        self._outbox: list[Outgoing] = []
        self._tries = 0
        self._due_s: float | None = now

    def _from_target(self, frame: Frame) -> bool:
        return frame.src_system == self.target_system and (
            self.target_component == 0 or frame.src_component == self.target_component
        )

    def receive(self, frame: Frame, link: str, now: float) -> None:
        if self.done or not self._from_target(frame):
            return
        message = frame.message
        if isinstance(message, Statustext):
            if message.severity <= _SEVERITY_WARNING:
                self.reason = _printable(message.text)
        else:
            self._handle(message, now)

    def _handle(self, message: Message, now: float) -> None:
        raise NotImplementedError

    def messages_to_send(self, now: float) -> list[Outgoing]:
        out, self._outbox = self._outbox, []
        return out

    def next_deadline(self) -> float | None:
        return None if self.done else self._due_s

    def _send(self, message: Message) -> None:
        self._outbox.append(Outgoing(message=message))

    def _fail(self, what: str) -> None:
        self.done = True
        self.error = what if self.reason is None else f"{what} ({self.reason})"
        self._due_s = None


class LogLister(_LogTransfer):
    """The vehicle's list of logs, into ``entries`` (id to LOG_ENTRY)."""

    def __init__(self, target_system: int, target_component: int, now: float) -> None:
        super().__init__(target_system, target_component, now)
        self.entries: dict[int, LogEntry] = {}
        self._last: int | None = None
        self._request(now)

    def _request(self, now: float) -> None:
        self._tries += 1
        self._due_s = now + TIMEOUT_S
        self._send(
            LogRequestList(
                target_system=self.target_system,
                target_component=self.target_component,
                start=0,
                end=_ALL,
            )
        )

    def _handle(self, message: Message, now: float) -> None:
        if not isinstance(message, LogEntry):
            return
        self._tries = 0
        self._due_s = now + TIMEOUT_S
        if message.num_logs == 0:
            self.done = True
            self._due_s = None
            return
        self._last = message.last_log_num
        self.entries[message.id] = message
        first = message.last_log_num - message.num_logs + 1
        if all(i in self.entries for i in range(max(first, 1), message.last_log_num + 1)):
            self.done = True
            self._due_s = None

    def on_timer(self, now: float) -> None:
        if self.done or self._due_s is None or now < self._due_s:
            return
        if self._tries >= MAX_TRIES:
            if self.entries:
                self.done = True  # what came is the list (a vehicle that lost some)
                self._due_s = None
            else:
                self._fail(f"no reply to LOG_REQUEST_LIST after {self._tries} tries")
            return
        self._request(now)


class LogFetcher(_LogTransfer):
    """Log ``log_id`` of ``size`` bytes (its LOG_ENTRY's), into ``data``."""

    def __init__(
        self, target_system: int, target_component: int, log_id: int, size: int, now: float
    ) -> None:
        super().__init__(target_system, target_component, now)
        if not 0 <= size <= MAX_LOG_BYTES:
            raise ValueError(f"log {log_id} is {size} bytes, more than {MAX_LOG_BYTES}")
        self.log_id = log_id
        self.size = size
        self._buffer = bytearray(size)
        self._have = bytearray((size + CHUNK - 1) // CHUNK)  # one flag per chunk
        self._end: int | None = None  # where a short chunk said the log ends
        self.received = 0
        # The listed size, not "to the end": a log being written has grown since.
        self._ask(0, size if size > 0 else _TO_END, now)

    @property
    def data(self) -> bytes:
        """The log, once done (up to its end)."""
        end = self.size if self._end is None else self._end
        return bytes(self._buffer[:end])

    def _ask(self, ofs: int, count: int, now: float) -> None:
        self._tries += 1
        self._due_s = now + (TIMEOUT_S if self.received == 0 else GAP_S)
        self._send(
            LogRequestData(
                target_system=self.target_system,
                target_component=self.target_component,
                id=self.log_id,
                ofs=ofs,
                count=count,
            )
        )

    def _handle(self, message: Message, now: float) -> None:
        if not isinstance(message, LogData) or message.id != self.log_id:
            return
        self._due_s = now + GAP_S
        ofs, count = message.ofs, message.count
        if count < CHUNK:
            end = ofs + count
            self._end = end if self._end is None else min(self._end, end)
        if count > 0 and ofs % CHUNK == 0 and ofs < self.size:
            index = ofs // CHUNK
            if not self._have[index]:
                kept = min(count, self.size - ofs)  # a log that grew: up to the listed size
                self._have[index] = 1
                self._buffer[ofs : ofs + kept] = bytes(message.data[:kept])
                self.received += kept
                self._tries = 0
        if self._first_hole() is None:
            self._finish()

    def _first_hole(self) -> int | None:
        end = self.size if self._end is None else self._end
        chunks = (end + CHUNK - 1) // CHUNK
        hole = self._have.find(0, 0, chunks)
        return None if hole < 0 else hole

    def _finish(self) -> None:
        self.done = True
        self._due_s = None
        self._send(
            LogRequestEnd(target_system=self.target_system, target_component=self.target_component)
        )

    def on_timer(self, now: float) -> None:
        if self.done or self._due_s is None or now < self._due_s:
            return
        hole = self._first_hole()
        if hole is None:
            self._finish()
            return
        if self._tries >= MAX_TRIES:
            self._fail(
                f"log {self.log_id}: no data at byte {hole * CHUNK} after {self._tries} tries"
            )
            self._send(
                LogRequestEnd(
                    target_system=self.target_system, target_component=self.target_component
                )
            )
            return
        last = hole
        end = self.size if self._end is None else self._end
        chunks = (end + CHUNK - 1) // CHUNK
        while last + 1 < chunks and not self._have[last + 1]:
            last += 1
        self._ask(hole * CHUNK, (last + 1 - hole) * CHUNK, now)
