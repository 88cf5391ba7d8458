"""The failsafe matrix (``bench/failsafe_matrix.py``): every fault, each a test with its figure.

Each trial is a lockstep SITL run (simulated time, an in-memory ground station) of a
2 m/s rover on a straight leg, the fault injected at ``FAULT_AT_S``. The figures are
asserted against the target: the action taken, how long after the fault it fired, and
that the rover was at speed then and stopped within 1 m of where it was. The fault
injection the trials use (``sitl.board``'s link faults and byte-wire cuts,
``sitl.sensors``' walking GPS, ``sitl.battery``'s start charge, drain and discharge,
the scenario's ``[battery]`` table) is tested here too.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from conftest import HOME_DEG, ORIGIN

from autopilot.avoidance import SILENT_S
from autopilot.geodesy import LocalFrame
from autopilot.messages import GpsSample, ThrottleSteeringCommand, WheelCommand
from autopilot.vehicle_model import DifferentialDrive
from bench import failsafe_matrix as fm
from bench.failsafe_matrix import (
    FAULT_AT_S,
    FRAMES,
    LINK_FAULTS,
    SPEED_MPS,
    TARGET_M,
    Fault,
    TrialResult,
    format_table,
    run_trial,
)
from sitl.battery import BatteryConfig, SimulatedBattery
from sitl.board import SimulatedBoard
from sitl.byte_board import FaultyWire
from sitl.mavlink_sitl import protocol_device
from sitl.runner import LockstepRun
from sitl.scenario import Scenario, ScenarioError, parse_scenario
from sitl.scenarios import bundled
from sitl.sensors import PROFILES, SensorSuite
from sitl.world import World

pytestmark = pytest.mark.slow

#: How long after the fault each action must fire, (earliest, latest), in seconds.
EXPECTED: dict[Fault, tuple[str, tuple[float, float], str]] = {
    # FS_GCS_TIMEOUT (5 s) after the last heartbeat, which is the one at the fault.
    Fault.GCS_LOSS: ("HOLD", (5.0, 5.05), "Failsafe: GCS heartbeat lost, HOLD"),
    # FS_BOARD_TIMEOUT (1 s) after the last sample, which came at most a cycle before.
    Fault.BOARD_LINK: ("HOLD", (0.95, 1.05), "Failsafe: board link lost, HOLD"),
    # The board's own 0.5 s watchdog after the last command (a cycle before the fault).
    Fault.BOARD_WATCHDOG: ("board stops motors", (0.45, 0.52), ""),
    # FS_DR_TIMEOUT (15 s) after the last fix fused (5 Hz: at most 0.2 s before).
    Fault.GPS_LOSS: ("HOLD", (14.75, 15.05), "Failsafe: no GPS for 15 s, HOLD"),
    # Two test ratios over FS_EKF_THRESH for a second, once the walk shows.
    Fault.ESTIMATOR: ("HOLD", (1.0, 12.0), "EKF failsafe, HOLD"),
    # SILENT_S of silence, judged at the health period, once the ring has fired.
    Fault.SONAR: ("slow to blind speed", (0.5, SILENT_S + 0.3), "Sonar 2 unhealthy: no reading"),
    # In the very cycle the estimate crosses FENCE_MARGIN inside the circle.
    Fault.FENCE: ("HOLD", (0.0, 0.05), "Fence breach: outside inclusion circle 1, HOLD"),
    # At the next battery measurement (every 0.5 s).
    Fault.BATTERY: ("HOLD", (0.0, 0.55), "Battery 1 is low"),
    # GUID_TIMEOUT (1 s) after the last setpoint, which is the one at the fault.
    Fault.GUIDED: ("stop in GUIDED", (0.95, 1.05), "Guided setpoint timeout, stopping"),
}

CASES = [
    pytest.param(fault, frame, protocol, id=f"{frame}-{fault.name.lower()}" + ("-wire" * protocol))
    for frame in FRAMES
    for fault in Fault
    for protocol in ((False, True) if fault in LINK_FAULTS else (False,))
]


@pytest.mark.parametrize(("fault", "frame", "protocol"), CASES)
def test_each_fault_acts_in_time_and_stops_within_a_metre(
    fault: Fault, frame: str, protocol: bool
) -> None:
    r = run_trial(fault, frame, protocol)
    action, (earliest, latest), text = EXPECTED[fault]
    assert r.action == action, r
    assert earliest <= r.time_to_act_s <= latest, r
    assert r.text.startswith(text) if text else True, r
    # The rover was at speed when the action fired (else the distance proves nothing) ...
    assert r.speed_at_action_mps >= 0.9 * SPEED_MPS, r
    # ... and stopped (the failed sonar: slowed to the blind speed) within the target.
    assert r.stopped, r
    assert r.distance_after_m <= TARGET_M, r
    assert r.within_target


def test_the_board_protocol_announces_its_watchdog_to_the_ground_station() -> None:
    r = run_trial(Fault.BOARD_WATCHDOG, protocol=True)
    assert r.text == "Board: watchdog stop"


def test_without_the_failsafe_the_rover_drives_on(monkeypatch: pytest.MonkeyPatch) -> None:
    # The matrix can fail: with the GCS failsafe off, losing the ground station does nothing.
    scenario = fm.trial_scenario(Fault.GCS_LOSS, "differential")
    params = {**scenario.params, "FS_GCS_ENABLE": 0.0}

    def without_failsafe(fault: Fault, frame: str, seed: int = 3) -> Scenario:
        return replace(scenario, params=params)

    monkeypatch.setattr(fm, "trial_scenario", without_failsafe)
    r = run_trial(Fault.GCS_LOSS)
    assert r.action == "none"
    assert not r.within_target


def test_the_table_has_a_row_per_trial_and_a_verdict() -> None:
    good = TrialResult(
        fault=Fault.GPS_LOSS,
        frame="differential",
        protocol=False,
        action="HOLD",
        text="Failsafe: no GPS for 15 s, HOLD",
        time_to_act_s=14.9,
        speed_at_action_mps=2.0,
        distance_after_m=0.2,
        stopped=True,
    )
    bad = replace(good, distance_after_m=1.5, protocol=True)
    lines = format_table([good, bad]).splitlines()
    assert len(lines) == 4
    assert "to act s" in lines[0] and "<=1 m" in lines[0]
    assert "in-process" in lines[2] and " yes " in lines[2] and "14.90" in lines[2]
    assert "protocol" in lines[3] and " NO " in lines[3] and "1.50" in lines[3]
    assert not bad.within_target and not replace(good, stopped=False).within_target


# -- fault injection -------------------------------------------------------------------------

FRAME = LocalFrame(ORIGIN)


def board() -> SimulatedBoard:
    return SimulatedBoard(
        DifferentialDrive(), World(), FRAME, PROFILES["ideal"], np.random.default_rng(0)
    )


def test_a_board_whose_reports_are_lost_says_nothing_but_keeps_running() -> None:
    b = board()
    assert b.samples() and b.battery_sample() is not None
    b.link.reports_lost = True
    for _ in range(30):
        b.advance(0.02)
        assert b.samples() == [] and b.battery_sample() is None
    b.link.reports_lost = False
    b.advance(0.02)
    assert b.samples()  # the schedule went on meanwhile: samples are due at once


def test_a_board_whose_commands_are_lost_stops_on_its_watchdog() -> None:
    b = board()
    for lost in (False, True):
        b.link.commands_lost = lost
        for _ in range(50):
            b.apply(WheelCommand(time_s=b.time_s, left_norm=0.5, right_norm=0.5))
            b.advance(0.02)
        if not lost:
            assert b.truth().speed_mps > 0.5 and b.watchdog_trips == 0
    assert b.watchdog_trips == 1
    assert b.truth().speed_mps < 0.01


def test_a_faulty_wire_cuts_each_direction_of_the_byte_board() -> None:
    wire = FaultyWire(protocol_device(board()))
    wire.advance(0.1)
    assert wire.read()
    wire.faults.reports_lost = True
    wire.advance(0.1)
    assert wire.read() == b"" and wire.reports_dropped_bytes > 0
    wire.faults.commands_lost = True
    wire.write(b"\xfd\x00")
    assert wire.commands_dropped_bytes == 2
    assert wire.time_s == pytest.approx(0.2)


def test_a_walking_gps_moves_off_at_its_velocity_and_reports_it() -> None:
    b = board()
    suite = SensorSuite(PROFILES["ideal"], FRAME, np.random.default_rng(0), 0.0)
    suite.set_gps_walk(0.0, 1.5)
    fixes: list[GpsSample] = []
    k = b.kinematics
    for _ in range(101):
        fixes.extend(s for s in suite.samples(k) if isinstance(s, GpsSample))
        k.step(0.02)
    first, last = fixes[0], fixes[-1]
    n0, e0, _ = FRAME.to_ned(first.lat_deg, first.lon_deg, first.alt_m)
    n1, e1, _ = FRAME.to_ned(last.lat_deg, last.lon_deg, last.alt_m)
    assert e1 - e0 == pytest.approx(1.5 * (last.time_s - first.time_s), abs=1e-6)
    assert n1 - n0 == pytest.approx(0.0, abs=1e-6)
    assert last.vel_e_mps == pytest.approx(1.5)
    with pytest.raises(ValueError):
        suite.set_gps_walk(float("nan"), 0.0)


def test_a_battery_can_start_low_drain_faster_and_lose_charge_at_once() -> None:
    battery = SimulatedBattery(BatteryConfig(start_remaining_pct=50.0, drain_scale=10.0))
    assert battery.consumed_mah == pytest.approx(2500.0)
    battery.drain(0.0, 3.6)  # the idle 0.4 A for 3.6 s: 0.4 mAh, ten times over
    assert battery.consumed_mah == pytest.approx(2504.0)
    assert battery.current_a == pytest.approx(0.4)  # the current itself is not scaled
    battery.discharge(1000.0)
    assert battery.remaining_pct == pytest.approx(100.0 * (5000 - 3504) / 5000)
    battery.discharge(1e9)
    assert battery.remaining_pct == 0.0
    for bad in ({"start_remaining_pct": 101.0}, {"drain_scale": 0.0}, {"capacity_mah": -1.0}):
        with pytest.raises(ValueError):
            BatteryConfig(**bad)  # type: ignore[arg-type]


def _scenario_data(**battery: object) -> dict[str, object]:
    return {
        "home": {"lat": HOME_DEG[0], "lon": HOME_DEG[1]},
        "vehicle": {"frame": "differential"},
        "mission": {"file": "straight_30m.waypoints"},
        "battery": battery,
    }


def test_the_scenario_battery_table_is_checked() -> None:
    scenario = bundled()["default"]
    base = scenario.parent
    s = parse_scenario(_scenario_data(start_remaining_pct=30, drain_scale=5), "t", base)
    assert s.battery == BatteryConfig(start_remaining_pct=30.0, drain_scale=5.0)
    for key, value in (("start_remaining_pct", 120), ("drain_scale", 0), ("cells", 0)):
        with pytest.raises(ScenarioError, match=rf"\[battery\] {key}"):
            parse_scenario(_scenario_data(**{key: value}), "t", base)
    with pytest.raises(ScenarioError, match="unknown key 'volts'"):
        parse_scenario(_scenario_data(volts=12), "t", base)


def test_a_scenario_run_takes_the_battery_failsafe() -> None:
    # The lockstep runner hands the board's battery to the vehicle: a pack started
    # just above BATT_LOW_MAH and drained fast reaches it while driving, and the rover holds.
    data = _scenario_data(start_remaining_pct=20.4, drain_scale=50.0)
    data["params"] = {"BATT_LOW_MAH": 1000, "BATT_FS_LOW_ACT": 2}
    data["run"] = {"time_limit_s": 30.0, "speed_mps": 2.0}
    scenario = parse_scenario(data, "t", bundled()["default"].parent)
    log = LockstepRun(scenario).run()
    low = [t for t in log.status_texts if "Battery 1 is low" in t]
    assert len(low) == 1 and low[0].endswith(", HOLD")
    assert not log.completed  # it held short of the waypoint
    assert log["mode"][-1] == 4.0


def test_ackermann_trials_drive_an_ackermann_frame() -> None:
    scenario = fm.trial_scenario(Fault.GUIDED, "ackermann")
    assert isinstance(scenario.model.mix(1.0, 0.0, 0.0), ThrottleSteeringCommand)
    # The fault comes well after arming and reaching speed (about 2 s).
    assert FAULT_AT_S >= 10.0
