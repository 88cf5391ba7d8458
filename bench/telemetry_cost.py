"""The telemetry's cost per control cycle in a lockstep session, beside another checkout's.

Run: ``python -m bench.telemetry_cost [--against DIR] [--repeat N] [--seconds S]``.
Fresh ``LockstepSitl`` sessions with every call into the node's telemetry service timed
in the thread's CPU time, then the last snapshot built and every message requested from
it again and again; with ``--against``, the same from another checkout, interleaved,
and the ratios. What the loads are and how it measures: docs/benches.md. It always
exits 0.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve()
REPO = HERE.parent.parent
LOADS = ("default", "busy")
#: Snapshots built, and sets of messages requested, after each session.
REPEATS = 2000
TIMED = (
    "update",
    "update_lazily",
    "capture",
    "messages_to_send",
    "next_deadline",
    "receive",
    "request_message",
    "set_message_interval",
    "send_now",
)


class _Timer:
    """Nanoseconds spent in the wrapped methods, outermost calls only."""

    def __init__(self) -> None:
        self.ns = 0
        self.calls = 0
        self._depth = 0
        #: The last snapshot builder handed to ``update_lazily``.
        self.build: Callable[[], Any] = lambda: None

    def wrap(self, method: Callable[..., Any]) -> Callable[..., Any]:
        clock = time.thread_time_ns

        def timed(*args: Any, **kwargs: Any) -> Any:
            if method.__name__ == "update_lazily":
                self.build = args[0]
            if self._depth:
                return method(*args, **kwargs)
            self._depth = 1
            start = clock()
            try:
                return method(*args, **kwargs)
            finally:
                self.ns += clock() - start
                self.calls += 1
                self._depth = 0

        return timed


def _session(load: str, seconds: float) -> dict[str, float]:
    """One session in this process, from whichever checkout is on the import path."""
    from mavlink_bridge.wire.messages import CommandLong, Heartbeat, RequestDataStream
    from sitl.mavlink_sitl import LockstepSitl
    from sitl.scenario import load_scenario
    from sitl.scenarios import bundled

    def command(cmd: int, p1: float = 0.0) -> CommandLong:
        return CommandLong(
            target_system=1,
            target_component=1,
            command=cmd,
            confirmation=0,
            param1=p1,
            param2=0.0,
            param3=0.0,
            param4=0.0,
            param5=0.0,
            param6=0.0,
            param7=0.0,
        )

    def all_streams(rate_hz: int) -> RequestDataStream:
        return RequestDataStream(
            target_system=1,
            target_component=1,
            req_stream_id=0,
            req_message_rate=rate_hz,
            start_stop=1,
        )

    beat = Heartbeat(
        type=6, autopilot=8, base_mode=0, custom_mode=0, system_status=4, mavlink_version=3
    )
    busy = load == "busy"
    sitl = LockstepSitl(load_scenario(bundled()["clutter_square" if busy else "square_ideal"]))
    peers = [sitl.connect("qgc")] + ([sitl.connect("mavproxy")] if busy else [])
    telemetry = sitl.node.telemetry
    timer = _Timer()
    for name in TIMED:
        setattr(telemetry, name, timer.wrap(getattr(telemetry, name)))
    script: dict[int, list[tuple[int, Any]]] = {}
    if busy:
        script = {
            25: [(0, all_streams(10)), (1, all_streams(4))],
            300: [(0, command(400, 1.0))],  # arm
            310: [(0, command(300))],  # AUTO
        }
    cycles = round(seconds * 50)
    start = time.thread_time_ns()
    for cycle in range(cycles):
        if cycle % 50 == 0:
            for peer in peers:
                peer.send(beat)
        for index, message in script.get(cycle, ()):
            peers[index].send(message)
        sitl.step(0.02)
        for peer in peers:
            peer.take()
    total_ns = time.thread_time_ns() - start
    snapshot_us, request_us = _build_costs(telemetry, timer.build, sitl.now)
    sitl.close()
    return {
        "cycles": cycles,
        "telemetry_us": timer.ns / 1e3 / cycles,
        "total_us": total_ns / 1e3 / cycles,
        "calls": timer.calls / cycles,
        "snapshot_us": snapshot_us,
        "request_us": request_us,
    }


def _build_costs(telemetry: Any, build: Callable[[], Any], now: float) -> tuple[float, float]:
    """The last cycle's snapshot built again and again, and every streamable message
    requested (REQUEST_MESSAGE's path: encoded from a new snapshot, queued, sent): µs
    each time."""
    from mavlink_bridge.services.telemetry_service import DEFAULT_RATES_HZ

    clock = time.thread_time_ns
    start = clock()
    for _ in range(REPEATS):
        snapshot = build()
    snapshot_ns = clock() - start
    service = type(telemetry)  # its own methods, not the timed ones
    start = clock()
    for _ in range(REPEATS):
        service.update(telemetry, snapshot, now)  # a new snapshot: nothing built yet
        for msg_id in DEFAULT_RATES_HZ:
            service.request_message(telemetry, msg_id, "qgc")
        service.messages_to_send(telemetry, now)
    request_ns = clock() - start
    return snapshot_ns / 1e3 / REPEATS, request_ns / 1e3 / REPEATS


def _child(tree: Path, load: str, seconds: float) -> dict[str, float]:
    env = {**os.environ, "PYTHONPATH": str(tree), "PYTHONHASHSEED": "0"}
    proc = subprocess.run(
        [sys.executable, str(HERE), "--child", load, "--seconds", str(seconds)],
        capture_output=True,
        text=True,
        check=False,
        cwd=tree,
        env=env,
    )
    if proc.returncode != 0:
        raise SystemExit(f"session failed in {tree.name} ({load}): {proc.stderr.strip()}")
    result: dict[str, float] = json.loads(proc.stdout.splitlines()[-1])
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.telemetry_cost", description=__doc__)
    parser.add_argument("--against", type=Path, help="another checkout to measure beside this one")
    parser.add_argument("--repeat", type=int, default=3, help="sessions per load and checkout")
    parser.add_argument("--seconds", type=float, default=60.0, help="simulated seconds a session")
    parser.add_argument("--child", choices=LOADS, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        print(json.dumps(_session(args.child, args.seconds)))
        return 0
    if args.repeat < 1 or not args.seconds > 0:
        parser.error("--repeat must be at least 1 and --seconds above 0")
    trees = {"this": REPO}
    if args.against is not None:
        other = args.against.resolve()
        if not (other / "mavlink_bridge" / "services" / "telemetry_service.py").is_file():
            parser.error(f"--against {args.against}: not a checkout of this project")
        trees["other"] = other
    print(f"load average at start: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    best: dict[tuple[str, str], dict[str, float]] = {}
    for rep in range(args.repeat):
        for load in LOADS:
            order = list(trees) if rep % 2 == 0 else list(reversed(trees))
            for name in order:
                got = _child(trees[name], load, args.seconds)
                key = (name, load)
                # The least of the repeats, figure by figure.
                best[key] = {k: min(v, best.get(key, got)[k]) for k, v in got.items()}
    print(f"load average at end:   {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    columns = (
        ("telemetry_us", "telemetry us/cycle", 2),
        ("total_us", "session us/cycle", 1),
        ("snapshot_us", "snapshot us", 2),
        ("request_us", "request all us", 2),
    )
    print(f"{'load':8} {'checkout':8}" + "".join(f" {title:>18}" for _, title, _ in columns))
    for load in LOADS:
        for name in trees:
            r = best[(name, load)]
            print(f"{load:8} {name:8}" + "".join(f" {r[k]:18.{d}f}" for k, _, d in columns))
        if "other" in trees:
            mine, theirs = best[("this", load)], best[("other", load)]
            print(
                f"{load:8} {'ratio':8}"
                + "".join(f" {mine[k] / theirs[k]:18.3f}" for k, _, _ in columns)
            )
    print(f"calls into telemetry per cycle: {best[('this', LOADS[-1])]['calls']:.2f} ({LOADS[-1]})")
    return 0


if __name__ == "__main__":
    if "--child" in sys.argv:
        # Run as a script from another checkout's path: this file's folder must not
        # shadow the checkout's own packages.
        sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != HERE.parent]
    raise SystemExit(main())
