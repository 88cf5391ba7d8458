"""The mission protocol as scripts drive it, against ``rover sitl`` and ArduPilot's SITL.

Every test runs the same pymavlink idiom against both vehicles: a real ``rover sitl``
process and, when its binary is there (``bench.conformance.peers.ardupilot_path``),
ArduPilot Rover's own SITL (the reference: what it does is what the vehicle must do).
The idioms are the ones users copy from ArduPilot's documentation and pymavlink itself:
an upload that waits for MISSION_REQUEST and answers each with ``mission_item_int_send``
or ``mission_item_send``, and pymavlink's ``waypoint_request_send`` download, which
reads MISSION_ITEM. Fence (mission_type 1) and rally (2) plans go both ways in both
forms, and the refusals are compared code for code.
"""

from __future__ import annotations

import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from conftest import HOME_DEG
from sitl_process import (
    PEERS,
    Target,
    collect,
    connect,
    running_mavproxy,
    running_peer,
)

pytestmark = pytest.mark.slow

ARDUPILOT_INSTANCE = 11  # its TCP port is 5760 + 10 x instance
WAIT_S = 10.0
NO_SPACE = 4


def takes_uploads(target: Target) -> None:
    """Wait until ArduPilot's SITL takes an upload (it refuses with NO_SPACE while its
    storage starts); ``rover sitl`` takes one at once."""
    if target.name != "ardupilot":
        return
    deadline = time.monotonic() + 30.0
    conn = connect(target.url)
    try:
        while True:  # a one-item list: an empty one is taken even before
            conn.mav.mission_count_send(1, 1, 1, 0)
            reply = recv(conn, ["MISSION_ACK", "MISSION_REQUEST"])
            if reply.get_type() == "MISSION_REQUEST":
                conn.mav.mission_count_send(1, 1, 0, 0)  # ends that upload, empty
                assert recv(conn, ["MISSION_ACK"]).type == 0
                return
            assert time.monotonic() < deadline, "ArduPilot takes no upload"
            time.sleep(0.5)
    finally:
        conn.close()


@pytest.fixture(scope="module", params=PEERS)
def target(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[Target]:
    workdir = tmp_path_factory.mktemp(request.param.replace(" ", "_"))
    with running_peer(request.param, workdir, ARDUPILOT_INSTANCE, takes_uploads) as found:
        yield found


@pytest.fixture
def gcs(target: Target) -> Iterator[Any]:
    conn = connect(target.url)
    yield conn
    conn.close()


def recv(conn: Any, types: list[str], timeout_s: float = WAIT_S) -> Any:
    """The next message of ``types`` from the vehicle (1/1) to us, or fail."""
    deadline = time.monotonic() + timeout_s
    while (remaining := deadline - time.monotonic()) > 0:
        message = conn.recv_match(type=types, blocking=True, timeout=remaining)
        if message is None:
            continue
        if (message.get_srcSystem(), message.get_srcComponent()) == (1, 1):
            return message
    raise AssertionError(f"no {types} within {timeout_s} s")


@dataclass(frozen=True)
class Item:
    frame: int
    command: int
    lat: float
    lon: float
    alt: float = 0.0
    param1: float = 0.0
    param2: float = 0.0


def mission() -> list[Item]:
    """Home, two waypoints (frames 3 and 6), a speed change in frame 2, a terrain one."""
    lat, lon = HOME_DEG
    return [
        Item(0, 16, lat, lon),
        Item(3, 16, lat + 0.0001, lon + 0.0001, 5.0),
        Item(6, 16, lat + 0.0002, lon + 0.0002, 5.0),
        Item(2, 178, 0.0, 0.0, param1=1.0, param2=1.5),
        Item(10, 16, lat + 0.0003, lon + 0.0001, 5.0),
    ]


def fence() -> list[Item]:
    """An inclusion polygon (4 vertices, frame 5 and 0) and an exclusion circle (frame 3)."""
    lat, lon = HOME_DEG
    d = 0.001
    return [
        Item(5, 5001, lat - d, lon - d, param1=4.0),
        Item(0, 5001, lat - d, lon + d, param1=4.0),
        Item(5, 5001, lat + d, lon + d, param1=4.0),
        Item(0, 5001, lat + d, lon - d, param1=4.0),
        Item(3, 5004, lat + 0.0003, lon + 0.0003, param1=10.0),
    ]


def rally() -> list[Item]:
    lat, lon = HOME_DEG
    return [Item(3, 5100, lat + 0.0002, lon, 10.0), Item(6, 5100, lat, lon + 0.0002, 15.0)]


def send_item(conn: Any, seq: int, item: Item, mission_type: int, *, legacy: bool) -> None:
    if legacy:
        conn.mav.mission_item_send(
            1, 1, seq, item.frame, item.command, 0, 1, item.param1, item.param2, 0, 0,
            item.lat, item.lon, item.alt, mission_type,
        )  # fmt: skip
    else:
        x, y = round(item.lat * 1e7), round(item.lon * 1e7)
        conn.mav.mission_item_int_send(
            1, 1, seq, item.frame, item.command, 0, 1, item.param1, item.param2, 0, 0,
            x, y, item.alt, mission_type,
        )  # fmt: skip


def upload_as_the_docs_do(
    conn: Any, items: list[Item], mission_type: int = 0, *, legacy: bool = False
) -> list[Any]:
    """ArduPilot's documented pymavlink upload: MISSION_COUNT, then one MISSION_REQUEST
    per item, each answered; the MISSION_ACKs of the next second returned."""
    conn.mav.mission_count_send(1, 1, len(items), mission_type)
    for _ in items:
        request = recv(conn, ["MISSION_REQUEST"])
        assert request.mission_type == mission_type
        send_item(conn, request.seq, items[request.seq], mission_type, legacy=legacy)
    return collect(conn, ["MISSION_ACK"], 1.0)


def download_as_pymavlink_does(conn: Any, mission_type: int = 0) -> list[Any]:
    """pymavlink's own download: ``waypoint_request_list_send`` and
    ``waypoint_request_send`` (MISSION_REQUEST), each answered with MISSION_ITEM."""
    if mission_type == 0:
        conn.waypoint_request_list_send()
    else:
        conn.mav.mission_request_list_send(1, 1, mission_type)
    count = recv(conn, ["MISSION_COUNT"]).count
    items = []
    for seq in range(count):
        if mission_type == 0:
            conn.waypoint_request_send(seq)
        else:
            conn.mav.mission_request_send(1, 1, seq, mission_type)
        items.append(recv(conn, ["MISSION_ITEM"]))
    conn.mav.mission_ack_send(1, 1, 0, mission_type)
    return items


def download_int(conn: Any, mission_type: int = 0) -> list[Any]:
    conn.mav.mission_request_list_send(1, 1, mission_type)
    count = recv(conn, ["MISSION_COUNT"]).count
    items = []
    for seq in range(count):
        conn.mav.mission_request_int_send(1, 1, seq, mission_type)
        items.append(recv(conn, ["MISSION_ITEM_INT"]))
    conn.mav.mission_ack_send(1, 1, 0, mission_type)
    return items


class Near:
    """A coordinate in degrees, equal to another within 1e-5 (float32 degrees keep about
    7 digits: ArduPilot's MISSION_ITEM is 4e-6 off at 77 degrees)."""

    def __init__(self, degrees: float) -> None:
        self.degrees = degrees

    def __eq__(self, other: object) -> bool:
        value = other.degrees if isinstance(other, Near) else other
        return isinstance(value, float | int) and abs(self.degrees - value) < 1e-5

    def __hash__(self) -> int:
        return 0

    def __repr__(self) -> str:
        return f"{self.degrees:.7f}"


def summary(items: list[Any], *, degrees: bool) -> list[tuple[Any, ...]]:
    """What both vehicles must send alike: seq, frame, command, autocontinue, position."""
    scale = 1.0 if degrees else 1e-7
    return [
        (i.seq, i.frame, i.command, i.autocontinue, Near(i.x * scale), Near(i.y * scale))
        for i in items
    ]


@pytest.mark.parametrize("legacy", [False, True], ids=["mission_item_int", "mission_item"])
def test_the_documented_upload_gets_one_final_ack(gcs: Any, legacy: bool) -> None:
    acks = upload_as_the_docs_do(gcs, mission(), legacy=legacy)
    assert [(a.type, a.mission_type) for a in acks] == [(0, 0)]


def test_pymavlinks_own_download_gets_every_item_as_mission_item(gcs: Any) -> None:
    upload_as_the_docs_do(gcs, mission())
    items = download_as_pymavlink_does(gcs)
    assert len(items) == 5
    lat, lon = HOME_DEG
    # Home is the vehicle's; then ArduPilot's frames: 6 as 3, frame 2 (no location) as 0.
    assert summary(items[1:], degrees=True) == [
        (1, 3, 16, 1, lat + 0.0001, lon + 0.0001),
        (2, 3, 16, 1, lat + 0.0002, lon + 0.0002),
        (3, 0, 178, 1, 0.0, 0.0),
        (4, 10, 16, 1, lat + 0.0003, lon + 0.0001),
    ]
    assert items[3].param2 == pytest.approx(1.5)
    assert [i.current for i in items] == [0] * 5  # not running: nothing is current
    assert summary(download_int(gcs)[1:], degrees=False) == summary(items[1:], degrees=True)


def test_the_last_item_sent_again_after_the_final_ack_gets_error(gcs: Any) -> None:
    items = mission()
    assert [a.type for a in upload_as_the_docs_do(gcs, items)] == [0]
    send_item(gcs, len(items) - 1, items[-1], 0, legacy=False)
    assert [(a.type, a.mission_type) for a in collect(gcs, ["MISSION_ACK"], 1.0)] == [(1, 0)]


def test_a_request_past_the_end_gets_invalid_sequence(gcs: Any) -> None:
    upload_as_the_docs_do(gcs, mission())
    gcs.mav.mission_request_int_send(1, 1, 5, 0)
    assert recv(gcs, ["MISSION_ACK"]).type == 13


@pytest.mark.parametrize("legacy", [False, True], ids=["mission_item_int", "mission_item"])
def test_fence_goes_both_ways_in_both_forms(gcs: Any, legacy: bool) -> None:
    acks = upload_as_the_docs_do(gcs, fence(), 1, legacy=legacy)
    assert [(a.type, a.mission_type) for a in acks] == [(0, 1)]
    by_float = download_as_pymavlink_does(gcs, 1)
    by_int = download_int(gcs, 1)
    lat, lon = HOME_DEG
    d = 0.001
    # Frame 0, autocontinue 0, whatever frame was sent.
    expected = [
        (0, 0, 5001, 0, lat - d, lon - d),
        (1, 0, 5001, 0, lat - d, lon + d),
        (2, 0, 5001, 0, lat + d, lon + d),
        (3, 0, 5001, 0, lat + d, lon - d),
        (4, 0, 5004, 0, lat + 0.0003, lon + 0.0003),
    ]
    assert summary(by_float, degrees=True) == expected
    assert summary(by_int, degrees=False) == expected
    assert [i.param1 for i in by_int] == [4.0, 4.0, 4.0, 4.0, 10.0]
    assert all(i.mission_type == 1 for i in by_float + by_int)
    assert [a.type for a in upload_as_the_docs_do(gcs, [], 1)] == [0]  # cleared again


@pytest.mark.parametrize("legacy", [False, True], ids=["mission_item_int", "mission_item"])
def test_rally_goes_both_ways_in_both_forms(gcs: Any, legacy: bool) -> None:
    acks = upload_as_the_docs_do(gcs, rally(), 2, legacy=legacy)
    assert [(a.type, a.mission_type) for a in acks] == [(0, 2)]
    lat, lon = HOME_DEG
    expected = [
        (0, 3, 5100, 0, lat + 0.0002, lon),
        (1, 3, 5100, 0, lat, lon + 0.0002),
    ]
    by_float = download_as_pymavlink_does(gcs, 2)
    assert summary(by_float, degrees=True) == expected
    by_int = download_int(gcs, 2)
    assert summary(by_int, degrees=False) == expected
    assert [i.z for i in by_int] == [10.0, 15.0]


@pytest.mark.parametrize(
    ("mission_type", "items", "code"),
    [
        (1, [Item(0, 16, HOME_DEG[0], HOME_DEG[1])], 3),  # not a fence item
        (1, [Item(2, 5003, 0.0, 0.0, param1=30.0)], 2),  # a fence item needs a global frame
        (1, [Item(0, 5001, HOME_DEG[0], HOME_DEG[1], param1=2.0)] * 2, 1),  # two vertices: ERROR
        (1, [Item(0, 5003, HOME_DEG[0], HOME_DEG[1])], 1),  # a circle of radius 0: ERROR
        (2, [Item(3, 16, HOME_DEG[0], HOME_DEG[1], 10.0)], 3),  # not a rally point
        (2, [Item(2, 5100, 0.0, 0.0)], 2),
        (2, [Item(3, 5100, HOME_DEG[0] + 95.0, HOME_DEG[1], 10.0)], 10),  # latitude off the Earth
    ],
    ids=[
        "fence command",
        "fence frame",
        "fence vertices",
        "fence radius",
        "rally command",
        "rally frame",
        "rally latitude",
    ],
)
def test_fence_and_rally_refusals_have_ardupilots_codes(
    gcs: Any, mission_type: int, items: list[Item], code: int
) -> None:
    gcs.mav.mission_count_send(1, 1, len(items), mission_type)
    while True:
        reply = recv(gcs, ["MISSION_REQUEST", "MISSION_ACK"])
        if reply.get_type() == "MISSION_ACK":
            break
        send_item(gcs, reply.seq, items[reply.seq], mission_type, legacy=False)
    assert (reply.type, reply.mission_type) == (code, mission_type)


def test_mavproxy_wp_load_prints_one_accepted_and_wp_list_reads_it_back(
    target: Target, tmp_path: Path
) -> None:
    plan = tmp_path / "plan.waypoints"
    rows = ["QGC WPL 110"]
    for seq, item in enumerate(mission()):
        rows.append(
            f"{seq}\t{int(seq == 0)}\t{item.frame}\t{item.command}\t{item.param1:.8f}\t"
            f"{item.param2:.8f}\t0\t0\t{item.lat:.8f}\t{item.lon:.8f}\t{item.alt:.6f}\t1"
        )
    plan.write_text("\n".join(rows) + "\n")
    with running_mavproxy(target.url, tmp_path, "set param_ftp 0") as mavproxy:
        mavproxy.expect(r"Detected vehicle 1:1 on link 0", 30.0)
        mavproxy.send(f"wp load {plan}")
        mavproxy.expect(r"Sent all 5 waypoints", 30.0)
        mavproxy.expect(r"Got MISSION_ACK: TYPE_MISSION: ACCEPTED", 30.0)
        mavproxy.send("wp list")
        mavproxy.expect(r"Requesting 5 waypoints", 30.0)
        listed = [
            mavproxy.expect(r"(?:^|> )(\d+) (\d+) (-?\d+\.\d+) (-?\d+\.\d+)", 30.0)
            for _ in range(5)
        ]
        # One final ACK: MAVProxy prints every one it gets.
        assert mavproxy.output().count("Got MISSION_ACK: TYPE_MISSION: ACCEPTED") == 1
    assert [(int(m[1]), int(m[2])) for m in listed[1:]] == [(16, 3), (16, 3), (178, 0), (16, 10)]


def test_a_script_that_takes_its_time_gets_one_request_per_item(gcs: Any) -> None:
    # 50 ms per item, as a script that prints or logs each one: no request repeated (the
    # vehicle asks again only after four of that link's round trips; ArduPilot after 1 s).
    items = mission()
    gcs.mav.mission_count_send(1, 1, len(items), 0)
    asked = []
    while True:
        reply = recv(gcs, ["MISSION_REQUEST", "MISSION_ACK"])
        if reply.get_type() == "MISSION_ACK":
            break
        asked.append(reply.seq)
        time.sleep(0.05)
        send_item(gcs, reply.seq, items[reply.seq], 0, legacy=False)
    assert (reply.type, asked) == (0, [0, 1, 2, 3, 4])


def rover(*args: str) -> str:
    done = subprocess.run(
        [sys.executable, "-m", "rover", *args],
        capture_output=True,
        text=True,
        timeout=60.0,
        check=False,
    )
    assert done.returncode == 0, f"rover {args}: {done.returncode}\n{done.stdout}{done.stderr}"
    return done.stdout


@pytest.mark.parametrize("kind", ["mission", "fence", "rally"])
def test_rover_mission_moves_every_plan_type(target: Target, tmp_path: Path, kind: str) -> None:
    # The vehicle's own client, against both: it answers MISSION_REQUEST and reads the
    # plan back in ArduPilot's forms.
    mission_type = {"mission": 0, "fence": 1, "rally": 2}[kind]
    items = {"mission": mission, "fence": fence, "rally": rally}[kind]()
    source = tmp_path / f"{kind}.waypoints"
    rows = ["QGC WPL 110"]
    for seq, item in enumerate(items):
        rows.append(
            f"{seq}\t0\t{item.frame}\t{item.command}\t{item.param1:.8f}\t{item.param2:.8f}\t"
            f"0\t0\t{item.lat:.8f}\t{item.lon:.8f}\t{item.alt:.6f}\t{int(mission_type == 0)}"
        )
    source.write_text("\n".join(rows) + "\n")
    argv = ("--type", kind, "--target-system", "1")
    out = rover("mission", "upload", str(source), "--to", target.url, *argv)
    assert out.splitlines()[0] == f"Uploaded {len(items)} items to system 1 ({kind})"
    back = tmp_path / "back.waypoints"
    out = rover("mission", "download", "--from", target.url, "--out", str(back), *argv)
    assert out.startswith(f"Downloaded {len(items)} items from system 1 ({kind})")
    got = [line.split("\t") for line in back.read_text().splitlines()[1:]]
    first = 1 if mission_type == 0 else 0  # a mission's item 0 is the vehicle's home
    for sent, row in zip(items[first:], got[first:], strict=True):
        assert int(row[3]) == sent.command
        assert (float(row[8]), float(row[9])) == pytest.approx((sent.lat, sent.lon), abs=1e-5)
