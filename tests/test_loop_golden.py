"""The simulation loop's results, bit for bit: seeded ``rover sim`` runs against a golden file.

Each scenario runs through :class:`~sitl.runner.LockstepRun` as ``rover sim`` runs it.
The golden file holds, per scenario, its ``metrics.json`` (without the two wall-clock
figures), a SHA-256 of its ``track.csv``, one per column of the per-cycle log (so a
failure names the columns that moved) and one of its status texts. A change made for
speed (how the loop records, how sensors are drawn, how the vehicle steps) must leave
every one of them as it was: the same samples, the same estimates, the same commands.

The scenarios cover both frames, consumer and field sensors, the sonar ring with
avoidance, sloping ground (the tilted IMU) and GPS freezes.

Regenerate (only when a change of results is meant): ``python -m tests.test_loop_golden``.
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path
from typing import Any

import pytest

from sitl.report import compute_metrics, track_csv
from sitl.runner import LOG_COLUMNS, LockstepRun
from sitl.scenario import load_scenario
from sitl.scenarios import bundled

pytestmark = pytest.mark.slow

GOLDEN = Path(__file__).parent / "data" / "loop_golden.json"
#: Scenario name and whether it belongs to the fast subset.
SCENARIOS = (
    ("route_1km_sonar", False),
    ("route_1km_ackermann", False),
    ("park_hills", True),
    ("clutter_square", True),
    ("parking_exit", True),
)
WALL_CLOCK_KEYS = ("wall_s", "realtime_factor")


def _sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def fingerprint(name: str) -> dict[str, Any]:
    """What the golden file holds for one seeded run of a bundled scenario."""
    log = LockstepRun(load_scenario(bundled()[name])).run()
    metrics = compute_metrics(log, wall_s=None)
    for key in WALL_CLOCK_KEYS:
        metrics.pop(key, None)
    return {
        # Through JSON, as metrics.json holds them (floats as repr, None as null).
        "metrics": json.loads(json.dumps(metrics)),
        "rows": int(log["time_s"].size),
        "track_csv_sha256": _sha(track_csv(log).encode()),
        "columns_sha256": {c: _sha(log[c].tobytes()) for c in LOG_COLUMNS},
        "status_texts_sha256": _sha("\n".join(log.status_texts).encode()),
    }


def _params() -> list[Any]:
    return [
        pytest.param(name, id=name, marks=() if fast else (pytest.mark.slow,))
        for name, fast in SCENARIOS
    ]


@pytest.mark.parametrize("name", _params())
def test_loop_results_are_bit_for_bit_the_golden_ones(name: str) -> None:
    golden = json.loads(GOLDEN.read_text())[name]
    got = fingerprint(name)
    moved = [c for c in LOG_COLUMNS if got["columns_sha256"][c] != golden["columns_sha256"][c]]
    assert got["rows"] == golden["rows"], "the run has a different number of cycles"
    assert not moved, f"per-cycle columns changed: {', '.join(moved)}"
    assert got["metrics"] == golden["metrics"]
    assert got["status_texts_sha256"] == golden["status_texts_sha256"], "status texts changed"
    assert got["track_csv_sha256"] == golden["track_csv_sha256"], "track.csv text changed"


def test_a_changed_result_is_caught() -> None:
    """The column hashes see a one-ulp change in one cycle; the CSV hash a centimetre."""
    golden = json.loads(GOLDEN.read_text())["park_hills"]
    log = LockstepRun(load_scenario(bundled()["park_hills"])).run()
    column = log["est_n_m"]
    i = len(column) // 2
    column[i] = math.nextafter(column[i], math.inf)
    assert _sha(column.tobytes()) != golden["columns_sha256"]["est_n_m"]
    assert _sha(track_csv(log).encode()) == golden["track_csv_sha256"], "CSV rounds to 6 digits"
    column[i] += 0.01
    assert _sha(track_csv(log).encode()) != golden["track_csv_sha256"]


def main() -> None:
    GOLDEN.write_text(
        json.dumps({name: fingerprint(name) for name, _ in SCENARIOS}, indent=1, sort_keys=True)
        + "\n"
    )
    print(f"wrote {GOLDEN}")


if __name__ == "__main__":
    main()
