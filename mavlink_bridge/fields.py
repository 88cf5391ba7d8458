"""Helpers for filling MAVLink integer fields from measured values."""

from __future__ import annotations

import math


def clamp_int(value: float, lo: int, hi: int, unknown: int) -> int:
    """``value`` rounded and clamped into lo...hi; NaN gives ``unknown``."""
    if not isinstance(value, int) and math.isnan(value):  # isnan() overflows on huge ints
        return unknown
    if value <= lo:
        return lo
    if value >= hi:
        return hi
    return round(value)
