"""Vehicle modes: an Enum of ArduRover's numbers plus one object per mode.

Theory of operation
-------------------
The mode numbers are ArduPilot Rover's (MANUAL 0, HOLD 4, AUTO 10, RTL 11,
GUIDED 15) so that ground stations name and switch them as they do for an
ArduPilot Rover. Each mode object has ``enter`` (may refuse with a reason),
``exit`` and ``update`` and states its capabilities as properties:
``requires_position`` (no entry without a valid position estimate) and
``allows_arming``. The transition rule is data: any mode may be entered from
any other when its ``enter`` accepts; a refusal leaves the old mode in force.

Modes never read a clock or talk to the outside: ``update`` gets ``now`` and
the vehicle's :class:`ModeContext` and returns a :class:`ModeCommand`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from typing import Protocol

from autopilot.executor import DriveTo, HoldAt, MissionExecutor, NavDirective
from autopilot.tracker import Pose2D


class ModeNumber(IntEnum):
    """ArduRover ``custom_mode`` numbers."""

    MANUAL = 0
    HOLD = 4
    AUTO = 10
    RTL = 11
    GUIDED = 15


@dataclass(frozen=True, slots=True, kw_only=True)
class ManualInput:
    """Pilot sticks: throttle and steering in [-1, 1] (steering positive right)."""

    time_s: float
    throttle_norm: float
    steering_norm: float


@dataclass(frozen=True, slots=True, kw_only=True)
class ModeCommand:
    """What a mode asks for this cycle: a nav directive, or raw manual sticks."""

    directive: NavDirective | None = None
    manual: ManualInput | None = None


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
    def manual_input(self) -> ManualInput | None: ...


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


class ManualMode(Mode):
    number = ModeNumber.MANUAL

    def update(self, ctx: ModeContext, now: float) -> ModeCommand:
        sticks = ctx.manual_input
        if sticks is None:
            sticks = ManualInput(time_s=now, throttle_norm=0.0, steering_norm=0.0)
        return ModeCommand(manual=sticks)


class HoldMode(Mode):
    number = ModeNumber.HOLD

    def update(self, ctx: ModeContext, now: float) -> ModeCommand:
        pose = ctx.pose
        return ModeCommand(directive=HoldAt(seq=0, n_m=pose.n_m, e_m=pose.e_m))


class AutoMode(Mode):
    number = ModeNumber.AUTO
    requires_position = True

    def enter(self, ctx: ModeContext, now: float) -> None:
        super().enter(ctx, now)
        executor = ctx.executor
        if executor is None or not executor.mission.has_nav_items():
            raise ModeRefusedError("AUTO requires a mission with navigation items")

    def update(self, ctx: ModeContext, now: float) -> ModeCommand:
        executor = ctx.executor
        if executor is None:
            return ModeCommand(directive=HoldAt(seq=0, n_m=ctx.pose.n_m, e_m=ctx.pose.e_m))
        return ModeCommand(directive=executor.update(now, ctx.pose))


class RtlMode(Mode):
    """Drive straight home and stop there (ArduPilot Rover's RTL)."""

    number = ModeNumber.RTL
    requires_position = True
    allows_arming = False

    def __init__(self) -> None:
        self._origin: Pose2D | None = None

    def enter(self, ctx: ModeContext, now: float) -> None:
        super().enter(ctx, now)
        self._origin = ctx.pose

    def update(self, ctx: ModeContext, now: float) -> ModeCommand:
        origin = self._origin or ctx.pose
        home_n, home_e = ctx.home_ne_m
        return ModeCommand(directive=_goto(ctx, 0, origin, home_n, home_e))


class GuidedMode(Mode):
    """Drive to the latest guided target and stop there, or along the guided velocity.

    With neither (or a velocity of about zero) it holds. A velocity becomes a leg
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
        target = ctx.guided_target_ne_m
        if target is None:
            self._target = None
            return ModeCommand(directive=HoldAt(seq=0, n_m=ctx.pose.n_m, e_m=ctx.pose.e_m))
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
            return ModeCommand(directive=HoldAt(seq=0, n_m=pose.n_m, e_m=pose.e_m))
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
        ModeNumber.HOLD: HoldMode(),
        ModeNumber.AUTO: AutoMode(),
        ModeNumber.RTL: RtlMode(),
        ModeNumber.GUIDED: GuidedMode(),
    }
