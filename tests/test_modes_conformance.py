"""Boot, mode changes and a mission's end, side by side: ``rover sitl`` and ArduPilot's SITL.

The same pymavlink script runs against a real ``rover sitl`` process and, when its binary
is there (``bench.conformance.peers.ardupilot_path``), ArduPilot Rover's own SITL
(``--model rover-skid``), and each test asserts the answers ArduPilot gives, so that
both must give them: the boot mode and INITIAL_MODE, AUTO refused without a mission (its
ACK and texts, for DO_SET_MODE and SET_MODE), an unknown mode, DO_CHANGE_SPEED in HOLD,
CONDITION_YAW, and a mission flown to its end (the texts in order, then stopped in AUTO
with MISSION_CURRENT COMPLETE).
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from typing import Any

import pytest
from conftest import HOME_DEG
from sitl_process import PEERS, Target, collect, connect, running_peer

pytestmark = pytest.mark.slow

ARDUPILOT_INSTANCE = 32  # its TCP port is 5760 + 10 x instance
WAIT_S = 10.0
FAILED = 4


@pytest.fixture(scope="module", params=PEERS)
def target(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[Target]:
    workdir = tmp_path_factory.mktemp(request.param.replace(" ", "_"))
    with running_peer(request.param, workdir, ARDUPILOT_INSTANCE) as found:
        yield found


@pytest.fixture
def gcs(target: Target) -> Iterator[Any]:
    conn = connect(target.url)
    yield conn
    conn.close()


def command(conn: Any, cmd: int, *params: float, seconds: float = 1.5) -> list[Any]:
    p = (*params, *([0.0] * (7 - len(params))))
    conn.mav.command_long_send(1, 1, cmd, 0, *p)
    return collect(conn, ["COMMAND_ACK", "STATUSTEXT"], seconds)


def answer(got: list[Any], cmd: int) -> tuple[list[int], list[tuple[int, str]]]:
    acks = [m.result for m in got if m.get_type() == "COMMAND_ACK" and m.command == cmd]
    texts = [(m.severity, m.text) for m in got if m.get_type() == "STATUSTEXT"]
    return acks, relevant(texts)


def relevant(texts: list[tuple[int, str]]) -> list[tuple[int, str]]:
    """The texts about modes and missions (ArduPilot's boot and EKF news interleave)."""
    words = ("mode", "Mission", "AUTO")
    return [(sev, text) for sev, text in texts if any(w in text for w in words)]


def heartbeat(conn: Any) -> Any:
    return collect_one(conn, "HEARTBEAT")


def collect_one(conn: Any, kind: str | list[str], timeout_s: float = WAIT_S) -> Any:
    deadline = time.monotonic() + timeout_s
    while (remaining := deadline - time.monotonic()) > 0:
        message = conn.recv_match(type=kind, blocking=True, timeout=remaining)
        if message is not None and (message.get_srcSystem(), message.get_srcComponent()) == (1, 1):
            return message
    raise AssertionError(f"no {kind} within {timeout_s} s")


def param(conn: Any, name: str) -> Any:
    conn.mav.param_request_read_send(1, 1, name.encode(), -1)
    deadline = time.monotonic() + WAIT_S
    while time.monotonic() < deadline:
        message = collect_one(conn, "PARAM_VALUE")
        if message.param_id == name:
            return message
    raise AssertionError(f"no PARAM_VALUE {name}")


def upload(conn: Any, items: list[tuple[int, int, float, float, float, float]]) -> None:
    """Upload (frame, command, p1, p2, lat, lon) items, home first; retried while ArduPilot
    refuses with NO_SPACE as its storage starts."""
    deadline = time.monotonic() + 30.0
    while True:
        conn.mav.mission_count_send(1, 1, len(items), 0)
        while True:
            reply = collect_one(conn, ["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"])
            if reply.get_type() == "MISSION_ACK":
                break
            frame, cmd, p1, p2, lat, lon = items[reply.seq]
            conn.mav.mission_item_int_send(
                1, 1, reply.seq, frame, cmd, 0, 1, p1, p2, 0, 0,
                round(lat * 1e7), round(lon * 1e7), 0, 0,
            )  # fmt: skip
        if reply.type == 0:
            return
        assert time.monotonic() < deadline, f"mission refused: {reply.type}"
        time.sleep(0.5)


def test_boots_in_manual_with_initial_mode_0(gcs: Any) -> None:
    beat = heartbeat(gcs)
    assert beat.custom_mode in (0, 16)  # MANUAL (INITIALISING only in the first second)
    collect(gcs, ["HEARTBEAT"], 1.0)
    assert heartbeat(gcs).custom_mode == 0
    initial = param(gcs, "INITIAL_MODE")
    assert (initial.param_value, initial.param_type) == (0.0, 2)  # INT8
    done = param(gcs, "MIS_DONE_BEHAVE")
    assert (done.param_value, done.param_type) == (0.0, 2)


def test_auto_without_a_mission_is_refused(gcs: Any) -> None:
    upload(gcs, [(0, 16, 0.0, 0.0, *HOME_DEG)])  # home only: no mission
    got = command(gcs, 176, 1.0, 10.0)
    assert answer(got, 176) == (
        [FAILED],
        [(5, "No Mission. Can't set AUTO."), (4, "Flight mode change failed")],
    )
    gcs.mav.set_mode_send(1, 1, 10)
    texts = relevant([(m.severity, m.text) for m in collect(gcs, ["STATUSTEXT"], 1.5)])
    assert texts == [(5, "No Mission. Can't set AUTO."), (4, "Flight mode change failed")]
    got = command(gcs, 300)  # MISSION_START
    assert answer(got, 300) == (
        [FAILED],
        [(5, "No Mission. Can't set AUTO."), (4, "Flight mode change failed")],
    )


def test_an_unknown_mode_is_refused(gcs: Any) -> None:
    assert answer(command(gcs, 176, 1.0, 13.0), 176) == ([FAILED], [(4, "No such mode 13")])


def test_change_speed_in_hold_fails_and_condition_yaw_is_unsupported(gcs: Any) -> None:
    command(gcs, 176, 1.0, 4.0)
    acks, _ = answer(command(gcs, 178, 1.0, 1.5, -1.0), 178)
    assert acks == [FAILED]
    acks, _ = answer(command(gcs, 115, 90.0, 30.0, 1.0), 115)
    assert acks == [3]
    command(gcs, 176, 1.0, 0.0)


def test_a_mission_flown_to_its_end_stops_in_auto(gcs: Any) -> None:
    position = collect_one(gcs, "GLOBAL_POSITION_INT")
    lat, lon = position.lat * 1e-7, position.lon * 1e-7
    north = 12.0 / 111_320.0
    east = 12.0 / (111_320.0 * math.cos(math.radians(lat)))
    upload(
        gcs,
        [
            (0, 16, 0.0, 0.0, lat, lon),
            (6, 16, 0.0, 0.0, lat + north, lon),
            (2, 178, 1.0, 1.5, 0.0, 0.0),
            (6, 16, 0.0, 0.0, lat + north, lon + east),
        ],
    )
    deadline = time.monotonic() + 60.0
    while True:  # both need a while before they arm (ArduPilot: its EKF and GPS settle)
        acks, _ = answer(command(gcs, 400, 1.0, seconds=1.0), 400)
        if acks == [0]:
            break
        assert time.monotonic() < deadline, "never armed"
        time.sleep(1.0)
    gcs.mav.command_long_send(1, 1, 176, 0, 1, 10, 0, 0, 0, 0, 0)
    said: list[str] = []
    deadline = time.monotonic() + 90.0
    while "Mission Complete" not in said:
        assert time.monotonic() < deadline, f"mission not complete: {said}"
        for m in collect(gcs, ["STATUSTEXT"], 1.0):
            said.append(m.text)
    ours = [t for t in said if t.startswith(("Mission", "Reached", "speed"))]
    assert ours == [
        "Mission: 1 WP",
        "Reached waypoint #1",
        "Mission: 2 ChangeSpeed",
        "speed: 1.5 m/s",
        "Mission: 3 WP",
        "Reached waypoint #3",
        "Mission Complete",
    ]
    collect(gcs, ["HEARTBEAT"], 1.5)
    assert heartbeat(gcs).custom_mode == 10  # stopped in AUTO (MIS_DONE_BEHAVE 0)
    current = collect_one(gcs, "MISSION_CURRENT")
    assert (current.seq, current.mission_state) == (3, 5)
    command(gcs, 400, 0.0, 21196.0)
