"""Readers of real recordings and their mapping files, on excerpts of the shared data.

The excerpts (``tests/data/real/``, their README gives the sources: the Husky bag of
robot_localization's tests, BSD; a WID car drive, Nemec et al.) are read through the
bundled mappings and checked against what the recordings physically are: gravity on
the body's down axis, the gyro turning as the wheels do, the compass turning as the
gyro does, each row's units. Where a figure can be computed independently of the
reader (the raw CSV cells, the bag's own messages read with rosbags), it is, and the
two are compared. Then every malformed mapping and bad recording is refused with one
line that names what is wrong.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable
from pathlib import Path
from types import SimpleNamespace
from typing import Any, TypeVar

import numpy as np
import pytest
from numpy.typing import NDArray
from test_board_log import BEAT, FIX, IMU, board_frames, write_tlog

from autopilot.messages import GpsFixType, GpsSample, ImuSample, SensorSample, WheelSample
from sitl.recordings import Recording, RecordingError
from sitl.recordings.load import load_recording
from sitl.recordings.mapping import bundled_maps, load_mapping, parse_mapping
from sitl.recordings.readers import _bag_samples, read_csv, read_rosbag
from sitl.replay import ReplayOptions, replay

DATA = Path(__file__).parent / "data" / "real"
HUSKY = DATA / "husky_40s.bag"
CAR = DATA / "wid_car_trial00_3000.csv"
HUSKY_MAP = "husky-robot-localization"
CAR_MAP = "wid-car"
HUSKY_TRACK_M = 0.555
G_MPS2 = 9.80665


@pytest.fixture(scope="module")
def husky() -> Recording:
    return load_recording(HUSKY, HUSKY_MAP)


@pytest.fixture(scope="module")
def car() -> Recording:
    return load_recording(CAR, CAR_MAP)


@pytest.mark.slow
def test_a_ros2_bag_reads_as_the_ros1_bag_it_was_converted_from(
    husky: Recording, tmp_path: Path
) -> None:
    """rosbags' own converter writes the excerpt as a ROS 2 bag (a directory)."""
    from rosbags.convert import convert

    ros2 = tmp_path / "husky_ros2"
    convert([HUSKY], ros2, "sqlite3", 8, None, "file", None, None, (), (), (), ())
    assert ros2.is_dir() and (ros2 / "metadata.yaml").is_file()
    again = load_recording(ros2, HUSKY_MAP)
    assert again.kind == "rosbag"
    assert again.samples == husky.samples
    assert again.start_unix_s == husky.start_unix_s


S = TypeVar("S", bound=SensorSample)


def of_type(recording: Recording, kind: type[S]) -> list[S]:
    return [s for s in recording.samples if isinstance(s, kind)]


def times(samples: list[Any]) -> NDArray[np.float64]:
    return np.array([s.time_s for s in samples])


def compass_heading_rad(s: ImuSample) -> float:
    """The heading a compass reading gives (ψ = atan2(−m_y, m_x), FRD body axes)."""
    return math.atan2(-s.mag_y_ga, s.mag_x_ga)


def per_bin(t: NDArray[np.float64], cumulative: NDArray[np.float64], width_s: float) -> Any:
    """The change of a cumulative quantity over consecutive bins of ``width_s``."""
    edges = np.arange(0.0, t[-1], width_s)
    return np.diff(np.interp(edges, t, cumulative))


def integrated(t: NDArray[np.float64], rate: NDArray[np.float64]) -> NDArray[np.float64]:
    """∫ rate dt from the first sample, each rate held until the next sample."""
    return np.concatenate([[0.0], np.cumsum(rate[:-1] * np.diff(t))])


def bag_messages(topic: str) -> list[tuple[float, Any]]:
    """The excerpt's messages on ``topic`` read with rosbags itself: (receive time, message)."""
    from rosbags.highlevel import AnyReader

    out: list[tuple[float, Any]] = []
    with AnyReader([HUSKY]) as reader:
        start = reader.start_time
        connections = [c for c in reader.connections if c.topic == topic]
        for connection, stamp_ns, raw in reader.messages(connections=connections):
            out.append(((stamp_ns - start) * 1e-9, reader.deserialize(raw, connection.msgtype)))
    return out


# -- the Husky bag -----------------------------------------------------------------------


def test_the_husky_excerpt_has_its_topics_at_their_rates(husky: Recording) -> None:
    assert husky.kind == "rosbag" and husky.source == str(HUSKY)
    assert husky.track_width_m == HUSKY_TRACK_M
    assert husky.start_unix_s == pytest.approx(1432235498.025, abs=1e-3)  # 2015-05-21
    all_t = times(list(husky.samples))
    assert all_t[0] == 0.0 and np.all(np.diff(all_t) >= 0.0)
    assert 39.9 < all_t[-1] < 40.0
    imu, wheels = of_type(husky, ImuSample), of_type(husky, WheelSample)
    gps = of_type(husky, GpsSample)
    assert (len(imu), len(wheels), len(gps)) == (1201, 400, 100)
    for samples, rate_hz in ((imu, 30.0), (wheels, 10.0), (gps, 2.5)):
        assert 1.0 / float(np.median(np.diff(times(samples)))) == pytest.approx(rate_hz, rel=0.02)
    assert all(g.fix_type == GpsFixType.FIX_3D and not g.velocity_valid for g in gps)
    assert all(g.hdop == 99.99 for g in gps)  # a NavSatFix reports no dilution


def test_the_husky_fixes_report_the_accuracy_of_their_covariance(husky: Recording) -> None:
    """A NavSatFix's position covariance is the receiver's accuracy (σ per axis, m)."""
    raw = bag_messages("/fix")
    gps = of_type(husky, GpsSample)
    assert len(raw) == len(gps)
    for (_, msg), fix in zip(raw, gps, strict=True):
        assert msg.position_covariance_type != 0  # the receiver's covariance is known
        cov = msg.position_covariance
        assert fix.h_acc_m == pytest.approx(math.sqrt(0.5 * (cov[0] + cov[4])), rel=1e-12)
    assert 0.5 < min(g.h_acc_m for g in gps) <= max(g.h_acc_m for g in gps) < 2.0


def test_the_husky_imu_reads_gravity_on_body_z_down(husky: Recording) -> None:
    accel = np.array(
        [[s.accel_x_mps2, s.accel_y_mps2, s.accel_z_mps2] for s in of_type(husky, ImuSample)]
    )
    mean = accel.mean(axis=0)
    # Forward-right-down: a level IMU's specific force points up, so z reads −g.
    assert mean[2] == pytest.approx(-9.8, abs=0.2)
    assert abs(mean[0]) < 0.3 and abs(mean[1]) < 0.3


def test_the_husky_gyro_turns_as_the_wheels_do_with_frd_signs(husky: Recording) -> None:
    imu, wheels = of_type(husky, ImuSample), of_type(husky, WheelSample)
    imu_t, wheel_t = times(imu), times(wheels)
    gyro_turn = per_bin(imu_t, integrated(imu_t, np.array([s.gyro_z_radps for s in imu])), 2.0)
    # The wheels' turn is left-positive (right wheel ahead); FRD z is down, so a left
    # turn is a negative yaw rate.
    left_turn = np.array([(w.right_m - w.left_m) / HUSKY_TRACK_M for w in wheels])
    wheel_turn = per_bin(wheel_t, left_turn, 2.0)
    assert wheel_turn[0] > 0.1 and gyro_turn[0] < -0.1  # the first 2 s turn left
    assert np.corrcoef(gyro_turn, wheel_turn)[0, 1] < -0.9
    slope = np.polyfit(wheel_turn, gyro_turn, 1)[0]
    assert -1.3 < slope < -0.8


def test_the_husky_compass_is_the_imus_orientation(husky: Recording) -> None:
    imu = of_type(husky, ImuSample)
    # A horizontal vector of constant strength: only its direction is the heading.
    assert all(s.mag_z_ga == 0.0 for s in imu)
    assert np.hypot([s.mag_x_ga for s in imu], [s.mag_y_ga for s in imu]) == pytest.approx(0.2)
    # Independently: the mount (imu_link → base_link: roll +90°, yaw −90°) puts the
    # body's forward axis on the IMU's −z; the ENU orientation rotates it into the
    # world, and the heading is from north towards east.
    messages = bag_messages("/imu/data")
    assert len(messages) == len(imu)
    expected = []
    for _, msg in messages:
        q = msg.orientation
        u = np.array([q.x, q.y, q.z]) / math.sqrt(q.x**2 + q.y**2 + q.z**2 + q.w**2)
        w = q.w / math.sqrt(q.x**2 + q.y**2 + q.z**2 + q.w**2)
        v = np.array([0.0, 0.0, -1.0])
        f = v + 2.0 * w * np.cross(u, v) + 2.0 * np.cross(u, np.cross(u, v))  # q v q*
        expected.append(math.atan2(f[0], f[1]))
    # The mapping's yaw offset (robot_localization's yaw_offset) turns it as the package does.
    offset_rad = load_mapping(HUSKY_MAP).yaw_offset_rad
    got = np.array([compass_heading_rad(s) for s in imu])
    diff = (got - np.array(expected) + offset_rad + math.pi) % (2 * math.pi) - math.pi
    assert np.max(np.abs(diff)) < 1e-9
    # Physically: the compass turns as the gyro does (FRD z down: clockwise positive).
    imu_t = times(imu)
    compass_turn = per_bin(imu_t, np.unwrap(got), 2.0)
    gyro_turn = per_bin(imu_t, integrated(imu_t, np.array([s.gyro_z_radps for s in imu])), 2.0)
    assert np.corrcoef(compass_turn, gyro_turn)[0, 1] > 0.9
    assert 0.8 < np.polyfit(gyro_turn, compass_turn, 1)[0] < 1.2


def test_the_husky_wheel_distances_come_from_the_odometry_and_the_track_width(
    husky: Recording,
) -> None:
    wheels = of_type(husky, WheelSample)
    odometry = bag_messages("/husky_velocity_controller/odom")
    assert len(odometry) == len(wheels)
    assert times(wheels) == pytest.approx([t for t, _ in odometry], abs=1e-9)
    t = np.array([t for t, _ in odometry])
    v = np.array([m.twist.twist.linear.x for _, m in odometry])
    w = np.array([m.twist.twist.angular.z for _, m in odometry])
    # The body's distance and turn, by the trapezoid rule over the odometry's twists.
    distance = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t))])
    turn = np.concatenate([[0.0], np.cumsum(0.5 * (w[1:] + w[:-1]) * np.diff(t))])
    left = np.array([s.left_m for s in wheels])
    right = np.array([s.right_m for s in wheels])
    assert (left + right) / 2.0 == pytest.approx(distance, abs=1e-9)
    assert (right - left) / HUSKY_TRACK_M == pytest.approx(turn, abs=1e-9)
    assert 30.0 < distance[-1] < 45.0  # it drove about 36 m in these 40 s


# -- the car CSV -------------------------------------------------------------------------


def csv_rows(path: Path = CAR) -> list[dict[str, float]]:
    with path.open(newline="", encoding="utf-8") as f:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]


def test_the_car_rows_are_imu_samples_10_ms_apart(car: Recording) -> None:
    assert car.kind == "csv" and car.source == str(CAR)
    assert car.start_unix_s is None and car.track_width_m is None
    imu = of_type(car, ImuSample)
    assert len(imu) == 3000
    # The Timestamp column counts 0.1 a row; the mapping's row period is the true 10 ms.
    assert times(imu) == pytest.approx(np.arange(3000) * 0.01, abs=1e-9)
    assert not of_type(car, WheelSample)


def test_the_car_units_and_axes_become_si_and_frd(car: Recording) -> None:
    rows = csv_rows()
    imu = of_type(car, ImuSample)
    d = math.pi / 180.0
    for row, s in zip(rows, imu, strict=True):
        # Gyro in deg/s and accelerometer in g, x forward, y left, z up.
        assert (s.gyro_x_radps, s.gyro_y_radps, s.gyro_z_radps) == pytest.approx(
            (row["Gyro_X"] * d, -row["Gyro_Y"] * d, -row["Gyro_Z"] * d)
        )
        assert (s.accel_x_mps2, s.accel_y_mps2, s.accel_z_mps2) == pytest.approx(
            (row["Acc_X"] * G_MPS2, -row["Acc_Y"] * G_MPS2, -row["Acc_Z"] * G_MPS2)
        )
        # The magnetometer (y forward, x right, z up) gives the dataset's own heading.
        heading = math.atan2(-row["Magn_X"], row["Magn_Y"])
        diff = compass_heading_rad(s) - heading
        assert abs((diff + math.pi) % (2 * math.pi) - math.pi) < 1e-9
    at_rest = np.array([s.accel_z_mps2 for s in imu[:900]])
    assert float(np.mean(at_rest)) == pytest.approx(-9.8, abs=0.15)


@pytest.mark.slow
def test_the_car_gps_rows_are_collapsed_and_a_frozen_fix_repeats_at_5_hz(car: Recording) -> None:
    rows = csv_rows()
    cells = [(r["Lat_GNSS"], r["Long_GNSS"], r["Height_GNSS"]) for r in rows]
    changes = [k * 0.01 for k in range(len(cells)) if k == 0 or cells[k] != cells[k - 1]]
    gps = of_type(car, GpsSample)
    assert 100 < len(gps) < 200  # one sample a new fix (about 5 Hz), not one a row
    assert all(g.fix_type == GpsFixType.FIX_3D and not g.velocity_valid for g in gps)
    fixes = [(g.lat_deg, g.lon_deg, g.alt_m) for g in gps]
    new = [g.time_s for k, g in enumerate(gps) if k == 0 or fixes[k] != fixes[k - 1]]
    assert new == pytest.approx(changes, abs=1e-9)  # every new fix at the row it came in
    # A fix the rows hold for longer than 1.5 periods (the car at rest) is reported
    # again each 0.2 s, as the receiver itself reports a frozen position.
    repeats = [
        (gps[k].time_s - gps[k - 1].time_s, fixes[k - 1] == fixes[k - 2])
        for k in range(2, len(gps))
        if fixes[k] == fixes[k - 1]
    ]
    assert len(repeats) > 20
    for gap_s, follows_a_repeat in repeats:
        assert gap_s == pytest.approx(0.2 if follows_a_repeat else 0.3, abs=1e-6)
    # The longest hold, 1.2 s from 1.24 s: five reports of the same position.
    held = [g.time_s for g in gps if 1.24 <= g.time_s < 2.44]
    assert held == pytest.approx([1.24, 1.54, 1.74, 1.94, 2.14, 2.34])
    assert len({(g.lat_deg, g.lon_deg) for g in gps if 1.24 <= g.time_s < 2.44}) == 1


def with_accuracy_column(tmp: Path, cell: Callable[[int], str]) -> Path:
    """The car excerpt with an ``HAcc`` column: ``cell(k)`` in data row k."""
    rows = CAR.read_text(encoding="utf-8").splitlines()
    out = [rows[0] + ",HAcc"] + [f"{line},{cell(k)}" for k, line in enumerate(rows[1:])]
    path = tmp / "hacc.csv"
    path.write_text("\n".join(out) + "\n", encoding="utf-8")
    return path


def test_a_csv_accuracy_column_is_each_fixs_reported_accuracy(
    tmp_path: Path, car: Recording
) -> None:
    # Rows before 10 s report 0.4 m, after it blanks: no accuracy reported.
    path = with_accuracy_column(tmp_path, lambda k: "0.4" if k < 1000 else "")
    gps_table = {**csv_mapping()["gps"], "h_acc": "HAcc", "repeats": True}
    recording = read_csv(path, parse_mapping(csv_mapping(gps=gps_table), name="m"))
    gps = of_type(recording, GpsSample)
    assert [g.time_s for g in gps] == [g.time_s for g in of_type(car, GpsSample)]
    assert all(g.h_acc_m == (0.4 if g.time_s < 10.0 else 0.0) for g in gps)
    assert any(g.time_s >= 10.0 for g in gps)
    # Without the column, no accuracy is reported: what every producer gave before.
    assert all(g.h_acc_m == 0.0 for g in of_type(car, GpsSample))


def test_a_negative_accuracy_cell_is_refused_with_its_line(tmp_path: Path) -> None:
    path = with_accuracy_column(tmp_path, lambda k: "-1" if k == 41 else "0.5")
    gps_table = {**csv_mapping()["gps"], "h_acc": "HAcc"}
    with pytest.raises(RecordingError, match="line 43: the h_acc column must be a non-negative"):
        read_csv(path, parse_mapping(csv_mapping(gps=gps_table), name="m"))


def with_velocity_columns(tmp: Path, cell: Callable[[int], str]) -> Path:
    """The car excerpt with ``VelN`` and ``VelE`` columns: ``cell(k)`` is data row k's
    two cells, separated by a comma."""
    rows = CAR.read_text(encoding="utf-8").splitlines()
    out = [rows[0] + ",VelN,VelE"] + [f"{line},{cell(k)}" for k, line in enumerate(rows[1:])]
    path = tmp / "vel.csv"
    path.write_text("\n".join(out) + "\n", encoding="utf-8")
    return path


def test_csv_velocity_columns_are_each_fixs_gps_velocity(tmp_path: Path, car: Recording) -> None:
    # Rows before 10 s have no velocity (empty cells), after it 1.5 m/s north, 0.5 west.
    path = with_velocity_columns(tmp_path, lambda k: "," if k < 1000 else "1.5,-0.5")
    gps_table = {**csv_mapping()["gps"], "vel_n": "VelN", "vel_e": "VelE", "repeats": True}
    recording = read_csv(path, parse_mapping(csv_mapping(gps=gps_table), name="m"))
    gps = of_type(recording, GpsSample)
    assert [g.time_s for g in gps] == [g.time_s for g in of_type(car, GpsSample)]
    before = [g for g in gps if g.time_s < 10.0]
    after = [g for g in gps if g.time_s >= 10.0]
    assert before and after
    assert all(not g.velocity_valid and (g.vel_n_mps, g.vel_e_mps) == (0.0, 0.0) for g in before)
    assert all(g.velocity_valid and (g.vel_n_mps, g.vel_e_mps) == (1.5, -0.5) for g in after)


def test_a_velocity_column_needs_its_pair() -> None:
    gps_table = {**csv_mapping()["gps"], "vel_n": "VelN"}
    with pytest.raises(RecordingError, match="vel_n and vel_e come together"):
        parse_mapping(csv_mapping(gps=gps_table), name="m")


def test_a_magnetometer_slower_than_the_imu_leaves_the_rows_between_its_readings_usable(
    tmp_path: Path, car: Recording
) -> None:
    """A log that writes the magnetometer at a tenth of the IMU's rate leaves its cells
    empty in between: those rows have no compass reading, and their gyro and
    accelerometer are as good as any (they were NaN compass readings, and the EKF
    refused nine IMU samples in ten: 0.20 m off the car's RTK fixes, not 0.05)."""
    rows = CAR.read_text(encoding="utf-8").splitlines()
    header = rows[0].split(",")
    mag = [header.index(c) for c in ("Magn_X", "Magn_Y", "Magn_Z")]
    out = [rows[0]]
    for k, line in enumerate(rows[1:]):
        cells = line.split(",")
        if k % 10:
            for i in mag:
                cells[i] = ""
        out.append(",".join(cells))
    path = tmp_path / "sparse_mag.csv"
    path.write_text("\n".join(out) + "\n", encoding="utf-8")
    sparse = load_recording(path, CAR_MAP)
    imu = of_type(sparse, ImuSample)
    assert len(imu) == len(of_type(car, ImuSample))
    assert all(math.isfinite(s.mag_x_ga + s.mag_y_ga + s.mag_z_ga) for s in imu)
    assert sum((s.mag_x_ga, s.mag_y_ga) != (0.0, 0.0) for s in imu) == len(imu) // 10
    full = replay(car, ReplayOptions()).metrics["ekf_ref_rmse_m"]
    thinned = replay(sparse, ReplayOptions()).metrics["ekf_ref_rmse_m"]
    assert thinned < 1.5 * full + 0.02, (thinned, full)  # type: ignore[operator]


def test_a_magnetometer_cell_that_is_not_finite_loses_only_its_own_row(
    tmp_path: Path, car: Recording
) -> None:
    """One Magn_X cell "inf" in the car excerpt: that row has no compass reading and
    every other row reads the same heading as before (the raw counts are scaled by the
    largest finite reading, not by an infinite one that zeroes them all)."""
    rows = CAR.read_text(encoding="utf-8").splitlines()
    mag_x = rows[0].split(",").index("Magn_X")
    cells = rows[100].split(",")
    cells[mag_x] = "inf"
    rows[100] = ",".join(cells)
    path = tmp_path / "inf_mag.csv"
    path.write_text("\n".join(rows) + "\n", encoding="utf-8")
    broken, clean = of_type(load_recording(path, CAR_MAP), ImuSample), of_type(car, ImuSample)
    assert len(broken) == len(clean)
    heading = [
        (round(math.atan2(-s.mag_y_ga, s.mag_x_ga), 9), (s.mag_x_ga, s.mag_y_ga) == (0.0, 0.0))
        for s in broken
    ]
    assert heading[99] == (0.0, True)
    assert heading[:99] + heading[100:] == [
        (round(math.atan2(-s.mag_y_ga, s.mag_x_ga), 9), False) for s in clean[:99] + clean[100:]
    ]


class _FakeBag:
    """Stands in for rosbags' reader in a unit test of _bag_samples: the messages as
    they stand, each already deserialised."""

    def __init__(self, messages: list[tuple[str, float, Any]]) -> None:
        self.items = [
            (SimpleNamespace(topic=topic, msgtype=""), int(t * 1e9), msg)
            for topic, t, msg in messages
        ]

    def messages(self, connections: list[Any]) -> list[tuple[Any, int, Any]]:
        return self.items

    def deserialize(self, raw: Any, msgtype: str) -> Any:
        return raw


def _vec(x: float, y: float, z: float) -> SimpleNamespace:
    return SimpleNamespace(x=x, y=y, z=z)


@pytest.mark.parametrize("heading", ["orientation", "magnetometer"])
def test_a_bag_compass_reading_that_is_not_finite_leaves_its_imu_samples_usable(
    heading: str,
) -> None:
    """A NaN orientation (or magnetic field) in a bag: the IMU samples it would have
    given a heading keep their gyro and accelerometer and read no compass, as the CSV
    reader's empty cells do, and a good reading after it is read again."""
    topics = {"gps": "/fix", "imu": "/imu"}
    if heading == "magnetometer":
        topics["magnetic_field"] = "/mag"
    mapping = parse_mapping(rosbag_mapping(topics=topics, imu={"heading": heading}), name="unit")
    nan, level = math.nan, SimpleNamespace(x=0.0, y=0.0, z=0.0, w=1.0)
    broken = SimpleNamespace(x=nan, y=nan, z=nan, w=nan)

    def imu(t: float, q: SimpleNamespace) -> tuple[str, float, Any]:
        msg = SimpleNamespace(
            angular_velocity=_vec(0.0, 0.0, 0.1),
            linear_acceleration=_vec(0.0, 0.0, 9.8),
            orientation=q,
        )
        return ("/imu", t, msg)

    def mag(t: float, x: float) -> tuple[str, float, Any]:
        return ("/mag", t, SimpleNamespace(magnetic_field=_vec(x, 0.0, -4e-5)))

    if heading == "orientation":
        messages = [imu(0.0, broken), imu(0.01, level)]
    else:
        messages = [mag(0.0, nan), imu(0.0, level), mag(0.005, 2e-5), imu(0.01, level)]
    samples, _ = _bag_samples(_FakeBag(messages), [], {v: k for k, v in topics.items()}, mapping)
    first, second = (s for s in samples if isinstance(s, ImuSample))
    assert (first.mag_x_ga, first.mag_y_ga, first.mag_z_ga) == (0.0, 0.0, 0.0)
    assert math.isfinite(first.gyro_z_radps) and first.gyro_z_radps != 0.0
    assert abs(first.accel_z_mps2) == abs(second.accel_z_mps2) == pytest.approx(9.8)
    assert math.hypot(second.mag_x_ga, second.mag_y_ga) > 0.1


# -- mapping files -----------------------------------------------------------------------


def rosbag_mapping(**changes: Any) -> dict[str, Any]:
    data: dict[str, Any] = {
        "format": "rosbag",
        "track_width_m": HUSKY_TRACK_M,
        "topics": {
            "gps": "/fix",
            "imu": "/imu/data",
            "odometry": "/husky_velocity_controller/odom",
        },
        "imu": {"mount_rpy_deg": [90.0, 0.0, -90.0], "heading": "orientation"},
    }
    data.update(changes)
    return data


def csv_mapping(**changes: Any) -> dict[str, Any]:
    data: dict[str, Any] = {
        "format": "csv",
        "row_period_s": 0.01,
        "gps": {"lat": "Lat_GNSS", "lon": "Long_GNSS", "alt": "Height_GNSS", "rate_hz": 5.0},
        "imu": {
            "gyro": ["Gyro_X", "Gyro_Y", "Gyro_Z"],
            "gyro_unit": "deg/s",
            "accel": ["Acc_X", "Acc_Y", "Acc_Z"],
            "accel_unit": "g",
            "axes": ["+x", "-y", "-z"],
        },
    }
    data.update(changes)
    return data


def test_the_bundled_mappings_load_by_name_and_match_the_hand_made_ones() -> None:
    assert set(bundled_maps()) == {HUSKY_MAP, CAR_MAP}
    husky_map, car_map = load_mapping(HUSKY_MAP), load_mapping(CAR_MAP)
    made = parse_mapping(rosbag_mapping(), name="made")
    assert np.allclose(husky_map.imu_rotation, made.imu_rotation, atol=1e-12)
    assert husky_map.topics == made.topics and husky_map.heading == "orientation"
    assert car_map.format == "csv" and car_map.gps_repeats and car_map.gps_rate_hz == 5.0
    assert car_map.gyro_scale == pytest.approx(math.pi / 180.0)
    assert car_map.accel_scale == G_MPS2


def csv_imu(**changes: Any) -> dict[str, Any]:
    """The car mapping with its [imu] table changed."""
    return csv_mapping(imu={**csv_mapping()["imu"], **changes})


#: Each malformed mapping, and what its error must say.
BAD_MAPPINGS: dict[str, tuple[dict[str, Any], str]] = {
    "an unknown key": (rosbag_mapping(vehicle="husky"), "unknown key 'vehicle'"),
    "an unknown [imu] key": (
        rosbag_mapping(imu={"mount_rpy_deg": [0, 0, 0], "gain": 2}),
        r"\[imu\]: unknown key 'gain'",
    ),
    "an unknown topic role": (
        rosbag_mapping(topics={"gps": "/fix", "imu": "/imu", "lidar": "/scan"}),
        r"\[topics\]: unknown key 'lidar'",
    ),
    "an unknown format": (rosbag_mapping(format="mcap"), "format must be one of rosbag, csv"),
    "an axis used twice": (csv_imu(axes=["+x", "+x", "-z"]), "each axis must be used once"),
    "an unsigned axis": (csv_imu(axes=["x", "-y", "-z"]), "'x' is not a signed axis"),
    "two axes": (csv_imu(axes=["+x", "-y"]), "three signed axes"),
    "bad magnetometer axes": (csv_imu(mag_axes=["+q", "+x", "-z"]), r"mag_axes: '\+q'"),
    "a mount and axes": (
        rosbag_mapping(imu={"mount_rpy_deg": [0, 0, 0], "axes": ["+x", "+y", "+z"]}),
        "mount_rpy_deg or axes, not both",
    ),
    "a mount of two angles": (
        rosbag_mapping(imu={"mount_rpy_deg": [0, 90]}),
        r"\[roll, pitch, yaw\]",
    ),
    "no GPS topic": (rosbag_mapping(topics={"imu": "/imu/data"}), r"\[topics\]: no gps topic"),
    "no IMU topic": (rosbag_mapping(topics={"gps": "/fix"}), r"\[topics\]: no imu topic"),
    "no [topics]": (rosbag_mapping(topics=None), r"no \[topics\] table"),
    "an empty topic": (
        rosbag_mapping(topics={"gps": "", "imu": "/imu/data"}),
        "gps must be a non-empty string",
    ),
    "odometry without a track": (rosbag_mapping(track_width_m=None), "needs track_width_m"),
    "a negative track": (rosbag_mapping(track_width_m=-0.5), "track_width_m must be positive"),
    "an unknown heading": (rosbag_mapping(imu={"heading": "sun"}), "heading must be one of"),
    "no latitude column": (
        csv_mapping(gps={"lon": "Long_GNSS", "alt": "Height_GNSS"}),
        r"\[gps\]: no lat column",
    ),
    "an accuracy column that is not a name": (
        csv_mapping(gps={"lat": "a", "lon": "b", "alt": "c", "h_acc": 0.5}),
        r"\[gps\] h_acc must be a non-empty string",
    ),
    "gyro of two columns": (csv_imu(gyro=["Gyro_X", "Gyro_Y"]), "list of three column names"),
    "an unknown gyro unit": (csv_imu(gyro_unit="rpm"), "gyro_unit must be one of"),
    "an unknown accel unit": (csv_imu(accel_unit="ft/s2"), "accel_unit must be one of"),
    "repeats without a rate": (
        csv_mapping(gps={"lat": "a", "lon": "b", "alt": "c", "repeats": True}),
        "repeats needs rate_hz",
    ),
    "no time and no row period": (
        csv_mapping(row_period_s=None),
        r"give \[time\] column or row_period_s",
    ),
    "a time column and a row period": (
        csv_mapping(time={"column": "Timestamp"}),
        r"give \[time\] column or row_period_s",
    ),
    "one wheel": (csv_mapping(wheels={"left": "L"}), r"\[wheels\]: no right column"),
    "orientation from a CSV": (csv_imu(heading="orientation"), "'orientation' is for ROS bags"),
}


@pytest.mark.parametrize("case", list(BAD_MAPPINGS))
def test_a_malformed_mapping_is_refused_in_one_line(case: str) -> None:
    data, message = BAD_MAPPINGS[case]
    data = {k: v for k, v in data.items() if v is not None}
    with pytest.raises(RecordingError, match=message) as raised:
        parse_mapping(data, name="m.toml")
    assert str(raised.value).startswith("mapping m.toml") and "\n" not in str(raised.value)


def test_a_mapping_file_that_is_not_there_or_not_toml_is_refused(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match="no mapping file 'husky' and no bundled mapping"):
        load_mapping("husky")
    bad = tmp_path / "bad.toml"
    bad.write_text('format = "rosbag\n', encoding="utf-8")
    with pytest.raises(RecordingError, match="not valid TOML"):
        load_mapping(str(bad))


def test_a_topic_the_bag_does_not_have_is_named_with_the_topics_it_has() -> None:
    mapping = parse_mapping(
        rosbag_mapping(topics={"gps": "/gps/fix", "imu": "/imu/data"}), name="m"
    )
    with pytest.raises(RecordingError, match="no gps topic '/gps/fix' in the bag") as raised:
        read_rosbag(HUSKY, mapping)
    assert "/husky_velocity_controller/odom" in str(raised.value)


def test_a_topic_of_another_message_type_is_refused() -> None:
    mapping = parse_mapping(rosbag_mapping(topics={"gps": "/fix", "imu": "/fix"}), name="m")
    with pytest.raises(
        RecordingError, match="'/fix' is sensor_msgs/msg/NavSatFix, not sensor_msgs/msg/Imu"
    ):
        read_rosbag(HUSKY, mapping)


def test_a_column_the_csv_does_not_have_is_named_with_the_header() -> None:
    gps = {"lat": "Latitude", "lon": "Long_GNSS", "alt": "Height_GNSS"}
    mapping = parse_mapping(csv_mapping(gps=gps), name="m")
    with pytest.raises(
        RecordingError, match="no column 'Latitude' \\(lat\\); the header has Timestamp"
    ):
        read_csv(CAR, mapping)


# -- bad recordings ----------------------------------------------------------------------


def without_fixes(tmp: Path) -> Path:
    """The car excerpt with every GPS cell blank (a receiver that never fixed)."""
    rows = CAR.read_text(encoding="utf-8").splitlines()
    out = [rows[0]]
    for line in rows[1:]:
        cells = line.split(",")
        cells[1:4] = ["", "", ""]
        out.append(",".join(cells))
    path = tmp / "no_fix.csv"
    path.write_text("\n".join(out) + "\n", encoding="utf-8")
    return path


def truncated_bag(tmp: Path) -> Path:
    data = HUSKY.read_bytes()
    path = tmp / "truncated.bag"
    path.write_bytes(data[: len(data) // 2])
    return path


def another_vehicles_log(tmp: Path) -> Path:
    """A .tlog of an autopilot's own messages (component 1), not a board's."""
    return write_tlog(tmp / "autopilot.tlog", board_frames(BEAT, IMU, FIX, IMU, component=1))


def empty(tmp: Path, name: str) -> Path:
    (tmp / name).write_bytes(b"")
    return tmp / name


def a_directory(tmp: Path, name: str) -> Path:
    (tmp / name).mkdir()
    return tmp / name


def text_csv(tmp: Path) -> Path:
    (tmp / "t.csv").write_text("a,b\n1,2\n", encoding="utf-8")
    return tmp / "t.csv"


#: Each bad recording: how to make it, the mapping it is read with, what the error says.
BAD_RECORDINGS: dict[str, tuple[Callable[[Path], Path], str | None, str]] = {
    "a truncated bag": (truncated_bag, HUSKY_MAP, "not a readable ROS bag"),
    "a CSV with no GPS fix": (without_fixes, CAR_MAP, "no GPS fix in the recording"),
    "another vehicle's board log": (another_vehicles_log, None, "not a board log: no .* board"),
    "a directory as a CSV": (lambda tmp: a_directory(tmp, "d.csv"), CAR_MAP, "is a directory"),
    "a directory as a bag": (lambda tmp: a_directory(tmp, "d.bag"), HUSKY_MAP, "not a readable"),
    "a directory as a board log": (lambda tmp: a_directory(tmp, "d.tlog"), None, "is a directory"),
    "an empty bag": (lambda tmp: empty(tmp, "e.bag"), HUSKY_MAP, "empty file"),
    "an empty CSV": (lambda tmp: empty(tmp, "e.csv"), CAR_MAP, "empty file"),
    "an empty board log": (lambda tmp: empty(tmp, "e.tlog"), None, "empty, not a board log"),
    "a CSV of other columns": (text_csv, CAR_MAP, "no column 'Lat_GNSS'"),
    "a missing file": (lambda tmp: tmp / "nothing.bag", HUSKY_MAP, "cannot read"),
    "a bag without a mapping": (lambda tmp: HUSKY, None, "needs --map"),
    "a board log with a mapping": (another_vehicles_log, CAR_MAP, "needs no --map"),
}


@pytest.mark.parametrize("case", list(BAD_RECORDINGS))
def test_a_bad_recording_is_refused_in_one_line(tmp_path: Path, case: str) -> None:
    make, mapping, message = BAD_RECORDINGS[case]
    path = make(tmp_path)
    with pytest.raises(RecordingError, match=message) as raised:
        load_recording(path, mapping)
    assert "\n" not in str(raised.value)


def test_a_csv_whose_fix_comes_late_keeps_its_imu_from_the_first_row(tmp_path: Path) -> None:
    """Rows before the first fix are IMU samples and no-fix GPS, not an error."""
    rows = CAR.read_text(encoding="utf-8").splitlines()
    late = [rows[0]]
    for k, line in enumerate(rows[1:]):
        cells = line.split(",")
        if k < 500:
            cells[1:3] = ["0.0", "0.0"]
        late.append(",".join(cells))
    path = tmp_path / "late.csv"
    path.write_text("\n".join(late) + "\n", encoding="utf-8")
    recording = load_recording(path, CAR_MAP)
    gps = of_type(recording, GpsSample)
    first_fix = next(g for g in gps if g.fix_type == GpsFixType.FIX_3D)
    assert first_fix.time_s == pytest.approx(5.0)
    assert all(g.fix_type == GpsFixType.NO_FIX for g in gps if g.time_s < 5.0)
    assert len(of_type(recording, ImuSample)) == 3000
    assert first_fix.lat_deg == pytest.approx(32.7574, abs=1e-4)
