"""Telemetry logs: every MAVLink frame in and out, in the ``.tlog`` format.

A ``.tlog`` is the raw byte stream of MAVLink frames, each preceded by the time it was
seen as an 8-byte big-endian count of microseconds since the Unix epoch. That is what
QGroundControl and MAVProxy write and what pymavlink's ``mavlogdump.py``, MAVExplorer
and QGroundControl's replay read. The writer is buffered and flushed by the runner about
once a second, so logging costs the control loop almost nothing; a crash loses at most
that last second, never the frames already flushed.
"""

from __future__ import annotations

import struct
from pathlib import Path
from typing import BinaryIO

_STAMP = struct.Struct(">Q")


class TlogWriter:
    """Appends frames to ``path`` (created, with its parent directory, if missing)."""

    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self._file: BinaryIO = path.open("ab")
        self.frames = 0

    def write(self, unix_time_us: int, frame: bytes) -> None:
        self._file.write(_STAMP.pack(unix_time_us) + frame)
        self.frames += 1

    def flush(self) -> None:
        self._file.flush()

    def close(self) -> None:
        if not self._file.closed:
            self._file.close()


def read_tlog(path: Path) -> list[tuple[int, bytes]]:
    """The (timestamp µs, raw bytes) records of a tlog written by :class:`TlogWriter`.

    Frames are delimited by their own length fields (MAVLink 1 or 2, signed or not); a
    truncated last record is ignored.
    """
    data = path.read_bytes()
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
            length = 6 + data[start + 1] + 2
        else:
            raise ValueError(f"{path}: no MAVLink frame at byte {start}")
        if start + length > len(data):
            break
        records.append((stamp, data[start : start + length]))
        i = start + length
    return records
