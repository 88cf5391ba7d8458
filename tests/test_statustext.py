"""Tests of mavlink_bridge.services.statustext: ASCII safety, chunking, the id counter, the wire.

The expected chunks are written out by hand; the round trip goes through the codec's
encoder and parser, and the reassembly follows MAVLink 2's rule (join the chunks of
one id in chunk_seq order; a chunk shorter than 50 characters is the last).
"""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from mavlink_bridge.services.statustext import (
    CHUNK_CHARS,
    MAX_TEXT_CHARS,
    StatusTextSender,
    ascii_safe,
    statustext_messages,
)
from mavlink_bridge.wire.codec import Codec
from mavlink_bridge.wire.messages import Statustext

WARNING = 4
A50 = "a" * 50
B50 = "b" * 50


def test_limits() -> None:
    assert (CHUNK_CHARS, MAX_TEXT_CHARS) == (50, 200)


def test_short_text_is_one_message_with_id_zero() -> None:
    assert statustext_messages(WARNING, "PreArm: GPS not healthy", 7) == [
        Statustext(severity=WARNING, text="PreArm: GPS not healthy", id=0, chunk_seq=0)
    ]
    assert statustext_messages(2, "", 7) == [Statustext(severity=2, text="", id=0, chunk_seq=0)]


def test_exactly_fifty_characters_is_one_message() -> None:
    assert statustext_messages(6, A50, 9) == [Statustext(severity=6, text=A50, id=0, chunk_seq=0)]


def test_fifty_one_characters_are_two_chunks_sharing_the_id() -> None:
    assert statustext_messages(6, A50 + "z", 9) == [
        Statustext(severity=6, text=A50, id=9, chunk_seq=0),
        Statustext(severity=6, text="z", id=9, chunk_seq=1),
    ]


def test_exact_multiple_of_fifty_ends_with_a_full_chunk_and_nothing_after() -> None:
    assert statustext_messages(6, A50 + B50, 65535) == [
        Statustext(severity=6, text=A50, id=65535, chunk_seq=0),
        Statustext(severity=6, text=B50, id=65535, chunk_seq=1),
    ]


def test_long_text_is_cut_at_two_hundred_characters() -> None:
    text = "".join(chr(ord("a") + i % 26) for i in range(260))
    out = statustext_messages(3, text, 5)
    assert [m.chunk_seq for m in out] == [0, 1, 2, 3]
    assert "".join(m.text for m in out) == text[:200]
    assert {m.id for m in out} == {5}
    assert {m.severity for m in out} == {3}


def test_non_printable_and_non_ascii_become_question_marks() -> None:
    assert ascii_safe("Höhe\t12\x00m\n€~ ") == "H?he?12?m??~ "
    (only,) = statustext_messages(4, "Bat\x00tery\r\nlow: 10.5 V ✓", 1)
    assert only.text == "Bat?tery??low: 10.5 V ?"


def test_replacement_keeps_the_length_so_chunking_follows_the_original() -> None:
    out = statustext_messages(4, "é" * 51, 3)
    assert [m.text for m in out] == ["?" * 50, "?"]


@pytest.mark.parametrize("severity", [-1, 8, 255])
def test_bad_severity_is_refused(severity: int) -> None:
    with pytest.raises(ValueError, match="severity"):
        statustext_messages(severity, "x", 1)


@pytest.mark.parametrize("chunk_id", [0, -1, 65536])
def test_bad_chunk_id_is_refused(chunk_id: int) -> None:
    with pytest.raises(ValueError, match="chunk_id"):
        statustext_messages(4, "x", chunk_id)
    with pytest.raises(ValueError, match="chunk_id"):
        StatusTextSender(chunk_id)


def test_sender_advances_the_id_only_for_chunked_texts_and_wraps_to_one() -> None:
    sender = StatusTextSender(65534)
    assert sender.next_chunk_id == 65534
    assert [m.id for m in sender.messages(4, "short")] == [0]
    assert sender.next_chunk_id == 65534
    assert [m.id for m in sender.messages(4, A50 + "x")] == [65534, 65534]
    assert [m.id for m in sender.messages(4, A50 + "y")] == [65535, 65535]
    assert sender.next_chunk_id == 1
    assert [m.id for m in sender.messages(4, A50 + "z")] == [1, 1]
    assert sender.next_chunk_id == 2


def test_sender_default_starts_at_one() -> None:
    assert StatusTextSender().messages(6, B50 + "!")[0].id == 1


# -- On the wire ---------------------------------------------------------------------


def reassemble(messages: list[Statustext]) -> list[str]:
    """Texts as a MAVLink 2 receiver rebuilds them from a stream of STATUSTEXTs."""
    texts: list[str] = []
    pending: dict[int, dict[int, str]] = {}
    for m in messages:
        if m.id == 0:
            texts.append(m.text)
            continue
        chunks = pending.setdefault(m.id, {})
        chunks[m.chunk_seq] = m.text
        if len(m.text) < CHUNK_CHARS:
            assert sorted(chunks) == list(range(len(chunks))), "a chunk is missing"
            texts.append("".join(chunks[i] for i in sorted(chunks)))
            del pending[m.id]
    # A text ending on a full chunk is shown when the receiver's reassembly times out.
    texts.extend("".join(c[i] for i in sorted(c)) for c in pending.values())
    return texts


def round_trip(messages: list[Statustext]) -> list[Statustext]:
    sender, receiver = Codec(1, 1), Codec(255, 190)
    data = b"".join(sender.encode(m) for m in messages)
    frames = receiver.parse(data)
    assert all((f.src_system, f.src_component) == (1, 1) for f in frames)
    out = [f.message for f in frames]
    assert all(isinstance(m, Statustext) for m in out)
    return [m for m in out if isinstance(m, Statustext)]


def test_round_trip_through_the_codec_rebuilds_every_text() -> None:
    sender = StatusTextSender()
    texts = ["Mission: 3 WP", "x" * 120, "EKF: GPS glitch cleared, position accepted again ok", A50]
    messages = [m for text in texts for m in sender.messages(6, text)]
    decoded = round_trip(messages)
    assert decoded == messages
    assert reassemble(decoded) == texts


@given(st.text(max_size=300), st.integers(0, 7), st.integers(1, 65535))
def test_any_text_encodes_and_comes_back(text: str, severity: int, chunk_id: int) -> None:
    messages = statustext_messages(severity, text, chunk_id)
    assert round_trip(messages) == messages
    expected = ascii_safe(text[:MAX_TEXT_CHARS])
    assert "".join(m.text for m in messages) == expected
    assert all(len(m.text) <= CHUNK_CHARS for m in messages)
    assert len(messages) == max(1, -(-len(expected) // CHUNK_CHARS))
    assert reassemble(messages) == [expected]
