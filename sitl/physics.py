"""Ground-truth kinematics of the two frames, with actuator lag and wheel slip.

:class:`Kinematics` (configured by :class:`PhysicsConfig`) steps the
:class:`TruthState` from the normalised setpoints, the vehicle standing on the
terrain. See docs/architecture.md (the physics).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from autopilot.messages import ActuatorSetpoint, ThrottleSteeringCommand, WheelCommand
from autopilot.vehicle_model import Ackermann, DifferentialDrive, VehicleModel
from sitl.noise import NormalStream
from sitl.world import FLAT, Terrain


class Truth(Protocol):
    """Read-only view of the truth: a :class:`TruthState` snapshot, or the live
    :class:`Kinematics` (which the inner loop reads directly rather than copy)."""

    @property
    def time_s(self) -> float: ...
    @property
    def n_m(self) -> float: ...
    @property
    def e_m(self) -> float: ...
    @property
    def yaw_rad(self) -> float: ...
    @property
    def speed_mps(self) -> float: ...
    @property
    def yaw_rate_radps(self) -> float: ...
    @property
    def accel_fwd_mps2(self) -> float: ...
    @property
    def left_wheel_m(self) -> float: ...
    @property
    def right_wheel_m(self) -> float: ...
    @property
    def d_m(self) -> float: ...
    @property
    def pitch_rad(self) -> float: ...
    @property
    def roll_rad(self) -> float: ...
    @property
    def pitch_rate_radps(self) -> float: ...
    @property
    def roll_rate_radps(self) -> float: ...


@dataclass(frozen=True, slots=True, kw_only=True)
class TruthState:
    """Where the vehicle really is: NED metres, yaw (rad, clockwise from north), speeds.

    ``yaw_rad``, ``pitch_rad`` and ``roll_rad`` are Z-Y-X Euler angles of the body's
    forward-right-down axes (pitch positive nose up, roll positive right side down);
    the rates are those angles' rates, not body rates. All attitude fields and ``d_m``
    are zero on flat ground.
    """

    time_s: float
    n_m: float
    e_m: float
    yaw_rad: float
    speed_mps: float
    yaw_rate_radps: float
    accel_fwd_mps2: float
    left_wheel_m: float
    right_wheel_m: float
    d_m: float = 0.0
    pitch_rad: float = 0.0
    roll_rad: float = 0.0
    pitch_rate_radps: float = 0.0
    roll_rate_radps: float = 0.0


@dataclass(frozen=True, slots=True, kw_only=True)
class PhysicsConfig:
    """Actuator and ground behaviour.

    Attributes
    ----------
    actuator_tau_s : float
        First-order lag of the drive (and the steering servo before its rate limit).
    slip_mean : float
        Mean fraction by which wheels over-rotate relative to the ground.
    slip_std : float
        Standard deviation of the random part of slip, per wheel, per step.
    terrain : Terrain
        The ground the vehicle stands on (default flat).
    """

    actuator_tau_s: float = 0.1
    slip_mean: float = 0.0
    slip_std: float = 0.0
    terrain: Terrain = FLAT


class Kinematics:
    """Integrates one frame's motion from normalised actuator setpoints."""

    def __init__(
        self,
        model: VehicleModel,
        config: PhysicsConfig,
        rng: np.random.Generator,
        *,
        n_m: float = 0.0,
        e_m: float = 0.0,
        yaw_rad: float = 0.0,
    ) -> None:
        self.model = model
        self.config = config
        self._noise = NormalStream(rng)
        self.time_s = 0.0
        self.n_m = n_m
        self.e_m = e_m
        self.yaw_rad = yaw_rad
        self._a = 0.0  # left wheel speed, or drive speed (m/s)
        self._b = 0.0  # right wheel speed (m/s), or front-wheel angle (rad)
        self._cmd_a = 0.0
        self._cmd_b = 0.0
        self.speed_mps = 0.0
        self.yaw_rate_radps = 0.0
        self.accel_fwd_mps2 = 0.0
        self.left_wheel_m = 0.0
        self.right_wheel_m = 0.0
        self.d_m = 0.0
        self.pitch_rad = 0.0
        self.roll_rad = 0.0
        self.pitch_rate_radps = 0.0
        self.roll_rate_radps = 0.0
        self._differential = isinstance(model, DifferentialDrive)
        # The actuator lag's factor for the last step length (the same every step).
        self._alpha_dt_s = math.nan
        self._alpha = 0.0
        self._terrain = None if config.terrain.flat else config.terrain
        if self._terrain is not None:
            self._stand(self._terrain, 0.0)

    def apply(self, setpoint: ActuatorSetpoint | None) -> None:
        """Latch a setpoint (``None`` = motors off: the board's watchdog or a disarm).

        A setpoint with any non-finite value is corrupt as a whole and also
        turns the motors off (half of it would drive the vehicle in a circle).
        """
        model = self.model
        if setpoint is None or not _finite(setpoint):
            self._cmd_a = 0.0
            self._cmd_b = self._b if isinstance(model, Ackermann) else 0.0
        elif isinstance(model, DifferentialDrive) and isinstance(setpoint, WheelCommand):
            top = model.wheel_speed_max_mps
            # _unit, inline (this runs every cycle).
            self._cmd_a = max(-1.0, min(1.0, setpoint.left_norm)) * top
            self._cmd_b = max(-1.0, min(1.0, setpoint.right_norm)) * top
        elif isinstance(model, Ackermann) and isinstance(setpoint, ThrottleSteeringCommand):
            self._cmd_a = _unit(setpoint.throttle_norm) * model.speed_max_mps
            self._cmd_b = _unit(setpoint.steering_norm) * model.steer_max_rad
        else:
            raise TypeError(f"{type(setpoint).__name__} does not drive a {model.kind} frame")

    def step(self, dt_s: float) -> None:
        model = self.model
        cfg = self.config
        if dt_s != self._alpha_dt_s:
            self._alpha = 1.0 - math.exp(-dt_s / cfg.actuator_tau_s)
            self._alpha_dt_s = dt_s
        alpha = self._alpha
        old_speed = self.speed_mps
        slip_l = slip_r = cfg.slip_mean
        if cfg.slip_std > 0.0:
            slip_l += abs(self._noise.normal(cfg.slip_std))
            slip_r += abs(self._noise.normal(cfg.slip_std))
        if self._differential:
            wheel_l = self._a + (self._cmd_a - self._a) * alpha
            wheel_r = self._b + (self._cmd_b - self._b) * alpha
            self._a, self._b = wheel_l, wheel_r
            ground_l = wheel_l / (1.0 + slip_l)
            ground_r = wheel_r / (1.0 + slip_r)
            v = 0.5 * (ground_l + ground_r)
            w = (ground_l - ground_r) / model.track_width_m
        else:
            assert isinstance(model, Ackermann)
            self._a += (self._cmd_a - self._a) * alpha
            target = self._b + (self._cmd_b - self._b) * alpha
            max_step = model.steer_rate_max_radps * dt_s
            self._b += max(-max_step, min(max_step, target - self._b))
            v_wheels = self._a
            ground = v_wheels / (1.0 + 0.5 * (slip_l + slip_r))
            v = ground
            w = ground * math.tan(self._b) / model.wheelbase_m
            half = 0.5 * model.track_width_m
            wheel_l = v_wheels + w * half * (1.0 + 0.5 * (slip_l + slip_r))
            wheel_r = v_wheels - w * half * (1.0 + 0.5 * (slip_l + slip_r))
        yaw = self.yaw_rad
        heading = yaw + 0.5 * w * dt_s
        self.n_m += v * math.cos(heading) * dt_s
        self.e_m += v * math.sin(heading) * dt_s
        self.yaw_rad = (yaw + w * dt_s + math.pi) % (2.0 * math.pi) - math.pi
        self.left_wheel_m += wheel_l * dt_s
        self.right_wheel_m += wheel_r * dt_s
        self.speed_mps = v
        self.yaw_rate_radps = w
        self.accel_fwd_mps2 = (v - old_speed) / dt_s
        self.time_s += dt_s
        if self._terrain is not None:
            self._stand(self._terrain, dt_s)

    def _stand(self, terrain: Terrain, dt_s: float) -> None:
        """Put the vehicle on the ground where it is; rates over ``dt_s`` (0: none)."""
        pitch, roll = terrain.attitude(self.n_m, self.e_m, self.yaw_rad)
        if dt_s > 0.0:
            self.pitch_rate_radps = (pitch - self.pitch_rad) / dt_s
            self.roll_rate_radps = (roll - self.roll_rad) / dt_s
        else:
            self.pitch_rate_radps = self.roll_rate_radps = 0.0
        self.pitch_rad, self.roll_rad = pitch, roll
        self.d_m = -terrain.height_m(self.n_m, self.e_m)

    def undo_motion(self, n_m: float, e_m: float, yaw_rad: float) -> None:
        """Put the vehicle back where it was and stop it (it hit something)."""
        self.n_m, self.e_m, self.yaw_rad = n_m, e_m, yaw_rad
        self.speed_mps = 0.0
        self.yaw_rate_radps = 0.0
        self._a = 0.0
        if self._differential:
            self._b = 0.0
        if self._terrain is not None:
            self._stand(self._terrain, 0.0)

    def truth(self) -> TruthState:
        return TruthState(
            time_s=self.time_s,
            n_m=self.n_m,
            e_m=self.e_m,
            yaw_rad=self.yaw_rad,
            speed_mps=self.speed_mps,
            yaw_rate_radps=self.yaw_rate_radps,
            accel_fwd_mps2=self.accel_fwd_mps2,
            left_wheel_m=self.left_wheel_m,
            right_wheel_m=self.right_wheel_m,
            d_m=self.d_m,
            pitch_rad=self.pitch_rad,
            roll_rad=self.roll_rad,
            pitch_rate_radps=self.pitch_rate_radps,
            roll_rate_radps=self.roll_rate_radps,
        )


def _finite(setpoint: ActuatorSetpoint) -> bool:
    if isinstance(setpoint, WheelCommand):
        return math.isfinite(setpoint.left_norm) and math.isfinite(setpoint.right_norm)
    return math.isfinite(setpoint.throttle_norm) and math.isfinite(setpoint.steering_norm)


def _unit(x: float) -> float:
    """A normalised setpoint clamped to [-1, 1]."""
    return max(-1.0, min(1.0, x))
