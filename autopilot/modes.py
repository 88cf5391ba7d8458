"""Vehicle modes: an Enum of ArduRover's numbers plus one object per mode.

:class:`ModeNumber` holds ArduPilot Rover's numbers; each mode object has ``enter``
(which may refuse), ``exit``, ``update(now, ctx) -> ModeCommand`` and its capabilities
(``requires_position``, ``allows_arming``); :func:`steer_to_heading` steers the heading
modes. A refusal leaves the old mode in force; modes never read a clock. See
docs/architecture.md (the modes) and docs/mavlink.md (modes).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from typing import Protocol

from autopilot.angles import wrap_pi
from autopilot.executor import DriveTo, HoldAt, MissionExecutor, NavDirective
from autopilot.mavlink_enums import RoverMode
from autopilot.parameters import (
    ParameterStore,
    ParamSpec,
    ParamType,
    enum_param,
    int_param,
    real_param,
)
from autopilot.records import fast_init
from autopilot.tracker import Pose2D
from autopilot.vehicle_model import Ackermann, VehicleModel

GRAVITY_MPS2 = 9.80665
#: Heading error to turn-rate gain (1/s): ArduPilot's ATC_STR_ANG_P default.
HEADING_GAIN_PER_S = 2.0
#: Sticks below this are centred (ArduPilot's dead zone, as a fraction of full stick).
STICK_DEADZONE = 0.03
#: CIRCLE: chords of about this length (m), at least this many, and the least radius.
CIRCLE_CHORD_M = 2.0
CIRCLE_MIN_CHORDS = 12
CIRCLE_MAX_CHORDS = 360
CIRCLE_MIN_RADIUS_M = 1.0


class ModeNumber(IntEnum):
    """ArduRover ``custom_mode`` numbers."""

    MANUAL = RoverMode.MANUAL
    ACRO = RoverMode.ACRO
    STEERING = RoverMode.STEERING
    HOLD = RoverMode.HOLD
    LOITER = RoverMode.LOITER
    SIMPLE = RoverMode.SIMPLE
    CIRCLE = RoverMode.CIRCLE
    AUTO = RoverMode.AUTO
    RTL = RoverMode.RTL
    SMART_RTL = RoverMode.SMART_RTL
    GUIDED = RoverMode.GUIDED


#: Modes that read the pilot's sticks (ArduPilot's ``has_manual_input``).
MANUAL_INPUT_MODES = frozenset({ModeNumber.MANUAL, ModeNumber.ACRO, ModeNumber.STEERING})
#: Modes that drive themselves (ArduPilot's ``is_autopilot_mode``).
AUTOPILOT_MODES = frozenset(
    {
        ModeNumber.LOITER,
        ModeNumber.CIRCLE,
        ModeNumber.AUTO,
        ModeNumber.RTL,
        ModeNumber.SMART_RTL,
        ModeNumber.GUIDED,
    }
)

#: Every mode ArduPilot Rover has, with the names its ground stations show (MODE1..6).
ROVER_MODE_NAMES: tuple[tuple[float, str], ...] = (
    (0, "Manual"),
    (1, "Acro"),
    (3, "Steering"),
    (4, "Hold"),
    (5, "Loiter"),
    (6, "Follow"),
    (7, "Simple"),
    (8, "Dock"),
    (9, "Circle"),
    (10, "Auto"),
    (11, "RTL"),
    (12, "SmartRTL"),
    (15, "Guided"),
)

#: The modes this vehicle has (ArduPilot Rover's numbers; no FOLLOW 6 or DOCK 8).
_OWN_MODES = tuple((v, name) for v, name in ROVER_MODE_NAMES if v in frozenset(ModeNumber))

#: The modes' parameters, with ArduPilot Rover's names, types, units, ranges and defaults.
MODE_PARAMS: tuple[ParamSpec, ...] = (
    enum_param(
        "INITIAL_MODE",
        ParamType.INT8,
        0,
        "The mode the vehicle starts in once its estimator is ready (INITIALISING until "
        "then). One that needs a position or a mission it does not have yet is refused, "
        "and the vehicle starts in MANUAL.",
        _OWN_MODES,
    ),
    enum_param(
        "MIS_DONE_BEHAVE",
        ParamType.INT8,
        0,
        "What the vehicle does at the end of a mission: stop and stay in AUTO, hold its "
        "position within LOIT_RADIUS in AUTO, or switch to ACRO or MANUAL (if that fails: "
        "stop in AUTO).",
        (
            (0, "Hold in Auto Mode"),
            (1, "Loiter in Auto Mode"),
            (2, "Acro Mode"),
            (3, "Manual Mode"),
        ),
    ),
    real_param(
        "LOIT_RADIUS",
        2.0,
        "m",
        0.0,
        20.0,
        "LOITER (and the end of a mission with MIS_DONE_BEHAVE 1): the vehicle drifts "
        "within this distance of the point it holds and drives back when beyond it.",
    ),
    real_param(
        "LOIT_SPEED_GAIN",
        0.5,
        "",
        0.0,
        5.0,
        "LOITER: speed back towards the point per metre beyond LOIT_RADIUS (1/s), up to "
        "the waypoint speed.",
    ),
    real_param(
        "CIRC_RADIUS",
        20.0,
        "m",
        0.0,
        100.0,
        "CIRCLE: radius of the circle round the point where the mode is entered (the "
        "vehicle first drives out this far straight ahead); an Ackermann frame's circle is "
        "at least its turning circle.",
    ),
    real_param(
        "CIRC_SPEED",
        0.0,
        "m/s",
        0.0,
        10.0,
        "CIRCLE: speed around the circle; 0 uses the waypoint speed.",
    ),
    enum_param(
        "CIRC_DIR",
        ParamType.INT8,
        0,
        "CIRCLE: direction around the circle.",
        ((0, "Clockwise"), (1, "Counter-Clockwise")),
    ),
    enum_param(
        "SIMPLE_TYPE",
        ParamType.INT8,
        0,
        "SIMPLE: the frame of the sticks: the heading the vehicle had when it was armed "
        "(throttle forward drives that way), or north.",
        ((0, "InitialHeading"), (1, "CardinalDirections")),
    ),
    real_param(
        "SRTL_ACCURACY",
        2.0,
        "m",
        0.0,
        10.0,
        "SMART_RTL: the least distance between the points recorded of the path driven "
        "while armed; a point this close to an older one cuts the loop between them.",
    ),
    int_param(
        "SRTL_POINTS",
        ParamType.INT16,
        300,
        "",
        0,
        500,
        "SMART_RTL: the most points of the path kept; 0 disables SMART_RTL. A full path "
        "stops the recording (SMART_RTL is then unavailable until the next arming).",
    ),
    real_param(
        "ACRO_TURN_RATE",
        180.0,
        "deg/s",
        0.0,
        360.0,
        "ACRO (and a differential frame pivoting in STEERING): turn rate at full steering "
        "stick, within the frame's own limit.",
    ),
    real_param(
        "ATC_TURN_MAX_G",
        0.6,
        "gravities",
        0.1,
        10.0,
        "STEERING: lateral acceleration at full steering stick (the turn rate is it "
        "divided by the speed), within the frame's own limits.",
    ),
    real_param(
        "RTL_SPEED",
        0.0,
        "m/s",
        0.0,
        100.0,
        "Speed in RTL and SMART_RTL; 0 uses the waypoint speed (WP_SPEED, or CRUISE_SPEED).",
    ),
)


@fast_init
@dataclass(frozen=True, slots=True, kw_only=True)
class ManualInput:
    """Pilot sticks: throttle and steering in [-1, 1] (steering positive right)."""

    time_s: float
    throttle_norm: float
    steering_norm: float


@fast_init
@dataclass(frozen=True, slots=True, kw_only=True)
class DriveRate:
    """A speed (m/s, negative backwards) and a turn rate (rad/s, clockwise) to drive."""

    speed_mps: float
    yaw_rate_radps: float


@fast_init
@dataclass(frozen=True, slots=True, kw_only=True)
class GuidedYaw:
    """A GUIDED heading (from north, clockwise) or turn rate, at a speed (m/s)."""

    heading_rad: float | None = None
    yaw_rate_radps: float | None = None
    speed_mps: float = 0.0


@fast_init
@dataclass(frozen=True, slots=True, kw_only=True)
class ModeCommand:
    """What a mode asks for this cycle: a nav directive, raw sticks, or a speed and rate.

    ``say`` is a text for the pilot (INFO), said once by the vehicle.
    """

    directive: NavDirective | None = None
    manual: ManualInput | None = None
    drive: DriveRate | None = None
    say: str | None = None


class ModeContext(Protocol):
    """What a mode may read of the vehicle."""

    @property
    def pose(self) -> Pose2D: ...
    @property
    def position_valid(self) -> bool: ...
    @property
    def executor(self) -> MissionExecutor | None: ...
    @property
    def home_ne_m(self) -> tuple[float, float]: ...
    @property
    def nav_speed_mps(self) -> float: ...
    @property
    def accept_radius_m(self) -> float: ...
    @property
    def guided_target_ne_m(self) -> tuple[float, float] | None: ...
    @property
    def guided_velocity_ne_mps(self) -> tuple[float, float] | None: ...
    @property
    def guided_yaw(self) -> GuidedYaw | None: ...
    @property
    def manual_input(self) -> ManualInput | None: ...
    @property
    def params(self) -> ParameterStore: ...
    @property
    def model(self) -> VehicleModel: ...
    @property
    def simple_heading_rad(self) -> float: ...
    @property
    def smart_rtl_path(self) -> tuple[tuple[float, float], ...] | None: ...


class ModeRefusedError(Exception):
    """The mode cannot be entered now; the message is the reason a pilot is shown."""


class Mode:
    number: ModeNumber
    requires_position = False
    allows_arming = True

    def enter(self, ctx: ModeContext, now: float) -> None:
        if self.requires_position and not ctx.position_valid:
            raise ModeRefusedError(f"{self.number.name} requires a position estimate")

    def exit(self, ctx: ModeContext, now: float) -> None:
        return None

    def update(self, ctx: ModeContext, now: float) -> ModeCommand:
        raise NotImplementedError


def _goto(ctx: ModeContext, seq: int, origin: Pose2D, n_m: float, e_m: float) -> DriveTo:
    return DriveTo(
        seq=seq,
        origin_n_m=origin.n_m,
        origin_e_m=origin.e_m,
        dest_n_m=n_m,
        dest_e_m=e_m,
        speed_mps=ctx.nav_speed_mps,
        accept_radius_m=ctx.accept_radius_m,
        stop_at_end=True,
    )


def _hold(ctx: ModeContext) -> ModeCommand:
    pose = ctx.pose
    return ModeCommand(directive=HoldAt(seq=0, n_m=pose.n_m, e_m=pose.e_m))


def _sticks(ctx: ModeContext, now: float) -> tuple[float, float]:
    """(throttle, steering) in [-1, 1], centred within the dead zone; NaN is centred."""
    sticks = ctx.manual_input
    if sticks is None:
        return 0.0, 0.0
    out = []
    for x in (sticks.throttle_norm, sticks.steering_norm):
        x = max(-1.0, min(1.0, x)) if math.isfinite(x) else 0.0
        out.append(0.0 if abs(x) < STICK_DEADZONE else x)
    return out[0], out[1]


def _rate_limit(ctx: ModeContext, rate_radps: float) -> float:
    limit = ctx.model.turn_rate_max_radps
    return max(-limit, min(limit, rate_radps))


def steer_to_heading(
    ctx: ModeContext, heading_rad: float, speed_mps: float, *, slow_when_off: bool = True
) -> DriveRate:
    """Turn towards ``heading_rad`` at ``speed_mps`` (ArduPilot's calc_steering_to_heading).

    The turn rate is HEADING_GAIN_PER_S times the heading error, within the frame's
    limit (and WP_PIVOT_RATE, when set, for a differential frame turning on the spot).
    A differential frame slows down while the error is large and pivots in place
    beyond 90 degrees, or at zero speed; an Ackermann frame drives the speed asked and
    steers (at zero speed it cannot turn: the mixer leaves it stopped).
    """
    error = wrap_pi(heading_rad - ctx.pose.yaw_rad)
    rate = _rate_limit(ctx, HEADING_GAIN_PER_S * error)
    if isinstance(ctx.model, Ackermann):
        return DriveRate(speed_mps=speed_mps, yaw_rate_radps=rate)
    speed = speed_mps * max(0.0, math.cos(error)) if slow_when_off else speed_mps
    pivot_rate = math.radians(ctx.params["WP_PIVOT_RATE"])
    if speed == 0.0 and pivot_rate > 0.0:
        rate = max(-pivot_rate, min(pivot_rate, rate))
    return DriveRate(speed_mps=speed, yaw_rate_radps=rate)


class ManualMode(Mode):
    number = ModeNumber.MANUAL

    def update(self, ctx: ModeContext, now: float) -> ModeCommand:
        sticks = ctx.manual_input
        if sticks is None:
            sticks = ManualInput(time_s=now, throttle_norm=0.0, steering_norm=0.0)
        return ModeCommand(manual=sticks)


class AcroMode(Mode):
    """Throttle is speed, steering a turn rate: ACRO_TURN_RATE at full stick."""

    number = ModeNumber.ACRO

    def update(self, ctx: ModeContext, now: float) -> ModeCommand:
        throttle, steering = _sticks(ctx, now)
        rate = steering * math.radians(ctx.params["ACRO_TURN_RATE"])
        return ModeCommand(
            drive=DriveRate(
                speed_mps=throttle * ctx.model.speed_max_mps,
                yaw_rate_radps=_rate_limit(ctx, rate),
            )
        )


class SteeringMode(Mode):
    """Throttle is speed, steering a lateral acceleration (ATC_TURN_MAX_G at full stick).

    A differential frame with the throttle centred pivots at the ACRO rate instead,
    as ArduPilot's STEERING does.
    """

    number = ModeNumber.STEERING

    def update(self, ctx: ModeContext, now: float) -> ModeCommand:
        throttle, steering = _sticks(ctx, now)
        speed = throttle * ctx.model.speed_max_mps
        if speed == 0.0:
            if isinstance(ctx.model, Ackermann):
                # Standing, a car only turns its wheels (the vehicle steers them so).
                rate = steering * ctx.model.turn_rate_max_radps
                return ModeCommand(drive=DriveRate(speed_mps=0.0, yaw_rate_radps=rate))
            rate = steering * math.radians(ctx.params["ACRO_TURN_RATE"])
        else:
            lateral = steering * ctx.params["ATC_TURN_MAX_G"] * GRAVITY_MPS2
            rate = lateral / speed
        return ModeCommand(drive=DriveRate(speed_mps=speed, yaw_rate_radps=_rate_limit(ctx, rate)))


class HoldMode(Mode):
    number = ModeNumber.HOLD

    def update(self, ctx: ModeContext, now: float) -> ModeCommand:
        return _hold(ctx)


class LoiterMode(Mode):
    """Hold the point where the mode was entered, within LOIT_RADIUS."""

    number = ModeNumber.LOITER
    requires_position = True

    def __init__(self) -> None:
        self._point: tuple[float, float] | None = None

    def enter(self, ctx: ModeContext, now: float) -> None:
        super().enter(ctx, now)
        pose = ctx.pose
        # ArduPilot's stopping point: where braking at TRK_ACCEL from this speed ends.
        ahead = pose.speed_mps * abs(pose.speed_mps) / (2.0 * max(ctx.params["TRK_ACCEL"], 0.05))
        self._point = (
            pose.n_m + ahead * math.cos(pose.yaw_rad),
            pose.e_m + ahead * math.sin(pose.yaw_rad),
        )

    def update(self, ctx: ModeContext, now: float) -> ModeCommand:
        pose = ctx.pose
        point = self._point or (pose.n_m, pose.e_m)
        self._point = point
        dn, de = point[0] - pose.n_m, point[1] - pose.e_m
        distance = math.hypot(dn, de)
        outside = distance - ctx.params["LOIT_RADIUS"]
        if outside <= 0.0:
            return ModeCommand(drive=DriveRate(speed_mps=0.0, yaw_rate_radps=0.0))
        speed = min(ctx.params["LOIT_SPEED_GAIN"] * outside, ctx.nav_speed_mps)
        heading = math.atan2(de, dn)
        backwards = abs(wrap_pi(heading - pose.yaw_rad)) > 0.5 * math.pi
        if backwards:  # LOIT_TYPE 0: forwards or backwards, whichever faces the point
            heading += math.pi
        # As ArduPilot: 45 degrees off the heading drives at 75 %, 90 degrees at half speed.
        error = abs(wrap_pi(heading - pose.yaw_rad))
        speed *= 1.0 - 0.5 * min(error / (0.5 * math.pi), 1.0)
        drive = steer_to_heading(ctx, heading, speed, slow_when_off=False)
        if backwards:
            drive = DriveRate(speed_mps=-drive.speed_mps, yaw_rate_radps=drive.yaw_rate_radps)
        return ModeCommand(drive=drive)


class SimpleMode(Mode):
    """The sticks as a direction and speed in the frame of SIMPLE_TYPE's heading."""

    number = ModeNumber.SIMPLE

    def update(self, ctx: ModeContext, now: float) -> ModeCommand:
        throttle, steering = _sticks(ctx, now)
        magnitude = min(1.0, math.hypot(throttle, steering))
        if magnitude == 0.0:
            return ModeCommand(drive=DriveRate(speed_mps=0.0, yaw_rate_radps=0.0))
        base = ctx.simple_heading_rad if ctx.params["SIMPLE_TYPE"] == 0 else 0.0
        heading = base + math.atan2(steering, throttle)
        return ModeCommand(
            drive=steer_to_heading(ctx, heading, magnitude * ctx.model.speed_max_mps)
        )


class CircleMode(Mode):
    """Circle the point where the mode was entered, CIRC_RADIUS out, as ArduPilot's CIRCLE.

    The vehicle first drives out to the edge straight ahead, then round a polygon of short
    chords (clockwise seen from above unless CIRC_DIR is 1). Each chord is a tracker leg
    that runs on into the next (so the tracker plans the corners between them); the next
    chord starts when the vehicle is within a third of a chord of its end or has passed
    it. The radius is at least CIRCLE_MIN_RADIUS_M, and for an Ackermann frame a little
    more than its turning circle.
    """

    number = ModeNumber.CIRCLE
    requires_position = True

    def __init__(self) -> None:
        self._center = (0.0, 0.0)
        self._radius_m = CIRCLE_MIN_RADIUS_M
        self._start_rad = 0.0
        self._step_rad = 0.0
        self._chords = CIRCLE_MIN_CHORDS
        #: The chord being driven; -1 is the way out from the centre to the edge.
        self._index = -1

    @property
    def center_ne_m(self) -> tuple[float, float]:
        return self._center

    @property
    def radius_m(self) -> float:
        return self._radius_m

    def enter(self, ctx: ModeContext, now: float) -> None:
        super().enter(ctx, now)
        pose = ctx.pose
        radius = max(ctx.params["CIRC_RADIUS"], CIRCLE_MIN_RADIUS_M)
        model = ctx.model
        if isinstance(model, Ackermann):
            radius = max(radius, 1.2 * model.min_turn_radius_m)
        self._radius_m = radius
        self._center = (pose.n_m, pose.e_m)
        chords = round(2.0 * math.pi * radius / CIRCLE_CHORD_M)
        self._chords = max(CIRCLE_MIN_CHORDS, min(CIRCLE_MAX_CHORDS, chords))
        clockwise = ctx.params["CIRC_DIR"] == 0
        self._step_rad = (1.0 if clockwise else -1.0) * 2.0 * math.pi / self._chords
        self._start_rad = pose.yaw_rad  # the edge straight ahead
        self._index = -1

    def _vertex(self, k: int) -> tuple[float, float]:
        if k < 0:
            return self._center
        angle = self._start_rad + k * self._step_rad
        cn, ce = self._center
        return cn + self._radius_m * math.cos(angle), ce + self._radius_m * math.sin(angle)

    def update(self, ctx: ModeContext, now: float) -> ModeCommand:
        pose = ctx.pose
        for _ in range(self._chords + 1):
            a, b = self._vertex(self._index), self._vertex(self._index + 1)
            length = math.hypot(b[0] - a[0], b[1] - a[1])
            along = ((pose.n_m - a[0]) * (b[0] - a[0]) + (pose.e_m - a[1]) * (b[1] - a[1])) / length
            chord = math.hypot(
                self._vertex(1)[0] - self._vertex(0)[0], self._vertex(1)[1] - self._vertex(0)[1]
            )
            near = math.hypot(b[0] - pose.n_m, b[1] - pose.e_m) <= chord / 3.0
            if not (near or along >= length):
                break
            self._index = (self._index + 1) % self._chords
        a, b = self._vertex(self._index), self._vertex(self._index + 1)
        c = self._vertex(self._index + 2)
        speed = min(ctx.nav_speed_mps, ctx.model.speed_max_mps)
        chord = math.hypot(
            self._vertex(1)[0] - self._vertex(0)[0], self._vertex(1)[1] - self._vertex(0)[1]
        )
        return ModeCommand(
            directive=DriveTo(
                seq=0,
                origin_n_m=a[0],
                origin_e_m=a[1],
                dest_n_m=b[0],
                dest_e_m=b[1],
                speed_mps=speed,
                accept_radius_m=chord / 3.0,
                stop_at_end=False,
                next_bearing_rad=math.atan2(c[1] - b[1], c[0] - b[0]),
            )
        )


class AutoMode(Mode):
    """The mission; at its end stopped, or loitering (:meth:`loiter_here`), in AUTO."""

    number = ModeNumber.AUTO
    requires_position = True

    def __init__(self) -> None:
        self._loiter: LoiterMode | None = None
        #: The last command made, handed out again while the executor's directive is the
        #: same object (it keeps one per leg): a command is frozen, so it can be shared.
        self._command: ModeCommand | None = None

    def enter(self, ctx: ModeContext, now: float) -> None:
        executor = ctx.executor
        # ArduPilot's check and words, before the position's.
        if executor is None or not executor.mission.has_nav_items():
            raise ModeRefusedError("No Mission. Can't set AUTO.")
        super().enter(ctx, now)
        self._loiter = None

    def loiter_here(self, ctx: ModeContext, now: float) -> bool:
        """Loiter where the vehicle is, within LOIT_RADIUS (False: no position)."""
        loiter = LoiterMode()
        try:
            loiter.enter(ctx, now)
        except ModeRefusedError:
            return False
        self._loiter = loiter
        return True

    def stop_loiter(self) -> None:
        self._loiter = None

    @property
    def loitering(self) -> bool:
        return self._loiter is not None

    def update(self, ctx: ModeContext, now: float) -> ModeCommand:
        if self._loiter is not None:
            return self._loiter.update(ctx, now)
        executor = ctx.executor
        if executor is None:
            return _hold(ctx)
        directive = executor.update(now, ctx.pose)
        command = self._command
        if command is None or command.directive is not directive:
            command = self._command = ModeCommand(directive=directive)
        return command


class RtlMode(Mode):
    """Drive straight home and stop there (ArduPilot Rover's RTL)."""

    number = ModeNumber.RTL
    requires_position = True
    allows_arming = False

    def __init__(self) -> None:
        self._origin: Pose2D | None = None
        self._arrived = False

    def enter(self, ctx: ModeContext, now: float) -> None:
        super().enter(ctx, now)
        self._origin = ctx.pose
        self._arrived = False

    def update(self, ctx: ModeContext, now: float) -> ModeCommand:
        origin = self._origin or ctx.pose
        home_n, home_e = ctx.home_ne_m
        pose = ctx.pose
        say = None
        if not self._arrived and math.hypot(home_n - pose.n_m, home_e - pose.e_m) <= (
            ctx.accept_radius_m
        ):
            self._arrived = True
            say = "Reached destination"
        return ModeCommand(directive=_goto(ctx, 0, origin, home_n, home_e), say=say)


class SmartRtlMode(Mode):
    """Retrace the path recorded while armed back to its start, then stop there.

    Refused ("SmartRTL unavailable") without a recorded path (SRTL_POINTS 0, not armed
    yet, or a full path); the failsafes then fall back to RTL or HOLD, as ArduPilot's.
    """

    number = ModeNumber.SMART_RTL
    requires_position = True
    allows_arming = False

    def __init__(self) -> None:
        self._route: list[tuple[float, float]] = []
        self._index = 0
        self._origin = (0.0, 0.0)
        self._arrived = False

    def enter(self, ctx: ModeContext, now: float) -> None:
        super().enter(ctx, now)
        path = ctx.smart_rtl_path
        if not path:
            raise ModeRefusedError("SmartRTL unavailable")
        pose = ctx.pose
        route = list(reversed(path))
        # The newest point is where the vehicle is (or about): start from the next one.
        while len(route) > 1 and math.hypot(route[0][0] - pose.n_m, route[0][1] - pose.e_m) <= max(
            ctx.accept_radius_m, 1e-6
        ):
            route.pop(0)
        self._route = route
        self._index = 0
        self._origin = (pose.n_m, pose.e_m)
        self._arrived = False

    @property
    def route(self) -> tuple[tuple[float, float], ...]:
        return tuple(self._route)

    def update(self, ctx: ModeContext, now: float) -> ModeCommand:
        pose = ctx.pose
        route = self._route
        radius = ctx.accept_radius_m
        while self._index < len(route) - 1:
            dest = route[self._index]
            origin = self._origin if self._index == 0 else route[self._index - 1]
            dn, de = dest[0] - origin[0], dest[1] - origin[1]
            length = math.hypot(dn, de)
            along = (
                ((pose.n_m - origin[0]) * dn + (pose.e_m - origin[1]) * de) / length
                if length > 1e-9
                else length
            )
            if math.hypot(dest[0] - pose.n_m, dest[1] - pose.e_m) > radius and along < length:
                break
            self._index += 1
        last = self._index >= len(route) - 1
        dest = route[self._index]
        origin = self._origin if self._index == 0 else route[self._index - 1]
        say = None
        at_end = math.hypot(dest[0] - pose.n_m, dest[1] - pose.e_m) <= radius
        if last and not self._arrived and at_end:
            self._arrived = True
            say = "Reached destination"
        next_bearing = None
        if not last:
            after = route[self._index + 1]
            next_bearing = math.atan2(after[1] - dest[1], after[0] - dest[0])
        return ModeCommand(
            directive=DriveTo(
                seq=0,
                origin_n_m=origin[0],
                origin_e_m=origin[1],
                dest_n_m=dest[0],
                dest_e_m=dest[1],
                speed_mps=ctx.nav_speed_mps,
                accept_radius_m=radius,
                stop_at_end=last,
                next_bearing_rad=next_bearing,
            ),
            say=say,
        )


class GuidedMode(Mode):
    """Drive to the latest guided target and stop there, along the guided velocity, or
    turn to the guided heading (or at the guided turn rate) at its speed.

    With none (or a velocity of about zero) it holds. A velocity becomes a leg
    from the pose along the velocity, ``VELOCITY_LEG_S`` of travel long (at least
    ``VELOCITY_LEG_MIN_M``) and not stopping at its end; it is laid again from the
    pose when the velocity changes or the vehicle is half way along it.
    """

    number = ModeNumber.GUIDED
    requires_position = True
    VELOCITY_LEG_S = 10.0
    VELOCITY_LEG_MIN_M = 10.0
    STOPPED_MPS = 1e-3

    def __init__(self) -> None:
        self._origin: Pose2D | None = None
        self._target: tuple[float, float] | None = None
        self._velocity: tuple[float, float] | None = None

    def enter(self, ctx: ModeContext, now: float) -> None:
        super().enter(ctx, now)
        self._origin = None
        self._target = None
        self._velocity = None

    def update(self, ctx: ModeContext, now: float) -> ModeCommand:
        velocity = ctx.guided_velocity_ne_mps
        if velocity is not None:
            return self._along(ctx, velocity)
        self._velocity = None
        yaw = ctx.guided_yaw
        if yaw is not None:
            self._target = None
            if yaw.heading_rad is not None:
                return ModeCommand(drive=steer_to_heading(ctx, yaw.heading_rad, yaw.speed_mps))
            rate = yaw.yaw_rate_radps or 0.0
            return ModeCommand(
                drive=DriveRate(speed_mps=yaw.speed_mps, yaw_rate_radps=_rate_limit(ctx, rate))
            )
        target = ctx.guided_target_ne_m
        if target is None:
            self._target = None
            return _hold(ctx)
        if target != self._target or self._origin is None:
            self._target = target
            self._origin = ctx.pose
        return ModeCommand(directive=_goto(ctx, 0, self._origin, target[0], target[1]))

    def _along(self, ctx: ModeContext, velocity: tuple[float, float]) -> ModeCommand:
        pose = ctx.pose
        self._target = None
        vn, ve = velocity
        speed = math.hypot(vn, ve)
        if speed < self.STOPPED_MPS:
            self._velocity = None
            return _hold(ctx)
        length = max(self.VELOCITY_LEG_S * speed, self.VELOCITY_LEG_MIN_M)
        un, ue = vn / speed, ve / speed
        origin = self._origin
        if (
            velocity != self._velocity
            or origin is None
            or (pose.n_m - origin.n_m) * un + (pose.e_m - origin.e_m) * ue > 0.5 * length
        ):
            self._velocity = velocity
            self._origin = origin = pose
        return ModeCommand(
            directive=DriveTo(
                seq=0,
                origin_n_m=origin.n_m,
                origin_e_m=origin.e_m,
                dest_n_m=origin.n_m + length * un,
                dest_e_m=origin.e_m + length * ue,
                speed_mps=speed,
                accept_radius_m=ctx.accept_radius_m,
                stop_at_end=False,
                next_bearing_rad=math.atan2(ue, un),
            )
        )


def make_modes() -> dict[ModeNumber, Mode]:
    return {
        ModeNumber.MANUAL: ManualMode(),
        ModeNumber.ACRO: AcroMode(),
        ModeNumber.STEERING: SteeringMode(),
        ModeNumber.HOLD: HoldMode(),
        ModeNumber.LOITER: LoiterMode(),
        ModeNumber.SIMPLE: SimpleMode(),
        ModeNumber.CIRCLE: CircleMode(),
        ModeNumber.AUTO: AutoMode(),
        ModeNumber.RTL: RtlMode(),
        ModeNumber.SMART_RTL: SmartRtlMode(),
        ModeNumber.GUIDED: GuidedMode(),
    }
