"""Every message the vehicle sends, as it sent them: a seeded lockstep session's golden file.

A ground station on its default streams (plus a rate change, a SET_MESSAGE_INTERVAL, a
REQUEST_MESSAGE, arming, AUTO, DO_SET_HOME and a mission set-current, so every way out
of the telemetry service is taken) runs for 60 s of simulated time against
``square_ideal`` and, with its sonar ring, ``clutter_square``. Each message received is
recorded with the simulated time it arrived at and every field; the golden file holds,
per message type, the count, a SHA-256 over that type's (time, fields) sequence and its
first decoded copies, and one SHA-256 over the whole byte stream in order. So a change
made for speed (when the telemetry snapshot is built, how health is computed) must give
the same messages with the same values at the same times, in the same order.

Regenerate (only when a change of the messages is meant): ``python -m
tests.test_telemetry_golden``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path
from typing import Any
from unittest.mock import patch

import pytest

from mavlink_bridge.wire.messages import (
    CommandAck,
    CommandLong,
    Heartbeat,
    Message,
    RequestDataStream,
)
from sitl.mavlink_sitl import LockstepSitl
from sitl.scenario import load_scenario
from sitl.scenarios import bundled

pytestmark = pytest.mark.slow

GOLDEN = Path(__file__).parent / "data" / "golden"
SCENARIOS = ("square_ideal", "clutter_square")
DURATION_S = 60.0
SAMPLES_PER_TYPE = 2
FIXED_HASH = "0123abcd"

GCS_HEARTBEAT = Heartbeat(
    type=6, autopilot=8, base_mode=0, custom_mode=0, system_status=4, mavlink_version=3
)


def command(cmd: int, *params: float) -> CommandLong:
    p = (*params, *([0.0] * (7 - len(params))))
    return CommandLong(
        target_system=1,
        target_component=1,
        command=cmd,
        confirmation=0,
        param1=p[0],
        param2=p[1],
        param3=p[2],
        param4=p[3],
        param5=p[4],
        param6=p[5],
        param7=p[6],
    )


#: What the ground station sends, by control cycle (50 Hz).
SCRIPT: dict[int, tuple[Message, ...]] = {
    25: (
        RequestDataStream(
            target_system=1, target_component=1, req_stream_id=2, req_message_rate=2, start_stop=1
        ),
    ),
    75: (command(511, 24.0, 300_000.0),),  # GPS_RAW_INT every 0.3 s
    150: (command(512, 242.0), command(512, 148.0)),  # HOME_POSITION, AUTOPILOT_VERSION
    300: (command(400, 1.0),),  # arm
    310: (command(300),),  # AUTO: the mission
    2000: (command(179, 1.0),),  # home here
    2250: (command(224, 2.0),),  # mission current 2
    2500: (
        RequestDataStream(
            target_system=1, target_component=1, req_stream_id=12, req_message_rate=0, start_stop=0
        ),
    ),
}


def fields(message: Message) -> dict[str, Any]:
    return {f.name: getattr(message, f.name) for f in dataclasses.fields(message)}


def session(name: str) -> dict[str, Any]:
    """The golden record of one scenario's session (see the module doc)."""
    # The code's own git hash (AUTOPILOT_VERSION, the banner) changes with every commit.
    with patch("sitl.mavlink_sitl.source_hash", return_value=FIXED_HASH):
        sitl = LockstepSitl(load_scenario(bundled()[name]))
    qgc = sitl.connect("qgc")
    stream = hashlib.sha256()
    per_type: dict[str, Any] = {}
    acks: list[tuple[int, int]] = []
    cycles = round(DURATION_S * 50)
    for cycle in range(cycles):
        if cycle % 50 == 0:
            qgc.send(GCS_HEARTBEAT)
        for message in SCRIPT.get(cycle, ()):
            qgc.send(message)
        sitl.step(0.02)
        for frame in qgc.take():
            stream.update(frame.raw)
            message = frame.message
            if isinstance(message, CommandAck):
                acks.append((message.command, message.result))
            record = per_type.setdefault(
                message.NAME, {"count": 0, "sha256": hashlib.sha256(), "samples": []}
            )
            values = fields(message)
            line = json.dumps([round(sitl.now, 6), values], sort_keys=True)
            record["count"] += 1
            record["sha256"].update(line.encode())
            if len(record["samples"]) < SAMPLES_PER_TYPE:
                record["samples"].append(json.loads(line))
    sitl.close()
    return {
        "stream_sha256": stream.hexdigest(),
        "acks": [list(a) for a in acks],
        "types": {
            kind: {"count": r["count"], "sha256": r["sha256"].hexdigest(), "samples": r["samples"]}
            for kind, r in sorted(per_type.items())
        },
    }


def golden_path(name: str) -> Path:
    return GOLDEN / f"telemetry_{name}.json"


@pytest.mark.parametrize("name", SCENARIOS)
def test_every_outgoing_message_is_as_the_golden_file_says(name: str) -> None:
    golden = json.loads(golden_path(name).read_text())
    got = json.loads(json.dumps(session(name)))
    # The script did what it says: every command accepted, the mission flown.
    assert [a[1] for a in golden["acks"]] == [0] * len(golden["acks"])
    assert "MISSION_ITEM_REACHED" in golden["types"]
    assert got["acks"] == golden["acks"]
    assert {k: v["count"] for k, v in got["types"].items()} == {
        k: v["count"] for k, v in golden["types"].items()
    }
    for kind, record in golden["types"].items():
        assert got["types"][kind]["samples"] == record["samples"], kind
        assert got["types"][kind]["sha256"] == record["sha256"], kind
    assert got["stream_sha256"] == golden["stream_sha256"]


if __name__ == "__main__":
    GOLDEN.mkdir(parents=True, exist_ok=True)
    for scenario_name in SCENARIOS:
        golden_path(scenario_name).write_text(
            json.dumps(session(scenario_name), indent=1, sort_keys=True) + "\n"
        )
