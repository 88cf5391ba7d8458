"""Storage faults: the disk refuses writes at random moments; no acknowledged change is lost.

Run: ``python -m bench.storage_faults [--trials 100] [--seed 1] [--restart-every 10]``
(``tests/test_storage_faults.py`` runs a short one). Printed: trials, faults injected,
refusals seen, then against their targets acknowledged changes lost, memory differs on
refusal, acknowledged while failing (0 each) and restarts ok.
:func:`run_storage_faults` is what ``bench.reliability`` calls. How the faults are made
is in docs/benches.md.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import subprocess
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from bench.crash_safety import (
    PARAM_NAMES,
    PARAM_VALUES,
    PLAN_TYPES,
    VERSIONS,
    GroundStation,
    ProtocolError,
    plan_version,
    same_plan,
    vehicle,
)
from bench.mavlink_common import VEHICLE_COMPONENT, Child
from bench.mission_transfer import WireItem
from mavlink_bridge.node.state_dir import FAULT_FILE_ENV

Moment = Literal["before", "during", "after"]
MAX_ITEM_RETRIES = 5


@dataclass(frozen=True, slots=True, kw_only=True)
class StorageFaultResult:
    """What :func:`run_storage_faults` measured (targets: 0 lost, 0 differs, 0 acked).

    ``faults_injected``: trials whose fault came before the vehicle's store could have
    finished (before or during the change; the others' came after its answer).
    ``refusals_seen``: changes the vehicle refused (ACK 1, the old value echoed).
    ``acknowledged_lost``: stores that, after a restart, were not their last
    acknowledged version. ``memory_differs``: refusals after which the vehicle served
    something else than its last acknowledged version. ``acked_while_failing``: changes
    acknowledged although storage had failed since before they began.
    """

    trials: int
    faults_injected: int
    refusals_seen: int
    acknowledged_lost: int
    memory_differs: int
    acked_while_failing: int
    restarts: int
    restarts_ok: int
    mode: str
    elapsed_s: float


def _chattr(flag: str, path: Path) -> bool:
    """``chattr flag path``; False where the command or the attribute is not available."""
    try:
        done = subprocess.run(["chattr", flag, str(path)], capture_output=True, check=False)
    except OSError:
        return False
    return done.returncode == 0


def _fault_mode(state_dir: Path) -> str:
    """How stores are made to fail here: chmod, chattr (root), or the hook."""
    if os.geteuid() != 0:
        return "chmod"
    if _chattr("+i", state_dir):
        refused = False
        try:
            (state_dir / ".probe").touch()
        except OSError:
            refused = True
        _chattr("-i", state_dir)
        (state_dir / ".probe").unlink(missing_ok=True)
        if refused:
            return "chattr"
    return "hook"


class Fault:
    """Makes the state directory's stores fail, for real (chmod, chattr) or by the hook."""

    def __init__(self, state_dir: Path, hook_file: Path) -> None:
        self.state_dir = state_dir
        self.hook_file = hook_file
        self.mode = _fault_mode(state_dir)
        self.active = False

    def inject(self) -> None:
        if self.mode == "chmod":
            self.state_dir.chmod(0o500)
        elif self.mode == "chattr":
            _chattr("+i", self.state_dir)
        else:
            self.hook_file.touch()
        self.active = True

    def clear(self) -> None:
        if self.mode == "chmod":
            self.state_dir.chmod(0o700)
        elif self.mode == "chattr":
            _chattr("-i", self.state_dir)
        else:
            self.hook_file.unlink(missing_ok=True)
        self.active = False


class FaultStation(GroundStation):
    """The crash bench's ground station, with the answers a refusal needs."""

    def param_echo(self, name: str, value: float) -> float:
        """PARAM_SET and the value its echo carries (resent on silence)."""
        for _ in range(MAX_ITEM_RETRIES):
            self.conn.mav.param_set_send(self.target, VEHICLE_COMPONENT, name.encode(), value, 9)
            echo = self.recv(["PARAM_VALUE"], lambda m: m.param_id == name)
            if echo is not None:
                return float(echo.param_value)
        raise ProtocolError(f"no echo of PARAM_SET {name}")


@dataclass(slots=True)
class _Known:
    """What the ground station was last told is stored: a plan version's items (None
    until first read), every parameter's value."""

    plans: dict[str, list[WireItem] | None]
    versions: dict[str, int]
    params: dict[str, float]


class _Run:
    def __init__(self, state_dir: Path, rng: np.random.Generator, fault: Fault) -> None:
        self.state_dir = state_dir
        self.rng = rng
        self.fault = fault
        self.known = _Known(
            plans=dict.fromkeys(PLAN_TYPES), versions=dict.fromkeys(PLAN_TYPES, -1), params={}
        )
        self.faults_injected = 0
        self.refusals = 0
        self.lost = 0
        self.memory_differs = 0
        self.acked_while_failing = 0
        self.restarts = 0
        self.restarts_ok = 0

    def read_all(self, gcs: FaultStation) -> int:
        """Compare every store with what is known (learn it the first time); mismatches."""
        lost = 0
        for store, mission_type in PLAN_TYPES.items():
            items = gcs.download(mission_type)
            known = self.known.plans[store]
            if known is None:
                self.known.plans[store] = items
            elif not same_plan(store, known, items):
                lost += 1
        for name in PARAM_NAMES:
            value = gcs.param_read(name)
            if name not in self.known.params:
                self.known.params[name] = value
            elif value != self.known.params[name]:
                lost += 1
        return lost

    def trial(self, gcs: FaultStation) -> None:
        stores = (*PLAN_TYPES, "params")
        store = stores[int(self.rng.integers(len(stores)))]
        moments: tuple[Moment, ...] = ("before", "during", "after")
        moment = moments[int(self.rng.integers(len(moments)))]
        if moment == "before":
            self.fault.inject()
        try:
            if store == "params":
                self._param_trial(gcs, moment)
            else:
                self._plan_trial(gcs, store, moment)
        finally:
            self.fault.clear()

    def _param_trial(self, gcs: FaultStation, moment: Moment) -> None:
        name = PARAM_NAMES[int(self.rng.integers(len(PARAM_NAMES)))]
        old = self.known.params[name]
        while (value := PARAM_VALUES[int(self.rng.integers(len(PARAM_VALUES)))]) == old:
            pass
        if moment == "during":
            self.fault.inject()  # a PARAM_SET has no inside: "during" is just before it
        failing = self.fault.active
        self.faults_injected += failing
        echo = gcs.param_echo(name, value)
        if moment == "after":
            self.fault.inject()
        if echo == value:
            self.known.params[name] = value
            self.acked_while_failing += failing
        elif echo == old:
            self.refusals += 1
        else:
            raise ProtocolError(f"{name}: set {value}, held {old}, echoed {echo}")

    def _plan_trial(self, gcs: FaultStation, store: str, moment: Moment) -> None:
        version = (self.known.versions[store] + 1) % VERSIONS
        items = plan_version(store, version)
        at = int(self.rng.integers(len(items)))
        failing_from_start = self.fault.active
        self.faults_injected += moment != "after"

        def after_item(seq: int) -> None:
            if moment == "during" and seq == at and not self.fault.active:
                self.fault.inject()

        result = gcs.upload_answer(PLAN_TYPES[store], items, after_item)
        if moment == "after":
            self.fault.inject()
        if result == 0:
            self.known.plans[store] = items
            self.known.versions[store] = version
            self.acked_while_failing += failing_from_start
            return
        if result != 1:
            raise ProtocolError(f"{store} upload answered MISSION_ACK {result}")
        self.refusals += 1
        self.fault.clear()
        served = gcs.download(PLAN_TYPES[store])
        known = self.known.plans[store]
        if known is None or not same_plan(store, known, served):
            self.memory_differs += 1


@contextlib.contextmanager
def hook_environment(hook_file: Path, mode: str) -> Iterator[None]:
    """The hook's variable for the children (only where the hook is the fault)."""
    if mode != "hook":
        yield
        return
    before = os.environ.get(FAULT_FILE_ENV)
    os.environ[FAULT_FILE_ENV] = str(hook_file)
    try:
        yield
    finally:
        if before is None:
            os.environ.pop(FAULT_FILE_ENV, None)
        else:
            os.environ[FAULT_FILE_ENV] = before


def _kill(child: Child) -> None:
    with contextlib.suppress(ProcessLookupError):
        os.kill(child.process.pid, signal.SIGKILL)
    child.process.wait(timeout=30)


def run_storage_faults(
    trials: int = 100, seed: int = 1, restart_every: int = 10, workdir: Path | None = None
) -> StorageFaultResult:
    """``trials`` changes against a real ``rover sitl``, storage failing at a random
    moment of each; restarts every ``restart_every`` trials and at the end."""
    started = time.monotonic()
    rng = np.random.default_rng(seed)
    with contextlib.ExitStack() as stack:
        base = workdir or Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="faults-")))
        state_dir = base / "state"
        state_dir.mkdir(parents=True, exist_ok=True)
        fault = Fault(state_dir, base / "storage-fault")
        stack.enter_context(hook_environment(fault.hook_file, fault.mode))
        stack.callback(fault.clear)
        run = _Run(state_dir, rng, fault)
        done = 0
        first = True
        while True:
            with contextlib.ExitStack() as session:
                try:
                    child, gcs = session.enter_context(vehicle(state_dir))
                except RuntimeError:  # the vehicle did not start again on its directory
                    run.restarts += not first
                    break
                station = _station(gcs)
                lost = run.read_all(station)
                if not first:
                    run.restarts += 1
                    run.restarts_ok += 1
                    run.lost += lost
                first = False
                if done >= trials:
                    break
                for _ in range(min(restart_every, trials - done)):
                    run.trial(station)
                    done += 1
                _kill(child)
        return StorageFaultResult(
            trials=done,
            faults_injected=run.faults_injected,
            refusals_seen=run.refusals,
            acknowledged_lost=run.lost,
            memory_differs=run.memory_differs,
            acked_while_failing=run.acked_while_failing,
            restarts=run.restarts,
            restarts_ok=run.restarts_ok,
            mode=fault.mode,
            elapsed_s=time.monotonic() - started,
        )


def _station(gcs: GroundStation) -> FaultStation:
    """The same connection, with :class:`FaultStation`'s methods."""
    station = FaultStation.__new__(FaultStation)
    station.conn, station.alive, station.target = gcs.conn, gcs.alive, gcs.target
    return station


def report(result: StorageFaultResult) -> list[str]:
    return [
        f"storage faults ({result.mode}): {result.trials} trials, "
        f"{result.faults_injected} faults injected, {result.refusals_seen} refusals seen, "
        f"{result.elapsed_s:.0f} s",
        f"  acknowledged changes lost  {result.acknowledged_lost:>4}   (target 0)",
        f"  memory differs on refusal  {result.memory_differs:>4}   (target 0)",
        f"  acknowledged while failing {result.acked_while_failing:>4}   (target 0)",
        f"  restarts ok                {result.restarts_ok:>4}/{result.restarts}",
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--trials", type=int, default=100)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--restart-every", type=int, default=10)
    args = parser.parse_args()
    if args.trials < 1 or args.restart_every < 1:
        parser.error("--trials and --restart-every must be at least 1")
    for line in report(run_storage_faults(args.trials, args.seed, args.restart_every)):
        print(line)


if __name__ == "__main__":
    main()
