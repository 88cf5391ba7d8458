"""Tests of bench.corners: the corner metric on hand-made paths, and one route end to end."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bench.corners import ROUTES, TARGET_M, corner_deviation, format_row, run_one
from sitl.scenarios import SCENARIO_DIR

#: An L: 10 m north, then 10 m east.
WAYPOINTS = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])


def test_a_path_on_the_legs_deviates_nothing() -> None:
    points = np.array([[0.0, 0.0], [5.0, 0.0], [10.0, 0.0], [10.0, 5.0], [10.0, 10.0]])
    index = np.array([0, 0, 0, 1, 1])
    assert corner_deviation(points, index, WAYPOINTS) == 0.0


def test_an_early_switch_is_not_error() -> None:
    # The executor moved on to leg 1 while the vehicle is still 2 m before the corner on
    # leg 0: the leg before counts, so that point is on the path.
    points = np.array([[8.0, 0.0], [10.0, 2.0]])
    index = np.array([1, 1])
    assert corner_deviation(points, index, WAYPOINTS) == 0.0


def test_the_worst_distance_from_the_nearest_adjacent_leg_is_reported() -> None:
    # Cutting the corner through (9.5, 0.5): 0.5 m from both legs. Off the end of the
    # last leg, the distance is to its end point.
    points = np.array([[9.5, 0.5], [10.0, 10.3], [5.0, -0.2]])
    index = np.array([0, 1, 0])
    assert corner_deviation(points, index, WAYPOINTS) == pytest.approx(0.5)
    points = np.array([[10.0, 10.6]])
    assert corner_deviation(points, np.array([1]), WAYPOINTS) == pytest.approx(0.6)


def test_rows_off_any_leg_are_left_out() -> None:
    points = np.array([[50.0, 50.0], [5.0, 0.1]])
    index = np.array([-1, 0])
    assert corner_deviation(points, index, WAYPOINTS) == pytest.approx(0.1)


def test_the_routes_files_are_there() -> None:
    for name in ROUTES.values():
        assert (SCENARIO_DIR / name).is_file()


@pytest.mark.slow
def test_right_angles_differential_meets_its_targets() -> None:
    row = run_one("right_angles", "differential", "ideal")
    assert row.completed
    # Measured 0.080 m (the old reference: 0.64 m), 0.46 mm, 1.08.
    assert row.corner_m <= TARGET_M["differential"]
    assert row.corner_m < 0.15
    assert row.straight_rms_m < 0.01
    assert row.time_ratio <= 1.2
    assert math.isfinite(row.planned_s) and row.planned_s == pytest.approx(315.0 / 2.0, rel=1e-3)
    assert "ok" in format_row(row)
