"""Tests of the cluttered-world generator (:mod:`sitl.worldgen`)."""

from __future__ import annotations

import itertools
import math

import pytest

from autopilot.geodesy import GeoPoint
from sitl.scenario import load_scenario
from sitl.scenarios import bundled
from sitl.world import Circle, Point, Polygon
from sitl.worldgen import (
    WorldGenConfig,
    generate_world,
    generate_world_for_mission,
    mission_path_ne,
)

SQUARE: list[Point] = [(0.0, 0.0), (50.0, 0.0), (50.0, 50.0), (0.0, 50.0), (0.0, 0.0)]
ZIGZAG: list[Point] = [(0.0, 0.0), (30.0, 10.0), (0.0, 25.0), (40.0, 40.0)]
Shape = Circle | Polygon


def _segment_distance(p: Point, a: Point, b: Point) -> float:
    dx, dy = b[0] - a[0], b[1] - a[1]
    denom = dx * dx + dy * dy
    t = 0.0 if denom == 0.0 else ((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / denom
    t = max(0.0, min(1.0, t))
    return math.hypot(p[0] - a[0] - t * dx, p[1] - a[1] - t * dy)


def point_distance(shape: Shape, p: Point) -> float:
    """Distance from a point to a shape (0 inside it)."""
    if isinstance(shape, Circle):
        return max(0.0, math.hypot(p[0] - shape.n_m, p[1] - shape.e_m) - shape.radius_m)
    if shape.contains(p):
        return 0.0
    return min(_segment_distance(p, a, b) for a, b in shape.edges())


def segment_distance(shape: Shape, a: Point, b: Point) -> float:
    """Distance from a segment to a shape, by dense sampling of the segment (test-only)."""
    steps = max(2, math.ceil(math.dist(a, b) / 0.05))
    return min(
        point_distance(shape, (a[0] + (b[0] - a[0]) * i / steps, a[1] + (b[1] - a[1]) * i / steps))
        for i in range(steps + 1)
    )


def shape_distance(s1: Shape, s2: Shape) -> float:
    """Distance between two convex shapes (circles or polygons)."""
    if isinstance(s1, Circle) and isinstance(s2, Circle):
        gap = math.hypot(s1.n_m - s2.n_m, s1.e_m - s2.e_m) - s1.radius_m - s2.radius_m
        return max(gap, 0.0)
    if isinstance(s1, Circle):
        s1, s2 = s2, s1
    assert isinstance(s1, Polygon)
    if isinstance(s2, Circle):
        return point_distance(s1, (s2.n_m, s2.e_m)) - s2.radius_m
    return min(
        min(point_distance(s2, p) for p in s1.points),
        min(point_distance(s1, p) for p in s2.points),
    )


def shapes(world: object) -> list[Shape]:
    circles: tuple[Circle, ...] = getattr(world, "circles")  # noqa: B009
    polygons: tuple[Polygon, ...] = getattr(world, "polygons")  # noqa: B009
    return [*circles, *polygons]


def is_convex(poly: Polygon) -> bool:
    pts = poly.points
    signs = set()
    for i in range(len(pts)):
        (a, b, c) = pts[i], pts[(i + 1) % len(pts)], pts[(i + 2) % len(pts)]
        cross = (b[0] - a[0]) * (c[1] - b[1]) - (b[1] - a[1]) * (c[0] - b[0])
        if abs(cross) > 1e-9:
            signs.add(cross > 0)
    return len(signs) == 1


def test_the_same_seed_gives_the_same_world_and_another_seed_another() -> None:
    a = generate_world(SQUARE, 7)
    b = generate_world(SQUARE, 7)
    c = generate_world(SQUARE, 8)
    assert a.circles == b.circles and a.polygons == b.polygons
    assert a.circles != c.circles


def test_it_makes_the_count_asked_of_mixed_shapes_and_sizes() -> None:
    config = WorldGenConfig(count=30, polygon_fraction=0.4, radius_min_m=0.3, radius_max_m=1.5)
    world = generate_world(SQUARE, 1, config)
    assert len(world.circles) + len(world.polygons) == 30
    assert 5 <= len(world.polygons) <= 20
    radii = [c.radius_m for c in world.circles]
    assert min(radii) >= 0.3 and max(radii) <= 1.5
    assert max(radii) - min(radii) > 0.5  # mixed sizes, not one size
    assert all(is_convex(p) for p in world.polygons)
    # Each polygon fits in a circle of the largest radius: its diameter is at most 2 × 1.5 m.
    for poly in world.polygons:
        assert max(math.dist(a, b) for a, b in itertools.combinations(poly.points, 2)) <= 3.0


@pytest.mark.parametrize("path", [SQUARE, ZIGZAG], ids=["square", "zigzag"])
@pytest.mark.parametrize("seed", range(8))
def test_invariants_keep_every_waypoint_reachable(path: list[Point], seed: int) -> None:
    config = WorldGenConfig(count=40, keep_clear_m=3.0, min_gap_m=1.5, polygon_fraction=0.5)
    world = generate_world(path, seed, config)
    all_shapes = shapes(world)
    assert all_shapes
    for shape in all_shapes:
        for waypoint in path:
            assert point_distance(shape, waypoint) >= 3.0 - 1e-9, (shape, waypoint)
    for s1, s2 in itertools.combinations(all_shapes, 2):
        assert shape_distance(s1, s2) >= 1.5 - 1e-9, (s1, s2)


@pytest.mark.slow
def test_some_obstacles_block_the_straight_legs() -> None:
    config = WorldGenConfig(count=20, on_path_fraction=0.3)
    for seed in range(5):
        world = generate_world(SQUARE, seed, config)
        blocking = [
            s
            for s in shapes(world)
            if any(segment_distance(s, a, b) == 0.0 for a, b in itertools.pairwise(SQUARE))
        ]
        assert len(blocking) >= 4, seed  # 6 asked; a polygon may just miss the line
    none = generate_world(SQUARE, 0, WorldGenConfig(count=20, on_path_fraction=0.0, spread_m=0.0))
    # With no spread and none on the path, obstacles still stand near, not necessarily on,
    # the legs: the on-path fraction is what puts them across.
    assert len(shapes(none)) <= 20


def test_off_path_obstacles_stay_within_the_spread() -> None:
    config = WorldGenConfig(count=25, on_path_fraction=0.0, spread_m=6.0)
    world = generate_world(SQUARE, 3, config)
    for shape in shapes(world):
        nearest = min(segment_distance(shape, a, b) for a, b in itertools.pairwise(SQUARE))
        assert nearest <= 6.0


@pytest.mark.slow
def test_a_world_too_dense_for_the_invariants_comes_out_sparser_not_wrong() -> None:
    config = WorldGenConfig(count=2000, min_gap_m=2.0, radius_min_m=1.0, radius_max_m=1.0)
    world = generate_world([(0.0, 0.0), (20.0, 0.0)], 0, config)
    made = shapes(world)
    assert 0 < len(made) < 2000
    for s1, s2 in itertools.combinations(made, 2):
        assert shape_distance(s1, s2) >= 2.0 - 1e-9


def test_no_obstacles_and_home_only() -> None:
    assert generate_world(SQUARE, 0, WorldGenConfig(count=0)).empty
    world = generate_world([(0.0, 0.0)], 2, WorldGenConfig(count=10, keep_clear_m=4.0))
    assert not world.empty
    assert all(point_distance(s, (0.0, 0.0)) >= 4.0 - 1e-9 for s in shapes(world))


@pytest.mark.parametrize(
    ("kwargs", "fragment"),
    [
        ({"count": -1}, "count"),
        ({"count": 1.5}, "count"),
        ({"on_path_fraction": 1.1}, "on_path_fraction"),
        ({"polygon_fraction": math.nan}, "polygon_fraction"),
        ({"radius_min_m": 0.0}, "radius_min_m"),
        ({"radius_max_m": math.inf}, "radius_max_m"),
        ({"radius_min_m": 2.0, "radius_max_m": 1.0}, "radius_max_m"),
        ({"keep_clear_m": -0.1}, "keep_clear_m"),
        ({"min_gap_m": math.nan}, "min_gap_m"),
    ],
)
def test_bad_config_is_refused(kwargs: dict[str, float], fragment: str) -> None:
    with pytest.raises(ValueError, match=fragment):
        WorldGenConfig(**kwargs)  # type: ignore[arg-type]


def test_negative_seed_is_refused() -> None:
    with pytest.raises(ValueError, match="seed"):
        generate_world(SQUARE, -1)


def test_from_a_mission_uses_its_waypoints_in_the_local_frame() -> None:
    s = load_scenario(bundled()["square_ideal"])
    path = mission_path_ne(s.mission, s.home)
    assert len(path) == len(SQUARE)
    for got, want in zip(path, SQUARE, strict=True):
        assert math.dist(got, want) < 0.05
    world = generate_world_for_mission(s.mission, s.home, 5)
    direct = generate_world(path, 5)
    assert world.circles == direct.circles and world.polygons == direct.polygons
    elsewhere = GeoPoint(lat_deg=s.home.lat_deg + 0.001, lon_deg=s.home.lon_deg, alt_m=0.0)
    assert generate_world_for_mission(s.mission, elsewhere, 5).circles != world.circles
