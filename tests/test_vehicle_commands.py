"""The vehicle API the MAVLink commands use: home, speed, the current item, mission start,
mission state and reached items. Simulated time only; "arriving" is a teleport.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import ORIGIN
from samples import gps_fix, level_imu

from autopilot.executor import DriveTo
from autopilot.geodesy import LocalFrame
from autopilot.mission import MavCmd, MavFrame, Mission, MissionItem, home_item
from autopilot.modes import ModeNumber, ModeRefusedError
from autopilot.parameters import default_store
from autopilot.vehicle import (
    CommandRefusedError,
    MissionState,
    StatusText,
    Vehicle,
    VehicleOutput,
)
from autopilot.vehicle_model import DifferentialDrive
from sitl.board import SimulatedBoard
from sitl.sensors import PROFILES
from sitl.world import World

FRAME = LocalFrame(ORIGIN)
HOME = home_item(ORIGIN.lat_deg, ORIGIN.lon_deg, 0.0)
MODEL = DifferentialDrive()


def wp(n: float, e: float, hold_s: float = 0.0) -> MissionItem:
    lat, lon, _ = FRAME.to_geodetic(n, e, 0.0)
    return MissionItem(command=MavCmd.NAV_WAYPOINT, param1=hold_s, x=lat, y=lon)


def do(command: int, p1: float = 0.0, p2: float = 0.0) -> MissionItem:
    return MissionItem(command=command, frame=MavFrame.MISSION, param1=p1, param2=p2)


def mission(*items: MissionItem) -> Mission:
    return Mission.from_items((HOME, *items))


SQUARE = mission(wp(10.0, 0.0), wp(10.0, 10.0), wp(0.0, 10.0))


def state(v: Vehicle) -> MissionState:
    return v.mission_state


class Bench:
    """A vehicle fed a GPS fix and a compass sample where it stands, every cycle.

    It does not move by itself: :meth:`teleport` puts it somewhere (estimate and fixes).
    """

    def __init__(self, m: Mission | None = None, **params: float) -> None:
        store = default_store()
        for name, value in params.items():
            store.set(name, value)
        self.vehicle = Vehicle(MODEL, ORIGIN, store, m)
        self.now = 0.0
        self.dt = 0.1
        self.n_m = self.e_m = self.yaw_rad = 0.0
        self.texts: list[StatusText] = []
        self._feed()
        self.out = self.vehicle.step(0.0)

    def _feed(self) -> None:
        t = self.now
        fix = gps_fix(FRAME, t, self.n_m, self.e_m)
        self.vehicle.handle_samples([level_imu(t, self.yaw_rad), fix])

    def run(self, duration_s: float) -> VehicleOutput:
        for _ in range(round(duration_s / self.dt)):
            self.now = round(self.now + self.dt, 9)
            self._feed()
            self.out = self.vehicle.step(self.now)
            self.texts.extend(self.vehicle.take_status_texts())
        return self.out

    def teleport(self, n_m: float, e_m: float, yaw_rad: float = 0.0) -> None:
        self.n_m, self.e_m, self.yaw_rad = n_m, e_m, yaw_rad
        self.vehicle.estimator.reset_pose(n_m, e_m, yaw_rad)

    def arrive(self, n_m: float, e_m: float) -> None:
        """Be at (n_m, e_m) for one cycle."""
        self.teleport(n_m, e_m)
        self.run(self.dt)

    def auto(self) -> None:
        self.vehicle.set_mode(ModeNumber.AUTO, self.now)
        self.vehicle.arm(self.now)
        self.run(self.dt)

    def leg(self) -> DriveTo:
        directive = self.vehicle._directive
        assert isinstance(directive, DriveTo)
        return directive


# -- home ------------------------------------------------------------------------------


def test_set_home_moves_home_item_0_and_rtl_but_not_the_origin() -> None:
    b = Bench(SQUARE)
    v = b.vehicle
    assert not v.take_home_changed()
    v.set_home_ne(-6.0, 8.0, b.now)
    assert v.home_ne_m == (-6.0, 8.0)
    assert v.take_home_changed()
    assert not v.take_home_changed()  # once per change
    lat, lon, _ = FRAME.to_geodetic(-6.0, 8.0, 0.0)
    home = v.home_position
    assert (home.lat_deg, home.lon_deg) == pytest.approx((lat, lon), abs=1e-9)
    assert v.home_item == home_item(home.lat_deg, home.lon_deg, ORIGIN.alt_m)  # seq 0
    assert v.mission == SQUARE  # the mission itself is kept as it was set
    assert v.frame.origin == ORIGIN  # the EKF origin stays
    assert v.pose.n_m == pytest.approx(0.0, abs=0.01)
    b.teleport(5.0, 5.0)
    v.set_mode(ModeNumber.RTL, b.now)
    v.arm(b.now, force=True)
    b.run(0.2)
    leg = b.leg()
    assert (leg.dest_n_m, leg.dest_e_m) == (-6.0, 8.0)
    assert (leg.origin_n_m, leg.origin_e_m) == pytest.approx((5.0, 5.0), abs=0.05)


def test_rtl_drives_to_the_moved_home_closed_loop() -> None:
    v = Vehicle(MODEL, ORIGIN)
    board = SimulatedBoard(MODEL, World(), v.frame, PROFILES["ideal"], np.random.default_rng(0))
    now, dt = 0.0, 0.02

    def run(duration_s: float) -> None:
        nonlocal now
        for _ in range(round(duration_s / dt)):
            v.handle_samples(board.samples())
            board.apply(v.step(now).setpoint)
            board.advance(dt)
            now += dt

    run(0.2)
    v.set_home_ne(8.0, -6.0, now)
    v.set_mode(ModeNumber.RTL, now)
    v.arm(now, force=True)  # RTL refuses arming, not driving
    run(25.0)
    truth = board.truth()
    assert math.hypot(truth.n_m - 8.0, truth.e_m + 6.0) < 0.5
    assert abs(truth.speed_mps) < 0.05


def test_a_mission_set_home_item_moves_home_too() -> None:
    lat, lon, _ = FRAME.to_geodetic(3.0, -4.0, 0.0)
    b = Bench(mission(MissionItem(command=MavCmd.DO_SET_HOME, x=lat, y=lon), wp(10.0, 0.0)))
    b.vehicle.take_home_changed()
    b.auto()
    assert b.vehicle.home_ne_m == pytest.approx((3.0, -4.0), abs=1e-6)
    assert b.vehicle.take_home_changed()
    lat0, lon0 = b.vehicle.home_item.x, b.vehicle.home_item.y
    assert (lat0, lon0) == pytest.approx((lat, lon), abs=1e-9)


def test_home_here_and_refused_homes() -> None:
    b = Bench(SQUARE)
    v = b.vehicle
    b.teleport(2.0, 3.0)
    b.run(0.1)
    v.set_home_to_current(b.now)
    assert v.home_ne_m == pytest.approx((2.0, 3.0), abs=0.05)
    v.take_home_changed()
    for n, e in ((math.nan, 0.0), (0.0, math.inf), (40_000.0, 40_000.0)):
        with pytest.raises(CommandRefusedError):
            v.set_home_ne(n, e, b.now)
    assert v.home_ne_m == pytest.approx((2.0, 3.0), abs=0.05)
    assert not v.take_home_changed()
    blind = Vehicle(MODEL, ORIGIN)
    with pytest.raises(CommandRefusedError, match="position"):
        blind.set_home_to_current(0.0)


def test_an_uploaded_home_only_fills_the_slot() -> None:
    lat, lon, _ = FRAME.to_geodetic(50.0, 50.0, 0.0)
    b = Bench(Mission.from_items((home_item(lat, lon, 0.0), wp(10.0, 0.0))))
    assert b.vehicle.home_ne_m == (0.0, 0.0)
    assert b.vehicle.home_item == HOME  # seq 0 reports the real home
    assert not b.vehicle.take_home_changed()


# -- speed ------------------------------------------------------------------------------


def test_set_speed_in_auto_lasts_until_auto_is_left() -> None:
    b = Bench(SQUARE)
    v = b.vehicle
    b.auto()
    assert b.leg().speed_mps == 2.0
    v.set_speed(1.25, b.now)
    b.run(0.1)
    assert b.leg().speed_mps == 1.25
    assert v.nav_speed_mps == 1.25
    b.arrive(10.0, 0.0)
    assert b.leg().seq == 2 and b.leg().speed_mps == 1.25  # the next leg too
    v.set_mode(ModeNumber.HOLD, b.now)
    v.set_mode(ModeNumber.AUTO, b.now)  # resumes item 2 at the mission's speed
    b.run(0.1)
    assert b.leg().seq == 2 and b.leg().speed_mps == 2.0


def test_a_mission_speed_item_takes_over_from_set_speed() -> None:
    # As in ArduPilot, a DO item runs once the nav item before it is reached (item 2 here),
    # on the leg to the next one.
    m = mission(wp(10.0, 0.0), wp(10.0, 10.0), do(MavCmd.DO_CHANGE_SPEED, 1.0, 0.75), wp(0.0, 10.0))
    b = Bench(m)
    v = b.vehicle
    b.auto()
    v.set_speed(1.5, b.now)
    b.run(0.1)
    assert b.leg().speed_mps == 1.5
    b.arrive(10.0, 0.0)
    b.run(0.1)
    assert b.leg().seq == 2 and b.leg().speed_mps == 1.5
    b.arrive(10.0, 10.0)
    assert b.leg().seq == 4 and b.leg().speed_mps == 0.75
    v.set_mode(ModeNumber.HOLD, b.now)
    v.set_mode(ModeNumber.AUTO, b.now)
    b.run(0.1)
    assert b.leg().speed_mps == 0.75  # the mission's own speed, not the command's


@pytest.mark.parametrize("mode", [ModeNumber.RTL, ModeNumber.GUIDED])
def test_set_speed_in_rtl_and_guided_lasts_until_the_mode_changes(mode: ModeNumber) -> None:
    b = Bench()
    v = b.vehicle
    b.teleport(10.0, 10.0)
    v.set_mode(mode, b.now)
    v.arm(b.now, force=True)
    if mode == ModeNumber.GUIDED:
        v.set_guided_target(0.0, 0.0, b.now)
    b.run(0.1)
    assert b.leg().speed_mps == 2.0
    v.set_speed(0.8, b.now)
    b.run(0.1)
    assert b.leg().speed_mps == 0.8
    v.set_mode(ModeNumber.HOLD, b.now)
    v.set_mode(mode, b.now)
    if mode == ModeNumber.GUIDED:
        v.set_guided_target(0.0, 0.0, b.now)
    b.run(0.1)
    assert b.leg().speed_mps == 2.0


@pytest.mark.parametrize("speed", [math.nan, math.inf, 0.0, -1.0, MODEL.speed_max_mps + 0.01])
def test_bad_speeds_are_refused(speed: float) -> None:
    b = Bench(SQUARE)
    b.auto()
    with pytest.raises(CommandRefusedError):
        b.vehicle.set_speed(speed, b.now)
    b.run(0.1)
    assert b.leg().speed_mps == 2.0


@pytest.mark.parametrize("mode", [ModeNumber.HOLD, ModeNumber.MANUAL])
def test_set_speed_is_refused_where_there_is_no_speed(mode: ModeNumber) -> None:
    b = Bench(SQUARE)
    b.vehicle.set_mode(mode, b.now)
    with pytest.raises(CommandRefusedError, match=mode.name):
        b.vehicle.set_speed(1.0, b.now)
    b.vehicle.set_mode(ModeNumber.AUTO, b.now)
    b.vehicle.set_speed(MODEL.speed_max_mps, b.now)  # the top speed itself is allowed
    assert b.vehicle.nav_speed_mps == MODEL.speed_max_mps


# -- the current item, resume and restart -------------------------------------------------------


def test_set_mission_current_in_auto_jumps_now() -> None:
    b = Bench(SQUARE)
    v = b.vehicle
    b.auto()
    v.set_mission_current(3, b.now)
    assert v.mission_current_seq == 3
    b.run(0.1)
    leg = b.leg()
    assert leg.seq == 3 and (leg.dest_n_m, leg.dest_e_m) == pytest.approx((0.0, 10.0), abs=1e-6)
    b.arrive(0.0, 10.0)
    assert v.take_reached() == [3]
    assert state(v) is MissionState.COMPLETE
    assert v.mode == ModeNumber.AUTO  # MIS_DONE_BEHAVE 0: stopped in AUTO


def test_set_mission_current_outside_auto_is_where_auto_starts() -> None:
    b = Bench(SQUARE)
    v = b.vehicle
    assert v.mission_current_seq == 1
    v.set_mission_current(2, b.now)
    assert v.mission_current_seq == 2
    assert state(v) is MissionState.NOT_STARTED
    b.auto()
    assert b.leg().seq == 2
    assert v.mission_current_seq == 2


@pytest.mark.parametrize("seq", [0, -1, 4, 100])
def test_invalid_current_items_are_refused(seq: int) -> None:
    b = Bench(SQUARE)
    b.auto()
    with pytest.raises(CommandRefusedError, match="no item"):
        b.vehicle.set_mission_current(seq, b.now)
    assert b.vehicle.mission_current_seq == 1
    b.vehicle.set_mode(ModeNumber.HOLD, b.now)
    with pytest.raises(CommandRefusedError):
        b.vehicle.set_mission_current(seq, b.now)
    assert b.vehicle.mission_current_seq == 1


def test_no_mission_has_no_current_item() -> None:
    for m in (None, Mission(), mission()):
        v = Bench(m).vehicle
        assert v.mission_current_seq == 0
        assert state(v) is MissionState.NO_MISSION
        with pytest.raises(CommandRefusedError, match="No mission"):
            v.set_mission_current(1, 0.0)


def test_auto_resumes_at_the_current_item_by_default() -> None:
    b = Bench(SQUARE)
    v = b.vehicle
    b.auto()
    b.arrive(10.0, 0.0)
    assert b.leg().seq == 2
    v.set_mode(ModeNumber.HOLD, b.now)
    assert state(v) is MissionState.PAUSED
    assert v.mission_current_seq == 2  # where AUTO will go on
    b.teleport(3.0, 3.0)
    v.set_mode(ModeNumber.AUTO, b.now)
    b.run(0.1)
    leg = b.leg()
    assert leg.seq == 2
    assert (leg.origin_n_m, leg.origin_e_m) == pytest.approx((3.0, 3.0), abs=0.05)
    assert state(v) is MissionState.ACTIVE


def test_mis_restart_1_restarts_from_the_first_item() -> None:
    b = Bench(SQUARE, MIS_RESTART=1)
    v = b.vehicle
    b.auto()
    b.arrive(10.0, 0.0)
    v.set_mode(ModeNumber.HOLD, b.now)
    assert v.mission_current_seq == 1
    b.teleport(3.0, 3.0)
    v.set_mode(ModeNumber.AUTO, b.now)
    b.run(0.1)
    assert b.leg().seq == 1
    # An item chosen explicitly wins over MIS_RESTART, as in ArduPilot.
    v.set_mode(ModeNumber.HOLD, b.now)
    v.set_mission_current(3, b.now)
    v.set_mode(ModeNumber.AUTO, b.now)
    b.run(0.1)
    assert b.leg().seq == 3


def test_resume_keeps_the_jump_counters() -> None:
    # 1, 2, jump to 1 once, 3: resuming at item 1 inside the repeat must not repeat again.
    m = mission(wp(10.0, 0.0), wp(10.0, 10.0), do(MavCmd.DO_JUMP, 1, 1), wp(0.0, 10.0))
    b = Bench(m)
    v = b.vehicle
    b.auto()
    b.arrive(10.0, 0.0)
    b.arrive(10.0, 10.0)  # the jump back to 1
    assert b.leg().seq == 1
    v.set_mode(ModeNumber.HOLD, b.now)
    v.set_mode(ModeNumber.AUTO, b.now)
    b.run(0.1)
    b.arrive(10.0, 0.0)
    b.arrive(10.0, 10.0)
    assert b.leg().seq == 4
    assert v.take_reached() == [1, 2, 1, 2]


def test_a_completed_or_replaced_mission_starts_from_the_first_item() -> None:
    b = Bench(SQUARE)
    v = b.vehicle
    b.auto()
    for n, e in ((10.0, 0.0), (10.0, 10.0), (0.0, 10.0)):
        b.arrive(n, e)
    assert state(v) is MissionState.COMPLETE
    assert v.mission_current_seq == 3  # the last item, as ArduPilot reports it
    v.set_mode(ModeNumber.HOLD, b.now)
    v.set_mode(ModeNumber.AUTO, b.now)
    b.run(0.1)
    assert b.leg().seq == 1
    b.arrive(10.0, 0.0)
    v.set_mode(ModeNumber.HOLD, b.now)
    v.set_mission(mission(wp(-5.0, 0.0), wp(-5.0, -5.0)))
    assert state(v) is MissionState.NOT_STARTED
    assert v.mission_current_seq == 1
    v.set_mode(ModeNumber.AUTO, b.now)
    b.run(0.1)
    assert b.leg().seq == 1 and b.leg().dest_n_m == pytest.approx(-5.0, abs=1e-6)


# -- mission state and reached items ------------------------------------------------------------


def test_mission_state_through_a_mission() -> None:
    b = Bench()
    v = b.vehicle
    states = [v.mission_state]
    v.set_mission(SQUARE)
    states.append(v.mission_state)
    b.auto()
    states.append(v.mission_state)
    v.set_mode(ModeNumber.GUIDED, b.now)
    states.append(v.mission_state)
    v.set_mode(ModeNumber.AUTO, b.now)
    states.append(v.mission_state)
    for n, e in ((10.0, 0.0), (10.0, 10.0), (0.0, 10.0)):
        b.arrive(n, e)
    states.append(v.mission_state)
    v.set_mission_current(2, b.now)  # out of AUTO after completion: not started, from 2
    states.append(v.mission_state)
    assert states == [
        MissionState.NO_MISSION,
        MissionState.NOT_STARTED,
        MissionState.ACTIVE,
        MissionState.PAUSED,
        MissionState.ACTIVE,
        MissionState.COMPLETE,
        MissionState.NOT_STARTED,
    ]
    assert [int(s) for s in states[:6]] == [1, 2, 3, 4, 3, 5]  # MAVLink's MISSION_STATE


def test_take_reached_reports_each_item_once_including_the_last() -> None:
    b = Bench(SQUARE)
    v = b.vehicle
    b.auto()
    assert v.take_reached() == []
    b.arrive(10.0, 0.0)
    b.run(1.0)  # still there: reached once
    assert v.take_reached() == [1]
    assert v.take_reached() == []
    b.arrive(10.0, 10.0)
    b.arrive(0.0, 10.0)
    assert v.take_reached() == [2, 3]
    assert v.mission_complete
    b.run(1.0)
    assert v.take_reached() == []
    assert v.reached == [1, 2, 3]  # the runner's log keeps everything


def test_a_waypoint_with_a_hold_time_is_reached_on_arrival() -> None:
    b = Bench(mission(wp(10.0, 0.0, hold_s=2.0), wp(10.0, 10.0)))
    v = b.vehicle
    b.auto()
    b.arrive(10.0, 0.0)
    assert v.take_reached() == [1]
    b.run(1.0)
    assert b.vehicle.mission_current_seq == 1
    b.run(1.2)
    assert b.vehicle.mission_current_seq == 2
    assert v.take_reached() == []


# -- MISSION_START -----------------------------------------------------------------------------


def test_start_mission_leaves_arming_alone() -> None:
    b = Bench(SQUARE)
    v = b.vehicle
    v.start_mission(b.now)
    assert v.mode == ModeNumber.AUTO and not v.armed
    assert state(v) is MissionState.ACTIVE
    v.arm(b.now)
    b.run(0.1)
    assert b.leg().seq == 1
    v.start_mission(b.now)  # already running: nothing changes
    b.run(0.1)
    assert b.leg().seq == 1 and v.armed


def test_start_mission_at_a_first_item() -> None:
    b = Bench(SQUARE)
    v = b.vehicle
    v.arm(b.now)
    v.start_mission(b.now, first_seq=2)
    b.run(0.1)
    assert b.leg().seq == 2
    v.start_mission(b.now, first_seq=3)  # in AUTO: a jump
    b.run(0.1)
    assert b.leg().seq == 3
    assert v.armed


def test_start_mission_refusals_change_nothing() -> None:
    b = Bench(mission())
    v = b.vehicle
    with pytest.raises(CommandRefusedError):
        v.start_mission(b.now, first_seq=1)  # a home-only mission has no item 1
    with pytest.raises(ModeRefusedError, match="No Mission"):
        v.start_mission(b.now)
    assert v.mode == ModeNumber.MANUAL
    b2 = Bench(SQUARE)
    with pytest.raises(CommandRefusedError):
        b2.vehicle.start_mission(b2.now, first_seq=9)
    assert b2.vehicle.mode == ModeNumber.MANUAL
    blind = Vehicle(MODEL, ORIGIN, mission=SQUARE)
    with pytest.raises(ModeRefusedError):
        blind.start_mission(0.0, first_seq=3)
    assert blind.mission_current_seq == 1  # the refused start did not keep its item


# -- parameters changed at run time ----------------------------------------------------------------


def test_apply_params_takes_up_tracker_and_mission_settings() -> None:
    b = Bench(SQUARE)
    v = b.vehicle
    b.auto()
    assert b.leg().speed_mps == 2.0
    v.params.update({"WP_SPEED": 1.2, "WP_RADIUS": 5.0, "TRK_GAIN": 4.0})
    b.run(0.1)
    assert b.leg().speed_mps == 2.0  # nothing changes until applied
    v.apply_params(b.now)
    assert v.now_s == b.now
    b.run(0.1)
    assert b.leg().speed_mps == 1.2
    assert v.tracker.leg is not None and v.tracker.leg.speed_mps == 1.2
    b.arrive(6.0, 0.0)  # 4 m short of item 1: within the new 5 m radius
    assert v.take_reached() == [1]
    tracker = v.tracker
    v.apply_params(b.now)  # nothing new: the tracker is kept
    assert v.tracker is tracker


def test_apply_params_keeps_a_commanded_speed() -> None:
    b = Bench(SQUARE)
    v = b.vehicle
    b.auto()
    v.set_speed(0.9, b.now)
    v.params.set("CRUISE_SPEED", 1.5)
    v.apply_params(b.now)
    b.run(0.1)
    assert b.leg().speed_mps == 0.9
    v.set_mode(ModeNumber.HOLD, b.now)  # the command ends: the new default applies
    v.set_mode(ModeNumber.AUTO, b.now)
    b.run(0.1)
    assert b.leg().speed_mps == 1.5
