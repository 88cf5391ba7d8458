"""A short fuzz run of every way in (``bench/fuzz.py``; the long run is a documented command)."""

from __future__ import annotations

import random

import pytest

from bench.fuzz import TARGETS, _recrc, gcs_corpus, mutate, report, run
from mavlink_bridge.wire.codec import Codec


def test_a_frame_with_a_random_payload_gets_a_valid_checksum_again() -> None:
    rng = random.Random(3)
    frame = bytearray(gcs_corpus()[3])
    for i in range(10, 10 + frame[1]):
        frame[i] = rng.randrange(256)
    assert Codec(1, 1).parse(bytes(frame)) == []  # the old checksum no longer fits
    assert len(Codec(1, 1).parse(_recrc(frame))) == 1


def test_mutations_change_their_input_and_stay_bounded() -> None:
    rng = random.Random(5)
    corpus = gcs_corpus()
    outputs = [mutate(rng.choice(corpus), rng, corpus, True) for _ in range(500)]
    assert sum(o not in corpus for o in outputs) > 450
    assert max(len(o) for o in outputs) < 4 * max(len(c) for c in corpus) + 64


@pytest.mark.slow
def test_every_target_survives_a_short_run_and_counts_what_it_refused() -> None:
    results = run(12_000, seed=11, targets=list(TARGETS))
    assert [r.name for r in results] == list(TARGETS)
    for r in results:
        assert r.defects == [], "\n".join(report(results))
        assert r.inputs > 0
    by_name = {r.name: r for r in results}
    # Damaged frames are counted, and enough of them are valid to reach the handlers.
    assert by_name["gcs"].counted["bad_crc"] > 0 and by_name["gcs"].counted["frames"] > 500
    assert by_name["board"].counted["bad"] > 0 and by_name["board"].counted["frames"] > 500
    assert by_name["mission"].refused > 0 and by_name["scenario"].refused > 0
    assert by_name["params"].refused > 0
