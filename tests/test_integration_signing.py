"""MAVLink 2 signing against a running ``rover sitl``, with pymavlink's and MAVProxy's.

A real child started with ``--signing-key``: pymavlink with ``setup_signing`` of the
same key arms it; pymavlink without the key hears the vehicle (signed frames are
readable without a key) but gets no answer to anything, and the vehicle counts it
(its STATUSTEXT, once, and its ``--loop-stats`` counters at exit). MAVProxy with
``signing key`` of the passphrase sets a parameter; MAVProxy's ``signing setup`` turns
signing on in a vehicle started without a key, which stores it. Every wait is bounded
by a wall-clock deadline and fails with what was seen.
"""

from __future__ import annotations

import json
import socket
import time
from pathlib import Path
from typing import Any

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

from mavlink_bridge.signing import key_from_text, load_stored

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
    args += ["--gcs", f"udpout:127.0.0.1:{udp_port}", "--gcs", f"tcpin:127.0.0.1:{tcp_port}"]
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
