"""``rover mission upload|download``: move a mission file to or from a vehicle over MAVLink.

Everything the user can get wrong (the URL, the file, its extension, the options) is
checked before any link is opened and reported as a usage error (exit 2). Then the
command waits for the vehicle's heartbeat (``--timeout``), runs one sans-IO transfer
(:mod:`mavlink_bridge.mission_client`) in the shared shell (:mod:`rover.client_shell`)
and prints one line: what was moved, or why it failed (exit 1).

A ``.plan`` holds a mission; its geofence and rally sections are not read or written
(``autopilot.mission_files``), so ``--type fence`` and ``--type rally`` take WPL files
(``.waypoints``, ``.txt``), as MAVProxy keeps them.

An upload of a file with no items (a WPL header alone) would clear the vehicle's plan,
so it is refused unless ``--clear`` says that is what is meant; ``--clear`` with a file
that has items is refused too (one of the two is a mistake).
"""

from __future__ import annotations

import argparse
import asyncio
import math
import sys
from collections.abc import Coroutine
from dataclasses import dataclass
from pathlib import Path

from autopilot.mission import Mission
from autopilot.mission_files import (
    PLAN_SUFFIXES,
    WPL_SUFFIXES,
    MissionFileError,
    read_mission_file,
    write_mission_file,
)
from mavlink_bridge.links import LinkUrl, parse_url
from mavlink_bridge.mission_client import PLAN_NAMES, MissionDownloader, MissionUploader
from rover.client_shell import GCS_SYSTEM, ClientShell, VehicleId
from rover.errors import UsageError
from rover.options import OPTIONS

__all__ = [
    "DEFAULT_TIMEOUT_S",
    "Connection",
    "DownloadJob",
    "UploadJob",
    "download",
    "prepare_download",
    "prepare_upload",
    "register",
    "upload",
]

#: Seconds to wait for the vehicle's first heartbeat.
DEFAULT_TIMEOUT_S = 5.0
_TYPES = {name: number for number, name in PLAN_NAMES.items()}
_SUFFIXES = PLAN_SUFFIXES | WPL_SUFFIXES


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


def _check_suffix(path: Path, connection: Connection) -> None:
    suffix = path.suffix.lower()
    if suffix not in _SUFFIXES:
        known = ", ".join(sorted(_SUFFIXES))
        raise UsageError(f"{path}: unknown mission file extension {suffix!r} (use {known})")
    if suffix in PLAN_SUFFIXES and connection.mission_type != 0:
        raise UsageError(
            f"{path}: a .plan file's geofence and rally points are not supported; "
            f"use a .waypoints file with --type {connection.type_name}"
        )


def prepare_upload(args: argparse.Namespace) -> UploadJob:
    """The checked upload, with the file read; UsageError naming the file and line."""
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
