"""Telemetry out (sans-IO): the vehicle's state streamed to every ground-station link.

Theory of operation
-------------------
The runner hands in a :class:`TelemetrySnapshot` (SI units, the estimate, GPS, home,
battery, sensor health, navigation, mission progress, EKF health) every control cycle
with :meth:`TelemetryService.update`, or, with :meth:`~TelemetryService.update_lazily`,
a way to build it and the home it holds: then the snapshot is built only when a message
needs it (most 50 Hz cycles send nothing, and building one costs a third of the
vehicle's cycle), at most once per cycle, and :meth:`~TelemetryService.capture` builds
it before anything outside the cycle can change what it would say. The service owns
only *when* each message goes to which link and *how* the snapshot is scaled into
MAVLink's integers; it never changes vehicle state, reads no clock (time is ``now``,
monotonic seconds) and does no I/O.

Streams. Every link has its own rate for each streamed message (:data:`DEFAULT_RATES_HZ`):
ArduPilot Rover 4.7's defaults, every message of its stream groups at 1 Hz (its MAVn_*
stream-rate parameters), in its groups' order; HOME_POSITION, in no group, at 1 Hz too
(ArduPilot sends it only on a change; see docs/mavlink.md); EXTENDED_SYS_STATE and
SIM_STATE are streamable but off (0) until asked for. A link starts at the defaults when
it is added, or when any frame first arrives on it; only ground-station links should be
fed in (the io-board link is not one). AUTOPILOT_VERSION is never streamed, only
requested. Rates change per link, never for the others:

- SET_MESSAGE_INTERVAL (:meth:`~TelemetryService.set_message_interval`, called by the
  command service): -1 off, 0 back to the default (the rate REQUEST_DATA_STREAM last
  gave the message's group on that link, as ArduPilot, else the default rate), > 0 an
  interval in microseconds;
  GET_MESSAGE_INTERVAL reads it back (:meth:`~TelemetryService.message_interval`).
- REQUEST_DATA_STREAM (handled here, no ACK, as ArduPilot): ArduPilot Rover's STREAM_*
  groups (:data:`STREAM_GROUPS`) for the messages this vehicle has: 0 ALL, 1 RAW_SENSORS
  (RAW_IMU), 2 EXTENDED_STATUS (SYS_STATUS, POWER_STATUS, MEMINFO, MISSION_CURRENT,
  GPS_RAW_INT, NAV_CONTROLLER_OUTPUT, POSITION_TARGET_GLOBAL_INT), 3 RC_CHANNELS
  (SERVO_OUTPUT_RAW, RC_CHANNELS), 4 RAW_CONTROLLER (RC_CHANNELS_SCALED), 6 POSITION
  (GLOBAL_POSITION_INT, LOCAL_POSITION_NED), 10 EXTRA1 (ATTITUDE, SIMSTATE, AHRS2), 11
  EXTRA2 (VFR_HUD), 12 EXTRA3 (AHRS, DISTANCE_SENSOR, SYSTEM_TIME, BATTERY_STATUS,
  EKF_STATUS_REPORT, VIBRATION, and OBSTACLE_DISTANCE, which ArduPilot does not send).
  HOME_POSITION and EXTENDED_SYS_STATE belong to no group, as in ArduPilot Rover.
  start_stop 0 or a rate of 0 stops the group; start_stop other than 0/1 is ignored, as
  ArduPilot does.

TIMESYNC (:meth:`~TelemetryService.handle_timesync`): a request (tc1 0) is answered on
its link with our time in ns and ts1 echoed; every link gets our own request every
:data:`TIMESYNC_PERIOD_S`. PARAM_REQUEST_LIST gets the identity's banner on its link.

Whichever came last wins. Every rate is capped at :data:`MAX_RATE_HZ` (50 Hz). A
changed rate restarts that stream: one copy at once, then on the new grid; asking
again for the rate already in force changes nothing (QGroundControl and MAVProxy
repeat their stream requests).

Scheduling. Each (link, message) stream has a fixed grid ``start + n * period``; a
message is due when ``now`` reaches its grid point. ``messages_to_send(now)`` sends each
due message once and moves the stream to the first grid point after ``now``: a late
call gives one copy, never a burst of catch-up copies, and the rate does not drift
with the caller's jitter. Messages are built from the snapshot at most once per
snapshot and shared, as the same frozen record, by every link they go to. When
nothing is due the call returns at once; it runs at 50 Hz with several links.

Conditional messages are skipped (their grid moves on) while they would say nothing
true: GLOBAL_POSITION_INT, LOCAL_POSITION_NED and AHRS2 without a position (QGroundControl
then places the vehicle from GPS_RAW_INT, and a 0/0 position is never sent), RAW_IMU
before an IMU sample, SERVO_OUTPUT_RAW and RC_CHANNELS_SCALED before a motor command,
SIMSTATE and SIM_STATE without a simulator's truth,
HOME_POSITION before a home exists, NAV_CONTROLLER_OUTPUT outside autonomous modes
(``snapshot.nav`` None), BATTERY_STATUS without a battery measurement, DISTANCE_SENSOR
and OBSTACLE_DISTANCE without a sonar ring. Nothing is sent before the first snapshot.

Sonars. DISTANCE_SENSOR is one message per sonar with a fresh reading (at most
:data:`SONAR_STALE_S` old, finite): ``id`` the sensor id, ``orientation`` 0-7 = 0°, 45°
... clockwise from forward (ArduPilot's and QGroundControl's reading), type 1
ULTRASOUND, covariance 255 (unknown), min/max/current in cm, "no echo" as max + 1 (so
ArduPilot clears that sector), fields of view the cone. A sonar that falls silent or
reads NaN is not sent (ArduPilot drops a sensor after 500 ms of silence, as a ground
station should). OBSTACLE_DISTANCE is the ring in 72 bins of 5° in BODY_FRD (frame
12): bin ``i`` is centred ``5 * i`` degrees clockwise from forward (angle_offset 0,
increment 5, increment_f 5.0); each fresh sonar fills every bin whose centre lies in its
cone (at least the nearest bin), the nearest reading winning; "no echo" is the sonar's
max + 1 cm (max_distance + 1, "clear", when the ring shares one maximum); bins no sonar
sees are 65535 (unknown).

Requests. :meth:`~TelemetryService.request_message` (REQUEST_MESSAGE,
GET_HOME_POSITION, REQUEST_AUTOPILOT_CAPABILITIES) builds the message at once and
queues it for the requesting link only; the command service ACKs with the returned
MAV_RESULT: 0, 3 for a message we do not send, 4 when it cannot be built now (no home,
no position, no snapshot yet). :meth:`~TelemetryService.send_now` queues a broadcast
(``Outgoing.to`` None) built from the latest snapshot at the next
``messages_to_send``: HOME_POSITION after DO_SET_HOME, MISSION_CURRENT after a
set-current (hand in the new snapshot first). A new or moved home is broadcast at once
by ``update`` itself. A queued copy replaces the periodic one due in the same call.

Fields (``*_for`` functions, ArduPilot Rover's conventions). Every scaled integer is
clamped into its C type (and its documented range: headings 0...35999 cdeg, latitudes
within +-90 deg), and NaN becomes the field's "unknown" value (UINT16_MAX for eph, vel,
cog and hdg, -1 for current and battery_remaining, 255 satellites) or 0 where it has
none; float fields take 0 for NaN and are clamped to float32's range. So
``Codec.encode`` accepts whatever the service builds, whatever the snapshot holds.
MISSION_CURRENT carries ``mission_id`` only once the installed dialect has the field
(pymavlink 2.4.50's has not): :class:`MissionProgress` keeps it meanwhile.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar

from autopilot.estimator import EstimatorHealth
from autopilot.geodesy import GeoPoint
from autopilot.mavlink_enums import (
    EkfStatusFlags,
    MavBatteryFunction,
    MavBatteryType,
    MavDistanceSensor,
    MavFrame,
    MavLandedState,
    MavProtocolCapability,
    MavResult,
    MavSeverity,
    MavSysStatusSensor,
    MissionState,
)
from autopilot.messages import (
    ActuatorSetpoint,
    BatterySample,
    GpsSample,
    ImuSample,
    WheelCommand,
)
from autopilot.modes import ManualInput
from autopilot.sonar_ring import SonarMount
from mavlink_bridge.codec import Frame
from mavlink_bridge.fields import battery_fields, battery_status, clamp_int
from mavlink_bridge.messages import (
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
    Heartbeat,
    HomePosition,
    LocalPositionNed,
    Meminfo,
    Message,
    MissionCurrent,
    NavControllerOutput,
    ObstacleDistance,
    ParamRequestList,
    PositionTargetGlobalInt,
    PowerStatus,
    RawImu,
    RcChannels,
    RcChannelsScaled,
    RequestDataStream,
    ServoOutputRaw,
    SimState,
    Simstate,
    SysStatus,
    SystemTime,
    Timesync,
    VfrHud,
    Vibration,
)
from mavlink_bridge.service import Outgoing, addressed_to_us
from mavlink_bridge.statustext import StatusTextSender

__all__ = [
    "CAPABILITIES",
    "DEFAULT_RATES_HZ",
    "MAX_RATE_HZ",
    "SENSOR_ABSENT",
    "SENSOR_OK",
    "SONAR_STALE_S",
    "STREAM_GROUPS",
    "TIMESYNC_PERIOD_S",
    "EkfSnapshot",
    "Identity",
    "MissionProgress",
    "NavSnapshot",
    "SensorHealth",
    "SensorState",
    "SimTruth",
    "SonarReading",
    "TelemetryService",
    "TelemetrySnapshot",
    "TelemetryStats",
    "custom_version",
    "distance_sensors_for",
    "ekf_snapshot",
    "flight_sw_version",
    "obstacle_distance_for",
    "sys_status_sensor_bits",
]

# MAV_RESULT
MAV_RESULT_ACCEPTED = MavResult.ACCEPTED
MAV_RESULT_DENIED = MavResult.DENIED
MAV_RESULT_UNSUPPORTED = MavResult.UNSUPPORTED
MAV_RESULT_FAILED = MavResult.FAILED

# MAV_PROTOCOL_CAPABILITY
CAP_MISSION_FLOAT = int(MavProtocolCapability.MISSION_FLOAT)
CAP_PARAM_FLOAT = int(MavProtocolCapability.PARAM_FLOAT)
CAP_MISSION_INT = int(MavProtocolCapability.MISSION_INT)
CAP_COMMAND_INT = int(MavProtocolCapability.COMMAND_INT)
CAP_FTP = int(MavProtocolCapability.FTP)
CAP_SET_ATTITUDE_TARGET = int(MavProtocolCapability.SET_ATTITUDE_TARGET)
CAP_SET_POSITION_TARGET_LOCAL_NED = int(MavProtocolCapability.SET_POSITION_TARGET_LOCAL_NED)
CAP_SET_POSITION_TARGET_GLOBAL_INT = int(MavProtocolCapability.SET_POSITION_TARGET_GLOBAL_INT)
CAP_MAVLINK2 = int(MavProtocolCapability.MAVLINK2)
CAP_MISSION_FENCE = int(MavProtocolCapability.MISSION_FENCE)
CAP_MISSION_RALLY = int(MavProtocolCapability.MISSION_RALLY)
CAP_PARAM_ENCODE_C_CAST = int(MavProtocolCapability.PARAM_ENCODE_C_CAST)

CAPABILITIES = (
    CAP_MAVLINK2
    | CAP_MISSION_FLOAT
    | CAP_PARAM_FLOAT
    | CAP_MISSION_INT
    | CAP_COMMAND_INT
    | CAP_PARAM_ENCODE_C_CAST
    | CAP_MISSION_FENCE
    | CAP_MISSION_RALLY
    | CAP_SET_POSITION_TARGET_GLOBAL_INT
    | CAP_SET_POSITION_TARGET_LOCAL_NED
    | CAP_SET_ATTITUDE_TARGET
    | CAP_FTP
)
"""What this product implements (docs/mavlink.md, Identity): ArduPilot Rover's bits
(MISSION_FLOAT: legacy MISSION_ITEM; PARAM_FLOAT; SET_ATTITUDE_TARGET in GUIDED; FTP:
the read-only MAVLink FTP of ``ftp_service``) but COMPASS_CALIBRATION (none here), plus
PARAM_ENCODE_C_CAST (the encoding used, said as well as implied by the autopilot type)."""

# MAV_SYS_STATUS_SENSOR
SENSOR_3D_GYRO = int(MavSysStatusSensor.SENSOR_3D_GYRO)
SENSOR_3D_ACCEL = int(MavSysStatusSensor.SENSOR_3D_ACCEL)
SENSOR_3D_MAG = int(MavSysStatusSensor.SENSOR_3D_MAG)
SENSOR_GPS = int(MavSysStatusSensor.SENSOR_GPS)
SENSOR_GEOFENCE = int(MavSysStatusSensor.GEOFENCE)
SENSOR_LOGGING = int(MavSysStatusSensor.LOGGING)
SENSOR_AHRS = int(MavSysStatusSensor.AHRS)
SENSOR_BATTERY = int(MavSysStatusSensor.SENSOR_BATTERY)
SENSOR_PROXIMITY = int(MavSysStatusSensor.SENSOR_PROXIMITY)
SENSOR_PREARM_CHECK = int(MavSysStatusSensor.PREARM_CHECK)

# EKF_STATUS_FLAGS
EKF_ATTITUDE = int(EkfStatusFlags.ATTITUDE)
EKF_VELOCITY_HORIZ = int(EkfStatusFlags.VELOCITY_HORIZ)
EKF_VELOCITY_VERT = int(EkfStatusFlags.VELOCITY_VERT)
EKF_POS_HORIZ_REL = int(EkfStatusFlags.POS_HORIZ_REL)
EKF_POS_HORIZ_ABS = int(EkfStatusFlags.POS_HORIZ_ABS)
EKF_POS_VERT_ABS = int(EkfStatusFlags.POS_VERT_ABS)
EKF_UNINITIALIZED = int(EkfStatusFlags.UNINITIALIZED)
EKF_GPS_GLITCHING = int(EkfStatusFlags.GPS_GLITCHING)

MAV_BATTERY_FUNCTION_ALL = MavBatteryFunction.ALL
MAV_BATTERY_TYPE_LIPO = MavBatteryType.LIPO
MAV_LANDED_STATE_UNDEFINED = MavLandedState.UNDEFINED
MISSION_STATE_UNKNOWN = MissionState.UNKNOWN
MISSION_STATE_COMPLETE = MissionState.COMPLETE
MAV_DISTANCE_SENSOR_ULTRASOUND = MavDistanceSensor.ULTRASOUND
MAV_FRAME_BODY_FRD = MavFrame.BODY_FRD
OBSTACLE_BINS = 72
OBSTACLE_INCREMENT_DEG = 5

SONAR_STALE_S = 1.0
"""A sonar reading older than this (against the snapshot's time) is not sent."""

HEARTBEAT_INTERVAL_US = 1_000_000
"""The heartbeat service's period, as GET_MESSAGE_INTERVAL reports it."""

MAX_RATE_HZ = 50.0
"""No stream goes faster, whatever a ground station asks."""

_RAW_SENSORS = (RawImu.MSG_ID,)
_EXTENDED_STATUS = (
    SysStatus.MSG_ID,
    PowerStatus.MSG_ID,
    Meminfo.MSG_ID,
    MissionCurrent.MSG_ID,
    GpsRawInt.MSG_ID,
    NavControllerOutput.MSG_ID,
    PositionTargetGlobalInt.MSG_ID,
)
_POSITION = (GlobalPositionInt.MSG_ID, LocalPositionNed.MSG_ID)
_RAW_CONTROLLER = (RcChannelsScaled.MSG_ID,)
_RC_CHANNELS = (ServoOutputRaw.MSG_ID, RcChannels.MSG_ID)
_EXTRA1 = (Attitude.MSG_ID, Simstate.MSG_ID, Ahrs2.MSG_ID)
_EXTRA2 = (VfrHud.MSG_ID,)
_EXTRA3 = (
    Ahrs.MSG_ID,
    DistanceSensor.MSG_ID,
    SystemTime.MSG_ID,
    BatteryStatus.MSG_ID,
    EkfStatusReport.MSG_ID,
    Vibration.MSG_ID,
    ObstacleDistance.MSG_ID,
)
#: Streamable, but off until asked for (SET_MESSAGE_INTERVAL), as in ArduPilot.
_ON_REQUEST = (ExtendedSysState.MSG_ID, SimState.MSG_ID)

STREAM_RATE_HZ = 1.0
"""ArduPilot 4.7's default for every stream group of every port (its MAVn_RAW_SENS,
MAVn_EXT_STAT, MAVn_RC_CHAN, MAVn_RAW_CTRL, MAVn_POSITION, MAVn_EXTRA1..3: 1 Hz)."""

DEFAULT_RATES_HZ: dict[int, float] = {
    **{
        msg_id: STREAM_RATE_HZ
        for msg_id in _RAW_SENSORS
        + _EXTENDED_STATUS
        + _POSITION
        + _RAW_CONTROLLER
        + _RC_CHANNELS
        + _EXTRA1
        + _EXTRA2
        + _EXTRA3
    },
    # In no group, as in ArduPilot, which sends it only when home is set or moves; here
    # also at 1 Hz: MAVSDK's home subscription takes only a HOME_POSITION that arrives.
    HomePosition.MSG_ID: STREAM_RATE_HZ,
    **{msg_id: 0.0 for msg_id in _ON_REQUEST},
}
"""Every streamed message and its default rate on a new link (0: off until asked for),
in sending order: ArduPilot Rover's stream groups in its order, each at 1 Hz."""

STREAM_GROUPS: dict[int, tuple[int, ...]] = {
    0: _RAW_SENSORS
    + _EXTENDED_STATUS
    + _POSITION
    + _RAW_CONTROLLER
    + _RC_CHANNELS
    + _EXTRA1
    + _EXTRA2
    + _EXTRA3,  # MAV_DATA_STREAM_ALL
    1: _RAW_SENSORS,
    2: _EXTENDED_STATUS,
    3: _RC_CHANNELS,
    4: _RAW_CONTROLLER,
    6: _POSITION,
    10: _EXTRA1,
    11: _EXTRA2,
    12: _EXTRA3,
}
"""REQUEST_DATA_STREAM stream id to the messages it sets: ArduPilot Rover's STREAM_*
lists (``Rover/GCS_Mavlink.cpp``) for the messages this vehicle has."""

TIMESYNC_PERIOD_S = 10.0
"""How often each link gets our own TIMESYNC request (ArduPilot's 10 s), the first one
this long after the link starts."""

_SLACK_S = 1e-9
"""A grid point counts as reached this early, so float rounding of ``start + n * period``
never pushes a message that is due exactly now to the caller's next step."""

_FLT_MAX = 3.4028234663852886e38
_INT16_MAX = 0x7FFF
_UINT16_MAX = 0xFFFF
_INT32_MAX = 0x7FFF_FFFF
_UINT32_MAX = 0xFFFF_FFFF
_UINT64_MAX = 0xFFFF_FFFF_FFFF_FFFF
_INT64_MAX = 0x7FFF_FFFF_FFFF_FFFF
_TIMESYNC_ID = Timesync.MSG_ID
MAV_SEVERITY_INFO = MavSeverity.INFO


# ---------------------------------------------------------------------------------------
# What the runner hands in.


@dataclass(frozen=True, slots=True, kw_only=True)
class SensorState:
    """One subsystem as SYS_STATUS reports it: fitted, in use, working."""

    present: bool = False
    enabled: bool = False
    healthy: bool = False


SENSOR_ABSENT = SensorState()
SENSOR_OK = SensorState(present=True, enabled=True, healthy=True)


@dataclass(frozen=True, slots=True, kw_only=True)
class SensorHealth:
    """The SYS_STATUS sensor bits (see :func:`sys_status_sensor_bits`).

    ``ahrs`` is the estimator (``EstimatorHealth.healthy``); ``proximity`` the sonar
    ring; ``geofence`` the fence, healthy whenever it is not breached, even when there
    is none (as ArduPilot reports it: MAVProxy says "fence breach" when the bit is
    clear); ``logging`` the state directory (present while one is in use, unhealthy
    while a store has failed and none succeeded since); ``prearm_ok`` whether the
    arming checks pass now (QGroundControl's "Ready To Fly", MAVSDK's ``is_armable``).
    """

    gyro: SensorState = SENSOR_ABSENT
    accel: SensorState = SENSOR_ABSENT
    mag: SensorState = SENSOR_ABSENT
    gps: SensorState = SENSOR_ABSENT
    ahrs: SensorState = SENSOR_ABSENT
    battery: SensorState = SENSOR_ABSENT
    proximity: SensorState = SENSOR_ABSENT
    geofence: SensorState = SENSOR_ABSENT
    logging: SensorState = SENSOR_ABSENT
    prearm_ok: bool = False


@dataclass(frozen=True, slots=True, kw_only=True)
class SonarReading:
    """One sonar of the ring and its latest reading (``time_s`` None: none yet).

    ``echo`` False: nothing within range (``distance_m`` is then the maximum).
    """

    mount: SonarMount
    time_s: float | None = None
    distance_m: float = math.nan
    echo: bool = False


@dataclass(frozen=True, slots=True, kw_only=True)
class NavSnapshot:
    """What the navigator is doing, in autonomous modes (NAV_CONTROLLER_OUTPUT).

    Bearings clockwise from north: ``nav_bearing_rad`` the heading steered for,
    ``target_bearing_rad`` the bearing to the waypoint; ``wp_dist_m`` the distance to it;
    ``xtrack_m`` the distance from the current leg, positive to the left of it (ArduPilot's
    sign); ``speed_error_mps`` target minus actual speed (ArduPilot Rover's aspd_error);
    ``target`` where the vehicle is going (the leg's destination; POSITION_TARGET_GLOBAL_INT).
    """

    nav_bearing_rad: float
    target_bearing_rad: float
    wp_dist_m: float
    xtrack_m: float
    speed_error_mps: float
    target: GeoPoint | None = None


@dataclass(frozen=True, slots=True, kw_only=True)
class MissionProgress:
    """MISSION_CURRENT: the active item, the item count (home excluded), MISSION_STATE.

    ``mission_state``: 0 UNKNOWN, 1 NO_MISSION, 2 NOT_STARTED, 3 ACTIVE, 4 PAUSED,
    5 COMPLETE (MAVSDK takes 5 as finished). ``mission_mode`` 1 while AUTO runs the
    mission. ``mission_id`` is kept for when the dialect carries it (see the module doc).
    """

    seq: int = 0
    total: int = 0
    mission_state: int = MISSION_STATE_UNKNOWN
    mission_mode: int = 0
    mission_id: int = 0


@dataclass(frozen=True, slots=True, kw_only=True)
class EkfSnapshot:
    """EKF_STATUS_REPORT: EKF_STATUS_FLAGS bits and innovation test ratios (>= 1: rejected)."""

    flags: int = EKF_UNINITIALIZED
    velocity_ratio: float = 0.0
    pos_horiz_ratio: float = 0.0
    pos_vert_ratio: float = 0.0
    compass_ratio: float = 0.0
    terrain_ratio: float = 0.0


@dataclass(frozen=True, slots=True, kw_only=True)
class SimTruth:
    """Where a simulated vehicle really is (SIMSTATE, SIM_STATE): never on a real one.

    WGS84 position (altitude AMSL), Z-Y-X Euler angles of the body's forward-right-down
    axes (rad; yaw clockwise from north), NED velocity (m/s), and what a perfect IMU
    would read in the body frame: specific force (m/s², -g on z at rest) and rates (rad/s).
    """

    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    vn_mps: float
    ve_mps: float
    vd_mps: float
    accel_x_mps2: float
    accel_y_mps2: float
    accel_z_mps2: float
    gyro_x_radps: float
    gyro_y_radps: float
    gyro_z_radps: float


@dataclass(frozen=True, slots=True, kw_only=True)
class TelemetrySnapshot:
    """The vehicle as telemetry reports it this control cycle, in SI units.

    The estimate: ``lat_deg``/``lon_deg``/``alt_amsl_m``/``relative_alt_m`` (NaN with no
    position; ``position_valid`` says whether there is one), the local NED position
    ``n_m``/``e_m``/``d_m`` and velocity ``vn_mps``/``ve_mps``/``vd_mps``, heading
    ``yaw_rad`` clockwise from north and its rate. ``throttle_pct`` -100...100
    (negative in reverse). ``gps`` the latest fix, ``home`` the home position (altitude
    AMSL, as the mission's home item), ``battery`` the latest measurement, ``nav`` the
    navigator (None outside autonomous modes), ``sonars`` the ring with each sonar's
    latest reading (empty without a ring). ``armed`` is in none of these messages
    (the HEARTBEAT carries it); it keeps the snapshot a whole picture of the vehicle.
    ``imu`` the board's latest IMU sample, ``setpoint`` what the vehicle commands the
    motors this cycle, ``manual`` the pilot's sticks while they are fresh (None: no
    manual input), ``truth`` the simulator's truth (None on a real vehicle).
    """

    time_boot_s: float
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    relative_alt_m: float
    position_valid: bool
    n_m: float
    e_m: float
    d_m: float
    vn_mps: float
    ve_mps: float
    vd_mps: float
    yaw_rad: float
    yaw_rate_radps: float
    ground_speed_mps: float
    throttle_pct: float
    gps: GpsSample | None = None
    home: GeoPoint | None = None
    battery: BatterySample | None = None
    sensors: SensorHealth = SensorHealth()
    nav: NavSnapshot | None = None
    mission: MissionProgress = MissionProgress()
    ekf: EkfSnapshot = EkfSnapshot()
    armed: bool = False
    sonars: tuple[SonarReading, ...] = ()
    imu: ImuSample | None = None
    setpoint: ActuatorSetpoint | None = None
    manual: ManualInput | None = None
    truth: SimTruth | None = None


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


def sys_status_sensor_bits(sensors: SensorHealth) -> tuple[int, int, int]:
    """SYS_STATUS ``onboard_control_sensors_`` (present, enabled, health).

    Each subsystem sets its MAV_SYS_STATUS_SENSOR bit in the masks it qualifies for;
    PREARM_CHECK is present and enabled always, healthy when ``prearm_ok``
    (QGroundControl shows "Ready To Fly" only with it in both enabled and health).
    """
    present = enabled = health = 0
    for state, bit in (
        (sensors.gyro, SENSOR_3D_GYRO),
        (sensors.accel, SENSOR_3D_ACCEL),
        (sensors.mag, SENSOR_3D_MAG),
        (sensors.gps, SENSOR_GPS),
        (sensors.ahrs, SENSOR_AHRS),
        (sensors.battery, SENSOR_BATTERY),
        (sensors.proximity, SENSOR_PROXIMITY),
        (sensors.geofence, SENSOR_GEOFENCE),
        (sensors.logging, SENSOR_LOGGING),
    ):
        if state.present:
            present |= bit
        if state.enabled:
            enabled |= bit
        if state.healthy:
            health |= bit
    present |= SENSOR_PREARM_CHECK
    enabled |= SENSOR_PREARM_CHECK
    if sensors.prearm_ok:
        health |= SENSOR_PREARM_CHECK
    return present, enabled, health


def ekf_snapshot(health: EstimatorHealth) -> EkfSnapshot:
    """EKF_STATUS_REPORT's flags and ratios from the estimator's health.

    Flags: ATTITUDE (1) with the heading, VELOCITY_HORIZ (2) with the velocity,
    POS_HORIZ_REL (8) and POS_HORIZ_ABS (16) with the positions, UNINITIALIZED (1024)
    before the first pose, GPS_GLITCHING (32768) while GPS is rejected. A ground rover's
    vertical state is the ground's: VELOCITY_VERT (4) goes with the horizontal velocity
    and POS_VERT_ABS (32) with the absolute position (its height comes from GPS).
    Ratios: velocity, horizontal position and compass from the last innovation tests
    (NaN, no test yet, becomes 0); the filter has no vertical or terrain states (0).
    """
    flags = 0
    if health.attitude_ok:
        flags |= EKF_ATTITUDE
    if health.velocity_ok:
        flags |= EKF_VELOCITY_HORIZ | EKF_VELOCITY_VERT
    if health.pos_rel_ok:
        flags |= EKF_POS_HORIZ_REL
    if health.pos_abs_ok:
        flags |= EKF_POS_HORIZ_ABS | EKF_POS_VERT_ABS
    if not health.initialized:
        flags |= EKF_UNINITIALIZED
    if health.gps_glitch:
        flags |= EKF_GPS_GLITCHING
    return EkfSnapshot(
        flags=flags,
        velocity_ratio=_f32(health.vel_test_ratio),
        pos_horiz_ratio=_f32(health.pos_test_ratio),
        pos_vert_ratio=0.0,
        compass_ratio=_f32(health.yaw_test_ratio),
        terrain_ratio=0.0,
    )


# ---------------------------------------------------------------------------------------
# Scaling: every value fits its field, NaN becomes the field's "unknown".


def _f32(value: float) -> float:
    """A float field's value: NaN is 0, anything beyond float32 is float32's largest."""
    if math.isnan(value):
        return 0.0
    return max(-_FLT_MAX, min(_FLT_MAX, value))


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
        x=_f32(s.n_m),
        y=_f32(s.e_m),
        z=_f32(s.d_m),
        vx=_f32(s.vn_mps),
        vy=_f32(s.ve_mps),
        vz=_f32(s.vd_mps),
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
        yawspeed=_f32(s.yaw_rate_radps),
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
    speed = _f32(s.ground_speed_mps)
    return VfrHud(
        airspeed=speed,
        groundspeed=speed,
        heading=_deg_360(s.yaw_rad),
        throttle=clamp_int(abs(s.throttle_pct), 0, 100, 0),
        alt=_f32(s.alt_amsl_m),
        climb=_f32(-s.vd_mps),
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
        s.battery, battery_function=MAV_BATTERY_FUNCTION_ALL, battery_type=MAV_BATTERY_TYPE_LIPO
    )


def extended_sys_state_for(s: TelemetrySnapshot) -> ExtendedSysState:
    """EXTENDED_SYS_STATE: landed_state UNDEFINED, as ArduPilot Rover (docs/mavlink.md)."""
    return ExtendedSysState(vtol_state=0, landed_state=MAV_LANDED_STATE_UNDEFINED)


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
        aspd_error=_f32(nav.speed_error_mps),
        xtrack_error=_f32(nav.xtrack_m),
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
        alt=_f32(target.alt_m),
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
        mission_state=state if 0 <= state <= MISSION_STATE_COMPLETE else MISSION_STATE_UNKNOWN,
        mission_mode=clamp_int(mission.mission_mode, 0, 255, 0),
    )


def ekf_status_report_for(s: TelemetrySnapshot) -> EkfStatusReport:
    """EKF_STATUS_REPORT: flags and test ratios (MAVProxy: red from 1, orange from 0.5)."""
    ekf = s.ekf
    return EkfStatusReport(
        flags=ekf.flags & _UINT16_MAX,
        velocity_variance=_f32(ekf.velocity_ratio),
        pos_horiz_variance=_f32(ekf.pos_horiz_ratio),
        pos_vert_variance=_f32(ekf.pos_vert_ratio),
        compass_variance=_f32(ekf.compass_ratio),
        terrain_alt_variance=_f32(ekf.terrain_ratio),
    )


def system_time_for(s: TelemetrySnapshot) -> SystemTime:
    """SYSTEM_TIME: boot time only; the core has no wall clock (time_unix_usec 0, unless
    the service is given one: :attr:`TelemetryService.unix_time_us`)."""
    return SystemTime(time_unix_usec=0, time_boot_ms=_time_boot_ms(s.time_boot_s))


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
    """One DISTANCE_SENSOR per sonar with a fresh reading (see the module doc)."""
    out = []
    for r in _fresh(s):
        m = r.mount
        cone = _f32(m.cone_rad)
        out.append(
            DistanceSensor(
                time_boot_ms=_time_boot_ms(r.time_s if r.time_s is not None else s.time_boot_s),
                min_distance=_cm(m.min_m),
                max_distance=_cm(m.max_m),
                current_distance=_reading_cm(r),
                type=MAV_DISTANCE_SENSOR_ULTRASOUND,
                id=m.sensor_id,
                orientation=m.orientation,
                covariance=255,
                horizontal_fov=cone,
                vertical_fov=cone,
            )
        )
    return tuple(out)


def obstacle_distance_for(s: TelemetrySnapshot) -> ObstacleDistance | None:
    """OBSTACLE_DISTANCE: the ring in 72 bins of 5° (see the module doc); None without one."""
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
        sensor_type=MAV_DISTANCE_SENSOR_ULTRASOUND,
        distances=tuple(distances),
        increment=OBSTACLE_INCREMENT_DEG,
        min_distance=min(_cm(r.mount.min_m) for r in s.sonars),
        max_distance=max(_cm(r.mount.max_m) for r in s.sonars),
        increment_f=float(OBSTACLE_INCREMENT_DEG),
        angle_offset=0.0,
        frame=MAV_FRAME_BODY_FRD,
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
        altitude=_f32(s.alt_amsl_m),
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
        roll=_f32(t.roll_rad),
        pitch=_f32(t.pitch_rad),
        yaw=_wrap_pi(t.yaw_rad),
        xacc=_f32(t.accel_x_mps2),
        yacc=_f32(t.accel_y_mps2),
        zacc=_f32(t.accel_z_mps2),
        xgyro=_f32(t.gyro_x_radps),
        ygyro=_f32(t.gyro_y_radps),
        zgyro=_f32(t.gyro_z_radps),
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
        xacc=_f32(t.accel_x_mps2),
        yacc=_f32(t.accel_y_mps2),
        zacc=_f32(t.accel_z_mps2),
        xgyro=_f32(t.gyro_x_radps),
        ygyro=_f32(t.gyro_y_radps),
        zgyro=_f32(t.gyro_z_radps),
        lat=max(-90.0, min(90.0, lat)),
        lon=max(-180.0, min(180.0, lon)),
        alt=_f32(t.alt_amsl_m),
        std_dev_horz=0.0,
        std_dev_vert=0.0,
        vn=_f32(t.vn_mps),
        ve=_f32(t.ve_mps),
        vd=_f32(t.vd_mps),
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


_Built = Message | None | tuple[Message, ...]

_BUILDERS: dict[int, Callable[[TelemetrySnapshot], _Built]] = {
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
"""Each message's builder: one message, None for nothing to say, or several copies
(DISTANCE_SENSOR, one per sonar; an empty tuple is nothing to say)."""


def _as_tuple(built: _Built) -> tuple[Message, ...]:
    if built is None:
        return ()
    if isinstance(built, tuple):
        return built
    return (built,)


# ---------------------------------------------------------------------------------------
# The service.


@dataclass(frozen=True, slots=True, kw_only=True)
class TelemetryStats:
    """Counters since the service was made (a snapshot).

    ``sent``: streamed messages returned (one per link). ``requested``: request_message
    calls accepted. ``broadcasts``: send_now and home-change copies returned.
    ``data_stream_requests``: REQUEST_DATA_STREAMs applied. ``refused``: intervals,
    requests and send_now calls refused (unknown message, nonsense interval, nothing to
    send), and REQUEST_DATA_STREAMs with an unknown stream id or start_stop.
    ``not_for_us``: REQUEST_DATA_STREAMs addressed to another system or component.
    """

    sent: int
    requested: int
    broadcasts: int
    data_stream_requests: int
    refused: int
    not_for_us: int


@dataclass(slots=True)
class _Stream:
    """One message on one link: the grid ``start_s + n * period_s`` (period None: off)."""

    period_s: float | None
    start_s: float
    n: int
    due_s: float


def _new_stream(period_s: float | None, now: float) -> _Stream:
    return _Stream(
        period_s=period_s, start_s=now, n=0, due_s=now if period_s is not None else math.inf
    )


class TelemetryService:
    """Streams :class:`TelemetrySnapshot`s to ground-station links (see the module doc).

    ``now`` is the time of construction: requests made before any other call with a
    time (:meth:`set_message_interval` on a new link) start from it.
    """

    #: The messages :meth:`receive` acts on (a runner may pass only these).
    HANDLES: ClassVar[tuple[type[Message], ...]] = (RequestDataStream, Timesync, ParamRequestList)

    def __init__(
        self, identity: Identity, now: float, *, system_id: int = 1, component_id: int = 1
    ) -> None:
        if not 1 <= system_id <= 255 or not 0 <= component_id <= 255:
            raise ValueError(f"bad ids {system_id}/{component_id}")
        self._system_id = system_id
        self._component_id = component_id
        self._autopilot_version = autopilot_version_for(identity)
        self._banner = identity.banner
        self._texts = StatusTextSender()
        self._now_s = now
        self._snapshot: TelemetrySnapshot | None = None
        #: The vehicle's time (s) as a wall-clock stamp (us since 1970), when the shell
        #: running it knows one: SYSTEM_TIME's time_unix_usec, as ArduPilot's SITL
        #: fills it from its simulated clock (None: 0, the core has no wall clock).
        self.unix_time_us: Callable[[float], int] | None = None
        #: How to build this cycle's snapshot, until something needs it (None: built).
        self._pending: Callable[[], TelemetrySnapshot] | None = None
        self._built: dict[int, tuple[Message, ...]] = {}
        self._home: GeoPoint | None = None
        self._links: dict[str, dict[int, _Stream]] = {}
        #: The rate REQUEST_DATA_STREAM last gave a message's group on a link: what
        #: SET_MESSAGE_INTERVAL's "default" (0) goes back to there, as in ArduPilot.
        self._group_hz: dict[tuple[str, int], float] = {}
        self._requests: list[Outgoing] = []
        self._broadcast: dict[int, None] = {}  # an ordered set of message ids
        self._next_due_s = math.inf
        self._sent = 0
        self._requested = 0
        self._broadcasts = 0
        self._data_stream_requests = 0
        self._refused = 0
        self._not_for_us = 0

    @property
    def stats(self) -> TelemetryStats:
        return TelemetryStats(
            sent=self._sent,
            requested=self._requested,
            broadcasts=self._broadcasts,
            data_stream_requests=self._data_stream_requests,
            refused=self._refused,
            not_for_us=self._not_for_us,
        )

    @property
    def links(self) -> tuple[str, ...]:
        return tuple(self._links)

    # -- Links ------------------------------------------------------------------------

    def add_link(self, link: str, now: float) -> None:
        """Stream to ``link`` at the default rates, from ``now``; a known link is kept."""
        self._now_s = now
        if link in self._links:
            return
        streams = {
            msg_id: _new_stream(1.0 / rate_hz if rate_hz > 0 else None, now)
            for msg_id, rate_hz in DEFAULT_RATES_HZ.items()
        }
        streams[_TIMESYNC_ID] = _Stream(
            period_s=TIMESYNC_PERIOD_S, start_s=now, n=1, due_s=now + TIMESYNC_PERIOD_S
        )
        self._links[link] = streams
        self._next_due_s = min(self._next_due_s, now)

    def remove_link(self, link: str) -> None:
        """Stop everything for ``link``, requested copies included."""
        if self._links.pop(link, None) is None:
            return
        self._group_hz = {key: hz for key, hz in self._group_hz.items() if key[0] != link}
        self._requests = [o for o in self._requests if o.to != link]
        self._refresh_deadline()

    # -- State in ---------------------------------------------------------------------

    def update(self, snapshot: TelemetrySnapshot, now: float) -> None:
        """The vehicle's state this cycle; a new or moved home is broadcast at once."""
        self._pending = None
        self._snapshot = snapshot
        self._new_cycle(snapshot.home, now)

    def update_lazily(
        self, build: Callable[[], TelemetrySnapshot], home: GeoPoint | None, now: float
    ) -> None:
        """As :meth:`update`, the snapshot made by ``build`` only if a message needs it.

        ``home`` is the snapshot's ``home`` (so a moved home is broadcast at once
        without building the rest). ``build`` is called at most once, before the next
        update; call :meth:`capture` before the state it reads changes.
        """
        self._pending = build
        self._new_cycle(home, now)

    def capture(self) -> None:
        """Build the pending snapshot now: what it says must be this cycle's state."""
        build = self._pending
        if build is not None:
            self._pending = None
            self._snapshot = build()

    def _new_cycle(self, home: GeoPoint | None, now: float) -> None:
        self._now_s = now
        if self._built:
            self._built.clear()
        if home is not self._home:  # the same record every cycle until home moves
            if home is not None and home != self._home:
                self._broadcast[HomePosition.MSG_ID] = None
            self._home = home

    # -- Rates and requests (the command service's 511, 512, 410, 520) -----------------

    def set_message_interval(
        self, message_id: int, interval_us: float, link: str, *, now: float | None = None
    ) -> int:
        """SET_MESSAGE_INTERVAL for ``link`` only; returns the MAV_RESULT to ACK.

        -1 stops the message, 0 restores its default, > 0 is the interval in
        microseconds (no faster than MAX_RATE_HZ). 3 UNSUPPORTED for a message we do not
        stream (AUTOPILOT_VERSION included: only on request), 2 DENIED for NaN, infinity
        or a negative interval other than -1. An unknown link is added first.
        """
        default_hz = DEFAULT_RATES_HZ.get(message_id)
        if default_hz is None:
            self._refused += 1
            return MAV_RESULT_UNSUPPORTED
        if interval_us == -1:
            period_s: float | None = None
        elif interval_us == 0:
            rate_hz = self._group_hz.get((link, message_id), default_hz)
            period_s = 1.0 / rate_hz if rate_hz > 0 else None
        elif interval_us > 0 and math.isfinite(interval_us):
            period_s = max(interval_us * 1e-6, 1.0 / MAX_RATE_HZ)
        else:
            self._refused += 1
            return MAV_RESULT_DENIED
        self._set_period(link, message_id, period_s, self._now_s if now is None else now)
        return MAV_RESULT_ACCEPTED

    def interval_us(self, message_id: int, link: str) -> int:
        """MESSAGE_INTERVAL's value for ``link``: -1 off, 0 not streamed, else µs."""
        stream = self._links.get(link, {}).get(message_id)
        if stream is None:
            return 0
        if stream.period_s is None:
            return -1
        return round(stream.period_s * 1e6)

    def message_interval(self, message_id: int, link: str) -> int | None:
        """GET_MESSAGE_INTERVAL's answer for ``link``, as ArduPilot gives it.

        The interval in microseconds of a message streamed there (a link not yet heard
        has the defaults; HEARTBEAT is 1 s), -1 for a message we send but not streamed
        there now (off, or sent only on request or on change), None for one we never
        send (the command is then FAILED, with interval 0).
        """
        if message_id == Heartbeat.MSG_ID:
            return HEARTBEAT_INTERVAL_US
        if message_id == _TIMESYNC_ID:
            return None  # a protocol of its own, not a stream (ArduPilot: FAILED)
        streams = self._links.get(link)
        stream = streams.get(message_id) if streams is not None else None
        if stream is not None:
            return -1 if stream.period_s is None else round(stream.period_s * 1e6)
        default_hz = DEFAULT_RATES_HZ.get(message_id) if streams is None else None
        if default_hz:
            return round(1e6 / default_hz)
        if message_id == AutopilotVersion.MSG_ID or message_id in _BUILDERS:
            return -1
        return None

    def request_message(self, message_id: int, link: str) -> int:
        """REQUEST_MESSAGE: queue one copy for ``link``; returns the MAV_RESULT to ACK.

        0 and the message goes out with the next ``messages_to_send``; 4 FAILED for a
        message we do not send (as ArduPilot, for an id it has no sender of) and when
        it cannot be built now (HOME_POSITION before a home, GLOBAL_POSITION_INT without
        a position, anything before the first snapshot but AUTOPILOT_VERSION). An
        unknown link is added first.
        """
        if message_id == AutopilotVersion.MSG_ID:
            messages: tuple[Message, ...] = (self._autopilot_version,)
        elif message_id in _BUILDERS:
            messages = self._build(message_id)
        else:
            self._refused += 1
            return MAV_RESULT_FAILED
        if not messages:
            self._refused += 1
            return MAV_RESULT_FAILED
        self.add_link(link, self._now_s)
        self._requests.extend(Outgoing(message=m, to=link) for m in messages)
        self._requested += 1
        return MAV_RESULT_ACCEPTED

    def send_now(self, message_id: int) -> None:
        """Broadcast ``message_id`` with the next ``messages_to_send``, built then.

        Hand in the snapshot that holds the change first (:meth:`update`). Unknown
        messages are counted as refused; one that cannot be built then is not sent.
        """
        if message_id != AutopilotVersion.MSG_ID and message_id not in _BUILDERS:
            self._refused += 1
            return
        self._broadcast[message_id] = None

    # -- Service ----------------------------------------------------------------------

    def receive(self, frame: Frame, link: str, now: float) -> None:
        self._now_s = now
        self.add_link(link, now)
        message = frame.message
        if isinstance(message, RequestDataStream):
            self.handle_request_data_stream(message, link, now)
        elif isinstance(message, Timesync):
            self.handle_timesync(message, link, now)
        elif isinstance(message, ParamRequestList):
            self.handle_param_request_list(message, link)

    def messages_to_send(self, now: float) -> list[Outgoing]:
        self._now_s = now
        horizon_s = now + _SLACK_S
        if horizon_s < self._next_due_s and not self._requests and not self._broadcast:
            return []
        out, self._requests = self._requests, []
        queued = {(o.to, type(o.message).MSG_ID) for o in out}
        for msg_id in self._broadcast:
            messages = self._build_any(msg_id)
            for message in messages:
                out.append(Outgoing(message=message, to=None))
            if messages:
                queued.add((None, msg_id))
                self._broadcasts += 1
        self._broadcast.clear()
        next_due_s = math.inf
        for link, streams in self._links.items():
            for msg_id, stream in streams.items():
                due_s = stream.due_s
                if due_s <= horizon_s:
                    _advance(stream, now)
                    due_s = stream.due_s
                    if msg_id == _TIMESYNC_ID:
                        request = Timesync(tc1=0, ts1=self._timesync_ts1(now))
                        out.append(Outgoing(message=request, to=link))
                    elif not queued or (
                        (None, msg_id) not in queued and (link, msg_id) not in queued
                    ):
                        for message in self._build(msg_id):
                            out.append(Outgoing(message=message, to=link))
                            self._sent += 1
                if due_s < next_due_s:
                    next_due_s = due_s
        self._next_due_s = next_due_s
        return out

    def next_deadline(self) -> float | None:
        """When a message is next due (the last time seen if copies are queued)."""
        if self._requests or self._broadcast:
            return self._now_s
        return None if math.isinf(self._next_due_s) else self._next_due_s

    def on_timer(self, now: float) -> None:
        # messages_to_send checks the grid itself, so a late or missed timer loses
        # nothing; there is nothing else to time out.
        return None

    def handle_timesync(self, message: Timesync, link: str, now: float) -> None:
        """A request (tc1 0) is answered on its link with tc1 our time in ns and ts1
        echoed, as ArduPilot does; a reply to our own requests needs nothing (ArduPilot
        only logs the round trip)."""
        if message.tc1 != 0:
            return
        tc1 = max(1, round(now * 1e6)) * 1000  # microseconds, as ArduPilot's clock
        reply = Timesync(tc1=min(tc1, _INT64_MAX), ts1=message.ts1)
        self._requests.append(Outgoing(message=reply, to=link))

    def _timesync_ts1(self, now: float) -> int:
        """Our request's ts1: our time in ns plus our system id, as ArduPilot marks its own."""
        return min(max(0, round(now * 1e6)) * 1000 + self._system_id, _INT64_MAX)

    def handle_param_request_list(self, message: ParamRequestList, link: str) -> None:
        """ArduPilot answers a parameter download with its banner first (``send_banner``)."""
        if not self._banner or not addressed_to_us(
            message.target_system, message.target_component, self._system_id, self._component_id
        ):
            return
        for text in self._texts.messages(MAV_SEVERITY_INFO, self._banner):
            self._requests.append(Outgoing(message=text, to=link))

    def handle_request_data_stream(self, message: RequestDataStream, link: str, now: float) -> None:
        if not addressed_to_us(
            message.target_system, message.target_component, self._system_id, self._component_id
        ):
            self._not_for_us += 1
            return
        members = STREAM_GROUPS.get(message.req_stream_id)
        if members is None or message.start_stop not in (0, 1):
            self._refused += 1
            return
        rate_hz = min(float(message.req_message_rate), MAX_RATE_HZ) if message.start_stop else 0.0
        period_s = 1.0 / rate_hz if rate_hz > 0 else None
        for msg_id in members:
            self._group_hz[(link, msg_id)] = rate_hz
            self._set_period(link, msg_id, period_s, now)
        self._data_stream_requests += 1

    # -- Internals --------------------------------------------------------------------

    def _set_period(self, link: str, msg_id: int, period_s: float | None, now: float) -> None:
        self.add_link(link, now)
        streams = self._links[link]
        if streams[msg_id].period_s == period_s:
            return  # the rate in force: keep the grid (ground stations repeat requests)
        streams[msg_id] = _new_stream(period_s, now)
        self._refresh_deadline()

    def _refresh_deadline(self) -> None:
        self._next_due_s = min(
            (s.due_s for streams in self._links.values() for s in streams.values()),
            default=math.inf,
        )

    def _build(self, msg_id: int) -> tuple[Message, ...]:
        """The message(s) from the current snapshot, built once per snapshot."""
        messages = self._built.get(msg_id)
        if messages is not None:
            return messages
        if self._pending is not None:
            self.capture()
        snapshot = self._snapshot
        messages = () if snapshot is None else _as_tuple(_BUILDERS[msg_id](snapshot))
        clock = self.unix_time_us
        if msg_id == SystemTime.MSG_ID and clock is not None and snapshot is not None:
            boot_ms = _time_boot_ms(snapshot.time_boot_s)
            messages = (
                SystemTime(time_unix_usec=clock(snapshot.time_boot_s), time_boot_ms=boot_ms),
            )
        self._built[msg_id] = messages
        return messages

    def _build_any(self, msg_id: int) -> tuple[Message, ...]:
        if msg_id == AutopilotVersion.MSG_ID:
            return (self._autopilot_version,)
        return self._build(msg_id)


def _advance(stream: _Stream, now: float) -> None:
    """Move a due stream to its first grid point after ``now`` (one copy, never a burst)."""
    period_s = stream.period_s
    if period_s is None:
        stream.due_s = math.inf
        return
    n = math.floor((now + _SLACK_S - stream.start_s) / period_s) + 1
    stream.n = max(stream.n + 1, n)
    stream.due_s = stream.start_s + stream.n * period_s
