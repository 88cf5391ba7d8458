"""Child processes for the integration tests with real clients: ``rover sitl``, MAVProxy.

Theory of operation
-------------------
A child's merged stdout and stderr are read by a daemon thread into a list of lines,
from the moment it starts until it exits, so a chatty child never blocks on a full
pipe and every line stays available for the assertion message of a failing test.
:meth:`Child.expect` waits, up to a deadline, for a line matching a pattern *after*
the lines earlier calls consumed (a cursor, as pexpect has), and fails with the output
seen so far; nothing here sleeps for a fixed time.

:func:`running_sitl` starts ``rover sitl --no-default-links`` with the links given
and waits for its ``ready`` line; on exit it stops it with SIGINT (as Ctrl-C: the tlog
is closed, the state saved) and kills it only if it does not stop in time.
:func:`running_mavproxy` starts MAVProxy headless with commands written to its stdin.

The pymavlink helpers at the end (:func:`connect`, :func:`recv`) are what every test
uses to talk to the vehicle from the test process itself. pymavlink picks its wire
protocol when ``mavutil`` is first imported, so this module makes it MAVLink 2 even if
another test module imported ``mavutil`` before ``MAVLINK20`` was set.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

os.environ["MAVLINK20"] = "1"  # before pymavlink's mavutil is imported, where it is not yet
import pytest
from pymavlink import mavutil

from bench.conformance.peers import ardupilot, ardupilot_binary, ardupilot_path

if mavutil.mavlink.WIRE_PROTOCOL_VERSION != "2.0":  # imported earlier, without MAVLINK20
    mavutil.set_dialect(mavutil.current_dialect)

READY_TIMEOUT_S = 60.0
STOP_TIMEOUT_S = 20.0


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    """A port on 127.0.0.1 nothing is bound to right now."""
    with socket.socket(socket.AF_INET, kind) as probe:
        probe.bind(("127.0.0.1", 0))
        port: int = probe.getsockname()[1]
        return port


class Child:
    """A child process whose output is collected line by line as it comes."""

    def __init__(self, process: subprocess.Popen[str], name: str) -> None:
        self.process = process
        self.name = name
        self.lines: list[str] = []
        self._cursor = 0
        self._closed = False
        self._changed = threading.Condition()
        self._reader = threading.Thread(target=self._read, name=f"{name}-stdout", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        stream = self.process.stdout
        assert stream is not None
        for line in stream:
            with self._changed:
                self.lines.append(line.rstrip("\r\n"))
                self._changed.notify_all()
        with self._changed:
            self._closed = True
            self._changed.notify_all()

    def output(self) -> str:
        with self._changed:
            return "\n".join(self.lines)

    def expect(self, pattern: str, timeout_s: float) -> re.Match[str]:
        """The first line after the cursor that matches ``pattern``; moves the cursor past it.

        Fails (AssertionError with the output so far) if no such line comes within
        ``timeout_s`` wall-clock seconds or the child's output ends first.
        """
        regex = re.compile(pattern)
        deadline = time.monotonic() + timeout_s
        with self._changed:
            while True:
                while self._cursor < len(self.lines):
                    line = self.lines[self._cursor]
                    self._cursor += 1
                    match = regex.search(line)
                    if match:
                        return match
                remaining = deadline - time.monotonic()
                if self._closed or remaining <= 0:
                    why = "exited" if self._closed else f"no match within {timeout_s} s"
                    tail = "\n".join(self.lines[-60:])
                    raise AssertionError(f"{self.name}: {pattern!r}: {why}; output:\n{tail}")
                self._changed.wait(remaining)

    def stop(self, signum: int = signal.SIGINT, timeout_s: float = STOP_TIMEOUT_S) -> int:
        """Signal the child, wait for it (kill it after ``timeout_s``); its exit code."""
        process = self.process
        if process.poll() is None:
            process.send_signal(signum)
            try:
                process.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
        self._reader.join(timeout=timeout_s)
        return process.returncode


class SitlProcess(Child):
    """``rover sitl`` running, with what its banner said."""

    @property
    def banner(self) -> list[str]:
        with self._changed:
            end = self.lines.index("ready") if "ready" in self.lines else len(self.lines)
            return list(self.lines[:end])

    @property
    def tlog(self) -> Path:
        for line in self.banner:
            if line.strip().startswith("log:"):
                return Path(line.split(":", 1)[1].strip())
        raise AssertionError(f"no log line in the banner: {self.banner}")

    def output_after_stop(self) -> str:
        self.stop()
        return self.output()


def sitl_command(state_dir: Path, *args: str) -> list[str]:
    """``rover sitl`` with only the links in ``args``; no web page unless ``args`` has
    ``--web ADDR:PORT`` (many run at once: none takes the default port 8080)."""
    web = any(arg == "--web" or arg.startswith("--web=") for arg in args)
    return [
        sys.executable,
        "-m",
        "rover",
        "sitl",
        "--no-default-links",
        *(() if web else ("--no-web",)),
        "--state-dir",
        str(state_dir),
        *args,
    ]


@contextlib.contextmanager
def running_sitl(state_dir: Path, *args: str) -> Iterator[SitlProcess]:
    """Start ``rover sitl --no-default-links ARGS`` and wait for its "ready" line."""
    command = sitl_command(state_dir, *args)
    process = subprocess.Popen(
        command,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
        text=True,
        bufsize=1,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    sitl = SitlProcess(process, "rover sitl")
    try:
        sitl.expect(r"^ready$", READY_TIMEOUT_S)
        yield sitl
    finally:
        sitl.stop()


class MavproxyProcess(Child):
    """MAVProxy headless: commands go to its stdin, its console output is :meth:`expect`-ed."""

    def send(self, command: str) -> None:
        stdin = self.process.stdin
        assert stdin is not None, "started without stdin"
        stdin.write(command + "\n")
        stdin.flush()


def client_executable(name: str) -> str:
    """A ground-station tool on PATH (``mavproxy.py``, ``mavlogdump.py``), or a clear failure."""
    found = shutil.which(name)
    if found is None:
        raise AssertionError(f"{name} is not on PATH: pip install the test extras")
    return found


@contextlib.contextmanager
def running_mavproxy(master: str, cwd: Path, *cmds: str) -> Iterator[MavproxyProcess]:
    """``mavproxy.py --master=MASTER --no-state`` in ``cwd`` with ``--cmd`` set up first.

    ``--cmd`` runs before the link is up, so it suits settings (``set param_ftp 0``); the
    rest is sent with :meth:`MavproxyProcess.send` once the vehicle was detected.
    """
    command = [
        client_executable("mavproxy.py"),
        f"--master={master}",
        "--no-state",
        "--cmd",
        "; ".join(cmds) if cmds else "set param_ftp 0",
    ]
    process = subprocess.Popen(
        command,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        bufsize=1,
        cwd=cwd,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    mavproxy = MavproxyProcess(process, "mavproxy")
    try:
        yield mavproxy
    finally:
        with contextlib.suppress(OSError, ValueError):
            mavproxy.send("exit")
        assert process.stdin is not None
        with contextlib.suppress(OSError, ValueError):
            process.stdin.close()
        mavproxy.stop(signal.SIGTERM, timeout_s=10.0)


# -- pymavlink, from the test process ------------------------------------------------------

PREARM_CHECK = 268435456  # MAV_SYS_STATUS_PREARM_CHECK


def connect(url: str, source_component: int = 190) -> Any:
    """A pymavlink connection from 255/``source_component`` that heard the vehicle."""
    conn = mavutil.mavlink_connection(url, source_system=255, source_component=source_component)
    heartbeat = conn.wait_heartbeat(timeout=10)
    if heartbeat is None:
        conn.close()
        raise AssertionError(f"no heartbeat on {url}")
    assert (heartbeat.type, heartbeat.autopilot) == (10, 3), heartbeat
    assert conn.target_system == 1
    return conn


def from_vehicle(message: Any) -> bool:
    return bool(message.get_srcSystem() == 1 and message.get_srcComponent() == 1)


def recv(
    conn: Any,
    types: list[str],
    timeout_s: float,
    condition: Callable[[Any], bool] = from_vehicle,
) -> Any:
    """The next message of ``types`` for which ``condition`` holds, within ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    seen: list[str] = []
    while (remaining := deadline - time.monotonic()) > 0:
        message = conn.recv_match(type=types, blocking=True, timeout=remaining)
        if message is None:
            continue
        if condition(message):
            return message
        seen.append(str(message))
    raise AssertionError(f"no matching {types} within {timeout_s} s; seen: {seen[-5:]}")


def wait_until_armable(conn: Any, timeout_s: float = 15.0) -> Any:
    """The first SYS_STATUS saying PREARM_CHECK healthy (the vehicle would arm)."""
    return recv(
        conn,
        ["SYS_STATUS"],
        timeout_s,
        lambda m: from_vehicle(m) and bool(m.onboard_control_sensors_health & PREARM_CHECK),
    )


def drain(conn: Any) -> int:
    """Drop what the connection has already received; how many messages that was."""
    count = 0
    while conn.recv_match(blocking=False) is not None:
        count += 1
    return count


def read_param(conn: Any, name: str, timeout_s: float = 5.0) -> Any:
    """PARAM_VALUE for ``name``, asked with PARAM_REQUEST_READ by name.

    What was received before the request is dropped first: the vehicle broadcasts the
    echo of another station's PARAM_SET, which would otherwise pass for the answer.
    """
    drain(conn)
    conn.mav.param_request_read_send(1, 1, name.encode(), -1)
    return recv(
        conn,
        ["PARAM_VALUE"],
        timeout_s,
        lambda m: from_vehicle(m) and m.param_id == name,
    )


def seq_is(seq: int) -> Callable[[Any], bool]:
    return lambda message: from_vehicle(message) and message.seq == seq


def download_by_hand(conn: Any) -> list[Any]:
    """The vehicle's mission, item by item with MISSION_REQUEST_INT, then our final ACK."""
    conn.mav.mission_request_list_send(1, 1, 0)
    count = recv(conn, ["MISSION_COUNT"], 5.0).count
    items: list[Any] = []
    for seq in range(count):
        conn.mav.mission_request_int_send(1, 1, seq, 0)
        items.append(recv(conn, ["MISSION_ITEM_INT"], 5.0, seq_is(seq)))
    conn.mav.mission_ack_send(1, 1, 0, 0)
    return items


# -- a vehicle and its peer ----------------------------------------------------------------

#: The vehicles a conformance test runs against, each the same way.
PEERS = ("rover sitl", "ardupilot")


@dataclass(frozen=True, slots=True)
class Target:
    """A vehicle under test (one of :data:`PEERS`) and the MAVLink URL it serves."""

    name: str
    url: str


@contextlib.contextmanager
def running_peer(
    name: str,
    workdir: Path,
    ardupilot_instance: int,
    ready: Callable[[Target], None] | None = None,
) -> Iterator[Target]:
    """``rover sitl`` in real time on TCP, or ArduPilot Rover's SITL at 10x (the calling
    test is skipped when its binary is not there); ``ready`` is waited for before the
    target is handed out."""
    with contextlib.ExitStack() as stack:
        if name == "ardupilot":
            if ardupilot_binary() is None:
                pytest.skip(f"ArduPilot's SITL binary is not at {ardupilot_path()}")
            peer = stack.enter_context(ardupilot(10.0, ardupilot_instance))
            target = Target(name, peer.url)
        else:
            port = free_port(socket.SOCK_STREAM)
            stack.enter_context(running_sitl(workdir / "state", "--gcs", f"tcpin:127.0.0.1:{port}"))
            target = Target(name, f"tcp:127.0.0.1:{port}")
        if ready is not None:
            ready(target)
        yield target


def collect(conn: Any, types: list[str], seconds: float) -> list[Any]:
    """Everything of ``types`` from the vehicle (1/1) for ``seconds``."""
    got = []
    deadline = time.monotonic() + seconds
    while (remaining := deadline - time.monotonic()) > 0:
        message = conn.recv_match(type=types, blocking=True, timeout=remaining)
        if message is not None and from_vehicle(message):
            got.append(message)
    return got
