"""The mission executor, driven by hand-made poses on a simulated clock.

"Arriving" is a teleport of the pose onto the destination; time is a number
the test moves on. Nothing here sleeps or reads a clock.
"""

from __future__ import annotations

import math
from collections import Counter

import pytest
from conftest import ORIGIN
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot.angles import wrap_pi
from autopilot.executor import (
    DriveTo,
    ExecutorConfig,
    ExecutorEvent,
    HoldAt,
    MissionExecutor,
    NavDirective,
)
from autopilot.geodesy import LocalFrame
from autopilot.mission import MavCmd, MavFrame, Mission, MissionItem, home_item
from autopilot.tracker import Pose2D

FRAME = LocalFrame(ORIGIN)
HOME = home_item(ORIGIN.lat_deg, ORIGIN.lon_deg, 0.0)
CONFIG = ExecutorConfig(accept_radius_m=2.0, speed_mps=2.0, lookahead_m=0.3)
POS = 1e-6  # metres: NED ↔ geodetic round trip


# -- mission builders ------------------------------------------------------------


def at(n: float, e: float) -> tuple[float, float]:
    lat, lon, _ = FRAME.to_geodetic(n, e, 0.0)
    return lat, lon


def wp(n: float, e: float, hold_s: float = 0.0, radius_m: float = 0.0) -> MissionItem:
    lat, lon = at(n, e)
    return MissionItem(command=MavCmd.NAV_WAYPOINT, param1=hold_s, param2=radius_m, x=lat, y=lon)


def positioned(command: int, n: float, e: float, p1: float = 0.0) -> MissionItem:
    lat, lon = at(n, e)
    return MissionItem(command=command, param1=p1, x=lat, y=lon)


def do(command: int, p1: float = 0.0, p2: float = 0.0) -> MissionItem:
    return MissionItem(command=command, frame=MavFrame.MISSION, param1=p1, param2=p2)


def speed(mps: float) -> MissionItem:
    return do(MavCmd.DO_CHANGE_SPEED, 1.0, mps)


def jump(target: int, repeat: int) -> MissionItem:
    return do(MavCmd.DO_JUMP, float(target), float(repeat))


RTL = do(MavCmd.NAV_RETURN_TO_LAUNCH)


def mission(*items: MissionItem) -> Mission:
    return Mission.from_items((HOME, *items))


def pose(n: float, e: float, yaw_rad: float = 0.0) -> Pose2D:
    return Pose2D(n_m=n, e_m=e, yaw_rad=yaw_rad)


# -- a small harness -------------------------------------------------------------


class Run:
    """An executor, a clock and the events seen so far."""

    def __init__(
        self,
        m: Mission,
        start: Pose2D | None = None,
        config: ExecutorConfig = CONFIG,
        home_ne: tuple[float, float] = (0.0, 0.0),
    ) -> None:
        self.ex = MissionExecutor(
            mission=m, frame=FRAME, config=config, home_n_m=home_ne[0], home_e_m=home_ne[1]
        )
        self.now = 0.0
        self.pose = start or pose(0.0, 0.0)
        self.events: list[ExecutorEvent] = []
        self.ex.start(self.now, self.pose)
        self._collect()

    def _collect(self) -> list[ExecutorEvent]:
        new = self.ex.take_events()
        self.events.extend(new)
        return new

    def update(self, dt: float = 0.1, p: Pose2D | None = None) -> NavDirective:
        self.now += dt
        if p is not None:
            self.pose = p
        d = self.ex.update(self.now, self.pose)
        self._collect()
        return d

    def directive(self) -> NavDirective:
        return self.ex.directive(self.pose)

    def arrive(self) -> NavDirective:
        """Teleport onto the active destination (facing along the leg) and update."""
        d = self.directive()
        assert isinstance(d, DriveTo), d
        yaw = math.atan2(d.dest_e_m - d.origin_e_m, d.dest_n_m - d.origin_n_m)
        return self.update(p=pose(d.dest_n_m, d.dest_e_m, yaw))

    def fly(self, max_steps: int = 10_000, dt: float = 0.1) -> None:
        """Teleport onto every destination and wait out every hold, to the end."""
        for _ in range(max_steps):
            if self.ex.finished:
                return
            if isinstance(self.directive(), DriveTo):
                self.arrive()
            else:
                self.update(dt)
        raise AssertionError("mission did not finish")

    def kinds(self, kind: str) -> list[ExecutorEvent]:
        return [e for e in self.events if e.kind == kind]

    def reached(self) -> Counter[int]:
        return Counter(e.seq for e in self.kinds(ExecutorEvent.REACHED))


def dest(d: NavDirective) -> tuple[float, float]:
    assert isinstance(d, DriveTo), d
    return d.dest_n_m, d.dest_e_m


# -- NAV_WAYPOINT: when is it reached? -----------------------------------------------


def test_first_leg_starts_from_the_vehicle() -> None:
    run = Run(mission(wp(10.0, 0.0)), start=pose(1.0, 2.0))
    d = run.directive()
    assert isinstance(d, DriveTo)
    assert d.seq == 1
    assert (d.origin_n_m, d.origin_e_m) == (1.0, 2.0)
    assert dest(d) == pytest.approx((10.0, 0.0), abs=POS)
    assert d.speed_mps == 2.0
    assert d.accept_radius_m == 2.0
    assert run.ex.current_seq == 1
    assert [e.kind for e in run.events] == [ExecutorEvent.STARTED]


def test_reached_within_the_default_acceptance_radius() -> None:
    # Beside the waypoint, facing away (no look-ahead help), short of the finish line.
    run = Run(mission(wp(10.0, 0.0), wp(10.0, 30.0)))
    run.update(p=pose(9.5, 2.1, math.pi))  # 2.16 m away
    assert run.ex.current_seq == 1
    run.update(p=pose(9.5, 1.4, math.pi))  # 1.49 m away
    assert run.ex.current_seq == 2
    assert run.reached() == {1: 1}


def test_param2_overrides_the_acceptance_radius() -> None:
    run = Run(mission(wp(10.0, 0.0, radius_m=1.0), wp(10.0, 30.0)))
    assert run.directive().accept_radius_m == 1.0  # type: ignore[union-attr]
    run.update(p=pose(9.5, 1.4, math.pi))  # inside the default 2 m, outside 1 m
    assert run.ex.current_seq == 1
    run.update(p=pose(9.5, 0.8, math.pi))  # 0.94 m
    assert run.ex.current_seq == 2


def test_param2_can_widen_the_radius() -> None:
    run = Run(mission(wp(10.0, 0.0, radius_m=5.0), wp(10.0, 30.0)))
    run.update(p=pose(6.0, 2.0, math.pi))  # 4.47 m
    assert run.ex.current_seq == 2


def test_reached_by_the_look_ahead_point() -> None:
    config = ExecutorConfig(accept_radius_m=0.5, lookahead_m=0.3)
    facing_away = Run(mission(wp(10.0, 0.0), wp(10.0, 30.0)), config=config)
    facing_away.update(p=pose(9.3, 0.0, math.pi))  # centre 0.7 m, look-ahead 1.0 m
    assert facing_away.ex.current_seq == 1
    facing = Run(mission(wp(10.0, 0.0), wp(10.0, 30.0)), config=config)
    facing.update(p=pose(9.3, 0.0, 0.0))  # centre 0.7 m, look-ahead 0.4 m
    assert facing.ex.current_seq == 2
    assert facing.reached() == {1: 1}


def test_reached_by_passing_the_finish_line() -> None:
    run = Run(mission(wp(10.0, 0.0), wp(10.0, 30.0)))
    run.update(p=pose(9.9, 3.0, 0.0))  # 3 m to the side, not yet past
    assert run.ex.current_seq == 1
    run.update(p=pose(10.1, 3.0, 0.0))  # past the line square to the leg at the waypoint
    assert run.ex.current_seq == 2


def test_finish_line_is_square_to_the_leg_from_the_previous_waypoint() -> None:
    # Second leg runs east from (10, 0) to (10, 20): its finish line is e = 20.
    run = Run(mission(wp(10.0, 0.0), wp(10.0, 20.0), wp(40.0, 20.0)))
    run.arrive()
    assert run.ex.current_seq == 2
    run.update(p=pose(14.0, 19.9, 0.0))
    assert run.ex.current_seq == 2
    run.update(p=pose(14.0, 20.1, 0.0))
    assert run.ex.current_seq == 3


def test_next_leg_starts_at_the_previous_waypoint() -> None:
    run = Run(mission(wp(10.0, 0.0), wp(10.0, 20.0)))
    run.update(p=pose(9.0, 0.5, 0.0))
    d = run.directive()
    assert isinstance(d, DriveTo)
    assert (d.origin_n_m, d.origin_e_m) == pytest.approx((10.0, 0.0), abs=POS)
    assert dest(d) == pytest.approx((10.0, 20.0), abs=POS)


def test_far_away_is_not_reached() -> None:
    run = Run(mission(wp(10.0, 0.0)))
    for _ in range(50):
        run.update(p=pose(0.0, 0.0))
    assert run.ex.current_seq == 1
    assert not run.kinds(ExecutorEvent.REACHED)


# -- hold times and pass-through ---------------------------------------------------


def test_hold_time_holds_then_continues() -> None:
    run = Run(mission(wp(10.0, 0.0, hold_s=3.0), wp(20.0, 0.0)))
    run.now = 100.0
    d = run.arrive()  # reached at t = 100.1
    assert run.reached() == {1: 1}
    assert isinstance(d, HoldAt)
    assert d.seq == 1
    assert (d.n_m, d.e_m) == pytest.approx((10.0, 0.0), abs=POS)
    while run.now < 103.0:
        d = run.update(0.1)
        assert isinstance(d, HoldAt), run.now
        assert run.ex.current_seq == 1
    d = run.update(0.2)  # 103.2 >= 100.1 + 3
    assert isinstance(d, DriveTo)
    assert d.seq == 2


def test_hold_is_counted_from_arrival_not_from_start() -> None:
    run = Run(mission(wp(10.0, 0.0, hold_s=2.0), wp(20.0, 0.0)))
    for _ in range(100):  # 10 s on the way
        run.update(0.1)
    run.arrive()
    run.update(1.5)
    assert run.ex.current_seq == 1
    run.update(0.6)
    assert run.ex.current_seq == 2


def test_pass_through_waypoints_and_the_last_one_stops() -> None:
    run = Run(mission(wp(10.0, 0.0), wp(10.0, 10.0), wp(0.0, 10.0)))
    first = run.directive()
    assert isinstance(first, DriveTo)
    assert first.stop_at_end is False
    assert first.next_bearing_rad == pytest.approx(math.pi / 2, abs=1e-6)  # east
    second = run.arrive()
    assert isinstance(second, DriveTo)
    assert second.seq == 2
    assert second.stop_at_end is False
    assert second.next_bearing_rad is not None
    assert abs(wrap_pi(second.next_bearing_rad - math.pi)) < 1e-6  # south
    last = run.arrive()
    assert isinstance(last, DriveTo)
    assert last.seq == 3
    assert last.stop_at_end is True
    assert last.next_bearing_rad is None


def test_a_waypoint_with_hold_time_stops() -> None:
    run = Run(mission(wp(10.0, 0.0, hold_s=1.0), wp(10.0, 10.0)))
    d = run.directive()
    assert isinstance(d, DriveTo)
    assert d.stop_at_end is True
    assert d.next_bearing_rad is None


def test_pass_through_looks_past_do_items_and_follows_jumps() -> None:
    run = Run(mission(wp(10.0, 0.0), wp(10.0, 10.0), speed(3.0), jump(1, 1)))
    assert run.directive().stop_at_end is False  # type: ignore[union-attr]
    d = run.arrive()  # to item 2, which jumps back to item 1 once
    assert isinstance(d, DriveTo)
    assert d.stop_at_end is False
    assert d.next_bearing_rad is not None
    assert abs(wrap_pi(d.next_bearing_rad + math.pi / 2)) < 1e-6  # west, back to item 1
    run.arrive()  # item 1 again
    last = run.arrive()  # item 2, jump used up: the end
    assert isinstance(last, DriveTo)
    assert last.seq == 2
    assert last.stop_at_end is True


def test_a_waypoint_before_rtl_stops() -> None:
    run = Run(mission(wp(10.0, 0.0), RTL))
    assert run.directive().stop_at_end is True  # type: ignore[union-attr]


# -- loiters, delays --------------------------------------------------------------


def test_loiter_time_holds_for_p1_seconds() -> None:
    run = Run(mission(positioned(MavCmd.NAV_LOITER_TIME, 10.0, 5.0, p1=5.0), wp(0.0, 0.0)))
    d = run.directive()
    assert isinstance(d, DriveTo)
    assert d.stop_at_end is True
    run.arrive()
    assert run.reached() == {1: 1}
    for _ in range(4):
        assert isinstance(run.update(1.0), HoldAt)
    assert isinstance(run.update(0.9), HoldAt)  # 4.9 s
    assert isinstance(run.update(0.2), DriveTo)  # 5.1 s
    assert run.ex.current_seq == 2


def test_loiter_unlim_never_completes() -> None:
    run = Run(mission(positioned(MavCmd.NAV_LOITER_UNLIM, 10.0, 5.0), wp(0.0, 0.0)))
    d = run.arrive()
    assert isinstance(d, HoldAt)
    for _ in range(1000):
        d = run.update(1000.0)
        assert isinstance(d, HoldAt)
        assert (d.n_m, d.e_m) == pytest.approx((10.0, 5.0), abs=POS)
    assert run.ex.current_seq == 1
    assert not run.ex.finished
    assert run.reached() == {1: 1}


def test_nav_delay_holds_where_it_starts() -> None:
    run = Run(mission(wp(10.0, 0.0), do(MavCmd.NAV_DELAY, 4.0), wp(20.0, 0.0)))
    run.arrive()
    assert run.ex.current_seq == 2
    d = run.directive()
    assert isinstance(d, HoldAt)
    assert (d.n_m, d.e_m) == pytest.approx((10.0, 0.0), abs=POS)
    for _ in range(3):
        assert isinstance(run.update(1.0), HoldAt)
    assert isinstance(run.update(0.9), HoldAt)  # 3.9 s
    assert isinstance(run.update(0.2), DriveTo)  # 4.1 s
    assert run.reached()[2] == 1


# -- RTL and DO_SET_HOME -----------------------------------------------------------


def test_rtl_drives_home_and_completes_on_arrival() -> None:
    run = Run(mission(wp(10.0, 10.0), RTL, wp(50.0, 50.0)), home_ne=(2.0, -3.0))
    d = run.arrive()
    assert isinstance(d, DriveTo)
    assert d.seq == 2
    assert dest(d) == (2.0, -3.0)
    assert (d.origin_n_m, d.origin_e_m) == pytest.approx((10.0, 10.0), abs=POS)
    assert d.stop_at_end is True
    run.arrive()
    assert run.reached()[2] == 1
    assert run.ex.current_seq == 3  # RTL completes: the mission goes on


def test_rtl_goes_to_the_current_position_after_do_set_home_p1_1() -> None:
    # As in ArduPilot, the DO items after WP 2 run once WP 2 is reached, on the way to
    # the next nav item: DO_SET_HOME sets home where the vehicle reached WP 2.
    m = mission(wp(10.0, 0.0), wp(10.0, 20.0), do(MavCmd.DO_SET_HOME, 1.0), RTL)
    run = Run(m)
    run.arrive()  # at WP 1, WP 2 starts
    assert not run.kinds(ExecutorEvent.HOME)
    run.update(p=pose(10.5, 0.5))
    assert not run.kinds(ExecutorEvent.HOME)  # not while WP 2 is flown
    run.update(p=pose(10.0, 20.0))  # WP 2 reached: DO_SET_HOME runs here
    homes = run.kinds(ExecutorEvent.HOME)
    assert len(homes) == 1
    assert homes[0].seq == 3
    assert homes[0].value == (10.0, 20.0)
    assert (run.ex.home_n_m, run.ex.home_e_m) == (10.0, 20.0)
    d = run.directive()
    assert run.ex.current_seq == 4
    assert dest(d) == (10.0, 20.0)


def test_rtl_goes_to_the_item_position_after_do_set_home_p1_0() -> None:
    lat, lon = at(-15.0, 25.0)
    set_home = MissionItem(command=MavCmd.DO_SET_HOME, param1=0.0, x=lat, y=lon)
    run = Run(mission(set_home, wp(10.0, 0.0), RTL))
    d = run.arrive()
    assert isinstance(d, DriveTo)
    assert d.seq == 3
    assert dest(d) == pytest.approx((-15.0, 25.0), abs=POS)
    assert run.kinds(ExecutorEvent.HOME)[0].value == pytest.approx((-15.0, 25.0), abs=POS)


def test_rtl_without_set_home_goes_to_the_configured_home() -> None:
    run = Run(mission(wp(10.0, 0.0), RTL))
    assert dest(run.arrive()) == (0.0, 0.0)


# -- DO_CHANGE_SPEED -----------------------------------------------------------------


def test_do_change_speed_sets_the_speed_of_the_legs() -> None:
    run = Run(mission(wp(10.0, 0.0), speed(3.5), wp(20.0, 0.0)))
    assert run.ex.speed_mps == 2.0
    run.update()
    assert run.ex.speed_mps == 2.0  # not on the leg to WP 1: on the one after it
    d = run.arrive()
    assert run.ex.speed_mps == 3.5
    assert isinstance(d, DriveTo) and d.speed_mps == 3.5
    events = run.kinds(ExecutorEvent.SPEED)
    assert len(events) == 1
    assert events[0].seq == 2
    assert events[0].value == (3.5,)


def test_a_speed_above_the_frames_top_is_driven_and_announced_at_the_top() -> None:
    # Uploads refuse it; a mission that came another way must still not mean "flat out".
    config = ExecutorConfig(accept_radius_m=2.0, speed_mps=2.0, lookahead_m=0.3, speed_max_mps=2.5)
    run = Run(mission(wp(10.0, 0.0), speed(1e30), wp(20.0, 0.0)), config=config)
    d = run.arrive()
    assert run.ex.speed_mps == 2.5
    assert isinstance(d, DriveTo) and d.speed_mps == 2.5
    [event] = run.kinds(ExecutorEvent.SPEED)
    assert event.text == "speed: 2.5 m/s"


@pytest.mark.parametrize("no_change", [-1.0, 0.0, -5.0, math.nan])
def test_do_change_speed_minus_one_or_zero_means_no_change(no_change: float) -> None:
    run = Run(mission(speed(3.0), wp(10.0, 0.0), speed(no_change), wp(20.0, 0.0)))
    assert run.ex.speed_mps == 3.0
    run.update()
    run.arrive()
    d = run.update()
    assert run.ex.speed_mps == 3.0
    assert isinstance(d, DriveTo) and d.speed_mps == 3.0
    assert len(run.kinds(ExecutorEvent.SPEED)) == 1


def test_restart_from_one_resets_the_speed() -> None:
    run = Run(mission(wp(10.0, 0.0), speed(4.0), wp(20.0, 0.0)))
    run.arrive()
    assert run.ex.speed_mps == 4.0
    run.ex.start(run.now, run.pose)
    assert run.ex.speed_mps == 2.0


# -- DO_JUMP ------------------------------------------------------------------------


@pytest.mark.parametrize("repeat", [0, 1, 2, 5])
def test_do_jump_repeats_the_loop_exactly_n_extra_times(repeat: int) -> None:
    run = Run(mission(wp(10.0, 0.0), wp(10.0, 10.0), wp(0.0, 10.0), jump(1, repeat), wp(0, 20)))
    run.fly()
    assert run.reached() == {1: repeat + 1, 2: repeat + 1, 3: repeat + 1, 5: 1}
    assert len(run.kinds(ExecutorEvent.JUMP)) == repeat
    assert all(e.value == (1.0,) for e in run.kinds(ExecutorEvent.JUMP))
    assert run.kinds(ExecutorEvent.COMPLETE)


def test_do_jump_into_the_middle_of_the_mission() -> None:
    run = Run(mission(wp(10.0, 0.0), wp(10.0, 10.0), wp(0.0, 10.0), jump(2, 2)))
    run.fly()
    assert run.reached() == {1: 1, 2: 3, 3: 3}


def test_do_jump_minus_one_repeats_forever() -> None:
    run = Run(mission(wp(10.0, 0.0), wp(10.0, 10.0), jump(1, -1), wp(50.0, 50.0)))
    loops = 60
    for _ in range(2 * loops):
        run.arrive()
    assert not run.ex.finished
    reached = run.reached()
    assert reached[1] >= loops and reached[2] >= loops
    assert reached[4] == 0


def test_nested_jumps() -> None:
    # Inner loop 2-3 once extra per pass; outer loop back to 1 once extra.
    m = mission(wp(10.0, 0.0), wp(10.0, 10.0), wp(0.0, 10.0), jump(2, 1), jump(1, 1))
    run = Run(m)
    run.fly()
    # The inner counter is used up on the first pass (ArduPilot keeps it too).
    assert run.reached() == {1: 2, 2: 3, 3: 3}


def test_jump_counters_reset_on_restart_from_one() -> None:
    m = mission(wp(10.0, 0.0), wp(10.0, 10.0), jump(1, 2))
    run = Run(m)
    run.fly()
    first = run.reached()
    assert first == {1: 3, 2: 3}
    run.events.clear()
    run.ex.start(run.now, run.pose)  # seq 1: the beginning
    run.fly()
    assert run.reached() == first


def test_jump_counters_survive_a_restart_mid_mission() -> None:
    m = mission(wp(10.0, 0.0), wp(10.0, 10.0), jump(1, 1), wp(20.0, 20.0))
    run = Run(m)
    run.arrive()
    run.arrive()  # jump used: back at item 1
    assert run.ex.current_seq == 1
    run.ex.start(run.now, run.pose, seq=2)
    run.arrive()  # item 2 again; the jump is used up, so on to item 4
    assert run.ex.current_seq == 4


def test_jump_loop_without_nav_items_terminates() -> None:
    for m in (
        mission(speed(1.0), jump(1, -1)),
        mission(jump(1, -1)),  # a jump onto itself
        mission(speed(1.0), jump(1, 1_000_000)),
    ):
        run = Run(m)
        assert run.ex.finished
        assert run.kinds(ExecutorEvent.COMPLETE)


def test_jump_loop_without_nav_items_after_a_waypoint_terminates() -> None:
    run = Run(mission(wp(10.0, 0.0), speed(1.5), jump(2, -1)))
    run.arrive()
    assert run.ex.finished
    assert run.kinds(ExecutorEvent.COMPLETE)
    assert run.reached() == {1: 1}
    assert isinstance(run.update(), HoldAt)


# -- conditions -----------------------------------------------------------------------


def test_condition_delay_delays_the_do_items_after_it_while_driving_on() -> None:
    m = mission(do(MavCmd.CONDITION_DELAY, 5.0), speed(3.0), wp(100.0, 0.0))
    run = Run(m)
    run.update(0.0)  # t = 0: the condition started with the mission
    for _ in range(49):  # up to t = 4.9
        d = run.update(0.1)
        assert isinstance(d, DriveTo) and d.seq == 3
        assert run.ex.speed_mps == 2.0, run.now
    run.update(0.15)  # t = 5.05
    assert run.ex.speed_mps == 3.0
    assert run.ex.current_seq == 3


def test_do_items_pending_behind_a_condition_are_dropped_when_the_leg_ends() -> None:
    # ArduPilot stops the do command in progress when it moves to the next nav item.
    m = mission(do(MavCmd.CONDITION_DELAY, 60.0), speed(3.0), wp(10.0, 0.0), wp(20.0, 0.0))
    run = Run(m)
    run.update()
    assert run.ex.speed_mps == 2.0
    d = run.arrive()
    assert run.ex.speed_mps == 2.0
    assert not run.kinds(ExecutorEvent.SPEED)
    assert isinstance(d, DriveTo) and d.seq == 4 and d.speed_mps == 2.0


def test_condition_distance_waits_for_the_distance_to_the_nav_target() -> None:
    m = mission(do(MavCmd.CONDITION_DISTANCE, 5.0), speed(3.0), wp(20.0, 0.0), wp(40.0, 0.0))
    run = Run(m)
    for n in (0.0, 5.0, 10.0, 14.9):
        run.update(p=pose(n, 0.0))
        assert run.ex.speed_mps == 2.0, n
    run.update(p=pose(15.5, 0.0))  # 4.5 m to go
    assert run.ex.speed_mps == 3.0
    assert run.ex.current_seq == 3


def test_a_condition_blocks_only_the_items_after_it() -> None:
    m = mission(speed(2.5), do(MavCmd.CONDITION_DELAY, 10.0), speed(4.0), wp(100.0, 0.0))
    run = Run(m)
    run.update()
    assert run.ex.speed_mps == 2.5
    run.update(10.0)
    assert run.ex.speed_mps == 4.0


# -- start, home, unknown commands, the end ----------------------------------------


def test_do_items_before_the_first_nav_item_run_at_start() -> None:
    lat, lon = at(5.0, 5.0)
    m = mission(speed(3.0), MissionItem(command=MavCmd.DO_SET_HOME, x=lat, y=lon), wp(10.0, 0.0))
    run = Run(m)
    assert run.ex.speed_mps == 3.0
    assert (run.ex.home_n_m, run.ex.home_e_m) == pytest.approx((5.0, 5.0), abs=POS)
    assert [(e.kind, e.text) for e in run.events] == [
        (ExecutorEvent.NOTE, "Mission: 1 ChangeSpeed"),
        (ExecutorEvent.SPEED, "speed: 3.0 m/s"),
        (ExecutorEvent.NOTE, "Mission: 2 SetHome"),
        (ExecutorEvent.HOME, ""),
        (ExecutorEvent.STARTED, "Mission: 3 WP"),
    ]
    assert run.ex.current_seq == 3


def test_unknown_nav_command_is_skipped_and_the_mission_goes_on() -> None:
    m = mission(
        positioned(MavCmd.NAV_LOITER_TURNS, 5.0, 5.0, p1=2.0),
        do(21),  # NAV_LAND
        wp(10.0, 0.0),
        do(94),  # an unassigned nav number
    )
    run = Run(m)
    skipped = run.kinds(ExecutorEvent.SKIPPED)
    assert [e.seq for e in skipped] == [1, 2]
    assert all("skipped" in e.text for e in skipped)
    assert run.ex.current_seq == 3
    run.arrive()
    assert [e.seq for e in run.kinds(ExecutorEvent.SKIPPED)] == [1, 2, 4]
    assert run.ex.finished
    assert run.kinds(ExecutorEvent.COMPLETE)


@pytest.mark.parametrize(
    "command", [MavCmd.DO_SET_SERVO, MavCmd.DO_SET_RELAY, MavCmd.CONDITION_YAW, 31000, 200]
)
def test_unknown_do_command_is_skipped_and_the_mission_goes_on(command: int) -> None:
    run = Run(mission(wp(10.0, 0.0), do(command), speed(3.0), wp(20.0, 0.0)))
    run.arrive()
    skipped = run.kinds(ExecutorEvent.SKIPPED)
    assert [e.seq for e in skipped] == [2]
    assert run.ex.speed_mps == 3.0  # the item after it ran
    run.fly()
    assert run.reached() == {1: 1, 4: 1}


def test_unknown_do_command_before_the_first_nav_item_is_skipped() -> None:
    run = Run(mission(do(MavCmd.DO_SET_SERVO, 5.0, 1500.0), wp(10.0, 0.0)))
    assert [e.seq for e in run.kinds(ExecutorEvent.SKIPPED)] == [1]
    assert run.ex.current_seq == 2


def test_item_zero_is_never_executed() -> None:
    # Whatever sits in the home slot is only a description of home.
    not_home = MissionItem(
        command=MavCmd.DO_CHANGE_SPEED, frame=MavFrame.GLOBAL, param1=1.0, param2=9.0
    )
    m = Mission.from_items((not_home, wp(10.0, 0.0)))
    for seq in (0, 1, -3):
        run = Run(m)
        run.ex.start(0.0, pose(0.0, 0.0), seq=seq)
        assert run.ex.speed_mps == 2.0
        assert run.ex.current_seq == 1


def test_home_waypoint_is_not_flown() -> None:
    lat, lon = at(30.0, 30.0)
    m = Mission.from_items((home_item(lat, lon, 0.0), wp(10.0, 0.0)))
    run = Run(m)
    assert dest(run.directive()) == pytest.approx((10.0, 0.0), abs=POS)
    run.fly()
    assert run.reached() == {1: 1}


def test_jump_to_item_zero_is_refused_at_run_time() -> None:
    # Mission.from_items refuses it; an executor handed one still never runs home.
    m = Mission((HOME, wp(10.0, 0.0), jump(0, 3), wp(20.0, 0.0)))
    run = Run(m)
    run.fly()
    assert run.reached() == {1: 1, 3: 1}
    assert [e.seq for e in run.kinds(ExecutorEvent.SKIPPED)] == [2]


@pytest.mark.parametrize(
    "m",
    [
        Mission(),
        Mission.from_items([HOME]),
        mission(speed(3.0)),
        mission(speed(3.0), do(MavCmd.DO_SET_SERVO)),
    ],
    ids=["empty", "home-only", "do-only", "do-and-unknown"],
)
def test_nav_less_mission_finishes_at_once(m: Mission) -> None:
    run = Run(m)
    assert run.ex.finished
    assert run.events[-1].kind == ExecutorEvent.COMPLETE
    assert run.events[-1].text == "Mission Complete"
    assert run.ex.current_seq == 0
    d = run.update(p=pose(3.0, 4.0))
    assert isinstance(d, HoldAt)
    assert (d.n_m, d.e_m) == (3.0, 4.0)


def test_completion_is_reported_once_and_the_vehicle_holds() -> None:
    run = Run(mission(wp(10.0, 0.0)))
    run.arrive()
    assert run.ex.finished
    for _ in range(20):
        assert isinstance(run.update(), HoldAt)
    assert len(run.kinds(ExecutorEvent.COMPLETE)) == 1
    assert run.reached() == {1: 1}


def test_events_are_taken_once() -> None:
    ex = MissionExecutor(mission=mission(wp(10.0, 0.0)), frame=FRAME)
    ex.start(0.0, pose(0.0, 0.0))
    assert [e.kind for e in ex.take_events()] == [ExecutorEvent.STARTED]
    assert ex.take_events() == []


def test_update_before_start_holds() -> None:
    ex = MissionExecutor(mission=mission(wp(10.0, 0.0)), frame=FRAME)
    assert isinstance(ex.update(0.0, pose(1.0, 1.0)), HoldAt)
    assert ex.current_seq == 0


def test_restart_at_a_later_item() -> None:
    run = Run(mission(wp(10.0, 0.0), wp(20.0, 0.0), wp(30.0, 0.0)))
    run.ex.start(5.0, pose(1.0, 1.0), seq=3)
    d = run.directive()
    assert isinstance(d, DriveTo)
    assert d.seq == 3
    assert (d.origin_n_m, d.origin_e_m) == (1.0, 1.0)


def test_square_mission_end_to_end() -> None:
    m = mission(
        speed(1.5),
        wp(20.0, 0.0),
        wp(20.0, 20.0, hold_s=2.0),
        wp(0.0, 20.0),
        do(MavCmd.DO_SET_SERVO, 1.0, 1500.0),
        RTL,
    )
    run = Run(m)
    run.fly()
    assert run.reached() == {2: 1, 3: 1, 4: 1, 6: 1}
    kinds = [e.kind for e in run.events]
    assert kinds.count(ExecutorEvent.COMPLETE) == 1
    assert kinds[-1] == ExecutorEvent.COMPLETE
    assert (run.pose.n_m, run.pose.e_m) == pytest.approx((0.0, 0.0), abs=POS)


# -- never a crash, never a hang ---------------------------------------------------------

_COMMANDS = [
    MavCmd.NAV_WAYPOINT,
    MavCmd.NAV_LOITER_UNLIM,
    MavCmd.NAV_LOITER_TURNS,
    MavCmd.NAV_LOITER_TIME,
    MavCmd.NAV_RETURN_TO_LAUNCH,
    MavCmd.NAV_DELAY,
    MavCmd.CONDITION_DELAY,
    MavCmd.CONDITION_DISTANCE,
    MavCmd.CONDITION_YAW,
    MavCmd.DO_SET_MODE,
    MavCmd.DO_JUMP,
    MavCmd.DO_CHANGE_SPEED,
    MavCmd.DO_SET_HOME,
    MavCmd.DO_SET_SERVO,
    21,
    31000,
]


@st.composite
def random_mission(draw: st.DrawFn) -> Mission:
    count = draw(st.integers(0, 10))
    items = [HOME]
    for _ in range(count):
        command = draw(st.sampled_from(_COMMANDS))
        n = draw(st.floats(-50.0, 50.0))
        e = draw(st.floats(-50.0, 50.0))
        lat, lon = at(n, e)
        if command == MavCmd.DO_JUMP:
            p1 = float(draw(st.integers(1, count)))
            p2 = float(draw(st.integers(-1, 3)))
        else:
            p1 = draw(st.floats(0.0, 5.0))
            p2 = draw(st.floats(-1.0, 5.0))
        items.append(MissionItem(command=command, param1=p1, param2=p2, x=lat, y=lon))
    return Mission.from_items(items)


@pytest.mark.slow
@settings(max_examples=150, deadline=None)
@given(m=random_mission(), wander=st.lists(st.tuples(st.floats(-60, 60), st.floats(-60, 60))))
def test_any_mission_runs_without_crashing(m: Mission, wander: list[tuple[float, float]]) -> None:
    run = Run(m)
    for n, e in wander:  # drive about anywhere, then try to fly it out
        d = run.update(0.5, pose(n, e, 0.3))
        assert isinstance(d, DriveTo | HoldAt)
    for _ in range(300):
        if run.ex.finished:
            break
        d = run.directive()
        if isinstance(d, DriveTo):
            assert all(
                math.isfinite(v) for v in (d.dest_n_m, d.dest_e_m, d.origin_n_m, d.speed_mps)
            )
            run.arrive()
        else:
            run.update(1.0)
    loitering = m.items[run.ex.current_seq].command == MavCmd.NAV_LOITER_UNLIM if m.items else False
    forever = any(i.command == MavCmd.DO_JUMP and i.param2 < 0 for i in m.items)
    assert run.ex.finished or loitering or forever
    if run.ex.finished:
        assert run.events[-1].kind == ExecutorEvent.COMPLETE


# -- ArduPilot's texts -------------------------------------------------------------------


def test_texts_are_ardupilots_in_its_order() -> None:
    # The sequence ArduPilot Rover 4.7's SITL says for this mission (measured on it):
    # each item is named as it starts, the speed change and the delay run once WP 1 is
    # reached, and the end is "Mission Complete".
    m = mission(
        wp(15.0, 0.0),
        speed(1.5),
        MissionItem(command=MavCmd.NAV_DELAY, param1=1.0, param2=-1, param3=-1, param4=-1),
        wp(15.0, 15.0),
        positioned(MavCmd.NAV_LOITER_TIME, 15.0, 15.0, p1=2.0),
        wp(0.0, 15.0),
        RTL,
    )
    run = Run(m)
    run.fly()
    texts = [e.text for e in run.events if e.text]
    assert texts == [
        "Mission: 1 WP",
        "Reached waypoint #1",
        "Mission: 2 ChangeSpeed",
        "speed: 1.5 m/s",
        "Mission: 3 Delay",
        "Delaying 1 sec",
        "Mission: 4 WP",
        "Reached waypoint #4",
        "Mission: 5 LoitTime",
        "Reached waypoint #5. Loiter for 2 seconds",
        "Finished active loiter",
        "Mission: 6 WP",
        "Reached waypoint #6",
        "Mission: 7 RTL",
        "Reached destination",
        "Mission Complete",
    ]
    assert [e.warning for e in run.events if e.text == "Finished active loiter"] == [True]
    # The delay's end is reported (MISSION_ITEM_REACHED) without a text.
    assert run.reached()[3] == 1


def test_a_waypoint_with_a_hold_time_says_how_long_it_waits() -> None:
    run = Run(mission(wp(10.0, 0.0, hold_s=3.0), wp(20.0, 0.0)))
    run.arrive()
    assert "Reached waypoint #1. Loiter for 3 seconds" in [e.text for e in run.events]
