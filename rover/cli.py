"""Entry point of the ``rover`` console script.

Each subcommand lives in its own module with a ``register(subparsers)``
function that adds its parser and sets ``func`` to a callable taking the parsed
arguments and returning the process exit code.
"""

from __future__ import annotations

import argparse
import gc
import importlib
import os
import sys
from collections.abc import Callable, Sequence
from typing import NoReturn

from autopilot.files import FileLoadError
from rover.errors import UsageError

#: The commands in the order ``rover --help`` lists them; ``rover NAME`` is the module
#: ``rover.NAME_cmd``, whose ``register(subparsers)`` adds its parser.
COMMANDS = (
    "sitl",
    "run",
    "sim",
    "campaign",
    "tune",
    "replay",
    "board",
    "firmware",
    "seed",
    "mission",
    "monitor",
    "signing",
    "web",
)


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The whole command line, or with ``only`` the parser of that one command alone,
    so that ``rover sim`` does not import the modules of the twelve others."""
    parser = argparse.ArgumentParser(prog="rover", description=__doc__.splitlines()[0])
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMANDS:
        if only is None or name == only:
            importlib.import_module(f"rover.{name}_cmd").register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run one command; bad input is one line on stderr and exit code 2.

    A closed stdout (``rover sim … | head -1``) ends the process quietly, as Python's
    documentation of SIGPIPE recommends: stdout is pointed at /dev/null so that the
    interpreter's own flush at exit cannot fail again, and the exit code is 1.
    """
    try:
        given = list(sys.argv[1:] if argv is None else argv)
        # A known command builds its own parser alone; anything else (no command, an
        # unknown one, an option first) the whole line, for its listing and its errors.
        parser = build_parser(given[0] if given and given[0] in COMMANDS else None)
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


def run() -> NoReturn:
    """The process: :func:`main`, then exit with its code.

    Before the interpreter's finalization, every object is moved out of the cycle
    collector's reach (``gc.freeze``): finalization would otherwise run full collections
    over all of them (70–120 ms after ``rover sim``, with the run's log in memory), to
    free memory the process hands back at exit anyway. A command has closed what it
    wrote by then, and reference counting still frees everything not in a cycle.
    """
    code = main()
    gc.freeze()
    sys.exit(code)


def _stdout_to_devnull() -> None:
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):  # a captured stdout (tests): nothing to do
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, fd)
    os.close(devnull)
