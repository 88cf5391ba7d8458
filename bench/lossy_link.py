"""Mission and parameter transfers through a lossy UDP relay, N trials per client.

Run: ``python -m bench.lossy_link [--trials 20] [--items 500] [--loss 0.2]
[--delay-ms 1-10] [--step-timeout-s 0.06] [--clients pymavlink,mission_client,mavsdk]``.
Printed per client and transfer: trials completed, median and worst time of the
completed ones, the client's retries, whether every copy was exact; then the relay's
counters. The set-up and the clients' retry rules are in docs/benches.md.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import re
import select
import socket
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

from autopilot.mission import Mission
from bench.mavlink_common import (
    GCS_COMPONENT,
    GCS_SYSTEM,
    VEHICLE_COMPONENT,
    Child,
    free_port,
    median,
    pymavlink_gcs,
    running_child,
    sitl_command,
    wait_vehicle,
)
from bench.mission_transfer import (
    MavsdkClient,
    TransferError,
    WireItem,
    check_download,
    home_from_banner,
    make_items,
    wire_item,
)
from mavlink_bridge.clients.mission_client import MissionDownloader, MissionUploader
from mavlink_bridge.services.mission_service import item_from_wire, item_to_wire
from mavlink_bridge.services.service import Outgoing
from mavlink_bridge.wire.codec import Codec, Frame
from mavlink_bridge.wire.messages import Heartbeat
from mavlink_bridge.wire.messages import MissionItemInt as MissionItemIntMsg

RELAY = Path(__file__).resolve().parents[1] / "tests" / "lossy_relay.py"
STEP_TIMEOUT_S = 0.06
MAX_TRIES = 20
PARAM_GAP_S = 0.2
PARAM_BATCH = 10
PARAM_TIMEOUT_S = 120.0
SEED_TIMEOUT_S = 20.0

ClientName = Literal["pymavlink", "mission_client", "mavsdk"]
CLIENTS: tuple[ClientName, ...] = ("pymavlink", "mission_client", "mavsdk")
TRANSFERS = ("mission upload", "mission download", "param download")
_UPLOAD_REPLIES = ["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"]


@dataclass(frozen=True, slots=True, kw_only=True)
class Link:
    """The relay's impairments, each way."""

    loss: float = 0.2
    dup: float = 0.01
    reorder: float = 0.02
    delay_ms: str = "1-10"
    seed: int = 1

    def args(self) -> list[str]:
        return [
            f"--loss={self.loss}",
            f"--dup={self.dup}",
            f"--reorder={self.reorder}",
            f"--delay-ms={self.delay_ms}",
            f"--seed={self.seed}",
        ]


@dataclass(frozen=True, slots=True)
class Param:
    index: int
    value: float
    type: int


# ---------------------------------------------------------------------------------------
# The pymavlink client: QGroundControl's retries, MAVProxy's parameter re-requests


class RetryingPymavlink:
    """Mission and parameter transfers on a pymavlink connection, retrying on timeouts."""

    def __init__(
        self, port: int, step_timeout_s: float = STEP_TIMEOUT_S, max_tries: int = MAX_TRIES
    ) -> None:
        self.conn: Any = pymavlink_gcs(f"udpin:127.0.0.1:{port}")
        self.step_timeout_s = step_timeout_s
        self.max_tries = max_tries
        self.target_system = 0
        self.retries = 0

    def connect(self) -> None:
        self.target_system = wait_vehicle(self.conn, timeout_s=30.0)

    def close(self) -> None:
        self.conn.close()

    def _recv(self, types: list[str], timeout_s: float) -> Any:
        """The next message of ``types`` from the vehicle for us, None after ``timeout_s``."""
        deadline = time.perf_counter() + timeout_s
        while (remaining := deadline - time.perf_counter()) > 0:
            msg = self.conn.recv_match(type=types, blocking=True, timeout=remaining)
            if msg is None:
                return None
            if msg.get_srcSystem() != self.target_system:
                continue
            if msg.get_srcComponent() != VEHICLE_COMPONENT:
                continue
            target = getattr(msg, "target_system", GCS_SYSTEM)
            if target not in (0, GCS_SYSTEM):
                continue
            if getattr(msg, "target_component", 0) not in (0, GCS_COMPONENT):
                continue
            if getattr(msg, "mission_type", 0) != 0:
                continue
            return msg
        return None

    def _retry(self, tries: int, what: str) -> int:
        self.retries += 1
        if tries + 1 > self.max_tries:
            raise TransferError(f"{what}: no answer after {self.max_tries} sends")
        return tries + 1

    def upload(self, items: Sequence[WireItem]) -> float:
        mav = self.conn.mav
        target = self.target_system

        def send_count() -> None:
            mav.mission_count_send(target, VEHICLE_COMPONENT, len(items), 0)

        def send_item(seq: int) -> None:
            i = items[seq]
            mav.mission_item_int_send(
                target, VEHICLE_COMPONENT, i.seq, i.frame, i.command, i.current,
                i.autocontinue, i.param1, i.param2, i.param3, i.param4, i.x, i.y, i.z, 0,
            )  # fmt: skip

        started = time.perf_counter()
        send_count()
        last_sent: int | None = None  # None: the COUNT
        highest = -1  # the highest item asked for: a stale repeated request may come late
        tries = 1
        while True:
            msg = self._recv(
                ["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], self.step_timeout_s
            )
            if msg is None:
                tries = self._retry(tries, f"upload after {last_sent}")
                send_count() if last_sent is None else send_item(last_sent)
                continue
            if msg.get_type() == "MISSION_ACK":
                if msg.type != 0 and highest == len(items) - 1:
                    # The last item's ACK was lost, and a repeated item came after the
                    # upload had ended, which the vehicle (as ArduPilot) answers with an
                    # error: only the plan read back says whether the upload was taken.
                    _, got = self.download()
                    if _same(list(items), got):
                        return time.perf_counter() - started
                if msg.type != 0:
                    raise TransferError(f"upload refused with MISSION_ACK {msg.type}")
                if highest != len(items) - 1:
                    raise TransferError(f"MISSION_ACK 0 with item {highest} the last asked for")
                return time.perf_counter() - started
            if not 0 <= msg.seq < len(items):
                raise TransferError(f"vehicle asked for item {msg.seq} of {len(items)}")
            if msg.seq != last_sent:
                tries = 1  # progress: a new item asked for
            last_sent = msg.seq
            highest = max(highest, msg.seq)
            send_item(msg.seq)

    def download(self) -> tuple[float, list[WireItem]]:
        mav = self.conn.mav
        target = self.target_system
        started = time.perf_counter()
        mav.mission_request_list_send(target, VEHICLE_COMPONENT, 0)
        tries = 1
        while (count_msg := self._recv(["MISSION_COUNT"], self.step_timeout_s)) is None:
            tries = self._retry(tries, "download count")
            mav.mission_request_list_send(target, VEHICLE_COMPONENT, 0)
        items: list[WireItem] = []
        for seq in range(count_msg.count):
            mav.mission_request_int_send(target, VEHICLE_COMPONENT, seq, 0)
            tries = 1
            while True:
                msg = self._recv(["MISSION_ITEM_INT"], self.step_timeout_s)
                if msg is not None and msg.seq == seq:
                    break
                if msg is None:  # a stale duplicate is skipped without a retry
                    tries = self._retry(tries, f"download item {seq}")
                    mav.mission_request_int_send(target, VEHICLE_COMPONENT, seq, 0)
            items.append(wire_item(msg))
        mav.mission_ack_send(target, VEHICLE_COMPONENT, 0, 0)
        return time.perf_counter() - started, items

    def params(self) -> tuple[float, dict[str, Param]]:
        """``param_fetch_all``, then missing indices by index after each silence."""
        mav = self.conn.mav
        target = self.target_system
        started = time.perf_counter()
        self.conn.param_fetch_all()
        got: dict[str, Param] = {}
        indices: set[int] = set()
        count: int | None = None
        deadline = started + PARAM_TIMEOUT_S
        while count is None or len(indices) < count:
            if time.perf_counter() > deadline:
                raise TransferError(f"{len(indices)} of {count} parameters in {PARAM_TIMEOUT_S} s")
            msg = self._recv(["PARAM_VALUE"], PARAM_GAP_S)
            if msg is None:  # a silence: ask again for what is missing
                if count is None:
                    self.retries += 1
                    self.conn.param_fetch_all()
                    continue
                missing = [i for i in range(count) if i not in indices][:PARAM_BATCH]
                self.retries += len(missing)
                for index in missing:
                    mav.param_request_read_send(target, VEHICLE_COMPONENT, b"", index)
                continue
            if count is None:
                count = msg.param_count
            if not 0 <= msg.param_index < count or msg.param_count != count:
                raise TransferError(f"PARAM_VALUE index {msg.param_index} of {msg.param_count}")
            indices.add(msg.param_index)
            got[msg.param_id] = Param(msg.param_index, msg.param_value, msg.param_type)
        return time.perf_counter() - started, got


class MavsdkLossy(MavsdkClient):
    """MAVSDK-Python ``mission_raw`` (from ``bench.mission_transfer``) plus ``param``."""

    def __init__(self, port: int) -> None:
        super().__init__(port)
        self.param_plugin: Any = None

    def connect(self) -> None:
        super().connect()
        from mavsdk.plugins.param import Param as ParamPlugin  # type: ignore[import-untyped]

        self.param_plugin = ParamPlugin(self.mavsdk.get_systems()[0])

    def close(self) -> None:
        if self.param_plugin is not None:
            self.param_plugin.destroy()
        super().close()

    def params(self) -> tuple[float, dict[str, Param]]:
        started = time.perf_counter()
        try:
            all_params = self.param_plugin.get_all_params()
        except Exception as exc:  # MAVSDK's own error types: one line is enough
            raise TransferError(f"MAVSDK get_all_params: {exc}") from None
        elapsed = time.perf_counter() - started
        got = {p.name: Param(-1, float(p.value), -1) for p in all_params.int_params}
        got |= {p.name: Param(-1, float(p.value), -1) for p in all_params.float_params}
        return elapsed, got


class ProjectClient:
    """This project's sans-IO client (``mavlink_bridge.clients.mission_client``) on a UDP socket.

    The shell ``rover mission`` runs, reduced to a loop: datagrams in through the
    project's codec, what the transfer says out, its one timer re-armed; its own retry
    budgets, a shorter timeout. ``retries`` counts the sends its timer made. Missions
    only: it has no parameter client.
    """

    def __init__(self, port: int, timeout_s: float = STEP_TIMEOUT_S) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.codec = Codec(GCS_SYSTEM, GCS_COMPONENT)
        self.timeout_s = timeout_s
        self.vehicle: tuple[str, int] | None = None
        self.target_system = 0
        self.retries = 0

    def connect(self) -> None:
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline:
            for frame in self._receive(deadline - time.monotonic()):
                if isinstance(frame.message, Heartbeat) and frame.src_component == 1:
                    self.target_system = frame.src_system
                    return
        raise TimeoutError("no vehicle heartbeat within 30 s")

    def close(self) -> None:
        self.sock.close()

    def _receive(self, timeout_s: float) -> list[Frame]:
        ready, _, _ = select.select([self.sock], [], [], max(0.0, timeout_s))
        if not ready:
            return []
        data, self.vehicle = self.sock.recvfrom(65_535)
        return self.codec.parse(data)

    def _run(self, transfer: MissionUploader | MissionDownloader) -> float:
        started = time.perf_counter()
        self._send(transfer.messages_to_send(time.monotonic()))
        while not transfer.done:
            due = transfer.next_deadline()
            now = time.monotonic()
            for frame in self._receive(1.0 if due is None else due - now):
                transfer.receive(frame, "gcs", time.monotonic())
            now = time.monotonic()
            self._send(transfer.messages_to_send(now))
            if due is not None and now >= due:
                transfer.on_timer(now)
                resent = transfer.messages_to_send(now)
                self.retries += len(resent)
                self._send(resent)
        if transfer.error is not None:
            raise TransferError(transfer.error)
        return time.perf_counter() - started

    def _send(self, outgoing: list[Outgoing]) -> None:
        for out in outgoing:
            if self.vehicle is not None:
                self.sock.sendto(self.codec.encode(out.message), self.vehicle)

    def upload(self, items: Sequence[WireItem]) -> float:
        mission = Mission.from_items([item_from_wire(_record(i)) for i in items])
        uploader = MissionUploader(
            mission, 0, self.target_system, 1, time.monotonic(),
            timeout_s=self.timeout_s, link="gcs",
        )  # fmt: skip
        return self._run(uploader)

    def download(self) -> tuple[float, list[WireItem]]:
        downloader = MissionDownloader(
            0, self.target_system, 1, time.monotonic(),
            timeout_s=self.timeout_s, link="gcs",
        )  # fmt: skip
        seconds = self._run(downloader)
        mission = downloader.result
        assert mission is not None
        wire = [
            item_to_wire(
                item, seq=seq, mission_type=0, current=False, target_system=0, target_component=0
            )
            for seq, item in enumerate(mission.items)
        ]
        return seconds, [wire_item(m) for m in wire]


def _record(i: WireItem) -> MissionItemIntMsg:
    return MissionItemIntMsg(
        target_system=1, target_component=1, seq=i.seq, frame=i.frame, command=i.command,
        current=i.current, autocontinue=i.autocontinue, param1=i.param1, param2=i.param2,
        param3=i.param3, param4=i.param4, x=i.x, y=i.y, z=i.z,
    )  # fmt: skip


LossyClient = RetryingPymavlink | MavsdkLossy | ProjectClient


def params_exact(got: dict[str, Param], truth: dict[str, Param]) -> bool:
    """Same names and values (and, where the client tells, the same index and type)."""
    if got.keys() != truth.keys():
        return False
    for name, p in got.items():
        t = truth[name]
        if p.index >= 0 and (p.index, p.type) != (t.index, t.type):
            return False
        if not (p.value == t.value or (math.isnan(p.value) and math.isnan(t.value))):
            return False
    return True


def mission_for_trial(items: int, home: tuple[float, float], trial: int) -> list[WireItem]:
    """The trial's mission: the lawnmower grid moved ``trial`` x 1e-7 degrees north."""
    base = make_items(items, home)
    return [base[0], *(replace(i, x=i.x + trial) for i in base[1:])]


# ---------------------------------------------------------------------------------------
# Trials


@dataclass(slots=True, kw_only=True)
class Series:
    """One client's trials of one transfer."""

    client: ClientName
    transfer: str
    trials: int
    seconds: list[float] = field(default_factory=list)
    retries: int | None = 0
    exact: int = 0
    errors: list[str] = field(default_factory=list)


@dataclass(slots=True, kw_only=True)
class ClientRun:
    client: ClientName
    series: dict[str, Series]
    relay: list[str] = field(default_factory=list)


@contextlib.contextmanager
def running_relay(connect_port: int, link: Link) -> Iterator[tuple[Child, int]]:
    """The relay sending to ``connect_port``; with the port it listens on."""
    command = [sys.executable, str(RELAY), "--listen", "127.0.0.1:0"]
    command += ["--connect", f"127.0.0.1:{connect_port}", *link.args()]
    with running_child(command) as relay:
        ports = [re.fullmatch(r"listen [\d.]+:(\d+)", line) for line in relay.banner]
        found = [int(m[1]) for m in ports if m]
        if not found:
            raise RuntimeError(f"relay printed no listen port: {relay.banner}")
        yield relay, found[0]


def run_client(
    client_name: ClientName,
    trials: int,
    items: int,
    link: Link,
    step_timeout_s: float = STEP_TIMEOUT_S,
    transfers: Sequence[str] = TRANSFERS,
    verbose: bool = False,
) -> ClientRun:
    """A fresh vehicle and relay for one client, and its ``trials`` of each of ``transfers``."""
    if client_name == "mission_client":  # missions only
        transfers = [t for t in transfers if t != "param download"]
    series = {t: Series(client=client_name, transfer=t, trials=trials) for t in transfers}
    if client_name == "mavsdk":
        for s in series.values():
            s.retries = None
    result = ClientRun(client=client_name, series=series)
    client_port, check_port = free_port(), free_port()
    client: LossyClient
    if client_name == "pymavlink":
        client = RetryingPymavlink(client_port, step_timeout_s)
    elif client_name == "mission_client":
        client = ProjectClient(client_port, step_timeout_s)
    else:
        client = MavsdkLossy(client_port)
    checker = RetryingPymavlink(check_port, step_timeout_s=1.0, max_tries=5)
    try:
        with (
            tempfile.TemporaryDirectory() as tmp,
            running_relay(client_port, link) as (relay, port),
        ):
            gcs = ["--gcs", f"udpout:127.0.0.1:{port}", "--gcs", f"udpout:127.0.0.1:{check_port}"]
            with running_child(sitl_command(Path(tmp) / "state", *gcs)) as sitl:
                home = home_from_banner(sitl.banner)
                checker.connect()
                client.connect()
                _, truth = checker.params()
                _, copy = checker.download()
                for trial in range(1, trials + 1):
                    mission = mission_for_trial(items, home, trial)
                    copy = _trial(client, checker, series, mission, truth, copy)
                    if verbose:
                        done = ", ".join(f"{t} {len(x.seconds)}" for t, x in series.items())
                        print(f"{client_name} trial {trial}/{trials}: {done}", file=sys.stderr)
        result.relay = [line for line in relay.output() if line.startswith("relay ")]
    finally:
        client.close()
        checker.close()
    return result


def _trial(
    client: LossyClient,
    checker: RetryingPymavlink,
    series: dict[str, Series],
    mission: list[WireItem],
    truth: dict[str, Param],
    previous: list[WireItem],
) -> list[WireItem]:
    """One trial of each transfer in ``series``; the vehicle's copy (read by ``checker``).

    A failed upload must leave the ``previous`` copy whole (the vehicle commits a list
    atomically), or the new one if only the final ACK was lost; then the checker uploads
    the mission itself, so that the download always moves ``mission``.
    """
    up = series.get("mission upload")
    if up is not None:
        before = client.retries
        try:
            up.seconds.append(client.upload(mission))
            _add_retries(up, client, before)
            completed = True
        except (TransferError, TimeoutError) as exc:
            up.errors.append(str(exc))
            completed = False
    _, copy = checker.download()  # the vehicle's copy, over the lossless link
    if up is not None and completed:
        if _same(mission, copy):
            up.exact += 1
        else:
            up.errors.append("the vehicle's copy differs from the upload")
    elif up is not None and not (_same(previous, copy) or _same(mission, copy)):
        up.errors.append("after a failed upload the vehicle holds neither the old nor the new")
    if not _same(mission, copy):  # so that the download moves this trial's mission
        _seed(checker, mission)
        _, copy = checker.download()
    down = series.get("mission download")
    if down is not None:
        before = client.retries
        try:
            seconds, got = client.download()
            down.seconds.append(seconds)
            _add_retries(down, client, before)
            if _same(copy, got):
                down.exact += 1
            else:
                down.errors.append("the download differs from the vehicle's copy")
        except (TransferError, TimeoutError) as exc:
            down.errors.append(str(exc))
    params = series.get("param download")
    if params is not None and not isinstance(client, ProjectClient):
        before = client.retries
        try:
            seconds, values = client.params()
            params.seconds.append(seconds)
            _add_retries(params, client, before)
            if params_exact(values, truth):
                params.exact += 1
            else:
                params.errors.append(f"{len(values)} parameters, {len(truth)} on the vehicle")
        except (TransferError, TimeoutError) as exc:
            params.errors.append(str(exc))
    return copy


def _seed(checker: RetryingPymavlink, mission: list[WireItem]) -> None:
    """Upload over the direct link, once the vehicle gave up on the client's upload.

    A client that abandons an upload without a cancel (MAVSDK after its timeout) leaves
    the vehicle waiting for it: others are refused with ACK 14 until the vehicle's own
    timeout (about 6 s) ends that upload.
    """
    deadline = time.monotonic() + SEED_TIMEOUT_S
    while True:
        try:
            checker.upload(mission)
            return
        except TransferError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.5)  # a benchmark, not a test: waiting out the vehicle's timeout


def _same(sent: Sequence[WireItem], got: Sequence[WireItem]) -> bool:
    try:
        check_download(sent, got)
    except TransferError:
        return False
    return True


def _add_retries(s: Series, client: LossyClient, before: int) -> None:
    if s.retries is not None:
        s.retries += client.retries - before


def run(
    trials: int = 20,
    items: int = 500,
    link: Link | None = None,
    clients: Sequence[ClientName] = CLIENTS,
    step_timeout_s: float = STEP_TIMEOUT_S,
    verbose: bool = False,
) -> list[ClientRun]:
    link = link or Link()
    return [run_client(c, trials, items, link, step_timeout_s, verbose=verbose) for c in clients]


def report(runs: Sequence[ClientRun], items: int, link: Link) -> list[str]:
    lines = [
        f"lossy link: {link.loss:.0%} loss each way, {link.dup:.0%} duplicated, "
        f"{link.reorder:.0%} held back, {link.delay_ms} ms delay; missions of {items} items",
        f"{'client':<16}{'transfer':<18}{'completed':>10}{'median':>9}{'worst':>9}"
        f"{'retries':>9}  exact",
    ]
    for r in runs:
        for s in r.series.values():
            done = f"{len(s.seconds)}/{s.trials}"
            m = median(s.seconds)
            worst = max(s.seconds) if s.seconds else float("nan")
            retries = "-" if s.retries is None else str(s.retries)
            ok = len(s.seconds)
            exact = "-" if not ok else "yes" if s.exact == ok else f"no ({s.exact} of {ok})"
            lines.append(
                f"{s.client:<16}{s.transfer:<18}{done:>10}{m:>8.2f}s{worst:>8.2f}s"
                f"{retries:>9}  {exact}"
            )
    for r in runs:
        lines += [f"  {r.client}: {line}" for line in r.relay]
        for s in r.series.values():
            lines += [f"  {r.client} {s.transfer} failed: {e}" for e in s.errors[:3]]
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--trials", type=int, default=20)
    parser.add_argument("--items", type=int, default=500)
    parser.add_argument("--loss", type=float, default=0.2)
    parser.add_argument("--dup", type=float, default=0.01)
    parser.add_argument("--reorder", type=float, default=0.02)
    parser.add_argument("--delay-ms", default="1-10")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--step-timeout-s", type=float, default=STEP_TIMEOUT_S)
    parser.add_argument("--clients", default=",".join(CLIENTS))
    args = parser.parse_args()
    clients: list[ClientName] = []
    for name in args.clients.split(","):
        if name not in CLIENTS:
            raise SystemExit(f"unknown client {name!r}; choose from {', '.join(CLIENTS)}")
        clients.append(next(c for c in CLIENTS if c == name))
    link = Link(
        loss=args.loss, dup=args.dup, reorder=args.reorder, delay_ms=args.delay_ms, seed=args.seed
    )
    runs = run(args.trials, args.items, link, clients, args.step_timeout_s, verbose=True)
    print("\n".join(report(runs, args.items, link)), flush=True)


if __name__ == "__main__":
    main()
