"""Tests of the simulator's ground-truth kinematics (:mod:`sitl.physics`)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.messages import ActuatorSetpoint, ThrottleSteeringCommand, WheelCommand
from autopilot.vehicle_model import Ackermann, DifferentialDrive, VehicleModel
from sitl.physics import Kinematics, PhysicsConfig, TruthState
from sitl.world import FLAT, Terrain

DT = 0.01
NAN = math.nan


def kinematics(
    model: VehicleModel,
    *,
    tau_s: float = 0.1,
    slip_mean: float = 0.0,
    slip_std: float = 0.0,
    seed: int = 0,
    yaw_rad: float = 0.0,
) -> Kinematics:
    config = PhysicsConfig(actuator_tau_s=tau_s, slip_mean=slip_mean, slip_std=slip_std)
    return Kinematics(model, config, np.random.default_rng(seed), yaw_rad=yaw_rad)


def wheels(left: float, right: float) -> WheelCommand:
    return WheelCommand(time_s=0.0, left_norm=left, right_norm=right)


def throttle_steering(throttle: float, steering: float) -> ThrottleSteeringCommand:
    return ThrottleSteeringCommand(time_s=0.0, throttle_norm=throttle, steering_norm=steering)


def drive(
    k: Kinematics, setpoint: ActuatorSetpoint | None, seconds: float, dt: float = DT
) -> list[TruthState]:
    """Latch ``setpoint`` and step for ``seconds``; the truth after every step."""
    k.apply(setpoint)
    out = []
    for _ in range(round(seconds / dt)):
        k.step(dt)
        out.append(k.truth())
    return out


def steering_angle(model: Ackermann, t: TruthState) -> float:
    """The front-wheel angle the kinematic bicycle implies: δ = atan(ω·L / v)."""
    return math.atan(t.yaw_rate_radps * model.wheelbase_m / t.speed_mps)


def fit_circle(points: np.ndarray) -> tuple[float, float, float]:
    """Least-squares circle through (n, e) points: centre n, centre e, radius."""
    n, e = points[:, 0], points[:, 1]
    A = np.column_stack([2.0 * n, 2.0 * e, np.ones_like(n)])
    b = n * n + e * e
    (cn, ce, c), *_ = np.linalg.lstsq(A, b, rcond=None)
    return float(cn), float(ce), float(math.sqrt(c + cn * cn + ce * ce))


# ---------------------------------------------------------------------------
# Differential drive


def test_equal_wheel_commands_drive_straight_at_the_commanded_speed() -> None:
    model = DifferentialDrive()
    k = kinematics(model)
    seconds = 2.0
    trace = drive(k, wheels(0.5, 0.5), seconds)
    v = 0.5 * model.wheel_speed_max_mps
    end = trace[-1]
    assert end.speed_mps == pytest.approx(v, abs=1e-6)
    assert end.yaw_rad == 0.0
    assert end.yaw_rate_radps == 0.0
    assert end.e_m == 0.0
    # Distance of a first-order lag's step response: v·(T − τ·(1 − e^(−T/τ))).
    tau = k.config.actuator_tau_s
    expected = v * (seconds - tau * (1.0 - math.exp(-seconds / tau)))
    assert end.n_m == pytest.approx(expected, abs=v * DT)


def test_straight_line_follows_the_heading() -> None:
    heading = math.radians(60.0)
    k = kinematics(DifferentialDrive(), yaw_rad=heading)
    end = drive(k, wheels(-0.4, -0.4), 1.5)[-1]
    # Reversing along the heading: the displacement points the opposite way.
    assert end.speed_mps == pytest.approx(-1.2, abs=1e-4)
    assert math.atan2(-end.e_m, -end.n_m) == pytest.approx(heading, abs=1e-12)
    assert end.yaw_rad == pytest.approx(heading, abs=1e-12)


@pytest.mark.parametrize("tau_s", [0.1, 0.35])
def test_drive_lag_reaches_63_percent_at_tau(tau_s: float) -> None:
    model = DifferentialDrive()
    dt = 0.001
    k = kinematics(model, tau_s=tau_s)
    trace = drive(k, wheels(1.0, 1.0), 5.0 * tau_s, dt)
    target = model.wheel_speed_max_mps
    crossed = next(t.time_s for t in trace if t.speed_mps >= (1.0 - math.exp(-1.0)) * target)
    assert crossed == pytest.approx(tau_s, abs=2.0 * dt)
    # Half a time constant is well short of it; three are well past it.
    at_half = next(t for t in trace if t.time_s >= 0.5 * tau_s - 1e-9)
    assert at_half.speed_mps == pytest.approx((1.0 - math.exp(-0.5)) * target, rel=0.01)
    at_three = next(t for t in trace if t.time_s >= 3.0 * tau_s - 1e-9)
    assert at_three.speed_mps == pytest.approx((1.0 - math.exp(-3.0)) * target, rel=0.01)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_opposite_wheel_commands_turn_in_place(sign: float) -> None:
    model = DifferentialDrive()
    k = kinematics(model)
    trace = drive(k, wheels(0.5 * sign, -0.5 * sign), 1.5)
    end = trace[-1]
    vl = 0.5 * sign * model.wheel_speed_max_mps
    vr = -vl
    # Yaw is clockwise positive: the left wheel faster turns right, ω = (vl − vr) / W.
    assert end.yaw_rate_radps == pytest.approx((vl - vr) / model.track_width_m, rel=1e-6)
    assert math.copysign(1.0, end.yaw_rate_radps) == sign
    assert end.speed_mps == 0.0
    assert max(math.hypot(t.n_m, t.e_m) for t in trace) < 1e-12
    assert end.left_wheel_m == pytest.approx(-end.right_wheel_m, abs=1e-12)


def test_positive_yaw_rate_command_turns_clockwise_through_the_mixer() -> None:
    model = DifferentialDrive()
    left, right = model.wheel_speeds(0.0, 1.0)
    assert left > right  # the convention the physics must share with the mixer
    k = kinematics(model)
    end = drive(k, model.mix(0.0, 1.0, 0.0), 2.0)[-1]
    assert end.yaw_rate_radps == pytest.approx(1.0, rel=1e-6)
    assert end.yaw_rad > 0.0
    # Driving forward (north) while turning clockwise goes east.
    k = kinematics(model)
    end = drive(k, model.mix(1.0, 0.5, 0.0), 2.0)[-1]
    assert end.e_m > 0.1
    assert end.yaw_rate_radps == pytest.approx(0.5, rel=1e-6)
    assert end.speed_mps == pytest.approx(1.0, rel=1e-6)


def test_an_arc_has_the_radius_v_over_omega() -> None:
    model = DifferentialDrive()
    k = kinematics(model)
    v, w = 1.2, 0.6
    trace = drive(k, model.mix(v, w, 0.0), 1.0 + 2.0 * math.pi / w)
    steady = np.array([(t.n_m, t.e_m) for t in trace if t.time_s > 1.0])
    _, _, radius = fit_circle(steady)
    assert radius == pytest.approx(v / w, rel=1e-4)


def test_a_constant_turn_is_integrated_along_the_arc() -> None:
    # With no lag the command holds from the first step: the circle must be centred
    # R to the right of the start (the mid-step heading makes each chord exact).
    model = DifferentialDrive()
    v, w, dt = 1.2, 0.6, 0.02
    k = kinematics(model, tau_s=1e-9)
    trace = drive(k, model.mix(v, w, 0.0), 2.0 * math.pi / w, dt)
    cn, ce, radius = fit_circle(np.array([(t.n_m, t.e_m) for t in trace]))
    assert radius == pytest.approx(v / w, rel=1e-4)
    assert math.hypot(cn, ce - v / w) < 1e-4
    end = trace[-1]
    r, turned = v / w, w * end.time_s  # about a full circle
    assert math.hypot(end.n_m - r * math.sin(turned), end.e_m - r * (1.0 - math.cos(turned))) < 1e-4
    assert end.yaw_rad == pytest.approx(turned - 2.0 * math.pi, abs=1e-9)


# ---------------------------------------------------------------------------
# Ackermann


def test_ackermann_steering_is_rate_limited() -> None:
    rate = math.radians(30.0)
    model = Ackermann(steer_rate_max_radps=rate)
    k = kinematics(model)
    drive(k, throttle_steering(0.5, 0.0), 1.0)
    trace = drive(k, throttle_steering(0.5, 1.0), 2.0)
    angles = [steering_angle(model, t) for t in trace]
    steps = np.diff([0.0, *angles])
    assert float(np.max(steps)) <= rate * DT + 1e-9
    # The lag alone would reach full lock within a few τ; the servo needs δmax / rate = 1 s.
    at = {round(t.time_s - 1.0, 6): a for t, a in zip(trace, angles, strict=True)}
    assert at[0.5] == pytest.approx(0.5 * rate, abs=math.radians(0.1))
    assert at[0.9] < 0.95 * model.steer_max_rad
    assert at[2.0] == pytest.approx(model.steer_max_rad, abs=math.radians(0.5))


def test_ackermann_fast_servo_follows_the_lag() -> None:
    # With a servo far faster than the lag, the rate limit must not bind.
    model = Ackermann(steer_rate_max_radps=math.radians(10_000.0))
    k = kinematics(model)
    drive(k, throttle_steering(0.5, 0.0), 1.0)
    trace = drive(k, throttle_steering(0.5, 1.0), 1.0)
    at_tau = next(t for t in trace if t.time_s >= 1.1 - 1e-9)
    expected = (1.0 - math.exp(-1.0)) * model.steer_max_rad
    assert steering_angle(model, at_tau) == pytest.approx(expected, rel=0.02)


@pytest.mark.parametrize("steering", [1.0, -1.0])
def test_ackermann_full_lock_turning_radius(steering: float) -> None:
    model = Ackermann()
    k = kinematics(model)
    trace = drive(k, throttle_steering(0.5, steering), 8.0)
    expected = model.wheelbase_m / math.tan(model.steer_max_rad)
    steady = [t for t in trace if t.time_s > 2.0]
    _, _, radius = fit_circle(np.array([(t.n_m, t.e_m) for t in steady]))
    assert radius == pytest.approx(expected, rel=1e-3)
    end = steady[-1]
    assert end.speed_mps / abs(end.yaw_rate_radps) == pytest.approx(expected, rel=1e-9)
    # Positive steering turns right, i.e. a clockwise (positive) yaw rate.
    assert math.copysign(1.0, end.yaw_rate_radps) == steering


def test_ackermann_speed_follows_throttle_with_the_lag() -> None:
    model = Ackermann()
    k = kinematics(model, tau_s=0.2)
    trace = drive(k, throttle_steering(-0.5, 0.0), 2.0)
    crossed = next(t.time_s for t in trace if t.speed_mps <= -(1.0 - math.exp(-1.0)) * 1.5)
    assert crossed == pytest.approx(0.2, abs=2.0 * DT)
    assert trace[-1].speed_mps == pytest.approx(-0.5 * model.speed_max_mps, rel=1e-4)
    assert trace[-1].yaw_rate_radps == 0.0


# ---------------------------------------------------------------------------
# Slip


def travelled(trace: list[TruthState]) -> float:
    n = np.array([0.0] + [t.n_m for t in trace])
    e = np.array([0.0] + [t.e_m for t in trace])
    return float(np.sum(np.hypot(np.diff(n), np.diff(e))))


def test_no_slip_encoders_read_the_distance_travelled() -> None:
    k = kinematics(DifferentialDrive())
    trace = drive(k, wheels(0.6, 0.6), 3.0)
    dist = travelled(trace)
    assert trace[-1].left_wheel_m == pytest.approx(dist, rel=1e-12)
    assert trace[-1].right_wheel_m == pytest.approx(dist, rel=1e-12)


@pytest.mark.parametrize("model", [DifferentialDrive(), Ackermann()], ids=lambda m: m.kind)
def test_mean_slip_makes_the_encoders_read_more_than_the_distance(model: VehicleModel) -> None:
    k = kinematics(model, slip_mean=0.1)
    setpoint = (
        wheels(0.6, 0.6) if isinstance(model, DifferentialDrive) else throttle_steering(0.6, 0)
    )
    trace = drive(k, setpoint, 3.0)
    dist = travelled(trace)
    assert dist > 3.0
    assert trace[-1].left_wheel_m == pytest.approx(1.1 * dist, rel=1e-9)
    assert trace[-1].right_wheel_m == pytest.approx(1.1 * dist, rel=1e-9)


@pytest.mark.parametrize("model", [DifferentialDrive(), Ackermann()], ids=lambda m: m.kind)
def test_random_slip_is_seeded_and_only_ever_over_rotates(model: VehicleModel) -> None:
    def run(seed: int) -> list[TruthState]:
        k = kinematics(model, slip_mean=0.02, slip_std=0.05, seed=seed)
        if isinstance(model, DifferentialDrive):
            return drive(k, wheels(0.6, 0.6), 3.0)
        return drive(k, throttle_steering(0.6, 0.0), 3.0)

    trace = run(3)
    dist = travelled(trace)
    end = trace[-1]
    # |N(0, σ)| has mean σ·√(2/π): about 6 % on top of the 2 % mean.
    expected = 1.0 + 0.02 + 0.05 * math.sqrt(2.0 / math.pi)
    assert end.left_wheel_m / dist == pytest.approx(expected, abs=0.01)
    assert end.right_wheel_m / dist == pytest.approx(expected, abs=0.01)
    assert min(end.left_wheel_m, end.right_wheel_m) > 1.02 * dist
    assert run(3) == trace
    assert run(4) != trace


# ---------------------------------------------------------------------------
# Bad setpoints


@pytest.mark.parametrize(
    "setpoint",
    [wheels(NAN, NAN), wheels(NAN, 0.5), wheels(0.5, NAN), wheels(math.inf, 0.5)],
    ids=["both", "left", "right", "inf"],
)
def test_non_finite_wheel_setpoint_stops_the_motors(setpoint: WheelCommand) -> None:
    k = kinematics(DifferentialDrive())
    drive(k, wheels(0.5, 0.5), 1.0)
    trace = drive(k, setpoint, 2.0)
    end = trace[-1]
    assert abs(end.speed_mps) < 1e-6
    assert abs(end.yaw_rate_radps) < 1e-6
    assert math.isfinite(end.n_m) and math.isfinite(end.yaw_rad)
    moved_in_last_second = math.hypot(end.n_m - trace[99].n_m, end.e_m - trace[99].e_m)
    assert moved_in_last_second < 1e-4


@pytest.mark.parametrize(
    "setpoint",
    [throttle_steering(NAN, 0.5), throttle_steering(0.5, NAN), throttle_steering(NAN, NAN)],
    ids=["throttle", "steering", "both"],
)
def test_non_finite_ackermann_setpoint_stops_the_motors(
    setpoint: ThrottleSteeringCommand,
) -> None:
    k = kinematics(Ackermann())
    drive(k, throttle_steering(0.5, 0.3), 1.0)
    end = drive(k, setpoint, 2.0)[-1]
    assert abs(end.speed_mps) < 1e-6
    assert math.isfinite(end.n_m) and math.isfinite(end.e_m) and math.isfinite(end.yaw_rad)


def test_none_stops_the_motors() -> None:
    k = kinematics(DifferentialDrive())
    drive(k, wheels(0.5, 0.2), 1.0)
    end = drive(k, None, 2.0)[-1]
    assert abs(end.speed_mps) < 1e-6 and abs(end.yaw_rate_radps) < 1e-6


def test_setpoints_are_clamped_to_full_scale() -> None:
    model = DifferentialDrive()
    k = kinematics(model)
    end = drive(k, wheels(5.0, 5.0), 2.0)[-1]
    assert end.speed_mps == pytest.approx(model.wheel_speed_max_mps, rel=1e-6)


@pytest.mark.parametrize(
    ("model", "setpoint"),
    [(DifferentialDrive(), throttle_steering(0.5, 0.0)), (Ackermann(), wheels(0.5, 0.5))],
    ids=["differential", "ackermann"],
)
def test_wrong_setpoint_type_for_the_frame_raises(
    model: VehicleModel, setpoint: ActuatorSetpoint
) -> None:
    k = kinematics(model)
    with pytest.raises(TypeError, match=model.kind):
        k.apply(setpoint)


# ---------------------------------------------------------------------------
# Terrain


def on(terrain: Terrain, model: VehicleModel | None = None, yaw_rad: float = 0.0) -> Kinematics:
    config = PhysicsConfig(terrain=terrain)
    return Kinematics(
        model or DifferentialDrive(), config, np.random.default_rng(0), yaw_rad=yaw_rad
    )


def test_flat_ground_leaves_the_attitude_and_height_at_zero() -> None:
    assert PhysicsConfig().terrain is FLAT
    trace = drive(on(FLAT), wheels(0.8, 0.3), 5.0)
    assert {
        (t.d_m, t.pitch_rad, t.roll_rad, t.pitch_rate_radps, t.roll_rate_radps) for t in trace
    } == {(0.0, 0.0, 0.0, 0.0, 0.0)}


def test_driving_up_a_grade_pitches_the_nose_up_and_climbs() -> None:
    grade = Terrain(grade_pct=8.0)
    k = on(grade)
    # Already standing on the slope before the first step.
    assert k.pitch_rad == pytest.approx(math.atan(0.08))
    trace = drive(k, wheels(0.5, 0.5), 4.0)
    for t in trace:
        assert t.pitch_rad == pytest.approx(math.atan(0.08))
        assert t.roll_rad == pytest.approx(0.0, abs=1e-15)
        assert t.d_m == pytest.approx(-0.08 * t.n_m)
        assert t.pitch_rate_radps == pytest.approx(0.0, abs=1e-9)
    assert trace[-1].n_m > 2.0


@pytest.mark.parametrize("model", [DifferentialDrive(), Ackermann()], ids=lambda m: m.kind)
def test_horizontal_motion_is_the_same_on_any_ground(model: VehicleModel) -> None:
    command = (
        wheels(0.9, 0.4) if isinstance(model, DifferentialDrive) else throttle_steering(0.6, 0.5)
    )
    flat = drive(on(FLAT, model), command, 10.0)
    hilly = drive(
        on(Terrain(grade_pct=6.0, hills_amplitude_m=1.0, hills_seed=3), model), command, 10.0
    )
    for a, b in zip(flat, hilly, strict=True):
        assert (a.n_m, a.e_m, a.yaw_rad, a.speed_mps) == (b.n_m, b.e_m, b.yaw_rad, b.speed_mps)
    assert len({round(t.pitch_rad, 6) for t in hilly}) > 100  # the attitude moves


def test_attitude_rates_are_the_change_over_each_step() -> None:
    terrain = Terrain(hills_amplitude_m=1.0, hills_wavelength_m=20.0, hills_seed=1)
    k = on(terrain)
    start = k.truth()
    trace = drive(k, wheels(1.0, 0.7), 20.0)
    for before, after in zip([start, *trace], trace, strict=False):
        assert after.pitch_rate_radps == pytest.approx((after.pitch_rad - before.pitch_rad) / DT)
        assert after.roll_rate_radps == pytest.approx((after.roll_rad - before.roll_rad) / DT)
        assert (after.pitch_rad, after.roll_rad) == terrain.attitude(
            after.n_m, after.e_m, after.yaw_rad
        )
        assert after.d_m == -terrain.height_m(after.n_m, after.e_m)
    assert max(abs(t.pitch_rate_radps) for t in trace) > 0.02


def test_an_undone_step_stands_the_vehicle_back_on_the_ground() -> None:
    terrain = Terrain(grade_pct=10.0, uphill_deg=45.0)
    k = on(terrain)
    drive(k, wheels(1.0, 0.2), 3.0)
    k.undo_motion(0.0, 0.0, 0.0)
    assert (k.pitch_rad, k.roll_rad) == terrain.attitude(0.0, 0.0, 0.0)
    assert k.d_m == 0.0 and k.pitch_rate_radps == 0.0 and k.roll_rate_radps == 0.0
