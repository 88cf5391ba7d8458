"""pymavlink, the ``rover`` CLI and mavlogdump against a running ``rover sitl``.

Real sockets, a real child process, pymavlink's own ``mavutil`` and ``mavwp`` doing
what scripts do: the mission protocol by hand, ``set_mode``, ``arducopter_arm`` and
``motors_armed_wait``, ``recv_match`` on telemetry, a mission flown to its end, two
ground stations on two links at once, the ``.tlog`` read back with ``mavlogdump.py``,
and the state directory surviving a restart. The SITL runs sped up; every wait is
bounded by a wall-clock deadline and fails with what was seen.
"""

from __future__ import annotations

import math
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from conftest import HOME_DEG
from pymavlink import mavutil, mavwp
from sitl_process import (
    SitlProcess,
    client_executable,
    connect,
    download_by_hand,
    free_port,
    from_vehicle,
    read_param,
    recv,
    running_sitl,
    wait_until_armable,
)

from autopilot.modes import ModeNumber

pytestmark = pytest.mark.slow

MISSION_FILE = Path(__file__).parent / "data" / "sitl_short.waypoints"
SPEEDUP = "10"
MODE_HOLD, MODE_AUTO, MODE_GUIDED = 4, 10, 15
MISSION_STATE_COMPLETE = 5
GLOBAL_FRAMES = {0, 3, 10, 5, 6, 11}


@dataclass(frozen=True, slots=True, kw_only=True)
class Vehicle:
    sitl: SitlProcess
    udp_port: int
    tcp_port: int


@pytest.fixture(scope="module")
def vehicle(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Vehicle]:
    """One ``rover sitl`` for the module: udpout to a pymavlink port, and a TCP server."""
    udp_port = free_port()
    tcp_port = free_port(socket.SOCK_STREAM)
    state = tmp_path_factory.mktemp("pymavlink") / "state"
    args = ["--scenario", "square_ideal", "--speedup", SPEEDUP]
    args += ["--gcs", f"udpout:127.0.0.1:{udp_port}", "--gcs", f"tcpin:127.0.0.1:{tcp_port}"]
    with running_sitl(state, *args) as sitl:
        yield Vehicle(sitl=sitl, udp_port=udp_port, tcp_port=tcp_port)


@pytest.fixture
def gcs(vehicle: Vehicle) -> Iterator[Any]:
    """A fresh ground station on the SITL's TCP server (nothing stale in its buffer)."""
    conn = connect(f"tcp:127.0.0.1:{vehicle.tcp_port}")
    yield conn
    conn.close()


def upload_by_hand(conn: Any, path: Path) -> list[Any]:
    """Upload a WPL file read by ``mavwp`` with the mission protocol written out here.

    Asserts what a careful script checks: only MISSION_REQUEST (ArduPilot asks with it),
    addressed to us, for items of the upload, every item asked for before a final
    MISSION_ACK ACCEPTED. Requests are answered in the order they come: a vehicle asks
    again for an item whose answer is late (sooner in wall time when it runs sped up), so
    a repeat, or a request behind one already answered, is legitimate. Returns the items
    sent.
    """
    loader = mavwp.MAVWPLoader(target_system=1, target_component=1)
    count = loader.load(str(path))
    assert count == loader.count() > 1
    conn.mav.mission_count_send(1, 1, count, 0)
    requested: list[int] = []
    while True:
        request = recv(conn, ["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], 5.0)
        if request.get_type() == "MISSION_ACK":
            break
        assert request.get_type() == "MISSION_REQUEST", request
        assert (request.target_system, request.target_component) == (255, 190)
        assert request.mission_type == 0
        assert 0 <= request.seq < count, f"requested {request.seq} of {count} items"
        item = loader.wp(request.seq)
        scale = 1e7 if item.frame in GLOBAL_FRAMES else 1.0
        conn.mav.mission_item_int_send(
            1,
            1,
            request.seq,
            item.frame,
            item.command,
            item.current,
            item.autocontinue,
            item.param1,
            item.param2,
            item.param3,
            item.param4,
            round(item.x * scale),
            round(item.y * scale),
            item.z,
            0,
        )
        requested.append(request.seq)
    ack = request
    assert (ack.type, ack.mission_type, ack.target_system) == (0, 0, 255), ack
    assert set(requested) == set(range(count)), f"acknowledged after requests {requested}"
    return [loader.wp(seq) for seq in range(count)]


def ardupilot_frame(item: Any) -> int:
    """The frame ArduPilot sends ``item`` back in: _INT frames as their float twins, an
    item without a location (frame 2, x = y = 0) in frame 0."""
    if item.frame == 2 and item.x == 0 and item.y == 0:
        return 0
    return {5: 0, 6: 3, 11: 10}.get(item.frame, item.frame)


def assert_same_items(uploaded: list[Any], downloaded: list[Any]) -> None:
    """Items 1… equal what was sent; item 0 is the vehicle's home, as in ArduPilot."""
    assert len(downloaded) == len(uploaded)
    home = downloaded[0]
    assert (home.seq, home.command, home.frame) == (0, 16, 0)
    assert (home.x, home.y) == (round(HOME_DEG[0] * 1e7), round(HOME_DEG[1] * 1e7))
    for sent, got in zip(uploaded[1:], downloaded[1:], strict=True):
        scale = 1e7 if sent.frame in GLOBAL_FRAMES else 1.0
        assert (got.seq, got.command, got.frame, got.autocontinue) == (
            sent.seq,
            sent.command,
            ardupilot_frame(sent),
            sent.autocontinue,
        )
        assert [got.param1, got.param2, got.param3, got.param4] == pytest.approx(
            [sent.param1, sent.param2, sent.param3, sent.param4]
        )
        assert (got.x, got.y) == (round(sent.x * scale), round(sent.y * scale))
        assert got.z == pytest.approx(sent.z)


def bounded(call: Callable[[], object], timeout_s: float, what: str) -> None:
    """Run a pymavlink wait that has no timeout of its own, on a thread, with a deadline."""
    finished = threading.Event()

    def run() -> None:
        call()
        finished.set()

    threading.Thread(target=run, name=what, daemon=True).start()
    assert finished.wait(timeout_s), f"{what} did not return within {timeout_s} s"


def command_ack(conn: Any, command: int, timeout_s: float = 5.0) -> Any:
    return recv(
        conn, ["COMMAND_ACK"], timeout_s, lambda m: from_vehicle(m) and m.command == command
    )


def distance_m(lat_deg: float, lon_deg: float, to: tuple[float, float]) -> float:
    north = (lat_deg - to[0]) * 111_320.0
    east = (lon_deg - to[1]) * 111_320.0 * math.cos(math.radians(to[0]))
    return math.hypot(north, east)


def test_a_mavwp_file_uploaded_by_hand_is_accepted_and_reads_back(gcs: Any) -> None:
    uploaded = upload_by_hand(gcs, MISSION_FILE)
    downloaded = download_by_hand(gcs)
    assert_same_items(uploaded, downloaded)
    # MISSION_CURRENT counts the items after home, as ArduPilot does.
    current = recv(gcs, ["MISSION_CURRENT"], 5.0)
    assert current.total == len(uploaded) - 1


def test_guided_arm_then_auto_flies_the_mission_to_its_end_in_auto(gcs: Any) -> None:
    uploaded = upload_by_hand(gcs, MISSION_FILE)
    wait_until_armable(gcs)

    gcs.set_mode("GUIDED")  # pymavlink picks ArduPilot's DO_SET_MODE from the heartbeat
    assert command_ack(gcs, 176).result == 0
    recv(gcs, ["HEARTBEAT"], 5.0, lambda m: from_vehicle(m) and m.custom_mode == MODE_GUIDED)
    assert gcs.flightmode == "GUIDED"

    gcs.arducopter_arm()
    assert command_ack(gcs, 400).result == 0
    bounded(gcs.motors_armed_wait, 10.0, "motors_armed_wait")
    assert gcs.motors_armed()

    gcs.set_mode_apm("AUTO")
    assert command_ack(gcs, 176).result == 0

    nav_seqs = [item.seq for item in uploaded[1:] if item.command == 16]
    last_lat, last_lon = uploaded[-1].x, uploaded[-1].y
    reached: list[int] = []
    current_seqs: list[int] = []
    farthest_m = 0.0
    position = None
    completed = False
    deadline = time.monotonic() + 60.0
    while time.monotonic() < deadline and not (completed and gcs.flightmode == "AUTO"):
        message = recv(
            gcs,
            ["MISSION_ITEM_REACHED", "MISSION_CURRENT", "GLOBAL_POSITION_INT", "HEARTBEAT"],
            deadline - time.monotonic(),
        )
        kind = message.get_type()
        if kind == "MISSION_ITEM_REACHED":
            reached.append(message.seq)
        elif kind == "MISSION_CURRENT":
            if not current_seqs or current_seqs[-1] != message.seq:
                current_seqs.append(message.seq)
            assert message.total == len(uploaded) - 1
            completed = completed or message.mission_state == MISSION_STATE_COMPLETE
        elif kind == "GLOBAL_POSITION_INT":
            position = message
            farthest_m = max(
                farthest_m, distance_m(message.lat * 1e-7, message.lon * 1e-7, HOME_DEG)
            )
    assert completed, f"mission not complete; reached {reached}, current {current_seqs}"
    # Stopped in AUTO: where it came to rest.
    recv(gcs, ["VFR_HUD"], 10.0, lambda m: from_vehicle(m) and m.groundspeed < 0.05)
    position = recv(gcs, ["GLOBAL_POSITION_INT"], 5.0)
    assert reached == nav_seqs
    assert current_seqs[0] == 1 and current_seqs[-1] == uploaded[-1].seq
    assert gcs.flightmode == "AUTO"  # ArduPilot Rover's end of mission (MIS_DONE_BEHAVE 0)
    assert farthest_m > 20.0
    assert position is not None
    assert distance_m(position.lat * 1e-7, position.lon * 1e-7, (last_lat, last_lon)) < 4.0

    gcs.arducopter_disarm()
    assert command_ack(gcs, 400).result == 0
    bounded(gcs.motors_disarmed_wait, 10.0, "motors_disarmed_wait")


def gather(conn: Any, done: Callable[[list[Any]], bool], timeout_s: float = 10.0) -> list[Any]:
    """Every message ``conn`` receives, in order, until ``done`` says so (or fail)."""
    got: list[Any] = []
    deadline = time.monotonic() + timeout_s
    while not done(got):
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            raise AssertionError(f"gave up after {len(got)} messages: {got[-5:]}")
        message = conn.recv_match(blocking=True, timeout=remaining)
        if message is not None:
            got.append(message)
    return got


def acks_for(got: list[Any], command: int) -> list[Any]:
    return [m for m in got if m.get_type() == "COMMAND_ACK" and m.command == command]


def beats_after_ack(got: list[Any], command: int) -> int:
    """Vehicle heartbeats received after the first ACK of ``command`` (0 if none yet)."""
    acks = acks_for(got, command)
    if not acks:
        return 0
    later = got[got.index(acks[0]) :]
    return sum(1 for m in later if m.get_type() == "HEARTBEAT" and from_vehicle(m))


def test_two_ground_stations_on_two_links_are_each_answered_on_their_own(
    vehicle: Vehicle,
) -> None:
    udp = connect(f"udpin:127.0.0.1:{vehicle.udp_port}", source_component=190)
    tcp = connect(f"tcp:127.0.0.1:{vehicle.tcp_port}", source_component=230)
    try:
        tcp.mav.heartbeat_send(6, 8, 0, 0, 4)  # the router forwards to links it heard from
        udp.mav.heartbeat_send(6, 8, 0, 0, 4)
        udp.mav.command_long_send(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0)  # AUTOPILOT_VERSION
        tcp.mav.command_long_send(1, 1, 241, 0, 0, 0, 0, 0, 0, 0, 0)  # calibration
        # Each reads on until two vehicle heartbeats after its own ACK: time enough for
        # the other's ACK to have arrived too, had it been sent there.
        on_udp = gather(udp, lambda got: beats_after_ack(got, 512) >= 2)
        on_tcp = gather(
            tcp,
            lambda got: (
                beats_after_ack(got, 241) >= 2
                and any(
                    (m.get_srcSystem(), m.get_srcComponent(), m.get_type())
                    == (255, 190, "HEARTBEAT")
                    for m in got
                )
            ),
        )
    finally:
        udp.close()
        tcp.close()
    (ack,) = acks_for(on_udp, 512)
    assert (ack.result, ack.target_system, ack.target_component) == (0, 255, 190)
    versions = [m for m in on_udp if m.get_type() == "AUTOPILOT_VERSION"]
    assert versions and on_udp.index(versions[0]) > on_udp.index(ack)
    assert versions[0].flight_sw_version >> 24 == 4
    (ack,) = acks_for(on_tcp, 241)
    assert (ack.result, ack.target_system, ack.target_component) == (3, 255, 230)
    # Neither sees the other's ACK (nor the AUTOPILOT_VERSION asked on UDP).
    assert not acks_for(on_udp, 241)
    assert not acks_for(on_tcp, 512)
    assert not [m for m in on_tcp if m.get_type() == "AUTOPILOT_VERSION"]
    # The UDP station's heartbeat was forwarded to the TCP one (routing, as ArduPilot),
    # but not its command, which was addressed to the vehicle.
    forwarded = [m for m in on_tcp if (m.get_srcSystem(), m.get_srcComponent()) == (255, 190)]
    assert {m.get_type() for m in forwarded} == {"HEARTBEAT"}


def run_rover(*args: str, timeout_s: float = 60.0) -> str:
    done = subprocess.run(
        [sys.executable, "-m", "rover", *args],
        capture_output=True,
        text=True,
        timeout=timeout_s,
        check=False,
    )
    assert done.returncode == 0, f"rover {args}: {done.returncode}\n{done.stdout}{done.stderr}"
    return done.stdout


def test_rover_mission_upload_download_and_monitor_talk_to_the_sitl(
    vehicle: Vehicle, gcs: Any, tmp_path: Path
) -> None:
    url = f"tcp:127.0.0.1:{vehicle.tcp_port}"
    out = run_rover("mission", "upload", str(MISSION_FILE), "--to", url)
    assert out.strip() == "Uploaded 5 items to system 1 (mission)"
    loader = mavwp.MAVWPLoader()
    loader.load(str(MISSION_FILE))
    sent = [loader.wp(seq) for seq in range(loader.count())]
    assert_same_items(sent, download_by_hand(gcs))  # what the vehicle holds, seen by another

    downloaded = tmp_path / "downloaded.waypoints"
    out = run_rover("mission", "download", "--from", url, "--out", str(downloaded))
    assert out.startswith("Downloaded 5 items from system 1 (mission)")
    back = mavwp.MAVWPLoader()
    assert back.load(str(downloaded)) == 5
    for seq in range(1, 5):
        a, b = back.wp(seq), sent[seq]
        assert (a.command, a.frame) == (b.command, ardupilot_frame(b))
        assert (a.x, a.y, a.param2) == pytest.approx((b.x, b.y, b.param2), abs=1e-7)

    started = time.monotonic()
    out = run_rover("monitor", url, "--duration", "2")
    assert time.monotonic() - started < 30.0
    blocks = [block for block in out.split("\n\n") if block.strip()]
    assert len(blocks) >= 2, out
    last = blocks[-1]
    assert "system 1 (ground rover, ArduPilot)" in last
    assert "Link       OK" in last
    # The mode the vehicle is in (MANUAL from boot, or AUTO where an earlier test's
    # mission ended), as its heartbeat says.
    mode = ModeNumber(recv(gcs, ["HEARTBEAT"], 5.0).custom_mode).name
    assert f"Mode       {mode}" in last
    assert "Position   40.95" in last and "-76.88" in last
    current = recv(gcs, ["MISSION_CURRENT"], 5.0)  # 1 from boot; after a mission's end, its
    assert f"Waypoint   {current.seq} / {current.total}" in last  # last item's (AUTO held)
    assert current.total == 4


def test_the_tlog_read_back_with_mavlogdump_lists_frames_in_and_out(tmp_path: Path) -> None:
    port = free_port(socket.SOCK_STREAM)
    state = tmp_path / "state"
    args = ("--scenario", "square_ideal", "--speedup", SPEEDUP, "--gcs", f"tcpin:127.0.0.1:{port}")
    with running_sitl(state, *args) as sitl:
        conn = connect(f"tcp:127.0.0.1:{port}")
        try:
            conn.mav.heartbeat_send(6, 8, 0, 0, 4)
            echo = read_param(conn, "WP_RADIUS")
        finally:
            conn.close()
        tlog = sitl.tlog
        assert sitl.stop() == 0  # SIGINT, as Ctrl-C: a clean stop that closes the tlog
        assert any(line.startswith("rover sitl: stopped after") for line in sitl.lines)
    assert tlog.parent == state / "logs"
    dump = subprocess.run(
        [client_executable("mavlogdump.py"), "--show-source", str(tlog)],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    ).stdout.splitlines()

    def lines(kind: str, source: str) -> list[str]:
        return [line for line in dump if f" {kind} {{" in line and source in line]

    # In: what the ground station sent, from 255/190.
    assert lines("HEARTBEAT", "srcSystem=255 srcComponent=190")
    request = lines("PARAM_REQUEST_READ", "srcSystem=255 srcComponent=190")
    assert len(request) == 1 and "WP_RADIUS" in request[0]
    # Out: what the vehicle sent, from 1/1, the reply after the request.
    beats = lines("HEARTBEAT", "srcSystem=1 srcComponent=1")
    assert beats and "type : 10, autopilot : 3" in beats[0]
    replies = [line for line in lines("PARAM_VALUE", "srcSystem=1 ") if "WP_RADIUS" in line]
    assert replies and f"param_value : {echo.param_value}" in replies[0]
    assert dump.index(request[0]) < dump.index(replies[0])


def test_a_param_set_and_an_uploaded_mission_survive_a_restart(tmp_path: Path) -> None:
    port = free_port(socket.SOCK_STREAM)
    state = tmp_path / "state"
    args = ("--scenario", "square_ideal", "--speedup", SPEEDUP, "--gcs", f"tcpin:127.0.0.1:{port}")
    with running_sitl(state, *args):
        conn = connect(f"tcp:127.0.0.1:{port}")
        try:
            conn.param_set_send("WP_RADIUS", 3.5, mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
            echo = recv(conn, ["PARAM_VALUE"], 5.0, lambda m: m.param_id == "WP_RADIUS")
            assert echo.param_value == 3.5
            uploaded = upload_by_hand(conn, MISSION_FILE)
        finally:
            conn.close()

    with running_sitl(state, *args) as again:
        assert not any("no stored mission" in line for line in again.banner), again.banner
        conn = connect(f"tcp:127.0.0.1:{port}")
        try:
            assert read_param(conn, "WP_RADIUS").param_value == 3.5
            assert_same_items(uploaded, download_by_hand(conn))
        finally:
            conn.close()


def test_a_param_file_is_loaded_over_the_stored_values_and_stored(tmp_path: Path) -> None:
    """``--param-file FILE.parm`` (what ``rover tune`` writes) is a ``param load`` at
    start: its values are served over the stored ones and stored, so they last."""
    parm = tmp_path / "tuned.parm"
    parm.write_text("# tuned\nWP_RADIUS 2.75\nCRUISE_SPEED,1.25\nARDUPILOT_ONLY 1\n", "utf-8")
    port = free_port(socket.SOCK_STREAM)
    state = tmp_path / "state"
    args = ("--scenario", "square_ideal", "--speedup", SPEEDUP, "--gcs", f"tcpin:127.0.0.1:{port}")
    with running_sitl(state, *args):
        conn = connect(f"tcp:127.0.0.1:{port}")
        try:
            conn.param_set_send("WP_RADIUS", 3.5, mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
            recv(conn, ["PARAM_VALUE"], 5.0, lambda m: m.param_id == "WP_RADIUS")
        finally:
            conn.close()
    with running_sitl(state, *args, "--param-file", str(parm)) as sitl:
        assert any("unknown parameter ARDUPILOT_ONLY ignored" in s for s in sitl.banner)
        conn = connect(f"tcp:127.0.0.1:{port}")
        try:
            assert read_param(conn, "WP_RADIUS").param_value == 2.75  # over the stored 3.5
            assert read_param(conn, "CRUISE_SPEED").param_value == 1.25
        finally:
            conn.close()
    with running_sitl(state, *args):
        conn = connect(f"tcp:127.0.0.1:{port}")
        try:
            assert read_param(conn, "WP_RADIUS").param_value == 2.75  # stored
        finally:
            conn.close()
