"""The compiled board firmware in the loop: the real AVR binary under simavr as the board.

:class:`FirmwareBoard` wraps a :class:`~sitl.board.SimulatedBoard` and a child process
that runs the firmware's ``.elf`` on simavr in lockstep, offering the bytes of the
board's UART0; :func:`check_firmware` refuses a file that is not an AVR ELF, and a child
that fails raises :class:`FirmwareBoardError`. The sensor registers, the motor outputs
and the request cycle are in docs/architecture.md (the compiled firmware in the loop).
"""

from __future__ import annotations

import math
import os
import selectors
import struct
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import IO

from autopilot.files import FileLoadError, read_bytes
from autopilot.messages import (
    ActuatorSetpoint,
    GpsFixType,
    GpsSample,
    ImuSample,
    ThrottleSteeringCommand,
    WheelCommand,
    WheelSample,
)
from autopilot.vehicle_model import Ackermann
from sitl.board import SimulatedBoard
from sitl.sensors import GRAVITY_MPS2
from sitl.sonar import nearest_echo

#: Where ``make -C firmware/sim`` puts the harness.
REPO = Path(__file__).resolve().parents[1]
DEFAULT_HARNESS = REPO / "firmware" / "build" / "sim" / "rover-harness"

#: Encoder ticks per metre of wheel travel (the consumer sensor profile's quantisation);
#: the firmware must count the same.
TICKS_PER_M = 500.0
#: Quadrature transitions per tick: 4, the firmware counts the rising edges of A (B low
#: there is forward); 2 would be a firmware that counts both edges of A.
EDGES_PER_TICK = 4
#: Battery divider on A0: pack volts = pin volts x 5.7, against the 5 V reference.
DIVIDER = 5.7
ADC_REF_MV = 5000
#: MPU-6050 at ±4 g and ±500 °/s; HMC5883L at ±1.3 Ga.
ACCEL_LSB_PER_G = 8192.0
GYRO_LSB_PER_DPS = 65.5
MAG_LSB_PER_GA = 1090.0
MAG_MIN, MAG_MAX, MAG_OVERFLOW = -2048, 2047, -4096
#: The MPU-6050's temperature register for 25 °C (raw / 340 + 36.53 °C).
TEMP_RAW_25C = round((25.0 - 36.53) * 340.0)

SONARS = 8
SONAR_NO_ECHO = 0xFFFF
SONAR_NOT_FITTED = 0xFFFE
MAX_DT_US = 10_000_000
MAX_CHUNK = 0xFFFF
FREQ_HZ = 16_000_000
#: Knots per metre per second, for RMC.
KNOTS_PER_MPS = 3600.0 / 1852.0
#: The UTC date the simulated receiver reports (ddmmyy); the time of day is the board's.
NMEA_DATE = "010124"

FLAG_IMU = 1
FLAG_COMPASS = 2

_REQ_MAGIC = 0x51544946
_REP_MAGIC = 0x41544946
_REQ = struct.Struct("<IIH7h3h2H2i8HHH")
_REP = struct.Struct("<IQBx6H10B2H6B8IH")
_CPU_DONE, _CPU_CRASHED = 7, 8


class FirmwareBoardError(RuntimeError):
    """The harness child misbehaved (exited, sent garbage, did not answer in time)."""


class FirmwareFileError(ValueError):
    """A file named as the firmware that is not the AVR build's ELF (one line)."""


_EM_AVR = 83  # e_machine of an Atmel AVR ELF
_ELF_HEADER = struct.Struct("<4sBBB9xHH")  # magic, class, data, version, e_type, e_machine


def check_firmware(path: Path) -> None:
    """Refuse, with one line, any ``path`` that is not a 32-bit little-endian AVR ELF.

    The harness (simavr's ``elf_read_firmware``) runs ELF files only; the ``.hex``
    beside it is for avrdude. Read through :mod:`autopilot.files` (a regular file of at
    most the firmware limit), so a device or a FIFO is refused without blocking.
    """
    expected = "expected the AVR build's ELF (firmware/build/mega/rover.elf)"
    try:
        data = read_bytes(path, "firmware")
    except FileLoadError as exc:
        raise FirmwareFileError(str(exc)) from None
    if data[:1] == b":" and data[1:2] in b"0123456789ABCDEFabcdef":
        raise FirmwareFileError(
            f"{path}: an Intel HEX image (for avrdude); the emulator runs the .elf beside it"
        )
    if len(data) < _ELF_HEADER.size or data[:4] != b"\x7fELF":
        raise FirmwareFileError(f"{path}: not firmware: {expected}")
    _, elf_class, encoding, _, _, machine = _ELF_HEADER.unpack_from(data)
    if elf_class != 1 or encoding != 1 or machine != _EM_AVR:
        raise FirmwareFileError(
            f"{path}: an ELF for another processor (machine {machine}), not AVR: {expected}"
        )


def check_harness(harness: Path | None = None) -> None:
    """Refuse, with one line, when the emulator's harness is not built."""
    path = harness or DEFAULT_HARNESS
    if not path.is_file() or not os.access(path, os.X_OK):
        raise FirmwareFileError(
            f"{path}: the AVR emulator's harness is not built: make -C firmware/sim harness"
        )


@dataclass(frozen=True, slots=True, kw_only=True)
class HarnessReply:
    """What the AVR did in one interval: its output registers and the harness's counters.

    Register names are the ATmega2560's; ``avr_time_s`` is the AVR's time since power-on.
    """

    avr_time_s: float
    cpu_state: int
    ocr1a: int
    ocr1b: int
    icr1: int
    ocr4a: int
    ocr4b: int
    icr4: int
    tccr1a: int
    tccr1b: int
    tccr4a: int
    tccr4b: int
    porta: int
    ddra: int
    portb: int
    porth: int
    ucsr0a: int
    ucsr1a: int
    ubrr0: int
    ubrr1: int
    mpu_pwr_mgmt_1: int
    mpu_gyro_config: int
    mpu_accel_config: int
    hmc_cra: int
    hmc_crb: int
    hmc_mode: int
    resets: int
    sonar_triggers: int
    imu_bytes_read: int
    compass_bytes_read: int
    uart0_dropped: int
    uart1_dropped: int
    uart0_out_dropped: int
    uart0_fed: int

    def baud(self, uart: int) -> float:
        """The baud rate UART ``uart`` (0 or 1) is set to (UBRR and U2X)."""
        ubrr, ucsra = (self.ubrr0, self.ucsr0a) if uart == 0 else (self.ubrr1, self.ucsr1a)
        divisor = 8 if ucsra & 0x02 else 16
        return FREQ_HZ / (divisor * (ubrr + 1))


def _parse_reply(header: bytes) -> tuple[HarnessReply, int]:
    f = _REP.unpack(header)
    if f[0] != _REP_MAGIC:
        raise FirmwareBoardError(f"harness sent garbage (magic {f[0]:#010x})")
    reply = HarnessReply(
        avr_time_s=f[1] / FREQ_HZ,
        cpu_state=f[2],
        ocr1a=f[3],
        ocr1b=f[4],
        icr1=f[5],
        ocr4a=f[6],
        ocr4b=f[7],
        icr4=f[8],
        tccr1a=f[9],
        tccr1b=f[10],
        tccr4a=f[11],
        tccr4b=f[12],
        porta=f[13],
        ddra=f[14],
        portb=f[15],
        porth=f[16],
        ucsr0a=f[17],
        ucsr1a=f[18],
        ubrr0=f[19],
        ubrr1=f[20],
        mpu_pwr_mgmt_1=f[21],
        mpu_gyro_config=f[22],
        mpu_accel_config=f[23],
        hmc_cra=f[24],
        hmc_crb=f[25],
        hmc_mode=f[26],
        resets=f[27],
        sonar_triggers=f[28],
        imu_bytes_read=f[29],
        compass_bytes_read=f[30],
        uart0_dropped=f[31],
        uart1_dropped=f[32],
        uart0_out_dropped=f[33],
        uart0_fed=f[34],
    )
    return reply, f[35]


# ---------------------------------------------------------------------------------------
# World -> raw sensor values.


def _i16(value: float) -> int:
    if not math.isfinite(value):
        return 0
    return max(-32768, min(32767, round(value)))


def imu_registers(sample: ImuSample) -> tuple[tuple[int, ...], tuple[int, int, int]]:
    """The MPU-6050's seven data registers and the HMC5883L's three, for ``sample``.

    Both chips lie flat, component side up, X forward: their axes are forward, left, up,
    so the body's (forward-right-down) y and z change sign on the way in.
    """
    a = ACCEL_LSB_PER_G / GRAVITY_MPS2
    g = GYRO_LSB_PER_DPS * 180.0 / math.pi
    mpu = (
        _i16(sample.accel_x_mps2 * a),
        _i16(-sample.accel_y_mps2 * a),
        _i16(-sample.accel_z_mps2 * a),
        TEMP_RAW_25C,
        _i16(sample.gyro_x_radps * g),
        _i16(-sample.gyro_y_radps * g),
        _i16(-sample.gyro_z_radps * g),
    )

    def mag(ga: float) -> int:
        raw = ga * MAG_LSB_PER_GA
        if not math.isfinite(raw) or not MAG_MIN <= round(raw) <= MAG_MAX:
            return MAG_OVERFLOW
        return round(raw)

    return mpu, (mag(sample.mag_x_ga), mag(-sample.mag_y_ga), mag(-sample.mag_z_ga))


def _nmea(body: str) -> bytes:
    checksum = 0
    for byte in body.encode("ascii"):
        checksum ^= byte
    return f"${body}*{checksum:02X}\r\n".encode("ascii")


def _angle(value_deg: float, degree_digits: int) -> str:
    whole = int(value_deg)
    minutes = (value_deg - whole) * 60.0
    text = f"{whole:0{degree_digits}d}{minutes:08.5f}"
    if text[degree_digits:].startswith("60"):  # minutes rounded up to 60
        text = f"{whole + 1:0{degree_digits}d}{0.0:08.5f}"
    return text


def nmea_sentences(fix: GpsSample, time_of_day_s: float) -> bytes:
    """RMC then GGA for ``fix``, stamped ``time_of_day_s`` UTC (hhmmss.ss).

    In the order a u-blox receiver sends them: an epoch's RMC comes before its GGA.
    """
    t = time_of_day_s % 86400.0
    centis = round(t * 100.0) % 8_640_000
    hh, rest = divmod(centis, 360_000)
    mm, rest = divmod(rest, 6000)
    stamp = f"{hh:02d}{mm:02d}{rest / 100.0:05.2f}"
    valid = fix.fix_type >= GpsFixType.FIX_2D and math.isfinite(fix.lat_deg + fix.lon_deg)
    if valid:
        lat = f"{_angle(abs(fix.lat_deg), 2)},{'N' if fix.lat_deg >= 0 else 'S'}"
        lon = f"{_angle(abs(fix.lon_deg), 3)},{'E' if fix.lon_deg >= 0 else 'W'}"
        alt = f"{fix.alt_m:.1f}" if math.isfinite(fix.alt_m) else ""
        hdop = f"{fix.hdop:.2f}" if math.isfinite(fix.hdop) else ""
        gga = f"GPGGA,{stamp},{lat},{lon},1,{fix.satellites:02d},{hdop},{alt},M,0.0,M,,"
        speed = math.hypot(fix.vel_n_mps, fix.vel_e_mps)
        cog = math.degrees(math.atan2(fix.vel_e_mps, fix.vel_n_mps)) % 360.0
        if not math.isfinite(speed + cog):
            speed, cog = 0.0, 0.0
        rmc = f"GPRMC,{stamp},A,{lat},{lon},{speed * KNOTS_PER_MPS:.3f},{cog:.2f},{NMEA_DATE},,,A"
    else:
        gga = f"GPGGA,{stamp},,,,,0,{fix.satellites:02d},,,M,,M,,"
        rmc = f"GPRMC,{stamp},V,,,,,,,{NMEA_DATE},,,N"
    return _nmea(rmc) + _nmea(gga)


# ---------------------------------------------------------------------------------------
# Output registers -> setpoint.

_PRESCALE = {1: 1, 2: 8, 3: 64, 4: 256, 5: 1024}
#: A servo pulse outside this is no pulse the servo or ESC accepts.
PULSE_MIN_US, PULSE_MAX_US = 800.0, 2200.0
PWM_NEUTRAL_US, PWM_SPAN_US = 1500.0, 500.0


def _top(mode: int, icr: int, ocra: int) -> int:
    if mode in (8, 10, 12, 14):
        return icr
    if mode in (9, 11, 15):
        return ocra
    return {1: 0xFF, 2: 0x1FF, 3: 0x3FF, 5: 0xFF, 6: 0x1FF, 7: 0x3FF}.get(mode, 0xFFFF)


def _mode(tccra: int, tccrb: int) -> int:
    return ((tccrb >> 3) & 0x3) << 2 | (tccra & 0x3)


def _duty(com: int, ocr: int, top: int, running: bool) -> float:
    """The fraction of time an output compare pin is high (PWM modes)."""
    if not running or com < 2 or top <= 0:
        return 0.0
    duty = min(1.0, ocr / top)
    return duty if com == 2 else 1.0 - duty


def _side(duty: float, porta: int, ddra: int, forward_bit: int, reverse_bit: int) -> float:
    pins = porta & ddra
    forward = bool(pins & (1 << forward_bit))
    reverse = bool(pins & (1 << reverse_bit))
    if forward == reverse:
        return 0.0  # brake or coast
    return duty if forward else -duty


def wheel_command(r: HarnessReply, time_s: float) -> WheelCommand:
    """The H-bridge outputs (Timer 4, pins 22-25) as a differential setpoint."""
    mode = _mode(r.tccr4a, r.tccr4b)
    top = _top(mode, r.icr4, r.ocr4a)
    running = (r.tccr4b & 0x7) != 0
    left = _duty((r.tccr4a >> 6) & 0x3, r.ocr4a, top, running)
    right = _duty((r.tccr4a >> 4) & 0x3, r.ocr4b, top, running)
    return WheelCommand(
        time_s=time_s,
        left_norm=_side(left, r.porta, r.ddra, 0, 1),
        right_norm=_side(right, r.porta, r.ddra, 2, 3),
    )


def _pulse_norm(com: int, ocr: int, r: HarnessReply) -> float:
    prescale = _PRESCALE.get(r.tccr1b & 0x7)
    mode = _mode(r.tccr1a, r.tccr1b)
    if prescale is None or com != 2 or mode not in (14, 15):
        return 0.0
    tick_us = prescale * 1e6 / FREQ_HZ
    top = _top(mode, r.icr1, r.ocr1a)
    period_us = (top + 1) * tick_us
    pulse_us = ocr * tick_us
    if not (2500.0 <= period_us <= 30000.0 and PULSE_MIN_US <= pulse_us <= PULSE_MAX_US):
        return 0.0
    return max(-1.0, min(1.0, (pulse_us - PWM_NEUTRAL_US) / PWM_SPAN_US))


def throttle_steering_command(r: HarnessReply, time_s: float) -> ThrottleSteeringCommand:
    """The servo outputs (Timer 1: OCR1A steering on pin 11, OCR1B ESC on pin 12)."""
    return ThrottleSteeringCommand(
        time_s=time_s,
        throttle_norm=_pulse_norm((r.tccr1a >> 4) & 0x3, r.ocr1b, r),
        steering_norm=_pulse_norm((r.tccr1a >> 6) & 0x3, r.ocr1a, r),
    )


# ---------------------------------------------------------------------------------------
# The board.


class FirmwareBoard:
    """The firmware's ``.elf`` under simavr, in lockstep with a :class:`SimulatedBoard`."""

    def __init__(
        self,
        board: SimulatedBoard,
        elf: Path,
        *,
        harness: Path | None = None,
        ticks_per_m: float = TICKS_PER_M,
        edges_per_tick: int = EDGES_PER_TICK,
        reply_timeout_s: float = 10.0,
    ) -> None:
        self.board = board
        self.imu_answers = True
        self.compass_answers = True
        #: The last reply (None before the first step).
        self.last: HarnessReply | None = None
        #: The setpoint the outputs gave at the last step.
        self.setpoint: ActuatorSetpoint | None = None
        self._ticks_per_m = ticks_per_m
        self._timeout_s = reply_timeout_s
        self._ackermann = isinstance(board.model, Ackermann)
        self._mpu: tuple[int, ...] = (0, 0, 0, TEMP_RAW_25C, 0, 0, 0)
        self._mag = (0, 0, 0)
        #: The encoder tick counts (left, right) the wheels had reached at the last step.
        self.wheel_ticks = (0, 0)
        #: The IMU sample the chips' registers hold (None before the first).
        self.imu: ImuSample | None = None
        self._to_board = bytearray()
        self._to_gps = bytearray()
        self._from_board = bytearray()
        self._sent_us = 0
        self._t0_s = board.time_s
        path = harness or DEFAULT_HARNESS
        if not path.is_file():
            raise FileNotFoundError(f"{path}: build it with `make -C firmware/sim harness`")
        if not Path(elf).is_file():
            raise FileNotFoundError(f"{elf}: no firmware to run")
        # Lives as long as the child, closed by close(): the child's stderr, for errors.
        self._stderr: IO[bytes] = tempfile.TemporaryFile()  # noqa: SIM115
        self._proc: subprocess.Popen[bytes] | None = subprocess.Popen(
            [str(path), "--edges-per-tick", str(edges_per_tick), str(elf)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=self._stderr,
        )
        self._selector = selectors.DefaultSelector()
        assert self._proc.stdout is not None
        self._selector.register(self._proc.stdout, selectors.EVENT_READ)

    @property
    def time_s(self) -> float:
        """The simulated time: the board's clock."""
        return self.board.time_s

    def write(self, data: bytes) -> None:
        """Bytes from the companion to the board's UART0 (sent with the next steps)."""
        self._to_board += data

    def read(self) -> bytes:
        """What the board sent on UART0 since the last read."""
        out = bytes(self._from_board)
        self._from_board.clear()
        return out

    def advance(self, dt_s: float) -> None:
        """Run the AVR and the world on by ``dt_s``, in lockstep."""
        if not (math.isfinite(dt_s) and 0.0 < dt_s <= MAX_DT_US / 1e6):
            raise ValueError(f"dt_s must be in (0, {MAX_DT_US / 1e6}] s, got {dt_s}")
        board = self.board
        self._take_samples()
        truth = board.truth()
        end_us = round((board.time_s + dt_s - self._t0_s) * 1e6)
        dt_us = max(0, end_us - self._sent_us)
        self._sent_us += dt_us
        uart0 = bytes(self._to_board[:MAX_CHUNK])
        del self._to_board[:MAX_CHUNK]
        uart1 = bytes(self._to_gps[:MAX_CHUNK])
        del self._to_gps[:MAX_CHUNK]
        flags = FLAG_IMU if self.imu_answers else 0
        flags |= FLAG_COMPASS if self.compass_answers else 0
        battery_mv = round(board.battery.voltage_v / DIVIDER * 1000.0)
        request = _REQ.pack(
            _REQ_MAGIC,
            dt_us,
            flags,
            *self._mpu,
            *self._mag,
            max(0, min(ADC_REF_MV, battery_mv)),
            0,
            *self.wheel_ticks,
            *self._sonar_mm(truth.n_m, truth.e_m, truth.yaw_rad),
            len(uart0),
            len(uart1),
        )
        try:
            reply = self._exchange(request + uart0 + uart1, dt_s)
        except FirmwareBoardError:
            self._kill()
            raise
        self.last = reply
        if reply.cpu_state in (_CPU_DONE, _CPU_CRASHED):
            raise FirmwareBoardError(
                f"the AVR stopped (simavr state {reply.cpu_state}) at {reply.avr_time_s:.6f} s"
                + self._stderr_tail()
            )
        now = board.time_s
        self.setpoint = (
            throttle_steering_command(reply, now) if self._ackermann else wheel_command(reply, now)
        )
        board.apply(self.setpoint)
        board.advance(dt_s)

    def close(self) -> None:
        """Stop the child (EOF on its stdin, then a kill if it does not go in 5 s)."""
        proc, self._proc = self._proc, None
        if proc is None:
            return
        self._selector.close()
        try:
            if proc.stdin is not None:
                proc.stdin.close()
        except OSError:
            pass
        try:
            proc.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5.0)
        if proc.stdout is not None:
            proc.stdout.close()
        self._stderr.close()

    def _kill(self) -> None:
        """After a protocol error the child cannot be trusted: stop it at once."""
        if self._proc is not None and self._proc.poll() is None:
            self._proc.kill()
        self.close()

    def __enter__(self) -> FirmwareBoard:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # -----------------------------------------------------------------------------------

    def _take_samples(self) -> None:
        for sample in self.board.samples():
            if isinstance(sample, ImuSample):
                self.imu = sample
                self._mpu, self._mag = imu_registers(sample)
            elif isinstance(sample, GpsSample):
                self._to_gps += nmea_sentences(sample, sample.time_s)
            elif isinstance(sample, WheelSample):
                self.wheel_ticks = (
                    _tick_count(sample.left_m * self._ticks_per_m),
                    _tick_count(sample.right_m * self._ticks_per_m),
                )

    def _sonar_mm(self, n_m: float, e_m: float, yaw_rad: float) -> list[int]:
        out = [SONAR_NOT_FITTED] * SONARS
        sonars = self.board.sonars
        if sonars is None:
            return out
        config = sonars.config
        for mount in config.ring.mounts:
            if not 0 <= mount.sensor_id < SONARS:
                continue
            d = nearest_echo(self.board.world, mount, n_m, e_m, yaw_rad, config.grazing_rad)
            out[mount.sensor_id] = (
                SONAR_NO_ECHO if d is None else max(0, min(SONAR_NOT_FITTED - 1, round(d * 1e3)))
            )
        return out

    def _exchange(self, request: bytes, dt_s: float) -> HarnessReply:
        proc = self._proc
        if proc is None or proc.stdin is None:
            raise FirmwareBoardError("the firmware board is closed")
        try:
            proc.stdin.write(request)
            proc.stdin.flush()
        except (BrokenPipeError, OSError) as exc:
            # The child has gone: say how it ended (a closed pipe means it exited).
            try:
                code: int | None = proc.wait(timeout=1.0)
            except subprocess.TimeoutExpired:
                code = None
            raise FirmwareBoardError(
                f"harness exited (code {code}) before the request ({exc})" + self._stderr_tail()
            ) from None
        deadline = time.monotonic() + self._timeout_s + 5.0 * dt_s
        header = self._read_exact(_REP.size, deadline)
        reply, n = _parse_reply(header)
        if n:
            self._from_board += self._read_exact(n, deadline)
        return reply

    def _read_exact(self, n: int, deadline: float) -> bytes:
        proc = self._proc
        assert proc is not None and proc.stdout is not None
        fd = proc.stdout.fileno()
        chunks: list[bytes] = []
        left = n
        while left:
            timeout = deadline - time.monotonic()
            if timeout <= 0.0 or not self._selector.select(timeout):
                raise FirmwareBoardError("harness did not answer in time" + self._stderr_tail())
            chunk = os.read(fd, left)
            if not chunk:
                code = proc.poll()
                raise FirmwareBoardError(
                    f"harness exited (code {code}) mid-reply" + self._stderr_tail()
                )
            chunks.append(chunk)
            left -= len(chunk)
        return b"".join(chunks)

    def _stderr_tail(self) -> str:
        try:
            self._stderr.seek(0, os.SEEK_END)
            size = self._stderr.tell()
            self._stderr.seek(max(0, size - 2000))
            text = self._stderr.read().decode("utf-8", "replace").strip()
        except (OSError, ValueError):
            return ""
        return f"; its stderr ends: {text}" if text else ""


def _tick_count(ticks: float) -> int:
    if not math.isfinite(ticks):
        return 0
    return max(-(2**31), min(2**31 - 1, round(ticks)))
