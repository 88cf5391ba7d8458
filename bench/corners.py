"""Corners: how far the true path leaves the planned legs, per route, frame and sensors.

Run: ``python -m bench.corners`` (``--quick``: ideal sensors only). Each mission
runs headless through the whole stack (executor, tracker, mixer, board, physics)
at 2 m/s. The corner figure is the worst, over the run, of the true centre's
distance from the leg it is on or the legs before and after it, so a waypoint
switched early (within WP_RADIUS) is not counted as error; it includes every
corner. "Straight RMS" is the cross-track RMS more than ``SETTLE_M`` past a
leg's start and ``END_M`` before its end. Time is the mission's (arming to
complete), beside its planned length over the speed.

Targets (issue 15), with ideal sensors: differential ≤ 0.5 m, Ackermann ≤ 0.8 m,
time ≤ 1.2 × length / speed, straight RMS ≤ 1 cm; consumer sensors are
reported beside them without a target. ArduPilot's SITL on route_1km, same
metric (``../shared/peers/ardupilot/README.md``): skid 0.66 m in 1,006 s,
Ackermann 1.05 m in 508 s. Driving the peer from here (boot, EKF settling,
mission upload over MAVLink, a run at 100× per frame) is not scripted: its
figures are quoted, not measured in this run.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from autopilot.mission_files import read_mission_file
from autopilot.vehicle_model import Ackermann, DifferentialDrive, VehicleModel
from sitl.runner import LockstepRun
from sitl.scenario import load_scenario
from sitl.scenarios import SCENARIO_DIR, bundled
from sitl.sensors import PROFILES

#: Route name → its mission file in ``sitl/scenarios``: the 1 km route (turns of 40° to
#: 150°), switchbacks of 120° to 170° hairpins both ways on 40 m legs, and a square wave
#: of right angles both ways on 30 m and 15 m legs. Each is driven from ``square_ideal``
#: (home, the ideal start) with only the mission, frame and sensors changed.
ROUTES = {
    "route_1km": "route_1km.waypoints",
    "hairpins": "hairpins.waypoints",
    "right_angles": "right_angles.waypoints",
}
FRAMES: dict[str, VehicleModel] = {
    "differential": DifferentialDrive(),
    "ackermann": Ackermann(),
}
TARGET_M = {"differential": 0.5, "ackermann": 0.8}
TARGET_TIME_RATIO = 1.2
TARGET_STRAIGHT_RMS_M = 0.01
SPEED_MPS = 2.0
SETTLE_M = 10.0
END_M = 5.0
ARDUPILOT_ROUTE_1KM = {"differential": (0.66, 1006.0), "ackermann": (1.05, 508.0)}


@dataclass(frozen=True, slots=True, kw_only=True)
class CornerRow:
    """One route × frame × sensor profile."""

    route: str
    frame: str
    sensors: str
    corner_m: float
    straight_rms_m: float
    mission_s: float
    planned_s: float
    completed: bool
    target_m: float | None

    @property
    def time_ratio(self) -> float:
        return self.mission_s / self.planned_s


def _segment_distance(
    p: NDArray[np.float64], a: NDArray[np.float64], b: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Distance of each row of ``p`` from the segment a–b."""
    ab = b - a
    span = float(ab @ ab)
    t = np.zeros(len(p)) if span <= 0.0 else np.clip((p - a) @ ab / span, 0.0, 1.0)
    return np.asarray(np.hypot(*(p - a - np.outer(t, ab)).T), dtype=np.float64)


def corner_deviation(
    points: NDArray[np.float64], leg_index: NDArray[np.int64], waypoints: NDArray[np.float64]
) -> float:
    """Worst distance of ``points`` from their leg (``leg_index`` i: waypoint i to i+1) or the
    legs either side of it; rows with a negative index are not on a leg."""
    worst = 0.0
    legs = len(waypoints) - 1
    for i in range(legs):
        rows = points[leg_index == i]
        if len(rows) == 0:
            continue
        near = np.full(len(rows), np.inf)
        for j in (i - 1, i, i + 1):
            if 0 <= j < legs:
                near = np.minimum(near, _segment_distance(rows, waypoints[j], waypoints[j + 1]))
        worst = max(worst, float(near.max()))
    return worst


def run_one(route: str, frame: str, sensors: str) -> CornerRow:
    base = load_scenario(bundled()["square_ideal"])
    mission_path = SCENARIO_DIR / ROUTES[route]
    scenario = replace(
        base,
        name=f"corners_{route}",
        mission=read_mission_file(mission_path),
        mission_path=mission_path,
        model=FRAMES[frame],
        profile=PROFILES[sensors],
        speed_mps=SPEED_MPS,
        time_limit_s=1200.0,
    )
    sim = LockstepRun(scenario)
    vehicle = sim.vehicle
    # Which leg each cycle drove: the executor's current item, read beside the runner's
    # log by wrapping the vehicle's step (the runner records no sequence number).
    seqs: list[int] = []
    step = vehicle.step

    def recording_step(now: float) -> object:
        out = step(now)
        seqs.append(vehicle.mission_current_seq if out.nav is not None else -1)
        return out

    vehicle.step = recording_step  # type: ignore[method-assign,assignment]
    log = sim.run()
    waypoints = log.planned_ne_m
    # Item k is the leg from waypoint k-1 (home for k = 1) to waypoint k.
    leg_index = np.array(seqs[: len(log["time_s"])], dtype=np.int64) - 1
    points = np.column_stack((log["true_n_m"], log["true_e_m"]))
    corner = corner_deviation(points, leg_index, waypoints)
    xt, along, length = log["xtrack_m"], log["along_m"], log["leg_length_m"]
    on = np.isfinite(xt) & (along > SETTLE_M) & (along < length - END_M)
    straight = float(np.sqrt(np.mean(xt[on] ** 2))) if on.any() else math.nan
    driving = np.flatnonzero(leg_index >= 0)
    mission_s = (
        float(log["time_s"][driving[-1]] - log["time_s"][driving[0]]) if len(driving) else 0.0
    )
    planned_m = float(np.sum(np.hypot(*np.diff(waypoints, axis=0).T)))
    return CornerRow(
        route=route,
        frame=frame,
        sensors=sensors,
        corner_m=corner,
        straight_rms_m=straight,
        mission_s=mission_s,
        planned_s=planned_m / SPEED_MPS,
        completed=log.completed,
        target_m=TARGET_M[frame] if sensors == "ideal" else None,
    )


def run_corners(quick: bool = False) -> list[CornerRow]:
    """Every route × frame × sensor profile (``quick``: ideal sensors only)."""
    profiles = ("ideal",) if quick else ("ideal", "consumer")
    return [
        run_one(route, frame, sensors)
        for route in ROUTES
        for frame in FRAMES
        for sensors in profiles
    ]


def format_row(row: CornerRow) -> str:
    target = "" if row.target_m is None else f"≤ {row.target_m:.1f}"
    ok = row.target_m is None or (
        row.corner_m <= row.target_m
        and row.time_ratio <= TARGET_TIME_RATIO
        and row.straight_rms_m <= TARGET_STRAIGHT_RMS_M
    )
    verdict = "" if row.target_m is None else ("ok" if ok else "MISSED")
    return (
        f"{row.route:<22}{row.frame:<14}{row.sensors:<10}"
        f"{row.corner_m:>7.3f} m {target:<6}"
        f"{row.straight_rms_m * 1000:>8.2f} mm ≤ 10"
        f"{row.mission_s:>8.1f} s {row.time_ratio:>5.2f} ≤ {TARGET_TIME_RATIO:.1f}"
        f"  {'yes' if row.completed else 'NO '}  {verdict}"
    )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="ideal sensors only")
    args = parser.parse_args(argv)
    print(
        f"Corners at {SPEED_MPS:g} m/s: worst distance from the current or adjacent leg; "
        f"straight-leg RMS {SETTLE_M:g} m after a leg's start to {END_M:g} m before its end"
    )
    print(
        f"{'route':<22}{'frame':<14}{'sensors':<10}{'corner':>9} {'target':<6}"
        f"{'straight RMS':>16}{'time':>10} {'/plan':>5}       done"
    )
    for row in run_corners(quick=args.quick):
        print(format_row(row), flush=True)
    for frame, (dev, secs) in ARDUPILOT_ROUTE_1KM.items():
        print(f"ArduPilot SITL route_1km {frame}: {dev:.2f} m in {secs:,.0f} s (quoted, not run)")


if __name__ == "__main__":
    main()
