"""The MAVLink SITL: a scenario's simulated rover behind the vehicle node.

:func:`build_node` makes what ``rover sitl`` serves: the node ``rover run`` would build
from the scenario's vehicle (:func:`vehicle_of`), and the simulated board in the
scenario's world, with its truth (:func:`board_truth`). :class:`LockstepSitl` runs that
node on simulated time with in-memory links and :class:`Peer` ground stations, for tests
and benchmarks. See docs/architecture.md (the MAVLink SITL).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TypeVar

from autopilot.geodesy import LocalFrame
from autopilot.vehicle import Vehicle
from autopilot.vehicle_description import VehicleDescription
from mavlink_bridge.board.board_link import BoardLink, BoardLog
from mavlink_bridge.board.board_protocol import frame_of
from mavlink_bridge.links.tlog import TlogWriter
from mavlink_bridge.node import startup
from mavlink_bridge.node.shell import Board, RebuildNode, Shell
from mavlink_bridge.node.startup import UNKNOWN_HASH as UNKNOWN_HASH
from mavlink_bridge.node.startup import source_hash as source_hash
from mavlink_bridge.node.state_dir import StateDir
from mavlink_bridge.node.vehicle_node import VehicleNode
from mavlink_bridge.services.telemetry_messages import Identity
from mavlink_bridge.services.telemetry_snapshot import SimTruth
from mavlink_bridge.wire.codec import Codec, Frame
from mavlink_bridge.wire.messages import Message
from sitl.board import SimulatedBoard
from sitl.byte_board import ByteBoard, LocalBoard
from sitl.protocol_board import ProtocolBoard
from sitl.runner import build_board, scenario_overrides
from sitl.scenario import Scenario
from sitl.sensors import GRAVITY_MPS2

M = TypeVar("M", bound=Message)

#: The truth is of the node's instant only if the board's clock is this close to it.
TRUTH_SKEW_S = 0.5


def identity_for(system_id: int, state: StateDir | None) -> Identity:
    """:func:`mavlink_bridge.node.startup.identity_for` with this module's :func:`source_hash`
    (looked up at each call, so that a test may fix the hash the identity reports)."""
    return startup.identity_for(system_id, state, source_hash())


def board_truth(board: SimulatedBoard, frame: LocalFrame) -> Callable[[float], SimTruth | None]:
    """The board's truth as telemetry reports it, at a node's ``now``.

    None unless the board has run and its clock is at ``now``: a board that is not the
    one moving the vehicle has no truth to tell (``rover run``, whose board is real, and
    ``rover sitl --board-link``, whose board runs in another process, build this one but
    never advance it), so SIMSTATE is never sent for a real vehicle. The perfect
    IMU is the sensors' model without noise or bias (``sitl.sensors``, first order in
    the slope).
    """

    def truth(now: float) -> SimTruth | None:
        t = board.truth()
        if not (t.time_s > 0.0 and abs(t.time_s - now) <= TRUTH_SKEW_S):
            return None
        lat, lon, alt = frame.to_geodetic(t.n_m, t.e_m, t.d_m)
        g = GRAVITY_MPS2
        sin_r, cos_r = math.sin(t.roll_rad), math.cos(t.roll_rad)
        sin_p, cos_p = math.sin(t.pitch_rad), math.cos(t.pitch_rad)
        yaw_rate = t.yaw_rate_radps
        return SimTruth(
            lat_deg=lat,
            lon_deg=lon,
            alt_amsl_m=alt,
            roll_rad=t.roll_rad,
            pitch_rad=t.pitch_rad,
            yaw_rad=t.yaw_rad,
            vn_mps=t.speed_mps * math.cos(t.yaw_rad),
            ve_mps=t.speed_mps * math.sin(t.yaw_rad),
            vd_mps=0.0,
            accel_x_mps2=t.accel_fwd_mps2 + g * sin_p,
            accel_y_mps2=t.speed_mps * yaw_rate - g * sin_r * cos_p,
            accel_z_mps2=-g * cos_r * cos_p,
            gyro_x_radps=t.roll_rate_radps - yaw_rate * sin_p,
            gyro_y_radps=t.pitch_rate_radps * cos_r + yaw_rate * sin_r * cos_p,
            gyro_z_radps=yaw_rate * cos_r * cos_p - t.pitch_rate_radps * sin_r,
        )

    return truth


@dataclass(slots=True)
class Startup:
    """What :func:`build_node` made, and what the user should be told about it."""

    node: VehicleNode
    board: SimulatedBoard
    notes: list[str] = field(default_factory=list)


def vehicle_of(scenario: Scenario) -> VehicleDescription:
    """The scenario's vehicle, its parameters as the scenario sets them."""
    return VehicleDescription(
        name=scenario.name,
        path=scenario.path,
        model=scenario.model,
        sonar_ring=scenario.sonar.ring if scenario.sonar is not None else None,
        params=scenario_overrides(scenario),
        control_rate_hz=scenario.control_rate_hz,
        mission=scenario.mission,
        kind="scenario",
    )


def build_node(
    scenario: Scenario,
    state: StateDir | None,
    *,
    system_id: int | None = None,
    now: float = 0.0,
    loaded: Mapping[str, float] | None = None,
) -> Startup:
    """The node ``rover sitl`` serves, with its simulated board; ``system_id`` and
    ``loaded`` as for :func:`mavlink_bridge.node.startup.build_node`."""
    made = startup.build_node(
        vehicle_of(scenario),
        scenario.home,
        state,
        system_id=system_id,
        now=now,
        loaded=loaded,
        identity=identity_for,
    )
    vehicle = made.node.vehicle
    board = build_board(scenario, vehicle)
    board.sensors.record_errors = False  # served for hours: no per-fix metrics kept
    made.node.truth = board_truth(board, vehicle.frame)
    return Startup(node=made.node, board=board, notes=made.notes)


def rebuilder(
    scenario: Scenario,
    state: StateDir | None,
    system_id: int | None = None,
    loaded: Mapping[str, float] | None = None,
) -> RebuildNode:
    """What a reboot does: a new vehicle from the stored state, in the same world (the
    simulated world goes on)."""
    return startup.rebuilder(
        vehicle_of(scenario), scenario.home, state, system_id, loaded, identity_for
    )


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
