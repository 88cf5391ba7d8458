"""The companion's end of the board link, fed frames as the board sends them (PROTOCOL.md)."""

from __future__ import annotations

import math

from autopilot.messages import (
    BatterySample,
    GpsSample,
    ImuSample,
    RangeSample,
    ThrottleSteeringCommand,
    WheelCommand,
    WheelSample,
)
from mavlink_bridge.board import board_protocol as bp
from mavlink_bridge.board.board_link import MAX_QUEUED_SAMPLES, BoardLink
from mavlink_bridge.wire.codec import Codec
from mavlink_bridge.wire.messages import (
    BatteryStatus,
    DistanceSensor,
    GpsRawInt,
    Heartbeat,
    Message,
    ScaledImu,
    SetActuatorControlTarget,
    Statustext,
    SysStatus,
    WheelDistance,
)


def board_bytes(*messages: Message, component: int = bp.BOARD_COMPONENT_ID) -> bytes:
    codec = Codec(bp.BOARD_SYSTEM_ID, component)
    return b"".join(codec.encode(m) for m in messages)


def heartbeat(frame: bp.BoardFrame) -> Heartbeat:
    return Heartbeat(
        type=bp.MAV_TYPE_ONBOARD_CONTROLLER,
        autopilot=bp.MAV_AUTOPILOT_INVALID,
        base_mode=0,
        custom_mode=int(frame),
        system_status=4,
        mavlink_version=3,
    )


IMU = ScaledImu(
    time_boot_ms=1, xacc=0, yacc=0, zacc=-1000, xgyro=0, ygyro=0, zgyro=100, xmag=200, ymag=0,
    zmag=400,
)  # fmt: skip


def test_board_messages_become_samples_stamped_on_arrival() -> None:
    link = BoardLink()
    gps = GpsRawInt(
        time_usec=5, fix_type=3, lat=409558500, lon=-768845000, alt=140000, eph=120, epv=0xFFFF,
        vel=100, cog=9000, satellites_visible=9,
    )  # fmt: skip
    wheels = WheelDistance(time_usec=7, count=2, distance=(1.0, 1.5) + (0.0,) * 14)
    sonar = DistanceSensor(
        time_boot_ms=9, min_distance=2, max_distance=200, current_distance=201, type=1, id=4,
        orientation=1, covariance=255,
    )  # fmt: skip
    link.receive(board_bytes(IMU, gps, wheels, sonar), now=12.5)
    samples = link.samples()
    assert [type(s) for s in samples] == [ImuSample, GpsSample, WheelSample, RangeSample]
    assert all(s.time_s == 12.5 for s in samples)
    imu, fix, wheel, rng = samples
    assert isinstance(imu, ImuSample) and math.isclose(imu.gyro_z_radps, 0.1)
    assert isinstance(fix, GpsSample) and math.isclose(fix.vel_e_mps, 1.0, abs_tol=1e-9)
    assert wheel == WheelSample(time_s=12.5, left_m=1.0, right_m=1.5)
    assert rng == RangeSample(time_s=12.5, sensor_id=4, distance_m=2.0, echo=False)
    assert link.samples() == []  # taken once
    assert link.heard_s == 12.5 and link.stats.samples == 4


def test_frames_from_another_component_and_bad_messages_are_counted_not_used() -> None:
    link = BoardLink()
    link.receive(board_bytes(IMU, component=1), now=1.0)
    one_wheel = WheelDistance(time_usec=0, count=1, distance=(1.0,) * 16)
    link.receive(board_bytes(one_wheel), now=1.0)
    link.receive(b"\xfd\x09garbage that is not a frame" * 3, now=1.0)
    assert link.samples() == []
    assert link.stats.ignored == 1 and link.stats.invalid == 1
    assert link.heard_s is None


def test_the_queue_is_bounded_dropping_the_oldest() -> None:
    link = BoardLink()
    extra = 37
    for i in range(MAX_QUEUED_SAMPLES + extra):
        link.receive(board_bytes(IMU), now=float(i))
    samples = link.samples()
    assert len(samples) == MAX_QUEUED_SAMPLES
    assert samples[0].time_s == float(extra)
    assert link.stats.overflow == extra


def test_status_battery_and_texts() -> None:
    link = BoardLink()
    battery = BatteryStatus(
        id=0, battery_function=0, type=0, temperature=0, voltages=(11100,) + (0xFFFF,) * 9,
        current_battery=250, current_consumed=12, energy_consumed=-1, battery_remaining=90,
    )  # fmt: skip
    status = SysStatus(
        onboard_control_sensors_present=0x7, onboard_control_sensors_enabled=0x7,
        onboard_control_sensors_health=0x3, load=0, voltage_battery=11100, current_battery=250,
        battery_remaining=90, drop_rate_comm=0, errors_comm=5, errors_count1=6, errors_count2=7,
        errors_count3=8, errors_count4=9,
    )  # fmt: skip
    text = Statustext(severity=4, text="Board: compass not answering")
    link.receive(board_bytes(heartbeat(bp.BoardFrame.ACKERMANN), battery, status, text), now=3.0)
    assert link.battery_sample() == BatterySample(
        time_s=3.0, voltage_v=11.1, current_a=2.5, consumed_mah=12.0, remaining_pct=90.0
    )
    assert link.battery_sample() is None
    got = link.status()
    assert got.frame is bp.BoardFrame.ACKERMANN and got.system_status == 4
    assert (got.sensors_present, got.sensors_health) == (0x7, 0x3)
    assert (got.errors_comm, got.unknown_messages, got.refused_commands) == (5, 6, 7)
    assert (got.watchdog_stops, got.overruns) == (8, 9)
    assert link.take_texts() == [(4, "Board: compass not answering")]
    assert link.take_texts() == []


def sent_messages(chunks: list[bytes]) -> list[Message]:
    codec = Codec(200, 200)
    return [f.message for chunk in chunks for f in codec.parse(chunk)]


def test_each_setpoint_goes_out_at_once_with_a_heartbeat_each_second() -> None:
    chunks: list[bytes] = []

    def send(data: bytes) -> bool:
        chunks.append(data)
        return True

    link = BoardLink(send)
    for k in range(60):  # 1.2 s at 50 Hz
        link.apply(WheelCommand(time_s=k * 0.02, left_norm=0.5, right_norm=-0.25))
    messages = sent_messages(chunks)
    commands = [m for m in messages if isinstance(m, SetActuatorControlTarget)]
    beats = [m for m in messages if isinstance(m, Heartbeat)]
    assert len(commands) == 60 and len(beats) == 2
    first = commands[0]
    assert (first.target_system, first.target_component, first.group_mlx) == (1, 158, 1)
    assert first.controls[:2] == (0.5, -0.25)
    assert commands[-1].time_usec == round(59 * 0.02 * 1e6)
    assert link.stats.commands_sent == 60 and link.stats.send_failures == 0


def test_a_setpoint_the_board_cannot_drive_is_announced_once() -> None:
    link = BoardLink(lambda data: True)
    link.receive(board_bytes(heartbeat(bp.BoardFrame.DIFFERENTIAL)), now=0.0)
    for k in range(3):
        link.apply(ThrottleSteeringCommand(time_s=k * 0.02, throttle_norm=0.1, steering_norm=0.0))
    texts = link.take_texts()
    assert len(texts) == 1
    assert "differential" in texts[0][1] and "FRAME_CLASS" in texts[0][1]


def test_a_send_that_fails_is_counted() -> None:
    link = BoardLink(lambda data: False)
    link.apply(WheelCommand(time_s=0.0, left_norm=0.0, right_norm=0.0))
    assert link.stats.send_failures == 1


def test_a_board_text_of_no_known_severity_is_counted_not_forwarded() -> None:
    link = BoardLink()
    link.receive(board_bytes(Statustext(severity=36, text="Board: odd")), now=0.0)
    assert link.take_texts() == []
    assert link.stats.invalid == 1
