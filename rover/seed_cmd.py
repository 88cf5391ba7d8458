"""``rover seed``: run the course report's segmented Ackermann simulation (seed mode).

Reproduces ``Robot_Path_Ack`` of the report (see :mod:`autopilot.seed`) for a
start pose and a goal, prints a summary or one JSON line, and can draw the
report's four figures into one PNG.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rover.errors import UsageError
from rover.options import OPTIONS, check_output_file

if TYPE_CHECKING:  # the simulation brings numpy: imported once the arguments are checked
    from autopilot.seed import SeedResult

JSON_HELP = (
    'print exactly one JSON line {"steps", "final", "final_h", "path_length", "converged"}; '
    "non-finite numbers (Inf, NaN) are printed as null"
)


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "seed",
        help="reproduce the report's segmented Ackermann simulation (seed mode)",
        description=(
            "Run the course report's MATLAB simulation (Listings 1-2, Robot_Path_Ack) "
            "from START to GOAL. Use the --start=X,Y,THETA form for values that begin "
            "with a minus sign."
        ),
    )
    p.add_argument(
        "--start",
        required=True,
        metavar="X,Y,THETA",
        help="initial pose: x, y in metres and heading theta in radians",
    )
    p.add_argument(
        "--goal",
        required=True,
        metavar="X,Y[,THETA]",
        help="final point x, y in metres; THETA is optional (default 0) and unused",
    )
    p.add_argument(
        "--segments",
        default="20",
        metavar="N",
        help="number of linearly spaced points from start to goal, at least 2 (default 20)",
    )
    p.add_argument(
        "--h",
        default="0.05",
        metavar="M",
        help="look-ahead distance h in metres, non-zero (default 0.05)",
    )
    p.add_argument(
        "--dt",
        default="0.1",
        metavar="S",
        help="time step in seconds, positive (default 0.1)",
    )
    p.add_argument("--json", action="store_true", help=JSON_HELP)
    p.add_argument(
        "--plot",
        metavar="OUT.png",
        default=None,
        help="write the report's four figures (theta, x, y vs t; x vs y) as one PNG",
    )
    p.set_defaults(func=run)


def _parse_float(option: str, text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise UsageError(f"{option}: {text.strip()!r} is not a number") from None
    if not math.isfinite(value):
        raise UsageError(f"{option}: {text.strip()!r} is not a finite number")
    return value


def _parse_pose(option: str, text: str, *, theta_optional: bool) -> tuple[float, float, float]:
    parts = text.split(",")
    if len(parts) == 2 and theta_optional:
        parts.append("0")
    if len(parts) != 3:
        expected = "X,Y or X,Y,THETA" if theta_optional else "X,Y,THETA"
        raise UsageError(f"{option}: expected {expected}, got {text!r}")
    x, y, theta = (_parse_float(option, part) for part in parts)
    return x, y, theta


def _parse_segments(text: str) -> int:
    try:
        segments = int(text.strip())
    except ValueError:
        raise UsageError(f"--segments: {text.strip()!r} is not an integer") from None
    if segments < 2:
        raise UsageError(f"--segments: must be at least 2 (start and goal), got {segments}")
    high = int(OPTIONS["--segments"].high)
    if segments > high:  # each segment is a run of the simulation: a bound on the time
        raise UsageError(f"--segments: must be at most {high}, got {segments}")
    return segments


def _json_float(value: float) -> float | None:
    value = float(value)
    return value if math.isfinite(value) else None


def result_json(result: SeedResult) -> str:
    """The one-line JSON summary of ``result`` (non-finite numbers become ``null``)."""
    document: dict[str, Any] = {
        "steps": result.steps,
        "final": [_json_float(v) for v in result.final.tolist()],
        "final_h": [_json_float(v) for v in result.final_h.tolist()],
        "path_length": _json_float(result.path_length_m),
        "converged": result.converged,
    }
    return json.dumps(document, allow_nan=False)


def result_summary(result: SeedResult) -> str:
    """A short human-readable summary of ``result``."""
    x, y, theta = result.final.tolist()
    xh, yh = result.final_h.tolist()
    status = "converged" if result.converged else "did NOT converge within the horizon"
    return "\n".join(
        [
            f"seed: {status}",
            f"  steps:       {result.steps} (t = {float(result.t_s[-1]):.1f} s)",
            f"  final:       x={x:.6g} m  y={y:.6g} m  theta={theta:.6g} rad",
            f"  look-ahead:  x_h={xh:.6g} m  y_h={yh:.6g} m",
            f"  path length: {result.path_length_m:.6g} m",
        ]
    )


def plot_result(result: SeedResult, path: str) -> None:
    """Draw the report's Figures (a)-(d) as a 2×2 grid into the PNG ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = result.t_s
    P = result.P
    Ph = result.Ph
    fig, axes = plt.subplots(2, 2, figsize=(12, 9))
    try:
        ax_theta, ax_x, ax_y, ax_xy = axes.flat

        ax_theta.plot(t, P[:, 2], "r", linewidth=1)
        ax_theta.set_xlabel(r"Time $t$ [sec]", fontsize=12)
        ax_theta.set_ylabel(r"Angular Position $\theta$ [rad]", fontsize=12)
        ax_theta.set_title(r"$\theta$ vs $t$", fontsize=14)
        ax_theta.autoscale(enable=True, tight=True)

        ax_x.plot(t, P[:, 0], "r", linewidth=1, label=r"$x$")
        ax_x.plot(t, Ph[:, 0], "b", linewidth=1, label=r"$x_h$")
        ax_x.legend(fontsize=16)
        ax_x.set_xlabel(r"Time $t$ [sec]", fontsize=12)
        ax_x.set_ylabel(r"Position ($x$ Coordinate)", fontsize=12)
        ax_x.set_title(r"$x$ vs $t$", fontsize=14)

        ax_y.plot(t, P[:, 1], "r", linewidth=1, label=r"$y$")
        ax_y.plot(t, Ph[:, 1], "b", linewidth=1, label=r"$y_h$")
        ax_y.legend(fontsize=16)
        ax_y.set_xlabel(r"Time $t$ [sec]", fontsize=12)
        ax_y.set_ylabel(r"Position ($y$ Coordinate)", fontsize=12)
        ax_y.set_title(r"$y$ vs $t$", fontsize=14)

        # As in the report: plot(P(:,2), P(:,1)), y on the horizontal axis.
        ax_xy.plot(P[:, 1], P[:, 0], "r", linewidth=1.1, label=r"$x$ vs $y$")
        ax_xy.plot(Ph[:, 1], Ph[:, 0], "b-.", linewidth=1, label=r"$x_h$ vs $y_h$")
        ax_xy.legend(fontsize=16, loc="lower right")
        ax_xy.set_xlabel(r"$y$ Coordinate", fontsize=12)
        ax_xy.set_ylabel(r"$x$ Coordinate", fontsize=12)
        ax_xy.set_title(r"$x$ vs $y$", fontsize=14)

        for ax in axes.flat:  # grid on; grid MINOR;
            ax.minorticks_on()
            ax.grid(True, which="major")
            ax.grid(True, which="minor", alpha=0.3)
        fig.tight_layout()
        fig.savefig(path, format="png")
    finally:
        plt.close(fig)


def run(args: argparse.Namespace) -> int:
    if args.plot is not None:  # before the run, so that a typo costs nothing
        check_output_file(Path(args.plot), "--plot")
    start = _parse_pose("--start", args.start, theta_optional=False)
    goal = _parse_pose("--goal", args.goal, theta_optional=True)
    segments = _parse_segments(args.segments)
    h = _parse_float("--h", args.h)
    if h == 0.0:
        raise UsageError("--h: must be non-zero (R is invertible only for h != 0)")
    dt = _parse_float("--dt", args.dt)
    if dt <= 0.0:
        raise UsageError(f"--dt: must be positive, got {args.dt.strip()!r}")
    import numpy as np

    from autopilot.seed import run_seed

    try:
        result = run_seed(start, goal, segments=segments, h=h, dt=dt)
    except ValueError as exc:
        raise UsageError(str(exc)) from None

    if args.plot is not None:
        try:
            with np.errstate(all="ignore"):
                plot_result(result, args.plot)
        except OSError as exc:
            raise UsageError(f"--plot: cannot write {args.plot!r}: {exc.strerror or exc}") from None

    if args.json:
        print(result_json(result))
    else:
        print(result_summary(result))
        if args.plot is not None:
            print(f"  plot:        {args.plot}")
    return 0
