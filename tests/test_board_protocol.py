"""The board protocol's conversions: what one side encodes, the other decodes (PROTOCOL.md)."""

from __future__ import annotations

import dataclasses
import math

import pytest
from conftest import wire_frame
from hypothesis import given
from hypothesis import strategies as st

from autopilot.messages import (
    BatterySample,
    GpsFixType,
    GpsSample,
    ImuSample,
    RangeSample,
    ThrottleSteeringCommand,
    WheelCommand,
    WheelSample,
)
from autopilot.sonar_ring import SonarMount
from mavlink_bridge.board import board_protocol as bp
from mavlink_bridge.wire.messages import (
    BatteryStatus,
    DistanceSensor,
    GpsRawInt,
    Message,
    ScaledImu,
    SetActuatorControlTarget,
    WheelDistance,
)

anything = st.floats(allow_nan=True, allow_infinity=True)
gyro = st.floats(-30.0, 30.0)
accel = st.floats(-300.0, 300.0)
mag = st.floats(-30.0, 30.0)


def wire(message: Message) -> Message:
    """The message as the other end parses it (encodable, and unchanged by the trip)."""
    return wire_frame(message, 1, 158).message


@pytest.mark.slow
@given(gx=gyro, gy=gyro, gz=gyro, ax=accel, ay=accel, az=accel, mx=mag, my=mag, mz=mag)
def test_imu_round_trips_within_one_lsb(
    gx: float,
    gy: float,
    gz: float,
    ax: float,
    ay: float,
    az: float,
    mx: float,
    my: float,
    mz: float,
) -> None:
    sample = ImuSample(
        time_s=1.0,
        gyro_x_radps=gx,
        gyro_y_radps=gy,
        gyro_z_radps=gz,
        accel_x_mps2=ax,
        accel_y_mps2=ay,
        accel_z_mps2=az,
        mag_x_ga=mx,
        mag_y_ga=my,
        mag_z_ga=mz,
    )
    msg = wire(bp.imu_message(sample, 1234))
    assert isinstance(msg, ScaledImu)
    back = bp.imu_sample(msg, 2.0)
    assert back.time_s == 2.0
    for a, b in ((gx, back.gyro_x_radps), (gy, back.gyro_y_radps), (gz, back.gyro_z_radps)):
        assert abs(a - b) <= 0.5e-3 + 1e-12
    for a, b in ((ax, back.accel_x_mps2), (ay, back.accel_y_mps2), (az, back.accel_z_mps2)):
        assert abs(a - b) <= 0.5 * bp.MG_MPS2 + 1e-12
    for a, b in ((mx, back.mag_x_ga), (my, back.mag_y_ga), (mz, back.mag_z_ga)):
        assert abs(a - b) <= 0.5e-3 + 1e-12


def test_imu_saturates_and_nan_reads_zero() -> None:
    sample = ImuSample(
        time_s=0.0,
        gyro_x_radps=math.nan,
        gyro_y_radps=1e9,
        gyro_z_radps=-1e9,
        accel_x_mps2=0.0,
        accel_y_mps2=0.0,
        accel_z_mps2=-9.80665,
        mag_x_ga=0.2,
        mag_y_ga=0.0,
        mag_z_ga=0.4,
    )
    msg = bp.imu_message(sample, 0)
    assert (msg.xgyro, msg.ygyro, msg.zgyro) == (0, 32767, -32767)
    assert msg.zacc == -1000
    assert (msg.xmag, msg.zmag) == (200, 400)


@given(
    lat=st.floats(-90.0, 90.0),
    lon=st.floats(-180.0, 180.0),
    vn=st.floats(-50.0, 50.0),
    ve=st.floats(-50.0, 50.0),
    hdop=st.floats(0.5, 50.0),
    h_acc=st.one_of(st.just(0.0), st.floats(0.001, 1000.0)),
)
def test_gps_round_trips(
    lat: float, lon: float, vn: float, ve: float, hdop: float, h_acc: float
) -> None:
    fix = GpsSample(
        time_s=0.0,
        fix_type=GpsFixType.FIX_3D,
        lat_deg=lat,
        lon_deg=lon,
        alt_m=140.25,
        vel_n_mps=vn,
        vel_e_mps=ve,
        hdop=hdop,
        satellites=9,
        h_acc_m=h_acc,
    )
    msg = wire(bp.gps_message(fix, 5_000_000))
    assert isinstance(msg, GpsRawInt)
    back = bp.gps_sample(msg, 3.0)
    assert abs(back.lat_deg - lat) <= 1e-7 and abs(back.lon_deg - lon) <= 1e-7
    assert back.alt_m == pytest.approx(140.25, abs=1e-3)
    speed = math.hypot(vn, ve)
    # 1 cm/s of speed and 0.01 deg of course.
    assert math.hypot(back.vel_n_mps - vn, back.vel_e_mps - ve) <= 0.006 + speed * 1e-4
    assert back.hdop == pytest.approx(hdop, abs=0.005)
    assert back.fix_type == GpsFixType.FIX_3D and back.satellites == 9
    # The receiver's accuracy to the millimetre; none reported stays none.
    assert back.h_acc_m == pytest.approx(h_acc, abs=5e-4)
    assert (back.h_acc_m > 0.0) == (h_acc > 0.0)


def test_gps_unknowns() -> None:
    msg = GpsRawInt(
        time_usec=0,
        fix_type=6,
        lat=0,
        lon=0,
        alt=0,
        eph=bp.UINT16_UNKNOWN,
        epv=bp.UINT16_UNKNOWN,
        vel=bp.UINT16_UNKNOWN,
        cog=1000,
        satellites_visible=255,
    )
    back = bp.gps_sample(msg, 0.0)
    assert back.fix_type == GpsFixType.FIX_3D  # RTK and better are a 3D fix to us
    assert (back.vel_n_mps, back.vel_e_mps) == (0.0, 0.0)
    assert back.hdop == bp.HDOP_UNKNOWN and back.satellites == 0
    assert back.h_acc_m == 0.0  # h_acc 0: no accuracy reported
    assert bp.gps_sample(dataclasses.replace(msg, h_acc=bp.UINT32_MAX), 0.0).h_acc_m == 0.0
    assert bp.gps_sample(dataclasses.replace(msg, h_acc=1250), 0.0).h_acc_m == 1.25


def test_wheels_need_two() -> None:
    msg = wire(bp.wheel_message(WheelSample(time_s=0.0, left_m=1.5, right_m=-2.25), 20_000))
    assert isinstance(msg, WheelDistance)
    back = bp.wheel_sample(msg, 1.0)
    assert back == WheelSample(time_s=1.0, left_m=1.5, right_m=-2.25)
    assert bp.wheel_sample(WheelDistance(time_usec=0, count=1, distance=(1.0,) * 16), 0) is None


MOUNT = SonarMount(sensor_id=3, forward_m=0.2, right_m=0.05, yaw_rad=math.radians(-60.0))


def test_range_echo_and_no_echo() -> None:
    echo = wire(
        bp.range_message(RangeSample(time_s=0, sensor_id=3, distance_m=1.234, echo=True), MOUNT, 7)
    )
    assert isinstance(echo, DistanceSensor)
    assert (echo.current_distance, echo.max_distance, echo.min_distance) == (123, 200, 2)
    assert (echo.id, echo.orientation, echo.type) == (3, 7, 1)
    assert bp.range_sample(echo, 4.0) == RangeSample(
        time_s=4.0, sensor_id=3, distance_m=1.23, echo=True
    )
    none = bp.range_message(
        RangeSample(time_s=0, sensor_id=3, distance_m=2.0, echo=False), MOUNT, 7
    )
    assert none.current_distance == 201
    assert bp.range_sample(none, 4.0) == RangeSample(
        time_s=4.0, sensor_id=3, distance_m=2.0, echo=False
    )


def test_battery_round_trip_and_unknowns() -> None:
    sample = BatterySample(
        time_s=0, voltage_v=11.1, current_a=2.5, consumed_mah=120.4, remaining_pct=80.0
    )
    msg = wire(bp.battery_message(sample))
    assert isinstance(msg, BatteryStatus)
    assert bp.battery_sample(msg, 5.0) == BatterySample(
        time_s=5.0, voltage_v=11.1, current_a=2.5, consumed_mah=120.0, remaining_pct=80.0
    )
    unknown = bp.battery_message(
        BatterySample(
            time_s=0, voltage_v=11.1, current_a=math.nan, consumed_mah=math.nan, remaining_pct=None
        )
    )
    assert (unknown.current_battery, unknown.current_consumed, unknown.battery_remaining) == (
        -1,
        -1,
        -1,
    )
    back = bp.battery_sample(unknown, 0.0)
    assert back is not None and back.remaining_pct is None and back.current_a == 0.0
    no_voltage = BatteryStatus(
        id=0, battery_function=0, type=0, temperature=0, voltages=(bp.UINT16_UNKNOWN,) * 10,
        current_battery=0, current_consumed=0, energy_consumed=0, battery_remaining=0,
    )  # fmt: skip
    assert bp.battery_sample(no_voltage, 0.0) is None


def _clamp(x: float) -> float:
    return max(-1.0, min(1.0, x))


@given(a=st.floats(-2.0, 2.0), b=st.floats(-2.0, 2.0))
def test_commands_round_trip_in_their_frame(a: float, b: float) -> None:
    wheels = wire(bp.command_message(WheelCommand(time_s=0.0, left_norm=a, right_norm=b), 1))
    assert isinstance(wheels, SetActuatorControlTarget)
    assert wheels.group_mlx == 1 and (wheels.target_system, wheels.target_component) == (1, 158)
    got = bp.setpoint_of(wheels, bp.BoardFrame.DIFFERENTIAL, 2.0)
    assert isinstance(got, WheelCommand)
    assert got.left_norm == pytest.approx(_clamp(a), abs=1e-6)
    assert got.right_norm == pytest.approx(_clamp(b), abs=1e-6)
    assert bp.setpoint_of(wheels, bp.BoardFrame.ACKERMANN, 2.0) is None
    car = wire(
        bp.command_message(ThrottleSteeringCommand(time_s=0, throttle_norm=a, steering_norm=b), 1)
    )
    assert isinstance(car, SetActuatorControlTarget) and car.group_mlx == 0
    got2 = bp.setpoint_of(car, bp.BoardFrame.ACKERMANN, 2.0)
    assert isinstance(got2, ThrottleSteeringCommand)
    assert got2.throttle_norm == pytest.approx(_clamp(a), abs=1e-6)
    assert got2.steering_norm == pytest.approx(_clamp(b), abs=1e-6)
    assert bp.setpoint_of(car, bp.BoardFrame.DIFFERENTIAL, 2.0) is None


@given(x=anything)
def test_a_command_with_nan_or_infinity_is_refused(x: float) -> None:
    msg = SetActuatorControlTarget(
        time_usec=0,
        group_mlx=1,
        target_system=1,
        target_component=158,
        controls=(x, 0.0) + (0.0,) * 6,
    )
    got = bp.setpoint_of(msg, bp.BoardFrame.DIFFERENTIAL, 0.0)
    assert (got is None) == (not math.isfinite(x))


def test_servo_outputs_follow_ardupilot_numbering() -> None:
    wheels = bp.servo_message(WheelCommand(time_s=0, left_norm=-1.0, right_norm=0.5), 0)
    assert (wheels.servo1_raw, wheels.servo3_raw) == (1000, 1750)
    car = bp.servo_message(
        ThrottleSteeringCommand(time_s=0, throttle_norm=0.2, steering_norm=-0.4), 0
    )
    assert (car.servo1_raw, car.servo3_raw) == (1300, 1600)
    stopped = bp.servo_message(None, 0)
    assert (stopped.servo1_raw, stopped.servo3_raw, stopped.servo2_raw) == (1500, 1500, 0)


def test_addressing() -> None:
    assert bp.addressed_to_board(1, 158) and bp.addressed_to_board(0, 0)
    assert not bp.addressed_to_board(2, 158) and not bp.addressed_to_board(1, 1)


@given(
    values=st.tuples(anything, anything, anything, anything, anything, anything, anything),
    sats=st.integers(-1000, 1000),
)
def test_any_sample_encodes(values: tuple[float, ...], sats: int) -> None:
    """Whatever a sensor model hands the board, the messages encode (clamped, never raising)."""
    a, b, c, d, e, f, g = values
    imu = ImuSample(
        time_s=0.0, gyro_x_radps=a, gyro_y_radps=b, gyro_z_radps=c, accel_x_mps2=d,
        accel_y_mps2=e, accel_z_mps2=f, mag_x_ga=g, mag_y_ga=a, mag_z_ga=b,
    )  # fmt: skip
    gps = GpsSample(
        time_s=0.0, fix_type=GpsFixType.FIX_3D, lat_deg=a, lon_deg=b, alt_m=c, vel_n_mps=d,
        vel_e_mps=e, hdop=f, satellites=sats,
    )  # fmt: skip
    battery = BatterySample(time_s=0.0, voltage_v=a, current_a=b, consumed_mah=c, remaining_pct=d)
    rng = RangeSample(time_s=0.0, sensor_id=3, distance_m=g, echo=True)
    for message in (
        bp.imu_message(imu, 0),
        bp.gps_message(gps, 0),
        bp.battery_message(battery),
        bp.range_message(rng, MOUNT, 0),
        bp.servo_message(WheelCommand(time_s=0.0, left_norm=a, right_norm=b), 0),
    ):
        wire(message)
