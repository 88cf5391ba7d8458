"""A short soak: the looping mission keeps its state and its pace (``bench/soak.py``)."""

from __future__ import annotations

import pytest

from bench.soak import LAP_SPREAD_TARGET, soak

pytestmark = pytest.mark.slow


def test_a_mission_looping_for_ever_keeps_its_order_and_its_pace() -> None:
    r = soak(minutes=6)
    assert r.mission_running and r.lap_order_ok
    assert len(r.laps) >= 2
    # Every waypoint of every lap, in order, nothing skipped or repeated.
    nav = r.nav_seqs
    assert r.reached == [nav[i % len(nav)] for i in range(len(r.reached))]
    assert r.lap_spread() <= LAP_SPREAD_TARGET
    assert len(r.rss_mb) == len(r.wall_s) == 6
