"""The web station's pieces without a browser: security checks, bounds, the JSON sent.

The server runs for real (aiohttp on a free loopback port, in the test's own event
loop) over a :class:`GroundStation` whose link is never opened: what the HTTP side
does with a request is decided before any MAVLink. The sans-IO clients (parameters,
commands) get golden message sequences with time jumped to their deadlines.
"""

from __future__ import annotations

import asyncio
import gzip
import json
import math
import re
import socket
from collections.abc import Awaitable, Callable
from typing import Any

import aiohttp
import pytest

from autopilot.mission import MavCmd, MavFrame
from mavlink_bridge.links.links import parse_url
from mavlink_bridge.wire.codec import Codec, Frame
from mavlink_bridge.wire.messages import (
    CommandLong,
    DistanceSensor,
    GlobalPositionInt,
    Heartbeat,
    Message,
    RequestDataStream,
    Statustext,
    SysStatus,
)
from webstation.gcs import IDLE_AFTER_S, MESSAGE_RATES_HZ, STREAM_PERIOD_S, GroundStation
from webstation.plan import (
    EditorError,
    editor_from_mission,
    editor_from_plan,
    mission_from_editor,
    plan_from_editor,
)
from webstation.server import (
    IMMUTABLE,
    MAX_SOCKETS,
    MAX_WS_MESSAGE_BYTES,
    MIN_PUSH_S,
    REVALIDATE,
    TOKEN_COOKIE,
    WebStation,
    _Socket,
    host_allowed,
    is_loopback,
    origin_allowed,
    state_message,
    token_matches,
)
from webstation.vehicle_view import VehicleView

VEHICLE_HB = Heartbeat(
    type=10, autopilot=3, base_mode=1 | 128, custom_mode=10, system_status=4, mavlink_version=3
)


def frame(message: Message, system: int = 1, component: int = 1) -> Frame:
    return Frame(
        message=message,
        src_system=system,
        src_component=component,
        signed=False,
        raw=b"",
    )


# -- pure checks ----------------------------------------------------------------------


def test_loopback_addresses() -> None:
    assert is_loopback("127.0.0.1") and is_loopback("::1") and is_loopback("localhost")
    assert is_loopback("127.8.9.10") and is_loopback("[::1]")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.5")
    assert not is_loopback("example.org")


def test_host_and_origin_checks() -> None:
    assert host_allowed("127.0.0.1:8080", 8080) and host_allowed("localhost:8080", 8080)
    assert not host_allowed("evil.example:8080", 8080)  # DNS rebinding
    assert not host_allowed("127.0.0.1:8081", 8080) and not host_allowed(None, 8080)
    assert origin_allowed("http://127.0.0.1:8080", "127.0.0.1:8080")
    assert not origin_allowed("http://evil.example", "127.0.0.1:8080")
    assert not origin_allowed(None, "127.0.0.1:8080")
    assert not origin_allowed("null", "127.0.0.1:8080")


def test_token_comparison() -> None:
    assert token_matches("s3cret-token", "s3cret-token")
    assert not token_matches("s3cret-tokem", "s3cret-token")
    assert not token_matches("", "s3cret-token") and not token_matches(None, "s3cret-token")


def test_state_message_is_json() -> None:
    view = VehicleView()
    view.receive(frame(VEHICLE_HB), 10.0)
    view.receive(
        frame(
            GlobalPositionInt(
                time_boot_ms=5000,
                lat=409558500,
                lon=-768845000,
                alt=140000,
                relative_alt=0,
                vx=0,
                vy=0,
                vz=0,
                hdg=9000,
            )
        ),
        10.0,
    )
    view.receive(frame(Statustext(severity=2, text="PreArm: no GPS", id=0, chunk_seq=0)), 10.0)
    state = view.snapshot(10.5)
    encoded = json.dumps(state, allow_nan=False)  # no NaN ever reaches the page
    message = json.loads(state_message(encoded.encode(), view.texts_after(0), 10.5))
    assert message["type"] == "state"
    s = message["state"]
    assert s["mode"] == "AUTO" and s["armed"] is True and s["connected"] is True
    assert s["position"]["lat"] == pytest.approx(40.95585)
    assert s["position"]["heading_deg"] == 90.0
    assert message["texts"] == [{"id": 1, "severity": 2, "level": "CRIT", "text": "PreArm: no GPS"}]
    assert view.texts_after(1) == []
    assert view.snapshot(14.0)["connected"] is False  # 3.5 s without a heartbeat


def test_statustext_chunks_joined() -> None:
    view = VehicleView()
    view.receive(frame(VEHICLE_HB), 0.0)
    view.receive(frame(Statustext(severity=6, text="a" * 50, id=7, chunk_seq=0)), 0.0)
    view.receive(frame(Statustext(severity=6, text="bc", id=7, chunk_seq=1)), 0.0)
    assert [t.text for t in view.texts] == ["a" * 50 + "bc"]


# -- the editor's rows ----------------------------------------------------------------


def test_rows_round_trip_with_speed_rtl_and_jump() -> None:
    rows: list[dict[str, Any]] = [
        {"kind": "waypoint", "lat": 40.0, "lon": -76.0, "hold_s": 2, "radius_m": 1.5},
        {"kind": "waypoint", "lat": 40.001, "lon": -76.0, "speed_mps": 1.2},
        {"kind": "jump", "target": 2, "repeat": 3},
        {"kind": "rtl"},
    ]
    mission = mission_from_editor(rows, (40.0, -76.0, 100.0))
    commands = [item.command for item in mission.items]
    assert commands == [
        MavCmd.NAV_WAYPOINT,  # home
        MavCmd.NAV_WAYPOINT,
        MavCmd.DO_CHANGE_SPEED,
        MavCmd.NAV_WAYPOINT,
        MavCmd.DO_JUMP,
        MavCmd.NAV_RETURN_TO_LAUNCH,
    ]
    assert mission.items[2].param2 == pytest.approx(1.2)
    assert mission.items[4].param1 == 2  # row 2 starts at item 2, its speed change
    back = editor_from_mission(mission)
    assert back["home"] == {"lat": 40.0, "lon": -76.0, "alt_m": 100.0}
    assert [r["kind"] for r in back["rows"]] == ["waypoint", "waypoint", "jump", "rtl"]
    assert back["rows"][1]["speed_mps"] == pytest.approx(1.2)
    assert back["rows"][2]["target"] == 2 and back["rows"][2]["repeat"] == 3
    assert back["rows"][0]["hold_s"] == 2 and back["rows"][0]["radius_m"] == 1.5
    assert mission.items[1].frame == MavFrame.GLOBAL_RELATIVE_ALT


def test_bad_rows_name_the_row() -> None:
    with pytest.raises(EditorError, match="row 2"):
        mission_from_editor([{"kind": "rtl"}, {"kind": "waypoint", "lat": 91.0, "lon": 0}], None)
    with pytest.raises(EditorError, match="row 1: lat"):
        mission_from_editor([{"kind": "waypoint", "lat": "x", "lon": 0}], None)
    with pytest.raises(EditorError, match="kind"):
        mission_from_editor([{"kind": "teleport"}], None)
    with pytest.raises(EditorError, match="jump target"):
        mission_from_editor([{"kind": "jump", "target": 5}], None)


# -- the HTTP server ------------------------------------------------------------------

Check = Callable[[aiohttp.ClientSession, str, WebStation], Awaitable[None]]


def _serve(check: Check, *, host: str = "127.0.0.1", token: str | None = None) -> None:
    async def main() -> None:
        gcs = GroundStation(parse_url("udpout:127.0.0.1:9"))  # never started: no MAVLink
        station = WebStation(gcs, host=host, port=0, token=token, tiles_url=None)
        await station.start()
        try:
            async with aiohttp.ClientSession() as session:
                await check(session, f"http://127.0.0.1:{station.port}", station)
        finally:
            await station.close()

    asyncio.run(main())


def test_loopback_needs_no_token_but_checks_origin_and_host() -> None:
    async def check(session: aiohttp.ClientSession, base: str, station: WebStation) -> None:
        async with session.get(base + "/") as r:
            assert r.status == 200 and "Rover ground station" in await r.text()
            assert "script-src 'self'" in r.headers["Content-Security-Policy"]
        origin = {"Origin": base}
        async with session.post(base + "/api/command", json={"action": "hold"}) as r:
            assert r.status == 403  # no Origin: not our page
        evil = {"Origin": "http://evil.example"}
        async with session.post(base + "/api/command", json={"action": "hold"}, headers=evil) as r:
            assert r.status == 403
        async with session.post(
            base + "/api/command", json={"action": "hold"}, headers=origin
        ) as r:
            assert r.status == 409  # our page, but no vehicle heard yet
        rebound = {
            "Host": f"evil.example:{station.port}",
            "Origin": f"http://evil.example:{station.port}",
        }
        async with session.post(
            base + "/api/command", json={"action": "hold"}, headers=rebound
        ) as r:
            assert r.status == 421
        with pytest.raises(aiohttp.WSServerHandshakeError):
            await session.ws_connect(base + "/ws", headers=evil)
        async with session.post(base + "/api/command", data=b"{not json", headers=origin) as r:
            assert r.status == 400

    _serve(check)


def test_token_required_off_loopback() -> None:
    token = "a-long-enough-token"

    async def check(session: aiohttp.ClientSession, base: str, station: WebStation) -> None:
        assert station.address.endswith(f"?token={token}")
        origin = {"Origin": base}
        async with session.get(base + "/api/config") as r:
            assert r.status == 401
        async with session.get(base + "/?token=wrong-token-xx", allow_redirects=False) as r:
            assert r.status == 401
        with pytest.raises(aiohttp.WSServerHandshakeError):
            await session.ws_connect(base + "/ws", headers=origin)
        async with session.get(base + f"/?token={token}", allow_redirects=False) as r:
            assert r.status == 302 and r.headers["Location"] == "/"
            cookie = r.cookies[TOKEN_COOKIE]
            assert cookie["httponly"] and cookie["samesite"] == "Strict"
        jar = {TOKEN_COOKIE: token}
        async with session.get(base + "/api/config", cookies=jar) as r:
            assert r.status == 200
        bearer = {"Authorization": f"Bearer {token}", **origin}
        async with session.post(
            base + "/api/command", json={"action": "hold"}, headers=bearer
        ) as r:
            assert r.status == 409  # past the token and Origin: no vehicle

    _serve(check, host="0.0.0.0", token=token)


def test_socket_sends_state_and_is_bounded() -> None:
    async def check(session: aiohttp.ClientSession, base: str, station: WebStation) -> None:
        station.gcs.view.receive(frame(VEHICLE_HB), station.gcs.now())
        origin = {"Origin": base}
        async with session.ws_connect(base + "/ws", headers=origin) as ws:
            message = json.loads((await ws.receive(timeout=2)).data)
            assert message["type"] == "state" and message["state"]["mode"] == "AUTO"
            second = json.loads((await ws.receive(timeout=2)).data)  # the 10 Hz broadcast
            assert second["server_s"] > message["server_s"]
            await ws.send_str("x" * (MAX_WS_MESSAGE_BYTES + 1))
            while (await ws.receive(timeout=2)).type not in (
                aiohttp.WSMsgType.CLOSE,
                aiohttp.WSMsgType.CLOSED,
                aiohttp.WSMsgType.CLOSING,
            ):
                pass  # states until the server closes the socket for the big message
        sockets = [
            await session.ws_connect(base + "/ws", headers=origin) for _ in range(MAX_SOCKETS)
        ]
        with pytest.raises(aiohttp.WSServerHandshakeError) as refused:
            await session.ws_connect(base + "/ws", headers=origin)
        assert refused.value.status == 503
        for ws in sockets:
            await ws.close()

    _serve(check)


def test_page_files_are_cached_by_content_and_gzipped() -> None:
    async def check(session: aiohttp.ClientSession, base: str, station: WebStation) -> None:
        async with session.get(base + "/") as r:
            assert r.status == 200 and r.headers["Cache-Control"] == REVALIDATE
            assert r.headers["Content-Encoding"] == "gzip"
            page, page_etag = await r.text(), r.headers["ETag"]
        async with session.get(base + "/", headers={"If-None-Match": page_etag}) as r:
            assert r.status == 304 and await r.read() == b""
        # The station's config is in the page: no request for it before the map.
        config = json.loads(
            page.split('<script id="config" type="application/json">')[1].split("</script>")[0]
        )
        assert config["tiles_url"] is None and config["modes"]
        refs = re.findall(r'"(/static/[^"?]+)\?v=([0-9a-f]+)"', page)
        assert {ref for ref, _ in refs} >= {"/static/app.js", "/static/vendor/leaflet/leaflet.js"}
        for ref, version in refs:
            async with session.get(f"{base}{ref}?v={version}") as r:
                assert r.status == 200 and r.headers["Cache-Control"] == IMMUTABLE
                assert r.headers["ETag"] == f'"{version}"'
            async with session.get(base + ref, headers={"If-None-Match": f'"{version}"'}) as r:
                assert r.status == 304 and r.headers["Cache-Control"] == REVALIDATE
        async with session.get(base + "/static/app.js?v=stale") as r:
            assert r.headers["Cache-Control"] == REVALIDATE  # not this content: asked again
        async with session.get(
            base + "/static/vendor/leaflet/leaflet.js", headers={"Accept-Encoding": "identity"}
        ) as r:
            assert "Content-Encoding" not in r.headers
            assert r.headers["Content-Type"].endswith("javascript; charset=utf-8")
            plain = await r.read()
        async with session.get(
            base + "/static/vendor/leaflet/leaflet.js", auto_decompress=False
        ) as r:
            assert r.headers["Content-Encoding"] == "gzip"
            packed = await r.read()
        assert len(packed) < len(plain) / 2 and gzip.decompress(packed) == plain
        for missing in ("/static/nope.js", "/static/../server.py", "/static/%2e%2e/server.py"):
            async with session.get(base + missing) as r:
                assert r.status == 404, missing

    _serve(check)


class _Timers:
    """``call_later`` on simulated time: what was scheduled, run when time reaches it."""

    def __init__(self) -> None:
        self.now = 100.0
        self.due: list[tuple[float, Callable[[], None]]] = []

    def call_later(self, delay: float, callback: Callable[[], None]) -> _Timers:
        self.due.append((self.now + delay, callback))
        return self

    def cancel(self) -> None:
        self.due.clear()

    def advance(self, to: float) -> None:
        self.now = to
        for when, callback in [d for d in self.due if d[0] <= to]:
            self.due.remove((when, callback))
            callback()


def test_a_position_within_min_push_goes_out_as_soon_as_that_passes() -> None:
    timers = _Timers()
    gcs = GroundStation(parse_url("udpout:127.0.0.1:9"), clock=lambda: timers.now)
    station = WebStation(gcs, port=0, tiles_url=None, call_later=timers.call_later)
    pushes: list[float] = []

    def push(now: float) -> None:  # what the pages would be sent, when
        pushes.append(now)
        station._pushed_s = now

    station.push = push  # type: ignore[method-assign]
    position = frame(
        GlobalPositionInt(
            time_boot_ms=0, lat=0, lon=0, alt=0, relative_alt=0, vx=0, vy=0, vz=0, hdg=0
        )
    )
    station._on_frame(position)
    assert pushes == []  # no page open: nothing to push
    station._sockets.add(object())  # type: ignore[arg-type]
    station._on_frame(position)
    assert pushes == [100.0]  # the first: at once
    timers.advance(100.02)
    station._on_frame(position)
    station._on_frame(position)  # a second within the window: still one push due
    assert pushes == [100.0] and len(timers.due) == 1
    assert timers.due[0][0] == pytest.approx(100.0 + MIN_PUSH_S)
    timers.advance(100.0 + MIN_PUSH_S - 1e-6)
    assert pushes == [100.0]
    timers.advance(100.0 + MIN_PUSH_S)
    assert pushes == [100.0, 100.0 + MIN_PUSH_S]  # as soon as MIN_PUSH_S had passed
    timers.advance(100.2)
    station._on_frame(position)
    assert pushes[-1] == 100.2 and not timers.due  # long after: at once again
    timers.advance(100.21)
    station._on_frame(position)
    station._sockets.clear()  # the page closed before it was due: nothing sent
    timers.advance(100.3)
    assert pushes[-1] == 100.2


def test_mission_files_through_the_api() -> None:
    async def check(session: aiohttp.ClientSession, base: str, station: WebStation) -> None:
        origin = {"Origin": base}
        rows = [{"kind": "waypoint", "lat": 40.0, "lon": -76.0}, {"kind": "rtl"}]
        for kind in ("plan", "waypoints"):
            body = {"rows": rows, "format": kind}
            async with session.post(base + "/api/mission/format", json=body, headers=origin) as r:
                saved = await r.json()
            assert saved["ok"] and saved["name"] == f"mission.{kind}"
            body = {"name": saved["name"], "text": saved["text"]}
            async with session.post(base + "/api/mission/parse", json=body, headers=origin) as r:
                opened = await r.json()
            assert [row["kind"] for row in opened["rows"]] == ["waypoint", "rtl"]
            assert opened["rows"][0]["lat"] == pytest.approx(40.0)
        body = {"name": "bad.waypoints", "text": "QGC WPL 110\nnonsense\n"}
        async with session.post(base + "/api/mission/parse", json=body, headers=origin) as r:
            assert r.status == 400 and "bad.waypoints: line 2" in (await r.json())["error"]
        huge = {"name": "x.plan", "text": "x" * (1024 * 1024)}
        async with session.post(base + "/api/mission/parse", json=huge, headers=origin) as r:
            assert r.status == 413  # past the body bound

    _serve(check)


def test_snapshot_never_nan() -> None:
    view = VehicleView()
    view.receive(frame(VEHICLE_HB), 0.0)
    assert all(not (isinstance(v, float) and math.isnan(v)) for v in view.snapshot(0.0).values())


def test_sonar_ring_in_the_snapshot() -> None:
    view = VehicleView()
    view.receive(frame(VEHICLE_HB), 0.0)

    def sonar(orientation: int, cm: int) -> Frame:
        return frame(
            DistanceSensor(
                time_boot_ms=0,
                min_distance=20,
                max_distance=400,
                current_distance=cm,
                type=1,
                id=orientation,
                orientation=orientation,
                covariance=255,
            )
        )

    view.receive(sonar(0, 150), 0.0)
    view.receive(sonar(2, 401), 0.0)  # max + 1: no echo
    view.receive(sonar(25, 100), 0.0)  # pointing down: not in the ring
    assert view.snapshot(0.5)["sonar"] == [
        {"orientation": 0, "distance_m": 1.5, "max_m": 4.0},
        {"orientation": 2, "distance_m": None, "max_m": 4.0},
    ]
    assert "sonar" not in view.snapshot(2.0)  # stale


def test_fence_and_rally_rows() -> None:
    square = [{"kind": "vertex", "lat": 40 + dy, "lon": -76 + dx} for dx, dy in
              ((0, 0), (0.001, 0), (0.001, 0.001), (0, 0.001))]  # fmt: skip
    circle = {
        "kind": "raw",
        "command": 5004,
        "frame": 0,
        "p1": 5.0,
        "lat": 40.0005,
        "lon": -75.9995,
    }
    fence = plan_from_editor([*square, circle], 1)
    assert [i.command for i in fence.items] == [5001] * 4 + [5004]
    assert all(i.param1 == 4 for i in fence.items[:4]) and fence.items[4].param1 == 5
    back = editor_from_plan(fence, 1)["rows"]
    assert [r["kind"] for r in back] == ["vertex"] * 4 + ["raw"]
    assert back[4]["command"] == 5004 and back[4]["p1"] == 5
    with pytest.raises(EditorError, match="3 vertices"):
        plan_from_editor(square[:2], 1)
    rally = plan_from_editor([{"kind": "rally", "lat": 40.0, "lon": -76.0}], 2)
    assert rally.items[0].command == MavCmd.NAV_RALLY_POINT
    assert editor_from_plan(rally, 2)["rows"] == [{"kind": "rally", "lat": 40.0, "lon": -76.0}]
    assert len(plan_from_editor([], 1)) == 0  # an empty fence: the fence cleared


# -- telemetry asked for only while a page is open --------------------------------------


class _Sent:
    """What a ground station sends, taken from its send path (its link never opened)."""

    def __init__(self, gcs: GroundStation) -> None:
        self.messages: list[Message] = []
        gcs._send = lambda outgoing: self.messages.append(outgoing.message)  # type: ignore[method-assign]

    def take(self) -> list[Message]:
        taken, self.messages = self.messages, []
        return [m for m in taken if not isinstance(m, Heartbeat)]


def _streams(messages: list[Message]) -> list[tuple[int, int, int]]:
    return [
        (m.req_stream_id, m.req_message_rate, m.start_stop)
        for m in messages
        if isinstance(m, RequestDataStream)
    ]


def _intervals(messages: list[Message]) -> list[tuple[int, float]]:
    """(message id, interval in us) of each SET_MESSAGE_INTERVAL."""
    return [
        (int(m.param1), m.param2)
        for m in messages
        if isinstance(m, CommandLong) and m.command == 511
    ]


ASKED = [(message_id, 1e6 / hz) for message_id, hz in MESSAGE_RATES_HZ]


def test_streams_are_stopped_with_no_page_and_asked_for_at_once_when_one_opens() -> None:
    clock = [100.0]

    async def main() -> None:
        gcs = GroundStation(parse_url("udpout:127.0.0.1:9"), clock=lambda: clock[0])
        sent = _Sent(gcs)
        gcs.view.receive(frame(VEHICLE_HB), clock[0])
        gcs._step(clock[0])  # the vehicle heard, nobody watching: every group stopped
        assert _streams(sent.take()) == [(0, 0, 0)]
        clock[0] += STREAM_PERIOD_S * 3
        gcs._step(clock[0])
        assert sent.take() == []  # and nothing asked for since
        gcs.watch(True)  # a page opens: at the next step, the groups off, each message on
        gcs._step(clock[0])
        asked = sent.take()
        assert _streams(asked) == [(0, 0, 0)] and _intervals(asked) == ASKED
        assert (33, 100_000) in ASKED  # the position at 10 Hz
        assert isinstance(asked[0], RequestDataStream)  # first: the last request wins
        assert any(isinstance(m, CommandLong) and m.command == 512 for m in asked)  # home
        gcs.watch(True)  # a second page: nothing new
        gcs._step(clock[0])
        assert sent.take() == []
        clock[0] += STREAM_PERIOD_S  # asked for again while watched (a vehicle rebooted)
        gcs._step(clock[0])
        assert _intervals(sent.take()) == ASKED
        gcs.watch(False)
        gcs.watch(False)  # both pages gone: the streams stop IDLE_AFTER_S later, not before
        clock[0] += IDLE_AFTER_S - 0.1
        gcs._step(clock[0])
        assert sent.take() == []
        clock[0] += 0.1
        gcs._step(clock[0])
        assert _streams(sent.take()) == [(0, 0, 0)]
        gcs.watch(True)  # a page back: asked for at once again
        gcs._step(clock[0])
        assert _intervals(sent.take()) == ASKED

    asyncio.run(main())


def test_a_page_that_opens_makes_the_station_watch_and_closing_it_stops() -> None:
    async def check(session: aiohttp.ClientSession, base: str, station: WebStation) -> None:
        assert station.gcs.watchers == 0
        async with session.ws_connect(base + "/ws", headers={"Origin": base}) as ws:
            await ws.receive(timeout=2)
            assert station.gcs.watchers == 1
            async with session.ws_connect(base + "/ws", headers={"Origin": base}) as second:
                await second.receive(timeout=2)
                assert station.gcs.watchers == 2
        for _ in range(200):  # the server sees the close on its next turns
            if station.gcs.watchers == 0:
                break
            await asyncio.sleep(0)
        assert station.gcs.watchers == 0 and station.sockets == 0

    _serve(check)


# -- what a push costs: one encoding, one message for every page, no needless work ----


def test_every_page_that_has_the_log_is_sent_the_same_bytes_and_a_new_line_once() -> None:
    async def check(session: aiohttp.ClientSession, base: str, station: WebStation) -> None:
        view = station.gcs.view
        view.receive(frame(VEHICLE_HB), station.gcs.now())
        origin = {"Origin": base}
        async with (
            session.ws_connect(base + "/ws", headers=origin) as one,
            session.ws_connect(base + "/ws", headers=origin) as two,
        ):
            for ws in (one, two):
                assert json.loads((await ws.receive(timeout=2)).data)["texts"] == []
            view.receive(frame(Statustext(severity=4, text="Low battery", id=0, chunk_seq=0)), 0)
            station.push(station.gcs.now())
            got: dict[float, list[str]] = {}
            texts: list[list[dict[str, Any]]] = [[], []]
            while not any(
                len(sent) == 2 and not json.loads(sent[0])["texts"] for sent in got.values()
            ):
                for i, ws in enumerate((one, two)):
                    data = (await ws.receive(timeout=2)).data
                    message = json.loads(data)
                    texts[i] += message["texts"]
                    got.setdefault(message["server_s"], []).append(data)
        assert [[t["text"] for t in page] for page in texts] == [["Low battery"]] * 2  # once each
        both = [
            sent for sent in got.values() if len(sent) == 2 and not json.loads(sent[0])["texts"]
        ]
        assert both[0][0] == both[0][1]  # the same push: the same bytes for both pages

    _serve(check)


def test_the_log_line_number_is_kept_so_a_page_with_every_line_costs_no_copy() -> None:
    view = VehicleView()
    view.receive(frame(VEHICLE_HB), 0.0)
    assert view.text_id == 0 and view.texts_after(0) == []
    view.receive(frame(Statustext(severity=6, text="one", id=0, chunk_seq=0)), 0.0)
    view.receive(frame(Statustext(severity=6, text="two", id=0, chunk_seq=0)), 0.0)
    assert view.text_id == 2
    assert [t["text"] for t in view.texts_after(0)] == ["one", "two"]
    assert [t["text"] for t in view.texts_after(1)] == ["two"] and view.texts_after(2) == []
    view.receive(frame(Statustext(severity=6, text="x", id=0, chunk_seq=0), system=9), 0.0)
    assert view.text_id == 2  # another system's line is not ours


def _sys_status(millivolts: int) -> SysStatus:
    return SysStatus(
        onboard_control_sensors_present=0,
        onboard_control_sensors_enabled=0,
        onboard_control_sensors_health=0,
        load=0,
        voltage_battery=millivolts,
        current_battery=-1,
        battery_remaining=80,
        drop_rate_comm=0,
        errors_comm=0,
        errors_count1=0,
        errors_count2=0,
        errors_count3=0,
        errors_count4=0,
    )


def test_the_monitor_lines_are_worded_again_only_after_a_message_that_changes_them(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    view = VehicleView()
    renders: list[float] = []
    render = view.monitor.render

    def counted(now: float) -> list[str]:
        renders.append(now)
        return render(now)

    monkeypatch.setattr(view.monitor, "render", counted)
    view.receive(frame(VEHICLE_HB), 0.0)
    view.receive(frame(_sys_status(12_600)), 0.0)
    assert view.snapshot(0.1)["battery_text"] == "12.60 V, 80 %"
    for i in range(5):  # positions and sonars: the lines stay as they were
        view.receive(frame(_position(vx=300, vy=-400)), 0.2 + i / 10)
        view.receive(frame(_sonar(0, 150)), 0.2 + i / 10)
        view.snapshot(0.2 + i / 10)
    assert renders == [0.1]
    view.receive(frame(_sys_status(11_100)), 1.0)
    state = view.snapshot(1.0)
    assert state["battery_text"] == "11.10 V, 80 %" and renders == [0.1, 1.0]
    assert state["speed_mps"] == 5.0  # the ground speed from the position's velocity


def _position(vx: int = 0, vy: int = 0) -> GlobalPositionInt:
    return GlobalPositionInt(
        time_boot_ms=1000,
        lat=409558500,
        lon=-768845000,
        alt=0,
        relative_alt=0,
        vx=vx,
        vy=vy,
        vz=0,
        hdg=0,
    )


def _sonar(orientation: int, cm: int) -> DistanceSensor:
    return DistanceSensor(
        time_boot_ms=0,
        min_distance=20,
        max_distance=400,
        current_distance=cm,
        type=1,
        id=orientation,
        orientation=orientation,
        covariance=0,
    )


def test_the_fallback_push_comes_after_the_last_unless_a_position_does() -> None:
    timers = _Timers()
    gcs = GroundStation(parse_url("udpout:127.0.0.1:9"), clock=lambda: timers.now)
    station = WebStation(gcs, port=0, tiles_url=None, call_later=timers.call_later)
    pushes: list[float] = []
    encode = station._encode

    def counted(now: float) -> None:
        pushes.append(now)
        encode(now)

    station._encode = counted  # type: ignore[method-assign]
    station._sockets.add(_Socket(None))  # type: ignore[arg-type]
    position = frame(_position())
    station._on_frame(position)
    assert pushes == [100.0] and [d[0] for d in timers.due] == [pytest.approx(100.12)]
    # The next position a period on, a cycle late: it, not the fallback, is pushed, at
    # once, and moves the fallback on.
    timers.advance(100.102)
    station._on_frame(position)
    assert pushes == [100.0, 100.102] and [d[0] for d in timers.due] == [pytest.approx(100.222)]
    timers.advance(100.221)
    assert len(pushes) == 2  # no wake-up while positions come
    timers.advance(100.223)  # none came: the fallback pushes, and is due again
    assert pushes[-1] == 100.223 and [d[0] for d in timers.due] == [pytest.approx(100.343)]
    station._sockets.clear()
    timers.advance(100.344)
    assert len(pushes) == 3 and timers.due == []  # no page: nothing pushed, nothing due


def test_the_ground_stations_link_and_its_counters_are_its_own_link() -> None:
    async def main() -> None:
        vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        vehicle.bind(("127.0.0.1", 0))
        vehicle.setblocking(False)
        gcs = GroundStation(parse_url(f"udpout:127.0.0.1:{vehicle.getsockname()[1]}"))
        await gcs.start()
        try:
            loop = asyncio.get_running_loop()
            _, peer = await asyncio.wait_for(loop.sock_recvfrom(vehicle, 512), 5)  # heartbeat
            assert gcs.link.frames_out >= 1 and gcs.link.frames_in == 0
            vehicle.sendto(Codec(1, 1).encode(VEHICLE_HB), peer)
            for _ in range(200):
                if gcs.link.frames_in:
                    break
                await asyncio.sleep(0)
            assert gcs.link.frames_in == 1 and gcs.view.sysid == 1
            assert gcs.link.refused_unsigned == 0 and gcs.link.send_failures == 0
        finally:
            # Closed at once, though the vehicle's frame has just woken its loop (a cancel
            # that came with the wake-up once left close() waiting for ever).
            await asyncio.wait_for(gcs.close(), 5)
            vehicle.close()

    asyncio.run(main())
