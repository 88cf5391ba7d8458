"""The checks of command-line arguments: numbers from one table, paths before the run.

:data:`OPTIONS` holds every numeric option's :class:`Range` and :func:`number` is its
argparse ``type=``; :func:`check_output_file`, :func:`check_output_dir` and
:func:`check_input` check paths before a command runs. Each fault is one
:class:`~rover.errors.UsageError` line. See docs/architecture.md (command-line checks).
"""

from __future__ import annotations

import argparse
import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from autopilot.files import FileKind, FileLoadError, check_file
from rover.errors import UsageError

__all__ = [
    "OPTIONS",
    "Range",
    "check_input",
    "check_output_dir",
    "check_output_file",
    "integer",
    "number",
]


@dataclass(frozen=True, slots=True, kw_only=True)
class Range:
    """The values an option takes: ``low``..``high`` (``low_open``: ``low`` excluded)."""

    low: float
    high: float
    unit: str = ""
    low_open: bool = False
    integer: bool = False

    def text(self) -> str:
        unit = f" {self.unit}" if self.unit else ""
        low, high = _plain(self.low), _plain(self.high)
        kind = "an integer" if self.integer else "a number"
        left = "(" if self.low_open else "["
        return f"{kind} in {left}{low}, {high}]{unit}"

    def admits(self, value: float) -> bool:
        above = value > self.low if self.low_open else value >= self.low
        return above and value <= self.high


def _plain(value: float) -> str:
    return str(int(value)) if float(value).is_integer() else f"{value:g}"


_DAY_S = 86_400.0

#: The system id the ground-station commands speak as by default (QGroundControl's);
#: here rather than in rover.client_shell so that their help needs no link imported.
GCS_SYSTEM = 255

#: The range of every numeric option of every command, by the option's name.
OPTIONS: dict[str, Range] = {
    "--speedup": Range(low=0.0, high=1000.0, unit="x real time", low_open=True),
    "--duration": Range(low=0.0, high=30 * _DAY_S, unit="s", low_open=True),
    "--fix-timeout": Range(low=0.0, high=_DAY_S, unit="s", low_open=True),
    "--timeout": Range(low=0.0, high=_DAY_S, unit="s", low_open=True),
    "--seed": Range(low=0, high=2**32 - 1, integer=True),
    "--sysid": Range(low=1, high=254, integer=True),
    "--target-system": Range(low=1, high=254, integer=True),
    "--source-system": Range(low=1, high=255, integer=True),
    "--max-clients": Range(low=1, high=65_535, integer=True),
    "--segments": Range(low=2, high=10_000, integer=True),
}


def _parse(option: str, text: str, bound: Range) -> float:
    """``text`` as the number ``option`` takes, or argparse's error naming the range."""
    rule = bound.text()
    try:
        value = int(text, 10) if bound.integer else float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be {rule}, not {text!r}") from None
    if not (math.isfinite(value) and bound.admits(value)):
        raise argparse.ArgumentTypeError(f"must be {rule}, not {text!r}")
    return value


def number(option: str) -> Callable[[str], float]:
    """The argparse ``type=`` of the float option ``option`` (its range from OPTIONS)."""
    bound = OPTIONS[option]

    def parse(text: str) -> float:
        return float(_parse(option, text, bound))

    parse.__name__ = option  # argparse names the type in some of its messages
    return parse


def integer(option: str) -> Callable[[str], int]:
    """The argparse ``type=`` of the integer option ``option`` (its range from OPTIONS)."""
    bound = OPTIONS[option]
    assert bound.integer, option

    def parse(text: str) -> int:
        return int(_parse(option, text, bound))

    parse.__name__ = option
    return parse


def check_output_file(path: Path, option: str) -> None:
    """A file this command will write: its directory exists and is writable, and it is
    not a directory (checked before the run, so that a typo costs nothing)."""
    if path.is_dir():
        raise UsageError(f"{option} {path}: is a directory")
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise UsageError(f"{option} {path}: no directory {parent}")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise UsageError(f"{option} {path}: cannot write in {parent}")
    if path.exists() and not os.access(path, os.W_OK):
        raise UsageError(f"{option} {path}: not writable")


def check_output_dir(path: Path, option: str) -> None:
    """A directory this command writes into: made if missing, and writable."""
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"{option} {path}: cannot create: {exc.strerror or exc}") from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise UsageError(f"{option} {path}: cannot write in it")


def check_input(path: Path, kind: FileKind, option: str | None = None) -> None:
    """A file this command will read: a regular file within its kind's size limit."""
    try:
        check_file(path, kind)
    except FileLoadError as exc:
        raise UsageError(f"{option} {exc}" if option else str(exc)) from None
