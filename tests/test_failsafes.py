"""Failsafes: GCS heartbeat loss, board link loss, the guided setpoint watchdog, dead
reckoning, the EKF failsafe and the battery failsafe, with their status texts and arming
checks, first on the vehicle, then each failsafe module alone. Simulated time only: a
loss is a message not delivered while ``now`` moves on.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from conftest import ORIGIN
from samples import gps_fix, level_imu

from autopilot.arming import battery_prearm_failure
from autopilot.executor import DriveTo, HoldAt
from autopilot.failsafes import Action, BatteryLevel, Do, FailsafeAction, Failsafes
from autopilot.failsafes.battery import BatteryConfig, BatteryFailsafe, BatteryInputs
from autopilot.failsafes.board_link import BoardLinkConfig, BoardLinkFailsafe, BoardLinkInputs
from autopilot.failsafes.dead_reckoning import (
    DeadReckoningConfig,
    DeadReckoningFailsafe,
    DeadReckoningInputs,
)
from autopilot.failsafes.ekf_check import EkfCheck, EkfCheckConfig, EkfCheckInputs
from autopilot.failsafes.fence import FenceConfig, FenceFailsafe, FenceInputs
from autopilot.failsafes.ground_station import (
    GroundStationConfig,
    GroundStationFailsafe,
    GroundStationInputs,
)
from autopilot.failsafes.guided import GuidedWatchdog, GuidedWatchdogConfig, GuidedWatchdogInputs
from autopilot.fence import Fence
from autopilot.geodesy import LocalFrame
from autopilot.mavlink_enums import MavSeverity
from autopilot.messages import BatterySample, SensorSample
from autopilot.mission import MavCmd, Mission, MissionItem, home_item
from autopilot.modes import ModeNumber
from autopilot.parameters import ParameterStore, default_store
from autopilot.tracker import Pose2D
from autopilot.vehicle import (
    ArmingRefusedError,
    CommandRefusedError,
    Severity,
    StatusText,
    Vehicle,
    VehicleOutput,
)
from autopilot.vehicle_model import DifferentialDrive
from sitl.board import SimulatedBoard
from sitl.sensors import PROFILES
from sitl.world import World

FRAME = LocalFrame(ORIGIN)
MODEL = DifferentialDrive()
GCS = 255
DT = 0.1


def wp(n: float, e: float) -> MissionItem:
    lat, lon, _ = FRAME.to_geodetic(n, e, 0.0)
    return MissionItem(command=MavCmd.NAV_WAYPOINT, x=lat, y=lon)


MISSION = Mission.from_items(
    (home_item(ORIGIN.lat_deg, ORIGIN.lon_deg, 0.0), wp(50.0, 0.0), wp(50.0, 50.0))
)


class Bench:
    """A vehicle that stands still, fed a compass sample and a GPS fix every cycle.

    ``board`` and ``gps`` switch the samples off; ``gcs_every_s`` sends MAV_GCS_SYSID's
    heartbeats (None: none). Each cycle's (time, output) is kept in ``log``.
    """

    def __init__(self, m: Mission | None = MISSION, /, **params: float) -> None:
        store = default_store()
        for name, value in params.items():
            store.set(name, value)
        self.vehicle = Vehicle(MODEL, ORIGIN, store, m)
        self.now = 0.0
        self.board = True
        self.gps = True
        self.gcs_every_s: float | None = None
        self.gcs_sysid = GCS
        #: The battery measurement fed every cycle (None: none).
        self.volts: float | None = None
        self.used_mah = 0.0
        self.texts: list[StatusText] = []
        self.log: list[tuple[float, VehicleOutput]] = []
        self._cycle = 0
        self._feed()
        self.vehicle.step(0.0)

    def _feed(self) -> None:
        t = self.now
        if self.board:
            samples: list[SensorSample] = [level_imu(t)]
            if self.gps:
                samples.append(gps_fix(FRAME, t))
            self.vehicle.handle_samples(samples)
        if self.volts is not None:
            self.vehicle.handle_battery(
                BatterySample(
                    time_s=t,
                    voltage_v=self.volts,
                    current_a=2.0,
                    consumed_mah=self.used_mah,
                    remaining_pct=None,
                )
            )
        every = self.gcs_every_s
        if every is not None and self._cycle % max(1, round(every / DT)) == 0:
            self.vehicle.note_gcs_heartbeat(self.gcs_sysid, t)

    def run_until(self, t: float) -> None:
        while self.now < t - 1e-9:
            self._cycle += 1
            self.now = round(self._cycle * DT, 9)
            self._feed()
            out = self.vehicle.step(self.now)
            self.log.append((self.now, out))
            self.texts.extend(self.vehicle.take_status_texts())

    def modes(self, start: float, end: float) -> set[ModeNumber]:
        return {out.mode for t, out in self.log if start <= t < end}

    def said(self, words: str) -> list[StatusText]:
        return [t for t in self.texts if words in t.text]

    def start(self, mode: ModeNumber = ModeNumber.AUTO) -> None:
        self.vehicle.set_mode(mode, self.now)
        self.vehicle.arm(self.now)


# -- GCS heartbeat loss --------------------------------------------------------------------------


def heard_once_at_1s(**params: float) -> Bench:
    """Armed in AUTO, GCS failsafe on, one heartbeat at 1 s and then silence."""
    b = Bench(**{"FS_GCS_ENABLE": 1, **params})
    b.start()
    b.run_until(1.0)
    b.vehicle.note_gcs_heartbeat(GCS, 1.0)
    return b


def test_gcs_failsafe_fires_once_at_the_timeout() -> None:
    b = heard_once_at_1s()
    b.run_until(20.0)
    deadline = 1.0 + 5.0  # FS_GCS_TIMEOUT's default
    assert b.modes(0.0, deadline + 1e-6) == {ModeNumber.AUTO}
    assert b.modes(deadline + DT, 20.0) == {ModeNumber.HOLD}  # FS_ACTION's default
    said = b.said("GCS")
    assert [(t.severity, t.text) for t in said] == [
        (Severity.CRITICAL, "Failsafe: GCS heartbeat lost, HOLD")
    ]
    assert deadline < said[0].time_s <= deadline + DT + 1e-9
    assert b.vehicle.failsafe_active
    assert b.vehicle.active_failsafes == ("gcs",)
    assert b.vehicle.armed  # a failsafe does not disarm


def test_no_gcs_failsafe_before_a_heartbeat_was_ever_heard() -> None:
    b = Bench(FS_GCS_ENABLE=1)
    b.start()
    b.run_until(60.0)
    assert b.modes(0.0, 60.0) == {ModeNumber.AUTO}
    assert b.said("Failsafe") == []
    assert not b.vehicle.failsafe_active


def test_no_gcs_failsafe_when_disabled() -> None:
    b = heard_once_at_1s(FS_GCS_ENABLE=0)
    b.run_until(20.0)
    assert b.modes(0.0, 20.0) == {ModeNumber.AUTO}
    assert b.said("Failsafe") == []


def test_no_gcs_failsafe_while_disarmed_and_at_once_when_armed() -> None:
    b = Bench(FS_GCS_ENABLE=1)
    b.vehicle.set_mode(ModeNumber.AUTO, 0.0)
    b.vehicle.note_gcs_heartbeat(GCS, 0.0)
    b.run_until(10.0)
    assert b.modes(0.0, 10.0) == {ModeNumber.AUTO}
    assert b.said("Failsafe") == []
    assert not b.vehicle.failsafe_active
    b.vehicle.arm(b.now)
    b.run_until(10.0 + DT)
    assert b.vehicle.mode == ModeNumber.HOLD
    assert len(b.said("GCS heartbeat lost")) == 1


def test_only_sysid_mygcs_heartbeats_count() -> None:
    b = heard_once_at_1s()
    b.gcs_every_s = 1.0
    b.gcs_sysid = 200  # another ground station keeps talking
    b.run_until(20.0)
    assert b.vehicle.mode == ModeNumber.HOLD
    assert len(b.said("GCS heartbeat lost")) == 1
    watched = Bench(FS_GCS_ENABLE=1, MAV_GCS_SYSID=200)
    watched.start()
    watched.gcs_every_s = 1.0
    watched.gcs_sysid = 200
    watched.run_until(20.0)
    assert watched.modes(0.0, 20.0) == {ModeNumber.AUTO}
    assert watched.said("Failsafe") == []


def test_heartbeats_keep_the_gcs_failsafe_off() -> None:
    b = Bench(FS_GCS_ENABLE=1, FS_GCS_TIMEOUT=2.0)
    b.start()
    b.gcs_every_s = 1.0
    b.run_until(30.0)
    assert b.modes(0.0, 30.0) == {ModeNumber.AUTO}
    assert b.said("Failsafe") == []


@pytest.mark.parametrize(
    ("action", "points", "mode", "text"),
    [
        (0, 300, ModeNumber.AUTO, "Failsafe: GCS heartbeat lost"),
        (1, 300, ModeNumber.RTL, "Failsafe: GCS heartbeat lost, RTL"),
        (2, 300, ModeNumber.HOLD, "Failsafe: GCS heartbeat lost, HOLD"),
        (3, 300, ModeNumber.SMART_RTL, "Failsafe: GCS heartbeat lost, SMART_RTL"),
        (4, 300, ModeNumber.SMART_RTL, "Failsafe: GCS heartbeat lost, SMART_RTL"),
        (3, 0, ModeNumber.RTL, "Failsafe: GCS heartbeat lost, RTL"),  # no SmartRTL path: RTL
        (4, 0, ModeNumber.HOLD, "Failsafe: GCS heartbeat lost, HOLD"),  # no SmartRTL path: HOLD
    ],
)
def test_fs_action(action: int, points: int, mode: ModeNumber, text: str) -> None:
    b = heard_once_at_1s(FS_ACTION=action, SRTL_POINTS=points)
    b.run_until(10.0)
    assert b.vehicle.mode == mode
    assert [t.text for t in b.said("GCS")] == [text]
    assert b.vehicle.failsafe_active  # even when it only reports


def test_rtl_without_a_position_falls_back_to_hold() -> None:
    b = Bench(FS_GCS_ENABLE=1, FS_ACTION=1, FS_DR_TIMEOUT=1.0)
    b.start(ModeNumber.MANUAL)  # a mode that needs no position
    b.run_until(1.0)
    b.vehicle.note_gcs_heartbeat(GCS, 1.0)
    b.gps = False  # the position goes stale a second later
    b.run_until(10.0)
    assert not b.vehicle.position_valid
    assert b.vehicle.mode == ModeNumber.HOLD
    assert [t.text for t in b.said("GCS")] == ["Failsafe: GCS heartbeat lost, HOLD"]


def test_gcs_failsafe_clears_when_heartbeats_return_and_keeps_the_mode() -> None:
    b = heard_once_at_1s(FS_ACTION=1)
    b.run_until(10.0)
    assert b.vehicle.mode == ModeNumber.RTL
    b.vehicle.note_gcs_heartbeat(GCS, b.now)
    b.gcs_every_s = 1.0
    b.run_until(15.0)
    assert b.vehicle.mode == ModeNumber.RTL  # not restored to AUTO
    assert not b.vehicle.failsafe_active
    cleared = b.said("restored")
    assert [(t.severity, t.text) for t in cleared] == [
        (Severity.INFO, "Failsafe cleared: GCS heartbeat restored")
    ]
    assert cleared[0].time_s == pytest.approx(10.0 + DT)  # the next cycle
    # A second loss is a second failsafe.
    b.gcs_every_s = None
    b.vehicle.set_mode(ModeNumber.AUTO, b.now)
    b.run_until(30.0)
    assert b.vehicle.mode == ModeNumber.RTL
    assert len(b.said("GCS heartbeat lost")) == 2


def test_fs_gcs_enable_2_continues_in_auto_only() -> None:
    b = heard_once_at_1s(FS_GCS_ENABLE=2)
    b.run_until(20.0)
    assert b.modes(0.0, 20.0) == {ModeNumber.AUTO}
    assert [(t.severity, t.text) for t in b.said("GCS")] == [
        (Severity.CRITICAL, "Failsafe: GCS heartbeat lost, continuing AUTO")
    ]
    assert b.vehicle.failsafe_active
    guided = Bench(FS_GCS_ENABLE=2)
    guided.start(ModeNumber.GUIDED)
    guided.vehicle.note_gcs_heartbeat(GCS, 0.0)
    guided.run_until(10.0)
    assert guided.vehicle.mode == ModeNumber.HOLD


def test_bad_gcs_heartbeats_are_counted_and_ignored() -> None:
    b = Bench(FS_GCS_ENABLE=1)
    b.start()
    v = b.vehicle
    for sysid, t in ((0, 1.0), (256, 1.0), (-3, 1.0), (GCS, math.nan), (GCS, math.inf)):
        v.note_gcs_heartbeat(sysid, t)
    assert v.ignored_gcs_heartbeats == 5
    b.run_until(20.0)  # none of them counts as "heard"
    assert b.said("Failsafe") == []


# -- board link loss -------------------------------------------------------------------------------


def test_board_link_loss_holds_once_and_clears() -> None:
    b = Bench()
    b.start()
    b.run_until(2.0)
    b.board = False  # the last samples arrived at 2.0
    b.run_until(5.0)
    deadline = 2.0 + 1.0  # FS_BOARD_TIMEOUT's default
    assert b.modes(0.0, deadline + 1e-6) == {ModeNumber.AUTO}
    assert b.modes(deadline + DT, 5.0) == {ModeNumber.HOLD}
    lost = b.said("board link lost")
    assert [(t.severity, t.text) for t in lost] == [
        (Severity.CRITICAL, "Failsafe: board link lost, HOLD")
    ]
    assert deadline < lost[0].time_s <= deadline + DT + 1e-9
    assert b.vehicle.active_failsafes[0] == "board"
    b.board = True
    b.run_until(6.0)
    assert [t.text for t in b.said("board link restored")] == [
        "Failsafe cleared: board link restored"
    ]
    assert b.vehicle.mode == ModeNumber.HOLD  # not restored
    assert not b.vehicle.failsafe_active


def test_a_silent_board_holds_the_last_command_instead_of_speeding_up() -> None:
    # The estimate stands still without samples; a tracker run on it would speed up to
    # catch its reference. The command made on the last fresh pose holds instead.
    b = Bench()
    b.start()
    b.run_until(1.0)
    fresh = b.log[-1][1]
    assert 0.0 < fresh.speed_cmd_mps < MODEL.speed_max_mps
    b.board = False
    b.run_until(1.8)  # still short of FS_BOARD_TIMEOUT
    silent = [out for t, out in b.log if 1.0 < t < 1.8]
    assert silent and all(out.mode == ModeNumber.AUTO for out in silent)
    assert {(o.speed_cmd_mps, o.yaw_rate_cmd_radps) for o in silent} == {
        (fresh.speed_cmd_mps, fresh.yaw_rate_cmd_radps)
    }
    b.board = True
    b.run_until(2.0)
    assert b.log[-1][1].speed_cmd_mps > fresh.speed_cmd_mps  # the tracker runs again


def test_board_link_loss_while_disarmed_is_reported_without_a_mode_change() -> None:
    b = Bench()
    b.vehicle.set_mode(ModeNumber.AUTO, 0.0)
    b.run_until(1.0)
    b.board = False
    b.run_until(3.0)
    assert b.vehicle.mode == ModeNumber.AUTO
    assert [t.text for t in b.said("board")] == ["Failsafe: board link lost"]
    assert b.vehicle.failsafe_active


def test_arming_needs_a_live_board() -> None:
    v = Vehicle(MODEL, ORIGIN)
    with pytest.raises(ArmingRefusedError, match=r"^PreArm: Board not connected$"):
        v.arm(0.0)
    b = Bench()
    b.run_until(1.0)
    b.vehicle.arm(b.now)
    b.vehicle.disarm(b.now)
    b.board = False
    b.run_until(2.0)
    b.vehicle.arm(b.now)  # a second without samples: not lost yet
    b.vehicle.disarm(b.now)
    b.run_until(2.5)
    with pytest.raises(ArmingRefusedError, match=r"^PreArm: Board link lost$"):
        b.vehicle.arm(b.now)
    # Checked at the time of the request, before the next cycle notices anything.
    late = Bench()
    late.run_until(1.0)
    with pytest.raises(ArmingRefusedError, match="Board link lost"):
        late.vehicle.arm(3.0)
    b.board = True
    b.run_until(3.0)
    b.vehicle.arm(b.now)
    assert b.vehicle.armed


def test_the_board_link_time_can_be_given() -> None:
    v = Vehicle(MODEL, ORIGIN)
    v.handle_samples([gps_fix(FRAME, 0.0), level_imu(0.0)])
    v.handle_samples([level_imu(0.0)], now=5.0)  # stamped by the board, received at 5.0
    v.step(5.5)
    assert not v.failsafe_active
    v.handle_samples([], now=7.0)  # nothing arrived: the link is not proven alive
    v.step(7.0)
    assert v.active_failsafes == ("board",)


# -- the guided watchdog --------------------------------------------------------------------------


def guided(streamed: bool) -> Bench:
    b = Bench(None)
    b.start(ModeNumber.GUIDED)
    b.vehicle.set_guided_target(30.0, 0.0, b.now, streamed=streamed)
    return b


def test_a_streamed_target_not_refreshed_stops_the_vehicle() -> None:
    b = guided(streamed=True)
    v = b.vehicle
    for k in range(1, 21):  # refreshed every 0.5 s for 10 s
        b.run_until(0.5 * k)
        v.set_guided_target(30.0, 0.0, b.now, streamed=True)
    assert isinstance(v._directive, DriveTo)
    assert b.said("timeout") == []
    b.run_until(10.0 + 1.0)  # GUID_TIMEOUT's default: still within it
    assert v.guided_target_ne_m == (30.0, 0.0)
    b.run_until(13.0)
    assert v.guided_target_ne_m is None
    assert isinstance(v._directive, HoldAt)
    assert all(out.speed_cmd_mps == 0.0 for t, out in b.log if t > 11.0 + DT)
    said = b.said("timeout")
    assert [(t.severity, t.text) for t in said] == [
        (Severity.WARNING, "Guided setpoint timeout, stopping")
    ]
    assert 11.0 < said[0].time_s <= 11.0 + DT + 1e-9
    assert v.mode == ModeNumber.GUIDED and not v.failsafe_active
    v.set_guided_target(0.0, 30.0, b.now, streamed=True)  # a new setpoint: going again
    b.run_until(13.5)
    assert isinstance(v._directive, DriveTo) and v._directive.dest_e_m == 30.0


def test_a_reposition_target_needs_no_refresh() -> None:
    b = guided(streamed=False)
    b.run_until(30.0)
    assert b.vehicle.guided_target_ne_m == (30.0, 0.0)
    assert b.said("timeout") == []


def test_a_streamed_velocity_not_refreshed_stops_the_vehicle() -> None:
    b = Bench(None, GUID_TIMEOUT=0.5)
    v = b.vehicle
    b.start(ModeNumber.GUIDED)
    v.set_guided_velocity(1.0, 0.0, b.now)
    b.run_until(0.5)
    assert v.guided_velocity_ne_mps == (1.0, 0.0)
    b.run_until(1.0)
    assert v.guided_velocity_ne_mps is None
    assert len(b.said("Guided setpoint timeout")) == 1


def test_guided_setpoints_are_refused_outside_guided_and_when_not_finite() -> None:
    b = Bench(None)
    v = b.vehicle
    with pytest.raises(CommandRefusedError, match="GUIDED"):
        v.set_guided_target(1.0, 1.0, 0.0)
    with pytest.raises(CommandRefusedError, match="GUIDED"):
        v.set_guided_velocity(1.0, 0.0, 0.0)
    v.set_mode(ModeNumber.GUIDED, 0.0)
    for bad in ((math.nan, 0.0), (0.0, -math.inf)):
        with pytest.raises(CommandRefusedError):
            v.set_guided_velocity(*bad, 0.0)
    assert v.guided_velocity_ne_mps is None and v.guided_target_ne_m is None


def test_guided_velocity_drives_along_it_closed_loop() -> None:
    v = Vehicle(MODEL, ORIGIN)
    board = SimulatedBoard(MODEL, World(), v.frame, PROFILES["ideal"], np.random.default_rng(3))
    now, dt = 0.0, 0.02
    velocity = (0.6, 0.8)  # 1 m/s, bearing 53°
    for k in range(round(40.0 / dt)):
        v.handle_samples(board.samples())
        if k == 10:
            v.set_mode(ModeNumber.GUIDED, now)
            v.arm(now)
        if k > 10 and k % 5 == 0:  # streamed at 10 Hz
            v.set_guided_velocity(*velocity, now)
        board.apply(v.step(now).setpoint)
        board.advance(dt)
        now += dt
    truth = board.truth()
    # 40 m along: several legs laid one after the other, no stop in between.
    along = truth.n_m * 0.6 + truth.e_m * 0.8
    across = -truth.n_m * 0.8 + truth.e_m * 0.6
    assert 33.0 < along < 40.0
    assert abs(across) < 0.5
    assert truth.speed_mps == pytest.approx(1.0, abs=0.05)
    assert math.atan2(truth.e_m, truth.n_m) == pytest.approx(math.atan2(0.8, 0.6), abs=0.05)


def test_guided_velocity_is_limited_to_the_top_speed() -> None:
    b = Bench(None)
    v = b.vehicle
    b.start(ModeNumber.GUIDED)
    v.set_guided_velocity(0.0, -10.0, b.now)
    vn, ve = v.guided_velocity_ne_mps or (0.0, 0.0)
    assert (vn, ve) == pytest.approx((0.0, -MODEL.speed_max_mps))
    b.run_until(0.2)
    directive = v._directive
    assert isinstance(directive, DriveTo) and not directive.stop_at_end
    assert directive.speed_mps == pytest.approx(MODEL.speed_max_mps)
    assert directive.dest_e_m < -10.0 and directive.dest_n_m == pytest.approx(0.0, abs=0.05)
    v.set_guided_velocity(0.0, 0.0, b.now)  # stand still
    b.run_until(0.4)
    assert isinstance(v._directive, HoldAt)


# -- dead reckoning ------------------------------------------------------------------------------


def test_dead_reckoning_failsafe_still_holds_and_counts_as_a_failsafe() -> None:
    b = Bench(FS_DR_TIMEOUT=3.0)
    b.start()
    b.run_until(2.0)
    b.gps = False  # the compass keeps the board link alive
    b.run_until(8.0)
    assert b.modes(0.0, 2.0 + 3.0 - DT) == {ModeNumber.AUTO}
    assert b.vehicle.mode == ModeNumber.HOLD
    assert [t.text for t in b.said("Failsafe")] == ["Failsafe: no GPS for 3 s, HOLD"]
    assert b.vehicle.active_failsafes == ("position",)
    b.gps = True
    b.run_until(10.0)
    assert not b.vehicle.failsafe_active


# -- EKF failsafe --------------------------------------------------------------------------------


def with_ratios(b: Bench, monkeypatch: pytest.MonkeyPatch) -> list[tuple[float, float, float]]:
    """Make the estimator report the test ratios at the end of the returned list."""
    ratios = [(0.1, 0.1, 0.1)]
    monkeypatch.setattr(b.vehicle.estimator, "test_ratios", lambda: ratios[-1])
    return ratios


def test_ekf_failsafe_holds_after_a_second_of_two_bad_ratios_and_clears(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    b = Bench()
    ratios = with_ratios(b, monkeypatch)
    b.start()
    b.run_until(2.0)
    ratios.append((1.2, 0.1, 0.9))  # position and heading over 0.8
    b.run_until(6.0)
    said = b.said("EKF failsafe")
    assert [(t.severity, t.text) for t in said] == [(Severity.CRITICAL, "EKF failsafe, HOLD")]
    # Ten checks at 10 Hz: the tenth over the threshold is 0.9 s after the first.
    assert 2.0 + 0.9 - 1e-9 <= said[0].time_s <= 2.0 + 1.0 + 1e-9
    assert b.modes(0.0, 2.9 - 1e-6) == {ModeNumber.AUTO}
    assert b.vehicle.mode == ModeNumber.HOLD and "ekf" in b.vehicle.active_failsafes
    ratios.append((0.1, 0.1, 0.1))
    b.run_until(8.0)
    cleared = b.said("EKF failsafe cleared")
    assert len(cleared) == 1 and 6.9 <= cleared[0].time_s <= 7.1 + 1e-9
    assert b.vehicle.mode == ModeNumber.HOLD  # a failsafe does not restore the mode
    assert not b.vehicle.failsafe_active


@pytest.mark.parametrize(
    "bad",
    [
        [(1.5, 0.1, 0.1)],  # one ratio only
        [(1.0, 1.0, 1.0), (0.1, 0.1, 0.1)],  # bad every other check: the count never climbs
        [(float("nan"), 2.0, float("nan"))],  # no measurement is no evidence
    ],
)
def test_ekf_failsafe_needs_two_ratios_for_a_second(
    bad: list[tuple[float, float, float]], monkeypatch: pytest.MonkeyPatch
) -> None:
    b = Bench()
    ratios = with_ratios(b, monkeypatch)
    b.start()
    for k in range(60):
        ratios.append(bad[k % len(bad)])
        b.run_until(round(b.now + DT, 9))
    assert b.said("EKF failsafe") == [] and b.vehicle.mode == ModeNumber.AUTO


@pytest.mark.parametrize(("action", "mode"), [(0, None), (2, ModeNumber.AUTO)])
def test_ekf_failsafe_disabled_or_report_only(
    action: int, mode: ModeNumber | None, monkeypatch: pytest.MonkeyPatch
) -> None:
    b = Bench(FS_EKF_ACTION=action)
    ratios = with_ratios(b, monkeypatch)
    b.start()
    ratios.append((2.0, 2.0, 2.0))
    b.run_until(3.0)
    assert b.vehicle.mode == ModeNumber.AUTO
    assert [t.text for t in b.said("EKF failsafe")] == ([] if mode is None else ["EKF failsafe"])


# -- battery failsafe ----------------------------------------------------------------------------


def test_low_voltage_lasting_batt_low_timer_takes_the_low_action_once() -> None:
    b = Bench(BATT_LOW_VOLT=10.5, BATT_FS_LOW_ACT=2)
    b.volts = 12.0
    b.start()
    b.run_until(2.0)
    b.volts = 10.4
    b.run_until(20.0)
    said = b.said("Battery")
    assert [(t.severity, t.text) for t in said] == [
        (Severity.CRITICAL, "Battery 1 is low 10.40V used 0 mAh, HOLD")
    ]
    # Judged from the first cycle below (2.1 s) for longer than BATT_LOW_TIMER (10 s).
    assert 12.1 < said[0].time_s <= 12.1 + DT + 1e-9
    assert b.modes(0.0, 12.1) == {ModeNumber.AUTO}
    assert b.vehicle.active_failsafes == ("battery",)
    b.volts = 12.6  # a pack does not recharge itself: the level stays
    b.run_until(22.0)
    assert b.vehicle.failsafe_active and len(b.said("Battery")) == 1
    b.vehicle.disarm(b.now)
    with pytest.raises(ArmingRefusedError, match=r"^PreArm: Battery failsafe$"):
        b.vehicle.arm(b.now)


def test_a_voltage_dip_shorter_than_the_timer_is_no_failsafe() -> None:
    b = Bench(BATT_LOW_VOLT=10.5, BATT_FS_LOW_ACT=2)
    b.volts = 12.0
    b.start()
    for start in (1.0, 12.0):
        b.run_until(start)
        b.volts = 10.0  # sag under load
        b.run_until(start + 9.0)
        b.volts = 12.0
    b.run_until(30.0)
    assert b.said("Battery") == [] and b.vehicle.mode == ModeNumber.AUTO


def test_batt_low_timer_0_turns_the_voltage_levels_off() -> None:
    b = Bench(BATT_LOW_VOLT=10.5, BATT_CRT_VOLT=10.0, BATT_FS_LOW_ACT=2, BATT_LOW_TIMER=0)
    b.volts = 9.0
    b.start()
    b.run_until(30.0)
    assert b.said("Battery") == []


def test_low_capacity_acts_at_once_and_rtl_is_taken() -> None:
    b = Bench(BATT_LOW_MAH=1000, BATT_FS_LOW_ACT=1)  # BATT_CAPACITY 5000 mAh
    b.volts = 11.5
    b.start()
    b.run_until(1.0)
    b.used_mah = 4000.6
    b.run_until(2.0)
    said = b.said("Battery")
    assert [t.text for t in said] == ["Battery 1 is low 11.50V used 4001 mAh, RTL"]
    assert said[0].time_s == pytest.approx(1.1)
    assert b.vehicle.mode == ModeNumber.RTL


def test_critical_after_low_acts_only_if_its_action_ranks_as_high() -> None:
    # Low: HOLD. Critical: RTL, which ranks below HOLD: announced, not taken.
    b = Bench(BATT_LOW_MAH=1000, BATT_CRT_MAH=500, BATT_FS_LOW_ACT=2, BATT_FS_CRT_ACT=1)
    b.volts = 11.0
    b.start()
    b.used_mah = 4100.0
    b.run_until(1.0)
    b.used_mah = 4600.0
    b.run_until(2.0)
    assert [t.text for t in b.said("Battery")] == [
        "Battery 1 is low 11.00V used 4100 mAh, HOLD",
        "Battery 1 is critical 11.00V used 4600 mAh",
    ]
    assert b.vehicle.mode == ModeNumber.HOLD and b.vehicle.armed


def test_critical_terminate_disarms() -> None:
    b = Bench(BATT_LOW_MAH=1000, BATT_CRT_MAH=500, BATT_FS_LOW_ACT=2, BATT_FS_CRT_ACT=5)
    b.volts = 11.0
    b.start()
    b.run_until(1.0)
    b.used_mah = 4700.0  # straight past both: only critical is announced
    b.run_until(2.0)
    assert [t.text for t in b.said("Battery")] == [
        "Battery 1 is critical 11.00V used 4700 mAh, disarmed"
    ]
    assert not b.vehicle.armed and b.said("Throttle disarmed")


def test_battery_action_none_only_announces() -> None:
    b = Bench(BATT_LOW_MAH=1000)  # BATT_FS_LOW_ACT 0: None
    b.volts = 11.0
    b.used_mah = 4500.0
    b.vehicle.set_mode(ModeNumber.AUTO, 0.0)
    b.vehicle.arm(0.0, force=True)  # past the arming check that would refuse this pack
    b.run_until(1.0)
    assert [t.text for t in b.said("Battery")] == ["Battery 1 is low 11.00V used 4500 mAh"]
    assert b.vehicle.mode == ModeNumber.AUTO and b.vehicle.active_failsafes == ("battery",)


def test_the_battery_is_judged_only_while_armed() -> None:
    b = Bench(BATT_LOW_MAH=1000, BATT_FS_LOW_ACT=2)
    b.volts = 11.0
    b.used_mah = 4500.0
    b.vehicle.set_mode(ModeNumber.AUTO, 0.0)
    b.run_until(5.0)
    assert b.said("Battery") == [] and not b.vehicle.failsafe_active
    with pytest.raises(ArmingRefusedError, match=r"^PreArm: Battery 1 low capacity failsafe$"):
        b.vehicle.arm(b.now)


@pytest.mark.parametrize(
    ("params", "volts", "used_mah", "reason"),
    [
        ({"BATT_ARM_VOLT": 11.5}, 11.4, 0.0, "Battery 1 below minimum arming voltage"),
        ({"BATT_ARM_MAH": 2000}, 12.0, 3001.0, "Battery 1 below minimum arming capacity"),
        ({"BATT_LOW_VOLT": 11.0}, 10.9, 0.0, "Battery 1 low voltage failsafe"),
        ({"BATT_CRT_VOLT": 10.0}, 9.9, 0.0, "Battery 1 critical voltage failsafe"),
        ({"BATT_CRT_MAH": 300}, 12.0, 4701.0, "Battery 1 critical capacity failsafe"),
        (
            {"BATT_LOW_VOLT": 10.0, "BATT_CRT_VOLT": 10.5},
            12.0,
            0.0,
            "Battery 1 voltage failsafe critical > low",
        ),
        (
            {"BATT_LOW_MAH": 500, "BATT_CRT_MAH": 600},
            12.0,
            0.0,
            "Battery 1 capacity failsafe critical > low",
        ),
    ],
)
def test_battery_arming_checks(
    params: dict[str, float], volts: float, used_mah: float, reason: str
) -> None:
    b = Bench(**params)
    b.volts = volts
    b.used_mah = used_mah
    b.run_until(0.5)
    b.vehicle.set_mode(ModeNumber.AUTO, b.now)
    with pytest.raises(ArmingRefusedError, match=rf"^PreArm: {reason}$"):
        b.vehicle.arm(b.now)
    b.volts, b.used_mah = 12.6, 0.0
    b.run_until(1.0)
    if "critical > low" not in reason:
        b.vehicle.arm(b.now)  # a good pack arms


def test_bad_battery_samples_are_counted_and_ignored() -> None:
    b = Bench(BATT_LOW_VOLT=10.5, BATT_FS_LOW_ACT=2)
    v = b.vehicle
    for volts, used in ((math.nan, 0.0), (math.inf, 0.0), (-1.0, 0.0), (11.0, math.nan)):
        v.handle_battery(
            BatterySample(
                time_s=0.0, voltage_v=volts, current_a=1.0, consumed_mah=used, remaining_pct=None
            )
        )
    assert v.ignored_battery_samples == 4 and v.battery is None
    v.handle_battery(
        BatterySample(time_s=0.0, voltage_v=12.0, current_a=1.0, consumed_mah=5.0, remaining_pct=90)
    )
    assert v.battery is not None and v.battery.voltage_v == 12.0


def test_no_battery_failsafe_by_default() -> None:
    b = Bench()
    b.volts = 9.0
    b.used_mah = 4999.0
    b.start()
    b.run_until(30.0)
    assert b.said("Battery") == [] and b.vehicle.mode == ModeNumber.AUTO


# -- every mode ---------------------------------------------------------------------------


def armed_in(mode: ModeNumber, **params: float) -> Bench:
    """Armed (in MANUAL: RTL and SMART_RTL do not arm), then in ``mode``."""
    b = Bench(**params)
    b.start(ModeNumber.MANUAL)
    b.vehicle.set_mode(mode, b.now)
    assert b.vehicle.mode == mode
    return b


@pytest.mark.parametrize("mode", list(ModeNumber))
def test_every_mode_takes_the_gcs_failsafe(mode: ModeNumber) -> None:
    b = armed_in(mode, FS_GCS_ENABLE=1, FS_ACTION=2)
    b.vehicle.note_gcs_heartbeat(GCS, b.now)
    b.run_until(10.0)
    assert b.vehicle.mode == ModeNumber.HOLD
    assert [t.text for t in b.said("GCS")] == ["Failsafe: GCS heartbeat lost, HOLD"]
    assert all(out.speed_cmd_mps == 0.0 for t, out in b.log if t > 7.0)


@pytest.mark.parametrize("mode", list(ModeNumber))
def test_every_mode_holds_when_the_board_goes_silent(mode: ModeNumber) -> None:
    b = armed_in(mode)
    b.run_until(1.0)
    b.board = False
    b.run_until(3.0)
    assert b.vehicle.mode == ModeNumber.HOLD
    assert [t.text for t in b.said("board")] == ["Failsafe: board link lost, HOLD"]


@pytest.mark.parametrize("start", list(ModeNumber))
def test_a_ground_station_can_switch_from_every_mode_to_every_other(start: ModeNumber) -> None:
    for target in ModeNumber:
        b = armed_in(start)
        b.run_until(0.2)
        b.vehicle.set_mode(target, b.now)
        b.run_until(0.4)
        assert b.vehicle.mode == target, (start, target)
        assert b.vehicle.armed


# -- one failsafe at a time ----------------------------------------------------------------
# Each failsafe module alone: its check stepped on a simulated ``now``, with the inputs the
# vehicle would give it, and the action and text it answers at the start and the end.

CRITICAL = MavSeverity.CRITICAL
INFO = MavSeverity.INFO


def store(**values: float) -> ParameterStore:
    params = default_store()
    for name, value in values.items():
        params.set(name, value)
    return params


def times(start: float, stop: float, dt: float = DT) -> list[float]:
    """``start`` to ``stop`` (inclusive) in steps of ``dt``, each computed from its index."""
    return [start + k * dt for k in range(round((stop - start) / dt) + 1)]


def test_the_board_link_failsafe_holds_an_armed_rover_once_and_says_when_it_is_back() -> None:
    board = BoardLinkFailsafe(BoardLinkConfig.from_params(store(FS_BOARD_TIMEOUT=1.0)))
    armed = BoardLinkInputs(last_sample_s=5.0, armed=True)
    assert board.check(5.0, BoardLinkInputs(last_sample_s=None, armed=True)) is None
    assert board.check(6.0, armed) is None  # exactly the timeout: still alive
    lost = board.check(6.01, armed)
    assert lost == Action(text="Failsafe: board link lost", severity=CRITICAL, do=Do.HOLD)
    assert board.active
    assert [board.check(t, armed) for t in times(6.1, 9.0)] == [None] * 30
    back = board.check(9.05, BoardLinkInputs(last_sample_s=9.0, armed=True))
    assert back == Action(text="Failsafe cleared: board link restored", severity=INFO)
    assert not board.active
    assert board.check(9.1, BoardLinkInputs(last_sample_s=9.1, armed=True)) is None


def test_the_board_link_failsafe_only_says_so_while_disarmed() -> None:
    board = BoardLinkFailsafe(BoardLinkConfig.from_params(store(FS_BOARD_TIMEOUT=2.5)))
    silent = BoardLinkInputs(last_sample_s=0.0, armed=False)
    assert board.check(2.5, silent) is None
    said = board.check(2.6, silent)
    assert said == Action(text="Failsafe: board link lost", severity=CRITICAL, do=Do.ANNOUNCE)
    assert board.silent(2.6, 0.0) and not board.silent(2.5, 0.0)


def test_the_dead_reckoning_failsafe_holds_in_a_mode_that_needs_a_position() -> None:
    dr = DeadReckoningFailsafe(DeadReckoningConfig.from_params(store(FS_DR_TIMEOUT=4.0)))
    assert dr.trusts(4.0) and not dr.trusts(4.01)

    def inputs(age: float, requires_position: bool = True) -> DeadReckoningInputs:
        return DeadReckoningInputs(
            position_valid=dr.trusts(age), requires_position=requires_position, gps_age_s=age
        )

    assert dr.check(10.0, inputs(3.9)) is None
    assert dr.check(10.0, inputs(6.0, requires_position=False)) is None
    assert not dr.active
    held = dr.check(10.0, inputs(6.4))
    assert held == Action(text="Failsafe: no GPS for 6 s", severity=CRITICAL, do=Do.HOLD)
    assert dr.active
    assert dr.check(11.0, inputs(7.4)) is None  # once per event
    # Its end says nothing here (the estimator announces GPS fused again).
    assert dr.check(12.0, inputs(0.1)) is None and not dr.active
    again = dr.check(20.0, inputs(9.6))
    assert again is not None and again.text == "Failsafe: no GPS for 10 s"
    # GPS in use but no heading (forgotten: see the EKF's mounting check): said so.
    dr.check(21.0, inputs(0.1))
    lost = DeadReckoningInputs(
        position_valid=False, requires_position=True, gps_age_s=0.1, heading_valid=False
    )
    headless = dr.check(22.0, lost)
    assert headless is not None and headless.text == "Failsafe: no heading"


def ekf_inputs(ratios: tuple[float, ...], *, armed: bool = True) -> EkfCheckInputs:
    return EkfCheckInputs(armed=armed, requires_position=True, test_ratios=ratios)


BAD = (0.9, 1.2, 0.1)
GOOD = (0.1, 0.9, 0.1)  # one ratio over the threshold is not enough


def test_the_ekf_check_counts_at_10_hz_fires_after_a_second_and_clears_at_zero() -> None:
    ekf = EkfCheck(EkfCheckConfig.from_params(store(FS_EKF_ACTION=1, FS_EKF_THRESH=0.8)))
    actions = {}
    for t in times(0.0, 2.0, 0.05):  # twice the check's rate: every other call is not due
        action = ekf.check(t, ekf_inputs(BAD if t < 1.45 else GOOD))
        if action is not None:
            actions[round(t, 2)] = action
    # Counts 1 to 10 at 0.0 … 0.9; down from 1.5, at 4 by 2.0 and 0 at 2.4.
    assert actions == {0.9: Action(text="EKF failsafe", severity=CRITICAL, do=Do.HOLD)}
    assert ekf.active and ekf.count == 4
    assert [ekf.check(t, ekf_inputs(GOOD)) for t in (2.1, 2.2, 2.3)] == [None] * 3
    assert ekf.count == 1
    assert ekf.check(2.4, ekf_inputs(GOOD)) == Action(text="EKF failsafe cleared", severity=INFO)
    assert not ekf.active


def test_the_ekf_check_only_announces_with_action_2_or_without_a_position_mode() -> None:
    for action, requires_position in ((2, True), (1, False)):
        ekf = EkfCheck(EkfCheckConfig.from_params(store(FS_EKF_ACTION=action)))
        inputs = EkfCheckInputs(armed=True, requires_position=requires_position, test_ratios=BAD)
        said = [ekf.check(t, inputs) for t in times(0.0, 0.9)]
        assert said[:-1] == [None] * 9
        assert said[-1] == Action(text="EKF failsafe", severity=CRITICAL, do=Do.ANNOUNCE)


def test_the_ekf_check_ends_when_disarmed_and_never_runs_with_action_0() -> None:
    ekf = EkfCheck(EkfCheckConfig.from_params(store(FS_EKF_ACTION=1)))
    for t in times(0.0, 0.9):
        ekf.check(t, ekf_inputs(BAD))
    assert ekf.active
    cleared = ekf.check(0.95, ekf_inputs(BAD, armed=False))
    assert cleared == Action(text="EKF failsafe cleared", severity=INFO)
    assert ekf.count == 0 and ekf.due_s is None
    off = EkfCheck(EkfCheckConfig.from_params(store(FS_EKF_ACTION=0)))
    nan = (math.nan, math.nan, math.nan)
    assert [off.check(t, ekf_inputs(BAD)) for t in times(0.0, 3.0)] == [None] * 31
    # NaN never counts as bad.
    ekf = EkfCheck(EkfCheckConfig.from_params(store(FS_EKF_ACTION=1)))
    assert [ekf.check(t, ekf_inputs(nan)) for t in times(0.0, 3.0)] == [None] * 31


def gcs_failsafe(**values: float) -> GroundStationFailsafe:
    params = store(**{"FS_GCS_ENABLE": 1, "FS_GCS_TIMEOUT": 5.0, "FS_ACTION": 1, **values})
    return GroundStationFailsafe(GroundStationConfig.from_params(params))


def test_the_gcs_failsafe_takes_fs_action_once_the_heartbeat_is_lost_while_armed() -> None:
    gcs = gcs_failsafe()
    armed = GroundStationInputs(armed=True, in_auto=False)
    assert gcs.check(100.0, armed) is None  # never heard: never lost
    gcs.note_heartbeat(GCS, 1.0)
    gcs.note_heartbeat(1, 50.0)  # another ground station does not count
    assert gcs.check(6.0, armed) is None
    lost = gcs.check(6.1, armed)
    assert lost == Action(
        text="Failsafe: GCS heartbeat lost", severity=CRITICAL, do=Do.MODE, mode_action=1
    )
    assert gcs.active and gcs.check(7.0, armed) is None
    gcs.note_heartbeat(GCS, 7.5)
    assert gcs.check(7.6, armed) == Action(
        text="Failsafe cleared: GCS heartbeat restored", severity=INFO
    )
    assert not gcs.active


def test_the_gcs_failsafe_waits_for_arming_and_leaves_auto_running_with_enable_2() -> None:
    gcs = gcs_failsafe()
    gcs.note_heartbeat(GCS, 0.0)
    assert gcs.check(10.0, GroundStationInputs(armed=False, in_auto=False)) is None
    assert not gcs.active
    lost = gcs.check(10.1, GroundStationInputs(armed=True, in_auto=True))
    assert lost is not None and lost.do == Do.MODE  # enable 1: AUTO is left too
    keep = gcs_failsafe(FS_GCS_ENABLE=2)
    keep.note_heartbeat(GCS, 0.0)
    said = keep.check(10.0, GroundStationInputs(armed=True, in_auto=True))
    assert said == Action(text="Failsafe: GCS heartbeat lost, continuing AUTO", severity=CRITICAL)
    other = gcs_failsafe(FS_GCS_ENABLE=2)
    other.note_heartbeat(GCS, 0.0)
    lost = other.check(10.0, GroundStationInputs(armed=True, in_auto=False))
    assert lost is not None and lost.do == Do.MODE
    off = gcs_failsafe(FS_GCS_ENABLE=0)
    off.note_heartbeat(GCS, 0.0)
    assert off.check(100.0, GroundStationInputs(armed=True, in_auto=False)) is None


def test_the_gcs_failsafe_counts_and_drops_bad_heartbeats() -> None:
    gcs = gcs_failsafe()
    for sysid, now in ((0, 1.0), (256, 1.0), (True, 1.0), (GCS, math.nan), (GCS, math.inf)):
        gcs.note_heartbeat(sysid, now)
    assert gcs.ignored == 5 and gcs.heard_s == {}
    gcs.note_heartbeat(GCS, 3.0)
    gcs.note_heartbeat(GCS, 2.0)  # an older one does not move it back
    assert gcs.heard_s == {GCS: 3.0}


def fence_failsafe(**values: float) -> FenceFailsafe:
    params = store(**{"FENCE_ENABLE": 1, "FENCE_MARGIN": 2.0, **values})
    fs = FenceFailsafe(FenceConfig.from_params(params))
    lat, lon, _ = FRAME.to_geodetic(0.0, 0.0, 0.0)
    circle = MissionItem(
        command=MavCmd.NAV_FENCE_CIRCLE_INCLUSION, frame=3, param1=20.0, x=lat, y=lon
    )
    fs.set_fence(Fence.from_mission(Mission.from_items([circle]), FRAME))
    return fs


def at(n_m: float, *, armed: bool = True) -> FenceInputs:
    return FenceInputs(armed=armed, pose=Pose2D(n_m=n_m, e_m=0.0, yaw_rad=0.0))


def test_the_fence_failsafe_takes_fence_action_and_clears_a_metre_back_inside() -> None:
    fence = fence_failsafe(FENCE_ACTION=2)
    assert fence.check(0.0, at(17.9)) is None and fence.breach is None
    breach = fence.check(0.1, at(18.1))
    assert breach is not None and breach.do == Do.MODE and breach.mode_action == 2
    assert breach.text.startswith("Fence breach: outside inclusion circle 1")
    assert fence.active and fence.breach is not None
    assert fence.check(0.2, at(25.0)) is None  # once per breach
    assert fence.check(0.3, FenceInputs(armed=True, pose=None)) is None  # the verdict stands
    assert fence.check(0.4, at(17.5)) is None and fence.active  # within FENCE_CLEAR_M
    assert fence.check(0.5, at(16.9)) == Action(text="Fence breach cleared", severity=INFO)
    assert not fence.active


def test_the_fence_failsafe_tracks_a_breach_while_disarmed_without_a_word() -> None:
    fence = fence_failsafe()
    assert fence.check(0.0, at(19.0, armed=False)) is None
    assert fence.breach is not None
    # Armed while still outside: not a new breach, no action.
    assert fence.check(0.1, at(19.0)) is None
    assert fence.check(0.2, at(0.0)) is None and fence.breach is None  # never announced
    off = fence_failsafe(FENCE_ENABLE=0)
    assert off.check(0.0, at(30.0)) is None and off.breach is None
    assert off.outside(Pose2D(n_m=30.0, e_m=0.0, yaw_rad=0.0)) is None
    assert fence.outside(Pose2D(n_m=30.0, e_m=0.0, yaw_rad=0.0)) is not None


def battery_failsafe(**values: float) -> BatteryFailsafe:
    return BatteryFailsafe(BatteryConfig.from_params(store(BATT_CAPACITY=5000.0, **values)))


def pack(t: float, volts: float, used_mah: float = 100.0) -> BatterySample:
    return BatterySample(
        time_s=t, voltage_v=volts, current_a=2.0, consumed_mah=used_mah, remaining_pct=None
    )


ARMED = BatteryInputs(armed=True)


def test_the_battery_failsafe_needs_the_voltage_low_for_the_timer_and_judges_at_10_hz() -> None:
    battery = battery_failsafe(BATT_LOW_VOLT=11.0, BATT_LOW_TIMER=2.0, BATT_FS_LOW_ACT=1)
    battery.handle(pack(0.0, 10.5))
    fired = {}
    judged = []
    for t in times(0.0, 4.0, 0.05):  # twice the judging rate
        action = battery.check(t, ARMED)
        if battery.checked_s == t:
            judged.append(t)
        if action is not None:
            fired[t] = action
    gaps = [b - a for a, b in itertools.pairwise(judged)]
    assert all(0.1 - 1e-9 < gap < 0.15 + 1e-9 for gap in gaps)
    # The first judgement more than BATT_LOW_TIMER after the voltage was first seen low.
    ((t, action),) = fired.items()
    assert t == min(j for j in judged if j > 2.0)
    assert action == Action(
        text="Battery 1 is low 10.50V used 100 mAh",
        severity=CRITICAL,
        do=Do.MODE,
        mode_action=FailsafeAction.RTL,
    )
    assert battery.level == BatteryLevel.LOW and battery.active


def test_the_battery_failsafe_takes_capacity_at_once_and_terminate_disarms() -> None:
    battery = battery_failsafe(
        BATT_LOW_MAH=1000.0, BATT_CRT_MAH=500.0, BATT_FS_LOW_ACT=4, BATT_FS_CRT_ACT=5
    )
    battery.handle(pack(0.0, 12.0, used_mah=4100.0))
    low = battery.check(0.0, ARMED)
    assert low == Action(
        text="Battery 1 is low 12.00V used 4100 mAh",
        severity=CRITICAL,
        do=Do.MODE,
        mode_action=FailsafeAction.SMARTRTL_OR_HOLD,
    )
    assert battery.check(0.1, ARMED) is None  # the level is announced once
    battery.handle(pack(0.2, 11.9, used_mah=4600.0))
    critical = battery.check(0.2, ARMED)
    assert critical == Action(
        text="Battery 1 is critical 11.90V used 4600 mAh", severity=CRITICAL, do=Do.DISARM
    )
    assert battery.level == BatteryLevel.CRITICAL


def test_a_lower_ranked_battery_action_is_only_announced() -> None:
    # Low takes HOLD; critical's RTL ranks below HOLD: said, not taken.
    battery = battery_failsafe(
        BATT_LOW_MAH=1000.0, BATT_CRT_MAH=500.0, BATT_FS_LOW_ACT=2, BATT_FS_CRT_ACT=1
    )
    battery.handle(pack(0.0, 12.0, used_mah=4600.0 - 200.0))
    low = battery.check(0.0, ARMED)
    assert low is not None and low.mode_action == FailsafeAction.HOLD
    battery.handle(pack(0.1, 12.0, used_mah=4600.0))
    critical = battery.check(0.1, ARMED)
    assert critical == Action(text="Battery 1 is critical 12.00V used 4600 mAh", severity=CRITICAL)


def test_the_battery_failsafe_judges_only_while_armed_and_drops_bad_samples() -> None:
    battery = battery_failsafe(BATT_LOW_VOLT=11.0, BATT_LOW_TIMER=1.0, BATT_FS_LOW_ACT=2)
    battery.handle(pack(0.0, 10.0))
    assert battery.check(0.0, ARMED) is None and battery.low_volt_since_s == 0.0
    disarmed = BatteryInputs(armed=False)
    assert [battery.check(t, disarmed) for t in times(0.1, 4.9)] == [None] * 49
    assert battery.low_volt_since_s is None
    # Armed again at 5: the timer starts again then, not when the voltage first fell.
    said = {t: battery.check(t, ARMED) for t in times(5.0, 7.0)}
    assert [round(t, 1) for t, a in said.items() if a is not None] == [6.1]
    for bad in (pack(8.0, math.nan), pack(8.0, -1.0), pack(8.0, 12.0, used_mah=-5.0)):
        battery.handle(bad)
    assert battery.ignored == 3 and battery.sample == pack(0.0, 10.0)


def test_the_guided_watchdog_stops_a_stale_streamed_setpoint_once() -> None:
    guided = GuidedWatchdog(GuidedWatchdogConfig.from_params(store(GUID_TIMEOUT=1.5)))
    in_guided = GuidedWatchdogInputs(in_guided=True)
    guided.note_setpoint(10.0, streamed=True)
    assert guided.check(11.5, in_guided) is None
    assert guided.check(11.5, GuidedWatchdogInputs(in_guided=False)) is None
    stop = guided.check(11.6, in_guided)
    assert stop == Action(
        text="Guided setpoint timeout, stopping", severity=MavSeverity.WARNING, do=Do.STOP
    )
    assert guided.stream_s is None and guided.check(20.0, in_guided) is None
    guided.note_setpoint(20.0, streamed=False)  # a DO_REPOSITION target stands
    assert guided.check(100.0, in_guided) is None


def test_failsafes_take_parameter_changes_when_configured_again() -> None:
    params = store(FS_BOARD_TIMEOUT=1.0, GUID_TIMEOUT=1.0)
    failsafes = Failsafes.from_params(params)
    failsafes.guided.note_setpoint(0.0, streamed=True)
    params.set("FS_BOARD_TIMEOUT", 3.0)
    params.set("GUID_TIMEOUT", 5.0)
    assert failsafes.board.silent(2.0, 0.0)  # the config is kept until configured
    failsafes.configure(params)
    assert not failsafes.board.silent(2.0, 0.0)
    assert failsafes.guided.check(4.0, GuidedWatchdogInputs(in_guided=True)) is None
    assert failsafes.guided.stream_s == 0.0  # the state stays


def test_the_battery_arming_checks_in_ap_battmonitor_order() -> None:
    battery = battery_failsafe(BATT_ARM_VOLT=11.5, BATT_LOW_VOLT=11.0, BATT_CRT_VOLT=11.2)
    assert battery_prearm_failure(battery) == "Battery 1 voltage failsafe critical > low"
    battery.handle(pack(0.0, 11.4))
    assert battery_prearm_failure(battery) == "Battery 1 below minimum arming voltage"
    battery = battery_failsafe(BATT_LOW_VOLT=11.0)
    battery.handle(pack(0.0, 10.9))
    assert battery_prearm_failure(battery) == "Battery 1 low voltage failsafe"
    battery = battery_failsafe(BATT_ARM_MAH=1000.0, BATT_LOW_MAH=500.0)
    battery.handle(pack(0.0, 12.0, used_mah=4200.0))
    assert battery_prearm_failure(battery) == "Battery 1 below minimum arming capacity"
    battery.level = BatteryLevel.LOW
    assert battery_prearm_failure(battery) == "Battery failsafe"
