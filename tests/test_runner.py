"""The real-time runner: a fixed grid of control cycles on asyncio, deadlines between them.

These run on the event loop's clock for a fraction of a second (sped up), with a real
UDP link; they check the loop's bookkeeping, not the machine's speed.
"""

from __future__ import annotations

import asyncio

from mavlink_bridge.links import parse_url
from mavlink_bridge.runner import RealtimeRunner
from mavlink_bridge.shell import Shell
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
