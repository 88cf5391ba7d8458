"""The complementary pose filter: validity, rejection of bad samples, tracking, yaw wrap."""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np
import pytest
from conftest import SCENARIO_HOME
from hypothesis import given, settings
from hypothesis import strategies as st
from samples import gps_fix, level_imu

from autopilot.angles import wrap_pi
from autopilot.geodesy import LocalFrame
from autopilot.messages import (
    GpsFixType,
    GpsSample,
    ImuSample,
    SensorSample,
    WheelCommand,
    WheelSample,
)
from autopilot.pose import ComplementaryConfig, ComplementaryPose
from autopilot.vehicle_model import Ackermann, DifferentialDrive, VehicleModel
from sitl.physics import Kinematics, PhysicsConfig
from sitl.sensors import FIELD_H_GA, PROFILES, SensorSuite

FRAME = LocalFrame(SCENARIO_HOME)


def gps(t: float, n: float = 0.0, e: float = 0.0, fix: GpsFixType = GpsFixType.FIX_3D) -> GpsSample:
    return gps_fix(FRAME, t, n, e, fix=fix)


def imu(t: float, yaw: float = 0.0, rate: float = 0.0) -> ImuSample:
    """A level IMU whose compass reads heading ``yaw`` (the filter's convention)."""
    return level_imu(t, yaw, rate)


def wheels(t: float, left: float, right: float) -> WheelSample:
    return WheelSample(time_s=t, left_m=left, right_m=right)


def state(f: ComplementaryPose) -> tuple[object, ...]:
    return (
        f.n_m,
        f.e_m,
        f.yaw_rad,
        f.speed_mps,
        f.position_valid,
        f.yaw_valid,
        f.last_gps,
    )


def ready_filter() -> ComplementaryPose:
    """A valid filter at (3, 4) heading 0.5 rad that has seen wheels once and moved."""
    f = ComplementaryPose(FRAME)
    f.handle(gps(0.0, 3.0, 4.0))
    f.handle(imu(0.0, 0.5))
    f.handle(wheels(0.0, 0.0, 0.0))
    f.handle(imu(0.1, 0.5))
    f.handle(wheels(0.1, 0.1, 0.1))
    assert f.position_valid and f.yaw_valid
    return f


# -- validity ----------------------------------------------------------------------


def test_starts_invalid() -> None:
    f = ComplementaryPose(FRAME)
    assert not f.position_valid
    assert not f.yaw_valid
    assert f.last_gps is None
    assert f.rejected == 0


def test_compass_alone_gives_yaw_but_no_position() -> None:
    f = ComplementaryPose(FRAME)
    f.handle(imu(0.0, 1.0))
    assert f.yaw_valid
    assert f.yaw_rad == pytest.approx(1.0)
    assert not f.position_valid


def test_wheels_alone_give_nothing_valid() -> None:
    f = ComplementaryPose(FRAME)
    f.handle(wheels(0.0, 0.0, 0.0))
    f.handle(wheels(1.0, 1.0, 1.0))
    assert not f.position_valid and not f.yaw_valid


@pytest.mark.parametrize("fix", [GpsFixType.NO_GPS, GpsFixType.NO_FIX, GpsFixType.FIX_2D])
def test_gps_without_3d_fix_is_rejected(fix: GpsFixType) -> None:
    f = ComplementaryPose(FRAME)
    f.handle(gps(0.0, 5.0, 5.0, fix))
    assert not f.position_valid
    assert f.last_gps is None
    assert f.rejected == 1
    assert (f.n_m, f.e_m) == (0.0, 0.0)


def test_3d_fix_gives_position_and_snaps_to_it() -> None:
    f = ComplementaryPose(FRAME)
    f.handle(gps(0.0, 12.0, -7.0))
    assert f.position_valid
    assert not f.yaw_valid
    assert (f.n_m, f.e_m) == pytest.approx((12.0, -7.0), abs=1e-6)


def test_valid_after_both_in_either_order() -> None:
    a = ComplementaryPose(FRAME)
    a.handle(gps(0.0, 1.0, 2.0))
    a.handle(imu(0.0, -2.0))
    b = ComplementaryPose(FRAME)
    b.handle(imu(0.0, -2.0))
    b.handle(gps(0.0, 1.0, 2.0))
    for f in (a, b):
        assert f.position_valid and f.yaw_valid
        assert f.pose.n_m == pytest.approx(1.0, abs=1e-6)
        assert f.pose.e_m == pytest.approx(2.0, abs=1e-6)
        assert f.pose.yaw_rad == pytest.approx(-2.0)


def test_a_1_hz_receivers_position_stays_absolute_between_its_fixes() -> None:
    """Fixes 0.96–1.04 s apart (a 1 Hz module): each gap is its period, not a loss."""
    f = ComplementaryPose(FRAME)
    f.handle(imu(0.0))
    stamps = [k - 0.04 * (k % 2) for k in range(12)]
    for t in stamps:
        f.handle(gps(t, 0.5 * t))
    # Just before each next fix: 1.04 s after the last one.
    assert f.health(stamps[-1] + 1.04).pos_abs_ok
    assert not f.health(stamps[-1] + 2.1).pos_abs_ok


def test_later_fixes_are_blended_by_the_gps_gain() -> None:
    f = ComplementaryPose(FRAME, ComplementaryConfig(gps_gain=0.25))
    f.handle(gps(0.0, 0.0, 0.0))
    f.handle(gps(0.1, 4.0, -8.0))
    assert (f.n_m, f.e_m) == pytest.approx((1.0, -2.0), abs=1e-6)


def test_compass_pulls_yaw_by_the_compass_gain() -> None:
    f = ComplementaryPose(FRAME, ComplementaryConfig(compass_gain=0.5))
    f.handle(imu(0.0, 0.0))
    f.handle(imu(0.0, 1.0))  # same time stamp: no gyro integration
    assert f.yaw_rad == pytest.approx(0.5)


# -- bad samples -----------------------------------------------------------------

BAD_VALUES = [math.nan, math.inf, -math.inf]


def _bad_samples() -> list[tuple[str, SensorSample]]:
    cases: list[tuple[str, SensorSample]] = []
    for value in BAD_VALUES:
        for name in ("time_s", "gyro_z_radps", "mag_x_ga", "mag_y_ga"):
            cases.append((f"imu.{name}={value}", replace(imu(0.2, 0.5, 0.3), **{name: value})))
        for name in ("time_s", "left_m", "right_m"):
            cases.append(
                (f"wheels.{name}={value}", replace(wheels(0.2, 0.3, 0.3), **{name: value}))
            )
        for name in ("lat_deg", "lon_deg", "alt_m"):
            changes: dict[str, Any] = {name: value}
            cases.append((f"gps.{name}={value}", replace(gps(0.2, 9.0, 9.0), **changes)))
    cases.append(("gps.lat=95", replace(gps(0.2), lat_deg=95.0)))
    cases.append(("gps.lon=-200", replace(gps(0.2), lon_deg=-200.0)))
    cases.append(("gps.no_fix", gps(0.2, 9.0, 9.0, GpsFixType.NO_FIX)))
    cases.append(("gps.2d", gps(0.2, 9.0, 9.0, GpsFixType.FIX_2D)))
    return cases


BAD_SAMPLES = _bad_samples()


@pytest.mark.parametrize("sample", [s for _, s in BAD_SAMPLES], ids=[n for n, _ in BAD_SAMPLES])
def test_bad_samples_are_counted_and_change_nothing(sample: SensorSample) -> None:
    f = ready_filter()
    before = state(f)
    f.handle(sample)
    assert f.rejected == 1
    assert state(f) == before
    pose = f.pose
    assert all(math.isfinite(v) for v in (pose.n_m, pose.e_m, pose.yaw_rad, pose.speed_mps))


def test_a_rejected_sample_does_not_disturb_the_next_good_one() -> None:
    good = ready_filter()
    bad = ready_filter()
    bad.handle(replace(wheels(0.15, 0.0, 0.0), left_m=math.nan))
    bad.handle(replace(imu(0.15, 0.5, 0.0), time_s=math.nan))
    for f in (good, bad):
        f.handle(imu(0.2, 0.5))
        f.handle(wheels(0.2, 0.2, 0.2))
    assert bad.rejected == 2
    assert state(bad) == state(good)


def test_rejection_before_any_valid_sample() -> None:
    f = ComplementaryPose(FRAME)
    f.handle(replace(imu(0.0), mag_x_ga=math.nan))
    f.handle(replace(gps(0.0), lat_deg=math.inf))
    assert f.rejected == 2
    assert not f.yaw_valid and not f.position_valid


# Decoded sensor values are bounded (MAVLink carries scaled integers); NaN and inf
# are mixed in. Absurd magnitudes whose products overflow are outside this model.
finite = st.one_of(
    st.floats(-1e6, 1e6), st.sampled_from([math.nan, math.inf, -math.inf, 0.0, -0.0])
)


@st.composite
def any_sample(draw: st.DrawFn) -> SensorSample:
    kind = draw(st.sampled_from(["imu", "wheels", "gps"]))
    if kind == "imu":
        return ImuSample(
            time_s=draw(finite),
            gyro_x_radps=draw(finite),
            gyro_y_radps=draw(finite),
            gyro_z_radps=draw(finite),
            accel_x_mps2=draw(finite),
            accel_y_mps2=draw(finite),
            accel_z_mps2=draw(finite),
            mag_x_ga=draw(finite),
            mag_y_ga=draw(finite),
            mag_z_ga=draw(finite),
        )
    if kind == "wheels":
        return WheelSample(time_s=draw(finite), left_m=draw(finite), right_m=draw(finite))
    return GpsSample(
        time_s=draw(finite),
        fix_type=draw(st.sampled_from(list(GpsFixType))),
        lat_deg=draw(st.one_of(finite, st.floats(40.9, 41.0))),
        lon_deg=draw(st.one_of(finite, st.floats(-76.9, -76.8))),
        alt_m=draw(st.one_of(finite, st.floats(0.0, 200.0))),
        vel_n_mps=draw(finite),
        vel_e_mps=draw(finite),
        hdop=draw(finite),
        satellites=draw(st.integers(0, 30)),
    )


@pytest.mark.slow
@settings(max_examples=150, deadline=None)
@given(samples=st.lists(any_sample(), max_size=25))
def test_arbitrary_samples_never_make_the_pose_nan(samples: list[SensorSample]) -> None:
    f = ComplementaryPose(FRAME)
    for sample in samples:
        f.handle(sample)
        pose = f.pose
        assert all(math.isfinite(v) for v in (pose.n_m, pose.e_m, pose.yaw_rad))
        assert -math.pi <= f.yaw_rad < math.pi


# -- tracking with ideal inputs ------------------------------------------------------


def drive(
    model: VehicleModel, command: WheelCommand | None, yaw0: float, duration_s: float
) -> tuple[float, float]:
    """Drive the simulator with ideal sensors; return the worst position and yaw errors."""
    rng = np.random.default_rng(0)
    kin = Kinematics(model, PhysicsConfig(), rng, yaw_rad=yaw0)
    suite = SensorSuite(PROFILES["ideal"], FRAME, rng, SCENARIO_HOME.alt_m)
    # The compass sees the declination of the place; the filter is told of it.
    f = ComplementaryPose(FRAME, ComplementaryConfig(declination_rad=suite.declination_rad))
    if command is not None:
        kin.apply(command)
    else:
        from autopilot.messages import ThrottleSteeringCommand

        kin.apply(ThrottleSteeringCommand(time_s=0.0, throttle_norm=0.5, steering_norm=0.0))
    dt = 0.02
    worst_pos = worst_yaw = 0.0
    for _ in range(round(duration_s / dt)):
        for sample in suite.samples(kin.truth()):
            f.handle(sample)
        truth = kin.truth()
        assert f.position_valid and f.yaw_valid
        worst_pos = max(worst_pos, math.hypot(f.n_m - truth.n_m, f.e_m - truth.e_m))
        worst_yaw = max(worst_yaw, abs(wrap_pi(f.yaw_rad - truth.yaw_rad)))
        kin.step(dt)
    return worst_pos, worst_yaw


@pytest.mark.parametrize("yaw0", [0.0, 0.52, -2.3, math.pi - 0.01])
def test_tracks_a_straight_differential_drive_within_1cm(yaw0: float) -> None:
    command = WheelCommand(time_s=0.0, left_norm=0.6, right_norm=0.6)
    worst_pos, worst_yaw = drive(DifferentialDrive(), command, yaw0, 20.0)
    assert worst_pos < 0.01
    assert worst_yaw < 1e-6


def test_tracks_a_straight_ackermann_drive_within_1cm() -> None:
    worst_pos, worst_yaw = drive(Ackermann(), None, 1.0, 20.0)
    assert worst_pos < 0.01
    assert worst_yaw < 1e-6


def test_speed_comes_from_the_wheels() -> None:
    f = ComplementaryPose(FRAME)
    f.handle(wheels(1.0, 0.0, 0.0))
    f.handle(wheels(1.5, 0.6, 0.4))
    assert f.speed_mps == pytest.approx(1.0)


def test_dead_reckons_along_the_heading() -> None:
    f = ComplementaryPose(FRAME)
    f.handle(gps(0.0))
    f.handle(imu(0.0, math.radians(90.0)))  # east
    f.handle(wheels(0.0, 0.0, 0.0))
    f.handle(wheels(1.0, 2.0, 2.0))
    assert (f.n_m, f.e_m) == pytest.approx((0.0, 2.0), abs=1e-9)


def test_dead_reckoning_on_a_circle_uses_the_mid_step_yaw() -> None:
    """Exact gyro and compass, no GPS after the first fix: a quarter circle of radius 2 m.

    With the mid-step yaw each 50 Hz step is the arc's chord (error ~1e-5 m); the
    end-of-step yaw would rotate every chord by ω·dt/2 and drift by about a centimetre.
    """
    v, w, dt = 1.0, 0.5, 0.02
    radius = v / w
    f = ComplementaryPose(FRAME)
    f.handle(gps(0.0))
    f.handle(imu(0.0, 0.0, w))
    f.handle(wheels(0.0, 0.0, 0.0))
    steps = round((math.pi / 2) / (w * dt))
    for k in range(1, steps + 1):
        t = k * dt
        f.handle(imu(t, w * t, w))
        f.handle(wheels(t, v * t, v * t))
    t = steps * dt
    true_n = radius * math.sin(w * t)
    true_e = radius * (1.0 - math.cos(w * t))
    assert f.yaw_rad == pytest.approx(w * t, abs=1e-9)
    assert math.hypot(f.n_m - true_n, f.e_m - true_e) < 1e-3


# -- yaw wrap --------------------------------------------------------------------


def test_gyro_integration_wraps_across_pi() -> None:
    f = ComplementaryPose(FRAME, ComplementaryConfig(compass_gain=0.0))
    f.handle(imu(0.0, math.radians(179.0)))
    f.handle(imu(1.0, math.radians(179.0), math.radians(2.0)))
    assert f.yaw_rad == pytest.approx(math.radians(-179.0))


def test_compass_blend_takes_the_short_way_across_pi() -> None:
    f = ComplementaryPose(FRAME, ComplementaryConfig(compass_gain=0.5))
    f.handle(imu(0.0, math.radians(179.0)))
    f.handle(imu(0.0, math.radians(-179.0)))
    # Halfway between 179° and -179° the short way round is ±180°, not 0°.
    assert abs(f.yaw_rad) == pytest.approx(math.pi, abs=1e-9)


def test_compass_blend_from_minus_side_across_pi() -> None:
    f = ComplementaryPose(FRAME, ComplementaryConfig(compass_gain=0.25))
    f.handle(imu(0.0, math.radians(-178.0)))
    f.handle(imu(0.0, math.radians(178.0)))
    assert f.yaw_rad == pytest.approx(math.radians(-179.0))


def test_continuous_turn_keeps_yaw_in_range_and_tracks_through_the_wrap() -> None:
    f = ComplementaryPose(FRAME)
    rate, dt = 1.3, 0.02
    f.handle(imu(0.0, 0.0, rate))
    for k in range(1, 1500):  # about five full turns
        t = k * dt
        f.handle(imu(t, wrap_pi(rate * t), rate))
        assert -math.pi <= f.yaw_rad < math.pi
        assert abs(wrap_pi(f.yaw_rad - rate * t)) < 1e-9


def test_dead_reckoning_across_the_wrap_heads_south() -> None:
    f = ComplementaryPose(FRAME, ComplementaryConfig(compass_gain=0.0))
    f.handle(gps(0.0))
    f.handle(imu(0.0, math.pi - 0.001, 0.0))
    f.handle(wheels(0.0, 0.0, 0.0))
    f.handle(imu(0.01, math.pi - 0.001, 0.2))  # crosses +π to about -π + 0.001
    f.handle(wheels(0.01, 1.0, 1.0))
    assert f.yaw_rad < 0.0
    assert f.n_m == pytest.approx(-1.0, abs=1e-5)
    assert abs(f.e_m) < 1e-2


def test_first_compass_heading_due_south_is_in_range() -> None:
    f = ComplementaryPose(FRAME)
    f.handle(replace(imu(0.0), mag_x_ga=-FIELD_H_GA, mag_y_ga=-0.0))  # atan2(+0.0, -x) is +π
    assert -math.pi <= f.yaw_rad < math.pi
    assert abs(f.yaw_rad) == pytest.approx(math.pi)


@pytest.mark.parametrize(
    "field",
    ["gyro_x_radps", "gyro_y_radps", "accel_x_mps2", "accel_y_mps2", "accel_z_mps2", "mag_z_ga"],
)
@pytest.mark.parametrize("value", [math.nan, math.inf])
def test_a_broken_field_it_does_not_use_still_rejects_the_sample(field: str, value: float) -> None:
    # A sample with any broken number is not trusted, whichever estimator reads it.
    f = ready_filter()
    before = state(f)
    f.handle(replace(imu(1.0, yaw=0.5, rate=0.3), **{field: value}))
    assert f.rejected == 1
    assert state(f) == before
