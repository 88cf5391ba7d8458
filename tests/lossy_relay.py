"""A lossy UDP relay process between a ground station and the vehicle, for the loss trials.

Run: ``python tests/lossy_relay.py --listen 127.0.0.1:0 --connect 127.0.0.1:14550
--loss 0.2 --dup 0.01 --delay-ms 5-40 --reorder 0.05 --seed 1``.

Theory of operation
-------------------
The relay owns two UDP sockets. The *listen* socket is bound to ``--listen`` (port 0:
any free port) and learns its peer from the last datagram it received there (the
vehicle, started with ``--gcs udpout:`` to it). The *connect* socket sends to the fixed
``--connect`` address (a ground station listening with ``udpin``) and takes replies from
that address only. Once both are bound it prints ``listen HOST:PORT``, ``connect
HOST:PORT`` and ``ready``.

Each direction has its own :class:`Impairment`, a pure object (no socket, no clock: time
is ``now``, randomness a seeded ``numpy.random.Generator``, one stream per direction so
one direction's traffic never changes the other's fate). A datagram is dropped with
probability ``loss``; a kept one is given a delay drawn uniformly from ``delay-ms``;
with probability ``reorder`` it is held back a further ``hold_s`` (the upper delay
bound plus 20 ms) so that later datagrams overtake it; with probability ``dup`` a
second copy is scheduled with its own delay. Uniform delays also reorder datagrams sent
closer together than the delay spread; ``reordered`` counts only the deliberate holds.

Bounds: never more than ``--max-queue`` datagrams wait per direction (the rest are
dropped and counted ``overflow``); both sockets are non-blocking and a send that would
block or is refused is dropped and counted ``send_errors``; each wake reads at most
``_BATCH`` datagrams per socket. So the relay never blocks and never grows without bound.

On SIGINT or SIGTERM it prints one line of counters per direction, ``relay
vehicle>gcs received N dropped N duplicated N reordered N delivered N overflow N
send_errors N`` (and ``gcs>vehicle``), and exits 0. ``vehicle`` names the listen side,
``gcs`` the connect side.
"""

from __future__ import annotations

import argparse
import contextlib
import heapq
import selectors
import signal
import socket
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, fields

import numpy as np

__all__ = ["Counters", "Impairment", "Rates", "main", "parse_address", "parse_delay_ms"]

_BATCH = 256
_MAX_DATAGRAM = 65_535
_HOLD_EXTRA_S = 0.020
_RECEIVE_BUFFER = 1 << 20


@dataclass(frozen=True, slots=True, kw_only=True)
class Rates:
    """What one direction suffers: probabilities in [0, 1], delays in seconds."""

    loss: float = 0.0
    dup: float = 0.0
    reorder: float = 0.0
    delay_min_s: float = 0.0
    delay_max_s: float = 0.0

    def __post_init__(self) -> None:
        for name in ("loss", "dup", "reorder"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:  # NaN fails too
                raise ValueError(f"{name} must be within [0, 1], got {value}")
        if not 0.0 <= self.delay_min_s <= self.delay_max_s <= 10.0:
            raise ValueError(
                f"delay must be 0 <= min <= max <= 10 s, got {self.delay_min_s}-{self.delay_max_s}"
            )

    @property
    def hold_s(self) -> float:
        """The extra delay of a datagram held back to be overtaken."""
        return self.delay_max_s + _HOLD_EXTRA_S


@dataclass(slots=True)
class Counters:
    """Datagrams of one direction since start."""

    received: int = 0
    dropped: int = 0
    duplicated: int = 0
    reordered: int = 0
    delivered: int = 0
    overflow: int = 0
    send_errors: int = 0

    def line(self, name: str) -> str:
        values = " ".join(f"{f.name} {getattr(self, f.name)}" for f in fields(self))
        return f"relay {name} {values}"


@dataclass(slots=True)
class Impairment:
    """One direction's queue: datagrams in with :meth:`push`, due ones out with :meth:`pop_due`.

    Pure: ``now`` is passed in, the generator is seeded by the caller. At most
    ``max_queue`` datagrams wait; :meth:`next_due` says when the first one is due.
    """

    rates: Rates
    rng: np.random.Generator
    max_queue: int = 10_000
    counters: Counters = field(default_factory=Counters)
    _queue: list[tuple[float, int, bytes]] = field(default_factory=list)
    _serial: int = 0

    def push(self, data: bytes, now: float) -> None:
        """Take one received datagram: drop it, or schedule it (and maybe a copy)."""
        self.counters.received += 1
        rates = self.rates
        if self.rng.random() < rates.loss:
            self.counters.dropped += 1
            return
        copies = 2 if self.rng.random() < rates.dup else 1
        if copies == 2:
            self.counters.duplicated += 1
        for _ in range(copies):
            delay_s = self.rng.uniform(rates.delay_min_s, rates.delay_max_s)
            if self.rng.random() < rates.reorder:
                self.counters.reordered += 1
                delay_s += rates.hold_s
            if len(self._queue) >= self.max_queue:
                self.counters.overflow += 1
                continue
            self._serial += 1  # ties keep arrival order; bytes are never compared
            heapq.heappush(self._queue, (now + delay_s, self._serial, data))

    def next_due(self) -> float | None:
        return self._queue[0][0] if self._queue else None

    def pop_due(self, now: float) -> list[bytes]:
        """Every datagram due at ``now``, in due order."""
        out: list[bytes] = []
        while self._queue and self._queue[0][0] <= now:
            out.append(heapq.heappop(self._queue)[2])
        return out

    def __len__(self) -> int:
        return len(self._queue)


def parse_address(text: str) -> tuple[str, int]:
    """``HOST:PORT`` as a socket address; ValueError if it is not one."""
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65_535:
        raise ValueError(f"expected HOST:PORT, got {text!r}")
    return host, int(port)


def parse_delay_ms(text: str) -> tuple[float, float]:
    """``LO-HI`` or ``D`` milliseconds as (min, max) seconds."""
    lo, _, hi = text.partition("-")
    low_ms = float(lo)
    high_ms = float(hi) if hi else low_ms
    return low_ms / 1e3, high_ms / 1e3


def _ignore(signum: int, frame: object) -> None:
    """The signal's byte on the wakeup socket says it: stopping never interrupts a send."""


def _send(sock: socket.socket, data: bytes, to: tuple[str, int], counters: Counters) -> None:
    try:
        sock.sendto(data, to)
        counters.delivered += 1
    except OSError:  # would block, refused (ICMP), unreachable: a lost datagram
        counters.send_errors += 1


def _drain(sock: socket.socket) -> list[tuple[bytes, tuple[str, int]]]:
    got: list[tuple[bytes, tuple[str, int]]] = []
    for _ in range(_BATCH):
        try:
            data, sender = sock.recvfrom(_MAX_DATAGRAM)
        except (BlockingIOError, InterruptedError):
            break
        except OSError:  # ICMP port unreachable reported on a later recv: ignore it
            continue
        got.append((data, (sender[0], sender[1])))
    return got


def serve(
    listen: tuple[str, int],
    connect: tuple[str, int],
    rates: Rates,
    seed: int,
    max_queue: int,
) -> tuple[Counters, Counters]:
    """Relay until SIGINT/SIGTERM; the counters of (listen>connect, connect>listen)."""
    up_rng, down_rng = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(2))
    to_connect = Impairment(rates, up_rng, max_queue)
    to_listen = Impairment(rates, down_rng, max_queue)
    near = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    far = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    near.bind(listen)
    far.bind((listen[0], 0))
    for sock in (near, far):
        sock.setblocking(False)
        with contextlib.suppress(OSError):  # the kernel caps it at net.core.rmem_max
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, _RECEIVE_BUFFER)
    selector = selectors.DefaultSelector()
    selector.register(near, selectors.EVENT_READ)
    selector.register(far, selectors.EVENT_READ)
    wake_read, wake_write = socket.socketpair()
    wake_write.setblocking(False)
    selector.register(wake_read, selectors.EVENT_READ)
    signal.set_wakeup_fd(wake_write.fileno())
    signal.signal(signal.SIGINT, _ignore)
    signal.signal(signal.SIGTERM, _ignore)
    host, port = near.getsockname()[:2]
    print(f"listen {host}:{port}")
    print(f"connect {connect[0]}:{connect[1]}")
    print("ready", flush=True)
    peer: tuple[str, int] | None = None
    try:
        while True:
            now = time.monotonic()
            dues = [d for d in (to_connect.next_due(), to_listen.next_due()) if d is not None]
            timeout = max(0.0, min(dues) - now) if dues else 0.5
            events = selector.select(timeout)
            if any(key.fileobj is wake_read for key, _ in events):
                break  # SIGINT or SIGTERM
            for key, _ in events:
                now = time.monotonic()
                if key.fileobj is near:
                    for data, sender in _drain(near):
                        peer = sender
                        to_connect.push(data, now)
                elif key.fileobj is far:
                    for data, sender in _drain(far):
                        if sender == connect:
                            to_listen.push(data, now)
            now = time.monotonic()
            for data in to_connect.pop_due(now):
                _send(far, data, connect, to_connect.counters)
            for data in to_listen.pop_due(now):
                if peer is None:
                    to_listen.counters.send_errors += 1
                else:
                    _send(near, data, peer, to_listen.counters)
    finally:
        signal.set_wakeup_fd(-1)
        selector.close()
        wake_read.close()
        wake_write.close()
        near.close()
        far.close()
    return to_connect.counters, to_listen.counters


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--listen", required=True, help="HOST:PORT bound (the vehicle side)")
    parser.add_argument("--connect", required=True, help="HOST:PORT sent to (the GCS side)")
    parser.add_argument("--loss", type=float, default=0.0, help="drop probability, each way")
    parser.add_argument("--dup", type=float, default=0.0, help="duplicate probability")
    parser.add_argument("--reorder", type=float, default=0.0, help="hold-back probability")
    parser.add_argument("--delay-ms", default="0", help="LO-HI uniform delay, milliseconds")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-queue", type=int, default=10_000, help="datagrams per direction")
    args = parser.parse_args(argv)
    try:
        listen, connect = parse_address(args.listen), parse_address(args.connect)
        delay_min_s, delay_max_s = parse_delay_ms(args.delay_ms)
        rates = Rates(
            loss=args.loss,
            dup=args.dup,
            reorder=args.reorder,
            delay_min_s=delay_min_s,
            delay_max_s=delay_max_s,
        )
        if args.max_queue < 1:
            raise ValueError("--max-queue must be at least 1")
    except ValueError as exc:
        parser.error(str(exc))
    up, down = serve(listen, connect, rates, args.seed, args.max_queue)
    print(up.line("vehicle>gcs"))
    print(down.line("gcs>vehicle"), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
