"""Typed records that cross the core's boundary: sensor samples in, actuator setpoints out.

Every record is small, frozen and timestamped; units and frames are in the field
names (body axes forward-right-down, the local frame NED, yaw from north, clockwise,
times monotonic seconds on the vehicle's clock). See docs/architecture.md (sensor samples and
setpoints).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum
from typing import Any

from autopilot.records import fast_init


class GpsFixType(IntEnum):
    """GPS_FIX_TYPE values of MAVLink."""

    NO_GPS = 0
    NO_FIX = 1
    FIX_2D = 2
    FIX_3D = 3


@fast_init
@dataclass(frozen=True, slots=True, kw_only=True)
class GpsSample:
    """One GPS solution, as the receiver reports it.

    ``time_s`` is when the board received it; the solution itself is older by
    the receiver's latency, which the receiver does not report. A receiver that
    reports no velocity (many NMEA set-ups, GPS_RAW_INT with an unknown speed or
    course) gives ``velocity_valid`` False and zero velocity fields.
    ``h_acc_m`` is the receiver's own estimate of its horizontal accuracy (one
    sigma per axis, m: u-blox hAcc, GPS_RAW_INT's h_acc, a NavSatFix covariance);
    0 when it reports none, as many NMEA set-ups.
    """

    time_s: float
    fix_type: GpsFixType
    lat_deg: float
    lon_deg: float
    alt_m: float
    vel_n_mps: float
    vel_e_mps: float
    hdop: float
    satellites: int
    velocity_valid: bool = True
    h_acc_m: float = 0.0


@fast_init
@dataclass(frozen=True, slots=True, kw_only=True)
class ImuSample:
    """Body-frame rates and specific force (rad/s, m/s²) and magnetic field (gauss)."""

    time_s: float
    gyro_x_radps: float
    gyro_y_radps: float
    gyro_z_radps: float
    accel_x_mps2: float
    accel_y_mps2: float
    accel_z_mps2: float
    mag_x_ga: float
    mag_y_ga: float
    mag_z_ga: float


@fast_init
@dataclass(frozen=True, slots=True, kw_only=True)
class WheelSample:
    """Cumulative distance rolled by each wheel since start-up (m, forward positive)."""

    time_s: float
    left_m: float
    right_m: float


@fast_init
@dataclass(frozen=True, slots=True, kw_only=True)
class RangeSample:
    """One sonar reading: the nearest echo along sensor ``sensor_id``'s axis, in metres.

    ``echo`` False means nothing answered within the sensor's range (``distance_m`` is
    then the sensor's maximum and means "clear at least this far"). Which way the
    sensor looks is configuration (``autopilot.sonar_ring``), not part of the reading.
    """

    time_s: float
    sensor_id: int
    distance_m: float
    echo: bool


SensorSample = GpsSample | ImuSample | WheelSample | RangeSample


@fast_init
@dataclass(frozen=True, slots=True, kw_only=True)
class BatterySample:
    """The main battery as the board measures it: pack voltage (V), current drawn (A).

    ``remaining_pct`` is the board's estimate of the charge left (0-100), or ``None``
    when it cannot tell; ``consumed_mah`` the charge drawn since start-up.
    """

    time_s: float
    voltage_v: float
    current_a: float
    consumed_mah: float
    remaining_pct: float | None


def imu_is_finite(sample: ImuSample) -> bool:
    """Every number in the IMU sample is finite (a sum is NaN or infinite if any term is).

    NaN propagates and opposite infinities give NaN; terms so huge that their sum
    overflows are refused too, which is safe (no sensor reports them). The same
    holds for each kind's check below.
    """
    return math.isfinite(
        sample.time_s
        + sample.gyro_x_radps
        + sample.gyro_y_radps
        + sample.gyro_z_radps
        + sample.accel_x_mps2
        + sample.accel_y_mps2
        + sample.accel_z_mps2
        + sample.mag_x_ga
        + sample.mag_y_ga
        + sample.mag_z_ga
    )


def wheel_is_finite(sample: WheelSample) -> bool:
    """Every number in the wheel sample is finite."""
    return math.isfinite(sample.time_s + sample.left_m + sample.right_m)


def range_is_finite(sample: RangeSample) -> bool:
    """Every number in the range sample is finite."""
    return math.isfinite(sample.time_s + sample.distance_m)


def gps_is_finite(sample: GpsSample) -> bool:
    """Every number in the GPS sample is finite."""
    return math.isfinite(
        sample.time_s
        + sample.lat_deg
        + sample.lon_deg
        + sample.alt_m
        + sample.vel_n_mps
        + sample.vel_e_mps
        + sample.hdop
        + sample.h_acc_m
    )


#: Each kind's check, by the sample's class (the estimators call theirs directly).
_FINITE: dict[type, Callable[[Any], bool]] = {
    ImuSample: imu_is_finite,
    WheelSample: wheel_is_finite,
    RangeSample: range_is_finite,
    GpsSample: gps_is_finite,
}


def is_finite(sample: SensorSample) -> bool:
    """Every number in the sample is finite (the check of its kind)."""
    check = _FINITE.get(type(sample))
    if check is not None:
        return check(sample)
    # A subclass of one of the kinds.
    if isinstance(sample, ImuSample):
        return imu_is_finite(sample)
    if isinstance(sample, WheelSample):
        return wheel_is_finite(sample)
    if isinstance(sample, RangeSample):
        return range_is_finite(sample)
    return gps_is_finite(sample)


def usable_fix(fix: GpsSample) -> bool:
    """A 3D fix with finite numbers and a position on the Earth."""
    return (
        fix.fix_type >= GpsFixType.FIX_3D
        and gps_is_finite(fix)
        and -90.0 <= fix.lat_deg <= 90.0
        and -180.0 <= fix.lon_deg <= 180.0
    )


@fast_init
@dataclass(frozen=True, slots=True, kw_only=True)
class WheelCommand:
    """Differential drive: each side's speed as a fraction of its maximum, in [-1, 1]."""

    time_s: float
    left_norm: float
    right_norm: float


@fast_init
@dataclass(frozen=True, slots=True, kw_only=True)
class ThrottleSteeringCommand:
    """Ackermann: throttle and steering as fractions of their maxima, in [-1, 1].

    Positive steering turns right (clockwise yaw), as a positive yaw rate does.
    """

    time_s: float
    throttle_norm: float
    steering_norm: float


ActuatorSetpoint = WheelCommand | ThrottleSteeringCommand
