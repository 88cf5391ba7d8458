"""bench.realdata runs end to end on the shipped excerpts of the real recordings."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from autopilot.messages import ImuSample
from bench import realdata
from sitl.recordings import Recording
from sitl.replay import ReplayResult, Track

pytestmark = pytest.mark.slow

EXCERPTS = Path(__file__).resolve().parent / "data" / "real"


def test_the_real_data_bench_prints_every_table_on_the_excerpts(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert realdata.main(["--data", str(EXCERPTS), "--seeds", "1"]) == 0
    out = capsys.readouterr().out
    for heading in (
        "## Car (WID), RTK-class GNSS as input",
        "## Car, the RTK-class GNSS thinned to a 1 Hz receiver's fixes",
        "## Car, the heading from the GPS course alone",
        "## Car, the log begun on the move",
        "## Car, consumer GPS error added",
        "## Car, 10 s GPS outages",
        "## Husky",
        "cost:",
    ):
        assert heading in out
    assert "wid_car_trial00_3000" in out
    # The 1 Hz receiver: every row with no glitch, reset, frozen call or "GPS lost".
    slow = out.split("1 Hz receiver's fixes")[1].split("\n## ")[0].splitlines()
    rows = [line.split() for line in slow if line.startswith("wid_car")]
    assert rows and all(row[3:] == ["0", "0", "0", "0"] for row in rows), slow
    assert "heading_course_median_deg" in out and "ekf_check_over_s" in out
    assert "the heading from the GPS course alone (EK3_SRC1_YAW 2): ekf_ref_rmse_m" in out
    # What the recording itself allows, beside the targets.
    assert "ref_floor_m" in out and "imu_accel_p99" in out and "floor_ratio" in out
    assert out.rstrip().endswith(("all targets met", "some targets missed"))


def test_the_real_data_bench_says_so_when_there_is_no_data(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert realdata.main(["--data", str(tmp_path / "absent")]) == 2
    assert "no real recordings at" in capsys.readouterr().err


def test_a_log_begun_later_keeps_the_samples_from_then_with_their_times_from_0() -> None:
    samples = tuple(
        ImuSample(
            time_s=0.5 * k, gyro_x_radps=0.0, gyro_y_radps=0.0, gyro_z_radps=float(k),
            accel_x_mps2=0.0, accel_y_mps2=0.0, accel_z_mps2=-9.8,
            mag_x_ga=0.2, mag_y_ga=0.0, mag_z_ga=0.4,
        )
        for k in range(10)
    )  # fmt: skip
    rec = Recording(source="x", kind="csv", samples=samples, start_unix_s=1.0e9)
    later = realdata.started_at(rec, 2.0)
    assert [s.time_s for s in later.samples] == [0.0, 0.5, 1.0, 1.5, 2.0, 2.5]
    assert later.samples == tuple(
        dataclasses.replace(s, time_s=s.time_s - 2.0) for s in samples[4:]
    )
    assert later.start_unix_s == 1.0e9 + 2.0 and later.source == rec.source


def _track(t: np.ndarray, n: np.ndarray, e: np.ndarray) -> np.ndarray:
    return np.column_stack([t, n, e])


def test_the_reference_floor_is_the_reference_s_own_fix_to_fix_noise() -> None:
    t = np.arange(0.0, 60.0, 0.2)
    # A car speeding up at 0.5 m/s² while curving: a smooth track.
    n = 5.0 * t + 0.25 * t * t
    e = 20.0 * np.sin(t / 20.0)
    assert realdata.reference_floor(_track(t, n, e)) < 0.01
    noise = np.random.default_rng(3).normal(0.0, 0.1, (2, len(t)))
    floor = realdata.reference_floor(_track(t, n + noise[0], e + noise[1]))
    # √2·0.1 less what an 11-point quadratic takes up of it.
    assert 0.09 < floor < 0.14


def test_a_reference_that_jumps_implies_accelerations_no_car_has() -> None:
    t = np.arange(0.0, 20.0, 0.2)
    n = 5.0 * t + 0.5 * t * t  # 1 m/s² along the road
    e = np.zeros_like(t)
    steady = realdata.implied_acceleration(_track(t, n, e))
    assert np.allclose(steady, 1.0)
    e[50] = 2.0  # 2 m sideways within a fix interval, and back
    jumped = realdata.implied_acceleration(_track(t, n, e))
    assert jumped.max() > 50.0
    assert int(np.sum(jumped > 5.0)) == 3


def test_the_imu_s_felt_acceleration_leaves_out_its_mount_and_slope() -> None:
    samples = [
        ImuSample(
            time_s=0.01 * k,
            gyro_x_radps=0.0,
            gyro_y_radps=0.0,
            gyro_z_radps=0.0,
            # A 4° slope's g·sin θ and a mounting offset, and braking at 3 m/s² for 1 s.
            accel_x_mps2=0.68 + 0.1 - (3.0 if 500 <= k < 600 else 0.0),
            accel_y_mps2=-0.2,
            accel_z_mps2=-9.8,
            mag_x_ga=0.2,
            mag_y_ga=0.0,
            mag_z_ga=0.4,
        )
        for k in range(2000)
    ]
    felt = realdata.imu_horizontal_accel(
        Recording(source="test", kind="csv", samples=tuple(samples))
    )
    assert len(felt) == 100
    assert float(np.median(felt)) < 1e-9
    assert int(np.sum(np.isclose(felt, 3.0))) == 5


def test_the_floor_ratio_is_the_share_of_an_added_error_no_filter_can_remove() -> None:
    t = np.arange(0.0, 100.0, 0.2)
    ref = _track(t, 5.0 * t, np.zeros_like(t))
    offset = ref + np.array([0.0, 0.6, 0.8])  # a steady 1 m error: all slow
    assert realdata.drift_floor_ratio(offset, ref) == pytest.approx(1.0)
    white = np.random.default_rng(5).normal(0.0, 0.7, (len(t), 2))
    noisy = ref + np.column_stack([np.zeros_like(t), white])
    assert realdata.drift_floor_ratio(noisy, ref) < 0.2
    both = ref + np.column_stack([np.zeros_like(t), white + np.array([0.6, 0.8])])
    # 1 m of slow error beside √2·0.7 m of white: 1/√(1 + 0.98), about 0.71.
    assert 0.66 < realdata.drift_floor_ratio(both, ref) < 0.76


def test_the_real_data_bench_replays_one_vehicle_with_a_parameter(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """``--only husky`` replays the Husky alone; ``--param`` reaches every replay (a
    heading source that fuses no compass changes the Husky's figures)."""

    def heading_line(*extra: str) -> str:
        assert realdata.main(["--data", str(EXCERPTS), "--only", "husky", *extra]) == 0
        out = capsys.readouterr().out
        assert "## Husky" in out and "## Car" not in out
        return next(line for line in out.splitlines() if line.startswith("heading_course"))

    assert heading_line() != heading_line("--param", "EK3_SRC1_YAW=2")


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--param", "NOPE=1"], "unknown parameter NOPE"),
        (["--param", "EK3_GBIAS_P_NSE"], "expected NAME=VALUE"),
        (["--param", "EK3_GBIAS_P_NSE=1"], "EK3_GBIAS_P_NSE"),
    ],
)
def test_the_real_data_bench_refuses_a_bad_parameter(
    argv: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert realdata.main(["--data", str(EXCERPTS), *argv]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1


def test_the_rmse_within_a_window_compares_each_fix_with_the_output_before_it() -> None:
    """The output 1 m east of the reference, and 3 m in [10, 20) s, compared at the fix
    times less GPS1_DELAY_MS: the window sees only its own errors."""
    t = np.arange(0.0, 30.0, 0.01)
    n = 2.0 * t
    east = np.where((t >= 10.0 - 0.1) & (t < 20.0 - 0.1), 3.0, 1.0)
    track = Track(
        t=t, n=n, e=east, yaw=t * 0, speed=t * 0 + 2.0, sigma=t * 0,
        pos_ratio=t * 0, vel_ratio=t * 0, yaw_ratio=t * 0,
    )  # fmt: skip
    fixes = np.arange(0.2, 30.0, 0.2)
    reference = _track(fixes, 2.0 * (fixes - 0.1), fixes * 0)
    result = ReplayResult(
        metrics={}, track=track, gps_input=reference, reference=reference, events=[],
        outages=(), delay_s=0.1,
    )  # fmt: skip
    assert realdata.rmse_within(result, 10.0, 20.0) == pytest.approx(3.0, abs=1e-6)
    assert realdata.rmse_within(result, 0.0, 9.8) == pytest.approx(1.0, abs=1e-6)
    assert np.isnan(realdata.rmse_within(result, 40.0, 50.0))
