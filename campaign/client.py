"""The campaign's client: a Dask cluster, a bounded window of runs in flight, progress.

:func:`run_campaign` submits :func:`campaign.run.run_batch` per batch of runs to a
Dask ``LocalCluster`` (built with :data:`LOCAL_CONFIG`) or any scheduler by address,
sizes the batches from the runs' duration, keeps at most a window of batches in
flight, sends every result to the store as it arrives, and turns a lost task into
``failed`` rows.

See docs/campaigns.md, "Clusters" (batches of runs, Dask settings) and "Failures".
"""

from __future__ import annotations

import hashlib
import itertools
import math
import shutil
import signal
import sys
import time
import warnings
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from autopilot.storage import atomic_write_text
from campaign.run import TRACK_KEY, one_line, run_batch
from campaign.spec import Campaign, Run
from campaign.store import Store

MIN_WINDOW = 8
#: How often the window is re-read from the cluster's size (completions).
WINDOW_REFRESH = 50
#: A batch holds about this many seconds of runs (by the mean run so far).
BATCH_S = 1.0
#: The most runs in a batch.
MAX_BATCH = 100
#: Towards the end, a batch holds at most the runs left over this many tasks a thread.
TAIL_TASKS = 3
#: A LocalCluster gives a task up after it has killed this many workers (Dask's
#: default is 3): a run stuck in C code then costs two workers' restarts, not four.
LOCAL_ALLOWED_FAILURES = 1
#: The LocalCluster's Dask configuration (docs/campaigns.md, Dask settings). With
#: Dask's defaults (the profiler off) and a task a run, a worker spent 14-19 ms of CPU
#: a run (of ~90) outside the run, and the client's process (scheduler, nannies,
#: client) 17-23 ms; with these and batches, 4-6 and 6-8 ms (2 cores, loaded).
LOCAL_CONFIG: dict[str, Any] = {
    "distributed.scheduler.allowed-failures": LOCAL_ALLOWED_FAILURES,
    # A statistical profiler samples the run's thread every 10 ms.
    "distributed.worker.profile.enabled": False,
    # Results are released as soon as they are read: nothing to replicate or drop.
    "distributed.scheduler.active-memory-manager.start": False,
    # An event loop's health check (Dask: every 20 ms), in every process.
    "distributed.admin.tick.interval": "1s",
    # CPU, memory, network and disk counters for the dashboard (Dask: every 0.5 s).
    "distributed.admin.system-monitor.interval": "2s",
    # The worker's and the nanny's memory checks (Dask: every 0.1 s): still 4 a
    # second, well within the time a run takes to grow past the worker's limit.
    "distributed.worker.memory.monitor-interval": "250ms",
    # The LocalCluster's repr for notebooks, refreshed from the scheduler (Dask: 0.5 s).
    "distributed.deploy.cluster-repr-interval": "10s",
    # Dask's worker environment without its MALLOC_TRIM_THRESHOLD_ of 64 KiB: glibc
    # then hands freed memory back to the system so often that a run's short-lived
    # arrays cost a worker about 6 % more CPU than the same run in a plain process.
    "distributed.nanny.pre-spawn-environ": {
        "OMP_NUM_THREADS": 1,
        "MKL_NUM_THREADS": 1,
        "OPENBLAS_NUM_THREADS": 1,
    },
}


def batch_size(mean_run_s: float | None, left: int | None, threads: int) -> int:
    """How many runs the next task holds: one until a run's duration is known, then
    about ``BATCH_S`` seconds of runs, at most ``left`` (runs not yet submitted) over
    ``TAIL_TASKS`` tasks a thread."""
    if mean_run_s is None:
        return 1
    size = min(MAX_BATCH, int(BATCH_S / max(mean_run_s, 1e-6)))
    if left is not None:
        size = min(size, left // (TAIL_TASKS * max(threads, 1)))
    return max(1, size)


def batch_key(run_ids: list[str]) -> str:
    """A batch's Dask key: its run's id, or a hash of its runs' ids (a resumed campaign
    may batch other runs behind the same first one)."""
    if len(run_ids) == 1:
        return f"rover-campaign-{run_ids[0]}"
    digest = hashlib.sha256("\n".join(run_ids).encode("ascii")).hexdigest()[:32]
    return f"rover-campaign-batch-{digest}"


@dataclass(slots=True)
class Counts:
    ok: int = 0
    failed: int = 0
    timeout: int = 0
    #: Dask tasks submitted (batches, and the runs of a lost batch sent again).
    tasks: int = 0

    def add(self, status: str) -> None:
        if status == "ok":
            self.ok += 1
        elif status == "timeout":
            self.timeout += 1
        else:
            self.failed += 1

    @property
    def total(self) -> int:
        return self.ok + self.failed + self.timeout


def _duration(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "?"
    seconds = round(seconds)
    hours, rest = divmod(seconds, 3600)
    minutes, secs = divmod(rest, 60)
    if hours:
        return f"{hours}h{minutes:02d}m"
    if minutes:
        return f"{minutes}m{secs:02d}s"
    return f"{secs}s"


@dataclass(slots=True)
class Progress:
    """A bar redrawn in place on a terminal, else a line every ``every`` runs."""

    total: int
    already: int
    stream: IO[str]
    tty: bool
    every: int
    counts: Counts = field(default_factory=Counts)
    started: float = field(default_factory=time.monotonic)
    _drawn: float = 0.0

    def start(self) -> None:
        """The clock of runs/s and ETA starts with the first submission."""
        self.started = time.monotonic()

    def update(self, status: str) -> None:
        self.counts.add(status)
        now = time.monotonic()
        done = self.counts.total
        if self.tty:
            if now - self._drawn >= 0.1 or self.already + done == self.total:
                self._drawn = now
                self.stream.write("\r" + self.text(now, bar=True) + "\x1b[K")
                self.stream.flush()
        elif done % self.every == 0 or self.already + done == self.total:
            self.stream.write(self.text(now, bar=False) + "\n")
            self.stream.flush()

    def text(self, now: float, *, bar: bool) -> str:
        done = self.already + self.counts.total
        elapsed = max(now - self.started, 1e-9)
        rate = self.counts.total / elapsed
        left = self.total - done
        eta = left / rate if rate > 0 else math.inf
        bad = f"{self.counts.failed} failed, {self.counts.timeout} timeout"
        tail = f"{done}/{self.total} runs ({bad}), {rate:.1f} runs/s, ETA {_duration(eta)}"
        if not bar:
            return tail
        width = max(10, min(40, shutil.get_terminal_size((100, 20)).columns - len(tail) - 4))
        filled = int(width * done / max(self.total, 1))
        return f"[{'#' * filled}{'.' * (width - filled)}] {tail}"

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()


def task_of(run: Run, campaign: Campaign, *, keep_track: bool) -> dict[str, Any]:
    """What a worker needs to run ``run`` (no file of the client's)."""
    hook = campaign.hook
    return {
        "columns": run.columns(),
        "data": run.data,
        "mission_name": run.base.mission_name,
        "mission_text": run.base.mission_text,
        "source": run.base.ref,
        "wall_limit_s": run.spec["wall_limit_s"],
        "spec": run.spec,
        "keep_track": keep_track,
        "runner": campaign.runner,
        "hook": None
        if hook is None
        else {
            "file": hook.file,
            "function": hook.function,
            "source": hook.source,
            "sha256": hook.sha256,
        },
    }


def connect(scheduler: str | None, workers: int) -> tuple[Any, Any]:
    """A Dask client (and the LocalCluster it owns, or None for ``scheduler``)."""
    import dask
    from distributed import Client, LocalCluster

    if scheduler is not None:
        if Path(scheduler).is_file():  # a scheduler file (dask scheduler --scheduler-file)
            return Client(scheduler_file=scheduler, timeout="20s"), None
        return Client(scheduler, timeout="20s"), None
    # A Ctrl-C at the terminal goes to the whole process group: the worker processes
    # are started with SIGINT ignored (inherited across exec), so that only this
    # client sees it, stops submitting, writes what it has and closes the cluster.
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        with dask.config.set(LOCAL_CONFIG), warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "port 8787 in use, using another": printed
            cluster = LocalCluster(
                n_workers=workers,
                threads_per_worker=1,
                processes=True,
                host="127.0.0.1",
                dashboard_address="127.0.0.1:8787",
            )
    finally:
        signal.signal(signal.SIGINT, previous)
    with dask.config.set(LOCAL_CONFIG):
        try:
            client = Client(cluster)
        except BaseException:
            cluster.close()
            raise
    return client, cluster


def dashboard(client: Any) -> str:
    """The dashboard's address, or why there is none."""
    services = client.scheduler_info().get("services", {})
    if "dashboard" not in services:
        return "none (the scheduler serves no dashboard: install bokeh there)"
    return str(client.dashboard_link)


def _threads(client: Any) -> int:
    return int(sum(client.nthreads().values()))


def _window(threads: int) -> int:
    return max(MIN_WINDOW, 2 * threads)


def failed_row(columns: Mapping[str, Any], exc: BaseException | None) -> dict[str, Any]:
    """The row of a run whose future erred (its task never returned a row)."""
    error = "lost" if exc is None else one_line(exc)
    if type(exc).__name__ == "KilledWorker":
        error = (
            "the run ended its worker every time it ran (memory over the worker's limit, "
            f"or stuck past its wall limit): {error}"
        )
    return {**columns, "status": "failed", "error": error, "run_wall_s": None, "worker": None}


def run_campaign(
    client: Any,
    campaign: Campaign,
    todo: Iterator[Run],
    store: Store,
    progress: Progress,
    *,
    tracks_dir: Path | None = None,
    window: int | None = None,
    batch: int | None = None,
    on_row: Callable[[Mapping[str, Any]], None] | None = None,
) -> Counts:
    """Run ``todo`` on the cluster, every row into ``store`` (and to ``on_row``, once
    stored); KeyboardInterrupt passes through after the buffered rows are written and
    the futures cancelled. ``window``: batches in flight (default: from the cluster's
    threads); ``batch``: runs a task (default: from the runs' duration, module doc)."""
    from distributed import as_completed

    # key -> (future, the batch's tasks)
    pending: dict[str, tuple[Any, list[dict[str, Any]]]] = {}
    queue = as_completed(with_results=True, raise_errors=False)
    threads = _threads(client)
    limit = window or _window(threads)
    left = max(0, progress.total - progress.already)  # the runs of ``todo``, as counted
    timed_s, timed = 0.0, 0
    taken = 0
    keep_track = tracks_dir is not None
    progress.start()

    def submit(tasks: list[dict[str, Any]]) -> None:
        key = batch_key([task["columns"]["run_id"] for task in tasks])
        future = client.submit(run_batch, tasks, key=key, pure=False, retries=0)
        pending[key] = (future, tasks)
        queue.add(future)
        progress.counts.tasks += 1

    def record(row: dict[str, Any]) -> None:
        nonlocal taken, limit, threads, timed_s, timed
        track = row.pop(TRACK_KEY, None)
        if track is not None and tracks_dir is not None:
            tracks_dir.mkdir(exist_ok=True)
            atomic_write_text(tracks_dir / f"{row['run_id']}.csv", track)
        store.add(row)
        if on_row is not None:
            on_row(row)
        progress.update(str(row["status"]))
        if row.get("run_wall_s") is not None:
            timed_s += float(row["run_wall_s"])
            timed += 1
        taken += 1
        if window is None and taken % WINDOW_REFRESH == 0:
            threads = _threads(client)
            limit = _window(threads)

    def take(future: Any, result: Any) -> None:
        _, tasks = pending.pop(future.key)
        status = future.status
        future.release()
        if status == "finished":
            for row in result:
                record(row)
        elif len(tasks) > 1:  # a run of the batch ended its worker: one run a task now
            for task in tasks:
                submit([task])
        else:
            exc = result[1] if isinstance(result, tuple) else result
            record(failed_row(tasks[0]["columns"], exc if isinstance(exc, BaseException) else None))

    runs = iter(todo)
    try:
        while True:
            while queue.count() >= limit:
                take(*next(queue))
            mean = timed_s / timed if timed else None
            size = batch or batch_size(mean, left, threads)
            tasks = [
                task_of(run, campaign, keep_track=keep_track)
                for run in itertools.islice(runs, size)
            ]
            if not tasks:
                break
            left = max(0, left - len(tasks))
            submit(tasks)
        while queue.count():
            take(*next(queue))
    except BaseException:
        store.flush()
        futures = [future for future, _ in pending.values()]
        if futures:
            client.cancel(futures)
        raise
    store.flush()
    return progress.counts


def is_tty(stream: IO[str]) -> bool:
    try:
        return stream.isatty()
    except (AttributeError, ValueError):
        return False


def default_stream() -> IO[str]:
    return sys.stderr
