"""Sessions driven by MAVProxy and MAVSDK-Python themselves, not by our own station.

Each takes the peer's URL, runs the client against it and returns observations: for
MAVProxy the console lines it prints after each command (numbers that are counts of
what was loaded are kept, measurements are not), for MAVSDK the result of each call.
The client is stopped however the session ends.
"""

from __future__ import annotations

import asyncio
import contextlib
import re
import shutil
import subprocess
import tempfile
import threading
import time
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any, TypeVar

from bench.conformance.client import SessionError
from bench.conformance.sessions import HOME_ALT, HOME_LAT, HOME_LON, offset

T = TypeVar("T")
WAIT_S = 60.0


def waypoints_file(path: Path) -> None:
    """A QGC WPL 110 file: home and two waypoints 20 m away, as the other sessions fly."""
    a, b = offset(20.0, 0.0), offset(20.0, 15.0)
    rows = [
        (0, 1, 0, 16, HOME_LAT, HOME_LON, HOME_ALT),
        (1, 0, 3, 16, *a, 0.0),
        (2, 0, 3, 16, *b, 0.0),
    ]
    lines = ["QGC WPL 110"]
    for seq, current, frame, command, lat, lon, alt in rows:
        lines.append(
            f"{seq}\t{current}\t{frame}\t{command}\t0\t0\t0\t0\t{lat:.8f}\t{lon:.8f}\t{alt:.3f}\t1"
        )
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


class Console:
    """MAVProxy's merged output, line by line, with an expect cursor."""

    def __init__(self, process: subprocess.Popen[str]) -> None:
        self.process = process
        self.lines: list[str] = []
        self.cursor = 0
        self.changed = threading.Condition()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.process.stdout is not None
        for line in self.process.stdout:
            with self.changed:
                self.lines.append(line.rstrip("\n"))
                self.changed.notify_all()

    def send(self, command: str) -> None:
        assert self.process.stdin is not None
        self.process.stdin.write(command + "\n")
        self.process.stdin.flush()

    def expect(self, pattern: str, timeout_s: float) -> re.Match[str] | None:
        regex = re.compile(pattern)
        deadline = time.monotonic() + timeout_s
        with self.changed:
            while True:
                while self.cursor < len(self.lines):
                    line = self.lines[self.cursor]
                    self.cursor += 1
                    if match := regex.search(line):
                        return match
                remaining = deadline - time.monotonic()
                if remaining <= 0 or self.process.poll() is not None:
                    return None
                self.changed.wait(min(remaining, 0.5))


def wp_list(console: Console) -> str:
    """``wp list``: how many items, then each one's command, frame and current flag."""
    console.send("wp list")
    match = console.expect(r"Requesting (\d+) waypoints", WAIT_S)
    if match is None:
        return "no such line"
    rows = []
    for _ in range(int(match.group(1))):
        row = console.expect(r"^(?:\S+> )?(\d+) (\d+) .* cur=(\d) auto=(\d)", WAIT_S)
        if row is None:
            break
        rows.append(f"{row.group(1)}/{row.group(2)}/cur={row.group(3)}")
    return f"{match.group(1)} items: " + " ".join(rows)


def session_mavproxy(url: str) -> dict[str, str]:
    """MAVProxy headless: connect, fetch parameters, load and list a mission, modes."""
    executable = shutil.which("mavproxy.py")
    if executable is None:
        raise SessionError("mavproxy.py is not on PATH")
    seen: dict[str, str] = {}
    with tempfile.TemporaryDirectory(prefix="conformance-mavproxy-") as workdir:
        mission = Path(workdir) / "mission.waypoints"
        waypoints_file(mission)
        process = subprocess.Popen(
            [executable, f"--master={url}", "--no-state", "--cmd", "set moddebug 0"],
            cwd=workdir,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            bufsize=1,
        )
        console = Console(process)
        try:
            online = console.expect(r"online system 1|Detected vehicle 1:1", WAIT_S)
            seen["online"] = "online" if online else "never online"
            if online is None:
                return seen
            console.send("param fetch")
            match = console.expect(r"Received \d+ parameters.*", WAIT_S)
            seen["param_fetch"] = re.sub(r"\d+", "N", match.group(0)) if match else "no such line"
            # After MAVProxy's own download at connection, so an upload does not cross it.
            wp_list(console)  # what the vehicle holds depends on the sessions before
            for step, command, pattern in (
                ("wp_load", f"wp load {mission}", r"Got MISSION_ACK: TYPE_MISSION: \w+"),
                ("mode_hold", "mode HOLD", r"Got COMMAND_ACK: DO_SET_MODE: \w+"),
                ("mode_manual", "mode MANUAL", r"Got COMMAND_ACK: DO_SET_MODE: \w+"),
            ):
                console.send(command)
                match = console.expect(pattern, WAIT_S)
                seen[step] = match.group(0) if match else "no such line"
            seen["wp_list"] = wp_list(console)
            console.send("fence list")
            match = console.expect(r"Requesting \d+ fence|No geo.?fence|Saved \d+ fence", WAIT_S)
            seen["fence_list"] = match.group(0) if match else "no such line"
        finally:
            if process.poll() is None:
                process.terminate()
            try:
                process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
    return seen


def session_mavsdk(url: str) -> dict[str, str]:
    """MAVSDK-Python (native 4.x): discovery, identity, a parameter, mission_raw, hold."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # type: ignore[import-untyped]
    from mavsdk.asyncio.plugins.action import ActionAsync  # type: ignore[import-untyped]
    from mavsdk.asyncio.plugins.mission_raw import (  # type: ignore[import-untyped]
        MissionItem,
        MissionRawAsync,
    )
    from mavsdk.asyncio.plugins.param import ParamAsync  # type: ignore[import-untyped]

    host_port = url.removeprefix("tcp:")
    seen: dict[str, str] = {}
    loop = asyncio.new_event_loop()

    def run(awaitable: Awaitable[T], timeout_s: float = 20.0) -> T:
        return loop.run_until_complete(asyncio.wait_for(awaitable, timeout_s))

    def attempt(step: str, call: Callable[[], Awaitable[Any]], show: Callable[[Any], str]) -> Any:
        try:
            value = run(call())
        except Exception as error:  # MAVSDK raises its own error types with a result name
            seen[step] = f"error {type(error).__name__}: {_result_of(error)}"
            return None
        seen[step] = show(value)
        return value

    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        run(mavsdk.add_any_connection(f"tcpout://{host_port}"), 10.0)
        system = loop.run_until_complete(mavsdk.first_autopilot(timeout_s=WAIT_S))
        if system is None:
            seen["discovery"] = "no autopilot"
            return seen
        seen["discovery"] = "autopilot found"
        attempt("autopilot_type", system.autopilot_type, lambda v: str(v))
        attempt("vehicle_type", system.vehicle_type, lambda v: str(v))
        params = ParamAsync(system)
        attempt("get_param_float", lambda: params.get_param_float("WP_RADIUS"), lambda v: "ok")
        attempt("get_param_int", lambda: params.get_param_int("FS_ACTION"), lambda v: f"{v}")
        attempt("set_param_int", lambda: params.set_param_int("FS_ACTION", 2), lambda v: "ok")
        mission = MissionRawAsync(system)
        a, b = offset(20.0, 0.0), offset(20.0, 15.0)
        rows = [(0, HOME_LAT, HOME_LON, HOME_ALT), (3, *a, 0.0), (3, *b, 0.0)]
        items = [
            MissionItem(
                seq=seq, frame=frame, command=16, current=1 if seq == 0 else 0,
                autocontinue=1, param1=0, param2=0, param3=0, param4=0,
                x=round(lat * 1e7), y=round(lon * 1e7), z=alt, mission_type=0,
            )
            for seq, (frame, lat, lon, alt) in enumerate(rows)
        ]  # fmt: skip
        attempt("upload_mission", lambda: mission.upload_mission(items), lambda v: "ok")
        attempt(
            "download_mission",
            mission.download_mission,
            lambda v: f"{len(v)} items, commands {[i.command for i in v]}",
        )
        action = ActionAsync(system)
        attempt("hold", action.hold, lambda v: "ok")
    finally:
        mavsdk.destroy()
        with contextlib.suppress(Exception):
            loop.run_until_complete(loop.shutdown_default_executor())
        loop.close()
    return seen


def _result_of(error: BaseException) -> str:
    result = getattr(error, "_result", None) or getattr(error, "result", None)
    return str(getattr(result, "result", result) or error)


#: Sessions run by a real client of their own on the peer's URL.
CLIENT_SESSIONS: dict[str, Callable[[str], dict[str, str]]] = {
    "mavproxy": session_mavproxy,
    "mavsdk": session_mavsdk,
}
