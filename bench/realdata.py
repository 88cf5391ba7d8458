"""The estimator on real recordings: every target of the real-data table in one run.

Run: ``python -m bench.realdata [--data DIR] [--only car|husky] [--param NAME=VALUE]``.
Replays the shared real recordings (the WID car, robot_localization's Husky bag)
through the vehicle's estimator as ``rover replay`` does, and prints each figure beside
its target, the recording's own floors, and the cost per IMU sample and GPS fix.

See docs/benches.md, "python -m bench.realdata".
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import statistics
import sys
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from autopilot.messages import ImuSample
from rover.errors import UsageError
from rover.replay_cmd import parse_params
from sitl.recordings import Recording, RecordingError
from sitl.recordings.load import load_recording
from sitl.replay import ReplayOptions, ReplayResult, errors_against, parameter_store, replay

DEFAULT_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real"
CAR_MAP = "wid-car"
HUSKY_MAP = "husky-robot-localization"
#: Half width of the window of the smooth track the reference's floor is taken about.
SMOOTH_HALF_S = 1.0
#: The IMU's specific force is averaged over this, about a GNSS fix interval.
IMU_MEAN_S = 0.2
#: Half width of the centred mean that takes the slow part of an added GPS error.
DRIFT_HALF_S = 10.0
#: The heading from the GPS course alone: the compass unused (EK3_SRC1_YAW = 2).
COURSE_HEADING = {"EK3_SRC1_YAW": 2.0}
#: The start over which a compass-less replay is also measured on its own (s).
START_S = 20.0
#: The Husky's outages again, started this much earlier or later (s).
OUTAGE_SHIFTS_S = (-6.0, -3.0, 3.0, 6.0)
#: The car's drives again, each begun this far into it (a log that starts on the move).
MOVING_STARTS = (0.25, 0.5, 0.75)
#: How long after its start a log begun on the move is also measured on its own (s).
MOVING_START_S = 10.0


def reference_floor(reference: NDArray[np.float64], half_s: float = SMOOTH_HALF_S) -> float:
    """RMS distance (m) of the reference's positions (rows t, n, e) from a quadratic
    fitted over ±``half_s`` around each: the reference's own fix-to-fix noise,
    which any track that accelerates smoothly stays this far from."""
    t, n, e = reference[:, 0], reference[:, 1], reference[:, 2]
    squares: list[float] = []
    for i in range(len(t)):
        near = np.abs(t - t[i]) <= half_s
        if int(near.sum()) < 5:
            continue
        dt = t[near] - t[i]
        fit_n = np.polyfit(dt, n[near], 2)[-1]
        fit_e = np.polyfit(dt, e[near], 2)[-1]
        squares.append((n[i] - fit_n) ** 2 + (e[i] - fit_e) ** 2)
    return math.sqrt(statistics.fmean(squares)) if squares else math.nan


def implied_acceleration(reference: NDArray[np.float64]) -> NDArray[np.float64]:
    """The horizontal acceleration (m/s²) that consecutive reference positions
    imply: the change between the velocities of successive fix intervals."""
    if len(reference) < 3:
        return np.empty(0)
    dt = np.diff(reference[:, 0])
    velocity = np.diff(reference[:, 1:], axis=0) / dt[:, None]
    mid = 0.5 * (reference[1:, 0] + reference[:-1, 0])
    accel = np.diff(velocity, axis=0) / np.diff(mid)[:, None]
    return np.asarray(np.hypot(accel[:, 0], accel[:, 1]), dtype=np.float64)


def imu_horizontal_accel(rec: Recording, mean_s: float = IMU_MEAN_S) -> NDArray[np.float64]:
    """The horizontal specific force (m/s²) the IMU felt, in means over ``mean_s``,
    less the drive's median (its mounting offset and the typical slope)."""
    imu = [s for s in rec.samples if isinstance(s, ImuSample)]
    if len(imu) < 2:
        return np.empty(0)
    t = np.array([s.time_s for s in imu])
    ax = np.array([s.accel_x_mps2 for s in imu])
    ay = np.array([s.accel_y_mps2 for s in imu])
    bins = np.floor((t - t[0]) / mean_s).astype(int)
    counts = np.bincount(bins)
    full = counts > 0
    mean_x = np.bincount(bins, ax)[full] / counts[full]
    mean_y = np.bincount(bins, ay)[full] / counts[full]
    return np.asarray(
        np.hypot(mean_x - np.median(mean_x), mean_y - np.median(mean_y)), dtype=np.float64
    )


def drift_floor_ratio(
    gps_input: NDArray[np.float64], reference: NDArray[np.float64], half_s: float = DRIFT_HALF_S
) -> float:
    """The RMS of the slow part of the GPS input's error (its centred ±``half_s``
    mean) over the RMS of the whole error: the ratio an estimator that removed
    every bit of the fast noise would still have (rows t, n, e; the fixes are
    matched by time)."""
    by_t = {float(r[0]): (float(r[1]), float(r[2])) for r in reference}
    rows = [
        (float(g[0]), float(g[1]) - by_t[float(g[0])][0], float(g[2]) - by_t[float(g[0])][1])
        for g in gps_input
        if float(g[0]) in by_t
    ]
    if not rows:
        return math.nan
    err = np.array(rows)
    slow = np.array([err[np.abs(err[:, 0] - t) <= half_s, 1:].mean(axis=0) for t in err[:, 0]])
    whole = float(np.mean(np.sum(err[:, 1:] ** 2, axis=1)))
    return math.sqrt(float(np.mean(np.sum(slow**2, axis=1))) / whole) if whole > 0.0 else math.nan


def rmse_within(result: ReplayResult, start_s: float, end_s: float) -> float:
    """The output's RMS distance from the reference positions stamped in [start_s,
    end_s), each compared with the output GPS1_DELAY_MS before it, as the replay's
    ``ekf_ref_rmse_m`` is over the whole log."""
    ref, track = result.reference, result.track
    ref = ref[(ref[:, 0] >= max(start_s, track.t[0])) & (ref[:, 0] < min(end_s, track.t[-1]))]
    if not len(ref):
        return math.nan
    return float(np.sqrt(np.mean(errors_against(track, ref, result.delay_s) ** 2)))


def _f(value: object, digits: int = 2) -> str:
    return f"{value:.{digits}f}" if isinstance(value, float) else str(value)


def _ok(good: bool) -> str:
    return "ok" if good else "MISSED"


def car(
    recordings: dict[str, Recording],
    seeds: range,
    costs: list[tuple[float, float]],
    params: dict[str, float],
) -> bool:
    print("\n## Car (WID), RTK-class GNSS as input and as reference")
    print(
        f"{'drive':<22}{'ekf_ref_rmse_m':>16}{'max_m':>8}{'glitches':>10}{'resets':>8}"
        f"{'ekf_check_s':>13}  target ≤ 0.3  | {'ref_floor_m':>11}{'ref_accel_p99':>14}"
        f"{'imu_accel_p99':>14}{'ref_over_5':>11}"
    )
    passed = True
    for name, rec in recordings.items():
        result = replay(rec, ReplayOptions(params=params))
        m = result.metrics
        costs.append((float(m["us_per_imu_sample"]), float(m["us_per_gps_fix"])))  # type: ignore[arg-type]
        good = float(m["ekf_ref_rmse_m"]) <= 0.3  # type: ignore[arg-type]
        passed &= good
        implied = implied_acceleration(result.reference)
        felt = imu_horizontal_accel(rec)
        ref_p99 = float(np.percentile(implied, 99)) if len(implied) else math.nan
        imu_p99 = float(np.percentile(felt, 99)) if len(felt) else math.nan
        over = float(np.mean(implied > 5.0)) if len(implied) else math.nan
        print(
            f"{name:<22}{_f(m['ekf_ref_rmse_m'], 3):>16}{_f(m['ekf_ref_max_m']):>8}"
            f"{m['glitches']!s:>10}{m['resets']!s:>8}{_f(m['ekf_check_over_s']):>13}  "
            f"{_ok(good):<12} | {reference_floor(result.reference):>11.3f}{ref_p99:>14.1f}"
            f"{imu_p99:>14.1f}{over:>11.1%}"
        )
    print(
        "ref_floor_m: the reference about a smooth track (±1 s); ref_accel_p99: the "
        "acceleration its fixes imply, beside the imu's (m/s²); ref_over_5: fixes implying "
        "more than 5 m/s²"
    )
    print("\n## Car, the RTK-class GNSS thinned to a 1 Hz receiver's fixes (information)")
    print(
        f"{'drive':<22}{'ekf_ref_rmse_m':>16}{'max_m':>8}{'glitches':>10}{'resets':>8}"
        f"{'frozen':>8}{'gps_lost':>10}"
    )
    for name, rec in recordings.items():
        result = replay(rec, ReplayOptions(params=params, gps_rate_hz=1.0))
        m = result.metrics
        lost = sum("GPS lost" in e.text for e in result.events)
        print(
            f"{name:<22}{_f(m['ekf_ref_rmse_m'], 3):>16}{_f(m['ekf_ref_max_m']):>8}"
            f"{m['glitches']!s:>10}{m['resets']!s:>8}{m['gps_stale_events']!s:>8}{lost:>10}"
        )
    print("ekf_ref_rmse_m against every 5 Hz fix: the second of dead reckoning between fixes")
    course_heading(recordings, seeds, params)
    moving_start(recordings, params)
    print("\n## Car, consumer GPS error added (seeds " + f"{seeds.start}–{seeds.stop - 1})")
    print(
        f"{'drive':<22}{'seed':>5}{'gps_ref_m':>11}{'ekf_ref_m':>11}{'ratio':>8}"
        f"{'ekf_check_s':>13}  target ≤ 0.7  | {'floor_ratio':>11}"
    )
    for name, rec in recordings.items():
        for seed in seeds:
            result = replay(rec, ReplayOptions(params=params, gps_error="consumer", seed=seed))
            m = result.metrics
            gps, ekf = float(m["gps_ref_rmse_m"]), float(m["ekf_ref_rmse_m"])  # type: ignore[arg-type]
            good = ekf <= 0.7 * gps
            passed &= good
            check = _f(m["ekf_check_over_s"])
            floor = drift_floor_ratio(result.gps_input, result.reference)
            print(
                f"{name:<22}{seed:>5}{gps:>11.3f}{ekf:>11.3f}{ekf / gps:>8.2f}{check:>13}"
                f"  {_ok(good):<12} | {floor:>11.2f}"
            )
    print("floor_ratio: the slow part of the added error (±10 s mean) over the whole")
    print("\n## Car, 10 s GPS outages at 35 % and 70 % of each drive")
    print(
        f"{'drive':<22}{'start_s':>8}{'driven_m':>9}{'end_err_m':>10}{'sigma_m':>8}"
        f"{'dr_err_m':>9}{'fused':>7}"
    )
    ends: list[float] = []
    drs: list[float] = []
    fused: list[bool] = []
    for name, rec in recordings.items():
        duration = rec.samples[-1].time_s
        outages = ((0.35 * duration, 10.0), (0.70 * duration, 10.0))
        m = replay(rec, ReplayOptions(params=params, outages=outages)).metrics
        for o in m["outages"]:  # type: ignore[attr-defined]
            ends.append(o["end_error_m"])
            drs.append(o["dead_reckoning_end_error_m"])
            fused.append(o["fused_on_return"])
            print(
                f"{name:<22}{o['start_s']:>8.1f}{o['driven_m']:>9.1f}{o['end_error_m']:>10.2f}"
                f"{o['sigma_m']:>8.2f}{o['dead_reckoning_end_error_m']:>9.2f}"
                f"{'yes' if o['fused_on_return'] else 'no':>7}"
            )
    if ends:
        med, med_dr = statistics.median(ends), statistics.median(drs)
        share = sum(fused) / len(fused)
        good = med <= 3.0 and med <= 0.5 * med_dr and share >= 0.9
        passed &= good
        print(
            f"median end error {med:.2f} m (target ≤ 3), dead reckoning {med_dr:.2f} m "
            f"(ratio {med / med_dr:.2f}, target ≤ 0.5), fused on return {share:.0%} "
            f"(target ≥ 90 %)  {_ok(good)}"
        )
    return passed


def course_heading(
    recordings: dict[str, Recording], seeds: range, params: dict[str, float]
) -> None:
    """The car's drives with the compass unused: the heading from the GPS course alone."""
    print("\n## Car, the heading from the GPS course alone (EK3_SRC1_YAW 2; information)")
    print(
        f"{'drive':<22}{'ekf_ref_rmse_m':>16}{'max_m':>8}{'glitches':>10}{'resets':>8}"
        f"{'aligned_s':>11}{'first_20s_m':>13}  | consumer ratio mean, worst"
    )
    settings = {**params, **COURSE_HEADING}
    for name, rec in recordings.items():
        try:
            result = replay(rec, ReplayOptions(params=settings))
            ratios = []
            for seed in seeds:
                noisy = replay(rec, ReplayOptions(params=settings, gps_error="consumer", seed=seed))
                gps, ekf = noisy.metrics["gps_ref_rmse_m"], noisy.metrics["ekf_ref_rmse_m"]
                ratios.append(float(ekf) / float(gps))  # type: ignore[arg-type]
        except RecordingError as exc:  # never aligned: no straight long enough
            print(f"{name:<22} {exc}")
            continue
        m = result.metrics
        aligned = next(
            (e.time_s for e in result.events if "aligned from GPS course" in e.text), None
        )
        consumer = f"{statistics.mean(ratios):.3f}, {max(ratios):.2f}" if ratios else "-"
        when = "-" if aligned is None else f"{aligned:.1f}"
        print(
            f"{name:<22}{_f(m['ekf_ref_rmse_m'], 3):>16}{_f(m['ekf_ref_max_m']):>8}"
            f"{m['glitches']!s:>10}{m['resets']!s:>8}{when:>11}"
            f"{rmse_within(result, 0.0, START_S):>13.3f}  | {consumer}"
        )
    print("aligned_s: when the GPS course first gave the heading; first_20s_m: the RMSE until 20 s")


def started_at(rec: Recording, start_s: float) -> Recording:
    """``rec`` from ``start_s`` on, its times from 0 again: a log begun on the move."""
    samples = tuple(
        dataclasses.replace(s, time_s=s.time_s - start_s)
        for s in rec.samples
        if s.time_s >= start_s
    )
    start_unix_s = None if rec.start_unix_s is None else rec.start_unix_s + start_s
    return dataclasses.replace(rec, samples=samples, start_unix_s=start_unix_s)


def moving_start(recordings: dict[str, Recording], params: dict[str, float]) -> None:
    """The car's drives begun at a quarter, half and three quarters of the way."""
    print("\n## Car, the log begun on the move, GNSS as input (information)")
    print(
        f"{'drive':<22}{'from':>6}{'speed_mps':>11}{'ekf_ref_rmse_m':>16}{'max_m':>8}"
        f"{'glitches':>10}{'resets':>8}{'first_10s_m':>13}"
    )
    rmses: list[float] = []
    for name, rec in recordings.items():
        duration = rec.samples[-1].time_s
        for share in MOVING_STARTS:
            try:
                result = replay(started_at(rec, share * duration), ReplayOptions(params=params))
            except RecordingError as exc:
                print(f"{name:<22}{share:>6.0%} {exc}")
                continue
            m = result.metrics
            rmses.append(float(m["ekf_ref_rmse_m"]))  # type: ignore[arg-type]
            ref = result.reference
            speed = math.nan
            if len(ref) > 1 and ref[1, 0] > ref[0, 0]:
                speed = float(np.hypot(*(ref[1, 1:] - ref[0, 1:])) / (ref[1, 0] - ref[0, 0]))
            print(
                f"{name:<22}{share:>6.0%}{speed:>11.1f}{_f(m['ekf_ref_rmse_m'], 3):>16}"
                f"{_f(m['ekf_ref_max_m']):>8}{m['glitches']!s:>10}{m['resets']!s:>8}"
                f"{rmse_within(result, 0.0, MOVING_START_S):>13.3f}"
            )
    if rmses:
        print(
            f"median {statistics.median(rmses):.3f} m, worst {max(rmses):.3f} m; "
            "speed_mps: between the first two fixes"
        )


def husky(rec: Recording, costs: list[tuple[float, float]], params: dict[str, float]) -> bool:
    print(
        "\n## Husky (robot_localization), GPS 2.5 Hz without velocity, IMU orientation as compass"
    )
    m = replay(rec, ReplayOptions(params=params)).metrics
    costs.append((float(m["us_per_imu_sample"]), float(m["us_per_gps_fix"])))  # type: ignore[arg-type]
    heading = m["heading_course_median_deg"]
    rmse = float(m["ekf_ref_rmse_m"])  # type: ignore[arg-type]
    checks = [
        ("glitches", m["glitches"], "0", m["glitches"] == 0),
        ("resets", m["resets"], "0", m["resets"] == 0),
        (
            "heading_course_median_deg",
            heading,
            "±3",
            isinstance(heading, float) and abs(heading) <= 3.0,
        ),
        ("ekf_ref_rmse_m (raw GPS)", rmse, "≤ 1.5", rmse <= 1.5),
        ("ekf_check_over_s", m["ekf_check_over_s"], "< 1", float(m["ekf_check_over_s"]) < 1.0),  # type: ignore[arg-type]
    ]
    passed = True
    for label, value, target, good in checks:
        passed &= bool(good)
        print(f"{label:<28}{_f(value):>10}  target {target:<6} {_ok(bool(good))}")
    duration = rec.samples[-1].time_s
    outages = tuple((f * duration, 30.0) for f in (0.15, 0.35, 0.55, 0.75))
    m = replay(rec, ReplayOptions(params=params, outages=outages)).metrics
    print(
        f"{'start_s':>8}{'driven_m':>9}{'end_err_m':>10}{'sigma_m':>8}{'dr_err_m':>9}{'fused':>7}"
    )
    for o in m["outages"]:  # type: ignore[attr-defined]
        good = o["end_error_m"] <= o["dead_reckoning_end_error_m"]
        passed &= good
        print(
            f"{o['start_s']:>8.1f}{o['driven_m']:>9.1f}{o['end_error_m']:>10.2f}{o['sigma_m']:>8.2f}"
            f"{o['dead_reckoning_end_error_m']:>9.2f}{'yes' if o['fused_on_return'] else 'no':>7}"
            f"  {_ok(good)} (no worse than dead reckoning)"
        )
    try:
        alone = replay(rec, ReplayOptions(params={**params, **COURSE_HEADING}))
    except RecordingError as exc:
        print(f"the heading from the GPS course alone (EK3_SRC1_YAW 2): {exc}")
    else:
        print(
            "the heading from the GPS course alone (EK3_SRC1_YAW 2): ekf_ref_rmse_m "
            f"{_f(alone.metrics['ekf_ref_rmse_m'])}, first 20 s "
            f"{rmse_within(alone, 0.0, START_S):.2f} (information)"
        )
    # The same four outages started a few seconds earlier and later: how far the
    # verdict of four single outages is the filter's and how far where they fell.
    wins: list[bool] = []
    ends: list[float] = []
    drs: list[float] = []
    for shift in OUTAGE_SHIFTS_S:
        shifted = tuple((max(0.0, start + shift), length) for start, length in outages)
        try:
            metrics = replay(rec, ReplayOptions(params=params, outages=shifted)).metrics
        except RecordingError:  # a short log: the shifted outages withhold every fix
            continue
        for o in metrics["outages"]:  # type: ignore[attr-defined]
            wins.append(o["end_error_m"] <= o["dead_reckoning_end_error_m"])
            ends.append(o["end_error_m"])
            drs.append(o["dead_reckoning_end_error_m"])
    if wins:
        print(
            f"shifted by {', '.join(f'{s:+g}' for s in OUTAGE_SHIFTS_S)} s: no worse than dead "
            f"reckoning in {sum(wins)} of {len(wins)}; median end error "
            f"{statistics.median(ends):.2f} m, dead reckoning {statistics.median(drs):.2f} m "
            "(information)"
        )
    return passed


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA, help="the real recordings")
    parser.add_argument("--seeds", type=int, default=5, help="consumer-error seeds per drive")
    parser.add_argument(
        "--only",
        choices=("car", "husky"),
        help="replay only the car's drives or only the Husky's bag (the cost is theirs alone)",
    )
    parser.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="set a vehicle parameter for every replay (repeatable), as rover replay does",
    )
    args = parser.parse_args(argv)
    data: Path = args.data
    try:
        params = parse_params(args.param)
        parameter_store(params)
    except (UsageError, RecordingError) as exc:
        print(f"bench.realdata: {exc}", file=sys.stderr)
        return 2
    if not data.is_dir():
        print(f"no real recordings at {data}", file=sys.stderr)
        return 2
    only: str | None = args.only
    car_files = sorted(data.glob("wid_car_*.csv")) if only != "husky" else []
    cars = {p.stem: load_recording(p, CAR_MAP) for p in car_files}
    bags = sorted(data.glob("husky*.bag")) if only != "car" else []
    costs: list[tuple[float, float]] = []
    passed = True
    if cars:
        passed &= car(cars, range(1, args.seeds + 1), costs, params)
    for bag in bags:
        passed &= husky(load_recording(bag, HUSKY_MAP), costs, params)
    if costs:
        imu = statistics.mean(c[0] for c in costs)
        gps = statistics.mean(c[1] for c in costs)
        good = imu <= 30.0 and gps <= 300.0
        passed &= good
        print(
            f"\ncost: {imu:.1f} µs per IMU sample (target ≤ 30), {gps:.0f} µs per GPS fix "
            f"(target ≤ 300)  {_ok(good)}"
        )
    print("\nall targets met" if passed else "\nsome targets missed")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
