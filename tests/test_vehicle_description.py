"""Vehicle files (``autopilot.vehicle_description``) and the node built from one
(``mavlink_bridge.node.startup``): what ``rover run`` reads and serves, without the simulator."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from conftest import ORIGIN

from autopilot.vehicle_description import VehicleFileError, load_vehicle, parse_vehicle
from autopilot.vehicle_model import Ackermann, DifferentialDrive
from mavlink_bridge.node.startup import build_node, description_params, rebuilder
from mavlink_bridge.node.state_dir import StateDir
from sitl.mavlink_sitl import vehicle_of
from sitl.scenario import load_scenario
from sitl.scenarios import bundled

PLAIN = """name = "yard"
[vehicle]
frame = "ackermann"
wheelbase_m = 0.4
length_m = 0.6
width_m = 0.3
speed_max_mps = 3.0
[sonar]
count = 4
layout = "ring"
max_m = 3.0
[params]
WP_RADIUS = 1.5
[run]
speed_mps = 1.5
control_rate_hz = 40.0
[board]
link = "serial:/dev/ttyACM0:115200"
"""


def write(tmp_path: Path, text: str, name: str = "vehicle.toml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


@pytest.mark.parametrize("name", sorted(bundled()))
def test_a_scenario_file_read_as_a_vehicle_file_is_the_scenarios_vehicle(name: str) -> None:
    scenario = load_scenario(bundled()[name])
    vehicle = load_vehicle(bundled()[name])
    assert vehicle.model == scenario.model
    assert vehicle.sonar_ring == (scenario.sonar.ring if scenario.sonar is not None else None)
    assert vehicle.control_rate_hz == scenario.control_rate_hz
    assert vehicle.mission == scenario.mission
    assert vehicle.kind == "scenario"
    # The scenario's parameters, but not the simulated receiver's latency.
    expected = dict(scenario.params)
    if scenario.speed_mps is not None:
        expected["WP_SPEED"] = scenario.speed_mps
    assert dict(vehicle.params) == expected
    assert dict(vehicle_of(scenario).params) == {
        "GPS1_DELAY_MS": round(scenario.profile.gps_latency_s * 1000.0),
        **expected,
    }


def test_a_plain_vehicle_file_needs_no_home_world_or_mission(tmp_path: Path) -> None:
    vehicle = load_vehicle(write(tmp_path, PLAIN))
    assert vehicle.name == "yard"
    assert vehicle.kind == "vehicle file"
    assert isinstance(vehicle.model, Ackermann)
    assert (vehicle.model.wheelbase_m, vehicle.model.speed_max_mps) == (0.4, 3.0)
    assert vehicle.sonar_ring is not None
    mounts = vehicle.sonar_ring.mounts
    assert [round(math.degrees(m.yaw_rad)) for m in mounts] == [0, 90, 180, -90]
    assert all(m.max_m == 3.0 for m in mounts)
    # About the rear axle: the body's centre is half the wheelbase ahead of it.
    assert mounts[0].forward_m == pytest.approx(0.2 + 0.3)
    assert dict(vehicle.params) == {"WP_RADIUS": 1.5, "WP_SPEED": 1.5}
    assert vehicle.control_rate_hz == 40.0
    assert vehicle.board_link == "serial:/dev/ttyACM0:115200"
    assert len(vehicle.mission) == 0


def test_the_simulators_keys_are_accepted_and_not_read_but_a_typo_is_refused(
    tmp_path: Path,
) -> None:
    base = '[vehicle]\nframe = "differential"\nheading_deg = 90.0\nslip_std = 0.1\n'
    vehicle = load_vehicle(write(tmp_path, base + "[sonar]\nnoise_m = 0.02\ncrosstalk = true\n"))
    assert isinstance(vehicle.model, DifferentialDrive)
    assert vehicle.sonar_ring is not None and len(vehicle.sonar_ring.mounts) == 7
    with pytest.raises(VehicleFileError, match=r"\[sonar\] nosie_m: unknown key"):
        load_vehicle(write(tmp_path, base + "[sonar]\nnosie_m = 0.02\n"))
    with pytest.raises(VehicleFileError, match=r"\[vehicle\]: unknown key 'wheels'"):
        load_vehicle(write(tmp_path, base + "wheels = 4\n"))
    with pytest.raises(VehicleFileError, match=r"\[run\]: unknown key 'speed'"):
        load_vehicle(write(tmp_path, base + "[run]\nspeed = 2.0\n"))


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", r"\[vehicle\]: table is required"),
        ('[vehicle]\nframe = "tracked"\n', r"\[vehicle\] frame: must be one of"),
        ('[vehicle]\nframe = "differential"\nwheelbase_m = 0.3\n', "does not apply"),
        ('[vehicle]\nframe = "differential"\n[board]\nlink = ""\n', r"\[board\] link: must be"),
        ('[vehicle]\nframe = "differential"\n[run]\nspeed_mps = 0.0\n', r"\[run\] speed_mps"),
        ('name = 3\n[vehicle]\nframe = "differential"\n', "name: must be a string"),
    ],
)
def test_a_bad_vehicle_file_is_one_error_naming_the_file_and_key(
    tmp_path: Path, text: str, message: str
) -> None:
    path = write(tmp_path, text)
    with pytest.raises(VehicleFileError, match=message) as caught:
        load_vehicle(path)
    assert str(caught.value).startswith(str(path))


def test_the_node_is_the_described_vehicle_with_the_stored_state_on_top(
    tmp_path: Path,
) -> None:
    vehicle = load_vehicle(write(tmp_path, PLAIN))
    state = StateDir(tmp_path / "state")
    params = description_params(vehicle)
    params.set("WP_RADIUS", 2.5)
    state.store_params(params)
    startup = build_node(vehicle, ORIGIN, state, loaded={"CRUISE_SPEED": 1.2})
    built = startup.node.vehicle
    assert built.model == vehicle.model
    assert built.frame.origin == ORIGIN
    assert built.params["WP_RADIUS"] == 2.5  # stored, over the file's 1.5
    assert built.params["WP_SPEED"] == 1.5  # the file's
    assert built.params["CRUISE_SPEED"] == 1.2  # --param-file's, and stored
    assert startup.notes == []  # no mission in the file: nothing loaded
    again = rebuilder(vehicle, ORIGIN, state)(5.0)
    assert again.vehicle.params["CRUISE_SPEED"] == 1.2


def test_parse_vehicle_names_the_source_it_is_given() -> None:
    with pytest.raises(VehicleFileError, match=r"^memory: \[vehicle\] frame"):
        parse_vehicle({"vehicle": {}}, "memory", Path("."))
