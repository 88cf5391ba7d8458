"""MAVLink links: UDP, TCP and serial ports turned into named channels of bytes.

With the asyncio runner, the only code of the vehicle that touches sockets and serial
ports; it knows nothing of MAVLink. :func:`parse_url` reads a link URL
(``udpout:``, ``udpin:``, ``tcpin:``, ``tcp:``, ``serial:``, with ``?trusted`` and
``?max_clients=N``); :class:`LinkHub` opens the links, delivers each peer's bytes as
a named channel (``on_data``, ``on_channel``), sends without ever blocking, and bounds
what the links cost each control cycle (:meth:`LinkHub.begin_cycle`).

See docs/architecture.md, the links.
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import logging
import math
import os
import re
import socket
import struct
import time
from collections import OrderedDict
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any, Literal, cast

import serial

__all__ = [
    "DEFAULT_BAUD",
    "DEFAULT_MAX_CLIENTS",
    "MAX_DATAGRAM_BYTES",
    "ChannelStats",
    "LinkHub",
    "LinkKind",
    "LinkStats",
    "LinkUrl",
    "parse_url",
]

_log = logging.getLogger(__name__)

LinkKind = Literal["udpout", "udpin", "tcpin", "tcp", "serial"]

DEFAULT_BAUD = 115200
"""The baud rate of a serial URL that names none."""

DEFAULT_MAX_CLIENTS = 8
"""Peers a listening link (tcpin, udpin) serves at once unless told otherwise: a
vehicle has a ground station or two, a companion computer and a script, not hundreds."""
CONNECT_TIMEOUT_S = 5.0
"""How long a TCP client waits for one connection attempt before retrying."""
ACCEPT_BATCH = 32
"""Connections a TCP server takes from the kernel's queue per wake of the event loop."""
LISTEN_BACKLOG = 64
REFUSAL_QUIET_S = 5.0
"""A burst of refused connections ends after this long without one (then the next
refusal is logged again)."""
IDLE_EVICT_S = 5.0
"""A TCP client that has sent nothing for this long gives its place to a new connection
when the link is full."""
ACCEPT_PAUSE_S = 0.1
"""How long a TCP server stops accepting when the process is out of file descriptors
(the listening socket stays readable, so accepting again at once would spin)."""
MAX_DATAGRAM_BYTES = 1400
"""The most a UDP channel puts in one datagram: what is sent in one turn of the event
loop is joined, a send never split, so that a burst (a log download, a parameter list)
costs the peer one read per dozen frames, not one per frame; a larger send goes alone.
ArduPilot's network links write what is buffered, and every MAVLink parser (pymavlink,
MAVProxy, MAVSDK, QGroundControl) reads every frame of a datagram. 1400 bytes stays
under an Ethernet MTU with room for tunnels (VPNs, Wi-Fi bridges)."""
_READ_SIZE = 4096
_STREAM_READ_BYTES = 16 * 1024
_TRUE = frozenset({"", "1", "yes", "true", "on"})
_FALSE = frozenset({"0", "no", "false", "off"})

_SCHEMES: dict[str, LinkKind] = {
    "udpout": "udpout",
    "udpin": "udpin",
    "udp": "udpin",  # pymavlink: udp: listens
    "tcpin": "tcpin",
    "tcp": "tcp",
    "tcpout": "tcp",  # MAVSDK 2
    "serial": "serial",
}
_LISTENING: frozenset[LinkKind] = frozenset({"udpin", "tcpin"})
_HOST = re.compile(r"[A-Za-z0-9._%:\-]*")
_ACCEPTED = (
    "accepted forms: udpout:HOST:PORT, udpin:HOST:PORT (or udp:), tcpin:HOST:PORT, "
    "tcp:HOST:PORT, serial:DEVICE:BAUD, a device path /dev/X, /dev/X:BAUD or /dev/X,BAUD, "
    "and MAVSDK's udpin://HOST:PORT, udpout://, tcpin://, tcp://, serial:///dev/X:BAUD "
    f"(a serial port without a baud runs at {DEFAULT_BAUD}; IPv6 hosts go in brackets), "
    "optionally followed by ?trusted (or ?trusted=no) and, for udpin and tcpin, "
    "?max_clients=N, joined by &"
)


# ---------------------------------------------------------------------------------------
# URLs


@dataclass(frozen=True, slots=True, kw_only=True)
class LinkUrl:
    """Where a link goes: host and port for UDP and TCP, device and baud for serial.

    ``str()`` gives the canonical pymavlink form, which :func:`parse_url` reads back to
    an equal record: ``udpout:127.0.0.1:14550``, ``serial:/dev/ttyACM0:115200`` (a
    device whose name contains ``:`` is written ``serial:DEVICE,BAUD``), followed by
    the options that differ from :func:`parse_url`'s defaults. Port 0, "any free port",
    is allowed only for the listening kinds, udpin and tcpin.

    ``trusted``: whether the link may change the vehicle's security (SETUP_SIGNING);
    :func:`parse_url` makes serial links trusted and network links not unless the URL
    says otherwise. ``max_clients``: a listening link's bound on peers (None: the hub's).
    """

    kind: LinkKind
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0
    trusted: bool = False
    max_clients: int | None = None

    def __post_init__(self) -> None:
        problem = _problem(self)
        if problem is not None:
            raise ValueError(f"bad LinkUrl {self!r}: {problem}")

    def __str__(self) -> str:
        options = []
        if self.trusted != _trusted_by_default(self.kind):
            options.append("trusted" if self.trusted else "trusted=no")
        if self.max_clients is not None:
            options.append(f"max_clients={self.max_clients}")
        return f"{self.address}?{'&'.join(options)}" if options else self.address

    @property
    def address(self) -> str:
        """The URL without its options: what the link and its channels are named after."""
        if self.kind == "serial":
            separator = "," if ":" in self.device else ":"
            return f"serial:{self.device}{separator}{self.baud}"
        return f"{self.kind}:{_format_host(self.host)}:{self.port}"


def _trusted_by_default(kind: LinkKind) -> bool:
    # A serial port is a cable or a radio the owner plugged in; a network port is open
    # to anyone who can reach it.
    return kind == "serial"


def _format_host(host: str) -> str:
    return f"[{host}]" if ":" in host else host


def _problem(url: LinkUrl) -> str | None:
    """What is wrong with a LinkUrl built by hand, or None."""
    if url.kind not in _SCHEMES.values():
        return f"unknown kind {url.kind!r}"
    if url.max_clients is not None:
        if url.kind not in _LISTENING:
            return f"max_clients is for the listening kinds (udpin, tcpin), not {url.kind}"
        if isinstance(url.max_clients, bool) or not 1 <= url.max_clients <= 65535:
            return f"max_clients must be 1..65535, not {url.max_clients!r}"
    if url.kind == "serial":
        if not url.device:
            return "a serial link needs a device"
        if url.baud <= 0:
            return f"the baud rate must be positive, not {url.baud}"
        return None
    if not url.host:
        return f"a {url.kind} link needs a host"
    if not _HOST.fullmatch(url.host):
        return f"{url.host!r} is not a host name or address"
    low = 0 if url.kind in _LISTENING else 1
    if not low <= url.port <= 65535:
        return f"port {url.port} is outside {low}..65535"
    return None


def parse_url(text: str) -> LinkUrl:
    """Read a link URL in pymavlink's syntax (and MAVSDK's); ValueError says what is wrong.

    ``udpout:H:P``, ``udpin:H:P``, ``udp:H:P`` (= udpin), ``tcpin:H:P`` (server),
    ``tcp:H:P`` (client), ``serial:DEV:BAUD``, a bare device path ``/dev/ttyACM0``,
    ``/dev/ttyACM0:57600`` or ``/dev/ttyACM0,57600``, and the same with ``://`` after the
    scheme. An empty host means every interface for udpin and tcpin (``udpin::14550``,
    ``udpin://:14540``); port 0 there means any free port. Options follow a ``?``,
    joined by ``&``: ``trusted`` (``trusted=no``; serial links are trusted unless told)
    and, for udpin and tcpin, ``max_clients=N``.
    """

    def bad(problem: str) -> ValueError:
        return ValueError(f"bad link URL {text!r}: {problem}; {_ACCEPTED}")

    if not isinstance(text, str):
        raise TypeError(f"a link URL is a str, not {text!r}")
    stripped = text.strip()
    if not stripped:
        raise bad("it is empty")
    stripped, _, query = stripped.partition("?")
    kind: LinkKind
    if stripped.startswith("/"):
        kind, rest = "serial", stripped
    else:
        match = re.fullmatch(r"([A-Za-z][A-Za-z0-9]*):(?://)?(.*)", stripped, re.DOTALL)
        if match is None:
            raise bad("it has no scheme (such as udpout:) and is not a device path")
        scheme = match[1].lower()
        found = _SCHEMES.get(scheme)
        if found is None:
            raise bad(f"unknown scheme {scheme!r}")
        kind, rest = found, match[2]
    trusted, max_clients = _options(query, kind, bad)
    if kind == "serial":
        device, baud = _split_serial(rest, bad)
        return LinkUrl(kind=kind, device=device, baud=baud, trusted=trusted)
    host, port = _split_host_port(rest, kind, bad)
    return LinkUrl(kind=kind, host=host, port=port, trusted=trusted, max_clients=max_clients)


def _options(
    query: str, kind: LinkKind, bad: Callable[[str], ValueError]
) -> tuple[bool, int | None]:
    """``trusted`` and ``max_clients`` from the text after ``?`` (defaults if empty)."""
    trusted = _trusted_by_default(kind)
    max_clients: int | None = None
    if not query:
        return trusted, max_clients
    seen: set[str] = set()
    for option in query.split("&"):
        name, _, value = option.partition("=")
        name = name.strip().lower()
        value = value.strip().lower()
        if name in seen:
            raise bad(f"the option {name!r} is given twice")
        seen.add(name)
        if name == "trusted":
            if value in _TRUE:
                trusted = True
            elif value in _FALSE:
                trusted = False
            else:
                raise bad(f"trusted={value!r}: write trusted, trusted=yes or trusted=no")
        elif name == "max_clients":
            if kind not in _LISTENING:
                raise bad(f"max_clients is for udpin and tcpin links, not {kind}")
            if not value.isascii() or not value.isdigit() or not 1 <= int(value) <= 65535:
                raise bad(f"max_clients={value!r}: it must be a whole number 1..65535")
            max_clients = int(value)
        else:
            raise bad(f"unknown option {name!r} (options: trusted, max_clients)")
    return trusted, max_clients


def _split_serial(rest: str, bad: Callable[[str], ValueError]) -> tuple[str, int]:
    # A comma wins over a colon, so that a udev by-path name (which contains colons)
    # can be given a baud: /dev/serial/by-path/pci-0000:00:14.0-usb-0:1:1.0,57600.
    if "," in rest:
        device, baud_text = rest.rsplit(",", 1)
    elif ":" in rest:
        device, baud_text = rest.rsplit(":", 1)
    else:
        device, baud_text = rest, str(DEFAULT_BAUD)
    if not device:
        raise bad("the serial device is missing")
    if not baud_text:
        raise bad("the baud rate after the device is missing")
    if not baud_text.isascii() or not baud_text.isdigit():
        raise bad(
            f"the baud rate {baud_text!r} is not a whole number "
            "(write DEVICE,BAUD for a device whose name contains ':')"
        )
    baud = int(baud_text)
    if baud == 0:
        raise bad("the baud rate must be positive")
    return device, baud


def _split_host_port(
    rest: str, kind: LinkKind, bad: Callable[[str], ValueError]
) -> tuple[str, int]:
    bracketed = re.fullmatch(r"\[([^\]]*)\](?::(.*))?", rest, re.DOTALL)
    if bracketed is not None:
        host, port_text = bracketed[1], bracketed[2]
        if port_text is None:
            raise bad("the port is missing (HOST:PORT)")
    elif ":" not in rest:
        raise bad("the port is missing (HOST:PORT)")
    else:
        host, port_text = rest.rsplit(":", 1)
        if ":" in host:
            raise bad(f"{host!r} has a colon: write an IPv6 address in brackets, [::1]:PORT")
    if not host:
        if kind not in _LISTENING:
            raise bad(f"a {kind} link needs a host to send to")
        host = "0.0.0.0"
    if not _HOST.fullmatch(host):
        raise bad(f"{host!r} is not a host name or address")
    if not port_text:
        raise bad("the port is missing (HOST:PORT)")
    if not port_text.isascii() or not port_text.isdigit():
        raise bad(f"the port {port_text!r} is not a number")
    port = int(port_text)
    if kind in _LISTENING:
        if port > 65535:
            raise bad(f"port {port} is outside 0..65535 (0 means any free port)")
    elif not 1 <= port <= 65535:
        raise bad(f"port {port} is outside 1..65535")
    return host, port


# ---------------------------------------------------------------------------------------
# Channels


@dataclass(frozen=True, slots=True, kw_only=True)
class LinkStats:
    """Counters of one open link (a snapshot): its peers now and what it turned away.

    ``refused``: connections a tcpin link closed at once because it had ``max_clients``
    (and accept failures, such as running out of file descriptors), datagrams of new
    peers a full udpin link ignored; ``forgotten``: peers a
    udpin link dropped, least recently heard first, or a tcpin link closed for having been
    silent ``IDLE_EVICT_S``, to make room for a new one.
    """

    clients: int
    max_clients: int | None
    refused: int
    forgotten: int


@dataclass(frozen=True, slots=True, kw_only=True)
class ChannelStats:
    """Counters of one current channel since it appeared (a snapshot).

    ``bytes_out``/``sends`` count what was accepted into the send buffer;
    ``sends_dropped``/``bytes_dropped`` what was refused (buffer full, channel closing,
    or a write error); ``buffered_bytes`` what is waiting in the buffer now.
    """

    link: str
    bytes_in: int
    chunks_in: int
    bytes_out: int
    sends: int
    sends_dropped: int
    bytes_dropped: int
    buffered_bytes: int


class _Channel:
    """One peer: where ``send`` writes, with its counters."""

    def __init__(self, name: str, link: str) -> None:
        self.name = name
        self.link = link
        self.bytes_in = 0
        self.chunks_in = 0
        self.bytes_out = 0
        self.sends = 0
        self.sends_dropped = 0
        self.bytes_dropped = 0

    def buffered_bytes(self) -> int:
        raise NotImplementedError

    def closing(self) -> bool:
        raise NotImplementedError

    def write(self, data: bytes) -> None:
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError

    def send(self, data: bytes, limit_bytes: int) -> bool:
        if self.closing() or self.buffered_bytes() + len(data) > limit_bytes:
            return self._drop(data)
        try:
            self.write(data)
        except Exception:  # send() must never raise; the link reports its own failure
            _log.debug("send on %s failed", self.name, exc_info=True)
            return self._drop(data)
        self.sends += 1
        self.bytes_out += len(data)
        return True

    def _drop(self, data: bytes) -> bool:
        self.sends_dropped += 1
        self.bytes_dropped += len(data)
        return False

    def snapshot(self) -> ChannelStats:
        return ChannelStats(
            link=self.link,
            bytes_in=self.bytes_in,
            chunks_in=self.chunks_in,
            bytes_out=self.bytes_out,
            sends=self.sends,
            sends_dropped=self.sends_dropped,
            bytes_dropped=self.bytes_dropped,
            buffered_bytes=self.buffered_bytes(),
        )


class _DatagramChannel(_Channel):
    """A UDP peer. The sends of one turn of the event loop are joined, whole and in order,
    into datagrams of up to ``MAX_DATAGRAM_BYTES`` (see the constant); the last one goes
    out at the loop's next turn (``call_soon``), before it sleeps."""

    def __init__(
        self, name: str, link: str, transport: asyncio.DatagramTransport, address: Any
    ) -> None:
        super().__init__(name, link)
        self._transport = transport
        self._address = address
        self._pending: list[bytes] = []
        self._pending_bytes = 0
        self._flush_handle: asyncio.Handle | None = None
        self.datagrams = 0

    def buffered_bytes(self) -> int:
        # asyncio's datagram transports have it, though DatagramTransport does not declare it.
        buffered: object = cast(Any, self._transport).get_write_buffer_size()
        return (buffered if isinstance(buffered, int) else 0) + self._pending_bytes

    def closing(self) -> bool:
        return self._transport.is_closing()

    def write(self, data: bytes) -> None:
        if self._pending_bytes + len(data) > MAX_DATAGRAM_BYTES:
            self.flush()  # never a send split across two datagrams
        self._pending.append(data)
        self._pending_bytes += len(data)
        if self._pending_bytes >= MAX_DATAGRAM_BYTES:
            self.flush()
        elif self._flush_handle is None:
            self._flush_handle = asyncio.get_running_loop().call_soon(self.flush)

    def flush(self) -> None:
        """Send what is pending as one datagram (nothing if nothing is)."""
        if self._flush_handle is not None:
            self._flush_handle.cancel()
            self._flush_handle = None
        if not self._pending:
            return
        pending, self._pending = self._pending, []
        size, self._pending_bytes = self._pending_bytes, 0
        try:
            if self._transport.is_closing():
                raise ConnectionError("the link is closing")
            self._transport.sendto(b"".join(pending), self._address)
        except Exception:  # never raises; counted as dropped, as a refused send is
            _log.debug("send on %s failed", self.name, exc_info=True)
            self.sends_dropped += len(pending)
            self.bytes_dropped += size
            return
        self.datagrams += 1

    def close(self) -> None:
        # The socket is the link's, shared by every peer: only what is pending goes.
        self.flush()


class _StreamChannel(_Channel):
    def __init__(self, name: str, link: str, transport: asyncio.Transport) -> None:
        super().__init__(name, link)
        self.transport = transport

    def buffered_bytes(self) -> int:
        return self.transport.get_write_buffer_size()

    def closing(self) -> bool:
        return self.transport.is_closing()

    def write(self, data: bytes) -> None:
        self.transport.write(data)

    def close(self) -> None:
        # Flush what is queued, unless the peer is not reading: then drop it now.
        if self.transport.get_write_buffer_size():
            self.transport.abort()
        else:
            self.transport.close()


class _SerialChannel(_Channel):
    """A serial port's fd written without blocking; what the driver refuses waits here."""

    def __init__(self, name: str, port: Any, on_error: Callable[[], None]) -> None:
        super().__init__(name, name)
        self.port = port
        self.fd: int = port.fileno()
        self._on_error = on_error
        self._buffer = bytearray()
        self._closed = False
        self._loop = asyncio.get_running_loop()

    def buffered_bytes(self) -> int:
        return len(self._buffer)

    def closing(self) -> bool:
        return self._closed

    def write(self, data: bytes) -> None:
        if self._buffer:
            self._buffer += data
            return
        try:
            written = os.write(self.fd, data)
        except (BlockingIOError, InterruptedError):
            written = 0
        except OSError:
            # Not from inside send(): the runner would see on_channel re-entrantly.
            self._loop.call_soon(self._on_error)
            raise
        if written < len(data):
            self._buffer += data[written:]
            self._loop.add_writer(self.fd, self._writable)

    def _writable(self) -> None:
        try:
            written = os.write(self.fd, self._buffer)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self._on_error()
            return
        del self._buffer[:written]
        if not self._buffer:
            self._loop.remove_writer(self.fd)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._loop.remove_reader(self.fd)
        self._loop.remove_writer(self.fd)
        self._buffer.clear()
        with contextlib.suppress(Exception):
            self.port.close()


# ---------------------------------------------------------------------------------------
# Links


def _address(sockname: Any) -> tuple[str, int]:
    return str(sockname[0]), int(sockname[1])


def _peer_name(link: str, peer: Any) -> str:
    host, port = _address(peer)
    return f"{link}<{_format_host(host)}:{port}"


class _Link:
    def __init__(self, hub: LinkHub, url: LinkUrl) -> None:
        self.hub = hub
        self.url = url
        self.name = url.address
        self.failed_attempts = 0
        self.refused = 0
        self.forgotten = 0

    @property
    def clients(self) -> int:
        """Peers served now (channels of this link)."""
        return 0

    @property
    def max_clients(self) -> int | None:
        """The bound on peers of a listening link; None for the others."""
        return None

    async def start(self) -> None:
        raise NotImplementedError

    def local_address(self) -> tuple[str, int]:
        raise ValueError(f"{self.name} has no socket address")

    async def close(self) -> None:
        raise NotImplementedError


class _DatagramProtocol(asyncio.DatagramProtocol):
    def __init__(self, on_datagram: Callable[[bytes, Any], None]) -> None:
        self._on_datagram = on_datagram
        self.errors = 0
        self.closed: asyncio.Future[None] = asyncio.get_running_loop().create_future()

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self._on_datagram(data, addr)

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable and the like: the peer may come up later; keep going.
        self.errors += 1

    def connection_lost(self, exc: Exception | None) -> None:
        if not self.closed.done():
            self.closed.set_result(None)


async def _wait_closed(futures: Iterable[asyncio.Future[None]]) -> None:
    pending = [f for f in futures if not f.done()]
    if pending:
        await asyncio.wait(pending, timeout=1.0)


class _UdpLink(_Link):
    """udpout and udpin share a socket per link; they differ in who the peers are."""

    def __init__(self, hub: LinkHub, url: LinkUrl) -> None:
        super().__init__(hub, url)
        self._transport: asyncio.DatagramTransport | None = None
        self._protocol: _DatagramProtocol | None = None

    def local_address(self) -> tuple[str, int]:
        assert self._transport is not None
        return _address(self._transport.get_extra_info("sockname"))

    async def _bind(self, local: tuple[str, int], family: int, broadcast: bool) -> None:
        loop = asyncio.get_running_loop()
        try:
            transport, protocol = await loop.create_datagram_endpoint(
                lambda: _DatagramProtocol(self.on_datagram),
                local_addr=local,
                family=family,
                allow_broadcast=broadcast or None,
            )
        except OSError as error:
            raise _open_error(self.url, error) from error
        self._transport = transport
        self._protocol = protocol

    def on_datagram(self, data: bytes, addr: Any) -> None:
        raise NotImplementedError

    async def close(self) -> None:
        if self._transport is not None and self._protocol is not None:
            self._transport.close()
            await _wait_closed([self._protocol.closed])


class _UdpOutLink(_UdpLink):
    def __init__(self, hub: LinkHub, url: LinkUrl) -> None:
        super().__init__(hub, url)
        self._channel: _DatagramChannel | None = None

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        try:
            infos = await loop.getaddrinfo(self.url.host, self.url.port, type=socket.SOCK_DGRAM)
        except OSError as error:
            raise _open_error(self.url, error) from error
        family, _, _, _, destination = infos[0]
        local = ("::", 0) if family == socket.AF_INET6 else ("0.0.0.0", 0)
        # Broadcast allowed: users send udpout to a subnet's broadcast address on Wi-Fi.
        await self._bind(local, family, broadcast=True)
        assert self._transport is not None
        self._channel = _DatagramChannel(self.name, self.name, self._transport, destination)
        self.hub._add_channel(self._channel)

    def on_datagram(self, data: bytes, addr: Any) -> None:
        if self._channel is not None:
            self.hub._deliver(self._channel, data)

    async def close(self) -> None:
        if self._channel is not None:
            self.hub._remove_channel(self._channel)
            self._channel.close()
        await super().close()


class _UdpInLink(_UdpLink):
    def __init__(self, hub: LinkHub, url: LinkUrl) -> None:
        super().__init__(hub, url)
        #: Least recently heard first, with when each was heard (the event loop's clock).
        self._peers: OrderedDict[Any, tuple[_DatagramChannel, float]] = OrderedDict()
        self._max = url.max_clients or hub._max_clients
        self._last_refusal = -math.inf

    @property
    def clients(self) -> int:
        return len(self._peers)

    @property
    def max_clients(self) -> int:
        return self._max

    async def start(self) -> None:
        family = socket.AF_INET6 if ":" in self.url.host else socket.AF_INET
        await self._bind((self.url.host, self.url.port), family, broadcast=False)
        _, port = self.local_address()
        self.name = f"udpin:{_format_host(self.url.host)}:{port}"

    def on_datagram(self, data: bytes, addr: Any) -> None:
        now = asyncio.get_running_loop().time()
        known = self._peers.pop(addr, None)
        if known is None:
            if len(self._peers) >= self._max and not self._forget_silent(now):
                # Every peer was heard within idle_evict_s: the ones being served keep
                # their place, whoever sends from new addresses.
                self.refused += 1
                if now - self._last_refusal > REFUSAL_QUIET_S:
                    _log.warning(
                        "%s: %d peers already (max_clients); ignoring new ones",
                        self.name,
                        self._max,
                    )
                self._last_refusal = now
                return
            assert self._transport is not None
            channel = _DatagramChannel(
                _peer_name(self.name, addr), self.name, self._transport, addr
            )
            self.hub._add_channel(channel)
        else:
            channel = known[0]
        self._peers[addr] = (channel, now)
        self.hub._deliver(channel, data)

    def _forget_silent(self, now: float) -> bool:
        """Forget the least recently heard peer if it has been silent idle_evict_s."""
        addr, (oldest, heard_s) = next(iter(self._peers.items()))
        if now - heard_s < self.hub.idle_evict_s:
            return False
        del self._peers[addr]
        self.forgotten += 1
        self.hub._remove_channel(oldest)
        return True

    async def close(self) -> None:
        while self._peers:
            _, (channel, _) = self._peers.popitem(last=False)
            self.hub._remove_channel(channel)
            channel.close()
        await super().close()


class _StreamProtocol(asyncio.BufferedProtocol):
    """One TCP connection as one channel.

    Read into a buffer of its own (``BufferedProtocol``) so that one wake of the event
    loop reads at most ``_STREAM_READ_BYTES``, not asyncio's 256 KiB: a flooding peer
    then costs a short callback per wake, and the hub can pause it between cycles.
    """

    def __init__(
        self,
        hub: LinkHub,
        link: str,
        channel_name: Callable[[Any], str],
        on_lost: Callable[[_StreamProtocol], None],
    ) -> None:
        self._hub = hub
        self._link = link
        self._channel_name = channel_name
        self._on_lost = on_lost
        self._buffer = bytearray(_STREAM_READ_BYTES)
        self._view = memoryview(self._buffer)
        self.channel: _StreamChannel | None = None
        loop = asyncio.get_running_loop()
        self._loop = loop
        self.closed: asyncio.Future[None] = loop.create_future()
        #: When the peer last sent a byte (the event loop's clock): the one silent the
        #: longest gives its place to a new connection when the link is full.
        self.last_heard_s = loop.time()

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        stream = cast(asyncio.Transport, transport)
        name = self._channel_name(stream.get_extra_info("peername"))
        self.channel = _StreamChannel(name, self._link, stream)
        self._hub._add_channel(self.channel)

    def get_buffer(self, sizehint: int) -> memoryview:
        return self._view

    def buffer_updated(self, nbytes: int) -> None:
        self.last_heard_s = self._loop.time()
        if self.channel is not None:
            self._hub._deliver(self.channel, bytes(self._view[:nbytes]))

    def eof_received(self) -> bool | None:
        # The peer closed: drop the channel now and close our side (at once if the peer
        # left replies unread), so that no socket waits in CLOSE-WAIT.
        channel = self.channel
        if channel is not None:
            self._hub._remove_channel(channel)
            channel.close()
        return None

    def connection_lost(self, exc: Exception | None) -> None:
        if self.channel is not None:
            self._hub._remove_channel(self.channel)
        if not self.closed.done():
            self.closed.set_result(None)
        self._on_lost(self)


_RESET_ON_CLOSE = struct.pack("ii", 1, 0)  # SO_LINGER on, 0 s: close() sends a reset


def _refuse(connection: socket.socket) -> None:
    """Close an accepted connection at once with a reset: no TIME_WAIT, no backlog."""
    with contextlib.suppress(OSError):
        connection.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, _RESET_ON_CLOSE)
    connection.close()


class _TcpServerLink(_Link):
    """A TCP server that accepts by itself, so that a refusal costs one accept and close.

    asyncio's ``create_server`` would make a transport, a task and a protocol for every
    connection before we could refuse it; here the listening socket is read with
    ``add_reader`` and only admitted connections become transports.
    """

    def __init__(self, hub: LinkHub, url: LinkUrl) -> None:
        super().__init__(hub, url)
        self._listeners: list[socket.socket] = []
        self._connections: set[_StreamProtocol] = set()
        self._starting: set[asyncio.Task[None]] = set()
        self._max = url.max_clients or hub._max_clients
        self._last_refusal = -float("inf")
        self._closed = False

    @property
    def clients(self) -> int:
        return len(self._connections) + len(self._starting)

    @property
    def max_clients(self) -> int:
        return self._max

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        try:
            infos = await loop.getaddrinfo(
                self.url.host, self.url.port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE
            )
            port = self.url.port
            for family, kind, proto, _, address in dict.fromkeys(infos):
                listener = socket.socket(family, kind, proto)
                self._listeners.append(listener)
                listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                if family == socket.AF_INET6:
                    # Each family binds its own socket, as asyncio's create_server does.
                    listener.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_V6ONLY, 1)
                listener.bind((address[0], port, *address[2:]))
                port = listener.getsockname()[1]  # port 0: every address on the same one
                listener.listen(LISTEN_BACKLOG)
                listener.setblocking(False)
        except OSError as error:
            self._close_listeners()
            raise _open_error(self.url, error) from error
        for listener in self._listeners:
            loop.add_reader(listener.fileno(), self._accept, listener)
        _, port = self.local_address()
        self.name = f"tcpin:{_format_host(self.url.host)}:{port}"

    def _accept(self, listener: socket.socket) -> None:
        for _ in range(ACCEPT_BATCH):
            try:
                connection, _ = listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as error:
                self._pause_accepting(listener, error)
                return
            if self.clients >= self._max and not self._evict_idle():
                self._refused(connection)
            else:
                self._admit(connection)

    def _evict_idle(self) -> bool:
        """Close the client silent the longest if it has been for ``IDLE_EVICT_S``."""
        live = [p for p in self._connections if p.channel is not None]
        if not live:
            return False
        idle = min(live, key=lambda p: p.last_heard_s)
        now = asyncio.get_running_loop().time()
        if now - idle.last_heard_s < self.hub.idle_evict_s:
            return False
        channel = idle.channel
        assert channel is not None
        self._connections.discard(idle)
        self.hub._remove_channel(channel)
        channel.transport.abort()
        self.forgotten += 1
        self._burst_log(
            now, "%s: full; closing a client silent for %.0f s", now - idle.last_heard_s
        )
        return True

    def _refused(self, connection: socket.socket) -> None:
        _refuse(connection)
        self.refused += 1
        now = asyncio.get_running_loop().time()
        self._burst_log(
            now, "%s: %d clients already (max_clients); refusing new connections", self._max
        )

    def _burst_log(self, now: float, text: str, value: float) -> None:
        if now - self._last_refusal > REFUSAL_QUIET_S:
            # Once per burst: a storm of connections must not become a storm of lines.
            _log.warning(text, self.name, value)
        self._last_refusal = now

    def _pause_accepting(self, listener: socket.socket, error: OSError) -> None:
        # Out of file descriptors (EMFILE, ENFILE) or memory: the connection stays queued
        # and the socket readable, so stop reading it for a moment instead of spinning.
        loop = asyncio.get_running_loop()
        loop.remove_reader(listener.fileno())
        self.refused += 1
        _log.warning("%s: cannot accept (%s); pausing", self.name, error.strerror or error)

        def resume() -> None:
            if not self._closed:
                loop.add_reader(listener.fileno(), self._accept, listener)

        loop.call_later(ACCEPT_PAUSE_S, resume)

    def _admit(self, connection: socket.socket) -> None:
        connection.setblocking(False)
        with contextlib.suppress(OSError):
            connection.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        loop = asyncio.get_running_loop()
        task = loop.create_task(self._serve(connection))
        self._starting.add(task)  # counted among the clients until its transport exists
        task.add_done_callback(self._starting.discard)

    async def _serve(self, connection: socket.socket) -> None:
        loop = asyncio.get_running_loop()
        try:
            await loop.connect_accepted_socket(self._protocol, connection)
        except BaseException:  # OSError, or cancelled by close(): the socket is ours
            connection.close()
            raise

    def _protocol(self) -> _StreamProtocol:
        protocol = _StreamProtocol(
            self.hub, self.name, lambda peer: _peer_name(self.name, peer), self._lost
        )
        self._connections.add(protocol)
        return protocol

    def _lost(self, protocol: _StreamProtocol) -> None:
        self._connections.discard(protocol)

    def local_address(self) -> tuple[str, int]:
        return _address(self._listeners[0].getsockname())

    def _close_listeners(self) -> None:
        loop = asyncio.get_running_loop()
        for listener in self._listeners:
            with contextlib.suppress(ValueError, OSError):
                loop.remove_reader(listener.fileno())
            listener.close()
        self._listeners.clear()

    async def close(self) -> None:
        self._closed = True
        self._close_listeners()
        for task in list(self._starting):
            task.cancel()
        connections = list(self._connections)
        for protocol in connections:
            if protocol.channel is not None:
                self.hub._remove_channel(protocol.channel)
                protocol.channel.close()
        await _wait_closed(p.closed for p in connections)


class _TcpClientLink(_Link):
    def __init__(self, hub: LinkHub, url: LinkUrl) -> None:
        super().__init__(hub, url)
        self._task: asyncio.Task[None] | None = None
        self._protocol: _StreamProtocol | None = None

    async def start(self) -> None:
        self._task = asyncio.get_running_loop().create_task(self._run(), name=self.name)

    async def _run(self) -> None:
        while True:
            try:
                await self._connect_once()
            except (OSError, TimeoutError):
                self.failed_attempts += 1
            await asyncio.sleep(self.hub._retry_period_s)

    async def _connect_once(self) -> None:
        """Connect, and return when the connection is lost (OSError if it fails)."""
        loop = asyncio.get_running_loop()
        lost: asyncio.Future[None] = loop.create_future()

        def on_lost(_: _StreamProtocol) -> None:
            if not lost.done():
                lost.set_result(None)

        _, protocol = await asyncio.wait_for(
            loop.create_connection(
                lambda: _StreamProtocol(self.hub, self.name, lambda _: self.name, on_lost),
                self.url.host,
                self.url.port,
            ),
            CONNECT_TIMEOUT_S,
        )
        self._protocol = protocol
        try:
            await lost
        finally:
            self._protocol = None

    def local_address(self) -> tuple[str, int]:
        if self._protocol is None or self._protocol.channel is None:
            raise ValueError(f"{self.name} is not connected")
        return _address(self._protocol.channel.transport.get_extra_info("sockname"))

    async def close(self) -> None:
        protocol = self._protocol  # taken first: the task forgets it when cancelled
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
        if protocol is not None and protocol.channel is not None:
            self.hub._remove_channel(protocol.channel)
            protocol.channel.close()
            await _wait_closed([protocol.closed])


class _SerialLink(_Link):
    def __init__(self, hub: LinkHub, url: LinkUrl) -> None:
        super().__init__(hub, url)
        self._channel: _SerialChannel | None = None
        self._reopen: asyncio.Task[None] | None = None
        self._closed = False

    async def start(self) -> None:
        try:
            self._open()
        except (OSError, ValueError) as error:
            raise _open_error(self.url, error) from error

    def _open(self) -> None:
        # timeout=0: pyserial never blocks; we read and write the fd ourselves.
        port = serial.Serial(
            port=self.url.device, baudrate=self.url.baud, timeout=0, write_timeout=0
        )
        try:
            channel = _SerialChannel(self.name, port, self._lost)
            os.set_blocking(channel.fd, False)
            asyncio.get_running_loop().add_reader(channel.fd, self._readable)
        except BaseException:
            port.close()
            raise
        self._channel = channel
        self.hub._add_channel(channel)

    def _readable(self) -> None:
        channel = self._channel
        if channel is None:
            return
        try:
            data = os.read(channel.fd, _READ_SIZE)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self._lost()
            return
        if not data:
            self._lost()
            return
        self.hub._deliver(channel, data)

    def _lost(self) -> None:
        """The device failed or went away: report it and reopen it until close()."""
        channel, self._channel = self._channel, None
        if channel is None:
            return
        self.hub._remove_channel(channel)
        channel.close()
        if not self._closed:
            self._reopen = asyncio.get_running_loop().create_task(self._reopen_loop())

    async def _reopen_loop(self) -> None:
        while not self._closed:
            await asyncio.sleep(self.hub._retry_period_s)
            try:
                self._open()
            except (OSError, ValueError):
                self.failed_attempts += 1
            else:
                return

    async def close(self) -> None:
        self._closed = True
        if self._reopen is not None:
            self._reopen.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._reopen
        channel, self._channel = self._channel, None
        if channel is not None:
            self.hub._remove_channel(channel)
            channel.close()


def _open_error(url: LinkUrl, error: BaseException) -> OSError:
    number = error.errno if isinstance(error, OSError) else None
    reason = error.strerror if isinstance(error, OSError) and error.strerror else str(error)
    if isinstance(error, OSError) and error.errno == errno.EADDRINUSE:
        reason = f"{reason} (is another program, or another vehicle, using this port?)"
    result = OSError(f"cannot open {url}: {reason}")
    result.errno = number
    return result


_LINKS: dict[LinkKind, type[_Link]] = {
    "udpout": _UdpOutLink,
    "udpin": _UdpInLink,
    "tcpin": _TcpServerLink,
    "tcp": _TcpClientLink,
    "serial": _SerialLink,
}


# ---------------------------------------------------------------------------------------
# The hub


class LinkHub:
    """Opens links and turns them into named channels of bytes (docs/architecture.md, the links).

    Make it and call every method from inside the running event loop. ``retry_period_s``
    paces the reconnection of TCP clients and serial ports; ``max_clients`` bounds the
    peers of each listening link whose URL does not say; ``idle_evict_s`` is how long a
    TCP client must have been silent to give its place to a new one on a full link;
    ``io_budget_s`` is the wall time ``on_data`` may take between two
    :meth:`begin_cycle` calls before streams are paused (None: no budget).
    """

    def __init__(
        self,
        on_data: Callable[[str, bytes], None],
        on_channel: Callable[[str, bool], None] | None = None,
        *,
        max_buffer_bytes: int = 256 * 1024,
        retry_period_s: float = 1.0,
        max_clients: int = DEFAULT_MAX_CLIENTS,
        idle_evict_s: float = IDLE_EVICT_S,
        io_budget_s: float | None = None,
    ) -> None:
        if not max_buffer_bytes > 0:
            raise ValueError(f"max_buffer_bytes must be positive, not {max_buffer_bytes!r}")
        if not retry_period_s > 0:
            raise ValueError(f"retry_period_s must be positive, not {retry_period_s!r}")
        if isinstance(max_clients, bool) or not 1 <= max_clients <= 65535:
            raise ValueError(f"max_clients must be 1..65535, not {max_clients!r}")
        if not 0 <= idle_evict_s < math.inf:
            raise ValueError(f"idle_evict_s must be finite and ≥ 0, not {idle_evict_s!r}")
        if io_budget_s is not None and not io_budget_s > 0:
            raise ValueError(f"io_budget_s must be positive, not {io_budget_s!r}")
        self._on_data = on_data
        self._on_channel = on_channel
        self._max_buffer_bytes = max_buffer_bytes
        self._retry_period_s = retry_period_s
        self._max_clients = max_clients
        self.idle_evict_s = idle_evict_s
        self.io_budget_s = io_budget_s
        self._spent_s = 0.0
        #: When the cycle whose budget ``_spent_s`` counts began (see _deliver).
        self._cycle_began = 0.0
        self._paused: dict[str, _StreamChannel] = {}
        self._pauses = 0
        self._links: dict[str, _Link] = {}
        self._channels: dict[str, _Channel] = {}
        self._closed = False
        self._unknown_channel_sends = 0
        self._callback_errors = 0
        self._refused_closed = 0

    async def open(self, url: LinkUrl) -> str:
        """Open a link; return its name (with the bound port if ``url`` asked for port 0).

        Raises OSError naming the URL and the reason (port in use, no such device, host
        not found) and ValueError if the same link is already open. A TCP client returns
        at once and connects in the background.
        """
        if self._closed:
            raise RuntimeError("the link hub is closed")
        if not isinstance(url, LinkUrl):
            raise TypeError(f"open takes a LinkUrl (see parse_url), not {url!r}")
        if url.address in self._links:
            raise ValueError(f"{url.address} is already open")
        link = _LINKS[url.kind](self, url)
        await link.start()
        self._links[link.name] = link
        return link.name

    def send(self, channel: str, data: bytes) -> bool:
        """Queue ``data`` on ``channel``; never blocks or raises.

        False, and counted, if the channel is gone, closing, or its send buffer would go
        past ``max_buffer_bytes``.
        """
        found = self._channels.get(channel)
        if found is None:
            self._unknown_channel_sends += 1
            return False
        return found.send(data, self._max_buffer_bytes)

    def room(self, channel: str) -> int:
        """The bytes :meth:`send` would still take on ``channel`` now (0 if it is gone or
        closing): what a sender that must not lose data (a log download) may queue."""
        found = self._channels.get(channel)
        if found is None or found.closing():
            return 0
        return max(0, self._max_buffer_bytes - found.buffered_bytes())

    @property
    def channels(self) -> tuple[str, ...]:
        """The channels that can send now, oldest first."""
        return tuple(name for name, channel in self._channels.items() if not channel.closing())

    @property
    def links(self) -> tuple[str, ...]:
        return tuple(self._links)

    def local_address(self, link_name: str) -> tuple[str, int]:
        """The bound (host, port) of a UDP or TCP link; KeyError for an unknown link."""
        return self._links[link_name].local_address()

    def failed_attempts(self, link_name: str) -> int:
        """Failed (re)connection attempts of a TCP client or serial link; 0 for others."""
        return self._links[link_name].failed_attempts

    def is_trusted(self, channel: str) -> bool:
        """Whether ``channel`` belongs to a link whose URL is trusted (False if unknown)."""
        found = self._channels.get(channel)
        link = self._links.get(found.link) if found is not None else None
        return link is not None and link.url.trusted

    def link_stats(self) -> dict[str, LinkStats]:
        """Counters of each open link (peers now, the bound, refused and forgotten peers)."""
        return {
            name: LinkStats(
                clients=link.clients,
                max_clients=link.max_clients,
                refused=link.refused,
                forgotten=link.forgotten,
            )
            for name, link in self._links.items()
        }

    @property
    def refused(self) -> int:
        """Connections refused by every link so far (kept after :meth:`close`)."""
        return self._refused_closed + sum(link.refused for link in self._links.values())

    @property
    def io_pauses(self) -> int:
        """Times a stream was paused for going past the I/O budget of a cycle."""
        return self._pauses

    def begin_cycle(self) -> None:
        """A control cycle starts: the I/O budget is full again and paused streams resume.

        Also called when cycles ran inside an ``on_data`` (the runner's batch, run before
        the bytes it is handed): that time was the cycles', not the links'.
        """
        self._spent_s = 0.0
        self._cycle_began = time.perf_counter()
        if self._paused:
            paused, self._paused = self._paused, {}
            for channel in paused.values():
                if not channel.closing():
                    channel.transport.resume_reading()

    def stats(self) -> dict[str, ChannelStats]:
        """Counters of the current channels."""
        return {name: channel.snapshot() for name, channel in self._channels.items()}

    @property
    def unknown_channel_sends(self) -> int:
        """Sends refused because their channel was gone (or never existed)."""
        return self._unknown_channel_sends

    @property
    def callback_errors(self) -> int:
        """Exceptions raised by on_data or on_channel (logged, then ignored)."""
        return self._callback_errors

    async def close(self) -> None:
        """Close every link; each channel is reported gone. The hub cannot be reopened."""
        if self._closed:
            return
        self._closed = True
        links = list(self._links.values())
        self._refused_closed += sum(link.refused for link in links)
        self._links.clear()
        for link in links:
            await link.close()
        for channel in list(self._channels.values()):
            self._remove_channel(channel)

    # -- For the links --------------------------------------------------------------------

    def _add_channel(self, channel: _Channel) -> None:
        old = self._channels.get(channel.name)
        if old is not None:
            self._remove_channel(old)
        self._channels[channel.name] = channel
        self._notify(channel.name, True)

    def _remove_channel(self, channel: _Channel) -> None:
        # By identity: a late connection_lost of an old connection must not remove the
        # new one that took its name (a TCP client that reconnected).
        if self._channels.get(channel.name) is channel:
            del self._channels[channel.name]
            self._paused.pop(channel.name, None)
            self._notify(channel.name, False)

    def _deliver(self, channel: _Channel, data: bytes) -> None:
        if self._channels.get(channel.name) is not channel:
            return
        channel.bytes_in += len(data)
        channel.chunks_in += 1
        started = time.perf_counter()
        try:
            self._on_data(channel.name, data)
        except Exception:
            self._callback_errors += 1
            _log.exception("on_data(%r) raised", channel.name)
        budget = self.io_budget_s
        if budget is None:
            return
        self._spent_s += time.perf_counter() - max(started, self._cycle_began)
        if (
            self._spent_s > budget
            and isinstance(channel, _StreamChannel)
            and channel.name not in self._paused
            and not channel.closing()
        ):
            # Over the cycle's budget: this stream waits (in the kernel) for the next cycle.
            channel.transport.pause_reading()
            self._paused[channel.name] = channel
            self._pauses += 1

    def _notify(self, name: str, up: bool) -> None:
        if self._on_channel is None:
            return
        try:
            self._on_channel(name, up)
        except Exception:
            self._callback_errors += 1
            _log.exception("on_channel(%r, %r) raised", name, up)
