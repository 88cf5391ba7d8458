"""``rover run`` does not need the simulator: nothing of ``sitl/`` is imported.

A real ``rover run`` is started under ``python -X importtime`` against a board (a
``rover board`` in its own process, over UDP), serves until it is ready, and is stopped
(as by Ctrl-C); every module it imported on the way is in its ``importtime`` lines.
None may be of ``sitl/`` but the bundled scenarios' index (``sitl`` and
``sitl.scenarios``: a directory listing, which ``rover``'s parser reads for the names
in ``rover sim --help`` and ``rover run`` for a bundled name).
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from sitl_process import READY_TIMEOUT_S, Child, free_port

pytestmark = pytest.mark.slow

#: What of sitl/ the command line may import: data, no simulator.
INDEX = {"sitl", "sitl.scenarios"}
IMPORT_LINE = re.compile(r"^import time:\s+\d+ \|\s+\d+ \| ( *)([\w.]+)\s*$")


def child(*argv: str, name: str) -> Child:
    process = subprocess.Popen(
        [sys.executable, *argv],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    return Child(process, name)


def imported(lines: list[str]) -> set[str]:
    return {m.group(2) for line in lines if (m := IMPORT_LINE.match(line))}


def test_rover_run_serving_a_board_imports_nothing_of_the_simulator(tmp_path: Path) -> None:
    port = free_port()
    board = child(
        "-m", "rover", "board", "square_ideal", "--link", f"udpout:127.0.0.1:{port}", name="board"
    )
    run = child(
        "-X", "importtime", "-m", "rover", "run", "--io", f"udpin:127.0.0.1:{port}",
        "--vehicle", "square_ideal", "--no-default-links",
        "--gcs", f"udpout:127.0.0.1:{free_port()}", "--no-web",
        "--state-dir", str(tmp_path / "state"),
        name="rover run",
    )  # fmt: skip
    try:
        run.expect(r"board: differential frame, GPS fix", READY_TIMEOUT_S)
        run.expect(r"^ready$", READY_TIMEOUT_S)
    finally:
        assert run.stop() == 0, "\n".join(run.lines[-40:])
        board.stop()
    modules = imported(run.lines)
    # The probe saw the vehicle being built and served (so it could see a sitl import).
    assert {
        "mavlink_bridge.node.startup",
        "mavlink_bridge.node.vehicle_node",
        "autopilot.ekf",
    } <= modules
    assert {"mavlink_bridge.node.runner", "autopilot.vehicle_description"} <= modules
    simulator = sorted(m for m in modules if m.split(".")[0] == "sitl" and m not in INDEX)
    assert simulator == [], f"rover run imported the simulator's {simulator}"
