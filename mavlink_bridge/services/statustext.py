"""STATUSTEXT out: a line of text for the pilot, in one message or in MAVLink 2 chunks.

:func:`statustext_messages` cuts a text into 50-character chunks, :class:`StatusTextSender`
numbers the texts, :func:`ascii_safe` makes a text safe for the wire. Pure; nothing is
sent. The chunking rules are in docs/architecture.md (STATUSTEXT).
"""

from __future__ import annotations

from autopilot.mavlink_enums import MavSeverity
from mavlink_bridge.wire.messages import Statustext

__all__ = [
    "CHUNK_CHARS",
    "MAX_TEXT_CHARS",
    "StatusTextSender",
    "ascii_safe",
    "statustext_messages",
]

CHUNK_CHARS = 50
"""Characters in one STATUSTEXT (its ``text`` field, char[50])."""
MAX_TEXT_CHARS = 200
"""Longest text sent; the rest is cut off. Four chunks."""
MAX_CHUNK_ID = 0xFFFF  # id is a uint16; 0 is reserved for "not chunked"
MAX_SEVERITY = int(max(MavSeverity))  # MAV_SEVERITY: 0 EMERGENCY ... 7 DEBUG


def ascii_safe(text: str) -> str:
    """``text`` with every character outside printable ASCII (space to ``~``) as ``?``."""
    return "".join(c if " " <= c <= "~" else "?" for c in text)


def statustext_messages(severity: int, text: str, chunk_id: int) -> list[Statustext]:
    """The STATUSTEXT messages that carry ``text`` (docs/architecture.md, STATUSTEXT).

    ``severity`` is a MAV_SEVERITY (0 EMERGENCY ... 7 DEBUG); ``chunk_id`` (1...65535)
    is used only if the text needs more than one message. Raises ``ValueError`` for a
    severity or chunk id out of range (a programming error, not bad input from a link).
    """
    if not 0 <= severity <= MAX_SEVERITY:
        raise ValueError(f"severity must be 0...{MAX_SEVERITY}, not {severity!r}")
    if not 1 <= chunk_id <= MAX_CHUNK_ID:
        raise ValueError(f"chunk_id must be 1...{MAX_CHUNK_ID}, not {chunk_id!r}")
    safe = ascii_safe(text[:MAX_TEXT_CHARS])
    if len(safe) <= CHUNK_CHARS:
        return [Statustext(severity=severity, text=safe, id=0, chunk_seq=0)]
    return [
        Statustext(
            severity=severity,
            text=safe[start : start + CHUNK_CHARS],
            id=chunk_id,
            chunk_seq=seq,
        )
        for seq, start in enumerate(range(0, len(safe), CHUNK_CHARS))
    ]


class StatusTextSender:
    """Builds STATUSTEXTs and owns the chunk id counter.

    The id advances only when a text is chunked (a single message carries id 0), and
    wraps from 65535 to 1, so consecutive chunked texts never share an id.
    """

    def __init__(self, first_chunk_id: int = 1) -> None:
        if not 1 <= first_chunk_id <= MAX_CHUNK_ID:
            raise ValueError(f"first_chunk_id must be 1...{MAX_CHUNK_ID}, not {first_chunk_id}")
        self._next_id = first_chunk_id

    @property
    def next_chunk_id(self) -> int:
        """The id the next chunked text will carry."""
        return self._next_id

    def messages(self, severity: int, text: str) -> list[Statustext]:
        """The messages for ``text`` at ``severity`` (MAV_SEVERITY 0...7)."""
        out = statustext_messages(severity, text, self._next_id)
        if out[0].id != 0:
            self._next_id = self._next_id % MAX_CHUNK_ID + 1
        return out
