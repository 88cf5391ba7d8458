"""The world: circle and polygon obstacles in the local NED frame, collision checks, the ground.

:class:`World` holds the obstacles and answers the footprint's clearance
(:class:`ClearanceQuery` for a moving pose); :class:`Terrain` is the ground's height
field and the attitude of a vehicle standing on it. See docs/architecture.md (the world).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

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
        return _clearance(self.circles, self.polygons, footprint, n_m, e_m, yaw_rad, horizon_m)

    def clearance_query(self, footprint: Footprint, horizon_m: float) -> ClearanceQuery:
        """:meth:`clearance` of one footprint and horizon, for poses that move a little at a
        time (see :class:`ClearanceQuery`)."""
        return ClearanceQuery(self, footprint, horizon_m)


def _clearance(
    circles: Sequence[Circle],
    polygons: Sequence[Polygon],
    footprint: Footprint,
    n_m: float,
    e_m: float,
    yaw_rad: float,
    horizon_m: float,
) -> float:
    """:meth:`World.clearance` over some of its obstacles (in the world's order)."""
    best = horizon_m
    cn, ce = footprint.centre(n_m, e_m, yaw_rad)
    reach = footprint.half_diagonal_m
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    hl, hw = 0.5 * footprint.length_m, 0.5 * footprint.width_m
    for circle in circles:
        dn, de = circle.n_m - cn, circle.e_m - ce
        if math.hypot(dn, de) - circle.radius_m - reach >= best:
            continue
        # The circle's centre in the footprint's axes, then its distance to the rectangle.
        fx = c * dn + s * de
        ry = -s * dn + c * de
        ox, oy = abs(fx) - hl, abs(ry) - hw
        dist = max(ox, oy) if ox <= 0.0 and oy <= 0.0 else math.hypot(max(ox, 0.0), max(oy, 0.0))
        best = min(best, dist - circle.radius_m)
    corners: list[Point] | None = None
    for poly in polygons:
        pn, pe = poly.centre
        if math.hypot(pn - cn, pe - ce) - poly.radius_m - reach >= best:
            continue
        if corners is None:
            corners = footprint.corners(n_m, e_m, yaw_rad)
        best = min(best, _polygon_rect_distance(poly, corners))
    return best


#: How far beyond the horizon an obstacle must be to be set aside by a ClearanceQuery,
#: and so how far the footprint may move before the obstacles are sorted again.
SET_ASIDE_M = 5.0
#: Far more than the rounding of any distance in a 100 km world.
ROUNDING_MARGIN_M = 1e-6


class ClearanceQuery:
    """:meth:`World.clearance` of one footprint and horizon, for a pose that moves on.

    An obstacle whose bounding circle is at least :data:`SET_ASIDE_M` beyond the horizon
    from the footprint's centre is set aside until that centre has moved that far (less
    a rounding margin, measured as |Δn| + |Δe|, never less than the distance); a distance
    is 1-Lipschitz in the position, so until then it stays beyond the horizon, where
    :meth:`World.clearance` skips it too. The others are tested exactly as there, in the
    same order, so every answer is the one :meth:`World.clearance` gives.
    """

    def __init__(self, world: World, footprint: Footprint, horizon_m: float) -> None:
        self.world = world
        self.footprint = footprint
        self.horizon_m = horizon_m
        self._reach_m = footprint.half_diagonal_m
        self._circles: tuple[Circle, ...] = ()
        self._polygons: tuple[Polygon, ...] = ()
        self._ref_n = self._ref_e = math.nan  # no sorting yet: the first query sorts
        self._free_m = SET_ASIDE_M - ROUNDING_MARGIN_M

    def __call__(self, n_m: float, e_m: float, yaw_rad: float) -> float:
        fp = self.footprint
        cn, ce = fp.centre(n_m, e_m, yaw_rad)
        if not abs(cn - self._ref_n) + abs(ce - self._ref_e) <= self._free_m:
            self._sort(cn, ce)
        if not self._circles and not self._polygons:
            return self.horizon_m
        return _clearance(self._circles, self._polygons, fp, n_m, e_m, yaw_rad, self.horizon_m)

    def _sort(self, cn: float, ce: float) -> None:
        """Keep the obstacles not sure to stay beyond the horizon near (cn, ce)."""
        far = self.horizon_m + self._reach_m + SET_ASIDE_M
        self._circles = tuple(
            k
            for k in self.world.circles
            if not math.hypot(k.n_m - cn, k.e_m - ce) - k.radius_m >= far
        )
        self._polygons = tuple(
            k
            for k in self.world.polygons
            if not math.hypot(k.centre[0] - cn, k.centre[1] - ce) - k.radius_m >= far
        )
        self._ref_n, self._ref_e = cn, ce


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


#: Most hills a terrain may sum (each costs a sine and a cosine per evaluation).
MAX_HILL_WAVES = 16
#: Steepest constant grade accepted (100 %: 45°).
MAX_GRADE_PCT = 100.0


@dataclass(frozen=True, slots=True, kw_only=True)
class Terrain:
    """Ground height above home: a constant grade plus seeded smooth hills.

    h(n, e) = g·(n cos β + e sin β) + Σₖ aₖ·(sin(kₖ·(n, e) + φₖ) − sin φₖ), metres up,
    with every wave's amplitude aₖ = A/√K: the hills' RMS height is A/√2 (a single sine
    of amplitude A) and their steepest grade about 2πA/λ.

    Attributes
    ----------
    grade_pct : float
        The plane's rise per horizontal distance along ``uphill_deg``, in percent
        (5 %: 5 cm per metre, 2.86°).
    uphill_deg : float
        Direction in which the plane rises, degrees clockwise from north.
    hills_amplitude_m : float
        A: the hills' amplitude; 0 for none.
    hills_wavelength_m : float
        λ: their typical wavelength (each wave's is λ·2^u, u uniform in [−0.3, 0.3]).
    hills_count : int
        K: how many plane waves make the hills.
    hills_seed : int
        Seed of the generator that draws the waves' directions, phases and wavelengths.
    """

    grade_pct: float = 0.0
    uphill_deg: float = 0.0
    hills_amplitude_m: float = 0.0
    hills_wavelength_m: float = 50.0
    hills_count: int = 3
    hills_seed: int = 0
    #: The plane's gradient (dh/dn, dh/de).
    _plane: tuple[float, float] = field(init=False, repr=False, compare=False)
    #: Each wave: (amplitude m, wavenumber north rad/m, wavenumber east rad/m, phase rad).
    _waves: tuple[tuple[float, float, float, float], ...] = field(
        init=False, repr=False, compare=False
    )

    def __post_init__(self) -> None:
        for name in ("grade_pct", "uphill_deg", "hills_amplitude_m", "hills_wavelength_m"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name} must be finite, got {getattr(self, name)!r}")
        if not -MAX_GRADE_PCT <= self.grade_pct <= MAX_GRADE_PCT:
            raise ValueError(f"grade_pct must be in [-100, 100], got {self.grade_pct!r}")
        if self.hills_amplitude_m < 0.0:
            raise ValueError(f"hills_amplitude_m must be >= 0, got {self.hills_amplitude_m!r}")
        if self.hills_wavelength_m <= 0.0:
            raise ValueError(f"hills_wavelength_m must be > 0, got {self.hills_wavelength_m!r}")
        for name, low, high in (("hills_count", 1, MAX_HILL_WAVES), ("hills_seed", 0, 2**63 - 1)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
                raise ValueError(f"{name} must be an integer in [{low}, {high}], got {value!r}")
        g = self.grade_pct / 100.0
        beta = math.radians(self.uphill_deg)
        object.__setattr__(self, "_plane", (g * math.cos(beta), g * math.sin(beta)))
        waves: list[tuple[float, float, float, float]] = []
        if self.hills_amplitude_m > 0.0:
            rng = np.random.default_rng(self.hills_seed)
            a = self.hills_amplitude_m / math.sqrt(self.hills_count)
            for _ in range(self.hills_count):
                direction = float(rng.uniform(0.0, math.pi))
                phase = float(rng.uniform(0.0, 2.0 * math.pi))
                wavelength = self.hills_wavelength_m * 2.0 ** float(rng.uniform(-0.3, 0.3))
                k = 2.0 * math.pi / wavelength
                waves.append((a, k * math.cos(direction), k * math.sin(direction), phase))
        object.__setattr__(self, "_waves", tuple(waves))

    @property
    def flat(self) -> bool:
        """No grade and no hills: the ground is the horizontal plane through home."""
        return self.grade_pct == 0.0 and not self._waves

    def height_m(self, n_m: float, e_m: float) -> float:
        """The ground's height above home at (n, e), metres up."""
        gn, ge = self._plane
        h = gn * n_m + ge * e_m
        for a, kn, ke, phase in self._waves:
            h += a * (math.sin(kn * n_m + ke * e_m + phase) - math.sin(phase))
        return h

    def gradient(self, n_m: float, e_m: float) -> tuple[float, float]:
        """(∂h/∂n, ∂h/∂e) at (n, e): metres up per metre north and per metre east."""
        gn, ge = self._plane
        for a, kn, ke, phase in self._waves:
            c = a * math.cos(kn * n_m + ke * e_m + phase)
            gn += c * kn
            ge += c * ke
        return gn, ge

    def attitude(self, n_m: float, e_m: float, yaw_rad: float) -> tuple[float, float]:
        """(pitch, roll) in radians of a vehicle standing at (n, e) with heading ``yaw_rad``.

        Body axes are forward-right-down with Z-Y-X Euler angles: pitch is positive nose
        up (tan θ is the grade along the heading), roll positive right side down. The body's
        down axis is the ground's downward normal (∂h/∂n, ∂h/∂e, 1)/N, whose component along
        the heading's right is −sin φ: ground that rises to the right rolls the vehicle left.
        """
        gn, ge = self.gradient(n_m, e_m)
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        along = gn * c + ge * s
        across = -gn * s + ge * c
        norm = math.sqrt(1.0 + gn * gn + ge * ge)
        return math.atan(along), math.asin(-across / norm)


#: Level ground through home: the default terrain.
FLAT = Terrain()
