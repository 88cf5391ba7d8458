"""The mission protocol: golden message sequences on in-memory frames, no clock.

Time is only ever the ``now`` the test passes; a loss is a frame not delivered and
``now`` jumped to ``next_deadline()``. pymavlink is used here only as the independent
reference for enum values.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import pytest
from hypothesis import event, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mav

from autopilot.fence import Fence
from autopilot.geodesy import GeoPoint, LocalFrame
from autopilot.mission import Mission, MissionError, MissionItem, home_item
from autopilot.storage import StorageError
from mavlink_bridge.services.mission_service import (
    DOWNLOAD_ROUNDS,
    ITEM_WARNING,
    MAX_FOLLOWED,
    PROBE_AFTER,
    REQUEST_WARNING,
    RETRY_FIRST_S,
    RETRY_MAX_S,
    RETRY_MIN_S,
    UPLOAD_TIMEOUT_S,
    MissionResult,
    MissionService,
    item_from_wire,
    item_int_to_legacy,
    item_to_wire,
)
from mavlink_bridge.services.service import Outgoing, Service
from mavlink_bridge.wire.codec import Codec, Frame
from mavlink_bridge.wire.messages import (
    Heartbeat,
    Message,
    MissionAck,
    MissionClearAll,
    MissionCount,
    MissionRequest,
    MissionRequestInt,
    MissionRequestList,
    MissionSetCurrent,
    MissionWritePartialList,
    Statustext,
)
from mavlink_bridge.wire.messages import MissionItem as MissionItemMsg
from mavlink_bridge.wire.messages import MissionItemInt as MissionItemIntMsg

WARNING = 4


@dataclass(frozen=True, slots=True)
class Peer:
    link: str
    system: int
    component: int


QGC = Peer("udp:qgc", 255, 190)
MAVSDK = Peer("udp:mavsdk", 245, 190)
MAVPROXY = Peer("udp:mavproxy", 255, 230)

# An old mission, to check that failed uploads keep it.
OLD = Mission.from_items(
    [home_item(47.0, 8.0, 400.0), MissionItem(command=16, frame=3, x=47.001, y=8.001)]
)


def send(service: MissionService, peer: Peer, message: Message, now: float = 0.0) -> list[Outgoing]:
    service.receive(
        Frame(src_system=peer.system, src_component=peer.component, message=message, signed=False),
        peer.link,
        now,
    )
    return service.messages_to_send(now)


def timer(service: MissionService, now: float) -> list[Outgoing]:
    service.on_timer(now)
    return service.messages_to_send(now)


def count(n: int, mission_type: int = 0, system: int = 1) -> MissionCount:
    return MissionCount(
        target_system=system, target_component=1, count=n, mission_type=mission_type
    )


def item_int(
    seq: int,
    lat_e7: int,
    lon_e7: int,
    *,
    frame: int = 3,
    command: int = 16,
    mission_type: int = 0,
    current: int = 0,
    z: float = 10.0,
    param1: float = 0.0,
) -> MissionItemIntMsg:
    return MissionItemIntMsg(
        target_system=1,
        target_component=1,
        seq=seq,
        frame=frame,
        command=command,
        current=current,
        autocontinue=1,
        param1=param1,
        param2=0.0,
        param3=0.0,
        param4=0.0,
        x=lat_e7,
        y=lon_e7,
        z=z,
        mission_type=mission_type,
    )


def item_float(
    seq: int, lat: float, lon: float, *, current: int = 0, frame: int = 3, command: int = 16
) -> MissionItemMsg:
    return MissionItemMsg(
        target_system=1,
        target_component=1,
        seq=seq,
        frame=frame,
        command=command,
        current=current,
        autocontinue=1,
        param1=0.0,
        param2=0.0,
        param3=0.0,
        param4=0.0,
        x=lat,
        y=lon,
        z=5.0,
    )


def waypoints(n: int) -> list[MissionItemIntMsg]:
    """``n`` distinct waypoints, seq 0 to n - 1."""
    return [item_int(seq, 473977000 + seq, 85456000) for seq in range(n)]


def start_upload(
    service: MissionService, peer: Peer, plan: list[MissionItemIntMsg], sent: int
) -> None:
    """An upload of ``plan`` from ``peer`` with its first ``sent`` items delivered."""
    send(service, peer, count(len(plan)))
    for item in plan[:sent]:
        send(service, peer, item)


def request(peer: Peer, seq: int, mission_type: int = 0) -> Outgoing:
    """The vehicle's request for item ``seq``: MISSION_REQUEST, as ArduPilot asks."""
    message = MissionRequest(
        target_system=peer.system,
        target_component=peer.component,
        seq=seq,
        mission_type=mission_type,
    )
    return Outgoing(message=message, to=peer.link)


def ack(peer: Peer, result: int, mission_type: int = 0) -> Outgoing:
    message = MissionAck(
        target_system=peer.system,
        target_component=peer.component,
        type=result,
        mission_type=mission_type,
    )
    return Outgoing(message=message, to=peer.link)


def acks(out: list[Outgoing]) -> list[int]:
    return [o.message.type for o in out if isinstance(o.message, MissionAck)]


# QGC-APM's plan: its home as seq 0 (frame 0, current=1), then waypoints in frame 3,
# all inside MISSION_ITEM_INT with x/y in degE7.
QGC_PLAN = [
    item_int(0, 473977418, 85455938, frame=0, current=1, z=488.0),
    item_int(1, 473980000, 85460000),
    item_int(2, 473985000, 85470000, z=15.5),
]


def upload(
    service: MissionService,
    peer: Peer,
    items: Sequence[MissionItemIntMsg | MissionItemMsg],
    mission_type: int = 0,
) -> None:
    """A loss-free upload at ``now``, checked message by message: one final ACK, and
    ArduPilot's warning once after the first legacy MISSION_ITEM."""
    assert send(service, peer, count(len(items), mission_type)) == [request(peer, 0, mission_type)]
    warned = False
    for seq, item in enumerate(items):
        out = send(service, peer, item)
        if isinstance(item, MissionItemMsg) and not warned:
            warned = True
            assert out[:1] == [text(peer, ITEM_WARNING)]
            out = out[1:]
        last = seq + 1 == len(items)
        assert out == [ack(peer, 0, mission_type) if last else request(peer, seq + 1, mission_type)]
    finish_final_acks(service, peer, 0, mission_type)


def text(peer: Peer, words: str, severity: int = WARNING) -> Outgoing:
    return Outgoing(message=Statustext(severity=severity, text=words), to=peer.link)


def finish_final_acks(
    service: MissionService, peer: Peer, result: int, mission_type: int = 0, now: float = 0.0
) -> None:
    """After a final ACK nothing is pending: ArduPilot sends it once, never again."""
    assert service.next_deadline() is None
    assert timer(service, now + 10.0) == []


def test_is_a_service() -> None:
    service: Service = MissionService()
    assert service.next_deadline() is None
    assert service.messages_to_send(0.0) == []


def test_result_numbers_are_pymavlinks() -> None:
    for result in MissionResult:
        assert result == getattr(mav, f"MAV_MISSION_{result.name}")


# ---------------------------------------------------------------------------------------
# Upload


def test_upload_qgc_frames_0_and_3_in_mission_item_int_are_deg_e7() -> None:
    service = MissionService(missions={0: OLD})
    upload(service, QGC, QGC_PLAN)
    items = service.current(0).items
    assert items == (
        MissionItem(command=16, frame=0, x=473977418 / 1e7, y=85455938 / 1e7, z=488.0),
        MissionItem(command=16, frame=3, x=47.398, y=8.546, z=10.0),
        MissionItem(command=16, frame=3, x=47.3985, y=8.547, z=15.5),
    )
    assert service.take_committed() == [0]
    assert service.take_committed() == []
    assert service.next_deadline() is None
    assert service.stats.uploads == 1


def test_upload_mavsdk_frames_6_and_2() -> None:
    service = MissionService()
    plan = [
        item_int(0, 0, 0, frame=6, z=0.0),
        item_int(1, -337000000, 1511000000, frame=6, z=3.0),
        # DO_CHANGE_SPEED in frame 2: x/y are raw integers, not degrees.
        replace(item_int(2, 5, 7, frame=2, command=178, param1=1.0), param2=2.5),
    ]
    upload(service, MAVSDK, plan)
    items = service.current(0).items
    assert (items[1].frame, items[1].x, items[1].y, items[1].z) == (6, -33.7, 151.1, 3.0)
    assert (items[2].frame, items[2].command, items[2].x, items[2].y) == (2, 178, 5.0, 7.0)
    assert items[2].param2 == 2.5


def test_upload_legacy_mission_item_float_degrees() -> None:
    service = MissionService()
    plan = [item_float(0, 47.5, 8.25, frame=0), item_float(1, -33.75, 151.5)]
    upload(service, MAVPROXY, plan)
    items = service.current(0).items
    assert [(i.frame, i.x, i.y, i.z) for i in items] == [
        (0, 47.5, 8.25, 5.0),
        (3, -33.75, 151.5, 5.0),
    ]


def test_lost_item_is_asked_again_soon_until_a_round_trip_is_measured() -> None:
    service = MissionService()
    assert send(service, QGC, count(3), now=10.0) == [request(QGC, 0)]
    # Nothing measured on this link yet: half of MAVSDK's timeout.
    assert service.next_deadline() == pytest.approx(10.0 + RETRY_FIRST_S)
    assert send(service, QGC, QGC_PLAN[0], now=10.2) == [request(QGC, 1)]
    # Item 1 is lost; 0.2 s round trip: four of them.
    assert service.next_deadline() == pytest.approx(10.2 + 0.8)
    deadline = service.next_deadline()
    assert deadline is not None
    assert timer(service, math.nextafter(deadline, -math.inf)) == []
    assert timer(service, deadline) == [request(QGC, 1)]
    # A repeat's answer measures nothing (it may answer the first request).
    assert send(service, QGC, QGC_PLAN[1], now=deadline + 0.5) == [request(QGC, 2)]
    assert service.next_deadline() == pytest.approx(deadline + 0.5 + 0.8)
    assert send(service, QGC, QGC_PLAN[2], now=deadline + 0.6) == [ack(QGC, 0)]
    assert len(service.current(0)) == 3
    assert service.stats.re_requests == 1


def test_a_fast_link_is_asked_again_sooner_but_never_under_the_floor() -> None:
    service = MissionService()
    plan = waypoints(6)
    now = 0.0
    send(service, QGC, count(6), now=now)
    for item in plan[:5]:
        now += 0.002  # 2 ms round trips
        send(service, QGC, item, now=now)
    assert service.next_deadline() == pytest.approx(now + RETRY_MIN_S)


def test_a_slow_link_is_asked_again_no_later_than_ardupilot_would() -> None:
    service = MissionService()
    plan = waypoints(4)
    now = 0.0
    send(service, QGC, count(4), now=now)
    for item in plan[:3]:
        now += 0.6  # a congested radio: four round trips would be 2.4 s
        send(service, QGC, item, now=now)
    assert service.next_deadline() == pytest.approx(now + RETRY_MAX_S)


def test_repeats_alternate_missing_and_next_then_cancel_with_15_keeping_the_old_mission() -> None:
    service = MissionService(missions={0: OLD})
    assert send(service, QGC, count(3)) == [request(QGC, 0)]
    assert send(service, QGC, QGC_PLAN[0]) == [request(QGC, 1)]
    # Every second repeat asks for the item after the missing one (a client counting
    # sends per item takes it as new); the answer is dropped and item 1 asked again.
    asked = []
    now = 0.0
    while True:
        deadline = service.next_deadline()
        assert deadline is not None
        now = deadline
        out = timer(service, now)
        first = out[0].message
        if not isinstance(first, MissionRequest):
            break
        assert len(out) == 1
        asked.append(first.seq)
    assert now >= UPLOAD_TIMEOUT_S
    assert asked[:4] == [1, 2, 1, 2]
    # All at now=0: a zero round trip, so the floor interval.
    assert len(asked) == pytest.approx(UPLOAD_TIMEOUT_S / RETRY_MIN_S, abs=1)
    assert out == [
        ack(QGC, 15),
        Outgoing(
            message=Statustext(severity=WARNING, text="Mission upload timeout"),
            to=QGC.link,
        ),
    ]
    assert service.next_deadline() is None
    assert service.current(0) == OLD
    assert service.take_committed() == []
    # The late item belongs to no upload now: ArduPilot's ERROR.
    assert send(service, QGC, QGC_PLAN[1], now=now + 1) == [ack(QGC, MissionResult.ERROR)]
    assert service.stats.cancelled == 1
    assert service.stats.re_requests == len(asked)


def test_the_last_item_is_asked_again_alone() -> None:
    service = MissionService()
    send(service, QGC, count(2))
    send(service, QGC, QGC_PLAN[0])
    for _ in range(3):
        deadline = service.next_deadline()
        assert deadline is not None
        assert timer(service, deadline) == [request(QGC, 1)]


def test_a_stale_item_moves_the_request_to_just_after_it_once() -> None:
    # A pointer client (MAVSDK) that resent item 0 serves only seqs up to 1 now.
    service = MissionService()
    plan = waypoints(4)
    start_upload(service, MAVSDK, plan, 3)
    assert send(service, MAVSDK, plan[0]) == [request(MAVSDK, 1)]
    assert send(service, MAVSDK, plan[0]) == []  # a copy: its request is out already
    assert send(service, MAVSDK, plan[1]) == [request(MAVSDK, 2)]
    assert send(service, MAVSDK, plan[2]) == [request(MAVSDK, 3)]
    assert send(service, MAVSDK, plan[3]) == [ack(MAVSDK, 0)]
    assert service.stats.dropped_items == 4


def repeats_asked(service: MissionService, n: int) -> list[int]:
    """The seqs the next ``n`` upload repeats ask for (the uploader silent)."""
    asked = []
    for _ in range(n):
        due = service.next_deadline()
        assert due is not None
        out = timer(service, due)
        assert len(out) == 1 and isinstance(out[0].message, MissionRequest)
        asked.append(out[0].message.seq)
    return asked


def test_a_silent_uploader_is_probed_below_the_missing_item() -> None:
    # A late copy of an old request moves MAVSDK's pointer back, and if the item it
    # sends then is lost it answers nothing above that pointer: only a request at or
    # below it gets it going again.
    service = MissionService()
    plan = waypoints(8)
    start_upload(service, MAVSDK, plan, 5)
    asked = repeats_asked(service, PROBE_AFTER + 6)
    assert asked[: PROBE_AFTER - 1] == [5 + turn % 2 for turn in range(PROBE_AFTER - 1)]
    # A probe one below, then where the uploader is if it answered it; each third
    # silent repeat probes one further down.
    assert asked[PROBE_AFTER - 1 :] == [4, 5, 6, 3, 4, 5, 2]
    # The answer to a probe (an old item) is dropped; the next repeat asks for the one
    # after it, and the walk forward goes on.
    assert send(service, MAVSDK, plan[2]) == []
    assert repeats_asked(service, 1) == [3]
    assert send(service, MAVSDK, plan[3]) == [request(MAVSDK, 4)]
    assert send(service, MAVSDK, plan[4]) == [request(MAVSDK, 5)]
    assert send(service, MAVSDK, plan[5]) == [request(MAVSDK, 6)]


def test_an_uploader_that_answers_is_not_probed() -> None:
    service = MissionService()
    plan = waypoints(8)
    start_upload(service, MAVSDK, plan, 5)
    asked = []
    for _ in range(3 * PROBE_AFTER):
        asked += repeats_asked(service, 1)
        send(service, MAVSDK, plan[4])  # a copy of the last item: not progress
    assert set(asked) == {5, 6}


def test_repeats_ask_where_the_uploader_is_when_it_ran_ahead() -> None:
    # Item 5 lost, then the uploader answered a request for 6: its pointer is at 7, or
    # at 6 once it has been asked for 5 again (and that item lost too).
    service = MissionService()
    plan = waypoints(10)
    start_upload(service, MAVSDK, plan, 5)
    assert send(service, MAVSDK, plan[6]) == [request(MAVSDK, 5)]
    assert repeats_asked(service, 5) == [5, 6, 7, 5, 6]


def test_the_pointer_past_the_end_is_never_asked_for() -> None:
    service = MissionService()
    plan = waypoints(4)
    start_upload(service, MAVSDK, plan, 2)
    assert send(service, MAVSDK, plan[3]) == [request(MAVSDK, 2)]
    assert repeats_asked(service, 4) == [2, 3, 2, 3]


def test_the_final_ack_is_sent_once() -> None:
    service = MissionService()
    send(service, MAVSDK, count(2), now=1.0)
    send(service, MAVSDK, QGC_PLAN[0], now=1.0)
    assert send(service, MAVSDK, QGC_PLAN[1], now=1.0) == [ack(MAVSDK, 0)]
    finish_final_acks(service, MAVSDK, 0, now=1.0)
    send(service, MAVSDK, count(2), now=2.0)
    send(service, MAVSDK, QGC_PLAN[0], now=2.0)
    send(service, MAVSDK, QGC_PLAN[1], now=2.0)
    assert send(service, QGC, count(1), now=2.01) == [request(QGC, 0)]
    assert service.next_deadline() == pytest.approx(2.01 + RETRY_FIRST_S)


def test_wrong_seq_is_dropped_and_the_expected_item_re_requested() -> None:
    service = MissionService()
    assert send(service, QGC, count(3)) == [request(QGC, 0)]
    assert send(service, QGC, QGC_PLAN[0]) == [request(QGC, 1)]
    assert send(service, QGC, QGC_PLAN[2]) == [request(QGC, 1)]  # skipped ahead
    assert send(service, QGC, QGC_PLAN[0]) == [request(QGC, 1)]  # a duplicate
    # No fence upload is running: ArduPilot's ERROR, and the mission upload goes on.
    assert send(service, QGC, replace(QGC_PLAN[1], mission_type=1)) == [ack(QGC, 1, 1)]
    assert send(service, QGC, QGC_PLAN[1]) == [request(QGC, 2)]
    assert send(service, QGC, QGC_PLAN[2]) == [ack(QGC, 0)]
    assert len(service.current(0)) == 3
    assert service.stats.dropped_items == 3


def test_unsupported_frame_is_refused_with_2_and_the_old_mission_kept() -> None:
    service = MissionService(missions={0: OLD})
    assert send(service, QGC, count(3)) == [request(QGC, 0)]
    assert send(service, QGC, QGC_PLAN[0]) == [request(QGC, 1)]
    out = send(service, QGC, replace(QGC_PLAN[1], frame=7))
    assert out[0] == ack(QGC, 2)
    assert isinstance(out[1].message, Statustext)
    assert out[1].message.text == "Mission item 1: unsupported frame 7"
    assert len(out) == 2
    finish_final_acks(service, QGC, 2)  # the refusal is the final ACK, sent once
    assert send(service, QGC, QGC_PLAN[2]) == [ack(QGC, MissionResult.ERROR)]
    assert service.current(0) == OLD
    assert service.take_committed() == []


def test_bad_latitude_is_refused_with_param5_x_and_the_old_mission_kept() -> None:
    service = MissionService(missions={0: OLD})
    plan = [*QGC_PLAN[:2], item_int(2, 950000000, 85470000)]
    assert send(service, QGC, count(3)) == [request(QGC, 0)]
    assert send(service, QGC, plan[0]) == [request(QGC, 1)]
    assert send(service, QGC, plan[1]) == [request(QGC, 2)]
    out = send(service, QGC, plan[2])
    assert out == [
        ack(QGC, MissionResult.INVALID_PARAM5_X),  # ArduPilot's code for a latitude
        Outgoing(
            message=Statustext(severity=WARNING, text="Mission item 2: latitude 95.0 out of range"),
            to=QGC.link,
        ),
    ]
    assert service.current(0) == OLD
    assert service.take_committed() == []
    assert service.stats.rejected == 1


@pytest.mark.parametrize(
    ("bad", "result"),
    [
        (item_int(2, 0, 0, frame=2, command=177, param1=9.0), MissionResult.INVALID_PARAM1),
        (item_int(2, 0, 0, frame=2, command=177, param1=0.0), MissionResult.INVALID_PARAM1),
        (
            replace(item_int(2, 0, 0, frame=2, command=177, param1=1.0), param2=-2.0),
            MissionResult.INVALID_PARAM2,
        ),
        (item_int(2, 473980000, 85460000, param1=-1.0), MissionResult.INVALID_PARAM1),
        (item_int(2, 473980000, 85460000, frame=2), MissionResult.UNSUPPORTED_FRAME),
        (item_int(2, 0, 0), MissionResult.INVALID),
        (replace(item_int(2, 473980000, 85460000), z=math.inf), MissionResult.INVALID_PARAM7),
        (replace(item_int(2, 473980000, 85460000), z=math.nan), MissionResult.INVALID_PARAM7),
        (item_int(2, 473980000, 1850000000), MissionResult.INVALID_PARAM6_Y),
        (replace(item_int(2, 473980000, 85460000), param3=math.inf), MissionResult.INVALID_PARAM3),
        (replace(item_int(2, 473980000, 85460000), param4=-math.inf), MissionResult.INVALID_PARAM4),
    ],
)
def test_validation_errors_map_to_ack_codes(bad: MissionItemIntMsg, result: int) -> None:
    service = MissionService(missions={0: OLD})
    assert send(service, QGC, count(3)) == [request(QGC, 0)]
    send(service, QGC, QGC_PLAN[0])
    send(service, QGC, QGC_PLAN[1])
    assert acks(send(service, QGC, bad)) == [result]
    assert service.current(0) == OLD


def test_count_zero_clears() -> None:
    service = MissionService(missions={0: OLD})
    assert send(service, QGC, count(0)) == [ack(QGC, 0)]
    assert service.current(0) == Mission()
    assert service.take_committed() == [0]
    assert service.next_deadline() is None


def test_second_count_from_the_same_sender_restarts() -> None:
    service = MissionService()
    assert send(service, QGC, count(3)) == [request(QGC, 0)]
    assert send(service, QGC, QGC_PLAN[0]) == [request(QGC, 1)]
    assert send(service, QGC, QGC_PLAN[1]) == [request(QGC, 2)]
    assert send(service, QGC, count(2)) == [request(QGC, 0)]
    assert send(service, QGC, QGC_PLAN[0]) == [request(QGC, 1)]
    assert send(service, QGC, QGC_PLAN[1]) == [ack(QGC, 0)]
    assert len(service.current(0)) == 2


def test_another_sender_is_denied_and_the_first_upload_completes() -> None:
    service = MissionService()
    assert send(service, QGC, count(3)) == [request(QGC, 0)]
    assert send(service, QGC, QGC_PLAN[0]) == [request(QGC, 1)]
    assert send(service, MAVSDK, count(2, mission_type=1)) == [ack(MAVSDK, 14, 1)]
    # Not the uploader's: ArduPilot's DENIED for the item asked for, 13 for another.
    assert send(service, MAVSDK, QGC_PLAN[1]) == [ack(MAVSDK, 14)]
    assert send(service, MAVSDK, QGC_PLAN[2]) == [ack(MAVSDK, 13)]
    assert send(service, QGC, QGC_PLAN[1]) == [request(QGC, 2)]
    assert send(service, QGC, QGC_PLAN[2]) == [ack(QGC, 0)]
    assert len(service.current(0)) == 3
    assert service.stats.denied == 1
    # Now the other one may upload.
    upload(service, MAVSDK, QGC_PLAN[:2])
    assert len(service.current(0)) == 2


FENCE = [
    item_int(0, 473970000, 85450000, frame=5, command=5001, mission_type=1, param1=3.0),
    item_int(1, 473990000, 85450000, frame=5, command=5001, mission_type=1, param1=3.0),
    item_int(2, 473990000, 85480000, frame=5, command=5001, mission_type=1, param1=3.0),
]
RALLY = [item_int(0, 473975000, 85460000, frame=6, command=5100, mission_type=2)]


def test_fence_and_rally_are_stored_apart_with_their_types_echoed() -> None:
    service = MissionService(missions={0: OLD})
    upload(service, QGC, FENCE, mission_type=1)
    upload(service, QGC, RALLY, mission_type=2)
    assert service.current(0) == OLD
    assert [i.command for i in service.current(1).items] == [5001] * 3
    assert service.current(1).items[1].x == 47.399
    assert [i.command for i in service.current(2).items] == [5100]
    assert service.take_committed() == [1, 2]
    assert send(
        service, QGC, MissionRequestList(target_system=1, target_component=1, mission_type=2)
    ) == [
        Outgoing(
            message=MissionCount(target_system=255, target_component=190, count=1, mission_type=2),
            to=QGC.link,
        )
    ]
    assert send(
        service, QGC, MissionClearAll(target_system=1, target_component=1, mission_type=1)
    ) == [ack(QGC, 0, 1)]
    assert service.current(1) == Mission()
    assert len(service.current(2)) == 1
    assert service.current(0) == OLD


def test_a_validator_refuses_a_plan_with_its_ack_code_and_keeps_the_old_one() -> None:
    def no_small_fences(plan: Mission) -> None:
        if len(plan) < 4:
            raise MissionError("polygon needs 4 vertices here", 0, "param1")

    service = MissionService(validators={1: no_small_fences})
    assert send(service, QGC, count(3, 1)) == [request(QGC, 0, 1)]
    send(service, QGC, FENCE[0])
    send(service, QGC, FENCE[1])
    out = send(service, QGC, FENCE[2])
    assert out[0] == ack(QGC, 1, 1)  # ArduPilot: every fence geometry fault is ERROR
    assert isinstance(out[1].message, Statustext) and "4 vertices" in out[1].message.text
    assert service.current(1) == Mission()
    assert service.take_committed() == []
    upload(service, QGC, RALLY, mission_type=2)  # other plan types are not checked
    assert service.take_committed() == [2]


def test_a_list_too_long_to_store_is_refused_at_once_with_no_space() -> None:
    service = MissionService(missions={0: OLD}, max_items=10)
    out = send(service, QGC, count(11))
    assert out[0] == ack(QGC, 4)
    assert isinstance(out[1].message, Statustext) and "at most 10" in out[1].message.text
    assert not service.uploading and service.current(0) == OLD
    assert send(service, QGC, count(10)) == [request(QGC, 0)]  # the limit itself fits


def test_an_unknown_plan_type_is_unsupported() -> None:
    service = MissionService()
    assert send(service, QGC, count(2, mission_type=3)) == [ack(QGC, 3, 3)]
    list_ = MissionRequestList(target_system=1, target_component=1, mission_type=7)
    assert send(service, QGC, list_) == [ack(QGC, 3, 7)]
    assert service.next_deadline() is None


# ---------------------------------------------------------------------------------------
# Download


def request_int(seq: int, mission_type: int = 0) -> MissionRequestInt:
    return MissionRequestInt(
        target_system=1, target_component=1, seq=seq, mission_type=mission_type
    )


def test_download_returns_the_upload_field_by_field() -> None:
    service = MissionService()
    plan = [*QGC_PLAN, item_int(3, -1, 1799999999, frame=11, z=-2.25)]
    upload(service, QGC, plan)
    list_ = MissionRequestList(target_system=1, target_component=1)
    assert send(service, MAVSDK, list_) == [
        Outgoing(
            message=MissionCount(target_system=245, target_component=190, count=4), to=MAVSDK.link
        )
    ]
    for sent in plan:
        # ArduPilot's current flag (0 here) and frames: 11 (terrain, _INT) comes back as 10.
        expected = replace(sent, target_system=245, target_component=190, current=0)
        if sent.frame == 11:
            expected = replace(expected, frame=10)
        assert send(service, MAVSDK, request_int(sent.seq)) == [
            Outgoing(message=expected, to=MAVSDK.link)
        ]
    # The ground station's final ACK is taken silently and leaves nothing pending.
    assert send(service, MAVSDK, MissionAck(target_system=1, target_component=1, type=0)) == []
    assert service.next_deadline() is None


def seqs(out: list[Outgoing]) -> list[int]:
    return [o.message.seq for o in out if isinstance(o.message, MissionItemIntMsg)]


def test_a_quiet_download_gets_its_count_again_then_what_it_may_be_missing() -> None:
    service = MissionService()
    plan = waypoints(5)
    upload(service, QGC, plan)
    list_ = MissionRequestList(target_system=1, target_component=1)
    send(service, MAVSDK, list_, now=10.0)
    # No request: the COUNT was lost, or the request was (nothing measured yet).
    now = 10.0 + RETRY_FIRST_S
    assert service.next_deadline() == pytest.approx(now)
    out = timer(service, now)
    assert [type(o.message) for o in out] == [MissionCount]
    assert seqs(send(service, MAVSDK, request_int(0), now=now + 0.01)) == [0]
    assert seqs(send(service, MAVSDK, request_int(1), now=now + 0.02)) == [1]
    # Item 1 or the request for 2 is lost: 10 ms round trip, the floor interval.
    now += 0.02 + RETRY_MIN_S
    assert service.next_deadline() == pytest.approx(now)
    assert seqs(timer(service, now)) == [1, 2]
    now += RETRY_MIN_S
    assert seqs(timer(service, now)) == [1, 2, 3]
    # The client had item 2 (its request for 3 was lost): it asks for 3 next.
    assert seqs(send(service, MAVSDK, request_int(3), now=now + 0.01)) == [3]
    assert seqs(timer(service, now + 0.01 + RETRY_MIN_S)) == [3, 4]
    # The last item asked for and sent: nothing more is repeated, the client's own
    # retries ask again if it was lost.
    assert seqs(send(service, MAVSDK, request_int(4), now=now + 0.1)) == [4]
    assert service.next_deadline() is None
    assert send(service, MAVSDK, MissionAck(target_system=1, target_component=1, type=0)) == []
    assert service.next_deadline() is None


def test_download_repeats_are_bounded_and_end_with_a_new_plan() -> None:
    service = MissionService()
    plan = waypoints(3)
    upload(service, QGC, plan)
    list_ = MissionRequestList(target_system=1, target_component=1)
    send(service, MAVPROXY, list_, now=0.0)
    send(service, MAVPROXY, request_int(0), now=0.0)
    repeats = []
    while (due := service.next_deadline()) is not None:
        repeats.append(seqs(timer(service, due)))
    assert len(repeats) == DOWNLOAD_ROUNDS + 1  # the last wake only lets go
    assert repeats[:3] == [[0, 1], [0, 1, 2], [0, 1, 2]]
    assert repeats[-1] == []
    # Left to the client's own retries, not forgotten: its next request resumes it.
    assert seqs(send(service, MAVPROXY, request_int(1), now=2.0)) == [1]
    due = service.next_deadline()
    assert due is not None and due > 2.0
    assert seqs(timer(service, due)) == [1, 2]
    # A new upload of the plan being read ends following it.
    send(service, MAVPROXY, list_, now=5.0)
    assert service.next_deadline() is not None
    upload(service, QGC, plan)
    assert service.next_deadline() is None


def test_followed_downloads_and_measured_links_are_bounded() -> None:
    service = MissionService(missions={0: OLD})
    list_ = MissionRequestList(target_system=1, target_component=1)
    for port in range(100):
        peer = Peer(f"udp:gcs{port}", 255, 190)
        send(service, peer, list_, now=port * 0.01)
        send(service, peer, request_int(0), now=port * 0.01 + 0.001)
    assert len(service._followed) == MAX_FOLLOWED
    assert len(service._round_trips) <= 2 * MAX_FOLLOWED


def test_pipelined_requests_are_each_answered_legacy_requests_too() -> None:
    service = MissionService()
    plan = [*QGC_PLAN, item_int(3, 473986000, 85471000), item_int(4, 473987000, 85472000)]
    upload(service, QGC, plan)
    for seq in range(5):
        legacy = MissionRequest(target_system=1, target_component=1, seq=seq)
        message = legacy if seq % 2 else request_int(seq)
        service.receive(
            Frame(src_system=255, src_component=230, message=message, signed=False),
            MAVPROXY.link,
            0.0,
        )
    out = service.messages_to_send(0.0)
    assert [o.to for o in out] == [MAVPROXY.link] * 6
    # A MISSION_REQUEST gets a MISSION_ITEM (float degrees), ArduPilot's warning once.
    expected: list[Message] = []
    for p in plan:
        sent = replace(p, target_system=255, target_component=230, current=0)
        expected.append(item_int_to_legacy(sent) if p.seq % 2 else sent)
    expected.insert(2, Statustext(severity=WARNING, text=REQUEST_WARNING))
    assert [o.message for o in out] == expected
    first = out[1].message
    assert isinstance(first, MissionItemMsg)
    assert (first.x, first.y) == pytest.approx((47.398, 8.546))
    assert service.stats.items_sent == 5


def count_to(peer: Peer, n: int, mission_type: int = 0) -> Outgoing:
    message = MissionCount(
        target_system=peer.system,
        target_component=peer.component,
        count=n,
        mission_type=mission_type,
    )
    return Outgoing(message=message, to=peer.link)


def test_out_of_range_request_gets_invalid_sequence_after_the_count() -> None:
    # ArduPilot: MISSION_COUNT (the real size) then INVALID_SEQUENCE for a
    # MISSION_REQUEST_INT; INVALID_SEQUENCE alone for a MISSION_REQUEST.
    service = MissionService(missions={0: OLD})
    assert send(service, QGC, request_int(2)) == [count_to(QGC, 2), ack(QGC, 13)]
    fence_request = request_int(0, mission_type=2)
    assert send(service, QGC, fence_request) == [count_to(QGC, 0, 2), ack(QGC, 13, 2)]
    legacy = MissionRequest(target_system=1, target_component=1, seq=5)
    assert send(service, QGC, legacy) == [ack(QGC, 13)]
    assert service.stats.out_of_range == 3


def test_home_callable_answers_seq_0_and_keeps_a_home_slot() -> None:
    home = home_item(-35.3632621, 149.1652374, 584.0)
    service = MissionService(home=lambda: home)
    list_ = MissionRequestList(target_system=1, target_component=1)
    out = send(service, QGC, list_)
    assert isinstance(out[0].message, MissionCount)
    assert out[0].message.count == 1
    (reply,) = send(service, QGC, request_int(0))
    assert reply.message == MissionItemIntMsg(
        target_system=255,
        target_component=190,
        seq=0,
        frame=0,
        command=16,
        current=0,
        autocontinue=1,
        param1=0.0,
        param2=0.0,
        param3=0.0,
        param4=0.0,
        x=-353632621,
        y=1491652374,
        z=584.0,
        mission_type=0,
    )
    # The fence has no home slot.
    fence_request = request_int(0, mission_type=1)
    assert send(service, QGC, fence_request) == [count_to(QGC, 0, 1), ack(QGC, 13, 1)]


def test_current_is_set_as_ardupilot_sets_it() -> None:
    # ArduPilot's SITL compares an item's command number with the active item's seq:
    # the active waypoint is not flagged, but every NAV_WAYPOINT (16) is while item 16 is
    # the active one.
    service = MissionService(missions={0: OLD})

    def currents() -> list[int]:
        out = [send(service, QGC, request_int(seq))[0].message for seq in range(2)]
        return [m.current for m in out if isinstance(m, MissionItemIntMsg)]

    service.current_seq = 1
    assert currents() == [0, 0]
    service.current_seq = lambda: 16
    assert currents() == [1, 1]


@pytest.mark.slow
@settings(max_examples=300, deadline=None)
@given(
    frame=st.sampled_from([0, 3, 5, 6, 10, 11, 2]),
    x=st.integers(-(2**31), 2**31 - 1),
    y=st.integers(-(2**31), 2**31 - 1),
)
def test_deg_e7_round_trip_is_exact(frame: int, x: int, y: int) -> None:
    sent = item_int(4, x, y, frame=frame, mission_type=1)
    back = item_to_wire(
        item_from_wire(sent),
        seq=4,
        mission_type=1,
        current=False,
        target_system=1,
        target_component=1,
    )
    assert back == sent


# ---------------------------------------------------------------------------------------
# Clear, set current, partial list, guided goto, addressing


def test_clear_all() -> None:
    service = MissionService(
        missions={
            0: OLD,
            2: Mission.from_items([MissionItem(command=5100, frame=6, x=47.0, y=8.0)]),
        }
    )
    clear = MissionClearAll(target_system=1, target_component=1)
    assert send(service, QGC, clear) == [ack(QGC, 0)]
    assert service.current(0) == Mission()
    assert len(service.current(2)) == 1
    assert service.take_committed() == [0]
    assert send(service, QGC, replace(clear, mission_type=255)) == [ack(QGC, 0, 255)]
    assert service.current(2) == Mission()
    assert service.take_committed() == [0, 1, 2]


@pytest.mark.parametrize("clearer", [QGC, MAVSDK], ids=["the uploader", "another station"])
@pytest.mark.parametrize("clear_type", [0, 255])
def test_a_clear_during_an_upload_cancels_it_and_clears(clearer: Peer, clear_type: int) -> None:
    """ArduPilot Rover 4.7's SITL: ACK 0, the plan cleared, the upload's next item ERROR."""
    service = MissionService(missions={0: OLD})
    assert send(service, QGC, count(3)) == [request(QGC, 0)]
    send(service, QGC, QGC_PLAN[0])
    clear = MissionClearAll(target_system=1, target_component=1, mission_type=clear_type)
    out = send(service, clearer, clear)
    assert out == [
        text(QGC, "Mission upload cancelled by a clear"),
        ack(clearer, MissionResult.ACCEPTED, clear_type),
    ]
    assert service.current(0) == Mission()
    assert not service.uploading
    assert send(service, QGC, QGC_PLAN[1]) == [ack(QGC, MissionResult.ERROR)]
    assert service.current(0) == Mission()
    assert service.stats.cancelled == 1


def test_a_clear_of_another_plan_type_during_an_upload_is_done() -> None:
    service = MissionService(missions={0: OLD})
    send(service, QGC, count(3))
    clear = MissionClearAll(target_system=1, target_component=1, mission_type=2)
    assert send(service, MAVSDK, clear) == [ack(MAVSDK, 0, 2)]
    assert service.uploading


class FlakyDisk:
    """A storage port that fails while ``failing`` (the unit tests' disk)."""

    def __init__(self) -> None:
        self.failing: set[int] = set()
        self.stored: dict[int, Mission] = {}

    def __call__(self, mission_type: int, plan: Mission) -> None:
        if mission_type in self.failing:
            raise StorageError("No space left on device")
        self.stored[mission_type] = plan


def test_an_upload_is_stored_before_it_is_acknowledged() -> None:
    service = MissionService(missions={0: OLD})
    disk = FlakyDisk()
    service.persist = disk
    upload(service, QGC, QGC_PLAN)
    assert disk.stored[0] == service.current(0)
    assert len(disk.stored[0]) == 3


def test_an_upload_that_cannot_be_stored_is_refused_with_error_and_the_old_plan_kept() -> None:
    service = MissionService(missions={0: OLD})
    disk = FlakyDisk()
    service.persist = disk
    disk.failing = {0}
    send(service, QGC, count(3))
    send(service, QGC, QGC_PLAN[0])
    send(service, QGC, QGC_PLAN[1])
    out = send(service, QGC, QGC_PLAN[2])
    assert out == [
        ack(QGC, MissionResult.ERROR),
        Outgoing(
            message=Statustext(severity=3, text="Mission not stored: No space left on device"),
            to=QGC.link,
        ),
    ]
    assert service.current(0) == OLD
    assert service.take_committed() == []
    assert service.stats.storage_failed == 1
    # The uploader resends the last item (its ACK lost): the same refusal, not re-stored.
    assert acks(send(service, QGC, QGC_PLAN[2], now=0.05)) == [MissionResult.ERROR]
    disk.failing = set()
    finish_final_acks(service, QGC, MissionResult.ERROR, 0)
    upload(service, QGC, QGC_PLAN)
    assert disk.stored[0] == service.current(0) != OLD


def test_a_count_zero_or_a_clear_that_cannot_be_stored_keeps_the_plan() -> None:
    rally = Mission.from_items([MissionItem(command=5100, frame=6, x=47.0, y=8.0)])
    service = MissionService(missions={0: OLD, 2: rally})
    disk = FlakyDisk()
    service.persist = disk
    disk.failing = {0}
    assert acks(send(service, QGC, count(0))) == [MissionResult.ERROR]
    clear = MissionClearAll(target_system=1, target_component=1)
    assert acks(send(service, QGC, clear)) == [MissionResult.ERROR]
    assert service.current(0) == OLD
    assert service.take_committed() == []
    # All three: the mission fails first, so nothing is cleared.
    out = send(service, QGC, replace(clear, mission_type=255))
    assert out[0] == ack(QGC, MissionResult.ERROR, 255)
    assert service.current(2) == rally
    # Only the rally fails: mission and fence are cleared (and stored), the rally kept.
    disk.failing = {2}
    assert acks(send(service, QGC, replace(clear, mission_type=255))) == [MissionResult.ERROR]
    assert service.current(0) == Mission() and disk.stored[0] == Mission()
    assert service.current(2) == rally
    assert service.take_committed() == [0, 1]


def test_set_current_is_recorded_without_a_reply() -> None:
    service = MissionService(missions={0: OLD})
    message = MissionSetCurrent(target_system=1, target_component=1, seq=1)
    assert send(service, QGC, message) == []
    assert service.take_set_current() == [1]
    assert service.take_set_current() == []


def test_partial_list_is_unsupported() -> None:
    service = MissionService(missions={0: OLD})
    message = MissionWritePartialList(
        target_system=1, target_component=1, start_index=1, end_index=1, mission_type=1
    )
    assert send(service, QGC, message) == [ack(QGC, 3, 1)]
    assert service.current(0) == OLD


def test_guided_goto_mission_item_current_2() -> None:
    service = MissionService(missions={0: OLD})
    goto = item_float(0, -35.25, 149.125, current=2)
    assert send(service, QGC, goto) == [ack(QGC, 0)]
    assert service.take_guided_targets() == [
        MissionItem(command=16, frame=3, x=-35.25, y=149.125, z=5.0)
    ]
    assert service.take_guided_targets() == []
    assert service.current(0) == OLD
    assert service.take_committed() == []
    # Off the Earth: refused with a text, no target.
    assert send(service, QGC, item_float(0, 95.0, 149.125, current=2)) == [
        ack(QGC, MissionResult.INVALID_PARAM5_X),
        Outgoing(
            message=Statustext(severity=WARNING, text="Go to refused: latitude 95.0 out of range"),
            to=QGC.link,
        ),
    ]
    out = send(service, QGC, item_float(0, 45.0, 9.0, current=2, frame=2))
    assert out[0] == ack(QGC, 2) and len(out) == 2
    assert service.take_guided_targets() == []


def test_guided_goto_during_an_upload_leaves_the_upload_alone() -> None:
    service = MissionService()
    assert send(service, QGC, count(2)) == [request(QGC, 0)]
    assert send(service, QGC, item_float(0, 45.0, 9.0, current=2)) == [ack(QGC, 0)]
    assert send(service, QGC, QGC_PLAN[0]) == [request(QGC, 1)]
    assert send(service, QGC, QGC_PLAN[1]) == [ack(QGC, 0)]
    assert len(service.take_guided_targets()) == 1


def test_frames_for_another_system_are_ignored() -> None:
    service = MissionService(missions={0: OLD})
    messages: list[Message] = [
        count(0, system=2),
        MissionClearAll(target_system=2, target_component=1),
        MissionRequestList(target_system=2, target_component=0),
        MissionRequestInt(target_system=2, target_component=1, seq=0),
        replace(item_float(0, 45.0, 9.0, current=2), target_system=2),
        MissionSetCurrent(target_system=2, target_component=1, seq=1),
        MissionClearAll(target_system=1, target_component=2),
    ]
    for message in messages:
        assert send(service, QGC, message) == []
    assert service.current(0) == OLD
    assert service.take_set_current() == []
    assert service.take_guided_targets() == []
    assert service.stats.not_for_us == len(messages)
    assert (
        send(
            service,
            QGC,
            Heartbeat(
                type=6, autopilot=8, base_mode=0, custom_mode=0, system_status=4, mavlink_version=3
            ),
        )
        == []
    )


def test_the_last_item_repeated_after_the_final_ack_gets_error_and_no_second_commit() -> None:
    # ArduPilot, when the final ACK was lost and the uploader sends its last item again:
    # no upload is running, so MAV_MISSION_ERROR; what was committed stays.
    service = MissionService()
    upload(service, MAVSDK, QGC_PLAN)
    assert service.take_committed() == [0]
    assert send(service, MAVSDK, QGC_PLAN[2]) == [ack(MAVSDK, MissionResult.ERROR)]
    assert len(service.current(0)) == 3
    assert service.take_committed() == []
    assert service.stats.uploads == 1


def test_the_uploaders_cancel_ends_the_upload() -> None:
    service = MissionService(missions={0: OLD})
    assert send(service, MAVSDK, count(3)) == [request(MAVSDK, 0)]
    cancel = MissionAck(target_system=1, target_component=1, type=15)
    assert send(service, MAVSDK, cancel) == []
    assert service.next_deadline() is None
    assert service.current(0) == OLD
    assert send(service, QGC, count(0)) == [ack(QGC, 0)]


# ---------------------------------------------------------------------------------------
# Arbitrary message sequences


@dataclass(frozen=True, slots=True)
class Send:
    peer: Peer
    message: Message


@dataclass(frozen=True, slots=True)
class Wait:
    dt_s: float  # negative: jump to next_deadline()


PEERS = st.sampled_from([QGC, MAVSDK])
TYPES = st.integers(0, 2)
SEQS = st.integers(0, 21)

_items = st.builds(
    lambda seq, t, frame, lat, command, p1, legacy, current: (
        item_float(seq, lat / 1e7, 8.5, current=current, frame=frame, command=command)
        if legacy
        else item_int(
            seq,
            lat,
            85000000,
            frame=frame,
            command=command,
            mission_type=t,
            current=current,
            param1=p1,
        )
    ),
    SEQS,
    TYPES,
    st.sampled_from([0, 2, 3, 5, 6, 7, 10, 11]),
    st.sampled_from([473977418, 0, 950000000, -337000000]),
    st.sampled_from([16, 178, 177, 5001]),
    st.sampled_from([0.0, 1.0, 2.0, -1.0]),
    st.booleans(),
    st.sampled_from([0, 0, 0, 1, 2, 3]),
)
_messages = st.one_of(
    st.builds(lambda n, t: count(n, t), st.integers(0, 20), TYPES),
    _items,
    _items,
    _items,
    st.builds(lambda s, t: request_int(s, t), SEQS, TYPES),
    st.builds(lambda s: MissionRequest(target_system=1, target_component=1, seq=s), SEQS),
    st.builds(
        lambda t: MissionRequestList(target_system=1, target_component=1, mission_type=t), TYPES
    ),
    st.builds(
        lambda t: MissionClearAll(target_system=1, target_component=1, mission_type=t), TYPES
    ),
    st.builds(
        lambda r, t: MissionAck(target_system=1, target_component=1, type=r, mission_type=t),
        st.sampled_from([0, 15]),
        TYPES,
    ),
    st.builds(lambda s: MissionSetCurrent(target_system=1, target_component=1, seq=s), SEQS),
    st.builds(
        lambda t: MissionWritePartialList(
            target_system=1, target_component=1, start_index=0, end_index=1, mission_type=t
        ),
        TYPES,
    ),
)
_actions = st.one_of(
    st.builds(Send, PEERS, _messages),
    st.builds(Wait, st.sampled_from([-1.0, -1.0, 0.3, 2.5])),
)


@st.composite
def _upload_script(draw: st.DrawFn) -> list[Send | Wait]:
    """A whole upload in order, mostly valid, so that interleavings reach commits."""
    peer = draw(PEERS)
    t = draw(TYPES)
    n = draw(st.integers(1, 4))
    script: list[Send | Wait] = [Send(peer, count(n, t))]
    for seq in range(n):
        frame = draw(st.sampled_from([3, 3, 6, 0, 2, 7]))
        lat_e7 = draw(st.sampled_from([473977418 + seq, 473980000 - seq, 950000000]))
        script.append(Send(peer, item_int(seq, lat_e7, 85000000, frame=frame, mission_type=t)))
    return script


def _flatten(chunks: list[list[Send | Wait]]) -> list[Send | Wait]:
    return [action for chunk in chunks for action in chunk]


_sequences = st.lists(
    st.one_of(_actions.map(lambda action: [action]), _upload_script()), max_size=30
).map(_flatten)

_TYPED = (
    MissionCount,
    MissionRequestInt,
    MissionRequest,
    MissionRequestList,
    MissionClearAll,
    MissionWritePartialList,
)


@pytest.mark.slow
@settings(max_examples=300, deadline=None)
@given(_sequences)
def test_arbitrary_sequences_never_raise_and_commit_only_whole_uploads(
    actions: list[Send | Wait],
) -> None:
    service = MissionService(missions={0: OLD})
    codec = Codec(1, 1)
    links = {QGC.link: QGC, MAVSDK.link: MAVSDK}
    last_count: dict[Peer, tuple[int, int]] = {}
    sent: dict[Peer, dict[int, list[MissionItem]]] = {QGC: {}, MAVSDK: {}}
    now = 0.0
    for action in actions:
        before = {t: service.current(t) for t in range(3)}
        if isinstance(action, Wait):
            deadline = service.next_deadline()
            if action.dt_s < 0 and deadline is not None:
                now = max(now, deadline)
            else:
                now += abs(action.dt_s)
            out = timer(service, now)
        else:
            message = action.message
            if isinstance(message, MissionCount):
                last_count[action.peer] = (message.mission_type, message.count)
                sent[action.peer] = {}
            elif isinstance(message, MissionItemIntMsg | MissionItemMsg) and message.frame != 7:
                sent[action.peer].setdefault(message.seq, []).append(item_from_wire(message))
            running = service._upload
            uploader = running.peer if running is not None else None
            out = send(service, action.peer, message, now)
            if isinstance(message, MissionItemIntMsg | MissionItemMsg) and (
                uploader is not None
                and (uploader.link, uploader.system, uploader.component)
                == (action.peer.link, action.peer.system, action.peer.component)
            ):
                # The uploader's own items are never answered with 13 (MAVSDK aborts on it).
                assert MissionResult.INVALID_SEQUENCE not in acks(out)
            if isinstance(message, _TYPED):
                # Every reply to a typed request echoes its plan type.
                for o in out:
                    if isinstance(o.message, MissionAck | MissionCount | MissionItemIntMsg):
                        assert o.message.mission_type == message.mission_type
        for o in out:
            codec.encode(o.message)  # everything sent fits the wire
            assert o.to in links
        for t in range(3):
            after = service.current(t)
            assert Mission.from_items(after.items) == after
            if after == before[t]:
                continue
            committers = [
                links[o.to]
                for o in out
                if isinstance(o.message, MissionAck)
                and o.message.type == 0
                and o.message.mission_type in (t, 255)
                and o.to is not None
            ]
            assert committers, "a plan changed without ACK 0"
            if after == Mission():
                continue
            peer = committers[0]
            assert last_count[peer] == (t, len(after))
            for seq, item in enumerate(after.items):
                assert item in sent[peer][seq]
            event("a non-empty plan committed")
        assert set(service.take_committed()) <= {0, 1, 2}


# ---------------------------------------------------------------------------------------
# Fence and rally as ArduPilot Rover 4.7's SITL takes them and sends them back


def download_all(
    service: MissionService, peer: Peer, mission_type: int, legacy: bool
) -> list[MissionItemMsg | MissionItemIntMsg]:
    """Every item of a plan, by MISSION_REQUEST (``legacy``) or MISSION_REQUEST_INT."""
    listing = MissionRequestList(target_system=1, target_component=1, mission_type=mission_type)
    listed = send(service, peer, listing)
    assert isinstance(listed[0].message, MissionCount)
    got: list[MissionItemMsg | MissionItemIntMsg] = []
    kind = MissionRequest if legacy else MissionRequestInt
    for seq in range(listed[0].message.count):
        asked = kind(target_system=1, target_component=1, seq=seq, mission_type=mission_type)
        out = send(service, peer, asked)
        items = [o.message for o in out if not isinstance(o.message, Statustext)]
        assert len(items) == 1 and isinstance(items[0], MissionItemMsg | MissionItemIntMsg)
        got.append(items[0])
    return got


@pytest.mark.parametrize("legacy", [False, True], ids=["MISSION_REQUEST_INT", "MISSION_REQUEST"])
def test_fence_items_come_back_in_frame_0_without_altitude_or_autocontinue(legacy: bool) -> None:
    service = MissionService()
    fence = [replace(item, z=12.0) for item in FENCE]  # frame 5 (GLOBAL_INT) as uploaded
    upload(service, QGC, fence, mission_type=1)
    got = download_all(service, QGC, 1, legacy)
    assert [type(m) for m in got] == [MissionItemMsg if legacy else MissionItemIntMsg] * 3
    assert [(m.frame, m.autocontinue, m.z, m.mission_type) for m in got] == [(0, 0, 0.0, 1)] * 3
    if legacy:
        assert (got[0].x, got[0].y) == pytest.approx((47.397, 8.545))
    else:
        assert (got[0].x, got[0].y) == (473970000, 85450000)


@pytest.mark.parametrize("legacy", [False, True], ids=["MISSION_REQUEST_INT", "MISSION_REQUEST"])
def test_rally_points_keep_their_altitude_frame_with_autocontinue_0(legacy: bool) -> None:
    service = MissionService()
    rally = [
        item_int(0, 473975000, 85460000, frame=6, command=5100, mission_type=2),
        item_int(1, 473976000, 85461000, frame=0, command=5100, mission_type=2),
        item_int(2, 473977000, 85462000, frame=11, command=5100, mission_type=2),
    ]
    upload(service, QGC, rally, mission_type=2)
    got = download_all(service, QGC, 2, legacy)
    assert [(m.frame, m.autocontinue, m.z) for m in got] == [
        (3, 0, 10.0),
        (0, 0, 10.0),
        (10, 0, 10.0),
    ]


@pytest.mark.parametrize(
    ("mission_type", "item", "code"),
    [
        (1, item_int(0, 473970000, 85450000, command=16, mission_type=1), 3),  # not a fence item
        (1, item_int(0, 1, 2, frame=2, command=5001, mission_type=1, param1=3.0), 2),
        (2, item_int(0, 473970000, 85450000, command=16, mission_type=2), 3),  # not a rally point
        (2, item_int(0, 1, 2, frame=2, command=5100, mission_type=2), 2),
        (2, item_int(0, 473970000, 85450000, command=5100, mission_type=2, z=1e9), 12),
    ],
    ids=["fence command", "fence frame", "rally command", "rally frame", "rally altitude"],
)
def test_fence_and_rally_items_are_checked_as_they_come(
    mission_type: int, item: MissionItemIntMsg, code: int
) -> None:
    # ArduPilot refuses such an item at once, with these codes, before the rest is sent.
    service = MissionService()
    assert send(service, QGC, count(3, mission_type)) == [request(QGC, 0, mission_type)]
    out = send(service, QGC, item)
    assert out[0] == ack(QGC, code, mission_type)
    assert not service.uploading
    assert service.current(mission_type) == Mission()


def test_every_fault_of_a_fence_geometry_is_error_as_ardupilot() -> None:
    frame = LocalFrame(GeoPoint(lat_deg=47.397, lon_deg=8.545, alt_m=0.0))

    def check(plan: Mission) -> None:
        Fence.from_mission(plan, frame)

    service = MissionService(validators={1: check})
    assert send(service, QGC, count(2, 1)) == [request(QGC, 0, 1)]
    send(service, QGC, replace(FENCE[0], param1=2.0))
    out = send(service, QGC, replace(FENCE[1], param1=2.0))
    assert out[0] == ack(QGC, MissionResult.ERROR, 1)


def test_the_legacy_request_warning_comes_once_then_again_after_an_upload() -> None:
    # ArduPilot Rover 4.7's SITL: once, until an upload of that plan type (either form).
    service = MissionService(missions={0: OLD})

    def warnings_of_a_download() -> list[str]:
        got = send(service, QGC, MissionRequestList(target_system=1, target_component=1))
        for seq in range(2):
            got += send(service, QGC, MissionRequest(target_system=1, target_component=1, seq=seq))
        return [o.message.text for o in got if isinstance(o.message, Statustext)]

    assert warnings_of_a_download() == [REQUEST_WARNING]
    assert warnings_of_a_download() == []
    upload(service, MAVSDK, QGC_PLAN[:2])
    assert warnings_of_a_download() == [REQUEST_WARNING]


def test_a_plan_being_uploaded_cannot_be_downloaded_meanwhile() -> None:
    # ArduPilot: DENIED for the list and for every item while it receives that plan.
    service = MissionService(missions={0: OLD})
    send(service, QGC, count(3))
    listed = MissionRequestList(target_system=1, target_component=1)
    assert send(service, MAVSDK, listed) == [ack(MAVSDK, MissionResult.DENIED)]
    assert send(service, MAVSDK, request_int(0)) == [ack(MAVSDK, MissionResult.DENIED)]
    # Another plan type is read as usual.
    fence_list = MissionRequestList(target_system=1, target_component=1, mission_type=1)
    assert send(service, MAVSDK, fence_list) == [count_to(MAVSDK, 0, 1)]
