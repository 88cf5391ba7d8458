"""The vehicle's state directory: parameters, the three plans and the telemetry logs.

Theory of operation
-------------------
Everything a vehicle must remember across a restart lives in one directory::

    params.json        every parameter value (mavlink_bridge.param_file)
    mission.waypoints  the mission, fence and rally plans, as QGC WPL 110 text
    fence.waypoints
    rally.waypoints
    logs/              per run NNNN: run-NNNN.tlog, every frame to and from the ground
                       stations, and board-NNNN.tlog, the board's stream
                       (mavlink_bridge.tlog, mavlink_bridge.board_link.BoardLog)

Every write is atomic (temporary file, fsync, rename; ``autopilot.storage``), so a
crash or a power cut at any instant leaves the old or the new version of a file,
never a torn one; what it may leave is the temporary file of the write it cut short,
which :meth:`StateDir.remove_stale_temporaries` deletes when the vehicle starts.
Reading is forgiving where it can be and loud where it must be: a missing file is the
empty default, but a file that exists and cannot be parsed is an error that names it
(starting with an empty mission when the stored one is unreadable would silently lose
it). The default directory follows the XDG base directory
convention: ``$XDG_STATE_HOME/rover`` or ``~/.local/state/rover``.

The two logs of one run share its number (:meth:`StateDir.next_log_number`: one more
than the highest of either kind), so ``run-0007.tlog`` and ``board-0007.tlog`` are the
same run even when one of them was turned off in earlier runs.
"""

from __future__ import annotations

import os
from pathlib import Path

from autopilot.mission import Mission
from autopilot.mission_files import MissionFileError, read_mission_file, write_mission_file
from autopilot.parameters import ParameterStore
from autopilot.storage import stale_temporaries
from mavlink_bridge.param_file import load_params, save_params

PLAN_FILES: dict[int, str] = {0: "mission.waypoints", 1: "fence.waypoints", 2: "rally.waypoints"}
PLAN_NAMES: dict[int, str] = {0: "mission", 1: "fence", 2: "rally"}
#: The logs of a run, ``logs/KIND-NNNN.tlog``: the telemetry log and the board's.
LOG_KINDS = ("run", "board")


class StateError(Exception):
    """A stored file exists but cannot be used; the message names it and says why."""


def default_state_dir() -> Path:
    base = os.environ.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
    return Path(base) / "rover"


class StateDir:
    """One vehicle's state directory (created if missing)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        try:
            path.mkdir(parents=True, exist_ok=True)
            self.logs.mkdir(exist_ok=True)
        except OSError as exc:
            raise StateError(f"cannot use state directory {path}: {exc.strerror or exc}") from exc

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
        if not self.params_file.exists():
            return []
        try:
            return load_params(self.params_file, store)
        except (OSError, ValueError) as exc:
            raise StateError(f"{self.params_file}: {exc}") from exc

    def save_params(self, store: ParameterStore) -> None:
        save_params(self.params_file, store)

    def load_plans(self) -> dict[int, Mission]:
        """The stored mission, fence and rally plans (empty where none was stored)."""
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

    def save_plan(self, mission_type: int, plan: Mission) -> None:
        """Store ``plan`` atomically (``StateError`` if the file system refuses)."""
        try:
            write_mission_file(self.plan_file(mission_type), plan)
        except MissionFileError as exc:
            raise StateError(str(exc)) from exc
