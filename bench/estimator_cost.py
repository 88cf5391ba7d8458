"""Cost of the estimators per control cycle, replaying one recorded sensor stream.

Run: ``python -m bench.estimator_cost``. The stream is the board's samples
from the 1 km consumer-profile route (about 24 000 control cycles). Each
estimator replays the same stream; the figure is the wall time per control
cycle, i.e. one predict plus the average share of the updates (target for the
EKF: < 60 µs), printed beside the complementary filter's and beside the
whole simulator's cycle so the share of the loop is visible.
"""

from __future__ import annotations

import time

from autopilot.ekf import Ekf
from autopilot.estimator import PoseEstimator
from autopilot.messages import SensorSample
from autopilot.pose import ComplementaryPose
from sitl.runner import LockstepRun
from sitl.scenario import load_scenario
from sitl.scenarios import bundled

TARGET_US = 60.0


def record_stream(name: str) -> tuple[list[list[SensorSample]], float]:
    """The samples of every control cycle of a run, and the run's wall time per cycle."""
    sim = LockstepRun(load_scenario(bundled()[name]))
    cycles: list[list[SensorSample]] = []
    board_samples = sim.board.samples

    def recording() -> list[SensorSample]:
        samples = board_samples()
        cycles.append(samples)
        return samples

    sim.board.samples = recording  # type: ignore[method-assign]
    start = time.perf_counter()
    sim.run()
    wall = time.perf_counter() - start
    return cycles, wall / max(len(cycles), 1)


def replay_us(estimator: PoseEstimator, cycles: list[list[SensorSample]], repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        start = time.perf_counter()
        for samples in cycles:
            for sample in samples:
                estimator.handle(sample)
        best = min(best, time.perf_counter() - start)
    return best / len(cycles) * 1e6


def main() -> None:
    cycles, loop_s = record_stream("route_1km")
    sim = LockstepRun(load_scenario(bundled()["route_1km"]))
    frame = sim.vehicle.frame
    ekf_us = min(replay_us(Ekf(frame), cycles, 1) for _ in range(3))
    comp_us = min(replay_us(ComplementaryPose(frame), cycles, 1) for _ in range(3))
    loop_us = loop_s * 1e6
    print(f"stream: route_1km, {len(cycles)} control cycles, {sum(len(c) for c in cycles)} samples")
    print(
        f"EKF                    {ekf_us:6.1f} us per cycle  "
        f"(target < {TARGET_US:.0f} us: {ekf_us / TARGET_US:.2f} of budget)"
    )
    print(
        f"complementary filter   {comp_us:6.1f} us per cycle  (EKF / complementary "
        f"{ekf_us / comp_us:.1f}x)"
    )
    print(f"whole simulator cycle  {loop_us:6.1f} us (EKF share {ekf_us / loop_us:.0%})")


if __name__ == "__main__":
    main()
