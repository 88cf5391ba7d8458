"""The world: circle and polygon obstacles in the local NED frame, and collision checks.

Theory of operation
-------------------
Obstacles are fixed shapes in metres from home. The vehicle is a rectangle
(its footprint) at a pose. ``clearance`` is the smallest distance between the
footprint and any obstacle, zero or negative on contact (a circle's
penetration depth; 0 for any polygon overlap). Each obstacle keeps a bounding
circle so that distant ones cost one distance test per step.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

from autopilot.vehicle_model import Ackermann, VehicleModel

Point = tuple[float, float]


@dataclass(frozen=True, slots=True, kw_only=True)
class Circle:
    n_m: float
    e_m: float
    radius_m: float

    def __post_init__(self) -> None:
        for v in (self.n_m, self.e_m, self.radius_m):
            if not math.isfinite(v):
                raise ValueError("circle obstacle values must be finite")
        if self.radius_m <= 0.0:
            raise ValueError(f"circle radius must be positive, got {self.radius_m}")


@dataclass(frozen=True, slots=True)
class Polygon:
    """A simple polygon given by its vertices (n, e) in metres, in either winding."""

    points: tuple[Point, ...]
    centre: Point = field(init=False)
    radius_m: float = field(init=False)

    def __post_init__(self) -> None:
        if len(self.points) < 3:
            raise ValueError("a polygon needs at least 3 points")
        for p in self.points:
            if len(p) != 2 or not all(math.isfinite(c) for c in p):
                raise ValueError(f"polygon point {p} is not a finite (n, e) pair")
        cn = sum(p[0] for p in self.points) / len(self.points)
        ce = sum(p[1] for p in self.points) / len(self.points)
        object.__setattr__(self, "centre", (cn, ce))
        r = max(math.hypot(p[0] - cn, p[1] - ce) for p in self.points)
        object.__setattr__(self, "radius_m", r)

    def edges(self) -> list[tuple[Point, Point]]:
        pts = self.points
        return [(pts[i], pts[(i + 1) % len(pts)]) for i in range(len(pts))]

    def contains(self, p: Point) -> bool:
        inside = False
        n, e = p
        for (n1, e1), (n2, e2) in self.edges():
            if (e1 > e) != (e2 > e):
                n_cross = n1 + (e - e1) * (n2 - n1) / (e2 - e1)
                if n < n_cross:
                    inside = not inside
        return inside


def _segment_distance(p: Point, a: Point, b: Point) -> float:
    ax, ay = a
    dx, dy = b[0] - ax, b[1] - ay
    denom = dx * dx + dy * dy
    t = 0.0 if denom == 0.0 else max(0.0, min(1.0, ((p[0] - ax) * dx + (p[1] - ay) * dy) / denom))
    return math.hypot(p[0] - ax - t * dx, p[1] - ay - t * dy)


def _segments_intersect(a: Point, b: Point, c: Point, d: Point) -> bool:
    def orient(p: Point, q: Point, r: Point) -> float:
        return (q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0])

    d1, d2 = orient(c, d, a), orient(c, d, b)
    d3, d4 = orient(a, b, c), orient(a, b, d)
    return (d1 > 0) != (d2 > 0) and (d3 > 0) != (d4 > 0)


@dataclass(frozen=True, slots=True, kw_only=True)
class Footprint:
    """A rectangle of ``length_m`` × ``width_m`` whose centre is ``forward_offset_m``
    ahead of the pose's reference point."""

    length_m: float
    width_m: float
    forward_offset_m: float = 0.0

    @classmethod
    def of(cls, model: VehicleModel) -> Footprint:
        """The footprint of a frame around its reference point (rear axle for Ackermann)."""
        offset = 0.5 * model.wheelbase_m if isinstance(model, Ackermann) else 0.0
        return cls(length_m=model.length_m, width_m=model.width_m, forward_offset_m=offset)

    @property
    def half_diagonal_m(self) -> float:
        return 0.5 * math.hypot(self.length_m, self.width_m)

    def centre(self, n_m: float, e_m: float, yaw_rad: float) -> Point:
        o = self.forward_offset_m
        return n_m + o * math.cos(yaw_rad), e_m + o * math.sin(yaw_rad)

    def corners(self, n_m: float, e_m: float, yaw_rad: float) -> list[Point]:
        cn, ce = self.centre(n_m, e_m, yaw_rad)
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        hl, hw = 0.5 * self.length_m, 0.5 * self.width_m
        return [
            (cn + fx * c - ry * s, ce + fx * s + ry * c)
            for fx, ry in ((hl, hw), (hl, -hw), (-hl, -hw), (-hl, hw))
        ]


class World:
    """Obstacles and the footprint distance queries the simulator and metrics need."""

    def __init__(self, circles: Sequence[Circle] = (), polygons: Sequence[Polygon] = ()) -> None:
        self.circles = tuple(circles)
        self.polygons = tuple(polygons)

    @property
    def empty(self) -> bool:
        return not self.circles and not self.polygons

    def clearance(
        self, footprint: Footprint, n_m: float, e_m: float, yaw_rad: float, horizon_m: float
    ) -> float:
        """Least distance from the footprint to an obstacle, capped at ``horizon_m``.

        Zero or negative means contact.
        """
        best = horizon_m
        cn, ce = footprint.centre(n_m, e_m, yaw_rad)
        reach = footprint.half_diagonal_m
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        hl, hw = 0.5 * footprint.length_m, 0.5 * footprint.width_m
        for circle in self.circles:
            dn, de = circle.n_m - cn, circle.e_m - ce
            if math.hypot(dn, de) - circle.radius_m - reach >= best:
                continue
            # The circle's centre in the footprint's axes, then its distance to the rectangle.
            fx = c * dn + s * de
            ry = -s * dn + c * de
            ox, oy = abs(fx) - hl, abs(ry) - hw
            if ox <= 0.0 and oy <= 0.0:
                dist = max(ox, oy)
            else:
                dist = math.hypot(max(ox, 0.0), max(oy, 0.0))
            best = min(best, dist - circle.radius_m)
        corners: list[Point] | None = None
        for poly in self.polygons:
            pn, pe = poly.centre
            if math.hypot(pn - cn, pe - ce) - poly.radius_m - reach >= best:
                continue
            if corners is None:
                corners = footprint.corners(n_m, e_m, yaw_rad)
            best = min(best, _polygon_rect_distance(poly, corners))
        return best


def _polygon_rect_distance(poly: Polygon, corners: list[Point]) -> float:
    rect_edges = [(corners[i], corners[(i + 1) % 4]) for i in range(4)]
    poly_edges = poly.edges()
    for a, b in rect_edges:
        for c, d in poly_edges:
            if _segments_intersect(a, b, c, d):
                return 0.0
    if poly.contains(corners[0]):
        return 0.0
    rect = Polygon(tuple(corners))
    if rect.contains(poly.points[0]):
        return 0.0
    best = math.inf
    for p in corners:
        for c, d in poly_edges:
            best = min(best, _segment_distance(p, c, d))
    for p in poly.points:
        for a, b in rect_edges:
            best = min(best, _segment_distance(p, a, b))
    return best
