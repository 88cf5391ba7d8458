"""``rover monitor URL``: a live terminal view of one vehicle's telemetry.

The view is :class:`mavlink_bridge.clients.monitor.MonitorState`'s; this module only decides
when and how it is printed. On a terminal it is redrawn in place about four times a
second (ANSI cursor home and clear); when stdout is not a terminal (a pipe, a log, a
test) a block of lines followed by a blank line is printed every second, and once more
at the end. It runs until Ctrl-C (exit 0), or for ``--duration`` seconds.
"""

from __future__ import annotations

import argparse
import math
import sys
from typing import TYPE_CHECKING, TextIO

from rover.errors import UsageError
from rover.options import GCS_SYSTEM, OPTIONS

if TYPE_CHECKING:  # the link, the codec and the monitor: imported when the command runs
    from mavlink_bridge.clients.monitor import MonitorState
    from mavlink_bridge.links.links import LinkUrl
    from mavlink_bridge.services.service import Outgoing
    from mavlink_bridge.wire.codec import Frame

__all__ = ["BLOCK_PERIOD_S", "CLEAR_SCREEN", "TTY_PERIOD_S", "MonitorView", "monitor", "register"]

#: Redraw period on a terminal (about 4 Hz).
TTY_PERIOD_S = 0.25
#: Period of the printed blocks when stdout is not a terminal.
BLOCK_PERIOD_S = 1.0
#: ANSI: cursor to the top left corner, then clear the screen.
CLEAR_SCREEN = "\x1b[H\x1b[2J"


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "monitor",
        help="live view of a vehicle's telemetry",
        description="Show a vehicle's link, mode, position, GPS, estimator, battery, "
        "waypoint, speed, sonars and messages, updated in place, until Ctrl-C.",
    )
    p.add_argument("url", metavar="URL", help="link, e.g. udpin:0.0.0.0:14550")
    p.add_argument("--sysid", type=int, metavar="N", help="the vehicle to watch (default: first)")
    p.add_argument(
        "--duration", type=float, metavar="S", help="stop after S seconds (default: run on)"
    )
    p.add_argument(
        "--source-system",
        type=int,
        default=GCS_SYSTEM,
        metavar="N",
        help=f"our system id (default: {GCS_SYSTEM}, as QGroundControl)",
    )
    p.set_defaults(func=run)


class MonitorView:
    """The monitor's state as a machine for the shell: its timer prints the view."""

    def __init__(self, state: MonitorState, out: TextIO, *, tty: bool, now: float) -> None:
        self.state = state
        self._out = out
        self._tty = tty
        self._period_s = TTY_PERIOD_S if tty else BLOCK_PERIOD_S
        # A terminal shows the (empty) view at once; a log gets a block once there is news.
        self._due_s = now if tty else now + self._period_s

    def receive(self, frame: Frame, link: str, now: float) -> None:
        self.state.receive(frame, now)

    def messages_to_send(self, now: float) -> list[Outgoing]:
        return []

    def next_deadline(self) -> float:
        return self._due_s

    def on_timer(self, now: float) -> None:
        if now < self._due_s:
            return
        self.show(now)
        following = self._due_s + self._period_s
        self._due_s = following if following > now else now + self._period_s

    def show(self, now: float) -> None:
        text = "\n".join(self.state.render(now)) + "\n"
        if self._tty:
            self._out.write(CLEAR_SCREEN + text)
        else:
            self._out.write(text + "\n")
        self._out.flush()


def _check(args: argparse.Namespace) -> tuple[LinkUrl, int | None, float | None, int]:
    from mavlink_bridge.links.links import parse_url

    try:
        url = parse_url(args.url)
    except ValueError as error:
        raise UsageError(str(error)) from None
    sysid: int | None = args.sysid
    if sysid is not None and not 1 <= sysid <= 254:
        raise UsageError(f"--sysid must be 1…254, not {sysid}")
    duration_s: float | None = args.duration
    if duration_s is not None and not (
        math.isfinite(duration_s) and OPTIONS["--duration"].admits(duration_s)
    ):
        raise UsageError(
            f"--duration must be a positive number of seconds, not {duration_s} "
            f"(at most {OPTIONS['--duration'].high:.0f})"
        )
    source: int = args.source_system
    if not 1 <= source <= 255:
        raise UsageError(f"--source-system must be 1…255, not {source}")
    return url, sysid, duration_s, source


def run(args: argparse.Namespace) -> int:
    url, sysid, duration_s, source = _check(args)
    import asyncio

    try:
        return asyncio.run(monitor(url, sysid=sysid, duration_s=duration_s, source_system=source))
    except KeyboardInterrupt:
        return 0  # Ctrl-C is how a monitor ends
    except BrokenPipeError:
        return 0  # the reader (head, less) has gone: nothing left to show


async def monitor(
    url: LinkUrl,
    *,
    sysid: int | None = None,
    duration_s: float | None = None,
    source_system: int = GCS_SYSTEM,
    out: TextIO | None = None,
    tty: bool | None = None,
) -> int:
    """Show the view on ``out`` (stdout) until cancelled or ``duration_s``; the exit code.

    ``tty`` None asks ``out`` whether it is a terminal.
    """
    from mavlink_bridge.clients.monitor import MonitorState
    from rover.client_shell import ClientShell

    stream = sys.stdout if out is None else out
    is_tty = stream.isatty() if tty is None else tty
    try:
        async with ClientShell(url, source_system=source_system) as shell:
            view = MonitorView(MonitorState(sysid), stream, tty=is_tty, now=shell.now())
            await shell.run(view, until=lambda: False, timeout_s=duration_s)
            view.show(shell.now())
    except OSError as error:
        if isinstance(error, BrokenPipeError):
            raise
        print(f"rover monitor: error: {error}", file=sys.stderr)
        return 1
    return 0
