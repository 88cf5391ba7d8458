"""Run sessions against both peers, compare the observations, and say what differs.

Theory of operation
-------------------
:func:`run_peer` starts one peer and runs the chosen sessions against it in order, each
on a fresh :class:`~bench.conformance.client.Station`; a session that cannot go on (no
vehicle, the link lost, an exception in the script) yields an ``error`` observation
instead of stopping the run. :func:`compare` lines the two peers' observations of one
session up step by step; a step that differs is *deliberate* when a row of the
"Deliberate differences from ArduPilot" table in docs/mavlink.md has a key (a glob over
``session.step``) that matches it.
"""

from __future__ import annotations

import fnmatch
import re
import threading
import traceback
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bench.conformance import peers
from bench.conformance.client import SessionError, Station
from bench.conformance.peers import REPO, Peer
from bench.conformance.real_clients import CLIENT_SESSIONS
from bench.conformance.sessions import SESSIONS

DOC = REPO / "docs" / "mavlink.md"
#: ArduPilot's instance number (TCP 5760 + 10·I); the conformance tests use 54.
ARDUPILOT_INSTANCE = 51
TABLE_TITLE = "Deliberate differences from ArduPilot"


@dataclass(slots=True)
class SessionRun:
    """One session against one peer: its observations and full transcript."""

    name: str
    observations: dict[str, str] = field(default_factory=dict)
    transcript: list[dict[str, Any]] = field(default_factory=list)


@dataclass(frozen=True, slots=True, kw_only=True)
class Difference:
    step: str
    ardupilot: str | None
    rover: str | None
    deliberate: str  # the matching row's key, or ""

    def describe(self) -> str:
        ardupilot = self.ardupilot if self.ardupilot is not None else "(absent)"
        rover = self.rover if self.rover is not None else "(absent)"
        return f"{self.step}: ArduPilot {ardupilot} / rover {rover}"


@dataclass(frozen=True, slots=True, kw_only=True)
class Verdict:
    session: str
    differences: tuple[Difference, ...]

    @property
    def same(self) -> bool:
        return not self.differences

    @property
    def deliberate(self) -> bool:
        return (
            bool(self.differences)
            and not self.error
            and all(d.deliberate for d in self.differences)
        )

    @property
    def error(self) -> bool:
        return any(d.step.startswith("error") for d in self.differences)

    @property
    def status(self) -> str:
        if self.error:
            return "error"
        if self.same:
            return "same"
        return "deliberate" if self.deliberate else "differs"


Session = Callable[[Station], None]
#: A session that runs a real client of its own (MAVProxy, MAVSDK) on the peer's URL.
ClientSession = Callable[[str], dict[str, str]]


def run_client_session(peer: Peer, name: str, session: ClientSession) -> SessionRun:
    run = SessionRun(name)
    try:
        run.observations.update(session(peer.url))
    except Exception as error:  # reported in the table, not a crash
        run.observations["error"] = "".join(traceback.format_exception_only(error)).strip()
    return run


#: Every session by name, in the order a run takes them.
ORDER: tuple[str, ...] = (*SESSIONS, *CLIENT_SESSIONS)


def run_session(peer: Peer, name: str) -> SessionRun:
    """Session ``name`` against ``peer`` (a ValueError names the sessions if unknown)."""
    if name in CLIENT_SESSIONS:
        return run_client_session(peer, name, CLIENT_SESSIONS[name])
    if name not in SESSIONS:
        raise ValueError(f"no session {name!r}; sessions: {', '.join(ORDER)}")
    session = SESSIONS[name]
    run = SessionRun(name)
    station = None
    try:
        station = Station(peer.url, peer.speedup)
        session(station)
    except SessionError as error:
        if station is not None:
            station.observe("error", str(error))
        else:
            run.observations["error"] = str(error)
    except Exception as error:  # a script fault is reported in the table, not a crash
        detail = "".join(traceback.format_exception_only(error)).strip()
        if station is not None:
            station.observe("error", detail)
        else:
            run.observations["error"] = detail
    finally:
        if station is not None:
            run.observations.update(station.observations)
            run.transcript = station.transcript
            station.close()
    return run


def run_peer(peer: Peer, names: Iterable[str]) -> dict[str, SessionRun]:
    return {name: run_session(peer, name) for name in names}


def deliberate_keys(doc: Path = DOC) -> dict[str, str]:
    """key → reason, from the table under the heading naming deliberate differences."""
    if not doc.exists():
        return {}
    keys: dict[str, str] = {}
    in_section = False
    for line in doc.read_text(encoding="utf-8").splitlines():
        if line.startswith("#"):
            in_section = TABLE_TITLE.lower() in line.lower()
            continue
        if not in_section or not line.startswith("|"):
            continue
        cells = [cell.strip() for cell in line.strip().strip("|").split("|")]
        if len(cells) < 2 or set(cells[0]) <= {"-", ":", " "} or cells[0].lower() == "key":
            continue
        key = cells[0].strip("`")
        keys[key] = re.sub(r"\s+", " ", cells[-1])
    return keys


def matching_key(session: str, step: str, keys: dict[str, str]) -> str:
    target = f"{session}.{step}"
    base = re.sub(r"#\d+$", "", target)
    for key in keys:
        if fnmatch.fnmatchcase(target, key) or fnmatch.fnmatchcase(base, key):
            return key
    return ""


def compare(
    session: str, ardupilot: SessionRun, rover: SessionRun, keys: dict[str, str]
) -> Verdict:
    steps = list(ardupilot.observations)
    steps += [s for s in rover.observations if s not in ardupilot.observations]
    differences = []
    for step in steps:
        a, r = ardupilot.observations.get(step), rover.observations.get(step)
        if a != r or step.startswith("error"):
            differences.append(
                Difference(
                    step=step, ardupilot=a, rover=r, deliberate=matching_key(session, step, keys)
                )
            )
    return Verdict(session=session, differences=tuple(differences))


def run_both(
    sessions: list[str],
    speedup: float,
    parallel: bool = True,
    instance: int = ARDUPILOT_INSTANCE,
) -> dict[str, dict[str, SessionRun]]:
    """Every session against each peer (both at once unless ``parallel`` is false)."""
    results: dict[str, dict[str, SessionRun]] = {}
    failures: dict[str, BaseException] = {}

    def ardupilot() -> None:
        try:
            with peers.ardupilot(speedup, instance) as peer:
                results["ardupilot"] = run_peer(peer, sessions)
        except BaseException as error:
            failures["ardupilot"] = error

    def rover() -> None:
        try:
            with peers.rover(speedup) as peer:
                results["rover"] = run_peer(peer, sessions)
        except BaseException as error:
            failures["rover"] = error

    if parallel:
        threads = [threading.Thread(target=ardupilot), threading.Thread(target=rover)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
    else:
        ardupilot()
        rover()
    for name, error in failures.items():
        raise RuntimeError(f"{name}: {error}") from error
    return results


def verdicts_of_two_runs(
    sessions: list[str], speedup: float, instance: int = ARDUPILOT_INSTANCE
) -> tuple[dict[str, list[Verdict]], dict[str, dict[str, SessionRun]]]:
    """Each session's verdict from :func:`run_both`, and from a second run on fresh peers
    when any session differed the first time: ArduPilot's SITL on a loaded machine now
    and then answers a step late (a stale reply read as the answer, a stalled stream).
    A session is as ArduPilot's if either run says so; the sessions build on each other,
    so the second run is of them all. A difference of behaviour shows in both. Also
    returns the first run's results."""
    keys = deliberate_keys()
    found: dict[str, list[Verdict]] = {name: [] for name in sessions}
    first: dict[str, dict[str, SessionRun]] = {}
    for _ in range(2):
        results = run_both(sessions, speedup, parallel=True, instance=instance)
        first = first or results
        for name in sessions:
            found[name].append(
                compare(name, results["ardupilot"][name], results["rover"][name], keys)
            )
        if all(v[-1].same or v[-1].deliberate for v in found.values()):
            break
    return found, first


def as_ardupilots(verdicts: list[Verdict]) -> bool:
    return any(v.same or v.deliberate for v in verdicts)


def table(verdicts: list[Verdict]) -> str:
    """One row per session; under a differing one, one line per difference."""
    width = max([len(v.session) for v in verdicts] + [7])
    lines = [f"{'session':<{width}}  result", f"{'-' * width}  ----------"]
    for verdict in verdicts:
        lines.append(f"{verdict.session:<{width}}  {verdict.status}")
        for difference in verdict.differences:
            mark = f"deliberate ({difference.deliberate})" if difference.deliberate else "differs"
            lines.append(f"{'':<{width}}    - {mark}: {difference.describe()}")
    return "\n".join(lines)
