"""Durable replacement of small files (missions, parameters, other stored state).

:func:`atomic_write_text` and :func:`atomic_write_bytes` replace a file so that it holds
its old or its new content whatever happens; :func:`stale_temporaries` names what a
killed write left. :class:`StoragePort` is the seam through which the services store a
change before they acknowledge it, raising :class:`StorageError`. See docs/architecture.md
(durable files and the storage port).
"""

from __future__ import annotations

import contextlib
import glob
import os
import secrets
import stat
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

if TYPE_CHECKING:
    from autopilot.mission import Mission
    from autopilot.parameters import ParameterStore

__all__ = [
    "StorageError",
    "StoragePort",
    "atomic_write_bytes",
    "atomic_write_text",
    "stale_temporaries",
]


class StorageError(Exception):
    """A change could not be stored; the message says what and why (for a STATUSTEXT)."""


class StoragePort(Protocol):
    """Where a vehicle stores what it must remember (see the module doc).

    Each call returns once the value is durable, or raises :class:`StorageError`
    (and then what was stored before is still what a restart loads).
    """

    def store_params(self, store: ParameterStore) -> None: ...
    def store_plan(self, mission_type: int, plan: Mission) -> None: ...


_TEMP_SUFFIX = ".tmp"
_CREATE_ATTEMPTS = 16
_TOKEN_BYTES = 6


def atomic_write_text(path: Path, text: str) -> None:
    """Replace the content of ``path`` with ``text`` (UTF-8), atomically and durably.

    Raises whatever the encoding or the file system raises (``UnicodeEncodeError``,
    ``OSError``); in that case ``path`` still holds its previous content (or still
    does not exist) and no temporary file is left behind.
    """
    # Encoding first: text that cannot be stored must fail before the disk is touched.
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Replace the content of ``path`` with ``data``, atomically and durably.

    :func:`atomic_write_text` for bytes (a parquet file, an image): the same
    temporary name, the same guarantees.
    """
    fd, temp_path = _create_temp(path)
    try:
        try:
            stream = os.fdopen(fd, "wb")
        except BaseException:
            os.close(fd)
            raise
        with stream:
            stream.write(data)
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(temp_path, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(temp_path)
        raise
    _fsync_directory(path.parent)


def stale_temporaries(path: Path) -> list[Path]:
    """The temporary files :func:`atomic_write_text` (or :func:`atomic_write_bytes`)
    made for ``path`` and never renamed.

    Only call it when nothing can be writing ``path``: a write in progress has one too.
    """
    prefix = f".{path.name}."
    found = []
    for candidate in path.parent.glob(f".{glob.escape(path.name)}.*{_TEMP_SUFFIX}"):
        token = candidate.name[len(prefix) : -len(_TEMP_SUFFIX)]
        if len(token) == 2 * _TOKEN_BYTES and all(c in "0123456789abcdef" for c in token):
            found.append(candidate)
    return sorted(found)


def _create_temp(path: Path) -> tuple[int, str]:
    """Create a new, empty temporary file next to ``path``; return its fd and name."""
    directory = path.parent
    # A leading dot and a suffix of its own keep the temporary file out of
    # globs such as "*.plan" that other tools may run over the directory.
    prefix = f".{path.name}."
    mode = _mode_to_keep(path)
    for _ in range(_CREATE_ATTEMPTS):
        candidate = directory / f"{prefix}{secrets.token_hex(_TOKEN_BYTES)}{_TEMP_SUFFIX}"
        try:
            # os.open rather than tempfile.mkstemp: mkstemp forces mode 0600,
            # which would silently tighten the permissions of every file we store.
            fd = os.open(candidate, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        except FileExistsError:
            continue
        if mode is not None:
            try:
                os.fchmod(fd, mode)
            except BaseException:
                os.close(fd)
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(candidate)
                raise
        return fd, str(candidate)
    raise FileExistsError(f"no free temporary name for {path} after {_CREATE_ATTEMPTS} tries")


def _mode_to_keep(path: Path) -> int | None:
    """The permission bits of an existing ``path``, so a replacement keeps them."""
    if not hasattr(os, "fchmod"):
        return None
    try:
        return stat.S_IMODE(os.stat(path).st_mode)
    except FileNotFoundError:
        return None


def _fsync_directory(directory: Path) -> None:
    # Windows cannot open a directory; its rename durability is the OS's business.
    if os.name == "nt":
        return
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
