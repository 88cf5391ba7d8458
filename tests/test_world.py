"""Tests of the simulator's world (:mod:`sitl.world`): obstacles, footprints, clearance."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sitl.world import FLAT, Circle, Footprint, Polygon, Terrain, World

HORIZON = 1000.0
SQRT2 = math.sqrt(2.0)

#: 0.5 m long, 0.4 m wide, centred on the reference point.
SMALL = Footprint(length_m=0.5, width_m=0.4)
#: A 2 m square: its corners are √2 from the centre.
SQUARE = Footprint(length_m=2.0, width_m=2.0)


def box(n0: float, n1: float, e0: float, e1: float) -> Polygon:
    return Polygon(((n0, e0), (n1, e0), (n1, e1), (n0, e1)))


def clearance_to(
    obstacle: Circle | Polygon,
    footprint: Footprint,
    n: float = 0.0,
    e: float = 0.0,
    yaw_deg: float = 0.0,
    horizon: float = HORIZON,
) -> float:
    world = World([obstacle], []) if isinstance(obstacle, Circle) else World([], [obstacle])
    return world.clearance(footprint, n, e, math.radians(yaw_deg), horizon)


# ---------------------------------------------------------------------------
# Footprint geometry


def test_footprint_corners_at_a_pose() -> None:
    fp = Footprint(length_m=2.0, width_m=1.0, forward_offset_m=0.5)
    corners = fp.corners(10.0, 20.0, math.radians(90.0))  # facing east
    # Centre 0.5 m east of the reference point; front-right corner is east-south.
    expected = [(9.5, 21.5), (10.5, 21.5), (10.5, 19.5), (9.5, 19.5)]
    assert np.allclose(corners, expected, atol=1e-12)
    assert fp.centre(10.0, 20.0, math.radians(90.0)) == pytest.approx((10.0, 20.5))
    assert fp.half_diagonal_m == pytest.approx(0.5 * math.hypot(2.0, 1.0))


# ---------------------------------------------------------------------------
# Circles, against hand-computed values


@pytest.mark.parametrize(
    ("circle", "yaw_deg", "expected"),
    [
        # In front: 3 m ahead, half-length 0.25, radius 0.5.
        (Circle(n_m=3.0, e_m=0.0, radius_m=0.5), 0.0, 3.0 - 0.25 - 0.5),
        # Behind.
        (Circle(n_m=-2.0, e_m=0.0, radius_m=0.5), 0.0, 2.0 - 0.25 - 0.5),
        # At the side: half-width 0.2.
        (Circle(n_m=0.0, e_m=3.0, radius_m=0.5), 0.0, 3.0 - 0.2 - 0.5),
        (Circle(n_m=0.0, e_m=-1.0, radius_m=0.25), 0.0, 1.0 - 0.2 - 0.25),
        # Off the front-right corner (0.25, 0.2).
        (Circle(n_m=3.0, e_m=3.0, radius_m=0.5), 0.0, math.hypot(2.75, 2.8) - 0.5),
        # Facing east, the circle to the east is in front: half-length counts.
        (Circle(n_m=0.0, e_m=3.0, radius_m=0.5), 90.0, 3.0 - 0.25 - 0.5),
        # Facing east, the circle to the north is on the left side.
        (Circle(n_m=3.0, e_m=0.0, radius_m=0.5), 90.0, 3.0 - 0.2 - 0.5),
    ],
)
def test_circle_clearance_small_footprint(circle: Circle, yaw_deg: float, expected: float) -> None:
    assert clearance_to(circle, SMALL, yaw_deg=yaw_deg) == pytest.approx(expected, abs=1e-12)


def test_circle_clearance_rotated_45_degrees_meets_the_corner() -> None:
    circle = Circle(n_m=5.0, e_m=0.0, radius_m=1.0)
    # Square at 45°: a corner points due north, √2 from the centre.
    assert clearance_to(circle, SQUARE, yaw_deg=45.0) == pytest.approx(5.0 - SQRT2 - 1.0)
    # Square at 0°: the front face is 1 m from the centre.
    assert clearance_to(circle, SQUARE, yaw_deg=0.0) == pytest.approx(5.0 - 1.0 - 1.0)


def test_circle_clearance_at_a_pose_away_from_the_origin() -> None:
    circle = Circle(n_m=105.0, e_m=-47.0, radius_m=1.0)
    got = clearance_to(circle, SQUARE, n=100.0, e=-47.0, yaw_deg=45.0)
    assert got == pytest.approx(5.0 - SQRT2 - 1.0, abs=1e-9)


def test_circle_clearance_honours_the_forward_offset() -> None:
    # An Ackermann footprint is centred half a wheelbase ahead of the rear axle.
    fp = Footprint(length_m=0.5, width_m=0.4, forward_offset_m=0.25)
    ahead = Circle(n_m=3.0, e_m=0.0, radius_m=0.5)
    behind = Circle(n_m=-3.0, e_m=0.0, radius_m=0.5)
    assert clearance_to(ahead, fp) == pytest.approx(3.0 - 0.25 - 0.25 - 0.5)
    assert clearance_to(behind, fp) == pytest.approx(3.0 + 0.25 - 0.25 - 0.5)


def test_touching_circle_has_zero_clearance() -> None:
    circle = Circle(n_m=1.25, e_m=0.0, radius_m=1.0)
    assert clearance_to(circle, SMALL) == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize(
    ("circle", "expected"),
    [
        # Overlapping the front face by 0.25 m.
        (Circle(n_m=1.0, e_m=0.0, radius_m=1.0), -0.25),
        # Centre inside the footprint: the depth to the nearest face plus the radius.
        (Circle(n_m=0.1, e_m=0.0, radius_m=0.5), -0.15 - 0.5),
        (Circle(n_m=0.0, e_m=0.0, radius_m=0.1), -0.2 - 0.1),
        # A big circle swallowing the footprint.
        (Circle(n_m=0.0, e_m=0.0, radius_m=10.0), -0.2 - 10.0),
    ],
)
def test_overlapping_circle_has_negative_clearance(circle: Circle, expected: float) -> None:
    got = clearance_to(circle, SMALL)
    assert got <= 0.0
    assert got == pytest.approx(expected, abs=1e-12)


def test_clearance_is_the_least_over_all_obstacles() -> None:
    world = World(
        [Circle(n_m=10.0, e_m=0.0, radius_m=1.0), Circle(n_m=0.0, e_m=-4.0, radius_m=1.0)],
        [box(0.0, 1.0, 6.0, 7.0)],
    )
    assert world.clearance(SMALL, 0.0, 0.0, 0.0, HORIZON) == pytest.approx(4.0 - 0.2 - 1.0)


# ---------------------------------------------------------------------------
# Polygons, against hand-computed values


@pytest.mark.parametrize(
    ("polygon", "yaw_deg", "expected"),
    [
        # A wall ahead: front face at n = 0.25.
        (box(2.0, 3.0, -1.0, 1.0), 0.0, 2.0 - 0.25),
        # A wall to the right (east): side at e = 0.2.
        (box(-1.0, 1.0, 3.0, 4.0), 0.0, 3.0 - 0.2),
        # A box off the front-right corner: corner to corner.
        (box(2.0, 3.0, 2.0, 3.0), 0.0, math.hypot(2.0 - 0.25, 2.0 - 0.2)),
        # A triangle pointing its vertex at the front face: vertex to edge.
        (Polygon(((2.0, 0.1), (4.0, -1.0), (4.0, 1.0))), 0.0, 2.0 - 0.25),
        # Facing east, the wall to the east is in front.
        (box(-1.0, 1.0, 3.0, 4.0), 90.0, 3.0 - 0.25),
    ],
)
def test_polygon_clearance_small_footprint(
    polygon: Polygon, yaw_deg: float, expected: float
) -> None:
    assert clearance_to(polygon, SMALL, yaw_deg=yaw_deg) == pytest.approx(expected, abs=1e-12)


def test_polygon_clearance_rotated_45_degrees_meets_the_corner() -> None:
    wall = box(3.0, 4.0, -5.0, 5.0)
    assert clearance_to(wall, SQUARE, yaw_deg=45.0) == pytest.approx(3.0 - SQRT2)
    assert clearance_to(wall, SQUARE, yaw_deg=0.0) == pytest.approx(3.0 - 1.0)
    # Either winding gives the same answer.
    reversed_wall = Polygon(tuple(reversed(wall.points)))
    assert clearance_to(reversed_wall, SQUARE, yaw_deg=45.0) == pytest.approx(3.0 - SQRT2)


def test_polygon_vertex_against_a_rotated_footprint_edge() -> None:
    # Square at 45°: its north-east face is the line n + e = √2. A triangle whose
    # vertex sits at (2, 2) is (4 − √2)/√2 from that face.
    triangle = Polygon(((2.0, 2.0), (5.0, 3.0), (3.0, 5.0)))
    expected = (4.0 - SQRT2) / SQRT2
    assert clearance_to(triangle, SQUARE, yaw_deg=45.0) == pytest.approx(expected)


def test_polygon_overlapping_an_edge_has_zero_clearance() -> None:
    assert clearance_to(box(0.1, 3.0, -1.0, 1.0), SMALL) == 0.0
    assert clearance_to(box(0.0, 2.0, 0.0, 2.0), SQUARE, yaw_deg=45.0) == 0.0


def test_polygon_containing_the_footprint_has_zero_clearance() -> None:
    assert clearance_to(box(-10.0, 10.0, -10.0, 10.0), SMALL) == 0.0
    assert clearance_to(box(-10.0, 10.0, -10.0, 10.0), SQUARE, yaw_deg=30.0) == 0.0


def test_footprint_containing_a_small_polygon_has_zero_clearance() -> None:
    pebble = Polygon(((0.0, 0.0), (0.05, 0.0), (0.0, 0.05)))
    assert clearance_to(pebble, SQUARE) == 0.0
    assert clearance_to(pebble, SQUARE, yaw_deg=45.0) == 0.0


# ---------------------------------------------------------------------------
# Horizon


def test_clearance_is_capped_at_the_horizon() -> None:
    far_circle = Circle(n_m=200.0, e_m=0.0, radius_m=1.0)
    far_box = box(300.0, 301.0, 0.0, 1.0)
    assert clearance_to(far_circle, SMALL, horizon=50.0) == 50.0
    assert clearance_to(far_box, SMALL, horizon=50.0) == 50.0
    # Closer than the horizon: the true figure.
    assert clearance_to(far_circle, SMALL, horizon=500.0) == pytest.approx(200.0 - 0.25 - 1.0)
    assert World().clearance(SMALL, 0.0, 0.0, 0.0, 50.0) == 50.0
    assert World().empty
    assert not World([far_circle]).empty


def test_a_long_footprint_reaches_obstacles_its_centre_is_far_from() -> None:
    # The reference point is 4 m (centre minus radius) from the tree, but the nose
    # of a 4 m long footprint is 2 m from it: the broad phase must allow for that.
    long = Footprint(length_m=4.0, width_m=0.4)
    tree = Circle(n_m=5.0, e_m=0.0, radius_m=1.0)
    rock = box(4.0, 5.0, -0.5, 0.5)
    assert clearance_to(tree, long, horizon=3.0) == pytest.approx(2.0)
    assert clearance_to(rock, long, horizon=3.0) == pytest.approx(2.0)
    beside = Circle(n_m=0.0, e_m=5.0, radius_m=1.0)  # 3.8 m off the side
    world = World([beside, tree])
    assert world.clearance(long, 0.0, 0.0, 0.0, HORIZON) == pytest.approx(2.0)
    world = World([beside], [rock])
    assert world.clearance(long, 0.0, 0.0, 0.0, HORIZON) == pytest.approx(2.0)


def test_far_obstacles_do_not_hide_a_near_one() -> None:
    near = Circle(n_m=0.0, e_m=5.0, radius_m=1.0)
    world = World(
        [Circle(n_m=40.0, e_m=0.0, radius_m=1.0), near],
        [box(45.0, 46.0, 0.0, 1.0), box(-1.0, 1.0, -3.0, -2.0)],
    )
    assert world.clearance(SMALL, 0.0, 0.0, 0.0, 50.0) == pytest.approx(2.0 - 0.2)


# ---------------------------------------------------------------------------
# Validation


@pytest.mark.parametrize(
    "kwargs",
    [
        {"n_m": 0.0, "e_m": 0.0, "radius_m": 0.0},
        {"n_m": 0.0, "e_m": 0.0, "radius_m": -1.0},
        {"n_m": math.nan, "e_m": 0.0, "radius_m": 1.0},
        {"n_m": 0.0, "e_m": math.inf, "radius_m": 1.0},
        {"n_m": 0.0, "e_m": 0.0, "radius_m": math.nan},
        {"n_m": 0.0, "e_m": 0.0, "radius_m": math.inf},
    ],
)
def test_circle_validation(kwargs: dict[str, float]) -> None:
    with pytest.raises(ValueError, match="circle"):
        Circle(**kwargs)


@pytest.mark.parametrize(
    "points",
    [
        (),
        ((0.0, 0.0), (1.0, 0.0)),
        ((0.0, 0.0), (1.0, 0.0), (1.0, math.nan)),
        ((0.0, 0.0), (1.0, 0.0), (math.inf, 1.0)),
        ((0.0, 0.0), (1.0, 0.0), (1.0,)),
        ((0.0, 0.0), (1.0, 0.0), (1.0, 1.0, 1.0)),
    ],
)
def test_polygon_validation(points: tuple[tuple[float, ...], ...]) -> None:
    with pytest.raises(ValueError, match="polygon"):
        Polygon(points)  # type: ignore[arg-type]


def test_polygon_bounding_circle() -> None:
    poly = box(0.0, 2.0, 0.0, 4.0)
    assert poly.centre == pytest.approx((1.0, 2.0))
    assert poly.radius_m == pytest.approx(math.hypot(1.0, 2.0))
    assert len(poly.edges()) == 4
    assert poly.edges()[-1] == ((0.0, 4.0), (0.0, 0.0))


# ---------------------------------------------------------------------------
# Point in polygon


L_SHAPE = Polygon(((0.0, 0.0), (4.0, 0.0), (4.0, 1.0), (1.0, 1.0), (1.0, 4.0), (0.0, 4.0)))


@pytest.mark.parametrize(
    ("point", "inside"),
    [
        ((0.5, 0.5), True),
        ((3.5, 0.5), True),
        ((0.5, 3.5), True),
        ((2.0, 2.0), False),  # the notch of the L
        ((3.5, 3.5), False),
        ((-0.1, 0.5), False),
        ((0.5, -0.1), False),
        ((5.0, 0.5), False),
        ((0.5, 5.0), False),
    ],
)
def test_point_in_polygon(point: tuple[float, float], inside: bool) -> None:
    assert L_SHAPE.contains(point) is inside
    assert Polygon(tuple(reversed(L_SHAPE.points))).contains(point) is inside


def test_l_shape_notch_clearance() -> None:
    # A footprint in the notch of the L is clear of it although the L's bounding box
    # holds it: its rear face (n = 2.25) is nearest the arm's inner face (n = 1), its
    # left side (e = 2.3) a little further from the other arm's (e = 1).
    got = clearance_to(L_SHAPE, SMALL, n=2.5, e=2.5)
    assert got == pytest.approx(2.25 - 1.0)
    assert clearance_to(L_SHAPE, SMALL, n=2.5, e=2.5, yaw_deg=90.0) == pytest.approx(2.25 - 1.0)
    # The 2 m square at 45° in the notch points two corners at the inner faces.
    got = clearance_to(L_SHAPE, SQUARE, n=3.0, e=3.0, yaw_deg=45.0)
    assert got == pytest.approx(3.0 - SQRT2 - 1.0)


# ---------------------------------------------------------------------------
# Property: the circle clearance equals a brute-force distance to the outline


def outline_distance(
    fp: Footprint, n: float, e: float, yaw: float, p: tuple[float, float]
) -> float:
    """Least distance from ``p`` to a dense sampling of the footprint's outline."""
    corners = np.array(fp.corners(n, e, yaw))
    t = np.linspace(0.0, 1.0, 801)[:, None]
    samples = np.concatenate(
        [corners[i] + t * (corners[(i + 1) % 4] - corners[i]) for i in range(4)]
    )
    return float(np.min(np.hypot(samples[:, 0] - p[0], samples[:, 1] - p[1])))


coords = st.floats(min_value=-20.0, max_value=20.0, allow_nan=False)
sizes = st.floats(min_value=0.1, max_value=3.0, allow_nan=False)


@pytest.mark.slow
@settings(max_examples=300)
@given(
    length=sizes,
    width=sizes,
    offset=st.floats(min_value=-1.0, max_value=1.0),
    n=coords,
    e=coords,
    yaw=st.floats(min_value=-math.pi, max_value=math.pi),
    cn=coords,
    ce=coords,
    radius=st.floats(min_value=0.01, max_value=5.0),
)
def test_circle_clearance_matches_brute_force(
    length: float,
    width: float,
    offset: float,
    n: float,
    e: float,
    yaw: float,
    cn: float,
    ce: float,
    radius: float,
) -> None:
    fp = Footprint(length_m=length, width_m=width, forward_offset_m=offset)
    circle = Circle(n_m=cn, e_m=ce, radius_m=radius)
    got = World([circle]).clearance(fp, n, e, yaw, HORIZON)
    outline = outline_distance(fp, n, e, yaw, (cn, ce))
    # Sampling can only overestimate the distance, by at most half the sample spacing.
    tolerance = 0.5 * max(length, width) / 800.0 + 1e-9
    centre_inside = Polygon(tuple(fp.corners(n, e, yaw))).contains((cn, ce))
    if got > 0.0:
        assert not centre_inside
        assert got - 1e-9 <= outline - radius <= got + tolerance
    elif centre_inside:
        # Penetration: the depth of the centre below the outline, plus the radius.
        assert got == pytest.approx(-outline - radius, abs=tolerance)
    else:
        assert outline - radius <= tolerance


# ---------------------------------------------------------------------------
# Terrain


def body_down_axis(yaw: float, pitch: float, roll: float) -> tuple[float, float, float]:
    """The body's down axis in NED for Z-Y-X Euler angles (a rotation matrix's third column)."""
    cy, sy = math.cos(yaw), math.sin(yaw)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cr, sr = math.cos(roll), math.sin(roll)
    return (cr * sp * cy + sr * sy, cr * sp * sy - sr * cy, cr * cp)


def test_the_default_terrain_is_flat_and_level() -> None:
    assert FLAT.flat and Terrain() == FLAT
    assert FLAT.height_m(120.0, -40.0) == 0.0
    assert FLAT.gradient(120.0, -40.0) == (0.0, 0.0)
    assert FLAT.attitude(120.0, -40.0, 1.0) == (0.0, 0.0)


def test_a_constant_grade_rises_towards_uphill() -> None:
    north = Terrain(grade_pct=5.0)
    assert not north.flat
    assert north.height_m(100.0, 30.0) == pytest.approx(5.0)
    assert north.height_m(0.0, 0.0) == 0.0
    east = Terrain(grade_pct=5.0, uphill_deg=90.0)
    assert east.height_m(30.0, 100.0) == pytest.approx(5.0, abs=1e-12)
    assert east.gradient(0.0, 0.0) == pytest.approx((0.0, 0.05), abs=1e-15)


@pytest.mark.parametrize(
    ("yaw_deg", "pitch_deg", "roll_sign"),
    [(0.0, math.degrees(math.atan(0.1)), 0), (180.0, -math.degrees(math.atan(0.1)), 0)],
)
def test_pitch_follows_the_grade_along_the_heading(
    yaw_deg: float, pitch_deg: float, roll_sign: int
) -> None:
    pitch, roll = Terrain(grade_pct=10.0).attitude(5.0, 5.0, math.radians(yaw_deg))
    assert math.degrees(pitch) == pytest.approx(pitch_deg)
    assert roll == pytest.approx(0.0, abs=1e-15)


def test_ground_rising_to_the_left_rolls_the_right_side_down() -> None:
    # Facing east on ground rising to the north: north is on the left.
    pitch, roll = Terrain(grade_pct=10.0).attitude(0.0, 0.0, math.radians(90.0))
    assert pitch == pytest.approx(0.0, abs=1e-15)
    assert roll == pytest.approx(math.atan(0.1))
    _, roll_west = Terrain(grade_pct=10.0).attitude(0.0, 0.0, math.radians(-90.0))
    assert roll_west == pytest.approx(-math.atan(0.1))


@pytest.mark.slow
@settings(max_examples=200, deadline=None)
@given(
    grade=st.floats(-60.0, 60.0),
    uphill=st.floats(-180.0, 180.0),
    amplitude=st.floats(0.0, 3.0),
    n=st.floats(-300.0, 300.0),
    e=st.floats(-300.0, 300.0),
    yaw=st.floats(-math.pi, math.pi),
)
def test_the_body_stands_on_the_ground(
    grade: float, uphill: float, amplitude: float, n: float, e: float, yaw: float
) -> None:
    """The body's down axis is the ground's downward normal, whatever the heading."""
    terrain = Terrain(grade_pct=grade, uphill_deg=uphill, hills_amplitude_m=amplitude)
    pitch, roll = terrain.attitude(n, e, yaw)
    gn, ge = terrain.gradient(n, e)
    norm = math.sqrt(1.0 + gn * gn + ge * ge)
    assert body_down_axis(yaw, pitch, roll) == pytest.approx(
        (gn / norm, ge / norm, 1.0 / norm), abs=1e-12
    )


def test_hills_are_seeded_and_start_level_with_home() -> None:
    hills = Terrain(hills_amplitude_m=1.0, hills_wavelength_m=40.0, hills_seed=4)
    again = Terrain(hills_amplitude_m=1.0, hills_wavelength_m=40.0, hills_seed=4)
    other = Terrain(hills_amplitude_m=1.0, hills_wavelength_m=40.0, hills_seed=5)
    assert not hills.flat and hills.height_m(0.0, 0.0) == 0.0
    points = [(float(n), float(e)) for n, e in np.random.default_rng(0).uniform(-99, 99, (50, 2))]
    heights = [hills.height_m(n, e) for n, e in points]
    assert heights == [again.height_m(n, e) for n, e in points]
    assert all(
        abs(h - other.height_m(n, e)) > 1e-9 for h, (n, e) in zip(heights, points, strict=True)
    )


def test_hills_have_the_asked_size_and_grade() -> None:
    amplitude, wavelength = 0.8, 60.0
    grid = np.linspace(-600.0, 600.0, 241)
    hills = Terrain(hills_amplitude_m=amplitude, hills_wavelength_m=wavelength, hills_seed=1)
    heights = np.array([[hills.height_m(n, e) for e in grid] for n in grid])
    grades = np.array([[math.hypot(*hills.gradient(n, e)) for e in grid] for n in grid])
    # The RMS of a sine of amplitude A is A/√2 (the heights are measured from home's).
    assert float(np.std(heights)) == pytest.approx(amplitude / SQRT2, rel=0.15)
    # Each wave's grade is 2π·a/λ·cos(·): the RMS total grade is about 2πA/(λ√2).
    rms_grade = float(np.sqrt(np.mean(grades**2)))
    assert rms_grade == pytest.approx(2.0 * math.pi * amplitude / wavelength / SQRT2, rel=0.35)


def test_the_gradient_is_the_heights_derivative() -> None:
    terrain = Terrain(grade_pct=3.0, uphill_deg=30.0, hills_amplitude_m=1.5, hills_seed=2)
    step = 1e-4
    for n, e in ((0.0, 0.0), (12.5, -40.0), (-75.0, 133.0)):
        dn = (terrain.height_m(n + step, e) - terrain.height_m(n - step, e)) / (2 * step)
        de = (terrain.height_m(n, e + step) - terrain.height_m(n, e - step)) / (2 * step)
        assert terrain.gradient(n, e) == pytest.approx((dn, de), abs=1e-8)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"grade_pct": math.nan},
        {"grade_pct": 101.0},
        {"uphill_deg": math.inf},
        {"hills_amplitude_m": -0.1},
        {"hills_wavelength_m": 0.0},
        {"hills_count": 0},
        {"hills_count": 17},
        {"hills_count": 2.0},
        {"hills_seed": -1},
        {"hills_seed": True},
    ],
)
def test_terrain_validation(kwargs: dict[str, float]) -> None:
    with pytest.raises(ValueError, match=next(iter(kwargs))):
        Terrain(**kwargs)  # type: ignore[arg-type]
