"""MAVSDK-Python (the native 4.x binding) against a running ``rover sitl``.

MAVSDK finds the vehicle as an ArduPilot rover, reports its health (home position and
``is_armable`` included), reads and writes parameters with ArduPilot's C-cast integer
encoding, and moves a mission with ``mission_raw`` (the plugin that keeps ArduPilot's
home slot at seq 0), then arms, starts it and follows its progress to the end, where
an ArduPilot Rover holds.

One SITL, one MAVSDK instance and one event loop serve the module: MAVSDK's objects
belong to the loop they were made on. Every await is bounded by ``asyncio.wait_for``;
a pymavlink station on the SITL's TCP link checks, independently of MAVSDK, what the
vehicle really holds.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import socket
from collections.abc import AsyncIterator, Awaitable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import pytest
from conftest import HOME_DEG
from mavsdk.asyncio import (  # type: ignore[import-untyped]
    Autopilot,
    ComponentType,
    Configuration,
    Mavsdk,
    Vehicle,
)
from mavsdk.asyncio.plugins.action import ActionAsync  # type: ignore[import-untyped]
from mavsdk.asyncio.plugins.mission_raw import (  # type: ignore[import-untyped]
    MissionItem,
    MissionRawAsync,
)
from mavsdk.asyncio.plugins.param import ParamAsync  # type: ignore[import-untyped]
from mavsdk.asyncio.plugins.telemetry import (  # type: ignore[import-untyped]
    FlightMode,
    TelemetryAsync,
)
from pymavlink import mavwp
from sitl_process import (
    connect,
    download_by_hand,
    free_port,
    read_param,
    running_sitl,
    wait_until_armable,
)

pytestmark = pytest.mark.slow

MISSION_FILE = Path(__file__).parent / "data" / "sitl_short.waypoints"
SPEEDUP = "10"
WAIT_S = 20.0
GLOBAL_FRAMES = {0, 3, 10, 5, 6, 11}
T = TypeVar("T")


@dataclass(frozen=True, slots=True, kw_only=True)
class Drone:
    loop: asyncio.AbstractEventLoop
    system: Any
    tcp_port: int

    def run(self, awaitable: Awaitable[T], timeout_s: float = WAIT_S) -> T:
        """Run ``awaitable`` on the module's loop, failing after ``timeout_s``."""
        return self.loop.run_until_complete(asyncio.wait_for(awaitable, timeout_s))


@pytest.fixture(scope="module")
def drone(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Drone]:
    udp_port = free_port()
    tcp_port = free_port(socket.SOCK_STREAM)
    state = tmp_path_factory.mktemp("mavsdk") / "state"
    args = ["--scenario", "square_ideal", "--speedup", SPEEDUP]
    args += ["--gcs", f"udpout:127.0.0.1:{udp_port}", "--gcs", f"tcpin:127.0.0.1:{tcp_port}"]
    loop = asyncio.new_event_loop()
    try:
        with running_sitl(state, *args):
            mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
            try:
                loop.run_until_complete(
                    asyncio.wait_for(mavsdk.add_any_connection(f"udpin://0.0.0.0:{udp_port}"), 10)
                )
                system = loop.run_until_complete(mavsdk.first_autopilot(timeout_s=WAIT_S))
                assert system is not None, "MAVSDK found no autopilot"
                yield Drone(loop=loop, system=system, tcp_port=tcp_port)
            finally:
                mavsdk.destroy()
    finally:
        loop.run_until_complete(loop.shutdown_default_executor())
        loop.close()


@pytest.fixture
def side(drone: Drone) -> Iterator[Any]:
    """pymavlink on the SITL's TCP link, fresh for each test."""
    conn = connect(f"tcp:127.0.0.1:{drone.tcp_port}")
    yield conn
    conn.close()


async def first(stream: AsyncIterator[T], accept: Any = lambda value: True) -> T:
    """The first value of a MAVSDK subscription that ``accept`` takes; then unsubscribe."""
    async with contextlib.aclosing(stream) as values:  # type: ignore[type-var]
        async for value in values:
            if accept(value):
                return value
    raise AssertionError("subscription ended")


def mission_items(path: Path) -> list[Any]:
    """A WPL file as MAVSDK ``mission_raw`` items (MISSION_ITEM_INT: global x/y in degE7)."""
    loader = mavwp.MAVWPLoader()
    count = loader.load(str(path))
    items = []
    for seq in range(count):
        wp = loader.wp(seq)
        scale = 1e7 if wp.frame in GLOBAL_FRAMES else 1.0
        items.append(
            MissionItem(
                seq=seq,
                frame=wp.frame,
                command=wp.command,
                current=1 if seq == 0 else 0,
                autocontinue=wp.autocontinue,
                param1=wp.param1,
                param2=wp.param2,
                param3=wp.param3,
                param4=wp.param4,
                x=round(wp.x * scale),
                y=round(wp.y * scale),
                z=wp.z,
                mission_type=0,
            )
        )
    return items


def fields(item: Any) -> tuple[Any, ...]:
    """Everything an item carries but its ``current`` flag (the vehicle sets that)."""
    return (
        item.seq,
        item.frame,
        item.command,
        item.autocontinue,
        item.param1,
        item.param2,
        item.param3,
        item.param4,
        item.x,
        item.y,
        item.z,
        item.mission_type,
    )


def test_mavsdk_finds_an_ardupilot_rover_healthy_with_its_home(drone: Drone) -> None:
    system = drone.system
    assert drone.run(system.autopilot_type()) == Autopilot.ARDUPILOT
    assert drone.run(system.vehicle_type()) == Vehicle.ROVER
    telemetry = TelemetryAsync(system)
    health = drone.run(
        first(
            telemetry.subscribe_health(),
            lambda h: h.is_armable and h.is_home_position_ok and h.is_global_position_ok,
        )
    )
    assert health.is_gyrometer_calibration_ok
    assert health.is_accelerometer_calibration_ok
    assert health.is_magnetometer_calibration_ok
    assert health.is_local_position_ok
    assert drone.run(first(telemetry.subscribe_health_all_ok(), bool)) is True
    home = drone.run(first(telemetry.subscribe_home(), lambda h: math.isfinite(h.latitude_deg)))
    assert (home.latitude_deg, home.longitude_deg) == pytest.approx(HOME_DEG, abs=1e-6)
    position = drone.run(first(telemetry.subscribe_position()))
    assert (position.latitude_deg, position.longitude_deg) == pytest.approx(HOME_DEG, abs=1e-4)
    # ArduPilot Rover boots in MANUAL (INITIAL_MODE 0).
    assert drone.run(first(telemetry.subscribe_flight_mode())) == FlightMode.MANUAL


def test_params_read_and_write_with_c_cast_integers(drone: Drone, side: Any) -> None:
    params = ParamAsync(drone.system)
    # An INT16 of 500 decodes to 500 only C-cast (bytewise it would be 1140457472 or 0).
    gate = drone.run(params.get_param_int("EK3_POS_I_GATE"))
    assert gate == round(read_param(side, "EK3_POS_I_GATE").param_value) > 1

    # An INT8 written as an integer: on the wire it must be the float 1.0 (C-cast), not
    # the bit pattern 0x00000001 (bytewise), whatever the stored type's width.
    action = drone.run(params.get_param_int("FS_ACTION"))
    changed = 1 if action != 1 else 2
    drone.run(params.set_param_int("FS_ACTION", changed))
    try:
        assert drone.run(params.get_param_int("FS_ACTION")) == changed
        echo = read_param(side, "FS_ACTION")
        assert (echo.param_value, echo.param_type) == (float(changed), 2)  # MAV_PARAM_TYPE_INT8
    finally:
        drone.run(params.set_param_int("FS_ACTION", action))
    assert read_param(side, "FS_ACTION").param_value == action

    radius = drone.run(params.get_param_float("WP_RADIUS"))
    drone.run(params.set_param_float("WP_RADIUS", radius + 0.5))
    assert drone.run(params.get_param_float("WP_RADIUS")) == pytest.approx(radius + 0.5)
    assert read_param(side, "WP_RADIUS").param_value == pytest.approx(radius + 0.5)
    drone.run(params.set_param_float("WP_RADIUS", radius))

    everything = drone.run(params.get_all_params(), 60.0)
    ints = {p.name: p.value for p in everything.int_params}
    floats = {p.name: p.value for p in everything.float_params}
    assert ints["EK3_POS_I_GATE"] == gate and ints["FS_ACTION"] == action
    assert floats["WP_RADIUS"] == pytest.approx(radius)
    assert len(ints) + len(floats) == read_param(side, "WP_RADIUS").param_count


def test_mission_raw_round_trip_then_arm_start_and_follow_progress_to_the_end(
    drone: Drone, side: Any
) -> None:
    system = drone.system
    mission = MissionRawAsync(system)
    telemetry = TelemetryAsync(system)
    action = ActionAsync(system)
    items = mission_items(MISSION_FILE)
    drone.run(mission.upload_mission(items))

    downloaded = drone.run(mission.download_mission())
    # ArduPilot sends an item without a location (frame 2) back in frame 0.
    as_sent = [
        (i.seq, 0 if (i.frame, i.x, i.y) == (2, 0, 0) else i.frame, *fields(i)[2:])
        for i in items[1:]
    ]
    assert [fields(d) for d in downloaded[1:]] == as_sent
    home = downloaded[0]  # ArduPilot's home slot, whatever seq 0 was uploaded as
    assert (home.seq, home.command, home.frame) == (0, 16, 0)
    assert (home.x, home.y) == (round(HOME_DEG[0] * 1e7), round(HOME_DEG[1] * 1e7))
    # ArduPilot flags an item current only when its command number is the active seq.
    assert [d.current for d in downloaded] == [0, 0, 0, 0, 0]
    held = download_by_hand(side)  # what another ground station reads
    assert [(m.seq, m.command, m.x, m.y) for m in held[1:]] == [
        (i.seq, i.command, i.x, i.y) for i in items[1:]
    ]

    wait_until_armable(side)
    drone.run(action.arm())
    assert drone.run(first(telemetry.subscribe_armed(), bool)) is True
    drone.run(mission.start_mission())
    assert drone.run(first(telemetry.subscribe_flight_mode())) == FlightMode.MISSION

    progress_seen: list[tuple[int, int]] = []

    async def follow_to_the_end() -> None:
        async with contextlib.aclosing(mission.subscribe_mission_progress()) as progress:
            async for update in progress:
                if not progress_seen or progress_seen[-1] != (update.current, update.total):
                    progress_seen.append((update.current, update.total))
                if update.total > 0 and update.current == update.total:
                    return

    drone.run(follow_to_the_end(), 60.0)
    # mission_raw counts every item, home included, and moves ``current`` to the item
    # after the one a MISSION_ITEM_REACHED names: the last one reached ends it.
    assert progress_seen[-1] == (len(items), len(items))
    assert [c for c, _ in progress_seen] == sorted(c for c, _ in progress_seen)

    async def finished() -> None:
        # Polled: MAVSDK says finished once a MISSION_CURRENT with mission_state COMPLETE
        # follows the last MISSION_ITEM_REACHED, and it has no subscription for that.
        while not await mission.is_mission_finished():
            await asyncio.sleep(0.05)

    drone.run(finished())

    # ArduPilot Rover's end of a mission (MIS_DONE_BEHAVE 0): stopped, still in AUTO.
    assert drone.run(first(telemetry.subscribe_flight_mode())) == FlightMode.MISSION
    drone.run(
        first(
            telemetry.subscribe_velocity_ned(),
            lambda v: math.hypot(v.north_m_s, v.east_m_s) < 0.05,
        )
    )
    position = drone.run(first(telemetry.subscribe_position()))
    last = items[-1]
    north_m = (position.latitude_deg - last.x * 1e-7) * 111_320.0
    east_m = (position.longitude_deg - last.y * 1e-7) * 111_320.0 * math.cos(math.radians(40.96))
    assert math.hypot(north_m, east_m) < 4.0
    drone.run(action.disarm())
    assert drone.run(first(telemetry.subscribe_armed(), lambda armed: not armed)) is False
