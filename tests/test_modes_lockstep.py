"""Boot, modes, the end of a mission and GUIDED headings over MAVLink, in lockstep.

What a ground station sees, message for message, as measured on ArduPilot Rover 4.7's
SITL (``--model rover-skid``): INITIALISING then MANUAL at boot; AUTO refused without a
mission (FAILED, "No Mission. Can't set AUTO." NOTICE, "Flight mode change failed"
WARNING); "No such mode N"; a mission's end stopped in AUTO with MISSION_CURRENT's
mission_state COMPLETE and "Mission Complete" (NOTICE); a heading-only GUIDED target
pivoting the rover on the spot; DO_CHANGE_SPEED FAILED in HOLD; CONDITION_YAW UNSUPPORTED.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from test_vehicle_node import GCS_HEARTBEAT, acks, command, messages, ready, scenario

from autopilot.angles import wrap_pi
from autopilot.modes import ModeNumber
from mavlink_bridge.wire.codec import Frame
from mavlink_bridge.wire.messages import (
    Attitude,
    Heartbeat,
    ManualControl,
    MissionClearAll,
    MissionCurrent,
    ParamSet,
    SetAttitudeTarget,
    SetMode,
    SetPositionTargetLocalNed,
    Statustext,
)
from sitl.mavlink_sitl import LockstepSitl, Peer

NOTICE, WARNING, INFO = 5, 4, 6
ACCEPTED, UNSUPPORTED, FAILED = 0, 3, 4
#: SET_POSITION_TARGET type_mask with everything but the yaw ignored.
YAW_ONLY = 1 | 2 | 4 | 8 | 16 | 32 | 64 | 128 | 256 | 2048


def texts(frames: list[Frame]) -> list[tuple[int, str]]:
    return [(m.severity, m.text) for m in messages(frames, Statustext)]


def mode_change(peer: Peer, custom_mode: int) -> None:
    peer.send(command(176, 1.0, float(custom_mode)))


def test_boots_initialising_then_manual(sitl: LockstepSitl) -> None:
    qgc = sitl.connect("qgc")
    seen: list[tuple[int, int, int]] = []
    for _ in range(20):
        sitl.step(0.5)
        for beat in qgc.of_type(Heartbeat):
            key = (beat.custom_mode, beat.base_mode, beat.system_status)
            if not seen or seen[-1] != key:
                seen.append(key)
        qgc.take()
    # ArduPilot's SITL: (16, 65, 2) then (0, 65, 4).
    assert seen[0] == (16, 65, 2)
    assert seen[-1] == (0, 65, 4)


def test_auto_without_a_mission_is_refused_as_ardupilot_refuses_it(sitl: LockstepSitl) -> None:
    qgc = sitl.connect("qgc")
    ready(sitl, qgc)
    qgc.send(MissionClearAll(target_system=1, target_component=1))
    sitl.step(0.1)
    qgc.take()
    mode_change(qgc, 10)
    frames = qgc.take()
    assert acks(frames) == [(176, FAILED)]
    assert texts(frames) == [
        (NOTICE, "No Mission. Can't set AUTO."),
        (WARNING, "Flight mode change failed"),
    ]
    qgc.send(SetMode(target_system=1, base_mode=1, custom_mode=10))
    sitl.step(0.1)
    frames = qgc.take()
    assert texts(frames) == [
        (NOTICE, "No Mission. Can't set AUTO."),
        (WARNING, "Flight mode change failed"),
    ]
    assert sitl.vehicle.mode == ModeNumber.MANUAL
    qgc.send(command(300))  # MISSION_START: the same refusal
    frames = qgc.take()
    assert acks(frames) == [(300, FAILED)]
    assert texts(frames) == [
        (NOTICE, "No Mission. Can't set AUTO."),
        (WARNING, "Flight mode change failed"),
    ]
    mode_change(qgc, 13)
    frames = qgc.take()
    assert acks(frames) == [(176, FAILED)]
    assert texts(frames) == [(WARNING, "No such mode 13")]


@pytest.mark.slow
def test_the_end_of_a_mission_is_stopped_in_auto(sitl: LockstepSitl) -> None:
    qgc = sitl.connect("qgc")
    ready(sitl, qgc)
    qgc.send(command(400, 1.0))
    mode_change(qgc, 10)
    said: list[tuple[int, str]] = []
    for _ in range(300):
        sitl.step(1.0)
        qgc.send(GCS_HEARTBEAT)
        frames = qgc.take()
        said += texts(frames)
        current = messages(frames, MissionCurrent)
        if current and current[-1].mission_state == 5:
            break
    else:
        raise AssertionError("mission never completed")
    sitl.step(2.0)
    frames = qgc.take()
    assert messages(frames, Heartbeat)[-1].custom_mode == ModeNumber.AUTO
    last = messages(frames, MissionCurrent)[-1]
    assert last.mission_state == 5 and last.seq == len(sitl.vehicle.mission) - 1
    assert (INFO, "Mission: 1 WP") in said
    assert (INFO, "Reached waypoint #1") in said
    assert said[-1] == (NOTICE, "Mission Complete")


def guided(sitl: LockstepSitl) -> Peer:
    qgc = sitl.connect("qgc")
    ready(sitl, qgc)
    qgc.send(command(400, 1.0))
    mode_change(qgc, 15)
    frames = qgc.take()
    assert acks(frames) == [(400, ACCEPTED), (176, ACCEPTED)]
    return qgc


def yaw_of(sitl: LockstepSitl, qgc: Peer) -> float:
    sitl.step(0.3)
    return messages(qgc.take(), Attitude)[-1].yaw


def test_a_yaw_only_position_target_pivots_the_rover_on_the_spot(sitl: LockstepSitl) -> None:
    qgc = guided(sitl)
    start = sitl.vehicle.pose
    target = wrap_pi(start.yaw_rad + math.radians(120.0))
    for _ in range(8):
        qgc.send(
            SetPositionTargetLocalNed(
                time_boot_ms=0,
                target_system=1,
                target_component=1,
                coordinate_frame=1,
                type_mask=YAW_ONLY,
                x=0.0,
                y=0.0,
                z=0.0,
                vx=0.0,
                vy=0.0,
                vz=0.0,
                afx=0.0,
                afy=0.0,
                afz=0.0,
                yaw=target,
                yaw_rate=0.0,
            )
        )
        sitl.step(0.5)
        qgc.send(GCS_HEARTBEAT)
    assert abs(math.degrees(wrap_pi(yaw_of(sitl, qgc) - target))) < 3.0
    pose = sitl.vehicle.pose
    assert math.hypot(pose.n_m - start.n_m, pose.e_m - start.e_m) < 0.3


def test_set_attitude_target_turns_the_rover_to_its_heading(sitl: LockstepSitl) -> None:
    qgc = guided(sitl)
    target = wrap_pi(sitl.vehicle.pose.yaw_rad - math.radians(90.0))
    q = (math.cos(target / 2.0), 0.0, 0.0, math.sin(target / 2.0))
    for _ in range(8):
        qgc.send(
            SetAttitudeTarget(
                time_boot_ms=0,
                target_system=1,
                target_component=1,
                type_mask=0b111,
                q=q,
                body_roll_rate=0.0,
                body_pitch_rate=0.0,
                body_yaw_rate=0.0,
                thrust=0.0,
            )
        )
        sitl.step(0.5)
        qgc.send(GCS_HEARTBEAT)
    assert abs(math.degrees(wrap_pi(yaw_of(sitl, qgc) - target))) < 3.0


def test_change_speed_and_condition_yaw_get_ardupilots_answers(sitl: LockstepSitl) -> None:
    qgc = sitl.connect("qgc")
    ready(sitl, qgc)
    mode_change(qgc, 4)
    qgc.send(command(178, 1.0, 1.5, -1.0))
    frames = qgc.take()
    assert acks(frames) == [(176, ACCEPTED), (178, FAILED)]  # HOLD has no speed
    qgc.send(command(178, 2.0, 1.0, -1.0))
    assert acks(qgc.take())[-1][1] in (UNSUPPORTED, 2)  # a climb speed: refused
    mode_change(qgc, 15)
    qgc.send(command(178, 1.0, 1.5, -1.0))
    assert acks(qgc.take()) == [(176, ACCEPTED), (178, ACCEPTED)]
    qgc.send(command(115, 90.0, 30.0, 1.0, 0.0))
    assert acks(qgc.take()) == [(115, UNSUPPORTED)]


def test_manual_control_drives_acro_and_goes_centred_when_it_stops(sitl: LockstepSitl) -> None:
    # ArduPilot Rover reads MANUAL_CONTROL's y as steering and z as throttle (-1000..1000).
    qgc = sitl.connect("qgc")
    ready(sitl, qgc)
    qgc.send(command(400, 1.0))
    mode_change(qgc, 1)  # ACRO
    assert acks(qgc.take()) == [(400, ACCEPTED), (176, ACCEPTED)]
    start = sitl.vehicle.pose.yaw_rad
    for _ in range(10):
        qgc.send(ManualControl(target=1, x=0, y=500, z=0, r=0, buttons=0))
        sitl.step(0.1)
    turned = wrap_pi(sitl.vehicle.pose.yaw_rad - start)
    assert turned > math.radians(45.0)  # half stick: up to 90 deg/s
    sitl.step(4.0)  # no more sticks: centred after 3 s, so it stops turning
    before = sitl.vehicle.pose.yaw_rad
    sitl.step(1.0)
    assert abs(wrap_pi(sitl.vehicle.pose.yaw_rad - before)) < math.radians(1.0)
    qgc.send(ManualControl(target=2, x=0, y=1000, z=0, r=0, buttons=0))  # not for us
    sitl.step(1.0)
    assert abs(wrap_pi(sitl.vehicle.pose.yaw_rad - before)) < math.radians(1.0)


@pytest.mark.parametrize(("initial", "shown"), [(4, 4), (10, 10), (15, 15)])
def test_initial_mode_is_where_a_rebooted_vehicle_starts(
    tmp_path: Path, initial: int, shown: int
) -> None:
    # square_ideal has a stored mission, so AUTO can be the initial mode; GUIDED and AUTO
    # need a position: they are entered once the estimate has one.
    sitl = LockstepSitl(scenario(), tmp_path / "state")
    qgc = sitl.connect("qgc")
    sitl.step(0.5)
    qgc.send(
        ParamSet(
            target_system=1,
            target_component=1,
            param_id="INITIAL_MODE",
            param_value=float(initial),
            param_type=2,
        )
    )
    qgc.send(command(246, 1.0))
    assert acks(qgc.take()) == [(246, ACCEPTED)]
    modes: list[int] = []
    for _ in range(20):
        sitl.step(0.5)
        for beat in messages(qgc.take(), Heartbeat):
            if not modes or modes[-1] != beat.custom_mode:
                modes.append(beat.custom_mode)
    assert modes[-1] == shown, modes
    assert sitl.vehicle.mode == shown
    assert not sitl.vehicle.armed
