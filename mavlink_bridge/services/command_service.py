"""MAVLink commands (COMMAND_LONG, COMMAND_INT), SET_MODE and streamed position targets, sans-IO.

:class:`CommandService` decodes, checks and answers (one COMMAND_ACK per packet, on the
sender's link); every decision about the vehicle belongs to the :class:`CommandTarget`
the node implements, which answers with an :class:`Outcome`. :class:`PositionTarget` is
a decoded SET_POSITION_TARGET_*. The command table, the parameter checks, retransmissions
and the allowlist are in docs/architecture.md (the command service).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from enum import IntEnum
from typing import ClassVar, Protocol

from autopilot.mavlink_enums import (
    AttitudeTargetTypemask,
    MavCmd,
    MavFrame,
    MavModeFlag,
    MavResult,
    MavSeverity,
    PositionTargetTypemask,
)
from autopilot.mission import GLOBAL_FRAMES
from mavlink_bridge.services.peer import Peer
from mavlink_bridge.services.service import Outgoing, addressed_to_us
from mavlink_bridge.services.statustext import StatusTextSender
from mavlink_bridge.wire.codec import Frame
from mavlink_bridge.wire.messages import (
    AutopilotVersion,
    CommandAck,
    CommandInt,
    CommandLong,
    HomePosition,
    Message,
    MessageInterval,
    SetAttitudeTarget,
    SetMode,
    SetPositionTargetGlobalInt,
    SetPositionTargetLocalNed,
)

__all__ = [
    "DUPLICATE_WINDOW_S",
    "FORCE_ARM_MAGIC",
    "FORCE_ARM_MAGIC_QGC",
    "FORCE_DISARM_MAGIC",
    "OPEN_COMMANDS",
    "CommandService",
    "CommandStats",
    "CommandTarget",
    "MavCommand",
    "MavResult",
    "Outcome",
    "PositionTarget",
]

#: Seconds within which a COMMAND_LONG with confirmation > 0 counts as a repeat of the
#: last one. QGroundControl retries 3 times after about 1.2 s each, MAVSDK after 0.5 s.
DUPLICATE_WINDOW_S = 5.0
#: ARM_DISARM param2 values that skip the arming checks (MAVLink's, and QGC's Force Arm).
FORCE_ARM_MAGIC = 21196.0
FORCE_ARM_MAGIC_QGC = 2989.0
#: ARM_DISARM param2 that disarms even while moving (QGC's Emergency Stop, MAVSDK).
FORCE_DISARM_MAGIC = 21196.0

MSG_ID_AUTOPILOT_VERSION = AutopilotVersion.MSG_ID
MSG_ID_HOME_POSITION = HomePosition.MSG_ID

_MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = MavModeFlag.CUSTOM_MODE_ENABLED
_MAX_SEVERITY = int(max(MavSeverity))
_DEG_E7 = 1e7
_MAX_MSG_ID = 0xFFFFFF  # MAVLink 2 message ids are 24 bits
_INT32_MAX = 0x7FFF_FFFF
_MAX_SEQ = 0xFFFF
_MAX_CUSTOM_MODE = 0xFFFFFFFF
_MAX_BASE_MODE = 0xFF
_SPEED_NO_CHANGE = -1.0
_SPEED_DEFAULT = -2.0
_INTERVAL_OFF_US = -1.0
_NO_ACTION = -1

# MAV_FRAME numbers.
_AMSL_FRAMES = frozenset({MavFrame.GLOBAL, MavFrame.GLOBAL_INT})
_FRAME_LOCAL_NED = MavFrame.LOCAL_NED
_FRAME_LOCAL_OFFSET_NED = MavFrame.LOCAL_OFFSET_NED
_BODY_FRAMES = frozenset({MavFrame.BODY_NED, MavFrame.BODY_OFFSET_NED, MavFrame.BODY_FRD})

# POSITION_TARGET_TYPEMASK bits.
_IGNORE_X = PositionTargetTypemask.X_IGNORE
_IGNORE_Y = PositionTargetTypemask.Y_IGNORE
_IGNORE_VX = PositionTargetTypemask.VX_IGNORE
_IGNORE_VY = PositionTargetTypemask.VY_IGNORE
_IGNORE_YAW = PositionTargetTypemask.YAW_IGNORE
_IGNORE_YAW_RATE = PositionTargetTypemask.YAW_RATE_IGNORE


class MavCommand(IntEnum):
    """The MAV_CMD numbers this service handles (of the generated ``MavCmd``); every other
    one is UNSUPPORTED."""

    NAV_RETURN_TO_LAUNCH = MavCmd.NAV_RETURN_TO_LAUNCH
    DO_SET_MODE = MavCmd.DO_SET_MODE
    DO_CHANGE_SPEED = MavCmd.DO_CHANGE_SPEED
    DO_SET_HOME = MavCmd.DO_SET_HOME
    DO_REPOSITION = MavCmd.DO_REPOSITION
    DO_SET_MISSION_CURRENT = MavCmd.DO_SET_MISSION_CURRENT
    PREFLIGHT_STORAGE = MavCmd.PREFLIGHT_STORAGE
    PREFLIGHT_REBOOT_SHUTDOWN = MavCmd.PREFLIGHT_REBOOT_SHUTDOWN
    MISSION_START = MavCmd.MISSION_START
    COMPONENT_ARM_DISARM = MavCmd.COMPONENT_ARM_DISARM
    GET_HOME_POSITION = MavCmd.GET_HOME_POSITION
    GET_MESSAGE_INTERVAL = MavCmd.GET_MESSAGE_INTERVAL
    SET_MESSAGE_INTERVAL = MavCmd.SET_MESSAGE_INTERVAL
    REQUEST_MESSAGE = MavCmd.REQUEST_MESSAGE
    REQUEST_AUTOPILOT_CAPABILITIES = MavCmd.REQUEST_AUTOPILOT_CAPABILITIES


# Idempotent requests: a repeat runs again, not just re-ACKed, since its sender has often
# lost the requested message too (docs/architecture.md, the command service).
_REPEATABLE = frozenset(
    {
        MavCommand.REQUEST_MESSAGE,
        MavCommand.REQUEST_AUTOPILOT_CAPABILITIES,
        MavCommand.GET_HOME_POSITION,
        MavCommand.GET_MESSAGE_INTERVAL,
        MavCommand.SET_MESSAGE_INTERVAL,
    }
)
_RESULTS = frozenset(int(r) for r in MavResult)
#: Commands that only read: open to senders outside the allowlist.
OPEN_COMMANDS = frozenset(
    {
        MavCommand.REQUEST_MESSAGE,
        MavCommand.REQUEST_AUTOPILOT_CAPABILITIES,
        MavCommand.GET_HOME_POSITION,
        MavCommand.GET_MESSAGE_INTERVAL,
        MavCommand.SET_MESSAGE_INTERVAL,
    }
)


@dataclass(frozen=True, slots=True, kw_only=True)
class Outcome:
    """What the target made of a command.

    ``result`` is a MAV_RESULT (0 ACCEPTED, 1 TEMPORARILY_REJECTED, 2 DENIED,
    3 UNSUPPORTED, 4 FAILED); ``text``, if any, goes out as a STATUSTEXT of
    ``severity`` (MAV_SEVERITY; 2 CRITICAL for "PreArm: ..." refusals) with the ACK.
    Every call must return its final result: there is no follow-up for 5 IN_PROGRESS.
    """

    result: int
    text: str | None = None
    severity: int = MavSeverity.INFO


@dataclass(frozen=True, slots=True, kw_only=True)
class PositionTarget:
    """One streamed guided setpoint (SET_POSITION_TARGET_*), in SI units.

    At most one position, given as a pair: ``lat_deg``/``lon_deg`` (WGS84),
    ``n_m``/``e_m`` (NED from the local origin), ``dn_m``/``de_m`` (NED offset from the
    vehicle's position when used) or ``forward_m``/``right_m`` (offset along the
    vehicle's heading when used). At most one velocity pair: ``vn_mps``/``ve_mps``
    (north/east) or ``vforward_mps``/``vright_mps`` (along/right of the heading). At
    least one position, velocity, yaw or yaw rate. Yaw: ``yaw_rad`` (heading from north,
    clockwise) or ``yaw_offset_rad`` (relative to the heading when used);
    ``yaw_rate_radps`` clockwise. A target with only a yaw (or yaw rate) is ArduPilot
    Rover's heading-and-speed (turn-rate-and-speed) target: at zero speed, or at
    ``thrust_norm`` (-1 to 1, SET_ATTITUDE_TARGET's thrust) times the default speed. None
    means "not given" (ignored by type_mask). ``frame`` is the MAV_FRAME it arrived in,
    ``time_boot_ms`` the sender's timestamp.
    """

    frame: int
    time_boot_ms: int = 0
    lat_deg: float | None = None
    lon_deg: float | None = None
    n_m: float | None = None
    e_m: float | None = None
    dn_m: float | None = None
    de_m: float | None = None
    forward_m: float | None = None
    right_m: float | None = None
    vn_mps: float | None = None
    ve_mps: float | None = None
    vforward_mps: float | None = None
    vright_mps: float | None = None
    yaw_rad: float | None = None
    yaw_offset_rad: float | None = None
    yaw_rate_radps: float | None = None
    thrust_norm: float | None = None

    def __post_init__(self) -> None:
        positions = [
            (self.lat_deg, self.lon_deg),
            (self.n_m, self.e_m),
            (self.dn_m, self.de_m),
            (self.forward_m, self.right_m),
        ]
        velocities = [(self.vn_mps, self.ve_mps), (self.vforward_mps, self.vright_mps)]
        for a, b in positions + velocities:
            if (a is None) != (b is None):
                raise ValueError("a position or velocity needs both of its components")
        given_positions = sum(a is not None for a, _ in positions)
        given_velocities = sum(a is not None for a, _ in velocities)
        if given_positions > 1 or given_velocities > 1:
            raise ValueError("at most one position and one velocity")
        yaws = (self.yaw_rad, self.yaw_offset_rad, self.yaw_rate_radps)
        if given_positions + given_velocities == 0 and all(v is None for v in yaws):
            raise ValueError("a target needs a position, a velocity, a yaw or a yaw rate")
        if self.yaw_rad is not None and self.yaw_offset_rad is not None:
            raise ValueError("an absolute or a relative yaw, not both")

    @property
    def has_position(self) -> bool:
        return any(v is not None for v in (self.lat_deg, self.n_m, self.dn_m, self.forward_m))

    @property
    def has_velocity(self) -> bool:
        return self.vn_mps is not None or self.vforward_mps is not None

    @property
    def relative(self) -> bool:
        """True if the target must be :meth:`resolved` with the vehicle's pose first."""
        return any(
            v is not None
            for v in (self.dn_m, self.forward_m, self.vforward_mps, self.yaw_offset_rad)
        )

    def resolved(self, *, n_m: float, e_m: float, yaw_rad: float) -> PositionTarget:
        """This target with every relative part made absolute, for a vehicle at ``n_m``,
        ``e_m`` (NED from the local origin) heading ``yaw_rad`` (from north, clockwise).

        Offsets become ``n_m``/``e_m``, body velocities ``vn_mps``/``ve_mps``, a relative
        yaw ``yaw_rad`` (wrapped to [-pi, pi)). An absolute target comes back unchanged.
        """
        if not self.relative:
            return self
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        north, east = self.n_m, self.e_m
        if self.dn_m is not None and self.de_m is not None:
            north, east = n_m + self.dn_m, e_m + self.de_m
        elif self.forward_m is not None and self.right_m is not None:
            north = n_m + c * self.forward_m - s * self.right_m
            east = e_m + s * self.forward_m + c * self.right_m
        vn, ve = self.vn_mps, self.ve_mps
        if self.vforward_mps is not None and self.vright_mps is not None:
            vn = c * self.vforward_mps - s * self.vright_mps
            ve = s * self.vforward_mps + c * self.vright_mps
        yaw = self.yaw_rad
        if self.yaw_offset_rad is not None:
            yaw = (yaw_rad + self.yaw_offset_rad + math.pi) % (2.0 * math.pi) - math.pi
        return PositionTarget(
            frame=_FRAME_LOCAL_NED if self.lat_deg is None else self.frame,
            time_boot_ms=self.time_boot_ms,
            lat_deg=self.lat_deg,
            lon_deg=self.lon_deg,
            n_m=north,
            e_m=east,
            vn_mps=vn,
            ve_mps=ve,
            yaw_rad=yaw,
            yaw_rate_radps=self.yaw_rate_radps,
            thrust_norm=self.thrust_norm,
        )


class CommandTarget(Protocol):
    """What the service asks of the vehicle; the runner implements it.

    Results are MAV_RESULT codes; an unknown code from the target is sent as FAILED.
    ``link`` is the link the request came on (the requested message goes there).
    """

    def arm(self, force: bool, now: float) -> Outcome: ...
    def disarm(self, force: bool, now: float) -> Outcome: ...
    def set_mode(self, custom_mode: int, now: float) -> Outcome: ...
    def mission_start(self, first_seq: int, last_seq: int, now: float) -> Outcome: ...
    def return_to_launch(self, now: float) -> Outcome: ...
    def reposition(
        self, lat_deg: float, lon_deg: float, speed_mps: float | None, now: float
    ) -> Outcome: ...
    def position_target(self, target: PositionTarget, now: float) -> None: ...
    def change_speed(self, speed_mps: float, now: float) -> Outcome: ...
    def set_home(
        self, lat_deg: float | None, lon_deg: float | None, alt_m: float | None, now: float
    ) -> Outcome: ...
    def set_mission_current(self, seq: int, now: float) -> Outcome: ...
    def request_message(self, message_id: int, link: str, now: float) -> int: ...
    def set_message_interval(
        self, message_id: int, interval_us: float, link: str, now: float
    ) -> int: ...
    def preflight_storage(self, param_action: int, mission_action: int, now: float) -> Outcome: ...
    def reboot(self, autopilot_action: int, now: float) -> Outcome: ...


@dataclass(frozen=True, slots=True, kw_only=True)
class CommandStats:
    """Counters since the service was made (a snapshot).

    ``acks``: COMMAND_ACKs sent, per MAV_RESULT (re-ACKs of duplicates included).
    ``unsupported_commands``: command id -> times this service answered it UNSUPPORTED
    (unknown commands). ``unsupported_messages``: message id -> times the target
    answered REQUEST_MESSAGE / SET_MESSAGE_INTERVAL for it UNSUPPORTED.
    ``duplicates``: COMMAND_LONG repeats re-ACKed without running. ``not_for_us``:
    commands, SET_MODEs and targets addressed to another system or component.
    ``set_modes`` / ``refused_set_modes``: SET_MODE messages passed on / dropped for a
    missing CUSTOM_MODE flag. ``targets`` / ``dropped_targets``: position targets passed
    on / dropped. ``not_allowed``: commands DENIED, SET_MODEs and targets dropped,
    because the sender is not on the allowlist.
    """

    acks: Mapping[int, int]
    unsupported_commands: Mapping[int, int]
    unsupported_messages: Mapping[int, int]
    duplicates: int
    not_for_us: int
    set_modes: int
    refused_set_modes: int
    targets: int
    dropped_targets: int
    not_allowed: int = 0


@dataclass(frozen=True, slots=True, kw_only=True)
class _Location:
    """A command's position: degrees, and an altitude only if it is AMSL and a number."""

    lat_deg: float
    lon_deg: float
    alt_amsl_m: float | None


@dataclass(frozen=True, slots=True, kw_only=True)
class _Call:
    """A COMMAND_LONG or COMMAND_INT in one form. ``location`` None: not a global frame."""

    command: int
    param1: float
    param2: float
    param3: float
    param4: float
    location: _Location | None


@dataclass(frozen=True, slots=True, kw_only=True)
class _Executed:
    """The last COMMAND_LONG run for a sender, to recognise its retransmissions."""

    command: int
    params: tuple[float, ...]
    result: int
    seen_s: float


class _DeniedError(Exception):
    """A parameter a command needs is invalid: the answer is DENIED."""


# ---------------------------------------------------------------------------------------
# Parameter decoding: the one place that knows how a float parameter may be read.


def _integer(value: float, low: int, high: int) -> int:
    """``value`` as an integer in ``low``...``high``; :class:`_DeniedError` otherwise."""
    if not math.isfinite(value) or value != math.floor(value) or not low <= value <= high:
        raise _DeniedError
    return int(value)


def _optional_integer(value: float, low: int, high: int, unset: int) -> int:
    """As :func:`_integer`, but NaN (MAVLink's "not given") is ``unset``."""
    return unset if math.isnan(value) else _integer(value, low, high)


def _lat_lon(location: _Location | None) -> tuple[float, float]:
    """A usable latitude/longitude pair in degrees; :class:`_DeniedError` otherwise."""
    if location is None:
        raise _DeniedError  # a frame that is not global: ArduPilot says DENIED
    lat, lon = location.lat_deg, location.lon_deg
    if not (math.isfinite(lat) and math.isfinite(lon)):
        raise _DeniedError
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        raise _DeniedError
    return lat, lon


def _same(a: tuple[float, ...], b: tuple[float, ...]) -> bool:
    """Equal parameter lists, NaN equal to NaN (a retransmission repeats them bit for bit)."""
    return all(x == y or (math.isnan(x) and math.isnan(y)) for x, y in zip(a, b, strict=True))


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


class CommandService:
    """Answers the commands of ``system_id``/``component_id`` through ``target``.

    ``duplicate_window_s``: how long a COMMAND_LONG repeat with confirmation > 0 is
    recognised after the previous packet of that command. ``allowed``: may this source
    system change the vehicle (default: anyone)?
    """

    #: The messages :meth:`receive` acts on (a runner may pass only these).
    HANDLES: ClassVar[tuple[type[Message], ...]] = (
        CommandLong,
        CommandInt,
        SetMode,
        SetPositionTargetGlobalInt,
        SetPositionTargetLocalNed,
        SetAttitudeTarget,
    )

    def __init__(
        self,
        target: CommandTarget,
        system_id: int = 1,
        component_id: int = 1,
        *,
        duplicate_window_s: float = DUPLICATE_WINDOW_S,
        texts: StatusTextSender | None = None,
        allowed: Callable[[int], bool] | None = None,
        intervals: Callable[[int, str], int | None] | None = None,
    ) -> None:
        if not 1 <= system_id <= 255 or not 0 <= component_id <= 255:
            raise ValueError(f"bad ids {system_id}/{component_id}")
        if not (math.isfinite(duplicate_window_s) and duplicate_window_s >= 0):
            raise ValueError(f"duplicate_window_s must be >= 0, not {duplicate_window_s}")
        self._target = target
        self._system_id = system_id
        self._component_id = component_id
        self._duplicate_window_s = duplicate_window_s
        self._texts = texts or StatusTextSender()
        self._allowed: Callable[[int], bool] = allowed or (lambda src_system: True)
        #: GET_MESSAGE_INTERVAL's answer: (message id, link) -> interval in us, -1 not
        #: streamed there, None a message never sent (no ``intervals``: UNSUPPORTED).
        self._intervals = intervals
        self._not_allowed = 0
        self._outbox: list[Outgoing] = []
        self._executed: dict[tuple[int, int], _Executed] = {}
        self._acks: dict[int, int] = {}
        self._unsupported_commands: dict[int, int] = {}
        self._unsupported_messages: dict[int, int] = {}
        self._duplicates = 0
        self._not_for_us = 0
        self._set_modes = 0
        self._refused_set_modes = 0
        self._targets = 0
        self._dropped_targets = 0

    @property
    def stats(self) -> CommandStats:
        return CommandStats(
            acks=dict(self._acks),
            unsupported_commands=dict(self._unsupported_commands),
            unsupported_messages=dict(self._unsupported_messages),
            duplicates=self._duplicates,
            not_for_us=self._not_for_us,
            set_modes=self._set_modes,
            refused_set_modes=self._refused_set_modes,
            targets=self._targets,
            dropped_targets=self._dropped_targets,
            not_allowed=self._not_allowed,
        )

    # -- the Service protocol -------------------------------------------------------

    def receive(self, frame: Frame, link: str, now: float) -> None:
        message = frame.message
        if isinstance(message, CommandLong):
            if self._for_us(message.target_system, message.target_component):
                self.handle_command_long(
                    message, Peer(link, frame.src_system, frame.src_component), now
                )
        elif isinstance(message, CommandInt):
            if self._for_us(message.target_system, message.target_component):
                self.handle_command_int(
                    message, Peer(link, frame.src_system, frame.src_component), now
                )
        elif isinstance(message, SetMode):
            if message.target_system != self._system_id:
                self._not_for_us += 1
            elif self._permitted(frame):
                self.handle_set_mode(message, link, now)
        elif isinstance(message, SetPositionTargetGlobalInt):
            if self._for_us(message.target_system, message.target_component) and self._permitted(
                frame
            ):
                self.handle_set_position_target_global_int(message, now)
        elif isinstance(message, SetPositionTargetLocalNed):
            if self._for_us(message.target_system, message.target_component) and self._permitted(
                frame
            ):
                self.handle_set_position_target_local_ned(message, now)
        elif (
            isinstance(message, SetAttitudeTarget)
            and self._for_us(message.target_system, message.target_component)
            and self._permitted(frame)
        ):
            self.handle_set_attitude_target(message, now)

    def messages_to_send(self, now: float) -> list[Outgoing]:
        out, self._outbox = self._outbox, []
        return out

    def next_deadline(self) -> float | None:
        """Never: nothing here times out (old retransmission records expire lazily)."""
        return None

    def on_timer(self, now: float) -> None:
        """Nothing to do."""

    # -- handlers -------------------------------------------------------------------

    def handle_command_long(self, message: CommandLong, peer: Peer, now: float) -> None:
        params = (
            message.param1,
            message.param2,
            message.param3,
            message.param4,
            message.param5,
            message.param6,
            message.param7,
        )
        key = (peer.system, peer.component)
        last = self._executed.get(key)
        if (
            message.confirmation > 0
            and message.command not in _REPEATABLE
            and last is not None
            and last.command == message.command
            and now - last.seen_s <= self._duplicate_window_s
            and _same(last.params, params)
        ):
            self._duplicates += 1
            self._executed[key] = _Executed(
                command=last.command, params=last.params, result=last.result, seen_s=now
            )
            self._ack(peer, message.command, last.result)
            return
        # COMMAND_LONG positions are float degrees; DO_SET_HOME's altitude is AMSL, as
        # ArduPilot reads it (it converts COMMAND_LONG with MAV_FRAME_GLOBAL for it).
        location = _Location(
            lat_deg=message.param5,
            lon_deg=message.param6,
            alt_amsl_m=message.param7 if math.isfinite(message.param7) else None,
        )
        call = _Call(
            command=message.command,
            param1=message.param1,
            param2=message.param2,
            param3=message.param3,
            param4=message.param4,
            location=location,
        )
        result = self._execute(call, peer, now)
        self._forget_old(now)
        self._executed[key] = _Executed(
            command=message.command, params=params, result=result, seen_s=now
        )

    def handle_command_int(self, message: CommandInt, peer: Peer, now: float) -> None:
        location = None
        if message.frame in GLOBAL_FRAMES:
            amsl = message.frame in _AMSL_FRAMES and math.isfinite(message.z)
            location = _Location(
                lat_deg=message.x / _DEG_E7,
                lon_deg=message.y / _DEG_E7,
                alt_amsl_m=message.z if amsl else None,
            )
        call = _Call(
            command=message.command,
            param1=message.param1,
            param2=message.param2,
            param3=message.param3,
            param4=message.param4,
            location=location,
        )
        self._execute(call, peer, now)

    def handle_set_mode(self, message: SetMode, link: str, now: float) -> None:
        if not message.base_mode & _MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            self._refused_set_modes += 1
            return
        self._set_modes += 1
        outcome = self._target.set_mode(message.custom_mode, now)
        self._say(outcome, link)

    def handle_set_position_target_global_int(
        self, message: SetPositionTargetGlobalInt, now: float
    ) -> None:
        target = _global_target(message)
        self._take_target(target, now)

    def handle_set_position_target_local_ned(
        self, message: SetPositionTargetLocalNed, now: float
    ) -> None:
        target = _local_target(message)
        self._take_target(target, now)

    def handle_set_attitude_target(self, message: SetAttitudeTarget, now: float) -> None:
        self._take_target(_attitude_target(message), now)

    # -- commands -------------------------------------------------------------------

    def _execute(self, call: _Call, peer: Peer, now: float) -> int:
        """Run one command and queue its text and ACK; return the result sent."""
        if call.command not in OPEN_COMMANDS and not self._allowed(peer.system):
            self._not_allowed += 1
            self._ack(peer, call.command, MavResult.DENIED)
            return int(MavResult.DENIED)
        try:
            outcome = self._dispatch(call, peer, now)
        except _DeniedError:
            outcome = Outcome(result=MavResult.DENIED)
        result = outcome.result if outcome.result in _RESULTS else int(MavResult.FAILED)
        if result == MavResult.UNSUPPORTED and call.command not in _COMMAND_IDS:
            self._unsupported_commands[call.command] = (
                self._unsupported_commands.get(call.command, 0) + 1
            )
        self._say(outcome, peer.link)
        self._ack(peer, call.command, result)
        return result

    def _dispatch(self, call: _Call, peer: Peer, now: float) -> Outcome:
        command = call.command
        target = self._target
        if command == MavCommand.COMPONENT_ARM_DISARM:
            return self._arm_disarm(call, now)
        if command == MavCommand.DO_SET_MODE:
            base_mode = _integer(call.param1, 0, _MAX_BASE_MODE)
            custom_mode = _integer(call.param2, 0, _MAX_CUSTOM_MODE)
            if not base_mode & _MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                raise _DeniedError  # no mapping from MAV_MODE to rover modes (ArduPilot: DENIED)
            return target.set_mode(custom_mode, now)
        if command == MavCommand.MISSION_START:
            first = _optional_integer(call.param1, 0, _MAX_SEQ, 0)
            last = _optional_integer(call.param2, 0, _MAX_SEQ, 0)
            return target.mission_start(first, last, now)
        if command == MavCommand.NAV_RETURN_TO_LAUNCH:
            return target.return_to_launch(now)
        if command == MavCommand.DO_REPOSITION:
            lat, lon = _lat_lon(call.location)
            if lat == 0.0 and lon == 0.0:
                raise _DeniedError
            speed = call.param1
            if math.isnan(speed) or speed <= 0:
                return target.reposition(lat, lon, None, now)  # "default": no change
            if not math.isfinite(speed):
                raise _DeniedError
            return target.reposition(lat, lon, speed, now)
        if command == MavCommand.DO_CHANGE_SPEED:
            return self._change_speed(call, now)
        if command == MavCommand.DO_SET_HOME:
            return self._set_home(call, now)
        if command == MavCommand.DO_SET_MISSION_CURRENT:
            return target.set_mission_current(_integer(call.param1, 0, _MAX_SEQ), now)
        if command == MavCommand.REQUEST_MESSAGE:
            return self._request(_integer(call.param1, 0, _MAX_MSG_ID), peer, now)
        if command == MavCommand.REQUEST_AUTOPILOT_CAPABILITIES:
            return self._request(MSG_ID_AUTOPILOT_VERSION, peer, now)
        if command == MavCommand.GET_HOME_POSITION:
            return self._request(MSG_ID_HOME_POSITION, peer, now)
        if command == MavCommand.GET_MESSAGE_INTERVAL and self._intervals is not None:
            return self._get_message_interval(_integer(call.param1, 0, _MAX_MSG_ID), peer)
        if command == MavCommand.SET_MESSAGE_INTERVAL:
            message_id = _integer(call.param1, 0, _MAX_MSG_ID)
            interval_us = call.param2
            if not math.isfinite(interval_us) or interval_us < _INTERVAL_OFF_US:
                raise _DeniedError
            result = target.set_message_interval(message_id, interval_us, peer.link, now)
            return self._message_result(message_id, result)
        if command == MavCommand.PREFLIGHT_STORAGE:
            param_action = _optional_integer(call.param1, _NO_ACTION, 255, _NO_ACTION)
            mission_action = _optional_integer(call.param2, _NO_ACTION, 255, _NO_ACTION)
            return target.preflight_storage(param_action, mission_action, now)
        if command == MavCommand.PREFLIGHT_REBOOT_SHUTDOWN:
            return target.reboot(_integer(call.param1, 0, 255), now)
        return Outcome(result=MavResult.UNSUPPORTED)

    def _arm_disarm(self, call: _Call, now: float) -> Outcome:
        arm = _integer(call.param1, 0, 1)
        # param2 may be NaN ("not given", as MAVSDK sends it): then no force.
        if arm:
            force = call.param2 in (FORCE_ARM_MAGIC, FORCE_ARM_MAGIC_QGC)
            return self._target.arm(force, now)
        return self._target.disarm(call.param2 == FORCE_DISARM_MAGIC, now)

    def _change_speed(self, call: _Call, now: float) -> Outcome:
        speed_type = _integer(call.param1, 0, 3)
        if speed_type >= 2:  # climb / descent speed: a rover has none
            return Outcome(result=MavResult.UNSUPPORTED)
        speed_mps = call.param2
        if speed_mps == _SPEED_NO_CHANGE:
            return Outcome(result=MavResult.ACCEPTED)
        if speed_mps == _SPEED_DEFAULT:
            return Outcome(result=MavResult.UNSUPPORTED)  # no "back to default" call
        if not (math.isfinite(speed_mps) and speed_mps >= 0):
            raise _DeniedError
        return self._target.change_speed(speed_mps, now)

    def _set_home(self, call: _Call, now: float) -> Outcome:
        location = call.location
        use_current = call.param1 == 1.0 or (
            location is not None and location.lat_deg == 0.0 and location.lon_deg == 0.0
        )
        if use_current:
            return self._target.set_home(None, None, None, now)
        lat, lon = _lat_lon(location)
        alt = location.alt_amsl_m if location is not None else None
        return self._target.set_home(lat, lon, alt, now)

    def _get_message_interval(self, message_id: int, peer: Peer) -> Outcome:
        """MESSAGE_INTERVAL before the ACK, as ArduPilot sends them (see the table)."""
        assert self._intervals is not None
        interval_us = self._intervals(message_id, peer.link)
        reply = MessageInterval(
            message_id=message_id & 0xFFFF,
            interval_us=0 if interval_us is None else min(interval_us, _INT32_MAX),
        )
        self._outbox.append(Outgoing(message=reply, to=peer.link))
        if interval_us is None:
            return Outcome(result=MavResult.FAILED)
        return Outcome(result=MavResult.ACCEPTED)

    def _request(self, message_id: int, peer: Peer, now: float) -> Outcome:
        result = self._target.request_message(message_id, peer.link, now)
        return self._message_result(message_id, result)

    def _message_result(self, message_id: int, result: int) -> Outcome:
        if result == MavResult.UNSUPPORTED:
            self._unsupported_messages[message_id] = (
                self._unsupported_messages.get(message_id, 0) + 1
            )
        return Outcome(result=result)

    # -- position targets -----------------------------------------------------------

    def _take_target(self, target: PositionTarget | None, now: float) -> None:
        if target is None:
            self._dropped_targets += 1
            return
        self._targets += 1
        self._target.position_target(target, now)

    # -- helpers --------------------------------------------------------------------

    def _permitted(self, frame: Frame) -> bool:
        """May the sender of ``frame`` change the vehicle? Counted when not."""
        if self._allowed(frame.src_system):
            return True
        self._not_allowed += 1
        return False

    def _for_us(self, target_system: int, target_component: int) -> bool:
        if addressed_to_us(target_system, target_component, self._system_id, self._component_id):
            return True
        self._not_for_us += 1
        return False

    def _forget_old(self, now: float) -> None:
        window = self._duplicate_window_s
        stale = [key for key, e in self._executed.items() if now - e.seen_s > window]
        for key in stale:
            del self._executed[key]

    def _ack(self, peer: Peer, command: int, result: int) -> None:
        self._acks[result] = self._acks.get(result, 0) + 1
        ack = CommandAck(
            command=command,
            result=result,
            target_system=peer.system,
            target_component=peer.component,
        )
        self._outbox.append(Outgoing(message=ack, to=peer.link))

    def _say(self, outcome: Outcome, link: str) -> None:
        if not outcome.text:
            return
        severity = outcome.severity if 0 <= outcome.severity <= _MAX_SEVERITY else 6
        for message in self._texts.messages(severity, outcome.text):
            self._outbox.append(Outgoing(message=message, to=link))


_COMMAND_IDS = frozenset(int(c) for c in MavCommand)


# ---------------------------------------------------------------------------------------
# SET_POSITION_TARGET_* decoding: None means "drop it".


def _used(mask: int, *bits: int) -> bool:
    return not any(mask & bit for bit in bits)


def _yaw_fields(mask: int, yaw: float, yaw_rate: float) -> tuple[float | None, float | None] | None:
    """(yaw, yaw rate) as type_mask keeps them; None if a kept one is not a number."""
    yaw_rad = yaw if _used(mask, _IGNORE_YAW) else None
    yaw_rate_radps = yaw_rate if _used(mask, _IGNORE_YAW_RATE) else None
    if not _finite(*(v for v in (yaw_rad, yaw_rate_radps) if v is not None)):
        return None
    return yaw_rad, yaw_rate_radps


def _global_target(message: SetPositionTargetGlobalInt) -> PositionTarget | None:
    if message.coordinate_frame not in GLOBAL_FRAMES:
        return None
    mask = message.type_mask
    use_position = _used(mask, _IGNORE_X, _IGNORE_Y)
    use_velocity = _used(mask, _IGNORE_VX, _IGNORE_VY)
    yaws = _yaw_fields(mask, message.yaw, message.yaw_rate)
    if yaws is None or not (use_position or use_velocity or yaws != (None, None)):
        return None
    lat = lon = vn = ve = None
    if use_position:
        lat, lon = message.lat_int / _DEG_E7, message.lon_int / _DEG_E7
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0) or (lat == 0 and lon == 0):
            return None
    if use_velocity:
        vn, ve = message.vx, message.vy
        if not _finite(vn, ve):
            return None
    return PositionTarget(
        frame=message.coordinate_frame,
        time_boot_ms=message.time_boot_ms,
        lat_deg=lat,
        lon_deg=lon,
        vn_mps=vn,
        ve_mps=ve,
        yaw_rad=yaws[0],
        yaw_rate_radps=yaws[1],
    )


def _local_target(message: SetPositionTargetLocalNed) -> PositionTarget | None:
    frame = message.coordinate_frame
    if frame not in _BODY_FRAMES and frame not in (_FRAME_LOCAL_NED, _FRAME_LOCAL_OFFSET_NED):
        return None
    mask = message.type_mask
    use_position = _used(mask, _IGNORE_X, _IGNORE_Y)
    use_velocity = _used(mask, _IGNORE_VX, _IGNORE_VY)
    yaws = _yaw_fields(mask, message.yaw, message.yaw_rate)
    if yaws is None or not (use_position or use_velocity or yaws != (None, None)):
        return None
    x, y = (message.x, message.y) if use_position else (None, None)
    vx, vy = (message.vx, message.vy) if use_velocity else (None, None)
    if not _finite(*(v for v in (x, y, vx, vy) if v is not None)):
        return None
    yaw_rad, yaw_rate_radps = yaws
    if frame in _BODY_FRAMES:
        return PositionTarget(
            frame=frame,
            time_boot_ms=message.time_boot_ms,
            forward_m=x,
            right_m=y,
            vforward_mps=vx,
            vright_mps=vy,
            yaw_offset_rad=yaw_rad,
            yaw_rate_radps=yaw_rate_radps,
        )
    offset = frame == _FRAME_LOCAL_OFFSET_NED
    return PositionTarget(
        frame=frame,
        time_boot_ms=message.time_boot_ms,
        n_m=None if offset else x,
        e_m=None if offset else y,
        dn_m=x if offset else None,
        de_m=y if offset else None,
        vn_mps=vx,
        ve_mps=vy,
        yaw_rad=yaw_rad,
        yaw_rate_radps=yaw_rate_radps,
    )


_ATT_IGNORE_YAW_RATE = AttitudeTargetTypemask.BODY_YAW_RATE_IGNORE
_ATT_IGNORE_THRUST = AttitudeTargetTypemask.THROTTLE_IGNORE


def _attitude_target(message: SetAttitudeTarget) -> PositionTarget | None:
    """SET_ATTITUDE_TARGET as ArduPilot Rover reads it: the thrust must be used (it is the
    speed, times the default speed); the yaw rate if used, else the quaternion's yaw."""
    mask = message.type_mask
    if mask & _ATT_IGNORE_THRUST or not _finite(message.thrust):
        return None
    thrust = max(-1.0, min(1.0, message.thrust))
    if not mask & _ATT_IGNORE_YAW_RATE:
        if not _finite(message.body_yaw_rate):
            return None
        return PositionTarget(
            frame=_FRAME_LOCAL_NED,
            time_boot_ms=message.time_boot_ms,
            yaw_rate_radps=message.body_yaw_rate,
            thrust_norm=thrust,
        )
    if len(message.q) != 4 or not _finite(*message.q):
        return None
    w, x, y, z = message.q
    if w * w + x * x + y * y + z * z < 1e-6:
        return None
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return PositionTarget(
        frame=_FRAME_LOCAL_NED,
        time_boot_ms=message.time_boot_ms,
        yaw_rad=yaw,
        thrust_norm=thrust,
    )
