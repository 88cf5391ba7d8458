"""The board in its own process, over the board protocol, behind a real ground station.

``rover sitl --board-link pty|pipe|udp`` runs the simulated board as a ``rover board``
child on a pty (opened by the vehicle as a serial port, as the real board's), on the
child's stdin/stdout, or over UDP; ``rover run --io URL`` is the autopilot for a real
board, here a ``rover board`` started by hand. A pymavlink ground station drives each
as it would ArduPilot Rover.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from conftest import HOME_DEG
from sitl_process import (
    READY_TIMEOUT_S,
    Child,
    connect,
    free_port,
    recv,
    running_sitl,
    wait_until_armable,
)
from test_integration_pymavlink import (
    MISSION_FILE,
    MISSION_STATE_COMPLETE,
    command_ack,
    upload_by_hand,
)

pytestmark = pytest.mark.slow

SPEEDUP = "10"


def rover_child(*args: str) -> Child:
    """``rover ARGS`` as a child process, its output collected."""
    process = subprocess.Popen(
        [sys.executable, "-m", "rover", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    return Child(process, f"rover {args[0]}")


def arm_in_auto(conn: Any) -> None:
    wait_until_armable(conn, 30.0)
    conn.arducopter_arm()
    assert command_ack(conn, 400).result == 0
    conn.set_mode_apm("AUTO")
    assert command_ack(conn, 176).result == 0


def test_over_a_pty_the_mission_flies_to_its_end(tmp_path: Path) -> None:
    tcp_port = free_port(socket.SOCK_STREAM)
    args = ["--scenario", "square_ideal", "--speedup", SPEEDUP, "--board-link", "pty"]
    with running_sitl(tmp_path / "state", *args, "--gcs", f"tcpin:127.0.0.1:{tcp_port}") as sitl:
        assert any("board: `rover board` on pty (serial:/dev/" in line for line in sitl.lines)
        conn = connect(f"tcp:127.0.0.1:{tcp_port}")
        try:
            uploaded = upload_by_hand(conn, MISSION_FILE)
            arm_in_auto(conn)
            nav_seqs = [item.seq for item in uploaded[1:] if item.command == 16]
            reached: list[int] = []
            deadline = time.monotonic() + 90.0
            while time.monotonic() < deadline:
                message = recv(
                    conn, ["MISSION_ITEM_REACHED", "MISSION_CURRENT"], deadline - time.monotonic()
                )
                if message.get_type() == "MISSION_ITEM_REACHED":
                    reached.append(message.seq)
                elif message.mission_state == MISSION_STATE_COMPLETE:
                    break
            else:
                raise AssertionError(f"mission not complete; reached {reached}")
            assert reached == nav_seqs
        finally:
            conn.close()


@pytest.mark.parametrize("kind", ["pipe", "udp"])
def test_on_a_pipe_or_udp_the_vehicle_arms_and_drives(tmp_path: Path, kind: str) -> None:
    tcp_port = free_port(socket.SOCK_STREAM)
    args = ["--scenario", "square_ideal", "--speedup", SPEEDUP, "--board-link", kind]
    with running_sitl(tmp_path / "state", *args, "--gcs", f"tcpin:127.0.0.1:{tcp_port}"):
        conn = connect(f"tcp:127.0.0.1:{tcp_port}")
        try:
            upload_by_hand(conn, MISSION_FILE)
            arm_in_auto(conn)
            moving = recv(conn, ["VFR_HUD"], 30.0, lambda m: m.groundspeed > 0.5)
            assert moving.groundspeed > 0.5
        finally:
            conn.close()


def test_rover_run_takes_home_from_the_boards_first_fix_and_serves_ground_stations(
    tmp_path: Path,
) -> None:
    board_port = free_port()
    tcp_port = free_port(socket.SOCK_STREAM)
    board = rover_child("board", "square_ideal", "--link", f"udpout:127.0.0.1:{board_port}")
    run = rover_child(
        "run", "--io", f"udpin:127.0.0.1:{board_port}", "--vehicle", "square_ideal",
        "--no-default-links", "--no-web", "--no-tlog", "--state-dir", str(tmp_path / "state"),
        "--gcs", f"tcpin:127.0.0.1:{tcp_port}",
    )  # fmt: skip
    try:
        run.expect(r"board: differential frame, GPS fix 40\.95585", READY_TIMEOUT_S)
        run.expect(r"^ready$", READY_TIMEOUT_S)
        conn = connect(f"tcp:127.0.0.1:{tcp_port}")
        try:
            home = recv(conn, ["HOME_POSITION"], 20.0)
            # square_ideal's home, as the board's GPS reports it (ideal sensors).
            assert abs(home.latitude * 1e-7 - HOME_DEG[0]) < 1e-5
            assert abs(home.longitude * 1e-7 - -76.8845) < 1e-5
            arm_in_auto(conn)
            recv(conn, ["VFR_HUD"], 30.0, lambda m: m.groundspeed > 0.5)
        finally:
            conn.close()
    finally:
        assert run.stop() == 0, run.output()
        assert board.stop() == 0, board.output()


def test_with_the_firmware_under_the_emulator_a_ground_station_sees_no_difference(
    tmp_path: Path,
) -> None:
    """``rover sitl --firmware``: the compiled board firmware in the loop in real time."""
    repo = Path(__file__).resolve().parents[1]
    built = subprocess.run(
        ["make", "--no-print-directory", "-C", str(repo / "firmware"), "mega"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert built.returncode == 0, built.stdout + built.stderr
    elf = repo / "firmware" / "build" / "mega" / "rover.elf"
    tcp_port = free_port(socket.SOCK_STREAM)
    args = ["--scenario", "square_ideal", "--firmware", str(elf)]
    with running_sitl(tmp_path / "state", *args, "--gcs", f"tcpin:127.0.0.1:{tcp_port}") as sitl:
        assert any("under the AVR emulator" in line for line in sitl.lines)
        conn = connect(f"tcp:127.0.0.1:{tcp_port}")
        try:
            upload_by_hand(conn, MISSION_FILE)
            arm_in_auto(conn)
            moving = recv(conn, ["VFR_HUD"], 30.0, lambda m: m.groundspeed > 0.5)
            assert moving.groundspeed > 0.5
        finally:
            conn.close()
