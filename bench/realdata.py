"""The estimator on real recordings: every target of the real-data table in one run.

Replays each recording of the shared real data (``../shared/data/real/`` beside
the project, or ``--data DIR``) through the vehicle's estimator with its
default parameters, as ``rover replay`` does, and prints:

- car (WID trials, RTK-class GNSS): the GNSS itself as input (EKF against it,
  target ≤ 0.3 m RMSE); consumer-grade error added, seeds 1–5 (EKF ≤ 0.7 × the
  GPS input's error); 10 s outages at 35 % and 70 % of each drive (median end
  error ≤ 3 m and ≤ 0.5 × plain dead reckoning, fused on return ≥ 90 %);
- Husky (robot_localization's bag): glitches and resets without outages
  (target 0), heading against the GPS course (±3°), EKF against raw GPS
  (≤ 1.5 m RMSE), four 30 s outages each no worse than dead reckoning from
  wheels and gyro;
- the cost per IMU sample (≤ 30 µs) and per GPS fix (≤ 300 µs);
- beside each replay, the time two test ratios were over ``FS_EKF_THRESH``
  (``ekf_check_over_s``): a second of it would put the vehicle in EKF failsafe.

Sources: WID, the Wheel-Inertial Dataset (Nemec et al., figshare
doi:10.6084/m9.figshare.27129999); robot_localization's test bag (BSD).
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

from sitl.recordings import Recording
from sitl.recordings.load import load_recording
from sitl.replay import ReplayOptions, replay

DEFAULT_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real"
CAR_MAP = "wid-car"
HUSKY_MAP = "husky-robot-localization"


def _f(value: object, digits: int = 2) -> str:
    return f"{value:.{digits}f}" if isinstance(value, float) else str(value)


def _ok(good: bool) -> str:
    return "ok" if good else "MISSED"


def car(recordings: dict[str, Recording], seeds: range, costs: list[tuple[float, float]]) -> bool:
    print("\n## Car (WID), RTK-class GNSS as input and as reference")
    print(
        f"{'drive':<22}{'ekf_ref_rmse_m':>16}{'max_m':>8}{'glitches':>10}{'resets':>8}"
        f"{'ekf_check_s':>13}  target ≤ 0.3"
    )
    passed = True
    for name, rec in recordings.items():
        m = replay(rec, ReplayOptions()).metrics
        costs.append((float(m["us_per_imu_sample"]), float(m["us_per_gps_fix"])))  # type: ignore[arg-type]
        good = float(m["ekf_ref_rmse_m"]) <= 0.3  # type: ignore[arg-type]
        passed &= good
        print(
            f"{name:<22}{_f(m['ekf_ref_rmse_m'], 3):>16}{_f(m['ekf_ref_max_m']):>8}"
            f"{m['glitches']!s:>10}{m['resets']!s:>8}{_f(m['ekf_check_over_s']):>13}  {_ok(good)}"
        )
    print("\n## Car, consumer GPS error added (seeds " + f"{seeds.start}–{seeds.stop - 1})")
    print(
        f"{'drive':<22}{'seed':>5}{'gps_ref_m':>11}{'ekf_ref_m':>11}{'ratio':>8}"
        f"{'ekf_check_s':>13}  target ≤ 0.7"
    )
    for name, rec in recordings.items():
        for seed in seeds:
            m = replay(rec, ReplayOptions(gps_error="consumer", seed=seed)).metrics
            gps, ekf = float(m["gps_ref_rmse_m"]), float(m["ekf_ref_rmse_m"])  # type: ignore[arg-type]
            good = ekf <= 0.7 * gps
            passed &= good
            check = _f(m["ekf_check_over_s"])
            print(
                f"{name:<22}{seed:>5}{gps:>11.3f}{ekf:>11.3f}{ekf / gps:>8.2f}{check:>13}"
                f"  {_ok(good)}"
            )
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
        m = replay(rec, ReplayOptions(outages=outages)).metrics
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


def husky(rec: Recording, costs: list[tuple[float, float]]) -> bool:
    print(
        "\n## Husky (robot_localization), GPS 2.5 Hz without velocity, IMU orientation as compass"
    )
    m = replay(rec, ReplayOptions()).metrics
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
    m = replay(rec, ReplayOptions(outages=outages)).metrics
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
    return passed


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA, help="the real recordings")
    parser.add_argument("--seeds", type=int, default=5, help="consumer-error seeds per drive")
    args = parser.parse_args(argv)
    data: Path = args.data
    if not data.is_dir():
        print(f"no real recordings at {data}", file=sys.stderr)
        return 2
    cars = {p.stem: load_recording(p, CAR_MAP) for p in sorted(data.glob("wid_car_*.csv"))}
    bags = sorted(data.glob("husky*.bag"))
    costs: list[tuple[float, float]] = []
    passed = True
    if cars:
        passed &= car(cars, range(1, args.seeds + 1), costs)
    for bag in bags:
        passed &= husky(load_recording(bag, HUSKY_MAP), costs)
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
