"""Leg tracking with the feedback-linearization (look-ahead point) law.

:class:`LookAheadTracker` (configured by :class:`TrackerConfig`) drives the point h
ahead of the vehicle onto a reference that moves along a planned path of the centre,
corners included (:func:`plan_corner`), and shapes the command for the frame; it
returns a :class:`TrackerOutput` per :meth:`~LookAheadTracker.update`. It holds only the
leg and its path and never reads a clock. See docs/architecture.md (the tracker) and
docs/corners.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

from autopilot.parameters import ParameterStore, ParamSpec, ParamType
from autopilot.records import fast_init, fast_maker
from autopilot.vehicle_model import Ackermann, DifferentialDrive, VehicleModel


@fast_init
@dataclass(frozen=True, slots=True, kw_only=True)
class Pose2D:
    """Position in the local NED frame (m), yaw from north clockwise (rad), speed (m/s)."""

    n_m: float
    e_m: float
    yaw_rad: float
    speed_mps: float = 0.0


@fast_init
@dataclass(frozen=True, slots=True, kw_only=True)
class Leg:
    """A straight leg from ``origin`` to ``destination`` in the local frame (m).

    ``stop_at_end`` brakes onto the destination; otherwise the path turns onto
    the next leg, whose bearing is ``next_bearing_rad``, before the destination
    and passes within ``accept_radius_m`` of it.
    """

    origin_n_m: float
    origin_e_m: float
    dest_n_m: float
    dest_e_m: float
    speed_mps: float
    stop_at_end: bool = True
    next_bearing_rad: float | None = None
    #: The executor's acceptance radius at the destination: a corner's path passes
    #: within it, or the next leg would never start.
    accept_radius_m: float = 2.0

    @property
    def length_m(self) -> float:
        return math.hypot(self.dest_n_m - self.origin_n_m, self.dest_e_m - self.origin_e_m)

    def offsets(self, n_m: float, e_m: float) -> tuple[float, float]:
        """Cross-track (positive right of the leg) and along-track distance of a point (m).

        A leg of zero length has no direction: both are 0.
        """
        # length_m written out (the runner asks this every cycle).
        on, oe = self.origin_n_m, self.origin_e_m
        dn, de = self.dest_n_m - on, self.dest_e_m - oe
        length = math.hypot(dn, de)
        if length <= 1e-9:
            return 0.0, 0.0
        ux, uy = dn / length, de / length
        rn, re = n_m - on, e_m - oe
        return ux * re - uy * rn, ux * rn + uy * re


#: The look-ahead tracker's tuning (the pivot turns are WP_PIVOT_* in NAV_PARAMS).
TRACKER_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec(
        name="TRK_LOOKAHEAD",
        type=ParamType.REAL32,
        default=0.3,
        units="m",
        min=0.01,
        max=5.0,
        description="h: distance of the controlled look-ahead point ahead of the vehicle.",
    ),
    ParamSpec(
        name="TRK_GAIN",
        type=ParamType.REAL32,
        default=2.0,
        units="1/s",
        min=0.05,
        max=20.0,
        description="K: convergence rate of the look-ahead point onto the reference.",
    ),
    ParamSpec(
        name="TRK_ACCEL",
        type=ParamType.REAL32,
        default=1.0,
        units="m/s/s",
        min=0.05,
        max=10.0,
        description="Acceleration and braking limit of the moving reference.",
    ),
    ParamSpec(
        name="TRK_TURN_SPEED",
        type=ParamType.REAL32,
        default=0.5,
        units="m/s",
        min=0.05,
        max=5.0,
        description="Ackermann: least speed kept while turning at full lock.",
    ),
    ParamSpec(
        name="TRK_REVERSE",
        type=ParamType.INT8,
        default=1,
        units="",
        min=0,
        max=1,
        description="Ackermann: 1 allows backing up to reach a point inside the turning circle.",
    ),
    ParamSpec(
        name="TRK_CORNER_ERR",
        type=ParamType.REAL32,
        default=0.1,
        units="m",
        min=0.01,
        max=5.0,
        description=(
            "How far the path through a pass-through corner may leave the legs: the turn "
            "starts early enough for it, at the speed the frame can turn that tightly. A "
            "frame that cannot (an Ackermann hairpin) keeps as close as its radius allows."
        ),
    ),
)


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
    corner_error_m : float
        How far the centre's path through a pass-through corner may leave the legs,
        where the frame can turn that tightly (the corner speed follows from it).
    pivot_angle_rad, pivot_rate_radps, pivot_delay_s : float
        Differential: ArduPilot's WP_PIVOT_ANGLE (0 or ≤ 5° disables), WP_PIVOT_RATE
        (0: the frame's limit) and WP_PIVOT_DELAY (see :meth:`LookAheadTracker._pivot`).
    """

    lookahead_m: float = 0.3
    gain_per_s: float = 2.0
    accel_max_mps2: float = 1.0
    error_free_m: float = 0.5
    error_stop_m: float = 2.0
    turn_speed_mps: float = 0.5
    allow_reverse: bool = True
    corner_error_m: float = 0.1
    pivot_angle_rad: float = 0.0
    pivot_rate_radps: float = math.radians(60.0)
    pivot_delay_s: float = 0.0

    def __post_init__(self) -> None:
        for name in (
            "lookahead_m",
            "gain_per_s",
            "accel_max_mps2",
            "turn_speed_mps",
            "corner_error_m",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be a positive number, got {value}")
        if not (0.0 <= self.error_free_m < self.error_stop_m and math.isfinite(self.error_stop_m)):
            raise ValueError("need 0 <= error_free_m < error_stop_m, both finite")
        for name in ("pivot_angle_rad", "pivot_rate_radps", "pivot_delay_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value}")

    @classmethod
    def from_params(cls, store: ParameterStore) -> TrackerConfig:
        """TRK_* and the pivot turns' WP_PIVOT_* from ``store``."""
        return cls(
            lookahead_m=store["TRK_LOOKAHEAD"],
            gain_per_s=store["TRK_GAIN"],
            accel_max_mps2=store["TRK_ACCEL"],
            turn_speed_mps=store["TRK_TURN_SPEED"],
            allow_reverse=bool(store["TRK_REVERSE"]),
            corner_error_m=store["TRK_CORNER_ERR"],
            pivot_angle_rad=math.radians(store["WP_PIVOT_ANGLE"]),
            pivot_rate_radps=math.radians(store["WP_PIVOT_RATE"]),
            pivot_delay_s=store["WP_PIVOT_DELAY"],
        )


@fast_init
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


#: TrackerOutput from every field, made the faster way: update makes one every cycle.
_make_output = fast_maker(TrackerOutput)


class Tracker(Protocol):
    """What the vehicle needs of a leg tracker (the look-ahead law, or a baseline)."""

    @property
    def leg(self) -> Leg | None: ...
    def set_leg(self, leg: Leg, pose: Pose2D) -> None: ...
    def update(self, pose: Pose2D, dt_s: float) -> TrackerOutput: ...
    def clear(self) -> None: ...


#: Margin on the frame's limits for the corner path: the law needs some authority left
#: to correct the lag of the drive (curvature, turn rate and wheel speed).
_RADIUS_MARGIN = 1.05
_TURN_RATE_USE = 0.8
_WHEEL_SPEED_USE = 0.9
#: Least radius of a differential frame's corner arc (a pivot is a separate manoeuvre).
_DIFF_RADIUS_MIN_M = 0.05
#: The corner path must pass this fraction of the acceptance radius from the waypoint,
#: or the executor would never switch to the next leg.
_APEX_USE = 0.75
#: ArduPilot's pivot ends within this angle of the target heading (AR_PivotTurn).
PIVOT_ACCURACY_RAD = math.radians(5.0)
#: Beyond a pass-through corner the path runs on along the next leg, so the reference
#: keeps moving until the executor switches legs (it does within WP_RADIUS of the corner).
_RUN_ON_M = 20.0
#: Ackermann: the feed-forward takes the path's heading and curvature this far ahead in
#: time, about the steering servo's lag, so the wheels are on lock when the arc begins.
STEER_PREVIEW_S = 0.1


@dataclass(frozen=True, slots=True)
class _Piece:
    """A line (curvature 0) or an arc of the centre's reference path."""

    start_m: float
    length_m: float
    n_m: float
    e_m: float
    yaw_rad: float
    curvature_per_m: float
    speed_mps: float

    def at(self, s_m: float) -> tuple[float, float, float]:
        """Position and heading ``s_m`` along the piece (from its own start)."""
        k = self.curvature_per_m
        yaw = self.yaw_rad + k * s_m
        if abs(k) < 1e-12:
            return self.n_m + s_m * math.cos(yaw), self.e_m + s_m * math.sin(yaw), yaw
        return (
            self.n_m + (math.sin(yaw) - math.sin(self.yaw_rad)) / k,
            self.e_m + (math.cos(self.yaw_rad) - math.cos(yaw)) / k,
            yaw,
        )


@dataclass(frozen=True, slots=True, kw_only=True)
class CornerShape:
    """How the centre's path turns through a corner (docs/corners.md, what the tracker does).

    Symmetric about the corner's bisector: an arc of ``outward_rad`` away from the
    turn, a straight of ``straight_m``, an arc of the turn plus twice ``outward_rad``,
    the straight and the outward arc again, all of ``radius_m``. The path leaves the
    first leg and joins the second ``tangent_m`` from the corner; ``deviation_m`` is
    its worst distance from the two legs and ``apex_m`` its closest to the corner.
    """

    turn_rad: float
    radius_m: float
    outward_rad: float
    straight_m: float
    tangent_m: float
    deviation_m: float
    apex_m: float

    def spec(self) -> list[tuple[float, float]]:
        """(curvature, length) of each piece, from the first leg to the second."""
        sign = 1.0 if self.turn_rad >= 0.0 else -1.0
        k = sign / self.radius_m
        b = self.outward_rad * self.radius_m
        main = (abs(self.turn_rad) + 2.0 * self.outward_rad) * self.radius_m
        pieces = [(-k, b), (0.0, self.straight_m), (k, main), (0.0, self.straight_m), (-k, b)]
        return [p for p in pieces if p[1] > 0.0]


def _shape(turn: float, radius: float, outward: float, straight: float) -> CornerShape:
    """Measure one candidate shape: its tangent length, deviation and apex."""
    probe = CornerShape(
        turn_rad=turn,
        radius_m=radius,
        outward_rad=outward,
        straight_m=straight,
        tangent_m=0.0,
        deviation_m=0.0,
        apex_m=0.0,
    )
    pieces: list[_Piece] = []
    n = e = yaw = 0.0
    for k, length in probe.spec():
        piece = _Piece(0.0, length, n, e, yaw, k, 0.0)
        pieces.append(piece)
        n, e, yaw = piece.at(length)
    # By symmetry the end lies T along the second leg when the start is T before the
    # corner: the displacement is T·(u1 + u2).
    bn, be = 1.0 + math.cos(turn), math.sin(turn)
    tangent = (n * bn + e * be) / (bn * bn + be * be)
    cn, ce = math.cos(turn), math.sin(turn)
    worst, apex = 0.0, tangent
    for piece in pieces:
        steps = 8
        for i in range(steps + 1):
            pn, pe, _ = piece.at(piece.length_m * i / steps)
            rn, re = pn - tangent, pe
            d1 = math.hypot(rn, re) if rn > 0.0 else abs(re)
            t2 = rn * cn + re * ce
            d2 = math.hypot(rn, re) if t2 < 0.0 else abs(rn * ce - re * cn)
            worst = max(worst, min(d1, d2))
            apex = min(apex, math.hypot(rn, re))
    return CornerShape(
        turn_rad=turn,
        radius_m=radius,
        outward_rad=outward,
        straight_m=straight,
        tangent_m=tangent,
        deviation_m=worst,
        apex_m=apex,
    )


def plan_corner(
    turn_rad: float,
    min_radius_m: float,
    error_m: float,
    max_tangent_m: float,
    apex_max_m: float,
    reversal_m: float = 0.0,
) -> CornerShape:
    """The corner path that keeps within ``error_m`` of the legs at the largest radius.

    A plain arc of radius R deviates R·(1 − cos(θ/2)) at its middle, which is
    ``apex_m`` = R·(1/cos(θ/2) − 1) from the corner, and leaves the legs
    R·tan(θ/2) from it. The largest radius within ``error_m`` (the fastest turn)
    is taken when the frame can drive it; when even the frame's tightest arc
    deviates more (an Ackermann hairpin) the outward-first shapes are searched
    for the smallest deviation. Every candidate must leave the first leg at
    most ``max_tangent_m`` before the corner and pass within ``apex_max_m`` of it
    (or reach that distance on the first leg), so the waypoint is reached.
    """
    a = abs(turn_rad)
    if a < 1e-6:
        return CornerShape(
            turn_rad=turn_rad,
            radius_m=1.0,
            outward_rad=0.0,
            straight_m=0.0,
            tangent_m=0.0,
            deviation_m=0.0,
            apex_m=0.0,
        )
    half = 0.5 * min(a, math.radians(179.0))
    dev_per_r = 1.0 - math.cos(half)
    tan_per_r = math.tan(half)
    apex_per_r = 1.0 / math.cos(half) - 1.0
    radius = error_m / dev_per_r
    radius = min(radius, max_tangent_m / tan_per_r)
    if tan_per_r * radius > apex_max_m:
        radius = min(radius, apex_max_m / apex_per_r)
    radius = max(radius, min_radius_m)
    plain = CornerShape(
        turn_rad=turn_rad,
        radius_m=radius,
        outward_rad=0.0,
        straight_m=0.0,
        tangent_m=radius * tan_per_r,
        deviation_m=radius * dev_per_r,
        apex_m=min(radius * apex_per_r, radius * tan_per_r),
    )
    feasible = plain.tangent_m <= max_tangent_m + 1e-9 and plain.apex_m <= apex_max_m + 1e-9
    if feasible and plain.deviation_m <= error_m * (1.0 + 1e-9):
        return plain
    return _best_outward(
        turn_rad, min_radius_m, max_tangent_m, apex_max_m, reversal_m, plain, feasible
    )


def _best_outward(
    turn: float,
    radius: float,
    max_tangent: float,
    apex_max: float,
    reversal: float,
    plain: CornerShape,
    plain_feasible: bool,
) -> CornerShape:
    best = plain if plain_feasible else None

    def consider(shape: CornerShape) -> None:
        nonlocal best
        if shape.tangent_m > max_tangent or shape.apex_m > apex_max:
            return
        if best is None or shape.deviation_m < best.deviation_m:
            best = shape

    # The straights between the arcs let the steering swing from one lock to the other.
    for extra in (0.0, 1.0, 2.0, 3.0):
        for step in range(10, 61, 10):
            consider(_shape(turn, radius, math.radians(step), reversal + extra))
    if best is not None and best.outward_rad > 0.0:
        centre, middle = best.outward_rad, best.straight_m
        for straight in (middle - 0.5, middle, middle + 0.5):
            for step in range(-5, 6):
                outward = centre + math.radians(step)
                if outward > 0.0 and straight >= reversal:
                    consider(_shape(turn, radius, outward, straight))
    # Nothing meets the limits (a leg too short for the frame): the plain arc, and the
    # law makes what it can of it.
    return plain if best is None else best


class LookAheadTracker:
    """Tracks one :class:`Leg` at a time with the look-ahead point law."""

    def __init__(self, model: VehicleModel, config: TrackerConfig | None = None) -> None:
        self.model = model
        self._ackermann = isinstance(model, Ackermann)
        #: The frame's limits _shape_command reads every cycle (Ackermann), kept.
        self._min_radius_m = model.min_turn_radius_m
        self._curvature_max_per_m = (
            model.curvature_max_per_m if isinstance(model, Ackermann) else 0.0
        )
        self.config = config or TrackerConfig()
        # A differential frame's wheels follow at once, within the law's own correction.
        self._preview_s = STEER_PREVIEW_S if self._ackermann else 0.0
        self._leg: Leg | None = None
        self._ux = 1.0
        self._uy = 0.0
        self._length_m = 0.0
        self._pieces: list[_Piece] = []
        #: Per piece, the least c_j = v_j² + 2a·σ_j of the pieces after it: the reference
        #: may go at most √(c_j − 2a·σ) at σ to brake for each piece ahead (see update).
        self._brake_c: list[float] = []
        self._index = 0
        self._sigma_m = 0.0
        self._end_m = 0.0
        #: Pieces up to and including the corner at this leg's end (carried into the next).
        self._corner_end = 0
        self._ref_speed_mps = 0.0
        self._maneuver_dir = 0
        self._leg_bearing = 0.0
        #: Pivot (differential, WP_PIVOT_ANGLE): due at the end of this leg's path, active.
        self._pivot_at_end = False
        self._pivot_pending = False
        self._pivot_from_m = 0.0
        self._pivoting = False
        self._pivot_settled_s: float | None = None
        self._corner: CornerShape | None = None

    @property
    def config(self) -> TrackerConfig:
        return self._config

    @config.setter
    def config(self, config: TrackerConfig) -> None:
        self._config = config
        # What update() reads every cycle, as plain attributes.
        self._h = config.lookahead_m
        self._gain = config.gain_per_s
        self._accel = config.accel_max_mps2
        self._error_stop_m = config.error_stop_m
        self._wait_span_m = config.error_stop_m - config.error_free_m
        self._turn_speed_mps = config.turn_speed_mps

    @property
    def leg(self) -> Leg | None:
        return self._leg

    @property
    def corner(self) -> CornerShape | None:
        """The path planned through the corner at this leg's end (None: a stop or a pivot)."""
        return self._corner

    @property
    def pivoting(self) -> bool:
        """A pivot turn (WP_PIVOT_ANGLE) is under way."""
        return self._pivoting

    def _pivot_enabled(self) -> bool:
        cfg = self.config
        return not isinstance(self.model, Ackermann) and cfg.pivot_angle_rad > PIVOT_ACCURACY_RAD

    def set_leg(self, leg: Leg, pose: Pose2D) -> None:
        """Start tracking ``leg``.

        A leg that continues the one before through its pass-through corner keeps the
        reference where it is on that corner's path; any other starts the reference at
        the look-ahead point's projection onto the leg.
        """
        for value in (leg.origin_n_m, leg.origin_e_m, leg.dest_n_m, leg.dest_e_m, leg.speed_mps):
            if not math.isfinite(value):
                raise ValueError("leg coordinates and speed must be finite")
        if leg.next_bearing_rad is not None and not math.isfinite(leg.next_bearing_rad):
            raise ValueError("the next leg's bearing must be finite")
        if not (math.isfinite(leg.accept_radius_m) and leg.accept_radius_m > 0.0):
            raise ValueError("the acceptance radius must be a finite number > 0")
        dn = leg.dest_n_m - leg.origin_n_m
        de = leg.dest_e_m - leg.origin_e_m
        length = math.hypot(dn, de)
        previous = self._leg
        carried = self._carried(previous, leg, length) if previous is not None else None
        pivot_now = False
        if carried is None and self._pivot_enabled() and leg != previous and length > 1e-9:
            # ArduPilot checks for a pivot whenever a leg starts from rest or anew.
            bearing = math.atan2(leg.dest_e_m - pose.e_m, leg.dest_n_m - pose.n_m)
            pivot_now = abs(_wrap(bearing - pose.yaw_rad)) > self.config.pivot_angle_rad
        elif carried is not None and self._pivot_at_end:
            pivot_now = True
        self._leg = leg
        self._length_m = length
        if length > 1e-9:
            self._ux, self._uy = dn / length, de / length
        else:
            self._ux, self._uy = math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)
        self._leg_bearing = math.atan2(self._uy, self._ux)
        self._maneuver_dir = 0
        h = self.config.lookahead_m
        if carried is None:
            hn = pose.n_m + h * math.cos(pose.yaw_rad) - leg.origin_n_m
            he = pose.e_m + h * math.sin(pose.yaw_rad) - leg.origin_e_m
            start = min(max(hn * self._ux + he * self._uy, 0.0), length)
            # The reference (the look-ahead point's target) is the centre's path shifted
            # h ahead along its heading: on a line, the centre's start is h behind.
            pieces: list[_Piece] = []
            along = start - h
            self._ref_speed_mps = min(max(pose.speed_mps, 0.0), abs(leg.speed_mps))
        else:
            pieces, along = carried
        self._pivoting = False
        self._pivot_pending = pivot_now
        self._pivot_from_m = sum(p.length_m for p in pieces)
        self._pivot_settled_s = None
        self._build(leg, pieces, along)
        self._index = 0
        self._sigma_m = 0.0

    def _carried(self, previous: Leg, leg: Leg, length: float) -> tuple[list[_Piece], float] | None:
        """The rest of the previous leg's path through its corner, if ``leg`` follows it."""
        if previous.stop_at_end or previous.next_bearing_rad is None or not self._pieces:
            return None
        if abs(previous.dest_n_m - leg.origin_n_m) > 1e-6:
            return None
        if abs(previous.dest_e_m - leg.origin_e_m) > 1e-6 or length <= 1e-9:
            return None
        bearing = math.atan2(leg.dest_e_m - leg.origin_e_m, leg.dest_n_m - leg.origin_n_m)
        if abs(_wrap(bearing - previous.next_bearing_rad)) > 1e-6:
            return None
        if self._index >= self._corner_end:
            return None  # the reference already left the corner: start afresh
        corner = self._corner
        along = corner.tangent_m if corner is not None and not self._pivot_at_end else 0.0
        if along > 0.5 * length:
            return None  # the corner's exit runs past this short leg: start afresh
        carried: list[_Piece] = []
        offset = self._sigma_m
        for piece in self._pieces[self._index : self._corner_end]:
            skip = max(0.0, offset - piece.start_m)
            n, e, yaw = piece.at(skip)
            carried.append(
                _Piece(
                    0.0,
                    piece.length_m - skip,
                    n,
                    e,
                    yaw,
                    piece.curvature_per_m,
                    piece.speed_mps,
                )
            )
        return carried, along

    def _build(self, leg: Leg, pieces: list[_Piece], along: float) -> None:
        """Append this leg's line (from ``along`` on it) and its end corner to ``pieces``."""
        cfg = self.config
        h = cfg.lookahead_m
        ux, uy = self._ux, self._uy
        speed = abs(leg.speed_mps)
        corner: CornerShape | None = None
        stop = leg.stop_at_end or leg.next_bearing_rad is None
        turn = (
            0.0 if leg.next_bearing_rad is None else _wrap(leg.next_bearing_rad - self._leg_bearing)
        )
        pivot_at_end = not stop and self._pivot_enabled() and abs(turn) > cfg.pivot_angle_rad
        if not stop and not pivot_at_end:
            model = self.model
            min_radius = (
                model.min_turn_radius_m * _RADIUS_MARGIN
                if isinstance(model, Ackermann)
                else _DIFF_RADIUS_MIN_M
            )
            reversal = 0.0
            if isinstance(model, Ackermann):
                # The distance driven while the steering swings lock to lock (and its lag).
                swing_s = 2.0 * model.steer_max_rad / model.steer_rate_max_radps
                reversal = self._corner_speed(min_radius, speed) * (swing_s + STEER_PREVIEW_S)
            corner = plan_corner(
                turn,
                min_radius,
                cfg.corner_error_m,
                max(0.0, 0.5 * self._length_m),
                _APEX_USE * leg.accept_radius_m,
                reversal,
            )
        # The centre's line: up to the corner, or to h short of a stop (so the
        # look-ahead point, h ahead, stops on the destination), or onto it for a pivot.
        if corner is not None:
            line_end = self._length_m - corner.tangent_m
            # Started afresh beyond the corner's start (rejoining after a detour): the
            # reference goes back to it rather than turn off the legs' corner.
            along = min(along, line_end)
        elif pivot_at_end:
            line_end = self._length_m
        else:
            line_end = max(self._length_m - h, min(self._length_m, along))
        n0 = leg.origin_n_m + along * ux
        e0 = leg.origin_e_m + along * uy
        if pieces:
            last = pieces[-1]
            n0, e0, _ = last.at(last.length_m)
        start = sum(p.length_m for p in pieces)
        line = max(0.0, line_end - along)
        out: list[_Piece] = []
        cursor = start
        for p in pieces:
            out.append(
                _Piece(
                    cursor - start,
                    p.length_m,
                    p.n_m,
                    p.e_m,
                    p.yaw_rad,
                    p.curvature_per_m,
                    p.speed_mps,
                )
            )
            cursor += p.length_m
        cursor -= start
        out.append(_Piece(cursor, line, n0, e0, self._leg_bearing, 0.0, speed))
        cursor += line
        corner_end = len(out)
        if corner is not None:
            n, e, yaw = out[-1].at(line)
            corner_speed = self._corner_speed(corner.radius_m, speed)
            for k, length in corner.spec():
                piece = _Piece(cursor, length, n, e, yaw, k, corner_speed)
                out.append(piece)
                n, e, yaw = piece.at(length)
                cursor += length
            corner_end = len(out)
            out.append(_Piece(cursor, _RUN_ON_M, n, e, yaw, 0.0, speed))
            cursor += _RUN_ON_M
        self._pieces = out
        self._corner_end = corner_end
        self._end_m = cursor
        self._pivot_at_end = pivot_at_end
        self._corner = corner
        self._brake_profile()

    def _corner_speed(self, radius: float, speed: float) -> float:
        """The speed the frame can drive arcs of ``radius`` at, with margin for the law."""
        model = self.model
        limit = min(speed, _TURN_RATE_USE * model.turn_rate_max_radps * radius)
        if isinstance(model, DifferentialDrive):
            wheel = _WHEEL_SPEED_USE * model.wheel_speed_max_mps
            limit = min(limit, wheel / (1.0 + 0.5 * model.track_width_m / radius))
        return max(limit, 0.1)

    def clear(self) -> None:
        self._leg = None
        self._pieces = []
        self._pivoting = False
        self._pivot_pending = False
        self._pivot_at_end = False

    def _brake_profile(self) -> None:
        a2 = 2.0 * self.config.accel_max_mps2
        # Every path ends at rest: on a stop, or past a corner where the executor failed to
        # switch legs; a pivot brakes onto the corner it turns on.
        least = a2 * self._end_m
        if self._pivot_pending:
            least = min(least, a2 * self._pivot_from_m)
        pieces = self._pieces
        brake = [0.0] * len(pieces)
        for k in range(len(pieces) - 1, -1, -1):
            brake[k] = least
            piece = pieces[k]
            least = min(least, piece.speed_mps * piece.speed_mps + a2 * piece.start_m)
        self._brake_c = brake

    def update(self, pose: Pose2D, dt_s: float) -> TrackerOutput:
        """Advance the reference by ``dt_s`` and return the command for ``pose``."""
        # Every cycle: the config's fields are plain attributes, the leg's offsets and the
        # reference's advance are written out, and min/max are conditional expressions that
        # pick the same operand as the builtins do (NaN and signed zeros included).
        leg = self._leg
        if leg is None:
            raise RuntimeError("update() called with no leg set")
        h = self._h
        pn, pe, yaw = pose.n_m, pose.e_m, pose.yaw_rad
        c, s = math.cos(yaw), math.sin(yaw)
        pieces = self._pieces
        index = self._index
        sigma = self._sigma_m
        piece = pieces[index]
        # piece.at(sigma - piece.start_m) written out, its heading's cosine and sine kept
        # for the tangent: the same values, two fewer calls of each.
        along_piece = sigma - piece.start_m
        curvature = piece.curvature_per_m
        qyaw = piece.yaw_rad + curvature * along_piece
        tn, te = math.cos(qyaw), math.sin(qyaw)
        if abs(curvature) < 1e-12:
            qn = piece.n_m + along_piece * tn
            qe = piece.e_m + along_piece * te
        else:
            qn = piece.n_m + (te - math.sin(piece.yaw_rad)) / curvature
            qe = piece.e_m + (math.cos(piece.yaw_rad) - tn) / curvature

        # Reference point (the centre's path shifted h ahead) and its error.
        ref_n = qn + h * tn
        ref_e = qe + h * te
        en = pn + h * c - ref_n
        ee = pe + h * s - ref_e
        err = math.hypot(en, ee)
        ux, uy = self._ux, self._uy
        rn, re = pn - leg.origin_n_m, pe - leg.origin_e_m
        xtrack, along = ux * re - uy * rn, ux * rn + uy * re
        wp_dist = math.hypot(leg.dest_n_m - pn, leg.dest_e_m - pe)

        end = self._end_m
        remaining = end - sigma
        if self._pivot_pending and sigma >= self._pivot_from_m - 1e-9:
            self._pivoting = True
        if self._pivoting:
            return self._pivot(pose, dt_s, ref_n, ref_e, xtrack, along, wp_dist)

        # Reference speed: ramp, brake for corners and the end, wait for a lagging vehicle.
        # Each later piece j limits it to √(v_j² + 2a·(σ_j − σ)) = √(c_j − 2a·σ), the least
        # c_j of the pieces after this one kept by _brake_profile.
        accel = self._accel
        ahead = self._brake_c[index] - 2.0 * accel * sigma
        brake = math.sqrt(0.0 if ahead < 0.0 else ahead)
        piece_speed = piece.speed_mps
        brake = brake if brake < piece_speed else piece_speed
        limit = abs(leg.speed_mps)
        limit = brake if brake < limit else limit
        ramped = self._ref_speed_mps + accel * dt_s
        ref_speed_mps = ramped if ramped < limit else limit
        self._ref_speed_mps = ref_speed_mps
        wait = (self._error_stop_m - err) / self._wait_span_m
        wait = wait if wait > 0.0 else 0.0
        ref_speed = ref_speed_mps * (wait if wait < 1.0 else 1.0)
        if remaining <= 0.0:
            ref_speed = 0.0
        # ṗ_ref = v·(t + h·κ·n): the shifted point also swings with the path's heading.
        # An Ackermann frame takes it a little ahead, so its steering's lag is anticipated.
        if self._preview_s > 0.0:
            fpiece, (_, _, fyaw) = self._at(sigma + ref_speed * self._preview_s)
            ftn, fte = math.cos(fyaw), math.sin(fyaw)
            swing = h * fpiece.curvature_per_m
        else:
            ftn, fte = tn, te
            swing = h * curvature
        vn_ref = ref_speed * (ftn - swing * fte)
        ve_ref = ref_speed * (fte + swing * ftn)

        # The law: u = ṗ_ref − K e, [v, ω] = R⁻¹ u.
        k = self._gain
        un = vn_ref - k * en
        ue = ve_ref - k * ee
        v = c * un + s * ue
        w = (-s * un + c * ue) / h
        # Dead astern of the centre the law asks for pure reverse and no turn: an unstable
        # equilibrium that a frame which does not reverse here would sit in forever. Turn
        # towards the side the reference is on (right when it is exactly astern).
        if v < 0.0 and c * (ref_n - pn) + s * (ref_e - pe) < 0.0 and abs(w) * h <= 1e-6 * -v:
            w = math.copysign(-v / h, w)

        if self._ackermann:
            v, w, maneuvering = self._shape_command(pose, ref_n, ref_e, v, w, err, ref_speed)
        else:
            v = 0.0 if v < 0.0 else v  # max(v, 0.0): no reversing in normal tracking
            maneuvering = False
        v, w = self.model.saturate(v, w)
        if maneuvering:
            # Hold the reference still: it is the target the manoeuvre must make reachable.
            ref_speed = 0.0
        # Advance the reference along its path, at most to the end.
        moved = sigma + ref_speed * dt_s
        sigma = moved if moved < end else end
        last = len(pieces) - 1
        while index < last and sigma >= pieces[index + 1].start_m:
            index += 1
        self._index = index
        self._sigma_m = sigma

        return _make_output(
            speed_mps=v,
            yaw_rate_radps=w,
            xtrack_m=xtrack,
            along_m=along,
            wp_dist_m=wp_dist,
            ref_n_m=ref_n,
            ref_e_m=ref_e,
            target_bearing_rad=math.atan2(ref_e - pe, ref_n - pn),
            leg_bearing_rad=self._leg_bearing,
            maneuvering=maneuvering,
        )

    def _at(self, sigma: float) -> tuple[_Piece, tuple[float, float, float]]:
        """The piece at ``sigma`` (at or after the current one) and the pose on it."""
        pieces = self._pieces
        index = self._index
        sigma = min(sigma, self._end_m)
        while index + 1 < len(pieces) and sigma >= pieces[index + 1].start_m:
            index += 1
        piece = pieces[index]
        return piece, piece.at(sigma - piece.start_m)

    def _pivot(
        self,
        pose: Pose2D,
        dt_s: float,
        ref_n: float,
        ref_e: float,
        xtrack: float,
        along: float,
        wp_dist: float,
    ) -> TrackerOutput:
        """ArduPilot's pivot turn: stopped, turn onto the destination at WP_PIVOT_RATE.

        Within 5° of the bearing to the destination the turn is done once WP_PIVOT_DELAY
        has passed; the leg then starts afresh from where the vehicle stands.
        """
        leg = self._leg
        assert leg is not None
        cfg = self.config
        bearing = math.atan2(leg.dest_e_m - pose.e_m, leg.dest_n_m - pose.n_m)
        error = _wrap(bearing - pose.yaw_rad)
        # WP_PIVOT_RATE 0 is no limit but the frame's own, as in ArduPilot.
        rate = cfg.pivot_rate_radps if cfg.pivot_rate_radps > 0.0 else math.inf
        w = max(-rate, min(rate, cfg.gain_per_s * error))
        # As ArduPilot: the delay starts the first time within 5° and runs on; a heading
        # pushed beyond the pivot angle again starts the turn over.
        if abs(error) > cfg.pivot_angle_rad:
            self._pivot_settled_s = None
        elif self._pivot_settled_s is None and abs(error) < PIVOT_ACCURACY_RAD:
            self._pivot_settled_s = 0.0
        elif self._pivot_settled_s is not None:
            self._pivot_settled_s += dt_s
        if self._pivot_settled_s is not None and self._pivot_settled_s >= cfg.pivot_delay_s:
            self._pivoting = False
            self._pivot_pending = False
            self._restart(leg, pose)
        v, w = self.model.saturate(0.0, w)
        return TrackerOutput(
            speed_mps=v,
            yaw_rate_radps=w,
            xtrack_m=xtrack,
            along_m=along,
            wp_dist_m=wp_dist,
            ref_n_m=ref_n,
            ref_e_m=ref_e,
            target_bearing_rad=bearing,
            leg_bearing_rad=self._leg_bearing,
            maneuvering=False,
        )

    def _restart(self, leg: Leg, pose: Pose2D) -> None:
        """The leg's path afresh from the look-ahead point's projection (after a pivot)."""
        h = self.config.lookahead_m
        hn = pose.n_m + h * math.cos(pose.yaw_rad) - leg.origin_n_m
        he = pose.e_m + h * math.sin(pose.yaw_rad) - leg.origin_e_m
        start = min(max(hn * self._ux + he * self._uy, 0.0), self._length_m)
        self._ref_speed_mps = 0.0
        self._build(leg, [], start - h)
        self._index = 0
        self._sigma_m = 0.0

    def _shape_command(
        self,
        pose: Pose2D,
        ref_n: float,
        ref_e: float,
        v: float,
        w: float,
        err: float,
        ref_speed: float,
    ) -> tuple[float, float, bool]:
        """Frame-specific shaping of the law's raw command (docs/architecture.md, the tracker)."""
        if not self._ackermann:
            return max(v, 0.0), w, False
        # Every cycle for an Ackermann frame: the frame's limits are kept attributes, and
        # min/max conditional expressions picking the builtins' operand.
        c, s = math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)
        dn, de = ref_n - pose.n_m, ref_e - pose.e_m
        fwd = c * dn + s * de
        lat = -s * dn + c * de
        radius = self._min_radius_m
        # Distance from the target to the centre of the turning circle on its side: inside
        # that circle, steering at full lock towards the target would orbit it.
        centre_dist = math.hypot(fwd, abs(lat) - radius)
        least = abs(self._ref_speed_mps)
        least = 0.2 if least < 0.2 else least
        turn_speed = self._turn_speed_mps
        turn_speed = least if least < turn_speed else turn_speed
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
            return v, -side * v * self._curvature_max_per_m, True
        if self._maneuver_dir > 0:
            return turn_speed, 0.0, True
        v = 0.0 if v < 0.0 else v
        # Keep rolling through a turn the frame cannot make at this speed, but let it
        # come to rest once the look-ahead point sits on the target.
        if abs(w) > self._curvature_max_per_m * v and err > 0.1 * radius + 0.05:
            v = turn_speed if turn_speed > v else v
        return v, w, False


def _wrap(angle: float) -> float:
    """An angle brought into [−π, π)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi
