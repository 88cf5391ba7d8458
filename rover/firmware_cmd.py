"""``rover firmware build``: the board's firmware, built with ``make`` and sized.

Runs ``make -C firmware mega [FRAME=ackermann]`` (avr-g++ from Debian's gcc-avr, the
Arduino AVR core from arduino-core-avr), then prints the ELF's flash and static RAM
(``firmware/tools/size_gate.py``); with ``--check-size`` it fails when either is over
the board's budget. The output is ``firmware/build/<board>[-ackermann]/rover.elf`` and
``.hex``; firmware/README.md has the avrdude line that flashes it.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
from pathlib import Path

from rover.errors import UsageError

FIRMWARE_DIR = Path(__file__).resolve().parent.parent / "firmware"
BOARDS = ("mega",)
FRAMES = ("differential", "ackermann")
TOOLS = ("make", "avr-gcc", "avr-g++", "avr-size")


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "firmware",
        help="build the board's firmware",
        description="Build the board's firmware (Arduino Mega 2560) and print its size.",
    )
    actions = p.add_subparsers(dest="firmware_command", required=True, metavar="ACTION")
    build = actions.add_parser("build", help="compile the firmware and print flash and RAM")
    build.add_argument("--board", choices=BOARDS, default="mega")
    build.add_argument("--frame", choices=FRAMES, default="differential")
    build.add_argument(
        "--check-size", action="store_true", help="fail when flash or RAM is over budget"
    )
    build.set_defaults(func=run)


def elf_path(board: str, frame: str) -> Path:
    suffix = "" if frame == "differential" else f"-{frame}"
    return FIRMWARE_DIR / "build" / f"{board}{suffix}" / "rover.elf"


def run(args: argparse.Namespace) -> int:
    if not (FIRMWARE_DIR / "Makefile").exists():
        raise UsageError(f"no firmware sources at {FIRMWARE_DIR}")
    missing = [tool for tool in TOOLS if shutil.which(tool) is None]
    if missing:
        raise UsageError(
            f"missing {', '.join(missing)}: apt-get install gcc-avr avr-libc arduino-core-avr"
        )
    make = ["make", "-C", str(FIRMWARE_DIR), args.board, f"FRAME={args.frame}"]
    built = subprocess.run([*make, f"PYTHON={sys.executable}"], capture_output=True, text=True)
    if built.returncode != 0:
        print(built.stdout[-4000:], end="")
        print(built.stderr[-4000:], end="", file=sys.stderr)
        print("rover firmware: the build failed", file=sys.stderr)
        return 1
    elf = elf_path(args.board, args.frame)
    from sitl.firmware_board import FirmwareFileError, check_firmware

    try:  # what `rover sitl --firmware` will take: the build's own ELF, for the AVR
        check_firmware(elf)
    except FirmwareFileError as exc:
        print(f"rover firmware: the build made no AVR firmware: {exc}", file=sys.stderr)
        return 1
    gate = [sys.executable, str(FIRMWARE_DIR / "tools" / "size_gate.py"), "--board", args.board]
    if not args.check_size:
        gate.append("--report-only")
    sized = subprocess.run([*gate, str(elf)], check=False)
    print(f"elf: {elf}")
    print(f"hex: {elf.with_suffix('.hex')}")
    return sized.returncode
