"""MAVProxy, headless, against a running ``rover sitl``.

MAVProxy is driven as a user drives it: commands typed on its stdin, its console read
back. Every step waits, up to a deadline, for the line MAVProxy prints when the vehicle
answered (``Got MISSION_ACK: TYPE_MISSION: ACCEPTED``, ``Received N parameters``,
``Got COMMAND_ACK: DO_SET_MODE: ACCEPTED`` …); nothing sleeps for a fixed time. A
pymavlink station on the SITL's second link (TCP) checks, independently of MAVProxy's
console, that the vehicle really holds what MAVProxy set.

One SITL and one MAVProxy session serve the module; each test starts from the console
cursor where the previous one left it and sets up what it needs itself.
"""

from __future__ import annotations

import re
import socket
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from conftest import HOME_DEG
from pymavlink import mavwp
from sitl_process import (
    MavproxyProcess,
    connect,
    download_by_hand,
    free_port,
    from_vehicle,
    read_param,
    recv,
    running_mavproxy,
    running_sitl,
    wait_until_armable,
)

pytestmark = pytest.mark.slow

MISSION_FILE = Path(__file__).parent / "data" / "sitl_short.waypoints"
SPEEDUP = "10"
WAIT_S = 20.0
# A "wp list" line: command frame x y z p1..p4 current autocontinue (no seq).
ITEM_LINE = (
    r"(?:^|> )(\d+) (\d+) (-?\d+\.\d+) (-?\d+\.\d+) (-?\d+\.\d+) "
    r"p1=(\S+) p2=(\S+) p3=(\S+) p4=(\S+) cur=(\d) auto=(\d)$"
)


@dataclass(frozen=True, slots=True, kw_only=True)
class Session:
    mavproxy: MavproxyProcess
    tcp_port: int


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Session]:
    udp_port = free_port()
    tcp_port = free_port(socket.SOCK_STREAM)
    work = tmp_path_factory.mktemp("mavproxy")
    args = ["--scenario", "square_ideal", "--speedup", SPEEDUP]
    args += ["--gcs", f"udpout:127.0.0.1:{udp_port}", "--gcs", f"tcpin:127.0.0.1:{tcp_port}"]
    with (
        running_sitl(work / "state", *args),
        running_mavproxy(f"udpin:127.0.0.1:{udp_port}", work, "set param_ftp 0") as mavproxy,
    ):
        mavproxy.expect(r"Detected vehicle 1:1 on link 0", WAIT_S)
        mavproxy.expect(r"\bMode MANUAL\b", WAIT_S)  # ArduPilot's boot mode (INITIAL_MODE 0)
        yield Session(mavproxy=mavproxy, tcp_port=tcp_port)


@pytest.fixture
def side(session: Session) -> Iterator[Any]:
    """pymavlink on the SITL's TCP link, fresh for each test (nothing stale buffered)."""
    conn = connect(f"tcp:127.0.0.1:{session.tcp_port}")
    yield conn
    conn.close()


def test_wp_load_is_accepted_and_wp_list_reads_the_items_back(session: Session, side: Any) -> None:
    mavproxy = session.mavproxy
    loader = mavwp.MAVWPLoader()
    count = loader.load(str(MISSION_FILE))
    mavproxy.send(f"wp load {MISSION_FILE}")
    mavproxy.expect(rf"Loaded {count} waypoints from {re.escape(str(MISSION_FILE))}", WAIT_S)
    mavproxy.expect(rf"Sent all {count} waypoints", WAIT_S)
    mavproxy.expect(r"Got MISSION_ACK: TYPE_MISSION: ACCEPTED", WAIT_S)

    mavproxy.send("wp list")
    mavproxy.expect(rf"Requesting {count} waypoints", WAIT_S)
    rows = [mavproxy.expect(ITEM_LINE, WAIT_S).groups() for _ in range(count)]
    # One final ACK, as ArduPilot sends it (MAVProxy prints each one it gets), and by now
    # a second would have come.
    assert mavproxy.output().count("Got MISSION_ACK: TYPE_MISSION: ACCEPTED") == 1
    home = rows[0]
    assert (int(home[0]), int(home[1])) == (16, 0)
    assert (float(home[2]), float(home[3])) == pytest.approx(HOME_DEG, abs=1e-7)
    for seq, row in enumerate(rows[1:], start=1):
        item = loader.wp(seq)
        # ArduPilot sends an item without a location (frame 2) back in frame 0.
        frame = 0 if item.frame == 2 and item.x == item.y == 0 else item.frame
        assert (int(row[0]), int(row[1]), int(row[10])) == (
            item.command,
            frame,
            item.autocontinue,
        )
        assert [float(v) for v in row[2:5]] == pytest.approx([item.x, item.y, item.z], abs=1e-7)
        assert [float(v) for v in row[5:9]] == pytest.approx(
            [item.param1, item.param2, item.param3, item.param4]
        )
    # The vehicle holds it, as another ground station sees.
    held = download_by_hand(side)
    assert [(m.seq, m.command) for m in held] == [(s, loader.wp(s).command) for s in range(count)]
    assert recv(side, ["MISSION_CURRENT"], WAIT_S).total == count - 1


def test_mavproxy_sees_a_healthy_geofence_and_no_fence_breach(session: Session, side: Any) -> None:
    mavproxy = session.mavproxy
    for _ in range(2):  # sent on every link at once: MAVProxy has had the first one too
        recv(side, ["SYS_STATUS"], WAIT_S)
    mavproxy.send("status SYS_STATUS")
    status = mavproxy.expect(r"SYS_STATUS \{.*onboard_control_sensors_health : (\d+)", WAIT_S)
    assert int(status.group(1)) & 1048576  # MAV_SYS_STATUS_GEOFENCE healthy, as ArduPilot
    assert "fence breach" not in mavproxy.output()


def test_param_fetch_then_param_set_is_read_back(session: Session, side: Any) -> None:
    mavproxy = session.mavproxy
    mavproxy.send("param fetch")
    mavproxy.expect(r"Requested parameter list$", WAIT_S)
    received = int(mavproxy.expect(r"Received (\d+) parameters", WAIT_S).group(1))
    before = read_param(side, "WP_RADIUS")
    assert received == before.param_count > 10
    assert before.param_value != 3.0

    mavproxy.send("param set WP_RADIUS 3")
    # Read back through MAVProxy (PARAM_REQUEST_READ) until the queued set has gone out.
    deadline = time.monotonic() + WAIT_S
    value = before.param_value
    while value != 3.0 and time.monotonic() < deadline:
        mavproxy.send("param fetch WP_RADIUS")
        value = float(mavproxy.expect(r"WP_RADIUS = (-?\d+\.\d+)", WAIT_S).group(1))
    assert value == 3.0
    assert read_param(side, "WP_RADIUS").param_value == 3.0
    assert "Failed to set WP_RADIUS" not in mavproxy.output()


def test_mode_guided_arm_throttle_then_mode_auto_flies_the_mission(
    session: Session, side: Any
) -> None:
    mavproxy = session.mavproxy
    wait_until_armable(side)
    # MAVProxy announces "Mode X" at most every 2 s, so the vehicle's heartbeat (seen on
    # the side link) is what shows the mode; the ACK lines are MAVProxy's own.
    mavproxy.send("mode GUIDED")
    mavproxy.expect(r"Got COMMAND_ACK: DO_SET_MODE: ACCEPTED", WAIT_S)
    recv(side, ["HEARTBEAT"], WAIT_S, lambda m: from_vehicle(m) and m.custom_mode == 15)

    mavproxy.send("arm throttle")
    mavproxy.expect(r"Got COMMAND_ACK: COMPONENT_ARM_DISARM: ACCEPTED", WAIT_S)
    mavproxy.expect(r"\bARMED\b", WAIT_S)

    mavproxy.send("mode AUTO")
    mavproxy.expect(r"Got COMMAND_ACK: DO_SET_MODE: ACCEPTED", WAIT_S)
    beat = recv(side, ["HEARTBEAT"], WAIT_S, lambda m: from_vehicle(m) and m.custom_mode == 10)
    assert beat.base_mode & 128  # armed
    # The rover drives the mission (item 2 is DO_CHANGE_SPEED), as MAVProxy shows it.
    for text in ("Reached waypoint #1", "Reached waypoint #3", "Reached waypoint #4"):
        mavproxy.expect(rf"AP: {text}\b", 60.0)
    mavproxy.expect(r"AP: Mission Complete", WAIT_S)
    # MIS_DONE_BEHAVE 0, as ArduPilot Rover: stopped, still in AUTO.
    recv(side, ["HEARTBEAT"], WAIT_S, lambda m: from_vehicle(m) and m.custom_mode == 10)

    mavproxy.send("disarm")
    mavproxy.expect(r"Got COMMAND_ACK: COMPONENT_ARM_DISARM: ACCEPTED", WAIT_S)
    mavproxy.expect(r"\bDISARMED\b", WAIT_S)
    recv(side, ["HEARTBEAT"], WAIT_S, lambda m: from_vehicle(m) and not m.base_mode & 128)
