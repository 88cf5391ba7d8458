"""Campaign files: expansion, seeds, run ids, and bad files refused with one line (fast).

Nothing here starts a cluster: tests/test_campaign_cluster.py runs campaigns.
"""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path
from types import SimpleNamespace
from typing import Any, cast

import numpy as np
import pytest

from campaign import spec
from campaign.run import run_task
from campaign.spec import CampaignError, iter_runs, load_campaign, parse_campaign
from campaign.summary import toml_dumps
from rover.cli import main
from sitl.scenarios import bundled

DATA = Path(__file__).resolve().parent / "data"

ISSUE_EXAMPLE = """
[campaign]
scenarios = ["square_ideal", "route_1km"]   # bundled names or paths
runs = 20                                   # per sweep point, seeds derived from `seed`
seed = 1

[sweep]
WP_SPEED = [1.5, 2.5]                       # a vehicle parameter: list
"vehicle.frame" = ["differential", "ackermann"]
"sensors.profile" = ["ideal", "consumer"]
WP_RADIUS = { min = 0.5, max = 3.0, count = 6 }      # a grid
CRUISE_SPEED = { random = [1.0, 3.0] }                # seeded draw per run
"""
#: The same with fewer runs per point, where every run is expanded.
FEWER = ISSUE_EXAMPLE.replace("runs = 20", "runs = 3")


def write(tmp_path: Path, text: str, name: str = "c.toml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def test_the_issue_example_expands_as_written(tmp_path: Path) -> None:
    campaign = load_campaign(write(tmp_path, ISSUE_EXAMPLE))
    assert campaign.total_runs == 2 * 2 * 2 * 2 * 6 * 20
    assert [a.key for a in campaign.grid_axes] == [
        "WP_SPEED",
        "vehicle.frame",
        "sensors.profile",
        "WP_RADIUS",
    ]
    radius = campaign.grid_axes[3].values
    assert radius == (0.5, 1.0, 1.5, 2.0, 2.5, 3.0)
    runs = iter_runs(campaign)
    first = [next(runs) for _ in range(45)]
    assert [r.index for r in first] == list(range(45))
    assert all(1.0 <= float(r.overrides["CRUISE_SPEED"]) <= 3.0 for r in first)
    assert len({r.run_id for r in first}) == 45
    # The overrides reach the scenario's data as the scenario loader reads it.
    run = first[20]
    assert run.data["params"]["WP_SPEED"] == 1.5 and run.data["params"]["WP_RADIUS"] == 1.0
    assert run.data["vehicle"]["frame"] == "differential"
    assert run.data["run"]["seed"] == run.spec["seed"] == first[0].spec["seed"]
    # square_ideal's [run] speed_mps (its WP_SPEED) gives way to the swept WP_SPEED.
    assert "speed_mps" not in run.data["run"]


def test_expansion_is_deterministic_and_ids_hash_the_spec(tmp_path: Path) -> None:
    path = write(tmp_path, FEWER)
    a = [(r.run_id, dict(r.spec)) for r in iter_runs(load_campaign(path))]
    b = [(r.run_id, dict(r.spec)) for r in iter_runs(load_campaign(path))]
    assert a == b
    run_id, one = a[7]
    assert run_id == spec.sha256_text(spec.canonical_json(one))
    assert len({i for i, _ in a}) == len(a)


def test_seeds_come_from_spawn_keys_on_the_replicate() -> None:
    expected = np.random.SeedSequence(1, spawn_key=(0, 3)).generate_state(1, dtype=np.uint32)
    assert spec.run_seed(1, 3) == int(expected[0])
    assert spec.run_seed(1, 3) != spec.run_seed(1, 4) != spec.run_seed(2, 4)


def test_adding_points_or_runs_changes_no_other_run(tmp_path: Path) -> None:
    small = load_campaign(write(tmp_path, FEWER, "a.toml"))
    bigger = FEWER.replace("runs = 3", "runs = 4").replace(
        "WP_SPEED = [1.5, 2.5]", "WP_SPEED = [1.0, 1.5, 2.5]"
    )
    big = load_campaign(write(tmp_path, bigger, "b.toml"))
    assert big.sha256 != small.sha256
    small_ids = {r.run_id: dict(r.spec) for r in iter_runs(small)}
    big_ids = {r.run_id: dict(r.spec) for r in iter_runs(big)}
    assert set(small_ids) <= set(big_ids)
    assert len(big_ids) == big.total_runs == 2 * 3 * 2 * 2 * 6 * 4


def test_a_changed_seed_changes_every_run(tmp_path: Path) -> None:
    one = load_campaign(write(tmp_path, FEWER, "a.toml"))
    two = load_campaign(write(tmp_path, FEWER.replace("seed = 1", "seed = 2"), "b.toml"))
    ids_one = {r.run_id for r in iter_runs(one)}
    assert not ids_one & {r.run_id for r in iter_runs(two)}


def test_draws_are_per_key_streams_in_range(tmp_path: Path) -> None:
    text = """
[campaign]
scenarios = ["square_ideal"]
runs = 50
[sweep]
"world.generate.seed" = { random = [0, 9] }
"sensors.profile" = { choice = ["ideal", "consumer"] }
WP_RADIUS = { random = [0.5, 0.5] }
"""
    runs = list(iter_runs(load_campaign(write(tmp_path, text))))
    seeds = [r.overrides["world.generate.seed"] for r in runs]
    assert all(isinstance(s, int) and 0 <= s <= 9 for s in seeds)
    assert len(set(seeds)) > 5
    assert {r.overrides["sensors.profile"] for r in runs} == {"ideal", "consumer"}
    assert {r.overrides["WP_RADIUS"] for r in runs} == {0.5}
    # A generated world is added to the scenario by the key alone.
    assert runs[0].data["world"]["generate"] == {"seed": seeds[0]}


def test_a_swept_frame_drops_the_other_frames_keys(tmp_path: Path) -> None:
    from autopilot import vehicle_description as loader

    assert spec.FRAME_ONLY["differential"] == loader.DIFF_ONLY
    assert spec.FRAME_ONLY["ackermann"] == loader.ACK_ONLY
    data = {"vehicle": {"frame": "ackermann", "wheelbase_m": 0.3, "length_m": 0.5}}
    out = spec.scenario_data(data, {"vehicle.frame": "differential"}, 5)
    assert out["vehicle"] == {"frame": "differential", "length_m": 0.5}
    assert out["run"] == {"seed": 5}
    assert data["vehicle"]["wheelbase_m"] == 0.3  # the base is not changed
    assert "sonar" in spec.scenario_data({}, {"sonar": True, "sonar.count": 5}, 0)
    assert "sonar" not in spec.scenario_data({"sonar": {}}, {"sonar": False}, 0)


def test_the_wall_limit_is_at_least_a_minute_and_real_time(tmp_path: Path) -> None:
    text = '[campaign]\nscenarios = ["route_1km"]\n[sweep]\n"run.time_limit_s" = [5.0, 900.0]\n'
    runs = list(iter_runs(load_campaign(write(tmp_path, text))))
    assert [r.spec["wall_limit_s"] for r in runs] == [spec.MIN_WALL_LIMIT_S, 900.0]


def test_a_run_in_process_gives_the_row_of_rover_sim(tmp_path: Path) -> None:
    """run_task called directly (no worker): the metrics of the lockstep run, as columns."""
    text = '[campaign]\nscenarios = ["square_ideal"]\n[set]\n"run.time_limit_s" = 2.0\n'
    campaign = load_campaign(write(tmp_path, text))
    from campaign.client import task_of

    (run,) = iter_runs(campaign)
    row = run_task(task_of(run, campaign, keep_track=True))
    assert row["status"] == "ok" and row["error"] is None
    assert row["run_id"] == run.run_id and row["duration_s"] == pytest.approx(2.0)
    assert row["completed"] is False and row["collisions"] == 0
    assert row["_track_csv"].startswith("time_s,")
    assert json.loads(row["spec"]) == dict(run.spec)


def test_the_wall_limit_interrupts_python_code() -> None:
    from campaign.run import RunTimeout, WallLimit

    interrupted = False
    try:
        with WallLimit(0.2):
            while True:
                pass
    except RunTimeout:
        interrupted = True
    assert interrupted


BAD = [
    ("WP_SPEEDY = [1.0]", "[sweep] WP_SPEEDY: unknown parameter WP_SPEEDY"),
    ("WP_SPEED = [1.0, 900.0]", "[sweep] WP_SPEED: WP_SPEED: 900.0 out of range"),
    ("WP_RADIUS = { min = 3.0, max = 1.0, count = 3 }", "min 3.0 is greater than max 1.0"),
    ("WP_RADIUS = { min = 1.0, max = 3.0, count = 0 }", "count must be an integer in [1,"),
    ("CRUISE_SPEED = { random = [3.0, 1.0] }", "random: low 3.0 is greater than high 1.0"),
    ("CRUISE_SPEED = { random = [1.0, 300.0] }", "CRUISE_SPEED: 300.0 out of range"),
    ("WP_RADIUS = { min = 1.0, max = 3.0 }", "unknown form ['max', 'min']"),
    ('"vehicle.colour" = ["red"]', "[sweep] vehicle.colour: unknown scenario field"),
    ('"run.seed" = [1, 2]', "seeds are derived from [campaign] seed"),
    ('"run.time_limit_s" = [0.0]', "[sweep] run.time_limit_s: must be positive"),
    ('"vehicle.frame" = ["tank"]', "[vehicle] frame: must be one of"),
    ('"world.generate.count" = { min = 0, max = 5, count = 4 }', "steps must be whole numbers"),
    ("WP_SPEED = []", "[sweep] WP_SPEED: is an empty list"),
    ('WP_SPEED = [1.0]\n"run.speed_mps" = [2.0]', "set the same parameter"),
]


@pytest.mark.parametrize(("sweep", "message"), BAD, ids=[b[0] for b in BAD])
def test_a_bad_sweep_is_one_line_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], sweep: str, message: str
) -> None:
    path = write(tmp_path, f'[campaign]\nscenarios = ["square_ideal"]\n[sweep]\n{sweep}\n')
    code = main(["campaign", str(path), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and err.startswith("rover campaign: error: ")
    assert message in err
    assert not (tmp_path / "out" / "campaign.json").exists()


BAD_HEADS = [
    ('scenarios = ["nowhere.toml"]', "no scenario file 'nowhere.toml' and no bundled one"),
    ("scenarios = []", "[campaign] scenarios: must be a non-empty list"),
    ('scenarios = ["square_ideal"]\nruns = 0', "[campaign] runs: must be an integer"),
    ('scenarios = ["square_ideal"]\nseed = -1', "[campaign] seed: must be a non-negative"),
    ('scenarios = ["square_ideal"]\nworkers = 3', "[campaign]: unknown key 'workers'"),
    ('scenarios = ["square_ideal"]\nhook = "nope.py:f"', "nope.py"),
    ('scenarios = ["square_ideal"]\nwall_limit_s = 0', "wall_limit_s: must be positive"),
]


@pytest.mark.parametrize(("head", "message"), BAD_HEADS, ids=[b[0] for b in BAD_HEADS])
def test_a_bad_campaign_table_is_one_line_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], head: str, message: str
) -> None:
    path = write(tmp_path, f"[campaign]\n{head}\n")
    assert main(["campaign", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err, err


def test_files_that_are_not_campaigns_are_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = str(tmp_path / "out")
    assert main(["campaign", str(tmp_path / "missing.toml"), "--out", out]) == 2
    assert "missing.toml" in capsys.readouterr().err
    assert main(["campaign", str(write(tmp_path, "[campaign\n")), "--out", out]) == 2
    assert "not valid TOML" in capsys.readouterr().err
    assert main(["campaign", str(write(tmp_path, "[other]\n")), "--out", out]) == 2
    assert "[other]: unknown table" in capsys.readouterr().err


def test_a_scenario_file_next_to_the_campaign(tmp_path: Path) -> None:
    bundled = Path(spec.__file__).resolve().parent.parent / "sitl" / "scenarios"
    scenario = (bundled / "square_ideal.toml").read_text(encoding="utf-8")
    mission = (bundled / "square_50m.plan").read_text(encoding="utf-8")
    write(tmp_path, scenario, "mine.toml")
    write(tmp_path, mission, "square_50m.plan")
    campaign = parse_campaign({"campaign": {"scenarios": ["mine.toml"]}}, tmp_path / "c.toml")
    (base,) = campaign.scenarios
    assert base.mission_text == mission and base.mission_name == "square_50m.plan"
    # Its hash is its content's: the bundled one, named otherwise, has the same.
    same = parse_campaign({"campaign": {"scenarios": ["square_ideal"]}}, tmp_path / "c.toml")
    assert same.scenarios[0].sha256 == base.sha256
    write(tmp_path, mission + "\n", "square_50m.plan")
    changed = parse_campaign({"campaign": {"scenarios": ["mine.toml"]}}, tmp_path / "c.toml")
    assert changed.scenarios[0].sha256 != base.sha256 and changed.sha256 != campaign.sha256


def test_the_cluster_tests_campaign_is_small() -> None:
    campaign = load_campaign(DATA / "campaign_small.toml")
    assert campaign.total_runs == 12
    assert all(math.isclose(r.data["run"]["time_limit_s"], 4.0) for r in iter_runs(campaign))


def test_campaign_error_is_a_value_error() -> None:
    with pytest.raises(CampaignError):
        parse_campaign({}, Path("x.toml"))


@pytest.mark.parametrize("name", sorted(bundled()))
def test_the_scenario_writer_round_trips_every_bundled_scenario(name: str) -> None:
    data = tomllib.loads(bundled()[name].read_text(encoding="utf-8"))
    assert tomllib.loads(toml_dumps(data)) == data


def _results(tmp_path: Path, name: str, xtrack: list[float], completed: list[bool]) -> Path:
    """A results directory of runs on one scenario, replicates 0..n-1."""
    from campaign.store import rows_to_table, write_table_atomic

    out = tmp_path / name
    out.mkdir()
    rows = []
    for i, (x, done) in enumerate(zip(xtrack, completed, strict=True)):
        point = {"WP_RADIUS": 1.0}
        spec_ = {"scenario": "s", "replicate": i, "seed": 100 + i, "point": point, "set": {}}
        rows.append(
            {
                "index": i,
                "run_id": f"{name}{i}",
                "status": "ok" if x >= 0 else "failed",
                "completed": done if x >= 0 else None,
                "collisions": 0,
                "xtrack_rms_m": x if x >= 0 else None,
                "duration_s": 50.0 + i,
                "spec": json.dumps(spec_),
            }
        )
    write_table_atomic(rows_to_table(rows), out / "runs.parquet")
    return out


def test_compare_pairs_runs_and_gives_a_verdict_per_metric(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    base = [0.30, 0.52, 0.41, 0.75, 0.33, 0.60, 0.47, 0.39]
    a = _results(tmp_path, "a", base, [True] * 8)
    # B: 0.05 m better on every run, paired; unpaired the spread would hide it.
    b = _results(tmp_path, "b", [x - 0.05 for x in base[:-1]] + [-1.0], [True] * 7 + [False])
    assert main(["campaign", "compare", str(a), str(b)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[2] == "paired: 8 runs with the same scenario, point and seed in both"
    lines = {line.split("  ")[0]: line for line in out[3:]}
    assert lines["cross-track RMS (m)"].endswith("better")
    assert "-0.05 [-0.05, -0.05]" in lines["cross-track RMS (m)"]
    assert lines["runs failed or timed out"].endswith("no evidence")
    assert "87.5 %" in lines["completion rate"]
    assert lines["collisions per run"].endswith("no evidence")


def test_compare_refuses_what_is_not_results(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["campaign", "compare", str(tmp_path), str(tmp_path)]) == 2
    assert "no runs.parquet" in capsys.readouterr().err
    # compare's own parser: argparse's usage line, then its one error line, exit 2.
    for argv, error in (
        ([str(tmp_path)], "the following arguments are required: B"),
        ([str(tmp_path)] * 3, "unrecognized arguments: "),
    ):
        with pytest.raises(SystemExit) as ended:
            main(["campaign", "compare", *argv])
        assert ended.value.code == 2
        err = capsys.readouterr().err.splitlines()
        assert err[0] == "usage: rover campaign compare [-h] A B"
        assert err[1].startswith(f"rover campaign compare: error: {error}") and len(err) == 2
    argv = ["campaign", "compare", str(tmp_path), str(tmp_path), "--out", str(tmp_path)]
    assert main(argv) == 2
    assert "compare takes two results directories only, not --out" in capsys.readouterr().err


def test_a_run_that_took_its_worker_down_is_a_failed_row() -> None:
    from distributed.scheduler import KilledWorker

    from campaign.client import failed_row

    last = cast(Any, SimpleNamespace(address="tcp://127.0.0.1:1"))  # the scheduler's record
    exc = KilledWorker("rover-campaign-x", last, allowed_failures=1)
    row = failed_row({"run_id": "x", "index": 3}, exc)
    assert row["status"] == "failed" and row["index"] == 3 and row["worker"] is None
    assert row["error"].startswith("the run ended its worker every time it ran (memory")
    assert "KilledWorker" in row["error"]


def test_progress_is_a_bar_on_a_terminal_and_lines_otherwise() -> None:
    import io

    from campaign.client import Progress

    tty = io.StringIO()
    bar = Progress(total=4, already=1, stream=tty, tty=True, every=1)
    for status in ("ok", "failed", "timeout"):
        bar.update(status)
    bar.close()
    last = tty.getvalue().split("\r")[-1]
    assert last.startswith("[" + "#" * 10) and "4/4 runs (1 failed, 1 timeout)" in last
    assert "runs/s, ETA 0s\x1b[K\n" in last
    plain = io.StringIO()
    lines = Progress(total=10, already=0, stream=plain, tty=False, every=4)
    for _ in range(10):
        lines.update("ok")
    assert [line.split(" runs")[0] for line in plain.getvalue().splitlines()] == [
        "4/10",
        "8/10",
        "10/10",
    ]


def test_the_store_writes_whole_parts_and_assembles_them_in_order(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import pyarrow.parquet as pq

    from campaign import store as store_module
    from campaign.store import Store, StoreError

    monkeypatch.setattr(store_module, "ASSEMBLY_SLICE", 3)  # several slices
    out = tmp_path / "out"
    opened = {"name": "c", "file": tmp_path / "c.toml", "file_text": "", "total_runs": 10}
    store = Store(out, flush_every=4)
    assert store.open(sha256="a" * 64, force=False, **opened) is None  # type: ignore[arg-type]
    with pytest.raises(StoreError, match="in use by another rover campaign"):
        Store(out).open(sha256="a" * 64, force=False, **opened)  # type: ignore[arg-type]
    for index in (9, 2, 5, 0, 7, 1, 3, 8, 6, 4):
        row: dict[str, Any] = {
            "index": index,
            "run_id": f"r{index}",
            "status": "ok",
            "x": index * 0.5,
        }
        row["extra"] = None if index % 2 else "even"  # a column null in some parts
        store.add(row, now=0.0)
    assert len(store.parts()) == 2  # 8 rows flushed, 2 buffered
    store.flush()
    (out / "parts" / ".part-000009-x.parquet.0123.tmp").write_bytes(b"torn")
    store.close()
    again = Store(out)
    assert again.open(sha256="a" * 64, force=False, **opened) is None  # type: ignore[arg-type]
    assert not list((out / "parts").glob(".*.tmp"))  # the torn write is gone
    assert again.done_ids() == {f"r{i}" for i in range(10)}
    path = again.assemble(10, ["x"])
    assert path is not None
    rows = pq.read_table(path).to_pylist()
    assert [r["index"] for r in rows] == list(range(10))
    assert list(rows[0]) == ["index", "run_id", "x", "extra", "status"]
    with pytest.raises(StoreError, match="holds the results of another campaign"):
        again.close()
        Store(out).open(sha256="b" * 64, force=False, **opened)  # type: ignore[arg-type]


def test_compare_help_is_its_own(capsys: pytest.CaptureFixture[str]) -> None:
    from rover.cli import main

    with pytest.raises(SystemExit) as exit_:
        main(["campaign", "compare", "--help"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: rover campaign compare [-h] A B")
    assert "95 % interval" in out and "--workers" not in out
