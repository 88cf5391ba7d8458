"""``rover tune``: tune files, the trial reduction, the .parm file, and real Dask runs.

The cluster tests run ``tests/data/tune_small.toml`` (6 trials of 2 runs of 4 simulated
seconds, 3 trials at a time) on a real LocalCluster of 2 workers: the best trial is the
feasible one with the longest path, its values are what ``tuned.parm`` says (read by
pymavlink's own parameter-file reader, the one MAVProxy's ``param load`` uses), a second
tune in another directory gives the same trials, and a tune whose last part was lost
runs only that part's runs again and ends with the same files.
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path
from typing import Any

import optuna
import pytest

from campaign.spec import CampaignError
from campaign.tune import (
    METRICS,
    PARM,
    TRIALS_CSV,
    Trial,
    best,
    parm_text,
    parse_tune,
    reduce,
    suggest,
)
from rover.cli import main

ROOT = Path(__file__).resolve().parent.parent
SMALL = ROOT / "tests" / "data" / "tune_small.toml"

BASE: dict[str, Any] = {
    "campaign": {"scenarios": ["square_ideal"], "runs": 2, "seed": 1},
    "set": {"run.time_limit_s": 4.0},
    "sweep": {"WP_SPEED": {"random": [1.0, 3.0]}},
    "tune": {"trials": 4, "minimize": "xtrack_rms_m"},
}


def _with(**changes: Any) -> dict[str, Any]:
    data = {k: dict(v) for k, v in BASE.items()}
    for table, value in changes.items():
        if value is None:
            data.pop(table)
        else:
            data[table] = value
    return data


@pytest.mark.parametrize(
    ("data", "message"),
    [
        (_with(tune=None), "[tune]: table is required"),
        (_with(tune={"trials": 4}), "needs exactly one of minimize = METRIC or maximize"),
        (
            _with(tune={"trials": 4, "minimize": "a", "maximize": "b"}),
            "needs exactly one of minimize",
        ),
        (_with(tune={"trials": 0, "minimize": "xtrack_rms_m"}), "[tune] trials: must be"),
        (_with(tune={"trials": 2, "minimize": "speed"}), "unknown metric 'speed'"),
        (
            _with(tune={"trials": 2, "minimize": "xtrack_rms_m", "batch": 0}),
            "[tune] batch: must be",
        ),
        (
            _with(tune={"trials": 2, "minimize": "xtrack_rms_m", "sampler": "grid"}),
            "[tune] sampler: must be one of tpe, random",
        ),
        (
            _with(tune={"trials": 2, "minimize": "xtrack_rms_m", "trails": 3}),
            "unknown key 'trails'",
        ),
        (
            _with(tune={"trials": 2, "minimize": "xtrack_rms_m", "require": {"collisions": 0}}),
            "[tune.require] collisions: must be { min = NUMBER }",
        ),
        (
            _with(
                tune={
                    "trials": 2,
                    "minimize": "xtrack_rms_m",
                    "require": {"completed": {"min": 1, "max": 0}},
                }
            ),
            "min 1 is greater than max 0",
        ),
        (_with(sweep=None), "[sweep]: a tune needs at least one swept key"),
        (_with(sweep={"WP_SPEDE": [1.0]}), "unknown parameter WP_SPEDE"),
    ],
)
def test_a_bad_tune_file_is_one_line_naming_the_file(data: dict[str, Any], message: str) -> None:
    with pytest.raises(CampaignError) as caught:
        parse_tune(data, Path("t.toml"))
    text = str(caught.value)
    assert text.startswith("t.toml: ") and "\n" not in text
    assert message in text


def test_every_metric_a_tune_may_name_is_a_number_of_metrics_json() -> None:
    from campaign.client import task_of
    from campaign.run import run_task
    from campaign.spec import iter_runs, parse_campaign

    campaign = parse_campaign(
        {"campaign": {"scenarios": ["square_ideal"]}, "set": {"run.time_limit_s": 1.0}},
        Path("c.toml"),
    )
    row = run_task(task_of(next(iter_runs(campaign)), campaign, keep_track=False))
    assert row["status"] == "ok"
    assert set(row) >= METRICS
    assert {"completed", "collisions", "path_length_m", "duration_s"} < METRICS
    assert all(isinstance(row[m], bool | int | float) or row[m] is None for m in METRICS)
    # The metrics that are not numbers are not offered.
    assert not {k for k, v in row.items() if isinstance(v, str)} & METRICS


def test_suggestions_are_within_the_swept_values() -> None:
    tune = parse_tune(
        _with(
            sweep={
                "WP_SPEED": {"random": [1.0, 3.0]},
                "WP_RADIUS": {"min": 0.5, "max": 2.0, "count": 4},
                "vehicle.frame": ["differential", "ackermann"],
                "WP_PIVOT_ANGLE": {"choice": [30, 60]},
            }
        ),
        Path("t.toml"),
    )
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=3))
    seen: dict[str, set[Any]] = {axis.key: set() for axis in tune.axes}
    for _ in range(30):
        trial = study.ask()
        for axis in tune.axes:
            seen[axis.key].add(suggest(trial, axis))
        study.tell(trial, 0.0)
    assert all(1.0 <= v <= 3.0 and v == float(f"{v:.6g}") for v in seen["WP_SPEED"])
    assert seen["WP_RADIUS"] == {0.5, 1.0, 1.5, 2.0}
    assert seen["vehicle.frame"] == {"differential", "ackermann"}
    assert seen["WP_PIVOT_ANGLE"] == {30, 60}


def _tune_with_requirements() -> Any:
    tune = {
        "trials": 3,
        "minimize": "extra_path_pct",
        "require": {"collisions": {"max": 0}, "completed": {"min": 0.99}},
    }
    return parse_tune(_with(tune=tune), Path("t.toml"))


def _rows(trial: Trial, runs: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    trial.run_ids = [f"{trial.number}-{i}" for i in range(len(runs))]
    return {rid: {"run_id": rid, **r} for rid, r in zip(trial.run_ids, runs, strict=True)}


def test_the_best_trial_is_feasible_and_a_failed_run_makes_a_trial_infeasible() -> None:
    tune = _tune_with_requirements()
    ok = {"status": "ok", "collisions": 0, "completed": True}
    trials = [Trial(number=n, values={"WP_SPEED": 1.0 + n}, run_ids=[]) for n in range(4)]
    rows: dict[str, dict[str, Any]] = {}
    # 0: the least extra path, but one run collided; 1: feasible; 2: a failed run;
    # 3: as good as 1 (a tie goes to the first).
    rows |= _rows(trials[0], [{**ok, "extra_path_pct": 1.0}, {**ok, "collisions": 1}])
    rows |= _rows(trials[1], [{**ok, "extra_path_pct": 4.0}, {**ok, "extra_path_pct": 2.0}])
    rows |= _rows(trials[2], [{**ok, "extra_path_pct": 0.5}, {"status": "failed"}])
    rows |= _rows(trials[3], [{**ok, "extra_path_pct": 3.0}, {**ok, "extra_path_pct": 3.0}])
    for trial in trials:
        reduce(tune, trial, rows)
    assert [t.feasible for t in trials] == [False, True, False, True]
    assert trials[0].constraints == (0.0, 0.5, 0.0)  # mean collisions 0.5 > 0
    assert trials[2].constraints[0] == 1.0  # one failed run
    assert trials[1].value == pytest.approx(3.0)
    found = best(tune, trials)
    assert found is trials[1]
    assert best(tune, [trials[0], trials[2]]) is None


def test_the_parm_file_is_ardupilots_name_value_format(tmp_path: Path) -> None:
    from pymavlink.mavparm import MAVParmDict

    tune = parse_tune(
        _with(
            sweep={
                "WP_SPEED": {"random": [1.0, 3.0]},
                "vehicle.frame": ["differential", "ackermann"],
                "WP_RADIUS": [1.0, 2.0],
            }
        ),
        Path("t.toml"),
    )
    trial = Trial(
        number=2,
        values={"WP_SPEED": 2.34567, "vehicle.frame": "ackermann", "WP_RADIUS": 2.0},
        run_ids=["a", "b"],
        value=0.25,
    )
    path = tmp_path / PARM
    path.write_text(parm_text(tune, trial, 4), encoding="utf-8")
    lines = path.read_text(encoding="utf-8").splitlines()
    assert lines[0].startswith("# rover tune t: trial 2, the best of 4")
    assert "# vehicle.frame = ackermann (a scenario field, not a parameter)" in lines
    loaded = MAVParmDict()
    assert loaded.load(str(path))
    assert dict(loaded) == {"WP_SPEED": 2.34567, "WP_RADIUS": 2.0}


# ---------------------------------------------------------------------------------------
# On a real LocalCluster


def _trials(out: Path) -> list[dict[str, str]]:
    return list(csv.DictReader(io.StringIO((out / TRIALS_CSV).read_text(encoding="utf-8"))))


@pytest.fixture(scope="module")
def tuned(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    out = tmp_path_factory.mktemp("tune") / "out"
    capture = io.StringIO()
    from contextlib import redirect_stdout

    with redirect_stdout(capture):
        code = main(["tune", str(SMALL), "--out", str(out), "--workers", "2"])
    assert code == 0, capture.getvalue()
    return out, capture.getvalue()


@pytest.mark.slow
def test_a_tune_on_a_local_cluster_prints_and_writes_its_best_trial(
    tuned: tuple[Path, str],
) -> None:
    import pyarrow.parquet as pq
    from pymavlink.mavparm import MAVParmDict

    out, printed = tuned
    trials = _trials(out)
    assert [int(t["trial"]) for t in trials] == list(range(6))
    assert all(t["feasible"] == "1" and t["ok_runs"] == "2" for t in trials)
    speeds = [float(t["WP_SPEED"]) for t in trials]
    assert all(1.0 <= s <= 3.0 for s in speeds) and len(set(speeds)) == 6
    assert {float(t["WP_RADIUS"]) for t in trials} <= {0.5, 1.0, 2.0}
    # In 4 s the fastest trial drives the longest path: it is the best.
    paths = [float(t["objective"]) for t in trials]
    winner = max(range(6), key=lambda i: (paths[i], -i))
    assert speeds[winner] == max(speeds)
    loaded = MAVParmDict()
    assert loaded.load(str(out / PARM))
    assert loaded["WP_SPEED"] == pytest.approx(speeds[winner], abs=1e-9)
    assert loaded["WP_RADIUS"] == float(trials[winner]["WP_RADIUS"])
    assert f"best: trial {winner}: WP_SPEED = " in printed
    rows = pq.read_table(out / "runs.parquet").to_pylist()
    assert len(rows) == len({r["run_id"] for r in rows}) == 12
    assert [r["index"] for r in rows] == list(range(12))
    # The trial's runs are its replicates: the seeds repeat from trial to trial.
    assert [r["seed"] for r in rows[:2]] == [r["seed"] for r in rows[2:4]]
    for trial, first in zip(trials, range(0, 12, 2), strict=True):
        mine = rows[first : first + 2]
        assert {r["WP_SPEED"] for r in mine} == {float(trial["WP_SPEED"])}
        mean = sum(r["path_length_m"] for r in mine) / 2
        assert math.isclose(mean, float(trial["objective"]), rel_tol=1e-5)


@pytest.mark.slow
def test_the_same_tune_elsewhere_gives_the_same_trials(
    tuned: tuple[Path, str], tmp_path: Path
) -> None:
    out, _ = tuned
    other = tmp_path / "other"
    assert main(["tune", str(SMALL), "--out", str(other), "--workers", "2"]) == 0
    assert (other / TRIALS_CSV).read_text() == (out / TRIALS_CSV).read_text()
    assert (other / PARM).read_text() == (out / PARM).read_text()


@pytest.mark.slow
def test_a_tune_resumes_running_only_its_missing_runs(
    tuned: tuple[Path, str], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import shutil

    import pyarrow.parquet as pq

    out, _ = tuned
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    for name in (TRIALS_CSV, PARM, "runs.parquet"):
        (copy / name).unlink()
    # The second batch's rows (a batch ends with a part of its own): lost, as with a
    # crash before their part was written.
    for part in (copy / "parts").glob("part-*.parquet"):
        if min(pq.read_table(part, columns=["index"]).column("index").to_pylist()) >= 6:
            part.unlink()
    assert main(["tune", str(SMALL), "--out", str(copy), "--workers", "2"]) == 0
    printed = capsys.readouterr()
    assert "6 runs already recorded" in printed.out
    assert "6/6 runs (0 failed, 0 timeout)" in printed.err  # only the lost batch ran
    assert (copy / TRIALS_CSV).read_text() == (out / TRIALS_CSV).read_text()
    assert (copy / PARM).read_text() == (out / PARM).read_text()
    # Everything recorded: no cluster at all, the same answer.
    assert main(["tune", str(SMALL), "--out", str(copy), "--workers", "2"]) == 0
    printed = capsys.readouterr()
    assert "12 runs already recorded" in printed.out and "cluster:" not in printed.out
    assert (copy / PARM).read_text() == (out / PARM).read_text()


@pytest.mark.slow
def test_a_tune_goes_on_with_more_trials_in_its_directory(
    tuned: tuple[Path, str], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import shutil

    out, _ = tuned
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    longer = tmp_path / "longer.toml"
    longer.write_text(SMALL.read_text().replace("trials = 6", "trials = 8"))
    assert main(["tune", str(longer), "--out", str(copy), "--workers", "2"]) == 0
    printed = capsys.readouterr()
    assert "12 runs already recorded" in printed.out
    assert "4/4 runs (0 failed, 0 timeout)" in printed.err  # trials 6 and 7 only
    before = (out / TRIALS_CSV).read_text().splitlines()
    after = (copy / TRIALS_CSV).read_text().splitlines()
    assert len(after) == 1 + 8 and after[:7] == before


@pytest.mark.slow
def test_a_tune_refuses_another_tunes_directory(
    tuned: tuple[Path, str], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import shutil

    out, _ = tuned
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    changed = tmp_path / "changed.toml"
    changed.write_text(SMALL.read_text().replace("batch = 3", "batch = 2"))
    assert main(["tune", str(changed), "--out", str(copy)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "holds the results of another campaign" in err
    assert "use another --out" in err and "--force" not in err


@pytest.mark.slow
def test_mavproxy_loads_the_parm_file_into_rover_sitl(
    tuned: tuple[Path, str], tmp_path: Path
) -> None:
    """The ground station's own ``param load``: every value of tuned.parm set on the
    vehicle and read back (MAVProxy fetches the list first, as it does at connect)."""
    import socket
    import time

    from pymavlink.mavparm import MAVParmDict
    from sitl_process import connect, free_port, read_param, running_mavproxy, running_sitl

    out, _ = tuned
    wanted = MAVParmDict()
    assert wanted.load(str(out / PARM))
    udp_port = free_port()
    tcp_port = free_port(socket.SOCK_STREAM)
    args = ["--scenario", "square_ideal"]
    args += ["--gcs", f"udpout:127.0.0.1:{udp_port}", "--gcs", f"tcpin:127.0.0.1:{tcp_port}"]
    with (
        running_sitl(tmp_path / "state", *args),
        running_mavproxy(f"udpin:127.0.0.1:{udp_port}", tmp_path, "set param_ftp 0") as mp,
    ):
        mp.expect(r"Detected vehicle 1:1 on link 0", 30.0)
        mp.send("param fetch")
        mp.expect(r"Received (\d+) parameters", 30.0)
        mp.send(f"param load {out / PARM}")
        mp.expect(rf"Loaded {len(wanted)} parameters from .*\(changed \d+\)", 30.0)
        side = connect(f"tcp:127.0.0.1:{tcp_port}")
        try:
            for name, value in wanted.items():
                deadline = time.monotonic() + 30.0
                got = read_param(side, name).param_value
                while got != pytest.approx(value, rel=1e-6) and time.monotonic() < deadline:
                    got = read_param(side, name).param_value  # the set may still be queued
                assert got == pytest.approx(value, rel=1e-6), name
        finally:
            side.close()
