"""Tests of autopilot.tracker: the look-ahead law in closed loop, its outputs, its checks.

The closed-loop tests drive the tracker on the simulator's own ground-truth
kinematics (``sitl.physics.Kinematics``: first-order actuator lag, steering
rate limit) through the frame's real mixer, at 50 Hz, from a seeded generator.
Leg switching in the multi-leg runs copies the executor's arrival rule (the
centre or the look-ahead point within the acceptance radius, or the finish
line through the destination crossed) so the tracker is tested on its own.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
import pytest

from autopilot.parameters import default_store
from autopilot.seed import run_seed
from autopilot.tracker import (
    Leg,
    LookAheadTracker,
    Pose2D,
    TrackerConfig,
    TrackerOutput,
    _shape,
    plan_corner,
)
from autopilot.vehicle_model import Ackermann, DifferentialDrive, VehicleModel
from sitl.physics import Kinematics, PhysicsConfig

DT_S = 0.02
ROUNDING = 1e-12
FRAMES: dict[str, VehicleModel] = {"differential": DifferentialDrive(), "ackermann": Ackermann()}


@dataclass(frozen=True, slots=True, kw_only=True)
class Step:
    time_s: float
    leg_index: int
    pose: Pose2D
    out: TrackerOutput


def _pose(k: Kinematics) -> Pose2D:
    return Pose2D(n_m=k.n_m, e_m=k.e_m, yaw_rad=k.yaw_rad, speed_mps=k.speed_mps)


def _lookahead(pose: Pose2D, h: float) -> tuple[float, float]:
    return pose.n_m + h * math.cos(pose.yaw_rad), pose.e_m + h * math.sin(pose.yaw_rad)


def _arrived(leg: Leg, pose: Pose2D, radius_m: float, h: float) -> bool:
    """The executor's waypoint arrival test (autopilot.executor.MissionExecutor._arrived)."""
    tn, te = leg.dest_n_m, leg.dest_e_m
    hn, he = _lookahead(pose, h)
    if math.hypot(tn - pose.n_m, te - pose.e_m) <= radius_m:
        return True
    if math.hypot(tn - hn, te - he) <= radius_m:
        return True
    dn, de = tn - leg.origin_n_m, te - leg.origin_e_m
    length = math.hypot(dn, de)
    along = ((pose.n_m - leg.origin_n_m) * dn + (pose.e_m - leg.origin_e_m) * de) / length
    return along >= length


def _drive(
    model: VehicleModel,
    legs: list[Leg],
    *,
    n_m: float,
    e_m: float,
    yaw_rad: float,
    duration_s: float,
    config: TrackerConfig | None = None,
    accept_radius_m: float = 2.0,
) -> list[Step]:
    """Closed loop: tracker → mixer → simulated kinematics, one leg after the other."""
    k = Kinematics(
        model, PhysicsConfig(), np.random.default_rng(0), n_m=n_m, e_m=e_m, yaw_rad=yaw_rad
    )
    tracker = LookAheadTracker(model, config)
    h = tracker.config.lookahead_m
    index = 0
    tracker.set_leg(legs[0], _pose(k))
    steps: list[Step] = []
    for i in range(round(duration_s / DT_S)):
        now = i * DT_S
        pose = _pose(k)
        if index + 1 < len(legs) and _arrived(legs[index], pose, accept_radius_m, h):
            index += 1
            tracker.set_leg(legs[index], pose)
        out = tracker.update(pose, DT_S)
        steps.append(Step(time_s=now, leg_index=index, pose=pose, out=out))
        k.apply(model.mix(out.speed_mps, out.yaw_rate_radps, now))
        k.step(DT_S)
    return steps


def _assert_within_limits(model: VehicleModel, out: TrackerOutput) -> None:
    v, w = out.speed_mps, out.yaw_rate_radps
    assert abs(v) <= model.speed_max_mps * (1.0 + ROUNDING)
    assert abs(w) <= model.turn_rate_max_radps * (1.0 + ROUNDING)
    if isinstance(model, DifferentialDrive):
        for wheel in model.wheel_speeds(v, w):
            assert abs(wheel) <= model.wheel_speed_max_mps * (1.0 + ROUNDING)
        assert v >= 0.0  # never reverses: it pivots instead
    else:
        assert abs(w) <= model.curvature_max_per_m * abs(v) * (1.0 + ROUNDING)
        assert v >= 0.0 or out.maneuvering  # reverses only to get out of a turning circle


def _straight_leg(origin: tuple[float, float], bearing_rad: float, length_m: float) -> Leg:
    return Leg(
        origin_n_m=origin[0],
        origin_e_m=origin[1],
        dest_n_m=origin[0] + length_m * math.cos(bearing_rad),
        dest_e_m=origin[1] + length_m * math.sin(bearing_rad),
        speed_mps=2.0,
    )


def _settle_time_s(steps: list[Step], ok: list[bool]) -> float | None:
    """The time from which ``ok`` holds to the end of the run (None if it fails at the end)."""
    settled: float | None = None
    for step, good in zip(steps, ok, strict=True):
        if not good:
            settled = None
        elif settled is None:
            settled = step.time_s
    return settled


# -- straight legs -----------------------------------------------------------------------

LEG_ORIGIN = (3.0, -4.0)
BEARINGS = [0.0, math.radians(37.0), math.radians(-150.0)]

# Started on the line, the vehicle stays on it: the only cross-track error left is
# floating-point rounding (measured ≤ 4e-14 m RMS for both frames). The bound is not
# 3× that, which would test libm's last bits, but it is seven orders of magnitude
# below the 0.02 m specification: any steady-state or limit-cycle error breaks it.
ON_LINE_XTRACK_RMS_M = 1e-9


@pytest.mark.parametrize("bearing", BEARINGS)
@pytest.mark.parametrize("frame", FRAMES)
def test_straight_leg_from_rest_on_the_line(frame: str, bearing: float) -> None:
    model = FRAMES[frame]
    leg = _straight_leg(LEG_ORIGIN, bearing, 60.0)
    steps = _drive(model, [leg], n_m=3.0, e_m=-4.0, yaw_rad=bearing, duration_s=40.0)
    middle = [s.out.xtrack_m for s in steps if 10.0 <= s.out.along_m <= 55.0]
    assert len(middle) > 1000  # 45 m at 2 m/s, sampled at 50 Hz
    rms = math.sqrt(sum(x * x for x in middle) / len(middle))
    assert rms <= ON_LINE_XTRACK_RMS_M <= 0.02
    for s in steps:
        _assert_within_limits(model, s.out)
    # It drives the leg at the leg's speed and stops on its end. The look-ahead point
    # overshoots by 5 cm: the drive lags its command and the law does not reverse.
    assert max(s.pose.speed_mps for s in steps) == pytest.approx(2.0, abs=0.1)
    final = steps[-1]
    assert abs(final.pose.speed_mps) < 1e-3
    hn, he = _lookahead(final.pose, 0.3)
    assert math.hypot(hn - leg.dest_n_m, he - leg.dest_e_m) < 0.1


@pytest.mark.parametrize("frame", FRAMES)
def test_reference_ramps_within_the_acceleration_limit(frame: str) -> None:
    model = FRAMES[frame]
    leg = _straight_leg(LEG_ORIGIN, BEARINGS[1], 60.0)
    steps = _drive(model, [leg], n_m=3.0, e_m=-4.0, yaw_rad=BEARINGS[1], duration_s=40.0)
    accel = TrackerConfig().accel_max_mps2
    refs = [(s.out.ref_n_m, s.out.ref_e_m) for s in steps]
    remaining = [math.dist(r, (leg.dest_n_m, leg.dest_e_m)) for r in refs]
    speeds = [math.dist(a, b) / DT_S for a, b in itertools.pairwise(refs)]
    assert max(speeds) <= 2.0 + 1e-9
    for i, speed in enumerate(speeds):
        # It can always stop on the end point: v ≤ √(2·a·r).
        assert speed <= math.sqrt(2.0 * accel * remaining[i]) + 1e-9
    for i in range(len(speeds) - 1):
        change = speeds[i + 1] - speeds[i]
        assert change <= accel * DT_S + 1e-9
        if remaining[i + 2] > 0.05:
            # Braking follows that stopping curve, whose discrete steps exceed a by a few
            # per cent only in the last centimetres.
            assert -change <= 1.05 * accel * DT_S
    assert refs[-1] == pytest.approx((leg.dest_n_m, leg.dest_e_m), abs=1e-9)


@pytest.mark.slow
@pytest.mark.parametrize("heading_error_deg", [30.0, -30.0])
@pytest.mark.parametrize("offset_m", [2.0, -2.0])
@pytest.mark.parametrize("frame", FRAMES)
def test_converges_from_2m_off_the_line_with_30deg_heading_error(
    frame: str, offset_m: float, heading_error_deg: float
) -> None:
    model = FRAMES[frame]
    bearing = BEARINGS[1]
    leg = _straight_leg(LEG_ORIGIN, bearing, 60.0)
    # offset_m to the right of the direction of travel (right of bearing ψ is ψ + 90°).
    n0 = LEG_ORIGIN[0] + offset_m * math.cos(bearing + math.pi / 2)
    e0 = LEG_ORIGIN[1] + offset_m * math.sin(bearing + math.pi / 2)
    yaw0 = bearing + math.radians(heading_error_deg)
    steps = _drive(model, [leg], n_m=n0, e_m=e0, yaw_rad=yaw0, duration_s=40.0)
    assert steps[0].out.xtrack_m == pytest.approx(offset_m)
    for s in steps:
        _assert_within_limits(model, s.out)
    after = [s.out.xtrack_m for s in steps if s.out.along_m >= 20.0]
    assert len(after) > 500
    assert max(abs(x) for x in after) < 0.05
    assert steps[-1].out.wp_dist_m < 0.35


# -- the seed report's case ----------------------------------------------------------------


def test_default_tracker_converges_where_seed_two_points_does_not() -> None:
    # The seed's θ is from its x axis, counter-clockwise; relabelling x → north and
    # y → east gives the same numbers here: start (5, 5) heading 0, goal (1, 4).
    assert run_seed((5, 5, 0), (1, 4, 0), segments=2).converged is False

    model = DifferentialDrive()
    leg = Leg(
        origin_n_m=5.0,
        origin_e_m=5.0,
        dest_n_m=1.0,
        dest_e_m=4.0,
        speed_mps=default_store()["CRUISE_SPEED"],
    )
    steps = _drive(model, [leg], n_m=5.0, e_m=5.0, yaw_rad=0.0, duration_s=60.0)
    for s in steps:
        assert abs(s.out.speed_mps) <= model.speed_max_mps * (1.0 + ROUNDING)
        assert abs(s.out.yaw_rate_radps) <= model.turn_rate_max_radps * (1.0 + ROUNDING)
        _assert_within_limits(model, s.out)

    def at_goal(pose: Pose2D) -> bool:
        hn, he = _lookahead(pose, 0.3)
        near = min(math.hypot(hn - 1.0, he - 4.0), math.hypot(pose.n_m - 1.0, pose.e_m - 4.0))
        return near < 0.1 and abs(pose.speed_mps) < 0.01

    settled = _settle_time_s(steps, [at_goal(s.pose) for s in steps])
    assert settled is not None and settled < 60.0
    final = steps[-1].pose
    assert at_goal(final) and abs(final.speed_mps) < 1e-6


# -- Ackermann: goals it cannot turn onto directly ------------------------------------------

ACKERMANN = Ackermann()
# Relative to the start pose (0, 0) heading north; R = L / tan(30°) = 0.87 m.
GOALS_INSIDE_A_TURNING_CIRCLE = [(0.5, 1.0), (0.5, -1.0), (0.0, 0.8), (-0.3, -0.9), (0.3, 0.6)]
# Behind and beside: outside both circles but only reached after more than a half turn.
GOALS_BEHIND = [(-1.0, 0.5), (-1.0, -0.5)]


def _goal_run(goal: tuple[float, float], allow_reverse: bool, duration_s: float) -> list[Step]:
    leg = Leg(origin_n_m=0.0, origin_e_m=0.0, dest_n_m=goal[0], dest_e_m=goal[1], speed_mps=2.0)
    config = TrackerConfig(allow_reverse=allow_reverse)
    return _drive(
        ACKERMANN, [leg], n_m=0.0, e_m=0.0, yaw_rad=0.0, duration_s=duration_s, config=config
    )


def _lookahead_error_m(step: Step, goal: tuple[float, float]) -> float:
    hn, he = _lookahead(step.pose, 0.3)
    return math.hypot(hn - goal[0], he - goal[1])


@pytest.mark.parametrize("allow_reverse", [True, False])
@pytest.mark.parametrize("goal", GOALS_INSIDE_A_TURNING_CIRCLE + GOALS_BEHIND)
def test_ackermann_reaches_goals_inside_its_turning_circle(
    goal: tuple[float, float], allow_reverse: bool
) -> None:
    radius = ACKERMANN.min_turn_radius_m
    centre_dist = math.hypot(goal[0], abs(goal[1]) - radius)
    assert (centre_dist < radius) == (goal in GOALS_INSIDE_A_TURNING_CIRCLE)

    steps = _goal_run(goal, allow_reverse, duration_s=30.0)
    for s in steps:
        _assert_within_limits(ACKERMANN, s.out)
        if not allow_reverse:
            assert s.out.speed_mps >= 0.0
    # Reached and at rest within 30 s, and staying there: no endless orbit.
    tail = steps[-50:]
    assert all(_lookahead_error_m(s, goal) < 0.1 for s in tail)
    assert all(abs(s.pose.speed_mps) < 1e-3 for s in tail)
    ok = [_lookahead_error_m(s, goal) < 0.1 and abs(s.pose.speed_mps) < 0.01 for s in steps]
    settled = _settle_time_s(steps, ok)
    assert settled is not None and settled < 29.0


def test_ackermann_backs_up_when_allowed_and_that_is_quicker() -> None:
    goal = (0.5, 1.0)
    backing = _goal_run(goal, True, 30.0)
    forward_only = _goal_run(goal, False, 30.0)
    assert min(s.out.speed_mps for s in backing) < 0.0
    assert min(s.out.speed_mps for s in forward_only) >= 0.0
    assert any(s.out.maneuvering for s in forward_only)  # drives out of the circle first

    def settle(steps: list[Step]) -> float:
        ok = [_lookahead_error_m(s, goal) < 0.1 and abs(s.pose.speed_mps) < 0.01 for s in steps]
        t = _settle_time_s(steps, ok)
        assert t is not None
        return t

    assert settle(backing) < settle(forward_only)


@pytest.mark.slow
@pytest.mark.parametrize("allow_reverse", [True, False])
def test_ackermann_comes_to_rest_near_any_close_goal(allow_reverse: bool) -> None:
    # A grid around the vehicle: wherever the goal, it ends at rest on it (no orbit).
    # Beside the look-ahead point a car cannot close the last few centimetres without a
    # manoeuvre, so the tracker accepts 0.1·R + 0.05 m there (0.14 m for this frame).
    offsets = [-1.5, -0.75, 0.0, 0.75, 1.5]
    for gn in offsets:
        for ge in offsets:
            if gn == ge == 0.0:
                continue
            goal = (gn, ge)
            steps = _goal_run(goal, allow_reverse, duration_s=30.0)
            tail = steps[-50:]
            assert all(abs(s.pose.speed_mps) < 1e-3 for s in tail), goal
            assert _lookahead_error_m(tail[-1], goal) < 0.15, goal


@pytest.mark.parametrize("frame", FRAMES)
@pytest.mark.parametrize("side_m", [0.0, 1e-9, -1e-9])
def test_goal_dead_astern_is_reached(frame: str, side_m: float) -> None:
    # Dead astern the law's turn rate is zero: without a tie-break a vehicle that does
    # not reverse would sit still for ever (it did, before the fix in the tracker).
    model = FRAMES[frame]
    goal = (-3.0, side_m)
    leg = Leg(origin_n_m=0.0, origin_e_m=0.0, dest_n_m=goal[0], dest_e_m=goal[1], speed_mps=2.0)
    steps = _drive(model, [leg], n_m=0.0, e_m=0.0, yaw_rad=0.0, duration_s=20.0)
    for s in steps:
        _assert_within_limits(model, s.out)
    assert _lookahead_error_m(steps[-1], goal) < 0.1
    assert abs(steps[-1].pose.speed_mps) < 1e-3


# -- a hairpin ---------------------------------------------------------------------------------


def _route(waypoints: list[tuple[float, float]], speed_mps: float) -> list[Leg]:
    """Pass-through legs through the waypoints, stopping at the last (as the executor does)."""
    legs = []
    for i in range(1, len(waypoints)):
        (on, oe), (dn, de) = waypoints[i - 1], waypoints[i]
        last = i == len(waypoints) - 1
        following = None if last else waypoints[i + 1]
        legs.append(
            Leg(
                origin_n_m=on,
                origin_e_m=oe,
                dest_n_m=dn,
                dest_e_m=de,
                speed_mps=speed_mps,
                stop_at_end=last,
                next_bearing_rad=(
                    None if following is None else math.atan2(following[1] - de, following[0] - dn)
                ),
            )
        )
    return legs


@pytest.mark.parametrize("accept_radius_m", [default_store()["WP_RADIUS"], 0.5])
@pytest.mark.parametrize("side_m", [1.0, -1.0])
def test_ackermann_hairpin_returns_onto_the_parallel_leg(
    side_m: float, accept_radius_m: float
) -> None:
    # Out 20 m north, 1 m across, back 20 m south: a 180° turn on a 1 m spacing, tighter
    # than the frame's 1.73 m turning diameter.
    waypoints = [(0.0, 0.0), (20.0, 0.0), (20.0, side_m), (0.0, side_m)]
    legs = _route(waypoints, 2.0)
    steps = _drive(
        ACKERMANN,
        legs,
        n_m=0.0,
        e_m=0.0,
        yaw_rad=0.0,
        duration_s=40.0,
        accept_radius_m=accept_radius_m,
    )
    for s in steps:
        _assert_within_limits(ACKERMANN, s.out)
    back = [s for s in steps if s.leg_index == 2]
    assert back, "never reached the return leg"
    settled = [s.out.xtrack_m for s in back if s.out.along_m >= 8.0]
    assert len(settled) > 200
    assert max(abs(x) for x in settled) < 0.05
    final = steps[-1]
    assert abs(final.pose.speed_mps) < 1e-3
    assert math.hypot(final.pose.n_m - 0.0, final.pose.e_m - side_m) < 0.35


# -- outputs of one step -----------------------------------------------------------------------


def _one_step(leg: Leg, pose: Pose2D) -> TrackerOutput:
    tracker = LookAheadTracker(DifferentialDrive())
    tracker.set_leg(leg, pose)
    return tracker.update(pose, DT_S)


def test_outputs_for_a_northward_leg() -> None:
    leg = Leg(origin_n_m=0.0, origin_e_m=0.0, dest_n_m=10.0, dest_e_m=0.0, speed_mps=2.0)
    out = _one_step(leg, Pose2D(n_m=3.0, e_m=2.0, yaw_rad=0.0))
    assert out.xtrack_m == pytest.approx(2.0)  # east of a northward leg: to its right
    assert out.along_m == pytest.approx(3.0)
    assert out.wp_dist_m == pytest.approx(math.hypot(7.0, 2.0))
    assert out.leg_bearing_rad == pytest.approx(0.0)
    # The reference starts at the look-ahead point's projection onto the leg.
    assert (out.ref_n_m, out.ref_e_m) == pytest.approx((3.3, 0.0))
    assert out.target_bearing_rad == pytest.approx(math.atan2(-2.0, 0.3))
    assert out.yaw_rate_radps < 0.0  # turns left, towards the line
    assert out.maneuvering is False


def test_outputs_for_an_eastward_leg() -> None:
    leg = Leg(origin_n_m=0.0, origin_e_m=0.0, dest_n_m=0.0, dest_e_m=10.0, speed_mps=2.0)
    out = _one_step(leg, Pose2D(n_m=1.0, e_m=4.0, yaw_rad=math.pi / 2))
    assert out.xtrack_m == pytest.approx(-1.0)  # north of an eastward leg: to its left
    assert out.along_m == pytest.approx(4.0)
    assert out.wp_dist_m == pytest.approx(math.hypot(1.0, 6.0))
    assert out.leg_bearing_rad == pytest.approx(math.pi / 2)
    assert out.yaw_rate_radps > 0.0  # turns right, towards the line


@pytest.mark.parametrize(("along", "xtrack"), [(3.0, -1.5), (3.0, 1.5), (-2.0, 0.7), (12.0, 0.0)])
def test_outputs_for_an_oblique_leg(along: float, xtrack: float) -> None:
    o, d = (10.0, 10.0), (4.0, 2.0)  # 10 m long, bearing atan2(-8, -6)
    ux, uy = (d[0] - o[0]) / 10.0, (d[1] - o[1]) / 10.0
    n = o[0] + along * ux + xtrack * -uy
    e = o[1] + along * uy + xtrack * ux
    leg = Leg(origin_n_m=o[0], origin_e_m=o[1], dest_n_m=d[0], dest_e_m=d[1], speed_mps=1.0)
    out = _one_step(leg, Pose2D(n_m=n, e_m=e, yaw_rad=1.0))
    assert out.xtrack_m == pytest.approx(xtrack, abs=1e-12)
    assert out.along_m == pytest.approx(along)
    assert out.wp_dist_m == pytest.approx(math.hypot(10.0 - along, xtrack))
    assert out.leg_bearing_rad == pytest.approx(math.atan2(-8.0, -6.0))
    # The reference never starts outside the leg.
    s = (out.ref_n_m - o[0]) * ux + (out.ref_e_m - o[1]) * uy
    assert 0.0 <= s <= 10.0 + 1e-12


def test_zero_length_leg_takes_the_heading_as_its_direction() -> None:
    leg = Leg(origin_n_m=2.0, origin_e_m=3.0, dest_n_m=2.0, dest_e_m=3.0, speed_mps=1.0)
    out = _one_step(leg, Pose2D(n_m=2.0, e_m=3.0, yaw_rad=0.4))
    assert out.leg_bearing_rad == pytest.approx(0.4)
    assert (out.ref_n_m, out.ref_e_m) == (2.0, 3.0)
    assert out.wp_dist_m == 0.0


def test_reference_waits_for_a_vehicle_that_does_not_move() -> None:
    tracker = LookAheadTracker(DifferentialDrive())
    pose = Pose2D(n_m=0.0, e_m=0.0, yaw_rad=0.0)
    tracker.set_leg(
        Leg(origin_n_m=0.0, origin_e_m=0.0, dest_n_m=100.0, dest_e_m=0.0, speed_mps=2.0), pose
    )
    for _ in range(5000):  # 100 s with the vehicle stuck
        out = tracker.update(pose, DT_S)
    hn, he = _lookahead(pose, 0.3)
    assert math.hypot(out.ref_n_m - hn, out.ref_e_m - he) <= tracker.config.error_stop_m + 1e-9


def test_update_needs_a_leg() -> None:
    tracker = LookAheadTracker(Ackermann())
    pose = Pose2D(n_m=0.0, e_m=0.0, yaw_rad=0.0)
    with pytest.raises(RuntimeError):
        tracker.update(pose, DT_S)
    leg = Leg(origin_n_m=0.0, origin_e_m=0.0, dest_n_m=5.0, dest_e_m=0.0, speed_mps=1.0)
    tracker.set_leg(leg, pose)
    assert tracker.leg is leg
    tracker.clear()
    assert tracker.leg is None
    with pytest.raises(RuntimeError):
        tracker.update(pose, DT_S)


# -- validation -----------------------------------------------------------------------------------

GOOD_LEG = {
    "origin_n_m": 0.0,
    "origin_e_m": 0.0,
    "dest_n_m": 10.0,
    "dest_e_m": 0.0,
    "speed_mps": 2.0,
}


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("field", [*GOOD_LEG, "next_bearing_rad", "accept_radius_m"])
def test_set_leg_rejects_non_finite_legs(field: str, bad: float) -> None:
    tracker = LookAheadTracker(DifferentialDrive())
    pose = Pose2D(n_m=0.0, e_m=0.0, yaw_rad=0.0)
    previous = Leg(**GOOD_LEG)  # type: ignore[arg-type]
    tracker.set_leg(previous, pose)
    values: dict[str, float] = {**GOOD_LEG, field: bad}
    with pytest.raises(ValueError, match="finite"):
        tracker.set_leg(Leg(**values, stop_at_end=False), pose)
    assert tracker.leg is previous  # refused: the old leg stays in force


@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf])
@pytest.mark.parametrize(
    "field", ["lookahead_m", "gain_per_s", "accel_max_mps2", "turn_speed_mps", "corner_error_m"]
)
def test_tracker_config_rejects_non_positive_or_non_finite(field: str, bad: float) -> None:
    with pytest.raises(ValueError, match=field):
        TrackerConfig(**{field: bad})  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("free", "stop"),
    [(-0.1, 2.0), (2.0, 2.0), (3.0, 2.0), (math.nan, 2.0), (0.5, math.nan), (0.5, math.inf)],
)
def test_tracker_config_rejects_bad_error_band(free: float, stop: float) -> None:
    with pytest.raises(ValueError, match="error_free_m"):
        TrackerConfig(error_free_m=free, error_stop_m=stop)


def test_tracker_config_defaults_match_the_parameter_table() -> None:
    config, params = TrackerConfig(), default_store()
    assert config.lookahead_m == pytest.approx(params["TRK_LOOKAHEAD"])
    assert config.gain_per_s == pytest.approx(params["TRK_GAIN"])
    assert config.accel_max_mps2 == pytest.approx(params["TRK_ACCEL"])
    assert config.turn_speed_mps == pytest.approx(params["TRK_TURN_SPEED"])
    assert config.allow_reverse is bool(params["TRK_REVERSE"])
    assert config.corner_error_m == pytest.approx(params["TRK_CORNER_ERR"])
    assert config.pivot_angle_rad == pytest.approx(math.radians(params["WP_PIVOT_ANGLE"]))
    assert config.pivot_rate_radps == pytest.approx(math.radians(params["WP_PIVOT_RATE"]))
    assert config.pivot_delay_s == pytest.approx(params["WP_PIVOT_DELAY"])
    assert TrackerConfig(error_free_m=0.0, error_stop_m=0.1).error_free_m == 0.0


def test_leg_offsets_match_the_tracker_outputs() -> None:
    # The runner measures the true position with Leg.offsets; it must agree with the
    # tracker's own xtrack/along for the same point.
    leg = Leg(origin_n_m=1.0, origin_e_m=2.0, dest_n_m=11.0, dest_e_m=12.0, speed_mps=1.0)
    tracker = LookAheadTracker(DifferentialDrive())
    pose = Pose2D(n_m=4.0, e_m=7.0, yaw_rad=0.3)
    tracker.set_leg(leg, pose)
    out = tracker.update(pose, 0.02)
    assert leg.offsets(pose.n_m, pose.e_m) == pytest.approx((out.xtrack_m, out.along_m))
    assert leg.offsets(4.0, 7.0)[0] > 0.0  # right of a north-east leg
    assert leg.length_m == pytest.approx(math.hypot(10.0, 10.0))
    point = Leg(origin_n_m=1.0, origin_e_m=1.0, dest_n_m=1.0, dest_e_m=1.0, speed_mps=1.0)
    assert point.offsets(5.0, 5.0) == (0.0, 0.0)


@pytest.mark.parametrize("bad", [-0.1, math.nan, math.inf])
@pytest.mark.parametrize("field", ["pivot_angle_rad", "pivot_rate_radps", "pivot_delay_s"])
def test_tracker_config_rejects_negative_or_non_finite_pivot(field: str, bad: float) -> None:
    with pytest.raises(ValueError, match=field):
        TrackerConfig(**{field: bad})  # type: ignore[arg-type]
    assert getattr(TrackerConfig(**{field: 0.0}), field) == 0.0  # type: ignore[arg-type]


# -- corners -------------------------------------------------------------------------------------

CORNER_LEG_M = 30.0
CORNER_TURNS_DEG = [30.0, 60.0, 90.0, 120.0, 150.0, 170.0, -90.0, -170.0]


def _segment_distance(
    p: tuple[float, float], a: tuple[float, float], b: tuple[float, float]
) -> float:
    abn, abe = b[0] - a[0], b[1] - a[1]
    t = ((p[0] - a[0]) * abn + (p[1] - a[1]) * abe) / (abn * abn + abe * abe)
    t = min(1.0, max(0.0, t))
    return math.hypot(p[0] - a[0] - t * abn, p[1] - a[1] - t * abe)


def _corner_route(turn_deg: float) -> list[tuple[float, float]]:
    b = math.radians(turn_deg)
    return [
        (0.0, 0.0),
        (CORNER_LEG_M, 0.0),
        (CORNER_LEG_M + CORNER_LEG_M * math.cos(b), CORNER_LEG_M * math.sin(b)),
    ]


def _corner_run(
    frame: str, turn_deg: float, config: TrackerConfig | None = None
) -> tuple[list[tuple[float, float]], list[Step], float]:
    """Two 30 m legs through one corner at 2 m/s; the worst distance from the two legs."""
    waypoints = _corner_route(turn_deg)
    steps = _drive(
        FRAMES[frame],
        _route(waypoints, 2.0),
        n_m=0.0,
        e_m=0.0,
        yaw_rad=0.0,
        duration_s=45.0,
        config=config,
    )
    worst = max(
        min(
            _segment_distance((s.pose.n_m, s.pose.e_m), waypoints[0], waypoints[1]),
            _segment_distance((s.pose.n_m, s.pose.e_m), waypoints[1], waypoints[2]),
        )
        for s in steps
    )
    return waypoints, steps, worst


def _planned_deviation_m(frame: str, turn_deg: float) -> float:
    model = FRAMES[frame]
    min_radius = model.min_turn_radius_m * 1.05 if isinstance(model, Ackermann) else 0.05
    shape = plan_corner(math.radians(turn_deg), min_radius, 0.1, CORNER_LEG_M / 2, 1.5)
    return shape.deviation_m


@pytest.mark.parametrize("turn_deg", CORNER_TURNS_DEG)
@pytest.mark.parametrize("frame", FRAMES)
def test_corner_stays_close_to_the_legs(frame: str, turn_deg: float) -> None:
    model = FRAMES[frame]
    _, steps, worst = _corner_run(frame, turn_deg)
    for s in steps:
        _assert_within_limits(model, s.out)
    # The frame's own geometry sets the floor: a differential frame keeps to the corner
    # error (TRK_CORNER_ERR, 0.1 m) everywhere; an Ackermann frame to what its turning
    # radius allows (0.71 m at 170°). Measured: differential 0.054–0.098 m, Ackermann
    # 0.08–0.70 m, each within 0.06 m of the planned path. The old reference, switched
    # onto the next leg, left the legs by 0.27–0.84 m (differential) on these corners.
    planned = _planned_deviation_m(frame, turn_deg)
    assert worst <= max(planned, 0.1) + 0.06
    assert worst <= (0.15 if frame == "differential" else 0.75)
    # The straights are untouched: on the line before the corner the error is rounding
    # only, as on a single leg, and 10 m into the next leg it is below a millimetre.
    before = [s.out.xtrack_m for s in steps if s.leg_index == 0 and s.out.along_m < 20.0]
    assert len(before) > 400
    assert math.sqrt(sum(x * x for x in before) / len(before)) <= ON_LINE_XTRACK_RMS_M
    after = [s.out.xtrack_m for s in steps if s.leg_index == 1 and s.out.along_m > 10.0]
    assert len(after) > 300
    assert max(abs(x) for x in after) < 1e-3
    # It switched legs (the path passes within WP_RADIUS of the corner), moved the
    # reference without a jump, and finished at rest on the end in ≤ 1.2 × 60 m / 2 m/s.
    assert steps[-1].leg_index == 1
    refs = [(s.out.ref_n_m, s.out.ref_e_m) for s in steps]
    assert max(math.dist(a, b) for a, b in itertools.pairwise(refs)) <= 0.05
    done = next(
        s.time_s
        for s in steps
        if s.leg_index == 1 and s.out.wp_dist_m < 0.35 and abs(s.pose.speed_mps) < 1e-3
    )
    assert done <= 1.2 * 2.0 * CORNER_LEG_M / 2.0


@pytest.mark.parametrize("turn_deg", [20.0, 60.0, 90.0, 135.0, 170.0, -45.0])
def test_plain_arc_figures_match_its_sampled_shape(turn_deg: float) -> None:
    turn = math.radians(turn_deg)
    radius = 1.3
    sampled = _shape(turn, radius, 0.0, 0.0)
    half = math.radians(abs(turn_deg)) / 2.0
    assert sampled.tangent_m == pytest.approx(radius * math.tan(half), rel=1e-9)
    assert sampled.deviation_m == pytest.approx(radius * (1.0 - math.cos(half)), rel=1e-9)
    assert sampled.apex_m == pytest.approx(
        min(radius * (1.0 / math.cos(half) - 1.0), radius * math.tan(half)), rel=1e-9
    )
    # plan_corner's closed form agrees with the sampled shape for the radius it picks.
    planned = plan_corner(turn, 0.05, 0.1, 50.0, 10.0)
    assert planned.outward_rad == 0.0
    assert planned.deviation_m == pytest.approx(0.1, rel=1e-9)
    check = _shape(turn, planned.radius_m, 0.0, 0.0)
    assert check.tangent_m == pytest.approx(planned.tangent_m, rel=1e-9)
    assert check.deviation_m == pytest.approx(planned.deviation_m, rel=1e-9)


@pytest.mark.parametrize("turn_deg", [90.0, 150.0, 170.0, -170.0])
def test_ackermann_hairpin_swings_out_and_still_reaches_the_waypoint(turn_deg: float) -> None:
    radius = ACKERMANN.min_turn_radius_m
    turn = math.radians(turn_deg)
    plain = _shape(turn, radius, 0.0, 0.0)
    shape = plan_corner(turn, radius, 0.1, 15.0, 1.5)
    assert shape.outward_rad > 0.0
    assert shape.deviation_m < plain.deviation_m - 0.05
    assert shape.apex_m <= 1.5 and shape.tangent_m <= 15.0
    # Its figures are those of the shape it describes.
    again = _shape(turn, radius, shape.outward_rad, shape.straight_m)
    assert (again.deviation_m, again.tangent_m) == pytest.approx(
        (shape.deviation_m, shape.tangent_m)
    )
    # The plain arc of a 170° hairpin passes 9 m from the corner: never "reached".
    assert _shape(math.radians(170.0), radius, 0.0, 0.0).apex_m > 8.0


PIVOT = TrackerConfig(pivot_angle_rad=math.radians(60.0))


def _pivot_phase(steps: list[Step], corner: tuple[float, float] | None = None) -> list[Step]:
    """Steps turning in place (at rest the law may still ask for a little turn: not those)."""
    return [
        s
        for s in steps
        if s.out.speed_mps == 0.0
        and abs(s.out.yaw_rate_radps) > 0.05
        and (corner is None or math.dist((s.pose.n_m, s.pose.e_m), corner) < 0.5)
    ]


@pytest.mark.parametrize("turn_deg", [90.0, -150.0])
def test_differential_pivots_on_corners_beyond_wp_pivot_angle(turn_deg: float) -> None:
    waypoints, steps, worst = _corner_run("differential", turn_deg, PIVOT)
    pivot = _pivot_phase(steps, waypoints[1])
    assert pivot, "no pivot"
    rate = PIVOT.pivot_rate_radps
    for s in pivot:
        # Stopped on the waypoint (the drive's lag carries it 5 cm on), turning in place
        # no faster than WP_PIVOT_RATE.
        assert abs(s.out.yaw_rate_radps) <= rate * (1.0 + ROUNDING)
        assert math.dist((s.pose.n_m, s.pose.e_m), waypoints[1]) < 0.08
    assert max(abs(s.out.yaw_rate_radps) for s in pivot) == pytest.approx(rate)
    # Turning at 60°/s the pivot takes |θ|/rate plus the last few degrees' settling.
    duration = pivot[-1].time_s - pivot[0].time_s
    assert (
        abs(math.radians(turn_deg)) / rate - 0.1
        < duration
        < abs(math.radians(turn_deg)) / rate + 1.5
    )
    assert worst < 0.08  # the 5 cm overshoot, then on the next leg
    assert steps[-1].leg_index == 1


def test_differential_drives_through_corners_below_wp_pivot_angle() -> None:
    _, steps, worst = _corner_run("differential", 45.0, PIVOT)
    assert not _pivot_phase(steps)
    corner = [s for s in steps if s.leg_index == 1 and s.out.along_m < 3.0]
    assert min(s.pose.speed_mps for s in corner) > 0.5
    assert worst < 0.15


def test_wp_pivot_delay_holds_the_vehicle_after_the_turn() -> None:
    def at_rest_s(config: TrackerConfig) -> float:
        waypoints, steps, _ = _corner_run("differential", 90.0, config)
        return DT_S * sum(
            1
            for s in steps
            if s.out.speed_mps == 0.0 and math.dist((s.pose.n_m, s.pose.e_m), waypoints[1]) < 0.5
        )

    quick = at_rest_s(PIVOT)
    delayed = at_rest_s(TrackerConfig(pivot_angle_rad=PIVOT.pivot_angle_rad, pivot_delay_s=2.0))
    assert delayed - quick == pytest.approx(2.0, abs=0.1)


def test_wp_pivot_rate_zero_turns_at_the_frames_limit() -> None:
    config = TrackerConfig(pivot_angle_rad=PIVOT.pivot_angle_rad, pivot_rate_radps=0.0)
    _, steps, _ = _corner_run("differential", 120.0, config)
    pivot = _pivot_phase(steps)
    assert max(abs(s.out.yaw_rate_radps) for s in pivot) > math.radians(120.0)


@pytest.mark.parametrize("angle_deg", [0.0, 5.0])
def test_wp_pivot_angle_of_5_degrees_or_less_disables_it(angle_deg: float) -> None:
    _, steps, _ = _corner_run(
        "differential", 90.0, TrackerConfig(pivot_angle_rad=math.radians(angle_deg))
    )
    assert not _pivot_phase(steps)


def test_ackermann_never_pivots() -> None:
    _, plain, _ = _corner_run("ackermann", 120.0)
    _, pivot_set, _ = _corner_run("ackermann", 120.0, PIVOT)
    assert [s.out for s in plain] == [s.out for s in pivot_set]


def test_differential_pivots_at_the_start_when_facing_away() -> None:
    # ArduPilot checks for a pivot when a leg starts from rest: facing south, the leg north.
    leg = _straight_leg((0.0, 0.0), 0.0, 20.0)
    steps = _drive(
        FRAMES["differential"],
        [leg],
        n_m=0.0,
        e_m=0.0,
        yaw_rad=math.pi - 0.3,
        duration_s=20.0,
        config=PIVOT,
    )
    pivot = _pivot_phase(steps)
    assert pivot and pivot[0].time_s == 0.0
    assert max(math.hypot(s.pose.n_m, s.pose.e_m) for s in pivot) < 1e-9
    assert steps[-1].out.wp_dist_m < 0.35
