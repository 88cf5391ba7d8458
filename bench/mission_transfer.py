"""Mission upload and download time, this vehicle against ArduPilot's SITL and a minimal
reference responder.

Run: ``python -m bench.mission_transfer [--items 500] [--repeat 3] [--clients pymavlink,mavsdk]
[--no-ardupilot]``. Printed: ArduPilot's SITL beside ``rover sitl`` with pymavlink and
the ratio ArduPilot / rover sitl per direction; then per client and target the median of
the repeats, per item, and the ratio vehicle / reference (target ≤ 1.5). What is timed
is in docs/benches.md.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import re
import tempfile
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

from autopilot.mavlink_enums import MavCmd, MavFrame
from bench.conformance.peers import ardupilot_binary, ardupilot_path, ardupilot_udp
from bench.mavlink_common import (
    GCS_COMPONENT,
    GCS_SYSTEM,
    VEHICLE_COMPONENT,
    Child,
    free_port,
    median,
    pymavlink_gcs,
    ratio,
    reference_command,
    running_child,
    sitl_command,
    wait_vehicle,
)

TARGET_RATIO = 1.5
#: How many times faster than ArduPilot the vehicle should move a mission.
ARDUPILOT_SPEEDUP_TARGET = 50.0
ARDUPILOT_INSTANCE = 12  # TCP port 5760 + 10 x instance
ARDUPILOT_BOOT_S = 60.0  # until it takes an upload (NO_SPACE while its storage starts)
DEFAULT_HOME = (40.95585, -76.8845)  # the default scenario's
STEP_TIMEOUT_S = 1.5  # above the vehicle's 1 s re-request interval
MAX_RETRIES = 5

ClientName = Literal["pymavlink", "mavsdk"]
TargetName = Literal["vehicle", "reference", "ardupilot"]
CLIENTS: tuple[ClientName, ...] = ("pymavlink", "mavsdk")
TARGETS: tuple[TargetName, ...] = ("vehicle", "reference")

_FRAME_GLOBAL = MavFrame.GLOBAL
_FRAME_GLOBAL_RELATIVE_ALT_INT = MavFrame.GLOBAL_RELATIVE_ALT_INT
_NAV_WAYPOINT = MavCmd.NAV_WAYPOINT
_FRAME_BACK = {5: 0, 6: 3, 11: 10}
_FRAME_MISSION = MavFrame.MISSION
_FENCE_COMMANDS = frozenset(range(5000, 5005))
_RALLY_POINT = MavCmd.NAV_RALLY_POINT


class TransferError(RuntimeError):
    """A transfer that failed or stalled beyond the retries."""


@dataclass(frozen=True, slots=True, kw_only=True)
class WireItem:
    """One MISSION_ITEM_INT's content, as both clients send it."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float

    def same_content(self, other: WireItem) -> bool:
        """Equal on the wire (floats compared as float32, current ignored), either side
        as ArduPilot sends items back or as sent: frames 5/6/11 as 0/3/10 and an item
        without a location in frame 2 as 0; fence items (5000-5004) in frame 0 without
        altitude, fence and rally (5100) items with autocontinue 0."""
        return self._as_sent_back() == other._as_sent_back() and all(
            math.isclose(a, b, rel_tol=1e-6, abs_tol=1e-6)
            for a, b in zip(self._floats(), other._floats(), strict=True)
        )

    def _as_sent_back(self) -> tuple[int, ...]:
        frame = _FRAME_BACK.get(self.frame, self.frame)
        if (frame, self.x, self.y) == (_FRAME_MISSION, 0, 0) or self.command in _FENCE_COMMANDS:
            frame = _FRAME_GLOBAL
        plan_item = self.command in _FENCE_COMMANDS or self.command == _RALLY_POINT
        autocontinue = 0 if plan_item else self.autocontinue
        return (self.seq, frame, self.command, autocontinue, self.x, self.y)

    def _floats(self) -> tuple[float, ...]:
        z = 0.0 if self.command in _FENCE_COMMANDS else self.z
        return (self.param1, self.param2, self.param3, self.param4, z)


def make_items(count: int, home: tuple[float, float] = DEFAULT_HOME) -> list[WireItem]:
    """Item 0 the home slot, then NAV_WAYPOINTs on a lawnmower grid ~5 m apart around home."""
    lat0, lon0 = home
    # Exactly one item current (MAVSDK refuses anything else): home, as QGroundControl sends it.
    items = [replace(_waypoint(0, _FRAME_GLOBAL, lat0, lon0, 0.0), current=1)] if count else []
    m_per_deg_lat = 111_320.0
    m_per_deg_lon = m_per_deg_lat * math.cos(math.radians(lat0))
    for seq in range(1, count):
        row, col = divmod(seq - 1, 20)
        east_m = (col if row % 2 == 0 else 19 - col) * 5.0
        north_m = row * 5.0
        items.append(
            _waypoint(
                seq,
                _FRAME_GLOBAL_RELATIVE_ALT_INT,
                lat0 + north_m / m_per_deg_lat,
                lon0 + east_m / m_per_deg_lon,
                0.0,
            )
        )
    return items


def _waypoint(seq: int, frame: int, lat_deg: float, lon_deg: float, z: float) -> WireItem:
    return WireItem(
        seq=seq,
        frame=frame,
        command=_NAV_WAYPOINT,
        current=0,
        autocontinue=1,
        param1=0.0,
        param2=2.0,
        param3=0.0,
        param4=0.0,
        x=round(lat_deg * 1e7),
        y=round(lon_deg * 1e7),
        z=z,
    )


def check_download(sent: Sequence[WireItem], got: Sequence[WireItem]) -> None:
    """Raise TransferError unless ``got`` is ``sent`` (item 0, the home slot, excepted)."""
    if len(got) != len(sent):
        raise TransferError(f"downloaded {len(got)} items, uploaded {len(sent)}")
    for a, b in zip(sent[1:], got[1:], strict=True):
        if not a.same_content(b):
            raise TransferError(f"item {a.seq} came back as {b}, sent {a}")


# ---------------------------------------------------------------------------------------
# Clients


class PymavlinkClient:
    """The mission protocol driven by hand on a pymavlink connection, one request at a time."""

    def __init__(self, url: str) -> None:
        self.conn: Any = pymavlink_gcs(url)
        self.target_system = 0
        self.retries = 0

    def connect(self) -> None:
        self.target_system = wait_vehicle(self.conn, ARDUPILOT_BOOT_S)

    def wait_until_it_takes_uploads(self, timeout_s: float) -> None:
        """Start a one-item upload until the vehicle asks for the item rather than answer
        NO_SPACE (ArduPilot does while its storage starts; an empty list it takes even
        then), then end it with an empty one."""
        deadline = time.perf_counter() + timeout_s
        mav = self.conn.mav
        while time.perf_counter() < deadline:
            mav.mission_count_send(self.target_system, VEHICLE_COMPONENT, 1, 0)
            reply = self._recv(["MISSION_ACK", "MISSION_REQUEST", "MISSION_REQUEST_INT"])
            if reply is not None and reply.get_type() != "MISSION_ACK":
                mav.mission_count_send(self.target_system, VEHICLE_COMPONENT, 0, 0)
                if (ack := self._recv(["MISSION_ACK"])) is not None and ack.type == 0:
                    return
            time.sleep(0.5)
        raise TransferError(f"no upload taken within {timeout_s} s")

    def close(self) -> None:
        self.conn.close()

    def _recv(self, types: list[str]) -> Any:
        """The next message of ``types`` from the vehicle to us, None after a timeout."""
        deadline = time.perf_counter() + STEP_TIMEOUT_S
        while (remaining := deadline - time.perf_counter()) > 0:
            msg = self.conn.recv_match(type=types, blocking=True, timeout=remaining)
            if msg is None:
                return None
            if (
                msg.get_srcSystem() == self.target_system
                and msg.get_srcComponent() == VEHICLE_COMPONENT
                and msg.target_system == GCS_SYSTEM
                and msg.target_component in (0, GCS_COMPONENT)
                and msg.mission_type == 0
            ):
                return msg
        return None

    def _retry(self, what: str) -> None:
        self.retries += 1
        if self.retries > MAX_RETRIES:
            raise TransferError(f"{what}: no answer after {MAX_RETRIES} retries")

    def upload(self, items: Sequence[WireItem]) -> float:
        mav = self.conn.mav
        self.retries = 0
        started = time.perf_counter()
        mav.mission_count_send(self.target_system, VEHICLE_COMPONENT, len(items), 0)
        requested = False
        while True:
            msg = self._recv(["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"])
            if msg is None:
                self._retry("upload")
                if not requested:
                    mav.mission_count_send(self.target_system, VEHICLE_COMPONENT, len(items), 0)
                continue
            if msg.get_type() == "MISSION_ACK":
                if msg.type != 0:
                    raise TransferError(f"upload refused with MISSION_ACK {msg.type}")
                return time.perf_counter() - started
            requested = True
            if not 0 <= msg.seq < len(items):
                raise TransferError(f"vehicle asked for item {msg.seq} of {len(items)}")
            i = items[msg.seq]
            mav.mission_item_int_send(
                self.target_system,
                VEHICLE_COMPONENT,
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
                0,
            )

    def download(self) -> tuple[float, list[WireItem]]:
        mav = self.conn.mav
        target = self.target_system
        self.retries = 0
        started = time.perf_counter()
        mav.mission_request_list_send(target, VEHICLE_COMPONENT, 0)
        while (count_msg := self._recv(["MISSION_COUNT"])) is None:
            self._retry("download count")
            mav.mission_request_list_send(target, VEHICLE_COMPONENT, 0)
        items: list[WireItem] = []
        for seq in range(count_msg.count):
            mav.mission_request_int_send(target, VEHICLE_COMPONENT, seq, 0)
            while True:
                msg = self._recv(["MISSION_ITEM_INT"])
                if msg is not None and msg.seq == seq:
                    break
                if msg is None:
                    self._retry(f"download item {seq}")
                    mav.mission_request_int_send(target, VEHICLE_COMPONENT, seq, 0)
            items.append(wire_item(msg))
        mav.mission_ack_send(target, VEHICLE_COMPONENT, 0, 0)
        return time.perf_counter() - started, items


def wire_item(msg: Any) -> WireItem:
    """A pymavlink MISSION_ITEM_INT or a MAVSDK MissionItem (same field names)."""
    return WireItem(
        seq=msg.seq,
        frame=msg.frame,
        command=msg.command,
        current=msg.current,
        autocontinue=msg.autocontinue,
        param1=msg.param1,
        param2=msg.param2,
        param3=msg.param3,
        param4=msg.param4,
        x=msg.x,
        y=msg.y,
        z=msg.z,
    )


class MavsdkClient:
    """MAVSDK-Python 4.x (native binding), plugin ``mission_raw``, blocking calls."""

    def __init__(self, port: int) -> None:
        from mavsdk import ComponentType, Configuration, Mavsdk, log_subscribe  # type: ignore[import-untyped]

        log_subscribe(lambda level, message, file, line: True)  # keep the table clean
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        self.mavsdk: Any = Mavsdk(config)
        self.mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        self.plugin: Any = None
        self.retries = 0  # MAVSDK retries inside; not visible

    def connect(self) -> None:
        from mavsdk.plugins.mission_raw import MissionRaw  # type: ignore[import-untyped]

        system = self.mavsdk.first_autopilot(10.0)
        if system is None:
            raise TransferError("MAVSDK found no autopilot within 10 s")
        self.plugin = MissionRaw(system)

    def close(self) -> None:
        if self.plugin is not None:
            self.plugin.destroy()
        self.mavsdk.destroy()

    def upload(self, items: Sequence[WireItem]) -> float:
        from mavsdk.plugins.mission_raw import MissionItem, MissionRawError

        raw = [
            MissionItem(
                seq=i.seq,
                frame=i.frame,
                command=i.command,
                current=i.current,
                autocontinue=i.autocontinue,
                param1=i.param1,
                param2=i.param2,
                param3=i.param3,
                param4=i.param4,
                x=i.x,
                y=i.y,
                z=i.z,
                mission_type=0,
            )
            for i in items
        ]
        started = time.perf_counter()
        try:
            self.plugin.upload_mission(raw)
        except MissionRawError as exc:
            raise TransferError(f"MAVSDK upload: {exc.result.name}") from None
        return time.perf_counter() - started

    def download(self) -> tuple[float, list[WireItem]]:
        from mavsdk.plugins.mission_raw import MissionRawError

        started = time.perf_counter()
        try:
            raw = self.plugin.download_mission()
        except MissionRawError as exc:
            raise TransferError(f"MAVSDK download: {exc.result.name}") from None
        elapsed = time.perf_counter() - started
        return elapsed, [wire_item(r) for r in raw]


Client = PymavlinkClient | MavsdkClient


# ---------------------------------------------------------------------------------------
# Measurement


@dataclass(slots=True, kw_only=True)
class Timing:
    """The repeats of one (client, target) pair, seconds."""

    client: ClientName
    target: TargetName
    items: int
    upload_s: list[float] = field(default_factory=list)
    download_s: list[float] = field(default_factory=list)
    retries: int = 0
    connect_s: float = float("nan")


@contextlib.contextmanager
def running_target(target: TargetName, port: int, workdir: Path) -> Iterator[Child]:
    if target == "vehicle":
        command = sitl_command(workdir / "state", "--gcs", f"udpout:127.0.0.1:{port}")
    else:
        command = reference_command(port)
    with running_child(command) as child:
        yield child


def home_from_banner(banner: Sequence[str]) -> tuple[float, float]:
    """The home ``rover sitl`` printed, or the default scenario's."""
    for line in banner:
        found = re.search(r"home (-?\d+\.\d+) (-?\d+\.\d+)", line)
        if found:
            return float(found[1]), float(found[2])
    return DEFAULT_HOME


def measure(client_name: ClientName, target: TargetName, items: int, repeat: int) -> Timing:
    """Start ``target``, connect ``client_name``, upload and download ``repeat`` times."""
    timing = Timing(client=client_name, target=target, items=items)
    if target == "ardupilot":
        return measure_ardupilot(timing, repeat)
    port = free_port()
    # The client listens before the target starts, so that nothing the target sends is lost.
    client: Client = (
        PymavlinkClient(f"udpin:127.0.0.1:{port}")
        if client_name == "pymavlink"
        else MavsdkClient(port)
    )
    try:
        with (
            tempfile.TemporaryDirectory() as tmp,
            running_target(target, port, Path(tmp)) as child,
        ):
            mission = make_items(items, home_from_banner(child.banner))
            started = time.perf_counter()
            client.connect()
            timing.connect_s = time.perf_counter() - started
            for _ in range(repeat):
                timing.upload_s.append(client.upload(mission))
                timing.retries += client.retries
                elapsed, got = client.download()
                timing.retries += client.retries
                check_download(mission, got)
                timing.download_s.append(elapsed)
    finally:
        client.close()
    return timing


def measure_ardupilot(timing: Timing, repeat: int) -> Timing:
    """ArduPilot's SITL, with the same pymavlink client on the same UDP transport."""
    port = free_port()
    client = PymavlinkClient(f"udpin:127.0.0.1:{port}")  # listening before it starts
    with tempfile.TemporaryDirectory() as tmp, ardupilot_udp(Path(tmp), ARDUPILOT_INSTANCE, port):
        try:
            started = time.perf_counter()
            client.connect()
            timing.connect_s = time.perf_counter() - started
            client.wait_until_it_takes_uploads(ARDUPILOT_BOOT_S)
            mission = make_items(timing.items)
            for _ in range(repeat):
                timing.upload_s.append(client.upload(mission))
                timing.retries += client.retries
                elapsed, got = client.download()
                timing.retries += client.retries
                # ArduPilot Rover keeps no acceptance radius (param2) for a waypoint.
                radii = zip(got, mission, strict=False)
                check_download(mission, [replace(g, param2=s.param2) for g, s in radii])
                timing.download_s.append(elapsed)
        finally:
            client.close()
    return timing


def ardupilot_present() -> bool:
    return ardupilot_binary() is not None


def run(
    items: int = 500,
    repeat: int = 3,
    clients: Sequence[ClientName] = CLIENTS,
    *,
    ardupilot: bool = False,
) -> list[Timing]:
    """Every (client, target) pair, vehicle first; ArduPilot with pymavlink only."""
    timings = [measure(c, t, items, repeat) for c in clients for t in ("vehicle", "reference")]
    if ardupilot and "pymavlink" in clients:
        timings.append(measure("pymavlink", "ardupilot", items, repeat))
    return timings


def report_ardupilot(timings: Sequence[Timing], repeat: int) -> list[str]:
    """ArduPilot against the vehicle, same pymavlink client: times and how many times faster."""
    by = {(t.client, t.target): t for t in timings}
    vehicle, ardupilot = by.get(("pymavlink", "vehicle")), by.get(("pymavlink", "ardupilot"))
    if vehicle is None or ardupilot is None:
        return ["ArduPilot SITL: not measured"]
    lines = [
        f"mission transfer, {vehicle.items} items, pymavlink over UDP, median of {repeat}: "
        f"ArduPilot SITL (real time) vs rover sitl (target: ArduPilot / rover sitl >= "
        f"{ARDUPILOT_SPEEDUP_TARGET:g})",
        f"{'direction':<10}{'ArduPilot':>11}{'rover sitl':>12}{'ratio':>9}",
    ]
    for direction in ("upload", "download"):
        a = median(getattr(ardupilot, f"{direction}_s"))
        v = median(getattr(vehicle, f"{direction}_s"))
        q = ratio(a, v)
        lines.append(f"{direction:<10}{a:>10.2f}s{v:>11.3f}s{q:>8.0f}x")
    return lines


def report(timings: Sequence[Timing], repeat: int) -> list[str]:
    by = {(t.client, t.target): t for t in timings}
    n = timings[0].items if timings else 0
    lines = [
        f"mission transfer, {n} items over UDP loopback, median of {repeat} "
        f"(target: vehicle / reference <= {TARGET_RATIO})",
        f"{'client':<11}{'direction':<10}{'vehicle':>10}{'per item':>10}{'reference':>11}"
        f"{'per item':>10}{'ratio':>8}  vs target  retries",
    ]
    for client in dict.fromkeys(t.client for t in timings):
        vehicle, reference = by.get((client, "vehicle")), by.get((client, "reference"))
        if vehicle is None or reference is None:
            continue
        for direction in ("upload", "download"):
            v = median(getattr(vehicle, f"{direction}_s"))
            r = median(getattr(reference, f"{direction}_s"))
            q = ratio(v, r)
            verdict = "ok" if q <= TARGET_RATIO else "MISSED"
            lines.append(
                f"{client:<11}{direction:<10}{v:>9.3f}s{v / n * 1e3:>8.3f}ms{r:>10.3f}s"
                f"{r / n * 1e3:>8.3f}ms{q:>8.2f}  {q / TARGET_RATIO:.2f} {verdict:<6}"
                f"{vehicle.retries:>3}/{reference.retries}"
            )
    for t in timings:
        lines.append(
            f"  {t.client}/{t.target}: upload "
            + " ".join(f"{s:.3f}" for s in t.upload_s)
            + "; download "
            + " ".join(f"{s:.3f}" for s in t.download_s)
        )
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--items", type=int, default=500)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--clients", default=",".join(CLIENTS))
    parser.add_argument(
        "--no-ardupilot", action="store_true", help="leave ArduPilot's SITL binary out"
    )
    args = parser.parse_args()
    clients: list[ClientName] = []
    for name in args.clients.split(","):
        if name not in CLIENTS:
            raise SystemExit(f"unknown client {name!r}; choose from {', '.join(CLIENTS)}")
        clients.append("pymavlink" if name == "pymavlink" else "mavsdk")
    ardupilot = not args.no_ardupilot
    if ardupilot and not ardupilot_present():
        print(f"ArduPilot SITL not found at {ardupilot_path()}: measuring without it")
        ardupilot = False
    timings = run(args.items, args.repeat, clients, ardupilot=ardupilot)
    if ardupilot:
        print("\n".join(report_ardupilot(timings, args.repeat)))
        print()
    print("\n".join(report([t for t in timings if t.target != "ardupilot"], args.repeat)))


if __name__ == "__main__":
    main()
