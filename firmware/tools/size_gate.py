"""Flash and RAM of a firmware ELF against a budget (``python firmware/tools/size_gate.py``).

Theory of operation
-------------------
``avr-size -A`` lists the ELF's sections. Flash is what the programmer writes:
``.text`` (code, vectors, PROGMEM tables) plus ``.data`` (the initial values copied
to RAM at start-up). Static RAM is ``.data`` + ``.bss`` + ``.noinit``; the stack
lives above it and is not counted here (measure it running, e.g. under simavr).
The gate prints both figures as a share of the device and exits 1 when either is
over its budget (a percentage of the device).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

FLASH_SECTIONS = (".text", ".data")
RAM_SECTIONS = (".data", ".bss", ".noinit")


@dataclass(frozen=True, slots=True, kw_only=True)
class Sizes:
    """Bytes of flash and of static RAM an ELF takes."""

    flash_bytes: int
    ram_bytes: int


@dataclass(frozen=True, slots=True, kw_only=True)
class Budget:
    """A device's flash and RAM, and the share of each a build may take (percent)."""

    flash_bytes: int
    ram_bytes: int
    flash_pct: float
    ram_pct: float


#: The boards' budgets (the Uno's is for reference: the firmware targets the Mega).
BUDGETS = {
    "mega": Budget(flash_bytes=262144, ram_bytes=8192, flash_pct=50.0, ram_pct=50.0),
    "uno": Budget(flash_bytes=32768, ram_bytes=2048, flash_pct=80.0, ram_pct=75.0),
}


def sections(elf: Path, avr_size: str = "avr-size") -> dict[str, int]:
    """Section name to size in bytes, from ``avr-size -A``."""
    out = subprocess.run(
        [avr_size, "-A", str(elf)], check=True, capture_output=True, text=True
    ).stdout
    sizes: dict[str, int] = {}
    for line in out.splitlines():
        parts = line.split()
        if len(parts) >= 2 and parts[0].startswith(".") and parts[1].isdigit():
            sizes[parts[0]] = int(parts[1])
    return sizes


def measure(elf: Path, avr_size: str = "avr-size") -> Sizes:
    found = sections(elf, avr_size)
    return Sizes(
        flash_bytes=sum(found.get(name, 0) for name in FLASH_SECTIONS),
        ram_bytes=sum(found.get(name, 0) for name in RAM_SECTIONS),
    )


def check(sizes: Sizes, budget: Budget) -> tuple[str, bool]:
    """The two report lines and whether both figures are within budget."""
    flash_pct = 100.0 * sizes.flash_bytes / budget.flash_bytes
    ram_pct = 100.0 * sizes.ram_bytes / budget.ram_bytes
    ok = flash_pct <= budget.flash_pct and ram_pct <= budget.ram_pct
    lines = (
        f"flash: {sizes.flash_bytes} B = {flash_pct:.1f} % of {budget.flash_bytes} B "
        f"(budget {budget.flash_pct:g} %)",
        f"ram:   {sizes.ram_bytes} B static = {ram_pct:.1f} % of {budget.ram_bytes} B "
        f"(budget {budget.ram_pct:g} %; the stack comes on top)",
    )
    return "\n".join(lines), ok


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("elf", type=Path)
    parser.add_argument("--board", choices=sorted(BUDGETS), default="mega")
    parser.add_argument("--avr-size", default="avr-size")
    parser.add_argument("--report-only", action="store_true", help="print, never fail")
    args = parser.parse_args(argv)
    text, ok = check(measure(args.elf, args.avr_size), BUDGETS[args.board])
    print(text)
    if args.report_only:
        return 0
    if not ok:
        print("size gate: OVER BUDGET", file=sys.stderr)
        return 1
    print("size gate: ok")
    return 0


if __name__ == "__main__":
    sys.exit(main())
