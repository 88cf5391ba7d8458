"""Estimation figures: the EKF against raw GPS and the complementary filter, side by side.

Run: ``python -m bench.estimation``. Prints, per bundled scenario and sensor profile,
the position and heading RMSE of each estimator beside raw GPS, the straight-leg
cross-track error, 10 s GPS outages, and the estimators' cost per control cycle.

See docs/benches.md, "python -m bench.estimation".
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from bench import estimator_cost
from sitl.runner import LockstepRun, RunLog
from sitl.scenario import Scenario, load_scenario
from sitl.scenarios import bundled
from sitl.sensors import PROFILES

SCENARIOS = ("default", "park_ackermann", "route_1km", "route_1km_ackermann")
#: Scenarios on the real-grade ``field`` sensors (hills, a compass with declination
#: and iron, an accelerometer offset), run as they are.
FIELD_SCENARIOS = ("park_hills", "route_1km_field", "parking_exit")
ESTIMATORS = {"ekf": {"AHRS_EKF_TYPE": 3.0}, "complementary": {"AHRS_EKF_TYPE": 0.0}}
SETTLE_M = 10.0
END_M = 5.0


def rms(values: np.ndarray) -> float:
    finite = values[np.isfinite(values)]
    return float(np.sqrt(np.mean(finite**2))) if finite.size else float("nan")


def run(scenario: Scenario) -> RunLog:
    return LockstepRun(scenario).run()


def figures(log: RunLog) -> dict[str, float]:
    armed = log["armed"] > 0.5
    err = np.hypot(log["est_n_m"] - log["true_n_m"], log["est_e_m"] - log["true_e_m"])[armed]
    yaw = (log["est_yaw_rad"] - log["true_yaw_rad"] + np.pi) % (2 * np.pi) - np.pi
    along, length = log["along_m"], log["leg_length_m"]
    straight = armed & (along > SETTLE_M) & (along < length - END_M)
    xtrack = log["xtrack_m"][straight]
    lateral = (log["xtrack_m"] - log["est_xtrack_m"])[straight]
    pos, gps = rms(err), rms(log.gps_errors_m)
    return {
        "pos": pos,
        "gps": gps,
        "ratio": pos / gps,
        "heading": float(np.degrees(rms(yaw[armed]))),
        "xtrack": rms(xtrack),
        "lateral": rms(lateral),
        "completed": float(log.completed),
    }


def with_params(scenario: Scenario, params: dict[str, float]) -> Scenario:
    return replace(scenario, params={**scenario.params, **params})


def outage_error(scenario: Scenario, start_s: float) -> tuple[float, float, float]:
    """Error (m) of the output pose as a 10 s outage starts and as it ends, and the
    true speed at the end."""
    log = run(replace(scenario, gps_outages=((start_s, 10.0),)))
    i0 = int(np.searchsorted(log["time_s"], start_s))
    before = float(
        np.hypot(log["est_n_m"][i0] - log["true_n_m"][i0], log["est_e_m"][i0] - log["true_e_m"][i0])
    )
    i = int(np.searchsorted(log["time_s"], start_s + 10.0)) - 1
    err = float(
        np.hypot(log["est_n_m"][i] - log["true_n_m"][i], log["est_e_m"][i] - log["true_e_m"][i])
    )
    return before, err, float(log["true_speed_mps"][i])


def main() -> None:
    print("position and heading (armed cycles); cross-track and lateral error on straight legs")
    header = (
        f"{'scenario':<21}{'profile':<16}{'estimator':<14}{'pose RMSE':>10}{'GPS RMSE':>10}"
        f"{'ratio':>7}{'heading':>9}{'xtrack':>8}{'lateral':>8}{'x/lat':>7}"
    )
    print(header)
    for name in SCENARIOS:
        base = load_scenario(bundled()[name])
        for profile in ("consumer_white", "consumer"):
            for est, params in ESTIMATORS.items():
                f = figures(run(with_params(replace(base, profile=PROFILES[profile]), params)))
                print(
                    f"{name:<21}{profile:<16}{est:<14}{f['pos']:>8.3f} m{f['gps']:>8.3f} m"
                    f"{f['ratio']:>7.2f}{f['heading']:>7.2f} °{f['xtrack']:>6.3f} m"
                    f"{f['lateral']:>6.3f} m{f['xtrack'] / f['lateral']:>7.2f}"
                    + ("" if f["completed"] else "  (did not complete)")
                )
    for name in FIELD_SCENARIOS:
        base = load_scenario(bundled()[name])
        for est, params in ESTIMATORS.items():
            f = figures(run(with_params(base, params)))
            print(
                f"{name:<21}{base.profile.name:<16}{est:<14}{f['pos']:>8.3f} m{f['gps']:>8.3f} m"
                f"{f['ratio']:>7.2f}{f['heading']:>7.2f} °{f['xtrack']:>6.3f} m"
                f"{f['lateral']:>6.3f} m{f['xtrack'] / f['lateral']:>7.2f}"
                + ("" if f["completed"] else "  (did not complete)")
            )
    print(
        "targets: ratio <= 0.5 (consumer_white) and <= 1 (consumer, field); heading <= 2 ° "
        "(3 ° field); x/lat <= 1.2"
    )
    print()
    base = load_scenario(bundled()["route_1km"])
    for label, start in (("straight leg", 5.0), ("across a corner", 20.0)):
        for est, params in ESTIMATORS.items():
            before, err, speed = outage_error(with_params(base, params), start)
            print(
                f"10 s GPS outage, {label:<16} {est:<14} error {before:5.2f} m as it starts, "
                f"{err:5.2f} m at the end (at {speed:.1f} m/s; target <= 1.5 m)"
            )
    print()
    estimator_cost.main()


if __name__ == "__main__":
    main()
