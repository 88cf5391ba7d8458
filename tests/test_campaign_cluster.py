"""``rover campaign`` on real Dask clusters: no mock of Dask anywhere here.

A ``dask scheduler`` and two ``dask worker`` processes are started on loopback (random
ports; the scheduler file is polled for, with a deadline; no nannies, as nothing here
needs a worker restarted: half the processes to start on a busy machine) and the small campaign of
``tests/data/campaign_small.toml`` (12 runs of 4 simulated seconds) runs through
``--scheduler``; the same campaign on the default LocalCluster (``--workers 2``) must
give the same table, as must a campaign whose client was killed with SIGKILL half-way
and then resumed. A run that raises and a run that never returns (the hook of
``campaign_faults.toml``) are rows, not the end of the campaign, alone or in one
batch of runs (one Dask task); a batch whose run takes its worker down is sent again
one run a task, and only that run is lost.
"""

from __future__ import annotations

import contextlib
import html
import io
import json
import os
import re
import shlex
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pyarrow.parquet as pq
import pytest

from rover.cli import main

if TYPE_CHECKING:
    from campaign.client import Counts

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parent.parent
DATA = ROOT / "tests" / "data"
SMALL = DATA / "campaign_small.toml"
FAULTS = DATA / "campaign_faults.toml"
START_TIMEOUT_S = 90.0
STOP_TIMEOUT_S = 5.0
#: Columns that differ between two runs of the same campaign: wall times and places.
UNSTABLE = {"wall_s", "realtime_factor", "run_wall_s", "worker"}


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
    return env


def _stop(procs: list[subprocess.Popen[bytes]]) -> None:
    """Terminate, then kill what is still there after a few seconds (a worker without a
    nanny has no child process to leave behind)."""
    for proc in reversed(procs):
        if proc.poll() is None:
            proc.terminate()
    deadline = time.monotonic() + STOP_TIMEOUT_S
    for proc in reversed(procs):
        try:
            proc.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@pytest.fixture(scope="module")
def scheduler(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """The address of a ``dask scheduler`` with two ``dask worker``s, on loopback."""
    from distributed import Client

    where = tmp_path_factory.mktemp("dask")
    file = where / "scheduler.json"
    log = open(where / "cluster.log", "wb")  # noqa: SIM115 - closed in finally
    procs: list[subprocess.Popen[bytes]] = []
    try:
        procs.append(
            subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "distributed.cli.dask_scheduler",
                    "--host",
                    "127.0.0.1",
                    "--port",
                    "0",
                    "--dashboard-address",
                    "127.0.0.1:0",
                    "--scheduler-file",
                    str(file),
                ],
                env=_env(),
                stdout=log,
                stderr=log,
            )
        )
        deadline = time.monotonic() + START_TIMEOUT_S
        while not file.exists() or not file.read_text(encoding="utf-8").strip():
            assert procs[0].poll() is None, (where / "cluster.log").read_text()
            assert time.monotonic() < deadline, "no scheduler file"
            time.sleep(0.05)
        for _ in range(2):
            procs.append(
                subprocess.Popen(
                    [
                        sys.executable,
                        "-m",
                        "distributed.cli.dask_worker",
                        "--scheduler-file",
                        str(file),
                        "--host",
                        "127.0.0.1",
                        "--nthreads",
                        "1",
                        "--no-dashboard",
                        "--no-nanny",
                        "--memory-limit",
                        "4GB",
                    ],
                    env=_env(),
                    stdout=log,
                    stderr=log,
                )
            )
        with Client(scheduler_file=str(file), timeout="60s") as client:
            client.wait_for_workers(2, timeout=START_TIMEOUT_S)
            address = str(client.scheduler.address)
        yield address
    finally:
        _stop(procs)
        log.close()


def table(out: Path) -> list[dict[str, Any]]:
    rows: list[dict[str, Any]] = pq.read_table(out / "runs.parquet").to_pylist()
    return rows


def stable(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [{k: v for k, v in row.items() if k not in UNSTABLE} for row in rows]


@pytest.fixture(scope="module")
def reference_dir(scheduler: str, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The small campaign's results directory, run through --scheduler."""
    out = tmp_path_factory.mktemp("reference") / "out"
    assert main(["campaign", str(SMALL), "--out", str(out), "--scheduler", scheduler]) == 0
    return out


@pytest.fixture(scope="module")
def reference(reference_dir: Path) -> list[dict[str, Any]]:
    return table(reference_dir)


def test_a_campaign_through_a_scheduler_uses_both_workers(
    reference: list[dict[str, Any]], scheduler: str
) -> None:
    assert len(reference) == 12
    assert [r["index"] for r in reference] == list(range(12))
    assert len({r["run_id"] for r in reference}) == 12
    assert {r["status"] for r in reference} == {"ok"}
    assert {r["WP_SPEED"] for r in reference} == {1.5, 2.5}
    assert all(1.0 <= r["CRUISE_SPEED"] <= 3.0 for r in reference)
    assert all(r["duration_s"] == pytest.approx(4.0) for r in reference)
    assert len({r["worker"] for r in reference}) == 2
    # Run i of each point shares its seed (and its draws): a paired design.
    assert reference[0]["seed"] == reference[6]["seed"] != reference[1]["seed"]
    assert reference[0]["CRUISE_SPEED"] == reference[6]["CRUISE_SPEED"]
    metrics = {"completed", "collisions", "xtrack_rms_m", "ekf_pos_rmse_m", "extra_path_pct"}
    assert metrics <= set(reference[0])


@pytest.mark.slow
def test_the_local_cluster_gives_the_same_table(
    reference: list[dict[str, Any]],
    reference_dir: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    out = tmp_path / "local"
    argv = ["campaign", str(SMALL), "--out", str(out), "--workers", "2", "--no-summary"]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "LocalCluster of 2 workers; dashboard: http://127.0.0.1:" in printed
    assert "12 of 12 runs: 12 ok, 0 failed, 0 timeout" in printed
    rows = table(out)
    assert all(r["worker"].startswith("tcp://127.0.0.1:") for r in rows)
    assert stable(rows) == stable(reference)
    # Run again: nothing to do, the same file.
    assert main(argv) == 0
    assert "12 of 12 runs already recorded" in capsys.readouterr().out
    assert table(out) == rows
    # Compared, run by run: the same, so no evidence of any difference.
    assert main(["campaign", "compare", str(reference_dir), str(out)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[2] == "paired: 12 runs with the same scenario, point and seed in both"
    assert all(line.endswith("no evidence") for line in lines[4:]) and len(lines) == 11


def test_a_killed_client_resumes_to_the_same_table(
    reference: list[dict[str, Any]], scheduler: str, tmp_path: Path
) -> None:
    out = tmp_path / "out"
    command = [sys.executable, "-m", "rover", "campaign", str(SMALL), "--out", str(out)]
    command += ["--scheduler", scheduler, "--flush-every", "2", "--no-summary"]
    client = subprocess.Popen(
        command, env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    try:
        deadline = time.monotonic() + START_TIMEOUT_S
        while not list((out / "parts").glob("part-*.parquet")):
            assert client.poll() is None, "the client ended before its first part"
            assert time.monotonic() < deadline, "no part written"
            time.sleep(0.02)
        client.send_signal(signal.SIGKILL)
        client.wait(timeout=20)
    finally:
        with contextlib.suppress(ProcessLookupError):
            client.kill()
        client.wait()
    recorded = sum(pq.read_metadata(p).num_rows for p in (out / "parts").glob("part-*.parquet"))
    assert 2 <= recorded < 12
    assert not (out / "runs.parquet").exists()
    argv = ["campaign", str(SMALL), "--out", str(out), "--scheduler", scheduler, "--no-summary"]
    assert main(argv) == 0
    rows = table(out)
    assert len({r["run_id"] for r in rows}) == len(rows) == 12
    assert stable(rows) == stable(reference)


def test_a_changed_campaign_is_refused_unless_forced(
    scheduler: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    two = tmp_path / "two.toml"
    two.write_text(SMALL.read_text(encoding="utf-8").replace("runs = 6", "runs = 1"))
    argv = ["campaign", str(two), "--out", str(out), "--scheduler", scheduler, "--no-summary"]
    assert main(argv) == 0
    first = table(out)
    capsys.readouterr()
    two.write_text(SMALL.read_text(encoding="utf-8").replace("runs = 6", "runs = 2"))
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "holds the results of another campaign" in err
    assert "--force" in err
    assert main([*argv, "--force"]) == 0
    assert "2 recorded runs it shares are kept" in capsys.readouterr().out
    rows = table(out)
    assert [r["index"] for r in rows] == [0, 1, 2, 3]
    # The shared runs are kept as they were (at their index in the new campaign).
    kept = {r["run_id"]: {**r, "index": None} for r in rows}
    assert all(kept[r["run_id"]] == {**r, "index": None} for r in first)


def test_a_failing_and_a_hanging_run_are_rows(
    scheduler: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    assert main(["campaign", str(FAULTS), "--out", str(out), "--scheduler", scheduler]) == 1
    assert "4 of 4 runs: 2 ok, 1 failed, 1 timeout" in capsys.readouterr().out
    rows = {r["replicate"]: r for r in table(out)}
    assert rows[0]["status"] == "failed"
    assert rows[0]["error"].startswith("RuntimeError: the hook refuses replicate 0 (")
    assert rows[0]["completed"] is None
    assert rows[1]["status"] == "timeout"
    assert rows[1]["error"] == "no result within the wall limit of 6 s"
    assert 6.0 <= rows[1]["run_wall_s"] < 30.0
    assert [rows[i]["status"] for i in (2, 3)] == ["ok", "ok"]
    assert rows[2]["duration_s"] == pytest.approx(2.0)
    # The summary lists the worst first: the timeout, then the failure, with their errors.
    page = (out / "summary.html").read_text(encoding="utf-8")
    worst = page[page.index("<h2>Worst runs</h2>") :]
    assert worst.index("timeout<br><small>no result") < worst.index("failed<br><small>RuntimeError")


def test_the_summary_reproduces_its_worst_run_with_rover_sim(
    reference_dir: Path, reference: list[dict[str, Any]], tmp_path: Path
) -> None:
    page = (reference_dir / "summary.html").read_text(encoding="utf-8")
    assert "data:image/png;base64," in page and "<h2>Per WP_SPEED</h2>" in page
    assert (reference_dir / "summary.png").read_bytes().startswith(b"\x89PNG")
    command = re.search(r"<code>(rover sim [^<]+)</code>", page)
    assert command is not None
    argv = shlex.split(html.unescape(command.group(1)))
    scenario = Path(argv[2])
    run_id = scenario.read_text(encoding="utf-8").splitlines()[0].split()[-1]
    (row,) = [r for r in reference if r["run_id"] == run_id]
    out = tmp_path / "sim"
    main(["sim", str(scenario), "--out", str(out), "--no-plot"])
    metrics = json.loads((out / "metrics.json").read_text(encoding="utf-8"))
    assert {k: v for k, v in metrics.items() if k not in UNSTABLE} == {
        k: row[k] for k in metrics if k not in UNSTABLE
    }


STUCK = DATA / "campaign_stuck.toml"


@pytest.mark.slow
def test_a_run_stuck_in_c_code_and_one_out_of_memory_are_rows(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """On the LocalCluster, whose nannies restart a worker: the stuck run ends its
    worker once its grace period is over, twice (allowed-failures 1), and is given up;
    the other worker runs the rest, the MemoryError included."""
    out = tmp_path / "out"
    argv = ["campaign", str(STUCK), "--out", str(out), "--workers", "2", "--no-summary"]
    assert main(argv) == 1
    assert "4 of 4 runs: 2 ok, 2 failed, 0 timeout" in capsys.readouterr().out
    rows = {r["replicate"]: r for r in table(out)}
    assert rows[0]["status"] == "failed"
    assert rows[0]["error"].startswith("the run ended its worker every time it ran")
    assert "KilledWorker" in rows[0]["error"]
    assert rows[0]["run_wall_s"] is None and rows[0]["worker"] is None
    assert rows[1]["status"] == "failed"
    assert rows[1]["error"].startswith("MemoryError")
    assert [rows[i]["status"] for i in (2, 3)] == ["ok", "ok"]


def _run_direct(
    scheduler: str | None, file: Path, out: Path, batch: int | None
) -> tuple[Counts, list[dict[str, Any]]]:
    """``file`` run into ``out`` by :func:`campaign.client.run_campaign` itself (its
    counts, the table), ``batch`` runs a task."""
    from campaign import client as dc
    from campaign.spec import iter_runs, load_campaign
    from campaign.store import Store

    campaign = load_campaign(file)
    store = Store(out)
    store.open(
        name=campaign.name,
        file=file,
        file_text=file.read_text(encoding="utf-8"),
        sha256=campaign.sha256,
        total_runs=campaign.total_runs,
        force=False,
    )
    progress = dc.Progress(
        total=campaign.total_runs, already=0, stream=io.StringIO(), tty=False, every=1000
    )
    try:
        client, cluster = dc.connect(scheduler, 2)
        try:
            counts = dc.run_campaign(
                client, campaign, iter_runs(campaign), store, progress, batch=batch
            )
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
        store.assemble(campaign.total_runs, campaign.columns)
    finally:
        store.close()
    return counts, table(out)


def test_a_campaign_in_batches_gives_the_same_table(
    reference: list[dict[str, Any]], scheduler: str, tmp_path: Path
) -> None:
    counts, rows = _run_direct(scheduler, SMALL, tmp_path / "out", batch=5)
    assert (counts.ok, counts.tasks) == (12, 3)  # 5 + 5 + 2 runs
    assert stable(rows) == stable(reference)


def test_short_runs_are_batched_from_their_duration(scheduler: str, tmp_path: Path) -> None:
    """60 runs of half a simulated second: a few single runs, then batches."""
    file = tmp_path / "tiny.toml"
    file.write_text(
        SMALL.read_text(encoding="utf-8")
        .replace("runs = 6", "runs = 30")
        .replace('"run.time_limit_s" = 4.0', '"run.time_limit_s" = 0.5'),
        encoding="utf-8",
    )
    counts, rows = _run_direct(scheduler, file, tmp_path / "out", batch=None)
    assert counts.ok == len(rows) == len({r["run_id"] for r in rows}) == 60
    assert [r["index"] for r in rows] == list(range(60))
    assert counts.tasks < 40


def test_a_failing_and_a_hanging_run_in_one_batch_are_rows(scheduler: str, tmp_path: Path) -> None:
    counts, rows = _run_direct(scheduler, FAULTS, tmp_path / "out", batch=4)
    assert counts.tasks == 1
    assert [r["status"] for r in rows] == ["failed", "timeout", "ok", "ok"]
    assert rows[0]["error"].startswith("RuntimeError: the hook refuses replicate 0 (")
    assert rows[1]["error"] == "no result within the wall limit of 6 s"


@pytest.mark.slow
def test_a_batch_whose_run_ends_its_worker_is_sent_again_run_by_run(tmp_path: Path) -> None:
    """The stuck run of a batch of 4 takes its worker down (twice): the batch is lost,
    its runs are sent again one a task, and only the stuck one is given up."""
    counts, rows = _run_direct(None, STUCK, tmp_path / "out", batch=4)
    assert counts.tasks == 5
    assert [r["status"] for r in rows] == ["failed", "failed", "ok", "ok"]
    assert rows[0]["error"].startswith("the run ended its worker every time it ran")
    assert rows[1]["error"].startswith("MemoryError")


def _worker_environ(names: tuple[str, ...]) -> dict[str, str | None]:
    return {name: os.environ.get(name) for name in names}


@pytest.mark.slow
def test_the_local_clusters_workers_run_without_dasks_malloc_trimming() -> None:
    """Dask's nanny sets MALLOC_TRIM_THRESHOLD_=65536 in its workers (about 6 % more
    CPU a run); the LocalCluster's workers run without it, and with one BLAS thread."""
    from campaign import client as dc

    client, cluster = dc.connect(None, 1)
    try:
        seen = client.run(_worker_environ, ("MALLOC_TRIM_THRESHOLD_", "OMP_NUM_THREADS"))
    finally:
        client.close()
        cluster.close()
    assert list(seen.values()) == [{"MALLOC_TRIM_THRESHOLD_": None, "OMP_NUM_THREADS": "1"}]
