"""The one loader: regular files within their kind's limit, everything else one line."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from autopilot.files import LIMITS, FileLoadError, check_file, open_text, read_bytes, read_text


def test_a_regular_file_is_read_whole_and_its_bom_dropped(tmp_path: Path) -> None:
    path = tmp_path / "m.plan"
    path.write_bytes(b"\xef\xbb\xbf{}\n")
    assert read_bytes(path, "mission") == b"\xef\xbb\xbf{}\n"
    assert read_text(path, "mission") == "{}\n"
    assert check_file(path, "mission") == 6


def test_a_file_at_its_limit_is_read_and_one_byte_more_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "s.toml"
    path.write_bytes(b"x" * 100)
    assert len(read_bytes(path, "scenario", limit_bytes=100)) == 100
    with pytest.raises(FileLoadError, match=r"is 100 bytes, more than the 99 bytes a scenario"):
        read_bytes(path, "scenario", limit_bytes=99)


def test_a_huge_sparse_file_is_refused_without_being_read(tmp_path: Path) -> None:
    path = tmp_path / "huge.waypoints"
    with path.open("wb") as f:
        f.truncate(LIMITS["mission"] + 1)
    with pytest.raises(FileLoadError) as err:
        read_text(path, "mission")
    assert str(err.value) == f"{path}: is 32.0 MiB, more than the 32.0 MiB a mission file may have"
    with pytest.raises(FileLoadError, match="more than"):
        check_file(path, "mission")


@pytest.mark.parametrize("name", ["/dev/zero", "/dev/null"])
def test_a_device_is_refused(name: str) -> None:
    with pytest.raises(FileLoadError) as err:
        read_bytes(name, "scenario")
    assert str(err.value) == (
        f"{name}: is not a regular file (a device, FIFO or socket), not a scenario file"
    )


def test_a_fifo_with_no_writer_is_refused_at_once_not_waited_for(tmp_path: Path) -> None:
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    for read in (read_bytes, check_file):
        with pytest.raises(FileLoadError, match="not a regular file"):
            read(fifo, "parameters")


def test_a_directory_and_a_missing_file_are_one_line(tmp_path: Path) -> None:
    with pytest.raises(FileLoadError) as err:
        read_text(tmp_path, "signing")
    assert str(err.value) == f"{tmp_path}: is a directory, not a signing file"
    missing = tmp_path / "nope.toml"
    with pytest.raises(FileLoadError) as err:
        check_file(missing, "scenario")
    assert str(err.value) == f"{missing}: cannot read: No such file or directory"
    assert err.value.path == str(missing) and err.value.reason.startswith("cannot read")


def test_text_that_is_not_utf8_names_the_byte_and_its_line(tmp_path: Path) -> None:
    path = tmp_path / "bad.waypoints"
    path.write_bytes(b"QGC WPL 110\n0\t1\n\xff\n")
    with pytest.raises(FileLoadError) as err:
        read_text(path, "mission")
    assert str(err.value) == f"{path}: not UTF-8 text (byte 0xff on line 3)"
    assert read_bytes(path, "mission").endswith(b"\xff\n")  # bytes are the caller's to judge


def test_a_stream_is_opened_only_on_a_regular_file_within_its_limit(tmp_path: Path) -> None:
    path = tmp_path / "log.csv"
    path.write_bytes(b"t,x\r\n0,1\r\n")
    with open_text(path, "recording") as f:
        assert f.read() == "t,x\r\n0,1\r\n"  # newline="": the csv module's own handling
    fifo = tmp_path / "pipe.csv"
    os.mkfifo(fifo)
    with pytest.raises(FileLoadError, match="not a regular file"):
        open_text(fifo, "recording")
    with pytest.raises(FileLoadError, match="more than"):
        open_text(path, "recording", limit_bytes=4)
