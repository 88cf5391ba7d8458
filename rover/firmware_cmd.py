"""``rover firmware build``: the board's firmware, built with ``make`` and sized.

Runs ``make -C firmware mega [FRAME=ackermann]`` (avr-g++ from Debian's gcc-avr, the
Arduino AVR core from arduino-core-avr), then prints the ELF's flash and static RAM
(``firmware/tools/size_gate.py``); with ``--check-size`` it fails when either is over
the board's budget. The output is ``firmware/build/<board>[-ackermann]/rover.elf`` and
``.hex``; firmware/README.md has the avrdude line that flashes it.

The sources are not installed with the package: they are taken from the checkout the
package runs from (a clone on the path, or an editable install), else from the
checkout the command is run in (the current directory or one above it holding
``firmware/``), and the build goes into that checkout.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
from pathlib import Path

from rover.errors import UsageError

#: The directory above the package: a checkout when the code runs from one.
PACKAGE_PARENT = Path(__file__).resolve().parent.parent
#: Files that make a directory the firmware's sources (not just any ``firmware/``).
SOURCE_MARKERS = ("Makefile", "PROTOCOL.md", "tools/size_gate.py")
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


def is_firmware_dir(path: Path) -> bool:
    return all((path / marker).is_file() for marker in SOURCE_MARKERS)


def find_firmware(cwd: Path | None = None) -> Path:
    """The firmware sources' directory: beside the package, else in ``cwd`` (the current
    directory) or the nearest directory above it with them; a one-line error naming
    where it looked when there are none."""
    here = (Path.cwd() if cwd is None else cwd).resolve()
    for place in (PACKAGE_PARENT, here, *here.parents):
        if is_firmware_dir(place / "firmware"):
            return place / "firmware"
    raise UsageError(
        f"no firmware sources (firmware/Makefile): not beside the installed package "
        f"({PACKAGE_PARENT}) nor in {here} or a directory above it; "
        "run it inside the project's checkout"
    )


def elf_path(firmware: Path, board: str, frame: str) -> Path:
    suffix = "" if frame == "differential" else f"-{frame}"
    return firmware / "build" / f"{board}{suffix}" / "rover.elf"


def run(args: argparse.Namespace) -> int:
    firmware = find_firmware()
    missing = [tool for tool in TOOLS if shutil.which(tool) is None]
    if missing:
        raise UsageError(
            f"missing {', '.join(missing)}: apt-get install gcc-avr avr-libc arduino-core-avr"
        )
    make = ["make", "-C", str(firmware), args.board, f"FRAME={args.frame}"]
    built = subprocess.run([*make, f"PYTHON={sys.executable}"], capture_output=True, text=True)
    if built.returncode != 0:
        print(built.stdout[-4000:], end="")
        print(built.stderr[-4000:], end="", file=sys.stderr)
        print("rover firmware: the build failed", file=sys.stderr)
        return 1
    elf = elf_path(firmware, args.board, args.frame)
    from sitl.firmware_board import FirmwareFileError, check_firmware

    try:  # what `rover sitl --firmware` will take: the build's own ELF, for the AVR
        check_firmware(elf)
    except FirmwareFileError as exc:
        print(f"rover firmware: the build made no AVR firmware: {exc}", file=sys.stderr)
        return 1
    gate = [sys.executable, str(firmware / "tools" / "size_gate.py"), "--board", args.board]
    if not args.check_size:
        gate.append("--report-only")
    sized = subprocess.run([*gate, str(elf)], check=False)
    print(f"elf: {elf}")
    print(f"hex: {elf.with_suffix('.hex')}")
    return sized.returncode
