"""Mission transfers with a pointer client (MAVSDK's) through a lossy link, simulated.

MAVSDK's mission transfer client is the hardest ground station to serve on a lossy
link: five sends per item, a 0.5 s timeout, and on upload a send pointer (a request
above it is ignored, one at it starts the count again, one below it costs a send and
moves the pointer back); it never repeats the last item or the COUNT exchange. The
classes here model that state machine as MAVSDK's mission transfer client describes
it, and :class:`LossyLink` joins one to the real :class:`MissionService` through two
seeded impairments of ``tests/lossy_relay.py`` (loss, duplicates, delay, reordering)
and the real codec, in simulated time. The real client over real sockets is
``bench.lossy_link``; this is its repeatable, fast counterpart, and the place where the
vehicle's share of the retrying is tried against many seeds.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
import pytest
from lossy_relay import Impairment, Rates

from autopilot.mission import MissionItem
from mavlink_bridge.services.mission_service import MissionService, item_from_wire, item_to_wire
from mavlink_bridge.wire.codec import Codec
from mavlink_bridge.wire.messages import (
    Message,
    MissionAck,
    MissionCount,
    MissionItemInt,
    MissionRequest,
    MissionRequestInt,
    MissionRequestList,
)

#: MAVSDK's mission transfer budget: sends per step, and the timeout of each.
RETRIES = 5
TIMEOUT_S = 0.5
GCS = "gcs"


def plan(count: int, seed: int) -> list[MissionItemInt]:
    """``count`` waypoints (seq 0 the home slot) somewhere different for every seed."""
    rng = np.random.default_rng(seed)
    items = []
    for seq in range(count):
        item = MissionItem(
            command=16,
            frame=3,
            x=47.39 + float(rng.uniform(0, 0.01)),
            y=8.54 + float(rng.uniform(0, 0.01)),
            z=10.0,
        )
        wire = item_to_wire(
            item, seq=seq, mission_type=0, current=seq == 0, target_system=1, target_component=1
        )
        items.append(wire)
    return items


def same(got: list[MissionItemInt], sent: list[MissionItemInt]) -> bool:
    """The same items, whoever each copy was addressed to (``current`` is the vehicle's)."""
    return [replace(i, target_system=0, target_component=0, current=0) for i in got] == [
        replace(i, target_system=0, target_component=0, current=0) for i in sent
    ]


class PointerClient:
    """What a MAVSDK-like client does; subclasses are the upload and the download.

    Every step has ``RETRIES`` tries of ``TIMEOUT_S``: :meth:`retry` is what a try
    sends (also the first), :meth:`where` names the step a timeout fails in.
    """

    def __init__(self, send: Callable[[Message], None]) -> None:
        self.send = send
        self.retries = 0
        self.deadline: float | None = None
        self.result: str | None = None

    def start(self, now: float) -> None:
        self.arm(now)
        self.retry()

    def on_timer(self, now: float) -> None:
        if self.retries >= RETRIES:
            self.finish(f"timeout at {self.where()}")
            return
        self.arm(now)
        self.retry()

    def arm(self, now: float) -> None:
        self.deadline = now + TIMEOUT_S

    def send_try(self, message: Message) -> None:
        self.send(message)
        self.retries += 1

    def finish(self, result: str) -> None:
        self.result = result
        self.deadline = None

    def retry(self) -> None:
        raise NotImplementedError

    def where(self) -> str:
        raise NotImplementedError

    def receive(self, message: Message, now: float) -> None:
        raise NotImplementedError


class PointerUploader(PointerClient):
    def __init__(self, send: Callable[[Message], None], items: list[MissionItemInt]) -> None:
        super().__init__(send)
        self.items = items
        self.pointer = 0
        self.sending_items = False

    def retry(self) -> None:
        if self.sending_items:
            self.retries += 1  # it waits longer for a request, sending nothing
        else:
            count = MissionCount(target_system=1, target_component=1, count=len(self.items))
            self.send_try(count)

    def where(self) -> str:
        return f"pointer {self.pointer}"

    def receive(self, message: Message, now: float) -> None:
        if isinstance(message, MissionRequest | MissionRequestInt):  # MAVSDK takes both
            self.sending_items = True
            if message.seq > self.pointer:
                return  # ignored, and the timeout is not refreshed
            if message.seq < self.pointer:
                if self.retries >= RETRIES:
                    self.finish(f"retries exceeded at {message.seq}, pointer {self.pointer}")
                    return
            else:
                self.retries = 0
            self.arm(now)
            self.send_try(self.items[message.seq])
            self.pointer = message.seq + 1
        elif isinstance(message, MissionAck):
            ok = message.type == 0 and self.pointer == len(self.items)
            self.finish("ok" if ok else f"ack {message.type} at pointer {self.pointer}")


class PointerDownloader(PointerClient):
    def __init__(self, send: Callable[[Message], None]) -> None:
        super().__init__(send)
        self.items: list[MissionItemInt] = []
        self.count: int | None = None
        self.next_seq = 0

    def retry(self) -> None:
        if self.count is None:
            self.send_try(MissionRequestList(target_system=1, target_component=1))
        else:
            self.request_next()

    def request_next(self) -> None:
        self.send_try(MissionRequestInt(target_system=1, target_component=1, seq=self.next_seq))

    def where(self) -> str:
        return f"item {self.next_seq}"

    def receive(self, message: Message, now: float) -> None:
        if isinstance(message, MissionCount):
            # Taken whenever it comes, as MAVSDK does: a late copy starts the list over.
            self.arm(now)
            self.count = message.count
            self.next_seq = 0
            self.retries = 0
            self.request_next()
        elif isinstance(message, MissionItemInt):
            self.arm(now)  # any item refreshes the timeout
            if self.count is None or message.seq != self.next_seq:
                return
            self.items.append(message)
            if self.next_seq + 1 == self.count:
                self.send(MissionAck(target_system=1, target_component=1, type=0))
                self.finish("ok")
                return
            self.next_seq += 1
            self.retries = 0
            self.request_next()


@dataclass
class LossyLink:
    """A client and the vehicle's mission service joined by two impairments, simulated."""

    rates: Rates
    seed: int
    vehicle: MissionService = field(default_factory=MissionService)
    now: float = 0.0

    def __post_init__(self) -> None:
        self.up = Impairment(self.rates, np.random.default_rng([self.seed, 1]))
        self.down = Impairment(self.rates, np.random.default_rng([self.seed, 2]))
        self.gcs_codec = Codec(255, 190)
        self.vehicle_codec = Codec(1, 1)
        self.client: PointerClient | None = None

    def to_vehicle(self, message: Message) -> None:
        self.up.push(self.gcs_codec.encode(message), self.now)

    def run(self, client: PointerClient, until_s: float = 600.0) -> str:
        """Run ``client`` to its end; its result ("ok" or why it failed)."""
        self.client = client
        client.start(self.now)
        while client.result is None:
            for out in self.vehicle.messages_to_send(self.now):
                self.down.push(self.vehicle_codec.encode(out.message), self.now)
            when, action = min(self.pending(client), key=lambda event: event[0])
            if when > until_s:
                return "did not end"
            self.now = max(self.now, when)
            action()
        return client.result

    def pending(self, client: PointerClient) -> list[tuple[float, Callable[[], None]]]:
        """When each side acts next, and what it does then."""
        events: list[tuple[float, Callable[[], None]]] = []
        if (due := self.up.next_due()) is not None:
            events.append((due, self.deliver_up))
        if (due := self.down.next_due()) is not None:
            events.append((due, self.deliver_down))
        if (due := self.vehicle.next_deadline()) is not None:
            events.append((due, lambda: self.vehicle.on_timer(self.now)))
        if client.deadline is not None:
            events.append((client.deadline, lambda: client.on_timer(self.now)))
        return events

    def deliver_up(self) -> None:
        for data in self.up.pop_due(self.now):
            for frame in self.vehicle_codec.parse(data):
                self.vehicle.receive(frame, GCS, self.now)

    def deliver_down(self) -> None:
        assert self.client is not None
        for data in self.down.pop_due(self.now):
            for frame in self.gcs_codec.parse(data):
                self.client.receive(frame.message, self.now)


#: bench.lossy_link's link: 20 % loss each way, 1 % duplicated, 2 % held back, 1-10 ms.
BENCH_LINK = Rates(loss=0.2, dup=0.01, reorder=0.02, delay_min_s=0.001, delay_max_s=0.010)


@pytest.mark.parametrize("seed", range(3))
def test_a_clean_link_uploads_and_downloads_without_a_repeat(seed: int) -> None:
    link = LossyLink(Rates(delay_min_s=0.001, delay_max_s=0.010), seed)
    items = plan(50, seed)
    up = PointerUploader(link.to_vehicle, items)
    assert link.run(up) == "ok"
    down = PointerDownloader(link.to_vehicle)
    assert link.run(down) == "ok"
    assert same(down.items, items)
    assert link.vehicle.stats.re_requests == 0


@pytest.mark.slow
def test_transfers_through_the_bench_link_complete_with_exact_copies() -> None:
    # Seeded, so it passes or fails every time. Over 1000 seeds of 500 items, the
    # vehicle's repeats as they were before probing and the pacing of downloads failed
    # one upload in six and one download in ten of this model; now about one upload in
    # a hundred (five sends per item are sometimes too few at 20 % loss each way) and
    # one download in a thousand (MAVSDK restarting its list on a duplicated COUNT).
    #
    # The final ACK is sent once, as ArduPilot sends it, and MAVSDK never repeats the
    # last item: when that ACK is lost (one upload in five here) the client times out
    # with every item sent, or takes the ERROR that answers a late copy of the last item
    # (no upload is running any more), as it does with ArduPilot; the vehicle holds the plan.
    failed: list[tuple[int, str, str | None]] = []
    acks_lost = 0
    for seed in range(24):
        link = LossyLink(BENCH_LINK, seed)
        items = plan(150, seed)
        result = link.run(PointerUploader(link.to_vehicle, items))
        down = PointerDownloader(link.to_vehicle)
        stored = list(link.vehicle.current(0).items) == [item_from_wire(i) for i in items]
        ended = (f"timeout at pointer {len(items)}", f"ack 1 at pointer {len(items)}")
        if result in ended and stored:
            acks_lost += 1
        elif result != "ok" or not stored:
            failed.append((seed, "upload", result))
            continue
        if link.run(down) != "ok" or not same(down.items, items):
            failed.append((seed, "download", down.result))
    assert failed == []
    assert acks_lost <= 10
