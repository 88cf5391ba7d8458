"""The package as ``pip install .`` leaves it: a real non-editable install into a fresh
virtual environment, then the installed ``rover`` command run from outside and from
inside a checkout.

The checkout is a copy of this one's files (tracked and not ignored); the environment
sees the machine's packages (``--system-site-packages``) so only the project itself is
installed, and nothing of this checkout is on its path. Without the AVR toolchain the
build is skipped, except in CI (``CI`` set), where it fails.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import venv
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parent.parent
TOOLS = ("make", "avr-gcc", "avr-g++", "avr-size")


@dataclass(frozen=True, slots=True)
class Installed:
    checkout: Path
    rover: Path
    python: Path


def copy_checkout(target: Path) -> Path:
    """This checkout's files as a fresh clone has them (no build output, no caches)."""
    listed = subprocess.run(
        ["git", "-C", str(REPO), "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
        capture_output=True,
        check=True,
    ).stdout.split(b"\0")
    for name in filter(None, (os.fsdecode(n) for n in listed)):
        source = REPO / name
        if source.is_file():  # a file deleted but not yet staged is listed too
            (target / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source, target / name)
    return target


def clean_environment() -> dict[str, str]:
    """The environment without this checkout on the path."""
    return {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Installed]:
    root = tmp_path_factory.mktemp("packaging")
    checkout = copy_checkout(root / "clone")
    env_dir = root / "venv"
    venv.create(env_dir, system_site_packages=True, with_pip=True)
    python = env_dir / "bin" / "python"
    done = subprocess.run(
        [str(python), "-m", "pip", "install", "--no-deps", "--quiet", str(checkout)],
        capture_output=True,
        text=True,
        env=clean_environment(),
        cwd=root,
        check=False,
    )
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    yield Installed(checkout=checkout, rover=env_dir / "bin" / "rover", python=python)


def test_the_installed_package_is_not_the_checkout(installed: Installed, tmp_path: Path) -> None:
    where = subprocess.run(
        [str(installed.python), "-c", "import rover; print(rover.__file__)"],
        capture_output=True,
        text=True,
        env=clean_environment(),
        cwd=tmp_path,
        check=True,
    ).stdout.strip()
    assert Path(where).is_relative_to(installed.python.parent.parent), where
    assert "site-packages" in where


def test_firmware_build_outside_a_checkout_says_where_it_looked(
    installed: Installed, tmp_path: Path
) -> None:
    done = subprocess.run(
        [str(installed.rover), "firmware", "build"],
        capture_output=True,
        text=True,
        env=clean_environment(),
        cwd=tmp_path,
        check=False,
    )
    assert done.returncode == 2
    assert done.stdout == ""
    lines = done.stderr.splitlines()
    assert len(lines) == 1, done.stderr
    assert lines[0].startswith("rover firmware: error: no firmware sources")
    assert "site-packages" in lines[0] and str(tmp_path.resolve()) in lines[0]


def test_firmware_build_in_a_fresh_checkout_builds_it_there(installed: Installed) -> None:
    missing = [tool for tool in TOOLS if shutil.which(tool) is None]
    if missing:
        message = f"AVR toolchain missing: {', '.join(missing)}"
        if os.environ.get("CI"):
            pytest.fail(message + " (CI must install gcc-avr avr-libc arduino-core-avr)")
        pytest.skip(message)
    inside = installed.checkout / "docs"
    done = subprocess.run(
        [str(installed.rover), "firmware", "build", "--check-size"],
        capture_output=True,
        text=True,
        env={**clean_environment(), "PATH": f"{installed.python.parent}:{os.environ['PATH']}"},
        cwd=inside,
        check=False,
    )
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    elf = installed.checkout.resolve() / "firmware" / "build" / "mega" / "rover.elf"
    assert f"elf: {elf}" in done.stdout.splitlines()
    assert "size gate: ok" in done.stdout
    assert elf.is_file() and elf.with_suffix(".hex").is_file()
