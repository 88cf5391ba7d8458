"""The real-time runner's links start on the cycle grid, so their streams fall due at cycles.

Like ``test_runner``, on the event loop's clock for a fraction of a second (sped up) with
a real UDP link: it counts the wakes between cycles, not the machine's speed.
"""

from __future__ import annotations

import asyncio
import socket

from mavlink_bridge.links.links import parse_url
from mavlink_bridge.node.runner import RealtimeRunner
from mavlink_bridge.node.shell import Shell
from sitl.mavlink_sitl import build_node
from sitl.scenario import load_scenario
from sitl.scenarios import bundled

SPEEDUP = 20.0


class TimerCountingShell(Shell):
    """A shell that records when the runner served a deadline between cycles."""

    timers: list[float]

    def timer(self, now: float) -> None:
        self.timers.append(now)
        super().timer(now)


def test_a_ground_stations_streams_fall_due_at_cycles_not_between_them() -> None:
    # A link starts on the cycle grid, and a deadline at a cycle's own time is that
    # cycle's: only the odd heartbeat or stream whose float grid point falls a hair
    # before its cycle needs a wake of its own. Started at the time the link opened,
    # every stream fell between cycles (a dozen wakes a second on the default rates).
    scenario = load_scenario(bundled()["square_ideal"])
    startup = build_node(scenario, None)
    shell = TimerCountingShell(startup.node, startup.board)
    shell.timers = []
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    try:
        runner = RealtimeRunner(
            shell,
            [parse_url(f"udpout:127.0.0.1:{gcs.getsockname()[1]}")],
            control_rate_hz=50.0,
            speedup=SPEEDUP,
            advance=startup.board.advance,
        )
        asyncio.run(asyncio.wait_for(runner.run(duration_s=2.0), timeout=30.0))
    finally:
        gcs.close()
    assert shell.stats.frames_out > 40  # the ground station was streamed to (1 Hz defaults)
    assert len(shell.timers) <= 8, shell.timers
