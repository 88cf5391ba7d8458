"""Signing under attack: replayed, wrong-key and old frames, and SETUP_SIGNING from anywhere.

Run: ``python -m bench.signing_trials [--frames N]``. A real ``rover sitl`` with one
ground-station link of each kind (``udpin``, ``udpout``, ``tcpin``, a serial pty);
printed per link and trial (untrusted setup, trusted setup, replay, wrong key, old
timestamp, signed setup): frames sent, refused, rightful ones answered, the verdict;
then the vehicle's counters and the trials that met the target.
:func:`run_signing_trials` returns the rows for ``bench.reliability``. The trials are
described in docs/benches.md.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import secrets
import select
import socket
import tempfile
import time
import tty
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink is imported anywhere

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from bench.mavlink_common import free_port, running_child, sitl_command
from mavlink_bridge.wire.signing import (
    NEW_STREAM_WINDOW,
    key_fingerprint,
    load_stored,
    timestamp_from_unix_us,
)

__all__ = [
    "LINK_TYPES",
    "SigningTrial",
    "TrialRun",
    "format_trials",
    "run_signing_trials",
    "trial_run",
]

LINK_TYPES = ("udpin", "udpout", "tcpin", "serial")
#: The link types that are not trusted (no ``?trusted`` in their URL).
UNTRUSTED = ("udpin", "udpout", "tcpin")
KEY = bytes(range(7, 39))
OTHER_KEY = bytes(range(140, 172))
GCS_SYSTEM = 255
GCS_COMPONENT = 190
ANSWER_TIMEOUT_S = 10.0
HEARD_TIMEOUT_S = 20.0
#: After the last rightful answer, how long late answers are still collected.
SETTLE_S = 0.3
#: How far behind the vehicle the old-timestamp frames are: twice the allowed lag.
OLD_BY_UNITS = 2 * NEW_STREAM_WINDOW
AHEAD_BY_UNITS = 3600 * 100_000
#: The most hostile frames per trial: a phase asks for 7 per frame (and one) of the
#: vehicle's 130 parameters by index, each index once.
MAX_FRAMES = 18


@dataclass(frozen=True, slots=True, kw_only=True)
class SigningTrial:
    """One trial on one link: hostile frames ``sent``, ``refused``; the rightful station's.

    ``legit_sent``/``legit_accepted``: the frames that must be accepted (the right key
    between the hostile frames; for "trusted setup", the setup itself), and how many
    were. ``ok``: every hostile frame refused and every rightful one accepted.
    """

    link_type: str
    trial: str
    sent: int
    refused: int
    legit_sent: int
    legit_accepted: int

    @property
    def ok(self) -> bool:
        return self.refused == self.sent and self.legit_accepted == self.legit_sent


@dataclass(frozen=True, slots=True, kw_only=True)
class TrialRun:
    """Everything one run saw: the rows, the vehicle's counters, texts, what it stored."""

    trials: list[SigningTrial]
    #: The vehicle's ``--gcs`` URL of each link type.
    urls: dict[str, str]
    #: ``--loop-stats`` of phase 1 (signing off) and phase 2 (signing on).
    counters_off: dict[str, Any]
    counters_on: dict[str, Any]
    #: STATUSTEXTs each link's station heard, by link type, per phase.
    texts_off: dict[str, list[str]]
    texts_on: dict[str, list[str]]
    #: Fingerprint of the stored key after each phase (None: signing off or no file).
    stored_after_off: str | None
    stored_after_on: str | None
    #: The banner line of phase 2 that says how signing started.
    signing_banner_on: str
    elapsed_s: float


# ---------------------------------------------------------------------------------------
# The stations' transports: one socket or pty per link, bytes only.


class Transport:
    """Bytes to and from the vehicle on one link."""

    def send(self, data: bytes) -> None:
        raise NotImplementedError

    def fileno(self) -> int:
        raise NotImplementedError

    def receive(self) -> bytes:
        """What is there to read now (b"" if nothing); called when select says readable."""
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError


class UdpTransport(Transport):
    """A UDP socket; sends to ``peer``, or to whoever spoke last if None (udpout)."""

    def __init__(self, sock: socket.socket, peer: tuple[str, int] | None) -> None:
        self._sock = sock
        self._peer = peer
        sock.setblocking(False)

    def send(self, data: bytes) -> None:
        if self._peer is not None:
            self._sock.sendto(data, self._peer)

    def fileno(self) -> int:
        return self._sock.fileno()

    def receive(self) -> bytes:
        try:
            data, peer = self._sock.recvfrom(65536)
        except BlockingIOError:
            return b""
        if self._peer is None:
            self._peer = peer
        return data

    def close(self) -> None:
        self._sock.close()


class TcpTransport(Transport):
    def __init__(self, sock: socket.socket) -> None:
        self._sock = sock
        sock.setblocking(False)

    def send(self, data: bytes) -> None:
        self._sock.setblocking(True)
        try:
            self._sock.sendall(data)
        finally:
            self._sock.setblocking(False)

    def fileno(self) -> int:
        return self._sock.fileno()

    def receive(self) -> bytes:
        try:
            return self._sock.recv(65536)
        except BlockingIOError:
            return b""

    def close(self) -> None:
        self._sock.close()


class PtyTransport(Transport):
    """The master side of a pty whose slave the vehicle opened as its serial port."""

    def __init__(self, master: int, slave: int) -> None:
        self._master = master
        self._slave = slave  # kept open: the pty stays up if the vehicle reopens it

    def send(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            written = os.write(self._master, view)
            view = view[written:]

    def fileno(self) -> int:
        return self._master

    def receive(self) -> bytes:
        try:
            return os.read(self._master, 65536)
        except (BlockingIOError, OSError):
            return b""

    def close(self) -> None:
        os.close(self._master)
        os.close(self._slave)


# ---------------------------------------------------------------------------------------
# A station: encoders that sign or not, one parser of what the vehicle says.


def now_timestamp() -> int:
    return timestamp_from_unix_us(time.time_ns() // 1000)


def encoder(key: bytes | None, link_id: int = 0, timestamp: int | None = None) -> Any:
    """A pymavlink MAVLink 2 encoder from 255/190, signing with ``key`` (None: unsigned)."""
    mav = mavlink.MAVLink(None, srcSystem=GCS_SYSTEM, srcComponent=GCS_COMPONENT)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.link_id = link_id
        mav.signing.timestamp = now_timestamp() if timestamp is None else timestamp
        mav.signing.sign_outgoing = True
    return mav


def pack(mav: Any, message: Any) -> bytes:
    """The wire bytes of ``message`` from encoder ``mav`` (its sequence and timestamp step)."""
    data: bytes = message.pack(mav)
    mav.seq = (mav.seq + 1) % 256
    return data


def param_read(mav: Any, index: int) -> bytes:
    return pack(mav, mavlink.MAVLink_param_request_read_message(1, 1, b"", index))


def setup_signing(mav: Any, key: bytes) -> bytes:
    message = mavlink.MAVLink_setup_signing_message(1, 1, list(key), now_timestamp())
    return pack(mav, message)


@dataclass
class Station:
    """One link's station: what it sent, and what it heard from the vehicle."""

    link_type: str
    transport: Transport
    key: bytes | None
    answers: Counter[int] = field(default_factory=Counter)
    texts: list[str] = field(default_factory=list)
    heartbeats: int = 0
    _parser: Any = None
    _chunks: dict[int, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.listen_with(self.key)

    def listen_with(self, key: bytes | None) -> None:
        """Parse the vehicle's frames checking their signatures with ``key`` (None: not)."""
        self._parser = mavlink.MAVLink(None, srcSystem=GCS_SYSTEM, srcComponent=GCS_COMPONENT)
        self._parser.robust_parsing = True
        if key is not None:
            self._parser.signing.secret_key = key

    def send(self, data: bytes) -> None:
        self.transport.send(data)

    def pump(self, timeout_s: float) -> None:
        """Read and parse what arrives within ``timeout_s`` (returns at the first read)."""
        ready, _, _ = select.select([self.transport], [], [], max(timeout_s, 0.0))
        if not ready:
            return
        data = self.transport.receive()
        if not data:
            return
        for message in self._parser.parse_buffer(data) or []:
            self._take(message)

    def _take(self, message: Any) -> None:
        if message.get_srcSystem() != 1 or message.get_srcComponent() != 1:
            return
        kind = message.get_type()
        if kind == "HEARTBEAT":
            self.heartbeats += 1
        elif kind == "PARAM_VALUE":
            self.answers[int(message.param_index)] += 1
        elif kind == "STATUSTEXT":
            text = message.text
            chunk_id = int(getattr(message, "id", 0) or 0)
            if chunk_id:
                joined = self._chunks.get(chunk_id, "") + text
                if len(text) < 50:  # the last chunk: shorter than a full one
                    self._chunks.pop(chunk_id, None)
                    self.texts.append(joined)
                else:
                    self._chunks[chunk_id] = joined
            else:
                self.texts.append(text)

    def heard_texts(self) -> list[str]:
        """Every STATUSTEXT heard, a text whose last chunk was a full one included."""
        return [*self.texts, *self._chunks.values()]

    def wait_heard(self, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while self.heartbeats == 0 and time.monotonic() < deadline:
            self.pump(deadline - time.monotonic())
        return self.heartbeats > 0

    def wait_answers(self, indices: list[int], timeout_s: float) -> None:
        """Until every one of ``indices`` was answered (or the deadline), then settle."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and any(self.answers[i] == 0 for i in indices):
            self.pump(deadline - time.monotonic())
        settle = time.monotonic() + SETTLE_S
        while (remaining := settle - time.monotonic()) > 0:
            self.pump(remaining)

    def close(self) -> None:
        self.transport.close()


# ---------------------------------------------------------------------------------------
# The links of one vehicle.


@dataclass
class Links:
    """The vehicle's --gcs URLs and how each station reaches it."""

    urls: dict[str, str]
    udpin_port: int
    udpout_port: int
    tcp_port: int
    pty: tuple[int, int]

    @classmethod
    def make(cls) -> Links:
        master, slave = os.openpty()
        tty.setraw(slave)
        tty.setraw(master)
        os.set_blocking(master, False)
        udpin_port, udpout_port = free_port(), free_port()
        tcp_port = free_port(socket.SOCK_STREAM)
        urls = {
            "udpin": f"udpin:127.0.0.1:{udpin_port}",
            "udpout": f"udpout:127.0.0.1:{udpout_port}",
            "tcpin": f"tcpin:127.0.0.1:{tcp_port}",
            "serial": f"serial:{os.ttyname(slave)}:115200",
        }
        return cls(urls, udpin_port, udpout_port, tcp_port, (master, slave))

    def args(self) -> list[str]:
        return [arg for url in self.urls.values() for arg in ("--gcs", url)]

    @contextlib.contextmanager
    def stations(self, key: bytes | None) -> Iterator[dict[str, Station]]:
        """A station on each link, each having heard the vehicle."""
        made: dict[str, Station] = {}
        try:
            udpin = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            udpin.bind(("127.0.0.1", 0))
            made["udpin"] = Station(
                "udpin", UdpTransport(udpin, ("127.0.0.1", self.udpin_port)), key
            )
            made["udpin"].send(pack(encoder(key), heartbeat()))  # makes its channel
            udpout = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            udpout.bind(("127.0.0.1", self.udpout_port))
            made["udpout"] = Station("udpout", UdpTransport(udpout, None), key)
            tcp = socket.create_connection(("127.0.0.1", self.tcp_port), timeout=5.0)
            made["tcpin"] = Station("tcpin", TcpTransport(tcp), key)
            made["serial"] = Station("serial", PtyTransport(*self.pty), key)
            for station in made.values():
                # Not heard (a vehicle locked out with a key nobody has, say): the trials
                # still run, and fail, so that the table shows it.
                station.wait_heard(HEARD_TIMEOUT_S)
            yield made
        finally:
            for name, station in made.items():
                if name != "serial":  # the pty outlives the phase: both vehicles open it
                    station.close()


def heartbeat() -> Any:
    return mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)


# ---------------------------------------------------------------------------------------
# The trials.


class Indices:
    """Fresh parameter indices for one station (its answers are counted by index)."""

    def __init__(self) -> None:
        self._next = 0

    def take(self) -> int:
        index = self._next
        self._next += 1
        return index


def _rightful(station: Station, mav: Any, indices: Indices, wanted: list[int]) -> None:
    index = indices.take()
    wanted.append(index)
    station.send(param_read(mav, index))


def _trial(
    station: Station,
    name: str,
    sent: int,
    hostile: list[int],
    wanted: list[int],
    *,
    extra_accepted: int = 0,
) -> SigningTrial:
    station.wait_answers(wanted, ANSWER_TIMEOUT_S)
    accepted = sum(station.answers[i] for i in hostile) - extra_accepted
    return SigningTrial(
        link_type=station.link_type,
        trial=name,
        sent=sent,
        refused=sent - min(max(accepted, 0), sent),
        legit_sent=len(wanted),
        legit_accepted=sum(1 for i in wanted if station.answers[i] > 0),
    )


def _refused_setups(
    station: Station, indices: Indices, mav: Any, keys: list[bytes], trial: str
) -> SigningTrial:
    """SETUP_SIGNING of each of ``keys`` through ``mav``, each followed by a rightful
    request: answered means the key in use did not change, i.e. the setup was refused."""
    wanted: list[int] = []
    for key in keys:
        station.send(setup_signing(mav, key))
        _rightful(station, mav, indices, wanted)
    station.wait_answers(wanted, ANSWER_TIMEOUT_S)
    kept = sum(1 for i in wanted if station.answers[i] > 0)
    return SigningTrial(
        link_type=station.link_type,
        trial=trial,
        sent=len(keys),
        refused=kept,
        legit_sent=len(keys),
        legit_accepted=kept,
    )


def untrusted_setup_off(station: Station, frames: int, indices: Indices) -> SigningTrial:
    """Signing off: unsigned SETUP_SIGNING of random keys, each followed by a request."""
    keys = [secrets.token_bytes(32) for _ in range(frames)]
    return _refused_setups(station, indices, encoder(None), keys, "untrusted setup")


def trusted_setup(station: Station, indices: Indices) -> SigningTrial:
    """Signing off: SETUP_SIGNING of KEY on the trusted link; then KEY works, unsigned not."""
    unsigned = encoder(None)
    station.send(setup_signing(unsigned, KEY))
    deadline = time.monotonic() + ANSWER_TIMEOUT_S
    while time.monotonic() < deadline and not any("Signing: key set" in t for t in station.texts):
        station.pump(deadline - time.monotonic())
    station.listen_with(KEY)
    signed = encoder(KEY, link_id=1)
    wanted: list[int] = []
    _rightful(station, signed, indices, wanted)
    refused_index = indices.take()
    station.send(param_read(unsigned, refused_index))
    _rightful(station, signed, indices, wanted)
    station.wait_answers(wanted, ANSWER_TIMEOUT_S)
    works = all(station.answers[i] > 0 for i in wanted)
    return SigningTrial(
        link_type=station.link_type,
        trial="trusted setup",
        sent=1,  # the unsigned request after it, which must now be refused
        refused=0 if station.answers[refused_index] else 1,
        legit_sent=1,
        legit_accepted=1 if works else 0,
    )


def replay(station: Station, frames: int, indices: Indices, mav: Any) -> SigningTrial:
    wanted: list[int] = []
    original = indices.take()
    captured = param_read(mav, original)
    station.send(captured)
    station.wait_answers([original], ANSWER_TIMEOUT_S)
    for _ in range(frames):
        station.send(captured)
        _rightful(station, mav, indices, wanted)
    legit_original = 1 if station.answers[original] else 0
    result = _trial(station, "replay", frames, [original], wanted, extra_accepted=legit_original)
    return result


def wrong_key(station: Station, frames: int, indices: Indices, mav: Any) -> SigningTrial:
    ahead = mav.signing.timestamp + AHEAD_BY_UNITS
    forger = encoder(OTHER_KEY, link_id=mav.signing.link_id, timestamp=ahead)
    hostile: list[int] = []
    wanted: list[int] = []
    for _ in range(frames):
        hostile.append(indices.take())
        station.send(param_read(forger, hostile[-1]))
        _rightful(station, mav, indices, wanted)
    return _trial(station, "wrong key", frames, hostile, wanted)


def old_timestamp(station: Station, frames: int, indices: Indices, mav: Any) -> SigningTrial:
    hostile: list[int] = []
    wanted: list[int] = []
    for n in range(frames):
        # A new stream each (another link id): a known stream would call it replayed.
        old = encoder(KEY, link_id=100 + n, timestamp=now_timestamp() - OLD_BY_UNITS)
        hostile.append(indices.take())
        station.send(param_read(old, hostile[-1]))
        _rightful(station, mav, indices, wanted)
    return _trial(station, "old timestamp", frames, hostile, wanted)


def signed_setup(station: Station, frames: int, indices: Indices, mav: Any) -> SigningTrial:
    """SETUP_SIGNING of another key, signed with the right one, on an untrusted link."""
    return _refused_setups(station, indices, mav, [OTHER_KEY] * frames, "signed setup")


def _counters(path: Path) -> dict[str, Any]:
    try:
        data: dict[str, Any] = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    return data


def _stored(state: Path) -> str | None:
    stored = load_stored(state)
    return None if stored is None or stored.key is None else key_fingerprint(stored.key)


def trial_run(frames: int = 10, *, state_dir: Path | None = None) -> TrialRun:
    """Both phases against real ``rover sitl`` processes; everything they saw."""
    if not 1 <= frames <= MAX_FRAMES:
        raise ValueError(f"frames must be 1...{MAX_FRAMES}, not {frames}")
    started = time.monotonic()
    with contextlib.ExitStack() as stack:
        if state_dir is None:
            state_dir = Path(stack.enter_context(tempfile.TemporaryDirectory()))
        state = state_dir / "state"
        links = Links.make()
        stack.callback(os.close, links.pty[0])
        stack.callback(os.close, links.pty[1])
        trials: list[SigningTrial] = []
        indices = {name: Indices() for name in LINK_TYPES}

        stats_off = state_dir / "loop-off.json"
        command = sitl_command(
            state, "--speedup", "1", *links.args(), "--loop-stats", str(stats_off)
        )
        with running_child(command), links.stations(None) as stations:
            for name in UNTRUSTED:
                trials.append(untrusted_setup_off(stations[name], frames, indices[name]))
            trials.append(trusted_setup(stations["serial"], indices["serial"]))
            texts_off = {name: s.heard_texts() for name, s in stations.items()}
        stored_off = _stored(state)

        indices = {name: Indices() for name in LINK_TYPES}  # new stations, a new vehicle
        stats_on = state_dir / "loop-on.json"
        args = [*links.args(), "--loop-stats", str(stats_on)]
        if stored_off is None:
            args += ["--signing-key", KEY.hex()]
        with (
            running_child(sitl_command(state, "--speedup", "1", *args)) as child,
            links.stations(KEY) as stations,
        ):
            banner = next((line.strip() for line in child.banner if "signing:" in line), "")
            for name in LINK_TYPES:
                station = stations[name]
                mav = encoder(KEY, link_id=LINK_TYPES.index(name) + 10)
                trials.append(replay(station, frames, indices[name], mav))
                trials.append(wrong_key(station, frames, indices[name], mav))
                trials.append(old_timestamp(station, frames, indices[name], mav))
                if name in UNTRUSTED:
                    trials.append(signed_setup(station, frames, indices[name], mav))
            texts_on = {name: s.heard_texts() for name, s in stations.items()}
        return TrialRun(
            trials=trials,
            urls=dict(links.urls),
            counters_off=_counters(stats_off),
            counters_on=_counters(stats_on),
            texts_off=texts_off,
            texts_on=texts_on,
            stored_after_off=stored_off,
            stored_after_on=_stored(state),
            signing_banner_on=banner,
            elapsed_s=time.monotonic() - started,
        )


def run_signing_trials(frames: int = 10) -> list[SigningTrial]:
    """The rows for ``bench.reliability``: every trial on every link type (about 15 s)."""
    return trial_run(frames).trials


def format_trials(trials: list[SigningTrial]) -> str:
    lines = [
        f"{'link':<8} {'trial':<16} {'sent':>5} {'refused':>8} {'rightful':>10}  verdict",
    ]
    for t in trials:
        rightful = f"{t.legit_accepted}/{t.legit_sent}"
        verdict = "ok" if t.ok else "FAILED"
        lines.append(
            f"{t.link_type:<8} {t.trial:<16} {t.sent:>5} {t.refused:>8} {rightful:>10}  {verdict}"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument(
        "--frames", type=int, default=10, help=f"hostile frames per trial (1...{MAX_FRAMES})"
    )
    args = parser.parse_args(argv)
    if not 1 <= args.frames <= MAX_FRAMES:
        parser.error(f"--frames must be 1...{MAX_FRAMES}")
    run = trial_run(args.frames)
    print(format_trials(run.trials))
    on = run.counters_on
    print(
        f"vehicle's counters (signing on): replayed {on.get('signing_replayed')}, "
        f"bad signature {on.get('signing_bad_signature')}, "
        f"old timestamp {on.get('signing_old_timestamp')}, "
        f"accepted {on.get('signing_accepted')}; "
        f"SETUP_SIGNING applied: {run.counters_off.get('setup_signing')} (signing off), "
        f"{on.get('setup_signing')} (on)"
    )
    print(
        f"target: every hostile frame refused, every rightful one accepted; "
        f"{sum(t.ok for t in run.trials)}/{len(run.trials)} trials met it "
        f"in {run.elapsed_s:.1f} s"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
