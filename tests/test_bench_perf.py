"""Tests of bench.perf and bench.bare_loop: the bare loop really drives a route, the table
marks what it is given, and the bench's parts run end to end (their figures sane, not
fast: no time is asserted)."""

from __future__ import annotations

import math
import sys
from dataclasses import replace
from pathlib import Path

import pytest

from autopilot.mission_files import read_mission_file
from autopilot.vehicle_model import Ackermann
from bench import perf
from bench.bare_loop import run_bare
from bench.conformance import peers
from bench.corners import CornerRow
from bench.perf import ArduPilotResult, CommandResult, Figure, LoopResult, format_table
from bench.startup import StartupRow
from bench.storm import CycleCost, SpeedupResult, SpeedupRow
from sitl.scenario import Scenario, load_scenario
from sitl.scenarios import SCENARIO_DIR, bundled
from sitl.sensors import PROFILES


def _three_legs() -> Scenario:
    path = SCENARIO_DIR / "three_legs.waypoints"
    return replace(
        load_scenario(bundled()["square_ideal"]),
        mission=read_mission_file(path),
        mission_path=path,
        time_limit_s=120.0,
    )


@pytest.mark.parametrize("kit", ["ideal", "consumer_ackermann_sonar"])
def test_the_bare_loop_drives_a_short_route_to_its_end(kit: str) -> None:
    scenario = _three_legs()
    if kit != "ideal":
        sonar = load_scenario(bundled()["route_1km_sonar"]).sonar
        scenario = replace(scenario, profile=PROFILES["consumer"], model=Ackermann(), sonar=sonar)
    result = run_bare(scenario)
    assert result.drove_route
    assert result.waypoints_reached == result.waypoints == 3
    assert result.collisions == 0
    # It ended where the route does (truth, not the estimate), before the time limit.
    n, e = result.end_true_ne_m
    wn, we = result.last_waypoint_ne_m
    assert math.hypot(n - wn, e - we) < 4.0
    dt = 1.0 / scenario.control_rate_hz
    assert result.simulated_s == pytest.approx((result.cycles - 1) * dt)
    assert 10.0 < result.simulated_s < scenario.time_limit_s
    assert result.wall_s > 0.0
    assert result.us_per_cycle == pytest.approx(1e6 * result.wall_s / result.cycles)
    assert result.realtime_factor == pytest.approx(result.simulated_s / result.wall_s)


def test_a_bare_loop_that_runs_out_of_time_has_not_driven_the_route() -> None:
    result = run_bare(replace(_three_legs(), time_limit_s=5.0))
    assert not result.drove_route
    assert result.waypoints_reached < 3
    assert result.simulated_s == pytest.approx(5.0)


def test_verdicts_follow_the_targets_direction() -> None:
    assert Figure(name="a", measured=0.3, unit="s", target=0.3).verdict == "ok"
    assert Figure(name="a", measured=0.31, unit="s", target=0.3).verdict == "MISSED"
    assert Figure(name="a", measured=95.0, unit="×", target=95.0, at_most=False).verdict == "ok"
    assert Figure(name="a", measured=94.9, unit="×", target=95, at_most=False).verdict == "MISSED"
    assert Figure(name="a", measured=math.nan, unit="s", target=1.0).verdict == "MISSED"
    assert Figure(name="a", measured=5.0, unit="s").verdict == ""


def test_the_table_marks_each_figure_and_shows_ardupilots_beside() -> None:
    figures = [
        Figure(name="fast", measured=0.2, unit="s", target=0.3),
        Figure(name="slow", measured=0.4, unit="s", target=0.3),
        Figure(name="held", measured=97.0, unit="×", target=95.0, at_most=False, ardupilot=99.0),
        Figure(name="peer failed", measured=1.0, unit="%", target=2.0, ardupilot=math.nan),
        Figure(name="info", measured=123.0, unit="µs", digits=1),
    ]
    lines = format_table(figures)
    header, rule, *body = lines
    assert header.split() == ["figure", "measured", "target", "ArduPilot"]
    assert set(rule) == {"-"}
    rows = {line.split()[0]: line for line in body[:5]}
    assert rows["fast"].endswith("ok") and "≤ 0.30 s" in rows["fast"]
    assert rows["slow"].endswith("MISSED")
    assert "≥ 95.00×" in rows["held"] and "99.00×" in rows["held"]
    assert rows["held"].endswith("ok")
    assert "failed" in rows["peer"]
    assert rows["info"].endswith("—") and "123.0 µs" in rows["info"]
    assert rows["fast"].split()[-2] == "—"
    assert body[5:] == ["targets held: 3 of 4", "MISSED: slow"]


def _corner(frame: str, sensors: str, corner_m: float, target: float | None) -> CornerRow:
    return CornerRow(
        route="route_1km",
        frame=frame,
        sensors=sensors,
        corner_m=corner_m,
        straight_rms_m=0.002,
        mission_s=600.0,
        planned_s=500.0,
        completed=True,
        target_m=target,
    )


def _by_name(figures: list[Figure]) -> dict[str, Figure]:
    return {f.name: f for f in figures}


SPEEDUP = SpeedupResult(
    rows=(
        SpeedupRow(asked=100.0, achieved=97.0, overruns=0, gcs_datagrams=10),
        SpeedupRow(asked=1000.0, achieved=150.0, overruns=3, gcs_datagrams=10),
    ),
    headless_rtf=200.0,
    cpu_1x_pct=1.5,
    sigterm_1000x_s=0.1,
    cpu_1x_wakes_per_s=50.0,
    cpu_1x_no_gcs_pct=1.4,
    cpu_floor_pct=0.5,
    cycle=CycleCost(back_to_back_us=60.0, after_sleep_us=350.0),
)


def test_figures_take_their_targets_and_ardupilots_from_the_results() -> None:
    speed = SPEEDUP
    ap = ArduPilotResult(
        held_100=99.0,
        top=130.0,
        cpu_1x_pct=3.3,
        corners={"differential": _corner("differential", "ArduPilot", 0.66, None)},
        errors=(),
        cpu_1x_wakes_per_s=1100.0,
    )
    sitl = perf.speedup_figures(speed, ap)
    # 150 < 0.8 × 200; what the CPU figure is made of has no target of its own.
    assert [f.verdict for f in sitl] == ["ok", "MISSED", "", "ok", "", "", "", "", "", ""]
    assert sitl[1].target == pytest.approx(160.0)
    assert [f.ardupilot for f in sitl[:6]] == [99.0, 130.0, None, 3.3, 1100.0, pytest.approx(30.0)]
    # 1.5 % of a core over 50 wake-ups a second: 300 µs a wake-up.
    assert [f.measured for f in sitl[4:]] == [50.0, pytest.approx(300.0), 1.4, 0.5, 60.0, 350.0]
    assert sitl[6].ardupilot is None and sitl[7].ardupilot is None
    assert all(f.ardupilot is None for f in perf.speedup_figures(speed, None))

    rows = [
        _corner("differential", "ideal", 0.4, 0.5),
        _corner("ackermann", "ideal", 0.9, 0.8),
        _corner("differential", "consumer", 1.2, None),
    ]
    found = _by_name(perf.corner_figures(rows, ap))
    worst = "corners route_1km differential ideal: worst from legs"
    assert found[worst].verdict == "ok" and found[worst].ardupilot == 0.66
    time_ratio = found["corners route_1km differential ideal: time / planned"]
    assert time_ratio.measured == pytest.approx(1.2) and time_ratio.verdict == "ok"
    assert time_ratio.ardupilot == pytest.approx(1.2)
    # ArduPilot's Ackermann run failed: "failed" beside it, not "—".
    ackermann = found["corners route_1km ackermann ideal: worst from legs"]
    assert ackermann.verdict == "MISSED" and ackermann.ardupilot is not None
    assert math.isnan(ackermann.ardupilot)
    consumer = found["corners route_1km differential consumer: worst from legs"]
    assert consumer.verdict == "" and consumer.ardupilot is None
    assert found["corners route_1km differential ideal: straight RMS"].measured == 2.0

    loop = perf.loop_figures(
        LoopResult(
            stack_us_per_cycle=150.0,
            stack_rtf=133.0,
            bare_us_per_cycle=60.0,
            bare_rtf=330.0,
            repeats=3,
            stack_completed=True,
            bare_drove_route=True,
        )
    )
    assert loop[-1].measured == pytest.approx(2.5) and loop[-1].verdict == "MISSED"
    command = perf.command_figures(
        CommandResult(overhead_s=0.4, peak_rss_mb=130.0, exit_codes=(0,))
    )
    assert [f.verdict for f in command] == ["ok", "MISSED"]


def test_startup_figures_are_the_worst_command_beside_the_floor() -> None:
    rows = [
        StartupRow(name="python", argv=(), wall_s=0.02, peak_rss_mb=9.0, codes=(0,), baseline=True),
        StartupRow(name="a", argv=(), wall_s=0.12, peak_rss_mb=30.0, codes=(0,)),
        StartupRow(name="b", argv=(), wall_s=0.25, peak_rss_mb=61.0, codes=(0,)),
        StartupRow(name="broken", argv=(), wall_s=9.0, peak_rss_mb=900.0, codes=(2,)),
    ]  # fmt: skip
    floor, wall, rss = perf.startup_figures(rows)
    assert floor.measured == 0.02 and floor.target is None
    assert (wall.measured, wall.verdict) == (0.25, "ok")
    assert (rss.measured, rss.verdict) == (61.0, "MISSED")
    assert "(2)" in wall.name


def _given_parts(monkeypatch: pytest.MonkeyPatch) -> None:
    """Our parts replaced by given results (each is run for real by the slow tests);
    ``rover sitl``'s fails, and the table must still come out."""
    monkeypatch.setattr(
        "bench.startup.run_startup",
        lambda runs: [StartupRow(name="a", argv=(), wall_s=0.1, peak_rss_mb=40.0, codes=(0,))],
    )
    monkeypatch.setattr(
        perf,
        "measure_loop",
        lambda repeats: LoopResult(
            stack_us_per_cycle=80.0,
            stack_rtf=250.0,
            bare_us_per_cycle=60.0,
            bare_rtf=330.0,
            repeats=repeats,
            stack_completed=True,
            bare_drove_route=False,
        ),
    )
    monkeypatch.setattr(
        perf,
        "measure_command",
        lambda repeats: CommandResult(overhead_s=0.3, peak_rss_mb=100.0, exit_codes=(0,)),
    )

    def no_sitl(*args: object, **kwargs: object) -> SpeedupResult:
        raise RuntimeError("no vehicle today")

    monkeypatch.setattr("bench.storm.run_speedup", no_sitl)
    monkeypatch.setattr(
        "bench.corners.run_corners", lambda quick: [_corner("differential", "ideal", 0.3, 0.5)]
    )


def test_main_prints_one_table_from_its_parts_and_exits_0(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    _given_parts(monkeypatch)
    monkeypatch.setattr(peers, "ardupilot_binary", lambda: None)
    assert perf.main(["--quick"]) == 0
    out = capsys.readouterr().out
    assert "ArduPilot: not found (column: —)" in out
    assert "route_1km_sonar loop: rover sim / bare (µs per cycle)" in out
    assert "targets held: 8 of 8" in out
    assert "note: rover sitl not measured: RuntimeError: no vehicle today" in out
    assert "note: the bare loop did not reach every waypoint" in out


def test_ardupilots_figures_go_beside_ours_and_its_failures_are_said(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    _given_parts(monkeypatch)
    monkeypatch.setattr(peers, "ardupilot_binary", lambda: peers.PEER_DIR / "ardurover")

    def speedups_cpu_and_a_failure(settings: perf.Settings) -> ArduPilotResult:
        assert settings == perf.Settings.of(quick=True)
        return ArduPilotResult(
            held_100=99.0, top=math.nan, cpu_1x_pct=3.3, corners={}, errors=("ArduPilot x: y",)
        )

    def corners_of_one_frame(errors: list[str]) -> dict[str, CornerRow | None]:
        errors.append("ArduPilot corners, ackermann: never armed")
        return {"differential": _corner("differential", "ArduPilot", 0.66, None)}

    monkeypatch.setattr(perf, "measure_ardupilot_speed", speedups_cpu_and_a_failure)
    monkeypatch.setattr(perf, "ardupilot_corners", corners_of_one_frame)
    monkeypatch.setattr("bench.storm.run_speedup", lambda *args, **kwargs: SPEEDUP)
    assert perf.main(["--quick"]) == 0
    lines = capsys.readouterr().out.splitlines()
    out = "\n".join(lines)

    def row(part: str) -> str:
        (found,) = [line for line in lines if part in line and not line.startswith("MISSED")]
        return found

    assert row("ideal: worst from legs").endswith("0.660 m  ok")
    assert row("--speedup 100: achieved").endswith("99.0×  ok")
    assert row("--speedup 1000 (its top): achieved").endswith("failed  MISSED")
    assert row("rover sitl at 1×: CPU, %").endswith("3.30 %  ok")
    # ArduPilot's CPU measured without its wake-ups: its CPU per wake-up is not known.
    assert row("at 1×: CPU per wake-up").split()[-3:] == ["300", "µs", "failed"]
    assert "note: ArduPilot x: y" in out
    assert "note: ArduPilot corners, ackermann: never armed" in out
    assert perf.main(["--quick", "--skip-ardupilot"]) == 0
    assert "ArduPilot: skipped" in capsys.readouterr().out


@pytest.mark.slow
def test_the_quick_bench_runs_end_to_end_without_ardupilot(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    # --quick with its windows shortened further: every part runs, just not for long.
    shortest = perf.Settings(
        repeats=1, command_runs=1, startup_runs=1, speedup_wall_s=1.5, cpu_s=1.5,
        quick_corners=True,
    )  # fmt: skip
    monkeypatch.setattr(perf.Settings, "of", classmethod(lambda cls, quick: shortest))
    assert perf.main(["--quick", "--skip-ardupilot"]) == 0
    out = capsys.readouterr().out
    assert "not measured" not in out
    table = out[out.index("figure") :]
    for name in (
        "no-vehicle commands",
        "rover sim / bare",
        "wall beyond its loop",
        "--speedup 100: achieved",
        "at 1×: CPU",
        "a cycle's CPU, in a batch after 80 ms asleep",
        "corners hairpins ackermann ideal: worst from legs",
    ):
        assert name in table
    assert "the bare loop did not reach every waypoint" not in out


@pytest.mark.slow
def test_the_loop_and_the_bare_loop_measured_side_by_side() -> None:
    loop = perf.measure_loop(1)
    assert loop.bare_drove_route and loop.stack_completed
    assert loop.stack_us_per_cycle > 0.0 and loop.bare_us_per_cycle > 0.0
    assert loop.ratio == pytest.approx(loop.stack_us_per_cycle / loop.bare_us_per_cycle)
    # The same scenario: both real-time factors are its cycles over the same rate.
    assert loop.stack_rtf * loop.stack_us_per_cycle == pytest.approx(
        loop.bare_rtf * loop.bare_us_per_cycle, rel=1e-3
    )


@pytest.mark.slow
@pytest.mark.skipif(peers.ardupilot_binary() is None, reason="no ArduPilot SITL binary")
def test_ardupilot_speedup_and_cpu_are_measured() -> None:
    assert 1.0 < perf.ardupilot_speedup(100.0, 2.0) < 150.0
    cpu = perf.ardupilot_cpu_1x(2.0)
    assert 0.0 < cpu.pct < 100.0 and cpu.wakes_per_s > 0.0


def test_the_draining_ground_station_counts_what_reached_it_on_udp_and_tcp() -> None:
    import socket

    from bench.storm import DrainingGcs

    with DrainingGcs.udp() as gcs, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as vehicle:
        for size in (10, 20, 30):
            vehicle.sendto(b"x" * size, ("127.0.0.1", gcs.port))
    assert (gcs.datagrams, gcs.received) == (3, 60)

    with socket.create_server(("127.0.0.1", 0)) as server:
        with DrainingGcs.tcp(server.getsockname()[1]) as gcs:
            peer, _ = server.accept()
            with peer:
                peer.sendall(b"y" * 5000)
        assert gcs.received == 5000


def test_cpu_seconds_counts_this_process_work() -> None:
    import os

    from bench.storm import cpu_seconds

    before = cpu_seconds(os.getpid())
    total = sum(i * i for i in range(2_000_000))  # some work of this process's own
    assert total > 0
    assert cpu_seconds(os.getpid()) > before


def test_wakeups_count_every_thread_blocking_on_a_read() -> None:
    import os
    import threading

    from bench.storm import wakeups

    rounds = 200
    ping_r, ping_w = os.pipe()
    pong_r, pong_w = os.pipe()

    counted = threading.Event()

    def echo() -> None:
        for _ in range(rounds):
            os.write(pong_w, os.read(ping_r, 1))
        counted.wait()  # alive until counted: an ended thread's switches leave /proc

    before = wakeups(os.getpid())
    echoer = threading.Thread(target=echo)
    echoer.start()
    for _ in range(rounds):  # a ball in play: one of the two threads waits for it
        os.write(ping_w, b"x")
        assert os.read(pong_r, 1) == b"x"
    after = wakeups(os.getpid())
    counted.set()
    echoer.join()
    for fd in (ping_r, ping_w, pong_r, pong_w):
        os.close(fd)
    assert after - before >= rounds // 2
    assert wakeups(2**22 + 1) == 0  # no such process (above the kernel's pid limit)


def test_the_floor_process_wakes_at_the_cycle_rate() -> None:
    from bench.mavlink_common import running_child
    from bench.storm import FLOOR_RATE_HZ, cpu_sample

    command = [sys.executable, "-c", "from bench.storm import idle_loop; idle_loop()"]
    with running_child(command) as child:
        sample = cpu_sample(child.process.pid, 1.0)
    assert 0.7 * FLOOR_RATE_HZ < sample.wakes_per_s < 1.5 * FLOOR_RATE_HZ
    assert 0.0 < sample.pct < 50.0
    assert sample.us_per_wake == pytest.approx(1e4 * sample.pct / sample.wakes_per_s)


def test_the_command_runs_with_a_bytecode_cache_of_its_own(tmp_path: Path) -> None:
    env = {"PATH": "/bin", "PYTHONDONTWRITEBYTECODE": "1", "PYTHONPATH": "x"}
    cached = perf.with_bytecode_cache(env, tmp_path / "pycache")
    assert cached == {
        "PATH": "/bin",
        "PYTHONPATH": "x",
        "PYTHONPYCACHEPREFIX": str(tmp_path / "pycache"),
    }
    assert env["PYTHONDONTWRITEBYTECODE"] == "1"  # the caller's own is left as it was
