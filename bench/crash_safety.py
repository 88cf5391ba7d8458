"""Crash safety: ``kill -9`` the vehicle at random instants, restart it, check what it stored.

Run: ``python -m bench.crash_safety [--trials 102] [--seed 1] [--scenarios plans,params,driving]``
(the long run; ``tests/test_crash_safety.py`` runs a few trials of each scenario).
Printed per scenario: trials, writes, each store's old/new/torn, ``ack lost``, tlogs
readable and with a torn tail, the largest lag from the last record to the kill,
restarts ok, and the most temp files left. :func:`run` is what ``bench.reliability``
calls. How a trial runs and what each count means is in docs/benches.md.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np

from autopilot.files import FileLoadError
from autopilot.mavlink_enums import MavCmd, MavFrame, MavMissionType, MavSysStatusSensor
from autopilot.mission import Mission
from autopilot.mission_files import MissionFileError, read_mission_file
from bench.mavlink_common import (
    GCS_COMPONENT,
    GCS_SYSTEM,
    VEHICLE_COMPONENT,
    Child,
    free_port,
    pymavlink_gcs,
    running_child,
    send_gcs_heartbeat,
    wait_vehicle,
)
from bench.mission_transfer import DEFAULT_HOME, WireItem, make_items, wire_item
from mavlink_bridge.links.tlog import scan_tlog
from mavlink_bridge.node.state_dir import StateDir, StateError

ScenarioName = Literal["plans", "params", "driving"]
SCENARIOS: tuple[ScenarioName, ...] = ("plans", "params", "driving")
STORES = ("mission", "fence", "rally", "params")
PLAN_TYPES = {
    "mission": MavMissionType.MISSION,
    "fence": MavMissionType.FENCE,
    "rally": MavMissionType.RALLY,
}
VERSIONS = 3
SITL_SCENARIO = "square_ideal"
STEP_TIMEOUT_S = 1.5
MAX_RETRIES = 5
# The kill comes this long after the scenario's writes (or driving) began.
KILL_WINDOW_S: dict[ScenarioName, tuple[float, float]] = {
    "plans": (0.0, 2.5),
    "params": (0.0, 2.0),
    "driving": (0.5, 4.0),
}
PARAM_NAMES = ("WP_RADIUS", "CRUISE_SPEED", "TRK_LOOKAHEAD", "TRK_GAIN", "TRK_ACCEL")
# Multiples of 1/8 within every one of those ranges: exact in float32, so compared exactly.
PARAM_VALUES = tuple(0.5 + k / 8 for k in range(24))
MAX_TLOG_RECORD_BYTES = 8 + 280
_FRAME_GLOBAL_RELATIVE_ALT_INT = MavFrame.GLOBAL_RELATIVE_ALT_INT
_FENCE_CIRCLE_INCLUSION = MavCmd.NAV_FENCE_CIRCLE_INCLUSION
_RALLY_POINT = MavCmd.NAV_RALLY_POINT
_MODE_GUIDED, _MODE_AUTO = 15, 10
_PREARM_CHECK = int(MavSysStatusSensor.PREARM_CHECK)


class VehicleGoneError(RuntimeError):
    """The vehicle process ended (killed) while the ground station waited for it."""


class ProtocolError(RuntimeError):
    """The vehicle, alive, did not answer as the protocol says."""


# ---------------------------------------------------------------------------------------
# The versions each store can hold


def plan_version(
    store: str, version: int, home: tuple[float, float] = DEFAULT_HOME
) -> list[WireItem]:
    """Version ``version`` (0…2) of a plan: sizes and contents differ between versions."""
    if store == "mission":
        return [replace(i, param2=2.0 + version) for i in make_items(10 + 4 * version, home)]
    lat0, lon0 = home
    if store == "fence":
        return [
            _item(i, _FENCE_CIRCLE_INCLUSION, lat0, lon0, param1=300.0 + 50 * version + 10 * i)
            for i in range(version + 1)
        ]
    return [
        _item(i, _RALLY_POINT, lat0 + (i + 1 + version) * 1e-4, lon0 - i * 1e-4)
        for i in range(version + 2)
    ]


def _item(
    seq: int, command: int, lat_deg: float, lon_deg: float, *, param1: float = 0.0
) -> WireItem:
    return WireItem(
        seq=seq,
        frame=_FRAME_GLOBAL_RELATIVE_ALT_INT,
        command=command,
        current=0,
        autocontinue=1,
        param1=param1,
        param2=0.0,
        param3=0.0,
        param4=0.0,
        x=round(lat_deg * 1e7),
        y=round(lon_deg * 1e7),
        z=0.0,
    )


def same_plan(store: str, a: Sequence[WireItem], b: Sequence[WireItem]) -> bool:
    """Equal as a ground station sees it; the mission's item 0 (the home slot) aside."""
    skip = 1 if store == "mission" else 0
    pairs = zip(a[skip:], b[skip:], strict=False)
    return len(a) == len(b) and all(x.same_content(y) for x, y in pairs)


def param_burst(rng: np.random.Generator, count: int) -> list[tuple[str, float]]:
    """``count`` PARAM_SETs: a name and a value that differs from the name's previous one."""
    sets: list[tuple[str, float]] = []
    last: dict[str, float] = {}
    for _ in range(count):
        name = PARAM_NAMES[int(rng.integers(len(PARAM_NAMES)))]
        while (value := PARAM_VALUES[int(rng.integers(len(PARAM_VALUES)))]) == last.get(name):
            pass
        last[name] = value
        sets.append((name, value))
    return sets


# ---------------------------------------------------------------------------------------
# What the ground station knows of each store

Verdict = Literal["old", "new", "torn"]


Version = int | dict[str, float]  # a plan's version number; every parameter's value


@dataclass(slots=True)
class StoreRecord:
    """The versions one store went through in a trial, as the ground station saw them.

    ``history[0]`` is what the store held when the trial began, each later entry what a
    write the ground station started carried; ``acked`` is the index of the last one the
    vehicle acknowledged; ``found`` the index of the one the check found (None: torn).
    """

    history: list[Version]
    acked: int = 0
    found: int | None = 0

    @property
    def latest(self) -> Version:
        return self.history[-1]

    def start(self, version: Version) -> None:
        self.history.append(version)

    def ack(self) -> None:
        self.acked = len(self.history) - 1

    def locate(self, found: object, stored: Sequence[object]) -> None:
        """Which version ``found`` is (the latest it equals), None if none.

        ``stored[i]`` is how ``history[i]`` looks where ``found`` was read.
        """
        matches = [i for i, v in enumerate(stored) if v == found]
        self.found = matches[-1] if matches else None

    def verdict(self) -> Verdict:
        if self.found is None:
            return "torn"
        return "new" if self.found == len(self.history) - 1 > 0 else "old"

    @property
    def ack_lost(self) -> bool:
        return self.found is not None and self.found < self.acked

    def settle(self) -> None:
        """The check found one version: the next trial starts from it."""
        if self.found is not None:
            self.history = [self.history[self.found]]
        self.acked, self.found = 0, 0


@dataclass(slots=True)
class TrialResult:
    scenario: ScenarioName
    verdicts: dict[str, Verdict] = field(default_factory=dict)
    ack_lost: dict[str, bool] = field(default_factory=dict)
    tlog_readable: bool = False
    tlog_torn_tail: bool = False
    tlog_lag_s: float = math.nan
    restart_ok: bool = False
    writes: int = 0
    temp_files_left: int = 0
    notes: list[str] = field(default_factory=list)


# ---------------------------------------------------------------------------------------
# The ground station


class GroundStation:
    """pymavlink by hand on ``udpin``; every wait gives up as soon as the vehicle is gone."""

    def __init__(self, port: int, alive: Callable[[], bool]) -> None:
        self.conn: Any = pymavlink_gcs(f"udpin:127.0.0.1:{port}")
        self.alive = alive
        self.target = 1

    def close(self) -> None:
        self.conn.close()

    def connect(self) -> None:
        self.target = wait_vehicle(self.conn)
        send_gcs_heartbeat(self.conn)

    def recv(self, types: list[str], condition: Callable[[Any], bool]) -> Any:
        """The next matching message from the vehicle, None after STEP_TIMEOUT_S."""
        deadline = time.monotonic() + STEP_TIMEOUT_S
        while (remaining := deadline - time.monotonic()) > 0:
            if not self.alive():
                raise VehicleGoneError
            msg = self.conn.recv_match(type=types, blocking=True, timeout=min(remaining, 0.2))
            if (
                msg is not None
                and msg.get_srcSystem() == self.target
                and msg.get_srcComponent() == VEHICLE_COMPONENT
                and condition(msg)
            ):
                return msg
        if not self.alive():
            raise VehicleGoneError
        return None

    def _to_us(self, msg: Any) -> bool:
        return bool(msg.target_system == GCS_SYSTEM and msg.target_component in (0, GCS_COMPONENT))

    def upload(self, mission_type: int, items: Sequence[WireItem]) -> None:
        """Upload ``items``; :class:`ProtocolError` unless the vehicle accepts them."""
        result = self.upload_answer(mission_type, items)
        if result != 0:
            raise ProtocolError(f"plan {mission_type} refused: MISSION_ACK {result}")

    def upload_answer(
        self,
        mission_type: int,
        items: Sequence[WireItem],
        after_item: Callable[[int], None] = lambda seq: None,
    ) -> int:
        """Upload ``items``; the MISSION_ACK's result. ``after_item(seq)`` runs after each
        item is sent (where a fault can be injected)."""
        mav = self.conn.mav
        retries = 0

        def ours(msg: Any) -> bool:
            return self._to_us(msg) and msg.mission_type == mission_type

        mav.mission_count_send(self.target, VEHICLE_COMPONENT, len(items), mission_type)
        requested = False
        while True:
            msg = self.recv(["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], ours)
            if msg is None:
                retries += 1
                if retries > MAX_RETRIES:
                    raise ProtocolError(f"upload of plan {mission_type} stalled")
                if not requested:
                    mav.mission_count_send(self.target, VEHICLE_COMPONENT, len(items), mission_type)
                continue
            if msg.get_type() == "MISSION_ACK":
                return int(msg.type)
            requested = True
            if not 0 <= msg.seq < len(items):
                raise ProtocolError(f"vehicle asked for item {msg.seq} of {len(items)}")
            i = items[msg.seq]
            mav.mission_item_int_send(
                self.target, VEHICLE_COMPONENT, i.seq, i.frame, i.command, i.current,
                i.autocontinue, i.param1, i.param2, i.param3, i.param4, i.x, i.y, i.z,
                mission_type,
            )  # fmt: skip
            after_item(msg.seq)

    def download(self, mission_type: int) -> list[WireItem]:
        mav = self.conn.mav
        retries = 0

        def ours(msg: Any) -> bool:
            return self._to_us(msg) and msg.mission_type == mission_type

        def retry(what: str) -> None:
            nonlocal retries
            retries += 1
            if retries > MAX_RETRIES:
                raise ProtocolError(f"download of plan {mission_type}: {what} stalled")

        mav.mission_request_list_send(self.target, VEHICLE_COMPONENT, mission_type)
        while (count := self.recv(["MISSION_COUNT"], ours)) is None:
            retry("count")
            mav.mission_request_list_send(self.target, VEHICLE_COMPONENT, mission_type)
        items: list[WireItem] = []
        for seq in range(count.count):
            mav.mission_request_int_send(self.target, VEHICLE_COMPONENT, seq, mission_type)
            while (msg := self.recv(["MISSION_ITEM_INT"], _seq_is(ours, seq))) is None:
                retry(f"item {seq}")
                mav.mission_request_int_send(self.target, VEHICLE_COMPONENT, seq, mission_type)
            items.append(wire_item(msg))
        mav.mission_ack_send(self.target, VEHICLE_COMPONENT, 0, mission_type)
        return items

    def param_set(self, name: str, value: float) -> None:
        """PARAM_SET and its echo (resent on silence)."""
        for _ in range(MAX_RETRIES):
            self.conn.mav.param_set_send(self.target, VEHICLE_COMPONENT, name.encode(), value, 9)
            echo = self.recv(["PARAM_VALUE"], lambda m: m.param_id == name)
            if echo is not None:
                if echo.param_value != value:
                    raise ProtocolError(f"{name} set to {value}, echoed {echo.param_value}")
                return
        raise ProtocolError(f"no echo of PARAM_SET {name}")

    def param_read(self, name: str) -> float:
        for _ in range(MAX_RETRIES):
            self.conn.mav.param_request_read_send(self.target, VEHICLE_COMPONENT, name.encode(), -1)
            msg = self.recv(["PARAM_VALUE"], lambda m: m.param_id == name)
            if msg is not None:
                return float(msg.param_value)
        raise ProtocolError(f"no PARAM_VALUE for {name}")

    def command(self, command: int, *params: float) -> None:
        values = [*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
        for _ in range(MAX_RETRIES):
            self.conn.mav.command_long_send(self.target, VEHICLE_COMPONENT, command, 0, *values)
            ack = self.recv(["COMMAND_ACK"], lambda m: m.command == command)
            if ack is not None:
                if ack.result != 0:
                    raise ProtocolError(f"command {command} refused: {ack.result}")
                return
        raise ProtocolError(f"no COMMAND_ACK for {command}")

    def wait_armable(self, timeout_s: float = 20.0) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            send_gcs_heartbeat(self.conn)
            status = self.recv(
                ["SYS_STATUS"], lambda m: bool(m.onboard_control_sensors_health & _PREARM_CHECK)
            )
            if status is not None:
                return
        raise ProtocolError("the vehicle never became armable")


def _number(version: Version) -> int:
    assert isinstance(version, int), version
    return version


def _seq_is(ours: Callable[[Any], bool], seq: int) -> Callable[[Any], bool]:
    return lambda msg: ours(msg) and msg.seq == seq


# ---------------------------------------------------------------------------------------
# One scenario's trials


def sitl_command(state_dir: Path, port: int) -> list[str]:
    return [
        sys.executable, "-m", "rover", "sitl", "--no-default-links", "--no-web",
        "--scenario", SITL_SCENARIO, "--state-dir", str(state_dir),
        "--gcs", f"udpout:127.0.0.1:{port}",
    ]  # fmt: skip


@contextlib.contextmanager
def vehicle(state_dir: Path) -> Iterator[tuple[Child, GroundStation]]:
    """``rover sitl`` on ``state_dir`` and a ground station that heard it."""
    port = free_port()
    gcs: GroundStation | None = None
    with running_child(sitl_command(state_dir, port)) as child:
        try:
            gcs = GroundStation(port, lambda: child.process.poll() is None)
            gcs.connect()
            yield child, gcs
        finally:
            if gcs is not None:
                gcs.close()


def tlog_of(child: Child) -> Path:
    for line in child.banner:
        if line.strip().startswith("log:"):
            return Path(line.split(":", 1)[1].strip())
    raise ProtocolError(f"no log line in the banner: {child.banner}")


class ScenarioRun:
    """The trials of one scenario on one state directory."""

    def __init__(self, scenario: ScenarioName, state_dir: Path, rng: np.random.Generator) -> None:
        self.scenario = scenario
        self.state_dir = state_dir
        self.rng = rng
        self.disk: dict[str, dict[int, Mission]] = {store: {} for store in PLAN_TYPES}
        self.records: dict[str, StoreRecord] = {}
        self.results: list[TrialResult] = []
        self._killed_at = math.nan
        self.broken = False

    # -- calibration: what each version looks like on disk ----------------------------

    def calibrate(self) -> None:
        with vehicle(self.state_dir) as (_, gcs):
            for store, mission_type in PLAN_TYPES.items():
                for version in range(VERSIONS):
                    items = plan_version(store, version)
                    gcs.upload(mission_type, items)
                    # Stored before its ACK: the download reads what the file now holds.
                    if not same_plan(store, items, gcs.download(mission_type)):
                        raise ProtocolError(f"{store} version {version} did not read back")
                    self.disk[store][version] = self._read_plan(mission_type)
                self.records[store] = StoreRecord(history=[VERSIONS - 1])
            gcs.param_set(PARAM_NAMES[0], PARAM_VALUES[0])
            gcs.param_read(PARAM_NAMES[0])
        self.records["params"] = StoreRecord(history=[self._read_params()])

    def _read_plan(self, mission_type: int) -> Mission:
        """The stored plan as the vehicle reads it at start (a missing file: empty)."""
        path = StateDir(self.state_dir, lock=False).plan_file(mission_type)
        return read_mission_file(path) if path.exists() else Mission()

    def _read_params(self) -> dict[str, float]:
        text = (self.state_dir / "params.json").read_text(encoding="utf-8")
        values: dict[str, float] = json.loads(text)
        return values

    # -- trials ---------------------------------------------------------------------

    def trial(self, last: bool) -> TrialResult | None:
        """Check the previous trial on the restarted vehicle; then drive, kill, read files.

        Returns the previous trial's completed result (None for the first trial).
        ``last``: only check, do not drive again.
        """
        previous = self.results[-1] if self.results else None
        try:
            with vehicle(self.state_dir) as (child, gcs):
                ready_at = time.time()  # wall clock, as the tlog's stamps
                if previous is not None:
                    self._check_vehicle(gcs, previous)
                    previous.restart_ok = True
                self._settle()
                if last:
                    return previous
                result = TrialResult(scenario=self.scenario)
                self._drive(child, gcs, result)
        except (RuntimeError, StateError, TimeoutError) as exc:
            if previous is not None and not previous.restart_ok:
                previous.notes.append(f"restart: {exc}")
                for store in STORES:
                    previous.verdicts[store] = "torn"
                self.broken = True  # its state directory: no further trial can use it
                return previous
            raise
        self._check_files(result)
        result.temp_files_left = len(list(self.state_dir.glob(".*.tmp")))
        self._check_tlog(result, tlog_of(child), ready_at, self._killed_at)
        self.results.append(result)
        return previous

    def _settle(self) -> None:
        for record in self.records.values():
            record.settle()

    def _drive(self, child: Child, gcs: GroundStation, result: TrialResult) -> None:
        low, high = KILL_WINDOW_S[self.scenario]
        delay_s = float(self.rng.uniform(low, high))
        self._killed_at = math.nan

        def kill() -> None:
            self._killed_at = time.time()  # wall clock: the tlog's stamps are
            with contextlib.suppress(ProcessLookupError):
                os.kill(child.process.pid, signal.SIGKILL)

        if self.scenario == "driving":
            gcs.wait_armable()
            gcs.command(176, 1, _MODE_GUIDED)
            gcs.command(400, 1)
            gcs.command(176, 1, _MODE_AUTO)
        timer = threading.Timer(delay_s, kill)
        timer.start()
        try:
            if self.scenario == "plans":
                self._upload_plans(gcs, result)
            elif self.scenario == "params":
                self._set_params(gcs, result)
            else:
                while True:
                    send_gcs_heartbeat(gcs.conn)
                    gcs.recv(["HEARTBEAT"], lambda m: False)
        except VehicleGoneError:
            pass
        finally:
            timer.join()
        child.process.wait(timeout=10)
        if child.process.returncode != -signal.SIGKILL:
            result.notes.append(f"exit code {child.process.returncode} before the kill")

    def _upload_plans(self, gcs: GroundStation, result: TrialResult) -> None:
        while True:
            for store, mission_type in PLAN_TYPES.items():
                record = self.records[store]
                assert isinstance(record.latest, int)
                version = (record.latest + 1) % VERSIONS
                record.start(version)
                result.writes += 1
                gcs.upload(mission_type, plan_version(store, version))
                record.ack()

    def _set_params(self, gcs: GroundStation, result: TrialResult) -> None:
        record = self.records["params"]
        for name, value in param_burst(self.rng, 10_000):
            assert isinstance(record.latest, dict)
            record.start({**record.latest, name: value})
            result.writes += 1
            send_gcs_heartbeat(gcs.conn)
            gcs.param_set(name, value)
            record.ack()

    # -- checks ---------------------------------------------------------------------

    def _check_files(self, result: TrialResult) -> None:
        for store, mission_type in PLAN_TYPES.items():
            try:
                plan: Mission | None = self._read_plan(mission_type)
            except (MissionFileError, OSError) as exc:
                result.notes.append(f"{store} file: {exc}")
                plan = None
            record = self.records[store]
            stored = [self.disk[store][_number(v)] for v in record.history]
            record.locate(plan, stored)
        try:
            params: object = self._read_params()
        except (OSError, ValueError) as exc:
            result.notes.append(f"params.json: {exc}")
            params = None
        self.records["params"].locate(params, self.records["params"].history)
        for store in STORES:
            record = self.records[store]
            result.verdicts[store] = record.verdict()
            result.ack_lost[store] = record.ack_lost
            if record.ack_lost:
                result.notes.append(
                    f"{store}: found version {record.found} of 0…{len(record.history) - 1}, "
                    f"{record.acked} acknowledged"
                )

    def _check_vehicle(self, gcs: GroundStation, result: TrialResult) -> None:
        """What the restarted vehicle serves must be what its files said."""
        for store, mission_type in PLAN_TYPES.items():
            record = self.records[store]
            got = gcs.download(mission_type)
            if record.found is None:
                continue
            version = record.history[record.found]
            assert isinstance(version, int)
            if not same_plan(store, plan_version(store, version), got):
                result.notes.append(f"{store}: the vehicle serves another version than its file")
                result.verdicts[store] = "torn"
        record = self.records["params"]
        if record.found is None:
            return
        values = record.history[record.found]
        assert isinstance(values, dict)
        for name in PARAM_NAMES:
            got_value = np.float32(gcs.param_read(name))
            if name in values and got_value != np.float32(values[name]):
                result.notes.append(f"params: the vehicle's {name} is not its file's")
                result.verdicts["params"] = "torn"

    def _check_tlog(
        self, result: TrialResult, path: Path, ready_at: float, killed_at: float
    ) -> None:
        try:
            scan = scan_tlog(path)
        except (OSError, ValueError, FileLoadError) as exc:
            result.notes.append(f"tlog: {exc}")
            return
        bad = sum(not _valid_frame(raw) for _, raw in scan.records)
        dumped = mavlogdump_count(path)
        result.tlog_torn_tail = scan.torn_tail_bytes > 0
        result.tlog_readable = (
            bad == 0
            and scan.torn_tail_bytes < MAX_TLOG_RECORD_BYTES
            and dumped == len(scan.records)
        )
        if not result.tlog_readable:
            result.notes.append(
                f"tlog: {len(scan.records)} records, {bad} bad, {scan.torn_tail_bytes} torn "
                f"bytes, mavlogdump read {dumped}"
            )
        last_s = scan.records[-1][0] / 1e6 if scan.records else ready_at
        result.tlog_lag_s = killed_at - last_s


def _valid_frame(raw: bytes) -> bool:
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    parser = mavlink.MAVLink(None)
    parser.robust_parsing = False
    try:
        messages = parser.parse_buffer(raw)
    except mavlink.MAVError:
        return False
    return bool(messages) and all(m.get_type() != "BAD_DATA" for m in messages)


_DUMP_LINE = re.compile(r"^\d{4}-\d\d-\d\d \d\d:\d\d:\d\d\.\d+: [A-Z0-9_]+ \{")


def mavlogdump_count(path: Path) -> int:
    """How many messages pymavlink's ``mavlogdump.py`` reads from ``path`` (-1: it failed)."""
    tool = _which("mavlogdump.py")
    result = subprocess.run(
        [sys.executable, tool, "--no-bad-data", str(path)],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "MAVLINK20": "1"},
        check=False,
    )
    if result.returncode != 0:
        return -1
    return sum(bool(_DUMP_LINE.match(line)) for line in result.stdout.splitlines())


def _which(name: str) -> str:
    import shutil

    found = shutil.which(name)
    if found is None:
        raise RuntimeError(f"{name} is not on PATH: pip install pymavlink")
    return found


# ---------------------------------------------------------------------------------------
# The run and its table


def run(
    trials: int,
    seed: int = 1,
    scenarios: Sequence[ScenarioName] = SCENARIOS,
    workdir: Path | None = None,
) -> list[TrialResult]:
    """``trials`` trials spread over ``scenarios`` in turn; every result, checked."""
    rng = np.random.default_rng(seed)
    with contextlib.ExitStack() as stack:
        base = workdir or Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="crash-")))
        runs = {
            name: ScenarioRun(name, base / name, np.random.default_rng(rng.integers(2**63)))
            for name in scenarios
        }
        counts = {
            name: trials // len(scenarios) + (i < trials % len(scenarios))
            for i, name in enumerate(scenarios)
        }
        results: list[TrialResult] = []
        for name, scenario_run in runs.items():
            if counts[name] == 0:
                continue
            scenario_run.calibrate()
            for i in range(counts[name] + 1):
                if scenario_run.broken:
                    break
                done = scenario_run.trial(last=i == counts[name])
                if done is not None:
                    results.append(done)
        return results


def report(results: Sequence[TrialResult]) -> list[str]:
    head = f"{'scenario':<9} {'trials':>6} {'writes':>6}"
    for store in STORES:
        head += f"  {store + ' old/new/torn':>21}"
    head += f"  {'ack lost':>8}  {'tlog readable':>13}  {'torn tail':>9}"
    head += f"  {'lag max s':>9}  {'restart ok':>10}  {'temp files':>10}"
    lines = [head]
    for scenario in dict.fromkeys(r.scenario for r in results):
        rows = [r for r in results if r.scenario == scenario]
        line = f"{scenario:<9} {len(rows):>6} {sum(r.writes for r in rows):>6}"
        for store in STORES:
            counts = [sum(r.verdicts.get(store) == v for r in rows) for v in ("old", "new", "torn")]
            line += f"  {'/'.join(map(str, counts)):>21}"
        lags = [r.tlog_lag_s for r in rows if math.isfinite(r.tlog_lag_s)]
        line += (
            f"  {sum(any(r.ack_lost.values()) for r in rows):>8}"
            f"  {sum(r.tlog_readable for r in rows):>6}/{len(rows):<6}"
            f"  {sum(r.tlog_torn_tail for r in rows):>9}"
            f"  {max(lags) if lags else math.nan:>9.2f}"
            f"  {sum(r.restart_ok for r in rows):>4}/{len(rows):<5}"
            f"  {max(r.temp_files_left for r in rows):>10}"
        )
        lines.append(line)
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--trials", type=int, default=102, help="in all, spread over scenarios")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--scenarios", default=",".join(SCENARIOS))
    parser.add_argument("--verbose", action="store_true", help="print every trial's notes")
    args = parser.parse_args()
    names: list[ScenarioName] = []
    for name in filter(None, args.scenarios.split(",")):
        if name not in SCENARIOS:
            parser.error(f"unknown scenario {name!r}; choose from {', '.join(SCENARIOS)}")
        names.append(SCENARIOS[SCENARIOS.index(name)])
    results = run(args.trials, args.seed, names)
    for line in report(results):
        print(line)
    for result in results:
        if result.notes and (args.verbose or any(v == "torn" for v in result.verdicts.values())):
            print(f"  {result.scenario}: {'; '.join(result.notes)}")


if __name__ == "__main__":
    main()
