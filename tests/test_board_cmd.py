"""``rover board`` as a real child process, on stdio, a pty and UDP.

Each test starts the board of the bundled ``default`` scenario and plays the
companion with the project's codec: heartbeats must arrive, a command stream must
move the wheels (WHEEL_DISTANCE grows), and SIGTERM or the end of stdin must end the
child with exit status 0. Commands are paced by the board's own 50 Hz SCALED_IMU (one
command per IMU message), so nothing here sleeps; every wait is a bounded ``select``
against a deadline.
"""

from __future__ import annotations

import contextlib
import os
import select
import signal
import socket
import subprocess
import sys
import time
import tty
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO

import pytest

from autopilot.messages import WheelCommand
from mavlink_bridge.board import board_protocol as bp
from mavlink_bridge.wire.codec import Codec
from mavlink_bridge.wire.messages import Heartbeat, ScaledImu, WheelDistance
from rover import board_cmd

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parent.parent
START_TIMEOUT_S = 60.0
DRIVE_TIMEOUT_S = 20.0
STOP_TIMEOUT_S = 20.0


def board_command() -> list[str]:
    """``python -m rover board`` once cli.py registers it; the module itself until then."""
    from rover import cli

    for action in cli.build_parser()._actions:
        choices = action.choices
        if isinstance(choices, dict) and "board" in choices:
            return [sys.executable, "-m", "rover", "board"]
    return [sys.executable, "-m", "rover.board_cmd"]


@contextlib.contextmanager
def running(args: list[str], **popen: object) -> Iterator[subprocess.Popen[bytes]]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
    process = subprocess.Popen(  # type: ignore[call-overload]
        [*board_command(), "default", *args],
        cwd=ROOT,
        env=env,
        stderr=subprocess.PIPE,
        **popen,
    )
    try:
        yield process
    finally:
        if process.poll() is None:
            process.kill()
        process.wait(STOP_TIMEOUT_S)
        for stream in (process.stdin, process.stdout, process.stderr):
            if stream is not None:
                stream.close()


def stderr_of(process: subprocess.Popen[bytes]) -> str:
    assert process.stderr is not None
    return process.stderr.read().decode(errors="replace")


def wait_select(fd: int | socket.socket, deadline: float) -> bool:
    timeout = deadline - time.monotonic()
    if timeout <= 0:
        return False
    readable, _, _ = select.select([fd], [], [], min(timeout, 1.0))
    return bool(readable)


def drive(recv: Callable[[float], bytes], send: Callable[[bytes], None]) -> Codec:
    """Heartbeats arrive; commands, one per IMU message, roll the wheels forward and a
    heartbeat while driving says ACTIVE."""
    codec = Codec(bp.BOARD_SYSTEM_ID, bp.COMPANION_COMPONENT_ID)
    deadline = time.monotonic() + START_TIMEOUT_S
    heartbeats: list[Heartbeat] = []
    while len(heartbeats) < 2:
        assert time.monotonic() < deadline, f"{len(heartbeats)} heartbeats"
        for frame in codec.parse(recv(deadline)):
            if isinstance(frame.message, Heartbeat):
                heartbeats.append(frame.message)
    assert heartbeats[0].type == 18 and heartbeats[0].custom_mode == 0
    assert heartbeats[-1].system_status == 3  # standby: no command yet
    command = WheelCommand(time_s=0.0, left_norm=0.6, right_norm=0.6)
    deadline = time.monotonic() + DRIVE_TIMEOUT_S
    wheels = (0.0, 0.0)
    active = False
    sent = 0
    while min(wheels) < 0.3 or not active:
        assert time.monotonic() < deadline, f"wheels at {wheels} after {sent} commands"
        for frame in codec.parse(recv(deadline)):
            message = frame.message
            if isinstance(message, ScaledImu):
                send(codec.encode(bp.command_message(command, message.time_boot_ms * 1000)))
                sent += 1
            elif isinstance(message, WheelDistance):
                wheels = (message.distance[0], message.distance[1])
            elif isinstance(message, Heartbeat):
                active = active or message.system_status == 4
    assert sent > 10
    assert codec.stats.bad_crc == 0
    return codec


def _reader(stream: IO[bytes]) -> Callable[[float], bytes]:
    fd = stream.fileno()

    def recv(deadline: float) -> bytes:
        return os.read(fd, 65536) if wait_select(fd, deadline) else b""

    return recv


def test_stdio_drives_and_ends_at_end_of_stdin() -> None:
    with running(["--link", "stdio"], stdin=subprocess.PIPE, stdout=subprocess.PIPE) as child:
        assert child.stdin is not None and child.stdout is not None
        stdin = child.stdin

        def send(data: bytes) -> None:
            stdin.write(data)
            stdin.flush()

        codec = drive(_reader(child.stdout), send)
        stdin.close()  # end of stdin: the board stops
        # Everything on stdout, to the end, is MAVLink: status lines go to stderr.
        fd = child.stdout.fileno()
        deadline = time.monotonic() + STOP_TIMEOUT_S
        while True:
            assert time.monotonic() < deadline, "stdout still open after the end of stdin"
            if wait_select(fd, deadline):
                data = os.read(fd, 65536)
                if not data:
                    break
                codec.parse(data)
        assert codec.stats.bad_crc == 0
        assert child.wait(STOP_TIMEOUT_S) == 0
        text = stderr_of(child)
    assert "ready" in text and "rover board: stopped" in text, text


def test_pty_serial_link_drives_and_sigterm_ends_it() -> None:
    master, slave = os.openpty()
    try:
        tty.setraw(slave)
        path = os.ttyname(slave)
        with running(
            ["--link", f"serial:{path}:115200"],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
        ) as child:

            def recv(deadline: float) -> bytes:
                return os.read(master, 65536) if wait_select(master, deadline) else b""

            def send(data: bytes) -> None:
                view = memoryview(data)
                while view:
                    view = view[os.write(master, view) :]

            drive(recv, send)
            child.send_signal(signal.SIGTERM)
            assert child.wait(STOP_TIMEOUT_S) == 0
            assert child.stdout is not None
            assert child.stdout.read() == b""  # status goes to stderr only
            text = stderr_of(child)
        assert f"serial:{path}" in text and "rover board: stopped" in text, text
    finally:
        os.close(master)
        os.close(slave)


def test_udp_link_drives_and_sigterm_ends_it() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
        peer: list[tuple[str, int]] = []
        with running(
            ["--link", f"udpout:127.0.0.1:{port}"],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
        ) as child:

            def recv(deadline: float) -> bytes:
                if not wait_select(sock, deadline):
                    return b""
                data, address = sock.recvfrom(65536)
                peer[:] = [address]
                return data

            def send(data: bytes) -> None:
                sock.sendto(data, peer[0])

            drive(recv, send)
            child.send_signal(signal.SIGTERM)
            assert child.wait(STOP_TIMEOUT_S) == 0
            assert child.stdout is not None
            assert child.stdout.read() == b""  # status goes to stderr only
            text = stderr_of(child)
        assert f"link udpout:127.0.0.1:{port}" in text and "rover board: stopped" in text, text


def test_duration_and_speedup_end_it_by_itself() -> None:
    with running(
        ["--link", "stdio", "--speedup", "20", "--duration", "5"],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
    ) as child:
        assert child.stdout is not None
        recv = _reader(child.stdout)
        codec = Codec(1, 1)
        deadline = time.monotonic() + START_TIMEOUT_S
        beats = 0
        while time.monotonic() < deadline:
            data = recv(deadline)
            if not data and child.poll() is not None:
                break
            beats += sum(isinstance(f.message, Heartbeat) for f in codec.parse(data))
        assert child.wait(STOP_TIMEOUT_S) == 0
        text = stderr_of(child)
    assert beats in (5, 6), beats  # at 0, 1, ... 5 s of board time
    assert "stopped at 5.00 s" in text, text


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["no_such_scenario", "--link", "stdio"], "no scenario file"),
        (["default", "--link", "carrier-pigeon:1"], "bad link URL"),
        (["default", "--link", "stdio", "--speedup", "0"], "--speedup"),
        (["default", "--link", "stdio", "--duration", "-1"], "--duration"),
    ],
)
def test_bad_arguments_are_usage_errors(
    args: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert board_cmd.main(args) == 2
    assert message in capsys.readouterr().err
