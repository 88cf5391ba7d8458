"""A recording pymavlink station: every message in and out, stamped with simulated time.

A :class:`Station` is one ground station on one TCP connection to a peer; a session
asks with :meth:`Station.request` and records what it saw with :meth:`Station.observe`;
every message in and out is in :attr:`Station.transcript`.

See docs/benches.md, "The conformance stations".
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

os.environ["MAVLINK20"] = "1"  # before pymavlink's mavutil is first imported
from pymavlink import mavutil

if mavutil.mavlink.WIRE_PROTOCOL_VERSION != "2.0":  # imported earlier without MAVLINK20
    mavutil.set_dialect(mavutil.current_dialect)

mavlink: Any = mavutil.mavlink

GCS_SYSID = 255
GCS_COMPID = 190
VEHICLE = (1, 1)


class SessionError(RuntimeError):
    """A session could not go on (no vehicle, lost link): the run says so for that session."""


@dataclass(slots=True)
class Station:
    """One ground station on one connection to a peer, recording what passes."""

    url: str
    speedup: float
    mavlink1: bool = False
    transcript: list[dict[str, Any]] = field(default_factory=list)
    observations: dict[str, str] = field(default_factory=dict)
    conn: Any = None
    pending: list[Any] = field(default_factory=list)
    _sim_s: float = 0.0
    _sim_wall: float = 0.0
    _last_heartbeat_sim: float = -10.0
    recording: bool = True
    #: How long the last :meth:`request` waited for its reply (simulated seconds).
    last_latency_s: float = 0.0

    def __post_init__(self) -> None:
        deadline = time.monotonic() + 20.0
        while True:
            try:
                self.conn = mavutil.mavlink_connection(
                    self.url, source_system=GCS_SYSID, source_component=GCS_COMPID
                )
                break
            except OSError as error:
                if time.monotonic() > deadline:
                    raise SessionError(f"cannot connect to {self.url}: {error}") from error
                time.sleep(0.2)
        self._sim_wall = time.monotonic()
        self.heartbeat()
        if self.recv(["HEARTBEAT"], 10.0, wall=True) is None:
            raise SessionError(f"no heartbeat from the vehicle on {self.url}")

    # -- the clock ------------------------------------------------------------------------

    def now(self) -> float:
        """The peer's simulated time in seconds (estimated between its time stamps)."""
        return self._sim_s + (time.monotonic() - self._sim_wall) * self.speedup

    def _clock(self, message: Any) -> None:
        boot_ms = getattr(message, "time_boot_ms", None)
        if boot_ms is None or message.get_srcSystem() != VEHICLE[0]:
            return
        self._sim_s = boot_ms / 1000.0
        self._sim_wall = time.monotonic()

    # -- sending and receiving ---------------------------------------------------------------

    def send(self, message: Any) -> None:
        """Send a pymavlink message (MAVLink 1 frames if this station is MAVLink 1)."""
        self.conn.mav.send(message, force_mavlink1=self.mavlink1)
        if self.recording:
            self.transcript.append(
                {"t": round(self.now(), 3), "dir": "out", **_fields(message), "v": self._v()}
            )

    def _v(self) -> int:
        return 1 if self.mavlink1 else 2

    def heartbeat(self) -> None:
        self._last_heartbeat_sim = self.now()
        self.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))

    def _pump(self, timeout_wall: float) -> Any:
        """One message from the link (or None), recorded and clocked."""
        if self.now() - self._last_heartbeat_sim >= 1.0:
            self.heartbeat()
        if timeout_wall > 0:
            message = self.conn.recv_match(blocking=True, timeout=timeout_wall)
        else:
            message = self.conn.recv_match(blocking=False)
        if message is None:
            return None
        if message.get_type() == "BAD_DATA":
            return None
        self._clock(message)
        if self.recording:
            buf = message.get_msgbuf()
            version = 2 if buf and buf[0] == 0xFD else 1
            # Stamped with the vehicle's own time (its last time stamp), not the estimate
            # run on from the wall: a station that was not scheduled for a moment reads a
            # backlog at once, and wall time would put it ahead by the stall x speedup.
            self.transcript.append(
                {"t": round(self._sim_s, 3), "dir": "in", **_fields(message), "v": version}
            )
        return message

    def drain(self) -> None:
        """Drop what has arrived so far (after recording it)."""
        while self._pump(0.0) is not None:
            pass
        self.pending.clear()

    def recv(
        self,
        types: list[str],
        timeout_s: float,
        condition: Callable[[Any], bool] | None = None,
        wall: bool = False,
    ) -> Any:
        """The first pending or new vehicle message of ``types`` that ``condition`` takes.

        ``timeout_s`` is simulated seconds (wall seconds with ``wall``); None after it.
        """
        for index, message in enumerate(self.pending):
            if _matches(message, types, condition):
                del self.pending[: index + 1]
                return message
        self.pending.clear()
        start_sim, start_wall = self.now(), time.monotonic()
        wall_limit = timeout_s if wall else timeout_s / self.speedup * 4 + 5.0
        while True:
            elapsed_sim = self.now() - start_sim
            elapsed_wall = time.monotonic() - start_wall
            if (not wall and elapsed_sim >= timeout_s) or elapsed_wall >= wall_limit:
                return None
            message = self._pump(0.05)
            if message is not None and _matches(message, types, condition):
                return message

    def collect(self, duration_s: float, types: list[str] | None = None) -> list[Any]:
        """Every vehicle message (of ``types``) over the next ``duration_s`` simulated s."""
        found: list[Any] = []
        start_sim, start_wall = self.now(), time.monotonic()
        wall_limit = duration_s / self.speedup * 4 + 5.0
        while self.now() - start_sim < duration_s and time.monotonic() - start_wall < wall_limit:
            message = self._pump(0.05)
            if message is not None and _matches(message, types, None):
                found.append(message)
        return found

    def wait(self, duration_s: float) -> None:
        """Let ``duration_s`` simulated seconds pass, answering nothing but heartbeats."""
        self.collect(duration_s, [])

    def request(
        self,
        message: Any,
        types: list[str],
        timeout_s: float = 2.0,
        condition: Callable[[Any], bool] | None = None,
    ) -> tuple[Any, float]:
        """Send ``message``, then the first reply of ``types``: (reply or None, latency s)."""
        self.drain()
        sent = self.now()
        self.send(message)
        reply = self.recv(types, timeout_s, condition)
        self.last_latency_s = self.now() - sent
        return reply, self.last_latency_s

    def replies(self, message: Any, types: list[str], duration_s: float) -> list[Any]:
        """Send ``message``, then every vehicle message of ``types`` for ``duration_s``."""
        self.drain()
        self.send(message)
        return self.collect(duration_s, types)

    # -- observations ---------------------------------------------------------------------------

    def observe(self, step: str, value: str) -> None:
        """Record what a ground station saw at ``step`` (unique within the session)."""
        key, n = step, 2
        while key in self.observations:
            key, n = f"{step}#{n}", n + 1
        self.observations[key] = value

    def close(self) -> None:
        if self.conn is not None:
            self.conn.close()


def field_is(name: str, value: Any) -> Callable[[Any], bool]:
    """A condition: the message's field ``name`` equals ``value``."""
    return lambda message: bool(getattr(message, name) == value)


def _matches(
    message: Any, types: list[str] | None, condition: Callable[[Any], bool] | None
) -> bool:
    if (message.get_srcSystem(), message.get_srcComponent()) != VEHICLE:
        return False
    if types is not None and message.get_type() not in types:
        return False
    return condition is None or bool(condition(message))


def _fields(message: Any) -> dict[str, Any]:
    fields: dict[str, Any] = {"msg": message.get_type()}
    for name in message.get_fieldnames():
        value = getattr(message, name)
        if isinstance(value, bytes | bytearray):
            value = value.hex()
        elif isinstance(value, list):
            value = [v for v in value]
        fields[name] = value
    fields["src"] = [message.get_srcSystem(), message.get_srcComponent()]
    return fields
