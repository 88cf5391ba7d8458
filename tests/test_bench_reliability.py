"""The combined reliability report: its rows and verdicts (the benchmarks run elsewhere)."""

from __future__ import annotations

import pytest

from bench.reliability import Row, format_rows, matrix_rows

pytestmark = pytest.mark.slow


def test_a_missed_target_is_shown_and_counted() -> None:
    rows = [
        Row(area="flood", case="10,000/s", figure="loop 49.9 Hz", target="≥ 49.5 Hz", ok=True),
        Row(area="kill -9", case="plans", figure="1 torn", target="0 torn", ok=False),
    ]
    lines = format_rows(rows)
    assert lines[1].endswith("ok") and lines[2].endswith("MISSED")
    assert lines[-1] == "1 of 2 met"


def test_the_failsafe_rows_cover_every_fault_and_meet_the_target() -> None:
    rows = matrix_rows()
    assert len(rows) == 9 and all(r.area == "failsafe" for r in rows)
    assert all(r.ok for r in rows), [r for r in rows if not r.ok]
