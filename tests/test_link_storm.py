"""A real ``rover sitl`` under hostile load: a TCP connection storm, a speed-up it cannot
hold, a port in use; and SIGTERM ending it in every case.

These start the vehicle as a child process (``tests.sitl_process``) and talk to it from
this process with real sockets and pymavlink. Every wait is for an event (a line of its
output, a message, the process's exit) with a deadline; the deadlines are generous
because the machine is shared, while ``bench.storm`` measures the real figures (the
loop's rate, the heartbeat gaps, SIGTERM to exit in under a second).
"""

from __future__ import annotations

import errno
import json
import re
import select
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from sitl_process import connect, free_port, read_param, recv, running_sitl, sitl_command

pytestmark = pytest.mark.slow

#: The bound on SIGTERM to exit here (the bench's target is 1 s, on a quiet machine).
EXIT_BOUND_S = 5.0
CLOSE_WAIT = "08"  # the state's number in /proc/net/tcp


def terminate(process: subprocess.Popen[str]) -> tuple[float, int]:
    """SIGTERM; how long until it exited and its exit code (fails after EXIT_BOUND_S)."""
    started = time.monotonic()
    process.send_signal(signal.SIGTERM)
    try:
        code = process.wait(timeout=EXIT_BOUND_S)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()
        pytest.fail(f"rover sitl did not exit within {EXIT_BOUND_S} s of SIGTERM")
    return time.monotonic() - started, code


def close_waits(port: int) -> int:
    """Sockets of local port ``port`` in CLOSE-WAIT, from /proc/net/tcp (Linux)."""
    count = 0
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        fields = line.split()
        local_port = int(fields[1].rsplit(":", 1)[1], 16)
        if local_port == port and fields[3] == CLOSE_WAIT:
            count += 1
    return count


def closed_by_the_vehicle_after_ours(sock: socket.socket, timeout_s: float) -> bool:
    """Close our side and read until the vehicle closes its own (its end of file, or the
    reset of a refused connection): after that, its socket cannot be in CLOSE-WAIT."""
    sock.settimeout(timeout_s)
    try:
        sock.shutdown(socket.SHUT_WR)
        while sock.recv(65536):
            pass  # telemetry still on its way
    except (ConnectionResetError, BrokenPipeError):
        pass
    except TimeoutError:
        return False
    except OSError as exc:  # ENOTCONN: already reset before our shutdown
        if exc.errno != errno.ENOTCONN:
            raise
    finally:
        sock.close()
    return True


def open_storm(port: int, count: int, wave: int = 50) -> list[socket.socket]:
    """``count`` connections to ``port``, opened in waves the listen queue can take (a
    full queue drops handshakes, which the kernel retries only seconds later)."""
    storm: list[socket.socket] = []
    while len(storm) < count:
        batch = []
        for _ in range(min(wave, count - len(storm))):
            sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            sock.setblocking(False)
            sock.connect_ex(("127.0.0.1", port))
            batch.append(sock)
        storm += batch
        pending = set(batch)
        deadline = time.monotonic() + 10.0
        while pending and (remaining := deadline - time.monotonic()) > 0:
            _, writable, _ = select.select([], list(pending), [], remaining)
            pending -= set(writable)  # connected, or refused: either way it was handled
        assert not pending, f"{len(pending)} connections never completed"
    return storm


def verdicts(storm: list[socket.socket], timeout_s: float) -> tuple[int, int]:
    """(refused, served): wait until every connection was reset by the server or has
    received data from it (the vehicle's heartbeat), within ``timeout_s``."""
    refused = served = 0
    pending = set(storm)
    deadline = time.monotonic() + timeout_s
    while pending and (remaining := deadline - time.monotonic()) > 0:
        readable, _, _ = select.select(list(pending), [], [], remaining)
        for sock in readable:
            pending.discard(sock)
            try:
                data = sock.recv(1)
            except ConnectionResetError:
                data = b""
            if data:
                served += 1
            else:
                refused += 1
    assert not pending, f"{len(pending)} connections neither refused nor served"
    return refused, served


def test_sigterm_ends_the_vehicle_at_the_highest_speedup(tmp_path: Path) -> None:
    port = free_port()
    args = ["--scenario", "route_1km", "--speedup", "1000", "--gcs", f"udpout:127.0.0.1:{port}"]
    with running_sitl(tmp_path / "state", *args) as sitl:
        # No machine runs this vehicle at 1000x: the loop is catching up all the time,
        # and says once what it achieves instead.
        said = sitl.expect(r"cannot hold 1000x real time: running at (\d+)x", 60.0)
        assert 0 < int(said[1]) < 1000
        # The links still get their turn: the vehicle answers on UDP.
        conn = connect(f"udpin:127.0.0.1:{port}")
        try:
            assert read_param(conn, "WP_RADIUS", timeout_s=10.0).param_value > 0
        finally:
            conn.close()
        _, code = terminate(sitl.process)
        assert code == 0
        sitl.expect(r"^rover sitl: stopped after \d+ cycles", 10.0)
        assert sitl.output().count("cannot hold") == 1


@pytest.mark.slow
def test_a_connection_storm_is_refused_and_leaves_the_other_link_answering(
    tmp_path: Path,
) -> None:
    udp_port = free_port()
    tcp_port = free_port(socket.SOCK_STREAM)
    stats_path = tmp_path / "loop.json"
    args = [
        "--gcs", f"udpout:127.0.0.1:{udp_port}",
        "--gcs", f"tcpin:127.0.0.1:{tcp_port}",
        "--max-clients", "4",
        "--loop-stats", str(stats_path),
    ]  # fmt: skip
    storm: list[socket.socket] = []
    with running_sitl(tmp_path / "state", *args) as sitl:
        conn = connect(f"udpin:127.0.0.1:{udp_port}")
        try:
            storm = open_storm(tcp_port, 300)
            # Refused at once, every one past the bound: none waits in the listen queue.
            assert verdicts(storm, timeout_s=20.0) == (296, 4)
            # The UDP link answers during the storm, and keeps its heartbeat.
            for _ in range(5):
                assert read_param(conn, "WP_RADIUS", timeout_s=2.0).param_value > 0
            recv(conn, ["HEARTBEAT"], 3.0)
            # The held ones that were admitted are reaped once they close: none of the
            # vehicle's sockets is left in CLOSE-WAIT.
            for sock in storm[:150]:
                assert closed_by_the_vehicle_after_ours(sock, timeout_s=10.0)
            assert close_waits(tcp_port) == 0
            # SIGTERM with the rest of the storm still connected.
            _, code = terminate(sitl.process)
            assert code == 0
        finally:
            conn.close()
            for sock in storm:
                sock.close()
        sitl.expect(r"^rover sitl: stopped after", 10.0)
        output = sitl.output()
    assert output.count("refusing new connections") == 1, output  # once per burst
    stats = json.loads(stats_path.read_text())
    assert stats["connections_refused"] == 296
    # The loop kept its rate through the storm (50 Hz nominal; generous for a shared
    # machine, but a loop stalled by the storm, as it was, runs far below it).
    assert stats["min_rate_1s_hz"] is not None and stats["min_rate_1s_hz"] > 40.0, stats


def test_a_port_in_use_is_one_line(tmp_path: Path) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        command = sitl_command(tmp_path / "state", "--gcs", f"tcpin:127.0.0.1:{port}")
        done = subprocess.run(command, capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode != 0
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, done.stderr
    assert re.fullmatch(
        rf"rover sitl: error: cannot open tcpin:127\.0\.0\.1:{port}: Address already in use.*",
        lines[0],
    ), lines
    assert "Traceback" not in done.stdout + done.stderr


@pytest.mark.parametrize("value", ["0", "-3", "70000"])
def test_max_clients_out_of_range_is_a_usage_error(tmp_path: Path, value: str) -> None:
    command = [
        sys.executable, "-m", "rover", "sitl", "--state-dir", str(tmp_path / "state"),
        "--no-web", "--max-clients", value,
    ]  # fmt: skip
    done = subprocess.run(command, capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines()[-1] == (
        f"rover sitl: error: argument --max-clients: must be an integer in [1, 65535], "
        f"not '{value}'"
    )
