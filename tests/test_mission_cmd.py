"""``rover mission upload|download`` and ``rover monitor``: arguments, and real UDP runs.

The end-to-end tests run the real commands (``rover.cli.main`` in a worker thread, so
the command has its own ``asyncio.run``) against a small vehicle on 127.0.0.1: the real
MissionService and HeartbeatService behind a Codec and an asyncio UDP socket, in the
test's event loop. Every wait is bounded (``asyncio.wait_for`` and the commands' own
timeouts); nothing sleeps a fixed time.
"""

from __future__ import annotations

import asyncio
import contextlib
import io
import socket
from collections.abc import Awaitable, Callable, Iterator
from pathlib import Path
from typing import Any, TypeVar

import pytest

from autopilot.mission import Mission, MissionItem, home_item
from autopilot.mission_files import read_mission_file, write_mission_file
from autopilot.modes import ModeNumber
from mavlink_bridge.links.links import parse_url
from mavlink_bridge.services.heartbeat_service import HeartbeatService, VehicleIdentityState
from mavlink_bridge.services.mission_service import MissionService, as_ardupilot_sends
from mavlink_bridge.services.service import Outgoing
from mavlink_bridge.wire.codec import Codec
from mavlink_bridge.wire.messages import (
    GlobalPositionInt,
    Message,
    MissionCount,
    Statustext,
    VfrHud,
)
from rover import monitor_cmd
from rover.cli import main
from rover.client_shell import GCS_HEARTBEAT
from rover.monitor_cmd import CLEAR_SCREEN

T = TypeVar("T")
BOUND_S = 20.0  # no test may hang longer than this, whatever goes wrong

MISSION = Mission.from_items(
    [
        home_item(47.3977418, 8.5455938, 488.0),
        *(
            MissionItem(command=16, frame=3, x=(473980000 + 500 * i) / 1e7, y=8.546, z=10.0)
            for i in range(11)
        ),
    ]
)
FENCE = Mission.from_items(
    [
        MissionItem(command=5001, frame=5, param1=3.0, x=47.397, y=8.545),
        MissionItem(command=5001, frame=5, param1=3.0, x=47.399, y=8.545),
        MissionItem(command=5001, frame=5, param1=3.0, x=47.399, y=8.548),
    ]
)
POSITION = GlobalPositionInt(
    time_boot_ms=0,
    lat=473977418,
    lon=85455938,
    alt=488000,
    relative_alt=1500,
    vx=0,
    vy=0,
    vz=0,
    hdg=0,
)


class UdpVehicle(asyncio.DatagramProtocol):
    """A minimal vehicle (system 1, component 1) on a UDP port of 127.0.0.1.

    It answers every peer that has sent it something, like a vehicle on udpin, and
    sends telemetry (a position, VFR_HUD, one STATUSTEXT) with each heartbeat.
    """

    def __init__(
        self, missions: dict[int, Mission] | None = None, send_to: int | None = None
    ) -> None:
        self.loop = asyncio.get_running_loop()
        self.missions = MissionService(1, 1, missions=missions)
        self.heartbeat = HeartbeatService(
            VehicleIdentityState(mode=ModeNumber.HOLD, armed=False), self.loop.time()
        )
        self.codec = Codec(1, 1)
        self.parsers: dict[str, Codec] = {}
        self.peers: dict[str, Any] = {}
        if send_to is not None:  # like a vehicle with udpout: it sends before it hears
            self.peers[f"127.0.0.1:{send_to}"] = ("127.0.0.1", send_to)
        self.transport: asyncio.DatagramTransport | None = None
        self.wake = asyncio.Event()
        self.said_hello = False
        self.frames_in: list[Message] = []

    async def start(self) -> int:
        transport, _ = await self.loop.create_datagram_endpoint(
            lambda: self, local_addr=("127.0.0.1", 0)
        )
        self.transport = transport
        self.task = self.loop.create_task(self.serve())
        port: int = transport.get_extra_info("sockname")[1]
        return port

    def close(self) -> None:
        """Stop; re-raise what broke the vehicle loop, if anything did."""
        if self.transport is not None:
            self.transport.close()
        if self.task.done():
            self.task.result()
        self.task.cancel()

    def datagram_received(self, data: bytes, addr: Any) -> None:
        link = f"{addr[0]}:{addr[1]}"
        self.peers[link] = addr
        parser = self.parsers.setdefault(link, Codec(1, 1))
        now = self.loop.time()
        for frame in parser.parse(data):
            self.frames_in.append(frame.message)
            self.heartbeat.receive(frame, link, now)
            self.missions.receive(frame, link, now)
        self.wake.set()

    async def serve(self) -> None:
        while True:
            now = self.loop.time()
            self.missions.on_timer(now)
            self.flush(now)
            deadlines = [self.heartbeat.next_deadline(), self.missions.next_deadline()]
            delay_s = min(d for d in deadlines if d is not None) - self.loop.time()
            self.wake.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self.wake.wait(), max(delay_s, 0.01))

    def flush(self, now: float) -> None:
        for out in self.missions.messages_to_send(now):
            self.send(out)
        if not self.peers:
            return  # keep the first heartbeat for the first peer
        for out in self.heartbeat.messages_to_send(now):
            self.send(out)
            for message in self.telemetry():
                self.send(Outgoing(message=message))

    def telemetry(self) -> list[Message]:
        messages: list[Message] = [
            POSITION,
            VfrHud(airspeed=0.0, groundspeed=1.25, heading=90, throttle=0, alt=488.0, climb=0.0),
        ]
        if not self.said_hello:
            self.said_hello = True
            messages.append(Statustext(severity=6, text="Ready to drive"))
        return messages

    def send(self, out: Outgoing) -> None:
        assert self.transport is not None
        links = list(self.peers) if out.to is None else [out.to]
        for link in links:
            self.transport.sendto(self.codec.encode(out.message), self.peers[link])


def with_vehicle(
    scenario: Callable[[UdpVehicle, str], Awaitable[T]],
    missions: dict[int, Mission] | None = None,
    send_to: int | None = None,
) -> T:
    """Run ``scenario(vehicle, url)`` in a fresh event loop, bounded by BOUND_S."""

    async def body() -> T:
        vehicle = UdpVehicle(missions, send_to)
        port = await vehicle.start()
        try:
            return await asyncio.wait_for(scenario(vehicle, f"udpout:127.0.0.1:{port}"), BOUND_S)
        finally:
            vehicle.close()

    return asyncio.run(body())


async def command(*argv: str) -> int:
    """``rover ARGV`` in a worker thread (it runs its own event loop)."""
    return await asyncio.to_thread(main, list(argv))


@pytest.fixture
def silent_port() -> Iterator[int]:
    """A UDP port of 127.0.0.1 that is bound but never answers."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        yield sock.getsockname()[1]


@pytest.fixture
def route(tmp_path: Path) -> Path:
    path = tmp_path / "route.waypoints"
    write_mission_file(path, MISSION)
    return path


# ---------------------------------------------------------------------------------------
# Argument errors: exit 2, one clear line, before any link is opened


def usage_error(capsys: pytest.CaptureFixture[str], *argv: str) -> str:
    assert main(list(argv)) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    return err


def test_bad_url_is_a_usage_error(capsys: pytest.CaptureFixture[str], route: Path) -> None:
    err = usage_error(capsys, "mission", "upload", str(route), "--to", "bogus")
    assert err.startswith("rover mission: error: bad link URL 'bogus'")
    err = usage_error(capsys, "monitor", "udpout:nowhere")
    assert "bad link URL 'udpout:nowhere'" in err
    err = usage_error(capsys, "mission", "download", "--from", "tcp::5760", "--out", "x.plan")
    assert "bad link URL" in err


def test_missing_file_is_a_usage_error(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    missing = tmp_path / "nope.plan"
    err = usage_error(capsys, "mission", "upload", str(missing), "--to", "udpout:127.0.0.1:9")
    assert f"{missing}: cannot read" in err


def test_bad_line_names_file_and_line(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    path = tmp_path / "broken.waypoints"
    path.write_text("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t47.0\t8.0\t400\t1\n1\t0\t3\t16\n")
    err = usage_error(capsys, "mission", "upload", str(path), "--to", "udpout:127.0.0.1:9")
    assert f"{path}: line 3: expected 12 tab-separated fields, got 4" in err


def test_a_file_of_no_items_needs_clear(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    empty = tmp_path / "empty.waypoints"
    empty.write_text("QGC WPL 110\n")
    err = usage_error(capsys, "mission", "upload", str(empty), "--to", "udpout:127.0.0.1:9")
    assert err == (
        f"rover mission: error: {empty}: no items; uploading it would clear the vehicle's "
        "mission (add --clear to do that)\n"
    )
    full = tmp_path / "full.waypoints"
    write_mission_file(full, MISSION)
    err = usage_error(
        capsys, "mission", "upload", str(full), "--to", "udpout:127.0.0.1:9", "--clear"
    )
    assert err == f"rover mission: error: {full}: --clear uploads no items, but the file has 12\n"


def test_clear_uploads_no_items_and_the_vehicle_clears(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    empty = tmp_path / "empty.waypoints"
    empty.write_text("QGC WPL 110\n")

    async def scenario(vehicle: UdpVehicle, url: str) -> None:
        assert vehicle.missions.current(0) == MISSION
        argv = ("mission", "upload", str(empty), "--to", url, "--clear")
        assert await command(*argv) == 0
        assert vehicle.missions.current(0) == Mission()

    with_vehicle(scenario, missions={0: MISSION})
    assert capsys.readouterr().out.splitlines() == ["Cleared the mission of system 1"]


@pytest.mark.parametrize("name", ["route.kml", "route", "route.json"])
def test_bad_extension_is_a_usage_error_before_connecting(
    capsys: pytest.CaptureFixture[str], silent_port: int, tmp_path: Path, name: str
) -> None:
    # Were the link opened first, this would wait 5 s for a heartbeat and exit 1.
    out = tmp_path / name
    url = f"udpout:127.0.0.1:{silent_port}"
    err = usage_error(capsys, "mission", "download", "--from", url, "--out", str(out))
    assert f"{out}: unknown mission file extension" in err
    assert not out.exists()
    upload_source = tmp_path / name
    upload_source.write_text("QGC WPL 110\n")
    err = usage_error(capsys, "mission", "upload", str(upload_source), "--to", url)
    assert "unknown mission file extension" in err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--type", "fence", "--out", "f.plan"], "a .plan file's geofence and rally points"),
        (["--type", "rally", "--out", "r.plan"], "use a .waypoints file with --type rally"),
        (["--out", "nowhere/m.plan"], "no directory"),
        (["--out", "."], "unknown mission file extension"),
        (["--timeout", "0", "--out", "m.plan"], "--timeout must be a positive number"),
        (["--timeout", "nan", "--out", "m.plan"], "--timeout must be a positive number"),
        (["--target-system", "0", "--out", "m.plan"], "--target-system must be 1…254"),
        (["--source-system", "256", "--out", "m.plan"], "--source-system must be 1…255"),
    ],
)
def test_bad_options_are_usage_errors(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, argv: list[str], message: str
) -> None:
    argv = [str(tmp_path / a) if a.endswith(".plan") else a for a in argv]
    err = usage_error(capsys, "mission", "download", "--from", "udpout:127.0.0.1:9", *argv)
    assert message in err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--duration", "-1"], "--duration must be a positive number"),
        (["--sysid", "255"], "--sysid must be 1…254"),
    ],
)
def test_bad_monitor_options_are_usage_errors(
    capsys: pytest.CaptureFixture[str], argv: list[str], message: str
) -> None:
    assert message in usage_error(capsys, "monitor", "udpout:127.0.0.1:9", *argv)


# ---------------------------------------------------------------------------------------
# No vehicle, no port


def test_no_heartbeat_is_a_clear_error(
    capsys: pytest.CaptureFixture[str], route: Path, silent_port: int
) -> None:
    url = f"udpout:127.0.0.1:{silent_port}"
    assert main(["mission", "upload", str(route), "--to", url, "--timeout", "0.3"]) == 1
    err = capsys.readouterr().err
    assert (
        err == f"rover mission upload: error: no heartbeat from a vehicle on {url} within 0.3 s\n"
    )


def test_port_in_use_is_a_clear_error(capsys: pytest.CaptureFixture[str], silent_port: int) -> None:
    assert main(["monitor", f"udpin:127.0.0.1:{silent_port}", "--duration", "0.1"]) == 1
    err = capsys.readouterr().err
    assert err.startswith(f"rover monitor: error: cannot open udpin:127.0.0.1:{silent_port}")


# ---------------------------------------------------------------------------------------
# Over real UDP


@pytest.mark.slow
def test_upload_then_download_over_udp(
    capsys: pytest.CaptureFixture[str], route: Path, tmp_path: Path
) -> None:
    plan = tmp_path / "back.plan"
    waypoints = tmp_path / "back.waypoints"

    async def scenario(vehicle: UdpVehicle, url: str) -> None:
        assert await command("mission", "upload", str(route), "--to", url) == 0
        assert vehicle.missions.current(0) == MISSION
        assert await command("mission", "download", "--from", url, "--out", str(plan)) == 0
        assert await command("mission", "download", "--from", url, "--out", str(waypoints)) == 0
        # We were a ground station to it: GCS heartbeats (type 6, autopilot 8) from 255.
        assert vehicle.heartbeat.last_gcs_heartbeat_s(255) is not None
        assert GCS_HEARTBEAT in vehicle.frames_in

    with_vehicle(scenario)
    out = capsys.readouterr().out.splitlines()
    assert out == [
        "Uploaded 12 items to system 1 (mission)",
        f"Downloaded 12 items from system 1 (mission) to {plan}",
        f"Downloaded 12 items from system 1 (mission) to {waypoints}",
    ]
    assert read_mission_file(plan) == MISSION
    assert read_mission_file(waypoints) == MISSION
    assert waypoints.read_text() == route.read_text()


@pytest.mark.slow
def test_upload_listening_with_udpin_for_a_vehicle_that_sends_first(
    capsys: pytest.CaptureFixture[str], route: Path
) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]  # free now, for the command to bind

    async def scenario(vehicle: UdpVehicle, url: str) -> None:
        listen = f"udpin:127.0.0.1:{port}"
        assert await command("mission", "upload", str(route), "--to", listen) == 0
        assert vehicle.missions.current(0) == MISSION

    with_vehicle(scenario, send_to=port)
    assert capsys.readouterr().out == "Uploaded 12 items to system 1 (mission)\n"


@pytest.mark.slow
def test_fence_upload_and_download_over_udp(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    source = tmp_path / "fence.waypoints"
    write_mission_file(source, FENCE)
    back = tmp_path / "fence_back.txt"

    async def scenario(vehicle: UdpVehicle, url: str) -> None:
        argv = ("--type", "fence", "--target-system", "1", "--source-system", "250")
        assert await command("mission", "upload", str(source), "--to", url, *argv) == 0
        assert vehicle.missions.current(1) == FENCE
        assert vehicle.missions.current(0) == MISSION  # untouched
        assert await command("mission", "download", "--from", url, "--out", str(back), *argv) == 0
        assert vehicle.heartbeat.last_gcs_heartbeat_s(250) is not None
        assert vehicle.heartbeat.last_gcs_heartbeat_s(255) is None

    with_vehicle(scenario, missions={0: MISSION})
    assert capsys.readouterr().out.splitlines()[0] == "Uploaded 3 items to system 1 (fence)"
    # Back as ArduPilot sends fence items: frame 0, no altitude, autocontinue 0.
    assert read_mission_file(back) == Mission(
        tuple(as_ardupilot_sends(item, 1) for item in FENCE.items)
    )


@pytest.mark.slow
def test_refused_upload_over_udp_exits_1(capsys: pytest.CaptureFixture[str], route: Path) -> None:
    async def scenario(vehicle: UdpVehicle, url: str) -> int:
        # Another ground station is in the middle of an upload: we are denied.
        other = Codec(255, 191).encode(
            MissionCount(target_system=1, target_component=1, count=5, mission_type=0)
        )
        vehicle.datagram_received(other, ("127.0.0.2", 14550))
        return await command("mission", "upload", str(route), "--to", url)

    assert with_vehicle(scenario) == 1
    err = capsys.readouterr().err
    assert err == "rover mission upload: error: system 1: vehicle refused the upload: DENIED\n"


@pytest.mark.slow
def test_waiting_for_another_system_times_out(
    capsys: pytest.CaptureFixture[str], route: Path
) -> None:
    async def scenario(vehicle: UdpVehicle, url: str) -> int:
        argv = ("--target-system", "7", "--timeout", "1.5")
        return await command("mission", "upload", str(route), "--to", url, *argv)

    assert with_vehicle(scenario) == 1
    assert "no heartbeat from vehicle system 7" in capsys.readouterr().err


@pytest.mark.slow
def test_monitor_prints_blocks_when_not_a_tty(capsys: pytest.CaptureFixture[str]) -> None:
    async def scenario(vehicle: UdpVehicle, url: str) -> int:
        return await command("monitor", url, "--duration", "1.6")

    assert with_vehicle(scenario) == 0
    out = capsys.readouterr().out
    assert CLEAR_SCREEN not in out
    blocks = out.split("\n\n")
    assert blocks[-1] == ""
    blocks = blocks[:-1]
    assert len(blocks) == 2  # one after a second, one at the end
    last = blocks[-1].splitlines()
    assert last[0] == "Vehicle    system 1 (ground rover, ArduPilot)"
    assert "Link       OK" in last
    assert "Mode       HOLD" in last
    assert "Armed      disarmed" in last
    assert "Position   47.3977418, 8.5455938, rel alt 1.5 m" in last
    assert "Speed      1.25 m/s, heading 90°" in last
    assert last[-1] == "  [INFO] Ready to drive"


def test_monitor_redraws_in_place_on_a_tty() -> None:
    out = io.StringIO()

    async def scenario(vehicle: UdpVehicle, url: str) -> int:
        return await monitor_cmd.monitor(parse_url(url), duration_s=0.9, out=out, tty=True)

    assert with_vehicle(scenario) == 0
    text = out.getvalue()
    frames = text.split(CLEAR_SCREEN)
    assert frames[0] == ""
    # At 4 Hz for 0.9 s: at 0, 0.25, 0.5 and 0.75 s, plus the final one.
    assert len(frames) - 1 >= 3
    assert frames[-1].startswith("Vehicle    system 1")


# ---------------------------------------------------------------------------------------
# rover mission show: a file's items, no vehicle

PLAN_WITH_FENCE_AND_RALLY = """{"fileType": "Plan", "version": 1, "groundStation": "QGroundControl",
 "mission": {"version": 2, "firmwareType": 3, "vehicleType": 10, "cruiseSpeed": 2,
  "hoverSpeed": 5, "plannedHomePosition": [40.0, -105.0, 1600.0], "items": [
   {"type": "SimpleItem", "autoContinue": true, "command": 16, "doJumpId": 1, "frame": 3,
    "params": [0, 0, 0, null, 40.0005, -105.0001, 0]}]},
 "geoFence": {"version": 2,
  "polygons": [{"inclusion": true, "version": 1,
                "polygon": [[40, -105], [40.001, -105], [40.001, -105.001]]}],
  "circles": [{"inclusion": false, "version": 1,
               "circle": {"center": [40.0005, -105.0005], "radius": 12.5}}]},
 "rallyPoints": {"version": 2, "points": [[40.0002, -105.0002, 10]]}}
"""


def _rows(out: str) -> list[list[str]]:
    return [line.split() for line in out.splitlines()]


def test_show_prints_a_plans_mission_fence_and_rally(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    path = tmp_path / "field.plan"
    path.write_text(PLAN_WITH_FENCE_AND_RALLY)
    assert main(["mission", "show", str(path)]) == 0
    captured = capsys.readouterr()
    assert captured.err == ""
    rows = _rows(captured.out)
    header = ["#", "command", "frame", "param1", "param2", "param3", "param4"]
    assert rows[0] == ["mission:", "2", "items"]
    assert rows[1] == [*header, "lat/x", "lon/y", "alt/z"]
    home = ["0", "NAV_WAYPOINT", "GLOBAL", "0", "0", "0", "0", "40.0000000", "-105.0000000"]
    assert rows[2] == [*home, "1600"]
    assert rows[3][:3] == ["1", "NAV_WAYPOINT", "GLOBAL_RELATIVE_ALT"]
    assert rows[3][7:] == ["40.0005000", "-105.0001000", "0"]
    fence_at = rows.index(["fence:", "4", "items"])
    fence = rows[fence_at + 2 : fence_at + 6]
    assert [row[1] for row in fence] == ["NAV_FENCE_POLYGON_VERTEX_INCLUSION"] * 3 + [
        "NAV_FENCE_CIRCLE_EXCLUSION"
    ]
    assert [row[3] for row in fence] == ["3", "3", "3", "12.5"]  # vertex count; radius
    assert fence[1][7:9] == ["40.0010000", "-105.0000000"]
    rally_at = rows.index(["rally:", "1", "item"])
    rally = ["0", "NAV_RALLY_POINT", "GLOBAL_RELATIVE_ALT", "0", "0", "0", "0", "40.0002000"]
    assert rows[rally_at + 2] == [*rally, "-105.0002000", "10"]


def test_show_prints_a_wpl_file_of_fence_items(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    path = tmp_path / "fence.waypoints"
    write_mission_file(path, FENCE)
    assert main(["mission", "show", str(path)]) == 0
    rows = _rows(capsys.readouterr().out)
    assert rows[0] == ["fence.waypoints:", "3", "items"]
    assert [row[1] for row in rows[2:]] == ["NAV_FENCE_POLYGON_VERTEX_INCLUSION"] * 3
    assert [row[2] for row in rows[2:]] == ["GLOBAL_INT"] * 3
    assert rows[4][7:9] == ["47.3990000", "8.5480000"]


def test_show_of_a_bundled_route_lists_every_item(capsys: pytest.CaptureFixture[str]) -> None:
    path = Path(__file__).resolve().parent / "data" / "sitl_short.waypoints"
    assert main(["mission", "show", str(path)]) == 0
    rows = _rows(capsys.readouterr().out)
    count = len(read_mission_file(path))
    assert rows[0] == [f"{path.name}:", str(count), "items"]
    assert [row[0] for row in rows[2:]] == [str(i) for i in range(count)]


@pytest.mark.parametrize(
    ("section", "message"),
    [
        ('"geoFence": []', "geoFence: must be a JSON object"),
        (
            '"geoFence": {"polygons": [{"polygon": [[40, -105], [40.001, -105]]}]}',
            "geoFence polygon 1: 2 vertices, a polygon needs at least 3",
        ),
        (
            '"geoFence": {"circles": [{"circle": {"center": [40, -105], "radius": 0}}]}',
            "geoFence circle 1: radius must be a positive number of metres",
        ),
        (
            '"geoFence": {"circles": [{"circle": {"center": [40], "radius": 3}}]}',
            "geoFence circle 1: center: must be [latitude, longitude], numbers",
        ),
        ('"rallyPoints": {"points": [[40, 181, 0]]}', "rally point 1: 40.0, 181.0 is not"),
        ('"rallyPoints": {"points": [[40, -105, true]]}', "rally point 1: must be"),
    ],
)
def test_show_refuses_a_malformed_fence_or_rally_in_one_line(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, section: str, message: str
) -> None:
    path = tmp_path / "bad.plan"
    text = PLAN_WITH_FENCE_AND_RALLY
    start = text.index(' "geoFence"')
    path.write_text(text[:start] + " " + section + "}\n")
    err = usage_error(capsys, "mission", "show", str(path))
    assert err.startswith(f"rover mission: error: {path}: {message}"), err


def test_show_refuses_a_bad_file_in_one_line(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    err = usage_error(capsys, "mission", "show", str(tmp_path / "nope.waypoints"))
    assert "nope.waypoints: cannot read" in err
    odd = tmp_path / "route.kml"
    odd.write_text("<kml/>")
    err = usage_error(capsys, "mission", "show", str(odd))
    assert "unknown mission file extension '.kml'" in err
    broken = tmp_path / "broken.waypoints"
    broken.write_text("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t47.0\t8.0\t400\t1\n1\t0\t3\t16\n")
    err = usage_error(capsys, "mission", "show", str(broken))
    assert f"{broken}: line 3:" in err
