"""Leg tracking with the feedback-linearization (look-ahead point) law.

Theory of operation
-------------------
The vehicle's pose is p = (n, e) with yaw ψ (from north, clockwise). The
look-ahead point p_h = p + h·[cos ψ, sin ψ] obeys ṗ_h = R(ψ)·[v, ω] with
R = [[cos ψ, −h sin ψ], [sin ψ, h cos ψ]], invertible for h ≠ 0. With the
error e = p_h − p_ref the command

    [v, ω] = R⁻¹ (ṗ_ref − K e)

makes ė = −K e: the look-ahead point converges exponentially onto the
reference, and the vehicle centre, h behind it, follows with heading dynamics
ψ̇ = −(V/h)·sin(ψ − ψ_leg) that are stable when driving forward.

Unlike the seed report, which steps p_ref through NP fixed targets (kept
exactly in :mod:`autopilot.seed`), the reference here moves continuously
along the leg at the reference speed, and ṗ_ref is fed forward so that a
straight leg is followed with no steady-state error. The reference waits for
the vehicle when the error grows (it never runs away while the vehicle turns),
ramps its speed within an acceleration limit, slows for a corner or brakes to
a stop at the end of the leg.

The law's command is then shaped for a real frame: no reversing in normal
tracking (a differential drive pivots in place instead); the frame's
``saturate`` keeps the direction of travel. An Ackermann frame that cannot
turn as tightly as asked keeps a minimum turning speed, and when the target
lies inside one of its two minimum-radius turning circles (where steering at
full lock would orbit it forever) it drives straight, backwards if that is
shorter and allowed, until the target is reachable, then resumes.

The tracker holds only the leg state; it never reads a clock: ``update``
takes the pose and the time step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

from autopilot.vehicle_model import Ackermann, VehicleModel


@dataclass(frozen=True, slots=True, kw_only=True)
class Pose2D:
    """Position in the local NED frame (m), yaw from north clockwise (rad), speed (m/s)."""

    n_m: float
    e_m: float
    yaw_rad: float
    speed_mps: float = 0.0


@dataclass(frozen=True, slots=True, kw_only=True)
class Leg:
    """A straight leg from ``origin`` to ``destination`` in the local frame (m).

    ``stop_at_end`` brakes onto the destination; otherwise the reference slows
    only for the turn onto the next leg, whose bearing is ``next_bearing_rad``.
    """

    origin_n_m: float
    origin_e_m: float
    dest_n_m: float
    dest_e_m: float
    speed_mps: float
    stop_at_end: bool = True
    next_bearing_rad: float | None = None

    @property
    def length_m(self) -> float:
        return math.hypot(self.dest_n_m - self.origin_n_m, self.dest_e_m - self.origin_e_m)

    def offsets(self, n_m: float, e_m: float) -> tuple[float, float]:
        """Cross-track (positive right of the leg) and along-track distance of a point (m).

        A leg of zero length has no direction: both are 0.
        """
        length = self.length_m
        if length <= 1e-9:
            return 0.0, 0.0
        ux = (self.dest_n_m - self.origin_n_m) / length
        uy = (self.dest_e_m - self.origin_e_m) / length
        return _offsets(ux, uy, self.origin_n_m, self.origin_e_m, n_m, e_m)


def _offsets(
    ux: float, uy: float, origin_n_m: float, origin_e_m: float, n_m: float, e_m: float
) -> tuple[float, float]:
    rn, re = n_m - origin_n_m, e_m - origin_e_m
    return ux * re - uy * rn, ux * rn + uy * re


@dataclass(frozen=True, slots=True, kw_only=True)
class TrackerConfig:
    """Tuning of the tracker (normally filled from the parameter table).

    Attributes
    ----------
    lookahead_m : float
        h, distance of the controlled point ahead of the vehicle centre.
    gain_per_s : float
        K = gain·I, the error's convergence rate.
    accel_max_mps2 : float
        How fast the reference speed may change.
    error_free_m, error_stop_m : float
        The reference moves at full speed while |e| ≤ error_free and stops
        waiting for the vehicle at |e| ≥ error_stop.
    turn_speed_mps : float
        Ackermann: the least speed kept while turning harder than the frame can.
    allow_reverse : bool
        Ackermann: may back up to bring a target out of the turning circles.
    """

    lookahead_m: float = 0.3
    gain_per_s: float = 2.0
    accel_max_mps2: float = 1.0
    error_free_m: float = 0.5
    error_stop_m: float = 2.0
    turn_speed_mps: float = 0.5
    allow_reverse: bool = True

    def __post_init__(self) -> None:
        for name in ("lookahead_m", "gain_per_s", "accel_max_mps2", "turn_speed_mps"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be a positive number, got {value}")
        if not (0.0 <= self.error_free_m < self.error_stop_m and math.isfinite(self.error_stop_m)):
            raise ValueError("need 0 <= error_free_m < error_stop_m, both finite")


@dataclass(frozen=True, slots=True, kw_only=True)
class TrackerOutput:
    """One step of the tracker: the command and the figures telemetry reports.

    ``xtrack_m`` is the vehicle centre's signed distance from the leg's line,
    positive to the right of the direction of travel; ``along_m`` its progress
    from the origin; ``wp_dist_m`` its distance to the destination.
    """

    speed_mps: float
    yaw_rate_radps: float
    xtrack_m: float
    along_m: float
    wp_dist_m: float
    ref_n_m: float
    ref_e_m: float
    target_bearing_rad: float
    leg_bearing_rad: float
    maneuvering: bool


class Tracker(Protocol):
    """What the vehicle needs of a leg tracker (the look-ahead law, or a baseline)."""

    @property
    def leg(self) -> Leg | None: ...
    def set_leg(self, leg: Leg, pose: Pose2D) -> None: ...
    def update(self, pose: Pose2D, dt_s: float) -> TrackerOutput: ...
    def clear(self) -> None: ...


class LookAheadTracker:
    """Tracks one :class:`Leg` at a time with the look-ahead point law."""

    def __init__(self, model: VehicleModel, config: TrackerConfig | None = None) -> None:
        self.model = model
        self.config = config or TrackerConfig()
        self._leg: Leg | None = None
        self._ux = 1.0
        self._uy = 0.0
        self._length_m = 0.0
        self._s_m = 0.0
        self._ref_speed_mps = 0.0
        self._maneuver_dir = 0
        self._leg_bearing = 0.0
        self._end_speed_mps = 0.0

    @property
    def leg(self) -> Leg | None:
        return self._leg

    def set_leg(self, leg: Leg, pose: Pose2D) -> None:
        """Start tracking ``leg``; the reference starts at the look-ahead point's projection."""
        for value in (leg.origin_n_m, leg.origin_e_m, leg.dest_n_m, leg.dest_e_m, leg.speed_mps):
            if not math.isfinite(value):
                raise ValueError("leg coordinates and speed must be finite")
        if leg.next_bearing_rad is not None and not math.isfinite(leg.next_bearing_rad):
            raise ValueError("the next leg's bearing must be finite")
        dn = leg.dest_n_m - leg.origin_n_m
        de = leg.dest_e_m - leg.origin_e_m
        length = math.hypot(dn, de)
        self._leg = leg
        self._length_m = length
        if length > 1e-9:
            self._ux, self._uy = dn / length, de / length
        else:
            self._ux, self._uy = math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)
        h = self.config.lookahead_m
        hn = pose.n_m + h * math.cos(pose.yaw_rad) - leg.origin_n_m
        he = pose.e_m + h * math.sin(pose.yaw_rad) - leg.origin_e_m
        self._s_m = min(max(hn * self._ux + he * self._uy, 0.0), length)
        # Carry the current speed over so a pass-through corner does not restart from rest.
        self._ref_speed_mps = min(max(pose.speed_mps, 0.0), abs(leg.speed_mps))
        self._maneuver_dir = 0
        self._leg_bearing = math.atan2(self._uy, self._ux)
        self._end_speed_mps = self._corner_speed(leg)

    def _corner_speed(self, leg: Leg) -> float:
        """The reference's speed at the end of the leg: 0 at a stop, slower for a sharper turn."""
        target = abs(leg.speed_mps)
        if leg.stop_at_end:
            return 0.0
        if leg.next_bearing_rad is None:
            return target
        turn = abs((leg.next_bearing_rad - self._leg_bearing + math.pi) % (2 * math.pi) - math.pi)
        return target * max(0.25, 0.5 * (1.0 + math.cos(turn)))

    def clear(self) -> None:
        self._leg = None

    def _reference_speed_limit(self, leg: Leg, remaining_m: float) -> float:
        end = self._end_speed_mps
        braking = math.sqrt(end * end + 2.0 * self.config.accel_max_mps2 * max(remaining_m, 0.0))
        return min(abs(leg.speed_mps), braking)

    def update(self, pose: Pose2D, dt_s: float) -> TrackerOutput:
        """Advance the reference by ``dt_s`` and return the command for ``pose``."""
        leg = self._leg
        if leg is None:
            raise RuntimeError("update() called with no leg set")
        cfg = self.config
        h = cfg.lookahead_m
        c, s = math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)
        ux, uy = self._ux, self._uy

        # Reference point and its error.
        ref_n = leg.origin_n_m + self._s_m * ux
        ref_e = leg.origin_e_m + self._s_m * uy
        en = pose.n_m + h * c - ref_n
        ee = pose.e_m + h * s - ref_e
        err = math.hypot(en, ee)

        # Reference speed: ramp, brake for the end, wait for a lagging vehicle.
        remaining = self._length_m - self._s_m
        limit = self._reference_speed_limit(leg, remaining)
        step = cfg.accel_max_mps2 * dt_s
        self._ref_speed_mps = min(limit, self._ref_speed_mps + step)
        wait = (cfg.error_stop_m - err) / (cfg.error_stop_m - cfg.error_free_m)
        ref_speed = self._ref_speed_mps * min(1.0, max(0.0, wait))
        if remaining <= 0.0:
            ref_speed = 0.0
        vn_ref, ve_ref = ref_speed * ux, ref_speed * uy

        # The law: u = ṗ_ref − K e, [v, ω] = R⁻¹ u.
        k = cfg.gain_per_s
        un = vn_ref - k * en
        ue = ve_ref - k * ee
        v = c * un + s * ue
        w = (-s * un + c * ue) / h
        # Dead astern of the centre the law asks for pure reverse and no turn: an unstable
        # equilibrium that a frame which does not reverse here would sit in forever. Turn
        # towards the side the reference is on (right when it is exactly astern).
        behind = c * (ref_n - pose.n_m) + s * (ref_e - pose.e_m) < 0.0
        if behind and v < 0.0 and abs(w) * h <= 1e-6 * -v:
            w = math.copysign(-v / h, w)

        v, w, maneuvering = self._shape(pose, ref_n, ref_e, v, w, err, ref_speed)
        v, w = self.model.saturate(v, w)
        if maneuvering:
            # Hold the reference still: it is the target the manoeuvre must make reachable.
            ref_speed = 0.0

        self._s_m = min(self._length_m, self._s_m + ref_speed * dt_s)

        xtrack, along = _offsets(ux, uy, leg.origin_n_m, leg.origin_e_m, pose.n_m, pose.e_m)
        return TrackerOutput(
            speed_mps=v,
            yaw_rate_radps=w,
            xtrack_m=xtrack,
            along_m=along,
            wp_dist_m=math.hypot(leg.dest_n_m - pose.n_m, leg.dest_e_m - pose.e_m),
            ref_n_m=ref_n,
            ref_e_m=ref_e,
            target_bearing_rad=math.atan2(ref_e - pose.e_m, ref_n - pose.n_m),
            leg_bearing_rad=self._leg_bearing,
            maneuvering=maneuvering,
        )

    def _shape(
        self,
        pose: Pose2D,
        ref_n: float,
        ref_e: float,
        v: float,
        w: float,
        err: float,
        ref_speed: float,
    ) -> tuple[float, float, bool]:
        """Frame-specific shaping of the law's raw command (see the module docstring)."""
        model = self.model
        if not isinstance(model, Ackermann):
            return max(v, 0.0), w, False
        c, s = math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)
        dn, de = ref_n - pose.n_m, ref_e - pose.e_m
        fwd = c * dn + s * de
        lat = -s * dn + c * de
        radius = model.min_turn_radius_m
        # Distance from the target to the centre of the turning circle on its side: inside
        # that circle, steering at full lock towards the target would orbit it.
        centre_dist = math.hypot(fwd, abs(lat) - radius)
        turn_speed = min(self.config.turn_speed_mps, max(abs(self._ref_speed_mps), 0.2))
        # A moving reference draws the vehicle out of any orbit by itself; only a
        # reference held still (a stop point, or waiting for the vehicle) needs a manoeuvre.
        held = ref_speed < 0.05
        if self._maneuver_dir == 0 and held and centre_dist < radius and err > 0.25 * radius:
            backwards_is_shorter = fwd > 0.0
            self._maneuver_dir = -1 if backwards_is_shorter and self.config.allow_reverse else 1
        elif self._maneuver_dir != 0 and centre_dist > 1.3 * radius:
            self._maneuver_dir = 0
        if self._maneuver_dir < 0:
            # Back up on the opposite lock (the first leg of a three-point turn): the
            # nose swings towards the target while the turning circle moves off it.
            v = -turn_speed
            side = 1.0 if lat >= 0.0 else -1.0
            return v, -side * v * model.curvature_max_per_m, True
        if self._maneuver_dir > 0:
            return turn_speed, 0.0, True
        v = max(v, 0.0)
        # Keep rolling through a turn the frame cannot make at this speed, but let it
        # come to rest once the look-ahead point sits on the target.
        if abs(w) > model.curvature_max_per_m * v and err > 0.1 * radius + 0.05:
            v = max(v, turn_speed)
        return v, w, False
