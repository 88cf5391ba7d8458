"""The differential conformance suite: each session the same as ArduPilot, or deliberately not.

Where ArduPilot Rover's SITL binary is present, the module runs every session of
``bench.conformance`` once against it and once against ``rover sitl`` (both at once, at
10x), then asserts per session that the two showed a ground station the same thing, or
differ only in steps docs/mavlink.md's "Deliberate differences from ArduPilot" table
lists; a session that differs is judged again on a second run of them all
(``engine.verdicts_of_two_runs``). A failing session prints each difference: the step,
what ArduPilot showed and what the vehicle showed. Without the binary the module is
skipped with the reason.

The engine's own logic (normalisation, the deliberate-differences table, comparison)
is tested without any peer.
"""

from __future__ import annotations

import re
import types
from collections.abc import Iterator
from pathlib import Path

import pytest

from bench.conformance import engine, normalise, peers, sessions
from bench.conformance.client import mavlink

SPEEDUP = 10.0
#: ArduPilot's instance here (TCP 6300); the bench's own run uses 51.
INSTANCE = 54


@pytest.fixture(scope="module")
def verdicts() -> Iterator[dict[str, list[engine.Verdict]]]:
    if peers.ardupilot_binary() is None:
        pytest.skip(f"no ArduPilot Rover SITL binary at {peers.ardupilot_path()}")
    yield engine.verdicts_of_two_runs(list(engine.ORDER), SPEEDUP, instance=INSTANCE)[0]


@pytest.mark.slow
@pytest.mark.parametrize("session", engine.ORDER)
def test_session_is_as_ardupilots(session: str, verdicts: dict[str, list[engine.Verdict]]) -> None:
    if not engine.as_ardupilots(verdicts[session]):
        pytest.fail(engine.table(verdicts[session]), pytrace=False)


# -- the engine, without peers -------------------------------------------------------------


def _run(name: str, **observations: str) -> engine.SessionRun:
    return engine.SessionRun(name, observations=dict(observations))


def test_a_difference_is_deliberate_only_when_a_key_matches_it() -> None:
    keys = {"s.read.*.index": "why"}
    same = engine.compare("s", _run("s", a="x"), _run("s", a="x"), keys)
    assert same.status == "same"
    listed = engine.compare("s", _run("s", **{"read.A.index": "-1"}), _run("s"), keys)
    assert listed.status == "deliberate"
    assert listed.differences[0].deliberate == "s.read.*.index"
    other = engine.compare("s", _run("s", a="x"), _run("s", a="y"), keys)
    assert other.status == "differs"
    assert "a: ArduPilot x / rover y" in engine.table([other])


def test_a_session_that_could_not_go_on_is_an_error_even_if_both_failed_alike() -> None:
    verdict = engine.compare("s", _run("s", error="boom"), _run("s", error="boom"), {})
    assert verdict.status == "error"
    assert not verdict.deliberate


def test_repeated_steps_match_the_key_of_their_first(tmp_path: Path) -> None:
    doc = tmp_path / "mavlink.md"
    doc.write_text(
        "# Title\n\n## Deliberate differences from ArduPilot\n\n"
        "| key | what differs | why |\n|---|---|---|\n"
        "| `s.step` | something | a reason |\n\n## Next\n\n| `other` | x | y |\n",
        encoding="utf-8",
    )
    keys = engine.deliberate_keys(doc)
    assert keys == {"s.step": "a reason"}
    assert engine.matching_key("s", "step#3", keys) == "s.step"
    assert engine.matching_key("s", "steps", keys) == ""


def test_the_docs_table_is_read() -> None:
    keys = engine.deliberate_keys()
    assert "params.*.index" in keys and all(keys.values())


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("Reached waypoint #2 dist 1m", "INFO: Reached waypoint #2 dist Nm"),
        ("Mission: 1 WP", "INFO: Mission: 1 WP"),
        ("Battery 12.6V 50%", "INFO: Battery NV N%"),
        ("EKF3 IMU0 is using GPS", "INFO: EKF3 IMU0 is using GPS"),
    ],
)
def test_statustext_measurements_are_abstracted_but_item_numbers_kept(
    text: str, expected: str
) -> None:
    assert normalise.text(types.SimpleNamespace(severity=6, text=text)) == expected


@pytest.mark.parametrize(
    ("count", "duration", "expected"),
    [
        (0, 6.0, "none"),
        (6, 6.0, "~1 Hz"),
        (23, 6.0, "~4 Hz"),
        (61, 6.0, "~10 Hz"),
        (1, 6.0, "rare"),
    ],
)
def test_rates_are_classes(count: int, duration: float, expected: str) -> None:
    assert normalise.rate_class(count, duration) == expected


def test_a_rate_comes_from_the_intervals_not_from_where_the_window_falls() -> None:
    # Five copies of a 1 Hz stream in a 6 s window: "~1 Hz", not 5/6 or 4/6 of it.
    assert normalise.interval_rate_class([0.9, 1.9, 2.9, 3.9, 4.9], 6.0) == "~1 Hz"
    assert normalise.interval_rate_class([0.5 * i for i in range(12)], 6.0) == "~2 Hz"
    assert normalise.interval_rate_class([], 6.0) == "none"


def test_latency_classes() -> None:
    assert [normalise.latency(t) for t in (0.05, 1.0, 3.0)] == ["immediate", "within 1 s", "late"]


def test_the_commands_session_sends_every_command_the_docs_list() -> None:
    """Each MAV_CMD the docs name in "What it answers" is one the session sends."""
    doc = engine.DOC.read_text(encoding="utf-8")
    answers = doc[doc.index("## What it answers") :]
    answers = answers[: answers.index("\n## ", 1)]
    names = set(re.findall(r"\b[A-Z][A-Z_]{3,}\b", answers))
    listed = {
        cmd
        for cmd, entry in mavlink.enums["MAV_CMD"].items()
        if {entry.name, entry.name[8:], entry.name.removeprefix("MAV_CMD_NAV_")} & names
    }
    if "arm/disarm" in answers:
        listed.add(400)  # MAV_CMD_COMPONENT_ARM_DISARM
    assert {400, 176, 300, 20, 192, 178, 179, 224, 512, 520, 410, 511, 245, 246} <= listed
    sent = {cmd for _, cmd, _ in sessions.COMMANDS} | {192, 179}  # 192, 179 also as INT
    assert listed <= sent, f"not sent by the commands session: {sorted(listed - sent)}"


def test_an_unknown_session_is_refused_with_the_names() -> None:
    peer = peers.Peer(name="x", url="tcp:127.0.0.1:1", port=1, speedup=1.0, output=[])
    with pytest.raises(ValueError, match="sessions: streams"):
        engine.run_session(peer, "no_such_session")


def test_a_difference_counts_only_when_a_second_run_on_fresh_peers_shows_it_too(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    runs: list[dict[str, str]] = [{"a": "x", "b": "y"}, {"a": "x", "b": "x"}]
    calls: list[list[str]] = []

    def run_both(
        sessions: list[str], speedup: float, parallel: bool, instance: int
    ) -> dict[str, dict[str, engine.SessionRun]]:
        calls.append(sessions)
        rover = runs[min(len(calls), len(runs)) - 1]
        return {
            "ardupilot": {name: _run(name, step="x") for name in sessions},
            "rover": {name: _run(name, step=rover[name]) for name in sessions},
        }

    monkeypatch.setattr(engine, "run_both", run_both)
    verdicts, first = engine.verdicts_of_two_runs(["a", "b"], 10.0)
    assert calls == [["a", "b"], ["a", "b"]]  # b differed: every session again
    assert [v.status for v in verdicts["b"]] == ["differs", "same"]
    assert engine.as_ardupilots(verdicts["b"]) and engine.as_ardupilots(verdicts["a"])
    assert first["rover"]["b"].observations == {"step": "y"}

    runs[1] = runs[0]  # the difference shows again: it counts
    calls.clear()
    verdicts, _ = engine.verdicts_of_two_runs(["a", "b"], 10.0)
    assert len(calls) == 2 and not engine.as_ardupilots(verdicts["b"])

    runs[0] = {"a": "x", "b": "x"}  # nothing differs: one run
    calls.clear()
    engine.verdicts_of_two_runs(["a", "b"], 10.0)
    assert len(calls) == 1
