"""The frames' saturate and mix, written out for speed, against the formulas they had:
the same bits for any input, NaN, infinities and signed zeros included.
"""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot.messages import ThrottleSteeringCommand, WheelCommand
from autopilot.vehicle_model import Ackermann, DifferentialDrive

pytestmark = pytest.mark.slow

SPECIAL = [0.0, -0.0, 1.0, -1.0, math.inf, -math.inf, math.nan, 1e-300, -1e-300, 3.0, -3.0]
numbers = st.one_of(st.sampled_from(SPECIAL), st.floats(allow_nan=True, allow_infinity=True))


def bits(x: float) -> bytes:
    return struct.pack("<d", x)


def clamp(x: float, limit: float) -> float:
    return max(-limit, min(limit, x))


def diff_saturate(m: DifferentialDrive, v_mps: float, w_radps: float) -> tuple[float, float]:
    if not (math.isfinite(v_mps) and math.isfinite(w_radps)):
        return 0.0, 0.0
    half = 0.5 * m.track_width_m
    wheel = abs(v_mps) + abs(w_radps) * half
    scale = 1.0
    if abs(v_mps) > m.speed_max_mps:
        scale = m.speed_max_mps / abs(v_mps)
    if abs(w_radps) * scale > m.turn_rate_max_radps:
        scale = m.turn_rate_max_radps / abs(w_radps)
    if wheel * scale > m.wheel_speed_max_mps:
        scale = m.wheel_speed_max_mps / wheel
    return v_mps * scale, w_radps * scale


def diff_mix(m: DifferentialDrive, v_mps: float, w_radps: float, now: float) -> WheelCommand:
    left, right = m.wheel_speeds(*diff_saturate(m, v_mps, w_radps))
    top = m.wheel_speed_max_mps
    return WheelCommand(
        time_s=now, left_norm=clamp(left / top, 1.0), right_norm=clamp(right / top, 1.0)
    )


def ack_saturate(m: Ackermann, v_mps: float, w_radps: float) -> tuple[float, float]:
    if v_mps == 0.0 or not (math.isfinite(v_mps) and math.isfinite(w_radps)):
        return 0.0, 0.0
    kappa = clamp(w_radps / v_mps, m.curvature_max_per_m)
    v = clamp(v_mps, m.speed_max_mps)
    if abs(v * kappa) > m.turn_rate_max_radps:
        v = math.copysign(m.turn_rate_max_radps / abs(kappa), v)
    return v, v * kappa


def ack_mix(m: Ackermann, v_mps: float, w_radps: float, now: float) -> ThrottleSteeringCommand:
    v, w = ack_saturate(m, v_mps, w_radps)
    delta = m.steering_angle(v, w)
    return ThrottleSteeringCommand(
        time_s=now,
        throttle_norm=clamp(v / m.speed_max_mps, 1.0),
        steering_norm=clamp(delta / m.steer_max_rad, 1.0),
    )


@settings(max_examples=2000)
@given(v=numbers, w=numbers)
def test_differential_saturate_and_mix_are_the_reference_bits(v: float, w: float) -> None:
    m = DifferentialDrive()
    assert list(map(bits, m.saturate(v, w))) == list(map(bits, diff_saturate(m, v, w)))
    got, want = m.mix(v, w, 1.5), diff_mix(m, v, w, 1.5)
    assert bits(got.left_norm) == bits(want.left_norm)
    assert bits(got.right_norm) == bits(want.right_norm)


@settings(max_examples=2000)
@given(v=numbers, w=numbers)
def test_ackermann_saturate_and_mix_are_the_reference_bits(v: float, w: float) -> None:
    m = Ackermann()
    assert list(map(bits, m.saturate(v, w))) == list(map(bits, ack_saturate(m, v, w)))
    got, want = m.mix(v, w, 1.5), ack_mix(m, v, w, 1.5)
    assert bits(got.throttle_norm) == bits(want.throttle_norm)
    assert bits(got.steering_norm) == bits(want.steering_norm)
