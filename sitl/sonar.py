"""The simulated sonar ring: HC-SR04-like ultrasonic rangers behind the board boundary.

:class:`SimulatedSonars` fires the ring of a :class:`SonarConfig` on its schedule and
reports the nearest echo in each cone (:func:`nearest_echo`), with noise, crosstalk and
faults; :func:`parse_sonar_table` reads a scenario's ``[sonar]`` table. Seeded, no
clock. The geometry, the schedule and the faults are in docs/architecture.md (the simulated
sonar ring) and the table in docs/scenarios.md.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

import numpy as np

from autopilot.messages import RangeSample
from autopilot.sonar_ring import (
    DEFAULT_MAX_M,
    SonarMount,
    SonarRing,
)
from autopilot.sonar_table import (
    RING_KEYS,
    SIMULATOR_KEYS,
    check_keys,
    default_mounted_ring,
    parse_ring_table,
    table_entry,
    table_number,
)
from autopilot.vehicle_model import VehicleModel
from sitl.noise import NormalStream
from sitl.physics import Truth
from sitl.world import ROUNDING_MARGIN_M, SET_ASIDE_M, World

#: Successive firings of one slot must be at least this far apart (the echo dies out).
MIN_SLOT_S = 0.060
DEFAULT_GRAZING_RAD = math.radians(65.0)
DEFAULT_SEPARATION_RAD = math.radians(90.0)
#: A receiver hears over a wider cone than its transmitter's beam (crosstalk only).
RECEIVE_CONE_RAD = math.radians(60.0)
_EPS = 1e-9


class FaultKind(StrEnum):
    STUCK_ZERO = "stuck_zero"
    STUCK_MAX = "stuck_max"
    SILENT = "silent"
    NAN = "nan"


@dataclass(frozen=True, slots=True, kw_only=True)
class SonarFault:
    """Sensor ``sensor_id`` misbehaves as ``kind`` from ``from_s`` (board time) on."""

    sensor_id: int
    kind: FaultKind
    from_s: float = 0.0


@dataclass(frozen=True, slots=True, kw_only=True)
class SonarConfig:
    """The ring and how it behaves (docs/architecture.md, the simulated sonar ring).

    ``noise_m`` None takes the sensor profile's ``sonar_noise_m``.
    """

    ring: SonarRing
    noise_m: float | None = None
    slot_s: float = MIN_SLOT_S
    group_separation_rad: float = DEFAULT_SEPARATION_RAD
    grazing_rad: float = DEFAULT_GRAZING_RAD
    crosstalk: bool = False
    faults: tuple[SonarFault, ...] = ()

    def __post_init__(self) -> None:
        if not self.ring.mounts:
            raise ValueError("a sonar ring needs at least one sonar")
        if not (math.isfinite(self.slot_s) and self.slot_s >= MIN_SLOT_S - _EPS):
            raise ValueError(f"slot_s must be at least {MIN_SLOT_S} s, got {self.slot_s}")
        if self.noise_m is not None and not (math.isfinite(self.noise_m) and self.noise_m >= 0):
            raise ValueError(f"noise_m must be finite and non-negative, got {self.noise_m}")
        if not (math.isfinite(self.group_separation_rad) and self.group_separation_rad >= 0.0):
            raise ValueError("group_separation_rad must be finite and non-negative")
        if not 0.0 < self.grazing_rad <= math.pi / 2:
            raise ValueError(f"grazing_rad must be in (0, 90] degrees, got {self.grazing_rad}")
        ids = {m.sensor_id for m in self.ring.mounts}
        for fault in self.faults:
            if fault.sensor_id not in ids:
                raise ValueError(f"fault on sonar {fault.sensor_id}, which the ring has not")
            if not math.isfinite(fault.from_s):
                raise ValueError("fault from_s must be finite")

    def schedule(self) -> tuple[tuple[int, ...], ...]:
        """The firing slots in order, each the ids of the sensors fired together."""
        slots: list[list[SonarMount]] = []
        for mount in self.ring.mounts:
            for slot in slots:
                if all(
                    _angle_between(mount.yaw_rad, other.yaw_rad) >= self.group_separation_rad - _EPS
                    for other in slot
                ):
                    slot.append(mount)
                    break
            else:
                slots.append([mount])
        return tuple(tuple(m.sensor_id for m in slot) for slot in slots)

    @property
    def cycle_s(self) -> float:
        """How often each sensor gives a new reading."""
        return len(self.schedule()) * self.slot_s


def _angle_between(a: float, b: float) -> float:
    return abs(math.remainder(a - b, math.tau))


# ---------------------------------------------------------------------------------------
# Geometry: the nearest reflecting point inside a cone.


@dataclass(frozen=True, slots=True)
class _Edge:
    """A polygon edge a->b with its outward unit normal."""

    ax: float
    ay: float
    bx: float
    by: float
    nx: float
    ny: float


@dataclass(frozen=True, slots=True)
class _Shape:
    cx: float
    cy: float
    radius_m: float
    edges: tuple[_Edge, ...]


def _shapes(world: World) -> tuple[_Shape, ...]:
    shapes = []
    for poly in world.polygons:
        pts = poly.points
        area2 = sum(
            pts[i][0] * pts[(i + 1) % len(pts)][1] - pts[(i + 1) % len(pts)][0] * pts[i][1]
            for i in range(len(pts))
        )
        # A positive signed area in (n, e) coordinates: counter-clockwise in those axes,
        # where the outward normal of a->b is (de, -dn); otherwise its opposite.
        sign = 1.0 if area2 > 0.0 else -1.0
        edges = []
        for (an, ae), (bn, be) in poly.edges():
            dn, de = bn - an, be - ae
            length = math.hypot(dn, de)
            if length == 0.0:
                continue
            edges.append(_Edge(an, ae, bn, be, sign * de / length, -sign * dn / length))
        shapes.append(_Shape(poly.centre[0], poly.centre[1], poly.radius_m, tuple(edges)))
    return tuple(shapes)


class _Beam:
    """A sensor's pose in the world (position, unit axis), placed anew for each firing,
    with what does not change between firings worked out once: half cone, range."""

    __slots__ = (
        "_fwd",
        "_mc",
        "_ms",
        "_right",
        "cos_graze",
        "cos_half",
        "max_m",
        "mount",
        "sin_half",
        "tan_half",
        "ux",
        "uy",
        "x",
        "y",
    )

    def __init__(self, mount: SonarMount, grazing_rad: float) -> None:
        half = 0.5 * mount.cone_rad
        self.mount = mount
        self._fwd, self._right = mount.forward_m, mount.right_m
        self._mc, self._ms = math.cos(mount.yaw_rad), math.sin(mount.yaw_rad)
        self.cos_half, self.sin_half, self.tan_half = math.cos(half), math.sin(half), math.tan(half)
        self.max_m = mount.max_m
        self.cos_graze = math.cos(grazing_rad)
        self.x = self.y = self.ux = self.uy = 0.0

    def place(self, n_m: float, e_m: float, c: float, s: float) -> None:
        """Put the sensor on a vehicle at (n_m, e_m) whose heading has cosine c, sine s."""
        self.x = n_m + self._fwd * c - self._right * s
        self.y = e_m + self._fwd * s + self._right * c
        self.ux = c * self._mc - s * self._ms
        self.uy = s * self._mc + c * self._ms


def nearest_echo(
    world: World, mount: SonarMount, n_m: float, e_m: float, yaw_rad: float, grazing_rad: float
) -> float | None:
    """The distance to the nearest reflecting obstacle point in ``mount``'s cone.

    The vehicle's reference point is at (``n_m``, ``e_m``) with heading ``yaw_rad``.
    None when nothing reflects within ``mount.max_m``.
    """
    beam = _Beam(mount, grazing_rad)
    beam.place(n_m, e_m, math.cos(yaw_rad), math.sin(yaw_rad))
    point = _nearest_point(beam, world.circles, _shapes(world))
    return None if point is None else point[0]


def _nearest_point(
    beam: _Beam, circles: Sequence[Any], shapes: Sequence[_Shape]
) -> tuple[float, float, float] | None:
    """(distance, n, e) of the nearest reflecting point, or None."""
    best = beam.max_m + _EPS
    found = False
    for circle in circles:
        d = _circle(beam, circle.n_m, circle.e_m, circle.radius_m, best)
        if d is not None and d < best:
            best, found = d, True
    for shape in shapes:
        if math.hypot(shape.cx - beam.x, shape.cy - beam.y) - shape.radius_m > best:
            continue
        for edge in shape.edges:
            d = _edge(beam, edge)
            if d is not None and d < best:
                best, found = d, True
    if not found:
        return None
    best = min(best, beam.max_m)
    return best, beam.x + best * beam.ux, beam.y + best * beam.uy


def _circle(beam: _Beam, cx: float, cy: float, r: float, limit: float) -> float | None:
    dx, dy = cx - beam.x, cy - beam.y
    dist = math.hypot(dx, dy)
    if dist - r > limit:
        return None
    if dist <= r:
        return 0.0  # the sensor is inside it
    along = dx * beam.ux + dy * beam.uy
    if along >= beam.cos_half * dist:
        return dist - r  # the point facing the sensor is in the cone; incidence <= half cone
    best: float | None = None
    for side in (1.0, -1.0):
        # An edge ray: the axis turned by +-half the cone.
        vx = beam.ux * beam.cos_half - side * beam.uy * beam.sin_half
        vy = beam.uy * beam.cos_half + side * beam.ux * beam.sin_half
        proj = dx * vx + dy * vy
        if proj <= 0.0:
            continue
        disc = r * r - (dist * dist - proj * proj)
        if disc < 0.0:
            continue
        t = proj - math.sqrt(disc)
        # Outward normal at the hit, and its angle to the sensor's axis.
        nx, ny = (beam.x + t * vx - cx) / r, (beam.y + t * vy - cy) / r
        if -(nx * beam.ux + ny * beam.uy) < beam.cos_graze:
            continue
        if best is None or t < best:
            best = t
    return best


def _edge(beam: _Beam, edge: _Edge) -> float | None:
    # Facing the sensor and not grazing: the normal within grazing of the reversed axis.
    if -(edge.nx * beam.ux + edge.ny * beam.uy) < beam.cos_graze:
        return None
    ux, uy = beam.ux, beam.uy
    # The edge in the sensor's axes: x along the axis, y to its right.
    ax0, ay0 = edge.ax - beam.x, edge.ay - beam.y
    bx0, by0 = edge.bx - beam.x, edge.by - beam.y
    ax, ay = ax0 * ux + ay0 * uy, -ax0 * uy + ay0 * ux
    bx, by = bx0 * ux + by0 * uy, -bx0 * uy + by0 * ux
    if ax <= 0.0 and bx <= 0.0:
        return None
    ex, ey = bx - ax, by - ay
    tan_half = beam.tan_half + _EPS
    denom = ex * ex + ey * ey
    t = 0.0 if denom == 0.0 else max(0.0, min(1.0, -(ax * ex + ay * ey) / denom))
    fx, fy = ax + t * ex, ay + t * ey
    if fx > 0.0 and abs(fy) <= fx * tan_half:
        return math.hypot(fx, fy)  # the segment's nearest point overall is in the cone
    best: float | None = None
    for px, py in ((ax, ay), (bx, by)):
        if px > 0.0 and abs(py) <= px * tan_half:
            d = math.hypot(px, py)
            if best is None or d < best:
                best = d
    for side in (1.0, -1.0):
        wx, wy = beam.cos_half, side * beam.sin_half
        cross_we = wx * ey - wy * ex
        if abs(cross_we) < 1e-15:
            continue
        s = (ax * wy - ay * wx) / cross_we
        if not 0.0 <= s <= 1.0:
            continue
        lam = (ax * ey - ay * ex) / cross_we
        if lam > 0.0 and (best is None or lam < best):
            best = lam
    return best


# ---------------------------------------------------------------------------------------
# The ring on the board.


class SimulatedSonars:
    """The ring's readings, due slot by slot, from the truth and the world."""

    def __init__(
        self,
        config: SonarConfig,
        world: World,
        rng: np.random.Generator,
        *,
        noise_m: float = 0.0,
    ) -> None:
        self.config = config
        self._circles = world.circles
        self._shapes = _shapes(world)
        #: The farthest any beam reaches from the vehicle's reference point.
        self._reach_m = max(
            (m.max_m + math.hypot(m.forward_m, m.right_m) for m in config.ring.mounts),
            default=0.0,
        )
        # The obstacles that some beam might reach from near (_ref_n, _ref_e): those sure
        # to stay beyond every beam's reach until the vehicle has moved SET_ASIDE_M (less a
        # rounding margin, as |Δn| + |Δe|) are set aside, as World.clearance_query does.
        self._near_circles: tuple[Any, ...] = ()
        self._near_shapes: tuple[_Shape, ...] = ()
        self._ref_n = self._ref_e = math.nan
        self._noise = NormalStream(rng)
        self._noise_m = config.noise_m if config.noise_m is not None else noise_m
        ring = config.ring
        self._slots = tuple(
            tuple(
                _Beam(m, config.grazing_rad) for sid in slot if (m := ring.mount(sid)) is not None
            )
            for slot in config.schedule()
        )
        self._faults = {f.sensor_id: f for f in sorted(config.faults, key=lambda f: f.from_s)}
        self._slot = 0
        self._next_s = 0.0
        #: Readings taken (faulty and silent ones excluded).
        self.firings = 0

    @property
    def next_due_s(self) -> float:
        return self._next_s

    def samples(self, truth: Truth) -> list[RangeSample]:
        """Every reading of the slots due at ``truth.time_s``, in firing order."""
        now = truth.time_s
        if now + _EPS < self._next_s:
            return []
        out: list[RangeSample] = []
        while now + _EPS >= self._next_s:
            self._fire(self._slots[self._slot], truth, out)
            self._slot = (self._slot + 1) % len(self._slots)
            self._next_s += self.config.slot_s
        return out

    def _fire(self, beams: tuple[_Beam, ...], truth: Truth, out: list[RangeSample]) -> None:
        cfg = self.config
        now = truth.time_s
        n, e, c, s = truth.n_m, truth.e_m, math.cos(truth.yaw_rad), math.sin(truth.yaw_rad)
        # Only what some beam could reach from here is worth a look (open ground: nothing).
        if not abs(n - self._ref_n) + abs(e - self._ref_e) <= SET_ASIDE_M - ROUNDING_MARGIN_M:
            self._set_aside(n, e)
        reach = self._reach_m
        circles = [
            k for k in self._near_circles if math.hypot(k.n_m - n, k.e_m - e) - k.radius_m <= reach
        ]
        shapes = [
            k for k in self._near_shapes if math.hypot(k.cx - n, k.cy - e) - k.radius_m <= reach
        ]
        points: list[tuple[float, float, float] | None]
        if circles or shapes:
            points = []
            for beam in beams:
                beam.place(n, e, c, s)
                points.append(_nearest_point(beam, circles, shapes))
        else:
            points = [None] * len(beams)
        for i, beam in enumerate(beams):
            mount = beam.mount
            fault = self._faults.get(mount.sensor_id)
            if fault is not None and now + _EPS >= fault.from_s:
                sample = _faulty(fault.kind, mount, now)
                if sample is not None:
                    out.append(sample)
                continue
            point = points[i]
            distance = None if point is None else point[0]
            if cfg.crosstalk and len(beams) > 1:
                distance = _with_crosstalk(beams, points, i, distance)
            self.firings += 1
            out.append(self._reading(mount, distance, now))

    def _set_aside(self, n: float, e: float) -> None:
        """Keep near the obstacles not sure to stay out of reach while near (n, e)."""
        far = self._reach_m + SET_ASIDE_M
        self._near_circles = tuple(
            k for k in self._circles if not math.hypot(k.n_m - n, k.e_m - e) - k.radius_m >= far
        )
        self._near_shapes = tuple(
            k for k in self._shapes if not math.hypot(k.cx - n, k.cy - e) - k.radius_m >= far
        )
        self._ref_n, self._ref_e = n, e

    def _reading(self, mount: SonarMount, distance: float | None, now: float) -> RangeSample:
        if distance is None:
            return RangeSample(
                time_s=now, sensor_id=mount.sensor_id, distance_m=mount.max_m, echo=False
            )
        measured = max(mount.min_m, distance + self._noise.normal(self._noise_m))
        if measured > mount.max_m:
            return RangeSample(
                time_s=now, sensor_id=mount.sensor_id, distance_m=mount.max_m, echo=False
            )
        return RangeSample(time_s=now, sensor_id=mount.sensor_id, distance_m=measured, echo=True)


def _with_crosstalk(
    beams: tuple[_Beam, ...],
    points: list[tuple[float, float, float] | None],
    i: int,
    own: float | None,
) -> float | None:
    me = beams[i]
    cos_receive = math.cos(0.5 * RECEIVE_CONE_RAD)
    best = own
    for j, point in enumerate(points):
        if j == i or point is None:
            continue
        d_out, pn, pe = point
        dx, dy = pn - me.x, pe - me.y
        back = math.hypot(dx, dy)
        if back == 0.0 or (dx * me.ux + dy * me.uy) < cos_receive * back:
            continue
        half_path = 0.5 * (d_out + back)
        if half_path <= me.max_m and (best is None or half_path < best):
            best = half_path
    return best


def _faulty(kind: FaultKind, mount: SonarMount, now: float) -> RangeSample | None:
    sid = mount.sensor_id
    if kind is FaultKind.SILENT:
        return None
    if kind is FaultKind.STUCK_ZERO:
        return RangeSample(time_s=now, sensor_id=sid, distance_m=0.0, echo=True)
    if kind is FaultKind.STUCK_MAX:
        return RangeSample(time_s=now, sensor_id=sid, distance_m=mount.max_m, echo=False)
    return RangeSample(time_s=now, sensor_id=sid, distance_m=math.nan, echo=True)


# ---------------------------------------------------------------------------------------
# The scenario's [sonar] table: the ring (autopilot.sonar_table) and how it behaves.

_KEYS = RING_KEYS | SIMULATOR_KEYS
_FAULT_KEYS = frozenset({"id", "kind", "from_s"})


def parse_sonar_table(table: Mapping[str, Any], model: VehicleModel, where: str) -> SonarConfig:
    """A :class:`SonarConfig` from a scenario's ``[sonar]`` table.

    ``where`` prefixes every error (e.g. ``"park.toml: [sonar]"``); a ``ValueError``
    names the offending key. The ring is :func:`~autopilot.sonar_table.parse_ring_table`'s.
    """
    check_keys(table, where, _KEYS)
    ring = parse_ring_table(table, model, where)
    noise_m: float | None = None
    if "noise_m" in table:
        noise_m = table_number(
            table, "noise_m", f"{where} noise_m", 0.0, lambda v: 0.0 <= v <= 1.0, "in [0, 1]"
        )
    crosstalk = table.get("crosstalk", False)
    if not isinstance(crosstalk, bool):
        raise ValueError(f"{where} crosstalk: must be true or false, got {crosstalk!r}")
    slot_ms = table_number(
        table,
        "slot_ms",
        f"{where} slot_ms",
        MIN_SLOT_S * 1000.0,
        lambda v: 60.0 <= v <= 1000.0,
        "in [60, 1000]",
    )
    separation = table_number(
        table,
        "group_separation_deg",
        f"{where} group_separation_deg",
        90.0,
        lambda v: 0.0 <= v <= 360.0,
        "in [0, 360]",
    )
    grazing = table_number(
        table, "grazing_deg", f"{where} grazing_deg", 65.0, lambda v: 0.0 < v <= 90.0, "in (0, 90]"
    )
    faults = _faults(table.get("faults", []), where, {m.sensor_id for m in ring.mounts})
    try:
        return SonarConfig(
            ring=ring,
            noise_m=noise_m,
            slot_s=slot_ms / 1000.0,
            group_separation_rad=math.radians(separation),
            grazing_rad=math.radians(grazing),
            crosstalk=crosstalk,
            faults=faults,
        )
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from None


def default_sonar(model: VehicleModel, max_m: float = DEFAULT_MAX_M) -> SonarConfig:
    """The default ring of the vehicle's footprint with the default behaviour."""
    return SonarConfig(ring=default_mounted_ring(model, max_m))


def _faults(raw: object, where: str, ids: set[int]) -> tuple[SonarFault, ...]:
    if not isinstance(raw, list):
        raise ValueError(f"{where} faults: must be a list of {{id, kind, from_s}} tables")
    kinds = ", ".join(k.value for k in FaultKind)
    faults = []
    seen: set[int] = set()
    for i, item in enumerate(raw):
        place = f"{where} faults[{i}]"
        entry = table_entry(item, place, _FAULT_KEYS, frozenset({"id", "kind"}))
        sid = entry["id"]
        if isinstance(sid, bool) or not isinstance(sid, int) or sid not in ids:
            raise ValueError(f"{place}.id: must be the id of a sonar of the ring, got {sid!r}")
        if sid in seen:
            raise ValueError(f"{place}.id: sonar {sid} already has a fault")
        seen.add(sid)
        kind = entry["kind"]
        if kind not in {k.value for k in FaultKind}:
            raise ValueError(f"{place}.kind: must be one of {kinds}, got {kind!r}")
        from_s = table_number(
            entry, "from_s", f"{place}.from_s", 0.0, lambda v: v >= 0.0, "non-negative"
        )
        faults.append(SonarFault(sensor_id=sid, kind=FaultKind(kind), from_s=from_s))
    return tuple(faults)
