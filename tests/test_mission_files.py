"""Tests of autopilot.mission_files: .plan and QGC WPL 110 reading and writing."""

from __future__ import annotations

import copy
import json
import math
import os
import pickle
from collections.abc import Callable
from dataclasses import astuple, replace
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot.mission import (
    GLOBAL_FRAMES,
    POSITION_COMMANDS,
    MavCmd,
    MavFrame,
    Mission,
    MissionError,
    MissionItem,
    home_item,
)
from autopilot.mission_files import (
    MissionFileError,
    format_plan,
    format_wpl,
    parse_plan,
    parse_wpl,
    read_mission_file,
    write_mission_file,
)

DATA = Path(__file__).parent / "data" / "missions"
NAN = math.nan


# --------------------------------------------------------------------------
# Helpers


def comparable(mission: Mission) -> list[tuple[object, ...]]:
    """The items as tuples in which NaN equals NaN."""
    return [
        tuple("NaN" if isinstance(v, float) and math.isnan(v) else v for v in astuple(item))
        for item in mission.items
    ]


def assert_same_mission(actual: Mission, expected: Mission) -> None:
    assert comparable(actual) == comparable(expected)


def waypoint(lat: float, lon: float, **kwargs: Any) -> MissionItem:
    return MissionItem(command=MavCmd.NAV_WAYPOINT, x=lat, y=lon, **kwargs)


HOME = home_item(-35.363262, 149.165237, 584.09)

#: What tests/data/missions/rover_qgc.plan holds.
QGC_PLAN_MISSION = Mission.from_items(
    [
        HOME,
        waypoint(-35.3629413, 149.1647812, param4=NAN),
        MissionItem(
            command=MavCmd.DO_CHANGE_SPEED,
            frame=MavFrame.MISSION,
            param1=1,
            param2=1.5,
            param3=-1,
        ),
        waypoint(-35.3622154, 149.1651387, param4=NAN),
        MissionItem(
            command=MavCmd.NAV_LOITER_TIME, param1=15, param4=1, x=-35.3618801, y=149.1659023
        ),
        waypoint(-35.3624632, 149.1663571, param4=NAN),
        MissionItem(command=MavCmd.DO_JUMP, frame=MavFrame.MISSION, param1=3, param2=2),
        MissionItem(command=MavCmd.NAV_RETURN_TO_LAUNCH, frame=MavFrame.MISSION),
    ]
)

#: What tests/data/missions/rover_mavproxy.waypoints holds: the same route,
#: with home's altitude as MAVProxy rounds it and 0 where QGC writes null.
MAVPROXY_MISSION = Mission.from_items(
    [
        replace(HOME, z=584.090027),
        *(
            replace(item, param4=0.0) if math.isnan(item.param4) else item
            for item in QGC_PLAN_MISSION.items[1:]
        ),
    ]
)


def small_mission() -> Mission:
    return Mission.from_items(
        [
            home_item(47.3977419, 8.5455938, 488.0),
            waypoint(47.398, 8.546, param4=NAN),
            MissionItem(command=MavCmd.DO_JUMP, frame=MavFrame.MISSION, param1=1, param2=-1),
        ]
    )


def plan_document() -> dict[str, Any]:
    """A minimal valid plan, as QGroundControl writes it: two waypoints and a DO_JUMP."""

    def simple(command: int, frame: int, jump_id: int, params: list[float | None]) -> Any:
        return {
            "autoContinue": True,
            "command": command,
            "doJumpId": jump_id,
            "frame": frame,
            "params": params,
            "type": "SimpleItem",
        }

    return {
        "fileType": "Plan",
        "geoFence": {"circles": [], "polygons": [], "version": 2},
        "groundStation": "QGroundControl",
        "mission": {
            "cruiseSpeed": 2,
            "firmwareType": 3,
            "hoverSpeed": 5,
            "items": [
                simple(16, 3, 1, [0, 0, 0, None, 47.398, 8.546, 0]),
                simple(16, 3, 2, [0, 0, 0, None, 47.399, 8.547, 0]),
                simple(177, 2, 3, [1, 1, 0, 0, 0, 0, 0]),
            ],
            "plannedHomePosition": [47.3977419, 8.5455938, 488.0],
            "vehicleType": 10,
            "version": 2,
        },
        "rallyPoints": {"points": [], "version": 2},
        "version": 1,
    }


def plan_error(document: object, source: str = "mission.plan") -> str:
    text = document if isinstance(document, str) else json.dumps(document)
    with pytest.raises(MissionFileError) as info:
        parse_plan(text, source)
    return str(info.value)


WPL_GOOD = (
    "QGC WPL 110\n"
    "0\t1\t0\t16\t0\t0\t0\t0\t47.3977419\t8.5455938\t488.0\t1\n"
    "1\t0\t3\t16\t0\t0\t0\t0\t47.398\t8.546\t0\t1\n"
    "2\t0\t3\t16\t0\t0\t0\t0\t47.399\t8.547\t0\t1\n"
    "3\t0\t2\t177\t1\t1\t0\t0\t0\t0\t0\t1\n"
)


def wpl_lines() -> list[str]:
    return WPL_GOOD.splitlines()


def wpl_error(text: str, source: str = "route.waypoints") -> str:
    with pytest.raises(MissionFileError) as info:
        parse_wpl(text, source)
    return str(info.value)


# --------------------------------------------------------------------------
# Generated missions


lats = st.floats(min_value=-89.0, max_value=89.0)
lons = st.floats(min_value=-179.0, max_value=179.0)
finite = st.floats(allow_nan=False, allow_infinity=False)
finite_or_nan = finite | st.just(NAN)
other_commands = st.integers(min_value=0, max_value=65535).filter(
    lambda c: c not in POSITION_COMMANDS and c not in (MavCmd.DO_JUMP, MavCmd.DO_SET_HOME)
)


@st.composite
def positions(draw: st.DrawFn) -> tuple[float, float]:
    lat, lon = draw(lats), draw(lons)
    # 0,0 is refused as a waypoint (mission.py), so move off it.
    return (lat, lon) if (lat, lon) != (0.0, 0.0) else (lat, 1.0)


@st.composite
def positional_items(draw: st.DrawFn) -> MissionItem:
    lat, lon = draw(positions())
    command = draw(st.sampled_from([*sorted(POSITION_COMMANDS), MavCmd.DO_SET_HOME]))
    return MissionItem(
        command=command,
        frame=draw(st.sampled_from(sorted(GLOBAL_FRAMES))),
        # Hold/loiter times must be >= 0; DO_SET_HOME needs 0 to use the position.
        param1=0.0 if command == MavCmd.DO_SET_HOME else draw(st.floats(0.0, 1e6)),
        param2=draw(finite),
        param3=draw(finite),
        # NaN yaw ("keep heading") is what QGroundControl writes for waypoints.
        param4=draw(finite_or_nan),
        x=lat,
        y=lon,
        z=draw(finite),
        autocontinue=draw(st.booleans()),
    )


@st.composite
def other_items(draw: st.DrawFn, *, values: st.SearchStrategy[float]) -> MissionItem:
    return MissionItem(
        command=draw(other_commands),
        frame=draw(st.sampled_from(list(MavFrame))),
        param1=draw(values),
        param2=draw(values),
        param3=draw(values),
        param4=draw(values),
        x=draw(values),
        y=draw(values),
        z=draw(values),
        autocontinue=draw(st.booleans()),
    )


@st.composite
def missions(draw: st.DrawFn, *, values: st.SearchStrategy[float] = finite) -> Mission:
    lat, lon = draw(positions())
    items = [home_item(lat, lon, draw(finite))]
    kinds = draw(st.lists(st.sampled_from(["position", "other", "jump"]), max_size=10))
    for kind in kinds:
        if kind == "position":
            items.append(draw(positional_items()))
        elif kind == "other":
            items.append(draw(other_items(values=values)))
        else:
            target = draw(st.integers(min_value=1, max_value=len(kinds)))
            repeat = draw(st.integers(min_value=-1, max_value=1000))
            items.append(
                MissionItem(
                    command=MavCmd.DO_JUMP,
                    frame=MavFrame.MISSION,
                    param1=float(target),
                    param2=float(repeat),
                    autocontinue=draw(st.booleans()),
                )
            )
    return Mission.from_items(items)


@st.composite
def wpl_missions(draw: st.DrawFn) -> Mission:
    """Anything WPL can hold: NaN in any field that allows it, an odd home, no items at all."""
    shape = draw(st.sampled_from(["usual", "odd home", "empty"]))
    if shape == "empty":
        return Mission()
    mission = draw(missions(values=finite_or_nan))
    if shape == "usual":
        return mission
    # A home slot that is not a position (a plan cannot hold one; WPL can).
    home = draw(other_items(values=finite_or_nan).filter(lambda i: i.frame not in GLOBAL_FRAMES))
    return Mission.from_items([home, *mission.items[1:]])


# --------------------------------------------------------------------------
# Good files


def test_qgc_saved_plan_reads_as_expected() -> None:
    mission = read_mission_file(DATA / "rover_qgc.plan")
    assert_same_mission(mission, QGC_PLAN_MISSION)


def test_mavproxy_waypoints_read_as_expected() -> None:
    mission = read_mission_file(DATA / "rover_mavproxy.waypoints")
    assert_same_mission(mission, MAVPROXY_MISSION)


def test_plan_null_yaw_is_nan_and_null_position_of_non_positional_is_zero() -> None:
    document = plan_document()
    document["mission"]["items"].append(
        {
            "autoContinue": False,
            "command": MavCmd.DO_CHANGE_SPEED,
            "frame": MavFrame.MISSION,
            "params": [1, 3.5, None, None, None, None, None],
            "type": "SimpleItem",
        }
    )
    mission = parse_plan(json.dumps(document), "p.plan")
    speed = mission.items[-1]
    assert math.isnan(speed.param3) and math.isnan(speed.param4)
    assert (speed.x, speed.y, speed.z) == (0.0, 0.0, 0.0)
    assert speed.autocontinue is False


def test_plan_do_jump_targets_are_mapped_from_do_jump_id_to_index() -> None:
    # QGroundControl keeps the ids it read; they need not be 1, 2, 3, ...
    document = plan_document()
    items = document["mission"]["items"]
    for entry, jump_id in zip(items, (10, 20, 30), strict=True):
        entry["doJumpId"] = jump_id
    items[2]["params"][0] = 20  # the DO_JUMP goes to the second waypoint
    mission = parse_plan(json.dumps(document), "p.plan")
    assert mission.items[3].command == MavCmd.DO_JUMP
    assert mission.items[3].param1 == 2.0


def test_plan_do_jump_id_is_optional_for_items_that_are_not_targets() -> None:
    document = plan_document()
    del document["mission"]["items"][1]["doJumpId"]
    mission = parse_plan(json.dumps(document), "p.plan")
    assert mission.items[3].param1 == 1.0


def test_plan_without_planned_home_takes_home_from_first_positional_item() -> None:
    document = plan_document()
    del document["mission"]["plannedHomePosition"]
    items = document["mission"]["items"]
    items.insert(0, {**items[2], "doJumpId": 99})  # a DO_JUMP before any position
    items[-1]["params"][0] = 1
    mission = parse_plan(json.dumps(document), "p.plan")
    assert mission.home == home_item(47.398, 8.546, 0.0)
    assert len(mission) == 5


def test_plan_with_no_items_is_home_only() -> None:
    document = plan_document()
    document["mission"]["items"] = []
    mission = parse_plan(json.dumps(document), "p.plan")
    assert mission.items == (home_item(47.3977419, 8.5455938, 488.0),)


def test_plan_ignores_extra_keys_fence_and_rally() -> None:
    document = plan_document()
    document["geoFence"]["polygons"] = [{"inclusion": True, "polygon": [[1, 2], [3, 4]]}]
    document["mission"]["items"][0]["someFutureKey"] = {"x": 1}
    mission = parse_plan(json.dumps(document), "p.plan")
    assert len(mission) == 4


def test_wpl_accepts_spaces_crlf_trailing_blank_lines_and_header_whitespace() -> None:
    text = (
        "QGC WPL 110  \r\n"
        + "\r\n".join("  ".join(line.split("\t")) + " " for line in wpl_lines()[1:])
        + "\r\n\r\n  \n\t\n"
    )
    assert_same_mission(parse_wpl(text, "r.txt"), parse_wpl(WPL_GOOD, "r.txt"))


def test_wpl_mixed_tabs_and_spaces() -> None:
    lines = wpl_lines()
    lines[2] = lines[2].replace("\t", " \t ", 3)
    assert_same_mission(parse_wpl("\n".join(lines), "r.txt"), parse_wpl(WPL_GOOD, "r.txt"))


def test_wpl_without_final_newline() -> None:
    assert len(parse_wpl(WPL_GOOD.rstrip("\n"), "r.txt")) == 4


def test_wpl_header_only_is_the_empty_mission() -> None:
    assert parse_wpl("QGC WPL 110\n", "r.txt") == Mission()
    assert format_wpl(Mission()) == "QGC WPL 110\n"


def test_wpl_reads_nan_and_exponents() -> None:
    lines = wpl_lines()
    lines[3] = "2\t0\t2\t178\t1\tnan\t-NaN\t1e-05\t0\t0\t1E+3\t0"
    mission = parse_wpl("\n".join(lines), "r.txt")
    item = mission.items[2]
    assert math.isnan(item.param2) and math.isnan(item.param3)
    assert item.param4 == 1e-05
    assert item.z == 1000.0
    assert item.autocontinue is False


def test_wpl_keeps_unknown_commands() -> None:
    lines = wpl_lines()
    lines[3] = "2\t0\t2\t31000\t1\t2\t3\t4\t5\t6\t7\t1"
    assert parse_wpl("\n".join(lines), "r.txt").items[2].command == 31000


# --------------------------------------------------------------------------
# Writing


def test_format_plan_has_what_qgroundcontrol_expects() -> None:
    document = json.loads(format_plan(small_mission()))
    assert document["fileType"] == "Plan"
    assert document["groundStation"] == "QGroundControl"
    assert document["version"] == 1
    assert document["geoFence"] == {"circles": [], "polygons": [], "version": 2}
    assert document["rallyPoints"] == {"points": [], "version": 2}
    mission = document["mission"]
    assert mission["firmwareType"] == 3
    assert mission["vehicleType"] == 10
    assert mission["version"] == 2
    assert isinstance(mission["cruiseSpeed"], float)
    assert isinstance(mission["hoverSpeed"], float)
    assert mission["plannedHomePosition"] == [47.3977419, 8.5455938, 488.0]
    wp, jump = mission["items"]
    assert wp == {
        "AMSLAltAboveTerrain": None,
        "Altitude": 0.0,
        "AltitudeMode": 1,
        "autoContinue": True,
        "command": 16,
        "doJumpId": 1,
        "frame": 3,
        "params": [0.0, 0.0, 0.0, None, 47.398, 8.546, 0.0],
        "type": "SimpleItem",
    }
    assert jump["doJumpId"] == 2
    assert jump["command"] == 177
    assert jump["params"][0] == 1.0  # target index == target's doJumpId


def test_format_plan_is_strict_json() -> None:
    text = format_plan(small_mission())
    assert "NaN" not in text
    json.loads(text, parse_constant=lambda token: pytest.fail(f"non-JSON {token}"))
    assert text.endswith("}\n")


@pytest.mark.parametrize(
    ("frame", "mode"),
    [
        (MavFrame.GLOBAL, 2),
        (MavFrame.GLOBAL_INT, 2),
        (MavFrame.GLOBAL_RELATIVE_ALT, 1),
        (MavFrame.GLOBAL_RELATIVE_ALT_INT, 1),
        (MavFrame.GLOBAL_TERRAIN_ALT, 4),
        (MavFrame.GLOBAL_TERRAIN_ALT_INT, 4),
        (MavFrame.MISSION, 1),
    ],
)
def test_format_plan_altitude_mode_follows_frame(frame: MavFrame, mode: int) -> None:
    item = (
        waypoint(1.0, 2.0, frame=frame, z=12.5)
        if frame in GLOBAL_FRAMES
        else MissionItem(command=MavCmd.DO_CHANGE_SPEED, frame=frame, z=12.5)
    )
    mission = Mission.from_items([home_item(1.0, 1.0, 0.0), item])
    (entry,) = json.loads(format_plan(mission))["mission"]["items"]
    assert entry["AltitudeMode"] == mode
    assert entry["Altitude"] == 12.5


def test_format_plan_refuses_a_mission_without_home_position() -> None:
    with pytest.raises(MissionError, match="empty mission"):
        format_plan(Mission())
    odd_home = MissionItem(command=MavCmd.DO_CHANGE_SPEED, frame=MavFrame.MISSION)
    with pytest.raises(MissionError, match="item 0: home has no global position"):
        format_plan(Mission.from_items([odd_home]))


def test_format_wpl_exact_text() -> None:
    assert format_wpl(small_mission()) == (
        "QGC WPL 110\n"
        "0\t1\t0\t16\t0.0\t0.0\t0.0\t0.0\t47.3977419\t8.5455938\t488.0\t1\n"
        "1\t0\t3\t16\t0.0\t0.0\t0.0\tnan\t47.398\t8.546\t0.0\t1\n"
        "2\t0\t2\t177\t1.0\t-1.0\t0.0\t0.0\t0.0\t0.0\t0.0\t1\n"
    )


def test_fixtures_round_trip_through_both_formats() -> None:
    for mission in (QGC_PLAN_MISSION, MAVPROXY_MISSION):
        assert_same_mission(parse_plan(format_plan(mission), "x.plan"), mission)
        assert_same_mission(parse_wpl(format_wpl(mission), "x.txt"), mission)


def test_wpl_round_trips_nan_position_of_non_positional_items() -> None:
    mission = Mission.from_items(
        [HOME, MissionItem(command=MavCmd.NAV_RETURN_TO_LAUNCH, x=NAN, y=NAN, z=NAN)]
    )
    assert_same_mission(parse_wpl(format_wpl(mission), "x.txt"), mission)


@pytest.mark.slow
@settings(deadline=None, max_examples=300)
@given(missions())
def test_plan_round_trip(mission: Mission) -> None:
    assert_same_mission(parse_plan(format_plan(mission), "gen.plan"), mission)


@pytest.mark.slow
@settings(deadline=None, max_examples=300)
@given(wpl_missions())
def test_wpl_round_trip(mission: Mission) -> None:
    text = format_wpl(mission)
    assert_same_mission(parse_wpl(text, "gen.waypoints"), mission)
    # Idempotent: what we write is exactly what we would write again.
    assert format_wpl(parse_wpl(text, "gen.waypoints")) == text


@pytest.mark.slow
@settings(deadline=None, max_examples=100)
@given(missions())
def test_plan_and_wpl_agree(mission: Mission) -> None:
    from_plan = parse_plan(format_plan(mission), "gen.plan")
    from_wpl = parse_wpl(format_wpl(mission), "gen.waypoints")
    assert_same_mission(from_plan, from_wpl)


# --------------------------------------------------------------------------
# .plan errors


def test_plan_not_json_names_the_json_line() -> None:
    text = '{\n    "fileType": "Plan",\n    oops\n}\n'
    message = plan_error(text)
    assert message.startswith("mission.plan: line 3: not JSON: ")


def test_plan_empty_text_is_not_json() -> None:
    assert plan_error("").startswith("mission.plan: line 1: not JSON")


def test_plan_deeply_nested_json_is_an_error() -> None:
    assert "nested too deeply" in plan_error("[" * 100_000)


def test_plan_nan_literal_is_refused_with_its_item() -> None:
    document = plan_document()
    text = json.dumps(document).replace('"params": [0,', '"params": [NaN,', 1)
    message = plan_error(text)
    assert message.startswith("mission.plan: item 1: params[0] must be a number or null")
    assert "NaN (not JSON" in message


@pytest.mark.parametrize(
    ("mutate", "expected"),
    [
        (lambda d: d.clear() or d.update(a=1), "mission.plan: fileType is missing"),
        (
            lambda d: d.update(fileType="GeoFence"),
            "mission.plan: fileType is the string 'GeoFence'",
        ),
        (lambda d: d.pop("version"), "mission.plan: version is missing"),
        (lambda d: d.update(version=2), "mission.plan: version is 2, only version 1"),
        (lambda d: d.update(version="1"), "mission.plan: version must be a whole number"),
        (lambda d: d.pop("mission"), "mission.plan: mission is missing"),
        (lambda d: d.update(mission=[]), "mission.plan: mission must be a JSON object"),
        (lambda d: d["mission"].update(version=1), "mission.plan: mission.version is 1"),
        (lambda d: d["mission"].pop("items"), "mission.plan: mission.items is missing"),
        (lambda d: d["mission"].update(items={}), "mission.plan: mission.items must be an array"),
    ],
)
def test_plan_document_errors(mutate: Callable[[dict[str, Any]], object], expected: str) -> None:
    document = plan_document()
    mutate(document)
    assert plan_error(document).startswith(expected)


def test_plan_top_level_must_be_an_object() -> None:
    assert plan_error("[1, 2]").startswith("mission.plan: the top level must be a JSON object")


def _set(entry: dict[str, Any], key: str, value: object) -> None:
    entry[key] = value


@pytest.mark.parametrize(
    ("mutate", "expected"),
    [
        (lambda e: e.clear(), "type is missing"),
        (lambda e: _set(e, "type", "MissionItem"), "unknown item type the string 'MissionItem'"),
        (lambda e: _set(e, "type", 3), "unknown item type 3"),
        (lambda e: e.pop("command"), "command is missing"),
        (lambda e: _set(e, "command", "16"), "command must be a whole number, got the string"),
        (lambda e: _set(e, "command", True), "command must be a whole number, got true"),
        (lambda e: _set(e, "command", 16.5), "command must be a whole number, got 16.5"),
        (lambda e: _set(e, "command", 70000), "command 70000 out of range"),
        (lambda e: e.pop("frame"), "frame is missing"),
        (lambda e: _set(e, "frame", 7), "unsupported frame 7"),
        (lambda e: e.pop("autoContinue"), "autoContinue is missing"),
        (lambda e: _set(e, "autoContinue", 1), "autoContinue must be true or false, got 1"),
        (lambda e: e.pop("params"), "params is missing"),
        (lambda e: _set(e, "params", [0] * 6), "params must be an array of 7 numbers or nulls"),
        (lambda e: _set(e, "params", None), "params must be an array of 7 numbers or nulls"),
        (lambda e: e["params"].__setitem__(2, "0"), "params[2] must be a number or null"),
        (lambda e: e["params"].__setitem__(1, False), "params[1] must be a number or null"),
        (lambda e: e["params"].__setitem__(4, None), "latitude is not a number"),
        (lambda e: e["params"].__setitem__(4, 95.0), "latitude 95.0 out of range"),
        (lambda e: e["params"].__setitem__(6, 10**400), "altitude is infinite"),
        (lambda e: e["params"].__setitem__(0, -3), "negative or missing time -3.0"),
        (lambda e: _set(e, "doJumpId", "1"), "doJumpId must be a whole number"),
    ],
)
def test_plan_item_errors_name_the_item(
    mutate: Callable[[dict[str, Any]], object], expected: str
) -> None:
    document = plan_document()
    mutate(document["mission"]["items"][1])
    message = plan_error(document)
    assert message.startswith("mission.plan: item 2: "), message
    assert expected in message


def test_plan_overflowing_json_number_is_infinite() -> None:
    text = json.dumps(plan_document()).replace("8.547", "1e400", 1)
    assert plan_error(text) == "mission.plan: item 2: longitude is infinite"


def test_plan_item_that_is_not_an_object() -> None:
    document = plan_document()
    document["mission"]["items"][0] = [16, 3]
    assert plan_error(document).startswith(
        "mission.plan: item 1: a mission item must be a JSON object, got an array"
    )


@pytest.mark.parametrize("kind", ["survey", "CorridorScan", "StructureScan"])
def test_plan_complex_items_are_refused_by_name_and_index(kind: str) -> None:
    document = plan_document()
    document["mission"]["items"].insert(
        2,
        {
            "complexItemType": kind,
            "polygon": [[47.39, 8.54], [47.40, 8.54], [47.40, 8.55]],
            "type": "ComplexItem",
            "version": 5,
        },
    )
    message = plan_error(document)
    assert message.startswith(f"mission.plan: item 3: complex item '{kind}' is not supported")


def test_plan_complex_item_without_its_type() -> None:
    document = plan_document()
    document["mission"]["items"][0] = {"type": "ComplexItem"}
    assert plan_error(document).startswith(
        "mission.plan: item 1: complex item without complexItemType is not supported"
    )


def test_plan_do_jump_to_unknown_id() -> None:
    document = plan_document()
    document["mission"]["items"][2]["params"][0] = 9
    assert plan_error(document) == (
        "mission.plan: item 3: DO_JUMP target doJumpId 9.0 is not in the mission"
    )


def test_plan_do_jump_with_null_target() -> None:
    document = plan_document()
    document["mission"]["items"][2]["params"][0] = None
    assert plan_error(document) == (
        "mission.plan: item 3: DO_JUMP target doJumpId null is not in the mission"
    )


def test_plan_do_jump_with_bad_repeat_count_is_a_validation_error() -> None:
    document = plan_document()
    document["mission"]["items"][2]["params"][1] = -2
    assert plan_error(document) == ("mission.plan: item 3: DO_JUMP repeat count -2.0 is invalid")


def test_plan_duplicate_do_jump_id() -> None:
    document = plan_document()
    document["mission"]["items"][1]["doJumpId"] = 1
    assert plan_error(document) == "mission.plan: item 2: doJumpId 1 is also used by item 1"


@pytest.mark.parametrize(
    ("home", "expected"),
    [
        ([1.0, 2.0], "plannedHomePosition must be [latitude, longitude, altitude], got 2 entries"),
        ("here", "plannedHomePosition must be [latitude, longitude, altitude], got the string"),
        (None, "plannedHomePosition must be [latitude, longitude, altitude], got null"),
        ([1.0, None, 3.0], "plannedHomePosition[1] must be a number, got null"),
        ([91.0, 2.0, 3.0], "plannedHomePosition: latitude 91.0 out of range"),
    ],
)
def test_plan_home_errors_name_item_zero(home: object, expected: str) -> None:
    document = plan_document()
    document["mission"]["plannedHomePosition"] = home
    message = plan_error(document)
    assert message.startswith("mission.plan: item 0: "), message
    assert expected in message


def test_plan_without_home_or_positional_item() -> None:
    document = plan_document()
    del document["mission"]["plannedHomePosition"]
    items = document["mission"]["items"]
    document["mission"]["items"] = [
        {**items[2], "command": MavCmd.NAV_RETURN_TO_LAUNCH, "doJumpId": 1}
    ]
    assert plan_error(document) == (
        "mission.plan: no plannedHomePosition and no item with a position to take home from"
    )


def test_plan_error_in_the_last_item_gives_nothing_back() -> None:
    document = plan_document()
    document["mission"]["items"].append({"type": "SimpleItem"})
    result: Mission | None = None
    with pytest.raises(MissionFileError, match="item 4: command is missing"):
        result = parse_plan(json.dumps(document), "mission.plan")
    assert result is None


# --------------------------------------------------------------------------
# WPL errors


def test_wpl_wrong_field_count_message() -> None:
    lines = wpl_lines()
    lines.append("4\t0\t3\t16\t0\t0\t0\t0\t47.4")
    assert wpl_error("\n".join(lines)) == (
        "route.waypoints: line 6: expected 12 tab-separated fields, got 9"
    )


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("", "line 1: expected the header 'QGC WPL 110', got ''"),
        ("QGC WPL 120\n", "line 1: unsupported version 'QGC WPL 120'"),
        ("QGC WPL 110 extra\n", "line 1: unsupported version 'QGC WPL 110 extra'"),
        ("qgc wpl 110\n", "line 1: expected the header 'QGC WPL 110', got 'qgc wpl 110'"),
        (" QGC WPL 110\n", "line 1: expected the header"),
        ("0\t1\t0\t16\t0\t0\t0\t0\t1\t2\t3\t1\n", "line 1: expected the header"),
    ],
)
def test_wpl_header_errors(text: str, expected: str) -> None:
    assert wpl_error(text).startswith(f"route.waypoints: {expected}")


@pytest.mark.parametrize(
    ("line_no", "replacement", "expected"),
    [
        (2, "1\t1\t0\t16\t0\t0\t0\t0\t47.39\t8.54\t488\t1", "sequence number 1, expected 0"),
        (4, "3\t0\t3\t16\t0\t0\t0\t0\t47.399\t8.547\t0\t1", "sequence number 3, expected 2"),
        (3, "x\t0\t3\t16\t0\t0\t0\t0\t47.398\t8.546\t0\t1", "field 1 (seq) must be a whole"),
        (3, "1\t0\t3.0\t16\t0\t0\t0\t0\t47.398\t8.546\t0\t1", "field 3 (frame) must be a whole"),
        (3, "1\t0\t3\t-16\t0\t0\t0\t0\t47.398\t8.546\t0\t1", "field 4 (command) must be a whole"),
        (3, "1\t0\t3\t16\tzero\t0\t0\t0\t47.398\t8.546\t0\t1", "field 5 (param1) is not a number"),
        (3, "1\t0\t3\t16\t0\t0\t0\t0\t47,398\t8.546\t0\t1", "field 9 (x) is not a number"),
        (3, "1\t0\t3\t16\t0\t0\t0\t0\t47.398\t8_546\t0\t1", "field 10 (y) is not a number"),
        (3, "1\t0\t3\t16\t0\t0\t0\t0\t47.398\t8.546\t٣\t1", "field 11 (z) is not a number"),
        (3, "1\t2\t3\t16\t0\t0\t0\t0\t47.398\t8.546\t0\t1", "field 2 (current) must be 0 or 1"),
        (3, "1\t0\t3\t16\t0\t0\t0\t0\t47.398\t8.546\t0\t5", "field 12 (autocontinue) must be 0"),
        (3, "1\t0\t3\t16\t0\t0\t0\t0\t95\t8.546\t0\t1", "item 1: latitude 95.0 out of range"),
        (3, "1\t0\t7\t16\t0\t0\t0\t0\t47.398\t8.546\t0\t1", "item 1: unsupported frame 7"),
        (3, "1\t0\t3\t16\t0\t0\t0\t0\t0\t0\t0\t1", "item 1: position 0,0 is not a waypoint"),
        (3, "1\t0\t3\t16\t0\t0\t0\t0\tinf\t8.546\t0\t1", "item 1: latitude is infinite"),
        (3, "1\t0\t3\t16\t0\t0\t0\t0\tnan\t8.546\t0\t1", "item 1: latitude is not a number"),
        (5, "3\t0\t2\t177\t9\t1\t0\t0\t0\t0\t0\t1", "item 3: DO_JUMP target 9 is past the last"),
        (5, "3\t0\t2\t177\t0\t1\t0\t0\t0\t0\t0\t1", "item 3: DO_JUMP target 0.0 is not an item"),
        (3, "", "blank line before the end of the file"),
        (3, "   \t", "blank line before the end of the file"),
        (3, "1 0 3 16 0 0 0 0 47.398 8.546 0", "expected 12 tab-separated fields, got 11"),
    ],
)
def test_wpl_line_errors_name_the_line(line_no: int, replacement: str, expected: str) -> None:
    lines = wpl_lines()
    lines[line_no - 1] = replacement
    message = wpl_error("\n".join(lines) + "\n")
    assert message.startswith(f"route.waypoints: line {line_no}: "), message
    assert expected in message


def test_wpl_huge_integer_is_an_error_not_a_crash() -> None:
    lines = wpl_lines()
    lines[2] = "1\t0\t3\t" + "9" * 5000 + "\t0\t0\t0\t0\t47.398\t8.546\t0\t1"
    assert "line 3: field 4 (command) must be a whole number" in wpl_error("\n".join(lines))


def test_wpl_error_in_the_last_line_gives_nothing_back() -> None:
    result: Mission | None = None
    with pytest.raises(MissionFileError, match="line 6"):
        result = parse_wpl(WPL_GOOD + "4\t0\t3\t16\n", "route.waypoints")
    assert result is None


# --------------------------------------------------------------------------
# Files


def test_read_chooses_by_content_before_suffix(tmp_path: Path) -> None:
    wpl_named_plan = tmp_path / "actually_wpl.plan"
    wpl_named_plan.write_text(WPL_GOOD)
    assert len(read_mission_file(wpl_named_plan)) == 4
    plan_named_txt = tmp_path / "actually_plan.txt"
    plan_named_txt.write_text("\n  " + json.dumps(plan_document()))
    assert len(read_mission_file(plan_named_txt)) == 4


@pytest.mark.parametrize(
    ("name", "expected"),
    [
        ("broken.plan", "line 1: not JSON"),
        ("broken.PLAN", "line 1: not JSON"),
        ("broken.waypoints", "line 1: expected the header 'QGC WPL 110'"),
        ("broken.txt", "line 1: expected the header 'QGC WPL 110'"),
        ("broken.csv", "line 1: not a mission file"),
        ("no_suffix", "line 1: not a mission file"),
    ],
)
def test_read_falls_back_to_suffix(tmp_path: Path, name: str, expected: str) -> None:
    path = tmp_path / name
    path.write_text("lat,lon\n1,2\n")
    with pytest.raises(MissionFileError) as info:
        read_mission_file(path)
    assert str(info.value).startswith(f"{path}: {expected}")
    assert info.value.source == str(path)


def test_read_strips_a_byte_order_mark(tmp_path: Path) -> None:
    path = tmp_path / "bom.waypoints"
    path.write_bytes(b"\xef\xbb\xbf" + WPL_GOOD.encode())
    assert len(read_mission_file(path)) == 4


def test_read_non_utf8_names_the_line(tmp_path: Path) -> None:
    path = tmp_path / "latin1.waypoints"
    path.write_bytes(WPL_GOOD.encode() + "4\t0\t3\t16\tcafé".encode("latin-1"))
    with pytest.raises(MissionFileError) as info:
        read_mission_file(path)
    assert str(info.value) == f"{path}: line 6: not UTF-8 text (byte 0xe9)"
    assert info.value.line == 6


def test_read_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "absent.plan"
    with pytest.raises(MissionFileError, match="cannot read"):
        read_mission_file(path)


def test_read_directory(tmp_path: Path) -> None:
    with pytest.raises(MissionFileError, match="is a directory"):
        read_mission_file(tmp_path)


def test_read_bad_file_gives_nothing_back(tmp_path: Path) -> None:
    path = tmp_path / "half.waypoints"
    path.write_text(WPL_GOOD + "4\t0\t3\t16\t0\t0\t0\t0\t95\t8.5\t0\t1\n")
    result: Mission | None = None
    with pytest.raises(MissionFileError, match=r"line 6: item 4: latitude 95\.0 out of range"):
        result = read_mission_file(path)
    assert result is None


@pytest.mark.parametrize("name", ["out.plan", "out.waypoints", "out.txt", "OUT.Waypoints"])
def test_write_then_read_round_trips(tmp_path: Path, name: str) -> None:
    path = tmp_path / name
    write_mission_file(path, QGC_PLAN_MISSION)
    assert_same_mission(read_mission_file(path), QGC_PLAN_MISSION)
    assert [p.name for p in tmp_path.iterdir()] == [name]


def test_write_chooses_format_by_suffix(tmp_path: Path) -> None:
    write_mission_file(tmp_path / "a.plan", small_mission())
    write_mission_file(tmp_path / "a.txt", small_mission())
    assert (tmp_path / "a.plan").read_text() == format_plan(small_mission())
    assert (tmp_path / "a.txt").read_text() == format_wpl(small_mission())


def test_write_unknown_suffix_writes_nothing(tmp_path: Path) -> None:
    path = tmp_path / "mission.json"
    with pytest.raises(MissionFileError, match=r"unknown mission file suffix '\.json'"):
        write_mission_file(path, small_mission())
    assert list(tmp_path.iterdir()) == []


def test_write_unrepresentable_mission_keeps_old_file(tmp_path: Path) -> None:
    path = tmp_path / "m.plan"
    path.write_text("old")
    with pytest.raises(MissionFileError) as info:
        write_mission_file(path, Mission())
    assert str(info.value).startswith(f"{path}: an empty mission has no home")
    assert path.read_text() == "old"


def test_write_failure_keeps_old_file_and_leaves_no_temp(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "m.waypoints"
    path.write_text("old")

    def failing_replace(src: object, dst: object) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", failing_replace)
    with pytest.raises(MissionFileError) as info:
        write_mission_file(path, small_mission())
    assert str(info.value) == f"{path}: cannot write: No space left on device"
    assert path.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["m.waypoints"]


def test_write_into_missing_directory(tmp_path: Path) -> None:
    with pytest.raises(MissionFileError, match="cannot write"):
        write_mission_file(tmp_path / "absent" / "m.plan", small_mission())


# --------------------------------------------------------------------------
# The error type


def test_mission_file_error_is_a_mission_error_with_parts() -> None:
    error = MissionFileError("r.waypoints", "bad", line=3)
    assert isinstance(error, MissionError)
    assert str(error) == "r.waypoints: line 3: bad"
    assert (error.source, error.detail, error.line, error.item) == ("r.waypoints", "bad", 3, None)
    assert str(MissionFileError("m.plan", "bad", item=2)) == "m.plan: item 2: bad"
    assert str(MissionFileError("m.plan", "bad")) == "m.plan: bad"


def test_mission_file_error_pickles() -> None:
    error = MissionFileError("m.plan", "bad", item=2)
    copy_ = pickle.loads(pickle.dumps(error))
    assert str(copy_) == str(error)
    assert (copy_.source, copy_.detail, copy_.line, copy_.item) == ("m.plan", "bad", None, 2)
    assert str(copy.copy(error)) == str(error)


def test_unset_home_at_zero_zero_loads() -> None:
    # Mission Planner writes home as 0,0 until the vehicle has one; such a file must load.
    text = (
        "QGC WPL 110\n"
        "0\t1\t0\t16\t0\t0\t0\t0\t0\t0\t0\t1\n"
        "1\t0\t3\t16\t0\t0\t0\t0\t47.398\t8.546\t0\t1\n"
    )
    mission = parse_wpl(text, "unset-home.waypoints")
    assert len(mission) == 2
    assert mission.items[0].x == 0.0 and mission.items[0].y == 0.0
