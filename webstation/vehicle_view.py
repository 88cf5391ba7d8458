"""What the web page shows of one vehicle: its telemetry folded into a JSON-ready dict.

:class:`VehicleView` watches one vehicle as ``rover monitor`` does (through a
:class:`~mavlink_bridge.clients.monitor.MonitorState`) and keeps beside it what the page
adds; :meth:`VehicleView.snapshot` is the dict the WebSocket sends. No clock, no I/O:
time is ``now``, monotonic seconds.

See docs/web.md, "How it works" (``vehicle_view.py``).
"""

from __future__ import annotations

import math
from typing import Any

from autopilot.mavlink_enums import MavModeFlag, MavState
from mavlink_bridge.clients.monitor import LINK_LOST_S, ROVER_MODE_NAMES, MonitorState, TextLine
from mavlink_bridge.wire.codec import Frame
from mavlink_bridge.wire.messages import (
    Attitude,
    DistanceSensor,
    GlobalPositionInt,
    Heartbeat,
    HomePosition,
    MissionItemReached,
    Statustext,
    SystemTime,
    VfrHud,
)

__all__ = ["LOG_LINES", "MODE_CHOICES", "VehicleView"]

#: STATUSTEXT lines kept for pages that connect later.
LOG_LINES = 200
#: The modes the page offers (ArduRover's numbers), in the order shown.
MODE_CHOICES: tuple[tuple[int, str], ...] = (
    (0, "MANUAL"),
    (4, "HOLD"),
    (10, "AUTO"),
    (15, "GUIDED"),
    (11, "RTL"),
    (12, "SMART_RTL"),
    (5, "LOITER"),
    (3, "STEERING"),
    (1, "ACRO"),
)
_DEG_E7 = 1e7
_AUTOPILOT_COMPONENT = 1
_ARMED = MavModeFlag.SAFETY_ARMED
_CUSTOM_MODE = MavModeFlag.CUSTOM_MODE_ENABLED
_MAV_STATE_CRITICAL = MavState.CRITICAL
_MAV_STATE_EMERGENCY = MavState.EMERGENCY
_FIX_NAMES = ("no GPS", "no fix", "2D", "3D", "DGPS", "RTK float", "RTK fixed", "static", "PPP")
_SEVERITY_NAMES = ("EMERG", "ALERT", "CRIT", "ERROR", "WARN", "NOTICE", "INFO", "DEBUG")
_MISSION_STATES = {
    0: "unknown",
    1: "no mission",
    2: "not started",
    3: "active",
    4: "paused",
    5: "complete",
}
_LABEL_WIDTH = 11
_SONAR_SECTORS = 8
#: A sonar not heard for this long is left off the radar (ArduPilot drops it at 0.5 s).
SONAR_STALE_S = 1.5
#: The messages that change none of the monitor's lines the page shows (vehicle, GPS,
#: estimator, battery, waypoint): those lines are worded again only after another came.
_LINES_UNCHANGED = (GlobalPositionInt, DistanceSensor, SystemTime, Attitude, VfrHud)
_PAGE_LINES = ("vehicle", "gps", "estimator", "battery", "waypoint")


def _finite_or_none(value: float) -> float | None:
    return value if math.isfinite(value) else None


class VehicleView:
    """The page's view of one vehicle (``sysid``, or the first one heard)."""

    def __init__(self, sysid: int | None = None) -> None:
        self.monitor = MonitorState(sysid, text_lines=LOG_LINES)
        self._position_s: float | None = None
        self._yaw_deg: float | None = None
        self._home: HomePosition | None = None
        self._reached: int | None = None
        self._system_time: SystemTime | None = None
        self._system_time_s: float | None = None
        self._sonar: dict[int, tuple[DistanceSensor, float]] = {}
        self._lines: dict[str, str] | None = None  # None: to be worded again
        self.text_id = 0  # the number of the latest log line (0: none yet)
        self.frames = 0

    @property
    def sysid(self) -> int | None:
        return self.monitor.sysid

    @property
    def heartbeat(self) -> Heartbeat | None:
        return self.monitor.heartbeat

    @property
    def texts(self) -> tuple[TextLine, ...]:
        return self.monitor.texts

    def home(self) -> tuple[float, float, float] | None:
        """Home as (lat deg, lon deg, alt m AMSL), once HOME_POSITION came."""
        h = self._home
        if h is None:
            return None
        return h.latitude / _DEG_E7, h.longitude / _DEG_E7, h.altitude / 1000

    def connected(self, now: float) -> bool:
        heard_s = self.monitor.heartbeat_s
        return heard_s is not None and now - heard_s < LINK_LOST_S

    # -- in ---------------------------------------------------------------------------

    def receive(self, frame: Frame, now: float) -> None:
        self.monitor.receive(frame, now)
        if frame.src_system != self.monitor.sysid or frame.src_component != _AUTOPILOT_COMPONENT:
            return
        self.frames += 1
        message = frame.message
        if not isinstance(message, _LINES_UNCHANGED):
            self._lines = None
        if isinstance(message, GlobalPositionInt):
            if self.monitor.position is message:  # taken: it is a position
                self._position_s = now
        elif isinstance(message, Attitude):
            if math.isfinite(message.yaw):
                self._yaw_deg = math.degrees(message.yaw) % 360
        elif isinstance(message, HomePosition):
            self._home = message
        elif isinstance(message, MissionItemReached):
            self._reached = message.seq
        elif isinstance(message, SystemTime):
            self._system_time = message
            self._system_time_s = now
        elif isinstance(message, DistanceSensor) and 0 <= message.orientation < _SONAR_SECTORS:
            self._sonar[message.orientation] = (message, now)  # the ring: 0°, 45° … 315°
        elif isinstance(message, Statustext):
            texts = self.monitor.texts
            self.text_id = texts[-1].number if texts else 0

    # -- out --------------------------------------------------------------------------

    def texts_after(self, text_id: int) -> list[dict[str, Any]]:
        """The log lines numbered above ``text_id``, oldest first."""
        if text_id >= self.text_id:
            return []
        return [
            {
                "id": t.number,
                "severity": t.severity,
                "level": _SEVERITY_NAMES[t.severity] if 0 <= t.severity < 8 else str(t.severity),
                "text": t.text,
            }
            for t in self.monitor.texts
            if t.number > text_id
        ]

    def _monitor_lines(self, now: float) -> dict[str, str]:
        """The monitor's lines the page shows, by label; worded again only when a
        message that can change them came (none of them depends on ``now``)."""
        lines = self._lines
        if lines is None:
            lines = {}
            for line in self.monitor.render(now):
                label, text = line[:_LABEL_WIDTH].strip().lower(), line[_LABEL_WIDTH:].strip()
                if label in _PAGE_LINES and text:
                    lines[label] = text
            self._lines = lines
        return lines

    def snapshot(self, now: float) -> dict[str, Any]:
        """The page's state at ``now`` (see the module doc)."""
        monitor = self.monitor
        hb = monitor.heartbeat
        heard_s = monitor.heartbeat_s
        age_s = None if heard_s is None else max(0.0, now - heard_s)
        lines = self._monitor_lines(now)
        state: dict[str, Any] = {
            "sysid": self.monitor.sysid,
            "connected": self.connected(now),
            "heartbeat_age_s": None if age_s is None else round(age_s, 2),
            "vehicle": lines.get("vehicle"),
            "gps_text": lines.get("gps"),
            "estimator_text": lines.get("estimator"),
            "battery_text": lines.get("battery"),
            "waypoint_text": lines.get("waypoint"),
        }
        if hb is not None:
            custom = bool(hb.base_mode & _CUSTOM_MODE)
            number = hb.custom_mode if custom else None
            state.update(
                mode=ROVER_MODE_NAMES.get(hb.custom_mode, f"mode {hb.custom_mode}")
                if custom and hb.autopilot == 3
                else (f"mode {hb.custom_mode}" if custom else None),
                mode_number=number,
                armed=bool(hb.base_mode & _ARMED),
                system_status=hb.system_status,
                failsafe=hb.system_status in (_MAV_STATE_CRITICAL, _MAV_STATE_EMERGENCY),
            )
        p = monitor.position
        if p is not None and not (p.lat == 0 and p.lon == 0):
            heading = self._yaw_deg
            if heading is None and p.hdg != 65535:
                heading = p.hdg / 100
            state["position"] = {
                "lat": p.lat / _DEG_E7,
                "lon": p.lon / _DEG_E7,
                "alt_rel_m": p.relative_alt / 1000,
                "heading_deg": None if heading is None else round(heading, 1),
                "time_boot_ms": p.time_boot_ms,
                "age_s": None if self._position_s is None else round(now - self._position_s, 3),
            }
        home = self.home()
        if home is not None:
            state["home"] = {"lat": home[0], "lon": home[1], "alt_m": home[2]}
        if p is not None:  # the ground speed, from the position's velocity (10 Hz)
            state["speed_mps"] = round(math.hypot(p.vx, p.vy) / 100, 2)
        elif monitor.hud is not None:
            state["speed_mps"] = _finite_or_none(round(monitor.hud.groundspeed, 2))
        gps = monitor.gps
        if gps is not None:
            state["gps"] = {
                "fix_type": gps.fix_type,
                "fix": _FIX_NAMES[gps.fix_type] if gps.fix_type < len(_FIX_NAMES) else "?",
                "satellites": None if gps.satellites_visible == 255 else gps.satellites_visible,
                "hdop": None if gps.eph == 65535 else gps.eph / 100,
            }
        if monitor.ekf is not None:
            state["ekf_flags"] = monitor.ekf.flags
        m = monitor.mission
        if m is not None:
            state["mission"] = {
                "seq": m.seq,
                "total": m.total,
                "state": _MISSION_STATES.get(m.mission_state, str(m.mission_state)),
            }
        if self._reached is not None:
            state["reached"] = self._reached
        nav = monitor.nav
        if nav is not None:
            state["nav"] = {
                "wp_dist_m": nav.wp_dist,
                "xtrack_m": _finite_or_none(round(nav.xtrack_error, 2)),
            }
        sonar = []
        for orientation, (reading, heard_s) in sorted(self._sonar.items()):
            if now - heard_s > SONAR_STALE_S:
                continue
            clear = reading.current_distance > reading.max_distance  # max + 1: no echo
            sonar.append(
                {
                    "orientation": orientation,
                    "distance_m": None if clear else reading.current_distance / 100,
                    "max_m": reading.max_distance / 100,
                }
            )
        if sonar:
            state["sonar"] = sonar
        st = self._system_time
        if st is not None and self._system_time_s is not None:
            state["system_time"] = {
                "unix_us": st.time_unix_usec,
                "boot_ms": st.time_boot_ms,
                "age_s": round(now - self._system_time_s, 3),
            }
        return state
