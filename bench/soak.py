"""Soak: a simulated hour of a looping mission through the whole MAVLink vehicle.

Run: ``python -m bench.soak [--minutes N] [--scenario NAME]``. Printed side by side,
the first and the last ten simulated minutes: memory (flat, under 1 MB per simulated
hour after the first ten minutes), wall time per simulated minute (the last ten within
10 % of the first ten) and the mission state (every lap reaches every waypoint in
order, laps within 5 %, still in AUTO at the end). The set-up is in docs/benches.md.
"""

from __future__ import annotations

import argparse
import statistics
import time
from dataclasses import dataclass, field, replace

from autopilot.mavlink_enums import MavSysStatusSensor
from autopilot.mission import MavCmd, MavFrame, Mission, MissionItem
from autopilot.modes import ModeNumber
from bench.mavlink_common import rss_mb
from mavlink_bridge.wire.messages import (
    CommandLong,
    Heartbeat,
    MissionItemReached,
    RequestDataStream,
    SysStatus,
)
from sitl.mavlink_sitl import LockstepSitl
from sitl.scenario import Scenario, load_scenario
from sitl.scenarios import bundled
from sitl.sensors import PROFILES

PREARM_CHECK = int(MavSysStatusSensor.PREARM_CHECK)
GCS_HEARTBEAT = Heartbeat(
    type=6, autopilot=8, base_mode=0, custom_mode=0, system_status=4, mavlink_version=3
)
#: Memory growth allowed after the warm-up, per simulated hour.
MEMORY_TARGET_MB_PER_H = 1.0
#: The last minutes' wall time per simulated minute against the first ones'.
TIMING_TARGET = 1.10
LAP_SPREAD_TARGET = 0.05
WINDOW_MIN = 10


@dataclass(slots=True)
class SoakResult:
    minutes: int
    rss_mb: list[float] = field(default_factory=list)
    wall_s: list[float] = field(default_factory=list)
    laps: list[float] = field(default_factory=list)
    reached: list[int] = field(default_factory=list)
    lap_order_ok: bool = True
    final_mode: int = -1
    mission_running: bool = False
    nav_seqs: tuple[int, ...] = ()

    def memory_growth_mb_per_h(self) -> float:
        """Resident memory growth after the warm-up, scaled to a simulated hour."""
        warm = min(WINDOW_MIN, max(1, len(self.rss_mb) // 3))
        tail = self.rss_mb[warm:]
        if len(tail) < 2:
            return 0.0
        return (tail[-1] - tail[0]) / (len(tail) - 1) * 60.0

    def timing_ratio(self) -> float:
        window = max(1, min(WINDOW_MIN, len(self.wall_s) // 3))
        first = statistics.median(self.wall_s[:window])
        last = statistics.median(self.wall_s[-window:])
        return last / first if first > 0 else float("inf")

    def lap_spread(self) -> float:
        durations = [b - a for a, b in zip(self.laps, self.laps[1:], strict=False)]
        if len(durations) < 2:
            return 0.0
        return (max(durations) - min(durations)) / statistics.median(durations)


def looping(scenario: Scenario) -> Scenario:
    """The scenario with a DO_JUMP to its first waypoint repeated for ever, consumer kit."""
    items = list(scenario.mission.items)
    jump = MissionItem(command=MavCmd.DO_JUMP, frame=MavFrame.MISSION, param1=1.0, param2=-1.0)
    return replace(
        scenario,
        mission=Mission.from_items([*items, jump]),
        profile=PROFILES["consumer"],
        time_limit_s=float("inf"),
    )


def soak(minutes: int, scenario_name: str = "square_ideal") -> SoakResult:
    scenario = looping(load_scenario(bundled()[scenario_name]))
    sitl = LockstepSitl(scenario)
    gcs = sitl.connect("gcs")
    gcs.send(RequestDataStream(target_system=1, target_component=1, req_stream_id=0,
                               req_message_rate=10, start_stop=1))  # fmt: skip
    for _ in range(120):
        sitl.step(0.5)
        gcs.send(GCS_HEARTBEAT)
        status = gcs.of_type(SysStatus)
        gcs.take()
        if status and status[-1].onboard_control_sensors_health & PREARM_CHECK:
            break
    else:
        raise SystemExit("the vehicle never became ready to arm")
    for cmd, p1, p2 in ((400, 1.0, 0.0), (176, 1.0, float(ModeNumber.AUTO))):
        gcs.send(CommandLong(target_system=1, target_component=1, command=cmd, confirmation=0,
                             param1=p1, param2=p2, param3=0.0, param4=0.0, param5=0.0,
                             param6=0.0, param7=0.0))  # fmt: skip
    gcs.take()
    mission = sitl.vehicle.mission
    nav = tuple(
        i for i, item in enumerate(mission.items) if i > 0 and item.command == MavCmd.NAV_WAYPOINT
    )
    result = SoakResult(minutes=minutes, nav_seqs=nav)
    expected = 0
    for _ in range(minutes):
        start = time.perf_counter()
        for _ in range(60):
            sitl.step(1.0)
            gcs.send(GCS_HEARTBEAT)
            for reached in gcs.of_type(MissionItemReached):
                result.reached.append(reached.seq)
                if reached.seq != nav[expected]:
                    result.lap_order_ok = False
                expected = (nav.index(reached.seq) + 1) % len(nav) if reached.seq in nav else 0
                if reached.seq == nav[-1]:
                    result.laps.append(sitl.now)
            gcs.take()
        result.wall_s.append(time.perf_counter() - start)
        result.rss_mb.append(rss_mb() or float("nan"))
    vehicle = sitl.vehicle
    result.final_mode = int(vehicle.mode)
    result.mission_running = vehicle.mode == ModeNumber.AUTO and not vehicle.mission_complete
    sitl.close()
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--minutes", type=int, default=60, help="simulated minutes (default 60)")
    parser.add_argument("--scenario", default="square_ideal")
    args = parser.parse_args()
    r = soak(args.minutes, args.scenario)
    w = max(1, min(WINDOW_MIN, len(r.wall_s) // 3))
    growth = r.memory_growth_mb_per_h()
    ratio = r.timing_ratio()
    spread = r.lap_spread()
    print(
        f"soak: {r.minutes} simulated minutes of '{args.scenario}' looping for ever "
        f"(DO_JUMP -1), consumer sensors, one ground station at 10 Hz"
    )
    print(f"{'':24}{'first ' + str(w) + ' min':>14}{'last ' + str(w) + ' min':>14}")
    print(
        f"{'memory (RSS, MB)':24}{statistics.median(r.rss_mb[:w]):>14.1f}"
        f"{statistics.median(r.rss_mb[-w:]):>14.1f}"
        f"   growth after warm-up {growth:+.2f} MB/h "
        f"({'ok' if growth <= MEMORY_TARGET_MB_PER_H else 'OVER'} <= {MEMORY_TARGET_MB_PER_H} MB/h)"
    )
    print(
        f"{'wall s per sim minute':24}{statistics.median(r.wall_s[:w]):>14.3f}"
        f"{statistics.median(r.wall_s[-w:]):>14.3f}"
        f"   last/first {ratio:.3f} ({'ok' if ratio <= TIMING_TARGET else 'OVER'} <= "
        f"{TIMING_TARGET})"
    )
    print(
        f"laps {len(r.laps)}, waypoints reached {len(r.reached)} in order: {r.lap_order_ok}, "
        f"lap time spread {spread * 100:.2f} % "
        f"({'ok' if spread <= LAP_SPREAD_TARGET else 'OVER'} <= {LAP_SPREAD_TARGET * 100:.0f} %), "
        f"still flying the mission in AUTO: {r.mission_running}"
    )


if __name__ == "__main__":
    main()
