"""The seed report's angle/bias Kalman filter (:mod:`autopilot.seed_kalman`).

(a) Reference comparisons on one seeded input stream: the class against
    filterpy's ``KalmanFilter`` (to 1e-9 at every step), against TKJ's
    ``Kalman.cpp`` written out here (bit for bit), and the report's literal
    transcription against filterpy (it must *differ*: the docstring's claim).
(b) Behaviour: bias convergence, heading wrap, rejected inputs, config checks.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot.seed_kalman import AngleBiasConfig, AngleBiasKalman

Step = tuple[float, float, float]  # (measured angle deg, gyro rate deg/s, dt s)
Cov = tuple[tuple[float, float], tuple[float, float]]

TOL = 1e-9
N_STEPS = 2500
DT_S = 0.02
GYRO_BIAS_DEGPS = 2.0
GYRO_NOISE_DEGPS = 0.3
ANGLE_NOISE_DEG = math.sqrt(AngleBiasConfig().r_measure)


def wrap180(angle_deg: float) -> float:
    """Roughly into [-180, 180): for comparing headings, written apart from the module's."""
    return (angle_deg + 180.0) % 360.0 - 180.0


def simulate(
    seed: int,
    n: int = N_STEPS,
    *,
    vary_dt: bool = False,
    start_deg: float = 30.0,
    mean_rate_degps: float = 5.0,
) -> tuple[list[Step], list[float]]:
    """A heading swinging on a sine over a steady turn, seen by a biased gyro and a noisy compass.

    Returns the steps and the true (unwrapped) angle after each one.
    """
    rng = np.random.default_rng(seed)
    t_s = 0.0
    theta_deg = start_deg
    steps: list[Step] = []
    truth: list[float] = []
    for _ in range(n):
        # Varying dt: jitter around 50 Hz plus the odd dropped frame.
        dt = DT_S
        if vary_dt:
            dt = float(rng.uniform(0.005, 0.04))
            if rng.random() < 0.02:
                dt = float(rng.uniform(0.1, 0.3))
        # Integrate the true rate exactly over the step so truth and gyro agree.
        omega_mid = mean_rate_degps + 20.0 * math.sin(0.5 * (t_s + dt / 2.0))
        theta_deg += mean_rate_degps * dt - 40.0 * (
            math.cos(0.5 * (t_s + dt)) - math.cos(0.5 * t_s)
        )
        t_s += dt
        gyro = omega_mid + GYRO_BIAS_DEGPS + float(rng.normal(0.0, GYRO_NOISE_DEGPS))
        z = theta_deg + float(rng.normal(0.0, ANGLE_NOISE_DEG))
        steps.append((z, gyro, dt))
        truth.append(theta_deg)
    return steps, truth


def filterpy_reference(config: AngleBiasConfig) -> Any:
    """filterpy's KalmanFilter with the module's H and R, x0 = 0 and P0 = 0."""
    kf = KalmanFilter(dim_x=2, dim_z=1)
    kf.x = np.zeros((2, 1))
    kf.P = np.zeros((2, 2))
    kf.H = np.array([[1.0, 0.0]])
    kf.R = np.array([[config.r_measure]])
    return kf


def filterpy_step(kf: Any, config: AngleBiasConfig, step: Step) -> None:
    """One predict/correct; F, B and Q depend on dt, so they are set every step.

    P is set once, at P0: setting it every step would copy the answer in.
    """
    z, rate, dt = step
    kf.F = np.array([[1.0, -dt], [0.0, 1.0]])
    kf.B = np.array([[dt], [0.0]])
    kf.Q = np.diag([config.q_angle * dt, config.q_bias * dt])
    kf.predict(u=rate)
    kf.update(z)


def state_of(f: AngleBiasKalman) -> tuple[float, float, float, Cov, int]:
    return (f.angle_deg, f.bias_degps, f.rate_degps, f.P, f.rejected)


def transcription(
    steps: list[Step], config: AngleBiasConfig, *, temporaries: bool
) -> Iterator[tuple[float, float, list[list[float]]]]:
    """getAngle, line for line: TKJ's Kalman.cpp, or the report's V.B (``temporaries=False``)."""
    Q_angle, Q_bias, R_measure = config.q_angle, config.q_bias, config.r_measure
    angle = 0.0
    bias = 0.0
    P = [[0.0, 0.0], [0.0, 0.0]]
    for newAngle, newRate, dt in steps:
        rate = newRate - bias
        angle += dt * rate
        P[0][0] += dt * (dt * P[1][1] - P[0][1] - P[1][0] + Q_angle)
        P[0][1] -= dt * P[1][1]
        P[1][0] -= dt * P[1][1]
        P[1][1] += Q_bias * dt
        S = P[0][0] + R_measure
        K = [P[0][0] / S, P[1][0] / S]
        y = newAngle - angle
        angle += K[0] * y
        bias += K[1] * y
        if temporaries:
            P00_temp = P[0][0]
            P01_temp = P[0][1]
            P[0][0] -= K[0] * P00_temp
            P[0][1] -= K[0] * P01_temp
            P[1][0] -= K[1] * P00_temp
            P[1][1] -= K[1] * P01_temp
        else:
            P[0][0] -= K[0] * P[0][0]
            P[0][1] -= K[0] * P[0][1]
            P[1][0] -= K[1] * P[0][0]
            P[1][1] -= K[1] * P[0][1]
        yield angle, bias, [row[:] for row in P]


# ---------------------------------------------------------------------------
# (a) Reference comparisons
# ---------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("vary_dt", [False, True], ids=["dt=0.02", "varying-dt"])
@pytest.mark.parametrize("seed", [1, 2])
def test_matches_filterpy_kalman_filter(seed: int, vary_dt: bool) -> None:
    config = AngleBiasConfig()
    steps, _ = simulate(seed, vary_dt=vary_dt)
    f = AngleBiasKalman(config)
    kf = filterpy_reference(config)
    for k, step in enumerate(steps):
        returned = f.update(*step)
        filterpy_step(kf, config, step)
        assert returned == f.angle_deg
        assert f.angle_deg == pytest.approx(float(kf.x[0, 0]), rel=0, abs=TOL), k
        assert f.bias_degps == pytest.approx(float(kf.x[1, 0]), rel=0, abs=TOL), k
        np.testing.assert_allclose(np.array(f.P), kf.P, rtol=0, atol=TOL, err_msg=f"step {k}")
    assert f.rejected == 0
    # The stream must exercise the filter: many turns of angle, a learnt bias.
    assert abs(f.angle_deg) > 100.0
    assert f.bias_degps == pytest.approx(GYRO_BIAS_DEGPS, abs=0.2)


def test_matches_tkj_kalman_cpp_bit_for_bit() -> None:
    config = AngleBiasConfig()
    steps, _ = simulate(3, vary_dt=True)
    f = AngleBiasKalman(config)
    for step, (angle, bias, P) in zip(
        steps, transcription(steps, config, temporaries=True), strict=True
    ):
        f.update(*step)
        ours = (f.angle_deg, f.bias_degps, f.P)
        assert ours == (angle, bias, ((P[0][0], P[0][1]), (P[1][0], P[1][1])))


def test_report_transcription_is_not_the_kalman_update() -> None:
    """The report's V.B lacks the temporaries: its P is not the KF covariance."""
    config = AngleBiasConfig()
    steps, _ = simulate(1)
    kf = filterpy_reference(config)
    max_dp = max_asym = max_dangle = max_dbias = 0.0
    for step, (angle, bias, P) in zip(
        steps, transcription(steps, config, temporaries=False), strict=True
    ):
        filterpy_step(kf, config, step)
        max_dp = max(max_dp, float(np.max(np.abs(np.array(P) - kf.P))))
        max_asym = max(max_asym, abs(P[0][1] - P[1][0]))
        max_dangle = max(max_dangle, abs(angle - float(kf.x[0, 0])))
        max_dbias = max(max_dbias, abs(bias - float(kf.x[1, 0])))
    # Thousands of times the 1e-9 the module meets: a different recursion, not rounding.
    assert max_dp > 1e-6
    assert max_asym > 1e-6  # a covariance is symmetric; this P is not
    assert max_dangle > 1e-3
    assert max_dbias > 1e-3


# ---------------------------------------------------------------------------
# (b) Behaviour
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [4, 5, 6])
def test_bias_converges_and_angle_error_stays_small(seed: int) -> None:
    steps, truth = simulate(seed, 3000, start_deg=10.0, mean_rate_degps=0.0)
    f = AngleBiasKalman()
    f.set_angle(10.0)
    errors = []
    for k, (step, theta) in enumerate(zip(steps, truth, strict=True)):
        f.update(*step)
        errors.append(abs(f.angle_deg - theta))
        if k >= 2000:  # after 40 s
            assert f.bias_degps == pytest.approx(GYRO_BIAS_DEGPS, abs=0.1), k
    assert max(errors) < 4.0  # while the bias is being learnt
    assert max(errors[1500:]) < 0.3
    # Gyro integration alone would be a minute of 2 °/s bias off by now.
    gyro_only = 10.0 + sum(rate * dt for _, rate, dt in steps)
    assert abs(gyro_only - truth[-1]) > 100.0


def test_wrap_heading_crosses_180_without_a_swing() -> None:
    # Start at 150° turning at 20 ± 20 °/s, never backwards: crosses 180° once.
    steps, truth = simulate(7, 600, start_deg=150.0, mean_rate_degps=20.0)
    compass = [(wrap180(z), rate, dt) for z, rate, dt in steps]
    assert any(z > 170.0 for z, _, _ in compass) and any(z < -170.0 for z, _, _ in compass)

    f = AngleBiasKalman(wrap=True)
    f.set_angle(150.0)
    plain = AngleBiasKalman()
    plain.set_angle(150.0)
    worst_wrapped = worst_plain = 0.0
    for step, theta in zip(compass, truth, strict=True):
        f.update(*step)
        plain.update(*step)
        assert -180.0 <= f.angle_deg < 180.0
        worst_wrapped = max(worst_wrapped, abs(wrap180(f.angle_deg - theta)))
        worst_plain = max(worst_plain, abs(wrap180(plain.angle_deg - theta)))
    assert worst_wrapped < 3.0
    # Without wrap the filter chases the 360° jump through every heading in between.
    assert worst_plain > 90.0


def test_wrap_equals_the_plain_filter_on_the_unwrapped_heading() -> None:
    """The wrapped filter on a compass in [0, 360) is the plain one on the continuous angle."""
    steps, _ = simulate(8, vary_dt=True, mean_rate_degps=50.0)  # about nine turns
    compass = [(z % 360.0, rate, dt) for z, rate, dt in steps]
    wrapped = AngleBiasKalman(wrap=True)
    plain = AngleBiasKalman()
    for step_c, step_u in zip(compass, steps, strict=True):
        wrapped.update(*step_c)
        plain.update(*step_u)
        assert -180.0 <= wrapped.angle_deg < 180.0
        assert wrap180(wrapped.angle_deg - plain.angle_deg) == pytest.approx(0.0, abs=TOL)
        assert wrapped.bias_degps == pytest.approx(plain.bias_degps, rel=0, abs=TOL)
        assert wrapped.P == plain.P  # P does not depend on the measurements
    assert abs(plain.angle_deg) > 3000.0


@pytest.mark.slow
@settings(max_examples=300, deadline=None)
@given(st.floats(min_value=-1e9, max_value=1e9))
def test_wrap_set_angle_lands_in_range_and_keeps_the_heading(angle_deg: float) -> None:
    f = AngleBiasKalman(wrap=True)
    f.set_angle(angle_deg)
    assert -180.0 <= f.angle_deg < 180.0
    assert wrap180(f.angle_deg - angle_deg) == pytest.approx(0.0, abs=1e-6)


@pytest.mark.parametrize(
    ("angle_deg", "expected_deg"),
    [
        (180.0, -180.0),
        (-180.0, -180.0),
        (190.0, -170.0),
        (-190.0, 170.0),
        (540.0, -180.0),
        (math.nextafter(-180.0, -math.inf), 180.0 - 2**-45),
        (math.nextafter(180.0, 0.0), math.nextafter(180.0, 0.0)),
    ],
)
def test_wrap_edges(angle_deg: float, expected_deg: float) -> None:
    f = AngleBiasKalman(wrap=True)
    f.set_angle(angle_deg)
    assert f.angle_deg == expected_deg
    assert AngleBiasKalman().angle_deg == 0.0


def test_start_state_and_rate_is_the_unbiased_rate() -> None:
    f = AngleBiasKalman()
    assert state_of(f) == (0.0, 0.0, 0.0, ((0.0, 0.0), (0.0, 0.0)), 0)
    assert f.wrap is False
    f.set_angle(12.5)
    assert f.angle_deg == 12.5
    for step in simulate(9, 200)[0]:
        bias_before = f.bias_degps
        f.update(*step)
        assert f.rate_degps == step[1] - bias_before
    with pytest.raises(ValueError, match="angle_deg"):
        f.set_angle(math.nan)


BAD_INPUTS = [
    (math.nan, 1.0, DT_S),
    (math.inf, 1.0, DT_S),
    (-math.inf, 1.0, DT_S),
    (10.0, math.nan, DT_S),
    (10.0, math.inf, DT_S),
    (10.0, 1.0, math.nan),
    (10.0, 1.0, math.inf),
    (10.0, 1.0, 0.0),
    (10.0, 1.0, -0.0),
    (10.0, 1.0, -DT_S),
    # Finite, but the result would overflow: the angle, then P (dt²·P₁₁).
    (1e308, -1e308, 1e10),
    (10.0, 1.0, 1e200),
]


@pytest.mark.parametrize("wrap", [False, True])
@pytest.mark.parametrize("bad", BAD_INPUTS)
def test_rejected_inputs_leave_the_state_unchanged(bad: Step, wrap: bool) -> None:
    f = AngleBiasKalman(wrap=wrap)
    f.set_angle(20.0)
    for step in simulate(10, 100)[0]:
        f.update(*step)
    angle, bias, rate, P, rejected = state_of(f)
    assert f.update(*bad) == angle
    assert state_of(f) == (angle, bias, rate, P, rejected + 1)
    # And the filter carries on.
    f.update(angle, rate + bias, DT_S)
    assert f.rejected == rejected + 1
    assert math.isfinite(f.angle_deg)


any_float = st.floats(allow_nan=True, allow_infinity=True)
steps_strategy = st.lists(
    st.one_of(
        st.tuples(any_float, any_float, any_float),
        st.tuples(
            st.floats(-720.0, 720.0), st.floats(-500.0, 500.0), st.floats(1e-4, 1.0)
        ),  # sane steps, so the state gets somewhere between the wild ones
    ),
    max_size=60,
)


@pytest.mark.slow
@settings(max_examples=400, deadline=None)
@given(steps_strategy, st.booleans())
def test_arbitrary_floats_never_make_the_state_non_finite(steps: list[Step], wrap: bool) -> None:
    f = AngleBiasKalman(wrap=wrap)
    for z, rate, dt in steps:
        before = state_of(f)
        returned = f.update(z, rate, dt)
        after = state_of(f)
        assert returned == f.angle_deg
        assert all(math.isfinite(v) for v in (f.angle_deg, f.bias_degps, f.rate_degps))
        assert all(math.isfinite(p) for row in f.P for p in row)
        if wrap:
            assert -180.0 <= f.angle_deg < 180.0
        valid_input = all(math.isfinite(v) for v in (z, rate, dt)) and dt > 0.0
        if not valid_input or after[4] == before[4] + 1:
            assert after == (*before[:4], before[4] + 1)
        else:
            assert after[4] == before[4]


# ---------------------------------------------------------------------------
# Config
# ---------------------------------------------------------------------------


def test_config_defaults_are_the_reports() -> None:
    config = AngleBiasConfig()
    assert (config.q_angle, config.q_bias, config.r_measure) == (0.001, 0.0001, 0.11)
    assert AngleBiasKalman().config == config
    assert AngleBiasConfig(q_angle=0.0, q_bias=0.0, r_measure=1e-9).q_angle == 0.0


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("q_angle", -1e-9),
        ("q_angle", math.nan),
        ("q_angle", math.inf),
        ("q_bias", -1.0),
        ("q_bias", math.nan),
        ("q_bias", math.inf),
        ("r_measure", 0.0),
        ("r_measure", -0.11),
        ("r_measure", math.nan),
        ("r_measure", math.inf),
    ],
)
def test_config_rejects_bad_values(field: str, value: float) -> None:
    with pytest.raises(ValueError, match=field):
        AngleBiasConfig(**{field: value})


def test_config_is_frozen_and_keyword_only() -> None:
    config = AngleBiasConfig()
    with pytest.raises(dataclasses.FrozenInstanceError):
        config.q_angle = 1.0  # type: ignore[misc]
    with pytest.raises(TypeError):
        AngleBiasConfig(0.001, 0.0001, 0.11)  # type: ignore[call-arg]
