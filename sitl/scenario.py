"""Scenario files: where, what vehicle, which mission, which world, which sensors.

:func:`load_scenario` checks a TOML scenario against the schema (every number's range in
:data:`FIELDS`) and gives a frozen, fully resolved :class:`Scenario`, or a
:class:`ScenarioError` naming the file, table and key; :func:`blind_to_obstacles` warns
of obstacles the rover cannot see. See docs/scenarios.md (schema) and
docs/architecture.md (scenario files).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from autopilot.files import FileLoadError, read_toml
from autopilot.geodesy import GeoPoint
from autopilot.mission import Mission
from autopilot.orientation import ROTATIONS
from autopilot.vehicle_description import (
    RUN_FIELDS,
    TOP_LEVEL_STRINGS,
    VEHICLE_FIELDS,
    VEHICLE_KEYS,
    Bound,
    TableReader,
    positive,
)
from autopilot.vehicle_model import VehicleModel
from sitl.battery import BatteryConfig
from sitl.physics import PhysicsConfig
from sitl.sensors import PROFILES, SensorProfile
from sitl.sonar import SonarConfig, parse_sonar_table
from sitl.world import FLAT, MAX_HILL_WAVES, Circle, Footprint, Polygon, Terrain, World

if TYPE_CHECKING:
    from sitl.worldgen import WorldGenConfig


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


_DAY_S = 86_400.0
#: The longest run (simulated seconds), and the most control cycles a run logs (its
#: log holds a row of some 700 bytes per cycle: 6 h at 50 Hz is about 750 MB).
MAX_RUN_S = 21_600.0
MAX_RUN_CYCLES = 1_080_000
_WORLD_M = 100_000.0  # 100 km either way of home: any field a rover drives

#: The range of every numeric field of a scenario, by ``"section.key"`` (list entries
#: as ``"section.list.key"``). The one place these numbers are checked.
FIELDS: dict[str, Bound] = {
    "home.lat": Bound(-90.0, 90.0, "deg"),
    "home.lon": Bound(-180.0, 180.0, "deg"),
    "home.alt": Bound(-1_000.0, 10_000.0, "m"),
    **VEHICLE_FIELDS,
    "sensors.declination_deg": Bound(-180.0, 180.0, "deg"),
    "sensors.gps_rate_hz": Bound(0.1, 50.0, "Hz"),
    # The range of ArduPilot's GPS1_POS_X and GPS1_POS_Y.
    "sensors.gps_antenna_m": Bound(-5.0, 5.0, "m"),
    "sensors.gps_outages.start_s": Bound(0.0, _DAY_S, "s"),
    "sensors.gps_outages.duration_s": positive(_DAY_S, "s"),
    "sensors.gps_freezes.start_s": Bound(0.0, _DAY_S, "s"),
    "sensors.gps_freezes.duration_s": positive(_DAY_S, "s"),
    "run.seed": Bound(0, 2**32 - 1, integer=True),
    "run.time_limit_s": positive(MAX_RUN_S, "s"),
    **RUN_FIELDS,
    "battery.cells": Bound(1, 14, integer=True),
    "battery.capacity_mah": positive(1_000_000.0, "mAh"),
    "battery.start_remaining_pct": Bound(0.0, 100.0, "%"),
    "battery.drain_scale": positive(1_000.0, ""),
    "world.obstacles.n": Bound(-_WORLD_M, _WORLD_M, "m"),
    "world.obstacles.e": Bound(-_WORLD_M, _WORLD_M, "m"),
    "world.obstacles.radius": positive(10_000.0, "m"),
    "world.polygons.points": Bound(-_WORLD_M, _WORLD_M, "m"),
    "world.slope.grade_pct": Bound(-100.0, 100.0, "%"),
    "world.slope.uphill_deg": Bound(-360.0, 360.0, "deg"),
    "world.hills.amplitude_m": Bound(0.0, 100.0, "m"),
    "world.hills.wavelength_m": Bound(1.0, _WORLD_M, "m"),
    "world.hills.count": Bound(1, MAX_HILL_WAVES, integer=True),
    "world.hills.seed": Bound(0, 2**31 - 1, integer=True),
    "world.generate.seed": Bound(0, 10_000, integer=True),
    "world.generate.count": Bound(0, 10_000, integer=True),
    "world.generate.on_path_fraction": Bound(0.0, 1.0),
    "world.generate.polygon_fraction": Bound(0.0, 1.0),
    "world.generate.radius_min_m": positive(1_000.0, "m"),
    "world.generate.radius_max_m": positive(1_000.0, "m"),
    "world.generate.keep_clear_m": Bound(0.0, 1_000.0, "m"),
    "world.generate.spread_m": Bound(0.0, 10_000.0, "m"),
    "world.generate.min_gap_m": Bound(0.0, 1_000.0, "m"),
}


_SCHEMA: dict[str, frozenset[str]] = {
    "home": frozenset({"lat", "lon", "alt"}),
    "vehicle": VEHICLE_KEYS,
    "mission": frozenset({"file"}),
    "world": frozenset({"obstacles", "polygons", "generate", "slope", "hills"}),
    "sensors": frozenset(
        {
            "profile",
            "gps_outages",
            "gps_freezes",
            "declination_deg",
            "gps_rate_hz",
            "gps_velocity",
            "gps_antenna_m",
            "board_orientation",
        }
    ),
    "run": frozenset({"seed", "time_limit_s", "speed_mps", "control_rate_hz"}),
    "params": frozenset(),  # any parameter name; checked against the parameter tables
    "sonar": frozenset(),  # checked by sitl.sonar.parse_sonar_table
    "battery": frozenset({"cells", "capacity_mah", "start_remaining_pct", "drain_scale"}),
}


def load_scenario(path: Path) -> Scenario:
    """Read and check a scenario file; raise :class:`ScenarioError` on any problem."""
    source = str(path)
    try:
        data = read_toml(path, "scenario")
    except FileLoadError as exc:
        raise ScenarioError(str(exc)) from None
    return parse_scenario(data, source, path.parent, path)


def parse_scenario(
    data: Mapping[str, Any], source: str, base_dir: Path, path: Path | None = None
) -> Scenario:
    r = TableReader(source, ScenarioError, FIELDS, _SCHEMA)
    unknown = sorted(set(data) - set(_SCHEMA) - TOP_LEVEL_STRINGS)
    if unknown:
        raise r.fail(f"[{unknown[0]}]", "unknown table or key")
    for key in TOP_LEVEL_STRINGS & set(data):
        if not isinstance(data[key], str):
            raise r.fail(key, "must be a string")

    home_t = r.table(data, "home", required=True)
    lat = r.number(home_t, "home.lat")
    lon = r.number(home_t, "home.lon")
    alt = r.number(home_t, "home.alt", default=0.0)
    home = GeoPoint(lat_deg=lat, lon_deg=lon, alt_m=alt)

    vehicle_t = r.table(data, "vehicle", required=True)
    model = r.vehicle_model(vehicle_t)
    physics = PhysicsConfig(
        actuator_tau_s=r.number(vehicle_t, "vehicle.actuator_tau_s", default=0.1),
        slip_mean=r.number(vehicle_t, "vehicle.slip_mean", default=0.0),
        slip_std=r.number(vehicle_t, "vehicle.slip_std", default=0.0),
    )
    heading = math.radians(r.number(vehicle_t, "vehicle.heading_deg", default=0.0))

    mission_t = r.table(data, "mission", required=True)
    mission, mission_path = r.mission(mission_t, base_dir)

    world_t = r.table(data, "world", required=False)
    world = _world(r, world_t)
    if "generate" in world_t:
        seed_g, config = _generate(r, world_t["generate"])
        from sitl.worldgen import generate_world_for_mission  # only for generated worlds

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
    seed = r.integer(run_t, "run.seed", 0)
    time_limit = r.number(run_t, "run.time_limit_s", default=600.0)
    speed = r.speed(run_t)
    rate = r.number(run_t, "run.control_rate_hz", default=50.0)
    cycles = math.ceil(time_limit * rate)
    if cycles > MAX_RUN_CYCLES:
        raise r.fail(
            "[run] time_limit_s",
            f"{time_limit:g} s at control_rate_hz {rate:g} is {cycles} control cycles, "
            f"more than the {MAX_RUN_CYCLES} a run may log: shorten it or lower the rate",
        )

    params = r.params(r.table(data, "params", required=False))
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


def blind_to_obstacles(scenario: Scenario) -> str | None:
    """A one-line warning when the world has obstacles and the rover no sonar ring to
    see them (nothing else in the vehicle senses an obstacle), else None."""
    count = len(scenario.world.circles) + len(scenario.world.polygons)
    if scenario.sonar is not None or count == 0:
        return None
    where = scenario.path if scenario.path is not None else scenario.name
    return (
        f"{where}: {count} obstacle{'s' if count > 1 else ''} in [world] and no [sonar] "
        "table: the rover has no sensor for obstacles and drives into any on its path"
    )


def _battery(r: TableReader, t: Mapping[str, Any]) -> BatteryConfig:
    default = BatteryConfig()
    return BatteryConfig(
        cells=r.integer(t, "battery.cells", default.cells),
        capacity_mah=r.number(t, "battery.capacity_mah", default=default.capacity_mah),
        start_remaining_pct=r.number(
            t, "battery.start_remaining_pct", default=default.start_remaining_pct
        ),
        drain_scale=r.number(t, "battery.drain_scale", default=default.drain_scale),
    )


def _gps_outages(r: TableReader, raw: object, key: str) -> tuple[tuple[float, float], ...]:
    """``[sensors] gps_outages`` or ``gps_freezes``: sorted (start, duration) windows."""
    if not isinstance(raw, list):
        raise r.fail(f"[sensors] {key}", "must be a list of {start_s, duration_s} tables")
    outages: list[tuple[float, float]] = []
    for i, item in enumerate(raw):
        where = f"[sensors] {key}[{i}]"
        entry = r.entry(item, where, frozenset({"start_s", "duration_s"}))
        start = r.number(entry, f"sensors.{key}.start_s", place=f"{where}.start_s")
        duration = r.number(entry, f"sensors.{key}.duration_s", place=f"{where}.duration_s")
        outages.append((start, duration))
    return tuple(sorted(outages))


def _profile_overrides(
    r: TableReader, t: Mapping[str, Any], profile: SensorProfile
) -> SensorProfile:
    """The named profile with what ``[sensors]`` changes of it (the profile itself if nothing)."""
    changes: dict[str, Any] = {}
    if "declination_deg" in t:
        if t["declination_deg"] == "wmm":
            changes["mag_declination_from_location"] = True
        else:
            if isinstance(t["declination_deg"], str):
                raise r.fail(
                    "[sensors] declination_deg",
                    f'must be a number or "wmm", got {t["declination_deg"]!r}',
                )
            changes["mag_declination_deg"] = r.number(t, "sensors.declination_deg")
            changes["mag_declination_from_location"] = False
    if "gps_rate_hz" in t:
        changes["gps_rate_hz"] = r.number(t, "sensors.gps_rate_hz")
    if "gps_antenna_m" in t:
        where = "[sensors] gps_antenna_m"
        place = t["gps_antenna_m"]
        if not isinstance(place, list) or len(place) != 2:
            raise r.fail(where, f"must be [forward, right] in metres, got {place!r}")
        bound = r.fields["sensors.gps_antenna_m"]
        changes["gps_antenna_m"] = tuple(r.value(v, bound, where) for v in place)
    if "board_orientation" in t:
        number = t["board_orientation"]
        if isinstance(number, bool) or number not in ROTATIONS:
            raise r.fail(
                "[sensors] board_orientation",
                f"must be an AHRS_ORIENTATION option ({', '.join(map(str, ROTATIONS))}), "
                f"got {number!r}",
            )
        changes["board_orientation"] = int(number)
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


def _terrain(r: TableReader, t: Mapping[str, Any]) -> Terrain:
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
            for name in ("grade_pct", "uphill_deg"):
                kwargs[name] = r.number(
                    raw, f"world.slope.{name}", default=0.0, place=f"{where}.{name}"
                )
            continue
        for name in ("amplitude_m", "wavelength_m"):
            kwargs[f"hills_{name}"] = r.number(raw, f"world.hills.{name}", place=f"{where}.{name}")
        for name, default in (("count", 3), ("seed", 0)):
            kwargs[f"hills_{name}"] = r.integer(
                raw, f"world.hills.{name}", default, place=f"{where}.{name}"
            )
    if not kwargs:
        return FLAT
    try:
        return Terrain(**kwargs)
    except ValueError as exc:
        raise r.fail("[world]", str(exc)) from None


def _world(r: TableReader, t: Mapping[str, Any]) -> World:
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
                n_m=r.number(ob, "world.obstacles.n", place=f"{where}.n"),
                e_m=r.number(ob, "world.obstacles.e", place=f"{where}.e"),
                radius_m=r.number(ob, "world.obstacles.radius", place=f"{where}.radius"),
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
        bound = FIELDS["world.polygons.points"]
        for k, point in enumerate(points):
            for c in point:
                r.value(c, bound, f"{where}.points[{k}]")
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


def _generate(r: TableReader, raw: object) -> tuple[int, WorldGenConfig]:
    """``[world] generate = {seed = …, count = …, …}``: the generator's seed and config."""
    where = "[world] generate"
    allowed = ", ".join(sorted(_GENERATE_KEYS))
    if not isinstance(raw, dict):
        raise r.fail(where, f"must be a table with some of the keys {allowed}")
    unknown = sorted(set(raw) - _GENERATE_KEYS)
    if unknown:
        raise r.fail(where, f"unknown key {unknown[0]!r} (allowed: {allowed})")
    ints = {
        key: r.integer(raw, f"world.generate.{key}", default, place=f"{where}.{key}")
        for key, default in (("seed", 0), ("count", DEFAULT_GENERATED_COUNT))
    }
    floats = {
        key: r.number(raw, f"world.generate.{key}", place=f"{where}.{key}")
        for key in _GENERATE_FLOATS
        if key in raw
    }
    from sitl.worldgen import WorldGenConfig  # only for generated worlds

    try:
        config = WorldGenConfig(count=ints["count"], **floats)
    except ValueError as exc:
        raise r.fail(where, str(exc)) from None
    return ints["seed"], config
