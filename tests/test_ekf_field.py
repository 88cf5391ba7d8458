"""The EKF (:mod:`autopilot.ekf`) on the errors of real sensors, one group of tests per
change that the field rework made: the accelerometer bias (gravity on a slope), the
declination, the learned compass deviation, the compass rejected by the GPS course, an
honest dead-reckoning covariance, no output lag, course alignment only on a straight, a
frozen GPS, a GPS without velocity at 2.5 Hz, and the GPS noise learned from the
innovations.

Every stream comes from the simulator (:class:`sitl.sensors.SensorSuite` on
:class:`sitl.physics.Kinematics`, with :class:`sitl.world.Terrain` where there is a
slope), so the truth is known at every sample. Each test measures what the change is
for, on a drive where the filter before it (commit b322083) measurably fails. All
generators are seeded; nothing reads a clock.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import cache

import numpy as np
import pytest
from numpy.typing import NDArray

from autopilot.ekf import ABIAS, DEV0, Ekf, EkfConfig
from autopilot.estimator import EstimatorEvent, EstimatorHealth
from autopilot.geodesy import GeoPoint, LocalFrame
from autopilot.magnetic import declination_rad
from autopilot.messages import GpsSample, ImuSample, SensorSample, WheelCommand, WheelSample
from autopilot.parameters import default_store
from autopilot.vehicle import build_estimator
from autopilot.vehicle_model import DifferentialDrive
from sitl.physics import Kinematics, PhysicsConfig, TruthState
from sitl.sensors import GRAVITY_MPS2, PROFILES, SensorProfile, SensorSuite
from sitl.world import FLAT, Terrain

pytestmark = pytest.mark.slow

ORIGIN = GeoPoint(lat_deg=40.95585, lon_deg=-76.8845, alt_m=140.0)
FRAME = LocalFrame(ORIGIN)
MODEL = DifferentialDrive()
DT_S = 0.02  # the IMU and wheel rate of the profiles, and the control rate
#: The consumer kit in a world without declination (the EKF is told of none).
CONSUMER = dataclasses.replace(PROFILES["consumer"], mag_declination_from_location=False)
FIELD = PROFILES["field"]
#: A 4° grade rising to the north.
SLOPE_RAD = math.radians(4.0)
SLOPE = Terrain(grade_pct=100.0 * math.tan(SLOPE_RAD), uphill_deg=0.0)

Floats = NDArray[np.float64]
#: (start time s, left m/s, right m/s) segments, in time order; left faster turns right.
Segments = tuple[tuple[float, float, float], ...]
Window = tuple[float, float]


# -- simulated drives --------------------------------------------------------------------


@dataclass(frozen=True, slots=True, kw_only=True)
class Scenario:
    """A simulated drive: sensors, ground, wheel setpoints and GPS faults."""

    profile: SensorProfile
    seed: int
    duration_s: float
    segments: Segments
    yaw_rad: float = 0.0
    terrain: Terrain = FLAT
    gps_off: tuple[Window, ...] = ()
    gps_frozen: Window | None = None


@dataclass(frozen=True, slots=True, kw_only=True)
class Tick:
    truth: TruthState
    samples: tuple[SensorSample, ...]


@cache
def simulate(sc: Scenario) -> tuple[Tick, ...]:
    """The samples of a drive at constant wheel setpoints per segment."""
    rng = np.random.default_rng(sc.seed)
    k = Kinematics(MODEL, PhysicsConfig(terrain=sc.terrain), rng, yaw_rad=sc.yaw_rad)
    suite = SensorSuite(sc.profile, FRAME, rng, ORIGIN.alt_m)
    top = MODEL.wheel_speed_max_mps
    ticks: list[Tick] = []
    for _ in range(round(sc.duration_s / DT_S)):
        now = k.time_s
        _, left, right = [s for s in sc.segments if s[0] <= now + 1e-9][-1]
        k.apply(WheelCommand(time_s=now, left_norm=left / top, right_norm=right / top))
        suite.set_gps_enabled(not any(a <= now < b for a, b in sc.gps_off))
        if sc.gps_frozen is not None:
            suite.set_gps_frozen(sc.gps_frozen[0] <= now < sc.gps_frozen[1])
        ticks.append(Tick(truth=k.truth(), samples=tuple(suite.samples(k))))
        k.step(DT_S)
    return tuple(ticks)


@dataclass(frozen=True, slots=True, kw_only=True)
class Fix:
    """A GPS sample as handled: when, the truth then, what it said, the gate's verdict."""

    time_s: float
    true_n_m: float
    true_e_m: float
    gps_n_m: float
    gps_e_m: float
    pos_test_ratio: float


@dataclass(frozen=True, slots=True, kw_only=True)
class Trace:
    """The EKF fed with a drive, cycle by cycle."""

    time_s: Floats
    truth: Floats  # n, e, yaw, speed
    pose: Floats  # the output pose: n, e, yaw, speed
    x: Floats  # the whole state
    pos_var_m2: Floats  # P_nn + P_ee
    raw_compass_rad: Floats  # atan2(-m_y, m_x) of the last IMU sample (nan before one)
    health: tuple[EstimatorHealth, ...]
    events: tuple[EstimatorEvent, ...]
    fixes: tuple[Fix, ...]
    ekf: Ekf

    def at(self, t: float) -> int:
        """Index of the first cycle at or after ``t``."""
        return int(np.searchsorted(self.time_s, t - 1e-9))

    def pos_err(self) -> Floats:
        return np.hypot(self.pose[:, 0] - self.truth[:, 0], self.pose[:, 1] - self.truth[:, 1])

    def yaw_err(self) -> Floats:
        return wrapped(self.pose[:, 2] - self.truth[:, 2])

    def texts(self, *words: str) -> list[EstimatorEvent]:
        return [e for e in self.events if all(w.lower() in e.text.lower() for w in words)]


#: What reaches the EKF instead of a sample (None: nothing).
Transform = Callable[[SensorSample], SensorSample | None]


def run(
    ticks: Sequence[Tick], config: EkfConfig | None = None, transform: Transform | None = None
) -> Trace:
    ekf = Ekf(FRAME, config)
    times, truth, pose, xs, pvar, raw = [], [], [], [], [], []
    health: list[EstimatorHealth] = []
    events: list[EstimatorEvent] = []
    fixes: list[Fix] = []
    compass = math.nan
    for tick in ticks:
        now = tick.truth.time_s
        t = tick.truth
        for sample in tick.samples:
            s = sample if transform is None else transform(sample)
            if s is None:
                continue
            ekf.handle(s)
            if isinstance(s, ImuSample):
                compass = math.atan2(-s.mag_y_ga, s.mag_x_ga)
            elif isinstance(s, GpsSample):
                gps_n, gps_e, _ = FRAME.to_ned(s.lat_deg, s.lon_deg, s.alt_m)
                fixes.append(
                    Fix(
                        time_s=s.time_s,
                        true_n_m=t.n_m,
                        true_e_m=t.e_m,
                        gps_n_m=gps_n,
                        gps_e_m=gps_e,
                        pos_test_ratio=ekf.pos_test_ratio,
                    )
                )
        ekf.note_time(now)
        events.extend(ekf.take_events())
        p = ekf.pose
        times.append(now)
        truth.append((t.n_m, t.e_m, t.yaw_rad, t.speed_mps))
        pose.append((p.n_m, p.e_m, p.yaw_rad, p.speed_mps))
        xs.append(ekf.x.copy())
        pvar.append(float(ekf.P[0, 0] + ekf.P[1, 1]))
        raw.append(compass)
        health.append(ekf.health(now))
    return Trace(
        time_s=np.array(times),
        truth=np.array(truth),
        pose=np.array(pose),
        x=np.array(xs),
        pos_var_m2=np.array(pvar),
        raw_compass_rad=np.array(raw),
        health=tuple(health),
        events=tuple(events),
        fixes=tuple(fixes),
        ekf=ekf,
    )


def wrapped(a: Floats) -> Floats:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def rms(a: Floats) -> float:
    return float(np.sqrt(np.mean(np.square(a))))


def max_step_m(trace: Trace, after_s: float) -> float:
    """The largest change of the output position from one cycle to the next."""
    i = trace.at(after_s)
    return float(np.max(np.hypot(np.diff(trace.pose[i:, 0]), np.diff(trace.pose[i:, 1]))))


def gps_rmse(fixes: Sequence[Fix], after_s: float) -> float:
    """The raw GPS error against the truth when each fix arrives."""
    errors = [
        math.hypot(f.gps_n_m - f.true_n_m, f.gps_e_m - f.true_e_m)
        for f in fixes
        if f.time_s >= after_s
    ]
    return rms(np.array(errors))


def straight(speed_mps: float = 2.0) -> Segments:
    return ((0.0, speed_mps, speed_mps),)


def warnings(trace: Trace) -> list[str]:
    return [e.text for e in trace.events if e.warning]


def rotate_compass(start_s: float, angle_rad: float) -> Transform:
    """From ``start_s`` on, the compass reads ``angle_rad`` more (a moved mount)."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)

    def transform(sample: SensorSample) -> SensorSample:
        if not isinstance(sample, ImuSample) or sample.time_s < start_s:
            return sample
        # Heading atan2(−m_y, m_x): turn the vector (m_x, −m_y) by the angle.
        mx, my = sample.mag_x_ga, sample.mag_y_ga
        return dataclasses.replace(sample, mag_x_ga=mx * c + my * s, mag_y_ga=my * c - mx * s)

    return transform


def shift_gps(start_s: float, dn_m: float) -> Transform:
    """Every GPS fix from ``start_s`` on moved ``dn_m`` north."""

    def transform(sample: SensorSample) -> SensorSample:
        if not isinstance(sample, GpsSample) or sample.time_s < start_s:
            return sample
        n, e, d = FRAME.to_ned(sample.lat_deg, sample.lon_deg, sample.alt_m)
        lat, lon, alt = FRAME.to_geodetic(n + dn_m, e, d)
        return dataclasses.replace(sample, lat_deg=lat, lon_deg=lon, alt_m=alt)

    return transform


def no_wheels(sample: SensorSample) -> SensorSample | None:
    """A rover whose encoders are not fused."""
    return None if isinstance(sample, WheelSample) else sample


# -- 1. the accelerometer bias: gravity on a slope ----------------------------------------

G_SIN_SLOPE = GRAVITY_MPS2 * math.sin(SLOPE_RAD)  # 0.684 m/s² forward, facing uphill


def test_standing_on_a_slope_the_bias_is_gravity_and_the_speed_stays_zero() -> None:
    """Facing up a 4° grade, still: the accelerometer reads g·sin 4° that is not
    acceleration. The filter before the bias state integrated it into 0.27 m/s."""
    trace = run(
        simulate(
            Scenario(
                profile=CONSUMER, seed=3, duration_s=40.0, segments=straight(0.0), terrain=SLOPE
            )
        )
    )
    assert float(np.max(np.abs(trace.pose[trace.at(5.0) :, 3]))) < 0.08
    assert float(np.max(trace.pos_err()[trace.at(5.0) :])) < 1.5
    assert trace.x[trace.at(20.0), ABIAS] == pytest.approx(G_SIN_SLOPE, abs=0.05)
    assert trace.x[-1, ABIAS] == pytest.approx(G_SIN_SLOPE, abs=0.03)


UPHILL_OUTAGE = (40.0, 50.0)


@pytest.mark.parametrize("wheels", [True, False])
def test_a_gps_outage_driving_up_a_slope_ends_within_metres(wheels: bool) -> None:
    """2 m/s up the 4° grade, GPS off for 10 s. Without the encoders the old filter
    was 40 m off at the end (its speed 7.5 m/s too high); with them 1.0–1.5 m off, its
    speed 0.25 m/s too high."""
    sc = Scenario(
        profile=CONSUMER,
        seed=3,
        duration_s=55.0,
        segments=straight(2.0),
        terrain=SLOPE,
        gps_off=(UPHILL_OUTAGE,),
    )
    trace = run(simulate(sc), transform=None if wheels else no_wheels)
    start, end = UPHILL_OUTAGE
    i_end = trace.at(end) - 1
    error_m = float(trace.pos_err()[i_end])
    speed_error = float(trace.pose[i_end, 3] - trace.truth[i_end, 3])
    print(f"wheels {wheels}: end of outage {error_m:.2f} m, speed off {speed_error:+.3f} m/s")
    if wheels:
        assert error_m < 1.0
        assert abs(speed_error) < 0.05
    else:
        assert error_m < 3.0
        assert abs(speed_error) < 0.2
    assert trace.x[trace.at(start), ABIAS] == pytest.approx(G_SIN_SLOPE, abs=0.06)
    assert trace.texts("glitch") == [] and trace.texts("reset") == []


# -- 2. declination ------------------------------------------------------------------------

DECLINATION_DEG = 10.0
#: Stand still for 10 s (GPS cannot tell the heading), then drive.
STAND_THEN_DRIVE: Segments = ((0.0, 0.0, 0.0), (10.0, 2.0, 2.0), (25.0, 2.04, 1.96))


@cache
def declination_ticks() -> tuple[Tick, ...]:
    profile = dataclasses.replace(CONSUMER, mag_declination_deg=DECLINATION_DEG)
    sc = Scenario(
        profile=profile,
        seed=11,
        duration_s=40.0,
        segments=STAND_THEN_DRIVE,
        yaw_rad=math.radians(30.0),
    )
    return simulate(sc)


def test_the_configured_declination_gives_the_true_heading_from_the_first_second() -> None:
    trace = run(declination_ticks(), EkfConfig(declination_rad=math.radians(DECLINATION_DEG)))
    err = np.degrees(trace.yaw_err()[trace.at(1.0) :])
    print(f"declination applied: largest heading error {np.max(np.abs(err)):.2f} deg")
    assert float(np.max(np.abs(err))) < 3.0
    assert abs(float(np.mean(err[: trace.at(9.0)]))) < 1.0


def test_without_the_declination_the_standing_heading_is_off_by_it() -> None:
    """The control for the test above: the compass does read 10° off."""
    trace = run(declination_ticks(), EkfConfig(declination_rad=0.0))
    err = np.degrees(trace.yaw_err()[trace.at(1.0) : trace.at(9.0)])
    assert float(np.mean(err)) == pytest.approx(-DECLINATION_DEG, abs=1.5)


def test_ekf_config_takes_the_world_magnetic_models_declination_or_compass_dec() -> None:
    year = 2026.5
    params = default_store()
    params.set("COMPASS_AUTODEC", 1)
    params.set("COMPASS_DEC", 0.3)
    expected = declination_rad(ORIGIN.lat_deg, ORIGIN.lon_deg, year)
    assert abs(math.degrees(expected)) > 5.0  # Pennsylvania: about 11° west
    assert EkfConfig.from_params(params, FRAME, year).declination_rad == pytest.approx(
        expected, abs=1e-12
    )
    seattle = LocalFrame(GeoPoint(lat_deg=47.6, lon_deg=-122.3, alt_m=50.0))
    assert EkfConfig.from_params(params, seattle, year).declination_rad == pytest.approx(
        declination_rad(47.6, -122.3, year), abs=1e-12
    )
    assert EkfConfig.from_params(params, seattle, year).declination_rad - expected > math.radians(
        20.0
    )
    estimator = build_estimator(params, FRAME, year)
    assert isinstance(estimator, Ekf)
    assert estimator.config.declination_rad == pytest.approx(expected, abs=1e-12)
    params.set("COMPASS_AUTODEC", 0)
    assert EkfConfig.from_params(params, FRAME, year).declination_rad == pytest.approx(0.3)
    assert EkfConfig.from_params(params, seattle, year).declination_rad == pytest.approx(0.3)


# -- 3. the learned compass deviation -------------------------------------------------------

#: The consumer kit with the field profile's hard and soft iron (no declination).
IRON = dataclasses.replace(
    CONSUMER, mag_hard_iron_ga=FIELD.mag_hard_iron_ga, mag_soft_iron=FIELD.mag_soft_iron
)


def loops(count: int) -> Segments:
    """Figure-eights: a right circle, a straight, a left circle, a straight, ..."""
    loop_s = 2.0 * math.pi / 0.2  # 10 m radius at 2 m/s
    segments: list[tuple[float, float, float]] = []
    t = 0.0
    for _ in range(count):
        for left, right in ((2.04, 1.96), (2.0, 2.0), (1.96, 2.04), (2.0, 2.0)):
            segments.append((t, left, right))
            t += loop_s if left != right else 8.0
    return tuple(segments)


def test_the_compass_deviation_is_learned_driving_loops() -> None:
    """Hard and soft iron worth up to 19° of heading-dependent error: after 90 s of
    figure-eights with GPS the heading is far better than the compass (the old filter,
    fusing the compass as it read, stayed 4–6° RMS off)."""
    trace = run(simulate(Scenario(profile=IRON, seed=21, duration_s=180.0, segments=loops(3))))
    i = trace.at(90.0)
    raw = wrapped(trace.raw_compass_rad[i:] - trace.truth[i:, 2])
    raw_rms, ekf_rms = np.degrees(rms(raw)), np.degrees(rms(trace.yaw_err()[i:]))
    print(
        f"compass error RMS {raw_rms:.2f} deg (max {np.degrees(np.max(np.abs(raw))):.1f}), "
        f"heading error RMS {ekf_rms:.2f} deg"
    )
    assert raw_rms > 6.0 and float(np.degrees(np.max(np.abs(raw)))) > 15.0
    assert ekf_rms < 0.25 * raw_rms
    assert float(np.degrees(np.max(np.abs(trace.yaw_err()[i:])))) < 4.0
    # The learned curve is the compass's: it explains most of the raw error.
    d0, d1, d2, d3, d4 = (trace.x[i:, k] for k in range(DEV0, DEV0 + 5))
    yaw = trace.truth[i:, 2]
    curve = d0 + d1 * np.cos(yaw) + d2 * np.sin(yaw) + d3 * np.cos(2 * yaw) + d4 * np.sin(2 * yaw)
    assert np.degrees(rms(wrapped(raw - curve))) < 0.3 * raw_rms
    assert trace.ekf.compass_in_use


# -- 4. a compass that disagrees with the GPS course -----------------------------------------

JUMP_S = 40.0
#: Straights with gentle turns between them, 2 m/s.
STRAIGHTS: Segments = (
    (0.0, 2.0, 2.0),
    (20.0, 2.02, 1.98),
    (30.0, 2.0, 2.0),
    (50.0, 1.98, 2.02),
    (60.0, 2.0, 2.0),
    (80.0, 2.02, 1.98),
    (90.0, 2.0, 2.0),
)


def test_a_compass_60_deg_off_midway_is_rejected_and_the_heading_follows_gps() -> None:
    ticks = simulate(Scenario(profile=CONSUMER, seed=31, duration_s=100.0, segments=STRAIGHTS))
    trace = run(ticks, transform=rotate_compass(JUMP_S, math.radians(60.0)))
    i = trace.at(JUMP_S)
    raw = wrapped(trace.raw_compass_rad[i:] - trace.truth[i:, 2])
    assert float(np.degrees(np.mean(raw))) == pytest.approx(60.0, abs=3.0)
    rejected = [e for e in trace.events if "compass" in e.text and "not used" in e.text]
    print([(round(e.time_s, 1), e.text) for e in rejected])
    assert rejected and all(e.warning for e in rejected)
    assert JUMP_S < rejected[0].time_s < JUMP_S + 15.0
    assert "off the GPS course" in rejected[0].text or "rejected for 10 s" in rejected[0].text
    assert trace.ekf.compass_in_use is False
    ok = [h.compass_ok for h in trace.health]
    assert all(ok[trace.at(1.0) : i])  # not before the jump
    assert not any(ok[trace.at(rejected[0].time_s + 0.1) :])
    err = np.degrees(np.abs(trace.yaw_err()[i:]))
    print(f"after the jump: heading error max {err.max():.2f} deg, RMS {rms(err):.2f} deg")
    assert float(err.max()) < 4.0 and rms(err) < 1.5


# -- 5. an honest dead-reckoning covariance ---------------------------------------------------


def curvy(seed: int, duration_s: float) -> Segments:
    """Seeded random speeds (1.5–2.5 m/s) and turn rates (±0.3 rad/s) every 3–8 s."""
    rng = np.random.default_rng(seed)
    segments: list[tuple[float, float, float]] = []
    t = 0.0
    while t < duration_s:
        v = float(rng.uniform(1.5, 2.5))
        half = float(rng.uniform(-0.3, 0.3)) * MODEL.track_width_m / 2.0
        segments.append((t, v + half, v - half))
        t += float(rng.uniform(3.0, 8.0))
    return tuple(segments)


def outages(seed: int, count: int) -> tuple[Window, ...]:
    """``count`` 10 s outages, each after 10–20 s of GPS (seeded)."""
    rng = np.random.default_rng(seed)
    windows: list[Window] = []
    t = 20.0
    for _ in range(count):
        t += float(rng.uniform(10.0, 20.0))
        windows.append((t, t + 10.0))
        t += 10.0
    return tuple(windows)


def test_dead_reckoning_errors_lie_within_three_sigma() -> None:
    """20 outages of 10 s on a curvy drive: the end error within 3σ (σ² = P_nn + P_ee)
    at least 90 % of the time (the old filter: 60 %, its σ half what it should be)."""
    windows = outages(41, 20)
    duration_s = windows[-1][1] + 5.0
    sc = Scenario(
        profile=CONSUMER,
        seed=41,
        duration_s=duration_s,
        segments=curvy(41, duration_s),
        gps_off=windows,
    )
    trace = run(simulate(sc))
    ratios = []
    for _, end in windows:
        i = trace.at(end) - 1
        ratios.append(float(trace.pos_err()[i]) / math.sqrt(float(trace.pos_var_m2[i])))
    r = np.array(ratios)
    print(
        f"end error / sigma: median {np.median(r):.2f}, max {r.max():.2f}, "
        f"within 3 sigma {np.mean(r < 3.0):.0%}"
    )
    assert float(np.mean(r < 3.0)) >= 0.9
    # The returning fix is fused, never taken for a glitch.
    assert trace.texts("glitch") == [] and trace.texts("reset") == []
    assert len(trace.texts("fused again")) == len(windows)
    assert len(trace.texts("GPS lost")) == len(windows)


# -- 6. no output lag -------------------------------------------------------------------------

NO_DRIFT = dataclasses.replace(CONSUMER, gps_drift_m=0.0)
LAG_OUTAGE = (45.0, 60.0)


@cache
def lag_trace(tau_output_s: float) -> Trace:
    sc = Scenario(
        profile=NO_DRIFT,
        seed=51,
        duration_s=70.0,
        segments=straight(2.0),
        yaw_rad=math.radians(60.0),
        gps_off=(LAG_OUTAGE,),
    )
    return run(simulate(sc), EkfConfig(tau_output_s=tau_output_s))


def first_fix_step_m(trace: Trace, after_s: float) -> float:
    """How much further than the truth the output moved in a cycle, at most, over the
    cycle that handled the first fix after ``after_s`` and the two after it (a step
    given to the output offset shows in the next cycle when EK3_TAU_OUTPUT is 0)."""
    fix = next(f for f in trace.fixes if f.time_s >= after_s)
    k = trace.at(fix.time_s)
    out = np.hypot(*np.diff(trace.pose[k - 1 : k + 3, :2], axis=0).T)
    true = np.hypot(*np.diff(trace.truth[k - 1 : k + 3, :2], axis=0).T)
    return float(np.max(out - true))


def test_steady_driving_has_no_output_lag() -> None:
    """Straight at 2 m/s: the output is the state (the old filter's output trailed it by
    up to 0.12 m), and on average on the truth along the track."""
    trace = lag_trace(1.0)
    i, j = trace.at(15.0), trace.at(LAG_OUTAGE[0])
    offset = np.hypot(*(trace.pose[i:j, :2] - trace.x[i:j, :2]).T)
    assert float(np.max(offset)) < 1e-9
    yaw = trace.truth[i:j, 2]
    along = (trace.pose[i:j, 0] - trace.truth[i:j, 0]) * np.cos(yaw) + (
        trace.pose[i:j, 1] - trace.truth[i:j, 1]
    ) * np.sin(yaw)
    print(f"mean along-track error {np.mean(along):+.3f} m")
    assert abs(float(np.mean(along))) < 0.1


def test_the_first_fix_after_an_outage_still_moves_the_output_smoothly() -> None:
    smooth, jump = lag_trace(1.0), lag_trace(0.0)
    back = LAG_OUTAGE[1]
    step, unsmoothed = first_fix_step_m(smooth, back), first_fix_step_m(jump, back)
    print(
        f"first fix back: output step beyond the motion {step:.3f} m "
        f"({unsmoothed:.3f} m with EK3_TAU_OUTPUT 0); largest step after it "
        f"{max_step_m(smooth, back):.3f} m"
    )
    assert abs(step) < 0.02
    assert abs(unsmoothed) > 3.0 * abs(step) + 0.05  # the control: the fix did move the state
    assert max_step_m(smooth, back) < 0.5
    assert smooth.texts("glitch") == []


# -- 7. course alignment only on a consistent straight ----------------------------------------

#: Out of a parking place: back out 3 s, a tight forward turn for 5 s, then straight.
PARKING_EXIT: Segments = ((0.0, -1.0, -1.0), (3.0, 1.5, 0.9), (8.0, 2.0, 2.0))
STRAIGHT_S = 8.0


@pytest.mark.parametrize("seed", [61, 62])
def test_leaving_a_parking_place_the_heading_waits_for_the_straight(seed: int) -> None:
    """EK3_SRC1_YAW = GPS: the old filter aligned from one fix while reversing, 170–180°
    off."""
    sc = Scenario(
        profile=CONSUMER,
        seed=seed,
        duration_s=25.0,
        segments=PARKING_EXIT,
        yaw_rad=math.radians(45.0),
    )
    trace = run(simulate(sc), EkfConfig(use_compass=False))
    aligned = [h.attitude_ok for h in trace.health]
    assert not any(aligned[: trace.at(STRAIGHT_S)])
    first = aligned.index(True)
    print(f"aligned {trace.time_s[first] - STRAIGHT_S:.1f} s into the straight")
    assert trace.time_s[first] < STRAIGHT_S + 6.0
    assert all(aligned[first:])
    assert float(np.degrees(np.max(np.abs(trace.yaw_err()[first:])))) < 3.0
    assert len(trace.texts("aligned from GPS course")) == 1


# -- 8. a frozen GPS --------------------------------------------------------------------------

FROZEN = (30.0, 35.0)


def test_a_frozen_gps_is_announced_and_dead_reckoned_through() -> None:
    """The receiver repeats its last fix for 5 s at 2 m/s: the old filter was pulled back
    1.6 m and announced a glitch."""
    sc = Scenario(
        profile=CONSUMER,
        seed=71,
        duration_s=50.0,
        segments=((0.0, 2.0, 2.0), (10.0, 2.02, 1.98)),
        gps_frozen=FROZEN,
    )
    trace = run(simulate(sc))
    reference = run(simulate(dataclasses.replace(sc, gps_frozen=None)))
    frozen = trace.texts("GPS frozen")
    assert len(frozen) == 1 and frozen[0].warning
    assert FROZEN[0] < frozen[0].time_s < FROZEN[0] + 1.0
    apart = np.hypot(*(trace.pose[:, :2] - reference.pose[:, :2]).T)
    print(f"frozen GPS: at most {apart.max():.2f} m from the run without the fault")
    assert float(np.max(apart)) < 0.8
    assert float(np.max(trace.pos_err()[trace.at(FROZEN[0]) :])) < 2.0
    # Unfrozen: fused again at once, no glitch, no reset, back on the reference.
    assert len(trace.texts("moving again")) == 1
    back = trace.texts("fused again")
    assert len(back) == 1 and FROZEN[1] <= back[0].time_s < FROZEN[1] + 0.5
    assert trace.texts("glitch") == [] and trace.texts("reset") == []
    assert trace.ekf.glitches == 0 and trace.ekf.resets == 0
    assert trace.ekf.gps_stale_events == 1
    assert float(apart[-1]) < 0.1


ONE_HZ = dataclasses.replace(CONSUMER, gps_rate_hz=1.0)


@pytest.mark.parametrize("seed", [72, 73, 74])
def test_a_receiver_holding_a_standing_cars_position_is_not_called_frozen(seed: int) -> None:
    """A car without wheel odometry drives 10 s, then stands while its 1 Hz receiver
    holds one position (a receiver's static hold). The speed left from the
    accelerometer alone is noise within its own uncertainty, not travel: the old filter
    counted it as a metre driven, called the receiver frozen and dead-reckoned."""
    sc = Scenario(
        profile=ONE_HZ,
        seed=seed,
        duration_s=60.0,
        segments=((0.0, 2.0, 2.0), (10.0, 0.0, 0.0)),
        gps_frozen=(15.0, 60.0),
    )
    trace = run(simulate(sc), transform=no_wheels)
    assert trace.texts("GPS frozen") == [] and trace.texts("GPS lost") == []
    assert all(h.pos_abs_ok for h in trace.health[trace.at(15.0) :])


def test_a_frozen_receiver_of_a_car_without_wheels_is_still_caught() -> None:
    """The control: the same car driving on at 2 m/s while the receiver repeats itself."""
    sc = Scenario(
        profile=ONE_HZ,
        seed=72,
        duration_s=40.0,
        segments=((0.0, 2.0, 2.0),),
        gps_frozen=FROZEN,
    )
    trace = run(simulate(sc), transform=no_wheels)
    frozen = trace.texts("GPS frozen")
    assert len(frozen) == 1 and FROZEN[0] < frozen[0].time_s < FROZEN[0] + 2.0


def compose(*transforms: Transform) -> Transform:
    def each(sample: SensorSample) -> SensorSample | None:
        out: SensorSample | None = sample
        for transform in transforms:
            if out is None:
                return None
            out = transform(out)
        return out

    return each


def imu_silent(start_s: float, end_s: float) -> Transform:
    """The IMU's samples dropped over [start, end): a logger's or a serial link's gap."""

    def drop(sample: SensorSample) -> SensorSample | None:
        silent = isinstance(sample, ImuSample) and start_s <= sample.time_s < end_s
        return None if silent else sample

    return drop


@pytest.mark.parametrize("silent_s", [1.0, 2.0, 4.0])
def test_a_silent_imu_is_bridged_at_the_speed_and_turn_it_had(silent_s: float) -> None:
    """A car without wheel odometry at 2–3 m/s on a gentle turn, the GPS still coming,
    loses its IMU for up to 4 s. The state was held where the IMU stopped (no step
    over 0.5 s was predicted) and each fix in the silence fused against it: 2.7, 4.7
    and 10 m off after 1, 2 and 4 s (on the WID car, 2 s ended in a glitch and a
    reset to GPS)."""
    sc = Scenario(
        profile=CONSUMER, seed=75, duration_s=50.0, segments=((0.0, 2.5, 2.5), (10.0, 3.0, 2.9))
    )
    trace = run(simulate(sc), transform=compose(no_wheels, imu_silent(30.0, 30.0 + silent_s)))
    assert trace.texts("glitch") == [] and trace.texts("reset") == []
    assert trace.ekf.imu_gaps >= 1
    after = trace.pos_err()[trace.at(30.0 + silent_s) :]
    print(f"{silent_s:.0f} s of IMU silence: at most {after.max():.2f} m off after it")
    assert float(np.max(after)) < 2.0


# -- 9. a GPS without velocity, at 2.5 Hz -----------------------------------------------------

POSITION_ONLY = dataclasses.replace(CONSUMER, gps_velocity=False, gps_rate_hz=2.5)


def test_a_gps_without_velocity_at_2_5_hz() -> None:
    """Standing 3 s, then speeds of 1–2.5 m/s with turns: the old filter fused the
    receiver's zero velocity fields as a standing vehicle (speed 0.25 m/s RMS off,
    position worse than the GPS's own)."""
    segments: Segments = (
        (0.0, 0.0, 0.0),
        (3.0, 2.0, 2.0),
        (15.0, 2.04, 1.96),
        (30.0, 1.0, 1.0),
        (40.0, 1.48, 1.52),
        (50.0, 2.5, 2.5),
    )
    trace = run(
        simulate(Scenario(profile=POSITION_ONLY, seed=81, duration_s=60.0, segments=segments))
    )
    assert trace.health[trace.at(1.0)].initialized
    assert not any(f.time_s < 0 for f in trace.fixes) and len(trace.fixes) >= 145  # 2.5 Hz
    speed_err = trace.pose[trace.at(1.0) :, 3] - trace.truth[trace.at(1.0) :, 3]
    i = trace.at(10.0)
    pos, gps = rms(trace.pos_err()[i:]), gps_rmse(trace.fixes, 10.0)
    print(
        f"speed error RMS {rms(speed_err):.3f} m/s (max {np.max(np.abs(speed_err)):.2f}); "
        f"position RMS {pos:.2f} m, GPS {gps:.2f} m"
    )
    assert rms(speed_err) < 0.08 and float(np.max(np.abs(speed_err))) < 0.3
    assert pos < 0.8 * gps
    assert trace.texts("glitch") == [] and trace.texts("speed reset") == []


# -- 10. the GPS noise learned from the innovations -------------------------------------------

RTK = dataclasses.replace(CONSUMER, gps_noise_m=0.02, gps_drift_m=0.0)
RTK_JUMP_S = 40.0


def noise_scenario(profile: SensorProfile) -> Scenario:
    return Scenario(
        profile=profile, seed=91, duration_s=60.0, segments=((0.0, 2.0, 2.0), (20.0, 2.02, 1.98))
    )


def test_an_rtk_gps_is_followed_to_centimetres() -> None:
    """2 cm of receiver noise, EK3_POSNE_M_NSE left at 0.7 m: the old filter, believing
    0.7 m, stayed 13 cm RMS off."""
    trace = run(simulate(noise_scenario(RTK)))
    assert EkfConfig().gps_pos_noise_m == 0.7
    i = trace.at(20.0)
    err = trace.pos_err()[i:]
    assert rms(err) < 0.04 and float(err.max()) < 0.08
    learned = math.sqrt(trace.ekf._pos_var_m2)
    print(
        f"RTK: error RMS {rms(err) * 100:.1f} cm, max {err.max() * 100:.1f} cm; "
        f"learned noise {learned:.3f} m"
    )
    assert learned < 0.1


def test_a_consumer_gps_keeps_the_parameters_noise() -> None:
    trace = run(simulate(noise_scenario(CONSUMER)))
    assert math.sqrt(trace.ekf._pos_var_m2) == pytest.approx(0.7, abs=0.02)


def test_a_half_metre_rtk_jump_is_not_a_glitch() -> None:
    trace = run(simulate(noise_scenario(RTK)), transform=shift_gps(RTK_JUMP_S, 0.5))
    after = [f for f in trace.fixes if f.time_s >= RTK_JUMP_S]
    assert after and all(f.pos_test_ratio < 1.0 for f in after)
    assert trace.ekf.glitches == 0 and trace.texts("glitch") == []
    k = trace.at(RTK_JUMP_S + 5.0)
    moved = math.hypot(
        trace.pose[k, 0] - trace.truth[k, 0] - 0.5, trace.pose[k, 1] - trace.truth[k, 1]
    )
    assert moved < 0.08  # on the receiver's new position
    assert math.sqrt(trace.ekf._pos_var_m2) < 0.1  # learned small, yet the gate stayed wide
