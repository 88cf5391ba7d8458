"""The companion's end of the board link: the shell's board, over the board protocol.

:class:`BoardLink` is the :class:`~mavlink_bridge.node.shell.Board` for a board at the other
end of a byte stream (sans-IO: :meth:`BoardLink.receive` in, a ``send`` callable out);
:class:`BoardLog` writes the board's stream to ``logs/board-NNNN.tlog``. See
docs/architecture.md (the board link).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

from autopilot.mavlink_enums import MavSeverity, MavState
from autopilot.messages import (
    ActuatorSetpoint,
    BatterySample,
    GpsSample,
    ImuSample,
    RangeSample,
    SensorSample,
    WheelCommand,
    WheelSample,
)
from autopilot.sonar_ring import SonarRing
from mavlink_bridge.board import board_protocol as bp
from mavlink_bridge.links.tlog import TlogWriter
from mavlink_bridge.services.heartbeat_service import (
    MAV_AUTOPILOT_ARDUPILOTMEGA,
    MAV_TYPE_GROUND_ROVER,
)
from mavlink_bridge.wire.codec import Codec
from mavlink_bridge.wire.messages import (
    Attitude,
    BatteryStatus,
    DistanceSensor,
    GpsRawInt,
    Heartbeat,
    Message,
    ScaledImu,
    ServoOutputRaw,
    Statustext,
    SysStatus,
    WheelDistance,
)

#: Samples kept for the next cycle; beyond this the oldest are dropped (and counted).
MAX_QUEUED_SAMPLES = 512
#: Board STATUSTEXTs kept for the ground stations.
MAX_QUEUED_TEXTS = 32
HEARTBEAT_PERIOD_S = 1.0
#: MAV_SEVERITY runs 0 (EMERGENCY) to 7 (DEBUG); a text of another severity is invalid.
MAX_SEVERITY = int(max(MavSeverity))
MAV_STATE_ACTIVE = MavState.ACTIVE


@dataclass(slots=True)
class BoardLinkStats:
    """What came over the link since it was made."""

    frames: int = 0
    samples: int = 0
    #: Frames from another component than the board's, or of messages the link ignores.
    ignored: int = 0
    #: Messages from the board that cannot be used (a wheel message of one wheel, a text
    #: of no known severity).
    invalid: int = 0
    #: Samples dropped because no cycle took them in time.
    overflow: int = 0
    commands_sent: int = 0
    send_failures: int = 0


@dataclass(frozen=True, slots=True, kw_only=True)
class BoardStatus:
    """The board as it last described itself (HEARTBEAT and SYS_STATUS)."""

    frame: bp.BoardFrame | None
    system_status: int
    sensors_present: int
    sensors_health: int
    errors_comm: int
    unknown_messages: int
    refused_commands: int
    watchdog_stops: int
    overruns: int


class BoardLink:
    def __init__(self, send: Callable[[bytes], bool] | None = None) -> None:
        self._send: Callable[[bytes], bool] = send or (lambda data: False)
        self._codec = Codec(bp.BOARD_SYSTEM_ID, bp.COMPANION_COMPONENT_ID)
        self._samples: deque[SensorSample] = deque()
        self._battery: BatterySample | None = None
        self._texts: deque[tuple[int, str]] = deque(maxlen=MAX_QUEUED_TEXTS)
        self._next_heartbeat_s: float | None = None
        self._frame_warned = False
        self.stats = BoardLinkStats()
        self.heard_s: float | None = None
        self.frame: bp.BoardFrame | None = None
        self.system_status = 0
        self.sys_status: SysStatus | None = None
        #: The board's own yaw estimate (rad) and what it last applied (informational).
        self.board_yaw_rad: float | None = None
        self.outputs: ServoOutputRaw | None = None
        #: Called with every good frame that arrives (its bytes, its arrival time), from
        #: whichever component: the board log's way in.
        self.frame_tap: Callable[[bytes, float], None] | None = None

    def attach(self, send: Callable[[bytes], bool]) -> None:
        """Give the link its way out (the runner does, once the transport is open)."""
        self._send = send

    @property
    def codec_bad_frames(self) -> int:
        return self._codec.stats.bad_crc

    def status(self) -> BoardStatus:
        s = self.sys_status
        return BoardStatus(
            frame=self.frame,
            system_status=self.system_status,
            sensors_present=s.onboard_control_sensors_present if s else 0,
            sensors_health=s.onboard_control_sensors_health if s else 0,
            errors_comm=s.errors_comm if s else 0,
            unknown_messages=s.errors_count1 if s else 0,
            refused_commands=s.errors_count2 if s else 0,
            watchdog_stops=s.errors_count3 if s else 0,
            overruns=s.errors_count4 if s else 0,
        )

    # -- inbound ------------------------------------------------------------------

    def receive(self, data: bytes, now: float) -> None:
        """Bytes from the board that arrived at ``now``."""
        tap = self.frame_tap
        for frame in self._codec.parse(data):
            self.stats.frames += 1
            if tap is not None:
                tap(frame.raw, now)
            if frame.src_component != bp.BOARD_COMPONENT_ID:
                self.stats.ignored += 1
                continue
            self._handle(frame.message, now)

    def _handle(self, message: object, now: float) -> None:
        sample: SensorSample | None
        if isinstance(message, ScaledImu):
            sample = bp.imu_sample(message, now)
        elif isinstance(message, WheelDistance):
            sample = bp.wheel_sample(message, now)
            if sample is None:
                self.stats.invalid += 1
                return
        elif isinstance(message, DistanceSensor):
            sample = bp.range_sample(message, now)
        elif isinstance(message, GpsRawInt):
            sample = bp.gps_sample(message, now)
        else:
            self._handle_status(message, now)
            return
        self.heard_s = now
        self.stats.samples += 1
        if len(self._samples) >= MAX_QUEUED_SAMPLES:
            self._samples.popleft()
            self.stats.overflow += 1
        self._samples.append(sample)

    def _handle_status(self, message: object, now: float) -> None:
        if isinstance(message, Heartbeat):
            self.heard_s = now
            self.system_status = message.system_status
            try:
                self.frame = bp.BoardFrame(message.custom_mode)
            except ValueError:
                self.frame = None
        elif isinstance(message, BatteryStatus):
            battery = bp.battery_sample(message, now)
            if battery is None:
                self.stats.invalid += 1
            else:
                self._battery = battery
        elif isinstance(message, SysStatus):
            self.sys_status = message
        elif isinstance(message, Statustext):
            if 0 <= message.severity <= MAX_SEVERITY:
                self._texts.append((message.severity, message.text))
            else:
                self.stats.invalid += 1
        elif isinstance(message, Attitude):
            if math.isfinite(message.yaw):
                self.board_yaw_rad = message.yaw
        elif isinstance(message, ServoOutputRaw):
            self.outputs = message
        else:
            self.stats.ignored += 1

    # -- the shell's Board ------------------------------------------------------------

    def samples(self) -> list[SensorSample]:
        """The samples that arrived since the last call, oldest first."""
        out = list(self._samples)
        self._samples.clear()
        return out

    def battery_sample(self) -> BatterySample | None:
        """The battery as last measured, once per new measurement."""
        battery, self._battery = self._battery, None
        return battery

    def take_texts(self) -> list[tuple[int, str]]:
        """The board's STATUSTEXTs (severity, text) since the last call, and the link's own."""
        texts = list(self._texts)
        self._texts.clear()
        return texts

    def apply(self, setpoint: ActuatorSetpoint) -> None:
        """Send ``setpoint`` to the board now (and the companion's heartbeat when due)."""
        now = setpoint.time_s
        out = bytearray()
        if self._next_heartbeat_s is None or not now < self._next_heartbeat_s:
            self._next_heartbeat_s = now + HEARTBEAT_PERIOD_S if math.isfinite(now) else None
            out += self._codec.encode(
                Heartbeat(
                    type=MAV_TYPE_GROUND_ROVER,
                    autopilot=MAV_AUTOPILOT_ARDUPILOTMEGA,
                    base_mode=0,
                    custom_mode=0,
                    system_status=MAV_STATE_ACTIVE,
                    mavlink_version=3,
                )
            )
        self._check_frame(setpoint)
        stamp = round(now * 1e6) if math.isfinite(now) and now > 0 else 0
        out += self._codec.encode(bp.command_message(setpoint, stamp))
        self.stats.commands_sent += 1
        if not self._send(bytes(out)):
            self.stats.send_failures += 1

    def _check_frame(self, setpoint: ActuatorSetpoint) -> None:
        frame = self.frame
        if frame is None or self._frame_warned:
            return
        mine = (
            bp.BoardFrame.DIFFERENTIAL
            if isinstance(setpoint, WheelCommand)
            else bp.BoardFrame.ACKERMANN
        )
        if mine is not frame:
            self._frame_warned = True
            self._texts.append(
                (
                    MavSeverity.ERROR,
                    f"Board drives a {frame.name.lower()} frame, "
                    f"the vehicle is {mine.name.lower()}: check FRAME_CLASS",
                )
            )


# -- the board log ------------------------------------------------------------------------


@dataclass(slots=True)
class BoardLogStats:
    frames: int = 0
    #: In-process samples that have no frame (a range of a sonar the ring does not have).
    unencoded: int = 0


class BoardLog:
    """The board's stream in a ``.tlog``: frames as they arrived, or samples encoded.

    ``ring`` is the sonar ring of an in-process board (DISTANCE_SENSOR carries each
    sonar's range limits and orientation); a board on a link needs none. Writes go
    through :class:`~mavlink_bridge.links.tlog.TlogWriter` (whole records, batched), so a
    crash leaves a readable log and memory stays bounded.
    """

    def __init__(self, writer: TlogWriter, ring: SonarRing | None = None) -> None:
        self.writer = writer
        self._ring = ring
        self._codec = Codec(bp.BOARD_SYSTEM_ID, bp.BOARD_COMPONENT_ID)
        self.stats = BoardLogStats()

    @property
    def path(self) -> Path:
        return self.writer.path

    def write_frame(self, unix_time_us: int, raw: bytes) -> None:
        """One frame from the board, as it arrived."""
        self.writer.write(unix_time_us, raw)
        self.stats.frames += 1

    def write_samples(
        self,
        samples: Iterable[SensorSample],
        battery: BatterySample | None,
        now: float,
        unix_time_us: Callable[[float], int],
    ) -> None:
        """An in-process board's samples (and battery), as the board's frames.

        Each is stamped with its own ``time_s`` (in process the board's clock is the
        vehicle's, so that is when the vehicle took it; ``now`` if it is not finite),
        and its board time fields carry the same time, as the board's clock since
        power-on.
        """
        for sample in samples:
            self._write_message(self.message_of(sample), sample.time_s, now, unix_time_us)
        if battery is not None:
            self._write_message(bp.battery_message(battery), battery.time_s, now, unix_time_us)

    def _write_message(
        self,
        message: Message | None,
        time_s: float,
        now: float,
        unix_time_us: Callable[[float], int],
    ) -> None:
        if message is None:
            self.stats.unencoded += 1
            return
        try:
            data = self._codec.encode(message)
        except (ValueError, TypeError):
            self.stats.unencoded += 1
            return
        self.write_frame(unix_time_us(time_s if math.isfinite(time_s) else now), data)

    def message_of(self, sample: SensorSample) -> Message | None:
        """The board protocol's message carrying ``sample`` (None: a sonar not in the ring)."""
        if isinstance(sample, ImuSample):
            return bp.imu_message(sample, _board_ms(sample.time_s))
        if isinstance(sample, GpsSample):
            return bp.gps_message(sample, _board_us(sample.time_s))
        if isinstance(sample, WheelSample):
            return bp.wheel_message(sample, _board_us(sample.time_s))
        if isinstance(sample, RangeSample):
            mount = None if self._ring is None else self._ring.mount(sample.sensor_id)
            if mount is None:
                return None
            return bp.range_message(sample, mount, _board_ms(sample.time_s))
        return None

    def close(self) -> None:
        self.writer.close()


def _board_ms(time_s: float) -> int:
    return max(0, round(time_s * 1000.0)) if math.isfinite(time_s) else 0


def _board_us(time_s: float) -> int:
    return max(0, round(time_s * 1e6)) if math.isfinite(time_s) else 0
