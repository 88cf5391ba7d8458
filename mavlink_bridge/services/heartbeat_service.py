"""HEARTBEAT out (who we are, what mode, armed or not) and ground-station heartbeats in.

:class:`HeartbeatService` broadcasts a HEARTBEAT at 1 Hz and at once after a change of
what it says (:func:`base_mode`, :func:`system_status` follow ArduPilot Rover), and
records ground stations' heartbeats for the GCS failsafe (:meth:`HeartbeatService.gcs_lost`).
It owns no vehicle state and reads no clock. See docs/architecture.md (the heartbeat service).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from autopilot.mavlink_enums import MavAutopilot, MavModeFlag, MavState, MavType, RoverMode
from autopilot.modes import AUTOPILOT_MODES, MANUAL_INPUT_MODES, ModeNumber
from mavlink_bridge.services.service import Outgoing
from mavlink_bridge.wire.codec import Frame
from mavlink_bridge.wire.messages import Heartbeat, Message

MAV_TYPE_GROUND_ROVER = MavType.GROUND_ROVER
MAV_TYPE_GCS = MavType.GCS
MAV_AUTOPILOT_ARDUPILOTMEGA = MavAutopilot.ARDUPILOTMEGA
MAVLINK_VERSION = 3

MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = MavModeFlag.CUSTOM_MODE_ENABLED
MAV_MODE_FLAG_GUIDED_ENABLED = MavModeFlag.GUIDED_ENABLED
MAV_MODE_FLAG_MANUAL_INPUT_ENABLED = MavModeFlag.MANUAL_INPUT_ENABLED
MAV_MODE_FLAG_SAFETY_ARMED = MavModeFlag.SAFETY_ARMED

MAV_STATE_CALIBRATING = MavState.CALIBRATING
MAV_STATE_STANDBY = MavState.STANDBY
MAV_STATE_ACTIVE = MavState.ACTIVE
MAV_STATE_CRITICAL = MavState.CRITICAL

ROVER_MODE_INITIALISING = RoverMode.INITIALIZING
"""ArduRover's custom_mode while initialising (``Rover/mode.h`` ``INITIALISING``)."""

HEARTBEAT_PERIOD_S = 1.0
MAV_GCS_SYSID_DEFAULT = 255
"""ArduPilot's MAV_GCS_SYSID default: the ground station whose loss is a failsafe."""
FS_GCS_TIMEOUT_DEFAULT_S = 5.0
"""ArduPilot Rover's FS_GCS_TIMEOUT default."""

# ArduPilot Rover's has_manual_input() and is_autopilot_mode() for the modes we have.
_MANUAL_INPUT_MODES = MANUAL_INPUT_MODES
_AUTOPILOT_MODES = AUTOPILOT_MODES


@dataclass(frozen=True, slots=True, kw_only=True)
class VehicleIdentityState:
    """What the heartbeat announces, handed in by the runner every control cycle.

    ``failsafe``: any failsafe is active (GCS loss, position loss, ...).
    ``initialising``: the vehicle is still starting up (sensors, estimator).
    """

    mode: ModeNumber
    armed: bool
    failsafe: bool = False
    initialising: bool = False


def custom_mode(state: VehicleIdentityState) -> int:
    """The ArduRover mode number: INITIALISING (16) while initialising, else the mode."""
    return ROVER_MODE_INITIALISING if state.initialising else int(state.mode)


def base_mode(state: VehicleIdentityState) -> int:
    """ArduPilot Rover's ``GCS_MAVLINK_Rover::base_mode()``.

    CUSTOM_MODE_ENABLED (1) always; MANUAL_INPUT_ENABLED (64) in modes with manual input
    (MANUAL, and INITIALISING); GUIDED_ENABLED (8) in autopilot modes (AUTO, RTL,
    GUIDED); SAFETY_ARMED (128) when armed. HOLD has neither 64 nor 8. ArduPilot's
    STICK_MIXING (default 0) would add 64 to every mode but INITIALISING; we have none.
    ArduPilot drops 128 while initialising because it cannot be armed then; here the
    armed bit always tells the truth.
    """
    flags = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if state.initialising or state.mode in _MANUAL_INPUT_MODES:
        flags |= MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    elif state.mode in _AUTOPILOT_MODES:
        flags |= MAV_MODE_FLAG_GUIDED_ENABLED
    if state.armed:
        flags |= MAV_MODE_FLAG_SAFETY_ARMED
    return flags


def system_status(state: VehicleIdentityState) -> int:
    """ArduPilot Rover's ``vehicle_system_status()``, first match wins.

    5 CRITICAL in failsafe; 2 CALIBRATING while initialising; 3 STANDBY in HOLD (armed
    or not); 4 ACTIVE otherwise.
    """
    if state.failsafe:
        return MAV_STATE_CRITICAL
    if state.initialising:
        return MAV_STATE_CALIBRATING
    if state.mode is ModeNumber.HOLD:
        return MAV_STATE_STANDBY
    return MAV_STATE_ACTIVE


def heartbeat_for(state: VehicleIdentityState) -> Heartbeat:
    """The HEARTBEAT an ArduPilot Rover in ``state`` sends."""
    return Heartbeat(
        type=MAV_TYPE_GROUND_ROVER,
        autopilot=MAV_AUTOPILOT_ARDUPILOTMEGA,
        base_mode=base_mode(state),
        custom_mode=custom_mode(state),
        system_status=system_status(state),
        mavlink_version=MAVLINK_VERSION,
    )


class HeartbeatService:
    """Our 1 Hz HEARTBEAT, and the heartbeats of ground stations (see the module doc).

    The first heartbeat is due at ``now``. ``gcs_timeout_s`` is how recent a GCS
    heartbeat must be for :meth:`gcs_links` to list its link.
    """

    #: The messages :meth:`receive` acts on (a runner may pass only these).
    HANDLES: ClassVar[tuple[type[Message], ...]] = (Heartbeat,)

    def __init__(
        self,
        state: VehicleIdentityState,
        now: float,
        *,
        period_s: float = HEARTBEAT_PERIOD_S,
        gcs_timeout_s: float = FS_GCS_TIMEOUT_DEFAULT_S,
    ) -> None:
        if not period_s > 0:
            raise ValueError(f"period_s must be positive, not {period_s!r}")
        if not gcs_timeout_s > 0:
            raise ValueError(f"gcs_timeout_s must be positive, not {gcs_timeout_s!r}")
        self._state = state
        self._announced = heartbeat_for(state)
        self._period_s = period_s
        self._gcs_timeout_s = gcs_timeout_s
        self._due_s = now
        self._gcs_heard_s: dict[tuple[int, str], float] = {}

    @property
    def state(self) -> VehicleIdentityState:
        return self._state

    def update(self, state: VehicleIdentityState, now: float) -> None:
        """The vehicle's state this cycle; a change in what we announce is sent at once."""
        self._state = state
        announced = heartbeat_for(state)
        if announced != self._announced:
            self._announced = announced
            # Due now; the periodic grid restarts from here (a pending one merges in).
            self._due_s = now

    # -- Service ------------------------------------------------------------------------

    def receive(self, frame: Frame, link: str, now: float) -> None:
        if isinstance(frame.message, Heartbeat):
            self.handle_heartbeat(frame, frame.message, link, now)

    def messages_to_send(self, now: float) -> list[Outgoing]:
        if now < self._due_s:
            return []
        # The next one is a period after the one due, on the same grid; if we are a
        # whole period late, a period from now (one heartbeat, never a burst).
        following = self._due_s + self._period_s
        self._due_s = following if following > now else now + self._period_s
        return [Outgoing(message=self._announced, to=None)]

    def next_deadline(self) -> float:
        """When the next heartbeat is due (the time of the change if one is pending)."""
        return self._due_s

    def on_timer(self, now: float) -> None:
        # messages_to_send checks the deadline itself, so a late or missed timer can
        # never lose a heartbeat; there is nothing else to time out.
        return None

    # -- Ground stations ----------------------------------------------------------------

    def handle_heartbeat(self, frame: Frame, message: Heartbeat, link: str, now: float) -> None:
        if message.type != MAV_TYPE_GCS or frame.src_system == 0:
            return
        self._gcs_heard_s[(frame.src_system, link)] = now

    def gcs_links(self, now: float, sysid: int | None = None) -> frozenset[str]:
        """Links on which a GCS (``sysid``, or any) was heard less than gcs_timeout_s ago."""
        return frozenset(
            link
            for (heard_sysid, link), heard_s in self._gcs_heard_s.items()
            if (sysid is None or heard_sysid == sysid) and now - heard_s < self._gcs_timeout_s
        )

    def last_gcs_heartbeat_s(self, sysid: int) -> float | None:
        """When a GCS heartbeat from ``sysid`` last arrived, on any link; None if never."""
        times = [heard_s for (s, _), heard_s in self._gcs_heard_s.items() if s == sysid]
        return max(times) if times else None

    def gcs_lost(
        self,
        now: float,
        sysid: int = MAV_GCS_SYSID_DEFAULT,
        timeout_s: float = FS_GCS_TIMEOUT_DEFAULT_S,
    ) -> bool:
        """ArduPilot Rover's ``gcs_failsafe_check``: no heartbeat from ``sysid`` for timeout_s.

        A GCS never heard is never lost (ArduPilot: "we've never seen the GCS, so we
        never failsafe for not seeing it"), so a vehicle started without one does not
        enter failsafe at once. Lost from exactly ``timeout_s`` after the last one.
        """
        last_s = self.last_gcs_heartbeat_s(sysid)
        return last_s is not None and now - last_s >= timeout_s
