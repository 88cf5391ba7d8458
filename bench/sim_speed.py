"""Real-time factor and peak memory of ``rover sim`` on the 1 km consumer-profile route.

Run: ``python -m bench.sim_speed [--repeat N] [--scenario NAME ...]``. Printed per
scenario (``route_1km`` and ``route_1km_sonar`` by default): the real-time factor and
peak memory beside the targets (≥ 300×, < 250 MB) and ArduPilot Rover's SITL speed in
its own CI (30×). How they are measured is in docs/benches.md.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

TARGET_RTF = 300.0
TARGET_RSS_MB = 250.0
ARDUPILOT_CI_RTF = 30.0


def run_once(scenario: str, out: Path) -> tuple[dict[str, object], float]:
    """One ``rover sim`` in a child process: its metrics and its peak RSS in MB."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    proc = subprocess.run(
        [sys.executable, "-m", "rover", "sim", scenario, "--out", str(out), "--no-plot"],
        capture_output=True,
        text=True,
        check=False,
        env={**os.environ, "PYTHONHASHSEED": "0"},
    )
    if proc.returncode not in (0, 1):
        raise SystemExit(f"rover sim failed ({proc.returncode}): {proc.stderr.strip()}")
    peak_kb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    # ru_maxrss of children is the largest child so far; runs are alike, so the max is fair.
    metrics = json.loads((out / "metrics.json").read_text())
    return metrics, max(peak_kb, before) / 1024.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument(
        "--scenario",
        action="append",
        help="scenario to time (repeatable; default: route_1km and route_1km_sonar)",
    )
    args = parser.parse_args()
    scenarios: list[str] = args.scenario or ["route_1km", "route_1km_sonar"]
    rtfs: dict[str, list[float]] = {name: [] for name in scenarios}
    peaks: dict[str, float] = dict.fromkeys(scenarios, 0.0)
    runs: dict[str, dict[str, object]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        # Interleaved, so that a change in the machine's load hits every scenario alike.
        for i in range(args.repeat):
            for name in scenarios:
                metrics, rss = run_once(name, Path(tmp) / f"{name}-{i}")
                rtf = metrics["realtime_factor"]
                assert isinstance(rtf, int | float)
                rtfs[name].append(float(rtf))
                peaks[name] = max(peaks[name], rss)
                runs[name] = metrics
    for name in scenarios:
        metrics = runs[name]
        best, median = max(rtfs[name]), statistics.median(rtfs[name])
        print(
            f"scenario                {name} ({metrics['path_length_m']} m driven, "
            f"{metrics['waypoints_reached']} waypoints, completed={metrics['completed']})"
        )
        print(f"simulated time          {metrics['duration_s']} s per run, {args.repeat} runs")
        print(
            f"real-time factor        median {median:.0f}x  best {best:.0f}x  "
            f"(target >= {TARGET_RTF:.0f}x: {median / TARGET_RTF:.2f} of target; "
            f"{median / ARDUPILOT_CI_RTF:.1f}x ArduPilot Rover CI's {ARDUPILOT_CI_RTF:.0f}x)"
        )
        print(
            f"peak memory (RSS)       {peaks[name]:.0f} MB  (target < {TARGET_RSS_MB:.0f} MB: "
            f"{peaks[name] / TARGET_RSS_MB:.2f} of budget)"
        )
    if len(scenarios) == 2:
        a, b = scenarios
        ratio = statistics.median(rtfs[b]) / statistics.median(rtfs[a])
        print(f"{b} / {a} real-time factor: {ratio:.2f}")


if __name__ == "__main__":
    main()
