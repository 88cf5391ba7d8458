"""Angle helpers shared by the core (radians throughout)."""

from __future__ import annotations

import math

TWO_PI = 2.0 * math.pi


def wrap_pi(angle_rad: float) -> float:
    """``angle_rad`` wrapped into [-π, π)."""
    if -math.pi <= angle_rad < math.pi:
        return angle_rad
    wrapped = (angle_rad + math.pi) % TWO_PI - math.pi
    # Rounding can land on +π itself (just below -π, for one), the excluded end.
    return -math.pi if wrapped >= math.pi else wrapped


def wrap_2pi(angle_rad: float) -> float:
    """``angle_rad`` wrapped into [0, 2π)."""
    if 0.0 <= angle_rad < TWO_PI:
        return angle_rad
    wrapped = angle_rad % TWO_PI
    # A tiny negative angle rounds to 2π itself, the excluded end.
    return 0.0 if wrapped >= TWO_PI else wrapped
