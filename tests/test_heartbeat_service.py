"""Tests of mavlink_bridge.services.heartbeat_service: HEARTBEAT fields and cadence, GCS tracking.

Time only moves by jumping ``now`` (to ``next_deadline`` or past a timeout); nothing
sleeps or reads a clock. The expected field values are written out by hand from
ArduPilot Rover's ``GCS_Mavlink.cpp`` rather than computed with the module's own
functions, and the encoded bytes are read back by pymavlink's parser and its
``mode_string_v10``, as MAVProxy does.
"""

from __future__ import annotations

from typing import Any

import pytest
from conftest import frame
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from autopilot.modes import ModeNumber
from mavlink_bridge.services.heartbeat_service import HeartbeatService, VehicleIdentityState
from mavlink_bridge.services.service import Outgoing, Service
from mavlink_bridge.wire.codec import Codec, Frame
from mavlink_bridge.wire.messages import Heartbeat, ManualControl

QGC_HEARTBEAT = Heartbeat(
    type=6, autopilot=8, base_mode=0, custom_mode=0, system_status=4, mavlink_version=3
)


def _state(
    mode: ModeNumber = ModeNumber.HOLD,
    armed: bool = False,
    failsafe: bool = False,
    initialising: bool = False,
) -> VehicleIdentityState:
    return VehicleIdentityState(
        mode=mode, armed=armed, failsafe=failsafe, initialising=initialising
    )


def _heartbeats(out: list[Outgoing]) -> list[Heartbeat]:
    beats = [o.message for o in out if isinstance(o.message, Heartbeat)]
    assert len(beats) == len(out)
    assert all(o.to is None for o in out)
    return beats


def _only(service: HeartbeatService, now: float) -> Heartbeat:
    beats = _heartbeats(service.messages_to_send(now))
    assert len(beats) == 1
    return beats[0]


def test_is_a_service() -> None:
    service: Service = HeartbeatService(_state(), 0.0)
    assert service.next_deadline() == 0.0


# -- Fields -------------------------------------------------------------------------------

# (mode, armed) -> (base_mode, system_status), by hand from ArduPilot Rover:
# 1 CUSTOM_MODE_ENABLED always, +64 MANUAL, +8 AUTO/RTL/GUIDED, nothing for HOLD,
# +128 armed; status 3 STANDBY in HOLD, else 4 ACTIVE.
EXPECTED = {
    (ModeNumber.MANUAL, False): (65, 4),
    (ModeNumber.MANUAL, True): (193, 4),
    (ModeNumber.HOLD, False): (1, 3),
    (ModeNumber.HOLD, True): (129, 3),
    (ModeNumber.AUTO, False): (9, 4),
    (ModeNumber.AUTO, True): (137, 4),
    (ModeNumber.RTL, False): (9, 4),
    (ModeNumber.RTL, True): (137, 4),
    (ModeNumber.GUIDED, False): (9, 4),
    (ModeNumber.GUIDED, True): (137, 4),
    # Measured on ArduPilot Rover 4.7's SITL (disarmed; armed adds 128).
    (ModeNumber.ACRO, False): (65, 4),
    (ModeNumber.ACRO, True): (193, 4),
    (ModeNumber.STEERING, False): (65, 4),
    (ModeNumber.STEERING, True): (193, 4),
    (ModeNumber.LOITER, False): (9, 4),
    (ModeNumber.LOITER, True): (137, 4),
    (ModeNumber.SIMPLE, False): (1, 4),
    (ModeNumber.SIMPLE, True): (129, 4),
    (ModeNumber.CIRCLE, False): (9, 4),
    (ModeNumber.CIRCLE, True): (137, 4),
    (ModeNumber.SMART_RTL, False): (9, 4),
    (ModeNumber.SMART_RTL, True): (137, 4),
}


def test_expected_table_covers_every_mode() -> None:
    assert set(EXPECTED) == {(m, a) for m in ModeNumber for a in (False, True)}


@pytest.mark.parametrize(("mode", "armed"), sorted(EXPECTED))
def test_fields_for_each_mode_and_armed(mode: ModeNumber, armed: bool) -> None:
    base, status = EXPECTED[(mode, armed)]
    beat = _only(HeartbeatService(_state(mode, armed), 0.0), 0.0)
    assert beat == Heartbeat(
        type=10,
        autopilot=3,
        base_mode=base,
        custom_mode=int(mode),
        system_status=status,
        mavlink_version=3,
    )


@pytest.mark.parametrize("mode", list(ModeNumber))
@pytest.mark.parametrize("armed", [False, True])
def test_failsafe_is_critical_in_every_mode(mode: ModeNumber, armed: bool) -> None:
    beat = _only(HeartbeatService(_state(mode, armed, failsafe=True), 0.0), 0.0)
    assert beat.system_status == 5
    assert (beat.base_mode, beat.custom_mode) == (EXPECTED[(mode, armed)][0], int(mode))


def test_initialising_announces_ardurover_initialising() -> None:
    beat = _only(HeartbeatService(_state(ModeNumber.HOLD, initialising=True), 0.0), 0.0)
    assert (beat.custom_mode, beat.base_mode, beat.system_status) == (16, 65, 2)
    failsafe = _state(ModeNumber.AUTO, initialising=True, failsafe=True)
    assert _only(HeartbeatService(failsafe, 0.0), 0.0).system_status == 5


def _decode(beat: Heartbeat) -> Any:
    data = Codec(system_id=1, component_id=1).encode(beat)
    messages = mav.MAVLink(None).parse_buffer(data)
    assert messages is not None and len(messages) == 1
    return messages[0]


@pytest.mark.parametrize(
    ("state", "name"),
    [
        (_state(ModeNumber.MANUAL), "MANUAL"),
        (_state(ModeNumber.HOLD, armed=True), "HOLD"),
        (_state(ModeNumber.AUTO, armed=True), "AUTO"),
        (_state(ModeNumber.RTL), "RTL"),
        (_state(ModeNumber.GUIDED, armed=True, failsafe=True), "GUIDED"),
        (_state(ModeNumber.HOLD, initialising=True), "INITIALISING"),
    ],
)
def test_pymavlink_names_the_rover_mode(state: VehicleIdentityState, name: str) -> None:
    msg = _decode(_only(HeartbeatService(state, 0.0), 0.0))
    assert msg.get_type() == "HEARTBEAT"
    assert (msg.get_srcSystem(), msg.get_srcComponent()) == (1, 1)
    assert (msg.type, msg.autopilot, msg.mavlink_version) == (10, 3, 3)
    assert mavutil.mode_string_v10(msg) == name
    assert bool(msg.base_mode & 128) == state.armed


# -- Cadence ------------------------------------------------------------------------------


def test_one_hz_over_ten_seconds_by_deadline_jumps() -> None:
    service = HeartbeatService(_state(), 0.0)
    sent: list[float] = []
    now = 0.0
    while now <= 10.0:
        service.on_timer(now)
        sent += [now] * len(service.messages_to_send(now))
        now = service.next_deadline()
    assert sent == [float(t) for t in range(11)]


def test_one_hz_at_50_hz_control_cycles() -> None:
    service = HeartbeatService(_state(ModeNumber.AUTO, armed=True), 0.0)
    sent: list[float] = []
    for i in range(501):  # 0 .. 10 s inclusive
        now = i / 50
        service.update(_state(ModeNumber.AUTO, armed=True), now)
        sent += [now] * len(service.messages_to_send(now))
    assert len(sent) == 11
    assert sent == pytest.approx([float(t) for t in range(11)])


def test_late_runner_gets_one_heartbeat_not_a_burst() -> None:
    service = HeartbeatService(_state(), 0.0)
    assert len(service.messages_to_send(0.0)) == 1
    assert len(service.messages_to_send(3.7)) == 1
    assert service.messages_to_send(3.7) == []
    assert service.next_deadline() == pytest.approx(4.7)


def test_nothing_before_the_deadline_and_no_repeat_at_it() -> None:
    service = HeartbeatService(_state(), 0.0)
    assert len(service.messages_to_send(0.0)) == 1
    assert service.messages_to_send(0.0) == []
    assert service.messages_to_send(0.999) == []
    assert service.next_deadline() == 1.0


def test_immediate_heartbeat_after_arming_then_one_period_later() -> None:
    service = HeartbeatService(_state(ModeNumber.HOLD), 0.0)
    assert _only(service, 0.0).base_mode == 1
    service.update(_state(ModeNumber.HOLD, armed=True), 0.4)
    assert service.next_deadline() == 0.4
    assert _only(service, 0.4).base_mode == 129
    # The periodic one that was due at 1.0 is not sent as well: no burst.
    assert service.next_deadline() == pytest.approx(1.4)
    assert service.messages_to_send(1.0) == []
    assert service.messages_to_send(1.39) == []
    assert _only(service, service.next_deadline()).base_mode == 129


def test_immediate_heartbeat_after_mode_change_then_one_period_later() -> None:
    service = HeartbeatService(_state(ModeNumber.HOLD, armed=True), 0.0)
    assert _only(service, 0.0).custom_mode == 4
    service.update(_state(ModeNumber.AUTO, armed=True), 2.25)
    beat = _only(service, 2.25)
    assert (beat.custom_mode, beat.base_mode, beat.system_status) == (10, 137, 4)
    assert service.messages_to_send(3.0) == []
    assert service.next_deadline() == 3.25
    assert _only(service, 3.25).custom_mode == 10


def test_immediate_heartbeat_after_disarming_and_on_failsafe() -> None:
    service = HeartbeatService(_state(ModeNumber.AUTO, armed=True), 0.0)
    service.messages_to_send(0.0)
    service.update(_state(ModeNumber.AUTO, armed=False), 0.1)
    assert _only(service, 0.1).base_mode == 9
    service.update(_state(ModeNumber.AUTO, failsafe=True), 0.2)
    assert _only(service, 0.2).system_status == 5


def test_unchanged_state_sends_nothing_extra() -> None:
    service = HeartbeatService(_state(ModeNumber.MANUAL), 0.0)
    service.messages_to_send(0.0)
    service.update(_state(ModeNumber.MANUAL), 0.5)
    assert service.next_deadline() == 1.0
    assert service.messages_to_send(0.5) == []


def test_changes_within_one_cycle_send_only_the_latest() -> None:
    service = HeartbeatService(_state(ModeNumber.HOLD), 0.0)
    service.messages_to_send(0.0)
    service.update(_state(ModeNumber.GUIDED), 0.5)
    service.update(_state(ModeNumber.GUIDED, armed=True), 0.5)
    beat = _only(service, 0.5)
    assert (beat.custom_mode, beat.base_mode) == (15, 137)
    assert service.messages_to_send(0.5) == []


def test_rejects_non_positive_periods() -> None:
    with pytest.raises(ValueError):
        HeartbeatService(_state(), 0.0, period_s=0.0)
    with pytest.raises(ValueError):
        HeartbeatService(_state(), 0.0, gcs_timeout_s=-1.0)


# -- Ground stations ----------------------------------------------------------------------


def test_gcs_heard_then_lost_after_the_timeout() -> None:
    service = HeartbeatService(_state(), 0.0)
    assert service.last_gcs_heartbeat_s(255) is None
    assert not service.gcs_lost(100.0, 255, 5.0)  # never heard: never lost (as AP)
    assert service.gcs_links(0.0) == frozenset()

    service.receive(frame(QGC_HEARTBEAT), "udp:14550", 1.0)
    assert service.last_gcs_heartbeat_s(255) == 1.0
    assert service.gcs_links(1.0) == {"udp:14550"}
    assert not service.gcs_lost(5.99, 255, 5.0)
    assert service.gcs_links(5.99) == {"udp:14550"}
    # Not delivering the next heartbeat and jumping past the timeout:
    assert service.gcs_lost(6.0, 255, 5.0)
    assert service.gcs_lost(6.0)  # defaults: MAV_GCS_SYSID 255, FS_GCS_TIMEOUT 5 s
    assert service.gcs_links(6.0) == frozenset()

    service.receive(frame(QGC_HEARTBEAT), "udp:14550", 7.0)
    assert not service.gcs_lost(7.0, 255, 5.0)
    assert service.gcs_links(7.0) == {"udp:14550"}


def test_gcs_tracked_per_sysid() -> None:
    service = HeartbeatService(_state(), 0.0)
    service.receive(frame(QGC_HEARTBEAT, system=255), "udp", 0.0)
    service.receive(frame(QGC_HEARTBEAT, system=254, component=230), "udp", 3.0)
    assert service.last_gcs_heartbeat_s(255) == 0.0
    assert service.last_gcs_heartbeat_s(254) == 3.0
    assert service.gcs_lost(5.0, 255, 5.0)
    assert not service.gcs_lost(5.0, 254, 5.0)
    assert not service.gcs_lost(5.0, 253, 5.0)
    assert service.gcs_links(5.0, sysid=255) == frozenset()
    assert service.gcs_links(5.0, sysid=254) == {"udp"}
    assert service.gcs_links(5.0) == {"udp"}


def test_gcs_tracked_per_link() -> None:
    service = HeartbeatService(_state(), 0.0, gcs_timeout_s=3.0)
    service.receive(frame(QGC_HEARTBEAT), "radio", 0.0)
    service.receive(frame(QGC_HEARTBEAT), "udp", 2.0)
    assert service.gcs_links(2.0) == {"radio", "udp"}
    assert service.gcs_links(3.0) == {"udp"}  # radio silent for the 3 s timeout
    assert service.last_gcs_heartbeat_s(255) == 2.0  # the latest over all links
    assert not service.gcs_lost(3.0, 255, 3.0)
    assert service.gcs_links(5.0) == frozenset()
    assert service.gcs_lost(5.0, 255, 3.0)


@pytest.mark.parametrize(
    "received",
    [
        # Another rover on the link, an onboard computer, a camera: not an operator.
        frame(Heartbeat(type=10, autopilot=3, base_mode=1, custom_mode=4, system_status=3,
                        mavlink_version=3), system=255, component=1),
        frame(Heartbeat(type=18, autopilot=8, base_mode=0, custom_mode=0, system_status=4,
                        mavlink_version=3), system=255, component=191),
        frame(Heartbeat(type=30, autopilot=8, base_mode=0, custom_mode=0, system_status=4,
                        mavlink_version=3), system=255, component=100),
        # A GCS sending something other than a heartbeat.
        frame(ManualControl(target=1, x=0, y=0, z=0, r=0, buttons=0)),
        # System id 0 is the broadcast address, never a valid sender.
        frame(QGC_HEARTBEAT, system=0),
    ],
    ids=["rover", "onboard-controller", "camera", "not-a-heartbeat", "sysid-0"],
)  # fmt: skip
def test_not_counted_as_a_gcs(received: Frame) -> None:
    service = HeartbeatService(_state(), 0.0)
    service.receive(received, "udp", 1.0)
    assert service.gcs_links(1.0) == frozenset()
    assert service.last_gcs_heartbeat_s(received.src_system) is None
    assert not service.gcs_lost(100.0, received.src_system, 5.0)
