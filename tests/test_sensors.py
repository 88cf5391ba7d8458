"""Tests of the simulated sensors (:mod:`sitl.sensors`) and their noise (:mod:`sitl.noise`)."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace
from typing import TypeVar

import numpy as np
import pytest

from autopilot.angles import wrap_pi
from autopilot.geodesy import GeoPoint, LocalFrame
from autopilot.messages import GpsSample, ImuSample, SensorSample, WheelSample
from sitl.noise import NormalStream
from sitl.physics import TruthState
from sitl.sensors import GRAVITY_MPS2, PROFILES, SensorProfile, SensorSuite

HOME = GeoPoint(lat_deg=40.95585, lon_deg=-76.8845, alt_m=140.0)
FRAME = LocalFrame(HOME)
IDEAL = PROFILES["ideal"]
CONSUMER = PROFILES["consumer"]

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
