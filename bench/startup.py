"""How long the commands that run no vehicle take to answer, and their memory.

Run: ``python -m bench.startup [--runs 5]``. Printed per command (``rover --help``, every
``rover CMD --help``, ``rover mission show``, ``rover signing show``), after the bare
interpreter's row: the median wall time and the highest peak memory of the runs, beside
the targets (0.3 s, 60 MB). How they are measured is in docs/benches.md.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
WAYPOINTS = REPO / "sitl" / "scenarios" / "route_1km.waypoints"
TARGET_WALL_S = 0.3
TARGET_RSS_MB = 60.0
DEFAULT_RUNS = 5


@dataclass(frozen=True, slots=True, kw_only=True)
class StartupRow:
    """One command's figures over its runs."""

    name: str
    argv: tuple[str, ...]
    #: Median wall time of the runs, spawn to exit.
    wall_s: float
    #: Highest peak resident set of the runs, in MB (10^6 bytes).
    peak_rss_mb: float
    #: Exit codes seen (a command that fails is not measured, only reported).
    codes: tuple[int, ...]
    #: The bare interpreter: a floor, not held to the targets.
    baseline: bool = False

    @property
    def within_targets(self) -> bool:
        return self.wall_s <= TARGET_WALL_S and self.peak_rss_mb <= TARGET_RSS_MB


def rover_command() -> list[str]:
    """The ``rover`` console script beside this interpreter, else ``python -m rover``."""
    script = Path(sys.executable).parent / "rover"
    if script.is_file() and os.access(script, os.X_OK):
        return [str(script)]
    return [sys.executable, "-m", "rover"]


#: Runs one command and prints its wall seconds, ru_maxrss (KiB) and exit code. A child
#: counts the memory it was forked from in its peak (Linux records the old image's at
#: exec), so the command is forked from this small interpreter (``-S``: no site, a few
#: MB, below any command's own peak), not from the bench, which has imported rover.cli.
LAUNCHER = """
import os, sys, time
argv = sys.argv[1:]
null = os.open(os.devnull, os.O_RDWR)
start = time.perf_counter()
pid = os.fork()
if pid == 0:
    for fd in (0, 1, 2):
        os.dup2(null, fd)
    try:
        os.execv(argv[0], argv)
    finally:
        os._exit(127)
_, status, usage = os.wait4(pid, 0)
print(time.perf_counter() - start, usage.ru_maxrss, os.waitstatus_to_exitcode(status))
"""


def measure(argv: Sequence[str], env: dict[str, str]) -> tuple[float, float, int]:
    """Wall seconds, peak RSS (MB) and exit code of one run of ``argv`` (output dropped)."""
    done = subprocess.run(
        [sys.executable, "-S", "-c", LAUNCHER, *argv],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    wall_s, maxrss_kib, code = done.stdout.split()
    return float(wall_s), int(maxrss_kib) * 1024 / 1e6, int(code)


def commands(state_dir: Path) -> list[tuple[str, tuple[str, ...]]]:
    """(name, arguments after ``rover``) of every command measured."""
    from rover.cli import build_parser  # argparse only: the point of this bench

    parser = build_parser()
    found: list[tuple[str, tuple[str, ...]]] = [("rover --help", ("--help",))]
    (action,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    for name, sub in action.choices.items():
        found.append((f"rover {name} --help", (name, "--help")))
        for nested in sub._actions:
            if isinstance(nested, argparse._SubParsersAction):
                for subcommand in nested.choices:
                    found.append(
                        (f"rover {name} {subcommand} --help", (name, subcommand, "--help"))
                    )
    found.append((f"rover mission show {WAYPOINTS.name}", ("mission", "show", str(WAYPOINTS))))
    found.append(("rover signing show --state-dir TMP", ("signing", "show", "--state-dir",
                                                          str(state_dir))))  # fmt: skip
    return found


def run_startup(runs: int = DEFAULT_RUNS) -> list[StartupRow]:
    """The bare interpreter, then every command, each measured ``runs`` times."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO), env.get("PYTHONPATH")]))
    rover = rover_command()
    rows: list[StartupRow] = []
    with tempfile.TemporaryDirectory(prefix="bench-startup-") as tmp:
        plan: list[tuple[str, tuple[str, ...], bool]] = [
            ("python -c pass", (sys.executable, "-c", "pass"), True)
        ]
        plan += [(name, (*rover, *args), False) for name, args in commands(Path(tmp))]
        for name, argv, baseline in plan:
            samples = [measure(argv, env) for _ in range(runs)]
            rows.append(
                StartupRow(
                    name=name,
                    argv=argv,
                    wall_s=statistics.median(wall for wall, _, _ in samples),
                    peak_rss_mb=max(rss for _, rss, _ in samples),
                    codes=tuple(sorted({code for _, _, code in samples})),
                    baseline=baseline,
                )
            )
    return rows


def report(rows: Sequence[StartupRow], runs: int) -> list[str]:
    width = max(len(row.name) for row in rows)
    lines = [
        f"startup: median wall of {runs} runs, highest peak RSS; "
        f"targets <= {TARGET_WALL_S:g} s, <= {TARGET_RSS_MB:g} MB",
        f"{'command'.ljust(width)}  {'wall s':>7}  {'RSS MB':>7}  verdict",
    ]
    for row in rows:
        if row.baseline:
            verdict = "(floor: the interpreter alone)"
        elif row.codes != (0,):
            verdict = f"FAILED (exit {', '.join(map(str, row.codes))})"
        else:
            verdict = "ok" if row.within_targets else "OVER"
        lines.append(
            f"{row.name.ljust(width)}  {row.wall_s:7.3f}  {row.peak_rss_mb:7.1f}  {verdict}"
        )
    measured = [row for row in rows if not row.baseline]
    held = sum(row.within_targets and row.codes == (0,) for row in measured)
    lines.append(f"within targets: {held} of {len(measured)}")
    return lines


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.startup", description=__doc__)
    parser.add_argument("--runs", type=int, default=DEFAULT_RUNS, help="runs per command")
    args = parser.parse_args(argv)
    runs = max(1, args.runs)
    print("\n".join(report(run_startup(runs), runs)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
