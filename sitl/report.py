"""Run reports: the metrics file, the per-cycle CSV and the report figure.

Theory of operation
-------------------
Everything here is computed from a finished :class:`~sitl.runner.RunLog`,
after the simulation loop (it never slows the loop down). The metrics are the
contract of ``rover sim`` (``docs/scenarios.md`` defines each); figures that
do not exist for a run (an estimator that was not used, clearance in an
empty world) are ``null``, never a made-up number.
"""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from autopilot.modes import ModeNumber
from autopilot.storage import atomic_write_text
from sitl.runner import LOG_COLUMNS, RunLog


def _rms(values: NDArray[np.float64]) -> float | None:
    finite = values[np.isfinite(values)]
    if finite.size == 0:
        return None
    return float(np.sqrt(np.mean(finite * finite)))


def _median(values: NDArray[np.float64]) -> float:
    """``np.median`` of a non-empty 1-D array, to the bit (the middle value, or the mean of
    the two middle ones; NaN if any is NaN), without the masked-array module that
    ``np.median`` imports on its first call (a tenth of the report's time)."""
    if np.isnan(values).any():
        return math.nan
    ordered = np.sort(values)
    half = ordered.size // 2
    # np.mean of the middle values, as np.median takes it: a sum that starts from 0.0
    # (so a lone -0.0 comes out +0.0), divided by the count.
    if ordered.size % 2:
        return 0.0 + float(ordered[half])
    return (0.0 + float(ordered[half - 1]) + float(ordered[half])) / 2.0


def _finite_or_none(value: float) -> float | None:
    return value if math.isfinite(value) else None


def planned_length_m(log: RunLog) -> float:
    """Length of the planned path (home, then each waypoint in turn), metres."""
    p = log.planned_ne_m
    if p.shape[0] < 2:
        return 0.0
    return float(np.sum(np.hypot(np.diff(p[:, 0]), np.diff(p[:, 1]))))


def extra_path_pct(path_length_m: float, reference_m: float) -> float | None:
    """How much longer than ``reference_m`` the driven path was, in percent."""
    if not (math.isfinite(reference_m) and reference_m > 0.0 and math.isfinite(path_length_m)):
        return None
    return round(100.0 * (path_length_m - reference_m) / reference_m, 2)


def compute_metrics(
    log: RunLog, *, wall_s: float | None, reference_path_m: float | None = None
) -> dict[str, Any]:
    """The metrics of ``rover sim`` (see docs/scenarios.md for each key).

    ``extra_path_pct`` is measured against ``reference_path_m`` (the driven length of the
    same mission in an empty world, when the caller ran one), else against the planned path.
    """
    n, e = log["true_n_m"], log["true_e_m"]
    armed = log["armed"] > 0.5
    path_length = float(np.sum(np.hypot(np.diff(n), np.diff(e)))) if n.size > 1 else 0.0
    planned = planned_length_m(log)
    reference = planned if reference_path_m is None else reference_path_m
    xtrack = log["xtrack_m"][armed]
    xtrack_abs = np.abs(xtrack[np.isfinite(xtrack)])
    yaw_diff = log["est_yaw_rad"][armed] - log["true_yaw_rad"][armed]
    heading_err = (yaw_diff + np.pi) % (2.0 * np.pi) - np.pi
    pose_err = np.hypot(log["est_n_m"] - n, log["est_e_m"] - e)[armed]
    clearance = log["clearance_m"]
    min_clearance = float(np.min(clearance)) if clearance.size else math.inf
    auto = log["mode"] == float(ModeNumber.AUTO)
    stopped = armed & auto & (np.abs(log["true_speed_mps"]) < 0.05)
    dt = _median(np.diff(log["time_s"])) if log["time_s"].size > 1 else 0.0
    heading_rms = _rms(heading_err)
    pose_rmse = _rms(pose_err)
    return {
        "completed": bool(log.completed),
        "collisions": int(log.collisions),
        "waypoints_reached": int(log.waypoints_reached),
        "duration_s": round(log.duration_s, 3),
        "wall_s": None if wall_s is None else round(wall_s, 4),
        "realtime_factor": (
            None if not wall_s or wall_s <= 0.0 else round(log.duration_s / wall_s, 1)
        ),
        "xtrack_rms_m": _rms(xtrack),
        "xtrack_max_m": float(np.max(xtrack_abs)) if xtrack_abs.size else None,
        "path_length_m": round(path_length, 3),
        "planned_path_m": round(planned, 3),
        "extra_path_pct": extra_path_pct(path_length, reference),
        "extra_path_reference": "planned" if reference_path_m is None else "obstacle_free",
        "min_clearance_m": _finite_or_none(min_clearance),
        "gps_pos_rmse_m": _rms(log.gps_errors_m),
        "ekf_pos_rmse_m": pose_rmse if log.pose_source == "ekf" else None,
        "pose_pos_rmse_m": pose_rmse,
        "pose_source": log.pose_source,
        "heading_rmse_deg": None if heading_rms is None else math.degrees(heading_rms),
        "time_stopped_s": round(float(np.count_nonzero(stopped)) * dt, 3),
    }


def write_metrics(path: Path, metrics: dict[str, Any]) -> None:
    atomic_write_text(path, json.dumps(metrics, indent=2, allow_nan=False) + "\n")


#: Rows formatted per call of :func:`track_csv` at most (bounds the Python floats alive at
#: once).
_CSV_BLOCK_ROWS = 4096
#: Steady columns are chosen while the runs they cut the table into average this many
#: rows or more (a run costs one template of its own).
_CSV_RUN_ROWS = 64


def _format_field(value: float) -> str:
    return format(value, ".6g") if math.isfinite(value) else ""


def _steady_columns(table: NDArray[np.float64]) -> tuple[list[int], NDArray[np.intp]]:
    """The columns whose values change in few rows (a mode, a leg's length, a clearance),
    fewest changes first while the runs they make average ``_CSV_RUN_ROWS`` rows, and the
    first row of every run (0 included) over which none of them changes."""
    rows = table.shape[0]
    # Bit for bit: -0.0 and 0.0 print differently, and NaN is one value here.
    bits = table.view(np.int64)
    changed = bits[1:] != bits[:-1]
    counts = changed.sum(axis=0)
    steady: list[int] = []
    cuts = np.zeros(max(rows - 1, 0), dtype=bool)
    for column in np.argsort(counts, kind="stable").tolist():
        merged = cuts | changed[:, column]
        if (int(np.count_nonzero(merged)) + 1) * _CSV_RUN_ROWS > rows:
            break
        steady.append(column)
        cuts = merged
    starts = np.concatenate(([0], np.flatnonzero(cuts) + 1)) if rows else np.zeros(0, np.intp)
    return steady, starts


def track_csv(log: RunLog) -> str:
    """The per-cycle log as CSV: a header of :data:`~sitl.runner.LOG_COLUMNS` (yaw columns
    in degrees as ``*_yaw_deg``), then each value as ``format(v, ".6g")`` prints it, empty
    if NaN or infinite."""
    header = [c.replace("_rad", "_deg") if c.endswith("yaw_rad") else c for c in LOG_COLUMNS]
    table = np.column_stack([log[c] for c in LOG_COLUMNS])
    yaw_cols = [i for i, c in enumerate(LOG_COLUMNS) if c.endswith("yaw_rad")]
    table[:, yaw_cols] = np.degrees(table[:, yaw_cols])
    rows = table.shape[0]
    # printf's %.6g is what format(v, ".6g") prints (the same conversion in CPython); a
    # whole run of rows at once is one call. Only a non-finite value prints letters
    # that spell "nan" or "inf" (finite ones: digits, ".", "-", "e", "+"), so dropping
    # those words leaves its field empty. A steady column's text is written once per
    # run of rows into the run's template (a number's text holds no "%").
    steady, starts = _steady_columns(table)
    varying = [i for i in range(len(LOG_COLUMNS)) if i not in steady]
    moving = table[:, varying]
    parts = [",".join(header) + "\n"]
    bounds = np.append(starts, rows).tolist()
    for run_start, run_end in itertools.pairwise(bounds):
        fields = ["%.6g"] * len(LOG_COLUMNS)
        for i in steady:
            fields[i] = _format_field(float(table[run_start, i]))
        row = ",".join(fields) + "\n"
        for first in range(run_start, run_end, _CSV_BLOCK_ROWS):
            block = moving[first : min(first + _CSV_BLOCK_ROWS, run_end)]
            text = (row * block.shape[0]) % tuple(block.ravel().tolist())
            if not np.isfinite(block).all():
                text = text.replace("nan", "").replace("-inf", "").replace("inf", "")
            parts.append(text)
    return "".join(parts)


def write_track_csv(path: Path, log: RunLog) -> None:
    atomic_write_text(path, track_csv(log))


def write_status_texts(path: Path, log: RunLog) -> None:
    """What the vehicle told its pilot, one message a line with its time (s)."""
    atomic_write_text(path, "".join(f"{line}\n" for line in log.status_texts))


def write_report_png(path: Path, log: RunLog, title: str, world: Any) -> None:
    """Planned vs driven path over the obstacles, cross-track error, speed and turn rate,
    and the estimator: its error against the truth and its innovation test ratios."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle as CirclePatch
    from matplotlib.patches import Polygon as PolygonPatch

    t = log["time_s"]
    fig, axes = plt.subplots(3, 2, figsize=(13, 13))
    ax = axes[0][0]
    for circle in world.circles:
        ax.add_patch(CirclePatch((circle.e_m, circle.n_m), circle.radius_m, color="0.6"))
    for poly in world.polygons:
        ax.add_patch(PolygonPatch([(p[1], p[0]) for p in poly.points], color="0.6"))
    planned = log.planned_ne_m
    ax.plot(planned[:, 1], planned[:, 0], "o--", color="tab:blue", label="planned", ms=4)
    ax.plot(log["true_e_m"], log["true_n_m"], color="tab:red", lw=1.2, label="driven (truth)")
    ax.plot(log["est_e_m"], log["est_n_m"], color="tab:green", lw=0.6, alpha=0.7, label="estimate")
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(title)
    ax.legend(loc="best", fontsize=8)
    ax.grid(True)

    ax = axes[0][1]
    ax.plot(t, log["xtrack_m"], color="tab:purple", lw=0.8)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("cross-track error [m]")
    ax.set_title("Cross-track error (positive: right of the leg)")
    ax.grid(True)

    ax = axes[1][0]
    ax.plot(t, log["speed_cmd_mps"], label="commanded", lw=0.8)
    ax.plot(t, log["true_speed_mps"], label="actual", lw=0.8)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("speed [m/s]")
    ax.set_title("Speed")
    ax.legend(fontsize=8)
    ax.grid(True)

    ax = axes[1][1]
    ax.plot(t, np.degrees(log["yaw_rate_cmd_radps"]), label="commanded", lw=0.8)
    ax.plot(t, np.degrees(log["true_yaw_rate_radps"]), label="actual", lw=0.8)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("turn rate [deg/s]")
    ax.set_title("Turn rate")
    ax.legend(fontsize=8)
    ax.grid(True)

    ax = axes[2][0]
    pos_err = np.hypot(log["est_n_m"] - log["true_n_m"], log["est_e_m"] - log["true_e_m"])
    yaw_err = (log["est_yaw_rad"] - log["true_yaw_rad"] + np.pi) % (2.0 * np.pi) - np.pi
    ax.plot(t, pos_err, lw=0.8, label=f"position ({log.pose_source}) [m]")
    ax.plot(t, np.degrees(np.abs(yaw_err)), lw=0.8, label="heading [deg]")
    if log.gps_errors_m.size:
        gps_rms = float(np.sqrt(np.mean(log.gps_errors_m**2)))
        ax.axhline(gps_rms, color="0.4", ls="--", lw=0.8, label=f"raw GPS RMS {gps_rms:.2f} m")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("error")
    ax.set_title("Estimate against truth")
    ax.legend(fontsize=8)
    ax.grid(True)

    ax = axes[2][1]
    for column, label in (
        ("pos_test_ratio", "GPS position"),
        ("vel_test_ratio", "GPS velocity"),
        ("yaw_test_ratio", "compass"),
    ):
        ax.plot(t, log[column], lw=0.8, label=label)
    ax.axhline(1.0, color="tab:red", ls="--", lw=0.8, label="rejected above")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("test ratio")
    ax.set_title("Innovation test ratios")
    ax.legend(fontsize=8)
    ax.grid(True)

    save_figure(fig, path)


def save_figure(fig: Any, path: Path) -> None:
    """Lay out and write a matplotlib figure as a whole file (never a torn PNG), then
    close it."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    tmp = path.with_name(path.name + ".tmp.png")
    try:
        fig.savefig(tmp, dpi=110)
        tmp.replace(path)
    finally:
        plt.close(fig)
        tmp.unlink(missing_ok=True)
