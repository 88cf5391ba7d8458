"""``rover sitl``: the simulated rover in real time, served to ground stations over MAVLink.

By default it sends to UDP 127.0.0.1:14550 and serves TCP on port 5760 (``--gcs URL``
adds links), keeps parameters, plans and logs in the state directory, runs the
simulated board in-process (or as a ``rover board`` child with ``--board-link``, or
the compiled firmware under simavr with ``--firmware``), and serves the web station.
Ctrl-C stops it cleanly.

See docs/mavlink.md ("Connecting", "Signing and the allowlist", "State and logs") and
the README's "Commands".
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import subprocess
import sys
import tty
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from mavlink_bridge.node.state_dir import default_state_dir
from rover import options, web_cmd
from rover.errors import UsageError

# The links, the board's protocol, signing and the vehicle are imported by the functions
# that use them: `rover sitl --help` and a usage error pay for argparse alone.
if TYPE_CHECKING:
    from autopilot.parameters import ParameterStore
    from autopilot.sonar_ring import SonarRing
    from mavlink_bridge.board.board_link import BoardLink, BoardLog
    from mavlink_bridge.links.links import LinkUrl
    from mavlink_bridge.links.tlog import TlogWriter
    from mavlink_bridge.node.runner import BoardPipe, RealtimeRunner
    from mavlink_bridge.node.shell import Board, Shell
    from mavlink_bridge.node.state_dir import StateDir
    from mavlink_bridge.wire.signing import Signing
    from sitl.board import SimulatedBoard
    from sitl.byte_board import ByteBoard

DEFAULT_LINKS = ("udpout:127.0.0.1:14550", "tcpin:0.0.0.0:5760")
BOARD_LINKS = ("pty", "pipe", "udp")
CHILD_STOP_TIMEOUT_S = 5.0
#: :data:`mavlink_bridge.links.links.DEFAULT_MAX_CLIENTS`, for the help without importing the
#: links (asyncio, pyserial); tests/test_startup.py checks that the two agree.
DEFAULT_MAX_CLIENTS = 8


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
        "--speedup",
        type=options.number("--speedup"),
        default=1.0,
        help="run N times real time (default 1)",
    )
    add_service_arguments(p)
    board = p.add_mutually_exclusive_group()
    board.add_argument(
        "--board-link",
        choices=BOARD_LINKS,
        help="run the simulated board as its own process (`rover board`) and talk to it "
        "over the board protocol: on a pty as a serial port (as on hardware), on its "
        "stdin/stdout (pipe) or over UDP; default: the board in this process",
    )
    board.add_argument(
        "--firmware",
        type=Path,
        metavar="ELF",
        help="run the compiled board firmware (firmware/build/mega/rover.elf) under the "
        "AVR emulator as the board, in the simulated world",
    )
    p.set_defaults(func=run)


def add_service_arguments(p: argparse.ArgumentParser) -> None:
    """The options of serving ground stations, shared with ``rover run``."""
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
    p.add_argument("--state-dir", type=Path, help=f"default: {default_state_dir()}")
    p.add_argument(
        "--sysid",
        type=options.integer("--sysid"),
        help="MAVLink system id (default: the stored MAV_SYSID, 1)",
    )
    p.add_argument(
        "--duration",
        type=options.number("--duration"),
        help="stop after this many simulated seconds",
    )
    p.add_argument(
        "--no-tlog",
        action="store_true",
        help="do not write the telemetry log (logs/run-NNNN.tlog: every frame to and from "
        "the ground stations)",
    )
    p.add_argument(
        "--no-board-log",
        action="store_true",
        help="do not write the board log (logs/board-NNNN.tlog: every message from the board)",
    )
    p.add_argument(
        "--signing-key",
        metavar="KEY",
        help="sign every MAVLink message and refuse unsigned ones: 64 hex digits, or a "
        "passphrase (hashed with SHA-256, as MAVProxy's `signing setup PASSPHRASE`); "
        "default: the key a ground station set with SETUP_SIGNING, if any",
    )
    p.add_argument(
        "--max-clients",
        type=options.integer("--max-clients"),
        default=DEFAULT_MAX_CLIENTS,
        metavar="N",
        help="peers each listening link (tcpin, udpin) serves at once; beyond it a new "
        "peer takes the place of one silent for 5 s, or is refused "
        f"(default {DEFAULT_MAX_CLIENTS}; a URL's ?max_clients=N sets its own)",
    )
    p.add_argument(
        "--loop-stats",
        type=Path,
        metavar="FILE",
        help="write the control loop's timing (rate, lateness percentiles) as JSON at exit",
    )
    p.add_argument(
        "--param-file",
        action="append",
        default=[],
        type=Path,
        metavar="FILE",
        help="set the parameters of a .parm file (NAME VALUE per line, ArduPilot's format, "
        "as `rover tune`, MAVProxy's `param save` and Mission Planner write) over the "
        "stored values at start, and store them, as a ground station's `param load` "
        "(repeatable; a later file wins)",
    )
    web_cmd.add_web_arguments(p)


def param_files_of(args: argparse.Namespace, params: ParameterStore) -> dict[str, float]:
    """The values of the ``--param-file`` files, checked against ``params``; a line per
    name skipped."""
    if not args.param_file:
        return {}
    from mavlink_bridge.node.param_file import ParmFileError, read_parm_files

    try:
        values, warnings = read_parm_files(args.param_file, params)
    except ParmFileError as exc:
        raise UsageError(f"--param-file: {exc}") from None
    for warning in warnings:
        print(f"--param-file: {warning}", file=sys.stderr, flush=True)
    return values


def check_service_arguments(args: argparse.Namespace) -> None:
    """What argparse's types cannot check alone, before anything is opened."""
    if args.loop_stats is not None:  # checked now, not after the run when it is written
        options.check_output_file(args.loop_stats, "--loop-stats")
    web_cmd.check_web_arguments(args)


def signing_of(args: argparse.Namespace, state: StateDir) -> tuple[Signing | None, bool, str]:
    """The signing state to start with, whether it is the stored key, and a banner line.

    ``--signing-key`` wins for this run (it is not stored); else the stored key. The
    stored timestamp is the floor of ours either way.
    """
    from mavlink_bridge.wire.signing import (
        Signing,
        SigningError,
        is_off,
        key_from_text,
        load_stored,
    )

    try:
        stored = load_stored(state.path)
        key = key_from_text(args.signing_key) if args.signing_key is not None else None
    except SigningError as exc:
        raise UsageError(str(exc)) from None
    timestamp = stored.timestamp if stored is not None else 0
    if key is not None:
        if is_off(key):
            return None, False, "signing: off (--signing-key of zeros)"
        return Signing(key, timestamp), False, "signing: on (--signing-key)"
    if stored is not None and stored.key is not None:
        return Signing(stored.key, timestamp), True, "signing: on (key set by SETUP_SIGNING)"
    return None, False, "signing: off"


def links_of(args: argparse.Namespace) -> list[LinkUrl]:
    texts = ([] if args.no_default_links else list(DEFAULT_LINKS)) + list(args.gcs)
    if not texts:
        raise UsageError("no links: give --gcs URL or drop --no-default-links")
    from mavlink_bridge.links.links import parse_url

    urls: list[LinkUrl] = []
    for text in texts:
        try:
            urls.append(parse_url(text))
        except ValueError as exc:
            raise UsageError(str(exc)) from None
    return urls


def open_logs(
    args: argparse.Namespace, state: StateDir, ring: SonarRing | None = None
) -> tuple[TlogWriter | None, BoardLog | None]:
    """The run's telemetry log and board log, one number for both (None: turned off).

    ``ring`` is the sonar ring of a board in this process (its readings are encoded as
    DISTANCE_SENSOR with each sonar's limits).
    """
    from mavlink_bridge.board.board_link import BoardLog
    from mavlink_bridge.links.tlog import TlogWriter

    number = state.next_log_number()
    try:
        tlog = None if args.no_tlog else TlogWriter(state.log_file("run", number))
        board = (
            None
            if args.no_board_log
            else BoardLog(TlogWriter(state.log_file("board", number)), ring)
        )
    except OSError as exc:
        raise UsageError(f"cannot write the logs in {state.logs}: {exc.strerror or exc}") from None
    return tlog, board


def run(args: argparse.Namespace) -> int:
    import asyncio

    from rover.sim_cmd import resolve_scenario, warn_if_blind

    check_service_arguments(args)
    if not args.speedup > 0 or args.speedup > 1000:
        raise UsageError(f"--speedup must be in (0, 1000], not {args.speedup}")
    urls = links_of(args)
    scenario = resolve_scenario(args.scenario)
    if args.firmware is not None:
        _check_firmware(args.firmware)
    warn_if_blind(scenario, "sitl")
    from sitl.runner import scenario_params

    loaded = param_files_of(args, scenario_params(scenario))
    # Every argument is checked: now the vehicle (the estimator's imports take a second).
    from autopilot.parameters import ParameterError
    from mavlink_bridge.board.board_link import BoardLink
    from mavlink_bridge.node.runner import RealtimeRunner
    from mavlink_bridge.node.shell import Shell
    from mavlink_bridge.node.state_dir import StateDir, StateError
    from sitl.byte_board import LocalBoard
    from sitl.mavlink_sitl import build_node, rebuilder

    try:
        state = StateDir(args.state_dir or default_state_dir())
        startup = build_node(scenario, state, system_id=args.sysid, loaded=loaded)
    except (StateError, ParameterError) as exc:
        raise UsageError(str(exc)) from None
    signing, stored, signing_note = signing_of(args, state)
    ring = scenario.sonar.ring if scenario.sonar is not None else None
    tlog, board_log = open_logs(args, state, ring)

    def log(text: str) -> None:
        print(text, file=sys.stderr, flush=True)

    board: Board = startup.board
    advance: Callable[[float], None] | None = startup.board.advance
    external: tuple[LinkUrl | BoardPipe, BoardLink] | None = None
    child: BoardChild | None = None
    device: ByteBoard | None = None
    if args.firmware is not None:
        link = BoardLink()
        device = _firmware_board(startup.board, args.firmware)
        board, advance = link, LocalBoard(device, link).advance
    elif args.board_link is not None:
        link = BoardLink()
        child = BoardChild(args.board_link, args.scenario, args.speedup)
        board, advance, external = link, None, (child.where, link)
    shell = Shell(
        startup.node,
        board,
        state=state,
        tlog=tlog,
        board_log=board_log,
        log=log,
        rebuild=rebuilder(scenario, state, args.sysid, loaded),
        signing=signing,
        signing_stored=stored,
        accept_setup_signing=True,
    )
    runner = RealtimeRunner(
        shell,
        urls,
        control_rate_hz=scenario.control_rate_hz,
        speedup=args.speedup,
        advance=advance,
        board=external,
        max_clients=args.max_clients,
        log=log,
    )
    try:
        home = startup.node.home_geo()
        title = (
            f"rover sitl: system {startup.node.system_id}, scenario {scenario.name}, "
            f"home {home.lat_deg:.7f} {home.lon_deg:.7f}, {args.speedup:g}x real time"
        )
        notes = [*startup.notes, signing_note]
        return asyncio.run(serve(runner, args, title, state, tlog, notes, child))
    finally:
        if child is not None:
            child.stop()
        if device is not None:
            device.close()  # the emulator's harness process


def _check_firmware(elf: Path) -> None:
    """``--firmware``: an AVR ELF, and the emulator's harness built; one line if not."""
    from sitl.firmware_board import FirmwareFileError, check_firmware, check_harness

    if not elf.exists():
        raise UsageError(f"--firmware {elf}: no such file (build it with `rover firmware build`)")
    try:
        check_firmware(elf)
        check_harness()
    except FirmwareFileError as exc:
        raise UsageError(f"--firmware {exc}") from None


def _firmware_board(board: SimulatedBoard, elf: Path) -> ByteBoard:
    from sitl.firmware_board import FirmwareBoard  # the emulator's harness, only when asked

    return FirmwareBoard(board, elf)


class BoardChild:
    """`rover board` as a child process on a pty, a pair of pipes or UDP.

    On a pty the child has the master side as its stdin and stdout and this process
    opens the slave side as a serial port, as it would the real board's; on pipes the
    child's stdin and stdout are the link; on UDP this process listens on a free port of
    127.0.0.1 and the child sends there (started once that port is known, see
    :meth:`start_udp`).
    """

    def __init__(self, kind: str, scenario: str, speedup: float) -> None:
        from mavlink_bridge.links.links import parse_url

        self.kind = kind
        self._command = [
            sys.executable, "-m", "rover", "board", scenario, "--speedup", f"{speedup:g}",
        ]  # fmt: skip
        self._slave_fd: int | None = None
        self.process: subprocess.Popen[bytes] | None = None
        self.where: LinkUrl | BoardPipe
        if kind == "pty":
            master, slave = os.openpty()
            tty.setraw(slave)  # no echo, no line editing: the link is binary
            self._slave_fd = slave
            self.where = parse_url(f"serial:{os.ttyname(slave)}:115200")
            try:
                self.process = subprocess.Popen(
                    [*self._command, "--link", "stdio"], stdin=master, stdout=master
                )
            finally:
                os.close(master)
        elif kind == "pipe":
            from mavlink_bridge.node.runner import BoardPipe

            self.process = subprocess.Popen(
                [*self._command, "--link", "stdio"], stdin=subprocess.PIPE, stdout=subprocess.PIPE
            )
            assert self.process.stdin is not None and self.process.stdout is not None
            self.where = BoardPipe(
                read_fd=self.process.stdout.fileno(), write_fd=self.process.stdin.fileno()
            )
        else:
            self.where = parse_url("udpin:127.0.0.1:0")

    def start_udp(self, port: int) -> None:
        self.process = subprocess.Popen(
            [*self._command, "--link", f"udpout:127.0.0.1:{port}"], stdin=subprocess.DEVNULL
        )

    def stop(self) -> None:
        process = self.process
        if process is not None and process.poll() is None:
            process.terminate()
            try:
                process.wait(timeout=CHILD_STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
        if self._slave_fd is not None:
            os.close(self._slave_fd)
            self._slave_fd = None


async def serve(
    runner: RealtimeRunner,
    args: argparse.Namespace,
    title: str,
    state: StateDir,
    tlog: TlogWriter | None,
    notes: list[str],
    child: BoardChild | None = None,
) -> int:
    """Open the links, say where everything is, run until stopped; ``title`` starts with
    the command's name."""
    import asyncio

    command = " ".join(title.split(":", 1)[0].split()[:2])
    try:
        names = await runner.open()
        assert runner.hub is not None
        # The web station: a ground station on a link of its own, in this loop.
        web, web_lines = await web_cmd.start_embedded(runner.hub, args, runner.shell.signing)
    except OSError as exc:
        print(f"{command}: error: {exc}", file=sys.stderr)
        return 1
    if child is not None and child.kind == "udp":
        assert runner.board_hub is not None and runner.board_link_name is not None
        child.start_udp(runner.board_hub.local_address(runner.board_link_name)[1])
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for signum in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(signum, stop.set)
    print(title, flush=True)
    for note in notes:
        print(f"  {note}", flush=True)
    print(f"  state: {state.path}", flush=True)
    if tlog is not None:
        print(f"  log:   {tlog.path}", flush=True)
    board_log = runner.shell.board_log
    if board_log is not None:
        print(f"  board log: {board_log.path}", flush=True)
    for name in names:
        print(f"  link:  {_connect_hint(name)}", flush=True)
    for line in web_lines:
        print(f"  {line}", flush=True)
    if child is not None:
        print(f"  board: `rover board` on {child.kind} ({runner.board_link_name})", flush=True)
    elif getattr(args, "firmware", None) is not None:
        print(f"  board: firmware {args.firmware} under the AVR emulator", flush=True)
    print("ready", flush=True)
    try:
        await runner.run(stop, duration_s=args.duration)
    finally:
        if web is not None:
            await web.close()
    stats = runner.stats
    print(
        f"{command}: stopped after {stats.cycles} cycles "
        f"({stats.rate_hz():.1f} Hz wall, p99 lateness {stats.percentile_ms(99):.2f} ms)",
        flush=True,
    )
    if args.loop_stats is not None:
        summary = {
            "cycles": stats.cycles,
            "overruns": stats.overruns,
            "rate_hz": stats.rate_hz(),
            "target_rate_hz": runner.speedup / runner.dt_s,
            "min_rate_1s_hz": stats.min_window_rate_hz,
            "achieved_speedup": runner.achieved_speedup,
            "connections_refused": runner.connections_refused,
            "lateness_p50_ms": stats.percentile_ms(50),
            "lateness_p99_ms": stats.percentile_ms(99),
            "lateness_max_ms": stats.percentile_ms(100),
            "frames_in": runner.shell.stats.frames_in,
            "frames_out": runner.shell.stats.frames_out,
            **security_counters(runner.shell),
        }
        from autopilot.storage import atomic_write_text

        atomic_write_text(args.loop_stats, json.dumps(summary, indent=2) + "\n")
    return 0


def security_counters(shell: Shell) -> dict[str, int]:
    """What signing and the allowlist refused, for ``--loop-stats``."""
    stats = shell.signing_stats
    commands = shell.node.commands.stats
    return {
        "signing_refused": shell.stats.signing_refused,
        "signing_unsigned": stats.unsigned if stats is not None else 0,
        "signing_bad_signature": stats.bad_signature if stats is not None else 0,
        "signing_replayed": stats.replayed if stats is not None else 0,
        "signing_old_timestamp": stats.old_timestamp if stats is not None else 0,
        "signing_accepted": stats.accepted if stats is not None else 0,
        "setup_signing": shell.stats.setup_signing,
        "commands_not_allowed": commands.not_allowed,
        "writes_not_allowed": shell.node.refused_not_gcs,
    }


def _connect_hint(name: str) -> str:
    if name.startswith("udpout:"):
        return f"{name}  (QGroundControl, MAVProxy, MAVSDK listen here)"
    if name.startswith("tcpin:"):
        port = name.rsplit(":", 1)[-1]
        return f"{name}  (connect with tcp:127.0.0.1:{port})"
    return name
