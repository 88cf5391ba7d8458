"""Campaigns with a ``[campaign] runner``: the benches' runs that are not ``rover sim``'s.

The specification's part (``runner`` and ``runner.*`` keys, their place in the run's
hash and out of the scenario) is checked on :func:`campaign.spec.parse_campaign`; the
runs themselves go through ``rover campaign`` on a real Dask LocalCluster of 2 workers
(no mock of Dask): the failsafe matrix's runner, whose rows must be the trials
:func:`bench.failsafe_matrix.run_trial` gives alone, and a resume after parts are lost
runs only the missing runs and gives the same table. The avoidance bench's runner is
checked against the bench's own drive of the same world.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import pyarrow.parquet as pq
import pytest

from bench import avoidance, failsafe_matrix
from bench.failsafe_matrix import Fault
from campaign.client import task_of
from campaign.local import load_with
from campaign.run import run_task
from campaign.spec import CampaignError, iter_runs, parse_campaign
from rover.cli import main
from sitl.scenario import load_scenario
from sitl.scenarios import bundled
from sitl.sensors import PROFILES
from sitl.world import World

ROOT = Path(__file__).resolve().parent.parent
#: Columns that differ between two runs of the same campaign: wall times and places.
UNSTABLE = {"run_wall_s", "worker"}
FAULTS = ["board_watchdog", "battery", "gps_loss", "guided"]


def _campaign(runner: str | None, sweep: dict[str, Any]) -> dict[str, Any]:
    head: dict[str, Any] = {"scenarios": ["square_ideal"], "runs": 1, "seed": 5}
    if runner is not None:
        head["runner"] = runner
    return {"campaign": head, "sweep": sweep}


def test_runner_keys_enter_the_hash_and_stay_out_of_the_scenario(tmp_path: Path) -> None:
    data = _campaign(
        "bench.failsafe_matrix:campaign_run",
        {"runner.fault": ["gps_loss", "battery"], "WP_SPEED": [2.0]},
    )
    campaign = parse_campaign(data, tmp_path / "c.toml")
    assert campaign.runner == "bench.failsafe_matrix:campaign_run"
    runs = list(iter_runs(campaign))
    assert [r.spec["point"]["runner.fault"] for r in runs] == ["gps_loss", "battery"]
    assert all(r.spec["runner"] == campaign.runner for r in runs)
    assert len({r.run_id for r in runs}) == 2  # the runner's value alone tells them apart
    assert all("runner" not in r.data for r in runs)  # not a scenario table
    assert runs[0].data["params"]["WP_SPEED"] == 2.0
    # The runner itself is in the hash: the same sweep run by another runner is another run.
    other = parse_campaign(_campaign("math:floor", data["sweep"]), tmp_path / "c.toml")
    assert next(iter_runs(other)).run_id != runs[0].run_id


def test_a_campaign_without_runner_keeps_its_run_ids(tmp_path: Path) -> None:
    campaign = parse_campaign(_campaign(None, {"WP_SPEED": [2.0]}), tmp_path / "c.toml")
    run = next(iter_runs(campaign))
    assert campaign.runner is None
    assert "runner" not in run.spec  # the specification of a lockstep run is unchanged


@pytest.mark.parametrize(
    ("runner", "sweep", "message"),
    [
        ("no_such_module_zz:run", {}, "[campaign] runner: no module 'no_such_module_zz'"),
        ("math:no_such_function", {}, "module 'math' has no function 'no_such_function'"),
        ("math:pi", {}, "math:pi is a float, not a function"),
        ("math", {}, 'must be "MODULE:FUNCTION"'),
        ("math:1x", {}, "is not a Python function name"),
        (None, {"runner.fault": ["gps_loss"]}, "runner.* keys need a [campaign] runner"),
        ("math:floor", {"runner.a-b": [1]}, "NAME a Python identifier"),
        (
            "bench.failsafe_matrix:campaign_run",
            {"runner.fault": ["gps_loss", "gps_lost"]},
            "[sweep] runner.fault: 'gps_lost' is not one of gcs_loss, board_link",
        ),
        (
            "bench.avoidance:campaign_run",
            {"runner.obstacles_per_100m": {"random": [-1.0, 5.0]}},
            "[sweep] runner.obstacles_per_100m: must be a positive number, got -1.0",
        ),
        ("bench.avoidance:campaign_run", {"runner.speed": [1]}, "keys are runner.controller"),
    ],
)
def test_a_bad_runner_is_one_line(
    tmp_path: Path, runner: str | None, sweep: dict[str, Any], message: str
) -> None:
    with pytest.raises(CampaignError) as info:
        parse_campaign(_campaign(runner, sweep), tmp_path / "c.toml")
    text = str(info.value)
    assert message in text
    assert "\n" not in text
    assert text.startswith(str(tmp_path / "c.toml"))


@pytest.mark.parametrize(
    ("runner", "error"),
    [
        ("operator:is_", "TypeError: the runner returned bool, not a dict of metrics"),
        ("math:floor", "TypeError: math.floor() takes exactly one argument"),
    ],
)
def test_a_runner_that_raises_or_returns_no_metrics_is_a_failed_row(
    tmp_path: Path, runner: str, error: str
) -> None:
    campaign = parse_campaign(_campaign(runner, {"runner.x": [1]}), tmp_path / "c.toml")
    row = run_task(task_of(next(iter_runs(campaign)), campaign, keep_track=False))
    assert row["status"] == "failed"
    assert row["error"].startswith(error)


def test_the_avoidance_runner_drives_what_the_bench_drives() -> None:
    campaign = load_with(avoidance.CAMPAIGN, {"runs": 1}, {"vehicle.frame": ["differential"]})
    run = next(r for r in iter_runs(campaign) if r.spec["point"]["runner.controller"] == "vehicle")
    row = run_task(task_of(run, campaign, keep_track=False))
    assert row["status"] == "ok", row["error"]
    base = load_scenario(bundled()["square_ideal"])
    empty = dataclasses.replace(
        base,
        profile=PROFILES["consumer"],
        world=World(),
        model=avoidance.frames()["differential"],
    )
    free = avoidance.drive(empty, "vehicle")
    outcome = avoidance.drive(avoidance.world_scenario(empty, free, 0), "vehicle")
    assert row["completed"] == outcome.completed
    assert row["collisions"] == outcome.collisions
    assert row["path_length_m"] == outcome.path_length_m
    assert row["free_path_length_m"] == free.path_length_m
    assert row["duration_s"] == outcome.duration_s
    if outcome.completed and outcome.collisions == 0:
        assert row["extra_path_pct"] == avoidance.extra_path_pct(outcome, free)
    else:
        assert math.isnan(row["extra_path_pct"])


def _table(path: Path) -> list[dict[str, Any]]:
    rows = pq.read_table(path).to_pylist()
    return [{k: v for k, v in row.items() if k not in UNSTABLE} for row in rows]


@pytest.mark.slow
def test_a_runner_campaign_runs_and_resumes_on_a_local_cluster(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    file = tmp_path / "failsafe.toml"
    file.write_text(
        "[campaign]\n"
        'scenarios = ["square_ideal"]\n'
        'runner = "bench.failsafe_matrix:campaign_run"\n'
        "[sweep]\n"
        '"vehicle.frame" = ["differential"]\n'
        f'"runner.fault" = {FAULTS!r}\n'.replace("'", '"'),
        encoding="utf-8",
    )
    out = tmp_path / "out"
    argv = ["campaign", str(file), "--out", str(out), "--workers", "2", "--flush-every", "1"]
    assert main([*argv, "--no-summary"]) == 0
    first = _table(out / "runs.parquet")
    assert [r["runner.fault"] for r in first] == FAULTS
    assert all(r["status"] == "ok" for r in first), [r["error"] for r in first]
    for row in first:
        alone = failsafe_matrix.run_trial(Fault[row["runner.fault"].upper()], "differential")
        assert row["action"] == alone.action
        assert row["time_to_act_s"] == alone.time_to_act_s
        assert row["distance_after_m"] == alone.distance_after_m
        assert row["within_target"] == alone.within_target
    # Two parts lost (one row each, --flush-every 1): the resume runs those two only.
    parts = sorted((out / "parts").glob("*.parquet"))
    assert len(parts) == len(FAULTS)
    for part in parts[:2]:
        part.unlink()
    capsys.readouterr()
    assert main(argv) == 0
    said = capsys.readouterr().out
    assert f"2 of {len(FAULTS)} runs already recorded" in said
    assert _table(out / "runs.parquet") == first
    assert (out / "summary.html").is_file()


@pytest.mark.slow
def test_the_failsafe_matrix_table_is_the_same_on_a_cluster() -> None:
    assert failsafe_matrix.run_matrix_on_cluster(2, ["differential"]) == (
        failsafe_matrix.run_matrix(["differential"])
    )


@pytest.mark.slow
def test_the_avoidance_table_is_the_same_on_a_cluster() -> None:
    controllers = ("vehicle", "bendy-ruler")
    on_cluster = avoidance.run_on_cluster(1, 2, "square_ideal", controllers)
    in_loop = avoidance.run(1, "square_ideal", controllers)
    # NaN (no completed run's extra path) is not equal to itself: compare the text.
    assert avoidance.report(on_cluster) == avoidance.report(in_loop)
    assert [dataclasses.astuple(r)[:6] for r in on_cluster] == [
        dataclasses.astuple(r)[:6] for r in in_loop
    ]
