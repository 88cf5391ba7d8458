"""The small asyncio shell of the ground-station commands (``rover mission``, ``rover monitor``).

:class:`GcsLink` is the link side every ground station of the project shares (these
commands' and :mod:`webstation.gcs`'s): one link URL, one codec per channel, signing
when given a key, a GCS HEARTBEAT at 1 Hz. :class:`ClientShell` is a :class:`GcsLink`
and a loop that drives one sans-IO machine at a time; it is the only part of those
commands that touches sockets or the clock.

See docs/architecture.md, "The ground stations' shell".
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import Callable
from dataclasses import dataclass
from types import TracebackType
from typing import Protocol

from mavlink_bridge.clients.monitor import is_vehicle_heartbeat
from mavlink_bridge.links.links import LinkHub, LinkUrl
from mavlink_bridge.services.service import Outgoing
from mavlink_bridge.wire.codec import Codec, Frame
from mavlink_bridge.wire.messages import Heartbeat, Message
from mavlink_bridge.wire.signing import Signing, Verdict
from rover.options import GCS_SYSTEM

__all__ = [
    "GCS_COMPONENT",
    "GCS_HEARTBEAT",
    "GCS_SYSTEM",
    "HEARTBEAT_PERIOD_S",
    "ClientShell",
    "GcsLink",
    "Machine",
    "VehicleId",
    "VehicleWaiter",
]

GCS_COMPONENT = 190  # MAV_COMP_ID_MISSIONPLANNER, as QGroundControl
HEARTBEAT_PERIOD_S = 1.0
GCS_HEARTBEAT = Heartbeat(
    type=6,  # MAV_TYPE_GCS
    autopilot=8,  # MAV_AUTOPILOT_INVALID: not a vehicle
    base_mode=0,
    custom_mode=0,
    system_status=4,  # MAV_STATE_ACTIVE
    mavlink_version=3,
)
_AUTOPILOT_COMPONENT = 1


class Machine(Protocol):
    """What the shell drives: the Service shape."""

    def receive(self, frame: Frame, link: str, now: float) -> None: ...
    def messages_to_send(self, now: float) -> list[Outgoing]: ...
    def next_deadline(self) -> float | None: ...
    def on_timer(self, now: float) -> None: ...


@dataclass(frozen=True, slots=True, kw_only=True)
class VehicleId:
    """A vehicle's autopilot as its heartbeat announced it, and the channel it came on."""

    system: int
    component: int
    heartbeat: Heartbeat
    channel: str


class VehicleWaiter:
    """Done at the first vehicle HEARTBEAT from component 1 (of ``sysid`` if given)."""

    def __init__(self, sysid: int | None = None) -> None:
        self._sysid = sysid
        self.found: VehicleId | None = None

    def receive(self, frame: Frame, link: str, now: float) -> None:
        message = frame.message
        if (
            self.found is None
            and isinstance(message, Heartbeat)
            and frame.src_component == _AUTOPILOT_COMPONENT
            and frame.src_system != 0
            and (self._sysid is None or frame.src_system == self._sysid)
            and is_vehicle_heartbeat(message)
        ):
            self.found = VehicleId(
                system=frame.src_system,
                component=frame.src_component,
                heartbeat=message,
                channel=link,
            )

    def messages_to_send(self, now: float) -> list[Outgoing]:
        return []

    def next_deadline(self) -> float | None:
        return None

    def on_timer(self, now: float) -> None:
        return None


class GcsLink:
    """One link URL as a ground station (see the module doc): ``await open()``, then
    :meth:`send` and :meth:`heartbeat`; ``on_frames(channel, frames, now)`` gets the
    frames of every chunk that arrives (with signing, only those signed well), and
    ``on_up(channel)`` hears of a new channel after its heartbeat went out."""

    def __init__(
        self,
        url: LinkUrl,
        on_frames: Callable[[str, list[Frame], float], None],
        *,
        source_system: int = GCS_SYSTEM,
        source_component: int = GCS_COMPONENT,
        signing: Signing | None = None,
        clock: Callable[[], float] = time.monotonic,
        on_up: Callable[[str], None] | None = None,
    ) -> None:
        if not 1 <= source_system <= 255 or not 0 <= source_component <= 255:
            raise ValueError(f"bad source ids {source_system}/{source_component}")
        self.url = url
        self.source_system = source_system
        self.source_component = source_component
        self._on_frames = on_frames
        self._on_up = on_up
        self._signing = signing
        self._clock = clock
        self._hub: LinkHub | None = None
        self._codecs: dict[str, Codec] = {}
        self._link_ids = 0
        self.heartbeat_due_s = clock()
        self.frames_in = 0
        self.frames_out = 0
        self.send_failures = 0
        self.refused_unsigned = 0

    async def open(self) -> None:
        """Open the link; OSError (naming the URL) if it cannot be opened."""
        hub = LinkHub(self._on_data, self._on_channel)
        try:
            await hub.open(self.url)
        except BaseException:
            await hub.close()
            raise
        self._hub = hub
        self.heartbeat_due_s = self._clock()

    async def close(self) -> None:
        hub, self._hub = self._hub, None
        if hub is not None:
            await hub.close()

    @property
    def is_open(self) -> bool:
        return self._hub is not None

    def heartbeat(self, now: float) -> None:
        """The GCS HEARTBEAT on every channel if it is due (then due a period later)."""
        if now >= self.heartbeat_due_s:
            self.send(Outgoing(message=GCS_HEARTBEAT))
            following = self.heartbeat_due_s + HEARTBEAT_PERIOD_S
            self.heartbeat_due_s = following if following > now else now + HEARTBEAT_PERIOD_S

    def send(self, outgoing: Outgoing) -> None:
        """On the channel it names, or on every channel; never blocks."""
        hub = self._hub
        if hub is None:
            return
        channels = hub.channels if outgoing.to is None else (outgoing.to,)
        for channel in channels:
            if not self._encode_and_send(hub, channel, outgoing.message):
                self.send_failures += 1

    def _encode_and_send(self, hub: LinkHub, channel: str, message: Message) -> bool:
        if self._signing is not None:
            self._signing.observe_clock(time.time_ns() // 1000)
        try:
            data = self._codec(channel).encode(message)
        except ValueError:
            return False
        self.frames_out += 1
        return hub.send(channel, data)

    def _codec(self, channel: str) -> Codec:
        codec = self._codecs.get(channel)
        if codec is None:
            signer = None
            if self._signing is not None:
                signer = self._signing.signer(self._link_ids % 256)
                self._link_ids += 1
            codec = Codec(self.source_system, self.source_component, signer)
            self._codecs[channel] = codec
        return codec

    def _on_data(self, channel: str, data: bytes) -> None:
        frames = self._codec(channel).parse(data)
        signing = self._signing
        if signing is not None:
            accepted = [f for f in frames if signing.verify(f.raw) is Verdict.ACCEPTED]
            self.refused_unsigned += len(frames) - len(accepted)
            frames = accepted
        self.frames_in += len(frames)
        self._on_frames(channel, frames, self._clock())

    def _on_channel(self, channel: str, up: bool) -> None:
        if not up:
            self._codecs.pop(channel, None)
            return
        if self._hub is not None:
            # A new peer (udpin, tcp reconnect) hears who we are at once.
            self._encode_and_send(self._hub, channel, GCS_HEARTBEAT)
        if self._on_up is not None:
            self._on_up(channel)


class ClientShell:
    """One ground-station connection: ``async with ClientShell(url) as shell: ...``.

    ``clock`` is for tests of the shell itself; the commands use the default.
    """

    def __init__(
        self,
        url: LinkUrl,
        *,
        source_system: int = GCS_SYSTEM,
        source_component: int = GCS_COMPONENT,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        #: The link, and its counters (frames in and out, failed sends).
        self.link = GcsLink(
            url,
            self._on_frames,
            source_system=source_system,
            source_component=source_component,
            clock=clock,
        )
        self._clock = clock
        self._machine: Machine | None = None
        self._wakeup = asyncio.Event()

    async def __aenter__(self) -> ClientShell:
        """Open the link; OSError (naming the URL) if it cannot be opened."""
        await self.link.open()
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        await self.link.close()

    @property
    def source_system(self) -> int:
        """Ours (the link's): what the machines put in their frames as the sender."""
        return self.link.source_system

    @property
    def source_component(self) -> int:
        return self.link.source_component

    def now(self) -> float:
        return self._clock()

    async def wait_for_vehicle(self, sysid: int | None, timeout_s: float) -> VehicleId | None:
        """The first vehicle heard (``sysid``'s, if given) within ``timeout_s``, else None."""
        waiter = VehicleWaiter(sysid)
        await self.run(waiter, until=lambda: waiter.found is not None, timeout_s=timeout_s)
        return waiter.found

    async def run(
        self, machine: Machine, *, until: Callable[[], bool], timeout_s: float | None = None
    ) -> bool:
        """Drive ``machine`` until ``until()`` (True) or ``timeout_s`` have passed (False)."""
        if not self.link.is_open:
            raise RuntimeError("the shell is not open (use it with async with)")
        self._machine = machine
        end_s = None if timeout_s is None else self._clock() + timeout_s
        try:
            while True:
                now = self._clock()
                self._step(machine, now)
                if until():
                    return True
                if end_s is not None and now >= end_s:
                    return False
                wake = [self.link.heartbeat_due_s, machine.next_deadline(), end_s]
                delay_s = min(w for w in wake if w is not None) - self._clock()
                self._wakeup.clear()
                if delay_s > 0:
                    # asyncio.timeout, not wait_for: 3.11's wait_for loses a cancel that comes
                    # with the wake-up (and close() then waits for ever).
                    with contextlib.suppress(TimeoutError):
                        async with asyncio.timeout(delay_s):
                            await self._wakeup.wait()
                else:
                    await asyncio.sleep(0)  # let the links deliver what is waiting
        finally:
            self._machine = None

    # -- inside -----------------------------------------------------------------------

    def _step(self, machine: Machine, now: float) -> None:
        self.link.heartbeat(now)
        deadline = machine.next_deadline()
        if deadline is not None and now >= deadline:
            machine.on_timer(now)
        for outgoing in machine.messages_to_send(now):
            self.link.send(outgoing)

    def _on_frames(self, channel: str, frames: list[Frame], now: float) -> None:
        machine = self._machine
        if machine is not None:
            for frame in frames:
                machine.receive(frame, channel, now)
        self._wakeup.set()
