"""Log download and FTP parameter download on loopback, with real clients, beside ArduPilot.

Run: ``python -m bench.log_download [--size-mb 10] [--repeat 5] [--skip-udp-mavproxy]``.
Printed per client (MAVProxy over TCP and UDP, MAVSDK's log_files): kB/s, retries, kB per
client CPU-s, the loop's lowest 1 s rate and p99 lateness; ArduPilot's SITL and a ratio
line where it is installed; then the FTP parameter download (median of ``--repeat``)
beside ArduPilot's. Every line ends with the load average. How each figure is measured
is in docs/benches.md.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import random
import re
import resource
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bench.conformance.peers import ardupilot, ardupilot_binary, ardupilot_udp
from bench.mavlink_common import free_port, median, pymavlink_gcs, running_child

ARDUPILOT_INSTANCE = 61
HEADER_FORMAT = "<HBBBBBBI"
DOWNLOAD_TIMEOUT_S = 120.0
#: ArduPilot's SITL ignores log requests for its first seconds (it is still booting).
ARDUPILOT_SETTLE_S = 8.0


@dataclass(frozen=True, slots=True)
class Download:
    """One client's download: what to print, the rate, the client's CPU per byte."""

    text: str
    kb_per_s: float | None = None
    kb_per_cpu_s: float | None = None

    def line(self) -> str:
        cpu = "" if self.kb_per_cpu_s is None else f", {self.kb_per_cpu_s:.0f} kB per client CPU-s"
        return f"{self.text}{cpu}"


def load() -> str:
    return f"load {os.getloadavg()[0]:.1f}"


def children_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def process_cpu_s(pid: int) -> float | None:
    """A running process's CPU time so far (Linux's ``/proc``; None elsewhere)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def own_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def sitl_command(state: Path, loop_stats: Path, *links: str) -> list[str]:
    command = [sys.executable, "-m", "rover", "sitl", "--no-default-links", "--no-web"]
    command += ["--state-dir", str(state), "--loop-stats", str(loop_stats)]
    for link in links:
        command += ["--gcs", link]
    return command


def make_state(root: Path, size: int) -> tuple[Path, bytes]:
    state = root / "state"
    (state / "logs").mkdir(parents=True)
    data = random.Random(1).randbytes(size)
    (state / "logs" / "run-0001.tlog").write_bytes(data)
    return state, data


def fresh_state(root: Path, name: str, data: bytes) -> Path:
    state = root / name
    (state / "logs").mkdir(parents=True)
    (state / "logs" / "run-0001.tlog").write_bytes(data)
    return state


def loop_figures(path: Path) -> str:
    try:
        stats = json.loads(path.read_text())
    except (OSError, ValueError):
        return "loop: no stats"
    lowest = stats.get("min_rate_1s_hz")
    late = stats.get("lateness_p99_ms")
    overruns = stats.get("overruns")
    lowest_text = f"{lowest:.1f} Hz" if isinstance(lowest, int | float) else "?"
    late_text = f"{late:.1f} ms" if isinstance(late, int | float) else "?"
    return f"loop: lowest 1 s rate {lowest_text}, p99 lateness {late_text}, overruns {overruns}"


# -- MAVProxy ---------------------------------------------------------------------------


def mavproxy_download(
    master: str, work: Path, size: int, data: bytes, *, settle_s: float = 0.0
) -> Download:
    out = work / f"mavproxy-{master.split(':')[0]}.bin"
    command = ["mavproxy.py", f"--master={master}", "--no-state", "--cmd", "set param_ftp 0"]
    cpu_before = children_cpu_s()
    process = subprocess.Popen(
        command,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        cwd=work,
    )
    assert process.stdin is not None and process.stdout is not None
    os.set_blocking(process.stdout.fileno(), False)
    text = ""
    started = time.monotonic()
    cpu_started = cpu_done = None
    try:
        deadline = time.monotonic() + 30
        while "Detected vehicle" not in text and time.monotonic() < deadline:
            text += _read_some(process)
        settled = time.monotonic() + settle_s  # ArduPilot ignores a request while booting
        while time.monotonic() < settled:
            text += _read_some(process)
        process.stdin.write(f"log download 1 {out}\n")
        process.stdin.flush()
        started = time.monotonic()
        cpu_started = process_cpu_s(process.pid)
        deadline = started + DOWNLOAD_TIMEOUT_S
        while "Finished downloading" not in text and time.monotonic() < deadline:
            text += _read_some(process)
        elapsed = time.monotonic() - started
        cpu_done = process_cpu_s(process.pid)
    finally:
        with contextlib.suppress(OSError, ValueError):
            process.stdin.write("exit\n")
            process.stdin.close()
        try:
            process.wait(10)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
    # The download's own, or else its whole run (start-up included: a second or two).
    if cpu_started is not None and cpu_done is not None:
        cpu_s = cpu_done - cpu_started
    else:
        cpu_s = children_cpu_s() - cpu_before
    found = re.search(
        r"Finished downloading .* \((\d+) bytes ([\d.]+) seconds, ([\d.]+) "
        r"kbyte/sec (\d+) retries\)",
        text,
    )
    if found is None:
        got = out.stat().st_size if out.exists() else 0
        return Download(
            f"did not finish in {DOWNLOAD_TIMEOUT_S:.0f} s (its file reached {got} bytes, "
            "gaps included)"
        )
    same = out.read_bytes() == data
    rate = int(found.group(1)) / elapsed / 1000
    return Download(
        f"{rate:.0f} kB/s ({found.group(3)} kB/s by MAVProxy's count, {found.group(4)} "
        f"retries, {'identical' if same else 'DIFFERENT'})",
        rate,
        size / 1000 / cpu_s if cpu_s > 0 else None,
    )


def _read_some(process: subprocess.Popen[str]) -> str:
    assert process.stdout is not None
    time.sleep(0.05)
    try:
        return process.stdout.read() or ""
    except (BlockingIOError, TypeError):
        return ""


# -- MAVSDK -----------------------------------------------------------------------------


def mavsdk_download(url: str, work: Path, data: bytes, *, settle_s: float = 0.0) -> Download:
    from mavsdk.asyncio import (  # type: ignore[import-untyped]
        ComponentType,
        Configuration,
        Mavsdk,
    )
    from mavsdk.asyncio.plugins.log_files import (  # type: ignore[import-untyped]
        LogFilesAsync,
    )

    out = work / "mavsdk.bin"
    with contextlib.suppress(FileNotFoundError):
        out.unlink()  # MAVSDK refuses to write over a file

    async def session() -> tuple[float, float]:
        mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        try:
            await mavsdk.add_any_connection(url)
            system = await mavsdk.first_autopilot(timeout_s=30)
            await asyncio.sleep(settle_s)  # ArduPilot ignores a request while booting
            logs = LogFilesAsync(system)
            entries = await logs.get_entries()
            started, cpu_before = time.monotonic(), own_cpu_s()
            async for _ in logs.download_log_file(entries[0], str(out)):
                pass
            return time.monotonic() - started, own_cpu_s() - cpu_before
        finally:
            mavsdk.destroy()

    try:
        elapsed, cpu_s = asyncio.run(asyncio.wait_for(session(), DOWNLOAD_TIMEOUT_S + settle_s))
    except TimeoutError:
        return Download(f"did not finish in {DOWNLOAD_TIMEOUT_S:.0f} s")
    same = out.exists() and out.read_bytes() == data
    rate = len(data) / elapsed / 1000
    return Download(
        f"{rate:.0f} kB/s ({'identical' if same else 'DIFFERENT'})",
        rate,
        len(data) / 1000 / cpu_s if cpu_s > 0 else None,
    )


# -- FTP with QGroundControl's pattern --------------------------------------------------


class QgcFtp:
    """QGroundControl's FTPManager download, one request at a time, on pymavlink."""

    def __init__(self, conn: Any) -> None:
        import struct

        self.conn = conn
        self.seq = 0
        self.header = struct.Struct(HEADER_FORMAT)

    def request(
        self, opcode: int, *, session: int = 0, size: int = 0, offset: int = 0, data: bytes = b""
    ) -> list[tuple[int, int, int, int, bytes]]:
        self.seq += 1
        payload = self.header.pack(self.seq, session, opcode, size or len(data), 0, 0, 0, offset)
        self.conn.mav.file_transfer_protocol_send(0, 1, 1, list((payload + data).ljust(251, b"\0")))
        base, got = self.seq, []
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline:
            msg = self.conn.recv_match(type="FILE_TRANSFER_PROTOCOL", blocking=True, timeout=0.1)
            if msg is None:
                continue
            raw = bytes(msg.payload)
            seq, sess, op, n, _req, burst, _, off = self.header.unpack_from(raw)
            if seq <= base:
                continue
            got.append((op, sess, burst, off, raw[12 : 12 + n]))
            self.seq = max(self.seq, seq)
            if opcode != 15 or op == 129:
                break
            if burst:
                deadline = min(deadline, time.monotonic() + 0.3)
        return got

    def param_download(self) -> tuple[float, int]:
        started = time.perf_counter()
        opened = self.request(4, data=b"@PARAM/param.pck?withdefaults=1")
        if not opened or opened[0][0] != 128:
            raise RuntimeError(f"OpenFileRO refused: {opened}")
        session = opened[0][1]
        data = bytearray()
        gaps: list[tuple[int, int]] = []
        done = False
        while not done:
            replies = self.request(15, session=session, size=239, offset=len(data))
            if not replies:
                raise RuntimeError("no burst reply")
            for op, _sess, _burst, off, chunk in replies:
                if op == 129:
                    done = True
                    break
                if off > len(data):
                    gaps.append((len(data), off - len(data)))
                    data.extend(bytes(off - len(data)))
                data[off : off + len(chunk)] = chunk
        for off, count in gaps:
            while count > 0:
                chunk = self.request(5, session=session, size=min(239, count), offset=off)[0][4]
                data[off : off + len(chunk)] = chunk
                off, count = off + len(chunk), count - len(chunk)
        self.request(2)
        return time.perf_counter() - started, len(data)


def ftp_times(url: str, repeat: int, *, wait_s: float = 0.0) -> tuple[list[float], int]:
    conn = pymavlink_gcs(url)
    try:
        if conn.wait_heartbeat(timeout=30) is None:
            raise RuntimeError(f"no heartbeat on {url}")
        conn.mav.heartbeat_send(6, 8, 0, 0, 4)
        end = time.monotonic() + wait_s
        while time.monotonic() < end:  # let it finish booting
            conn.recv_match(blocking=True, timeout=0.2)
        ftp = QgcFtp(conn)
        times, size = [], 0
        for _ in range(repeat):
            elapsed, size = ftp.param_download()
            times.append(elapsed)
        return times, size
    finally:
        conn.close()


# -- the run ----------------------------------------------------------------------------


def ardupilot_workdir(root: Path, name: str, data: bytes) -> Path:
    """A directory whose ``logs/`` ArduPilot's SITL serves as its log 1."""
    work = root / name
    (work / "logs").mkdir(parents=True)
    (work / "logs" / "00000001.BIN").write_bytes(data)
    (work / "logs" / "LASTLOG.TXT").write_text("1\r\n")
    return work


def ratio_line(label: str, ours: Download, theirs: Download) -> str:
    parts = []
    if ours.kb_per_s and theirs.kb_per_s:
        parts.append(f"kB/s {ours.kb_per_s / theirs.kb_per_s:.2f}")
    if ours.kb_per_cpu_s and theirs.kb_per_cpu_s:
        parts.append(f"client CPU per byte {theirs.kb_per_cpu_s / ours.kb_per_cpu_s:.2f}")
    return f"  {label:34} rover / ArduPilot: {', '.join(parts) or 'no figure'}"


def run(size_mb: float, repeat: int, udp_mavproxy: bool) -> list[str]:
    size = int(size_mb * 1024 * 1024)
    lines = [f"log download of a {size / 1e6:.1f} MB log (rover sitl, real time, tlog on)"]
    print(lines[0], flush=True)

    def say(line: str) -> None:
        lines.append(line)
        print(line, flush=True)

    kinds = [("MAVProxy, TCP", "tcp"), ("MAVSDK log_files, UDP", "mavsdk")]
    if udp_mavproxy:
        kinds.insert(1, ("MAVProxy, UDP", "udp"))
    ours: dict[str, Download] = {}
    theirs: dict[str, Download] = {}
    with tempfile.TemporaryDirectory(prefix="bench-logs-") as scratch:
        root = Path(scratch)
        _, data = make_state(root, size)
        for index, (label, kind) in enumerate(kinds):
            state = fresh_state(root, f"state{index}", data)
            stats = root / f"loop{index}.json"
            udp_port, tcp_port = free_port(), free_port(socket.SOCK_STREAM)
            links = (f"udpout:127.0.0.1:{udp_port}", f"tcpin:127.0.0.1:{tcp_port}")
            with running_child(sitl_command(state, stats, *links)):
                if kind == "tcp":
                    got = mavproxy_download(f"tcp:127.0.0.1:{tcp_port}", root, size, data)
                elif kind == "udp":
                    got = mavproxy_download(f"udpin:127.0.0.1:{udp_port}", root, size, data)
                else:
                    got = mavsdk_download(f"udpin://0.0.0.0:{udp_port}", root, data)
                measured_at = load()
            ours[kind] = got
            say(f"  {label:34} {got.line()}; {loop_figures(stats)}; {measured_at}")
        if ardupilot_binary() is not None:
            # The clients' own ceilings: the same downloads from ArduPilot's SITL.
            for label, kind in kinds:
                work = ardupilot_workdir(root, f"ardupilot-{kind}", data)
                if kind == "tcp":
                    with ardupilot(speedup=1, instance=ARDUPILOT_INSTANCE, workdir=work) as peer:
                        got = mavproxy_download(
                            peer.url, work, size, data, settle_s=ARDUPILOT_SETTLE_S
                        )
                        measured_at = load()
                else:
                    udp_port = free_port()
                    with ardupilot_udp(work, ARDUPILOT_INSTANCE, udp_port):
                        if kind == "udp":
                            got = mavproxy_download(
                                f"udpin:127.0.0.1:{udp_port}",
                                work,
                                size,
                                data,
                                settle_s=ARDUPILOT_SETTLE_S,
                            )
                        else:
                            got = mavsdk_download(
                                f"udpin://0.0.0.0:{udp_port}",
                                work,
                                data,
                                settle_s=ARDUPILOT_SETTLE_S,
                            )
                        measured_at = load()
                theirs[kind] = got
                say(f"  {label + ', ArduPilot':34} {got.line()}; {measured_at}")
            for label, kind in kinds:
                say(ratio_line(label, ours[kind], theirs[kind]))
        else:
            say(f"  {'ArduPilot Rover SITL':34} not installed here: skipped")
        say(
            f"FTP parameter download, QGroundControl's pattern (pymavlink, TCP), median of {repeat}"
        )
        state = fresh_state(root, "state-ftp", b"")
        tcp_port = free_port(socket.SOCK_STREAM)
        with running_child(
            sitl_command(state, root / "loop-ftp.json", f"tcpin:127.0.0.1:{tcp_port}")
        ):
            ours_ftp, our_size = ftp_times(f"tcp:127.0.0.1:{tcp_port}", repeat)
        say(f"  {'rover sitl':34} {median(ours_ftp) * 1000:.0f} ms ({our_size} bytes); {load()}")
        if ardupilot_binary() is not None:
            work = root / "ardupilot"
            work.mkdir()
            with ardupilot(speedup=1, instance=ARDUPILOT_INSTANCE, workdir=work) as peer:
                theirs_ftp, their_size = ftp_times(peer.url, repeat, wait_s=ARDUPILOT_SETTLE_S)
            say(
                f"  {'ArduPilot Rover SITL':34} {median(theirs_ftp) * 1000:.0f} ms "
                f"({their_size} bytes); ratio rover / ArduPilot "
                f"{median(ours_ftp) / median(theirs_ftp):.2f}; {load()}"
            )
        else:
            say(f"  {'ArduPilot Rover SITL':34} not installed here: skipped")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--size-mb", type=float, default=10.0)
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument(
        "--skip-udp-mavproxy",
        action="store_true",
        help="leave out MAVProxy over UDP (it may not finish, see the docs)",
    )
    args = parser.parse_args()
    if not args.size_mb > 0 or args.repeat < 1:
        parser.error("--size-mb must be positive and --repeat at least 1")
    run(args.size_mb, args.repeat, not args.skip_udp_mavproxy)  # prints as it goes


if __name__ == "__main__":
    main()
