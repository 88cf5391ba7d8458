"""Every declared parameter is read somewhere, and every name used with a store is declared.

A static scan of the source (``ast``) finds the names a parameter store is read with:
``params["WP_RADIUS"]``, ``self.params[...]``, ``store[...]`` in a ``from_params``, or a
local name bound to such constants first (``param = "A" if x else "B"``;
``store[param]``). Sets, checks and updates with a constant name are uses too: a name
used any of these ways must be declared. A declared parameter nobody reads must be one
that exists for ground stations only, listed below with the reason it exists. And
every parameter a configuration's ``from_params`` reads changes what it builds.
"""

from __future__ import annotations

import ast
import functools
import importlib
import inspect
import re
import textwrap
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from autopilot.avoidance import AvoidanceConfig
from autopilot.ekf import EkfConfig
from autopilot.executor import ExecutorConfig
from autopilot.geodesy import GeoPoint, LocalFrame
from autopilot.param_tables import ALL_TABLES
from autopilot.parameters import RENAMED, ParameterStore, ParamSpec, ParamType, default_store
from autopilot.pose import ComplementaryConfig
from autopilot.seed_kalman import AngleBiasConfig
from autopilot.tracker import TrackerConfig

ROOT = Path(__file__).resolve().parent.parent
#: The vehicle and the tools that ship with it: a read here makes a parameter used.
PRODUCT = ("autopilot", "mavlink_bridge", "sitl", "rover", "campaign", "webstation")
#: Benchmarks: the names they use must be declared, but their reads use nothing.
TOOLS = ("bench",)

#: Expressions that are a parameter store (or a mapping of parameter values): a plain
#: name, an attribute, or a call that returns one.
STORE_NAMES = frozenset({"params", "p", "store", "parameters"})
STORE_ATTRIBUTES = frozenset({"params", "parameters"})
STORE_FACTORIES = frozenset({"default_store", "scenario_params"})
#: Store methods whose first argument is a parameter name.
NAMED_METHODS = frozenset({"coerce", "set", "spec"})
PARAM_NAME = re.compile(r"[A-Z][A-Z0-9_]{0,15}")

_NO_RC = "there is no RC receiver"
_FIXED = "fixed at the only value true of this vehicle"

#: Declared for ground stations only and read by nothing here, with the reason each
#: exists. The test checks this is exactly the set of declared names nothing reads.
GROUND_STATION_ONLY: dict[str, str] = {
    "ARMING_CHECK": f"QGroundControl's Safety page; {_FIXED}: all arming checks always run",
    "FS_CRASH_CHECK": f"QGroundControl's Safety page; {_FIXED}: no crash detection",
    **dict.fromkeys(("FS_THR_ENABLE", "FS_THR_VALUE"), f"QGroundControl's Safety page; {_NO_RC}"),
    **dict.fromkeys(
        (
            "MODE_CH",
            *(f"MODE{n}" for n in range(1, 7)),
            *(f"RC{n}_OPTION" for n in range(6, 17)),
        ),
        f"QGroundControl's Flight Modes page; {_NO_RC}",
    ),
    **dict.fromkeys(
        (
            *(f"RCMAP_{axis}" for axis in ("ROLL", "PITCH", "THROTTLE", "YAW")),
            *(f"RC{n}_{field}" for n in range(1, 5) for field in ("MIN", "TRIM", "MAX")),
            *(f"RC{n}_REVERSED" for n in range(1, 5)),
        ),
        f"QGroundControl's Radio page; {_NO_RC}",
    ),
    **dict.fromkeys(
        (
            *(
                f"COMPASS_{field}"
                for n in ("", "2", "3")
                for field in (f"DEV_ID{n}", f"USE{n}", *(f"OFS{n}_{axis}" for axis in "XYZ"))
            ),
            *(f"INS_ACCOFFS_{axis}" for axis in "XYZ"),
        ),
        "QGroundControl's Sensors page, which takes unset ones for an uncalibrated sensor; "
        "the board's samples reach the estimator through no ArduPilot driver or offsets",
    ),
    **dict.fromkeys(
        ("BATT_VOLT_PIN", "BATT_CURR_PIN", "BATT_VOLT_MULT", "BATT_AMP_PERVLT", "BATT_AMP_OFFSET"),
        "QGroundControl's Power page; the board scales its own readings",
    ),
    "BATT_MONITOR": f"QGroundControl's Power page; {_FIXED}: the board measures the pack",
    "FRAME_CLASS": f"QGroundControl's Frame page; {_FIXED}: a rover",
    "FRAME_TYPE": f"QGroundControl's Frame page; {_FIXED}: not omni (the model sets the frame)",
}


@dataclass(frozen=True, slots=True)
class Use:
    name: str
    where: str
    read: bool


def _is_store(node: ast.expr) -> bool:
    if isinstance(node, ast.Name):
        return node.id in STORE_NAMES
    if isinstance(node, ast.Attribute):
        return node.attr in STORE_ATTRIBUTES
    if isinstance(node, ast.Call):
        func = node.func
        called = func.id if isinstance(func, ast.Name) else getattr(func, "attr", None)
        return called in STORE_FACTORIES
    return False


def _strings(node: ast.expr | None) -> list[str]:
    """The constant strings ``node`` evaluates to, whichever branch: "A", "A" if c else
    "B", ("A", "B") (a loop's iterable)."""
    if isinstance(node, ast.Constant) and isinstance(node.value, str):
        return [node.value]
    if isinstance(node, ast.IfExp):
        return _strings(node.body) + _strings(node.orelse)
    if isinstance(node, ast.Tuple | ast.List | ast.Set):
        return [s for element in node.elts for s in _strings(element)]
    return []


def _bindings(scope: ast.AST) -> dict[str, list[str]]:
    """Local names bound in ``scope`` to constant strings (assignments, for loops)."""
    bound: dict[str, list[str]] = {}
    for node in _walk_scope(scope, scope):
        if isinstance(node, ast.Assign):
            targets, value = node.targets, node.value
        elif isinstance(node, ast.AnnAssign) and node.value is not None:
            targets, value = [node.target], node.value
        elif isinstance(node, ast.For):
            targets, value = [node.target], node.iter
        else:
            continue
        for target in targets:
            if isinstance(target, ast.Name) and (names := _strings(value)):
                bound.setdefault(target.id, []).extend(names)
    return bound


def _key_names(key: ast.expr, bound: dict[str, list[str]]) -> list[str]:
    if isinstance(key, ast.Name):
        return bound.get(key.id, [])
    return _strings(key)


def scan(source: str | ast.Module, where: str) -> Iterator[Use]:
    """Every parameter name ``source`` reads from a store or uses with one."""
    tree = ast.parse(source) if isinstance(source, str) else source
    scopes: list[ast.AST] = [tree]
    scopes += [n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef)]
    for scope in scopes:
        bound = _bindings(scope)
        for node in _walk_scope(scope, scope):
            line = f"{where}:{getattr(node, 'lineno', 0)}"
            if isinstance(node, ast.Subscript) and _is_store(node.value):
                read = isinstance(node.ctx, ast.Load)
                for name in _key_names(node.slice, bound):
                    yield Use(name, line, read)
            elif (
                isinstance(node, ast.Call)
                and isinstance(node.func, ast.Attribute)
                and _is_store(node.func.value)
            ):
                method = node.func.attr
                if method in NAMED_METHODS and node.args:
                    for name in _key_names(node.args[0], bound):
                        yield Use(name, line, False)
                elif method == "update":
                    keys = [k.arg for k in node.keywords if k.arg is not None]
                    for arg in node.args:
                        if isinstance(arg, ast.Dict):
                            keys += [s for k in arg.keys if k is not None for s in _strings(k)]
                    for name in keys:
                        yield Use(name, line, False)


def _walk_scope(node: ast.AST, scope: ast.AST) -> Iterator[ast.AST]:
    """``ast.walk`` of ``node`` that does not enter the functions in ``scope`` (each
    function is scanned on its own, with its own bindings)."""
    yield node
    for child in ast.iter_child_nodes(node):
        if child is not scope and isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef):
            continue
        yield from _walk_scope(child, scope)


@functools.cache
def _sources(package: str) -> tuple[tuple[str, ast.Module], ...]:
    """Each Python file of ``package``: its path from the root and its tree."""
    paths = sorted((ROOT / package).rglob("*.py"))
    return tuple(
        (path.relative_to(ROOT).as_posix(), ast.parse(path.read_text(encoding="utf-8")))
        for path in paths
    )


def scan_packages(packages: Iterable[str]) -> list[Use]:
    uses: list[Use] = []
    for package in packages:
        for where, tree in _sources(package):
            uses += scan(tree, where)
    return [use for use in uses if PARAM_NAME.fullmatch(use.name)]


def unread(declared: Iterable[str], uses: Iterable[Use]) -> set[str]:
    """Declared names no use reads."""
    return set(declared) - {use.name for use in uses if use.read}


def undeclared(declared: Iterable[str], uses: Iterable[Use]) -> dict[str, list[str]]:
    """Used names that are not declared, with where each is used."""
    known = set(declared)
    found: dict[str, list[str]] = {}
    for use in uses:
        if use.name not in known:
            found.setdefault(use.name, []).append(use.where)
    return found


DECLARED = tuple(spec.name for table in ALL_TABLES for spec in table)


@pytest.fixture(scope="module")
def product_uses() -> list[Use]:
    return scan_packages(PRODUCT)


def test_every_declared_parameter_is_read_or_exists_for_ground_stations_only(
    product_uses: list[Use],
) -> None:
    nobody_reads = unread(DECLARED, product_uses)
    assert sorted(nobody_reads - GROUND_STATION_ONLY.keys()) == [], "declared, never read"
    assert sorted(GROUND_STATION_ONLY.keys() - nobody_reads) == [], "read: not GCS-only"
    assert set(GROUND_STATION_ONLY) <= set(DECLARED)


def test_every_name_read_from_or_set_in_a_store_is_declared(product_uses: list[Use]) -> None:
    uses = product_uses + scan_packages(TOOLS)
    assert undeclared(DECLARED, uses) == {}
    # The scan sees the reads it must: each table's readers, and the vehicle's failsafes
    # (a name chosen by a conditional expression, then read).
    read = {use.name for use in product_uses if use.read}
    assert {"TRK_GAIN", "WP_RADIUS", "MAV_SYSID", "BATT_FS_CRT_ACT", "BATT_FS_LOW_ACT"} <= read


def test_no_parameter_is_read_through_an_expression_the_scan_does_not_know() -> None:
    # A read through another name (``cfg["WP_RADIUS"]``) would be invisible to the
    # scan, and so would an undeclared name read the same way: name the store as the
    # rest of the code does, or add the name to STORE_NAMES.
    declared = set(DECLARED)
    unknown = []
    for package in PRODUCT + TOOLS:
        for where, tree in _sources(package):
            for node in ast.walk(tree):
                if (
                    isinstance(node, ast.Subscript)
                    and isinstance(node.ctx, ast.Load)
                    and set(_strings(node.slice)) & declared
                    and not _is_store(node.value)
                ):
                    unknown.append(f"{where}:{node.lineno} {ast.unparse(node)}")
    assert unknown == []


def test_each_table_is_declared_beside_a_module_that_reads_it(product_uses: list[Use]) -> None:
    tables = _tables()
    # Every parameter of the store is in exactly one table declared in a module.
    in_store = [id(spec) for table in ALL_TABLES for spec in table]
    in_modules = [id(spec) for table in tables.values() for spec in table]
    assert sorted(in_store) == sorted(in_modules), "a parameter outside a module's table"
    for (path, variable), table in tables.items():
        if variable == "GCS_COMPAT_PARAMS":
            continue
        names = {spec.name for spec in table}
        here = {use.name for use in product_uses if use.read and use.where.startswith(path + ":")}
        assert names & here, f"{variable} in {path} is read by nothing there"


def _tables() -> dict[tuple[str, str], tuple[ParamSpec, ...]]:
    """Every ``*_PARAMS`` table a module of ``autopilot`` declares, by (module, name)."""
    tables: dict[tuple[str, str], tuple[ParamSpec, ...]] = {}
    for path in sorted((ROOT / "autopilot").rglob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        module = None
        for node in tree.body:
            target = node.target if isinstance(node, ast.AnnAssign) else None
            if not (isinstance(target, ast.Name) and target.id.endswith("_PARAMS")):
                continue
            dotted = ".".join(path.relative_to(ROOT).with_suffix("").parts)
            module = module or importlib.import_module(dotted)
            tables[(path.relative_to(ROOT).as_posix(), target.id)] = getattr(module, target.id)
    return tables


def test_renamed_names_are_retired_and_point_at_declared_ones() -> None:
    assert not set(RENAMED) & set(DECLARED)
    assert set(RENAMED.values()) <= set(DECLARED)


SAMPLE = """
def f(self, ctx, env, msg, p, store):
    a = self.params["A_READ"] + ctx.params["B_READ"] + p["C_READ"] + store["D_READ"]
    env["NOT_A_STORE"], msg["HEARTBEAT"], p["lowercase"], p[0]
    params["E_WRITTEN"] = 1.0
    default_store().coerce("F_CHECKED", 1.0)
    self.params.set("G_SET", 2.0)
    store.update({"H_UPDATED": 1.0}, I_UPDATED=2.0)
    chosen = "J_READ" if a else "K_READ"
    for name in ("L_READ", "M_READ"):
        store[name]
    return self.params[chosen], scenario_params(s)["N_READ"]


def g(store):
    return store[chosen]  # another function's name: not bound here
"""


def test_the_scan_finds_each_way_a_store_is_used() -> None:
    uses = [u for u in scan(SAMPLE, "sample") if PARAM_NAME.fullmatch(u.name)]
    reads = sorted(u.name for u in uses if u.read)
    others = sorted(u.name for u in uses if not u.read)
    assert reads == [f"{letter}_READ" for letter in "ABCDJKLMN"]  # each once
    assert others == ["E_WRITTEN", "F_CHECKED", "G_SET", "H_UPDATED", "I_UPDATED"]


def test_an_unread_spec_or_an_undeclared_name_is_reported(product_uses: list[Use]) -> None:
    # The checks the two tests above assert empty, on a table with one spec more and a
    # source that reads one name more.
    extra = [*DECLARED, "NEW_UNREAD"]
    assert unread(extra, product_uses) - GROUND_STATION_ONLY.keys() == {"NEW_UNREAD"}
    stray = product_uses + list(scan('x = vehicle.params["TRK_GIAN"]', "typo.py"))
    assert undeclared(DECLARED, stray) == {"TRK_GIAN": ["typo.py:1"]}


FRAME = LocalFrame(GeoPoint(lat_deg=40.9, lon_deg=-76.9, alt_m=140.0))
#: Each configuration and its one builder from a store.
FROM_PARAMS: dict[type[Any], Callable[[ParameterStore], Any]] = {
    TrackerConfig: TrackerConfig.from_params,
    AvoidanceConfig: AvoidanceConfig.from_params,
    ExecutorConfig: lambda store: ExecutorConfig.from_params(store, speed_max_mps=5.0),
    EkfConfig: lambda store: EkfConfig.from_params(store, FRAME, 2026.5),
    ComplementaryConfig: lambda store: ComplementaryConfig.from_params(store, FRAME, 2026.5),
    AngleBiasConfig: AngleBiasConfig.from_params,
}
#: Settings under which a parameter read only under a condition counts.
ENABLED = {"FENCE_ENABLE": 1.0, "COMPASS_AUTODEC": 0.0, "SEED_HDG_KF": 1.0}


def _another_value(spec: ParamSpec) -> float:
    """A valid value of ``spec`` other than its default."""
    if spec.values:
        return next(v for v, _ in spec.values if v != spec.default)
    if spec.type != ParamType.REAL32:
        return spec.default + 1 if spec.default + 1 <= spec.max else spec.default - 1
    return (spec.default + spec.max) / 2.0


@pytest.mark.parametrize("config", FROM_PARAMS, ids=lambda config: config.__name__)
def test_every_parameter_a_from_params_reads_changes_what_it_builds(config: type[Any]) -> None:
    source = textwrap.dedent(inspect.getsource(config.from_params))
    names = sorted({use.name for use in scan(source, config.__name__) if use.read})
    assert names, f"{config.__name__}.from_params reads no parameter"
    build = FROM_PARAMS[config]
    for name in names:
        changed = False
        for settings in ({}, ENABLED):
            store = default_store()
            store.update(settings)
            before = build(store)
            store.set(name, _another_value(store.spec(name)))
            changed = changed or build(store) != before
        assert changed, f"{config.__name__}.from_params reads {name}, builds the same without"
