"""Vehicle models: the geometry and limits of a differential-drive or Ackermann frame.

Each model takes a body speed and a yaw rate (clockwise positive) and owns
``saturate(v, ω)`` (within the frame's limits), ``mix(v, ω, now)`` (the board's
normalised setpoint) and the footprint. See docs/architecture.md (the frames).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

from autopilot.messages import ThrottleSteeringCommand, WheelCommand


class FrameKind(StrEnum):
    DIFFERENTIAL = "differential"
    ACKERMANN = "ackermann"


def _check_positive(**values: float) -> None:
    for name, value in values.items():
        if not (math.isfinite(value) and value > 0.0):
            raise ValueError(f"{name} must be a positive number, got {value}")


def _clamp(x: float, limit: float) -> float:
    return max(-limit, min(limit, x))


@dataclass(frozen=True, slots=True, kw_only=True)
class DifferentialDrive:
    """Two driven wheels on one axle, turning by speed difference.

    Attributes
    ----------
    track_width_m : float
        Distance between the wheels' contact points.
    wheel_speed_max_mps : float
        Top speed of one wheel; ``mix`` normalises by it.
    speed_max_mps : float
        Limit on the body speed.
    turn_rate_max_radps : float
        Limit on the yaw rate.
    length_m, width_m : float
        Footprint for collisions, centred on the axle midpoint.
    """

    track_width_m: float = 0.40
    wheel_speed_max_mps: float = 3.0
    speed_max_mps: float = 2.5
    turn_rate_max_radps: float = 3.0
    length_m: float = 0.50
    width_m: float = 0.45

    kind = FrameKind.DIFFERENTIAL

    def __post_init__(self) -> None:
        _check_positive(
            track_width_m=self.track_width_m,
            wheel_speed_max_mps=self.wheel_speed_max_mps,
            speed_max_mps=self.speed_max_mps,
            turn_rate_max_radps=self.turn_rate_max_radps,
            length_m=self.length_m,
            width_m=self.width_m,
        )

    @property
    def min_turn_radius_m(self) -> float:
        return 0.0

    def saturate(self, v_mps: float, w_radps: float) -> tuple[float, float]:
        """Scale ``(v, ω)`` by one factor so every limit holds; curvature is unchanged.

        A non-finite command is no command: it saturates to a stop.
        """
        if not (math.isfinite(v_mps) and math.isfinite(w_radps)):
            return 0.0, 0.0
        half = 0.5 * self.track_width_m
        abs_v, abs_w = abs(v_mps), abs(w_radps)
        wheel = abs_v + abs_w * half
        scale = 1.0
        if abs_v > self.speed_max_mps:
            scale = self.speed_max_mps / abs_v
        if abs_w * scale > self.turn_rate_max_radps:
            scale = self.turn_rate_max_radps / abs_w
        if wheel * scale > self.wheel_speed_max_mps:
            scale = self.wheel_speed_max_mps / wheel
        return v_mps * scale, w_radps * scale

    def wheel_speeds(self, v_mps: float, w_radps: float) -> tuple[float, float]:
        """Left and right wheel speeds (m/s) for a body command (ω clockwise positive)."""
        half = 0.5 * self.track_width_m
        return v_mps + w_radps * half, v_mps - w_radps * half

    def mix(self, v_mps: float, w_radps: float, now: float) -> WheelCommand:
        # wheel_speeds and _clamp written out (this runs every cycle): the same arithmetic.
        v, w = self.saturate(v_mps, w_radps)
        half = 0.5 * self.track_width_m
        top = self.wheel_speed_max_mps
        left = (v + w * half) / top
        right = (v - w * half) / top
        # max(-1.0, min(1.0, x)), NaN and signed zeros included.
        left = left if left < 1.0 else 1.0
        right = right if right < 1.0 else 1.0
        return WheelCommand(
            time_s=now,
            left_norm=left if left > -1.0 else -1.0,
            right_norm=right if right > -1.0 else -1.0,
        )


@dataclass(frozen=True, slots=True, kw_only=True)
class Ackermann:
    """A car-like frame: rear-axle drive, front-wheel steering (kinematic bicycle).

    Attributes
    ----------
    wheelbase_m : float
        Front to rear axle, L.
    track_width_m : float
        Rear wheel spacing (for the wheel encoders).
    steer_max_rad : float
        Largest front-wheel angle δ.
    steer_rate_max_radps : float
        How fast the steering servo turns.
    speed_max_mps : float
        Top speed; ``mix`` normalises throttle by it.
    turn_rate_max_radps : float
        Limit on the yaw rate.
    length_m, width_m : float
        Footprint, centred on the rear axle's midpoint plus half a wheelbase.
    """

    wheelbase_m: float = 0.50
    track_width_m: float = 0.40
    steer_max_rad: float = math.radians(30.0)
    steer_rate_max_radps: float = math.radians(180.0)
    speed_max_mps: float = 3.0
    turn_rate_max_radps: float = 2.5
    length_m: float = 0.70
    width_m: float = 0.45

    kind = FrameKind.ACKERMANN

    def __post_init__(self) -> None:
        _check_positive(
            wheelbase_m=self.wheelbase_m,
            track_width_m=self.track_width_m,
            steer_max_rad=self.steer_max_rad,
            steer_rate_max_radps=self.steer_rate_max_radps,
            speed_max_mps=self.speed_max_mps,
            turn_rate_max_radps=self.turn_rate_max_radps,
            length_m=self.length_m,
            width_m=self.width_m,
        )
        if self.steer_max_rad >= math.radians(80.0):
            raise ValueError("steer_max_rad must be below 80 degrees")

    @property
    def min_turn_radius_m(self) -> float:
        return self.wheelbase_m / math.tan(self.steer_max_rad)

    @property
    def curvature_max_per_m(self) -> float:
        return math.tan(self.steer_max_rad) / self.wheelbase_m

    def saturate(self, v_mps: float, w_radps: float) -> tuple[float, float]:
        """Limit curvature to the minimum radius, then scale both to the speed and rate limits.

        The sign of ``v`` (forward or reverse) is never changed. At ``v == 0``
        the frame cannot turn, so ω is zero too; a non-finite command is a stop.
        """
        if v_mps == 0.0 or not (math.isfinite(v_mps) and math.isfinite(w_radps)):
            return 0.0, 0.0
        # _clamp and curvature_max_per_m written out (this runs every cycle, twice).
        limit = math.tan(self.steer_max_rad) / self.wheelbase_m
        kappa = w_radps / v_mps
        kappa = kappa if kappa < limit else limit
        kappa = kappa if kappa > -limit else -limit
        top = self.speed_max_mps
        v = v_mps if v_mps < top else top
        v = v if v > -top else -top
        if abs(v * kappa) > self.turn_rate_max_radps:
            v = math.copysign(self.turn_rate_max_radps / abs(kappa), v)
        return v, v * kappa

    def steering_angle(self, v_mps: float, w_radps: float) -> float:
        """Front-wheel angle δ = atan(ω·L / v) of a saturated command (0 when stopped)."""
        if v_mps == 0.0:
            return 0.0
        return math.atan(w_radps * self.wheelbase_m / v_mps)

    def mix(self, v_mps: float, w_radps: float, now: float) -> ThrottleSteeringCommand:
        v, w = self.saturate(v_mps, w_radps)
        delta = self.steering_angle(v, w)
        # _clamp(x, 1.0) written out: max(-1.0, min(1.0, x)), NaN and signed zeros included.
        throttle = v / self.speed_max_mps
        steering = delta / self.steer_max_rad
        throttle = throttle if throttle < 1.0 else 1.0
        steering = steering if steering < 1.0 else 1.0
        return ThrottleSteeringCommand(
            time_s=now,
            throttle_norm=throttle if throttle > -1.0 else -1.0,
            steering_norm=steering if steering > -1.0 else -1.0,
        )


VehicleModel = DifferentialDrive | Ackermann
