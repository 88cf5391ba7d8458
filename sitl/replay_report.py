"""Replay reports: the metrics file, the per-IMU-sample track and the report figure.

Theory of operation
-------------------
Everything here is written from a finished :class:`~sitl.replay.ReplayResult`,
after the replay (``rover replay``, ``docs/replay.md``). Nothing is measured
here: the metrics are the replay's own, written as JSON with every figure that
does not exist (NaN, infinite) as ``null``, never as a made-up number. The
figure draws the estimate, the GPS input and the reference in the local NED
frame (east on x, north on y, equal axes), the estimate's error against the
reference over time, the innovation test ratios, and the estimator's glitches,
resets and frozen-GPS announcements and the withheld GPS outages on all of them.
matplotlib is imported only when a figure is drawn.
"""

from __future__ import annotations

import io
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from autopilot.storage import atomic_write_text
from sitl.replay import ReplayResult, Track
from sitl.report import save_figure

#: The columns of ``track.csv``, one row per IMU sample.
TRACK_COLUMNS = (
    "time_s",
    "n_m",
    "e_m",
    "yaw_deg",
    "speed_mps",
    "sigma_m",
    "pos_test_ratio",
    "vel_test_ratio",
    "yaw_test_ratio",
)
_TRACK_FORMATS = ("%.6f", "%.4f", "%.4f", "%.3f", "%.4f", "%.4f", "%.4g", "%.4g", "%.4g")

#: The estimator's announcements the figure marks: text prefix → (label, colour).
EVENT_KINDS = {
    "EKF: GPS glitch": ("GPS glitch", "tab:red"),
    "EKF: position reset": ("position reset", "tab:purple"),
    "EKF: GPS frozen": ("GPS frozen", "tab:orange"),
}


def jsonable(value: object) -> Any:
    """``value`` with NaN and infinities as None, tuples as lists, NumPy scalars as Python's."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Path):
        return str(value)
    return value


def write_metrics(path: Path, metrics: dict[str, object]) -> None:
    """``metrics`` as strict JSON (no NaN), atomically."""
    text = json.dumps(jsonable(metrics), indent=2, allow_nan=False)
    atomic_write_text(path, text + "\n")


def track_table(track: Track) -> NDArray[np.float64]:
    """The track as one row per IMU sample, in the order of :data:`TRACK_COLUMNS`."""
    return np.column_stack(
        [
            track.t,
            track.n,
            track.e,
            np.degrees(track.yaw),
            track.speed,
            track.sigma,
            track.pos_ratio,
            track.vel_ratio,
            track.yaw_ratio,
        ]
    )


def write_track_csv(path: Path, track: Track) -> None:
    """``track.csv``: a header, then one row per IMU sample."""
    buffer = io.StringIO()
    np.savetxt(
        buffer,
        track_table(track),
        fmt=_TRACK_FORMATS,
        delimiter=",",
        header=",".join(TRACK_COLUMNS),
        comments="",
    )
    atomic_write_text(path, buffer.getvalue())


def event_kind(text: str) -> str | None:
    """The marked kind of an announcement (a key of :data:`EVENT_KINDS`), or None."""
    for prefix in EVENT_KINDS:
        if text.startswith(prefix):
            return prefix
    return None


def position_errors(
    result: ReplayResult,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """At each reference time: the estimate's and the GPS input's distance from it (m).

    The estimate is taken ``result.delay_s`` before the reference arrived (the moment that
    fix describes), as the replay's metrics take it; the GPS input at the same
    arrival time when it has that fix (NaN when it was withheld).
    """
    track, ref = result.track, result.reference
    if not len(ref) or not len(track.t):
        empty = np.empty(0)
        return empty, empty, empty
    inside = (ref[:, 0] >= track.t[0]) & (ref[:, 0] <= track.t[-1])
    ref = ref[inside]
    at = ref[:, 0] - result.delay_s
    est = np.hypot(
        np.interp(at, track.t, track.n) - ref[:, 1], np.interp(at, track.t, track.e) - ref[:, 2]
    )
    gps = np.full(len(ref), np.nan)
    inp = result.gps_input
    if len(inp):
        k = np.clip(np.searchsorted(inp[:, 0], ref[:, 0]), 0, len(inp) - 1)
        same = inp[k, 0] == ref[:, 0]
        gps[same] = np.hypot(inp[k, 1] - ref[:, 1], inp[k, 2] - ref[:, 2])[same]
    return ref[:, 0], est, gps


def write_report_png(path: Path, result: ReplayResult, title: str) -> None:
    """The map, the position error over time and the test ratios, events marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    track = result.track
    fig = plt.figure(figsize=(14, 9))
    grid = fig.add_gridspec(2, 2, width_ratios=(1.1, 1.0))
    ax_map = fig.add_subplot(grid[:, 0])
    ax_err = fig.add_subplot(grid[0, 1])
    ax_ratio = fig.add_subplot(grid[1, 1], sharex=ax_err)

    ref, gps = result.reference, result.gps_input
    if len(ref):
        ax_map.plot(ref[:, 2], ref[:, 1], color="0.45", lw=1.6, label="reference")
    if len(gps):
        ax_map.plot(gps[:, 2], gps[:, 1], ".", color="tab:blue", ms=2.5, label="GPS input")
    ax_map.plot(track.e, track.n, color="tab:green", lw=0.9, label="estimate")
    for i, (start, duration) in enumerate(result.outages):
        inside = (track.t >= start) & (track.t < start + duration)
        label = "estimate in outage" if i == 0 else None
        ax_map.plot(track.e[inside], track.n[inside], color="tab:brown", lw=2.0, label=label)
    marked: set[str] = set()
    for event in result.events:
        time_s, kind = event.time_s, event_kind(event.text)
        if kind is None or not len(track.t):
            continue
        name, colour = EVENT_KINDS[kind]
        e = float(np.interp(time_s, track.t, track.e))
        n = float(np.interp(time_s, track.t, track.n))
        ax_map.plot(e, n, "x", color=colour, ms=8, mew=2, label=None if kind in marked else name)
        marked.add(kind)
    ax_map.set_xlabel("east [m]")
    ax_map.set_ylabel("north [m]")
    ax_map.set_aspect("equal", adjustable="datalim")
    ax_map.set_title(title)
    ax_map.legend(loc="best", fontsize=8)
    ax_map.grid(True)

    t_ref, est_err, gps_err = position_errors(result)
    ax_err.plot(t_ref, est_err, color="tab:green", lw=0.9, label="estimate − reference")
    if np.any(np.isfinite(gps_err) & (gps_err > 0.0)):
        ax_err.plot(t_ref, gps_err, ".", color="tab:blue", ms=2.0, label="GPS input − reference")
    ax_err.plot(track.t, track.sigma, color="0.4", ls="--", lw=0.8, label="estimate's 1σ")
    ax_err.set_ylabel("position error [m]")
    ax_err.set_title("Position against the reference")
    ax_err.grid(True)

    ax_ratio.plot(track.t, track.pos_ratio, lw=0.8, label="GPS position")
    ax_ratio.plot(track.t, track.vel_ratio, lw=0.8, label="velocity")
    ax_ratio.plot(track.t, track.yaw_ratio, lw=0.8, label="compass")
    ax_ratio.axhline(1.0, color="tab:red", ls="--", lw=0.8, label="rejected above")
    ax_ratio.set_xlabel("time [s]")
    ax_ratio.set_ylabel("test ratio")
    ax_ratio.set_title("Innovation test ratios")
    ax_ratio.grid(True)

    for ax in (ax_err, ax_ratio):
        for i, (start, duration) in enumerate(result.outages):
            label = "GPS outage" if i == 0 else None
            ax.axvspan(start, start + duration, color="tab:brown", alpha=0.15, label=label)
        marked = set()
        for event in result.events:
            time_s, kind = event.time_s, event_kind(event.text)
            if kind is None:
                continue
            name, colour = EVENT_KINDS[kind]
            label = None if kind in marked else name
            ax.axvline(time_s, color=colour, lw=0.8, alpha=0.8, label=label)
            marked.add(kind)
        ax.legend(loc="upper right", fontsize=8)

    save_figure(fig, path)
