"""GET_MESSAGE_INTERVAL (MAV_CMD 510) on the whole vehicle, in lockstep.

What ArduPilot Rover 4.7 answers (measured on its SITL): MESSAGE_INTERVAL on the
asker's link, then the COMMAND_ACK; the interval in microseconds for a message
streamed there, -1 (ACCEPTED) for one it sends but does not stream there, 0 with
FAILED for one it never sends.
"""

from __future__ import annotations

import math

from test_vehicle_node import command

from mavlink_bridge.services.telemetry_service import DEFAULT_RATES_HZ
from mavlink_bridge.wire.messages import (
    Attitude,
    CommandAck,
    CommandInt,
    MessageInterval,
)
from sitl.mavlink_sitl import LockstepSitl, Peer


def ask(peer: Peer, message_id: float) -> list[MessageInterval | CommandAck]:
    peer.take()
    peer.send(command(510, message_id))
    return [f.message for f in peer.take() if isinstance(f.message, MessageInterval | CommandAck)]


def answer(peer: Peer, message_id: float) -> tuple[int, int, int]:
    """(message_id, interval_us, ACK result), checking the order and the addressing."""
    replies = ask(peer, message_id)
    assert [type(r) for r in replies] == [MessageInterval, CommandAck], replies
    interval, ack = replies
    assert isinstance(interval, MessageInterval) and isinstance(ack, CommandAck)
    assert (ack.command, ack.target_system, ack.target_component) == (510, 255, 190)
    return interval.message_id, interval.interval_us, ack.result


def test_a_streamed_message_answers_its_interval_on_that_link_only(sitl: LockstepSitl) -> None:
    qgc = sitl.connect("qgc")
    other = sitl.connect("other")
    sitl.step(0.1)
    default_us = round(1e6 / DEFAULT_RATES_HZ[Attitude.MSG_ID])
    assert answer(qgc, Attitude.MSG_ID) == (Attitude.MSG_ID, default_us, 0)
    assert not [f for f in other.take() if isinstance(f.message, MessageInterval | CommandAck)]
    qgc.send(command(511, Attitude.MSG_ID, 250_000))
    assert answer(qgc, Attitude.MSG_ID) == (Attitude.MSG_ID, 250_000, 0)
    other.send(command(510, Attitude.MSG_ID))
    intervals = other.of_type(MessageInterval)
    assert [m.interval_us for m in intervals] == [default_us]  # the other link is unchanged
    qgc.send(command(511, Attitude.MSG_ID, -1))
    assert answer(qgc, Attitude.MSG_ID) == (Attitude.MSG_ID, -1, 0)
    assert answer(qgc, 0) == (0, 1_000_000, 0)  # HEARTBEAT


def test_a_message_only_sent_on_request_is_minus_one_and_an_unknown_one_fails(
    sitl: LockstepSitl,
) -> None:
    qgc = sitl.connect("qgc")
    sitl.step(0.1)
    assert answer(qgc, 148) == (148, -1, 0)  # AUTOPILOT_VERSION: only on request
    assert answer(qgc, 9999) == (9999, 0, 4)  # never sent: FAILED
    assert answer(qgc, 111) == (111, 0, 4)  # TIMESYNC is not a stream, as in ArduPilot


def test_a_bad_message_id_is_denied_without_an_interval(sitl: LockstepSitl) -> None:
    qgc = sitl.connect("qgc")
    sitl.step(0.1)
    for bad in (math.nan, -1.0, 2.5):
        replies = ask(qgc, bad)
        assert [type(r) for r in replies] == [CommandAck]
        assert isinstance(replies[0], CommandAck) and replies[0].result == 2


def test_command_int_asks_the_same(sitl: LockstepSitl) -> None:
    qgc = sitl.connect("qgc")
    sitl.step(0.1)
    qgc.take()
    qgc.send(
        CommandInt(
            target_system=1,
            target_component=1,
            frame=0,
            command=510,
            current=0,
            autocontinue=0,
            param1=float(Attitude.MSG_ID),
            param2=0.0,
            param3=0.0,
            param4=0.0,
            x=0,
            y=0,
            z=0.0,
        )
    )
    frames = [f.message for f in qgc.take()]
    intervals = [m for m in frames if isinstance(m, MessageInterval)]
    assert [m.message_id for m in intervals] == [Attitude.MSG_ID]
    assert [(m.command, m.result) for m in frames if isinstance(m, CommandAck)] == [(510, 0)]


def test_an_interval_beyond_int32_is_answered_as_the_largest_one(sitl: LockstepSitl) -> None:
    qgc = sitl.connect("qgc")
    sitl.step(0.1)
    qgc.send(command(511, Attitude.MSG_ID, 1e12))  # about 11.6 days
    assert answer(qgc, Attitude.MSG_ID) == (Attitude.MSG_ID, 0x7FFF_FFFF, 0)
