"""bench.realdata runs end to end on the shipped excerpts of the real recordings."""

from __future__ import annotations

from pathlib import Path

import pytest

from bench import realdata

pytestmark = pytest.mark.slow

EXCERPTS = Path(__file__).resolve().parent / "data" / "real"


def test_the_real_data_bench_prints_every_table_on_the_excerpts(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert realdata.main(["--data", str(EXCERPTS), "--seeds", "1"]) == 0
    out = capsys.readouterr().out
    for heading in (
        "## Car (WID), RTK-class GNSS as input",
        "## Car, consumer GPS error added",
        "## Car, 10 s GPS outages",
        "## Husky",
        "cost:",
    ):
        assert heading in out
    assert "wid_car_trial00_3000" in out
    assert "heading_course_median_deg" in out and "ekf_check_over_s" in out
    assert out.rstrip().endswith(("all targets met", "some targets missed"))


def test_the_real_data_bench_says_so_when_there_is_no_data(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert realdata.main(["--data", str(tmp_path / "absent")]) == 2
    assert "no real recordings at" in capsys.readouterr().err
