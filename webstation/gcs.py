"""The web server's MAVLink side: one ground station on one link, in the server's loop.

:class:`GroundStation` is a MAVLink ground station like ``rover monitor`` on the same
link side (:class:`rover.client_shell.GcsLink`), never a way into the vehicle's
internals. It drives sans-IO machines (a :class:`~webstation.vehicle_view.VehicleView`,
parameter, command, log and mission clients), asks for telemetry only while a page
watches (:meth:`watch`), and offers async methods (:meth:`command`, :meth:`upload`,
:meth:`param_set` …) that start a request and await its end.

See docs/web.md, "How it works".
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import AsyncIterator, Callable
from typing import Any, Protocol, TypeVar

from autopilot.mavlink_enums import MavCmd, MavComponent, MavDataStream
from autopilot.mission import Mission
from mavlink_bridge.clients.command_client import CommandClient, CommandOp
from mavlink_bridge.clients.log_client import LogFetcher, LogLister
from mavlink_bridge.clients.mission_client import MissionDownloader, MissionUploader
from mavlink_bridge.clients.param_client import ParamClient, ParamOp
from mavlink_bridge.links.links import LinkUrl
from mavlink_bridge.services.service import Outgoing
from mavlink_bridge.wire.codec import Frame
from mavlink_bridge.wire.messages import CommandLong, HomePosition, RequestDataStream
from mavlink_bridge.wire.signing import Signing
from rover.client_shell import GCS_COMPONENT, GCS_HEARTBEAT, GCS_SYSTEM, GcsLink
from webstation.vehicle_view import VehicleView

__all__ = [
    "GCS_COMPONENT",
    "GCS_HEARTBEAT",
    "GCS_SYSTEM",
    "MESSAGE_RATES_HZ",
    "BusyError",
    "GroundStation",
    "NoVehicleError",
]

_log = logging.getLogger(__name__)

STREAM_PERIOD_S = 10.0
#: How long after the last watcher left the streams are stopped (a page reloading
#: comes back well within it, and finds them running).
IDLE_AFTER_S = 5.0
#: How long a mission transfer waits for the one running before it is refused.
TRANSFER_WAIT_S = 15.0
#: The messages the page shows (MAVLink ids) and the rates it asks for them at, no
#: more: each costs the vehicle its building and sending and the station its decoding.
#: The heading and the ground speed are GLOBAL_POSITION_INT's (ATTITUDE and VFR_HUD
#: would double the position's traffic), the battery SYS_STATUS's (BATTERY_STATUS says
#: the same of the first battery); DISTANCE_SENSOR comes once per sonar of the ring
#: (each a message), so the radar is redrawn twice a second.
MESSAGE_RATES_HZ: tuple[tuple[int, float], ...] = (
    (33, 10.0),  # GLOBAL_POSITION_INT: the rover on the map, its heading and speed
    (1, 2.0),  # SYS_STATUS: sensors' health, battery
    (24, 2.0),  # GPS_RAW_INT: fix, satellites
    (42, 2.0),  # MISSION_CURRENT
    (62, 2.0),  # NAV_CONTROLLER_OUTPUT: cross-track, distance to the waypoint
    (193, 2.0),  # EKF_STATUS_REPORT: the estimator's flags
    (132, 2.0),  # DISTANCE_SENSOR: the radar
    (2, 1.0),  # SYSTEM_TIME: the page's lag is measured against it
)
_REQUEST_MESSAGE = MavCmd.REQUEST_MESSAGE
_SET_MESSAGE_INTERVAL = MavCmd.SET_MESSAGE_INTERVAL
_HOME_POSITION = HomePosition.MSG_ID
_ALL_STREAMS = MavDataStream.ALL
_AUTOPILOT = MavComponent.AUTOPILOT1
_MAX_WAKE_S = 1.0


class _Op(Protocol):
    @property
    def done(self) -> bool: ...


_T = TypeVar("_T", bound=_Op)
_Transfer = TypeVar("_Transfer", MissionUploader, MissionDownloader)
_LogT = TypeVar("_LogT", LogLister, LogFetcher)


class BusyError(Exception):
    """Another transfer of the same kind is running."""


class NoVehicleError(Exception):
    """No vehicle has been heard yet."""


class GroundStation:
    """One ground-station connection, run as a task of the caller's event loop.

    ``async with GroundStation(url) as gcs: ...`` or :meth:`start` / :meth:`close`.
    """

    def __init__(
        self,
        url: LinkUrl,
        *,
        system_id: int = GCS_SYSTEM,
        component_id: int = GCS_COMPONENT,
        sysid: int | None = None,
        signing: Signing | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        #: The link, and its counters (frames in and out, refused unsigned, failed sends).
        self.link = GcsLink(
            url,
            self._on_frames,
            source_system=system_id,
            source_component=component_id,
            signing=signing,
            clock=clock,
            on_up=self._on_up,
        )
        self.url = url
        self.system_id = system_id
        self.component_id = component_id
        self._clock = clock
        self.view = VehicleView(sysid)
        self.params: ParamClient | None = None
        self.commands: CommandClient | None = None
        self._transfer: MissionUploader | MissionDownloader | None = None
        self._transfer_lock = asyncio.Lock()
        self._log_transfer: LogLister | LogFetcher | None = None
        self._log_lock = asyncio.Lock()
        self._waiters: list[tuple[Any, asyncio.Future[Any]]] = []
        self._wakeup = asyncio.Event()
        self._task: asyncio.Task[None] | None = None
        self._streams_due_s: float | None = None
        self._watchers = 0
        #: When the streams are to be stopped (None: asked for, or stopped already).
        self._idle_due_s: float | None = None
        self.listeners: list[Callable[[Frame], None]] = []

    async def __aenter__(self) -> GroundStation:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def start(self) -> None:
        """Open the link (OSError naming the URL if it cannot) and start the loop task."""
        await self.link.open()
        self._task = asyncio.get_running_loop().create_task(self._run(), name="webstation-gcs")

    async def close(self) -> None:
        task, self._task = self._task, None
        if task is not None:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
        await self.link.close()
        for _, future in self._waiters:
            if not future.done():
                future.set_exception(ConnectionError("the ground station closed"))
        self._waiters.clear()

    def now(self) -> float:
        return self._clock()

    def watch(self, watching: bool) -> None:
        """One more watcher (``True``: a page opened) or one fewer: the telemetry streams
        are asked for at once while any watches, and stopped ``IDLE_AFTER_S`` after the
        last one left."""
        self._watchers = max(0, self._watchers + (1 if watching else -1))
        now = self._clock()
        if self._watchers:
            self._idle_due_s = None
            if watching and self._watchers == 1:
                self._streams_due_s = now
        elif not watching:
            self._streams_due_s = None
            self._idle_due_s = now + IDLE_AFTER_S
        self._wakeup.set()

    @property
    def watchers(self) -> int:
        return self._watchers

    # -- requests (awaited by the web server) ------------------------------------------

    def _target(self) -> int:
        sysid = self.view.sysid
        if sysid is None or self.commands is None or self.params is None:
            raise NoVehicleError("no vehicle heard yet")
        return sysid

    async def command(self, command: int, *params: float) -> CommandOp:
        """COMMAND_LONG to the vehicle; the op once answered or timed out."""
        self._target()
        assert self.commands is not None
        op = self.commands.long(command, self.now(), *params)
        return await self._wait(op)

    async def command_int(
        self,
        command: int,
        *,
        frame: int,
        params: tuple[float, float, float, float],
        x: int,
        y: int,
        z: float,
    ) -> CommandOp:
        self._target()
        assert self.commands is not None
        op = self.commands.int_(command, self.now(), frame=frame, params=params, x=x, y=y, z=z)
        return await self._wait(op)

    async def upload(self, mission: Mission, mission_type: int = 0) -> MissionUploader:
        sysid = self._target()
        async with self._transfer_turn():
            transfer = MissionUploader(
                mission,
                mission_type,
                sysid,
                _AUTOPILOT,
                self.now(),
                system_id=self.system_id,
                component_id=self.component_id,
            )
            return await self._run_transfer(transfer)

    async def download(self, mission_type: int = 0) -> MissionDownloader:
        sysid = self._target()
        async with self._transfer_turn():
            transfer = MissionDownloader(
                mission_type,
                sysid,
                _AUTOPILOT,
                self.now(),
                system_id=self.system_id,
                component_id=self.component_id,
            )
            return await self._run_transfer(transfer)

    @contextlib.asynccontextmanager
    async def _transfer_turn(self) -> AsyncIterator[None]:
        """One transfer at a time: a second waits its turn, up to ``TRANSFER_WAIT_S``."""
        try:
            await asyncio.wait_for(self._transfer_lock.acquire(), TRANSFER_WAIT_S)
        except TimeoutError:
            raise BusyError("another mission transfer is still running") from None
        try:
            yield
        finally:
            self._transfer_lock.release()

    async def _run_transfer(self, transfer: _Transfer) -> _Transfer:
        self._transfer = transfer
        try:
            return await self._wait(transfer)
        finally:
            self._transfer = None

    async def log_list(self) -> LogLister:
        """The vehicle's logs (LOG_ENTRY by id)."""
        sysid = self._target()
        return await self._run_log(LogLister(sysid, _AUTOPILOT, self.now()))

    async def log_fetch(self, log_id: int, size: int) -> LogFetcher:
        """Log ``log_id`` (``size`` bytes, as listed) downloaded."""
        sysid = self._target()
        return await self._run_log(LogFetcher(sysid, _AUTOPILOT, log_id, size, self.now()))

    async def _run_log(self, transfer: _LogT) -> _LogT:
        try:
            await asyncio.wait_for(self._log_lock.acquire(), TRANSFER_WAIT_S)
        except TimeoutError:
            raise BusyError("another log transfer is still running") from None
        try:
            self._log_transfer = transfer
            return await self._wait(transfer)
        finally:
            self._log_transfer = None
            self._log_lock.release()

    async def param_fetch(self) -> ParamOp:
        self._target()
        assert self.params is not None
        return await self._wait(self.params.fetch(self.now()))

    async def param_read(self, name: str) -> ParamOp:
        self._target()
        assert self.params is not None
        return await self._wait(self.params.read(name, self.now()))

    async def param_set(self, name: str, value: float) -> ParamOp:
        self._target()
        assert self.params is not None
        return await self._wait(self.params.set(name, value, self.now()))

    async def _wait(self, op: _T) -> _T:
        if op.done:
            return op
        future: asyncio.Future[Any] = asyncio.get_running_loop().create_future()
        self._waiters.append((op, future))
        self._wakeup.set()
        await future
        return op

    # -- the loop ---------------------------------------------------------------------

    def _machines(self) -> list[Any]:
        machines = (self.params, self.commands, self._transfer, self._log_transfer)
        found: list[Any] = [m for m in machines if m]
        return found

    async def _run(self) -> None:
        while True:
            now = self._clock()
            try:
                self._step(now)
            except Exception:  # a machine's fault must not end the station
                _log.exception("ground station step failed")
            wake = [self.link.heartbeat_due_s, now + _MAX_WAKE_S]
            if self.commands is not None:  # the vehicle heard: its streams' times
                for due in (self._streams_due_s, self._idle_due_s):
                    if due is not None:
                        wake.append(due)
            for machine in self._machines():
                deadline = machine.next_deadline()
                if deadline is not None:
                    wake.append(deadline)
            delay_s = min(wake) - self._clock()
            self._wakeup.clear()
            if delay_s > 0:
                # asyncio.timeout, not wait_for: 3.11's wait_for loses a cancel that comes
                # with the wake-up (and close() then waits for ever).
                with contextlib.suppress(TimeoutError):
                    async with asyncio.timeout(delay_s):
                        await self._wakeup.wait()
            else:
                await asyncio.sleep(0)

    def _step(self, now: float) -> None:
        self.link.heartbeat(now)
        sysid = self.view.sysid
        if sysid is not None and self.commands is None:
            self._found(sysid, now)
        if sysid is not None and self.commands is not None:
            if self._streams_due_s is not None and now >= self._streams_due_s:
                self._request_streams(sysid)
                self._streams_due_s = now + STREAM_PERIOD_S
            if self._idle_due_s is not None and now >= self._idle_due_s:
                self._stop_streams(sysid)
                self._idle_due_s = None
        for machine in self._machines():
            deadline = machine.next_deadline()
            if deadline is not None and now >= deadline:
                machine.on_timer(now)
            for outgoing in machine.messages_to_send(now):
                self._send(outgoing)
        if self._waiters:
            waiting = []
            for op, future in self._waiters:
                if op.done:
                    if not future.done():
                        future.set_result(op)
                else:
                    waiting.append((op, future))
            self._waiters = waiting

    def _found(self, sysid: int, now: float) -> None:
        ids = {"system_id": self.system_id, "component_id": self.component_id}
        self.params = ParamClient(sysid, _AUTOPILOT, **ids)
        self.commands = CommandClient(sysid, _AUTOPILOT, **ids)
        if self._watchers:
            self._streams_due_s = now
        else:
            self._idle_due_s = now

    def _stream_request(self, sysid: int, stream_id: int, rate_hz: int) -> None:
        request = RequestDataStream(
            target_system=sysid,
            target_component=_AUTOPILOT,
            req_stream_id=stream_id,
            req_message_rate=rate_hz,
            start_stop=1 if rate_hz else 0,
        )
        self._send(Outgoing(message=request))

    def _stop_streams(self, sysid: int) -> None:
        self._stream_request(sysid, _ALL_STREAMS, 0)

    def _command(self, sysid: int, command: int, param1: float, param2: float = 0.0) -> None:
        """A COMMAND_LONG nobody waits for (its ACK is not awaited; the request is
        repeated every ``STREAM_PERIOD_S``)."""
        message = CommandLong(
            target_system=sysid,
            target_component=_AUTOPILOT,
            command=command,
            confirmation=0,
            param1=param1,
            param2=param2,
            param3=0,
            param4=0,
            param5=0,
            param6=0,
            param7=0,
        )
        self._send(Outgoing(message=message))

    def _request_streams(self, sysid: int) -> None:
        self._stop_streams(sysid)
        for message_id, rate_hz in MESSAGE_RATES_HZ:
            self._command(sysid, _SET_MESSAGE_INTERVAL, message_id, 1e6 / rate_hz)
        self._command(sysid, _REQUEST_MESSAGE, _HOME_POSITION)

    # -- bytes ------------------------------------------------------------------------

    def _send(self, outgoing: Outgoing) -> None:
        self.link.send(outgoing)

    def _on_frames(self, channel: str, frames: list[Frame], now: float) -> None:
        machines = self._machines()
        for frame in frames:
            self.view.receive(frame, now)
            for machine in machines:
                machine.receive(frame, channel, now)
            for listener in self.listeners:
                listener(frame)
        if self._waiters or self.commands is None:
            self._wakeup.set()  # a request may be answered, or the vehicle found

    def _on_up(self, channel: str) -> None:
        if self.commands is not None:  # a new link starts at the vehicle's own rates
            now = self._clock()
            if self._watchers:
                self._streams_due_s = now
            else:
                self._idle_due_s = now
            self._wakeup.set()
