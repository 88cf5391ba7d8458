"""The web station inside ``rover sitl`` (and ``rover run``, which shares its start).

A real ``rover sitl --web 127.0.0.1:PORT`` (a free port, never the default 8080:
tests run in parallel) serves the page and its socket in its own event loop; a real
WebSocket client sees the vehicle, its position once a page is open, and SYSTEM_TIME
carrying the wall clock. The start's edge cases run ``rover sitl`` in the test's
process: a taken default address costs a line and the vehicle runs on; a taken
address asked for with ``--web`` is an error of one line; ``--no-web`` serves nothing.
"""

from __future__ import annotations

import asyncio
import json
import socket
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import aiohttp
import pytest
from sitl_process import free_port, running_sitl

from rover import web_cmd
from rover.cli import main

pytestmark = pytest.mark.slow  # real rover sitl processes

RECEIVE_S = 10.0
YEAR_2020_US = 1_577_836_800_000_000


@pytest.fixture()
def listening() -> Iterator[int]:
    """A loopback port some other program listens on."""
    with socket.create_server(("127.0.0.1", 0)) as sock:
        yield sock.getsockname()[1]


def _sitl(state: Path, *args: str) -> list[str]:
    return [
        "sitl", "--state-dir", str(state), "--no-default-links", "--gcs", "udpin:127.0.0.1:0",
        "--scenario", "square_ideal", "--no-tlog", "--no-board-log", "--speedup", "10",
        "--duration", "1", *args,
    ]  # fmt: skip


def test_a_taken_default_address_is_a_line_and_the_vehicle_runs_on(
    tmp_path: Path,
    listening: int,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    monkeypatch.setattr(web_cmd, "DEFAULT_LISTEN", f"127.0.0.1:{listening}")
    assert main(_sitl(tmp_path)) == 0
    out = capsys.readouterr().out
    lines = [line.strip() for line in out.splitlines() if line.strip().startswith("web:")]
    assert lines == [
        f"web:   not served: 127.0.0.1:{listening}: Address already in use (--web "
        "ADDR:PORT to serve it elsewhere, --no-web to leave it out)"
    ], out
    assert "\nready\n" in out and "rover sitl: stopped after" in out


def test_a_taken_address_asked_for_is_an_error(
    tmp_path: Path, listening: int, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(_sitl(tmp_path, "--web", f"127.0.0.1:{listening}")) == 1
    captured = capsys.readouterr()
    assert captured.err == (
        f"rover sitl: error: --web 127.0.0.1:{listening}: cannot listen: Address already in use\n"
    )
    assert "ready" not in captured.out


def test_no_web_serves_no_page(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    port = free_port(socket.SOCK_STREAM)
    monkeypatch.setattr(web_cmd, "DEFAULT_LISTEN", f"127.0.0.1:{port}")
    assert main(_sitl(tmp_path, "--no-web")) == 0
    assert "web:" not in capsys.readouterr().out
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", port))  # nobody took it


async def _first_located_state(url: str) -> dict[str, Any]:
    """The first state a page gets with a position and SYSTEM_TIME: the station asks
    for the streams only once a page is open."""
    async with (
        aiohttp.ClientSession() as session,
        session.ws_connect(url + "ws", headers={"Origin": url.rstrip("/")}) as ws,
    ):
        while True:
            message = await ws.receive(timeout=RECEIVE_S)
            state: dict[str, Any] = json.loads(message.data)["state"]
            if state.get("position") and state.get("system_time"):
                return state


def test_rover_sitl_serves_the_page_in_its_own_loop(tmp_path: Path) -> None:
    vehicle = free_port(socket.SOCK_STREAM)
    web = free_port(socket.SOCK_STREAM)
    with running_sitl(
        tmp_path / "state", "--gcs", f"tcpin:127.0.0.1:{vehicle}", "--web", f"127.0.0.1:{web}"
    ) as sitl:
        url = f"http://127.0.0.1:{web}/"
        assert f"  web:   {url}  (open it in a browser)" in sitl.banner
        links = [line for line in sitl.banner if line.strip().startswith("link:")]
        assert len(links) == 1  # the station's own link is not one to connect to
        located = asyncio.run(_first_located_state(url))
        assert located["connected"] is True and located["mode"]  # its heartbeat, its mode
        # SYSTEM_TIME carries a wall-clock stamp (the run's start plus the vehicle's time,
        # as ArduPilot's SITL), not 0: the page measures its lag against it.
        assert located["system_time"]["unix_us"] > YEAR_2020_US
