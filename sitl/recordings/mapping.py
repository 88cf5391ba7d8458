"""Mapping files: how a recording's topics or columns become the board's samples.

A mapping is a small TOML file (docs/replay.md has the schema). It names the
topics of a ROS bag or the columns of a CSV file, their units, the sensor axes,
and the facts of the vehicle that the samples need
(track width). The mappings of the shared recordings are bundled by name.
Everything is checked here, so that a reader never meets a malformed mapping.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from autopilot.files import FileLoadError, read_toml
from sitl.recordings import RecordingError

MAPS_DIR = Path(__file__).with_name("maps")
FORMATS = ("rosbag", "csv")
GYRO_UNITS = {"rad/s": 1.0, "deg/s": math.pi / 180.0}
ACCEL_UNITS = {"m/s2": 1.0, "g": 9.80665}
HEADINGS = ("magnetometer", "orientation", "none")
#: Largest mapping file read (they are a few lines).
MAX_MAPPING_BYTES = 64 * 1024


@dataclass(frozen=True, slots=True, kw_only=True)
class Mapping:
    """A checked mapping (see the module docstring).

    Attributes
    ----------
    name : str
        The bundled name or the file's path.
    format : str
        ``"rosbag"`` or ``"csv"``.
    track_width_m : float or None
        Distance between the wheels (needed to turn odometry into wheel distances).
    topics : dict of str to str
        ROS topics by role: ``gps``, ``imu``, ``odometry``, ``magnetic_field``.
    imu_rotation : ndarray, shape (3, 3)
        Rotates an IMU vector into the body's forward-right-down axes.
    mag_rotation : ndarray, shape (3, 3)
        Rotates a magnetometer vector into forward-right-down axes.
    heading : str
        Where the compass comes from: ``magnetometer``, the IMU's ``orientation``,
        or ``none``.
    yaw_offset_rad : float
        Added to the orientation's yaw (ENU, counter-clockwise from east), as
        robot_localization's ``yaw_offset``: π/2 for an IMU that reads 0 facing north.
    row_period_s : float or None
        CSV: time between rows when no time column is named.
    columns : dict of str to str or list of str
        CSV: column names by role (``time``, ``lat``, ``lon``, ``alt``, ``h_acc``,
        ``vel_n``, ``vel_e``, ``gyro``, ``accel``, ``mag``, ``wheel_left``,
        ``wheel_right``).
    time_scale : float
        CSV: seconds per unit of the time column.
    gyro_scale, accel_scale : float
        CSV: the columns' units in rad/s and m/s².
    gps_rate_hz : float or None
        CSV: the receiver's rate, when rows repeat the last fix between new ones.
    gps_repeats : bool
        CSV: rows repeat the last fix between new ones (see the CSV reader).
    """

    name: str
    format: str
    track_width_m: float | None
    topics: dict[str, str]
    imu_rotation: NDArray[np.float64]
    mag_rotation: NDArray[np.float64]
    heading: str
    row_period_s: float | None
    columns: dict[str, str | list[str]]
    time_scale: float
    gyro_scale: float
    accel_scale: float
    gps_rate_hz: float | None
    gps_repeats: bool
    yaw_offset_rad: float = 0.0


def bundled_maps() -> dict[str, Path]:
    """The bundled mappings by name."""
    return {path.stem: path for path in sorted(MAPS_DIR.glob("*.toml"))}


def load_mapping(name_or_path: str) -> Mapping:
    """A bundled mapping by name, or a mapping file."""
    known = bundled_maps()
    path = known.get(name_or_path, Path(name_or_path))
    if name_or_path not in known and not path.is_file():
        names = ", ".join(known)
        raise RecordingError(f"no mapping file {name_or_path!r} and no bundled mapping ({names})")
    try:
        data = read_toml(path, "mapping", limit_bytes=MAX_MAPPING_BYTES)
    except FileLoadError as exc:
        raise RecordingError(f"mapping {exc}") from None
    return parse_mapping(data, name=name_or_path)


def parse_mapping(data: dict[str, Any], *, name: str) -> Mapping:
    """Check a mapping's table (from :func:`load_mapping` or a test)."""
    where = f"mapping {name}"
    known_top = {
        "format",
        "track_width_m",
        "row_period_s",
        "topics",
        "gps",
        "imu",
        "wheels",
        "time",
    }
    _only(data, known_top, where)
    fmt = data.get("format")
    if fmt not in FORMATS:
        raise RecordingError(f"{where}: format must be one of {', '.join(FORMATS)}, got {fmt!r}")
    track = data.get("track_width_m")
    if track is not None:
        track = _positive(track, f"{where}: track_width_m")
    imu = _table(data, "imu", where)
    _only(
        imu,
        {
            "mount_rpy_deg",
            "axes",
            "mag_axes",
            "heading",
            "gyro",
            "gyro_unit",
            "accel",
            "accel_unit",
            "mag",
            "yaw_offset_deg",
        },
        f"{where} [imu]",
    )
    if "mount_rpy_deg" in imu and "axes" in imu:
        raise RecordingError(f"{where} [imu]: give mount_rpy_deg or axes, not both")
    if "mount_rpy_deg" in imu:
        imu_rot = _rpy_to_frd(imu["mount_rpy_deg"], f"{where} [imu] mount_rpy_deg")
    else:
        imu_rot = _axes_matrix(imu.get("axes", ["+x", "+y", "+z"]), f"{where} [imu] axes")
    mag_rot = (
        _axes_matrix(imu["mag_axes"], f"{where} [imu] mag_axes") if "mag_axes" in imu else imu_rot
    )
    topics: dict[str, str] = {}
    columns: dict[str, str | list[str]] = {}
    row_period = None
    time_scale = 1.0
    gyro_scale = accel_scale = 1.0
    gps_rate = None
    repeats = False
    if fmt == "rosbag":
        topics = {
            k: _text(v, f"{where} [topics] {k}") for k, v in _table(data, "topics", where).items()
        }
        _only(topics, {"gps", "imu", "odometry", "magnetic_field"}, f"{where} [topics]")
        for role in ("gps", "imu"):
            if role not in topics:
                raise RecordingError(f"{where} [topics]: no {role} topic")
        if "odometry" in topics and track is None:
            raise RecordingError(f"{where}: odometry needs track_width_m")
        heading = imu.get("heading", "magnetometer" if "magnetic_field" in topics else "none")
    else:
        gps = _table(data, "gps", where)
        _only(
            gps,
            {"lat", "lon", "alt", "h_acc", "vel_n", "vel_e", "rate_hz", "repeats"},
            f"{where} [gps]",
        )
        for role in ("lat", "lon", "alt"):
            if role not in gps:
                raise RecordingError(f"{where} [gps]: no {role} column")
            columns[role] = _text(gps[role], f"{where} [gps] {role}")
        if "h_acc" in gps:
            columns["h_acc"] = _text(gps["h_acc"], f"{where} [gps] h_acc")
        if ("vel_n" in gps) != ("vel_e" in gps):
            raise RecordingError(f"{where} [gps]: vel_n and vel_e come together (m/s)")
        for role in ("vel_n", "vel_e"):
            if role in gps:
                columns[role] = _text(gps[role], f"{where} [gps] {role}")
        if "rate_hz" in gps:
            gps_rate = _positive(gps["rate_hz"], f"{where} [gps] rate_hz")
        repeats = bool(gps.get("repeats", False))
        if repeats and gps_rate is None:
            raise RecordingError(f"{where} [gps]: repeats needs rate_hz")
        for role in ("gyro", "accel"):
            if role not in imu:
                raise RecordingError(f"{where} [imu]: no {role} columns")
            columns[role] = _three(imu[role], f"{where} [imu] {role}")
        gyro_unit = imu.get("gyro_unit", "rad/s")
        accel_unit = imu.get("accel_unit", "m/s2")
        if gyro_unit not in GYRO_UNITS:
            raise RecordingError(f"{where} [imu] gyro_unit must be one of {', '.join(GYRO_UNITS)}")
        if accel_unit not in ACCEL_UNITS:
            units = ", ".join(ACCEL_UNITS)
            raise RecordingError(f"{where} [imu] accel_unit must be one of {units}")
        gyro_scale, accel_scale = GYRO_UNITS[gyro_unit], ACCEL_UNITS[accel_unit]
        if "mag" in imu:
            columns["mag"] = _three(imu["mag"], f"{where} [imu] mag")
        heading = imu.get("heading", "magnetometer" if "mag" in imu else "none")
        if heading == "orientation":
            raise RecordingError(f"{where} [imu]: heading 'orientation' is for ROS bags")
        wheels = data.get("wheels", {})
        if not isinstance(wheels, dict):
            raise RecordingError(f"{where}: [wheels] must be a table")
        _only(wheels, {"left", "right"}, f"{where} [wheels]")
        if wheels:
            for side in ("left", "right"):
                if side not in wheels:
                    raise RecordingError(f"{where} [wheels]: no {side} column")
                columns[f"wheel_{side}"] = _text(wheels[side], f"{where} [wheels] {side}")
        time = data.get("time", {})
        if not isinstance(time, dict):
            raise RecordingError(f"{where}: [time] must be a table")
        _only(time, {"column", "scale_s"}, f"{where} [time]")
        if "column" in time:
            columns["time"] = _text(time["column"], f"{where} [time] column")
            time_scale = _positive(time.get("scale_s", 1.0), f"{where} [time] scale_s")
        if "row_period_s" in data:
            row_period = _positive(data["row_period_s"], f"{where}: row_period_s")
        if ("time" in columns) == (row_period is not None):
            raise RecordingError(f"{where}: give [time] column or row_period_s (one of them)")
    offset = imu.get("yaw_offset_deg", 0.0)
    if isinstance(offset, bool) or not isinstance(offset, int | float) or not abs(offset) <= 360:
        raise RecordingError(f"{where} [imu] yaw_offset_deg must be a number of degrees")
    if heading not in HEADINGS:
        raise RecordingError(f"{where} [imu] heading must be one of {', '.join(HEADINGS)}")
    return Mapping(
        name=name,
        format=fmt,
        track_width_m=track,
        topics=topics,
        imu_rotation=imu_rot,
        mag_rotation=mag_rot,
        heading=heading,
        row_period_s=row_period,
        columns=columns,
        time_scale=time_scale,
        gyro_scale=gyro_scale,
        accel_scale=accel_scale,
        gps_rate_hz=gps_rate,
        gps_repeats=repeats,
        yaw_offset_rad=math.radians(offset),
    )


def _only(table: dict[str, Any], allowed: set[str], where: str) -> None:
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise RecordingError(
            f"{where}: unknown key {unknown[0]!r} (known: {', '.join(sorted(allowed))})"
        )


def _table(data: dict[str, Any], key: str, where: str) -> dict[str, Any]:
    value = data.get(key)
    if not isinstance(value, dict):
        raise RecordingError(f"{where}: no [{key}] table")
    return value


def _text(value: object, where: str) -> str:
    if not isinstance(value, str) or not value:
        raise RecordingError(f"{where} must be a non-empty string")
    return value


def _three(value: object, where: str) -> list[str]:
    if not (isinstance(value, list) and len(value) == 3):
        raise RecordingError(f"{where} must be a list of three column names")
    return [_text(v, where) for v in value]


def _positive(value: object, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise RecordingError(f"{where} must be a number")
    if not (math.isfinite(value) and 0.0 < value < 1e6):
        raise RecordingError(f"{where} must be positive and finite, got {value}")
    return float(value)


def _axes_matrix(value: object, where: str) -> NDArray[np.float64]:
    """Signed source axes ("+x", "-z", …) for forward, right, down, as a matrix."""
    if not (isinstance(value, list) and len(value) == 3):
        raise RecordingError(f'{where} must be three signed axes such as ["+x", "-y", "-z"]')
    matrix = np.zeros((3, 3))
    for row, item in enumerate(value):
        if not (isinstance(item, str) and len(item) == 2 and item[0] in "+-" and item[1] in "xyz"):
            raise RecordingError(f"{where}: {item!r} is not a signed axis (+x, -y, …)")
        matrix[row, "xyz".index(item[1])] = 1.0 if item[0] == "+" else -1.0
    if abs(abs(np.linalg.det(matrix)) - 1.0) > 1e-9:
        raise RecordingError(f"{where}: each axis must be used once")
    return matrix


#: ROS's base_link (forward, left, up) to the body's forward, right, down.
FLU_TO_FRD = np.diag([1.0, -1.0, -1.0])


def _rpy_to_frd(value: object, where: str) -> NDArray[np.float64]:
    """The sensor → base_link rotation of a ROS static transform, then FLU → FRD."""
    if not (isinstance(value, list) and len(value) == 3):
        raise RecordingError(f"{where} must be [roll, pitch, yaw] in degrees")
    angles = []
    for v in value:
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise RecordingError(f"{where} must be three finite numbers")
        angles.append(math.radians(v))
    return FLU_TO_FRD @ rotation_rpy(*angles)


def rotation_rpy(roll: float, pitch: float, yaw: float) -> NDArray[np.float64]:
    """R = Rz(yaw)·Ry(pitch)·Rx(roll), tf's convention for a child frame in its parent."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    rotation: NDArray[np.float64] = rz @ ry @ rx
    return rotation
