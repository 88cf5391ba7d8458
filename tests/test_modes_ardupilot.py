"""ArduPilot Rover's boot, mission end and modes (ACRO, STEERING, LOITER, SIMPLE, CIRCLE,
SMART_RTL), GUIDED headings and DO_CHANGE_SPEED, as measured on ArduPilot's SITL."""

from __future__ import annotations

import itertools
import math

import pytest
from conftest import ORIGIN
from test_modes_vehicle import (
    MODELS,
    Loop,
    compass,
    gps,
    mission,
    stopped,
    teleport,
    vehicle,
    wp,
)

from autopilot.angles import wrap_pi
from autopilot.messages import ThrottleSteeringCommand
from autopilot.modes import CircleMode, ManualInput, ModeNumber, ModeRefusedError
from autopilot.parameters import default_store
from autopilot.vehicle import CommandRefusedError, MissionState, Severity, Vehicle
from autopilot.vehicle_model import Ackermann, DifferentialDrive


def mode_of(v: Vehicle) -> ModeNumber:
    """The mode now (a call, so that mypy does not narrow it across the vehicle's calls)."""
    return v.mode


def state_of(v: Vehicle) -> MissionState:
    return v.mission_state


# -- boot and INITIAL_MODE ---------------------------------------------------------------


def test_boots_in_manual() -> None:
    assert Vehicle(DifferentialDrive(), ORIGIN).mode == ModeNumber.MANUAL


def test_initial_mode_without_a_position_need_is_entered_at_once() -> None:
    params = default_store()
    params.set("INITIAL_MODE", 4)
    assert Vehicle(DifferentialDrive(), ORIGIN, params).mode == ModeNumber.HOLD


def test_initial_mode_auto_waits_for_the_position_then_runs_the_stored_mission() -> None:
    params = default_store()
    params.set("INITIAL_MODE", 10)
    v = Vehicle(DifferentialDrive(), ORIGIN, params, mission(wp(10.0, 0.0)))
    v.step(0.0)
    assert v.mode == ModeNumber.MANUAL  # no position yet
    v.handle_samples([gps(0.02), compass(0.02)])
    v.step(0.02)
    assert mode_of(v) == ModeNumber.AUTO


def test_initial_mode_auto_without_a_mission_stays_in_manual_and_says_why() -> None:
    params = default_store()
    params.set("INITIAL_MODE", 10)
    v = Vehicle(DifferentialDrive(), ORIGIN, params)
    v.handle_samples([gps(0.0), compass(0.0)])
    v.step(0.0)
    assert v.mode == ModeNumber.MANUAL
    said = [t for t in v.take_status_texts() if "INITIAL_MODE" in t.text]
    assert [(t.severity, t.text) for t in said] == [
        (Severity.WARNING, "INITIAL_MODE AUTO refused: No Mission. Can't set AUTO.")
    ]


def test_a_mode_chosen_before_the_position_wins_over_initial_mode() -> None:
    params = default_store()
    params.set("INITIAL_MODE", 5)  # LOITER: needs a position
    v = Vehicle(DifferentialDrive(), ORIGIN, params)
    v.set_mode(ModeNumber.HOLD, 0.0)
    v.handle_samples([gps(0.0), compass(0.0)])
    v.step(0.0)
    assert v.mode == ModeNumber.HOLD


# -- the end of a mission: MIS_DONE_BEHAVE -------------------------------------------------


def finish(behave: int, model: DifferentialDrive | Ackermann | None = None) -> Vehicle:
    v = vehicle(model, mission(wp(10.0, 0.0)))
    v.params.set("MIS_DONE_BEHAVE", behave)
    v.set_mode(ModeNumber.AUTO, 0.0)
    v.arm(0.0)
    v.step(0.0)
    teleport(v, 10.0, 0.0)
    v.step(0.02)
    assert v.mission_complete
    return v


def test_mis_done_behave_0_stops_in_auto() -> None:
    v = finish(0)
    assert v.mode == ModeNumber.AUTO
    assert v.mission_state is MissionState.COMPLETE
    assert v.mission_current_seq == 1
    assert stopped(v.step(0.04))
    texts = [(t.severity, t.text) for t in v.take_status_texts()]
    assert texts[-1] == (Severity.NOTICE, "Mission Complete")


@pytest.mark.parametrize(("behave", "mode"), [(2, ModeNumber.ACRO), (3, ModeNumber.MANUAL)])
def test_mis_done_behave_2_and_3_switch_mode(behave: int, mode: ModeNumber) -> None:
    v = finish(behave)
    assert v.mode == mode
    assert v.armed
    assert stopped(v.step(0.04))  # sticks centred


def test_mis_done_behave_1_loiters_in_auto() -> None:
    v = finish(1)
    assert v.mode == ModeNumber.AUTO
    assert stopped(v.step(0.04))  # on the point
    teleport(v, 15.0, 0.0)  # pushed 5 m past it, facing away
    v.handle_samples([compass(0.06)])
    out = v.step(0.06)
    assert out.speed_cmd_mps < -0.1  # LOIT_TYPE 0: backs towards it (it is behind)
    teleport(v, 11.5, 0.0)  # within LOIT_RADIUS (2 m)
    v.handle_samples([compass(0.08)])
    assert v.step(0.08).speed_cmd_mps == 0.0


def test_after_the_end_set_current_waits_for_auto_to_be_entered_again() -> None:
    v = vehicle(m=mission(wp(10.0, 0.0), wp(20.0, 0.0)))
    v.set_mode(ModeNumber.AUTO, 0.0)
    v.arm(0.0)
    v.step(0.0)
    for t, n in ((0.02, 10.0), (0.04, 20.0)):
        teleport(v, n, 0.0)
        v.step(t)
    assert v.mission_state is MissionState.COMPLETE and v.mission_current_seq == 2
    v.set_mission_current(1, 0.06)
    # As ArduPilot's SITL: NOT_STARTED at item 1, still in AUTO, not driving.
    assert state_of(v) is MissionState.NOT_STARTED and v.mission_current_seq == 1
    assert stopped(v.step(0.08)) and v.mode == ModeNumber.AUTO
    v.set_mode(ModeNumber.HOLD, 0.1)
    v.set_mode(ModeNumber.AUTO, 0.1)
    out = v.step(0.12)
    assert state_of(v) is MissionState.ACTIVE and v.mission_current_seq == 1
    assert out.speed_cmd_mps < 0.0 or out.yaw_rate_cmd_radps != 0.0  # back to item 1


def test_after_the_end_a_new_mission_does_not_start_by_itself() -> None:
    v = finish(0)
    v.set_mission(mission(wp(0.0, 10.0)))
    assert stopped(v.step(0.04))
    assert v.mode == ModeNumber.AUTO and v.mission_state is MissionState.COMPLETE
    v.set_mode(ModeNumber.AUTO, 0.05)  # already in AUTO: nothing (as ArduPilot)
    assert v.mission_state is MissionState.COMPLETE
    v.set_mode(ModeNumber.HOLD, 0.06)
    v.set_mode(ModeNumber.AUTO, 0.06)
    assert state_of(v) is MissionState.ACTIVE and v.mission_current_seq == 1


# -- AUTO refusals and DO_CHANGE_SPEED --------------------------------------------------


def test_auto_refusal_is_ardupilots() -> None:
    v = vehicle()
    with pytest.raises(ModeRefusedError, match=r"^No Mission\. Can't set AUTO\.$"):
        v.set_mode(ModeNumber.AUTO, 0.0)
    assert v.mode == ModeNumber.MANUAL


@pytest.mark.parametrize(
    "mode",
    [
        ModeNumber.MANUAL,
        ModeNumber.ACRO,
        ModeNumber.STEERING,
        ModeNumber.HOLD,
        ModeNumber.LOITER,
        ModeNumber.SIMPLE,
    ],
)
def test_change_speed_is_refused_where_ardupilot_refuses_it(mode: ModeNumber) -> None:
    v = vehicle()
    v.set_mode(mode, 0.0)
    with pytest.raises(CommandRefusedError, match="has no speed"):
        v.set_speed(1.0, 0.0)


@pytest.mark.parametrize(
    "mode", [ModeNumber.RTL, ModeNumber.CIRCLE, ModeNumber.GUIDED, ModeNumber.SMART_RTL]
)
def test_change_speed_sets_the_speed_of_the_modes_that_have_one(mode: ModeNumber) -> None:
    v = vehicle()
    v.arm(0.0)  # SMART_RTL needs the path recorded from arming
    v.set_mode(mode, 0.0)
    v.set_speed(1.25, 0.0)
    assert v.nav_speed_mps == 1.25
    v.set_mode(ModeNumber.HOLD, 0.0)
    v.set_mode(mode, 0.0)
    assert v.nav_speed_mps == 2.0  # the command's speed belonged to that stay


def test_rtl_speed_and_circ_speed_are_the_modes_own() -> None:
    v = vehicle()
    v.params.set("RTL_SPEED", 1.5)
    v.params.set("CIRC_SPEED", 0.75)
    v.set_mode(ModeNumber.RTL, 0.0)
    assert v.nav_speed_mps == 1.5
    v.set_mode(ModeNumber.CIRCLE, 0.0)
    assert v.nav_speed_mps == 0.75
    v.set_mode(ModeNumber.GUIDED, 0.0)
    assert v.nav_speed_mps == 2.0


# -- GUIDED headings ---------------------------------------------------------------------


def truth_yaw(loop: Loop) -> float:
    return loop.board.truth().yaw_rad


@pytest.mark.parametrize("heading_deg", [120.0, -90.0, 179.0])
def test_a_guided_heading_at_zero_speed_pivots_a_differential_rover(heading_deg: float) -> None:
    loop = Loop(DifferentialDrive())
    v = loop.vehicle
    loop.run(0.1)
    v.set_mode(ModeNumber.GUIDED, loop.now)
    v.arm(loop.now)
    for _ in range(5):  # streamed, as ArduPilot's 3 s timeout wants it
        v.set_guided_yaw(loop.now, heading_rad=math.radians(heading_deg))
        loop.run(1.0)
    error = wrap_pi(truth_yaw(loop) - math.radians(heading_deg))
    assert abs(math.degrees(error)) < 2.0
    assert loop.distance_to(0.0, 0.0) < 0.1  # on the spot
    assert abs(loop.board.truth().speed_mps) < 0.05


def test_a_guided_heading_at_zero_speed_leaves_an_ackermann_rover_where_it_is() -> None:
    loop = Loop(Ackermann())
    v = loop.vehicle
    loop.run(0.1)
    v.set_mode(ModeNumber.GUIDED, loop.now)
    v.arm(loop.now)
    before = truth_yaw(loop)
    for _ in range(3):
        v.set_guided_yaw(loop.now, heading_rad=math.radians(90.0))
        out = loop.run(1.0)
    assert abs(wrap_pi(truth_yaw(loop) - before)) < math.radians(1.0)
    assert loop.distance_to(0.0, 0.0) < 0.05
    # As ArduPilot's SITL (--model rover): no throttle, the wheels at lock towards it.
    assert isinstance(out.setpoint, ThrottleSteeringCommand)
    assert out.setpoint.throttle_norm == 0.0 and out.setpoint.steering_norm == 1.0


@pytest.mark.parametrize("frame", list(MODELS))
def test_a_guided_turn_rate_at_a_speed_drives_an_arc(frame: str) -> None:
    loop = Loop(MODELS[frame])
    v = loop.vehicle
    loop.run(0.1)
    v.set_mode(ModeNumber.GUIDED, loop.now)
    v.arm(loop.now)
    for _ in range(4):
        v.set_guided_yaw(loop.now, yaw_rate_radps=0.3, speed_mps=1.0)
        loop.run(1.0)
    assert loop.board.truth().speed_mps == pytest.approx(1.0, abs=0.15)
    assert truth_yaw(loop) > 0.6  # turning right at about 0.3 rad/s


def test_a_guided_heading_needs_guided_and_numbers() -> None:
    v = vehicle()
    with pytest.raises(CommandRefusedError, match="GUIDED"):
        v.set_guided_yaw(0.0, heading_rad=1.0)
    v.set_mode(ModeNumber.GUIDED, 0.0)
    with pytest.raises(CommandRefusedError, match="not a number"):
        v.set_guided_yaw(0.0, heading_rad=math.nan)
    with pytest.raises(CommandRefusedError, match="heading or a turn rate"):
        v.set_guided_yaw(0.0)


# -- ACRO, STEERING, SIMPLE: the sticks ---------------------------------------------------


def sticks(v: Vehicle, t: float, throttle: float, steering: float) -> None:
    v.set_manual_input(ManualInput(time_s=t, throttle_norm=throttle, steering_norm=steering))


def test_acro_steering_is_a_turn_rate_and_throttle_a_speed() -> None:
    loop = Loop(DifferentialDrive())
    v = loop.vehicle
    v.params.set("ACRO_TURN_RATE", 90.0)
    loop.run(0.1)
    v.set_mode(ModeNumber.ACRO, loop.now)
    v.arm(loop.now)
    sticks(v, loop.now, 0.0, 1.0)
    out = loop.run(1.0)
    assert out.yaw_rate_cmd_radps == pytest.approx(math.radians(90.0))
    assert out.speed_cmd_mps == 0.0
    sticks(v, loop.now, 0.5, 0.0)
    out = loop.run(3.0)
    assert out.speed_cmd_mps == pytest.approx(0.5 * DifferentialDrive().speed_max_mps)
    assert loop.board.truth().speed_mps == pytest.approx(out.speed_cmd_mps, abs=0.1)


def test_steering_is_a_lateral_acceleration() -> None:
    v = vehicle(Ackermann())
    v.set_mode(ModeNumber.STEERING, 0.0)
    v.arm(0.0)
    sticks(v, 0.0, 0.5, 0.25)
    v.step(0.0)
    out = v.step(0.02)
    speed = 0.5 * Ackermann().speed_max_mps
    assert out.speed_cmd_mps == pytest.approx(speed)
    assert out.yaw_rate_cmd_radps == pytest.approx(0.25 * 0.6 * 9.80665 / speed)


def test_steering_pivots_a_differential_rover_with_no_throttle() -> None:
    v = vehicle(DifferentialDrive())
    v.set_mode(ModeNumber.STEERING, 0.0)
    v.arm(0.0)
    sticks(v, 0.0, 0.0, -0.5)
    v.step(0.0)
    out = v.step(0.02)
    assert out.speed_cmd_mps == 0.0
    assert out.yaw_rate_cmd_radps == pytest.approx(-0.5 * math.radians(180.0))


def test_simple_sticks_are_in_the_frame_of_the_heading_at_arming() -> None:
    loop = Loop(DifferentialDrive())
    v = loop.vehicle
    loop.run(0.1)
    v.set_mode(ModeNumber.SIMPLE, loop.now)
    v.arm(loop.now)  # facing north
    for _ in range(12):  # steering right only: "east" (sent again within the 3 s timeout)
        sticks(v, loop.now, 0.0, 1.0)
        loop.run(1.0)
    truth = loop.board.truth()
    assert truth.e_m > 10.0 and abs(truth.n_m) < 1.5
    assert abs(math.degrees(wrap_pi(truth.yaw_rad - math.pi / 2))) < 3.0
    sticks(v, loop.now, 0.0, 0.0)
    loop.run(3.0)
    assert abs(loop.board.truth().speed_mps) < 0.05  # centred sticks: stopped


# -- LOITER, CIRCLE, SMART_RTL in closed loop ---------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("frame", list(MODELS))
def test_loiter_holds_within_loit_radius_of_where_it_was_entered(frame: str) -> None:
    loop = Loop(MODELS[frame])
    v = loop.vehicle
    loop.run(0.1)
    v.set_mode(ModeNumber.GUIDED, loop.now)
    v.arm(loop.now)
    v.set_guided_target(60.0, 0.0, loop.now)
    loop.run(8.0)
    assert loop.board.truth().speed_mps > 1.5
    entered = loop.board.truth()
    v.set_mode(ModeNumber.LOITER, loop.now)
    # ArduPilot's loiter point: where the vehicle stops, braking at TRK_ACCEL.
    ahead = entered.speed_mps**2 / (2.0 * v.params["TRK_ACCEL"])
    point_n = entered.n_m + ahead * math.cos(entered.yaw_rad)
    point_e = entered.e_m + ahead * math.sin(entered.yaw_rad)
    loop.run(30.0)
    radius = v.params["LOIT_RADIUS"]
    assert loop.distance_to(point_n, point_e) <= radius + 0.25
    assert abs(loop.board.truth().speed_mps) < 0.05
    assert v.mode == ModeNumber.LOITER


@pytest.mark.slow
@pytest.mark.parametrize("frame", list(MODELS))
def test_circle_goes_round_the_point_where_it_was_entered(frame: str) -> None:
    # As ArduPilot's SITL does it: out to the edge straight ahead, then clockwise round.
    loop = Loop(MODELS[frame])
    v = loop.vehicle
    v.params.set("CIRC_RADIUS", 8.0)
    loop.run(0.1)
    v.set_mode(ModeNumber.CIRCLE, loop.now)
    v.arm(loop.now)
    mode = v._modes[ModeNumber.CIRCLE]
    assert isinstance(mode, CircleMode)
    assert mode.center_ne_m == pytest.approx((0.0, 0.0), abs=0.05)
    angles: list[float] = []
    worst = 0.0
    for _ in range(400):  # 40 s: one lap of 50 m at 2 m/s takes 25 s
        loop.run(0.1)
        truth = loop.board.truth()
        if loop.now > 8.0:  # out on the edge and up to speed
            worst = max(worst, abs(math.hypot(truth.n_m, truth.e_m) - 8.0))
            angles.append(math.atan2(truth.e_m, truth.n_m))
    travelled = sum(wrap_pi(b - a) for a, b in itertools.pairwise(angles))
    assert travelled > 1.2 * math.pi  # clockwise seen from above: the bearing grows
    print(f"{frame}: circle radius error at most {worst:.2f} m")
    assert worst < 0.5


def test_circle_counter_clockwise() -> None:
    loop = Loop(DifferentialDrive())
    v = loop.vehicle
    v.params.set("CIRC_RADIUS", 5.0)
    v.params.set("CIRC_DIR", 1)
    loop.run(0.1)
    v.set_mode(ModeNumber.CIRCLE, loop.now)
    v.arm(loop.now)
    loop.run(6.0)
    assert loop.board.truth().e_m < -1.0  # went left (west) first


@pytest.mark.slow
@pytest.mark.parametrize("frame", list(MODELS))
def test_smart_rtl_retraces_the_path_home(frame: str) -> None:
    loop = Loop(MODELS[frame])
    v = loop.vehicle
    loop.run(0.1)
    v.set_mode(ModeNumber.GUIDED, loop.now)
    v.arm(loop.now)
    v.set_guided_target(20.0, 0.0, loop.now)
    loop.run(20.0)
    v.set_guided_target(20.0, 20.0, loop.now)
    loop.run(20.0)
    assert loop.distance_to(20.0, 20.0) < 0.5
    v.take_status_texts()
    v.set_mode(ModeNumber.SMART_RTL, loop.now)
    closest_to_corner = math.inf
    for _ in range(600):
        loop.run(0.1)
        closest_to_corner = min(closest_to_corner, loop.distance_to(20.0, 0.0))
    # Back the way it came: through the corner (RTL would cut straight across), then home.
    assert closest_to_corner < 2.0
    assert loop.distance_to(0.0, 0.0) < 2.0
    assert abs(loop.board.truth().speed_mps) < 0.05
    assert "Reached destination" in [t.text for t in v.take_status_texts()]


def test_smart_rtl_before_arming_goes_home_and_is_refused_when_off() -> None:
    v = vehicle()
    v.set_home_ne(5.0, 5.0, 0.0)
    v.set_mode(ModeNumber.SMART_RTL, 0.0)  # never armed: the path is home (as ArduPilot)
    assert v.smart_rtl_path == ((5.0, 5.0),)
    v.set_mode(ModeNumber.HOLD, 0.0)
    v.params.set("SRTL_POINTS", 0)
    with pytest.raises(ModeRefusedError, match="SmartRTL unavailable"):
        v.set_mode(ModeNumber.SMART_RTL, 0.0)


def test_smart_rtl_path_cuts_loops_and_stops_recording_when_full() -> None:
    v = vehicle()
    v.params.set("SRTL_POINTS", 5)
    v.arm(0.0)
    t = 0.0
    for n in (3.0, 6.0, 9.0, 6.5):  # 6.5 is within SRTL_ACCURACY of 6: the loop is cut
        t += 0.02
        teleport(v, n, 0.0)
        v.handle_samples([gps(t, n), compass(t)])
        v.step(t)
    path = v.smart_rtl_path
    assert path is not None
    assert [p for xy in path for p in xy] == pytest.approx([0.0, 0.0, 3.0, 0.0, 6.0, 0.0], abs=1e-6)
    for e in (3.0, 6.0, 9.0):
        t += 0.02
        teleport(v, 6.0, e)
        v.handle_samples([gps(t, 6.0, e), compass(t)])
        v.step(t)
    assert v.smart_rtl_path is None
    assert "SmartRTL deactivated: buffer full" in [x.text for x in v.take_status_texts()]


def test_sticks_older_than_three_seconds_are_centred() -> None:
    v = vehicle()
    v.set_mode(ModeNumber.ACRO, 0.0)
    v.arm(0.0)
    sticks(v, 0.0, 1.0, 0.0)
    v.step(0.0)
    v.handle_samples([gps(2.9), compass(2.9)])
    assert v.step(2.9).speed_cmd_mps > 0.0
    v.handle_samples([gps(3.1), compass(3.1)])
    assert v.step(3.1).speed_cmd_mps == 0.0  # ArduPilot's RC override timeout


@pytest.mark.parametrize("mode", [ModeNumber.MANUAL, ModeNumber.STEERING, ModeNumber.ACRO])
def test_a_standing_ackermann_rover_turns_its_wheels_with_the_stick(mode: ModeNumber) -> None:
    v = vehicle(Ackermann())
    v.set_mode(mode, 0.0)
    v.arm(0.0)
    sticks(v, 0.0, 0.0, -0.5)
    v.step(0.0)
    out = v.step(0.02)
    assert out.speed_cmd_mps == 0.0
    assert isinstance(out.setpoint, ThrottleSteeringCommand)
    assert out.setpoint.throttle_norm == 0.0
    assert out.setpoint.steering_norm < -0.1  # left, as the stick
