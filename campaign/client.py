"""The campaign's client: a Dask cluster, a bounded window of runs in flight, progress.

Theory of operation
-------------------
The cluster is Dask distributed's own: a ``LocalCluster`` of worker processes (one
thread each) on loopback by default, or any scheduler by address (``--scheduler``:
``dask scheduler``/``dask worker``, dask-jobqueue on SLURM or PBS, a Kubernetes
deployment), whose workers have the project installed. Nothing here schedules,
queues or pools: :func:`run_campaign` submits :func:`campaign.run.run_task` per run
with ``Client.submit`` and collects with ``distributed.as_completed``.

Client memory stays bounded for any campaign size: the runs come from a generator,
at most ``window`` futures are in flight (twice the cluster's threads, at least 8;
re-read as the cluster grows or shrinks), every result goes to the store as soon as
it arrives and the store writes it out in parts. What grows with the campaign is the
set of recorded run ids used to skip them on a resume (about 100 bytes a run).

A future that errs (``KilledWorker``: the run took its worker down, over its memory
limit or stuck past its deadline in C code, ``allowed-failures`` times) becomes a
``failed`` row here, with the run's columns kept for it, and the campaign goes on.
"""

from __future__ import annotations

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
from campaign.run import TRACK_KEY, one_line, run_task
from campaign.spec import Campaign, Run
from campaign.store import Store

MIN_WINDOW = 8
#: How often the window is re-read from the cluster's size (completions).
WINDOW_REFRESH = 50
#: A LocalCluster gives a task up after it has killed this many workers (Dask's
#: default is 3): a run stuck in C code then costs two workers' restarts, not four.
LOCAL_ALLOWED_FAILURES = 1
#: The LocalCluster's Dask configuration. Besides the above, no statistical profiler
#: in the workers: it samples the run's thread every 10 ms, and a lockstep run spent a
#: quarter more CPU with it (bench.campaign measured the workers' CPU per run).
LOCAL_CONFIG = {
    "distributed.scheduler.allowed-failures": LOCAL_ALLOWED_FAILURES,
    "distributed.worker.profile.enabled": False,
}


@dataclass(slots=True)
class Counts:
    ok: int = 0
    failed: int = 0
    timeout: int = 0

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


def _window(client: Any) -> int:
    threads = sum(client.nthreads().values())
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
    on_row: Callable[[Mapping[str, Any]], None] | None = None,
) -> Counts:
    """Run ``todo`` on the cluster, every row into ``store`` (and to ``on_row``, once
    stored); KeyboardInterrupt passes through after the buffered rows are written and
    the futures cancelled."""
    from distributed import as_completed

    pending: dict[str, tuple[Any, dict[str, Any]]] = {}  # key -> (future, the run's columns)
    queue = as_completed(with_results=False)
    limit = window or _window(client)
    taken = 0
    progress.start()

    def take(future: Any) -> None:
        nonlocal taken, limit
        _, columns = pending.pop(future.key)
        if future.status == "finished":
            row = future.result()
        else:
            try:
                exc = future.exception()
            except Exception as err:  # a cancelled future raises instead
                exc = err
            row = failed_row(columns, exc)
        future.release()
        track = row.pop(TRACK_KEY, None)
        if track is not None and tracks_dir is not None:
            tracks_dir.mkdir(exist_ok=True)
            atomic_write_text(tracks_dir / f"{row['run_id']}.csv", track)
        store.add(row)
        if on_row is not None:
            on_row(row)
        progress.update(str(row["status"]))
        taken += 1
        if window is None and taken % WINDOW_REFRESH == 0:
            limit = _window(client)

    try:
        for run in todo:
            while queue.count() >= limit:
                take(next(queue))
            key = f"rover-campaign-{run.run_id}"
            task = task_of(run, campaign, keep_track=tracks_dir is not None)
            future = client.submit(run_task, task, key=key, pure=False, retries=0)
            pending[key] = (future, task["columns"])
            queue.add(future)
        for future in queue:
            take(future)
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
