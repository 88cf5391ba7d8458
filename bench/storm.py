"""The vehicle under a TCP connection storm, and the speed-up the real-time loop holds.

Run: ``python -m bench.storm [--connections 1000] [--seconds 20] [--skip-speedup]``.
Prints the loop's lowest rate, the heartbeat gaps, the parameter round trips and the
time from SIGTERM to exit under the storm (:func:`run_storm`), then the speed-up held,
the CPU at 1x and what it is made of (:func:`run_speedup`), beside their targets.

See docs/benches.md, "python -m bench.storm".
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import json
import os
import resource
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bench.mavlink_common import (
    Child,
    free_port,
    pymavlink_gcs,
    running_child,
    send_gcs_heartbeat,
    sitl_command,
    wait_vehicle,
)
from mavlink_bridge.node.runner import LOCKSTEP_WAKE_S

PROBE_PERIOD_S = 0.25
PROBE_TIMEOUT_S = 1.0
CHURN_PER_S = 1000.0
QUIET_S = 1.0
EXIT_TIMEOUT_S = 30.0
TARGET_LOOP_HZ = 49.5
TARGET_HEARTBEAT_GAP_S = 1.1
TARGET_PARAM_RTT_MS = 50.0
TARGET_SIGTERM_S = 1.0
TARGET_SPEEDUP_100 = 95.0
TOP_ASKED = 1000.0
"""The speed-up asked for the ceiling: more than any machine here allows (``rover sitl``'s
largest), so what is achieved is what the CPU holds, not what was asked."""
TARGET_SHARE_OF_HEADLESS_TOP = 0.8
TARGET_CPU_1X_PCT = 2.0


@dataclass(frozen=True, slots=True, kw_only=True)
class StormResult:
    """What one storm run measured (wall-clock seconds, milliseconds where named)."""

    connections: int
    seconds: float
    max_clients: int
    loop_min_rate_hz: float
    """The runner's lowest rate over any one-second window of the run (NaN: unknown)."""
    loop_rate_hz: float
    heartbeat_max_gap_s: float
    """The longest wait between two vehicle heartbeats on the UDP link, storm included."""
    param_rtt_max_ms: float
    param_rtt_median_ms: float
    param_requests: int
    param_lost: int
    connections_refused: int
    sigterm_exit_s: float
    exit_code: int


@dataclass(frozen=True, slots=True, kw_only=True)
class SpeedupRow:
    asked: float
    achieved: float
    overruns: int
    gcs_datagrams: int
    """What the ground station received (telemetry did flow: not 0)."""


@dataclass(frozen=True, slots=True, kw_only=True)
class SpeedupResult:
    rows: tuple[SpeedupRow, ...]
    headless_rtf: float
    """``rover sim route_1km``'s real-time factor (NaN if not measured)."""
    cpu_1x_pct: float
    """The share of one core ``rover sitl`` takes at 1x, after its start-up."""
    sigterm_1000x_s: float
    """SIGTERM to exit of ``rover sitl --speedup 1000`` (always catching up)."""
    cpu_1x_wakes_per_s: float = float("nan")
    """Wake-ups per second of that ``rover sitl`` at 1x (its voluntary context switches)."""
    cpu_1x_no_gcs_pct: float = float("nan")
    """The same ``rover sitl`` with no ground station (a link nobody talks to): the loop
    alone, without telemetry."""
    cpu_floor_pct: float = float("nan")
    """An asyncio process whose one timer wakes it ``FLOOR_RATE_HZ`` times a second to do
    nothing: the cost of the wake-ups themselves on this machine."""
    cycle: CycleCost | None = None
    """One vehicle cycle's CPU, back to back and after sleeping as at 1x."""


@dataclass(slots=True)
class _Probe:
    """The UDP ground station's record: heartbeat arrivals, parameter round trips."""

    heartbeats_s: list[float] = field(default_factory=list)
    rtts_s: list[float] = field(default_factory=list)
    requests: int = 0
    lost: int = 0


def _probe(conn: Any, record: _Probe, done: threading.Event) -> None:
    """Ask for WP_RADIUS every PROBE_PERIOD_S and note every vehicle heartbeat."""
    asked_at: float | None = None
    next_ask = time.monotonic()
    while not done.is_set():
        now = time.monotonic()
        if asked_at is None and now >= next_ask:
            send_gcs_heartbeat(conn)
            conn.mav.param_request_read_send(1, 1, b"WP_RADIUS", -1)
            asked_at = now
            record.requests += 1
        elif asked_at is not None and now - asked_at > PROBE_TIMEOUT_S:
            record.lost += 1
            asked_at = None
            next_ask = now + PROBE_PERIOD_S
        message = conn.recv_match(type=["HEARTBEAT", "PARAM_VALUE"], blocking=True, timeout=0.01)
        if message is None or message.get_srcSystem() != 1 or message.get_srcComponent() != 1:
            continue
        arrived = time.monotonic()
        if message.get_type() == "HEARTBEAT":
            record.heartbeats_s.append(arrived)
        elif asked_at is not None and message.param_id == "WP_RADIUS":
            record.rtts_s.append(arrived - asked_at)
            asked_at = None
            next_ask = arrived + PROBE_PERIOD_S


def _connect(address: tuple[str, int]) -> socket.socket:
    """A TCP connection under way (non-blocking: the storm does not wait for each)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setblocking(False)
    with contextlib.suppress(BlockingIOError, OSError):
        sock.connect(address)
    return sock


def _raise_fd_limit(needed: int) -> None:
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    want = needed + 256
    if soft < want:
        resource.setrlimit(resource.RLIMIT_NOFILE, (min(want, hard), hard))


def _storm(address: tuple[str, int], connections: int, seconds: float) -> list[socket.socket]:
    """Open ``connections``, hold them for half of ``seconds``, churn them for the rest;
    returns the sockets still open (the caller closes them after the SIGTERM)."""
    held = [_connect(address) for _ in range(connections)]
    time.sleep(seconds / 2.0)
    end = time.monotonic() + seconds / 2.0
    i = 0
    while (now := time.monotonic()) < end:
        held[i].close()
        held[i] = _connect(address)
        i = (i + 1) % connections
        # Paced, so that the storm is the server's load, not this process's spin.
        time.sleep(max(0.0, (1.0 / CHURN_PER_S) - (time.monotonic() - now)))
    return held


def _loop_stats(path: Path) -> dict[str, Any]:
    try:
        loaded: dict[str, Any] = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    return loaded


def run_storm(connections: int = 1000, seconds: float = 20.0, max_clients: int = 8) -> StormResult:
    """One storm against a fresh ``rover sitl`` (see the module doc); about
    ``seconds`` + 10 s of wall time."""
    _raise_fd_limit(connections)
    udp_port = free_port()
    tcp_port = free_port(socket.SOCK_STREAM)
    with tempfile.TemporaryDirectory() as tmp:
        stats_path = Path(tmp) / "loop.json"
        command = sitl_command(
            Path(tmp) / "state",
            "--scenario", "default",
            "--gcs", f"udpout:127.0.0.1:{udp_port}",
            "--gcs", f"tcpin:127.0.0.1:{tcp_port}",
            "--max-clients", str(max_clients),
            "--no-board-log",
            "--loop-stats", str(stats_path),
        )  # fmt: skip
        conn = pymavlink_gcs(f"udpin:127.0.0.1:{udp_port}")
        record = _Probe()
        done = threading.Event()
        try:
            with running_child(command) as child:
                wait_vehicle(conn)
                prober = threading.Thread(target=_probe, args=(conn, record, done), daemon=True)
                prober.start()
                time.sleep(QUIET_S)
                held = _storm(("127.0.0.1", tcp_port), connections, seconds)
                exit_s, code = _terminate(child)
                done.set()
                prober.join(timeout=5.0)
                for sock in held:
                    sock.close()
        finally:
            done.set()
            conn.close()
        stats = _loop_stats(stats_path)
    beats = record.heartbeats_s
    gaps = [b - a for a, b in itertools.pairwise(beats)]
    rtts_ms = [r * 1000.0 for r in record.rtts_s]
    return StormResult(
        connections=connections,
        seconds=seconds,
        max_clients=max_clients,
        loop_min_rate_hz=_float(stats.get("min_rate_1s_hz")),
        loop_rate_hz=_float(stats.get("rate_hz")),
        heartbeat_max_gap_s=max(gaps, default=float("nan")),
        param_rtt_max_ms=max(rtts_ms, default=float("nan")),
        param_rtt_median_ms=statistics.median(rtts_ms) if rtts_ms else float("nan"),
        param_requests=record.requests,
        param_lost=record.lost,
        connections_refused=int(stats.get("connections_refused", -1)),
        sigterm_exit_s=exit_s,
        exit_code=code,
    )


def _float(value: object) -> float:
    return float(value) if isinstance(value, int | float) else float("nan")


def _terminate(child: Child) -> tuple[float, int]:
    """SIGTERM the vehicle; the seconds until it exited, and its exit code."""
    process = child.process
    started = time.monotonic()
    process.send_signal(signal.SIGTERM)
    try:
        code = process.wait(timeout=EXIT_TIMEOUT_S)
    except subprocess.TimeoutExpired:  # reported as an infinite time, not raised
        process.kill()
        process.wait()
        return float("inf"), -9
    return time.monotonic() - started, code


# ---------------------------------------------------------------------------------------
# The speed-up


def cpu_seconds(pid: int) -> float:
    """CPU seconds of a process, every thread's, from /proc (Linux).

    In nanoseconds from the scheduler's own count (``schedstat``) where the kernel
    keeps it: the clock ticks of ``stat`` (10 ms) would make a 10 s window at 2 % of a
    core good to only 0.1 % of a core.
    """
    total_ns = 0
    try:
        for task in Path(f"/proc/{pid}/task").iterdir():
            with contextlib.suppress(FileNotFoundError):  # a thread that just ended
                total_ns += int((task / "schedstat").read_text().split()[0])
    except OSError:
        total_ns = 0
    if total_ns > 0:
        return total_ns / 1e9
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def cpu_share_pct(pid: int, window_s: float) -> float:
    """The share of one core (%) process ``pid`` takes over the next ``window_s`` seconds."""
    return cpu_sample(pid, window_s).pct


def wakeups(pid: int) -> int:
    """Voluntary context switches of a process, every thread's (each one a wake-up after
    a sleep: a timer, a socket), from /proc (Linux); 0 where unknown."""
    total = 0
    with contextlib.suppress(OSError):
        for task in Path(f"/proc/{pid}/task").iterdir():
            with contextlib.suppress(FileNotFoundError):  # a thread that just ended
                for line in (task / "status").read_text().splitlines():
                    if line.startswith("voluntary_ctxt_switches:"):
                        total += int(line.split()[1])
    return total


@dataclass(frozen=True, slots=True, kw_only=True)
class CpuSample:
    """A process over a window of wall time: its share of one core and its wake-ups."""

    pct: float
    wakes_per_s: float

    @property
    def us_per_wake(self) -> float:
        """CPU microseconds per wake-up (NaN without wake-ups)."""
        return 1e4 * self.pct / self.wakes_per_s if self.wakes_per_s > 0 else float("nan")


def cpu_sample(pid: int, window_s: float) -> CpuSample:
    """Process ``pid``'s share of one core (%) and wake-ups per second over the next
    ``window_s`` seconds."""
    before, woken, started = cpu_seconds(pid), wakeups(pid), time.monotonic()
    time.sleep(window_s)
    used, elapsed = cpu_seconds(pid) - before, time.monotonic() - started
    return CpuSample(pct=100.0 * used / elapsed, wakes_per_s=(wakeups(pid) - woken) / elapsed)


FLOOR_RATE_HZ = 1.0 / LOCKSTEP_WAKE_S
"""The wake-ups per second of the floor process: ``rover sitl``'s at 1x, a batch of its
50 Hz cycles every ``LOCKSTEP_WAKE_S``."""


@dataclass(frozen=True, slots=True)
class CycleCost:
    """The median CPU (µs) of one 50 Hz cycle of ``rover sitl``'s vehicle and board (no
    ground station), run back to back and run in a batch of ``LOCKSTEP_WAKE_S`` of cycles
    after as long asleep, as at 1x: the same code, with the caches it found warm or
    cold."""

    back_to_back_us: float
    after_sleep_us: float


def cycle_cost(scenario: str = "route_1km", cycles: int = 150) -> None:
    """Prints a :class:`CycleCost` as JSON: the cycles of a :class:`LockstepSitl` on
    ``scenario``, timed by this thread's CPU clock."""
    from sitl.mavlink_sitl import LockstepSitl
    from sitl.scenario import load_scenario
    from sitl.scenarios import bundled

    sitl = LockstepSitl(load_scenario(bundled()[scenario]))
    dt_s = sitl.dt_s
    sitl.step(1.0)  # past the first cycles' one-off work

    def median_us(asleep_s: float, batch: int) -> float:
        spent = []
        for _ in range(cycles // batch):
            if asleep_s:
                time.sleep(asleep_s)
            started = time.thread_time_ns()
            sitl.step(batch * dt_s)
            spent.append((time.thread_time_ns() - started) / 1000 / batch)
        return statistics.median(spent)

    hot = median_us(0.0, 1)
    cold = median_us(LOCKSTEP_WAKE_S, max(1, round(LOCKSTEP_WAKE_S / dt_s)))
    sitl.close()
    print(json.dumps({"back_to_back_us": hot, "after_sleep_us": cold}))


def _cycle_cost() -> CycleCost:
    command = [sys.executable, "-c", "from bench.storm import cycle_cost; cycle_cost()"]
    out = subprocess.run(command, capture_output=True, text=True, check=True, timeout=120)
    return CycleCost(**json.loads(out.stdout.splitlines()[-1]))


def idle_loop(rate_hz: float = FLOOR_RATE_HZ) -> None:
    """The floor: an asyncio event loop whose one timer wakes it ``rate_hz`` times a second
    on an absolute grid, as the runner's does, and does nothing else; prints ``ready``
    and runs until SIGINT or SIGTERM."""
    import asyncio

    async def run() -> None:
        loop = asyncio.get_running_loop()
        stop = asyncio.Event()
        for signum in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(signum, stop.set)
        start, period_s = loop.time(), 1.0 / rate_hz
        k = 0

        def tick() -> None:
            nonlocal k
            k += 1
            loop.call_at(start + k * period_s, tick)

        loop.call_at(start, tick)
        print("ready", flush=True)
        await stop.wait()

    asyncio.run(run())


class DrainingGcs:
    """A ground station that only listens, drained by a thread: a UDP socket of its own
    (:meth:`udp`, the vehicle sends to ``port``) or a TCP connection to the vehicle's
    server (:meth:`tcp`). ``received``: the bytes read; ``datagrams``: the reads (on UDP,
    one a datagram)."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self.sock.settimeout(0.2)
        self.port: int = sock.getsockname()[1]
        self.received = 0
        self.datagrams = 0
        self._eof = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._drain, daemon=True)

    @classmethod
    def udp(cls) -> DrainingGcs:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", 0))
        return cls(sock)

    @classmethod
    def tcp(cls, port: int) -> DrainingGcs:
        return cls(socket.create_connection(("127.0.0.1", port), timeout=5.0))

    def __enter__(self) -> DrainingGcs:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()
        # What arrived after the thread's last read is counted too, then the socket closes.
        self.sock.setblocking(False)
        while self._read():
            pass
        self.sock.close()

    def _drain(self) -> None:
        while not self._stop.is_set() and not self._eof:
            self._read()

    def _read(self) -> bool:
        try:
            data = self.sock.recv(65536)
        except (TimeoutError, OSError):  # BlockingIOError included
            return False
        if not data:  # TCP: the other end closed (a UDP datagram is never empty here)
            self._eof = True
            return False
        self.received += len(data)
        self.datagrams += 1
        return True


def _speedup_once(speedup: float, wall_s: float, scenario: str) -> SpeedupRow:
    with tempfile.TemporaryDirectory() as tmp, DrainingGcs.udp() as gcs:
        stats_path = Path(tmp) / "loop.json"
        command = sitl_command(
            Path(tmp) / "state",
            "--scenario", scenario,
            "--speedup", f"{speedup:g}",
            "--duration", f"{speedup * wall_s:g}",
            "--gcs", f"udpout:127.0.0.1:{gcs.port}",
            "--no-board-log",
            "--loop-stats", str(stats_path),
        )  # fmt: skip
        with running_child(command) as child:
            child.process.wait(timeout=wall_s * 20 + 60)
        stats = _loop_stats(stats_path)
    nominal = _float(stats.get("target_rate_hz")) / speedup
    return SpeedupRow(
        asked=speedup,
        achieved=_float(stats.get("rate_hz")) / nominal,
        overruns=int(stats.get("overruns", -1)),
        gcs_datagrams=gcs.datagrams,
    )


def _cpu_at_1x(cpu_s: float, scenario: str, *, gcs_link: bool = True) -> CpuSample:
    """``rover sitl`` at 1x with the draining ground station (``gcs_link`` False: a udpin
    link that nobody talks to, so nothing is streamed)."""
    with tempfile.TemporaryDirectory() as tmp, DrainingGcs.udp() as gcs:
        link = f"udpout:127.0.0.1:{gcs.port}" if gcs_link else "udpin:127.0.0.1:0"
        command = sitl_command(
            Path(tmp) / "state", "--scenario", scenario, "--gcs", link, "--no-board-log",
        )  # fmt: skip
        with running_child(command) as child:
            pid = child.process.pid
            time.sleep(1.0)  # past the first cycles' warm-up
            return cpu_sample(pid, cpu_s)


def _cpu_floor(cpu_s: float) -> float:
    """The share of one core of :func:`idle_loop` in a child process."""
    command = [sys.executable, "-c", "from bench.storm import idle_loop; idle_loop()"]
    with running_child(command) as child:
        time.sleep(1.0)
        return cpu_share_pct(child.process.pid, cpu_s)


def _sigterm_at_1000x(scenario: str) -> float:
    with tempfile.TemporaryDirectory() as tmp:
        command = sitl_command(
            Path(tmp) / "state", "--scenario", scenario, "--speedup", "1000",
            "--gcs", "udpin:127.0.0.1:0", "--no-board-log",
        )  # fmt: skip
        with running_child(command) as child:
            time.sleep(2.0)  # well into its catching up
            exit_s, _ = _terminate(child)
    return exit_s


def _headless_rtf(scenario: str) -> float:
    from bench.sim_speed import run_once  # only when asked: it runs `rover sim`

    with tempfile.TemporaryDirectory() as tmp:
        metrics, _ = run_once(scenario, Path(tmp) / "sim")
    return _float(metrics.get("realtime_factor"))


def run_speedup(
    speedups: tuple[float, ...] = (100.0, TOP_ASKED),
    wall_s: float = 6.0,
    cpu_s: float = 10.0,
    scenario: str = "route_1km",
) -> SpeedupResult:
    """The speed-up held at each of ``speedups``, the CPU at 1x, SIGTERM at 1000x and
    headless ``rover sim`` (see the module doc); about
    ``(len(speedups) + 1) * (wall_s + 4) + 3 * cpu_s + 35`` s."""
    rows = [_speedup_once(speedup, wall_s, scenario) for speedup in speedups]
    # The ceiling and the headless speed it is held against: each the better of two runs,
    # taken in turn. On a shared machine either alone can fall in a busy few seconds (the
    # pair's ratio came out 0.69, 1.07 and 0.91 within one minute).
    headless = [_headless_rtf(scenario)]
    top = max(range(len(rows)), key=lambda i: rows[i].asked)
    again = _speedup_once(rows[top].asked, wall_s, scenario)
    if again.achieved > rows[top].achieved:
        rows[top] = again
    headless.append(_headless_rtf(scenario))
    headless_rtf = max(headless)
    # The figure, then what it is made of, back to back at the same load: the loop without
    # telemetry, and the wake-ups alone.
    at_1x = _cpu_at_1x(cpu_s, scenario)
    no_gcs = _cpu_at_1x(cpu_s, scenario, gcs_link=False)
    return SpeedupResult(
        rows=tuple(rows),
        headless_rtf=headless_rtf,
        cpu_1x_pct=at_1x.pct,
        cpu_1x_wakes_per_s=at_1x.wakes_per_s,
        cpu_1x_no_gcs_pct=no_gcs.pct,
        cpu_floor_pct=_cpu_floor(cpu_s),
        cycle=_cycle_cost(),
        sigterm_1000x_s=_sigterm_at_1000x(scenario),
    )


# ---------------------------------------------------------------------------------------


def storm_lines(result: StormResult) -> list[str]:
    return [
        f"storm                   {result.connections} TCP connections, held then churned, "
        f"{result.seconds:g} s, --max-clients {result.max_clients}",
        f"loop rate (min 1 s)     {result.loop_min_rate_hz:.1f} Hz   "
        f"(target >= {TARGET_LOOP_HZ} Hz; mean {result.loop_rate_hz:.2f} Hz)",
        f"heartbeat gap (UDP)     {result.heartbeat_max_gap_s:.3f} s   "
        f"(target <= {TARGET_HEARTBEAT_GAP_S} s)",
        f"PARAM_REQUEST_READ      max {result.param_rtt_max_ms:.1f} ms, median "
        f"{result.param_rtt_median_ms:.1f} ms   (target <= {TARGET_PARAM_RTT_MS:g} ms; "
        f"{result.param_requests} asked, {result.param_lost} lost)",
        f"connections refused     {result.connections_refused}",
        f"SIGTERM to exit         {result.sigterm_exit_s:.3f} s, exit code {result.exit_code}   "
        f"(target <= {TARGET_SIGTERM_S:g} s)",
    ]


def speedup_lines(result: SpeedupResult) -> list[str]:
    lines = []
    for row in result.rows:
        if row.asked == 100.0:
            target = f"target >= {TARGET_SPEEDUP_100:g}x"
        else:
            share = row.achieved / result.headless_rtf if result.headless_rtf > 0 else float("nan")
            target = (
                f"{100 * share:.0f} % of headless; target >= "
                f"{100 * TARGET_SHARE_OF_HEADLESS_TOP:.0f} %"
            )
        lines.append(
            f"--speedup {row.asked:<6g}       {row.achieved:.1f}x achieved, "
            f"{row.overruns} re-bases, {row.gcs_datagrams} datagrams to the GCS   ({target})"
        )
    lines.append(f"rover sim (headless)    {result.headless_rtf:.1f}x real time")
    per_wake = CpuSample(pct=result.cpu_1x_pct, wakes_per_s=result.cpu_1x_wakes_per_s)
    lines.append(
        f"CPU at 1x               {result.cpu_1x_pct:.2f} % of a core   "
        f"(target <= {TARGET_CPU_1X_PCT:g} %; {result.cpu_1x_wakes_per_s:.1f} wake-ups/s, "
        f"{per_wake.us_per_wake:.0f} µs each)"
    )
    lines.append(
        f"  no ground station     {result.cpu_1x_no_gcs_pct:.2f} % of a core; an idle asyncio "
        f"loop waking {FLOOR_RATE_HZ:g}/s {result.cpu_floor_pct:.2f} %"
    )
    if result.cycle is not None:
        lines.append(
            f"  one cycle's CPU       {result.cycle.back_to_back_us:.0f} µs back to back, "
            f"{result.cycle.after_sleep_us:.0f} µs in a batch after {1000 / FLOOR_RATE_HZ:g} ms "
            "asleep"
        )
    lines.append(
        f"SIGTERM to exit, 1000x  {result.sigterm_1000x_s:.3f} s   "
        f"(target <= {TARGET_SIGTERM_S:g} s)"
    )
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--connections", type=int, default=1000)
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--max-clients", type=int, default=8)
    parser.add_argument("--skip-speedup", action="store_true", help="only the storm")
    parser.add_argument("--skip-storm", action="store_true", help="only the speed-up")
    args = parser.parse_args()
    if not args.skip_storm:
        for line in storm_lines(run_storm(args.connections, args.seconds, args.max_clients)):
            print(line, flush=True)
    if not args.skip_speedup:
        for line in speedup_lines(run_speedup()):
            print(line, flush=True)


if __name__ == "__main__":
    main()
