"""Tests of the simulated sensors (:mod:`sitl.sensors`) and their noise (:mod:`sitl.noise`)."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace
from typing import TypeVar

import numpy as np
import pytest
from conftest import SCENARIO_HOME as HOME

from autopilot.angles import wrap_pi
from autopilot.geodesy import LocalFrame
from autopilot.magnetic import DEFAULT_YEAR, field
from autopilot.messages import GpsFixType, GpsSample, ImuSample, SensorSample, WheelSample
from sitl.noise import NormalStream
from sitl.physics import TruthState
from sitl.sensors import (
    FIELD_H_GA,
    FIELD_Z_GA,
    GRAVITY_MPS2,
    IDENTITY_3X3,
    PROFILES,
    SensorProfile,
    SensorSuite,
    magnetic_field,
)

FRAME = LocalFrame(HOME)
#: The bundled profiles in a world without declination: the sensor models by themselves.
IDEAL = replace(PROFILES["ideal"], mag_declination_from_location=False)
CONSUMER = replace(PROFILES["consumer"], mag_declination_from_location=False)

TruthAt = Callable[[float], TruthState]
T = TypeVar("T")


def suite(profile: SensorProfile, seed: int = 0) -> SensorSuite:
    return SensorSuite(profile, FRAME, np.random.default_rng(seed), HOME.alt_m)


def still(t: float) -> TruthState:
    return TruthState(
        time_s=t,
        n_m=0.0,
        e_m=0.0,
        yaw_rad=0.0,
        speed_mps=0.0,
        yaw_rate_radps=0.0,
        accel_fwd_mps2=0.0,
        left_wheel_m=0.0,
        right_wheel_m=0.0,
    )


def circling(t: float) -> TruthState:
    """Driving a 40 m circle clockwise at 2 m/s, away from home, speeding up slowly."""
    w = 0.05
    v = 2.0 + 0.01 * t
    yaw = wrap_pi(0.3 + w * t)
    return TruthState(
        time_s=t,
        n_m=120.0 + 40.0 * math.sin(w * t),
        e_m=-75.0 - 40.0 * math.cos(w * t),
        yaw_rad=yaw,
        speed_mps=v,
        yaw_rate_radps=w,
        accel_fwd_mps2=0.01,
        left_wheel_m=2.1 * t + 0.123456,
        right_wheel_m=1.9 * t,
    )


def north_at_10(t: float) -> TruthState:
    """Driving north at 10 m/s (fast enough that a 0.1 s latency is a metre)."""
    return replace(
        still(t), n_m=10.0 * t, speed_mps=10.0, left_wheel_m=10 * t, right_wheel_m=10 * t
    )


def collect(
    sensors: SensorSuite, truth_at: TruthAt, seconds: float, rate_hz: float = 50.0
) -> list[tuple[float, SensorSample]]:
    """Call ``samples`` at ``rate_hz`` for ``seconds``: (call time, sample) pairs."""
    out: list[tuple[float, SensorSample]] = []
    for k in range(round(seconds * rate_hz) + 1):
        t = k / rate_hz
        out.extend((t, s) for s in sensors.samples(truth_at(t)))
    return out


def of_type(pairs: list[tuple[float, SensorSample]], kind: type[T]) -> list[tuple[float, T]]:
    return [(t, s) for t, s in pairs if isinstance(s, kind)]


def gps_ned(fix: GpsSample) -> tuple[float, float]:
    n, e, _ = FRAME.to_ned(fix.lat_deg, fix.lon_deg, fix.alt_m)
    return n, e


def stationary_gps_errors(profile: SensorProfile, seed: int, fixes: int) -> np.ndarray:
    """NE errors of ``fixes`` consecutive fixes of a vehicle parked at home."""
    sensors = suite(profile, seed)
    out: list[tuple[float, float]] = []
    k = 0
    while len(out) < fixes:
        # 10 Hz calls land exactly on every 5 Hz measurement and its 0.1 s delivery.
        out.extend(gps_ned(s) for s in sensors.samples(still(0.1 * k)) if isinstance(s, GpsSample))
        k += 1
    return np.array(out)


# ---------------------------------------------------------------------------
# Ideal profile: the truth itself


def test_ideal_gps_is_the_truth() -> None:
    pairs = of_type(collect(suite(IDEAL), circling, 20.0), GpsSample)
    assert len(pairs) == 201  # 10 Hz, t = 0 included
    for t, fix in pairs:
        truth = circling(t)
        assert fix.time_s == t  # no latency
        n, e = gps_ned(fix)
        assert math.hypot(n - truth.n_m, e - truth.e_m) < 1e-6
        # On the local tangent plane: the ellipsoid falls away by d²/2R (1.5 mm at 140 m).
        assert fix.alt_m == pytest.approx(HOME.alt_m, abs=0.01)
        assert fix.vel_n_mps == pytest.approx(truth.speed_mps * math.cos(truth.yaw_rad), abs=1e-12)
        assert fix.vel_e_mps == pytest.approx(truth.speed_mps * math.sin(truth.yaw_rad), abs=1e-12)


def test_a_gps_antenna_off_the_origin_reports_its_own_place_and_swing() -> None:
    """An antenna 1 m ahead and 0.5 m right of the origin: the fixes are where it is,
    turned with the heading, and its velocity adds the swing of the turn (ω × r)."""
    sensors = suite(replace(IDEAL, gps_antenna_m=(1.0, 0.5)))
    for t, fix in of_type(collect(sensors, circling, 20.0), GpsSample):
        truth = circling(t)
        c, s = math.cos(truth.yaw_rad), math.sin(truth.yaw_rad)
        off_n, off_e = 1.0 * c - 0.5 * s, 1.0 * s + 0.5 * c
        n, e = gps_ned(fix)
        assert (n, e) == pytest.approx((truth.n_m + off_n, truth.e_m + off_e), abs=1e-6)
        w = truth.yaw_rate_radps
        assert fix.vel_n_mps == pytest.approx(truth.speed_mps * c - w * off_e, abs=1e-12)
        assert fix.vel_e_mps == pytest.approx(truth.speed_mps * s + w * off_n, abs=1e-12)
    # Facing east, standing: ahead is east and right is south.
    east = suite(replace(IDEAL, gps_antenna_m=(1.0, 0.5)))
    fixes = [s for s in east.samples(replace(still(0.0), yaw_rad=math.pi / 2))]
    fix = next(s for s in fixes if isinstance(s, GpsSample))
    assert gps_ned(fix) == pytest.approx((-0.5, 1.0), abs=1e-6)


def test_ideal_imu_is_the_truth() -> None:
    pairs = of_type(collect(suite(IDEAL), circling, 10.0), ImuSample)
    assert len(pairs) == 501  # 50 Hz
    for t, imu in pairs:
        truth = circling(t)
        assert imu.time_s == t
        compass_yaw = math.atan2(-imu.mag_y_ga, imu.mag_x_ga)
        assert wrap_pi(compass_yaw - truth.yaw_rad) == pytest.approx(0.0, abs=1e-12)
        assert imu.gyro_z_radps == truth.yaw_rate_radps
        assert imu.gyro_x_radps == 0.0 and imu.gyro_y_radps == 0.0
        assert imu.accel_x_mps2 == truth.accel_fwd_mps2
        # Turning clockwise (right) at speed: the centripetal force points right.
        assert imu.accel_y_mps2 == pytest.approx(truth.speed_mps * truth.yaw_rate_radps)
        assert imu.accel_z_mps2 == -GRAVITY_MPS2


def test_every_bundled_compass_sees_the_declination_of_its_place() -> None:
    """A perfect compass points to magnetic north, as a real one does wherever it is."""
    for profile in PROFILES.values():
        sensors = suite(profile)
        expected = field(HOME.lat_deg, HOME.lon_deg, DEFAULT_YEAR, HOME.alt_m)[0]
        assert sensors.declination_rad == pytest.approx(expected, abs=1e-12)
        assert math.degrees(sensors.declination_rad) == pytest.approx(-11.1, abs=0.5)


def test_compass_convention_facing_east() -> None:
    imu = next(s for s in suite(IDEAL).samples(replace(still(0.0), yaw_rad=math.pi / 2)))
    assert isinstance(imu, ImuSample)
    # North is to the left of a vehicle facing east: negative along the right axis.
    assert imu.mag_x_ga == pytest.approx(0.0, abs=1e-12)
    assert imu.mag_y_ga < 0.0


def test_ideal_wheels_are_the_truth() -> None:
    pairs = of_type(collect(suite(IDEAL), circling, 10.0), WheelSample)
    assert len(pairs) == 501
    for t, wheels in pairs:
        truth = circling(t)
        assert (wheels.time_s, wheels.left_m, wheels.right_m) == (
            t,
            truth.left_wheel_m,
            truth.right_wheel_m,
        )


# ---------------------------------------------------------------------------
# Consumer profile


def test_consumer_gps_is_5_hz_and_delivered_a_tenth_of_a_second_late() -> None:
    pairs = of_type(collect(suite(CONSUMER, seed=2), north_at_10, 10.0), GpsSample)
    times = [fix.time_s for _, fix in pairs]
    assert times == pytest.approx([0.1 + 0.2 * i for i in range(50)], abs=1e-9)
    for called_at, fix in pairs:
        # Handed over on the first call at or after the time it is stamped with.
        assert called_at == pytest.approx(fix.time_s, abs=1e-9)


def test_consumer_gps_position_is_that_of_the_measurement_time() -> None:
    # Without its noise, a consumer fix is exactly where the vehicle was 0.1 s before.
    quiet = replace(CONSUMER, gps_noise_m=0.0, gps_drift_m=0.0, gps_vel_noise_mps=0.0)
    pairs = of_type(collect(suite(quiet, seed=2), north_at_10, 10.0), GpsSample)
    assert len(pairs) == 50
    for _, fix in pairs:
        n, e = gps_ned(fix)
        measured = north_at_10(fix.time_s - 0.1)
        assert math.hypot(n - measured.n_m, e - measured.e_m) < 1e-6
        assert fix.vel_n_mps == pytest.approx(10.0)


def test_consumer_gps_error_is_about_a_metre_rms() -> None:
    errors = stationary_gps_errors(CONSUMER, seed=1, fixes=2000)
    rms = math.sqrt(float(np.mean(np.sum(errors * errors, axis=1))))
    # White 0.7 m and drift 0.5 m per axis: √(2·(0.49 + 0.25)) ≈ 1.22 m horizontal.
    # 2000 fixes (400 s) hold only ~3 drift time constants, hence the wide bounds.
    assert 0.7 < rms < 1.6
    # Unbiased overall: the mean is within what the drift allows.
    assert np.all(np.abs(np.mean(errors, axis=0)) < 0.6)


def test_consumer_gps_drift_is_correlated_over_time() -> None:
    def autocorrelation(errors: np.ndarray, lag: int) -> float:
        # The error's true mean is zero: no mean is removed.
        return float(np.sum(errors[:-lag] * errors[lag:]) / np.sum(errors * errors))

    lag = 50  # 10 s at 5 Hz
    drifting = autocorrelation(stationary_gps_errors(CONSUMER, seed=1, fixes=2000), lag)
    # Expected: 0.25·e^(−10/120) / 0.74 ≈ 0.31; white noise alone would give ≈ 0 ± 0.02.
    assert drifting > 0.15
    white = replace(CONSUMER, gps_drift_m=0.0)
    assert abs(autocorrelation(stationary_gps_errors(white, seed=1, fixes=2000), lag)) < 0.06


def test_consumer_gps_errors_are_recorded_for_the_metrics() -> None:
    sensors = suite(CONSUMER, seed=5)
    fixes = of_type(collect(sensors, still, 20.0, rate_hz=10.0), GpsSample)
    assert len(sensors.gps_errors_m) == len(fixes) == 100
    expected = [math.hypot(*gps_ned(fix)) for _, fix in fixes]
    assert sensors.gps_errors_m == pytest.approx(expected, abs=1e-9)


def test_a_long_running_board_keeps_no_per_fix_errors_and_the_same_fixes() -> None:
    recording, quiet = suite(CONSUMER, seed=5), suite(CONSUMER, seed=5)
    quiet.record_errors = False
    a = of_type(collect(recording, still, 20.0, rate_hz=10.0), GpsSample)
    b = of_type(collect(quiet, still, 20.0, rate_hz=10.0), GpsSample)
    assert a == b and quiet.gps_errors_m == [] and len(recording.gps_errors_m) == 100


def test_consumer_encoders_count_whole_ticks() -> None:
    ticks = CONSUMER.wheel_ticks_per_m
    assert ticks == 500.0
    pairs = of_type(collect(suite(CONSUMER), circling, 5.0), WheelSample)
    assert len(pairs) == 251
    distinct = set()
    for t, wheels in pairs:
        truth = circling(t)
        for counted, rolled in (
            (wheels.left_m, truth.left_wheel_m),
            (wheels.right_m, truth.right_wheel_m),
        ):
            count = counted * ticks
            assert count == pytest.approx(round(count), abs=1e-6)
            assert rolled - 1.0 / ticks - 1e-12 < counted <= rolled + 1e-12
            distinct.add(counted)
    assert len(distinct) > 200  # the counts move


def test_consumer_encoders_count_backwards_too() -> None:
    truth = replace(still(0.0), left_wheel_m=-0.0031, right_wheel_m=0.0031)
    wheels = next(s for s in suite(CONSUMER).samples(truth) if isinstance(s, WheelSample))
    assert wheels.left_m == pytest.approx(-0.004)
    assert wheels.right_m == pytest.approx(0.002)


def test_consumer_imu_is_noisy_but_close() -> None:
    pairs = of_type(collect(suite(CONSUMER, seed=3), still, 60.0), ImuSample)
    gyro = np.array([imu.gyro_z_radps for _, imu in pairs])
    yaw = np.array([math.atan2(-imu.mag_y_ga, imu.mag_x_ga) for _, imu in pairs])
    accel_z = np.array([imu.accel_z_mps2 for _, imu in pairs])
    # A constant bias (σ 0.005 rad/s) plus white noise of 0.003 rad/s.
    assert float(np.std(gyro)) == pytest.approx(0.003, rel=0.1)
    assert abs(float(np.mean(gyro))) < 0.02
    # Compass: 0.003 G of noise on a 0.2 G field, and a hard-iron offset of 0.004 G.
    assert float(np.std(yaw)) == pytest.approx(0.003 / 0.2, rel=0.1)
    assert abs(float(np.mean(yaw))) <= 0.004 / 0.2 + 0.002
    assert float(np.max(np.abs(yaw))) < math.radians(6.0)
    assert float(np.mean(accel_z)) == pytest.approx(-GRAVITY_MPS2, abs=0.01)


# ---------------------------------------------------------------------------
# Seeds, rates and outages


def test_same_seed_gives_identical_samples() -> None:
    first = collect(suite(CONSUMER, seed=11), circling, 5.0)
    second = collect(suite(CONSUMER, seed=11), circling, 5.0)
    assert first == second
    assert len(first) > 500


def test_different_seeds_give_different_samples() -> None:
    first = of_type(collect(suite(CONSUMER, seed=11), circling, 5.0), GpsSample)
    second = of_type(collect(suite(CONSUMER, seed=12), circling, 5.0), GpsSample)
    assert len(first) == len(second)
    assert all(a.lat_deg != b.lat_deg for (_, a), (_, b) in zip(first, second, strict=True))
    imu1 = of_type(collect(suite(CONSUMER, seed=11), still, 1.0), ImuSample)
    imu2 = of_type(collect(suite(CONSUMER, seed=12), still, 1.0), ImuSample)
    assert [s.gyro_z_radps for _, s in imu1] != [s.gyro_z_radps for _, s in imu2]


def test_every_sensor_keeps_its_own_rate() -> None:
    profile = replace(IDEAL, gps_rate_hz=4.0, imu_rate_hz=25.0, wheel_rate_hz=10.0)
    pairs = collect(suite(profile), still, 10.0, rate_hz=100.0)
    assert len(of_type(pairs, GpsSample)) == 41
    assert len(of_type(pairs, ImuSample)) == 251
    assert len(of_type(pairs, WheelSample)) == 101


def test_no_sample_is_from_the_future_and_each_sensor_moves_forward() -> None:
    sensors = suite(CONSUMER, seed=4)
    last: dict[type, float] = {}
    for k in range(900):
        t = k / 30.0  # a control rate that does not divide the sensors' periods
        for sample in sensors.samples(circling(t)):
            assert sample.time_s <= t + 1e-9
            assert sample.time_s > last.get(type(sample), -math.inf)
            last[type(sample)] = sample.time_s
    assert set(last) == {GpsSample, ImuSample, WheelSample}


@pytest.mark.parametrize("profile", [IDEAL, CONSUMER], ids=lambda p: p.name)
def test_gps_outage_stops_fixes_and_recovery_resumes_them(profile: SensorProfile) -> None:
    sensors = suite(profile, seed=9)
    before = of_type(collect(sensors, still, 2.0), GpsSample)
    assert before
    sensors.set_gps_enabled(False)
    during: list[GpsSample] = []
    for k in range(1, 501):  # 10 s more
        t = 2.0 + k * 0.02
        during.extend(s for s in sensors.samples(still(t)) if isinstance(s, GpsSample))
    assert during == []
    # The IMU and the encoders carry on meanwhile.
    assert any(isinstance(s, ImuSample) for s in sensors.samples(still(12.02)))
    sensors.set_gps_enabled(True)
    after: list[GpsSample] = []
    for k in range(2, 101):
        t = 12.0 + k * 0.02
        after.extend(s for s in sensors.samples(still(t)) if isinstance(s, GpsSample))
    assert len(after) == pytest.approx(2.0 * profile.gps_rate_hz, abs=1)
    assert all(fix.time_s > 12.0 for fix in after)


# ---------------------------------------------------------------------------
# NormalStream


def test_normal_stream_is_seeded_and_scaled() -> None:
    a = NormalStream(np.random.default_rng(5), block=16)
    b = NormalStream(np.random.default_rng(5), block=16)
    xs = [a.normal(2.0) for _ in range(100)]  # crosses several blocks
    assert xs == [b.normal(2.0) for _ in range(100)]
    reference = np.random.default_rng(5).standard_normal(112)[:100] * 2.0
    assert xs == pytest.approx(reference.tolist(), rel=1e-15)
    # σ = 0 draws nothing: the stream is where it was.
    assert a.normal(0.0) == 0.0
    assert a.normal(1.0) == b.normal(1.0)


def test_normal_stream_statistics() -> None:
    stream = NormalStream(np.random.default_rng(8))
    xs = np.array([stream.normal(0.5) for _ in range(20000)])
    assert float(np.std(xs)) == pytest.approx(0.5, rel=0.03)
    assert abs(float(np.mean(xs))) < 0.02


# ---------------------------------------------------------------------------
# Slopes: the accelerometer, gyro and compass in a tilted body

FIELD = PROFILES["field"]


def imu_of(sensors: SensorSuite, truth: TruthState) -> ImuSample:
    return next(s for s in sensors.samples(truth) if isinstance(s, ImuSample))


def tilt_compensated_heading(imu: ImuSample) -> float:
    """The heading a tilt-compensating autopilot gets from the accelerometer and compass."""
    roll = math.atan2(-imu.accel_y_mps2, -imu.accel_z_mps2)
    pitch = math.atan2(imu.accel_x_mps2, math.hypot(imu.accel_y_mps2, imu.accel_z_mps2))
    cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    mx, my, mz = imu.mag_x_ga, imu.mag_y_ga, imu.mag_z_ga
    level_x = cp * mx + sp * (sr * my + cr * mz)
    level_y = cr * my - sr * mz
    return math.atan2(-level_y, level_x)


def test_standing_nose_up_the_accelerometer_feels_the_slope() -> None:
    theta = math.radians(4.5)
    truth = replace(still(0.0), pitch_rad=theta, accel_fwd_mps2=0.3)
    imu = imu_of(suite(IDEAL), truth)
    assert imu.accel_x_mps2 == pytest.approx(0.3 + GRAVITY_MPS2 * math.sin(theta))
    assert imu.accel_y_mps2 == pytest.approx(0.0, abs=1e-12)
    assert imu.accel_z_mps2 == pytest.approx(-GRAVITY_MPS2 * math.cos(theta))
    # 0.77 m/s² at 4.5°: what the real recordings' hills showed.
    assert 0.7 < imu.accel_x_mps2 - 0.3 < 0.8


def test_rolled_right_side_down_the_accelerometer_reads_left() -> None:
    theta, phi = math.radians(3.0), math.radians(6.0)
    imu = imu_of(suite(IDEAL), replace(still(0.0), pitch_rad=theta, roll_rad=phi))
    g = GRAVITY_MPS2
    assert imu.accel_y_mps2 == pytest.approx(-g * math.sin(phi) * math.cos(theta))
    assert imu.accel_z_mps2 == pytest.approx(-g * math.cos(phi) * math.cos(theta))
    assert math.sqrt(imu.accel_x_mps2**2 + imu.accel_y_mps2**2 + imu.accel_z_mps2**2) == (
        pytest.approx(g)
    )


def test_the_gyro_reads_body_rates_on_a_slope() -> None:
    theta, phi = math.radians(5.0), math.radians(-4.0)
    truth = replace(
        still(0.0),
        pitch_rad=theta,
        roll_rad=phi,
        yaw_rate_radps=0.4,
        pitch_rate_radps=0.05,
        roll_rate_radps=-0.02,
    )
    imu = imu_of(suite(IDEAL), truth)
    assert imu.gyro_x_radps == pytest.approx(-0.02 - 0.4 * math.sin(theta))
    assert imu.gyro_y_radps == pytest.approx(
        0.05 * math.cos(phi) + 0.4 * math.sin(phi) * math.cos(theta)
    )
    assert imu.gyro_z_radps == pytest.approx(
        -0.05 * math.sin(phi) + 0.4 * math.cos(phi) * math.cos(theta)
    )
    # Turning steadily on the slope: less than the heading's rate, as the yaw axis leans.
    steady = imu_of(suite(IDEAL), replace(truth, pitch_rate_radps=0.0, roll_rate_radps=0.0))
    assert 0.39 < steady.gyro_z_radps < 0.4


@pytest.mark.parametrize("yaw_deg", [0.0, 37.0, 90.0, 160.0, -120.0])
def test_the_compass_tilts_with_the_body_and_tilt_compensation_undoes_it(yaw_deg: float) -> None:
    yaw = math.radians(yaw_deg)
    truth = replace(
        still(0.0), yaw_rad=yaw, pitch_rad=math.radians(6.0), roll_rad=math.radians(-3.0)
    )
    imu = imu_of(suite(IDEAL), truth)
    assert wrap_pi(tilt_compensated_heading(imu) - yaw) == pytest.approx(0.0, abs=1e-12)
    level = imu_of(suite(IDEAL), replace(still(0.0), yaw_rad=yaw))
    assert math.hypot(imu.mag_x_ga - level.mag_x_ga, imu.mag_y_ga - level.mag_y_ga) > 0.02


def test_gps_altitude_follows_the_ground() -> None:
    fix = next(
        s for s in suite(IDEAL).samples(replace(still(0.0), d_m=-3.5)) if isinstance(s, GpsSample)
    )
    assert fix.alt_m == pytest.approx(HOME.alt_m + 3.5, abs=0.01)


def test_level_samples_are_computed_as_before() -> None:
    """The tilted model on level ground agrees with the original one (and no new path runs)."""
    plain, tilted = suite(CONSUMER, seed=3), suite(CONSUMER, seed=3)
    tilted._plain = False  # force the general path
    for t in np.arange(0.0, 5.0, 0.02):
        a, b = imu_of(plain, circling(float(t))), imu_of(tilted, circling(float(t)))
        for name in ImuSample.__slots__:
            assert getattr(a, name) == pytest.approx(getattr(b, name), abs=1e-15), name


# ---------------------------------------------------------------------------
# Compass: declination, hard and soft iron


def compass_error_deg(sensors: SensorSuite, yaw_deg: float) -> float:
    """The compass heading's error at ``yaw_deg`` (an IMU sample made on demand)."""
    imu = sensors._imu(replace(still(0.0), yaw_rad=math.radians(yaw_deg)))
    return math.degrees(wrap_pi(math.atan2(-imu.mag_y_ga, imu.mag_x_ga) - math.radians(yaw_deg)))


HEADINGS_DEG = list(range(-180, 180, 10))


def test_declination_turns_every_heading_by_the_same_angle() -> None:
    sensors = suite(replace(IDEAL, mag_declination_deg=10.0))
    # The field points 10° east of north: a perfect compass reads the true heading − 10°.
    assert [compass_error_deg(sensors, y) for y in HEADINGS_DEG] == pytest.approx(
        [-10.0] * len(HEADINGS_DEG), abs=1e-9
    )


def test_declination_from_the_world_magnetic_model_at_home() -> None:
    from pygeomag import GeoMag

    reference = GeoMag(coefficients_file="wmm/WMM_2025.COF").calculate(
        HOME.lat_deg, HOME.lon_deg, HOME.alt_m / 1000.0, 2025.5, allow_date_outside_lifespan=True
    )
    declination, horizontal, down = magnetic_field(HOME.lat_deg, HOME.lon_deg, HOME.alt_m, 2025.5)
    assert declination == reference.d and -12.0 < declination < -10.0  # central Pennsylvania
    assert (horizontal, down) == pytest.approx((reference.h * 1e-5, reference.z * 1e-5))
    at_home = replace(IDEAL, mag_declination_from_location=True, mag_model_year=2025.5)
    sensors = suite(replace(at_home, mag_declination_deg=3.0))
    assert math.degrees(sensors.declination_rad) == pytest.approx(declination, abs=1e-12)
    errors = [compass_error_deg(sensors, y) for y in HEADINGS_DEG]
    assert errors == pytest.approx([-declination] * len(HEADINGS_DEG), abs=1e-9)
    imu = imu_of(sensors, still(0.0))
    assert math.hypot(imu.mag_x_ga, imu.mag_y_ga) == pytest.approx(horizontal)
    assert imu.mag_z_ga == pytest.approx(down)


def test_hard_iron_adds_a_body_vector_and_an_error_once_per_turn() -> None:
    sensors = suite(replace(IDEAL, mag_hard_iron_ga=(0.03, 0.0, 0.01)))
    imu = imu_of(sensors, still(0.0))
    assert (imu.mag_x_ga, imu.mag_y_ga, imu.mag_z_ga) == pytest.approx(
        (FIELD_H_GA + 0.03, 0.0, FIELD_Z_GA + 0.01), abs=1e-15
    )
    errors = np.array([compass_error_deg(sensors, y) for y in HEADINGS_DEG])
    # Largest facing east and west (the offset is then across the field): asin(0.03/0.2).
    assert float(np.max(np.abs(errors))) == pytest.approx(math.degrees(math.asin(0.15)), rel=0.02)
    assert errors[HEADINGS_DEG.index(0)] == pytest.approx(0.0, abs=1e-9)


def test_soft_iron_distorts_the_field_twice_per_turn() -> None:
    soft = (1.1, 0.0, 0.0, 0.0, 0.9, 0.0, 0.0, 0.0, 1.0)
    sensors = suite(replace(IDEAL, mag_soft_iron=soft))
    errors = {y: compass_error_deg(sensors, y) for y in HEADINGS_DEG}
    for y in (-180, -90, 0, 90):
        assert errors[y] == pytest.approx(0.0, abs=1e-9)
    # Squeezed across, stretched along: the compass leans towards north-south, every 180°.
    assert errors[40] < -5.0 and errors[-140] < -5.0
    assert errors[-40] > 5.0 and errors[140] > 5.0


def test_soft_and_hard_iron_apply_to_the_tilted_body_field() -> None:
    soft = (1.05, 0.02, -0.01, 0.03, 0.95, 0.0, 0.0, 0.01, 1.02)
    hard = (0.01, -0.02, 0.03)
    truth = replace(still(0.0), yaw_rad=0.7, pitch_rad=0.05, roll_rad=0.02)
    bare = imu_of(suite(IDEAL), truth)
    b = np.array([bare.mag_x_ga, bare.mag_y_ga, bare.mag_z_ga])
    iron = imu_of(suite(replace(IDEAL, mag_soft_iron=soft, mag_hard_iron_ga=hard)), truth)
    expected = np.array(soft).reshape(3, 3) @ b + np.array(hard)
    assert (iron.mag_x_ga, iron.mag_y_ga, iron.mag_z_ga) == pytest.approx(tuple(expected))


def test_field_compass_is_off_by_a_real_compass_amount_depending_on_heading() -> None:
    quiet = replace(FIELD, mag_noise_ga=0.0)
    for seed in range(5):
        errors = np.array([compass_error_deg(suite(quiet, seed), y) for y in HEADINGS_DEG])
        # The real ones: 5–25° off, ±18° with heading.
        assert 5.0 < abs(float(np.mean(errors))) < 25.0
        assert 20.0 < float(np.max(errors) - np.min(errors)) < 40.0


@pytest.mark.parametrize(
    "kwargs",
    [
        {"mag_soft_iron": (1.0, 0.0)},
        {"mag_hard_iron_ga": (0.0, math.nan, 0.0)},
        {"accel_bias_mps2": (0.0, 0.0)},
        {"gps_rate_hz": 0.0},
        {"mag_declination_deg": math.inf},
    ],
)
def test_profile_validation(kwargs: dict[str, object]) -> None:
    with pytest.raises(ValueError, match=next(iter(kwargs))):
        replace(IDEAL, **kwargs)  # type: ignore[arg-type]


# ---------------------------------------------------------------------------
# The field profile's other errors


@pytest.mark.slow
def test_field_gps_is_worse_than_consumer() -> None:
    def rms(profile: SensorProfile) -> float:
        errors = stationary_gps_errors(profile, seed=1, fixes=2000)
        return math.sqrt(float(np.mean(np.sum(errors * errors, axis=1))))

    # White 1 m and drift 1 m per axis: 2 m horizontal RMS, against consumer's 1.2 m.
    assert 1.4 < rms(FIELD) < 2.6
    assert rms(FIELD) > rms(CONSUMER) + 0.3
    assert FIELD.gps_rate_hz == 5.0 and 0.1 <= FIELD.gps_latency_s <= 0.2


@pytest.mark.slow
def test_field_accelerometer_has_a_mounting_offset_and_the_gyro_a_large_bias() -> None:
    biases = []
    for seed in range(40):
        pairs = of_type(collect(suite(FIELD, seed), still, 4.0), ImuSample)
        accel_x = np.array([imu.accel_x_mps2 for _, imu in pairs])
        # 0.1 m/s² of white noise over 201 samples: the mean is within 0.007 (σ).
        assert float(np.mean(accel_x)) == pytest.approx(0.2, abs=0.035)
        biases.append(float(np.mean([imu.gyro_z_radps for _, imu in pairs])))
    # σ 0.5 °/s over 40 draws.
    assert math.degrees(float(np.std(biases))) == pytest.approx(0.5, rel=0.3)


def test_the_existing_profiles_keep_their_numbers() -> None:
    assert set(PROFILES) == {"ideal", "consumer", "consumer_white", "field"}
    assert SensorProfile(name="ideal") == PROFILES["ideal"]
    assert CONSUMER.gps_noise_m == 0.7 and CONSUMER.gps_drift_m == 0.5
    for profile in (PROFILES["ideal"], PROFILES["consumer"], PROFILES["consumer_white"]):
        assert profile.gps_velocity and profile.mag_declination_from_location
        assert profile.mag_declination_deg == 0.0 and profile.mag_soft_iron == IDENTITY_3X3
        assert profile.mag_hard_iron_ga == (0.0, 0.0, 0.0) == profile.accel_bias_mps2


# ---------------------------------------------------------------------------
# GPS without velocity, at 2.5 Hz


def test_a_gps_without_velocity_says_so_and_reports_zero() -> None:
    profile = replace(CONSUMER, gps_velocity=False)
    pairs = of_type(collect(suite(profile, seed=2), north_at_10, 10.0), GpsSample)
    assert len(pairs) == 50
    for _, fix in pairs:
        assert not fix.velocity_valid
        assert (fix.vel_n_mps, fix.vel_e_mps) == (0.0, 0.0)
        n, _ = gps_ned(fix)
        assert n == pytest.approx(10.0 * (fix.time_s - 0.1), abs=5.0)
    with_velocity = of_type(collect(suite(CONSUMER, seed=2), north_at_10, 1.0), GpsSample)
    assert all(fix.velocity_valid for _, fix in with_velocity)


@pytest.mark.slow
def test_a_2_5_hz_gps_fixes_every_0_4_s_for_a_long_run() -> None:
    profile = replace(CONSUMER, gps_rate_hz=2.5, gps_latency_s=0.15, gps_velocity=False)
    pairs = of_type(collect(suite(profile, seed=2), north_at_10, 600.0), GpsSample)
    assert len(pairs) == 1500
    times = np.array([fix.time_s for _, fix in pairs])
    assert times == pytest.approx(0.15 + 0.4 * np.arange(1500), abs=1e-9)
    for called_at, fix in pairs:
        # Delivered on the first 50 Hz call at or after its stamp.
        assert 0.0 <= called_at - fix.time_s < 0.02 + 1e-9


# ---------------------------------------------------------------------------
# A frozen GPS


def test_a_frozen_gps_repeats_its_last_fix_while_the_vehicle_drives_on() -> None:
    sensors = suite(CONSUMER, seed=6)
    before = of_type(collect(sensors, north_at_10, 5.0), GpsSample)
    last = before[-1][1]
    sensors.set_gps_frozen(True)
    during: list[GpsSample] = []
    for k in range(1, 501):  # 10 s more at 50 Hz
        t = 5.0 + k * 0.02
        during.extend(s for s in sensors.samples(north_at_10(t)) if isinstance(s, GpsSample))
    # The one made 0.1 s before the switch (in the receiver's latency) is still real.
    real, frozen = during[:1], during[1:]
    assert real[0].lat_deg != last.lat_deg
    assert len(frozen) == 49
    for fix in frozen:
        assert fix.fix_type == GpsFixType.FIX_3D
        assert (fix.lat_deg, fix.lon_deg, fix.alt_m) == (
            real[0].lat_deg,
            real[0].lon_deg,
            real[0].alt_m,
        )
        assert (fix.vel_n_mps, fix.vel_e_mps) == (real[0].vel_n_mps, real[0].vel_e_mps)
    # On schedule, while the truth drives 100 m on.
    assert [f.time_s for f in frozen] == pytest.approx([5.3 + 0.2 * i for i in range(49)])
    assert sensors.gps_errors_m[-1] > 90.0
    sensors.set_gps_frozen(False)
    after = of_type(collect_from(sensors, north_at_10, 15.02, 2.0), GpsSample)
    # The fix made at 15 s, still frozen, arrives first; then real ones again.
    assert gps_ned(after[0][1])[0] == gps_ned(frozen[0])[0]
    assert all(abs(gps_ned(f)[0] - 10.0 * (f.time_s - 0.1)) < 5.0 for _, f in after[1:])
    assert len(after) == 10


def collect_from(
    sensors: SensorSuite, truth_at: TruthAt, start_s: float, seconds: float
) -> list[tuple[float, SensorSample]]:
    out: list[tuple[float, SensorSample]] = []
    for k in range(round(seconds * 50.0)):
        t = start_s + k * 0.02
        out.extend((t, s) for s in sensors.samples(truth_at(t)))
    return out


def test_freezing_the_gps_changes_no_other_sample() -> None:
    plain, faulty = suite(FIELD, seed=8), suite(FIELD, seed=8)
    a = collect(plain, circling, 4.0)
    b = collect(faulty, circling, 4.0)
    faulty.set_gps_frozen(True)
    a += collect_from(plain, circling, 4.02, 6.0)
    b += collect_from(faulty, circling, 4.02, 6.0)
    faulty.set_gps_frozen(False)
    a += collect_from(plain, circling, 10.02, 6.0)
    b += collect_from(faulty, circling, 10.02, 6.0)
    assert len(a) == len(b)
    differ = [(sa, sb) for (_, sa), (_, sb) in zip(a, b, strict=True) if sa != sb]
    # Only the frozen fixes differ (those made from 4.02 s to 10 s, delivered 0.15 s later).
    assert differ and all(isinstance(sa, GpsSample) for sa, _ in differ)
    assert {round(sa.time_s, 2) for sa, _ in differ} == {
        round(4.15 + 0.2 * i + 0.2, 2) for i in range(len(differ))
    }


def test_a_gps_frozen_before_its_first_fix_freezes_on_that_fix() -> None:
    sensors = suite(IDEAL)
    sensors.set_gps_frozen(True)
    fixes = [f for _, f in of_type(collect(sensors, north_at_10, 2.0), GpsSample)]
    assert len(fixes) == 21 and len({(f.lat_deg, f.lon_deg) for f in fixes}) == 1


def first_fixes(profile: SensorProfile, count: int = 5) -> list[GpsSample]:
    """The first ``count`` fixes of a vehicle parked at home."""
    sensors = suite(profile, 3)
    out: list[GpsSample] = []
    k = 0
    while len(out) < count:
        out.extend(s for s in sensors.samples(still(0.1 * k)) if isinstance(s, GpsSample))
        k += 1
    return out


@pytest.mark.parametrize("name", ["consumer", "consumer_white", "field"])
def test_a_gps_that_reports_its_accuracy_reports_it_honestly(name: str) -> None:
    """The consumer kit's receiver reports its horizontal accuracy (per axis) as its
    noise and drift together: over many fixes and seeds the errors' spread per axis
    is that figure."""
    profile = PROFILES[name]
    (accuracy,) = {fix.h_acc_m for fix in first_fixes(profile)}
    assert accuracy == pytest.approx(math.hypot(profile.gps_noise_m, profile.gps_drift_m))
    errors = np.concatenate([stationary_gps_errors(profile, seed, 200) for seed in range(20)])
    per_axis = math.sqrt(float(np.mean(errors * errors)))
    print(f"{name}: reports {accuracy:.2f} m, errors {per_axis:.2f} m per axis")
    assert per_axis == pytest.approx(accuracy, rel=0.15)


def test_an_ideal_gps_reports_no_accuracy() -> None:
    assert [fix.h_acc_m for fix in first_fixes(IDEAL)] == [0.0] * 5
