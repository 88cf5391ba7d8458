"""The board protocol (``firmware/PROTOCOL.md``) as conversions between records and messages.

Both ends of the board link use it, so that the page's units, scaling and mapping are
written once: the board's side turns samples into messages (``*_message``) and commands
into setpoints (:func:`setpoint_of`); the companion's side turns messages into samples
(``*_sample``, None for what cannot be one) and setpoints into
SET_ACTUATOR_CONTROL_TARGET (:func:`command_message`).

See docs/architecture.md, the board protocol.
"""

from __future__ import annotations

import math
from enum import IntEnum

from autopilot.mavlink_enums import (
    MavAutopilot,
    MavComponent,
    MavDistanceSensor,
    MavType,
)
from autopilot.messages import (
    ActuatorSetpoint,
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
from autopilot.vehicle_model import FrameKind, VehicleModel
from mavlink_bridge.wire.fields import battery_status, clamp_int
from mavlink_bridge.wire.messages import (
    BatteryStatus,
    DistanceSensor,
    GpsRawInt,
    ScaledImu,
    ServoOutputRaw,
    SetActuatorControlTarget,
    WheelDistance,
)

#: The board's identity on its link, and the companion's.
BOARD_SYSTEM_ID = 1
BOARD_COMPONENT_ID = MavComponent.PERIPHERAL
COMPANION_COMPONENT_ID = MavComponent.AUTOPILOT1

#: HEARTBEAT of the board: type and autopilot.
MAV_TYPE_ONBOARD_CONTROLLER = MavType.ONBOARD_CONTROLLER
MAV_AUTOPILOT_INVALID = MavAutopilot.INVALID

#: What the board sends, and how often (Hz); sonar readings go out as they are taken.
HEARTBEAT_RATE_HZ = 1.0
IMU_RATE_HZ = 50.0
ATTITUDE_RATE_HZ = 10.0
WHEEL_RATE_HZ = 20.0
STATUS_RATE_HZ = 1.0
SERVO_RATE_HZ = 10.0
#: The board stops the motors this long after the last good command.
WATCHDOG_S = 0.5

MAV_DISTANCE_SENSOR_ULTRASOUND = MavDistanceSensor.ULTRASOUND
UNKNOWN_COVARIANCE = 255
UINT16_UNKNOWN = 0xFFFF
SATELLITES_UNKNOWN = 255
#: GPS_RAW_INT's ``h_acc`` (mm): 0 when the receiver reports no accuracy, as ArduPilot
#: sends it; the largest value is treated the same.
H_ACC_UNKNOWN = 0
UINT32_MAX = 0xFFFF_FFFF
#: HDOP taken when the board does not know it (eph UINT16_MAX).
HDOP_UNKNOWN = 99.99

#: One mG in m/s².
MG_MPS2 = 9.80665e-3
_INT16 = 32767
_INT32 = 2**31 - 1

#: PWM of SERVO_OUTPUT_RAW: neutral and the span of a full command.
PWM_NEUTRAL_US = 1500
PWM_SPAN_US = 500


class BoardFrame(IntEnum):
    """The board's frame: HEARTBEAT.custom_mode of the board."""

    DIFFERENTIAL = 0
    ACKERMANN = 1


class ControlGroup(IntEnum):
    """SET_ACTUATOR_CONTROL_TARGET.group_mlx: which mapping ``controls`` follow."""

    THROTTLE_STEERING = 0  # controls[0] throttle, controls[1] steering (+ right)
    WHEELS = 1  # controls[0] left wheel, controls[1] right wheel


def frame_of(model: VehicleModel) -> BoardFrame:
    """The board frame that drives ``model``."""
    return BoardFrame.ACKERMANN if model.kind is FrameKind.ACKERMANN else BoardFrame.DIFFERENTIAL


#: The group each frame obeys.
GROUP_OF_FRAME = {
    BoardFrame.DIFFERENTIAL: ControlGroup.WHEELS,
    BoardFrame.ACKERMANN: ControlGroup.THROTTLE_STEERING,
}


def _i16(value: float) -> int:
    return clamp_int(value, -_INT16, _INT16, 0)


# -- board -> companion ---------------------------------------------------------


def imu_message(sample: ImuSample, time_boot_ms: int) -> ScaledImu:
    """SCALED_IMU: accel in mG, gyro in mrad/s, mag in mgauss (body FRD)."""
    return ScaledImu(
        time_boot_ms=time_boot_ms & 0xFFFFFFFF,
        xacc=_i16(sample.accel_x_mps2 / MG_MPS2),
        yacc=_i16(sample.accel_y_mps2 / MG_MPS2),
        zacc=_i16(sample.accel_z_mps2 / MG_MPS2),
        xgyro=_i16(sample.gyro_x_radps * 1000.0),
        ygyro=_i16(sample.gyro_y_radps * 1000.0),
        zgyro=_i16(sample.gyro_z_radps * 1000.0),
        xmag=_i16(sample.mag_x_ga * 1000.0),
        ymag=_i16(sample.mag_y_ga * 1000.0),
        zmag=_i16(sample.mag_z_ga * 1000.0),
    )


def imu_sample(msg: ScaledImu, time_s: float) -> ImuSample:
    return ImuSample(
        time_s=time_s,
        gyro_x_radps=msg.xgyro * 1e-3,
        gyro_y_radps=msg.ygyro * 1e-3,
        gyro_z_radps=msg.zgyro * 1e-3,
        accel_x_mps2=msg.xacc * MG_MPS2,
        accel_y_mps2=msg.yacc * MG_MPS2,
        accel_z_mps2=msg.zacc * MG_MPS2,
        mag_x_ga=msg.xmag * 1e-3,
        mag_y_ga=msg.ymag * 1e-3,
        mag_z_ga=msg.zmag * 1e-3,
    )


def gps_message(sample: GpsSample, time_usec: int) -> GpsRawInt:
    """GPS_RAW_INT: degE7, mm MSL, HDOP x 100, ground speed cm/s and course cdeg
    (both unknown for a receiver that reports no velocity), and the receiver's
    horizontal accuracy in mm (``h_acc``, 0 when it reports none)."""
    speed = math.hypot(sample.vel_n_mps, sample.vel_e_mps)
    cog = (
        UINT16_UNKNOWN
        if not sample.velocity_valid
        else (
            clamp_int(
                math.degrees(math.atan2(sample.vel_e_mps, sample.vel_n_mps)) % 360.0 * 100,
                0,
                35999,
                UINT16_UNKNOWN,
            )
            if speed > 0.0
            else 0
        )
    )
    return GpsRawInt(
        time_usec=max(0, time_usec),
        fix_type=int(sample.fix_type),
        lat=clamp_int(sample.lat_deg * 1e7, -900_000_000, 900_000_000, 0),
        lon=clamp_int(sample.lon_deg * 1e7, -1_800_000_000, 1_800_000_000, 0),
        alt=clamp_int(sample.alt_m * 1000.0, -_INT32 - 1, _INT32, 0),
        eph=clamp_int(sample.hdop * 100.0, 0, UINT16_UNKNOWN - 1, UINT16_UNKNOWN),
        epv=UINT16_UNKNOWN,
        vel=(
            clamp_int(speed * 100.0, 0, UINT16_UNKNOWN - 1, UINT16_UNKNOWN)
            if sample.velocity_valid
            else UINT16_UNKNOWN
        ),
        cog=cog,
        satellites_visible=clamp_int(sample.satellites, 0, 254, SATELLITES_UNKNOWN),
        h_acc=(
            clamp_int(sample.h_acc_m * 1000.0, 1, UINT32_MAX - 1, H_ACC_UNKNOWN)
            if sample.h_acc_m > 0.0
            else H_ACC_UNKNOWN
        ),
    )


def gps_sample(msg: GpsRawInt, time_s: float) -> GpsSample:
    """The fix; an unknown speed or course gives no velocity, an unknown HDOP 99.99,
    an unknown horizontal accuracy (``h_acc`` 0 or the largest value) ``h_acc_m`` 0."""
    fix = msg.fix_type if msg.fix_type <= GpsFixType.FIX_3D else GpsFixType.FIX_3D
    vel_n = vel_e = 0.0
    velocity_valid = msg.vel != UINT16_UNKNOWN and msg.cog != UINT16_UNKNOWN
    if velocity_valid:
        speed, course = msg.vel * 0.01, math.radians(msg.cog * 0.01)
        vel_n, vel_e = speed * math.cos(course), speed * math.sin(course)
    return GpsSample(
        time_s=time_s,
        fix_type=GpsFixType(fix),
        lat_deg=msg.lat * 1e-7,
        lon_deg=msg.lon * 1e-7,
        alt_m=msg.alt * 1e-3,
        vel_n_mps=vel_n,
        vel_e_mps=vel_e,
        hdop=HDOP_UNKNOWN if msg.eph == UINT16_UNKNOWN else msg.eph * 0.01,
        satellites=0 if msg.satellites_visible == SATELLITES_UNKNOWN else msg.satellites_visible,
        velocity_valid=velocity_valid,
        h_acc_m=msg.h_acc * 1e-3 if H_ACC_UNKNOWN < msg.h_acc < UINT32_MAX else 0.0,
    )


def wheel_message(sample: WheelSample, time_usec: int) -> WheelDistance:
    """WHEEL_DISTANCE: two wheels, left then right, metres since start-up."""
    return WheelDistance(
        time_usec=max(0, time_usec),
        count=2,
        distance=(sample.left_m, sample.right_m) + (0.0,) * 14,
    )


def wheel_sample(msg: WheelDistance, time_s: float) -> WheelSample | None:
    """Left and right, or None when the message carries fewer than two wheels."""
    if msg.count < 2:
        return None
    return WheelSample(time_s=time_s, left_m=msg.distance[0], right_m=msg.distance[1])


def range_message(sample: RangeSample, mount: SonarMount, time_boot_ms: int) -> DistanceSensor:
    """DISTANCE_SENSOR of one sonar; no echo is max + 1 cm."""
    max_cm = clamp_int(mount.max_m * 100.0, 0, UINT16_UNKNOWN - 1, 0)
    current = clamp_int(sample.distance_m * 100.0, 0, max_cm, 0) if sample.echo else max_cm + 1
    return DistanceSensor(
        time_boot_ms=time_boot_ms & 0xFFFFFFFF,
        min_distance=clamp_int(mount.min_m * 100.0, 0, max_cm, 0),
        max_distance=max_cm,
        current_distance=current,
        type=MAV_DISTANCE_SENSOR_ULTRASOUND,
        id=sample.sensor_id & 0xFF,
        orientation=mount.orientation,
        covariance=UNKNOWN_COVARIANCE,
    )


def range_sample(msg: DistanceSensor, time_s: float) -> RangeSample:
    """A reading beyond ``max_distance`` is no echo (at the sensor's maximum)."""
    if msg.current_distance > msg.max_distance:
        return RangeSample(
            time_s=time_s, sensor_id=msg.id, distance_m=msg.max_distance * 0.01, echo=False
        )
    return RangeSample(
        time_s=time_s, sensor_id=msg.id, distance_m=msg.current_distance * 0.01, echo=True
    )


def battery_message(sample: BatterySample) -> BatteryStatus:
    """BATTERY_STATUS of the main pack: voltage, current, charge drawn, charge left."""
    return battery_status(sample)


def battery_sample(msg: BatteryStatus, time_s: float) -> BatterySample | None:
    """The pack as measured; None when the message has no voltage. Unmeasured current and
    charge drawn read 0."""
    mv = msg.voltages[0] if msg.voltages else UINT16_UNKNOWN
    if mv == UINT16_UNKNOWN:
        return None
    return BatterySample(
        time_s=time_s,
        voltage_v=mv * 1e-3,
        current_a=max(0.0, msg.current_battery * 0.01),
        consumed_mah=max(0.0, float(msg.current_consumed)),
        remaining_pct=None if msg.battery_remaining < 0 else float(msg.battery_remaining),
    )


def pwm_us(value: float) -> int:
    """The PWM width (µs) of a normalised output in [-1, 1]."""
    return PWM_NEUTRAL_US + round(PWM_SPAN_US * max(-1.0, min(1.0, value)))


def servo_message(setpoint: ActuatorSetpoint | None, time_usec: int) -> ServoOutputRaw:
    """SERVO_OUTPUT_RAW of what the board applies (None: stopped, every output neutral).

    Numbered as ArduPilot Rover numbers its outputs: skid steering 1 left and 3 right,
    Ackermann 1 steering and 3 throttle.
    """
    one = three = 0.0
    if isinstance(setpoint, WheelCommand):
        one, three = setpoint.left_norm, setpoint.right_norm
    elif isinstance(setpoint, ThrottleSteeringCommand):
        one, three = setpoint.steering_norm, setpoint.throttle_norm
    return ServoOutputRaw(
        time_usec=time_usec & 0xFFFFFFFF,
        port=0,
        servo1_raw=pwm_us(one),
        servo2_raw=0,
        servo3_raw=pwm_us(three),
        servo4_raw=0,
        servo5_raw=0,
        servo6_raw=0,
        servo7_raw=0,
        servo8_raw=0,
    )


# -- companion -> board ---------------------------------------------------------


def command_message(setpoint: ActuatorSetpoint, time_usec: int) -> SetActuatorControlTarget:
    """SET_ACTUATOR_CONTROL_TARGET to the board for ``setpoint``, in its frame's group."""
    if isinstance(setpoint, WheelCommand):
        group, a, b = ControlGroup.WHEELS, setpoint.left_norm, setpoint.right_norm
    else:
        group, a, b = (
            ControlGroup.THROTTLE_STEERING,
            setpoint.throttle_norm,
            setpoint.steering_norm,
        )
    return SetActuatorControlTarget(
        time_usec=max(0, time_usec),
        group_mlx=int(group),
        target_system=BOARD_SYSTEM_ID,
        target_component=BOARD_COMPONENT_ID,
        controls=(a, b) + (0.0,) * 6,
    )


def setpoint_of(
    msg: SetActuatorControlTarget, frame: BoardFrame, time_s: float
) -> ActuatorSetpoint | None:
    """The command for a board of ``frame``, clamped into [-1, 1]; None when refused.

    Refused: another frame's group, or a NaN or infinite control in use.
    """
    if msg.group_mlx != GROUP_OF_FRAME[frame]:
        return None
    a, b = msg.controls[0], msg.controls[1]
    if not (math.isfinite(a) and math.isfinite(b)):
        return None
    a, b = max(-1.0, min(1.0, a)), max(-1.0, min(1.0, b))
    if frame is BoardFrame.DIFFERENTIAL:
        return WheelCommand(time_s=time_s, left_norm=a, right_norm=b)
    return ThrottleSteeringCommand(time_s=time_s, throttle_norm=a, steering_norm=b)


def addressed_to_board(target_system: int, target_component: int) -> bool:
    """Whether a command's target is the board (0 is a broadcast)."""
    return target_system in (0, BOARD_SYSTEM_ID) and target_component in (0, BOARD_COMPONENT_ID)
