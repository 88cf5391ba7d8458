"""Entry point of the ``rover`` console script.

Each subcommand lives in its own module with a ``register(subparsers)``
function that adds its parser and sets ``func`` to a callable taking the parsed
arguments and returning the process exit code.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable, Sequence

from autopilot.files import FileLoadError
from rover import (
    board_cmd,
    campaign_cmd,
    firmware_cmd,
    mission_cmd,
    monitor_cmd,
    replay_cmd,
    run_cmd,
    seed_cmd,
    signing_cmd,
    sim_cmd,
    sitl_cmd,
    tune_cmd,
    web_cmd,
)
from rover.errors import UsageError

Register = Callable[["argparse._SubParsersAction[argparse.ArgumentParser]"], None]
COMMANDS: tuple[Register, ...] = (
    sitl_cmd.register,
    run_cmd.register,
    sim_cmd.register,
    campaign_cmd.register,
    tune_cmd.register,
    replay_cmd.register,
    board_cmd.register,
    firmware_cmd.register,
    seed_cmd.register,
    mission_cmd.register,
    monitor_cmd.register,
    signing_cmd.register,
    web_cmd.register,
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="rover", description=__doc__.splitlines()[0])
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for register in COMMANDS:
        register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run one command; bad input is one line on stderr and exit code 2.

    A closed stdout (``rover sim … | head -1``) ends the process quietly, as Python's
    documentation of SIGPIPE recommends: stdout is pointed at /dev/null so that the
    interpreter's own flush at exit cannot fail again, and the exit code is 1.
    """
    try:
        parser = build_parser()
        given = list(sys.argv[1:] if argv is None else argv)
        if given[:2] == ["campaign", "compare"] and {"-h", "--help"} & set(given[2:]):
            from rover.campaign_cmd import compare_parser

            compare_parser().parse_args(["--help"])  # its own help: exits
        args = parser.parse_args(argv)
        func: Callable[[argparse.Namespace], int] = args.func
        try:
            code = func(args)
        except (UsageError, FileLoadError) as exc:
            print(f"rover {args.command}: error: {exc}", file=sys.stderr)
            code = 2
        sys.stdout.flush()  # a closed pipe is found here, not at the interpreter's exit
        return code
    except SystemExit:  # argparse's --help and usage errors: their output flushed too
        try:
            sys.stdout.flush()
        except BrokenPipeError:
            _stdout_to_devnull()
        raise
    except BrokenPipeError:
        _stdout_to_devnull()
        return 1


def _stdout_to_devnull() -> None:
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):  # a captured stdout (tests): nothing to do
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, fd)
    os.close(devnull)
