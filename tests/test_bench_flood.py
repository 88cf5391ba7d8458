"""The flood bench's pieces: what the hostile client sends, and the report."""

from __future__ import annotations

from bench.flood import FloodRun, hostile_frames, report
from mavlink_bridge.wire.codec import Codec


def test_the_flood_mixes_valid_requests_with_junk() -> None:
    frames = hostile_frames()
    parsed = Codec(1, 1).parse(b"".join(frames))
    kinds = {type(f.message).__name__ for f in parsed}
    assert {"Heartbeat", "ParamRequestList", "CommandLong", "MissionRequestList"} <= kinds
    assert all(f.src_system == 66 for f in parsed)
    assert len(frames) > len(parsed)  # junk and an undefined message are in the mix


def test_the_report_flags_a_slow_loop_and_a_late_ack() -> None:
    good = FloodRun(label="ok", stats={"rate_hz": 49.9, "lateness_p99_ms": 2.0,
                                       "frames_in": 100}, latencies_s=[0.01, 0.02],
                    rss_mb=[100.0, 100.5], seconds=1.0)  # fmt: skip
    bad = FloodRun(label="bad", stats={"rate_hz": 45.0, "lateness_p99_ms": 30.0},
                   latencies_s=[0.01, 0.25], unanswered=1, rss_mb=[100.0], seconds=1.0)  # fmt: skip
    lines = report([good, bad])
    assert " ok " in lines[1] and "LOW" not in lines[1] and "MISS" not in lines[1]
    assert "LOW" in lines[2] and "MISS" in lines[2]
