"""The failsafe matrix: each fault injected into a 2 m/s rover in the lockstep SITL.

Run: ``python -m bench.failsafe_matrix [--frame differential|ackermann] [--workers N]``. It prints
one table: fault, board (in-process, or over the board protocol), action taken (the mode
the vehicle went to, or what the board did, and the STATUSTEXT the ground station got),
time from the fault to the action (s), distance driven after the action until stopped
(m), and whether that is within the 1 m target; for both frames. The faults and how each
is injected and timed are in docs/benches.md.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from enum import StrEnum
from pathlib import Path
from typing import Any

from autopilot.avoidance import BLIND_SPEED_MPS
from autopilot.mission import MavCmd, Mission, MissionItem, home_item
from autopilot.modes import ModeNumber, ModeRefusedError
from autopilot.vehicle import ArmingRefusedError, Vehicle
from autopilot.vehicle_model import Ackermann
from mavlink_bridge.wire.messages import Heartbeat, Statustext
from sitl.board import SimulatedBoard
from sitl.byte_board import ByteBoard, FaultyWire
from sitl.mavlink_sitl import LockstepSitl, protocol_device
from sitl.scenario import Scenario, parse_scenario
from sitl.sonar import FaultKind, SonarFault, default_sonar

#: Simulated time at which every fault is injected (the rover has long been at 2 m/s).
FAULT_AT_S = 12.0
SPEED_MPS = 2.0
LEG_M = 400.0
#: The target: stopped within this of where the rover was when the action fired.
TARGET_M = 1.0
STOPPED_MPS = 0.02
STOPPED_FOR_S = 0.5
#: A trial gives up this long after the fault (no action) or after the action (no stop).
GIVE_UP_S = 30.0
FENCE_RADIUS_M = 40.0
LOW_MAH = 1000.0
SCENARIO_DIR = Path(__file__).resolve().parent.parent / "sitl" / "scenarios"


class Fault(StrEnum):
    GCS_LOSS = "GCS heartbeat loss"
    BOARD_LINK = "board link loss"
    BOARD_WATCHDOG = "board watchdog"
    GPS_LOSS = "GPS loss"
    ESTIMATOR = "estimator unhealthy"
    SONAR = "failed sonar"
    FENCE = "fence breach"
    BATTERY = "low battery"
    GUIDED = "GUIDED stream stops"


#: The faults of the board link, run both in process and over the board protocol.
LINK_FAULTS = (Fault.BOARD_LINK, Fault.BOARD_WATCHDOG)
FRAMES = ("differential", "ackermann")


@dataclass(frozen=True, slots=True, kw_only=True)
class TrialResult:
    fault: Fault
    frame: str
    protocol: bool
    #: What was done, for the table: the mode (or the board's act), then the text.
    action: str
    #: The STATUSTEXT that announced it ("" if none reached the ground station).
    text: str
    time_to_act_s: float
    speed_at_action_mps: float
    distance_after_m: float
    #: Stopped (for the failed sonar: slowed to the blind-sector speed) before giving up.
    stopped: bool

    @property
    def within_target(self) -> bool:
        return self.stopped and self.distance_after_m <= TARGET_M

    @property
    def board(self) -> str:
        return "protocol" if self.protocol else "in-process"


def straight_mission(scenario: Scenario, length_m: float = LEG_M) -> Mission:
    """Home, then one waypoint ``length_m`` north of it."""
    home = scenario.home
    vehicle = Vehicle(scenario.model, home)
    lat, lon, _ = vehicle.frame.to_geodetic(length_m, 0.0, 0.0)
    return Mission.from_items(
        (
            home_item(home.lat_deg, home.lon_deg, home.alt_m),
            MissionItem(command=MavCmd.NAV_WAYPOINT, x=lat, y=lon),
        )
    )


def trial_scenario(fault: Fault, frame: str, seed: int = 3) -> Scenario:
    params: dict[str, float] = {"FS_GCS_ENABLE": 1}
    if fault == Fault.FENCE:
        params.update(FENCE_ENABLE=1, FENCE_ACTION=2)
    if fault == Fault.BATTERY:
        params.update(BATT_LOW_MAH=LOW_MAH, BATT_FS_LOW_ACT=2)
    data = {
        "name": f"failsafe {fault.value}",
        "home": {"lat": 40.95585, "lon": -76.8845, "alt": 140.0},
        "vehicle": {"frame": frame},
        "mission": {"file": "straight_30m.waypoints"},
        "sensors": {"profile": "consumer"},
        "run": {"seed": seed, "time_limit_s": 600.0, "speed_mps": SPEED_MPS},
        "params": params,
    }
    scenario = parse_scenario(data, "failsafe_matrix", SCENARIO_DIR)
    scenario = replace(scenario, mission=straight_mission(scenario))
    if fault == Fault.SONAR:
        sonar = default_sonar(scenario.model)
        forward = min(sonar.ring.mounts, key=lambda m: abs(m.yaw_rad)).sensor_id
        faulty = SonarFault(sensor_id=forward, kind=FaultKind.SILENT, from_s=FAULT_AT_S)
        scenario = replace(scenario, sonar=replace(sonar, faults=(faulty,)))
    return scenario


class _Trial:
    def __init__(self, fault: Fault, frame: str, protocol: bool) -> None:
        self.fault = fault
        self.frame = frame
        self.protocol = protocol
        self.scenario = trial_scenario(fault, frame)
        self.wire: FaultyWire | None = None
        device: Callable[[SimulatedBoard], ByteBoard] | None = None
        if protocol:

            def device(board: SimulatedBoard) -> ByteBoard:
                self.wire = FaultyWire(protocol_device(board))
                return self.wire

        self.sitl = LockstepSitl(self.scenario, device=device)
        sitl = self.sitl
        self.gcs = sitl.connect("gcs")
        self.dt = sitl.dt_s
        self.texts: list[tuple[float, str]] = []

    @property
    def board(self) -> SimulatedBoard:
        return self.sitl.board

    @property
    def vehicle(self) -> Vehicle:
        return self.sitl.vehicle

    def cycle(self, heartbeat: bool) -> None:
        sitl = self.sitl
        now = sitl.now
        if heartbeat and _on_grid(now, 1.0, self.dt):
            self.gcs.send(_GCS_HEARTBEAT)
        sitl.step(self.dt)
        for frame in self.gcs.take():
            if isinstance(frame.message, Statustext):
                self.texts.append((sitl.now, frame.message.text))

    def start(self) -> None:
        """Arm in AUTO (GUIDED for the guided trial) once the arming checks pass."""
        mode = ModeNumber.GUIDED if self.fault == Fault.GUIDED else ModeNumber.AUTO
        while self.sitl.now < 30.0:
            self.cycle(heartbeat=True)
            if self.sitl.now < 0.5:
                continue
            try:
                self.vehicle.set_mode(mode, self.sitl.now)
                self.vehicle.arm(self.sitl.now)
            except (ModeRefusedError, ArmingRefusedError):
                continue
            return
        raise RuntimeError(f"{self.fault}: the rover never armed")

    def run(self) -> TrialResult:
        self.start()
        guided = self.fault == Fault.GUIDED
        while self.sitl.now < FAULT_AT_S - 1e-9:
            if guided and _on_grid(self.sitl.now, 0.1, self.dt):
                self.vehicle.set_guided_velocity(SPEED_MPS, 0.0, self.sitl.now)
            self.cycle(heartbeat=True)
        if guided:
            self.vehicle.set_guided_velocity(SPEED_MPS, 0.0, self.sitl.now)
        fault_at = self._inject()
        mode_before = self.vehicle.mode
        trips_before = self.board.watchdog_trips
        texts_before = len(self.texts)
        heartbeat = self.fault != Fault.GCS_LOSS
        action = text = ""
        acted_at = math.nan
        place = (0.0, 0.0)
        speed = 0.0
        while self.sitl.now < FAULT_AT_S + GIVE_UP_S:
            k = self.board.kinematics
            before = (k.n_m, k.e_m, k.speed_mps)
            self.cycle(heartbeat)
            pose = self.vehicle.pose
            crossed = math.hypot(pose.n_m, pose.e_m) >= self._fence_line_m()
            if fault_at is None and self.fault == Fault.FENCE and crossed:
                fault_at = self.sitl.now - self.dt  # in the cycle that began then
            new_texts = [t for _, t in self.texts[texts_before:]]
            text = next((t for t in new_texts if _announces(self.fault, t)), "")
            if self.fault == Fault.BOARD_WATCHDOG:
                if self.board.watchdog_trips > trips_before:
                    action = "board stops motors"
            elif self.vehicle.mode != mode_before or not self.vehicle.armed:
                action = self.vehicle.mode.name if self.vehicle.armed else "disarmed"
            elif text:
                action = _TEXT_ACTIONS.get(self.fault, "announced")
            if action:
                acted_at = self.sitl.now - self.dt  # the cycle that acted began here
                place = (before[0], before[1])
                speed = before[2]
                break
        if not action:
            return self._result("none", "", math.nan, 0.0, math.nan, False, fault_at)
        stopped, rest = self._until_stopped(acted_at, heartbeat)
        distance = math.hypot(rest[0] - place[0], rest[1] - place[1])
        if not text:
            text = next((t for _, t in self.texts[texts_before:] if _announces(self.fault, t)), "")
        return self._result(action, text, acted_at, speed, distance, stopped, fault_at)

    def _result(
        self,
        action: str,
        text: str,
        acted_at: float,
        speed: float,
        distance: float,
        stopped: bool,
        fault_at: float | None,
    ) -> TrialResult:
        start = FAULT_AT_S if fault_at is None else fault_at
        return TrialResult(
            fault=self.fault,
            frame=self.frame,
            protocol=self.protocol,
            action=action,
            text=text,
            time_to_act_s=acted_at - start,
            speed_at_action_mps=speed,
            distance_after_m=distance,
            stopped=stopped,
        )

    def _until_stopped(self, since: float, heartbeat: bool) -> tuple[bool, tuple[float, float]]:
        """Step until stopped (slowed, for the sonar); whether it did, and where."""
        limit = BLIND_SPEED_MPS + 0.05 if self.fault == Fault.SONAR else STOPPED_MPS
        still_since: float | None = None
        k = self.board.kinematics
        while self.sitl.now < since + GIVE_UP_S:
            if abs(k.speed_mps) < limit:
                if self.fault == Fault.SONAR:
                    return True, (k.n_m, k.e_m)
                if still_since is None:
                    still_since = self.sitl.now
                    rest = (k.n_m, k.e_m)
                elif self.sitl.now - still_since >= STOPPED_FOR_S:
                    return True, rest
            else:
                still_since = None
            self.cycle(heartbeat)
        return False, (k.n_m, k.e_m)

    def _fence_line_m(self) -> float:
        return FENCE_RADIUS_M - self.vehicle.params["FENCE_MARGIN"]

    def _inject(self) -> float | None:
        """Inject the fault now; its time (None: it happens later, as the fence's does)."""
        fault, board, now = self.fault, self.board, self.sitl.now
        if fault in LINK_FAULTS:
            link = self.wire.faults if self.wire is not None else board.link
            if fault == Fault.BOARD_LINK:
                link.reports_lost = True
            else:
                link.commands_lost = True
        elif fault == Fault.GPS_LOSS:
            board.sensors.set_gps_enabled(False)
        elif fault == Fault.ESTIMATOR:
            board.sensors.set_gps_walk(0.0, 1.5)
        elif fault == Fault.FENCE:
            fence = _fence_circle(self.scenario, FENCE_RADIUS_M)
            self.vehicle.set_fence(fence)
            return None
        elif fault == Fault.BATTERY:
            battery = board.battery
            capacity = self.vehicle.params["BATT_CAPACITY"]
            battery.discharge(capacity - LOW_MAH - battery.consumed_mah + 1.0)
        elif fault == Fault.GCS_LOSS:
            self.gcs.send(_GCS_HEARTBEAT)  # the last one: the fault is the silence after it
        return now


_GCS_HEARTBEAT = Heartbeat(
    type=6, autopilot=8, base_mode=0, custom_mode=0, system_status=4, mavlink_version=3
)

#: What each fault's STATUSTEXT starts with.
_TEXT_STARTS: dict[Fault, tuple[str, ...]] = {
    Fault.GCS_LOSS: ("Failsafe: GCS",),
    Fault.BOARD_LINK: ("Failsafe: board link lost",),
    Fault.BOARD_WATCHDOG: ("Board: watchdog",),
    Fault.GPS_LOSS: ("Failsafe: no GPS",),
    Fault.ESTIMATOR: ("EKF failsafe", "Failsafe: no GPS"),
    Fault.SONAR: ("Sonar",),
    Fault.FENCE: ("Fence breach",),
    Fault.BATTERY: ("Battery 1 is",),
    Fault.GUIDED: ("Guided setpoint timeout",),
}
#: The action of a fault that changes no mode.
_TEXT_ACTIONS = {Fault.SONAR: "slow to blind speed", Fault.GUIDED: "stop in GUIDED"}


def _announces(fault: Fault, text: str) -> bool:
    return text.startswith(_TEXT_STARTS[fault])


def _on_grid(now: float, period_s: float, dt: float) -> bool:
    phase = math.fmod(now + dt / 2.0, period_s)
    return phase < dt


def _fence_circle(scenario: Scenario, radius_m: float) -> Mission:
    home = scenario.home
    return Mission.from_items(
        (
            MissionItem(
                command=MavCmd.NAV_FENCE_CIRCLE_INCLUSION,
                param1=radius_m,
                x=home.lat_deg,
                y=home.lon_deg,
            ),
        )
    )


def run_trial(fault: Fault, frame: str = "differential", protocol: bool = False) -> TrialResult:
    """One fault on one frame, in process or over the board protocol."""
    trial = _Trial(fault, frame, protocol)
    try:
        return trial.run()
    finally:
        trial.sitl.close()


def check_runner_value(key: str, value: object) -> None:
    """A ``runner.*`` value :func:`campaign_run` takes, or ValueError (one line)."""
    if key == "runner.fault":
        names = ", ".join(f.name.lower() for f in Fault)
        if not isinstance(value, str) or value.upper() not in Fault.__members__:
            raise ValueError(f"{value!r} is not one of {names}")
    elif key == "runner.protocol":
        if not isinstance(value, bool):
            raise ValueError(f"must be true or false, got {value!r}")
    else:
        raise ValueError("the failsafe matrix's keys are runner.fault and runner.protocol")


def campaign_run(scenario: Scenario, spec: Mapping[str, Any]) -> dict[str, Any]:
    """A campaign runner (``[campaign] runner = "bench.failsafe_matrix:campaign_run"``).

    One trial of the matrix: the fault ``runner.fault`` (a :class:`Fault` by name,
    ``gps_loss``, ``board_watchdog`` ...) on the campaign scenario's frame, in process
    or, with ``runner.protocol = true``, over the board protocol. The trial builds its
    own scenario (the 400 m leg, consumer sensors, its seed): of the campaign's
    scenario only the frame counts. The metrics are the table's columns.
    """
    values = {**spec["set"], **spec["point"], **spec["draws"]}
    name = values.get("runner.fault")
    protocol = values.get("runner.protocol", False)
    for key, value in (("runner.fault", name), ("runner.protocol", protocol)):
        try:
            check_runner_value(key, value)
        except ValueError as exc:
            raise ValueError(f"{key}: {exc}") from None
    frame = "ackermann" if isinstance(scenario.model, Ackermann) else "differential"
    result = run_trial(Fault[str(name).upper()], frame, protocol)
    return {
        "action": result.action,
        "text": result.text,
        "time_to_act_s": result.time_to_act_s,
        "speed_at_action_mps": result.speed_at_action_mps,
        "distance_after_m": result.distance_after_m,
        "stopped": result.stopped,
        "within_target": result.within_target,
    }


def run_matrix(frames: Sequence[str] = FRAMES) -> list[TrialResult]:
    results: list[TrialResult] = []
    for frame in frames:
        for fault in Fault:
            results.append(run_trial(fault, frame))
            if fault in LINK_FAULTS:
                results.append(run_trial(fault, frame, protocol=True))
    return results


#: The campaign of this bench (``rover campaign bench/campaigns/failsafe_matrix.toml``).
CAMPAIGN = Path(__file__).resolve().parent / "campaigns" / "failsafe_matrix.toml"


def _result(row: Mapping[str, Any]) -> TrialResult:
    if row["status"] != "ok":
        raise RuntimeError(f"run {row['run_id'][:12]} {row['status']}: {row['error']}")
    return TrialResult(
        fault=Fault[str(row["runner.fault"]).upper()],
        frame=str(row["vehicle.frame"]),
        protocol=bool(row["runner.protocol"]),
        action=str(row["action"]),
        text=str(row["text"]),
        time_to_act_s=float(row["time_to_act_s"]),
        speed_at_action_mps=float(row["speed_at_action_mps"]),
        distance_after_m=float(row["distance_after_m"]),
        stopped=bool(row["stopped"]),
    )


def run_matrix_on_cluster(workers: int, frames: Sequence[str] = FRAMES) -> list[TrialResult]:
    """:func:`run_matrix`'s table from :data:`CAMPAIGN` on a LocalCluster of ``workers``:
    the campaign (every fault in process) and the same with the link faults over the
    board protocol, in :func:`run_matrix`'s order."""
    from campaign.local import load_with, run_rows

    frame_sweep = {"vehicle.frame": list(frames)}
    links = [fault.name.lower() for fault in LINK_FAULTS]
    campaigns = [
        load_with(CAMPAIGN, sweep=frame_sweep),
        load_with(
            CAMPAIGN, sweep={**frame_sweep, "runner.fault": links, "runner.protocol": [True]}
        ),
    ]
    by_key = {
        (r.frame, r.fault, r.protocol): r
        for rows in run_rows(campaigns, workers)
        for r in map(_result, rows)
    }
    results: list[TrialResult] = []
    for frame in frames:
        for fault in Fault:
            results.append(by_key[(frame, fault, False)])
            if fault in LINK_FAULTS:
                results.append(by_key[(frame, fault, True)])
    return results


def format_table(results: Sequence[TrialResult]) -> str:
    header = (
        f"{'frame':<13}{'fault':<21}{'board':<11}{'action':<20}{'to act s':>9}"
        f"{'v m/s':>7}{'after m':>9}  {'<=1 m':<6}text"
    )
    lines = [header, "-" * len(header)]
    for r in results:
        verdict = "yes" if r.within_target else "NO"
        lines.append(
            f"{r.frame:<13}{r.fault.value:<21}{r.board:<11}{r.action:<20}"
            f"{r.time_to_act_s:>9.2f}{r.speed_at_action_mps:>7.2f}{r.distance_after_m:>9.2f}"
            f"  {verdict:<6}{r.text or '-'}"
        )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frame", choices=FRAMES, action="append")
    parser.add_argument(
        "--workers",
        type=int,
        default=0,
        help="run the trials as the campaign bench/campaigns/failsafe_matrix.toml on a Dask "
        "LocalCluster of N workers (default 0: a plain loop in this process)",
    )
    args = parser.parse_args(argv)
    if args.workers < 0:
        parser.error("--workers must be 0 (a plain loop) or more")
    frames = args.frame or FRAMES
    results = run_matrix_on_cluster(args.workers, frames) if args.workers else run_matrix(frames)
    print(format_table(results))


if __name__ == "__main__":
    main()
