"""``rover sitl``: the simulated rover in real time, served to ground stations over MAVLink.

By default it sends to UDP 127.0.0.1:14550 (QGroundControl, MAVProxy and MAVSDK listen
there and connect by themselves) and serves TCP on port 5760 (ArduPilot SITL's port);
``--gcs URL`` adds links, ``--no-default-links`` leaves only those. Parameters, plans
and the ``.tlog`` of every run live in the state directory. Ctrl-C stops it cleanly.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import signal
import sys
from pathlib import Path

from autopilot.parameters import ParameterError
from autopilot.storage import atomic_write_text
from mavlink_bridge.links import LinkUrl, parse_url
from mavlink_bridge.runner import RealtimeRunner
from mavlink_bridge.shell import Shell
from mavlink_bridge.state_dir import StateDir, StateError, default_state_dir
from mavlink_bridge.tlog import TlogWriter
from rover.errors import UsageError
from rover.sim_cmd import resolve_scenario
from sitl.mavlink_sitl import build_node, rebuilder

DEFAULT_LINKS = ("udpout:127.0.0.1:14550", "tcpin:0.0.0.0:5760")


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "sitl",
        help="run the simulated rover in real time for QGroundControl, MAVProxy, MAVSDK",
        description=__doc__.splitlines()[0] if __doc__ else None,
    )
    p.add_argument(
        "--scenario",
        default="default",
        help="scenario file or bundled name for home, world and vehicle (default: default)",
    )
    p.add_argument(
        "--gcs",
        action="append",
        default=[],
        metavar="URL",
        help="another link, pymavlink syntax: udpout:HOST:PORT, udpin:HOST:PORT, "
        "tcpin:HOST:PORT, tcp:HOST:PORT, serial:/dev/X:BAUD (repeatable)",
    )
    p.add_argument(
        "--no-default-links",
        action="store_true",
        help=f"do not open the default links ({', '.join(DEFAULT_LINKS)})",
    )
    p.add_argument("--speedup", type=float, default=1.0, help="run N times real time (default 1)")
    p.add_argument("--state-dir", type=Path, help=f"default: {default_state_dir()}")
    p.add_argument(
        "--sysid", type=int, help="MAVLink system id (default: the stored SYSID_THISMAV, 1)"
    )
    p.add_argument("--duration", type=float, help="stop after this many simulated seconds")
    p.add_argument("--no-tlog", action="store_true", help="do not write a .tlog")
    p.add_argument(
        "--loop-stats",
        type=Path,
        metavar="FILE",
        help="write the control loop's timing (rate, lateness percentiles) as JSON at exit",
    )
    p.set_defaults(func=run)


def _links(args: argparse.Namespace) -> list[LinkUrl]:
    texts = ([] if args.no_default_links else list(DEFAULT_LINKS)) + list(args.gcs)
    if not texts:
        raise UsageError("no links: give --gcs URL or drop --no-default-links")
    urls: list[LinkUrl] = []
    for text in texts:
        try:
            urls.append(parse_url(text))
        except ValueError as exc:
            raise UsageError(str(exc)) from None
    return urls


def _next_tlog(state: StateDir) -> Path:
    existing = sorted(state.logs.glob("run-*.tlog"))
    number = 1
    if existing:
        with contextlib.suppress(ValueError):
            number = int(existing[-1].stem.removeprefix("run-")) + 1
    return state.logs / f"run-{number:04d}.tlog"


def run(args: argparse.Namespace) -> int:
    if args.sysid is not None and not 1 <= args.sysid <= 254:
        raise UsageError(
            f"--sysid must be 1-254 (ground stations drop 0 and 255), not {args.sysid}"
        )
    if not args.speedup > 0 or args.speedup > 1000:
        raise UsageError(f"--speedup must be in (0, 1000], not {args.speedup}")
    if args.duration is not None and not args.duration > 0:
        raise UsageError(f"--duration must be positive, not {args.duration}")
    urls = _links(args)
    scenario = resolve_scenario(args.scenario)
    try:
        state = StateDir(args.state_dir or default_state_dir())
        startup = build_node(scenario, state, system_id=args.sysid)
    except (StateError, ParameterError) as exc:
        raise UsageError(str(exc)) from None
    tlog = None if args.no_tlog else TlogWriter(_next_tlog(state))

    def log(text: str) -> None:
        print(text, file=sys.stderr, flush=True)

    shell = Shell(
        startup.node,
        startup.board,
        state=state,
        tlog=tlog,
        log=log,
        rebuild=rebuilder(scenario, state, args.sysid),
    )
    runner = RealtimeRunner(
        shell,
        urls,
        control_rate_hz=scenario.control_rate_hz,
        speedup=args.speedup,
        advance=startup.board.advance,
    )
    return asyncio.run(_serve(runner, args, scenario.name, state, tlog, startup.notes))


async def _serve(
    runner: RealtimeRunner,
    args: argparse.Namespace,
    scenario_name: str,
    state: StateDir,
    tlog: TlogWriter | None,
    notes: list[str],
) -> int:
    try:
        names = await runner.open()
    except OSError as exc:
        print(f"rover sitl: error: {exc}", file=sys.stderr)
        return 1
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for signum in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(signum, stop.set)
    home = runner.shell.node.home_geo()
    print(
        f"rover sitl: system {runner.shell.node.system_id}, scenario {scenario_name}, "
        f"home {home.lat_deg:.7f} {home.lon_deg:.7f}, {args.speedup:g}x real time",
        flush=True,
    )
    for note in notes:
        print(f"  {note}", flush=True)
    print(f"  state: {state.path}", flush=True)
    if tlog is not None:
        print(f"  log:   {tlog.path}", flush=True)
    for name in names:
        print(f"  link:  {_connect_hint(name)}", flush=True)
    print("ready", flush=True)
    await runner.run(stop, duration_s=args.duration)
    stats = runner.stats
    print(
        f"rover sitl: stopped after {stats.cycles} cycles "
        f"({stats.rate_hz():.1f} Hz wall, p99 lateness {stats.percentile_ms(99):.2f} ms)",
        flush=True,
    )
    if args.loop_stats is not None:
        summary = {
            "cycles": stats.cycles,
            "overruns": stats.overruns,
            "rate_hz": stats.rate_hz(),
            "target_rate_hz": args.speedup / runner.dt_s,
            "lateness_p50_ms": stats.percentile_ms(50),
            "lateness_p99_ms": stats.percentile_ms(99),
            "lateness_max_ms": stats.percentile_ms(100),
            "frames_in": runner.shell.stats.frames_in,
            "frames_out": runner.shell.stats.frames_out,
        }
        atomic_write_text(args.loop_stats, json.dumps(summary, indent=2) + "\n")
    return 0


def _connect_hint(name: str) -> str:
    if name.startswith("udpout:"):
        return f"{name}  (QGroundControl, MAVProxy, MAVSDK listen here)"
    if name.startswith("tcpin:"):
        port = name.rsplit(":", 1)[-1]
        return f"{name}  (connect with tcp:127.0.0.1:{port})"
    return name
