"""Seeded cluttered worlds for a mission: circles and convex polygons around its legs.

:func:`generate_world` (and :func:`generate_world_for_mission`) scatters obstacles along
a mission's path so that every waypoint stays reachable, whatever the seed
(:class:`WorldGenConfig`). No I/O, no clock. The invariants are in docs/architecture.md
(generated worlds) and the options in docs/scenarios.md.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from autopilot.geodesy import GeoPoint, LocalFrame
from autopilot.mission import MavCmd, Mission
from sitl.world import Circle, Point, Polygon, World

#: Draws allowed per requested obstacle before the generator settles for fewer.
ATTEMPTS_PER_OBSTACLE = 60


@dataclass(frozen=True, slots=True, kw_only=True)
class WorldGenConfig:
    """Density and size of a generated world (lengths in metres).

    Attributes
    ----------
    count : int
        Obstacles asked for (fewer come out if the invariants cannot fit them all).
    on_path_fraction : float
        Share of them centred on a leg's straight line, in [0, 1].
    polygon_fraction : float
        Share of them that are polygons rather than circles, in [0, 1].
    radius_min_m, radius_max_m : float
        Range of the obstacles' bounding-circle radius (drawn uniformly).
    keep_clear_m : float
        No obstacle within this distance of home or of a waypoint.
    spread_m : float
        Off-path obstacles stand up to this far either side of a leg.
    min_gap_m : float
        Least distance between the bounding circles of two obstacles.
    """

    count: int = 20
    on_path_fraction: float = 0.3
    polygon_fraction: float = 0.3
    radius_min_m: float = 0.3
    radius_max_m: float = 1.5
    keep_clear_m: float = 3.0
    spread_m: float = 10.0
    min_gap_m: float = 1.5

    def __post_init__(self) -> None:
        if isinstance(self.count, bool) or not isinstance(self.count, int):
            raise ValueError(f"count must be an integer, got {self.count!r}")
        if not 0 <= self.count <= 10_000:
            raise ValueError(f"count must be in [0, 10000], got {self.count}")
        for name in ("on_path_fraction", "polygon_fraction"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 <= value <= 1.0):
                raise ValueError(f"{name} must be in [0, 1], got {value!r}")
        for name in ("radius_min_m", "radius_max_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be positive, got {value!r}")
        if self.radius_max_m < self.radius_min_m:
            raise ValueError(
                f"radius_max_m ({self.radius_max_m}) is less than radius_min_m "
                f"({self.radius_min_m})"
            )
        for name in ("keep_clear_m", "spread_m", "min_gap_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be non-negative, got {value!r}")


def mission_path_ne(mission: Mission, home: GeoPoint) -> list[Point]:
    """Home followed by every positional nav item (and home again for RTL), NED metres."""
    frame = LocalFrame(home)
    points: list[Point] = [(0.0, 0.0)]
    for item in mission.items[1:]:
        if item.is_nav and item.has_position:
            n, e, _ = frame.to_ned(item.x, item.y, 0.0)
            points.append((n, e))
        elif item.command == MavCmd.NAV_RETURN_TO_LAUNCH:
            points.append((0.0, 0.0))
    return points


def _convex_polygon(rng: np.random.Generator, cn: float, ce: float, r: float) -> Polygon:
    """A rotated rectangle or a random convex polygon inside the circle (cn, ce, r)."""
    turn = float(rng.uniform(0.0, 2.0 * math.pi))
    if rng.random() < 0.5:
        # A rectangle whose corners lie on the circle: half-diagonal r, random aspect.
        half_angle = float(rng.uniform(0.25, 0.75)) * (math.pi / 2.0)
        angles = [half_angle, math.pi - half_angle, math.pi + half_angle, -half_angle]
    else:
        # Vertices at sorted angles on the circle form a convex polygon; the gaps are
        # kept under pi so that it surrounds its centre.
        sides = int(rng.integers(3, 7))
        while True:
            raw = np.sort(rng.uniform(0.0, 2.0 * math.pi, sides))
            gaps = np.diff(np.concatenate([raw, raw[:1] + 2.0 * math.pi]))
            if float(np.max(gaps)) < math.pi * 0.9:
                break
        angles = [float(a) for a in raw]
    points = tuple((cn + r * math.cos(a + turn), ce + r * math.sin(a + turn)) for a in angles)
    return Polygon(points)


def generate_world(
    path_ne: Sequence[Point], seed: int, config: WorldGenConfig | None = None
) -> World:
    """A cluttered world around ``path_ne`` (home first, then the waypoints), deterministic
    for ``seed``; see the module's theory of operation for its invariants."""
    cfg = config or WorldGenConfig()
    if seed < 0:
        raise ValueError(f"seed must be non-negative, got {seed}")
    rng = np.random.default_rng(seed)
    anchors = np.array(list(path_ne) or [(0.0, 0.0)], dtype=float)
    legs = [
        (anchors[i], anchors[i + 1])
        for i in range(len(anchors) - 1)
        if float(np.hypot(*(anchors[i + 1] - anchors[i]))) > 1e-6
    ]
    lengths = np.array([float(np.hypot(*(b - a))) for a, b in legs])
    weights = lengths / lengths.sum() if legs else lengths

    placed: list[tuple[float, float, float]] = []  # bounding circles (n, e, r)
    circles: list[Circle] = []
    polygons: list[Polygon] = []
    on_path_wanted = round(cfg.count * cfg.on_path_fraction)
    on_path_done = 0
    for _ in range(cfg.count * ATTEMPTS_PER_OBSTACLE):
        if len(placed) >= cfg.count:
            break
        r = float(rng.uniform(cfg.radius_min_m, cfg.radius_max_m))
        on_path = bool(legs) and on_path_done < on_path_wanted
        if legs:
            a, b = legs[int(rng.choice(len(legs), p=weights))]
            d = b - a
            length = float(np.hypot(*d))
            u = d / length
            t = float(rng.uniform(0.0, length))
            lateral = (
                float(rng.uniform(-0.3, 0.3)) * r
                if on_path
                else float(rng.uniform(-cfg.spread_m, cfg.spread_m))
            )
            cn = float(a[0] + t * u[0] - lateral * u[1])
            ce = float(a[1] + t * u[1] + lateral * u[0])
        else:
            angle = float(rng.uniform(0.0, 2.0 * math.pi))
            dist = float(rng.uniform(0.0, cfg.keep_clear_m + cfg.spread_m + r))
            cn = float(anchors[0][0] + dist * math.cos(angle))
            ce = float(anchors[0][1] + dist * math.sin(angle))
        to_anchor = np.hypot(anchors[:, 0] - cn, anchors[:, 1] - ce) - r
        if float(np.min(to_anchor)) < cfg.keep_clear_m:
            continue
        if any(math.hypot(pn - cn, pe - ce) - pr - r < cfg.min_gap_m for pn, pe, pr in placed):
            continue
        placed.append((cn, ce, r))
        if on_path:
            on_path_done += 1
        if rng.random() < cfg.polygon_fraction:
            polygons.append(_convex_polygon(rng, cn, ce, r))
        else:
            circles.append(Circle(n_m=cn, e_m=ce, radius_m=r))
    return World(circles, polygons)


def generate_world_for_mission(
    mission: Mission, home: GeoPoint, seed: int, config: WorldGenConfig | None = None
) -> World:
    """:func:`generate_world` around the mission's path from ``home``."""
    return generate_world(mission_path_ne(mission, home), seed, config)
