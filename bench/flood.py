"""A hostile flood on UDP while a ground station works: loop rate, ACK latency, memory.

Run: ``python -m bench.flood [--seconds 20] [--rate 10000]``. Printed side by side
without and with the flood: the loop's rate against 50 Hz (≥ 99 % under the flood), p99
lateness, the station's ACK latency p50/p99/max (every ACK within 100 ms) and commands
unanswered, the vehicle's memory at start, end and peak, and the flood sent. The two
runs are described in docs/benches.md.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import random
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from autopilot.mavlink_enums import MavCmd
from bench.mavlink_common import (
    free_port,
    pymavlink_gcs,
    rss_mb,
    running_child,
    send_gcs_heartbeat,
    sitl_command,
    wait_vehicle,
)
from mavlink_bridge.wire.codec import Codec
from mavlink_bridge.wire.messages import (
    CommandLong,
    Heartbeat,
    Message,
    MissionRequestList,
    ParamRequestList,
    ParamRequestRead,
    RequestDataStream,
    SystemTime,
)

TARGET_RATE_HZ = 50.0
TARGET_RATE_SHARE = 0.99
TARGET_ACK_S = 0.100
COMMAND_PERIOD_S = 0.1
ACK_TIMEOUT_S = 1.0
MAV_CMD_REQUEST_MESSAGE = MavCmd.REQUEST_MESSAGE
MSG_SYSTEM_TIME = SystemTime.MSG_ID
BURST = 50


def hostile_frames(seed: int = 66) -> list[bytes]:
    """What the flooder sends, one frame (or junk) per datagram, cycled."""
    codec = Codec(66, 1)
    rng = random.Random(seed)
    messages: list[Message] = [
        Heartbeat(type=6, autopilot=8, base_mode=0, custom_mode=0, system_status=4,
                  mavlink_version=3),
        ParamRequestRead(target_system=1, target_component=1, param_id="", param_index=3),
        ParamRequestList(target_system=1, target_component=1),
        MissionRequestList(target_system=1, target_component=1, mission_type=0),
        RequestDataStream(target_system=1, target_component=1, req_stream_id=0,
                          req_message_rate=50, start_stop=1),
        CommandLong(target_system=1, target_component=1, command=MAV_CMD_REQUEST_MESSAGE,
                    confirmation=0, param1=148.0, param2=0.0, param3=0.0, param4=0.0,
                    param5=0.0, param6=0.0, param7=0.0),
    ]  # fmt: skip
    frames = [codec.encode(m) for m in messages]
    # A frame of a message id nobody defines (its CRC cannot check out) and junk.
    frames.append(bytes([0xFD, 4, 0, 0, 0, 66, 1, 0x99, 0x99, 0x00, 1, 2, 3, 4, 0, 0]))
    frames.extend(bytes(rng.randrange(256) for _ in range(rng.randrange(1, 280))) for _ in range(4))
    return frames


def flood(port: int, rate: float, seconds: float) -> int:
    """Send ``rate`` datagrams a second to 127.0.0.1:``port`` for ``seconds``; how many."""
    frames = hostile_frames()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setblocking(False)
    sent = 0
    start = time.monotonic()
    while (elapsed := time.monotonic() - start) < seconds:
        due = int(elapsed * rate)
        while sent < due:
            with contextlib.suppress(BlockingIOError, ConnectionRefusedError):
                sock.sendto(frames[sent % len(frames)], ("127.0.0.1", port))
            sent += 1
        time.sleep(BURST / rate)  # the flooder's own pacing; the vehicle never sleeps
    sock.close()
    return sent


@dataclass(slots=True)
class FloodRun:
    label: str
    stats: dict[str, Any]
    latencies_s: list[float] = field(default_factory=list)
    unanswered: int = 0
    rss_mb: list[float] = field(default_factory=list)
    flood_sent: int = 0
    seconds: float = 0.0


def run_once(seconds: float, rate: float) -> FloodRun:
    port = free_port()
    label = f"flood {rate:,.0f}/s" if rate > 0 else "no flood (baseline)"
    with tempfile.TemporaryDirectory() as tmp:
        stats_path = Path(tmp) / "loop.json"
        args = ["--gcs", f"udpin:127.0.0.1:{port}", "--duration", str(seconds + 3.0)]
        args += ["--loop-stats", str(stats_path)]
        run = FloodRun(label=label, stats={}, seconds=seconds)
        with running_child(sitl_command(Path(tmp) / "state", *args)) as child:
            gcs = pymavlink_gcs(f"udpout:127.0.0.1:{port}")
            send_gcs_heartbeat(gcs)
            wait_vehicle(gcs)
            flooder = None
            if rate > 0:
                flooder = subprocess.Popen(
                    [sys.executable, "-m", "bench.flood", "--flooder", str(port),
                     "--rate", str(rate), "--seconds", str(seconds)],
                    stdout=subprocess.PIPE, text=True,
                )  # fmt: skip
            _work(gcs, child.process.pid, seconds, run)
            if flooder is not None:
                out, _ = flooder.communicate(timeout=seconds + 30.0)
                run.flood_sent = int(out.strip() or 0)
            gcs.close()
            child.process.wait(timeout=seconds + 30.0)
        if stats_path.exists():
            run.stats = json.loads(stats_path.read_text())
    return run


def _work(gcs: Any, pid: int, seconds: float, run: FloodRun) -> None:
    """The legitimate station: a command every 100 ms, each ACK awaited; memory sampled."""
    end = time.monotonic() + seconds
    last_beat = 0.0
    while (now := time.monotonic()) < end:
        if now - last_beat >= 1.0:
            send_gcs_heartbeat(gcs)
            last_beat = now
        rss = rss_mb(pid)
        if rss is not None:
            run.rss_mb.append(rss)
        sent = time.monotonic()
        gcs.mav.command_long_send(
            1, 1, MAV_CMD_REQUEST_MESSAGE, 0, MSG_SYSTEM_TIME, 0, 0, 0, 0, 0, 0
        )
        deadline = sent + ACK_TIMEOUT_S
        acked = False
        while (remaining := deadline - time.monotonic()) > 0:
            msg = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=remaining)
            if msg is not None and msg.command == MAV_CMD_REQUEST_MESSAGE:
                run.latencies_s.append(time.monotonic() - sent)
                acked = True
                break
        if not acked:
            run.unanswered += 1
        pause = COMMAND_PERIOD_S - (time.monotonic() - sent)
        if pause > 0:
            time.sleep(pause)


def _percentile(values: list[float], q: float) -> float:
    if not values:
        return float("nan")
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, round(q / 100.0 * (len(ordered) - 1)))]


def report(runs: list[FloodRun]) -> list[str]:
    lines = [
        f"{'run':22}{'loop rate':>11}{'vs 50 Hz':>13}{'p99 late':>10}{'ACK p50':>9}"
        f"{'p99':>8}{'max':>8}{'  <=100ms':>10}{'lost':>6}{'RSS start':>11}{'end':>7}"
        f"{'peak':>7}{'flood sent/s':>14}{'vehicle in/s':>14}"
    ]
    nan = float("nan")
    for r in runs:
        rate = float(r.stats.get("rate_hz", nan))
        share = rate / TARGET_RATE_HZ
        lat = r.latencies_s
        within = sum(1 for x in lat if x <= TARGET_ACK_S)
        ok_ack = "ok" if within == len(lat) and r.unanswered == 0 else "MISS"
        ok_rate = "ok" if share >= TARGET_RATE_SHARE else "LOW"
        p50 = statistics.median(lat) * 1000 if lat else nan
        rss = r.rss_mb or [nan]
        lines.append(
            f"{r.label:22}{rate:>8.2f} Hz{share * 100:>7.1f} % {ok_rate:>4}"
            f"{float(r.stats.get('lateness_p99_ms', nan)):>8.2f}ms{p50:>7.1f}ms"
            f"{_percentile(lat, 99) * 1000:>6.1f}ms{max(lat, default=nan) * 1000:>6.1f}ms"
            f"{within:>5}/{len(lat):<3}{ok_ack:>2}{r.unanswered:>5}"
            f"{rss[0]:>9.1f}MB{rss[-1]:>7.1f}{max(rss):>7.1f}{r.flood_sent / r.seconds:>14,.0f}"
            f"{int(r.stats.get('frames_in', 0)) / r.seconds:>14,.0f}"
        )
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--rate", type=float, default=10_000.0)
    parser.add_argument("--flooder", type=int, metavar="PORT", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.flooder is not None:
        print(flood(args.flooder, args.rate, args.seconds))
        return
    runs = [run_once(args.seconds, 0.0), run_once(args.seconds, args.rate)]
    print(
        f"rover sitl at 50 Hz, {args.seconds:g} s per run; a ground station sends a command "
        f"every {COMMAND_PERIOD_S * 1000:.0f} ms and waits for its ACK; the flooder shares "
        f"the same UDP port; vehicle in/s counts the frames it parsed (garbage excluded)"
    )
    for line in report(runs):
        print(line)
    print(
        f"targets: loop rate >= {TARGET_RATE_SHARE * 100:.0f} % of 50 Hz under the flood, every "
        f"ACK within {TARGET_ACK_S * 1000:.0f} ms, memory bounded"
    )


if __name__ == "__main__":
    main()
