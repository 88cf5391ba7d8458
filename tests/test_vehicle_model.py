"""Tests of autopilot.vehicle_model: saturation invariants, mixing, validation.

"Never exceeds a limit" is checked to floating-point rounding (a relative
1e-12): scaling ``x`` by ``limit / |x|`` can land one ulp above ``limit``.
"""

from __future__ import annotations

import math
import sys

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot.messages import ThrottleSteeringCommand, WheelCommand
from autopilot.vehicle_model import Ackermann, DifferentialDrive, FrameKind

PROPERTY = settings(max_examples=500)
ROUNDING = 1e-12

# Commands: anything a buggy law could ask for, including 0, tiny and huge values.
commands = st.floats(min_value=-1e6, max_value=1e6, allow_subnormal=False)
lengths = st.floats(min_value=0.05, max_value=5.0)
speeds = st.floats(min_value=0.1, max_value=20.0)
rates = st.floats(min_value=0.1, max_value=10.0)


@st.composite
def differential_drives(draw: st.DrawFn) -> DifferentialDrive:
    return DifferentialDrive(
        track_width_m=draw(lengths),
        wheel_speed_max_mps=draw(speeds),
        speed_max_mps=draw(speeds),
        turn_rate_max_radps=draw(rates),
    )


@st.composite
def ackermanns(draw: st.DrawFn) -> Ackermann:
    return Ackermann(
        wheelbase_m=draw(lengths),
        steer_max_rad=draw(st.floats(min_value=0.05, max_value=math.radians(79.0))),
        speed_max_mps=draw(speeds),
        turn_rate_max_radps=draw(rates),
    )


def _within(x: float, limit: float) -> bool:
    return abs(x) <= limit * (1.0 + ROUNDING)


def _sign(x: float) -> int:
    return (x > 0.0) - (x < 0.0)


def _is_normal(x: float) -> bool:
    return abs(x) >= sys.float_info.min


# -- differential drive --------------------------------------------------------------


@pytest.mark.slow
@PROPERTY
@given(model=differential_drives(), v=commands, w=commands)
def test_differential_saturate_respects_every_limit(
    model: DifferentialDrive, v: float, w: float
) -> None:
    vs, ws = model.saturate(v, w)
    assert _within(vs, model.speed_max_mps)
    assert _within(ws, model.turn_rate_max_radps)
    left, right = model.wheel_speeds(vs, ws)
    assert _within(left, model.wheel_speed_max_mps)
    assert _within(right, model.wheel_speed_max_mps)


@pytest.mark.slow
@PROPERTY
@given(model=differential_drives(), v=commands, w=commands)
def test_differential_saturate_scales_both_by_one_factor(
    model: DifferentialDrive, v: float, w: float
) -> None:
    vs, ws = model.saturate(v, w)
    assert _sign(vs) == _sign(v)
    assert _sign(ws) == _sign(w)
    factors = [out / cmd for out, cmd in ((vs, v), (ws, w)) if cmd != 0.0]
    for k in factors:
        assert 0.0 < k <= 1.0
    if len(factors) == 2:
        assert factors[0] == pytest.approx(factors[1], rel=ROUNDING)
    if v != 0.0 and _is_normal(vs) and _is_normal(ws):
        # The path curvature ω/v (direction of travel) is kept, to rounding.
        assert ws / vs == pytest.approx(w / v, rel=ROUNDING)


@pytest.mark.slow
@PROPERTY
@given(model=differential_drives(), v=commands, w=commands)
def test_differential_saturate_is_a_projection(
    model: DifferentialDrive, v: float, w: float
) -> None:
    vs, ws = model.saturate(v, w)
    again = model.saturate(vs, ws)
    assert again[0] == pytest.approx(vs, rel=ROUNDING, abs=1e-300)
    assert again[1] == pytest.approx(ws, rel=ROUNDING, abs=1e-300)


def test_differential_feasible_command_is_unchanged() -> None:
    model = DifferentialDrive()
    assert model.saturate(1.0, 0.5) == (1.0, 0.5)
    assert model.saturate(-1.0, -0.5) == (-1.0, -0.5)
    assert model.saturate(0.0, 0.0) == (0.0, 0.0)


def test_differential_each_limit_binds_on_its_own() -> None:
    model = DifferentialDrive(
        track_width_m=0.4, wheel_speed_max_mps=3.0, speed_max_mps=2.5, turn_rate_max_radps=3.0
    )
    assert model.saturate(5.0, 0.0) == pytest.approx((2.5, 0.0))  # speed
    assert model.saturate(0.0, -6.0) == pytest.approx((0.0, -3.0))  # turn rate
    # 2.4 + 2.5·0.2 = 2.9 m/s on the outer wheel is fine; 2.5 + 2.9·0.2 = 3.08 is not.
    assert model.saturate(2.4, 2.5) == (2.4, 2.5)
    assert model.saturate(2.5, 2.9) == pytest.approx((2.5 * 3.0 / 3.08, 2.9 * 3.0 / 3.08))
    # Turn rate first (6 → 3, factor 0.5), which already brings the wheels within limits.
    assert model.saturate(2.0, 6.0) == pytest.approx((1.0, 3.0))


def test_differential_wheel_speeds_turn_clockwise_for_positive_rate() -> None:
    model = DifferentialDrive(track_width_m=0.4)
    assert model.wheel_speeds(1.0, 0.0) == (1.0, 1.0)
    left, right = model.wheel_speeds(0.0, 1.0)  # yaw clockwise (to the right): left is faster
    assert (left, right) == pytest.approx((0.2, -0.2))
    assert model.min_turn_radius_m == 0.0
    assert model.kind is FrameKind.DIFFERENTIAL


@pytest.mark.slow
@PROPERTY
@given(model=differential_drives(), v=commands, w=commands, now=st.floats(0.0, 1e6))
def test_differential_mix_is_normalised_and_inverts(
    model: DifferentialDrive, v: float, w: float, now: float
) -> None:
    cmd = model.mix(v, w, now)
    assert isinstance(cmd, WheelCommand)
    assert cmd.time_s == now
    assert -1.0 <= cmd.left_norm <= 1.0
    assert -1.0 <= cmd.right_norm <= 1.0
    # What the mixer drives is the saturated command, recovered exactly from the wheels.
    vs, ws = model.saturate(v, w)
    left = cmd.left_norm * model.wheel_speed_max_mps
    right = cmd.right_norm * model.wheel_speed_max_mps
    scale = model.wheel_speed_max_mps
    assert 0.5 * (left + right) == pytest.approx(vs, abs=1e-12 * scale)
    assert (left - right) / model.track_width_m == pytest.approx(
        ws, abs=1e-12 * scale / model.track_width_m
    )


def test_differential_mix_of_a_feasible_command() -> None:
    model = DifferentialDrive(track_width_m=0.4, wheel_speed_max_mps=3.0)
    cmd = model.mix(1.5, 1.0, 12.5)
    assert cmd.time_s == 12.5
    assert (cmd.left_norm, cmd.right_norm) == pytest.approx((1.7 / 3.0, 1.3 / 3.0))


# -- Ackermann --------------------------------------------------------------------------


@pytest.mark.slow
@PROPERTY
@given(model=ackermanns(), v=commands, w=commands)
def test_ackermann_saturate_respects_every_limit(model: Ackermann, v: float, w: float) -> None:
    vs, ws = model.saturate(v, w)
    assert _within(vs, model.speed_max_mps)
    assert _within(ws, model.turn_rate_max_radps)
    # Curvature |ω/v| ≤ tan(δmax)/L, written without dividing by a tiny v.
    kappa_max = math.tan(model.steer_max_rad) / model.wheelbase_m
    assert abs(ws) <= kappa_max * abs(vs) * (1.0 + ROUNDING)
    assert abs(model.steering_angle(vs, ws)) <= model.steer_max_rad * (1.0 + ROUNDING)


@pytest.mark.slow
@PROPERTY
@given(model=ackermanns(), v=commands, w=commands)
def test_ackermann_saturate_never_reverses_or_turns_the_other_way(
    model: Ackermann, v: float, w: float
) -> None:
    vs, ws = model.saturate(v, w)
    if v == 0.0:
        assert (vs, ws) == (0.0, 0.0)  # cannot turn on the spot
        return
    assert _sign(vs) == _sign(v)  # forward stays forward, reverse stays reverse
    assert _sign(ws) * _sign(vs) == _sign(w) * _sign(v)  # the path bends to the same side
    assert abs(vs) <= abs(v)  # speed is only ever reduced


@pytest.mark.slow
@PROPERTY
@given(model=ackermanns(), v=commands, w=commands)
def test_ackermann_saturate_is_a_projection(model: Ackermann, v: float, w: float) -> None:
    vs, ws = model.saturate(v, w)
    again = model.saturate(vs, ws)
    assert again[0] == pytest.approx(vs, rel=ROUNDING, abs=1e-300)
    assert again[1] == pytest.approx(ws, rel=1e-9, abs=1e-300)


def test_ackermann_limits_bind_as_documented() -> None:
    model = Ackermann(
        wheelbase_m=0.5,
        steer_max_rad=math.radians(30.0),
        speed_max_mps=3.0,
        turn_rate_max_radps=2.5,
    )
    kappa_max = math.tan(math.radians(30.0)) / 0.5
    assert model.curvature_max_per_m == pytest.approx(kappa_max)
    assert model.min_turn_radius_m == pytest.approx(1.0 / kappa_max)
    assert model.saturate(1.0, 0.5) == pytest.approx((1.0, 0.5))  # feasible: unchanged
    assert model.saturate(5.0, 0.0) == (3.0, 0.0)  # speed
    assert model.saturate(1.0, 5.0) == pytest.approx((1.0, kappa_max))  # curvature
    # Reversing: ω keeps its sign, so the path still bends the way it was asked to.
    assert model.saturate(-1.0, 5.0) == pytest.approx((-1.0, kappa_max))
    # Full lock at 3 m/s would be 3.46 rad/s: speed drops to keep the 2.5 rad/s limit.
    assert model.saturate(3.0, 3.0 * kappa_max) == pytest.approx((2.5 / kappa_max, 2.5))
    assert model.saturate(0.0, 1.0) == (0.0, 0.0)
    assert model.kind is FrameKind.ACKERMANN


@pytest.mark.slow
@PROPERTY
@given(model=ackermanns(), v=commands, w=commands, now=st.floats(0.0, 1e6))
def test_ackermann_mix_is_normalised_and_inverts(
    model: Ackermann, v: float, w: float, now: float
) -> None:
    cmd = model.mix(v, w, now)
    assert isinstance(cmd, ThrottleSteeringCommand)
    assert cmd.time_s == now
    assert -1.0 <= cmd.throttle_norm <= 1.0
    assert -1.0 <= cmd.steering_norm <= 1.0
    vs, ws = model.saturate(v, w)
    speed = cmd.throttle_norm * model.speed_max_mps
    delta = cmd.steering_norm * model.steer_max_rad
    assert speed == pytest.approx(vs, abs=1e-12 * model.speed_max_mps)
    assert speed * math.tan(delta) / model.wheelbase_m == pytest.approx(
        ws, rel=1e-9, abs=1e-12 * model.turn_rate_max_radps
    )


def test_ackermann_mix_signs() -> None:
    model = Ackermann()
    right = model.mix(1.0, 0.5, 0.0)
    assert right.throttle_norm > 0.0 and right.steering_norm > 0.0  # positive ω steers right
    # Backing up with the wheels steered right yaws anticlockwise (ω < 0).
    reverse_right = model.mix(-1.0, -0.5, 0.0)
    assert reverse_right.throttle_norm < 0.0 and reverse_right.steering_norm > 0.0
    stopped = model.mix(0.0, 1.0, 0.0)
    assert (stopped.throttle_norm, stopped.steering_norm) == (0.0, 0.0)
    assert model.steering_angle(0.0, 1.0) == 0.0


# -- construction -------------------------------------------------------------------------

BAD_NUMBERS = (0.0, -1.0, math.nan, math.inf, -math.inf)


@pytest.mark.parametrize("bad", BAD_NUMBERS)
@pytest.mark.parametrize(
    "name",
    [
        "track_width_m",
        "wheel_speed_max_mps",
        "speed_max_mps",
        "turn_rate_max_radps",
        "length_m",
        "width_m",
    ],
)
def test_differential_rejects_non_positive_or_non_finite(name: str, bad: float) -> None:
    with pytest.raises(ValueError, match=name):
        DifferentialDrive(**{name: bad})


@pytest.mark.parametrize("bad", BAD_NUMBERS)
@pytest.mark.parametrize(
    "name",
    [
        "wheelbase_m",
        "track_width_m",
        "steer_max_rad",
        "steer_rate_max_radps",
        "speed_max_mps",
        "turn_rate_max_radps",
        "length_m",
        "width_m",
    ],
)
def test_ackermann_rejects_non_positive_or_non_finite(name: str, bad: float) -> None:
    with pytest.raises(ValueError, match=name):
        Ackermann(**{name: bad})


def test_ackermann_steering_limit_below_80_degrees() -> None:
    with pytest.raises(ValueError, match="80"):
        Ackermann(steer_max_rad=math.radians(80.0))
    with pytest.raises(ValueError):
        Ackermann(steer_max_rad=math.radians(120.0))
    assert Ackermann(steer_max_rad=math.radians(79.9)).min_turn_radius_m > 0.0


def test_defaults_are_valid_and_frozen() -> None:
    model = DifferentialDrive()
    with pytest.raises(AttributeError):
        model.speed_max_mps = 10.0  # type: ignore[misc]
    assert Ackermann().min_turn_radius_m == pytest.approx(0.5 / math.tan(math.radians(30.0)))


@pytest.mark.parametrize("model", [DifferentialDrive(), Ackermann()], ids=["diff", "ackermann"])
@pytest.mark.parametrize(
    "command", [(math.nan, 0.0), (1.0, math.nan), (math.inf, 0.0), (1.0, -math.inf)]
)
def test_a_non_finite_command_mixes_to_a_stop(
    model: DifferentialDrive | Ackermann, command: tuple[float, float]
) -> None:
    # min()/max() would turn NaN into a full-scale output; a stop is the only safe reading.
    assert model.saturate(*command) == (0.0, 0.0)
    out = model.mix(*command, 0.0)
    if isinstance(out, WheelCommand):
        assert (out.left_norm, out.right_norm) == (0.0, 0.0)
    else:
        assert out.throttle_norm == 0.0
