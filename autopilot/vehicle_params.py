"""What identifies and describes this vehicle to a ground station: its frame as ArduPilot
Rover numbers it, and its MAVLink system id."""

from __future__ import annotations

from autopilot.parameters import ParameterStore, ParamSpec, ParamType, fixed_param, int_param
from autopilot.vehicle_model import FrameKind

#: ArduPilot Rover's FRAME_TYPE for each frame this product drives. ArduPilot tells a
#: skid-steering rover from an Ackermann one by its servo output functions, not by
#: FRAME_TYPE, which only distinguishes omni (vectored-thrust) frames; both of ours are
#: 0 "Undefined", as on an ArduPilot rover with the same wheels.
_FRAME_TYPE: dict[FrameKind, int] = {FrameKind.DIFFERENTIAL: 0, FrameKind.ACKERMANN: 0}
_FRAME_CLASS_ROVER = 1


def frame_values(kind: FrameKind) -> dict[str, float]:
    """FRAME_CLASS and FRAME_TYPE as ArduPilot Rover describes a vehicle of frame ``kind``."""
    return {"FRAME_CLASS": float(_FRAME_CLASS_ROVER), "FRAME_TYPE": float(_FRAME_TYPE[kind])}


def startup_system_id(params: ParameterStore, override: int | None = None) -> int:
    """The MAVLink system id to start with: ``override`` if given, else MAV_SYSID.

    ``override`` (``rover sitl --sysid``) is checked like a set of MAV_SYSID and
    refused with :class:`ParameterError`; it is not stored.
    """
    if override is None:
        return int(params["MAV_SYSID"])
    return int(params.coerce("MAV_SYSID", override))


#: What identifies and describes this vehicle to a ground station.
VEHICLE_PARAMS: tuple[ParamSpec, ...] = (
    fixed_param(
        "FRAME_CLASS",
        ParamType.INT8,
        _FRAME_CLASS_ROVER,
        "",
        "ArduPilot frame class: a ground rover, not a boat or a balance bot.",
        "the vehicle is a rover",
        "Rover",
    ),
    fixed_param(
        "FRAME_TYPE",
        ParamType.INT8,
        0,
        "",
        "ArduPilot Rover frame type: 0 for any frame that is not omni, which covers both "
        "frames driven here (differential skid steering and Ackermann); which one the "
        "vehicle has comes from its model, not from this parameter.",
        "set by the vehicle model",
        "Undefined (not omni: differential or Ackermann)",
    ),
    int_param(
        "MAV_SYSID",
        ParamType.INT16,
        1,
        "",
        1,
        254,
        "MAVLink system id of this vehicle (ground stations drop 0 and take 255 for a "
        "ground station). Read at start: a change takes effect at the next start (reboot), "
        "as in ArduPilot. rover sitl --sysid overrides it for one run.",
    ),
)
