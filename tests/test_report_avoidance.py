"""The avoidance metrics of :func:`sitl.report.compute_metrics` on a hand-made run log."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from autopilot.modes import ModeNumber
from sitl.report import compute_metrics, extra_path_pct, planned_length_m
from sitl.runner import LOG_COLUMNS, RunLog

DT_S = 0.1


def make_log(stop_s: float) -> RunLog:
    """1 s disarmed, 12 m north at 1 m/s with a 2 m dog-leg east, then ``stop_s`` still."""
    t_move = np.arange(0.0, 12.0, DT_S)
    n = np.concatenate([np.zeros(10), t_move, np.full(round(stop_s / DT_S), 12.0)])
    e = np.zeros_like(n)
    e[10 + 40 : 10 + 60] = np.linspace(0.0, 2.0, 20)  # out to 2 m east ...
    e[10 + 60 : 10 + 80] = np.linspace(2.0, 0.0, 20)  # ... and back
    size = n.size
    speed = np.concatenate([np.zeros(10), np.ones(t_move.size), np.zeros(size - 10 - t_move.size)])
    columns = {name: np.full(size, math.nan) for name in LOG_COLUMNS}
    columns.update(
        time_s=np.arange(size) * DT_S,
        true_n_m=n,
        true_e_m=e,
        true_speed_mps=speed,
        est_n_m=n,
        est_e_m=e,
        true_yaw_rad=np.zeros(size),
        est_yaw_rad=np.zeros(size),
        mode=np.full(size, float(ModeNumber.AUTO)),
        armed=np.concatenate([np.zeros(10), np.ones(size - 10)]),
        clearance_m=np.full(size, 0.7),
    )
    return RunLog(
        columns=columns,
        completed=True,
        collisions=0,
        waypoints_reached=1,
        gps_errors_m=np.zeros(0),
        planned_ne_m=np.array([[0.0, 0.0], [12.0, 0.0]]),
        status_texts=(),
        duration_s=float(columns["time_s"][-1]),
        pose_source="ekf",
    )


def test_extra_path_against_the_plan_and_against_an_obstacle_free_run() -> None:
    log = make_log(stop_s=3.0)
    driven = float(np.sum(np.hypot(np.diff(log["true_n_m"]), np.diff(log["true_e_m"]))))
    assert driven > 12.5  # the dog-leg adds length
    planned = compute_metrics(log, wall_s=None)
    assert planned["planned_path_m"] == pytest.approx(12.0)
    assert planned["path_length_m"] == pytest.approx(driven, abs=1e-3)
    assert planned["extra_path_reference"] == "planned"
    assert planned["extra_path_pct"] == pytest.approx(100.0 * (driven / 12.0 - 1.0), abs=0.01)
    free = compute_metrics(log, wall_s=None, reference_path_m=driven / 1.25)
    assert free["extra_path_reference"] == "obstacle_free"
    assert free["extra_path_pct"] == pytest.approx(25.0, abs=0.01)
    assert planned["min_clearance_m"] == pytest.approx(0.7)
    assert planned["collisions"] == 0


@pytest.mark.parametrize("stop_s", [0.0, 3.0, 7.5])
def test_time_stopped_counts_armed_auto_cycles_standing_still(stop_s: float) -> None:
    m = compute_metrics(make_log(stop_s), wall_s=None)
    # The first moving cycle starts at 0 m/s in this log, hence one extra cycle.
    assert m["time_stopped_s"] == pytest.approx(stop_s, abs=DT_S + 1e-9)


def test_extra_path_with_no_reference_is_null() -> None:
    assert extra_path_pct(10.0, 0.0) is None
    assert extra_path_pct(10.0, math.nan) is None
    assert extra_path_pct(math.inf, 10.0) is None
    assert extra_path_pct(9.0, 10.0) == -10.0
    log = make_log(stop_s=0.0)
    only_home = replace(log, planned_ne_m=np.zeros((1, 2)))
    assert planned_length_m(only_home) == 0.0
    assert compute_metrics(only_home, wall_s=None)["extra_path_pct"] is None


def test_the_cycle_median_is_numpys_to_the_bit() -> None:
    """time_stopped_s takes the cycle from the median step: np.median's value for even
    and odd counts, ties, signed zeros, infinities and NaN (which it passes on)."""
    from sitl.report import _median

    rng = np.random.default_rng(15)
    cases = [np.array(v) for v in ([-0.0], [0.0, -0.0], [-0.0, -0.0, -0.0], [math.inf, 1.0])]
    cases += [np.array([1.0, math.nan, 2.0]), np.array([-math.inf, math.inf, 0.5])]
    for size in range(1, 40):
        for _ in range(20):
            values = rng.normal(size=size) * 10.0 ** float(rng.integers(-8, 8))
            if rng.random() < 0.5:
                values = np.round(values, 1)  # ties
            cases.append(values)
    with np.errstate(invalid="ignore"):
        for values in cases:
            assert _median(values).hex() == float(np.median(values)).hex(), values
