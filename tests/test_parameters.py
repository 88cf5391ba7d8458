"""Tests of autopilot.parameters: the declarative tables and the checking store."""

from __future__ import annotations

import math
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot.avoidance import AVOID_PARAMS
from autopilot.estimator import ESTIMATOR_PARAMS
from autopilot.executor import NAV_PARAMS
from autopilot.failsafes.battery import BATTERY_PARAMS
from autopilot.failsafes.board_link import BOARD_LINK_PARAMS
from autopilot.failsafes.ekf_check import EKF_CHECK_PARAMS
from autopilot.failsafes.fence import FENCE_PARAMS
from autopilot.failsafes.ground_station import GROUND_STATION_PARAMS
from autopilot.failsafes.guided import GUIDED_PARAMS
from autopilot.gcs_compat import GCS_COMPAT_PARAMS
from autopilot.modes import MODE_PARAMS
from autopilot.param_tables import ALL_TABLES
from autopilot.parameters import (
    ParameterError,
    ParameterStore,
    ParamSpec,
    ParamType,
    default_store,
)
from autopilot.tracker import TRACKER_PARAMS
from autopilot.vehicle_params import VEHICLE_PARAMS

PROPERTY = settings(max_examples=300)

ALL_SPECS = [spec for table in ALL_TABLES for spec in table]
INT_LIMITS = {
    ParamType.INT8: (-(2**7), 2**7 - 1),
    ParamType.INT16: (-(2**15), 2**15 - 1),
    ParamType.INT32: (-(2**31), 2**31 - 1),
}


def _spec(name: str, type_: ParamType, default: float, low: float, high: float) -> ParamSpec:
    return ParamSpec(
        name=name, type=type_, default=default, units="", min=low, max=high, description="test"
    )


# A table that exercises each type, with ranges wider than the types themselves.
WIDE = (
    _spec("T_INT8", ParamType.INT8, 0, -1000, 1000),
    _spec("T_INT16", ParamType.INT16, -3, -100_000, 100_000),
    _spec("T_INT32", ParamType.INT32, 7, -1e12, 1e12),
    _spec("T_REAL", ParamType.REAL32, 0.5, -10.0, 10.0),
)


# -- the tables ----------------------------------------------------------------------


def test_tables_hold_the_expected_parameters() -> None:
    assert ALL_TABLES == (
        NAV_PARAMS,
        MODE_PARAMS,
        TRACKER_PARAMS,
        ESTIMATOR_PARAMS,
        GROUND_STATION_PARAMS + BOARD_LINK_PARAMS + EKF_CHECK_PARAMS + GUIDED_PARAMS,
        FENCE_PARAMS,
        AVOID_PARAMS,
        VEHICLE_PARAMS,
        BATTERY_PARAMS,
        GCS_COMPAT_PARAMS,
    )
    names = [spec.name for spec in ALL_SPECS]
    for name in ("WP_RADIUS", "WP_SPEED", "CRUISE_SPEED", "TRK_LOOKAHEAD", "TRK_REVERSE"):
        assert name in names
    for name in ("FS_ACTION", "FS_GCS_ENABLE", "FS_GCS_TIMEOUT", "MAV_GCS_SYSID", "FENCE_ACTION"):
        assert name in names
    for name in ("FRAME_CLASS", "FRAME_TYPE", "MAV_SYSID", "BATT_MONITOR", "BATT_CAPACITY"):
        assert name in names
    for name in ("AVOID_ENABLE", "AVOID_MARGIN", "AVOID_BACKUP_SPD", "OA_TYPE", "OA_DB_EXPIRE"):
        assert name in names


def test_failsafe_and_fence_parameters_are_ardupilot_rovers() -> None:
    store = default_store()
    # ArduPilot Rover's defaults (Rover/Parameters.cpp, AC_Fence.cpp, AP_Mission.cpp).
    expected = {
        "FS_ACTION": 2,
        "FS_GCS_ENABLE": 0,
        "FS_GCS_TIMEOUT": 5.0,
        "MAV_GCS_SYSID": 255,
        "FENCE_ENABLE": 0,
        "FENCE_ACTION": 1,
        "FENCE_MARGIN": 2.0,
        "MIS_RESTART": 0,
        "GUID_TIMEOUT": 1.0,
        "FS_BOARD_TIMEOUT": 1.0,
    }
    assert {name: store[name] for name in expected} == expected
    assert [v for v, _ in store.spec("FS_ACTION").values] == [0, 1, 2, 3, 4]
    assert [v for v, _ in store.spec("FENCE_ACTION").values] == [0, 1, 2, 3, 4]
    assert [v for v, _ in store.spec("FS_GCS_ENABLE").values] == [0, 1, 2]
    with pytest.raises(ParameterError):
        store.set("GUID_TIMEOUT", 0.05)  # below the 0.1 s floor
    with pytest.raises(ParameterError):
        store.set("FS_ACTION", 5)  # Terminate: not offered


def test_no_duplicate_names_across_all_tables() -> None:
    names = [spec.name for spec in ALL_SPECS]
    assert len(names) == len(set(names))


@pytest.mark.parametrize("spec", ALL_SPECS, ids=lambda s: s.name)
def test_every_spec_is_well_formed(spec: ParamSpec) -> None:
    assert 0 < len(spec.name) <= 16  # MAVLink's param_id is char[16]
    assert spec.name.isascii() and spec.name == spec.name.upper()
    assert spec.min <= spec.default <= spec.max
    assert all(math.isfinite(x) for x in (spec.min, spec.default, spec.max))
    assert spec.description
    if spec.type in INT_LIMITS:
        low, high = INT_LIMITS[spec.type]
        assert float(spec.default).is_integer()
        assert low <= spec.min and spec.max <= high
    # The default passes the store's own check unchanged, and so do both ends of the range
    # (other tests set every parameter to one of them).
    store = default_store()
    for value in (spec.default, spec.min, spec.max):
        assert store.coerce(spec.name, value) == value
    if spec.fixed:
        assert spec.min == spec.default == spec.max
        assert "Fixed" in spec.description
        # The refusal fits one STATUSTEXT (50 characters), so a ground station shows it whole.
        with pytest.raises(ParameterError) as refused:
            store.set(spec.name, spec.default + 1)
        assert str(refused.value) == f"{spec.name} is fixed: {spec.fixed}"
        assert len(str(refused.value)) <= 50


def test_default_store_holds_every_default_in_declaration_order() -> None:
    store = default_store()
    assert [spec.name for spec in store.specs] == [spec.name for spec in ALL_SPECS]
    assert store.as_dict() == {spec.name: float(spec.default) for spec in ALL_SPECS}
    assert all(isinstance(v, float) for v in store.as_dict().values())


# -- ParamSpec -------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["", "A" * 17, "WP_RADIUS_TOO_LONG", "WP_RADIÜS"])
def test_spec_rejects_bad_names(name: str) -> None:
    with pytest.raises(ValueError, match="1-16 ASCII"):
        _spec(name, ParamType.REAL32, 0.0, 0.0, 1.0)


def test_spec_accepts_a_16_character_name() -> None:
    assert _spec("A" * 16, ParamType.REAL32, 0.0, 0.0, 1.0).name == "A" * 16


@pytest.mark.parametrize(("default", "low", "high"), [(2.0, 0.0, 1.0), (-0.1, 0.0, 1.0)])
def test_spec_rejects_a_default_outside_its_range(default: float, low: float, high: float) -> None:
    with pytest.raises(ValueError, match="default"):
        _spec("X", ParamType.REAL32, default, low, high)


def test_a_fixed_spec_must_have_its_default_for_range() -> None:
    with pytest.raises(ValueError, match="fixed"):
        ParamSpec(
            name="X",
            type=ParamType.INT8,
            default=1,
            units="",
            min=0,
            max=3,
            description="x",
            fixed="the vehicle says so",
        )


def test_a_fixed_parameter_takes_only_its_value_and_says_why() -> None:
    fixed = ParamSpec(
        name="T_FIXED",
        type=ParamType.INT8,
        default=1,
        units="",
        min=1,
        max=1,
        description="test",
        fixed="the vehicle is a rover",
    )
    store = ParameterStore([(fixed,)])
    assert store.set("T_FIXED", 1) == 1.0  # writing back what was read is not an error
    with pytest.raises(ParameterError, match="not an integer"):
        store.set("T_FIXED", 1.4)  # a fraction is refused before anything else
    for other in (0, 2, -1):
        with pytest.raises(ParameterError, match=r"^T_FIXED is fixed: the vehicle is a rover$"):
            store.set("T_FIXED", other)
        assert store["T_FIXED"] == 1.0
    with pytest.raises(ParameterError, match="finite"):
        store.set("T_FIXED", math.nan)  # the number checks still come first
    with pytest.raises(ParameterError, match="not a number"):
        store.set("T_FIXED", True)


def test_the_ground_station_tables_fix_what_the_vehicle_cannot_change() -> None:
    store = default_store()
    fixed = {spec.name for spec in store.specs if spec.fixed}
    assert {
        "FRAME_CLASS",
        "FRAME_TYPE",
        "BATT_MONITOR",
        "ARMING_CHECK",
        "FS_CRASH_CHECK",
        "COMPASS_DEV_ID",
    } <= fixed
    # What the vehicle does use, or a ground station must be able to configure, is not fixed.
    assert not fixed & {
        "MAV_SYSID",
        "BATT_CAPACITY",
        "MODE1",
        "MODE_CH",
        "RC1_MIN",
        "AHRS_ORIENTATION",
    }
    with pytest.raises(ParameterError, match="FRAME_CLASS is fixed: the vehicle is a rover"):
        store.set("FRAME_CLASS", 2)  # Boat
    with pytest.raises(ParameterError, match="FRAME_TYPE is fixed: set by the vehicle model"):
        store.set("FRAME_TYPE", 1)  # Omni3


def test_store_rejects_a_name_declared_twice() -> None:
    a = _spec("SAME", ParamType.REAL32, 0.0, 0.0, 1.0)
    b = _spec("SAME", ParamType.INT8, 1, 0, 1)
    with pytest.raises(ValueError, match="twice"):
        ParameterStore([(a,), (b,)])
    with pytest.raises(ValueError, match="twice"):
        ParameterStore([(*NAV_PARAMS, NAV_PARAMS[0])])


# -- ParameterStore.set ---------------------------------------------------------------------


def test_set_stores_and_returns_the_value() -> None:
    store = default_store()
    assert store.set("WP_RADIUS", 5) == 5.0
    assert store["WP_RADIUS"] == 5.0
    assert isinstance(store["WP_RADIUS"], float)
    assert store.set("WP_RADIUS", 0.1) == 0.1  # both ends of the range are allowed
    assert store.set("WP_RADIUS", 100.0) == 100.0


@pytest.mark.parametrize("name", ["NOPE", "wp_radius", "", "WP_RADIUS "])
def test_unknown_names_are_refused(name: str) -> None:
    store = default_store()
    before = store.as_dict()
    with pytest.raises(ParameterError, match="unknown"):
        store.set(name, 1.0)
    with pytest.raises(ParameterError, match="unknown"):
        store.spec(name)
    assert name not in store
    assert store.as_dict() == before


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("name", ["WP_RADIUS", "TRK_REVERSE"])
def test_non_finite_values_are_refused(name: str, bad: float) -> None:
    store = default_store()
    before = store[name]
    with pytest.raises(ParameterError, match="finite"):
        store.set(name, bad)
    assert store[name] == before


@pytest.mark.parametrize(
    ("name", "bad"),
    [
        ("WP_RADIUS", 0.0999),
        ("WP_RADIUS", 100.0001),
        ("WP_RADIUS", -5.0),
        ("WP_SPEED", -0.001),
        ("CRUISE_SPEED", 1e9),
        ("TRK_REVERSE", 2),
        ("TRK_REVERSE", -1),
    ],
)
def test_out_of_range_values_are_refused_and_the_value_kept(name: str, bad: float) -> None:
    store = default_store()
    store.set(name, store.spec(name).max)  # something other than the default
    kept = store[name]
    with pytest.raises(ParameterError, match="range"):
        store.set(name, bad)
    assert store[name] == kept


@pytest.mark.parametrize("bad", [True, False, "1", None, b"\x01", [1.0], 1j])
def test_non_numbers_and_bools_are_refused(bad: Any) -> None:
    store = default_store()
    for name in ("TRK_REVERSE", "WP_RADIUS"):
        before = store[name]
        with pytest.raises(ParameterError, match="not a number"):
            store.set(name, bad)
        assert store[name] == before


@pytest.mark.parametrize("value", [0.5, 0.6, 0.4, 0.99, 1.49, -0.4, 1.6, 1e-9, 1 + 2**-40])
def test_a_fraction_for_an_integer_type_is_refused_and_the_value_kept(value: float) -> None:
    store = default_store()
    store.set("TRK_REVERSE", 1)
    with pytest.raises(ParameterError, match=r"^TRK_REVERSE: .* is not an integer$"):
        store.set("TRK_REVERSE", value)
    assert store["TRK_REVERSE"] == 1.0


def test_integers_of_either_python_type_are_taken() -> None:
    store = default_store()
    assert store.set("TRK_REVERSE", 1) == 1.0
    assert store.set("TRK_REVERSE", 0.0) == 0.0


def test_each_integer_type_refuses_what_it_cannot_hold() -> None:
    store = ParameterStore([WIDE])
    assert store.set("T_INT8", 127) == 127.0
    assert store.set("T_INT8", -128.0) == -128.0
    for name, too_big in (("T_INT8", 128), ("T_INT16", 32768), ("T_INT32", 2**31)):
        before = store[name]
        with pytest.raises(ParameterError, match="does not fit"):
            store.set(name, too_big)
        assert store[name] == before
    assert store.set("T_INT16", -32768) == -32768.0
    assert store.set("T_INT32", 2**31 - 1) == float(2**31 - 1)
    assert store.set("T_REAL", 0.123) == 0.123  # reals are not rounded


@pytest.mark.slow
@PROPERTY
@given(
    name=st.sampled_from([spec.name for spec in (*ALL_SPECS, *WIDE)]),
    value=st.one_of(
        st.floats(allow_nan=True, allow_infinity=True),
        st.integers(min_value=-(2**40), max_value=2**40),
        st.floats(min_value=-300.0, max_value=300.0),
    ),
)
def test_a_set_either_stores_a_valid_value_or_changes_nothing(name: str, value: float) -> None:
    store = ParameterStore([*ALL_TABLES, WIDE])
    spec = store.spec(name)
    before = store.as_dict()
    try:
        stored = store.set(name, value)
    except ParameterError:
        assert store.as_dict() == before
        return
    assert store[name] == stored
    assert spec.min <= stored <= spec.max
    if spec.type in INT_LIMITS:
        assert stored.is_integer() and stored == value
    else:
        assert stored == value
    assert {k: v for k, v in store.as_dict().items() if k != name} == {
        k: v for k, v in before.items() if k != name
    }


def test_coerce_does_not_store() -> None:
    store = default_store()
    assert store.coerce("TRK_REVERSE", 1.0) == 1.0
    assert store.coerce("WP_RADIUS", 3.0) == 3.0
    assert store["WP_RADIUS"] == 2.0


# -- ParameterStore.update -------------------------------------------------------------------


def test_update_sets_all_of_them() -> None:
    store = default_store()
    store.update({"WP_RADIUS": 3, "TRK_REVERSE": 0, "TRK_GAIN": 4.5})
    assert (store["WP_RADIUS"], store["TRK_REVERSE"], store["TRK_GAIN"]) == (3.0, 0.0, 4.5)


@pytest.mark.parametrize(
    "bad",
    [
        {"WP_RADIUS": 3.0, "WP_SPEED": -1.0},
        {"WP_SPEED": -1.0, "WP_RADIUS": 3.0},
        {"WP_RADIUS": 3.0, "NOPE": 1.0},
        {"WP_RADIUS": 3.0, "TRK_GAIN": math.nan},
        {"WP_RADIUS": 3.0, "TRK_REVERSE": True},
    ],
)
def test_update_is_all_or_nothing(bad: dict[str, float]) -> None:
    store = default_store()
    before = store.as_dict()
    with pytest.raises(ParameterError):
        store.update(bad)
    assert store.as_dict() == before


def test_as_dict_is_a_copy() -> None:
    store = default_store()
    values = store.as_dict()
    values["WP_RADIUS"] = 99.0
    assert store["WP_RADIUS"] == 2.0
    assert "WP_RADIUS" in store and 42 not in store


def test_reset_to_defaults() -> None:
    store = default_store()
    store.update({"WP_RADIUS": 7.5, "FS_ACTION": 1, "FENCE_ENABLE": 1})
    store.reset_to_defaults()
    assert store.as_dict() == default_store().as_dict()
    assert [spec.name for spec in store.specs] == [spec.name for spec in ALL_SPECS]
