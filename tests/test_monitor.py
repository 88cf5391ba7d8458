"""The monitor's view model: frames built through the codec in, lines of text out.

Time is only the ``now`` passed in. pymavlink serves as the independent reference for
mode names, sensor orientations and severities.
"""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
from conftest import wire_frame
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from mavlink_bridge.clients.monitor import (
    LINK_LOST_S,
    ROVER_MODE_NAMES,
    SONAR_LABELS,
    STATUSTEXT_LINES,
    MonitorState,
)
from mavlink_bridge.wire.messages import (
    BatteryStatus,
    DistanceSensor,
    EkfStatusReport,
    GlobalPositionInt,
    GpsRawInt,
    Heartbeat,
    Message,
    MissionCurrent,
    NavControllerOutput,
    Statustext,
    SysStatus,
    VfrHud,
)


def heartbeat(custom_mode: int = 10, base_mode: int = 1 | 8, **fields: int) -> Heartbeat:
    values = {"type": 10, "autopilot": 3, "system_status": 4, "mavlink_version": 3, **fields}
    return Heartbeat(base_mode=base_mode, custom_mode=custom_mode, **values)


def sys_status(voltage_mv: int = 12400, remaining: int = 85) -> SysStatus:
    return SysStatus(
        onboard_control_sensors_present=0,
        onboard_control_sensors_enabled=0,
        onboard_control_sensors_health=0,
        load=0,
        voltage_battery=voltage_mv,
        current_battery=-1,
        battery_remaining=remaining,
        drop_rate_comm=0,
        errors_comm=0,
        errors_count1=0,
        errors_count2=0,
        errors_count3=0,
        errors_count4=0,
    )


def battery(cells_mv: tuple[int, ...], remaining: int = 60, battery_id: int = 0) -> BatteryStatus:
    voltages = cells_mv + (65535,) * (10 - len(cells_mv))
    return BatteryStatus(
        id=battery_id,
        battery_function=0,
        type=0,
        temperature=32767,
        voltages=voltages,
        current_battery=-1,
        current_consumed=-1,
        energy_consumed=-1,
        battery_remaining=remaining,
    )


def position(
    lat_e7: int = 473977418, lon_e7: int = 85455938, rel_mm: int = 1234
) -> GlobalPositionInt:
    return GlobalPositionInt(
        time_boot_ms=0, lat=lat_e7, lon=lon_e7, alt=0, relative_alt=rel_mm, vx=0, vy=0, vz=0, hdg=0
    )


def gps(fix: int = 3, sats: int = 12, eph: int = 80) -> GpsRawInt:
    return GpsRawInt(
        time_usec=0,
        fix_type=fix,
        lat=0,
        lon=0,
        alt=0,
        eph=eph,
        epv=65535,
        vel=0,
        cog=0,
        satellites_visible=sats,
    )


def ekf(flags: int = 1 | 2 | 4 | 8 | 16 | 32, **variances: float) -> EkfStatusReport:
    values = {
        "velocity_variance": 0.1,
        "pos_horiz_variance": 0.1,
        "pos_vert_variance": 0.1,
        "compass_variance": 0.0,
        "terrain_alt_variance": 0.0,
        **variances,
    }
    return EkfStatusReport(flags=flags, **values)


def sonar(orientation: int, cm: int, max_cm: int = 700) -> DistanceSensor:
    return DistanceSensor(
        time_boot_ms=0,
        min_distance=20,
        max_distance=max_cm,
        current_distance=cm,
        type=1,
        id=orientation,
        orientation=orientation,
        covariance=255,
    )


def nav(wp_dist_m: int = 45) -> NavControllerOutput:
    return NavControllerOutput(
        nav_roll=0.0,
        nav_pitch=0.0,
        nav_bearing=90,
        target_bearing=90,
        wp_dist=wp_dist_m,
        alt_error=0.0,
        aspd_error=0.0,
        xtrack_error=0.5,
    )


def hud(speed_mps: float = 1.75, heading_deg: int = 123) -> VfrHud:
    return VfrHud(
        airspeed=0.0, groundspeed=speed_mps, heading=heading_deg, throttle=40, alt=0.0, climb=0.0
    )


def watched(*messages: Message, now: float = 0.0) -> MonitorState:
    """A monitor that has heard a heartbeat and then ``messages``, all from system 1."""
    state = MonitorState()
    state.receive(wire_frame(heartbeat(), 1, 1), now)
    for message in messages:
        state.receive(wire_frame(message, 1, 1), now)
    return state


def field(state: MonitorState, label: str, now: float = 0.0) -> str:
    """The text of the line labelled ``label``."""
    for line in state.render(now):
        if line.startswith(label + " "):
            return line[len(label) :].strip()
    raise AssertionError(f"no line {label!r} in {state.render(now)}")


# ---------------------------------------------------------------------------------------
# The whole view


def test_nothing_received_shows_dashes() -> None:
    assert MonitorState().render(0.0) == [
        "Vehicle    — (waiting for a vehicle heartbeat)",
        "Link       —",
        "Mode       —",
        "Armed      —",
        "Position   —",
        "GPS        —",
        "Estimator  —",
        "Battery    —",
        "Waypoint   —",
        "Speed      —",
        "Sonar      Front —   Front-right —   Right —   Back-right —",
        "           Back —   Back-left —   Left —   Front-left —",
        "Messages   —",
    ]


def test_golden_view_of_a_rover_on_a_mission() -> None:
    state = watched(
        heartbeat(custom_mode=10, base_mode=1 | 8 | 128),
        position(),
        gps(),
        ekf(),
        sys_status(),
        MissionCurrent(seq=3, total=12),
        nav(45),
        hud(),
        sonar(0, 120),
        sonar(2, 701),
        Statustext(severity=6, text="Mission: 3 WP"),
        now=10.0,
    )
    assert state.render(11.0) == [
        "Vehicle    system 1 (ground rover, ArduPilot)",
        "Link       OK",
        "Mode       AUTO",
        "Armed      ARMED",
        "Position   47.3977418, 8.5455938, rel alt 1.2 m",
        "GPS        3D fix, 12 satellites, HDOP 0.80",
        "Estimator  OK",
        "Battery    12.40 V, 85 %",
        "Waypoint   3 / 12, 45 m to go",
        "Speed      1.75 m/s, heading 123°",
        "Sonar      Front 1.20 m   Front-right —   Right clear   Back-right —",
        "           Back —   Back-left —   Left —   Front-left —",
        "Messages",
        "  [INFO] Mission: 3 WP",
    ]


# ---------------------------------------------------------------------------------------
# Link


def test_link_lost_after_three_seconds_without_heartbeat_and_back() -> None:
    state = MonitorState()
    state.receive(wire_frame(heartbeat(), 1, 1), 100.0)
    assert field(state, "Link", 100.0) == "OK"
    assert field(state, "Link", math.nextafter(100.0 + LINK_LOST_S, 0.0)) == "OK"
    assert field(state, "Link", 100.0 + LINK_LOST_S) == "LINK LOST — no heartbeat for 3.0 s"
    assert field(state, "Link", 104.2) == "LINK LOST — no heartbeat for 4.2 s"
    # Telemetry alone does not bring the link back: only a heartbeat does.
    state.receive(wire_frame(hud(), 1, 1), 104.5)
    assert field(state, "Link", 104.5).startswith("LINK LOST")
    state.receive(wire_frame(heartbeat(), 1, 1), 105.0)
    assert field(state, "Link", 105.0) == "OK"
    assert field(state, "Link", 107.5) == "OK"


def test_link_stays_lost_while_only_other_systems_are_heard() -> None:
    state = MonitorState()
    state.receive(wire_frame(heartbeat(), 1, 1), 0.0)
    state.receive(wire_frame(heartbeat(), 2, 1), 5.0)
    assert field(state, "Link", 5.0) == "LINK LOST — no heartbeat for 5.0 s"
    assert state.sysid == 1


# ---------------------------------------------------------------------------------------
# Choosing the vehicle


def test_the_first_vehicle_heartbeat_from_component_1_chooses_the_vehicle() -> None:
    state = MonitorState()
    state.receive(wire_frame(heartbeat(type=6, autopilot=8), 255, 190), 0.0)  # GCS
    state.receive(wire_frame(heartbeat(type=18, autopilot=8), 7, 191), 0.0)
    state.receive(wire_frame(heartbeat(autopilot=8), 4, 1), 0.0)  # INVALID
    state.receive(wire_frame(heartbeat(), 3, 154), 0.0)  # not component 1
    state.receive(wire_frame(hud(), 2, 1), 0.0)  # telemetry before any heartbeat
    assert state.sysid is None
    assert state.ignored == 5
    state.receive(wire_frame(heartbeat(custom_mode=4), 2, 1), 0.0)
    state.receive(wire_frame(heartbeat(custom_mode=15), 3, 1), 0.0)  # a second vehicle
    assert state.sysid == 2
    assert field(state, "Mode") == "HOLD"
    assert field(state, "Vehicle") == "system 2 (ground rover, ArduPilot)"


def test_a_chosen_sysid_is_watched_from_its_first_frame() -> None:
    state = MonitorState(sysid=5)
    state.receive(wire_frame(heartbeat(custom_mode=4), 1, 1), 0.0)
    state.receive(wire_frame(hud(2.5), 5, 1), 0.0)
    assert field(state, "Speed") == "2.50 m/s, heading 123°"
    assert field(state, "Vehicle") == "system 5"
    assert field(state, "Mode") == "—"
    state.receive(wire_frame(heartbeat(custom_mode=11), 5, 1), 0.0)
    assert field(state, "Mode") == "RTL"
    with pytest.raises(ValueError):
        MonitorState(sysid=0)


def test_a_gcs_heartbeat_under_the_vehicles_sysid_is_not_the_vehicle() -> None:
    state = watched()
    state.receive(wire_frame(heartbeat(type=6, autopilot=8, base_mode=0), 1, 1), 2.0)
    assert field(state, "Link", 3.5) == "LINK LOST — no heartbeat for 3.5 s"
    assert field(state, "Mode") == "AUTO"
    assert state.dropped == 1


# ---------------------------------------------------------------------------------------
# Fields


def test_mode_names_are_ardurovers() -> None:
    for number, name in mavutil.mode_mapping_rover.items():
        assert ROVER_MODE_NAMES[number] == name
        assert field(watched(heartbeat(custom_mode=number)), "Mode") == name
    assert set(ROVER_MODE_NAMES) == set(mavutil.mode_mapping_rover)


def test_unknown_mode_is_shown_as_its_number() -> None:
    assert field(watched(heartbeat(custom_mode=42)), "Mode") == "mode 42"
    # PX4 encodes custom_mode differently: never an ArduRover name.
    assert field(watched(heartbeat(custom_mode=4, autopilot=12)), "Mode") == "mode 4"
    assert field(watched(heartbeat(base_mode=0)), "Mode") == "— (no custom mode; base_mode 0)"


def test_armed() -> None:
    assert field(watched(heartbeat(base_mode=1)), "Armed") == "disarmed"
    assert field(watched(heartbeat(base_mode=1 | 128)), "Armed") == "ARMED"


def test_position() -> None:
    south = position(-337000000, 1511000000, -2500)
    assert field(watched(south), "Position") == "-33.7000000, 151.1000000, rel alt -2.5 m"
    assert field(watched(position(0, 0)), "Position") == "— (no position: 0, 0)"


def test_gps_fix_types_and_unknowns() -> None:
    names = ["no GPS", "no fix", "2D fix", "3D fix", "DGPS", "RTK float", "RTK fixed", "static"]
    for fix_type, name in enumerate(names):
        assert mav.enums["GPS_FIX_TYPE"][fix_type].name.startswith("GPS_FIX_TYPE_")
        assert field(watched(gps(fix=fix_type)), "GPS").startswith(name + ",")
    assert field(watched(gps(fix=6, sats=255, eph=65535)), "GPS") == (
        "RTK fixed, — satellites, HDOP —"
    )
    assert field(watched(gps(fix=9)), "GPS").startswith("fix type 9,")


@pytest.mark.parametrize(
    ("report", "shown"),
    [
        (ekf(), "OK"),
        (ekf(velocity_variance=0.62), "WARN: velocity variance 0.62"),
        (
            ekf(pos_horiz_variance=1.2, compass_variance=0.5),
            "BAD: position variance 1.20, compass variance 0.50",
        ),
        (ekf(flags=1 | 2), "BAD: no horizontal position"),
        (
            ekf(flags=1024),
            "BAD: not initialised, no attitude, no horizontal velocity, no horizontal position",
        ),
        (ekf(flags=1 | 2 | 16 | 32768), "BAD: GPS glitch"),
    ],
)
def test_estimator_health(report: EkfStatusReport, shown: str) -> None:
    assert field(watched(report), "Estimator") == shown


def test_battery_from_sys_status_and_battery_status() -> None:
    assert field(watched(sys_status(11100, 40)), "Battery") == "11.10 V, 40 %"
    assert field(watched(sys_status(65535, -1)), "Battery") == "— V, — %"
    # BATTERY_STATUS: the sum of the cells; the latest report wins.
    state = watched(sys_status(), battery((4100, 4050, 4000), 55))
    assert field(state, "Battery") == "12.15 V, 55 %"
    state.receive(wire_frame(battery((3000,), 10, battery_id=1), 1, 1), 0.0)  # a second battery
    assert field(state, "Battery") == "12.15 V, 55 %"
    state.receive(wire_frame(sys_status(12000, 50), 1, 1), 0.0)
    assert field(state, "Battery") == "12.00 V, 50 %"


def test_waypoint_seq_total_and_distance() -> None:
    assert field(watched(MissionCurrent(seq=3, total=12), nav(45)), "Waypoint") == (
        "3 / 12, 45 m to go"
    )
    assert field(watched(MissionCurrent(seq=2)), "Waypoint") == "2, — to go"
    assert field(watched(nav(7)), "Waypoint") == "—, 7 m to go"


def test_speed() -> None:
    assert field(watched(hud(0.0, 359)), "Speed") == "0.00 m/s, heading 359°"


def test_sonar_labels_follow_orientation_clockwise_from_forward() -> None:
    for orientation in range(8):
        name = mav.enums["MAV_SENSOR_ORIENTATION"][orientation].name
        yaw = 0 if orientation == 0 else int(name.removeprefix("MAV_SENSOR_ROTATION_YAW_"))
        assert yaw == 45 * orientation
    assert SONAR_LABELS[2] == "Right"  # YAW_90, as ArduPilot and QGC read it
    state = watched(*(sonar(o, 100 + 10 * o) for o in range(8)))
    lines = state.render(0.0)
    sonar_text = lines[10] + lines[11]
    for orientation, label in enumerate(SONAR_LABELS):
        assert f"{label} {(100 + 10 * orientation) / 100:.2f} m" in sonar_text
    # The latest reading per orientation is kept; max + 1 means no echo.
    state.receive(wire_frame(sonar(2, 701), 1, 1), 0.0)
    assert "Right clear" in state.render(0.0)[10]


def test_statustexts_keep_the_last_few_with_severity() -> None:
    state = watched()
    for i in range(STATUSTEXT_LINES + 2):
        state.receive(wire_frame(Statustext(severity=i % 8, text=f"text {i}"), 1, 1), 0.0)
    lines = state.render(0.0)
    start = lines.index("Messages")
    assert lines[start + 1 :] == [
        "  [CRITICAL] text 2",
        "  [ERROR] text 3",
        "  [WARNING] text 4",
        "  [NOTICE] text 5",
        "  [INFO] text 6",
    ]
    for severity in range(8):
        name = mav.enums["MAV_SEVERITY"][severity].name.removeprefix("MAV_SEVERITY_")
        one = watched(Statustext(severity=severity, text="x"))
        assert one.render(0.0)[-1] == f"  [{name}] x"
    assert watched(Statustext(severity=9, text="x")).render(0.0)[-1] == "  [severity 9] x"


def test_statustext_chunks_are_joined_and_escapes_neutralised() -> None:
    state = watched(
        Statustext(severity=4, text="A" * 50, id=7, chunk_seq=0),
        Statustext(severity=4, text="tail", id=7, chunk_seq=1),
        Statustext(severity=2, text="\x1b[2Jgone", id=0),
    )
    lines = state.render(0.0)
    assert lines[-2] == "  [WARNING] " + "A" * 50 + "tail"
    assert lines[-1] == "  [CRITICAL] ?[2Jgone"
    assert all("\x1b" not in line for line in lines)


# ---------------------------------------------------------------------------------------
# Bad input


@pytest.mark.parametrize(
    "bad",
    [
        hud(math.nan),
        hud(-1.0),
        position(950000000, 0),
        position(0, -1810000000),
        ekf(velocity_variance=math.nan),
        ekf(compass_variance=-0.1),
        replace(nav(), xtrack_error=math.inf),
        sonar(25, 100),  # pointing down: not in the ring
    ],
)
def test_bad_values_are_dropped_and_counted(bad: Message) -> None:
    state = watched()
    before = state.render(0.0)
    state.receive(wire_frame(bad, 1, 1), 0.0)
    assert state.dropped == 1
    assert state.render(0.0) == before


def test_a_field_keeps_its_last_good_value() -> None:
    state = watched(hud(1.5))
    state.receive(wire_frame(hud(math.nan), 1, 1), 0.0)
    assert field(state, "Speed") == "1.50 m/s, heading 123°"
