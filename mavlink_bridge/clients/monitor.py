"""What ``rover monitor`` shows: one vehicle's telemetry folded into lines of text, sans-IO.

:class:`MonitorState` follows one vehicle's messages and :meth:`MonitorState.render` turns
them into lines for a terminal. It reads no clock (time is ``now``) and does no I/O.
Which vehicle it follows and what it shows are in docs/architecture.md (the monitor).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from autopilot.mavlink_enums import EkfStatusFlags, MavAutopilot, MavComponent, MavModeFlag, MavType
from autopilot.modes import ModeNumber
from mavlink_bridge.wire.codec import Frame
from mavlink_bridge.wire.messages import (
    BatteryStatus,
    DistanceSensor,
    EkfStatusReport,
    GlobalPositionInt,
    GpsRawInt,
    Heartbeat,
    MissionCurrent,
    NavControllerOutput,
    Statustext,
    SysStatus,
    VfrHud,
)

__all__ = [
    "LINK_LOST_S",
    "NOT_RECEIVED",
    "ROVER_MODE_NAMES",
    "SONAR_LABELS",
    "STATUSTEXT_LINES",
    "MonitorState",
    "TextLine",
    "is_vehicle_heartbeat",
]

#: Seconds without a heartbeat before the link is shown as lost.
LINK_LOST_S = 3.0
#: How many STATUSTEXTs the view keeps.
STATUSTEXT_LINES = 5
#: What a field never received shows.
NOT_RECEIVED = "—"

#: ArduRover custom_mode numbers (AP ``Rover/mode.h``), ours and the ones we lack.
ROVER_MODE_NAMES: dict[int, str] = {
    **{int(mode): mode.name for mode in ModeNumber},
    1: "ACRO",
    2: "LEARNING",
    3: "STEERING",
    5: "LOITER",
    6: "FOLLOW",
    7: "SIMPLE",
    8: "DOCK",
    9: "CIRCLE",
    12: "SMART_RTL",
    16: "INITIALISING",
}
#: DISTANCE_SENSOR orientation 0…7: 0°, 45° … 315° clockwise from forward (AP and QGC).
SONAR_LABELS = (
    "Front",
    "Front-right",
    "Right",
    "Back-right",
    "Back",
    "Back-left",
    "Left",
    "Front-left",
)

_MAV_TYPE_GCS = MavType.GCS
_MAV_TYPE_ONBOARD_CONTROLLER = MavType.ONBOARD_CONTROLLER
_MAV_TYPE_GIMBAL = MavType.GIMBAL
_MAV_TYPE_ADSB = MavType.ADSB
_NOT_VEHICLES = frozenset(
    {_MAV_TYPE_GCS, _MAV_TYPE_ONBOARD_CONTROLLER, _MAV_TYPE_GIMBAL, _MAV_TYPE_ADSB}
)
_MAV_AUTOPILOT_ARDUPILOTMEGA = MavAutopilot.ARDUPILOTMEGA
_MAV_AUTOPILOT_INVALID = MavAutopilot.INVALID
_AUTOPILOT_COMPONENT = MavComponent.AUTOPILOT1
_MODE_FLAG_CUSTOM_MODE_ENABLED = int(MavModeFlag.CUSTOM_MODE_ENABLED)
_MODE_FLAG_SAFETY_ARMED = int(MavModeFlag.SAFETY_ARMED)

_TYPE_NAMES = {
    0: "generic",
    1: "fixed wing",
    2: "quadrotor",
    10: "ground rover",
    11: "boat",
    12: "submarine",
}
_AUTOPILOT_NAMES = {0: "generic autopilot", 3: "ArduPilot", 12: "PX4"}
_FIX_NAMES = {
    0: "no GPS",
    1: "no fix",
    2: "2D fix",
    3: "3D fix",
    4: "DGPS",
    5: "RTK float",
    6: "RTK fixed",
    7: "static",
    8: "PPP",
}
_SEVERITY_NAMES = (
    "EMERGENCY",
    "ALERT",
    "CRITICAL",
    "ERROR",
    "WARNING",
    "NOTICE",
    "INFO",
    "DEBUG",
)

# EKF_STATUS_REPORT flags a rover needs (ArduPilot's EKF_STATUS_FLAGS) and the bad ones.
_EKF_NEEDED = (
    (1, "no attitude"),
    (2, "no horizontal velocity"),
    (16, "no horizontal position"),
)
_EKF_UNINITIALIZED = int(EkfStatusFlags.UNINITIALIZED)
_EKF_GPS_GLITCHING = int(EkfStatusFlags.GPS_GLITCHING)
# Test ratios: MAVProxy's console shows orange from 0.5 and red from 1.
_VARIANCE_WARN = 0.5
_VARIANCE_BAD = 1.0

_UINT16_UNKNOWN = 65535
_UINT8_UNKNOWN = 255
_PERCENT_UNKNOWN = -1
_DEG_E7 = 1e7
_LABEL_WIDTH = 11
_SONAR_PER_LINE = 4


@dataclass(frozen=True, slots=True, kw_only=True)
class TextLine:
    """One STATUSTEXT line (a long text's chunks joined), ``number`` counting from 1."""

    number: int
    severity: int
    text: str
    id: int
    chunk_seq: int


def is_vehicle_heartbeat(message: Heartbeat) -> bool:
    """pymavlink's ``probably_vehicle_heartbeat``: a vehicle, not a GCS, gimbal, ..."""
    return message.type not in _NOT_VEHICLES and message.autopilot != _MAV_AUTOPILOT_INVALID


def _printable(text: str) -> str:
    return "".join(c if " " <= c <= "~" else "?" for c in text)


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


class MonitorState:
    """The live view of one vehicle: ``sysid``, or the first one heard.

    Which vehicle and what is shown: docs/architecture.md, the monitor.
    """

    def __init__(self, sysid: int | None = None, *, text_lines: int = STATUSTEXT_LINES) -> None:
        """``text_lines``: the STATUSTEXT lines kept (the render shows the last
        ``STATUSTEXT_LINES``; a page's log keeps more)."""
        if sysid is not None and not 1 <= sysid <= 255:
            raise ValueError(f"sysid must be 1…255, not {sysid!r}")
        self._sysid = sysid
        self._heartbeat: Heartbeat | None = None
        self._heartbeat_s: float | None = None
        self._position: GlobalPositionInt | None = None
        self._gps: GpsRawInt | None = None
        self._ekf: EkfStatusReport | None = None
        self._battery_v: float | None = None
        self._battery_pct: int | None = None
        self._battery_heard = False
        self._mission: MissionCurrent | None = None
        self._nav: NavControllerOutput | None = None
        self._hud: VfrHud | None = None
        self._sonar: dict[int, DistanceSensor] = {}
        self._texts: deque[TextLine] = deque(maxlen=max(text_lines, STATUSTEXT_LINES))
        self._text_number = 0
        self._ignored = 0
        self._dropped = 0

    @property
    def sysid(self) -> int | None:
        """The system watched (None until a vehicle heartbeat chooses one)."""
        return self._sysid

    @property
    def ignored(self) -> int:
        """Frames from other systems or components."""
        return self._ignored

    # The latest of each message that passed the checks (None: none yet), for a view
    # that draws them (the web station's) rather than words them.

    @property
    def heartbeat(self) -> Heartbeat | None:
        return self._heartbeat

    @property
    def heartbeat_s(self) -> float | None:
        """When the last vehicle heartbeat arrived (``now`` of its frame)."""
        return self._heartbeat_s

    @property
    def position(self) -> GlobalPositionInt | None:
        return self._position

    @property
    def gps(self) -> GpsRawInt | None:
        return self._gps

    @property
    def ekf(self) -> EkfStatusReport | None:
        return self._ekf

    @property
    def mission(self) -> MissionCurrent | None:
        return self._mission

    @property
    def nav(self) -> NavControllerOutput | None:
        return self._nav

    @property
    def hud(self) -> VfrHud | None:
        return self._hud

    @property
    def texts(self) -> tuple[TextLine, ...]:
        """The STATUSTEXT lines kept, oldest first."""
        return tuple(self._texts)

    @property
    def dropped(self) -> int:
        """Messages from the vehicle refused for a value out of range or not a number."""
        return self._dropped

    # -- in ---------------------------------------------------------------------------

    def receive(self, frame: Frame, now: float) -> None:
        message = frame.message
        if self._sysid is None:
            if (
                isinstance(message, Heartbeat)
                and frame.src_component == _AUTOPILOT_COMPONENT
                and frame.src_system != 0
                and is_vehicle_heartbeat(message)
            ):
                self._sysid = frame.src_system
            else:
                self._ignored += 1
                return
        if frame.src_system != self._sysid or frame.src_component != _AUTOPILOT_COMPONENT:
            self._ignored += 1
            return
        if isinstance(message, Heartbeat):
            self.handle_heartbeat(message, now)
        elif isinstance(message, GlobalPositionInt):
            self.handle_global_position_int(message)
        elif isinstance(message, GpsRawInt):
            self._gps = message
        elif isinstance(message, EkfStatusReport):
            self.handle_ekf_status_report(message)
        elif isinstance(message, SysStatus):
            self.handle_sys_status(message)
        elif isinstance(message, BatteryStatus):
            self.handle_battery_status(message)
        elif isinstance(message, MissionCurrent):
            self._mission = message
        elif isinstance(message, NavControllerOutput):
            self.handle_nav_controller_output(message)
        elif isinstance(message, VfrHud):
            self.handle_vfr_hud(message)
        elif isinstance(message, DistanceSensor):
            self.handle_distance_sensor(message)
        elif isinstance(message, Statustext):
            self.handle_statustext(message)

    def handle_heartbeat(self, message: Heartbeat, now: float) -> None:
        if not is_vehicle_heartbeat(message):
            self._dropped += 1  # our sysid, but not the vehicle speaking
            return
        self._heartbeat = message
        self._heartbeat_s = now

    def handle_global_position_int(self, message: GlobalPositionInt) -> None:
        if abs(message.lat) > 90 * _DEG_E7 or abs(message.lon) > 180 * _DEG_E7:
            self._dropped += 1
            return
        self._position = message

    def handle_ekf_status_report(self, message: EkfStatusReport) -> None:
        variances = (
            message.velocity_variance,
            message.pos_horiz_variance,
            message.pos_vert_variance,
            message.compass_variance,
            message.terrain_alt_variance,
        )
        if not _finite(*variances) or min(variances) < 0:
            self._dropped += 1
            return
        self._ekf = message

    def handle_sys_status(self, message: SysStatus) -> None:
        self._battery_heard = True
        if message.voltage_battery != _UINT16_UNKNOWN:
            self._battery_v = message.voltage_battery / 1000
        if 0 <= message.battery_remaining <= 100:
            self._battery_pct = message.battery_remaining

    def handle_battery_status(self, message: BatteryStatus) -> None:
        if message.id != 0:
            return  # the first battery is the one SYS_STATUS also reports
        self._battery_heard = True
        # Cells in voltages (UINT16_MAX: no such cell), more in voltages_ext (0: none).
        cells = [v for v in message.voltages if v != _UINT16_UNKNOWN]
        cells += [v for v in message.voltages_ext if v not in (0, _UINT16_UNKNOWN)]
        if cells:
            self._battery_v = sum(cells) / 1000
        if 0 <= message.battery_remaining <= 100:
            self._battery_pct = message.battery_remaining

    def handle_nav_controller_output(self, message: NavControllerOutput) -> None:
        if not _finite(message.xtrack_error, message.aspd_error):
            self._dropped += 1
            return
        self._nav = message

    def handle_vfr_hud(self, message: VfrHud) -> None:
        if not _finite(message.groundspeed) or message.groundspeed < 0:
            self._dropped += 1
            return
        self._hud = message

    def handle_distance_sensor(self, message: DistanceSensor) -> None:
        if not 0 <= message.orientation < len(SONAR_LABELS):
            self._dropped += 1  # up, down or a custom orientation: not in the ring
            return
        self._sonar[message.orientation] = message

    def handle_statustext(self, message: Statustext) -> None:
        text = _printable(message.text)
        last = self._texts[-1] if self._texts else None
        if (
            message.id != 0
            and last is not None
            and last.id == message.id
            and message.chunk_seq == last.chunk_seq + 1
        ):
            # The next chunk of a long text: append it to the line.
            self._texts[-1] = TextLine(
                number=last.number,
                severity=last.severity,
                text=last.text + text,
                id=last.id,
                chunk_seq=message.chunk_seq,
            )
            return
        self._text_number += 1
        self._texts.append(
            TextLine(
                number=self._text_number,
                severity=message.severity,
                text=text,
                id=message.id,
                chunk_seq=message.chunk_seq,
            )
        )

    # -- out --------------------------------------------------------------------------

    def render(self, now: float) -> list[str]:
        """The terminal view at ``now``: one string per line, no newlines, no escapes."""
        lines = [
            self._line("Vehicle", self._vehicle_text()),
            self._line("Link", self._link_text(now)),
            self._line("Mode", self._mode_text()),
            self._line("Armed", self._armed_text()),
            self._line("Position", self._position_text()),
            self._line("GPS", self._gps_text()),
            self._line("Estimator", self._estimator_text()),
            self._line("Battery", self._battery_text()),
            self._line("Waypoint", self._waypoint_text()),
            self._line("Speed", self._speed_text()),
        ]
        sonar = self._sonar_cells()
        for start in range(0, len(sonar), _SONAR_PER_LINE):
            label = "Sonar" if start == 0 else ""
            lines.append(self._line(label, "   ".join(sonar[start : start + _SONAR_PER_LINE])))
        if not self._texts:
            lines.append(self._line("Messages", NOT_RECEIVED))
        else:
            lines.append("Messages")
            for entry in list(self._texts)[-STATUSTEXT_LINES:]:
                lines.append(f"  [{self._severity_name(entry.severity)}] {entry.text}")
        return lines

    @staticmethod
    def _line(label: str, text: str) -> str:
        return f"{label:<{_LABEL_WIDTH}}{text}"

    def _vehicle_text(self) -> str:
        heartbeat = self._heartbeat
        if self._sysid is None:
            return f"{NOT_RECEIVED} (waiting for a vehicle heartbeat)"
        if heartbeat is None:
            return f"system {self._sysid}"
        kind = _TYPE_NAMES.get(heartbeat.type, f"type {heartbeat.type}")
        autopilot = _AUTOPILOT_NAMES.get(heartbeat.autopilot, f"autopilot {heartbeat.autopilot}")
        return f"system {self._sysid} ({kind}, {autopilot})"

    def _link_text(self, now: float) -> str:
        heard_s = self._heartbeat_s
        if heard_s is None:
            return NOT_RECEIVED
        age_s = max(0.0, now - heard_s)
        if age_s >= LINK_LOST_S:
            return f"LINK LOST — no heartbeat for {age_s:.1f} s"
        return "OK"

    def _mode_text(self) -> str:
        heartbeat = self._heartbeat
        if heartbeat is None:
            return NOT_RECEIVED
        if not heartbeat.base_mode & _MODE_FLAG_CUSTOM_MODE_ENABLED:
            return f"{NOT_RECEIVED} (no custom mode; base_mode {heartbeat.base_mode})"
        number = heartbeat.custom_mode
        if heartbeat.autopilot == _MAV_AUTOPILOT_ARDUPILOTMEGA and number in ROVER_MODE_NAMES:
            return ROVER_MODE_NAMES[number]
        return f"mode {number}"

    def _armed_text(self) -> str:
        heartbeat = self._heartbeat
        if heartbeat is None:
            return NOT_RECEIVED
        return "ARMED" if heartbeat.base_mode & _MODE_FLAG_SAFETY_ARMED else "disarmed"

    def _position_text(self) -> str:
        position = self._position
        if position is None:
            return NOT_RECEIVED
        if position.lat == 0 and position.lon == 0:
            return f"{NOT_RECEIVED} (no position: 0, 0)"
        lat = position.lat / _DEG_E7
        lon = position.lon / _DEG_E7
        return f"{lat:.7f}, {lon:.7f}, rel alt {position.relative_alt / 1000:.1f} m"

    def _gps_text(self) -> str:
        gps = self._gps
        if gps is None:
            return NOT_RECEIVED
        fix = _FIX_NAMES.get(gps.fix_type, f"fix type {gps.fix_type}")
        sats = NOT_RECEIVED if gps.satellites_visible == _UINT8_UNKNOWN else gps.satellites_visible
        hdop = NOT_RECEIVED if gps.eph == _UINT16_UNKNOWN else f"{gps.eph / 100:.2f}"
        return f"{fix}, {sats} satellites, HDOP {hdop}"

    def _estimator_text(self) -> str:
        ekf = self._ekf
        if ekf is None:
            return NOT_RECEIVED
        bad: list[str] = []
        warnings: list[str] = []
        if ekf.flags & _EKF_UNINITIALIZED:
            bad.append("not initialised")
        for bit, problem in _EKF_NEEDED:
            if not ekf.flags & bit:
                bad.append(problem)
        if ekf.flags & _EKF_GPS_GLITCHING:
            bad.append("GPS glitch")
        variances = (
            ("velocity", ekf.velocity_variance),
            ("position", ekf.pos_horiz_variance),
            ("height", ekf.pos_vert_variance),
            ("compass", ekf.compass_variance),
            ("terrain", ekf.terrain_alt_variance),
        )
        for name, ratio in variances:
            if ratio >= _VARIANCE_BAD:
                bad.append(f"{name} variance {ratio:.2f}")
            elif ratio >= _VARIANCE_WARN:
                warnings.append(f"{name} variance {ratio:.2f}")
        if bad:
            return "BAD: " + ", ".join(bad + warnings)
        if warnings:
            return "WARN: " + ", ".join(warnings)
        return "OK"

    def _battery_text(self) -> str:
        if not self._battery_heard:
            return NOT_RECEIVED
        volts = NOT_RECEIVED if self._battery_v is None else f"{self._battery_v:.2f}"
        percent = NOT_RECEIVED if self._battery_pct is None else str(self._battery_pct)
        return f"{volts} V, {percent} %"

    def _waypoint_text(self) -> str:
        mission = self._mission
        nav = self._nav
        if mission is None and nav is None:
            return NOT_RECEIVED
        if mission is None:
            seq = NOT_RECEIVED
        elif mission.total in (0, _UINT16_UNKNOWN):
            seq = str(mission.seq)
        else:
            seq = f"{mission.seq} / {mission.total}"
        distance = NOT_RECEIVED if nav is None else f"{nav.wp_dist} m"
        return f"{seq}, {distance} to go"

    def _speed_text(self) -> str:
        hud = self._hud
        if hud is None:
            return NOT_RECEIVED
        return f"{hud.groundspeed:.2f} m/s, heading {hud.heading}°"

    def _sonar_cells(self) -> list[str]:
        cells = []
        for orientation, label in enumerate(SONAR_LABELS):
            reading = self._sonar.get(orientation)
            if reading is None:
                value = NOT_RECEIVED
            elif reading.current_distance > reading.max_distance:
                value = "clear"  # no echo: max + 1, as ArduPilot reads it
            else:
                value = f"{reading.current_distance / 100:.2f} m"
            cells.append(f"{label} {value}")
        return cells

    @staticmethod
    def _severity_name(severity: int) -> str:
        if 0 <= severity < len(_SEVERITY_NAMES):
            return _SEVERITY_NAMES[severity]
        return f"severity {severity}"
