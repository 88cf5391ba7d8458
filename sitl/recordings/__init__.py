"""Recorded drives, read into the sensor samples the vehicle's estimator takes.

A :class:`Recording` is what every reader gives: the board's samples of one
drive in arrival order, stamped on the recording's own clock (seconds, the
first message at 0), with what a replay needs beside them. Readers never raise
anything but :class:`RecordingError` on bad input, with one line that says
what is wrong and where.
"""

from __future__ import annotations

from dataclasses import dataclass

from autopilot.messages import SensorSample


class RecordingError(Exception):
    """A recording or its mapping cannot be read (one line for the user)."""


@dataclass(frozen=True, slots=True, kw_only=True)
class Recording:
    """The sensor samples of one drive.

    Attributes
    ----------
    source : str
        Where it came from (a path), for reports.
    kind : str
        ``"board-log"``, ``"rosbag"`` or ``"csv"``.
    samples : tuple of SensorSample
        GPS, IMU, wheel (and range) samples, in arrival order, ``time_s`` from 0.
    start_unix_s : float or None
        Wall-clock time of the first sample when the recording says it (the
        date a world magnetic model needs), else None.
    track_width_m : float or None
        Distance between the wheels whose distances the wheel samples give.
    """

    source: str
    kind: str
    samples: tuple[SensorSample, ...]
    start_unix_s: float | None = None
    track_width_m: float | None = None
