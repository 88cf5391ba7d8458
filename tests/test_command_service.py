"""The command service: golden message sequences on real frames, no clock.

Every frame is built the way a ground station's would be: encoded by a
``Codec(sender)`` and parsed by the vehicle's ``Codec(1, 1)``, so floats arrive rounded
to float32 and NaN survives the wire. The vehicle is a small recording fake
:class:`FakeTarget` (this is a unit test of one piece); time is only the ``now`` the test
passes. pymavlink is used only as the independent reference for enum values.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest
from conftest import wire_frame
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mav

from mavlink_bridge.services.command_service import (
    DUPLICATE_WINDOW_S,
    CommandService,
    MavCommand,
    MavResult,
    Outcome,
    PositionTarget,
)
from mavlink_bridge.services.service import Outgoing, Service
from mavlink_bridge.wire.messages import (
    CommandAck,
    CommandInt,
    CommandLong,
    HomePosition,
    Message,
    SetAttitudeTarget,
    SetMode,
    SetPositionTargetGlobalInt,
    SetPositionTargetLocalNed,
    Statustext,
)

NAN = math.nan
CRITICAL = 2
INFO = 6

ACCEPTED = MavResult.ACCEPTED
DENIED = MavResult.DENIED
UNSUPPORTED = MavResult.UNSUPPORTED
FAILED = MavResult.FAILED


@dataclass(frozen=True, slots=True)
class Peer:
    link: str
    system: int
    component: int


QGC = Peer("udp:qgc", 255, 190)
MAVSDK = Peer("udp:mavsdk", 245, 190)
MAVPROXY = Peer("tcp:mavproxy", 255, 230)


def f32(value: float) -> float:
    return float(np.float32(value))


# A position request answered by the (fake) telemetry service.
HOME = HomePosition(
    latitude=473977418,
    longitude=85455938,
    altitude=488000,
    x=0.0,
    y=0.0,
    z=0.0,
    q=(1.0, 0.0, 0.0, 0.0),
    approach_x=0.0,
    approach_y=0.0,
    approach_z=0.0,
)


@dataclass
class FakeTarget:
    """Records every call; answers ACCEPTED unless told otherwise in ``outcomes``.

    ``request_message`` plays the telemetry service: it queues the requested message in
    ``telemetry`` (to be sent after the command service's output, as the runner does)
    for the ids in ``known_messages`` and answers UNSUPPORTED for the rest.
    """

    calls: list[tuple[Any, ...]] = field(default_factory=list)
    outcomes: dict[str, Outcome] = field(default_factory=dict)
    known_messages: dict[int, Message] = field(default_factory=lambda: {148: HOME, 242: HOME})
    telemetry: list[Outgoing] = field(default_factory=list)

    def _answer(self, name: str, *args: Any) -> Outcome:
        self.calls.append((name, *args))
        return self.outcomes.get(name, Outcome(result=0))

    def arm(self, force: bool, now: float) -> Outcome:
        return self._answer("arm", force)

    def disarm(self, force: bool, now: float) -> Outcome:
        return self._answer("disarm", force)

    def set_mode(self, custom_mode: int, now: float) -> Outcome:
        return self._answer("set_mode", custom_mode)

    def mission_start(self, first_seq: int, last_seq: int, now: float) -> Outcome:
        return self._answer("mission_start", first_seq, last_seq)

    def return_to_launch(self, now: float) -> Outcome:
        return self._answer("return_to_launch")

    def reposition(
        self, lat_deg: float, lon_deg: float, speed_mps: float | None, now: float
    ) -> Outcome:
        return self._answer("reposition", lat_deg, lon_deg, speed_mps)

    def position_target(self, target: PositionTarget, now: float) -> None:
        self.calls.append(("position_target", target))

    def change_speed(self, speed_mps: float, now: float) -> Outcome:
        return self._answer("change_speed", speed_mps)

    def set_home(
        self, lat_deg: float | None, lon_deg: float | None, alt_m: float | None, now: float
    ) -> Outcome:
        return self._answer("set_home", lat_deg, lon_deg, alt_m)

    def set_mission_current(self, seq: int, now: float) -> Outcome:
        return self._answer("set_mission_current", seq)

    def request_message(self, message_id: int, link: str, now: float) -> int:
        self.calls.append(("request_message", message_id, link))
        message = self.known_messages.get(message_id)
        if message is None:
            return 3
        self.telemetry.append(Outgoing(message=message, to=link))
        return 0

    def set_message_interval(
        self, message_id: int, interval_us: float, link: str, now: float
    ) -> int:
        self.calls.append(("set_message_interval", message_id, interval_us, link))
        return 0 if message_id in self.known_messages or message_id == 245 else 3

    def preflight_storage(self, param_action: int, mission_action: int, now: float) -> Outcome:
        return self._answer("preflight_storage", param_action, mission_action)

    def reboot(self, autopilot_action: int, now: float) -> Outcome:
        return self._answer("reboot", autopilot_action)


def make(**kwargs: Any) -> tuple[CommandService, FakeTarget]:
    target = FakeTarget()
    return CommandService(target, **kwargs), target


def send(
    service: CommandService,
    target: FakeTarget,
    message: Message,
    peer: Peer = QGC,
    now: float = 0.0,
) -> list[Outgoing]:
    """Deliver one frame; return what goes out: the command service's output, then the
    telemetry the target queued (the runner drains the services in that order)."""
    service.receive(wire_frame(message, peer.system, peer.component), peer.link, now)
    out = service.messages_to_send(now) + target.telemetry
    target.telemetry = []
    return out


def long(
    command: int,
    *params: float,
    confirmation: int = 0,
    system: int = 1,
    component: int = 1,
) -> CommandLong:
    p = list(params) + [0.0] * (7 - len(params))
    return CommandLong(
        target_system=system,
        target_component=component,
        command=command,
        confirmation=confirmation,
        param1=p[0],
        param2=p[1],
        param3=p[2],
        param4=p[3],
        param5=p[4],
        param6=p[5],
        param7=p[6],
    )


def command_int(
    command: int,
    *params: float,
    frame: int = 0,
    x: int = 0,
    y: int = 0,
    z: float = 0.0,
    system: int = 1,
    component: int = 1,
) -> CommandInt:
    p = list(params) + [0.0] * (4 - len(params))
    return CommandInt(
        target_system=system,
        target_component=component,
        frame=frame,
        command=command,
        current=0,
        autocontinue=0,
        param1=p[0],
        param2=p[1],
        param3=p[2],
        param4=p[3],
        x=x,
        y=y,
        z=z,
    )


def ack(command: int, result: int, peer: Peer = QGC) -> Outgoing:
    message = CommandAck(
        command=command,
        result=result,
        target_system=peer.system,
        target_component=peer.component,
    )
    return Outgoing(message=message, to=peer.link)


def text(severity: int, line: str, peer: Peer = QGC) -> Outgoing:
    return Outgoing(message=Statustext(severity=severity, text=line), to=peer.link)


def acks(out: list[Outgoing]) -> list[int]:
    return [o.message.result for o in out if isinstance(o.message, CommandAck)]


def result_of(service: CommandService, target: FakeTarget, message: Message) -> int:
    out = send(service, target, message)
    assert len(acks(out)) == 1
    return acks(out)[0]


# ---------------------------------------------------------------------------------------
# The shape, and the numbers


def test_is_a_service_with_nothing_to_time() -> None:
    service: Service = make()[0]
    assert service.next_deadline() is None
    service.on_timer(10.0)
    assert service.messages_to_send(10.0) == []


def test_result_and_command_numbers_are_pymavlinks() -> None:
    for result in MavResult:
        assert result == getattr(mav, f"MAV_RESULT_{result.name}")
    for command in MavCommand:
        assert command == getattr(mav, f"MAV_CMD_{command.name}")


def test_bad_ids_and_window_are_refused() -> None:
    with pytest.raises(ValueError):
        CommandService(FakeTarget(), 0)
    with pytest.raises(ValueError):
        CommandService(FakeTarget(), duplicate_window_s=NAN)


# ---------------------------------------------------------------------------------------
# ACK addressing and one ACK per packet


@pytest.mark.parametrize("peer", [QGC, MAVSDK, MAVPROXY])
def test_ack_is_addressed_to_the_sender_on_its_link_only(peer: Peer) -> None:
    service, target = make()
    out = send(service, target, long(400, 1.0), peer)
    assert out == [ack(400, ACCEPTED, peer)]
    assert target.calls == [("arm", False)]


def test_command_int_ack_is_addressed_to_the_sender_too() -> None:
    service, target = make()
    assert send(service, target, command_int(20), MAVSDK) == [ack(20, ACCEPTED, MAVSDK)]
    assert target.calls == [("return_to_launch",)]


def test_broadcast_command_is_answered_by_us() -> None:
    service, target = make()
    out = send(service, target, long(400, 1.0, system=0, component=0))
    assert out == [ack(400, ACCEPTED)]


def test_command_int_retransmissions_each_get_an_ack_and_run() -> None:
    """COMMAND_INT has no confirmation field: every packet runs and is answered."""
    service, target = make()
    for _ in range(3):
        assert send(service, target, command_int(300), MAVSDK) == [ack(300, ACCEPTED, MAVSDK)]
    assert target.calls == [("mission_start", 0, 0)] * 3


def test_ids_of_other_sysid_compid_are_respected() -> None:
    service, target = make(system_id=7, component_id=1)
    assert send(service, target, long(400, 1.0, system=1)) == []
    assert send(service, target, long(400, 1.0, system=7)) == [ack(400, ACCEPTED)]


@pytest.mark.parametrize(
    "message",
    [
        long(400, 1.0, system=2),
        long(400, 1.0, component=2),
        long(400, 1.0, system=2, component=0),
        command_int(20, system=3),
        command_int(20, component=190),
    ],
)
def test_commands_for_others_are_ignored_silently_and_counted(message: Message) -> None:
    service, target = make()
    assert send(service, target, message) == []
    assert target.calls == []
    assert service.stats.not_for_us == 1
    assert service.stats.acks == {}


# ---------------------------------------------------------------------------------------
# Retransmissions of COMMAND_LONG (confirmation > 0)


PREARM = Outcome(result=4, text="PreArm: GPS: no 3D fix", severity=CRITICAL)


def test_confirmation_repeat_is_re_acked_with_the_earlier_result_and_not_run() -> None:
    service, target = make()
    target.outcomes["arm"] = PREARM
    first = send(service, target, long(400, 1.0), now=0.0)
    assert first == [text(CRITICAL, "PreArm: GPS: no 3D fix"), ack(400, FAILED)]
    # The vehicle became armable meanwhile: a repeat must still not arm it.
    target.outcomes.clear()
    for confirmation, now in ((1, 1.2), (2, 2.4), (3, 3.6)):
        repeat = send(service, target, long(400, 1.0, confirmation=confirmation), now=now)
        assert repeat == [ack(400, FAILED)]  # one ACK each, no second text
    assert target.calls == [("arm", False)]
    assert service.stats.duplicates == 3
    assert service.stats.acks == {FAILED: 4}


def test_confirmation_zero_always_runs() -> None:
    service, target = make()
    send(service, target, long(400, 1.0), now=0.0)
    send(service, target, long(400, 1.0), now=0.1)
    assert target.calls == [("arm", False), ("arm", False)]
    assert service.stats.duplicates == 0


def test_repeat_after_the_window_runs_again() -> None:
    service, target = make()
    send(service, target, long(400, 1.0), now=0.0)
    send(service, target, long(400, 1.0, confirmation=1), now=DUPLICATE_WINDOW_S + 0.01)
    assert target.calls == [("arm", False), ("arm", False)]


def test_each_repeat_restarts_the_window() -> None:
    service, target = make()
    send(service, target, long(400, 1.0), now=0.0)
    send(service, target, long(400, 1.0, confirmation=1), now=0.8 * DUPLICATE_WINDOW_S)
    send(service, target, long(400, 1.0, confirmation=2), now=1.6 * DUPLICATE_WINDOW_S)
    assert target.calls == [("arm", False)]


@pytest.mark.parametrize(
    ("second", "peer"),
    [
        (long(400, 0.0, confirmation=1), QGC),  # disarm: other params
        (long(176, 1.0, 4.0, confirmation=1), QGC),  # another command
        (long(400, 1.0, confirmation=1), MAVPROXY),  # another sender (component)
        (long(400, 1.0, confirmation=1), MAVSDK),  # another sender (system)
    ],
)
def test_a_confirmation_that_is_not_a_repeat_runs(second: CommandLong, peer: Peer) -> None:
    service, target = make()
    send(service, target, long(400, 1.0), now=0.0)
    out = send(service, target, second, peer, now=0.5)
    assert len(acks(out)) == 1
    assert len(target.calls) == 2
    assert service.stats.duplicates == 0


def test_repeats_with_nan_params_are_recognised() -> None:
    """MAVSDK sends NaN for unset params; a retransmission repeats them."""
    service, target = make()
    send(service, target, long(400, 1.0, NAN, NAN, NAN, NAN, NAN, NAN), MAVSDK)
    send(service, target, long(400, 1.0, NAN, NAN, NAN, NAN, NAN, NAN, confirmation=1), MAVSDK)
    assert target.calls == [("arm", False)]


def test_repeated_request_message_runs_again_to_resend_the_message() -> None:
    service, target = make()
    assert send(service, target, long(512, 242.0)) == [
        ack(512, ACCEPTED),
        Outgoing(message=HOME, to=QGC.link),
    ]
    again = send(service, target, long(512, 242.0, confirmation=1), now=0.5)
    assert again == [ack(512, ACCEPTED), Outgoing(message=HOME, to=QGC.link)]
    assert service.stats.duplicates == 0


# ---------------------------------------------------------------------------------------
# ARM_DISARM


@pytest.mark.parametrize(
    ("p1", "p2", "call"),
    [
        (1.0, 0.0, ("arm", False)),
        (1.0, NAN, ("arm", False)),  # MAVSDK's arm()
        (1.0, 21196.0, ("arm", True)),
        (1.0, 2989.0, ("arm", True)),  # QGC Force Arm
        (1.0, 21195.0, ("arm", False)),
        (0.0, 0.0, ("disarm", False)),
        (0.0, NAN, ("disarm", False)),
        (0.0, 21196.0, ("disarm", True)),  # QGC Emergency Stop, MAVSDK kill
        (0.0, 2989.0, ("disarm", False)),  # 2989 forces arming only
    ],
)
def test_arm_disarm_and_force_values(p1: float, p2: float, call: tuple[Any, ...]) -> None:
    for message in (long(400, p1, p2), command_int(400, p1, p2)):
        service, target = make()
        assert send(service, target, message) == [ack(400, ACCEPTED)]
        assert target.calls == [call]


@pytest.mark.parametrize("p1", [NAN, 0.5, 2.0, -1.0, math.inf])
def test_arm_with_an_invalid_param1_is_denied(p1: float) -> None:
    service, target = make()
    assert send(service, target, long(400, p1, 21196.0)) == [ack(400, DENIED)]
    assert target.calls == []


def test_prearm_refusal_sends_its_text_at_critical_with_failed() -> None:
    service, target = make()
    target.outcomes["arm"] = PREARM
    out = send(service, target, long(400, 1.0), MAVSDK)
    assert out == [text(CRITICAL, "PreArm: GPS: no 3D fix", MAVSDK), ack(400, FAILED, MAVSDK)]


def test_a_long_text_is_chunked_on_the_senders_link() -> None:
    service, target = make()
    line = "PreArm: " + "x" * 70
    target.outcomes["arm"] = Outcome(result=4, text=line, severity=CRITICAL)
    out = send(service, target, long(400, 1.0))
    texts = [o.message for o in out if isinstance(o.message, Statustext)]
    assert "".join(t.text for t in texts) == line
    assert [t.chunk_seq for t in texts] == [0, 1]
    assert {t.id for t in texts} != {0}
    assert all(o.to == QGC.link for o in out)
    assert out[-1] == ack(400, FAILED)


def test_an_unknown_result_from_the_target_is_sent_as_failed() -> None:
    service, target = make()
    target.outcomes["arm"] = Outcome(result=77)
    assert send(service, target, long(400, 1.0)) == [ack(400, FAILED)]


# ---------------------------------------------------------------------------------------
# DO_SET_MODE and SET_MODE


@pytest.mark.parametrize("base_mode", [1.0, 129.0, 217.0])
def test_do_set_mode_with_the_custom_flag(base_mode: float) -> None:
    for message in (long(176, base_mode, 15.0), command_int(176, base_mode, 15.0)):
        service, target = make()
        assert send(service, target, message) == [ack(176, ACCEPTED)]
        assert target.calls == [("set_mode", 15)]


@pytest.mark.parametrize(
    ("p1", "p2"),
    [(0.0, 15.0), (128.0, 10.0), (NAN, 15.0), (1.5, 15.0), (1.0, NAN), (1.0, 15.5), (1.0, -1.0)],
)
def test_do_set_mode_without_the_flag_or_with_bad_params_is_denied(p1: float, p2: float) -> None:
    service, target = make()
    assert send(service, target, long(176, p1, p2)) == [ack(176, DENIED)]
    assert target.calls == []


def test_do_set_mode_refused_by_the_vehicle_is_failed_with_its_text() -> None:
    service, target = make()
    target.outcomes["set_mode"] = Outcome(result=4, text="Mode 99 is not supported", severity=4)
    out = send(service, target, long(176, 1.0, 99.0))
    assert out == [text(4, "Mode 99 is not supported"), ack(176, FAILED)]


def test_set_mode_message_switches_without_an_ack() -> None:
    service, target = make()
    out = send(service, target, SetMode(target_system=1, base_mode=1, custom_mode=10))
    assert out == []
    assert target.calls == [("set_mode", 10)]
    assert service.stats.set_modes == 1


def test_set_mode_message_sends_only_the_outcomes_text() -> None:
    service, target = make()
    target.outcomes["set_mode"] = Outcome(result=4, text="Mode change failed", severity=4)
    out = send(service, target, SetMode(target_system=1, base_mode=1, custom_mode=10))
    assert out == [text(4, "Mode change failed")]


def test_set_mode_message_without_the_custom_flag_is_dropped() -> None:
    service, target = make()
    assert send(service, target, SetMode(target_system=1, base_mode=128, custom_mode=10)) == []
    assert target.calls == []
    assert service.stats.refused_set_modes == 1


@pytest.mark.parametrize("system", [0, 2])
def test_set_mode_message_must_name_our_system(system: int) -> None:
    service, target = make()
    assert send(service, target, SetMode(target_system=system, base_mode=1, custom_mode=4)) == []
    assert target.calls == []
    assert service.stats.not_for_us == 1


# ---------------------------------------------------------------------------------------
# MISSION_START, RTL, DO_SET_MISSION_CURRENT


@pytest.mark.parametrize(
    ("p1", "p2", "call"),
    [(0.0, 0.0, (0, 0)), (NAN, NAN, (0, 0)), (3.0, 5.0, (3, 5))],
)
def test_mission_start(p1: float, p2: float, call: tuple[int, int]) -> None:
    for message in (long(300, p1, p2), command_int(300, p1, p2)):
        service, target = make()
        assert send(service, target, message) == [ack(300, ACCEPTED)]
        assert target.calls == [("mission_start", *call)]


@pytest.mark.parametrize(("p1", "p2"), [(-1.0, 0.0), (1.5, 0.0), (0.0, 70000.0), (math.inf, 0)])
def test_mission_start_with_bad_items_is_denied(p1: float, p2: float) -> None:
    service, target = make()
    assert result_of(service, target, long(300, p1, p2)) == DENIED
    assert target.calls == []


def test_return_to_launch_reports_the_targets_result() -> None:
    service, target = make()
    target.outcomes["return_to_launch"] = Outcome(result=1)
    assert send(service, target, long(20)) == [ack(20, MavResult.TEMPORARILY_REJECTED)]


@pytest.mark.parametrize(
    ("p1", "result"),
    [
        (3.0, ACCEPTED),
        (0.0, ACCEPTED),
        (-1.0, DENIED),
        (2.5, DENIED),
        (NAN, DENIED),
        (65536.0, DENIED),
    ],
)
def test_do_set_mission_current(p1: float, result: int) -> None:
    for message in (long(224, p1), command_int(224, p1)):
        service, target = make()
        assert result_of(service, target, message) == result
        assert target.calls == ([("set_mission_current", int(p1))] if result == ACCEPTED else [])


# ---------------------------------------------------------------------------------------
# DO_REPOSITION


LAT = 47.3977418
LON = 8.5455938
LAT_E7 = 473977418
LON_E7 = 85455938


def test_reposition_from_qgc_int_frame_0_deg_e7() -> None:
    """QGC-APM: COMMAND_INT frame 0, p1 -1, p2 1 (change mode), z AMSL, x/y degE7."""
    service, target = make()
    message = command_int(192, -1.0, 1.0, 0.0, 0.0, frame=0, x=LAT_E7, y=LON_E7, z=488.0)
    assert send(service, target, message) == [ack(192, ACCEPTED)]
    assert target.calls == [("reposition", LAT_E7 / 1e7, LON_E7 / 1e7, None)]


def test_reposition_from_mavsdk_int_frame_5_with_nan_params() -> None:
    """MAVSDK's goto_location: frame 5, every unset param NaN, p4 yaw in radians."""
    service, target = make()
    message = command_int(192, NAN, NAN, NAN, 0.5, frame=5, x=LAT_E7, y=LON_E7, z=500.0)
    assert send(service, target, message, MAVSDK) == [ack(192, ACCEPTED, MAVSDK)]
    assert target.calls == [("reposition", LAT_E7 / 1e7, LON_E7 / 1e7, None)]


@pytest.mark.parametrize("frame", [3, 6, 10, 11])
def test_reposition_accepts_every_global_frame(frame: int) -> None:
    service, target = make()
    message = command_int(192, 2.5, frame=frame, x=LAT_E7, y=LON_E7, z=NAN)
    assert result_of(service, target, message) == ACCEPTED
    assert target.calls == [("reposition", LAT_E7 / 1e7, LON_E7 / 1e7, 2.5)]


def test_reposition_over_command_long_reads_float_degrees() -> None:
    service, target = make()
    assert send(service, target, long(192, 1.5, 0, 0, 0, LAT, LON, 10.0)) == [ack(192, ACCEPTED)]
    assert target.calls == [("reposition", f32(LAT), f32(LON), 1.5)]


@pytest.mark.parametrize(
    "message",
    [
        long(192, -1.0, 0, 0, 0, 0.0, 0.0, 10.0),  # 0/0
        long(192, -1.0, 0, 0, 0, NAN, LON, 10.0),
        long(192, -1.0, 0, 0, 0, LAT, NAN, 10.0),
        long(192, -1.0, 0, 0, 0, 91.0, LON, 10.0),
        long(192, -1.0, 0, 0, 0, LAT, 181.0, 10.0),
        long(192, math.inf, 0, 0, 0, LAT, LON, 10.0),  # infinite speed
        command_int(192, -1.0, frame=0, x=0, y=0),
        command_int(192, -1.0, frame=0, x=910000000, y=LON_E7),
        command_int(192, -1.0, frame=1, x=LAT_E7, y=LON_E7),  # LOCAL_NED: not global
        command_int(192, -1.0, frame=2, x=LAT_E7, y=LON_E7),  # MISSION
    ],
)
def test_reposition_to_no_usable_position_is_denied(message: Message) -> None:
    service, target = make()
    assert result_of(service, target, message) == DENIED
    assert target.calls == []


# ---------------------------------------------------------------------------------------
# DO_CHANGE_SPEED


@pytest.mark.parametrize("speed_type", [0.0, 1.0])
def test_change_speed_ground_speed(speed_type: float) -> None:
    for message in (long(178, speed_type, 2.5, -1.0), command_int(178, speed_type, 2.5, -1.0)):
        service, target = make()
        assert send(service, target, message) == [ack(178, ACCEPTED)]
        assert target.calls == [("change_speed", 2.5)]


def test_change_speed_minus_one_is_accepted_without_a_change() -> None:
    service, target = make()
    assert send(service, target, long(178, 1.0, -1.0, -1.0)) == [ack(178, ACCEPTED)]
    assert target.calls == []


@pytest.mark.parametrize(("p1", "p2"), [(2.0, 1.0), (3.0, 1.0), (1.0, -2.0)])
def test_change_speed_climb_descent_and_default_are_unsupported(p1: float, p2: float) -> None:
    service, target = make()
    assert send(service, target, long(178, p1, p2)) == [ack(178, UNSUPPORTED)]
    assert target.calls == []
    assert service.stats.unsupported_commands == {}  # a known command, not an unknown id


@pytest.mark.parametrize(
    ("p1", "p2"), [(1.0, NAN), (NAN, 2.0), (1.0, -0.5), (4.0, 2.0), (1.0, math.inf)]
)
def test_change_speed_with_bad_params_is_denied(p1: float, p2: float) -> None:
    service, target = make()
    assert result_of(service, target, long(178, p1, p2)) == DENIED
    assert target.calls == []


# ---------------------------------------------------------------------------------------
# DO_SET_HOME


@pytest.mark.parametrize(
    "message",
    [
        long(179, 1.0, 0, 0, 0, LAT, LON, 488.0),
        long(179, 1.0, 0, 0, 0, NAN, NAN, NAN),
        long(179, 0.0, 0, 0, 0, 0.0, 0.0, 0.0),  # 0/0: ArduPilot uses the current position
        command_int(179, 1.0, frame=1),  # p1=1 needs no position, so no frame either
        command_int(179, 0.0, frame=6, x=0, y=0),
    ],
)
def test_set_home_to_the_current_position(message: Message) -> None:
    service, target = make()
    assert result_of(service, target, message) == ACCEPTED
    assert target.calls == [("set_home", None, None, None)]


def test_set_home_from_qgc_long_with_amsl_altitude() -> None:
    service, target = make()
    assert send(service, target, long(179, 0.0, 0, 0, 0, LAT, LON, 488.5)) == [ack(179, ACCEPTED)]
    assert target.calls == [("set_home", f32(LAT), f32(LON), 488.5)]


def test_set_home_long_without_an_altitude_passes_none() -> None:
    service, target = make()
    assert result_of(service, target, long(179, 0.0, 0, 0, 0, LAT, LON, NAN)) == ACCEPTED
    assert target.calls == [("set_home", f32(LAT), f32(LON), None)]


@pytest.mark.parametrize(
    ("frame", "alt"), [(0, 488.5), (5, 488.5), (3, None), (6, None), (10, None), (11, None)]
)
def test_set_home_int_keeps_only_an_amsl_altitude(frame: int, alt: float | None) -> None:
    service, target = make()
    message = command_int(179, 0.0, frame=frame, x=LAT_E7, y=LON_E7, z=488.5)
    assert send(service, target, message, MAVSDK) == [ack(179, ACCEPTED, MAVSDK)]
    assert target.calls == [("set_home", LAT_E7 / 1e7, LON_E7 / 1e7, alt)]


@pytest.mark.parametrize(
    "message",
    [
        long(179, 0.0, 0, 0, 0, NAN, LON, 488.0),
        long(179, 0.0, 0, 0, 0, 95.0, LON, 488.0),
        long(179, NAN, 0, 0, 0, LAT, math.inf, 488.0),
        command_int(179, 0.0, frame=1, x=LAT_E7, y=LON_E7),
        command_int(179, 0.0, frame=0, x=LAT_E7, y=1900000000),
    ],
)
def test_set_home_to_no_usable_position_is_denied(message: Message) -> None:
    service, target = make()
    assert result_of(service, target, message) == DENIED
    assert target.calls == []


# ---------------------------------------------------------------------------------------
# REQUEST_MESSAGE and friends


def test_request_message_ack_goes_before_the_message() -> None:
    service, target = make()
    out = send(service, target, long(512, 242.0, NAN, NAN, NAN, NAN, NAN, NAN), MAVSDK)
    assert out == [ack(512, ACCEPTED, MAVSDK), Outgoing(message=HOME, to=MAVSDK.link)]
    assert target.calls == [("request_message", 242, MAVSDK.link)]


@pytest.mark.parametrize("message_id", [395.0, 397.0, 435.0, 280.0, 259.0])
def test_request_for_a_message_we_do_not_have_is_unsupported_and_counted(
    message_id: float,
) -> None:
    service, target = make()
    assert send(service, target, long(512, message_id)) == [ack(512, UNSUPPORTED)]
    assert service.stats.unsupported_messages == {int(message_id): 1}


@pytest.mark.parametrize("p1", [148.5, NAN, -1.0, math.inf, 2.0**24])
def test_request_message_with_a_bad_id_is_denied(p1: float) -> None:
    service, target = make()
    assert send(service, target, long(512, p1)) == [ack(512, DENIED)]
    assert target.calls == []


@pytest.mark.parametrize(("command", "message_id"), [(520, 148), (410, 242)])
def test_capabilities_and_home_requests_are_request_message(command: int, message_id: int) -> None:
    for message in (long(command, 1.0), command_int(command, 1.0)):
        service, target = make()
        out = send(service, target, message, MAVSDK)
        assert out == [ack(command, ACCEPTED, MAVSDK), Outgoing(message=HOME, to=MAVSDK.link)]
        assert target.calls == [("request_message", message_id, MAVSDK.link)]


@pytest.mark.parametrize(
    ("interval_us", "result"),
    [(1e6, ACCEPTED), (0.0, ACCEPTED), (-1.0, ACCEPTED), (-2.0, DENIED), (NAN, DENIED)],
)
def test_set_message_interval(interval_us: float, result: int) -> None:
    service, target = make()
    assert send(service, target, long(511, 245.0, interval_us), MAVSDK) == [
        ack(511, result, MAVSDK)
    ]
    expected = [("set_message_interval", 245, interval_us, MAVSDK.link)]
    assert target.calls == (expected if result == ACCEPTED else [])


def test_set_message_interval_for_an_unknown_message_is_counted() -> None:
    service, target = make()
    assert result_of(service, target, long(511, 9999.0, 1e6)) == UNSUPPORTED
    assert service.stats.unsupported_messages == {9999: 1}


# ---------------------------------------------------------------------------------------
# PREFLIGHT_STORAGE, REBOOT


@pytest.mark.parametrize(
    ("p1", "p2", "call"),
    [(2.0, -1.0, (2, -1)), (1.0, 0.0, (1, 0)), (NAN, NAN, (-1, -1)), (0.0, 2.0, (0, 2))],
)
def test_preflight_storage(p1: float, p2: float, call: tuple[int, int]) -> None:
    for message in (long(245, p1, p2), command_int(245, p1, p2)):
        service, target = make()
        assert send(service, target, message) == [ack(245, ACCEPTED)]
        assert target.calls == [("preflight_storage", *call)]


@pytest.mark.parametrize(("p1", "p2"), [(1.5, 0.0), (0.0, -3.0), (math.inf, 0.0)])
def test_preflight_storage_with_bad_actions_is_denied(p1: float, p2: float) -> None:
    service, target = make()
    assert result_of(service, target, long(245, p1, p2)) == DENIED


def test_reboot_text_then_ack() -> None:
    service, target = make()
    target.outcomes["reboot"] = Outcome(result=0, text="Rebooting", severity=INFO)
    assert send(service, target, long(246, 1.0)) == [text(INFO, "Rebooting"), ack(246, ACCEPTED)]
    assert target.calls == [("reboot", 1)]


@pytest.mark.parametrize("p1", [NAN, 1.5, -1.0])
def test_reboot_with_a_bad_action_is_denied(p1: float) -> None:
    service, target = make()
    assert result_of(service, target, long(246, p1)) == DENIED
    assert target.calls == []


# ---------------------------------------------------------------------------------------
# Unknown commands


@pytest.mark.parametrize("command", [519, 435, 241, 209, 16, 183, 31000, 65535])
def test_unknown_command_is_unsupported_at_once(command: int) -> None:
    for message in (long(command, 1.0), command_int(command, 1.0)):
        service, target = make()
        assert send(service, target, message) == [ack(command, UNSUPPORTED)]
        assert target.calls == []
        assert service.stats.unsupported_commands == {command: 1}
        assert service.stats.acks == {UNSUPPORTED: 1}


# ---------------------------------------------------------------------------------------
# SET_POSITION_TARGET_*

# MAVSDK's masks: position only (ignore velocity, accel, yaw rate); velocity only.
POSITION_ONLY = 8 | 16 | 32 | 64 | 128 | 256 | 2048
VELOCITY_ONLY = 1 | 2 | 4 | 64 | 128 | 256 | 2048
IGNORE_ALL = 1 | 2 | 4 | 8 | 16 | 32 | 64 | 128 | 256 | 1024 | 2048


def global_target(
    type_mask: int,
    *,
    frame: int = 6,
    lat: int = LAT_E7,
    lon: int = LON_E7,
    vx: float = 1.0,
    vy: float = -0.5,
    yaw: float = 0.25,
    yaw_rate: float = 0.0,
    system: int = 1,
    component: int = 1,
) -> SetPositionTargetGlobalInt:
    return SetPositionTargetGlobalInt(
        time_boot_ms=1234,
        target_system=system,
        target_component=component,
        coordinate_frame=frame,
        type_mask=type_mask,
        lat_int=lat,
        lon_int=lon,
        alt=NAN,
        vx=vx,
        vy=vy,
        vz=NAN,
        afx=NAN,
        afy=NAN,
        afz=NAN,
        yaw=yaw,
        yaw_rate=yaw_rate,
    )


def local_target(
    type_mask: int,
    *,
    frame: int = 1,
    x: float = 3.0,
    y: float = -4.0,
    vx: float = 1.0,
    vy: float = 0.5,
    yaw: float = 0.25,
    yaw_rate: float = 0.0,
) -> SetPositionTargetLocalNed:
    return SetPositionTargetLocalNed(
        time_boot_ms=99,
        target_system=1,
        target_component=1,
        coordinate_frame=frame,
        type_mask=type_mask,
        x=x,
        y=y,
        z=0.0,
        vx=vx,
        vy=vy,
        vz=0.0,
        afx=0.0,
        afy=0.0,
        afz=0.0,
        yaw=yaw,
        yaw_rate=yaw_rate,
    )


def targets(target: FakeTarget) -> list[PositionTarget]:
    return [call[1] for call in target.calls if call[0] == "position_target"]


@pytest.mark.parametrize("frame", [0, 3, 5, 6, 10, 11])
def test_global_position_target_without_an_ack(frame: int) -> None:
    service, target = make()
    out = send(service, target, global_target(POSITION_ONLY, frame=frame), MAVSDK)
    assert out == []
    assert targets(target) == [
        PositionTarget(
            frame=frame, time_boot_ms=1234, lat_deg=LAT_E7 / 1e7, lon_deg=LON_E7 / 1e7, yaw_rad=0.25
        )
    ]
    assert service.stats.targets == 1


def test_global_velocity_target_ignores_the_position() -> None:
    service, target = make()
    send(service, target, global_target(VELOCITY_ONLY | 1024, lat=0, lon=0))
    assert targets(target) == [PositionTarget(frame=6, time_boot_ms=1234, vn_mps=1.0, ve_mps=-0.5)]


def test_global_target_with_position_velocity_and_yaw_rate() -> None:
    service, target = make()
    send(service, target, global_target(4 | 32 | 64 | 128 | 256 | 1024, yaw_rate=-0.5))
    (taken,) = targets(target)
    assert (taken.lat_deg, taken.lon_deg) == (LAT_E7 / 1e7, LON_E7 / 1e7)
    assert (taken.vn_mps, taken.ve_mps) == (1.0, -0.5)
    assert (taken.yaw_rad, taken.yaw_rate_radps) == (None, -0.5)


@pytest.mark.parametrize(
    "message",
    [
        global_target(IGNORE_ALL),
        # (yaw and yaw rate ignored too: either alone is a heading target, below)
        global_target(1 | 8 | 16 | 1024 | 2048),  # x ignored, so no position; no velocity
        global_target(2 | 8 | 16 | 1024 | 2048),  # y ignored likewise
        global_target(VELOCITY_ONLY ^ 1 | 8 | 1024 | 2048),  # x used, y ignored; vx ignored
        global_target(POSITION_ONLY, frame=1),  # LOCAL_NED in GLOBAL_INT
        global_target(POSITION_ONLY, frame=2),
        global_target(POSITION_ONLY, lat=0, lon=0),
        global_target(POSITION_ONLY, lat=900000001),
        global_target(POSITION_ONLY, lon=-1800000001),
        global_target(VELOCITY_ONLY, vx=NAN),
        global_target(VELOCITY_ONLY, vy=math.inf),
        global_target(POSITION_ONLY, yaw=NAN),  # yaw used (bit 1024 clear) but NaN
        global_target(POSITION_ONLY & ~2048, yaw_rate=NAN),
    ],
)
def test_global_target_without_a_usable_setpoint_is_dropped(
    message: SetPositionTargetGlobalInt,
) -> None:
    service, target = make()
    assert send(service, target, message) == []
    assert targets(target) == []
    assert service.stats.dropped_targets == 1


def test_nan_in_ignored_fields_is_fine() -> None:
    service, target = make()
    send(service, target, global_target(POSITION_ONLY | 1024, vx=NAN, vy=NAN, yaw=NAN))
    send(service, target, local_target(VELOCITY_ONLY | 1024, x=NAN, y=NAN, yaw=NAN))
    assert len(targets(target)) == 2
    assert service.stats.dropped_targets == 0


@pytest.mark.parametrize(
    "message", [global_target(POSITION_ONLY, system=2), global_target(POSITION_ONLY, component=5)]
)
def test_targets_for_others_are_ignored(message: SetPositionTargetGlobalInt) -> None:
    service, target = make()
    assert send(service, target, message) == []
    assert targets(target) == []
    assert service.stats.not_for_us == 1
    assert service.stats.dropped_targets == 0


def test_local_ned_position_and_velocity() -> None:
    service, target = make()
    send(service, target, local_target(POSITION_ONLY | 1024))
    send(service, target, local_target(VELOCITY_ONLY))
    assert targets(target) == [
        PositionTarget(frame=1, time_boot_ms=99, n_m=3.0, e_m=-4.0),
        PositionTarget(frame=1, time_boot_ms=99, vn_mps=1.0, ve_mps=0.5, yaw_rad=0.25),
    ]


def test_local_offset_ned_is_an_offset_not_a_position() -> None:
    service, target = make()
    send(service, target, local_target(POSITION_ONLY | 1024, frame=7))
    (taken,) = targets(target)
    assert taken == PositionTarget(frame=7, time_boot_ms=99, dn_m=3.0, de_m=-4.0)
    assert taken.n_m is None and taken.relative


@pytest.mark.parametrize("frame", [8, 9, 12])
def test_body_frames_are_along_the_heading(frame: int) -> None:
    """MAVSDK's set_velocity_body sends BODY_NED (8); ArduPilot Rover reads 8/9 as body."""
    service, target = make()
    send(service, target, local_target(VELOCITY_ONLY, frame=frame))
    send(service, target, local_target(POSITION_ONLY, frame=frame))
    assert targets(target) == [
        PositionTarget(
            frame=frame, time_boot_ms=99, vforward_mps=1.0, vright_mps=0.5, yaw_offset_rad=0.25
        ),
        PositionTarget(
            frame=frame, time_boot_ms=99, forward_m=3.0, right_m=-4.0, yaw_offset_rad=0.25
        ),
    ]


@pytest.mark.parametrize(
    "message",
    [
        local_target(POSITION_ONLY, frame=0),
        local_target(POSITION_ONLY, frame=20),  # LOCAL_FRD
        local_target(POSITION_ONLY, frame=6),
        local_target(IGNORE_ALL),
        local_target(POSITION_ONLY, x=NAN),
        local_target(VELOCITY_ONLY, vy=NAN),
        local_target(1 | 8 | 16 | 1024 | 2048),  # x ignored, velocity ignored: only a y is left
    ],
)
def test_local_target_without_a_usable_setpoint_is_dropped(
    message: SetPositionTargetLocalNed,
) -> None:
    service, target = make()
    assert send(service, target, message) == []
    assert targets(target) == []
    assert service.stats.dropped_targets == 1


# ---------------------------------------------------------------------------------------
# PositionTarget


def test_resolved_body_offset_and_velocity_at_heading_east() -> None:
    body = PositionTarget(
        frame=8, forward_m=2.0, right_m=1.0, vforward_mps=1.0, vright_mps=0.0, yaw_offset_rad=3.0
    )
    east = body.resolved(n_m=10.0, e_m=20.0, yaw_rad=math.pi / 2)
    assert east.frame == 1 and not east.relative
    assert east.n_m == pytest.approx(10.0 - 1.0)  # right of an eastward heading is south
    assert east.e_m == pytest.approx(20.0 + 2.0)
    assert (east.vn_mps, east.ve_mps) == pytest.approx((0.0, 1.0))
    assert east.yaw_rad == pytest.approx(math.pi / 2 + 3.0 - 2 * math.pi)  # wrapped


def test_resolved_offset_ned_adds_to_the_position() -> None:
    offset = PositionTarget(frame=7, dn_m=3.0, de_m=-4.0, vn_mps=1.0, ve_mps=2.0, yaw_rad=0.5)
    absolute = offset.resolved(n_m=1.0, e_m=1.0, yaw_rad=2.0)
    assert absolute == PositionTarget(
        frame=1, n_m=4.0, e_m=-3.0, vn_mps=1.0, ve_mps=2.0, yaw_rad=0.5
    )


def test_resolved_leaves_absolute_targets_alone() -> None:
    for absolute in (
        PositionTarget(frame=6, lat_deg=LAT, lon_deg=LON, yaw_rad=1.0),
        PositionTarget(frame=1, n_m=1.0, e_m=2.0),
    ):
        assert absolute.resolved(n_m=5.0, e_m=5.0, yaw_rad=1.0) is absolute


@pytest.mark.parametrize(
    "fields",
    [
        {},  # nothing at all
        {"yaw_rad": 1.0, "yaw_offset_rad": 0.5},  # a heading, two ways
        {"n_m": 1.0},  # half a position
        {"vn_mps": 1.0},  # half a velocity
        {"n_m": 1.0, "e_m": 1.0, "lat_deg": LAT, "lon_deg": LON},  # two positions
        {"vn_mps": 1.0, "ve_mps": 1.0, "vforward_mps": 1.0, "vright_mps": 1.0},
        {"n_m": 1.0, "e_m": 1.0, "yaw_rad": 1.0, "yaw_offset_rad": 1.0},
    ],
)
def test_position_target_invariants(fields: dict[str, Any]) -> None:
    with pytest.raises(ValueError):
        PositionTarget(frame=1, **fields)


# ---------------------------------------------------------------------------------------
# Properties: whatever arrives, one ACK per command packet and no crash

_floats = st.floats(width=32, allow_nan=True, allow_infinity=True)
_commands = st.one_of(
    st.sampled_from([int(c) for c in MavCommand]), st.integers(min_value=0, max_value=65535)
)


@pytest.mark.slow
@settings(max_examples=300, deadline=None)
@given(
    commands=st.lists(
        st.tuples(
            _commands,
            st.lists(_floats, min_size=7, max_size=7),
            st.integers(min_value=0, max_value=255),
            st.booleans(),
            st.sampled_from([0, 1, 2, 3, 5, 6, 7, 10, 11, 12]),
            st.integers(min_value=-(2**31), max_value=2**31 - 1),
        ),
        min_size=1,
        max_size=8,
    )
)
def test_every_command_packet_gets_exactly_one_ack_to_its_sender(
    commands: list[tuple[int, list[float], int, bool, int, int]],
) -> None:
    service, target = make()
    for i, (command, params, confirmation, as_int, frame, x) in enumerate(commands):
        peer = (QGC, MAVSDK, MAVPROXY)[i % 3]
        message: Message
        if as_int:
            message = command_int(command, *params[:4], frame=frame, x=x, y=x, z=params[6])
        else:
            message = long(command, *params, confirmation=confirmation)
        out = send(service, target, message, peer, now=0.1 * i)
        results = acks(out)
        assert len(results) == 1
        assert [o for o in out if isinstance(o.message, CommandAck)] == [
            ack(command, results[0], peer)
        ]
        assert all(o.to == peer.link for o in out)
        assert results[0] in {int(r) for r in MavResult}
    assert sum(service.stats.acks.values()) == len(commands)


@pytest.mark.slow
@settings(max_examples=300, deadline=None)
@given(
    is_global=st.booleans(),
    frame=st.integers(min_value=0, max_value=21),
    type_mask=st.integers(min_value=0, max_value=0xFFFF),
    values=st.lists(_floats, min_size=8, max_size=8),
    lat=st.integers(min_value=-(2**31), max_value=2**31 - 1),
)
def test_position_targets_are_taken_or_dropped_never_crash(
    is_global: bool, frame: int, type_mask: int, values: list[float], lat: int
) -> None:
    service, target = make()
    vx, vy, yaw, yaw_rate, x, y = values[:6]
    message: Message
    if is_global:
        message = global_target(
            type_mask, frame=frame, lat=lat, lon=lat // 2, vx=vx, vy=vy, yaw=yaw, yaw_rate=yaw_rate
        )
    else:
        message = local_target(
            type_mask, frame=frame, x=x, y=y, vx=vx, vy=vy, yaw=yaw, yaw_rate=yaw_rate
        )
    assert send(service, target, message) == []
    stats = service.stats
    assert stats.targets + stats.dropped_targets == 1
    for taken in targets(target):
        assert (
            taken.has_position
            or taken.has_velocity
            or taken.yaw_rad is not None
            or taken.yaw_offset_rad is not None
            or taken.yaw_rate_radps is not None
        )
        numbers = [
            v for v in (taken.lat_deg, taken.n_m, taken.dn_m, taken.forward_m) if v is not None
        ]
        assert all(math.isfinite(v) for v in numbers)


# -- heading-only targets and SET_ATTITUDE_TARGET (ArduPilot Rover's GUIDED) ------------

YAW_ONLY = 1 | 2 | 4 | 8 | 16 | 32 | 64 | 128 | 256 | 2048
YAW_RATE_ONLY = 1 | 2 | 4 | 8 | 16 | 32 | 64 | 128 | 256 | 1024


def test_a_target_with_only_a_yaw_is_a_heading_target() -> None:
    service, target = make()
    send(service, target, local_target(YAW_ONLY, yaw=0.75))
    send(service, target, global_target(YAW_RATE_ONLY, yaw_rate=-0.5))
    send(service, target, local_target(YAW_ONLY, frame=8, yaw=0.25))  # BODY_NED: relative
    assert targets(target) == [
        PositionTarget(frame=1, time_boot_ms=99, yaw_rad=0.75),
        PositionTarget(frame=6, time_boot_ms=1234, yaw_rate_radps=-0.5),
        PositionTarget(frame=8, time_boot_ms=99, yaw_offset_rad=0.25),
    ]


def attitude(
    type_mask: int, yaw: float = 0.0, yaw_rate: float = 0.0, thrust: float = 0.0
) -> SetAttitudeTarget:
    c, s_ = math.cos(yaw / 2.0), math.sin(yaw / 2.0)
    return SetAttitudeTarget(
        time_boot_ms=7,
        target_system=1,
        target_component=1,
        type_mask=type_mask,
        q=(c, 0.0, 0.0, s_),
        body_roll_rate=0.0,
        body_pitch_rate=0.0,
        body_yaw_rate=yaw_rate,
        thrust=thrust,
    )


def test_set_attitude_target_is_a_heading_or_turn_rate_at_the_thrusts_speed() -> None:
    service, target = make()
    send(service, target, attitude(0b111, yaw=2.0, thrust=0.0))  # rates ignored: the heading
    send(service, target, attitude(0b011, yaw_rate=0.3, thrust=0.5))  # yaw rate used
    send(service, target, attitude(0b111, thrust=7.0))  # thrust limited to 1
    taken = targets(target)
    assert len(taken) == 3
    assert taken[0].yaw_rad == pytest.approx(2.0) and taken[0].thrust_norm == 0.0
    assert taken[1].yaw_rate_radps == pytest.approx(0.3) and taken[1].yaw_rad is None
    assert taken[1].thrust_norm == 0.5
    assert taken[2].thrust_norm == 1.0


@pytest.mark.parametrize(
    "message",
    [
        attitude(0b111 | 64, yaw=1.0),  # thrust ignored: ArduPilot Rover drops it
        attitude(0b111, thrust=NAN),
        attitude(0b011, yaw_rate=math.inf),
    ],
)
def test_set_attitude_target_without_a_usable_setpoint_is_dropped(message: Message) -> None:
    service, target = make()
    send(service, target, message)
    assert targets(target) == []
    assert service.stats.dropped_targets == 1
