"""The MAVLink SITL: a scenario's simulated rover behind the vehicle node.

Theory of operation
-------------------
:func:`build_node` makes what ``rover sitl`` serves, from a scenario and a state
directory: the vehicle with its parameters (the scenario's, then the user's stored
ones on top, so a PARAM_SET survives a restart), its stored plans (or, when no mission
was ever stored, the scenario's, so a demo has something to fly), and the simulated
board in the scenario's world.

:class:`LockstepSitl` runs that node through the same :class:`~mavlink_bridge.shell.
Shell` as the real-time runner, but on simulated time and with in-memory links: a test
or a benchmark connects :class:`Peer` ground stations, sends them messages, steps the
world by whole control cycles and reads the replies. Nothing waits for the wall clock,
so a whole mission runs in a fraction of its duration and exactly repeatably. With a
``device`` (:func:`protocol_device`, or the compiled firmware under the emulator,
:class:`~sitl.firmware_board.FirmwareBoard`) the node reaches the simulated board over
the board protocol (``firmware/PROTOCOL.md``), through a
:class:`~mavlink_bridge.board_link.BoardLink`, as ``rover sitl --board-link`` and
``--firmware`` do, still in lockstep. With ``board_log`` it writes the board's stream
to ``logs/board-NNNN.tlog`` of its state directory, numbered and written as
``rover sitl`` does (:class:`~mavlink_bridge.board_link.BoardLog`), stamped with the
simulated time as microseconds since the epoch.
"""

from __future__ import annotations

import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TypeVar

from autopilot.mission import Mission
from autopilot.parameters import startup_system_id
from autopilot.vehicle import Vehicle
from mavlink_bridge.board_link import BoardLink, BoardLog
from mavlink_bridge.board_protocol import frame_of
from mavlink_bridge.codec import Codec, Frame
from mavlink_bridge.messages import Message
from mavlink_bridge.shell import Board, RebuildNode, Shell
from mavlink_bridge.state_dir import StateDir
from mavlink_bridge.telemetry_service import CAPABILITIES, Identity, flight_sw_version
from mavlink_bridge.tlog import TlogWriter
from mavlink_bridge.vehicle_node import VehicleNode
from sitl.board import SimulatedBoard
from sitl.byte_board import ByteBoard, LocalBoard
from sitl.protocol_board import ProtocolBoard
from sitl.runner import build_board, scenario_params
from sitl.scenario import Scenario

M = TypeVar("M", bound=Message)

#: What AUTOPILOT_VERSION announces: ArduPilot Rover 4.5.0, release type DEV (0), so
#: QGroundControl picks its Rover 4.5 metadata and shows no "not latest stable" warning.
ROVER_VERSION = (4, 5, 0)
CUSTOM_VERSION = b"rover\x00\x00\x00"


def identity_for(system_id: int, state: StateDir | None) -> Identity:
    """The vehicle's AUTOPILOT_VERSION; ``uid`` stable per state directory and system id."""
    where = str(state.path.resolve()) if state is not None else "memory"
    return Identity(
        capabilities=CAPABILITIES,
        flight_sw_version=flight_sw_version(*ROVER_VERSION),
        flight_custom_version=tuple(CUSTOM_VERSION),
        board_version=0,
        vendor_id=0,
        product_id=0,
        uid=(zlib.crc32(where.encode()) << 8) | system_id,
    )


@dataclass(slots=True)
class Startup:
    """What :func:`build_node` made, and what the user should be told about it."""

    node: VehicleNode
    board: SimulatedBoard
    notes: list[str] = field(default_factory=list)


def build_vehicle_with_state(
    scenario: Scenario, state: StateDir | None, notes: list[str]
) -> tuple[Vehicle, dict[int, Mission]]:
    """The scenario's vehicle with the stored parameters and plans.

    The stored parameters are applied before the vehicle is built, so that those read
    only at start (the estimator's, MAV_SYSID) take effect, as after a reboot.
    """
    params = scenario_params(scenario)
    plans: dict[int, Mission] = {0: scenario.mission}
    if state is not None:
        for warning in state.load_params(params):
            notes.append(f"params.json: {warning}")
        stored = state.load_plans()
        if state.plan_file(0).exists():
            plans = stored
        else:
            plans = {**stored, 0: scenario.mission}
            if len(scenario.mission):
                count = len(scenario.mission)
                notes.append(f"no stored mission: loaded the scenario's ({count} items)")
    ring = scenario.sonar.ring if scenario.sonar is not None else None
    return Vehicle(scenario.model, scenario.home, params, sonar_ring=ring), plans


def build_node(
    scenario: Scenario,
    state: StateDir | None,
    *,
    system_id: int | None = None,
    now: float = 0.0,
) -> Startup:
    """The node ``rover sitl`` serves; ``system_id`` overrides MAV_SYSID."""
    notes: list[str] = []
    if state is not None:
        # Before anything is read or written: what a write cut short by a crash left.
        removed = state.remove_stale_temporaries()
        if removed:
            notes.append(f"removed {len(removed)} temporary file(s) of writes a crash cut short")
    vehicle, plans = build_vehicle_with_state(scenario, state, notes)
    sysid = startup_system_id(vehicle.params, system_id)
    node = VehicleNode(
        vehicle, now, identity=identity_for(sysid, state), plans=plans, system_id=sysid
    )
    board = build_board(scenario, vehicle)
    board.sensors.record_errors = False  # served for hours: no per-fix metrics kept
    return Startup(node=node, board=board, notes=notes)


def rebuilder(
    scenario: Scenario, state: StateDir | None, system_id: int | None = None
) -> RebuildNode:
    """What a reboot does: a new vehicle from the stored state, in the same world.

    Like a power cycle of the real board's companion: parameters read only at start
    (MAV_SYSID, the estimator's) take effect; the simulated world goes on.
    """

    def rebuild(now: float) -> VehicleNode:
        vehicle, plans = build_vehicle_with_state(scenario, state, [])
        sysid = startup_system_id(vehicle.params, system_id)
        return VehicleNode(
            vehicle, now, identity=identity_for(sysid, state), plans=plans, system_id=sysid
        )

    return rebuild


def protocol_device(board: SimulatedBoard) -> ByteBoard:
    """The simulated board speaking the board protocol (a ``device`` of LockstepSitl)."""
    return ProtocolBoard(board, frame_of(board.model))


@dataclass(slots=True)
class Peer:
    """An in-memory ground station on link ``name`` of a :class:`LockstepSitl`."""

    name: str
    codec: Codec
    sitl: LockstepSitl
    received: list[Frame] = field(default_factory=list)

    def send(self, message: Message) -> None:
        self.sitl.shell.data_in(self.name, self.codec.encode(message), self.sitl.now)

    def take(self) -> list[Frame]:
        frames, self.received = self.received, []
        return frames

    def of_type(self, kind: type[M]) -> list[M]:
        """The messages of ``kind`` received and not yet taken."""
        return [f.message for f in self.received if isinstance(f.message, kind)]


class LockstepSitl:
    """A scenario's SITL stepped on simulated time, with in-memory ground stations."""

    def __init__(
        self,
        scenario: Scenario,
        state_path: Path | None = None,
        *,
        system_id: int | None = None,
        tlog: bool = False,
        board_log: bool = False,
        device: Callable[[SimulatedBoard], ByteBoard] | None = None,
    ) -> None:
        self.scenario = scenario
        self.state = StateDir(state_path) if state_path is not None else None
        startup = build_node(scenario, self.state, system_id=system_id)
        self.notes = startup.notes
        #: The simulated board (its truth, its collisions), however the node reaches it.
        self.board = startup.board
        board: Board = startup.board
        self._advance = startup.board.advance
        #: With a ``device``, the link to it over the board protocol.
        self.board_link: BoardLink | None = None
        self.device: ByteBoard | None = None
        if device is not None:
            self.board_link = BoardLink()
            self.device = device(startup.board)
            self._advance = LocalBoard(self.device, self.board_link).advance
            board = self.board_link
        writer = None
        if tlog and self.state is not None:
            writer = TlogWriter(self.state.logs / "lockstep.tlog")
        board_writer = None
        #: Where the board log goes (None: not written).
        self.board_log_path: Path | None = None
        if board_log and self.state is not None:
            self.board_log_path = self.state.log_file("board", self.state.next_log_number())
            ring = scenario.sonar.ring if scenario.sonar is not None else None
            board_writer = BoardLog(TlogWriter(self.board_log_path), ring)
        self.dt_s = 1.0 / scenario.control_rate_hz
        self.now = 0.0
        self._cycles = 0
        self._peers: dict[str, Peer] = {}
        self.shell = Shell(
            startup.node,
            board,
            self._deliver,
            state=self.state,
            tlog=writer,
            board_log=board_writer,
            rebuild=rebuilder(scenario, self.state, system_id),
        )

    @property
    def node(self) -> VehicleNode:
        return self.shell.node

    @property
    def vehicle(self) -> Vehicle:
        return self.shell.node.vehicle

    def connect(self, name: str, system_id: int = 255, component_id: int = 190) -> Peer:
        peer = Peer(name=name, codec=Codec(system_id, component_id), sitl=self)
        self._peers[name] = peer
        self.shell.link_up(name, self.now)
        return peer

    def disconnect(self, name: str) -> None:
        self._peers.pop(name, None)
        self.shell.link_down(name)

    def _deliver(self, link: str, data: bytes) -> bool:
        peer = self._peers.get(link)
        if peer is None:
            return False
        peer.received.extend(peer.codec.parse(data))
        return True

    def step(self, seconds: float) -> None:
        """Advance the world by ``seconds`` (whole control cycles), serving deadlines."""
        end = self._cycles + max(1, round(seconds / self.dt_s))
        while self._cycles < end:
            cycle_time = self._cycles * self.dt_s
            while True:
                deadline = self.shell.next_deadline()
                if deadline is None or deadline >= cycle_time or deadline < self.now:
                    break
                self.now = deadline
                self.shell.timer(deadline)
            self.now = cycle_time
            self.shell.cycle(cycle_time)
            self._advance(self.dt_s)
            self._cycles += 1

    def close(self) -> None:
        self.shell.close()
        if self.device is not None:
            self.device.close()
