"""Smoke test of the avoidance benchmark (:mod:`bench.avoidance`): 2 worlds, a 30 m leg.

The benchmark is not a test (it asserts no figure of merit); this checks that it runs
end to end for both frames and the three controllers, that its table prints, and that
the pieces its baselines stand on (the ray probe, the contact guard) are right.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from bench import avoidance
from sitl.scenario import load_scenario
from sitl.scenarios import bundled
from sitl.world import Circle, Polygon, World

pytestmark = pytest.mark.slow


def test_ray_probe_on_a_circle_and_a_wall() -> None:
    world = World(
        [Circle(n_m=5.0, e_m=0.0, radius_m=1.0)],
        [Polygon(((4.0, 10.0), (5.0, 10.0), (5.0, 12.0), (4.0, 12.0)))],
    )
    probe = avoidance.RayProbe(world, inflate_m=0.5)
    north, east, south = np.array([0.0]), np.array([math.pi / 2]), np.array([math.pi])
    assert probe.free_m(0.0, 0.0, north, 8.0)[0] == pytest.approx(3.5)
    assert probe.free_m(0.0, 0.0, east, 8.0)[0] == 8.0  # capped at the range
    assert probe.free_m(0.0, 11.0, north, 8.0)[0] == pytest.approx(3.5)  # the wall's face
    assert probe.free_m(4.5, 8.0, east, 8.0)[0] == pytest.approx(1.5)  # its side
    assert probe.free_m(4.5, 8.0, east, 1.0)[0] == 1.0
    # Inside the inflation of the wall: blocked towards it, free away from it.
    assert probe.free_m(3.7, 11.0, north, 8.0)[0] == 0.0
    assert probe.free_m(3.7, 11.0, south, 8.0)[0] == 8.0
    # Inside the inflated circle: blocked towards its centre only.
    assert probe.free_m(3.8, 0.0, north, 8.0)[0] == 0.0
    assert probe.free_m(3.8, 0.0, south, 8.0)[0] == 8.0
    several = probe.free_m(0.0, 0.0, np.radians([0.0, 10.0, 90.0]), 8.0)
    assert several[0] < several[1] < several[2] == 8.0


def test_the_benchmark_runs_on_two_worlds_for_both_frames() -> None:
    rows = avoidance.run(2, "cul_de_sac")
    assert [(r.frame, r.controller) for r in rows] == [
        (frame, controller)
        for frame in ("differential", "ackermann")
        for controller in avoidance.CONTROLLERS
    ]
    for r in rows:
        assert r.runs == 2
        assert 0.0 <= r.completed_pct <= 100.0
        assert r.worlds_hit <= 2 and r.collisions >= r.worlds_hit
        assert math.isnan(r.median_extra_pct) or -50.0 < r.median_extra_pct < 200.0
        if r.controller != "vehicle":
            assert r.collisions == 0, r  # the baselines' contact guard holds
    by_key = {(r.frame, r.controller): r for r in rows}
    # Stop-and-wait never gets past a blocked leg; the bearing probe gets round.
    assert by_key[("differential", "stop-and-wait")].completed_pct == 0.0
    assert by_key[("differential", "bendy-ruler")].completed_pct > 0.0
    lines = avoidance.report(rows)
    assert len(lines) == 1 + len(rows) + 4 + 1
    assert all(c in lines[0] for c in ("completed", "collisions", "median extra path"))
    scenario = load_scenario(bundled()["cul_de_sac"])
    assert avoidance.vehicle_avoidance(scenario).startswith(("active", "unavailable ("))
