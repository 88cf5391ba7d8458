"""The sensor samples' finite checks: each kind's own (``imu_is_finite`` and the rest,
which the estimators call directly) and ``is_finite``, which picks it by the sample's
class, a subclass's included."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

import pytest

from autopilot.messages import (
    GpsFixType,
    GpsSample,
    ImuSample,
    RangeSample,
    WheelSample,
    gps_is_finite,
    imu_is_finite,
    is_finite,
    range_is_finite,
    usable_fix,
    wheel_is_finite,
)

GOOD: dict[type[Any], Any] = {
    ImuSample: ImuSample(
        time_s=1.0,
        gyro_x_radps=0.01,
        gyro_y_radps=-0.02,
        gyro_z_radps=0.3,
        accel_x_mps2=0.5,
        accel_y_mps2=0.1,
        accel_z_mps2=-9.8,
        mag_x_ga=0.2,
        mag_y_ga=-0.1,
        mag_z_ga=0.4,
    ),
    WheelSample: WheelSample(time_s=1.0, left_m=12.5, right_m=12.25),
    RangeSample: RangeSample(time_s=1.0, sensor_id=2, distance_m=3.5, echo=True),
    GpsSample: GpsSample(
        time_s=1.0,
        fix_type=GpsFixType.FIX_3D,
        lat_deg=40.9,
        lon_deg=-76.8,
        alt_m=140.0,
        vel_n_mps=1.0,
        vel_e_mps=-0.5,
        hdop=0.8,
        satellites=12,
        h_acc_m=0.6,
    ),
}
CHECKS: dict[type[Any], Callable[[Any], bool]] = {
    ImuSample: imu_is_finite,
    WheelSample: wheel_is_finite,
    RangeSample: range_is_finite,
    GpsSample: gps_is_finite,
}


def float_fields(cls: type[Any]) -> list[str]:
    return [f.name for f in dataclasses.fields(cls) if f.type in ("float", float)]


@pytest.mark.parametrize("cls", list(GOOD), ids=lambda c: c.__name__)
def test_a_sample_of_finite_numbers_passes(cls: type[Any]) -> None:
    assert CHECKS[cls](GOOD[cls]) and is_finite(GOOD[cls])


@pytest.mark.parametrize(
    ("cls", "field"),
    [(cls, name) for cls in GOOD for name in float_fields(cls)],
    ids=lambda v: v if isinstance(v, str) else v.__name__,
)
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_one_broken_number_anywhere_fails_both_checks(
    cls: type[Any], field: str, bad: float
) -> None:
    sample = dataclasses.replace(GOOD[cls], **{field: bad})
    assert not CHECKS[cls](sample)
    assert not is_finite(sample)


def test_opposite_infinities_fail_too() -> None:
    sample = dataclasses.replace(GOOD[WheelSample], left_m=math.inf, right_m=-math.inf)
    assert not wheel_is_finite(sample) and not is_finite(sample)


def test_a_subclass_gets_its_kinds_check() -> None:
    class LoggedImu(ImuSample):
        __slots__ = ()

    fields = {f.name: getattr(GOOD[ImuSample], f.name) for f in dataclasses.fields(ImuSample)}
    assert is_finite(LoggedImu(**fields))
    assert not is_finite(LoggedImu(**{**fields, "mag_z_ga": math.nan}))


def test_a_usable_fix_is_a_finite_one() -> None:
    assert usable_fix(GOOD[GpsSample])
    assert not usable_fix(dataclasses.replace(GOOD[GpsSample], hdop=math.nan))
