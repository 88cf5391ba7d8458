"""``rover sitl`` as a child process, for the integration tests with real clients."""

from __future__ import annotations

import contextlib
import os
import selectors
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

READY_TIMEOUT_S = 60.0


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    """A port on 127.0.0.1 nothing is bound to right now."""
    with socket.socket(socket.AF_INET, kind) as probe:
        probe.bind(("127.0.0.1", 0))
        port: int = probe.getsockname()[1]
        return port


class SitlProcess:
    def __init__(self, process: subprocess.Popen[str], banner: list[str]) -> None:
        self.process = process
        self.banner = banner

    def output_after_stop(self) -> str:
        out, _ = self.process.communicate(timeout=30)
        return out


@contextlib.contextmanager
def running_sitl(state_dir: Path, *args: str) -> Iterator[SitlProcess]:
    """Start ``rover sitl --no-default-links ARGS`` and wait for its "ready" line."""
    command = [
        sys.executable,
        "-m",
        "rover",
        "sitl",
        "--no-default-links",
        "--state-dir",
        str(state_dir),
        *args,
    ]
    process = subprocess.Popen(
        command,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    assert process.stdout is not None
    banner: list[str] = []
    selector = selectors.DefaultSelector()
    selector.register(process.stdout, selectors.EVENT_READ)
    deadline = time.monotonic() + READY_TIMEOUT_S
    try:
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0 or not selector.select(remaining):
                raise AssertionError(f"rover sitl not ready: {banner}")
            line = process.stdout.readline()
            if not line:
                raise AssertionError(f"rover sitl exited: {banner}")
            banner.append(line.rstrip())
            if line.strip() == "ready":
                break
        selector.close()
        yield SitlProcess(process, banner)
    finally:
        if process.poll() is None:
            process.send_signal(signal.SIGINT)
            try:
                process.wait(timeout=20)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
