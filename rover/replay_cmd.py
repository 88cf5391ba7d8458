"""``rover replay``: a recorded drive through the vehicle's estimator, with a report.

Reads a board log (``.tlog``), a ROS bag or a CSV log (the last two through a
mapping, ``--map``), replays it through the estimator as the vehicle builds it
(:func:`sitl.replay.replay`), and writes ``metrics.json``, ``track.csv`` and
``report.png`` into the output directory (``docs/replay.md``). Every option is
checked, and the output directory made, before the recording is read, so that a
typo costs nothing; any bad input is one line and exit code 2. The readers,
the replay and matplotlib are imported when the command runs, not when
``rover --help`` does.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

from rover.errors import UsageError
from rover.options import check_input, check_output_dir, integer

BUNDLED_MAPS = ("husky-robot-localization", "wid-car")


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "replay",
        help="replay a recorded drive through the estimator and write a report",
        description=(
            "Replay LOG (a board log .tlog, or a ROS bag or CSV log with --map) through "
            "the vehicle's estimator and write metrics.json, track.csv and report.png."
        ),
    )
    p.add_argument("log", type=Path, metavar="LOG", help="board log (.tlog), ROS bag or CSV log")
    p.add_argument(
        "--out", type=Path, metavar="DIR", help="output directory (default: ./replay-out/NAME)"
    )
    p.add_argument(
        "--map",
        metavar="NAME|FILE",
        help=f"mapping of a ROS bag or CSV log: a TOML file or {', '.join(BUNDLED_MAPS)}",
    )
    p.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="set a vehicle parameter for the replay (repeatable)",
    )
    p.add_argument(
        "--gps-outage",
        action="append",
        default=[],
        metavar="START_S:DURATION_S",
        help="withhold the GPS fixes over this span (repeatable)",
    )
    p.add_argument(
        "--gps-error",
        metavar="PROFILE",
        help="add a sensor profile's GPS error to the fixes (consumer, consumer_white, field)",
    )
    p.add_argument("--seed", type=integer("--seed"), help="seed of the added GPS error (default 0)")
    p.add_argument(
        "--gps-rate",
        metavar="HZ",
        help="keep only the fixes a receiver this slow would report (e.g. 1 for a 1 Hz module)",
    )
    p.add_argument(
        "--reference",
        default="self",
        metavar="self|FILE.csv",
        help="positions to measure against: the recording's own GPS (default) or a CSV "
        "with time_s, lat_deg, lon_deg",
    )
    p.add_argument("--no-plot", action="store_true", help="skip report.png")
    p.set_defaults(func=run)


def parse_params(items: list[str]) -> dict[str, float]:
    """``NAME=VALUE`` items as a dict (the last of a repeated name wins)."""
    params: dict[str, float] = {}
    for item in items:
        name, sep, text = item.partition("=")
        name = name.strip()
        if not sep or not name or not text.strip():
            raise UsageError(f"--param {item!r}: expected NAME=VALUE")
        try:
            value = float(text)
        except ValueError:
            raise UsageError(f"--param {item!r}: {text.strip()!r} is not a number") from None
        if not math.isfinite(value):
            raise UsageError(f"--param {item!r}: the value must be finite")
        params[name] = value
    return params


def parse_outages(items: list[str]) -> tuple[tuple[float, float], ...]:
    """``START_S:DURATION_S`` items as (start, duration) pairs, in the order given."""
    outages: list[tuple[float, float]] = []
    for item in items:
        start_text, sep, duration_text = item.partition(":")
        try:
            if not sep:
                raise ValueError
            start, duration = float(start_text), float(duration_text)
        except ValueError:
            raise UsageError(
                f"--gps-outage {item!r}: expected START_S:DURATION_S (seconds)"
            ) from None
        if not (math.isfinite(start) and start >= 0.0):
            raise UsageError(f"--gps-outage {item!r}: the start must be 0 s or later")
        if not (math.isfinite(duration) and duration > 0.0):
            raise UsageError(f"--gps-outage {item!r}: the duration must be positive")
        outages.append((start, duration))
    return tuple(outages)


def parse_rate(text: str | None) -> float | None:
    """``--gps-rate HZ``: a positive, finite number of fixes a second (None if not given)."""
    if text is None:
        return None
    try:
        rate = float(text)
    except ValueError:
        raise UsageError(f"--gps-rate {text!r}: not a number of Hz") from None
    if not (math.isfinite(rate) and rate > 0.0):
        raise UsageError(f"--gps-rate {text!r}: must be a positive number of Hz")
    return rate


def summary(name: str, metrics: dict[str, Any]) -> str:
    """The one line the command prints."""

    def metres(key: str) -> str:
        value = metrics.get(key)
        return f"{value:.2f} m" if isinstance(value, float) and math.isfinite(value) else "n/a"

    return (
        f"replay {name}: {float(metrics['duration_s']):.1f} s, "
        f"{float(metrics['distance_m']):.1f} m driven, "
        f"ekf_ref_rmse_m {metres('ekf_ref_rmse_m')}, gps_ref_rmse_m {metres('gps_ref_rmse_m')}, "
        f"glitches {metrics['glitches']}, resets {metrics['resets']}, "
        f"stale events {metrics['gps_stale_events']}"
        + (f", samples refused {refused}" if (refused := metrics.get("rejected_samples")) else "")
    )


def run(args: argparse.Namespace) -> int:
    from sitl.recordings import RecordingError
    from sitl.recordings.load import load_recording
    from sitl.replay import ReplayOptions, parameter_store, replay
    from sitl.replay_report import write_metrics, write_report_png, write_track_csv
    from sitl.sensors import PROFILES

    log: Path = args.log
    params = parse_params(args.param)
    outages = parse_outages(args.gps_outage)
    errors = [name for name in PROFILES if name != "ideal"]
    if args.gps_error is not None and args.gps_error not in errors:
        raise UsageError(f"--gps-error must be one of {', '.join(errors)}")
    if args.seed is not None:
        if args.gps_error is None:
            raise UsageError("--seed seeds the added GPS error: give --gps-error too")
        if args.seed < 0:
            raise UsageError("--seed must be a non-negative integer")
    gps_rate = parse_rate(args.gps_rate)
    reference = None if args.reference == "self" else Path(args.reference)
    try:  # unknown names and bad values before the long part
        parameter_store(params)
    except RecordingError as exc:
        raise UsageError(f"--param: {exc}") from None
    if reference is not None:
        check_input(reference, "reference", "--reference")
    out: Path = args.out or Path("replay-out") / log.stem
    check_output_dir(out, "--out")

    options = ReplayOptions(
        params=params,
        outages=outages,
        gps_error=args.gps_error,
        seed=args.seed or 0,
        reference=reference,
        gps_rate_hz=gps_rate,
    )
    try:
        result = replay(load_recording(log, args.map), options)
    except (RecordingError, ValueError) as exc:
        raise UsageError(str(exc)) from None

    metrics: dict[str, object] = dict(result.metrics)
    metrics["options"] = {
        "log": str(log),
        "map": args.map,
        "params": params,
        "gps_outages": [{"start_s": s, "duration_s": d} for s, d in outages],
        "gps_error": args.gps_error,
        "seed": options.seed if args.gps_error is not None else None,
        "reference": "self" if reference is None else str(reference),
        "gps_rate_hz": gps_rate,
    }
    written = [out / "metrics.json", out / "track.csv"]
    try:
        write_metrics(written[0], metrics)
        write_track_csv(written[1], result.track)
        if not args.no_plot:
            written.append(out / "report.png")
            write_report_png(written[2], result, log.name)
    except OSError as exc:
        raise UsageError(f"cannot write into {out}: {exc.strerror or exc}") from None
    print(summary(log.name, metrics))
    for event in result.warnings:  # what a ground station would have shown
        print(f"  {event.time_s:8.2f} s  {event.text}")
    print(f"report: {out.resolve()} ({', '.join(p.name for p in written)})")
    return 0
