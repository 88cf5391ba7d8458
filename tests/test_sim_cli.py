"""Tests of ``rover sim`` (:mod:`rover.sim_cmd`) with the lockstep runner and its report."""

from __future__ import annotations

import csv
import itertools
import json
import math
import shutil
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from rover.cli import main
from sitl.scenarios import SCENARIO_DIR

METRIC_KEYS = {
    "completed",
    "collisions",
    "waypoints_reached",
    "duration_s",
    "wall_s",
    "realtime_factor",
    "xtrack_rms_m",
    "xtrack_max_m",
    "path_length_m",
    "planned_path_m",
    "extra_path_pct",
    "extra_path_reference",
    "time_stopped_s",
    "min_clearance_m",
    "gps_pos_rmse_m",
    "ekf_pos_rmse_m",
    "heading_rmse_deg",
}
TRACK_COLUMNS = [
    "time_s",
    "true_n_m",
    "true_e_m",
    "true_yaw_deg",
    "true_speed_mps",
    "true_yaw_rate_radps",
    "est_n_m",
    "est_e_m",
    "est_yaw_deg",
    "speed_cmd_mps",
    "yaw_rate_cmd_radps",
    "xtrack_m",
    "along_m",
    "leg_length_m",
    "est_xtrack_m",
    "mode",
    "armed",
    "clearance_m",
    "pos_test_ratio",
    "vel_test_ratio",
    "yaw_test_ratio",
]
CONTROL_DT_S = 0.02  # the bundled scenarios run at the default 50 Hz
MODE_MANUAL, MODE_AUTO = 0, 10


@dataclass(frozen=True)
class SimResult:
    code: int
    out: Path
    stdout: str
    stderr: str

    @property
    def metrics(self) -> dict[str, Any]:
        return strict_json((self.out / "metrics.json").read_text(encoding="utf-8"))

    @property
    def track(self) -> list[dict[str, str]]:
        with (self.out / "track.csv").open(newline="", encoding="utf-8") as f:
            return list(csv.DictReader(f))


def strict_json(text: str) -> dict[str, Any]:
    """JSON as the standard defines it: NaN and Infinity are refused."""

    def refuse(name: str) -> None:
        raise ValueError(f"{name} is not JSON")

    value = json.loads(text, parse_constant=refuse)
    assert isinstance(value, dict)
    return value


def sim(capsys: pytest.CaptureFixture[str], out: Path | None, *args: str) -> SimResult:
    argv = ["sim", *args] + (["--out", str(out)] if out is not None else [])
    code = main(argv)
    captured = capsys.readouterr()
    return SimResult(code, out or Path(), captured.out, captured.err)


def copy_scenario(tmp_path: Path, name: str, **replace: str) -> Path:
    """A bundled scenario and its mission copied to ``tmp_path``, with lines replaced."""
    source = SCENARIO_DIR / f"{name}.toml"
    text = source.read_text(encoding="utf-8")
    for old, new in replace.items():
        assert old in text
        text = text.replace(old, new)
    for line in text.splitlines():
        if line.startswith("file = "):
            mission = line.split('"')[1]
            shutil.copy(SCENARIO_DIR / mission, tmp_path / mission)
    path = tmp_path / f"{name}_copy.toml"
    path.write_text(text, encoding="utf-8")
    return path


def png_size(data: bytes) -> tuple[int, int]:
    """Width and height of a PNG, checking its signature and IHDR chunk CRC."""
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    length, kind = struct.unpack(">I4s", data[8:16])
    assert (length, kind) == (13, b"IHDR")
    body = data[16 : 16 + length]
    (crc,) = struct.unpack(">I", data[16 + length : 20 + length])
    assert zlib.crc32(kind + body) == crc
    assert data.endswith(b"IEND\xaeB`\x82")
    width, height = struct.unpack(">II", body[:8])
    return width, height


# ---------------------------------------------------------------------------
# square_ideal, run once for the tests of its outputs


@pytest.fixture(scope="module")
def square(tmp_path_factory: pytest.TempPathFactory) -> SimResult:
    out = tmp_path_factory.mktemp("square_ideal")
    # The module-scoped fixture cannot use capsys; the CLI's prints are not checked here.
    code = main(["sim", "square_ideal", "--out", str(out)])
    return SimResult(code, out, "", "")


@pytest.mark.slow
def test_square_ideal_succeeds(square: SimResult) -> None:
    assert square.code == 0
    written = {p.name for p in square.out.iterdir()}
    assert written == {"metrics.json", "track.csv", "status.txt", "report.png"}


def test_square_ideal_metrics(square: SimResult) -> None:
    m = square.metrics
    assert set(m) >= METRIC_KEYS
    assert m["completed"] is True
    assert m["collisions"] == 0
    assert m["waypoints_reached"] == 4
    assert 50.0 < m["duration_s"] < 300.0
    assert isinstance(m["wall_s"], float) and m["wall_s"] > 0.0
    assert m["realtime_factor"] == pytest.approx(m["duration_s"] / m["wall_s"], rel=0.01)
    # Four 50 m legs at 2 m/s, tracked closely with perfect sensors.
    assert 180.0 < m["path_length_m"] < 220.0
    assert m["planned_path_m"] == pytest.approx(200.0, abs=0.1)
    assert m["extra_path_reference"] == "planned"
    expected_extra = 100.0 * (m["path_length_m"] / m["planned_path_m"] - 1.0)
    assert m["extra_path_pct"] == pytest.approx(expected_extra, abs=0.01)
    assert -5.0 < m["extra_path_pct"] < 5.0
    assert 0.0 < m["xtrack_rms_m"] < 0.5
    assert m["xtrack_rms_m"] <= m["xtrack_max_m"] < 3.0
    assert m["min_clearance_m"] is None  # no obstacles: no clearance to report
    assert m["gps_pos_rmse_m"] < 1e-6
    # Perfect sensors: the EKF (the default pose source) is all but exact.
    assert m["pose_source"] == "ekf"
    assert m["ekf_pos_rmse_m"] == m["pose_pos_rmse_m"] < 0.05
    assert m["heading_rmse_deg"] < 0.05
    for key, value in m.items():
        assert value is None or isinstance(value, bool | int | float | str), key
        if isinstance(value, float):
            assert math.isfinite(value), key


def test_square_ideal_track_csv(square: SimResult) -> None:
    text = (square.out / "track.csv").read_text(encoding="utf-8")
    lines = text.splitlines()
    assert lines[0].split(",") == TRACK_COLUMNS
    rows = square.track
    m = square.metrics
    # One row per control cycle, from t = 0 to the end of the run.
    assert len(rows) == round(m["duration_s"] / CONTROL_DT_S) + 1
    assert all(len(line.split(",")) == len(TRACK_COLUMNS) for line in lines)
    times = [float(r["time_s"]) for r in rows]
    assert times[0] == 0.0
    assert times[-1] == pytest.approx(m["duration_s"])
    steps = [b - a for a, b in itertools.pairwise(times)]
    assert min(steps) == pytest.approx(CONTROL_DT_S, abs=1e-4)
    assert max(steps) == pytest.approx(CONTROL_DT_S, abs=1e-4)
    modes = {int(float(r["mode"])) for r in rows}
    assert modes == {MODE_MANUAL, MODE_AUTO}  # MANUAL until armed in AUTO, AUTO when done
    assert {r["armed"] for r in rows} == {"0", "1"}
    # Yaw in degrees; no clearance in an empty world (an empty field, never "nan").
    yaws = [float(r["true_yaw_deg"]) for r in rows]
    assert min(yaws) >= -180.0 and max(yaws) <= 180.0
    assert max(abs(y) for y in yaws) > 45.0
    assert {r["clearance_m"] for r in rows} == {""}
    assert "nan" not in text.lower() and "inf" not in text.lower()
    # The path in the CSV is the one the metrics measured.
    length = sum(
        math.hypot(
            float(b["true_n_m"]) - float(a["true_n_m"]), float(b["true_e_m"]) - float(a["true_e_m"])
        )
        for a, b in itertools.pairwise(rows)
    )
    assert length == pytest.approx(m["path_length_m"], rel=1e-3)


def test_square_ideal_report_png(square: SimResult) -> None:
    data = (square.out / "report.png").read_bytes()
    assert png_size(data) == (13 * 110, 13 * 110)
    assert len(data) > 20_000  # six plots, not a blank canvas
    assert not list(square.out.glob("*.tmp*"))


# ---------------------------------------------------------------------------
# Invocations


@pytest.mark.slow
def test_obstacles_and_no_sonar_ring_is_one_warning_line(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    # A tree inside the square, off its sides: the run is unharmed, but it is luck.
    tree = "[world]\nobstacles = [{n = 25.0, e = 25.0, radius = 1.0}]\n\n[sensors]"
    path = copy_scenario(tmp_path, "square_ideal", **{"[sensors]": tree})
    result = sim(capsys, tmp_path / "out", str(path), "--no-plot")
    assert result.code == 0
    assert result.stderr == (
        f"rover sim: warning: {path}: 1 obstacle in [world] and no [sonar] table: the rover "
        "has no sensor for obstacles and drives into any on its path\n"
    )


@pytest.mark.slow
def test_stdout_has_the_metrics_and_where_the_report_is(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    result = sim(capsys, tmp_path, "square_ideal", "--no-plot")
    assert result.code == 0
    first, second = result.stdout.splitlines()
    assert strict_json(first)["waypoints_reached"] == 4
    assert second == f"report: {tmp_path.resolve()}"
    assert result.stderr == ""
    assert not (tmp_path / "report.png").exists()


@pytest.mark.slow
def test_scenario_given_as_a_path(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    path = copy_scenario(tmp_path, "square_ideal")
    by_path = sim(capsys, tmp_path / "by_path", str(path))
    by_name = sim(capsys, tmp_path / "by_name", "square_ideal", "--no-plot")
    assert by_path.code == 0
    assert (by_path.out / "report.png").is_file()
    # The same scenario, whichever way it was named.
    assert (by_path.out / "track.csv").read_bytes() == (by_name.out / "track.csv").read_bytes()
    a, b = by_path.metrics, by_name.metrics
    for key in ("wall_s", "realtime_factor"):
        del a[key], b[key]
    assert a == b


@pytest.mark.slow
def test_default_output_directory(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(["sim", "square_ideal", "--no-plot"]) == 0
    capsys.readouterr()
    assert (tmp_path / "sim-out" / "square_ideal" / "metrics.json").is_file()


@pytest.mark.slow
def test_lockstep_runs_are_repeatable(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    # The default scenario: consumer sensors, so the seed matters.
    first = sim(capsys, tmp_path / "a", "default", "--no-plot")
    second = sim(capsys, tmp_path / "b", "default", "--no-plot")
    other_seed = sim(capsys, tmp_path / "c", "default", "--no-plot", "--seed", "2")
    assert first.code == second.code == other_seed.code == 0
    track = (first.out / "track.csv").read_bytes()
    assert track == (second.out / "track.csv").read_bytes()
    assert track != (other_seed.out / "track.csv").read_bytes()
    m1, m2 = first.metrics, second.metrics
    assert m1["gps_pos_rmse_m"] == m2["gps_pos_rmse_m"]
    assert m1["gps_pos_rmse_m"] != other_seed.metrics["gps_pos_rmse_m"]


@pytest.mark.slow
def test_seed_option_equals_the_seed_in_the_file(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    path = copy_scenario(tmp_path, "default", **{"seed = 1": "seed = 2"})
    from_file = sim(capsys, tmp_path / "file", str(path), "--no-plot")
    from_option = sim(capsys, tmp_path / "option", "default", "--no-plot", "--seed", "2")
    assert (from_file.out / "track.csv").read_bytes() == (
        from_option.out / "track.csv"
    ).read_bytes()


def test_hitting_the_time_limit_is_exit_code_1(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    path = copy_scenario(tmp_path, "square_ideal", **{"time_limit_s = 300.0": "time_limit_s = 5.0"})
    result = sim(capsys, tmp_path / "out", str(path), "--no-plot")
    assert result.code == 1
    m = result.metrics
    assert m["completed"] is False
    assert m["collisions"] == 0
    assert m["waypoints_reached"] == 0
    assert m["duration_s"] == pytest.approx(5.0)
    assert len(result.track) == round(5.0 / CONTROL_DT_S) + 1


@pytest.mark.slow
def test_a_collision_is_exit_code_1(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    # A tree in the middle of the square's first leg (home to 50 m north).
    path = copy_scenario(
        tmp_path,
        "square_ideal",
        **{
            "[sensors]": "[world]\nobstacles = [{ n = 25.0, e = 0.0, radius = 1.0 }]\n\n[sensors]",
            "time_limit_s = 300.0": "time_limit_s = 40.0",
        },
    )
    result = sim(capsys, tmp_path / "out", str(path), "--no-plot")
    assert result.code == 1
    m = result.metrics
    assert m["collisions"] == 1
    assert m["completed"] is False
    assert m["min_clearance_m"] <= 0.0
    assert m["extra_path_pct"] < -40.0  # cut short well before the end of the square
    assert m["time_stopped_s"] > 10.0  # stuck against the tree, in AUTO
    north = [float(r["true_n_m"]) for r in result.track]
    assert max(north) < 25.0 - 1.0  # it never got through the tree


# ---------------------------------------------------------------------------
# Errors: exit code 2 and one line on stderr


def assert_usage_error(result: SimResult, *fragments: str) -> None:
    assert result.code == 2
    assert result.stdout == ""
    lines = result.stderr.splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("rover sim: error: ")
    for fragment in fragments:
        assert fragment in lines[0]


def test_bad_scenario_is_exit_code_2(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    path = copy_scenario(tmp_path, "square_ideal", **{"lat = 40.95585": "lat = 140.0"})
    result = sim(capsys, tmp_path / "out", str(path))
    assert_usage_error(result, str(path), "[home] lat")
    assert not (tmp_path / "out").exists()


def test_invalid_toml_is_exit_code_2(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    path = tmp_path / "broken.toml"
    path.write_text("[home\n", encoding="utf-8")
    assert_usage_error(sim(capsys, tmp_path / "out", str(path)), "broken.toml", "TOML")


def test_broken_mission_is_exit_code_2(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    path = copy_scenario(tmp_path, "square_ideal")
    (tmp_path / "square_50m.plan").write_text("{", encoding="utf-8")
    result = sim(capsys, tmp_path / "out", str(path))
    assert_usage_error(result, "[mission] file", "square_50m.plan", "not JSON")


def test_unknown_bundled_name_is_exit_code_2(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    result = sim(capsys, tmp_path / "out", "no_such_scenario")
    assert_usage_error(result, "'no_such_scenario'", "square_ideal", "route_1km")


@pytest.mark.parametrize("seed", ["-1", "1.5", "nan", "99999999999999999999999"])
def test_bad_seed_is_exit_code_2(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, seed: str
) -> None:
    # argparse's own form: its usage line, then one error line naming the range.
    with pytest.raises(SystemExit) as exit_info:
        main(["sim", "square_ideal", "--seed", seed, "--out", str(tmp_path / "out")])
    assert exit_info.value.code == 2
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 2 and lines[0].startswith("usage: rover sim")
    assert lines[1].startswith("rover sim: error: argument --seed: must be an integer in [0, ")
    assert not (tmp_path / "out").exists()


def test_output_directory_that_cannot_be_made_is_exit_code_2(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a directory", encoding="utf-8")
    assert_usage_error(sim(capsys, blocker, "square_ideal"), "cannot create", str(blocker))


# ---------------------------------------------------------------------------
# The 1 km route, in full


@pytest.mark.slow
def test_route_1km_completes(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    result = sim(capsys, tmp_path, "route_1km", "--no-plot")
    assert result.code == 0
    m = result.metrics
    assert m["completed"] is True
    assert m["waypoints_reached"] == 20
    assert m["collisions"] == 0
    assert 950.0 < m["path_length_m"] < 1100.0
    assert m["min_clearance_m"] > 1.0
    # Consumer GPS, as measured against the truth at delivery (latency included).
    assert 0.7 < m["gps_pos_rmse_m"] < 1.8
    assert m["heading_rmse_deg"] < 5.0


def test_status_texts_are_written(square: SimResult) -> None:
    lines = (square.out / "status.txt").read_text(encoding="utf-8").splitlines()
    texts = [line.split(maxsplit=1)[1] for line in lines]
    assert texts[-1] == "Mission Complete"
    assert texts.count("Throttle armed") == 1
    assert sum(t.startswith("Reached waypoint") for t in texts) == 4
    times = [float(line.split(maxsplit=1)[0]) for line in lines]
    assert times == sorted(times)


def test_the_process_exits_with_the_commands_code_and_nothing_left_to_collect(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """``rover`` and ``python -m rover`` end through :func:`rover.cli.run`: the exit code
    is the command's, and the cycle collector has nothing left to walk at finalization."""
    import gc

    from rover import cli

    monkeypatch.setattr(cli, "main", lambda: 3)
    try:
        with pytest.raises(SystemExit) as exit_info:
            cli.run()
        assert exit_info.value.code == 3
        # What the collector would walk at finalization: only what the exit made.
        assert len(gc.get_objects()) < gc.get_freeze_count() / 100
    finally:
        gc.unfreeze()
