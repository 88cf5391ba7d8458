"""The sonar ring's geometry and the range samples it produces."""

from __future__ import annotations

import math

import pytest

from autopilot.messages import RangeSample, is_finite
from autopilot.sonar_ring import SonarMount, SonarRing, default_ring


@pytest.mark.parametrize(
    ("yaw_deg", "orientation"),
    [(0, 0), (30, 1), (45, 1), (60, 1), (90, 2), (-90, 6), (-30, 7), (-60, 7), (180, 4), (-22, 0)],
)
def test_orientation_is_the_nearest_45_degrees_clockwise_from_forward(
    yaw_deg: float, orientation: int
) -> None:
    mount = SonarMount(sensor_id=0, forward_m=0.0, right_m=0.0, yaw_rad=math.radians(yaw_deg))
    assert mount.orientation == orientation


def test_the_default_ring_covers_the_front_and_both_sides() -> None:
    ring = default_ring(0.5, 0.4)
    yaws = sorted(round(math.degrees(m.yaw_rad)) for m in ring.mounts)
    assert yaws == [-90, -60, -30, 0, 30, 60, 90]
    assert {m.orientation for m in ring.mounts} >= {0, 1, 2, 6, 7}
    assert all(m.forward_m > 0 for m in ring.mounts)
    assert ring.mount(6) is not None and ring.mount(6).right_m == pytest.approx(0.2)  # type: ignore[union-attr]
    assert ring.mount(99) is None


def test_bad_geometry_is_refused_with_the_sensor_named() -> None:
    with pytest.raises(ValueError, match="sonar 3"):
        SonarMount(sensor_id=3, forward_m=math.nan, right_m=0.0, yaw_rad=0.0)
    with pytest.raises(ValueError, match="range"):
        SonarMount(sensor_id=1, forward_m=0.0, right_m=0.0, yaw_rad=0.0, min_m=2.0, max_m=1.0)
    mount = SonarMount(sensor_id=1, forward_m=0.0, right_m=0.0, yaw_rad=0.0)
    with pytest.raises(ValueError, match="unique"):
        SonarRing(mounts=(mount, mount))


def test_a_range_sample_with_nan_is_not_finite() -> None:
    assert is_finite(RangeSample(time_s=1.0, sensor_id=0, distance_m=1.2, echo=True))
    assert not is_finite(RangeSample(time_s=1.0, sensor_id=0, distance_m=math.nan, echo=True))
