"""Every parameter the vehicle shares with ArduPilot Rover states ArduPilot's facts.

For each spec of the default store whose name ArduPilot Rover has, the type and default
must be what ArduPilot's SITL reports (``--defaults rover.parm,rover-skid.parm``; a
default may instead be the firmware's own, which those files change for the SITL), the
units ArduPilot's unit code, the range inside ArduPilot's (a narrower one is this
vehicle refusing values it cannot honour; a wider one would accept values ArduPilot
calls out of range), and the enumerated values among ArduPilot's values (or, for a
bitmask, sums of its bits). Descriptions stay the project's own words.

The facts come from ``tests/data/ardupilot_rover_defaults.json``, written from the SITL
binary and ArduPilot's parameter metadata by ``python -m bench.conformance.
ardupilot_defaults``, so this runs without the binary. Where the vehicle deliberately
differs, :data:`ALLOWED` says so with the reason; an entry that no longer differs fails
too, so the list stays true.
"""

from __future__ import annotations

import json
import math
from functools import cache
from pathlib import Path
from typing import Any

import pytest

from autopilot.parameters import RENAMED, ParamSpec, default_store

FIXTURE = Path(__file__).parent / "data" / "ardupilot_rover_defaults.json"

_TUNED = (
    "this vehicle's estimator is its own filter (not EKF3), tuned for its sensors over "
    "this range (python -m bench.estimation)"
)
_SIM_COMPASS = (
    "ArduPilot SITL's simulated compasses (device ids, offsets); the board's magnetometer "
    "reaches the estimator through no ArduPilot compass driver and has no offsets"
)
_RC_CAL = (
    "RC1-4 at 1000/2000: QGroundControl takes 1100/1900 for never calibrated and opens "
    "its setup view at every connection"
)
_SPEED = "0: CRUISE_SPEED (2 m/s, ArduPilot's firmware default), as ArduPilot reads a 0"

#: (name, aspect) → why the vehicle deliberately differs from ArduPilot there.
ALLOWED: dict[tuple[str, str], str] = {
    ("WP_SPEED", "default"): _SPEED,
    ("WP_PIVOT_ANGLE", "default"): (
        "off: the tracker turns through corners without stopping (its description, "
        "python -m bench.corners)"
    ),
    **{
        (name, "default"): _TUNED
        for name in (
            "EK3_POSNE_M_NSE",
            "EK3_VELNE_M_NSE",
            "EK3_YAW_M_NSE",
            "EK3_ACC_P_NSE",
            "EK3_GBIAS_P_NSE",
            "EK3_ABIAS_P_NSE",
        )
    },
    **{(name, "range"): _TUNED for name in ("EK3_ACC_P_NSE", "EK3_GBIAS_P_NSE", "EK3_ABIAS_P_NSE")},
    ("EK3_TAU_OUTPUT", "type"): "up to 5 s (500 cs), which needs INT16: " + _TUNED,
    ("EK3_TAU_OUTPUT", "default"): "1 s, so a position reset reaches the output smoothly: "
    + _TUNED,
    ("EK3_TAU_OUTPUT", "range"): _TUNED,
    ("GPS1_DELAY_MS", "range"): "the simulated receivers' latency goes up to 0.5 s",
    ("GPS1_DELAY_MS", "default"): (
        "ArduPilot's 0 means the GPS driver's own lag for its receiver type; here there is "
        "no driver to ask, so the default is a typical consumer receiver's 100 ms"
    ),
    ("COMPASS_DEC", "default"): (
        "with COMPASS_AUTODEC 1 the declination is computed at run time and not stored; "
        "ArduPilot's SITL stores the value it computed for its home"
    ),
    ("FENCE_MARGIN", "range"): "0 is a breach exactly at the fence line (a small yard)",
    ("AVOID_MARGIN", "default"): (
        "here the clearance beyond the body's half-width and bumper, not from its centre"
    ),
    ("AVOID_MARGIN", "range"): "here the clearance beyond the body's half-width and bumper",
    ("AVOID_BACKUP_SPD", "default"): "a small rover backing out of a tight spot",
    ("OA_TYPE", "default"): "avoidance on: the vehicle is built with a sonar ring",
    ("OA_DB_EXPIRE", "listed"): "ArduPilot lists OA_DB_* only with OA_TYPE set (0 in its SITL)",
    ("OA_DB_SIZE", "listed"): "ArduPilot lists OA_DB_* only with OA_TYPE set (0 in its SITL)",
    ("BATT_CAPACITY", "default"): "the simulated pack holds 5000 mAh",
    **{(f"RC{n}_{end}", "default"): _RC_CAL for n in (2, 4) for end in ("MIN", "MAX")},
    **{
        (f"COMPASS_{kind}{suffix}", "default"): _SIM_COMPASS
        for suffix in ("", "2", "3")
        for kind in ("DEV_ID",)
    },
    **{
        (f"COMPASS_OFS{suffix}_{axis}", "default"): _SIM_COMPASS
        for suffix in ("", "2", "3")
        for axis in "XYZ"
    },
    ("BATT_VOLT_PIN", "default"): "-1, no pin: the board measures the pack and reports it",
    ("BATT_CURR_PIN", "default"): "-1, no pin: the board measures the pack and reports it",
}


@cache
def fixture() -> dict[str, Any]:
    document: dict[str, Any] = json.loads(FIXTURE.read_text(encoding="utf-8"))
    return document


def group(name: str) -> str:
    return name.split("_")[0]


def shared_specs() -> list[ParamSpec]:
    metadata = fixture()["metadata"]
    return [spec for spec in default_store().specs if spec.name in metadata]


def _same(a: float, b: float) -> bool:
    return math.isclose(a, b, rel_tol=1e-6, abs_tol=1e-9)


def differences(spec: ParamSpec) -> dict[str, str]:
    """aspect → how ``spec`` differs from ArduPilot's facts for its name."""
    facts = fixture()["metadata"][spec.name]
    live = fixture()["params"].get(spec.name)
    found: dict[str, str] = {}
    units = facts.get("units", "")
    if spec.units != units:
        found["units"] = f"units {spec.units!r}, ArduPilot {units!r}"
    if live is None:
        found["listed"] = "not in ArduPilot SITL's parameter list"
    else:
        default, kind = live
        if spec.type.value != kind:
            found["type"] = f"type {spec.type.value}, ArduPilot {kind}"
        firmware = fixture()["firmware"].get(spec.name, default)
        if not (_same(spec.default, default) or _same(spec.default, firmware)):
            found["default"] = (
                f"default {spec.default:g}, ArduPilot {default:g} "
                f"(firmware {firmware:g}, its SITL's defaults files {default:g})"
            )
    if "range" in facts and not spec.fixed:
        low, high = facts["range"]
        if spec.min < low - 1e-9 or spec.max > high + 1e-9:
            found["range"] = (
                f"range {spec.min:g}..{spec.max:g} beyond ArduPilot's {low:g}..{high:g}"
            )
    if spec.values:
        ours = [v for v, _ in spec.values]
        if "values" in facts:
            extra = [v for v in ours if not any(_same(v, a) for a in facts["values"])]
            if extra:
                found["values"] = f"values {extra} not among ArduPilot's {facts['values']}"
        elif "bits" in facts:
            allowed = sum(1 << bit for bit in facts["bits"])
            extra = [v for v in ours if int(v) != v or int(v) & ~allowed]
            if extra:
                found["values"] = f"values {extra} not sums of ArduPilot's bits {facts['bits']}"
    return found


def test_fixture_covers_the_vehicles_groups() -> None:
    """Every spec's group is in the fixture, so a name missing there is not ArduPilot's."""
    groups = set(fixture()["groups"])
    uncovered = sorted(s.name for s in default_store().specs if group(s.name) not in groups)
    assert not uncovered, (
        f"{uncovered}: their groups are not in {FIXTURE.name}; regenerate it with "
        "python -m bench.conformance.ardupilot_defaults"
    )


def test_shared_parameters_state_ardupilots_facts() -> None:
    problems = [
        f"{spec.name}: {text}"
        for spec in shared_specs()
        for aspect, text in differences(spec).items()
        if (spec.name, aspect) not in ALLOWED
    ]
    assert not problems, "\n".join(problems)


def test_every_allowed_difference_is_real() -> None:
    specs = {spec.name: spec for spec in shared_specs()}
    stale = [
        f"{name} {aspect}"
        for name, aspect in ALLOWED
        if name not in specs or aspect not in differences(specs[name])
    ]
    assert not stale, f"allowed but no longer different (drop them): {stale}"


def test_renamed_parameters_use_the_new_names() -> None:
    names = {spec.name for spec in default_store().specs}
    for old, new in RENAMED.items():
        assert old not in names and new in names
        assert new in fixture()["params"], f"ArduPilot has no {new}"
        assert old not in fixture()["params"], f"ArduPilot still has {old}"


@pytest.mark.parametrize("name", ["WP_RADIUS", "FS_ACTION", "MODE1", "AVOID_ENABLE"])
def test_the_fixture_holds_ardupilots_facts(name: str) -> None:
    """The fixture is what the regeneration wrote (a truncated file would pass vacuously)."""
    assert name in fixture()["metadata"] and name in fixture()["params"]
    assert len(shared_specs()) > 100
