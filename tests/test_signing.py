"""MAVLink 2 signing and the ground-station allowlist, sans-IO, in simulated time.

The signatures are checked byte for byte against pymavlink's for the same key,
timestamp and link id, and in both directions (pymavlink accepts ours, we accept
pymavlink's). The replay rules are the MAVLink C library's. The shell's gate, its
announcements, SETUP_SIGNING and the allowlist run on the lockstep simulator, with
in-memory ground stations whose codecs sign or do not.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from MAVProxy.modules.mavproxy_signing import SigningModule  # type: ignore[import-untyped]
from pymavlink.dialects.v20 import ardupilotmega as mav2
from test_command_service import QGC, FakeTarget, ack, long, send
from test_command_service import Peer as CommandPeer

from mavlink_bridge.services.command_service import (
    OPEN_COMMANDS,
    CommandService,
    MavCommand,
    MavResult,
)
from mavlink_bridge.wire.codec import Codec
from mavlink_bridge.wire.messages import (
    CommandAck,
    CommandLong,
    Heartbeat,
    Message,
    MessageInterval,
    MissionCount,
    MissionRequest,
    MissionRequestInt,
    ParamRequestRead,
    ParamSet,
    ParamValue,
    SetMode,
    SetPositionTargetLocalNed,
    SetupSigning,
    Statustext,
)
from mavlink_bridge.wire.signing import (
    MAX_STREAMS,
    NEW_STREAM_WINDOW,
    SIGNING_EPOCH_UNIX_S,
    Signing,
    SigningError,
    StoredSigning,
    Verdict,
    key_from_text,
    load_stored,
    save_stored,
    timestamp_from_unix_us,
    unix_s_from_timestamp,
)
from rover.errors import UsageError
from rover.sitl_cmd import signing_of
from sitl.mavlink_sitl import LockstepSitl, Peer
from sitl.scenario import load_scenario
from sitl.scenarios import bundled

KEY = bytes(range(1, 33))
OTHER_KEY = bytes(range(101, 133))
HEARTBEAT = Heartbeat(
    type=6, autopilot=8, base_mode=0, custom_mode=0, system_status=4, mavlink_version=3
)
MODE_MANUAL = 0
MODE_HOLD = 4
T0 = 1_000_000_000  # a signing timestamp (10 us units since 2015): mid-2018


def pymavlink_signed(key: bytes, link_id: int, timestamp: int, system: int = 1) -> Any:
    """A pymavlink MAVLink 2 encoder that signs as ``link_id`` from ``timestamp``."""
    mav = mav2.MAVLink(None, srcSystem=system, srcComponent=1)
    mav.signing.secret_key = key
    mav.signing.link_id = link_id
    mav.signing.timestamp = timestamp
    mav.signing.sign_outgoing = True
    return mav


def signed_codec(key: bytes, link_id: int, timestamp: int, system: int = 1) -> Codec:
    return Codec(system, 1, signer=Signing(key, timestamp).signer(link_id))


# ---------------------------------------------------------------------------------------
# Keys and timestamps.


def test_a_passphrase_makes_the_key_mavproxy_makes() -> None:
    for passphrase in ("rover", "correct horse battery staple", "x" * 63):
        assert key_from_text(passphrase) == SigningModule.passphrase_to_key(None, passphrase)
        assert key_from_text(passphrase) == hashlib.sha256(passphrase.encode()).digest()


def test_64_hex_digits_are_the_key_itself_and_bad_text_is_refused() -> None:
    assert key_from_text(KEY.hex()) == KEY
    assert key_from_text(KEY.hex().upper()) == KEY
    # 64 characters that are not hex: a passphrase like any other.
    assert key_from_text("g" * 64) == hashlib.sha256(b"g" * 64).digest()
    for bad in ("", "   ", "clé"):
        with pytest.raises(SigningError):
            key_from_text(bad)


def test_timestamps_count_10_us_since_2015() -> None:
    epoch_us = SIGNING_EPOCH_UNIX_S * 1_000_000
    assert timestamp_from_unix_us(epoch_us) == 0
    assert timestamp_from_unix_us(epoch_us + 1_000_000) == 100_000
    assert timestamp_from_unix_us(epoch_us + 15) == 1
    assert timestamp_from_unix_us(0) == 0  # before 2015: no negative timestamps


def test_the_zero_key_and_a_short_key_are_not_signing_keys() -> None:
    with pytest.raises(SigningError):
        Signing(bytes(32))
    with pytest.raises(SigningError):
        Signing(b"short")


# ---------------------------------------------------------------------------------------
# Signatures: pymavlink's, byte for byte.


def test_signed_frames_are_byte_identical_to_pymavlinks() -> None:
    ours = signed_codec(KEY, 7, T0)
    theirs = pymavlink_signed(KEY, 7, T0)
    cases: list[tuple[Message, Any]] = [
        (HEARTBEAT, mav2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)),
        (
            Statustext(severity=4, text="Signing: unsigned message refused"),
            mav2.MAVLink_statustext_message(4, b"Signing: unsigned message refused", 0, 0),
        ),
        (
            CommandLong(
                target_system=1, target_component=1, command=400, confirmation=0,
                param1=1.0, param2=0.0, param3=0.0, param4=0.0, param5=0.0, param6=0.0,
                param7=0.0,
            ),
            mav2.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0),
        ),
    ]  # fmt: skip
    for record, message in cases:
        assert ours.encode(record) == message.pack(theirs)
        theirs.seq += 1  # pymavlink steps the sequence in send(), not in pack()


@pytest.mark.slow
@settings(max_examples=100, deadline=None)
@given(
    key=st.binary(min_size=32, max_size=32).filter(any),
    link_id=st.integers(0, 255),
    timestamp=st.integers(0, 2**47),
    custom_mode=st.integers(0, 2**32 - 1),
    system=st.integers(1, 255),
)
def test_any_key_link_and_timestamp_sign_as_pymavlink_does(
    key: bytes, link_id: int, timestamp: int, custom_mode: int, system: int
) -> None:
    ours = signed_codec(key, link_id, timestamp, system)
    theirs = pymavlink_signed(key, link_id, timestamp, system)
    for _ in range(3):  # the timestamp and sequence step alike
        record = Heartbeat(
            type=10, autopilot=3, base_mode=1, custom_mode=custom_mode, system_status=3,
            mavlink_version=3,
        )  # fmt: skip
        message = mav2.MAVLink_heartbeat_message(10, 3, 1, custom_mode, 3, 3)
        assert ours.encode(record) == message.pack(theirs)
        theirs.seq += 1


def test_pymavlink_accepts_our_signed_frames_and_we_accept_its() -> None:
    wire = signed_codec(KEY, 3, T0).encode(HEARTBEAT)
    receiver = mav2.MAVLink(None)
    receiver.signing.secret_key = KEY
    receiver.signing.timestamp = T0
    message = receiver.parse_char(wire)
    assert message is not None and message.get_type() == "HEARTBEAT"
    assert message.get_signed()

    data = mav2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(pymavlink_signed(KEY, 9, T0, 255))
    (frame,) = Codec(1, 1).parse(data)
    assert frame.signed and frame.raw == data
    assert Signing(KEY, T0).verify(frame.raw) is Verdict.ACCEPTED
    assert Signing(OTHER_KEY, T0).verify(frame.raw) is Verdict.BAD_SIGNATURE


def test_the_unsigned_path_of_the_codec_is_unchanged() -> None:
    plain = Codec(1, 1).encode(HEARTBEAT)
    assert plain == mav2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(mav2.MAVLink(None, 1, 1))
    assert plain[2] == 0  # no incompatibility flag
    signed = signed_codec(KEY, 0, T0).encode(HEARTBEAT)
    assert signed[2] == 1 and len(signed) == len(plain) + 13
    codec = Codec(1, 1, signer=Signing(KEY).signer(0))
    codec.signer = None  # signing turned off on a live codec
    assert codec.encode(HEARTBEAT) == plain


# ---------------------------------------------------------------------------------------
# Verification: the spec's rules, per (system, component, link id) stream.


def signed_frames(
    key: bytes, link_id: int, timestamps: list[int], system: int = 255
) -> list[bytes]:
    out = []
    for stamp in timestamps:
        codec = Codec(system, 190, signer=Signing(key, stamp).signer(link_id))
        out.append(codec.encode(HEARTBEAT))
    return out


def test_a_replayed_or_reordered_frame_is_refused() -> None:
    signing = Signing(KEY, T0)
    first, second, third = signed_frames(KEY, 0, [T0 + 10, T0 + 20, T0 + 30])
    assert signing.verify(first) is Verdict.ACCEPTED
    assert signing.verify(third) is Verdict.ACCEPTED
    assert signing.verify(second) is Verdict.REPLAYED  # older than the stream's last
    assert signing.verify(third) is Verdict.REPLAYED  # the same timestamp again
    stats = signing.stats
    assert (stats.accepted, stats.replayed, stats.refused) == (2, 2, 2)


def test_streams_are_per_system_component_and_link_id() -> None:
    signing = Signing(KEY, T0)
    (late,) = signed_frames(KEY, 0, [T0 + 100])
    (early_other_link,) = signed_frames(KEY, 1, [T0 + 50])
    (early_other_system,) = signed_frames(KEY, 0, [T0 + 50], system=254)
    assert signing.verify(late) is Verdict.ACCEPTED
    assert signing.verify(early_other_link) is Verdict.ACCEPTED
    assert signing.verify(early_other_system) is Verdict.ACCEPTED


def test_a_new_stream_must_be_within_a_minute_of_our_timestamp() -> None:
    signing = Signing(KEY, T0)
    (too_old,) = signed_frames(KEY, 0, [T0 - NEW_STREAM_WINDOW - 1])
    (just_in,) = signed_frames(KEY, 1, [T0 - NEW_STREAM_WINDOW])
    assert signing.verify(too_old) is Verdict.OLD_TIMESTAMP
    assert signing.verify(just_in) is Verdict.ACCEPTED
    assert signing.stats.old_timestamp == 1


def test_an_accepted_later_timestamp_moves_ours_forward_and_the_clock_never_back() -> None:
    signing = Signing(KEY, T0)
    (frame,) = signed_frames(KEY, 0, [T0 + 5000])
    assert signing.verify(frame) is Verdict.ACCEPTED
    assert signing.timestamp == T0 + 5000
    signing.observe_clock(0)  # a clock that went back (or a 1970 clock): ignored
    assert signing.timestamp == T0 + 5000
    signing.observe_clock((SIGNING_EPOCH_UNIX_S + 20_000) * 1_000_000)
    assert signing.timestamp == 20_000 * 100_000
    codec = Codec(1, 1, signer=signing.signer(4))
    stamps = [int.from_bytes(codec.encode(HEARTBEAT)[-12:-6], "little") for _ in range(3)]
    assert stamps == [2_000_000_000, 2_000_000_001, 2_000_000_002]  # one step per frame


def test_a_forged_frame_neither_creates_nor_moves_a_stream() -> None:
    signing = Signing(KEY, T0)
    (forged,) = signed_frames(OTHER_KEY, 0, [T0 + 10**9])
    (genuine,) = signed_frames(KEY, 0, [T0 + 10])
    assert signing.verify(forged) is Verdict.BAD_SIGNATURE
    assert signing.timestamp == T0
    assert signing.verify(genuine) is Verdict.ACCEPTED  # not locked out by the forger
    tampered = bytearray(genuine)
    tampered[-12] ^= 1  # its timestamp changed: the signature no longer matches
    assert signing.verify(bytes(tampered)) is Verdict.BAD_SIGNATURE


def test_unsigned_frames_mavlink_1_included_are_refused() -> None:
    signing = Signing(KEY, T0)
    v1 = mav2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(
        mav2.MAVLink(None, 255, 190), force_mavlink1=True
    )
    assert v1[0] == 0xFE
    assert signing.verify(Codec(255, 190).encode(HEARTBEAT)) is Verdict.UNSIGNED
    assert signing.verify(v1) is Verdict.UNSIGNED
    assert signing.verify(b"") is Verdict.UNSIGNED
    assert signing.stats.unsigned == 3


def test_streams_are_bounded_the_least_recently_heard_forgotten_first() -> None:
    signing = Signing(KEY, T0)
    for system in range(1, MAX_STREAMS + 1):
        (frame,) = signed_frames(KEY, 0, [T0 + system], system=system)
        assert signing.verify(frame) is Verdict.ACCEPTED
    (again,) = signed_frames(KEY, 0, [T0 + 1000], system=1)  # stream 1 heard again
    assert signing.verify(again) is Verdict.ACCEPTED
    (new,) = signed_frames(KEY, 0, [T0 + 2000], system=200)
    assert signing.verify(new) is Verdict.ACCEPTED
    assert signing.stats.streams_forgotten == 1
    # Stream 2 (least recently heard) was forgotten: its old frame is a new stream now.
    # Stream 1 was kept: its old frame is still a replay.
    (stale_1,) = signed_frames(KEY, 0, [T0 + 1], system=1)
    assert signing.verify(stale_1) is Verdict.REPLAYED
    (stale_2,) = signed_frames(KEY, 0, [T0 + 2], system=2)
    assert signing.verify(stale_2) is Verdict.ACCEPTED


# ---------------------------------------------------------------------------------------
# The shell: the gate on every ground-station link.


def lockstep(tmp_path: Path | None = None, *, signing: Signing | None = None) -> LockstepSitl:
    sitl = LockstepSitl(load_scenario(bundled()["square_ideal"]), tmp_path)
    sitl.shell.set_signing(signing)
    return sitl


def keyed(peer: Peer, key: bytes, link_id: int = 0, timestamp: int = 0) -> Peer:
    peer.codec.signer = Signing(key, timestamp).signer(link_id)
    return peer


def request_version() -> CommandLong:
    return CommandLong(
        target_system=1, target_component=1, command=512, confirmation=0, param1=148.0,
        param2=0.0, param3=0.0, param4=0.0, param5=0.0, param6=0.0, param7=0.0,
    )  # fmt: skip


def acks_of(peer: Peer) -> list[tuple[int, int]]:
    return [(m.command, m.result) for m in peer.of_type(CommandAck)]


def texts_of(peer: Peer) -> list[str]:
    """The STATUSTEXTs received, chunks of one text (same non-zero id) joined."""
    texts: list[str] = []
    last_id = 0
    for m in peer.of_type(Statustext):
        if m.id and m.id == last_id:
            texts[-1] += m.text
        else:
            texts.append(m.text)
        last_id = m.id
    return texts


def test_unsigned_commands_get_nothing_and_are_announced_once_per_link() -> None:
    sitl = lockstep(signing=Signing(KEY))
    stranger = sitl.connect("udp:stranger")
    owner = keyed(sitl.connect("udp:owner"), KEY)
    for _ in range(3):
        stranger.send(request_version())
    assert acks_of(stranger) == []
    assert sitl.shell.stats.signing_refused == 3
    stats = sitl.shell.signing_stats
    assert stats is not None and stats.unsigned == 3
    refusal = "Signing: unsigned message refused on link udp:stranger"
    assert texts_of(owner).count(refusal) == 1
    assert texts_of(stranger).count(refusal) == 1  # signed, but readable without the key

    owner.take()
    owner.send(request_version())
    assert acks_of(owner) == [(512, 0)]
    assert sitl.shell.stats.signing_refused == 3


def test_everything_the_vehicle_sends_is_signed_and_verifies() -> None:
    sitl = lockstep(signing=Signing(KEY))
    owner = keyed(sitl.connect("udp:owner"), KEY)
    sitl.step(2.0)
    owner.send(request_version())
    frames = owner.take()
    assert len(frames) > 20
    checker = Signing(KEY)
    assert {checker.verify(f.raw) for f in frames} == {Verdict.ACCEPTED}
    assert all(f.signed for f in frames)


def test_a_replayed_command_is_refused_and_announced() -> None:
    sitl = lockstep(signing=Signing(KEY))
    owner = keyed(sitl.connect("udp:owner"), KEY)
    wire = owner.codec.encode(request_version())
    sitl.shell.data_in("udp:owner", wire, sitl.now)
    sitl.shell.data_in("udp:owner", wire, sitl.now)  # captured and sent again
    assert acks_of(owner) == [(512, 0)]
    assert "Signing: replayed message refused on link udp:owner" in texts_of(owner)
    stats = sitl.shell.signing_stats
    assert stats is not None and stats.replayed == 1


def test_a_refused_frame_is_not_forwarded_to_other_links() -> None:
    sitl = lockstep(signing=Signing(KEY))
    keyed(sitl.connect("udp:a"), KEY).send(HEARTBEAT)
    sitl.connect("udp:b").send(HEARTBEAT)
    forwarded = sitl.shell.stats.forwarded
    sitl.connect("udp:c").send(HEARTBEAT)  # unsigned broadcast: goes nowhere
    assert sitl.shell.stats.forwarded == forwarded


def test_without_a_key_nothing_changes() -> None:
    sitl = lockstep()
    gcs = sitl.connect("udp:gcs")
    gcs.send(request_version())
    assert acks_of(gcs) == [(512, 0)]
    assert not any(f.signed for f in gcs.take())
    assert sitl.shell.signing_stats is None


# ---------------------------------------------------------------------------------------
# SETUP_SIGNING.


def setup_signing(key: bytes, timestamp: int = T0) -> SetupSigning:
    return SetupSigning(
        target_system=1, target_component=1, secret_key=tuple(key), initial_timestamp=timestamp
    )


SERIAL = "serial:/dev/ttyUSB0:57600"  # the name of a trusted link in these tests


def taking_setup(sitl: LockstepSitl, *trusted: str) -> LockstepSitl:
    """The shell takes SETUP_SIGNING (as rover sitl's), on the ``trusted`` links only."""
    sitl.shell.accept_setup_signing = True
    sitl.shell.set_trusted_links(lambda link: link in trusted)
    return sitl


def test_setup_signing_sets_the_key_and_timestamp_and_stores_them(tmp_path: Path) -> None:
    sitl = taking_setup(lockstep(tmp_path), SERIAL)
    gcs = sitl.connect(SERIAL)
    gcs.send(setup_signing(KEY, T0))
    assert "Signing: key set" in texts_of(gcs)
    signing = sitl.shell.signing
    assert signing is not None and signing.key == KEY and signing.timestamp >= T0
    assert load_stored(tmp_path) == StoredSigning(key=KEY, timestamp=T0)
    gcs.take()
    gcs.send(request_version())  # still unsigned: refused now
    assert acks_of(gcs) == []
    keyed(gcs, KEY, timestamp=T0)
    gcs.send(request_version())
    assert acks_of(gcs) == [(512, 0)]


def test_a_zero_key_turns_signing_off_and_only_a_key_holder_may_send_it(tmp_path: Path) -> None:
    sitl = taking_setup(lockstep(tmp_path, signing=Signing(KEY, T0)), SERIAL)
    gcs = sitl.connect(SERIAL)
    gcs.send(setup_signing(bytes(32)))  # unsigned: refused like anything else, trusted or not
    assert sitl.shell.signing is not None
    keyed(gcs, KEY, timestamp=T0)
    gcs.send(setup_signing(bytes(32)))
    assert sitl.shell.signing is None
    assert "Signing: off" in texts_of(gcs)
    stored = load_stored(tmp_path)
    assert stored is not None and stored.key is None
    gcs.codec.signer = None
    gcs.take()
    gcs.send(request_version())
    assert acks_of(gcs) == [(512, 0)]


def test_setup_signing_is_refused_while_armed_from_strangers_and_by_default() -> None:
    sitl = lockstep()
    gcs = sitl.connect("udp:gcs")
    gcs.send(setup_signing(KEY))  # the lockstep shell does not take SETUP_SIGNING
    assert sitl.shell.signing is None and sitl.shell.stats.setup_signing_refused == 1

    taking_setup(sitl, SERIAL, "serial:stranger")
    gcs = sitl.connect(SERIAL)
    sitl.vehicle.params.set("MAV_OPTIONS", 1)
    stranger = sitl.connect("serial:stranger", system_id=200)
    stranger.send(setup_signing(KEY))
    assert sitl.shell.signing is None
    assert "Signing: setup refused, not from MAV_GCS_SYSID" in texts_of(stranger)

    gcs.send(
        CommandLong(
            target_system=1, target_component=1, command=400, confirmation=0, param1=1.0,
            param2=21196.0, param3=0.0, param4=0.0, param5=0.0, param6=0.0, param7=0.0,
        )
    )  # fmt: skip
    assert sitl.vehicle.armed
    gcs.send(setup_signing(KEY))
    assert sitl.shell.signing is None
    assert "Signing: setup refused while armed" in texts_of(gcs)
    assert sitl.shell.stats.setup_signing_refused == 3


def test_setup_signing_for_another_vehicle_is_ignored() -> None:
    sitl = taking_setup(lockstep(), SERIAL)
    gcs = sitl.connect(SERIAL)
    gcs.send(
        SetupSigning(
            target_system=7, target_component=1, secret_key=tuple(KEY), initial_timestamp=T0
        )
    )
    assert sitl.shell.signing is None
    assert sitl.shell.stats.setup_signing == 0


# ---------------------------------------------------------------------------------------
# The stored key and the command line.


def test_the_signing_file_round_trips_and_a_torn_one_is_an_error(tmp_path: Path) -> None:
    assert load_stored(tmp_path) is None
    save_stored(tmp_path, KEY, 1234)
    assert load_stored(tmp_path) == StoredSigning(key=KEY, timestamp=1234)
    save_stored(tmp_path, bytes(32), 99)
    assert load_stored(tmp_path) == StoredSigning(key=None, timestamp=99)
    (tmp_path / "signing.json").write_text('{"key": "abc"')
    with pytest.raises(SigningError, match=r"signing\.json"):
        load_stored(tmp_path)
    (tmp_path / "signing.json").write_text(json.dumps({"key": "00" * 31, "timestamp": 1}))
    with pytest.raises(SigningError):
        load_stored(tmp_path)


def test_the_command_line_key_wins_and_the_stored_one_is_the_default(tmp_path: Path) -> None:
    from mavlink_bridge.node.state_dir import StateDir

    state = StateDir(tmp_path)

    def of(key: str | None) -> tuple[Signing | None, bool, str]:
        return signing_of(argparse.Namespace(signing_key=key), state)

    assert of(None)[0] is None
    signing, stored, note = of("rover")
    assert signing is not None and signing.key == key_from_text("rover") and not stored
    assert "--signing-key" in note
    save_stored(tmp_path, KEY, T0)
    signing, stored, _ = of(None)
    assert signing is not None and signing.key == KEY and stored and signing.timestamp == T0
    signing, stored, _ = of("rover")
    assert signing is not None and signing.key != KEY and signing.timestamp == T0
    assert of("0" * 64)[0] is None  # a zero key: off
    with pytest.raises(UsageError):
        of("")


def test_the_stored_key_keeps_its_timestamp_across_a_close(tmp_path: Path) -> None:
    sitl = taking_setup(lockstep(tmp_path), SERIAL)
    gcs = sitl.connect(SERIAL)
    gcs.send(setup_signing(KEY, T0))
    sitl.step(1.0)  # signed telemetry goes out: the timestamp steps
    signing = sitl.shell.signing
    assert signing is not None and signing.timestamp > T0
    sitl.close()
    stored = load_stored(tmp_path)
    assert stored is not None and stored.timestamp == signing.timestamp


@pytest.mark.slow
def test_the_stored_key_s_timestamp_is_stored_again_every_30_s_of_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # A kill -9 never runs close(): the stored floor must still follow the run closely.
    sitl = taking_setup(lockstep(tmp_path), SERIAL)
    unix0_us = round(unix_s_from_timestamp(T0) * 1e6)
    monkeypatch.setattr(sitl.shell, "_unix_time_us", lambda now: unix0_us + round(now * 1e6))
    gcs = sitl.connect(SERIAL)
    gcs.send(setup_signing(KEY, T0))
    sitl.step(29.0)
    stored = load_stored(tmp_path)
    assert stored is not None and stored.timestamp == T0
    sitl.step(2.0)
    stored = load_stored(tmp_path)
    assert stored is not None and T0 + 3_000_000 <= stored.timestamp <= T0 + 3_100_000
    sitl.step(20.0)
    again = load_stored(tmp_path)
    assert again == stored  # not before another 30 s


# ---------------------------------------------------------------------------------------
# The allowlist: the command service.

STRANGER = CommandPeer("udp:stranger", 200, 190)
GATED = [c for c in MavCommand if c not in OPEN_COMMANDS]


def only_255() -> tuple[CommandService, FakeTarget]:
    target = FakeTarget()
    service = CommandService(
        target, allowed=lambda system: system == 255, intervals=lambda message_id, link: 1_000_000
    )
    return service, target


@pytest.mark.parametrize("command", GATED, ids=lambda c: c.name)
def test_every_command_that_changes_the_vehicle_is_denied_to_a_stranger(
    command: MavCommand,
) -> None:
    service, target = only_255()
    out = send(service, target, long(int(command), 1.0, 1.0, 0, 0, 40.0, -76.0), STRANGER)
    assert out == [ack(int(command), MavResult.DENIED, STRANGER)]
    assert target.calls == []
    assert service.stats.not_allowed == 1


@pytest.mark.parametrize("command", sorted(OPEN_COMMANDS), ids=lambda c: c.name)
def test_requests_stay_open_to_a_stranger(command: MavCommand) -> None:
    service, target = only_255()
    out = send(service, target, long(int(command), 148.0, 1e6), STRANGER)
    assert ack(int(command), MavResult.DENIED, STRANGER) not in out
    # Answered: by the target, or (GET_MESSAGE_INTERVAL) with the interval telemetry keeps.
    assert target.calls or any(isinstance(o.message, MessageInterval) for o in out)
    assert service.stats.not_allowed == 0


def test_the_allowed_station_commands_as_before() -> None:
    service, target = only_255()
    assert send(service, target, long(400, 1.0), QGC) == [ack(400, MavResult.ACCEPTED, QGC)]
    assert target.calls == [("arm", False)]


def test_set_mode_and_position_targets_from_a_stranger_are_dropped_and_counted() -> None:
    service, target = only_255()
    set_mode = SetMode(target_system=1, base_mode=1, custom_mode=MODE_HOLD)
    local = SetPositionTargetLocalNed(
        time_boot_ms=0, target_system=1, target_component=1, coordinate_frame=1,
        type_mask=0b110111111000, x=1.0, y=2.0, z=0.0, vx=0.0, vy=0.0, vz=0.0, afx=0.0,
        afy=0.0, afz=0.0, yaw=0.0, yaw_rate=0.0,
    )  # fmt: skip
    assert send(service, target, set_mode, STRANGER) == []
    assert send(service, target, local, STRANGER) == []
    assert target.calls == [] and service.stats.not_allowed == 2
    send(service, target, set_mode, QGC)
    send(service, target, local, QGC)
    assert [c[0] for c in target.calls] == ["set_mode", "position_target"]


# ---------------------------------------------------------------------------------------
# The allowlist: the whole vehicle (MAV_OPTIONS, MAV_GCS_SYSID).


def enforcing() -> tuple[LockstepSitl, Peer, Peer]:
    sitl = lockstep()
    owner = sitl.connect("udp:owner")  # 255, MAV_GCS_SYSID's default
    owner.send(
        ParamSet(target_system=1, target_component=1, param_id="MAV_OPTIONS", param_value=1.0,
                 param_type=2)
    )  # fmt: skip
    assert sitl.vehicle.params["MAV_OPTIONS"] == 1
    stranger = sitl.connect("udp:stranger", system_id=200)
    owner.take()
    return sitl, owner, stranger


def mode_command(mode: int) -> CommandLong:
    return CommandLong(
        target_system=1, target_component=1, command=176, confirmation=0, param1=1.0,
        param2=float(mode), param3=0.0, param4=0.0, param5=0.0, param6=0.0, param7=0.0,
    )  # fmt: skip


def test_with_sysid_enforce_a_stranger_may_read_but_not_command() -> None:
    sitl, owner, stranger = enforcing()
    mode_before = sitl.vehicle.mode
    assert int(mode_before) != MODE_HOLD  # so that a change would show
    stranger.send(mode_command(MODE_HOLD))
    stranger.send(SetMode(target_system=1, base_mode=1, custom_mode=MODE_HOLD))
    assert acks_of(stranger) == [(176, MavResult.DENIED)]
    assert sitl.vehicle.mode == mode_before

    stranger.send(
        ParamSet(target_system=1, target_component=1, param_id="WP_RADIUS", param_value=9.0,
                 param_type=9)
    )  # fmt: skip
    stranger.send(MissionCount(target_system=1, target_component=1, count=3, mission_type=0))
    assert stranger.of_type(ParamValue) == []
    assert stranger.of_type(MissionRequest) == [] and stranger.of_type(MissionRequestInt) == []
    assert sitl.vehicle.params["WP_RADIUS"] != 9.0
    assert sitl.node.refused_not_gcs == 2

    stranger.send(ParamRequestRead(target_system=1, target_component=1, param_id="WP_RADIUS",
                                   param_index=-1))  # fmt: skip
    assert [p.param_id for p in stranger.of_type(ParamValue)] == ["WP_RADIUS"]
    stranger.send(request_version())
    assert (512, 0) in acks_of(stranger)

    owner.send(mode_command(MODE_HOLD))
    assert acks_of(owner) == [(176, MavResult.ACCEPTED)]
    assert int(sitl.vehicle.mode) == MODE_HOLD


def test_our_own_components_stay_allowed_and_enforce_0_lets_anyone() -> None:
    sitl, owner, _ = enforcing()
    companion = sitl.connect("udp:companion", system_id=1, component_id=191)
    companion.send(mode_command(MODE_MANUAL))
    assert acks_of(companion) == [(176, MavResult.ACCEPTED)]
    owner.send(
        ParamSet(target_system=1, target_component=1, param_id="MAV_OPTIONS", param_value=0.0,
                 param_type=2)
    )  # fmt: skip
    stranger = sitl.connect("udp:other", system_id=201)
    stranger.send(mode_command(MODE_HOLD))
    assert acks_of(stranger) == [(176, MavResult.ACCEPTED)]


def test_a_link_that_goes_away_leaves_nothing_behind() -> None:
    sitl = lockstep(signing=Signing(KEY))
    stranger = sitl.connect("udp:stranger")
    stranger.send(request_version())
    sitl.disconnect("udp:stranger")
    again = sitl.connect("udp:stranger")  # the same name back: announced anew
    again.send(request_version())
    assert "Signing: unsigned message refused on link udp:stranger" in texts_of(again)
    assert sitl.shell.stats.signing_refused == 2


# ---------------------------------------------------------------------------------------
# SETUP_SIGNING only on a trusted link (issue 19: one unsigned message locked every
# station out).

UDP_STRANGER = "udpin:0.0.0.0:14550<10.0.0.9:40000"
TCP_STRANGER = "tcpin:0.0.0.0:5760<10.0.0.9:50000"


def test_an_untrusted_link_cannot_set_a_key_and_a_flood_is_announced_once(
    tmp_path: Path,
) -> None:
    from mavlink_bridge.node.state_dir import StateDir

    sitl = taking_setup(lockstep(tmp_path), SERIAL)
    stranger = sitl.connect(UDP_STRANGER)
    other = sitl.connect(TCP_STRANGER)
    for _ in range(100):
        stranger.send(setup_signing(KEY))
    other.send(setup_signing(OTHER_KEY))
    other.send(setup_signing(bytes(32)))
    assert sitl.shell.signing is None
    assert not (tmp_path / "signing.json").exists()
    assert sitl.shell.stats.setup_signing == 0
    assert sitl.shell.stats.setup_signing_refused == 102
    assert sitl.shell.stats.setup_signing_untrusted == 102
    texts = texts_of(stranger)
    assert texts.count(f"Signing: setup refused on untrusted link {UDP_STRANGER}") == 1
    assert texts.count(f"Signing: setup refused on untrusted link {TCP_STRANGER}") == 1
    stranger.take()
    stranger.send(request_version())  # nothing changed: signing still off for everyone
    assert acks_of(stranger) == [(512, 0)]

    sitl.close()
    again, stored, note = signing_of(argparse.Namespace(signing_key=None), StateDir(tmp_path))
    assert (again, stored, note) == (None, False, "signing: off")  # a restart: still off

    sitl = taking_setup(lockstep(tmp_path), SERIAL)
    owner = sitl.connect(SERIAL)
    owner.send(setup_signing(KEY))  # the trusted link: taken
    signing = sitl.shell.signing
    assert signing is not None and signing.key == KEY
    assert load_stored(tmp_path) is not None


def test_no_link_is_trusted_until_the_runner_says_which() -> None:
    sitl = lockstep()
    sitl.shell.accept_setup_signing = True
    gcs = sitl.connect(SERIAL)
    gcs.send(setup_signing(KEY))
    assert sitl.shell.signing is None
    assert sitl.shell.stats.setup_signing_untrusted == 1


def test_a_key_holder_on_an_untrusted_link_cannot_change_the_key_either() -> None:
    sitl = taking_setup(lockstep(signing=Signing(KEY, T0)), SERIAL)
    owner = keyed(sitl.connect(UDP_STRANGER), KEY, timestamp=T0)
    owner.send(setup_signing(OTHER_KEY))
    owner.send(setup_signing(bytes(32)))
    signing = sitl.shell.signing
    assert signing is not None and signing.key == KEY
    assert sitl.shell.stats.setup_signing_untrusted == 2
    assert sitl.shell.stats.signing_refused == 0  # it verified: refused for the link only
    trusted = keyed(sitl.connect(SERIAL), KEY, link_id=1, timestamp=T0)
    trusted.send(setup_signing(OTHER_KEY))
    signing = sitl.shell.signing
    assert signing is not None and signing.key == OTHER_KEY


def test_every_setup_refusal_is_announced_once_per_link_and_reason() -> None:
    sitl = taking_setup(lockstep(), SERIAL, "serial:/dev/ttyACM1:115200")
    sitl.vehicle.params.set("MAV_OPTIONS", 1)
    stranger = sitl.connect("serial:/dev/ttyACM1:115200", system_id=200)
    for _ in range(20):
        stranger.send(setup_signing(KEY))
    refusal = "Signing: setup refused, not from MAV_GCS_SYSID"
    assert texts_of(stranger).count(refusal) == 1
    gcs = sitl.connect(SERIAL)
    gcs.send(
        CommandLong(
            target_system=1, target_component=1, command=400, confirmation=0, param1=1.0,
            param2=21196.0, param3=0.0, param4=0.0, param5=0.0, param6=0.0, param7=0.0,
        )
    )  # fmt: skip
    assert sitl.vehicle.armed
    for _ in range(20):
        gcs.send(setup_signing(KEY))
    assert texts_of(gcs).count("Signing: setup refused while armed") == 1
    assert sitl.shell.signing is None
    assert sitl.shell.stats.setup_signing_refused == 40


# ---------------------------------------------------------------------------------------
# A signing file that is not what save_stored writes: one line naming it and the fault.

MALFORMED: list[tuple[str, bytes, str]] = [
    ("binary", bytes(range(128, 256)), "not UTF-8 text"),
    ("not-json", b"key = 1\n", "not JSON"),
    ("torn", b'{"key": "abc"', "not JSON"),
    ("array", b"[1, 2]", "not a JSON object but an array"),
    ("no-key", b'{"timestamp": 5}', 'no "key" entry'),
    ("no-timestamp", json.dumps({"key": KEY.hex()}).encode(), 'no "timestamp" entry'),
    ("key-number", b'{"key": 12, "timestamp": 5}', '"key" is a number (12)'),
    ("key-not-hex", b'{"key": "zz", "timestamp": 5}', '"key" is not hex digits'),
    ("key-short", json.dumps({"key": "00" * 31, "timestamp": 1}).encode(), '"key" is 31 bytes'),
    ("stamp-text", json.dumps({"key": None, "timestamp": "5"}).encode(), '"timestamp" is a string'),
    ("stamp-bool", json.dumps({"key": None, "timestamp": True}).encode(), "a boolean (true)"),
    ("stamp-float", json.dumps({"key": None, "timestamp": 1.5}).encode(), "a number (1.5)"),
    ("stamp-negative", json.dumps({"key": None, "timestamp": -1}).encode(), "outside 0..."),
    ("stamp-huge", json.dumps({"key": None, "timestamp": 1 << 48}).encode(), "outside 0..."),
    ("too-big", b" " * (65 * 1024), "more than the 64.0 KiB"),
]


@pytest.mark.parametrize(
    ("content", "problem"), [m[1:] for m in MALFORMED], ids=[m[0] for m in MALFORMED]
)
def test_a_malformed_signing_file_is_one_line_naming_it(
    tmp_path: Path, content: bytes, problem: str
) -> None:
    (tmp_path / "signing.json").write_bytes(content)
    with pytest.raises(SigningError) as raised:
        load_stored(tmp_path)
    text = str(raised.value)
    assert text.startswith(f"{tmp_path / 'signing.json'}: ")
    assert problem in text and "\n" not in text


def test_a_signing_file_that_is_not_a_regular_file_is_refused(tmp_path: Path) -> None:
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "signing.json").mkdir()
    with pytest.raises(SigningError, match="is a directory"):
        load_stored(tmp_path / "a")
    (tmp_path / "b").mkdir()
    os.mkfifo(tmp_path / "b" / "signing.json")  # no writer: an open that blocked would hang
    with pytest.raises(SigningError, match="not a regular file"):
        load_stored(tmp_path / "b")


def test_rover_sitl_says_what_is_wrong_with_the_signing_file_in_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from rover.cli import main

    (tmp_path / "signing.json").write_bytes(b'{"timestamp": 5}')
    code = main(["sitl", "--state-dir", str(tmp_path), "--no-default-links", "--no-web", "--gcs",
                 "udpin:127.0.0.1:0", "--scenario", "square_ideal"])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2
    assert err == f'rover sitl: error: {tmp_path / "signing.json"}: no "key" entry{HINT}\n'


HINT = " (`rover signing reset` starts afresh)"


def test_rover_run_says_it_before_it_waits_for_the_board(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from rover.cli import main

    (tmp_path / "signing.json").write_bytes(b"\x00\xff" * 40)
    code = main(["run", "--io", "udpin:127.0.0.1:0", "--fix-timeout", "5", "--state-dir",
                 str(tmp_path), "--no-default-links", "--no-web",
                 "--gcs", "udpin:127.0.0.1:0"])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2, err  # at once: not the board's timeout (1) five seconds later
    assert err.startswith(f"rover run: error: {tmp_path / 'signing.json'}: not UTF-8 text")
    assert err.count("\n") == 1


# ---------------------------------------------------------------------------------------
# rover signing: the key of a state directory, without a link.


def rover(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    from rover.cli import main

    code = main(["signing", *argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_rover_signing_sets_shows_and_resets_the_key(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from mavlink_bridge.wire.signing import key_fingerprint

    state = ["--state-dir", str(tmp_path)]
    assert rover(capsys, "show", *state)[1].splitlines()[1] == "signing: off (no signing file)"

    code, out, _ = rover(capsys, "set", KEY.hex(), *state)
    assert code == 0 and key_fingerprint(KEY) in out and KEY.hex() not in out
    stored = load_stored(tmp_path)
    assert stored is not None and stored.key == KEY
    assert (tmp_path / "signing.json").stat().st_mode & 0o777 == 0o600  # a secret
    code, out, _ = rover(capsys, "show", *state)
    assert code == 0 and "signing: on" in out and KEY.hex() not in out
    assert f"key fingerprint: {key_fingerprint(KEY)}" in out
    assert f"key: {KEY.hex()}" in rover(capsys, "show", "--reveal", *state)[1]

    code, out, _ = rover(capsys, "set", "--passphrase", "rover-signing-test", *state)
    after = load_stored(tmp_path)
    assert code == 0 and after is not None
    assert after.key == SigningModule.passphrase_to_key(None, "rover-signing-test")
    assert after.timestamp >= stored.timestamp  # the floor never goes back

    code, out, _ = rover(capsys, "reset", *state)
    reset = load_stored(tmp_path)
    assert code == 0 and reset is not None and reset.key is None
    assert reset.timestamp >= after.timestamp
    assert "signing: off" in rover(capsys, "show", *state)[1]


def test_rover_signing_generate_prints_the_passphrase_and_key_once(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code, out, _ = rover(capsys, "set", "--generate", "--state-dir", str(tmp_path))
    lines = dict(line.split(": ", 1) for line in out.splitlines() if ": " in line)
    stored = load_stored(tmp_path)
    assert code == 0 and stored is not None
    assert stored.key == key_from_text(lines["passphrase"]) == bytes.fromhex(lines["key"])
    assert stored.key == SigningModule.passphrase_to_key(None, lines["passphrase"])
    _, again, _ = rover(capsys, "set", "--generate", "--state-dir", str(tmp_path))
    assert lines["passphrase"] not in again  # random each time


def test_rover_signing_recovers_a_vehicle_locked_out_by_a_garbage_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "signing.json").write_bytes(bytes(range(256)))
    code, _, err = rover(capsys, "show", "--state-dir", str(tmp_path))
    assert code == 2 and err.startswith("rover signing: error: ") and err.count("\n") == 1
    assert rover(capsys, "reset", "--state-dir", str(tmp_path))[0] == 0
    stored = load_stored(tmp_path)
    assert stored is not None and stored.key is None
    assert "signing: off" in rover(capsys, "show", "--state-dir", str(tmp_path))[1]


BAD_SET: list[tuple[list[str], str]] = [
    (["zz" * 32], "KEY must be 64 hex digits (0-9, a-f)"),
    (["abcd"], "KEY must be 64 hex digits, not 4 characters"),
    (["ab" * 33], "KEY must be 64 hex digits, not 66 characters"),
    (["00" * 32], "the all-zero key means signing off"),
    (["--passphrase", ""], "the signing passphrase is empty"),
    (["--passphrase", "clé"], "must be ASCII"),
]


@pytest.mark.parametrize(("argv", "problem"), BAD_SET, ids=[p for _, p in BAD_SET])
def test_rover_signing_set_refuses_bad_input_in_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str], problem: str
) -> None:
    code, out, err = rover(capsys, "set", *argv, "--state-dir", str(tmp_path))
    assert code == 2 and out == ""
    assert err.startswith("rover signing: error: ") and problem in err and err.count("\n") == 1
    assert not (tmp_path / "signing.json").exists()


def test_rover_signing_refuses_a_missing_or_unusable_state_directory(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    missing = str(tmp_path / "nowhere")
    assert rover(capsys, "show", "--state-dir", missing)[2] == (
        f"rover signing: error: no state directory {missing}\n"
    )
    assert rover(capsys, "reset", "--state-dir", missing)[0] == 2
    (tmp_path / "file").write_text("")
    code, _, err = rover(capsys, "set", KEY.hex(), "--state-dir", str(tmp_path / "file"))
    assert code == 2 and err.count("\n") == 1 and "cannot use state directory" in err


@pytest.mark.slow
def test_rover_signing_refuses_while_a_vehicle_holds_the_state_directory(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import subprocess
    import sys

    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys; from pathlib import Path; "
         "from mavlink_bridge.node.state_dir import StateDir; "
         f"s = StateDir(Path({str(tmp_path)!r})); print('held', flush=True); sys.stdin.read()"],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert holder.stdout is not None and holder.stdout.readline() == "held\n"
        for argv in (["set", KEY.hex()], ["reset"]):
            code, _, err = rover(capsys, *argv, "--state-dir", str(tmp_path))
            assert code == 2, err
            assert f"in use by PID {holder.pid}: stop the vehicle first" in err
        assert not (tmp_path / "signing.json").exists()
        assert rover(capsys, "show", "--state-dir", str(tmp_path))[0] == 0  # reading is fine
    finally:
        assert holder.stdin is not None
        holder.stdin.close()
        holder.wait(timeout=30)
    assert rover(capsys, "set", KEY.hex(), "--state-dir", str(tmp_path))[0] == 0


def test_a_setup_that_cannot_be_stored_is_refused_and_changes_nothing(tmp_path: Path) -> None:
    sitl = taking_setup(lockstep(tmp_path), SERIAL)
    (tmp_path / "signing.json").mkdir()  # the rename onto it fails, as a full disk would
    gcs = sitl.connect(SERIAL)
    gcs.send(setup_signing(KEY))
    assert sitl.shell.signing is None  # not in use: a restart could not load it
    assert sitl.shell.stats.setup_signing == 0 and sitl.shell.stats.setup_signing_refused == 1
    texts = texts_of(gcs)
    assert any(t.startswith("Storage failed") for t in texts), texts
    assert "Signing: key set" not in texts
