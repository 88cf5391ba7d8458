"""Typed records that cross the core's boundary: sensor samples in, actuator setpoints out.

Every record is small, frozen and timestamped; units and frames are in the
field names. Body axes are forward-right-down, the local frame is NED, yaw is
from north, clockwise. Times are monotonic seconds on the vehicle's clock.

The records made every control cycle (samples and setpoints) take their fields
through :func:`_stored_through_slots`, an ``__init__`` with the dataclass's own
signature that stores each field with its slot's descriptor rather than through
``object.__setattr__`` (what a frozen dataclass's ``__init__`` does): a third of
the cost, the same object.
"""

from __future__ import annotations

import dataclasses
import math
import types
from dataclasses import dataclass
from enum import IntEnum
from typing import Any, TypeVar

_T = TypeVar("_T")


def _stored_through_slots(cls: type[_T]) -> type[_T]:
    """Replace the ``__init__`` of a frozen, slotted, keyword-only dataclass by one that
    takes the same keywords (the same defaults) and sets the slots directly.

    Only for plain fields (no ``default_factory``, no ``__post_init__``, no ``InitVar``).
    """
    fields = dataclasses.fields(cls)  # type: ignore[arg-type]
    if hasattr(cls, "__post_init__") or any(
        f.default_factory is not dataclasses.MISSING or not f.init for f in fields
    ):
        raise TypeError(f"{cls.__name__} has fields this __init__ does not handle")
    namespace: dict[str, Any] = {}
    params, body = [], []
    for f in fields:
        slot = cls.__dict__.get(f.name)
        if not isinstance(slot, types.MemberDescriptorType):
            raise TypeError(f"{cls.__name__}.{f.name} is not a slot")
        namespace[f"_set_{f.name}"] = slot.__set__
        if f.default is dataclasses.MISSING:
            params.append(f.name)
        else:
            namespace[f"_default_{f.name}"] = f.default
            params.append(f"{f.name}=_default_{f.name}")
        body.append(f"    _set_{f.name}(self, {f.name})\n")
    source = f"def __init__(self, *, {', '.join(params)}):\n{''.join(body)}"
    exec(source, namespace)
    init = namespace["__init__"]
    init.__qualname__ = f"{cls.__qualname__}.__init__"
    init.__module__ = cls.__module__
    init.__doc__ = cls.__init__.__doc__
    init.__annotations__ = dict(cls.__init__.__annotations__)
    cls.__init__ = init  # type: ignore[method-assign]
    return cls


class GpsFixType(IntEnum):
    """GPS_FIX_TYPE values of MAVLink."""

    NO_GPS = 0
    NO_FIX = 1
    FIX_2D = 2
    FIX_3D = 3


@_stored_through_slots
@dataclass(frozen=True, slots=True, kw_only=True)
class GpsSample:
    """One GPS solution, as the receiver reports it.

    ``time_s`` is when the board received it; the solution itself is older by
    the receiver's latency, which the receiver does not report. A receiver that
    reports no velocity (many NMEA set-ups, GPS_RAW_INT with an unknown speed or
    course) gives ``velocity_valid`` False and zero velocity fields.
    """

    time_s: float
    fix_type: GpsFixType
    lat_deg: float
    lon_deg: float
    alt_m: float
    vel_n_mps: float
    vel_e_mps: float
    hdop: float
    satellites: int
    velocity_valid: bool = True


@_stored_through_slots
@dataclass(frozen=True, slots=True, kw_only=True)
class ImuSample:
    """Body-frame rates and specific force (rad/s, m/s²) and magnetic field (gauss)."""

    time_s: float
    gyro_x_radps: float
    gyro_y_radps: float
    gyro_z_radps: float
    accel_x_mps2: float
    accel_y_mps2: float
    accel_z_mps2: float
    mag_x_ga: float
    mag_y_ga: float
    mag_z_ga: float


@_stored_through_slots
@dataclass(frozen=True, slots=True, kw_only=True)
class WheelSample:
    """Cumulative distance rolled by each wheel since start-up (m, forward positive)."""

    time_s: float
    left_m: float
    right_m: float


@_stored_through_slots
@dataclass(frozen=True, slots=True, kw_only=True)
class RangeSample:
    """One sonar reading: the nearest echo along sensor ``sensor_id``'s axis, in metres.

    ``echo`` False means nothing answered within the sensor's range (``distance_m`` is
    then the sensor's maximum and means "clear at least this far"). Which way the
    sensor looks is configuration (``autopilot.sonar_ring``), not part of the reading.
    """

    time_s: float
    sensor_id: int
    distance_m: float
    echo: bool


SensorSample = GpsSample | ImuSample | WheelSample | RangeSample


@_stored_through_slots
@dataclass(frozen=True, slots=True, kw_only=True)
class BatterySample:
    """The main battery as the board measures it: pack voltage (V), current drawn (A).

    ``remaining_pct`` is the board's estimate of the charge left (0-100), or ``None``
    when it cannot tell; ``consumed_mah`` the charge drawn since start-up.
    """

    time_s: float
    voltage_v: float
    current_a: float
    consumed_mah: float
    remaining_pct: float | None


def is_finite(sample: SensorSample) -> bool:
    """Every number in the sample is finite (a sum is NaN or infinite if any term is)."""
    if isinstance(sample, ImuSample):
        total = (
            sample.time_s
            + sample.gyro_x_radps
            + sample.gyro_y_radps
            + sample.gyro_z_radps
            + sample.accel_x_mps2
            + sample.accel_y_mps2
            + sample.accel_z_mps2
            + sample.mag_x_ga
            + sample.mag_y_ga
            + sample.mag_z_ga
        )
    elif isinstance(sample, WheelSample):
        total = sample.time_s + sample.left_m + sample.right_m
    elif isinstance(sample, RangeSample):
        total = sample.time_s + sample.distance_m
    else:
        total = (
            sample.time_s
            + sample.lat_deg
            + sample.lon_deg
            + sample.alt_m
            + sample.vel_n_mps
            + sample.vel_e_mps
            + sample.hdop
        )
    # NaN propagates and opposite infinities give NaN; terms so huge that their sum
    # overflows are refused too, which is safe (no sensor reports them).
    return math.isfinite(total)


def usable_fix(fix: GpsSample) -> bool:
    """A 3D fix with finite numbers and a position on the Earth."""
    return (
        fix.fix_type >= GpsFixType.FIX_3D
        and is_finite(fix)
        and -90.0 <= fix.lat_deg <= 90.0
        and -180.0 <= fix.lon_deg <= 180.0
    )


@_stored_through_slots
@dataclass(frozen=True, slots=True, kw_only=True)
class WheelCommand:
    """Differential drive: each side's speed as a fraction of its maximum, in [-1, 1]."""

    time_s: float
    left_norm: float
    right_norm: float


@_stored_through_slots
@dataclass(frozen=True, slots=True, kw_only=True)
class ThrottleSteeringCommand:
    """Ackermann: throttle and steering as fractions of their maxima, in [-1, 1].

    Positive steering turns right (clockwise yaw), as a positive yaw rate does.
    """

    time_s: float
    throttle_norm: float
    steering_norm: float


ActuatorSetpoint = WheelCommand | ThrottleSteeringCommand
