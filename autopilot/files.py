"""The one way the project reads a file a user names: regular files of a bounded size.

:func:`read_bytes`, :func:`read_text` and :func:`open_text` (streamed) read a file of one
of the kinds in :data:`LIMITS`, and :func:`check_file` checks one a library opens; each
refusal is a one-line :class:`FileLoadError`. See docs/architecture.md (reading a file a
user names).
"""

from __future__ import annotations

import io
import os
import stat
import tomllib
from pathlib import Path
from typing import Any, Literal, TextIO

__all__ = [
    "LIMITS",
    "FileKind",
    "FileLoadError",
    "check_file",
    "open_text",
    "read_bytes",
    "read_text",
]

FileKind = Literal[
    "mission",
    "scenario",
    "vehicle",
    "parameters",
    "signing",
    "firmware",
    "recording",
    "mapping",
    "log",
    "campaign",
    "reference",
]

_MiB = 1024 * 1024

#: The largest file of each kind that is read (bytes). Generous for any real file of
#: the kind (a 65,535-item mission plan is about 15 MB; a day of board log at 50 Hz is
#: a few hundred MB), small enough that a mistake cannot exhaust the memory.
LIMITS: dict[FileKind, int] = {
    "mission": 32 * _MiB,
    "scenario": 4 * _MiB,
    "vehicle": 4 * _MiB,
    "parameters": 4 * _MiB,
    "signing": 64 * 1024,
    "firmware": 64 * _MiB,
    "recording": 4096 * _MiB,
    "mapping": 1 * _MiB,
    "log": 2048 * _MiB,
    "campaign": 4 * _MiB,
    "reference": 1024 * _MiB,
}


class FileLoadError(Exception):
    """A file that cannot be read as the kind it was named for: ``"<path>: <reason>"``."""

    def __init__(self, path: Path | str, reason: str) -> None:
        super().__init__(f"{path}: {reason}")
        self.path = str(path)
        self.reason = reason


def _size_text(size: int) -> str:
    if size >= _MiB:
        return f"{size / _MiB:.1f} MiB"
    if size >= 1024:
        return f"{size / 1024:.1f} KiB"
    return f"{size} bytes"


def _check_stat(path: Path | str, st: os.stat_result, kind: FileKind, limit: int) -> None:
    if stat.S_ISDIR(st.st_mode):
        raise FileLoadError(path, f"is a directory, not a {kind} file")
    if not stat.S_ISREG(st.st_mode):
        raise FileLoadError(
            path, f"is not a regular file (a device, FIFO or socket), not a {kind} file"
        )
    if st.st_size > limit:
        raise FileLoadError(
            path,
            f"is {_size_text(st.st_size)}, more than the {_size_text(limit)} "
            f"a {kind} file may have",
        )


def _limit(kind: FileKind, limit_bytes: int | None) -> int:
    return LIMITS[kind] if limit_bytes is None else limit_bytes


def _os_reason(exc: OSError) -> str:
    return f"cannot read: {exc.strerror or exc}"


def _open(path: Path | str) -> int:
    """A descriptor of ``path`` opened for reading without blocking (a FIFO's open would)."""
    try:
        return os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except OSError as exc:
        raise FileLoadError(path, _os_reason(exc)) from None


def check_file(path: Path | str, kind: FileKind, *, limit_bytes: int | None = None) -> int:
    """Check that ``path`` is a readable regular file within its kind's limit; its size."""
    fd = _open(path)
    try:
        st = os.fstat(fd)
    except OSError as exc:
        raise FileLoadError(path, _os_reason(exc)) from None
    finally:
        os.close(fd)
    _check_stat(path, st, kind, _limit(kind, limit_bytes))
    return st.st_size


def read_bytes(path: Path | str, kind: FileKind, *, limit_bytes: int | None = None) -> bytes:
    """The content of ``path``, a regular file of at most its kind's limit."""
    limit = _limit(kind, limit_bytes)
    fd = _open(path)
    try:
        _check_stat(path, os.fstat(fd), kind, limit)
        chunks: list[bytes] = []
        total = 0
        while total <= limit:
            chunk = os.read(fd, min(_MiB, limit + 1 - total))
            if not chunk:
                break
            chunks.append(chunk)
            total += len(chunk)
    except OSError as exc:
        raise FileLoadError(path, _os_reason(exc)) from None
    finally:
        os.close(fd)
    if total > limit:
        raise FileLoadError(path, f"grew beyond the {_size_text(limit)} a {kind} file may have")
    return b"".join(chunks)


def read_text(path: Path | str, kind: FileKind, *, limit_bytes: int | None = None) -> str:
    """The content of ``path`` as UTF-8 text (a leading byte-order mark dropped)."""
    data = read_bytes(path, kind, limit_bytes=limit_bytes).removeprefix(b"\xef\xbb\xbf")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise FileLoadError(
            path, f"not UTF-8 text (byte 0x{data[exc.start]:02x} on line {line})"
        ) from None


def read_toml(
    path: Path | str, kind: FileKind, *, limit_bytes: int | None = None
) -> dict[str, Any]:
    """The TOML table in ``path``; :class:`FileLoadError` when it cannot be read as text
    or is not TOML (``"<path>: not valid TOML: <why>"``)."""
    text = read_text(path, kind, limit_bytes=limit_bytes)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise FileLoadError(path, f"not valid TOML: {exc}") from None


def open_text(path: Path | str, kind: FileKind, *, limit_bytes: int | None = None) -> TextIO:
    """``path`` opened as UTF-8 text to stream (``newline=""``, as the csv module wants),
    checked on the open descriptor like :func:`read_bytes`; the caller closes it."""
    fd = _open(path)
    try:
        st = os.fstat(fd)
        _check_stat(path, st, kind, _limit(kind, limit_bytes))
        os.set_blocking(fd, True)
        raw = os.fdopen(fd, "rb", buffering=0)
    except OSError as exc:
        os.close(fd)
        raise FileLoadError(path, _os_reason(exc)) from None
    except FileLoadError:
        os.close(fd)
        raise
    return io.TextIOWrapper(io.BufferedReader(raw), encoding="utf-8", newline="")
