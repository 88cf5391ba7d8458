"""The ground-station failsafe (FS_GCS_ENABLE): heartbeat loss from MAV_GCS_SYSID."""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

from autopilot.failsafes.action import Action, Do, announce, cleared
from autopilot.parameters import ParameterStore, ParamSpec, ParamType, real_param
from autopilot.records import fast_init

#: The ground-station failsafe's parameters, with ArduPilot Rover's names and values.
GROUND_STATION_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec(
        name="FS_ACTION",
        type=ParamType.INT8,
        default=2,
        units="",
        min=0,
        max=4,
        description=(
            "What a GCS failsafe does. RTL falls back to HOLD without a position "
            "estimate; SmartRTL (3, 4) to the next choice without a recorded path."
        ),
        values=(
            (0, "nothing"),
            (1, "RTL"),
            (2, "HOLD"),
            (3, "SmartRTL or RTL"),
            (4, "SmartRTL or HOLD"),
        ),
    ),
    ParamSpec(
        name="FS_GCS_ENABLE",
        type=ParamType.INT8,
        default=0,
        units="",
        min=0,
        max=2,
        description=(
            "GCS failsafe: while armed, FS_ACTION once no heartbeat has come from "
            "MAV_GCS_SYSID for FS_GCS_TIMEOUT (never before the first one)."
        ),
        values=((0, "disabled"), (1, "enabled"), (2, "enabled, but continue in AUTO")),
    ),
    real_param("FS_GCS_TIMEOUT", 5.0, "s", 2.0, 120.0, "Heartbeat silence that is a GCS failsafe."),
    ParamSpec(
        name="MAV_GCS_SYSID",
        type=ParamType.INT16,
        default=255,
        units="",
        min=1,
        max=255,
        description="System id of the ground station whose heartbeats the GCS failsafe watches.",
    ),
    ParamSpec(
        name="MAV_OPTIONS",
        type=ParamType.INT16,
        default=0,
        units="",
        min=0,
        max=1,
        description=(
            "Bitmask. Bit 0 (1): commands that arm, disarm, change mode or move the vehicle "
            "(and guided setpoints) are accepted only from the ground station MAV_GCS_SYSID; "
            "clear: from any."
        ),
    ),
)


class GcsFailsafe(IntEnum):
    """FS_GCS_ENABLE values."""

    DISABLED = 0
    ENABLED = 1
    CONTINUE_AUTO = 2


@dataclass(frozen=True, slots=True, kw_only=True)
class GroundStationConfig:
    #: FS_GCS_ENABLE (a :class:`GcsFailsafe` value).
    enable: int
    #: Heartbeat silence (s) that is a loss.
    timeout_s: float
    #: The ground station watched (MAV_GCS_SYSID).
    gcs_sysid: int
    #: FS_ACTION, a :class:`~autopilot.failsafes.action.FailsafeAction` value.
    action: int

    @classmethod
    def from_params(cls, params: ParameterStore) -> GroundStationConfig:
        return cls(
            enable=int(params["FS_GCS_ENABLE"]),
            timeout_s=params["FS_GCS_TIMEOUT"],
            gcs_sysid=int(params["MAV_GCS_SYSID"]),
            action=int(params["FS_ACTION"]),
        )


@fast_init
@dataclass(frozen=True, slots=True, kw_only=True)
class GroundStationInputs:
    armed: bool
    #: The vehicle is in AUTO (FS_GCS_ENABLE 2 leaves it running).
    in_auto: bool


class GroundStationFailsafe:
    """While armed, once MAV_GCS_SYSID has been heard and then silent for longer than
    FS_GCS_TIMEOUT: FS_ACTION (with FS_GCS_ENABLE 2, AUTO continues). It lasts until a
    heartbeat comes back."""

    def __init__(self, config: GroundStationConfig) -> None:
        self.config = config
        #: The latest heartbeat time per system id.
        self.heard_s: dict[int, float] = {}
        self.active = False
        #: Heartbeats refused (a system id outside 1-255, or a time that is not finite).
        self.ignored = 0

    def configure(self, params: ParameterStore) -> None:
        self.config = GroundStationConfig.from_params(params)

    def note_heartbeat(self, sysid: int, now: float) -> None:
        """A ground station's heartbeat at ``now``; a bad one is counted and dropped."""
        if isinstance(sysid, bool) or not isinstance(sysid, int) or not 1 <= sysid <= 255:
            self.ignored += 1
            return
        if not math.isfinite(now):
            self.ignored += 1
            return
        self.heard_s[sysid] = max(now, self.heard_s.get(sysid, now))

    def check(self, now: float, inputs: GroundStationInputs) -> Action | None:
        config = self.config
        enabled = config.enable
        last = self.heard_s.get(config.gcs_sysid) if self.heard_s else None
        lost = (
            last is not None and enabled != GcsFailsafe.DISABLED and now - last > config.timeout_s
        )
        if self.active:
            if not lost:
                self.active = False
                return cleared("Failsafe cleared: GCS heartbeat restored")
            return None
        if not (lost and inputs.armed):
            return None
        self.active = True
        if enabled == GcsFailsafe.CONTINUE_AUTO and inputs.in_auto:
            return announce("Failsafe: GCS heartbeat lost, continuing AUTO")
        return Action(text="Failsafe: GCS heartbeat lost", do=Do.MODE, mode_action=config.action)
