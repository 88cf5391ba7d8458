"""The per-cycle samples' and setpoints' ``__init__`` (``autopilot.records.fast_init``): the
same signature and the same objects as the dataclass's own (its refusals are in
``test_records``)."""

from __future__ import annotations

import dataclasses
import inspect
import pickle
from typing import Any

import pytest

from autopilot import messages
from autopilot.messages import (
    BatterySample,
    GpsFixType,
    GpsSample,
    ImuSample,
    RangeSample,
    ThrottleSteeringCommand,
    WheelCommand,
    WheelSample,
)

EXAMPLES: dict[type[Any], dict[str, Any]] = {
    GpsSample: dict(
        time_s=1.5,
        fix_type=GpsFixType.FIX_3D,
        lat_deg=40.9,
        lon_deg=-76.8,
        alt_m=140.0,
        vel_n_mps=-0.0,
        vel_e_mps=1e-05,
        hdop=0.8,
        satellites=12,
    ),
    ImuSample: {f.name: 0.1 * i for i, f in enumerate(dataclasses.fields(ImuSample))},
    WheelSample: dict(time_s=0.02, left_m=1.25, right_m=-0.5),
    RangeSample: dict(time_s=0.06, sensor_id=3, distance_m=4.0, echo=False),
    BatterySample: dict(
        time_s=0.5, voltage_v=12.4, current_a=3.0, consumed_mah=1.0, remaining_pct=None
    ),
    WheelCommand: dict(time_s=0.0, left_norm=0.5, right_norm=-1.0),
    ThrottleSteeringCommand: dict(time_s=0.0, throttle_norm=1.0, steering_norm=-0.25),
}


def reference_class(cls: type[Any]) -> type[Any]:
    """The same dataclass with the ``__init__`` dataclasses makes."""
    fields = [
        (f.name, f.type, dataclasses.field(default=f.default))
        if f.default is not dataclasses.MISSING
        else (f.name, f.type)
        for f in dataclasses.fields(cls)
    ]
    return dataclasses.make_dataclass(
        cls.__name__, fields, frozen=True, slots=True, kw_only=True, namespace={}
    )


@pytest.mark.parametrize("cls", list(EXAMPLES), ids=lambda c: c.__name__)
def test_the_init_makes_what_the_dataclass_init_made(cls: type[Any]) -> None:
    values = EXAMPLES[cls]
    made = cls(**values)
    reference = reference_class(cls)(**values)
    assert inspect.signature(cls) == inspect.signature(type(reference))
    for name, value in values.items():
        assert getattr(made, name) is value
    assert repr(made) == repr(reference).replace(type(reference).__qualname__, cls.__qualname__)
    assert made == cls(**values) and hash(made) == hash(cls(**values))
    assert pickle.loads(pickle.dumps(made)) == made
    assert dataclasses.replace(made) == made
    assert dataclasses.asdict(made) == dataclasses.asdict(reference)
    with pytest.raises(dataclasses.FrozenInstanceError):
        made.time_s = 2.0
    assert not hasattr(made, "__dict__")  # slots


@pytest.mark.parametrize("cls", list(EXAMPLES), ids=lambda c: c.__name__)
def test_the_init_refuses_what_the_dataclass_init_refused(cls: type[Any]) -> None:
    values = EXAMPLES[cls]
    missing = dict(values)
    missing.pop("time_s")
    with pytest.raises(TypeError, match=r"__init__\(\) missing 1 required keyword-only"):
        cls(**missing)
    with pytest.raises(TypeError, match="unexpected keyword argument 'bogus'"):
        cls(**values, bogus=1)
    with pytest.raises(TypeError, match="positional"):
        cls(*values.values())


def test_a_default_is_the_default() -> None:
    fix = GpsSample(**EXAMPLES[GpsSample])
    assert fix.velocity_valid is True


def test_every_per_cycle_record_has_it() -> None:
    for cls in EXAMPLES:
        assert cls.__init__.__qualname__ == f"{cls.__qualname__}.__init__"
        assert cls.__init__.__module__ == messages.__name__
