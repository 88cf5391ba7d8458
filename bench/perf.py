"""Issue 15's performance figures in one table, each beside its target and ArduPilot's.

Run: ``python -m bench.perf [--quick] [--skip-ardupilot]``; 7 to 8 minutes on a
2-core machine (``--quick``: about 4). Prints the start-up of the commands, the loop
against the bare reference loop, the whole ``rover sim`` command, ``rover sitl``'s
speed-up and CPU, and the corners, with ArduPilot's SITL beside them where present.
It always exits 0: benchmarks never gate on absolute time.

See docs/benches.md, "python -m bench.perf".
"""

from __future__ import annotations

import argparse
import json
import math
import os
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from bench import corners
from bench.bare_loop import BareResult, run_bare
from bench.conformance import peers
from bench.corners import CornerRow
from bench.startup import StartupRow
from bench.storm import CpuSample, SpeedupResult

REPO = Path(__file__).resolve().parent.parent
LOOP_SCENARIO = "route_1km_sonar"
ROUTE = REPO / "sitl" / "scenarios" / "route_1km.waypoints"
TARGET_LOOP_RATIO = 1.5
TARGET_COMMAND_OVERHEAD_S = 0.5
TARGET_COMMAND_RSS_MB = 120.0
#: ArduPilot SITL instances of this bench (TCP 5760 + 10·I).
AP_INSTANCES = range(70, 80)
#: ArduPilot asked this much to find its top speed-up.
AP_TOP_ASKED = 1000.0
#: Seconds from ArduPilot's port opening at 1× to the start of its CPU window.
AP_CPU_WARMUP_S = 2.0


@dataclass(frozen=True, slots=True, kw_only=True)
class Settings:
    """How long each part runs."""

    repeats: int
    command_runs: int
    startup_runs: int
    speedup_wall_s: float
    cpu_s: float
    quick_corners: bool

    @classmethod
    def of(cls, quick: bool) -> Settings:
        if quick:
            return cls(
                repeats=2,
                command_runs=1,
                startup_runs=1,
                speedup_wall_s=3.0,
                cpu_s=4.0,
                quick_corners=True,
            )
        return cls(
            repeats=4,
            command_runs=3,
            startup_runs=3,
            speedup_wall_s=6.0,
            cpu_s=10.0,
            quick_corners=False,
        )


# ---------------------------------------------------------------------------------------
# The table


@dataclass(frozen=True, slots=True, kw_only=True)
class Figure:
    """One measured figure, its target and ArduPilot's figure.

    ``target`` None: reported without a target. ``ardupilot`` None: no such figure (or
    no binary), printed "—"; NaN: measured and failed, printed "failed".
    """

    name: str
    measured: float
    unit: str
    target: float | None = None
    #: The target is an upper bound (≤); False: a lower bound (≥).
    at_most: bool = True
    ardupilot: float | None = None
    digits: int = 2

    @property
    def verdict(self) -> str:
        if self.target is None:
            return ""
        if not math.isfinite(self.measured):
            return "MISSED"
        held = self.measured <= self.target if self.at_most else self.measured >= self.target
        return "ok" if held else "MISSED"


def format_value(value: float | None, unit: str, digits: int) -> str:
    if value is None:
        return "—"
    if math.isnan(value):
        return "failed"
    if unit in ("×", ""):
        return f"{value:.{digits}f}{unit}"
    return f"{value:.{digits}f} {unit}"


def format_table(figures: Sequence[Figure]) -> list[str]:
    """The table's lines: figure, measured, target, ArduPilot, verdict."""
    rows = [("figure", "measured", "target", "ArduPilot", "")]
    for f in figures:
        target = (
            ""
            if f.target is None
            else f"{'≤' if f.at_most else '≥'} {format_value(f.target, f.unit, f.digits)}"
        )
        rows.append(
            (
                f.name,
                format_value(f.measured, f.unit, f.digits),
                target,
                format_value(f.ardupilot, f.unit, f.digits),
                f.verdict,
            )
        )
    widths = [max(len(row[i]) for row in rows) for i in range(4)]
    lines = [
        f"{name:<{widths[0]}}  {measured:>{widths[1]}}  {target:<{widths[2]}}  "
        f"{ap:>{widths[3]}}  {verdict}".rstrip()
        for name, measured, target, ap, verdict in rows
    ]
    lines.insert(1, "-" * len(lines[0]))
    held = [f for f in figures if f.target is not None]
    missed = [f.name for f in held if f.verdict == "MISSED"]
    lines.append(f"targets held: {len(held) - len(missed)} of {len(held)}")
    lines.extend(f"MISSED: {name}" for name in missed)
    return lines


# ---------------------------------------------------------------------------------------
# Our figures


@dataclass(frozen=True, slots=True, kw_only=True)
class LoopResult:
    """The stack's loop and the bare loop on the same scenario, the best of the repeats."""

    stack_us_per_cycle: float
    stack_rtf: float
    bare_us_per_cycle: float
    bare_rtf: float
    repeats: int
    stack_completed: bool
    bare_drove_route: bool

    @property
    def ratio(self) -> float:
        return self.stack_us_per_cycle / self.bare_us_per_cycle


@dataclass(frozen=True, slots=True, kw_only=True)
class CommandResult:
    """``rover sim … --no-plot`` as a child: wall beyond its loop, peak RSS."""

    overhead_s: float
    peak_rss_mb: float
    exit_codes: tuple[int, ...]


def measure_loop(repeats: int) -> LoopResult:
    """``LockstepRun(...).run()`` and :func:`run_bare`, interleaved, ``repeats`` each."""
    from sitl.runner import LockstepRun
    from sitl.scenario import load_scenario
    from sitl.scenarios import bundled

    scenario = load_scenario(bundled()[LOOP_SCENARIO])
    stack: list[tuple[float, float]] = []  # (µs per cycle, real-time factor)
    bare: list[BareResult] = []
    completed = True
    for i in range(repeats):
        # Alternate which goes first, so that neither always follows the other.
        for part in ("stack", "bare") if i % 2 == 0 else ("bare", "stack"):
            if part == "bare":
                bare.append(run_bare(scenario))
                continue
            sim = LockstepRun(scenario)
            started = time.perf_counter()
            log = sim.run()
            wall_s = time.perf_counter() - started
            cycles = len(log["time_s"])
            stack.append((1e6 * wall_s / cycles, log.duration_s / wall_s))
            completed = completed and log.completed
    best_stack = min(stack)
    best_bare = min(bare, key=lambda r: r.us_per_cycle)
    return LoopResult(
        stack_us_per_cycle=best_stack[0],
        stack_rtf=best_stack[1],
        bare_us_per_cycle=best_bare.us_per_cycle,
        bare_rtf=best_bare.realtime_factor,
        repeats=repeats,
        stack_completed=completed,
        bare_drove_route=all(r.drove_route for r in bare),
    )


def with_bytecode_cache(env: Mapping[str, str], cache_dir: Path) -> dict[str, str]:
    """``env`` for a child that keeps compiled bytecode in ``cache_dir``
    (``PYTHONPYCACHEPREFIX``), even where ``PYTHONDONTWRITEBYTECODE`` forbids writing
    it: then every start would compile every module from source, which no installed or
    once-run copy of the project does."""
    cached = {k: v for k, v in env.items() if k != "PYTHONDONTWRITEBYTECODE"}
    cached["PYTHONPYCACHEPREFIX"] = str(cache_dir)
    return cached


def measure_command(repeats: int) -> CommandResult:
    """``rover sim route_1km_sonar --no-plot`` ``repeats`` times, through bench.startup's
    launcher (its own peak RSS, not this process's), with a bytecode cache of its own
    (:func:`with_bytecode_cache`) that one run before them, not counted, fills."""
    from bench.startup import measure, rover_command

    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO), env.get("PYTHONPATH")]))
    overheads: list[float] = []
    peaks: list[float] = []
    codes: list[int] = []
    with tempfile.TemporaryDirectory(prefix="bench-perf-") as tmp:
        env = with_bytecode_cache(env, Path(tmp) / "pycache")
        for i in range(repeats + 1):
            out = Path(tmp) / f"sim-{i}"
            argv = [*rover_command(), "sim", LOOP_SCENARIO, "--no-plot", "--out", str(out)]
            wall_s, rss_mb, code = measure(argv, env)
            if i == 0:
                continue  # the run that compiled the cache
            codes.append(code)
            peaks.append(rss_mb)
            try:
                loop_s = float(json.loads((out / "metrics.json").read_text())["wall_s"])
            except (OSError, ValueError, KeyError, TypeError):
                continue
            overheads.append(wall_s - loop_s)
    return CommandResult(
        overhead_s=min(overheads, default=math.nan),
        peak_rss_mb=max(peaks, default=math.nan),
        exit_codes=tuple(sorted(set(codes))),
    )


# ---------------------------------------------------------------------------------------
# ArduPilot's figures


@dataclass(frozen=True, slots=True, kw_only=True)
class ArduPilotResult:
    """ArduPilot's SITL in this run (NaN: that measurement failed, see ``errors``)."""

    held_100: float
    top: float
    cpu_1x_pct: float
    corners: Mapping[str, CornerRow | None]
    errors: tuple[str, ...]
    cpu_1x_wakes_per_s: float = math.nan


def _sim_over_wall(conn: Any, window_s: float) -> float:
    """Simulated seconds (SYSTEM_TIME's ``time_boot_ms``) per wall second over a window."""
    first: tuple[float, int] | None = None
    last: tuple[float, int] | None = None
    end = time.monotonic() + window_s
    while time.monotonic() < end:
        msg = conn.recv_match(type="SYSTEM_TIME", blocking=True, timeout=1.0)
        if msg is None:
            continue
        at = time.monotonic()
        first = first or (at, msg.time_boot_ms)
        last = (at, msg.time_boot_ms)
    if first is None or last is None or last[0] <= first[0]:
        raise RuntimeError("no SYSTEM_TIME from ArduPilot")
    return (last[1] - first[1]) / 1000.0 / (last[0] - first[0])


def ardupilot_speedup(asked: float, window_s: float) -> float:
    """ArduPilot's achieved speed-up asked ``asked``, driving route_1km in AUTO."""
    from pymavlink import mavutil

    with peers.ardupilot(asked, peers.free_instance(AP_INSTANCES)) as peer:
        conn = mavutil.mavlink_connection(peer.url, source_system=255)
        try:
            if conn.wait_heartbeat(timeout=30) is None:
                raise RuntimeError("no heartbeat from ArduPilot")
            if not corners.upload_mission(conn, ROUTE):
                raise RuntimeError("ArduPilot refused the mission")
            corners.arm_in_auto(conn)
            return _sim_over_wall(conn, window_s)
        finally:
            conn.close()


def ardupilot_cpu_1x(cpu_s: float) -> CpuSample:
    """ArduPilot's share of one core (%) and wake-ups at 1×, one TCP ground station
    draining it."""
    from bench.storm import DrainingGcs, cpu_sample

    with (
        peers.ardupilot(1.0, peers.free_instance(AP_INSTANCES)) as peer,
        DrainingGcs.tcp(peer.port) as gcs,
    ):
        assert peer.pid is not None
        time.sleep(AP_CPU_WARMUP_S)
        share = cpu_sample(peer.pid, cpu_s)
        if gcs.received == 0:
            raise RuntimeError("ArduPilot sent the ground station nothing")
    return share


def ardupilot_corners(errors: list[str]) -> dict[str, CornerRow | None]:
    """``bench.corners.run_ardupilot`` per frame (a second try when it balks), on this
    bench's instances; None for a frame not driven (why: in ``errors``)."""
    found: dict[str, CornerRow | None] = {}
    for frame in corners.FRAMES:
        found[frame] = None
        for attempt in (1, 2):
            try:
                found[frame] = corners.run_ardupilot(frame, AP_INSTANCES)
                break
            except Exception as exc:  # reported under the table
                if attempt == 2:
                    errors.append(f"ArduPilot corners, {frame}: {type(exc).__name__}: {exc}")
    return found


def _attempt(errors: list[str], what: str, measure: Callable[[], float]) -> float:
    try:
        return measure()
    except Exception as exc:  # a bench reports the part that failed and goes on
        errors.append(f"ArduPilot {what}: {type(exc).__name__}: {exc}")
        return math.nan


def measure_ardupilot_speed(settings: Settings) -> ArduPilotResult:
    """ArduPilot's speed-ups and CPU at 1× (its corners not yet: see
    :func:`with_ardupilot_corners`)."""
    errors: list[str] = []
    held = _attempt(errors, "at 100×", lambda: ardupilot_speedup(100.0, settings.speedup_wall_s))
    top = _attempt(
        errors,
        f"asked {AP_TOP_ASKED:g}×",
        lambda: ardupilot_speedup(AP_TOP_ASKED, settings.speedup_wall_s),
    )
    try:
        cpu = ardupilot_cpu_1x(settings.cpu_s)
    except Exception as exc:  # a bench reports the part that failed and goes on
        errors.append(f"ArduPilot CPU at 1×: {type(exc).__name__}: {exc}")
        cpu = CpuSample(pct=math.nan, wakes_per_s=math.nan)
    return ArduPilotResult(
        held_100=held,
        top=top,
        cpu_1x_pct=cpu.pct,
        cpu_1x_wakes_per_s=cpu.wakes_per_s,
        corners={},
        errors=tuple(errors),
    )


def with_ardupilot_corners(result: ArduPilotResult) -> ArduPilotResult:
    errors = list(result.errors)
    found = ardupilot_corners(errors)
    return replace(result, corners=found, errors=tuple(errors))


# ---------------------------------------------------------------------------------------
# Figures from results (pure: the tests give them results)


def startup_figures(rows: Sequence[StartupRow]) -> list[Figure]:
    from bench.startup import TARGET_RSS_MB, TARGET_WALL_S

    floor = [row for row in rows if row.baseline]
    measured = [row for row in rows if not row.baseline and row.codes == (0,)]
    figures = [
        Figure(name="python -c pass: wall (the floor)", measured=row.wall_s, unit="s")
        for row in floor
    ]
    label = f"no-vehicle commands ({len(measured)}): worst"
    worst_wall = max((row.wall_s for row in measured), default=math.nan)
    worst_rss = max((row.peak_rss_mb for row in measured), default=math.nan)
    figures += [
        Figure(name=f"{label} wall", measured=worst_wall, unit="s", target=TARGET_WALL_S),
        Figure(
            name=f"{label} peak RSS",
            measured=worst_rss,
            unit="MB",
            target=TARGET_RSS_MB,
            digits=1,
        ),
    ]
    return figures


def loop_figures(loop: LoopResult) -> list[Figure]:
    name = f"{LOOP_SCENARIO} loop"
    return [
        Figure(name=f"{name}: rover sim, µs per cycle", measured=loop.stack_us_per_cycle,
               unit="µs", digits=1),
        Figure(name=f"{name}: bare reference, µs per cycle", measured=loop.bare_us_per_cycle,
               unit="µs", digits=1),
        Figure(name=f"{name}: rover sim, real-time factor", measured=loop.stack_rtf,
               unit="×", digits=0),
        Figure(name=f"{name}: bare reference, real-time factor", measured=loop.bare_rtf,
               unit="×", digits=0),
        Figure(name=f"{name}: rover sim / bare (µs per cycle)", measured=loop.ratio, unit="×",
               target=TARGET_LOOP_RATIO),
    ]  # fmt: skip


def command_figures(command: CommandResult) -> list[Figure]:
    name = f"rover sim {LOOP_SCENARIO} --no-plot"
    return [
        Figure(
            name=f"{name}: wall beyond its loop",
            measured=command.overhead_s,
            unit="s",
            target=TARGET_COMMAND_OVERHEAD_S,
        ),
        Figure(
            name=f"{name}: peak RSS",
            measured=command.peak_rss_mb,
            unit="MB",
            target=TARGET_COMMAND_RSS_MB,
            digits=1,
        ),
    ]


def speedup_figures(result: SpeedupResult, ap: ArduPilotResult | None) -> list[Figure]:
    from bench.storm import (
        FLOOR_RATE_HZ,
        TARGET_CPU_1X_PCT,
        TARGET_SHARE_OF_HEADLESS_TOP,
        TARGET_SPEEDUP_100,
        TOP_ASKED,
    )

    achieved = {row.asked: row.achieved for row in result.rows}
    cycle = result.cycle
    ceiling = TARGET_SHARE_OF_HEADLESS_TOP * result.headless_rtf
    share = f"{100 * TARGET_SHARE_OF_HEADLESS_TOP:.0f} % of headless"
    figures = [
        Figure(name="rover sitl route_1km --speedup 100: achieved",
               measured=achieved.get(100.0, math.nan), unit="×", target=TARGET_SPEEDUP_100,
               at_most=False, ardupilot=None if ap is None else ap.held_100, digits=1),
        Figure(name=f"rover sitl --speedup {TOP_ASKED:g} (its top): achieved (≥ {share}; AP asked "
                    f"{AP_TOP_ASKED:g})",
               measured=achieved.get(TOP_ASKED, math.nan), unit="×",
               target=ceiling if math.isfinite(ceiling) else math.nan, at_most=False,
               ardupilot=None if ap is None else ap.top, digits=1),
        Figure(name="rover sim route_1km (headless): real-time factor",
               measured=result.headless_rtf, unit="×", digits=0),
        Figure(name="rover sitl at 1×: CPU, % of a core", measured=result.cpu_1x_pct, unit="%",
               target=TARGET_CPU_1X_PCT, ardupilot=None if ap is None else ap.cpu_1x_pct),
        Figure(name="rover sitl at 1×: wake-ups per second", measured=result.cpu_1x_wakes_per_s,
               unit="/s", digits=1,
               ardupilot=None if ap is None else ap.cpu_1x_wakes_per_s),
        Figure(name="rover sitl at 1×: CPU per wake-up", unit="µs", digits=0,
               measured=CpuSample(pct=result.cpu_1x_pct,
                                  wakes_per_s=result.cpu_1x_wakes_per_s).us_per_wake,
               ardupilot=None if ap is None else CpuSample(
                   pct=ap.cpu_1x_pct, wakes_per_s=ap.cpu_1x_wakes_per_s).us_per_wake),
        Figure(name="rover sitl at 1×, no ground station: CPU, % of a core",
               measured=result.cpu_1x_no_gcs_pct, unit="%"),
        Figure(name=f"asyncio loop only waking {FLOOR_RATE_HZ:g}×/s: CPU, % of a core",
               measured=result.cpu_floor_pct, unit="%"),
        Figure(name="rover sitl route_1km: a cycle's CPU, back to back", unit="µs", digits=0,
               measured=math.nan if cycle is None else cycle.back_to_back_us),
        Figure(name=f"rover sitl route_1km: a cycle's CPU, in a batch after "
                    f"{1000 / FLOOR_RATE_HZ:g} ms asleep (as at 1×)", unit="µs", digits=0,
               measured=math.nan if cycle is None else cycle.after_sleep_us),
    ]  # fmt: skip
    return figures


def corner_figures(rows: Sequence[CornerRow], ap: ArduPilotResult | None) -> list[Figure]:
    """Corner, time over plan and straight RMS of each row; ArduPilot's route_1km figures
    beside the ideal-sensor rows of route_1km, frame by frame."""
    figures: list[Figure] = []
    for row in rows:
        peer: CornerRow | None = None
        beside = ap is not None and row.route == "route_1km" and row.sensors == "ideal"
        if ap is not None and beside:
            peer = ap.corners.get(row.frame)
        ideal = row.target_m is not None
        ap_corner = ap_ratio = None
        if beside:
            ap_corner = math.nan if peer is None else peer.corner_m
            ap_ratio = math.nan if peer is None else peer.time_ratio
        name = f"corners {row.route} {row.frame} {row.sensors}"
        if not row.completed:
            name += " (NOT completed)"
        figures += [
            Figure(name=f"{name}: worst from legs", measured=row.corner_m, unit="m",
                   target=row.target_m, ardupilot=ap_corner, digits=3),
            Figure(name=f"{name}: time / planned", measured=row.time_ratio, unit="×",
                   target=corners.TARGET_TIME_RATIO if ideal else None,
                   ardupilot=ap_ratio),
            Figure(name=f"{name}: straight RMS", measured=1000.0 * row.straight_rms_m,
                   unit="mm", target=1000.0 * corners.TARGET_STRAIGHT_RMS_M if ideal else None,
                   digits=1),
        ]  # fmt: skip
    return figures


# ---------------------------------------------------------------------------------------


@dataclass(slots=True)
class Run:
    """What one ``bench.perf`` run collected: figures and notes, in order."""

    figures: list[Figure]
    notes: list[str]

    def part(self, what: str, measure: Callable[[], list[Figure]]) -> None:
        """Add ``measure()``'s figures, or a note of why there are none."""
        started = time.monotonic()
        try:
            self.figures += measure()
        except Exception as exc:  # a bench reports the part that failed and goes on
            self.notes.append(f"{what} not measured: {type(exc).__name__}: {exc}")
        self.notes.append(f"{what}: {time.monotonic() - started:.0f} s")


def collect(settings: Settings, ardupilot: bool) -> Run:
    """Every part (see the module doc); each of ArduPilot's just before ours."""
    from bench.startup import run_startup
    from bench.storm import run_speedup

    run = Run(figures=[], notes=[])
    print("… commands that run no vehicle", flush=True)
    run.part("startup", lambda: startup_figures(run_startup(settings.startup_runs)))
    print(f"… {LOOP_SCENARIO}: rover sim loop and bare loop", flush=True)

    def loop() -> list[Figure]:
        result = measure_loop(settings.repeats)
        if not result.bare_drove_route:
            run.notes.append("the bare loop did not reach every waypoint")
        if not result.stack_completed:
            run.notes.append(f"rover sim's loop did not complete {LOOP_SCENARIO}")
        return loop_figures(result)

    run.part("loop", loop)
    print(f"… rover sim {LOOP_SCENARIO} --no-plot as a command", flush=True)

    def command() -> list[Figure]:
        result = measure_command(settings.command_runs)
        if result.exit_codes != (0,):
            run.notes.append(f"rover sim exit codes: {result.exit_codes}")
        return command_figures(result)

    run.part("command", command)
    ap: ArduPilotResult | None = None
    if ardupilot:
        print("… ArduPilot's SITL: speed-ups and CPU at 1×", flush=True)
        started = time.monotonic()
        ap = measure_ardupilot_speed(settings)
        run.notes.append(f"ArduPilot speed-ups and CPU: {time.monotonic() - started:.0f} s")
    print("… rover sitl: speed-ups and CPU at 1×", flush=True)

    def speedup() -> list[Figure]:
        result = run_speedup(wall_s=settings.speedup_wall_s, cpu_s=settings.cpu_s)
        return speedup_figures(result, ap)

    run.part("rover sitl", speedup)
    if ap is not None:
        print("… ArduPilot's SITL: corners on route_1km", flush=True)
        started = time.monotonic()
        ap = with_ardupilot_corners(ap)
        run.notes.append(f"ArduPilot corners: {time.monotonic() - started:.0f} s")
        run.notes[:0] = list(ap.errors)
    print("… corners", flush=True)
    run.part(
        "corners",
        lambda: corner_figures(corners.run_corners(quick=settings.quick_corners), ap),
    )
    return run


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.perf", description=__doc__)
    parser.add_argument("--quick", action="store_true", help="fewer repeats, shorter windows")
    parser.add_argument(
        "--skip-ardupilot", action="store_true", help="do not run ArduPilot's SITL beside"
    )
    args = parser.parse_args(argv)
    settings = Settings.of(args.quick)
    binary = peers.ardupilot_binary()
    started = time.monotonic()
    load = os.getloadavg()
    print(
        f"bench.perf{' --quick' if args.quick else ''}: {os.cpu_count()} CPUs, load "
        f"{load[0]:.2f} {load[1]:.2f} {load[2]:.2f}; ArduPilot: "
        f"{'skipped' if args.skip_ardupilot else (binary or 'not found (column: —)')}",
        flush=True,
    )
    run = collect(settings, ardupilot=binary is not None and not args.skip_ardupilot)
    print()
    print("\n".join(format_table(run.figures)))
    for note in run.notes:
        print(f"note: {note}")
    print(f"total: {time.monotonic() - started:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
