"""The web ground station's HTTP side: an aiohttp app over one :class:`GroundStation`.

:class:`WebStation` serves the page (``static/``, from memory, cached by hash), a
WebSocket that pushes the vehicle's state to every open page, and a small JSON API for
the actions, all in the event loop of whoever starts it: ``station = await
serve(url)`` (or :meth:`WebStation.start` with a ground station of one's own), ``await
station.close()`` at the end. Off loopback a token is required; every acting request
and socket must come from the server's own origin. The pure checks
(:func:`is_loopback`, :func:`origin_allowed`, :func:`host_allowed`,
:func:`token_matches`, :func:`state_message`) are what the unit tests check.

See docs/web.md, "How it works" and "Security".
"""

from __future__ import annotations

import asyncio
import contextlib
import gzip
import hashlib
import hmac
import ipaddress
import json
import logging
import math
import mimetypes
import re
import secrets
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, Protocol

import orjson
from aiohttp import WSMsgType, web

from autopilot.mavlink_enums import MavCmd, MavFrame, RoverMode
from autopilot.mission_files import (
    MissionFileError,
    format_plan,
    format_wpl,
    parse_plan,
    parse_wpl,
)
from autopilot.param_tables import ALL_TABLES
from autopilot.parameters import ParamSpec
from mavlink_bridge.clients.mission_client import PLAN_NAMES
from mavlink_bridge.clients.param_client import PARAM_TYPE_NAMES
from mavlink_bridge.links.links import LinkUrl
from mavlink_bridge.wire.codec import Frame
from mavlink_bridge.wire.messages import GlobalPositionInt
from mavlink_bridge.wire.signing import Signing
from webstation import DEFAULT_TILES
from webstation.gcs import BusyError, GroundStation, NoVehicleError
from webstation.plan import (
    EditorError,
    editor_from_mission,
    editor_from_plan,
    mission_from_editor,
    plan_from_editor,
)
from webstation.vehicle_view import MODE_CHOICES

__all__ = [
    "DEFAULT_LISTEN",
    "FALLBACK_S",
    "IMMUTABLE",
    "MAX_BODY_BYTES",
    "MAX_SOCKETS",
    "MAX_WS_MESSAGE_BYTES",
    "MIN_PUSH_S",
    "REVALIDATE",
    "STATE_PERIOD_S",
    "TOKEN_COOKIE",
    "Asset",
    "CallLater",
    "WebStation",
    "asset_response",
    "host_allowed",
    "is_loopback",
    "listening_socket",
    "load_assets",
    "origin_allowed",
    "serve",
    "state_message",
    "token_matches",
    "versioned_page",
]

_log = logging.getLogger(__name__)

DEFAULT_LISTEN = ("127.0.0.1", 8080)
STATE_PERIOD_S = 0.1
#: The push when no position came: a little more than the position's period
#: (``STATE_PERIOD_S``: GLOBAL_POSITION_INT at 10 Hz), so that the position due then, a
#: cycle's jitter late, is the one pushed. A timer of the period itself raced it: it
#: sent a state without the position and put the position off by ``MIN_PUSH_S``, to a
#: moment unrelated to the vehicle's loop (4 pushes in 10).
FALLBACK_S = 1.2 * STATE_PERIOD_S
MIN_PUSH_S = 0.05
MAX_BODY_BYTES = 1024 * 1024
MAX_WS_MESSAGE_BYTES = 4096
MAX_SOCKETS = 32
SEND_TIMEOUT_S = 5.0
TOKEN_COOKIE = "rover_web_token"
_TILES_ATTRIBUTION = "&copy; OpenStreetMap contributors"

# MAVLink commands the page's actions send.
_ARM_DISARM = MavCmd.COMPONENT_ARM_DISARM
_DO_SET_MODE = MavCmd.DO_SET_MODE
_MISSION_START = MavCmd.MISSION_START
_DO_REPOSITION = MavCmd.DO_REPOSITION
_CUSTOM_MODE_ENABLED = 1.0
_FORCE = 21196.0
_FRAME_GLOBAL_RELATIVE_ALT_INT = MavFrame.GLOBAL_RELATIVE_ALT_INT
_REPOSITION_CHANGE_MODE = 1.0
_HOLD = RoverMode.HOLD
_RTL = RoverMode.RTL


# -- the pure pieces ------------------------------------------------------------------


def is_loopback(host: str) -> bool:
    """Whether ``host`` (an address to listen on) is reachable from this machine only."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def host_allowed(host_header: str | None, port: int) -> bool:
    """On loopback, whether the request's Host names the loopback address and our port."""
    if not host_header:
        return False
    allowed = {f"127.0.0.1:{port}", f"localhost:{port}", f"[::1]:{port}"}
    return host_header.lower() in allowed


def origin_allowed(origin: str | None, host_header: str | None) -> bool:
    """Whether a request from ``origin`` is the page this server served (same origin)."""
    if not origin or not host_header:
        return False
    return hmac.compare_digest(origin.lower(), f"http://{host_header.lower()}")


def listening_socket(host: str, port: int) -> socket.socket:
    """A TCP socket listening on ``host``:``port`` (port 0: a free one), for
    :meth:`WebStation.start`; OSError if the address is taken or not ours."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    return socket.create_server((host, port), family=family, backlog=128)


def token_matches(supplied: str | None, token: str) -> bool:
    """Constant-time comparison of a token the browser sent with ours."""
    if not supplied:
        return False
    return hmac.compare_digest(supplied.encode(), token.encode())


def _json_number(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def state_message(
    state_json: bytes, texts: list[dict[str, Any]], now_s: float, unix_ms: float = 0.0
) -> bytes:
    """One WebSocket message (UTF-8 JSON): the state (already encoded), the page's new
    log lines, the server's monotonic clock and its wall clock when the state was taken
    (``unix_ms``: the page measures how long the message took against it, on one
    machine)."""
    head = f'{{"type":"state","server_s":{now_s:.3f},"unix_ms":{unix_ms:.1f},"texts":'
    return b"".join((head.encode(), orjson.dumps(texts), b',"state":', state_json, b"}"))


def _param_meta() -> dict[str, ParamSpec]:
    return {spec.name: spec for table in ALL_TABLES for spec in table}


def _spec_json(spec: ParamSpec) -> dict[str, Any]:
    return {
        "units": spec.units,
        "min": spec.min,
        "max": spec.max,
        "default": spec.default,
        "description": spec.description,
        "values": [[v, meaning] for v, meaning in spec.values],
        "fixed": spec.fixed,
    }


# -- the page's files ----------------------------------------------------------------

#: How long a browser keeps a file whose address names its content (``?v=`` its hash).
IMMUTABLE = "public, max-age=31536000, immutable"
#: The page itself and files asked for without their hash: kept, but asked again each
#: time (a 304 when unchanged).
REVALIDATE = "no-cache"
_GZIP_TYPES = ("text/", "application/javascript", "application/json", "image/svg+xml")
_STATIC_REF = re.compile(r'(/static/[A-Za-z0-9_./-]+)(")')


@dataclass(frozen=True, slots=True)
class Asset:
    """One file of the page, read once: its bytes, gzipped bytes (None: not worth it),
    type and ETag (its content's hash)."""

    body: bytes
    gzipped: bytes | None
    content_type: str
    etag: str

    @classmethod
    def of(cls, body: bytes, content_type: str) -> Asset:
        digest = hashlib.sha256(body).hexdigest()[:16]
        gzipped = None
        if content_type.startswith(_GZIP_TYPES) and len(body) > 512:
            packed = gzip.compress(body, compresslevel=9, mtime=0)
            gzipped = packed if len(packed) < len(body) else None
        return cls(body, gzipped, content_type, f'"{digest}"')

    @property
    def version(self) -> str:
        return self.etag.strip('"')


def load_assets(static_dir: Path) -> dict[str, Asset]:
    """Every file under ``static_dir`` by its path there (``vendor/leaflet/leaflet.js``)."""
    assets: dict[str, Asset] = {}
    for path in sorted(static_dir.rglob("*")):
        if path.is_file() and not path.is_symlink():
            kind = mimetypes.guess_type(path.name)[0] or "application/octet-stream"
            if kind.startswith("text/") or kind.endswith("javascript"):
                kind += "; charset=utf-8"
            assets[path.relative_to(static_dir).as_posix()] = Asset.of(path.read_bytes(), kind)
    return assets


def versioned_page(html: str, assets: dict[str, Asset], config: dict[str, Any]) -> str:
    """The page with each ``/static/...`` it names given its file's hash (``?v=``), so
    that those can be kept for good, and the station's config inlined as JSON data (the
    page starts without asking for it)."""

    def version(match: re.Match[str]) -> str:
        asset = assets.get(match.group(1).removeprefix("/static/"))
        if asset is None:
            return match.group(0)
        return f"{match.group(1)}?v={asset.version}{match.group(2)}"

    html = _STATIC_REF.sub(version, html)
    data = json.dumps(config, separators=(",", ":")).replace("<", "\\u003c")
    block = f'<script id="config" type="application/json">{data}</script>\n'
    return html.replace("</head>", block + "</head>", 1)


def asset_response(request: web.Request, asset: Asset, cache_control: str) -> web.Response:
    """``asset`` for ``request``: a 304 when the browser's copy is this one, gzipped
    when it takes gzip."""
    headers = {"ETag": asset.etag, "Cache-Control": cache_control, "Vary": "Accept-Encoding"}
    if asset.etag in request.headers.get("If-None-Match", ""):
        return web.Response(status=304, headers=headers)
    body = asset.body
    if asset.gzipped is not None and "gzip" in request.headers.get("Accept-Encoding", ""):
        body = asset.gzipped
        headers["Content-Encoding"] = "gzip"
    headers["Content-Type"] = asset.content_type
    return web.Response(body=body, headers=headers)


# -- the pages' sockets ---------------------------------------------------------------


class _Socket:
    """One open page: its WebSocket and the slot for the latest state."""

    def __init__(self, ws: web.WebSocketResponse) -> None:
        self.ws = ws
        self.last_text_id = 0
        self.pending = asyncio.Event()
        self.skipped = 0
        self.sent = 0


class _Cancellable(Protocol):
    def cancel(self) -> None: ...


#: ``loop.call_later``'s shape: what the station schedules a deferred push with.
CallLater = Callable[[float, Callable[[], None]], _Cancellable]


@dataclass(frozen=True, slots=True, kw_only=True)
class _Config:
    token: str | None
    port: int
    loopback: bool
    tiles_url: str | None


class WebStation:
    """The HTTP server over ``gcs``; :meth:`start` it in the running loop."""

    def __init__(
        self,
        gcs: GroundStation,
        *,
        host: str = DEFAULT_LISTEN[0],
        port: int = DEFAULT_LISTEN[1],
        token: str | None = None,
        tiles_url: str | None = DEFAULT_TILES,
        static_dir: Path | None = None,
        owns_gcs: bool = False,
        call_later: CallLater | None = None,
    ) -> None:
        """``call_later`` (default: the running loop's) schedules a position's deferred
        push; a test gives its own, on simulated time with ``gcs``'s clock."""
        self.gcs = gcs
        self._call_later = call_later
        self._owns_gcs = owns_gcs
        self._latest = b""  # the state as last encoded, for every page
        self._message = b""  # ... and as a message, for every page that has every log line
        self._message_s = 0.0  # the monotonic time of both
        self._message_unix_ms = 0.0  # ... and the wall clock's
        self._log_sizes: dict[int, int] = {}  # the last list's LOG_ENTRY sizes, by id
        self._pushed_s = -math.inf
        self.host = host
        self.port = port
        self.loopback = is_loopback(host)
        if not self.loopback and token is None:
            token = secrets.token_urlsafe(18)
        if token is not None and not 8 <= len(token) <= 256:
            raise ValueError("a web token must be 8-256 characters")
        self.token = token
        self.tiles_url = tiles_url
        static = static_dir or Path(str(resources.files("webstation") / "static"))
        self._assets = load_assets(static)
        page = versioned_page(
            self._assets["index.html"].body.decode(), self._assets, self._config_json()
        )
        self._page = Asset.of(page.encode(), "text/html; charset=utf-8")
        self._sockets: set[_Socket] = set()
        self._runner: web.AppRunner | None = None
        self._deferred: _Cancellable | None = None  # a position's push, soon
        self._fallback: _Cancellable | None = None  # the push if no position comes first
        self._meta = _param_meta()
        self.app = self._make_app()

    # -- lifetime ---------------------------------------------------------------------

    async def start(self, sock: socket.socket | None = None) -> None:
        """Listen (OSError if the address is taken); on
        ``sock`` when given (a listening socket bound by the caller, see
        :func:`listening_socket`), else on the station's host and port."""
        runner = web.AppRunner(self.app, access_log=None, handle_signals=False)
        await runner.setup()
        site: web.BaseSite
        if sock is not None:
            site = web.SockSite(runner, sock)
        else:
            site = web.TCPSite(runner, self.host, self.port, reuse_address=True)
        try:
            await site.start()
        except BaseException:
            await runner.cleanup()
            raise
        self._runner = runner
        if self.port == 0:
            self.port = int(runner.addresses[0][1])
        self.gcs.listeners.append(self._on_frame)

    async def close(self) -> None:
        for timer in (self._deferred, self._fallback):
            if timer is not None:
                timer.cancel()
        self._deferred = self._fallback = None
        if self._on_frame in self.gcs.listeners:
            self.gcs.listeners.remove(self._on_frame)
        for sock in list(self._sockets):
            with contextlib.suppress(Exception):
                await sock.ws.close()
        runner, self._runner = self._runner, None
        if runner is not None:
            await runner.cleanup()
        if self._owns_gcs:
            await self.gcs.close()

    @property
    def address(self) -> str:
        """The page's address, with the token when one is needed."""
        host = f"[{self.host}]" if ":" in self.host else self.host
        if host in ("0.0.0.0", "[::]"):
            host = "127.0.0.1" if host == "0.0.0.0" else "[::1]"
        base = f"http://{host}:{self.port}/"
        return base if self.token is None else f"{base}?token={self.token}"

    @property
    def sockets(self) -> int:
        return len(self._sockets)

    # -- the app ----------------------------------------------------------------------

    def _make_app(self) -> web.Application:
        app = web.Application(client_max_size=MAX_BODY_BYTES, middlewares=[self._security])
        app.router.add_get("/", self._index)
        app.router.add_get("/ws", self._ws)
        app.router.add_get("/api/config", self._config)
        app.router.add_post("/api/command", self._command)
        app.router.add_post("/api/mission/upload", self._mission_upload)
        app.router.add_post("/api/mission/download", self._mission_download)
        app.router.add_post("/api/mission/parse", self._mission_parse)
        app.router.add_post("/api/mission/format", self._mission_format)
        app.router.add_post("/api/params/fetch", self._params_fetch)
        app.router.add_post("/api/params/set", self._params_set)
        app.router.add_post("/api/params/read", self._params_read)
        app.router.add_post("/api/logs/list", self._logs_list)
        app.router.add_post("/api/logs/download", self._logs_download)
        app.router.add_get("/static/{path:.+}", self._asset)
        return app

    @web.middleware
    async def _security(self, request: web.Request, handler: Any) -> web.StreamResponse:
        if self.loopback and not host_allowed(request.headers.get("Host"), self.port):
            return web.Response(status=421, text="wrong Host for this server\n")
        if self.token is not None:
            query = request.query.get("token")
            if request.path == "/" and query is not None:
                if not token_matches(query, self.token):
                    return self._refused_page()
                moved = web.Response(status=302, headers={"Location": "/"})
                moved.set_cookie(
                    TOKEN_COOKIE, self.token, httponly=True, samesite="Strict", path="/"
                )
                return moved
            supplied = request.cookies.get(TOKEN_COOKIE)
            auth = request.headers.get("Authorization", "")
            if auth.startswith("Bearer "):
                supplied = auth[len("Bearer ") :]
            if not token_matches(supplied, self.token):
                if request.path == "/":
                    return self._refused_page()
                return web.json_response({"error": "token required"}, status=401)
        acts = request.method not in ("GET", "HEAD") or request.path == "/ws"
        if acts and not origin_allowed(request.headers.get("Origin"), request.headers.get("Host")):
            return web.json_response({"error": "cross-origin request refused"}, status=403)
        response: web.StreamResponse = await handler(request)
        if not response.prepared:
            self._harden(response)
        return response

    def _harden(self, response: web.StreamResponse) -> None:
        tiles = ""
        if self.tiles_url:
            scheme_host = "/".join(self.tiles_url.split("/")[:3])
            tiles = " " + scheme_host.replace("{s}.", "*.")
        response.headers["Content-Security-Policy"] = (
            "default-src 'self'; script-src 'self'; style-src 'self' 'unsafe-inline'; "
            f"img-src 'self' data: blob:{tiles}; connect-src 'self'; frame-ancestors 'none'"
        )
        response.headers["X-Frame-Options"] = "DENY"
        response.headers["X-Content-Type-Options"] = "nosniff"
        response.headers["Referrer-Policy"] = "no-referrer"
        response.headers.setdefault("Cache-Control", "no-store")

    def _refused_page(self) -> web.Response:
        return web.Response(
            status=401,
            content_type="text/html",
            text="<!doctype html><title>Token required</title><h1>Token required</h1>"
            "<p>Open the address <code>rover web</code> printed, with its "
            "<code>?token=</code>.</p>\n",
        )

    async def _index(self, request: web.Request) -> web.StreamResponse:
        return asset_response(request, self._page, REVALIDATE)

    async def _asset(self, request: web.Request) -> web.StreamResponse:
        asset = self._assets.get(request.match_info["path"])
        if asset is None:
            raise web.HTTPNotFound()
        kept = request.query.get("v") == asset.version
        return asset_response(request, asset, IMMUTABLE if kept else REVALIDATE)

    def _config_json(self) -> dict[str, Any]:
        return {
            "modes": [[number, name] for number, name in MODE_CHOICES],
            "tiles_url": self.tiles_url,
            "tiles_attribution": _TILES_ATTRIBUTION,
            "link": str(self.gcs.url),
            "state_period_s": STATE_PERIOD_S,
            "system_id": self.gcs.system_id,
        }

    async def _config(self, request: web.Request) -> web.Response:
        return web.json_response(self._config_json())

    # -- the WebSocket ----------------------------------------------------------------

    async def _ws(self, request: web.Request) -> web.StreamResponse:
        if len(self._sockets) >= MAX_SOCKETS:
            return web.json_response({"error": "too many pages open"}, status=503)
        ws = web.WebSocketResponse(
            max_msg_size=MAX_WS_MESSAGE_BYTES, heartbeat=10.0, compress=False
        )
        await ws.prepare(request)
        sock = _Socket(ws)
        self._sockets.add(sock)
        self.gcs.watch(True)
        sender = asyncio.get_running_loop().create_task(self._send_loop(sock))
        now = self.gcs.now()
        self._encode(now)  # fresh: with no page open, nothing was encoded
        sock.pending.set()  # the first state at once, not at the next push
        if self._fallback is None:
            self._arm_fallback()
        try:
            async for message in ws:
                if message.type == WSMsgType.ERROR:
                    break  # the page sends nothing the server acts on
        finally:
            self._sockets.discard(sock)
            self.gcs.watch(False)
            if not self._sockets and self._fallback is not None:
                self._fallback.cancel()
                self._fallback = None
            sender.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await sender
        return ws

    async def _send_loop(self, sock: _Socket) -> None:
        try:
            while not sock.ws.closed:
                await sock.pending.wait()
                sock.pending.clear()
                data = self._message
                texts = self.gcs.view.texts_after(sock.last_text_id)
                if texts:  # lines this page has not had: a message of its own
                    sock.last_text_id = texts[-1]["id"]
                    data = state_message(
                        self._latest, texts, self._message_s, self._message_unix_ms
                    )
                await asyncio.wait_for(sock.ws.send_frame(data, WSMsgType.TEXT), SEND_TIMEOUT_S)
                sock.sent += 1
        except (TimeoutError, ConnectionError, RuntimeError):
            with contextlib.suppress(Exception):
                await sock.ws.close()

    def _encode(self, now: float) -> None:
        """The state at ``now`` encoded once, and as the message every page that has
        had every log line is sent (the same bytes for each)."""
        self._latest = orjson.dumps(self.gcs.view.snapshot(now))
        self._message_s, self._message_unix_ms = now, time.time() * 1000
        self._message = state_message(self._latest, [], now, self._message_unix_ms)

    def push(self, now: float) -> None:
        """Encode the state once and hand it to every page (a page still sending the
        last one gets this one next, the last one skipped)."""
        self._encode(now)
        self._pushed_s = now
        for sock in self._sockets:
            if sock.pending.is_set():
                sock.skipped += 1
            sock.pending.set()
        self._arm_fallback()

    def _arm_fallback(self) -> None:
        """The next push ``FALLBACK_S`` from now unless a position's comes first
        (each push moves it on: no wake-up while positions keep coming)."""
        if self._fallback is not None:
            self._fallback.cancel()
        call_later = self._call_later or asyncio.get_running_loop().call_later
        self._fallback = call_later(FALLBACK_S, self._push_fallback)

    def _push_fallback(self) -> None:
        self._fallback = None
        if self._sockets:
            self.push(self.gcs.now())

    def _on_frame(self, frame: Frame) -> None:
        """A new position goes out at once, or, within ``MIN_PUSH_S`` of the last push
        (the broadcast's, say), as soon as that has passed: the page's lag is the
        link's, not the broadcast period's, and the pushes at most 1 / ``MIN_PUSH_S``
        a second."""
        if isinstance(frame.message, GlobalPositionInt) and self._sockets:
            now = self.gcs.now()
            wait_s = self._pushed_s + MIN_PUSH_S - now
            if wait_s <= 0:
                self.push(now)
            elif self._deferred is None:
                call_later = self._call_later or asyncio.get_running_loop().call_later
                self._deferred = call_later(wait_s, self._push_deferred)

    def _push_deferred(self) -> None:
        self._deferred = None
        if self._sockets:
            self.push(self.gcs.now())

    # -- actions ----------------------------------------------------------------------

    async def _body(self, request: web.Request) -> dict[str, Any]:
        try:
            body = await request.json()
        except (ValueError, UnicodeDecodeError):
            raise web.HTTPBadRequest(text='{"error":"the body must be JSON"}') from None
        if not isinstance(body, dict):
            raise web.HTTPBadRequest(text='{"error":"the body must be a JSON object"}')
        return body

    @staticmethod
    def _fail(text: str, status: int = 400) -> web.Response:
        return web.json_response({"ok": False, "error": text}, status=status)

    async def _command(self, request: web.Request) -> web.Response:
        body = await self._body(request)
        action = body.get("action")
        try:
            op = await self._run_action(action, body)
        except NoVehicleError as error:
            return self._fail(str(error), 409)
        except (ValueError, TypeError) as error:
            return self._fail(str(error))
        if op.error is not None:
            return web.json_response({"ok": False, "error": op.error, "result": op.result})
        return web.json_response({"ok": True, "result": op.result})

    async def _run_action(self, action: Any, body: dict[str, Any]) -> Any:
        gcs = self.gcs
        if action == "arm":
            return await gcs.command(_ARM_DISARM, 1.0)
        if action == "disarm":
            force = _FORCE if body.get("force") is True else 0.0
            return await gcs.command(_ARM_DISARM, 0.0, force)
        if action == "mode":
            mode = body.get("mode")
            if not isinstance(mode, int) or isinstance(mode, bool) or not 0 <= mode <= 255:
                raise ValueError(f"mode must be a mode number, not {mode!r}")
            return await gcs.command(_DO_SET_MODE, _CUSTOM_MODE_ENABLED, float(mode))
        if action == "hold":
            return await gcs.command(_DO_SET_MODE, _CUSTOM_MODE_ENABLED, float(_HOLD))
        if action == "rtl":
            return await gcs.command(_DO_SET_MODE, _CUSTOM_MODE_ENABLED, float(_RTL))
        if action == "start":
            return await gcs.command(_MISSION_START, 0.0, 0.0)
        if action == "goto":
            lat, lon = body.get("lat"), body.get("lon")
            if not all(isinstance(v, int | float) and math.isfinite(v) for v in (lat, lon)):
                raise ValueError("goto needs a finite lat and lon")
            assert isinstance(lat, int | float) and isinstance(lon, int | float)
            if not (abs(lat) <= 90 and abs(lon) <= 180):
                raise ValueError("goto: lat/lon out of range")
            return await gcs.command_int(
                _DO_REPOSITION,
                frame=_FRAME_GLOBAL_RELATIVE_ALT_INT,
                params=(-1.0, _REPOSITION_CHANGE_MODE, 0.0, math.nan),
                x=round(lat * 1e7),
                y=round(lon * 1e7),
                z=0.0,
            )
        raise ValueError(f"unknown action {action!r}")

    @staticmethod
    def _plan_type(body: dict[str, Any]) -> int:
        plan = body.get("plan", 0)
        if plan not in PLAN_NAMES or isinstance(plan, bool):
            raise ValueError(f"plan must be 0 (mission), 1 (fence) or 2 (rally), not {plan!r}")
        return int(plan)

    async def _mission_upload(self, request: web.Request) -> web.Response:
        body = await self._body(request)
        try:
            plan = self._plan_type(body)
            rows: Any = body.get("rows")
            if plan == 0:
                mission = mission_from_editor(rows, self.gcs.view.home())
            else:
                mission = plan_from_editor(rows, plan)
            transfer = await self.gcs.upload(mission, plan)
        except (EditorError, ValueError) as error:
            return self._fail(str(error))
        except NoVehicleError as error:
            return self._fail(str(error), 409)
        except BusyError as error:
            return self._fail(str(error), 409)
        if transfer.error is not None:
            return web.json_response({"ok": False, "error": transfer.error})
        return web.json_response({"ok": True, "items": len(mission)})

    async def _mission_download(self, request: web.Request) -> web.Response:
        body = await self._body(request)
        try:
            plan = self._plan_type(body)
            transfer = await self.gcs.download(plan)
        except ValueError as error:
            return self._fail(str(error))
        except (NoVehicleError, BusyError) as error:
            return self._fail(str(error), 409)
        if transfer.result is None:
            return web.json_response({"ok": False, "error": transfer.error})
        if plan == 0:
            return web.json_response({"ok": True, **editor_from_mission(transfer.result)})
        return web.json_response({"ok": True, **editor_from_plan(transfer.result, plan)})

    async def _mission_parse(self, request: web.Request) -> web.Response:
        body = await self._body(request)
        name, text = body.get("name"), body.get("text")
        if not isinstance(name, str) or not isinstance(text, str):
            return self._fail("parse needs a file name and its text")
        name = Path(name).name[:128] or "mission"
        try:
            if name.lower().endswith(".plan") or text.lstrip().startswith("{"):
                mission = parse_plan(text, name)
            else:
                mission = parse_wpl(text, name)
        except MissionFileError as error:
            return self._fail(str(error))
        return web.json_response({"ok": True, **editor_from_mission(mission)})

    async def _mission_format(self, request: web.Request) -> web.Response:
        body = await self._body(request)
        kind = body.get("format")
        if kind not in ("plan", "waypoints"):
            return self._fail("format must be plan or waypoints")
        try:
            mission = mission_from_editor(body.get("rows"), self.gcs.view.home())  # type: ignore[arg-type]
        except EditorError as error:
            return self._fail(str(error))
        text = format_plan(mission) if kind == "plan" else format_wpl(mission)
        return web.json_response({"ok": True, "text": text, "name": f"mission.{kind}"})

    # -- logs -------------------------------------------------------------------------

    async def _logs_list(self, request: web.Request) -> web.Response:
        try:
            lister = await self.gcs.log_list()
        except (NoVehicleError, BusyError) as error:
            return self._fail(str(error), 409)
        if lister.error is not None:
            return web.json_response({"ok": False, "error": lister.error})
        self._log_sizes = {e.id: e.size for e in lister.entries.values()}
        logs = [
            {"id": e.id, "size": e.size, "time_utc": e.time_utc}
            for e in sorted(lister.entries.values(), key=lambda e: e.id)
        ]
        return web.json_response({"ok": True, "logs": logs})

    async def _logs_download(self, request: web.Request) -> web.StreamResponse:
        body = await self._body(request)
        log_id = body.get("id")
        if not isinstance(log_id, int) or isinstance(log_id, bool):
            return self._fail("download needs a log id")
        size = self._log_sizes.get(log_id)
        if size is None:
            return self._fail(f"log {log_id} is not in the list: list the logs first")
        try:
            fetcher = await self.gcs.log_fetch(log_id, size)
        except (NoVehicleError, BusyError) as error:
            return self._fail(str(error), 409)
        except ValueError as error:
            return self._fail(str(error))
        if fetcher.error is not None:
            return web.json_response({"ok": False, "error": fetcher.error})
        return web.Response(
            body=fetcher.data,
            content_type="application/octet-stream",
            headers={"Content-Disposition": f'attachment; filename="log-{log_id}.bin"'},
        )

    # -- parameters -------------------------------------------------------------------

    def _params_json(self) -> dict[str, Any]:
        client = self.gcs.params
        params = client.params if client is not None else {}
        names = set(params)
        ours = bool(names) and names == set(self._meta)
        rows = []
        for param in sorted(params.values(), key=lambda p: p.name):
            row: dict[str, Any] = {
                "name": param.name,
                "value": _json_number(param.value),
                "type": PARAM_TYPE_NAMES.get(param.type, str(param.type)),
                "index": param.index,
            }
            spec = self._meta.get(param.name) if ours else None
            if spec is not None:
                row.update(_spec_json(spec))
            rows.append(row)
        count = client.count if client is not None else None
        return {"params": rows, "count": count, "metadata": "rover" if ours else None}

    async def _params_fetch(self, request: web.Request) -> web.Response:
        try:
            op = await self.gcs.param_fetch()
        except NoVehicleError as error:
            return self._fail(str(error), 409)
        return web.json_response({"ok": op.error is None, "error": op.error, **self._params_json()})

    async def _params_set(self, request: web.Request) -> web.Response:
        body = await self._body(request)
        name, value = body.get("name"), body.get("value")
        if (
            not isinstance(name, str)
            or isinstance(value, bool)
            or not isinstance(value, int | float)
        ):
            return self._fail("set needs a name and a number")
        try:
            op = await self.gcs.param_set(name, float(value))
        except NoVehicleError as error:
            return self._fail(str(error), 409)
        except ValueError as error:
            return self._fail(str(error))
        reason = op.error
        return web.json_response(
            {"ok": op.error is None, "error": reason, "name": name, "value": op.value}
        )

    async def _params_read(self, request: web.Request) -> web.Response:
        body = await self._body(request)
        name = body.get("name")
        if not isinstance(name, str):
            return self._fail("read needs a name")
        try:
            op = await self.gcs.param_read(name)
        except NoVehicleError as error:
            return self._fail(str(error), 409)
        except ValueError as error:
            return self._fail(str(error))
        return web.json_response(
            {"ok": op.error is None, "error": op.error, "name": name, "value": op.value}
        )


async def serve(
    url: LinkUrl,
    *,
    host: str = DEFAULT_LISTEN[0],
    port: int = DEFAULT_LISTEN[1],
    token: str | None = None,
    signing: Signing | None = None,
    system_id: int = 255,
    tiles_url: str | None = DEFAULT_TILES,
) -> WebStation:
    """Start a ground station on ``url`` and its web server in the running loop: one call.

    ``await station.close()`` stops both. OSError if the link or the address cannot be
    opened (nothing is left running then).
    """
    gcs = GroundStation(url, system_id=system_id, signing=signing)
    await gcs.start()
    station = WebStation(gcs, host=host, port=port, token=token, tiles_url=tiles_url, owns_gcs=True)
    try:
        await station.start()
    except BaseException:
        await gcs.close()
        raise
    return station
