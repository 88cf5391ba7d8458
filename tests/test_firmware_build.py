"""The AVR build of the board firmware: it compiles, fits its budget, and commits nothing generated.

The build runs ``make -C firmware`` with avr-g++ (Debian's gcc-avr) against the Arduino
AVR core; make's own dependencies keep a second run to a link check. Without the
toolchain these tests skip, except in CI (``CI`` set), where they fail.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import pytest

from rover import firmware_cmd
from rover.errors import UsageError

FIRMWARE_DIR = Path(__file__).resolve().parent.parent / "firmware"
REPO = FIRMWARE_DIR.parent
TOOLS = ("make", "avr-gcc", "avr-g++", "avr-size", "avr-nm")


def load_tool(name: str) -> ModuleType:
    """A script of firmware/tools (not a package) as a module."""
    spec = importlib.util.spec_from_file_location(name, FIRMWARE_DIR / "tools" / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


gen_mavlink = load_tool("gen_mavlink")
size_gate = load_tool("size_gate")


def require_toolchain() -> None:
    missing = [tool for tool in TOOLS if shutil.which(tool) is None]
    if missing:
        message = f"AVR toolchain missing: {', '.join(missing)}"
        if os.environ.get("CI"):
            pytest.fail(message + " (CI must install gcc-avr avr-libc arduino-core-avr)")
        pytest.skip(message)


def make(*targets: str) -> str:
    done = subprocess.run(
        ["make", "-C", str(FIRMWARE_DIR), *targets, f"PYTHON={sys.executable}"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    return done.stdout


@pytest.fixture(scope="module")
def mega_elf() -> Path:
    require_toolchain()
    make("mega")
    elf = FIRMWARE_DIR / "build" / "mega" / "rover.elf"
    assert elf.exists()
    assert elf.with_suffix(".hex").exists()
    return elf


@pytest.mark.slow
def test_mega_build_fits_its_budget(mega_elf: Path) -> None:
    out = make("size")
    assert "size gate: ok" in out
    sizes = size_gate.measure(mega_elf)
    assert 0 < sizes.flash_bytes <= 256 * 1024 // 2
    assert 0 < sizes.ram_bytes <= 8 * 1024 // 2


@pytest.mark.slow
def test_ackermann_build_fits_its_budget() -> None:
    require_toolchain()
    make("mega", "FRAME=ackermann")
    sizes = size_gate.measure(FIRMWARE_DIR / "build" / "mega-ackermann" / "rover.elf")
    text, ok = size_gate.check(sizes, size_gate.BUDGETS["mega"])
    assert ok, text


def test_size_gate_fails_over_budget(mega_elf: Path) -> None:
    sizes = size_gate.measure(mega_elf)
    tight = size_gate.Budget(
        flash_bytes=sizes.flash_bytes, ram_bytes=sizes.ram_bytes, flash_pct=99.0, ram_pct=100.0
    )
    text, ok = size_gate.check(sizes, tight)
    assert not ok
    assert f"flash: {sizes.flash_bytes} B" in text


def test_elf_has_the_interrupts_and_no_blocking_calls(mega_elf: Path) -> None:
    symbols = subprocess.run(
        ["avr-nm", "-C", str(mega_elf)], capture_output=True, text=True, check=True
    ).stdout
    defined = {line.split()[-1] for line in symbols.splitlines() if " T " in line}
    # ATmega2560 vectors: INT4 5, INT5 6 (encoders), PCINT2 11 (echoes), USART0 RX/UDRE
    # 25/26 (link), USART1 RX/UDRE 36/37 (GPS), TWI 39 (I2C)
    for vector in (5, 6, 11, 25, 26, 36, 37, 39):
        assert f"__vector_{vector}" in defined
    for blocking in ("pulseIn", "pulseInLong", "delay"):
        assert not re.search(rf"\b{blocking}\b", symbols), blocking
    assert "hw_early_reset_cause" in defined  # MCUSR read in .init3


def test_message_entry_table_matches_mavgen(mega_elf: Path) -> None:
    mavlink_dir = FIRMWARE_DIR / "build" / "mavlink"
    common_h = (mavlink_dir / "common" / "common.h").read_text()
    found = re.search(r"#define MAVLINK_MESSAGE_CRCS \{(.*)\}\n", common_h)
    assert found is not None
    mavgen_entries = {
        int(m[0]): tuple(int(v) for v in m)
        for m in re.findall(r"\{(\d+), (\d+), (\d+), (\d+), (\d+), (\d+), (\d+)\}", found.group(1))
    }
    ours = (mavlink_dir / "rover_msg_entries.h").read_text()
    full = re.findall(r"\{(\d+), (\d+), (\d+), (\d+), (\d+), (\d+), (\d+)\},\s+// (\w+)", ours)
    assert {name for *_, name in full} == set(gen_mavlink.USED_MESSAGES)
    for *values, _name in full:
        entry = tuple(int(v) for v in values)
        assert mavgen_entries[entry[0]] == entry
    crcs = re.findall(r"^\s+(\d+), (\d+), (\d+),  // \w+$", ours, re.MULTILINE)
    assert {int(lo) | int(hi) << 8: int(crc) for lo, hi, crc in crcs} == {
        msg_id: entry[1] for msg_id, entry in mavgen_entries.items()
    }
    # the full table (about 2 KB) is not what the board keeps: it is not linked in
    assert len(mavgen_entries) * 10 > 2000


def test_generated_headers_and_builds_are_not_committed() -> None:
    if shutil.which("git") is None or not (REPO / ".git").exists():
        pytest.skip("not a git checkout")
    tracked = subprocess.run(
        ["git", "-C", str(REPO), "ls-files", "firmware"], capture_output=True, text=True, check=True
    ).stdout.split()
    assert not [p for p in tracked if p.startswith("firmware/build/")]
    assert not [p for p in tracked if re.search(r"mavlink_msg_\w+\.h$|mavlink_helpers\.h$", p)]
    ignored = subprocess.run(
        ["git", "-C", str(REPO), "check-ignore", "-q", "firmware/build/mavlink/common/mavlink.h"],
        check=False,
    )
    assert ignored.returncode == 0
    assert (FIRMWARE_DIR / ".gitignore").read_text().split() == ["build/"]


def test_rover_firmware_build_prints_the_sizes(capfd: pytest.CaptureFixture[str]) -> None:
    require_toolchain()
    args = argparse.Namespace(board="mega", frame="differential", check_size=True)
    assert firmware_cmd.run(args) == 0
    out = capfd.readouterr().out
    assert re.search(r"flash: \d+ B = [\d.]+ % of 262144 B", out)
    assert re.search(r"ram: +\d+ B static", out)
    assert "size gate: ok" in out
    assert str(firmware_cmd.elf_path(FIRMWARE_DIR, "mega", "differential")) in out


def test_rover_firmware_parser() -> None:
    parser = argparse.ArgumentParser(prog="rover")
    firmware_cmd.register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["firmware", "build", "--check-size", "--frame", "ackermann"])
    assert (args.board, args.frame, args.check_size, args.func) == (
        "mega",
        "ackermann",
        True,
        firmware_cmd.run,
    )


def fake_checkout(root: Path) -> Path:
    """A directory holding what makes ``firmware/`` the firmware's sources."""
    for marker in firmware_cmd.SOURCE_MARKERS:
        (root / "firmware" / marker).parent.mkdir(parents=True, exist_ok=True)
        (root / "firmware" / marker).write_text("")
    return root / "firmware"


def test_the_sources_are_found_beside_the_package_first(tmp_path: Path) -> None:
    # Run from this checkout (PYTHONPATH or an editable install): its own firmware/.
    fake_checkout(tmp_path)
    assert firmware_cmd.find_firmware(tmp_path) == FIRMWARE_DIR


def test_installed_the_sources_are_found_from_the_checkout_it_runs_in(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Installed (site-packages has no firmware/): the checkout of the current directory.
    site = tmp_path / "site-packages"
    site.mkdir()
    monkeypatch.setattr(firmware_cmd, "PACKAGE_PARENT", site)
    sources = fake_checkout(tmp_path / "clone")
    (tmp_path / "clone" / "docs" / "images").mkdir(parents=True)
    assert firmware_cmd.find_firmware(tmp_path / "clone") == sources
    assert firmware_cmd.find_firmware(tmp_path / "clone" / "docs" / "images") == sources
    # A firmware/ that is not ours is not taken.
    (tmp_path / "other" / "firmware").mkdir(parents=True)
    (tmp_path / "other" / "firmware" / "Makefile").write_text("all:\n")
    with pytest.raises(UsageError) as refused:
        firmware_cmd.find_firmware(tmp_path / "other")
    message = str(refused.value)
    assert "\n" not in message
    assert f"not beside the installed package ({site})" in message
    assert f"nor in {tmp_path / 'other'} or a directory above it" in message


def test_the_readme_offers_the_boards_the_command_builds() -> None:
    readme = (REPO / "README.md").read_text()
    offered = re.findall(r"rover firmware build \[--board ([\w|]+)\]", readme)
    assert offered, "the README names no board for rover firmware build"
    for choices in offered:
        assert tuple(choices.split("|")) == firmware_cmd.BOARDS
