"""The mission model: what validate_item refuses, MissionError's attributes, the list helpers."""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import pytest
from conftest import HOME_DEG
from hypothesis import given
from hypothesis import strategies as st

from autopilot.mission import (
    GLOBAL_FRAMES,
    MavCmd,
    MavFrame,
    Mission,
    MissionError,
    MissionItem,
    check_speeds,
    home_item,
    renumbered_jump,
    validate_item,
)

LAT, LON = HOME_DEG
HOME = home_item(LAT, LON, 140.0)


def wp(
    lat: float = LAT + 0.001,
    lon: float = LON,
    *,
    frame: int = MavFrame.GLOBAL_RELATIVE_ALT,
    z: float = 0.0,
    param1: float = 0.0,
    param2: float = 0.0,
) -> MissionItem:
    return MissionItem(
        command=MavCmd.NAV_WAYPOINT, frame=frame, x=lat, y=lon, z=z, param1=param1, param2=param2
    )


def jump(target: float, repeat: float = 1.0) -> MissionItem:
    return MissionItem(command=MavCmd.DO_JUMP, frame=MavFrame.MISSION, param1=target, param2=repeat)


def error_of(item: MissionItem, index: int) -> MissionError:
    with pytest.raises(MissionError) as info:
        validate_item(item, index)
    return info.value


# -- validate_item ---------------------------------------------------------------


def test_a_plain_waypoint_is_valid() -> None:
    validate_item(wp(), 1)
    validate_item(HOME, 0)


@pytest.mark.parametrize("frame", [1, 4, 7, 8, 9, 12, 99])
def test_unsupported_frame_is_refused(frame: int) -> None:
    err = error_of(wp(frame=frame), 3)
    assert err.index == 3
    assert "unsupported frame" in err.detail
    assert str(frame) in err.detail


@pytest.mark.parametrize("frame", sorted(GLOBAL_FRAMES))
def test_every_global_frame_is_accepted_for_a_waypoint(frame: int) -> None:
    validate_item(wp(frame=frame), 1)


def test_a_waypoint_in_the_mission_frame_needs_a_global_frame() -> None:
    err = error_of(wp(frame=MavFrame.MISSION), 2)
    assert "global frame" in err.detail


def test_mission_frame_is_fine_for_commands_without_position() -> None:
    validate_item(
        MissionItem(command=MavCmd.DO_CHANGE_SPEED, frame=MavFrame.MISSION, param2=2.0), 1
    )
    validate_item(MissionItem(command=MavCmd.NAV_RETURN_TO_LAUNCH, frame=MavFrame.MISSION), 1)


@pytest.mark.parametrize("lat", [90.0001, -90.5, 180.0, -1000.0])
def test_latitude_out_of_range(lat: float) -> None:
    err = error_of(wp(lat=lat), 1)
    assert "latitude" in err.detail


@pytest.mark.parametrize("lon", [180.0001, -180.5, 360.0])
def test_longitude_out_of_range(lon: float) -> None:
    err = error_of(wp(lon=lon), 1)
    assert "longitude" in err.detail


@pytest.mark.parametrize("lat, lon", [(90.0, 180.0), (-90.0, -180.0)])
def test_the_extreme_coordinates_are_on_the_earth(lat: float, lon: float) -> None:
    validate_item(wp(lat=lat, lon=lon), 1)


def test_a_position_that_is_not_a_number_is_refused() -> None:
    assert "not a number" in error_of(wp(lat=math.nan), 1).detail
    assert "not a number" in error_of(wp(lon=math.nan), 1).detail
    assert "not a number" in error_of(wp(z=math.nan), 1).detail


@pytest.mark.parametrize("index", [1, 2, 17])
@pytest.mark.parametrize(
    "command", [MavCmd.NAV_WAYPOINT, MavCmd.NAV_LOITER_TIME, MavCmd.NAV_LOITER_UNLIM]
)
def test_zero_zero_is_not_a_waypoint_past_home(index: int, command: int) -> None:
    err = error_of(MissionItem(command=command, x=0.0, y=0.0), index)
    assert err.index == index
    assert "0,0" in err.detail


def test_set_home_at_zero_zero_is_refused_but_current_position_is_fine() -> None:
    # p1 = 0 means "use x/y": 0,0 would put home in the Gulf of Guinea.
    err = error_of(MissionItem(command=MavCmd.DO_SET_HOME, param1=0.0, x=0.0, y=0.0), 3)
    assert "0,0" in err.detail
    validate_item(MissionItem(command=MavCmd.DO_SET_HOME, param1=1.0, x=0.0, y=0.0), 3)


def test_zero_zero_is_allowed_in_the_home_slot() -> None:
    validate_item(MissionItem(command=MavCmd.NAV_WAYPOINT, frame=MavFrame.GLOBAL), 0)
    validate_item(home_item(0.0, 0.0, 0.0), 0)


def test_zero_latitude_alone_is_a_real_place() -> None:
    validate_item(wp(lat=0.0, lon=10.0), 1)
    validate_item(wp(lat=10.0, lon=0.0), 1)


def test_home_slot_coordinates_are_still_range_checked() -> None:
    assert "latitude" in error_of(home_item(95.0, 0.0, 0.0), 0).detail


@pytest.mark.parametrize("field", ["param1", "param2", "param3", "param4", "x", "y", "z"])
@pytest.mark.parametrize("value", [math.inf, -math.inf])
def test_infinite_values_are_refused(field: str, value: float) -> None:
    changes: dict[str, Any] = {field: value}
    err = error_of(replace(wp(), **changes), 4)
    label = {"x": "latitude", "y": "longitude", "z": "altitude"}.get(field, field)
    assert err.detail == f"{label} is infinite"  # the field is named, in words and in data
    assert (err.index, err.field) == (4, field)


@pytest.mark.parametrize(("field", "label"), [("x", "latitude"), ("y", "longitude")])
def test_a_position_off_the_earth_names_its_field(field: str, label: str) -> None:
    changes: dict[str, Any] = {field: 191.0}
    err = error_of(replace(wp(), **changes), 3)
    assert err.detail == f"{label} 191.0 out of range"
    assert str(err) == f"item 3: {label} 191.0 out of range"
    assert (err.index, err.field) == (3, field)


@pytest.mark.parametrize(
    ("field", "label"), [("x", "latitude"), ("y", "longitude"), ("z", "altitude")]
)
def test_a_position_that_is_not_a_number_names_its_field(field: str, label: str) -> None:
    changes: dict[str, Any] = {field: math.nan}
    err = error_of(replace(wp(), **changes), 2)
    assert err.detail == f"{label} is not a number"
    assert (err.index, err.field) == (2, field)


def speed_item(speed: float) -> MissionItem:
    return MissionItem(command=MavCmd.DO_CHANGE_SPEED, frame=2, param1=1.0, param2=speed)


@pytest.mark.parametrize("speed", [2.5, 1.0, -1.0, 0.0])
def test_speeds_the_frame_can_drive_or_no_change_are_kept(speed: float) -> None:
    check_speeds(Mission.from_items([home_item(LAT, LON, 0.0), wp(), speed_item(speed)]), 2.5)


@pytest.mark.parametrize(
    ("speed", "detail"),
    [
        (1e30, "speed 1e+30 above the top 2.5 m/s"),
        (2.51, "speed 2.51 above the top 2.5 m/s"),
        (math.nan, "speed is not a number"),
    ],
)
def test_a_speed_above_the_frames_top_is_refused_naming_the_item(speed: float, detail: str) -> None:
    mission = Mission.from_items(
        [home_item(LAT, LON, 0.0), wp(), speed_item(2.0), speed_item(speed)]
    )
    with pytest.raises(MissionError) as caught:
        check_speeds(mission, 2.5)
    assert (caught.value.index, caught.value.field, caught.value.detail) == (3, "param2", detail)


def test_nan_parameters_mean_no_change_and_are_kept() -> None:
    # DO_SET_HOME's p4 (yaw) NaN is MAVLink's "unchanged".
    item = MissionItem(
        command=MavCmd.DO_SET_HOME, param1=1.0, param4=math.nan, frame=MavFrame.MISSION
    )
    validate_item(item, 3)


@pytest.mark.parametrize("command", [MavCmd.NAV_WAYPOINT, MavCmd.NAV_LOITER_TIME])
@pytest.mark.parametrize("p1", [-0.1, -5.0, math.nan])
def test_negative_or_missing_times_are_refused(command: int, p1: float) -> None:
    err = error_of(MissionItem(command=command, x=LAT, y=LON, param1=p1), 2)
    assert "time" in err.detail


def test_loiter_unlim_has_no_time_to_check() -> None:
    validate_item(MissionItem(command=MavCmd.NAV_LOITER_UNLIM, x=LAT, y=LON, param1=-1.0), 1)


@pytest.mark.parametrize("command", [-1, 65536, 100000])
def test_command_number_out_of_range(command: int) -> None:
    assert "out of range" in error_of(MissionItem(command=command), 1).detail


def test_unknown_commands_in_range_are_stored() -> None:
    # Kept so that a download returns what was uploaded; the executor skips them.
    validate_item(MissionItem(command=31000, frame=MavFrame.MISSION), 1)
    validate_item(MissionItem(command=21, frame=MavFrame.MISSION), 1)


@pytest.mark.parametrize("target", [0.0, -1.0, 1.5, math.nan])
def test_do_jump_target_must_be_an_item(target: float) -> None:
    assert "DO_JUMP target" in error_of(jump(target), 2).detail


@pytest.mark.parametrize("repeat", [-2.0, 0.5, math.nan])
def test_do_jump_repeat_count_must_be_an_integer_from_minus_one(repeat: float) -> None:
    assert "repeat count" in error_of(jump(1.0, repeat), 2).detail


@pytest.mark.parametrize("repeat", [-1.0, 0.0, 3.0])
def test_do_jump_repeat_counts_that_are_valid(repeat: float) -> None:
    validate_item(jump(1.0, repeat), 2)


def test_do_set_home_with_a_position_is_checked_like_a_waypoint() -> None:
    bad = MissionItem(command=MavCmd.DO_SET_HOME, param1=0.0, x=123.0, y=LON)
    assert "latitude" in error_of(bad, 2).detail
    # p1 = 1 (use the current position): x/y are not a position.
    validate_item(
        MissionItem(command=MavCmd.DO_SET_HOME, param1=1.0, x=123.0, frame=MavFrame.MISSION), 2
    )


# -- MissionError ----------------------------------------------------------------


def test_mission_error_carries_index_and_detail() -> None:
    err = MissionError("latitude 99 out of range", 7)
    assert err.index == 7
    assert err.detail == "latitude 99 out of range"
    assert str(err) == "item 7: latitude 99 out of range"
    assert isinstance(err, ValueError)


def test_mission_error_without_an_index() -> None:
    err = MissionError("too many items")
    assert err.index is None
    assert err.detail == "too many items"
    assert str(err) == "too many items"


# -- Mission -----------------------------------------------------------------------


def test_from_items_names_the_bad_item() -> None:
    with pytest.raises(MissionError) as info:
        Mission.from_items([HOME, wp(), wp(lat=91.0), wp()])
    assert info.value.index == 2


def test_do_jump_target_past_the_end_is_refused() -> None:
    with pytest.raises(MissionError) as info:
        Mission.from_items([HOME, wp(), jump(3.0)])
    assert info.value.index == 2
    assert "past the last item" in info.value.detail


def test_do_jump_to_the_last_item_is_fine() -> None:
    mission = Mission.from_items([HOME, wp(), jump(2.0, 0.0)])
    assert len(mission) == 3


def test_has_nav_items_ignores_home() -> None:
    assert not Mission().has_nav_items()
    assert not Mission.from_items([HOME]).has_nav_items()
    do_only = MissionItem(command=MavCmd.DO_CHANGE_SPEED, frame=MavFrame.MISSION, param2=1.0)
    assert not Mission.from_items([HOME, do_only]).has_nav_items()
    assert Mission.from_items([HOME, do_only, wp()]).has_nav_items()
    rtl = MissionItem(command=MavCmd.NAV_RETURN_TO_LAUNCH, frame=MavFrame.MISSION)
    assert Mission.from_items([HOME, rtl]).has_nav_items()


def test_home_property() -> None:
    assert Mission().home is None
    assert Mission.from_items([HOME, wp()]).home == HOME


def test_with_home_replaces_slot_zero() -> None:
    mission = Mission.from_items([HOME, wp(), wp(lat=LAT + 0.002)])
    new_home = home_item(LAT + 0.0005, LON + 0.0005, 150.0)
    moved = mission.with_home(new_home)
    assert moved.items[0] == new_home
    assert moved.items[1:] == mission.items[1:]
    assert mission.items[0] == HOME  # the original is immutable


def test_with_home_on_an_empty_mission_adds_the_slot() -> None:
    mission = Mission().with_home(HOME)
    assert mission.items == (HOME,)


def test_with_home_validates() -> None:
    with pytest.raises(MissionError) as info:
        Mission.from_items([HOME, wp()]).with_home(home_item(0.0, 200.0, 0.0))
    assert info.value.index == 0


def test_is_nav_and_has_position() -> None:
    assert wp().is_nav and wp().has_position
    assert MissionItem(command=MavCmd.NAV_DELAY).is_nav
    assert not MissionItem(command=MavCmd.NAV_DELAY).has_position
    assert not MissionItem(command=MavCmd.DO_JUMP).is_nav
    assert not MissionItem(command=MavCmd.CONDITION_DELAY).is_nav
    assert MissionItem(command=MavCmd.DO_SET_HOME, param1=0.0).has_position
    assert not MissionItem(command=MavCmd.DO_SET_HOME, param1=1.0).has_position


def test_home_item_is_a_global_waypoint() -> None:
    item = home_item(1.0, 2.0, 3.0)
    assert item.command == MavCmd.NAV_WAYPOINT
    assert item.frame == MavFrame.GLOBAL
    assert (item.x, item.y, item.z) == (1.0, 2.0, 3.0)


def test_renumbered_jump_moves_only_jumps() -> None:
    assert renumbered_jump(jump(3.0, 2.0), 1).param1 == 4.0
    assert renumbered_jump(jump(3.0, 2.0), 1).param2 == 2.0
    assert renumbered_jump(wp(), 1) == wp()


@pytest.mark.slow
@given(
    lat=st.floats(-90.0, 90.0),
    lon=st.floats(-180.0, 180.0),
    hold=st.floats(0.0, 1e6),
    radius=st.floats(0.0, 1e3),
)
def test_any_waypoint_on_the_earth_is_valid(
    lat: float, lon: float, hold: float, radius: float
) -> None:
    if lat == 0.0 and lon == 0.0:
        lat = 1.0
    Mission.from_items([HOME, wp(lat=lat, lon=lon, param1=hold, param2=radius)])


@pytest.mark.slow
@given(
    command=st.integers(0, 65535),
    frame=st.integers(0, 20),
    values=st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=7, max_size=7),
    index=st.integers(0, 5),
)
def test_validate_item_either_accepts_or_raises_mission_error(
    command: int, frame: int, values: list[float], index: int
) -> None:
    p1, p2, p3, p4, x, y, z = values
    item = MissionItem(
        command=command, frame=frame, param1=p1, param2=p2, param3=p3, param4=p4, x=x, y=y, z=z
    )
    try:
        validate_item(item, index)
    except MissionError as err:
        assert err.index == index
        return
    # Accepted: nothing infinite, and a positional item is on the Earth.
    assert not any(math.isinf(v) for v in values)
    if item.has_position:
        assert -90.0 <= x <= 90.0 and -180.0 <= y <= 180.0
