"""Modes and the vehicle: numbering, refusals, arming, the disarmed output, closed loops."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from conftest import ORIGIN
from samples import gps_fix, vehicle_compass

from autopilot.executor import DriveTo, HoldAt
from autopilot.geodesy import LocalFrame
from autopilot.messages import (
    GpsFixType,
    GpsSample,
    ImuSample,
    ThrottleSteeringCommand,
    WheelCommand,
)
from autopilot.mission import MavCmd, MavFrame, Mission, MissionItem, home_item
from autopilot.modes import ManualInput, ModeNumber, ModeRefusedError, make_modes
from autopilot.vehicle import ArmingRefusedError, Severity, Vehicle, VehicleOutput
from autopilot.vehicle_model import Ackermann, DifferentialDrive, VehicleModel
from sitl.board import SimulatedBoard
from sitl.runner import LockstepRun
from sitl.scenario import load_scenario
from sitl.sensors import PROFILES
from sitl.world import World

FRAME = LocalFrame(ORIGIN)
HOME = home_item(ORIGIN.lat_deg, ORIGIN.lon_deg, 0.0)
SCENARIOS = Path(__file__).resolve().parents[1] / "sitl" / "scenarios"
MODELS: dict[str, VehicleModel] = {"differential": DifferentialDrive(), "ackermann": Ackermann()}


def wp(n: float, e: float, hold_s: float = 0.0) -> MissionItem:
    lat, lon, _ = FRAME.to_geodetic(n, e, 0.0)
    return MissionItem(command=MavCmd.NAV_WAYPOINT, param1=hold_s, x=lat, y=lon)


def do(command: int, p1: float = 0.0, p2: float = 0.0) -> MissionItem:
    return MissionItem(command=command, frame=MavFrame.MISSION, param1=p1, param2=p2)


def mission(*items: MissionItem) -> Mission:
    return Mission.from_items((HOME, *items))


def gps(t: float, n: float = 0.0, e: float = 0.0, fix: GpsFixType = GpsFixType.FIX_3D) -> GpsSample:
    return gps_fix(FRAME, t, n, e, fix=fix)


def compass(t: float, yaw: float = 0.0) -> ImuSample:
    return vehicle_compass(FRAME, t, yaw)


def vehicle(
    model: VehicleModel | None = None, m: Mission | None = None, *, valid: bool = True
) -> Vehicle:
    v = Vehicle(model or DifferentialDrive(), ORIGIN, mission=m)
    if valid:
        v.handle_samples([gps(0.0), compass(0.0)])
        assert v.position_valid
    return v


def teleport(v: Vehicle, n: float, e: float, yaw: float = 0.0) -> None:
    v.estimator.reset_pose(n, e, yaw)


def stopped(out: VehicleOutput) -> bool:
    sp = out.setpoint
    if isinstance(sp, WheelCommand):
        return sp.left_norm == 0.0 and sp.right_norm == 0.0
    return sp.throttle_norm == 0.0 and sp.steering_norm == 0.0


def texts(v: Vehicle) -> list[str]:
    return [t.text for t in v.take_status_texts()]


# -- mode numbers and capabilities ---------------------------------------------------


def test_mode_numbers_are_ardurovers() -> None:
    assert {m.name: m.value for m in ModeNumber} == {
        "MANUAL": 0,
        "ACRO": 1,
        "STEERING": 3,
        "HOLD": 4,
        "LOITER": 5,
        "SIMPLE": 7,
        "CIRCLE": 9,
        "AUTO": 10,
        "RTL": 11,
        "SMART_RTL": 12,
        "GUIDED": 15,
    }


def test_mode_numbers_match_pymavlink() -> None:
    from pymavlink import mavutil
    from pymavlink.dialects.v20 import ardupilotmega

    mapping = mavutil.mode_mapping_rover
    assert isinstance(mapping, dict)
    for mode in ModeNumber:
        assert mapping[mode.value] == mode.name
        assert getattr(ardupilotmega, f"ROVER_MODE_{mode.name}") == mode.value


def test_mode_objects_and_capabilities() -> None:
    modes = make_modes()
    assert set(modes) == set(ModeNumber)
    for number, mode in modes.items():
        assert mode.number is number
    needs_position = {n for n, m in modes.items() if m.requires_position}
    assert needs_position == {
        ModeNumber.AUTO,
        ModeNumber.RTL,
        ModeNumber.GUIDED,
        ModeNumber.LOITER,
        ModeNumber.CIRCLE,
        ModeNumber.SMART_RTL,
    }
    no_arming = {n for n, m in modes.items() if not m.allows_arming}
    assert no_arming == {ModeNumber.RTL, ModeNumber.SMART_RTL}


def test_vehicle_starts_disarmed_in_manual() -> None:
    # ArduPilot Rover boots in MANUAL (INITIAL_MODE 0).
    v = vehicle(valid=False)
    assert v.mode == ModeNumber.MANUAL
    assert not v.armed
    assert not v.position_valid


# -- refusals ------------------------------------------------------------------------


@pytest.mark.parametrize("number", [ModeNumber.AUTO, ModeNumber.RTL, ModeNumber.GUIDED])
def test_position_modes_are_refused_without_a_position(number: ModeNumber) -> None:
    v = vehicle(m=mission(wp(10.0, 0.0)), valid=False)
    v.set_mode(ModeNumber.MANUAL, 0.0)
    with pytest.raises(ModeRefusedError, match="position"):
        v.set_mode(number, 0.1)
    assert v.mode == ModeNumber.MANUAL
    # A GPS fix alone is not enough: the heading is needed too.
    v.handle_samples([gps(0.2)])
    with pytest.raises(ModeRefusedError):
        v.set_mode(number, 0.2)
    assert v.mode == ModeNumber.MANUAL
    v.handle_samples([compass(0.3)])
    v.set_mode(number, 0.3)
    assert v.mode == number


@pytest.mark.parametrize("number", [ModeNumber.MANUAL, ModeNumber.HOLD])
def test_manual_and_hold_need_no_position(number: ModeNumber) -> None:
    v = vehicle(valid=False)
    v.set_mode(ModeNumber.MANUAL, 0.0)
    v.set_mode(number, 0.0)
    assert v.mode == number


@pytest.mark.parametrize(
    "m",
    [None, Mission(), mission(), mission(do(MavCmd.DO_CHANGE_SPEED, 1.0, 3.0))],
    ids=["none", "empty", "home-only", "do-only"],
)
def test_auto_is_refused_without_nav_items(m: Mission | None) -> None:
    v = vehicle(m=m)
    v.set_mode(ModeNumber.GUIDED, 0.0)
    with pytest.raises(ModeRefusedError, match="No Mission"):
        v.set_mode(ModeNumber.AUTO, 0.0)
    assert v.mode == ModeNumber.GUIDED


def test_refused_mode_change_keeps_the_old_mode_working() -> None:
    v = vehicle(m=Mission.from_items([HOME]))  # a mission with nothing to drive
    v.set_mode(ModeNumber.GUIDED, 0.0)
    v.set_guided_target(10.0, 0.0, 0.0)
    v.arm(0.0)
    v.step(0.0)
    with pytest.raises(ModeRefusedError, match="No Mission"):
        v.set_mode(ModeNumber.AUTO, 0.1)
    assert v.mode == ModeNumber.GUIDED
    assert v.step(0.12).speed_cmd_mps > 0.0


# -- arming ----------------------------------------------------------------------------


def test_arming_refused_without_gps() -> None:
    v = vehicle(valid=False)
    v.handle_samples([compass(0.0)])
    with pytest.raises(ArmingRefusedError) as info:
        v.arm(0.0)
    assert str(info.value).startswith("PreArm: ")
    assert "GPS" in str(info.value)
    assert not v.armed


@pytest.mark.parametrize("fix", [GpsFixType.NO_FIX, GpsFixType.FIX_2D])
def test_arming_refused_without_a_3d_fix(fix: GpsFixType) -> None:
    v = vehicle(valid=False)
    v.handle_samples([compass(0.0), gps(0.0, fix=fix)])
    with pytest.raises(ArmingRefusedError, match=r"^PreArm: GPS"):
        v.arm(0.0)
    assert not v.armed


def test_arming_refused_without_a_position_estimate() -> None:
    v = vehicle(valid=False)
    v.handle_samples([gps(0.0)])  # no compass: no heading
    with pytest.raises(ArmingRefusedError) as info:
        v.arm(0.0)
    assert str(info.value) == "PreArm: EKF not initialised"  # it waits for a heading
    assert not v.armed


def test_arming_refused_in_rtl() -> None:
    v = vehicle()
    v.set_mode(ModeNumber.RTL, 0.0)
    assert v.prearm_failure() is not None
    with pytest.raises(ArmingRefusedError, match=r"^PreArm: Mode not armable$"):  # ArduPilot's
        v.arm(0.0)
    assert not v.armed


def test_force_arming_bypasses_the_checks() -> None:
    rtl = vehicle()
    rtl.set_mode(ModeNumber.RTL, 0.0)
    rtl.arm(0.0, force=True)
    assert rtl.armed
    blind = vehicle(valid=False)
    blind.arm(0.0, force=True)
    assert blind.armed


def test_arming_allowed_when_checks_pass() -> None:
    v = vehicle()
    assert v.prearm_failure() is None
    v.arm(1.0)
    assert v.armed
    v.arm(1.1)  # already armed: nothing more said
    v.disarm(2.0)
    assert not v.armed
    v.disarm(2.1)
    said = v.take_status_texts()
    assert [(t.time_s, t.severity, t.text) for t in said] == [
        (1.0, Severity.INFO, "Throttle armed"),
        (2.0, Severity.INFO, "Throttle disarmed"),
    ]


def test_status_texts_are_taken_once() -> None:
    v = vehicle()
    assert v.take_status_texts() == []
    v.arm(0.0)
    assert texts(v) == ["Throttle armed"]
    assert v.take_status_texts() == []
    v.disarm(1.0)
    v.handle_samples([gps(2.0)])  # arming needs a current fix
    v.arm(2.0)
    assert texts(v) == ["Throttle disarmed", "Throttle armed"]
    assert texts(v) == []


# -- disarmed ---------------------------------------------------------------------------


@pytest.mark.parametrize("frame", list(MODELS))
def test_disarmed_is_stopped_and_the_mission_does_not_advance(frame: str) -> None:
    v = vehicle(MODELS[frame], mission(wp(10.0, 0.0), wp(20.0, 0.0)))
    v.set_mode(ModeNumber.AUTO, 0.0)
    for k in range(1, 50):
        out = v.step(0.02 * k)
        assert stopped(out)
        assert out.speed_cmd_mps == 0.0 and out.yaw_rate_cmd_radps == 0.0
        assert out.nav is None and not out.armed
    teleport(v, 10.0, 0.0)  # on the waypoint, but disarmed
    for k in range(50, 100):
        assert stopped(v.step(0.02 * k))
    assert v.reached == []
    assert v.executor is not None and v.executor.current_seq == 1
    v.handle_samples([gps(2.0, 10.0, 0.0)])  # arming needs a current fix
    v.arm(2.0)
    v.step(2.0)
    assert v.reached == [1]


@pytest.mark.parametrize("frame", list(MODELS))
def test_disarmed_ignores_sticks_and_guided_targets(frame: str) -> None:
    v = vehicle(MODELS[frame])
    v.set_mode(ModeNumber.MANUAL, 0.0)
    v.set_manual_input(ManualInput(time_s=0.0, throttle_norm=1.0, steering_norm=1.0))
    assert stopped(v.step(0.0)) and stopped(v.step(0.02))
    v.set_mode(ModeNumber.GUIDED, 0.04)
    v.set_guided_target(30.0, 30.0, 0.04)
    assert stopped(v.step(0.04)) and stopped(v.step(0.06))


def test_disarming_stops_at_once() -> None:
    v = vehicle()
    v.set_mode(ModeNumber.MANUAL, 0.0)
    v.arm(0.0)
    v.set_manual_input(ManualInput(time_s=0.0, throttle_norm=0.5, steering_norm=0.0))
    assert not stopped(v.step(0.02))
    v.disarm(0.04)
    assert stopped(v.step(0.04))


# -- AUTO --------------------------------------------------------------------------------


def test_auto_drives_the_first_leg() -> None:
    v = vehicle(m=mission(wp(10.0, 0.0)))
    v.set_mode(ModeNumber.AUTO, 0.0)
    v.arm(0.0)
    v.step(0.0)
    out = v.step(0.02)
    assert out.nav is not None
    assert out.speed_cmd_mps > 0.0
    assert out.mode == ModeNumber.AUTO and out.armed
    leg = v.tracker.leg
    assert leg is not None
    assert (leg.dest_n_m, leg.dest_e_m) == pytest.approx((10.0, 0.0), abs=1e-6)


@pytest.mark.parametrize("frame", list(MODELS))
def test_mission_completion_stops_and_stays_in_auto(frame: str) -> None:
    # MIS_DONE_BEHAVE 0, as measured on ArduPilot's SITL: stopped, in AUTO.
    v = vehicle(MODELS[frame], mission(wp(10.0, 0.0), wp(10.0, 10.0)))
    v.set_mode(ModeNumber.AUTO, 0.0)
    v.arm(0.0)
    v.step(0.0)
    teleport(v, 10.0, 0.0)
    assert v.step(0.02).mode == ModeNumber.AUTO
    teleport(v, 10.0, 10.0, math.pi / 2)
    out = v.step(0.04)
    assert v.mission_complete
    assert v.mode == ModeNumber.AUTO
    assert out.mode == ModeNumber.AUTO
    assert stopped(out)
    said = v.take_status_texts()
    assert [t.text for t in said] == [
        "Mission: 1 WP",
        "Throttle armed",
        "EKF: origin set, position aligned",
        "Reached waypoint #1",
        "Mission: 2 WP",
        "Reached waypoint #2",
        "Mission Complete",
    ]
    assert said[-1].severity == Severity.NOTICE
    assert v.reached == [1, 2]
    assert stopped(v.step(0.06))  # holding, still armed
    assert v.armed


def test_auto_again_after_completion_restarts_the_mission() -> None:
    v = vehicle(m=mission(wp(10.0, 0.0)))
    v.set_mode(ModeNumber.AUTO, 0.0)
    v.arm(0.0)
    teleport(v, 10.0, 0.0)
    v.step(0.02)
    assert v.mode == ModeNumber.AUTO and v.mission_complete
    teleport(v, 0.0, 0.0)
    v.handle_samples([compass(1.0)])  # the board is still there
    v.set_mode(ModeNumber.AUTO, 1.0)  # already in AUTO: nothing, as ArduPilot
    assert v.mission_complete
    v.set_mode(ModeNumber.HOLD, 1.0)
    v.set_mode(ModeNumber.AUTO, 1.0)
    assert not v.mission_complete
    assert v.executor is not None and v.executor.current_seq == 1
    teleport(v, 10.0, 0.0)
    v.step(1.02)
    assert v.reached == [1, 1]


def test_new_mission_in_auto_restarts_from_the_first_item() -> None:
    v = vehicle(m=mission(wp(10.0, 0.0)))
    v.set_mode(ModeNumber.AUTO, 0.0)
    v.arm(0.0)
    v.step(0.0)
    v.set_mission(mission(wp(0.0, 15.0), wp(15.0, 15.0)))
    v.step(0.02)
    out = v.step(0.04)
    assert v.executor is not None and v.executor.current_seq == 1
    leg = v.tracker.leg
    assert leg is not None
    assert (leg.dest_n_m, leg.dest_e_m) == pytest.approx((0.0, 15.0), abs=1e-6)
    assert out.nav is not None
    assert out.yaw_rate_cmd_radps > 0.0  # facing north, turning right onto the east leg
    teleport(v, 0.0, 15.0)
    v.step(0.06)
    teleport(v, 15.0, 15.0)
    v.step(0.08)
    assert v.reached == [1, 2]
    assert v.mode == ModeNumber.AUTO and v.mission_complete


def test_new_nav_less_mission_in_auto_ends_stopped_in_auto() -> None:
    v = vehicle(m=mission(wp(10.0, 0.0)))
    v.set_mode(ModeNumber.AUTO, 0.0)
    v.arm(0.0)
    v.step(0.0)
    v.set_mission(mission())
    out = v.step(0.02)
    assert v.mode == ModeNumber.AUTO
    assert stopped(out)


def test_mission_events_reach_the_vehicle() -> None:
    lat, lon, _ = FRAME.to_geodetic(-5.0, 7.0, 0.0)
    m = mission(
        MissionItem(command=MavCmd.DO_SET_HOME, x=lat, y=lon),
        do(MavCmd.DO_CHANGE_SPEED, 1.0, 1.25),
        do(MavCmd.DO_SET_SERVO, 1.0, 1500.0),
        wp(10.0, 0.0),
    )
    v = vehicle(m=m)
    v.set_mode(ModeNumber.AUTO, 0.0)
    assert v.home_ne_m == pytest.approx((-5.0, 7.0), abs=1e-6)
    assert v.nav_speed_mps == 1.25
    said = v.take_status_texts()
    assert [t.text for t in said][:4] == [
        "Mission: 1 SetHome",
        "Mission: 2 ChangeSpeed",
        "speed: 1.2 m/s",
        "Mission: 3 skipped unsupported command 183",
    ]
    warnings = [t for t in said if t.severity == Severity.WARNING]
    assert len(warnings) == 1 and "skipped" in warnings[0].text
    v.set_mode(ModeNumber.HOLD, 0.1)
    assert v.nav_speed_mps == 2.0  # the mission's speed is AUTO's only


# -- GUIDED and RTL in closed loop ------------------------------------------------------


class Loop:
    """The vehicle and a simulated board with ideal sensors in an empty world."""

    def __init__(self, model: VehicleModel) -> None:
        self.vehicle = Vehicle(model, ORIGIN)
        self.board = SimulatedBoard(
            model, World(), self.vehicle.frame, PROFILES["ideal"], np.random.default_rng(0)
        )
        self.now = 0.0
        self.dt = 0.02

    def run(self, duration_s: float) -> VehicleOutput:
        out: VehicleOutput | None = None
        for _ in range(round(duration_s / self.dt)):
            self.vehicle.handle_samples(self.board.samples())
            out = self.vehicle.step(self.now)
            self.board.apply(out.setpoint)
            self.board.advance(self.dt)
            self.now += self.dt
        assert out is not None
        return out

    def distance_to(self, n: float, e: float) -> float:
        truth = self.board.truth()
        return math.hypot(truth.n_m - n, truth.e_m - e)


@pytest.mark.parametrize("frame", list(MODELS))
def test_guided_drives_to_the_target_and_stops(frame: str) -> None:
    loop = Loop(MODELS[frame])
    v = loop.vehicle
    loop.run(0.1)
    v.set_mode(ModeNumber.GUIDED, loop.now)
    v.arm(loop.now)
    out = loop.run(2.0)
    assert loop.distance_to(0.0, 0.0) < 0.05  # no target yet: holding
    v.set_guided_target(15.0, -8.0, loop.now)
    loop.run(3.0)
    assert loop.board.truth().speed_mps > 0.5  # on its way
    out = loop.run(30.0)
    assert loop.distance_to(15.0, -8.0) < 0.5
    assert abs(loop.board.truth().speed_mps) < 0.05
    assert abs(out.speed_cmd_mps) < 0.05
    assert v.mode == ModeNumber.GUIDED


@pytest.mark.slow
@pytest.mark.parametrize("frame", list(MODELS))
def test_rtl_drives_home_and_stops(frame: str) -> None:
    loop = Loop(MODELS[frame])
    v = loop.vehicle
    loop.run(0.1)
    v.set_mode(ModeNumber.GUIDED, loop.now)
    v.arm(loop.now)
    v.set_guided_target(12.0, 9.0, loop.now)
    loop.run(25.0)
    assert loop.distance_to(12.0, 9.0) < 0.5
    v.set_mode(ModeNumber.RTL, loop.now)
    assert v.armed  # arming is refused in RTL, but RTL does not disarm
    out = loop.run(35.0)
    assert loop.distance_to(0.0, 0.0) < 0.5
    assert abs(loop.board.truth().speed_mps) < 0.05
    assert abs(out.speed_cmd_mps) < 0.05
    assert v.mode == ModeNumber.RTL


def test_guided_goes_to_a_new_target() -> None:
    v = vehicle()
    v.set_mode(ModeNumber.GUIDED, 0.0)
    v.arm(0.0)
    v.set_guided_target(10.0, 0.0, 0.0)
    v.step(0.0)
    assert v.tracker.leg is not None and v.tracker.leg.dest_n_m == 10.0
    teleport(v, 3.0, 0.0)
    v.set_guided_target(-4.0, 6.0, 0.02)
    v.step(0.02)
    leg = v.tracker.leg
    assert leg is not None
    assert (leg.origin_n_m, leg.origin_e_m) == (3.0, 0.0)
    assert (leg.dest_n_m, leg.dest_e_m) == (-4.0, 6.0)
    assert leg.stop_at_end


def test_entering_guided_forgets_the_old_target() -> None:
    v = vehicle()
    v.set_mode(ModeNumber.GUIDED, 0.0)
    v.set_guided_target(10.0, 0.0, 0.0)
    v.set_mode(ModeNumber.HOLD, 1.0)
    v.set_mode(ModeNumber.GUIDED, 2.0)
    assert v.guided_target_ne_m is None  # holds until a new target, as ArduPilot


def test_guided_target_must_be_finite() -> None:
    v = vehicle()
    v.set_mode(ModeNumber.GUIDED, 0.0)
    for bad in ((math.nan, 0.0), (0.0, math.inf)):
        with pytest.raises(ValueError):
            v.set_guided_target(*bad, 0.0)
    assert v.guided_target_ne_m is None


def test_hold_mode_command_is_a_hold() -> None:
    v = vehicle()
    command = make_modes()[ModeNumber.HOLD].update(v, 0.0)
    assert isinstance(command.directive, HoldAt)
    rtl = make_modes()[ModeNumber.RTL]
    rtl.enter(v, 0.0)
    directive = rtl.update(v, 0.0).directive
    assert isinstance(directive, DriveTo) and directive.stop_at_end


# -- MANUAL ---------------------------------------------------------------------------------


def manual(model: VehicleModel, throttle: float, steering: float) -> VehicleOutput:
    v = vehicle(model)
    v.set_mode(ModeNumber.MANUAL, 0.0)
    v.arm(0.0)
    v.set_manual_input(ManualInput(time_s=0.0, throttle_norm=throttle, steering_norm=steering))
    return v.step(0.0)


def test_manual_differential_sticks() -> None:
    model = DifferentialDrive()
    straight = manual(model, 0.5, 0.0)
    assert straight.speed_cmd_mps == pytest.approx(0.5 * model.speed_max_mps)
    assert straight.yaw_rate_cmd_radps == 0.0
    sp = straight.setpoint
    assert isinstance(sp, WheelCommand) and sp.left_norm == sp.right_norm > 0.0
    right = manual(model, 0.3, 0.5)
    assert right.yaw_rate_cmd_radps == pytest.approx(0.5 * model.turn_rate_max_radps)
    sp = right.setpoint
    assert isinstance(sp, WheelCommand) and sp.left_norm > sp.right_norm  # turning right
    spin = manual(model, 0.0, -1.0)
    sp = spin.setpoint
    assert isinstance(sp, WheelCommand) and sp.left_norm == pytest.approx(-sp.right_norm)
    assert sp.left_norm < 0.0
    back = manual(model, -0.5, 0.0)
    assert back.speed_cmd_mps == pytest.approx(-0.5 * model.speed_max_mps)


def test_manual_ackermann_sticks() -> None:
    model = Ackermann()
    out = manual(model, 0.5, 0.5)
    sp = out.setpoint
    assert isinstance(sp, ThrottleSteeringCommand)
    assert sp.throttle_norm == pytest.approx(0.5)
    assert sp.steering_norm == pytest.approx(0.5)  # half lock, to the right
    left = manual(model, 0.5, -0.25).setpoint
    assert isinstance(left, ThrottleSteeringCommand)
    assert left.steering_norm == pytest.approx(-0.25)
    parked = manual(model, 0.0, 1.0)  # a car cannot turn standing still
    assert parked.speed_cmd_mps == 0.0 and parked.yaw_rate_cmd_radps == 0.0


@pytest.mark.parametrize("frame", list(MODELS))
def test_manual_sticks_are_clamped(frame: str) -> None:
    full = manual(MODELS[frame], 1.0, 1.0)
    over = manual(MODELS[frame], 7.0, 3.0)
    assert over.setpoint == full.setpoint


@pytest.mark.parametrize("frame", list(MODELS))
@pytest.mark.parametrize(
    "sticks",
    [(math.nan, 0.0), (0.0, math.nan), (math.nan, math.nan), (math.inf, 0.0), (0.5, -math.inf)],
)
def test_manual_non_finite_sticks_stop(frame: str, sticks: tuple[float, float]) -> None:
    out = manual(MODELS[frame], *sticks)
    assert stopped(out)
    assert out.speed_cmd_mps == 0.0 and out.yaw_rate_cmd_radps == 0.0


@pytest.mark.parametrize("frame", list(MODELS))
def test_manual_without_sticks_is_stopped(frame: str) -> None:
    v = vehicle(MODELS[frame])
    v.set_mode(ModeNumber.MANUAL, 0.0)
    v.arm(0.0)
    assert stopped(v.step(0.0))


# -- the bundled scenarios, closed loop -------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize(
    "name", ["default", "park_ackermann", "square_ideal", "route_1km", "route_1km_ackermann"]
)
def test_bundled_scenario_completes(name: str) -> None:
    scenario = load_scenario(SCENARIOS / f"{name}.toml")
    run = LockstepRun(scenario)
    log = run.run()
    nav_seqs = [i for i, item in enumerate(scenario.mission.items) if i > 0 and item.is_nav]
    assert log.completed
    assert log.collisions == 0
    assert log.waypoints_reached == len(nav_seqs)
    assert run.vehicle.reached == nav_seqs
    assert log.duration_s < scenario.time_limit_s
    assert any(text.endswith("Mission Complete") for text in log.status_texts)


def test_park_scenarios_cover_both_frames() -> None:
    frames = {
        load_scenario(SCENARIOS / f"{name}.toml").model.kind
        for name in ("default", "park_ackermann")
    }
    assert {f.value for f in frames} == {"differential", "ackermann"}
