"""The real-time runner: a fixed grid of control cycles on asyncio, deadlines between them.

These run on the event loop's clock for a fraction of a second (sped up), with a real
UDP link; they check the loop's bookkeeping, not the machine's speed.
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
    assert stats.last_cycle_s - stats.first_cycle_s >= 4.0 / 200.0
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
