"""The board firmware compiled for the host, loaded with ctypes (for ``test_firmware_host``).

Theory of operation
-------------------
``make -C firmware host`` compiles ``firmware/src`` (the very sources of the AVR build)
with ``firmware/host`` (an Arduino API shim on a virtual clock, fake I2C devices, UART
wires at their baud rates, the ``hw.h`` register stub) into one shared library per
frame. The build is cached by a hash of its inputs (sources, Makefile, the MAVLink
generator, the pymavlink version) in ``firmware/build/host/<hash>``, under a file lock,
so repeated runs and parallel workers build once.

Each :class:`HostBoard` loads its own copy of the library (``dlopen`` shares a path's
globals, and the firmware's state is its globals), so every board starts at power-on.
Time moves only through the board's methods; nothing here sleeps or reads a clock.
Frames the board sends are parsed with the project's codec, as the companion would.
"""

from __future__ import annotations

import ctypes
import fcntl
import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, TypeVar

import pymavlink

from mavlink_bridge.wire import messages as msgs
from mavlink_bridge.wire.codec import Codec, Frame

FIRMWARE_DIR = Path(__file__).resolve().parent.parent / "firmware"
FRAMES = ("differential", "ackermann")

# Wiring (PROTOCOL.md): pin numbers of the Mega.
PIN_ENC_LEFT_A, PIN_ENC_LEFT_B = 2, 26
PIN_ENC_RIGHT_A, PIN_ENC_RIGHT_B = 3, 27
PIN_HB_IN1, PIN_HB_IN2, PIN_HB_IN3, PIN_HB_IN4 = 22, 23, 24, 25
PIN_SONAR_TRIG_FIRST = 30
PIN_SONAR_ECHO_FIRST = 62  # A8
PIN_A0 = 54
MPU6050 = 0x68
HMC5883L = 0x1E

# host_hw() registers (host_api.h)
HW_OCR4A, HW_OCR4B, HW_ICR4, HW_OCR1A, HW_OCR1B, HW_ICR1 = range(6)
HW_PCMSK2, HW_PCINT2_ON, HW_WDT_ON, HW_WDT_KICKS, HW_HBRIDGE_ON, HW_SERVO_ON = range(6, 12)

# NmeaResult (nmea.h)
NMEA_NONE, NMEA_GGA, NMEA_RMC, NMEA_OTHER, NMEA_BAD_CHECKSUM, NMEA_ABSURD = range(6)


class FirmwareBuildError(RuntimeError):
    """The host library could not be built (toolchain missing or a compile error)."""


def _inputs() -> list[Path]:
    files = [FIRMWARE_DIR / "Makefile", FIRMWARE_DIR / "tools" / "gen_mavlink.py"]
    for sub in ("src", "host"):
        files += sorted(p for p in (FIRMWARE_DIR / sub).rglob("*") if p.is_file())
    return files


def source_hash() -> str:
    """Hash of everything the host library is built from."""
    h = hashlib.sha256()
    h.update(f"pymavlink {pymavlink.__version__}\n".encode())
    for path in _inputs():
        h.update(str(path.relative_to(FIRMWARE_DIR)).encode() + b"\0")
        h.update(path.read_bytes() + b"\0")
    return h.hexdigest()[:16]


@contextmanager
def _locked(path: Path) -> Iterator[None]:
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def toolchain_missing() -> list[str]:
    """The host build's programs that are not on PATH."""
    return [tool for tool in ("make", "g++") if shutil.which(tool) is None]


def build_host_libraries() -> dict[str, Path]:
    """Build (or find in the cache) the host library of each frame; frame name to path."""
    missing = toolchain_missing()
    if missing:
        raise FirmwareBuildError(f"missing on PATH: {', '.join(missing)}")
    rel = Path("build") / "host" / source_hash()
    out = FIRMWARE_DIR / rel
    libs = {frame: out / f"librover_host_{frame}.so" for frame in FRAMES}
    if all(lib.exists() for lib in libs.values()):
        return libs
    with _locked(FIRMWARE_DIR / "build" / "host" / ".lock"):
        if not all(lib.exists() for lib in libs.values()):
            done = subprocess.run(
                [
                    "make",
                    "-C",
                    str(FIRMWARE_DIR),
                    "host",
                    f"HOST_DIR={rel}",
                    f"PYTHON={sys.executable}",
                ],
                capture_output=True,
                text=True,
                check=False,
            )
            if done.returncode != 0:
                raise FirmwareBuildError(done.stdout[-4000:] + done.stderr[-4000:])
            _prune(out)
    return libs


def _prune(keep: Path) -> None:
    """Remove the cached builds of other source states (under the build lock)."""
    for stale in keep.parent.iterdir():
        name = stale.name
        if stale != keep and stale.is_dir() and len(name) == 16 and name.isalnum():
            shutil.rmtree(stale, ignore_errors=True)


_U8P = ctypes.POINTER(ctypes.c_uint8)
_F32P = ctypes.POINTER(ctypes.c_float)
_I32P = ctypes.POINTER(ctypes.c_int32)
_U64P = ctypes.POINTER(ctypes.c_uint64)

_SIGNATURES: dict[str, tuple[Any, list[Any]]] = {
    "host_reset": (None, [ctypes.c_uint64]),
    "host_setup": (None, []),
    "host_loop": (None, []),
    "host_run": (None, [ctypes.c_uint64, ctypes.c_uint32]),
    "host_advance_us": (None, [ctypes.c_uint64]),
    "host_now_us": (ctypes.c_uint64, []),
    "host_loops": (ctypes.c_uint32, []),
    "host_serial_feed": (None, [ctypes.c_int, ctypes.c_char_p, ctypes.c_size_t]),
    "host_serial_take": (ctypes.c_size_t, [ctypes.c_int, _U8P, ctypes.c_size_t]),
    "host_serial_baud": (ctypes.c_uint32, [ctypes.c_int]),
    "host_serial_rx_overflows": (ctypes.c_uint32, [ctypes.c_int]),
    "host_serial_blocked_writes": (ctypes.c_uint32, [ctypes.c_int]),
    "host_serial_wire_pending": (ctypes.c_size_t, [ctypes.c_int]),
    "host_pin_set": (None, [ctypes.c_int, ctypes.c_int]),
    "host_pin_schedule": (None, [ctypes.c_int, ctypes.c_int, ctypes.c_uint64]),
    "host_pin_get": (ctypes.c_int, [ctypes.c_int]),
    "host_pin_mode": (ctypes.c_int, [ctypes.c_int]),
    "host_pin_log_take": (ctypes.c_size_t, [_U64P, _U8P, _U8P, ctypes.c_size_t]),
    "host_sonar_set": (None, [ctypes.c_int, ctypes.c_int, ctypes.c_uint32]),
    "host_sonar_triggers": (ctypes.c_uint32, [ctypes.c_int]),
    "host_sonar_short_triggers": (ctypes.c_uint32, [ctypes.c_int]),
    "host_i2c_present": (None, [ctypes.c_int, ctypes.c_int]),
    "host_i2c_stall_us": (None, [ctypes.c_uint32]),
    "host_i2c_reg": (ctypes.c_uint8, [ctypes.c_int, ctypes.c_int]),
    "host_i2c_transfers": (ctypes.c_uint32, [ctypes.c_int]),
    "host_i2c_clock_hz": (ctypes.c_uint32, []),
    "host_mpu_set": (None, [ctypes.c_int16] * 7),
    "host_hmc_set": (None, [ctypes.c_int16] * 3),
    "host_adc_set": (None, [ctypes.c_int, ctypes.c_int]),
    "host_irq_while_disabled": (ctypes.c_uint32, []),
    "host_hw": (ctypes.c_uint32, [ctypes.c_int]),
    "host_set_reset_by_watchdog": (None, [ctypes.c_int]),
    "host_wdt_max_gap_us": (ctypes.c_uint64, []),
    "host_kalman_run": (
        None,
        [ctypes.c_int, ctypes.c_float, ctypes.c_int, _F32P, _F32P, _F32P, _F32P, _F32P, _F32P],
    ),
    "host_wrap_deg": (ctypes.c_float, [ctypes.c_float]),
    "host_double_bits": (ctypes.c_uint64, [ctypes.c_float]),
    "host_nmea_parse": (ctypes.c_int, [ctypes.c_char_p, _I32P]),
    "host_sonar_slot_count": (ctypes.c_uint8, []),
    "host_sonar_slot_members": (ctypes.c_uint8, [ctypes.c_uint8]),
}

_copies = tempfile.TemporaryDirectory(prefix="rover-host-")
_copy_count = 0


def load_library(path: Path) -> ctypes.CDLL:
    """A private copy of the library at ``path``: its own globals, so its own board."""
    global _copy_count
    _copy_count += 1
    copy = Path(_copies.name) / f"board-{os.getpid()}-{_copy_count}.so"
    shutil.copyfile(path, copy)
    try:
        lib = ctypes.CDLL(str(copy))
    finally:
        copy.unlink()  # the mapping stays; nothing to clean up later
    for name, (restype, argtypes) in _SIGNATURES.items():
        fn = getattr(lib, name)
        fn.restype = restype
        fn.argtypes = argtypes
    return lib


M = TypeVar("M", bound=msgs.Message)


class HostBoard:
    """One board at power-on: the firmware plus its simulated surroundings.

    ``setup()`` runs the firmware's setup(); ``run(seconds)`` its loop every
    ``period_us``. Frames the board sent accumulate in ``frames`` (parsed with the
    project's codec, in order) each time :meth:`collect` runs (``run`` calls it).
    """

    def __init__(self, library: Path, *, start_us: int = 0) -> None:
        self.lib = load_library(library)
        self.lib.host_reset(start_us)
        self.codec = Codec(system_id=1, component_id=1)  # the companion's
        self.board_codec = Codec(system_id=1, component_id=1)  # parses what the board sent
        self.frames: list[Frame] = []
        self.raw = bytearray()

    # ---- time ----------------------------------------------------------------------
    def setup(self) -> None:
        self.lib.host_setup()

    def run(self, seconds: float, period_us: int = 1000) -> None:
        self.lib.host_run(round(seconds * 1e6), period_us)
        self.collect()

    def advance(self, seconds: float) -> None:
        self.lib.host_advance_us(round(seconds * 1e6))

    @property
    def now_us(self) -> int:
        return int(self.lib.host_now_us())

    # ---- the companion link ----------------------------------------------------------
    def feed(self, data: bytes, port: int = 0) -> None:
        self.lib.host_serial_feed(port, data, len(data))

    def send(self, *messages: msgs.Message) -> None:
        self.feed(b"".join(self.codec.encode(m) for m in messages))

    def take(self, port: int = 0) -> bytes:
        out = bytearray()
        buf = (ctypes.c_uint8 * 4096)()
        while True:
            n = self.lib.host_serial_take(port, buf, len(buf))
            if n == 0:
                return bytes(out)
            out += bytes(buf[:n])

    def collect(self) -> list[Frame]:
        data = self.take()
        self.raw += data
        new = self.board_codec.parse(data)
        self.frames += new
        return new

    def messages(self, kind: type[M]) -> list[M]:
        return [f.message for f in self.frames if isinstance(f.message, kind)]

    def last(self, kind: type[M]) -> M:
        found = self.messages(kind)
        assert found, f"the board sent no {kind.__name__}"
        return found[-1]

    def texts(self) -> list[str]:
        return [m.text for m in self.messages(msgs.Statustext)]

    def clear(self) -> None:
        self.frames.clear()

    # ---- surroundings -------------------------------------------------------------------
    def pin(self, pin: int) -> int:
        return int(self.lib.host_pin_get(pin))

    def set_pin(self, pin: int, level: int) -> None:
        self.lib.host_pin_set(pin, level)

    def hw(self, which: int) -> int:
        return int(self.lib.host_hw(which))

    def pin_log(self) -> list[tuple[int, int, int]]:
        """(time_us, pin, level) of each change the firmware wrote, oldest first."""
        out: list[tuple[int, int, int]] = []
        n = 4096
        times = (ctypes.c_uint64 * n)()
        pins = (ctypes.c_uint8 * n)()
        levels = (ctypes.c_uint8 * n)()
        while True:
            got = self.lib.host_pin_log_take(times, pins, levels, n)
            out += [(int(times[i]), int(pins[i]), int(levels[i])) for i in range(got)]
            if got < n:
                return out

    def encoder_ticks(self, side: str, ticks: int) -> None:
        """``ticks`` quadrature cycles on one wheel (negative: backwards)."""
        a, b = (
            (PIN_ENC_LEFT_A, PIN_ENC_LEFT_B)
            if side == "left"
            else (PIN_ENC_RIGHT_A, PIN_ENC_RIGHT_B)
        )
        for _ in range(abs(ticks)):
            # forward: A rises while B is low; backward: while B is high
            self.set_pin(a, 0)
            self.set_pin(b, 0 if ticks > 0 else 1)
            self.set_pin(a, 1)
            self.set_pin(b, 1 if ticks > 0 else 0)

    def set_imu(
        self,
        accel: tuple[int, int, int] = (0, 0, 8192),
        gyro: tuple[int, int, int] = (0, 0, 0),
        temp: int = 0,
    ) -> None:
        """Raw MPU-6050 registers, chip axes (X forward, Y left, Z up)."""
        self.lib.host_mpu_set(*accel, temp, *gyro)

    def set_mag(self, field: tuple[int, int, int]) -> None:
        """Raw HMC5883L registers, chip axes (X forward, Y left, Z up)."""
        self.lib.host_hmc_set(*field)


def actuator(
    controls: Iterable[float],
    *,
    group: int = 1,
    target_system: int = 1,
    target_component: int = 158,
    time_usec: int = 0,
) -> msgs.SetActuatorControlTarget:
    values = tuple(float(c) for c in controls)
    values = values + (0.0,) * (8 - len(values))
    return msgs.SetActuatorControlTarget(
        time_usec=time_usec,
        group_mlx=group,
        target_system=target_system,
        target_component=target_component,
        controls=values,
    )


def nmea(body: str) -> bytes:
    """``body`` (between ``$`` and ``*``) as a sentence with its checksum and CR LF."""
    checksum = 0
    for ch in body.encode("ascii"):
        checksum ^= ch
    return f"${body}*{checksum:02X}\r\n".encode("ascii")


def as_floats(values: Iterable[float]) -> Any:
    data = list(values)
    return (ctypes.c_float * len(data))(*data)
