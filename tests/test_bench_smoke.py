"""Smoke tests of the MAVLink benchmarks: each core function on a tiny size, numbers sane.

The benchmarks themselves are not tests (they never assert a time); these only check
that each one runs end to end against real child processes (``rover sitl`` and the
reference responder), measures something positive and finite, and that its report
prints. The reference responder's protocol is also checked in process, as a golden
message sequence, since the mission ratios are only as good as the reference.
Bounded by the helpers' own timeouts; no sleeps.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from bench import loop_jitter, mission_transfer, param_download
from bench.mavlink_common import ReferenceVehicle, median, ratio


def finite_positive(values: list[float]) -> bool:
    return bool(values) and all(math.isfinite(v) and v > 0 for v in values)


# ---------------------------------------------------------------------------------------
# Pure pieces


def test_items_have_one_current_home_and_distinct_waypoints() -> None:
    items = mission_transfer.make_items(5)
    assert [i.seq for i in items] == [0, 1, 2, 3, 4]
    assert [i.current for i in items] == [1, 0, 0, 0, 0]
    assert len({(i.x, i.y) for i in items[1:]}) == 4
    assert mission_transfer.make_items(0) == []


def test_check_download_ignores_home_and_catches_a_changed_item() -> None:
    sent = mission_transfer.make_items(4)
    other_home = [replace(sent[0], x=0, y=0), *sent[1:]]
    mission_transfer.check_download(sent, other_home)
    moved = [*sent[:2], replace(sent[2], x=sent[2].x + 1), sent[3]]
    with pytest.raises(mission_transfer.TransferError):
        mission_transfer.check_download(sent, moved)
    with pytest.raises(mission_transfer.TransferError):
        mission_transfer.check_download(sent, sent[:3])


def test_median_and_ratio_of_nothing_are_nan() -> None:
    assert math.isnan(median([]))
    assert math.isnan(ratio(1.0, 0.0))
    assert ratio(3.0, 2.0) == 1.5


class _Wire:
    """The reference's output, decoded as a ground station would."""

    def __init__(self) -> None:
        self.parser = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.out: list[Any] = []

    def write(self, data: bytes) -> None:
        self.out.extend(self.parser.parse_buffer(data) or ())

    def take(self) -> list[tuple[str, dict[str, Any]]]:
        got = [(m.get_type(), m.to_dict()) for m in self.out]
        self.out = []
        return got


def _gcs_bytes(build: Any) -> bytes:
    gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    data: bytes = build(gcs).pack(gcs)
    return data


def test_reference_responder_golden_upload_download_and_version() -> None:
    wire = _Wire()
    ref = ReferenceVehicle(wire, params=2)
    ref.data_in(_gcs_bytes(lambda g: g.mission_count_encode(1, 1, 2, 0)))
    assert wire.take() == [
        (
            "MISSION_REQUEST_INT",
            {
                "mavpackettype": "MISSION_REQUEST_INT",
                "target_system": 255,
                "target_component": 190,
                "seq": 0,
                "mission_type": 0,
            },
        ),
    ]
    item = [16, 0, 1, 0.0, 2.0, 0.0, 0.0, 409558500, -768845000, 0.0, 0]
    ref.data_in(_gcs_bytes(lambda g: g.mission_item_int_encode(1, 1, 1, 6, *item)))
    assert [(t, m["seq"]) for t, m in wire.take()] == [("MISSION_REQUEST_INT", 0)]
    ref.data_in(_gcs_bytes(lambda g: g.mission_item_int_encode(1, 1, 0, 6, *item)))
    assert [(t, m["seq"]) for t, m in wire.take()] == [("MISSION_REQUEST_INT", 1)]
    ref.data_in(_gcs_bytes(lambda g: g.mission_item_int_encode(1, 1, 1, 6, *item)))
    assert [(t, m["type"]) for t, m in wire.take()] == [("MISSION_ACK", 0)]

    ref.data_in(_gcs_bytes(lambda g: g.mission_request_list_encode(1, 1, 0)))
    assert [(t, m["count"]) for t, m in wire.take()] == [("MISSION_COUNT", 2)]
    ref.data_in(_gcs_bytes(lambda g: g.mission_request_int_encode(1, 1, 1, 0)))
    [(kind, got)] = wire.take()
    assert (kind, got["seq"], got["x"], got["y"]) == ("MISSION_ITEM_INT", 1, 409558500, -768845000)
    ref.data_in(_gcs_bytes(lambda g: g.mission_request_int_encode(1, 1, 2, 0)))
    assert [(t, m["type"]) for t, m in wire.take()] == [("MISSION_ACK", 1)]

    ref.data_in(_gcs_bytes(lambda g: g.command_long_encode(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0)))
    [(ack, a), (version, v)] = wire.take()
    assert (ack, a["command"], a["result"], a["target_system"]) == ("COMMAND_ACK", 512, 0, 255)
    assert version == "AUTOPILOT_VERSION" and v["capabilities"] & 4  # MISSION_INT
    ref.data_in(_gcs_bytes(lambda g: g.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)))
    assert [(t, m["result"]) for t, m in wire.take()] == [("COMMAND_ACK", 3)]

    ref.data_in(_gcs_bytes(lambda g: g.param_request_list_encode(1, 1)))
    values = [(m["param_index"], m["param_count"]) for _, m in wire.take()]
    assert values == [(0, 2), (1, 2)]
    # Addressed to another system: ignored.
    ref.data_in(_gcs_bytes(lambda g: g.param_request_list_encode(7, 1)))
    assert wire.take() == []
    ref.data_in(b"\xfd\x09garbage")
    assert wire.take() == []


# ---------------------------------------------------------------------------------------
# The benchmarks end to end, tiny


@pytest.mark.slow
def test_mission_transfer_runs_on_five_items() -> None:
    pytest.importorskip("mavsdk")
    timings = mission_transfer.run(items=5, repeat=1)
    assert [(t.client, t.target) for t in timings] == [
        ("pymavlink", "vehicle"),
        ("pymavlink", "reference"),
        ("mavsdk", "vehicle"),
        ("mavsdk", "reference"),
    ]
    for t in timings:
        assert finite_positive(t.upload_s) and len(t.upload_s) == 1, t
        assert finite_positive(t.download_s) and len(t.download_s) == 1, t
    lines = mission_transfer.report(timings, repeat=1)
    assert sum(" upload " in line or " download " in line for line in lines) >= 4


@pytest.mark.slow
def test_param_download_runs_once() -> None:
    pytest.importorskip("mavsdk")
    timings = param_download.run(repeat=1)
    assert [t.error for t in timings] == ["", "", "", ""]
    vehicle_count = timings[0].count
    assert vehicle_count > 0
    for t in timings:
        assert t.count == vehicle_count, t  # the reference serves as many as the vehicle
        assert finite_positive(t.seconds), t
    assert any("vehicle / reference" in line for line in param_download.report(timings, 1))


@pytest.mark.slow
def test_loop_jitter_runs_briefly_with_three_ground_stations() -> None:
    base, loaded = loop_jitter.run(seconds=2.5, gcs_count=3)
    for r in (base, loaded):
        assert r.stats["cycles"] > 100
        assert 40.0 < r.rate_hz < 60.0
        assert math.isfinite(r.p99_ms) and r.p99_ms >= 0
    assert base.gcs == [] and base.stats["frames_out"] == 0
    assert [g.name for g in loaded.gcs] == ["gcs1 udp", "gcs2 udp", "gcs3 tcp"]
    for g in loaded.gcs:
        assert g.rate_hz("ATTITUDE") > 5.0, g  # asked for 10 Hz
        assert g.total_hz() > 50.0, g
    assert len(loop_jitter.report([base, loaded], 2.5)) > 10
