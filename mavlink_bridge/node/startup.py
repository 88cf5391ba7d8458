"""The vehicle node built from a vehicle description and a state directory.

:func:`build_node` makes what ``rover run`` serves (and what ``sitl.mavlink_sitl``
puts its simulated board behind): the vehicle with its parameters (the description's
over the defaults, then the user's stored ones on top, so a PARAM_SET survives a
restart) and its stored plans (or, when no mission was ever stored, the description's,
so a demo has something to fly). :func:`rebuilder` is what a reboot does.

Identity. AUTOPILOT_VERSION and the banner name the ArduPilot Rover version whose
behaviour the vehicle follows (:data:`ROVER_VERSION`, 4.7.0-dev) and, as ArduPilot puts
its git hash there, the commit this code is from (:func:`source_hash`: read from the
checkout's ``.git`` without running git; ``unknown`` when the code is not in one).
"""

from __future__ import annotations

import zlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

from autopilot.geodesy import GeoPoint
from autopilot.mission import Mission
from autopilot.parameters import ParameterStore, default_store
from autopilot.storage import StorageError
from autopilot.vehicle import Vehicle
from autopilot.vehicle_description import VehicleDescription
from autopilot.vehicle_params import startup_system_id
from mavlink_bridge.node.shell import RebuildNode
from mavlink_bridge.node.state_dir import StateDir
from mavlink_bridge.node.vehicle_node import VehicleNode
from mavlink_bridge.services.telemetry_messages import (
    CAPABILITIES,
    Identity,
    custom_version,
    flight_sw_version,
)

#: The ArduPilot Rover whose behaviour the vehicle follows: 4.7.0, release type DEV (0),
#: as the 4.7.0-dev it is checked against announces itself (QGroundControl picks its
#: Rover 4.7 metadata and shows no "not latest stable" warning).
ROVER_VERSION = (4, 7, 0)
ROVER_VERSION_TEXT = "V4.7.0-dev"
#: flight_custom_version when the code is not in a git checkout.
UNKNOWN_HASH = "unknown"

#: The vehicle's AUTOPILOT_VERSION for a system id and a state directory.
IdentityFor = Callable[[int, StateDir | None], Identity]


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


def identity_for(system_id: int, state: StateDir | None, git_hash: str | None = None) -> Identity:
    """The vehicle's AUTOPILOT_VERSION; ``uid`` stable per state directory and system id;
    ``git_hash`` by default :func:`source_hash`'s."""
    where = str(state.path.resolve()) if state is not None else "memory"
    if git_hash is None:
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


@dataclass(slots=True)
class Startup:
    """What :func:`build_node` made, and what the user should be told about it."""

    node: VehicleNode
    notes: list[str] = field(default_factory=list)


def description_params(description: VehicleDescription) -> ParameterStore:
    """The defaults with the description's values on top."""
    params = default_store()
    params.update(description.params)
    return params


def build_vehicle_with_state(
    description: VehicleDescription,
    home: GeoPoint,
    state: StateDir | None,
    notes: list[str],
    loaded: Mapping[str, float] | None = None,
) -> tuple[Vehicle, dict[int, Mission]]:
    """The described vehicle at ``home`` with the stored parameters and plans.

    The stored parameters go over the description's values, and ``loaded`` (the values
    of ``--param-file`` files, checked: :func:`mavlink_bridge.node.param_file.read_parm_files`)
    over both and are stored, as a ground station's ``param load`` would; all before
    the vehicle is built, so that those read only at start (the estimator's,
    MAV_SYSID) take effect, as after a reboot.
    """
    params = description_params(description)
    mission = description.mission
    plans: dict[int, Mission] = {0: mission}
    if state is not None:
        for warning in state.load_params(params):
            notes.append(f"params.json: {warning}")
        stored = state.load_plans()
        if state.plan_file(0).exists():
            plans = stored
        else:
            plans = {**stored, 0: mission}
            if len(mission):
                notes.append(
                    f"no stored mission: loaded the {description.kind}'s ({len(mission)} items)"
                )
    if loaded:
        params.update(loaded)
        if state is not None:
            try:
                state.store_params(params)
            except StorageError as exc:
                notes.append(f"--param-file: values in use, not stored: {exc}")
    vehicle = Vehicle(description.model, home, params, sonar_ring=description.sonar_ring)
    return vehicle, plans


def build_node(
    description: VehicleDescription,
    home: GeoPoint,
    state: StateDir | None,
    *,
    system_id: int | None = None,
    now: float = 0.0,
    loaded: Mapping[str, float] | None = None,
    identity: IdentityFor = identity_for,
) -> Startup:
    """The node ``rover run`` serves; ``system_id`` overrides MAV_SYSID, ``loaded`` as
    for :func:`build_vehicle_with_state`."""
    notes: list[str] = []
    if state is not None:
        # Before anything is read or written: what a write cut short by a crash left.
        removed = state.remove_stale_temporaries()
        if removed:
            notes.append(f"removed {len(removed)} temporary file(s) of writes a crash cut short")
    vehicle, plans = build_vehicle_with_state(description, home, state, notes, loaded)
    sysid = startup_system_id(vehicle.params, system_id)
    node = VehicleNode(vehicle, now, identity=identity(sysid, state), plans=plans, system_id=sysid)
    return Startup(node=node, notes=notes)


def rebuilder(
    description: VehicleDescription,
    home: GeoPoint,
    state: StateDir | None,
    system_id: int | None = None,
    loaded: Mapping[str, float] | None = None,
    identity: IdentityFor = identity_for,
) -> RebuildNode:
    """What a reboot does: a new vehicle from the stored state.

    Like a power cycle of the real board's companion: parameters read only at start
    (MAV_SYSID, the estimator's) take effect; the world (real or simulated) goes on.
    """

    def rebuild(now: float) -> VehicleNode:
        vehicle, plans = build_vehicle_with_state(description, home, state, [], loaded)
        sysid = startup_system_id(vehicle.params, system_id)
        return VehicleNode(
            vehicle, now, identity=identity(sysid, state), plans=plans, system_id=sysid
        )

    return rebuild
