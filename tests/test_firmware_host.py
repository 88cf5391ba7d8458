"""The board firmware (``firmware/src``) compiled for the host and driven in virtual time.

Each test builds a board at power-on (its own copy of the host library), sets up its
surroundings (IMU and compass registers, GPS sentences on UART1, sonar echoes, encoder
edges, the battery ADC), runs the firmware's loop on the virtual clock and reads what the
board sent on UART0 with the project's codec, as the companion does. PROTOCOL.md is the
contract checked here: rates, scaling, the actuator mapping, the watchdog, bad input.
"""

from __future__ import annotations

import collections
import ctypes
import dataclasses
import itertools
import math
import os
import random
import struct
from collections.abc import Iterator
from pathlib import Path

import pytest
from firmware_host import (
    HMC5883L,
    HW_HBRIDGE_ON,
    HW_ICR1,
    HW_ICR4,
    HW_OCR1A,
    HW_OCR1B,
    HW_OCR4A,
    HW_OCR4B,
    HW_PCINT2_ON,
    HW_PCMSK2,
    HW_SERVO_ON,
    HW_WDT_KICKS,
    HW_WDT_ON,
    MPU6050,
    NMEA_ABSURD,
    NMEA_BAD_CHECKSUM,
    NMEA_GGA,
    NMEA_OTHER,
    NMEA_RMC,
    PIN_A0,
    PIN_HB_IN1,
    PIN_HB_IN2,
    PIN_HB_IN3,
    PIN_HB_IN4,
    PIN_SONAR_TRIG_FIRST,
    FirmwareBuildError,
    HostBoard,
    actuator,
    as_floats,
    build_host_libraries,
    nmea,
    source_hash,
    toolchain_missing,
)
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.generator.mavcrc import x25crc

from autopilot.mavlink_enums import MavSysStatusSensor
from autopilot.messages import ThrottleSteeringCommand, WheelCommand
from autopilot.seed_kalman import AngleBiasKalman
from mavlink_bridge.board import board_protocol as bp
from mavlink_bridge.wire import messages as msgs

SENSOR_GYRO = MavSysStatusSensor.SENSOR_3D_GYRO
SENSOR_ACCEL = MavSysStatusSensor.SENSOR_3D_ACCEL
SENSOR_MAG = MavSysStatusSensor.SENSOR_3D_MAG
SENSOR_GPS = MavSysStatusSensor.SENSOR_GPS
SENSOR_MOTORS = MavSysStatusSensor.SENSOR_MOTOR_OUTPUTS
SENSOR_PROXIMITY = MavSysStatusSensor.SENSOR_PROXIMITY
ALL_SENSORS = (
    SENSOR_GYRO | SENSOR_ACCEL | SENSOR_MAG | SENSOR_GPS | SENSOR_MOTORS | SENSOR_PROXIMITY
)
STANDBY, ACTIVE, CRITICAL = 3, 4, 5
SONAR_MAX_CM = 200
NO_ECHO_CM = SONAR_MAX_CM + 1
CM_PER_US = 0.01715  # sound at 343 m/s, there and back
FIXTURE = HealthCheck.function_scoped_fixture  # the session's libraries, not per example


@pytest.fixture(scope="session")
def libs() -> dict[str, Path]:
    missing = toolchain_missing()
    if missing:
        if os.environ.get("CI"):
            pytest.fail(f"the host toolchain is missing in CI: {', '.join(missing)}")
        pytest.skip(f"host toolchain missing: {', '.join(missing)}")
    try:
        return build_host_libraries()
    except FirmwareBuildError as error:
        pytest.fail(f"host build failed:\n{error}")


def make_board(
    libs: dict[str, Path],
    frame: str = "differential",
    *,
    start_us: int = 0,
    imu: bool = True,
    mag: bool = True,
    setup: bool = True,
) -> HostBoard:
    """A board with level, still sensors, the nose to north, a 13.9 V pack."""
    board = HostBoard(libs[frame], start_us=start_us)
    board.set_imu(accel=(0, 0, 8192), gyro=(0, 0, 0), temp=0)
    board.set_mag((218, 0, -490))
    board.lib.host_adc_set(PIN_A0, 500)
    board.lib.host_i2c_present(MPU6050, int(imu))
    board.lib.host_i2c_present(HMC5883L, int(mag))
    for i in range(7):
        board.lib.host_sonar_set(i, 1, round(150 / CM_PER_US))  # everything at 1.5 m
    if setup:
        board.setup()
    return board


@pytest.fixture
def board(libs: dict[str, Path]) -> HostBoard:
    return make_board(libs)


def hhmmss(t_s: float) -> str:
    t = 12 * 3600 + t_s
    return f"{int(t // 3600):02d}{int(t % 3600 // 60):02d}{t % 60:05.2f}"


def gps_epoch(t_s: float, *, quality: int = 1) -> bytes:
    """RMC then GGA of one epoch at 48°07.038' N, 11°31.000' E, 545.4 m."""
    when = hhmmss(t_s)
    rmc = f"GPRMC,{when},A,4807.038000,N,01131.000000,E,10.0,84.40,230394,003.1,W,A"
    if quality == 0:
        gga = f"GPGGA,{when},,,,,0,00,,,M,,M,,"
    else:
        gga = f"GPGGA,{when},4807.038000,N,01131.000000,E,{quality},08,0.90,545.4,M,46.9,M,,"
    return nmea(rmc) + nmea(gga)


def drive(
    board: HostBoard,
    seconds: float,
    *,
    command: tuple[float, float] | None = (0.0, 0.0),
    group: int = 1,
    gps: bool = True,
    step_s: float = 0.02,
    period_us: int = 1000,
) -> None:
    """Run with the companion's 50 Hz commands and a 5 Hz GPS, as in normal operation."""
    steps = round(seconds / step_s)
    for k in range(steps):
        t = board.now_us / 1e6
        if command is not None:
            board.send(actuator(command, group=group))
        if gps and k % round(0.2 / step_s) == 0:
            board.feed(gps_epoch(t), port=1)
        board.run(step_s, period_us)


def sys_status(board: HostBoard) -> msgs.SysStatus:
    return board.last(msgs.SysStatus)


# ---- build ------------------------------------------------------------------------


@pytest.mark.slow
def test_host_build_is_cached_by_source_hash(libs: dict[str, Path]) -> None:
    assert source_hash() == source_hash()
    assert build_host_libraries() == libs  # found in the cache, not rebuilt
    for path in libs.values():
        assert path.parent.name == source_hash()


# ---- start-up -------------------------------------------------------------------------


def test_startup_stops_motors_and_announces_itself(libs: dict[str, Path]) -> None:
    board = make_board(libs)
    assert board.hw(HW_HBRIDGE_ON) == 1
    assert board.hw(HW_ICR4) == 400
    assert (board.hw(HW_OCR4A), board.hw(HW_OCR4B)) == (0, 0)
    assert [board.pin(p) for p in (PIN_HB_IN1, PIN_HB_IN2, PIN_HB_IN3, PIN_HB_IN4)] == [0] * 4
    assert board.hw(HW_WDT_ON) == 1
    assert board.lib.host_serial_baud(0) == 115200
    assert board.lib.host_serial_baud(1) == 38400
    assert board.lib.host_i2c_clock_hz() == 400000
    # the MPU-6050 woken and set to +-500 deg/s and +-4 g; the HMC5883L to 1.3 Ga, continuous
    assert board.lib.host_i2c_reg(MPU6050, 0x6B) == 0x01
    assert board.lib.host_i2c_reg(MPU6050, 0x1B) == 0x08
    assert board.lib.host_i2c_reg(MPU6050, 0x1C) == 0x08
    assert board.lib.host_i2c_reg(HMC5883L, 0x01) == 0x20
    assert board.lib.host_i2c_reg(HMC5883L, 0x02) == 0x00
    board.run(1.5)
    assert board.texts()[0] == "Board: firmware 0.1.0, differential frame"
    assert "Board: reset by watchdog" not in board.texts()
    hb = board.last(msgs.Heartbeat)
    assert (hb.type, hb.autopilot, hb.base_mode, hb.custom_mode) == (18, 8, 0, 0)
    # every frame: MAVLink 2, unsigned, from system 1 component 158, good CRC
    assert board.frames
    assert all((f.src_system, f.src_component, f.signed) == (1, 158, False) for f in board.frames)
    assert all(f.raw[0] == 0xFD for f in board.frames)
    assert board.board_codec.stats.bad_crc == 0
    assert board.board_codec.stats.v1 == 0
    assert board.hw(HW_OCR4A) == 0  # still stopped: no command yet


def test_ackermann_startup_is_neutral(libs: dict[str, Path]) -> None:
    board = make_board(libs, "ackermann")
    assert board.hw(HW_SERVO_ON) == 1
    assert board.hw(HW_HBRIDGE_ON) == 0
    assert board.hw(HW_ICR1) == 39999
    assert (board.hw(HW_OCR1A), board.hw(HW_OCR1B)) == (3000, 3000)  # 1500 us
    board.run(1.1)
    assert board.texts()[0] == "Board: firmware 0.1.0, ackermann frame"
    assert board.last(msgs.Heartbeat).custom_mode == 1
    servo = board.last(msgs.ServoOutputRaw)
    assert (servo.servo1_raw, servo.servo3_raw) == (1500, 1500)


def test_reset_by_watchdog_is_announced_at_startup(libs: dict[str, Path]) -> None:
    board = make_board(libs, setup=False)
    board.lib.host_set_reset_by_watchdog(1)
    board.setup()
    board.run(1.0)
    texts = board.texts()
    assert texts[:2] == ["Board: firmware 0.1.0, differential frame", "Board: reset by watchdog"]
    assert board.hw(HW_OCR4A) == 0


# ---- rates and scaling ------------------------------------------------------------------


def test_stream_rates_match_the_protocol(board: HostBoard) -> None:
    drive(board, 1.0)
    board.clear()
    start = board.now_us
    drive(board, 10.0)
    seconds = (board.now_us - start) / 1e6
    assert seconds == pytest.approx(10.0)
    counts = collections.Counter(type(f.message) for f in board.frames)
    assert counts[msgs.Heartbeat] == pytest.approx(10, abs=1)
    assert counts[msgs.ScaledImu] == pytest.approx(500, abs=1)
    assert counts[msgs.Attitude] == pytest.approx(100, abs=1)
    assert counts[msgs.WheelDistance] == pytest.approx(200, abs=1)
    assert counts[msgs.ServoOutputRaw] == pytest.approx(100, abs=1)
    assert counts[msgs.SysStatus] == pytest.approx(10, abs=1)
    assert counts[msgs.BatteryStatus] == pytest.approx(10, abs=1)
    assert counts[msgs.GpsRawInt] == 50  # one per GGA
    # seven sonars, each every 180 ms
    assert counts[msgs.DistanceSensor] == pytest.approx(7 * 10 / 0.18, abs=7)
    imu_times = [m.time_boot_ms for m in board.messages(msgs.ScaledImu)]
    assert {b - a for a, b in itertools.pairwise(imu_times)} == {20}
    # the stream fits the link: about 7 kB/s of 11.5, nothing ever waited for the UART
    rate_bps = sum(len(f.raw) for f in board.frames) / seconds
    assert 6000 < rate_bps < 8000
    assert board.lib.host_serial_blocked_writes(0) == 0
    assert board.lib.host_serial_rx_overflows(0) == 0
    assert board.board_codec.stats.bad_crc == 0
    assert sys_status(board).errors_count4 == 0  # no loop overrun
    # load: the longest pass of each second, per mille of the 10 ms budget
    assert 0 < sys_status(board).load < 200


def test_scaled_imu_units_and_body_frame(board: HostBoard) -> None:
    # chip axes X forward, Y left, Z up; SCALED_IMU is forward, right, down
    board.set_imu(accel=(4096, -2048, 8192), gyro=(655, -131, 1310), temp=-1000)
    board.set_mag((1090, 545, -2180))
    board.run(0.1)
    imu = board.last(msgs.ScaledImu)
    assert (imu.xacc, imu.yacc, imu.zacc) == (500, 250, -1000)  # mG
    # 655 LSB = 10 deg/s = 174.5 mrad/s; 131 LSB = 2 deg/s = 34.9 mrad/s
    assert (imu.xgyro, imu.ygyro, imu.zgyro) == (175, 35, -349)
    assert (imu.xmag, imu.ymag, imu.zmag) == (1000, -500, 2000)  # mgauss
    assert imu.temperature == round(-1000 / 340 * 100 + 3653)  # cdegC


def test_battery_voltage_scaling(board: HostBoard) -> None:
    board.lib.host_adc_set(PIN_A0, 600)
    board.run(2.0)
    expected_mv = round(600 * 5000 / 1023 * 5.7)
    status = sys_status(board)
    assert status.voltage_battery == expected_mv
    assert (status.current_battery, status.battery_remaining) == (-1, -1)
    battery = board.last(msgs.BatteryStatus)
    assert battery.voltages == (expected_mv,) + (65535,) * 9
    assert (battery.id, battery.current_battery, battery.current_consumed) == (0, -1, -1)
    assert battery.battery_remaining == -1


def test_sys_status_sensor_bits_when_all_is_well(board: HostBoard) -> None:
    drive(board, 2.5)
    status = sys_status(board)
    assert status.onboard_control_sensors_present == ALL_SENSORS
    assert status.onboard_control_sensors_enabled == ALL_SENSORS
    assert status.onboard_control_sensors_health == ALL_SENSORS
    counters = (status.errors_comm, status.errors_count1, status.errors_count2)
    assert (*counters, status.errors_count3, status.errors_count4) == (0, 0, 0, 0, 0)


@pytest.mark.parametrize("frame", ["differential", "ackermann"])
def test_the_companions_conversions_read_the_board(libs: dict[str, Path], frame: str) -> None:
    """mavlink_bridge.board.board_protocol (the page's both ends in Python) reads the board."""
    board = make_board(libs, frame)
    board_frame = bp.BoardFrame.DIFFERENTIAL if frame == "differential" else bp.BoardFrame.ACKERMANN
    setpoint: WheelCommand | ThrottleSteeringCommand = (
        WheelCommand(time_s=0.0, left_norm=0.5, right_norm=-0.25)
        if frame == "differential"
        else ThrottleSteeringCommand(time_s=0.0, throttle_norm=0.5, steering_norm=-0.25)
    )
    board.encoder_ticks("left", 250)
    board.encoder_ticks("right", 100)
    for k in range(60):
        board.send(bp.command_message(setpoint, board.now_us))
        if k % 10 == 0:
            board.feed(gps_epoch(board.now_us / 1e6), port=1)
        board.run(0.02)
    hb = board.last(msgs.Heartbeat)
    assert (hb.type, hb.autopilot) == (bp.MAV_TYPE_ONBOARD_CONTROLLER, bp.MAV_AUTOPILOT_INVALID)
    assert hb.custom_mode == int(board_frame)
    assert {(f.src_system, f.src_component) for f in board.frames} == {
        (bp.BOARD_SYSTEM_ID, bp.BOARD_COMPONENT_ID)
    }
    imu = bp.imu_sample(board.last(msgs.ScaledImu), 0.0)
    assert imu.accel_z_mps2 == pytest.approx(-9.80665, abs=0.01)
    assert (imu.mag_x_ga, imu.mag_y_ga, imu.mag_z_ga) == pytest.approx((0.2, 0.0, 0.45), abs=1e-3)
    gps = bp.gps_sample(board.last(msgs.GpsRawInt), 0.0)
    assert (gps.lat_deg, gps.lon_deg) == pytest.approx((48.1173, 11 + 31 / 60), abs=1e-7)
    assert (gps.alt_m, gps.hdop, gps.satellites) == pytest.approx((545.4, 0.9, 8))
    assert math.hypot(gps.vel_n_mps, gps.vel_e_mps) == pytest.approx(5.14, abs=0.01)
    wheels = bp.wheel_sample(board.last(msgs.WheelDistance), 0.0)
    assert wheels is not None
    assert (wheels.left_m, wheels.right_m) == pytest.approx((0.5, 0.2))
    ranges = [bp.range_sample(m, 0.0) for m in board.messages(msgs.DistanceSensor)]
    assert {(r.echo, round(r.distance_m, 2)) for r in ranges} == {(True, 1.5)}
    battery = bp.battery_sample(board.last(msgs.BatteryStatus), 0.0)
    assert battery is not None
    assert battery.voltage_v == pytest.approx(500 * 5 / 1023 * 5.7, abs=1e-3)
    # SERVO_OUTPUT_RAW is what the simulated board sends for the same command
    expected = bp.servo_message(setpoint, 0)
    got = board.last(msgs.ServoOutputRaw)
    assert dataclasses.replace(got, time_usec=0) == expected
    status = sys_status(board)
    assert (status.errors_comm, status.errors_count1, status.errors_count2) == (0, 0, 0)


# ---- commands and the actuator mapping ------------------------------------------------------


def test_differential_command_mapping(board: HostBoard) -> None:
    drive(board, 0.5, command=(0.5, -0.25))
    assert (board.hw(HW_OCR4A), board.hw(HW_OCR4B)) == (200, 100)  # of 400
    assert [board.pin(p) for p in (PIN_HB_IN1, PIN_HB_IN2)] == [1, 0]  # left forward
    assert [board.pin(p) for p in (PIN_HB_IN3, PIN_HB_IN4)] == [0, 1]  # right backward
    servo = board.last(msgs.ServoOutputRaw)
    assert (servo.servo1_raw, servo.servo3_raw) == (1750, 1375)
    others = (servo.servo2_raw, servo.servo4_raw, servo.servo5_raw, servo.servo8_raw)
    assert others == (0, 0, 0, 0)
    # out of range: clamped
    drive(board, 0.2, command=(1.7, -3.0))
    assert (board.hw(HW_OCR4A), board.hw(HW_OCR4B)) == (400, 400)
    servo = board.last(msgs.ServoOutputRaw)
    assert (servo.servo1_raw, servo.servo3_raw) == (2000, 1000)
    # zero: both bridge inputs low
    drive(board, 1.2, command=(0.0, 0.0))
    assert [board.pin(p) for p in (PIN_HB_IN1, PIN_HB_IN2, PIN_HB_IN3, PIN_HB_IN4)] == [0] * 4
    assert board.last(msgs.Heartbeat).system_status == ACTIVE


def test_ackermann_command_mapping(libs: dict[str, Path]) -> None:
    board = make_board(libs, "ackermann")
    drive(board, 0.5, command=(0.5, -0.3), group=0)
    assert board.hw(HW_OCR1B) == 3500  # ESC: 1750 us in half microseconds
    assert board.hw(HW_OCR1A) == 2700  # steering: 1350 us
    servo = board.last(msgs.ServoOutputRaw)
    assert (servo.servo1_raw, servo.servo3_raw) == (1350, 1750)  # steering, throttle
    drive(board, 0.2, command=(-2.0, 0.0011), group=0)
    assert board.hw(HW_OCR1B) == 2000  # clamped to -1: 1000 us
    assert board.hw(HW_OCR1A) == 3001  # 0.5 us resolution
    # the H-bridge of the other frame is never driven
    assert board.hw(HW_HBRIDGE_ON) == 0
    assert sys_status(board).errors_count2 == 0


@pytest.mark.parametrize("frame", ["differential", "ackermann"])
def test_command_of_the_other_frame_is_refused_and_announced_once(
    libs: dict[str, Path], frame: str
) -> None:
    board = make_board(libs, frame)
    ours, other = (1, 0) if frame == "differential" else (0, 1)  # group_mlx
    drive(board, 0.2, command=(0.4, 0.4), group=ours)
    applied = (board.hw(HW_OCR4A), board.hw(HW_OCR1B))
    for _ in range(5):
        board.send(actuator((-1.0, -1.0), group=other))
        board.run(0.02)
    board.run(0.2)
    assert (board.hw(HW_OCR4A), board.hw(HW_OCR1B)) == applied  # the last good one holds
    refusal = f"Board: refused group {other} (frame {frame})"
    assert board.texts().count(refusal) == 1
    board.run(1.0)
    assert sys_status(board).errors_count2 == 5
    # a good command re-arms the announcement
    drive(board, 0.1, command=(0.1, 0.1), group=ours)
    board.send(actuator((0.0, 0.0), group=other))
    board.run(0.5)
    assert board.texts().count(refusal) == 2


def test_non_finite_command_is_refused(board: HostBoard) -> None:
    drive(board, 0.2, command=(0.25, 0.25))
    for bad in ((math.nan, 0.5), (0.5, math.inf), (-math.inf, 0.5)):
        board.send(actuator(bad))
        board.run(0.02)
    assert (board.hw(HW_OCR4A), board.hw(HW_OCR4B)) == (100, 100)  # the last good one holds
    # controls[2..7] are ignored, whatever they hold
    board.send(actuator((0.5, 0.75, 0, 0, 0, -math.inf, math.nan)))
    board.run(0.02)
    assert (board.hw(HW_OCR4A), board.hw(HW_OCR4B)) == (200, 300)
    board.run(1.0)
    assert board.texts().count("Board: refused command: NaN or infinite control") == 1
    assert sys_status(board).errors_count2 == 3


def test_command_addressed_elsewhere_is_ignored(board: HostBoard) -> None:
    for target in ((2, 158), (1, 1), (255, 0)):
        board.send(actuator((0.8, 0.8), target_system=target[0], target_component=target[1]))
        board.run(0.05)
    assert board.hw(HW_OCR4A) == 0
    # broadcast addresses are obeyed
    board.send(actuator((0.8, 0.8), target_system=0, target_component=0))
    board.run(0.05)
    assert board.hw(HW_OCR4A) == 320
    board.run(1.0)
    assert sys_status(board).errors_count2 == 0


# ---- the motor watchdog -------------------------------------------------------------------


def test_watchdog_stops_motors_within_half_a_second_whatever_else_arrives(
    board: HostBoard,
) -> None:
    drive(board, 1.0, command=None)
    board.pin_log()
    board.send(actuator((0.6, 0.6)))
    garbage = random.Random(6).randbytes(40)
    for k in range(20):  # 1 s of heartbeats, garbage, refused and misaddressed commands
        if k % 4 == 0:
            board.feed(gps_epoch(board.now_us / 1e6), port=1)
        board.send(
            msgs.Heartbeat(
                type=10, autopilot=3, base_mode=1, custom_mode=0, system_status=4, mavlink_version=3
            )
        )
        board.feed(garbage)
        board.send(actuator((0.6, 0.6), group=0), actuator((0.6, 0.6), target_component=1))
        board.send(actuator((math.nan, 0.6)))
        board.run(0.05)
    drive(board, 1.1, command=None)
    in1 = [(t, level) for t, pin, level in board.pin_log() if pin == PIN_HB_IN1]
    assert [level for _, level in in1] == [1, 0]
    applied_us, stopped_us = in1[0][0], in1[1][0]
    assert 499_000 <= stopped_us - applied_us <= 500_000
    assert (board.hw(HW_OCR4A), board.hw(HW_OCR4B)) == (0, 0)
    texts = board.texts()
    assert texts.count("Board: watchdog stop") == 1
    assert sys_status(board).errors_count3 == 1
    assert board.last(msgs.Heartbeat).system_status == STANDBY
    servo = board.last(msgs.ServoOutputRaw)
    assert (servo.servo1_raw, servo.servo3_raw) == (1500, 1500)
    # the next good command resumes at once
    board.send(actuator((0.3, 0.3)))
    board.run(0.02)
    assert board.hw(HW_OCR4A) == 120
    board.run(0.2)
    assert board.texts()[-1] == "Board: commands resumed"


def test_watchdog_in_the_ackermann_frame_centres_steering(libs: dict[str, Path]) -> None:
    board = make_board(libs, "ackermann")
    drive(board, 0.2, command=None)
    board.send(actuator((0.5, 0.5), group=0))  # 55 bytes: applied 4.8 ms later
    board.run(0.01)
    assert board.hw(HW_OCR1B) == 3500
    board.run(0.48)
    assert board.hw(HW_OCR1B) == 3500
    board.run(0.02)
    assert (board.hw(HW_OCR1A), board.hw(HW_OCR1B)) == (3000, 3000)


def test_motors_stay_stopped_until_the_first_good_command(board: HostBoard) -> None:
    for _ in range(10):
        board.send(actuator((0.5, 0.5), group=0))
        board.run(0.05)
    assert board.hw(HW_OCR4A) == 0
    assert "Board: watchdog stop" not in board.texts()
    assert board.last(msgs.Heartbeat).system_status in (STANDBY, CRITICAL)


def test_heartbeat_system_status(board: HostBoard) -> None:
    drive(board, 3.0, command=None)
    assert board.last(msgs.Heartbeat).system_status == STANDBY
    drive(board, 1.5)
    assert board.last(msgs.Heartbeat).system_status == ACTIVE
    drive(board, 1.5, command=None)
    assert board.last(msgs.Heartbeat).system_status == STANDBY
    board.lib.host_i2c_present(HMC5883L, 0)
    drive(board, 1.5)
    assert board.last(msgs.Heartbeat).system_status == CRITICAL


def test_hardware_watchdog_is_kicked_every_loop(board: HostBoard) -> None:
    kicks = board.hw(HW_WDT_KICKS)
    board.run(2.0, period_us=2000)
    assert board.hw(HW_WDT_KICKS) - kicks == 1000
    assert board.lib.host_wdt_max_gap_us() <= 2000 + 1000  # far inside its 250 ms


# ---- bad input on the link ---------------------------------------------------------------


def test_corrupt_frame_is_counted_and_the_next_one_obeyed(board: HostBoard) -> None:
    frame = bytearray(board.codec.encode(actuator((0.9, 0.9))))
    frame[15] ^= 0x40  # a payload bit
    board.feed(bytes(frame))
    board.send(actuator((0.25, 0.25)))
    board.run(0.1)
    assert board.hw(HW_OCR4A) == 100
    board.run(1.0)
    assert sys_status(board).errors_comm == 1


def test_a_frame_cut_short_is_dropped_after_a_gap(board: HostBoard) -> None:
    board.feed(board.codec.encode(actuator((0.9, 0.9)))[:30])
    board.run(0.1)  # nothing more comes for 100 ms: that frame was cut
    board.send(actuator((0.25, 0.25)))
    board.run(0.05)
    assert board.hw(HW_OCR4A) == 100  # the next frame is not swallowed by the cut one
    board.feed(b"\xfd")  # a lone start byte in the noise
    board.run(0.1)
    board.send(actuator((0.5, 0.5)))
    board.run(0.05)
    assert board.hw(HW_OCR4A) == 200
    board.run(1.0)
    assert sys_status(board).errors_comm == 2


def test_truncated_frames_and_garbage_are_counted_and_survived(board: HostBoard) -> None:
    rng = random.Random(1)
    cut = board.codec.encode(actuator((0.9, 0.9)))[:20]
    board.feed(cut)
    for _ in range(40):
        board.feed(rng.randbytes(rng.randrange(1, 300)))
        board.feed(board.codec.encode(actuator((0.9, 0.9)))[: rng.randrange(1, 40)])
        board.run(0.05)
    board.run(0.5)  # whatever half frame is pending gets completed by what follows
    board.send(actuator((0.25, 0.25)), actuator((0.5, 0.25)), actuator((0.5, 0.5)))
    board.run(0.1)
    assert board.hw(HW_OCR4A) == 200  # the last command, obeyed
    board.run(1.0)
    status = sys_status(board)
    assert status.errors_comm >= 40
    # the board kept its schedule through it all
    assert board.board_codec.stats.bad_crc == 0
    assert board.lib.host_serial_rx_overflows(0) == 0
    imu_times = [m.time_boot_ms for m in board.messages(msgs.ScaledImu)]
    assert {b - a for a, b in itertools.pairwise(imu_times)} == {20}


@pytest.mark.slow
@settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(data=st.lists(st.binary(min_size=1, max_size=400), min_size=1, max_size=6))
def test_arbitrary_bytes_never_upset_the_board(libs: dict[str, Path], data: list[bytes]) -> None:
    board = make_board(libs)
    for chunk in data:
        board.feed(chunk)
        board.run(0.05)
    board.run(1.2)  # whatever half frame the bytes left is completed or refuted by now
    board.clear()
    board.send(actuator((0.5, 0.5)))
    board.run(0.1)
    assert board.hw(HW_OCR4A) == 200
    board.run(1.0)
    assert board.messages(msgs.Heartbeat)
    assert len(board.messages(msgs.ScaledImu)) == pytest.approx(55, abs=1)
    assert board.board_codec.stats.bad_crc == 0
    assert board.lib.host_serial_blocked_writes(0) == 0


@settings(
    max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(raw=st.binary(max_size=120))
def test_nmea_parser_takes_any_bytes(libs: dict[str, Path], raw: bytes) -> None:
    board = _parser_board(libs)
    out = (ctypes.c_int32 * 10)()
    result = board.lib.host_nmea_parse(raw.replace(b"\0", b" "), out)
    assert result in (0, NMEA_GGA, NMEA_RMC, NMEA_OTHER, NMEA_BAD_CHECKSUM, NMEA_ABSURD)
    if result == NMEA_GGA:
        assert abs(out[1]) <= 900_000_000
        assert abs(out[2]) <= 1_800_000_000


_parser_boards: dict[str, HostBoard] = {}


def _parser_board(libs: dict[str, Path]) -> HostBoard:
    """One library copy for the parser probes (they keep no state between calls)."""
    if "parser" not in _parser_boards:
        _parser_boards["parser"] = make_board(libs, setup=False)
    return _parser_boards["parser"]


def test_unhandled_unknown_and_mavlink1_frames(board: HostBoard) -> None:
    # a good frame of a common.xml message the board does not handle: errors_count1
    board.send(msgs.ParamRequestList(target_system=1, target_component=158))
    # a well-formed frame of an id common.xml does not define: no CRC extra, errors_comm
    body = struct.pack("<BBBBBBHB", 4, 0, 0, 7, 1, 1, 5000, 0) + b"\x01\x02\x03\x04"
    crc = x25crc(body[1:]).crc
    board.feed(body[:0] + b"\xfd" + body[1:] + struct.pack("<H", crc))
    # a MAVLink 1 SET_ACTUATOR_CONTROL_TARGET: ignored
    v2 = board.codec.encode(actuator((0.9, 0.9)))
    payload = v2[10:-2].ljust(43, b"\x00")
    header = bytes([len(payload), 0, 1, 1, 139])
    crc1 = x25crc(header + payload + bytes([168])).crc
    board.feed(b"\xfe" + header + payload + struct.pack("<H", crc1))
    board.run(1.1)
    status = sys_status(board)
    assert board.hw(HW_OCR4A) == 0
    assert status.errors_count1 == 1
    assert status.errors_comm == 1
    assert status.errors_count2 == 0


@pytest.mark.parametrize("period_us", [1000, 5000])
def test_command_flood_keeps_the_loop_and_sensor_rates(
    libs: dict[str, Path], period_us: int
) -> None:
    board = make_board(libs)
    drive(board, 1.0, period_us=period_us)
    board.clear()
    rng = random.Random(period_us)
    stream = bytearray()
    last = (0.0, 0.0)
    while len(stream) < 5 * 11520:  # 5 s of line at 115200 baud, back to back
        last = (round(rng.uniform(-1, 1), 3), round(rng.uniform(-1, 1), 3))
        stream += board.codec.encode(actuator(last))
        if rng.random() < 0.1:
            stream += bytes(b for b in rng.randbytes(30) if b not in (0xFD, 0xFE))
    start_us = board.now_us
    board.feed(bytes(stream))
    for k in range(52):  # the GPS goes on meanwhile
        if k % 10 == 0:
            board.feed(gps_epoch(board.now_us / 1e6), port=1)
        board.run(0.1, period_us)
    seconds = (board.now_us - start_us) / 1e6
    assert board.lib.host_serial_wire_pending(0) == 0  # all of it has arrived...
    assert board.lib.host_serial_rx_overflows(0) == 0  # ...and been read in time
    left = round(400 * abs(last[0]))
    assert board.hw(HW_OCR4A) == left  # the newest command counts
    imu = board.messages(msgs.ScaledImu)
    assert len(imu) == pytest.approx(50 * seconds, abs=1)
    times = [m.time_boot_ms for m in imu]
    assert {b - a for a, b in itertools.pairwise(times)} == {20}
    assert len(board.messages(msgs.Heartbeat)) == pytest.approx(seconds, abs=1)
    sonar_readings = len(board.messages(msgs.DistanceSensor))
    assert sonar_readings == pytest.approx(7 * seconds / 0.18, abs=7)
    assert board.lib.host_serial_blocked_writes(0) == 0
    assert sys_status(board).errors_count4 == 0
    assert sys_status(board).errors_count3 == 0  # the flood never let the watchdog trip


def test_loop_overruns_are_counted(board: HostBoard) -> None:
    board.lib.host_i2c_stall_us(3000)  # four transfers per IMU sample: 12 ms loops
    board.run(2.0)
    assert sys_status(board).errors_count4 > 40
    assert sys_status(board).load == 1000
    assert board.lib.host_wdt_max_gap_us() < 250_000


# ---- GPS -----------------------------------------------------------------------------------


def test_gga_and_rmc_make_gps_raw_int(board: HostBoard) -> None:
    board.run(0.1)
    fed_us = board.now_us
    board.feed(gps_epoch(0.0), port=1)
    board.run(0.1)
    gps = board.last(msgs.GpsRawInt)
    assert gps.fix_type == 3
    assert gps.lat == 480000000 + (7038000 + 3) // 6  # 48°07.038' N
    assert gps.lon == 110000000 + (31000000 + 3) // 6  # 11°31.000' E
    assert gps.alt == 545400
    assert (gps.eph, gps.epv) == (90, 65535)
    assert gps.vel == round(10 * 51.4444)  # 10 knots in cm/s
    assert gps.cog == 8440
    assert gps.satellites_visible == 8
    assert fed_us < gps.time_usec < fed_us + 60_000  # when the GGA arrived
    board.run(1.0)
    assert sys_status(board).onboard_control_sensors_health & SENSOR_GPS
    assert "Board: GPS recovered" in board.texts()


def test_southern_western_fix_without_rmc(board: HostBoard) -> None:
    board.feed(nmea("GNGGA,010203.00,3351.123456,S,15112.5,W,2,12,1.25,-12.5,M,,M,,"), port=1)
    board.run(0.2)
    gps = board.last(msgs.GpsRawInt)
    assert gps.fix_type == 3
    assert gps.lat == -(330000000 + (51123456 + 3) // 6)
    assert gps.lon == -(1510000000 + (12500000 + 3) // 6)
    assert (gps.alt, gps.eph, gps.satellites_visible) == (-12500, 125, 12)
    assert (gps.vel, gps.cog) == (65535, 65535)  # no RMC of that epoch


def test_bad_and_absurd_sentences_are_dropped(board: HostBoard) -> None:
    good = nmea("GPGGA,120000.00,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,")
    bad_checksum = bytearray(good)
    bad_checksum[good.index(b"4807") + 3] ^= 0x01
    sentences = [
        bytes(bad_checksum),
        nmea("GPGGA,120000.00,9107.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,"),
        nmea("GPGGA,120000.00,4807.038,N,18131.000,E,1,08,0.9,545.4,M,46.9,M,,"),
        nmea("GPGGA,120000.00,4807.038,N,01131.000,E,1,08,0.0,545.4,M,46.9,M,,"),
        nmea("GPGGA,120000.00,4807.038,N,01131.000,E,1,08,-1.0,545.4,M,46.9,M,,"),
        b"$GPGGA,120000.00,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,\r\n",
    ]
    for _ in range(3):
        for sentence in sentences:
            board.feed(sentence, port=1)
        board.run(0.3)
    board.run(2.0)
    assert all(m.fix_type < 3 for m in board.messages(msgs.GpsRawInt))
    assert not sys_status(board).onboard_control_sensors_health & SENSOR_GPS


def test_no_fix_for_two_seconds_marks_gps_unhealthy(board: HostBoard) -> None:
    drive(board, 2.0)
    assert sys_status(board).onboard_control_sensors_health & SENSOR_GPS
    last_fix_us = board.last(msgs.GpsRawInt).time_usec
    board.clear()
    drive(board, 4.0, gps=False)
    assert board.texts() == ["Board: GPS lost"]
    assert not sys_status(board).onboard_control_sensors_health & SENSOR_GPS
    reports = board.messages(msgs.GpsRawInt)
    assert [m.fix_type for m in reports] == [1] * len(reports)
    # the first "no fix" 2 s after the last fix, then one a second
    assert 2_000_000 <= reports[0].time_usec - last_fix_us < 2_002_000
    gaps = [b.time_usec - a.time_usec for a, b in itertools.pairwise(reports)]
    assert gaps and all(abs(gap - 1_000_000) < 2_000 for gap in gaps)
    # a GGA without a fix: reported as such at once
    board.feed(gps_epoch(10.0, quality=0), port=1)
    board.run(0.1)
    last = board.last(msgs.GpsRawInt)
    assert (last.fix_type, last.lat, last.lon, last.eph) == (1, 0, 0, 65535)


def test_gps_that_never_spoke_reports_no_gps(board: HostBoard) -> None:
    board.run(2.5)
    assert {m.fix_type for m in board.messages(msgs.GpsRawInt)} == {0}


@pytest.mark.parametrize(
    ("sentence", "result", "fields"),
    [
        (
            "GPGGA,123519.00,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,",
            NMEA_GGA,
            {0: 1, 1: 481173000, 2: 115166667, 3: 545400, 4: 90, 5: 8, 6: 4531900},
        ),
        ("GPGGA,123519,,,,,0,,,,,,,,", NMEA_GGA, {0: 0, 4: 65535, 5: 255}),
        ("GLGGA,000000,0000.0000,S,00000.000,W,1,4,99.99,0,M,,M,,", NMEA_GGA, {1: 0, 4: 9999}),
        ("GPGGA,123519,4860.000,N,01131.000,E,1,08,0.9,545.4,M,,M,,", NMEA_ABSURD, {}),
        ("GPGGA,123519,4807.038,X,01131.000,E,1,08,0.9,545.4,M,,M,,", NMEA_ABSURD, {}),
        ("GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,,M,,M,,", NMEA_ABSURD, {}),
        ("GPGGA,123519,4807.038,N,01131.000,E,1,100,0.9,5,M,,M,,", NMEA_ABSURD, {}),
        ("GPGGA,253519,4807.038,N,01131.000,E,1,08,0.9,5,M,,M,,", NMEA_ABSURD, {}),
        ("GPGGA,123519,-4807.038,N,01131.000,E,1,08,0.9,5,M,,M,,", NMEA_ABSURD, {}),
        ("GPGGA,123519,9000.000,N,18000.000,E,1,08,0.9,5,M,,M,,", NMEA_GGA, {1: 900000000}),
        ("GPGGA,123519,9000.001,N,01131.000,E,1,08,0.9,5,M,,M,,", NMEA_ABSURD, {}),
        (
            "GPRMC,123519,A,4807.038,N,01131.000,E,022.4,084.4,230394,003.1,W",
            NMEA_RMC,
            {0: 1, 7: round(22.4 * 51.4444), 8: 8440},
        ),
        ("GPRMC,123519,A,4807.038,N,01131.000,E,,360.0,230394,,", NMEA_RMC, {7: 65535, 8: 0}),
        ("GPRMC,123519,V,,,,,,,230394,,", NMEA_RMC, {0: 0, 7: 65535, 8: 65535}),
        ("GPRMC,123519,A,4807.038,N,01131.000,E,1.0,400.0,230394,,", NMEA_ABSURD, {}),
        ("GPRMC,123519,A,4807.038,N,01131.000,E,5000.0,1.0,230394,,", NMEA_ABSURD, {}),
        ("GPGSV,3,1,11,03,03,111,00,04,15,270,00,06,01,010,00,13,06,292,00", NMEA_OTHER, {}),
    ],
)
def test_nmea_parser(
    libs: dict[str, Path], sentence: str, result: int, fields: dict[int, int]
) -> None:
    board = make_board(libs, setup=False)
    out = (ctypes.c_int32 * 10)()
    assert board.lib.host_nmea_parse(nmea(sentence), out) == result
    for index, value in fields.items():
        assert out[index] == value, index


@pytest.mark.parametrize(
    "raw",
    [
        b"$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*00\r\n",
        b"$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,\r\n",
        b"$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*4\r\n",
        b"$GPGGA," + b"1" * 90 + b"*00\r\n",
    ],
)
def test_nmea_parser_refuses_bad_checksums(libs: dict[str, Path], raw: bytes) -> None:
    board = make_board(libs, setup=False)
    out = (ctypes.c_int32 * 10)()
    assert board.lib.host_nmea_parse(raw, out) == NMEA_BAD_CHECKSUM


def test_nmea_checksum_in_lower_case_hex_is_fine(libs: dict[str, Path]) -> None:
    board = make_board(libs, setup=False)
    out = (ctypes.c_int32 * 10)()
    sentence = nmea("GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,").lower()
    sentence = sentence.replace(b"gpgga", b"GPGGA").replace(b",n,", b",N,").replace(b",e,", b",E,")
    sentence = sentence.replace(b",m,", b",M,")
    assert board.lib.host_nmea_parse(sentence, out) == NMEA_GGA


# ---- sonars ------------------------------------------------------------------------------


def test_sonar_slots_group_sonars_at_least_90_degrees_apart(board: HostBoard) -> None:
    slots = [board.lib.host_sonar_slot_members(s) for s in range(board.lib.host_sonar_slot_count())]
    assert [sorted(i for i in range(8) if m >> i & 1) for m in slots] == [[0, 3], [1, 4], [2, 5, 6]]


def test_sonar_firing_schedule_and_trigger_pulses(board: HostBoard) -> None:
    board.run(0.1)
    board.pin_log()
    board.run(1.8)
    log = [(t, pin - PIN_SONAR_TRIG_FIRST, level) for t, pin, level in board.pin_log()]
    log = [e for e in log if 0 <= e[1] < 8]
    rises: dict[int, list[int]] = collections.defaultdict(list)
    for t, sonar, level in log:
        if level:
            rises[t].append(sonar)
    # every pulse is 10 us long
    highs = {(s, t) for t, s, level in log if level}
    for t, s, level in log:
        if not level:
            assert (s, t - 10) in highs
    times = sorted(rises)
    assert {b - a for a, b in itertools.pairwise(times)} == {60_000}  # 60 ms slots
    groups = [sorted(rises[t]) for t in times]
    cycle = [[0, 3], [1, 4], [2, 5, 6]]
    start = cycle.index(groups[0])
    assert groups == [cycle[(start + k) % 3] for k in range(len(groups))]
    for i in range(7):
        assert board.lib.host_sonar_short_triggers(i) == 0
        assert board.lib.host_sonar_triggers(i) > 0
    assert board.lib.host_sonar_triggers(7) == 0  # not fitted
    assert board.hw(HW_PCINT2_ON) == 1
    assert board.hw(HW_PCMSK2) == 0x7F


def test_sonar_echo_times_to_distance(board: HostBoard) -> None:
    distances_cm = [2, 37, 80, 123, 150, 199, 200]
    for i, d in enumerate(distances_cm):
        board.lib.host_sonar_set(i, 1, round(d / CM_PER_US))
    board.run(0.5)
    board.clear()
    board.run(0.54)
    readings = board.messages(msgs.DistanceSensor)
    by_id = {m.id: m for m in readings}
    assert sorted(by_id) == list(range(7))
    assert [by_id[i].current_distance for i in range(7)] == distances_cm
    assert [by_id[i].orientation for i in range(7)] == [7, 7, 0, 1, 1, 6, 2]
    for m in readings:
        assert (m.min_distance, m.max_distance, m.type, m.covariance) == (2, 200, 1, 255)
    assert collections.Counter(m.id for m in readings) == {i: 3 for i in range(7)}


def test_sonar_without_echo_or_beyond_range_reads_max_plus_one(board: HostBoard) -> None:
    board.lib.host_sonar_set(0, 0, 0)  # never answers
    board.lib.host_sonar_set(1, 1, round(250 / CM_PER_US))  # beyond the practical maximum
    board.lib.host_sonar_set(2, 1, 38_000)  # the HC-SR04's own timeout pulse
    board.run(1.0)
    by_id = {m.id: m.current_distance for m in board.messages(msgs.DistanceSensor)}
    assert (by_id[0], by_id[1], by_id[2]) == (NO_ECHO_CM,) * 3
    assert sys_status(board).onboard_control_sensors_health & SENSOR_PROXIMITY


def test_sonar_echo_stuck_high_is_reported_and_recovers(board: HostBoard) -> None:
    board.run(0.5)
    board.lib.host_sonar_set(2, 2, 0)  # echo line stuck high
    board.run(1.5)
    assert "Board: sonar 2 echo stuck high" in board.texts()
    assert not sys_status(board).onboard_control_sensors_health & SENSOR_PROXIMITY
    assert board.last(msgs.Heartbeat).system_status == CRITICAL
    assert [m.current_distance for m in board.messages(msgs.DistanceSensor) if m.id == 2][-1] == (
        NO_ECHO_CM
    )
    board.lib.host_sonar_set(2, 1, round(100 / CM_PER_US))
    board.run(1.5)
    assert "Board: sonar 2 echo back" in board.texts()
    assert sys_status(board).onboard_control_sensors_health & SENSOR_PROXIMITY
    assert [m.current_distance for m in board.messages(msgs.DistanceSensor) if m.id == 2][-1] == 100


def test_sonar_echo_longer_than_its_slot_is_stuck(board: HostBoard) -> None:
    board.lib.host_sonar_set(4, 1, 70_000)
    board.run(1.5)
    assert "Board: sonar 4 echo stuck high" in board.texts()
    assert not sys_status(board).onboard_control_sensors_health & SENSOR_PROXIMITY
    assert board.lib.host_irq_while_disabled() == 0


# ---- wheel encoders ---------------------------------------------------------------------------


def test_encoders_count_quadrature_ticks_into_wheel_distance(board: HostBoard) -> None:
    board.run(0.2)
    board.encoder_ticks("left", 250)
    board.encoder_ticks("right", -100)
    board.run(0.1)
    wheels = board.last(msgs.WheelDistance)
    assert wheels.count == 2
    assert wheels.distance[0] == 0.5  # 250 ticks at 500 per metre
    assert wheels.distance[1] == pytest.approx(-0.2, abs=1e-6)
    assert wheels.distance[2:] == (0.0,) * 14
    board.encoder_ticks("left", -50)
    board.run(0.1)
    assert board.last(msgs.WheelDistance).distance[0] == pytest.approx(0.4, abs=1e-6)
    times = [m.time_usec for m in board.messages(msgs.WheelDistance)]
    assert times == sorted(times)


@pytest.mark.parametrize("value", [0.0, -0.0, 0.5, -0.2, 123.456, 1e-40, -3.4e38, math.inf])
def test_wheel_distance_doubles_are_built_exactly(libs: dict[str, Path], value: float) -> None:
    board = make_board(libs, setup=False)
    as_f32 = struct.unpack("<f", struct.pack("<f", value))[0]
    expected = struct.unpack("<Q", struct.pack("<d", as_f32))[0]
    assert board.lib.host_double_bits(value) == expected


# ---- I2C devices that stop answering -------------------------------------------------------------


def test_imu_that_stops_answering_is_reported_retried_and_recovered(board: HostBoard) -> None:
    board.set_imu(accel=(100, 200, 8192), gyro=(10, 20, 30))
    drive(board, 1.0)
    board.lib.host_i2c_present(MPU6050, 0)
    board.run(0.1)
    attempts = board.lib.host_i2c_transfers(MPU6050)
    drive(board, 5.0)
    assert 4 <= board.lib.host_i2c_transfers(MPU6050) - attempts <= 6  # once a second
    assert board.texts().count("Board: IMU not answering") == 1
    board.clear()
    drive(board, 1.0)
    imu = board.last(msgs.ScaledImu)
    zeros = (imu.xacc, imu.yacc, imu.zacc, imu.xgyro, imu.ygyro, imu.zgyro)
    assert zeros == (0,) * 6
    assert imu.xmag != 0  # the compass still answers
    assert len(board.messages(msgs.ScaledImu)) == pytest.approx(50, abs=1)
    health = sys_status(board).onboard_control_sensors_health
    assert health & (SENSOR_GYRO | SENSOR_ACCEL | SENSOR_MAG) == SENSOR_MAG
    assert board.last(msgs.Heartbeat).system_status == CRITICAL
    board.lib.host_i2c_present(MPU6050, 1)
    drive(board, 2.0)
    assert "Board: IMU answering again" in board.texts()
    assert board.last(msgs.ScaledImu).zacc == -1000
    assert sys_status(board).onboard_control_sensors_health == ALL_SENSORS
    assert board.last(msgs.Heartbeat).system_status == ACTIVE


def test_compass_missing_at_startup_is_reported(libs: dict[str, Path]) -> None:
    board = make_board(libs, mag=False)
    board.run(1.5)
    assert "Board: compass not answering" in board.texts()
    imu = board.last(msgs.ScaledImu)
    assert (imu.xmag, imu.ymag, imu.zmag) == (0, 0, 0)
    assert imu.zacc == -1000
    health = sys_status(board).onboard_control_sensors_health
    assert health & (SENSOR_GYRO | SENSOR_ACCEL | SENSOR_MAG) == SENSOR_GYRO | SENSOR_ACCEL
    board.lib.host_i2c_present(HMC5883L, 1)
    board.run(1.5)
    assert "Board: compass answering again" in board.texts()
    assert board.last(msgs.ScaledImu).xmag == 200


# ---- the yaw filter against the Python reference -------------------------------------------------


def recorded_stream(n: int, seed: int) -> Iterator[tuple[float, int, tuple[int, int, int]]]:
    """(true yaw deg, raw gyro z, raw compass X, Y, Z) of a rover weaving across ±180°.

    The gyro has a bias and noise, the compass noise; raw values in the chips' axes
    (X forward, Y left, Z up), as the MPU-6050 and HMC5883L registers hold them.
    """
    rng = random.Random(seed)
    for k in range(n):
        t = 0.02 * k
        yaw = 170.0 + 30.0 * math.sin(0.5 * t)
        rate = 15.0 * math.cos(0.5 * t)  # deg/s, clockwise
        gyro_raw = -round((rate + 0.8 + rng.gauss(0, 0.3)) * 65.5)  # chip Z is up
        h = 0.2 * 1090
        x = round(h * math.cos(math.radians(yaw)) + rng.gauss(0, 2))
        y = round(h * math.sin(math.radians(yaw)) + rng.gauss(0, 2))  # chip Y is left
        yield yaw, gyro_raw, (x, y, -490)


def test_kalman_step_by_step_matches_the_python_reference(libs: dict[str, Path]) -> None:
    board = make_board(libs, setup=False)
    rng = random.Random(3)
    n = 3000
    angles = [
        ((170 + 30 * math.sin(0.01 * k) + rng.gauss(0, 2)) + 180) % 360 - 180 for k in range(n)
    ]
    rates = [0.3 * math.cos(0.01 * k) * 50 + 0.7 + rng.gauss(0, 0.5) for k in range(n)]
    dts = [0.02 + 0.005 * rng.random() for _ in range(n)]
    out_angle, out_bias, out_rate = as_floats([0.0] * n), as_floats([0.0] * n), as_floats([0.0] * n)
    board.lib.host_kalman_run(
        1,
        angles[0],
        n,
        as_floats(angles),
        as_floats(rates),
        as_floats(dts),
        out_angle,
        out_bias,
        out_rate,
    )
    kf = AngleBiasKalman(wrap=True)
    kf.set_angle(angles[0])
    worst = 0.0
    for k in range(n):
        kf.update(angles[k], rates[k], dts[k])
        worst = max(worst, abs((out_angle[k] - kf.angle_deg + 180) % 360 - 180))
        assert out_bias[k] == pytest.approx(kf.bias_degps, abs=1e-3)
        assert out_rate[k] == pytest.approx(kf.rate_degps, abs=1e-3)
    assert worst < 1e-3
    assert min(out_angle) >= -180.0
    assert max(out_angle) < 180.0


@pytest.mark.parametrize("x", [0.0, 179.999, 180.0, -180.0, 540.0, -540.0, 359.5, -181.25, 1e6])
def test_wrap_matches_the_python_reference(libs: dict[str, Path], x: float) -> None:
    board = make_board(libs, setup=False)
    x32 = struct.unpack("<f", struct.pack("<f", x))[0]
    kf = AngleBiasKalman(wrap=True)
    kf.set_angle(x32)
    assert board.lib.host_wrap_deg(x32) == pytest.approx(kf.angle_deg, abs=1e-9)


def test_attitude_matches_the_python_reference_on_a_recorded_stream(board: HostBoard) -> None:
    n = 1000  # 20 s at 50 Hz
    # setup() ends just before the first sample is due: each 20 ms chunk below
    # starts with one sample, taken from the registers set before it
    kf = AngleBiasKalman(wrap=True)
    expected: dict[int, tuple[float, float]] = {}
    truth: dict[int, float] = {}
    for k, (yaw, gyro_raw, field) in enumerate(recorded_stream(n, seed=11)):
        board.set_imu(gyro=(0, 0, gyro_raw))
        board.set_mag(field)
        t_ms = board.now_us // 1000
        board.run(0.02)
        heading = math.degrees(math.atan2(field[1], field[0]))  # atan2(-right, forward)
        rate = -gyro_raw / 65.5
        if k == 0:
            kf.set_angle(heading)
        else:
            kf.update(heading, rate, 0.02)
        expected[t_ms] = (kf.angle_deg, kf.rate_degps)
        truth[t_ms] = yaw
    attitudes = [a for a in board.messages(msgs.Attitude) if a.time_boot_ms in expected]
    assert len(attitudes) >= 190
    for a in attitudes:
        angle, rate = expected[a.time_boot_ms]
        diff = (math.degrees(a.yaw) - angle + 180) % 360 - 180
        assert abs(diff) < 1e-3
        assert math.degrees(a.yawspeed) == pytest.approx(rate, abs=1e-3)
        assert -math.pi < a.yaw <= math.pi
        assert (a.roll, a.pitch, a.rollspeed, a.pitchspeed) == (0.0, 0.0, 0.0, 0.0)
    # and it does estimate: within a few degrees of the truth once settled
    late = [a for a in attitudes if a.time_boot_ms > 11_000]
    assert (
        max(abs((math.degrees(a.yaw) - truth[a.time_boot_ms] + 180) % 360 - 180) for a in late) < 5
    )


# ---- time ----------------------------------------------------------------------------------------


def test_board_time_survives_the_micros_wrap(libs: dict[str, Path]) -> None:
    start = 2**32 - 1_000_000  # micros() wraps one second after start-up
    board = make_board(libs, start_us=start)
    drive(board, 0.5)
    board.clear()
    drive(board, 1.5, command=(0.5, 0.5))
    times = [m.time_usec for m in board.messages(msgs.WheelDistance)]
    assert times == sorted(times)
    assert times[-1] > 2**32
    assert times[-1] == pytest.approx(board.now_us, abs=60_000)
    assert board.hw(HW_OCR4A) == 200  # commands kept flowing across the wrap
    board.run(0.6)
    assert board.hw(HW_OCR4A) == 0  # and the watchdog still trips after it
