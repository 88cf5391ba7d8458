"""Magnetic declination from the World Magnetic Model (the ``pygeomag`` package).

The compass points to magnetic north; the estimators want true north. ArduPilot
looks the declination up from the vehicle's position (``COMPASS_AUTODEC``) or
takes it from ``COMPASS_DEC``; :func:`declination_rad` does the same with the
WMM epoch that covers the date (the newest one beyond it). The model files are
read once per epoch and kept. The simulator's compass uses the same model.
"""

from __future__ import annotations

import math
from functools import cache
from typing import Any

#: WMM epochs shipped with pygeomag, oldest first: (first year, coefficients file).
_MODELS = (
    (2010.0, "wmm/WMM_2010.COF"),
    (2015.0, "wmm/WMM_2015v2.COF"),
    (2020.0, "wmm/WMM_2020.COF"),
    (2025.0, "wmm/WMM_2025.COF"),
)
#: The first year a shipped model covers.
OLDEST_MODEL_YEAR = _MODELS[0][0]
#: The date used when none is known: within the newest model's life span.
DEFAULT_YEAR = 2027.0


@cache
def _model(path: str) -> Any:
    from pygeomag import GeoMag

    return GeoMag(coefficients_file=path)


def field(
    lat_deg: float, lon_deg: float, year: float | None = None, alt_m: float = 0.0
) -> tuple[float, float, float]:
    """The model's field at a place and decimal year (the model's current epoch if None).

    Returns
    -------
    declination_rad : float
        D, east of true north.
    horizontal_ga, down_ga : float
        The field's horizontal and downward strength in gauss.
    """
    if not (math.isfinite(lat_deg) and math.isfinite(lon_deg) and math.isfinite(alt_m)):
        raise ValueError("position must be finite")
    when = DEFAULT_YEAR if year is None or not math.isfinite(year) else year
    return _field(max(-89.999, min(89.999, lat_deg)), lon_deg, when, alt_m)


@cache
def _field(lat_deg: float, lon_deg: float, year: float, alt_m: float) -> tuple[float, float, float]:
    path = _MODELS[0][1]
    for start, name in _MODELS:
        if year >= start:
            path = name
    result = _model(path).calculate(
        glat=lat_deg, glon=lon_deg, alt=alt_m / 1000.0, time=year, allow_date_outside_lifespan=True
    )
    nt_to_ga = 1e-5
    return math.radians(float(result.d)), float(result.h) * nt_to_ga, float(result.z) * nt_to_ga


def declination_rad(lat_deg: float, lon_deg: float, year: float | None = None) -> float:
    """Declination (east positive, rad) at a position on the ground and a decimal year."""
    return field(lat_deg, lon_deg, year)[0]


def decimal_year(unix_s: float) -> float:
    """The decimal year of a Unix time (for the model's date)."""
    import datetime

    moment = datetime.datetime.fromtimestamp(unix_s, tz=datetime.UTC)
    start = datetime.datetime(moment.year, 1, 1, tzinfo=datetime.UTC)
    end = datetime.datetime(moment.year + 1, 1, 1, tzinfo=datetime.UTC)
    return moment.year + (moment - start) / (end - start)
