"""The sans-IO ground-station clients of the parameter, command and log protocols.

Golden message sequences, as for the vehicle's services: what each client sends, the
vehicle's answers fed back by hand, and time jumped to the client's deadlines (never
slept). The web station drives them (``webstation.gcs``); nothing here opens a socket.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import pytest

from mavlink_bridge.clients.command_client import MAX_TRIES as COMMAND_TRIES
from mavlink_bridge.clients.command_client import CommandClient
from mavlink_bridge.clients.log_client import LogFetcher, LogLister
from mavlink_bridge.clients.mission_client import MissionDownloader
from mavlink_bridge.clients.param_client import GAP_S, ParamClient
from mavlink_bridge.clients.param_client import MAX_TRIES as PARAM_TRIES
from mavlink_bridge.wire.codec import Frame
from mavlink_bridge.wire.messages import (
    CommandAck,
    CommandLong,
    LogData,
    LogEntry,
    LogRequestData,
    LogRequestEnd,
    LogRequestList,
    Message,
    ParamRequestList,
    ParamRequestRead,
    ParamSet,
    ParamValue,
    Statustext,
)


def frame(message: Message, system: int = 1, component: int = 1) -> Frame:
    return Frame(message=message, src_system=system, src_component=component, signed=False, raw=b"")


def _sent(machine: Any, now: float) -> list[Message]:
    return [o.message for o in machine.messages_to_send(now)]


def _value(name: str, value: float, index: int, count: int = 3) -> Frame:
    return frame(
        ParamValue(
            param_id=name, param_value=value, param_type=9, param_count=count, param_index=index
        )
    )


def test_param_fetch_asks_for_the_missing_by_index() -> None:
    client = ParamClient(1, 1, system_id=255, component_id=190)
    op = client.fetch(0.0)
    assert _sent(client, 0.0) == [ParamRequestList(target_system=1, target_component=1)]
    client.receive(_value("A", 1.0, 0), "l", 0.1)
    client.receive(_value("C", 3.0, 2), "l", 0.2)  # index 1 lost
    deadline = client.next_deadline()
    assert deadline is not None and deadline == pytest.approx(0.2 + GAP_S)
    client.on_timer(deadline)
    assert _sent(client, deadline) == [
        ParamRequestRead(target_system=1, target_component=1, param_id="", param_index=1)
    ]
    client.receive(_value("B", 2.0, 1), "l", deadline + 0.01)
    assert op.done and op.error is None
    assert {p.name: p.value for p in client.params.values()} == {"A": 1.0, "B": 2.0, "C": 3.0}


def test_param_set_refused_is_named() -> None:
    client = ParamClient(1, 1, system_id=255, component_id=190)
    client.receive(_value("WP_SPEED", 2.0, 0, 1), "l", 0.0)
    op = client.set("WP_SPEED", 1000.0, 1.0)
    assert _sent(client, 1.0) == [
        ParamSet(
            target_system=1,
            target_component=1,
            param_id="WP_SPEED",
            param_value=1000.0,
            param_type=9,
        )
    ]
    client.on_timer(client.next_deadline() or 0)  # lost: sent again
    assert len(_sent(client, 3.0)) == 1
    client.receive(_value("WP_SPEED", 2.0, 0, 1), "l", 3.0)  # the echo keeps the old value
    assert op.done and op.error == "WP_SPEED: the vehicle kept 2"
    again = client.set("WP_SPEED", 1000.0, 4.0)
    reason = "WP_SPEED: 1000.0 out of range [0, 20] m/s"
    client.receive(frame(Statustext(severity=4, text=reason, id=0, chunk_seq=0)), "l", 4.1)
    client.receive(_value("WP_SPEED", 2.0, 0, 1), "l", 4.1)
    assert again.error == f"WP_SPEED: the vehicle kept 2 ({reason})"


def test_command_retries_with_confirmation_then_accepted() -> None:
    client = CommandClient(1, 1, system_id=255, component_id=190)
    op = client.long(400, 0.0, 1.0)
    first = _sent(client, 0.0)
    assert isinstance(first[0], CommandLong) and first[0].confirmation == 0
    client.on_timer(client.next_deadline() or 0)
    again = _sent(client, 1.0)
    assert isinstance(again[0], CommandLong) and again[0].confirmation == 1
    ack = CommandAck(
        command=400, result=0, progress=0, result_param2=0, target_system=255, target_component=190
    )
    client.receive(frame(dataclasses.replace(ack, target_system=7)), "l", 1.1)
    assert not op.done  # addressed to another station
    client.receive(frame(ack), "l", 1.2)
    assert op.done and op.result == 0 and op.error is None


def test_command_refusal_carries_the_vehicle_reason() -> None:
    client = CommandClient(1, 1, system_id=255, component_id=190)
    op = client.long(400, 0.0, 1.0)
    ack = CommandAck(
        command=400, result=4, progress=0, result_param2=0, target_system=255, target_component=190
    )
    client.receive(frame(ack), "l", 0.1)
    assert not op.done  # waiting a moment for the reason
    client.receive(frame(Statustext(severity=2, text="PreArm: GPS", id=0, chunk_seq=0)), "l", 0.15)
    assert op.done and op.error == "FAILED (PreArm: GPS)"
    op2 = client.long(400, 1.0, 1.0)
    client.receive(frame(ack), "l", 2.0)
    client.on_timer(client.next_deadline() or 0)
    assert op2.done and op2.error == "FAILED"
    busy = client.long(176, 3.0, 1, 4)
    same = client.long(176, 3.0, 1, 4)
    assert not busy.done and same.done and same.error is not None


def test_log_list_and_fetch_fill_a_lost_chunk() -> None:
    lister = LogLister(1, 1, 0.0)
    assert _sent(lister, 0.0) == [
        LogRequestList(target_system=1, target_component=1, start=0, end=0xFFFF)
    ]
    for log_id, size in ((1, 200), (2, 50)):
        entry = LogEntry(id=log_id, num_logs=2, last_log_num=2, time_utc=0, size=size)
        lister.receive(frame(entry), "l", 0.1)
    assert lister.done and lister.error is None and sorted(lister.entries) == [1, 2]

    payload = bytes(range(200))
    fetcher = LogFetcher(1, 1, 1, 200, 0.0)
    assert _sent(fetcher, 0.0) == [
        LogRequestData(target_system=1, target_component=1, id=1, ofs=0, count=200)
    ]

    def chunk(ofs: int) -> Frame:
        part = payload[ofs : ofs + 90]
        data = tuple(part) + (0,) * (90 - len(part))
        return frame(LogData(id=1, ofs=ofs, count=len(part), data=data))

    fetcher.receive(frame(Statustext(severity=4, text="hm", id=0, chunk_seq=0)), "l", 0.05)
    fetcher.receive(chunk(0), "l", 0.1)
    fetcher.receive(chunk(180), "l", 0.2)  # the chunk at 90 lost
    assert not fetcher.done
    deadline = fetcher.next_deadline()
    assert deadline is not None
    fetcher.on_timer(deadline)
    assert _sent(fetcher, deadline) == [
        LogRequestData(target_system=1, target_component=1, id=1, ofs=90, count=90)
    ]
    fetcher.receive(chunk(90), "l", deadline + 0.01)
    assert fetcher.done and fetcher.error is None and fetcher.data == payload
    # A log that grew after it was listed: the chunk across the listed size is cut.
    grown = LogFetcher(1, 1, 1, 150, 0.0)
    grown.receive(chunk(0), "l", 0.1)
    grown.receive(chunk(90), "l", 0.2)
    assert grown.done and grown.data == payload[:150]
    assert _sent(fetcher, deadline + 0.01) == [LogRequestEnd(target_system=1, target_component=1)]


# -- the retry shape the clients share (mavlink_bridge.clients.retry_client) ------------------


def _command(now: float) -> tuple[Any, Any]:
    client = CommandClient(1, 1, system_id=255, component_id=190)
    return client, client.long(400, now, 1.0)


def _param_read(now: float) -> tuple[Any, Any]:
    client = ParamClient(1, 1, system_id=255, component_id=190)
    return client, client.read("CRUISE_SPEED", now)


def _mission_list(now: float) -> tuple[Any, Any]:
    transfer = MissionDownloader(0, 1, 1, now, max_tries=4)
    return transfer, transfer


@pytest.mark.parametrize(
    ("start", "sends", "error"),
    [
        (_command, COMMAND_TRIES, f"no answer after {COMMAND_TRIES} tries"),
        (_param_read, PARAM_TRIES, f"CRUISE_SPEED: no reply after {PARAM_TRIES} tries"),
        (_mission_list, 4, "no reply to MISSION_REQUEST_LIST after 4 tries"),
    ],
)
def test_each_client_sends_again_at_its_deadline_until_its_sends_run_out(
    start: Any, sends: int, error: str
) -> None:
    machine, op = start(10.0)
    sent = _sent(machine, 10.0)
    now = 10.0
    for _ in range(sends - 1):  # each deadline: the same request again, nothing before it
        deadline = machine.next_deadline()
        assert deadline > now
        machine.on_timer(deadline - 1e-6)
        assert _sent(machine, deadline) == [] and not op.done
        now = deadline
        # a reply from another system, or an unrelated message, changes nothing
        machine.receive(dataclasses.replace(_value("CRUISE_SPEED", 2.0, 0), src_system=2), "l", now)
        machine.receive(frame(CommandAck(command=400, result=0), system=2), "l", now)
        machine.on_timer(now)
        again = _sent(machine, now)
        assert [type(m) for m in again] == [type(m) for m in sent]
    machine.on_timer(machine.next_deadline())
    assert op.done and op.error == error and machine.next_deadline() is None
