"""``rover web URL``: a web ground station for the vehicle at URL, served to browsers.

:func:`run` checks the arguments, starts :mod:`webstation` on the link URL, prints the
page's address and ``ready``, and runs until Ctrl-C or ``--duration``.
:func:`add_web_arguments` and :func:`start_embedded` give ``rover sitl`` and ``rover
run`` the same station, on a UDP link of their own.

See docs/web.md.
"""

from __future__ import annotations

import argparse
import math
import os
import re
import sys
from typing import TYPE_CHECKING

from rover.errors import UsageError
from rover.options import GCS_SYSTEM, OPTIONS

if TYPE_CHECKING:  # the links and signing: imported when the command runs
    from mavlink_bridge.links.links import LinkHub, LinkUrl
    from mavlink_bridge.wire.signing import Signing
    from webstation.server import WebStation

__all__ = [
    "DEFAULT_LISTEN",
    "add_web_arguments",
    "check_web_arguments",
    "parse_listen",
    "register",
    "run",
    "start_embedded",
]

DEFAULT_LISTEN = "127.0.0.1:8080"
_OFFLINE = "none"


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "web",
        help="web ground station for a vehicle (map, mission editor, actions, parameters)",
        description="Serve a web ground station for the MAVLink vehicle at URL: a map, "
        "the mission editor, arm/mode/HOLD actions, live status and parameters, in any "
        "browser. On a loopback address no login; on any other a token is required.",
    )
    p.add_argument("url", metavar="URL", help="the vehicle's link, e.g. tcp:127.0.0.1:5760")
    p.add_argument(
        "--listen",
        default=DEFAULT_LISTEN,
        metavar="ADDR:PORT",
        help=f"where the page is served (default {DEFAULT_LISTEN}; port 0: any free one)",
    )
    p.add_argument(
        "--web-token",
        metavar="TOKEN",
        help="the token browsers must present off loopback (default: a new random one, "
        "printed at start)",
    )
    p.add_argument(
        "--signing-key",
        metavar="KEY",
        help="sign every MAVLink frame and refuse unsigned ones: 64 hex digits or a "
        "passphrase, as `rover sitl --signing-key`",
    )
    p.add_argument(
        "--source-system",
        type=int,
        default=GCS_SYSTEM,
        metavar="N",
        help=f"our MAVLink system id (default {GCS_SYSTEM}, as QGroundControl)",
    )
    p.add_argument("--sysid", type=int, metavar="N", help="the vehicle to serve (default: first)")
    _add_tiles_argument(p, "--web-tiles", "--tiles")
    p.add_argument(
        "--duration", type=float, metavar="S", help="stop after S seconds (default: run on)"
    )
    p.set_defaults(func=run)


def parse_listen(text: str, option: str = "--listen") -> tuple[str, int]:
    """``ADDR:PORT`` (``[v6]:PORT`` for IPv6) as (host, port); UsageError if malformed."""
    host, sep, port_text = text.rpartition(":")
    if not sep or not host or not port_text.isdigit():
        raise UsageError(f"{option} must be ADDR:PORT, not {text!r}")
    port = int(port_text)
    if not 0 <= port <= 65535:
        raise UsageError(f"{option} port must be 0-65535, not {port}")
    return host.strip("[]"), port


_TILE_HOST = re.compile(r"(\{s\}\.)?[A-Za-z0-9.-]+(:[0-9]{1,5})?")
_TILE_PATH = re.compile(r"[A-Za-z0-9._~/{}@=&%+,-]*")


def _add_tiles_argument(p: argparse.ArgumentParser, *names: str) -> None:
    p.add_argument(
        *names,
        dest="web_tiles",
        metavar="URL|none",
        help="the map's tiles: an http(s) URL template with {z}, {x} and {y} ({s}. before "
        "the host for subdomains a-c), or 'none' for the plain metric grid only, no tile "
        "asked for (default: OpenStreetMap's, when the browser can reach it)",
    )


def parse_tiles(text: str | None) -> str | None:
    """``--web-tiles`` as the station's tile URL (None: the grid only); UsageError if it
    is not an http(s) template with {z}, {x} and {y} (it goes into the page's policy)."""
    from webstation import DEFAULT_TILES

    if text is None:
        return DEFAULT_TILES
    if text == _OFFLINE:
        return None
    scheme, sep, rest = text.partition("://")
    host, _, path = rest.partition("/")
    if scheme not in ("http", "https") or not sep or not _TILE_HOST.fullmatch(host):
        raise UsageError(
            f"--web-tiles must be an http(s)://HOST/... template or none, not {text!r}"
        )
    missing = [part for part in ("{z}", "{x}", "{y}") if part not in path]
    if missing or not _TILE_PATH.fullmatch(path):
        what = f"lacks {', '.join(missing)}" if missing else "has characters a URL path cannot"
        raise UsageError(f"--web-tiles {text!r} {what}")
    return text


def _check_token(token: str | None) -> None:
    if token is not None and not 8 <= len(token) <= 256:
        raise UsageError("--web-token must be 8-256 characters")


# -- the station inside `rover sitl` and `rover run` ------------------------------------


def add_web_arguments(p: argparse.ArgumentParser) -> None:
    """``--web ADDR:PORT``, ``--no-web`` and ``--web-token`` (``rover sitl``, ``rover run``)."""
    where = p.add_mutually_exclusive_group()
    where.add_argument(
        "--web",
        metavar="ADDR:PORT",
        help=f"serve the web ground station there (default {DEFAULT_LISTEN}; port 0: any "
        "free one; off loopback a token is required, see `rover web`)",
    )
    where.add_argument("--no-web", action="store_true", help="do not serve the web ground station")
    p.add_argument(
        "--web-token",
        metavar="TOKEN",
        help="the token browsers must present when --web is off loopback (default: a new "
        "random one, printed at start)",
    )
    _add_tiles_argument(p, "--web-tiles")


def check_web_arguments(args: argparse.Namespace) -> None:
    """What argparse cannot check of the web options, before anything is opened."""
    if args.no_web and args.web_token is not None:
        raise UsageError("--web-token has no page to guard with --no-web")
    if args.no_web and args.web_tiles is not None:
        raise UsageError("--web-tiles has no page to draw with --no-web")
    if args.web is not None:
        parse_listen(args.web, "--web")
    _check_token(args.web_token)
    parse_tiles(args.web_tiles)


async def start_embedded(
    hub: LinkHub, args: argparse.Namespace, signing: Signing | None
) -> tuple[WebStation | None, list[str]]:
    """The web station of ``rover sitl`` / ``rover run``, on a link of its own of ``hub``
    (the vehicle's links), and the lines to print; (None, lines) when it is left out or
    its default address is taken. OSError (with the address) when the address asked for
    with ``--web`` cannot be listened on."""
    if args.no_web:
        return None, []
    from mavlink_bridge.links.links import parse_url
    from mavlink_bridge.wire.signing import Signing
    from webstation.gcs import GroundStation
    from webstation.server import WebStation, listening_socket

    asked = args.web is not None
    host, port = parse_listen(args.web if asked else DEFAULT_LISTEN, "--web")
    try:  # the page's address first: nothing else is opened if it is taken
        sock = listening_socket(host, port)
    except OSError as error:
        reason = os.strerror(error.errno) if error.errno else str(error)
        if asked:
            raise OSError(f"--web {args.web}: cannot listen: {reason}") from error
        return None, [
            f"web:   not served: {host}:{port}: {reason} (--web ADDR:PORT to serve it "
            "elsewhere, --no-web to leave it out)"
        ]
    # Our own signing state on the vehicle's key: the station is a ground station.
    own = Signing(signing.key, signing.timestamp) if signing is not None else None
    try:
        # UDP: what the vehicle sends in one turn of its loop goes in one datagram.
        name = await hub.open(parse_url("udpin:127.0.0.1:0?max_clients=1"))
        url = parse_url(f"udpout:127.0.0.1:{hub.local_address(name)[1]}")
        gcs = GroundStation(url, signing=own)
        await gcs.start()
    except BaseException:
        sock.close()
        raise
    station = WebStation(
        gcs,
        host=host,
        port=port,
        token=args.web_token,
        tiles_url=parse_tiles(args.web_tiles),
        owns_gcs=True,
    )
    try:
        await station.start(sock)
    except BaseException:
        sock.close()
        await gcs.close()
        raise
    lines = [f"web:   {station.address}  (open it in a browser)"]
    if station.token is not None:
        lines.append(f"web token: {station.token} (required: {host} is not a loopback address)")
    return station, lines


def run(args: argparse.Namespace) -> int:
    from mavlink_bridge.links.links import parse_url

    try:
        url = parse_url(args.url)
    except ValueError as error:
        raise UsageError(str(error)) from None
    host, port = parse_listen(args.listen)
    token: str | None = args.web_token
    _check_token(token)
    source: int = args.source_system
    if not 1 <= source <= 255:
        raise UsageError(f"--source-system must be 1…255, not {source}")
    sysid: int | None = args.sysid
    if sysid is not None and not 1 <= sysid <= 254:
        raise UsageError(f"--sysid must be 1…254, not {sysid}")
    duration_s: float | None = args.duration
    if duration_s is not None and not (
        math.isfinite(duration_s) and OPTIONS["--duration"].admits(duration_s)
    ):
        raise UsageError(f"--duration must be a positive number of seconds, not {duration_s}")
    signing: Signing | None = None
    if args.signing_key is not None:
        from mavlink_bridge.wire.signing import Signing, SigningError, is_off, key_from_text

        try:
            key = key_from_text(args.signing_key)
        except SigningError as error:
            raise UsageError(str(error)) from None
        signing = None if is_off(key) else Signing(key)
    import asyncio

    try:
        return asyncio.run(
            _serve(
                url,
                host,
                port,
                token=token,
                signing=signing,
                source=source,
                sysid=sysid,
                tiles_url=parse_tiles(args.web_tiles),
                duration_s=duration_s,
            )
        )
    except KeyboardInterrupt:
        return 0


async def _serve(
    url: LinkUrl,
    host: str,
    port: int,
    *,
    token: str | None,
    signing: Signing | None,
    source: int,
    sysid: int | None,
    tiles_url: str | None,
    duration_s: float | None,
) -> int:
    import asyncio

    from webstation.gcs import GroundStation
    from webstation.server import WebStation

    gcs = GroundStation(url, system_id=source, sysid=sysid, signing=signing)
    try:
        await gcs.start()
    except OSError as error:
        print(f"rover web: error: {error}", file=sys.stderr)
        return 1
    station = WebStation(gcs, host=host, port=port, token=token, tiles_url=tiles_url, owns_gcs=True)
    try:
        await station.start()
    except OSError as error:
        await gcs.close()
        print(f"rover web: error: cannot listen on {host}:{port}: {error}", file=sys.stderr)
        return 1
    try:
        print(f"vehicle link: {url}")
        print(f"web: {station.address}")
        if station.token is not None:
            print(f"web token: {station.token} (required: {host} is not a loopback address)")
        print("ready", flush=True)
        if duration_s is None:
            await asyncio.Event().wait()
        else:
            await asyncio.sleep(duration_s)
    finally:
        await station.close()
    return 0
