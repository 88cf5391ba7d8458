"""The lossy relay, and transfers through it at 20 % loss each way (a short CI version).

The relay's impairment is pure and checked in simulated time with a seeded generator
(rates, delays, reordering, the queue bound, refused settings); the relay process is
checked over real UDP sockets with bounded timeouts (no sleeps): it relays both ways,
learns the vehicle side's address, and prints its counters when stopped. Then
``bench.lossy_link`` runs two trials of a 100-item mission upload and download (and a
full parameter download) with the retrying pymavlink client and with this project's
``mission_client``, each of which must complete with an exact copy every time, and
MAVSDK's parameter download, which copes with the loss (its mission transfers lean on
the vehicle's repeats and still fail now and then: ``test_mission_lossy`` tries them
over many seeds in simulated time). The full run (20 trials, 500 items, MAVSDK's
missions too) is the benchmark.
"""

from __future__ import annotations

import contextlib
import re
import signal
import socket
import subprocess
import sys
from collections.abc import Iterator

import lossy_relay
import numpy as np
import pytest
from lossy_relay import Impairment, Rates
from sitl_process import Child

from bench import lossy_link

RELAY_TIMEOUT_S = 10.0


def impairment(seed: int = 7, max_queue: int = 100_000, **rates: float) -> Impairment:
    return Impairment(Rates(**rates), np.random.default_rng(seed), max_queue)


# ---------------------------------------------------------------------------------------
# The impairment, pure


def test_loss_rate_is_what_was_asked_and_the_rest_is_delivered_in_order() -> None:
    q = impairment(loss=0.2)
    for i in range(10_000):
        q.push(i.to_bytes(4, "big"), now=0.0)
    c = q.counters
    assert c.received == 10_000
    assert 1_850 <= c.dropped <= 2_150  # 0.2 +- 4 sigma
    out = q.pop_due(0.0)
    assert len(out) == 10_000 - c.dropped == len(q) + len(out)
    assert out == sorted(out)  # no delay, no reordering: arrival order kept
    assert (c.duplicated, c.reordered, c.overflow) == (0, 0, 0)


def test_delays_stay_within_bounds_and_holds_overtake() -> None:
    q = impairment(delay_min_s=0.005, delay_max_s=0.040, reorder=0.1)
    for i in range(2_000):
        q.push(i.to_bytes(4, "big"), now=i * 0.001)
    assert q.pop_due(0.0049) == []  # nothing before the minimum delay
    due = q.next_due()
    assert due is not None and due >= 0.005
    out = q.pop_due(2.0 + 0.040 + q.rates.hold_s)
    assert len(out) == 2_000 and len(q) == 0
    assert 150 <= q.counters.reordered <= 250
    order = [int.from_bytes(d, "big") for d in out]
    assert order != sorted(order)


def test_duplicates_are_counted_and_delivered_twice() -> None:
    q = impairment(dup=0.5)
    for i in range(1_000):
        q.push(i.to_bytes(4, "big"), now=0.0)
    out = q.pop_due(0.0)
    assert 400 <= q.counters.duplicated <= 600
    assert len(out) == 1_000 + q.counters.duplicated
    assert len(set(out)) == 1_000


def test_the_queue_is_bounded_and_overflow_counted() -> None:
    q = impairment(max_queue=10, delay_min_s=1.0, delay_max_s=1.0)
    for i in range(25):
        q.push(bytes([i]), now=0.0)
    assert len(q) == 10
    assert q.counters.overflow == 15
    assert q.pop_due(1.0) == [bytes([i]) for i in range(10)]


def test_same_seed_same_fate() -> None:
    a, b = impairment(seed=3, loss=0.3, dup=0.1), impairment(seed=3, loss=0.3, dup=0.1)
    for q in (a, b):
        for i in range(500):
            q.push(bytes([i % 256]), now=0.0)
    assert a.counters == b.counters
    assert a.pop_due(0.0) == b.pop_due(0.0)


@pytest.mark.parametrize(
    "rates",
    [
        {"loss": float("nan")},
        {"loss": 1.5},
        {"dup": -0.1},
        {"reorder": 2.0},
        {"delay_min_s": 0.05, "delay_max_s": 0.01},
        {"delay_min_s": -1.0},
        {"delay_max_s": float("inf")},
    ],
)
def test_bad_settings_are_refused(rates: dict[str, float]) -> None:
    with pytest.raises(ValueError):
        Rates(**rates)


def test_addresses_and_delays_parse_or_are_refused() -> None:
    assert lossy_relay.parse_address("127.0.0.1:14550") == ("127.0.0.1", 14550)
    assert lossy_relay.parse_delay_ms("5-40") == (0.005, 0.040)
    assert lossy_relay.parse_delay_ms("3") == (0.003, 0.003)
    for bad in ("14550", "host:", ":1", "h:99999", "h:x"):
        with pytest.raises(ValueError):
            lossy_relay.parse_address(bad)
    with pytest.raises(SystemExit):
        lossy_relay.main(["--listen", "127.0.0.1:0", "--connect", "127.0.0.1:1", "--loss", "2"])


# ---------------------------------------------------------------------------------------
# The relay process, over real sockets


@contextlib.contextmanager
def running_relay(connect_port: int, *args: str) -> Iterator[tuple[Child, int]]:
    command = [sys.executable, str(lossy_link.RELAY), "--listen", "127.0.0.1:0"]
    command += ["--connect", f"127.0.0.1:{connect_port}", *args]
    process = subprocess.Popen(
        command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1
    )
    relay = Child(process, "lossy relay")
    try:
        port = int(relay.expect(r"^listen 127\.0\.0\.1:(\d+)$", RELAY_TIMEOUT_S)[1])
        relay.expect(r"^ready$", RELAY_TIMEOUT_S)
        yield relay, port
    finally:
        relay.stop(signal.SIGINT, timeout_s=RELAY_TIMEOUT_S)


def udp_socket() -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(RELAY_TIMEOUT_S)
    return sock


def counters(relay: Child, direction: str) -> dict[str, int]:
    found = relay.expect(rf"^relay {direction} (.*)$", RELAY_TIMEOUT_S)[1].split()
    return {name: int(value) for name, value in zip(found[::2], found[1::2], strict=True)}


@pytest.mark.slow
def test_relay_process_relays_both_ways_and_prints_its_counters() -> None:
    with udp_socket() as vehicle, udp_socket() as gcs:
        with running_relay(gcs.getsockname()[1], "--delay-ms", "1-3") as (relay, port):
            for i in range(20):
                vehicle.sendto(b"v%d" % i, ("127.0.0.1", port))
            received = [gcs.recvfrom(100) for _ in range(20)]
            assert {data for data, _ in received} == {b"v%d" % i for i in range(20)}
            relay_side = received[0][1]  # the relay's connect-side socket
            assert relay_side[1] != port
            gcs.sendto(b"reply", relay_side)
            data, sender = vehicle.recvfrom(100)
            assert (data, sender) == (b"reply", ("127.0.0.1", port))
            with udp_socket() as stranger:  # not the connect address: not relayed
                stranger.sendto(b"intruder", relay_side)
                gcs.sendto(b"second", relay_side)
                assert vehicle.recvfrom(100)[0] == b"second"
        up, down = counters(relay, "vehicle>gcs"), counters(relay, "gcs>vehicle")
    assert (up["received"], up["delivered"], up["dropped"]) == (20, 20, 0)
    assert (down["received"], down["delivered"]) == (2, 2)


@pytest.mark.slow
def test_relay_process_drops_at_the_rate_set() -> None:
    with udp_socket() as vehicle, udp_socket() as gcs:
        gcs.settimeout(0.5)
        with running_relay(gcs.getsockname()[1], "--loss", "0.5", "--seed", "3") as (relay, port):
            for i in range(200):  # a burst the kernel's default receive buffer holds
                vehicle.sendto(b"%d" % i, ("127.0.0.1", port))
            got = 0
            with contextlib.suppress(TimeoutError):
                while True:
                    gcs.recvfrom(100)
                    got += 1
        up = counters(relay, "vehicle>gcs")
    assert up["received"] == 200
    assert up["delivered"] == got == 200 - up["dropped"]
    assert 70 <= up["dropped"] <= 130


# ---------------------------------------------------------------------------------------
# Transfers through the relay: must complete every time


@pytest.mark.slow
@pytest.mark.parametrize(("client", "rows"), [("pymavlink", 3), ("mission_client", 2)])
def test_transfers_survive_20_percent_loss(client: lossy_link.ClientName, rows: int) -> None:
    link = lossy_link.Link(loss=0.2, dup=0.01, reorder=0.02, delay_ms="1-10", seed=11)
    run = lossy_link.run_client(client, trials=2, items=100, link=link)
    assert len(run.series) == rows
    for s in run.series.values():
        assert len(s.seconds) == 2 and s.exact == 2, (s.transfer, s.errors)
        assert s.retries is not None and s.retries > 0, s  # the loss was felt
    up = re.search(r"received (\d+) dropped (\d+)", run.relay[0])
    assert up is not None and 0.15 < int(up[2]) / int(up[1]) < 0.25, run.relay
    lines = lossy_link.report([run], 100, link)
    assert sum(" 2/2 " in line and line.endswith("yes") for line in lines) == rows, lines


@pytest.mark.slow
def test_mavsdk_parameter_download_survives_20_percent_loss() -> None:
    pytest.importorskip("mavsdk")
    link = lossy_link.Link(loss=0.2, seed=12)
    run = lossy_link.run_client("mavsdk", 2, 10, link, transfers=["param download"])
    [params] = run.series.values()
    assert len(params.seconds) == 2 and params.exact == 2, params.errors
