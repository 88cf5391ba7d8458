"""The whole vehicle over MAVLink in lockstep: a ground station's view, in simulated time.

Every test drives the real node (vehicle, services, shell, simulated board) through
in-memory links, with the messages a ground station sends, and checks the messages it
gets back. No sockets, no wall clock: ``sitl.step`` advances the world.
"""

from __future__ import annotations

from dataclasses import fields, replace
from pathlib import Path
from typing import Any, TypeVar, cast

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_codec import any_record

from autopilot.mission import MavCmd, MavFrame, Mission, MissionItem
from autopilot.modes import ModeNumber
from autopilot.parameters import ParameterStore
from autopilot.storage import StorageError
from mavlink_bridge.clients.mission_client import MissionDownloader, MissionUploader
from mavlink_bridge.links.tlog import read_tlog
from mavlink_bridge.node.state_dir import StateDir
from mavlink_bridge.wire.codec import Frame
from mavlink_bridge.wire.messages import (
    AutopilotVersion,
    CommandAck,
    CommandLong,
    GlobalPositionInt,
    Heartbeat,
    HomePosition,
    Message,
    MissionAck,
    MissionCount,
    MissionCurrent,
    MissionItemReached,
    MissionRequest,
    ParamRequestList,
    ParamSet,
    ParamValue,
    Statustext,
    SysStatus,
)
from sitl.mavlink_sitl import LockstepSitl, Peer, protocol_device
from sitl.scenario import Scenario, load_scenario
from sitl.scenarios import bundled

GCS_HEARTBEAT = Heartbeat(
    type=6, autopilot=8, base_mode=0, custom_mode=0, system_status=4, mavlink_version=3
)
PREARM_CHECK = 268435456


def scenario(name: str = "square_ideal") -> Scenario:
    return load_scenario(bundled()[name])


def command(cmd: int, *params: float, confirmation: int = 0) -> CommandLong:
    p = (*params, *([0.0] * (7 - len(params))))
    return CommandLong(
        target_system=1,
        target_component=1,
        command=cmd,
        confirmation=confirmation,
        param1=p[0],
        param2=p[1],
        param3=p[2],
        param4=p[3],
        param5=p[4],
        param6=p[5],
        param7=p[6],
    )


M = TypeVar("M", bound=Message)


def messages(frames: list[Frame], kind: type[M]) -> list[M]:
    return [f.message for f in frames if isinstance(f.message, kind)]


def acks(frames: list[Frame]) -> list[tuple[int, int]]:
    return [(m.command, m.result) for m in messages(frames, CommandAck)]


def transfer(sitl: LockstepSitl, peer: Peer, client: MissionUploader | MissionDownloader) -> None:
    """Shuttle a sans-IO mission client through ``peer`` until it is done."""
    for _ in range(2000):
        for out in client.messages_to_send(sitl.now):
            peer.send(out.message)
        for frame in peer.take():
            client.receive(frame, peer.name, sitl.now)
        for out in client.messages_to_send(sitl.now):
            peer.send(out.message)
        if client.done:
            return
        sitl.step(0.02)
        deadline = client.next_deadline()
        if deadline is not None and deadline <= sitl.now:
            client.on_timer(sitl.now)
    raise AssertionError("transfer did not finish")


def ready(sitl: LockstepSitl, peer: Peer, limit_s: float = 30.0) -> None:
    """Step until the vehicle would arm (SYS_STATUS says PREARM_CHECK healthy)."""
    for _ in range(round(limit_s / 0.5)):
        sitl.step(0.5)
        peer.send(GCS_HEARTBEAT)
        status = peer.of_type(SysStatus)
        if status and status[-1].onboard_control_sensors_health & PREARM_CHECK:
            peer.take()
            return
    raise AssertionError("vehicle never became ready to arm")


@pytest.fixture
def sitl(tmp_path: Path) -> LockstepSitl:
    return LockstepSitl(scenario(), tmp_path / "state", tlog=True)


def test_a_ground_station_sees_an_ardupilot_rover_in_manual(sitl: LockstepSitl) -> None:
    qgc = sitl.connect("qgc")
    sitl.step(1.0)
    beats = qgc.of_type(Heartbeat)
    assert beats, "no heartbeat within the first second"
    first = beats[0]
    assert (first.type, first.autopilot) == (10, 3)
    assert first.base_mode & 1
    assert all(f.src_system == 1 and f.src_component == 1 for f in qgc.received)
    assert qgc.received[0].raw[0] == 0xFD  # MAVLink 2 from the first byte
    sitl.step(5.0)
    last = qgc.of_type(Heartbeat)[-1]
    assert last.custom_mode == ModeNumber.MANUAL  # ArduPilot's INITIAL_MODE 0
    assert qgc.of_type(GlobalPositionInt), "no position after 6 s on ideal sensors"


def fly_mission(sitl: LockstepSitl, qgc: Peer) -> list[int]:
    """Arm, AUTO, and step until the mission is complete: the items reported reached."""
    qgc.send(command(400, 1.0))
    frames = qgc.take()
    assert acks(frames) == [(400, 0)]
    # The arming shows in a heartbeat in the same batch as the ACK.
    assert any(m.base_mode & 128 for m in messages(frames, Heartbeat))
    qgc.send(command(300))
    frames = qgc.take()
    assert acks(frames) == [(300, 0)]
    assert messages(frames, Heartbeat)[-1].custom_mode == ModeNumber.AUTO
    reached: list[int] = []
    for _ in range(300):
        sitl.step(1.0)
        qgc.send(GCS_HEARTBEAT)
        frames = qgc.take()
        reached += [m.seq for m in messages(frames, MissionItemReached)]
        current = messages(frames, MissionCurrent)
        if current and current[-1].mission_state == 5:
            return reached
    raise AssertionError("mission never completed")


@pytest.mark.slow
def test_arm_start_and_fly_the_mission_to_the_end(sitl: LockstepSitl) -> None:
    qgc = sitl.connect("qgc")
    ready(sitl, qgc)
    reached = fly_mission(sitl, qgc)
    nav_items = len(sitl.vehicle.mission) - 1
    assert reached == list(range(1, nav_items + 1))
    assert sitl.vehicle.mode == ModeNumber.AUTO  # MIS_DONE_BEHAVE 0: stopped in AUTO


@pytest.mark.slow
def test_a_reached_item_is_told_before_the_mission_current_that_follows_it(
    sitl: LockstepSitl,
) -> None:
    """MAVSDK's mission progress is the last MISSION_CURRENT seq, or a MISSION_ITEM_REACHED
    seq + 1: it only goes forward if each REACHED comes before the MISSION_CURRENT that
    names the item after it, even when a DO item between them is passed in one cycle."""
    qgc = sitl.connect("qgc")
    ready(sitl, qgc)
    home = sitl.vehicle.home_position
    rel = MavFrame.GLOBAL_RELATIVE_ALT
    plan = Mission(
        (
            MissionItem(command=16, frame=0, x=home.lat_deg, y=home.lon_deg, z=home.alt_m),
            MissionItem(command=16, frame=rel, x=home.lat_deg + 1e-4, y=home.lon_deg),
            MissionItem(command=MavCmd.DO_CHANGE_SPEED, frame=2, param1=1.0, param2=2.5),
            MissionItem(command=16, frame=rel, x=home.lat_deg + 1e-4, y=home.lon_deg + 2e-4),
            MissionItem(command=16, frame=rel, x=home.lat_deg, y=home.lon_deg + 2e-4),
        )
    )
    uploader = MissionUploader(plan, 0, 1, 1, sitl.now)
    transfer(sitl, qgc, uploader)
    assert uploader.error is None
    # MISSION_CURRENT every cycle, as a station asking for it fast gets: the cycle an
    # item is reached in always has one.
    qgc.send(command(511, 42.0, 1e6 / 50.0))
    qgc.send(command(400, 1.0))
    qgc.send(command(300))
    assert acks(qgc.take()) == [(511, 0), (400, 0), (300, 0)]
    progress: list[int] = []
    for _ in range(600):
        sitl.step(0.1)
        qgc.send(GCS_HEARTBEAT)
        for frame in qgc.take():
            message = frame.message
            if isinstance(message, MissionItemReached):
                progress.append(message.seq + 1)
            elif isinstance(message, MissionCurrent) and message.mission_state != 5:
                progress.append(message.seq)
        if sitl.vehicle.mission_complete:
            break
    assert sitl.vehicle.mission_complete
    assert progress == sorted(progress), progress
    assert progress[-1] == len(plan)


@pytest.mark.slow
def test_over_the_board_protocol_the_mission_flies_as_with_the_board_in_process(
    tmp_path: Path,
) -> None:
    """The node reaching the simulated board through PROTOCOL.md's messages flies the same
    mission to the same place, and what the board says reaches the ground station."""
    ends = []
    for board_protocol in (False, True):
        device = protocol_device if board_protocol else None
        sitl = LockstepSitl(scenario(), tmp_path / f"state-{board_protocol}", device=device)
        qgc = sitl.connect("qgc")
        sitl.step(1.0)
        board_texts = [m.text for m in qgc.of_type(Statustext) if m.text.startswith("Board:")]
        assert bool(board_texts) == board_protocol, board_texts
        ready(sitl, qgc)
        reached = fly_mission(sitl, qgc)
        assert reached == list(range(1, len(sitl.vehicle.mission)))
        truth = sitl.board.truth()
        ends.append((truth.n_m, truth.e_m, sitl.now))
        assert sitl.board.collisions == 0 and sitl.board.watchdog_trips == 0
    (n0, e0, t0), (n1, e1, t1) = ends
    # Quantisation and 20 Hz wheels change the run a little, not where it ends.
    assert abs(n1 - n0) < 0.5 and abs(e1 - e0) < 0.5 and abs(t1 - t0) <= 2.0


def test_arming_too_early_is_refused_with_a_prearm_text(sitl: LockstepSitl) -> None:
    qgc = sitl.connect("qgc")
    qgc.send(command(400, 1.0))
    frames = qgc.take()
    assert acks(frames) == [(400, 4)]
    texts = messages(frames, Statustext)
    assert texts and texts[0].text.startswith("PreArm:") and texts[0].severity == 2
    assert not sitl.vehicle.armed


def test_autopilot_version_answers_request_message_after_its_ack(sitl: LockstepSitl) -> None:
    mavsdk = sitl.connect("mavsdk", 245, 190)
    sitl.step(0.1)
    mavsdk.take()
    mavsdk.send(command(512, 148.0))
    frames = mavsdk.take()
    kinds = [
        type(f.message) for f in frames if isinstance(f.message, CommandAck | AutopilotVersion)
    ]
    assert kinds == [CommandAck, AutopilotVersion]
    ack = messages(frames, CommandAck)[0]
    assert (ack.target_system, ack.target_component, ack.result) == (245, 190, 0)
    version = messages(frames, AutopilotVersion)[0]
    caps = version.capabilities
    assert caps & 4 and caps & 8 and caps & 8192 and caps & 131072
    assert caps & 32  # MAVLink FTP, read-only as ArduPilot's
    assert not caps & 4096  # no compass calibration
    assert version.flight_sw_version >> 24 == 4


def test_an_unknown_command_is_unsupported_at_once(sitl: LockstepSitl) -> None:
    qgc = sitl.connect("qgc")
    qgc.send(command(241))  # calibration
    assert acks(qgc.take()) == [(241, 3)]


def test_uploads_and_parameters_survive_a_restart_and_a_bad_upload_changes_nothing(
    tmp_path: Path,
) -> None:
    state = tmp_path / "state"
    sitl = LockstepSitl(scenario(), state)
    qgc = sitl.connect("qgc")
    sitl.step(0.1)
    home = sitl.node.home_geo()
    plan = Mission.from_items(
        [
            MissionItem(command=16, frame=0, x=home.lat_deg, y=home.lon_deg, z=home.alt_m),
            MissionItem(
                command=16,
                frame=MavFrame.GLOBAL_RELATIVE_ALT,
                x=home.lat_deg + 1e-4,
                y=home.lon_deg,
            ),
        ]
    )
    uploader = MissionUploader(plan, 0, 1, 1, sitl.now)
    transfer(sitl, qgc, uploader)
    assert uploader.error is None
    qgc.send(
        ParamSet(
            target_system=1, target_component=1, param_id="WP_RADIUS", param_value=3.5, param_type=9
        )
    )
    echo = messages(qgc.take(), ParamValue)
    assert echo and echo[-1].param_value == 3.5
    sitl.step(0.3)
    stored = (state / "mission.waypoints").read_text()
    qgc.take()  # the telemetry of those 0.3 s

    # A bad upload: an unsupported frame, refused with ACK 2; the stored mission stays.
    qgc.send(MissionCount(target_system=1, target_component=1, count=2, mission_type=0))
    bad = replace(plan.items[1], frame=99)
    from mavlink_bridge.services.mission_service import item_to_wire

    qgc.send(
        item_to_wire(
            plan.items[0], seq=0, mission_type=0, current=False, target_system=1, target_component=1
        )
    )
    qgc.send(
        replace(
            item_to_wire(
                bad, seq=1, mission_type=0, current=False, target_system=1, target_component=1
            )
        )
    )
    results = [m.type for m in messages(qgc.take(), MissionAck)]
    assert results == [2]
    sitl.step(0.1)
    assert (state / "mission.waypoints").read_text() == stored
    sitl.close()

    again = LockstepSitl(scenario(), state)
    assert again.vehicle.params["WP_RADIUS"] == 3.5
    assert again.node.plan(0) == plan
    assert again.vehicle.mission == plan
    peer = again.connect("qgc")
    downloader = MissionDownloader(0, 1, 1, again.now)
    transfer(again, peer, downloader)
    assert downloader.result is not None
    assert downloader.result.items[1] == plan.items[1]


def test_a_second_ground_station_sees_the_first_ones_heartbeats(sitl: LockstepSitl) -> None:
    qgc = sitl.connect("qgc", 255, 190)
    mavproxy = sitl.connect("mavproxy", 255, 230)
    mavproxy.send(GCS_HEARTBEAT)  # routers forward to links where someone was heard
    qgc.send(GCS_HEARTBEAT)
    forwarded = [f for f in mavproxy.take() if f.src_component == 190]
    assert [type(f.message) for f in forwarded] == [Heartbeat]


def test_malformed_bytes_are_counted_and_the_vehicle_keeps_answering(sitl: LockstepSitl) -> None:
    qgc = sitl.connect("qgc")
    good = qgc.codec.encode(command(241))
    corrupted = bytearray(good)
    corrupted[-1] ^= 0xFF
    sitl.shell.data_in("qgc", bytes(corrupted) + b"\xfd\x09garbage" + bytes(300), sitl.now)
    qgc.send(command(241))
    assert acks(qgc.take()) == [(241, 3)]
    assert sitl.shell.codec_stats("qgc").bad_crc >= 1


def test_gcs_heartbeat_loss_triggers_the_failsafe_when_enabled(sitl: LockstepSitl) -> None:
    qgc = sitl.connect("qgc")
    qgc.send(
        ParamSet(
            target_system=1,
            target_component=1,
            param_id="FS_GCS_ENABLE",
            param_value=1.0,
            param_type=2,
        )
    )
    ready(sitl, qgc)
    qgc.send(command(400, 1.0))
    qgc.send(command(300))
    assert sitl.vehicle.mode is ModeNumber.AUTO
    qgc.take()
    sitl.step(6.0)  # no heartbeats from the ground station any more
    texts = [m.text for m in qgc.of_type(Statustext)]
    assert any("GCS" in t for t in texts), texts
    assert sitl.vehicle.mode.name == "HOLD"  # (mypy narrowed the mode above)
    assert qgc.of_type(Heartbeat)[-1].system_status == 5


def test_every_frame_in_and_out_is_in_the_tlog(sitl: LockstepSitl) -> None:
    qgc = sitl.connect("qgc")
    qgc.send(GCS_HEARTBEAT)
    sitl.step(1.0)
    sent = len(qgc.received)
    sitl.close()
    assert sitl.state is not None
    records = read_tlog(sitl.state.logs / "lockstep.tlog")
    assert len(records) == sent + 1
    stamps = [stamp for stamp, _ in records]
    assert stamps == sorted(stamps)


def test_a_fence_the_vehicle_cannot_use_is_refused_on_the_wire(sitl: LockstepSitl) -> None:
    qgc = sitl.connect("qgc")
    home = sitl.node.home_geo()
    two_vertices = Mission.from_items(
        [
            MissionItem(
                command=MavCmd.NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                frame=0,
                param1=2.0,
                x=home.lat_deg,
                y=home.lon_deg,
            ),
            MissionItem(
                command=MavCmd.NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                frame=0,
                param1=2.0,
                x=home.lat_deg + 1e-3,
                y=home.lon_deg,
            ),
        ]
    )
    uploader = MissionUploader(two_vertices, 1, 1, 1, sitl.now)
    transfer(sitl, qgc, uploader)
    assert uploader.error is not None
    assert sitl.node.plan(1) == Mission()


def test_a_change_acknowledged_just_before_the_shell_closes_is_still_saved(
    tmp_path: Path,
) -> None:
    # rover sitl stopped (Ctrl-C) right after a final MISSION_ACK or a PARAM_SET echo,
    # before the next control cycle: the change was acknowledged, so it must be on disk.
    state = tmp_path / "state"
    sitl = LockstepSitl(scenario(), state)
    qgc = sitl.connect("qgc")
    sitl.step(0.1)
    home = sitl.node.home_geo()
    plan = Mission.from_items(
        [
            MissionItem(command=16, frame=0, x=home.lat_deg, y=home.lon_deg, z=home.alt_m),
            MissionItem(command=16, frame=3, x=home.lat_deg + 2e-4, y=home.lon_deg),
        ]
    )
    uploader = MissionUploader(plan, 0, 1, 1, sitl.now)
    for _ in range(10):  # no sitl.step: every reply comes straight from data_in
        for out in uploader.messages_to_send(sitl.now):
            qgc.send(out.message)
        for frame in qgc.take():
            uploader.receive(frame, qgc.name, sitl.now)
    assert uploader.done and uploader.error is None
    qgc.send(
        ParamSet(
            target_system=1, target_component=1, param_id="WP_RADIUS", param_value=4.5, param_type=9
        )
    )
    assert messages(qgc.take(), ParamValue)[-1].param_value == 4.5
    sitl.close()

    again = LockstepSitl(scenario(), state)
    assert again.vehicle.params["WP_RADIUS"] == 4.5
    assert again.node.plan(0).items[1] == plan.items[1]


def test_a_change_is_on_disk_before_its_acknowledgement_goes_out(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # A crash between the two must never lose what the ground station was told is kept.
    sitl = LockstepSitl(scenario(), tmp_path / "state")
    qgc = sitl.connect("qgc")
    sitl.step(0.1)
    state = sitl.state
    assert state is not None
    seen_at_save: list[int] = []
    store_params = state.store_params

    def storing(store: Any) -> None:
        seen_at_save.append(sum(1 for m in qgc.of_type(ParamValue) if m.param_id == "WP_RADIUS"))
        store_params(store)

    monkeypatch.setattr(state, "store_params", storing)
    qgc.take()
    qgc.send(
        ParamSet(
            target_system=1, target_component=1, param_id="WP_RADIUS", param_value=4.5, param_type=9
        )
    )
    assert seen_at_save == [0]  # stored while the echo had not gone out
    assert messages(qgc.take(), ParamValue)[-1].param_value == 4.5
    sitl.close()


class FlakyPort:
    """The state directory as the node's storage port, failing while ``failing``."""

    def __init__(self, state: StateDir) -> None:
        self.state = state
        self.failing = False

    def store_params(self, store: ParameterStore) -> None:
        if self.failing:
            raise StorageError("Read-only file system")
        self.state.store_params(store)

    def store_plan(self, mission_type: int, plan: Mission) -> None:
        if self.failing:
            raise StorageError("Read-only file system")
        self.state.store_plan(mission_type, plan)


def set_radius(value: float) -> ParamSet:
    return ParamSet(
        target_system=1, target_component=1, param_id="WP_RADIUS", param_value=value, param_type=9
    )


LOGGING = 16777216


def test_a_change_that_cannot_be_stored_is_refused_and_shows_in_the_health(
    tmp_path: Path,
) -> None:
    sitl = LockstepSitl(scenario(), tmp_path / "state")
    assert sitl.state is not None
    port = FlakyPort(sitl.state)
    sitl.node.use_storage(port)
    qgc = sitl.connect("qgc")
    ready(sitl, qgc)
    sitl.step(1.5)
    status = qgc.of_type(SysStatus)[-1]
    assert status.onboard_control_sensors_present & LOGGING
    assert status.onboard_control_sensors_health & LOGGING
    qgc.send(set_radius(3.0))  # stored: acknowledged
    port.failing = True
    qgc.send(set_radius(4.5))
    frames = qgc.take()
    assert messages(frames, ParamValue)[-1].param_value == 3.0  # the echo says what is kept
    texts = [m.text for m in messages(frames, Statustext)]
    assert "WP_RADIUS not stored: Read-only file system" in texts
    assert sitl.vehicle.params["WP_RADIUS"] == 3.0
    # An upload: refused with MAV_MISSION_ERROR, the vehicle's mission untouched.
    before = sitl.vehicle.mission
    home = sitl.node.home_geo()
    plan = Mission.from_items(
        [
            MissionItem(command=16, frame=0, x=home.lat_deg, y=home.lon_deg, z=home.alt_m),
            MissionItem(command=16, frame=3, x=home.lat_deg + 2e-4, y=home.lon_deg),
        ]
    )
    uploader = MissionUploader(plan, 0, 1, 1, sitl.now)
    transfer(sitl, qgc, uploader)
    assert uploader.error is not None and "ERROR" in uploader.error
    assert sitl.vehicle.mission == before
    # Health: a pre-arm failure and SYS_STATUS LOGGING (and PREARM_CHECK) unhealthy.
    sitl.step(1.5)
    status = qgc.of_type(SysStatus)[-1]
    assert not status.onboard_control_sensors_health & LOGGING
    assert not status.onboard_control_sensors_health & PREARM_CHECK
    assert sitl.vehicle.prearm_failure() == "Storage failed: Read-only file system"
    qgc.take()
    qgc.send(command(400, 1.0))
    frames = qgc.take()
    assert acks(frames) == [(400, 4)]
    assert "PreArm: Storage failed: Read-only file system" in [
        m.text for m in messages(frames, Statustext)
    ]
    # Parameter reset and write (PREFLIGHT_STORAGE) are refused the same way.
    qgc.send(command(245, 2.0))
    assert acks(qgc.take()) == [(245, 4)]
    assert sitl.vehicle.params["WP_RADIUS"] == 3.0
    # A store that succeeds again clears the fault.
    port.failing = False
    qgc.send(set_radius(5.0))
    sitl.step(1.5)
    assert qgc.of_type(SysStatus)[-1].onboard_control_sensors_health & LOGGING
    assert sitl.vehicle.prearm_failure() is None
    again = LockstepSitl(scenario(), tmp_path / "state")
    assert again.vehicle.params["WP_RADIUS"] == 5.0
    assert again.vehicle.mission == before


def test_a_speed_above_the_frames_top_is_refused_at_upload_naming_the_item(
    sitl: LockstepSitl,
) -> None:
    qgc = sitl.connect("qgc")
    sitl.step(0.1)
    home = sitl.node.home_geo()
    plan = Mission.from_items(
        [
            MissionItem(command=16, frame=0, x=home.lat_deg, y=home.lon_deg, z=home.alt_m),
            MissionItem(command=16, frame=3, x=home.lat_deg + 2e-4, y=home.lon_deg),
            MissionItem(command=178, frame=2, param1=1.0, param2=1e30),
        ]
    )
    before = sitl.vehicle.mission
    uploader = MissionUploader(plan, 0, 1, 1, sitl.now)
    transfer(sitl, qgc, uploader)
    top = sitl.vehicle.model.speed_max_mps
    assert uploader.error is not None and "INVALID_PARAM2" in uploader.error
    assert f"Mission item 2: speed 1e+30 above the top {top:g} m/s" in uploader.error
    assert sitl.vehicle.mission == before


def test_sys_status_reports_the_geofence_healthy_when_there_is_no_breach(
    sitl: LockstepSitl,
) -> None:
    # As ArduPilot: without the bit MAVProxy prints "fence breach" as soon as it connects.
    qgc = sitl.connect("qgc")
    sitl.step(2.0)
    status = qgc.of_type(SysStatus)[-1]
    geofence = 1048576
    assert status.onboard_control_sensors_health & geofence
    assert not status.onboard_control_sensors_present & geofence  # no fence loaded


def test_a_commanded_reboot_starts_a_new_vehicle_from_the_stored_state(
    sitl: LockstepSitl,
) -> None:
    qgc = sitl.connect("qgc")
    sitl.step(0.5)
    old_vehicle = sitl.vehicle
    qgc.send(
        ParamSet(
            target_system=1,
            target_component=1,
            param_id="MAV_SYSID",
            param_value=7.0,
            param_type=4,
        )
    )
    qgc.send(command(246, 1.0))
    frames = qgc.take()
    assert acks(frames) == [(246, 0)]
    assert all(f.src_system == 1 for f in frames)  # the ACK comes from the old system id
    sitl.step(1.5)
    assert sitl.vehicle is not old_vehicle
    beats = [f for f in qgc.take() if isinstance(f.message, Heartbeat)]
    assert beats and beats[-1].src_system == 7  # MAV_SYSID took effect at the reboot
    assert sitl.vehicle.params["MAV_SYSID"] == 7
    assert sitl.vehicle.mission == old_vehicle.mission


def test_a_rebooted_node_keeps_the_links_room_for_its_log_downloads(sitl: LockstepSitl) -> None:
    def room(link: str) -> int:
        return 4096

    sitl.shell.attach(lambda link, data: True, lambda now: 0, room=room)
    assert sitl.node.log_service.room is room
    old_node = sitl.node
    qgc = sitl.connect("qgc")
    qgc.send(command(246, 1.0))
    sitl.step(1.5)
    assert sitl.node is not old_node
    assert sitl.node.log_service.room is room


def test_a_reboot_is_refused_while_armed(sitl: LockstepSitl) -> None:
    qgc = sitl.connect("qgc")
    ready(sitl, qgc)
    qgc.send(command(400, 1.0))
    qgc.take()
    qgc.send(command(246, 1.0))
    assert acks(qgc.take()) == [(246, 4)]
    sitl.step(0.1)
    assert sitl.vehicle.armed


def test_do_set_home_moves_home_and_home_position_follows_at_once(sitl: LockstepSitl) -> None:
    qgc = sitl.connect("qgc")
    sitl.step(1.0)
    home = sitl.node.home_geo()
    qgc.take()
    qgc.send(command(179, 0.0, 0.0, 0.0, 0.0, home.lat_deg + 1e-4, home.lon_deg, home.alt_m))
    assert acks(qgc.take()) == [(179, 0)]
    sitl.step(0.02)  # the next cycle's snapshot carries the new home
    positions = messages(qgc.take(), HomePosition)
    assert positions, "HOME_POSITION not sent at once after DO_SET_HOME"
    # COMMAND_LONG carries degrees as float32: about 4e-6 degrees apart near 41 degrees.
    assert abs(positions[0].latitude - round((home.lat_deg + 1e-4) * 1e7)) <= 40
    assert abs(positions[0].latitude - round(home.lat_deg * 1e7)) > 900


_FUZZ_SITL: list[LockstepSitl] = []


def _addressed_to_vehicle(message: Message) -> Message:
    """Half the time, aim a random record at the vehicle so the handlers run."""
    names = {f.name for f in fields(message)}
    changes = {n: 1 for n in ("target_system", "target_component") if n in names}
    if not changes:
        return message
    aimed: Message = replace(cast(Any, message), **changes)
    return aimed


@pytest.mark.slow
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.lists(
        st.tuples(any_record, st.booleans(), st.booleans()),
        min_size=1,
        max_size=25,
    )
)
def test_arbitrary_messages_never_crash_the_vehicle_and_it_keeps_answering(
    script: list[tuple[Message, bool, bool]],
) -> None:
    if not _FUZZ_SITL:
        _FUZZ_SITL.append(LockstepSitl(scenario()))
    sitl = _FUZZ_SITL[0]
    gcs = sitl.connect("fuzz")
    for message, aim, step in script:
        try:
            wire = gcs.codec.encode(_addressed_to_vehicle(message) if aim else message)
        except ValueError:
            continue  # a record the wire cannot carry (e.g. a NaN in an int field)
        sitl.shell.data_in("fuzz", wire, sitl.now)
        if step:
            sitl.step(0.02)
    gcs.take()
    gcs.send(command(512, 148.0))
    assert [type(m) for m in messages(gcs.take(), AutopilotVersion)] == [AutopilotVersion]


def test_protocol_output_due_at_its_own_deadlines_goes_out_while_nothing_arrives(
    sitl: LockstepSitl,
) -> None:
    """The node asks the protocol services only when stirred or due: a parameter
    download paced over many cycles and an upload's repeated request both go on with
    no frame arriving after the request."""
    qgc = sitl.connect("qgc")
    sitl.step(1.0)
    qgc.take()
    qgc.send(ParamRequestList(target_system=1, target_component=1))
    sitl.step(10.0)
    values = qgc.of_type(ParamValue)
    count = len(sitl.shell.node.params.as_dict())
    assert count > 100  # many bursts, far more than one cycle's
    assert len({v.param_index for v in values}) == count == values[0].param_count
    qgc.take()
    qgc.send(MissionCount(target_system=1, target_component=1, count=3, mission_type=0))
    first = qgc.of_type(MissionRequest)
    qgc.take()
    sitl.step(10.0)  # never answered: the vehicle asks again at its retry deadlines
    again = qgc.of_type(MissionRequest)
    assert [m.seq for m in first] == [0]
    assert sum(1 for m in again if m.seq == 0) >= 2
