"""The real-time runner: the shell on asyncio, real links, a fixed-rate control loop.

With ``mavlink_bridge.links.links``, the only code of the vehicle that touches the
event loop, sockets and the clock. :class:`RealtimeRunner` opens the links, feeds the
bytes that arrive straight into the :class:`~mavlink_bridge.node.shell.Shell`, runs the
control cycle on an absolute grid of ``1 / control_rate_hz`` seconds (the vehicle's
clock scaled by ``speedup``) and wakes between cycles for the shell's deadlines;
:class:`LoopStats` records how late each cycle started. A board on a byte stream
(a link URL or :class:`BoardPipe`) has a link of its own, outside the router.

See docs/architecture.md, the real-time runner.
"""

from __future__ import annotations

import asyncio
import contextvars
import math
import os
import random
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from mavlink_bridge.board.board_link import BoardLink
from mavlink_bridge.links.links import DEFAULT_MAX_CLIENTS, LinkHub, LinkUrl
from mavlink_bridge.node.shell import Shell

MAX_BEHIND_S = 0.2
"""Wall time behind the grid beyond which it is re-based instead of caught up."""
YIELD_EVERY_S = 0.002
"""The longest run of catch-up cycles (wall time) without a turn for the event loop."""
LOCKSTEP_WAKE_S = 0.08
"""How long (in wall time and in the vehicle's) a runner that steps its own simulated
world (``advance``) may let its cycles fall due before it wakes to run them together:
four 50 Hz cycles a wake at 1x and faster."""
IO_BUDGET_FRACTION = 0.5
"""The share of a cycle's wall period the links' ``on_data`` may take per cycle."""
RATE_WINDOW_S = 1.0
"""The wall-time window of :attr:`LoopStats.min_window_rate_hz`."""
SPEEDUP_CHECK_S = 2.0
"""How long a stretch of wall time the achieved speed-up is measured over."""
SPEEDUP_SHORTFALL = 0.97
"""Achieved over asked below which (with overruns) the speed-up counts as not held."""
MAX_LATENESS_SAMPLES = 100_000
"""Lateness samples :class:`LoopStats` keeps (a uniform sample of every cycle's)."""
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
    """How the control loop kept time (wall-clock seconds).

    A cycle that waited for its batch's wake (see ``LOCKSTEP_WAKE_S``) is noted as
    starting when it would have had it been woken for on its own (its start less the
    wait the batch planned for it), so neither its lateness nor the loop's rates count
    the batching, only what kept the loop from it; and the lateness of a wake's later
    cycles is not sampled (they waited for the ones before them).
    """

    cycles: int = 0
    overruns: int = 0
    lateness_s: list[float] = field(default_factory=list)
    """How late cycles started: every cycle's up to ``MAX_LATENESS_SAMPLES``, then a
    uniform sample of all of them (reservoir sampling), so that a long run at a high
    speed-up keeps its percentiles without growing without bound."""
    min_lateness_s: float = float("inf")
    max_lateness_s: float = 0.0
    started_s: float = 0.0
    stopped_s: float = 0.0
    first_cycle_s: float = 0.0
    last_cycle_s: float = 0.0
    min_window_rate_hz: float | None = None
    """The lowest rate over a window of at least ``RATE_WINDOW_S`` (None: no full window)."""
    _window_start_s: float = 0.0
    _window_cycles: int = 0
    _lateness_seen: int = 0
    _sampler: random.Random = field(default_factory=lambda: random.Random(0))

    def note_lateness(self, late_s: float) -> None:
        """Record how late a cycle started (exact minimum and maximum, sampled rest)."""
        if late_s < self.min_lateness_s:
            self.min_lateness_s = late_s
        if late_s > self.max_lateness_s:
            self.max_lateness_s = late_s
        self._lateness_seen += 1
        if len(self.lateness_s) < MAX_LATENESS_SAMPLES:
            self.lateness_s.append(late_s)
            return
        slot = self._sampler.randrange(self._lateness_seen)
        if slot < MAX_LATENESS_SAMPLES:
            self.lateness_s[slot] = late_s

    def note_cycle(self, started_s: float, late_s: float | None = None) -> None:
        """Count a cycle that started at ``started_s`` (wall), ``late_s`` after its grid
        time (noted as :meth:`note_lateness` does: one call per cycle, not two)."""
        if late_s is not None:
            self.note_lateness(late_s)
        if self.cycles == 0:
            self.first_cycle_s = started_s
            self._window_start_s = started_s
        self.last_cycle_s = started_s
        span = started_s - self._window_start_s
        if span >= RATE_WINDOW_S:
            # Cycles since the window's first, over the time between their starts: the
            # phase of the window against the grid does not bias it.
            rate = self._window_cycles / span
            if self.min_window_rate_hz is None or rate < self.min_window_rate_hz:
                self.min_window_rate_hz = rate
            self._window_start_s = started_s
            self._window_cycles = 0
        self._window_cycles += 1
        self.cycles += 1

    def rate_hz(self) -> float:
        """Cycles per second between the first cycle's start and the last one's."""
        span = self.last_cycle_s - self.first_cycle_s
        return (self.cycles - 1) / span if self.cycles > 1 and span > 0 else 0.0

    def percentile_ms(self, q: float) -> float:
        if not self.lateness_s:
            return 0.0
        if q >= 100.0:
            return self.max_lateness_s * 1000.0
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
        max_clients: int = DEFAULT_MAX_CLIENTS,
        log: Callable[[str], None] | None = None,
    ) -> None:
        if not control_rate_hz > 0:
            raise ValueError(f"control rate must be positive, not {control_rate_hz}")
        if not speedup > 0:
            raise ValueError(f"speedup must be positive, not {speedup}")
        if not 1 <= max_clients <= 65535:
            raise ValueError(f"max_clients must be 1..65535, not {max_clients}")
        self.shell = shell
        self.urls = tuple(urls)
        self.dt_s = 1.0 / control_rate_hz
        self.speedup = speedup
        self.max_clients = max_clients
        self._advance = advance
        self._log = log or _stderr
        self._next_now = float("inf")
        # The schedule (see run): the cycle due next, its grid, the one timer handle.
        self._k = 0
        self._grid0 = 0.0
        self._dt_wall = self.dt_s / speedup
        #: Cycles run per wake when nothing else is due: the simulated world waits for
        #: its cycles, so they need not each wake the process (a wake is most of the
        #: cost of a cycle at 1x). A real board's cycles are each woken for on time.
        longest = max(self.dt_s, self._dt_wall)
        self._batch = max(1, int(LOCKSTEP_WAKE_S / longest + 1e-9)) if advance is not None else 1
        #: The wall time the timer was last armed for: cycles run from then are late
        #: by what passed since, not by the batch's design.
        self._wake_s = 0.0
        #: Whether the timer is armed for a batch past the next cycle (see _on_data).
        self._batched = False
        self._handle: asyncio.Handle | None = None
        self._context = contextvars.copy_context()
        self._for_deadline = False
        self._stop = asyncio.Event()
        self._duration_s: float | None = None
        self._finished: asyncio.Future[None] | None = None
        self._check_wall, self._check_k, self._check_overruns = 0.0, 0, 0
        #: The shell's next deadline as last asked, while nothing can have moved it.
        self._deadline: float | None = None
        self._deadline_known = False
        #: The speed-up achieved when it could not be held (None: it was held).
        self.achieved_speedup: float | None = None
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
        shell.attach(self.send, self.unix_time_us, room=self.room)
        if board is not None:
            board[1].attach(self._send_board)

    def send(self, link: str, data: bytes) -> bool:
        return self.hub.send(link, data) if self.hub is not None else False

    def room(self, link: str) -> int:
        return self.hub.room(link) if self.hub is not None else 0

    def now(self) -> float:
        """The vehicle's time: seconds since start, times the speed-up.

        Never past the next cycle's time: while the loop catches up, what arrives is
        stamped no later than the cycle that will handle it, so the vehicle's time never
        runs backwards.
        """
        assert self._loop is not None
        return min((self._loop.time() - self._t0) * self.speedup, self._next_now)

    @property
    def connections_refused(self) -> int:
        """Connections the ground stations' links refused (their client bound)."""
        return self.hub.refused if self.hub is not None else 0

    def unix_time_us(self, now: float) -> int:
        return self._wall0_us + round(now / self.speedup * 1e6)

    async def open(self) -> list[str]:
        """Open every link (``OSError`` with the URL if one cannot be opened)."""
        loop = asyncio.get_running_loop()
        self._loop = loop
        self._t0 = loop.time()
        self._wall0_us = round(time.time() * 1e6)
        hub = LinkHub(
            self._on_data,
            self._on_channel,
            max_clients=self.max_clients,
            io_budget_s=IO_BUDGET_FRACTION * self.dt_s / self.speedup,
        )
        self.hub = hub
        self.shell.set_trusted_links(hub.is_trusted)
        try:
            if self._board is not None:
                await self._open_board(self._board[0])
            for url in self.urls:
                # The hub's OSError already says "cannot open URL: reason".
                self.link_names.append(await hub.open(url))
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
            raise OSError(f"the board link: {exc}") from exc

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
        self._deadline_known = False
        self._board[1].receive(data, self.now())

    def _on_board_channel(self, channel: str, up: bool) -> None:
        if up:
            self._board_channel = channel
        elif channel == self._board_channel:
            self._board_channel = None

    def _on_data(self, channel: str, data: bytes) -> None:
        if self._batched:
            self._run_due_batch()
        self._deadline_known = False
        self.shell.data_in(channel, data, self.now())
        if self._batched:
            self._rearm_if_sooner()

    def _run_due_batch(self) -> None:
        """Bytes arrived while cycles already due wait for their batch: the cycles run
        first, so that the bytes meet the world and the clock they would have met had
        each cycle been woken for (the process is awake for them anyway)."""
        loop, handle = self._loop, self._handle
        assert loop is not None
        now = loop.time()
        if handle is not None and now >= self._grid0 + self._k * self._dt_wall:
            handle.cancel()
            self._wake_s = now
            self._tick()
            if self.hub is not None:
                self.hub.begin_cycle()  # the cycles' time is not the links' I/O

    def _rearm_if_sooner(self) -> None:
        """Bytes may have brought a deadline (a parameter burst, a retry) before the
        batch of cycles the loop sleeps for: it wakes for that, not for the batch."""
        deadline = self._shell_deadline()
        handle = self._handle
        if deadline is None or handle is None or self._t0 + deadline / self.speedup >= self._wake_s:
            return
        handle.cancel()
        self._arm(stuck=False)

    def _on_channel(self, channel: str, up: bool) -> None:
        self._deadline_known = False
        if up:
            # At the next cycle's time (see run), the first one's while the links open
            # before it: its streams fall due at cycles.
            when = self._next_now
            self.shell.link_up(channel, 0.0 if when == float("inf") else when)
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
        # Links start on the cycle grid (here the first cycle's time), so their streams
        # fall due at cycles: one due between two cycles would only send the last
        # cycle's state a moment earlier, at the price of a wake of its own (at 1x,
        # on the default streams, a dozen a second, half the process's CPU).
        self._next_now = 0.0
        for channel in hub.channels:
            shell.link_up(channel, 0.0)
        self._deadline_known = False
        if self.board_hub is not None and self._board_channel is None:
            # A serial port or a udpout link is up from the start; udpin waits for the board.
            self._board_channel = next(iter(self.board_hub.channels), None)
        self._stop = stop
        self._duration_s = duration_s
        self._dt_wall = self.dt_s / self.speedup
        self._k = 0
        self._start_grid(loop.time())
        finished: asyncio.Future[None] = loop.create_future()
        self._finished = finished
        watcher = loop.create_task(self._watch(stop))
        self._for_deadline = False
        # One context for every re-arm: asyncio would copy the current one each time.
        self._context = contextvars.copy_context()
        self._handle = loop.call_soon(self._first_tick, context=self._context)
        try:
            await finished
        finally:
            watcher.cancel()
            if self._handle is not None:
                self._handle.cancel()
                self._handle = None
            self._next_now = float("inf")
            self.stats.stopped_s = loop.time()
            await self._close_hubs()
            shell.close()

    def _start_grid(self, grid0: float) -> None:
        # The vehicle's clock starts with the first cycle, as the simulated board's does;
        # its wall-clock stamp moves with it (SYSTEM_TIME, the logs).
        self._wall0_us += round((grid0 - self._t0) * 1e6)
        self._grid0 = self._t0 = grid0
        self.stats.started_s = grid0
        self._check_wall, self._check_k, self._check_overruns = grid0, 0, 0

    def _first_tick(self) -> None:
        """The first cycle starts the grid, at the event loop's first turn of the run."""
        assert self._loop is not None
        self._start_grid(self._loop.time())
        self._tick()

    def _tick(self) -> None:
        """The one timer callback of the loop: a cycle is due, or a shell deadline before it.

        It runs every cycle that is due, back to back (for at most ``YIELD_EVERY_S`` of
        wall time, then it lets the event loop turn), and re-arms itself once: at the next
        cycle (or the last of a batch of them, see :meth:`_batch_wake`), or at the shell's
        deadline if that comes first. One callback per wake, no task or future: the event
        loop wakes once per cycle (or batch) and no more.
        """
        self._handle = None
        self._batched = False
        finished = self._finished
        if finished is None or finished.done():
            return
        try:
            if self._stop.is_set():
                finished.set_result(None)
            elif self._for_deadline:
                self._for_deadline = False
                self._serve_deadline()
            else:
                self._run_due_cycles()
        except Exception as exc:  # run() raises it, as it would a cycle's own
            if not finished.done():
                finished.set_exception(exc)

    def _run_due_cycles(self) -> None:
        loop = self._loop
        assert loop is not None and self.hub is not None
        shell, hub, stats, advance = self.shell, self.hub, self.stats, self._advance
        dt_s, dt_wall, duration_s = self.dt_s, self._dt_wall, self._duration_s
        wall = yielded = woke = loop.time()
        k = self._k
        while True:
            now_sim = k * dt_s
            if duration_s is not None and now_sim > duration_s:
                self._end()
                return
            self._next_now = now_sim
            target = self._grid0 + k * dt_wall
            # A batch's cycles wait for its wake by design: neither their lateness nor
            # the loop's rate counts that (the rate as if each had been woken for), and
            # one after the wake's first waited for those before it, not for the loop.
            planned = max(0.0, self._wake_s - target)
            late = wall - target - planned
            if late > MAX_BEHIND_S:
                # Truly behind: skip the missed wall time (the vehicle's clock keeps
                # counting cycles, so it runs slow for a moment, never jumps).
                stats.overruns += 1
                self._grid0 = self._t0 = wall - k * dt_wall
                late = planned = 0.0
            if wall == woke or target > self._wake_s:
                stats.note_cycle(wall - planned, late)
            else:
                stats.note_cycle(wall - planned)
            # A shell deadline that fell due while catching up (the one known since the
            # last cycle's re-arm: no call to ask it again).
            deadline = self._deadline if self._deadline_known else self._shell_deadline()
            if deadline is not None and deadline < now_sim:
                self._serve_due_deadline(now_sim)
            hub.begin_cycle()
            shell.cycle(now_sim)
            self._deadline_known = False
            if advance is not None:
                advance(dt_s)
            k += 1
            self._k = k
            if wall - self._check_wall >= SPEEDUP_CHECK_S:
                overran = stats.overruns > self._check_overruns
                self._check_speedup(wall - self._check_wall, k - self._check_k, overran)
                self._check_wall, self._check_k, self._check_overruns = wall, k, stats.overruns
            wall = loop.time()
            due = self._grid0 + k * dt_wall
            if wall < due:
                break
            if wall - yielded >= YIELD_EVERY_S and due > self._wake_s:
                # Catching up: give the links and the signal handlers their turn. Not
                # within a batch the loop woke for: bytes that came meanwhile would be
                # stamped with the clock of a cycle still to run, behind their time.
                self._next_now = k * dt_s
                self._handle = loop.call_soon(self._tick, context=self._context)
                return
        now_sim = k * dt_s
        if duration_s is not None and now_sim > duration_s:
            self._end()
            return
        self._next_now = now_sim
        self._arm(stuck=False)

    def _arm(self, *, stuck: bool) -> None:
        """Sleep until the next cycle, or the shell's deadline if it comes first.

        A deadline already past is served at once. One that does not move after its
        timer (``stuck``) would spin: the loop waits for the cycle, which serves it.
        """
        loop = self._loop
        assert loop is not None
        target = self._grid0 + self._k * self._dt_wall
        while True:
            deadline = None if stuck else self._shell_deadline()
            if deadline is None or self._t0 + deadline / self.speedup >= target:
                wake = self._batch_wake(target, deadline)
                self._wake_s = wake
                self._batched = wake > target
                self._handle = loop.call_at(wake, self._tick, context=self._context)
                return
            wake = self._t0 + deadline / self.speedup
            if wake > loop.time():
                self._batched = False
                self._for_deadline = True
                self._handle = loop.call_at(wake, self._tick, context=self._context)
                return
            stuck = self._timer()

    def _batch_wake(self, target: float, deadline: float | None) -> float:
        """When to wake for the cycles from the one due at ``target``: up to ``_batch``
        of them together. A shell deadline at a cycle's own time is that cycle's; one
        between two cycles ends the batch at the cycle before it, so that it is still
        woken for on time (a pacer's next batch, a 4 Hz stream)."""
        last = self._batch - 1
        if last and deadline is not None:
            ahead = (self._t0 + deadline / self.speedup - target) / self._dt_wall
            if abs(ahead - round(ahead)) > 1e-6:
                last = min(last, math.floor(ahead))
        return target + last * self._dt_wall

    def _serve_deadline(self) -> None:
        """Woken for a shell deadline before the next cycle: serve it, sleep again."""
        self._arm(stuck=self._timer())

    def _timer(self) -> bool:
        """Serve the shell's timer now; whether its deadline is still not in the future."""
        now = self.now()
        self.shell.timer(now)
        after = self._shell_deadline(fresh=True)
        return after is not None and after <= now

    def _shell_deadline(self, *, fresh: bool = False) -> float | None:
        """The shell's next deadline, asked again only if something may have moved it
        (a cycle, a timer, a link's bytes or channel): once per cycle at 1x, not twice."""
        if fresh or not self._deadline_known:
            self._deadline = self.shell.next_deadline()
            self._deadline_known = True
        return self._deadline

    def _check_speedup(self, wall_s: float, cycles: int, overran: bool) -> None:
        """Say once that the speed-up asked is not held, with the one achieved."""
        if self.achieved_speedup is not None or not overran:
            return
        achieved = cycles * self.dt_s / wall_s
        if achieved < SPEEDUP_SHORTFALL * self.speedup:
            self.achieved_speedup = achieved
            self._log(
                f"cannot hold {self.speedup:g}x real time: running at {achieved:.0f}x "
                "(the CPU cannot keep up)"
            )

    def _serve_due_deadline(self, now: float) -> None:
        """Serve a shell deadline that fell due (before ``now``) while the loop was
        catching up.

        One due at the cycle's own time is the cycle's (its flush sends what is due, as
        the lockstep runner does): served here first, telemetry due then would go out
        with the previous cycle's state, in a flush of its own.
        """
        self.shell.timer(now)
        self._deadline_known = False

    async def _watch(self, stop: asyncio.Event) -> None:
        """End :meth:`run` as soon as ``stop`` is set (the cycle callback may be asleep)."""
        await stop.wait()
        self._end()

    def _end(self) -> None:
        """The run is over: :meth:`run` returns at the event loop's next turn."""
        finished = self._finished
        if finished is not None and not finished.done():
            finished.set_result(None)


def _stderr(text: str) -> None:
    print(text, file=sys.stderr, flush=True)
