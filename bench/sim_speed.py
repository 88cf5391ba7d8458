"""Real-time factor and peak memory of ``rover sim`` on the 1 km consumer-profile route.

Run: ``python -m bench.sim_speed [--repeat N]``. Each repeat is a fresh
``rover sim`` process, so its peak RSS is the whole command's (interpreter,
numpy, pyproj, matplotlib and the run), and its real-time factor is the one
the command itself reports (simulation loop only). Printed beside the targets
(≥ 300×, < 250 MB) and ArduPilot Rover's SITL speed in its own CI (30×).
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
    parser.add_argument("--scenario", default="route_1km")
    args = parser.parse_args()
    rtfs: list[float] = []
    peak = 0.0
    metrics: dict[str, object] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.repeat):
            metrics, rss = run_once(args.scenario, Path(tmp) / str(i))
            rtf = metrics["realtime_factor"]
            assert isinstance(rtf, int | float)
            rtfs.append(float(rtf))
            peak = max(peak, rss)
    best, median = max(rtfs), statistics.median(rtfs)
    print(
        f"scenario                {args.scenario} ({metrics['path_length_m']} m driven, "
        f"{metrics['waypoints_reached']} waypoints, completed={metrics['completed']})"
    )
    print(f"simulated time          {metrics['duration_s']} s per run, {args.repeat} runs")
    print(
        f"real-time factor        median {median:.0f}x  best {best:.0f}x  "
        f"(target >= {TARGET_RTF:.0f}x: {median / TARGET_RTF:.2f} of target; "
        f"{median / ARDUPILOT_CI_RTF:.1f}x ArduPilot Rover CI's {ARDUPILOT_CI_RTF:.0f}x)"
    )
    print(
        f"peak memory (RSS)       {peak:.0f} MB  (target < {TARGET_RSS_MB:.0f} MB: "
        f"{peak / TARGET_RSS_MB:.2f} of budget)"
    )


if __name__ == "__main__":
    main()
