"""Tests of the simulated board (:mod:`sitl.board`): watchdog, solid obstacles, samples."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import SCENARIO_HOME

from autopilot.geodesy import LocalFrame
from autopilot.messages import (
    ActuatorSetpoint,
    GpsSample,
    ImuSample,
    RangeSample,
    SensorSample,
    ThrottleSteeringCommand,
    WheelCommand,
    WheelSample,
)
from autopilot.vehicle_model import Ackermann, DifferentialDrive, VehicleModel
from sitl.board import CONTACT_RELEASE_M, SimulatedBoard
from sitl.physics import PhysicsConfig
from sitl.sensors import PROFILES
from sitl.sonar import SonarConfig, default_sonar
from sitl.world import Circle, Polygon, World

FRAME = LocalFrame(SCENARIO_HOME)
DT = 0.02


def board(
    model: VehicleModel | None = None,
    world: World | None = None,
    *,
    seed: int = 0,
    profile: str = "ideal",
    physics: PhysicsConfig | None = None,
    yaw_rad: float = 0.0,
) -> SimulatedBoard:
    return SimulatedBoard(
        model or DifferentialDrive(),
        world or World(),
        FRAME,
        PROFILES[profile],
        np.random.default_rng(seed),
        physics=physics,
        start_yaw_rad=yaw_rad,
    )


def forward(b: SimulatedBoard, throttle: float = 0.5) -> ActuatorSetpoint:
    if isinstance(b.model, Ackermann):
        return ThrottleSteeringCommand(time_s=b.time_s, throttle_norm=throttle, steering_norm=0.0)
    return WheelCommand(time_s=b.time_s, left_norm=throttle, right_norm=throttle)


def commanded(b: SimulatedBoard, seconds: float, throttle: float = 0.5, dt: float = DT) -> None:
    """The companion sends a setpoint every cycle."""
    for _ in range(round(seconds / dt)):
        b.apply(forward(b, throttle))
        b.advance(dt)


def silent(b: SimulatedBoard, seconds: float, dt: float = DT) -> list[float]:
    """The companion sends nothing: the speed after every step."""
    speeds = []
    for _ in range(round(seconds / dt)):
        b.advance(dt)
        speeds.append(b.truth().speed_mps)
    return speeds


# ---------------------------------------------------------------------------
# Watchdog


@pytest.mark.parametrize("model", [DifferentialDrive(), Ackermann()], ids=lambda m: m.kind)
def test_watchdog_stops_the_motors_when_setpoints_stop(model: VehicleModel) -> None:
    b = board(model)
    commanded(b, 1.0)
    cruising = b.truth().speed_mps
    assert cruising == pytest.approx(1.5, rel=1e-3)
    assert b.watchdog_trips == 0
    speeds = silent(b, 2.0)
    # The board keeps the last setpoint for its 0.5 s watchdog ...
    assert speeds[round(0.48 / DT) - 1] == pytest.approx(cruising, rel=1e-3)
    # ... then stops the motors by itself: the drive decays with its lag.
    assert speeds[round(1.0 / DT) - 1] < 0.05 * cruising
    assert abs(speeds[-1]) < 1e-4
    assert b.watchdog_trips == 1
    # Once stopped, the vehicle stays where it is.
    n, e = b.truth().n_m, b.truth().e_m
    silent(b, 2.0)
    assert math.hypot(b.truth().n_m - n, b.truth().e_m - e) < 1e-4
    assert b.watchdog_trips == 1


def test_watchdog_counts_every_trip_and_a_new_setpoint_rearms_it() -> None:
    b = board()
    for trip in (1, 2, 3):
        commanded(b, 0.6)
        assert b.truth().speed_mps > 1.0
        silent(b, 1.5)
        assert b.watchdog_trips == trip
        assert abs(b.truth().speed_mps) < 0.01


def test_watchdog_is_not_tripped_by_setpoints_inside_its_period() -> None:
    b = board()
    for _ in range(20):  # a setpoint every 0.4 s for 8 s
        b.apply(forward(b))
        for _ in range(20):
            b.advance(DT)
            assert b.truth().speed_mps > 0.0
    assert b.watchdog_trips == 0
    assert b.truth().speed_mps == pytest.approx(1.5, rel=1e-3)


def test_a_board_never_commanded_stays_still_and_counts_no_trip() -> None:
    b = board()
    silent(b, 3.0)
    assert b.watchdog_trips == 0
    t = b.truth()
    assert (t.n_m, t.e_m, t.speed_mps) == (0.0, 0.0, 0.0)
    assert b.time_s == pytest.approx(3.0)


# ---------------------------------------------------------------------------
# Solid obstacles


def drive_into(b: SimulatedBoard, seconds: float, dt: float = DT) -> list[float]:
    """Keep commanding forward: the clearance of the pose after every step."""
    out = []
    for _ in range(round(seconds / dt)):
        b.apply(forward(b))
        b.advance(dt)
        t = b.truth()
        out.append(b.world.clearance(b.footprint, t.n_m, t.e_m, t.yaw_rad, 100.0))
    return out


@pytest.mark.parametrize("model", [DifferentialDrive(), Ackermann()], ids=lambda m: m.kind)
@pytest.mark.parametrize("dt", [0.02, 0.2], ids=["50Hz", "5Hz"])
def test_driving_into_a_circle_stops_at_it_and_counts_one_collision(
    model: VehicleModel, dt: float
) -> None:
    tree = Circle(n_m=10.0, e_m=0.0, radius_m=1.0)
    b = board(model, World([tree]))
    clearances = drive_into(b, 15.0, dt)
    # Never inside the obstacle, however long it pushes.
    assert min(clearances) > 0.0
    assert b.collisions == 1
    # It got there: stopped against the tree, within one step's travel of it.
    assert clearances[-1] < 1.5 * dt
    front = b.footprint.forward_offset_m + 0.5 * b.footprint.length_m
    assert b.truth().n_m == pytest.approx(tree.n_m - tree.radius_m - front, abs=1.5 * dt)
    assert abs(b.truth().e_m) < 1e-9
    # Pushing on: it stays put, and the steps that make contact report it (the
    # metrics show the touch) while the pose itself never overlaps.
    n_before = b.truth().n_m
    reported = []
    for _ in range(20):
        b.apply(forward(b))
        b.advance(dt)
        reported.append(b.last_clearance_m)
        assert b.truth().n_m == pytest.approx(n_before, abs=1.5 * dt)
    assert min(reported) <= 0.0
    assert b.collisions == 1


def test_driving_into_a_wall_counts_one_collision() -> None:
    wall = Polygon(((8.0, -5.0), (9.0, -5.0), (9.0, 5.0), (8.0, 5.0)))
    b = board(world=World([], [wall]))
    clearances = drive_into(b, 10.0)
    assert min(clearances) > 0.0
    assert b.collisions == 1
    assert b.truth().n_m == pytest.approx(8.0 - 0.25, abs=0.05)


def test_backing_off_and_hitting_again_is_a_second_collision() -> None:
    tree = Circle(n_m=10.0, e_m=0.0, radius_m=1.0)
    b = board(world=World([tree]))
    drive_into(b, 10.0)
    assert b.collisions == 1
    commanded(b, 1.0, throttle=-0.3)  # back off about 0.8 m
    assert b.clearance() > 0.5
    assert b.collisions == 1
    clearances = drive_into(b, 5.0)
    assert min(clearances) > 0.0
    assert b.collisions == 2


def test_a_small_retreat_is_still_the_same_contact() -> None:
    tree = Circle(n_m=10.0, e_m=0.0, radius_m=1.0)
    b = board(world=World([tree]))
    drive_into(b, 10.0)
    # Rock back a couple of centimetres, then push again: still one contact.
    b.apply(forward(b, -0.1))
    b.advance(DT)
    b.advance(DT)
    assert 0.0 < b.clearance() < CONTACT_RELEASE_M
    drive_into(b, 3.0)
    assert b.collisions == 1


def test_two_obstacles_are_two_collisions() -> None:
    ahead = Circle(n_m=10.0, e_m=0.0, radius_m=1.0)
    behind = Circle(n_m=-10.0, e_m=0.0, radius_m=1.0)
    b = board(world=World([ahead, behind]))
    drive_into(b, 10.0)
    for _ in range(round(15.0 / DT)):
        b.apply(forward(b, -0.5))
        b.advance(DT)
        assert b.clearance() > 0.0
    assert b.collisions == 2
    assert b.truth().n_m == pytest.approx(-10.0 + 1.0 + 0.25, abs=0.05)


def test_passing_an_obstacle_is_no_collision_and_tracks_clearance() -> None:
    tree = Circle(n_m=10.0, e_m=1.0, radius_m=0.5)
    b = board(world=World([tree]))
    low = math.inf
    for _ in range(round(12.0 / DT)):
        b.apply(forward(b))
        b.advance(DT)
        low = min(low, b.last_clearance_m)
    assert b.collisions == 0
    # Passing abeam: 1 m − 0.5 m radius − half the width.
    assert low == pytest.approx(1.0 - 0.5 - 0.5 * DifferentialDrive().width_m, abs=1e-3)
    assert b.truth().n_m > 15.0


def test_an_empty_world_reports_infinite_clearance() -> None:
    b = board()
    commanded(b, 2.0)
    assert b.clearance() == math.inf
    assert b.last_clearance_m == math.inf
    assert b.collisions == 0


def test_ackermann_footprint_is_centred_half_a_wheelbase_ahead() -> None:
    model = Ackermann(wheelbase_m=0.6)
    b = board(model)
    assert b.footprint.forward_offset_m == pytest.approx(0.3)
    assert (b.footprint.length_m, b.footprint.width_m) == (model.length_m, model.width_m)
    assert board().footprint.forward_offset_m == 0.0


# ---------------------------------------------------------------------------
# Samples and determinism


def test_samples_come_from_the_truth_at_the_board_time() -> None:
    b = board(yaw_rad=math.radians(30.0))
    commanded(b, 1.0)
    samples = b.samples()
    kinds = {type(s) for s in samples}
    assert kinds == {GpsSample, ImuSample, WheelSample}
    truth = b.truth()
    for s in samples:
        assert s.time_s == pytest.approx(b.time_s, abs=1e-9)
        if isinstance(s, ImuSample):
            # The compass points to magnetic north: the place's declination off true north.
            magnetic = math.atan2(-s.mag_y_ga, s.mag_x_ga) + b.sensors.declination_rad
            assert magnetic == pytest.approx(truth.yaw_rad)
        if isinstance(s, WheelSample):
            assert s.left_m == truth.left_wheel_m


def test_same_seed_same_run() -> None:
    def run(seed: int) -> list[tuple[float, ...]]:
        b = board(
            seed=seed, profile="consumer", physics=PhysicsConfig(slip_mean=0.02, slip_std=0.05)
        )
        out: list[tuple[float, ...]] = []
        for _ in range(200):
            b.apply(forward(b))
            b.advance(DT)
            t = b.truth()
            out.append((t.n_m, t.left_wheel_m, t.right_wheel_m))
            out.extend((s.time_s,) for s in b.samples())
        return out

    assert run(1) == run(1)
    assert run(1) != run(2)


# -- Sonars ----------------------------------------------------------------------------------


def sonar_board(
    world: World, sonar: SonarConfig | None, profile: str = "consumer"
) -> SimulatedBoard:
    return SimulatedBoard(
        DifferentialDrive(), world, FRAME, PROFILES[profile], np.random.default_rng(4), sonar=sonar
    )


def drive(b: SimulatedBoard, seconds: float) -> list[list[SensorSample]]:
    steps = []
    for _ in range(round(seconds / DT)):
        b.apply(forward(b, 0.3))
        b.advance(DT)
        steps.append(b.samples())
    return steps


def test_fitting_sonars_leaves_every_other_sample_as_it_was() -> None:
    world = World([Circle(n_m=3.0, e_m=0.0, radius_m=0.3)])
    plain = drive(sonar_board(world, None), 3.0)
    fitted = drive(sonar_board(world, default_sonar(DifferentialDrive())), 3.0)
    others = [[s for s in step if not isinstance(s, RangeSample)] for step in fitted]
    assert others == plain
    assert not any(isinstance(s, RangeSample) for step in plain for s in step)


def test_the_board_reports_sonar_readings_in_time_order() -> None:
    model = DifferentialDrive()
    world = World([Circle(n_m=1.8, e_m=0.0, radius_m=0.3)])
    b = SimulatedBoard(
        model, world, FRAME, PROFILES["ideal"], np.random.default_rng(0), sonar=default_sonar(model)
    )
    steps, norths = [], []
    for _ in range(50):
        b.apply(forward(b, 0.3))
        b.advance(DT)
        steps.append(b.samples())
        norths.append(b.truth().n_m)
    ranges = [s for step in steps for s in step if isinstance(s, RangeSample)]
    assert {s.sensor_id for s in ranges} == set(range(7))
    times = [s.time_s for step in steps for s in step]
    assert times == sorted(times)  # ideal GPS has no latency: the whole stream is in order
    # The front sonar, half a body length ahead of the reference point, reads the post's
    # near side from where the rover is at that step.
    ahead = 0
    for step, north in zip(steps, norths, strict=True):
        for s in step:
            if isinstance(s, RangeSample) and s.sensor_id == 2:
                assert s.echo
                assert s.distance_m == pytest.approx(1.8 - 0.3 - north - model.length_m / 2)
                ahead += 1
    assert ahead >= 5
    side = [s for s in ranges if s.sensor_id in (5, 6)]
    assert side and not any(s.echo for s in side)
