"""Sensor samples for tests: a GPS fix at a NED point, a level IMU with a compass heading."""

from __future__ import annotations

import math

from autopilot.geodesy import LocalFrame
from autopilot.magnetic import declination_rad
from autopilot.messages import GpsFixType, GpsSample, ImuSample
from sitl.sensors import FIELD_H_GA, FIELD_Z_GA, GRAVITY_MPS2


def gps_fix(
    frame: LocalFrame,
    t: float,
    n_m: float = 0.0,
    e_m: float = 0.0,
    *,
    vel_n_mps: float = 0.0,
    vel_e_mps: float = 0.0,
    fix: GpsFixType = GpsFixType.FIX_3D,
) -> GpsSample:
    """A fix at (n_m, e_m) of ``frame``, received at ``t``."""
    lat, lon, alt = frame.to_geodetic(n_m, e_m, 0.0)
    return GpsSample(
        time_s=t,
        fix_type=fix,
        lat_deg=lat,
        lon_deg=lon,
        alt_m=alt,
        vel_n_mps=vel_n_mps,
        vel_e_mps=vel_e_mps,
        hdop=0.8,
        satellites=12,
    )


def level_imu(
    t: float,
    yaw_rad: float = 0.0,
    gyro_radps: float = 0.0,
    accel_mps2: float = 0.0,
    *,
    declination_rad: float = 0.0,
) -> ImuSample:
    """A level IMU heading ``yaw_rad`` (clockwise from true north) at a place whose
    declination is ``declination_rad``: its compass reads ``yaw_rad − declination``."""
    yaw_rad -= declination_rad
    return ImuSample(
        time_s=t,
        gyro_x_radps=0.0,
        gyro_y_radps=0.0,
        gyro_z_radps=gyro_radps,
        accel_x_mps2=accel_mps2,
        accel_y_mps2=0.0,
        accel_z_mps2=-GRAVITY_MPS2,
        mag_x_ga=FIELD_H_GA * math.cos(yaw_rad),
        mag_y_ga=-FIELD_H_GA * math.sin(yaw_rad),
        mag_z_ga=FIELD_Z_GA,
    )


def vehicle_compass(frame: LocalFrame, t: float, yaw_rad: float = 0.0) -> ImuSample:
    """A level IMU heading ``yaw_rad`` at ``frame``'s origin, for a vehicle that takes
    the declination there from the world magnetic model (``COMPASS_AUTODEC``)."""
    o = frame.origin
    return level_imu(t, yaw_rad, declination_rad=declination_rad(o.lat_deg, o.lon_deg))
