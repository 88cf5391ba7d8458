"""Tests of autopilot.geodesy (geodetic ↔ NED) and autopilot.angles (wrapping).

The round trips alone cannot catch a frame that is consistently wrong (swapped
axes, ENU handed out as NED), so the conversion is also checked against an
independent closed-form WGS84 → ECEF → NED computation and against geodesics
from pyproj's ``Geod`` (1 km north, 1 km east, with the curvature drop).
"""

from __future__ import annotations

import math

import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from pyproj import Geod

from autopilot.angles import TWO_PI, wrap_2pi, wrap_pi
from autopilot.geodesy import GeoPoint, LocalFrame

# Deterministic: every run draws the same examples, and nothing is written to disk.
PROPERTY = settings(max_examples=200)

WGS84_A_M = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)
GEOD = Geod(ellps="WGS84")

origin_lats = st.floats(min_value=-85.0, max_value=85.0)
lons = st.floats(min_value=-180.0, max_value=180.0)
origin_alts = st.floats(min_value=-100.0, max_value=3000.0)
horizontal_ranges = st.floats(min_value=0.0, max_value=20_000.0)
bearings_deg = st.floats(min_value=0.0, max_value=360.0, exclude_max=True)
vertical_offsets = st.floats(min_value=-500.0, max_value=500.0)


def _radii_m(lat_deg: float) -> tuple[float, float]:
    """Meridian (M) and prime-vertical (N) radii of curvature of WGS84 at ``lat_deg``."""
    s2 = math.sin(math.radians(lat_deg)) ** 2
    w = math.sqrt(1.0 - WGS84_E2 * s2)
    return WGS84_A_M * (1.0 - WGS84_E2) / w**3, WGS84_A_M / w


def _ecef_m(lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
    phi, lam = math.radians(lat_deg), math.radians(lon_deg)
    _, N = _radii_m(lat_deg)
    return (
        (N + alt_m) * math.cos(phi) * math.cos(lam),
        (N + alt_m) * math.cos(phi) * math.sin(lam),
        (N * (1.0 - WGS84_E2) + alt_m) * math.sin(phi),
    )


def _reference_ned_m(origin: GeoPoint, lat: float, lon: float, alt: float) -> tuple[float, ...]:
    """Closed-form NED of a point, written independently of the module (no pyproj)."""
    x0, y0, z0 = _ecef_m(origin.lat_deg, origin.lon_deg, origin.alt_m)
    x, y, z = _ecef_m(lat, lon, alt)
    dx, dy, dz = x - x0, y - y0, z - z0
    phi, lam = math.radians(origin.lat_deg), math.radians(origin.lon_deg)
    sp, cp, sl, cl = math.sin(phi), math.cos(phi), math.sin(lam), math.cos(lam)
    n = -sp * cl * dx - sp * sl * dy + cp * dz
    e = -sl * dx + cl * dy
    d = -(cp * cl * dx + cp * sl * dy + sp * dz)
    return n, e, d


def _geodetic_error_m(lat_deg: float, a: tuple[float, float, float], b: tuple[float, ...]) -> float:
    """Distance in metres between two nearby geodetic points (lat, lon, alt)."""
    M, N = _radii_m(lat_deg)
    dlat = math.radians(a[0] - b[0])
    dlon = math.radians((a[1] - b[1] + 180.0) % 360.0 - 180.0)
    north = dlat * (M + a[2])
    east = dlon * (N + a[2]) * math.cos(math.radians(lat_deg))
    return math.sqrt(north**2 + east**2 + (a[2] - b[2]) ** 2)


def _nearby(
    origin: GeoPoint, range_m: float, bearing_deg: float, dz_m: float
) -> tuple[float, float, float]:
    """A geodetic point ``range_m`` from the origin along a geodesic, ``dz_m`` above it."""
    lon, lat, _ = GEOD.fwd(origin.lon_deg, origin.lat_deg, bearing_deg, range_m)
    return float(lat), float(lon), origin.alt_m + dz_m


# -- GeoPoint ---------------------------------------------------------------------


@pytest.mark.parametrize(
    ("lat", "lon", "alt"),
    [
        (90.000001, 0.0, 0.0),
        (-90.000001, 0.0, 0.0),
        (0.0, 180.000001, 0.0),
        (0.0, -180.000001, 0.0),
        (math.nan, 0.0, 0.0),
        (0.0, math.nan, 0.0),
        (0.0, 0.0, math.nan),
        (math.inf, 0.0, 0.0),
        (0.0, -math.inf, 0.0),
        (0.0, 0.0, math.inf),
        (0.0, 0.0, -math.inf),
    ],
)
def test_geopoint_rejects_out_of_range_and_non_finite(lat: float, lon: float, alt: float) -> None:
    with pytest.raises(ValueError):
        GeoPoint(lat_deg=lat, lon_deg=lon, alt_m=alt)


@pytest.mark.parametrize(
    ("lat", "lon"), [(90.0, 180.0), (-90.0, -180.0), (0.0, 0.0), (-33.9, 151.2)]
)
def test_geopoint_accepts_the_closed_range(lat: float, lon: float) -> None:
    point = GeoPoint(lat_deg=lat, lon_deg=lon, alt_m=-50.0)
    assert (point.lat_deg, point.lon_deg, point.alt_m) == (lat, lon, -50.0)


# -- LocalFrame: fixed geometry ------------------------------------------------------


@pytest.mark.slow
@PROPERTY
@given(lat=origin_lats, lon=lons, alt=origin_alts)
def test_origin_is_zero_and_up_is_negative_down(lat: float, lon: float, alt: float) -> None:
    origin = GeoPoint(lat_deg=lat, lon_deg=lon, alt_m=alt)
    frame = LocalFrame(origin)
    assert all(abs(c) < 1e-6 for c in frame.point_to_ned(origin))
    n, e, d = frame.to_ned(lat, lon, alt + 10.0)
    assert abs(n) < 1e-6 and abs(e) < 1e-6
    assert d == pytest.approx(-10.0, abs=1e-6)


@PROPERTY
@given(lat=origin_lats, lon=lons)
def test_one_km_north_is_plus_n_and_below_the_tangent_plane(lat: float, lon: float) -> None:
    frame = LocalFrame(GeoPoint(lat_deg=lat, lon_deg=lon, alt_m=0.0))
    lon2, lat2, _ = GEOD.fwd(lon, lat, 0.0, 1000.0)
    n, e, d = frame.to_ned(lat2, lon2, 0.0)
    M, _ = _radii_m(lat)
    assert n == pytest.approx(1000.0, abs=0.003)
    assert abs(e) < 0.003
    # Earth curvature: the surface 1 km away lies n²/(2M) below the tangent plane (+down).
    assert d == pytest.approx(1000.0**2 / (2.0 * M), abs=0.002)
    assert 0.07 < d < 0.09


@PROPERTY
@given(lat=origin_lats, lon=lons)
def test_one_km_east_is_plus_e(lat: float, lon: float) -> None:
    frame = LocalFrame(GeoPoint(lat_deg=lat, lon_deg=lon, alt_m=0.0))
    lon2, lat2, _ = GEOD.fwd(lon, lat, 90.0, 1000.0)
    n, e, d = frame.to_ned(lat2, lon2, 0.0)
    _, N = _radii_m(lat)
    assert e == pytest.approx(1000.0, abs=0.003)
    assert abs(n) < 0.003
    assert d == pytest.approx(1000.0**2 / (2.0 * N), abs=0.002)


def test_hand_checked_directions_near_greenwich() -> None:
    frame = LocalFrame(GeoPoint(lat_deg=51.4779, lon_deg=-0.0015, alt_m=45.0))
    n, e, _ = frame.to_ned(51.4879, -0.0015, 45.0)  # 0.01° north: about 1113 m
    assert n == pytest.approx(1112.6, abs=1.0) and abs(e) < 0.01
    n, e, _ = frame.to_ned(51.4779, -0.0115, 45.0)  # 0.01° west: about 694 m
    assert e == pytest.approx(-694.7, abs=0.5) and n > 0.0  # a parallel bends poleward


# -- LocalFrame: properties ------------------------------------------------------------


@pytest.mark.slow
@PROPERTY
@given(
    lat=origin_lats,
    lon=lons,
    alt=origin_alts,
    range_m=horizontal_ranges,
    bearing=bearings_deg,
    dz=vertical_offsets,
)
def test_to_ned_matches_an_independent_ecef_computation(
    lat: float, lon: float, alt: float, range_m: float, bearing: float, dz: float
) -> None:
    origin = GeoPoint(lat_deg=lat, lon_deg=lon, alt_m=alt)
    point = _nearby(origin, range_m, bearing, dz)
    got = LocalFrame(origin).to_ned(*point)
    want = _reference_ned_m(origin, *point)
    assert math.dist(got, want) < 1e-3


@pytest.mark.slow
@PROPERTY
@given(
    lat=origin_lats,
    lon=lons,
    alt=origin_alts,
    range_m=horizontal_ranges,
    bearing=bearings_deg,
    dz=vertical_offsets,
)
def test_geodetic_to_ned_to_geodetic_round_trip_below_1mm(
    lat: float, lon: float, alt: float, range_m: float, bearing: float, dz: float
) -> None:
    origin = GeoPoint(lat_deg=lat, lon_deg=lon, alt_m=alt)
    frame = LocalFrame(origin)
    point = _nearby(origin, range_m, bearing, dz)
    back = frame.to_geodetic(*frame.to_ned(*point))
    assert _geodetic_error_m(point[0], point, back) < 1e-3


@pytest.mark.slow
@PROPERTY
@given(
    lat=origin_lats,
    lon=lons,
    alt=origin_alts,
    range_m=horizontal_ranges,
    bearing=st.floats(min_value=0.0, max_value=TWO_PI),
    d=vertical_offsets,
)
def test_ned_to_geodetic_to_ned_round_trip_below_1mm(
    lat: float, lon: float, alt: float, range_m: float, bearing: float, d: float
) -> None:
    frame = LocalFrame(GeoPoint(lat_deg=lat, lon_deg=lon, alt_m=alt))
    ned = (range_m * math.cos(bearing), range_m * math.sin(bearing), d)
    back = frame.to_ned(*frame.to_geodetic(*ned))
    assert math.dist(ned, back) < 1e-3


@pytest.mark.slow
@PROPERTY
@given(lat=origin_lats, lon=lons, range_m=horizontal_ranges, bearing=bearings_deg)
def test_horizontal_distance_matches_the_geodesic(
    lat: float, lon: float, range_m: float, bearing: float
) -> None:
    # Straight-line (chord) distance equals the geodesic to well below a metre at 20 km.
    origin = GeoPoint(lat_deg=lat, lon_deg=lon, alt_m=0.0)
    n, e, d = LocalFrame(origin).to_ned(*_nearby(origin, range_m, bearing, 0.0))
    assert math.sqrt(n * n + e * e + d * d) == pytest.approx(range_m, abs=0.01)


def test_round_trip_across_the_antimeridian() -> None:
    frame = LocalFrame(GeoPoint(lat_deg=-16.5, lon_deg=179.9999, alt_m=10.0))
    n, e, d = frame.to_ned(-16.5, -179.9999, 10.0)
    _, N = _radii_m(-16.5)
    # 0.0002° of longitude eastwards, the short way across ±180°: about 21 m.
    assert e == pytest.approx(math.radians(0.0002) * (N + 10.0) * math.cos(math.radians(16.5)))
    assert abs(n) < 0.01 and abs(d) < 0.01
    lat, lon, alt = frame.to_geodetic(n, e, d)
    assert _geodetic_error_m(lat, (lat, lon, alt), (-16.5, -179.9999, 10.0)) < 1e-3


# -- angles ----------------------------------------------------------------------------

angles = st.floats(min_value=-1e6, max_value=1e6)


@PROPERTY
@given(a=angles)
def test_wrap_pi_range_and_equivalence(a: float) -> None:
    w = wrap_pi(a)
    assert -math.pi <= w < math.pi
    # Same direction (the error grows with |a| only through the rounding of a itself).
    assert math.cos(w) == pytest.approx(math.cos(a), abs=1e-9)
    assert math.sin(w) == pytest.approx(math.sin(a), abs=1e-9)


@PROPERTY
@given(a=st.floats(allow_nan=False, allow_infinity=False))
@example(a=math.nextafter(-math.pi, -math.inf))
@example(a=math.pi)
def test_wrap_pi_is_idempotent(a: float) -> None:
    w = wrap_pi(a)
    assert -math.pi <= w < math.pi
    assert wrap_pi(w) == w


@PROPERTY
@given(a=st.floats(min_value=-math.pi, max_value=math.pi, exclude_max=True))
def test_wrap_pi_leaves_an_angle_in_range_unchanged(a: float) -> None:
    assert wrap_pi(a) == a


@pytest.mark.slow
@PROPERTY
@given(a=st.floats(allow_nan=False, allow_infinity=False))
@example(a=-1e-17)
def test_wrap_2pi_range_and_idempotence(a: float) -> None:
    w = wrap_2pi(a)
    assert 0.0 <= w < TWO_PI
    assert wrap_2pi(w) == w


@pytest.mark.parametrize(
    ("a", "want"),
    [
        (math.pi, -math.pi),
        (-math.pi, -math.pi),
        (3.0 * math.pi, -math.pi),
        (math.nextafter(-math.pi, -math.inf), -math.pi),  # rounds onto the excluded +π
        (TWO_PI + 1.0, 1.0),
        (-0.5, -0.5),
        (7.0, 7.0 - TWO_PI),
    ],
)
def test_wrap_pi_edges(a: float, want: float) -> None:
    assert wrap_pi(a) == pytest.approx(want, abs=1e-12)
    assert -math.pi <= wrap_pi(a) < math.pi


@pytest.mark.parametrize(
    ("a", "want"),
    [(-1e-17, 0.0), (TWO_PI, 0.0), (-math.pi / 2, 1.5 * math.pi), (7.0, 7.0 - TWO_PI)],
)
def test_wrap_2pi_edges(a: float, want: float) -> None:
    assert wrap_2pi(a) == pytest.approx(want, abs=1e-12)
    assert 0.0 <= wrap_2pi(a) < TWO_PI


def test_frames_at_one_origin_share_a_transformer_that_outlives_them() -> None:
    """A frame in a reference cycle is freed by the cycle collector; its transformer
    (which owns a ``threading.local``) is the process's, not freed with it (see
    ``autopilot.geodesy._transformer``)."""
    import gc
    import weakref

    origin = GeoPoint(lat_deg=40.95585, lon_deg=-76.8845, alt_m=140.0)

    class Holder:
        frame: LocalFrame

    holder = Holder()
    holder.frame = LocalFrame(origin)
    holder.me = holder  # type: ignore[attr-defined]
    transformer = weakref.ref(holder.frame._transformer)
    gone = weakref.ref(holder)
    del holder
    gc.collect()
    assert gone() is None
    assert transformer() is LocalFrame(origin)._transformer
    other = GeoPoint(lat_deg=41.0, lon_deg=-76.8845, alt_m=140.0)
    assert LocalFrame(other)._transformer is not transformer()
