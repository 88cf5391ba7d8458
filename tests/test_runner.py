"""The real-time runner: a fixed grid of control cycles on asyncio, deadlines between them.

These run on the event loop's clock for a fraction of a second (sped up), with a real
UDP link; they check the loop's bookkeeping, not the machine's speed. Whether a deadline
was woken for on time is a matter of that clock, so the one test of it reads the event
loop's ``time()`` (the vehicle's own time stops at the next cycle's while it waits).
"""

from __future__ import annotations

import asyncio
import dataclasses
import re
import socket

import pytest

from mavlink_bridge.links.links import parse_url
from mavlink_bridge.node import runner as runner_module
from mavlink_bridge.node.runner import LoopStats, RealtimeRunner
from mavlink_bridge.node.shell import Shell
from mavlink_bridge.services.service import Outgoing
from mavlink_bridge.wire.messages import ParamValue
from sitl.mavlink_sitl import build_node
from sitl.scenario import load_scenario
from sitl.scenarios import bundled

SPEEDUP = 20.0


def make_shell(stuck_deadline: bool = False) -> tuple[Shell, object]:
    scenario = load_scenario(bundled()["square_ideal"])
    startup = build_node(scenario, None)

    class StuckShell(Shell):
        def next_deadline(self) -> float | None:
            return 0.0  # a service whose deadline never moves

    cls = StuckShell if stuck_deadline else Shell
    return cls(startup.node, startup.board), startup.board


def run(shell: Shell, board: object, duration_s: float) -> RealtimeRunner:
    runner = RealtimeRunner(
        shell,
        [parse_url("udpin:127.0.0.1:0")],
        control_rate_hz=50.0,
        speedup=SPEEDUP,
        advance=board.advance,  # type: ignore[attr-defined]
    )
    asyncio.run(asyncio.wait_for(runner.run(duration_s=duration_s), timeout=30.0))
    return runner


def test_the_loop_runs_one_cycle_per_period_of_vehicle_time_on_its_grid() -> None:
    shell, board = make_shell()
    runner = run(shell, board, duration_s=2.0)
    stats = runner.stats
    assert stats.cycles == 101  # t = 0, 0.02, ... 2.0
    assert shell.stats.cycles == 101
    assert min(stats.lateness_s) >= 0.0  # never early
    assert stats.rate_hz() > 0.0


def test_a_deadline_that_never_moves_does_not_make_cycles_run_early() -> None:
    shell, board = make_shell(stuck_deadline=True)
    runner = run(shell, board, duration_s=1.0)
    stats = runner.stats
    assert stats.cycles == 51
    assert min(stats.lateness_s) >= 0.0
    wall_s = stats.last_cycle_s - stats.first_cycle_s
    assert wall_s >= 0.9 * 1.0 / SPEEDUP  # the grid held: no burst of early cycles


class LightShell(Shell):
    """A shell whose cycle costs next to nothing, so that any machine keeps up with it."""

    def cycle(self, now: float) -> None:
        self.stats.cycles += 1


def light_shell() -> Shell:
    startup = build_node(load_scenario(bundled()["square_ideal"]), None)
    return LightShell(startup.node, startup.board)


def test_the_grid_holds_a_speedup_whose_period_is_shorter_than_a_sleep() -> None:
    # 50 Hz at 200x: a cycle every 0.1 ms, ten times finer than an asyncio sleep. The
    # runner must run the cycles that are due instead of re-basing the grid.
    shell = light_shell()
    runner = RealtimeRunner(
        shell, [parse_url("udpin:127.0.0.1:0")], control_rate_hz=50.0, speedup=200.0
    )
    asyncio.run(asyncio.wait_for(runner.run(duration_s=4.0), timeout=30.0))
    stats = runner.stats
    assert stats.cycles == 201
    assert stats.overruns == 0  # no simulated time thrown away
    assert min(stats.lateness_s) >= 0.0  # never early
    # (the first cycle is stamped a moment after the grid's start, the last one on time)
    assert stats.last_cycle_s - stats.first_cycle_s >= 0.99 * 4.0 / 200.0
    assert runner.achieved_speedup is None


def test_stop_is_honoured_while_the_loop_cannot_keep_up() -> None:
    # At 1000x the real vehicle's cycle takes longer than its period (20 µs), so the
    # loop is always catching up; it must still let the event loop run the callback that
    # stops it, and say once that it cannot hold the speed-up.
    shell, board = make_shell()
    said: list[str] = []
    runner = RealtimeRunner(
        shell,
        [parse_url("udpin:127.0.0.1:0")],
        control_rate_hz=50.0,
        speedup=1000.0,
        advance=board.advance,  # type: ignore[attr-defined]
        log=said.append,
    )

    async def scenario() -> None:
        stop = asyncio.Event()
        asyncio.get_running_loop().call_later(0.5, stop.set)
        await runner.run(stop, duration_s=3600.0)

    original = runner_module.SPEEDUP_CHECK_S
    runner_module.SPEEDUP_CHECK_S = 0.1
    try:
        asyncio.run(asyncio.wait_for(scenario(), timeout=30.0))
    finally:
        runner_module.SPEEDUP_CHECK_S = original
    assert runner.stats.cycles * runner.dt_s < 3600.0  # stopped by the event, not the end
    assert runner.stats.overruns >= 1
    assert len(said) == 1, said
    assert re.fullmatch(r"cannot hold 1000x real time: running at \d+x .*", said[0]), said
    assert runner.achieved_speedup is not None and runner.achieved_speedup < 1000.0


def test_open_tells_the_shell_which_links_are_trusted() -> None:
    shell = light_shell()
    runner = RealtimeRunner(
        shell,
        [parse_url("udpout:127.0.0.1:9?trusted"), parse_url("udpout:127.0.0.1:10")],
        control_rate_hz=50.0,
    )

    async def scenario() -> tuple[bool, bool]:
        await runner.open()
        # The shell asks through the hook it was given (the signing setup's check).
        answer = (
            shell._link_trusted("udpout:127.0.0.1:9"),
            shell._link_trusted("udpout:127.0.0.1:10"),
        )
        await runner.run(duration_s=0.0)
        return answer

    assert asyncio.run(asyncio.wait_for(scenario(), timeout=30.0)) == (True, False)


def test_a_port_in_use_is_one_cannot_open() -> None:
    async def scenario() -> str:
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as busy:
            busy.bind(("127.0.0.1", 0))
            busy.listen()
            port = busy.getsockname()[1]
            runner = RealtimeRunner(
                light_shell(), [parse_url(f"tcpin:127.0.0.1:{port}")], control_rate_hz=50.0
            )
            with pytest.raises(OSError) as caught:
                await runner.open()
            return str(caught.value)

    message = asyncio.run(asyncio.wait_for(scenario(), timeout=30.0))
    assert message.startswith("cannot open tcpin:127.0.0.1:")
    assert message.count("cannot open") == 1, message
    assert "Address already in use" in message


def test_loop_stats_keep_a_bounded_sample_of_lateness_with_the_exact_extremes() -> None:
    stats = LoopStats()
    total = runner_module.MAX_LATENESS_SAMPLES * 3
    for i in range(total):
        stats.note_lateness(i / total)  # 0 .. 1 s, uniformly
    assert len(stats.lateness_s) == runner_module.MAX_LATENESS_SAMPLES
    assert stats.min_lateness_s == 0.0
    assert stats.percentile_ms(100) == (total - 1) / total * 1000.0
    # A uniform sample: the median of the sample is the median of all, within sampling.
    assert abs(stats.percentile_ms(50) - 500.0) < 10.0


def test_a_cycle_noted_with_its_lateness_counts_both_as_the_two_notes_would() -> None:
    one, two = LoopStats(), LoopStats()
    for k, late in enumerate((0.003, 0.0, 0.010, 0.001)):
        one.note_cycle(k * 0.02, late)
        two.note_lateness(late)
        two.note_cycle(k * 0.02)

    def state(stats: LoopStats) -> dict[str, object]:
        return {
            f.name: getattr(stats, f.name)
            for f in dataclasses.fields(stats)
            if f.name != "_sampler"
        }

    assert state(one) == state(two)
    assert (one.cycles, one.min_lateness_s, one.max_lateness_s) == (4, 0.0, 0.010)
    assert one.lateness_s == [0.003, 0.0, 0.010, 0.001]
    LoopStats().note_cycle(0.0)  # without a lateness: only counted
    assert one.rate_hz() == pytest.approx(50.0)


class FailingShell(Shell):
    """A shell whose third cycle raises."""

    def cycle(self, now: float) -> None:
        if self.stats.cycles == 2:
            raise RuntimeError("cycle failed")
        super().cycle(now)


def test_an_error_in_a_cycle_ends_the_run_with_that_error() -> None:
    # The cycle runs in a timer callback, not in run()'s own task: its error must still
    # come out of run(), after the links are closed, not go to the loop's handler.
    startup = build_node(load_scenario(bundled()["square_ideal"]), None)
    shell = FailingShell(startup.node, startup.board)
    runner = RealtimeRunner(
        shell, [parse_url("udpin:127.0.0.1:0")], control_rate_hz=50.0, speedup=SPEEDUP
    )
    with pytest.raises(RuntimeError, match="cycle failed"):
        asyncio.run(asyncio.wait_for(runner.run(duration_s=2.0), timeout=30.0))
    assert shell.stats.cycles == 2
    assert runner.hub is not None and runner.hub.channels == ()


class DeadlineCountingShell(Shell):
    """A shell that counts how often the runner asks for its next deadline."""

    asked = 0

    def next_deadline(self) -> float | None:
        self.asked += 1
        return super().next_deadline()


def test_the_shells_deadline_is_asked_about_once_per_cycle() -> None:
    # Asked again only after what may move it (a cycle, a timer, a link's bytes): the
    # services' deadlines cost as much as the cycle's own bookkeeping at 1x. At 5x the
    # loop sleeps between cycles (10 ms of wall time each), as at 1x.
    startup = build_node(load_scenario(bundled()["square_ideal"]), None)
    shell = DeadlineCountingShell(startup.node, startup.board)
    runner = RealtimeRunner(
        shell,
        [parse_url("udpin:127.0.0.1:0")],
        control_rate_hz=50.0,
        speedup=5.0,
        advance=startup.board.advance,
    )
    asyncio.run(asyncio.wait_for(runner.run(duration_s=2.0), timeout=30.0))
    assert runner.stats.cycles == 101
    assert shell.asked <= runner.stats.cycles + 10, shell.asked


class TickCountingRunner(RealtimeRunner):
    """A runner that counts the wakes its timer armed (not the turns it hands the event
    loop while catching up)."""

    ticks = 0

    def _tick(self) -> None:
        if isinstance(self._handle, asyncio.TimerHandle):
            self.ticks += 1
        super()._tick()


def test_a_simulated_world_runs_its_cycles_a_few_to_a_wake() -> None:
    # The world waits for its cycles, so they need not each wake the process (most of a
    # cycle's CPU at 1x is the wake); a real board's cycles are each woken for. At 2x,
    # LOCKSTEP_WAKE_S of the vehicle's time to a wake: four cycles.
    def ticks(lockstep: bool) -> TickCountingRunner:
        shell, board = make_shell()
        runner = TickCountingRunner(
            shell,
            [parse_url("udpin:127.0.0.1:0")],
            control_rate_hz=50.0,
            speedup=2.0,
            advance=board.advance if lockstep else None,  # type: ignore[attr-defined]
        )
        asyncio.run(asyncio.wait_for(runner.run(duration_s=1.0), timeout=30.0))
        assert runner.stats.cycles == 51
        return runner

    batched, woken = ticks(lockstep=True), ticks(lockstep=False)
    per_wake = round(runner_module.LOCKSTEP_WAKE_S / 0.02)
    assert batched.ticks <= 51 / per_wake + 3, batched.ticks
    assert woken.ticks >= 45, woken.ticks
    # Lateness is counted from the wake the loop planned, not from each cycle's grid
    # point (which the batch passes by design: up to 30 ms).
    assert batched.stats.percentile_ms(50) < 10.0


class PeriodicDeadlineShell(Shell):
    """A shell with a deadline of its own between cycles, every ``period`` s from
    ``first`` (a pacer's), recording when each was served."""

    served: list[float]
    period: float
    _due: float

    def next_deadline(self) -> float | None:
        own = super().next_deadline()
        return self._due if own is None else min(own, self._due)

    def timer(self, now: float) -> None:
        if now >= self._due:
            self.served.append(now)
            while now >= self._due:
                self._due += self.period
        super().timer(now)


def periodic_deadline_run(
    first: float, period: float, duration_s: float
) -> tuple[PeriodicDeadlineShell, RealtimeRunner]:
    """A run at 1x of a simulated world whose shell has that deadline."""
    startup = build_node(load_scenario(bundled()["square_ideal"]), None)
    shell = PeriodicDeadlineShell(startup.node, startup.board)
    shell.served, shell.period, shell._due = [], period, first
    runner = RealtimeRunner(
        shell,
        [parse_url("udpin:127.0.0.1:0")],
        control_rate_hz=50.0,
        advance=startup.board.advance,
    )
    asyncio.run(asyncio.wait_for(runner.run(duration_s=duration_s), timeout=30.0))
    return shell, runner


def test_a_deadline_between_cycles_is_still_woken_for_among_batched_cycles() -> None:
    shell, _ = periodic_deadline_run(first=0.01, period=0.02, duration_s=1.0)
    # Served at its own time, not held over to the next cycle's (a multiple of 20 ms).
    between = [t for t in shell.served if abs(t / 0.02 - round(t / 0.02)) > 0.1]
    assert len(shell.served) >= 45, shell.served
    assert len(between) >= 0.8 * len(shell.served), shell.served


class ArrivalShell(Shell):
    """A shell that records when bytes arrived: the vehicle's time and the event loop's."""

    arrived: list[tuple[float, float]]

    def data_in(self, link: str, data: bytes, now: float) -> None:
        self.arrived.append((now, asyncio.get_running_loop().time()))
        super().data_in(link, data, now)


def test_a_request_among_batched_cycles_is_answered_on_its_own_time(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # A parameter download sends a burst at once and the next 10 ms later: bytes that
    # arrive while due cycles wait for their batch run those cycles first and are stamped
    # when they came, and their burst 10 ms on is woken for, not left to the batch. Ten
    # cycles to a wake, so that the requests come while a batch is armed.
    from pymavlink.dialects.v20 import ardupilotmega as mavlink2

    monkeypatch.setattr(runner_module, "LOCKSTEP_WAKE_S", 0.2)
    startup = build_node(load_scenario(bundled()["square_ideal"]), None)
    shell = ArrivalShell(startup.node, startup.board)
    shell.arrived = []
    service = startup.node.params_service
    bursts: list[float] = []
    send = service.messages_to_send

    def recorded(now: float) -> list[Outgoing]:
        out = send(now)
        if any(isinstance(o.message, ParamValue) for o in out):
            bursts.append(asyncio.get_running_loop().time())
        return out

    monkeypatch.setattr(service, "messages_to_send", recorded)
    encoder = mavlink2.MAVLink(None, 255, 190)
    request = mavlink2.MAVLink_param_request_list_message(1, 1).pack(encoder)
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gcs.setblocking(False)
    runner = RealtimeRunner(
        shell,
        [parse_url(f"udpout:127.0.0.1:{gcs.getsockname()[1]}")],
        control_rate_hz=50.0,
        advance=startup.board.advance,
    )

    def ask() -> None:
        vehicle = None
        try:
            while True:
                _, vehicle = gcs.recvfrom(65536)
        except BlockingIOError:
            pass
        assert vehicle is not None  # its heartbeat came
        gcs.sendto(request, vehicle)

    async def scenario() -> None:
        loop = asyncio.get_running_loop()
        for at in (0.31, 0.73, 1.17, 1.59, 2.03):  # each download over before the next
            loop.call_later(at, ask)
        await runner.run(duration_s=2.3)

    try:
        asyncio.run(asyncio.wait_for(scenario(), timeout=30.0))
    finally:
        gcs.close()
    assert len(shell.arrived) == 5
    # Stamped when they came, not at the time of a cycle that waited for its batch (as
    # any bytes are that come between a cycle's time and its timer's turn: rarely).
    stamped = [t for t, _ in shell.arrived if abs(t / 0.02 - round(t / 0.02)) > 1e-6]
    assert len(stamped) >= 4, shell.arrived
    # The first burst goes with the answer; the next is woken for 10 ms on (on the event
    # loop's clock), not left to the batch (on a loaded machine the odd one may be late).
    second = [sorted(t for t in bursts if t > came)[1] - came for _, came in shell.arrived]
    assert sum(abs(b - 0.01) < 0.004 for b in second) >= 4, second


def test_the_loops_rate_does_not_count_the_wait_a_batch_plans() -> None:
    # A one-second window from a cycle woken on its own to one that waited 60 ms for its
    # batch counted three cycles too few: 47 Hz for a loop that kept its 50. A deadline
    # between two cycles every 0.37 s makes batches of every size.
    _, runner = periodic_deadline_run(first=0.13, period=0.37, duration_s=4.0)
    stats = runner.stats
    assert stats.cycles == 201
    assert stats.min_window_rate_hz is not None and stats.min_window_rate_hz > 49.0, stats
