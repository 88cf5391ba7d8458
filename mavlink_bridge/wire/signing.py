"""MAVLink 2 message signing: the key, our timestamps, and the check of incoming frames.

:class:`Signing` holds one vehicle's key, timestamp counter and streams and checks each
incoming frame (:meth:`Signing.verify`); :func:`key_from_text`, :func:`key_fingerprint`,
:func:`load_stored` and :func:`save_stored` read, name and keep the key in
``signing.json``. What signing does on the wire is in docs/mavlink.md (signing and the
allowlist); how it is built is in docs/architecture.md (signing).
"""

from __future__ import annotations

import contextlib
import hashlib
import hmac
import json
import os
from dataclasses import dataclass
from enum import Enum
from pathlib import Path

from autopilot.files import FileLoadError, read_text
from autopilot.storage import atomic_write_text

__all__ = [
    "KEY_BYTES",
    "MAX_STREAMS",
    "NEW_STREAM_WINDOW",
    "SIGNATURE_BYTES",
    "SIGNING_EPOCH_UNIX_S",
    "SIGNING_FILE",
    "LinkSigner",
    "Signing",
    "SigningError",
    "SigningStats",
    "StoredSigning",
    "Verdict",
    "is_off",
    "key_fingerprint",
    "key_from_passphrase",
    "key_from_text",
    "load_stored",
    "save_stored",
    "timestamp_from_unix_us",
    "unix_s_from_timestamp",
]

KEY_BYTES = 32
SIGNATURE_BYTES = 13
#: 2015-01-01 00:00:00 GMT, the signing timestamps' epoch, in Unix seconds.
SIGNING_EPOCH_UNIX_S = 1_420_070_400
#: How much older than ours a new stream's first timestamp may be: one minute.
NEW_STREAM_WINDOW = 6_000_000
#: Streams remembered (the C library's MAVLINK_MAX_SIGNING_STREAMS is 16).
MAX_STREAMS = 64
SIGNING_FILE = "signing.json"

_IFLAG_SIGNED = 0x01
_STX_V2 = 0xFD
_MAX_TIMESTAMP = (1 << 48) - 1
_US_PER_UNIT = 10
_HEX_KEY_DIGITS = 2 * KEY_BYTES


class SigningError(Exception):
    """A key that cannot be used, or a stored signing file that cannot be read."""


class Verdict(Enum):
    """What :meth:`Signing.verify` made of a frame."""

    ACCEPTED = "accepted"
    UNSIGNED = "unsigned"
    BAD_SIGNATURE = "bad signature"
    REPLAYED = "replayed"
    OLD_TIMESTAMP = "old timestamp"


@dataclass(frozen=True, slots=True, kw_only=True)
class SigningStats:
    """Counters since the state was made (a snapshot).

    ``accepted``: frames that verified. ``unsigned``: frames without a signature.
    ``bad_signature``: a signature that does not match the key. ``replayed``: a
    timestamp not after the last one of its stream. ``old_timestamp``: a new stream
    more than a minute older than our timestamp. ``signed``: frames we signed.
    ``streams_forgotten``: streams dropped to stay within :data:`MAX_STREAMS`.
    """

    accepted: int
    unsigned: int
    bad_signature: int
    replayed: int
    old_timestamp: int
    signed: int
    streams_forgotten: int

    @property
    def refused(self) -> int:
        return self.unsigned + self.bad_signature + self.replayed + self.old_timestamp


def key_from_text(text: str) -> bytes:
    """A signing key from 64 hex digits, or from a passphrase as MAVProxy makes it.

    MAVProxy's ``signing setup PASSPHRASE`` uses SHA-256 of the ASCII passphrase; so
    does this. 64 hex digits are taken as the key's bytes (MAVProxy would hash them).
    """
    text = text.strip()
    if not text:
        raise SigningError("the signing key is empty")
    if len(text) == _HEX_KEY_DIGITS:
        try:
            return bytes.fromhex(text)
        except ValueError:
            pass
    return key_from_passphrase(text)


def key_from_passphrase(passphrase: str) -> bytes:
    """SHA-256 of the ASCII ``passphrase``, always (MAVProxy's ``passphrase_to_key``)."""
    if not passphrase:
        raise SigningError("the signing passphrase is empty")
    try:
        data = passphrase.encode("ascii")
    except UnicodeEncodeError:
        raise SigningError("a signing passphrase must be ASCII (as MAVProxy requires)") from None
    return hashlib.sha256(data).digest()


def key_fingerprint(key: bytes) -> str:
    """What names a key without giving it away: the first 8 bytes of its SHA-256, in hex.

    Two ends show the same fingerprint exactly when they hold the same key; the key
    cannot be found from it (a weak passphrase can be guessed from it, as it can from
    any frame signed with it).
    """
    return hashlib.sha256(_check_key(key)).hexdigest()[:16]


def unix_s_from_timestamp(timestamp: int) -> float:
    """A signing timestamp (10 us units since 2015) as seconds since 1970."""
    return SIGNING_EPOCH_UNIX_S + timestamp * _US_PER_UNIT / 1e6


def timestamp_from_unix_us(unix_us: int) -> int:
    """A wall-clock time (microseconds since 1970) as a signing timestamp (0 before 2015)."""
    units = (unix_us - SIGNING_EPOCH_UNIX_S * 1_000_000) // _US_PER_UNIT
    return min(max(units, 0), _MAX_TIMESTAMP)


def _check_key(key: bytes) -> bytes:
    if not isinstance(key, bytes | bytearray) or len(key) != KEY_BYTES:
        raise SigningError(f"a signing key is {KEY_BYTES} bytes")
    return bytes(key)


def is_off(key: bytes) -> bool:
    """True for the all-zero key, which turns signing off."""
    return not any(key)


class Signing:
    """The signing state of one vehicle: ``key`` (32 bytes, not all zero), our timestamp."""

    def __init__(self, key: bytes, timestamp: int = 0) -> None:
        key = _check_key(key)
        if is_off(key):
            raise SigningError("the all-zero key means signing off")
        self._key = key
        self._timestamp = min(max(int(timestamp), 0), _MAX_TIMESTAMP)
        self._streams: dict[tuple[int, int, int], int] = {}
        self._accepted = 0
        self._unsigned = 0
        self._bad_signature = 0
        self._replayed = 0
        self._old_timestamp = 0
        self._signed = 0
        self._forgotten = 0

    @property
    def key(self) -> bytes:
        return self._key

    @property
    def timestamp(self) -> int:
        """The timestamp the next signed frame will carry (10 us units since 2015)."""
        return self._timestamp

    @property
    def stats(self) -> SigningStats:
        return SigningStats(
            accepted=self._accepted,
            unsigned=self._unsigned,
            bad_signature=self._bad_signature,
            replayed=self._replayed,
            old_timestamp=self._old_timestamp,
            signed=self._signed,
            streams_forgotten=self._forgotten,
        )

    def observe_clock(self, unix_us: int) -> None:
        """The wall clock now (microseconds since 1970); only ever moves us forward."""
        stamp = timestamp_from_unix_us(unix_us)
        if stamp > self._timestamp:
            self._timestamp = stamp

    def advance_to(self, timestamp: int) -> None:
        """Never sign with a timestamp below ``timestamp`` (SETUP_SIGNING's, a stored one)."""
        stamp = min(max(int(timestamp), 0), _MAX_TIMESTAMP)
        if stamp > self._timestamp:
            self._timestamp = stamp

    def signer(self, link_id: int) -> LinkSigner:
        """What a link's codec signs with: our key and timestamp, its ``link_id`` (0...255)."""
        return LinkSigner(self, link_id)

    def signature(self, frame: bytes, link_id: int) -> bytes:
        """The 13 bytes that follow ``frame`` (start marker through checksum, the signed
        flag set) on ``link_id``; takes one timestamp."""
        stamp = self._timestamp
        self._timestamp = min(stamp + 1, _MAX_TIMESTAMP)
        self._signed += 1
        tail = bytes((link_id,)) + stamp.to_bytes(6, "little")
        digest = hashlib.sha256(self._key + frame + tail).digest()
        return tail + digest[:6]

    def verify(self, raw: bytes) -> Verdict:
        """Check one whole incoming frame (start marker through signature); counts it."""
        if len(raw) < 1 + 2 + SIGNATURE_BYTES or raw[0] != _STX_V2 or not raw[2] & _IFLAG_SIGNED:
            self._unsigned += 1
            return Verdict.UNSIGNED
        expected = hashlib.sha256(self._key + raw[:-6]).digest()[:6]
        if not hmac.compare_digest(expected, raw[-6:]):
            self._bad_signature += 1
            return Verdict.BAD_SIGNATURE
        link_id = raw[-SIGNATURE_BYTES]
        stamp = int.from_bytes(raw[-12:-6], "little")
        stream = (raw[5], raw[6], link_id)
        streams = self._streams
        last = streams.get(stream)
        if last is None:
            if stamp + NEW_STREAM_WINDOW < self._timestamp:
                self._old_timestamp += 1
                return Verdict.OLD_TIMESTAMP
            if len(streams) >= MAX_STREAMS:
                del streams[next(iter(streams))]  # the stream heard least recently
                self._forgotten += 1
        elif stamp <= last:
            self._replayed += 1
            return Verdict.REPLAYED
        else:
            del streams[stream]  # re-inserted below: the dict is ordered by last heard
        streams[stream] = stamp
        if stamp > self._timestamp:
            self._timestamp = stamp
        self._accepted += 1
        return Verdict.ACCEPTED


class LinkSigner:
    """One link's view of :class:`Signing`: what :class:`~mavlink_bridge.wire.codec.Codec` calls."""

    __slots__ = ("_link_id", "_signing")

    def __init__(self, signing: Signing, link_id: int) -> None:
        if not 0 <= link_id <= 255:
            raise ValueError(f"a link id is 0...255, not {link_id}")
        self._signing = signing
        self._link_id = link_id

    @property
    def link_id(self) -> int:
        return self._link_id

    def signature(self, frame: bytes) -> bytes:
        return self._signing.signature(frame, self._link_id)


# ---------------------------------------------------------------------------------------
# The stored key.


@dataclass(frozen=True, slots=True, kw_only=True)
class StoredSigning:
    """What ``signing.json`` holds: the key (None: signing off) and the last timestamp."""

    key: bytes | None
    timestamp: int


def load_stored(state_path: Path) -> StoredSigning | None:
    """The signing file in the state directory ``state_path``; None if there is none.

    Read through :func:`autopilot.files.read_text` (a regular file of at most 64 KiB).
    Anything else than what :func:`save_stored` writes is a :class:`SigningError` of one
    line that names the file and what is wrong with it, never a guess: a key that is
    not the one stored could lock every ground station out.
    """
    path = state_path / SIGNING_FILE
    if not os.path.lexists(path):
        return None
    try:
        text = read_text(path, "signing")
    except FileLoadError as exc:
        raise SigningError(str(exc)) from None

    def bad(problem: str) -> SigningError:
        return SigningError(f"{path}: {problem} (`rover signing reset` starts afresh)")

    try:
        data = json.loads(text)
    except ValueError as exc:
        raise bad(f"not JSON ({exc})") from None
    if not isinstance(data, dict):
        raise bad(f"not a JSON object but {_json_kind(data)}")
    if "key" not in data:
        raise bad('no "key" entry')
    if "timestamp" not in data:
        raise bad('no "timestamp" entry')
    key_hex, timestamp = data["key"], data["timestamp"]
    key: bytes | None = None
    if key_hex is not None:
        if not isinstance(key_hex, str):
            raise bad(f'"key" is {_json_kind(key_hex)}, not a string of hex digits or null')
        try:
            key = bytes.fromhex(key_hex)
        except ValueError:
            raise bad('"key" is not hex digits') from None
        if len(key) != KEY_BYTES:
            raise bad(f'"key" is {len(key)} bytes, not {KEY_BYTES} ({_HEX_KEY_DIGITS} hex digits)')
        if is_off(key):
            key = None
    if not isinstance(timestamp, int) or isinstance(timestamp, bool):
        raise bad(f'"timestamp" is {_json_kind(timestamp)}, not a whole number')
    if not 0 <= timestamp <= _MAX_TIMESTAMP:
        raise bad(f'"timestamp" {timestamp} is outside 0...{_MAX_TIMESTAMP}')
    return StoredSigning(key=key, timestamp=timestamp)


def _json_kind(value: object) -> str:
    """How a JSON value is named in a message: its JSON type, and the value if short."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return f"a boolean ({str(value).lower()})"
    if isinstance(value, int | float):
        return f"a number ({value!r})"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, list):
        return "an array"
    return "an object"


def save_stored(state_path: Path, key: bytes | None, timestamp: int) -> None:
    """Store the key (None or all zeros: signing off) and timestamp, atomically."""
    if key is not None:
        key = _check_key(key)
        if is_off(key):
            key = None
    stamp = min(max(int(timestamp), 0), _MAX_TIMESTAMP)
    data = {"key": None if key is None else key.hex(), "timestamp": stamp}
    path = state_path / SIGNING_FILE
    atomic_write_text(path, json.dumps(data, indent=2) + "\n")
    # The key is a secret: for its owner's eyes only (later replacements keep the mode).
    with contextlib.suppress(OSError):
        os.chmod(path, 0o600)
