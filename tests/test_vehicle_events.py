"""The one path from the protocol services to the vehicle: the parameter and mission
services emit typed events, the node applies each as it happens, in order; and the
order replies leave in, which a command's effects depend on.
"""

from __future__ import annotations

from dataclasses import replace

import pytest
from conftest import ORIGIN, frame
from samples import gps_fix, level_imu

from autopilot.geodesy import LocalFrame
from autopilot.mavlink_enums import MavMissionType
from autopilot.mission import MavCmd, MavFrame, Mission, MissionItem
from autopilot.modes import ModeNumber
from autopilot.parameters import default_store
from autopilot.tracker import LookAheadTracker
from autopilot.vehicle import Vehicle
from autopilot.vehicle_model import DifferentialDrive
from mavlink_bridge.node.startup import identity_for
from mavlink_bridge.node.vehicle_node import VehicleNode
from mavlink_bridge.services.command_service import MavCommand
from mavlink_bridge.services.mission_service import MissionService, item_from_wire, item_to_wire
from mavlink_bridge.services.param_service import ParamService
from mavlink_bridge.services.vehicle_events import (
    EventLog,
    GuidedTarget,
    ParamsChanged,
    PlanCommitted,
    SetCurrent,
    VehicleEvent,
)
from mavlink_bridge.wire.messages import (
    AutopilotVersion,
    CommandAck,
    CommandLong,
    Heartbeat,
    Message,
    MissionAck,
    MissionClearAll,
    MissionCount,
    MissionCurrent,
    MissionSetCurrent,
    ParamSet,
)

LINK = "gcs"
FRAME = LocalFrame(ORIGIN)
#: A lookahead no default has, so that taking it shows.
LOOKAHEAD_M = 3.75


def node_at(now: float = 0.0) -> VehicleNode:
    """A vehicle at the origin, its estimator initialised by one cycle at ``now``."""
    vehicle = Vehicle(DifferentialDrive(), ORIGIN, default_store())
    node = VehicleNode(vehicle, now, identity=identity_for(1, None, git_hash="0123abcd"))
    node.control_step(now, [level_imu(now), gps_fix(FRAME, now)], None)
    node.messages_to_send(now)
    return node


def waypoints(count: int) -> Mission:
    """Home and ``count`` waypoints 10 m apart going north."""
    items = [
        MissionItem(
            command=MavCmd.NAV_WAYPOINT, frame=MavFrame.GLOBAL, x=ORIGIN.lat_deg, y=ORIGIN.lon_deg
        )
    ]
    for i in range(1, count + 1):
        items.append(
            MissionItem(
                command=MavCmd.NAV_WAYPOINT,
                frame=MavFrame.GLOBAL_RELATIVE_ALT,
                x=ORIGIN.lat_deg + i * 9e-5,
                y=ORIGIN.lon_deg,
            )
        )
    return Mission.from_items(items)


def square_fence() -> Mission:
    """An inclusion polygon of four vertices about 100 m around the origin."""
    corners = [(1, 1), (1, -1), (-1, -1), (-1, 1)]
    return Mission.from_items(
        [
            MissionItem(
                command=MavCmd.NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                frame=MavFrame.GLOBAL,
                param1=4.0,
                x=ORIGIN.lat_deg + dn * 1e-3,
                y=ORIGIN.lon_deg + de * 1e-3,
            )
            for dn, de in corners
        ]
    )


def upload_frames(plan: Mission, mission_type: int) -> list[Message]:
    """What an uploader sends, each item before it is asked for (the service takes them)."""
    sent: list[Message] = [
        MissionCount(
            target_system=1, target_component=1, count=len(plan), mission_type=mission_type
        )
    ]
    for seq, item in enumerate(plan.items):
        sent.append(
            item_to_wire(
                item,
                seq=seq,
                mission_type=mission_type,
                current=False,
                target_system=1,
                target_component=1,
            )
        )
    return sent


def deliver(node: VehicleNode, sent: list[Message], now: float) -> list[Message]:
    """Hand ``sent`` to the node frame by frame; what it says then."""
    for message in sent:
        node.receive(frame(message), LINK, now)
    return [o.message for o in node.messages_to_send(now)]


def accepted(replies: list[Message], mission_type: int) -> bool:
    return any(
        isinstance(m, MissionAck) and m.type == 0 and m.mission_type == mission_type
        for m in replies
    )


# -- the services emit typed events --------------------------------------------------


def test_a_committed_plan_is_emitted_with_its_type_as_the_enum_and_its_plan() -> None:
    log = EventLog()
    service = MissionService(emit=log)
    for mission_type, plan in ((1, square_fence()), (0, waypoints(2))):
        for message in upload_frames(plan, mission_type):
            service.receive(frame(message), LINK, 1.0)
    events = log.take(PlanCommitted)
    assert events == [
        PlanCommitted(mission_type=MavMissionType.FENCE, plan=service.current(1)),
        PlanCommitted(mission_type=MavMissionType.MISSION, plan=service.current(0)),
    ]
    assert [len(e.plan) for e in events] == [4, 3]
    assert [type(e.mission_type) for e in events] == [MavMissionType, MavMissionType]
    # Given a sink, the service keeps nothing for its own readers.
    assert service.take_committed() == []


def test_go_to_and_set_current_are_emitted_in_the_order_they_came() -> None:
    heard: list[tuple[VehicleEvent, float]] = []
    service = MissionService(emit=lambda event, now: heard.append((event, now)))
    goto = item_to_wire(
        MissionItem(command=MavCmd.NAV_WAYPOINT, frame=MavFrame.GLOBAL, x=40.9, y=-76.9),
        seq=0,
        mission_type=0,
        current=False,
        target_system=1,
        target_component=1,
    )
    goto = replace(goto, current=2)  # "go to location"
    sent: list[Message] = [
        MissionSetCurrent(target_system=1, target_component=1, seq=3),
        goto,
        MissionSetCurrent(target_system=1, target_component=1, seq=1),
    ]
    for now, message in enumerate(sent):
        service.receive(frame(message), LINK, float(now))
    item = item_from_wire(goto)
    assert heard == [
        (SetCurrent(seq=3), 0.0),
        (GuidedTarget(item=item), 1.0),
        (SetCurrent(seq=1), 2.0),
    ]
    assert (item.x, item.y) == (40.9, -76.9)
    assert service.take_set_current() == [] and service.take_guided_targets() == []


def test_a_parameter_change_is_emitted_once_stored_and_a_set_to_the_same_value_is_not() -> None:
    log = EventLog()
    store = default_store()
    service = ParamService(store, emit=log)

    def set_lookahead(value: float) -> None:
        message = ParamSet(
            target_system=1,
            target_component=1,
            param_id="TRK_LOOKAHEAD",
            param_value=value,
            param_type=9,
        )
        service.receive(frame(message), LINK, 2.0)

    set_lookahead(LOOKAHEAD_M)
    set_lookahead(LOOKAHEAD_M)
    assert log.take(ParamsChanged) == [ParamsChanged(names=("TRK_LOOKAHEAD",))]
    assert store["TRK_LOOKAHEAD"] == LOOKAHEAD_M
    assert service.take_changed() is False  # kept nowhere: the sink had it


# -- the node applies them as they happen --------------------------------------------


def lookahead_m(node: VehicleNode) -> float:
    """The lookahead of the tracker the vehicle's next step uses."""
    tracker = node.vehicle.tracker
    assert isinstance(tracker, LookAheadTracker)
    return tracker.config.lookahead_m


def test_a_parameter_change_is_applied_before_the_next_step() -> None:
    node = node_at()
    assert lookahead_m(node) != LOOKAHEAD_M
    message = ParamSet(
        target_system=1,
        target_component=1,
        param_id="TRK_LOOKAHEAD",
        param_value=LOOKAHEAD_M,
        param_type=9,
    )
    node.receive(frame(message), LINK, 1.0)
    # No control_step yet: the tracker the next one uses already has the new value.
    assert lookahead_m(node) == LOOKAHEAD_M


def test_a_committed_mission_and_fence_are_the_vehicles_at_once() -> None:
    node = node_at()
    assert node.vehicle.fence is None
    replies = deliver(node, upload_frames(square_fence(), 1), 1.0)
    assert accepted(replies, 1)
    fence = node.vehicle.fence
    assert fence is not None
    assert fence.breach(0.0, 0.0) is None and fence.breach(500.0, 0.0) is not None
    assert node.vehicle.mission == Mission()
    replies = deliver(node, upload_frames(waypoints(3), 0), 1.5)
    assert accepted(replies, 0)
    assert node.vehicle.mission == waypoints(3)
    assert node.vehicle.fence is fence  # the mission's commit left the fence alone


def test_events_are_applied_in_the_order_they_happened() -> None:
    node = node_at()
    sent: list[Message] = [
        *upload_frames(waypoints(4), 0),
        MissionSetCurrent(target_system=1, target_component=1, seq=4),
        MissionSetCurrent(target_system=1, target_component=1, seq=2),
    ]
    deliver(node, sent, 1.0)
    # The mission before either seq (else both would be past its end), 4 before 2.
    assert node.vehicle.mission_current_seq == 2
    # Applied directly, the same rule: the last plan committed is the one in use.
    node.apply(PlanCommitted(mission_type=MavMissionType.MISSION, plan=waypoints(1)), 2.0)
    node.apply(SetCurrent(seq=1), 2.0)
    node.apply(PlanCommitted(mission_type=MavMissionType.MISSION, plan=waypoints(5)), 2.0)
    node.apply(SetCurrent(seq=5), 2.0)
    assert node.vehicle.mission == waypoints(5)
    assert node.vehicle.mission_current_seq == 5


def test_a_go_to_item_is_the_vehicles_guided_target_at_once() -> None:
    node = node_at()
    goto = item_to_wire(
        MissionItem(
            command=MavCmd.NAV_WAYPOINT,
            frame=MavFrame.GLOBAL_RELATIVE_ALT,
            x=ORIGIN.lat_deg + 9e-5,
            y=ORIGIN.lon_deg,
        ),
        seq=0,
        mission_type=0,
        current=False,
        target_system=1,
        target_component=1,
    )
    replies = deliver(node, [replace(goto, current=2)], 1.0)
    assert accepted(replies, 0)
    assert node.vehicle.mode == ModeNumber.GUIDED
    target = node.vehicle.guided_target_ne_m
    assert target is not None
    assert target[0] == pytest.approx(10.0, abs=0.1) and target[1] == pytest.approx(0.0, abs=0.01)


def test_one_clear_of_every_plan_clears_the_vehicles_mission_and_fence() -> None:
    node = node_at()
    deliver(node, [*upload_frames(square_fence(), 1), *upload_frames(waypoints(2), 0)], 1.0)
    assert node.vehicle.fence is not None and len(node.vehicle.mission) == 3
    clear = MissionClearAll(target_system=1, target_component=1, mission_type=MavMissionType.ALL)
    replies = deliver(node, [clear], 2.0)
    assert accepted(replies, MavMissionType.ALL)
    assert node.vehicle.fence is None
    assert node.vehicle.mission == Mission()


def test_a_rally_plan_is_stored_and_served_but_changes_nothing_in_the_vehicle() -> None:
    node = node_at()
    rally = Mission.from_items(
        [
            MissionItem(
                command=MavCmd.NAV_RALLY_POINT,
                frame=MavFrame.GLOBAL_RELATIVE_ALT,
                x=ORIGIN.lat_deg,
                y=ORIGIN.lon_deg,
                z=10.0,
            )
        ]
    )
    replies = deliver(node, upload_frames(rally, 2), 1.0)
    assert accepted(replies, 2)
    assert node.plan(MavMissionType.RALLY) == rally
    assert (node.vehicle.mission, node.vehicle.fence) == (Mission(), None)


# -- replies leave in an order the commands' effects rely on ----------------------------


def command(cmd: int, *params: float) -> CommandLong:
    padded = [*params, *([0.0] * (7 - len(params)))]
    return CommandLong(
        target_system=1,
        target_component=1,
        command=cmd,
        confirmation=0,
        param1=padded[0],
        param2=padded[1],
        param3=padded[2],
        param4=padded[3],
        param5=padded[4],
        param6=padded[5],
        param7=padded[6],
    )


def kinds(replies: list[Message]) -> list[type[Message]]:
    return [type(m) for m in replies]


@pytest.mark.parametrize(
    "request_",
    [
        command(MavCommand.REQUEST_MESSAGE, AutopilotVersion.MSG_ID),
        command(MavCommand.REQUEST_AUTOPILOT_CAPABILITIES, 1.0),
    ],
    ids=["REQUEST_MESSAGE", "REQUEST_AUTOPILOT_CAPABILITIES"],
)
def test_a_requested_message_leaves_after_the_ack_of_its_request(request_: CommandLong) -> None:
    node = node_at()
    replies = deliver(node, [request_], 0.5)
    assert [k for k in kinds(replies) if k in (CommandAck, AutopilotVersion)] == [
        CommandAck,
        AutopilotVersion,
    ]
    ack = next(m for m in replies if isinstance(m, CommandAck))
    assert (ack.command, ack.result) == (request_.command, 0)


def test_the_mission_current_and_heartbeat_a_command_causes_leave_after_its_ack() -> None:
    node = node_at()
    deliver(node, upload_frames(waypoints(3), 0), 0.1)
    replies = deliver(node, [command(MavCommand.DO_SET_MISSION_CURRENT, 2.0)], 0.2)
    order = [k for k in kinds(replies) if k in (CommandAck, MissionCurrent)]
    assert order == [CommandAck, MissionCurrent]
    assert node.vehicle.mission_current_seq == 2
    # It names the item set, as ArduPilot's does, not the one of the cycle before.
    assert [m.seq for m in replies if isinstance(m, MissionCurrent)] == [2]
    replies = deliver(node, [command(MavCommand.DO_SET_MODE, 1.0, float(ModeNumber.HOLD))], 0.3)
    ack_at = kinds(replies).index(CommandAck)
    beats = [(i, m) for i, m in enumerate(replies) if isinstance(m, Heartbeat)]
    assert beats and all(i > ack_at for i, _ in beats)
    assert beats[0][1].custom_mode == ModeNumber.HOLD
