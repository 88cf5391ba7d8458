"""Campaigns on Dask: throughput against a plain loop, memory at 10,000 runs, kill -9.

Run: ``python -m bench.campaign [--quick] [--seed N]``. Prints, in one run, the
campaign's speed-up and overhead against the same runs in a plain loop, the client's
and scheduler's peak memory at 1,000 and 10,000 runs, and the duplicated and lost rows
after kill -9 and resume, with the machine's load.

See docs/benches.md, "python -m bench.campaign".
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
TARGET_SPEEDUP = 1.8
TARGET_OVERHEAD = 0.03
TARGET_RSS_MB = 500.0
START_TIMEOUT_S = 120.0
#: Rows per results part in the kill -9 campaign.
FLUSH_EVERY = 5
#: Columns that differ between two runs of the same campaign.
UNSTABLE = frozenset({"wall_s", "realtime_factor", "run_wall_s", "worker"})


@dataclass(frozen=True, slots=True)
class Sizes:
    throughput_runs: int
    memory_runs: tuple[int, ...]
    kill_runs: int
    kills: int = 5

    @classmethod
    def of(cls, quick: bool) -> Sizes:
        if quick:
            return cls(throughput_runs=40, memory_runs=(1_000,), kill_runs=60)
        return cls(throughput_runs=200, memory_runs=(1_000, 10_000), kill_runs=300)


def load() -> str:
    one, five, _ = os.getloadavg()
    return f"load {one:.2f}/{five:.2f} (1/5 min) on {os.cpu_count()} cores"


def write_campaign(where: Path, name: str, runs: int, time_limit_s: float, seed: int) -> Path:
    """A campaign file of ``runs`` runs of square_ideal cut at ``time_limit_s``."""
    points = 2 if runs % 2 == 0 and runs >= 2 else 1
    sweep = "WP_SPEED = [1.5, 2.5]\n" if points == 2 else ""
    path = where / f"{name}.toml"
    path.write_text(
        f'[campaign]\nname = "{name}"\nscenarios = ["square_ideal"]\n'
        f"runs = {runs // points}\nseed = {seed}\n\n"
        f'[set]\n"run.time_limit_s" = {time_limit_s}\n\n'
        f"[sweep]\n{sweep}CRUISE_SPEED = {{ random = [1.0, 3.0] }}\n",
        encoding="utf-8",
    )
    return path


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
    return env


def _warm() -> None:
    """One tiny run in a worker, so that its first timed run pays no first-call cost."""
    from campaign.run import simulate
    from sitl.scenarios import bundled

    data = _tiny_data(bundled()["square_ideal"])
    simulate(data)


def _tiny_data(path: Path) -> dict[str, Any]:
    import tomllib

    from campaign.spec import scenario_data

    base = tomllib.loads(path.read_text(encoding="utf-8"))
    mission = (path.parent / base["mission"]["file"]).resolve()
    data = scenario_data(base, {"run.time_limit_s": 0.5}, 0)
    return {
        "data": data,
        "mission_name": mission.name,
        "mission_text": mission.read_text(encoding="utf-8"),
        "source": str(path),
        "spec": {},
    }


# ---------------------------------------------------------------------------------------
# Throughput


def throughput(where: Path, runs: int, seed: int) -> None:
    from campaign import client as dc
    from campaign.run import run_task
    from campaign.spec import iter_runs, load_campaign
    from campaign.store import Store

    file = write_campaign(where, "throughput", runs, 15.0, seed)
    campaign = load_campaign(file)
    print(f"throughput: {campaign.total_runs} runs of 15 simulated s, {load()}", flush=True)

    _warm()
    runs_list = list(iter_runs(campaign))
    # The plain loop runs half its runs before the campaign and half after, so that a
    # change of the machine's load during the bench weighs on both sides alike.
    loop_s, loop_cpu, loop_rows = _loop(run_task, dc, runs_list[0::2], campaign)

    out = where / "throughput-out"
    store = Store(out)
    store.open(
        name=campaign.name,
        file=file,
        file_text=file.read_text(encoding="utf-8"),
        sha256=campaign.sha256,
        total_runs=campaign.total_runs,
        force=False,
    )
    try:
        started = time.perf_counter()
        client, cluster = dc.connect(None, 2)
        startup_s = time.perf_counter() - started
        try:
            client.run(_warm)
            progress = dc.Progress(
                total=campaign.total_runs, already=0, stream=io.StringIO(), tty=False, every=50
            )
            workers_before, here_before = sum(client.run(_cpu).values()), time.process_time()
            start = time.perf_counter()
            counts = dc.run_campaign(client, campaign, iter_runs(campaign), store, progress)
            path = store.assemble(campaign.total_runs, campaign.columns)
            campaign_s = time.perf_counter() - start
            workers_cpu = sum(client.run(_cpu).values()) - workers_before
            here_cpu = time.process_time() - here_before
            campaign_cpu = workers_cpu + here_cpu
        finally:
            client.close()
            cluster.close()
    finally:
        store.close()
    after_s, after_cpu, after_rows = _loop(run_task, dc, runs_list[1::2], campaign)
    loop_s += after_s
    loop_cpu += after_cpu
    loop_rows += after_rows
    loop_sum = sum(float(r["run_wall_s"]) for r in loop_rows)
    import pyarrow.parquet as pq

    assert path is not None
    walls = pq.read_table(path, columns=["run_wall_s"]).column("run_wall_s").to_pylist()
    run_sum = sum(float(w) for w in walls if w is not None)
    overhead = (2 * campaign_s - run_sum) / run_sum
    speedup = loop_s / campaign_s
    print(
        f"  plain loop, 1 process: {loop_s:7.2f} s ({loop_s / runs * 1e3:.1f} ms/run, "
        f"Σ run {loop_sum:.2f} s; it got {loop_cpu / loop_s:.2f} cores)"
    )
    print(
        f"  campaign, 2 workers:   {campaign_s:7.2f} s ({campaign_s / runs * 1e3:.1f} ms/run, "
        f"Σ run {run_sum:.2f} s; {counts.ok} ok in {counts.tasks} tasks; "
        f"it got {campaign_cpu / campaign_s:.2f} cores; "
        f"LocalCluster start {startup_s:.1f} s, not counted)"
    )
    mark = "ok" if speedup >= TARGET_SPEEDUP else "BELOW"
    print(
        f"  speed-up {speedup:.2f}× (target ≥ {TARGET_SPEEDUP}×: {mark}); CPU s: loop "
        f"{loop_cpu:.1f}, campaign workers {workers_cpu:.1f} (×{workers_cpu / loop_cpu:.2f}) "
        f"+ client and scheduler {here_cpu:.1f}{_autogroup()}"
    )
    mark = "ok" if overhead <= TARGET_OVERHEAD else "ABOVE"
    print(
        f"  overhead {100 * overhead:.1f} % of the runs' own time "
        f"(2 × wall - Σ run; target ≤ {100 * TARGET_OVERHEAD:.0f} %: {mark}); {load()}",
        flush=True,
    )


def _loop(
    run_task: Any, dc: Any, runs: Sequence[Any], campaign: Any
) -> tuple[float, float, list[dict[str, Any]]]:
    """The runs one after the other in this process: wall and CPU seconds, rows."""
    start, cpu = time.perf_counter(), time.process_time()
    rows = [run_task(dc.task_of(run, campaign, keep_track=False)) for run in runs]
    return time.perf_counter() - start, time.process_time() - cpu, rows


def _cpu() -> float:
    """This process's CPU seconds (run in each worker)."""
    times = os.times()
    return times.user + times.system


def _autogroup() -> str:
    """A note when the kernel groups this session's processes for CPU fairness: then
    the workers share one session's share of a loaded machine, as the loop alone does."""
    try:
        enabled = Path("/proc/sys/kernel/sched_autogroup_enabled").read_text().strip() == "1"
    except OSError:
        return ""
    if not enabled:
        return ""
    return (
        "\n  (sched_autogroup is on: on a loaded machine the 2 workers and the loop each get "
        "one session's share of the cores; read the speed-up with the cores each got)"
    )


# ---------------------------------------------------------------------------------------
# An external cluster: dask scheduler + 2 dask workers


@dataclass(slots=True)
class Cluster:
    address: str
    scheduler_pid: int


@contextlib.contextmanager
def external_cluster(where: Path) -> Iterator[Cluster]:
    from distributed import Client

    file = where / "scheduler.json"
    log = open(where / "cluster.log", "wb")  # noqa: SIM115 - closed in finally
    procs: list[subprocess.Popen[bytes]] = []
    common = {"env": _env(), "stdout": log, "stderr": log}
    try:
        procs.append(
            subprocess.Popen(
                [
                    *(sys.executable, "-m", "distributed.cli.dask_scheduler"),
                    *("--host", "127.0.0.1", "--port", "0"),
                    *("--dashboard-address", "127.0.0.1:0", "--scheduler-file", str(file)),
                ],
                **common,  # type: ignore[call-overload]
            )
        )
        deadline = time.monotonic() + START_TIMEOUT_S
        while not file.exists() or not file.read_text(encoding="utf-8").strip():
            if procs[0].poll() is not None or time.monotonic() > deadline:
                raise SystemExit("the dask scheduler did not start: " + str(where / "cluster.log"))
            time.sleep(0.05)
        for _ in range(2):
            procs.append(
                subprocess.Popen(
                    [
                        *(sys.executable, "-m", "distributed.cli.dask_worker"),
                        *("--scheduler-file", str(file), "--host", "127.0.0.1"),
                        *("--nthreads", "1", "--no-dashboard", "--memory-limit", "2GB"),
                    ],
                    **common,  # type: ignore[call-overload]
                )
            )
        with Client(scheduler_file=str(file), timeout="60s") as client:
            client.wait_for_workers(2, timeout=START_TIMEOUT_S)
            address = str(client.scheduler.address)
            client.run(_warm)
        yield Cluster(address=address, scheduler_pid=procs[0].pid)
    finally:
        for proc in reversed(procs):
            if proc.poll() is None:
                proc.terminate()
        for proc in reversed(procs):
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        log.close()


def peak_rss_mb(pid: int) -> float:
    """A live process's peak resident set (``VmHWM``), in MB."""
    for line in Path(f"/proc/{pid}/status").read_text(encoding="utf-8").splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024.0
    raise RuntimeError(f"no VmHWM for pid {pid}")


def client_command(file: Path, out: Path, address: str, *extra: str) -> list[str]:
    return [
        sys.executable,
        "-m",
        "rover",
        "campaign",
        str(file),
        "--out",
        str(out),
        "--scheduler",
        address,
        *extra,
    ]


# ---------------------------------------------------------------------------------------
# Memory


def memory(where: Path, cluster: Cluster, sizes: Sequence[int], seed: int) -> None:
    import pyarrow.parquet as pq

    for runs in sizes:
        file = write_campaign(where, f"memory{runs}", runs, 0.5, seed)
        out = where / f"memory{runs}-out"
        start = time.perf_counter()
        proc = subprocess.Popen(
            client_command(file, out, cluster.address, "--every", str(max(runs // 10, 1))),
            env=_env(),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        )
        assert proc.stderr is not None
        err = proc.stderr.read().decode("utf-8", "replace")
        _, status, usage = os.wait4(proc.pid, 0)
        proc.returncode = os.waitstatus_to_exitcode(status)
        wall = time.perf_counter() - start
        if proc.returncode not in (0, 1):
            raise SystemExit(f"rover campaign ended with {proc.returncode}: {err.strip()}")
        client_mb = usage.ru_maxrss / 1024.0
        scheduler_mb = peak_rss_mb(cluster.scheduler_pid)
        table = pq.read_table(out / "runs.parquet", columns=["run_id", "status"])
        rows = table.num_rows
        unique = len(set(table.column("run_id").to_pylist()))
        ok = table.column("status").to_pylist().count("ok")
        marks = [
            "ok" if client_mb < TARGET_RSS_MB else "ABOVE",
            "ok" if scheduler_mb < TARGET_RSS_MB else "ABOVE",
            "ok" if rows == unique == runs else "WRONG",
        ]
        print(
            f"memory: {runs} runs in {wall:.1f} s ({runs / wall:.0f} runs/s): client peak "
            f"{client_mb:.0f} MB ({marks[0]}), scheduler peak so far {scheduler_mb:.0f} MB "
            f"({marks[1]}; target < {TARGET_RSS_MB:.0f} MB each); rows {rows} "
            f"({unique} distinct run ids, {ok} ok) = runs {runs}: {marks[2]}; {load()}",
            flush=True,
        )


# ---------------------------------------------------------------------------------------
# kill -9


def _stable(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [{k: v for k, v in row.items() if k not in UNSTABLE} for row in rows]


def _recorded(out: Path) -> tuple[int, int]:
    """Rows in the parts, and distinct run ids among them."""
    import pyarrow.parquet as pq

    ids: list[str] = []
    for part in sorted((out / "parts").glob("part-*.parquet")):
        ids += pq.read_table(part, columns=["run_id"]).column("run_id").to_pylist()
    return len(ids), len(set(ids))


def kills(where: Path, cluster: Cluster, runs: int, count: int, seed: int) -> None:
    import pyarrow.parquet as pq

    file = write_campaign(where, "kill", runs, 4.0, seed)
    extra = ("--flush-every", str(FLUSH_EVERY), "--every", "1000")
    reference = where / "kill-reference"
    start = time.perf_counter()
    subprocess.run(
        client_command(file, reference, cluster.address, *extra),
        env=_env(),
        check=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    whole_s = time.perf_counter() - start
    print(
        f"kill -9: {runs} runs of 4 simulated s; uninterrupted {whole_s:.1f} s; {load()}",
        flush=True,
    )
    rng = random.Random(seed)
    out = where / "kill-out"
    parts = out / "parts"
    # The moments: 5 distinct numbers of parts written (a part holds FLUSH_EVERY rows),
    # drawn over the whole campaign, the last possible one being every part (a kill
    # while the table is assembled); each then a random fraction of a second more, so
    # that some kills land in the middle of a part's write.
    whole = -(-runs // FLUSH_EVERY)
    targets = sorted(rng.sample(range(1, whole + 1), min(count, whole)))
    for attempt, target in enumerate(targets, start=1):
        jitter = rng.uniform(0.0, 0.25)
        start = time.perf_counter()
        proc = subprocess.Popen(
            client_command(file, out, cluster.address, *extra),
            env=_env(),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        while proc.poll() is None and (
            not parts.exists() or len(list(parts.glob("part-*.parquet"))) < target
        ):
            time.sleep(0.01)
        time.sleep(jitter)
        when = "after it ended"
        if proc.poll() is None:
            proc.send_signal(signal.SIGKILL)
            when = "killed"
        proc.wait()
        rows, distinct = _recorded(out)
        print(
            f"  kill {attempt}: {when} at {time.perf_counter() - start:5.2f} s (part {target} "
            f"+ {jitter:.2f} s): {rows} rows recorded, {rows - distinct} duplicated",
            flush=True,
        )
    subprocess.run(
        client_command(file, out, cluster.address, *extra),
        env=_env(),
        check=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    final = pq.read_table(out / "runs.parquet").to_pylist()
    expected = pq.read_table(reference / "runs.parquet").to_pylist()
    ids = [r["run_id"] for r in final]
    duplicated = len(ids) - len(set(ids))
    lost = len({r["run_id"] for r in expected} - set(ids))
    same = _stable(final) == _stable(expected)
    verdict = "ok" if duplicated == 0 and lost == 0 and same else "WRONG"
    print(
        f"  resumed: {len(final)} rows, {duplicated} duplicated, {lost} lost; final table "
        f"{'identical to' if same else 'DIFFERENT from'} the uninterrupted one: {verdict}",
        flush=True,
    )


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small sizes, a fast check")
    parser.add_argument("--seed", type=int, default=1, help="of the campaigns and kill moments")
    args = parser.parse_args(argv)
    sizes = Sizes.of(args.quick)
    with tempfile.TemporaryDirectory(prefix="bench-campaign-") as tmp:
        where = Path(tmp)
        throughput(where, sizes.throughput_runs, args.seed)
        with external_cluster(where) as cluster:
            memory(where, cluster, sizes.memory_runs, args.seed)
            kills(where, cluster, sizes.kill_runs, sizes.kills, args.seed)


if __name__ == "__main__":
    main()
