"""Tests of mavlink_bridge.links.links: URL parsing, and every link kind over real sockets and ptys.

The links are exercised against real peers on 127.0.0.1 (ports from the kernel: links
are opened on port 0 and asked for ``local_address``) and a real pty for serial. Nothing
sleeps for a fixed time: every wait is for a condition, bounded by ``asyncio.wait_for``,
so a broken link fails the test within seconds instead of hanging it. A port that must
be free for a while ("nobody listening yet") is found by binding port 0 and closing.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import socket
import tty
from collections import defaultdict
from collections.abc import Awaitable, Callable, Coroutine, Iterator
from contextlib import contextmanager, suppress
from pathlib import Path
from typing import Any, TypeVar

import pytest
from hypothesis import given
from hypothesis import strategies as st

from mavlink_bridge.links.links import MAX_DATAGRAM_BYTES, LinkHub, LinkUrl, parse_url

T = TypeVar("T")
TIMEOUT_S = 5.0


def run(scenario: Coroutine[Any, Any, T]) -> T:
    return asyncio.run(asyncio.wait_for(scenario, 30.0))


async def bounded(awaitable: Awaitable[T]) -> T:
    return await asyncio.wait_for(awaitable, TIMEOUT_S)


async def poll_until(predicate: Callable[[], bool]) -> None:
    """For state no callback announces (a failed connection attempt): check, yield, repeat."""

    async def wait() -> None:
        while not predicate():
            await asyncio.sleep(0.001)

    await bounded(wait())


class Recorder:
    """What the hub reports, with a way to wait until it has reported something."""

    def __init__(self) -> None:
        self.data: defaultdict[str, bytearray] = defaultdict(bytearray)
        self.events: list[tuple[str, bool]] = []
        self._changed = asyncio.Event()

    def on_data(self, channel: str, data: bytes) -> None:
        assert (channel, True) in self.events, "data before its channel appeared"
        self.data[channel] += data
        self._changed.set()

    def on_channel(self, channel: str, up: bool) -> None:
        self.events.append((channel, up))
        self._changed.set()

    def ups(self) -> list[str]:
        return [name for name, up in self.events if up]

    async def until(self, predicate: Callable[[], bool]) -> None:
        async def wait() -> None:
            while not predicate():
                self._changed.clear()
                await self._changed.wait()

        await bounded(wait())


def udp_socket() -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    return sock


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
        return port


async def receive(sock: socket.socket) -> tuple[bytes, tuple[str, int]]:
    data, address = await bounded(asyncio.get_running_loop().sock_recvfrom(sock, 65536))
    return data, (address[0], address[1])


async def send_to(sock: socket.socket, data: bytes, address: tuple[str, int]) -> None:
    await bounded(asyncio.get_running_loop().sock_sendto(sock, data, address))


# -- URLs -------------------------------------------------------------------------------

ACCEPTED: list[tuple[str, LinkUrl, str]] = [
    (
        "udpout:127.0.0.1:14550",
        LinkUrl(kind="udpout", host="127.0.0.1", port=14550),
        "udpout:127.0.0.1:14550",
    ),
    ("udpin:0.0.0.0:14550", LinkUrl(kind="udpin", host="0.0.0.0", port=14550), ""),
    ("udp:0.0.0.0:14550", LinkUrl(kind="udpin", host="0.0.0.0", port=14550), "udpin:0.0.0.0:14550"),
    ("udpin::14550", LinkUrl(kind="udpin", host="0.0.0.0", port=14550), "udpin:0.0.0.0:14550"),
    ("udpin:127.0.0.1:0", LinkUrl(kind="udpin", host="127.0.0.1", port=0), ""),
    ("tcpin:0.0.0.0:5760", LinkUrl(kind="tcpin", host="0.0.0.0", port=5760), ""),
    ("tcpin:127.0.0.1:0", LinkUrl(kind="tcpin", host="127.0.0.1", port=0), ""),
    ("tcp:localhost:5760", LinkUrl(kind="tcp", host="localhost", port=5760), ""),
    ("TCP:gcs.local:5760", LinkUrl(kind="tcp", host="gcs.local", port=5760), "tcp:gcs.local:5760"),
    ("udpout:[::1]:14550", LinkUrl(kind="udpout", host="::1", port=14550), ""),
    ("  udpout:10.0.0.255:14550\n", LinkUrl(kind="udpout", host="10.0.0.255", port=14550), ""),
    (
        "serial:/dev/ttyACM0:57600",
        LinkUrl(kind="serial", device="/dev/ttyACM0", baud=57600, trusted=True),
        "serial:/dev/ttyACM0:57600",
    ),
    (
        "serial:/dev/ttyACM0",
        LinkUrl(kind="serial", device="/dev/ttyACM0", baud=115200, trusted=True),
        "serial:/dev/ttyACM0:115200",
    ),
    (
        "/dev/ttyACM0",
        LinkUrl(kind="serial", device="/dev/ttyACM0", baud=115200, trusted=True),
        "serial:/dev/ttyACM0:115200",
    ),
    (
        "/dev/ttyACM0:57600",
        LinkUrl(kind="serial", device="/dev/ttyACM0", baud=57600, trusted=True),
        "serial:/dev/ttyACM0:57600",
    ),
    (
        "/dev/ttyACM0,57600",
        LinkUrl(kind="serial", device="/dev/ttyACM0", baud=57600, trusted=True),
        "serial:/dev/ttyACM0:57600",
    ),
    (
        "/dev/serial/by-path/pci-0000:00:14.0-usb-0:1:1.0,921600",
        LinkUrl(
            kind="serial",
            device="/dev/serial/by-path/pci-0000:00:14.0-usb-0:1:1.0",
            baud=921600,
            trusted=True,
        ),
        "serial:/dev/serial/by-path/pci-0000:00:14.0-usb-0:1:1.0,921600",
    ),
    # MAVSDK's forms, as users paste them.
    (
        "udpin://0.0.0.0:14540",
        LinkUrl(kind="udpin", host="0.0.0.0", port=14540),
        "udpin:0.0.0.0:14540",
    ),
    ("udpin://:14540", LinkUrl(kind="udpin", host="0.0.0.0", port=14540), "udpin:0.0.0.0:14540"),
    (
        "udpout://192.168.1.10:14550",
        LinkUrl(kind="udpout", host="192.168.1.10", port=14550),
        "udpout:192.168.1.10:14550",
    ),
    (
        "tcpin://0.0.0.0:5760",
        LinkUrl(kind="tcpin", host="0.0.0.0", port=5760),
        "tcpin:0.0.0.0:5760",
    ),
    (
        "tcp://127.0.0.1:5760",
        LinkUrl(kind="tcp", host="127.0.0.1", port=5760),
        "tcp:127.0.0.1:5760",
    ),
    (
        "tcpout://127.0.0.1:5760",
        LinkUrl(kind="tcp", host="127.0.0.1", port=5760),
        "tcp:127.0.0.1:5760",
    ),
    (
        "serial:///dev/ttyUSB0:921600",
        LinkUrl(kind="serial", device="/dev/ttyUSB0", baud=921600, trusted=True),
        "serial:/dev/ttyUSB0:921600",
    ),
]


@pytest.mark.parametrize(("text", "expected", "canonical"), ACCEPTED, ids=[a[0] for a in ACCEPTED])
def test_parse_url_accepts(text: str, expected: LinkUrl, canonical: str) -> None:
    url = parse_url(text)
    assert url == expected
    assert str(url) == (canonical or text.strip())
    assert parse_url(str(url)) == url


# (text, what the message must say besides quoting the URL)
REFUSED: list[tuple[str, str]] = [
    ("", "empty"),
    ("udpout:127.0.0.1", "port is missing"),
    ("udpout:127.0.0.1:", "port is missing"),
    ("tcp://127.0.0.1", "port is missing"),
    ("udpout:127.0.0.1:0", "outside 1..65535"),
    ("tcp:127.0.0.1:0", "outside 1..65535"),
    ("udpout:127.0.0.1:65536", "outside 1..65535"),
    ("udpin:0.0.0.0:70000", "outside 0..65535"),
    ("tcpin:0.0.0.0:99999", "outside 0..65535"),
    ("udpout:127.0.0.1:14550x", "not a number"),
    ("udpout:127.0.0.1:-1", "not a number"),
    ("udpout::14550", "needs a host"),
    ("tcp://:5760", "needs a host"),
    ("udpout:::1:14550", "brackets"),
    ("udpout:my host:14550", "not a host"),
    ("http://example.com:80", "unknown scheme 'http'"),
    ("udpbcast:0.0.0.0:14550", "unknown scheme"),
    ("ttyACM0", "no scheme"),
    ("serial:/dev/ttyACM0:fast", "not a whole number"),
    ("/dev/ttyACM0,57k6", "not a whole number"),
    ("/dev/ttyACM0:", "baud rate after the device is missing"),
    ("/dev/ttyACM0:0", "must be positive"),
    ("serial:", "device is missing"),
    ("serial::57600", "device is missing"),
    ("tcpin:0.0.0.0:5760?trusted=maybe", "trusted='maybe'"),
    ("tcpin:0.0.0.0:5760?secure", "unknown option 'secure'"),
    ("tcpin:0.0.0.0:5760?max_clients=0", "1..65535"),
    ("tcpin:0.0.0.0:5760?max_clients=many", "whole number"),
    ("udpout:127.0.0.1:14550?max_clients=2", "max_clients is for udpin and tcpin"),
    ("tcpin:0.0.0.0:5760?trusted&trusted=no", "given twice"),
]


@pytest.mark.parametrize(("text", "problem"), REFUSED, ids=[r[0] or "<empty>" for r in REFUSED])
def test_parse_url_refuses_with_a_clear_message(text: str, problem: str) -> None:
    with pytest.raises(ValueError) as caught:
        parse_url(text)
    message = str(caught.value)
    assert repr(text) in message
    assert problem in message
    assert "accepted forms: udpout:HOST:PORT" in message
    assert "udpin://" in message


@pytest.mark.slow
@given(st.text(max_size=40))
def test_parse_url_of_any_text_is_a_url_or_a_value_error(text: str) -> None:
    try:
        url = parse_url(text)
    except ValueError:
        return
    assert parse_url(str(url)) == url


@pytest.mark.parametrize(
    "fields",
    [
        {"kind": "udpout", "host": "127.0.0.1", "port": 0},
        {"kind": "tcp", "host": "", "port": 5760},
        {"kind": "udpin", "host": "0.0.0.0", "port": 65536},
        {"kind": "serial", "device": "/dev/ttyACM0", "baud": 0},
        {"kind": "serial", "device": "", "baud": 57600},
        {"kind": "ftp", "host": "x", "port": 21},
        {"kind": "tcp", "host": "x", "port": 21, "max_clients": 2},
        {"kind": "tcpin", "host": "x", "port": 21, "max_clients": 0},
    ],
)
def test_link_url_refuses_bad_fields(fields: dict[str, Any]) -> None:
    with pytest.raises(ValueError, match="bad LinkUrl"):
        LinkUrl(**fields)


def test_hub_refuses_bad_settings() -> None:
    for settings in ({"max_buffer_bytes": 0}, {"retry_period_s": 0.0}, {"max_clients": 0}):
        with pytest.raises(ValueError):
            LinkHub(lambda c, d: None, **settings)


# -- UDP --------------------------------------------------------------------------------


def test_udpout_sends_to_its_peer_and_takes_replies_from_anywhere() -> None:
    async def scenario() -> None:
        rec = Recorder()
        hub = LinkHub(rec.on_data, rec.on_channel)
        gcs, other = udp_socket(), udp_socket()
        port = gcs.getsockname()[1]
        name = await hub.open(parse_url(f"udpout:127.0.0.1:{port}"))
        assert name == f"udpout:127.0.0.1:{port}"
        assert rec.events == [(name, True)]  # present before anything was heard
        assert hub.channels == (name,)

        assert hub.send(name, b"heartbeat")
        data, source = await receive(gcs)
        assert data == b"heartbeat"
        assert source[1] == hub.local_address(name)[1]

        await send_to(gcs, b"reply", source)  # QGC answers the source port
        await rec.until(lambda: rec.data[name] == b"reply")
        await send_to(other, b"+other", source)
        await rec.until(lambda: rec.data[name] == b"reply+other")

        stats = hub.stats()[name]
        assert (stats.bytes_out, stats.sends, stats.bytes_in, stats.chunks_in) == (9, 1, 11, 2)
        await hub.close()
        assert rec.events == [(name, True), (name, False)]
        assert not hub.channels
        assert not hub.send(name, b"late")
        assert hub.unknown_channel_sends == 1
        gcs.close()
        other.close()

    run(scenario())


def test_udpout_keeps_sending_while_nobody_listens() -> None:
    async def scenario() -> None:
        rec = Recorder()
        hub = LinkHub(rec.on_data, rec.on_channel)
        port = free_port(socket.SOCK_DGRAM)
        name = await hub.open(parse_url(f"udpout:127.0.0.1:{port}"))
        for _ in range(5):
            # Each may draw an ICMP port unreachable; let the loop handle any of them.
            assert hub.send(name, b"lost")
            await asyncio.sleep(0)
        gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        gcs.bind(("127.0.0.1", port))
        gcs.setblocking(False)
        assert hub.channels == (name,)
        assert hub.send(name, b"heard")
        assert (await receive(gcs))[0] == b"heard"
        assert rec.events == [(name, True)]
        await hub.close()
        gcs.close()

    run(scenario())


def test_udp_sends_of_one_loop_turn_share_datagrams_whole_and_in_order() -> None:
    async def scenario() -> None:
        rec = Recorder()
        hub = LinkHub(rec.on_data, rec.on_channel)
        gcs = udp_socket()
        name = await hub.open(parse_url(f"udpout:127.0.0.1:{gcs.getsockname()[1]}"))
        # 30 frames of 109 bytes (a LOG_DATA's size), each its own send, then one too big
        # for a datagram of its own, then a small one: all in one turn of the loop.
        frames = [bytes([i]) * 109 for i in range(30)]
        big = b"B" * (MAX_DATAGRAM_BYTES + 100)
        for frame in [*frames, big, b"tail"]:
            assert hub.send(name, frame)
        assert hub.stats()[name].buffered_bytes > 0  # pending until the loop turns
        received = [(await receive(gcs))[0] for _ in range(5)]
        per = MAX_DATAGRAM_BYTES // 109
        assert received == [
            b"".join(frames[:per]),
            b"".join(frames[per : 2 * per]),
            b"".join(frames[2 * per :]),
            big,
            b"tail",
        ]
        assert all(len(d) <= MAX_DATAGRAM_BYTES for d in received if d != big)
        stats = hub.stats()[name]
        assert (stats.sends, stats.buffered_bytes, stats.sends_dropped) == (32, 0, 0)
        # A later send is a datagram of its own: nothing waits for company.
        assert hub.send(name, b"alone")
        assert (await receive(gcs))[0] == b"alone"
        await hub.close()
        gcs.close()

    run(scenario())


def test_udp_sends_pending_when_the_link_closes_still_go() -> None:
    async def scenario() -> None:
        rec = Recorder()
        hub = LinkHub(rec.on_data, rec.on_channel)
        gcs = udp_socket()
        name = await hub.open(parse_url(f"udpout:127.0.0.1:{gcs.getsockname()[1]}"))
        assert hub.send(name, b"last") and hub.send(name, b"words")
        await hub.close()
        assert (await receive(gcs))[0] == b"lastwords"
        gcs.close()

    run(scenario())


def test_udpin_answers_each_peer_on_its_own_address() -> None:
    async def scenario() -> None:
        rec = Recorder()
        hub = LinkHub(rec.on_data, rec.on_channel)
        name = await hub.open(parse_url("udpin:127.0.0.1:0"))
        address = hub.local_address(name)
        assert address[0] == "127.0.0.1" and address[1] != 0
        assert name == f"udpin:127.0.0.1:{address[1]}"
        assert hub.channels == ()

        qgc, mavproxy = udp_socket(), udp_socket()
        await send_to(qgc, b"from-qgc", address)
        await send_to(mavproxy, b"from-mavproxy", address)
        qgc_channel = f"{name}<127.0.0.1:{qgc.getsockname()[1]}"
        mavproxy_channel = f"{name}<127.0.0.1:{mavproxy.getsockname()[1]}"
        await rec.until(lambda: len(rec.data) == 2)
        assert rec.data == {qgc_channel: b"from-qgc", mavproxy_channel: b"from-mavproxy"}
        assert rec.events == [(qgc_channel, True), (mavproxy_channel, True)]

        assert hub.send(mavproxy_channel, b"to-mavproxy")
        assert hub.send(qgc_channel, b"to-qgc")
        assert (await receive(qgc)) == (b"to-qgc", address)
        assert (await receive(mavproxy)) == (b"to-mavproxy", address)

        await hub.close()
        assert set(rec.events[2:]) == {(mavproxy_channel, False), (qgc_channel, False)}
        assert len(rec.events) == 4
        qgc.close()
        mavproxy.close()

    run(scenario())


def test_udpin_keeps_max_clients_peers_forgetting_the_least_recently_heard() -> None:
    async def scenario() -> None:
        rec = Recorder()
        # Silent for 0 s is enough here, so that the order of hearing alone decides.
        hub = LinkHub(rec.on_data, rec.on_channel, idle_evict_s=0.0)
        name = await hub.open(parse_url("udpin:127.0.0.1:0?max_clients=4"))
        address = hub.local_address(name)
        peers = [udp_socket() for _ in range(5)]
        channels = [f"{name}<127.0.0.1:{p.getsockname()[1]}" for p in peers]
        for peer in peers[:4]:
            await send_to(peer, b"x", address)
        await rec.until(lambda: len(hub.channels) == 4)
        await send_to(peers[0], b"y", address)  # peer 1 is now the least recently heard
        await rec.until(lambda: rec.data[channels[0]] == b"xy")
        await send_to(peers[4], b"z", address)
        await rec.until(lambda: (channels[4], True) in rec.events)
        assert rec.events[-2:] == [(channels[1], False), (channels[4], True)]
        assert set(hub.channels) == set(channels) - {channels[1]}
        assert not hub.send(channels[1], b"gone")
        stats = hub.link_stats()[name]
        assert (stats.clients, stats.max_clients, stats.forgotten, stats.refused) == (4, 4, 1, 0)

        await send_to(peers[1], b"back", address)  # a forgotten peer comes back as new
        await rec.until(lambda: rec.events[-1] == (channels[1], True))
        assert rec.events[-2] == (channels[2], False)
        await hub.close()
        for peer in peers:
            peer.close()

    run(scenario())


def test_a_full_udpin_keeps_the_peers_it_hears_and_ignores_new_addresses(
    caplog: pytest.LogCaptureFixture,
) -> None:
    async def scenario() -> None:
        rec = Recorder()
        hub = LinkHub(rec.on_data, rec.on_channel, max_clients=2)  # the hub's bound
        name = await hub.open(parse_url("udpin:127.0.0.1:0"))
        address = hub.local_address(name)
        served = [udp_socket() for _ in range(2)]
        for peer in served:
            await send_to(peer, b"hb", address)
        await rec.until(lambda: len(rec.ups()) == 2)
        spoofers = [udp_socket() for _ in range(20)]
        for peer in spoofers:
            await send_to(peer, b"x", address)
        await send_to(served[0], b"hb", address)  # heard after every spoofed datagram
        first = f"{name}<127.0.0.1:{served[0].getsockname()[1]}"
        await rec.until(lambda: rec.data[first] == b"hbhb")
        assert len(rec.ups()) == 2 and len(hub.channels) == 2  # nobody pushed out
        stats = hub.link_stats()[name]
        assert (stats.clients, stats.refused, stats.forgotten) == (2, 20, 0)
        refusals = [r for r in caplog.records if "ignoring new ones" in r.getMessage()]
        assert len(refusals) == 1
        await hub.close()
        for peer in served + spoofers:
            peer.close()

    with caplog.at_level("WARNING", logger="mavlink_bridge.links.links"):
        run(scenario())


# -- TCP --------------------------------------------------------------------------------


def test_tcpin_serves_two_clients_and_forgets_the_one_that_leaves() -> None:
    async def scenario() -> None:
        rec = Recorder()
        hub = LinkHub(rec.on_data, rec.on_channel)
        name = await hub.open(parse_url("tcpin:127.0.0.1:0"))
        host, port = hub.local_address(name)
        assert name == f"tcpin:127.0.0.1:{port}"

        reader1, writer1 = await bounded(asyncio.open_connection(host, port))
        reader2, writer2 = await bounded(asyncio.open_connection(host, port))
        channel1 = f"{name}<127.0.0.1:{writer1.get_extra_info('sockname')[1]}"
        channel2 = f"{name}<127.0.0.1:{writer2.get_extra_info('sockname')[1]}"
        writer1.write(b"hello-1")
        writer2.write(b"hello-2")
        await rec.until(lambda: rec.data[channel1] == b"hello-1")
        await rec.until(lambda: rec.data[channel2] == b"hello-2")
        assert set(hub.channels) == {channel1, channel2}

        assert hub.send(channel1, b"one")
        assert hub.send(channel2, b"two")
        assert await bounded(reader1.readexactly(3)) == b"one"
        assert await bounded(reader2.readexactly(3)) == b"two"

        writer1.close()
        await rec.until(lambda: (channel1, False) in rec.events)
        assert hub.channels == (channel2,)
        assert not hub.send(channel1, b"gone")
        assert hub.send(channel2, b"still")
        assert await bounded(reader2.readexactly(5)) == b"still"

        await hub.close()
        assert rec.events[-1] == (channel2, False)
        assert await bounded(reader2.read()) == b""  # the hub hung up
        writer2.close()

    run(scenario())


def test_tcp_client_connects_when_the_server_appears_and_reconnects() -> None:
    async def scenario() -> None:
        rec = Recorder()
        hub = LinkHub(rec.on_data, rec.on_channel, retry_period_s=0.01)
        port = free_port()
        name = await hub.open(parse_url(f"tcp:127.0.0.1:{port}"))
        assert name == f"tcp:127.0.0.1:{port}"
        await poll_until(lambda: hub.failed_attempts(name) >= 2)  # nobody listening yet
        assert hub.channels == ()
        with pytest.raises(ValueError, match="not connected"):
            hub.local_address(name)

        accepted: asyncio.Queue[tuple[asyncio.StreamReader, asyncio.StreamWriter]]
        accepted = asyncio.Queue()

        async def on_client(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
            await accepted.put((reader, writer))

        server = await asyncio.start_server(on_client, "127.0.0.1", port)
        reader, writer = await bounded(accepted.get())
        await rec.until(lambda: hub.channels == (name,))
        assert hub.local_address(name) == writer.get_extra_info("peername")[:2]
        writer.write(b"ping")
        await rec.until(lambda: rec.data[name] == b"ping")
        assert hub.send(name, b"pong")
        assert await bounded(reader.readexactly(4)) == b"pong"

        writer.close()  # the ground station drops the connection
        reader, writer = await bounded(accepted.get())
        await rec.until(lambda: rec.events == [(name, True), (name, False), (name, True)])
        assert hub.send(name, b"again")
        assert await bounded(reader.readexactly(5)) == b"again"

        await hub.close()
        assert rec.events[-1] == (name, False)
        assert await bounded(reader.read()) == b""
        writer.close()
        server.close()
        await server.wait_closed()

    run(scenario())


def test_a_peer_that_never_reads_makes_send_refuse_instead_of_block() -> None:
    async def scenario() -> None:
        rec = Recorder()
        limit = 64 * 1024
        hub = LinkHub(rec.on_data, rec.on_channel, max_buffer_bytes=limit)
        name = await hub.open(parse_url("tcpin:127.0.0.1:0"))
        loop = asyncio.get_running_loop()
        client = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        client.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        client.setblocking(False)
        await bounded(loop.sock_connect(client, hub.local_address(name)))
        await rec.until(lambda: len(hub.channels) == 1)
        (channel,) = hub.channels

        chunk = b"m" * 4096
        accepted = 0
        while hub.send(channel, chunk):  # the kernel's buffers fill, then ours
            accepted += 1
            assert accepted < 16 * 1024, "64 MiB accepted by a peer that never reads"
        stats = hub.stats()[channel]
        assert stats.sends == accepted
        assert stats.sends_dropped == 1 and stats.bytes_dropped == len(chunk)
        assert limit - len(chunk) < stats.buffered_bytes <= limit
        assert hub.room(channel) == limit - stats.buffered_bytes < len(chunk)
        assert not hub.send(channel, chunk)
        assert hub.stats()[channel].sends_dropped == 2

        # Once the peer reads, the buffer drains and sends are taken again.
        received = 0
        while received < accepted * len(chunk):
            data = await bounded(loop.sock_recv(client, 1 << 20))
            assert data
            received += len(data)
        assert received == accepted * len(chunk)
        assert hub.stats()[channel].buffered_bytes == 0
        assert hub.room(channel) == limit
        assert hub.room("no such channel") == 0
        assert hub.send(channel, b"ok")
        assert await bounded(loop.sock_recv(client, 16)) == b"ok"
        await hub.close()
        assert hub.room(channel) == 0
        client.close()

    run(scenario())


def test_port_in_use_is_a_clear_oserror() -> None:
    async def scenario() -> None:
        hub = LinkHub(lambda c, d: None)
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as holder:
            holder.bind(("127.0.0.1", 0))
            holder.listen()
            port = holder.getsockname()[1]
            with pytest.raises(OSError) as caught:
                await hub.open(parse_url(f"tcpin:127.0.0.1:{port}"))
            assert f"cannot open tcpin:127.0.0.1:{port}" in str(caught.value)
            assert "in use" in str(caught.value)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as holder:
            holder.bind(("127.0.0.1", 0))
            port = holder.getsockname()[1]
            with pytest.raises(OSError, match=f"cannot open udpin:127.0.0.1:{port}.*in use"):
                await hub.open(parse_url(f"udpin:127.0.0.1:{port}"))
        assert hub.links == ()
        await hub.close()

    run(scenario())


def test_the_same_link_cannot_be_opened_twice() -> None:
    async def scenario() -> None:
        hub = LinkHub(lambda c, d: None)
        url = parse_url(f"udpout:127.0.0.1:{free_port(socket.SOCK_DGRAM)}")
        await hub.open(url)
        with pytest.raises(ValueError, match="already open"):
            await hub.open(url)
        await hub.close()
        with pytest.raises(RuntimeError, match="closed"):
            await hub.open(url)

    run(scenario())


def test_a_raising_callback_is_counted_and_does_not_close_the_link() -> None:
    async def scenario() -> None:
        received: list[bytes] = []

        def on_data(channel: str, data: bytes) -> None:
            received.append(data)
            if len(received) == 1:
                raise RuntimeError("runner bug")

        def on_channel(channel: str, up: bool) -> None:
            raise RuntimeError("runner bug")

        hub = LinkHub(on_data, on_channel)
        name = await hub.open(parse_url("tcpin:127.0.0.1:0"))
        reader, writer = await bounded(asyncio.open_connection(*hub.local_address(name)))
        writer.write(b"first")
        await poll_until(lambda: received == [b"first"])
        writer.write(b"second")
        await poll_until(lambda: len(received) == 2)
        assert received == [b"first", b"second"]
        assert hub.callback_errors == 2  # on_channel(up) and the first on_data
        (channel,) = hub.channels
        assert hub.send(channel, b"alive")
        assert await bounded(reader.readexactly(5)) == b"alive"
        await hub.close()
        writer.close()

    run(scenario())


# -- Serial -----------------------------------------------------------------------------


@contextmanager
def pty_pair() -> Iterator[tuple[int, str]]:
    """A pty: the master fd (the test plays the board) and the slave's device path."""
    master, slave = os.openpty()
    tty.setraw(slave)
    os.set_blocking(master, False)
    try:
        yield master, os.ttyname(slave)
    finally:
        for fd in (master, slave):
            with suppress(OSError):
                os.close(fd)


async def read_fd(fd: int, size: int) -> bytes:
    """Read exactly ``size`` bytes from a non-blocking fd, through the event loop."""
    loop = asyncio.get_running_loop()
    data = bytearray()
    readable = asyncio.Event()
    loop.add_reader(fd, readable.set)
    try:
        while len(data) < size:
            await bounded(readable.wait())
            readable.clear()
            with suppress(BlockingIOError):
                data += os.read(fd, size - len(data))
    finally:
        loop.remove_reader(fd)
    return bytes(data)


def test_serial_over_a_pty_both_ways() -> None:
    async def scenario() -> None:
        rec = Recorder()
        hub = LinkHub(rec.on_data, rec.on_channel)
        with pty_pair() as (master, device):
            name = await hub.open(parse_url(f"serial:{device}:57600"))
            assert name == f"serial:{device}:57600"
            assert rec.events == [(name, True)]
            with pytest.raises(ValueError, match="no socket address"):
                hub.local_address(name)

            os.write(master, b"from the board")
            await rec.until(lambda: rec.data[name] == b"from the board")
            assert hub.send(name, b"to the board")
            assert await read_fd(master, 12) == b"to the board"

            # More than the pty holds at once: the rest waits in our buffer, in order.
            big = bytes(range(256)) * 256
            assert hub.send(name, big)
            assert await read_fd(master, len(big)) == big
            assert hub.stats()[name].bytes_out == 12 + len(big)
            await hub.close()
            assert rec.events == [(name, True), (name, False)]

    run(scenario())


def test_serial_device_that_disappears_is_reopened(tmp_path: Path) -> None:
    async def scenario() -> None:
        rec = Recorder()
        hub = LinkHub(rec.on_data, rec.on_channel, retry_period_s=0.01)
        device = tmp_path / "ttyBOARD"  # a udev-style symlink we can repoint
        with pty_pair() as (master, first):
            device.symlink_to(first)
            name = await hub.open(parse_url(f"{device},115200"))
            os.write(master, b"a")
            await rec.until(lambda: rec.data[name] == b"a")
            os.close(master)  # unplugged: the device hangs up
            await rec.until(lambda: rec.events == [(name, True), (name, False)])
            assert hub.channels == ()
            assert not hub.send(name, b"nobody")
        with pty_pair() as (master, second):
            replacement = tmp_path / "new"
            replacement.symlink_to(second)
            replacement.replace(device)
            await rec.until(lambda: rec.events[-1] == (name, True))
            os.write(master, b"b")
            await rec.until(lambda: rec.data[name] == b"ab")
            assert hub.send(name, b"hi")
            assert await read_fd(master, 2) == b"hi"
            await hub.close()
        assert rec.events == [(name, True), (name, False), (name, True), (name, False)]

    run(scenario())


def test_a_missing_serial_device_is_a_clear_oserror(tmp_path: Path) -> None:
    async def scenario() -> None:
        hub = LinkHub(lambda c, d: None)
        device = tmp_path / "ttyNOPE"
        with pytest.raises(OSError, match=f"cannot open serial:{device}:115200"):
            await hub.open(parse_url(str(device)))
        assert hub.links == ()
        await hub.close()

    run(scenario())


# -- Bounds: clients, reaping, the I/O budget, trust -------------------------------------


async def refused_at_once(host: str, port: int) -> bool:
    """Connect and read: True if the server closed the connection without a byte."""
    try:
        reader, writer = await bounded(asyncio.open_connection(host, port))
    except ConnectionResetError:
        return True  # reset before this side even saw the connection complete
    try:
        data = await bounded(reader.read(1))
    except ConnectionResetError:
        data = b""
    finally:
        writer.close()
    return data == b""


def test_tcpin_refuses_connections_beyond_max_clients_at_once_and_logs_once(
    caplog: pytest.LogCaptureFixture,
) -> None:
    async def scenario() -> None:
        rec = Recorder()
        hub = LinkHub(rec.on_data, rec.on_channel, max_clients=2)
        name = await hub.open(parse_url("tcpin:127.0.0.1:0"))
        host, port = hub.local_address(name)
        held = [await bounded(asyncio.open_connection(host, port)) for _ in range(2)]
        await rec.until(lambda: len(hub.channels) == 2)

        for _ in range(5):
            assert await refused_at_once(host, port)
        stats = hub.link_stats()[name]
        assert (stats.clients, stats.max_clients, stats.refused) == (2, 2, 5)
        assert hub.refused == 5
        assert len(rec.ups()) == 2  # a refused connection never became a channel
        refusals = [r for r in caplog.records if "refusing new connections" in r.getMessage()]
        assert len(refusals) == 1, [r.getMessage() for r in refusals]

        # A slot that frees is taken by the next connection.
        _, writer = held.pop()
        writer.close()
        await rec.until(lambda: len(hub.channels) == 1)
        reader3, writer3 = await bounded(asyncio.open_connection(host, port))
        await rec.until(lambda: len(hub.channels) == 2)
        newest = hub.channels[-1]
        assert hub.send(newest, b"welcome")
        assert await bounded(reader3.readexactly(7)) == b"welcome"

        await hub.close()
        assert hub.refused == 5  # kept after close, for the run's summary
        for _, w in [*held, (reader3, writer3)]:
            w.close()

    with caplog.at_level("WARNING", logger="mavlink_bridge.links.links"):
        run(scenario())


def test_a_full_tcpin_gives_the_place_of_the_client_silent_the_longest_to_a_new_one() -> None:
    async def scenario() -> None:
        rec = Recorder()
        # Silent for 0 s is enough here, so that the order of silence alone decides.
        hub = LinkHub(rec.on_data, rec.on_channel, max_clients=2, idle_evict_s=0.0)
        name = await hub.open(parse_url("tcpin:127.0.0.1:0"))
        host, port = hub.local_address(name)
        mute_reader, mute = await bounded(asyncio.open_connection(host, port))
        await rec.until(lambda: len(hub.channels) == 1)
        mute_channel = hub.channels[0]
        _, talker = await bounded(asyncio.open_connection(host, port))
        talker_channel = f"{name}<127.0.0.1:{talker.get_extra_info('sockname')[1]}"
        talker.write(b"hb")
        await rec.until(lambda: rec.data[talker_channel] == b"hb")

        reader3, writer3 = await bounded(asyncio.open_connection(host, port))
        await rec.until(lambda: (mute_channel, False) in rec.events and len(hub.channels) == 2)
        assert talker_channel in hub.channels and mute_channel not in hub.channels
        stats = hub.link_stats()[name]
        assert (stats.clients, stats.refused, stats.forgotten) == (2, 0, 1)
        with contextlib.suppress(ConnectionResetError):
            assert await bounded(mute_reader.read()) == b""  # closed on the silent one
        newest = next(c for c in hub.channels if c != talker_channel)
        assert hub.send(newest, b"welcome")
        assert await bounded(reader3.readexactly(7)) == b"welcome"
        await hub.close()
        for w in (mute, talker, writer3):
            w.close()

    run(scenario())


def test_tcpin_max_clients_from_the_url_wins_over_the_hubs() -> None:
    async def scenario() -> None:
        rec = Recorder()
        hub = LinkHub(rec.on_data, rec.on_channel, max_clients=5)
        name = await hub.open(parse_url("tcpin:127.0.0.1:0?max_clients=1"))
        host, port = hub.local_address(name)
        _, writer = await bounded(asyncio.open_connection(host, port))
        await rec.until(lambda: len(hub.channels) == 1)
        assert await refused_at_once(host, port)
        assert hub.link_stats()[name].refused == 1
        await hub.close()
        writer.close()

    run(scenario())


def test_a_peer_that_closes_is_reaped_at_once_with_our_side_closed() -> None:
    async def scenario() -> None:
        rec = Recorder()
        hub = LinkHub(rec.on_data, rec.on_channel)
        name = await hub.open(parse_url("tcpin:127.0.0.1:0"))
        host, port = hub.local_address(name)
        reader, writer = await bounded(asyncio.open_connection(host, port))
        channel = f"{name}<127.0.0.1:{writer.get_extra_info('sockname')[1]}"
        await rec.until(lambda: channel in hub.channels)
        writer.write_eof()  # the peer is done sending, as a closing client is
        await rec.until(lambda: (channel, False) in rec.events)
        assert hub.link_stats()[name].clients == 0
        # Our side closed too (no CLOSE-WAIT): the peer reads the end of the stream.
        assert await bounded(reader.read()) == b""
        writer.close()
        await hub.close()

    run(scenario())


def test_a_storm_of_connections_leaves_the_other_link_answering() -> None:
    async def scenario() -> None:
        rec = Recorder()
        hub = LinkHub(rec.on_data, rec.on_channel, max_clients=4)
        tcp = await hub.open(parse_url("tcpin:127.0.0.1:0"))
        udp = await hub.open(parse_url("udpin:127.0.0.1:0"))
        host, port = hub.local_address(tcp)
        loop = asyncio.get_running_loop()
        socks = []
        for _ in range(200):
            sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            sock.setblocking(False)
            socks.append(sock)
            with suppress(ConnectionResetError):  # refused before it saw itself connected
                await bounded(loop.sock_connect(sock, (host, port)))
        await rec.until(lambda: hub.link_stats()[tcp].refused == 196)
        assert hub.link_stats()[tcp].clients == 4
        # The UDP link answers in the middle of it.
        peer = udp_socket()
        await send_to(peer, b"ping", hub.local_address(udp))
        await rec.until(lambda: any(c.startswith(udp) for c in hub.channels))
        channel = next(c for c in hub.channels if c.startswith(udp))
        assert hub.send(channel, b"pong")
        assert (await receive(peer))[0] == b"pong"
        for sock in socks:
            sock.close()
        # Every held one is reaped: its channel goes, then its transport.
        await rec.until(lambda: sum(1 for c, up in rec.events if c.startswith(tcp) and not up) == 4)
        await poll_until(lambda: hub.link_stats()[tcp].clients == 0)
        await hub.close()
        peer.close()

    run(scenario())


def test_a_stream_past_the_cycles_io_budget_waits_for_the_next_cycle() -> None:
    async def scenario() -> None:
        rec = Recorder()
        hub = LinkHub(rec.on_data, rec.on_channel, io_budget_s=1e-9)
        tcp = await hub.open(parse_url("tcpin:127.0.0.1:0"))
        udp = await hub.open(parse_url("udpin:127.0.0.1:0"))
        host, port = hub.local_address(tcp)
        _, writer = await bounded(asyncio.open_connection(host, port))
        writer.write(b"a")
        await rec.until(lambda: any(d == b"a" for d in rec.data.values()))
        assert hub.io_pauses == 1  # the budget is spent: the stream is paused
        writer.write(b"b")
        await bounded(writer.drain())
        # A datagram after it, through the same event loop: once it is in, the loop has
        # had its chance to read the "b" too, and did not.
        peer = udp_socket()
        await send_to(peer, b"probe", hub.local_address(udp))
        await rec.until(lambda: any(c.startswith(udp) for c in rec.data))
        stream = next(c for c in rec.data if c.startswith(tcp))
        assert rec.data[stream] == b"a"
        hub.begin_cycle()
        await rec.until(lambda: rec.data[stream] == b"ab")
        writer.close()
        peer.close()
        await hub.close()

    run(scenario())


class StepClock:
    """A ``time`` stand-in for the links module whose ``perf_counter`` moves when told."""

    def __init__(self) -> None:
        self.now = 0.0

    def perf_counter(self) -> float:
        return self.now


def test_cycles_run_inside_on_data_are_not_charged_to_the_io_budget(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # The runner runs the cycles that are due before bytes it is handed (a batch of
    # them); it begins the cycle budget again after them, so only the bytes' own
    # handling counts. Without that a batch would pause a TCP ground station until the
    # next batch, and its request would wait behind a retry the vehicle sends meanwhile.
    from mavlink_bridge.links import links as links_module

    clock = StepClock()
    monkeypatch.setattr(links_module, "time", clock)

    async def scenario(cycles_inside: bool) -> int:
        rec = Recorder()
        hub: LinkHub

        def on_data(channel: str, data: bytes) -> None:
            clock.now += 1.0  # the cycles' time
            if cycles_inside:
                hub.begin_cycle()
            clock.now += 1e-6  # the bytes' own
            rec.on_data(channel, data)

        hub = LinkHub(on_data, rec.on_channel, io_budget_s=0.01)
        tcp = await hub.open(parse_url("tcpin:127.0.0.1:0"))
        _, writer = await bounded(asyncio.open_connection(*hub.local_address(tcp)))
        writer.write(b"a")
        await rec.until(lambda: any(d == b"a" for d in rec.data.values()))
        writer.close()
        await hub.close()
        return hub.io_pauses

    assert run(scenario(cycles_inside=True)) == 0
    assert run(scenario(cycles_inside=False)) == 1  # the control: an on_data that long


def test_is_trusted_follows_the_links_url() -> None:
    async def scenario() -> None:
        rec = Recorder()
        hub = LinkHub(rec.on_data, rec.on_channel)
        trusted = await hub.open(parse_url("udpin:127.0.0.1:0?trusted"))
        plain = await hub.open(parse_url("udpin:127.0.0.1:0"))
        out = await hub.open(parse_url("udpout:127.0.0.1:9?trusted"))
        peer = udp_socket()
        await send_to(peer, b"x", hub.local_address(trusted))
        await send_to(peer, b"y", hub.local_address(plain))
        await rec.until(lambda: len(rec.ups()) == 3)
        by_link = {c.split("<")[0]: c for c in hub.channels}
        assert hub.is_trusted(by_link[trusted])
        assert not hub.is_trusted(by_link[plain])
        assert hub.is_trusted(out)
        assert not hub.is_trusted("udpin:127.0.0.1:1<127.0.0.1:2")  # unknown: not trusted
        await hub.close()
        assert not hub.is_trusted(out)  # gone: not trusted
        peer.close()

    run(scenario())


def test_serial_links_are_trusted_unless_the_url_says_no() -> None:
    assert parse_url("/dev/ttyACM0").trusted
    assert not parse_url("/dev/ttyACM0?trusted=no").trusted
    assert not parse_url("udpin:0.0.0.0:14550").trusted
    assert parse_url("tcpin:0.0.0.0:5760?trusted").trusted
