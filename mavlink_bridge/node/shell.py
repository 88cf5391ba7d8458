"""The shell around the vehicle node: bytes in and out per link, the board, the logs.

Both runners drive one :class:`Shell` (:meth:`Shell.data_in`, :meth:`Shell.cycle`,
:meth:`Shell.timer` at :meth:`Shell.next_deadline`): it owns a codec per link, the
router, the control cycle between the :class:`Board` and the node, the logs, the storage
port and signing, and nothing that touches a socket or a clock. See docs/architecture.md
(the shell).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from autopilot.messages import ActuatorSetpoint, BatterySample, SensorSample
from autopilot.vehicle import Severity
from mavlink_bridge.board.board_link import BoardLink, BoardLog
from mavlink_bridge.links.router import Router
from mavlink_bridge.links.tlog import TlogWriter
from mavlink_bridge.node.state_dir import StateDir
from mavlink_bridge.node.vehicle_node import VehicleNode
from mavlink_bridge.services.service import addressed_to_us
from mavlink_bridge.wire.codec import Codec, Frame, Stats
from mavlink_bridge.wire.messages import SetupSigning
from mavlink_bridge.wire.signing import (
    LinkSigner,
    Signing,
    SigningError,
    SigningStats,
    Verdict,
    is_off,
    save_stored,
)

RebuildNode = Callable[[float], VehicleNode]
"""Makes the node anew from the stored state: what a commanded reboot does."""


class Board(Protocol):
    """The io-board as the shell sees it: the simulated one, or a link to the real one."""

    def samples(self) -> list[SensorSample]: ...
    def battery_sample(self) -> BatterySample | None: ...
    def apply(self, setpoint: ActuatorSetpoint) -> None: ...
    def take_texts(self) -> list[tuple[int, str]]:
        """What the board says for the ground stations (severity, text) since last asked."""
        ...


#: How far the signing timestamp (10 us units) moves on between two stores of it: 30 s.
SIGNING_SAVE_PERIOD = 3_000_000


@dataclass(slots=True)
class ShellStats:
    frames_in: int = 0
    frames_out: int = 0
    forwarded: int = 0
    send_failures: int = 0
    encode_errors: int = 0
    cycles: int = 0
    save_errors: int = 0
    #: Frames dropped because signing is on and they did not verify (any reason).
    signing_refused: int = 0
    #: SETUP_SIGNING messages applied / refused (any reason: not taken here, an untrusted
    #: link, not from MAV_GCS_SYSID, armed); of those refused, how many for the link.
    setup_signing: int = 0
    setup_signing_refused: int = 0
    setup_signing_untrusted: int = 0


class Shell:
    def __init__(
        self,
        node: VehicleNode,
        board: Board,
        send: Callable[[str, bytes], bool] | None = None,
        *,
        state: StateDir | None = None,
        tlog: TlogWriter | None = None,
        board_log: BoardLog | None = None,
        unix_time_us: Callable[[float], int] = lambda now: round(now * 1e6),
        log: Callable[[str], None] = lambda text: None,
        rebuild: RebuildNode | None = None,
        signing: Signing | None = None,
        signing_stored: bool = False,
        accept_setup_signing: bool = False,
    ) -> None:
        self.node = node
        self.board = board
        self._send: Callable[[str, bytes], bool] = send or (lambda link, data: False)
        self._state = state
        self._tlog = tlog
        self._board_log = board_log
        #: The board's samples are encoded for the log (an in-process board): a board on
        #: a link has its frames logged as they arrive instead.
        self._encode_board = board_log is not None and not isinstance(board, BoardLink)
        if board_log is not None and isinstance(board, BoardLink):
            board.frame_tap = self._log_board_frame
        self._unix_time_us = unix_time_us
        self._log = log
        self._rebuild = rebuild
        self._system_id = node.system_id
        self._codecs: dict[str, Codec] = {}
        self.router = Router(node.system_id, node.component_id)
        self.stats = ShellStats()
        if state is not None:
            node.use_storage(state)
        self._signing = signing
        #: The key in use is the one in the state directory (not --signing-key's).
        self._signing_stored = signing_stored and signing is not None
        #: The timestamp stored last: it is stored again every SIGNING_SAVE_PERIOD of it.
        self._signing_saved = signing.timestamp if signing is not None else 0
        self.accept_setup_signing = accept_setup_signing
        self._link_ids: dict[str, int] = {}
        self._announced: set[tuple[str, Verdict]] = set()
        #: (link, reason) of the SETUP_SIGNING refusals already announced: once each.
        self._setup_refusals: set[tuple[str, str]] = set()
        #: Whether a link (by channel name) is trusted: only a trusted link may change the
        #: signing key. The runner sets it from its links' URLs; none is trusted until then.
        self._link_trusted: Callable[[str], bool] = lambda link: False

    def attach(
        self,
        send: Callable[[str, bytes], bool],
        unix_time_us: Callable[[float], int],
        *,
        room: Callable[[str], int] | None = None,
    ) -> None:
        """Give the shell its way out and its wall clock (the runner does, once it exists),
        and ``room``: the bytes a link would still take (a log download sends no more)."""
        self._send = send
        self._unix_time_us = unix_time_us
        self.node.telemetry.unix_time_us = self._board_time_us  # SYSTEM_TIME
        self.node.log_service.room = room

    def set_trusted_links(self, trusted: Callable[[str], bool]) -> None:
        """Say which links (by channel name) are trusted (the runner does, from its URLs)."""
        self._link_trusted = trusted

    # -- links ------------------------------------------------------------------------

    @property
    def links(self) -> tuple[str, ...]:
        return tuple(self._codecs)

    def link_up(self, link: str, now: float) -> None:
        if link not in self._codecs:
            self._codecs[link] = self._codec(link)
            if link.startswith("udpout:"):
                # A ground station there may not have spoken yet: broadcasts reach it anyway.
                self.router.set_always_forward(link)
            self.node.add_link(link, now)
            self.flush(now)

    def link_down(self, link: str) -> None:
        if self._codecs.pop(link, None) is not None:
            self.node.remove_link(link)
            self.router.forget(link)
            # Bounded by the links up: a link id may be reused (our timestamp is shared
            # and only grows, so every stream of ours still only goes forward).
            self._link_ids.pop(link, None)
            self._announced = {(name, v) for name, v in self._announced if name != link}
            self._setup_refusals = {(n, why) for n, why in self._setup_refusals if n != link}

    def codec_stats(self, link: str) -> Stats:
        return self._codecs[link].stats

    def _codec(self, link: str) -> Codec:
        codec = Codec(self._system_id, self.node.component_id)
        codec.signer = self._signer(link)
        return codec

    def _signer(self, link: str) -> LinkSigner | None:
        if self._signing is None:
            return None
        link_id = self._link_ids.setdefault(link, len(self._link_ids) % 256)
        return self._signing.signer(link_id)

    # -- signing ----------------------------------------------------------------------

    @property
    def signing(self) -> Signing | None:
        """The signing state; None while signing is off."""
        return self._signing

    @property
    def signing_stats(self) -> SigningStats | None:
        return None if self._signing is None else self._signing.stats

    def set_signing(self, signing: Signing | None) -> None:
        """Turn signing on with a new key (or off, None) on every link, from now on."""
        self._signing = signing
        self._announced.clear()
        for link, codec in self._codecs.items():
            codec.signer = self._signer(link)

    def _verified(self, frames: list[Frame], link: str, stamp: int) -> list[Frame]:
        """The frames that verify; the others counted, and announced once per link."""
        signing = self._signing
        assert signing is not None
        signing.observe_clock(stamp)
        kept: list[Frame] = []
        for frame in frames:
            verdict = signing.verify(frame.raw)
            if verdict is Verdict.ACCEPTED:
                kept.append(frame)
                continue
            self.stats.signing_refused += 1
            if (link, verdict) not in self._announced:
                self._announced.add((link, verdict))
                text = f"Signing: {verdict.value} message refused on link {link}"
                self._log(text)
                self.node.announce(Severity.WARNING, text)
        return kept

    def handle_setup_signing(
        self, frame: Frame, message: SetupSigning, link: str, now: float
    ) -> None:
        """SETUP_SIGNING addressed to us on ``link``: a new key and timestamp, or signing off.

        Accepted only on a trusted link (``set_trusted_links``: serial links by default,
        network links marked trusted in their URL), never while armed (a new key
        mid-drive would cut every ground station off), and, with MAV_OPTIONS 1, only
        from MAV_GCS_SYSID. SETUP_SIGNING also passes the signing check first like any
        message, so while signing is on it must be signed with the key in use, on a
        trusted link too. Each refusal is counted, and announced once per link and
        reason (a flood of them must not become a flood of STATUSTEXT).

        How this follows ArduPilot (``GCS_Signing.cpp``, ``accept_unsigned_callback``):
        ArduPilot takes SETUP_SIGNING on any channel once it passed the signing check,
        and lets every unsigned frame through on channel 0, the USB port, "assumed to
        be secure". So while signing is off anyone on any link, a radio or an open UDP
        port, can set a key nobody else has and lock every station out (issue 19);
        USB is its way back. Here the trusted link plays USB's part for SETUP_SIGNING
        only: a serial port may be a telemetry radio, so a trusted link does not take
        unsigned frames while signing is on, and a forgotten key is cleared where the
        vehicle runs, with ``rover signing reset`` (or ``set``) on its state directory.

        An all-zero key turns signing off. The key and the timestamp are stored in the
        state directory before they are used; a setup that cannot be stored is refused
        ("Storage failed: ..."), the key in use unchanged. A shell whose
        ``accept_setup_signing`` is False (the default, so the lockstep simulator's)
        ignores SETUP_SIGNING altogether; ``rover sitl`` and ``rover run`` set it.
        """
        node = self.node
        if not self.accept_setup_signing:
            self.stats.setup_signing_refused += 1
            return
        if not self._link_trusted(link):
            self.stats.setup_signing_untrusted += 1
            self._refuse_setup(
                link, "untrusted", f"Signing: setup refused on untrusted link {link}"
            )
            return
        if not node.gcs_allowed(frame.src_system):
            self._refuse_setup(link, "gcs", "Signing: setup refused, not from MAV_GCS_SYSID")
            return
        if node.vehicle.armed:
            self._refuse_setup(link, "armed", "Signing: setup refused while armed")
            return
        key = bytes(message.secret_key)
        timestamp = int(message.initial_timestamp)
        signing: Signing | None = None
        if is_off(key):
            stored_timestamp = self._signing.timestamp if self._signing is not None else timestamp
            text = "Signing: off"
        else:
            signing = Signing(key, timestamp)
            if self._signing is not None:
                signing.advance_to(self._signing.timestamp)
            signing.observe_clock(self._unix_time_us(now))
            stored_timestamp = signing.timestamp
            text = "Signing: key set"
        # Stored before it is used: a key in use that a restart would not load (or an
        # "off" that a restart would undo) is a lock-out waiting to happen.
        if not self._save_signing(None if signing is None else key, stored_timestamp):
            self.stats.setup_signing_refused += 1
            return
        self.set_signing(signing)
        self.stats.setup_signing += 1
        self._log(text)
        node.announce(Severity.INFO, text)
        self._signing_stored = signing is not None

    def _refuse_setup(self, link: str, reason: str, text: str) -> None:
        """Count a refused SETUP_SIGNING; say ``text`` the first time per link and reason."""
        self.stats.setup_signing_refused += 1
        if (link, reason) in self._setup_refusals:
            return
        self._setup_refusals.add((link, reason))
        self._log(text)
        self.node.announce(Severity.WARNING, text)

    def _store_signing_timestamp(self) -> None:
        """Store the stored key's timestamp once it moved SIGNING_SAVE_PERIOD on.

        The next run signs from the stored timestamp on a computer without a clock, and
        accepts no frame older than it: stored only at exit, a ``kill -9`` or a power cut
        would open every frame of the whole run to a replay; stored every 30 s (as
        ArduPilot does), the last 30 s at most.
        """
        signing = self._signing
        if signing is None or not self._signing_stored:
            return
        if signing.timestamp - self._signing_saved >= SIGNING_SAVE_PERIOD:
            self._save_signing(signing.key, signing.timestamp)

    def _save_signing(self, key: bytes | None, timestamp: int) -> bool:
        """Store the key and timestamp (nothing without a state directory); False if refused."""
        self._signing_saved = timestamp
        if self._state is None:
            return True
        try:
            save_stored(self._state.path, key, timestamp)
        except (OSError, SigningError) as exc:
            self.stats.save_errors += 1
            self._log(f"cannot save the signing key: {exc}")
            self.node.announce_error(f"Storage failed: {exc}")
            return False
        return True

    def data_in(self, link: str, data: bytes, now: float) -> None:
        """Bytes that arrived on ``link``: parse, log, forward, hand to the node, reply."""
        if link not in self._codecs:
            self.link_up(link, now)
        frames = self._codecs[link].parse(data)
        if not frames:
            return
        stamp = self._unix_time_us(now)
        if self._signing is not None:
            frames = self._verified(frames, link, stamp)
        for frame in frames:
            self.stats.frames_in += 1
            if self._tlog is not None and frame.raw:
                self._tlog.write(stamp, frame.raw)
            for_us, forward_to = self.router.route(frame, link)
            for other in forward_to:
                if self._send(other, frame.raw):
                    self.stats.forwarded += 1
                else:
                    self.stats.send_failures += 1
            if not for_us:
                continue
            message = frame.message
            if isinstance(message, SetupSigning):
                if addressed_to_us(
                    message.target_system,
                    message.target_component,
                    self._system_id,
                    self.node.component_id,
                ):
                    self.handle_setup_signing(frame, message, link, now)
                continue
            self.node.receive(frame, link, now)
        # Whatever changed is on disk already: the services store before they reply.
        self.flush(now)

    # -- time -------------------------------------------------------------------------

    def cycle(self, now: float) -> None:
        """One control cycle: board samples in, setpoint out, replies and telemetry sent."""
        board = self.board
        node = self.node
        samples = board.samples()
        battery = board.battery_sample()
        if self._encode_board and self._board_log is not None:
            try:
                self._board_log.write_samples(samples, battery, now, self._board_time_us)
            except OSError as exc:
                self._board_log_failed(exc)
        output = node.control_step(now, samples, battery)
        board.apply(output.setpoint)
        for severity, text in board.take_texts():
            node.announce(severity, text)
        self.stats.cycles += 1
        self.flush(now)
        if self._signing is not None:
            self._store_signing_timestamp()
        if node.take_reboot():
            self._reboot(now)

    def _reboot(self, now: float) -> None:
        """Replace the node with one made from the stored state (its ACK has gone out)."""
        if self._rebuild is None:
            self._log("reboot requested, but this shell cannot rebuild the vehicle")
            return
        self._log("rebooting")
        node = self._rebuild(now)
        node.use_storage(self._state)
        node.truth = self.node.truth  # the same simulated world goes on
        node.telemetry.unix_time_us = self.node.telemetry.unix_time_us  # and its clock
        node.log_service.room = self.node.log_service.room  # and its links
        links = tuple(self._codecs)
        if node.system_id != self._system_id:
            # MAV_SYSID changed: new ids on every link, and a router that knows them.
            self._system_id = node.system_id
            self.router = Router(node.system_id, node.component_id)
            self.node = node
            self._codecs = {link: self._codec(link) for link in links}
        self.node = node
        for link in links:
            node.add_link(link, now)
            if link.startswith("udpout:"):
                self.router.set_always_forward(link)
        self.flush(now)

    # -- the board log --------------------------------------------------------------------

    @property
    def board_log(self) -> BoardLog | None:
        """The board log being written; None when off, closed, or refused by the file system."""
        return self._board_log

    def _log_board_frame(self, raw: bytes, now: float) -> None:
        log = self._board_log
        if log is None:
            return
        try:
            log.write_frame(self._board_time_us(now), raw)
        except OSError as exc:
            self._board_log_failed(exc)

    def _board_time_us(self, now: float) -> int:
        """The board log's stamp: the run's start on the wall clock plus the vehicle's
        own time, so that a replay runs on the clock the vehicle ran on (at any
        ``--speedup``)."""
        return self._unix_time_us(0.0) + round(now * 1e6)

    def _board_log_failed(self, exc: OSError) -> None:
        log, self._board_log = self._board_log, None
        self._encode_board = False
        if log is None:
            return
        text = f"Board log stopped: {exc.strerror or exc}"
        self._log(f"{text} ({log.path})")
        self.node.announce_error(text)
        # What it still kept is lost with the file system's refusal.
        with contextlib.suppress(OSError):
            log.close()

    def next_deadline(self) -> float | None:
        return self.node.next_deadline()

    def timer(self, now: float) -> None:
        self.node.on_timer(now)
        self.flush(now)

    def flush(self, now: float) -> None:
        """Encode and send everything the node has to say now."""
        outgoing = self.node.messages_to_send(now)
        if not outgoing:
            return
        stamp = self._unix_time_us(now)
        if self._signing is not None:
            self._signing.observe_clock(stamp)
        links = self._codecs
        for item in outgoing:
            targets = links if item.to is None else (item.to,)
            for link in targets:
                codec = links.get(link)
                if codec is None:
                    continue
                try:
                    data = codec.encode(item.message)
                except (ValueError, TypeError) as exc:
                    self.stats.encode_errors += 1
                    self._log(f"cannot encode {type(item.message).__name__}: {exc}")
                    continue
                self.stats.frames_out += 1
                if self._tlog is not None:
                    self._tlog.write(stamp, data)
                if not self._send(link, data):
                    self.stats.send_failures += 1

    def close(self) -> None:
        """Close the logs (every change was stored when it was accepted).

        With the stored key in use, its timestamp is stored too: the floor of the next
        run's, for a computer that starts without a clock.
        """
        if self._signing is not None and self._signing_stored:
            self._save_signing(self._signing.key, self._signing.timestamp)
        try:
            if self._tlog is not None:
                self._tlog.close()
        finally:
            board_log, self._board_log = self._board_log, None
            self._encode_board = False
            if board_log is not None:
                board_log.close()
