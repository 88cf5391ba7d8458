"""The vehicle's state directory: parameters, the three plans and the telemetry logs.

:class:`StateDir` owns the directory's files and its lock, and is the vehicle's
:class:`~autopilot.storage.StoragePort` (:meth:`StateDir.store_params`,
:meth:`StateDir.store_plan`); :func:`default_state_dir` is the XDG default. The layout,
the lock and the log numbering are in docs/architecture.md (the state directory) and docs/mavlink.md
(state and logs).
"""

from __future__ import annotations

import fcntl
import os
from pathlib import Path
from typing import TYPE_CHECKING

from autopilot.storage import StorageError, stale_temporaries

# The plans' and parameters' file formats are imported where they are read or written:
# `rover signing show` and the commands' help need the directory, not the vehicle.
if TYPE_CHECKING:
    from autopilot.mission import Mission
    from autopilot.parameters import ParameterStore

PLAN_FILES: dict[int, str] = {0: "mission.waypoints", 1: "fence.waypoints", 2: "rally.waypoints"}
PLAN_NAMES: dict[int, str] = {0: "mission", 1: "fence", 2: "rally"}
#: The logs of a run, ``logs/KIND-NNNN.tlog``: the telemetry log and the board's.
LOG_KINDS = ("run", "board")
LOCK_FILE = "lock"
#: A test-only hook (permissions cannot make root's writes fail): while the file it names
#: exists, every store fails as the disk would (docs/architecture.md, the state directory).
FAULT_FILE_ENV = "ROVER_STORAGE_FAULT_FILE"

#: The locks this process holds, by directory (device, inode): [fd, references].
_HELD: dict[tuple[int, int], list[int]] = {}


class StateError(Exception):
    """A stored file exists but cannot be used; the message names it and says why."""


def default_state_dir() -> Path:
    base = os.environ.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
    return Path(base) / "rover"


class StateDir:
    """One vehicle's state directory (created if missing), locked unless ``lock`` is False."""

    def __init__(self, path: Path, *, lock: bool = True) -> None:
        self.path = path
        try:
            path.mkdir(parents=True, exist_ok=True)
            self.logs.mkdir(exist_ok=True)
        except OSError as exc:
            raise StateError(f"cannot use state directory {path}: {exc.strerror or exc}") from exc
        self._lock_key: tuple[int, int] | None = self._lock() if lock else None
        #: The logs numbered from this on are this process's (the directory is locked to
        #: it): the run in progress, which a log erase must never remove.
        self.first_own_log_number = self.next_log_number()
        fault = os.environ.get(FAULT_FILE_ENV)
        self._fault_file = Path(fault) if fault else None

    @property
    def locked(self) -> bool:
        """Whether this StateDir holds the directory's lock (and may store)."""
        return self._lock_key is not None

    def _lock(self) -> tuple[int, int]:
        where = self.path / LOCK_FILE
        try:
            info = os.stat(self.path)
            key = (info.st_dev, info.st_ino)
            held = _HELD.get(key)
            if held is not None:
                held[1] += 1
                return key
            fd = os.open(where, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC | os.O_NOFOLLOW, 0o644)
        except OSError as exc:
            raise StateError(
                f"cannot lock state directory {self.path}: {exc.strerror or exc}"
            ) from exc
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
            os.close(fd)
            who = f"PID {holder}" if holder.isdigit() else "another process"
            raise StateError(f"state directory {self.path} in use by {who}") from None
        except OSError as exc:
            os.close(fd)
            raise StateError(
                f"cannot lock state directory {self.path}: {exc.strerror or exc}"
            ) from exc
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        except OSError:
            pass  # the lock holds without the PID; only the message of a second process lacks it
        _HELD[key] = [fd, 1]
        return key

    def close(self) -> None:
        """Release this StateDir's hold on the lock (the last one in the process unlocks)."""
        key, self._lock_key = self._lock_key, None
        if key is None:
            return
        held = _HELD.get(key)
        if held is None:
            return
        held[1] -= 1
        if held[1] <= 0:
            del _HELD[key]
            os.close(held[0])

    def __enter__(self) -> StateDir:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def params_file(self) -> Path:
        return self.path / "params.json"

    @property
    def logs(self) -> Path:
        return self.path / "logs"

    def next_log_number(self) -> int:
        """The number of a new run's logs: one more than the highest of any log here.

        Numbers are compared as numbers (``run-10000`` follows ``run-9999``); files of
        other names are ignored.
        """
        highest = 0
        for path in self.logs.glob("*-*.tlog"):
            kind, _, digits = path.stem.partition("-")
            if kind in LOG_KINDS and digits.isascii() and digits.isdigit():
                highest = max(highest, int(digits))
        return highest + 1

    def log_file(self, kind: str, number: int) -> Path:
        """``logs/KIND-NNNN.tlog`` (``kind`` one of :data:`LOG_KINDS`)."""
        if kind not in LOG_KINDS:
            raise ValueError(f"no log of kind {kind!r}: {', '.join(LOG_KINDS)}")
        return self.logs / f"{kind}-{number:04d}.tlog"

    def plan_file(self, mission_type: int) -> Path:
        return self.path / PLAN_FILES[mission_type]

    def remove_stale_temporaries(self) -> list[Path]:
        """Delete what writes cut short by a crash left; the files deleted.

        Call it at start, before the vehicle writes anything here: a write in progress
        has a temporary file too.
        """
        removed: list[Path] = []
        for target in (self.params_file, *(self.plan_file(t) for t in PLAN_FILES)):
            for path in stale_temporaries(target):
                try:
                    path.unlink()
                except FileNotFoundError:
                    continue
                except OSError as exc:
                    raise StateError(f"cannot remove {path}: {exc.strerror or exc}") from exc
                removed.append(path)
        return removed

    def load_params(self, store: ParameterStore) -> list[str]:
        """Apply the saved values to ``store``; warnings for entries that were skipped."""
        from mavlink_bridge.node.param_file import load_params

        if not self.params_file.exists():
            return []
        try:
            return load_params(self.params_file, store)
        except (OSError, ValueError) as exc:
            raise StateError(f"{self.params_file}: {exc}") from exc

    def load_plans(self) -> dict[int, Mission]:
        """The stored mission, fence and rally plans (empty where none was stored)."""
        from autopilot.mission import Mission
        from autopilot.mission_files import MissionFileError, read_mission_file

        plans: dict[int, Mission] = {}
        for mission_type in PLAN_FILES:
            path = self.plan_file(mission_type)
            if not path.exists():
                plans[mission_type] = Mission()
                continue
            try:
                plans[mission_type] = read_mission_file(path)
            except MissionFileError as exc:
                raise StateError(f"stored {PLAN_NAMES[mission_type]} unreadable: {exc}") from exc
        return plans

    # -- the storage port -----------------------------------------------------------

    def store_params(self, store: ParameterStore) -> None:
        """Store every parameter value atomically, or raise :class:`StorageError` (its
        text is the reason only, "Read-only file system": the caller says what failed)."""
        from mavlink_bridge.node.param_file import save_params

        self._may_store()
        try:
            save_params(self.params_file, store)
        except (OSError, ValueError) as exc:
            raise StorageError(_reason(exc)) from exc

    def store_plan(self, mission_type: int, plan: Mission) -> None:
        """Store ``plan`` atomically, or raise :class:`StorageError`."""
        from autopilot.mission_files import MissionFileError, write_mission_file

        self._may_store()
        try:
            write_mission_file(self.plan_file(mission_type), plan)
        except (MissionFileError, OSError) as exc:
            raise StorageError(_reason(exc)) from exc

    def _may_store(self) -> None:
        if self._lock_key is None:
            raise StorageError("state directory opened without its lock")
        fault = self._fault_file
        if fault is not None and fault.exists():
            raise StorageError("injected fault")


def _reason(exc: BaseException) -> str:
    """Why a store failed, short enough for a STATUSTEXT (the OS's words, no path)."""
    cause = exc if isinstance(exc, OSError) else exc.__cause__
    if isinstance(cause, OSError) and cause.strerror:
        return cause.strerror
    return str(exc)
