"""``rover sim``: a headless lockstep run of a scenario, with a report.

Writes ``metrics.json``, ``track.csv``, ``status.txt`` and ``report.png`` into the output
directory and prints where they went. The wall time measured here covers the
simulation loop only (loading and report writing excluded), which is what
``realtime_factor`` divides by.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

from rover import options
from rover.errors import UsageError
from sitl.scenarios import bundled

if TYPE_CHECKING:
    from sitl.scenario import Scenario

DEFAULT_SCENARIO = "default"


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    names = ", ".join(bundled())
    p = subparsers.add_parser(
        "sim",
        help="run a mission in a simulated world, headless, and write a report",
        description=f"Run SCENARIO (a .toml file or a bundled name: {names}) in lockstep.",
    )
    p.add_argument(
        "scenario",
        nargs="?",
        default=DEFAULT_SCENARIO,
        help=f"scenario file or bundled name (default: {DEFAULT_SCENARIO})",
    )
    p.add_argument("--out", type=Path, help="output directory (default: ./sim-out/NAME)")
    p.add_argument(
        "--seed", type=options.integer("--seed"), help="override the scenario's random seed"
    )
    p.add_argument("--no-plot", action="store_true", help="skip report.png")
    p.set_defaults(func=run)


def resolve_scenario(name_or_path: str) -> Scenario:
    path = Path(name_or_path)
    if not path.exists():
        known = bundled()
        if name_or_path not in known:
            choices = ", ".join(known)
            raise UsageError(f"no scenario file {name_or_path!r} and no bundled one ({choices})")
        path = known[name_or_path]
    # The scenario loader brings numpy and the physics: not for --help or a typo.
    from sitl.scenario import ScenarioError, load_scenario

    try:
        return load_scenario(path)
    except ScenarioError as exc:
        raise UsageError(str(exc)) from None


def warn_if_blind(scenario: Scenario, command: str) -> None:
    """One line on stderr for a world with obstacles and a rover with no sonar ring."""
    from sitl.scenario import blind_to_obstacles

    warning = blind_to_obstacles(scenario)
    if warning is not None:
        print(f"rover {command}: warning: {warning}", file=sys.stderr)


def run(args: argparse.Namespace) -> int:
    scenario = resolve_scenario(args.scenario)
    if args.seed is not None:
        if args.seed < 0:
            raise UsageError("--seed must be a non-negative integer")
        from dataclasses import replace

        scenario = replace(scenario, seed=args.seed)
    out: Path = args.out or Path("sim-out") / scenario.name
    options.check_output_dir(out, "--out")
    warn_if_blind(scenario, "sim")

    # The simulation and the report are imported once the arguments are checked (not
    # for --help or a typo: the estimator's imports alone take a second).
    from sitl.report import (
        compute_metrics,
        write_metrics,
        write_report_png,
        write_status_texts,
        write_track_csv,
    )
    from sitl.runner import LockstepRun

    sim = LockstepRun(scenario)
    start = time.perf_counter()
    log = sim.run()
    wall_s = time.perf_counter() - start

    metrics = compute_metrics(log, wall_s=wall_s)
    write_metrics(out / "metrics.json", metrics)
    write_track_csv(out / "track.csv", log)
    write_status_texts(out / "status.txt", log)
    if not args.no_plot:
        write_report_png(out / "report.png", log, scenario.name, scenario.world)
    print(json.dumps(metrics, indent=None))
    print(f"report: {out.resolve()}")
    return 0 if metrics["completed"] and metrics["collisions"] == 0 else 1
