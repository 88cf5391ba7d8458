"""``rover signing show|set|reset``: the MAVLink signing key of a state directory, locally.

The way to provision or recover a vehicle's key on its own computer, with no link:
:func:`run_show`, :func:`run_set` and :func:`run_reset`. The commands and their rules
are in docs/mavlink.md (signing and the allowlist).
"""

from __future__ import annotations

import argparse
import secrets
import time
from datetime import UTC, datetime
from pathlib import Path

from mavlink_bridge.node.state_dir import StateDir, StateError, default_state_dir
from mavlink_bridge.wire.signing import (
    KEY_BYTES,
    SIGNING_FILE,
    SigningError,
    StoredSigning,
    is_off,
    key_fingerprint,
    key_from_passphrase,
    load_stored,
    save_stored,
    timestamp_from_unix_us,
    unix_s_from_timestamp,
)
from rover.errors import UsageError

__all__ = ["GENERATED_PASSPHRASE_BYTES", "key_of", "register"]

#: Random bytes behind a generated passphrase (as URL-safe base64: 32 characters).
GENERATED_PASSPHRASE_BYTES = 24


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "signing",
        help="show, set or reset the MAVLink signing key of a state directory",
        description="Show, set or reset the MAVLink 2 signing key a vehicle stores in its "
        "state directory (signing.json), without a link: how a locked-out vehicle is "
        "recovered. set and reset refuse while a vehicle runs on the directory.",
    )
    actions = p.add_subparsers(dest="action", required=True, metavar="ACTION")

    show = actions.add_parser("show", help="whether signing is on, the key's fingerprint")
    show.add_argument("--reveal", action="store_true", help="print the key itself too")
    _state_dir_option(show)
    show.set_defaults(func=run_show)

    put = actions.add_parser("set", help="store a new key: KEY, --passphrase or --generate")
    which = put.add_mutually_exclusive_group(required=True)
    which.add_argument("key", nargs="?", metavar="KEY", help="the key: 64 hex digits")
    which.add_argument(
        "--passphrase",
        metavar="TEXT",
        help="the key is SHA-256 of TEXT, as MAVProxy's `signing setup TEXT` makes it",
    )
    which.add_argument(
        "--generate",
        action="store_true",
        help="a random passphrase, printed once with its key",
    )
    _state_dir_option(put)
    put.set_defaults(func=run_set)

    reset = actions.add_parser("reset", help="turn signing off (remove the key)")
    _state_dir_option(reset)
    reset.set_defaults(func=run_reset)


def _state_dir_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--state-dir", type=Path, help=f"default: {default_state_dir()}")


def key_of(args: argparse.Namespace) -> tuple[bytes, str | None]:
    """The key ``set`` was given, and the passphrase to print once (``--generate``)."""
    try:
        if args.generate:
            passphrase = secrets.token_urlsafe(GENERATED_PASSPHRASE_BYTES)
            return key_from_passphrase(passphrase), passphrase
        if args.passphrase is not None:
            return key_from_passphrase(args.passphrase), None
    except SigningError as exc:
        raise UsageError(str(exc)) from None
    text = args.key.strip()
    digits = 2 * KEY_BYTES
    try:
        key = bytes.fromhex(text)
    except ValueError:
        raise UsageError(
            f"KEY must be {digits} hex digits (0-9, a-f); for a passphrase use --passphrase"
        ) from None
    if len(key) != KEY_BYTES:
        raise UsageError(f"KEY must be {digits} hex digits, not {len(text)} characters")
    if is_off(key):
        raise UsageError("the all-zero key means signing off: use `rover signing reset`")
    return key, None


def _state_path(args: argparse.Namespace) -> Path:
    path: Path = args.state_dir or default_state_dir()
    return path


def _existing(path: Path) -> Path:
    if not path.exists():
        raise UsageError(f"no state directory {path}")
    if not path.is_dir():
        raise UsageError(f"{path} is not a directory")
    return path


def _floor(path: Path) -> int:
    """The timestamp to store: the stored one or now, whichever is later.

    An unreadable file (the reason to run ``set``/``reset``) gives no floor but now.
    """
    now = timestamp_from_unix_us(time.time_ns() // 1000)
    try:
        stored = load_stored(path)
    except SigningError:
        return now
    return now if stored is None else max(now, stored.timestamp)


def _store(path: Path, key: bytes | None) -> None:
    """Write ``signing.json`` under the directory's lock (refused while a vehicle holds it)."""
    try:
        state = StateDir(path)
    except StateError as exc:
        # A running vehicle holds its key in memory and stores it again at exit.
        hint = ": stop the vehicle first" if "in use" in str(exc) else ""
        raise UsageError(f"{exc}{hint}") from None
    try:
        save_stored(path, key, _floor(path))
    except (OSError, SigningError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else exc
        raise UsageError(f"cannot write {path / SIGNING_FILE}: {reason}") from None
    finally:
        state.close()


def _describe(stored: StoredSigning | None, *, reveal: bool) -> list[str]:
    if stored is None:
        return ["signing: off (no signing file)"]
    when = datetime.fromtimestamp(unix_s_from_timestamp(stored.timestamp), UTC)
    stamp = f"timestamp: {stored.timestamp} ({when:%Y-%m-%d %H:%M:%S} UTC)"
    if stored.key is None:
        return ["signing: off (reset, or SETUP_SIGNING of zeros)", stamp]
    lines = ["signing: on", f"key fingerprint: {key_fingerprint(stored.key)}"]
    if reveal:
        lines.append(f"key: {stored.key.hex()}")
    return [*lines, stamp]


def run_show(args: argparse.Namespace) -> int:
    path = _existing(_state_path(args))
    try:
        stored = load_stored(path)
    except SigningError as exc:
        raise UsageError(str(exc)) from None
    print(f"state directory: {path}")
    for line in _describe(stored, reveal=args.reveal):
        print(line)
    return 0


def run_set(args: argparse.Namespace) -> int:
    key, passphrase = key_of(args)
    path = _state_path(args)
    _store(path, key)
    print(f"signing: on, key fingerprint {key_fingerprint(key)}, stored in {path / SIGNING_FILE}")
    if passphrase is not None:
        print(f"passphrase: {passphrase}")
        print(f"key: {key.hex()}")
        print(
            "(shown once: give the passphrase to the ground station, e.g. MAVProxy "
            "`signing key PASSPHRASE`, or the key to --signing-key)"
        )
    return 0


def run_reset(args: argparse.Namespace) -> int:
    path = _existing(_state_path(args))
    _store(path, None)
    print(f"signing: off, stored in {path / SIGNING_FILE}")
    return 0
