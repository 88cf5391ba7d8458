"""The ground-station mission client against the real MissionService, in simulated time.

Both ends speak through real codecs: every message one side sends is encoded with its
Codec and parsed by the other side's, as h11's ConnectionPair. A loss is a message not
delivered, and time is only ever jumped to the next deadline of either side.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from autopilot.mission import Mission, MissionError, MissionItem, home_item
from mavlink_bridge.clients.mission_client import (
    MAX_TRIES,
    MAX_TRIES_ANSWERED,
    STATUSTEXT_GRACE_S,
    TIMEOUT_S,
    MissionDownloader,
    MissionUploader,
    Progress,
    result_name,
)
from mavlink_bridge.services.mission_service import (
    RETRY_MIN_S,
    MissionService,
    as_ardupilot_sends,
    item_to_wire,
)
from mavlink_bridge.services.service import Service
from mavlink_bridge.wire.codec import Codec
from mavlink_bridge.wire.messages import (
    Heartbeat,
    Message,
    MissionAck,
    MissionCount,
    MissionRequest,
    MissionRequestInt,
    MissionRequestList,
    Statustext,
)
from mavlink_bridge.wire.messages import MissionItemInt as MissionItemIntMsg

GCS = "gcs"
VEHICLE = "vehicle"

Transfer = MissionUploader | MissionDownloader


@dataclass(frozen=True, slots=True)
class Sent:
    """One message on the wire: who sent it, when, and what."""

    by: str
    now: float
    message: Message


@dataclass
class Pair:
    """A client and a vehicle (or nobody: ``vehicle`` None) joined by two codecs."""

    client: Transfer
    vehicle: MissionService | None
    gcs_codec: Codec = field(default_factory=lambda: Codec(255, 190))
    vehicle_codec: Codec = field(default_factory=lambda: Codec(1, 1))
    transcript: list[Sent] = field(default_factory=list)
    now: float = 0.0

    def exchange(self, drop: Callable[[Sent], bool] = lambda sent: False) -> None:
        """Deliver everything both sides have to send, until both are quiet."""
        while True:
            moved = False
            for out in self.client.messages_to_send(self.now):
                moved = True
                sent = Sent(GCS, self.now, out.message)
                self.transcript.append(sent)
                data = self.gcs_codec.encode(out.message)
                if self.vehicle is None or drop(sent):
                    continue
                for frame in self.vehicle_codec.parse(data):
                    self.vehicle.receive(frame, GCS, self.now)
            if self.vehicle is not None:
                for out in self.vehicle.messages_to_send(self.now):
                    moved = True
                    sent = Sent(VEHICLE, self.now, out.message)
                    self.transcript.append(sent)
                    data = self.vehicle_codec.encode(out.message)
                    if drop(sent):
                        continue
                    for frame in self.gcs_codec.parse(data):
                        self.client.receive(frame, VEHICLE, self.now)
            if not moved:
                return

    def run(self, drop: Callable[[Sent], bool] = lambda sent: False, limit: int = 100) -> None:
        """Exchange, then jump to the earliest deadline, until the client is done."""
        self.exchange(drop)
        for _ in range(limit):
            if self.client.done:
                return
            deadlines = [self.client.next_deadline()]
            if self.vehicle is not None:
                deadlines.append(self.vehicle.next_deadline())
            due = [d for d in deadlines if d is not None]
            assert due, "nobody has a deadline but the client is not done"
            self.now = max(self.now, min(due))
            self.client.on_timer(self.now)
            if self.vehicle is not None:
                self.vehicle.on_timer(self.now)
            self.exchange(drop)
        raise AssertionError("the transfer did not end")

    def sent(self, by: str, kind: type[Message]) -> list[Sent]:
        return [s for s in self.transcript if s.by == by and isinstance(s.message, kind)]

    def seqs(self, by: str, kind: type[Message]) -> list[tuple[int | None, float]]:
        """(seq, time) of every ``kind`` sent by ``by``."""
        return [(seq_of(s), s.now) for s in self.sent(by, kind)]


def seq_of(sent: Sent) -> int | None:
    seq = getattr(sent.message, "seq", None)
    return seq if isinstance(seq, int) else None


def waypoint(i: int) -> MissionItem:
    # x/y exact in degE7 and z exact in float32, so a round trip compares equal.
    return MissionItem(
        command=16,
        frame=3,
        param1=float(i % 3),
        param2=0.5,
        x=(473977418 + 1000 * i) / 1e7,
        y=(85455938 - 700 * i) / 1e7,
        z=10.0 + 0.25 * i,
    )


def sent_back(mission: Mission, mission_type: int = 0) -> Mission:
    """``mission`` as the vehicle sends it back, in ArduPilot's frames."""
    return Mission(tuple(as_ardupilot_sends(item, mission_type) for item in mission.items))


def mission_of(n: int) -> Mission:
    """Home plus n-1 items: waypoints, a speed change in frame 2 and a jump."""
    items = [home_item(473977418 / 1e7, 85455938 / 1e7, 488.0)]
    for i in range(1, n):
        if i == 7:
            items.append(MissionItem(command=178, frame=2, param1=1.0, param2=2.5, param3=-1.0))
        elif i == n - 1 and n > 3:
            items.append(MissionItem(command=177, frame=2, param1=2.0, param2=1.0))
        else:
            items.append(waypoint(i))
    return Mission.from_items(items)


FENCE = Mission.from_items(
    [
        MissionItem(command=5001, frame=5, param1=3.0, x=47.397, y=8.545),
        MissionItem(command=5001, frame=5, param1=3.0, x=47.399, y=8.545),
        MissionItem(command=5001, frame=5, param1=3.0, x=47.399, y=8.548),
    ]
)


def upload(mission: Mission, mission_type: int = 0) -> MissionUploader:
    return MissionUploader(mission, mission_type, 1, 1, 0.0)


def vehicle_says(client: Transfer, message: Message, now: float = 0.0, src: int = 1) -> None:
    """``message`` from system ``src`` component 1, through a codec."""
    for frame in Codec(src, 1).parse(Codec(src, 1).encode(message)):
        client.receive(frame, VEHICLE, now)


HEARTBEAT = Heartbeat(
    type=10, autopilot=3, base_mode=1, custom_mode=0, system_status=4, mavlink_version=3
)


def test_is_a_service() -> None:
    uploader: Service = upload(mission_of(3))
    downloader: Service = MissionDownloader(0, 1, 1, 0.0)
    assert uploader.next_deadline() == TIMEOUT_S
    assert downloader.next_deadline() == TIMEOUT_S


def test_result_names_are_pymavlinks() -> None:
    for code, entry in mav.enums["MAV_MISSION_RESULT"].items():
        if code <= 15:
            assert result_name(code) == entry.name.removeprefix("MAV_MISSION_")
    assert result_name(42) == "result 42"


# ---------------------------------------------------------------------------------------
# Golden runs


def test_golden_upload_of_three_items() -> None:
    mission = mission_of(3)
    pair = Pair(upload(mission), MissionService())
    pair.run()
    wire = [(s.by, type(s.message).__name__, seq_of(s)) for s in pair.transcript]
    assert wire == [
        (GCS, "MissionCount", None),
        (VEHICLE, "MissionRequest", 0),
        (GCS, "MissionItemInt", 0),
        (VEHICLE, "MissionRequest", 1),
        (GCS, "MissionItemInt", 1),
        (VEHICLE, "MissionRequest", 2),
        (GCS, "MissionItemInt", 2),
        (VEHICLE, "MissionAck", None),
    ]
    assert pair.transcript[0].message == MissionCount(
        target_system=1, target_component=1, count=3, mission_type=0
    )
    assert pair.transcript[2].message == item_to_wire(
        mission.items[0], seq=0, mission_type=0, current=False, target_system=1, target_component=1
    )
    assert all(s.now == 0.0 for s in pair.transcript)
    client = pair.client
    assert (client.done, client.error, client.result) == (True, None, mission)
    assert client.progress == Progress(items=3, total=3)
    assert client.next_deadline() is None
    assert client.messages_to_send(0.0) == []


def test_upload_then_download_of_fifty_items_is_equal() -> None:
    mission = mission_of(50)
    assert len(mission) == 50
    vehicle = MissionService()
    up = Pair(upload(mission), vehicle)
    up.run()
    assert up.client.error is None
    assert vehicle.current(0) == mission
    assert vehicle.take_committed() == [0]

    downloader = MissionDownloader(0, 1, 1, 0.0)
    assert downloader.progress == Progress(items=0, total=None)
    down = Pair(downloader, vehicle)
    down.run()
    assert (downloader.done, downloader.error) == (True, None)
    assert downloader.result == sent_back(mission)
    assert downloader.progress == Progress(items=50, total=50)
    assert down.seqs(GCS, MissionRequestInt) == [(seq, 0.0) for seq in range(50)]
    assert [s.message for s in down.transcript[-1:]] == [
        MissionAck(target_system=1, target_component=1, type=0, mission_type=0)
    ]
    assert down.now == 0.0  # no timeout was needed


def test_download_gives_the_vehicles_home_as_item_0() -> None:
    home = home_item(-33.75, 151.25, 20.0)
    vehicle = MissionService(home=lambda: home)
    pair = Pair(MissionDownloader(0, 1, 1, 0.0), vehicle)
    pair.run()
    assert pair.client.result == Mission((home,))


def test_download_of_an_empty_plan() -> None:
    pair = Pair(MissionDownloader(2, 1, 1, 0.0), MissionService())
    pair.run()
    assert pair.client.result == Mission()
    assert [type(s.message) for s in pair.transcript] == [
        MissionRequestList,
        MissionCount,
        MissionAck,
    ]


def test_upload_of_a_fence_leaves_the_mission_alone() -> None:
    old = mission_of(3)
    vehicle = MissionService(missions={0: old})
    pair = Pair(upload(FENCE, 1), vehicle)
    pair.run()
    assert pair.client.error is None
    assert vehicle.current(1) == FENCE
    assert vehicle.current(0) == old
    assert {getattr(s.message, "mission_type", None) for s in pair.transcript} == {1}
    down = Pair(MissionDownloader(1, 1, 1, 0.0), vehicle)
    down.run()
    assert down.client.result == sent_back(FENCE, 1)


def test_upload_of_an_empty_mission_clears() -> None:
    vehicle = MissionService(missions={0: mission_of(3)})
    pair = Pair(upload(Mission()), vehicle)
    pair.run()
    assert pair.client.result == Mission()
    assert vehicle.current(0) == Mission()


# ---------------------------------------------------------------------------------------
# Losses


def _first(kind: type[Message], seq: int | None = None) -> Callable[[Sent], bool]:
    """A drop rule that loses only the first message of ``kind`` (with ``seq``)."""
    lost: list[Sent] = []

    def drop(sent: Sent) -> bool:
        if lost or not isinstance(sent.message, kind):
            return False
        if seq is not None and seq_of(sent) != seq:
            return False
        lost.append(sent)
        return True

    return drop


def test_lost_item_request_is_recovered_by_the_vehicle_retry() -> None:
    mission = mission_of(10)
    vehicle = MissionService()
    pair = Pair(upload(mission), vehicle)
    pair.run(drop=_first(MissionRequest, seq=4))
    assert pair.client.error is None
    assert vehicle.current(0) == mission
    requests = pair.seqs(VEHICLE, MissionRequest)
    assert requests[4] == (4, 0.0)
    # The vehicle asked again (a zero round trip: at the floor), before our 1.5 s.
    assert requests[5] == (4, RETRY_MIN_S)
    assert len(pair.sent(GCS, MissionCount)) == 1


def test_a_lost_final_ack_is_settled_by_reading_the_plan_back() -> None:
    # The vehicle sends its final ACK once, as ArduPilot, and answers the last item sent
    # again with ERROR: the uploader reads the plan back and finds it there.
    mission = mission_of(4)
    vehicle = MissionService()
    pair = Pair(upload(mission), vehicle)
    pair.run(drop=_first(MissionAck))
    assert pair.client.error is None
    assert pair.client.result == mission
    assert [s.now for s in pair.sent(VEHICLE, MissionAck)] == [0.0, TIMEOUT_S]
    assert [t for seq, t in pair.seqs(GCS, MissionItemIntMsg) if seq == 3] == [0.0, TIMEOUT_S]
    assert len(pair.sent(GCS, MissionRequestList)) == 1
    assert vehicle.stats.uploads == 1  # the repeat was not stored twice


def asked_then_error(items: int, seqs: tuple[int, ...]) -> MissionUploader:
    """An upload of ``items`` items whose vehicle asked for ``seqs`` in turn, then
    answered ERROR (MAV_MISSION_ERROR)."""
    client = upload(mission_of(items))
    client.messages_to_send(0.0)
    for seq in seqs:
        vehicle_says(
            client,
            MissionRequestInt(target_system=255, target_component=190, seq=seq, mission_type=0),
        )
    vehicle_says(client, MissionAck(target_system=255, target_component=190, type=1))
    return client


def test_an_error_after_the_last_item_asked_twice_reads_the_plan_back() -> None:
    # A link that duplicates the vehicle's request for the last item has it sent twice;
    # the ACCEPTED for the first copy lost, the ERROR that answers the second is not a
    # refusal: the plan is read back.
    client = asked_then_error(1, (0, 0))
    assert client.error is None and not client.done
    asked = [o.message for o in client.messages_to_send(0.0)]
    assert [type(m) for m in asked] == [MissionItemIntMsg, MissionItemIntMsg, MissionRequestList]


def test_an_error_after_a_late_copy_of_an_earlier_request_reads_the_plan_back() -> None:
    # The link delays a copy of the request for item 0 past the one for the last item:
    # item 0 goes again after the upload ended, the ACCEPTED for the last item lost, and
    # the ERROR that answers the late item 0 is not a refusal: the plan is read back.
    client = asked_then_error(2, (0, 1, 0))
    assert client.error is None and not client.done
    asked = [o.message for o in client.messages_to_send(0.0)]
    assert [type(m) for m in asked] == [MissionItemIntMsg] * 3 + [MissionRequestList]


def test_an_error_before_the_last_item_is_still_a_refusal() -> None:
    # The control: an ERROR while items are still to send is the vehicle's refusal.
    client = asked_then_error(2, (0, 0))
    assert [type(o.message) for o in client.messages_to_send(0.0)] == [MissionItemIntMsg] * 2
    client.on_timer(STATUSTEXT_GRACE_S)
    assert client.error == "vehicle refused the upload: ERROR"


def test_a_download_takes_an_error_before_the_count_for_a_stale_upload_answer() -> None:
    # Repeats of an upload's last item were on their way when the upload ended (its
    # ACCEPTED, or the first ERROR starting a read-back): the ERRORs that answer them
    # reach the download that follows, and are not a refusal of it.
    vehicle = MissionService(missions={0: mission_of(3)})
    stale = MissionAck(target_system=255, target_component=190, type=mav.MAV_MISSION_ERROR)
    down = MissionDownloader(0, 1, 1, 0.0)
    for frame in Codec(255, 190).parse(Codec(1, 1).encode(stale)):
        down.receive(frame, "link", 0.0)
    down.on_timer(STATUSTEXT_GRACE_S)
    assert down.error is None and down.ignored == 1
    pair = Pair(down, vehicle)
    pair.run()
    assert down.error is None
    assert down.result is not None and len(down.result) == 3


def test_one_error_after_the_count_asks_for_the_item_again() -> None:
    # Reordered, a stale ERROR can come after the COUNT: the item is asked for again at
    # once, and the download goes on when the item comes.
    client = MissionDownloader(0, 1, 1, 0.0)
    client.messages_to_send(0.0)
    vehicle_says(client, MissionCount(target_system=255, target_component=190, count=1))
    client.messages_to_send(0.0)
    vehicle_says(client, MissionAck(target_system=255, target_component=190, type=1))
    again = [o.message for o in client.messages_to_send(0.0)]
    assert len(again) == 1 and isinstance(again[0], MissionRequestInt) and again[0].seq == 0
    assert not client.done
    item = item_to_wire(
        mission_of(1).items[0], seq=0, mission_type=0, current=False,
        target_system=255, target_component=190,
    )  # fmt: skip
    vehicle_says(client, item)
    assert client.error is None and client.result is not None and len(client.result) == 1


def test_a_lost_final_refusal_is_not_taken_for_success() -> None:
    # The vehicle refused the list (INVALID_PARAM5_X) and that ACK was lost: the
    # plan read back is the old one, so the upload fails and says so.
    def too_far(plan: Mission) -> None:
        raise MissionError("too far from home", 2, "x")

    vehicle = MissionService(validators={0: too_far})
    pair = Pair(upload(mission_of(4)), vehicle)
    pair.run(drop=_first(MissionAck))
    assert pair.client.result is None
    assert pair.client.error == "final ACK lost, and the vehicle does not hold the plan sent"


def test_lost_count_is_sent_again_after_the_timeout() -> None:
    pair = Pair(upload(mission_of(3)), MissionService())
    pair.run(drop=_first(MissionCount))
    assert pair.client.error is None
    assert [s.now for s in pair.sent(GCS, MissionCount)] == [0.0, TIMEOUT_S]


def test_lost_download_item_is_sent_again_by_the_vehicle_before_we_ask() -> None:
    mission = mission_of(6)
    vehicle = MissionService(missions={0: mission})
    pair = Pair(MissionDownloader(0, 1, 1, 0.0), vehicle)
    pair.run(drop=_first(MissionItemIntMsg, seq=2))
    assert pair.client.result == sent_back(mission)
    requests = pair.seqs(GCS, MissionRequestInt)
    assert requests[:4] == [(0, 0.0), (1, 0.0), (2, 0.0), (3, RETRY_MIN_S)]


def test_lost_download_item_is_re_requested() -> None:
    mission = mission_of(6)
    vehicle = MissionService(missions={0: mission})
    pair = Pair(MissionDownloader(0, 1, 1, 0.0), vehicle)

    def drop(sent: Sent) -> bool:  # item 2 and the vehicle's repeats of it
        return seq_of(sent) == 2 and isinstance(sent.message, MissionItemIntMsg)

    pair.run(drop=lambda sent: drop(sent) and sent.now < TIMEOUT_S)
    assert pair.client.result == sent_back(mission)
    requests = pair.seqs(GCS, MissionRequestInt)
    assert requests[:4] == [(0, 0.0), (1, 0.0), (2, 0.0), (2, TIMEOUT_S)]


def test_lost_request_list_is_sent_again() -> None:
    vehicle = MissionService(missions={0: mission_of(3)})
    pair = Pair(MissionDownloader(0, 1, 1, 0.0), vehicle)
    # The COUNT and the vehicle's repeats of it (1 s later) are lost.
    pair.run(drop=lambda sent: isinstance(sent.message, MissionCount) and sent.now < TIMEOUT_S)
    assert pair.client.result == mission_of(3)
    assert [s.now for s in pair.sent(GCS, MissionRequestList)] == [0.0, TIMEOUT_S]


# ---------------------------------------------------------------------------------------
# Refusals and silence


def test_second_uploader_is_denied() -> None:
    vehicle = MissionService()
    # Someone else (255/191) is uploading: its COUNT arrives, our requests to it are lost.
    other = Codec(255, 191)
    count = MissionCount(target_system=1, target_component=1, count=5, mission_type=0)
    for frame in Codec(1, 1).parse(other.encode(count)):
        vehicle.receive(frame, "other", 0.0)
    assert vehicle.uploading
    vehicle.messages_to_send(0.0)

    pair = Pair(upload(mission_of(3)), vehicle)
    pair.exchange()
    client = pair.client
    assert not client.done  # waits a moment for a STATUSTEXT saying why
    assert client.next_deadline() == STATUSTEXT_GRACE_S
    pair.run()
    assert client.done
    assert client.error == "vehicle refused the upload: DENIED"
    assert client.result is None
    assert pair.now == STATUSTEXT_GRACE_S
    assert vehicle.stats.denied == 1


def test_refusal_carries_the_vehicles_statustext() -> None:
    # Built without validation: the vehicle, not the client, refuses frame 7.
    bad = Mission((mission_of(2).items[0], replace(waypoint(1), frame=7)))
    vehicle = MissionService()
    pair = Pair(upload(bad), vehicle)
    pair.run()
    assert pair.client.error == (
        "vehicle refused the upload: UNSUPPORTED_FRAME (Mission item 1: unsupported frame 7)"
    )
    assert pair.now == 0.0  # the text came right after the ACK: no waiting
    assert vehicle.current(0) == Mission()


def test_statustext_just_before_the_ack_counts_and_an_old_one_does_not() -> None:
    refused = MissionAck(target_system=255, target_component=190, type=4, mission_type=0)
    warning = Statustext(severity=4, text="Mission store full")
    early = upload(mission_of(3))
    vehicle_says(early, warning, now=1.0)
    vehicle_says(early, refused, now=1.0 + STATUSTEXT_GRACE_S)
    assert early.error == "vehicle refused the upload: NO_SPACE (Mission store full)"

    late = upload(mission_of(3))
    vehicle_says(late, warning, now=1.0)
    vehicle_says(late, Statustext(severity=6, text="info, not a reason"), now=2.0)
    vehicle_says(late, refused, now=2.0)
    assert not late.done
    late.on_timer(2.0 + STATUSTEXT_GRACE_S)
    assert late.error == "vehicle refused the upload: NO_SPACE"


def test_silent_vehicle_fails_the_upload_after_bounded_tries() -> None:
    pair = Pair(upload(mission_of(3)), None)
    pair.run()
    counts = [s.now for s in pair.sent(GCS, MissionCount)]
    assert counts == [pytest.approx(i * TIMEOUT_S) for i in range(MAX_TRIES)]
    assert pair.now == pytest.approx(MAX_TRIES * TIMEOUT_S)
    assert pair.client.error == f"no reply to MISSION_COUNT after {MAX_TRIES} tries"
    # The vehicle is told, in case it was only our direction that worked.
    assert pair.transcript[-1].message == MissionAck(
        target_system=1, target_component=1, type=15, mission_type=0
    )
    assert pair.client.next_deadline() is None


def test_vehicle_going_silent_mid_upload_fails_it() -> None:
    vehicle = MissionService()
    pair = Pair(upload(mission_of(5)), vehicle)

    asked_for_2: list[Sent] = []

    def after_two(sent: Sent) -> bool:
        # Everything from the vehicle once it has asked for item 2: its cancel, and its
        # repeats and probes (which ask for item 1 too).
        if sent.by != VEHICLE:
            return False
        seq = seq_of(sent)
        if seq is not None and seq >= 2:
            asked_for_2.append(sent)
        return bool(asked_for_2)

    pair.run(drop=after_two, limit=1000)
    # The vehicle had answered: the longer budget, for a lossy link, applies.
    assert pair.client.error == f"no reply after item 1 after {MAX_TRIES_ANSWERED} tries"
    assert pair.client.progress == Progress(items=2, total=5)
    items = [t for seq, t in pair.seqs(GCS, MissionItemIntMsg) if seq == 1]
    assert items == [pytest.approx(i * TIMEOUT_S) for i in range(MAX_TRIES_ANSWERED)]
    assert pair.now == pytest.approx(MAX_TRIES_ANSWERED * TIMEOUT_S)
    assert pair.transcript[-1].message == MissionAck(
        target_system=1, target_component=1, type=15, mission_type=0
    )


def _lose(kind: type[Message], seq: int, times: int) -> Callable[[Sent], bool]:
    """A drop rule that loses the first ``times`` messages of ``kind`` with ``seq``."""
    lost: list[Sent] = []

    def drop(sent: Sent) -> bool:
        if len(lost) >= times or not isinstance(sent.message, kind) or seq_of(sent) != seq:
            return False
        lost.append(sent)
        return True

    return drop


def test_download_survives_a_burst_of_losses_once_the_vehicle_answered() -> None:
    # Regression: with five sends per item, a 500-item download through 20 % loss each
    # way failed almost every time (bench.lossy_link). Ten losses in a row of one item
    # are now recovered; the first message keeps the short budget.
    mission = mission_of(6)
    pair = Pair(MissionDownloader(0, 1, 1, 0.0), MissionService(missions={0: mission}))
    burst = 10

    def drop(sent: Sent) -> bool:  # item 3, the vehicle's own repeats of it included
        lost = isinstance(sent.message, MissionItemIntMsg) and seq_of(sent) == 3
        return lost and sent.now < burst * TIMEOUT_S

    pair.run(drop=drop, limit=200)
    assert pair.client.error is None
    assert pair.client.result == sent_back(mission)
    assert len([s for s in pair.seqs(GCS, MissionRequestInt) if s[0] == 3]) == burst + 1


def test_download_fails_when_the_longer_budget_is_spent() -> None:
    mission = mission_of(6)
    pair = Pair(MissionDownloader(0, 1, 1, 0.0), MissionService(missions={0: mission}))
    pair.run(
        drop=lambda sent: isinstance(sent.message, MissionItemIntMsg) and seq_of(sent) == 3,
        limit=1000,
    )
    assert pair.client.error == f"no item 3 of 6 after {MAX_TRIES_ANSWERED} tries"
    assert pair.client.result is None


def test_upload_survives_a_burst_of_losses_once_the_vehicle_answered() -> None:
    # Item 2 is lost eight times and the vehicle's repeated requests (for it, the one
    # after it and its probes below it) too, so only our own resends (every 0.3 s,
    # inside the vehicle's patience) can recover it.
    mission = mission_of(6)
    vehicle = MissionService()
    pair = Pair(MissionUploader(mission, 0, 1, 1, 0.0, timeout_s=0.3), vehicle)
    lose_item = _lose(MissionItemIntMsg, seq=2, times=MAX_TRIES + 3)
    requests: list[Sent] = []
    delivered: list[Sent] = []

    def drop(sent: Sent) -> bool:
        seq = seq_of(sent)
        if isinstance(sent.message, MissionRequestInt) and seq is not None and seq <= 3:
            if seq >= 2 or requests:
                requests.append(sent)
            return len(requests) > 1 and not delivered
        if isinstance(sent.message, MissionItemIntMsg) and seq_of(sent) == 2:
            if lose_item(sent):
                return True
            delivered.append(sent)
        return False

    pair.run(drop=drop, limit=200)
    assert pair.client.error is None
    assert vehicle.current(0) == mission
    sends_of_2 = [s for s in pair.seqs(GCS, MissionItemIntMsg) if s[0] == 2]
    assert len(sends_of_2) == MAX_TRIES + 4


def test_silent_vehicle_fails_the_download_after_bounded_tries() -> None:
    pair = Pair(MissionDownloader(0, 1, 1, 0.0), None)
    pair.run()
    assert len(pair.sent(GCS, MissionRequestList)) == MAX_TRIES
    assert pair.client.error == f"no reply to MISSION_REQUEST_LIST after {MAX_TRIES} tries"
    assert pair.now == pytest.approx(MAX_TRIES * TIMEOUT_S)
    assert pair.client.result is None


def test_download_refused_with_an_error_ack() -> None:
    client = MissionDownloader(0, 1, 1, 0.0)
    vehicle_says(client, MissionCount(target_system=255, target_component=190, count=3))
    vehicle_says(client, MissionAck(target_system=255, target_component=190, type=1))
    assert not client.done  # one ERROR may be stale: the item is asked for again
    vehicle_says(client, MissionAck(target_system=255, target_component=190, type=1))
    client.on_timer(STATUSTEXT_GRACE_S)
    assert client.error == "vehicle refused the download: ERROR"


def test_download_of_a_list_that_cannot_be_stored_is_refused_with_invalid() -> None:
    client = MissionDownloader(0, 1, 1, 0.0)
    vehicle_says(client, MissionCount(target_system=255, target_component=190, count=1))
    bad = item_to_wire(
        waypoint(1), seq=0, mission_type=0, current=False, target_system=255, target_component=190
    )
    vehicle_says(client, replace(bad, x=950000000))
    out = [o.message for o in client.messages_to_send(0.0)]
    assert out[-1] == MissionAck(target_system=1, target_component=1, type=5, mission_type=0)
    assert client.error == (
        "vehicle sent a list that cannot be stored: item 0: latitude 95.0 out of range"
    )


def test_download_of_an_unreadable_item_is_refused_with_unsupported_frame() -> None:
    client = MissionDownloader(0, 1, 1, 0.0)
    vehicle_says(client, MissionCount(target_system=255, target_component=190, count=2))
    bad = item_to_wire(
        waypoint(1), seq=0, mission_type=0, current=False, target_system=255, target_component=190
    )
    vehicle_says(client, replace(bad, frame=7))
    out = [o.message for o in client.messages_to_send(0.0)]
    assert out[-1] == MissionAck(target_system=1, target_component=1, type=2, mission_type=0)
    assert client.error is not None and "unsupported frame 7" in client.error


def test_early_accepted_ack_is_a_failure() -> None:
    client = upload(mission_of(3))
    vehicle_says(client, MissionRequestInt(target_system=255, target_component=190, seq=0))
    vehicle_says(client, MissionAck(target_system=255, target_component=190, type=0))
    assert client.error == "vehicle acknowledged after requesting 1 of 3 items"
    assert client.result is None


# ---------------------------------------------------------------------------------------
# Malformed or foreign replies


def test_malformed_and_foreign_replies_to_an_upload_are_ignored() -> None:
    client = upload(mission_of(3))
    client.messages_to_send(0.0)
    to_us = {"target_system": 255, "target_component": 190}
    junk: list[tuple[Message, int]] = [
        (MissionRequestInt(**to_us, seq=0), 2),  # another vehicle
        (MissionRequestInt(target_system=255, target_component=191, seq=0), 1),  # another GCS
        (MissionRequestInt(**to_us, seq=0, mission_type=1), 1),  # another plan
        (MissionRequestInt(**to_us, seq=3), 1),  # past the end
        (MissionRequest(**to_us, seq=65535), 1),
        (MissionCount(**to_us, count=3), 1),  # a download's message
        (MissionAck(**to_us, type=14, mission_type=2), 1),
        (
            Heartbeat(
                type=10, autopilot=3, base_mode=1, custom_mode=0, system_status=4, mavlink_version=3
            ),
            1,
        ),
    ]
    for message, src in junk:
        vehicle_says(client, message, src=src)
    assert client.messages_to_send(0.0) == []
    assert not client.done
    assert client.ignored == len(junk) - 1  # the heartbeat is not a reply at all
    # A legacy MISSION_REQUEST is answered, with MISSION_ITEM_INT.
    vehicle_says(client, MissionRequest(**to_us, seq=0))
    (out,) = client.messages_to_send(0.0)
    assert isinstance(out.message, MissionItemIntMsg) and out.message.seq == 0
    # And the transfer still completes against the real vehicle.
    pair = Pair(upload(mission_of(3)), MissionService())
    pair.run()
    assert pair.client.result == mission_of(3)


def test_malformed_and_foreign_replies_to_a_download_are_ignored() -> None:
    mission = mission_of(3)
    client = MissionDownloader(0, 1, 1, 0.0)
    client.messages_to_send(0.0)
    to_us = {"target_system": 255, "target_component": 190}
    vehicle_says(client, MissionCount(**to_us, count=3))
    assert [o.message for o in client.messages_to_send(0.0)] == [
        MissionRequestInt(target_system=1, target_component=1, seq=0, mission_type=0)
    ]

    def item(seq: int) -> MissionItemIntMsg:
        return item_to_wire(mission.items[seq], seq=seq, mission_type=0, current=False, **to_us)

    junk: list[tuple[Message, int]] = [
        (item(1), 1),  # out of order
        (item(0), 3),  # another vehicle
        (replace(item(0), target_component=191), 1),  # another GCS's
        (replace(item(0), mission_type=1), 1),  # another plan
        (MissionCount(**to_us, count=4), 1),  # a different count
        (MissionAck(**to_us, type=0), 1),  # no ACCEPTED belongs in a download
    ]
    for message, src in junk:
        vehicle_says(client, message, src=src)
    assert client.messages_to_send(0.0) == []
    assert client.ignored == len(junk)
    vehicle_says(client, MissionCount(**to_us, count=3))  # the same count again: harmless
    for seq in range(3):
        vehicle_says(client, item(seq))
    assert client.result == mission
    assert client.messages_to_send(0.0)[-1].message == MissionAck(
        target_system=1, target_component=1, type=0, mission_type=0
    )
    # Once done, nothing more is heard or sent.
    vehicle_says(client, item(0))
    assert client.messages_to_send(0.0) == []
    client.on_timer(100.0)
    assert client.messages_to_send(100.0) == []


def test_replies_go_on_the_link_the_vehicle_was_heard_on() -> None:
    client = MissionUploader(mission_of(2), 0, 1, 1, 0.0, link="udp:first")
    assert [o.to for o in client.messages_to_send(0.0)] == ["udp:first"]
    request = MissionRequestInt(target_system=255, target_component=190, seq=0)
    for frame in Codec(1, 1).parse(Codec(1, 1).encode(request)):
        client.receive(frame, "udp:second", 0.0)
    assert [o.to for o in client.messages_to_send(0.0)] == ["udp:second"]
    client.on_timer(TIMEOUT_S)
    assert [o.to for o in client.messages_to_send(TIMEOUT_S)] == ["udp:second"]
    assert [o.to for o in MissionDownloader(0, 1, 1, 0.0).messages_to_send(0.0)] == [None]


def test_target_component_zero_takes_any_component_of_the_system() -> None:
    client = MissionUploader(Mission(), 0, 1, 0, 0.0)
    for frame in Codec(1, 1).parse(
        Codec(1, 7).encode(MissionAck(target_system=255, target_component=190, type=0))
    ):
        client.receive(frame, VEHICLE, 0.0)
    assert client.result == Mission()


@pytest.mark.parametrize(
    "make",
    [
        lambda: MissionUploader(Mission(), 0, 1, 1, 0.0, timeout_s=0.0),
        lambda: MissionUploader(Mission(), 0, 1, 1, 0.0, timeout_s=math.nan),
        lambda: MissionUploader(Mission(), 0, 1, 1, 0.0, max_tries=0),
        lambda: MissionUploader(Mission(), 0, 1, 1, 0.0, system_id=0),
        lambda: MissionUploader(Mission(), 3, 1, 1, 0.0),
        lambda: MissionDownloader(5, 1, 1, 0.0),
        lambda: MissionDownloader(0, 0, 1, 0.0),
        lambda: MissionDownloader(0, 1, 256, 0.0),
    ],
)
def test_bad_construction_is_refused(make: Callable[[], object]) -> None:
    with pytest.raises(ValueError):
        make()
