"""Readers of ROS bags and CSV logs, through a :class:`~sitl.recordings.mapping.Mapping`.

Both give a :class:`~sitl.recordings.Recording` of the samples the board would have
sent: IMU vectors rotated into forward-right-down, in SI units; the compass as a
magnetic vector in body axes (from a magnetometer, or, for an IMU that reports only
its own magnetometer-referenced orientation, a unit vector at that heading); wheel
odometry as each wheel's cumulative distance; GPS without velocity unless the
recording has it. Times are arrival times (a bag's receive stamps, a CSV's rows),
from 0 at the first message.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from autopilot import files
from autopilot.messages import GpsFixType, GpsSample, ImuSample, SensorSample, WheelSample
from sitl.recordings import Recording, RecordingError
from sitl.recordings.mapping import FLU_TO_FRD, Mapping

#: Largest recording read (the shared ones are a few MB; a day of logging is far less).
MAX_RECORDING_BYTES = 2 * 1024**3
#: Field of the synthetic compass vector (gauss): only its direction is used.
_FIELD_GA = 0.2


def check_file(path: Path) -> None:
    """A regular, readable, non-empty file within a recording's size limit, or one line."""
    try:
        size = files.check_file(path, "recording", limit_bytes=MAX_RECORDING_BYTES)
    except files.FileLoadError as exc:
        raise RecordingError(str(exc)) from None
    if size == 0:
        raise RecordingError(f"{path}: empty file")


def _compass(heading_rad: float) -> tuple[float, float, float]:
    """Body-frame field of a compass that reads ``heading_rad`` (ψ = atan2(−m_y, m_x))."""
    return _FIELD_GA * math.cos(heading_rad), -_FIELD_GA * math.sin(heading_rad), 0.0


#: What a board without a compass reading sends: the IMU sample's gyro and accelerometer
#: are still used.
_NO_READING = (0.0, 0.0, 0.0)


def _reading(field: tuple[float, float, float]) -> tuple[float, float, float]:
    """``field`` as a compass reading, or none if any of it is not finite."""
    return field if all(map(math.isfinite, field)) else _NO_READING


# -- ROS bags ---------------------------------------------------------------------------


def read_rosbag(path: Path, mapping: Mapping) -> Recording:
    """A ROS 1 bag (or a ROS 2 bag directory) read through ``mapping``."""
    from rosbags.highlevel import AnyReader

    if not path.is_dir():  # a ROS 2 bag is a directory; rosbags checks its metadata
        check_file(path)
    topics = mapping.topics
    wanted = {v: k for k, v in topics.items()}
    try:
        with AnyReader([path]) as reader:
            present = {c.topic: c for c in reader.connections}
            for role, topic in topics.items():
                if topic not in present:
                    names = ", ".join(sorted(present)) or "none"
                    raise RecordingError(
                        f"{path}: no {role} topic {topic!r} in the bag (topics: {names})"
                    )
            expect = {
                "gps": "sensor_msgs/msg/NavSatFix",
                "imu": "sensor_msgs/msg/Imu",
                "odometry": "nav_msgs/msg/Odometry",
                "magnetic_field": "sensor_msgs/msg/MagneticField",
            }
            for role, topic in topics.items():
                got = present[topic].msgtype
                if got != expect[role]:
                    raise RecordingError(
                        f"{path}: topic {topic!r} is {got}, not {expect[role]} ({role})"
                    )
            connections = [present[t] for t in wanted]
            # A field that is not finite makes a sample the estimator refuses, as a
            # vehicle's would (counted, never a numpy warning).
            with np.errstate(over="ignore", invalid="ignore"):
                samples, start_ns = _bag_samples(reader, connections, wanted, mapping)
    except RecordingError:
        raise
    except Exception as exc:
        # rosbags' own errors (AnyReaderError, a truncated chunk, a bad record) and
        # what a damaged file makes its decoders raise: all one line for the user.
        raise RecordingError(
            f"{path}: not a readable ROS bag ({type(exc).__name__}: {exc})"
        ) from None
    _require_gps(samples, path)
    return Recording(
        source=str(path),
        kind="rosbag",
        samples=tuple(samples),
        start_unix_s=start_ns * 1e-9 if start_ns is not None else None,
        track_width_m=mapping.track_width_m,
    )


def _bag_samples(
    reader: Any, connections: list[Any], roles: dict[str, str], mapping: Mapping
) -> tuple[list[SensorSample], int | None]:
    imu_rot = mapping.imu_rotation
    mag_rot = mapping.mag_rotation
    base_from_imu = FLU_TO_FRD @ imu_rot  # back to ROS base_link axes (FLU)
    half_track = 0.5 * (mapping.track_width_m or 0.0)
    samples: list[SensorSample] = []
    start_ns: int | None = None
    left = right = 0.0
    last_odom_s: float | None = None
    last_twist = (0.0, 0.0)
    mag: tuple[float, float, float] = _NO_READING
    for connection, stamp_ns, raw in reader.messages(connections=connections):
        if start_ns is None:
            start_ns = stamp_ns
        t = (stamp_ns - start_ns) * 1e-9
        role = roles[connection.topic]
        msg: Any = reader.deserialize(raw, connection.msgtype)
        if role == "imu":
            w = imu_rot @ np.array(
                [msg.angular_velocity.x, msg.angular_velocity.y, msg.angular_velocity.z]
            )
            a = imu_rot @ np.array(
                [msg.linear_acceleration.x, msg.linear_acceleration.y, msg.linear_acceleration.z]
            )
            # ROS gives specific force with +g up (FLU); in FRD a level IMU reads −g down.
            if mapping.heading == "orientation":
                q = msg.orientation
                heading = _orientation_heading(q.x, q.y, q.z, q.w, base_from_imu)
                mag = _reading(_compass(heading - mapping.yaw_offset_rad))
            samples.append(
                ImuSample(
                    time_s=t,
                    gyro_x_radps=float(w[0]),
                    gyro_y_radps=float(w[1]),
                    gyro_z_radps=float(w[2]),
                    accel_x_mps2=float(a[0]),
                    accel_y_mps2=float(a[1]),
                    accel_z_mps2=float(a[2]),
                    mag_x_ga=mag[0],
                    mag_y_ga=mag[1],
                    mag_z_ga=mag[2],
                )
            )
        elif role == "magnetic_field":
            m = mag_rot @ np.array(
                [msg.magnetic_field.x, msg.magnetic_field.y, msg.magnetic_field.z]
            )
            mag = _reading((float(m[0]) * 1e4, float(m[1]) * 1e4, float(m[2]) * 1e4))  # T → G
        elif role == "odometry":
            v, wz = float(msg.twist.twist.linear.x), float(msg.twist.twist.angular.z)
            if last_odom_s is not None:
                dt = t - last_odom_s
                if 0.0 < dt < 1.0:
                    # Trapezoidal: each wheel's distance from the body's speed and turn rate.
                    v_mean = 0.5 * (v + last_twist[0])
                    w_mean = 0.5 * (wz + last_twist[1])
                    left += (v_mean - w_mean * half_track) * dt
                    right += (v_mean + w_mean * half_track) * dt
            last_odom_s, last_twist = t, (v, wz)
            samples.append(WheelSample(time_s=t, left_m=left, right_m=right))
        else:
            status = int(msg.status.status)
            lat, lon, alt = float(msg.latitude), float(msg.longitude), float(msg.altitude)
            fixed = status >= 0 and math.isfinite(lat + lon)
            accuracy = _navsatfix_accuracy(msg)
            samples.append(
                GpsSample(
                    time_s=t,
                    fix_type=GpsFixType.FIX_3D if fixed else GpsFixType.NO_FIX,
                    lat_deg=lat if fixed else 0.0,
                    lon_deg=lon if fixed else 0.0,
                    alt_m=alt if math.isfinite(alt) else 0.0,
                    vel_n_mps=0.0,
                    vel_e_mps=0.0,
                    hdop=99.99,  # a NavSatFix gives no dilution of precision
                    satellites=0,
                    velocity_valid=False,
                    h_acc_m=accuracy,
                )
            )
    return samples, start_ns


#: NavSatFix.COVARIANCE_TYPE_UNKNOWN: the covariance fields carry nothing.
_COVARIANCE_UNKNOWN = 0


def _navsatfix_accuracy(msg: Any) -> float:
    """The receiver's horizontal accuracy (one sigma per axis, m) from a NavSatFix's
    position covariance (ENU, row-major): the RMS of the east and north variances;
    0 (not reported) when the covariance is unknown or not a variance."""
    if int(msg.position_covariance_type) == _COVARIANCE_UNKNOWN:
        return 0.0
    east, north = float(msg.position_covariance[0]), float(msg.position_covariance[4])
    if not (east > 0.0 and north > 0.0 and math.isfinite(east + north)):
        return 0.0
    return math.sqrt(0.5 * (east + north))


def _orientation_heading(
    qx: float, qy: float, qz: float, qw: float, base_from_imu: NDArray[np.float64]
) -> float:
    """Heading (from north, clockwise) of the body's forward axis, from an ENU orientation."""
    norm = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
    if not norm > 0.0:
        return math.nan
    qx, qy, qz, qw = qx / norm, qy / norm, qz / norm, qw / norm
    world_from_imu = np.array(
        [
            [1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qz * qw), 2 * (qx * qz + qy * qw)],
            [2 * (qx * qy + qz * qw), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qx * qw)],
            [2 * (qx * qz - qy * qw), 2 * (qy * qz + qx * qw), 1 - 2 * (qx * qx + qy * qy)],
        ]
    )
    forward = world_from_imu @ base_from_imu.T @ np.array([1.0, 0.0, 0.0])
    # ENU: x east, y north; heading from north towards east.
    return math.atan2(float(forward[0]), float(forward[1]))


# -- CSV --------------------------------------------------------------------------------


def read_csv(path: Path, mapping: Mapping) -> Recording:
    """A CSV log with a header row, read through ``mapping``.

    When the mapping says that rows repeat the last fix between new ones
    (``repeats``, at ``rate_hz``), a fix is taken when its position changes; one
    unchanged for longer than 1.5 periods is reported again each period, as the
    receiver itself would report a frozen position.
    """
    cols = mapping.columns
    try:
        stream = files.open_text(path, "recording", limit_bytes=MAX_RECORDING_BYTES)
    except files.FileLoadError as exc:
        raise RecordingError(str(exc)) from None
    try:
        with stream as f:
            rows = csv.reader(f)
            header = next(rows, None)
            if header is None:
                raise RecordingError(f"{path}: empty file")
            header = [h.strip() for h in header]
            index: dict[str, int | list[int]] = {}
            for role, name in cols.items():
                names = name if isinstance(name, list) else [name]
                found = []
                for n in names:
                    if n not in header:
                        raise RecordingError(
                            f"{path}: no column {n!r} ({role}); the header has {', '.join(header)}"
                        )
                    found.append(header.index(n))
                index[role] = found if isinstance(name, list) else found[0]
            wanted = sorted(
                {i for v in index.values() for i in (v if isinstance(v, list) else [v])}
            )
            data = []
            lines: list[int] = []  # each data row's line in the file
            for line_no, row in enumerate(rows, start=2):
                if not row:
                    continue
                try:
                    data.append([float(row[i]) if row[i].strip() else math.nan for i in wanted])
                    lines.append(line_no)
                except (ValueError, IndexError):
                    raise RecordingError(
                        f"{path}, line {line_no}: not a number in a mapped column"
                    ) from None
    except UnicodeDecodeError:
        raise RecordingError(f"{path}: not a text CSV file") from None
    except OSError as exc:
        raise RecordingError(f"cannot read {path}: {exc.strerror or exc}") from None
    except csv.Error as exc:
        raise RecordingError(f"{path}: not a CSV file ({exc})") from None
    if not data:
        raise RecordingError(f"{path}: no data rows")
    table = np.array(data)
    col = {i: k for k, i in enumerate(wanted)}

    def column(role: str) -> NDArray[np.float64]:
        i = index[role]
        assert isinstance(i, int)
        return table[:, col[i]]

    def columns3(role: str) -> NDArray[np.float64]:
        i = index[role]
        assert isinstance(i, list)
        return table[:, [col[j] for j in i]]

    if "time" in index:
        times = column("time") * mapping.time_scale
        if not np.all(np.isfinite(times)) or np.any(np.diff(times) < 0.0):
            raise RecordingError(f"{path}: the time column must be finite and never go back")
        times = times - times[0]
    else:
        assert mapping.row_period_s is not None
        times = np.arange(len(table), dtype=np.float64) * mapping.row_period_s
    # A cell beyond float's range, or "inf", turns into a sample that is not finite,
    # which the estimator refuses as the vehicle's would (counted, never a warning).
    with np.errstate(over="ignore", invalid="ignore"):
        gyro = columns3("gyro") @ mapping.imu_rotation.T * mapping.gyro_scale
        accel = columns3("accel") @ mapping.imu_rotation.T * mapping.accel_scale
    if "mag" in index and mapping.heading == "magnetometer":
        with np.errstate(over="ignore", invalid="ignore"):
            mag = columns3("mag") @ mapping.mag_rotation.T
        # A row without a reading (a magnetometer slower than the IMU leaves its cells
        # empty, or one is not finite) has no compass reading: zero, as a board without
        # one sends, so that the row's gyro and accelerometer are still used; and it
        # does not scale the others.
        mag[~np.all(np.isfinite(mag), axis=1)] = 0.0
        peak = float(np.max(np.abs(mag))) if mag.size else 0.0
        if peak > 0.0:
            mag = mag * (_FIELD_GA / peak)  # raw counts: only the direction matters
    else:
        mag = np.zeros_like(gyro)
    lat, lon, alt = column("lat"), column("lon"), column("alt")
    # The receiver's reported accuracy: an empty cell or 0 is none reported.
    h_acc = np.nan_to_num(column("h_acc"), nan=0.0) if "h_acc" in index else np.zeros(len(table))
    if np.any(h_acc < 0.0) or not np.all(np.isfinite(h_acc)):
        bad = int(np.argmax((h_acc < 0.0) | ~np.isfinite(h_acc)))
        raise RecordingError(
            f"{path}, line {lines[bad]}: the h_acc column must be a non-negative number of metres"
        )
    # The receiver's velocity (north, east; m/s), when the log has it: an empty cell
    # is a fix without one.
    velocity = "vel_n" in index
    vel_n = column("vel_n") if velocity else np.full(len(table), math.nan)
    vel_e = column("vel_e") if velocity else np.full(len(table), math.nan)
    wheels = "wheel_left" in index
    left = column("wheel_left") if wheels else None
    right = column("wheel_right") if wheels else None
    samples: list[SensorSample] = []
    period = 1.0 / mapping.gps_rate_hz if mapping.gps_rate_hz else None
    last_fix: tuple[float, float, float] | None = None
    last_fix_s = -math.inf
    t_list = times.tolist()
    g_list, a_list, m_list = gyro.tolist(), accel.tolist(), mag.tolist()
    lat_l, lon_l, alt_l = lat.tolist(), lon.tolist(), alt.tolist()
    h_acc_l = h_acc.tolist()
    vn_l, ve_l = vel_n.tolist(), vel_e.tolist()
    for k, t in enumerate(t_list):
        g, a, m = g_list[k], a_list[k], m_list[k]
        samples.append(
            ImuSample(
                time_s=t,
                gyro_x_radps=g[0],
                gyro_y_radps=g[1],
                gyro_z_radps=g[2],
                accel_x_mps2=a[0],
                accel_y_mps2=a[1],
                accel_z_mps2=a[2],
                mag_x_ga=m[0],
                mag_y_ga=m[1],
                mag_z_ga=m[2],
            )
        )
        if left is not None and right is not None:
            samples.append(WheelSample(time_s=t, left_m=float(left[k]), right_m=float(right[k])))
        fix = (lat_l[k], lon_l[k], alt_l[k])
        valid = math.isfinite(fix[0] + fix[1]) and (fix[0], fix[1]) != (0.0, 0.0)
        has_velocity = valid and math.isfinite(vn_l[k] + ve_l[k])
        if mapping.gps_repeats and period is not None:
            changed = fix != last_fix
            if not changed and t - last_fix_s < 1.5 * period - 1e-9:
                continue
            if not changed:
                last_fix_s += period  # a frozen receiver reports again each period
            else:
                last_fix_s = t
            last_fix = fix
        samples.append(
            GpsSample(
                time_s=t,
                fix_type=GpsFixType.FIX_3D if valid else GpsFixType.NO_FIX,
                lat_deg=fix[0] if valid else 0.0,
                lon_deg=fix[1] if valid else 0.0,
                alt_m=fix[2] if math.isfinite(fix[2]) else 0.0,
                vel_n_mps=vn_l[k] if has_velocity else 0.0,
                vel_e_mps=ve_l[k] if has_velocity else 0.0,
                hdop=1.0 if valid else 99.99,
                satellites=0,
                velocity_valid=has_velocity,
                h_acc_m=h_acc_l[k] if valid else 0.0,
            )
        )
    _require_gps(samples, path)
    return Recording(
        source=str(path),
        kind="csv",
        samples=tuple(samples),
        start_unix_s=None,
        track_width_m=mapping.track_width_m,
    )


def _require_gps(samples: list[SensorSample], path: Path) -> None:
    if not any(isinstance(s, GpsSample) and s.fix_type >= GpsFixType.FIX_3D for s in samples):
        raise RecordingError(f"{path}: no GPS fix in the recording")
    if not any(isinstance(s, ImuSample) for s in samples):
        raise RecordingError(f"{path}: no IMU samples in the recording")
