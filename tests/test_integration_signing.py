"""MAVLink 2 signing against a running ``rover sitl``, with pymavlink's and MAVProxy's.

A real child started with ``--signing-key``: pymavlink with ``setup_signing`` of the
same key arms it; pymavlink without the key hears the vehicle (signed frames are
readable without a key) but gets no answer to anything, and the vehicle counts it
(its STATUSTEXT, once, and its ``--loop-stats`` counters at exit). MAVProxy with
``signing key`` of the passphrase sets a parameter; MAVProxy's ``signing setup`` turns
signing on in a vehicle started without a key, over a network link marked
``?trusted``, which stores it.

Then the hostile trials of ``bench.signing_trials`` on each link type, udpin, udpout,
tcpin and a serial port (a pty), against real ``rover sitl`` processes: replayed
frames, frames signed with a wrong key, frames on a new stream older than the one
minute allowed, SETUP_SIGNING on an untrusted link unsigned (signing off) and signed
(on) are all refused, the rightful key keeps working throughout, a SETUP_SIGNING on
the serial link (trusted by default) works and is kept across a restart, and the
vehicle's own counters and STATUSTEXTs say the same. Every wait is bounded by a
wall-clock deadline and fails with what was seen.
"""

from __future__ import annotations

import json
import os
import socket
import time
from pathlib import Path
from typing import Any

import pytest
from sitl_process import (
    connect,
    drain,
    free_port,
    from_vehicle,
    recv,
    running_mavproxy,
    running_sitl,
    wait_until_armable,
)

from bench import signing_trials as st
from bench.signing_trials import KEY, LINK_TYPES, UNTRUSTED, TrialRun
from mavlink_bridge.wire.signing import key_fingerprint, key_from_text, load_stored

pytestmark = pytest.mark.slow

PASSPHRASE = "rover-signing-test"
SPEEDUP = "5"
WAIT_S = 20.0
SILENCE_S = 3.0  # how long the keyless station listens for an answer that must not come
ARM = 400


def arm_command(conn: Any) -> None:
    conn.mav.command_long_send(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0)


def acks_within(conn: Any, command: int, timeout_s: float) -> list[Any]:
    """Every COMMAND_ACK for ``command`` from the vehicle within ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    found: list[Any] = []
    while (remaining := deadline - time.monotonic()) > 0:
        message = conn.recv_match(type=["COMMAND_ACK"], blocking=True, timeout=remaining)
        if message is not None and from_vehicle(message) and message.command == command:
            found.append(message)
    return found


def test_pymavlink_with_the_key_arms_and_without_it_gets_nothing(tmp_path: Path) -> None:
    tcp_port = free_port(socket.SOCK_STREAM)
    stats_file = tmp_path / "loop.json"
    args = ["--scenario", "square_ideal", "--speedup", SPEEDUP, "--signing-key", PASSPHRASE]
    args += ["--gcs", f"tcpin:127.0.0.1:{tcp_port}", "--loop-stats", str(stats_file)]
    with running_sitl(tmp_path / "state", *args) as sitl:
        assert "  signing: on (--signing-key)" in sitl.banner
        owner = connect(f"tcp:127.0.0.1:{tcp_port}")
        stranger = connect(f"tcp:127.0.0.1:{tcp_port}", source_component=191)
        try:
            owner.setup_signing(key_from_text(PASSPHRASE), sign_outgoing=True)
            drain(owner)
            heartbeat = recv(owner, ["HEARTBEAT"], WAIT_S)
            assert heartbeat.get_signed()  # pymavlink checked the vehicle's signature
            wait_until_armable(owner, WAIT_S)

            drain(stranger)
            for _ in range(3):
                arm_command(stranger)
            stranger.mav.param_request_read_send(1, 1, b"WP_RADIUS", -1)
            assert acks_within(stranger, ARM, SILENCE_S) == []
            assert stranger.recv_match(type=["PARAM_VALUE"], blocking=False) is None
            recv(
                owner,
                ["STATUSTEXT"],
                WAIT_S,
                lambda m: from_vehicle(m) and "Signing: unsigned message refused" in m.text,
            )

            drain(owner)
            arm_command(owner)
            assert recv(owner, ["COMMAND_ACK"], WAIT_S).result == 0
            owner.motors_armed_wait()
            assert owner.motors_armed()
            owner.mav.command_long_send(1, 1, ARM, 0, 0, 0, 0, 0, 0, 0, 0)
            assert recv(owner, ["COMMAND_ACK"], WAIT_S).result == 0
        finally:
            owner.close()
            stranger.close()
        sitl.stop()
        counted = json.loads(stats_file.read_text())
    assert counted["signing_unsigned"] >= 4  # three ARMs and a PARAM_REQUEST_READ at least
    assert counted["signing_accepted"] > 0
    assert counted["signing_bad_signature"] == 0
    text = sitl.output()
    assert text.count("Signing: unsigned message refused") == 1, text


def test_mavproxy_with_the_passphrase_sets_a_parameter(tmp_path: Path) -> None:
    udp_port = free_port()
    args = ["--scenario", "square_ideal", "--speedup", SPEEDUP, "--signing-key", PASSPHRASE]
    args += ["--gcs", f"udpout:127.0.0.1:{udp_port}"]
    with (
        running_sitl(tmp_path / "state", *args),
        running_mavproxy(f"udpin:127.0.0.1:{udp_port}", tmp_path, "set param_ftp 0") as mavproxy,
    ):
        mavproxy.expect(r"Detected vehicle 1:1 on link 0", WAIT_S)
        mavproxy.send(f"signing key {PASSPHRASE}")
        mavproxy.expect(r"Setup signing key", WAIT_S)
        mavproxy.send("param fetch")  # the whole list, signed both ways
        assert int(mavproxy.expect(r"Received (\d+) parameters", WAIT_S).group(1)) > 50
        mavproxy.send("param set WP_RADIUS 3.5")
        for _ in range(5):
            mavproxy.send("param fetch WP_RADIUS")
            value = float(mavproxy.expect(r"WP_RADIUS = (-?\d+\.\d+)", WAIT_S).group(1))
            if value == 3.5:
                break
        assert value == 3.5, mavproxy.output()
        assert "Failed to set WP_RADIUS" not in mavproxy.output()


def test_mavproxy_signing_setup_turns_signing_on_and_it_is_stored(tmp_path: Path) -> None:
    udp_port = free_port()
    tcp_port = free_port(socket.SOCK_STREAM)
    state = tmp_path / "state"
    args = ["--scenario", "square_ideal", "--speedup", SPEEDUP]
    args += ["--gcs", f"udpout:127.0.0.1:{udp_port}?trusted"]  # MAVProxy's: trusted
    args += ["--gcs", f"tcpin:127.0.0.1:{tcp_port}"]
    with (
        running_sitl(state, *args) as sitl,
        running_mavproxy(f"udpin:127.0.0.1:{udp_port}", tmp_path, "set param_ftp 0") as mavproxy,
    ):
        assert "  signing: off" in sitl.banner
        mavproxy.expect(r"Detected vehicle 1:1 on link 0", WAIT_S)
        mavproxy.send(f"signing setup {PASSPHRASE}")
        mavproxy.expect(r"Setup signing key", WAIT_S)
        sitl.expect(r"Signing: key set", WAIT_S)
        mavproxy.send("param fetch")
        mavproxy.expect(r"Received (\d+) parameters", WAIT_S)
        mavproxy.send("param set WP_RADIUS 2.5")
        for _ in range(5):
            mavproxy.send("param fetch WP_RADIUS")
            value = float(mavproxy.expect(r"WP_RADIUS = (-?\d+\.\d+)", WAIT_S).group(1))
            if value == 2.5:
                break
        assert value == 2.5, mavproxy.output()
        stranger = connect(f"tcp:127.0.0.1:{tcp_port}")
        try:
            drain(stranger)
            arm_command(stranger)
            assert acks_within(stranger, ARM, SILENCE_S) == []
        finally:
            stranger.close()
    stored = load_stored(state)
    assert stored is not None and stored.key == key_from_text(PASSPHRASE)


# ---------------------------------------------------------------------------------------
# Hostile frames and SETUP_SIGNING from anywhere, on every link type.

FRAMES = 6


@pytest.fixture(scope="module")
def trials(tmp_path_factory: pytest.TempPathFactory) -> TrialRun:
    return st.trial_run(FRAMES, state_dir=tmp_path_factory.mktemp("signing-trials"))


def test_every_hostile_frame_is_refused_and_the_key_keeps_working_on_every_link(
    trials: TrialRun,
) -> None:
    table = st.format_trials(trials.trials)
    kinds = {(t.link_type, t.trial) for t in trials.trials}
    for link in LINK_TYPES:
        assert {(link, "replay"), (link, "wrong key"), (link, "old timestamp")} <= kinds
    for link in UNTRUSTED:
        assert {(link, "untrusted setup"), (link, "signed setup")} <= kinds
    assert ("serial", "trusted setup") in kinds
    for trial in trials.trials:
        assert trial.ok, f"{trial}\n{table}"
        if trial.trial != "trusted setup":
            assert trial.sent == FRAMES and trial.legit_sent == FRAMES, table


def test_the_vehicle_counted_each_refusal_by_its_kind(trials: TrialRun) -> None:
    on = trials.counters_on
    assert on["signing_replayed"] == len(LINK_TYPES) * FRAMES, on
    assert on["signing_bad_signature"] == len(LINK_TYPES) * FRAMES, on
    assert on["signing_old_timestamp"] == len(LINK_TYPES) * FRAMES, on
    assert on["setup_signing"] == 0, on  # no signed SETUP_SIGNING on an untrusted link took
    assert trials.counters_off["setup_signing"] == 1  # the serial link's


def test_each_refusal_is_announced_once_per_link_and_kind(trials: TrialRun) -> None:
    heard = trials.texts_on["serial"]  # STATUSTEXT goes to every link
    for url in trials.urls.values():
        on_link = f"on link {url.split('?')[0]}"
        for verdict in ("replayed", "bad signature", "old timestamp"):
            text = f"Signing: {verdict} message refused {on_link}"
            assert sum(t.startswith(text) for t in heard) == 1, (text, heard)
    for link in UNTRUSTED:
        prefix = f"Signing: setup refused on untrusted link {trials.urls[link]}"
        for texts in (trials.texts_off[link], trials.texts_on[link]):
            assert sum(t.startswith(prefix) for t in texts) == 1, (prefix, texts)


def test_only_the_trusted_setup_was_stored_and_it_survived_the_restart(trials: TrialRun) -> None:
    assert trials.stored_after_off == key_fingerprint(KEY)
    assert trials.signing_banner_on == "signing: on (key set by SETUP_SIGNING)"
    assert trials.stored_after_on == key_fingerprint(KEY)


def test_an_unsigned_setup_on_an_untrusted_link_changes_nothing_across_a_restart(
    tmp_path: Path,
) -> None:
    state = tmp_path / "state"
    links = st.Links.make()
    try:
        for run in range(2):
            with running_sitl(state, *links.args()) as sitl, links.stations(None) as stations:
                assert "  signing: off" in sitl.banner, (run, sitl.banner)
                for link in UNTRUSTED:
                    trial = st.untrusted_setup_off(stations[link], FRAMES, st.Indices())
                    assert trial.ok, trial  # each request after a setup: answered, unsigned
            assert not (state / "signing.json").exists()
            assert "Signing: key set" not in sitl.output()
    finally:
        os.close(links.pty[0])
        os.close(links.pty[1])
