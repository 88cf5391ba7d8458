"""Entry point of the ``rover`` console script.

Each subcommand lives in its own module with a ``register(subparsers)``
function that adds its parser and sets ``func`` to a callable taking the parsed
arguments and returning the process exit code.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence

from rover import (
    board_cmd,
    firmware_cmd,
    mission_cmd,
    monitor_cmd,
    replay_cmd,
    run_cmd,
    seed_cmd,
    signing_cmd,
    sim_cmd,
    sitl_cmd,
)
from rover.errors import UsageError

Register = Callable[["argparse._SubParsersAction[argparse.ArgumentParser]"], None]
COMMANDS: tuple[Register, ...] = (
    sitl_cmd.register,
    run_cmd.register,
    sim_cmd.register,
    replay_cmd.register,
    board_cmd.register,
    firmware_cmd.register,
    seed_cmd.register,
    mission_cmd.register,
    monitor_cmd.register,
    signing_cmd.register,
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="rover", description=__doc__.splitlines()[0])
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for register in COMMANDS:
        register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    func: Callable[[argparse.Namespace], int] = args.func
    try:
        return func(args)
    except UsageError as exc:
        print(f"rover {args.command}: error: {exc}", file=sys.stderr)
        return 2
