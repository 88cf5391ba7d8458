"""The shell around the vehicle node: bytes in and out per link, the board, the logs.

Theory of operation
-------------------
Both runners, the real-time one (asyncio, sockets) and the lockstep one (simulated
time, in-memory links), drive one :class:`Shell`, so they cannot behave differently.
The shell owns what is per link and what touches files, and nothing that touches a
socket or a clock:

- a :class:`~mavlink_bridge.codec.Codec` per link (the parse buffer and the outgoing
  sequence number belong to a link), and the :class:`~mavlink_bridge.router.Router`
  that forwards frames between links (a second ground station sees the first one's
  heartbeats, a companion component behind us can be reached);
- the control cycle: the board's samples go to the node, the node's setpoint to the
  board;
- every frame in and out to the ``.tlog``; parameters and plans to the state directory
  when the node says they changed (atomic writes, see ``mavlink_bridge.state_dir``).

The runner calls :meth:`Shell.data_in` with whatever bytes a link delivered,
:meth:`Shell.cycle` at the control rate, and :meth:`Shell.timer` at
:meth:`Shell.next_deadline`; each of them sends what the node has to say through the
``send`` callable the runner gave (which must never block). ``now`` is the vehicle's
monotonic time in seconds; ``unix_time_us`` turns it into the wall-clock stamp that
tlog records carry.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from autopilot.messages import ActuatorSetpoint, BatterySample, SensorSample
from mavlink_bridge.codec import Codec, Stats
from mavlink_bridge.router import Router
from mavlink_bridge.state_dir import StateDir, StateError
from mavlink_bridge.tlog import TlogWriter
from mavlink_bridge.vehicle_node import VehicleNode

RebuildNode = Callable[[float], VehicleNode]
"""Makes the node anew from the stored state: what a commanded reboot does."""


class Board(Protocol):
    """The io-board as the shell sees it: the simulated one, or a link to the real one."""

    def samples(self) -> list[SensorSample]: ...
    def battery_sample(self) -> BatterySample | None: ...
    def apply(self, setpoint: ActuatorSetpoint) -> None: ...
    def take_texts(self) -> list[tuple[int, str]]:
        """What the board says for the ground stations (severity, text) since last asked."""
        ...


@dataclass(slots=True)
class ShellStats:
    frames_in: int = 0
    frames_out: int = 0
    forwarded: int = 0
    send_failures: int = 0
    encode_errors: int = 0
    cycles: int = 0
    save_errors: int = 0


class Shell:
    def __init__(
        self,
        node: VehicleNode,
        board: Board,
        send: Callable[[str, bytes], bool] | None = None,
        *,
        state: StateDir | None = None,
        tlog: TlogWriter | None = None,
        unix_time_us: Callable[[float], int] = lambda now: round(now * 1e6),
        log: Callable[[str], None] = lambda text: None,
        rebuild: RebuildNode | None = None,
    ) -> None:
        self.node = node
        self.board = board
        self._send: Callable[[str, bytes], bool] = send or (lambda link, data: False)
        self._state = state
        self._tlog = tlog
        self._unix_time_us = unix_time_us
        self._log = log
        self._rebuild = rebuild
        self._system_id = node.system_id
        self._codecs: dict[str, Codec] = {}
        self.router = Router(node.system_id, node.component_id)
        self.stats = ShellStats()

    def attach(
        self, send: Callable[[str, bytes], bool], unix_time_us: Callable[[float], int]
    ) -> None:
        """Give the shell its way out and its wall clock (the runner does, once it exists)."""
        self._send = send
        self._unix_time_us = unix_time_us

    # -- links ------------------------------------------------------------------------

    @property
    def links(self) -> tuple[str, ...]:
        return tuple(self._codecs)

    def link_up(self, link: str, now: float) -> None:
        if link not in self._codecs:
            self._codecs[link] = Codec(self._system_id, self.node.component_id)
            if link.startswith("udpout:"):
                # A ground station there may not have spoken yet: broadcasts reach it anyway.
                self.router.set_always_forward(link)
            self.node.add_link(link, now)
            self.flush(now)

    def link_down(self, link: str) -> None:
        if self._codecs.pop(link, None) is not None:
            self.node.remove_link(link)
            self.router.forget(link)

    def codec_stats(self, link: str) -> Stats:
        return self._codecs[link].stats

    def data_in(self, link: str, data: bytes, now: float) -> None:
        """Bytes that arrived on ``link``: parse, log, forward, hand to the node, reply."""
        if link not in self._codecs:
            self.link_up(link, now)
        frames = self._codecs[link].parse(data)
        if not frames:
            return
        stamp = self._unix_time_us(now)
        for frame in frames:
            self.stats.frames_in += 1
            if self._tlog is not None and frame.raw:
                self._tlog.write(stamp, frame.raw)
            for_us, forward_to = self.router.route(frame, link)
            for other in forward_to:
                if self._send(other, frame.raw):
                    self.stats.forwarded += 1
                else:
                    self.stats.send_failures += 1
            if for_us:
                self.node.receive(frame, link, now)
        self.flush(now)
        # A plan or parameter acknowledged just now is on disk before anything else runs.
        self._persist()

    # -- time -------------------------------------------------------------------------

    def cycle(self, now: float) -> None:
        """One control cycle: board samples in, setpoint out, replies and telemetry sent."""
        board = self.board
        node = self.node
        output = node.control_step(now, board.samples(), board.battery_sample())
        board.apply(output.setpoint)
        for severity, text in board.take_texts():
            node.announce(severity, text)
        self.stats.cycles += 1
        self.flush(now)
        self._persist()
        if self.node.take_reboot():
            self._reboot(now)

    def _reboot(self, now: float) -> None:
        """Replace the node with one made from the stored state (its ACK has gone out)."""
        if self._rebuild is None:
            self._log("reboot requested, but this shell cannot rebuild the vehicle")
            return
        self._log("rebooting")
        node = self._rebuild(now)
        links = tuple(self._codecs)
        if node.system_id != self._system_id:
            # SYSID_THISMAV changed: new ids on every link, and a router that knows them.
            self._system_id = node.system_id
            self.router = Router(node.system_id, node.component_id)
            self._codecs = {link: Codec(node.system_id, node.component_id) for link in links}
        self.node = node
        for link in links:
            node.add_link(link, now)
            if link.startswith("udpout:"):
                self.router.set_always_forward(link)
        self.flush(now)

    def next_deadline(self) -> float | None:
        return self.node.next_deadline()

    def timer(self, now: float) -> None:
        self.node.on_timer(now)
        self.flush(now)

    def flush(self, now: float) -> None:
        """Encode and send everything the node has to say now."""
        outgoing = self.node.messages_to_send(now)
        if not outgoing:
            return
        stamp = self._unix_time_us(now)
        links = self._codecs
        for item in outgoing:
            targets = links if item.to is None else (item.to,)
            for link in targets:
                codec = links.get(link)
                if codec is None:
                    continue
                try:
                    data = codec.encode(item.message)
                except (ValueError, TypeError) as exc:
                    self.stats.encode_errors += 1
                    self._log(f"cannot encode {type(item.message).__name__}: {exc}")
                    continue
                self.stats.frames_out += 1
                if self._tlog is not None:
                    self._tlog.write(stamp, data)
                if not self._send(link, data):
                    self.stats.send_failures += 1

    def _persist(self) -> None:
        params, plans = self.node.take_persistence()
        if self._state is None or not (params or plans):
            return
        try:
            if params:
                self._state.save_params(self.node.params)
            for mission_type in plans:
                self._state.save_plan(mission_type, self.node.plan(mission_type))
        except (OSError, StateError) as exc:
            self.stats.save_errors += 1
            self._log(f"cannot save the vehicle's state: {exc}")
            self.node.announce_error(f"Storage failed: {exc}")

    def close(self) -> None:
        """Save what changed since the last cycle (it may have been acknowledged), then the log."""
        self._persist()
        if self._tlog is not None:
            self._tlog.close()
