"""Tests of autopilot.storage.atomic_write_text."""

from __future__ import annotations

import os
import secrets
import stat
from pathlib import Path

import pytest

from autopilot.storage import atomic_write_text, stale_temporaries

OLD = "old content\n"


def _names(directory: Path) -> list[str]:
    return sorted(p.name for p in directory.iterdir())


def test_creates_a_new_file_with_exact_bytes(tmp_path: Path) -> None:
    target = tmp_path / "state.txt"
    atomic_write_text(target, "héllo\r\nworld\n")
    # No newline translation, UTF-8 always.
    assert target.read_bytes() == "héllo\r\nworld\n".encode()
    assert _names(tmp_path) == ["state.txt"]


def test_replaces_existing_content(tmp_path: Path) -> None:
    target = tmp_path / "state.txt"
    target.write_text(OLD)
    atomic_write_text(target, "new\n")
    assert target.read_text() == "new\n"
    assert _names(tmp_path) == ["state.txt"]


def test_empty_text_gives_empty_file(tmp_path: Path) -> None:
    target = tmp_path / "state.txt"
    target.write_text(OLD)
    atomic_write_text(target, "")
    assert target.read_bytes() == b""


def test_relative_path_is_written_in_the_current_directory(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    atomic_write_text(Path("relative.txt"), "x")
    assert (tmp_path / "relative.txt").read_text() == "x"
    assert _names(tmp_path) == ["relative.txt"]


def test_encode_failure_leaves_old_content_and_no_temp(tmp_path: Path) -> None:
    target = tmp_path / "state.txt"
    target.write_text(OLD)
    with pytest.raises(UnicodeEncodeError):
        atomic_write_text(target, "half \ud800 a surrogate")
    assert target.read_text() == OLD
    assert _names(tmp_path) == ["state.txt"]


@pytest.mark.parametrize("error", [OSError(28, "No space left on device"), KeyboardInterrupt()])
def test_replace_failure_leaves_old_content_and_no_temp(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, error: BaseException
) -> None:
    target = tmp_path / "state.txt"
    target.write_text(OLD)

    def failing_replace(src: object, dst: object) -> None:
        raise error

    monkeypatch.setattr(os, "replace", failing_replace)
    with pytest.raises(type(error)):
        atomic_write_text(target, "new content that must not appear\n")
    assert target.read_text() == OLD
    assert _names(tmp_path) == ["state.txt"]


def test_fsync_failure_mid_write_leaves_old_content_and_no_temp(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    target = tmp_path / "state.txt"
    target.write_text(OLD)

    def failing_fsync(fd: int) -> None:
        raise OSError(5, "Input/output error")

    monkeypatch.setattr(os, "fsync", failing_fsync)
    with pytest.raises(OSError, match="Input/output error"):
        atomic_write_text(target, "new\n")
    assert target.read_text() == OLD
    assert _names(tmp_path) == ["state.txt"]


def test_failure_when_there_was_no_file_leaves_no_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    target = tmp_path / "state.txt"

    def failing_replace(src: object, dst: object) -> None:
        raise OSError(13, "Permission denied")

    monkeypatch.setattr(os, "replace", failing_replace)
    with pytest.raises(OSError):
        atomic_write_text(target, "new\n")
    assert _names(tmp_path) == []


def test_missing_directory_raises_and_creates_nothing(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        atomic_write_text(tmp_path / "absent" / "state.txt", "x")
    assert _names(tmp_path) == []


def test_file_is_synced_before_rename_and_directory_after(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    events: list[str] = []
    real_fsync = os.fsync
    real_replace = os.replace

    def recording_fsync(fd: int) -> None:
        kind = "dir" if stat.S_ISDIR(os.fstat(fd).st_mode) else "file"
        events.append(f"fsync {kind}")
        real_fsync(fd)

    def recording_replace(src: str, dst: Path) -> None:
        # The temporary file sits next to the target, so the rename stays
        # on one file system (where it is atomic).
        assert Path(src).parent == dst.parent
        events.append("replace")
        real_replace(src, dst)

    monkeypatch.setattr(os, "fsync", recording_fsync)
    monkeypatch.setattr(os, "replace", recording_replace)
    atomic_write_text(tmp_path / "state.txt", "x")
    assert events == ["fsync file", "replace", "fsync dir"]


def test_temp_name_is_hidden_from_globs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    seen: list[str] = []
    real_replace = os.replace

    def recording_replace(src: str, dst: Path) -> None:
        seen.append(Path(src).name)
        real_replace(src, dst)

    monkeypatch.setattr(os, "replace", recording_replace)
    atomic_write_text(tmp_path / "mission.plan", "{}")
    (name,) = seen
    assert name.startswith(".mission.plan.")
    assert name.endswith(".tmp")


@pytest.mark.skipif(os.name == "nt", reason="POSIX permission bits")
def test_existing_permissions_are_kept(tmp_path: Path) -> None:
    target = tmp_path / "params.txt"
    target.write_text(OLD)
    target.chmod(0o640)
    atomic_write_text(target, "new\n")
    assert stat.S_IMODE(target.stat().st_mode) == 0o640


@pytest.mark.skipif(os.name == "nt", reason="POSIX permission bits")
def test_new_file_gets_the_usual_permissions(tmp_path: Path) -> None:
    # Not mkstemp's 0600: a new file is created as open() would create it.
    reference = tmp_path / "reference.txt"
    reference.write_text("x")
    target = tmp_path / "state.txt"
    atomic_write_text(target, "x")
    assert stat.S_IMODE(target.stat().st_mode) == stat.S_IMODE(reference.stat().st_mode)


def test_name_collisions_are_retried(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    decoy = tmp_path / ".state.txt.aaaaaaaaaaaa.tmp"
    decoy.write_text("someone else's")
    tokens = iter(["aaaaaaaaaaaa", "bbbbbbbbbbbb"])
    monkeypatch.setattr(secrets, "token_hex", lambda n: next(tokens))
    target = tmp_path / "state.txt"
    atomic_write_text(target, "mine")
    assert target.read_text() == "mine"
    assert decoy.read_text() == "someone else's"
    assert _names(tmp_path) == [decoy.name, "state.txt"]


def test_stale_temporaries_names_only_the_leftovers_of_that_target(tmp_path: Path) -> None:
    # Crash trials: a write killed (kill -9) before its rename leaves its temporary file,
    # named as _create_temp names it; nothing else of the directory is one.
    target = tmp_path / "params.json"
    atomic_write_text(target, OLD)
    assert stale_temporaries(target) == []
    left = tmp_path / ".params.json.0a1b2c3d4e5f.tmp"
    left.write_text("new")
    others = [
        tmp_path / ".params.json.0a1b2c3d4e5f.tmp.bak",  # wrong suffix
        tmp_path / ".params.json.xyz.tmp",  # not a token
        tmp_path / ".mission.waypoints.0a1b2c3d4e5f.tmp",  # another target's
        tmp_path / ".params.json.0A1B2C3D4E5F.tmp",  # token_hex is lower case
    ]
    for other in others:
        other.write_text("x")
    assert stale_temporaries(target) == [left]
    assert stale_temporaries(tmp_path / "params[1].json") == []  # a glob character, escaped
    assert target.read_text() == OLD
