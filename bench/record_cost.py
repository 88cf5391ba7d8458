"""Cost of making the records the control loop makes every cycle, by class and by maker.

Run: ``python -m bench.record_cost``. For the tracker's output (ten fields) and the
EKF's output pose (four), the time to make one through the class (its ``fast_init``
``__init__``) and through :func:`autopilot.records.fast_maker`, measured in
alternation in this run (the least of several repeats of each), with their ratio and
the machine's load beside them. The two make equal records (checked first).
"""

from __future__ import annotations

import os
import timeit
from collections.abc import Callable
from typing import Any

from autopilot.records import fast_maker
from autopilot.tracker import Pose2D, TrackerOutput

OUTPUT_FIELDS: dict[str, Any] = {
    "speed_mps": 1.2,
    "yaw_rate_radps": -0.05,
    "xtrack_m": 0.003,
    "along_m": 41.5,
    "wp_dist_m": 58.5,
    "ref_n_m": 41.8,
    "ref_e_m": 0.0,
    "target_bearing_rad": 0.01,
    "leg_bearing_rad": 0.0,
    "maneuvering": False,
}
POSE_FIELDS: dict[str, Any] = {"n_m": 41.5, "e_m": 0.003, "yaw_rad": 0.01, "speed_mps": 1.2}


def _bound(make: Callable[..., object], fields: dict[str, Any]) -> Callable[[], object]:
    def call() -> object:
        return make(**fields)

    return call


def best_us(make: Callable[[], object], number: int, repeats: int) -> float:
    return 1e6 * min(timeit.repeat(make, number=number, repeat=repeats)) / number


def main() -> int:
    number, repeats = 100_000, 5
    print(f"record_cost: load {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
    for cls, fields in ((TrackerOutput, OUTPUT_FIELDS), (Pose2D, POSE_FIELDS)):
        maker = fast_maker(cls)
        if maker(**fields) != cls(**fields):
            raise SystemExit(f"{cls.__name__}: the maker's record differs from the class's")
        by_class: list[float] = []
        by_maker: list[float] = []
        make_by_class = _bound(cls, fields)
        make_by_maker = _bound(maker, fields)
        for _ in range(3):  # alternated, so that a change of load hits both
            by_class.append(best_us(make_by_class, number, repeats))
            by_maker.append(best_us(make_by_maker, number, repeats))
        c, m = min(by_class), min(by_maker)
        print(
            f"{cls.__name__:14s} class {c:6.3f} µs   fast_maker {m:6.3f} µs   "
            f"class / maker {c / m:4.2f}×"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
