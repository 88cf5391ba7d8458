"""The ``[sonar]`` table of a vehicle or scenario file: the ring's geometry.

Where the sonars sit and look (``count``/``layout``, ``mounts``, ``max_m``,
``cone_deg``; schema in ``docs/scenarios.md``) is the vehicle's and is read here, for
``rover run`` and the simulator alike. How the simulated sensors behave (noise, firing
slots, crosstalk, faults: :data:`SIMULATOR_KEYS`) is the simulator's, read by
``sitl.sonar.parse_sonar_table`` on top of this.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any

from autopilot.sonar_ring import (
    DEFAULT_MAX_M,
    HC_SR04_CONE_RAD,
    HC_SR04_MIN_M,
    SonarMount,
    SonarRing,
    default_ring,
)
from autopilot.vehicle_model import Ackermann, VehicleModel

#: The HC-SR04's rated maximum; a configured practical maximum may not exceed it.
SENSOR_MAX_M = 4.0
#: The keys that place the ring.
RING_KEYS = frozenset({"count", "layout", "mounts", "max_m", "cone_deg"})
#: The keys of the simulated sensors' behaviour (``sitl.sonar``).
SIMULATOR_KEYS = frozenset(
    {"noise_m", "crosstalk", "slot_ms", "group_separation_deg", "grazing_deg", "faults"}
)
MOUNT_KEYS = frozenset({"id", "forward_m", "right_m", "yaw_deg", "cone_deg", "max_m"})
LAYOUTS = ("front", "ring")


def forward_offset_m(model: VehicleModel) -> float:
    """How far the body's centre is ahead of the reference point (the rear axle of an
    Ackermann frame, the centre of a differential one)."""
    return 0.5 * model.wheelbase_m if isinstance(model, Ackermann) else 0.0


def check_keys(table: Mapping[str, Any], where: str, known: frozenset[str]) -> None:
    for key in table:
        if key not in known:
            raise ValueError(f"{where} {key}: unknown key (known: {', '.join(sorted(known))})")


def parse_ring_table(table: Mapping[str, Any], model: VehicleModel, where: str) -> SonarRing:
    """The ring a ``[sonar]`` table places on ``model`` (its other keys are not read).

    ``where`` prefixes every error (e.g. ``"park.toml: [sonar]"``); a ``ValueError``
    names the offending key. Without ``count`` or ``mounts`` the ring is
    :func:`~autopilot.sonar_ring.default_ring` of the vehicle's footprint.
    """
    max_m = table_number(
        table,
        "max_m",
        f"{where} max_m",
        DEFAULT_MAX_M,
        lambda v: HC_SR04_MIN_M < v <= SENSOR_MAX_M,
        f"in ({HC_SR04_MIN_M}, {SENSOR_MAX_M}]",
    )
    cone_deg = table_number(
        table,
        "cone_deg",
        f"{where} cone_deg",
        math.degrees(HC_SR04_CONE_RAD),
        lambda v: 0.0 < v < 180.0,
        "in (0, 180)",
    )
    offset = forward_offset_m(model)
    if "mounts" in table:
        if "count" in table or "layout" in table:
            raise ValueError(f"{where} mounts: give either mounts or count/layout, not both")
        return _mounts(table["mounts"], where, max_m, cone_deg)
    if "count" in table or "layout" in table:
        count = table.get("count", 7)
        if isinstance(count, bool) or not isinstance(count, int) or not 1 <= count <= 64:
            raise ValueError(f"{where} count: must be an integer 1...64, got {count!r}")
        layout = table.get("layout", "front")
        if layout not in LAYOUTS:
            raise ValueError(f"{where} layout: must be one of {', '.join(LAYOUTS)}, got {layout!r}")
        return layout_ring(
            model.length_m, model.width_m, offset, count, layout, max_m, math.radians(cone_deg)
        )
    ring = shifted(default_ring(model.length_m, model.width_m, max_m), offset)
    if "cone_deg" in table:
        ring = SonarRing(
            mounts=tuple(with_changes(m, cone_rad=math.radians(cone_deg)) for m in ring.mounts)
        )
    return ring


def layout_ring(
    length_m: float,
    width_m: float,
    offset_m: float,
    count: int,
    layout: str,
    max_m: float,
    cone_rad: float,
) -> SonarRing:
    """``count`` sonars on the edge of a ``length_m`` x ``width_m`` body whose centre is
    ``offset_m`` ahead of the reference point, looking outwards from that centre.

    ``front``: spread evenly from -90° to 90° (one sonar: straight ahead); ``ring``:
    every 360°/count from straight ahead. Ids 0... in order of bearing.
    """
    if layout == "front":
        yaws = [0.0] if count == 1 else [-90.0 + 180.0 * i / (count - 1) for i in range(count)]
    else:
        yaws = [math.remainder(360.0 * i / count, 360.0) for i in range(count)]
    hl, hw = 0.5 * length_m, 0.5 * width_m
    mounts = []
    for i, yaw_deg in enumerate(yaws):
        a = math.radians(yaw_deg)
        c, s = math.cos(a), math.sin(a)
        # Where the bearing from the centre leaves the rectangle.
        t = min(
            hl / abs(c) if abs(c) > 1e-12 else math.inf, hw / abs(s) if abs(s) > 1e-12 else math.inf
        )
        mounts.append(
            SonarMount(
                sensor_id=i,
                forward_m=offset_m + t * c,
                right_m=t * s,
                yaw_rad=a,
                cone_rad=cone_rad,
                max_m=max_m,
            )
        )
    return SonarRing(mounts=tuple(mounts))


def default_mounted_ring(model: VehicleModel, max_m: float = DEFAULT_MAX_M) -> SonarRing:
    """:func:`~autopilot.sonar_ring.default_ring` of the vehicle's footprint, about its
    reference point."""
    return shifted(default_ring(model.length_m, model.width_m, max_m), forward_offset_m(model))


def shifted(ring: SonarRing, offset_m: float) -> SonarRing:
    """``default_ring`` places sonars about the body's centre; mounts are about the
    reference point (the rear axle of an Ackermann frame)."""
    if offset_m == 0.0:
        return ring
    return SonarRing(
        mounts=tuple(with_changes(m, forward_m=m.forward_m + offset_m) for m in ring.mounts)
    )


def with_changes(m: SonarMount, **changes: float) -> SonarMount:
    values: dict[str, Any] = {
        "sensor_id": m.sensor_id,
        "forward_m": m.forward_m,
        "right_m": m.right_m,
        "yaw_rad": m.yaw_rad,
        "cone_rad": m.cone_rad,
        "min_m": m.min_m,
        "max_m": m.max_m,
    }
    values.update(changes)
    return SonarMount(**values)


def table_number(
    table: Mapping[str, Any],
    key: str,
    label: str,
    default: float,
    check: Callable[[float], bool],
    rule: str,
) -> float:
    """``table[key]`` checked (``default`` when absent); errors start with ``label``."""
    if key not in table:
        return default
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"{label}: must be a number, got {value!r}")
    if not math.isfinite(value) or not check(float(value)):
        raise ValueError(f"{label}: must be {rule}, got {value!r}")
    return float(value)


def table_entry(
    raw: object, where: str, keys: frozenset[str], required: frozenset[str]
) -> Mapping[str, Any]:
    """One inline table of a list, with only ``keys`` and all of ``required``."""
    if not isinstance(raw, Mapping):
        raise ValueError(f"{where}: must be a table, got {raw!r}")
    for key in raw:
        if key not in keys:
            raise ValueError(f"{where}.{key}: unknown key (known: {', '.join(sorted(keys))})")
    for key in sorted(required):
        if key not in raw:
            raise ValueError(f"{where}.{key}: is required")
    return raw


def _mounts(raw: object, where: str, max_m: float, cone_deg: float) -> SonarRing:
    if not isinstance(raw, list) or not raw:
        raise ValueError(f"{where} mounts: must be a non-empty list of tables")
    mounts = []
    for i, item in enumerate(raw):
        place = f"{where} mounts[{i}]"
        entry = table_entry(item, place, MOUNT_KEYS, frozenset({"forward_m", "right_m", "yaw_deg"}))
        sid = entry.get("id", i)
        if isinstance(sid, bool) or not isinstance(sid, int) or not 0 <= sid <= 255:
            raise ValueError(f"{place}.id: must be an integer 0...255, got {sid!r}")
        finite = (lambda v: True, "a finite number")
        fwd = table_number(entry, "forward_m", f"{place}.forward_m", 0.0, *finite)
        right = table_number(entry, "right_m", f"{place}.right_m", 0.0, *finite)
        yaw = table_number(
            entry,
            "yaw_deg",
            f"{place}.yaw_deg",
            0.0,
            lambda v: -360.0 <= v <= 360.0,
            "in [-360, 360]",
        )
        cone = table_number(
            entry,
            "cone_deg",
            f"{place}.cone_deg",
            cone_deg,
            lambda v: 0.0 < v < 180.0,
            "in (0, 180)",
        )
        mount_max = table_number(
            entry,
            "max_m",
            f"{place}.max_m",
            max_m,
            lambda v: HC_SR04_MIN_M < v <= SENSOR_MAX_M,
            f"in ({HC_SR04_MIN_M}, {SENSOR_MAX_M}]",
        )
        mounts.append(
            SonarMount(
                sensor_id=sid,
                forward_m=fwd,
                right_m=right,
                yaw_rad=math.radians(yaw),
                cone_rad=math.radians(cone),
                max_m=mount_max,
            )
        )
    try:
        return SonarRing(mounts=tuple(mounts))
    except ValueError as exc:
        raise ValueError(f"{where} mounts: {exc}") from None
