"""The EKF (:mod:`autopilot.ekf`): alignment, accuracy on simulated sensor streams, GPS
latency, glitches and resets, GPS loss, and bad input.

The streams come from the simulator's own sensor models (:class:`sitl.sensors.SensorSuite`)
driven by its kinematics at constant wheel setpoints, so the truth is known at every
sample. Everything is seeded; nothing reads a clock.
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import cache
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray
from samples import gps_fix, level_imu

from autopilot.angles import wrap_pi
from autopilot.ekf import GLITCH_RESET_S, GYRO_RANGE_RADPS, SCALE, Ekf, EkfConfig
from autopilot.estimator import (
    GPS_PERIOD_MAX_S,
    GPS_RECENT_S,
    EstimatorEvent,
    EstimatorHealth,
    GpsPeriod,
)
from autopilot.geodesy import GeoPoint, LocalFrame
from autopilot.messages import (
    GpsFixType,
    GpsSample,
    ImuSample,
    RangeSample,
    SensorSample,
    WheelCommand,
    WheelSample,
)
from autopilot.orientation import board_rotation
from autopilot.parameters import default_store
from autopilot.vehicle_model import DifferentialDrive
from sitl.physics import Kinematics, PhysicsConfig, TruthState
from sitl.sensors import PROFILES, SensorProfile, SensorSuite

ORIGIN = GeoPoint(lat_deg=40.95585, lon_deg=-76.8845, alt_m=140.0)
FRAME = LocalFrame(ORIGIN)
MODEL = DifferentialDrive()
DT_S = 0.02  # the IMU and wheel rate of the profiles, and the control rate
#: The consumer kit in a world without declination (the EKF here is told of none).
CONSUMER = dataclasses.replace(PROFILES["consumer"], mag_declination_from_location=False)
NO_DRIFT = dataclasses.replace(CONSUMER, gps_drift_m=0.0)
PROFILE_BY_NAME = {"consumer": CONSUMER, "no_drift": NO_DRIFT}
#: Wheel speeds (m/s, left and right) of the test drives; left faster turns right.
PATHS = {
    "straight": (2.0, 2.0),
    "circle": (2.04, 1.96),  # 0.2 rad/s at 2 m/s: a 10 m radius
    "gentle_turn": (2.02, 1.98),  # 0.1 rad/s
}
SETTLE_S = 10.0  # accuracy is measured after the filter has settled

Floats = NDArray[np.float64]


# -- simulated drives --------------------------------------------------------------------


@dataclass(frozen=True, slots=True, kw_only=True)
class Tick:
    """One control cycle of a simulated drive: the truth and the samples due then."""

    truth: TruthState
    samples: tuple[SensorSample, ...]
    gyro_bias_radps: float  # the simulated gyro's true bias at this instant


#: A drive: (start time s, left m/s, right m/s) segments, in time order.
Segments = tuple[tuple[float, float, float], ...]


@cache
def drive(
    profile: SensorProfile,
    seed: int,
    duration_s: float,
    segments: Segments,
    *,
    yaw_rad: float = 0.0,
    gps_off: tuple[float, float] | None = None,
) -> tuple[Tick, ...]:
    """The samples of a simulated drive at constant wheel setpoints per segment."""
    rng = np.random.default_rng(seed)
    k = Kinematics(MODEL, PhysicsConfig(), rng, yaw_rad=yaw_rad)
    suite = SensorSuite(profile, FRAME, rng, ORIGIN.alt_m)
    top = MODEL.wheel_speed_max_mps
    ticks: list[Tick] = []
    for _ in range(round(duration_s / DT_S)):
        now = k.time_s
        _, left, right = [s for s in segments if s[0] <= now + 1e-9][-1]
        k.apply(WheelCommand(time_s=now, left_norm=left / top, right_norm=right / top))
        if gps_off is not None:
            suite.set_gps_enabled(not gps_off[0] <= now < gps_off[1])
        samples = tuple(suite.samples(k))
        ticks.append(Tick(truth=k.truth(), samples=samples, gyro_bias_radps=suite._gyro_bias))
        k.step(DT_S)
    return tuple(ticks)


def steady(path: str) -> Segments:
    left, right = PATHS[path]
    return ((0.0, left, right),)


@dataclass(frozen=True, slots=True, kw_only=True)
class Fix:
    """What handling one GPS sample did."""

    time_s: float
    pos_test_ratio: float
    moved_m: float  # how far the state's position moved while handling it
    glitch: bool
    true_n_m: float
    true_e_m: float
    gps_n_m: float
    gps_e_m: float


@dataclass(frozen=True, slots=True, kw_only=True)
class Trace:
    """The EKF fed with a drive, cycle by cycle (columns as named)."""

    time_s: Floats
    truth: Floats  # n, e, yaw, speed
    pose: Floats  # the output pose: n, e, yaw, speed
    state: Floats  # the state: n, e, yaw, bias
    true_bias: Floats
    health: tuple[EstimatorHealth, ...]
    events: tuple[EstimatorEvent, ...]
    fixes: tuple[Fix, ...]
    ekf: Ekf

    def at(self, t: float) -> int:
        """Index of the first cycle at or after ``t``."""
        return int(np.searchsorted(self.time_s, t - 1e-9))

    def pos_err(self) -> Floats:
        return np.hypot(self.pose[:, 0] - self.truth[:, 0], self.pose[:, 1] - self.truth[:, 1])

    def yaw_err(self) -> Floats:
        return (self.pose[:, 2] - self.truth[:, 2] + math.pi) % (2.0 * math.pi) - math.pi

    def texts(self, word: str) -> list[EstimatorEvent]:
        return [e for e in self.events if word.lower() in e.text.lower()]


Transform = Callable[[SensorSample], SensorSample]


def run(
    ticks: Sequence[Tick], config: EkfConfig | None = None, transform: Transform | None = None
) -> Trace:
    ekf = Ekf(FRAME, config)
    times, truth, pose, state, bias = [], [], [], [], []
    health: list[EstimatorHealth] = []
    events: list[EstimatorEvent] = []
    fixes: list[Fix] = []
    for tick in ticks:
        now = tick.truth.time_s
        for sample in tick.samples:
            s = sample if transform is None else transform(sample)
            if isinstance(s, GpsSample):
                n0, e0 = float(ekf.x[0]), float(ekf.x[1])
                ekf.handle(s)
                gps_n, gps_e, _ = FRAME.to_ned(s.lat_deg, s.lon_deg, s.alt_m)
                fixes.append(
                    Fix(
                        time_s=s.time_s,
                        pos_test_ratio=ekf.pos_test_ratio,
                        moved_m=math.hypot(float(ekf.x[0]) - n0, float(ekf.x[1]) - e0),
                        glitch=ekf.health(now).gps_glitch,
                        true_n_m=tick.truth.n_m,
                        true_e_m=tick.truth.e_m,
                        gps_n_m=gps_n,
                        gps_e_m=gps_e,
                    )
                )
            else:
                ekf.handle(s)
        ekf.note_time(now)
        events.extend(ekf.take_events())
        p = ekf.pose
        t = tick.truth
        times.append(now)
        truth.append((t.n_m, t.e_m, t.yaw_rad, t.speed_mps))
        pose.append((p.n_m, p.e_m, p.yaw_rad, p.speed_mps))
        state.append(tuple(float(v) for v in ekf.x[[0, 1, 2, 4]]))
        bias.append(tick.gyro_bias_radps)
        health.append(ekf.health(now))
    return Trace(
        time_s=np.array(times),
        truth=np.array(truth),
        pose=np.array(pose),
        state=np.array(state),
        true_bias=np.array(bias),
        health=tuple(health),
        events=tuple(events),
        fixes=tuple(fixes),
        ekf=ekf,
    )


def rms(x: Floats) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def gps_rmse(fixes: Sequence[Fix], after_s: float) -> float:
    """Raw GPS error against the truth when each fix arrives (what a filterless rover sees)."""
    errors = [
        math.hypot(f.gps_n_m - f.true_n_m, f.gps_e_m - f.true_e_m)
        for f in fixes
        if f.time_s >= after_s
    ]
    return rms(np.array(errors))


def offset_gps(start_s: float, end_s: float, dn_m: float, de_m: float = 0.0) -> Transform:
    """A transform moving every GPS fix received in [start_s, end_s) by (dn_m, de_m)."""

    def transform(s: SensorSample) -> SensorSample:
        if not isinstance(s, GpsSample) or not start_s <= s.time_s < end_s:
            return s
        n, e, d = FRAME.to_ned(s.lat_deg, s.lon_deg, s.alt_m)
        lat, lon, alt = FRAME.to_geodetic(n + dn_m, e + de_m, d)
        return dataclasses.replace(s, lat_deg=lat, lon_deg=lon, alt_m=alt)

    return transform


def max_step_m(trace: Trace, after_s: float) -> float:
    """The largest change of the output position from one cycle to the next."""
    i = trace.at(after_s)
    return float(np.max(np.hypot(np.diff(trace.pose[i:, 0]), np.diff(trace.pose[i:, 1]))))


def deviation_m(trace: Trace, reference: Trace) -> float:
    """The largest distance between the output positions of two runs of the same drive."""
    return float(np.max(np.hypot(*(trace.pose[:, :2] - reference.pose[:, :2]).T)))


# -- hand-made samples -------------------------------------------------------------------


def imu(
    t: float, yaw_rad: float = 0.0, gyro_radps: float = 0.0, accel_mps2: float = 0.0
) -> ImuSample:
    """An IMU sample whose compass reads heading ``yaw_rad``."""
    return level_imu(t, yaw_rad, gyro_radps, accel_mps2)


def gps(
    t: float,
    n_m: float = 0.0,
    e_m: float = 0.0,
    vel_n_mps: float = 0.0,
    vel_e_mps: float = 0.0,
    fix: GpsFixType = GpsFixType.FIX_3D,
) -> GpsSample:
    return gps_fix(FRAME, t, n_m, e_m, vel_n_mps=vel_n_mps, vel_e_mps=vel_e_mps, fix=fix)


def feed(ekf: Ekf, samples: Sequence[SensorSample]) -> None:
    for s in samples:
        ekf.handle(s)


def pose_finite(ekf: Ekf) -> bool:
    p = ekf.pose
    return all(math.isfinite(v) for v in (p.n_m, p.e_m, p.yaw_rad, p.speed_mps))


# -- origin and alignment ----------------------------------------------------------------


def test_initialises_from_the_first_fix_then_the_compass_within_a_second() -> None:
    ekf = Ekf(FRAME)
    ekf.handle(gps(0.0, 12.0, -7.0))
    assert not ekf.initialized  # no heading yet
    assert not ekf.health(0.0).initialized
    ekf.handle(imu(0.6, yaw_rad=1.2))
    assert ekf.initialized and ekf.position_valid and ekf.yaw_valid
    pose = ekf.pose
    assert pose.n_m == pytest.approx(12.0, abs=1e-6)
    assert pose.e_m == pytest.approx(-7.0, abs=1e-6)
    assert pose.yaw_rad == pytest.approx(1.2, abs=1e-9)
    assert [e.text for e in ekf.take_events()] == ["EKF: origin set, position aligned"]


def test_initialises_from_the_compass_then_the_first_fix() -> None:
    ekf = Ekf(FRAME)
    ekf.handle(imu(0.0, yaw_rad=-2.5))
    assert not ekf.initialized  # no position yet
    ekf.handle(gps(0.3, -4.0, 9.0))
    assert ekf.initialized
    pose = ekf.pose
    assert (pose.n_m, pose.e_m) == pytest.approx((-4.0, 9.0), abs=1e-6)
    assert pose.yaw_rad == pytest.approx(-2.5, abs=1e-9)
    health = ekf.health(0.3)
    assert health.initialized and health.attitude_ok and health.pos_abs_ok
    assert health.problem() is None


def test_a_fix_older_than_a_second_is_not_the_origin() -> None:
    ekf = Ekf(FRAME)
    ekf.handle(gps(0.0, 30.0, 0.0))
    ekf.handle(imu(1.5, yaw_rad=0.4))
    assert not ekf.initialized
    ekf.handle(gps(1.6, 31.0, 0.0))  # the next fix is fresh: it is the origin
    assert ekf.initialized
    assert (ekf.pose.n_m, ekf.pose.e_m) == pytest.approx((31.0, 0.0), abs=1e-6)


def test_initialised_while_moving_the_speed_starts_at_the_gps_speed() -> None:
    ekf = Ekf(FRAME)
    feed(ekf, [imu(0.0, yaw_rad=0.0), gps(0.1, 0.0, 0.0, vel_n_mps=2.0)])
    assert ekf.initialized
    assert ekf.pose.speed_mps == pytest.approx(2.0)


def test_initialised_while_reversing_the_speed_starts_negative() -> None:
    """Backing out with the compass reading north: the GPS velocity points south."""
    ekf = Ekf(FRAME)
    feed(ekf, [imu(0.0, yaw_rad=0.0), gps(0.1, 0.0, 0.0, vel_n_mps=-1.5)])
    assert ekf.initialized
    assert ekf.pose.speed_mps == pytest.approx(-1.5)


def test_one_fix_never_aligns_the_heading_from_gps_course() -> None:
    """Leaving a parking place, the first fix's course is not the heading."""
    ekf = Ekf(FRAME, EkfConfig(use_compass=False))
    feed(ekf, [imu(0.0, yaw_rad=0.0), gps(0.1, 0.0, 0.0, vel_n_mps=2.0)])
    assert ekf.initialized and not ekf.yaw_valid


def test_gps_alone_never_initialises_a_compass_heading_ekf() -> None:
    ekf = Ekf(FRAME)
    feed(ekf, [gps(0.2 * i, 0.0, 0.0) for i in range(20)])
    assert not ekf.initialized
    assert ekf.health(4.0).problem() == "EKF not initialised"


def drive_fixes(
    ekf: Ekf,
    start: tuple[float, float, float, float],
    speed: float,
    turn_radps: float,
    seconds: float,
    *,
    velocity: bool,
) -> tuple[float, float, float, float]:
    """Drive on a circle (or straight) with 5 Hz fixes, the compass reading north.

    ``start`` and the result are (time, n, e, heading); without ``velocity`` the
    receiver reports positions only.
    """
    t, n, e, heading = start
    for _ in range(round(seconds / 0.2)):
        for _ in range(10):
            t += DT_S
            heading += turn_radps * DT_S
            n += speed * math.cos(heading) * DT_S
            e += speed * math.sin(heading) * DT_S
            ekf.handle(imu(t, yaw_rad=0.0, gyro_radps=turn_radps))
        fix = gps(t, n, e, speed * math.cos(heading), speed * math.sin(heading))
        if not velocity:
            fix = dataclasses.replace(fix, vel_n_mps=0.0, vel_e_mps=0.0, velocity_valid=False)
        ekf.handle(fix)
    return t, n, e, heading


@pytest.mark.parametrize("velocity", [True, False])
def test_gps_course_heading_waits_for_a_consistent_straight(velocity: bool) -> None:
    """EK3_SRC1_YAW = GPS course: not while manoeuvring, and once on a straight."""
    ekf = Ekf(FRAME, EkfConfig(use_compass=False))
    # Out of the parking place: a tight turn at 1.5 m/s for 6 s.
    state = drive_fixes(ekf, (0.0, 0.0, 0.0, 0.0), 1.5, 0.4, 6.0, velocity=velocity)
    assert ekf.initialized and not ekf.yaw_valid
    # Then straight on: aligned within the window, to the course.
    t, _, _, heading = drive_fixes(ekf, state, 2.0, 0.0, 6.0, velocity=velocity)
    assert ekf.yaw_valid
    assert abs(wrap_pi(ekf.pose.yaw_rad - heading)) < math.radians(1.0)
    assert ekf.pose.speed_mps == pytest.approx(2.0, abs=0.15)
    texts = [e.text for e in ekf.take_events()]
    assert texts.count("EKF: heading aligned from GPS course") == 1
    assert not ekf.health(t).compass_ok  # the compass is not a source


def test_every_fix_of_a_straight_enters_the_course_window() -> None:
    """The course is evaluated once a second, but the window keeps every fix of the
    straight, so each evaluation sees the whole of it."""
    ekf = Ekf(FRAME, EkfConfig(use_compass=False))
    drive_fixes(ekf, (0.0, 0.0, 0.0, 0.0), 2.0, 0.0, 12.0, velocity=False)
    assert ekf.yaw_valid
    # 5 Hz over the last ALIGN_WINDOW_S (10 s), both ends within it.
    assert 49 <= len(ekf._course_fixes) <= 51


def test_gps_course_alignment_on_a_simulated_drive() -> None:
    """Slow (0.6 m/s) for 4 s heading east, then 2 m/s: aligned once the course is
    consistent over a distance long against the GPS noise, then the heading follows
    the truth."""
    ticks = drive(CONSUMER, 5, 30.0, ((0.0, 0.6, 0.6), (4.0, 2.0, 2.0)), yaw_rad=math.radians(90.0))
    trace = run(ticks, EkfConfig(use_compass=False))
    aligned = [h.attitude_ok for h in trace.health]
    first = aligned.index(True)
    assert trace.time_s[first] > 4.0  # not while slow
    assert all(aligned[first:])
    assert trace.ekf.last_gps is not None
    err = np.degrees(trace.yaw_err()[first:])
    assert float(np.max(np.abs(err[:5]))) < 10.0  # the course, not the initial guess of 0
    assert rms(err[trace.at(10.0) - first :]) < 3.0
    assert len(trace.texts("aligned from GPS course")) == 1


def positions_only(sample: SensorSample) -> SensorSample:
    """The sample, a GPS fix without its velocity (a receiver that reports none)."""
    if isinstance(sample, GpsSample):
        return dataclasses.replace(sample, velocity_valid=False)
    return sample


@pytest.mark.parametrize("seed", [1, 3])
def test_a_course_within_its_own_noise_of_the_heading_does_not_align_it_again(seed: int) -> None:
    """No compass, positions only: each straight's chord course is a few degrees noisy.
    Once aligned, a course that agrees with the heading within both their doubts is a
    measurement (fused as one), not a reason to set the heading to it again. Before,
    with the heading's doubt alone, seeds 1 and 3 were aligned 9 and 10 times and
    left 9.6° and 12.0° off at worst."""
    segments = ((0.0, 2.0, 2.0), (30.0, 2.04, 1.96), (45.0, 2.0, 2.0), (75.0, 1.96, 2.04))
    trace = run(
        drive(CONSUMER, seed, 120.0, segments), EkfConfig(use_compass=False), positions_only
    )
    assert len(trace.texts("aligned from GPS course")) == 1
    err = np.abs(np.degrees(trace.yaw_err()[trace.at(SETTLE_S) :]))
    assert float(np.max(err)) < 5.0


#: Forward, a long straight in reverse, forward again and in reverse again (wheel speeds,
#: m/s): every straight long enough for the GPS course to be taken.
THERE_AND_BACK: Segments = (
    (0.0, 2.0, 2.0),
    (25.0, -1.0, -1.0),
    (50.0, 1.5, 1.5),
    (62.0, -1.0, -1.0),
    (80.0, 2.0, 2.0),
)


@pytest.mark.parametrize("compass", [True, False], ids=["compass", "course"])
@pytest.mark.parametrize("wheels", [True, False], ids=["wheels", "no_wheels"])
def test_driving_in_reverse_keeps_the_heading(compass: bool, wheels: bool) -> None:
    """A GPS course driven in reverse points against the heading: the heading is not
    turned about to it, the compass is not rejected for it, and the position holds.
    Before, each straight in reverse turned the heading by 180°, rejected the
    compass, and brought glitches and resets of up to 20 m."""
    ticks = drive(CONSUMER, 1, 95.0, THERE_AND_BACK)
    trace = run(ticks if wheels else without_wheels(ticks), EkfConfig(use_compass=compass))
    settled_from = trace.at(SETTLE_S)
    assert float(np.max(np.abs(np.degrees(trace.yaw_err()[settled_from:])))) < 5.0
    assert float(np.max(trace.pos_err()[settled_from:])) < 2.0
    reversing = trace.truth[:, 3] < -0.5
    assert np.all(trace.pose[reversing, 3] < 0.0)  # the speed is negative throughout
    assert not trace.texts("off the GPS course")
    assert not trace.texts("glitch") and not trace.texts("reset")
    assert len(trace.texts("aligned from GPS course")) == (0 if compass else 1)


#: Standing, backing out of a parking place, standing, then off forward.
BACK_OUT: Segments = ((0.0, 0.0, 0.0), (5.0, -1.0, -1.0), (20.0, 0.0, 0.0), (23.0, 2.0, 2.0))


@pytest.mark.parametrize("wheels", [True, False], ids=["wheels", "accelerometer"])
def test_a_course_driven_in_reverse_first_aligns_the_heading_the_right_way(wheels: bool) -> None:
    """No compass, and the first straight is driven in reverse: the wheels, or without
    them the accelerometer (its speed mirrors the GPS speed as the vehicle backs
    off), say so, and the heading is aligned against the course, not along it."""
    ticks = drive(CONSUMER, 1, 35.0, BACK_OUT)
    trace = run(ticks if wheels else without_wheels(ticks), EkfConfig(use_compass=False))
    aligned = trace.texts("aligned from GPS course")
    assert aligned and aligned[0].time_s < 20.0  # while still in reverse
    first = trace.at(aligned[0].time_s)
    err = np.abs(np.degrees(trace.yaw_err()))
    assert float(np.max(err[first:])) < 5.0
    assert float(np.max(trace.pos_err()[first:])) < 2.0


def test_the_accelerometer_says_nothing_of_the_way_at_a_steady_speed() -> None:
    """A straight driven at one speed: its integral is a line the fit takes into the
    bias term, so neither way is told (and the heading is assumed forward)."""
    ticks = without_wheels(drive(CONSUMER, 2, 30.0, ((0.0, -1.0, -1.0),)), after_s=5.0)
    trace = run(ticks, EkfConfig(use_compass=False))
    assert trace.ekf._accel_direction == 0.0
    assert trace.ekf.yaw_valid
    # Taken for forward: the course's own direction, 180° off the truth.
    assert abs(np.degrees(trace.yaw_err()[-1])) > 170.0


@pytest.mark.parametrize(("seed", "heading_deg"), [(7, 150.0), (7, -150.0), (9, -150.0)])
def test_before_the_heading_is_known_the_position_follows_the_fixes(
    seed: int, heading_deg: float
) -> None:
    """No compass, driving off at 2 m/s far from the guess of north: the position was
    carried along the guess until the GPS course gave the heading, and the filter's
    position-heading covariance, linearised 150° from the truth, left the position 1.7
    and 4.4 m RMS off for the 15 s after (13.8 m at worst). Held where the fixes put it
    instead (and carried at the receiver's velocity, see below), it is within the GPS
    noise when the heading comes."""
    ticks = drive(
        NO_DRIFT, seed, 30.0, ((0.0, 0.0, 0.0), (3.0, 2.0, 2.0)), yaw_rad=math.radians(heading_deg)
    )
    trace = run(ticks, EkfConfig(use_compass=False))
    first = [h.attitude_ok for h in trace.health].index(True)
    after = trace.pos_err()[first : trace.at(trace.time_s[first] + 15.0)]
    print(f"after the alignment: {rms(after):.2f} m RMS, {float(np.max(after)):.2f} m at worst")
    assert rms(after) < 0.5
    assert float(np.max(after)) < 2.0
    assert len(trace.texts("aligned from GPS course")) == 1


POSITIONS_ONLY = dataclasses.replace(NO_DRIFT, gps_velocity=False)


@pytest.mark.parametrize(("seed", "heading_deg"), [(1, 150.0), (2, -120.0), (3, 90.0)])
@pytest.mark.parametrize(
    ("profile", "worst_before_m", "worst_after_m"),
    [(NO_DRIFT, 0.7, 0.6), (POSITIONS_ONLY, 0.95, 0.8)],
    ids=["velocity", "positions"],
)
def test_before_the_heading_is_known_the_fixes_velocity_carries_the_position(
    seed: int,
    heading_deg: float,
    profile: SensorProfile,
    worst_before_m: float,
    worst_after_m: float,
) -> None:
    """No compass, driving off at 2 m/s: until the GPS course gave the heading (3-7 s of
    driving) the position held where the fixes put it lagged them, 1.1-1.4 m RMS, and
    1.0-1.2 m at worst after. The fixes' velocity needs no heading: the receiver's own
    carries it 0.3-0.5 m off (0.45 m at worst after), that of a constant-velocity filter
    of positions alone 0.7-0.8 m (0.65 m)."""
    ticks = drive(
        profile, seed, 40.0, ((0.0, 0.0, 0.0), (3.0, 2.0, 2.0)), yaw_rad=math.radians(heading_deg)
    )
    trace = run(ticks, EkfConfig(use_compass=False))
    first = [h.attitude_ok for h in trace.health].index(True)
    before = trace.pos_err()[trace.at(3.0) : first]
    after = trace.pos_err()[first : trace.at(trace.time_s[first] + 15.0)]
    print(f"driving before the heading: {rms(before):.2f} m RMS; after: {float(np.max(after)):.2f}")
    assert trace.time_s[first] > 5.0  # driven for 2 s at least before the heading came
    assert rms(before) < worst_before_m
    assert float(np.max(after)) < worst_after_m


def test_before_the_heading_is_known_a_standing_rovers_position_is_held() -> None:
    """Standing 20 s, no compass, positions only: the fixes' own velocity is noise there
    (it carried the position 0.35-0.53 m RMS off), and the wheels say the rover stands,
    so the position is held and averages the fixes."""
    ticks = drive(POSITIONS_ONLY, 1, 25.0, ((0.0, 0.0, 0.0), (20.0, 2.0, 2.0)))
    trace = run(ticks, EkfConfig(use_compass=False))
    standing = trace.pos_err()[trace.at(3.0) : trace.at(20.0)]
    print(f"standing: {rms(standing):.2f} m RMS")
    assert rms(standing) < 0.25


def test_before_the_heading_is_known_a_jump_gives_the_fixes_velocity_nothing() -> None:
    """A fix 50 m off before the heading is known, no wheels: taken into the fixes' own
    velocity, it carried the position 8.6 m off; refused by the position's gate, the
    position stays within 1.4 m."""
    ticks = without_wheels(
        drive(POSITIONS_ONLY, 2, 30.0, ((0.0, 0.0, 0.0), (3.0, 2.0, 2.0)), yaw_rad=2.1)
    )
    trace = run(ticks, EkfConfig(use_compass=False), transform=offset_gps(5.0, 5.1, 50.0))
    first = [h.attitude_ok for h in trace.health].index(True)
    errors = trace.pos_err()[trace.at(5.0) : first]
    print(f"from the jump to the heading: {float(np.max(errors)):.2f} m at worst")
    assert trace.time_s[first] > 7.0 and float(np.max(errors)) < 2.0


# -- accuracy on simulated streams ------------------------------------------------------------


@cache
def accuracy_trace(profile: str, path: str, seed: int = 1) -> Trace:
    return run(drive(PROFILE_BY_NAME[profile], seed, 60.0, steady(path)))


def settled(trace: Trace) -> slice:
    return slice(trace.at(SETTLE_S), None)


@pytest.mark.parametrize("path", ["straight", "circle"])
def test_position_well_below_raw_gps_without_drift(path: str) -> None:
    trace = accuracy_trace("no_drift", path)
    ekf_rmse = rms(trace.pos_err()[settled(trace)])
    raw_rmse = gps_rmse(trace.fixes, SETTLE_S)
    print(f"no drift, {path}: EKF {ekf_rmse:.3f} m, raw GPS {raw_rmse:.3f} m")
    assert raw_rmse > 0.8  # the stream really is noisy
    assert ekf_rmse <= 0.6 * raw_rmse


@pytest.mark.parametrize("path", ["straight", "circle"])
def test_position_no_worse_than_raw_gps_with_drift(path: str) -> None:
    """The drift is slow and only GPS sees position: it cannot be filtered out, only
    the white part of the noise can."""
    trace = accuracy_trace("consumer", path)
    ekf_rmse = rms(trace.pos_err()[settled(trace)])
    raw_rmse = gps_rmse(trace.fixes, SETTLE_S)
    print(f"drift, {path}: EKF {ekf_rmse:.3f} m, raw GPS {raw_rmse:.3f} m")
    assert ekf_rmse <= raw_rmse


@pytest.mark.parametrize("profile", ["consumer", "no_drift"])
@pytest.mark.parametrize("path", ["straight", "circle"])
def test_heading_rmse_below_2_degrees(profile: str, path: str) -> None:
    trace = accuracy_trace(profile, path)
    heading_rmse = math.degrees(rms(trace.yaw_err()[settled(trace)]))
    print(f"{profile}, {path}: heading RMSE {heading_rmse:.2f} deg")
    assert heading_rmse <= 2.0
    # A noisy compass that changes every sample is never taken for a stuck one.
    assert not trace.ekf.compass_stuck
    assert all(h.compass_ok for h in trace.health[settled(trace)])


def test_settled_health_on_a_normal_drive() -> None:
    trace = accuracy_trace("consumer", "circle")
    for h in trace.health[settled(trace)]:
        assert h.problem() is None
        assert h.pos_test_ratio < 1.0
        assert h.time_since_gps_s < GPS_RECENT_S
    assert trace.texts("glitch") == [] and trace.texts("lost") == []


@pytest.mark.parametrize("path", ["straight", "circle"])
def test_gyro_bias_estimate_converges(path: str) -> None:
    trace = accuracy_trace("no_drift", path, seed=3)
    true_bias = trace.true_bias
    assert abs(true_bias[0]) > 0.008  # this seed's bias is large enough to see
    error = np.abs(trace.state[:, 3] - true_bias)
    assert error[0] == pytest.approx(abs(true_bias[0]), rel=0.05)  # starts at 0
    late = error[trace.at(30.0) :]
    print(f"{path}: bias {true_bias[0]:.4f} rad/s, mean error after 30 s {np.mean(late):.4f}")
    assert float(np.mean(late)) < 0.2 * abs(true_bias[0])
    assert float(np.max(late)) < 0.4 * abs(true_bias[0])


def test_each_gps_fix_is_one_fusion_epoch() -> None:
    """The docstring: an epoch per GPS fix, or every EPOCH_S *when none comes*."""
    ticks = drive(CONSUMER, 1, 12.0, steady("straight"))
    ekf = Ekf(FRAME)
    fixes = 0
    updates_at_2_s = None
    for tick in ticks:
        if tick.truth.time_s >= 2.0 and updates_at_2_s is None:
            updates_at_2_s = ekf.updates
        for s in tick.samples:
            ekf.handle(s)
            fixes += isinstance(s, GpsSample) and updates_at_2_s is not None
    assert updates_at_2_s is not None
    assert ekf.updates - updates_at_2_s == fixes


# -- GPS latency ---------------------------------------------------------------------------


def test_gps_delay_compensation_reduces_the_error_when_moving() -> None:
    """At 2 m/s a 0.1 s old fix is 0.2 m behind: taken against the present state it
    drags the estimate back along the track."""
    ticks = drive(NO_DRIFT, 1, 40.0, steady("straight"))  # due north
    with_delay = run(ticks, EkfConfig(gps_delay_s=NO_DRIFT.gps_latency_s))
    without = run(ticks, EkfConfig(gps_delay_s=0.0))
    after = with_delay.at(SETTLE_S)
    rmse_with = rms(with_delay.pos_err()[after:])
    rmse_without = rms(without.pos_err()[after:])
    lag_with = float(np.mean(with_delay.pose[after:, 0] - with_delay.truth[after:, 0]))
    lag_without = float(np.mean(without.pose[after:, 0] - without.truth[after:, 0]))
    print(
        f"latency: RMSE {rmse_with:.3f} m with GPS_DELAY 0.1 s, {rmse_without:.3f} m without; "
        f"mean along-track error {lag_with:+.3f} m vs {lag_without:+.3f} m"
    )
    assert rmse_with < rmse_without
    assert abs(lag_with) < 0.08
    assert lag_without < -0.12  # behind the truth


#: A GPS antenna 1 m ahead of the body origin and 0.5 m right of it.
ANTENNA_M = (1.0, 0.5)
#: A straight, a pivot in place for 20 s (about 1.7 rad/s), and a straight.
PIVOT: Segments = ((0.0, 2.0, 2.0), (20.0, 0.6, -0.6), (40.0, 2.0, 2.0))


@pytest.mark.parametrize("segments", [steady("circle"), PIVOT], ids=["circle", "pivot"])
def test_a_gps_antenna_off_the_origin_is_moved_to_it(segments: Segments) -> None:
    """Told where the antenna is (GPS1_POS_X/Y), the EKF estimates a drive with it a
    metre off the origin as well as one with it there. Untold, the estimate sits at the
    antenna, and a pivot's swing of the antenna (ω × r, 1.9 m/s) passes for driving."""
    at_origin = run(drive(NO_DRIFT, 1, 70.0, segments))
    ticks = drive(dataclasses.replace(NO_DRIFT, gps_antenna_m=ANTENNA_M), 1, 70.0, segments)
    told = run(ticks, EkfConfig(gps_antenna_m=ANTENNA_M))
    untold = run(ticks)
    k = at_origin.at(SETTLE_S)

    def position_m(trace: Trace) -> float:
        return rms(trace.pos_err()[k:])

    def speed_mps(trace: Trace) -> float:
        return float(np.max(np.abs(trace.pose[k:, 3] - trace.truth[k:, 3])))

    assert position_m(told) <= position_m(at_origin) + 0.02
    assert speed_mps(told) <= speed_mps(at_origin) + 0.1
    assert not told.texts("reset")
    assert position_m(untold) >= position_m(at_origin) + 0.7
    if segments is PIVOT:
        assert speed_mps(untold) > 1.0


def test_the_antennas_place_is_read_from_gps1_pos_and_must_be_finite() -> None:
    params = default_store()
    params.update({"GPS1_POS_X": -0.4, "GPS1_POS_Y": 0.25})
    assert EkfConfig.from_params(params, FRAME).gps_antenna_m == pytest.approx((-0.4, 0.25))
    with pytest.raises(ValueError, match="gps_antenna_m"):
        EkfConfig(gps_antenna_m=(math.nan, 0.0))


# -- GPS glitches and resets ----------------------------------------------------------------


IMU_25_HZ = dataclasses.replace(
    PROFILES["ideal"], imu_rate_hz=25.0, gps_latency_s=0.1, mag_declination_from_location=False
)


@pytest.mark.parametrize("path", ["straight", "gentle_turn"])
def test_a_fix_is_compared_with_the_state_at_its_own_time_between_imu_samples(path: str) -> None:
    """A 25 Hz IMU and fixes 0.1 s old at 10 Hz: the time a fix was taken falls between
    two IMU samples, 0.02 s from each. The state there is taken between them; the
    sample before it, 0.04 m behind at 2 m/s, kept the pose 2 cm off (rms 1.9 cm)."""
    ticks = drive(IMU_25_HZ, 1, 30.0, steady(path))
    trace = run(ticks)
    with_imu = [
        i
        for i, tick in enumerate(ticks)
        if tick.truth.time_s >= 10.0 and any(isinstance(s, ImuSample) for s in tick.samples)
    ]
    errors = trace.pos_err()[with_imu]
    print(f"{path}: at the IMU's samples rms {rms(errors) * 1000:.1f} mm")
    assert rms(errors) < 0.005 and float(np.max(errors)) < 0.01


RTK_WITH_VELOCITY = dataclasses.replace(
    CONSUMER, gps_noise_m=0.02, gps_drift_m=0.0, gps_vel_noise_mps=0.02
)
SPEEDS: Segments = (
    (0.0, 1.0, 1.0),
    (10.0, 2.0, 1.6),
    (20.0, 0.6, 1.0),
    (30.0, 2.0, 2.0),
    (40.0, 1.0, 1.4),
    (50.0, 2.0, 1.8),
)


def inconsistent_velocity(late_fixes: int, scale: float) -> Transform:
    """Each fix's velocity that of ``late_fixes`` fixes before, times ``scale``."""
    seen: list[tuple[float, float]] = []

    def change(s: SensorSample) -> SensorSample:
        if not isinstance(s, GpsSample):
            return s
        seen.append((s.vel_n_mps, s.vel_e_mps))
        vel_n, vel_e = seen[max(0, len(seen) - 1 - late_fixes)]
        return dataclasses.replace(s, vel_n_mps=scale * vel_n, vel_e_mps=scale * vel_e)

    return change


@pytest.mark.parametrize(("late_fixes", "scale", "worst_rms_m"), [(5, 1.0, 0.4), (0, 1.5, 0.5)])
def test_a_gps_velocity_at_odds_with_its_positions_does_not_teach_a_larger_noise(
    late_fixes: int, scale: float, worst_rms_m: float
) -> None:
    """Centimetre positions with a velocity a second late (or 1.5 times too fast): every
    innovation is the state's error, not the receiver's noise. Learned from the
    innovations alone, the position noise grew (to 0.19 m and 0.62 m), the positions
    weighed less and the estimate followed the velocity off (0.45 m and 0.83 m rms)."""
    ticks = drive(RTK_WITH_VELOCITY, 2, 60.0, SPEEDS)
    trace = run(ticks, transform=inconsistent_velocity(late_fixes, scale))
    error = rms(trace.pos_err()[trace.at(10.0) :])
    print(f"late {late_fixes}, x{scale}: rms {error:.3f} m, noise {trace.ekf._pos_var_m2:.4f} m²")
    assert trace.ekf._pos_var_m2 <= 0.01
    assert error < worst_rms_m


#: A car's RTK-class receiver that reports positions only (as the WID car's does), 5 Hz.
RTK_POSITIONS = dataclasses.replace(
    CONSUMER, gps_noise_m=0.02, gps_drift_m=0.0, gps_velocity=False, gps_reports_accuracy=False
)


def without_wheels(ticks: Sequence[Tick], after_s: float = 0.0) -> tuple[Tick, ...]:
    """The drive's ticks from ``after_s`` on, with no wheel odometry (a car's IMU and
    GNSS only)."""
    return tuple(
        dataclasses.replace(
            t, samples=tuple(s for s in t.samples if not isinstance(s, WheelSample))
        )
        for t in ticks
        if t.truth.time_s >= after_s
    )


def wheels_offset(
    speed_mps: Callable[[float], float], scale: float = 1.0
) -> Callable[[SensorSample], SensorSample]:
    """The wheels read ``scale`` times their travel, plus ``speed_mps(t)`` of turning that
    carries nothing (spinning on a stand)."""
    state = {"extra": 0.0, "last": math.nan}

    def transform(sample: SensorSample) -> SensorSample:
        if not isinstance(sample, WheelSample):
            return sample
        t = sample.time_s
        if math.isfinite(state["last"]):
            state["extra"] += speed_mps(t) * (t - state["last"])
        state["last"] = t
        return dataclasses.replace(
            sample,
            left_m=scale * sample.left_m + state["extra"],
            right_m=scale * sample.right_m + state["extra"],
        )

    return transform


#: Standing 45 s (where wheels may spin on a stand, 10 to 40 s), then driving.
STAND_THEN_DRIVE: Segments = (
    (0.0, 0.0, 0.0),
    (45.0, 2.0, 2.0),
    (70.0, 2.04, 1.96),
    (90.0, 2.0, 2.0),
)


def test_wheels_spinning_on_a_stand_teach_the_odometry_scale_nothing() -> None:
    """Wheels turning at 1 m/s on a stand while the GPS stands: each reading passed its
    gate, the speed went to 0.8 m/s, and the scale state took in the rest (2.5 times
    the true speed), so a later 15 s outage drove on a third of the speed and ended
    14.7 m off. Judged against the receiver's velocity, they slip, are not used, and
    are used again once they agree."""
    ticks = drive(CONSUMER, 2, 110.0, STAND_THEN_DRIVE, gps_off=(80.0, 95.0))
    trace = run(ticks, transform=wheels_offset(lambda t: 1.0 if 10.0 <= t < 40.0 else 0.0))
    assert abs(float(trace.ekf.x[SCALE])) < 0.05
    assert float(np.max(trace.pos_err()[trace.at(10.0) : trace.at(45.0)])) < 1.5
    assert float(trace.pos_err()[trace.at(95.0)]) < 2.0
    slipping = trace.texts("wheels slipping")
    assert len(slipping) == 1 and 10.0 < slipping[0].time_s < 12.0
    assert len(trace.texts("wheels agree with GPS again")) == 1


def test_slipping_wheels_are_used_again_without_a_gps_velocity_to_judge_them() -> None:
    """Spinning on the stand, then the GPS gone: 2 s after the last judgement the wheels
    are the only speed there is and are used again (announced); judged afresh once the
    GPS is back, they slip again."""
    ticks = drive(CONSUMER, 2, 60.0, STAND_THEN_DRIVE, gps_off=(25.0, 35.0))
    trace = run(ticks, transform=wheels_offset(lambda t: 1.0 if 10.0 <= t < 40.0 else 0.0))
    texts = [(e.time_s, e.text) for e in trace.events if "wheels" in e.text]
    assert [text.split(" (")[0].split(",")[0] for _, text in texts] == [
        "EKF: wheels slipping",
        "EKF: wheels in use again",
        "EKF: wheels slipping",
        "EKF: wheels agree with GPS again",
    ]
    assert 25.0 < texts[1][0] < 28.5  # the hold after the last fix's judgement
    assert 35.0 < texts[2][0] < 37.5  # judged afresh, not on the misses from before


def test_a_wheel_scale_error_is_still_learned_not_taken_for_slip() -> None:
    """Wheels reading 10 % long on a normal drive: below the slip threshold, the scale
    state learns them."""
    ticks = drive(CONSUMER, 2, 110.0, STAND_THEN_DRIVE)
    trace = run(ticks, transform=wheels_offset(lambda t: 0.0, scale=1.1))
    assert not trace.texts("wheels slipping")
    assert float(trace.ekf.x[SCALE]) == pytest.approx(0.1, abs=0.03)


def backwards_wheels(sample: SensorSample) -> SensorSample:
    """Encoders wired the wrong way round: every wheel counts backwards."""
    if isinstance(sample, WheelSample):
        return dataclasses.replace(sample, left_m=-sample.left_m, right_m=-sample.right_m)
    return sample


@pytest.mark.parametrize(
    ("segments", "compass"),
    [(steady("straight"), True), (((0.0, 0.0, 0.0), (5.0, 2.0, 2.0)), False)],
    ids=["compass", "accelerometer"],
)
def test_wheels_that_count_backwards_are_told_and_left_out(
    segments: Segments, compass: bool
) -> None:
    """Encoders wired backwards said the vehicle reversed: the GPS course was then taken
    turned about for the heading, 180° off, and a compass that disagreed was rejected.
    With a compass the GPS velocity along its heading tells them; without one, the
    accelerometer as the vehicle drives off. Announced, and left out."""
    config = EkfConfig(use_compass=compass)
    ticks = drive(CONSUMER, 1, 60.0, segments)
    right = run(ticks, config)
    wrong = run(ticks, config, backwards_wheels)
    k = right.at(SETTLE_S)
    heading_deg = float(np.degrees(np.max(np.abs(wrong.yaw_err()[k:]))))
    assert heading_deg < float(np.degrees(np.max(np.abs(right.yaw_err()[k:])))) + 1.0
    assert rms(wrong.pos_err()[k:]) < rms(right.pos_err()[k:]) + 0.1
    told = wrong.texts("wheels count backwards")
    assert told and told[0].time_s < 12.0 and "check the encoders" in told[0].text
    assert not wrong.texts("off the GPS course") and not right.texts("wheels")


def mounted(option: int) -> Transform:
    """The board mounted as AHRS_ORIENTATION ``option`` says with nothing told: its
    samples read in its own axes (the body's turned back by the option's rotation)."""
    rotation = board_rotation(option)
    assert rotation is not None

    def transform(sample: SensorSample) -> SensorSample:
        return rotation.imu(sample, inverse=True) if isinstance(sample, ImuSample) else sample

    return transform


#: Rolled 180°: y and z read the other way.
upside_down = mounted(8)


def test_a_board_mounted_upside_down_is_told_and_refuses_arming() -> None:
    """Upside down, the gyro turns every turn the other way: the heading went up to 180°
    off with nothing said. The IMU reading gravity upward is announced within 2 s and
    is the pre-arm failure; upright, nothing is said."""
    ticks = drive(CONSUMER, 1, 20.0, steady("circle"))
    upright = run(ticks)
    assert not upright.texts("upside down") and upright.health[-1].problem() is None
    mounted = run(ticks, transform=upside_down)
    (told,) = mounted.texts("the board is upside down")
    assert told.time_s < 2.0 and told.warning
    assert all(h.problem() == "IMU upside down: gravity reads up" for h in mounted.health[100:])
    # Turned back over, it says so (a rover righted after it rolled).
    back = run(ticks, transform=lambda s: upside_down(s) if s.time_s < 5.0 else s)
    assert back.texts("gravity downward again") and back.health[-1].upright


#: Straights of 15 s with three right-angle turns between them (right, left, right).
_QUARTER_S = math.pi / 2 / 0.2  # at the "circle" path's 0.2 rad/s
RIGHT_ANGLES: Segments = (
    (0.0, 2.0, 2.0),
    (15.0, 2.04, 1.96),
    (15.0 + _QUARTER_S, 2.0, 2.0),
    (30.0 + _QUARTER_S, 1.96, 2.04),
    (30.0 + 2 * _QUARTER_S, 2.0, 2.0),
    (45.0 + 2 * _QUARTER_S, 2.04, 1.96),
    (45.0 + 3 * _QUARTER_S, 2.0, 2.0),
)


def gyro_reversed(sample: SensorSample) -> SensorSample:
    """An IMU whose z axis is the wrong way round (the board upright)."""
    if isinstance(sample, ImuSample):
        return dataclasses.replace(sample, gyro_z_radps=-sample.gyro_z_radps)
    return sample


@pytest.mark.parametrize("compass", [True, False], ids=["compass", "course"])
def test_a_gyro_turning_against_the_gps_course_is_told(compass: bool) -> None:
    """A gyro axis the wrong way round turns every turn the other way: the heading went
    180° off with nothing said. Judged over each right-angle turn between straights
    against the GPS course, two against in a row are announced and refuse arming."""
    config = EkfConfig(use_compass=compass)
    ticks = drive(CONSUMER, 2, 95.0, RIGHT_ANGLES)
    right = run(ticks, config)
    assert not right.texts("gyro") and right.health[-1].problem() is None
    wrong = run(ticks, config, gyro_reversed)
    (told,) = wrong.texts("where the GPS course turned")
    assert told.warning and "check the IMU's axes" in told.text
    assert 45.0 < told.time_s < 55.0  # after the second turn
    assert wrong.health[-1].problem() == "Gyro turns against the GPS course"


#: The AHRS_ORIENTATION options turning the board about z by so many degrees.
YAWED = {45.0: 1, 90.0: 2, 180.0: 4, -90.0: 6}


def board_turned(deg: float) -> Transform:
    """The board mounted turned by ``deg`` about z (its x axis that far to the right of
    the body's) with nothing told: its accelerometer and compass read turned back."""
    return mounted(YAWED[deg])


@pytest.mark.parametrize("wheels", [True, False], ids=["wheels", "no_wheels"])
@pytest.mark.parametrize("path", ["straight", "circle"])
@pytest.mark.parametrize("deg", [90.0, -90.0])
def test_a_board_mounted_turned_is_told_and_refuses_arming(
    path: str, deg: float, wheels: bool
) -> None:
    """Turned about z with AHRS_ORIENTATION left at none, the forward accelerometer
    felt the turns' centripetal acceleration as speed and the compass pointed the
    heading off: on a rover, 178° off and 3 km away from a 1 km route. The specific
    force against the speed's change (the wheels', else the receiver's) and the turns
    gives the angle, up to a half turn, from the start's acceleration; it is announced,
    refuses arming, and the compass and the forward axis are left out (the wheels and
    GPS keep the position as good as level)."""
    ticks = drive(CONSUMER, 2, 30.0, steady(path))
    ticks = ticks if wheels else without_wheels(ticks)
    level = run(ticks)
    assert not level.texts("accelerometer reads") and level.health[-1].problem() is None
    # Below the half-way to 90°, and a half turn (what wheels counting backwards, or
    # reversing, would read as): not told.
    for untold in (45.0, 180.0):
        assert not run(ticks, transform=board_turned(untold)).texts("accelerometer reads")
    turned = run(ticks, transform=board_turned(deg))
    (told,) = turned.texts("accelerometer reads the vehicle's acceleration turned")
    assert told.warning and told.time_s < 2.0
    # Up to a half turn (as the wheels counting backwards would read): both said.
    one, other = (float(a) for a in re.findall(r"turned ([+-]\d+) or ([+-]\d+) deg", told.text)[0])
    assert abs(one - other) == 180.0
    assert min(abs(wrap_pi(math.radians(a - deg))) for a in (one, other)) < math.radians(10.0)
    assert turned.health[-1].problem() == "Board turned: check AHRS_ORIENTATION"
    assert turned.ekf.compass_rejected
    after = slice(turned.at(SETTLE_S), None)
    assert rms(turned.pos_err()[after]) < 1.2 * rms(level.pos_err()[after]) + 0.1


@pytest.mark.parametrize("path", ["straight", "circle"])
def test_a_board_mounted_a_half_turn_off_is_told_against_the_wheels(path: str) -> None:
    """A half turn reads as wheels counting backwards: the wheels drive forward where GPS,
    along the compass's heading, goes backwards. Rovers drive forward: it is told as the
    heading turned about, the compass is left out and its heading forgotten (the wheels
    kept, and on a straight the GPS course gives the heading the wheels' way), and it
    refuses arming; the wheels counting backwards stay told as such."""
    ticks = drive(CONSUMER, 2, 30.0, steady(path))
    turned = run(ticks, transform=board_turned(180.0))
    (told,) = turned.texts("compass heading turned about")
    assert told.warning and told.time_s < 3.0 and "check AHRS_ORIENTATION" in told.text
    assert not turned.texts("wheels count backwards")
    assert turned.health[-1].problem() == "Board turned: check AHRS_ORIENTATION"
    assert turned.ekf.compass_rejected
    if path == "straight":  # the course gives the heading, the way the wheels drive
        (aligned,) = turned.texts("heading aligned from GPS course")
        assert float(np.max(np.abs(turned.yaw_err()[turned.at(aligned.time_s) :]))) < 0.1
    wired = run(ticks, transform=backwards_wheels)
    assert wired.texts("wheels count backwards")
    assert not wired.texts("compass heading turned about")


def test_an_rtk_receivers_noise_is_learned_from_its_first_fixes() -> None:
    """The learned noise was a moving mean from EK3_POSNE_M_NSE: after 50 fixes the
    parameter still weighed a third, and a centimetre receiver was smoothed as a 0.4 m
    one for a minute. It is the mean of the fixes so far, used from the tenth."""
    trace = run(drive(RTK_POSITIONS, 1, 5.0, steady("straight")))
    print(f"after 5 s (25 fixes): {math.sqrt(trace.ekf._pos_var_m2):.3f} m")
    assert trace.ekf._pos_var_m2 < 0.1**2


@pytest.mark.parametrize("path", ["straight", "circle"])
def test_a_receiver_without_velocity_met_while_driving_gives_the_speed_at_once(path: str) -> None:
    """Started on a car already doing 2 m/s whose receiver reports positions only, the
    speed began at 0 ± 0.5 m/s, as if standing: 1–3 s after the start the estimate was
    0.65 m behind, 0.27 m until 10 s. The first fix now leaves the speed open (±3 m/s)."""
    ticks = without_wheels(drive(RTK_POSITIONS, 1, 25.0, steady(path)), after_s=10.0)
    trace = run(ticks)
    start = trace.time_s[0]
    early = slice(trace.at(start + 1.0), trace.at(start + 3.0))
    later = slice(trace.at(start + 3.0), trace.at(start + 10.0))
    speed_err = trace.pose[early, 3] - trace.truth[early, 3]
    print(
        f"{path}: 1-3 s rms {rms(trace.pos_err()[early]):.3f} m, speed {rms(speed_err):.3f} "
        f"m/s; 3-10 s {rms(trace.pos_err()[later]):.3f} m"
    )
    assert rms(speed_err) < 0.2
    assert rms(trace.pos_err()[early]) < 0.2
    assert rms(trace.pos_err()[later]) < 0.1


@pytest.mark.parametrize("delay_s", [0.4, 0.5])
def test_fixes_older_than_their_period_do_not_count_the_last_correction_again(
    delay_s: float,
) -> None:
    """Fixes 0.4 or 0.5 s old at 5 Hz, positions only, no wheels: each was taken against
    a state kept before the last two updates, so it corrected again what they had, and
    the speed swung (0.61 and 0.71 m/s rms, the position 0.56 and 0.66 m off). Kept
    states get the corrections made since: 0.04 and 0.15 m."""
    late = dataclasses.replace(RTK_POSITIONS, gps_latency_s=delay_s)
    ticks = without_wheels(drive(late, 1, 60.0, steady("straight")))
    trace = run(ticks, EkfConfig(gps_delay_s=delay_s))
    after = trace.at(SETTLE_S)
    speed_err = trace.pose[after:, 3] - trace.truth[after:, 3]
    print(f"{delay_s} s: rms {rms(trace.pos_err()[after:]):.3f} m, speed {rms(speed_err):.3f}")
    assert not trace.texts("glitch") and not trace.texts("reset")
    assert rms(trace.pos_err()[after:]) < 0.3
    assert rms(speed_err) < 0.35


def test_a_single_100_m_jump_is_rejected_then_cleared() -> None:
    ticks = drive(CONSUMER, 2, 30.0, steady("straight"))
    trace = run(ticks, transform=offset_gps(20.0, 20.1, 100.0))
    glitched = [f for f in trace.fixes if 20.0 <= f.time_s < 20.1]
    assert len(glitched) == 1
    bad = glitched[0]
    assert bad.pos_test_ratio >= 1.0
    assert bad.moved_m < 0.05
    assert bad.glitch
    after = [f for f in trace.fixes if f.time_s >= 20.1]
    assert not after[0].glitch and after[0].pos_test_ratio < 1.0
    announced = trace.texts("glitch,")
    assert len(announced) == 1 and announced[0].warning
    jump = re.search(r"(\d+) m jump rejected", announced[0].text)
    assert jump is not None and 95 <= int(jump.group(1)) <= 105
    assert len(trace.texts("glitch cleared")) == 1
    assert trace.texts("reset") == []
    # As if the bad fix had never come: one fix less of a 5 Hz stream.
    assert deviation_m(trace, run(ticks)) < 0.08
    assert max_step_m(trace, 1.0) < 0.5


def test_two_seconds_of_100_m_jumps_are_rejected_without_a_reset() -> None:
    ticks = drive(CONSUMER, 2, 30.0, steady("straight"))
    trace = run(ticks, transform=offset_gps(20.0, 22.0, 100.0))
    glitched = [f for f in trace.fixes if 20.0 <= f.time_s < 22.0]
    assert len(glitched) == 10
    assert all(f.pos_test_ratio >= 1.0 for f in glitched)
    assert all(f.moved_m < 0.05 for f in glitched)
    assert all(f.glitch for f in glitched)
    assert all(h.gps_glitch for h in trace.health[trace.at(20.1) : trace.at(22.0)])
    assert not any(h.gps_glitch for h in trace.health[trace.at(22.2) :])
    assert len(trace.texts("glitch,")) == 1
    assert len(trace.texts("glitch cleared")) == 1
    assert trace.texts("reset") == []
    # Two seconds of dead reckoning, then settled smoothly over a few EK3_TAU_OUTPUT.
    assert deviation_m(trace, run(ticks)) < 0.4
    assert max_step_m(trace, 1.0) < 0.5


@pytest.mark.parametrize("path", ["straight", "gentle_turn"])
def test_a_persistent_20_m_offset_is_accepted_with_a_reset(path: str) -> None:
    ticks = drive(CONSUMER, 2, 36.0, steady(path))
    trace = run(ticks, transform=offset_gps(20.0, math.inf, 16.0, 12.0))
    shifted = [f for f in trace.fixes if f.time_s >= 20.0]
    rejected = [f for f in shifted if f.pos_test_ratio >= 1.0]
    assert rejected and all(f.glitch for f in rejected)
    resets = trace.texts("reset")
    assert len(resets) == 1 and resets[0].warning
    assert len(trace.texts("glitch,")) == 1
    reset_s = resets[0].time_s
    assert GLITCH_RESET_S <= reset_s - rejected[0].time_s <= GLITCH_RESET_S + 0.25
    assert reset_s - 20.0 >= GLITCH_RESET_S
    # The state jumps to the offset position at once...
    i = trace.at(reset_s)
    offset_truth_n = trace.truth[i, 0] + 16.0
    offset_truth_e = trace.truth[i, 1] + 12.0
    state_off = math.hypot(trace.state[i, 0] - offset_truth_n, trace.state[i, 1] - offset_truth_e)
    assert state_off < 2.0
    before = math.hypot(
        trace.state[i - 1, 0] - trace.truth[i - 1, 0], trace.state[i - 1, 1] - trace.truth[i - 1, 1]
    )
    assert before < 2.0
    # ...while the output pose gets there smoothly, in a few EK3_TAU_OUTPUT.
    step = max_step_m(trace, 1.0)
    print(f"{path}: largest output step around the 20 m reset {step:.3f} m")
    assert step < 0.5
    assert trace.pos_err()[i] < 2.0  # the output has not jumped yet
    end = trace.at(reset_s + 6.0)
    assert (
        math.hypot(
            trace.pose[end, 0] - trace.truth[end, 0] - 16.0,
            trace.pose[end, 1] - trace.truth[end, 1] - 12.0,
        )
        < 1.5
    )
    assert not trace.health[end].gps_glitch and trace.health[end].pos_abs_ok


def test_without_output_smoothing_a_reset_jumps() -> None:
    """EK3_TAU_OUTPUT = 0: the control for the smoothing test above."""
    ticks = drive(CONSUMER, 2, 30.0, steady("straight"))
    trace = run(ticks, EkfConfig(tau_output_s=0.0), offset_gps(20.0, math.inf, 16.0, 12.0))
    assert len(trace.texts("reset")) == 1
    assert max_step_m(trace, 1.0) > 15.0


# -- GPS loss --------------------------------------------------------------------------------

OUTAGE = (30.0, 40.0)


@cache
def outage_trace(path: str, seed: int = 0) -> Trace:
    return run(drive(CONSUMER, seed, 50.0, steady(path), gps_off=OUTAGE))


@pytest.mark.parametrize("path", ["straight", "gentle_turn"])
def test_dead_reckoning_through_a_10_s_outage(path: str) -> None:
    trace = outage_trace(path)
    start, end = OUTAGE
    last_fix = max(f.time_s for f in trace.fixes if f.time_s < start)
    i_end = trace.at(end) - 1
    end_error = float(trace.pos_err()[i_end])
    print(f"{path}: position error after 10 s without GPS {end_error:.2f} m")
    assert end_error <= 1.5
    # The uncertainty grows all through the outage, and says so. A compass update may
    # shave a hair off it (heading and position errors are correlated), never more.
    var = np.array([h.pos_var_m2 for h in trace.health[trace.at(start) : i_end + 1]])
    assert np.all(np.diff(var) >= -1e-3 * var[:-1])
    assert var[-1] > 2.0 * var[0]
    assert var[-1] > 2.0 * var[0]
    for i in range(trace.at(start), i_end + 1):
        h = trace.health[i]
        assert h.pos_rel_ok
        assert h.pos_abs_ok == (trace.time_s[i] - last_fix < GPS_RECENT_S)
    assert not trace.health[trace.at(start + 1.0)].pos_abs_ok
    lost = trace.texts("GPS lost")
    assert len(lost) == 1 and lost[0].warning
    assert last_fix + GPS_RECENT_S <= lost[0].time_s <= last_fix + GPS_RECENT_S + DT_S + 1e-9


def test_the_receivers_period_sets_how_long_a_fix_is_recent() -> None:
    period = GpsPeriod()
    assert period.recent_s == GPS_PERIOD_MAX_S  # one fix: its period is not known yet
    for k in range(10):
        period.observe(0.2 * k)  # 5 Hz
    assert period.period_s == pytest.approx(0.2)
    assert period.recent_s == GPS_RECENT_S
    period.observe(1.8 + 10.0)  # a 10 s loss is not the receiver's period
    assert period.period_s == pytest.approx(0.2)
    slow = GpsPeriod()
    for k in range(10):
        slow.observe(1.0 * k)  # 1 Hz
    assert slow.recent_s == pytest.approx(2.0)


ONE_HZ = dataclasses.replace(CONSUMER, gps_rate_hz=1.0)


def jittered() -> Transform:
    """Every other fix stamped 40 ms earlier: a real receiver's period is not exact."""
    count = 0

    def shift(s: SensorSample) -> SensorSample:
        nonlocal count
        if not isinstance(s, GpsSample):
            return s
        count += 1
        return dataclasses.replace(s, time_s=s.time_s - 0.04 * (count % 2))

    return shift


def test_a_1_hz_receiver_is_not_lost_between_its_fixes() -> None:
    """A 1 Hz module's fixes are a second apart: each gap is its period, not a loss, so
    the pilot is not told "GPS lost" and "fused again" once a second, and the position
    stays absolute (armable, the AHRS health bit steady) all along."""
    trace = run(drive(ONE_HZ, 3, 60.0, steady("gentle_turn")), transform=jittered())
    assert not trace.texts("GPS lost") and not trace.texts("fused again")
    settled = trace.health[trace.at(3.0) :]
    assert all(h.pos_abs_ok and h.healthy for h in settled)
    assert float(np.max(trace.pos_err()[trace.at(10.0) :])) < 3.0


def test_a_1_hz_receiver_that_stops_is_lost_after_two_of_its_periods() -> None:
    trace = run(drive(ONE_HZ, 3, 50.0, steady("straight"), gps_off=OUTAGE))
    start = OUTAGE[0]
    last_fix = max(f.time_s for f in trace.fixes if f.time_s < start)
    lost = trace.texts("GPS lost")
    assert len(lost) == 1
    assert last_fix + 2.0 - 0.1 <= lost[0].time_s <= last_fix + 2.0 + DT_S + 0.1
    assert not trace.health[trace.at(last_fix + 2.2)].pos_abs_ok
    assert len(trace.texts("fused again")) == 1


@pytest.mark.parametrize("path", ["straight", "gentle_turn"])
def test_gps_return_reconverges_smoothly(path: str) -> None:
    trace = outage_trace(path)
    start, end = OUTAGE
    back = trace.texts("fused again")
    assert len(back) == 1 and end <= back[0].time_s <= end + 0.4
    assert max_step_m(trace, start) < 0.5
    after = trace.at(end + 5.0)
    assert rms(trace.pos_err()[after:]) < 0.8
    assert all(h.pos_abs_ok and h.problem() is None for h in trace.health[after:])


# -- the receiver's reported accuracy -------------------------------------------------------


def noisier_gps(sigma_m: float, report: bool, seed: int = 3) -> Transform:
    """A transform adding white noise of ``sigma_m`` per axis to every fix (a receiver
    worse than EK3_POSNE_M_NSE says), reporting that accuracy or nothing."""
    rng = np.random.default_rng(seed)

    def transform(s: SensorSample) -> SensorSample:
        if not isinstance(s, GpsSample):
            return s
        n, e, d = FRAME.to_ned(s.lat_deg, s.lon_deg, s.alt_m)
        dn, de = rng.normal(0.0, sigma_m, 2)
        lat, lon, alt = FRAME.to_geodetic(n + dn, e + de, d)
        accuracy = sigma_m if report else 0.0
        return dataclasses.replace(s, lat_deg=lat, lon_deg=lon, alt_m=alt, h_acc_m=accuracy)

    return transform


def test_a_receivers_reported_accuracy_sets_the_gps_noise() -> None:
    """A receiver 2.5 m noisy: told so by the receiver, the filter weighs its fixes by it
    (as ArduPilot's EKF3 does with hAcc), keeps them all and smooths them; not told, it
    takes them at EK3_POSNE_M_NSE (0.7 m), follows their noise and gates many as jumps."""
    ticks = drive(NO_DRIFT, 5, 120.0, steady("gentle_turn"))
    told = run(ticks, transform=noisier_gps(2.5, report=True))
    not_told = run(ticks, transform=noisier_gps(2.5, report=False))
    part = settled(told)
    told_rmse, not_told_rmse = rms(told.pos_err()[part]), rms(not_told.pos_err()[part])
    raw = gps_rmse(told.fixes, SETTLE_S)
    print(f"reported: {told_rmse:.2f} m, not: {not_told_rmse:.2f} m, raw GPS {raw:.2f} m")
    assert told.ekf.glitches == 0 and told.ekf.resets == 0
    assert not_told.ekf.glitches > 0
    assert told_rmse < 0.8 * not_told_rmse
    assert told_rmse < 0.5 * raw


def test_a_reported_accuracy_is_held_as_an_envelope_that_decays_in_5_s() -> None:
    """One fix reporting 8 m, then 1 m ones: a 10 m jump 1 s later is within what the
    receiver said (the envelope, as EKF3's, decays with 5 s), 30 s later a glitch."""
    ticks = drive(NO_DRIFT, 2, 60.0, steady("straight"))
    spike_s = 20.0

    def receiver(jump_at_s: float) -> Transform:
        def transform(s: SensorSample) -> SensorSample:
            if not isinstance(s, GpsSample):
                return s
            accuracy = 8.0 if spike_s <= s.time_s < spike_s + 0.2 else 1.0
            s = dataclasses.replace(s, h_acc_m=accuracy)
            return offset_gps(jump_at_s, jump_at_s + 0.2, 0.0, 10.0)(s)

        return transform

    soon = run(ticks, transform=receiver(spike_s + 1.0))
    late = run(ticks, transform=receiver(spike_s + 30.0))
    assert soon.ekf.glitches == 0
    assert late.ekf.glitches == 1


# -- bad input -------------------------------------------------------------------------------

WARM_UP_TICKS = 150  # 3 s of driving
FOLLOW_UP_TICKS = 30  # the 0.6 s after the bad sample: two epochs, three fixes


def warmed_up() -> tuple[Ekf, tuple[Tick, ...]]:
    ticks = drive(CONSUMER, 7, (WARM_UP_TICKS + FOLLOW_UP_TICKS) * DT_S, steady("circle"))
    ekf = Ekf(FRAME)
    for tick in ticks[:WARM_UP_TICKS]:
        feed(ekf, tick.samples)
    assert ekf.initialized
    return ekf, ticks[WARM_UP_TICKS:]


def first_of(kind: type[SensorSample], ticks: Sequence[Tick]) -> SensorSample:
    return next(s for t in ticks for s in t.samples if isinstance(s, kind))


def with_field(s: SensorSample, name: str, value: float) -> SensorSample:
    values: dict[str, Any] = {f.name: getattr(s, f.name) for f in dataclasses.fields(s)}
    values[name] = value
    return type(s)(**values)


def same_state(a: Ekf, b: Ekf) -> bool:
    return bool(np.array_equal(a.x, b.x) and np.array_equal(a.P, b.P)) and a.pose == b.pose


def float_fields(kind: type[SensorSample]) -> list[str]:
    return [f.name for f in dataclasses.fields(kind) if f.type in ("float", float)]


def bad_field_cases() -> list[object]:
    cases: list[object] = []
    for kind in (ImuSample, GpsSample, WheelSample):
        for name in float_fields(kind):
            for value in (math.nan, math.inf, -math.inf):
                cases.append(pytest.param(kind, name, value, id=f"{kind.__name__}-{name}-{value}"))
    return cases


@pytest.mark.parametrize(("kind", "field", "value"), bad_field_cases())
def test_a_non_finite_field_rejects_the_sample(
    kind: type[SensorSample], field: str, value: float
) -> None:
    """The bad sample is counted and leaves no trace: the filter that saw it ends exactly
    where its twin, which did not, ends after the same good samples."""
    ekf, follow = warmed_up()
    twin, _ = warmed_up()
    bad = with_field(first_of(kind, follow), field, value)
    rejected = ekf.rejected
    ekf.handle(bad)
    assert ekf.rejected == rejected + 1
    assert same_state(ekf, twin)
    for tick in follow:
        feed(ekf, tick.samples)
        feed(twin, tick.samples)
    assert same_state(ekf, twin)
    assert pose_finite(ekf)


@pytest.mark.parametrize("kind", [ImuSample, GpsSample])
def test_a_finite_but_wrong_sample_does_change_the_state(kind: type[SensorSample]) -> None:
    """The control for the test above: the comparison does see a sample that counts."""
    ekf, follow = warmed_up()
    twin, _ = warmed_up()
    good = first_of(kind, follow)
    if isinstance(good, ImuSample):
        wrong: SensorSample = dataclasses.replace(good, gyro_z_radps=good.gyro_z_radps + 0.3)
    else:
        wrong = offset_gps(0.0, math.inf, 3.0)(good)
    rejected = ekf.rejected
    ekf.handle(wrong)
    assert ekf.rejected == rejected
    for tick in follow:
        feed(ekf, tick.samples)
        feed(twin, tick.samples)
    assert not same_state(ekf, twin)


@pytest.mark.parametrize("fix", [GpsFixType.NO_GPS, GpsFixType.NO_FIX, GpsFixType.FIX_2D])
def test_gps_without_a_3d_fix_is_ignored(fix: GpsFixType) -> None:
    fresh = Ekf(FRAME)
    feed(fresh, [imu(0.0), gps(0.1, 5.0, 5.0, fix=fix)])
    assert not fresh.initialized and fresh.last_gps is None and fresh.rejected == 1
    ekf, follow = warmed_up()
    twin, _ = warmed_up()
    good = first_of(GpsSample, follow)
    assert isinstance(good, GpsSample)
    last = ekf.last_gps
    ekf.handle(offset_gps(0.0, math.inf, 30.0)(dataclasses.replace(good, fix_type=fix)))
    assert ekf.rejected == twin.rejected + 1
    assert ekf.last_gps is last
    assert same_state(ekf, twin)


@pytest.mark.parametrize("lat_lon", [(91.0, 0.0), (-90.5, 0.0), (0.0, 180.5), (0.0, -181.0)])
def test_gps_outside_the_globe_is_rejected(lat_lon: tuple[float, float]) -> None:
    ekf, _ = warmed_up()
    twin, _ = warmed_up()
    assert ekf.last_gps is not None
    lat, lon = lat_lon
    ekf.handle(dataclasses.replace(ekf.last_gps, lat_deg=lat, lon_deg=lon))
    assert ekf.rejected == twin.rejected + 1
    assert same_state(ekf, twin)


@pytest.mark.parametrize(
    "gyro", [GYRO_RANGE_RADPS, -GYRO_RANGE_RADPS, math.radians(2500.0), -1e30, 1e308]
)
def test_a_saturated_gyro_is_counted_and_the_state_stays_finite(gyro: float) -> None:
    ekf, follow = warmed_up()
    t0 = follow[0].truth.time_s
    saturated = ekf.gyro_saturated
    for i in range(100):
        ekf.handle(imu(t0 + i * DT_S, gyro_radps=gyro, accel_mps2=0.0))
    assert ekf.gyro_saturated == saturated + 100
    assert bool(np.all(np.isfinite(ekf.x))) and bool(np.all(np.isfinite(ekf.P)))
    assert pose_finite(ekf)
    assert math.isfinite(ekf.health(t0 + 2.0).yaw_var_rad2)


def test_a_gyro_just_inside_its_range_is_not_saturated() -> None:
    ekf, follow = warmed_up()
    ekf.handle(imu(follow[0].truth.time_s, gyro_radps=math.radians(1999.0)))
    assert ekf.gyro_saturated == 0


def spin_in_place(
    ekf: Ekf, t0: float, duration_s: float, rate_radps: float, compass: Callable[[float], float]
) -> float:
    """Turn on the spot at ``rate_radps`` with the compass reading ``compass(t)``; GPS
    stays put at 5 Hz. Returns the end time."""
    t = t0
    for i in range(1, round(duration_s / DT_S) + 1):
        t = t0 + i * DT_S
        ekf.handle(imu(t, yaw_rad=compass(t), gyro_radps=rate_radps))
        if i % 10 == 0:
            ekf.handle(gps(t))
        ekf.note_time(t)
    return t


def test_a_stuck_compass_is_detected_and_no_longer_fused() -> None:
    ekf = Ekf(FRAME)
    feed(ekf, [imu(0.0), gps(0.0)])
    ekf.take_events()
    turned_10_deg_s = math.radians(10.0) / 0.5
    t = spin_in_place(ekf, 0.0, 0.3, 0.5, lambda t: 0.0)
    assert not ekf.compass_stuck  # 8.6 degrees so far
    t = spin_in_place(ekf, t, 2.7, 0.5, lambda t: 0.0)
    assert ekf.compass_stuck
    assert not ekf.health(t).compass_ok
    stuck = [e for e in ekf.take_events() if "stuck" in e.text]
    assert len(stuck) == 1 and stuck[0].warning
    assert turned_10_deg_s < stuck[0].time_s < turned_10_deg_s + 0.1
    # The heading follows the gyro (1.5 rad turned), not the compass (still 0).
    assert abs(wrap_pi(ekf.pose.yaw_rad - 1.5)) < 0.15
    assert pose_finite(ekf)


def test_a_compass_that_reads_again_is_used_again() -> None:
    ekf = Ekf(FRAME)
    feed(ekf, [imu(0.0), gps(0.0)])
    t = spin_in_place(ekf, 0.0, 1.0, 0.5, lambda t: 0.0)
    assert ekf.compass_stuck
    t = spin_in_place(ekf, t, 5.0, 0.0, lambda t: 0.5 + 1e-6 * t)  # alive again, at 0.5 rad
    assert not ekf.compass_stuck and ekf.health(t).compass_ok
    assert any("compass reading again" in e.text for e in ekf.take_events())
    assert abs(wrap_pi(ekf.pose.yaw_rad - 0.5)) < 0.05


def test_a_steady_compass_on_a_vehicle_that_does_not_turn_is_not_stuck() -> None:
    ekf = Ekf(FRAME)
    feed(ekf, [imu(0.0), gps(0.0)])
    t = spin_in_place(ekf, 0.0, 20.0, 0.0, lambda t: 0.0)
    assert not ekf.compass_stuck and ekf.health(t).compass_ok


def test_one_absurd_accelerometer_sample_does_not_derail_the_filter() -> None:
    """1000 m/s² (about 100 g, beyond any MEMS accelerometer's range) in one sample."""
    ticks = drive(CONSUMER, 0, 20.0, steady("straight"))

    spiked: list[float] = []

    def spike(s: SensorSample) -> SensorSample:
        if isinstance(s, ImuSample) and s.time_s >= 10.0 - 1e-6 and not spiked:
            spiked.append(s.time_s)
            return dataclasses.replace(s, accel_x_mps2=1000.0)
        return s

    trace = run(ticks, transform=spike)
    assert len(spiked) == 1
    after = trace.at(15.0)
    assert float(np.max(np.abs(trace.pose[after:, 3] - trace.truth[after:, 3]))) < 0.5
    assert float(np.max(trace.pos_err()[after:])) < 2.0


# -- arbitrary input never makes the pose non-finite ----------------------------------------

ANY_FLOAT = st.floats(allow_nan=True, allow_infinity=True)
SMALL_TIME = st.floats(min_value=0.0, max_value=3.0)


def around(low: float, high: float) -> st.SearchStrategy[float]:
    """Mostly plausible values, sometimes anything at all."""
    return st.one_of(st.floats(min_value=low, max_value=high), ANY_FLOAT)


SAMPLES = st.one_of(
    st.builds(
        GpsSample,
        time_s=around(0.0, 3.0),
        fix_type=st.sampled_from(GpsFixType),
        lat_deg=around(ORIGIN.lat_deg - 1e-3, ORIGIN.lat_deg + 1e-3),
        lon_deg=around(ORIGIN.lon_deg - 1e-3, ORIGIN.lon_deg + 1e-3),
        alt_m=around(100.0, 200.0),
        vel_n_mps=around(-5.0, 5.0),
        vel_e_mps=around(-5.0, 5.0),
        hdop=around(0.5, 5.0),
        satellites=st.integers(0, 40),
    ),
    st.builds(
        ImuSample,
        time_s=around(0.0, 3.0),
        gyro_x_radps=ANY_FLOAT,
        gyro_y_radps=ANY_FLOAT,
        gyro_z_radps=around(-50.0, 50.0),
        accel_x_mps2=around(-20.0, 20.0),
        accel_y_mps2=ANY_FLOAT,
        accel_z_mps2=ANY_FLOAT,
        mag_x_ga=around(-0.3, 0.3),
        mag_y_ga=around(-0.3, 0.3),
        mag_z_ga=ANY_FLOAT,
    ),
    st.builds(
        WheelSample,
        time_s=around(0.0, 3.0),
        left_m=around(-10.0, 10.0),
        right_m=around(-10.0, 10.0),
    ),
)


@settings(
    derandomize=True,
    database=None,
    deadline=None,
    max_examples=400,
    suppress_health_check=[HealthCheck.too_slow],
)
@given(st.lists(SAMPLES, max_size=40))
def test_arbitrary_samples_never_make_the_pose_non_finite(samples: list[SensorSample]) -> None:
    ekf = Ekf(FRAME)
    feed(ekf, [imu(0.0), gps(0.0)])
    assert ekf.initialized
    with np.errstate(all="ignore"):
        for s in samples:
            ekf.handle(s)
            now = s.time_s if math.isfinite(s.time_s) else 0.0
            ekf.note_time(now)
            ekf.take_events()
            assert pose_finite(ekf), s
            assert bool(np.all(np.isfinite(ekf.x))), s
            ekf.health(now)


# -- gyro bias at a standstill -----------------------------------------------------------


def standing(
    bias_radps: float, seconds: float, *, left_mps: float = 0.0, right_mps: float = 0.0
) -> list[SensorSample]:
    """A rover at the origin heading 0.5 rad, its gyro reading ``bias_radps`` plus
    seeded noise (IMU and wheels at 50 Hz, GPS at 5 Hz); with wheel speeds it turns
    on the spot, its wheels rolling but the gyro still reading only its bias."""
    rng = np.random.default_rng(7)
    out: list[SensorSample] = []
    for k in range(int(seconds / DT_S)):
        t = k * DT_S
        out.append(imu(t, yaw_rad=0.5, gyro_radps=bias_radps + float(rng.normal(0.0, 0.002))))
        out.append(WheelSample(time_s=t, left_m=left_mps * t, right_m=right_mps * t))
        if k % 10 == 0:
            out.append(gps(t))
    return out


def test_a_standstill_measures_the_gyro_bias() -> None:
    """Wheels that do not turn mean a vehicle that does not turn: the gyro's mean is
    its bias, learned in seconds (the compass alone takes far longer)."""
    ekf = Ekf(FRAME)
    feed(ekf, standing(0.01, 10.0))
    bias = float(ekf.x[4])
    print(f"bias after 10 s at rest: {bias:.5f} rad/s (true 0.01)")
    assert bias == pytest.approx(0.01, abs=1e-3)
    assert ekf.glitches == 0 and ekf.resets == 0


def test_rolling_wheels_are_not_a_standstill() -> None:
    """Wheels turning (here on the spot, left back and right forward) are no standstill:
    the gyro's reading is not taken for its bias."""
    ekf = Ekf(FRAME)
    feed(ekf, standing(0.01, 10.0, left_mps=-0.3, right_mps=0.3))
    assert abs(float(ekf.x[4]) - 0.01) > 2e-3


# -- a compass whose error changes with time -----------------------------------------------


def wandering_compass_drive(seconds: float, amplitude_rad: float) -> list[SensorSample]:
    """North at 2 m/s on a straight (GPS at 5 Hz without velocity, exact; wheels and
    gyro exact), the compass off by ``amplitude_rad``·sin(2πt / 40 s): an error that
    lasts many readings and that no deviation curve of the heading follows."""
    out: list[SensorSample] = []
    for k in range(int(seconds / DT_S)):
        t = k * DT_S
        error = amplitude_rad * math.sin(2.0 * math.pi * t / 40.0)
        out.append(imu(t, yaw_rad=error))
        out.append(WheelSample(time_s=t, left_m=2.0 * t, right_m=2.0 * t))
        if k % 10 == 0:
            lat, lon, alt = FRAME.to_geodetic(2.0 * t, 0.0, 0.0)
            out.append(
                GpsSample(
                    time_s=t,
                    fix_type=GpsFixType.FIX_3D,
                    lat_deg=lat,
                    lon_deg=lon,
                    alt_m=alt,
                    vel_n_mps=0.0,
                    vel_e_mps=0.0,
                    hdop=0.8,
                    satellites=12,
                    velocity_valid=False,
                )
            )
    return out


def test_a_slowly_wandering_compass_keeps_the_heading_uncertain() -> None:
    """Fusing a slowly changing compass error at every epoch as if each reading's were
    new would make the heading far surer than the compass is; its misses against the
    GPS course on straights show how far off it runs, and the heading's variance stays
    at least that, so that a dead-reckoning sigma after it is honest."""
    ekf = Ekf(FRAME)
    feed(ekf, wandering_compass_drive(120.0, math.radians(12.0)))
    sigma_deg = math.degrees(math.sqrt(float(ekf.P[2, 2])))
    print(f"heading sigma {sigma_deg:.2f} deg against a compass wandering ±12 deg")
    assert sigma_deg > 4.0


def test_a_steady_compass_leaves_the_heading_sure() -> None:
    """A compass whose error does not wander is not held uncertain."""
    ekf = Ekf(FRAME)
    feed(ekf, wandering_compass_drive(120.0, 0.0))
    assert math.degrees(math.sqrt(float(ekf.P[2, 2]))) < 2.0


def wandering_track_drive(seconds: float, amplitude_m: float) -> list[SensorSample]:
    """North at 5 m/s on a straight (IMU exact, no wheels, GPS at 5 Hz without velocity,
    as the WID car's), the fixes moving sideways by ``amplitude_m``·sin(2πt / 4 s) while
    gyro and compass say the vehicle holds its heading: the track of trial 05's GNSS."""
    out: list[SensorSample] = []
    for k in range(int(seconds / DT_S)):
        t = k * DT_S
        out.append(imu(t))
        if k % 10 == 0:
            side = amplitude_m * math.sin(2.0 * math.pi * t / 4.0)
            out.append(dataclasses.replace(gps(t, 5.0 * t, side), velocity_valid=False))
    return out


def rmse_against_fixes(config: EkfConfig, samples: Sequence[SensorSample]) -> float:
    """The output against each fix after 30 s, as it stands once the fix is fused."""
    ekf = Ekf(FRAME, config)
    errors = []
    for s in samples:
        ekf.handle(s)
        if isinstance(s, GpsSample) and s.time_s >= 30.0:
            n, e, _ = FRAME.to_ned(s.lat_deg, s.lon_deg, s.alt_m)
            errors.append(math.hypot(ekf.pose.n_m - n, ekf.pose.e_m - e))
    return rms(np.array(errors))


def test_a_track_that_wanders_sideways_is_followed_across_not_through_the_heading() -> None:
    """A state that moves only along its heading can follow a sideways move only by
    turning, which gyro and compass forbid: it lagged the wandering track by 0.1-0.17 m
    (the old isotropic 0.05 m/√s walk, and none). The slip walk across the heading
    follows it within a few centimetres."""
    samples = wandering_track_drive(120.0, 0.3)
    exact = EkfConfig(gps_delay_s=0.0)  # the fixes here are of their own instant
    slipping = rmse_against_fixes(exact, samples)
    before = dataclasses.replace(exact, slip_walk_s=0.0, pos_walk_mps=0.05)
    old = rmse_against_fixes(before, samples)
    print(f"against the fixes: {slipping:.3f} m with the slip walk, {old:.3f} m without")
    assert slipping < 0.05
    assert old > 2.0 * slipping


def test_a_standing_vehicles_estimate_follows_its_receivers_slow_wander() -> None:
    """Standing ten minutes on the consumer kit, whose fixes wander slowly: with no walk
    of the position in every direction the estimate averaged them where they had been,
    the fixes' mean innovation grew against its spread and the position test ratio
    reached 0.75 (`FS_EKF_THRESH` is 0.8). The walk of 0.03 m/√s keeps it under
    0.55."""
    trace = run(drive(CONSUMER, 3, 600.0, ((0.0, 0.0, 0.0),)))
    ratios = [h.pos_test_ratio for h in trace.health[trace.at(SETTLE_S) :]]
    print(f"position test ratio at most {max(ratios):.2f}")
    assert max(ratios) < 0.55
    assert trace.texts("glitch") == []


def test_a_standing_vehicle_gets_no_slip_walk() -> None:
    """Slip needs speed: standing, the position's covariance is as without the walk."""
    samples: list[SensorSample] = [imu(k * DT_S) for k in range(int(10.0 / DT_S))]
    samples.insert(1, gps(DT_S))
    still, no_slip = Ekf(FRAME), Ekf(FRAME, EkfConfig(slip_walk_s=0.0))
    feed(still, samples)
    feed(no_slip, samples)
    assert still.initialized
    assert np.array_equal(still.P[:2, :2], no_slip.P[:2, :2])


# -- dispatch and the output pose ----------------------------------------------------------


def _drive_samples(kinds: dict[type[Any], type[Any]]) -> list[SensorSample]:
    """Ten seconds straight north at 1 m/s, each sample of the class ``kinds`` maps its
    own to (a subclass, say), with a range reading among them."""
    out: list[SensorSample] = []
    for k in range(501):
        t = 0.02 * k
        out.append(imu(t, yaw_rad=0.0, gyro_radps=0.001))
        out.append(WheelSample(time_s=t, left_m=1.0 * t, right_m=1.0 * t))
        out.append(RangeSample(time_s=t, sensor_id=0, distance_m=4.0, echo=True))
        if k % 5 == 0:
            out.append(gps(t, n_m=1.0 * t, vel_n_mps=1.0))
    return [
        kinds[type(s)](**{f.name: getattr(s, f.name) for f in dataclasses.fields(s)})
        if type(s) in kinds
        else s
        for s in out
    ]


def test_a_subclass_of_a_sample_kind_is_handled_as_its_kind() -> None:
    class LoggedImu(ImuSample):
        __slots__ = ()

    class LoggedWheels(WheelSample):
        __slots__ = ()

    class LoggedFix(GpsSample):
        __slots__ = ()

    plain, logged = Ekf(FRAME), Ekf(FRAME)
    feed(plain, _drive_samples({}))
    feed(
        logged,
        _drive_samples({ImuSample: LoggedImu, WheelSample: LoggedWheels, GpsSample: LoggedFix}),
    )
    assert plain.initialized and plain.updates > 40
    assert logged.updates == plain.updates
    assert logged.pose == plain.pose
    assert np.array_equal(logged.x, plain.x) and np.array_equal(logged.P, plain.P)


def test_range_readings_leave_the_estimate_alone() -> None:
    with_ranges, without = Ekf(FRAME), Ekf(FRAME)
    samples = _drive_samples({})
    feed(with_ranges, samples)
    feed(without, [s for s in samples if not isinstance(s, RangeSample)])
    assert with_ranges.pose == without.pose and with_ranges.rejected == without.rejected == 0
    assert np.array_equal(with_ranges.P, without.P)


def test_the_pose_is_built_once_per_change_of_the_state() -> None:
    ekf = Ekf(FRAME)
    samples = _drive_samples({})
    feed(ekf, samples[:-40])
    pose = ekf.pose
    assert ekf.pose is pose  # nothing moved: the same pose
    ekf.handle(imu(samples[-40].time_s + 0.02))
    moved = ekf.pose
    assert moved is not pose and moved.n_m > pose.n_m
    ekf.reset_pose(5.0, -3.0, 0.5)
    assert (ekf.pose.n_m, ekf.pose.e_m, ekf.pose.yaw_rad) == (5.0, -3.0, 0.5)
