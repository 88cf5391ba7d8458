"""Angle helpers shared by the core (radians throughout)."""

from __future__ import annotations

import math

TWO_PI = 2.0 * math.pi


def wrap_pi(angle_rad: float) -> float:
    """``angle_rad`` wrapped into [-π, π)."""
    return (angle_rad + math.pi) % TWO_PI - math.pi


def wrap_2pi(angle_rad: float) -> float:
    """``angle_rad`` wrapped into [0, 2π)."""
    return angle_rad % TWO_PI
