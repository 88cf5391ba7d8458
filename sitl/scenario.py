"""Scenario files: where, what vehicle, which mission, which world, which sensors.

Theory of operation
-------------------
A scenario is a TOML file (schema in ``docs/scenarios.md``). Loading checks
every key against the schema: a key the schema does not know, a value of the
wrong type or out of range, or a mission file that does not load is a
:class:`ScenarioError` naming the file, the table and the key. The result is a
frozen :class:`Scenario` with everything resolved (the mission parsed, the
vehicle model built, paths made absolute), so a run never fails half-way on
bad input.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from autopilot.geodesy import GeoPoint
from autopilot.mission import Mission, MissionError
from autopilot.mission_files import read_mission_file
from autopilot.parameters import ParameterError, default_store
from autopilot.vehicle_model import Ackermann, DifferentialDrive, FrameKind, VehicleModel
from sitl.battery import BatteryConfig
from sitl.physics import PhysicsConfig
from sitl.sensors import PROFILES, SensorProfile
from sitl.sonar import SonarConfig, parse_sonar_table
from sitl.world import FLAT, MAX_HILL_WAVES, Circle, Footprint, Polygon, Terrain, World
from sitl.worldgen import WorldGenConfig, generate_world_for_mission


class ScenarioError(ValueError):
    """A scenario that cannot be run; the message names the file and the key."""


@dataclass(frozen=True, slots=True, kw_only=True)
class Scenario:
    name: str
    path: Path | None
    home: GeoPoint
    model: VehicleModel
    physics: PhysicsConfig
    start_heading_rad: float
    mission: Mission
    mission_path: Path
    world: World
    profile: SensorProfile
    #: (start, duration) of each GPS outage, seconds of simulated time.
    gps_outages: tuple[tuple[float, float], ...]
    seed: int
    time_limit_s: float
    speed_mps: float | None
    control_rate_hz: float
    params: Mapping[str, float]
    #: The ultrasonic ring (``[sonar]``), or None: no sonars.
    sonar: SonarConfig | None = None
    #: The main pack (``[battery]``): its size, its charge at start, how fast it drains.
    battery: BatteryConfig = dataclasses.field(default_factory=BatteryConfig)
    #: (start, duration) of each time the GPS freezes on its last fix, simulated seconds.
    gps_freezes: tuple[tuple[float, float], ...] = ()


_SCHEMA: dict[str, frozenset[str]] = {
    "home": frozenset({"lat", "lon", "alt"}),
    "vehicle": frozenset(
        {
            "frame",
            "heading_deg",
            "track_width_m",
            "wheel_speed_max_mps",
            "speed_max_mps",
            "turn_rate_max_degps",
            "wheelbase_m",
            "steer_max_deg",
            "steer_rate_max_degps",
            "length_m",
            "width_m",
            "actuator_tau_s",
            "slip_mean",
            "slip_std",
        }
    ),
    "mission": frozenset({"file"}),
    "world": frozenset({"obstacles", "polygons", "generate", "slope", "hills"}),
    "sensors": frozenset(
        {"profile", "gps_outages", "gps_freezes", "declination_deg", "gps_rate_hz", "gps_velocity"}
    ),
    "run": frozenset({"seed", "time_limit_s", "speed_mps", "control_rate_hz"}),
    "params": frozenset(),  # any parameter name; checked against the parameter tables
    "sonar": frozenset(),  # checked by sitl.sonar.parse_sonar_table
    "battery": frozenset({"cells", "capacity_mah", "start_remaining_pct", "drain_scale"}),
}
_TOP_LEVEL_STRINGS = frozenset({"name", "description"})
_DIFF_ONLY = frozenset({"wheel_speed_max_mps"})
_ACK_ONLY = frozenset({"wheelbase_m", "steer_max_deg", "steer_rate_max_degps"})


class _Reader:
    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, where: str, message: str) -> ScenarioError:
        return ScenarioError(f"{self.source}: {where}: {message}")

    def number(
        self,
        table: Mapping[str, Any],
        section: str,
        key: str,
        *,
        default: float | None = None,
        check: Callable[[float], bool] = math.isfinite,
        rule: str = "a finite number",
        place: str | None = None,
    ) -> float:
        """``table[key]`` checked; errors name ``place`` (default ``[section] key``)."""
        where = place or f"[{section}] {key}"
        if key not in table:
            if default is None:
                raise self.fail(where, "is required")
            return default
        value = table[key]
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.fail(where, f"must be a number, got {value!r}")
        if not math.isfinite(value) or not check(float(value)):
            raise self.fail(where, f"must be {rule}, got {value!r}")
        return float(value)

    def positive(
        self,
        table: Mapping[str, Any],
        section: str,
        key: str,
        default: float | None = None,
        place: str | None = None,
    ) -> float:
        return self.number(
            table,
            section,
            key,
            default=default,
            check=lambda v: v > 0.0,
            rule="positive",
            place=place,
        )

    def entry(self, value: object, where: str, keys: frozenset[str]) -> dict[str, Any]:
        """One inline table of a list, with exactly ``keys``."""
        allowed = ", ".join(sorted(keys))
        if not isinstance(value, dict):
            raise self.fail(where, f"must be a table with the keys {allowed}")
        unknown = sorted(set(value) - keys)
        if unknown:
            raise self.fail(where, f"unknown key {unknown[0]!r} (allowed: {allowed})")
        missing = sorted(keys - set(value))
        if missing:
            raise self.fail(f"{where}.{missing[0]}", "is required")
        return value

    def table(self, data: Mapping[str, Any], key: str, required: bool) -> dict[str, Any]:
        if key not in data:
            if required:
                raise self.fail(f"[{key}]", "table is required")
            return {}
        value = data[key]
        if not isinstance(value, dict):
            raise self.fail(f"[{key}]", "must be a table")
        unknown = sorted(set(value) - _SCHEMA[key]) if _SCHEMA[key] else []
        if unknown:
            allowed = ", ".join(sorted(_SCHEMA[key]))
            raise self.fail(f"[{key}]", f"unknown key {unknown[0]!r} (allowed: {allowed})")
        return value


def load_scenario(path: Path) -> Scenario:
    """Read and check a scenario file; raise :class:`ScenarioError` on any problem."""
    source = str(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{source}: cannot read: {exc}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: not valid TOML: {exc}") from None
    return parse_scenario(data, source, path.parent, path)


def parse_scenario(
    data: Mapping[str, Any], source: str, base_dir: Path, path: Path | None = None
) -> Scenario:
    r = _Reader(source)
    unknown = sorted(set(data) - set(_SCHEMA) - _TOP_LEVEL_STRINGS)
    if unknown:
        raise r.fail(f"[{unknown[0]}]", "unknown table or key")
    for key in _TOP_LEVEL_STRINGS & set(data):
        if not isinstance(data[key], str):
            raise r.fail(key, "must be a string")

    home_t = r.table(data, "home", required=True)
    lat = r.number(home_t, "home", "lat", check=lambda v: -90.0 <= v <= 90.0, rule="in [-90, 90]")
    lon = r.number(
        home_t, "home", "lon", check=lambda v: -180.0 <= v <= 180.0, rule="in [-180, 180]"
    )
    alt = r.number(home_t, "home", "alt", default=0.0)
    home = GeoPoint(lat_deg=lat, lon_deg=lon, alt_m=alt)

    vehicle_t = r.table(data, "vehicle", required=True)
    model = _vehicle_model(r, vehicle_t)
    physics = PhysicsConfig(
        actuator_tau_s=r.positive(vehicle_t, "vehicle", "actuator_tau_s", 0.1),
        slip_mean=r.number(
            vehicle_t,
            "vehicle",
            "slip_mean",
            default=0.0,
            check=lambda v: 0.0 <= v < 1.0,
            rule="in [0, 1)",
        ),
        slip_std=r.number(
            vehicle_t,
            "vehicle",
            "slip_std",
            default=0.0,
            check=lambda v: 0.0 <= v < 1.0,
            rule="in [0, 1)",
        ),
    )
    heading = math.radians(r.number(vehicle_t, "vehicle", "heading_deg", default=0.0))

    mission_t = r.table(data, "mission", required=True)
    file_value = mission_t.get("file")
    if not isinstance(file_value, str) or not file_value:
        raise r.fail("[mission] file", "must name a .plan or .waypoints file")
    mission_path = (base_dir / file_value).resolve()
    try:
        mission = read_mission_file(mission_path)
    except MissionError as exc:
        raise r.fail("[mission] file", str(exc)) from None
    if not mission.has_nav_items():
        raise r.fail("[mission] file", f"{file_value} has no navigation items")

    world_t = r.table(data, "world", required=False)
    world = _world(r, world_t)
    if "generate" in world_t:
        seed_g, config = _generate(r, world_t["generate"])
        made = generate_world_for_mission(mission, home, seed_g, config)
        world = World(world.circles + made.circles, world.polygons + made.polygons)
    if world.clearance(Footprint.of(model), 0.0, 0.0, heading, 1.0) <= 0.0:
        raise r.fail("[world]", "the vehicle starts at home inside an obstacle")
    terrain = _terrain(r, world_t)
    if terrain != physics.terrain:
        physics = dataclasses.replace(physics, terrain=terrain)

    sensors_t = r.table(data, "sensors", required=False)
    profile_name = sensors_t.get("profile", "ideal")
    if not isinstance(profile_name, str) or profile_name not in PROFILES:
        raise r.fail(
            "[sensors] profile",
            f"must be one of {', '.join(sorted(PROFILES))}, got {profile_name!r}",
        )
    outages = _gps_outages(r, sensors_t.get("gps_outages", []), "gps_outages")
    freezes = _gps_outages(r, sensors_t.get("gps_freezes", []), "gps_freezes")
    profile = _profile_overrides(r, sensors_t, PROFILES[profile_name])

    run_t = r.table(data, "run", required=False)
    seed = run_t.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise r.fail("[run] seed", f"must be a non-negative integer, got {seed!r}")
    time_limit = r.positive(run_t, "run", "time_limit_s", 600.0)
    speed = r.positive(run_t, "run", "speed_mps") if "speed_mps" in run_t else None
    if speed is not None:
        # The runner sets WP_SPEED from it: refuse here what that parameter would refuse.
        try:
            default_store().coerce("WP_SPEED", speed)
        except ParameterError as exc:
            raise r.fail("[run] speed_mps", str(exc)) from None
    rate = r.number(
        run_t,
        "run",
        "control_rate_hz",
        default=50.0,
        check=lambda v: 5.0 <= v <= 1000.0,
        rule="in [5, 1000]",
    )

    params = _params(r, r.table(data, "params", required=False))
    sonar = None
    if "sonar" in data:
        sonar_t = r.table(data, "sonar", required=False)
        try:
            sonar = parse_sonar_table(sonar_t, model, f"{source}: [sonar]")
        except ValueError as exc:
            raise ScenarioError(str(exc)) from None
    battery = _battery(r, r.table(data, "battery", required=False))
    name = data.get("name", path.stem if path is not None else "scenario")
    return Scenario(
        name=str(name),
        path=path,
        home=home,
        model=model,
        physics=physics,
        start_heading_rad=heading,
        mission=mission,
        mission_path=mission_path,
        world=world,
        profile=profile,
        gps_outages=outages,
        gps_freezes=freezes,
        seed=seed,
        time_limit_s=time_limit,
        speed_mps=speed,
        control_rate_hz=rate,
        params=params,
        sonar=sonar,
        battery=battery,
    )


def _battery(r: _Reader, t: Mapping[str, Any]) -> BatteryConfig:
    default = BatteryConfig()
    cells = t.get("cells", default.cells)
    if isinstance(cells, bool) or not isinstance(cells, int) or not 1 <= cells <= 14:
        raise r.fail("[battery] cells", f"must be an integer in [1, 14], got {cells!r}")
    return BatteryConfig(
        cells=cells,
        capacity_mah=r.positive(t, "battery", "capacity_mah", default.capacity_mah),
        start_remaining_pct=r.number(
            t,
            "battery",
            "start_remaining_pct",
            default=default.start_remaining_pct,
            check=lambda v: 0.0 <= v <= 100.0,
            rule="in [0, 100]",
        ),
        drain_scale=r.positive(t, "battery", "drain_scale", default.drain_scale),
    )


def _vehicle_model(r: _Reader, t: Mapping[str, Any]) -> VehicleModel:
    frame = t.get("frame")
    kinds = [k.value for k in FrameKind]
    if frame not in kinds:
        raise r.fail("[vehicle] frame", f"must be one of {', '.join(kinds)}, got {frame!r}")
    wrong = _ACK_ONLY if frame == FrameKind.DIFFERENTIAL else _DIFF_ONLY
    misplaced = sorted(wrong & set(t))
    if misplaced:
        raise r.fail(f"[vehicle] {misplaced[0]}", f"does not apply to the {frame} frame")
    kwargs: dict[str, float] = {}
    for key in (
        "track_width_m",
        "speed_max_mps",
        "length_m",
        "width_m",
        "wheel_speed_max_mps",
        "wheelbase_m",
    ):
        if key in t:
            kwargs[key] = r.positive(t, "vehicle", key)
    for key, field in (
        ("turn_rate_max_degps", "turn_rate_max_radps"),
        ("steer_rate_max_degps", "steer_rate_max_radps"),
    ):
        if key in t:
            kwargs[field] = math.radians(r.positive(t, "vehicle", key))
    if "steer_max_deg" in t:
        steer_max = r.number(
            t, "vehicle", "steer_max_deg", check=lambda v: 0.0 < v < 80.0, rule="in (0, 80)"
        )
        kwargs["steer_max_rad"] = math.radians(steer_max)
    try:
        if frame == FrameKind.DIFFERENTIAL:
            return DifferentialDrive(**kwargs)
        return Ackermann(**kwargs)
    except ValueError as exc:
        raise r.fail("[vehicle]", str(exc)) from None


def _gps_outages(r: _Reader, raw: object, key: str) -> tuple[tuple[float, float], ...]:
    """``[sensors] gps_outages`` or ``gps_freezes``: sorted (start, duration) windows."""
    if not isinstance(raw, list):
        raise r.fail(f"[sensors] {key}", "must be a list of {start_s, duration_s} tables")
    outages: list[tuple[float, float]] = []
    for i, item in enumerate(raw):
        where = f"[sensors] {key}[{i}]"
        entry = r.entry(item, where, frozenset({"start_s", "duration_s"}))
        start = r.number(
            entry,
            "sensors",
            "start_s",
            check=lambda v: v >= 0.0,
            rule="non-negative",
            place=f"{where}.start_s",
        )
        duration = r.positive(entry, "sensors", "duration_s", place=f"{where}.duration_s")
        outages.append((start, duration))
    return tuple(sorted(outages))


def _profile_overrides(r: _Reader, t: Mapping[str, Any], profile: SensorProfile) -> SensorProfile:
    """The named profile with what ``[sensors]`` changes of it (the profile itself if nothing)."""
    changes: dict[str, Any] = {}
    if "declination_deg" in t:
        if t["declination_deg"] == "wmm":
            changes["mag_declination_from_location"] = True
        else:
            changes["mag_declination_deg"] = r.number(
                t,
                "sensors",
                "declination_deg",
                check=lambda v: -180.0 <= v <= 180.0,
                rule='in [-180, 180] or "wmm"',
            )
            changes["mag_declination_from_location"] = False
    if "gps_rate_hz" in t:
        changes["gps_rate_hz"] = r.number(
            t, "sensors", "gps_rate_hz", check=lambda v: 0.1 <= v <= 50.0, rule="in [0.1, 50]"
        )
    if "gps_velocity" in t:
        if not isinstance(t["gps_velocity"], bool):
            raise r.fail(
                "[sensors] gps_velocity", f"must be true or false, got {t['gps_velocity']!r}"
            )
        changes["gps_velocity"] = t["gps_velocity"]
    if not changes:
        return profile
    return dataclasses.replace(profile, **changes)


_SLOPE_KEYS = frozenset({"grade_pct", "uphill_deg"})
_HILLS_KEYS = frozenset({"amplitude_m", "wavelength_m", "count", "seed"})


def _terrain(r: _Reader, t: Mapping[str, Any]) -> Terrain:
    """``[world] slope = {grade_pct, uphill_deg}`` and ``hills = {amplitude_m, ...}``."""
    kwargs: dict[str, Any] = {}
    for key, keys in (("slope", _SLOPE_KEYS), ("hills", _HILLS_KEYS)):
        if key not in t:
            continue
        where = f"[world] {key}"
        raw = t[key]
        allowed = ", ".join(sorted(keys))
        if not isinstance(raw, dict):
            raise r.fail(where, f"must be a table with some of the keys {allowed}")
        unknown = sorted(set(raw) - keys)
        if unknown:
            raise r.fail(where, f"unknown key {unknown[0]!r} (allowed: {allowed})")
        if key == "slope":
            kwargs["grade_pct"] = r.number(
                raw,
                "world",
                "grade_pct",
                default=0.0,
                check=lambda v: -100.0 <= v <= 100.0,
                rule="in [-100, 100]",
                place=f"{where}.grade_pct",
            )
            kwargs["uphill_deg"] = r.number(
                raw, "world", "uphill_deg", default=0.0, place=f"{where}.uphill_deg"
            )
            continue
        kwargs["hills_amplitude_m"] = r.number(
            raw,
            "world",
            "amplitude_m",
            check=lambda v: 0.0 <= v <= 100.0,
            rule="in [0, 100]",
            place=f"{where}.amplitude_m",
        )
        kwargs["hills_wavelength_m"] = r.number(
            raw,
            "world",
            "wavelength_m",
            check=lambda v: v >= 1.0,
            rule="at least 1",
            place=f"{where}.wavelength_m",
        )
        for name, default, high in (("count", 3, MAX_HILL_WAVES), ("seed", 0, 2**31 - 1)):
            value = raw.get(name, default)
            low = 1 if name == "count" else 0
            if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
                raise r.fail(
                    f"{where}.{name}", f"must be an integer in [{low}, {high}], got {value!r}"
                )
            kwargs[f"hills_{name}"] = value
    if not kwargs:
        return FLAT
    try:
        return Terrain(**kwargs)
    except ValueError as exc:
        raise r.fail("[world]", str(exc)) from None


def _world(r: _Reader, t: Mapping[str, Any]) -> World:
    circles: list[Circle] = []
    polygons: list[Polygon] = []
    obstacles = t.get("obstacles", [])
    if not isinstance(obstacles, list):
        raise r.fail("[world] obstacles", "must be a list of {n, e, radius} tables")
    for i, raw in enumerate(obstacles):
        where = f"[world] obstacles[{i}]"
        ob = r.entry(raw, where, frozenset({"n", "e", "radius"}))
        circles.append(
            Circle(
                n_m=r.number(ob, "world", "n", place=f"{where}.n"),
                e_m=r.number(ob, "world", "e", place=f"{where}.e"),
                radius_m=r.positive(ob, "world", "radius", place=f"{where}.radius"),
            )
        )
    polys = t.get("polygons", [])
    if not isinstance(polys, list):
        raise r.fail("[world] polygons", "must be a list of {points = [[n, e], ...]} tables")
    for i, raw in enumerate(polys):
        where = f"[world] polygons[{i}]"
        points = r.entry(raw, where, frozenset({"points"}))["points"]
        ok = isinstance(points, list) and all(
            isinstance(p, list)
            and len(p) == 2
            and all(isinstance(c, int | float) and not isinstance(c, bool) for c in p)
            for p in points
        )
        if not ok:
            raise r.fail(where, "points must be a list of [n, e] number pairs")
        try:
            polygons.append(Polygon(tuple((float(p[0]), float(p[1])) for p in points)))
        except ValueError as exc:
            raise r.fail(where, str(exc)) from None
    return World(circles, polygons)


_GENERATE_FLOATS = (
    "on_path_fraction",
    "polygon_fraction",
    "radius_min_m",
    "radius_max_m",
    "keep_clear_m",
    "spread_m",
    "min_gap_m",
)
DEFAULT_GENERATED_COUNT = 20
_GENERATE_KEYS = frozenset({"seed", "count", *_GENERATE_FLOATS})


def _generate(r: _Reader, raw: object) -> tuple[int, WorldGenConfig]:
    """``[world] generate = {seed = …, count = …, …}``: the generator's seed and config."""
    where = "[world] generate"
    allowed = ", ".join(sorted(_GENERATE_KEYS))
    if not isinstance(raw, dict):
        raise r.fail(where, f"must be a table with some of the keys {allowed}")
    unknown = sorted(set(raw) - _GENERATE_KEYS)
    if unknown:
        raise r.fail(where, f"unknown key {unknown[0]!r} (allowed: {allowed})")
    ints: dict[str, int] = {}
    for key, default in (("seed", 0), ("count", DEFAULT_GENERATED_COUNT)):
        value = raw.get(key, default)
        if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= 10_000:
            raise r.fail(f"{where}.{key}", f"must be an integer in [0, 10000], got {value!r}")
        ints[key] = value
    floats = {
        key: r.number(raw, "world", key, place=f"{where}.{key}")
        for key in _GENERATE_FLOATS
        if key in raw
    }
    try:
        config = WorldGenConfig(count=ints["count"], **floats)
    except ValueError as exc:
        raise r.fail(where, str(exc)) from None
    return ints["seed"], config


def _params(r: _Reader, t: Mapping[str, Any]) -> dict[str, float]:
    store = default_store()
    checked: dict[str, float] = {}
    for name, value in t.items():
        try:
            checked[name] = store.coerce(name, value)
        except ParameterError as exc:
            raise r.fail(f"[params] {name}", str(exc)) from None
    return checked
