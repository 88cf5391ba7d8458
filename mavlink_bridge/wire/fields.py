"""Helpers for filling MAVLink integer and float fields from measured values."""

from __future__ import annotations

import math

from autopilot.messages import BatterySample
from mavlink_bridge.wire.messages import BatteryStatus


def clamp_int(value: float, lo: int, hi: int, unknown: int) -> int:
    """``value`` rounded and clamped into lo...hi; NaN gives ``unknown``."""
    if not isinstance(value, int) and math.isnan(value):  # isnan() overflows on huge ints
        return unknown
    if value <= lo:
        return lo
    if value >= hi:
        return hi
    return round(value)


FLT_MAX = 3.4028234663852886e38
"""float32's largest finite value."""


def clamp_f32(value: float) -> float:
    """A float field's value: NaN is 0, anything beyond float32 is float32's largest."""
    if math.isnan(value):
        return 0.0
    return max(-FLT_MAX, min(FLT_MAX, value))


UINT16_UNKNOWN = 0xFFFF
INT16_MAX = 32767
INT32_MAX = 2**31 - 1


def battery_fields(battery: BatterySample | None) -> tuple[int, int, int]:
    """The pack as SYS_STATUS and BATTERY_STATUS carry it: voltage (mV, UINT16_MAX when
    unknown), current (cA, -1 when unmeasured), charge left (%, -1 when unknown)."""
    if battery is None:
        return UINT16_UNKNOWN, -1, -1
    voltage_mv = clamp_int(battery.voltage_v * 1000.0, 0, UINT16_UNKNOWN - 1, UINT16_UNKNOWN)
    current_ca = clamp_int(battery.current_a * 100.0, -1, INT16_MAX, -1)
    remaining = battery.remaining_pct
    return voltage_mv, current_ca, -1 if remaining is None else clamp_int(remaining, 0, 100, -1)


def battery_status(
    battery: BatterySample, *, battery_function: int = 0, battery_type: int = 0
) -> BatteryStatus:
    """BATTERY_STATUS of battery 0: voltages[0] the pack (the cells UINT16_MAX, not
    measured), temperature INT16_MAX and energy_consumed -1 (unknown)."""
    voltage_mv, current_ca, remaining = battery_fields(battery)
    return BatteryStatus(
        id=0,
        battery_function=battery_function,
        type=battery_type,
        temperature=INT16_MAX,
        voltages=(voltage_mv,) + (UINT16_UNKNOWN,) * 9,
        current_battery=current_ca,
        current_consumed=clamp_int(battery.consumed_mah, -1, INT32_MAX, -1),
        energy_consumed=-1,
        battery_remaining=remaining,
    )
