"""Corners: how far the true path leaves the planned legs, per route, frame and sensors.

Run: ``python -m bench.corners`` (``--quick``: ideal sensors only; ``--no-ardupilot``).
Printed per route, frame and sensors: the corner figure, straight RMS and the mission's
time beside its planned length over the speed; targets with ideal sensors: differential
≤ 0.5 m, Ackermann ≤ 0.8 m, time ≤ 1.2 × length / speed, straight RMS ≤ 1 cm; ArduPilot's
SITL on route_1km where it is installed. The metric is in docs/corners.md and docs/benches.md.
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Iterable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from autopilot.geodesy import LocalFrame
from autopilot.mission_files import read_mission_file
from autopilot.vehicle_model import Ackermann, DifferentialDrive, VehicleModel
from bench.conformance import peers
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
#: ArduPilot SITL instances this bench may use (TCP 5760 + 10·I).
AP_INSTANCES = range(7, 60)
ARDUPILOT_MODELS = {"differential": "rover-skid", "ackermann": "rover"}
#: ArduPilot's simulated seconds allowed for the route (its mission takes 500–1,000 s).
ARDUPILOT_LIMIT_S = 1500.0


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


def upload_mission(conn: Any, path: Path) -> bool:
    """Upload a mission file to ArduPilot's SITL with pymavlink; False when refused."""
    from pymavlink import mavwp

    loader = mavwp.MAVWPLoader()
    loader.load(str(path))
    count = loader.count()
    target = (conn.target_system, conn.target_component)
    for _ in range(20):  # refused with NO_SPACE for a few seconds after boot
        # Requests left from a refused attempt would be answered out of sequence (the
        # link never goes quiet: it streams, so drain for a bounded time).
        drain_until = time.monotonic() + 1.0
        while time.monotonic() < drain_until:
            conn.recv_match(blocking=True, timeout=0.1)
        conn.mav.mission_count_send(*target, count)
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:
            msg = conn.recv_match(
                type=["MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK"],
                blocking=True,
                timeout=1.0,
            )
            if msg is None:
                continue
            if msg.get_type() == "MISSION_ACK":
                if msg.type == 0:
                    return True
                break
            item = loader.wp(msg.seq)
            conn.mav.mission_item_int_send(
                *target,
                msg.seq,
                item.frame,
                item.command,
                0,
                item.autocontinue,
                item.param1,
                item.param2,
                item.param3,
                item.param4,
                round(item.x * 1e7),
                round(item.y * 1e7),
                item.z,
            )
        time.sleep(0.5)
    return False


def arm_in_auto(conn: Any) -> None:
    """AUTO and arm ArduPilot's SITL, again until accepted (its EKF and GPS settle for
    30–40 simulated seconds)."""
    from pymavlink import mavutil

    target = (conn.target_system, conn.target_component)
    for _ in range(300):
        conn.set_mode("AUTO")
        conn.mav.command_long_send(
            *target, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
        )
        ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=1.0)
        if ack is not None and ack.command == 400 and ack.result == 0:
            return
        time.sleep(0.2)
    raise RuntimeError("ArduPilot never armed")


def _ardupilot_log(
    frame: str, mission_path: Path, instances: Iterable[int]
) -> tuple[list[Any], float]:
    """Fly the mission on ArduPilot's SITL: (time_ms, seq, lat, lon) rows and mission seconds."""
    from pymavlink import mavutil

    with peers.ardupilot(
        100.0, peers.free_instance(instances), model=ARDUPILOT_MODELS[frame]
    ) as peer:
        conn = mavutil.mavlink_connection(peer.url, source_system=255)
        try:
            return _fly(conn, mission_path)
        finally:
            conn.close()


def _fly(conn: Any, mission_path: Path) -> tuple[list[Any], float]:
    from pymavlink import mavutil

    if conn.wait_heartbeat(timeout=20) is None:
        raise RuntimeError("no heartbeat")
    target = (conn.target_system, conn.target_component)
    for name, value in (("WP_SPEED", SPEED_MPS), ("WP_RADIUS", 2.0)):
        for _ in range(5):
            conn.mav.param_set_send(
                *target, name.encode(), value, mavutil.mavlink.MAV_PARAM_TYPE_REAL32
            )
            reply = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=2.0)
            if reply is not None and reply.param_id == name:
                break
    streams = (
        (mavutil.mavlink.MAVLINK_MSG_ID_SIMSTATE, 10.0),
        (mavutil.mavlink.MAVLINK_MSG_ID_MISSION_CURRENT, 10.0),
        (mavutil.mavlink.MAVLINK_MSG_ID_SYSTEM_TIME, 10.0),
    )
    for msg_id, hz in streams:
        conn.mav.command_long_send(
            *target,
            mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
            0,
            msg_id,
            1e6 / hz,
            0,
            0,
            0,
            0,
            0,
        )
    if not upload_mission(conn, mission_path):
        raise RuntimeError("mission upload refused")
    arm_in_auto(conn)
    rows: list[Any] = []
    seq, now_ms = 0, 0
    start_ms: int | None = None
    while True:
        msg = conn.recv_match(blocking=True, timeout=5.0)
        if msg is None:
            raise RuntimeError("the link went quiet")
        kind = msg.get_type()
        if kind == "SYSTEM_TIME":
            now_ms = msg.time_boot_ms
            if start_ms is None:
                start_ms = now_ms
            if now_ms - start_ms > ARDUPILOT_LIMIT_S * 1000.0:
                raise RuntimeError("mission not complete in time")
        elif kind == "MISSION_CURRENT":
            seq = msg.seq
        elif kind == "SIMSTATE":
            rows.append((now_ms, seq, msg.lat * 1e-7, msg.lng * 1e-7))
        elif kind == "STATUSTEXT" and "Mission Complete" in msg.text:
            return rows, (now_ms - (start_ms or now_ms)) / 1000.0


def run_ardupilot(frame: str, instances: Iterable[int] = AP_INSTANCES) -> CornerRow:
    """ArduPilot's SITL on route_1km, on the first free of ``instances`` (raises
    RuntimeError when it cannot be driven)."""
    mission_path = SCENARIO_DIR / ROUTES["route_1km"]
    mission = read_mission_file(mission_path)
    home = load_scenario(bundled()["square_ideal"]).home
    local = LocalFrame(home)
    waypoints = np.array(
        [(0.0, 0.0)]
        + [local.to_ned(item.x, item.y, 0.0)[:2] for item in mission.items[1:] if item.is_nav]
    )
    rows, mission_s = _ardupilot_log(frame, mission_path, instances)
    points = np.array([local.to_ned(lat, lon, home.alt_m)[:2] for _, _, lat, lon in rows])
    leg_index = np.array([seq for _, seq, _, _ in rows], dtype=np.int64) - 1
    planned_m = float(np.sum(np.hypot(*np.diff(waypoints, axis=0).T)))
    return CornerRow(
        route="route_1km",
        frame=frame,
        sensors="ArduPilot",
        corner_m=corner_deviation(points, leg_index, waypoints),
        straight_rms_m=math.nan,
        mission_s=mission_s,
        planned_s=planned_m / SPEED_MPS,
        completed=True,
        target_m=None,
    )


def format_row(row: CornerRow) -> str:
    target = "" if row.target_m is None else f"≤ {row.target_m:.1f}"
    ok = row.target_m is None or (
        row.corner_m <= row.target_m
        and row.time_ratio <= TARGET_TIME_RATIO
        and row.straight_rms_m <= TARGET_STRAIGHT_RMS_M
    )
    verdict = "" if row.target_m is None else ("ok" if ok else "MISSED")
    straight = (
        f"{row.straight_rms_m * 1000:>8.2f} mm ≤ 10"
        if math.isfinite(row.straight_rms_m)
        else f"{'':>16}"
    )
    return (
        f"{row.route:<22}{row.frame:<14}{row.sensors:<10}"
        f"{row.corner_m:>7.3f} m {target:<6}{straight}"
        f"{row.mission_s:>8.1f} s {row.time_ratio:>5.2f} ≤ {TARGET_TIME_RATIO:.1f}"
        f"  {'yes' if row.completed else 'NO '}  {verdict}"
    )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="ideal sensors only")
    parser.add_argument(
        "--no-ardupilot", action="store_true", help="do not run ArduPilot's SITL beside"
    )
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
    if args.no_ardupilot or peers.ardupilot_binary() is None:
        print("ArduPilot SITL not run (quoted: skid 0.66 m in 1,006 s, Ackermann 1.05 m in 508 s)")
        return
    for frame in FRAMES:
        for attempt in (1, 2):  # its start-up is not lockstep: a second try when it balks
            try:
                print(format_row(run_ardupilot(frame)), flush=True)
                break
            except RuntimeError as exc:
                if attempt == 2:
                    print(f"route_1km  {frame:<14}ArduPilot not measured: {exc}")


if __name__ == "__main__":
    main()
