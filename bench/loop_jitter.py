"""Control-loop rate and lateness of ``rover sitl`` at real time: 3 busy ground stations vs none.

Run: ``python -m bench.loop_jitter [--seconds 20] [--gcs 3]``. Printed side by side for
a run with no ground station and one with ``--gcs`` busy ones: cycles, the rate against
50 Hz (within 1 %), lateness p50/p99/max (p99 < 5 ms), overruns, the vehicle's CPU
share; then the messages each ground station received per second. The two runs are
described in docs/benches.md.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import select
import socket
import subprocess
import tempfile
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from autopilot.mavlink_enums import MavCmd, MavDataStream
from bench.mavlink_common import (
    VEHICLE_COMPONENT,
    free_port,
    pymavlink_gcs,
    running_child,
    send_gcs_heartbeat,
    sitl_command,
    wait_vehicle,
)

TARGET_RATE_HZ = 50.0
TARGET_RATE_TOLERANCE = 0.01
TARGET_P99_MS = 5.0
STREAM_RATE_HZ = 10
SETTLE_S = 1.0

#: The messages asked for with SET_MESSAGE_INTERVAL (id: name), all at STREAM_RATE_HZ.
MAIN_MESSAGES: dict[int, str] = {
    1: "SYS_STATUS",
    2: "SYSTEM_TIME",
    24: "GPS_RAW_INT",
    30: "ATTITUDE",
    32: "LOCAL_POSITION_NED",
    33: "GLOBAL_POSITION_INT",
    42: "MISSION_CURRENT",
    62: "NAV_CONTROLLER_OUTPUT",
    74: "VFR_HUD",
    147: "BATTERY_STATUS",
    193: "EKF_STATUS_REPORT",
    242: "HOME_POSITION",
    245: "EXTENDED_SYS_STATE",
}
_MAV_DATA_STREAM_ALL = MavDataStream.ALL
_MAV_CMD_SET_MESSAGE_INTERVAL = MavCmd.SET_MESSAGE_INTERVAL


@dataclass(slots=True, kw_only=True)
class GcsCounts:
    """What one ground station received from the vehicle inside the window.

    A message's rate is (n - 1) / (last - first) over its own receipts (so the
    window's edges do not bias it); the total is every message over the window.
    """

    name: str
    counts: Counter[str] = field(default_factory=Counter)
    first_s: dict[str, float] = field(default_factory=dict)
    last_s: dict[str, float] = field(default_factory=dict)
    window_s: float = 0.0

    def note(self, message: str, now: float) -> None:
        self.counts[message] += 1
        self.first_s.setdefault(message, now)
        self.last_s[message] = now

    def rate_hz(self, message: str) -> float:
        n = self.counts[message]
        span = self.last_s.get(message, 0.0) - self.first_s.get(message, 0.0)
        return (n - 1) / span if n > 1 and span > 0 else 0.0

    def total_hz(self) -> float:
        return sum(self.counts.values()) / self.window_s if self.window_s > 0 else 0.0


@dataclass(slots=True, kw_only=True)
class LoopRun:
    """One ``rover sitl`` run: its --loop-stats, its CPU share, and the GCS counts."""

    label: str
    stats: dict[str, float]
    cpu_share: float
    gcs: list[GcsCounts]

    @property
    def rate_hz(self) -> float:
        """The loop's rate as ``rover sitl`` measures it: (cycles - 1) / (first to last)."""
        return float(self.stats["rate_hz"])

    @property
    def p99_ms(self) -> float:
        return float(self.stats["lateness_p99_ms"])


class _Gcs:
    """One pymavlink ground station and its counts."""

    def __init__(self, name: str, url: str) -> None:
        self.name = name
        self.url = url
        self.conn: Any = None
        self.counts = GcsCounts(name=name)
        self.target_system = 0
        self.window_start = float("inf")
        self.last_heartbeat = 0.0
        self.last_receipt = 0.0

    def open(self) -> None:
        self.conn = pymavlink_gcs(self.url)

    def request_streams(self) -> None:
        self.target_system = wait_vehicle(self.conn)
        mav = self.conn.mav
        send_gcs_heartbeat(self.conn)
        self.last_heartbeat = time.monotonic()
        mav.request_data_stream_send(
            self.target_system, VEHICLE_COMPONENT, _MAV_DATA_STREAM_ALL, STREAM_RATE_HZ, 1
        )
        interval_us = 1e6 / STREAM_RATE_HZ
        for message_id in MAIN_MESSAGES:
            mav.command_long_send(
                self.target_system,
                VEHICLE_COMPONENT,
                _MAV_CMD_SET_MESSAGE_INTERVAL,
                0,
                message_id,
                interval_us,
                0,
                0,
                0,
                0,
                0,
            )
        self.window_start = time.monotonic() + SETTLE_S

    def read(self, now: float) -> bool:
        """Everything buffered on the connection; False once the vehicle has closed it."""
        sock = self.conn.port
        if sock.type == socket.SOCK_STREAM and sock.recv(1, socket.MSG_PEEK) == b"":
            return False  # pymavlink would report (and print) EOF for ever
        while (msg := self.conn.recv_msg()) is not None:
            kind = msg.get_type()
            if kind == "BAD_DATA" or msg.get_srcSystem() != self.target_system:
                continue
            if now >= self.window_start:
                self.counts.note(kind, now)
                self.last_receipt = now
        return True

    def close(self) -> None:
        if self.conn is not None:
            self.conn.close()


def _links(count: int) -> tuple[list[str], list[_Gcs], list[_Gcs]]:
    """Vehicle link URLs; ground stations to open before the vehicle, and after it."""
    vehicle_links: list[str] = []
    before: list[_Gcs] = []
    after: list[_Gcs] = []
    for i in range(count):
        if i == count - 1 and count > 1:
            port = free_port(socket.SOCK_STREAM)
            vehicle_links.append(f"tcpin:127.0.0.1:{port}")
            after.append(_Gcs(f"gcs{i + 1} tcp", f"tcp:127.0.0.1:{port}"))
        else:
            port = free_port()
            vehicle_links.append(f"udpout:127.0.0.1:{port}")
            before.append(_Gcs(f"gcs{i + 1} udp", f"udpin:127.0.0.1:{port}"))
    return vehicle_links, before, after


def run_once(seconds: float, gcs_count: int) -> LoopRun:
    """One real-time run of ``seconds`` with ``gcs_count`` ground stations (0: baseline)."""
    if gcs_count > 0:
        vehicle_links, before, after = _links(gcs_count)
    else:
        vehicle_links, before, after = [f"tcpin:127.0.0.1:{free_port(socket.SOCK_STREAM)}"], [], []
    stations = before + after
    with tempfile.TemporaryDirectory() as tmp:
        stats_path = Path(tmp) / "loop.json"
        args = [a for link in vehicle_links for a in ("--gcs", link)]
        args += ["--duration", str(seconds), "--loop-stats", str(stats_path)]
        try:
            for gcs in before:
                gcs.open()
            with running_child(sitl_command(Path(tmp) / "state", *args)) as child:
                cpu = _CpuMeter(child.process.pid)
                for gcs in after:
                    gcs.open()
                for gcs in stations:
                    gcs.request_streams()
                _serve(stations, child.process, cpu)
        finally:
            for gcs in stations:
                gcs.close()
        if not stats_path.exists():
            raise RuntimeError(f"rover sitl wrote no loop stats: {child.output()[-5:]}")
        stats = json.loads(stats_path.read_text())
    for gcs in stations:
        gcs.counts.window_s = max(0.0, gcs.last_receipt - gcs.window_start)
    label = "no GCS (baseline)" if gcs_count == 0 else f"{gcs_count} GCS at {STREAM_RATE_HZ} Hz"
    return LoopRun(
        label=label, stats=stats, cpu_share=cpu.share(), gcs=[g.counts for g in stations]
    )


class _CpuMeter:
    """The child's CPU time since ready, sampled from /proc while it runs (Linux)."""

    def __init__(self, pid: int) -> None:
        self.path = Path(f"/proc/{pid}/stat")
        self.tick_s = 1.0 / os.sysconf("SC_CLK_TCK")
        self.first = self.last = self._sample()

    def _sample(self) -> tuple[float, float] | None:
        try:
            fields = self.path.read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            return None
        # After the ")" of comm: field 3 is state, so utime (14) and stime (15) are at 11, 12.
        return time.monotonic(), (int(fields[11]) + int(fields[12])) * self.tick_s

    def sample(self) -> None:
        latest = self._sample()
        if latest is not None:
            self.last = latest

    def share(self) -> float:
        if self.first is None or self.last is None or self.last[0] <= self.first[0]:
            return float("nan")
        return (self.last[1] - self.first[1]) / (self.last[0] - self.first[0])


def _serve(stations: Sequence[_Gcs], process: Any, cpu: _CpuMeter) -> None:
    """Read every station and send their heartbeats until the vehicle exits."""
    fds = {gcs.conn.fd: gcs for gcs in stations}
    while process.poll() is None:
        cpu.sample()
        now = time.monotonic()
        for gcs in stations:
            if now - gcs.last_heartbeat >= 1.0:
                send_gcs_heartbeat(gcs.conn)
                gcs.last_heartbeat = now
        if not fds:  # the baseline, or every link closed: only wait for the exit
            with contextlib.suppress(subprocess.TimeoutExpired):
                process.wait(timeout=0.2)
            continue
        readable, _, _ = select.select(list(fds), [], [], 0.2)
        now = time.monotonic()
        for fd in readable:
            if not fds[fd].read(now):
                del fds[fd]
    process.wait()


def run(seconds: float = 20.0, gcs_count: int = 3) -> list[LoopRun]:
    """The baseline, then the loaded run."""
    return [run_once(seconds, 0), run_once(seconds, gcs_count)]


def report(runs: Sequence[LoopRun], seconds: float) -> list[str]:
    lines = [
        f"rover sitl control loop at real time, {seconds:g} s per run "
        f"(targets: rate within {TARGET_RATE_TOLERANCE:.0%} of {TARGET_RATE_HZ:g} Hz, "
        f"p99 lateness < {TARGET_P99_MS:g} ms)",
        f"{'run':<20}{'cycles':>7}{'rate':>10}{'vs 50 Hz':>11}{'p50':>8}"
        f"{'p99':>8}{'max':>9}{'p99/target':>12}{'overruns':>9}{'CPU':>6}{'frames out':>11}",
    ]
    for r in runs:
        s = r.stats
        deviation = r.rate_hz / TARGET_RATE_HZ - 1.0
        rate_ok = "ok" if abs(deviation) <= TARGET_RATE_TOLERANCE else "MISSED"
        p99_ok = "ok" if r.p99_ms < TARGET_P99_MS else "MISSED"
        lines.append(
            f"{r.label:<20}{s['cycles']:>7}{r.rate_hz:>7.2f} Hz{deviation:>+7.2%} "
            f"{rate_ok:<3}{s['lateness_p50_ms']:>6.2f}ms{r.p99_ms:>6.2f}ms"
            f"{s['lateness_max_ms']:>7.2f}ms{r.p99_ms / TARGET_P99_MS:>7.2f} {p99_ok:<4}"
            f"{s['overruns']:>7}{r.cpu_share:>6.0%}{s['frames_out']:>11}"
        )
    if len(runs) == 2 and runs[0].p99_ms > 0:
        base, loaded = runs
        rate_ratio = loaded.rate_hz / base.rate_hz
        lines.append(
            f"{'loaded / baseline':<20}{'':>7}{rate_ratio:>10.4f}"
            f"{'':>11}{'':>8}{loaded.p99_ms / base.p99_ms:>7.2f}x"
        )
    stations = [g for r in runs for g in r.gcs]
    if stations:
        lines.append(
            f"messages received per second (asked: {STREAM_RATE_HZ} Hz each; window "
            f"{stations[0].window_s:.1f} s from {SETTLE_S:g} s after the request)"
        )
        lines.append(f"{'message':<24}" + "".join(f"{g.name:>12}" for g in stations))
        names = ["HEARTBEAT", *MAIN_MESSAGES.values()]
        others = sorted({k for g in stations for k in g.counts} - set(names))
        for name in [*names, *others]:
            lines.append(f"{name:<24}" + "".join(f"{g.rate_hz(name):>12.1f}" for g in stations))
        lines.append(f"{'total':<24}" + "".join(f"{g.total_hz():>12.1f}" for g in stations))
        lines.append("  NAV_CONTROLLER_OUTPUT is sent in autonomous modes only; the vehicle holds.")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--gcs", type=int, default=3, help="ground stations in the loaded run")
    args = parser.parse_args()
    if not args.seconds > SETTLE_S + 1 or args.gcs < 1:
        raise SystemExit(f"--seconds must exceed {SETTLE_S + 1:g} and --gcs must be >= 1")
    runs = run(args.seconds, args.gcs)
    print("\n".join(report(runs, args.seconds)))


if __name__ == "__main__":
    main()
