"""Geodetic ↔ local NED conversion.

Theory of operation
-------------------
The local frame is north-east-down with its origin at a geodetic point (the
EKF origin, normally home). Conversion goes through pyproj: WGS84 geodetic to
geocentric (ECEF), then the topocentric rotation about the origin. That is an
exact rigid transform of the ellipsoid, so there is no flat-earth error at any
range; the round trip is limited only by floating point (well below a
millimetre within tens of kilometres).

pyproj's topocentric step returns east-north-up; this module is the only place
that knows that, and hands out NED.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # imported by the first LocalFrame: a GeoPoint alone does not need pyproj
    from pyproj import Transformer


@dataclass(frozen=True, slots=True, kw_only=True)
class GeoPoint:
    """A WGS84 position: latitude and longitude in degrees, altitude in metres (ellipsoid)."""

    lat_deg: float
    lon_deg: float
    alt_m: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.lat_deg) and math.isfinite(self.lon_deg)):
            raise ValueError(f"position {self.lat_deg}, {self.lon_deg} is not finite")
        if not math.isfinite(self.alt_m):
            raise ValueError(f"altitude {self.alt_m} is not finite")
        if not -90.0 <= self.lat_deg <= 90.0:
            raise ValueError(f"latitude {self.lat_deg} out of range [-90, 90]")
        if not -180.0 <= self.lon_deg <= 180.0:
            raise ValueError(f"longitude {self.lon_deg} out of range [-180, 180]")


@functools.lru_cache(maxsize=64)
def _transformer(lat_deg: float, lon_deg: float, alt_m: float) -> Transformer:
    """The geodetic → topocentric pipeline at an origin, kept for the process.

    Kept, not built per frame, for a reason beyond its cost: a pyproj Transformer owns a
    ``threading.local``, and on CPython 3.11 one freed by the cycle collector while
    another thread is in ``sys._current_frames()`` (Dask's worker profiler calls it
    every 10 ms) deadlocks the process; a frame is often freed with the vehicle's
    cycles, its transformer never now.
    """
    from pyproj import Transformer

    pipeline = (
        "+proj=pipeline +step +proj=cart +ellps=WGS84 "
        f"+step +proj=topocentric +ellps=WGS84 +lat_0={lat_deg!r} "
        f"+lon_0={lon_deg!r} +h_0={alt_m!r}"
    )
    return Transformer.from_pipeline(pipeline)


@dataclass(frozen=True, slots=True)
class LocalFrame:
    """A NED frame anchored at ``origin``.

    Attributes
    ----------
    origin : GeoPoint
        Where (0, 0, 0) is.
    """

    origin: GeoPoint
    _transformer: Transformer = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        o = self.origin
        object.__setattr__(self, "_transformer", _transformer(o.lat_deg, o.lon_deg, o.alt_m))

    def to_ned(self, lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
        """North, east, down in metres of a geodetic point."""
        e, n, u = self._transformer.transform(lon_deg, lat_deg, alt_m)
        return float(n), float(e), -float(u)

    def to_geodetic(self, n_m: float, e_m: float, d_m: float) -> tuple[float, float, float]:
        """Latitude (deg), longitude (deg) and altitude (m) of a NED point."""
        lon, lat, alt = self._transformer.transform(e_m, n_m, -d_m, direction="INVERSE")
        return float(lat), float(lon), float(alt)

    def point_to_ned(self, point: GeoPoint) -> tuple[float, float, float]:
        return self.to_ned(point.lat_deg, point.lon_deg, point.alt_m)
