"""Crash safety in CI: a few ``kill -9`` trials of each scenario, and the checker's own logic.

The long run is ``python -m bench.crash_safety --trials 102`` (see its docstring). Here
three trials of each scenario (plan uploads, a parameter burst, driving a mission) kill
a real ``rover sitl`` at a seeded random instant and restart it on the same state
directory: every store must hold a whole version (never torn), the vehicle must start
again, and the killed run's tlog must read to its end. The pure tests below show that
the checker does call a torn file, a vehicle that does not match its file and a lost
acknowledgement what they are, so the trials can fail. No sleeps: every wait is bounded
by the bench's own protocol timeouts.
"""

from __future__ import annotations

import math
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from bench import crash_safety
from bench.crash_safety import (
    ScenarioRun,
    StoreRecord,
    TrialResult,
    Verdict,
    plan_version,
    same_plan,
)
from mavlink_bridge.links.tlog import TlogWriter
from mavlink_bridge.node.state_dir import StateDir

TRIALS_PER_SCENARIO = 3


# ---------------------------------------------------------------------------------------
# The checker


def test_plan_versions_differ_in_size_and_content_and_compare_to_themselves() -> None:
    for store in crash_safety.PLAN_TYPES:
        versions = [plan_version(store, v) for v in range(crash_safety.VERSIONS)]
        assert len({len(v) for v in versions}) == crash_safety.VERSIONS, store
        for i, a in enumerate(versions):
            for j, b in enumerate(versions):
                assert same_plan(store, a, b) == (i == j), (store, i, j)
    # The mission's item 0 is the home slot: the vehicle reports its own there.
    mission = plan_version("mission", 0)
    moved_home = [replace(mission[0], x=0), *mission[1:]]
    assert same_plan("mission", mission, moved_home)
    assert not same_plan("fence", plan_version("fence", 1)[:1], plan_version("fence", 0))


def test_a_store_record_calls_each_found_version_old_new_torn_or_ack_lost() -> None:
    record = StoreRecord(history=[0])
    record.locate(plan_version("rally", 0), [plan_version("rally", 0)])
    assert (record.verdict(), record.ack_lost) == ("old", False)  # not written: unchanged

    record = StoreRecord(history=[0])
    for version in (1, 2, 0):
        record.start(version)
        record.ack()
    record.start(1)  # in flight when killed
    stored = [f"v{v}" for v in record.history]
    for found, verdict, lost in [
        ("v1", "new", False),  # the last write's version (the latest it equals)
        ("v0", "old", False),  # the last acknowledged one
        ("v2", "old", True),  # older than acknowledged: an acknowledged change lost
        ("v1-torn", "torn", False),
        (None, "torn", False),
    ]:
        record.locate(found, stored)
        assert (record.verdict(), record.ack_lost) == (verdict, lost), found
    record.locate("v2", stored)
    record.settle()
    assert record.history == [2] and record.acked == 0


def test_a_stored_plan_or_parameter_file_cut_short_is_torn(tmp_path: Path) -> None:
    run = ScenarioRun("plans", tmp_path / "state", np.random.default_rng(0))
    state = StateDir(run.state_dir, lock=False)
    for store, mission_type in crash_safety.PLAN_TYPES.items():
        run.disk[store] = {0: state.load_plans()[mission_type]}
        run.records[store] = StoreRecord(history=[0])
    (run.state_dir / "params.json").write_text('{"WP_RADIUS": 2.5}\n')
    run.records["params"] = StoreRecord(history=[{"WP_RADIUS": 2.5}])
    intact = TrialResult(scenario="plans")
    run._check_files(intact)
    assert set(intact.verdicts.values()) == {"old"}

    (run.state_dir / "mission.waypoints").write_text("QGC WPL 110\n0\t1\t0\t16\t0\t0")
    (run.state_dir / "params.json").write_text('{"WP_RADIUS": 2.')
    torn = TrialResult(scenario="plans")
    run._check_files(torn)
    assert torn.verdicts == {"mission": "torn", "fence": "old", "rally": "old", "params": "torn"}
    assert any("mission file" in note for note in torn.notes)


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("mavlogdump.py") is None, reason="pymavlink tools not on PATH")
def test_a_tlog_with_garbage_is_not_readable_and_one_cut_at_its_end_is(tmp_path: Path) -> None:
    from mavlink_bridge.wire.codec import Codec
    from mavlink_bridge.wire.messages import Statustext

    codec = Codec(1, 1)
    path = tmp_path / "run.tlog"
    writer = TlogWriter(path)
    t0_us = 1_700_000_000_000_000
    for i in range(5):
        writer.write(t0_us + i * 100_000, codec.encode(Statustext(severity=6, text=f"t{i}")))
    writer.close()
    whole = path.read_bytes()
    run = ScenarioRun("plans", tmp_path / "state", np.random.default_rng(0))

    path.write_bytes(whole[:-7])  # the last record cut short: tolerated
    cut = TrialResult(scenario="plans")
    run._check_tlog(cut, path, ready_at=t0_us / 1e6, killed_at=t0_us / 1e6 + 1.0)
    assert cut.tlog_readable and cut.tlog_torn_tail
    assert math.isclose(cut.tlog_lag_s, 0.7, abs_tol=1e-6)  # from record 3 (0.3 s) to 1 s

    corrupt = bytearray(whole)
    corrupt[8 + 12] ^= 0xFF  # a payload byte of the first frame: its checksum fails
    path.write_bytes(bytes(corrupt))
    bad = TrialResult(scenario="plans")
    run._check_tlog(bad, path, ready_at=t0_us / 1e6, killed_at=t0_us / 1e6 + 1.0)
    assert not bad.tlog_readable and "1 bad" in bad.notes[0]


def test_the_report_has_one_row_per_scenario_with_the_counts() -> None:
    cases: list[tuple[Verdict, bool]] = [("old", True), ("new", False), ("torn", False)]
    rows = [
        TrialResult(
            scenario="params",
            verdicts={"mission": "old", "fence": "old", "rally": "old", "params": verdict},
            ack_lost={"params": lost},
            tlog_readable=True,
            tlog_lag_s=0.1,
            restart_ok=True,
            writes=10,
        )
        for verdict, lost in cases
    ]
    head, line = crash_safety.report(rows)
    assert head.split()[:3] == ["scenario", "trials", "writes"]
    fields = line.split()
    assert fields[:3] == ["params", "3", "30"]
    assert fields[3:7] == ["3/0/0", "3/0/0", "3/0/0", "1/1/1"]
    assert fields[7:9] == ["1", "3/3"]


# ---------------------------------------------------------------------------------------
# The trials


@pytest.mark.slow
def test_kill_9_at_random_instants_never_tears_a_store_and_the_vehicle_restarts(
    tmp_path: Path,
) -> None:
    scenarios = crash_safety.SCENARIOS
    results = crash_safety.run(
        TRIALS_PER_SCENARIO * len(scenarios), seed=7, scenarios=scenarios, workdir=tmp_path
    )
    table = "\n".join(crash_safety.report(results))
    notes = "\n".join(f"{r.scenario}: {r.notes}" for r in results if r.notes)
    why = f"\n{table}\n{notes}"
    assert [r.scenario for r in results] == [s for s in scenarios for _ in range(3)], why
    for result in results:
        assert set(result.verdicts) == set(crash_safety.STORES), why
        assert "torn" not in result.verdicts.values(), why
        assert result.restart_ok and result.tlog_readable, why
        assert 0 <= result.tlog_lag_s < 5.0, why  # the tlog reaches (about) the kill
        if result.scenario != "driving":
            assert result.writes > 0, why
        else:  # driving writes nothing: every store is as it was
            assert set(result.verdicts.values()) == {"old"}, why
    # The kills landed during the writes: some stores ended new, some old.
    written = [r.verdicts[s] for r in results for s in crash_safety.STORES if r.scenario == "plans"]
    assert "new" in written, why
