"""The simulated board on the wire: ``firmware/PROTOCOL.md`` spoken in MAVLink 2 bytes.

:class:`ProtocolBoard` is the board as the companion sees a real one: bytes in
(:meth:`~ProtocolBoard.write`), the world moved on (:meth:`~ProtocolBoard.advance`),
bytes out (:meth:`~ProtocolBoard.read`), with a :class:`~sitl.board.SimulatedBoard`
behind them and every conversion :mod:`mavlink_bridge.board.board_protocol`'s. What it takes,
sends and counts, its watchdog and its byte rate are in docs/architecture.md (the simulated
board on the wire).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace

from autopilot.mavlink_enums import MavSeverity, MavState, MavSysStatusSensor
from autopilot.messages import (
    ActuatorSetpoint,
    BatterySample,
    GpsFixType,
    GpsSample,
    ImuSample,
    RangeSample,
    WheelSample,
)
from autopilot.seed_kalman import AngleBiasKalman
from mavlink_bridge.board.board_protocol import (
    ATTITUDE_RATE_HZ,
    BOARD_COMPONENT_ID,
    BOARD_SYSTEM_ID,
    GROUP_OF_FRAME,
    HEARTBEAT_RATE_HZ,
    MAV_AUTOPILOT_INVALID,
    MAV_TYPE_ONBOARD_CONTROLLER,
    SERVO_RATE_HZ,
    STATUS_RATE_HZ,
    UINT16_UNKNOWN,
    WHEEL_RATE_HZ,
    BoardFrame,
    addressed_to_board,
    battery_message,
    frame_of,
    gps_message,
    imu_message,
    imu_sample,
    range_message,
    servo_message,
    setpoint_of,
    wheel_message,
)
from mavlink_bridge.services.statustext import StatusTextSender
from mavlink_bridge.wire.codec import Codec
from mavlink_bridge.wire.fields import battery_fields
from mavlink_bridge.wire.messages import (
    Attitude,
    Heartbeat,
    Message,
    SetActuatorControlTarget,
    SysStatus,
)
from sitl.board import SimulatedBoard

#: The longest step the world moves in (the board's 50 Hz sensor schedule).
STEP_S = 0.02
#: No fix for this long marks the GPS unhealthy.
GPS_TIMEOUT_S = 2.0
#: While the GPS is unhealthy, a GPS_RAW_INT without a fix goes out this often.
NO_FIX_PERIOD_S = 1.0

MAV_STATE_STANDBY = MavState.STANDBY
MAV_STATE_ACTIVE = MavState.ACTIVE
MAV_STATE_CRITICAL = MavState.CRITICAL
MAVLINK_VERSION = 3

#: A step is never cut closer than this to either of its ends.
_MIN_STEP_S = 1e-3
#: The cut lies this far past the watchdog's deadline, so its ``>`` test passes.
_WATCHDOG_MARGIN_S = 1e-6
_EPS = 1e-9
_STX_V1 = 0xFE
_UINT16_MAX = 0xFFFF


class _Every:
    """A fixed grid of due times from power-on; a board that fell behind is re-based."""

    __slots__ = ("next_s", "period_s")

    def __init__(self, rate_hz: float, first_s: float = 0.0) -> None:
        self.period_s = 1.0 / rate_hz
        self.next_s = first_s

    def due(self, now: float) -> bool:
        if now + _EPS < self.next_s:
            return False
        self.next_s += self.period_s
        if self.next_s <= now + _EPS:
            self.next_s = now + self.period_s
        return True


class ProtocolBoard:
    """The simulated board behind the board protocol's byte stream (see the module doc).

    ``gps_outages`` are (start, duration) pairs of board time during which the
    receiver delivers no fix, as a scenario's ``[sensors] gps_outages``.
    """

    def __init__(
        self,
        board: SimulatedBoard,
        frame: BoardFrame,
        *,
        gps_outages: Sequence[tuple[float, float]] = (),
    ) -> None:
        if frame is not frame_of(board.model):
            raise ValueError(f"a {frame.name.lower()} board cannot drive a {board.model.kind}")
        self.board = board
        self.frame = frame
        self.codec = Codec(BOARD_SYSTEM_ID, BOARD_COMPONENT_ID)
        #: Bytes sent per message name, since power-on.
        self.bytes_by_message: dict[str, int] = {}
        self.bytes_sent = 0
        self.commands_obeyed = 0
        self.commands_refused = 0
        #: Good frames of messages the board does not handle (``errors_count1``, with the
        #: codec's unknown ones).
        self.frames_unhandled = 0
        #: Main loop overruns (``errors_count4``): a real-time shell counts them here.
        self.loop_overruns = 0
        self._out = bytearray()
        self._texts = StatusTextSender()
        self._taken_texts: list[str] = []
        self._applied: ActuatorSetpoint | None = None
        self._last_good_s: float | None = None
        self._obeying = False
        self._stopped_by_watchdog = False
        self._trips_seen = board.watchdog_trips
        self._refusals_announced: set[str] = set()
        self._kf = AngleBiasKalman(wrap=True)
        self._last_imu_s: float | None = None
        self._wheels: WheelSample | None = None
        self._battery: BatterySample | None = None
        self._last_fix_s = board.time_s
        self._gps_healthy = True
        self._no_fix = _Every(1.0 / NO_FIX_PERIOD_S)
        self._outages = tuple(gps_outages)
        self._gps_on = True
        self._heartbeat = _Every(HEARTBEAT_RATE_HZ)
        self._attitude = _Every(ATTITUDE_RATE_HZ)
        self._wheel = _Every(WHEEL_RATE_HZ)
        self._servo = _Every(SERVO_RATE_HZ)
        self._status = _Every(STATUS_RATE_HZ)
        self._sensors_present = int(
            MavSysStatusSensor.SENSOR_3D_GYRO
            | MavSysStatusSensor.SENSOR_3D_ACCEL
            | MavSysStatusSensor.SENSOR_3D_MAG
            | MavSysStatusSensor.SENSOR_GPS
            | MavSysStatusSensor.SENSOR_MOTOR_OUTPUTS
        )
        if board.sonars is not None:
            self._sensors_present |= int(MavSysStatusSensor.SENSOR_PROXIMITY)
        # Power-on: who we are first, then what, then the samples of time 0.
        self._heartbeat.due(board.time_s)
        self._send_heartbeat()
        self._announce(MavSeverity.INFO, f"Board: simulated, {self._frame_name} frame")
        self._produce()

    # -- the byte interface ---------------------------------------------------------------

    @property
    def time_s(self) -> float:
        """The board's clock: seconds since power-on (the simulated time)."""
        return self.board.time_s

    def write(self, data: bytes) -> None:
        """Bytes from the companion (UART0 in): handled at once, at the board's time."""
        for frame in self.codec.parse(data):
            if frame.raw[:1] == bytes((_STX_V1,)):
                continue  # MAVLink 1 is not spoken on this link
            message = frame.message
            if isinstance(message, SetActuatorControlTarget):
                self.handle_set_actuator_control_target(message)
            elif not isinstance(message, Heartbeat):
                self.frames_unhandled += 1

    def advance(self, dt_s: float) -> None:
        """Move the world on by ``dt_s`` and produce what falls due on the way."""
        if not (math.isfinite(dt_s) and dt_s >= 0.0):
            raise ValueError(f"dt_s must be finite and non-negative, not {dt_s!r}")
        remaining = dt_s
        while remaining > _EPS:
            # A remainder shorter than a millisecond joins the step before it.
            step = remaining if remaining <= STEP_S + _MIN_STEP_S else STEP_S
            step = self._cut_at_watchdog(step)
            self._step(step)
            remaining -= step

    def read(self) -> bytes:
        """What the board sent since the last read."""
        data = bytes(self._out)
        self._out.clear()
        return data

    def close(self) -> None:
        """Nothing runs behind the simulated board: closing it frees nothing."""

    def take_status_texts(self) -> list[str]:
        """The STATUSTEXTs sent since the last call (for a shell to show)."""
        texts, self._taken_texts = self._taken_texts, []
        return texts

    @property
    def applied(self) -> ActuatorSetpoint | None:
        """The command the motors follow now (None: stopped)."""
        return self._applied

    # -- in -------------------------------------------------------------------------------

    def handle_set_actuator_control_target(self, msg: SetActuatorControlTarget) -> None:
        if not addressed_to_board(msg.target_system, msg.target_component):
            return
        now = self.board.time_s
        setpoint = setpoint_of(msg, self.frame, now)
        if setpoint is None:
            self.commands_refused += 1
            kind = "group" if msg.group_mlx != GROUP_OF_FRAME[self.frame] else "value"
            if kind not in self._refusals_announced:
                self._refusals_announced.add(kind)
                if kind == "group":
                    text = f"Board: refused group {msg.group_mlx} (frame {self._frame_name})"
                else:
                    text = "Board: refused command: NaN or infinite control"
                self._announce(MavSeverity.WARNING, text)
            return
        self._refusals_announced.clear()
        if self._stopped_by_watchdog:
            self._stopped_by_watchdog = False
            self._announce(MavSeverity.INFO, "Board: commands resumed")
        self.board.apply(setpoint)
        self._applied = setpoint
        self._last_good_s = now
        self._obeying = True
        self.commands_obeyed += 1

    # -- the world moves on ---------------------------------------------------------------

    def _cut_at_watchdog(self, step: float) -> float:
        """``step``, or less so that it ends just past the watchdog's deadline."""
        last = self._last_good_s
        if last is None or not self._obeying:
            return step
        now = self.board.time_s
        cut = max(last + self.board.watchdog_s + _WATCHDOG_MARGIN_S, now + _MIN_STEP_S)
        return cut - now if cut < now + step - _MIN_STEP_S else step

    def _step(self, dt_s: float) -> None:
        board = self.board
        board.advance(dt_s)
        if board.watchdog_trips != self._trips_seen:
            self._trips_seen = board.watchdog_trips
            self._applied = None
            self._obeying = False
            self._stopped_by_watchdog = True
            self._announce(MavSeverity.WARNING, "Board: watchdog stop")
        self._produce()

    def _produce(self) -> None:
        """Everything due at the board's time now, in the order the board sends it."""
        board = self.board
        now = board.time_s
        self._replay_outages(now)
        if self._heartbeat.due(now):
            self._send_heartbeat()
        for sample in board.samples():
            if isinstance(sample, ImuSample):
                self._send_imu(sample)
            elif isinstance(sample, WheelSample):
                self._wheels = sample
            elif isinstance(sample, GpsSample):
                self._send_fix(sample)
            elif isinstance(sample, RangeSample):
                self._send_range(sample)
        battery = board.battery_sample()
        if battery is not None:
            self._battery = battery
        self._check_gps(now)
        if self._attitude.due(now) and self._last_imu_s is not None:
            self._send_attitude(now)
        if self._wheel.due(now) and self._wheels is not None:
            self._send(wheel_message(self._wheels, _usec(self._wheels.time_s)))
        if self._servo.due(now):
            self._send(servo_message(self._applied, _usec(now)))
        if self._status.due(now):
            self._send(self._sys_status())
            if self._battery is not None:
                self._send(battery_message(self._battery))

    def _replay_outages(self, now: float) -> None:
        if not self._outages:
            return
        lost = any(start <= now < start + length for start, length in self._outages)
        if lost == self._gps_on:
            self._gps_on = not lost
            self.board.sensors.set_gps_enabled(self._gps_on)

    # -- out ------------------------------------------------------------------------------

    @property
    def _frame_name(self) -> str:
        return self.frame.name.lower()

    def _send(self, message: Message) -> None:
        data = self.codec.encode(message)
        self._out += data
        self.bytes_sent += len(data)
        self.bytes_by_message[message.NAME] = self.bytes_by_message.get(message.NAME, 0) + len(data)

    def _announce(self, severity: int, text: str) -> None:
        for message in self._texts.messages(severity, text):
            self._send(message)
        self._taken_texts.append(text)

    def _send_heartbeat(self) -> None:
        if not self._gps_healthy:
            status = MAV_STATE_CRITICAL
        elif self._obeying:
            status = MAV_STATE_ACTIVE
        else:
            status = MAV_STATE_STANDBY
        self._send(
            Heartbeat(
                type=MAV_TYPE_ONBOARD_CONTROLLER,
                autopilot=MAV_AUTOPILOT_INVALID,
                base_mode=0,
                custom_mode=int(self.frame),
                system_status=status,
                mavlink_version=MAVLINK_VERSION,
            )
        )

    def _send_imu(self, sample: ImuSample) -> None:
        message = imu_message(sample, _msec(sample.time_s))
        self._send(message)
        # The filter reads what was sent, so the companion can recompute it.
        sent = imu_sample(message, sample.time_s)
        heading_deg = math.degrees(math.atan2(-sent.mag_y_ga, sent.mag_x_ga))
        last = self._last_imu_s
        if last is None:
            self._kf.set_angle(heading_deg)
        elif sample.time_s > last:
            self._kf.update(heading_deg, math.degrees(sent.gyro_z_radps), sample.time_s - last)
        self._last_imu_s = sample.time_s

    def _send_attitude(self, now: float) -> None:
        yaw = math.radians(self._kf.angle_deg)  # [-pi, pi): the page's range is (-pi, pi]
        if yaw <= -math.pi:
            yaw += 2.0 * math.pi
        self._send(
            Attitude(
                time_boot_ms=_msec(now),
                roll=0.0,
                pitch=0.0,
                yaw=yaw,
                rollspeed=0.0,
                pitchspeed=0.0,
                yawspeed=math.radians(self._kf.rate_degps),
            )
        )

    def _send_fix(self, fix: GpsSample) -> None:
        self._last_fix_s = fix.time_s
        if not self._gps_healthy:
            self._gps_healthy = True
            self._announce(MavSeverity.INFO, "Board: GPS recovered")
        self._send(gps_message(fix, _usec(fix.time_s)))

    def _send_range(self, reading: RangeSample) -> None:
        sonars = self.board.sonars
        mount = None if sonars is None else sonars.config.ring.mount(reading.sensor_id)
        if mount is not None:
            self._send(range_message(reading, mount, _msec(reading.time_s)))

    def _check_gps(self, now: float) -> None:
        if self._gps_healthy:
            if now - self._last_fix_s < GPS_TIMEOUT_S - _EPS:
                return
            self._gps_healthy = False
            self._no_fix.next_s = now
            self._announce(MavSeverity.WARNING, "Board: GPS lost")
        if self._no_fix.due(now):
            no_fix = GpsSample(
                time_s=now,
                fix_type=GpsFixType.NO_FIX,
                lat_deg=0.0,
                lon_deg=0.0,
                alt_m=0.0,
                vel_n_mps=0.0,
                vel_e_mps=0.0,
                hdop=math.nan,
                satellites=0,
            )
            # Speed and course unknown, not zero.
            message = gps_message(no_fix, _usec(now))
            self._send(replace(message, vel=UINT16_UNKNOWN, cog=UINT16_UNKNOWN))

    def _sys_status(self) -> SysStatus:
        present = self._sensors_present
        health = present if self._gps_healthy else present & ~int(MavSysStatusSensor.SENSOR_GPS)
        voltage_mv, current_ca, remaining = battery_fields(self._battery)
        return SysStatus(
            onboard_control_sensors_present=present,
            onboard_control_sensors_enabled=present,
            onboard_control_sensors_health=health,
            load=0,
            voltage_battery=voltage_mv,
            current_battery=current_ca,
            battery_remaining=remaining,
            drop_rate_comm=0,
            errors_comm=min(self.codec.stats.bad_crc, _UINT16_MAX),
            errors_count1=min(self.frames_unhandled + self.codec.stats.unknown, _UINT16_MAX),
            errors_count2=min(self.commands_refused, _UINT16_MAX),
            errors_count3=min(self.board.watchdog_trips, _UINT16_MAX),
            errors_count4=min(self.loop_overruns, _UINT16_MAX),
        )


def _msec(time_s: float) -> int:
    return max(0, round(time_s * 1000.0))


def _usec(time_s: float) -> int:
    return max(0, round(time_s * 1e6))
