"""Shared pieces of the MAVLink benchmarks: the vehicle, a reference responder, pymavlink peers.

:func:`running_child` starts ``rover sitl`` or the reference responder
(:class:`ReferenceVehicle`, the simplest correct vehicle side of the mission and
parameter protocols, on pymavlink alone) as a child process, both sending to the client
with ``udpout``. Run the responder alone with
``python -m bench.mavlink_common --udpout 127.0.0.1:14550``. What it answers is in
docs/benches.md. These helpers only measure.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import select
import signal
import socket
import statistics
import subprocess
import sys
import threading
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink is imported anywhere

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

READY_TIMEOUT_S = 60.0
STOP_TIMEOUT_S = 20.0
GCS_SYSTEM = 255
GCS_COMPONENT = 190
VEHICLE_SYSTEM = 1
VEHICLE_COMPONENT = 1

_MAV_TYPE_GROUND_ROVER = mavlink.MAV_TYPE_GROUND_ROVER
_MAV_AUTOPILOT_ARDUPILOTMEGA = mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
_MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
_MAV_STATE_STANDBY = mavlink.MAV_STATE_STANDBY
_ROVER_MODE_HOLD = mavlink.ROVER_MODE_HOLD
_CAPABILITIES = 8192 | 4 | 8 | 131072  # MAVLINK2, MISSION_INT, COMMAND_INT, C-cast
_FLIGHT_SW_VERSION = (4 << 24) | (5 << 16)  # 4.5.0, type 0 (DEV)
_MAV_CMD_SET_MESSAGE_INTERVAL = mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
_MAV_CMD_REQUEST_MESSAGE = mavlink.MAV_CMD_REQUEST_MESSAGE
_MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES = mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES
_MSG_AUTOPILOT_VERSION = mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION
_MAV_RESULT_ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
_MAV_RESULT_UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
_MAV_PARAM_TYPE_REAL32 = mavlink.MAV_PARAM_TYPE_REAL32
_MISSION_ACCEPTED = mavlink.MAV_MISSION_ACCEPTED
_MISSION_ERROR = mavlink.MAV_MISSION_ERROR
_HEARTBEAT_PERIOD_S = 1.0


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    """A port on 127.0.0.1 nothing is bound to right now."""
    with socket.socket(socket.AF_INET, kind) as probe:
        probe.bind(("127.0.0.1", 0))
        port: int = probe.getsockname()[1]
        return port


def rss_mb(pid: int | str = "self") -> float | None:
    """A process's resident memory (MB) from /proc (Linux); None when it cannot be read."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except (OSError, ValueError, IndexError):
        return None
    return None


def median(values: Sequence[float]) -> float:
    """The median, NaN for no values (a transfer that never completed)."""
    return statistics.median(values) if values else float("nan")


def ratio(a: float, b: float) -> float:
    """a / b, NaN when b is zero or either is NaN."""
    return a / b if b > 0 and a == a else float("nan")


# ---------------------------------------------------------------------------------------
# Child processes


class Child:
    """A started child process; a thread keeps reading what it prints (stdout and stderr).

    The reading never stops while the child lives, so a chatty child never blocks on a
    full pipe; ``banner`` is what it printed up to ``ready``, :meth:`output` all of it.
    """

    def __init__(self, process: subprocess.Popen[bytes]) -> None:
        self.process = process
        self.lines: list[str] = []
        self.ready = threading.Event()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.process.stdout is not None
        for raw in self.process.stdout:
            line = raw.decode(errors="replace").rstrip()
            self.lines.append(line)
            if line.strip() == "ready":
                self.ready.set()
        self.ready.set()  # exited: whoever waits must not wait for ever

    @property
    def banner(self) -> list[str]:
        lines = list(self.lines)
        return lines[: lines.index("ready")] if "ready" in lines else lines

    def output(self) -> list[str]:
        """Everything it printed (complete once it has stopped)."""
        self._reader.join(timeout=STOP_TIMEOUT_S)
        return list(self.lines)


@contextlib.contextmanager
def running_child(command: Sequence[str]) -> Iterator[Child]:
    """Start ``command``, wait for its ``ready`` line, SIGINT it on the way out."""
    process = subprocess.Popen(
        list(command),
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    child = Child(process)
    try:
        if not child.ready.wait(READY_TIMEOUT_S) or "ready" not in child.lines:
            state = "exited" if process.poll() is not None else "not ready"
            raise RuntimeError(f"{' '.join(command[2:4])} {state}: {child.lines}")
        yield child
    finally:
        stop_child(process)
        child.output()


def stop_child(process: subprocess.Popen[bytes]) -> None:
    """SIGINT, then wait; kill only if it does not stop in time."""
    if process.poll() is None:
        process.send_signal(signal.SIGINT)
        try:
            process.wait(timeout=STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


def sitl_command(state_dir: Path, *args: str) -> list[str]:
    """``rover sitl`` with only the links in ARGS, its state in ``state_dir``, no tlog."""
    return [
        sys.executable,
        "-m",
        "rover",
        "sitl",
        "--no-default-links",
        "--no-web",
        "--no-tlog",
        "--state-dir",
        str(state_dir),
        *args,
    ]


def reference_command(udpout_port: int, *, params: int = 0) -> list[str]:
    """The reference responder sending to 127.0.0.1:``udpout_port``."""
    return [
        sys.executable,
        "-m",
        "bench.mavlink_common",
        "--udpout",
        f"127.0.0.1:{udpout_port}",
        "--params",
        str(params),
    ]


# ---------------------------------------------------------------------------------------
# pymavlink ground stations


def pymavlink_gcs(url: str) -> Any:
    """A pymavlink connection as a ground station (255/190, MAVLink 2)."""
    # mavutil picks its dialect when first imported; if something imported it before
    # MAVLINK20 was set, it would speak MAVLink 1. Choosing again reads the variable.
    os.environ["MAVLINK20"] = "1"
    mavutil.set_dialect("ardupilotmega")
    conn = mavutil.mavlink_connection(
        url, source_system=GCS_SYSTEM, source_component=GCS_COMPONENT, autoreconnect=False
    )
    return conn


def wait_vehicle(conn: Any, timeout_s: float = 10.0) -> int:
    """Wait for a compid-1 HEARTBEAT; the vehicle's system id."""
    deadline = time.monotonic() + timeout_s
    while (remaining := deadline - time.monotonic()) > 0:
        msg = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=remaining)
        if msg is not None and msg.get_srcComponent() == VEHICLE_COMPONENT:
            system: int = msg.get_srcSystem()
            return system
    raise TimeoutError(f"no vehicle heartbeat on {conn.address} within {timeout_s} s")


def send_gcs_heartbeat(conn: Any) -> None:
    conn.mav.heartbeat_send(6, 8, 0, 0, 4)  # GCS, INVALID autopilot, active


# ---------------------------------------------------------------------------------------
# The reference responder


class _SocketFile:
    """What pymavlink's ``MAVLink`` writes to: one UDP socket, one destination."""

    def __init__(self, sock: socket.socket, destination: tuple[str, int]) -> None:
        self.sock = sock
        self.destination = destination

    def write(self, data: bytes) -> None:
        with contextlib.suppress(OSError):  # nobody listening yet: keep going
            self.sock.sendto(data, self.destination)


class ReferenceVehicle:
    """The minimal vehicle side of the mission and parameter protocols (see module doc)."""

    def __init__(self, out: Any, *, params: int = 0, system_id: int = VEHICLE_SYSTEM) -> None:
        self.mav = mavlink.MAVLink(out, srcSystem=system_id, srcComponent=VEHICLE_COMPONENT)
        self.system_id = system_id
        self.plans: dict[int, list[Any]] = {0: [], 1: [], 2: []}
        self.upload: tuple[int, int, list[Any]] | None = None  # mission_type, count, items
        self.param_names = [f"REF_P{i:04d}" for i in range(params)]
        self.frames_in = 0
        self.bad_frames = 0

    def heartbeat(self) -> None:
        self.mav.heartbeat_send(
            _MAV_TYPE_GROUND_ROVER,
            _MAV_AUTOPILOT_ARDUPILOTMEGA,
            _MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            _ROVER_MODE_HOLD,
            _MAV_STATE_STANDBY,
        )

    def data_in(self, data: bytes) -> None:
        try:
            messages = self.mav.parse_buffer(data) or ()
        except mavlink.MAVError:
            self.bad_frames += 1
            return
        for msg in messages:
            self.frames_in += 1
            self.handle(msg)

    def _for_us(self, msg: Any) -> bool:
        system = getattr(msg, "target_system", 0)
        component = getattr(msg, "target_component", 0)
        return system in (0, self.system_id) and component in (0, VEHICLE_COMPONENT)

    def handle(self, msg: Any) -> None:
        kind = msg.get_type()
        handler = getattr(self, f"handle_{kind.lower()}", None)
        if handler is not None and self._for_us(msg):
            handler(msg)

    # -- missions ----------------------------------------------------------------------

    def handle_mission_count(self, msg: Any) -> None:
        mission_type = msg.mission_type
        if mission_type not in self.plans:
            self._mission_ack(msg, 3, mission_type)
        elif msg.count == 0:
            self.plans[mission_type] = []
            self.upload = None
            self._mission_ack(msg, _MISSION_ACCEPTED, mission_type)
        else:
            self.upload = (mission_type, msg.count, [])
            self._request(msg, 0, mission_type)

    def handle_mission_item_int(self, msg: Any) -> None:
        if self.upload is None:
            return
        mission_type, count, items = self.upload
        if msg.mission_type != mission_type or msg.seq != len(items):
            self._request(msg, len(items), mission_type)
            return
        items.append(msg)
        if len(items) < count:
            self._request(msg, len(items), mission_type)
        else:
            self.plans[mission_type] = items
            self.upload = None
            self._mission_ack(msg, _MISSION_ACCEPTED, mission_type)

    def handle_mission_request_list(self, msg: Any) -> None:
        mission_type = msg.mission_type
        count = len(self.plans.get(mission_type, ()))
        self.mav.mission_count_send(
            msg.get_srcSystem(), msg.get_srcComponent(), count, mission_type
        )

    def handle_mission_request_int(self, msg: Any) -> None:
        items = self.plans.get(msg.mission_type)
        if items is None or not 0 <= msg.seq < len(items):
            self._mission_ack(msg, _MISSION_ERROR, msg.mission_type)
            return
        i = items[msg.seq]
        self.mav.mission_item_int_send(
            msg.get_srcSystem(),
            msg.get_srcComponent(),
            i.seq,
            i.frame,
            i.command,
            i.current,
            i.autocontinue,
            i.param1,
            i.param2,
            i.param3,
            i.param4,
            i.x,
            i.y,
            i.z,
            i.mission_type,
        )

    handle_mission_request = handle_mission_request_int

    def handle_mission_clear_all(self, msg: Any) -> None:
        for mission_type in self.plans:
            if msg.mission_type in (mission_type, 255):
                self.plans[mission_type] = []
        self._mission_ack(msg, _MISSION_ACCEPTED, msg.mission_type)

    def _request(self, msg: Any, seq: int, mission_type: int) -> None:
        self.mav.mission_request_int_send(
            msg.get_srcSystem(), msg.get_srcComponent(), seq, mission_type
        )

    def _mission_ack(self, msg: Any, result: int, mission_type: int) -> None:
        self.mav.mission_ack_send(msg.get_srcSystem(), msg.get_srcComponent(), result, mission_type)

    # -- commands ----------------------------------------------------------------------

    def handle_command_long(self, msg: Any) -> None:
        command = msg.command
        wants_version = command == _MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES or (
            command == _MAV_CMD_REQUEST_MESSAGE and round(msg.param1) == _MSG_AUTOPILOT_VERSION
        )
        if wants_version or command == _MAV_CMD_SET_MESSAGE_INTERVAL:
            result = _MAV_RESULT_ACCEPTED
        else:
            result = _MAV_RESULT_UNSUPPORTED
        self.mav.command_ack_send(
            command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
        )
        if wants_version:
            self.mav.autopilot_version_send(
                _CAPABILITIES,
                _FLIGHT_SW_VERSION,
                0,
                0,
                0,
                b"00000000",
                b"00000000",
                b"00000000",
                0,
                0,
                0x5245460000000001,  # "REF", stable
            )

    handle_command_int = handle_command_long

    # -- parameters --------------------------------------------------------------------

    def handle_param_request_list(self, msg: Any) -> None:
        for index in range(len(self.param_names)):
            self._param_value(index)

    def handle_param_request_read(self, msg: Any) -> None:
        index = msg.param_index
        if index < 0:
            name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else ""
            index = self.param_names.index(name) if name in self.param_names else -1
        if 0 <= index < len(self.param_names):
            self._param_value(index)

    def _param_value(self, index: int) -> None:
        self.mav.param_value_send(
            self.param_names[index].encode(),
            float(index),
            _MAV_PARAM_TYPE_REAL32,
            len(self.param_names),
            index,
        )


def serve_reference(destination: tuple[str, int], *, params: int) -> None:
    """Run the reference responder until SIGINT or SIGTERM (prints ``ready`` first)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        sock.setblocking(False)
        vehicle = ReferenceVehicle(_SocketFile(sock, destination), params=params)
        print(
            f"reference responder: udpout:{destination[0]}:{destination[1]} from "
            f"127.0.0.1:{sock.getsockname()[1]}, {params} parameters",
            flush=True,
        )
        print("ready", flush=True)
        next_heartbeat = time.monotonic()
        while True:
            now = time.monotonic()
            if now >= next_heartbeat:
                vehicle.heartbeat()
                next_heartbeat = now + _HEARTBEAT_PERIOD_S
            readable, _, _ = select.select([sock], [], [], max(0.0, next_heartbeat - now))
            while readable:
                try:
                    data = sock.recv(65536)
                except (BlockingIOError, ConnectionRefusedError):
                    break
                vehicle.data_in(data)


def _stop_on_sigterm(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def main() -> None:
    parser = argparse.ArgumentParser(description="the reference mission/parameter responder")
    parser.add_argument("--udpout", required=True, metavar="HOST:PORT")
    parser.add_argument("--params", type=int, default=0)
    args = parser.parse_args()
    host, _, port = args.udpout.rpartition(":")
    signal.signal(signal.SIGTERM, _stop_on_sigterm)
    with contextlib.suppress(KeyboardInterrupt):
        serve_reference((host, int(port)), params=args.params)


if __name__ == "__main__":
    main()
