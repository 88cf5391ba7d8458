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

Truth. The node is given the simulated board's truth (:func:`board_truth`), for
SIMSTATE and SIM_STATE, as ArduPilot's SITL sends them, while that board is the one
moving the vehicle; a board elsewhere (``rover sitl --board-link``) keeps its truth to
itself, and a real vehicle (``rover run``) has none.

Identity. AUTOPILOT_VERSION and the banner name the ArduPilot Rover version whose
behaviour the vehicle follows (:data:`ROVER_VERSION`, 4.7.0-dev) and, as ArduPilot puts
its git hash there, the commit this code is from (:func:`source_hash`: read from the
checkout's ``.git`` without running git; ``unknown`` when the code is not in one).
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TypeVar

from autopilot.geodesy import LocalFrame
from autopilot.mission import Mission
from autopilot.parameters import startup_system_id
from autopilot.storage import StorageError
from autopilot.vehicle import Vehicle
from mavlink_bridge.board_link import BoardLink, BoardLog
from mavlink_bridge.board_protocol import frame_of
from mavlink_bridge.codec import Codec, Frame
from mavlink_bridge.messages import Message
from mavlink_bridge.shell import Board, RebuildNode, Shell
from mavlink_bridge.state_dir import StateDir
from mavlink_bridge.telemetry_service import (
    CAPABILITIES,
    Identity,
    SimTruth,
    custom_version,
    flight_sw_version,
)
from mavlink_bridge.tlog import TlogWriter
from mavlink_bridge.vehicle_node import VehicleNode
from sitl.board import SimulatedBoard
from sitl.byte_board import ByteBoard, LocalBoard
from sitl.protocol_board import ProtocolBoard
from sitl.runner import build_board, scenario_params
from sitl.scenario import Scenario
from sitl.sensors import GRAVITY_MPS2

M = TypeVar("M", bound=Message)

#: The ArduPilot Rover whose behaviour the vehicle follows: 4.7.0, release type DEV (0),
#: as the 4.7.0-dev it is checked against announces itself (QGroundControl picks its
#: Rover 4.7 metadata and shows no "not latest stable" warning).
ROVER_VERSION = (4, 7, 0)
ROVER_VERSION_TEXT = "V4.7.0-dev"
#: flight_custom_version when the code is not in a git checkout.
UNKNOWN_HASH = "unknown"
#: The truth is of the node's instant only if the board's clock is this close to it.
TRUTH_SKEW_S = 0.5


def source_hash(start: Path | None = None) -> str:
    """The first 8 hex digits of the commit the code is from, or :data:`UNKNOWN_HASH`.

    Reads ``.git/HEAD`` (and the branch's ref, loose or packed) of the checkout holding
    this file: two small reads, no git process, so the start stays quick.
    """
    here = (start or Path(__file__)).resolve()
    for folder in here.parents:
        dot_git = folder / ".git"
        if dot_git.exists():
            break
    else:
        return UNKNOWN_HASH
    try:
        if dot_git.is_file():  # a worktree: "gitdir: PATH"
            dot_git = (folder / dot_git.read_text().split(":", 1)[1].strip()).resolve()
        head = (dot_git / "HEAD").read_text().strip()
        if head.startswith("ref:"):
            ref = head.split(":", 1)[1].strip()
            common = dot_git
            commondir = dot_git / "commondir"
            if commondir.exists():
                common = (dot_git / commondir.read_text().strip()).resolve()
            loose = common / ref
            if loose.exists():
                head = loose.read_text().strip()
            else:
                head = _packed_ref(common / "packed-refs", ref)
    except (OSError, IndexError, UnicodeDecodeError):
        return UNKNOWN_HASH
    digits = head[:8].lower()
    if len(digits) != 8 or any(c not in "0123456789abcdef" for c in digits):
        return UNKNOWN_HASH
    return digits


def _packed_ref(packed: Path, ref: str) -> str:
    for line in packed.read_text().splitlines():
        parts = line.split()
        if len(parts) == 2 and parts[1] == ref:
            return parts[0]
    return ""


def identity_for(system_id: int, state: StateDir | None) -> Identity:
    """The vehicle's AUTOPILOT_VERSION; ``uid`` stable per state directory and system id."""
    where = str(state.path.resolve()) if state is not None else "memory"
    git_hash = source_hash()
    return Identity(
        capabilities=CAPABILITIES,
        flight_sw_version=flight_sw_version(*ROVER_VERSION),
        flight_custom_version=custom_version(git_hash),
        board_version=0,
        vendor_id=0,
        product_id=0,
        uid=(zlib.crc32(where.encode()) << 8) | system_id,
        banner=f"ArduRover {ROVER_VERSION_TEXT} ({git_hash})",
    )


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


def build_vehicle_with_state(
    scenario: Scenario,
    state: StateDir | None,
    notes: list[str],
    loaded: Mapping[str, float] | None = None,
) -> tuple[Vehicle, dict[int, Mission]]:
    """The scenario's vehicle with the stored parameters and plans.

    The stored parameters go over the scenario's values, and ``loaded`` (the values of
    ``--param-file`` files, checked: :func:`mavlink_bridge.param_file.read_parm_files`)
    over both and are stored, as a ground station's ``param load`` would; all before
    the vehicle is built, so that those read only at start (the estimator's,
    MAV_SYSID) take effect, as after a reboot.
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
    if loaded:
        params.update(loaded)
        if state is not None:
            try:
                state.store_params(params)
            except StorageError as exc:
                notes.append(f"--param-file: values in use, not stored: {exc}")
    ring = scenario.sonar.ring if scenario.sonar is not None else None
    return Vehicle(scenario.model, scenario.home, params, sonar_ring=ring), plans


def build_node(
    scenario: Scenario,
    state: StateDir | None,
    *,
    system_id: int | None = None,
    now: float = 0.0,
    loaded: Mapping[str, float] | None = None,
) -> Startup:
    """The node ``rover sitl`` serves; ``system_id`` overrides MAV_SYSID, ``loaded``
    as for :func:`build_vehicle_with_state`."""
    notes: list[str] = []
    if state is not None:
        # Before anything is read or written: what a write cut short by a crash left.
        removed = state.remove_stale_temporaries()
        if removed:
            notes.append(f"removed {len(removed)} temporary file(s) of writes a crash cut short")
    vehicle, plans = build_vehicle_with_state(scenario, state, notes, loaded)
    sysid = startup_system_id(vehicle.params, system_id)
    node = VehicleNode(
        vehicle, now, identity=identity_for(sysid, state), plans=plans, system_id=sysid
    )
    board = build_board(scenario, vehicle)
    board.sensors.record_errors = False  # served for hours: no per-fix metrics kept
    node.truth = board_truth(board, vehicle.frame)
    return Startup(node=node, board=board, notes=notes)


def rebuilder(
    scenario: Scenario,
    state: StateDir | None,
    system_id: int | None = None,
    loaded: Mapping[str, float] | None = None,
) -> RebuildNode:
    """What a reboot does: a new vehicle from the stored state, in the same world.

    Like a power cycle of the real board's companion: parameters read only at start
    (MAV_SYSID, the estimator's) take effect; the simulated world goes on.
    """

    def rebuild(now: float) -> VehicleNode:
        vehicle, plans = build_vehicle_with_state(scenario, state, [], loaded)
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
