"""Obstacle avoidance: memory, VFH+ heading choice, speed, back-out, fence, sonar health.

Pure and in simulated time. The closed-loop tests drive the real Vehicle with a truth
"estimator" and a tiny range model (the nearest ray-circle hit inside each cone).
"""

from __future__ import annotations

import math

import pytest
from conftest import ORIGIN

from autopilot.avoidance import (
    BIN_RAD,
    BINS,
    SILENT_S,
    STUCK_S,
    Avoidance,
    AvoidanceConfig,
    AvoidState,
    Obstacle,
)
from autopilot.estimator import EstimatorEvent, EstimatorHealth
from autopilot.fence import Fence, FenceCircle
from autopilot.messages import GpsFixType, GpsSample, RangeSample, SensorSample
from autopilot.mission import MavCmd, Mission, MissionItem, home_item
from autopilot.modes import ModeNumber
from autopilot.sonar_ring import SonarMount, SonarRing, default_ring
from autopilot.tracker import Pose2D
from autopilot.vehicle import Vehicle, VehicleOutput
from autopilot.vehicle_model import Ackermann, DifferentialDrive, VehicleModel

DIFF = DifferentialDrive()
ACK = Ackermann()
RING = default_ring(DIFF.length_m, DIFF.width_m)


def echo(sensor_id: int, d: float, t: float = 0.0, hit: bool = True) -> RangeSample:
    return RangeSample(time_s=t, sensor_id=sensor_id, distance_m=d, echo=hit)


def pose(n: float = 0.0, e: float = 0.0, yaw: float = 0.0) -> Pose2D:
    return Pose2D(n_m=n, e_m=e, yaw_rad=yaw)


def avoidance(model: VehicleModel = DIFF, **config: float) -> Avoidance:
    return Avoidance(RING, model, AvoidanceConfig(**config))  # type: ignore[arg-type]


def add_points(a: Avoidance, points: list[tuple[float, float]], t: float = 0.0) -> None:
    """Obstacle points put straight into the memory (as echoes would place them)."""
    for n, e in points:
        a._points[(round(n / 0.1), round(e / 0.1))] = (n, e, t, -1)


def wall(n: float, e0: float, e1: float, step: float = 0.1) -> list[tuple[float, float]]:
    count = round((e1 - e0) / step)
    return [(n, e0 + k * step) for k in range(count + 1)]


def obstacle(d: float, bearing: float, r: float) -> Obstacle:
    return (d * math.cos(bearing), d * math.sin(bearing), d, bearing, r)


def bin_of(angle: float) -> int:
    return round(angle / BIN_RAD) % BINS


# -- memory --------------------------------------------------------------------------


def test_an_echo_is_placed_from_the_mount_geometry_and_the_pose() -> None:
    a = avoidance()
    mount = RING.mount(4)
    assert mount is not None  # 60° right, on the front bumper
    a.handle_range(echo(4, 1.0), pose(10.0, 20.0, math.pi / 2))  # facing east
    [(n, e)] = a.points(0.0)
    # Body forward is east, body right is south.
    sn = 10.0 - mount.right_m
    se = 20.0 + mount.forward_m
    axis = math.pi / 2 + mount.yaw_rad
    assert n == pytest.approx(sn + math.cos(axis))
    assert e == pytest.approx(se + math.sin(axis))


def test_no_echo_and_out_of_range_readings_leave_no_point() -> None:
    a = avoidance()
    a.handle_range(echo(2, 3.0, hit=False), pose())
    a.handle_range(echo(2, 2.5), pose())  # beyond the sensor's 2 m
    assert a.points(0.0) == []


def test_points_decay_after_the_memory_time_and_persist_before() -> None:
    a = avoidance(expire_s=3.0)
    a.handle_range(echo(2, 1.0, t=0.0), pose())
    assert len(a.points(2.9)) == 1
    assert a.points(3.1) == []
    # The update drops them too: nothing left to avoid.
    out = a.update(3.1, pose(), 1.0, 0.0, 0.0, 0.0)
    assert out.state == AvoidState.CLEAR and a._points == {}


def test_an_obstacle_that_leaves_the_cone_is_remembered() -> None:
    a = avoidance()
    a.handle_range(echo(2, 1.0, t=0.0), pose())
    # The vehicle turned 90° right: the front sonar sees nothing now, elsewhere.
    a.handle_range(echo(2, 2.0, t=0.5, hit=False), pose(yaw=math.pi / 2))
    assert len(a.points(0.5)) == 1


def test_a_later_reading_that_sees_through_a_point_clears_it() -> None:
    a = avoidance()
    a.handle_range(echo(2, 1.0, t=0.0), pose())
    a.handle_range(echo(2, 1.8, t=0.1), pose())  # something farther, nothing at 1 m
    [(n, _)] = a.points(0.1)
    assert n == pytest.approx(DIFF.length_m / 2 + 1.8)
    a.handle_range(echo(2, 2.0, t=0.2, hit=False), pose())  # and now nothing at all
    assert a.points(0.2) == []


def test_no_echo_keeps_what_another_sonar_saw() -> None:
    a = avoidance()
    # The front sonar saw a post 1 m ahead; the vehicle turns 30° left, so the 30° right
    # sonar now looks at it, at grazing incidence: no echo, and the post stays.
    a.handle_range(echo(2, 1.0, t=0.0), pose())
    [(n, e)] = a.points(0.0)
    mount = RING.mount(3)
    assert mount is not None
    c, s = math.cos(-math.radians(30)), math.sin(-math.radians(30))
    sn, se = mount.forward_m * c - mount.right_m * s, mount.forward_m * s + mount.right_m * c
    yaw = math.atan2(e - se, n - sn) - mount.yaw_rad
    a.handle_range(echo(3, 2.0, t=0.2, hit=False), pose(yaw=yaw))
    assert len(a.points(0.2)) == 1
    # A farther echo in that sonar's cone does clear it.
    a.handle_range(echo(3, 1.9, t=0.4), pose(yaw=yaw))
    assert (n, e) not in a.points(0.4)


def test_the_memory_keeps_one_point_per_cell_and_at_most_its_size() -> None:
    a = avoidance(memory_size=10)
    for k in range(5):
        a.handle_range(echo(2, 1.0, t=0.1 * k), pose())
    assert len(a.points(1.0)) == 1
    for k in range(30):
        a.handle_range(echo(2, 1.0, t=1.0 + 0.01 * k), pose(e=0.2 * k))
    assert len(a._points) == 10
    assert min(e for _, e in a.points(2.0)) == pytest.approx(0.2 * 20, abs=0.05)


def test_unknown_sensors_and_nan_readings_are_dropped_and_counted() -> None:
    a = avoidance()
    a.handle_range(echo(99, 1.0), pose())
    a.handle_range(echo(2, math.nan), pose())
    a.handle_range(echo(2, -1.0), pose())
    assert a.rejected == 3 and a.points(0.0) == []


# -- histogram and heading ---------------------------------------------------------


def test_the_histogram_blocks_the_enlarged_obstacle_only() -> None:
    a = avoidance(margin_m=0.3)
    hit = a.histogram([obstacle(2.0, 0.0, 0.525)])
    assert hit[0] == pytest.approx(2.0 - 0.525)
    gamma = math.asin(0.525 / 2.0)
    assert math.isfinite(hit[bin_of(gamma - 0.02)])
    assert hit[bin_of(gamma + BIN_RAD)] == math.inf
    assert hit[bin_of(math.pi)] == math.inf


def test_a_wall_ahead_turns_the_shorter_way() -> None:
    a = avoidance()
    # A wall 1.2 m ahead, reaching 3 m to the left and 1 m to the right.
    add_points(a, wall(1.2, -3.0, 1.0))
    out = a.update(0.0, pose(), 1.0, 0.0, 0.0, 0.0)
    assert out.state == AvoidState.STEERING
    assert out.heading_rad is not None and 0.0 < _rel(out.heading_rad) < math.pi / 2
    assert out.yaw_rate_radps > 0.0  # clockwise: right
    # The mirror image turns left.
    b = avoidance()
    add_points(b, wall(1.2, -1.0, 3.0))
    out = b.update(0.0, pose(), 1.0, 0.0, 0.0, 0.0)
    assert out.heading_rad is not None and -math.pi / 2 < _rel(out.heading_rad) < 0.0
    assert out.yaw_rate_radps < 0.0


def _rel(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _gap(width: float) -> list[tuple[float, float]]:
    """Two walls 1.2 m ahead with a gap of ``width`` centred 0.8 m to the right."""
    half = width / 2
    return wall(1.2, -4.0, 0.8 - half - 0.05) + wall(1.2, 0.8 + half + 0.05, 5.0)


def test_a_gap_wider_than_the_vehicle_and_margin_is_taken() -> None:
    a = avoidance(margin_m=0.2)
    add_points(a, _gap(1.4))  # the vehicle is 0.45 m wide: 0.85 m with margins
    out = a.update(0.0, pose(), 1.0, 0.0, 0.0, 0.0)
    assert out.heading_rad is not None
    assert out.heading_rad == pytest.approx(math.atan2(0.8, 1.2), abs=2 * BIN_RAD)


def test_a_gap_narrower_than_the_vehicle_and_margin_is_not() -> None:
    a = avoidance(margin_m=0.2)
    add_points(a, _gap(0.7))
    out = a.update(0.0, pose(), 1.0, 0.0, 0.0, 0.0)
    assert out.heading_rad is not None
    assert abs(_rel(out.heading_rad - math.atan2(0.8, 1.2))) > math.radians(20.0)
    assert a._blocked[bin_of(math.atan2(0.8, 1.2))]


def test_the_tracker_command_passes_unchanged_when_the_way_is_free() -> None:
    a = avoidance()
    add_points(a, [(0.0, 3.0)])  # off to the side, not in the way
    out = a.update(0.0, pose(), 1.0, 0.3, 0.0, 0.0)
    assert (out.state, out.speed_mps, out.yaw_rate_radps) == (AvoidState.CLEAR, 1.0, 0.3)


def test_ackermann_masks_headings_its_turning_circle_cannot_reach() -> None:
    radius = ACK.min_turn_radius_m  # 0.87 m
    # A post just right of the nose, on the right turning circle; the goal hard right.
    obstacles = [obstacle(math.hypot(0.9, 0.5), math.atan2(0.5, 0.9), 0.5)]
    car = Avoidance(RING, ACK, AvoidanceConfig())
    left, right = car._mask(obstacles, 0.0)
    assert right == pytest.approx(math.atan2(0.5, 0.9)) and left == -math.pi
    assert radius > 0.5
    diff = avoidance()
    assert diff._mask(obstacles, 0.0) == (-math.pi, math.pi)


def test_ackermann_does_not_choose_a_masked_heading() -> None:
    car = Avoidance(RING, ACK, AvoidanceConfig())
    # Wall ahead, and a post close on the right: the right side is out of reach.
    add_points(car, [*wall(1.8, -1.0, 4.0), (0.9, 0.6)])
    out = car.update(0.0, pose(), 1.0, 0.0, 0.0, math.pi / 2)
    assert out.heading_rad is not None and _rel(out.heading_rad) < 0.0


# -- speed and back-out ----------------------------------------------------------


def test_speed_is_scaled_by_the_clearance_ahead() -> None:
    speeds = []
    for distance in (2.4, 1.6, 1.2, 0.9):
        a = avoidance(lookahead_m=1.5)
        # A post ahead, offset so the centre line's direction stays free.
        add_points(a, [(distance, 0.3)])
        out = a.update(0.0, pose(), 2.0, 0.0, math.radians(-60), math.radians(-60))
        speeds.append(out.speed_mps)
    assert speeds[0] == 2.0
    assert speeds == sorted(speeds, reverse=True) and speeds[-1] < speeds[1] < 2.0


def test_boxed_in_backs_out_then_chooses_again() -> None:
    a = avoidance(margin_m=0.3)
    # A wall across, 0.1 m from the bumper: too close to pivot (corners sweep 0.34 m).
    add_points(a, wall(0.35, -2.0, 2.0))
    out = a.update(0.0, pose(), 1.0, 0.0, 0.0, 0.0)
    assert out.state == AvoidState.BACKING and out.speed_mps == -0.5
    assert out.yaw_rate_radps == 0.0
    # Still backing 0.3 m later; 0.5 m back it chooses a heading again, and pivots.
    assert a.update(0.5, pose(-0.3), 1.0, 0.0, 0.0, 0.0).state == AvoidState.BACKING
    again = a.update(1.0, pose(-0.55), 1.0, 0.0, 0.0, 0.0)
    assert again.state == AvoidState.STEERING and again.yaw_rate_radps != 0.0
    assert again.heading_rad is not None and abs(_rel(again.heading_rad)) > math.radians(30)


def test_a_cul_de_sac_keeps_a_car_backing_until_it_can_turn() -> None:
    car = Avoidance(RING, ACK, AvoidanceConfig(margin_m=0.3))
    points = wall(0.80, -1.0, 1.0) + [(n / 10, s) for n in range(-3, 8) for s in (-0.6, 0.6)]
    add_points(car, points)
    assert car.update(0.0, pose(), 1.0, 0.0, 0.0, 0.0).state == AvoidState.BACKING
    # 0.55 m back the sides still mask every turn: back out again from here.
    again = car.update(1.0, pose(-0.55), 1.0, 0.0, 0.0, 0.0)
    assert again.state == AvoidState.BACKING and car._backup_from == (-0.55, 0.0)


def test_boxed_in_with_the_way_back_shut_holds() -> None:
    car = Avoidance(RING, ACK, AvoidanceConfig(margin_m=0.3))
    points = wall(0.80, -1.0, 1.0) + wall(-0.35, -1.0, 1.0)
    points += [(n / 10, s) for n in range(-4, 8) for s in (-0.6, 0.6)]
    add_points(car, points)
    out = car.update(0.0, pose(), 1.0, 0.0, 0.0, 0.0)
    assert (out.state, out.speed_mps, out.yaw_rate_radps) == (AvoidState.HOLDING, 0.0, 0.0)


def test_a_differential_drive_pivots_when_it_has_room() -> None:
    a = avoidance(margin_m=0.3)
    add_points(a, wall(0.9, -2.0, 2.0))
    out = a.update(0.0, pose(), 1.0, 0.0, 0.0, 0.0)
    assert out.state == AvoidState.STEERING
    assert out.speed_mps == 0.0 and out.yaw_rate_radps != 0.0


# -- fence ---------------------------------------------------------------------------


def test_a_fence_exclusion_circle_is_an_obstacle() -> None:
    a = avoidance()
    a.fence = Fence(
        exclusion_circles=(FenceCircle(center_n_m=2.5, center_e_m=0.0, radius_m=1.0, index=0),)
    )
    out = a.update(0.0, pose(), 1.0, 0.0, 0.0, 0.0)
    assert out.state == AvoidState.STEERING and out.heading_rad is not None
    assert abs(_rel(out.heading_rad)) > math.radians(20)
    off = avoidance(use_fence=False)
    off.fence = a.fence
    assert off.update(0.0, pose(), 1.0, 0.0, 0.0, 0.0).state == AvoidState.CLEAR


# -- sonar health --------------------------------------------------------------------


def _all_report(a: Avoidance, t: float, p: Pose2D, skip: int | None = None) -> None:
    for m in RING.mounts:
        if m.sensor_id != skip:
            a.handle_range(echo(m.sensor_id, 2.0, t, hit=False), p)


def test_a_silent_sonar_is_unhealthy_and_recovers() -> None:
    a = avoidance()
    t = 0.0
    while t < 2.0:
        _all_report(a, t, pose(), skip=3 if t > 0.5 else None)
        a.check_health(t, pose())
        t += 0.1
    assert a.health[3].reason == "no reading" and a.health[2].ok
    assert a.take_health_changes() == [(3, a.health[3])]
    assert 0.5 + SILENT_S < 2.0
    _all_report(a, 2.0, pose())
    a.check_health(2.0, pose())
    assert a.health[3].ok and a.take_health_changes()[0][1].ok


def test_a_sonar_stuck_while_moving_is_unhealthy_but_not_while_still() -> None:
    a = avoidance()
    for k in range(50):
        t = 0.1 * k
        a.handle_range(echo(2, 0.0, t), pose())
        _all_report(a, t, pose(), skip=2)
        a.check_health(t, pose())
    assert a.health[2].ok  # standing still in front of something: plausible
    for k in range(50, 100):
        t = 0.1 * k
        p = pose(n=0.05 * (k - 50))
        a.handle_range(echo(2, 0.0, t), p)
        _all_report(a, t, p, skip=2)
        a.check_health(t, p)
    assert a.health[2].reason == "stuck at 0.00 m"
    assert STUCK_S < 5.0


def test_a_sonar_stuck_at_no_echo_is_found_by_what_the_others_see() -> None:
    a = avoidance()
    for k in range(60):
        t = 0.1 * k
        p = pose(n=0.02 * k)
        # The front sonar sees a wall 1.5 m ahead; the 30° left one (id 1), turned onto
        # it (the body yaws 30° right), keeps reporting nothing.
        a.handle_range(echo(2, 1.5 - 0.02 * k, t), p)
        turned = pose(n=0.02 * k, yaw=math.radians(30))
        a.handle_range(echo(1, 2.0, t, hit=False), turned)
        for m in RING.mounts:
            if m.sensor_id not in (1, 2):
                a.handle_range(echo(m.sensor_id, 2.0, t, hit=False), p)
        a.check_health(t, p)
    assert a.health[1].reason == "stuck at no echo"
    assert a.health[2].ok and a.health[0].ok


def test_a_nan_reading_makes_a_sonar_unhealthy_and_its_sector_slow() -> None:
    a = avoidance()
    _all_report(a, 0.0, pose())
    a.handle_range(echo(2, math.nan, 0.0), pose())
    a.check_health(0.1, pose())
    assert a.health[2].reason == "invalid reading"
    out = a.update(0.1, pose(), 2.0, 0.0, 0.0, 0.0)
    assert out.speed_mps == pytest.approx(0.3)
    # A blind side sonar does not limit driving forward.
    b = avoidance()
    _all_report(b, 0.0, pose())
    b.handle_range(echo(5, math.nan, 0.0), pose())
    b.check_health(0.1, pose())
    assert not b.health[5].ok and b.update(0.1, pose(), 2.0, 0.0, 0.0, 0.0).speed_mps == 2.0
    for k in range(1, 30):
        _all_report(a, 0.1 * k, pose())
        a.handle_range(echo(2, 1.5 + 0.01 * k, 0.1 * k), pose())
        a.check_health(0.1 * k, pose())
    assert a.health[2].ok


# -- the vehicle ---------------------------------------------------------------------


class TruthEstimator:
    """The simulated truth as the pose: the closed-loop tests need no estimation."""

    name = "truth"

    def __init__(self) -> None:
        self._pose = Pose2D(n_m=0.0, e_m=0.0, yaw_rad=0.0)
        self.last_gps: GpsSample | None = GpsSample(
            time_s=0.0,
            fix_type=GpsFixType.FIX_3D,
            lat_deg=ORIGIN.lat_deg,
            lon_deg=ORIGIN.lon_deg,
            alt_m=0.0,
            vel_n_mps=0.0,
            vel_e_mps=0.0,
            hdop=0.8,
            satellites=12,
        )
        self.rejected = 0

    @property
    def pose(self) -> Pose2D:
        return self._pose

    @property
    def position_valid(self) -> bool:
        return True

    @property
    def yaw_valid(self) -> bool:
        return True

    def handle(self, sample: SensorSample) -> None:
        pass

    def health(self, now: float) -> EstimatorHealth:
        return EstimatorHealth(
            initialized=True, attitude_ok=True, velocity_ok=True, pos_rel_ok=True, pos_abs_ok=True
        )

    def take_events(self) -> list[EstimatorEvent]:
        return []

    def reset_pose(self, n_m: float, e_m: float, yaw_rad: float) -> None:
        self._pose = Pose2D(n_m=n_m, e_m=e_m, yaw_rad=yaw_rad, speed_mps=self._pose.speed_mps)

    def set(self, p: Pose2D) -> None:
        self._pose = p

    def note_time(self, now: float) -> None:
        pass

    def gps_age_s(self, now: float) -> float:
        return 0.0

    def test_ratios(self) -> tuple[float, float, float]:
        return (0.0, 0.0, 0.0)


def ranges(
    ring: SonarRing, p: Pose2D, circles: list[tuple[float, float, float]], t: float
) -> list[RangeSample]:
    """Each sonar's nearest ray-circle hit over five rays across its cone."""
    out = []
    c, s = math.cos(p.yaw_rad), math.sin(p.yaw_rad)
    for m in ring.mounts:
        sn = p.n_m + m.forward_m * c - m.right_m * s
        se = p.e_m + m.forward_m * s + m.right_m * c
        best = math.inf
        for k in (-2, -1, 0, 1, 2):
            a = p.yaw_rad + m.yaw_rad + k * m.cone_rad / 4
            un, ue = math.cos(a), math.sin(a)
            for cn, ce, r in circles:
                along = (cn - sn) * un + (ce - se) * ue
                lat2 = (cn - sn) ** 2 + (ce - se) ** 2 - along * along
                if lat2 <= r * r and along > 0.0:
                    best = min(best, along - math.sqrt(r * r - lat2))
        hit = best <= m.max_m
        out.append(
            RangeSample(
                time_s=t, sensor_id=m.sensor_id, distance_m=best if hit else m.max_m, echo=hit
            )
        )
    return out


def waypoint(v: Vehicle, n: float, e: float) -> MissionItem:
    lat, lon, _ = v.frame.to_geodetic(n, e, 0.0)
    return MissionItem(command=MavCmd.NAV_WAYPOINT, x=lat, y=lon)


def drive(
    model: VehicleModel,
    circles: list[tuple[float, float, float]],
    points: list[tuple[float, float]],
    duration_s: float = 60.0,
    ring: SonarRing | None = None,
    oa_type: int = 1,
    with_ring: bool = True,
) -> tuple[Vehicle, float, list[VehicleOutput]]:
    """Run a mission through ``points`` in AUTO; the vehicle, its least clearance, outputs."""
    ring = ring or default_ring(model.length_m, model.width_m)
    v = Vehicle(model, ORIGIN, sonar_ring=ring if with_ring else None)
    v.params.set("OA_TYPE", oa_type)
    truth = TruthEstimator()
    v.estimator = truth
    home = home_item(ORIGIN.lat_deg, ORIGIN.lon_deg, 0.0)
    v.set_mission(Mission.from_items((home, *(waypoint(v, n, e) for n, e in points))))
    assert truth.last_gps is not None
    v.handle_samples([truth.last_gps, *ranges(ring, truth.pose, circles, 0.0)], 0.0)
    v.step(0.0)
    v.set_mode(ModeNumber.AUTO, 0.0)
    v.arm(0.0)
    dt = 0.02
    least = math.inf
    outputs = []
    t = 0.0
    while t < duration_s and not v.mission_complete:
        t = round(t + dt, 6)
        p = truth.pose
        if k_fires(t):
            v.handle_samples([truth.last_gps, *ranges(ring, p, circles, t)], t)
        out = v.step(t)
        outputs.append(out)
        vel, w = model.saturate(out.speed_cmd_mps, out.yaw_rate_cmd_radps)
        yaw = p.yaw_rad + w * dt
        n = p.n_m + vel * math.cos(yaw) * dt
        e = p.e_m + vel * math.sin(yaw) * dt
        truth.set(Pose2D(n_m=n, e_m=e, yaw_rad=yaw, speed_mps=vel))
        for cn, ce, r in circles:
            least = min(least, math.hypot(n - cn, e - ce) - r)
    return v, least, outputs


def k_fires(t: float) -> bool:
    """Every sonar at 16 Hz (every third 20 ms cycle)."""
    return round(t / 0.02) % 3 == 0


@pytest.mark.parametrize("model", [DIFF, ACK], ids=["differential", "ackermann"])
def test_closed_loop_goes_around_an_obstacle_on_the_leg_and_finishes(
    model: VehicleModel,
) -> None:
    post = (6.0, 0.1, 0.5)
    v, least, outputs = drive(model, [post], [(12.0, 0.0)])
    assert v.mission_complete and v.reached == [1]
    # The body never touched the post: centre clearance above the half-width.
    assert least > 0.5 * model.width_m
    assert any(o.avoid is not None and o.avoid.state == AvoidState.STEERING for o in outputs)


def test_closed_loop_without_obstacles_is_the_tracker_alone() -> None:
    v, _, with_ring = drive(DIFF, [], [(8.0, 3.0)])
    assert v.mission_complete
    _, _, without = drive(DIFF, [], [(8.0, 3.0)], with_ring=False)
    assert [(o.speed_cmd_mps, o.yaw_rate_cmd_radps) for o in with_ring] == [
        (o.speed_cmd_mps, o.yaw_rate_cmd_radps) for o in without
    ]
    assert all(o.avoid is None or o.avoid.state == AvoidState.CLEAR for o in with_ring)


def test_a_vehicle_without_a_ring_has_no_avoidance() -> None:
    v = Vehicle(DIFF, ORIGIN)
    assert v.avoidance is None and v.sonar_health == {}


def test_the_vehicle_announces_a_failing_sonar() -> None:
    ring = default_ring(DIFF.length_m, DIFF.width_m)
    v = Vehicle(DIFF, ORIGIN, sonar_ring=ring)
    v.estimator = TruthEstimator()
    for k in range(20):
        t = 0.1 * k
        v.handle_samples([s for s in ranges(ring, v.pose, [], t) if s.sensor_id != 5 or t < 0.5], t)
        v.step(t)
    assert v.sonar_health[5].reason == "no reading"
    texts = [s.text for s in v.take_status_texts()]
    assert "Sonar 5 unhealthy: no reading" in texts


def test_oa_type_0_leaves_the_command_to_the_tracker() -> None:
    _, least, outputs = drive(DIFF, [(3.0, 0.0, 0.3)], [(6.0, 0.0)], duration_s=3.0, oa_type=0)
    assert all(o.avoid is None for o in outputs)
    assert least < 0.0  # it drove into the post: nothing avoided it


def test_the_mount_lookup_used_for_placement() -> None:
    ring = SonarRing(mounts=(SonarMount(sensor_id=9, forward_m=0.0, right_m=0.0, yaw_rad=0.0),))
    a = Avoidance(ring, DIFF)
    a.handle_range(echo(9, 1.0), pose())
    assert a.points(0.0) == [(1.0, 0.0)]


@pytest.mark.slow
def test_closed_loop_escapes_a_cul_de_sac_by_following_its_boundary() -> None:
    # A U of posts open towards the start: back wall 8 m north, sides 4-8 m, 5 m apart.
    posts = [(8.0, 0.5 * k - 2.5, 0.25) for k in range(11)]
    posts += [(4.0 + 0.5 * k, side, 0.25) for k in range(8) for side in (-2.5, 2.5)]
    v, least, outputs = drive(DIFF, posts, [(14.0, 0.0)], duration_s=150.0)
    assert v.mission_complete and v.reached == [1]
    assert least > 0.5 * DIFF.width_m
    # It got there by detouring, not by driving through the posts.
    assert any(o.avoid is not None and o.avoid.state == AvoidState.STEERING for o in outputs)
