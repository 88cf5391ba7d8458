"""The real-time runner: the shell on asyncio, real links, a fixed-rate control loop.

Theory of operation
-------------------
This module and ``mavlink_bridge.links`` are the only code of the vehicle that touches
the event loop, sockets and the clock. The runner opens the links, feeds whatever bytes
arrive straight into the :class:`~mavlink_bridge.shell.Shell` (so a command is answered
as soon as it arrives, not at the next cycle), runs the control cycle on a fixed grid
of ``1 / control_rate_hz`` seconds, and wakes between cycles when a service has a
deadline (parameter bursts, retries).

The vehicle's clock is the event loop's monotonic clock since start, multiplied by
``speedup``: at ``--speedup 10`` the simulated world, the vehicle and every protocol
timer run ten times faster than the wall clock, and the ground stations see it so (a
1 Hz heartbeat arrives ten times a second). The grid is absolute: a cycle that starts
late does not move the next one, and after falling behind by more than
``MAX_BEHIND_CYCLES`` the grid is re-based instead of running a burst of catch-up
cycles (counted as overruns). Every cycle records how late it started
(:class:`LoopStats`): the benchmark of the loop's rate and jitter reads it.

A board at the other end of a byte stream (``board``: a link URL, such as the real
board's serial port, or a child process's pipes, :class:`BoardPipe`) has a link of its
own, apart from the ground stations': its bytes go to the
:class:`~mavlink_bridge.board_link.BoardLink`, stamped with the vehicle's clock, and
never through the router.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from mavlink_bridge.board_link import BoardLink
from mavlink_bridge.links import LinkHub, LinkUrl
from mavlink_bridge.shell import Shell

MAX_BEHIND_CYCLES = 5
#: Bytes queued towards the board on a pipe beyond which commands are dropped (counted
#: by the board link as send failures): the board reads far faster than this fills.
MAX_PIPE_BUFFER_BYTES = 64 * 1024


@dataclass(frozen=True, slots=True)
class BoardPipe:
    """A board on a pair of pipes (a child process's stdout and stdin)."""

    read_fd: int
    write_fd: int


class _PipeReader(asyncio.Protocol):
    def __init__(self, on_data: Callable[[bytes], None]) -> None:
        self._on_data = on_data

    def data_received(self, data: bytes) -> None:
        self._on_data(data)


@dataclass(slots=True)
class LoopStats:
    """How the control loop kept time (wall-clock seconds)."""

    cycles: int = 0
    overruns: int = 0
    lateness_s: list[float] = field(default_factory=list)
    started_s: float = 0.0
    stopped_s: float = 0.0
    first_cycle_s: float = 0.0
    last_cycle_s: float = 0.0

    def rate_hz(self) -> float:
        """Cycles per second between the first cycle's start and the last one's."""
        span = self.last_cycle_s - self.first_cycle_s
        return (self.cycles - 1) / span if self.cycles > 1 and span > 0 else 0.0

    def percentile_ms(self, q: float) -> float:
        if not self.lateness_s:
            return 0.0
        ordered = sorted(self.lateness_s)
        index = min(len(ordered) - 1, max(0, round(q / 100.0 * (len(ordered) - 1))))
        return ordered[index] * 1000.0


class RealtimeRunner:
    def __init__(
        self,
        shell: Shell,
        urls: Sequence[LinkUrl],
        *,
        control_rate_hz: float,
        speedup: float = 1.0,
        advance: Callable[[float], None] | None = None,
        board: tuple[LinkUrl | BoardPipe, BoardLink] | None = None,
    ) -> None:
        if not control_rate_hz > 0:
            raise ValueError(f"control rate must be positive, not {control_rate_hz}")
        if not speedup > 0:
            raise ValueError(f"speedup must be positive, not {speedup}")
        self.shell = shell
        self.urls = tuple(urls)
        self.dt_s = 1.0 / control_rate_hz
        self.speedup = speedup
        self._advance = advance
        self.stats = LoopStats()
        self.link_names: list[str] = []
        self._t0 = 0.0
        self._wall0_us = 0
        self._loop: asyncio.AbstractEventLoop | None = None
        self.hub: LinkHub | None = None
        self._board = board
        self.board_hub: LinkHub | None = None
        self.board_link_name: str | None = None
        self._board_channel: str | None = None
        self._pipe_out: asyncio.WriteTransport | None = None
        self._pipe_in: asyncio.BaseTransport | None = None
        shell.attach(self.send, self.unix_time_us)
        if board is not None:
            board[1].attach(self._send_board)

    def send(self, link: str, data: bytes) -> bool:
        return self.hub.send(link, data) if self.hub is not None else False

    def now(self) -> float:
        """The vehicle's time: seconds since start, times the speed-up."""
        assert self._loop is not None
        return (self._loop.time() - self._t0) * self.speedup

    def unix_time_us(self, now: float) -> int:
        return self._wall0_us + round(now / self.speedup * 1e6)

    async def open(self) -> list[str]:
        """Open every link (``OSError`` with the URL if one cannot be opened)."""
        loop = asyncio.get_running_loop()
        self._loop = loop
        self._t0 = loop.time()
        self._wall0_us = round(time.time() * 1e6)
        hub = LinkHub(self._on_data, self._on_channel)
        self.hub = hub
        try:
            if self._board is not None:
                await self._open_board(self._board[0])
            for url in self.urls:
                try:
                    self.link_names.append(await hub.open(url))
                except OSError as exc:
                    raise OSError(f"cannot open {url}: {exc.strerror or exc}") from exc
        except OSError:
            await self._close_hubs()
            raise
        return self.link_names

    async def _open_board(self, where: LinkUrl | BoardPipe) -> None:
        """The board's link, apart from the ground stations' (its bytes go to the board
        link, never to the router)."""
        if isinstance(where, BoardPipe):
            loop = asyncio.get_running_loop()
            reader = os.fdopen(where.read_fd, "rb", buffering=0, closefd=False)
            writer = os.fdopen(where.write_fd, "wb", buffering=0, closefd=False)
            self._pipe_in, _ = await loop.connect_read_pipe(
                lambda: _PipeReader(lambda data: self._on_board_data("pipe", data)), reader
            )
            self._pipe_out, _ = await loop.connect_write_pipe(asyncio.BaseProtocol, writer)
            self.board_link_name = self._board_channel = "pipe"
            return
        self.board_hub = LinkHub(self._on_board_data, self._on_board_channel)
        try:
            self.board_link_name = await self.board_hub.open(where)
        except OSError as exc:
            raise OSError(f"cannot open the board link {where}: {exc.strerror or exc}") from exc

    async def _close_hubs(self) -> None:
        if self.hub is not None:
            await self.hub.close()
        if self.board_hub is not None:
            await self.board_hub.close()
        for transport in (self._pipe_in, self._pipe_out):
            if transport is not None:
                transport.close()

    def _send_board(self, data: bytes) -> bool:
        pipe = self._pipe_out
        if pipe is not None:
            if pipe.is_closing() or pipe.get_write_buffer_size() > MAX_PIPE_BUFFER_BYTES:
                return False
            pipe.write(data)
            return True
        hub, channel = self.board_hub, self._board_channel
        if hub is None or channel is None:
            return False
        return hub.send(channel, data)

    def _on_board_data(self, channel: str, data: bytes) -> None:
        assert self._board is not None
        self._board_channel = channel
        self._board[1].receive(data, self.now())

    def _on_board_channel(self, channel: str, up: bool) -> None:
        if up:
            self._board_channel = channel
        elif channel == self._board_channel:
            self._board_channel = None

    def _on_data(self, channel: str, data: bytes) -> None:
        self.shell.data_in(channel, data, self.now())

    def _on_channel(self, channel: str, up: bool) -> None:
        if up:
            self.shell.link_up(channel, self.now())
        else:
            self.shell.link_down(channel)

    async def run(self, stop: asyncio.Event | None = None, duration_s: float | None = None) -> None:
        """Run until ``stop`` is set or ``duration_s`` of vehicle time have passed."""
        if self.hub is None:
            await self.open()
        assert self._loop is not None and self.hub is not None
        loop = self._loop
        stop = stop or asyncio.Event()
        shell = self.shell
        hub = self.hub
        for channel in hub.channels:
            shell.link_up(channel, self.now())
        if self.board_hub is not None and self._board_channel is None:
            # A serial port or a udpout link is up from the start; udpin waits for the board.
            self._board_channel = next(iter(self.board_hub.channels), None)
        dt_wall = self.dt_s / self.speedup
        grid0 = loop.time()
        # The vehicle's clock starts with the first cycle, as the simulated board's does.
        self._t0 = grid0
        k = 0
        stats = self.stats
        stats.started_s = grid0
        try:
            while not stop.is_set():
                target = grid0 + k * dt_wall
                now_sim = k * self.dt_s
                if duration_s is not None and now_sim > duration_s:
                    break
                await self._wait_until(target, stop)
                if stop.is_set():
                    break
                late = loop.time() - target
                if late > MAX_BEHIND_CYCLES * dt_wall:
                    # Far behind: skip the missed cycles' wall time (the vehicle's clock
                    # keeps counting cycles, so it runs slow for a moment, never jumps).
                    stats.overruns += 1
                    grid0 = loop.time() - k * dt_wall
                    self._t0 = grid0
                    late = 0.0
                stats.lateness_s.append(late)
                started = loop.time()
                if stats.cycles == 0:
                    stats.first_cycle_s = started
                stats.last_cycle_s = started
                shell.cycle(now_sim)
                if self._advance is not None:
                    self._advance(self.dt_s)
                stats.cycles += 1
                k += 1
        finally:
            stats.stopped_s = loop.time()
            await self._close_hubs()
            shell.close()

    async def _wait_until(self, target: float, stop: asyncio.Event) -> None:
        """Sleep until ``target`` (wall), serving the shell's deadlines on the way."""
        assert self._loop is not None
        loop = self._loop
        stuck = False
        while True:
            wake = target
            deadline = None if stuck else self.shell.next_deadline()
            if deadline is not None:
                wake = min(wake, self._t0 + deadline / self.speedup)
            delay = wake - loop.time()
            if delay > 0:
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(stop.wait(), delay)
                if stop.is_set():
                    return
            if wake >= target:
                return
            now = self.now()
            self.shell.timer(now)
            after = self.shell.next_deadline()
            # A deadline that does not move would spin: wait for the cycle, which serves it.
            stuck = after is not None and after <= now
