"""Board logs (``logs/board-NNNN.tlog``) read back into the samples the vehicle took.

:func:`read_board_log` decodes the board's frames with the companion's own codec and
board-protocol conversions, so a replay sees exactly what the vehicle saw. See
docs/replay.md (board logs).
"""

from __future__ import annotations

from pathlib import Path

from autopilot.files import FileLoadError
from autopilot.messages import SensorSample
from mavlink_bridge.board import board_protocol as bp
from mavlink_bridge.links.tlog import scan_tlog
from mavlink_bridge.wire.codec import Codec
from mavlink_bridge.wire.messages import DistanceSensor, GpsRawInt, ScaledImu, WheelDistance
from sitl.recordings import Recording, RecordingError

__all__ = ["read_board_log"]

KIND = "board-log"
_SAMPLE_MESSAGES = "SCALED_IMU, GPS_RAW_INT, WHEEL_DISTANCE or DISTANCE_SENSOR"


def read_board_log(path: Path) -> Recording:
    """The sensor samples of the board log at ``path`` (kind ``"board-log"``).

    Raises
    ------
    RecordingError
        The file is missing or unreadable, is not a ``.tlog``, holds no sensor messages
        from a board, or no GPS_RAW_INT.
    """
    try:
        scan = scan_tlog(path)
    except FileLoadError as exc:
        if not path.exists() and not path.is_symlink():
            raise RecordingError(f"{path}: no such file") from None
        raise RecordingError(f"{path}: cannot read: {exc.reason}") from None
    except ValueError:
        raise RecordingError(
            f"{path}: not a .tlog (not timestamped MAVLink frames from its start)"
        ) from None
    if not scan.records:
        if scan.torn_tail_bytes:
            raise RecordingError(f"{path}: not a .tlog (not one whole record)")
        raise RecordingError(f"{path}: empty, not a board log")
    samples: list[SensorSample] = []
    first_us: int | None = None
    frames = 0
    gps = 0
    for stamp_us, raw in scan.records:
        # A codec per record: a record that fails its checksum cannot hold back the next.
        for frame in Codec(bp.BOARD_SYSTEM_ID, bp.COMPANION_COMPONENT_ID).parse(raw):
            frames += 1
            if frame.src_component != bp.BOARD_COMPONENT_ID:
                continue
            if first_us is None:
                first_us = stamp_us
            time_s = (stamp_us - first_us) * 1e-6
            message = frame.message
            sample: SensorSample | None
            if isinstance(message, ScaledImu):
                sample = bp.imu_sample(message, time_s)
            elif isinstance(message, GpsRawInt):
                sample = bp.gps_sample(message, time_s)
                gps += 1
            elif isinstance(message, WheelDistance):
                sample = bp.wheel_sample(message, time_s)
            elif isinstance(message, DistanceSensor):
                sample = bp.range_sample(message, time_s)
            else:
                continue
            if sample is not None:
                samples.append(sample)
    if frames == 0:
        raise RecordingError(
            f"{path}: not a .tlog (none of its {len(scan.records)} records is a MAVLink frame "
            "that passes its checksum)"
        )
    if not samples:
        raise RecordingError(
            f"{path}: not a board log: no {_SAMPLE_MESSAGES} messages from a board "
            f"(component {bp.BOARD_COMPONENT_ID})"
        )
    if gps == 0:
        raise RecordingError(f"{path}: no GPS_RAW_INT from the board: a replay needs GPS")
    assert first_us is not None
    return Recording(
        source=str(path),
        kind=KIND,
        samples=tuple(samples),
        start_unix_s=first_us * 1e-6,
        track_width_m=None,
    )
