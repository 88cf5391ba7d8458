"""Firmware in the loop (:mod:`sitl.firmware_board`, ``firmware/sim/harness.c``).

Three layers. Pure checks of the conversions (raw registers, NMEA, outputs to
setpoints) need nothing. The harness is then checked peripheral by peripheral with its
own small AVR test program (``firmware/sim/testprog``), which answers one-letter
commands on UART0 with what it read on each pin. Last, the board's real firmware
(``make -C firmware mega``) runs end to end: MAVLink frames built and parsed by the
project's codec go in and out of its UART0 while the simulated world moves.

All of it runs in simulated time, in lockstep (the harness never reads a clock); the
only wall-clock bounds are the harness's reply timeouts. Without the toolchain (gcc,
make, avr-gcc, libsimavr) the harness tests skip, except under CI, where they fail.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import shutil
import subprocess
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
from conftest import SCENARIO_HOME

from autopilot.geodesy import LocalFrame
from autopilot.mavlink_enums import MavSysStatusSensor
from autopilot.messages import (
    GpsFixType,
    GpsSample,
    ImuSample,
    ThrottleSteeringCommand,
    WheelCommand,
)
from autopilot.vehicle_model import Ackermann, DifferentialDrive, VehicleModel
from mavlink_bridge.wire.codec import Codec, Frame
from mavlink_bridge.wire.messages import (
    Attitude,
    CommandAck,
    CommandLong,
    DistanceSensor,
    GpsRawInt,
    Heartbeat,
    Message,
    MissionCurrent,
    MissionItemReached,
    ScaledImu,
    SetActuatorControlTarget,
    Statustext,
    SysStatus,
    WheelDistance,
)
from sitl.board import SimulatedBoard
from sitl.firmware_board import (
    DIVIDER,
    FirmwareBoard,
    FirmwareBoardError,
    HarnessReply,
    imu_registers,
    nmea_sentences,
    throttle_steering_command,
    wheel_command,
)
from sitl.mavlink_sitl import LockstepSitl
from sitl.scenario import load_scenario
from sitl.scenarios import bundled
from sitl.sensors import GRAVITY_MPS2, PROFILES
from sitl.sonar import default_sonar, nearest_echo
from sitl.world import Circle, World

REPO = Path(__file__).resolve().parents[1]
BUILD = REPO / "firmware" / "build"
HARNESS = BUILD / "sim" / "rover-harness"
TESTPROG = BUILD / "sim" / "testprog.elf"
ROVER_ELF = BUILD / "mega" / "rover.elf"
ROVER_ACKERMANN_ELF = BUILD / "mega-ackermann" / "rover.elf"
GCS_BEAT = Heartbeat(
    type=6, autopilot=8, base_mode=0, custom_mode=0, system_status=4, mavlink_version=3
)
FRAME = LocalFrame(SCENARIO_HOME)
YAW_RAD = math.radians(30.0)


def _unavailable(reason: str) -> None:
    """Skip, except under CI, where a missing toolchain is a failure."""
    if os.environ.get("CI"):
        pytest.fail(f"{reason} (CI is set: nothing here may be skipped)")
    pytest.skip(reason)


def _missing_tools() -> str | None:
    for tool in ("make", "cc", "avr-gcc"):
        if shutil.which(tool) is None:
            return f"{tool} not found (apt: build-essential gcc-avr avr-libc)"
    if not Path("/usr/include/simavr/sim_avr.h").is_file():
        return "libsimavr headers not found (apt: libsimavr-dev)"
    return None


def _make(*args: str) -> None:
    done = subprocess.run(
        ["make", "--no-print-directory", *args],
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    if done.returncode != 0:
        pytest.fail(f"make {' '.join(args)} failed:\n{done.stdout}\n{done.stderr}")


@pytest.fixture(scope="module")
def harness() -> Path:
    missing = _missing_tools()
    if missing:
        _unavailable(missing)
    _make("-C", str(REPO / "firmware" / "sim"))
    return HARNESS


@pytest.fixture(scope="module")
def rover_elf(harness: Path) -> Path:
    if not (REPO / "firmware" / "Makefile").is_file():
        _unavailable("firmware/Makefile is not there yet: no firmware to run")
    _make("-C", str(REPO / "firmware"), "mega")
    if not ROVER_ELF.is_file():
        pytest.fail(f"make -C firmware mega did not produce {ROVER_ELF}")
    return ROVER_ELF


@pytest.fixture(scope="module")
def rover_ackermann_elf(rover_elf: Path) -> Path:
    _make("-C", str(REPO / "firmware"), "mega", "FRAME=ackermann")
    if not ROVER_ACKERMANN_ELF.is_file():
        pytest.fail(f"make -C firmware mega FRAME=ackermann did not produce {ROVER_ACKERMANN_ELF}")
    return ROVER_ACKERMANN_ELF


def sim_board(
    model: VehicleModel | None = None,
    world: World | None = None,
    *,
    sonar: bool = True,
    yaw_rad: float = YAW_RAD,
    profile: str = "ideal",
) -> SimulatedBoard:
    model = model or DifferentialDrive()
    # A world without declination: these tests read the chips' registers against the
    # field's own components.
    sensors = dataclasses.replace(PROFILES[profile], mag_declination_from_location=False)
    return SimulatedBoard(
        model,
        world or World(),
        FRAME,
        sensors,
        np.random.default_rng(7),
        start_yaw_rad=yaw_rad,
        sonar=default_sonar(model) if sonar else None,
    )


# ---------------------------------------------------------------------------------------
# Pure conversions.


def _reply(**fields: int) -> HarnessReply:
    base = dict.fromkeys(HarnessReply.__dataclass_fields__, 0)
    base["avr_time_s"] = 0
    base.update(fields)
    return HarnessReply(**base)


def test_imu_registers_use_the_pages_scales() -> None:
    sample = ImuSample(
        time_s=0.0,
        gyro_x_radps=0.0,
        gyro_y_radps=-0.1,
        gyro_z_radps=math.radians(100.0),
        accel_x_mps2=GRAVITY_MPS2,
        accel_y_mps2=-0.5 * GRAVITY_MPS2,
        accel_z_mps2=-GRAVITY_MPS2,
        mag_x_ga=0.2,
        mag_y_ga=-3.0,  # beyond the chip's range
        mag_z_ga=0.45,
    )
    mpu, mag = imu_registers(sample)
    # The chips' axes are forward, left, up: y and z change sign.
    assert mpu[:3] == (8192, 4096, 8192)
    assert mpu[6] == -6550  # 100 °/s at 65.5 LSB/(°/s)
    assert mpu[5] == round(math.degrees(0.1) * 65.5)
    assert mag == (218, -4096, -490)  # 1090 LSB/gauss; -4096 is the overflow code


def _checksum_ok(sentence: bytes) -> bool:
    body, _, tail = sentence.partition(b"*")
    x = 0
    for byte in body[1:]:
        x ^= byte
    return tail[:2] == f"{x:02X}".encode() and tail[2:] == b"\r\n"


def _fix(**changes: float) -> GpsSample:
    values: dict[str, float] = dict(
        time_s=12.5,
        lat_deg=-40.95585,
        lon_deg=-76.8845,
        alt_m=140.04,
        vel_n_mps=1.0,
        vel_e_mps=1.0,
        hdop=0.8,
    )
    values.update(changes)
    return GpsSample(
        fix_type=GpsFixType.FIX_3D,
        satellites=9,
        time_s=values["time_s"],
        lat_deg=values["lat_deg"],
        lon_deg=values["lon_deg"],
        alt_m=values["alt_m"],
        vel_n_mps=values["vel_n_mps"],
        vel_e_mps=values["vel_e_mps"],
        hdop=values["hdop"],
    )


def test_nmea_sentences_are_rmc_and_gga_with_checksums() -> None:
    text = nmea_sentences(_fix(), 3661.25)
    rmc, gga = text.split(b"\r\n")[:2]
    assert all(_checksum_ok(s + b"\r\n") for s in (gga, rmc))
    g = gga.decode().split("*")[0].split(",")
    assert g[:7] == ["$GPGGA", "010101.25", "4057.35100", "S", "07653.07000", "W", "1"]
    assert g[7:10] == ["09", "0.80", "140.0"]
    r = rmc.decode().split("*")[0].split(",")
    assert r[1:7] == ["010101.25", "A", "4057.35100", "S", "07653.07000", "W"]
    assert float(r[7]) == pytest.approx(math.sqrt(2.0) * 3600 / 1852, abs=1e-3)
    assert float(r[8]) == pytest.approx(45.0)
    no_fix = nmea_sentences(_fix(lat_deg=math.nan), 0.0)
    assert b",V," in no_fix and b",0," in no_fix
    assert all(_checksum_ok(s + b"\r\n") for s in no_fix.split(b"\r\n")[:2])


def test_minutes_that_round_to_sixty_carry_into_the_degrees() -> None:
    text = nmea_sentences(_fix(lat_deg=10.9999999999, lon_deg=-7.0), 0.0).decode()
    assert ",1100.00000,N," in text and ",00700.00000,W," in text


def test_h_bridge_registers_become_a_wheel_command() -> None:
    # Phase-correct PWM mode 10, TOP = ICR4 = 400, both outputs non-inverting.
    timer = {"tccr4a": 0xA2, "tccr4b": 0x11, "icr4": 400}
    r = _reply(ocr4a=200, ocr4b=100, porta=0b1001, ddra=0x0F, **timer)
    assert wheel_command(r, 1.0) == WheelCommand(time_s=1.0, left_norm=0.5, right_norm=-0.25)
    # Both direction pins equal (brake), or not outputs at all: that side is stopped.
    r = _reply(ocr4a=400, ocr4b=400, porta=0b0111, ddra=0x0F, **timer)
    assert wheel_command(r, 0.0) == WheelCommand(time_s=0.0, left_norm=0.0, right_norm=1.0)
    r = _reply(ocr4a=400, ocr4b=400, porta=0b0101, ddra=0x00, **timer)
    assert wheel_command(r, 0.0).left_norm == 0.0
    # The timer stopped: no PWM.
    r = _reply(ocr4a=400, porta=0b0101, ddra=0x0F, tccr4a=0xA2, tccr4b=0x10, icr4=400)
    assert wheel_command(r, 0.0).left_norm == 0.0


def test_servo_registers_become_throttle_and_steering() -> None:
    # Fast PWM mode 14, TOP = ICR1 = 39999 at 0.5 us: 50 Hz.
    timer = {"tccr1a": 0xA2, "tccr1b": 0x1A, "icr1": 39999}
    r = _reply(ocr1a=3500, ocr1b=2000, **timer)
    cmd = throttle_steering_command(r, 2.0)
    assert cmd == ThrottleSteeringCommand(time_s=2.0, throttle_norm=-1.0, steering_norm=0.5)
    # A pulse no servo takes (here 100 us), or an output disconnected: neutral.
    r = _reply(ocr1a=200, ocr1b=4000, tccr1a=0x82, tccr1b=0x1A, icr1=39999)
    cmd = throttle_steering_command(r, 0.0)
    assert (cmd.throttle_norm, cmd.steering_norm) == (0.0, 0.0)


# ---------------------------------------------------------------------------------------
# The harness, peripheral by peripheral, with the test program.


def run_until(fb: FirmwareBoard, pattern: bytes, timeout_s: float, dt_s: float = 0.005) -> bytes:
    """Advance until the board's output matches ``pattern`` (simulated time)."""
    out = b""
    steps = round(timeout_s / dt_s)
    for _ in range(steps):
        fb.advance(dt_s)
        out += fb.read()
        if re.search(pattern, out):
            return out
    raise AssertionError(f"no {pattern!r} within {timeout_s} s; got {out!r}")


def step(fb: FirmwareBoard, seconds: float, dt_s: float = 0.005) -> None:
    for _ in range(round(seconds / dt_s)):
        fb.advance(dt_s)


def command(
    fb: FirmwareBoard, cmd: bytes, pattern: bytes, timeout_s: float = 0.2
) -> re.Match[bytes]:
    fb.read()
    fb.write(cmd)
    out = run_until(fb, pattern, timeout_s)
    match = re.search(pattern, out)
    assert match is not None
    return match


@pytest.fixture
def testprog(harness: Path) -> Iterator[Callable[..., FirmwareBoard]]:
    boards: list[FirmwareBoard] = []

    def start(board: SimulatedBoard | None = None) -> FirmwareBoard:
        fb = FirmwareBoard(board or sim_board(), TESTPROG, harness=harness)
        boards.append(fb)
        run_until(fb, b"ready\n", 0.1)
        return fb

    yield start
    for fb in boards:
        fb.close()


@pytest.mark.slow
def test_uart0_bytes_go_both_ways(testprog: Callable[..., FirmwareBoard]) -> None:
    fb = testprog()
    assert command(fb, b"Xq", rb"X(.)").group(1) == b"q"
    assert fb.last is not None
    assert fb.last.baud(0) == pytest.approx(115200, rel=0.03)
    assert fb.last.baud(1) == pytest.approx(38400, rel=0.03)
    assert fb.time_s == pytest.approx(fb.last.avr_time_s, abs=1e-5)


def test_the_imu_and_compass_answer_with_the_worlds_values(
    testprog: Callable[..., FirmwareBoard],
) -> None:
    fb = testprog()
    m = command(fb, b"I", rb"I(-?\d+) (-?\d+) (-?\d+) (-?\d+) (-?\d+) (-?\d+) (-?\d+) (-?\d+)\n")
    values = [int(v) for v in m.groups()]
    assert values[0] == 0x68  # WHO_AM_I
    # At rest, level, yawed 30°: +1 g on the chip's z (up), the north field in its axes.
    assert values[1:] == [0, 0, 8192, -3920, 0, 0, 0]
    m = command(fb, b"M", rb"M(...) (-?\d+) (-?\d+) (-?\d+)\n")
    assert m.group(1) == b"H43"
    field = [int(v) for v in m.groups()[1:]]
    expected = [round(0.2 * math.cos(YAW_RAD) * 1090), round(0.2 * math.sin(YAW_RAD) * 1090)]
    assert field == [*expected, round(-0.45 * 1090)]
    assert fb.last is not None
    assert (fb.last.mpu_gyro_config, fb.last.mpu_accel_config) == (0x08, 0x08)
    assert fb.last.mpu_pwr_mgmt_1 == 0 and fb.last.hmc_crb == 0x20


def test_a_silent_chip_does_not_acknowledge(testprog: Callable[..., FirmwareBoard]) -> None:
    fb = testprog()
    fb.imu_answers = False
    assert command(fb, b"I", rb"I(.)").group(1) == b"-"
    assert command(fb, b"M", rb"M(.)").group(1) == b"H"
    fb.compass_answers = False
    assert command(fb, b"M", rb"M(.)").group(1) == b"-"
    fb.imu_answers = True
    assert command(fb, b"I", rb"I(.)").group(1) == b"1"


def test_sonar_echo_pulses_time_the_distance(testprog: Callable[..., FirmwareBoard]) -> None:
    model = DifferentialDrive()
    world = World(circles=[Circle(n_m=1.5, e_m=0.0, radius_m=0.3)])
    board = sim_board(model, world, yaw_rad=0.0)
    fb = testprog(board)
    assert board.sonars is not None
    mount = board.sonars.config.ring.mount(2)
    assert mount is not None
    truth = board.truth()
    d = nearest_echo(world, mount, truth.n_m, truth.e_m, 0.0, board.sonars.config.grazing_rad)
    assert d is not None and 0.5 < d < 1.5
    width_us = int(command(fb, b"P\x02", rb"P2 (\d+)\n").group(1))
    assert width_us == pytest.approx(2.0 * d / 343.0 * 1e6, abs=8.0)  # 4 us timer ticks
    assert command(fb, b"P\x05", rb"P5 (\d+)\n").group(1) == b"38000"  # nothing there
    assert command(fb, b"P\x07", rb"P7 (.)").group(1) == b"-"  # not fitted
    assert fb.last is not None and fb.last.sonar_triggers == 2  # the fitted ones


@pytest.mark.slow
def test_motor_registers_drive_the_simulated_wheels(
    testprog: Callable[..., FirmwareBoard],
) -> None:
    board = sim_board(yaw_rad=0.0)
    fb = testprog(board)
    fb.write(b"L\x32R\x32")  # both sides 50 % forward
    step(fb, 0.02)
    assert isinstance(fb.setpoint, WheelCommand)
    assert fb.setpoint.left_norm == pytest.approx(0.5, abs=2e-3)
    assert fb.setpoint.right_norm == pytest.approx(0.5, abs=2e-3)
    for _ in range(100):
        fb.advance(0.01)
    assert board.truth().n_m > 0.2
    fb.write(b"L\xceR\x00")  # left 50 % back, right stopped
    step(fb, 0.02)
    assert fb.setpoint.left_norm == pytest.approx(-0.5, abs=2e-3)
    assert fb.setpoint.right_norm == 0.0


@pytest.mark.slow
def test_encoder_edges_reach_the_tick_counts(testprog: Callable[..., FirmwareBoard]) -> None:
    board = sim_board(yaw_rad=0.0)
    fb = testprog(board)
    fb.write(b"L\x32R\x19")  # a turn: the wheels roll different distances
    for _ in range(150):
        fb.advance(0.01)
    fb.write(b"L\xe7R\x00")
    for _ in range(50):
        fb.advance(0.01)
    fb.write(b"L\x00R\x00")
    for _ in range(30):
        fb.advance(0.01)
    left, right = fb.wheel_ticks
    assert left > 100 and right > 50 and left != right
    m = command(fb, b"E", rb"E(-?\d+) (-?\d+)\n")
    assert (int(m.group(1)), int(m.group(2))) == (left, right)


def test_battery_voltage_reaches_the_adc(testprog: Callable[..., FirmwareBoard]) -> None:
    board = sim_board()
    fb = testprog(board)
    raw = int(command(fb, b"A", rb"A(\d+)\n").group(1))
    volts = board.battery.voltage_v
    assert raw == pytest.approx(volts / DIVIDER / 5.0 * 1024, abs=1.5)


def test_gps_nmea_arrives_on_uart1(testprog: Callable[..., FirmwareBoard]) -> None:
    board = sim_board()
    fb = testprog(board)
    # The fix at power-on comes before the receiver is enabled: drain what is left of it.
    command(fb, b"G", rb"G\d+:")
    step(fb, 0.1)
    fb.read()
    fb.write(b"G")
    out = b""
    for _ in range(20):
        fb.advance(0.005)
        out += fb.read()
    m = re.search(rb"G(\d+):", out)
    assert m is not None
    gps = out[m.end() : m.end() + int(m.group(1))]
    assert len(gps) == int(m.group(1)) > 100
    sentences = re.findall(rb"\$GP(?:GGA|RMC)[^\r]*\r\n", gps)
    assert sentences and all(_checksum_ok(s) for s in sentences)
    lat = re.search(rb"\$GPGGA,[^,]*,(\d\d)(\d\d\.\d+),N", gps)
    assert lat is not None
    lat_deg = int(lat.group(1)) + float(lat.group(2)) / 60.0
    assert lat_deg == pytest.approx(FRAME.origin.lat_deg, abs=2e-7)
    assert fb.last is not None and fb.last.uart1_dropped == 0


def test_a_watchdog_reset_is_counted(testprog: Callable[..., FirmwareBoard]) -> None:
    fb = testprog()
    fb.write(b"W")  # hang with the watchdog armed
    run_until(fb, b"ready\n", 0.5)
    assert fb.last is not None and fb.last.resets == 1
    assert command(fb, b"Xk", rb"X(.)").group(1) == b"k"


def test_the_ackermann_outputs_become_throttle_and_steering(
    testprog: Callable[..., FirmwareBoard],
) -> None:
    board = sim_board(Ackermann(), yaw_rad=0.0)
    fb = testprog(board)
    fb.write(b"S\x14T\xec")  # steering +20 %, throttle -20 %
    step(fb, 0.02)
    assert isinstance(fb.setpoint, ThrottleSteeringCommand)
    assert fb.setpoint.steering_norm == pytest.approx(0.2, abs=1e-3)
    assert fb.setpoint.throttle_norm == pytest.approx(-0.2, abs=1e-3)


# ---------------------------------------------------------------------------------------
# A misbehaving child: clear errors, never a hang.


def _fake_harness(tmp_path: Path, body: str) -> Path:
    script = tmp_path / "fake-harness"
    script.write_text(f"#!/bin/sh\n{body}\n")
    script.chmod(0o755)
    return script


@pytest.mark.parametrize(
    ("body", "message"),
    [
        ("exit 3", "exited"),
        ("head -c 62 >/dev/null; head -c 100 /dev/zero | tr '\\0' x", "garbage"),
        ("echo 'the harness broke' >&2; head -c 62 >/dev/null; exit 4", "the harness broke"),
        ("exec sleep 30", "in time"),
    ],
    ids=["exits", "garbage", "stderr", "hangs"],
)
def test_a_bad_child_raises_a_clear_error(tmp_path: Path, body: str, message: str) -> None:
    elf = tmp_path / "any.elf"
    elf.write_bytes(b"\x7fELF")
    fake = _fake_harness(tmp_path, body)
    with FirmwareBoard(sim_board(), elf, harness=fake, reply_timeout_s=0.5) as fb:
        with pytest.raises(FirmwareBoardError, match=message):
            fb.advance(0.01)
        with pytest.raises(FirmwareBoardError):
            fb.advance(0.01)  # closed after the error: no second read of a dead pipe


def test_bad_steps_are_refused(tmp_path: Path) -> None:
    elf = tmp_path / "any.elf"
    elf.write_bytes(b"\x7fELF")
    with FirmwareBoard(sim_board(), elf, harness=_fake_harness(tmp_path, "cat >/dev/null")) as fb:
        for dt in (0.0, -0.01, math.nan, math.inf, 11.0):
            with pytest.raises(ValueError):
                fb.advance(dt)
    with pytest.raises(FileNotFoundError):
        FirmwareBoard(sim_board(), tmp_path / "none.elf", harness=_fake_harness(tmp_path, ""))


# ---------------------------------------------------------------------------------------
# The board's firmware, end to end over MAVLink.

COMPANION = (1, 1)
BOARD_COMPONENT = 158
MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_AUTOPILOT_INVALID = 8
MAV_STATE_STANDBY, MAV_STATE_ACTIVE, MAV_STATE_CRITICAL = 3, 4, 5
SENSOR_GYRO = MavSysStatusSensor.SENSOR_3D_GYRO
SENSOR_ACCEL = MavSysStatusSensor.SENSOR_3D_ACCEL


class Link:
    """The companion's end of the board link: a codec over the firmware board's UART0."""

    def __init__(self, fb: FirmwareBoard) -> None:
        self.fb = fb
        self.codec = Codec(*COMPANION)
        self.frames: list[tuple[float, Frame]] = []

    def send(self, message: Message) -> None:
        self.fb.write(self.codec.encode(message))

    def run(
        self, seconds: float, dt_s: float = 0.01, each: Callable[[float], None] | None = None
    ) -> list[tuple[float, Frame]]:
        """Advance ``seconds``; ``each(t)`` runs before every step. The frames received."""
        got: list[tuple[float, Frame]] = []
        for _ in range(round(seconds / dt_s)):
            if each is not None:
                each(self.fb.time_s)
            self.fb.advance(dt_s)
            got += [(self.fb.time_s, f) for f in self.codec.parse(self.fb.read())]
        self.frames += got
        return got

    def drive(self, left: float, right: float, group: int = 1) -> Callable[[float], None]:
        """A command sender at 50 Hz (call with the time before each step).

        ``group`` 1 (differential: left, right) or 0 (Ackermann: throttle, steering).
        """
        next_s = [self.fb.time_s]

        def each(now: float) -> None:
            if now + 1e-9 >= next_s[0]:
                next_s[0] += 0.02
                self.send(
                    SetActuatorControlTarget(
                        time_usec=round(now * 1e6),
                        group_mlx=group,
                        target_system=1,
                        target_component=BOARD_COMPONENT,
                        controls=(left, right, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
                    )
                )

        return each


def of(frames: list[tuple[float, Frame]], kind: type[Message]) -> list[tuple[float, Message]]:
    return [(t, f.message) for t, f in frames if isinstance(f.message, kind)]


@pytest.fixture
def firmware(rover_elf: Path, harness: Path) -> Iterator[Callable[..., Link]]:
    boards: list[FirmwareBoard] = []

    def start(board: SimulatedBoard | None = None) -> Link:
        fb = FirmwareBoard(board or sim_board(), rover_elf, harness=harness)
        boards.append(fb)
        return Link(fb)

    yield start
    for fb in boards:
        fb.close()


@pytest.mark.slow
def test_heartbeat_and_scaled_imu_at_the_pages_rates(firmware: Callable[..., Link]) -> None:
    link = firmware()
    link.run(1.0)  # start-up
    frames = link.run(3.0)
    assert {(f.src_system, f.src_component) for _, f in frames} == {(1, BOARD_COMPONENT)}
    beats = of(frames, Heartbeat)
    assert 2 <= len(beats) <= 4
    beat = beats[-1][1]
    assert isinstance(beat, Heartbeat)
    assert (beat.type, beat.autopilot, beat.custom_mode) == (
        MAV_TYPE_ONBOARD_CONTROLLER,
        MAV_AUTOPILOT_INVALID,
        0,
    )
    assert beat.system_status == MAV_STATE_STANDBY  # no command yet
    imus = of(frames, ScaledImu)
    assert 140 <= len(imus) <= 160  # 50 Hz
    imu = imus[-1][1]
    assert isinstance(imu, ScaledImu)
    # At rest, yawed 30°: -1 g on z, gravity-free x/y, the north field in body axes.
    assert (imu.xacc, imu.yacc) == (0, 0)
    assert imu.zacc == pytest.approx(-1000, abs=1)
    assert (imu.xgyro, imu.ygyro, imu.zgyro) == (0, 0, 0)
    assert imu.xmag == pytest.approx(200 * math.cos(YAW_RAD), abs=2)
    assert imu.ymag == pytest.approx(-200 * math.sin(YAW_RAD), abs=2)
    assert imu.zmag == pytest.approx(450, abs=2)
    # The board's own heading filter, from the compass: yaw from north, clockwise.
    attitude = [m for _, m in of(frames, Attitude) if isinstance(m, Attitude)]
    assert 25 <= len(attitude) <= 35  # 10 Hz
    assert attitude[-1].yaw == pytest.approx(YAW_RAD, abs=0.02)


@pytest.mark.slow
def test_scaled_imu_follows_a_turn(firmware: Callable[..., Link]) -> None:
    link = firmware(sim_board(yaw_rad=0.0))
    link.run(1.0)
    frames = link.run(2.0, each=link.drive(0.2, -0.2))  # spin clockwise on the spot
    world = link.fb.imu
    assert world is not None and world.gyro_z_radps > 0.5
    imu = [m for _, m in of(frames, ScaledImu) if isinstance(m, ScaledImu)][-1]
    assert imu.zgyro == pytest.approx(world.gyro_z_radps * 1000.0, abs=1.0)  # mrad/s
    assert (imu.xgyro, imu.ygyro) == (0, 0)


@pytest.mark.slow
def test_gps_raw_int_matches_the_nmea_fed(firmware: Callable[..., Link]) -> None:
    link = firmware()
    frames = link.run(2.0)
    fixes = [m for _, m in of(frames, GpsRawInt) if isinstance(m, GpsRawInt) and m.fix_type == 3]
    assert len(fixes) >= 10  # the ideal receiver: 10 Hz
    fix = fixes[-1]
    assert fix.lat == pytest.approx(FRAME.origin.lat_deg * 1e7, abs=3)
    assert fix.lon == pytest.approx(FRAME.origin.lon_deg * 1e7, abs=3)
    assert fix.alt == pytest.approx(140_000, abs=60)
    assert fix.eph == 50  # HDOP 0.5
    assert fix.satellites_visible == 12
    assert fix.vel == 0


@pytest.mark.slow
def test_distance_sensor_sees_an_obstacle_ahead(firmware: Callable[..., Link]) -> None:
    world = World(circles=[Circle(n_m=1.5, e_m=0.0, radius_m=0.3)])
    board = sim_board(world=world, yaw_rad=0.0)
    link = firmware(board)
    frames = link.run(1.5)
    assert board.sonars is not None
    mount = board.sonars.config.ring.mount(2)
    assert mount is not None
    d = nearest_echo(world, mount, 0.0, 0.0, 0.0, board.sonars.config.grazing_rad)
    assert d is not None
    ahead = [m for _, m in of(frames, DistanceSensor) if isinstance(m, DistanceSensor)]
    readings = [m.current_distance for m in ahead if m.id == 2]
    assert len(readings) >= 5  # every 180 ms
    assert readings[-1] == pytest.approx(d * 100.0, abs=2)
    side = [m for m in ahead if m.id == 5]
    assert side and side[-1].current_distance == side[-1].max_distance + 1  # no echo


@pytest.mark.slow
def test_commands_drive_and_the_watchdog_stops_them(firmware: Callable[..., Link]) -> None:
    board = sim_board(yaw_rad=0.0)
    link = firmware(board)
    link.run(1.0)
    frames = link.run(2.0, each=link.drive(0.5, 0.5))
    assert isinstance(link.fb.setpoint, WheelCommand)
    assert link.fb.setpoint.left_norm == pytest.approx(0.5, abs=0.01)
    moved_m = board.truth().n_m
    assert moved_m > 0.3
    wheels = [m for _, m in of(frames, WheelDistance) if isinstance(m, WheelDistance)]
    assert 35 <= len(wheels) <= 45  # 20 Hz
    assert wheels[-1].distance[0] > wheels[0].distance[0] + 0.2
    # The last report is at most 50 ms old (20 Hz): the truth is that far ahead of it.
    speed_mps = board.truth().speed_mps
    assert wheels[-1].distance[0] == pytest.approx(moved_m, abs=0.05 * speed_mps + 0.01)
    assert wheels[-1].distance[1] == pytest.approx(wheels[-1].distance[0], abs=0.005)
    beats = [m for _, m in of(frames, Heartbeat) if isinstance(m, Heartbeat)]
    assert beats and beats[-1].system_status == MAV_STATE_ACTIVE
    # The companion falls silent: the board stops the motors by itself within 0.5 s.
    last_command_s = link.fb.time_s
    stopped_at: float | None = None
    for _ in range(100):
        link.run(0.01)
        setpoint = link.fb.setpoint
        assert isinstance(setpoint, WheelCommand)
        if setpoint.left_norm == 0.0 and setpoint.right_norm == 0.0:
            stopped_at = link.fb.time_s
            break
    assert stopped_at is not None
    assert 0.45 <= stopped_at - last_command_s <= 0.55
    after = link.run(1.0)
    texts = [m.text for _, m in of(link.frames, Statustext) if isinstance(m, Statustext)]
    assert any("watchdog stop" in t for t in texts)
    assert board.truth().speed_mps == pytest.approx(0.0, abs=0.01)
    status = [m for _, m in of(after, SysStatus) if isinstance(m, SysStatus)]
    assert status and status[-1].errors_count3 == 1


@pytest.mark.slow
def test_an_imu_that_stops_answering_is_reported(firmware: Callable[..., Link]) -> None:
    link = firmware()
    link.run(1.5)
    link.fb.imu_answers = False
    frames = link.run(2.5)
    texts = [m.text for _, m in of(frames, Statustext) if isinstance(m, Statustext)]
    assert any(t.startswith("Board: ") and "IMU" in t.upper() for t in texts)
    status = [m for _, m in of(frames, SysStatus) if isinstance(m, SysStatus)]
    assert status
    last = status[-1]
    assert last.onboard_control_sensors_present & (SENSOR_GYRO | SENSOR_ACCEL)
    assert not last.onboard_control_sensors_health & (SENSOR_GYRO | SENSOR_ACCEL)
    imu = [m for _, m in of(frames, ScaledImu) if isinstance(m, ScaledImu)][-1]
    assert (imu.xacc, imu.zacc, imu.zgyro) == (0, 0, 0)
    beats = [m for _, m in of(frames, Heartbeat) if isinstance(m, Heartbeat)]
    assert beats[-1].system_status == MAV_STATE_CRITICAL


@pytest.mark.slow
def test_the_ackermann_build_drives_the_servo_outputs(
    rover_ackermann_elf: Path, harness: Path
) -> None:
    board = sim_board(Ackermann(), yaw_rad=0.0)
    with FirmwareBoard(board, rover_ackermann_elf, harness=harness) as fb:
        link = Link(fb)
        link.run(1.0)
        beats = [m for _, m in of(link.frames, Heartbeat) if isinstance(m, Heartbeat)]
        assert beats and beats[-1].custom_mode == 1  # the Ackermann frame
        link.run(1.5, each=link.drive(0.4, 0.3, group=0))
        setpoint = fb.setpoint
        assert isinstance(setpoint, ThrottleSteeringCommand)
        assert setpoint.throttle_norm == pytest.approx(0.4, abs=2e-3)
        assert setpoint.steering_norm == pytest.approx(0.3, abs=2e-3)
        truth = board.truth()
        assert truth.n_m > 0.2 and truth.yaw_rad > 0.05  # forward, turning right
        # A differential command is refused: the last good one holds, then the watchdog.
        link.run(0.2, each=link.drive(-1.0, -1.0, group=1))
        held = fb.setpoint
        assert isinstance(held, ThrottleSteeringCommand)
        assert (held.throttle_norm, held.steering_norm) == (
            setpoint.throttle_norm,
            setpoint.steering_norm,
        )
        link.run(0.5, each=link.drive(-1.0, -1.0, group=1))
        assert isinstance(fb.setpoint, ThrottleSteeringCommand)
        assert (fb.setpoint.throttle_norm, fb.setpoint.steering_norm) == (0.0, 0.0)


@pytest.mark.slow
def test_the_firmware_in_the_loop_flies_a_mission_around_an_obstacle(
    rover_elf: Path, tmp_path: Path
) -> None:
    """The compiled firmware under the emulator as the vehicle's board, in lockstep: three
    waypoints with a post on the first leg, driven through the firmware's sonars, IMU,
    GPS and encoders and its motor outputs, to the end without touching the post."""
    scenario = load_scenario(bundled()["firmware_loop"])
    sitl = LockstepSitl(
        scenario, tmp_path / "state", device=lambda board: FirmwareBoard(board, rover_elf)
    )
    try:
        gcs = sitl.connect("gcs")
        texts: list[str] = []
        nearest_m = math.inf
        ready_at = None
        for _ in range(60):
            sitl.step(0.5)
            gcs.send(GCS_BEAT)
            texts += [m.text for m in gcs.of_type(Statustext)]
            status = gcs.of_type(SysStatus)
            gcs.take()
            health = status[-1].onboard_control_sensors_health if status else 0
            if health & MavSysStatusSensor.PREARM_CHECK:
                ready_at = sitl.now
                break
        assert ready_at is not None, f"never ready to arm: {texts}"
        assert any(t.startswith("Board: firmware") for t in texts), texts
        for cmd in (400, 300):  # arm, then start the mission
            gcs.send(CommandLong(
                target_system=1, target_component=1, command=cmd, confirmation=0,
                param1=1.0 if cmd == 400 else 0.0, param2=0.0, param3=0.0, param4=0.0,
                param5=0.0, param6=0.0, param7=0.0,
            ))  # fmt: skip
            acks = [a for a in gcs.of_type(CommandAck) if a.command == cmd]
            assert acks and acks[-1].result == 0, (cmd, acks, texts)
            gcs.take()
        reached: list[int] = []
        for _ in range(120):
            sitl.step(0.5)
            gcs.send(GCS_BEAT)
            reached += [m.seq for m in gcs.of_type(MissionItemReached)]
            for d in gcs.of_type(DistanceSensor):
                if d.current_distance <= d.max_distance:
                    nearest_m = min(nearest_m, d.current_distance / 100.0)
            current = gcs.of_type(MissionCurrent)
            gcs.take()
            if current and current[-1].mission_state == 5:
                break
        else:
            raise AssertionError(f"mission not complete; reached {reached}")
        assert reached == [1, 2, 3]
        assert sitl.board.collisions == 0
        assert nearest_m < 2.0  # the firmware's sonars saw the post on the way
        assert sitl.now - ready_at < 60.0
    finally:
        sitl.close()
