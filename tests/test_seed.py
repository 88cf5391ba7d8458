"""Tests of the seed mode (:mod:`autopilot.seed`) and ``rover seed`` (:mod:`rover.seed_cmd`)."""

from __future__ import annotations

import argparse
import importlib
import json
import math
import struct
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from autopilot.seed import SeedResult, run_seed
from rover import seed_cmd
from rover.errors import UsageError

# ---------------------------------------------------------------------------
# (a) A literal transcription of Listings 1 and 2, written independently of
# autopilot.seed: growing lists, MATLAB (1-based) indices through the helpers
# below, and the P = P(1:end-1,:) trim. The arithmetic primitives (np.cos,
# np.sin, np.linalg.inv, @) are the ones MATLAB's expressions map to.
# ---------------------------------------------------------------------------

Matrix = list[list[float]]


def _get(M: Matrix, i: int) -> list[float]:
    """M(i,:) with a 1-based row index."""
    assert i >= 1
    return M[i - 1]


def _set(M: Matrix, i: int, row: list[float]) -> None:
    """M(i,:) = row, growing M with zero rows as MATLAB does."""
    assert i >= 1
    while len(M) < i:
        M.append([0.0] * len(row))
    M[i - 1] = list(row)


def _linspace(d1: float, d2: float, n: int) -> list[float]:
    """MATLAB linspace: d1 + (0:n1).*(d2 - d1)./n1, then y(end) = d2."""
    n1 = n - 1
    y = [d1 + (k * (d2 - d1)) / n1 for k in range(0, n1 + 1)]
    y[n - 1] = d2
    return y


def ack_steer(
    Pin: list[float], Pfi: list[float], Pg: Matrix, Phg: Matrix, h: float, j1: int
) -> tuple[Matrix, Matrix, int]:
    dt = 0.1
    t = [k * dt for k in range(0, 2001)]  # t = 0:dt:200
    P = [list(row) for row in Pg]
    _set(P, j1, [Pin[0], Pin[1], Pin[2]])
    Pr = [Pfi[0], Pfi[1]]
    K = np.array([[0.5, 0.0], [0.0, 0.5]])
    Ph = [list(row) for row in Phg]
    j = j1
    for j in range(j1, j1 + len(t) + 1):  # for j = j1:j1+length(t)
        Pj = _get(P, j)
        _set(Ph, j, [Pj[0] + h * np.cos(Pj[2]), Pj[1] + h * np.sin(Pj[2])])
        Phj = _get(Ph, j)
        E = np.array([[Phj[0] - Pr[0]], [Phj[1] - Pr[1]]])
        R = np.array([[np.cos(Pj[2]), -h * np.sin(Pj[2])], [np.sin(Pj[2]), h * np.cos(Pj[2])]])
        A = -np.linalg.inv(R) @ K @ E
        v = A[0, 0]
        w = A[1, 0]
        _set(
            P,
            j + 1,
            [
                v * np.cos(Pj[2]) * dt + Pj[0],
                v * np.sin(Pj[2]) * dt + Pj[1],
                w * dt + Pj[2],
            ],
        )
        if max(abs(E[0, 0]), abs(E[1, 0])) < 0.001:
            break
    P = P[0 : len(P) - 1]  # P = P(1:end-1,:)
    return P, Ph, j


def robot_path_ack(
    P_in: list[float], P_fi: list[float], NP: int, h: float = 0.05
) -> tuple[Matrix, Matrix, list[float], int, bool]:
    dt = 0.1
    Pvec = [[0.0, 0.0, 0.0] for _ in range(NP)]
    for i in range(1, 4):
        column = _linspace(P_in[i - 1], P_fi[i - 1], NP)
        for r in range(1, NP + 1):
            Pvec[r - 1][i - 1] = column[r - 1]
    j1 = 1
    Pg: Matrix = [[0.0, 0.0, 0.0]]
    Phg: Matrix = [[0.0, 0.0]]
    P: Matrix = []
    Ph: Matrix = []
    j = 1
    every_segment_broke = True
    for i in range(1, NP):
        P, Ph, j = ack_steer(_get(Pvec, i), _get(Pvec, i + 1), Pg, Phg, h, j1)
        # The loop broke iff the break test holds on its last row j.
        E = [_get(Ph, j)[0] - _get(Pvec, i + 1)[0], _get(Ph, j)[1] - _get(Pvec, i + 1)[1]]
        every_segment_broke = every_segment_broke and bool(max(abs(E[0]), abs(E[1])) < 0.001)
        _set(Pvec, i + 1, P[len(P) - 1])
        Pg = P
        Phg = Ph
        j1 = j
    t = [dt * k for k in range(1, j + 1)]
    return P, Ph, t, j, every_segment_broke


TRANSCRIPTION_CASES = [
    ((5.0, 5.0, 0.0), (1.0, 4.0, 0.0), 20, 0.05),
    ((5.0, 5.0, 0.0), (1.0, 4.0, 0.0), 2, 0.05),
    ((5.2, 5.4, 0.0), (5.7, 4.9, 0.0), 20, 0.05),
    ((5.2, 5.4, 0.0), (5.7, 4.9, 0.0), 2, 0.05),
    ((0.0, 0.0, 1.0), (3.0, -2.0, 0.7), 5, 0.05),
    ((-1.5, 2.0, -2.5), (2.0, 1.0, 0.0), 7, 0.2),
    ((0.0, 0.0, 0.0), (2.0, 1.0, 0.0), 4, -0.1),
]


@pytest.mark.parametrize(("start", "goal", "segments", "h"), TRANSCRIPTION_CASES)
def test_matches_literal_transcription(
    start: tuple[float, float, float],
    goal: tuple[float, float, float],
    segments: int,
    h: float,
) -> None:
    P, Ph, t, j, broke = robot_path_ack(list(start), list(goal), segments, h)
    result = run_seed(start, goal, segments=segments, h=h)
    assert result.steps == j
    assert result.P.shape == (j, 3) == (len(P), 3)
    assert result.Ph.shape == (j, 2) == (len(Ph), 2)
    assert result.t_s.shape == (j,)
    assert result.converged is broke
    np.testing.assert_allclose(result.P, np.array(P), rtol=0, atol=1e-12)
    np.testing.assert_allclose(result.Ph, np.array(Ph), rtol=0, atol=1e-12)
    np.testing.assert_allclose(result.t_s, np.array(t), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(result.final, np.array(P[-1]))
    np.testing.assert_array_equal(result.final_h, np.array(Ph[-1]))
    xy = np.array(P)[:, :2]
    expected_length = sum(math.dist(xy[k], xy[k + 1]) for k in range(len(xy) - 1))
    assert result.path_length_m == pytest.approx(expected_length, rel=1e-12, abs=1e-12)


# ---------------------------------------------------------------------------
# (b) The report's cases.
# ---------------------------------------------------------------------------


def test_report_twenty_segments_converges() -> None:
    result = run_seed((5.0, 5.0, 0.0), (1.0, 4.0, 0.0), segments=20)
    assert result.converged
    # The look-ahead point reaches the goal (the break test of the last segment).
    assert np.max(np.abs(result.final_h - np.array([1.0, 4.0]))) < 1e-3
    # The robot centre stays h behind the look-ahead point.
    x, y, theta = result.final
    assert math.hypot(result.final_h[0] - x, result.final_h[1] - y) == pytest.approx(0.05)
    assert result.final_h[0] == pytest.approx(x + 0.05 * math.cos(theta))
    # Regression values of this transcription (computed once from autopilot.seed,
    # not taken from the report, which gives only figures).
    assert result.steps == 2000
    assert result.path_length_m == pytest.approx(4.1031908788773315, abs=1e-9)
    np.testing.assert_allclose(
        result.final, [1.0494760253369901, 4.012369006334249, -2.8966139904628974], atol=1e-9
    )
    np.testing.assert_allclose(result.final_h, [1.000968900329724, 4.000242225082431], atol=1e-9)
    assert result.t_s[-1] == pytest.approx(200.0)


def test_report_two_points_does_not_converge() -> None:
    result = run_seed((5.0, 5.0, 0.0), (1.0, 4.0, 0.0), segments=2)
    assert result.converged is False
    # One segment that never breaks: j = j1 + length(t) = 1 + 2001.
    assert result.steps == 2002
    assert result.P.shape == (2002, 3)
    assert result.Ph.shape == (2002, 2)
    assert np.all(np.isfinite(result.P))
    # The discrete loop settles into a period-2 orbit (θ flips by about π each
    # step) about π·h/(K·dt) = π m from the goal: the robot stalls.
    distance = math.dist(result.final_h.tolist(), (1.0, 4.0))
    assert distance == pytest.approx(math.pi, abs=0.01)
    # Regression values of this transcription.
    assert result.path_length_m == pytest.approx(7.479476639369216, abs=1e-6)


def test_report_small_case() -> None:
    result = run_seed((5.2, 5.4, 0.0), (5.7, 4.9, 0.0), segments=20)
    assert result.converged
    assert np.max(np.abs(result.final_h - np.array([5.7, 4.9]))) < 1e-3
    # Regression values of this transcription.
    assert result.steps == 1235
    assert result.path_length_m == pytest.approx(0.68263377783637, abs=1e-9)


def test_goal_heading_is_never_used() -> None:
    a = run_seed((0.0, 0.0, 0.3), (2.0, -1.0, 0.0), segments=6)
    b = run_seed((0.0, 0.0, 0.3), (2.0, -1.0, 2.5), segments=6)
    assert a.steps == b.steps
    np.testing.assert_array_equal(a.P, b.P)
    np.testing.assert_array_equal(a.Ph, b.Ph)


def test_segments_share_their_boundary_row() -> None:
    # With an h so small that the start already satisfies the break test, every
    # segment breaks on its first iteration and j never advances.
    result = run_seed((1.0, 2.0, 0.5), (1.0, 2.0, 0.5), segments=5, h=1e-4)
    assert result.converged
    assert result.steps == 1
    np.testing.assert_array_equal(result.P, [[1.0, 2.0, 0.5]])
    np.testing.assert_array_equal(result.t_s, [0.1])
    assert result.path_length_m == 0.0


def test_result_is_frozen_and_read_only() -> None:
    result = run_seed((5.2, 5.4, 0.0), (5.7, 4.9, 0.0), segments=3)
    assert isinstance(result, SeedResult)
    with pytest.raises(AttributeError):
        result.steps = 3  # type: ignore[misc]
    with pytest.raises(ValueError):
        result.P[0, 0] = 1.0


def test_overflow_is_kept_not_clipped() -> None:
    with np.errstate(all="raise"):  # run_seed must silence numpy itself
        result = run_seed((0.0, 0.0, 0.0), (1e308, -1e308, 0.0), segments=2)
    assert result.converged is False
    assert result.steps == 2002
    assert not np.all(np.isfinite(result.P))


# ---------------------------------------------------------------------------
# (c) Input validation.
# ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"segments": 1}, "segments must be at least 2"),
        ({"segments": 0}, "segments must be at least 2"),
        ({"segments": 2.5}, "segments must be an integer"),
        ({"segments": True}, "segments must be an integer"),
        ({"h": 0.0}, "h must be non-zero"),
        ({"h": math.nan}, "h must be finite"),
        ({"dt": 0.0}, "dt must be positive"),
        ({"dt": -0.1}, "dt must be positive"),
        ({"dt": math.inf}, "dt must be finite"),
        ({"horizon_s": -1.0}, "horizon_s must be non-negative"),
        ({"horizon_s": 1e9}, "horizon_s / dt must be at most"),
        ({"start": (0.0, math.nan, 0.0)}, "start must be finite"),
        ({"start": (0.0, 1.0)}, "start must be three numbers"),
        ({"start": ("a", 1.0, 2.0)}, "start must be three numbers"),
        ({"goal": (math.inf, 0.0, 0.0)}, "goal must be finite"),
    ],
)
def test_validation(kwargs: dict[str, Any], message: str) -> None:
    arguments: dict[str, Any] = {"start": (5.0, 5.0, 0.0), "goal": (1.0, 4.0, 0.0)}
    arguments.update(kwargs)
    with pytest.raises(ValueError, match=message):
        run_seed(**arguments)


# ---------------------------------------------------------------------------
# (d) The CLI, through a parser of its own (rover.cli also imports sim_cmd,
# which is written elsewhere) and, when available, through rover.cli.main.
# ---------------------------------------------------------------------------


def _main(argv: list[str]) -> int:
    """What rover.cli.main does, with only the seed subcommand registered."""
    parser = argparse.ArgumentParser(prog="rover")
    subparsers = parser.add_subparsers(dest="command", required=True)
    seed_cmd.register(subparsers)
    args = parser.parse_args(argv)
    try:
        code: int = args.func(args)
    except UsageError:
        return 2
    return code


REPORT_ARGS = ["seed", "--start", "5,5,0", "--goal", "1,4,0"]


def test_cli_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert _main([*REPORT_ARGS, "--json"]) == 0
    out = capsys.readouterr().out
    assert out.count("\n") == 1
    document = json.loads(out)
    assert set(document) == {"steps", "final", "final_h", "path_length", "converged"}
    assert document["steps"] == 2000
    assert document["converged"] is True
    assert len(document["final"]) == 3
    assert document["final_h"] == pytest.approx([1.0, 4.0], abs=1e-3)
    assert document["path_length"] == pytest.approx(4.1031908788773315, abs=1e-9)


def test_cli_json_goal_theta_optional_and_options(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["seed", "--start", "5,5,0", "--goal", "1,4", "--segments", "2", "--json"]
    assert _main([*argv, "--h", "0.05", "--dt", "0.1"]) == 0
    document = json.loads(capsys.readouterr().out)
    assert document["steps"] == 2002
    assert document["converged"] is False


def test_cli_negative_values_with_equals(capsys: pytest.CaptureFixture[str]) -> None:
    assert _main(["seed", "--start=-1,-2,-0.5", "--goal=1,-4", "--h=-0.1", "--json"]) == 0
    document = json.loads(capsys.readouterr().out)
    expected = run_seed((-1.0, -2.0, -0.5), (1.0, -4.0, 0.0), h=-0.1)
    assert document["steps"] == expected.steps
    assert document["final"] == expected.final.tolist()


def test_cli_json_maps_non_finite_to_null(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["seed", "--start", "0,0,0", "--goal", "1e308,-1e308", "--segments", "2", "--json"]
    assert _main(argv) == 0
    out = capsys.readouterr().out
    assert "NaN" not in out
    assert "Infinity" not in out
    document = json.loads(out)
    assert document["converged"] is False
    assert None in document["final"]


def test_cli_summary(capsys: pytest.CaptureFixture[str]) -> None:
    assert _main(REPORT_ARGS) == 0
    out = capsys.readouterr().out
    assert "converged" in out
    assert "2000" in out


@pytest.mark.slow
def test_cli_plot(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out_png = tmp_path / "seed.png"
    assert _main([*REPORT_ARGS, "--segments", "2", "--plot", str(out_png)]) == 0
    data = out_png.read_bytes()
    assert data.startswith(b"\x89PNG\r\n\x1a\n")
    width, height = struct.unpack(">II", data[16:24])
    assert width > 0 and height > 0
    assert str(out_png) in capsys.readouterr().out


def test_cli_plot_unwritable(tmp_path: Path) -> None:
    target = tmp_path / "missing-dir" / "seed.png"
    assert _main([*REPORT_ARGS, "--plot", str(target)]) == 2


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--start", "5,5", "--goal", "1,4"], "--start: expected X,Y,THETA"),
        (["--start", "5,5,0,1", "--goal", "1,4"], "--start: expected X,Y,THETA"),
        (["--start", "5,x,0", "--goal", "1,4"], "--start: 'x' is not a number"),
        (["--start", "5,nan,0", "--goal", "1,4"], "--start: 'nan' is not a finite number"),
        (["--start", "5,5,0", "--goal", "1"], "--goal: expected X,Y or X,Y,THETA"),
        (["--start", "5,5,0", "--goal", "1,4", "--segments", "1"], "at least 2"),
        (["--start", "5,5,0", "--goal", "1,4", "--segments", "2.5"], "not an integer"),
        (["--start", "5,5,0", "--goal", "1,4", "--h", "0"], "--h: must be non-zero"),
        (["--start", "5,5,0", "--goal", "1,4", "--h", "abc"], "--h: 'abc' is not a number"),
        (["--start", "5,5,0", "--goal", "1,4", "--dt", "-1"], "--dt: must be positive"),
        (["--start", "5,5,0", "--goal", "1,4", "--dt", "1e-9"], "horizon_s / dt"),
    ],
)
def test_cli_bad_values(argv: list[str], message: str) -> None:
    parser = argparse.ArgumentParser(prog="rover")
    seed_cmd.register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["seed", *argv])
    with pytest.raises(UsageError, match=message.replace("(", r"\(")):
        args.func(args)
    assert _main(["seed", *argv]) == 2


def test_cli_missing_required_option() -> None:
    with pytest.raises(SystemExit) as excinfo:
        _main(["seed", "--start", "5,5,0"])
    assert excinfo.value.code == 2


def test_rover_cli_main(capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("rover.sim_cmd")
    # Imported by name so that type checking this file does not depend on sim_cmd.
    main = importlib.import_module("rover.cli").main

    assert main([*REPORT_ARGS, "--json"]) == 0
    document = json.loads(capsys.readouterr().out)
    assert set(document) == {"steps", "final", "final_h", "path_length", "converged"}
    assert main(["seed", "--start", "5,5", "--goal", "1,4"]) == 2
    assert "rover seed: error:" in capsys.readouterr().err
