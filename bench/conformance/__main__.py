"""``python -m bench.conformance``: the differential conformance table.

Runs the scripted sessions against ArduPilot Rover's SITL and against ``rover sitl``,
compares what each showed a ground station, and prints one row per session: same,
deliberate (every difference is a row of docs/mavlink.md's deliberate-differences
table) or differs, with each difference described.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from bench.conformance import engine, peers


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.conformance", description=__doc__)
    parser.add_argument(
        "--session",
        action="append",
        choices=engine.ORDER,
        help="run only this session (repeatable; default: all)",
    )
    parser.add_argument("--speedup", type=float, default=10.0, help="both peers' speed-up")
    parser.add_argument("--json", type=Path, help="write the normalised transcripts here")
    parser.add_argument(
        "--sequential", action="store_true", help="run the peers one after the other"
    )
    args = parser.parse_args(argv)
    if not 1.0 <= args.speedup <= 50.0:
        parser.error("--speedup must be between 1 and 50")
    if peers.ardupilot_binary() is None:
        print(f"no ArduPilot Rover SITL at {peers.ardupilot_path()}", file=sys.stderr)
        return 2
    names = [name for name in engine.ORDER if name in (args.session or engine.ORDER)]
    try:
        results = engine.run_both(names, args.speedup, parallel=not args.sequential)
    except RuntimeError as error:  # a peer that would not start
        print(f"python -m bench.conformance: {error}", file=sys.stderr)
        return 2
    keys = engine.deliberate_keys()
    verdicts = [
        engine.compare(name, results["ardupilot"][name], results["rover"][name], keys)
        for name in names
    ]
    print(engine.table(verdicts))
    if args.json:
        dump = {
            name: {
                peer: {
                    "observations": results[peer][name].observations,
                    "transcript": results[peer][name].transcript,
                }
                for peer in ("ardupilot", "rover")
            }
            for name in names
        }
        args.json.write_text(json.dumps(dump, indent=1, default=str) + "\n", encoding="utf-8")
    return 0 if all(v.same or v.deliberate for v in verdicts) else 1


if __name__ == "__main__":
    sys.exit(main())
