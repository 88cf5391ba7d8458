"""The fence: geometry of polygons and circles, fence plans refused naming the item, and
the vehicle's breach actions and arming check, closed loop on the simulated board.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import ORIGIN
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot.fence import Fence, FenceCircle, FencePolygon
from autopilot.geodesy import LocalFrame
from autopilot.mission import MavCmd, MavFrame, Mission, MissionError, MissionItem
from autopilot.modes import ModeNumber
from autopilot.parameters import default_store
from autopilot.vehicle import ArmingRefusedError, Severity, StatusText, Vehicle, VehicleOutput
from autopilot.vehicle_model import DifferentialDrive
from sitl.board import SimulatedBoard
from sitl.sensors import PROFILES
from sitl.world import World

FRAME = LocalFrame(ORIGIN)
PROPERTY = settings(max_examples=300)

INCLUSION = MavCmd.NAV_FENCE_POLYGON_VERTEX_INCLUSION
EXCLUSION = MavCmd.NAV_FENCE_POLYGON_VERTEX_EXCLUSION
CIRCLE_IN = MavCmd.NAV_FENCE_CIRCLE_INCLUSION
CIRCLE_OUT = MavCmd.NAV_FENCE_CIRCLE_EXCLUSION


def point(
    command: int, n: float, e: float, p1: float = 0.0, frame: int = MavFrame.GLOBAL
) -> MissionItem:
    lat, lon, _ = FRAME.to_geodetic(n, e, 0.0)
    return MissionItem(command=command, frame=frame, param1=p1, x=lat, y=lon)


def polygon(command: int, *vertices: tuple[float, float]) -> list[MissionItem]:
    return [point(command, n, e, float(len(vertices))) for n, e in vertices]


def circle(command: int, n: float, e: float, radius_m: float) -> MissionItem:
    return point(command, n, e, radius_m)


def fence(*items: MissionItem | list[MissionItem]) -> Fence:
    flat: list[MissionItem] = []
    for item in items:
        flat.extend(item if isinstance(item, list) else [item])
    return Fence.from_mission(Mission.from_items(flat), FRAME)


SQUARE = ((0.0, 0.0), (20.0, 0.0), (20.0, 20.0), (0.0, 20.0))
# A U opening north: the notch 5 < e < 15, n > 5 is outside.
U_SHAPE = (
    *((0.0, 0.0), (20.0, 0.0), (20.0, 5.0), (5.0, 5.0)),
    *((5.0, 15.0), (20.0, 15.0), (20.0, 20.0), (0.0, 20.0)),
)


# -- geometry --------------------------------------------------------------------------------------


def test_square_inclusion_polygon() -> None:
    f = fence(polygon(INCLUSION, *SQUARE))
    assert f.breach(10.0, 10.0) is None
    assert f.breach(0.5, 19.5) is None
    for n, e in ((-1.0, 10.0), (21.0, 10.0), (10.0, -0.1), (10.0, 20.1), (30.0, 30.0)):
        assert f.breach(n, e) == "outside inclusion polygon 1"
    vertices = f.inclusion_polygons[0].vertices_ne_m
    flat = [x for vertex in vertices for x in vertex]
    assert flat == pytest.approx([x for vertex in SQUARE for x in vertex], abs=1e-6)


def test_concave_polygon() -> None:
    f = fence(polygon(INCLUSION, *U_SHAPE))
    for inside in ((2.0, 10.0), (10.0, 2.0), (18.0, 2.0), (18.0, 18.0), (4.0, 10.0)):
        assert f.breach(*inside) is None, inside
    for notch in ((10.0, 10.0), (6.0, 6.0), (19.0, 14.0)):
        assert f.breach(*notch) == "outside inclusion polygon 1", notch
    out = fence(polygon(EXCLUSION, *U_SHAPE))
    assert out.breach(10.0, 10.0) is None  # in the notch: outside the exclusion zone
    assert out.breach(2.0, 10.0) == "inside exclusion polygon 1"


def test_circles() -> None:
    f = fence(circle(CIRCLE_IN, 0.0, 0.0, 10.0), circle(CIRCLE_OUT, 5.0, 0.0, 2.0))
    assert f.breach(-5.0, 0.0) is None
    assert f.breach(0.0, 9.9) is None
    assert f.breach(0.0, 10.1) == "outside inclusion circle 1"
    assert f.breach(5.0, 1.9) == "inside exclusion circle 1"
    assert f.breach(5.0, 2.1) is None
    assert f.inclusion_circles[0].radius_m == 10.0


def test_margins_move_every_boundary_towards_the_allowed_area() -> None:
    f = fence(
        polygon(INCLUSION, (-50.0, -50.0), (50.0, -50.0), (50.0, 50.0), (-50.0, 50.0)),
        circle(CIRCLE_IN, 0.0, 0.0, 40.0),
        polygon(EXCLUSION, (10.0, 10.0), (20.0, 10.0), (20.0, 20.0), (10.0, 20.0)),
        circle(CIRCLE_OUT, -20.0, 0.0, 5.0),
    )
    m = 2.0
    cases = {
        (0.0, 38.5): "outside inclusion circle 1",  # 1.5 m from the edge
        (0.0, 37.5): None,
        (15.0, 8.5): "inside exclusion polygon 1",  # 1.5 m outside the square
        (15.0, 7.5): None,
        (21.4, 21.4): "inside exclusion polygon 1",  # 1.98 m from the corner
        (21.5, 21.5): None,  # 2.12 m from it
        (-20.0, 6.5): "inside exclusion circle 1",
        (-20.0, 7.5): None,
    }
    for (n, e), why in cases.items():
        assert f.breach(n, e, margin_m=m) == why, (n, e)
    square = fence(polygon(INCLUSION, *SQUARE))
    assert square.breach(1.0, 10.0, margin_m=0.5) is None
    assert square.breach(1.0, 10.0, margin_m=1.5) == "outside inclusion polygon 1"
    assert square.breach(10.0, 10.0, margin_m=9.9) is None
    assert square.breach(10.0, 10.0, margin_m=10.1) is not None  # the whole square is margin


def test_inside_every_inclusion_zone_and_outside_every_exclusion_zone() -> None:
    f = fence(
        polygon(INCLUSION, *SQUARE),
        polygon(INCLUSION, (10.0, 10.0), (30.0, 10.0), (30.0, 30.0), (10.0, 30.0)),
        circle(CIRCLE_OUT, 15.0, 15.0, 1.0),
        circle(CIRCLE_OUT, 12.0, 18.0, 1.0),
    )
    assert len(f.inclusion_polygons) == 2
    assert f.breach(18.0, 12.0) is None  # in the overlap
    assert f.breach(5.0, 5.0) == "outside inclusion polygon 2"
    assert f.breach(25.0, 25.0) == "outside inclusion polygon 1"
    assert f.breach(15.0, 15.5) == "inside exclusion circle 1"
    assert f.breach(12.0, 18.5) == "inside exclusion circle 2"


def test_consecutive_polygons_of_the_same_count_are_separate() -> None:
    a = ((0.0, 0.0), (1.0, 0.0), (0.0, 1.0))
    b = ((5.0, 5.0), (6.0, 5.0), (5.0, 6.0))
    f = fence(polygon(EXCLUSION, *a), polygon(EXCLUSION, *b))
    assert [p.first_index for p in f.exclusion_polygons] == [0, 3]
    assert f.breach(0.2, 0.2) == "inside exclusion polygon 1"
    assert f.breach(5.2, 5.2) == "inside exclusion polygon 2"
    assert f.breach(3.0, 3.0) is None


def test_the_return_point_is_kept_and_an_empty_fence_is_never_breached() -> None:
    f = fence(point(MavCmd.NAV_FENCE_RETURN_POINT, 3.0, 4.0), circle(CIRCLE_IN, 0.0, 0.0, 9.0))
    assert f.return_point_ne_m == pytest.approx((3.0, 4.0), abs=1e-6)
    empty = Fence.from_mission(Mission(), FRAME)
    assert empty.empty and empty.breach(1e6, -1e6) is None
    with pytest.raises(ValueError):
        f.breach(math.nan, 0.0)
    with pytest.raises(ValueError):
        f.breach(0.0, 0.0, margin_m=-1.0)


def winding_number(vertices: tuple[tuple[float, float], ...], n: float, e: float) -> int:
    """A reference point-in-polygon test (Sunday's winding number)."""
    wn = 0
    for i in range(len(vertices)):
        (n0, e0), (n1, e1) = vertices[i - 1], vertices[i]
        side = (e1 - e0) * (n - n0) - (e - e0) * (n1 - n0)
        if n0 <= n < n1 and side > 0:
            wn += 1
        elif n1 <= n < n0 and side < 0:
            wn -= 1
    return wn


@st.composite
def star_polygons(draw: st.DrawFn) -> tuple[tuple[float, float], ...]:
    """Simple, generally concave polygons: vertices at increasing angles around the origin."""
    count = draw(st.integers(min_value=3, max_value=12))
    cuts = sorted(draw(st.lists(st.floats(0.0, 1.0), min_size=count, max_size=count)))
    angles = [2.0 * math.pi * (k + c) / count for k, c in enumerate(cuts)]
    radii = draw(st.lists(st.floats(1.0, 50.0), min_size=count, max_size=count))
    return tuple((r * math.cos(a), r * math.sin(a)) for r, a in zip(radii, angles, strict=True))


@pytest.mark.slow
@PROPERTY
@given(star_polygons(), st.floats(-60.0, 60.0), st.floats(-60.0, 60.0))
def test_polygon_containment_matches_the_winding_number(
    vertices: tuple[tuple[float, float], ...], n: float, e: float
) -> None:
    zone = FencePolygon(vertices_ne_m=vertices, first_index=0)
    if zone.boundary_distance_m(n, e) < 1e-6:
        return  # on an edge either answer is right
    assert zone.contains(n, e) == (winding_number(vertices, n, e) != 0)


@pytest.mark.slow
@PROPERTY
@given(star_polygons(), st.floats(-60.0, 60.0), st.floats(-60.0, 60.0), st.floats(0.0, 10.0))
def test_a_margin_only_adds_breaches(
    vertices: tuple[tuple[float, float], ...], n: float, e: float, margin: float
) -> None:
    zone = FencePolygon(vertices_ne_m=vertices, first_index=0)
    ring = FenceCircle(center_n_m=1.0, center_e_m=-2.0, radius_m=20.0, index=0)
    for f in (Fence(inclusion_polygons=(zone,)), Fence(exclusion_circles=(ring,))):
        if f.breach(n, e) is not None:
            assert f.breach(n, e, margin_m=margin) is not None


# -- bad fence plans ------------------------------------------------------------------------------


def refused(*items: MissionItem | list[MissionItem]) -> MissionError:
    with pytest.raises(MissionError) as info:
        fence(*items)
    return info.value


def test_a_vertex_with_another_count_is_refused() -> None:
    items = polygon(INCLUSION, *SQUARE)
    items[2] = point(INCLUSION, 20.0, 20.0, 3.0)
    error = refused(items)
    assert (error.index, error.field) == (2, "param1")
    assert str(error).startswith("item 2: ")


def test_a_polygon_that_ends_early_is_refused() -> None:
    short = polygon(INCLUSION, *SQUARE)[:3]
    error = refused(short, circle(CIRCLE_IN, 0.0, 0.0, 50.0))
    assert (error.index, error.field) == (0, "param1")
    assert "3 of its 4" in error.detail
    assert refused(circle(CIRCLE_IN, 0.0, 0.0, 50.0), short).index == 1  # at the end
    # An exclusion vertex does not complete an inclusion polygon.
    mixed = [*short, point(EXCLUSION, 0.0, 20.0, 4.0)]
    assert refused(mixed).index == 0


@pytest.mark.parametrize("count", [0.0, 1.0, 2.0, -3.0, 3.5, math.nan])
def test_polygons_need_a_whole_count_of_three_or_more(count: float) -> None:
    items = [point(EXCLUSION, n, e, count) for n, e in SQUARE[:3]]
    error = refused(items)
    assert (error.index, error.field) == (0, "param1")


def test_a_polygon_without_area_is_refused() -> None:
    error = refused(polygon(INCLUSION, (0.0, 0.0), (5.0, 5.0), (10.0, 10.0)))
    assert (error.index, error.field) == (0, "position")


@pytest.mark.parametrize("radius", [0.0, -5.0, math.nan])
def test_a_circle_needs_a_positive_radius(radius: float) -> None:
    error = refused(polygon(INCLUSION, *SQUARE), circle(CIRCLE_OUT, 5.0, 5.0, radius))
    assert (error.index, error.field) == (4, "param1")


def test_fence_items_need_a_global_frame_and_a_real_position() -> None:
    local = point(CIRCLE_IN, 0.0, 0.0, 10.0, frame=MavFrame.MISSION)
    error = refused(circle(CIRCLE_OUT, 1.0, 1.0, 1.0), local)
    assert (error.index, error.field) == (1, "frame")
    zero = MissionItem(command=CIRCLE_OUT, frame=MavFrame.GLOBAL, param1=3.0, x=0.0, y=0.0)
    error = refused(circle(CIRCLE_OUT, 1.0, 1.0, 1.0), zero)
    assert (error.index, error.field) == (1, "position")
    lost = MissionItem(command=CIRCLE_OUT, frame=MavFrame.GLOBAL, param1=3.0, x=math.nan, y=1.0)
    error = refused(circle(CIRCLE_OUT, 1.0, 1.0, 1.0), lost)
    assert (error.index, error.field) == (1, "position")


def test_other_commands_and_a_second_return_point_are_refused() -> None:
    waypoint = point(MavCmd.NAV_WAYPOINT, 5.0, 5.0)
    error = refused(circle(CIRCLE_IN, 0.0, 0.0, 9.0), waypoint)
    assert (error.index, error.field) == (1, "command")
    back = point(MavCmd.NAV_FENCE_RETURN_POINT, 1.0, 1.0)
    error = refused(back, circle(CIRCLE_IN, 0.0, 0.0, 9.0), back)
    assert (error.index, error.field) == (2, "command")


# -- the vehicle ---------------------------------------------------------------------------------

MODEL = DifferentialDrive()
FENCE_20M = Mission.from_items([circle(CIRCLE_IN, 0.0, 0.0, 20.0)])


class Loop:
    """The vehicle and a simulated board with ideal sensors in an empty world."""

    def __init__(self, **params: float) -> None:
        store = default_store()
        store.update({"FENCE_ENABLE": 1, **params})
        self.vehicle = Vehicle(MODEL, ORIGIN, store)
        self.board = SimulatedBoard(
            MODEL, World(), self.vehicle.frame, PROFILES["ideal"], np.random.default_rng(1)
        )
        self.now = 0.0
        self.dt = 0.02
        self.texts: list[StatusText] = []
        self.log: list[tuple[float, VehicleOutput]] = []

    def run(self, duration_s: float) -> None:
        for _ in range(round(duration_s / self.dt)):
            self.vehicle.handle_samples(self.board.samples())
            out = self.vehicle.step(self.now)
            self.log.append((self.now, out))
            self.texts.extend(self.vehicle.take_status_texts())
            self.board.apply(out.setpoint)
            self.board.advance(self.dt)
            self.now += self.dt

    def go(self, n: float, e: float) -> None:
        """Start in GUIDED towards (n, e)."""
        self.run(0.2)
        self.vehicle.set_mode(ModeNumber.GUIDED, self.now)
        self.vehicle.arm(self.now)
        self.vehicle.set_guided_target(n, e, self.now)

    def north_m(self) -> float:
        return self.board.truth().n_m

    def said(self, words: str) -> list[StatusText]:
        return [t for t in self.texts if words in t.text]


def test_breach_holds_inside_the_fence() -> None:
    loop = Loop(FENCE_ACTION=2)  # FENCE_MARGIN 2 m by default
    loop.vehicle.set_fence(FENCE_20M)
    loop.go(40.0, 0.0)
    loop.run(25.0)
    v = loop.vehicle
    assert v.mode == ModeNumber.HOLD
    said = loop.said("Fence")
    assert [(t.severity, t.text) for t in said] == [
        (Severity.CRITICAL, "Fence breach: outside inclusion circle 1, HOLD")
    ]
    guided_from = next(t for t, out in loop.log if out.mode == ModeNumber.GUIDED)
    at_breach = next(t for t, out in loop.log if t > guided_from and out.mode == ModeNumber.HOLD)
    assert said[0].time_s == pytest.approx(at_breach)
    assert 17.5 < loop.north_m() < 20.0  # stopped before the fence itself
    assert abs(loop.board.truth().speed_mps) < 0.05
    assert v.fence_breach == "outside inclusion circle 1"
    assert v.failsafe_active and v.active_failsafes == ("fence",)


def test_breach_rtl_goes_home_and_the_breach_clears() -> None:
    loop = Loop(FENCE_ACTION=1)
    loop.vehicle.set_fence(FENCE_20M)
    loop.go(40.0, 0.0)
    loop.run(60.0)
    assert loop.vehicle.mode == ModeNumber.RTL
    assert [t.text for t in loop.said("Fence")] == [
        "Fence breach: outside inclusion circle 1, RTL",
        "Fence breach cleared",
    ]
    truth = loop.board.truth()
    assert math.hypot(truth.n_m, truth.e_m) < 0.5
    assert not loop.vehicle.failsafe_active


@pytest.mark.slow
def test_report_only_keeps_driving_and_reports_once_per_breach() -> None:
    loop = Loop(FENCE_ACTION=0, FENCE_MARGIN=0.0)
    loop.vehicle.set_fence(FENCE_20M)
    loop.go(30.0, 0.0)
    loop.run(25.0)
    assert loop.vehicle.mode == ModeNumber.GUIDED
    assert loop.north_m() == pytest.approx(30.0, abs=0.5)
    loop.vehicle.set_guided_target(0.0, 0.0, loop.now)
    loop.run(20.0)
    loop.vehicle.set_guided_target(0.0, 25.0, loop.now)
    loop.run(20.0)
    assert [t.text for t in loop.said("Fence")] == [
        "Fence breach: outside inclusion circle 1",
        "Fence breach cleared",
        "Fence breach: outside inclusion circle 1",
    ]


def test_a_disabled_fence_does_nothing() -> None:
    loop = Loop(FENCE_ENABLE=0, FENCE_ACTION=2)
    loop.vehicle.set_fence(FENCE_20M)
    loop.go(30.0, 0.0)
    loop.run(25.0)
    assert loop.vehicle.mode == ModeNumber.GUIDED
    assert loop.said("Fence") == []
    assert loop.vehicle.fence_breach is None and not loop.vehicle.failsafe_active


def test_arming_is_refused_outside_the_fence() -> None:
    loop = Loop()
    v = loop.vehicle
    v.set_fence(Mission.from_items([circle(CIRCLE_OUT, 1.0, 0.0, 3.0)]))
    loop.run(0.2)
    with pytest.raises(ArmingRefusedError) as info:
        v.arm(loop.now)
    assert str(info.value) == "PreArm: Fence breached: inside exclusion circle 1"
    assert v.fence_breach == "inside exclusion circle 1"  # seen while disarmed too
    assert loop.said("Fence") == []  # but not announced: nothing was done
    v.params.set("FENCE_ENABLE", 0)
    v.arm(loop.now)
    assert v.armed
    v.disarm(loop.now)
    v.params.set("FENCE_ENABLE", 1)
    v.set_fence(Mission.from_items([circle(CIRCLE_OUT, 10.0, 0.0, 3.0)]))
    v.arm(loop.now)  # out of the zone now (and more than the margin away)
    assert v.armed


def test_a_bad_fence_is_refused_and_the_old_one_kept() -> None:
    loop = Loop()
    v = loop.vehicle
    v.set_fence(FENCE_20M)
    with pytest.raises(MissionError) as info:
        v.set_fence(Mission.from_items(polygon(INCLUSION, *SQUARE)[:3]))
    assert info.value.index == 0
    assert v.fence is not None and len(v.fence.inclusion_circles) == 1
    v.set_fence(Mission())  # cleared
    assert v.fence is None
