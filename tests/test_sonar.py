"""Tests of the simulated sonar ring (:mod:`sitl.sonar`): cone geometry, grazing, range,
staggered firing, crosstalk, noise, faults and the scenario's ``[sonar]`` table."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from autopilot.messages import RangeSample
from autopilot.sonar_ring import SonarMount, SonarRing, default_ring
from autopilot.vehicle_model import Ackermann, DifferentialDrive
from sitl.physics import TruthState
from sitl.sonar import (
    FaultKind,
    SimulatedSonars,
    SonarConfig,
    SonarFault,
    default_sonar,
    nearest_echo,
    parse_sonar_table,
)
from sitl.world import Circle, Footprint, Polygon, World

GRAZE = math.radians(65.0)
AHEAD = SonarMount(sensor_id=0, forward_m=0.0, right_m=0.0, yaw_rad=0.0)


def truth(t: float, n: float = 0.0, e: float = 0.0, yaw: float = 0.0) -> TruthState:
    return TruthState(
        time_s=t,
        n_m=n,
        e_m=e,
        yaw_rad=yaw,
        speed_mps=0.0,
        yaw_rate_radps=0.0,
        accel_fwd_mps2=0.0,
        left_wheel_m=0.0,
        right_wheel_m=0.0,
    )


def wall(point: tuple[float, float], normal_deg: float, half_len: float = 5.0) -> Polygon:
    """A thin wall through ``point`` whose face towards the origin has outward normal
    at ``normal_deg + 180`` (i.e. the face looks back along ``normal_deg``)."""
    a = math.radians(normal_deg)
    nx, ny = math.cos(a), math.sin(a)
    dx, dy = -ny, nx
    px, py = point
    return Polygon(
        (
            (px + half_len * dx, py + half_len * dy),
            (px - half_len * dx, py - half_len * dy),
            (px - half_len * dx + 0.1 * nx, py - half_len * dy + 0.1 * ny),
            (px + half_len * dx + 0.1 * nx, py + half_len * dy + 0.1 * ny),
        )
    )


# -- Cone geometry ------------------------------------------------------------------------


def test_a_circle_straight_ahead_reads_its_near_side() -> None:
    world = World([Circle(n_m=1.5, e_m=0.0, radius_m=0.2)])
    assert nearest_echo(world, AHEAD, 0.0, 0.0, 0.0, GRAZE) == pytest.approx(1.3)


def test_a_post_off_the_axis_but_inside_the_cone_is_seen_where_one_ray_misses() -> None:
    # A thin post 6° off the axis: the axis ray passes 0.16 m beside it, the cone
    # (±7.5°) holds its centre, so the reading is its near side.
    bearing = math.radians(6.0)
    post = Circle(n_m=1.5 * math.cos(bearing), e_m=1.5 * math.sin(bearing), radius_m=0.03)
    assert nearest_echo(World([post]), AHEAD, 0.0, 0.0, 0.0, GRAZE) == pytest.approx(1.47)
    # Outside the cone (10°, still thin): nothing.
    bearing = math.radians(10.0)
    post = Circle(n_m=1.5 * math.cos(bearing), e_m=1.5 * math.sin(bearing), radius_m=0.03)
    assert nearest_echo(World([post]), AHEAD, 0.0, 0.0, 0.0, GRAZE) is None


def test_a_circle_across_the_cone_edge_is_read_on_the_edge_ray() -> None:
    # Centre at 10°, radius 0.2 m at 1.5 m: the direct point is outside the cone;
    # the +7.5° edge ray v hits it, by hand at t = d.v - sqrt(r² - |d|² + (d.v)²).
    b = math.radians(10.0)
    cx, cy, r = 1.5 * math.cos(b), 1.5 * math.sin(b), 0.2
    vx, vy = math.cos(math.radians(7.5)), math.sin(math.radians(7.5))
    proj = cx * vx + cy * vy
    expected = proj - math.sqrt(r * r - (cx * cx + cy * cy - proj * proj))
    got = nearest_echo(World([Circle(n_m=cx, e_m=cy, radius_m=r)]), AHEAD, 0.0, 0.0, 0.0, GRAZE)
    assert got == pytest.approx(expected)
    assert got is not None and got > 1.3  # farther than its nearest point, which is outside


@pytest.mark.parametrize("reverse", [False, True])
def test_a_box_ahead_reads_its_front_face_in_either_winding(reverse: bool) -> None:
    pts = ((1.0, -1.0), (1.0, 1.0), (3.0, 1.0), (3.0, -1.0))
    poly = Polygon(tuple(reversed(pts)) if reverse else pts)
    assert nearest_echo(World(polygons=[poly]), AHEAD, 0.0, 0.0, 0.0, GRAZE) == pytest.approx(1.0)


def test_an_oblique_wall_is_read_on_the_cone_edge_nearest_it() -> None:
    # Wall through (1.5, 0) with its normal 30° off the axis: the perpendicular foot is
    # at 30°, outside the cone; the nearest point in the cone is on the 7.5° edge ray:
    # perpendicular distance / cos(30° - 7.5°).
    got = nearest_echo(World(polygons=[wall((1.5, 0.0), 30.0)]), AHEAD, 0.0, 0.0, 0.0, GRAZE)
    perpendicular = 1.5 * math.cos(math.radians(30.0))
    assert got == pytest.approx(perpendicular / math.cos(math.radians(22.5)))


@pytest.mark.parametrize(("normal_deg", "echo"), [(60.0, True), (64.0, True), (66.0, False)])
def test_grazing_incidence_gives_no_echo(normal_deg: float, echo: bool) -> None:
    world = World(polygons=[wall((1.0, 0.0), normal_deg)])
    got = nearest_echo(world, AHEAD, 0.0, 0.0, 0.0, GRAZE)
    assert (got is not None) is echo


def test_a_wall_along_the_path_is_not_seen_by_the_forward_sonar() -> None:
    # A wall 0.3 m to the right running north: its face is at 90° to the axis.
    side = Polygon(((0.0, 0.3), (5.0, 0.3), (5.0, 0.4), (0.0, 0.4)))
    assert nearest_echo(World(polygons=[side]), AHEAD, 0.0, 0.0, 0.0, GRAZE) is None
    right = SonarMount(sensor_id=1, forward_m=0.0, right_m=0.0, yaw_rad=math.pi / 2)
    assert nearest_echo(World(polygons=[side]), right, 0.0, 0.0, 0.0, GRAZE) == pytest.approx(0.3)


def test_beyond_the_maximum_is_no_echo() -> None:
    world = World([Circle(n_m=2.3, e_m=0.0, radius_m=0.2)])  # near side at 2.1 m
    assert nearest_echo(world, AHEAD, 0.0, 0.0, 0.0, GRAZE) is None
    far = SonarMount(sensor_id=0, forward_m=0.0, right_m=0.0, yaw_rad=0.0, max_m=3.0)
    assert nearest_echo(world, far, 0.0, 0.0, 0.0, GRAZE) == pytest.approx(2.1)


def test_the_mount_pose_follows_the_vehicle() -> None:
    # Vehicle at (10, 5) heading east; a sonar 0.2 m forward looking left (-90°) sees
    # a post 1 m north of it.
    left = SonarMount(sensor_id=0, forward_m=0.2, right_m=0.0, yaw_rad=-math.pi / 2)
    world = World([Circle(n_m=11.0, e_m=5.2, radius_m=0.1)])
    assert nearest_echo(world, left, 10.0, 5.0, math.pi / 2, GRAZE) == pytest.approx(0.9)


# -- Readings, timing, noise ------------------------------------------------------------------


def sonars(
    config: SonarConfig, world: World, seed: int = 1, noise_m: float = 0.0
) -> SimulatedSonars:
    return SimulatedSonars(config, world, np.random.default_rng(seed), noise_m=noise_m)


def run(s: SimulatedSonars, seconds: float, dt: float = 0.02) -> list[RangeSample]:
    out: list[RangeSample] = []
    for k in range(round(seconds / dt) + 1):
        out.extend(s.samples(truth(k * dt)))
    return out


def test_no_echo_is_reported_as_max_without_echo() -> None:
    config = SonarConfig(ring=SonarRing(mounts=(AHEAD,)), noise_m=0.0)
    (first, *_) = run(sonars(config, World()), 0.0)
    assert first == RangeSample(time_s=0.0, sensor_id=0, distance_m=2.0, echo=False)


def test_too_close_reads_the_minimum() -> None:
    config = SonarConfig(ring=SonarRing(mounts=(AHEAD,)), noise_m=0.0)
    world = World([Circle(n_m=0.21, e_m=0.0, radius_m=0.2)])
    (first, *_) = run(sonars(config, world), 0.0)
    assert first.echo and first.distance_m == pytest.approx(0.02)


def test_the_default_ring_fires_in_three_staggered_slots() -> None:
    config = default_sonar(DifferentialDrive())
    # ids 0..6 look at -60, -30, 0, 30, 60, -90, 90 degrees.
    assert config.schedule() == ((0, 3), (1, 4), (2, 5, 6))
    assert config.cycle_s == pytest.approx(0.18)
    samples = run(sonars(config, World()), 1.0)
    times: dict[int, list[float]] = {}
    for s in samples:
        times.setdefault(s.sensor_id, []).append(s.time_s)
    for sid, ts in times.items():
        gaps = np.diff(ts)
        # 180 ms cycle on a 20 ms board step: 180 or 200 ms between readings, never < 60 ms.
        assert all(0.16 <= g <= 0.2 + 1e-9 for g in gaps), (sid, gaps)
    # Slot k's first reading at the first step at or after k * 60 ms.
    first = {sid: ts[0] for sid, ts in times.items()}
    assert first == pytest.approx({0: 0.0, 3: 0.0, 1: 0.06, 4: 0.06, 2: 0.12, 5: 0.12, 6: 0.12})
    # Readings come out in time order.
    assert [s.time_s for s in samples] == sorted(s.time_s for s in samples)


def test_one_at_a_time_gives_each_of_seven_a_reading_every_420_ms() -> None:
    config = SonarConfig(
        ring=default_sonar(DifferentialDrive()).ring, group_separation_rad=math.tau
    )
    assert len(config.schedule()) == 7
    assert config.cycle_s == pytest.approx(0.42)
    samples = run(sonars(config, World()), 0.84, dt=0.06)
    assert [s.sensor_id for s in samples] == [0, 1, 2, 3, 4, 5, 6] * 2 + [0]


def test_a_long_step_takes_every_due_slot_once() -> None:
    config = default_sonar(DifferentialDrive())
    s = sonars(config, World())
    assert len(s.samples(truth(0.0))) == 2
    # Slots at 0.06 ... 0.48 (8 slots of 2, 3, 2, 2, 3, 2, 2, 3 sensors), all stamped 0.5.
    late = s.samples(truth(0.5))
    assert len(late) == 19 and {r.time_s for r in late} == {0.5}
    assert len(s.samples(truth(0.5))) == 0


def test_slots_shorter_than_60_ms_are_refused() -> None:
    with pytest.raises(ValueError, match="slot_s"):
        SonarConfig(ring=SonarRing(mounts=(AHEAD,)), slot_s=0.05)


def test_noise_is_seeded_and_deterministic() -> None:
    config = SonarConfig(ring=SonarRing(mounts=(AHEAD,)), noise_m=0.01)
    world = World([Circle(n_m=1.5, e_m=0.0, radius_m=0.2)])
    a = run(sonars(config, world, seed=7), 2.0)
    b = run(sonars(config, world, seed=7), 2.0)
    c = run(sonars(config, world, seed=8), 2.0)
    assert a == b
    assert a != c
    d = np.array([s.distance_m for s in a])
    assert abs(d.mean() - 1.3) < 0.01 and 0.005 < d.std() < 0.02


def test_the_profile_noise_applies_unless_the_config_sets_its_own() -> None:
    world = World([Circle(n_m=1.5, e_m=0.0, radius_m=0.2)])
    inherit = SonarConfig(ring=SonarRing(mounts=(AHEAD,)))
    assert len({s.distance_m for s in run(sonars(inherit, world, noise_m=0.0), 1.0)}) == 1
    assert len({s.distance_m for s in run(sonars(inherit, world, noise_m=0.01), 1.0)}) > 1
    own = SonarConfig(ring=SonarRing(mounts=(AHEAD,)), noise_m=0.0)
    assert len({s.distance_m for s in run(sonars(own, world, noise_m=0.01), 1.0)}) == 1


def test_crosstalk_from_a_neighbour_fired_together() -> None:
    # Two sonars 20° apart fired together; only the first has a post in its cone. The
    # second hears the first's echo inside its receiving cone (±30°): half the path.
    a = SonarMount(sensor_id=0, forward_m=0.0, right_m=0.0, yaw_rad=0.0)
    b = SonarMount(sensor_id=1, forward_m=0.0, right_m=0.1, yaw_rad=math.radians(20.0))
    world = World([Circle(n_m=1.0, e_m=0.0, radius_m=0.05)])
    ring = SonarRing(mounts=(a, b))
    quiet = sonars(SonarConfig(ring=ring, noise_m=0.0, group_separation_rad=0.0), world)
    first = quiet.samples(truth(0.0))
    assert [(s.sensor_id, s.echo) for s in first] == [(0, True), (1, False)]
    noisy = SonarConfig(ring=ring, noise_m=0.0, group_separation_rad=0.0, crosstalk=True)
    (ra, rb) = sonars(noisy, world).samples(truth(0.0))
    back = math.hypot(0.95 - 0.0, 0.0 - 0.1)
    assert ra.distance_m == pytest.approx(0.95)
    assert rb.echo and rb.distance_m == pytest.approx(0.5 * (0.95 + back))
    # Staggered (the default 90° separation: separate slots), no crosstalk.
    staggered = sonars(SonarConfig(ring=ring, noise_m=0.0, crosstalk=True), world)
    assert [s.echo for s in run(staggered, 0.06, dt=0.06)] == [True, False]


# -- Faults ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kind", "expected"),
    [
        (FaultKind.STUCK_ZERO, (0.0, True)),
        (FaultKind.STUCK_MAX, (2.0, False)),
        (FaultKind.NAN, (math.nan, True)),
        (FaultKind.SILENT, None),
    ],
)
def test_a_fault_starts_at_its_time(kind: FaultKind, expected: tuple[float, bool] | None) -> None:
    ring = SonarRing(mounts=(AHEAD,))
    config = SonarConfig(
        ring=ring, noise_m=0.0, faults=(SonarFault(sensor_id=0, kind=kind, from_s=0.3),)
    )
    world = World([Circle(n_m=1.5, e_m=0.0, radius_m=0.2)])
    samples = run(sonars(config, world), 0.6, dt=0.06)
    before = [s for s in samples if s.time_s < 0.3 - 1e-9]
    after = [s for s in samples if s.time_s >= 0.3 - 1e-9]
    assert [s.distance_m for s in before] == pytest.approx([1.3] * 5)
    if expected is None:
        assert after == []
        return
    distance, echo = expected
    assert len(after) == 6
    for s in after:
        assert s.echo is echo
        assert s.distance_m == distance or (math.isnan(distance) and math.isnan(s.distance_m))


def test_a_fault_on_a_sensor_the_ring_has_not_is_refused() -> None:
    with pytest.raises(ValueError, match="sonar 9"):
        SonarConfig(
            ring=SonarRing(mounts=(AHEAD,)),
            faults=(SonarFault(sensor_id=9, kind=FaultKind.SILENT),),
        )


# -- The [sonar] table -----------------------------------------------------------------------

W = "s.toml: [sonar]"


def test_an_empty_table_is_the_default_ring_of_the_footprint() -> None:
    model = DifferentialDrive()
    config = parse_sonar_table({}, model, W)
    assert config.ring == default_ring(model.length_m, model.width_m)
    assert config.noise_m is None and not config.crosstalk and config.faults == ()
    assert config.slot_s == pytest.approx(0.06)


def test_ackermann_mounts_are_about_the_rear_axle() -> None:
    model = Ackermann()
    config = parse_sonar_table({"max_m": 3.0}, model, W)
    plain = default_ring(model.length_m, model.width_m, 3.0)
    offset = Footprint.of(model).forward_offset_m
    assert offset > 0
    for got, ref in zip(config.ring.mounts, plain.mounts, strict=True):
        assert got.forward_m == pytest.approx(ref.forward_m + offset)
        assert got.max_m == 3.0


def test_count_and_layout_place_sonars_on_the_footprint_edge() -> None:
    model = DifferentialDrive()
    front = parse_sonar_table({"count": 5, "layout": "front"}, model, W).ring
    assert [round(math.degrees(m.yaw_rad)) for m in front.mounts] == [-90, -45, 0, 45, 90]
    assert [m.orientation for m in front.mounts] == [6, 7, 0, 1, 2]
    ahead = front.mounts[2]
    assert (ahead.forward_m, ahead.right_m) == pytest.approx((model.length_m / 2, 0.0))
    ring = parse_sonar_table({"count": 8, "layout": "ring"}, model, W).ring
    assert [m.orientation for m in ring.mounts] == [0, 1, 2, 3, 4, 5, 6, 7]


def test_explicit_mounts_and_faults() -> None:
    table: dict[str, Any] = {
        "mounts": [
            {"id": 3, "forward_m": 0.25, "right_m": 0.0, "yaw_deg": 0.0},
            {"id": 4, "forward_m": 0.2, "right_m": 0.2, "yaw_deg": 90.0, "max_m": 4.0},
        ],
        "noise_m": 0.005,
        "crosstalk": True,
        "slot_ms": 70,
        "group_separation_deg": 180,
        "grazing_deg": 60,
        "faults": [{"id": 4, "kind": "stuck_zero", "from_s": 12.5}],
    }
    config = parse_sonar_table(table, DifferentialDrive(), W)
    assert [m.sensor_id for m in config.ring.mounts] == [3, 4]
    assert config.ring.mounts[1].max_m == 4.0 and config.ring.mounts[0].max_m == 2.0
    assert config.noise_m == 0.005 and config.crosstalk
    assert config.slot_s == pytest.approx(0.07)
    assert config.schedule() == ((3,), (4,))
    assert config.grazing_rad == pytest.approx(math.radians(60.0))
    assert config.faults == (SonarFault(sensor_id=4, kind=FaultKind.STUCK_ZERO, from_s=12.5),)


@pytest.mark.parametrize(
    ("table", "match"),
    [
        ({"colour": 1}, r"\[sonar\] colour: unknown key"),
        ({"max_m": 5.0}, r"\[sonar\] max_m: must be in"),
        ({"max_m": "far"}, r"\[sonar\] max_m: must be a number"),
        ({"slot_ms": 40}, r"\[sonar\] slot_ms"),
        ({"count": 0}, r"\[sonar\] count"),
        ({"layout": "star"}, r"\[sonar\] layout"),
        ({"crosstalk": 1}, r"\[sonar\] crosstalk"),
        ({"count": 3, "mounts": []}, r"\[sonar\] mounts"),
        ({"mounts": [{"forward_m": 0.0, "right_m": 0.0}]}, r"mounts\[0\]\.yaw_deg: is required"),
        (
            {"mounts": [{"forward_m": 0.0, "right_m": 0.0, "yaw_deg": 0.0, "x": 1}]},
            r"mounts\[0\]\.x: unknown key",
        ),
        ({"faults": [{"id": 42, "kind": "nan"}]}, r"faults\[0\]\.id"),
        ({"faults": [{"id": 0, "kind": "melted"}]}, r"faults\[0\]\.kind"),
        ({"faults": [{"id": 0, "kind": "nan", "from_s": -1}]}, r"faults\[0\]\.from_s"),
        ({"faults": {"id": 0}}, r"\[sonar\] faults"),
    ],
)
def test_bad_tables_name_the_key(table: dict[str, Any], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        parse_sonar_table(table, DifferentialDrive(), W)
    with pytest.raises(ValueError, match=r"^s\.toml: \[sonar\]"):
        parse_sonar_table(table, DifferentialDrive(), W)
