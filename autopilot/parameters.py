"""Parameters: the spec of one, the helpers that declare tables of them, and the store.

A :class:`ParamSpec` states a parameter once; :class:`ParameterStore` holds the values of
a fixed list of specs and refuses, with :class:`ParameterError`, a value it cannot take.
Each component declares its own table beside the code that reads it; the registry,
:mod:`autopilot.param_tables`, puts them in the order ground stations see.
What a set may be refused for, and fixed parameters, are in docs/architecture.md
(parameters and the store); the list is docs/parameters.md.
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


def real_param(
    name: str, default: float, units: str, low: float, high: float, text: str
) -> ParamSpec:
    return ParamSpec(
        name=name,
        type=ParamType.REAL32,
        default=default,
        units=units,
        min=low,
        max=high,
        description=text,
    )


def int_param(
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


def enum_param(
    name: str, type_: ParamType, default: float, text: str, values: tuple[tuple[float, str], ...]
) -> ParamSpec:
    numbers = [v for v, _ in values]
    return int_param(name, type_, default, "", min(numbers), max(numbers), text, values)


def fixed_param(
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


#: Names ArduPilot Rover used before 4.7 and the ones that replaced them, for files saved
#: with the old names (the meaning and the values are the same). An old name is never
#: declared again.
RENAMED: Mapping[str, str] = {
    "SYSID_THISMAV": "MAV_SYSID",
    "SYSID_MYGCS": "MAV_GCS_SYSID",
    "SYSID_ENFORCE": "MAV_OPTIONS",
    "GPS_DELAY_MS": "GPS1_DELAY_MS",  # renamed in 4.6, as the antenna's offset was
    "GPS_POS1_X": "GPS1_POS_X",
    "GPS_POS1_Y": "GPS1_POS_Y",
}


def default_store() -> ParameterStore:
    """Every parameter of the vehicle at its default (as :mod:`autopilot.param_tables`)."""
    # Imported here: the modules that own the tables import this one.
    from autopilot.param_tables import default_store as every_table

    return every_table()
