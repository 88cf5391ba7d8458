"""Tests of the scenario loader (:mod:`sitl.scenario`) and the bundled scenarios."""

from __future__ import annotations

import math
import os
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from autopilot.files import LIMITS
from autopilot.mission import MavCmd, MavFrame, Mission, MissionItem, home_item
from autopilot.mission_files import format_plan, format_wpl, read_mission_file
from autopilot.vehicle_model import Ackermann, DifferentialDrive
from sitl.physics import PhysicsConfig
from sitl.runner import LockstepRun, scenario_overrides
from sitl.scenario import FIELDS, Scenario, ScenarioError, blind_to_obstacles, load_scenario
from sitl.scenarios import SCENARIO_DIR, bundled
from sitl.sensors import PROFILES
from sitl.world import FLAT, Footprint, Terrain
from sitl.worldgen import WorldGenConfig, generate_world_for_mission

HOME = "[home]\nlat = 40.95585\nlon = -76.8845\nalt = 140.0\n"
VEHICLE = '[vehicle]\nframe = "differential"\n'
MISSION = '[mission]\nfile = "mission.plan"\n'


def scenario_text(
    *,
    top: str = "",
    home: str = HOME,
    vehicle: str = VEHICLE,
    mission: str = MISSION,
    extra: str = "",
) -> str:
    return top + home + vehicle + mission + extra


def write(tmp_path: Path, text: str, *, mission: str | None = "square_50m.plan") -> Path:
    """``text`` as ``tmp_path/scenario.toml``, with a bundled mission copied as mission.plan."""
    if mission is not None:
        shutil.copy(SCENARIO_DIR / mission, tmp_path / "mission.plan")
    path = tmp_path / "scenario.toml"
    path.write_text(text, encoding="utf-8")
    return path


def load(tmp_path: Path, text: str) -> Scenario:
    return load_scenario(write(tmp_path, text))


def error_of(tmp_path: Path, text: str) -> str:
    path = write(tmp_path, text)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    message = str(info.value)
    assert message.startswith(f"{path}: "), message  # every error names the file
    assert "\n" not in message
    return message


def assert_mentions(message: str, *fragments: str) -> None:
    for fragment in fragments:
        assert fragment in message, f"{fragment!r} not in {message!r}"


# ---------------------------------------------------------------------------
# Bundled scenarios


def test_the_bundled_scenarios_are_the_expected_ones() -> None:
    assert set(bundled()) == {
        "clutter_square",
        "cul_de_sac",
        "default",
        "firmware_loop",
        "gate_narrow",
        "park_ackermann",
        "park_hills",
        "parking_exit",
        "route_1km",
        "route_1km_ackermann",
        "route_1km_field",
        "route_1km_sonar",
        "square_ideal",
        "wall_gap",
    }


@pytest.mark.parametrize("name", sorted(bundled()))
def test_every_bundled_scenario_loads(name: str) -> None:
    path = bundled()[name]
    scenario = load_scenario(path)
    assert scenario.name == name == path.stem
    assert scenario.path == path
    assert scenario.mission.has_nav_items()
    assert scenario.mission_path.is_file()
    assert scenario.mission_path.parent == SCENARIO_DIR
    assert scenario.profile in PROFILES.values()
    assert scenario.time_limit_s > 0.0
    assert scenario.control_rate_hz == 50.0
    expected_model = Ackermann if "ackermann" in name else DifferentialDrive
    assert isinstance(scenario.model, expected_model)


def test_bundled_route_1km_contents() -> None:
    s = load_scenario(bundled()["route_1km"])
    nav = [item for item in s.mission.items[1:] if item.is_nav]
    assert len(nav) == 20
    assert (s.seed, s.time_limit_s, s.speed_mps) == (7, 1200.0, 2.0)
    assert s.profile.name == "consumer"
    assert len(s.world.circles) == 3 and len(s.world.polygons) == 1
    assert s.home.lat_deg == 40.95585 and s.home.alt_m == 140.0


def test_bundled_square_ideal_contents() -> None:
    s = load_scenario(bundled()["square_ideal"])
    assert s.profile.name == "ideal"
    assert s.world.empty
    assert s.speed_mps == 2.0
    assert s.start_heading_rad == 0.0


# ---------------------------------------------------------------------------
# What a full scenario resolves to


def test_every_key_is_read(tmp_path: Path) -> None:
    text = scenario_text(
        top='name = "full"\ndescription = "all the keys"\n',
        vehicle=(
            '[vehicle]\nframe = "ackermann"\nheading_deg = 90\ntrack_width_m = 0.5\n'
            "speed_max_mps = 4.0\nturn_rate_max_degps = 90.0\nwheelbase_m = 0.6\n"
            "steer_max_deg = 25.0\nsteer_rate_max_degps = 120.0\nlength_m = 0.8\n"
            "width_m = 0.5\nactuator_tau_s = 0.2\nslip_mean = 0.01\nslip_std = 0.02\n"
        ),
        extra=(
            "[world]\nobstacles = [{ n = 1.0, e = -2, radius = 0.5 }]\n"
            "polygons = [{ points = [[5, 5], [6, 5], [6, 6]] }]\n"
            '[sensors]\nprofile = "consumer"\n'
            "[run]\nseed = 42\ntime_limit_s = 30\nspeed_mps = 1.5\ncontrol_rate_hz = 20\n"
            "[params]\nWP_RADIUS = 1.5\nTRK_REVERSE = 0\n"
        ),
    )
    s = load(tmp_path, text)
    assert s.name == "full"
    assert s.path == tmp_path / "scenario.toml"
    assert s.model == Ackermann(
        track_width_m=0.5,
        speed_max_mps=4.0,
        turn_rate_max_radps=math.radians(90.0),
        wheelbase_m=0.6,
        steer_max_rad=math.radians(25.0),
        steer_rate_max_radps=math.radians(120.0),
        length_m=0.8,
        width_m=0.5,
    )
    assert s.physics == PhysicsConfig(actuator_tau_s=0.2, slip_mean=0.01, slip_std=0.02)
    assert s.start_heading_rad == pytest.approx(math.pi / 2)
    assert s.mission_path == (tmp_path / "mission.plan").resolve()
    assert s.world.circles[0].e_m == -2.0 and s.world.circles[0].radius_m == 0.5
    assert s.world.polygons[0].points == ((5.0, 5.0), (6.0, 5.0), (6.0, 6.0))
    assert s.profile is PROFILES["consumer"]
    assert (s.seed, s.time_limit_s, s.speed_mps, s.control_rate_hz) == (42, 30.0, 1.5, 20.0)
    assert dict(s.params) == {"WP_RADIUS": 1.5, "TRK_REVERSE": 0.0}


def test_defaults(tmp_path: Path) -> None:
    s = load(tmp_path, scenario_text())
    assert s.name == "scenario"  # the file's stem
    assert s.model == DifferentialDrive()
    assert s.physics == PhysicsConfig()
    assert s.profile is PROFILES["ideal"]
    assert (s.seed, s.time_limit_s, s.speed_mps, s.control_rate_hz) == (0, 600.0, None, 50.0)
    assert s.world.empty
    assert dict(s.params) == {}


def test_the_mission_is_found_beside_the_scenario_not_in_the_cwd(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    (tmp_path / "sub").mkdir()
    monkeypatch.chdir(tmp_path / "sub")
    s = load(tmp_path, scenario_text())
    assert s.mission_path == (tmp_path / "mission.plan").resolve()


def test_a_waypoints_mission(tmp_path: Path) -> None:
    shutil.copy(SCENARIO_DIR / "route_1km.waypoints", tmp_path / "route.waypoints")
    s = load(tmp_path, scenario_text(mission='[mission]\nfile = "route.waypoints"\n'))
    assert s.mission == read_mission_file(SCENARIO_DIR / "route_1km.waypoints")


# ---------------------------------------------------------------------------
# Errors: tables and keys


def test_unknown_table(tmp_path: Path) -> None:
    message = error_of(tmp_path, scenario_text(extra="[weather]\nwind_mps = 3.0\n"))
    assert_mentions(message, "[weather]", "unknown")


ALLOWED = {
    "home": "alt, lat, lon",
    "vehicle": (
        "actuator_tau_s, frame, heading_deg, length_m, slip_mean, slip_std, speed_max_mps, "
        "steer_max_deg, steer_rate_max_degps, track_width_m, turn_rate_max_degps, "
        "wheel_speed_max_mps, wheelbase_m, width_m"
    ),
    "mission": "file",
    "world": "generate, hills, obstacles, polygons, slope",
    "sensors": (
        "board_orientation, declination_deg, gps_antenna_m, gps_freezes, gps_outages, "
        "gps_rate_hz, gps_velocity, profile"
    ),
    "run": "control_rate_hz, seed, speed_mps, time_limit_s",
}


@pytest.mark.parametrize("table", sorted(ALLOWED))
def test_unknown_key_in_each_table(tmp_path: Path, table: str) -> None:
    parts = {"home": HOME, "vehicle": VEHICLE, "mission": MISSION}
    if table in parts:
        parts[table] += "colour = 3\n"
        extra = ""
    else:
        extra = f"[{table}]\ncolour = 3\n"
    text = scenario_text(
        home=parts["home"], vehicle=parts["vehicle"], mission=parts["mission"], extra=extra
    )
    message = error_of(tmp_path, text)
    assert_mentions(message, f"[{table}]", "'colour'", f"(allowed: {ALLOWED[table]})")


@pytest.mark.parametrize(
    ("entry", "fragments"),
    [
        ("obstacles = [{ n = 1, e = 2, r = 1 }]", ("[world] obstacles[0]", "'r'", "e, n, radius")),
        (
            "obstacles = [{ n = 1, e = 2, radius = 1 }, { n = 1, radius = 1 }]",
            ("[world] obstacles[1].e", "required"),
        ),
        ("obstacles = [[1, 2, 3]]", ("[world] obstacles[0]", "e, n, radius")),
        ("obstacles = { n = 1, e = 2, radius = 1 }", ("[world] obstacles", "list")),
        (
            "polygons = [{ points = [[0, 0], [1, 0], [1, 1]], height = 2 }]",
            ("[world] polygons[0]", "'height'", "(allowed: points)"),
        ),
        ("polygons = [{}]", ("[world] polygons[0].points", "required")),
        ("polygons = 3", ("[world] polygons", "list")),
    ],
)
def test_bad_world_entries(tmp_path: Path, entry: str, fragments: tuple[str, ...]) -> None:
    message = error_of(tmp_path, scenario_text(extra=f"[world]\n{entry}\n"))
    assert_mentions(message, *fragments)


@pytest.mark.parametrize("table", ["home", "vehicle", "mission"])
def test_required_tables(tmp_path: Path, table: str) -> None:
    parts = {"home": HOME, "vehicle": VEHICLE, "mission": MISSION}
    parts[table] = ""
    message = error_of(tmp_path, scenario_text(**parts))
    assert_mentions(message, f"[{table}]", "required")


@pytest.mark.parametrize(
    ("text", "fragments"),
    [
        (scenario_text(home="[home]\nlon = 1.0\n"), ("[home] lat", "required")),
        (scenario_text(home="[home]\nlat = 1.0\n"), ("[home] lon", "required")),
        (scenario_text(mission="[mission]\n"), ("[mission] file", ".plan or .waypoints")),
        (scenario_text(mission="[mission]\nfile = 3\n"), ("[mission] file",)),
        (scenario_text(mission='[mission]\nfile = ""\n'), ("[mission] file",)),
        (scenario_text(vehicle="[vehicle]\n"), ("[vehicle] frame", "None")),
        ("home = 3\n" + VEHICLE + MISSION, ("[home]", "must be a table")),
        (scenario_text(top="name = 3\n"), ("name", "must be a string")),
        (scenario_text(top="description = false\n"), ("description", "must be a string")),
    ],
    ids=["lat", "lon", "file", "file-int", "file-empty", "frame", "home-value", "name", "desc"],
)
def test_missing_or_mistyped_keys(tmp_path: Path, text: str, fragments: tuple[str, ...]) -> None:
    assert_mentions(error_of(tmp_path, text), *fragments)


# ---------------------------------------------------------------------------
# Errors: values


@pytest.mark.parametrize("frame", ['"tank"', '"Differential"', "1", "true"])
def test_bad_frame(tmp_path: Path, frame: str) -> None:
    message = error_of(tmp_path, scenario_text(vehicle=f"[vehicle]\nframe = {frame}\n"))
    assert_mentions(message, "[vehicle] frame", "differential, ackermann")


@pytest.mark.parametrize(
    ("home", "fragments"),
    [
        ("lat = 91.0\nlon = 0.0", ("[home] lat", "[-90, 90]", "91.0")),
        ("lat = -90.5\nlon = 0.0", ("[home] lat", "[-90, 90]")),
        ("lat = 0.0\nlon = 180.5", ("[home] lon", "[-180, 180]")),
        ("lat = nan\nlon = 0.0", ("[home] lat",)),
        ("lat = 0.0\nlon = 0.0\nalt = inf", ("[home] alt", "finite")),
    ],
)
def test_home_out_of_range(tmp_path: Path, home: str, fragments: tuple[str, ...]) -> None:
    message = error_of(tmp_path, scenario_text(home=f"[home]\n{home}\n"))
    assert_mentions(message, *fragments)


@pytest.mark.parametrize(
    ("text", "fragments"),
    [
        (scenario_text(home='[home]\nlat = "40.9"\nlon = 0.0\n'), ("[home] lat", "'40.9'")),
        (scenario_text(home="[home]\nlat = true\nlon = 0.0\n"), ("[home] lat", "True")),
        (scenario_text(vehicle=VEHICLE + 'track_width_m = "wide"\n'), ("[vehicle] track_width_m",)),
        (scenario_text(vehicle=VEHICLE + "heading_deg = [90]\n"), ("[vehicle] heading_deg",)),
        (scenario_text(extra="[run]\ntime_limit_s = true\n"), ("[run] time_limit_s",)),
        (scenario_text(extra='[run]\nspeed_mps = "fast"\n'), ("[run] speed_mps",)),
        (
            scenario_text(extra='[world]\nobstacles = [{ n = "a", e = 0, radius = 1 }]\n'),
            ("[world] obstacles[0].n", "'a'"),
        ),
        (
            scenario_text(extra="[world]\nobstacles = [{ n = 0, e = 0, radius = false }]\n"),
            ("[world] obstacles[0].radius",),
        ),
    ],
)
def test_non_number_values(tmp_path: Path, text: str, fragments: tuple[str, ...]) -> None:
    assert_mentions(error_of(tmp_path, text), "must be a number", *fragments)


@pytest.mark.parametrize(
    ("vehicle", "fragments"),
    [
        ("length_m = -0.5", ("[vehicle] length_m", "positive")),
        ("track_width_m = 0", ("[vehicle] track_width_m", "positive")),
        ("actuator_tau_s = 0.0", ("[vehicle] actuator_tau_s", "positive")),
        ("turn_rate_max_degps = -10", ("[vehicle] turn_rate_max_degps", "positive")),
        ("slip_mean = 1.0", ("[vehicle] slip_mean", "[0, 1)")),
        ("slip_std = -0.1", ("[vehicle] slip_std", "[0, 1)")),
        ("heading_deg = inf", ("[vehicle] heading_deg", "finite")),
    ],
)
def test_bad_vehicle_values(tmp_path: Path, vehicle: str, fragments: tuple[str, ...]) -> None:
    message = error_of(tmp_path, scenario_text(vehicle=f"{VEHICLE}{vehicle}\n"))
    assert_mentions(message, *fragments)


@pytest.mark.parametrize("radius", ["-1.0", "0"])
def test_negative_radius(tmp_path: Path, radius: str) -> None:
    text = scenario_text(extra=f"[world]\nobstacles = [{{ n = 5, e = 0, radius = {radius} }}]\n")
    assert_mentions(error_of(tmp_path, text), "[world] obstacles[0].radius", "positive")


@pytest.mark.parametrize(
    "points",
    [
        "[[0, 0], [1, 0], [1]]",
        "[[0, 0], [1, 0], [1, 1, 1]]",
        '[[0, 0], [1, "a"], [1, 1]]',
        "[[0, 0], [1, 0], [true, 1]]",
        '"square"',
        "[0, 1, 2]",
        "[[0, 0], [1, 0]]",
        "[]",
        "[[0, 0], [1, 0], [nan, 1]]",
    ],
)
def test_malformed_polygon_points(tmp_path: Path, points: str) -> None:
    text = scenario_text(
        extra="[world]\npolygons = [{ points = [[0, 0], [1, 0], [0, 1]] }, "
        f"{{ points = {points} }}]\n"
    )
    assert_mentions(error_of(tmp_path, text), "[world] polygons[1]")


@pytest.mark.parametrize(
    ("frame", "key"),
    [
        ("differential", "wheelbase_m"),
        ("differential", "steer_max_deg"),
        ("differential", "steer_rate_max_degps"),
        ("ackermann", "wheel_speed_max_mps"),
    ],
)
def test_key_of_the_other_frame(tmp_path: Path, frame: str, key: str) -> None:
    vehicle = f'[vehicle]\nframe = "{frame}"\n{key} = 0.5\n'
    message = error_of(tmp_path, scenario_text(vehicle=vehicle))
    assert_mentions(message, f"[vehicle] {key}", f"does not apply to the {frame} frame")


@pytest.mark.parametrize("steer", ["80.0", "85", "0"])
def test_ackermann_steering_limit(tmp_path: Path, steer: str) -> None:
    vehicle = f'[vehicle]\nframe = "ackermann"\nsteer_max_deg = {steer}\n'
    message = error_of(tmp_path, scenario_text(vehicle=vehicle))
    assert_mentions(message, "[vehicle] steer_max_deg", "(0, 80)")


@pytest.mark.parametrize("profile", ['"fancy"', '"Consumer"', "3", '["consumer"]'])
def test_unknown_sensor_profile(tmp_path: Path, profile: str) -> None:
    text = scenario_text(extra=f"[sensors]\nprofile = {profile}\n")
    assert_mentions(
        error_of(tmp_path, text), "[sensors] profile", "consumer, consumer_white, field, ideal"
    )


@pytest.mark.parametrize("seed", ["-1", "1.5", '"7"', "true", "[1]"])
def test_bad_seed(tmp_path: Path, seed: str) -> None:
    text = scenario_text(extra=f"[run]\nseed = {seed}\n")
    assert_mentions(error_of(tmp_path, text), "[run] seed", "non-negative integer")


@pytest.mark.parametrize(
    ("run", "fragments"),
    [
        ("time_limit_s = 0", ("[run] time_limit_s", "positive")),
        ("speed_mps = -1", ("[run] speed_mps", "positive")),
        # The runner would set WP_SPEED from it, whose range ends at 20 m/s.
        ("speed_mps = 50.0", ("[run] speed_mps", "out of range")),
        ("control_rate_hz = 2", ("[run] control_rate_hz", "[5, 1000]")),
        ("control_rate_hz = 5000", ("[run] control_rate_hz", "[5, 1000]")),
    ],
)
def test_bad_run_values(tmp_path: Path, run: str, fragments: tuple[str, ...]) -> None:
    assert_mentions(error_of(tmp_path, scenario_text(extra=f"[run]\n{run}\n")), *fragments)


# ---------------------------------------------------------------------------
# Errors: the mission file


def test_mission_file_missing(tmp_path: Path) -> None:
    text = scenario_text(mission='[mission]\nfile = "nowhere.plan"\n')
    message = error_of(tmp_path, text)
    assert_mentions(message, "[mission] file", "nowhere.plan", "cannot read")


def test_mission_file_is_a_directory(tmp_path: Path) -> None:
    (tmp_path / "missions").mkdir()
    message = error_of(tmp_path, scenario_text(mission='[mission]\nfile = "missions"\n'))
    assert_mentions(message, "[mission] file", "is a directory")


@pytest.mark.parametrize("device", ["/dev/zero", "/dev/null"])
def test_mission_file_is_a_device(tmp_path: Path, device: str) -> None:
    # /dev/zero once made `rover sim` read 24 GB; refused on the open descriptor now.
    message = error_of(tmp_path, scenario_text(mission=f'[mission]\nfile = "{device}"\n'))
    assert_mentions(message, "[mission] file", device, "not a regular file")


def test_mission_file_is_a_fifo(tmp_path: Path) -> None:
    os.mkfifo(tmp_path / "pipe.plan")  # no writer: a blocking open would hang here
    message = error_of(tmp_path, scenario_text(mission='[mission]\nfile = "pipe.plan"\n'))
    assert_mentions(message, "[mission] file", "not a regular file")


def test_mission_file_too_large(tmp_path: Path) -> None:
    with (tmp_path / "huge.plan").open("wb") as f:
        f.truncate(LIMITS["mission"] + 1)  # sparse: costs no disk
    message = error_of(tmp_path, scenario_text(mission='[mission]\nfile = "huge.plan"\n'))
    assert_mentions(message, "[mission] file", "more than")


def test_scenario_file_not_utf8(tmp_path: Path) -> None:
    path = tmp_path / "bad.toml"
    path.write_bytes(b'name = "\xff\xfe"\n')
    with pytest.raises(ScenarioError, match="not UTF-8"):
        load_scenario(path)


def test_scenario_file_is_a_device() -> None:
    with pytest.raises(ScenarioError, match="not a regular file"):
        load_scenario(Path("/dev/zero"))


# Every numeric field of FIELDS, with each kind of number no real scenario holds.
_ACKERMANN_ONLY = ("wheelbase_m", "steer_max_deg", "steer_rate_max_degps")


def _field_text(field: str, value: str) -> str | None:
    """A scenario with ``field`` set to ``value`` (None: a field of a list entry)."""
    section, _, rest = field.partition(".")
    if "." in rest:  # an entry of a list or an inline table
        return None
    if section == "home":
        values = {"lat": "40.0", "lon": "-76.0", rest: value}
        return scenario_text(home="[home]\n" + "".join(f"{k} = {v}\n" for k, v in values.items()))
    if section == "vehicle":
        base = '[vehicle]\nframe = "ackermann"\n' if rest in _ACKERMANN_ONLY else VEHICLE
        return scenario_text(vehicle=f"{base}{rest} = {value}\n")
    return scenario_text(extra=f"[{section}]\n{rest} = {value}\n")


@pytest.mark.parametrize("value", ["nan", "inf", "-inf", "1e308", "-1e308", "9223372036854775807"])
@pytest.mark.parametrize("field", sorted(f for f in FIELDS if f.count(".") == 1))
def test_every_numeric_field_is_range_checked(tmp_path: Path, field: str, value: str) -> None:
    text = _field_text(field, value)  # fields of lists and inline tables: tested below
    assert text is not None
    key = field.rpartition(".")[2]
    message = error_of(tmp_path, text)
    assert key in message and "must be" in message, message
    assert "\n" not in message


@pytest.mark.parametrize(
    ("extra", "fragments"),
    [
        ("[run]\ntime_limit_s = 1e308\n", ("[run] time_limit_s", "at most 21600 s", "1e+308")),
        ("[run]\nseed = 9223372036854775807\n", ("[run] seed", "[0, 4294967295]")),
        ("[battery]\ncells = -1\n", ("[battery] cells", "[1, 14]")),
        (
            "[run]\ntime_limit_s = 21600\ncontrol_rate_hz = 1000\n",
            ("[run] time_limit_s", "21600000 control cycles", "more than the 1080000"),
        ),
        (
            "[sensors]\ngps_outages = [{ start_s = 1e308, duration_s = 1 }]\n",
            ("gps_outages[0].start_s", "[0, 86400] s"),
        ),
        (
            "[world]\nobstacles = [{ n = 1e300, e = 0, radius = 1 }]\n",
            ("obstacles[0].n", "[-100000, 100000] m"),
        ),
        (
            "[world]\npolygons = [{ points = [[0, 0], [1, 0], [0, nan]] }]\n",
            ("polygons[0].points[2]", "finite"),
        ),
        ("[world]\nhills = { amplitude_m = 1, wavelength_m = inf }\n", ("hills.wavelength_m",)),
        (
            "[world]\nhills = { amplitude_m = 1, wavelength_m = 50, count = 10000 }\n",
            ("hills.count",),
        ),
        ("[world]\ngenerate = { spread_m = 1e308 }\n", ("generate.spread_m", "[0, 10000] m")),
        ("[world]\ngenerate = { count = -1 }\n", ("generate.count", "integer in [0, 10000]")),
        ("[params]\nWP_RADIUS = 1e308\n", ("[params] WP_RADIUS", "out of range")),
        ("[params]\nWP_RADIUS = nan\n", ("[params] WP_RADIUS", "finite")),
    ],
)
def test_numbers_in_lists_and_tables(
    tmp_path: Path, extra: str, fragments: tuple[str, ...]
) -> None:
    assert_mentions(error_of(tmp_path, scenario_text(extra=extra)), *fragments)


@pytest.mark.parametrize(
    ("name", "content", "problem"),
    [
        ("broken.plan", '{"fileType": "Plan", "version": ', "not JSON"),
        ("broken.plan", '{"fileType": "Mission"}', "fileType"),
        ("broken.waypoints", "QGC WPL 110\n0\t1\t0\t16\n", "line 2"),
        ("broken.waypoints", "QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t95.0\t0\t0\t1\n", "latitude"),
        ("notes.md", "# my mission\n", "not a mission file"),
    ],
)
def test_mission_file_broken(tmp_path: Path, name: str, content: str, problem: str) -> None:
    (tmp_path / name).write_text(content, encoding="utf-8")
    message = error_of(tmp_path, scenario_text(mission=f'[mission]\nfile = "{name}"\n'))
    assert_mentions(message, "[mission] file", name, problem)


def no_nav_mission() -> Mission:
    return Mission.from_items(
        [
            home_item(40.95585, -76.8845, 140.0),
            MissionItem(command=MavCmd.DO_CHANGE_SPEED, frame=MavFrame.MISSION, param2=3.0),
        ]
    )


@pytest.mark.parametrize("suffix", [".plan", ".waypoints"])
def test_mission_with_no_nav_items(tmp_path: Path, suffix: str) -> None:
    mission = no_nav_mission()
    text = format_plan(mission) if suffix == ".plan" else format_wpl(mission)
    (tmp_path / f"speed{suffix}").write_text(text, encoding="utf-8")
    message = error_of(tmp_path, scenario_text(mission=f'[mission]\nfile = "speed{suffix}"\n'))
    assert_mentions(message, "[mission] file", f"speed{suffix}", "no navigation items")


def test_mission_with_only_home(tmp_path: Path) -> None:
    (tmp_path / "home.waypoints").write_text(
        format_wpl(Mission.from_items([home_item(40.9, -76.8, 1.0)])), encoding="utf-8"
    )
    message = error_of(tmp_path, scenario_text(mission='[mission]\nfile = "home.waypoints"\n'))
    assert_mentions(message, "no navigation items")


# ---------------------------------------------------------------------------
# Errors: parameters


@pytest.mark.slow
@pytest.mark.parametrize(
    ("params", "fragments"),
    [
        ("NOT_A_PARAM = 1", ("[params] NOT_A_PARAM", "unknown parameter")),
        ("WP_RADIUS = 500.0", ("[params] WP_RADIUS", "out of range")),
        ("WP_RADIUS = 0.0", ("[params] WP_RADIUS", "out of range")),
        ('WP_SPEED = "fast"', ("[params] WP_SPEED", "not a number")),
        ("WP_SPEED = true", ("[params] WP_SPEED", "not a number")),
        ("TRK_REVERSE = 2", ("[params] TRK_REVERSE", "out of range")),
        ("TRK_GAIN = nan", ("[params] TRK_GAIN", "finite")),
    ],
)
def test_bad_params(tmp_path: Path, params: str, fragments: tuple[str, ...]) -> None:
    assert_mentions(error_of(tmp_path, scenario_text(extra=f"[params]\n{params}\n")), *fragments)


# ---------------------------------------------------------------------------
# Errors: the scenario file itself


@pytest.mark.parametrize(
    "text",
    [
        "[home\nlat = 1\n",
        HOME + "lat = 2.0\n" + VEHICLE + MISSION,  # a key given twice
        "this is not toml",
    ],
    ids=["bracket", "duplicate", "prose"],
)
def test_invalid_toml(tmp_path: Path, text: str) -> None:
    assert_mentions(error_of(tmp_path, text), "not valid TOML")


def test_unreadable_scenario_files(tmp_path: Path) -> None:
    missing = tmp_path / "missing.toml"
    with pytest.raises(ScenarioError, match=r"missing\.toml: cannot read"):
        load_scenario(missing)
    latin1 = tmp_path / "latin1.toml"
    latin1.write_bytes(scenario_text(top='name = "caf\xe9"\n').encode("latin-1"))
    with pytest.raises(ScenarioError, match=r"latin1\.toml: not UTF-8 text"):
        load_scenario(latin1)


@pytest.mark.parametrize(
    "world",
    [
        "[world]\nobstacles = [{ n = 0.2, e = 0.0, radius = 0.5 }]\n",
        "[world]\npolygons = [{ points = [[-1, -1], [1, -1], [1, 1], [-1, 1]] }]\n",
    ],
    ids=["circle", "polygon"],
)
def test_a_start_inside_an_obstacle_is_refused(tmp_path: Path, world: str) -> None:
    with pytest.raises(ScenarioError, match=r"\[world\]: the vehicle starts at home inside"):
        load(tmp_path, scenario_text(extra=world))


def test_gps_outages_are_read_and_checked(tmp_path: Path) -> None:
    s = load(
        tmp_path,
        scenario_text(
            extra="[sensors]\ngps_outages = [{ start_s = 30, duration_s = 5 }, "
            "{ start_s = 2, duration_s = 1.5 }]\n"
        ),
    )
    assert s.gps_outages == ((2.0, 1.5), (30.0, 5.0))  # sorted by start
    for bad, message in (
        ("gps_outages = 3", "must be a list"),
        ("gps_outages = [{ start_s = -1, duration_s = 5 }]", r"gps_outages\[0\]\.start_s"),
        ("gps_outages = [{ start_s = 1, duration_s = 0 }]", r"gps_outages\[0\]\.duration_s"),
        ("gps_outages = [{ start_s = 1 }]", "duration_s"),
    ):
        with pytest.raises(ScenarioError, match=message):
            load(tmp_path, scenario_text(extra=f"[sensors]\n{bad}\n"))


# ---------------------------------------------------------------------------
# Generated worlds and the hand-made obstacle scenarios


def test_a_generated_world_is_built_from_the_mission(tmp_path: Path) -> None:
    text = scenario_text(
        extra="[world]\ngenerate = { seed = 4, count = 12, polygon_fraction = 0.5 }\n"
    )
    s = load(tmp_path, text)
    expected = generate_world_for_mission(
        s.mission, s.home, 4, WorldGenConfig(count=12, polygon_fraction=0.5)
    )
    assert s.world.circles == expected.circles
    assert s.world.polygons == expected.polygons
    assert len(s.world.circles) + len(s.world.polygons) == 12
    other = load(tmp_path, scenario_text(extra="[world]\ngenerate = { seed = 5, count = 12 }\n"))
    assert other.world.circles != s.world.circles


def test_a_generated_world_adds_to_the_listed_obstacles(tmp_path: Path) -> None:
    text = scenario_text(
        extra="[world]\nobstacles = [{ n = -20, e = -20, radius = 1 }]\n"
        "generate = { count = 5, polygon_fraction = 0.0 }\n"
    )
    s = load(tmp_path, text)
    assert len(s.world.circles) == 6
    assert s.world.circles[0].n_m == -20.0
    assert s.world.polygons == ()


@pytest.mark.parametrize(
    ("generate", "fragments"),
    [
        ("3", ("[world] generate", "must be a table")),
        ("{ seeds = 1 }", ("[world] generate", "'seeds'", "count, keep_clear_m")),
        ("{ count = -1 }", ("[world] generate.count", "integer in [0, 10000]")),
        ("{ count = 2.5 }", ("[world] generate.count", "integer")),
        ("{ seed = true }", ("[world] generate.seed", "integer")),
        ("{ on_path_fraction = 1.5 }", ("[world] generate", "on_path_fraction", "[0, 1]")),
        ("{ radius_min_m = 2.0, radius_max_m = 1.0 }", ("[world] generate", "radius_max_m")),
        ("{ keep_clear_m = -1.0 }", ("[world] generate", "keep_clear_m", "[0, 1000] m")),
        ("{ spread_m = 'far' }", ("[world] generate.spread_m", "must be a number")),
        ("{ min_gap_m = nan }", ("[world] generate.min_gap_m", "finite")),
    ],
)
def test_bad_generate_options(tmp_path: Path, generate: str, fragments: tuple[str, ...]) -> None:
    message = error_of(tmp_path, scenario_text(extra=f"[world]\ngenerate = {generate}\n"))
    assert_mentions(message, *fragments)


def _gaps_along(s: Scenario, n_m: float, e_from_m: float, e_to_m: float) -> list[float]:
    """Widths of the free stretches of the line north = n_m between two east values."""
    dot = Footprint(length_m=0.01, width_m=0.01)
    free = [
        s.world.clearance(dot, n_m, e, 0.0, 1.0) > 0.0
        for e in (e_from_m + 0.01 * i for i in range(round((e_to_m - e_from_m) / 0.01) + 1))
    ]
    widths, run = [], 0
    for f in free:
        if f:
            run += 1
        elif run:
            widths.append(run * 0.01)
            run = 0
    if run:
        widths.append(run * 0.01)
    return widths


def test_the_narrow_gate_is_narrower_than_twice_the_vehicle() -> None:
    s = load_scenario(bundled()["gate_narrow"])
    [gate] = _gaps_along(s, 15.0, -9.9, 9.9)
    assert s.model.width_m < gate < 2.0 * s.model.width_m
    # The straight line to the waypoint runs into the wall, not through the gate.
    assert s.world.clearance(Footprint.of(s.model), 15.0, 0.0, 0.0, 1.0) <= 0.0


def test_the_wall_has_exactly_one_gap_off_the_line() -> None:
    s = load_scenario(bundled()["wall_gap"])
    [gap] = _gaps_along(s, 15.0, -14.9, 14.9)
    assert 1.9 < gap < 2.1
    assert s.world.clearance(Footprint.of(s.model), 15.0, 0.0, 0.0, 1.0) <= 0.0


def test_the_cul_de_sac_is_closed_ahead_and_open_towards_home() -> None:
    s = load_scenario(bundled()["cul_de_sac"])
    assert _gaps_along(s, 14.85, -4.2, 4.2) == []  # the back wall
    assert _gaps_along(s, 12.0, -4.2, 4.2) == [pytest.approx(8.0, abs=0.02)]  # inside
    assert _gaps_along(s, 8.0, -4.5, 4.5) == [pytest.approx(9.0, abs=0.02)]  # the mouth


def test_the_generated_clutter_scenario_blocks_the_square() -> None:
    s = load_scenario(bundled()["clutter_square"])
    assert len(s.world.circles) + len(s.world.polygons) == 25
    assert s.world.clearance(Footprint.of(s.model), 0.0, 0.0, 0.0, 3.0) >= 2.5


# ---------------------------------------------------------------------------
# Slopes, compass, GPS options and freezes


def test_the_existing_bundled_scenarios_are_flat_and_keep_their_profiles() -> None:
    for name, path in bundled().items():
        s = load_scenario(path)
        if name in {"park_hills", "parking_exit", "route_1km_field"}:
            assert s.profile is PROFILES["field"] and not s.physics.terrain.flat, name
        else:
            assert s.physics.terrain is FLAT and s.profile.name != "field", name
            assert s.gps_freezes == ()


def test_the_new_bundled_scenarios() -> None:
    hills = load_scenario(bundled()["park_hills"])
    assert hills.physics.terrain == Terrain(
        grade_pct=2.0,
        uphill_deg=45.0,
        hills_amplitude_m=0.8,
        hills_wavelength_m=60.0,
        hills_count=3,
        hills_seed=1,
    )
    route = load_scenario(bundled()["route_1km_field"])
    assert route.gps_freezes == ((200.0, 10.0),) and route.physics.terrain.hills_amplitude_m > 0
    assert [i.x for i in route.mission.items] == [
        i.x for i in load_scenario(bundled()["route_1km"]).mission.items
    ]
    exit_ = load_scenario(bundled()["parking_exit"])
    # The first waypoint is behind the rover: a half turn before the straights.
    frame_n = [(item.x - exit_.home.lat_deg) * 111_000.0 for item in exit_.mission.items[1:]]
    assert exit_.start_heading_rad == 0.0 and frame_n[0] < -8.0
    assert exit_.physics.terrain.grade_pct == 4.0 and exit_.sonar is not None


def test_slope_and_hills_make_the_terrain(tmp_path: Path) -> None:
    s = load(
        tmp_path,
        scenario_text(
            extra="[world]\nslope = { grade_pct = 3.5, uphill_deg = 200 }\n"
            "hills = { amplitude_m = 1.2, wavelength_m = 40, count = 5, seed = 9 }\n"
        ),
    )
    assert s.physics.terrain == Terrain(
        grade_pct=3.5,
        uphill_deg=200.0,
        hills_amplitude_m=1.2,
        hills_wavelength_m=40.0,
        hills_count=5,
        hills_seed=9,
    )
    only_slope = load(tmp_path, scenario_text(extra="[world]\nslope = { grade_pct = -2 }\n"))
    assert only_slope.physics.terrain == Terrain(grade_pct=-2.0)
    hills = load(
        tmp_path, scenario_text(extra="[world]\nhills = { amplitude_m = 1, wavelength_m = 50 }\n")
    )
    assert (hills.physics.terrain.hills_count, hills.physics.terrain.hills_seed) == (3, 0)
    assert load(tmp_path, scenario_text()).physics.terrain is FLAT


@pytest.mark.parametrize(
    ("entry", "fragments"),
    [
        ("slope = 3", ("[world] slope", "must be a table", "grade_pct, uphill_deg")),
        ("slope = { grade = 3 }", ("[world] slope", "'grade'", "grade_pct, uphill_deg")),
        ("slope = { grade_pct = 150 }", ("[world] slope.grade_pct", "[-100, 100]")),
        ("slope = { grade_pct = 'steep' }", ("[world] slope.grade_pct", "must be a number")),
        ("slope = { uphill_deg = nan }", ("[world] slope.uphill_deg", "finite")),
        ("hills = { wavelength_m = 50 }", ("[world] hills.amplitude_m", "required")),
        ("hills = { amplitude_m = 1 }", ("[world] hills.wavelength_m", "required")),
        ("hills = { amplitude_m = -1, wavelength_m = 50 }", ("hills.amplitude_m", "[0, 100]")),
        ("hills = { amplitude_m = 1, wavelength_m = 0.5 }", ("hills.wavelength_m", "[1, 100000]")),
        ("hills = { amplitude_m = 1, wavelength_m = 50, count = 0 }", ("hills.count", "[1, 16]")),
        ("hills = { amplitude_m = 1, wavelength_m = 50, seed = 1.5 }", ("hills.seed", "integer")),
        ("hills = { amplitude_m = 1, wavelength_m = 50, size = 2 }", ("[world] hills", "'size'")),
    ],
)
def test_bad_terrain_entries(tmp_path: Path, entry: str, fragments: tuple[str, ...]) -> None:
    message = error_of(tmp_path, scenario_text(extra=f"[world]\n{entry}\n"))
    assert_mentions(message, *fragments)


def test_sensor_options_change_a_copy_of_the_profile(tmp_path: Path) -> None:
    s = load(
        tmp_path,
        scenario_text(
            extra='[sensors]\nprofile = "consumer"\ndeclination_deg = -14.7\n'
            "gps_rate_hz = 2.5\ngps_velocity = false\n"
        ),
    )
    assert s.profile == replace(
        PROFILES["consumer"],
        mag_declination_deg=-14.7,
        mag_declination_from_location=False,
        gps_rate_hz=2.5,
        gps_velocity=False,
    )
    assert PROFILES["consumer"].gps_rate_hz == 5.0  # the named one is untouched
    wmm = load(tmp_path, scenario_text(extra='[sensors]\ndeclination_deg = "wmm"\n'))
    assert wmm.profile == replace(PROFILES["ideal"], mag_declination_from_location=True)
    fixed = load(
        tmp_path, scenario_text(extra='[sensors]\nprofile = "field"\ndeclination_deg = 0\n')
    )
    assert not fixed.profile.mag_declination_from_location
    assert fixed.profile.mag_declination_deg == 0.0


def test_a_gps_antenna_off_the_origin_is_configured_where_it_is_mounted(tmp_path: Path) -> None:
    """The antenna's place goes to the simulated receiver and, as a user would set it,
    to GPS1_POS_X/Y; [params] still has the last word. The estimate then follows the
    vehicle's origin, not the antenna a metre from it."""
    extra = "[sensors]\ngps_antenna_m = [1.0, -0.5]\n[run]\nspeed_mps = 2.0\n"
    s = load(tmp_path, scenario_text(extra=extra))
    assert s.profile.gps_antenna_m == (1.0, -0.5)
    assert scenario_overrides(s)["GPS1_POS_X"] == 1.0
    assert scenario_overrides(s)["GPS1_POS_Y"] == -0.5
    untold = load(tmp_path, scenario_text(extra=extra + "[params]\nGPS1_POS_X = 0.0\n"))
    assert scenario_overrides(untold)["GPS1_POS_X"] == 0.0
    assert "GPS1_POS_X" not in scenario_overrides(load(tmp_path, scenario_text()))

    def error_m(scenario: Scenario) -> float:
        log = LockstepRun(scenario).run()
        assert log.completed
        err = np.hypot(log["est_n_m"] - log["true_n_m"], log["est_e_m"] - log["true_e_m"])
        return float(np.sqrt(np.mean(err[log["time_s"] > 5.0] ** 2)))

    told_m, untold_m = error_m(s), error_m(untold)
    print(f"position RMS: {told_m:.3f} m told where the antenna is, {untold_m:.3f} m untold")
    assert told_m < 0.1
    assert untold_m > 0.8  # the antenna's 1.0 m ahead, and part of its 0.5 m


def test_a_board_mounted_otherwise_is_configured_as_it_is_mounted(tmp_path: Path) -> None:
    """Mounted upside down and turned 90° (AHRS_ORIENTATION 10), the simulated board
    reports in its own axes, and the scenario sets AHRS_ORIENTATION to it: the run is
    the level board's. Left at 0, the vehicle is told the board is upside down and
    never arms."""
    run = "[run]\nspeed_mps = 2.0\ntime_limit_s = 60.0\n"
    mounted = "[sensors]\nboard_orientation = 10\n" + run
    s = load(tmp_path, scenario_text(extra=mounted))
    assert s.profile.board_orientation == 10
    assert scenario_overrides(s)["AHRS_ORIENTATION"] == 10
    assert "AHRS_ORIENTATION" not in scenario_overrides(load(tmp_path, scenario_text()))
    level = LockstepRun(load(tmp_path, scenario_text(extra=run))).run()
    turned = LockstepRun(s).run()
    for column in ("est_n_m", "est_e_m", "est_yaw_rad"):
        assert np.allclose(turned[column], level[column], atol=1e-6), column
    untold = load(tmp_path, scenario_text(extra=mounted + "[params]\nAHRS_ORIENTATION = 0\n"))
    log = LockstepRun(untold).run()
    assert not log.completed
    assert any("board is upside down" in text for text in log.status_texts)
    assert any("PreArm: IMU upside down" in text for text in log.status_texts)


@pytest.mark.parametrize(
    ("entry", "fragments"),
    [
        ("declination_deg = 200", ("[sensors] declination_deg", "[-180, 180]")),
        ("declination_deg = 'igrf'", ("[sensors] declination_deg", "must be a number")),
        ("gps_rate_hz = 0", ("[sensors] gps_rate_hz", "[0.1, 50]")),
        ("gps_velocity = 0", ("[sensors] gps_velocity", "true or false")),
        ("board_orientation = 41", ("[sensors] board_orientation", "AHRS_ORIENTATION option")),
        ("board_orientation = 100", ("[sensors] board_orientation", "AHRS_ORIENTATION option")),
        ("board_orientation = '8'", ("[sensors] board_orientation", "got '8'")),
        ("board_orientation = true", ("[sensors] board_orientation", "got True")),
        ("gps_antenna_m = [1.0]", ("[sensors] gps_antenna_m", "[forward, right]")),
        ("gps_antenna_m = 1.0", ("[sensors] gps_antenna_m", "[forward, right]")),
        ("gps_antenna_m = [6.0, 0.0]", ("[sensors] gps_antenna_m", "[-5, 5]")),
        ("gps_antenna_m = ['a', 0.0]", ("[sensors] gps_antenna_m", "must be a number")),
        ("gps_freezes = 3", ("[sensors] gps_freezes", "must be a list")),
        ("gps_freezes = [{ start_s = 1, duration_s = -2 }]", ("gps_freezes[0].duration_s",)),
        ("gps_freezes = [{ start_s = 1 }]", ("gps_freezes[0].duration_s", "required")),
    ],
)
def test_bad_sensor_options(tmp_path: Path, entry: str, fragments: tuple[str, ...]) -> None:
    message = error_of(tmp_path, scenario_text(extra=f"[sensors]\n{entry}\n"))
    assert_mentions(message, *fragments)


def test_gps_freezes_are_read_and_run(tmp_path: Path) -> None:
    text = scenario_text(
        extra="[sensors]\ngps_freezes = [{ start_s = 12, duration_s = 4 }, "
        "{ start_s = 3, duration_s = 2 }]\n[run]\ntime_limit_s = 20\nspeed_mps = 2.0\n"
    )
    s = load(tmp_path, text)
    assert s.gps_freezes == ((3.0, 2.0), (12.0, 4.0))
    log = LockstepRun(s).run()
    switches = [t for t in log.status_texts if "simulated GPS" in t]
    assert switches == [
        "     3.00 simulated GPS frozen",
        "     5.00 simulated GPS unfrozen",
        "    12.00 simulated GPS frozen",
        "    16.00 simulated GPS unfrozen",
    ]
    # Ideal sensors: every error is zero but those of the frozen fixes, which grow as the
    # rover drives on (10 Hz, no latency: the fixes made from 3.0 to 4.9 s and from 12.0 to
    # 15.9 s are frozen on those made at 2.9 s and 11.9 s).
    errors = log.gps_errors_m
    frozen = np.zeros(len(errors), dtype=bool)
    frozen[30:50] = frozen[120:160] = True
    assert np.all(errors[~frozen] < 1e-6)
    assert errors[159] > 5.0 and np.all(np.diff(errors[121:160]) > 0.0)


OBSTACLE = "[world]\nobstacles = [{n = 25.0, e = 25.0, radius = 1.0}]\n"
POLYGON = "polygons = [{points = [[10.0, 20.0], [12.0, 20.0], [12.0, 22.0]]}]\n"


def test_obstacles_without_a_sonar_ring_are_one_warning_line(tmp_path: Path) -> None:
    path = write(tmp_path, scenario_text(extra=OBSTACLE + POLYGON))
    warning = blind_to_obstacles(load_scenario(path))
    assert warning == (
        f"{path}: 2 obstacles in [world] and no [sonar] table: the rover has no sensor "
        "for obstacles and drives into any on its path"
    )
    one = blind_to_obstacles(load(tmp_path, scenario_text(extra=OBSTACLE)))
    assert one is not None and ": 1 obstacle in [world]" in one


def test_no_warning_with_a_sonar_ring_or_without_obstacles(tmp_path: Path) -> None:
    assert blind_to_obstacles(load(tmp_path, scenario_text(extra=OBSTACLE + "[sonar]\n"))) is None
    assert blind_to_obstacles(load(tmp_path, scenario_text())) is None
    assert blind_to_obstacles(load(tmp_path, scenario_text(extra="[world]\n"))) is None


def test_which_bundled_scenarios_warn() -> None:
    warned = {name for name, path in bundled().items() if blind_to_obstacles(load_scenario(path))}
    # The 1 km routes, which measure tracking and speed, have trees and no sonars.
    assert warned == {"route_1km", "route_1km_ackermann", "route_1km_field"}


def test_a_campaign_warns_once_per_blind_scenario(tmp_path: Path) -> None:
    from campaign.spec import parse_campaign

    data = {
        "campaign": {"scenarios": ["square_ideal", "route_1km"], "runs": 3},
        "sweep": {"WP_SPEED": [1.5, 2.5]},
    }
    campaign = parse_campaign(data, tmp_path / "campaign.toml")
    route = bundled()["route_1km"]
    assert campaign.warnings == (blind_to_obstacles(load_scenario(route)),)
    assert campaign.warnings[0].startswith(f"{route}: ")
