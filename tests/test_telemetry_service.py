"""Tests of the telemetry: the scheduler's rates per link and requests
(``telemetry_service``), the encoders' fields and clamping (``telemetry_messages``), the
snapshot builder (``telemetry_snapshot``).

Golden message sequences in simulated time: ``now`` steps at 50 Hz (the control rate)
or jumps; nothing sleeps or reads a clock. Expected field values are written out by
hand from the snapshot (degE7, mm, cm/s, cdeg), not computed with the module's own
functions, and encoded frames are read back by pymavlink as a ground station reads
them. pymavlink is also the reference for the enum values.
"""

from __future__ import annotations

import dataclasses
import math
from collections import Counter
from typing import Any

import numpy as np
import pytest
from conftest import frame
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mav

from autopilot.estimator import EstimatorHealth
from autopilot.geodesy import GeoPoint
from autopilot.messages import (
    BatterySample,
    GpsFixType,
    GpsSample,
    ImuSample,
    RangeSample,
    ThrottleSteeringCommand,
    WheelCommand,
)
from autopilot.modes import ManualInput
from autopilot.sonar_ring import SonarMount, default_ring
from mavlink_bridge.services.service import Outgoing, Service
from mavlink_bridge.services.telemetry_messages import (
    CAPABILITIES,
    Identity,
    custom_version,
    distance_sensors_for,
    flight_sw_version,
    obstacle_distance_for,
    sys_status_sensor_bits,
)
from mavlink_bridge.services.telemetry_service import (
    DEFAULT_RATES_HZ,
    STREAM_GROUPS,
    TelemetryService,
)
from mavlink_bridge.services.telemetry_snapshot import (
    SENSOR_ABSENT,
    SENSOR_OK,
    EkfSnapshot,
    MissionProgress,
    NavSnapshot,
    SensorHealth,
    SensorState,
    SnapshotBuilder,
    SonarReading,
    TelemetrySnapshot,
    ekf_snapshot,
)
from mavlink_bridge.wire.codec import Codec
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
    Statustext,
    SysStatus,
    SystemTime,
    Timesync,
    VfrHud,
    Vibration,
)

QGC = "udp:qgc"
MAVSDK = "udp:mavsdk"
RADIO = "serial:radio"
LINKS = (QGC, MAVSDK, RADIO)
STEP_S = 1.0 / 50.0
FLT_MAX = float(np.finfo(np.float32).max)

IDENTITY = Identity(
    capabilities=CAPABILITIES,
    flight_sw_version=flight_sw_version(4, 5, 7),
    flight_custom_version=custom_version("52aafa0d"),
    board_version=0,
    vendor_id=0x1209,
    product_id=0x5740,
    uid=0x1234_5678_9ABC_DEF0,
)

ALL_SENSORS = SensorHealth(
    gyro=SENSOR_OK,
    accel=SENSOR_OK,
    mag=SENSOR_OK,
    gps=SENSOR_OK,
    ahrs=SENSOR_OK,
    battery=SENSOR_OK,
    proximity=SENSOR_ABSENT,
    prearm_ok=True,
)

HOME = GeoPoint(lat_deg=47.397742, lon_deg=8.545594, alt_m=487.25)

BASE = TelemetrySnapshot(
    time_boot_s=12.345,
    lat_deg=47.3977419,
    lon_deg=8.5455938,
    alt_amsl_m=488.5,
    relative_alt_m=1.25,
    position_valid=True,
    n_m=10.0,
    e_m=-5.0,
    d_m=-1.25,
    vn_mps=1.5,
    ve_mps=-0.25,
    vd_mps=0.05,
    yaw_rad=-0.5,
    yaw_rate_radps=0.1,
    ground_speed_mps=1.52,
    throttle_pct=-35.4,
    gps=GpsSample(
        time_s=12.3,
        fix_type=GpsFixType.FIX_3D,
        lat_deg=47.3977420,
        lon_deg=8.5455940,
        alt_m=488.6,
        vel_n_mps=1.5,
        vel_e_mps=-0.25,
        hdop=0.8,
        satellites=12,
    ),
    home=HOME,
    battery=BatterySample(
        time_s=12.3, voltage_v=12.345, current_a=3.217, consumed_mah=523.6, remaining_pct=71.6
    ),
    sensors=ALL_SENSORS,
    nav=NavSnapshot(
        nav_bearing_rad=math.radians(90.4),
        target_bearing_rad=math.radians(-10.0),
        wp_dist_m=123.6,
        xtrack_m=-0.75,
        speed_error_mps=0.2,
        target=GeoPoint(lat_deg=47.3987654, lon_deg=8.5467891, alt_m=488.0),
    ),
    mission=MissionProgress(seq=3, total=7, mission_state=3, mission_mode=1),
    ekf=EkfSnapshot(flags=63, velocity_ratio=0.1, pos_horiz_ratio=0.2, compass_ratio=0.3),
    armed=True,
    imu=ImuSample(
        time_s=12.34,
        gyro_x_radps=0.001,
        gyro_y_radps=-0.002,
        gyro_z_radps=0.1,
        accel_x_mps2=0.5,
        accel_y_mps2=-0.15,
        accel_z_mps2=-9.80665,
        mag_x_ga=0.21,
        mag_y_ga=-0.03,
        mag_z_ga=0.47,
    ),
    setpoint=WheelCommand(time_s=12.34, left_norm=0.25, right_norm=-0.5),
)

STREAMED = [
    "RAW_IMU",
    "SYS_STATUS",
    "POWER_STATUS",
    "MEMINFO",
    "MISSION_CURRENT",
    "GPS_RAW_INT",
    "NAV_CONTROLLER_OUTPUT",
    "POSITION_TARGET_GLOBAL_INT",
    "GLOBAL_POSITION_INT",
    "LOCAL_POSITION_NED",
    "RC_CHANNELS_SCALED",
    "SERVO_OUTPUT_RAW",
    "RC_CHANNELS",
    "ATTITUDE",
    "AHRS2",
    "VFR_HUD",
    "AHRS",
    "SYSTEM_TIME",
    "BATTERY_STATUS",
    "EKF_STATUS_REPORT",
    "VIBRATION",
]
"""What BASE streams, in sending order (ArduPilot Rover's groups: RAW_SENSORS,
EXTENDED_STATUS, POSITION, RAW_CONTROLLER, RC_CHANNELS, EXTRA1, EXTRA2, EXTRA3); it has
no sonar ring (no SONAR_NAMES) and no simulator's truth (no SIMSTATE)."""
NAMES = set(STREAMED) | {"HOME_POSITION"}  # home: not yet in the first cycle of BASE
SONAR_NAMES = {"DISTANCE_SENSOR", "OBSTACLE_DISTANCE"}
TRUTH_NAMES = {"SIMSTATE"}
ON_REQUEST_NAMES = {"EXTENDED_SYS_STATE", "SIM_STATE"}
"""Streamable, off by default (ArduPilot: -1 to GET_MESSAGE_INTERVAL)."""

# Over 10 s, by hand: every stream at ArduPilot's 1 Hz; the first home is a broadcast, so
# the link's own copies of it are 9.
DEFAULT_COUNTS_10S = {**{name: 10 for name in NAMES}, "HOME_POSITION": 9}


def snap(t: float = BASE.time_boot_s, **changes: Any) -> TelemetrySnapshot:
    return dataclasses.replace(BASE, time_boot_s=t, **changes)


def make(
    links: tuple[str, ...] = LINKS, now: float = 0.0, snapshot: TelemetrySnapshot | None = BASE
) -> TelemetryService:
    service = TelemetryService(IDENTITY, now)
    for link in links:
        service.add_link(link, now)
    if snapshot is not None:
        service.update(snapshot, now)
    return service


def received(out: list[Outgoing], link: str) -> list[Message]:
    """What ``link`` gets: copies addressed to it and broadcasts."""
    return [o.message for o in out if o.to in (link, None)]


def run(
    service: TelemetryService,
    start: float,
    seconds: float,
    snapshot: TelemetrySnapshot | None = BASE,
) -> list[tuple[float, list[Outgoing]]]:
    """Step ``now`` at 50 Hz over [start, start + seconds), updating and sending each step."""
    steps = []
    for k in range(round(seconds / STEP_S)):
        now = start + k * STEP_S
        if snapshot is not None:
            service.update(dataclasses.replace(snapshot, time_boot_s=now), now)
        steps.append((now, service.messages_to_send(now)))
    return steps


def counts(steps: list[tuple[float, list[Outgoing]]], link: str) -> Counter[str]:
    """What ``link`` is sent as its own copies (broadcasts, such as a new home, apart)."""
    return Counter(o.message.NAME for _, out in steps for o in out if o.to == link)


def rds(stream_id: int, rate_hz: int, start_stop: int = 1, target: int = 1) -> RequestDataStream:
    return RequestDataStream(
        target_system=target,
        target_component=0,
        req_stream_id=stream_id,
        req_message_rate=rate_hz,
        start_stop=start_stop,
    )


def test_is_a_service() -> None:
    service: Service = TelemetryService(IDENTITY, 0.0)
    assert service.next_deadline() is None
    assert service.messages_to_send(0.0) == []


def test_enum_values_are_pymavlinks() -> None:
    assert CAPABILITIES == (
        mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        | mav.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
        | mav.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
        | mav.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
        | mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT
        | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
        | mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
        | mav.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
        | mav.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
        | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
        | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
        | mav.MAV_PROTOCOL_CAPABILITY_FTP
    )
    assert not CAPABILITIES & mav.MAV_PROTOCOL_CAPABILITY_COMPASS_CALIBRATION
    assert set(STREAM_GROUPS) == {
        mav.MAV_DATA_STREAM_ALL,
        mav.MAV_DATA_STREAM_RAW_SENSORS,
        mav.MAV_DATA_STREAM_EXTENDED_STATUS,
        mav.MAV_DATA_STREAM_RC_CHANNELS,
        mav.MAV_DATA_STREAM_RAW_CONTROLLER,
        mav.MAV_DATA_STREAM_POSITION,
        mav.MAV_DATA_STREAM_EXTRA1,
        mav.MAV_DATA_STREAM_EXTRA2,
        mav.MAV_DATA_STREAM_EXTRA3,
    }
    assert {mav.mavlink_map[i].msgname for i in DEFAULT_RATES_HZ} == (
        NAMES | SONAR_NAMES | TRUTH_NAMES | ON_REQUEST_NAMES
    )


# -- Rates --------------------------------------------------------------------------------


def test_default_rates_on_every_link_over_ten_seconds() -> None:
    service = make(snapshot=None)
    steps = run(service, 0.0, 10.0)
    for link in LINKS:
        assert counts(steps, link) == DEFAULT_COUNTS_10S
    # Streamed copies are addressed per link; only the first home is a broadcast.
    assert [o.message.NAME for _, out in steps for o in out if o.to is None] == ["HOME_POSITION"]
    assert service.stats.sent == 3 * sum(DEFAULT_COUNTS_10S.values())
    assert service.stats.broadcasts == 1


def test_a_caller_stepping_on_the_grid_sends_exactly_on_it() -> None:
    # k * 0.02 and n * 0.2 differ in the last bit for some k: never a step late for that.
    service = make(snapshot=None)
    for link in LINKS:
        assert service.set_message_interval(Attitude.MSG_ID, 100_000, link) == 0
        assert service.set_message_interval(VfrHud.MSG_ID, 250_000, link) == 0
        assert service.set_message_interval(GlobalPositionInt.MSG_ID, 200_000, link) == 0
    steps = run(service, 0.0, 10.0)
    sent_at = {
        name: [k for k, (_, out) in enumerate(steps) if name in {o.message.NAME for o in out}]
        for name in ("ATTITUDE", "GLOBAL_POSITION_INT", "VFR_HUD", "SYS_STATUS")
    }
    assert sent_at == {
        "ATTITUDE": list(range(0, 500, 5)),
        "GLOBAL_POSITION_INT": list(range(0, 500, 10)),
        "VFR_HUD": [math.ceil(i * 12.5) for i in range(40)],  # 0.25 s: steps 0, 13, 25, 38 ...
        "SYS_STATUS": list(range(0, 500, 50)),
    }


def test_first_step_sends_everything_once_in_table_order() -> None:
    service = make(links=(QGC,), snapshot=None)
    service.update(snap(t=0.0, home=None), 0.0)
    out = service.messages_to_send(0.0)
    assert [o.to for o in out] == [QGC] * len(STREAMED)
    assert [o.message.NAME for o in out] == STREAMED


def test_the_same_record_is_shared_by_every_link() -> None:
    service = make()
    out = service.messages_to_send(0.0)
    by_name: dict[str, list[Message]] = {}
    for o in out:
        if o.to is not None:
            by_name.setdefault(o.message.NAME, []).append(o.message)
    assert set(by_name) == NAMES - {"HOME_POSITION"}
    assert [o.message.NAME for o in out if o.to is None] == ["HOME_POSITION"]  # once, to all
    for messages in by_name.values():
        assert len(messages) == 3
        assert messages[0] is messages[1] is messages[2]
    # Built once per snapshot: the next ATTITUDE, same snapshot, is the same record.
    first = by_name["ATTITUDE"][0]
    assert service.request_message(Attitude.MSG_ID, QGC) == 0
    assert received(service.messages_to_send(0.1), QGC)[0] is first
    service.update(snap(t=1.0), 1.0)
    (again,) = [m for m in received(service.messages_to_send(1.0), QGC) if m.NAME == "ATTITUDE"]
    assert again is not first


def test_nothing_between_grid_points_and_next_deadline_is_the_earliest() -> None:
    service = make()
    for link in LINKS:
        service.set_message_interval(Attitude.MSG_ID, 100_000, link)  # QGC-APM's EXTRA1
        service.set_message_interval(GlobalPositionInt.MSG_ID, 200_000, link)
    service.messages_to_send(0.0)
    assert service.next_deadline() == pytest.approx(0.1)  # ATTITUDE, 10 Hz
    assert service.messages_to_send(0.099) == []
    assert [m.NAME for m in received(service.messages_to_send(0.1), QGC)] == ["ATTITUDE"]
    assert service.next_deadline() == pytest.approx(0.2)
    assert sorted(m.NAME for m in received(service.messages_to_send(0.2), QGC)) == [
        "ATTITUDE",
        "GLOBAL_POSITION_INT",
    ]


def test_a_late_call_sends_each_due_message_once_and_keeps_the_grid() -> None:
    service = make()
    service.messages_to_send(0.0)
    late = service.messages_to_send(5.05)  # 5 s without a call
    for link in LINKS:
        assert Counter(m.NAME for m in received(late, link)) == {name: 1 for name in NAMES}
    assert service.messages_to_send(5.05) == []
    assert service.next_deadline() == pytest.approx(6.0)
    steps = run(service, 5.06, 0.94)  # 5.06 ... 5.98
    assert counts(steps, QGC)["SYS_STATUS"] == 0
    assert "SYS_STATUS" in {m.NAME for m in received(service.messages_to_send(6.0), QGC)}


def test_a_new_link_starts_at_the_default_rates() -> None:
    service = make(links=(QGC,))
    run(service, 0.0, 3.3)
    service.add_link(MAVSDK, 3.3)
    steps = run(service, 3.3, 10.0)
    assert counts(steps, MAVSDK) == DEFAULT_COUNTS_10S | {"HOME_POSITION": 10}
    assert service.links == (QGC, MAVSDK)


def test_adding_a_known_link_changes_nothing() -> None:
    service = make(links=(QGC,))
    service.messages_to_send(0.0)
    service.add_link(QGC, 0.05)
    assert service.messages_to_send(0.05) == []


def test_a_removed_link_gets_nothing_not_even_what_it_requested() -> None:
    service = make()
    service.messages_to_send(0.0)
    assert service.request_message(AutopilotVersion.MSG_ID, MAVSDK) == 0
    service.remove_link(MAVSDK)
    steps = run(service, 0.02, 3.0)
    assert all(o.to != MAVSDK for _, out in steps for o in out)
    assert counts(steps, QGC)["ATTITUDE"] == 3  # at 1, 2 and 3 s
    service.remove_link(QGC)
    service.remove_link(RADIO)
    service.remove_link(RADIO)  # unknown: nothing happens
    assert service.next_deadline() is None
    assert service.messages_to_send(10.0) == []


def test_a_frame_on_an_unknown_link_registers_it() -> None:
    service = make(links=(), snapshot=None)
    assert service.next_deadline() is None
    heartbeat = Heartbeat(
        type=6, autopilot=8, base_mode=0, custom_mode=0, system_status=4, mavlink_version=3
    )
    service.receive(frame(heartbeat), QGC, 2.0)
    assert service.links == (QGC,)
    assert service.next_deadline() == 2.0
    steps = run(service, 2.0, 10.0)
    assert counts(steps, QGC) == DEFAULT_COUNTS_10S
    assert service.links == (QGC,)


# -- SET_MESSAGE_INTERVAL -------------------------------------------------------------------


def test_set_message_interval_changes_only_that_link() -> None:
    service = make()
    assert service.set_message_interval(Attitude.MSG_ID, 500_000, MAVSDK) == 0
    assert service.set_message_interval(ExtendedSysState.MSG_ID, 200_000.0, MAVSDK) == 0
    assert service.set_message_interval(Attitude.MSG_ID, 100_000, MAVSDK) == 0
    assert service.interval_us(Attitude.MSG_ID, MAVSDK) == 100_000
    assert service.interval_us(Attitude.MSG_ID, QGC) == 1_000_000
    steps = run(service, 0.0, 10.0)
    assert counts(steps, MAVSDK) == DEFAULT_COUNTS_10S | {
        "ATTITUDE": 100,
        "EXTENDED_SYS_STATE": 50,
    }
    assert counts(steps, QGC) == DEFAULT_COUNTS_10S
    assert counts(steps, RADIO) == DEFAULT_COUNTS_10S


def test_interval_minus_one_stops_and_zero_restores_the_default() -> None:
    service = make()
    assert service.set_message_interval(GlobalPositionInt.MSG_ID, -1, QGC) == 0
    assert service.interval_us(GlobalPositionInt.MSG_ID, QGC) == -1
    steps = run(service, 0.0, 2.0)
    assert counts(steps, QGC)["GLOBAL_POSITION_INT"] == 0
    assert counts(steps, MAVSDK)["GLOBAL_POSITION_INT"] == 2
    assert service.set_message_interval(GlobalPositionInt.MSG_ID, 0, QGC, now=2.0) == 0
    assert service.interval_us(GlobalPositionInt.MSG_ID, QGC) == 1_000_000
    assert counts(run(service, 2.0, 2.0), QGC)["GLOBAL_POSITION_INT"] == 2
    # A message off by default goes back to off.
    assert service.set_message_interval(ExtendedSysState.MSG_ID, 100_000, QGC, now=4.0) == 0
    assert service.set_message_interval(ExtendedSysState.MSG_ID, 0, QGC, now=4.0) == 0
    assert service.interval_us(ExtendedSysState.MSG_ID, QGC) == -1
    # After REQUEST_DATA_STREAM, the default is the rate it gave the group (ArduPilot's).
    service.receive(frame(rds(6, 4)), QGC, 4.0)
    assert service.set_message_interval(GlobalPositionInt.MSG_ID, -1, QGC, now=4.0) == 0
    assert service.set_message_interval(GlobalPositionInt.MSG_ID, 0, QGC, now=4.0) == 0
    assert service.interval_us(GlobalPositionInt.MSG_ID, QGC) == 250_000
    assert service.interval_us(GlobalPositionInt.MSG_ID, MAVSDK) == 1_000_000


def test_a_changed_interval_restarts_the_stream_at_once_an_unchanged_one_does_not() -> None:
    service = make(links=(QGC,))
    service.messages_to_send(0.0)

    def sys_status_at(now: float) -> int:
        return [m.NAME for m in received(service.messages_to_send(now), QGC)].count("SYS_STATUS")

    assert service.set_message_interval(SysStatus.MSG_ID, 500_000, QGC, now=0.3) == 0
    assert sys_status_at(0.3) == 1  # at once, off the old 1 Hz grid
    assert service.set_message_interval(SysStatus.MSG_ID, 500_000, QGC, now=0.5) == 0
    assert sys_status_at(0.5) == 0  # the same rate again: the grid is kept
    assert sys_status_at(0.79) == 0
    assert sys_status_at(0.8) == 1


def test_interval_is_capped_at_fifty_hertz() -> None:
    service = make(links=(QGC,))
    assert service.set_message_interval(Attitude.MSG_ID, 1, QGC) == 0
    assert service.interval_us(Attitude.MSG_ID, QGC) == 20_000
    assert counts(run(service, 0.0, 10.0), QGC)["ATTITUDE"] == 500


@pytest.mark.parametrize(
    "message_id", [Heartbeat.MSG_ID, AutopilotVersion.MSG_ID, 253, 435, 99_999, -1]
)
def test_interval_for_a_message_we_do_not_stream_is_unsupported(message_id: int) -> None:
    service = make()
    assert service.set_message_interval(message_id, 1_000_000, QGC) == 3
    assert service.stats.refused == 1


@pytest.mark.parametrize("interval_us", [math.nan, math.inf, -math.inf, -2, -0.5, -1e9])
def test_nonsense_interval_is_denied_and_changes_nothing(interval_us: float) -> None:
    service = make(links=(QGC,))
    assert service.set_message_interval(Attitude.MSG_ID, interval_us, QGC) == 2
    assert service.interval_us(Attitude.MSG_ID, QGC) == 1_000_000
    assert service.stats.refused == 1


def test_interval_on_an_unknown_link_adds_it() -> None:
    service = make(links=(QGC,))
    assert service.set_message_interval(Attitude.MSG_ID, 500_000, MAVSDK, now=1.0) == 0
    assert service.links == (QGC, MAVSDK)
    assert counts(run(service, 1.0, 10.0), MAVSDK) == DEFAULT_COUNTS_10S | {"ATTITUDE": 20}
    # TIMESYNC is a protocol of its own, not a stream, as in ArduPilot.
    assert service.set_message_interval(111, 500_000, QGC) == 3


# -- REQUEST_DATA_STREAM --------------------------------------------------------------------

# By hand from ArduPilot Rover's SRn_ groups (Rover/GCS_Mavlink.cpp).
GROUP_NAMES: dict[int, set[str]] = {
    1: {"RAW_IMU"},  # and SCALED_IMU2/3, SCALED_PRESSURE1-3: sensors this vehicle has not
    2: {
        "SYS_STATUS",
        "POWER_STATUS",
        "MEMINFO",
        "MISSION_CURRENT",
        "GPS_RAW_INT",
        "NAV_CONTROLLER_OUTPUT",
        "POSITION_TARGET_GLOBAL_INT",
    },
    3: {"SERVO_OUTPUT_RAW", "RC_CHANNELS"},
    4: {"RC_CHANNELS_SCALED"},  # RAW_CONTROLLER: ArduPilot Rover's SERVO_OUT
    6: {"GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"},
    10: {"ATTITUDE", "SIMSTATE", "AHRS2"},
    11: {"VFR_HUD"},
    12: {
        "AHRS",
        "SYSTEM_TIME",
        "BATTERY_STATUS",
        "EKF_STATUS_REPORT",
        "VIBRATION",
        "DISTANCE_SENSOR",  # ArduPilot Rover streams rangefinders/proximity in EXTRA3
        "OBSTACLE_DISTANCE",
    },
}
GROUP_NAMES[0] = set().union(*GROUP_NAMES.values())


@pytest.mark.parametrize("stream_id", sorted(GROUP_NAMES))
@pytest.mark.parametrize(("rate_hz", "start_stop"), [(0, 1), (4, 0), (0, 0)])
def test_request_data_stream_stops_its_group_on_its_link(
    stream_id: int, rate_hz: int, start_stop: int
) -> None:
    service = make()
    service.receive(frame(rds(stream_id, rate_hz, start_stop)), QGC, 0.0)
    steps = run(service, 0.0, 2.0)
    assert set(counts(steps, QGC)) == NAMES - GROUP_NAMES[stream_id]
    assert set(counts(steps, MAVSDK)) == NAMES
    assert service.stats.data_stream_requests == 1


def test_mavproxy_all_streams_at_four_hertz() -> None:
    service = make()
    service.receive(frame(rds(0, 4), system=255, component=230), RADIO, 0.0)
    steps = run(service, 0.0, 10.0)
    # BASE has no sonars and no simulator's truth.
    expected = dict.fromkeys(GROUP_NAMES[0] - SONAR_NAMES - TRUTH_NAMES, 40)
    assert counts(steps, RADIO) == DEFAULT_COUNTS_10S | expected
    assert counts(steps, QGC) == DEFAULT_COUNTS_10S
    # HOME_POSITION and EXTENDED_SYS_STATE belong to no group: still at their default.
    assert counts(steps, RADIO)["HOME_POSITION"] == 9
    assert counts(steps, RADIO)["EXTENDED_SYS_STATE"] == 0


def test_qgc_apm_stream_requests_then_a_group_restarted() -> None:
    service = make(links=(QGC,))
    for stream_id, rate_hz in [(1, 2), (2, 2), (3, 2), (6, 3), (10, 10), (11, 10), (12, 3)]:
        service.receive(frame(rds(stream_id, rate_hz)), QGC, 0.0)
    got = counts(run(service, 0.0, 10.0), QGC)
    assert got == DEFAULT_COUNTS_10S | {
        "RAW_IMU": 20,
        "SYS_STATUS": 20,
        "POWER_STATUS": 20,
        "MEMINFO": 20,
        "MISSION_CURRENT": 20,
        "GPS_RAW_INT": 20,
        "NAV_CONTROLLER_OUTPUT": 20,
        "POSITION_TARGET_GLOBAL_INT": 20,
        "SERVO_OUTPUT_RAW": 20,
        "RC_CHANNELS": 20,
        "GLOBAL_POSITION_INT": 30,
        "LOCAL_POSITION_NED": 30,
        "ATTITUDE": 100,
        "AHRS2": 100,
        "VFR_HUD": 100,
        "AHRS": 30,
        "SYSTEM_TIME": 30,
        "BATTERY_STATUS": 30,
        "EKF_STATUS_REPORT": 30,
        "VIBRATION": 30,
    }  # RC_CHANNELS_SCALED (RAW_CONTROLLER, which QGC does not ask for) stays at 1 Hz
    service.receive(frame(rds(10, 0, start_stop=0)), QGC, 10.0)
    assert counts(run(service, 10.0, 1.0), QGC)["ATTITUDE"] == 0
    service.receive(frame(rds(10, 2)), QGC, 11.0)
    assert counts(run(service, 11.0, 1.0), QGC)["ATTITUDE"] == 2


def test_request_data_stream_rate_is_capped() -> None:
    service = make(links=(QGC,))
    service.receive(frame(rds(10, 65535)), QGC, 0.0)
    assert service.interval_us(Attitude.MSG_ID, QGC) == 20_000
    assert counts(run(service, 0.0, 1.0), QGC)["ATTITUDE"] == 50


def test_request_data_stream_for_someone_else_or_unknown_is_ignored_and_counted() -> None:
    service = make(links=(QGC,))
    service.receive(frame(rds(0, 0, start_stop=0, target=2)), QGC, 0.0)
    service.receive(frame(rds(5, 0, start_stop=0)), QGC, 0.0)  # no such stream
    service.receive(frame(rds(10, 0, start_stop=2)), QGC, 0.0)  # neither start nor stop
    assert counts(run(service, 0.0, 10.0), QGC) == DEFAULT_COUNTS_10S
    stats = service.stats
    assert (stats.not_for_us, stats.refused, stats.data_stream_requests) == (1, 2, 0)


def test_request_data_stream_registers_the_link_it_came_on() -> None:
    service = make(links=(QGC,))
    service.receive(frame(rds(6, 0, start_stop=0)), MAVSDK, 0.0)
    steps = run(service, 0.0, 1.0)
    assert set(counts(steps, MAVSDK)) == NAMES - GROUP_NAMES[6] - {"HOME_POSITION"}
    assert set(counts(steps, QGC)) == NAMES - {"HOME_POSITION"}  # the first is a broadcast


# -- REQUEST_MESSAGE and send_now -------------------------------------------------------------


def test_request_message_autopilot_version_goes_to_the_requester_only() -> None:
    service = make()
    service.messages_to_send(0.0)
    assert service.request_message(AutopilotVersion.MSG_ID, MAVSDK) == 0
    assert service.next_deadline() == 0.0
    out = service.messages_to_send(0.01)
    assert out == [
        Outgoing(
            message=AutopilotVersion(
                capabilities=8192 | 1 | 2 | 4 | 8 | 32 | 64 | 131072 | 16384 | 32768 | 256 | 128,
                flight_sw_version=0x04050700,
                middleware_sw_version=0,
                os_sw_version=0,
                board_version=0,
                flight_custom_version=tuple(b"52aafa0d"),
                middleware_custom_version=(0,) * 8,
                os_custom_version=(0,) * 8,
                vendor_id=0x1209,
                product_id=0x5740,
                uid=0x1234_5678_9ABC_DEF0,
            ),
            to=MAVSDK,
        )
    ]
    assert service.messages_to_send(0.01) == []
    assert service.stats.requested == 1


def test_autopilot_version_can_be_requested_before_any_snapshot() -> None:
    service = make(snapshot=None)
    assert service.request_message(AutopilotVersion.MSG_ID, QGC) == 0
    assert service.request_message(SysStatus.MSG_ID, QGC) == 4
    out = service.messages_to_send(0.0)
    assert [(o.message.NAME, o.to) for o in out] == [("AUTOPILOT_VERSION", QGC)]


def test_a_requested_copy_replaces_the_periodic_one_of_that_link_only() -> None:
    service = make(links=(QGC, MAVSDK))
    assert service.request_message(SysStatus.MSG_ID, QGC) == 0
    out = service.messages_to_send(0.0)
    assert out[0] == Outgoing(message=out[0].message, to=QGC)
    assert [m.NAME for m in received(out, QGC)].count("SYS_STATUS") == 1
    assert [m.NAME for m in received(out, MAVSDK)].count("SYS_STATUS") == 1
    # The stream stays on its grid: next SYS_STATUS at 1.0.
    assert counts(run(service, 0.02, 1.0), QGC)["SYS_STATUS"] == 1


@pytest.mark.parametrize("message_id", [Heartbeat.MSG_ID, 435, 395, 280, 259, 99_999])
def test_request_for_a_message_we_do_not_send_fails(message_id: int) -> None:
    service = make()
    service.messages_to_send(0.0)
    assert service.request_message(message_id, QGC) == 4  # FAILED, as ArduPilot
    assert service.messages_to_send(0.01) == []
    assert service.stats.refused == 1


def test_request_of_what_cannot_be_built_now_fails() -> None:
    service = make(links=(QGC,), snapshot=snap(home=None, nav=None, position_valid=False))
    service.messages_to_send(0.0)
    for message_id in (HomePosition.MSG_ID, GlobalPositionInt.MSG_ID, NavControllerOutput.MSG_ID):
        assert service.request_message(message_id, QGC) == 4
    assert service.messages_to_send(0.01) == []
    assert service.request_message(GpsRawInt.MSG_ID, QGC) == 0
    assert [m.NAME for m in received(service.messages_to_send(0.01), QGC)] == ["GPS_RAW_INT"]


def test_request_on_an_unknown_link_adds_it() -> None:
    service = make(links=(QGC,))
    service.messages_to_send(0.0)
    assert service.request_message(HomePosition.MSG_ID, MAVSDK) == 0
    out = service.messages_to_send(0.0)
    assert out[0].to == MAVSDK and isinstance(out[0].message, HomePosition)
    assert service.links == (QGC, MAVSDK)


def test_send_now_broadcasts_once_from_the_latest_snapshot() -> None:
    service = make(links=(QGC, MAVSDK))
    service.messages_to_send(0.0)
    service.send_now(MissionCurrent.MSG_ID)
    service.update(snap(t=0.3, mission=MissionProgress(seq=4, total=7, mission_state=3)), 0.3)
    out = service.messages_to_send(0.3)
    assert [o for o in out if o.message.NAME == "MISSION_CURRENT"] == [
        Outgoing(message=MissionCurrent(seq=4, total=7, mission_state=3, mission_mode=0), to=None)
    ]
    assert out[0].to is None  # queued copies go before the streams
    service.send_now(MissionCurrent.MSG_ID)
    service.send_now(MissionCurrent.MSG_ID)  # queued once
    out = service.messages_to_send(1.0)  # the periodic one is due too: replaced
    assert [(o.message.NAME, o.to) for o in out if o.message.NAME == "MISSION_CURRENT"] == [
        ("MISSION_CURRENT", None)
    ]
    service.send_now(Heartbeat.MSG_ID)
    assert service.stats.refused == 1


# -- HOME_POSITION and positions ----------------------------------------------------------------


def test_home_position_absent_until_a_home_exists_then_sent_at_once() -> None:
    service = make(snapshot=None)
    no_home = snap(home=None)
    steps = run(service, 0.0, 3.0, no_home)
    assert all(counts(steps, link)["HOME_POSITION"] == 0 for link in LINKS)
    assert service.request_message(HomePosition.MSG_ID, QGC) == 4
    service.update(snap(t=3.01), 3.01)  # off the grid
    out = service.messages_to_send(3.01)
    homes = [o for o in out if isinstance(o.message, HomePosition)]
    assert homes == [
        Outgoing(
            message=HomePosition(
                latitude=473977420,
                longitude=85455940,
                altitude=487250,
                x=0.0,
                y=0.0,
                z=0.0,
                q=(1.0, 0.0, 0.0, 0.0),
                approach_x=0.0,
                approach_y=0.0,
                approach_z=0.0,
                time_usec=3_010_000,
            ),
            to=None,
        )
    ]
    steps = run(service, 3.02, 3.0)  # then 1 Hz on each link, on its grid: at 4, 5 and 6 s
    assert [counts(steps, link)["HOME_POSITION"] for link in LINKS] == [3, 3, 3]
    assert [t for t, out in steps if any(isinstance(o.message, HomePosition) for o in out)] == [
        pytest.approx(4.0),
        pytest.approx(5.0),
        pytest.approx(6.0),
    ]


def test_a_moved_home_is_broadcast_at_once_an_unchanged_one_is_not() -> None:
    service = make()
    service.messages_to_send(0.0)
    service.update(snap(t=0.5), 0.5)
    assert "HOME_POSITION" not in {m.NAME for m in received(service.messages_to_send(0.5), QGC)}
    moved = GeoPoint(lat_deg=47.4, lon_deg=8.55, alt_m=490.0)
    service.update(snap(t=0.55, home=moved), 0.55)
    out = service.messages_to_send(0.55)
    assert [(o.message, o.to) for o in out] == [
        (dataclasses.replace(_home(out), latitude=474000000, longitude=85500000), None)
    ]
    assert _home(out).altitude == 490000


def _home(out: list[Outgoing]) -> HomePosition:
    (home,) = [o.message for o in out if isinstance(o.message, HomePosition)]
    return home


@pytest.mark.parametrize(
    "changes",
    [
        {"position_valid": False},
        {"lat_deg": 0.0, "lon_deg": 0.0},
        {"lat_deg": 1e-9, "lon_deg": -1e-9},  # 0/0 once in degE7
        {"lat_deg": math.nan},
        {"lon_deg": math.inf},
        {"lat_deg": 91.0},
    ],
)
def test_no_global_position_without_a_position(changes: dict[str, Any]) -> None:
    service = make(snapshot=None)
    steps = run(service, 0.0, 2.0, snap(**changes))
    got = counts(steps, QGC)
    assert got["GLOBAL_POSITION_INT"] == 0
    assert got["GPS_RAW_INT"] == 2  # QGroundControl places the vehicle from this instead
    if "position_valid" in changes:
        assert got["LOCAL_POSITION_NED"] == 0


def test_nav_controller_output_only_in_autonomous_modes_battery_only_when_measured() -> None:
    service = make(snapshot=None)
    got = counts(run(service, 0.0, 2.0, snap(nav=None, battery=None)), QGC)
    assert (got["NAV_CONTROLLER_OUTPUT"], got["BATTERY_STATUS"], got["SYS_STATUS"]) == (0, 0, 2)
    assert counts(run(service, 2.0, 1.0), QGC)["NAV_CONTROLLER_OUTPUT"] == 1


def test_nothing_before_the_first_snapshot() -> None:
    service = make(snapshot=None)
    assert service.messages_to_send(0.0) == []
    assert service.next_deadline() == pytest.approx(1.0)


# -- Fields -----------------------------------------------------------------------------------


def sent_by_name(snapshot: TelemetrySnapshot) -> dict[str, Message]:
    """The first cycle's messages, EXTENDED_SYS_STATE (only on request) requested too."""
    service = make(links=(QGC,), snapshot=snapshot)
    service.request_message(ExtendedSysState.MSG_ID, QGC)
    return {o.message.NAME: o.message for o in service.messages_to_send(0.0)}


def test_fields_are_scaled_as_ardupilot_rover_sends_them() -> None:
    got = sent_by_name(BASE)
    assert got == {
        "GLOBAL_POSITION_INT": GlobalPositionInt(
            time_boot_ms=12345,
            lat=473977419,
            lon=85455938,
            alt=488500,
            relative_alt=1250,
            vx=150,
            vy=-25,
            vz=5,
            hdg=33135,  # -0.5 rad = 331.352 deg
        ),
        "LOCAL_POSITION_NED": LocalPositionNed(
            time_boot_ms=12345, x=10.0, y=-5.0, z=-1.25, vx=1.5, vy=-0.25, vz=0.05
        ),
        "ATTITUDE": Attitude(
            time_boot_ms=12345,
            roll=0.0,
            pitch=0.0,
            yaw=-0.5,
            rollspeed=0.0,
            pitchspeed=0.0,
            yawspeed=0.1,
        ),
        "GPS_RAW_INT": GpsRawInt(
            time_usec=12_345_000,
            fix_type=3,
            lat=473977420,
            lon=85455940,
            alt=488600,
            eph=80,
            epv=65535,
            vel=152,  # |(1.5, -0.25)| = 1.5207 m/s
            cog=35054,  # atan2(-0.25, 1.5) = -9.4623 deg
            satellites_visible=12,
        ),
        "VFR_HUD": VfrHud(
            airspeed=1.52, groundspeed=1.52, heading=331, throttle=35, alt=488.5, climb=-0.05
        ),
        "SYS_STATUS": SysStatus(
            onboard_control_sensors_present=1 | 2 | 4 | 32 | 2097152 | 33554432 | 268435456,
            onboard_control_sensors_enabled=1 | 2 | 4 | 32 | 2097152 | 33554432 | 268435456,
            onboard_control_sensors_health=1 | 2 | 4 | 32 | 2097152 | 33554432 | 268435456,
            load=0,
            voltage_battery=12345,
            current_battery=322,
            battery_remaining=72,
            drop_rate_comm=0,
            errors_comm=0,
            errors_count1=0,
            errors_count2=0,
            errors_count3=0,
            errors_count4=0,
        ),
        "HOME_POSITION": HomePosition(
            latitude=473977420,
            longitude=85455940,
            altitude=487250,
            x=0.0,
            y=0.0,
            z=0.0,
            q=(1.0, 0.0, 0.0, 0.0),
            approach_x=0.0,
            approach_y=0.0,
            approach_z=0.0,
            time_usec=12_345_000,
        ),
        "BATTERY_STATUS": BatteryStatus(
            id=0,
            battery_function=1,
            type=1,
            temperature=32767,
            voltages=(12345,) + (65535,) * 9,
            current_battery=322,
            current_consumed=524,
            energy_consumed=-1,
            battery_remaining=72,
        ),
        "EXTENDED_SYS_STATE": ExtendedSysState(vtol_state=0, landed_state=0),
        "NAV_CONTROLLER_OUTPUT": NavControllerOutput(
            nav_roll=0.0,
            nav_pitch=0.0,
            nav_bearing=90,
            target_bearing=350,
            wp_dist=124,
            alt_error=0.0,
            aspd_error=0.2,
            xtrack_error=-0.75,
        ),
        "MISSION_CURRENT": MissionCurrent(seq=3, total=7, mission_state=3, mission_mode=1),
        "EKF_STATUS_REPORT": EkfStatusReport(
            flags=63,
            velocity_variance=0.1,
            pos_horiz_variance=0.2,
            pos_vert_variance=0.0,
            compass_variance=0.3,
            terrain_alt_variance=0.0,
        ),
        "SYSTEM_TIME": SystemTime(time_unix_usec=0, time_boot_ms=12345),
        "RAW_IMU": RawImu(
            time_usec=12_340_000,
            xacc=51,  # 0.5 m/s² / g in mG
            yacc=-15,
            zacc=-1000,
            xgyro=1,
            ygyro=-2,
            zgyro=100,
            xmag=210,
            ymag=-30,
            zmag=470,
            id=0,
            temperature=0,
        ),
        "POWER_STATUS": PowerStatus(Vcc=0, Vservo=0, flags=0),
        "POSITION_TARGET_GLOBAL_INT": PositionTargetGlobalInt(
            time_boot_ms=12345,
            coordinate_frame=0,  # GLOBAL: altitude AMSL
            type_mask=65016,  # only the position: ArduPilot Rover's mask
            lat_int=473987654,
            lon_int=85467891,
            alt=488.0,
            vx=0.0,
            vy=0.0,
            vz=0.0,
            afx=0.0,
            afy=0.0,
            afz=0.0,
            yaw=0.0,
            yaw_rate=0.0,
        ),
        "MEMINFO": Meminfo(brkval=0, freemem=65535, freemem32=0),
        "SERVO_OUTPUT_RAW": ServoOutputRaw(
            time_usec=12_345_000,
            port=0,
            servo1_raw=1600,  # left wheel 0.25
            servo2_raw=0,
            servo3_raw=1300,  # right wheel -0.5
            servo4_raw=0,
            servo5_raw=0,
            servo6_raw=0,
            servo7_raw=0,
            servo8_raw=0,
        ),
        "RC_CHANNELS_SCALED": RcChannelsScaled(
            time_boot_ms=12345,
            port=0,
            chan1_scaled=2500,
            chan2_scaled=0,
            chan3_scaled=-5000,
            chan4_scaled=0,
            chan5_scaled=0,
            chan6_scaled=0,
            chan7_scaled=0,
            chan8_scaled=0,
            rssi=255,
        ),
        "RC_CHANNELS": RcChannels(
            time_boot_ms=12345,
            chancount=0,  # no manual input: no radio
            **{f"chan{i}_raw": 65535 for i in range(1, 19)},
            rssi=255,
        ),
        "AHRS": Ahrs(
            omegaIx=0.0,
            omegaIy=0.0,
            omegaIz=0.0,
            accel_weight=0.0,
            renorm_val=0.0,
            error_rp=0.0,
            error_yaw=0.0,
        ),
        "AHRS2": Ahrs2(roll=0.0, pitch=0.0, yaw=-0.5, altitude=488.5, lat=473977419, lng=85455938),
        "VIBRATION": Vibration(
            time_usec=12_345_000,
            vibration_x=0.0,
            vibration_y=0.0,
            vibration_z=0.0,
            clipping_0=0,
            clipping_1=0,
            clipping_2=0,
        ),
    }


def test_manual_input_is_the_rc_channels_and_an_ackermann_frame_its_outputs() -> None:
    sticks = ManualInput(time_s=12.3, throttle_norm=0.5, steering_norm=-1.0)
    ackermann = ThrottleSteeringCommand(time_s=12.3, throttle_norm=-0.25, steering_norm=1.0)
    got = sent_by_name(snap(manual=sticks, setpoint=ackermann))
    rc = got["RC_CHANNELS"]
    assert isinstance(rc, RcChannels)
    assert (rc.chancount, rc.chan1_raw, rc.chan2_raw, rc.chan3_raw) == (3, 1000, 65535, 1750)
    servo = got["SERVO_OUTPUT_RAW"]
    assert isinstance(servo, ServoOutputRaw)
    assert (servo.servo1_raw, servo.servo3_raw) == (1900, 1400)  # steering, throttle
    scaled = got["RC_CHANNELS_SCALED"]
    assert isinstance(scaled, RcChannelsScaled)
    assert (scaled.chan1_scaled, scaled.chan3_scaled) == (10000, -2500)
    # Before the first IMU sample and the first cycle's command: nothing to say.
    bare = sent_by_name(snap(imu=None, setpoint=None))
    assert not {"RAW_IMU", "SERVO_OUTPUT_RAW", "RC_CHANNELS_SCALED"} & set(bare)


def test_a_ground_station_decodes_what_was_meant() -> None:
    codec = Codec(1, 1)
    parser = mav.MAVLink(None)
    decoded = {}
    for message in sent_by_name(BASE).values():
        (m,) = parser.parse_buffer(codec.encode(message))
        assert (m.get_srcSystem(), m.get_srcComponent()) == (1, 1)
        decoded[m.get_type()] = m
    assert set(decoded) == NAMES | {"HOME_POSITION", "EXTENDED_SYS_STATE"}
    gpi = decoded["GLOBAL_POSITION_INT"]
    assert (gpi.lat / 1e7, gpi.lon / 1e7) == (47.3977419, 8.5455938)
    assert (gpi.alt / 1000, gpi.relative_alt / 1000, gpi.hdg / 100) == (488.5, 1.25, 331.35)
    status = decoded["SYS_STATUS"]
    for bit in (
        mav.MAV_SYS_STATUS_SENSOR_3D_GYRO,
        mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL,
        mav.MAV_SYS_STATUS_SENSOR_3D_MAG,
        mav.MAV_SYS_STATUS_SENSOR_GPS,
        mav.MAV_SYS_STATUS_AHRS,
        mav.MAV_SYS_STATUS_SENSOR_BATTERY,
        mav.MAV_SYS_STATUS_PREARM_CHECK,
    ):
        assert status.onboard_control_sensors_present & bit
        assert status.onboard_control_sensors_health & bit
    assert not status.onboard_control_sensors_present & mav.MAV_SYS_STATUS_SENSOR_PROXIMITY
    assert decoded["GPS_RAW_INT"].fix_type == mav.GPS_FIX_TYPE_3D_FIX
    assert decoded["EXTENDED_SYS_STATE"].landed_state == mav.MAV_LANDED_STATE_UNDEFINED
    assert decoded["MISSION_CURRENT"].mission_state == mav.MISSION_STATE_ACTIVE
    assert decoded["BATTERY_STATUS"].battery_function == mav.MAV_BATTERY_FUNCTION_ALL
    assert decoded["BATTERY_STATUS"].type == mav.MAV_BATTERY_TYPE_LIPO
    assert decoded["EKF_STATUS_REPORT"].flags == (
        mav.EKF_ATTITUDE
        | mav.EKF_VELOCITY_HORIZ
        | mav.EKF_VELOCITY_VERT
        | mav.EKF_POS_HORIZ_REL
        | mav.EKF_POS_HORIZ_ABS
        | mav.EKF_POS_VERT_ABS
    )


def test_unknown_values_without_gps_battery_or_numbers() -> None:
    nan = math.nan
    snapshot = snap(
        gps=None,
        battery=None,
        yaw_rad=nan,
        yaw_rate_radps=nan,
        ground_speed_mps=nan,
        throttle_pct=nan,
        alt_amsl_m=nan,
        relative_alt_m=nan,
        vn_mps=nan,
        ve_mps=nan,
        vd_mps=nan,
        d_m=nan,
        nav=NavSnapshot(
            nav_bearing_rad=nan,
            target_bearing_rad=nan,
            wp_dist_m=nan,
            xtrack_m=nan,
            speed_error_mps=nan,
        ),
    )
    got = sent_by_name(snapshot)
    assert got["GPS_RAW_INT"] == GpsRawInt(
        time_usec=12_345_000,
        fix_type=0,
        lat=0,
        lon=0,
        alt=0,
        eph=65535,
        epv=65535,
        vel=65535,
        cog=65535,
        satellites_visible=255,
    )
    gpi = got["GLOBAL_POSITION_INT"]
    assert isinstance(gpi, GlobalPositionInt)
    assert (gpi.alt, gpi.relative_alt, gpi.vx, gpi.vy, gpi.vz, gpi.hdg) == (0, 0, 0, 0, 0, 65535)
    status = got["SYS_STATUS"]
    assert isinstance(status, SysStatus)
    assert (status.voltage_battery, status.current_battery, status.battery_remaining) == (
        65535,
        -1,
        -1,
    )
    assert "BATTERY_STATUS" not in got
    assert got["VFR_HUD"] == VfrHud(
        airspeed=0.0, groundspeed=0.0, heading=0, throttle=0, alt=0.0, climb=0.0
    )
    assert got["NAV_CONTROLLER_OUTPUT"] == NavControllerOutput(
        nav_roll=0.0,
        nav_pitch=0.0,
        nav_bearing=0,
        target_bearing=0,
        wp_dist=0,
        alt_error=0.0,
        aspd_error=0.0,
        xtrack_error=0.0,
    )
    attitude = got["ATTITUDE"]
    assert isinstance(attitude, Attitude)
    assert (attitude.yaw, attitude.yawspeed) == (0.0, 0.0)


def test_huge_values_are_clamped_to_their_fields() -> None:
    huge = 1e40
    assert BASE.gps is not None and BASE.nav is not None
    snapshot = snap(
        t=5e9,  # past uint32 milliseconds: wraps
        alt_amsl_m=huge,
        relative_alt_m=-huge,
        vn_mps=huge,
        ve_mps=-huge,
        yaw_rad=1e6,
        yaw_rate_radps=huge,
        ground_speed_mps=-huge,
        throttle_pct=-250.0,
        n_m=huge,
        gps=dataclasses.replace(
            BASE.gps, hdop=1e9, vel_n_mps=1e9, satellites=1000, alt_m=-huge, lat_deg=1e3
        ),
        battery=BatterySample(
            time_s=0.0, voltage_v=1e6, current_a=-50.0, consumed_mah=1e12, remaining_pct=250.0
        ),
        nav=dataclasses.replace(BASE.nav, wp_dist_m=1e7, xtrack_m=-huge),
        mission=MissionProgress(seq=70_000, total=-5, mission_state=9, mission_mode=300),
        ekf=EkfSnapshot(flags=0x1_0001, velocity_ratio=math.inf, compass_ratio=-math.inf),
    )
    got = sent_by_name(snapshot)
    gpi = got["GLOBAL_POSITION_INT"]
    assert isinstance(gpi, GlobalPositionInt)
    assert gpi.time_boot_ms == 5_000_000_000_000 % 2**32
    assert (gpi.alt, gpi.relative_alt, gpi.vx, gpi.vy) == (2**31 - 1, -(2**31), 32767, -32768)
    assert 0 <= gpi.hdg <= 35999
    gps = got["GPS_RAW_INT"]
    assert isinstance(gps, GpsRawInt)
    assert (gps.lat, gps.alt, gps.eph, gps.vel, gps.satellites_visible) == (
        900_000_000,
        -(2**31),
        65534,
        65534,
        254,
    )
    hud = got["VFR_HUD"]
    assert isinstance(hud, VfrHud)
    assert (hud.throttle, hud.alt, hud.groundspeed) == (100, FLT_MAX, -FLT_MAX)
    battery = got["BATTERY_STATUS"]
    assert isinstance(battery, BatteryStatus)
    assert (battery.voltages[0], battery.current_battery, battery.current_consumed) == (
        65534,
        -1,
        2**31 - 1,
    )
    assert battery.battery_remaining == 100
    nav = got["NAV_CONTROLLER_OUTPUT"]
    assert isinstance(nav, NavControllerOutput)
    assert nav.wp_dist == 65535
    assert got["MISSION_CURRENT"] == MissionCurrent(
        seq=65535, total=0, mission_state=0, mission_mode=255
    )
    ekf = got["EKF_STATUS_REPORT"]
    assert isinstance(ekf, EkfStatusReport)
    assert (ekf.flags, ekf.velocity_variance) == (1, FLT_MAX)
    codec = Codec(1, 1)
    for message in got.values():
        codec.encode(message)


_ANY_FLOAT = st.floats(allow_nan=True, allow_infinity=True) | st.sampled_from(
    [1e40, -1e40, 1e300, -1e300, 2.0**31, -(2.0**31), 0.0, -0.0, 1e-300]
)
_ANY_INT = st.integers(min_value=-(10**400), max_value=10**400)


@st.composite
def snapshots(draw: st.DrawFn) -> TelemetrySnapshot:
    def f() -> float:
        return draw(_ANY_FLOAT)

    gps = GpsSample(
        time_s=f(),
        fix_type=draw(st.sampled_from(GpsFixType)),
        lat_deg=f(),
        lon_deg=f(),
        alt_m=f(),
        vel_n_mps=f(),
        vel_e_mps=f(),
        hdop=f(),
        satellites=draw(_ANY_INT),
    )
    battery = BatterySample(
        time_s=f(),
        voltage_v=f(),
        current_a=f(),
        consumed_mah=f(),
        remaining_pct=draw(st.none() | _ANY_FLOAT),
    )
    home = GeoPoint(
        lat_deg=draw(st.floats(-90, 90)),
        lon_deg=draw(st.floats(-180, 180)),
        alt_m=draw(st.floats(-1e300, 1e300)),
    )
    nav = NavSnapshot(
        nav_bearing_rad=f(),
        target_bearing_rad=f(),
        wp_dist_m=f(),
        xtrack_m=f(),
        speed_error_mps=f(),
    )
    return TelemetrySnapshot(
        time_boot_s=f(),
        lat_deg=f(),
        lon_deg=f(),
        alt_amsl_m=f(),
        relative_alt_m=f(),
        position_valid=draw(st.booleans()),
        n_m=f(),
        e_m=f(),
        d_m=f(),
        vn_mps=f(),
        ve_mps=f(),
        vd_mps=f(),
        yaw_rad=f(),
        yaw_rate_radps=f(),
        ground_speed_mps=f(),
        throttle_pct=f(),
        gps=gps,
        home=home,
        battery=battery,
        nav=nav,
        mission=MissionProgress(
            seq=draw(_ANY_INT),
            total=draw(_ANY_INT),
            mission_state=draw(_ANY_INT),
            mission_mode=draw(_ANY_INT),
            mission_id=draw(_ANY_INT),
        ),
        ekf=EkfSnapshot(
            flags=draw(st.integers(0, 2**40)),
            velocity_ratio=f(),
            pos_horiz_ratio=f(),
            pos_vert_ratio=f(),
            compass_ratio=f(),
            terrain_ratio=f(),
        ),
        sonars=tuple(
            SonarReading(
                mount=SonarMount(
                    sensor_id=i, forward_m=0.0, right_m=0.0, yaw_rad=draw(st.floats(-10.0, 10.0))
                ),
                time_s=draw(st.one_of(st.none(), _ANY_FLOAT)),
                distance_m=f(),
                echo=draw(st.booleans()),
            )
            for i in range(draw(st.integers(0, 3)))
        ),
    )


@pytest.mark.slow
@settings(max_examples=300)
@given(snapshots())
def test_whatever_the_snapshot_holds_every_message_encodes(snapshot: TelemetrySnapshot) -> None:
    service = make(links=(QGC,), snapshot=snapshot)
    for message_id in DEFAULT_RATES_HZ:
        service.request_message(message_id, QGC)
    out = service.messages_to_send(0.0)
    codec = Codec(1, 1)
    parser = Codec(255, 190)
    for o in out:
        message = o.message
        (decoded,) = parser.parse(codec.encode(message))
        assert decoded.message.NAME == message.NAME
        if isinstance(message, GlobalPositionInt):
            assert 0 <= message.hdg <= 35999 or message.hdg == 65535
            assert (message.lat, message.lon) != (0, 0)
        if isinstance(message, GpsRawInt):
            assert 0 <= message.cog <= 35999 or message.cog == 65535
        if isinstance(message, VfrHud):
            assert 0 <= message.heading <= 359 and 0 <= message.throttle <= 100


# -- Sensor bits, EKF flags, identity ---------------------------------------------------------


def test_sys_status_bits() -> None:
    assert sys_status_sensor_bits(SensorHealth()) == (268435456, 268435456, 0)
    assert sys_status_sensor_bits(SensorHealth(prearm_ok=True)) == (
        268435456,
        268435456,
        268435456,
    )
    sensors = SensorHealth(
        gyro=SENSOR_OK,
        accel=SENSOR_OK,
        mag=SensorState(present=True, enabled=False, healthy=False),
        gps=SensorState(present=True, enabled=True, healthy=False),
        ahrs=SensorState(present=True, enabled=True, healthy=False),
        battery=SENSOR_OK,
        proximity=SENSOR_OK,
    )
    assert sys_status_sensor_bits(sensors) == (
        1 | 2 | 4 | 32 | 2097152 | 33554432 | 67108864 | 268435456,
        1 | 2 | 32 | 2097152 | 33554432 | 67108864 | 268435456,
        1 | 2 | 33554432 | 67108864,
    )
    status = sent_by_name(snap(sensors=sensors))["SYS_STATUS"]
    assert isinstance(status, SysStatus)
    assert status.onboard_control_sensors_health == 1 | 2 | 33554432 | 67108864


def test_a_boot_time_too_large_to_scale_encodes_as_zero_instead_of_raising() -> None:
    # 1e306 s is finite, but 1e306 * 1000 (ms) and * 1e6 (us) overflow to infinity.
    got = sent_by_name(snap(t=1e306))
    attitude, gps = got["ATTITUDE"], got["GPS_RAW_INT"]
    assert isinstance(attitude, Attitude) and isinstance(gps, GpsRawInt)
    assert (attitude.time_boot_ms, gps.time_usec) == (0, 0)


def test_geofence_is_healthy_unless_breached_as_ardupilot_reports_it() -> None:
    # AP sets MAV_SYS_STATUS_GEOFENCE in health whenever the fence is not breached,
    # configured or not; MAVProxy says "fence breach" on connect when the bit is clear.
    no_fence = SensorHealth(geofence=SensorState(healthy=True))
    assert sys_status_sensor_bits(no_fence) == (268435456, 268435456, 1048576)
    breached = SensorHealth(geofence=SensorState(present=True, enabled=True, healthy=False))
    assert sys_status_sensor_bits(breached) == (
        1048576 | 268435456,
        1048576 | 268435456,
        0,
    )


def test_ekf_snapshot_from_estimator_health() -> None:
    assert ekf_snapshot(EstimatorHealth()) == EkfSnapshot(flags=1024)
    good = EstimatorHealth(
        initialized=True,
        attitude_ok=True,
        velocity_ok=True,
        pos_rel_ok=True,
        pos_abs_ok=True,
        compass_ok=True,
        pos_test_ratio=0.25,
        vel_test_ratio=0.5,
        yaw_test_ratio=math.nan,
    )
    assert ekf_snapshot(good) == EkfSnapshot(
        flags=1 | 2 | 4 | 8 | 16 | 32,
        velocity_ratio=0.5,
        pos_horiz_ratio=0.25,
        compass_ratio=0.0,
    )
    glitch = dataclasses.replace(good, pos_abs_ok=False, gps_glitch=True, pos_test_ratio=3.0)
    assert ekf_snapshot(glitch) == EkfSnapshot(
        flags=1 | 2 | 4 | 8 | 32768, velocity_ratio=0.5, pos_horiz_ratio=3.0
    )


def test_flight_sw_version_and_custom_version() -> None:
    assert flight_sw_version(4, 5, 7) == 0x04050700
    assert flight_sw_version(4, 6, 0, 255) == 0x040600FF
    for bad in [(256, 0, 0), (4, -1, 0), (4, 0, 0, 256)]:
        with pytest.raises(ValueError):
            flight_sw_version(*bad)
    assert custom_version("52aafa0d9c") == (53, 50, 97, 97, 102, 97, 48, 100)
    assert custom_version("ab") == (97, 98, 0, 0, 0, 0, 0, 0)


@pytest.mark.parametrize(
    "changes",
    [
        {"flight_custom_version": (0,) * 7},
        {"flight_custom_version": (256,) + (0,) * 7},
        {"vendor_id": 70_000},
        {"uid": -1},
        {"capabilities": 2**64},
    ],
)
def test_identity_refuses_what_does_not_fit(changes: dict[str, Any]) -> None:
    with pytest.raises(ValueError):
        dataclasses.replace(IDENTITY, **changes)


# -- Sonars: DISTANCE_SENSOR, OBSTACLE_DISTANCE, PROXIMITY -------------------------------------

RING = default_ring(0.5, 0.45)  # ids 0-6 at -60, -30, 0, 30, 60, -90, 90 degrees


def sonar_snapshot(t: float, readings: dict[int, tuple[float, float, bool]]) -> TelemetrySnapshot:
    """BASE with the ring; ``readings`` id -> (time_s, distance_m, echo)."""
    sonars = []
    for mount in RING.mounts:
        r = readings.get(mount.sensor_id)
        if r is None:
            sonars.append(SonarReading(mount=mount))
        else:
            sonars.append(SonarReading(mount=mount, time_s=r[0], distance_m=r[1], echo=r[2]))
    return snap(t, sonars=tuple(sonars))


def test_distance_sensor_golden_fields() -> None:
    s = sonar_snapshot(10.0, {2: (9.9, 0.734, True), 5: (9.8, 2.0, False)})
    cone = math.radians(15.0)
    assert distance_sensors_for(s) == (
        DistanceSensor(
            time_boot_ms=9900,
            min_distance=2,
            max_distance=200,
            current_distance=73,
            type=1,
            id=2,
            orientation=0,
            covariance=255,
            horizontal_fov=cone,
            vertical_fov=cone,
        ),
        DistanceSensor(
            time_boot_ms=9800,
            min_distance=2,
            max_distance=200,
            current_distance=201,  # no echo: max + 1, so ArduPilot clears the sector
            type=1,
            id=5,
            orientation=6,  # -90°: left, YAW_270
            covariance=255,
            horizontal_fov=cone,
            vertical_fov=cone,
        ),
    )
    assert mav.MAV_DISTANCE_SENSOR_ULTRASOUND == 1


def test_orientation_is_clockwise_from_forward_as_ardupilot_and_qgc_read_it() -> None:
    s = sonar_snapshot(1.0, {m.sensor_id: (1.0, 1.0, True) for m in RING.mounts})
    by_id = {d.id: d.orientation for d in distance_sensors_for(s)}
    # The nearest multiple of 45°: -60 and -30 -> 315° (7), 30 and 60 -> 45° (1).
    assert by_id == {0: 7, 1: 7, 2: 0, 3: 1, 4: 1, 5: 6, 6: 2}
    assert mav.MAV_SENSOR_ROTATION_YAW_90 == 2 and mav.MAV_SENSOR_ROTATION_YAW_270 == 6


def test_stale_nan_and_never_read_sonars_are_not_sent() -> None:
    s = sonar_snapshot(10.0, {0: (8.9, 1.0, True), 1: (9.5, math.nan, True), 2: (9.5, 1.0, True)})
    assert [d.id for d in distance_sensors_for(s)] == [2]
    assert distance_sensors_for(BASE) == ()
    assert obstacle_distance_for(BASE) is None


def test_a_reading_below_the_minimum_is_sent_as_it_is() -> None:
    (d,) = distance_sensors_for(sonar_snapshot(1.0, {3: (1.0, 0.0, True)}))
    assert d.current_distance == 0 and d.min_distance == 2


def test_obstacle_distance_bins_by_hand() -> None:
    # Front sonar (0°) at 0.5 m, the 30° one without echo, the left side one (-90°)
    # at 1.234 m; the rest never read. Cone 15°: bins whose centre is within 7.5°.
    s = sonar_snapshot(5.0, {2: (4.9, 0.5, True), 3: (4.9, 2.0, False), 5: (4.95, 1.234, True)})
    od = obstacle_distance_for(s)
    assert od is not None
    expected = [65535] * 72
    for i in (71, 0, 1):  # 355°, 0°, 5°
        expected[i] = 50
    for i in (5, 6, 7):  # 25°, 30°, 35°
        expected[i] = 201  # clear: max_distance + 1
    for i in (53, 54, 55):  # 265°, 270°, 275°
        expected[i] = 123
    assert od == ObstacleDistance(
        time_usec=5_000_000,
        sensor_type=1,
        distances=tuple(expected),
        increment=5,
        min_distance=2,
        max_distance=200,
        increment_f=5.0,
        angle_offset=0.0,
        frame=12,
    )
    assert mav.MAV_FRAME_BODY_FRD == 12


def test_overlapping_cones_keep_the_nearest_reading() -> None:
    a = SonarMount(sensor_id=0, forward_m=0.0, right_m=0.0, yaw_rad=0.0)
    b = SonarMount(sensor_id=1, forward_m=0.0, right_m=0.0, yaw_rad=math.radians(10.0))
    s = snap(
        1.0,
        sonars=(
            SonarReading(mount=a, time_s=1.0, distance_m=1.5, echo=True),
            SonarReading(mount=b, time_s=1.0, distance_m=0.8, echo=True),
        ),
    )
    od = obstacle_distance_for(s)
    assert od is not None
    # a covers bins 71, 0, 1; b (2.5° ... 17.5°) bins 1, 2, 3.
    assert od.distances[71] == 150 and od.distances[0] == 150
    assert od.distances[1:4] == (80, 80, 80)


def test_sonar_streams_go_to_every_link_at_1_hz_in_extra3() -> None:
    service = make()
    counted: Counter[str] = Counter()
    for k in range(round(10.0 / STEP_S)):
        now = k * STEP_S
        readings = {m.sensor_id: (now, 1.0, True) for m in RING.mounts}
        service.update(sonar_snapshot(now, readings), now)
        out = service.messages_to_send(now)
        counted.update(m.NAME for m in received(out, QGC))
        ids = [m.id for m in received(out, RADIO) if isinstance(m, DistanceSensor)]
        assert ids in ([], list(range(7)))
    assert counted["DISTANCE_SENSOR"] == 10 * 7
    assert counted["OBSTACLE_DISTANCE"] == 10


def test_sonar_messages_can_be_requested_and_turned_off_per_link() -> None:
    service = make(links=(QGC, MAVSDK))
    service.update(sonar_snapshot(1.0, {2: (1.0, 1.0, True), 6: (1.0, 0.3, True)}), 1.0)
    assert service.request_message(DistanceSensor.MSG_ID, QGC) == 0
    out = service.messages_to_send(1.0)
    requested = [m.id for o in out if o.to == QGC and isinstance(m := o.message, DistanceSensor)]
    assert requested == [2, 6]  # the requested copies replace the stream's first
    assert service.set_message_interval(DistanceSensor.MSG_ID, -1, MAVSDK, now=1.0) == 0
    assert service.set_message_interval(ObstacleDistance.MSG_ID, -1, MAVSDK, now=1.0) == 0
    later = service.messages_to_send(2.0)
    assert any(isinstance(o.message, DistanceSensor) for o in later if o.to == QGC)
    assert not any(
        isinstance(o.message, DistanceSensor | ObstacleDistance) for o in later if o.to == MAVSDK
    )
    empty = make(links=(QGC,))
    assert empty.request_message(DistanceSensor.MSG_ID, QGC) == 4  # no ring: nothing to send


def test_sonar_messages_decode_in_pymavlink() -> None:
    service = make(links=(QGC,), snapshot=sonar_snapshot(3.0, {2: (3.0, 0.5, True)}))
    service.request_message(DistanceSensor.MSG_ID, QGC)
    service.request_message(ObstacleDistance.MSG_ID, QGC)
    codec = Codec(1, 1)
    parser = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    out = service.messages_to_send(3.0)
    sonar = [o.message for o in out if isinstance(o.message, DistanceSensor | ObstacleDistance)]
    ds, od = (parser.decode(bytearray(codec.encode(m))) for m in sonar)
    assert ds.get_type() == "DISTANCE_SENSOR" and ds.current_distance == 50 and ds.orientation == 0
    assert od.get_type() == "OBSTACLE_DISTANCE" and od.distances[0] == 50 and od.frame == 12
    assert len(od.distances) == 72


class _Vehicle:
    """What SnapshotBuilder.proximity reads of a vehicle: only ``sonar_health``, if any."""

    def __init__(self, sonar_health: object = None) -> None:
        if sonar_health is not None:
            self.sonar_health = sonar_health


def noted(builder: SnapshotBuilder, t: float, **override: float) -> None:
    samples = []
    for mount in RING.mounts:
        d = override.get(f"s{mount.sensor_id}", 1.0)
        samples.append(RangeSample(time_s=t, sensor_id=mount.sensor_id, distance_m=d, echo=True))
    builder.note_samples(list(samples), None)


def proximity_bits(state: SensorState) -> tuple[bool, bool, bool]:
    present, enabled, health = sys_status_sensor_bits(SensorHealth(proximity=state))
    bit = mav.MAV_SYS_STATUS_SENSOR_PROXIMITY
    return bool(present & bit), bool(enabled & bit), bool(health & bit)


def test_proximity_absent_without_a_ring() -> None:
    builder = SnapshotBuilder()
    builder.note_samples([RangeSample(time_s=0.0, sensor_id=0, distance_m=1.0, echo=True)], None)
    assert builder.proximity(_Vehicle(), 0.0) == SENSOR_ABSENT
    assert builder.sonar_readings() == ()
    assert builder.unknown_sonar_samples == 1


def test_proximity_healthy_only_while_every_sonar_reports_plausibly() -> None:
    builder = SnapshotBuilder(ring=RING)
    v = _Vehicle()
    assert proximity_bits(builder.proximity(v, 0.0)) == (True, True, False)  # none yet
    noted(builder, 0.0)
    assert proximity_bits(builder.proximity(v, 0.5)) == (True, True, True)
    assert proximity_bits(builder.proximity(v, 1.01)) == (True, True, False)  # all stale
    noted(builder, 1.0, s3=math.nan)
    assert proximity_bits(builder.proximity(v, 1.0)) == (True, True, False)
    noted(builder, 1.2, s3=0.0)  # stuck at 0: below the sensor's 2 cm minimum
    assert proximity_bits(builder.proximity(v, 1.2)) == (True, True, False)
    noted(builder, 1.4)
    assert proximity_bits(builder.proximity(v, 1.4)) == (True, True, True)
    # One sonar goes silent: unhealthy once its last reading is older than 1 s.
    builder.note_samples(
        [
            RangeSample(time_s=2.3, sensor_id=m.sensor_id, distance_m=1.0, echo=True)
            for m in RING.mounts
            if m.sensor_id != 4
        ],
        None,
    )
    assert proximity_bits(builder.proximity(v, 2.3)) == (True, True, True)
    assert proximity_bits(builder.proximity(v, 2.41)) == (True, True, False)
    # The readings reach the snapshot with their mounts.
    readings = {r.mount.sensor_id: r for r in builder.sonar_readings()}
    assert readings[4].time_s == 1.4 and readings[0].time_s == 2.3


@pytest.mark.parametrize(
    ("verdict", "healthy"),
    [
        (True, True),
        (False, False),
        ({0: True, 1: False}, False),
        ({0: True, 1: True}, True),
        (lambda: False, False),
        (SensorState(present=True, enabled=True, healthy=False), False),
    ],
)
def test_the_vehicles_own_sonar_verdict_counts(verdict: object, healthy: bool) -> None:
    builder = SnapshotBuilder(ring=RING)
    noted(builder, 0.0)
    assert builder.proximity(_Vehicle(verdict), 0.0).healthy is healthy


# -- TIMESYNC and the banner ------------------------------------------------------------------


def test_timesync_request_is_answered_on_its_link_with_our_time_a_reply_is_not() -> None:
    service = make(links=(QGC, MAVSDK))
    service.messages_to_send(0.0)
    service.receive(frame(Timesync(tc1=0, ts1=123_456_789)), QGC, 0.5)
    assert service.messages_to_send(0.5) == [
        Outgoing(message=Timesync(tc1=500_000_000, ts1=123_456_789), to=QGC)
    ]
    service.receive(frame(Timesync(tc1=777, ts1=1)), QGC, 0.6)  # a reply: nothing to say
    assert service.messages_to_send(0.6) == []


def test_each_link_sends_its_own_timesync_request_every_ten_seconds() -> None:
    service = make(links=(QGC,), snapshot=None)
    service.add_link(MAVSDK, 3.0)
    steps = run(service, 0.0, 25.0)
    requests = [
        (round(now, 2), o.to, o.message)
        for now, out in steps
        for o in out
        if isinstance(o.message, Timesync)
    ]
    assert requests == [
        (10.0, QGC, Timesync(tc1=0, ts1=10_000_000_001)),  # our time in ns + our system id
        (13.0, MAVSDK, Timesync(tc1=0, ts1=13_000_000_001)),
        (20.0, QGC, Timesync(tc1=0, ts1=20_000_000_001)),
        (23.0, MAVSDK, Timesync(tc1=0, ts1=23_000_000_001)),
    ]
    assert service.message_interval(Timesync.MSG_ID, QGC) is None  # not a stream


def test_a_parameter_download_gets_the_banner_first_on_its_link_only() -> None:
    identity = dataclasses.replace(IDENTITY, banner="ArduRover V4.7.0-dev (52aafa0d)")
    service = TelemetryService(identity, 0.0)
    service.add_link(QGC, 0.0)
    service.add_link(MAVSDK, 0.0)
    service.messages_to_send(0.0)
    service.receive(frame(ParamRequestList(target_system=1, target_component=1)), QGC, 0.5)
    service.receive(frame(ParamRequestList(target_system=2, target_component=1)), MAVSDK, 0.5)
    out = service.messages_to_send(0.5)
    assert [(o.message, o.to) for o in out] == [
        (Statustext(severity=6, text="ArduRover V4.7.0-dev (52aafa0d)", id=0, chunk_seq=0), QGC)
    ]
    plain = make(links=(QGC,))
    plain.messages_to_send(0.0)
    plain.receive(frame(ParamRequestList(target_system=1, target_component=1)), QGC, 0.5)
    assert plain.messages_to_send(0.5) == []  # no banner given: none sent


def test_message_interval_as_get_message_interval_reports_it() -> None:
    service = make(links=(QGC,))
    assert service.message_interval(Attitude.MSG_ID, QGC) == 1_000_000
    assert service.message_interval(Attitude.MSG_ID, "udp:new") == 1_000_000  # the defaults
    assert service.message_interval(HomePosition.MSG_ID, QGC) == 1_000_000
    assert service.message_interval(ExtendedSysState.MSG_ID, QGC) == -1  # only on request
    assert service.message_interval(AutopilotVersion.MSG_ID, QGC) == -1
    assert service.message_interval(Heartbeat.MSG_ID, QGC) == 1_000_000
    assert service.message_interval(99_999, QGC) is None
    service.set_message_interval(Attitude.MSG_ID, -1, QGC)
    assert service.message_interval(Attitude.MSG_ID, QGC) == -1
