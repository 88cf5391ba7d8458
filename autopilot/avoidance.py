"""Obstacle avoidance between the tracker's command and the mixer: memory, VFH+, back-out.

:class:`Avoidance` keeps the sonar echoes and the fence's exclusion zones as points in
the local frame, picks a free heading with VFH+, scales the speed by the clearance,
backs out when boxed in, and watches each sonar's health. It never chooses a leg or
skips a mission item. See docs/architecture.md (obstacle avoidance).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

from autopilot.fence import Fence
from autopilot.messages import RangeSample
from autopilot.parameters import ParameterStore, ParamSpec, ParamType, real_param
from autopilot.records import fast_init
from autopilot.sonar_ring import SonarMount, SonarRing
from autopilot.tracker import Pose2D
from autopilot.vehicle_model import Ackermann, VehicleModel

BINS = 72
BIN_RAD = 2.0 * math.pi / BINS
#: The memory's grid (m): one point per cell.
CELL_M = 0.2
#: Blocked bins are freed only this much (m) beyond the blocking distance.
HYSTERESIS_M = 0.3
#: A reading must see this much (m) past a remembered point to clear it.
SEE_THROUGH_M = 0.15
#: Only points this close to a cone's axis (fraction of its half-angle) are cleared.
SEE_THROUGH_CONE = 0.6
BACKUP_DISTANCE_M = 0.5
BACKUP_TIMEOUT_S = 3.0
SILENT_S = 1.0
#: Sonar health is judged at most this often (s).
HEALTH_PERIOD_S = 0.1
STUCK_S = 3.0
#: No-echo readings contradicting other sonars that make a sensor "stuck at no echo".
STUCK_CONTRADICTIONS = 5
#: Motion during a stuck reading that proves it stuck: metres rolled or radians turned.
STUCK_MOVE_M = 0.3
STUCK_TURN_RAD = math.radians(20.0)
#: An invalid reading keeps a sensor unhealthy this long (s).
INVALID_HOLD_S = 2.0
BLIND_SPEED_MPS = 0.3
#: Half-width (rad) of the sector an unhealthy sensor leaves unwatched, at least.
BLIND_SECTOR_RAD = math.radians(25.0)
HEADING_GAIN_PER_S = 2.0
#: VFH+ cost weights: goal, current heading, previous choice.
MU_GOAL, MU_HEADING, MU_PREVIOUS = 5.0, 2.0, 3.0
#: A detour hands back to the tracker when it aims within this of the heading.
REJOIN_RAD = math.radians(45.0)
#: Bug2 escape: a detour gaining less than PROGRESS_M along the leg for STALL_S follows
#: the boundary until back within REJOIN_XTRACK_M of the leg's line, farther along.
PROGRESS_M = 0.5
STALL_S = 20.0
REJOIN_XTRACK_M = 0.5
FOLLOW_TIMEOUT_S = 120.0
#: Least yaw rate of a pivot in place.
MIN_PIVOT_RADPS = 0.6
#: Fence boundaries are sampled this finely (m) within the look-ahead.
FENCE_STEP_M = 0.2


#: Unit vectors (north, east) of each bin's direction.
_COS = tuple(math.cos(k * BIN_RAD) for k in range(BINS))
_SIN = tuple(math.sin(k * BIN_RAD) for k in range(BINS))

#: Circular distance, in bins, of a bin difference taken modulo BINS.
_HALF = BINS // 2
_CIRCULAR = tuple(min(k, BINS - k) for k in range(BINS))

#: An obstacle point relative to the vehicle: north, east, distance (m), bearing (rad),
#: and the radius (m) it is enlarged by.
Obstacle = tuple[float, float, float, float, float]


class AvoidState(StrEnum):
    CLEAR = "clear"
    STEERING = "steering"
    BACKING = "backing"
    HOLDING = "holding"


#: AvoidState.CLEAR, tested every cycle: an enum member read through its class costs
#: several times a module global in Python 3.11.
_CLEAR = AvoidState.CLEAR


#: Obstacle avoidance (AVOID_* and OA_* as ArduPilot Rover where the meanings match).
#: It acts only on a vehicle built with a sonar ring: without one, nothing changes.
AVOID_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec(
        name="AVOID_ENABLE",
        type=ParamType.INT8,
        default=3,
        units="",
        min=0,
        max=3,
        description=(
            "What avoidance steers around (bitmask): 1 fence exclusion zones, 2 the sonars' "
            "echoes. Needs OA_TYPE 1 and a sonar ring."
        ),
        values=((0, "nothing"), (1, "fence"), (2, "sonars"), (3, "fence and sonars")),
    ),
    real_param(
        "AVOID_MARGIN",
        0.3,
        "m",
        0.0,
        2.0,
        "Clearance kept from obstacles beyond the body's half-width and bumper.",
    ),
    real_param("AVOID_BACKUP_SPD", 0.5, "m/s", 0.1, 2.0, "Speed of backing out when boxed in."),
    ParamSpec(
        name="OA_TYPE",
        type=ParamType.INT8,
        default=1,
        units="",
        min=0,
        max=1,
        description=(
            "Path around obstacles: off (the tracker's command goes to the mixer unchanged), "
            "or a VFH+ choice of heading with speed scaled by clearance."
        ),
        values=((0, "disabled"), (1, "VFH+")),
    ),
    real_param(
        "OA_LOOKAHEAD",
        1.5,
        "m",
        0.5,
        10.0,
        "A direction with an obstacle nearer than this is blocked; full speed beyond it.",
    ),
    ParamSpec(
        name="OA_DB_EXPIRE",
        type=ParamType.INT8,
        default=3,
        units="s",
        min=1,
        max=127,
        description="How long an echo is remembered (unless a later reading sees through it).",
    ),
    ParamSpec(
        name="OA_DB_SIZE",
        type=ParamType.INT16,
        default=100,
        units="",
        min=10,
        max=1000,
        description="Most obstacle points remembered; the oldest are dropped first.",
    ),
)


@dataclass(frozen=True, slots=True, kw_only=True)
class AvoidanceConfig:
    """Tuning (normally from the parameter table: AVOID_*, OA_*).

    Attributes
    ----------
    margin_m : float
        AVOID_MARGIN: clearance kept beyond the body's half-width and bumper.
    lookahead_m : float
        OA_LOOKAHEAD: a direction is blocked by an obstacle nearer than this.
    expire_s : float
        OA_DB_EXPIRE: how long an echo is remembered.
    memory_size : int
        OA_DB_SIZE: most points remembered (the oldest go first).
    backup_speed_mps : float
        AVOID_BACKUP_SPD: speed of backing out.
    use_fence : bool
        AVOID_ENABLE bit 1: fence exclusion zones are obstacles.
    use_sonar : bool
        AVOID_ENABLE bit 2: the sonars' echoes are obstacles.
    fence_margin_m : float
        Extra clearance kept from fence zones (the fence's own breach margin).
    """

    margin_m: float = 0.3
    lookahead_m: float = 1.5
    expire_s: float = 3.0
    memory_size: int = 100
    backup_speed_mps: float = 0.5
    use_fence: bool = True
    use_sonar: bool = True
    fence_margin_m: float = 0.0

    @classmethod
    def from_params(cls, store: ParameterStore) -> AvoidanceConfig:
        """AVOID_* and OA_* from ``store``; the fence's margin while FENCE_ENABLE is set."""
        enable = int(store["AVOID_ENABLE"])
        return cls(
            margin_m=store["AVOID_MARGIN"],
            lookahead_m=store["OA_LOOKAHEAD"],
            expire_s=store["OA_DB_EXPIRE"],
            memory_size=int(store["OA_DB_SIZE"]),
            backup_speed_mps=store["AVOID_BACKUP_SPD"],
            use_fence=bool(enable & 1),
            use_sonar=bool(enable & 2),
            fence_margin_m=store["FENCE_MARGIN"] if store["FENCE_ENABLE"] else 0.0,
        )


@fast_init
@dataclass(frozen=True, slots=True, kw_only=True)
class SonarHealth:
    ok: bool
    reason: str = ""


_HEALTHY = SonarHealth(ok=True)


@fast_init
@dataclass(frozen=True, slots=True, kw_only=True)
class AvoidanceOutput:
    speed_mps: float
    yaw_rate_radps: float
    state: AvoidState
    heading_rad: float | None
    clearance_m: float


_OK = SonarHealth(ok=True)


class _SensorWatch:
    __slots__ = (
        "contra_count",
        "contra_first_s",
        "contra_last_s",
        "health",
        "invalid_s",
        "last_s",
        "since_pose",
        "since_s",
        "value",
    )

    def __init__(self) -> None:
        #: No-echo readings that contradicted another sonar's points, since its last echo.
        self.contra_count = 0
        self.contra_first_s = 0.0
        self.contra_last_s = 0.0
        self.last_s: float | None = None
        self.value: float | None = None
        self.since_s = 0.0
        self.since_pose: Pose2D | None = None
        self.invalid_s: float | None = None
        self.health = _OK


def _bin_of(a: float) -> int:
    return round(a / BIN_RAD) % BINS


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class Avoidance:
    """Obstacle memory, VFH+ heading choice and sonar health for one vehicle."""

    def __init__(
        self, ring: SonarRing, model: VehicleModel, config: AvoidanceConfig | None = None
    ) -> None:
        self.ring = ring
        self.model = model
        self.config = config or AvoidanceConfig()
        offset = 0.5 * model.wheelbase_m if isinstance(model, Ackermann) else 0.0
        self.half_width_m = 0.5 * model.width_m
        self.front_m = offset + 0.5 * model.length_m
        self.rear_m = 0.5 * model.length_m - offset
        self.sweep_m = math.hypot(max(self.front_m, self.rear_m), self.half_width_m)
        self.min_turn_radius_m = model.min_turn_radius_m
        #: Grid cell -> (north, east, time, sensor id) of the remembered echo.
        self._points: dict[tuple[int, int], tuple[float, float, float, int]] = {}
        self._blocked = [False] * BINS
        #: No bin of _blocked is set (kept, so that an idle cycle need not scan them).
        self._none_blocked = True
        self._previous_rad: float | None = None
        self._state = AvoidState.CLEAR
        self._backup_from: tuple[float, float] | None = None
        self._backup_s = 0.0
        self._watch = {m.sensor_id: _SensorWatch() for m in ring.mounts}
        self._first_range_s: float | None = None
        self._checked_s: float | None = None
        #: Boundary following (Bug2 escape): +1 obstacle kept on the right, -1 left, 0 off.
        self._follow = 0
        self._follow_s = 0.0
        self._follow_from_m = 0.0
        self._best_along_m = -math.inf
        self._progress_s: float | None = None
        self._detour_s: float | None = None
        self._goal_rad = 0.0
        self._changes: list[tuple[int, SonarHealth]] = []
        #: Every sonar's health is ok (as of the last check_health): kept, not recomputed.
        self._every_sonar_ok = True
        #: Readings dropped: unknown sensor, or not a number.
        self.rejected = 0
        self.fence: Fence | None = None

    # -- memory ------------------------------------------------------------------

    @property
    def state(self) -> AvoidState:
        return self._state

    def points(self, now: float) -> list[tuple[float, float]]:
        """The remembered obstacle points (north, east) still alive at ``now``."""
        expire = self.config.expire_s
        return [(n, e) for n, e, t, _ in self._points.values() if now - t <= expire]

    def clear(self) -> None:
        """Forget the obstacles and the current manoeuvre (sonar health is kept)."""
        self._points.clear()
        self.reset()

    def reset(self) -> None:
        """End the current manoeuvre (a new mode or leg); the obstacles are remembered."""
        self._blocked = [False] * BINS
        self._none_blocked = True
        self._previous_rad = None
        self._state = AvoidState.CLEAR
        self._backup_from = None

    def handle_range(self, sample: RangeSample, pose: Pose2D | None) -> None:
        """One reading, placed with ``pose``: remember its echo, clear what it sees through.

        Without a pose (no position estimate) the reading only counts for the health.
        """
        sensor_id = sample.sensor_id
        # _watch has an entry for exactly the ring's sensors (made from its mounts, and the
        # ring is frozen): a known sensor has a mount, looked up only once it is needed.
        watch = self._watch.get(sensor_id)
        t = sample.time_s
        if watch is None or not math.isfinite(t):
            self.rejected += 1
            return
        if self._first_range_s is None:
            self._first_range_s = t
        last = watch.last_s
        watch.last_s = t if last is None or t > last else last  # max(last, t)
        d = sample.distance_m
        if not math.isfinite(d) or d < 0.0:
            self.rejected += 1
            watch.invalid_s = t
            watch.value = None
            return
        if sample.echo:
            if watch.value != d or watch.since_pose is None:
                watch.value, watch.since_s, watch.since_pose = d, t, pose
            watch.contra_count = 0
        else:
            watch.value = None
        if not sample.echo and not self._points:
            return  # nothing to see through, and nothing to remember
        if pose is None or not watch.health.ok or not self.config.use_sonar:
            return
        mount = self.ring.mount(sensor_id)
        assert mount is not None  # (see above)
        c, s = math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)
        sn = pose.n_m + mount.forward_m * c - mount.right_m * s
        se = pose.e_m + mount.forward_m * s + mount.right_m * c
        axis = pose.yaw_rad + mount.yaw_rad
        reach = min(d, mount.max_m) if sample.echo else mount.max_m
        if self._see_through(mount, sn, se, axis, reach, sample.echo) and not sample.echo:
            # No echo from where another sonar saw something: once is a grazing surface,
            # again and again for STUCK_S is a sensor stuck at "nothing".
            if watch.contra_count == 0 or t - watch.contra_last_s > STUCK_S:
                watch.contra_count, watch.contra_first_s = 0, t
            watch.contra_count += 1
            watch.contra_last_s = t
        if sample.echo and d <= mount.max_m:
            n = sn + d * math.cos(axis)
            e = se + d * math.sin(axis)
            key = (round(n / CELL_M), round(e / CELL_M))
            self._points.pop(key, None)
            self._points[key] = (n, e, t, sample.sensor_id)
            while len(self._points) > self.config.memory_size:
                del self._points[next(iter(self._points))]

    def _see_through(
        self, mount: SonarMount, sn: float, se: float, axis: float, reach: float, echo: bool
    ) -> bool:
        """Clear the points a reading sees past; whether a no-echo contradicts another's.

        An echo farther than a point clears it (the sensor reports the nearest echo). No
        echo at all clears only the sensor's own earlier echoes: a surface another sonar
        saw may just be at grazing incidence to this one, and is kept.
        """
        half = SEE_THROUGH_CONE * 0.5 * mount.cone_rad
        limit = reach - SEE_THROUGH_M
        if limit <= 0.0 or not self._points:
            return False
        ca, sa = math.cos(axis), math.sin(axis)
        tan_half = math.tan(half)
        own = mount.sensor_id
        near = 0.7 * mount.max_m
        gone = []
        contradicted = False
        for key, (n, e, _, sid) in self._points.items():
            dn, de = n - sn, e - se
            along = dn * ca + de * sa
            if 0.0 < along < limit and abs(-dn * sa + de * ca) < along * tan_half:
                if echo or sid == own:
                    gone.append(key)
                elif along < near:
                    contradicted = True
        for key in gone:
            del self._points[key]
        return contradicted

    # -- sonar health -------------------------------------------------------------

    def check_health(self, now: float, pose: Pose2D, link_since_s: float | None = None) -> None:
        """Re-judge every sensor at ``now``; changes are queued for :meth:`take_health_changes`.

        Silence counts from the first reading of any sonar, or from ``link_since_s`` (when
        the board started talking) if none has come yet: a ring that never reports is
        silent too.
        """
        if not self.health_due(now):
            return
        self._checked_s = now
        first = self._first_range_s if self._first_range_s is not None else link_since_s
        for sensor_id, w in self._watch.items():
            reason = ""
            if w.invalid_s is not None and now - w.invalid_s <= INVALID_HOLD_S:
                reason = "invalid reading"
            elif first is not None and now - (w.last_s if w.last_s is not None else first) > (
                SILENT_S
            ):
                reason = "no reading"
            elif w.contra_count >= STUCK_CONTRADICTIONS and (
                w.contra_last_s - w.contra_first_s > STUCK_S
            ):
                reason = "stuck at no echo"
            elif w.value is not None and w.since_pose is not None and now - w.since_s > STUCK_S:
                p = w.since_pose
                moved = math.hypot(pose.n_m - p.n_m, pose.e_m - p.e_m) > STUCK_MOVE_M
                turned = abs(_wrap(pose.yaw_rad - p.yaw_rad)) > STUCK_TURN_RAD
                if moved or turned:
                    reason = f"stuck at {w.value:.2f} m"
            health = SonarHealth(ok=False, reason=reason) if reason else _HEALTHY
            if health.ok != w.health.ok:
                self._changes.append((sensor_id, health))
            w.health = health
        self._every_sonar_ok = all(w.health.ok for w in self._watch.values())

    def health_due(self, now: float) -> bool:
        """Whether :meth:`check_health` would judge anything at ``now`` (it runs at 1/period)."""
        checked = self._checked_s
        return checked is None or not 0.0 <= now - checked < HEALTH_PERIOD_S - 1e-6

    @property
    def health(self) -> dict[int, SonarHealth]:
        """Per sensor id: ok, or why not (as of the last :meth:`check_health`)."""
        return {sensor_id: w.health for sensor_id, w in self._watch.items()}

    def take_health_changes(self) -> list[tuple[int, SonarHealth]]:
        changes, self._changes = self._changes, []
        return changes

    # -- the histogram ------------------------------------------------------------

    def _obstacles(self, now: float, pose: Pose2D) -> list[Obstacle]:
        """Nearby obstacles relative to the vehicle, expiring old echoes."""
        cfg = self.config
        radius = self.half_width_m + cfg.margin_m
        # Farther points can neither block a bin nor slow the vehicle.
        horizon = max(cfg.lookahead_m + HYSTERESIS_M, cfg.lookahead_m + self.front_m) + radius
        pn, pe = pose.n_m, pose.e_m
        out: list[Obstacle] = []
        expired = []
        oldest = now - cfg.expire_s
        for key, (n, e, t, _) in self._points.items():
            if t < oldest:
                expired.append(key)
                continue
            dn, de = n - pn, e - pe
            if -horizon < dn < horizon and -horizon < de < horizon:
                d = math.sqrt(dn * dn + de * de)
                if d < horizon:
                    out.append((dn, de, d, math.atan2(de, dn), radius))
        for key in expired:
            del self._points[key]
        fence = self.fence
        if cfg.use_fence and fence is not None:
            fence_radius = max(radius, cfg.fence_margin_m + 0.3)
            for n, e in _fence_points(fence, pn, pe, horizon):
                dn, de = n - pn, e - pe
                out.append((dn, de, math.hypot(dn, de), math.atan2(de, dn), fence_radius))
        return out

    def histogram(self, obstacles: list[Obstacle]) -> list[float]:
        """Per bin (bin k points at k·5° from north): distance to the first enlarged obstacle."""
        hit = [math.inf] * BINS
        cos_t, sin_t = _COS, _SIN
        # Nearest first: a bin already hit nearer than a point can reach is skipped.
        for dn, de, d, bearing, r in sorted(obstacles, key=lambda o: o[2] - o[4]):
            nearest = d - r
            # Inside the enlarged obstacle, the whole half-plane towards it is shut.
            inside = d <= r
            gamma = 0.5 * math.pi if inside else math.asin(r / d)
            k0 = math.floor((bearing - gamma) / BIN_RAD)
            k1 = math.ceil((bearing + gamma) / BIN_RAD)
            r2 = r * r
            for k in range(k0, k1 + 1):
                i = k % BINS
                if hit[i] <= nearest:
                    continue
                c, s = cos_t[i], sin_t[i]
                lateral = de * c - dn * s
                l2 = lateral * lateral
                if l2 > r2 and not inside:
                    continue
                along = dn * c + de * s - math.sqrt(r2 - l2 if r2 > l2 else 0.0)
                if along < 0.0:
                    along = 0.0
                if along < hit[i]:
                    hit[i] = along
        return hit

    def _hit_bin(self, obstacles: list[Obstacle], i: int) -> float:
        """The histogram's value for bin ``i`` alone."""
        c, s = _COS[i], _SIN[i]
        best = math.inf
        for dn, de, d, _, r in obstacles:
            lateral = de * c - dn * s
            l2 = lateral * lateral
            r2 = r * r
            if l2 > r2 and d > r:
                continue
            along = dn * c + de * s
            if along <= 0.0 and d > r:
                continue
            along = max(0.0, along - math.sqrt(r2 - l2 if r2 > l2 else 0.0))
            if along < best:
                best = along
        return best

    def _mask(self, obstacles: list[Obstacle], yaw: float) -> tuple[float, float]:
        """Ackermann (VFH+): relative headings reachable, as (left limit ≤ 0, right limit ≥ 0)."""
        right, left = math.pi, -math.pi
        rt = self.min_turn_radius_m
        if rt <= 0.0:
            return left, right
        c, s = math.cos(yaw), math.sin(yaw)
        for dn, de, _, _, r in obstacles:
            fwd = dn * c + de * s
            lat = de * c - dn * s
            reach = (rt + r) * (rt + r)
            if lat >= 0.0 and fwd * fwd + (lat - rt) ** 2 < reach:
                right = min(right, math.atan2(lat, fwd))
            elif lat < 0.0 and fwd * fwd + (lat + rt) ** 2 < reach:
                left = max(left, math.atan2(lat, fwd))
        return left, right

    def _corridor(self, obstacles: list[Obstacle], heading: float, reverse: bool) -> float:
        """Free distance of the body's corridor along ``heading`` (backwards if ``reverse``)."""
        lead = self.rear_m if reverse else self.front_m
        c, s = math.cos(heading), math.sin(heading)
        if reverse:
            c, s = -c, -s
        best = math.inf
        for dn, de, _, _, r in obstacles:
            along = dn * c + de * s
            if along > 0.0 and abs(de * c - dn * s) < r and along - lead < best:
                best = along - lead
        return best

    # -- the command --------------------------------------------------------------

    @property
    def idle(self) -> bool:
        """Nothing to avoid and nothing to watch out for: the tracker's command stands.

        No echo remembered, no fence to keep off, no manoeuvre under way and every sonar
        healthy. Checked first every cycle, so that open ground costs almost nothing;
        :meth:`note_progress` keeps the progress watch current meanwhile.
        """
        return (
            not self._points
            and (self.fence is None or not self.config.use_fence)
            and self._state is _CLEAR
            and self._follow == 0
            and self._every_sonar_ok
        )

    def note_progress(self, now: float, progress: tuple[float, float, float]) -> None:
        """While :attr:`idle`: what :meth:`update` would have done with nothing in view."""
        if self._state is _CLEAR and self._follow == 0 and self._detour_s is None:
            # Every idle cycle, after no detour on this leg: of _watch_progress only the
            # progress record can change (written out here, the same test and update).
            along = progress[0]
            if self._progress_s is None or along > self._best_along_m + PROGRESS_M:
                self._best_along_m = max(self._best_along_m, along)
                self._progress_s = now
        else:
            self._watch_progress(now, progress)
        if not self._none_blocked:
            if any(self._blocked):
                self._blocked = [False] * BINS
            self._none_blocked = True

    def _all_healthy(self) -> bool:
        return self._every_sonar_ok

    def update(
        self,
        now: float,
        pose: Pose2D,
        speed_mps: float,
        yaw_rate_radps: float,
        aim_rad: float,
        goal_rad: float,
        cruise_mps: float | None = None,
        progress: tuple[float, float, float] | None = None,
    ) -> AvoidanceOutput:
        """The command to drive: the tracker's (``speed_mps``, ``yaw_rate_radps``) or a detour.

        ``aim_rad`` is the bearing the tracker steers for (its reference point),
        ``goal_rad`` that of the point ahead on the leg the detour heads for, and
        ``cruise_mps`` the leg's speed (a detour's top speed; the tracker's speed if
        not given, which is low while its reference waits for the vehicle). ``progress``
        is (along-track, cross-track, distance to go) on the leg, in metres: with it, a
        detour that makes no headway for :data:`STALL_S` follows the obstacle's boundary
        instead (see :meth:`_watch_progress`).
        """
        cfg = self.config
        self._none_blocked = False  # whatever follows may block a bin
        if progress is not None:
            self._watch_progress(now, progress)
        obstacles = self._obstacles(now, pose)
        yaw = pose.yaw_rad
        blind = self._blind_limit(yaw)
        if not obstacles and self._state != AvoidState.BACKING:
            self._state = AvoidState.CLEAR
            self._blocked = [False] * BINS
            v = min(speed_mps, blind)
            return AvoidanceOutput(
                speed_mps=v,
                yaw_rate_radps=yaw_rate_radps * (v / speed_mps if speed_mps > 0.0 else 1.0),
                state=self._state,
                heading_rad=None,
                clearance_m=math.inf,
            )
        block = cfg.lookahead_m
        blocked = self._blocked
        ahead = self._corridor(obstacles, yaw, reverse=False)
        stop = cfg.margin_m
        scale = min(1.0, max(0.0, (ahead - stop) / max(cfg.lookahead_m - stop, 1e-6)))

        if self._state == AvoidState.BACKING:
            backed = self._backing(now, pose, obstacles)
            if backed is not None:
                return backed

        top = min(abs(speed_mps), self.model.speed_max_mps)
        yaw_bin, aim_bin = _bin_of(yaw), _bin_of(aim_rad)
        if self._follow != 0:
            free = False
            hit = self.histogram(obstacles)
            blocked = [h < block for h in hit]
            self._blocked = blocked
        elif self._state == AvoidState.CLEAR and scale > 0.0:
            # The cheap test first: only the two directions the tracker's command uses.
            free = True
            for i in (yaw_bin, aim_bin):
                blocked[i] = self._hit_bin(obstacles, i) < (
                    block + HYSTERESIS_M if blocked[i] else block
                )
                free = free and not blocked[i]
        else:
            hit = self.histogram(obstacles)
            freed = block + HYSTERESIS_M
            blocked = [h < (freed if b else block) for h, b in zip(hit, blocked, strict=True)]
            self._blocked = blocked
            # A detour ends once the way to the goal is open and the tracker would not
            # swing the vehicle round (towards an obstacle it has just turned away from).
            free = (
                not blocked[yaw_bin]
                and not blocked[aim_bin]
                and not blocked[_bin_of(goal_rad)]
                and abs(_wrap(aim_rad - yaw)) < REJOIN_RAD
                and scale > 0.0
            )
        if free:
            self._state = AvoidState.CLEAR
            self._previous_rad = None
            v = min(speed_mps, max(top * scale, 0.1), blind)
            factor = v / speed_mps if speed_mps > 0.0 else 1.0
            return AvoidanceOutput(
                speed_mps=v,
                yaw_rate_radps=yaw_rate_radps * factor,
                state=self._state,
                heading_rad=None,
                clearance_m=ahead,
            )

        if self._state == AvoidState.CLEAR and self._follow == 0:
            # Leaving the cheap test: the full histogram decides from here on.
            hit = self.histogram(obstacles)
            blocked = [h < block for h in hit]
            self._blocked = blocked
        left, right = self._mask(obstacles, yaw)
        goal_bin = _bin_of(goal_rad)
        self._goal_rad = goal_rad
        previous = yaw_bin if self._previous_rad is None else _bin_of(self._previous_rad)
        mu_previous = 0.0 if self._previous_rad is None else MU_PREVIOUS
        # Reachable relative headings, in bins (Ackermann's mask; all for a pivoting frame).
        lo, hi = math.ceil(left / BIN_RAD - 1e-9), math.floor(right / BIN_RAD + 1e-9)
        dist = _CIRCULAR
        # A heading needs free neighbours too: steering onto a valley's very edge would
        # graze the obstacle that bounds it.
        free_bins = [
            i
            for i in range(BINS)
            if not (blocked[i] or blocked[i - 1] or blocked[(i + 1) % BINS])
            and lo <= (i - yaw_bin + _HALF) % BINS - _HALF <= hi
        ]
        follow = self._follow
        if follow != 0:
            # Boundary following: the free heading nearest the obstacle's side, scanning
            # from abeam on that side towards the other.
            quarter = BINS // 4
            costs = [
                (float((follow * (follow * quarter - (i - yaw_bin))) % BINS), i) for i in free_bins
            ]
        else:
            costs = [
                (
                    MU_GOAL * dist[(i - goal_bin) % BINS]
                    + MU_HEADING * dist[(i - yaw_bin) % BINS]
                    + mu_previous * dist[(i - previous) % BINS],
                    i,
                )
                for i in free_bins
            ]
        best: float | None = min(costs)[1] * BIN_RAD if costs else None
        error = 0.0 if best is None else _wrap(best - yaw)
        can_pivot = not isinstance(self.model, Ackermann) and (
            min(o[2] for o in obstacles) > self.sweep_m + 0.05
        )
        leg_speed = top if cruise_mps is None else min(abs(cruise_mps), self.model.speed_max_mps)
        cruise = max(leg_speed, BLIND_SPEED_MPS)
        if best is None or (ahead <= stop and not can_pivot):
            return self._start_backing(now, pose, obstacles, ahead)
        self._previous_rad = best
        self._state = AvoidState.STEERING
        w_max = self.model.turn_rate_max_radps
        w = max(-w_max, min(w_max, HEADING_GAIN_PER_S * error))
        corridor = self._corridor(obstacles, best, reverse=False)
        v = cruise * scale * max(0.0, math.cos(error))
        v = min(v, cruise * min(1.0, max(0.0, (corridor - stop) / max(block - stop, 1e-6))))
        if isinstance(self.model, Ackermann):
            # A car turns only while rolling: keep a crawl while the bumper has room.
            v = max(v, 0.2) if ahead > stop else 0.0
            if v == 0.0:
                return self._start_backing(now, pose, obstacles, ahead)
        elif abs(error) > math.radians(60.0) or ahead <= stop:
            # Pivot, briskly enough to come clear of the obstacle before the nose.
            v = 0.0
            w = math.copysign(max(abs(w), MIN_PIVOT_RADPS), error)
        v = min(v, blind)
        return AvoidanceOutput(
            speed_mps=v, yaw_rate_radps=w, state=self._state, heading_rad=best, clearance_m=ahead
        )

    def _watch_progress(self, now: float, progress: tuple[float, float, float]) -> None:
        """Bug2's escape from a pocket that a local choice of heading keeps driving into.

        A detour (the avoidance not clear within the last :data:`STALL_S`) that gains no
        ground along the leg for :data:`STALL_S` switches to following the obstacle's
        boundary, keeping it on the side it was being passed on, until the vehicle is
        back on the leg's line farther along than it ever was.
        """
        along, xtrack, to_go = progress
        if self._progress_s is None or along > self._best_along_m + PROGRESS_M:
            self._best_along_m = max(self._best_along_m, along)
            self._progress_s = now
        if self._state is not _CLEAR:
            self._detour_s = now
        if self._follow != 0:
            if (along > self._follow_from_m + PROGRESS_M and abs(xtrack) < REJOIN_XTRACK_M) or (
                now - self._follow_s > FOLLOW_TIMEOUT_S
            ):
                self._follow = 0
                self._progress_s = now
            return
        recent = self._detour_s is not None and now - self._detour_s < STALL_S
        if recent and now - self._progress_s > STALL_S and to_go > PROGRESS_M:
            previous = self._previous_rad
            # Keep the obstacle on the side it was being passed on: a detour heading right
            # of the goal has it on the left.
            right_of_goal = previous is not None and _wrap(previous - self._goal_rad) > 0.0
            self._follow = -1 if right_of_goal else 1
            self._follow_s = now
            self._follow_from_m = self._best_along_m

    def new_leg(self) -> None:
        """A new leg: progress along it starts from nothing."""
        self._best_along_m = -math.inf
        self._progress_s = None
        self._detour_s = None
        self._follow = 0

    def _blind_limit(self, yaw: float) -> float:
        """Speed allowed towards a sector an unhealthy sonar no longer watches."""
        for mount in self.ring.mounts:
            if self._watch[mount.sensor_id].health.ok:
                continue
            half = max(BLIND_SECTOR_RAD, 0.5 * mount.cone_rad)
            if abs(_wrap(mount.yaw_rad)) <= half + 1e-9:
                return BLIND_SPEED_MPS
        return math.inf

    def _start_backing(
        self,
        now: float,
        pose: Pose2D,
        obstacles: list[Obstacle],
        ahead: float,
    ) -> AvoidanceOutput:
        self._state = AvoidState.BACKING
        self._backup_from = (pose.n_m, pose.e_m)
        self._backup_s = now
        self._previous_rad = None
        out = self._backing(now, pose, obstacles)
        if out is None:  # pragma: no cover - a backing just started never ends at once
            return AvoidanceOutput(
                speed_mps=0.0,
                yaw_rate_radps=0.0,
                state=AvoidState.HOLDING,
                heading_rad=None,
                clearance_m=ahead,
            )
        return out

    def _backing(
        self, now: float, pose: Pose2D, obstacles: list[Obstacle]
    ) -> AvoidanceOutput | None:
        """Back straight out; ``None`` once far enough (choose again), a hold if shut behind."""
        start = self._backup_from or (pose.n_m, pose.e_m)
        done = (
            math.hypot(pose.n_m - start[0], pose.e_m - start[1]) >= BACKUP_DISTANCE_M
            or now - self._backup_s > BACKUP_TIMEOUT_S
        )
        if done:
            self._state = AvoidState.STEERING
            self._backup_from = None
            return None
        behind = self._corridor(obstacles, pose.yaw_rad, reverse=True)
        if behind <= self.config.margin_m:
            self._state = AvoidState.HOLDING
            return AvoidanceOutput(
                speed_mps=0.0,
                yaw_rate_radps=0.0,
                state=self._state,
                heading_rad=None,
                clearance_m=behind,
            )
        self._state = AvoidState.BACKING
        return AvoidanceOutput(
            speed_mps=-self.config.backup_speed_mps,
            yaw_rate_radps=0.0,
            state=self._state,
            heading_rad=None,
            clearance_m=behind,
        )


def _fence_points(
    fence: Fence, n_m: float, e_m: float, horizon_m: float
) -> list[tuple[float, float]]:
    """Points on the exclusion zones' boundaries within ``horizon_m`` of (n_m, e_m)."""
    out: list[tuple[float, float]] = []
    for circle in fence.exclusion_circles:
        dn, de = n_m - circle.center_n_m, e_m - circle.center_e_m
        dist = math.hypot(dn, de)
        if dist - circle.radius_m > horizon_m:
            continue
        # The arc within the horizon, sampled every FENCE_STEP_M around the nearest point.
        base = math.atan2(de, dn)
        span = min(math.pi, horizon_m / max(circle.radius_m, 1e-6))
        steps = max(1, min(64, int(span * circle.radius_m / FENCE_STEP_M)))
        for k in range(-steps, steps + 1):
            a = base + span * k / steps
            pn = circle.center_n_m + circle.radius_m * math.cos(a)
            pe = circle.center_e_m + circle.radius_m * math.sin(a)
            if math.hypot(pn - n_m, pe - e_m) <= horizon_m:
                out.append((pn, pe))
        if dist < circle.radius_m:
            out.append((n_m, e_m))  # inside: the obstacle is everywhere
    for polygon in fence.exclusion_polygons:
        verts = polygon.vertices_ne_m
        for i in range(len(verts)):
            (an, ae), (bn, be) = verts[i - 1], verts[i]
            length = math.hypot(bn - an, be - ae)
            if length <= 0.0:
                continue
            un, ue = (bn - an) / length, (be - ae) / length
            t0 = (n_m - an) * un + (e_m - ae) * ue
            lateral = abs(-(n_m - an) * ue + (e_m - ae) * un)
            if lateral > horizon_m:
                continue
            half = math.sqrt(horizon_m * horizon_m - lateral * lateral)
            lo, hi = max(0.0, t0 - half), min(length, t0 + half)
            t = lo
            while t <= hi:
                out.append((an + t * un, ae + t * ue))
                t += FENCE_STEP_M
    return out
