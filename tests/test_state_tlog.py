"""The state directory and the telemetry log: what survives a restart, what tools read."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from autopilot.mission import MavCmd, MavFrame, Mission, MissionItem, home_item
from autopilot.parameters import default_store
from autopilot.storage import StorageError
from mavlink_bridge.links.tlog import FLUSH_INTERVAL_US, TlogWriter, read_tlog, scan_tlog
from mavlink_bridge.node.state_dir import StateDir, StateError
from mavlink_bridge.wire.codec import Codec
from mavlink_bridge.wire.messages import Heartbeat, Statustext
from sitl.battery import BatteryConfig, SimulatedBattery

MISSION = Mission.from_items(
    [
        home_item(40.0, -76.0, 100.0),
        MissionItem(
            command=MavCmd.NAV_WAYPOINT, frame=MavFrame.GLOBAL_RELATIVE_ALT, x=40.0001, y=-76.0
        ),
    ]
)
FENCE = Mission.from_items(
    [
        MissionItem(command=5003, frame=MavFrame.GLOBAL, param1=50.0, x=40.0, y=-76.0),
    ]
)


def test_plans_and_params_round_trip_through_the_state_directory(tmp_path: Path) -> None:
    state = StateDir(tmp_path / "state")
    assert state.load_plans() == {0: Mission(), 1: Mission(), 2: Mission()}
    state.store_plan(0, MISSION)
    state.store_plan(1, FENCE)
    store = default_store()
    store.set("WP_RADIUS", 3.5)
    state.store_params(store)

    again = StateDir(tmp_path / "state")
    assert again.load_plans() == {0: MISSION, 1: FENCE, 2: Mission()}
    fresh = default_store()
    assert again.load_params(fresh) == []
    assert fresh["WP_RADIUS"] == 3.5


def _holder(path: Path) -> subprocess.Popen[str]:
    """Another process holding ``path``'s lock (it says "locked" once it does)."""
    code = (
        "import sys; from pathlib import Path; from mavlink_bridge.node.state_dir import StateDir; "
        "s = StateDir(Path(sys.argv[1])); print('locked', flush=True); sys.stdin.read()"
    )
    holder = subprocess.Popen(
        [sys.executable, "-c", code, str(path)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        cwd=Path(__file__).resolve().parent.parent,
    )
    assert holder.stdout is not None
    assert holder.stdout.readline().strip() == "locked"
    return holder


def test_a_second_process_on_a_state_directory_is_refused_naming_the_holder(
    tmp_path: Path,
) -> None:
    path = tmp_path / "state"
    holder = _holder(path)
    try:
        with pytest.raises(StateError) as caught:
            StateDir(path)
        assert str(caught.value) == f"state directory {path} in use by PID {holder.pid}"
        reader = StateDir(path, lock=False)  # a reader is let in, and cannot store
        assert not reader.locked
        with pytest.raises(StorageError, match="without its lock"):
            reader.store_params(default_store())
    finally:
        assert holder.stdin is not None
        holder.stdin.close()
        holder.wait(timeout=30)
    with StateDir(path) as state:  # the holder is gone: its lock with it
        assert state.locked


def test_a_killed_holder_leaves_no_stale_lock(tmp_path: Path) -> None:
    path = tmp_path / "state"
    holder = _holder(path)
    holder.kill()  # kill -9: the kernel releases the flock
    holder.wait(timeout=30)
    assert (path / "lock").read_text().strip() == str(holder.pid)  # the PID file stays...
    state = StateDir(path)  # ...and means nothing without the lock
    assert state.locked
    assert (path / "lock").read_text().strip() == str(os.getpid())
    state.close()


def test_one_process_may_open_its_directory_again_and_the_last_close_unlocks(
    tmp_path: Path,
) -> None:
    path = tmp_path / "state"
    first = StateDir(path)
    second = StateDir(path)  # a reboot's rebuild, a test's restart: the same lock
    first.close()
    second.store_params(default_store())  # still held by the second
    second.close()
    assert not second.locked
    holder = _holder(path)  # now free for another process
    assert holder.stdin is not None
    holder.stdin.close()
    holder.wait(timeout=30)


def test_the_fault_hook_makes_stores_fail_while_its_file_exists(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    fault = tmp_path / "fault"
    monkeypatch.setenv("ROVER_STORAGE_FAULT_FILE", str(fault))
    state = StateDir(tmp_path / "state")
    state.store_plan(0, MISSION)
    fault.touch()
    with pytest.raises(StorageError, match="injected fault"):
        state.store_plan(0, Mission())
    with pytest.raises(StorageError, match="injected fault"):
        state.store_params(default_store())
    fault.unlink()
    assert state.load_plans()[0] == MISSION  # the failed store left the old plan
    state.close()


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes through any permission")
def test_a_directory_that_refuses_writes_raises_storage_error(tmp_path: Path) -> None:
    state = StateDir(tmp_path / "state")
    state.store_plan(0, MISSION)
    state.path.chmod(0o500)
    try:
        with pytest.raises(StorageError, match="Permission denied"):
            state.store_plan(0, Mission())
    finally:
        state.path.chmod(0o700)
    assert state.load_plans()[0] == MISSION
    state.close()


def test_an_unreadable_stored_plan_is_an_error_naming_it_not_an_empty_mission(
    tmp_path: Path,
) -> None:
    state = StateDir(tmp_path)
    state.plan_file(0).write_text("QGC WPL 110\n0\t1\t0\t16\tbroken\n")
    with pytest.raises(StateError, match="stored mission unreadable"):
        state.load_plans()


def test_a_state_directory_that_cannot_be_made_is_a_clear_error(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    with pytest.raises(StateError, match="cannot use state directory"):
        StateDir(blocker / "state")


def test_stale_temporaries_of_stored_files_are_removed_and_nothing_else(tmp_path: Path) -> None:
    # Crash trials: every kill -9 during a save left its temporary file, for ever.
    state = StateDir(tmp_path / "state")
    state.store_plan(0, MISSION)
    state.store_params(default_store())
    stale = [
        state.path / ".params.json.00112233aabb.tmp",
        state.path / ".mission.waypoints.ffeeddccbbaa.tmp",
        state.path / ".rally.waypoints.0123456789ab.tmp",
    ]
    kept = [state.path / ".notes.txt.00112233aabb.tmp", state.path / "params.json.tmp"]
    for path in stale + kept:
        path.write_text("cut short")
    assert sorted(state.remove_stale_temporaries()) == sorted(stale)
    assert not any(path.exists() for path in stale)
    assert all(path.exists() for path in kept)
    assert state.load_plans()[0] == MISSION
    assert state.remove_stale_temporaries() == []


def test_tlog_records_read_back_exactly(tmp_path: Path) -> None:
    codec = Codec(1, 1)
    frames = [
        codec.encode(
            Heartbeat(
                type=10, autopilot=3, base_mode=1, custom_mode=4, system_status=3, mavlink_version=3
            )
        ),
        codec.encode(Statustext(severity=6, text="hello")),
    ]
    writer = TlogWriter(tmp_path / "logs" / "a.tlog")
    writer.write(1_700_000_000_000_000, frames[0])
    writer.write(1_700_000_000_500_000, frames[1])
    writer.close()
    assert read_tlog(tmp_path / "logs" / "a.tlog") == [
        (1_700_000_000_000_000, frames[0]),
        (1_700_000_000_500_000, frames[1]),
    ]


def _statustexts(count: int) -> list[bytes]:
    codec = Codec(1, 1)
    return [codec.encode(Statustext(severity=6, text=f"frame {i:04d}")) for i in range(count)]


def test_tlog_records_reach_the_file_within_the_flush_interval_without_flush_or_close(
    tmp_path: Path,
) -> None:
    # Regression (crash trials): nothing flushed the writer, so a kill -9 lost up to the
    # last 8 KiB of the run, however old, and the buffered file cut records in two.
    path = tmp_path / "run.tlog"
    writer = TlogWriter(path)
    frames = _statustexts(12)
    t0 = 1_700_000_000_000_000
    step_us = FLUSH_INTERVAL_US // 10
    for i, frame in enumerate(frames[:10]):
        writer.write(t0 + i * step_us, frame)  # within the interval: kept in memory
    assert path.read_bytes() == b""
    writer.write(t0 + FLUSH_INTERVAL_US, frames[10])  # the interval after the oldest kept
    assert [raw for _, raw in read_tlog(path)] == frames[:11]
    writer.write(t0 + FLUSH_INTERVAL_US + step_us // 2, frames[11])
    assert len(read_tlog(path)) == 11
    writer.close()
    assert [raw for _, raw in read_tlog(path)] == frames


def test_tlog_on_disk_is_always_whole_records_whatever_instant_it_is_read(
    tmp_path: Path,
) -> None:
    # A process killed at any instant leaves what the OS was given: whole records only.
    path = tmp_path / "run.tlog"
    writer = TlogWriter(path, flush_interval_us=250_000, buffer_limit_bytes=300)
    frames = _statustexts(200)
    kept_in_memory = 0
    for i, frame in enumerate(frames):
        writer.write(1_700_000_000_000_000 + i * 37_000, frame)
        scan = scan_tlog(path)
        assert scan.torn_tail_bytes == 0
        assert [raw for _, raw in scan.records] == frames[: len(scan.records)]
        kept_in_memory += len(scan.records) <= i
    assert len(scan.records) > 150 and kept_in_memory > 100


def test_a_torn_last_record_of_any_length_is_ignored_and_measured(tmp_path: Path) -> None:
    # Regression: a MAVLink 1 record cut just after its magic byte raised IndexError.
    frames = [b"\xfe" + bytes([3]) + bytes(4) + b"abc" + bytes(2)]  # MAVLink 1, 3-byte payload
    frames.append(_statustexts(1)[0])
    t0 = 1_700_000_000_000_000
    whole = b"".join((t0 + i).to_bytes(8, "big") + f for i, f in enumerate(frames))
    path = tmp_path / "torn.tlog"
    first = 8 + len(frames[0])
    for cut in range(first, len(whole)):
        path.write_bytes(whole[:cut])
        scan = scan_tlog(path)
        assert [raw for _, raw in scan.records] == frames[:1]
        assert scan.torn_tail_bytes == cut - first
    path.write_bytes(whole[: 8 + 1])  # stamp and the MAVLink 1 magic only
    assert scan_tlog(path).records == [] and scan_tlog(path).torn_tail_bytes == 9
    path.write_bytes(whole)
    assert scan_tlog(path).torn_tail_bytes == 0 and len(read_tlog(path)) == 2


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("mavlogdump.py") is None, reason="pymavlink tools not on PATH")
def test_mavlogdump_reads_the_tlog(tmp_path: Path) -> None:
    codec = Codec(1, 1)
    path = tmp_path / "run.tlog"
    writer = TlogWriter(path)
    for i in range(3):
        writer.write(
            1_700_000_000_000_000 + i * 1_000_000,
            codec.encode(Statustext(severity=6, text=f"t{i}")),
        )
    writer.close()
    env = {**os.environ, "MAVLINK20": "1"}
    result = subprocess.run(
        [sys.executable, shutil.which("mavlogdump.py") or "", "--types", "STATUSTEXT", str(path)],
        capture_output=True,
        text=True,
        env=env,
        timeout=60,
        check=True,
    )
    lines = [line for line in result.stdout.splitlines() if "STATUSTEXT" in line]
    assert len(lines) == 3 and "t2" in lines[2]


def test_the_battery_drains_with_effort_and_reports_at_its_period() -> None:
    battery = SimulatedBattery(BatteryConfig(capacity_mah=1000.0, period_s=0.5))
    first = battery.sample(0.0)
    assert first is not None and first.remaining_pct == 100.0
    assert battery.sample(0.2) is None
    for _ in range(360):
        battery.drain(1.0, 1.0)  # 6 minutes at full effort, 12.4 A
    later = battery.sample(0.5)
    assert later is not None
    assert later.consumed_mah == pytest.approx(12.4 * 360 / 3.6)
    assert later.remaining_pct == 0.0
    assert later.voltage_v < first.voltage_v
