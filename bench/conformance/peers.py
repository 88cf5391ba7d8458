"""The two peers a conformance run compares: ArduPilot Rover's SITL and ``rover sitl``.

Each is started in a scratch directory of its own, serves MAVLink 2 on a TCP port on
127.0.0.1, and is stopped (then killed if it does not stop) when its context ends.
ArduPilot's binary is optional: :func:`ardupilot_binary` says where it is, or None.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
#: Where the ArduPilot Rover SITL binary and its defaults files are kept beside the repository.
PEER_DIR = REPO.parent / "shared" / "peers" / "ardupilot"
#: ArduPilot's SITL and ``rover sitl`` start at the same home (square_ideal's).
HOME = "40.95585,-76.8845,140,0"
SCENARIO = "square_ideal"
START_TIMEOUT_S = 60.0
STOP_TIMEOUT_S = 15.0


@dataclass(frozen=True, slots=True, kw_only=True)
class Peer:
    """A running vehicle: its name, MAVLink URL, speed-up and process id."""

    name: str
    url: str
    port: int
    speedup: float
    output: list[str]
    #: The vehicle's process (for its CPU time in /proc); None where it is not known.
    pid: int | None = None


def ardupilot_path() -> Path:
    """Where ArduPilot's ``ardurover`` is looked for (``ARDUROVER`` in the environment)."""
    override = os.environ.get("ARDUROVER")
    return Path(override) if override else PEER_DIR / "ardurover"


def ardupilot_binary() -> Path | None:
    """ArduPilot's ``ardurover`` if it is there and executable."""
    path = ardupilot_path()
    return path if path.is_file() and os.access(path, os.X_OK) else None


def free_instance(instances: Iterable[int]) -> int:
    """The first of ``instances`` whose ArduPilot SITL TCP ports (5760 + 10·I, +2, +3) are
    free."""
    tried = []
    for instance in instances:
        tried.append(instance)
        with contextlib.ExitStack() as stack:
            try:
                for offset in (0, 2, 3):
                    sock = stack.enter_context(socket.socket(socket.AF_INET, socket.SOCK_STREAM))
                    sock.bind(("127.0.0.1", 5760 + 10 * instance + offset))
            except OSError:
                continue
            return instance
    raise RuntimeError(f"no free ArduPilot SITL instance among {tried}")


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port: int = probe.getsockname()[1]
        return port


def _collect(process: subprocess.Popen[str], lines: list[str]) -> threading.Thread:
    def read() -> None:
        assert process.stdout is not None
        for line in process.stdout:
            lines.append(line.rstrip("\n"))

    thread = threading.Thread(target=read, daemon=True)
    thread.start()
    return thread


def _wait_for_port(port: int, process: subprocess.Popen[str], lines: list[str]) -> None:
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline:
        if process.poll() is not None:
            tail = "\n".join(lines[-20:])
            raise RuntimeError(f"peer exited with {process.returncode}:\n{tail}")
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
            probe.settimeout(0.5)
            if probe.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.1)
    raise RuntimeError(f"peer did not open TCP port {port} within {START_TIMEOUT_S} s")


def _stop(process: subprocess.Popen[str], signum: int) -> None:
    if process.poll() is None:
        process.send_signal(signum)
        try:
            process.wait(timeout=STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


def ardupilot_command(
    binary: Path,
    instance: int,
    speedup: float,
    model: str = "rover-skid",
    defaults_files: bool = True,
    extra: tuple[str, ...] = (),
) -> list[str]:
    """The SITL's command line; without ``defaults_files``, the firmware's own defaults;
    ``extra`` arguments last (e.g. ``--serial1 udpclient:127.0.0.1:PORT``)."""
    defaults = [PEER_DIR / "rover.parm"]
    if model == "rover-skid":
        defaults.append(PEER_DIR / "rover-skid.parm")
    chosen = ["--defaults", ",".join(str(path) for path in defaults)] if defaults_files else []
    return [
        str(binary),
        "-w",
        "--model",
        model,
        "--speedup",
        f"{speedup:g}",
        "--slave",
        "0",
        *chosen,
        "--sim-address=127.0.0.1",
        f"-I{instance}",
        "--home",
        HOME,
        *extra,
    ]


@contextlib.contextmanager
def ardupilot(
    speedup: float,
    instance: int,
    defaults_files: bool = True,
    model: str = "rover-skid",
    extra: tuple[str, ...] = (),
    workdir: Path | None = None,
) -> Iterator[Peer]:
    """ArduPilot Rover SITL (``model``: skid steering by default) on TCP 5760 + 10·instance,
    wiped at start (see :func:`ardupilot_command` for the rest), run in ``workdir`` (e.g. one
    with a ``logs/`` folder already in it) or else in a scratch directory of its own."""
    binary = ardupilot_binary()
    if binary is None:
        raise RuntimeError(f"no ArduPilot Rover SITL binary at {ardupilot_path()}")
    port = 5760 + 10 * instance
    with contextlib.ExitStack() as scratch:
        if workdir is None:
            workdir = Path(
                scratch.enter_context(
                    tempfile.TemporaryDirectory(prefix=f"conformance-ap{instance}-")
                )
            )
        process = subprocess.Popen(
            ardupilot_command(
                binary, instance, speedup, model=model, defaults_files=defaults_files, extra=extra
            ),
            cwd=workdir,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            text=True,
        )
        lines: list[str] = []
        reader = _collect(process, lines)
        try:
            _wait_for_port(port, process, lines)
            yield Peer(
                name="ardupilot",
                url=f"tcp:127.0.0.1:{port}",
                port=port,
                speedup=speedup,
                output=lines,
                pid=process.pid,
            )
        finally:
            _stop(process, signal.SIGTERM)
            reader.join(timeout=STOP_TIMEOUT_S)


@contextlib.contextmanager
def ardupilot_udp(workdir: Path, instance: int, port: int, speedup: float = 1) -> Iterator[None]:
    """ArduPilot Rover SITL in ``workdir`` with its SERIAL0 sending UDP to
    127.0.0.1:``port`` (the client listens, as it does for ``rover sitl --gcs udpout:``);
    nothing to wait for, so it yields at once."""
    binary = ardupilot_binary()
    if binary is None:
        raise RuntimeError(f"no ArduPilot Rover SITL binary at {ardupilot_path()}")
    command = ardupilot_command(
        binary, instance, speedup, extra=("--serial0", f"udpclient:127.0.0.1:{port}")
    )
    process = subprocess.Popen(
        command, cwd=workdir, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, text=True
    )
    try:
        yield
    finally:
        _stop(process, signal.SIGTERM)


@contextlib.contextmanager
def rover(speedup: float) -> Iterator[Peer]:
    """``rover sitl --scenario square_ideal`` with a scratch state directory, on TCP only."""
    port = free_tcp_port()
    with tempfile.TemporaryDirectory(prefix="conformance-rover-") as workdir:
        command = [
            sys.executable,
            "-m",
            "rover",
            "sitl",
            "--no-default-links",
            "--no-web",
            "--scenario",
            SCENARIO,
            "--speedup",
            f"{speedup:g}",
            "--gcs",
            f"tcpin:127.0.0.1:{port}",
            "--state-dir",
            str(Path(workdir) / "state"),
        ]
        process = subprocess.Popen(
            command,
            cwd=REPO,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        lines: list[str] = []
        reader = _collect(process, lines)
        try:
            _wait_for_port(port, process, lines)
            yield Peer(
                name="rover",
                url=f"tcp:127.0.0.1:{port}",
                port=port,
                speedup=speedup,
                output=lines,
                pid=process.pid,
            )
        finally:
            _stop(process, signal.SIGINT)
            reader.join(timeout=STOP_TIMEOUT_S)
