"""The lockstep runner's bookkeeping: its log table and its GPS outage and freeze windows.

The log is packed row by row into a table allocated for the run; a run longer than one
allocation grows it, and that must not change a value. The windows are scanned only at
their edges; that must switch the GPS at exactly the cycles a scan of every window at
every cycle would.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from sitl import runner as runner_module
from sitl.runner import LOG_COLUMNS, LockstepRun, Windows
from sitl.scenario import Scenario, load_scenario
from sitl.scenarios import bundled


def short_scenario(**changes: object) -> Scenario:
    scenario = load_scenario(bundled()["square_ideal"])
    return dataclasses.replace(scenario, time_limit_s=12.0, **changes)  # type: ignore[arg-type]


def brute_force(windows: tuple[tuple[float, float], ...], now: float) -> bool:
    return any(start <= now < start + length for start, length in windows)


@pytest.mark.parametrize(
    "windows",
    [
        ((2.0, 1.0),),
        ((2.0, 1.0), (2.5, 1.0)),  # overlapping
        ((1.0, 1.0), (2.0, 0.5)),  # touching
        ((3.0, 0.0),),  # empty
        ((0.0, 0.3), (0.1, 0.05), (5.0, 2.0)),  # from the first cycle, nested
        ((0.33, 0.07), (0.41, 1e-9)),  # edges between cycles
    ],
)
def test_windows_answer_as_a_scan_of_every_window_at_every_time(
    windows: tuple[tuple[float, float], ...],
) -> None:
    for dt in (0.02, 0.03, 1.0 / 7.0):
        inside = Windows(windows)
        for k in range(400):
            now = k * dt
            assert inside.inside(now) == brute_force(windows, now), (windows, dt, k)


def test_outages_and_freezes_switch_at_the_cycles_they_did() -> None:
    outages = ((2.0, 1.0), (2.5, 1.5), (6.0, 0.0), (7.01, 0.5))
    freezes = ((4.0, 1.5), (5.5, 0.3), (9.999, 1.0))
    log = LockstepRun(short_scenario(gps_outages=outages, gps_freezes=freezes)).run()
    expected = []
    on, frozen = True, False
    for now in log["time_s"]:
        lost = brute_force(outages, now)
        if lost == on:
            on = not lost
            expected.append(f"{now:9.2f} simulated GPS {'on' if on else 'off'}")
        if brute_force(freezes, now) != frozen:
            frozen = not frozen
            expected.append(f"{now:9.2f} simulated GPS {'frozen' if frozen else 'unfrozen'}")
    got = [text for text in log.status_texts if "simulated GPS" in text]
    assert got == expected
    assert len(got) == 8  # each union of windows switches off (or freezes) and back


def test_a_table_that_grows_holds_what_one_allocation_holds(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    scenario = short_scenario(gps_outages=((3.0, 1.0),))
    whole = LockstepRun(scenario).run()
    monkeypatch.setattr(runner_module, "_MAX_ALLOCATED_ROWS", 7)
    grown = LockstepRun(scenario).run()
    assert whole["time_s"].size == grown["time_s"].size == 601
    for column in LOG_COLUMNS:
        assert whole[column].tobytes() == grown[column].tobytes(), column
    assert whole.status_texts == grown.status_texts
    # The rows used only, each column one view of a table of its own.
    table = whole["time_s"].base
    assert isinstance(table, np.ndarray) and table.shape == (601, len(LOG_COLUMNS))
