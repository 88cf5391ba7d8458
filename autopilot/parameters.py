"""Parameters: one declarative table per component, and a store that checks every set.

Theory of operation
-------------------
A :class:`ParamSpec` states a parameter once: name (ArduPilot's where the
meaning matches, at most 16 characters), type, default, units, range and
description. Components declare a tuple of specs; :class:`ParameterStore`
holds the values of a fixed list of specs (the list never changes after start,
as ground stations require) and refuses a value that is not a number, out of
range, or not representable in the parameter's type. Integer types are
rounded to their type on set, as ArduPilot does for C-cast encoded values.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from enum import StrEnum


class ParamType(StrEnum):
    INT8 = "INT8"
    INT16 = "INT16"
    INT32 = "INT32"
    REAL32 = "REAL32"


_INT_LIMITS = {
    ParamType.INT8: (-(2**7), 2**7 - 1),
    ParamType.INT16: (-(2**15), 2**15 - 1),
    ParamType.INT32: (-(2**31), 2**31 - 1),
}


@dataclass(frozen=True, slots=True, kw_only=True)
class ParamSpec:
    name: str
    type: ParamType
    default: float
    units: str
    min: float
    max: float
    description: str
    #: For enumerations: the allowed values and their meanings.
    values: tuple[tuple[float, str], ...] = ()

    def __post_init__(self) -> None:
        if not 0 < len(self.name) <= 16 or not self.name.isascii():
            raise ValueError(f"parameter name {self.name!r} must be 1-16 ASCII characters")
        if not self.min <= self.default <= self.max:
            raise ValueError(f"{self.name}: default {self.default} outside its range")
        if self.values and self.default not in {v for v, _ in self.values}:
            raise ValueError(f"{self.name}: default {self.default} is not one of its values")


class ParameterError(ValueError):
    """A set that was refused; the message says why (the value is left unchanged)."""


class ParameterStore:
    """The values of a fixed list of parameters, in declaration order."""

    def __init__(self, tables: Iterable[Iterable[ParamSpec]]) -> None:
        self._specs: dict[str, ParamSpec] = {}
        for table in tables:
            for spec in table:
                if spec.name in self._specs:
                    raise ValueError(f"parameter {spec.name} declared twice")
                self._specs[spec.name] = spec
        self._values = {name: float(spec.default) for name, spec in self._specs.items()}

    def __contains__(self, name: object) -> bool:
        return name in self._specs

    def __getitem__(self, name: str) -> float:
        return self._values[name]

    @property
    def specs(self) -> tuple[ParamSpec, ...]:
        return tuple(self._specs.values())

    def spec(self, name: str) -> ParamSpec:
        try:
            return self._specs[name]
        except KeyError:
            raise ParameterError(f"unknown parameter {name}") from None

    def coerce(self, name: str, value: float) -> float:
        """``value`` as ``name`` would store it, or :class:`ParameterError`."""
        spec = self.spec(name)
        if not isinstance(value, int | float) or isinstance(value, bool):
            raise ParameterError(f"{name}: {value!r} is not a number")
        if not math.isfinite(value):
            raise ParameterError(f"{name}: {value} is not a finite number")
        stored = float(value)
        if spec.type in _INT_LIMITS:
            stored = float(round(stored))
            low, high = _INT_LIMITS[spec.type]
            if not low <= stored <= high:
                raise ParameterError(f"{name}: {value} does not fit {spec.type}")
        if not spec.min <= stored <= spec.max:
            raise ParameterError(
                f"{name}: {value} out of range [{spec.min:g}, {spec.max:g}] {spec.units}".rstrip()
            )
        if spec.values and stored not in {v for v, _ in spec.values}:
            allowed = ", ".join(f"{v:g} ({meaning})" for v, meaning in spec.values)
            raise ParameterError(f"{name}: {value} is not one of {allowed}")
        return stored

    def set(self, name: str, value: float) -> float:
        """Store ``value`` (rounded to the type) and return what was stored."""
        stored = self.coerce(name, value)
        self._values[name] = stored
        return stored

    def update(self, values: Mapping[str, float]) -> None:
        """Set several at once: all are checked before any is stored."""
        checked = {name: self.coerce(name, value) for name, value in values.items()}
        self._values.update(checked)

    def as_dict(self) -> dict[str, float]:
        return dict(self._values)

    def reset_to_defaults(self) -> None:
        """Every parameter back to its declared default (PREFLIGHT_STORAGE's reset)."""
        self._values = {name: float(spec.default) for name, spec in self._specs.items()}


NAV_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec(
        name="WP_RADIUS",
        type=ParamType.REAL32,
        default=2.0,
        units="m",
        min=0.1,
        max=100.0,
        description="Distance from a waypoint at which it counts as reached.",
    ),
    ParamSpec(
        name="WP_SPEED",
        type=ParamType.REAL32,
        default=0.0,
        units="m/s",
        min=0.0,
        max=20.0,
        description="Speed in AUTO, RTL and GUIDED; 0 uses CRUISE_SPEED.",
    ),
    ParamSpec(
        name="CRUISE_SPEED",
        type=ParamType.REAL32,
        default=2.0,
        units="m/s",
        min=0.1,
        max=20.0,
        description="Target speed when WP_SPEED is 0.",
    ),
    ParamSpec(
        name="MIS_RESTART",
        type=ParamType.INT8,
        default=0,
        units="",
        min=0,
        max=1,
        description=(
            "Where AUTO starts a mission it has run before: at the item it was on when it "
            "left AUTO, or from the first item. A completed or new mission always starts "
            "from the first item; an item chosen with MISSION_SET_CURRENT is always used."
        ),
        values=((0, "resume"), (1, "restart")),
    ),
)

TRACKER_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec(
        name="TRK_LOOKAHEAD",
        type=ParamType.REAL32,
        default=0.3,
        units="m",
        min=0.01,
        max=5.0,
        description="h: distance of the controlled look-ahead point ahead of the vehicle.",
    ),
    ParamSpec(
        name="TRK_GAIN",
        type=ParamType.REAL32,
        default=2.0,
        units="1/s",
        min=0.05,
        max=20.0,
        description="K: convergence rate of the look-ahead point onto the reference.",
    ),
    ParamSpec(
        name="TRK_ACCEL",
        type=ParamType.REAL32,
        default=1.0,
        units="m/s/s",
        min=0.05,
        max=10.0,
        description="Acceleration and braking limit of the moving reference.",
    ),
    ParamSpec(
        name="TRK_TURN_SPEED",
        type=ParamType.REAL32,
        default=0.5,
        units="m/s",
        min=0.05,
        max=5.0,
        description="Ackermann: least speed kept while turning at full lock.",
    ),
    ParamSpec(
        name="TRK_REVERSE",
        type=ParamType.INT8,
        default=1,
        units="",
        min=0,
        max=1,
        description="Ackermann: 1 allows backing up to reach a point inside the turning circle.",
    ),
)


def _real(name: str, default: float, units: str, low: float, high: float, text: str) -> ParamSpec:
    return ParamSpec(
        name=name,
        type=ParamType.REAL32,
        default=default,
        units=units,
        min=low,
        max=high,
        description=text,
    )


ESTIMATOR_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec(
        name="AHRS_EKF_TYPE",
        type=ParamType.INT8,
        default=3,
        units="",
        min=0,
        max=3,
        description="Pose estimator the vehicle steers on.",
        values=((0, "complementary filter"), (3, "EKF")),
    ),
    _real("EK3_POSNE_M_NSE", 0.7, "m", 0.1, 10.0, "GPS horizontal position noise (1 sigma)."),
    _real("EK3_VELNE_M_NSE", 0.3, "m/s", 0.05, 5.0, "GPS horizontal velocity noise (1 sigma)."),
    _real("EK3_YAW_M_NSE", 0.05, "rad", 0.01, 1.0, "Compass heading noise (1 sigma)."),
    _real("EK3_WENC_VERR", 0.1, "m/s", 0.01, 1.0, "Wheel encoder speed noise (1 sigma)."),
    _real("EK3_GYRO_P_NSE", 0.01, "rad/s", 0.0001, 0.1, "Gyro noise in the prediction."),
    _real("EK3_ACC_P_NSE", 0.5, "m/s/s", 0.01, 5.0, "Forward acceleration process noise."),
    _real("EK3_GBIAS_P_NSE", 0.0005, "rad/s/s", 0.0, 0.01, "Gyro bias random walk."),
    ParamSpec(
        name="EK3_POS_I_GATE",
        type=ParamType.INT16,
        default=500,
        units="",
        min=100,
        max=1000,
        description="GPS position innovation gate in hundredths of a standard deviation.",
    ),
    ParamSpec(
        name="EK3_VEL_I_GATE",
        type=ParamType.INT16,
        default=500,
        units="",
        min=100,
        max=1000,
        description="Velocity (GPS, wheel) innovation gate in hundredths of a standard deviation.",
    ),
    ParamSpec(
        name="EK3_YAW_I_GATE",
        type=ParamType.INT16,
        default=300,
        units="",
        min=100,
        max=1000,
        description="Compass heading innovation gate in hundredths of a standard deviation.",
    ),
    ParamSpec(
        name="EK3_TAU_OUTPUT",
        type=ParamType.INT16,
        default=100,
        units="cs",
        min=0,
        max=500,
        description="Time constant with which position corrections reach the output (0: at once).",
    ),
    ParamSpec(
        name="EK3_SRC1_YAW",
        type=ParamType.INT8,
        default=1,
        units="",
        min=1,
        max=2,
        description="Heading source: compass, or GPS course (aligned once moving).",
        values=((1, "compass"), (2, "GPS course")),
    ),
    ParamSpec(
        name="GPS_DELAY_MS",
        type=ParamType.INT16,
        default=100,
        units="ms",
        min=0,
        max=500,
        description="How old a GPS solution is when it arrives.",
    ),
    _real(
        "FS_DR_TIMEOUT",
        15.0,
        "s",
        1.0,
        300.0,
        "Dead reckoning without GPS for this long stops the vehicle (HOLD).",
    ),
    ParamSpec(
        name="SEED_HDG_KF",
        type=ParamType.INT8,
        default=0,
        units="",
        min=0,
        max=1,
        description="With AHRS_EKF_TYPE 0: heading from the seed's angle/bias Kalman filter.",
        values=((0, "compass blend"), (1, "angle/bias Kalman filter")),
    ),
    _real("SEED_Q_ANGLE", 0.001, "deg*deg/s", 0.0, 10.0, "Seed filter: angle process noise."),
    _real("SEED_Q_BIAS", 0.0001, "deg*deg/s^3", 0.0, 10.0, "Seed filter: bias process noise."),
    _real("SEED_R_MEASURE", 0.11, "deg*deg", 1e-6, 1000.0, "Seed filter: compass noise."),
)

#: Failsafes, with ArduPilot Rover's names and values (there is no SmartRTL mode here).
FAILSAFE_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec(
        name="FS_ACTION",
        type=ParamType.INT8,
        default=2,
        units="",
        min=0,
        max=4,
        description=(
            "What a GCS failsafe does. RTL falls back to HOLD without a position "
            "estimate; there is no SmartRTL, so 3 acts as RTL and 4 as HOLD."
        ),
        values=(
            (0, "nothing"),
            (1, "RTL"),
            (2, "HOLD"),
            (3, "SmartRTL or RTL (acts as RTL)"),
            (4, "SmartRTL or HOLD (acts as HOLD)"),
        ),
    ),
    ParamSpec(
        name="FS_GCS_ENABLE",
        type=ParamType.INT8,
        default=0,
        units="",
        min=0,
        max=2,
        description=(
            "GCS failsafe: while armed, FS_ACTION once no heartbeat has come from "
            "SYSID_MYGCS for FS_GCS_TIMEOUT (never before the first one)."
        ),
        values=((0, "disabled"), (1, "enabled"), (2, "enabled, but continue in AUTO")),
    ),
    _real("FS_GCS_TIMEOUT", 5.0, "s", 2.0, 120.0, "Heartbeat silence that is a GCS failsafe."),
    ParamSpec(
        name="SYSID_MYGCS",
        type=ParamType.INT16,
        default=255,
        units="",
        min=1,
        max=255,
        description="System id of the ground station whose heartbeats the GCS failsafe watches.",
    ),
    _real(
        "FS_BOARD_TIMEOUT",
        1.0,
        "s",
        0.1,
        10.0,
        "No sensor sample from the board for this long is a failsafe: HOLD while armed.",
    ),
    _real(
        "GUID_TIMEOUT",
        1.0,
        "s",
        0.1,
        10.0,
        "A streamed GUIDED position or velocity not refreshed for this long stops the vehicle.",
    ),
)

FENCE_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec(
        name="FENCE_ENABLE",
        type=ParamType.INT8,
        default=0,
        units="",
        min=0,
        max=1,
        description="Check the uploaded fence: a breach while armed takes FENCE_ACTION.",
        values=((0, "disabled"), (1, "enabled")),
    ),
    ParamSpec(
        name="FENCE_ACTION",
        type=ParamType.INT8,
        default=1,
        units="",
        min=0,
        max=4,
        description=(
            "What a fence breach does (arming is refused outside the fence whatever it is). "
            "There is no SmartRTL, so 3 acts as 1 and 4 as 2."
        ),
        values=(
            (0, "report only"),
            (1, "RTL or HOLD"),
            (2, "HOLD"),
            (3, "SmartRTL or RTL or HOLD (acts as RTL or HOLD)"),
            (4, "SmartRTL or HOLD (acts as HOLD)"),
        ),
    ),
    _real(
        "FENCE_MARGIN",
        2.0,
        "m",
        0.0,
        10.0,
        "Coming this close to leaving an inclusion zone or entering an exclusion zone is a breach.",
    ),
)

#: Every table with the title of its section in the parameter reference.
SECTIONS: tuple[tuple[str, tuple[ParamSpec, ...]], ...] = (
    ("Navigation", NAV_PARAMS),
    ("Tracker", TRACKER_PARAMS),
    ("Estimation", ESTIMATOR_PARAMS),
    ("Failsafes", FAILSAFE_PARAMS),
    ("Fence", FENCE_PARAMS),
)
ALL_TABLES: tuple[tuple[ParamSpec, ...], ...] = tuple(table for _, table in SECTIONS)


def default_store() -> ParameterStore:
    return ParameterStore(ALL_TABLES)
