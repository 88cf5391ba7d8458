"""``rover run``: the autopilot on the real board, served to ground stations.

The board is at the other end of ``--io`` and speaks the board protocol
(``firmware/PROTOCOL.md``); the vehicle is a vehicle file (``--vehicle``), read without
the simulator. It starts once the board has named its frame and sent a usable GPS fix;
links, state directory, logs and signing are those of ``rover sitl``.

See docs/vehicles.md, "What the vehicle starts with".
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from autopilot.geodesy import GeoPoint
from rover import options, sitl_cmd
from rover.errors import UsageError

# The board's protocol, the links and the vehicle are imported once the arguments are
# checked: `rover run --help` and a usage error pay for argparse alone.
if TYPE_CHECKING:
    from autopilot.vehicle_description import VehicleDescription
    from mavlink_bridge.board.board_protocol import BoardFrame
    from mavlink_bridge.links.links import LinkUrl

#: How often the wait for the first fix looks at what the board sent.
POLL_S = 0.1


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "run",
        help="run the autopilot on the real board (MAVLink to ground stations, as rover sitl)",
        description=__doc__.splitlines()[0] if __doc__ else None,
    )
    p.add_argument(
        "--io",
        metavar="URL",
        help="the board's link: serial:/dev/ttyACM0:115200, or udpin:/udpout:/tcp: URLs "
        "(default: the vehicle file's [board] link)",
    )
    p.add_argument(
        "--vehicle",
        default="default",
        metavar="FILE",
        help="vehicle file, or scenario file or bundled scenario name, describing the rover",
    )
    p.add_argument(
        "--home",
        metavar="LAT,LON[,ALT]",
        help="the local frame's origin and home (default: the board's first GPS fix)",
    )
    p.add_argument(
        "--fix-timeout",
        type=options.number("--fix-timeout"),
        default=300.0,
        metavar="S",
        help="give up when no usable GPS fix came in this long (default 300 s)",
    )
    sitl_cmd.add_service_arguments(p)
    p.set_defaults(func=run)


def parse_home(text: str) -> GeoPoint:
    parts = text.split(",")
    try:
        values = [float(part) for part in parts]
    except ValueError:
        values = []
    if len(values) not in (2, 3):
        raise UsageError(f"--home must be LAT,LON or LAT,LON,ALT in degrees and metres: {text!r}")
    lat, lon = values[0], values[1]
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        raise UsageError(f"--home {text}: latitude must be in [-90, 90], longitude in [-180, 180]")
    return GeoPoint(lat_deg=lat, lon_deg=lon, alt_m=values[2] if len(values) == 3 else 0.0)


def resolve_vehicle(name_or_path: str) -> VehicleDescription:
    """The vehicle file ``name_or_path``, or the bundled scenario of that name (a
    :class:`UsageError` naming what is wrong)."""
    from autopilot.vehicle_description import VehicleFileError, load_vehicle

    path = Path(name_or_path)
    if not path.exists():
        # The bundled scenarios' index: a directory listing, none of the simulator.
        from sitl.scenarios import bundled

        known = bundled()
        if name_or_path not in known:
            choices = ", ".join(known)
            raise UsageError(
                f"no vehicle file {name_or_path!r} and no bundled scenario ({choices})"
            )
        path = known[name_or_path]
    try:
        return load_vehicle(path)
    except VehicleFileError as exc:
        raise UsageError(str(exc)) from None


async def wait_for_board(url: LinkUrl, timeout_s: float) -> tuple[BoardFrame, GeoPoint]:
    """The board's frame (from its heartbeat) and its first usable GPS fix on ``url``
    (OSError on a link error, TimeoutError after ``timeout_s``)."""
    import asyncio

    from autopilot.messages import GpsSample, usable_fix
    from mavlink_bridge.board.board_link import BoardLink
    from mavlink_bridge.links.links import LinkHub

    link = BoardLink()
    loop = asyncio.get_running_loop()
    hub = LinkHub(lambda channel, data: link.receive(data, loop.time()))
    await hub.open(url)
    try:
        deadline = loop.time() + timeout_s
        fix: GeoPoint | None = None
        while loop.time() < deadline:
            await asyncio.sleep(POLL_S)
            for sample in link.samples():
                if fix is None and isinstance(sample, GpsSample) and usable_fix(sample):
                    fix = GeoPoint(
                        lat_deg=sample.lat_deg, lon_deg=sample.lon_deg, alt_m=sample.alt_m
                    )
            if link.frame is not None and fix is not None:
                return link.frame, fix
        if link.heard_s is None:
            raise TimeoutError(f"nothing from the board on {url}")
        raise TimeoutError(
            "no heartbeat from the board" if fix is not None else "no usable GPS fix from the board"
        )
    finally:
        await hub.close()


def run(args: argparse.Namespace) -> int:
    import asyncio

    from autopilot.parameters import ParameterError
    from mavlink_bridge.board.board_link import BoardLink
    from mavlink_bridge.board.board_protocol import frame_of
    from mavlink_bridge.links.links import parse_url
    from mavlink_bridge.node.startup import build_node, description_params, rebuilder
    from mavlink_bridge.node.state_dir import StateDir, StateError, default_state_dir

    sitl_cmd.check_service_arguments(args)
    if not args.fix_timeout > 0:
        raise UsageError(f"--fix-timeout must be positive, not {args.fix_timeout}")
    vehicle = resolve_vehicle(args.vehicle)
    io_text = args.io if args.io is not None else vehicle.board_link
    if io_text is None:
        raise UsageError(f"--io URL is required: {args.vehicle} has no [board] link")
    try:
        io = parse_url(io_text)
    except ValueError as exc:
        where = "--io" if args.io is not None else f"{vehicle.path}: [board] link"
        raise UsageError(f"{where}: {exc}") from None
    urls = sitl_cmd.links_of(args)
    loaded = sitl_cmd.param_files_of(args, description_params(vehicle))
    # Every argument checked before the wait for the board, which may be long.
    home_arg = parse_home(args.home) if args.home is not None else None
    try:
        state = StateDir(args.state_dir or default_state_dir())
    except StateError as exc:
        raise UsageError(str(exc)) from None
    signing, stored, signing_note = sitl_cmd.signing_of(args, state)
    print(f"rover run: waiting for the board on {io}", flush=True)
    try:
        frame, fix = asyncio.run(wait_for_board(io, args.fix_timeout))
    except (OSError, TimeoutError) as exc:
        print(f"rover run: error: {exc}", file=sys.stderr)
        return 1
    if frame is not frame_of(vehicle.model):
        print(
            f"rover run: error: the board drives a {frame.name.lower()} frame, but "
            f"--vehicle {args.vehicle} describes a {vehicle.model.kind} one",
            file=sys.stderr,
        )
        return 1
    home = home_arg if home_arg is not None else fix
    print(
        f"  board: {frame.name.lower()} frame, GPS fix {fix.lat_deg:.7f} {fix.lon_deg:.7f}",
        flush=True,
    )
    from mavlink_bridge.node.runner import RealtimeRunner  # the vehicle: once the board is there
    from mavlink_bridge.node.shell import Shell

    try:
        startup = build_node(vehicle, home, state, system_id=args.sysid, loaded=loaded)
    except (StateError, ParameterError) as exc:
        raise UsageError(str(exc)) from None
    tlog, board_log = sitl_cmd.open_logs(args, state)
    link = BoardLink()
    shell = Shell(
        startup.node,
        link,
        state=state,
        tlog=tlog,
        board_log=board_log,
        log=lambda text: print(text, file=sys.stderr, flush=True),
        rebuild=rebuilder(vehicle, home, state, args.sysid, loaded),
        signing=signing,
        signing_stored=stored,
        accept_setup_signing=True,
    )
    runner = RealtimeRunner(
        shell,
        urls,
        control_rate_hz=vehicle.control_rate_hz,
        speedup=1.0,
        board=(io, link),
        max_clients=args.max_clients,
    )
    title = f"rover run: system {startup.node.system_id}, board on {io}"
    notes = [*startup.notes, signing_note]
    return asyncio.run(sitl_cmd.serve(runner, args, title, state, tlog, notes))
