"""A vehicle description: what the rover is, apart from any world it drives in.

Frame, size and limits (``[vehicle]``), the sonar ring (``[sonar]``), parameter
defaults (``[params]``, ``[run] speed_mps``), the control rate (``[run]
control_rate_hz``), the board's link (``[board] link``) and a plan to start with
(``[mission] file``). ``rover run`` reads it from a vehicle file; a scenario file is
one too, its simulator's tables and keys not read (``docs/vehicles.md``). The
scenario loader (``sitl.scenario``) reads the shared tables with this module's reader.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from autopilot.files import FileLoadError, read_toml
from autopilot.mission import Mission, MissionError
from autopilot.mission_files import read_mission_file
from autopilot.parameters import ParameterError, default_store
from autopilot.sonar_ring import SonarRing
from autopilot.sonar_table import RING_KEYS, SIMULATOR_KEYS, check_keys, parse_ring_table
from autopilot.vehicle_model import Ackermann, DifferentialDrive, FrameKind, VehicleModel


class VehicleFileError(ValueError):
    """A file that cannot be read as it should; the message names the file and the key."""


@dataclass(frozen=True, slots=True, kw_only=True)
class VehicleDescription:
    name: str
    path: Path | None
    model: VehicleModel
    #: The ultrasonic ring, or None: no sonars.
    sonar_ring: SonarRing | None = None
    #: Parameter values over the defaults, checked against the parameter tables.
    params: Mapping[str, float] = field(default_factory=dict)
    control_rate_hz: float = 50.0
    #: The board's link URL (``[board] link``), or None: given on the command line.
    board_link: str | None = None
    #: The plan to start with when none was ever stored (empty: none).
    mission: Mission = field(default_factory=Mission)
    #: What the file is, for messages: "scenario" or "vehicle file".
    kind: str = "vehicle file"


@dataclass(frozen=True, slots=True)
class Bound:
    """The allowed values of one numeric field: ``low``..``high`` in ``unit``.

    ``low_open``/``high_open`` exclude that end (a positive length is ``(0, high]``);
    ``integer`` fields must be TOML integers.
    """

    low: float
    high: float
    unit: str = ""
    low_open: bool = False
    high_open: bool = False
    integer: bool = False

    def text(self) -> str:
        """The rule as the error message says it."""
        unit = f" {self.unit}" if self.unit else ""
        low, high = _plain(self.low), _plain(self.high)
        if self.integer:
            if self.low == 0:
                return f"a non-negative integer in [0, {high}]"
            return f"an integer in [{low}, {high}]"
        if self.low == 0.0 and self.low_open and not self.high_open:
            return f"positive, at most {high}{unit}"
        left = "(" if self.low_open else "["
        right = ")" if self.high_open else "]"
        return f"in {left}{low}, {high}{right}{unit}"

    def admits(self, value: float) -> bool:
        above = value > self.low if self.low_open else value >= self.low
        below = value < self.high if self.high_open else value <= self.high
        return above and below


def _plain(value: float) -> str:
    """A bound as people write it: 86400, not 86400.0 or 8.64e+04."""
    return str(int(value)) if float(value).is_integer() else f"{value:g}"


def positive(high: float, unit: str) -> Bound:
    """A bound of ``(0, high]``."""
    return Bound(0.0, high, unit, low_open=True)


#: The range of every numeric key of ``[vehicle]`` (the scenario's ``FIELDS`` holds them).
VEHICLE_FIELDS: dict[str, Bound] = {
    "vehicle.heading_deg": Bound(-360.0, 360.0, "deg"),
    "vehicle.track_width_m": positive(10.0, "m"),
    "vehicle.wheel_speed_max_mps": positive(50.0, "m/s"),
    "vehicle.speed_max_mps": positive(50.0, "m/s"),
    "vehicle.turn_rate_max_degps": positive(3_600.0, "deg/s"),
    "vehicle.wheelbase_m": positive(20.0, "m"),
    "vehicle.steer_max_deg": Bound(0.0, 80.0, "deg", low_open=True, high_open=True),
    "vehicle.steer_rate_max_degps": positive(3_600.0, "deg/s"),
    "vehicle.length_m": positive(20.0, "m"),
    "vehicle.width_m": positive(10.0, "m"),
    "vehicle.actuator_tau_s": positive(10.0, "s"),
    "vehicle.slip_mean": Bound(0.0, 1.0, high_open=True),
    "vehicle.slip_std": Bound(0.0, 1.0, high_open=True),
}
#: The ranges of ``[run]``'s keys that describe the vehicle.
RUN_FIELDS: dict[str, Bound] = {
    "run.speed_mps": positive(50.0, "m/s"),
    "run.control_rate_hz": Bound(5.0, 1_000.0, "Hz"),
}
#: The keys of ``[vehicle]``; the simulator's (physics, start heading) are not read here.
VEHICLE_KEYS = frozenset(key.partition(".")[2] for key in VEHICLE_FIELDS) | {"frame"}
#: The keys of one frame only.
DIFF_ONLY = frozenset({"wheel_speed_max_mps"})
ACK_ONLY = frozenset({"wheelbase_m", "steer_max_deg", "steer_rate_max_degps"})

#: A vehicle file's tables and their keys (an empty set: any key, checked elsewhere).
SCHEMA: dict[str, frozenset[str]] = {
    "vehicle": VEHICLE_KEYS,
    "sonar": frozenset(),
    "params": frozenset(),
    "run": frozenset({"speed_mps", "control_rate_hz"}),
    "mission": frozenset({"file"}),
    "board": frozenset({"link"}),
}
TOP_LEVEL_STRINGS = frozenset({"name", "description"})
#: What a scenario file holds besides: accepted in a vehicle file and not read.
SCENARIO_TABLES = frozenset({"home", "world", "sensors", "battery"})
SCENARIO_RUN_KEYS = frozenset({"seed", "time_limit_s"})


class TableReader:
    """Checks a TOML file's tables and numbers; errors are ``error`` naming ``source``."""

    def __init__(
        self,
        source: str,
        error: type[ValueError] = VehicleFileError,
        fields: Mapping[str, Bound] | None = None,
        schema: Mapping[str, frozenset[str]] | None = None,
    ) -> None:
        self.source = source
        self.error = error
        self.fields = fields if fields is not None else {**VEHICLE_FIELDS, **RUN_FIELDS}
        self.schema = schema if schema is not None else SCHEMA

    def fail(self, where: str, message: str) -> ValueError:
        return self.error(f"{self.source}: {where}: {message}")

    def number(
        self,
        table: Mapping[str, Any],
        field: str,
        *,
        default: float | None = None,
        place: str | None = None,
    ) -> float:
        """``table[key]`` of ``field`` (``"section.key"``) checked against the fields.

        Errors name ``place`` (default ``[section] key``), the value and the range.
        """
        bound = self.fields[field]
        section, _, key = field.partition(".")
        key = key.rpartition(".")[2]
        where = place or f"[{section}] {key}"
        if key not in table:
            if default is None:
                raise self.fail(where, "is required")
            return default
        return self.value(table[key], bound, where)

    def integer(
        self, table: Mapping[str, Any], field: str, default: int, place: str | None = None
    ) -> int:
        """An integer field, ``default`` when absent."""
        section, _, key = field.partition(".")
        key = key.rpartition(".")[2]
        value = self.value(
            table.get(key, default), self.fields[field], place or f"[{section}] {key}"
        )
        return int(value)

    def value(self, value: object, bound: Bound, where: str) -> float:
        """One number checked against ``bound`` (an int stays an int)."""
        if bound.integer:
            if isinstance(value, bool) or not isinstance(value, int) or not bound.admits(value):
                raise self.fail(where, f"must be {bound.text()}, got {value!r}")
            return value
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.fail(where, f"must be a number, got {value!r}")
        if not math.isfinite(value):
            raise self.fail(where, f"must be a finite number {bound.text()}, got {value!r}")
        if not bound.admits(float(value)):
            raise self.fail(where, f"must be {bound.text()}, got {value!r}")
        return float(value)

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

    def table(
        self,
        data: Mapping[str, Any],
        key: str,
        required: bool,
        also: frozenset[str] = frozenset(),
    ) -> dict[str, Any]:
        """``data[key]``, a table whose keys are the schema's (or ``also``)."""
        if key not in data:
            if required:
                raise self.fail(f"[{key}]", "table is required")
            return {}
        value = data[key]
        if not isinstance(value, dict):
            raise self.fail(f"[{key}]", "must be a table")
        known = self.schema[key]
        unknown = sorted(set(value) - known - also) if known else []
        if unknown:
            allowed = ", ".join(sorted(known | also))
            raise self.fail(f"[{key}]", f"unknown key {unknown[0]!r} (allowed: {allowed})")
        return value

    def vehicle_model(self, t: Mapping[str, Any]) -> VehicleModel:
        """The model of a ``[vehicle]`` table."""
        frame = t.get("frame")
        kinds = [k.value for k in FrameKind]
        if frame not in kinds:
            raise self.fail("[vehicle] frame", f"must be one of {', '.join(kinds)}, got {frame!r}")
        wrong = ACK_ONLY if frame == FrameKind.DIFFERENTIAL else DIFF_ONLY
        misplaced = sorted(wrong & set(t))
        if misplaced:
            raise self.fail(f"[vehicle] {misplaced[0]}", f"does not apply to the {frame} frame")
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
                kwargs[key] = self.number(t, f"vehicle.{key}")
        for key, name in (
            ("turn_rate_max_degps", "turn_rate_max_radps"),
            ("steer_rate_max_degps", "steer_rate_max_radps"),
        ):
            if key in t:
                kwargs[name] = math.radians(self.number(t, f"vehicle.{key}"))
        if "steer_max_deg" in t:
            kwargs["steer_max_rad"] = math.radians(self.number(t, "vehicle.steer_max_deg"))
        try:
            if frame == FrameKind.DIFFERENTIAL:
                return DifferentialDrive(**kwargs)
            return Ackermann(**kwargs)
        except ValueError as exc:
            raise self.fail("[vehicle]", str(exc)) from None

    def params(self, t: Mapping[str, Any]) -> dict[str, float]:
        """A ``[params]`` table, each value checked against the parameter tables."""
        store = default_store()
        checked: dict[str, float] = {}
        for name, value in t.items():
            try:
                checked[name] = store.coerce(name, value)
            except ParameterError as exc:
                raise self.fail(f"[params] {name}", str(exc)) from None
        return checked

    def speed(self, run_t: Mapping[str, Any]) -> float | None:
        """``[run] speed_mps``, which sets WP_SPEED: refused as that parameter would."""
        if "speed_mps" not in run_t:
            return None
        speed = self.number(run_t, "run.speed_mps")
        try:
            default_store().coerce("WP_SPEED", speed)
        except ParameterError as exc:
            raise self.fail("[run] speed_mps", str(exc)) from None
        return speed

    def mission(self, t: Mapping[str, Any], base_dir: Path) -> tuple[Mission, Path]:
        """The plan a ``[mission]`` table names, relative to ``base_dir``."""
        file_value = t.get("file")
        if not isinstance(file_value, str) or not file_value:
            raise self.fail("[mission] file", "must name a .plan or .waypoints file")
        mission_path = (base_dir / file_value).resolve()
        try:
            mission = read_mission_file(mission_path)
        except MissionError as exc:
            raise self.fail("[mission] file", str(exc)) from None
        if not mission.has_nav_items():
            raise self.fail("[mission] file", f"{file_value} has no navigation items")
        return mission, mission_path


def load_vehicle(path: Path) -> VehicleDescription:
    """Read and check a vehicle (or scenario) file; raise :class:`VehicleFileError`."""
    source = str(path)
    try:
        data = read_toml(path, "vehicle")
    except FileLoadError as exc:
        raise VehicleFileError(str(exc)) from None
    return parse_vehicle(data, source, path.parent, path)


def parse_vehicle(
    data: Mapping[str, Any], source: str, base_dir: Path, path: Path | None = None
) -> VehicleDescription:
    """The description in a vehicle file's ``data`` (a scenario's simulator tables and
    keys are accepted and not read)."""
    r = TableReader(source)
    unknown = sorted(set(data) - set(SCHEMA) - SCENARIO_TABLES - TOP_LEVEL_STRINGS)
    if unknown:
        raise r.fail(f"[{unknown[0]}]", "unknown table or key")
    for key in TOP_LEVEL_STRINGS & set(data):
        if not isinstance(data[key], str):
            raise r.fail(key, "must be a string")
    vehicle_t = r.table(data, "vehicle", required=True)
    model = r.vehicle_model(vehicle_t)
    ring = None
    if "sonar" in data:
        sonar_t = r.table(data, "sonar", required=False)
        where = f"{source}: [sonar]"
        try:
            check_keys(sonar_t, where, RING_KEYS | SIMULATOR_KEYS)
            ring = parse_ring_table(sonar_t, model, where)
        except ValueError as exc:
            raise VehicleFileError(str(exc)) from None
    run_t = r.table(data, "run", required=False, also=SCENARIO_RUN_KEYS)
    params = r.params(r.table(data, "params", required=False))
    speed = r.speed(run_t)
    if speed is not None:
        params["WP_SPEED"] = speed
    rate = r.number(run_t, "run.control_rate_hz", default=50.0)
    mission = Mission()
    if "mission" in data:
        mission, _ = r.mission(r.table(data, "mission", required=False), base_dir)
    board_t = r.table(data, "board", required=False)
    link = board_t.get("link")
    if link is not None and (not isinstance(link, str) or not link):
        raise r.fail(
            "[board] link", f"must be a link URL such as serial:/dev/ttyACM0:115200, got {link!r}"
        )
    name = data.get("name", path.stem if path is not None else "vehicle")
    return VehicleDescription(
        name=str(name),
        path=path,
        model=model,
        sonar_ring=ring,
        params=params,
        control_rate_hz=rate,
        board_link=link,
        mission=mission,
        kind="scenario" if "home" in data else "vehicle file",
    )
