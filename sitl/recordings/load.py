"""Open any recording the replay takes: a board log, a ROS bag or a CSV log."""

from __future__ import annotations

from pathlib import Path

from sitl.recordings import Recording, RecordingError
from sitl.recordings.mapping import load_mapping


def load_recording(path: Path, mapping: str | None) -> Recording:
    """The recording at ``path``; ROS bags and CSV logs need a mapping (name or file)."""
    if path.suffix == ".tlog":
        if mapping is not None:
            raise RecordingError("a board log needs no --map")
        from sitl.recordings.board_log import read_board_log

        return read_board_log(path)
    if mapping is None:
        raise RecordingError(f"{path}: a ROS bag or CSV log needs --map NAME|FILE")
    m = load_mapping(mapping)
    if m.format == "rosbag":
        from sitl.recordings.readers import read_rosbag

        return read_rosbag(path, m)
    from sitl.recordings.readers import read_csv

    return read_csv(path, m)
