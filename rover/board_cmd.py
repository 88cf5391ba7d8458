"""``rover board``: a scenario's simulated board as its own process, on one board link.

The board of SCENARIO (a .toml file or a bundled name, as ``rover sim``) speaks the
board protocol on ``--link``: a link URL or ``stdio``. Status lines go to stderr.

:func:`run` is the small shell around :class:`~sitl.protocol_board.ProtocolBoard`: the
links, the tick grid and overruns are in docs/architecture.md (``rover board``).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import selectors
import signal
import sys
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Protocol

from rover import options
from rover.errors import UsageError

# The simulation, the links and asyncio are imported when the command runs: not for --help.
if TYPE_CHECKING:
    import asyncio

    from mavlink_bridge.links.links import LinkHub, LinkUrl
    from sitl.protocol_board import ProtocolBoard

STDIO = "stdio"
#: A tick this late (wall seconds) is a main loop overrun.
OVERRUN_S = 0.010
MAX_BEHIND_TICKS = 5
#: What may wait for a slow reader of stdout before the board's bytes are dropped.
MAX_STDOUT_BUFFER_BYTES = 64 * 1024


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "board",
        help="run a scenario's simulated board as its own process, on one board link",
        description=__doc__.split("\n\n")[1] if __doc__ else None,
    )
    p.add_argument("scenario", help="scenario file or bundled name")
    p.add_argument(
        "--link",
        required=True,
        metavar="URL",
        help="serial:DEV:BAUD (a pty's slave path too), udpin:HOST:PORT, udpout:HOST:PORT, "
        "tcpin:HOST:PORT, tcp:HOST:PORT, or stdio (stdin and stdout)",
    )
    p.add_argument(
        "--speedup",
        type=options.number("--speedup"),
        default=1.0,
        help="run N times real time (default 1)",
    )
    p.add_argument(
        "--duration",
        type=options.number("--duration"),
        help="stop after this many simulated seconds",
    )
    p.set_defaults(func=run)


def _log(text: str) -> None:
    # stdout may be the board link; stderr may share a non-blocking tty with it.
    with contextlib.suppress(BlockingIOError):
        print(text, file=sys.stderr, flush=True)


def run(args: argparse.Namespace) -> int:
    if not args.speedup > 0 or args.speedup > 1000:
        raise UsageError(f"--speedup must be in (0, 1000], not {args.speedup}")
    if args.duration is not None and not args.duration > 0:
        raise UsageError(f"--duration must be positive, not {args.duration}")
    # The link and the board's protocol are imported once the options are checked: a
    # command that only prints its help or an error needs neither (nor numpy).
    from mavlink_bridge.board.board_protocol import frame_of
    from mavlink_bridge.links.links import parse_url
    from rover.sim_cmd import resolve_scenario

    url: LinkUrl | None = None
    if args.link != STDIO:
        try:
            url = parse_url(args.link)
        except ValueError as exc:
            raise UsageError(f"{exc}; or stdio") from None
    scenario = resolve_scenario(args.scenario)
    from sitl.protocol_board import ProtocolBoard
    from sitl.runner import build_board, build_vehicle

    simulated = build_board(scenario, build_vehicle(scenario))
    simulated.sensors.record_errors = False  # runs for hours: no per-fix metrics kept
    board = ProtocolBoard(simulated, frame_of(simulated.model), gps_outages=scenario.gps_outages)
    import asyncio

    return asyncio.run(_serve(board, url, args, scenario.name))


class _Port(Protocol):
    name: str

    def send(self, data: bytes) -> None: ...

    async def close(self) -> None: ...


class _HubPort:
    """A link URL through :class:`~mavlink_bridge.links.links.LinkHub`: every channel hears us."""

    def __init__(self, hub: LinkHub, name: str) -> None:
        self.hub = hub
        self.name = name

    @classmethod
    async def open(cls, url: LinkUrl, on_data: Callable[[bytes], None]) -> _HubPort:
        def on_channel(channel: str, up: bool) -> None:
            _log(f"rover board: {channel} {'up' if up else 'down'}")

        from mavlink_bridge.links.links import LinkHub

        hub = LinkHub(lambda _, data: on_data(data), on_channel)
        try:
            name = await hub.open(url)
        except BaseException:
            await hub.close()
            raise
        return cls(hub, name)

    def send(self, data: bytes) -> None:
        for channel in self.hub.channels:
            self.hub.send(channel, data)

    async def close(self) -> None:
        await self.hub.close()


class _StdioPort:
    """The protocol on stdin and stdout (pipes, ttys or sockets)."""

    name = STDIO

    def __init__(self, reader: asyncio.ReadTransport, writer: asyncio.WriteTransport) -> None:
        self._reader = reader
        self._writer = writer
        self.dropped_bytes = 0

    @classmethod
    async def open(cls, on_data: Callable[[bytes], None], on_end: Callable[[], None]) -> _StdioPort:
        import asyncio

        # The pipes' protocols are classes of asyncio's: made here, where it is imported.
        class _StdinProtocol(asyncio.Protocol):
            def data_received(self, data: bytes) -> None:
                on_data(data)

            def eof_received(self) -> bool | None:
                on_end()
                return None

            def connection_lost(self, exc: Exception | None) -> None:
                on_end()

        class _StdoutProtocol(asyncio.Protocol):
            def connection_lost(self, exc: Exception | None) -> None:
                on_end()  # the reader went away

        loop = asyncio.get_running_loop()
        if not _pollable(sys.stdin.fileno()):
            raise ValueError("with --link stdio, stdin must be a pipe, a tty or a socket")
        stdin = os.fdopen(sys.stdin.fileno(), "rb", buffering=0, closefd=False)
        stdout = os.fdopen(sys.stdout.fileno(), "wb", buffering=0, closefd=False)
        reader, _ = await loop.connect_read_pipe(_StdinProtocol, stdin)
        try:
            writer, _ = await loop.connect_write_pipe(_StdoutProtocol, stdout)
        except BaseException:
            reader.close()
            raise
        return cls(reader, writer)

    def send(self, data: bytes) -> None:
        writer = self._writer
        if writer.is_closing() or writer.get_write_buffer_size() + len(data) > (
            MAX_STDOUT_BUFFER_BYTES
        ):
            self.dropped_bytes += len(data)
            return
        writer.write(data)

    async def close(self) -> None:
        self._reader.close()
        self._writer.close()
        import asyncio

        await asyncio.sleep(0)  # let the transports finish closing
        for fd in (sys.stdin.fileno(), sys.stdout.fileno()):
            with contextlib.suppress(OSError):
                os.set_blocking(fd, True)


def _pollable(fd: int) -> bool:
    """Whether the event loop can wait for ``fd`` (not a regular file, not /dev/null)."""
    with selectors.DefaultSelector() as selector:
        try:
            selector.register(fd, selectors.EVENT_READ)
        except (OSError, ValueError):
            return False
    return True


async def _serve(
    board: ProtocolBoard, url: LinkUrl | None, args: argparse.Namespace, scenario_name: str
) -> int:
    import asyncio

    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(signum, stop.set)
    received = 0

    def on_data(data: bytes) -> None:
        nonlocal received
        received += len(data)
        board.write(data)

    port: _Port
    try:
        if url is None:
            port = await _StdioPort.open(on_data, stop.set)
        else:
            port = await _HubPort.open(url, on_data)
    except (OSError, ValueError) as exc:
        _log(f"rover board: error: {exc}")
        return 1
    _log(
        f"rover board: scenario {scenario_name}, {board.frame.name.lower()} frame, "
        f"link {port.name}, {args.speedup:g}x real time"
    )
    _log("ready")
    try:
        await _tick(board, port, stop, args.speedup, args.duration)
    finally:
        await port.close()
    elapsed = board.time_s
    rate = board.bytes_sent / elapsed if elapsed > 0 else 0.0
    _log(
        f"rover board: stopped at {elapsed:.2f} s, sent {board.bytes_sent} B "
        f"({rate:.0f} B/s), received {received} B, {board.commands_obeyed} commands, "
        f"{board.commands_refused} refused, {board.board.watchdog_trips} watchdog stops, "
        f"{board.loop_overruns} overruns"
    )
    return 0


async def _tick(
    board: ProtocolBoard,
    port: _Port,
    stop: asyncio.Event,
    speedup: float,
    duration_s: float | None,
) -> None:
    import asyncio

    from sitl.protocol_board import STEP_S

    loop = asyncio.get_running_loop()
    period = STEP_S / speedup
    _flush(board, port)
    start = loop.time()
    k = 0
    while not stop.is_set():
        k += 1
        due = start + k * period
        delay = due - loop.time()
        if delay > 0:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), delay)
            if stop.is_set():
                break
        late = loop.time() - due
        if late > OVERRUN_S:
            board.loop_overruns += 1
        if late > MAX_BEHIND_TICKS * period:
            start = loop.time() - k * period
        board.advance(STEP_S)
        _flush(board, port)
        if duration_s is not None and board.time_s >= duration_s - 1e-9:
            break


def _flush(board: ProtocolBoard, port: _Port) -> None:
    data = board.read()
    if data:
        port.send(data)
    for text in board.take_status_texts():
        _log(f"{board.time_s:9.2f} {text}")


def main(argv: Sequence[str] | None = None) -> int:
    """``rover board`` on its own (``python -m rover.board_cmd SCENARIO --link URL``)."""
    parser = argparse.ArgumentParser(prog="rover")
    register(parser.add_subparsers(dest="command", required=True))
    try:  # argparse's usage errors are exit code 2 too, returned as the CLI's are
        args = parser.parse_args(["board", *(sys.argv[1:] if argv is None else argv)])
    except SystemExit as exc:
        return exc.code if isinstance(exc.code, int) else 2
    try:
        return run(args)
    except UsageError as exc:
        print(f"rover board: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
