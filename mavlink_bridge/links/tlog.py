"""Telemetry logs: every MAVLink frame in and out, in the ``.tlog`` format.

:class:`TlogWriter` writes whole records, batched a quarter of a second at a time;
:func:`read_tlog` and :func:`scan_tlog` read them back, ignoring a torn last record. The
format and the batching are in docs/architecture.md (telemetry logs).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

from autopilot.files import read_bytes

__all__ = ["TlogScan", "TlogWriter", "read_tlog", "scan_tlog"]

_STAMP = struct.Struct(">Q")
FLUSH_INTERVAL_US = 250_000
BUFFER_LIMIT_BYTES = 64 * 1024


class TlogWriter:
    """Appends frames to ``path`` (created, with its parent directory, if missing)."""

    def __init__(
        self,
        path: Path,
        *,
        flush_interval_us: int = FLUSH_INTERVAL_US,
        buffer_limit_bytes: int = BUFFER_LIMIT_BYTES,
    ) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        # Unbuffered: each flush is one write() of whole records, never a part of one.
        self._file: BinaryIO = path.open("ab", buffering=0)
        self._flush_interval_us = flush_interval_us
        self._buffer_limit_bytes = buffer_limit_bytes
        self._pending = bytearray()
        self._oldest_pending_us: int | None = None
        self.frames = 0

    def write(self, unix_time_us: int, frame: bytes) -> None:
        self._pending += _STAMP.pack(unix_time_us)
        self._pending += frame
        self.frames += 1
        if self._oldest_pending_us is None:
            self._oldest_pending_us = unix_time_us
        if (
            unix_time_us - self._oldest_pending_us >= self._flush_interval_us
            or len(self._pending) > self._buffer_limit_bytes
        ):
            self.flush()

    def flush(self) -> None:
        """Hand every record kept to the operating system."""
        data = bytes(self._pending)
        self._pending.clear()
        self._oldest_pending_us = None
        offset = 0
        while offset < len(data):
            written = self._file.write(data[offset:])
            if not written:
                raise OSError(f"{self.path}: the tlog write made no progress")
            offset += written

    def close(self) -> None:
        if not self._file.closed:
            try:
                self.flush()
            finally:
                self._file.close()


@dataclass(frozen=True, slots=True, kw_only=True)
class TlogScan:
    """What a tlog holds: its whole records, and the bytes of a torn last one."""

    records: list[tuple[int, bytes]]
    torn_tail_bytes: int


def scan_tlog(path: Path) -> TlogScan:
    """The (timestamp µs, raw bytes) records of ``path`` and the size of a torn end.

    Frames are delimited by their own length fields (MAVLink 1 or 2, signed or not). A
    last record cut short is not a record; its length is ``torn_tail_bytes``. Bytes that
    are not a MAVLink frame where one must start raise ``ValueError``; a file that is
    missing, not a regular file or above the size limit of a log raises
    :class:`~autopilot.files.FileLoadError` (nothing of it read).
    """
    data = read_bytes(path, "log")
    records: list[tuple[int, bytes]] = []
    i = 0
    while i + 9 <= len(data):
        (stamp,) = _STAMP.unpack_from(data, i)
        start = i + 8
        magic = data[start]
        if magic == 0xFD:
            if start + 3 > len(data):
                break
            signed = data[start + 2] & 0x01
            length = 10 + data[start + 1] + 2 + (13 if signed else 0)
        elif magic == 0xFE:
            if start + 2 > len(data):
                break
            length = 6 + data[start + 1] + 2
        else:
            raise ValueError(f"{path}: no MAVLink frame at byte {start}")
        if start + length > len(data):
            break
        records.append((stamp, data[start : start + length]))
        i = start + length
    return TlogScan(records=records, torn_tail_bytes=len(data) - i)


def read_tlog(path: Path) -> list[tuple[int, bytes]]:
    """The (timestamp µs, raw bytes) records of a tlog written by :class:`TlogWriter`.

    Frames are delimited by their own length fields (MAVLink 1 or 2, signed or not); a
    truncated last record is ignored.
    """
    return scan_tlog(path).records
