"""Replay a recording through the vehicle's estimator, and measure it.

:func:`replay` builds the estimator as the vehicle does, optionally withholds or spoils
the GPS (:class:`ReplayOptions`), and measures the output against a reference, outages
and dead reckoning included (:class:`ReplayResult`). See docs/replay.md.
"""

from __future__ import annotations

import csv
import io
import itertools
import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TypeVar

import numpy as np
from numpy.typing import NDArray

from autopilot.angles import wrap_pi
from autopilot.estimator import EstimatorEvent, declination_of
from autopilot.geodesy import GeoPoint, LocalFrame
from autopilot.magnetic import OLDEST_MODEL_YEAR, decimal_year
from autopilot.messages import GpsFixType, GpsSample, ImuSample, SensorSample, WheelSample
from autopilot.orientation import board_rotation
from autopilot.parameters import ParameterStore, default_store
from autopilot.vehicle import build_estimator
from sitl.noise import gauss_markov
from sitl.recordings import Recording, RecordingError
from sitl.sensors import PROFILES

#: Heading against the GPS course: only above this speed (or half the top speed of
#: a slow vehicle), on straights, over the last 80 % of the log.
COURSE_SPEED_MPS = 2.0
COURSE_BASELINE_M = 3.0
COURSE_STRAIGHT_RAD = math.radians(3.0)


@dataclass(frozen=True, slots=True, kw_only=True)
class ReplayOptions:
    """What to change before the replay (docs/replay.md, options)."""

    params: dict[str, float] = field(default_factory=dict)
    outages: tuple[tuple[float, float], ...] = ()
    gps_error: str | None = None
    seed: int = 0
    #: Keep only the fixes of a receiver this slow (Hz); None keeps every fix.
    gps_rate_hz: float | None = None
    reference: Path | None = None  # None: the recording's own GPS


@dataclass(frozen=True, slots=True, kw_only=True)
class Track:
    """Per IMU sample: time, output n/e/yaw/speed, position sigma and the
    position, velocity and heading test ratios (arrays)."""

    t: NDArray[np.float64]
    n: NDArray[np.float64]
    e: NDArray[np.float64]
    yaw: NDArray[np.float64]
    speed: NDArray[np.float64]
    sigma: NDArray[np.float64]
    pos_ratio: NDArray[np.float64]
    vel_ratio: NDArray[np.float64]
    yaw_ratio: NDArray[np.float64]


@dataclass(frozen=True, slots=True, kw_only=True)
class ReplayResult:
    """The replay's metrics, the track, the GPS input and reference, and the events."""

    metrics: dict[str, object]
    track: Track
    gps_input: NDArray[np.float64]  # rows: t, n, e
    reference: NDArray[np.float64]  # rows: t, n, e
    events: list[EstimatorEvent]
    outages: tuple[tuple[float, float], ...]
    #: GPS1_DELAY_MS in seconds: each reference position is compared with the output then.
    delay_s: float

    @property
    def warnings(self) -> list[EstimatorEvent]:
        """The events the estimator gave as warnings (a vehicle's WARNING texts)."""
        return [event for event in self.events if event.warning]


#: Of a slower receiver's period, how long after a kept report the next one may come.
KEEP_SHARE = 0.9


def parameter_store(overrides: dict[str, float]) -> ParameterStore:
    """The vehicle's parameters with ``overrides`` set (checked as a ground station's)."""
    store = default_store()
    for name, value in overrides.items():
        if name not in store:
            raise RecordingError(f"unknown parameter {name}")
        try:
            store.set(name, value)
        except ValueError as exc:
            raise RecordingError(str(exc)) from None
    return store


def replay(recording: Recording, options: ReplayOptions) -> ReplayResult:
    """Run the vehicle's estimator over ``recording`` (see the module docstring)."""
    params = parameter_store(options.params)
    fixes = [s for s in recording.samples if isinstance(s, GpsSample) and _fixed(s)]
    if not fixes:
        raise RecordingError(f"{recording.source}: no GPS fix in the recording")
    if not any(isinstance(s, ImuSample) for s in recording.samples):
        raise RecordingError(f"{recording.source}: no IMU samples: a replay needs the IMU")
    first = fixes[0]
    frame = LocalFrame(GeoPoint(lat_deg=first.lat_deg, lon_deg=first.lon_deg, alt_m=first.alt_m))
    # The date for the world magnetic model; a log stamped before the oldest model (a
    # lockstep run's, stamped from the epoch) has none, as the vehicle had none.
    year = decimal_year(recording.start_unix_s) if recording.start_unix_s is not None else None
    if year is not None and year < OLDEST_MODEL_YEAR:
        year = None
    estimator = build_estimator(params, frame, year)
    delay_s = params["GPS1_DELAY_MS"] / 1000.0
    own = _own_reference(fixes, frame)
    reference = _reference_file(options.reference, frame) if options.reference is not None else own
    # The IMU's samples in the body frame, as the vehicle turns them (AHRS_ORIENTATION).
    rotation = board_rotation(params["AHRS_ORIENTATION"])
    taken = (
        recording.samples if rotation is None else tuple(rotation.samples(list(recording.samples)))
    )
    flipped = _gyro_against_course(own, taken)
    if flipped is not None:
        raise RecordingError(f"{recording.source}: {flipped}")
    samples = _gps_input(taken, options, frame)
    if not any(isinstance(s, GpsSample) and _fixed(s) for s in samples):
        raise RecordingError(f"{recording.source}: the GPS outages withhold every fix")
    end_s = recording.samples[-1].time_s
    for start, duration in options.outages:
        if not (0.0 <= start < end_s):
            raise RecordingError(
                f"--gps-outage {start:g}:{duration:g} starts outside the log (0 to {end_s:.1f} s)"
            )

    imu_count = sum(1 for s in samples if isinstance(s, ImuSample))
    t = np.empty(imu_count)
    n = np.empty(imu_count)
    e = np.empty(imu_count)
    yaw = np.empty(imu_count)
    speed = np.empty(imu_count)
    sigma = np.empty(imu_count)
    pos_ratio = np.empty(imu_count)
    vel_ratio = np.empty(imu_count)
    yaw_ratio = np.empty(imu_count)
    gps_rows: list[tuple[float, float, float]] = []
    events: list[EstimatorEvent] = []
    imu_s = gps_s = 0.0
    gps_count = 0
    k = 0
    nonfinite = 0
    initialised = False
    returns: dict[int, bool] = {}  # outage index → first fix after it was fused
    pending = list(range(len(options.outages)))
    for s in samples:
        if isinstance(s, GpsSample):
            ok = _fixed(s)
            if ok:
                gps_rows.append((s.time_s, *frame.to_ned(s.lat_deg, s.lon_deg, s.alt_m)[:2]))
            t0 = time.perf_counter()
            estimator.handle(s)
            gps_s += time.perf_counter() - t0
            gps_count += 1
            if ok:
                for i in list(pending):
                    start, duration = options.outages[i]
                    if s.time_s >= start + duration:
                        returns[i] = estimator.gps_age_s(s.time_s) <= 1e-9
                        pending.remove(i)
        elif isinstance(s, ImuSample):
            t0 = time.perf_counter()
            estimator.handle(s)
            estimator.note_time(s.time_s)
            imu_s += time.perf_counter() - t0
            pose = estimator.pose
            health = estimator.health(s.time_s)
            initialised = initialised or health.initialized
            t[k] = s.time_s
            n[k], e[k], yaw[k], speed[k] = pose.n_m, pose.e_m, pose.yaw_rad, pose.speed_mps
            sigma[k] = math.sqrt(max(0.0, health.pos_var_m2))
            pos_ratio[k], vel_ratio[k] = health.pos_test_ratio, health.vel_test_ratio
            yaw_ratio[k] = health.yaw_test_ratio
            if not all(map(math.isfinite, (pose.n_m, pose.e_m, pose.yaw_rad, pose.speed_mps))):
                nonfinite += 1
            k += 1
        else:
            estimator.handle(s)
        events += estimator.take_events()
    if not initialised:
        raise RecordingError(_never_initialised(recording, params))
    antenna = (params["GPS1_POS_X"], params["GPS1_POS_Y"])
    if any(antenna):
        # The GPS and the reference measured the antenna: the track follows it too.
        n, e = _moved(n, e, yaw, antenna)
    track = Track(
        t=t,
        n=n,
        e=e,
        yaw=yaw,
        speed=speed,
        sigma=sigma,
        pos_ratio=pos_ratio,
        vel_ratio=vel_ratio,
        yaw_ratio=yaw_ratio,
    )
    gps_input = np.array(gps_rows) if gps_rows else np.empty((0, 3))
    metrics = _metrics(
        recording=recording,
        track=track,
        reference=reference,
        gps_input=gps_input,
        delay_s=delay_s,
        options=options,
        samples=samples,
        returns=returns,
        estimator=estimator,
        events=events,
        antenna=antenna,
    )
    metrics["nonfinite"] = nonfinite
    metrics["rejected_samples"] = estimator.rejected
    metrics["declination_deg"] = math.degrees(declination_of(params, frame, year))
    metrics["ekf_check_over_s"] = _ekf_check_over_s(track, params["FS_EKF_THRESH"])
    metrics["us_per_imu_sample"] = 1e6 * imu_s / max(1, imu_count)
    metrics["us_per_gps_fix"] = 1e6 * gps_s / max(1, gps_count)
    return ReplayResult(
        metrics=metrics,
        track=track,
        gps_input=gps_input,
        reference=reference,
        events=events,
        outages=options.outages,
        delay_s=delay_s,
    )


#: The gyro against the GPS course: course readings this far apart (s), each from the
#: fixes ``COURSE_SPAN_S`` about it, driven at least ``COURSE_MIN_M`` over that span;
#: the turns of at least ``TURN_MIN_RAD`` between two of them count. Of at least
#: ``TURNING_MIN_RAD`` of such turning, the gyro turning against the course in
#: ``AGAINST_SHARE`` of it or more: its z axis is the wrong way round.
TURN_CHECK_S = 4.0
COURSE_SPAN_S = 2.0
COURSE_MIN_M = 8.0
TURN_MIN_RAD = math.radians(15.0)
TURNING_MIN_RAD = math.radians(90.0)
AGAINST_SHARE = 0.8


def _gyro_against_course(
    fixes: NDArray[np.float64], samples: tuple[SensorSample, ...]
) -> str | None:
    """Why the mapping's IMU axes look wrong, or None: the gyro's yaw rate (body
    forward-right-down, right turns positive) turning against the GPS course (from
    north, clockwise) in nearly every turn of the drive is an axis the wrong way.
    ``fixes``: the log's own fixes (rows t, n, e: :func:`_own_reference`)."""
    imu = [s for s in samples if isinstance(s, ImuSample)]
    if len(fixes) < 3 or len(imu) < 2:
        return None
    imu_t = np.array([s.time_s for s in imu])
    # The gyro's heading, integrated (trapezoid) sample by sample.
    rate = np.array([s.gyro_z_radps for s in imu])
    turned = np.concatenate(([0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * np.diff(imu_t))))
    fix_t, ne = fixes[:, 0], fixes[:, 1:3]
    courses: list[tuple[float, float]] = []
    t = float(fix_t[0]) + COURSE_SPAN_S
    while t < fix_t[-1] - COURSE_SPAN_S:
        a = int(np.searchsorted(fix_t, t - COURSE_SPAN_S))
        b = int(np.searchsorted(fix_t, t + COURSE_SPAN_S)) - 1
        if b > a:
            dn, de = ne[b] - ne[a]
            if math.hypot(dn, de) >= COURSE_MIN_M:
                courses.append((t, math.atan2(de, dn)))
        t += TURN_CHECK_S
    turning = against = 0.0
    for (t0, c0), (t1, c1) in itertools.pairwise(courses):
        if t1 - t0 > TURN_CHECK_S + 1e-6:
            continue
        course_turn = wrap_pi(c1 - c0)
        if abs(course_turn) < TURN_MIN_RAD:
            continue
        gyro_turn = float(np.interp(t1, imu_t, turned) - np.interp(t0, imu_t, turned))
        turning += abs(course_turn)
        if (gyro_turn > 0.0) != (course_turn > 0.0):
            against += abs(course_turn)
    if turning >= TURNING_MIN_RAD and against >= AGAINST_SHARE * turning:
        return (
            f"the gyro turns against the GPS course ({math.degrees(against):.0f}° of "
            f"{math.degrees(turning):.0f}° of turns): the IMU's axes look the wrong way "
            "round (z down, right turns positive); check the mapping's [imu] axes or "
            "mount_rpy_deg"
        )
    return None


def _never_initialised(recording: Recording, params: ParameterStore) -> str:
    """Why an estimator that never had a position and a heading had none, in a line."""
    compass = any(
        isinstance(s, ImuSample) and (s.mag_x_ga != 0.0 or s.mag_y_ga != 0.0)
        for s in recording.samples
    )
    if params["AHRS_EKF_TYPE"] == 3 and params["EK3_SRC1_YAW"] == 1 and not compass:
        return (
            f"{recording.source}: the estimator never initialised: the recording has no "
            "compass reading and EK3_SRC1_YAW is 1 (compass); --param EK3_SRC1_YAW=2 "
            "takes the heading from the GPS course"
        )
    if params["AHRS_EKF_TYPE"] == 3:
        return (
            f"{recording.source}: the estimator never initialised (no heading came: a "
            "compass reading, or with EK3_SRC1_YAW 2 or 8 a straight drive above 1 m/s)"
        )
    return f"{recording.source}: the estimator never initialised (no compass reading came)"


def _ekf_check_over_s(track: Track, threshold: float) -> float:
    """Time with two of the position, velocity and heading test ratios at
    ``FS_EKF_THRESH`` or above: what the vehicle's EKF failsafe counts (it acts
    after a second of it)."""
    over = (
        (track.pos_ratio >= threshold).astype(int)
        + (track.vel_ratio >= threshold).astype(int)
        + (track.yaw_ratio >= threshold).astype(int)
    ) >= 2
    if len(track.t) < 2:
        return 0.0
    steps = np.diff(track.t, append=track.t[-1])
    return float(np.sum(steps[over]))


def _own_reference(fixes: list[GpsSample], frame: LocalFrame) -> NDArray[np.float64]:
    """The log's own fixes as the reference, each position once: a fix that repeats
    the one before (a receiver reporting again, or frozen) says nothing of that time."""
    rows = []
    last: tuple[float, float] | None = None
    for f in fixes:
        if (f.lat_deg, f.lon_deg) == last:
            continue
        last = (f.lat_deg, f.lon_deg)
        rows.append((f.time_s, *frame.to_ned(f.lat_deg, f.lon_deg, f.alt_m)[:2]))
    return np.array(rows)


def _fixed(s: GpsSample) -> bool:
    return s.fix_type >= GpsFixType.FIX_3D and math.isfinite(s.lat_deg + s.lon_deg)


def _gps_input(
    samples: tuple[SensorSample, ...], options: ReplayOptions, frame: LocalFrame
) -> list[SensorSample]:
    """The samples thinned to the chosen GPS rate, with fixes withheld over the outages
    and the chosen error added."""
    outages = options.outages
    out: list[SensorSample] = []
    rate = options.gps_rate_hz
    if rate is not None and not (math.isfinite(rate) and rate > 0.0):
        raise RecordingError(f"--gps-rate must be a positive number of Hz, got {rate}")
    # A report due within a tenth of the period is kept: the recording's own stamps jitter.
    spacing_s = KEEP_SHARE / rate if rate is not None else 0.0
    kept_s = -math.inf
    error = None
    if options.gps_error is not None:
        if options.gps_error not in PROFILES or options.gps_error == "ideal":
            names = ", ".join(p for p in PROFILES if p != "ideal")
            raise RecordingError(f"--gps-error must be one of {names}")
        error = _GpsError(options.gps_error, options.seed)
    for s in samples:
        if isinstance(s, GpsSample):
            if s.time_s < kept_s + spacing_s:
                continue  # the slower receiver reports nothing now
            kept_s = s.time_s
            if any(start <= s.time_s < start + duration for start, duration in outages):
                continue
            if error is not None and _fixed(s):
                s = error.apply(s, frame)
        out.append(s)
    return out


class _GpsError:
    """The simulator's GPS error for a profile: white noise plus Gauss–Markov drift."""

    def __init__(self, profile: str, seed: int) -> None:
        self.p = PROFILES[profile]
        self.rng = np.random.default_rng(seed)
        p = self.p
        self.drift = self.rng.normal(0.0, p.gps_drift_m, 2) if p.gps_drift_m > 0.0 else np.zeros(2)
        self.last_s: float | None = None

    def apply(self, s: GpsSample, frame: LocalFrame) -> GpsSample:
        p = self.p
        if self.last_s is not None and p.gps_drift_m > 0.0:
            dt = max(0.0, s.time_s - self.last_s)
            phi, q = gauss_markov(dt, p.gps_drift_m, p.gps_drift_tau_s)
            self.drift = phi * self.drift + self.rng.normal(0.0, q, 2)
        self.last_s = s.time_s
        white = self.rng.normal(0.0, p.gps_noise_m, 2) if p.gps_noise_m > 0.0 else np.zeros(2)
        n, e, d = frame.to_ned(s.lat_deg, s.lon_deg, s.alt_m)
        lat, lon, alt = frame.to_geodetic(
            n + float(self.drift[0] + white[0]), e + float(self.drift[1] + white[1]), d
        )
        accuracy = s.h_acc_m
        if accuracy > 0.0:
            # A receiver that reports its accuracy reports the added error's too.
            accuracy = math.sqrt(accuracy**2 + p.gps_noise_m**2 + p.gps_drift_m**2)
        return replace(s, lat_deg=lat, lon_deg=lon, alt_m=alt, h_acc_m=accuracy)


def _reference_file(path: Path, frame: LocalFrame) -> NDArray[np.float64]:
    """Reference positions from a CSV with ``time_s,lat_deg,lon_deg`` columns."""
    from autopilot.files import FileLoadError, read_text

    try:  # a regular file within the reference limit, UTF-8: never a device or a FIFO
        text = read_text(path, "reference")
    except FileLoadError as exc:
        raise RecordingError(f"reference {exc}") from None
    try:
        rows = _reference_rows(path, csv.DictReader(io.StringIO(text, newline="")), frame)
    except csv.Error as exc:  # a NUL byte, an unclosed quote
        raise RecordingError(f"{path}: not a CSV file ({exc})") from None
    if not rows:
        raise RecordingError(f"{path}: no reference positions")
    return np.array(rows)


def _reference_rows(
    path: Path, reader: csv.DictReader[str], frame: LocalFrame
) -> list[tuple[float, float, float]]:
    rows: list[tuple[float, float, float]] = []
    missing = {"time_s", "lat_deg", "lon_deg"} - set(reader.fieldnames or ())
    if missing:
        raise RecordingError(f"{path}: reference needs columns time_s, lat_deg, lon_deg")
    for line, row in enumerate(reader, start=2):
        try:
            ts, lat, lon = (
                float(row["time_s"]),
                float(row["lat_deg"]),
                float(row["lon_deg"]),
            )
            GeoPoint(lat_deg=lat, lon_deg=lon)
        except (TypeError, ValueError):
            raise RecordingError(f"{path}, line {line}: not a position") from None
        rows.append((ts, *frame.to_ned(lat, lon, frame.origin.alt_m)[:2]))
    return rows


def errors_against(
    track: Track, reference: NDArray[np.float64], delay_s: float
) -> NDArray[np.float64]:
    """The output's distance from each reference position (rows t, n, e), compared with
    the output ``delay_s`` (GPS1_DELAY_MS) before the position's time, as the vehicle
    fuses a fix against its state then."""
    at = reference[:, 0] - delay_s
    en = np.interp(at, track.t, track.n)
    ee = np.interp(at, track.t, track.e)
    return np.hypot(en - reference[:, 1], ee - reference[:, 2])


def _metrics(
    *,
    recording: Recording,
    track: Track,
    reference: NDArray[np.float64],
    gps_input: NDArray[np.float64],
    delay_s: float,
    options: ReplayOptions,
    samples: list[SensorSample],
    returns: dict[int, bool],
    estimator: object,
    events: list[EstimatorEvent],
    antenna: tuple[float, float],
) -> dict[str, object]:
    first_fix_s = float(gps_input[0, 0]) if len(gps_input) else 0.0
    ref = reference[(reference[:, 0] >= first_fix_s) & (reference[:, 0] <= track.t[-1])]
    err = errors_against(track, ref, delay_s)
    metrics: dict[str, object] = {
        "source": recording.source,
        "duration_s": float(recording.samples[-1].time_s - recording.samples[0].time_s),
        "distance_m": float(np.sum(np.hypot(np.diff(ref[:, 1]), np.diff(ref[:, 2])))),
        "ekf_ref_rmse_m": float(np.sqrt(np.mean(err**2))) if len(err) else math.nan,
        "ekf_ref_max_m": float(err.max()) if len(err) else math.nan,
    }
    # The GPS input against the reference, fix by fix (same arrival times).
    if len(gps_input):
        ref_by_t = {float(r[0]): (float(r[1]), float(r[2])) for r in reference}
        diffs = [
            math.hypot(g[1] - ref_by_t[float(g[0])][0], g[2] - ref_by_t[float(g[0])][1])
            for g in gps_input
            if float(g[0]) in ref_by_t
        ]
        metrics["gps_ref_rmse_m"] = float(np.sqrt(np.mean(np.square(diffs)))) if diffs else math.nan
    else:
        metrics["gps_ref_rmse_m"] = math.nan
    metrics["heading_course_median_deg"] = _heading_against_course(track, reference, delay_s)
    metrics["outages"] = _outages(
        track, reference, gps_input, delay_s, options, samples, returns, antenna
    )
    for name in ("glitches", "resets", "gps_stale_events", "imu_gaps"):
        metrics[name] = int(getattr(estimator, name, 0))
    metrics["events"] = len(events)
    metrics["warnings"] = [{"time_s": e.time_s, "text": e.text} for e in events if e.warning]
    return metrics


def _heading_against_course(
    track: Track, reference: NDArray[np.float64], delay_s: float
) -> float | None:
    """Median of estimated heading − GPS course on straights, last 80 % of the log (the
    course turned about where the estimate drove in reverse throughout).

    The course is taken over a baseline of ``COURSE_BASELINE_M`` along the
    reference; only where the speed over it (chord over time) is above
    ``COURSE_SPEED_MPS``, or half the 95th percentile of such speeds for a slow
    vehicle, and the estimated heading turns less than ``COURSE_STRAIGHT_RAD``.
    """
    if len(reference) < 3:
        return None
    t_ref, n_ref, e_ref = reference[:, 0], reference[:, 1], reference[:, 2]
    seg = np.hypot(np.diff(n_ref), np.diff(e_ref))
    path = np.concatenate([[0.0], np.cumsum(seg)])
    pairs: list[tuple[int, int, float]] = []
    j = 0
    for i in range(len(t_ref)):
        while j < len(t_ref) and path[j] - path[i] < COURSE_BASELINE_M:
            j += 1
        if j >= len(t_ref):
            break
        span = t_ref[j] - t_ref[i]
        if span > 0.0:
            chord = math.hypot(n_ref[j] - n_ref[i], e_ref[j] - e_ref[i])
            pairs.append((i, j, chord / span))
    if not pairs:
        return None
    top = float(np.percentile([p[2] for p in pairs], 95))
    threshold = min(COURSE_SPEED_MPS, 0.5 * top)
    start = t_ref[0] + 0.2 * (t_ref[-1] - t_ref[0])
    diffs: list[float] = []
    for i, j, speed in pairs:
        if t_ref[i] < start or speed < threshold:
            continue
        window = (track.t >= t_ref[i] - delay_s) & (track.t <= t_ref[j] - delay_s)
        if not window.any():
            continue
        yaws = np.unwrap(track.yaw[window])
        if float(yaws.max() - yaws.min()) > COURSE_STRAIGHT_RAD:
            continue
        course = math.atan2(e_ref[j] - e_ref[i], n_ref[j] - n_ref[i])
        if float(np.max(track.speed[window])) < 0.0:
            course += math.pi  # driven in reverse: the heading points against the course
        diffs.append(wrap_pi(float(np.mean(yaws)) - course))
    if not diffs:
        return None
    return math.degrees(float(np.median(diffs)))


def _outages(
    track: Track,
    reference: NDArray[np.float64],
    gps_input: NDArray[np.float64],
    delay_s: float,
    options: ReplayOptions,
    samples: list[SensorSample],
    returns: dict[int, bool],
    antenna: tuple[float, float],
) -> list[dict[str, object]]:
    imu = [s for s in samples if isinstance(s, ImuSample)]
    imu_t = np.array([s.time_s for s in imu])
    gyro = np.array([s.gyro_z_radps for s in imu])
    wheels = [s for s in samples if isinstance(s, WheelSample)]
    out: list[dict[str, object]] = []
    for i, (start, duration) in enumerate(options.outages):
        end = start + duration
        # The first fix the estimator gets back, and the reference at that moment.
        back = gps_input[gps_input[:, 0] >= end]
        if not len(back) or reference[-1, 0] < float(back[0, 0]):
            continue
        t_ref = float(back[0, 0])
        ref_n = float(np.interp(t_ref, reference[:, 0], reference[:, 1]))
        ref_e = float(np.interp(t_ref, reference[:, 0], reference[:, 2]))
        at = t_ref - delay_s
        k0 = int(np.searchsorted(track.t, start))
        k1 = int(np.searchsorted(track.t, at))
        if k0 >= len(track.t) or k1 <= k0:
            continue
        k1 = min(k1, len(track.t) - 1)
        inside = reference[(reference[:, 0] >= start) & (reference[:, 0] <= t_ref)]
        driven = float(np.sum(np.hypot(np.diff(inside[:, 1]), np.diff(inside[:, 2]))))
        est_err = math.hypot(track.n[k1] - ref_n, track.e[k1] - ref_e)
        dr = _dead_reckon(track, k0, k1, imu_t, gyro, wheels, antenna)
        out.append(
            {
                "start_s": start,
                "duration_s": duration,
                "driven_m": driven,
                "end_error_m": est_err,
                "sigma_m": float(track.sigma[k1]),
                "dead_reckoning_end_error_m": math.hypot(dr[0] - ref_n, dr[1] - ref_e),
                "fused_on_return": bool(returns.get(i, False)),
            }
        )
    return out


def _dead_reckon(
    track: Track,
    k0: int,
    k1: int,
    imu_t: NDArray[np.float64],
    gyro: NDArray[np.float64],
    wheels: list[WheelSample],
    antenna: tuple[float, float],
) -> tuple[float, float]:
    """Plain dead reckoning from the output at ``k0`` to the time of ``k1``: of the body
    origin, from the antenna's place on the track and back to it at the end."""
    yaw, v = float(track.yaw[k0]), float(track.speed[k0])
    n, e = _moved(float(track.n[k0]), float(track.e[k0]), yaw, (-antenna[0], -antenna[1]))
    # The gyro bias: the estimate's heading change against the gyro's over the 20 s before.
    j0 = int(np.searchsorted(imu_t, imu_t[k0] - 20.0))
    span = imu_t[k0] - imu_t[j0]
    bias = 0.0
    if span > 1.0:
        gyro_turn = float(np.sum(gyro[j0:k0] * np.diff(imu_t[j0 : k0 + 1])))
        est_turn = float(
            np.unwrap(track.yaw[j0 : k0 + 1])[-1] - np.unwrap(track.yaw[j0 : k0 + 1])[0]
        )
        bias = (gyro_turn - est_turn) / span
    wheel_t = np.array([w.time_s for w in wheels]) if wheels else None
    wheel_d = np.array([0.5 * (w.left_m + w.right_m) for w in wheels]) if wheels else None
    for k in range(k0, k1):
        dt = float(imu_t[k + 1] - imu_t[k])
        if not 0.0 < dt < 0.5:
            continue
        if wheel_t is not None and wheel_d is not None:
            a, b = np.interp([imu_t[k], imu_t[k + 1]], wheel_t, wheel_d)
            step = float(b - a)
        else:
            step = v * dt
        w = float(gyro[k]) - bias
        heading = yaw + 0.5 * w * dt
        n += step * math.cos(heading)
        e += step * math.sin(heading)
        yaw += w * dt
    return _moved(n, e, yaw, antenna)


F = TypeVar("F", float, NDArray[np.float64])


def _moved(n: F, e: F, yaw: F, offset: tuple[float, float]) -> tuple[F, F]:
    """``n``, ``e`` moved by a body-frame ``offset`` (forward, right; m) at heading ``yaw``."""
    x, y = offset
    c, s = np.cos(yaw), np.sin(yaw)
    return n + x * c - y * s, e + x * s + y * c
