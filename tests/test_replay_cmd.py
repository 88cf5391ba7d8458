"""Tests of ``rover replay`` (:mod:`rover.replay_cmd`) through ``rover.cli.main``.

Each recording kind is replayed end to end: the two real excerpts of
``tests/data/real/`` (their README gives the sources) and a board log that a
simulated drive recorded in lockstep. Then the options (outages, a seeded GPS
error, parameters, a reference file) and every bad input, which must be one line
on stderr and exit code 2, never a traceback.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import warnings
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from samples import gps_fix, level_imu
from test_board_log import BEAT, FIX, IMU, board_frames, drive, scenario, write_tlog

from autopilot.angles import wrap_pi
from autopilot.geodesy import GeoPoint, LocalFrame
from autopilot.messages import GpsSample, ImuSample
from rover.cli import main
from sitl.mavlink_sitl import LockstepSitl
from sitl.recordings import Recording, RecordingError
from sitl.recordings.load import load_recording
from sitl.replay import ReplayOptions, Track, _heading_against_course, replay
from sitl.replay_report import TRACK_COLUMNS, event_kind

DATA = Path(__file__).parent / "data" / "real"
HUSKY = DATA / "husky_40s.bag"
CAR = DATA / "wid_car_trial00_3000.csv"
HUSKY_MAP = "husky-robot-localization"
CAR_MAP = "wid-car"
METRIC_KEYS = {
    "duration_s",
    "distance_m",
    "ekf_ref_rmse_m",
    "ekf_ref_max_m",
    "gps_ref_rmse_m",
    "heading_course_median_deg",
    "outages",
    "glitches",
    "resets",
    "gps_stale_events",
    "imu_gaps",
    "nonfinite",
    "rejected_samples",
    "us_per_imu_sample",
    "us_per_gps_fix",
}
OUTAGE_KEYS = {
    "start_s",
    "duration_s",
    "driven_m",
    "end_error_m",
    "sigma_m",
    "dead_reckoning_end_error_m",
    "fused_on_return",
}
#: Wall-clock costs: measured, so never the same twice.
TIMINGS = {"us_per_imu_sample", "us_per_gps_fix"}


@dataclass(frozen=True)
class Replayed:
    code: int
    out: Path
    stdout: str
    stderr: str

    @property
    def metrics(self) -> dict[str, Any]:
        def strict(token: str) -> None:
            raise AssertionError(f"metrics.json holds {token}")

        data: dict[str, Any] = json.loads(
            (self.out / "metrics.json").read_text(encoding="utf-8"), parse_constant=strict
        )
        return data

    def track(self) -> np.ndarray[Any, np.dtype[np.float64]]:
        table: np.ndarray[Any, np.dtype[np.float64]] = np.loadtxt(
            self.out / "track.csv", delimiter=",", skiprows=1, ndmin=2
        )
        return table


def replay_cli(capsys: pytest.CaptureFixture[str], log: Path, out: Path, *args: str) -> Replayed:
    code = main(["replay", str(log), "--out", str(out), *args])
    captured = capsys.readouterr()
    return Replayed(code=code, out=out, stdout=captured.out, stderr=captured.err)


def without_timings(metrics: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in metrics.items() if k not in TIMINGS}


@pytest.fixture(scope="module")
def board_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The board log of a 20 s drive of the default scenario (consumer sensors)."""
    state = tmp_path_factory.mktemp("sitl") / "state"
    sitl = LockstepSitl(scenario(), state, board_log=True)
    drive(sitl, 20.0)
    sitl.close()
    assert sitl.board_log_path is not None
    return sitl.board_log_path


# -- end to end --------------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["husky", "car", "board log"])
def test_each_kind_of_recording_replays_into_metrics_track_and_report(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, board_log: Path, kind: str
) -> None:
    log, mapping = {
        "husky": (HUSKY, HUSKY_MAP),
        "car": (CAR, CAR_MAP),
        "board log": (board_log, None),
    }[kind]
    args = ["--map", mapping] if mapping else []
    result = replay_cli(capsys, log, tmp_path / "out", *args)
    assert result.code == 0, result.stderr
    assert result.stderr == ""
    assert sorted(p.name for p in result.out.iterdir()) == [
        "metrics.json",
        "report.png",
        "track.csv",
    ]
    assert (result.out / "report.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    metrics = result.metrics
    assert set(metrics) >= METRIC_KEYS, METRIC_KEYS - set(metrics)
    assert metrics["options"] == {
        "log": str(log),
        "map": mapping,
        "params": {},
        "gps_outages": [],
        "gps_error": None,
        "seed": None,
        "reference": "self",
        "gps_rate_hz": None,
    }
    recording = load_recording(log, mapping)
    imu = [s for s in recording.samples if isinstance(s, ImuSample)]
    assert metrics["duration_s"] == pytest.approx(recording.samples[-1].time_s, abs=0.05)
    assert metrics["distance_m"] > 20.0  # each of them drove
    assert metrics["gps_ref_rmse_m"] == 0.0  # its own GPS is the reference
    assert 0.0 < metrics["ekf_ref_rmse_m"] <= metrics["ekf_ref_max_m"] < 10.0
    assert metrics["outages"] == [] and metrics["nonfinite"] == 0
    assert metrics["us_per_imu_sample"] > 0.0 and metrics["us_per_gps_fix"] > 0.0
    # track.csv: the header, then one row per IMU sample, from its time on.
    header = (result.out / "track.csv").read_text(encoding="utf-8").splitlines()[0]
    assert header.split(",") == list(TRACK_COLUMNS)
    track = result.track()
    assert track.shape == (len(imu), len(TRACK_COLUMNS))
    assert track[:, 0] == pytest.approx([s.time_s for s in imu], abs=1e-6)
    assert np.all(np.isfinite(track)) and np.all(np.abs(track[:, 3]) <= 180.0)
    # One summary line with the figures, and where the files went.
    lines = result.stdout.splitlines()
    assert len(lines) == 2, lines
    assert lines[0].startswith(f"replay {log.name}: {metrics['duration_s']:.1f} s, ")
    assert f"ekf_ref_rmse_m {metrics['ekf_ref_rmse_m']:.2f} m" in lines[0]
    for word in ("gps_ref_rmse_m", "glitches", "resets", "stale events"):
        assert word in lines[0]
    assert lines[1] == f"report: {result.out.resolve()} (metrics.json, track.csv, report.png)"


def test_a_board_log_of_a_simulated_drive_is_followed_closely(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, board_log: Path
) -> None:
    """The estimator's own input read back: it must land where it did on the drive."""
    result = replay_cli(capsys, board_log, tmp_path / "out", "--no-plot")
    assert result.code == 0, result.stderr
    metrics = result.metrics
    assert metrics["ekf_ref_rmse_m"] < 2.0  # consumer GPS, its own fixes as reference
    assert metrics["glitches"] == 0 and metrics["resets"] == 0
    assert not (result.out / "report.png").exists()


def test_an_antenna_off_the_origin_is_measured_where_the_fixes_were(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    """A drive with the GPS antenna a metre off the origin, replayed with GPS1_POS_X/Y
    set: the estimator's output is the body origin's, so the track (and every error in
    the metrics) is taken at the antenna, where the fixes and the reference were."""
    default = scenario()
    mounted = replace(default, profile=replace(default.profile, gps_antenna_m=(1.0, 0.5)))
    sitl = LockstepSitl(mounted, tmp_path / "state", board_log=True)
    drive(sitl, 20.0)
    sitl.close()
    assert sitl.board_log_path is not None
    args = ("--no-plot", "--gps-outage", "12:3")
    told = replay_cli(
        capsys,
        sitl.board_log_path,
        tmp_path / "told",
        *args,
        "--param",
        "GPS1_POS_X=1.0",
        "--param",
        "GPS1_POS_Y=0.5",
    )
    untold = replay_cli(capsys, sitl.board_log_path, tmp_path / "untold", *args)
    assert told.code == 0 and untold.code == 0, told.stderr + untold.stderr
    for key in ("ekf_ref_rmse_m", "ekf_ref_max_m"):
        assert told.metrics[key] < untold.metrics[key] + 0.2, key
    ((told_outage,), (untold_outage,)) = told.metrics["outages"], untold.metrics["outages"]
    for key in ("end_error_m", "dead_reckoning_end_error_m"):
        assert told_outage[key] < untold_outage[key] + 0.15, key
    print(
        f"told: {told.metrics['ekf_ref_rmse_m']:.3f} m, outage {told_outage['end_error_m']:.2f}"
        f"/{told_outage['dead_reckoning_end_error_m']:.2f} m; untold: "
        f"{untold.metrics['ekf_ref_rmse_m']:.3f} m, outage {untold_outage['end_error_m']:.2f}"
        f"/{untold_outage['dead_reckoning_end_error_m']:.2f} m"
    )


def test_a_board_log_of_a_board_mounted_otherwise_replays_with_its_orientation(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, board_log: Path
) -> None:
    """The board log holds the board's own axes: replayed with the vehicle's
    AHRS_ORIENTATION they are turned as the vehicle turned them, and the replay is the
    level board's (the same drive); without it, the EKF tells the board upside down
    and turned a quarter turn, and leaves its compass out."""
    default = scenario()
    mounted = replace(default, profile=replace(default.profile, board_orientation=10))
    sitl = LockstepSitl(mounted, tmp_path / "state", board_log=True)
    drive(sitl, 20.0)
    sitl.close()
    assert sitl.board_log_path is not None
    told = replay_cli(
        capsys,
        sitl.board_log_path,
        tmp_path / "told",
        "--no-plot",
        "--param",
        "AHRS_ORIENTATION=10",
    )
    untold = replay_cli(capsys, sitl.board_log_path, tmp_path / "untold", "--no-plot")
    assert told.code == 0 and untold.code == 0, told.stderr + untold.stderr
    level = replay_cli(capsys, board_log, tmp_path / "level", "--no-plot")
    for key in ("heading_course_median_deg", "ekf_ref_rmse_m", "ekf_check_over_s"):
        assert told.metrics[key] == pytest.approx(level.metrics[key], abs=1e-6), key
    # What a ground station would have shown: printed under the summary, and kept.
    said = [w["text"] for w in untold.metrics["warnings"]]
    assert any("the board is upside down" in text for text in said)
    assert any("check AHRS_ORIENTATION" in text for text in said)
    printed = untold.stdout.splitlines()[1:-1]
    assert len(printed) == len(said)
    assert all(t in line for t, line in zip(said, printed, strict=True))
    assert not level.metrics["warnings"] and len(level.stdout.splitlines()) == 2


# -- options -----------------------------------------------------------------------------


def test_a_gps_outage_is_withheld_and_measured(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    result = replay_cli(
        capsys, CAR, tmp_path / "out", "--map", CAR_MAP, "--gps-outage", "15:5", "--no-plot"
    )
    assert result.code == 0, result.stderr
    metrics = result.metrics
    assert metrics["options"]["gps_outages"] == [{"start_s": 15.0, "duration_s": 5.0}]
    (outage,) = metrics["outages"]
    assert set(outage) == OUTAGE_KEYS
    assert (outage["start_s"], outage["duration_s"]) == (15.0, 5.0)
    assert 5.0 < outage["driven_m"] < 30.0  # the car was driving
    assert outage["end_error_m"] > 0.0 and outage["sigma_m"] > 0.0
    assert outage["dead_reckoning_end_error_m"] > 0.0
    assert outage["fused_on_return"] is True
    # The estimate's uncertainty grows through the outage and shrinks when GPS is back.
    track = result.track()
    t, sigma = track[:, 0], track[:, 5]
    assert sigma[np.searchsorted(t, 19.9)] > 2.0 * sigma[np.searchsorted(t, 14.9)]
    assert sigma[-1] < sigma[np.searchsorted(t, 19.9)]


def test_a_slower_receiver_keeps_one_fix_a_period_and_is_not_lost_between_them(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    """--gps-rate 1: the car's 5 Hz fixes thinned to a 1 Hz module's, and the EKF
    (which learns the receiver's period) neither announces "GPS lost" before each
    fix nor takes its position for dead reckoning."""
    recording = load_recording(CAR, CAR_MAP)
    every = replay(recording, ReplayOptions())
    slow = replay(recording, ReplayOptions(gps_rate_hz=1.0))
    gaps = np.diff(slow.gps_input[:, 0])
    assert np.median(np.diff(every.gps_input[:, 0])) == pytest.approx(0.2, abs=0.02)
    assert gaps.min() >= 0.9 - 1e-9 and np.median(gaps) == pytest.approx(1.0, abs=0.02)
    assert not [e for e in slow.events if "GPS lost" in e.text]
    # A second of dead reckoning at most.
    assert float(slow.metrics["ekf_ref_rmse_m"]) < 1.0  # type: ignore[arg-type]
    assert len(slow.reference) == len(every.reference)  # measured against every fix
    result = replay_cli(
        capsys, CAR, tmp_path / "out", "--map", CAR_MAP, "--gps-rate", "1", "--no-plot"
    )
    assert result.code == 0, result.stderr
    assert result.metrics["options"]["gps_rate_hz"] == 1.0
    assert result.metrics["ekf_ref_rmse_m"] == slow.metrics["ekf_ref_rmse_m"]


@pytest.mark.parametrize("source", ["2", "8"])
def test_without_a_compass_the_heading_comes_from_the_gps_course(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, source: str
) -> None:
    """The control of "no compass for a compass heading" below: EK3_SRC1_YAW 2, or 8
    (ArduPilot's GSF, its heading from the motion for a vehicle without a compass)."""
    args = no_compass(tmp_path)
    result = replay_cli(
        capsys, Path(args[0]), tmp_path / "out", *args[1:], "--param", f"EK3_SRC1_YAW={source}"
    )
    assert result.code == 0, result.stderr
    # Aligned once the car drives straight (158 m off were it never to be).
    assert result.metrics["ekf_ref_rmse_m"] < 3.0
    assert result.metrics["heading_course_median_deg"] is not None


def circling(gyro_sign: float) -> Recording:
    """40 s around a 30 m circle at 3 m/s, clockwise seen from above (the course
    turning right), the IMU's yaw rate times ``gyro_sign``: 1 the right way round."""
    frame = LocalFrame(GeoPoint(lat_deg=40.0, lon_deg=-76.0, alt_m=100.0))
    radius, speed = 30.0, 3.0
    rate = speed / radius
    samples: list[Any] = []
    for k in range(4000):
        t = 0.01 * k
        heading = rate * t  # clockwise from north
        samples.append(level_imu(t, heading, gyro_sign * rate))
        if k % 20 == 0:  # 5 Hz
            # The centre to the vehicle's right: east of the start, heading north.
            n = radius * math.sin(heading)
            e = radius * (1.0 - math.cos(heading))
            vel_n, vel_e = speed * math.cos(heading), speed * math.sin(heading)
            samples.append(gps_fix(frame, t, n, e, vel_n_mps=vel_n, vel_e_mps=vel_e))
    return Recording(source="circle.csv", kind="csv", samples=tuple(samples))


def test_a_gyro_turning_against_the_gps_course_is_a_wrong_mapping() -> None:
    """An IMU axis the wrong way round in a mapping (the commonest mistake with one)
    gave no warning: RTK fixes at 5 Hz kept the estimate near, and a GPS outage would
    have turned it the wrong way."""
    assert replay(circling(1.0), ReplayOptions()).metrics["ekf_ref_rmse_m"] < 1.0  # type: ignore[operator]
    with pytest.raises(RecordingError, match="the gyro turns against the GPS course"):
        replay(circling(-1.0), ReplayOptions())


def test_a_silent_imu_in_a_log_is_bridged_and_counted(tmp_path: Path) -> None:
    """The car excerpt with its IMU cells empty for 1 s at 15 s (the GNSS kept): one
    bridge in ``imu_gaps``, no glitch, and the estimate stays near the RTK fixes."""
    rows = CAR.read_text(encoding="utf-8").splitlines()
    header = rows[0].split(",")
    imu = [i for i, name in enumerate(header) if name.startswith(("Acc_", "Gyro_", "Magn_"))]
    out = [rows[0]]
    for k, line in enumerate(rows[1:]):
        cells = line.split(",")
        if 1500 <= k < 1600:
            for i in imu:
                cells[i] = ""
        out.append(",".join(cells))
    path = tmp_path / "silent_imu.csv"
    path.write_text("\n".join(out) + "\n", encoding="utf-8")
    metrics = replay(load_recording(path, CAR_MAP), ReplayOptions()).metrics
    assert metrics["imu_gaps"] == 1 and metrics["glitches"] == 0
    assert float(metrics["ekf_ref_rmse_m"]) < 0.3  # type: ignore[arg-type]


def test_readings_that_are_not_finite_are_refused_and_counted(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    """The car excerpt with every tenth row's forward acceleration "inf" or beyond a
    float's range: the replay runs on (the estimator refuses those samples, as the
    vehicle's does), counts them in ``rejected_samples`` and the summary, and numpy
    warns of nothing."""
    rows = CAR.read_text(encoding="utf-8").splitlines()
    acc_x = rows[0].split(",").index("Acc_X")
    out = [rows[0]]
    broken = 0
    for k, line in enumerate(rows[1:]):
        cells = line.split(",")
        if k % 10 == 5:
            cells[acc_x] = "inf" if k % 20 == 5 else "1e308"
            broken += 1
        out.append(",".join(cells))
    path = tmp_path / "broken_accel.csv"
    path.write_text("\n".join(out) + "\n", encoding="utf-8")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        done = replay_cli(capsys, path, tmp_path / "out", "--map", CAR_MAP)
    assert done.code == 0, done.stderr
    assert done.metrics["rejected_samples"] == broken
    assert f"samples refused {broken}" in done.stdout
    assert float(done.metrics["ekf_ref_rmse_m"]) < 0.3
    clean = replay_cli(capsys, CAR, tmp_path / "clean", "--map", CAR_MAP)
    assert clean.metrics["rejected_samples"] == 0 and "refused" not in clean.stdout


def test_an_added_gps_error_is_seeded(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    args = ["--map", CAR_MAP, "--gps-error", "consumer", "--no-plot"]
    first = replay_cli(capsys, CAR, tmp_path / "a", *args, "--seed", "1")
    again = replay_cli(capsys, CAR, tmp_path / "b", *args, "--seed", "1")
    other = replay_cli(capsys, CAR, tmp_path / "c", *args, "--seed", "2")
    assert first.code == again.code == other.code == 0, first.stderr + other.stderr
    m1, m2, m3 = first.metrics, again.metrics, other.metrics
    assert m1["gps_ref_rmse_m"] > 0.3  # consumer-grade against the RTK reference
    assert m1["options"]["gps_error"] == "consumer" and m1["options"]["seed"] == 1
    assert without_timings(m1) == without_timings(m2) | {"options": m1["options"]}
    assert (first.out / "track.csv").read_bytes() == (again.out / "track.csv").read_bytes()
    assert m3["gps_ref_rmse_m"] != m1["gps_ref_rmse_m"]


def test_a_parameter_is_applied_to_the_replay(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    default = replay_cli(capsys, CAR, tmp_path / "a", "--map", CAR_MAP, "--no-plot")
    loose = replay_cli(
        capsys,
        CAR,
        tmp_path / "b",
        "--map",
        CAR_MAP,
        "--no-plot",
        "--param",
        "EK3_POSNE_M_NSE=10",
    )
    assert default.code == loose.code == 0, loose.stderr
    assert loose.metrics["options"]["params"] == {"EK3_POSNE_M_NSE": 10.0}
    # Told its RTK fixes are 10 m off, the filter follows them loosely until it has
    # learned better (from the tenth fix): 0.064 m from them against 0.038 m.
    assert loose.metrics["ekf_ref_rmse_m"] > 1.3 * default.metrics["ekf_ref_rmse_m"]


def test_a_reference_file_is_what_the_estimate_is_measured_against(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    """The car's own fixes as a file, then the same 100 m further north."""
    recording = load_recording(CAR, CAR_MAP)
    fixes = [s for s in recording.samples if isinstance(s, GpsSample)]
    frame = LocalFrame(GeoPoint(lat_deg=fixes[0].lat_deg, lon_deg=fixes[0].lon_deg))

    def reference_file(name: str, north_m: float) -> Path:
        lines = ["time_s,lat_deg,lon_deg"]
        for g in fixes:
            n, e, d = frame.to_ned(g.lat_deg, g.lon_deg, frame.origin.alt_m)
            lat, lon, _ = frame.to_geodetic(n + north_m, e, d)
            lines.append(f"{g.time_s!r},{lat!r},{lon!r}")
        path = tmp_path / name
        path.write_text("\n".join(lines) + "\n", encoding="utf-8")
        return path

    args = ["--map", CAR_MAP, "--no-plot", "--reference"]
    own = replay_cli(capsys, CAR, tmp_path / "a", "--map", CAR_MAP, "--no-plot")
    same = replay_cli(capsys, CAR, tmp_path / "b", *args, str(reference_file("same.csv", 0.0)))
    north = reference_file("north.csv", 100.0)
    moved = replay_cli(capsys, CAR, tmp_path / "c", *args, str(north))
    assert own.code == same.code == moved.code == 0, same.stderr + moved.stderr
    assert moved.metrics["options"]["reference"] == str(north)
    assert same.metrics["distance_m"] == pytest.approx(own.metrics["distance_m"], rel=1e-4)
    assert same.metrics["ekf_ref_rmse_m"] == pytest.approx(own.metrics["ekf_ref_rmse_m"], abs=0.1)
    assert moved.metrics["distance_m"] == pytest.approx(own.metrics["distance_m"], rel=1e-4)
    assert moved.metrics["ekf_ref_rmse_m"] == pytest.approx(100.0, abs=1.0)
    assert moved.metrics["gps_ref_rmse_m"] == pytest.approx(100.0, abs=0.01)


def test_the_report_marks_the_estimators_glitches_resets_and_frozen_gps() -> None:
    assert event_kind("EKF: GPS glitch, 4.2 m jump rejected") == "EKF: GPS glitch"
    assert event_kind("EKF: position reset to GPS") == "EKF: position reset"
    assert event_kind("EKF: GPS frozen, not fused") == "EKF: GPS frozen"
    assert event_kind("EKF: origin set, position aligned") is None


def test_the_report_draws_glitches_resets_and_outages(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    """A gate of one sigma against the Husky's metre-level fixes (their reported accuracy
    sets the noise, whatever EK3_POSNE_M_NSE says): glitches and a reset to draw."""
    result = replay_cli(
        capsys,
        HUSKY,
        tmp_path / "out",
        "--map",
        HUSKY_MAP,
        "--param",
        "EK3_POS_I_GATE=100",
        "--gps-outage",
        "20:8",
    )
    assert result.code == 0, result.stderr
    metrics = result.metrics
    assert metrics["glitches"] > 0 and metrics["resets"] > 0
    assert len(metrics["outages"]) == 1
    assert (result.out / "report.png").stat().st_size > 50_000


def test_rover_help_imports_neither_the_readers_nor_matplotlib() -> None:
    code = (
        "import sys, rover.cli; "
        "print(sorted(m for m in sys.modules if m.split('.')[0] in "
        "('matplotlib', 'rosbags', 'pygeomag') "
        "or m.startswith(('sitl.replay', 'sitl.recordings'))))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=60
    )
    assert out.stdout.strip() == "[]"


# -- bad input ---------------------------------------------------------------------------


def mapping_file(tmp: Path, text: str) -> Path:
    path = tmp / "map.toml"
    path.write_text(text, encoding="utf-8")
    return path


def unknown_topic(tmp: Path) -> list[str]:
    path = mapping_file(
        tmp,
        'format = "rosbag"\n[topics]\ngps = "/gps/fix"\nimu = "/imu/data"\n'
        '[imu]\nmount_rpy_deg = [90.0, 0.0, -90.0]\nheading = "orientation"\n',
    )
    return [str(HUSKY), "--map", str(path)]


def unknown_column(tmp: Path) -> list[str]:
    path = mapping_file(
        tmp,
        'format = "csv"\nrow_period_s = 0.01\n'
        '[gps]\nlat = "Latitude"\nlon = "Long_GNSS"\nalt = "Height_GNSS"\n'
        '[imu]\ngyro = ["Gyro_X", "Gyro_Y", "Gyro_Z"]\naccel = ["Acc_X", "Acc_Y", "Acc_Z"]\n',
    )
    return [str(CAR), "--map", str(path)]


def no_compass(tmp: Path) -> list[str]:
    """The car's excerpt read without its magnetometer, the EKF's heading from it."""
    path = mapping_file(
        tmp,
        'format = "csv"\nrow_period_s = 0.01\n'
        '[gps]\nlat = "Lat_GNSS"\nlon = "Long_GNSS"\nalt = "Height_GNSS"\n'
        "rate_hz = 5.0\nrepeats = true\n"
        '[imu]\ngyro = ["Gyro_X", "Gyro_Y", "Gyro_Z"]\ngyro_unit = "deg/s"\n'
        'accel = ["Acc_X", "Acc_Y", "Acc_Z"]\naccel_unit = "g"\naxes = ["+x", "-y", "-z"]\n',
    )
    return [str(CAR), "--map", str(path)]


def malformed_mapping(tmp: Path) -> list[str]:
    path = mapping_file(tmp, 'format = "rosbag"\nvehicle = "husky"\n')
    return [str(HUSKY), "--map", str(path)]


def truncated_bag(tmp: Path) -> list[str]:
    data = HUSKY.read_bytes()
    (tmp / "cut.bag").write_bytes(data[: len(data) // 2])
    return [str(tmp / "cut.bag"), "--map", HUSKY_MAP]


def no_gps(tmp: Path) -> list[str]:
    rows = CAR.read_text(encoding="utf-8").splitlines()
    cut = [rows[0]] + [
        ",".join([c[0], "", "", "", *c[4:]]) for c in (r.split(",") for r in rows[1:])
    ]
    (tmp / "nofix.csv").write_text("\n".join(cut) + "\n", encoding="utf-8")
    return [str(tmp / "nofix.csv"), "--map", CAR_MAP]


def another_vehicle(tmp: Path) -> list[str]:
    path = write_tlog(tmp / "ap.tlog", board_frames(BEAT, IMU, FIX, component=1))
    return [str(path)]


def gps_only_board_log(tmp: Path) -> list[str]:
    path = write_tlog(tmp / "gps.tlog", board_frames(BEAT, FIX, FIX, FIX))
    return [str(path)]


def empty(tmp: Path) -> list[str]:
    (tmp / "empty.csv").write_bytes(b"")
    return [str(tmp / "empty.csv"), "--map", CAR_MAP]


def car(*args: str) -> Callable[[Path], list[str]]:
    return lambda tmp: [str(CAR), "--map", CAR_MAP, *args]


def bad_reference(tmp: Path) -> list[str]:
    (tmp / "ref.csv").write_text("t,lat,lon\n0,32.7,35.0\n", encoding="utf-8")
    return [str(CAR), "--map", CAR_MAP, "--reference", str(tmp / "ref.csv")]


def out_in_a_file(tmp: Path) -> list[str]:
    (tmp / "a-file").write_text("", encoding="utf-8")
    return [str(CAR), "--map", CAR_MAP, "--out", str(tmp / "a-file" / "out")]


#: Each bad input: the arguments after ``replay`` (``--out`` is added unless given) and
#: what the error line must say.
BAD: dict[str, tuple[Callable[[Path], list[str]], str]] = {
    "an unknown topic": (unknown_topic, "no gps topic '/gps/fix' in the bag"),
    "an unknown column": (unknown_column, "no column 'Latitude'"),
    "a malformed mapping": (malformed_mapping, "unknown key 'vehicle'"),
    "an unknown mapping": (car("--map", "nothing"), "no mapping file 'nothing'"),
    "a truncated bag": (truncated_bag, "not a readable ROS bag"),
    "no compass for a compass heading": (no_compass, "--param EK3_SRC1_YAW=2 takes the heading"),
    "no GPS at all": (no_gps, "no GPS fix in the recording"),
    "another vehicle's log": (another_vehicle, "not a board log"),
    "a board log without IMU": (gps_only_board_log, "no IMU samples"),
    "an empty file": (empty, "empty file"),
    "a directory": (lambda tmp: [str(tmp), "--map", CAR_MAP], "is a directory"),
    "a missing file": (lambda tmp: [str(tmp / "none.tlog")], "no such file"),
    "a bag without --map": (lambda tmp: [str(HUSKY)], "needs --map"),
    "a board log with --map": (lambda tmp: [*another_vehicle(tmp), "--map", CAR_MAP], "no --map"),
    "a --param without =": (car("--param", "EK3_POSNE_M_NSE"), "expected NAME=VALUE"),
    "a --param without a name": (car("--param", "=3"), "expected NAME=VALUE"),
    "a --param of words": (car("--param", "EK3_POSNE_M_NSE=far"), "'far' is not a number"),
    "a --param of nan": (car("--param", "EK3_POSNE_M_NSE=nan"), "must be finite"),
    "an unknown parameter": (car("--param", "EK3_NOPE=1"), "unknown parameter EK3_NOPE"),
    "a parameter out of range": (car("--param", "EK3_POSNE_M_NSE=1000"), "out of range"),
    "a --gps-outage of one number": (car("--gps-outage", "10"), "expected START_S:DURATION_S"),
    "a --gps-outage of words": (car("--gps-outage", "a:b"), "expected START_S:DURATION_S"),
    "a --gps-outage before 0": (car("--gps-outage=-1:5"), "the start must be 0 s or later"),
    "a --gps-outage of no time": (car("--gps-outage", "5:0"), "the duration must be positive"),
    "a --gps-outage after the log": (car("--gps-outage", "500:5"), "starts outside the log"),
    "a --gps-outage of the whole log": (car("--gps-outage", "0:100"), "withhold every fix"),
    "a --gps-rate of words": (car("--gps-rate", "fast"), "not a number of Hz"),
    "a --gps-rate of 0": (car("--gps-rate", "0"), "must be a positive number of Hz"),
    "a --gps-rate of nan": (car("--gps-rate", "nan"), "must be a positive number of Hz"),
    "an unknown --gps-error": (car("--gps-error", "cheap"), "--gps-error must be one of"),
    "a --seed without --gps-error": (car("--seed", "1"), "give --gps-error too"),
    "a reference without positions": (bad_reference, "reference needs columns time_s"),
    "a missing reference": (car("--reference", "/nonexistent/ref.csv"), "cannot read"),
    "an unwritable DIR": (out_in_a_file, "cannot create"),
}


@pytest.mark.parametrize("seed", ["-1", "nan", "1e308", "99999999999999999999999"])
def test_bad_seed_is_argparse_usage_error(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, seed: str
) -> None:
    args = car("--gps-error", "consumer", "--seed", seed)(tmp_path)
    with pytest.raises(SystemExit) as exit_info:
        main(["replay", *args, "--out", str(tmp_path / "out")])
    assert exit_info.value.code == 2
    last = capsys.readouterr().err.splitlines()[-1]
    assert last.startswith("rover replay: error: argument --seed: must be an integer in [0, ")
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("case", list(BAD))
def test_bad_input_is_one_line_and_exit_code_2(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, case: str
) -> None:
    make, message = BAD[case]
    args = make(tmp_path)
    if "--out" not in args:
        args += ["--out", str(tmp_path / "out")]
    code = main(["replay", *args])
    captured = capsys.readouterr()
    assert code == 2, captured.out + captured.err
    assert "Traceback" not in captured.err
    lines = captured.err.splitlines()
    assert len(lines) == 1, lines
    assert lines[0].startswith("rover replay: error: ")
    assert message in lines[0], lines[0]
    assert captured.out == ""
    assert not (tmp_path / "out" / "metrics.json").exists()


def test_the_declination_is_the_models_on_the_logs_date_or_the_vehicles_without_one() -> None:
    """The Husky drove in May 2015 (the 2015 model); a log stamped from the epoch, as a
    lockstep run's is, has no date and takes the model's current epoch, as the vehicle
    does; COMPASS_AUTODEC 0 takes COMPASS_DEC."""
    import dataclasses

    from autopilot.magnetic import decimal_year, declination_rad
    from autopilot.messages import GpsSample
    from sitl.recordings.load import load_recording
    from sitl.replay import ReplayOptions, replay

    husky = load_recording(HUSKY, "husky-robot-localization")
    fix = next(s for s in husky.samples if isinstance(s, GpsSample))
    assert husky.start_unix_s is not None
    dated = replay(husky, ReplayOptions()).metrics["declination_deg"]
    assert isinstance(dated, float)
    expected = declination_rad(fix.lat_deg, fix.lon_deg, decimal_year(husky.start_unix_s))
    assert dated == pytest.approx(math.degrees(expected), abs=1e-9)
    assert dated == pytest.approx(-14.8, abs=0.3)  # robot_localization's own figure
    undated = replay(dataclasses.replace(husky, start_unix_s=0.0), ReplayOptions())
    now = math.degrees(declination_rad(fix.lat_deg, fix.lon_deg))
    assert undated.metrics["declination_deg"] == pytest.approx(now, abs=1e-9)
    assert abs(now - dated) > 0.3  # fifteen years of secular change
    fixed = replay(husky, ReplayOptions(params={"COMPASS_AUTODEC": 0, "COMPASS_DEC": 0.1}))
    assert fixed.metrics["declination_deg"] == pytest.approx(math.degrees(0.1))


def test_an_added_gps_error_is_in_the_accuracy_a_receiver_reports() -> None:
    """The Husky's fixes report their accuracy; with the consumer error added they report
    that error too (white and drift sigmas in quadrature), so the estimator is not told
    the fixes are better than they are. The car's receiver reports none, and still not."""
    from sitl.replay import ReplayOptions, _gps_input
    from sitl.sensors import PROFILES

    consumer = PROFILES["consumer"]
    added = math.hypot(consumer.gps_noise_m, consumer.gps_drift_m)
    for path, mapping in ((HUSKY, HUSKY_MAP), (CAR, CAR_MAP)):
        recording = load_recording(path, mapping)
        first = next(s for s in recording.samples if isinstance(s, GpsSample))
        frame = LocalFrame(GeoPoint(lat_deg=first.lat_deg, lon_deg=first.lon_deg, alt_m=0.0))
        options = ReplayOptions(gps_error="consumer", seed=1)
        before = [s for s in recording.samples if isinstance(s, GpsSample)]
        after = [
            s for s in _gps_input(recording.samples, options, frame) if isinstance(s, GpsSample)
        ]
        assert len(before) == len(after)
        for b, a in zip(before, after, strict=True):
            expected = math.hypot(b.h_acc_m, added) if b.h_acc_m > 0.0 else 0.0
            assert a.h_acc_m == pytest.approx(expected, rel=1e-12)
            assert (a.lat_deg, a.lon_deg) != (b.lat_deg, b.lon_deg)
        assert any(b.h_acc_m > 0.0 for b in before) == (path == HUSKY)


@pytest.mark.parametrize(("speed_mps", "expected_deg"), [(3.0, 180.0), (-3.0, 0.0)])
def test_heading_against_the_course_turns_the_course_about_in_reverse(
    speed_mps: float, expected_deg: float
) -> None:
    """A straight driven north, the estimate heading south: 180° off when it says it
    drives forward, right when it says it drives in reverse (as it does: a course in
    reverse points against the heading)."""
    t = np.arange(0.0, 60.0, 0.01)
    reference = np.column_stack([t[::20], 3.0 * t[::20], np.zeros_like(t[::20])])
    ones = np.ones_like(t)
    track = Track(
        t=t,
        n=3.0 * t,
        e=0.0 * t,
        yaw=math.pi * ones,
        speed=speed_mps * ones,
        sigma=ones,
        pos_ratio=0.0 * t,
        vel_ratio=0.0 * t,
        yaw_ratio=0.0 * t,
    )
    median = _heading_against_course(track, reference, 0.0)
    assert median is not None
    assert abs(wrap_pi(math.radians(median - expected_deg))) < 1e-6
