"""One campaign run inside a Dask worker: the lockstep ``rover sim`` code, in-process.

:func:`run_task` turns one run's task into its row (or calls the campaign's
``runner``), never raising for what a run does: a failed run is a ``failed`` row, one
past its wall limit (a watchdog thread, :class:`RunTimeout`) a ``timeout`` row.
:func:`run_batch` runs a batch of tasks in order.

See docs/campaigns.md, "In the worker" and "Failures".
"""

from __future__ import annotations

import copy
import ctypes
import os
import tempfile
import threading
import time
import traceback
import types
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from campaign.spec import resolve_runner
from sitl.report import compute_metrics, track_csv
from sitl.runner import LockstepRun
from sitl.scenario import Scenario, parse_scenario

#: After the deadline, how long a run may stay in C code before its worker is ended.
GRACE_MIN_S = 10.0
#: The longest error text kept in a row.
MAX_ERROR_CHARS = 600
#: Key of the track CSV in a result (taken off by the client, never a column).
TRACK_KEY = "_track_csv"


class RunTimeout(BaseException):
    """Raised in a run's thread at its wall deadline (a BaseException: a hook's
    ``except Exception`` lets it through)."""


class WallLimit:
    """A context in which the calling thread gets :class:`RunTimeout` after ``limit_s``."""

    def __init__(self, limit_s: float, *, escalate: Callable[[], None] | None = None) -> None:
        self.limit_s = limit_s
        self.escalate = escalate
        self._thread_id = threading.get_ident()
        self._lock = threading.Lock()
        self._active = False
        self._done = False
        self.fired = False
        self._timers: list[threading.Timer] = []

    def __enter__(self) -> WallLimit:
        self._thread_id = threading.get_ident()
        self._active = True
        timer = threading.Timer(self.limit_s, self._fire)
        timer.daemon = True
        self._timers.append(timer)
        timer.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.finish()

    def finish(self) -> None:
        """No injection from now on, no escalation: the run is over."""
        with self._lock:
            self._active = False
            self._done = True
        for timer in self._timers:
            timer.cancel()

    def _fire(self) -> None:
        with self._lock:
            if not self._active:
                return
            self.fired = True
            ctypes.pythonapi.PyThreadState_SetAsyncExc(
                ctypes.c_ulong(self._thread_id), ctypes.py_object(RunTimeout)
            )
            if self.escalate is not None:
                grace = max(GRACE_MIN_S, 0.1 * self.limit_s)
                timer = threading.Timer(grace, self._stuck)
                timer.daemon = True
                self._timers.append(timer)
                timer.start()

    def _stuck(self) -> None:
        with self._lock:
            if self._done:
                return
        if self.escalate is not None:
            self.escalate()


def _end_worker() -> None:
    """The run is stuck in C code past its deadline: end this worker process."""
    os._exit(70)


_HOOKS: dict[str, Callable[..., Any]] = {}


def _hook(hook: Mapping[str, str]) -> Callable[..., Any]:
    """The hook's function, compiled once per worker and source."""
    found = _HOOKS.get(hook["sha256"])
    if found is None:
        module = types.ModuleType(f"campaign_hook_{hook['sha256'][:12]}")
        module.__file__ = hook["file"]
        exec(compile(hook["source"], hook["file"], "exec"), module.__dict__)
        function = getattr(module, hook["function"], None)
        if not callable(function):
            raise LookupError(f"{hook['file']} has no function {hook['function']}")
        found = _HOOKS[hook["sha256"]] = function
    return found


_RUNNERS: dict[str, Callable[..., Any]] = {}


def _runner(name: str) -> Callable[..., Any]:
    """The runner's function, imported once per worker."""
    found = _RUNNERS.get(name)
    if found is None:
        found = _RUNNERS[name] = resolve_runner(name)
    return found


def _scenario(task: Mapping[str, Any]) -> Scenario:
    data = copy.deepcopy(dict(task["data"]))
    with tempfile.TemporaryDirectory(prefix="rover-campaign-") as tmp:
        mission = Path(tmp) / task["mission_name"]
        mission.write_text(task["mission_text"], encoding="utf-8")
        data["mission"] = {**data.get("mission", {}), "file": task["mission_name"]}
        return parse_scenario(data, task["source"], Path(tmp))


def simulate(task: Mapping[str, Any]) -> tuple[dict[str, Any], str | None]:
    """The metrics of one run (and its track CSV if the task asks)."""
    scenario = _scenario(task)
    if task.get("hook") is not None:
        changed = _hook(task["hook"])(scenario, task["spec"])
        if changed is not None:
            if not isinstance(changed, Scenario):
                raise TypeError(f"the hook returned {type(changed).__name__}, not a Scenario")
            scenario = changed
    if task.get("runner") is not None:
        metrics = _runner(task["runner"])(scenario, task["spec"])
        if not isinstance(metrics, Mapping) or not all(isinstance(k, str) for k in metrics):
            raise TypeError(f"the runner returned {type(metrics).__name__}, not a dict of metrics")
        return dict(metrics), None
    sim = LockstepRun(scenario)
    start = time.perf_counter()
    log = sim.run()
    wall_s = time.perf_counter() - start
    metrics = compute_metrics(log, wall_s=wall_s)
    return metrics, (track_csv(log) if task.get("keep_track") else None)


def one_line(exc: BaseException) -> str:
    """``Type: message (file:line in function)``, on one line, of bounded length."""
    text = f"{type(exc).__name__}: {exc}".replace("\n", " ").strip()
    frames = traceback.extract_tb(exc.__traceback__)
    if frames:
        last = frames[-1]
        text += f" ({Path(last.filename).name}:{last.lineno} in {last.name})"
    return text if len(text) <= MAX_ERROR_CHARS else text[: MAX_ERROR_CHARS - 1] + "…"


def worker_name() -> str:
    try:
        from distributed import get_worker

        return str(get_worker().address)
    except ValueError:  # not in a worker (a direct call)
        return f"pid {os.getpid()}"


def _in_worker() -> bool:
    try:
        from distributed import get_worker

        get_worker()
    except ValueError:
        return False
    return True


def run_task(task: Mapping[str, Any]) -> dict[str, Any]:
    """The row of one run; never raises for what the run does."""
    row: dict[str, Any] = dict(task["columns"])
    limit_s = float(task["wall_limit_s"])
    start = time.perf_counter()
    track: str | None = None
    watchdog = WallLimit(limit_s, escalate=_end_worker if _in_worker() else None)
    try:
        try:
            with watchdog:
                metrics, track = simulate(task)
        except RunTimeout:
            raise
        except BaseException as exc:
            if isinstance(exc, KeyboardInterrupt | SystemExit):
                raise
            row.update(status="failed", error=one_line(exc))
        else:
            row.update(metrics)
            row.update(status="ok", error=None)
    except RunTimeout:
        row.update(status="timeout", error=f"no result within the wall limit of {limit_s:g} s")
    finally:
        watchdog.finish()
    row["run_wall_s"] = round(time.perf_counter() - start, 4)
    row["worker"] = worker_name()
    if track is not None:
        row[TRACK_KEY] = track
    return row


def run_batch(tasks: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """The rows of ``tasks``, run one after the other, in order."""
    return [run_task(task) for task in tasks]
