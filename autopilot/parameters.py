"""Parameters: one declarative table per component, and a store that checks every set.

A :class:`ParamSpec` states a parameter once; :class:`ParameterStore` holds the values of
a fixed list of specs and refuses, with :class:`ParameterError`, a value it cannot take.
:data:`GCS_COMPAT_PARAMS` are the ArduPilot Rover parameters ground stations expect.
What a set may be refused for, and fixed parameters, are in docs/architecture.md
(parameters and the store); the list is docs/parameters.md.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from enum import StrEnum

from autopilot.vehicle_model import FrameKind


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
    #: Why this vehicle cannot take another value than the default (empty: settable), in
    #: a few words: the refusal says "NAME is fixed: <reason>" in one STATUSTEXT.
    fixed: str = ""

    def __post_init__(self) -> None:
        if not 0 < len(self.name) <= 16 or not self.name.isascii():
            raise ValueError(f"parameter name {self.name!r} must be 1-16 ASCII characters")
        if not self.min <= self.default <= self.max:
            raise ValueError(f"{self.name}: default {self.default} outside its range")
        if self.values and self.default not in {v for v, _ in self.values}:
            raise ValueError(f"{self.name}: default {self.default} is not one of its values")
        if self.fixed and not self.min == self.default == self.max:
            raise ValueError(f"{self.name}: a fixed parameter's range is its default")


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
        #: Goes up at every change of any value: whoever keeps values read from the store
        #: (to spare a look-up by name every cycle) reads them again when it moves.
        self.version = 0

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
            # Refused, not rounded: 0.5 silently becoming 0 (ArduPilot truncates so) is
            # a change nobody asked for; ground stations send integer types exactly.
            if not stored.is_integer():
                raise ParameterError(f"{name}: {value:g} is not an integer")
            low, high = _INT_LIMITS[spec.type]
            if not low <= stored <= high:
                raise ParameterError(f"{name}: {value} does not fit {spec.type}")
        if spec.fixed and stored != spec.default:
            raise ParameterError(f"{name} is fixed: {spec.fixed}")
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
        self.version += 1
        return stored

    def update(self, values: Mapping[str, float]) -> None:
        """Set several at once: all are checked before any is stored."""
        checked = {name: self.coerce(name, value) for name, value in values.items()}
        self._values.update(checked)
        self.version += 1

    def as_dict(self) -> dict[str, float]:
        return dict(self._values)

    def reset_to_defaults(self) -> None:
        """Every parameter back to its declared default (PREFLIGHT_STORAGE's reset)."""
        self._values = {name: float(spec.default) for name, spec in self._specs.items()}
        self.version += 1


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
    ParamSpec(
        name="WP_PIVOT_ANGLE",
        type=ParamType.INT16,
        default=0,
        units="deg",
        min=0,
        max=360,
        description=(
            "Differential frame: pivot when the difference between the vehicle's heading and "
            "its target heading is more than this many degrees; 0 disables pivot turns, which "
            "need more than 5. As in ArduPilot it stops on a waypoint whose turn exceeds it, "
            "turns in place and then drives on. Off by default (ArduPilot's default is 60): "
            "the tracker turns through every corner within TRK_CORNER_ERR of the legs "
            "without stopping, and stopping at 60 took 1.2-1.3 times as long on routes of "
            "right angles and hairpins (python -m bench.corners)."
        ),
    ),
    ParamSpec(
        name="WP_PIVOT_RATE",
        type=ParamType.INT16,
        default=60,
        units="deg/s",
        min=0,
        max=360,
        description="Turn rate during pivot turns (0: the frame's own limit).",
    ),
    ParamSpec(
        name="WP_PIVOT_DELAY",
        type=ParamType.REAL32,
        default=0.0,
        units="s",
        min=0.0,
        max=60.0,
        description=(
            "Vehicle waits this many seconds after completing a pivot turn before proceeding."
        ),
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
    ParamSpec(
        name="TRK_CORNER_ERR",
        type=ParamType.REAL32,
        default=0.1,
        units="m",
        min=0.01,
        max=5.0,
        description=(
            "How far the path through a pass-through corner may leave the legs: the turn "
            "starts early enough for it, at the speed the frame can turn that tightly. A "
            "frame that cannot (an Ackermann hairpin) keeps as close as its radius allows."
        ),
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
    _real(
        "EK3_YAW_M_NSE",
        0.1,
        "rad",
        0.05,
        1.0,
        "Compass heading noise (1 sigma) after the deviation the EKF learns.",
    ),
    _real("EK3_WENC_VERR", 0.1, "m/s", 0.01, 1.0, "Wheel encoder speed noise (1 sigma)."),
    _real("EK3_GYRO_P_NSE", 0.015, "rad/s", 0.0001, 0.1, "Gyro noise in the prediction."),
    _real("EK3_ACC_P_NSE", 0.5, "m/s/s", 0.01, 5.0, "Forward acceleration process noise."),
    _real("EK3_GBIAS_P_NSE", 0.0005, "rad/s/s", 0.0, 0.01, "Gyro bias random walk."),
    _real(
        "EK3_ABIAS_P_NSE",
        0.05,
        "m/s/s/s",
        0.00001,
        0.2,
        "Random walk of the forward accelerometer's bias, which also takes up gravity "
        "on a slope (g times the sine of the pitch).",
    ),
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
        description=(
            "Time constant with which a position reset, or the first fix after dead "
            "reckoning, reaches the output (0: at once)."
        ),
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
        name="GPS1_DELAY_MS",
        type=ParamType.INT16,
        default=100,
        units="ms",
        min=0,
        max=500,
        description="How old a GPS solution is when it arrives.",
    ),
    _real(
        "COMPASS_DEC",
        0.0,
        "rad",
        -3.142,
        3.142,
        "Magnetic declination, added to the compass heading when COMPASS_AUTODEC is 0.",
    ),
    ParamSpec(
        name="COMPASS_AUTODEC",
        type=ParamType.INT8,
        default=1,
        units="",
        min=0,
        max=1,
        description="Declination from the world magnetic model at the EKF's origin (else "
        "COMPASS_DEC).",
        values=((0, "Disabled"), (1, "Enabled")),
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

#: Failsafes, with ArduPilot Rover's names and values.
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
            "estimate; SmartRTL (3, 4) to the next choice without a recorded path."
        ),
        values=(
            (0, "nothing"),
            (1, "RTL"),
            (2, "HOLD"),
            (3, "SmartRTL or RTL"),
            (4, "SmartRTL or HOLD"),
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
            "MAV_GCS_SYSID for FS_GCS_TIMEOUT (never before the first one)."
        ),
        values=((0, "disabled"), (1, "enabled"), (2, "enabled, but continue in AUTO")),
    ),
    _real("FS_GCS_TIMEOUT", 5.0, "s", 2.0, 120.0, "Heartbeat silence that is a GCS failsafe."),
    ParamSpec(
        name="MAV_GCS_SYSID",
        type=ParamType.INT16,
        default=255,
        units="",
        min=1,
        max=255,
        description="System id of the ground station whose heartbeats the GCS failsafe watches.",
    ),
    ParamSpec(
        name="MAV_OPTIONS",
        type=ParamType.INT16,
        default=0,
        units="",
        min=0,
        max=1,
        description=(
            "Bitmask. Bit 0 (1): commands that arm, disarm, change mode or move the vehicle "
            "(and guided setpoints) are accepted only from the ground station MAV_GCS_SYSID; "
            "clear: from any."
        ),
    ),
    _real(
        "FS_BOARD_TIMEOUT",
        1.0,
        "s",
        0.1,
        10.0,
        "No sensor sample from the board for this long is a failsafe: HOLD while armed.",
    ),
    ParamSpec(
        name="FS_EKF_ACTION",
        type=ParamType.INT8,
        default=1,
        units="",
        min=0,
        max=2,
        description=(
            "EKF failsafe: while armed, two of the estimator's position, velocity and "
            "heading test ratios at FS_EKF_THRESH or above for a second (ArduPilot's "
            "count, up at 10 Hz while over, down while not) is announced, and HOLD "
            "in a mode that needs a position."
        ),
        values=((0, "disabled"), (1, "HOLD"), (2, "report only")),
    ),
    _real(
        "FS_EKF_THRESH",
        0.8,
        "",
        0.1,
        10.0,
        "Test ratio at which the EKF failsafe counts a measurement kind as bad "
        "(0.6 strict, 0.8 default, 1.0 relaxed).",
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
            "SmartRTL (3, 4) falls back to the next choice without a recorded path."
        ),
        values=(
            (0, "report only"),
            (1, "RTL or HOLD"),
            (2, "HOLD"),
            (3, "SmartRTL or RTL or HOLD"),
            (4, "SmartRTL or HOLD"),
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


#: Obstacle avoidance (AVOID_* and OA_* as ArduPilot Rover where the meanings match).
#: It acts only on a vehicle built with a sonar ring: without one, nothing changes.
AVOID_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec(
        name="AVOID_ENABLE",
        type=ParamType.INT8,
        default=3,
        units="",
        min=0,
        max=3,
        description=(
            "What avoidance steers around (bitmask): 1 fence exclusion zones, 2 the sonars' "
            "echoes. Needs OA_TYPE 1 and a sonar ring."
        ),
        values=((0, "nothing"), (1, "fence"), (2, "sonars"), (3, "fence and sonars")),
    ),
    _real(
        "AVOID_MARGIN",
        0.3,
        "m",
        0.0,
        2.0,
        "Clearance kept from obstacles beyond the body's half-width and bumper.",
    ),
    _real("AVOID_BACKUP_SPD", 0.5, "m/s", 0.1, 2.0, "Speed of backing out when boxed in."),
    ParamSpec(
        name="OA_TYPE",
        type=ParamType.INT8,
        default=1,
        units="",
        min=0,
        max=1,
        description=(
            "Path around obstacles: off (the tracker's command goes to the mixer unchanged), "
            "or a VFH+ choice of heading with speed scaled by clearance."
        ),
        values=((0, "disabled"), (1, "VFH+")),
    ),
    _real(
        "OA_LOOKAHEAD",
        1.5,
        "m",
        0.5,
        10.0,
        "A direction with an obstacle nearer than this is blocked; full speed beyond it.",
    ),
    ParamSpec(
        name="OA_DB_EXPIRE",
        type=ParamType.INT8,
        default=3,
        units="s",
        min=1,
        max=127,
        description="How long an echo is remembered (unless a later reading sees through it).",
    ),
    ParamSpec(
        name="OA_DB_SIZE",
        type=ParamType.INT16,
        default=100,
        units="",
        min=10,
        max=1000,
        description="Most obstacle points remembered; the oldest are dropped first.",
    ),
)


def _int(
    name: str,
    type_: ParamType,
    default: float,
    units: str,
    low: float,
    high: float,
    text: str,
    values: tuple[tuple[float, str], ...] = (),
) -> ParamSpec:
    return ParamSpec(
        name=name,
        type=type_,
        default=default,
        units=units,
        min=low,
        max=high,
        description=text,
        values=values,
    )


def _enum(
    name: str, type_: ParamType, default: float, text: str, values: tuple[tuple[float, str], ...]
) -> ParamSpec:
    numbers = [v for v, _ in values]
    return _int(name, type_, default, "", min(numbers), max(numbers), text, values)


def _fixed(
    name: str,
    type_: ParamType,
    value: float,
    units: str,
    text: str,
    reason: str,
    meaning: str = "",
) -> ParamSpec:
    """A parameter that describes the vehicle: ``value`` only; other sets are refused."""
    return ParamSpec(
        name=name,
        type=type_,
        default=value,
        units=units,
        min=value,
        max=value,
        description=f"{text} Fixed: {reason}.",
        values=((value, meaning),) if meaning else (),
        fixed=reason,
    )


#: ArduPilot Rover's FRAME_TYPE for each frame this product drives. ArduPilot tells a
#: skid-steering rover from an Ackermann one by its servo output functions, not by
#: FRAME_TYPE, which only distinguishes omni (vectored-thrust) frames; both of ours are
#: 0 "Undefined", as on an ArduPilot rover with the same wheels.
_FRAME_TYPE: dict[FrameKind, int] = {FrameKind.DIFFERENTIAL: 0, FrameKind.ACKERMANN: 0}
_FRAME_CLASS_ROVER = 1


def frame_values(kind: FrameKind) -> dict[str, float]:
    """FRAME_CLASS and FRAME_TYPE as ArduPilot Rover describes a vehicle of frame ``kind``."""
    return {"FRAME_CLASS": float(_FRAME_CLASS_ROVER), "FRAME_TYPE": float(_FRAME_TYPE[kind])}


#: Names ArduPilot Rover used before 4.7 and the ones that replaced them, for files saved
#: with the old names (the meaning and the values are the same).
RENAMED: Mapping[str, str] = {
    "SYSID_THISMAV": "MAV_SYSID",
    "SYSID_MYGCS": "MAV_GCS_SYSID",
    "SYSID_ENFORCE": "MAV_OPTIONS",
    "GPS_DELAY_MS": "GPS1_DELAY_MS",  # renamed in 4.6
}


def startup_system_id(params: ParameterStore, override: int | None = None) -> int:
    """The MAVLink system id to start with: ``override`` if given, else MAV_SYSID.

    ``override`` (``rover sitl --sysid``) is checked like a set of MAV_SYSID and
    refused with :class:`ParameterError`; it is not stored.
    """
    if override is None:
        return int(params["MAV_SYSID"])
    return int(params.coerce("MAV_SYSID", override))


#: What identifies and describes this vehicle to a ground station.
VEHICLE_PARAMS: tuple[ParamSpec, ...] = (
    _fixed(
        "FRAME_CLASS",
        ParamType.INT8,
        _FRAME_CLASS_ROVER,
        "",
        "ArduPilot frame class: a ground rover, not a boat or a balance bot.",
        "the vehicle is a rover",
        "Rover",
    ),
    _fixed(
        "FRAME_TYPE",
        ParamType.INT8,
        0,
        "",
        "ArduPilot Rover frame type: 0 for any frame that is not omni, which covers both "
        "frames driven here (differential skid steering and Ackermann); which one the "
        "vehicle has comes from its model, not from this parameter.",
        "set by the vehicle model",
        "Undefined (not omni: differential or Ackermann)",
    ),
    _int(
        "MAV_SYSID",
        ParamType.INT16,
        1,
        "",
        1,
        254,
        "MAVLink system id of this vehicle (ground stations drop 0 and take 255 for a "
        "ground station). Read at start: a change takes effect at the next start (reboot), "
        "as in ArduPilot. rover sitl --sysid overrides it for one run.",
    ),
)

#: ArduPilot Rover's failsafe actions (FailsafeAction), as the battery failsafe takes them.
_ROVER_FS_ACTIONS = (
    (0, "None"),
    (1, "RTL"),
    (2, "Hold"),
    (3, "SmartRTL"),
    (4, "SmartRTL or Hold"),
    (5, "Terminate"),
)


#: The main battery, as the board measures it.
BATTERY_PARAMS: tuple[ParamSpec, ...] = (
    _fixed(
        "BATT_MONITOR",
        ParamType.INT8,
        4,
        "",
        "How the main battery is monitored: the board measures pack voltage and current "
        "and reports them (BATTERY_STATUS) with the charge remaining.",
        "the board measures it",
        "Analog Voltage and Current",
    ),
    _int(
        "BATT_CAPACITY",
        ParamType.INT32,
        5000,
        "mAh",
        0,
        1_000_000,
        "Capacity of the main pack when full (the simulated pack holds 5000 mAh). "
        "The battery failsafe's capacity levels (BATT_LOW_MAH, BATT_CRT_MAH, "
        "BATT_ARM_MAH) count from it, less the charge the board reports drawn.",
    ),
    _real(
        "BATT_ARM_VOLT",
        0.0,
        "V",
        0.0,
        100.0,
        "Arming is refused while the pack voltage is below this (0: no check).",
    ),
    _int(
        "BATT_ARM_MAH",
        ParamType.INT32,
        0,
        "mAh",
        0,
        1_000_000,
        "Arming is refused while less than this is left of BATT_CAPACITY (0: no check).",
    ),
    _real(
        "BATT_LOW_VOLT",
        0.0,
        "V",
        0.0,
        100.0,
        "Low battery: the pack voltage below this for BATT_LOW_TIMER while armed takes "
        "BATT_FS_LOW_ACT (0: off).",
    ),
    _real(
        "BATT_CRT_VOLT",
        0.0,
        "V",
        0.0,
        100.0,
        "Critical battery: the pack voltage below this for BATT_LOW_TIMER while armed "
        "takes BATT_FS_CRT_ACT (0: off).",
    ),
    _int(
        "BATT_LOW_TIMER",
        ParamType.INT8,
        10,
        "s",
        0,
        120,
        "How long the voltage must stay below BATT_LOW_VOLT or BATT_CRT_VOLT to count, "
        "so that sag under load is no failsafe (0: voltage never triggers one).",
    ),
    _real(
        "BATT_LOW_MAH",
        0.0,
        "mAh",
        0.0,
        1_000_000.0,
        "Low battery: less than this left of BATT_CAPACITY while armed takes "
        "BATT_FS_LOW_ACT at once (0: off).",
    ),
    _real(
        "BATT_CRT_MAH",
        0.0,
        "mAh",
        0.0,
        1_000_000.0,
        "Critical battery: less than this left of BATT_CAPACITY while armed takes "
        "BATT_FS_CRT_ACT at once (0: off).",
    ),
    _enum(
        "BATT_FS_LOW_ACT",
        ParamType.INT8,
        0,
        "What a low battery does (announced whatever it is). A failsafe level, once "
        "reached, lasts until reboot and refuses arming; an action is taken only if it "
        "ranks at least as high as one already taken (Terminate, Hold, RTL, SmartRTL or "
        "Hold, SmartRTL). SmartRTL falls back to RTL (3) or Hold (4) without a recorded "
        "path; Terminate disarms.",
        _ROVER_FS_ACTIONS,
    ),
    _enum(
        "BATT_FS_CRT_ACT",
        ParamType.INT8,
        0,
        "What a critical battery does; as BATT_FS_LOW_ACT.",
        _ROVER_FS_ACTIONS,
    ),
)

_NO_EFFECT = "Accepted for ground-station compatibility; no effect on this vehicle"
_NO_RC = f"{_NO_EFFECT}: it has no RC receiver."
_ROVER_MODES = (
    (0, "Manual"),
    (1, "Acro"),
    (3, "Steering"),
    (4, "Hold"),
    (5, "Loiter"),
    (6, "Follow"),
    (7, "Simple"),
    (8, "Dock"),
    (9, "Circle"),
    (10, "Auto"),
    (11, "RTL"),
    (12, "SmartRTL"),
    (15, "Guided"),
)
_OFF_ON = ((0, "Disabled"), (1, "Enabled"))


#: What ArduPilot's SITL starts with (``Tools/autotest/default_params/rover.parm``) instead
#: of the firmware defaults: a simulated (or factory-set) board has nothing to calibrate,
#: and QGroundControl takes RC1-4 at 1100/1900 and three zero accelerometer offsets for
#: "never calibrated" and opens its setup view at every connection.
SITL_RC_MIN_PWM = 1000
SITL_RC_MAX_PWM = 2000
SITL_ACCEL_OFFSET_MPS2 = 0.001


def _rc_channel(n: int) -> tuple[ParamSpec, ...]:
    """RCn_MIN/TRIM/MAX/REVERSED as ArduPilot's RC_Channel declares them (SITL's range)."""
    low, high = SITL_RC_MIN_PWM, SITL_RC_MAX_PWM
    return (
        _int(f"RC{n}_MIN", ParamType.INT16, low, "PWM", 800, 2200, f"RC{n} minimum. {_NO_RC}"),
        _int(f"RC{n}_TRIM", ParamType.INT16, 1500, "PWM", 800, 2200, f"RC{n} trim. {_NO_RC}"),
        _int(f"RC{n}_MAX", ParamType.INT16, high, "PWM", 800, 2200, f"RC{n} maximum. {_NO_RC}"),
        _enum(
            f"RC{n}_REVERSED",
            ParamType.INT8,
            0,
            f"RC{n} reversed. {_NO_RC}",
            ((0, "Normal"), (1, "Reversed")),
        ),
    )


def _compass(suffix: str, index: str) -> tuple[ParamSpec, ...]:
    """COMPASS_DEV_ID, COMPASS_USE and the offsets of ArduPilot compass ``index``."""
    return (
        _fixed(
            f"COMPASS_DEV_ID{suffix}",
            ParamType.INT32,
            0,
            "",
            f"ArduPilot's device id of compass {index}, set by its driver (0: none). The "
            "board's magnetometer reaches the estimator in its sensor samples, through no "
            "ArduPilot compass driver.",
            "no compass driver",
        ),
        _enum(
            f"COMPASS_USE{suffix}",
            ParamType.INT8,
            1,
            f"Use compass {index} for yaw. {_NO_EFFECT}: EK3_SRC1_YAW chooses the heading source.",
            _OFF_ON,
        ),
        *(
            _real(
                f"COMPASS_OFS{suffix}_{axis}",
                0.0,
                "mGauss",
                -400.0,
                400.0,
                f"Compass {index} {axis} offset. {_NO_EFFECT}: offsets are not applied.",
            )
            for axis in "XYZ"
        ),
    )


#: What QGroundControl's ArduPilot Rover setup pages read (Frame, Radio, Flight Modes,
#: Sensors, Power, Safety) and this vehicle does not use, so that QGroundControl
#: reports no missing parameter and its pages show ArduPilot's values. Fixed where
#: accepting another value would promise behaviour the vehicle does not have.
GCS_COMPAT_PARAMS: tuple[ParamSpec, ...] = (
    # Safety page.
    _fixed(
        "ARMING_CHECK",
        ParamType.INT32,
        1,
        "",
        "ArduPilot arming-check bitmask; 1 is all checks. This vehicle always runs all of "
        "its arming checks (a forced arm skips them).",
        "all checks always run",
        "All",
    ),
    _enum(
        "FS_THR_ENABLE",
        ParamType.INT8,
        1,
        f"Throttle (RC loss) failsafe. {_NO_RC}",
        ((0, "Disabled"), (1, "Enabled"), (2, "Enabled Continue with Mission in Auto")),
    ),
    _int(
        "FS_THR_VALUE",
        ParamType.INT16,
        910,
        "",
        910,
        1100,
        f"Throttle PWM below which the throttle failsafe triggers. {_NO_RC}",
    ),
    _fixed(
        "FS_CRASH_CHECK",
        ParamType.INT8,
        0,
        "",
        "What a detected crash does.",
        "no crash detection",
        "Disabled",
    ),
    # Flight Modes page (the mode switch).
    _int(
        "MODE_CH",
        ParamType.INT8,
        8,
        "",
        0,
        16,
        f"RC channel of the mode switch. {_NO_RC}",
    ),
    *(
        _enum(
            f"MODE{n}",
            ParamType.INT8,
            0,
            f"Mode for position {n} of the RC mode switch. {_NO_RC}",
            _ROVER_MODES,
        )
        for n in range(1, 7)
    ),
    *(
        _int(
            f"RC{n}_OPTION",
            ParamType.INT16,
            0,
            "",
            0,
            307,
            f"Function of RC channel {n} (0: do nothing). {_NO_RC}",
        )
        for n in range(6, 17)
    ),
    # Radio page: the stick channels and their calibration.
    *(
        _int(
            f"RCMAP_{axis}",
            ParamType.INT8,
            channel,
            "",
            1,
            16,
            f"RC channel of the {axis.lower()} input. {_NO_RC}",
        )
        for axis, channel in (("ROLL", 1), ("PITCH", 2), ("THROTTLE", 3), ("YAW", 4))
    ),
    *(spec for n in range(1, 5) for spec in _rc_channel(n)),
    # Sensors page.
    _fixed(
        "AHRS_ORIENTATION",
        ParamType.INT8,
        0,
        "",
        "How the autopilot board is mounted. The board reports its samples in the "
        "vehicle's body frame.",
        "board is in body frame",
        "None",
    ),
    *_compass("", "1"),
    *_compass("2", "2"),
    *_compass("3", "3"),
    *(
        _real(
            f"INS_ACCOFFS_{axis}",
            SITL_ACCEL_OFFSET_MPS2,
            "m/s/s",
            -3.5,
            3.5,
            f"Accelerometer {axis} offset. {_NO_EFFECT}: offsets are not applied.",
        )
        for axis in "XYZ"
    ),
    # Power page: how the battery monitor is wired (the board measures it).
    _int(
        "BATT_VOLT_PIN",
        ParamType.INT8,
        -1,
        "",
        -1,
        127,
        f"Analog pin of the voltage sensor (-1: none). {_NO_EFFECT}: the board scales its "
        "own readings.",
    ),
    _int(
        "BATT_CURR_PIN",
        ParamType.INT8,
        -1,
        "",
        -1,
        127,
        f"Analog pin of the current sensor (-1: none). {_NO_EFFECT}: the board scales its "
        "own readings.",
    ),
    _real(
        "BATT_VOLT_MULT",
        10.1,
        "",
        0.0,
        1000.0,
        f"Voltage sensor multiplier. {_NO_EFFECT}: the board scales its own readings.",
    ),
    _real(
        "BATT_AMP_PERVLT",
        17.0,
        "A/V",
        0.0,
        1000.0,
        f"Current sensor amps per volt. {_NO_EFFECT}: the board scales its own readings.",
    ),
    _real(
        "BATT_AMP_OFFSET",
        0.0,
        "V",
        -10.0,
        10.0,
        f"Current sensor offset. {_NO_EFFECT}: the board scales its own readings.",
    ),
)

#: The modes this vehicle has (ArduPilot Rover's numbers; no FOLLOW 6 or DOCK 8).
_OWN_MODES = tuple((v, name) for v, name in _ROVER_MODES if v not in (6, 8))

#: The modes' parameters, with ArduPilot Rover's names, types, units, ranges and defaults.
MODE_PARAMS: tuple[ParamSpec, ...] = (
    _enum(
        "INITIAL_MODE",
        ParamType.INT8,
        0,
        "The mode the vehicle starts in once its estimator is ready (INITIALISING until "
        "then). One that needs a position or a mission it does not have yet is refused, "
        "and the vehicle starts in MANUAL.",
        _OWN_MODES,
    ),
    _enum(
        "MIS_DONE_BEHAVE",
        ParamType.INT8,
        0,
        "What the vehicle does at the end of a mission: stop and stay in AUTO, hold its "
        "position within LOIT_RADIUS in AUTO, or switch to ACRO or MANUAL (if that fails: "
        "stop in AUTO).",
        (
            (0, "Hold in Auto Mode"),
            (1, "Loiter in Auto Mode"),
            (2, "Acro Mode"),
            (3, "Manual Mode"),
        ),
    ),
    _real(
        "LOIT_RADIUS",
        2.0,
        "m",
        0.0,
        20.0,
        "LOITER (and the end of a mission with MIS_DONE_BEHAVE 1): the vehicle drifts "
        "within this distance of the point it holds and drives back when beyond it.",
    ),
    _real(
        "LOIT_SPEED_GAIN",
        0.5,
        "",
        0.0,
        5.0,
        "LOITER: speed back towards the point per metre beyond LOIT_RADIUS (1/s), up to "
        "the waypoint speed.",
    ),
    _real(
        "CIRC_RADIUS",
        20.0,
        "m",
        0.0,
        100.0,
        "CIRCLE: radius of the circle round the point where the mode is entered (the "
        "vehicle first drives out this far straight ahead); an Ackermann frame's circle is "
        "at least its turning circle.",
    ),
    _real(
        "CIRC_SPEED",
        0.0,
        "m/s",
        0.0,
        10.0,
        "CIRCLE: speed around the circle; 0 uses the waypoint speed.",
    ),
    _enum(
        "CIRC_DIR",
        ParamType.INT8,
        0,
        "CIRCLE: direction around the circle.",
        ((0, "Clockwise"), (1, "Counter-Clockwise")),
    ),
    _enum(
        "SIMPLE_TYPE",
        ParamType.INT8,
        0,
        "SIMPLE: the frame of the sticks: the heading the vehicle had when it was armed "
        "(throttle forward drives that way), or north.",
        ((0, "InitialHeading"), (1, "CardinalDirections")),
    ),
    _real(
        "SRTL_ACCURACY",
        2.0,
        "m",
        0.0,
        10.0,
        "SMART_RTL: the least distance between the points recorded of the path driven "
        "while armed; a point this close to an older one cuts the loop between them.",
    ),
    _int(
        "SRTL_POINTS",
        ParamType.INT16,
        300,
        "",
        0,
        500,
        "SMART_RTL: the most points of the path kept; 0 disables SMART_RTL. A full path "
        "stops the recording (SMART_RTL is then unavailable until the next arming).",
    ),
    _real(
        "ACRO_TURN_RATE",
        180.0,
        "deg/s",
        0.0,
        360.0,
        "ACRO (and a differential frame pivoting in STEERING): turn rate at full steering "
        "stick, within the frame's own limit.",
    ),
    _real(
        "ATC_TURN_MAX_G",
        0.6,
        "gravities",
        0.1,
        10.0,
        "STEERING: lateral acceleration at full steering stick (the turn rate is it "
        "divided by the speed), within the frame's own limits.",
    ),
    _real(
        "RTL_SPEED",
        0.0,
        "m/s",
        0.0,
        100.0,
        "Speed in RTL and SMART_RTL; 0 uses the waypoint speed (WP_SPEED, or CRUISE_SPEED).",
    ),
)

#: Every table with the title of its section in the parameter reference.
SECTIONS: tuple[tuple[str, tuple[ParamSpec, ...]], ...] = (
    ("Navigation", NAV_PARAMS),
    ("Modes", MODE_PARAMS),
    ("Tracker", TRACKER_PARAMS),
    ("Estimation", ESTIMATOR_PARAMS),
    ("Failsafes", FAILSAFE_PARAMS),
    ("Fence", FENCE_PARAMS),
    ("Avoidance", AVOID_PARAMS),
    ("Vehicle", VEHICLE_PARAMS),
    ("Battery", BATTERY_PARAMS),
    ("Ground station compatibility", GCS_COMPAT_PARAMS),
)
ALL_TABLES: tuple[tuple[ParamSpec, ...], ...] = tuple(table for _, table in SECTIONS)


def default_store() -> ParameterStore:
    return ParameterStore(ALL_TABLES)
