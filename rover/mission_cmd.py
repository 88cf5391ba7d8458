"""``rover mission upload|download|show``: move a mission file to or from a vehicle over
MAVLink, or print one.

:func:`run_upload`, :func:`run_download` and :func:`run_show`; every usage error is
found before a link opens (exit 2), a failed transfer is one line (exit 1). The command
is in docs/mavlink.md (scripting); how it checks and runs is in docs/architecture.md
(``rover mission``).
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Coroutine
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from mavlink_bridge.node.state_dir import PLAN_NAMES
from rover.errors import UsageError
from rover.options import GCS_SYSTEM, OPTIONS

# The mission files, the link and the transfers are imported by the functions that use
# them: the help and a bad URL need none of them.
if TYPE_CHECKING:
    from autopilot.mission import Mission, MissionItem
    from mavlink_bridge.links.links import LinkUrl
    from rover.client_shell import ClientShell, VehicleId

__all__ = [
    "DEFAULT_TIMEOUT_S",
    "Connection",
    "DownloadJob",
    "UploadJob",
    "download",
    "prepare_download",
    "prepare_upload",
    "register",
    "show_lines",
    "upload",
]

#: Seconds to wait for the vehicle's first heartbeat.
DEFAULT_TIMEOUT_S = 5.0
_TYPES = {name: number for number, name in PLAN_NAMES.items()}


@dataclass(frozen=True, slots=True, kw_only=True)
class Connection:
    """Where to find the vehicle and what to move, checked."""

    url: LinkUrl
    mission_type: int
    target_system: int | None
    source_system: int
    timeout_s: float

    @property
    def type_name(self) -> str:
        return PLAN_NAMES[self.mission_type]


@dataclass(frozen=True, slots=True, kw_only=True)
class UploadJob:
    connection: Connection
    path: Path
    mission: Mission


@dataclass(frozen=True, slots=True, kw_only=True)
class DownloadJob:
    connection: Connection
    out: Path


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "mission",
        help="upload or download a mission, fence or rally plan over MAVLink",
        description="Upload a mission file to a vehicle, or download one from it.",
    )
    actions = p.add_subparsers(dest="action", required=True, metavar="ACTION")

    up = actions.add_parser("upload", help="send FILE (.plan or .waypoints) to the vehicle")
    up.add_argument("file", type=Path, metavar="FILE", help="a .plan or .waypoints file")
    up.add_argument("--to", required=True, metavar="URL", help="link, e.g. udpout:HOST:14550")
    up.add_argument(
        "--clear",
        action="store_true",
        help="FILE has no items (a WPL header alone): clear the vehicle's plan of --type; "
        "without it a file of no items is refused, as it would clear the plan",
    )
    _common_options(up)
    up.set_defaults(func=run_upload)

    down = actions.add_parser("download", help="fetch the vehicle's plan into FILE")
    down.add_argument("--from", dest="from_", required=True, metavar="URL", help="link URL")
    down.add_argument(
        "--out", required=True, type=Path, metavar="FILE", help="a .plan or .waypoints file"
    )
    _common_options(down)
    down.set_defaults(func=run_download)

    show = actions.add_parser(
        "show", help="print FILE's items as a table (fence and rally too); no vehicle needed"
    )
    show.add_argument("file", type=Path, metavar="FILE", help="a .plan or .waypoints file")
    show.set_defaults(func=run_show)


def _common_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--type", choices=tuple(_TYPES), default="mission", help="plan type (default: mission)"
    )
    p.add_argument(
        "--target-system", type=int, metavar="N", help="the vehicle's system id (default: first)"
    )
    p.add_argument(
        "--timeout",
        type=float,
        default=DEFAULT_TIMEOUT_S,
        metavar="S",
        help=f"seconds to wait for the vehicle's heartbeat (default: {DEFAULT_TIMEOUT_S:g})",
    )
    p.add_argument(
        "--source-system",
        type=int,
        default=GCS_SYSTEM,
        metavar="N",
        help=f"our system id (default: {GCS_SYSTEM}, as QGroundControl)",
    )


# ---------------------------------------------------------------------------------------
# Checking the arguments (no link is opened before this has passed)


def _connection(args: argparse.Namespace, url_text: str) -> Connection:
    from mavlink_bridge.links.links import parse_url

    try:
        url = parse_url(url_text)
    except ValueError as error:
        raise UsageError(str(error)) from None
    target: int | None = args.target_system
    if target is not None and not 1 <= target <= 254:
        raise UsageError(f"--target-system must be 1…254, not {target}")
    source: int = args.source_system
    if not 1 <= source <= 255:
        raise UsageError(f"--source-system must be 1…255, not {source}")
    timeout_s: float = args.timeout
    if not (math.isfinite(timeout_s) and OPTIONS["--timeout"].admits(timeout_s)):
        raise UsageError(
            f"--timeout must be a positive number of seconds, not {timeout_s} "
            f"(at most {OPTIONS['--timeout'].high:.0f})"
        )
    return Connection(
        url=url,
        mission_type=_TYPES[args.type],
        target_system=target,
        source_system=source,
        timeout_s=timeout_s,
    )


def _known_suffix(path: Path) -> str:
    """``path``'s suffix, lower case; UsageError when it is no mission file's."""
    from autopilot.mission_files import PLAN_SUFFIXES, WPL_SUFFIXES

    suffix = path.suffix.lower()
    if suffix not in PLAN_SUFFIXES | WPL_SUFFIXES:
        known = ", ".join(sorted(PLAN_SUFFIXES | WPL_SUFFIXES))
        raise UsageError(f"{path}: unknown mission file extension {suffix!r} (use {known})")
    return suffix


def _check_suffix(path: Path, connection: Connection) -> None:
    from autopilot.mission_files import PLAN_SUFFIXES

    if _known_suffix(path) in PLAN_SUFFIXES and connection.mission_type != 0:
        raise UsageError(
            f"{path}: a .plan file's geofence and rally points are not supported; "
            f"use a .waypoints file with --type {connection.type_name}"
        )


def prepare_upload(args: argparse.Namespace) -> UploadJob:
    """The checked upload, with the file read; UsageError naming the file and line."""
    from autopilot.mission_files import MissionFileError, read_mission_file

    connection = _connection(args, args.to)
    path: Path = args.file
    _check_suffix(path, connection)
    try:
        mission = read_mission_file(path)
    except MissionFileError as error:
        raise UsageError(str(error)) from None
    clear: bool = getattr(args, "clear", False)
    # An upload of 0 items clears the vehicle's plan: only when asked for in so many words.
    if len(mission) == 0 and not clear:
        raise UsageError(
            f"{path}: no items; uploading it would clear the vehicle's {connection.type_name} "
            "(add --clear to do that)"
        )
    if len(mission) and clear:
        raise UsageError(f"{path}: --clear uploads no items, but the file has {len(mission)}")
    return UploadJob(connection=connection, path=path, mission=mission)


def prepare_download(args: argparse.Namespace) -> DownloadJob:
    """The checked download; UsageError for a bad URL or output file name."""
    connection = _connection(args, args.from_)
    out: Path = args.out
    _check_suffix(out, connection)
    if out.is_dir():
        raise UsageError(f"{out}: is a directory")
    if not out.parent.is_dir():
        raise UsageError(f"{out}: no directory {out.parent}")
    return DownloadJob(connection=connection, out=out)


# ---------------------------------------------------------------------------------------
# Running


def run_upload(args: argparse.Namespace) -> int:
    job = prepare_upload(args)
    return _run(upload(job), "upload")


def run_download(args: argparse.Namespace) -> int:
    job = prepare_download(args)
    return _run(download(job), "download")


def _run(transfer: Coroutine[object, object, int], action: str) -> int:
    import asyncio

    try:
        result: int = asyncio.run(transfer)
    except KeyboardInterrupt:
        _fail(action, "interrupted")
        return 130
    return result


def _fail(action: str, text: str) -> int:
    print(f"rover mission {action}: error: {text}", file=sys.stderr)
    return 1


async def _find_vehicle(shell: ClientShell, connection: Connection) -> VehicleId | None:
    return await shell.wait_for_vehicle(connection.target_system, connection.timeout_s)


def _no_vehicle(connection: Connection) -> str:
    which = (
        "a vehicle"
        if connection.target_system is None
        else f"vehicle system {connection.target_system}"
    )
    return f"no heartbeat from {which} on {connection.url} within {connection.timeout_s:g} s"


async def upload(job: UploadJob) -> int:
    """Upload ``job.mission``; print the outcome; the exit code."""
    from mavlink_bridge.clients.mission_client import MissionUploader
    from rover.client_shell import ClientShell

    connection = job.connection
    try:
        async with ClientShell(connection.url, source_system=connection.source_system) as shell:
            vehicle = await _find_vehicle(shell, connection)
            if vehicle is None:
                return _fail("upload", _no_vehicle(connection))
            uploader = MissionUploader(
                job.mission,
                connection.mission_type,
                vehicle.system,
                vehicle.component,
                shell.now(),
                system_id=shell.source_system,
                component_id=shell.source_component,
                link=vehicle.channel,
            )
            await shell.run(uploader, until=lambda: uploader.done)
    except OSError as error:
        return _fail("upload", str(error))
    if uploader.error is not None:
        return _fail("upload", f"system {vehicle.system}: {uploader.error}")
    count = len(job.mission)
    if count == 0:
        print(f"Cleared the {connection.type_name} of system {vehicle.system}")
        return 0
    noun = "item" if count == 1 else "items"
    print(f"Uploaded {count} {noun} to system {vehicle.system} ({connection.type_name})")
    return 0


async def download(job: DownloadJob) -> int:
    """Download into ``job.out`` (written atomically); print the outcome; the exit code."""
    from autopilot.mission_files import MissionFileError, write_mission_file
    from mavlink_bridge.clients.mission_client import MissionDownloader
    from rover.client_shell import ClientShell

    connection = job.connection
    try:
        async with ClientShell(connection.url, source_system=connection.source_system) as shell:
            vehicle = await _find_vehicle(shell, connection)
            if vehicle is None:
                return _fail("download", _no_vehicle(connection))
            downloader = MissionDownloader(
                connection.mission_type,
                vehicle.system,
                vehicle.component,
                shell.now(),
                system_id=shell.source_system,
                component_id=shell.source_component,
                link=vehicle.channel,
            )
            await shell.run(downloader, until=lambda: downloader.done)
    except OSError as error:
        return _fail("download", str(error))
    mission = downloader.result
    if mission is None:
        return _fail("download", f"system {vehicle.system}: {downloader.error}")
    try:
        write_mission_file(job.out, mission)
    except MissionFileError as error:
        return _fail("download", str(error))
    count = len(mission)
    noun = "item" if count == 1 else "items"
    print(
        f"Downloaded {count} {noun} from system {vehicle.system} "
        f"({connection.type_name}) to {job.out}"
    )
    return 0


# ---------------------------------------------------------------------------------------
# Showing a file (no vehicle)

_COLUMNS = (
    *("#", "command", "frame", "param1", "param2", "param3", "param4"),
    *("lat/x", "lon/y", "alt/z"),
)
_LEFT = (1, 2)  # the names; numbers are right-aligned


def run_show(args: argparse.Namespace) -> int:
    from autopilot.mission_files import MissionFileError, read_mission_file

    path: Path = args.file
    _known_suffix(path)
    try:
        mission = read_mission_file(path)
    except MissionFileError as error:
        raise UsageError(str(error)) from None
    text = _plan_text(path)
    if text is None:  # a WPL file says nothing of its type: its items show what it holds
        sections = [(path.name, mission.items)]
    else:
        fence, rally = plan_fence_and_rally(text, str(path))
        sections = [("mission", mission.items), ("fence", fence), ("rally", rally)]
    print("\n".join(show_lines(sections)))
    return 0


def _plan_text(path: Path) -> str | None:
    """The file's text when it is a plan (JSON), else None; read_mission_file has
    already accepted it, so it is a regular UTF-8 file of a mission's size."""
    from autopilot.files import read_bytes

    text = read_bytes(path, "mission").removeprefix(b"\xef\xbb\xbf").decode("utf-8")
    return text if text.lstrip().startswith("{") else None


def show_lines(sections: list[tuple[str, tuple[MissionItem, ...]]]) -> list[str]:
    """The lines of ``rover mission show``: per section a title, then one row per item."""
    lines: list[str] = []
    for name, items in sections:
        if lines:
            lines.append("")
        noun = "item" if len(items) == 1 else "items"
        lines.append(f"{name}: {len(items)} {noun}")
        if not items:
            continue
        rows = [_COLUMNS, *(_row(index, item) for index, item in enumerate(items))]
        widths = [max(len(row[column]) for row in rows) for column in range(len(_COLUMNS))]
        for row in rows:
            cells = [
                cell.ljust(width) if column in _LEFT else cell.rjust(width)
                for column, (cell, width) in enumerate(zip(row, widths, strict=True))
            ]
            lines.append("  ".join(cells).rstrip())
    return lines


def _row(index: int, item: MissionItem) -> tuple[str, ...]:
    from autopilot.mission import MavCmd, MavFrame

    try:
        command = MavCmd(item.command).name
    except ValueError:
        command = str(item.command)
    try:
        frame = MavFrame(item.frame).name
    except ValueError:
        frame = str(item.frame)
    numbers = (item.param1, item.param2, item.param3, item.param4)
    position = (f"{item.x:.7f}", f"{item.y:.7f}", f"{item.z:g}")
    return (str(index), command, frame, *(f"{value:g}" for value in numbers), *position)


def plan_fence_and_rally(
    text: str, source: str
) -> tuple[tuple[MissionItem, ...], tuple[MissionItem, ...]]:
    """A plan's ``geoFence`` and ``rallyPoints`` as the items QGroundControl uploads for
    them: a polygon's vertices (param1 the vertex count), a circle (param1 the radius in
    metres), a rally point. UsageError naming ``source`` for anything malformed."""
    import json

    from autopilot.mission import MavCmd, MavFrame, MissionItem

    try:
        plan = json.loads(text)
    except ValueError as error:  # read_mission_file parsed it: only a race gets here
        raise UsageError(f"{source}: not JSON: {error}") from None
    if not isinstance(plan, dict):
        raise UsageError(f"{source}: a plan is a JSON object")
    fence: list[MissionItem] = []
    geofence = _section(plan, "geoFence", source)
    for number, polygon in enumerate(_list(geofence, "polygons", f"{source}: geoFence"), 1):
        where = f"{source}: geoFence polygon {number}"
        entry = _dict(polygon, where)
        vertices = _list(entry, "polygon", where)
        if len(vertices) < 3:
            raise UsageError(f"{where}: {len(vertices)} vertices, a polygon needs at least 3")
        command = (
            MavCmd.NAV_FENCE_POLYGON_VERTEX_INCLUSION
            if _inclusion(entry, where)
            else MavCmd.NAV_FENCE_POLYGON_VERTEX_EXCLUSION
        )
        for vertex in vertices:
            lat, lon = _position(vertex, 2, where)[:2]
            fence.append(
                MissionItem(
                    command=command,
                    frame=MavFrame.GLOBAL,
                    param1=float(len(vertices)),
                    x=lat,
                    y=lon,
                )
            )
    for number, circle in enumerate(_list(geofence, "circles", f"{source}: geoFence"), 1):
        where = f"{source}: geoFence circle {number}"
        entry = _dict(circle, where)
        shape = _dict(entry.get("circle"), f"{where}: circle")
        lat, lon = _position(shape.get("center"), 2, f"{where}: center")[:2]
        radius = _number(shape.get("radius"))
        if radius is None or not radius > 0:
            raise UsageError(f"{where}: radius must be a positive number of metres")
        command = (
            MavCmd.NAV_FENCE_CIRCLE_INCLUSION
            if _inclusion(entry, where)
            else MavCmd.NAV_FENCE_CIRCLE_EXCLUSION
        )
        fence.append(
            MissionItem(
                command=command,
                frame=MavFrame.GLOBAL,
                param1=radius,
                x=lat,
                y=lon,
            )
        )
    rally: list[MissionItem] = []
    rally_points = _section(plan, "rallyPoints", source)
    for number, point in enumerate(_list(rally_points, "points", f"{source}: rallyPoints"), 1):
        lat, lon, alt = _position(point, 3, f"{source}: rally point {number}")
        rally.append(
            MissionItem(
                command=MavCmd.NAV_RALLY_POINT,
                frame=MavFrame.GLOBAL_RELATIVE_ALT,
                x=lat,
                y=lon,
                z=alt,
            )
        )
    return tuple(fence), tuple(rally)


def _section(plan: dict[str, object], key: str, source: str) -> dict[str, object]:
    if key not in plan:  # QGroundControl always writes both; an older tool may not
        return {}
    return _dict(plan[key], f"{source}: {key}")


def _dict(value: object, where: str) -> dict[str, object]:
    if not isinstance(value, dict):
        raise UsageError(f"{where}: must be a JSON object")
    return value


def _list(container: dict[str, object], key: str, where: str) -> list[object]:
    value = container.get(key, [])
    if not isinstance(value, list):
        raise UsageError(f"{where}: {key} must be a JSON list")
    return value


def _inclusion(entry: dict[str, object], where: str) -> bool:
    value = entry.get("inclusion", True)
    if not isinstance(value, bool):
        raise UsageError(f"{where}: inclusion must be true or false")
    return value


def _number(value: object) -> float | None:
    """``value`` as a finite float; None for anything else (JSON's true and false too)."""
    if isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value):
        return float(value)
    return None


def _position(value: object, size: int, where: str) -> tuple[float, float, float]:
    """[lat, lon] or [lat, lon, alt] in degrees and metres; altitude 0 when absent."""
    numbers = [_number(item) for item in value] if isinstance(value, list) else []
    if len(numbers) != size or None in numbers:
        shape = "[latitude, longitude]" if size == 2 else "[latitude, longitude, altitude]"
        raise UsageError(f"{where}: must be {shape}, numbers")
    lat, lon, *rest = (number or 0.0 for number in numbers)  # no None left
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        raise UsageError(f"{where}: {lat}, {lon} is not a latitude and longitude")
    return lat, lon, rest[0] if rest else 0.0
