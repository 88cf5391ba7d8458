"""Campaign files: parsing, checking, and the deterministic expansion into runs.

A campaign file names base scenarios, ``[set]`` values and a ``[sweep]``; everything
is checked before anything runs (one :class:`CampaignError`), and the expansion is a
generator of :class:`Run`, each with its full specification, ``run_id`` and seed, the
same on any machine.

See docs/campaigns.md, "The campaign file" and "Runs, seeds and run ids".
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Literal

from autopilot.files import FileLoadError, read_text
from autopilot.files import read_toml as read_toml_file

#: Scalars a sweep or set may hold.
Scalar = bool | int | float | str

#: Seed spawn-key tags: the simulation seed and the draws come from separate children.
_SEED_TAG = 0
_DRAW_TAG = 1

#: Wall-clock limit of a run when the campaign sets none: at least real time
#: (a lockstep run goes tens of times faster), never under a minute.
MIN_WALL_LIMIT_S = 60.0
MAX_RUNS_PER_POINT = 1_000_000
MAX_POINTS = 1_000_000

#: ``[sonar]`` keys a sweep may set (the ring's mounts and faults are lists: not swept).
SONAR_KEYS = frozenset(
    {
        "count",
        "layout",
        "max_m",
        "cone_deg",
        "noise_m",
        "crosstalk",
        "slot_ms",
        "group_separation_deg",
        "grazing_deg",
    }
)
#: Scenario fields that are not numbers (checked by the scenario loader per point).
_OTHER_FIELDS = frozenset(
    {"vehicle.frame", "sensors.profile", "sensors.gps_velocity", "sensors.declination_deg"}
)
#: The keys that apply to one frame only (``sitl.scenario``'s rule): a swept frame
#: drops the base scenario's keys of the other frame, whose defaults then apply.
FRAME_ONLY: dict[str, frozenset[str]] = {
    "differential": frozenset({"wheel_speed_max_mps"}),
    "ackermann": frozenset({"wheelbase_m", "steer_max_deg", "steer_rate_max_degps"}),
}
_CAMPAIGN_KEYS = frozenset(
    {"name", "description", "scenarios", "runs", "seed", "wall_limit_s", "hook", "runner"}
)
#: The prefix of a runner's own keys (``runner.baseline``): set and swept like any
#: other, part of the run's specification, never written into the scenario.
RUNNER_PREFIX = "runner."
_TOP_KEYS = frozenset({"campaign", "set", "sweep"})


class CampaignError(ValueError):
    """A campaign that cannot be run; the message is one line naming file and key."""


def canonical_json(value: object) -> str:
    """The one JSON text of ``value`` that every machine computes (keys sorted, no spaces)."""
    return json.dumps(
        value, sort_keys=True, separators=(",", ":"), ensure_ascii=False, allow_nan=False
    )


def sha256_text(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


@dataclass(frozen=True, slots=True, kw_only=True)
class BaseScenario:
    """A base scenario as the campaign names it, with what a worker needs to run it."""

    ref: str
    path: Path
    data: Mapping[str, Any]
    mission_name: str
    mission_text: str
    sha256: str


@dataclass(frozen=True, slots=True, kw_only=True)
class Hook:
    """``[campaign] hook = "file.py:function"``: called in the worker on each scenario."""

    file: str
    function: str
    source: str
    sha256: str


@dataclass(frozen=True, slots=True, kw_only=True)
class Axis:
    """One ``[sweep]`` key: ``values`` (a list or a grid), or a draw per run."""

    key: str
    kind: Literal["values", "random", "choice"]
    values: tuple[Scalar, ...] = ()
    low: float = 0.0
    high: float = 0.0
    integer: bool = False


@dataclass(frozen=True, slots=True, kw_only=True)
class Campaign:
    name: str
    path: Path
    scenarios: tuple[BaseScenario, ...]
    runs: int
    seed: int
    wall_limit_s: float | None
    set_values: Mapping[str, Scalar]
    axes: tuple[Axis, ...]
    hook: Hook | None
    #: ``[campaign] runner = "module:function"``: what runs each run instead of the
    #: lockstep ``rover sim`` run (None: that run).
    runner: str | None
    #: SHA-256 of the campaign's content (its parsed file, its scenarios, its hook).
    sha256: str
    #: One line per base scenario whose runs are valid but likely not what was meant
    #: (obstacles and no sonar ring), for the command to print; not part of the content.
    warnings: tuple[str, ...] = ()

    @property
    def grid_axes(self) -> tuple[Axis, ...]:
        return tuple(a for a in self.axes if a.kind == "values")

    @property
    def draw_axes(self) -> tuple[Axis, ...]:
        return tuple(a for a in self.axes if a.kind != "values")

    @property
    def points_per_scenario(self) -> int:
        return math.prod(len(a.values) for a in self.grid_axes)

    @property
    def total_runs(self) -> int:
        return len(self.scenarios) * self.points_per_scenario * self.runs

    @property
    def columns(self) -> tuple[str, ...]:
        """The keys set, swept or drawn: each a column of the results table."""
        return (*self.set_values, *(a.key for a in self.axes))


@dataclass(frozen=True, slots=True, kw_only=True)
class Run:
    """One run: its position in the campaign, its specification and its id."""

    index: int
    spec: Mapping[str, Any]
    run_id: str
    base: BaseScenario
    overrides: Mapping[str, Scalar]
    #: The scenario's TOML data as this run runs it (overrides applied, seed set).
    data: Mapping[str, Any]

    def columns(self) -> dict[str, Any]:
        """The specification's part of the run's row in the results table."""
        row: dict[str, Any] = {
            "index": self.index,
            "run_id": self.run_id,
            "scenario": self.base.ref,
            "replicate": self.spec["replicate"],
            "seed": self.spec["seed"],
        }
        row.update(self.overrides)
        row["spec"] = canonical_json(self.spec)
        return row


# ---------------------------------------------------------------------------------------
# Loading


def read_toml(path: Path) -> dict[str, Any]:
    """A campaign or tune file's TOML table; :class:`CampaignError` (one line) when it
    cannot be read or is not TOML."""
    try:
        return read_toml_file(path, "campaign")
    except FileLoadError as exc:
        raise CampaignError(str(exc)) from None


def load_campaign(path: Path) -> Campaign:
    """Read and check a campaign file; :class:`CampaignError` (one line) on any problem."""
    return parse_campaign(read_toml(path), path)


def parse_campaign(data: Mapping[str, Any], path: Path) -> Campaign:
    where = str(path)

    def fail(place: str, message: str) -> CampaignError:
        return CampaignError(f"{where}: {place}: {message}")

    unknown = sorted(set(data) - _TOP_KEYS)
    if unknown:
        raise fail(f"[{unknown[0]}]", "unknown table (allowed: [campaign], [set], [sweep])")
    for table in _TOP_KEYS & set(data):
        if not isinstance(data[table], dict):
            raise fail(f"[{table}]", "must be a table")
    head = data.get("campaign")
    if head is None:
        raise fail("[campaign]", "table is required")
    unknown = sorted(set(head) - _CAMPAIGN_KEYS)
    if unknown:
        allowed = ", ".join(sorted(_CAMPAIGN_KEYS))
        raise fail("[campaign]", f"unknown key {unknown[0]!r} (allowed: {allowed})")
    name = head.get("name", path.stem)
    if not isinstance(name, str) or not name:
        raise fail("[campaign] name", "must be a non-empty string")
    runs = _int(head.get("runs", 1), 1, MAX_RUNS_PER_POINT)
    if runs is None:
        raise fail(
            "[campaign] runs",
            f"must be an integer in [1, {MAX_RUNS_PER_POINT}], got {head.get('runs')!r}",
        )
    seed = _int(head.get("seed", 0), 0, 2**63 - 1)
    if seed is None:
        raise fail("[campaign] seed", f"must be a non-negative integer, got {head.get('seed')!r}")
    wall = head.get("wall_limit_s")
    if wall is not None and (
        isinstance(wall, bool) or not isinstance(wall, int | float) or not 0 < wall <= 86_400
    ):
        raise fail("[campaign] wall_limit_s", f"must be positive, at most 86400 s, got {wall!r}")
    refs = head.get("scenarios")
    if not isinstance(refs, list) or not refs or not all(isinstance(r, str) and r for r in refs):
        raise fail("[campaign] scenarios", "must be a non-empty list of scenario names or files")
    if len(set(refs)) != len(refs):
        raise fail("[campaign] scenarios", "names a scenario twice")
    scenarios = tuple(_base_scenario(ref, path.parent, fail) for ref in refs)
    hook = _hook(head["hook"], path.parent, fail) if "hook" in head else None
    runner = _runner(head["runner"], fail) if "runner" in head else None

    set_values: dict[str, Scalar] = {}
    for key, value in data.get("set", {}).items():
        _check_key(key, fail, "[set]", runner)
        if not _is_scalar(value):
            raise fail(f"[set] {key}", f"must be a number, a string or a boolean, got {value!r}")
        set_values[key] = _check_value(key, value, fail, f"[set] {key}")
    axes: list[Axis] = []
    for key, value in data.get("sweep", {}).items():
        _check_key(key, fail, "[sweep]", runner)
        if key in set_values:
            raise fail(f"[sweep] {key}", "is also in [set]")
        axes.append(_axis(key, value, fail))
    keys = {*set_values, *(a.key for a in axes)}
    if {"WP_SPEED", "run.speed_mps"} <= keys:
        raise fail("[sweep]", "WP_SPEED and run.speed_mps set the same parameter: keep one")
    grid = [a for a in axes if a.kind == "values"]
    points = math.prod(len(a.values) for a in grid)
    if points > MAX_POINTS:
        raise fail("[sweep]", f"{points} points, more than {MAX_POINTS}")

    content = {
        "campaign": dict(data),
        "scenarios": {s.ref: s.sha256 for s in scenarios},
        "hook": None if hook is None else hook.sha256,
    }
    campaign = Campaign(
        name=name,
        path=path,
        scenarios=scenarios,
        runs=runs,
        seed=seed,
        wall_limit_s=None if wall is None else float(wall),
        set_values=set_values,
        axes=tuple(axes),
        hook=hook,
        runner=runner,
        sha256=sha256_text(canonical_json(content)),
    )
    if runner is not None:
        _check_runner_values(runner, set_values, axes, fail)
    return replace(campaign, warnings=_check_points(campaign, fail))


#: A runner's module may define this function, ``(key, value) -> None``, raising
#: ValueError for a value of one of its ``runner.*`` keys that it refuses.
RUNNER_CHECK = "check_runner_value"


def _check_runner_values(
    runner: str, set_values: Mapping[str, Scalar], axes: Sequence[Axis], fail: Any
) -> None:
    import importlib

    check = getattr(importlib.import_module(runner.partition(":")[0]), RUNNER_CHECK, None)
    if not callable(check):
        return
    given: list[tuple[str, str, Scalar]] = [
        ("[set]", k, v) for k, v in set_values.items() if k.startswith(RUNNER_PREFIX)
    ]
    for axis in axes:
        if axis.key.startswith(RUNNER_PREFIX):
            ends = axis.values if axis.kind != "random" else (axis.low, axis.high)
            given.extend(("[sweep]", axis.key, v) for v in ends)
    for table, key, value in given:
        try:
            check(key, value)
        except ValueError as exc:
            raise fail(f"{table} {key}", str(exc)) from None


def _int(value: object, low: int, high: int) -> int | None:
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        return None
    return value


def _is_scalar(value: object) -> bool:
    if isinstance(value, float):
        return math.isfinite(value)
    return isinstance(value, bool | int | str)


def _base_scenario(ref: str, base_dir: Path, fail: Any) -> BaseScenario:
    from sitl.scenarios import bundled

    path = (base_dir / ref) if not Path(ref).is_absolute() else Path(ref)
    if not path.exists():
        known = bundled()
        if ref not in known:
            raise fail(
                "[campaign] scenarios",
                f"no scenario file {ref!r} and no bundled one ({', '.join(known)})",
            )
        path = known[ref]
    try:
        data = read_toml_file(path, "scenario")
    except FileLoadError as exc:
        raise fail("[campaign] scenarios", str(exc)) from None
    mission = data.get("mission", {})
    file = mission.get("file") if isinstance(mission, dict) else None
    if not isinstance(file, str) or not file:
        raise fail("[campaign] scenarios", f"{path}: [mission] file: must name a mission file")
    mission_path = (path.parent / file).resolve()
    try:
        mission_text = read_text(mission_path, "mission")
    except FileLoadError as exc:
        raise fail("[campaign] scenarios", f"{path}: [mission] file: {exc}") from None
    digest = sha256_text(canonical_json({"scenario": data, "mission": mission_text}))
    return BaseScenario(
        ref=ref,
        path=path.resolve(),
        data=data,
        mission_name=mission_path.name,
        mission_text=mission_text,
        sha256=digest,
    )


def _hook(value: object, base_dir: Path, fail: Any) -> Hook:
    if not isinstance(value, str) or value.count(":") != 1:
        raise fail("[campaign] hook", f'must be "FILE.py:FUNCTION", got {value!r}')
    file, function = value.split(":")
    if not function.isidentifier():
        raise fail("[campaign] hook", f"{function!r} is not a Python function name")
    try:
        source = read_text(base_dir / file, "campaign")
    except FileLoadError as exc:
        raise fail("[campaign] hook", str(exc)) from None
    try:
        compile(source, file, "exec")
    except SyntaxError as exc:
        raise fail("[campaign] hook", f"{file}: line {exc.lineno}: {exc.msg}") from None
    return Hook(file=file, function=function, source=source, sha256=sha256_text(source))


def resolve_runner(value: str) -> Any:
    """The function ``"module:function"`` names; LookupError (one line) if there is none."""
    import importlib

    module_name, _, function_name = value.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        if isinstance(exc, ModuleNotFoundError) and exc.name == module_name:
            raise LookupError(f"no module {module_name!r}") from None
        raise LookupError(f"module {module_name!r} fails to import: {exc}") from None
    except Exception as exc:  # the module exists but its import fails
        raise LookupError(f"module {module_name!r} fails to import: {exc}") from None
    if not hasattr(module, function_name):
        raise LookupError(f"module {module_name!r} has no function {function_name!r}")
    function = getattr(module, function_name)
    if not callable(function):
        raise LookupError(f"{value} is a {type(function).__name__}, not a function")
    return function


def _runner(value: object, fail: Any) -> str:
    if not isinstance(value, str) or value.count(":") != 1:
        raise fail("[campaign] runner", f'must be "MODULE:FUNCTION", got {value!r}')
    module_name, function_name = value.split(":")
    if not all(part.isidentifier() for part in module_name.split(".")):
        raise fail("[campaign] runner", f"{module_name!r} is not a Python module name")
    if not function_name.isidentifier():
        raise fail("[campaign] runner", f"{function_name!r} is not a Python function name")
    try:
        resolve_runner(value)
    except LookupError as exc:
        raise fail("[campaign] runner", str(exc)) from None
    return value


# ---------------------------------------------------------------------------------------
# Keys and values


def _field_bound(key: str) -> Any:
    """The :data:`sitl.scenario.FIELDS` bound of a sweepable numeric field, or None."""
    from sitl.scenario import FIELDS

    return FIELDS.get(key)


def key_kind(key: str) -> Literal["param", "field", "sonar", "sonar_key"] | None:
    """What a ``[set]``/``[sweep]`` key names, or None if nothing a campaign may set."""
    if "." not in key:
        from autopilot.parameters import ParameterError, default_store

        try:
            default_store().spec(key)
        except ParameterError:
            return None
        return "param"
    if key == "sonar":
        return "sonar"
    parts = key.split(".")
    if parts[0] == "sonar" and len(parts) == 2:
        return "sonar_key" if parts[1] in SONAR_KEYS else None
    if key in _OTHER_FIELDS:
        return "field"
    if key == "run.seed":
        return None
    if len(parts) == 2 and parts[0] in {"home", "vehicle", "sensors", "run", "battery"}:
        return "field" if _field_bound(key) is not None else None
    if len(parts) == 3 and parts[0] == "world" and parts[1] in {"generate", "hills", "slope"}:
        return "field" if _field_bound(key) is not None else None
    return None


def _check_key(key: str, fail: Any, table: str, runner: str | None) -> None:
    if key == "sonar":
        return
    if key.startswith(RUNNER_PREFIX):
        if runner is None:
            raise fail(
                f"{table} {key}", 'runner.* keys need a [campaign] runner = "module:function"'
            )
        if not key[len(RUNNER_PREFIX) :].isidentifier():
            raise fail(f"{table} {key}", "a runner key is runner.NAME, NAME a Python identifier")
        return
    if key_kind(key) is not None:
        return
    if key == "run.seed":
        raise fail(f"{table} {key}", "seeds are derived from [campaign] seed")
    if "." not in key:
        raise fail(f"{table} {key}", f"unknown parameter {key} (see docs/parameters.md)")
    raise fail(
        f"{table} {key}",
        "unknown scenario field (a campaign sets vehicle.*, sensors.*, run.*, battery.*, "
        "home.*, world.generate.*, world.hills.*, world.slope.*, sonar, sonar.*)",
    )


def _is_integer_key(key: str) -> bool:
    if key_kind(key) == "param":
        from autopilot.parameters import ParamType, default_store

        return default_store().spec(key).type != ParamType.REAL32
    if key == "sonar.count":
        return True
    bound = _field_bound(key)
    return bool(bound is not None and bound.integer)


def _check_value(key: str, value: Scalar, fail: Any, where: str) -> Scalar:
    """``value`` checked as far as ``key`` alone allows, in its canonical type."""
    kind = key_kind(key)
    if kind == "param":
        from autopilot.parameters import ParameterError, default_store

        try:
            return default_store().coerce(key, value)  # type: ignore[arg-type]
        except ParameterError as exc:
            raise fail(where, str(exc)) from None
    if kind == "sonar":
        if not isinstance(value, bool):
            raise fail(where, f"must be true (a ring, the [sonar] table) or false, got {value!r}")
        return value
    bound = _field_bound(key)
    if bound is None or isinstance(value, str | bool):
        return value  # the scenario loader checks it, per point
    if bound.integer:
        if isinstance(value, float) and value.is_integer():
            value = int(value)
        if not isinstance(value, int) or not bound.admits(value):
            raise fail(where, f"must be {bound.text()}, got {value!r}")
        return value
    if not bound.admits(float(value)):
        raise fail(where, f"must be {bound.text()}, got {value!r}")
    return float(value)


def _number(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _axis(key: str, value: object, fail: Any) -> Axis:
    where = f"[sweep] {key}"
    integer = _is_integer_key(key)
    if _is_scalar(value):
        value = [value]
    if isinstance(value, list):
        if not value:
            raise fail(where, "is an empty list")
        if not all(_is_scalar(v) for v in value):
            raise fail(where, "must be a list of numbers, strings or booleans")
        checked = tuple(_check_value(key, v, fail, where) for v in value)
        if len(set(map(canonical_json, checked))) != len(checked):
            raise fail(where, "lists a value twice")
        return Axis(key=key, kind="values", values=checked)
    if not isinstance(value, dict):
        raise fail(
            where, "must be a list, {min, max, count}, {random = [low, high]} or {choice = [...]}"
        )
    keys = set(value)
    if keys == {"min", "max", "count"}:
        low, high, count = value["min"], value["max"], value["count"]
        if not (_number(low) and _number(high)):
            raise fail(where, f"min and max must be numbers, got {low!r} and {high!r}")
        if low > high:
            raise fail(where, f"min {low} is greater than max {high}")
        if isinstance(count, bool) or not isinstance(count, int) or not 1 <= count <= MAX_POINTS:
            raise fail(where, f"count must be an integer in [1, {MAX_POINTS}], got {count!r}")
        if count > 1 and low == high:
            raise fail(where, f"min and max are equal: {count} copies of one value")
        if count == 1:
            raw = [float(low)]
        else:
            raw = [float(f"{low + (high - low) * i / (count - 1):.12g}") for i in range(count)]
        if integer and not all(v.is_integer() for v in raw):
            raise fail(where, f"{key} is an integer: the grid's steps must be whole numbers")
        values = tuple(_check_value(key, int(v) if integer else v, fail, where) for v in raw)
        return Axis(key=key, kind="values", values=values)
    if keys == {"random"}:
        pair = value["random"]
        if not (isinstance(pair, list) and len(pair) == 2 and all(_number(v) for v in pair)):
            raise fail(where, f"random must be [low, high], two numbers, got {pair!r}")
        low, high = pair
        if low > high:
            raise fail(where, f"random: low {low} is greater than high {high}")
        if integer and not (float(low).is_integer() and float(high).is_integer()):
            raise fail(where, f"{key} is an integer: random needs whole numbers, got {pair!r}")
        for end in (low, high):
            _check_value(key, int(end) if integer else end, fail, where)
        return Axis(key=key, kind="random", low=float(low), high=float(high), integer=integer)
    if keys == {"choice"}:
        options = value["choice"]
        if not isinstance(options, list) or not options or not all(_is_scalar(v) for v in options):
            raise fail(where, "choice must be a non-empty list of numbers, strings or booleans")
        checked = tuple(_check_value(key, v, fail, where) for v in options)
        return Axis(key=key, kind="choice", values=checked)
    raise fail(
        where,
        f"unknown form {sorted(keys)} (a list, {{min, max, count}}, {{random = [low, high]}} "
        "or {choice = [...]})",
    )


# ---------------------------------------------------------------------------------------
# Expansion


def _words(text: str) -> tuple[int, ...]:
    """A name as spawn-key entries (the first 128 bits of its SHA-256)."""
    digest = hashlib.sha256(text.encode("utf-8")).digest()
    return tuple(int.from_bytes(digest[i : i + 4], "little") for i in range(0, 16, 4))


def run_seed(campaign_seed: int, replicate: int) -> int:
    """The simulation seed of run ``replicate`` of any point: a ``[run] seed`` in [0, 2**32)."""
    import numpy as np

    sequence = np.random.SeedSequence(campaign_seed, spawn_key=(_SEED_TAG, replicate))
    return int(sequence.generate_state(1, dtype=np.uint32)[0])


def draw(axis: Axis, campaign_seed: int, replicate: int) -> Scalar:
    """The value ``axis`` takes in run ``replicate`` (its own stream: one per key)."""
    import numpy as np

    sequence = np.random.SeedSequence(
        campaign_seed, spawn_key=(_DRAW_TAG, replicate, *_words(axis.key))
    )
    rng = np.random.default_rng(sequence)
    if axis.kind == "choice":
        return axis.values[int(rng.integers(len(axis.values)))]
    if axis.integer:
        value: Scalar = int(rng.integers(int(axis.low), int(axis.high), endpoint=True))
    else:
        value = float(rng.uniform(axis.low, axis.high))
    return value


def points(campaign: Campaign) -> Iterator[dict[str, Scalar]]:
    """The sweep's points in file order (the last key varies fastest)."""
    grid = campaign.grid_axes
    for combo in itertools.product(*(a.values for a in grid)):
        yield {a.key: v for a, v in zip(grid, combo, strict=True)}


def _spec(
    campaign: Campaign,
    base: BaseScenario,
    point: Mapping[str, Scalar],
    draws: Mapping[str, Scalar],
    replicate: int,
    seed: int,
    data: Mapping[str, Any],
) -> dict[str, Any]:
    spec: dict[str, Any] = {
        "scenario": base.ref,
        "scenario_sha256": base.sha256,
        "set": dict(campaign.set_values),
        "point": dict(point),
        "draws": dict(draws),
        "replicate": replicate,
        "seed": seed,
        "wall_limit_s": wall_limit_s(campaign, data),
        "hook": None
        if campaign.hook is None
        else f"{campaign.hook.file}:{campaign.hook.function}@{campaign.hook.sha256}",
    }
    if campaign.runner is not None:
        # Only then: the lockstep campaigns' run ids stay what they were.
        spec["runner"] = campaign.runner
    return spec


def iter_runs(campaign: Campaign) -> Iterator[Run]:
    """Every run of the campaign, in order: scenario, point, replicate."""
    seeds = [run_seed(campaign.seed, i) for i in range(min(campaign.runs, 4096))]
    index = 0
    for base in campaign.scenarios:
        for point in points(campaign):
            for replicate in range(campaign.runs):
                seed = (
                    seeds[replicate]
                    if replicate < len(seeds)
                    else run_seed(campaign.seed, replicate)
                )
                draws = {a.key: draw(a, campaign.seed, replicate) for a in campaign.draw_axes}
                overrides = {**campaign.set_values, **point, **draws}
                data = scenario_data(base.data, overrides, seed)
                spec = _spec(campaign, base, point, draws, replicate, seed, data)
                yield Run(
                    index=index,
                    spec=spec,
                    run_id=sha256_text(canonical_json(spec)),
                    base=base,
                    overrides=overrides,
                    data=data,
                )
                index += 1


def scenario_data(
    base: Mapping[str, Any], overrides: Mapping[str, Scalar], seed: int
) -> dict[str, Any]:
    """The base scenario's TOML data with ``overrides`` applied and ``[run] seed`` set."""
    data: dict[str, Any] = copy.deepcopy(dict(base))
    for key, value in overrides.items():
        if key.startswith(RUNNER_PREFIX):
            continue  # the runner's own: in the specification, not the scenario
        if key == "sonar":
            if value:
                data.setdefault("sonar", {})
            else:
                data.pop("sonar", None)
            continue
        if "." not in key:
            data.setdefault("params", {})[key] = value
            continue
        parts = key.split(".")
        table = data.setdefault(parts[0], {})
        if len(parts) == 3:
            table = table.setdefault(parts[1], {})
        table[parts[-1]] = value
        if key == "vehicle.frame" and isinstance(value, str):
            other = set().union(*(keys for frame, keys in FRAME_ONLY.items() if frame != value))
            for dropped in other:
                table.pop(dropped, None)
    run = data.setdefault("run", {})
    if "WP_SPEED" in overrides:
        # [run] speed_mps is the scenario's way of setting WP_SPEED, and wins over
        # [params]: a campaign's WP_SPEED replaces it.
        run.pop("speed_mps", None)
    run["seed"] = seed
    return data


def wall_limit_s(campaign: Campaign, data: Mapping[str, Any]) -> float:
    """The wall-clock limit of a run: the campaign's, else its simulated time limit
    (at least real time), at least :data:`MIN_WALL_LIMIT_S`."""
    if campaign.wall_limit_s is not None:
        return campaign.wall_limit_s
    run = data.get("run", {})
    limit = run.get("time_limit_s", 600.0) if isinstance(run, dict) else 600.0
    return max(MIN_WALL_LIMIT_S, float(limit))


def _check_points(campaign: Campaign, fail: Any) -> tuple[str, ...]:
    """Every point's scenario through the scenario loader, draws at both ends; the
    warnings they give, each once."""
    from sitl.scenario import ScenarioError, blind_to_obstacles, parse_scenario

    warnings: dict[str, None] = {}

    draws = campaign.draw_axes
    ends: list[dict[str, Scalar]] = [{}]
    if draws:
        ends = [
            {a.key: (a.values[0] if a.kind == "choice" else _end(a, a.low)) for a in draws},
            {a.key: (a.values[-1] if a.kind == "choice" else _end(a, a.high)) for a in draws},
        ]
        # Every choice value once, with the others at their low end.
        for a in draws:
            if a.kind == "choice":
                ends.extend({**ends[0], a.key: v} for v in a.values[1:])
    for base in campaign.scenarios:
        for point in points(campaign):
            for end in ends:
                data = scenario_data(base.data, {**campaign.set_values, **point, **end}, 0)
                try:
                    scenario = parse_scenario(data, str(base.path), base.path.parent, base.path)
                except ScenarioError as exc:
                    shown = ", ".join(f"{k} = {v!r}" for k, v in {**point, **end}.items())
                    at = f" at {shown}" if shown else ""
                    raise fail(f"scenario {base.ref!r}{at}", str(exc)) from None
                warning = blind_to_obstacles(scenario)
                if warning is not None:
                    warnings[warning] = None
    return tuple(warnings)


def _end(axis: Axis, value: float) -> Scalar:
    return int(value) if axis.integer else value


def describe(campaign: Campaign) -> str:
    """One line: what the campaign runs."""
    grid = " × ".join(f"{len(a.values)} {a.key}" for a in campaign.grid_axes) or "1 point"
    drawn = (
        f", drawn per run: {', '.join(a.key for a in campaign.draw_axes)}"
        if campaign.draw_axes
        else ""
    )
    return (
        f"{campaign.name}: {len(campaign.scenarios)} scenario(s) × {grid} × {campaign.runs} "
        f"run(s) = {campaign.total_runs} runs{drawn}"
    )


__all__: Sequence[str] = (
    "Axis",
    "BaseScenario",
    "Campaign",
    "CampaignError",
    "Hook",
    "Run",
    "canonical_json",
    "iter_runs",
    "load_campaign",
    "parse_campaign",
    "run_seed",
    "scenario_data",
)
