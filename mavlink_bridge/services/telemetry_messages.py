"""Telemetry messages: each MAVLink message the vehicle streams, encoded from a snapshot.

One pure function per message (``*_for``: a :class:`TelemetrySnapshot` in, the message
record out, or None when it would say nothing true) and :data:`ENCODERS`, the table the
scheduler (:mod:`mavlink_bridge.services.telemetry_service`) builds from; also the identity
AUTOPILOT_VERSION announces. Every scaled integer is clamped into its field and NaN
becomes the field's "unknown": docs/architecture.md, Telemetry.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from autopilot.mavlink_enums import (
    MavBatteryFunction,
    MavBatteryType,
    MavDistanceSensor,
    MavFrame,
    MavLandedState,
    MavProtocolCapability,
    MavSysStatusSensor,
    MissionState,
)
from autopilot.messages import ActuatorSetpoint, WheelCommand
from mavlink_bridge.services.telemetry_snapshot import SensorHealth, SonarReading, TelemetrySnapshot
from mavlink_bridge.wire.fields import battery_fields, battery_status, clamp_f32, clamp_int
from mavlink_bridge.wire.messages import (
    Ahrs,
    Ahrs2,
    Attitude,
    AutopilotVersion,
    BatteryStatus,
    DistanceSensor,
    EkfStatusReport,
    ExtendedSysState,
    GlobalPositionInt,
    GpsRawInt,
    HomePosition,
    LocalPositionNed,
    Meminfo,
    Message,
    MissionCurrent,
    NavControllerOutput,
    ObstacleDistance,
    PositionTargetGlobalInt,
    PowerStatus,
    RawImu,
    RcChannels,
    RcChannelsScaled,
    ServoOutputRaw,
    SimState,
    Simstate,
    SysStatus,
    SystemTime,
    VfrHud,
    Vibration,
)

__all__ = [
    "CAPABILITIES",
    "ENCODERS",
    "OBSTACLE_BINS",
    "OBSTACLE_INCREMENT_DEG",
    "SONAR_STALE_S",
    "Encoded",
    "Identity",
    "ahrs2_for",
    "ahrs_for",
    "as_tuple",
    "attitude_for",
    "autopilot_version_for",
    "battery_status_for",
    "custom_version",
    "distance_sensors_for",
    "ekf_status_report_for",
    "extended_sys_state_for",
    "flight_sw_version",
    "global_position_int_for",
    "gps_raw_int_for",
    "home_position_for",
    "local_position_ned_for",
    "meminfo_for",
    "mission_current_for",
    "nav_controller_output_for",
    "obstacle_distance_for",
    "position_target_global_int_for",
    "power_status_for",
    "raw_imu_for",
    "rc_channels_for",
    "rc_channels_scaled_for",
    "servo_output_raw_for",
    "sim_state_for",
    "simstate_for",
    "sys_status_for",
    "sys_status_sensor_bits",
    "system_time_for",
    "vfr_hud_for",
    "vibration_for",
]

CAPABILITIES = int(
    MavProtocolCapability.MAVLINK2
    | MavProtocolCapability.MISSION_FLOAT
    | MavProtocolCapability.PARAM_FLOAT
    | MavProtocolCapability.MISSION_INT
    | MavProtocolCapability.COMMAND_INT
    | MavProtocolCapability.PARAM_ENCODE_C_CAST
    | MavProtocolCapability.MISSION_FENCE
    | MavProtocolCapability.MISSION_RALLY
    | MavProtocolCapability.SET_POSITION_TARGET_GLOBAL_INT
    | MavProtocolCapability.SET_POSITION_TARGET_LOCAL_NED
    | MavProtocolCapability.SET_ATTITUDE_TARGET
    | MavProtocolCapability.FTP
)
"""What this product implements (docs/mavlink.md, Identity): ArduPilot Rover's bits
(MISSION_FLOAT: legacy MISSION_ITEM; PARAM_FLOAT; SET_ATTITUDE_TARGET in GUIDED; FTP:
the read-only MAVLink FTP of ``ftp_service``) but COMPASS_CALIBRATION (none here), plus
PARAM_ENCODE_C_CAST (the encoding used, said as well as implied by the autopilot type)."""

OBSTACLE_BINS = 72
OBSTACLE_INCREMENT_DEG = 5
"""OBSTACLE_DISTANCE: 72 bins of 5°, bin ``i`` centred ``5 * i`` degrees clockwise from
forward."""

SONAR_STALE_S = 1.0
"""A sonar reading older than this (against the snapshot's time) is not sent."""

_INT16_MAX = 0x7FFF
_UINT16_MAX = 0xFFFF
_INT32_MAX = 0x7FFF_FFFF
_UINT32_MAX = 0xFFFF_FFFF
_UINT64_MAX = 0xFFFF_FFFF_FFFF_FFFF


# ---------------------------------------------------------------------------------------
# The identity (AUTOPILOT_VERSION) and the SYS_STATUS sensor bits.


@dataclass(frozen=True, slots=True, kw_only=True)
class Identity:
    """What AUTOPILOT_VERSION announces (docs/mavlink.md, Identity).

    ``flight_sw_version`` from :func:`flight_sw_version`; ``flight_custom_version`` 8
    bytes (a git hash, :func:`custom_version`); ``uid`` stable across boots. ``banner``
    the STATUSTEXT a PARAM_REQUEST_LIST is answered with first, as ArduPilot's
    ``send_banner`` ("ArduRover V4.7.0-dev (3dfe39b1)"; empty: none).
    """

    capabilities: int
    flight_sw_version: int
    flight_custom_version: tuple[int, ...]
    board_version: int
    vendor_id: int
    product_id: int
    uid: int
    banner: str = ""

    def __post_init__(self) -> None:
        limits = {
            "capabilities": _UINT64_MAX,
            "flight_sw_version": _UINT32_MAX,
            "board_version": _UINT32_MAX,
            "vendor_id": _UINT16_MAX,
            "product_id": _UINT16_MAX,
            "uid": _UINT64_MAX,
        }
        for name, limit in limits.items():
            value = getattr(self, name)
            if not isinstance(value, int) or not 0 <= value <= limit:
                raise ValueError(f"{name} must be an integer 0...{limit}, not {value!r}")
        custom = self.flight_custom_version
        if len(custom) != 8 or not all(isinstance(b, int) and 0 <= b <= 255 for b in custom):
            raise ValueError(f"flight_custom_version must be 8 bytes, not {custom!r}")


def flight_sw_version(major: int, minor: int, patch: int, type_: int = 0) -> int:
    """``major<<24 | minor<<16 | patch<<8 | type``; type 0 DEV ... 255 OFFICIAL.

    Use DEV (0): QGroundControl warns "not latest stable" only for OFFICIAL.
    """
    parts = {"major": major, "minor": minor, "patch": patch, "type_": type_}
    for name, value in parts.items():
        if not 0 <= value <= 255:
            raise ValueError(f"{name} must be 0...255, not {value!r}")
    return major << 24 | minor << 16 | patch << 8 | type_


def custom_version(text: str) -> tuple[int, ...]:
    """The first 8 ASCII characters of ``text`` (a git hash) as bytes, NUL-padded."""
    raw = text.encode("ascii", errors="replace")[:8]
    return tuple(raw.ljust(8, b"\x00"))


#: The MAV_SYS_STATUS_SENSOR bits of SensorHealth's subsystems, in its order, as plain
#: ints (converted once: an enum member costs about 0.1 µs a lookup on CPython 3.11,
#: and every SYS_STATUS needs all of them).
_SUBSYSTEM_BITS = tuple(
    int(flag)
    for flag in (
        MavSysStatusSensor.SENSOR_3D_GYRO,
        MavSysStatusSensor.SENSOR_3D_ACCEL,
        MavSysStatusSensor.SENSOR_3D_MAG,
        MavSysStatusSensor.SENSOR_GPS,
        MavSysStatusSensor.AHRS,
        MavSysStatusSensor.SENSOR_BATTERY,
        MavSysStatusSensor.SENSOR_PROXIMITY,
        MavSysStatusSensor.GEOFENCE,
        MavSysStatusSensor.LOGGING,
        MavSysStatusSensor.PREARM_CHECK,
    )
)


def sys_status_sensor_bits(sensors: SensorHealth) -> tuple[int, int, int]:
    """SYS_STATUS ``onboard_control_sensors_`` (present, enabled, health).

    Each subsystem sets its MAV_SYS_STATUS_SENSOR bit in the masks it qualifies for;
    PREARM_CHECK is present and enabled always, healthy when ``prearm_ok``
    (QGroundControl shows "Ready To Fly" only with it in both enabled and health).
    """
    gyro, accel, mag, gps, ahrs, battery, proximity, geofence, logging, prearm = _SUBSYSTEM_BITS
    present = enabled = health = 0
    for state, bit in (
        (sensors.gyro, gyro),
        (sensors.accel, accel),
        (sensors.mag, mag),
        (sensors.gps, gps),
        (sensors.ahrs, ahrs),
        (sensors.battery, battery),
        (sensors.proximity, proximity),
        (sensors.geofence, geofence),
        (sensors.logging, logging),
    ):
        if state.present:
            present |= bit
        if state.enabled:
            enabled |= bit
        if state.healthy:
            health |= bit
    present |= prearm
    enabled |= prearm
    if sensors.prearm_ok:
        health |= prearm
    return present, enabled, health


# ---------------------------------------------------------------------------------------
# Scaling: every value fits its field, NaN becomes the field's "unknown".


def _time_boot_ms(time_s: float) -> int:
    """uint32 milliseconds since boot, wrapping as MAVLink's time_boot_ms does."""
    ms = time_s * 1000.0  # checked after scaling: a finite time can overflow to infinity
    if not (math.isfinite(ms) and ms >= 0.0):
        return 0
    return round(ms) % (_UINT32_MAX + 1)


def _time_us(time_s: float) -> int:
    us = time_s * 1e6
    if not (math.isfinite(us) and us >= 0.0):
        return 0
    return min(round(us), _UINT64_MAX)


def _deg_e7(deg: float, limit_deg: float) -> int:
    limit = round(limit_deg * 1e7)
    return clamp_int(deg * 1e7, -limit, limit, 0)


def _mm(m: float) -> int:
    return clamp_int(m * 1000.0, -_INT32_MAX - 1, _INT32_MAX, 0)


def _cm_s_int16(mps: float) -> int:
    return clamp_int(mps * 100.0, -_INT16_MAX - 1, _INT16_MAX, 0)


def _cdeg(rad: float) -> int:
    """A heading in centidegrees 0...35999; UINT16_MAX when unknown."""
    if not math.isfinite(rad):
        return _UINT16_MAX
    return round(_degrees_360(rad) * 100.0) % 36000


def _deg_360(rad: float) -> int:
    """A heading in whole degrees 0...359; 0 when unknown (the field has no "unknown")."""
    if not math.isfinite(rad):
        return 0
    return round(_degrees_360(rad)) % 360


def _degrees_360(rad: float) -> float:
    # Wrap before converting: degrees() of a huge finite angle overflows to infinity.
    return math.degrees(math.remainder(rad, math.tau)) % 360.0


def _wrap_pi(rad: float) -> float:
    """An angle in -pi...pi, as ATTITUDE reports yaw; 0 when unknown."""
    if not math.isfinite(rad):
        return 0.0
    return math.remainder(rad, math.tau)


def _has_position(s: TelemetrySnapshot) -> bool:
    """A position worth drawing on a map: valid, on the Earth, and not 0/0."""
    if not (s.position_valid and -90.0 <= s.lat_deg <= 90.0 and -180.0 <= s.lon_deg <= 180.0):
        return False  # also refuses NaN, which fails every comparison
    return (_deg_e7(s.lat_deg, 90.0), _deg_e7(s.lon_deg, 180.0)) != (0, 0)


# ---------------------------------------------------------------------------------------
# Messages from a snapshot (None: nothing true to say now).


def sys_status_for(s: TelemetrySnapshot) -> SysStatus:
    """SYS_STATUS: sensor bits, battery voltage (mV), current (cA), charge left (%)."""
    present, enabled, health = sys_status_sensor_bits(s.sensors)
    voltage_mv, current_ca, remaining = battery_fields(s.battery)
    return SysStatus(
        onboard_control_sensors_present=present,
        onboard_control_sensors_enabled=enabled,
        onboard_control_sensors_health=health,
        load=0,
        voltage_battery=voltage_mv,
        current_battery=current_ca,
        battery_remaining=remaining,
        drop_rate_comm=0,
        errors_comm=0,
        errors_count1=0,
        errors_count2=0,
        errors_count3=0,
        errors_count4=0,
    )


def global_position_int_for(s: TelemetrySnapshot) -> GlobalPositionInt | None:
    """GLOBAL_POSITION_INT (degE7, mm, cm/s, cdeg); None without a position."""
    if not _has_position(s):
        return None
    return GlobalPositionInt(
        time_boot_ms=_time_boot_ms(s.time_boot_s),
        lat=_deg_e7(s.lat_deg, 90.0),
        lon=_deg_e7(s.lon_deg, 180.0),
        alt=_mm(s.alt_amsl_m),
        relative_alt=_mm(s.relative_alt_m),
        vx=_cm_s_int16(s.vn_mps),
        vy=_cm_s_int16(s.ve_mps),
        vz=_cm_s_int16(s.vd_mps),
        hdg=_cdeg(s.yaw_rad),
    )


def local_position_ned_for(s: TelemetrySnapshot) -> LocalPositionNed | None:
    """LOCAL_POSITION_NED from the EKF origin; None without a position."""
    if not (s.position_valid and math.isfinite(s.n_m) and math.isfinite(s.e_m)):
        return None
    return LocalPositionNed(
        time_boot_ms=_time_boot_ms(s.time_boot_s),
        x=clamp_f32(s.n_m),
        y=clamp_f32(s.e_m),
        z=clamp_f32(s.d_m),
        vx=clamp_f32(s.vn_mps),
        vy=clamp_f32(s.ve_mps),
        vz=clamp_f32(s.vd_mps),
    )


def attitude_for(s: TelemetrySnapshot) -> Attitude:
    """ATTITUDE: a level rover, yaw in -pi...pi, yaw rate."""
    return Attitude(
        time_boot_ms=_time_boot_ms(s.time_boot_s),
        roll=0.0,
        pitch=0.0,
        yaw=_wrap_pi(s.yaw_rad),
        rollspeed=0.0,
        pitchspeed=0.0,
        yawspeed=clamp_f32(s.yaw_rate_radps),
    )


def gps_raw_int_for(s: TelemetrySnapshot) -> GpsRawInt:
    """GPS_RAW_INT from the latest fix; fix_type 0 NO_GPS and "unknown"s without one.

    eph = HDOP x 100, epv unknown, vel and cog from the fix's velocity.
    """
    gps = s.gps
    time_usec = _time_us(s.time_boot_s)
    if gps is None:
        return GpsRawInt(
            time_usec=time_usec,
            fix_type=0,
            lat=0,
            lon=0,
            alt=0,
            eph=_UINT16_MAX,
            epv=_UINT16_MAX,
            vel=_UINT16_MAX,
            cog=_UINT16_MAX,
            satellites_visible=255,
        )
    speed_mps = math.hypot(gps.vel_n_mps, gps.vel_e_mps)
    course = math.atan2(gps.vel_e_mps, gps.vel_n_mps) if math.isfinite(speed_mps) else math.nan
    return GpsRawInt(
        time_usec=time_usec,
        fix_type=clamp_int(int(gps.fix_type), 0, 255, 0),
        lat=_deg_e7(gps.lat_deg, 90.0),
        lon=_deg_e7(gps.lon_deg, 180.0),
        alt=_mm(gps.alt_m),
        eph=clamp_int(gps.hdop * 100.0, 0, _UINT16_MAX - 1, _UINT16_MAX),
        epv=_UINT16_MAX,
        vel=clamp_int(speed_mps * 100.0, 0, _UINT16_MAX - 1, _UINT16_MAX),
        cog=_cdeg(course),
        satellites_visible=255 if gps.satellites < 0 else min(gps.satellites, 254),
    )


def vfr_hud_for(s: TelemetrySnapshot) -> VfrHud:
    """VFR_HUD: ground speed (also as airspeed: no airspeed sensor), heading 0...359,
    throttle 0...100 % (its magnitude in reverse), altitude AMSL, climb rate."""
    speed = clamp_f32(s.ground_speed_mps)
    return VfrHud(
        airspeed=speed,
        groundspeed=speed,
        heading=_deg_360(s.yaw_rad),
        throttle=clamp_int(abs(s.throttle_pct), 0, 100, 0),
        alt=clamp_f32(s.alt_amsl_m),
        climb=clamp_f32(-s.vd_mps),
    )


def home_position_for(s: TelemetrySnapshot) -> HomePosition | None:
    """HOME_POSITION; None before a home exists.

    x/y/z are 0: the local frame's origin is home (docs/mavlink.md). The approach vector is
    unused (0) and q the identity.
    """
    home = s.home
    if home is None:
        return None
    return HomePosition(
        latitude=_deg_e7(home.lat_deg, 90.0),
        longitude=_deg_e7(home.lon_deg, 180.0),
        altitude=_mm(home.alt_m),
        x=0.0,
        y=0.0,
        z=0.0,
        q=(1.0, 0.0, 0.0, 0.0),
        approach_x=0.0,
        approach_y=0.0,
        approach_z=0.0,
        time_usec=_time_us(s.time_boot_s),
    )


def battery_status_for(s: TelemetrySnapshot) -> BatteryStatus | None:
    """BATTERY_STATUS of battery 0 (function ALL, type LIPO); None without a measurement.

    voltages[0] is the pack voltage in mV, the other cells UINT16_MAX (not measured);
    temperature INT16_MAX (unknown); energy_consumed -1 (unknown).
    """
    if s.battery is None:
        return None
    return battery_status(
        s.battery, battery_function=MavBatteryFunction.ALL, battery_type=MavBatteryType.LIPO
    )


def extended_sys_state_for(s: TelemetrySnapshot) -> ExtendedSysState:
    """EXTENDED_SYS_STATE: landed_state UNDEFINED, as ArduPilot Rover (docs/mavlink.md)."""
    return ExtendedSysState(vtol_state=0, landed_state=MavLandedState.UNDEFINED)


def nav_controller_output_for(s: TelemetrySnapshot) -> NavControllerOutput | None:
    """NAV_CONTROLLER_OUTPUT as ArduPilot Rover; None outside autonomous modes.

    Bearings in whole degrees 0...359 (ArduPilot's 0...360 bearings), wp_dist in metres
    clamped to uint16 (0 when unknown), aspd_error the speed error.
    """
    nav = s.nav
    if nav is None:
        return None
    return NavControllerOutput(
        nav_roll=0.0,
        nav_pitch=0.0,
        nav_bearing=_deg_360(nav.nav_bearing_rad),
        target_bearing=_deg_360(nav.target_bearing_rad),
        wp_dist=clamp_int(nav.wp_dist_m, 0, _UINT16_MAX, 0),
        alt_error=0.0,
        aspd_error=clamp_f32(nav.speed_error_mps),
        xtrack_error=clamp_f32(nav.xtrack_m),
    )


_TARGET_POSITION_ONLY = 0xF000 | 8 | 16 | 32 | 64 | 128 | 256 | 1024 | 2048
"""POSITION_TARGET_TYPEMASK: every field ignored but the position, as ArduPilot Rover."""


def position_target_global_int_for(s: TelemetrySnapshot) -> PositionTargetGlobalInt | None:
    """POSITION_TARGET_GLOBAL_INT: where the vehicle is going, in autonomous modes (frame
    GLOBAL, altitude AMSL, only the position set), as ArduPilot Rover; None otherwise."""
    target = s.nav.target if s.nav is not None else None
    if target is None:
        return None
    return PositionTargetGlobalInt(
        time_boot_ms=_time_boot_ms(s.time_boot_s),
        coordinate_frame=0,
        type_mask=_TARGET_POSITION_ONLY,
        lat_int=_deg_e7(target.lat_deg, 90.0),
        lon_int=_deg_e7(target.lon_deg, 180.0),
        alt=clamp_f32(target.alt_m),
        vx=0.0,
        vy=0.0,
        vz=0.0,
        afx=0.0,
        afy=0.0,
        afz=0.0,
        yaw=0.0,
        yaw_rate=0.0,
    )


def mission_current_for(s: TelemetrySnapshot) -> MissionCurrent:
    """MISSION_CURRENT: seq, total (home excluded), mission_state, mission_mode."""
    mission = s.mission
    state = mission.mission_state
    return MissionCurrent(
        seq=clamp_int(mission.seq, 0, _UINT16_MAX, 0),
        total=clamp_int(mission.total, 0, _UINT16_MAX, 0),
        mission_state=state if 0 <= state <= MissionState.COMPLETE else MissionState.UNKNOWN,
        mission_mode=clamp_int(mission.mission_mode, 0, 255, 0),
    )


def ekf_status_report_for(s: TelemetrySnapshot) -> EkfStatusReport:
    """EKF_STATUS_REPORT: flags and test ratios (MAVProxy: red from 1, orange from 0.5)."""
    ekf = s.ekf
    return EkfStatusReport(
        flags=ekf.flags & _UINT16_MAX,
        velocity_variance=clamp_f32(ekf.velocity_ratio),
        pos_horiz_variance=clamp_f32(ekf.pos_horiz_ratio),
        pos_vert_variance=clamp_f32(ekf.pos_vert_ratio),
        compass_variance=clamp_f32(ekf.compass_ratio),
        terrain_alt_variance=clamp_f32(ekf.terrain_ratio),
    )


def system_time_for(s: TelemetrySnapshot, time_unix_usec: int = 0) -> SystemTime:
    """SYSTEM_TIME: boot time, and the wall clock's time when the shell knows one (the core
    has none: 0; see ``TelemetryService.unix_time_us``)."""
    return SystemTime(time_unix_usec=time_unix_usec, time_boot_ms=_time_boot_ms(s.time_boot_s))


def _cm(m: float) -> int:
    return clamp_int(m * 100.0, 0, _UINT16_MAX - 1, 0)


def _fresh(s: TelemetrySnapshot) -> list[SonarReading]:
    """The sonars whose reading is worth sending now: finite and recent."""
    return [
        r
        for r in s.sonars
        if r.time_s is not None
        and math.isfinite(r.distance_m)
        and s.time_boot_s - r.time_s <= SONAR_STALE_S
    ]


def _reading_cm(r: SonarReading) -> int:
    """The current distance in cm: within min...max for an echo, max + 1 for none."""
    max_cm = _cm(r.mount.max_m)
    if not r.echo:
        return max_cm + 1
    return min(_cm(r.distance_m), max_cm)


def distance_sensors_for(s: TelemetrySnapshot) -> tuple[DistanceSensor, ...]:
    """One DISTANCE_SENSOR per sonar with a fresh reading (at most SONAR_STALE_S old, finite)."""
    fresh = _fresh(s)
    if not fresh:
        return ()
    out = []
    ultrasound = MavDistanceSensor.ULTRASOUND  # looked up once, not once per sonar
    for r in fresh:
        m = r.mount
        cone = clamp_f32(m.cone_rad)
        out.append(
            DistanceSensor(
                time_boot_ms=_time_boot_ms(r.time_s if r.time_s is not None else s.time_boot_s),
                min_distance=_cm(m.min_m),
                max_distance=_cm(m.max_m),
                current_distance=_reading_cm(r),
                type=ultrasound,
                id=m.sensor_id,
                orientation=m.orientation,
                covariance=255,
                horizontal_fov=cone,
                vertical_fov=cone,
            )
        )
    return tuple(out)


def obstacle_distance_for(s: TelemetrySnapshot) -> ObstacleDistance | None:
    """OBSTACLE_DISTANCE: the ring in 72 bins of 5° (BODY_FRD, the nearest reading wins in a
    bin, 65535 where no sonar sees); None without a ring."""
    if not s.sonars:
        return None
    distances = [_UINT16_MAX] * OBSTACLE_BINS
    for r in _fresh(s):
        value = _reading_cm(r)
        yaw_deg = _degrees_360(r.mount.yaw_rad)
        half_deg = 0.5 * math.degrees(r.mount.cone_rad) + 1e-6
        bins = [
            i
            for i in range(OBSTACLE_BINS)
            if abs(math.remainder(i * OBSTACLE_INCREMENT_DEG - yaw_deg, 360.0)) <= half_deg
        ]
        if not bins:
            bins = [round(yaw_deg / OBSTACLE_INCREMENT_DEG) % OBSTACLE_BINS]
        for i in bins:
            distances[i] = min(distances[i], value)
    return ObstacleDistance(
        time_usec=_time_us(s.time_boot_s),
        sensor_type=MavDistanceSensor.ULTRASOUND,
        distances=tuple(distances),
        increment=OBSTACLE_INCREMENT_DEG,
        min_distance=min(_cm(r.mount.min_m) for r in s.sonars),
        max_distance=max(_cm(r.mount.max_m) for r in s.sonars),
        increment_f=float(OBSTACLE_INCREMENT_DEG),
        angle_offset=0.0,
        frame=MavFrame.BODY_FRD,
    )


_G = 9.80665
_PWM_TRIM = 1500
_PWM_SPAN = 400
"""ArduPilot's SERVOn_TRIM 1500 and SERVOn_MIN/MAX 1100/1900: a motor's -1...1."""
_RC_SPAN = 500
"""An RC channel's 1000...2000 us for the sticks' -1...1 (ArduPilot's RCn_MIN/MAX)."""


def _int16(value: float) -> int:
    return clamp_int(value, -_INT16_MAX - 1, _INT16_MAX, 0)


def raw_imu_for(s: TelemetrySnapshot) -> RawImu | None:
    """RAW_IMU from the board's latest IMU sample, as ArduPilot scales it (mG, mrad/s,
    mgauss); id 0, temperature 0 (not measured). None before the first sample."""
    imu = s.imu
    if imu is None:
        return None
    return RawImu(
        time_usec=_time_us(imu.time_s),
        xacc=_int16(imu.accel_x_mps2 * 1000.0 / _G),
        yacc=_int16(imu.accel_y_mps2 * 1000.0 / _G),
        zacc=_int16(imu.accel_z_mps2 * 1000.0 / _G),
        xgyro=_int16(imu.gyro_x_radps * 1000.0),
        ygyro=_int16(imu.gyro_y_radps * 1000.0),
        zgyro=_int16(imu.gyro_z_radps * 1000.0),
        xmag=_int16(imu.mag_x_ga * 1000.0),
        ymag=_int16(imu.mag_y_ga * 1000.0),
        zmag=_int16(imu.mag_z_ga * 1000.0),
        id=0,
        temperature=0,
    )


def power_status_for(s: TelemetrySnapshot) -> PowerStatus:
    """POWER_STATUS: the companion measures neither its 5 V rail nor the servo rail (0)."""
    return PowerStatus(Vcc=0, Vservo=0, flags=0)


def meminfo_for(s: TelemetrySnapshot) -> Meminfo:
    """MEMINFO: brkval 0, freemem 65535 (the 16-bit field's "64 KiB or more", as
    ArduPilot's SITL sends), freemem32 0: a companion's memory is not measured."""
    return Meminfo(brkval=0, freemem=_UINT16_MAX, freemem32=0)


def _servo_pwm(norm: float) -> int:
    return clamp_int(_PWM_TRIM + _PWM_SPAN * norm, _PWM_TRIM - _PWM_SPAN, _PWM_TRIM + _PWM_SPAN, 0)


def _outputs(setpoint: ActuatorSetpoint | None) -> tuple[float, float] | None:
    """(output 1, output 3) in -1...1: left/right wheels (skid steering, ArduPilot's
    SERVO1/3_FUNCTION 73/74) or steering/throttle (Ackermann, 26/70)."""
    if setpoint is None:
        return None
    if isinstance(setpoint, WheelCommand):
        return setpoint.left_norm, setpoint.right_norm
    return setpoint.steering_norm, setpoint.throttle_norm


def servo_output_raw_for(s: TelemetrySnapshot) -> ServoOutputRaw | None:
    """SERVO_OUTPUT_RAW: the motors' commands as ArduPilot's PWM (servo1/servo3, 1100...1900,
    1500 stopped); the other servos 0 (not used). None before the first cycle."""
    outputs = _outputs(s.setpoint)
    if outputs is None:
        return None
    first, third = outputs
    return ServoOutputRaw(
        time_usec=_time_us(s.time_boot_s) % (_UINT32_MAX + 1),
        port=0,
        servo1_raw=_servo_pwm(first),
        servo2_raw=0,
        servo3_raw=_servo_pwm(third),
        servo4_raw=0,
        servo5_raw=0,
        servo6_raw=0,
        servo7_raw=0,
        servo8_raw=0,
    )


def rc_channels_scaled_for(s: TelemetrySnapshot) -> RcChannelsScaled | None:
    """RC_CHANNELS_SCALED as ArduPilot Rover's SERVO_OUT: outputs 1 and 3 in -10000...10000;
    rssi 255 (unknown). None before the first cycle."""
    outputs = _outputs(s.setpoint)
    if outputs is None:
        return None
    first, third = outputs
    return RcChannelsScaled(
        time_boot_ms=_time_boot_ms(s.time_boot_s),
        port=0,
        chan1_scaled=clamp_int(first * 10000.0, -10000, 10000, 0),
        chan2_scaled=0,
        chan3_scaled=clamp_int(third * 10000.0, -10000, 10000, 0),
        chan4_scaled=0,
        chan5_scaled=0,
        chan6_scaled=0,
        chan7_scaled=0,
        chan8_scaled=0,
        rssi=255,
    )


def _rc_us(norm: float) -> int:
    return clamp_int(_PWM_TRIM + _RC_SPAN * norm, 1000, 2000, _PWM_TRIM)


def rc_channels_for(s: TelemetrySnapshot) -> RcChannels:
    """RC_CHANNELS: the vehicle has no RC receiver; the pilot's manual input is its radio,
    as ArduPilot Rover takes MANUAL_CONTROL: channel 1 steering, channel 3 throttle
    (1000...2000 us), chancount 3 while the input is fresh; without one chancount 0. Every
    other channel is UINT16_MAX (unused), rssi 255 (unknown)."""
    manual = s.manual
    steer = thr = _UINT16_MAX
    count = 0
    if manual is not None:
        steer, thr, count = _rc_us(manual.steering_norm), _rc_us(manual.throttle_norm), 3
    unused = _UINT16_MAX
    return RcChannels(
        time_boot_ms=_time_boot_ms(s.time_boot_s),
        chancount=count,
        chan1_raw=steer,
        chan2_raw=unused,
        chan3_raw=thr,
        chan4_raw=unused,
        chan5_raw=unused,
        chan6_raw=unused,
        chan7_raw=unused,
        chan8_raw=unused,
        chan9_raw=unused,
        chan10_raw=unused,
        chan11_raw=unused,
        chan12_raw=unused,
        chan13_raw=unused,
        chan14_raw=unused,
        chan15_raw=unused,
        chan16_raw=unused,
        chan17_raw=unused,
        chan18_raw=unused,
        rssi=255,
    )


def ahrs_for(s: TelemetrySnapshot) -> Ahrs:
    """AHRS: ArduPilot's DCM figures (gyro drift, weights, errors); the vehicle has no DCM,
    so every field is 0."""
    return Ahrs(
        omegaIx=0.0,
        omegaIy=0.0,
        omegaIz=0.0,
        accel_weight=0.0,
        renorm_val=0.0,
        error_rp=0.0,
        error_yaw=0.0,
    )


def ahrs2_for(s: TelemetrySnapshot) -> Ahrs2 | None:
    """AHRS2, ArduPilot's second attitude/position solution: the vehicle has one estimator,
    so it is that estimate again (level, yaw in -pi...pi, altitude AMSL); None without a
    position."""
    if not _has_position(s):
        return None
    return Ahrs2(
        roll=0.0,
        pitch=0.0,
        yaw=_wrap_pi(s.yaw_rad),
        altitude=clamp_f32(s.alt_amsl_m),
        lat=_deg_e7(s.lat_deg, 90.0),
        lng=_deg_e7(s.lon_deg, 180.0),
    )


def vibration_for(s: TelemetrySnapshot) -> Vibration:
    """VIBRATION: not measured (0), no clipping counted (0)."""
    return Vibration(
        time_usec=_time_us(s.time_boot_s),
        vibration_x=0.0,
        vibration_y=0.0,
        vibration_z=0.0,
        clipping_0=0,
        clipping_1=0,
        clipping_2=0,
    )


def simstate_for(s: TelemetrySnapshot) -> Simstate | None:
    """SIMSTATE: the simulator's truth (attitude, perfect IMU, position); None on a real
    vehicle."""
    t = s.truth
    if t is None:
        return None
    return Simstate(
        roll=clamp_f32(t.roll_rad),
        pitch=clamp_f32(t.pitch_rad),
        yaw=_wrap_pi(t.yaw_rad),
        xacc=clamp_f32(t.accel_x_mps2),
        yacc=clamp_f32(t.accel_y_mps2),
        zacc=clamp_f32(t.accel_z_mps2),
        xgyro=clamp_f32(t.gyro_x_radps),
        ygyro=clamp_f32(t.gyro_y_radps),
        zgyro=clamp_f32(t.gyro_z_radps),
        lat=_deg_e7(t.lat_deg, 90.0),
        lng=_deg_e7(t.lon_deg, 180.0),
    )


def sim_state_for(s: TelemetrySnapshot) -> SimState | None:
    """SIM_STATE: the same truth with its quaternion and velocity; the truth is exact
    (standard deviations 0). None on a real vehicle."""
    t = s.truth
    if t is None:
        return None
    roll, pitch, yaw = _wrap_pi(t.roll_rad), _wrap_pi(t.pitch_rad), _wrap_pi(t.yaw_rad)
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    lat = t.lat_deg if math.isfinite(t.lat_deg) else 0.0
    lon = t.lon_deg if math.isfinite(t.lon_deg) else 0.0
    return SimState(
        q1=cr * cp * cy + sr * sp * sy,
        q2=sr * cp * cy - cr * sp * sy,
        q3=cr * sp * cy + sr * cp * sy,
        q4=cr * cp * sy - sr * sp * cy,
        roll=roll,
        pitch=pitch,
        yaw=yaw,
        xacc=clamp_f32(t.accel_x_mps2),
        yacc=clamp_f32(t.accel_y_mps2),
        zacc=clamp_f32(t.accel_z_mps2),
        xgyro=clamp_f32(t.gyro_x_radps),
        ygyro=clamp_f32(t.gyro_y_radps),
        zgyro=clamp_f32(t.gyro_z_radps),
        lat=max(-90.0, min(90.0, lat)),
        lon=max(-180.0, min(180.0, lon)),
        alt=clamp_f32(t.alt_amsl_m),
        std_dev_horz=0.0,
        std_dev_vert=0.0,
        vn=clamp_f32(t.vn_mps),
        ve=clamp_f32(t.ve_mps),
        vd=clamp_f32(t.vd_mps),
        lat_int=_deg_e7(t.lat_deg, 90.0),
        lon_int=_deg_e7(t.lon_deg, 180.0),
    )


def autopilot_version_for(identity: Identity) -> AutopilotVersion:
    """AUTOPILOT_VERSION from the identity; middleware and OS versions 0."""
    return AutopilotVersion(
        capabilities=identity.capabilities,
        flight_sw_version=identity.flight_sw_version,
        middleware_sw_version=0,
        os_sw_version=0,
        board_version=identity.board_version,
        flight_custom_version=identity.flight_custom_version,
        middleware_custom_version=(0,) * 8,
        os_custom_version=(0,) * 8,
        vendor_id=identity.vendor_id,
        product_id=identity.product_id,
        uid=identity.uid,
    )


Encoded = Message | None | tuple[Message, ...]
"""What an encoder returns: one message, None for nothing to say, or several copies."""

ENCODERS: dict[int, Callable[[TelemetrySnapshot], Encoded]] = {
    RawImu.MSG_ID: raw_imu_for,
    SysStatus.MSG_ID: sys_status_for,
    PowerStatus.MSG_ID: power_status_for,
    Meminfo.MSG_ID: meminfo_for,
    GlobalPositionInt.MSG_ID: global_position_int_for,
    LocalPositionNed.MSG_ID: local_position_ned_for,
    Attitude.MSG_ID: attitude_for,
    GpsRawInt.MSG_ID: gps_raw_int_for,
    VfrHud.MSG_ID: vfr_hud_for,
    HomePosition.MSG_ID: home_position_for,
    BatteryStatus.MSG_ID: battery_status_for,
    ExtendedSysState.MSG_ID: extended_sys_state_for,
    NavControllerOutput.MSG_ID: nav_controller_output_for,
    PositionTargetGlobalInt.MSG_ID: position_target_global_int_for,
    MissionCurrent.MSG_ID: mission_current_for,
    EkfStatusReport.MSG_ID: ekf_status_report_for,
    SystemTime.MSG_ID: system_time_for,
    DistanceSensor.MSG_ID: distance_sensors_for,
    ObstacleDistance.MSG_ID: obstacle_distance_for,
    RcChannelsScaled.MSG_ID: rc_channels_scaled_for,
    ServoOutputRaw.MSG_ID: servo_output_raw_for,
    RcChannels.MSG_ID: rc_channels_for,
    Simstate.MSG_ID: simstate_for,
    Ahrs2.MSG_ID: ahrs2_for,
    Ahrs.MSG_ID: ahrs_for,
    Vibration.MSG_ID: vibration_for,
    SimState.MSG_ID: sim_state_for,
}
"""Each streamable message's encoder: one message, None for nothing to say, or several
copies (DISTANCE_SENSOR, one per sonar; an empty tuple is nothing to say)."""


def as_tuple(built: Encoded) -> tuple[Message, ...]:
    """An encoder's result as the messages to send."""
    if built is None:
        return ()
    if isinstance(built, tuple):
        return built
    return (built,)
