"""Full parameter download time on loopback: this vehicle, and the reference responder beside it.

Run: ``python -m bench.param_download [--repeat 5] [--clients pymavlink,mavsdk]``.
Printed per client and target (``rover sitl``, the reference responder): parameters,
median and best time, time per parameter, against the target (< 0.3 s), indices asked
for again; then the ratio vehicle / reference. How each client downloads is in
docs/benches.md.
"""

from __future__ import annotations

import argparse
import contextlib
import tempfile
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from bench.mavlink_common import (
    VEHICLE_COMPONENT,
    Child,
    free_port,
    median,
    pymavlink_gcs,
    ratio,
    reference_command,
    running_child,
    sitl_command,
    wait_vehicle,
)

TARGET_S = 0.3
GAP_S = 0.5  # silence after which missing indices are asked for one by one
TIMEOUT_S = 10.0

ClientName = Literal["pymavlink", "mavsdk"]
TargetName = Literal["vehicle", "reference"]
CLIENTS: tuple[ClientName, ...] = ("pymavlink", "mavsdk")


class DownloadError(RuntimeError):
    """A download that did not complete."""


class PymavlinkParams:
    """PARAM_REQUEST_LIST and collection by index on a pymavlink connection."""

    def __init__(self, port: int) -> None:
        self.conn: Any = pymavlink_gcs(f"udpin:127.0.0.1:{port}")
        self.target_system = 0
        self.re_requested = 0

    def connect(self) -> None:
        self.target_system = wait_vehicle(self.conn)

    def close(self) -> None:
        self.conn.close()

    def download(self) -> tuple[float, int]:
        """Seconds until every index arrived, and the parameter count."""
        mav = self.conn.mav
        self.re_requested = 0
        started = time.perf_counter()
        mav.param_request_list_send(self.target_system, VEHICLE_COMPONENT)
        values: dict[int, float] = {}
        count: int | None = None
        deadline = started + TIMEOUT_S
        while count is None or len(values) < count:
            now = time.perf_counter()
            if now > deadline:
                raise DownloadError(f"{len(values)} of {count} parameters in {TIMEOUT_S} s")
            msg = self.conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=GAP_S)
            if msg is None:
                if count is None:
                    mav.param_request_list_send(self.target_system, VEHICLE_COMPONENT)
                    continue
                for index in range(count):
                    if index not in values:
                        self.re_requested += 1
                        mav.param_request_read_send(
                            self.target_system, VEHICLE_COMPONENT, b"", index
                        )
                continue
            if msg.get_srcSystem() != self.target_system:
                continue
            if count is None:
                count = msg.param_count
            if 0 <= msg.param_index < msg.param_count:
                values[msg.param_index] = msg.param_value
        return time.perf_counter() - started, count


class MavsdkParams:
    """MAVSDK-Python 4.x (native binding), param plugin ``get_all_params``."""

    def __init__(self, port: int) -> None:
        from mavsdk import (  # type: ignore[import-untyped]
            ComponentType,
            Configuration,
            Mavsdk,
            log_subscribe,
        )

        log_subscribe(lambda level, message, file, line: True)
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        self.mavsdk: Any = Mavsdk(config)
        self.mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        self.plugin: Any = None
        self.re_requested = 0  # inside MAVSDK; not visible

    def connect(self) -> None:
        from mavsdk.plugins.param import Param  # type: ignore[import-untyped]

        system = self.mavsdk.first_autopilot(10.0)
        if system is None:
            raise DownloadError("MAVSDK found no autopilot within 10 s")
        self.plugin = Param(system)

    def close(self) -> None:
        if self.plugin is not None:
            self.plugin.destroy()
        self.mavsdk.destroy()

    def download(self) -> tuple[float, int]:
        started = time.perf_counter()
        params = self.plugin.get_all_params()
        elapsed = time.perf_counter() - started
        count = len(params.int_params) + len(params.float_params) + len(params.custom_params)
        return elapsed, count


ParamClient = PymavlinkParams | MavsdkParams


@dataclass(slots=True, kw_only=True)
class Timing:
    client: ClientName
    target: TargetName
    count: int = 0
    seconds: list[float] = field(default_factory=list)
    re_requested: int = 0
    error: str = ""


@contextlib.contextmanager
def running_target(target: TargetName, port: int, workdir: Path, params: int) -> Iterator[Child]:
    if target == "vehicle":
        command = sitl_command(workdir / "state", "--gcs", f"udpout:127.0.0.1:{port}")
    else:
        command = reference_command(port, params=params)
    with running_child(command) as child:
        yield child


def measure(client_name: ClientName, target: TargetName, repeat: int, params: int) -> Timing:
    """``repeat`` full downloads by one client from a fresh target."""
    timing = Timing(client=client_name, target=target)
    port = free_port()
    client: ParamClient = (
        PymavlinkParams(port) if client_name == "pymavlink" else MavsdkParams(port)
    )
    try:
        with tempfile.TemporaryDirectory() as tmp, running_target(target, port, Path(tmp), params):
            client.connect()
            for _ in range(repeat):
                seconds, count = client.download()
                timing.seconds.append(seconds)
                timing.count = count
                timing.re_requested += client.re_requested
    except Exception as exc:  # a client that fails is reported, not fatal
        if client_name == "pymavlink":
            raise
        timing.error = f"{type(exc).__name__}: {exc}"
    finally:
        client.close()
    return timing


def run(repeat: int = 5, clients: Sequence[ClientName] = CLIENTS) -> list[Timing]:
    """Vehicle then reference for each client; the reference serves the vehicle's count."""
    timings: list[Timing] = []
    count = 0
    for client in clients:
        vehicle = measure(client, "vehicle", repeat, 0)
        count = count or vehicle.count
        timings += [vehicle, measure(client, "reference", repeat, count)]
    return timings


def report(timings: Sequence[Timing], repeat: int) -> list[str]:
    lines = [
        f"full parameter download over UDP loopback, median of {repeat} (target < {TARGET_S} s)",
        f"{'client':<11}{'target':<11}{'params':>7}{'median':>9}{'best':>8}{'per param':>11}"
        f"  vs target  re-requested",
    ]
    by = {(t.client, t.target): t for t in timings}
    for t in timings:
        if t.error:
            lines.append(f"{t.client:<11}{t.target:<11}  failed: {t.error}")
            continue
        m = median(t.seconds)
        per = m / t.count * 1e3 if t.count else float("nan")
        verdict = "" if t.target == "reference" else ("ok" if m < TARGET_S else "MISSED")
        lines.append(
            f"{t.client:<11}{t.target:<11}{t.count:>7}{m:>8.3f}s{min(t.seconds):>7.3f}s"
            f"{per:>9.3f}ms  {m / TARGET_S:.2f} {verdict:<6}{t.re_requested:>6}"
        )
    for client in dict.fromkeys(t.client for t in timings):
        v, r = by.get((client, "vehicle")), by.get((client, "reference"))
        if v and r and not (v.error or r.error):
            q = ratio(median(v.seconds), median(r.seconds))
            lines.append(f"  {client}: vehicle / reference {q:.2f}")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--clients", default=",".join(CLIENTS))
    args = parser.parse_args()
    clients: list[ClientName] = []
    for name in args.clients.split(","):
        if name not in CLIENTS:
            raise SystemExit(f"unknown client {name!r}; choose from {', '.join(CLIENTS)}")
        clients.append("pymavlink" if name == "pymavlink" else "mavsdk")
    timings = run(args.repeat, clients)
    print("\n".join(report(timings, args.repeat)))


if __name__ == "__main__":
    main()
