"""The vehicle: modes, arming, failsafes, the mission, tracking and mixing in one pure step.

Theory of operation
-------------------
:class:`Vehicle` owns the state a ground station sees (mode, armed, home, the
mission and where it stands, the fence, the failsafes) and runs one control
cycle per :meth:`step`: the sensor samples that arrived since the last cycle
update the pose; the failsafes are checked; the active mode turns the pose
(and the mission, or a guided target or velocity, or the sticks) into a
:class:`~autopilot.modes.ModeCommand`; a nav directive becomes a leg for the
tracker, whose speed and yaw-rate command the frame's mixer turns into the
actuator setpoint for the board. Disarmed, the setpoint is always "stopped".

Commands. Changing mode or arming goes through :meth:`set_mode` and
:meth:`arm`, which refuse with :class:`~autopilot.modes.ModeRefusedError` or
:class:`ArmingRefusedError` (``PreArm: …``, as ArduPilot words it). The other
commands a ground station sends (home, speed, the current mission item,
mission start, guided targets) refuse with :class:`CommandRefusedError`. The
message of each is the reason for the pilot, and a refusal leaves the state
unchanged.

Mission. AUTO starts the mission at the item chosen with
:meth:`set_mission_current` if there is one; otherwise a mission AUTO has run
before resumes at the item it was on (MIS_RESTART 0, ArduPilot's default) or
restarts (MIS_RESTART 1); a completed or new mission starts from item 1.
At the end, MIS_DONE_BEHAVE: 0 stopped in AUTO, 1 loitering in AUTO, 2 ACRO,
3 MANUAL (stopped in AUTO if that fails). Stopped in AUTO after the end, a new
mission or MISSION_SET_CURRENT waits for AUTO to be entered again, as ArduPilot.
:attr:`mission_state` is MAVLink's MISSION_STATE, :meth:`take_reached` the
items reached since the last call (each once, for MISSION_ITEM_REACHED).
SMART_RTL's path is recorded while armed (:attr:`smart_rtl_path`).

Boot. The vehicle starts in MANUAL, as ArduPilot Rover, and enters INITIAL_MODE
as soon as it can (a mode that needs a position once there is one), unless a
mode was chosen meanwhile.

Failsafes, checked at every :meth:`step`. Each acts once per event, announced
by one CRITICAL STATUSTEXT naming what it did, and its end by an INFO one (the
dead-reckoning failsafe's end is the estimator's own "fused again"); none
restores the mode it changed, and only the battery's Terminate disarms:

- GCS (FS_GCS_ENABLE): while armed, once a heartbeat from MAV_GCS_SYSID has been
  heard (:meth:`note_gcs_heartbeat`) and none for longer than FS_GCS_TIMEOUT:
  FS_ACTION (RTL falls back to HOLD without a position, the SmartRTL actions to
  RTL or HOLD without a SMART_RTL path; value 2 of FS_GCS_ENABLE leaves AUTO
  running). It lasts until a heartbeat comes back.
- Board link: no sensor sample for longer than FS_BOARD_TIMEOUT: HOLD if armed
  (only reported if not). Arming needs a live board.
- Dead reckoning: no GPS for longer than FS_DR_TIMEOUT in a mode that needs a
  position: HOLD.
- EKF (FS_EKF_ACTION, ArduPilot Rover's ekf_check): while armed, at 10 Hz, a count
  goes up while two of the estimator's position, velocity and heading test ratios are
  at FS_EKF_THRESH or above, and down while not; at 10 (a second) the failsafe starts
  (HOLD in a mode that needs a position, or only announced), at 0 it ends.
- Fence (FENCE_ENABLE): the breach is tracked armed or not, as ArduPilot does;
  one that starts while armed takes FENCE_ACTION, and arming is refused while
  the vehicle is outside. A breach ends FENCE_CLEAR_M inside the boundary, so
  a vehicle stopped on it does not breach again at every wobble of the estimate.
- Guided watchdog: a streamed guided target or velocity not refreshed within
  GUID_TIMEOUT stops the vehicle (a WARNING; not a failsafe).
- Battery (ArduPilot's AP_BattMonitor, with Rover's actions), from the board's
  measurements (:meth:`handle_battery`), judged only while armed: *critical* is the
  voltage below BATT_CRT_VOLT for longer than BATT_LOW_TIMER or less than
  BATT_CRT_MAH left of BATT_CAPACITY; *low* the same with BATT_LOW_VOLT and
  BATT_LOW_MAH. A level is announced once, as it is reached, and lasts until
  reboot (a pack does not recharge itself); its action (BATT_FS_LOW_ACT,
  BATT_FS_CRT_ACT: None, RTL, Hold, SmartRTL or RTL, SmartRTL or Hold, Terminate as
  disarm) is taken only if it ranks at least as high as the one
  already taken, in ArduPilot Rover's order Terminate, Hold, RTL, SmartRTL-or-Hold,
  SmartRTL, None. Arming is refused after a battery failsafe, below BATT_ARM_VOLT or
  BATT_ARM_MAH, while a level's condition holds, and when critical is set above low.

A board that goes silent leaves the estimate standing still; from POSE_STALE_S
without a sample until samples come back (or the board-link failsafe holds), the
tracker is not run on that pose (it would speed up to catch its reference) and the
last command made on a fresh pose holds.

Avoidance. A vehicle built with a :class:`~autopilot.sonar_ring.SonarRing` feeds
its range samples to an :class:`~autopilot.avoidance.Avoidance` (placed with the
pose the estimator has when they arrive) and, in AUTO, GUIDED and RTL with OA_TYPE
1, passes the tracker's command through it before the mixer. The avoidance aims
at a point on the leg ahead of the tracker's reference; the tracker keeps its leg,
so the mission continues once clear and no item is skipped. The sonars' health is
:attr:`sonar_health`, each change announced (WARNING when a sonar fails, INFO when
it recovers). Without a ring nothing of this runs: the command is the tracker's.

Messages for the pilot are queued as :class:`StatusText` and taken by the
caller. Nothing here reads a clock: ``now`` comes in with every call.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from enum import IntEnum
from typing import Any

from autopilot import mavlink_enums as mav
from autopilot.avoidance import (
    Avoidance,
    AvoidanceConfig,
    AvoidanceOutput,
    AvoidState,
    SonarHealth,
)
from autopilot.ekf import Ekf, EkfConfig
from autopilot.estimator import PoseEstimator
from autopilot.executor import (
    DriveTo,
    ExecutorConfig,
    ExecutorEvent,
    HoldAt,
    MissionExecutor,
    waypoint_speed_mps,
)
from autopilot.fence import Fence
from autopilot.geodesy import GeoPoint, LocalFrame
from autopilot.messages import (
    ActuatorSetpoint,
    BatterySample,
    GpsFixType,
    RangeSample,
    SensorSample,
    ThrottleSteeringCommand,
)
from autopilot.mission import Mission, MissionItem, home_item
from autopilot.modes import (
    AutoMode,
    GuidedYaw,
    ManualInput,
    Mode,
    ModeCommand,
    ModeNumber,
    ModeRefusedError,
    make_modes,
)
from autopilot.parameters import ParameterStore, default_store
from autopilot.pose import ComplementaryConfig, ComplementaryPose
from autopilot.records import fast_init
from autopilot.sonar_ring import SonarRing
from autopilot.tracker import (
    Leg,
    LookAheadTracker,
    Pose2D,
    Tracker,
    TrackerConfig,
    TrackerOutput,
)
from autopilot.vehicle_model import Ackermann, VehicleModel

#: Home may be moved at most this far from the EKF origin (ArduPilot's 50 km).
HOME_MAX_DISTANCE_M = 50_000.0
#: A fence breach clears only this far (m) inside the FENCE_MARGIN boundary.
FENCE_CLEAR_M = 1.0
#: No sample for this long (s): the pose is stale, and the last command made on a pose
#: with a sample at most FRESH_POSE_S old holds (the board sends 50 samples a second).
POSE_STALE_S = 0.05
FRESH_POSE_S = 0.025
#: Sticks older than this (s) are centred (ArduPilot's RC_OVERRIDE_TIME default).
MANUAL_TIMEOUT_S = 3.0
#: The EKF failsafe's count runs at this period (s) and fires at EKF_CHECK_COUNT.
EKF_CHECK_PERIOD_S = 0.1
EKF_CHECK_COUNT = 10
#: The routes of an estimator that offers no handlers by sample class (see handle_samples).
_NO_ROUTES: Mapping[type, Callable[[Any], None]] = {}
#: Modes whose speed DO_CHANGE_SPEED changes (ArduPilot's set_desired_speed).
SPEED_MODES = frozenset(
    {ModeNumber.AUTO, ModeNumber.RTL, ModeNumber.SMART_RTL, ModeNumber.CIRCLE, ModeNumber.GUIDED}
)
#: Modes whose nav command goes through the obstacle avoidance.
AVOIDING_MODES = frozenset(
    {ModeNumber.AUTO, ModeNumber.GUIDED, ModeNumber.RTL, ModeNumber.SMART_RTL, ModeNumber.CIRCLE}
)


class Severity(IntEnum):
    """MAV_SEVERITY values."""

    EMERGENCY = mav.MavSeverity.EMERGENCY
    ALERT = mav.MavSeverity.ALERT
    CRITICAL = mav.MavSeverity.CRITICAL
    ERROR = mav.MavSeverity.ERROR
    WARNING = mav.MavSeverity.WARNING
    NOTICE = mav.MavSeverity.NOTICE
    INFO = mav.MavSeverity.INFO
    DEBUG = mav.MavSeverity.DEBUG


class MissionState(IntEnum):
    """MAVLink's MISSION_STATE, as MISSION_CURRENT reports it."""

    NO_MISSION = mav.MissionState.NO_MISSION
    NOT_STARTED = mav.MissionState.NOT_STARTED
    ACTIVE = mav.MissionState.ACTIVE
    PAUSED = mav.MissionState.PAUSED
    COMPLETE = mav.MissionState.COMPLETE


class FailsafeAction(IntEnum):
    """FS_ACTION and FENCE_ACTION values (ArduPilot Rover's; SmartRTL falls back)."""

    NONE = 0
    RTL = 1
    HOLD = 2
    SMARTRTL_OR_RTL = 3
    SMARTRTL_OR_HOLD = 4


class BatteryAction(IntEnum):
    """BATT_FS_LOW_ACT and BATT_FS_CRT_ACT values (ArduPilot Rover's FailsafeAction)."""

    NONE = 0
    RTL = 1
    HOLD = 2
    SMARTRTL = 3
    SMARTRTL_HOLD = 4
    TERMINATE = 5


#: ArduPilot Rover's battery failsafe priorities, highest first: an action is taken
#: only if it ranks at least as high as the last one taken.
#: How often the battery failsafe judges the levels (AP_BattMonitor: 10 Hz).
BATTERY_CHECK_PERIOD_S = 0.1
BATTERY_ACTION_PRIORITY = (
    BatteryAction.TERMINATE,
    BatteryAction.HOLD,
    BatteryAction.RTL,
    BatteryAction.SMARTRTL_HOLD,
    BatteryAction.SMARTRTL,
    BatteryAction.NONE,
)


class BatteryLevel(IntEnum):
    """How far the battery failsafe has gone (AP_BattMonitor's Failsafe, in order)."""

    NONE = 0
    LOW = 1
    CRITICAL = 2


class MissionDone(IntEnum):
    """MIS_DONE_BEHAVE values (ArduPilot Rover's)."""

    HOLD = 0
    LOITER = 1
    ACRO = 2
    MANUAL = 3


class GcsFailsafe(IntEnum):
    """FS_GCS_ENABLE values."""

    DISABLED = 0
    ENABLED = 1
    CONTINUE_AUTO = 2


@fast_init
@dataclass(frozen=True, slots=True, kw_only=True)
class StatusText:
    time_s: float
    severity: Severity
    text: str


class ArmingRefusedError(Exception):
    """Arming was refused; the message is the ``PreArm: …`` text for the pilot."""


class CommandRefusedError(ValueError):
    """A command was refused (bad value, wrong mode); the message says why, for the pilot."""


@fast_init
@dataclass(frozen=True, slots=True, kw_only=True)
class VehicleOutput:
    """One control cycle's result."""

    time_s: float
    setpoint: ActuatorSetpoint
    speed_cmd_mps: float
    yaw_rate_cmd_radps: float
    nav: TrackerOutput | None
    mode: ModeNumber
    armed: bool
    #: What the obstacle avoidance made of the tracker's command (``None``: not applied).
    avoid: AvoidanceOutput | None = None


class Vehicle:
    """The autopilot's vehicle state machine around the pure control pipeline."""

    def __init__(
        self,
        model: VehicleModel,
        home: GeoPoint,
        params: ParameterStore | None = None,
        mission: Mission | None = None,
        *,
        sonar_ring: SonarRing | None = None,
    ) -> None:
        self.model = model
        self.params = params or default_store()
        self._read_params()
        self.frame = LocalFrame(home)
        self.estimator: PoseEstimator = self.make_estimator()
        self.tracker: Tracker = LookAheadTracker(model, self.tracker_config())
        self.sonar_ring = sonar_ring
        self.avoidance: Avoidance | None = (
            None if sonar_ring is None else Avoidance(sonar_ring, model, self.avoidance_config())
        )
        self._modes = make_modes()
        # ArduPilot boots in MANUAL (INITIALISING on the wire until the estimator is
        # ready); INITIAL_MODE is entered as soon as it can be (see _initial_mode_checks).
        self._mode: Mode = self._modes[ModeNumber.MANUAL]
        #: Whether the mode's nav command goes through the avoidance (AVOIDING_MODES).
        self._mode_avoids = False
        self._initial_mode_pending = True
        self.armed = False
        self._home_ne = (0.0, 0.0)
        self._home_geo = self.frame.origin
        self._home_changed = False
        self._manual: ManualInput | None = None
        self._directive: DriveTo | HoldAt | None = None
        self._texts: list[StatusText] = []
        self._last_step_s: float | None = None
        #: The latest ``now`` any call brought: what "current" means for the checks.
        self._now_s = 0.0
        # Mission.
        self._mission = Mission()
        self._executor: MissionExecutor | None = None
        #: Whether the vehicle stores its state (a state directory), and why the last
        #: store failed until one succeeds (set by whoever stores it): a vehicle that
        #: cannot remember its changes must not be armed ("PreArm: Storage failed").
        self.has_storage = False
        self.storage_fault: str | None = None
        self.mission_complete = False
        self._mission_started = False
        self._restart_mission = False
        self._start_seq: int | None = None
        self._last_nav_seq = 0
        #: Every item reached, in order, since start-up (the runner's log).
        self.reached: list[int] = []
        self._reached_new: list[int] = []
        # Speeds a DO_CHANGE_SPEED command set outside a mission item.
        self._speed_override_mps: float | None = None
        self._auto_speed_saved_mps: float | None = None
        # GUIDED.
        self._guided_yaw: GuidedYaw | None = None
        self._guided_target: tuple[float, float] | None = None
        self._guided_velocity: tuple[float, float] | None = None
        self._guided_stream_s: float | None = None
        # Failsafes.
        self._failsafe_dr = False
        self._last_sample_s: float | None = None
        #: The last output made on a pose with a sample at most FRESH_POSE_S old.
        self._fresh_output: VehicleOutput | None = None
        self._first_sample_s: float | None = None
        self._board_lost = False
        self._gcs_heard_s: dict[int, float] = {}
        self._gcs_failsafe = False
        self._ekf_count = 0
        self._ekf_due_s: float | None = None
        self._ekf_failsafe = False
        #: GCS heartbeats refused (a system id outside 1-255, or a time that is not finite).
        self.ignored_gcs_heartbeats = 0
        # Battery.
        self._battery: BatterySample | None = None
        self._battery_level = BatteryLevel.NONE
        self._battery_priority: int | None = None
        self._low_volt_since_s: float | None = None
        self._battery_checked_s: float | None = None
        self._crit_volt_since_s: float | None = None
        #: Battery measurements refused (a number that is not finite, or negative).
        self.ignored_battery_samples = 0
        # SMART_RTL's path (oldest first) while armed; None: not recording (full, or off).
        self._srtl_path: list[tuple[float, float]] | None = None
        self._srtl_full = False
        # SIMPLE's frame: the heading at arming.
        self._simple_heading_rad = 0.0
        self._mission_done_due = False
        # Fence.
        self._fence: Fence | None = None
        self._fence_breach: str | None = None
        self._fence_announced = False
        if mission is not None:
            self.set_mission(mission)
        self._initial_mode_checks(0.0)

    # -- what modes read (ModeContext) ---------------------------------------------

    @property
    def pose(self) -> Pose2D:
        return self.estimator.pose

    @property
    def position_valid(self) -> bool:
        est = self.estimator
        if not (est.position_valid and est.yaw_valid):
            return False
        # Dead reckoning is trusted only for so long (FS_DR_TIMEOUT).
        return est.gps_age_s(self._now_s) <= self.params["FS_DR_TIMEOUT"]

    @property
    def executor(self) -> MissionExecutor | None:
        return self._executor

    @property
    def home_ne_m(self) -> tuple[float, float]:
        return self._home_ne

    @property
    def nav_speed_mps(self) -> float:
        """The speed of the mode's path: the mission's in AUTO; otherwise a DO_CHANGE_SPEED
        given in this mode, else RTL_SPEED (RTL, SMART_RTL) or CIRC_SPEED (CIRCLE) when
        set, else the waypoint speed; never above the frame's top speed."""
        mode = self._mode.number
        if mode == ModeNumber.AUTO and self._executor is not None:
            return self._executor.speed_mps
        if self._speed_override_mps is not None:
            return self._speed_override_mps
        own = 0.0
        if mode in (ModeNumber.RTL, ModeNumber.SMART_RTL):
            own = self.params["RTL_SPEED"]
        elif mode == ModeNumber.CIRCLE:
            own = self.params["CIRC_SPEED"]
        if own > 0.0:
            return min(own, self.model.speed_max_mps)
        return self._default_speed()

    @property
    def accept_radius_m(self) -> float:
        return self.params["WP_RADIUS"]

    @property
    def guided_target_ne_m(self) -> tuple[float, float] | None:
        return self._guided_target

    @property
    def guided_velocity_ne_mps(self) -> tuple[float, float] | None:
        """The guided velocity (north, east), already limited to the vehicle's top speed."""
        return self._guided_velocity

    @property
    def guided_yaw(self) -> GuidedYaw | None:
        return self._guided_yaw

    @property
    def manual_input(self) -> ManualInput | None:
        """The pilot's sticks, or None once MANUAL_TIMEOUT_S old (ArduPilot's RC override
        timeout): the sticks are then centred."""
        sticks = self._manual
        if sticks is None or not self._now_s - sticks.time_s <= MANUAL_TIMEOUT_S:
            return None
        return sticks

    @property
    def simple_heading_rad(self) -> float:
        """SIMPLE's frame: the heading the vehicle had when it was last armed."""
        return self._simple_heading_rad

    @property
    def smart_rtl_path(self) -> tuple[tuple[float, float], ...] | None:
        """The path recorded since arming (local NE, oldest first); before the first arming
        only home (ArduPilot's SmartRTL starts from home); None with SRTL_POINTS 0 or once
        the path was full."""
        if self.params["SRTL_POINTS"] <= 0 or self._srtl_full:
            return None
        path = self._srtl_path
        return tuple(path) if path else (self._home_ne,)

    # -- state -----------------------------------------------------------------

    @property
    def mode(self) -> ModeNumber:
        return self._mode.number

    @property
    def mission(self) -> Mission:
        """The mission as it was set (item 0 as uploaded: :attr:`home_item` is home)."""
        return self._mission

    @property
    def home_position(self) -> GeoPoint:
        """Home as a geodetic point (at the EKF origin's altitude: a rover is on the ground)."""
        return self._home_geo

    @property
    def home_item(self) -> MissionItem:
        """Home as mission item 0 reports it (ArduPilot's form of the home slot).

        The mission protocol sends this as seq 0, whatever the uploaded item 0 was:
        an uploaded home only fills the slot, as in ArduPilot, and never moves home.
        """
        home = self.home_position
        return home_item(home.lat_deg, home.lon_deg, home.alt_m)

    def take_home_changed(self) -> bool:
        """Whether home moved since the last call (re-send HOME_POSITION when it did)."""
        changed, self._home_changed = self._home_changed, False
        return changed

    @property
    def mission_state(self) -> MissionState:
        """MISSION_STATE: PAUSED is a mission started and not finished while not in AUTO."""
        if len(self._mission.items) <= 1:
            return MissionState.NO_MISSION
        if self.mission_complete:
            return MissionState.COMPLETE
        if not self._mission_started:
            return MissionState.NOT_STARTED
        if self._mode.number == ModeNumber.AUTO:
            return MissionState.ACTIVE
        return MissionState.PAUSED

    @property
    def mission_current_seq(self) -> int:
        """The item the executor is on in AUTO, else the one AUTO will start at.

        0 with no mission; after completion the last item run (as ArduPilot reports
        it, although AUTO would start again from 1).
        """
        count = len(self._mission.items)
        if count <= 1:
            return 0
        ex = self._executor
        running = ex.current_seq if ex is not None else 0
        if self._mode.number == ModeNumber.AUTO and self._mission_started and running > 0:
            return running
        if self._start_seq is not None:
            return self._start_seq
        if self.mission_complete:
            return self._last_nav_seq if self._last_nav_seq > 0 else count - 1
        if self._mission_started and self.params["MIS_RESTART"] == 0 and running > 0:
            return running
        return 1

    def take_reached(self) -> list[int]:
        """Items reached since the last call, in order, each reach once (the last one too)."""
        reached, self._reached_new = self._reached_new, []
        return reached

    @property
    def fence(self) -> Fence | None:
        return self._fence

    @property
    def fence_breach(self) -> str | None:
        """Why the vehicle is outside the fence (FENCE_ENABLE on), or ``None``."""
        return self._fence_breach if self.params["FENCE_ENABLE"] else None

    @property
    def active_failsafes(self) -> tuple[str, ...]:
        """The failsafes active now, among "board", "gcs", "position", "ekf", "fence", "battery"."""
        active = (
            ("board", self._board_lost),
            ("gcs", self._gcs_failsafe),
            ("position", self._failsafe_dr),
            ("ekf", self._ekf_failsafe),
            ("fence", self.fence_breach is not None),
            ("battery", self._battery_level != BatteryLevel.NONE),
        )
        return tuple(name for name, on in active if on)

    @property
    def failsafe_active(self) -> bool:
        """Any failsafe active now (the heartbeat's system_status 5)."""
        # active_failsafes without its tuples: the node asks this after every frame.
        return (
            self._board_lost
            or self._gcs_failsafe
            or self._failsafe_dr
            or self._ekf_failsafe
            or self.fence_breach is not None
            or self._battery_level != BatteryLevel.NONE
        )

    def make_estimator(self) -> PoseEstimator:
        """The estimator ``AHRS_EKF_TYPE`` selects, configured from the parameters."""
        return build_estimator(self.params, self.frame)

    def tracker_config(self) -> TrackerConfig:
        return TrackerConfig.from_params(self.params)

    def avoidance_config(self) -> AvoidanceConfig:
        return AvoidanceConfig.from_params(self.params)

    @property
    def sonar_health(self) -> dict[int, SonarHealth]:
        """Per sonar id: healthy, or why not (empty without a sonar ring)."""
        return {} if self.avoidance is None else self.avoidance.health

    def executor_config(self) -> ExecutorConfig:
        return ExecutorConfig.from_params(self.params, speed_max_mps=self.model.speed_max_mps)

    @property
    def now_s(self) -> float:
        """The latest ``now`` any call brought (what the arming checks call "now")."""
        return self._now_s

    def apply_params(self, now: float) -> None:
        """Take up parameter changes that are otherwise read only when things are built.

        The tracker's settings (TRK_*) and the mission's (WP_RADIUS, the default speed
        from WP_SPEED/CRUISE_SPEED, unless a speed item or command set another) apply
        from the next cycle. The estimator (AHRS_EKF_TYPE, EK3_*, GPS1_DELAY_MS) is
        chosen when the vehicle is built and stays: a reboot applies those. Everything
        else (failsafes, fence, FS_DR_TIMEOUT, MIS_RESTART) is read when used, or kept as
        an attribute that the next cycle reads again once the store's version has moved.
        """
        self._note_time(now)
        if self.avoidance is not None:
            self.avoidance.config = self.avoidance_config()
        config = self.tracker_config()
        tracker = self.tracker
        if not (isinstance(tracker, LookAheadTracker) and tracker.config == config):
            self.tracker = LookAheadTracker(self.model, config)
            self._directive = None
        ex = self._executor
        if ex is None:
            return
        new = self.executor_config()
        old = ex.config
        if new == old:
            return
        ex.config = new
        if ex.speed_mps == old.speed_mps:
            ex.speed_mps = new.speed_mps
        if self._auto_speed_saved_mps == old.speed_mps:
            self._auto_speed_saved_mps = new.speed_mps
        self._directive = None

    def _read_params(self) -> None:
        """Keep the parameters :meth:`step` reads every cycle as attributes.

        Read again whenever the store's version moves (see :meth:`_sync_params`), at the
        start of the next cycle: a parameter set between two cycles applies at the next
        one, as when it was read by name where used.
        """
        p = self.params
        self._params_read = p
        self._params_version = p.version
        self._fs_board_timeout_s = p["FS_BOARD_TIMEOUT"]
        self._fs_dr_timeout_s = p["FS_DR_TIMEOUT"]
        self._fs_ekf_action = int(p["FS_EKF_ACTION"])
        self._fs_ekf_thresh = p["FS_EKF_THRESH"]
        self._fs_gcs_enable = int(p["FS_GCS_ENABLE"])
        self._fs_gcs_timeout_s = p["FS_GCS_TIMEOUT"]
        self._gcs_sysid = int(p["MAV_GCS_SYSID"])
        self._fence_enable = p["FENCE_ENABLE"]
        self._fence_margin_m = p["FENCE_MARGIN"]
        self._guid_timeout_s = p["GUID_TIMEOUT"]
        self._srtl_accuracy_m = max(p["SRTL_ACCURACY"], 1e-3)
        self._srtl_points = p["SRTL_POINTS"]
        self._oa_type = p["OA_TYPE"]

    def _sync_params(self) -> None:
        """Read the kept parameters again if the store changed (or was replaced)."""
        p = self.params
        if p.version != self._params_version or p is not self._params_read:
            self._read_params()

    def _default_speed(self) -> float:
        return waypoint_speed_mps(self.params)

    def take_status_texts(self) -> list[StatusText]:
        texts, self._texts = self._texts, []
        return texts

    def _say(self, now: float, severity: Severity, text: str) -> None:
        self._texts.append(StatusText(time_s=now, severity=severity, text=text))

    def _note_time(self, now: float) -> None:
        # max(self._now_s, now) for a finite ``now`` (the kept value is always finite).
        if self._now_s < now < math.inf:
            self._now_s = now

    # -- mission commands ----------------------------------------------------------

    def set_mission(self, mission: Mission) -> None:
        """Replace the mission; AUTO restarts it from the first item at the next step."""
        self._mission = mission
        self._executor = MissionExecutor(
            mission=self._mission,
            frame=self.frame,
            config=self.executor_config(),
            home_n_m=self._home_ne[0],
            home_e_m=self._home_ne[1],
        )
        # In AUTO after the end, ArduPilot stays done: a new mission waits for AUTO to be
        # entered again (or an item to be chosen with MISSION_SET_CURRENT).
        done_in_auto = self.mission_complete and self._mode.number == ModeNumber.AUTO
        self.mission_complete = done_in_auto and len(mission.items) > 1
        self._mission_started = False
        self._start_seq = None
        self._last_nav_seq = 0
        self._auto_speed_saved_mps = None
        self._directive = None
        # A new executor has not started; in AUTO the next step starts it (no ``now`` here).
        self._restart_mission = self._mode.number == ModeNumber.AUTO and not done_in_auto

    def set_mission_current(self, seq: int, now: float) -> None:
        """Go to item ``seq`` now in AUTO; otherwise make it where AUTO starts.

        Refused (:class:`CommandRefusedError`) for item 0 (home) or past the end.
        """
        self._note_time(now)
        self._check_seq(seq)
        ex = self._executor
        if self._mode.number == ModeNumber.AUTO and ex is not None and self.mission_complete:
            # ArduPilot: after the end the item is only chosen (NOT_STARTED) and runs when
            # AUTO is entered again.
            self._start_seq = seq
            self.mission_complete = False
            self._mission_started = False
            return
        if self._mode.number == ModeNumber.AUTO and ex is not None:
            self._restart_mission = False
            self.mission_complete = False
            self._mission_started = True
            self._auto_speed_saved_mps = None
            ex.start(now, self.pose, seq)
            self._directive = None
            self.tracker.clear()
            self._drain_executor_events(now)
            return
        self._start_seq = seq
        self.mission_complete = False

    def _check_seq(self, seq: int) -> None:
        count = len(self._mission.items)
        if isinstance(seq, bool) or not isinstance(seq, int):
            raise CommandRefusedError(f"Mission item {seq!r} is not a whole number")
        if count <= 1:
            raise CommandRefusedError("No mission")
        if not 1 <= seq < count:
            raise CommandRefusedError(f"Mission has no item {seq} (items 1 to {count - 1})")

    def start_mission(self, now: float, first_seq: int | None = None) -> None:
        """MISSION_START: AUTO, at ``first_seq`` or where AUTO starts; arming is unchanged.

        Already in AUTO, only a ``first_seq`` changes anything (a jump there). Raises
        :class:`CommandRefusedError` for a bad item and
        :class:`~autopilot.modes.ModeRefusedError` when AUTO cannot be entered.
        """
        self._note_time(now)
        if first_seq is not None:
            self._check_seq(first_seq)
        if self._mode.number == ModeNumber.AUTO:
            if first_seq is not None:
                self.set_mission_current(first_seq, now)
            return
        before = self._start_seq
        if first_seq is not None:
            self._start_seq = first_seq
        try:
            self.set_mode(ModeNumber.AUTO, now)
        except ModeRefusedError:
            self._start_seq = before
            raise

    def set_speed(self, speed_mps: float, now: float) -> None:
        """DO_CHANGE_SPEED outside a mission: the speed of AUTO, RTL or GUIDED.

        In AUTO it is the mission's speed until a mission item changes it or AUTO is
        left (the mission's own speed comes back); in RTL and GUIDED it lasts until
        the mode changes (also in SMART_RTL and CIRCLE). A GUIDED velocity sets its
        own speed. Refused for a speed that is not a positive number up to the
        vehicle's top speed, and in the modes without a speed of their own (MANUAL,
        ACRO, STEERING, HOLD, LOITER, SIMPLE), as ArduPilot refuses it there.
        """
        self._note_time(now)
        if not (isinstance(speed_mps, int | float) and math.isfinite(speed_mps)):
            raise CommandRefusedError(f"Speed {speed_mps} is not a number")
        if speed_mps <= 0.0:
            raise CommandRefusedError(f"Speed {speed_mps:g} m/s is not positive")
        top = self.model.speed_max_mps
        if speed_mps > top:
            raise CommandRefusedError(f"Speed {speed_mps:g} m/s is above the top {top:g} m/s")
        mode = self._mode.number
        ex = self._executor
        if mode == ModeNumber.AUTO and ex is not None:
            if self._auto_speed_saved_mps is None:
                self._auto_speed_saved_mps = ex.speed_mps
            ex.speed_mps = float(speed_mps)
        elif mode in SPEED_MODES:
            self._speed_override_mps = float(speed_mps)
        else:
            # As ArduPilot (measured on its SITL): FAILED in MANUAL, ACRO, STEERING, HOLD,
            # LOITER and SIMPLE, which have no speed of their own to change.
            raise CommandRefusedError(f"{mode.name} has no speed to change")

    # -- home ------------------------------------------------------------------------

    def set_home_ne(self, n_m: float, e_m: float, now: float) -> None:
        """Move home (RTL goes there, :attr:`home_item` reports it); the EKF origin stays."""
        self._note_time(now)
        if not (math.isfinite(n_m) and math.isfinite(e_m)):
            raise CommandRefusedError("Home position is not a number")
        if math.hypot(n_m, e_m) > HOME_MAX_DISTANCE_M:
            raise CommandRefusedError("Home is too far from the EKF origin")
        self._move_home(float(n_m), float(e_m))

    def set_home_to_current(self, now: float) -> None:
        """DO_SET_HOME with param1 = 1: home where the vehicle is (needs a position)."""
        self._note_time(now)
        if not self.position_valid:
            raise CommandRefusedError("Home needs a position estimate")
        pose = self.pose
        self.set_home_ne(pose.n_m, pose.e_m, now)

    def _move_home(self, n_m: float, e_m: float) -> None:
        self._home_ne = (n_m, e_m)
        lat, lon, _ = self.frame.to_geodetic(n_m, e_m, 0.0)
        self._home_geo = GeoPoint(lat_deg=lat, lon_deg=lon, alt_m=self.frame.origin.alt_m)
        self._home_changed = True
        ex = self._executor
        if ex is not None:
            ex.home_n_m, ex.home_e_m = n_m, e_m

    # -- modes and arming ----------------------------------------------------------

    def set_mode(self, number: ModeNumber, now: float) -> None:
        """Switch mode or raise :class:`ModeRefusedError` (the old mode stays in force)."""
        self._note_time(now)
        new = self._modes[number]
        if new is self._mode:
            return
        new.enter(self, now)
        self._initial_mode_pending = False
        old = self._mode
        old.exit(self, now)
        self._mode = new
        self._mode_avoids = new.number in AVOIDING_MODES
        self._directive = None
        self.tracker.clear()
        if self.avoidance is not None:
            self.avoidance.reset()
        # A commanded speed belongs to the mode it was given in.
        self._speed_override_mps = None
        ex = self._executor
        if old.number == ModeNumber.AUTO and ex is not None:
            if self._auto_speed_saved_mps is not None:
                ex.speed_mps = self._auto_speed_saved_mps
            self._auto_speed_saved_mps = None
        if number == ModeNumber.GUIDED:
            # As ArduPilot: entering GUIDED stops until a new target arrives.
            self._guided_yaw = None
            self._guided_target = None
            self._guided_velocity = None
            self._guided_stream_s = None
        if number == ModeNumber.AUTO:
            self._start_mission(now)

    def _start_mission(self, now: float) -> None:
        """Start or resume the mission on entering AUTO (see the module docstring)."""
        self._restart_mission = False
        ex = self._executor
        if ex is None:
            return
        chosen, self._start_seq = self._start_seq, None
        resume = False
        if chosen is not None:
            seq = chosen
        elif self.mission_complete or not self._mission_started or self.params["MIS_RESTART"]:
            seq = 1  # a new or finished mission, or MIS_RESTART 1: from the beginning
        else:
            seq = max(ex.current_seq, 1)
            resume = True
        self.mission_complete = False
        self._mission_started = True
        self._auto_speed_saved_mps = None
        ex.start(now, self.pose, seq, resume=resume)
        self._drain_executor_events(now)

    def arm(self, now: float, force: bool = False) -> None:
        """Arm, or raise :class:`ArmingRefusedError` with the ``PreArm:`` reason."""
        if self.armed:
            return
        self._note_time(now)
        if not force:
            reason = self.prearm_failure()
            if reason is not None:
                raise ArmingRefusedError(f"PreArm: {reason}")
        self.armed = True
        self._simple_heading_rad = self.pose.yaw_rad
        # SMART_RTL records the path from where the vehicle is armed (ArduPilot's too).
        self._srtl_path = [] if self.params["SRTL_POINTS"] > 0 else None
        self._srtl_full = False
        self._sync_params()
        if self.position_valid:
            self._srtl_record(now, self.pose)
        self._say(now, Severity.INFO, "Throttle armed")

    def disarm(self, now: float) -> None:
        if self.armed:
            self.armed = False
            self._say(now, Severity.INFO, "Throttle disarmed")

    def prearm_failure(self) -> str | None:
        """The first failing arming check, or ``None`` when all pass."""
        if self.storage_fault is not None:
            return f"Storage failed: {self.storage_fault}"
        last_sample = self._last_sample_s
        if last_sample is None:
            return "Board not connected"
        if self._now_s - last_sample > self.params["FS_BOARD_TIMEOUT"]:
            return "Board link lost"
        if not self._mode.allows_arming:
            return "Mode not armable"  # ArduPilot's words (RTL, SMART_RTL)
        gps = self.estimator.last_gps
        if gps is None or gps.fix_type < GpsFixType.FIX_3D:
            return "GPS: no 3D fix"
        # The estimator's own reason first: it says what is missing.
        problem = self.estimator.health(self._now_s).problem()
        if problem is not None:
            return problem
        if not self.position_valid:
            return "Position estimate not ready"
        if self._mode.number == ModeNumber.AUTO and not self._mission.has_nav_items():
            return "Mission has no navigation items"
        fence = self._fence
        if self.params["FENCE_ENABLE"] and fence is not None:
            pose = self.pose
            reason = fence.breach(pose.n_m, pose.e_m, self.params["FENCE_MARGIN"])
            if reason is not None:
                return f"Fence breached: {reason}"
        return self._battery_prearm_failure()

    # -- GUIDED -----------------------------------------------------------------------

    def set_guided_target(
        self, n_m: float, e_m: float, now: float, *, streamed: bool = False
    ) -> None:
        """Drive to (n_m, e_m) and stop there; only in GUIDED.

        A DO_REPOSITION target (``streamed=False``) stands until replaced; a streamed
        one (SET_POSITION_TARGET_*) must be refreshed within GUID_TIMEOUT.
        """
        self._note_time(now)
        if not (math.isfinite(n_m) and math.isfinite(e_m)):
            raise CommandRefusedError("Guided target is not a number")
        self._check_guided()
        self._guided_target = (float(n_m), float(e_m))
        self._guided_velocity = None
        self._guided_yaw = None
        self._guided_stream_s = now if streamed else None

    def set_guided_velocity(self, vn_mps: float, ve_mps: float, now: float) -> None:
        """Drive along (vn, ve), at most at the top speed; only in GUIDED, always streamed."""
        self._note_time(now)
        if not (math.isfinite(vn_mps) and math.isfinite(ve_mps)):
            raise CommandRefusedError("Guided velocity is not a number")
        self._check_guided()
        speed = math.hypot(vn_mps, ve_mps)
        top = self.model.speed_max_mps
        scale = top / speed if speed > top else 1.0
        self._guided_velocity = (float(vn_mps) * scale, float(ve_mps) * scale)
        self._guided_target = None
        self._guided_yaw = None
        self._guided_stream_s = now

    def set_guided_yaw(
        self,
        now: float,
        *,
        heading_rad: float | None = None,
        yaw_rate_radps: float | None = None,
        speed_mps: float = 0.0,
    ) -> None:
        """Turn to ``heading_rad`` (or at ``yaw_rate_radps``) at ``speed_mps``; only in GUIDED.

        ArduPilot Rover's heading-and-speed and turn-rate-and-speed targets (a
        SET_POSITION_TARGET_* with only a yaw or yaw rate, SET_ATTITUDE_TARGET): at zero
        speed a differential frame pivots to the heading; an Ackermann frame cannot turn
        in place and stays. Streamed: it must be refreshed within GUID_TIMEOUT. The speed
        is limited to the top speed (backwards too).
        """
        self._note_time(now)
        values = [v for v in (heading_rad, yaw_rate_radps, speed_mps) if v is not None]
        if not all(isinstance(v, int | float) and math.isfinite(v) for v in values):
            raise CommandRefusedError("Guided heading is not a number")
        if (heading_rad is None) == (yaw_rate_radps is None):
            raise CommandRefusedError("Guided heading needs a heading or a turn rate")
        self._check_guided()
        top = self.model.speed_max_mps
        self._guided_yaw = GuidedYaw(
            heading_rad=None if heading_rad is None else float(heading_rad),
            yaw_rate_radps=None if yaw_rate_radps is None else float(yaw_rate_radps),
            speed_mps=max(-top, min(top, float(speed_mps))),
        )
        self._guided_target = None
        self._guided_velocity = None
        self._guided_stream_s = now

    def _check_guided(self) -> None:
        if self._mode.number != ModeNumber.GUIDED:
            raise CommandRefusedError(f"Guided setpoints need GUIDED, not {self._mode.number.name}")

    def set_manual_input(self, sticks: ManualInput) -> None:
        self._manual = sticks

    # -- fence and ground station ------------------------------------------------------

    def set_fence(self, plan: Mission) -> Fence:
        """Use the fence a plan describes (an empty plan: none); raises MissionError."""
        fence = Fence.from_mission(plan, self.frame)
        self._fence = fence if plan.items else None
        if self.avoidance is not None:
            self.avoidance.fence = self._fence
        self._fence_breach = None
        self._fence_announced = False
        return fence

    def note_gcs_heartbeat(self, sysid: int, now: float) -> None:
        """A ground station's heartbeat (the GCS failsafe watches MAV_GCS_SYSID's)."""
        if isinstance(sysid, bool) or not isinstance(sysid, int) or not 1 <= sysid <= 255:
            self.ignored_gcs_heartbeats += 1
            return
        if not math.isfinite(now):
            self.ignored_gcs_heartbeats += 1
            return
        self._gcs_heard_s[sysid] = max(now, self._gcs_heard_s.get(sysid, now))

    # -- the control cycle -------------------------------------------------------

    def handle_samples(self, samples: Iterable[SensorSample], now: float | None = None) -> None:
        """Feed the estimator; any sample also proves the board link alive.

        The link is alive as of ``now`` when given, else of the newest sample's time.
        """
        # The newest finite time: -inf while there is none (NaN and ±inf never count).
        latest = -math.inf
        ranges: list[RangeSample] | None = None
        estimator = self.estimator
        handle = estimator.handle
        # An estimator that offers its handlers by sample class is handed each sample
        # straight (one look-up), not through its own handle.
        routes: Mapping[type, Callable[[Any], None]] = getattr(estimator, "handlers", _NO_ROUTES)
        inf = math.inf
        any_sample = False
        for sample in samples:
            any_sample = True
            route = routes.get(type(sample))
            if route is not None:
                route(sample)
            elif isinstance(sample, RangeSample):
                if ranges is None:
                    ranges = [sample]
                else:
                    ranges.append(sample)
            else:
                handle(sample)
            t = sample.time_s
            if latest < t < inf:
                latest = t
        if now is not None:
            latest = now if any_sample and -inf < now < inf else -inf
        if latest > -inf:
            last = self._last_sample_s
            if last is None or latest > last:
                self._last_sample_s = latest
        if self._first_sample_s is None:
            self._first_sample_s = latest if latest > -inf else None
        avoidance = self.avoidance
        if avoidance is not None and ranges:
            # Placed with the pose the estimator has now, after this batch's other samples.
            pose = self.pose if self.position_valid else None
            for r in ranges:
                avoidance.handle_range(r, pose)

    def handle_battery(self, sample: BatterySample) -> None:
        """The board's battery measurement (the battery failsafe judges the latest)."""
        numbers = (sample.time_s, sample.voltage_v, sample.current_a, sample.consumed_mah)
        if not all(isinstance(x, int | float) and math.isfinite(x) for x in numbers) or (
            sample.voltage_v < 0.0 or sample.consumed_mah < 0.0
        ):
            self.ignored_battery_samples += 1
            return
        self._battery = sample

    @property
    def battery(self) -> BatterySample | None:
        """The latest battery measurement accepted (None before the first)."""
        return self._battery

    @property
    def battery_level(self) -> BatteryLevel:
        """The battery failsafe level reached since start-up."""
        return self._battery_level

    def step(self, now: float) -> VehicleOutput:
        # Every cycle: the parameters are kept attributes (read again when the store
        # changes), the pose and its validity are read once, and the checks with nothing
        # to do are skipped here rather than called.
        params = self.params
        if params.version != self._params_version or params is not self._params_read:
            self._read_params()
        last_step = self._last_step_s
        dt = 0.0
        if last_step is not None:
            elapsed = now - last_step
            dt = elapsed if elapsed > 0.0 else 0.0  # max(0.0, elapsed), NaN included
        self._last_step_s = now
        if self._now_s < now < math.inf:  # _note_time(now)
            self._now_s = now
        last_sample = self._last_sample_s
        if self._board_lost or (
            last_sample is not None and now - last_sample > self._fs_board_timeout_s
        ):  # else: the link is and was alive, nothing to do (_board_checks' test)
            self._board_checks(now)
        valid = self._estimator_checks(now)
        due = self._ekf_due_s
        if due is None or not now < due - 1e-9 or not self.armed or self._fs_ekf_action == 0:
            self._ekf_checks(now)  # else: not due yet (_ekf_checks' test)
        if self._gcs_heard_s or self._gcs_failsafe:  # no heartbeat ever heard: nothing to do
            self._gcs_checks(now)
        if self._fence_enable or self._fence_breach is not None:  # else: nothing to judge
            self._fence_checks(now, valid)
        checked = self._battery_checked_s
        if not (
            self.armed
            and self._battery is not None
            and checked is not None
            and 0.0 <= now - checked < BATTERY_CHECK_PERIOD_S
        ):  # else: judged less than a period ago, nothing to do (_battery_checks' test)
            self._battery_checks(now)
        if self._guided_stream_s is not None:
            self._guided_watchdog(now)
        avoidance = self.avoidance
        if avoidance is not None and avoidance.health_due(now):
            self._sonar_checks(now)
        if self._initial_mode_pending:
            self._initial_mode_checks(now)
        if not self.armed:
            # Nothing moves, and nothing progresses: the leg restarts when armed.
            self._directive = None
            self.tracker.clear()
            return self._output(now, 0.0, 0.0, None)
        # The estimate does not change within a cycle: one pose for all of it.
        pose = self.estimator.pose
        path = self._srtl_path
        if valid and path is not None:
            # Within SRTL_ACCURACY of the last point: nothing to record (_srtl_record's
            # first test, made here because it is the answer nearly every cycle).
            if not path:
                self._srtl_record(now, pose)
            else:
                last_n, last_e = path[-1]
                if not math.hypot(pose.n_m - last_n, pose.e_m - last_e) < self._srtl_accuracy_m:
                    self._srtl_record(now, pose)
        if self._restart_mission and self._mode.number == ModeNumber.AUTO:
            self._start_mission(now)
        command: ModeCommand = self._mode.update(self, now)
        if self._executor is not None:
            self._drain_executor_events(now)
        if self._mission_done_due:
            self._mission_done_due = False
            if self._mission_done(now):
                command = self._mode.update(self, now)
        if command.say is not None:
            self._say(now, Severity.INFO, command.say)
        v, w = 0.0, 0.0
        nav: TrackerOutput | None = None
        directive = command.directive
        if command.manual is not None:
            v, w = self._manual_to_command(command.manual)
            sticks = command.manual
            model = self.model
            if isinstance(model, Ackermann) and v == 0.0 and math.isfinite(sticks.steering_norm):
                # MANUAL steers the wheels whatever the throttle, as ArduPilot's.
                steer = max(-1.0, min(1.0, sticks.steering_norm))
                setpoint = ThrottleSteeringCommand(
                    time_s=now, throttle_norm=0.0, steering_norm=steer
                )
                return self._output(now, 0.0, 0.0, None, setpoint=setpoint)
        elif command.drive is not None:
            self._directive = None
            self.tracker.clear()
            drive = command.drive
            if math.isfinite(drive.speed_mps) and math.isfinite(drive.yaw_rate_radps):
                v, w = drive.speed_mps, drive.yaw_rate_radps
            model = self.model
            if isinstance(model, Ackermann) and v == 0.0 and w != 0.0:
                # A car cannot turn on the spot: as ArduPilot, it stays and turns its
                # wheels the way it would turn (at full lock for a full turn rate).
                steer = max(-1.0, min(1.0, w / model.turn_rate_max_radps))
                setpoint = ThrottleSteeringCommand(
                    time_s=now, throttle_norm=0.0, steering_norm=steer
                )
                return self._output(now, 0.0, w, None, setpoint=setpoint)
        elif isinstance(directive, DriveTo):
            tracker = self.tracker
            current = self._directive
            # The executor hands out the same directive for a whole leg: `is` first.
            new_leg = (directive is not current and directive != current) or tracker.leg is None
            prev = self._fresh_output
            if not new_leg and prev is not None and prev.nav is not None and self._pose_stale(now):
                # No sample for a while: the pose stands still, and the tracker run on it
                # would speed up to catch its reference (to the top speed within a second).
                # The last command made on a fresh pose holds until samples come back or
                # the board-link failsafe holds the vehicle.
                return self._output(
                    now, prev.speed_cmd_mps, prev.yaw_rate_cmd_radps, prev.nav, prev.avoid
                )
            if new_leg:
                if self.avoidance is not None and directive != current:
                    self.avoidance.new_leg()
                self._directive = directive
                tracker.set_leg(
                    Leg(
                        origin_n_m=directive.origin_n_m,
                        origin_e_m=directive.origin_e_m,
                        dest_n_m=directive.dest_n_m,
                        dest_e_m=directive.dest_e_m,
                        speed_mps=directive.speed_mps,
                        stop_at_end=directive.stop_at_end,
                        next_bearing_rad=directive.next_bearing_rad,
                        accept_radius_m=directive.accept_radius_m,
                    ),
                    pose,
                )
            if dt > 0.0:
                nav = tracker.update(pose, dt)
                v, w = nav.speed_mps, nav.yaw_rate_radps
                if self.avoidance is not None and self._mode_avoids and self._oa_type == 1:
                    avoid = self._avoid(now, nav, v, w, pose)
                    if avoid is not None:
                        leg = tracker.leg
                        if avoid.state != AvoidState.CLEAR and leg is not None:
                            # Off the leg on a detour: the reference (which would wait for
                            # the vehicle where it left) rejoins abreast of it, so the leg
                            # resumes from there once clear.
                            tracker.set_leg(leg, pose)
                        return self._output(now, avoid.speed_mps, avoid.yaw_rate_radps, nav, avoid)
        else:
            self._directive = directive
            self.tracker.clear()
        return self._output(now, v, w, nav)

    def _avoid(
        self, now: float, nav: TrackerOutput, v: float, w: float, pose: Pose2D
    ) -> AvoidanceOutput | None:
        """The tracker's command through the avoidance (the caller checked the mode and
        OA_TYPE); ``None`` while it has nothing to avoid."""
        avoidance = self.avoidance
        leg = self.tracker.leg
        if avoidance is None or leg is None:
            return None
        if avoidance.idle:
            avoidance.note_progress(now, (nav.along_m, nav.xtrack_m, nav.wp_dist_m))
            return None
        # The detour heads for a point on the leg beyond the reference (which waits for the
        # vehicle, and may sit inside the obstacle), so it never circles it.
        length = leg.length_m
        goal_n, goal_e = leg.dest_n_m, leg.dest_e_m
        if length > 1e-9:
            _, ref_along = leg.offsets(nav.ref_n_m, nav.ref_e_m)
            ahead = 2.0 * avoidance.config.lookahead_m + avoidance.front_m
            along = min(length, max(nav.along_m, ref_along) + ahead)
            goal_n = leg.origin_n_m + (leg.dest_n_m - leg.origin_n_m) * along / length
            goal_e = leg.origin_e_m + (leg.dest_e_m - leg.origin_e_m) * along / length
        goal = math.atan2(goal_e - pose.e_m, goal_n - pose.n_m)
        progress = (nav.along_m, nav.xtrack_m, nav.wp_dist_m)
        return avoidance.update(
            now, pose, v, w, nav.target_bearing_rad, goal, leg.speed_mps, progress
        )

    def _sonar_checks(self, now: float) -> None:
        """Judge the sonars and announce every change of their health."""
        avoidance = self.avoidance
        if avoidance is None or not avoidance.health_due(now):
            return
        avoidance.check_health(now, self.pose, self._first_sample_s)
        for sensor_id, health in avoidance.take_health_changes():
            if health.ok:
                self._say(now, Severity.INFO, f"Sonar {sensor_id} healthy again")
            else:
                self._say(now, Severity.WARNING, f"Sonar {sensor_id} unhealthy: {health.reason}")

    def _output(
        self,
        now: float,
        v: float,
        w: float,
        nav: TrackerOutput | None,
        avoid: AvoidanceOutput | None = None,
        *,
        setpoint: ActuatorSetpoint | None = None,
    ) -> VehicleOutput:
        out = VehicleOutput(
            time_s=now,
            setpoint=self.model.mix(v, w, now) if setpoint is None else setpoint,
            speed_cmd_mps=v,
            yaw_rate_cmd_radps=w,
            nav=nav,
            mode=self._mode.number,
            armed=self.armed,
            avoid=avoid,
        )
        last = self._last_sample_s
        if last is not None and now - last <= FRESH_POSE_S:
            self._fresh_output = out
        return out

    def _pose_stale(self, now: float) -> bool:
        """No sample has come for POSE_STALE_S (the pose is no longer being updated)."""
        last = self._last_sample_s
        return last is not None and now - last > POSE_STALE_S

    # -- failsafes -----------------------------------------------------------------------

    def _failsafe_action(self, action: int, now: float) -> str | None:
        """Take FS_ACTION / FENCE_ACTION ``action``; the name of the mode it led to."""
        tries: tuple[ModeNumber, ...] = ()
        if action == FailsafeAction.RTL:
            tries = (ModeNumber.RTL,)
        elif action == FailsafeAction.SMARTRTL_OR_RTL:
            tries = (ModeNumber.SMART_RTL, ModeNumber.RTL)
        elif action == FailsafeAction.SMARTRTL_OR_HOLD:
            tries = (ModeNumber.SMART_RTL,)
        for number in tries:
            try:
                self.set_mode(number, now)
            except ModeRefusedError:
                continue  # no path or no position: the next, then HOLD, as ArduPilot
            return number.name
        if action == FailsafeAction.NONE:
            return None
        self.set_mode(ModeNumber.HOLD, now)
        return ModeNumber.HOLD.name

    def _board_checks(self, now: float) -> None:
        """No sensor sample for FS_BOARD_TIMEOUT: say so, and HOLD when armed."""
        last = self._last_sample_s
        if last is None:
            return  # never connected: the arming check says so
        lost = now - last > self._fs_board_timeout_s
        if lost and not self._board_lost:
            self._board_lost = True
            if self.armed:
                self.set_mode(ModeNumber.HOLD, now)
                self._say(now, Severity.CRITICAL, "Failsafe: board link lost, HOLD")
            else:
                self._say(now, Severity.CRITICAL, "Failsafe: board link lost")
        elif not lost and self._board_lost:
            self._board_lost = False
            self._say(now, Severity.INFO, "Failsafe cleared: board link restored")

    def _gcs_checks(self, now: float) -> None:
        """ArduPilot Rover's GCS failsafe (see the module docstring)."""
        enabled = self._fs_gcs_enable
        last = self._gcs_heard_s.get(self._gcs_sysid) if self._gcs_heard_s else None
        lost = (
            last is not None
            and enabled != GcsFailsafe.DISABLED
            and now - last > self._fs_gcs_timeout_s
        )
        if self._gcs_failsafe:
            if not lost:
                self._gcs_failsafe = False
                self._say(now, Severity.INFO, "Failsafe cleared: GCS heartbeat restored")
            return
        if not (lost and self.armed):
            return
        self._gcs_failsafe = True
        if enabled == GcsFailsafe.CONTINUE_AUTO and self._mode.number == ModeNumber.AUTO:
            self._say(now, Severity.CRITICAL, "Failsafe: GCS heartbeat lost, continuing AUTO")
            return
        action = self._failsafe_action(int(self.params["FS_ACTION"]), now)
        text = "Failsafe: GCS heartbeat lost"
        self._say(now, Severity.CRITICAL, text if action is None else f"{text}, {action}")

    def _fence_checks(self, now: float, position_valid: bool) -> None:
        """A new breach while armed: FENCE_ACTION; the breach is kept while disarmed too."""
        fence = self._fence
        if not self._fence_enable or fence is None:
            self._fence_breach = None
            self._fence_announced = False
            return
        if not position_valid:
            return  # where we are is unknown: the last verdict stands
        pose = self.pose
        margin = self._fence_margin_m
        reason = fence.breach(pose.n_m, pose.e_m, margin)
        # Hysteresis: a vehicle stopped on the line must not breach again at every
        # wobble of the estimate. A breach clears only once well back inside.
        if (
            reason is None
            and self._fence_breach is not None
            and fence.breach(pose.n_m, pose.e_m, margin + FENCE_CLEAR_M) is not None
        ):
            return
        if reason is None:
            if self._fence_breach is not None and self._fence_announced:
                self._say(now, Severity.INFO, "Fence breach cleared")
            self._fence_breach = None
            self._fence_announced = False
            return
        new = self._fence_breach is None
        self._fence_breach = reason
        if not (new and self.armed):
            return
        self._fence_announced = True
        action = self._failsafe_action(int(self.params["FENCE_ACTION"]), now)
        text = f"Fence breach: {reason}"
        self._say(now, Severity.CRITICAL, text if action is None else f"{text}, {action}")

    def _battery_conditions(self) -> tuple[bool, bool, bool, bool]:
        """(low voltage, low capacity, critical voltage, critical capacity) as measured now."""
        b = self._battery
        if b is None:
            return False, False, False, False
        p = self.params
        volts = b.voltage_v
        left_mah = p["BATT_CAPACITY"] - b.consumed_mah

        def below_v(limit: float) -> bool:
            return volts > 0.0 and limit > 0.0 and volts < limit

        def below_mah(limit: float) -> bool:
            return limit > 0.0 and left_mah < limit

        return (
            below_v(p["BATT_LOW_VOLT"]),
            below_mah(p["BATT_LOW_MAH"]),
            below_v(p["BATT_CRT_VOLT"]),
            below_mah(p["BATT_CRT_MAH"]),
        )

    def _battery_checks(self, now: float) -> None:
        """AP_BattMonitor's failsafe levels with Rover's actions (see the module docstring)."""
        if not self.armed or self._battery is None:
            # ArduPilot judges (and times) the levels only while armed.
            self._low_volt_since_s = self._crit_volt_since_s = None
            return
        checked = self._battery_checked_s
        if checked is not None and 0.0 <= now - checked < BATTERY_CHECK_PERIOD_S:
            return  # judged at 10 Hz, as AP_BattMonitor's failsafe is
        self._battery_checked_s = now
        low_v, low_c, crit_v, crit_c = self._battery_conditions()
        timer_s = self.params["BATT_LOW_TIMER"]

        def lasted(since: float | None, on: bool) -> tuple[float | None, bool]:
            if not on:
                return None, False
            if since is None:
                return now, False
            return since, timer_s > 0.0 and now - since > timer_s

        self._crit_volt_since_s, crit_v_long = lasted(self._crit_volt_since_s, crit_v)
        self._low_volt_since_s, low_v_long = lasted(self._low_volt_since_s, low_v)
        if crit_v_long or crit_c:
            level = BatteryLevel.CRITICAL
        elif low_v_long or low_c:
            level = BatteryLevel.LOW
        else:
            return
        if level <= self._battery_level:
            return
        self._battery_level = level
        critical = level == BatteryLevel.CRITICAL
        param = "BATT_FS_CRT_ACT" if critical else "BATT_FS_LOW_ACT"
        action = BatteryAction(int(self.params[param]))
        priority = BATTERY_ACTION_PRIORITY.index(action)
        taken: str | None = None
        if self._battery_priority is None or priority <= self._battery_priority:
            self._battery_priority = priority
            taken = self._battery_action(action, now)
        b = self._battery
        text = (
            f"Battery 1 is {'critical' if critical else 'low'} {b.voltage_v:.2f}V "
            f"used {b.consumed_mah:.0f} mAh"
        )
        self._say(now, Severity.CRITICAL, text if taken is None else f"{text}, {taken}")

    def _battery_action(self, action: BatteryAction, now: float) -> str | None:
        """Take a battery failsafe action; what it led to (None: nothing)."""
        if action == BatteryAction.TERMINATE:
            self.disarm(now)
            return "disarmed"
        mapped = {
            BatteryAction.NONE: FailsafeAction.NONE,
            BatteryAction.RTL: FailsafeAction.RTL,
            BatteryAction.HOLD: FailsafeAction.HOLD,
            BatteryAction.SMARTRTL: FailsafeAction.SMARTRTL_OR_RTL,
            BatteryAction.SMARTRTL_HOLD: FailsafeAction.SMARTRTL_OR_HOLD,
        }[action]
        return self._failsafe_action(mapped, now)

    def _battery_prearm_failure(self) -> str | None:
        """AP_BattMonitor's arming checks, in its order."""
        p = self.params
        if self._battery_level != BatteryLevel.NONE:
            return "Battery failsafe"
        b = self._battery
        if b is not None:
            if p["BATT_ARM_VOLT"] > 0.0 and b.voltage_v < p["BATT_ARM_VOLT"]:
                return "Battery 1 below minimum arming voltage"
            left_mah = p["BATT_CAPACITY"] - b.consumed_mah
            if p["BATT_ARM_MAH"] > 0 and left_mah < p["BATT_ARM_MAH"]:
                return "Battery 1 below minimum arming capacity"
            names = (
                "low voltage failsafe",
                "low capacity failsafe",
                "critical voltage failsafe",
                "critical capacity failsafe",
            )
            for name, on in zip(names, self._battery_conditions(), strict=True):
                if on:
                    return f"Battery 1 {name}"
        if 0.0 < p["BATT_LOW_MAH"] < p["BATT_CRT_MAH"]:
            return "Battery 1 capacity failsafe critical > low"
        if 0.0 < p["BATT_LOW_VOLT"] < p["BATT_CRT_VOLT"]:
            return "Battery 1 voltage failsafe critical > low"
        return None

    def _guided_watchdog(self, now: float) -> None:
        """A streamed guided setpoint older than GUID_TIMEOUT: stop until the next one."""
        since = self._guided_stream_s
        if since is None or self._mode.number != ModeNumber.GUIDED:
            return
        if now - since <= self._guid_timeout_s:
            return
        self._guided_target = None
        self._guided_velocity = None
        self._guided_yaw = None
        self._guided_stream_s = None
        self._say(now, Severity.WARNING, "Guided setpoint timeout, stopping")

    def _estimator_checks(self, now: float) -> bool:
        """Announce the estimator's events; HOLD when the position can no longer be trusted.

        Returns :attr:`position_valid`, which holds for the rest of the cycle.
        """
        est = self.estimator
        est.note_time(now)
        for event in est.take_events():
            self._say(now, Severity.WARNING if event.warning else Severity.INFO, event.text)
        # position_valid, with FS_DR_TIMEOUT kept.
        valid = (
            est.position_valid
            and est.yaw_valid
            and est.gps_age_s(self._now_s) <= self._fs_dr_timeout_s
        )
        if valid:
            self._failsafe_dr = False
            return True
        if self._failsafe_dr or not self._mode.requires_position:
            return False
        self._failsafe_dr = True
        since = est.gps_age_s(now)
        self._say(now, Severity.CRITICAL, f"Failsafe: no GPS for {since:.0f} s, HOLD")
        self.set_mode(ModeNumber.HOLD, now)
        return False

    def _ekf_checks(self, now: float) -> None:
        """ArduPilot Rover's EKF failsafe (see the module docstring)."""
        action = self._fs_ekf_action
        if action == 0 or not self.armed:
            self._ekf_count = 0
            self._ekf_due_s = None
            if self._ekf_failsafe:
                self._ekf_failsafe = False
                self._say(now, Severity.INFO, "EKF failsafe cleared")
            return
        due = self._ekf_due_s
        if due is not None and now < due - 1e-9:
            return
        self._ekf_due_s = now + EKF_CHECK_PERIOD_S
        threshold = self._fs_ekf_thresh
        over = sum(1 for r in self.estimator.test_ratios() if r >= threshold)  # NaN: not
        if over >= 2:
            self._ekf_count = min(EKF_CHECK_COUNT, self._ekf_count + 1)
        else:
            self._ekf_count = max(0, self._ekf_count - 1)
        if not self._ekf_failsafe and self._ekf_count >= EKF_CHECK_COUNT:
            self._ekf_failsafe = True
            if action == 1 and self._mode.requires_position:
                self.set_mode(ModeNumber.HOLD, now)
                self._say(now, Severity.CRITICAL, "EKF failsafe, HOLD")
            else:
                self._say(now, Severity.CRITICAL, "EKF failsafe")
        elif self._ekf_failsafe and self._ekf_count == 0:
            self._ekf_failsafe = False
            self._say(now, Severity.INFO, "EKF failsafe cleared")

    def _initial_mode_checks(self, now: float) -> None:
        """Enter INITIAL_MODE once it can be (a mode that needs a position: once there is
        one); a mode chosen before that wins. Refused (no mission for AUTO): MANUAL stays."""
        if not self._initial_mode_pending:
            return
        try:
            number = ModeNumber(int(self.params["INITIAL_MODE"]))
        except ValueError:
            self._initial_mode_pending = False
            return
        mode = self._modes[number]
        if mode.requires_position and not self.position_valid:
            return
        self._initial_mode_pending = False
        try:
            self.set_mode(number, now)
        except ModeRefusedError as exc:
            self._say(now, Severity.WARNING, f"INITIAL_MODE {number.name} refused: {exc}")

    def _mission_done(self, now: float) -> bool:
        """MIS_DONE_BEHAVE at the end of the mission in AUTO; True if the mode changed."""
        if self._mode.number != ModeNumber.AUTO:
            return False
        behave = int(self.params["MIS_DONE_BEHAVE"])
        auto = self._mode
        if behave == MissionDone.LOITER and isinstance(auto, AutoMode):
            return auto.loiter_here(self, now)
        targets = {MissionDone.ACRO: ModeNumber.ACRO, MissionDone.MANUAL: ModeNumber.MANUAL}
        target = targets.get(MissionDone(behave)) if behave in (2, 3) else None
        if target is None:
            return False
        try:
            self.set_mode(target, now)
        except ModeRefusedError:
            return False  # stopped in AUTO, as ArduPilot
        return True

    def _srtl_record(self, now: float, pose: Pose2D) -> None:
        """Add ``pose`` to SMART_RTL's path (armed; the caller checked the position is
        valid), cutting loops."""
        path = self._srtl_path
        if path is None or not self.armed:
            return
        n, e = pose.n_m, pose.e_m
        accuracy = self._srtl_accuracy_m
        hypot = math.hypot
        if path:
            last_n, last_e = path[-1]
            if hypot(n - last_n, e - last_e) < accuracy:
                return
        # Back within the accuracy of an older point: the loop since then is cut.
        for i in range(len(path) - 1):
            point_n, point_e = path[i]
            if hypot(n - point_n, e - point_e) < accuracy:
                del path[i + 1 :]
                return
        if len(path) >= self._srtl_points:
            self._srtl_path = None
            self._srtl_full = True
            self._say(now, Severity.WARNING, "SmartRTL deactivated: buffer full")
            return
        path.append((n, e))

    def _manual_to_command(self, sticks: ManualInput) -> tuple[float, float]:
        # Checked before clamping: min/max would turn NaN into a full stick.
        if not (math.isfinite(sticks.throttle_norm) and math.isfinite(sticks.steering_norm)):
            return 0.0, 0.0
        throttle = max(-1.0, min(1.0, sticks.throttle_norm))
        steering = max(-1.0, min(1.0, sticks.steering_norm))
        model = self.model
        v = throttle * model.speed_max_mps
        if isinstance(model, Ackermann):
            return v, v * math.tan(steering * model.steer_max_rad) / model.wheelbase_m
        return v, steering * model.turn_rate_max_radps

    def _drain_executor_events(self, now: float) -> None:
        if self._executor is None:
            return
        for event in self._executor.take_events():
            if event.kind == ExecutorEvent.STARTED:
                self._last_nav_seq = event.seq
                self._say(now, Severity.INFO, event.text)
            elif event.kind == ExecutorEvent.REACHED:
                self.reached.append(event.seq)
                self._reached_new.append(event.seq)
                if event.text:
                    self._say(now, Severity.INFO, event.text)
            elif event.kind == ExecutorEvent.COMPLETE:
                self.mission_complete = True
                self._mission_started = False
                self._mission_done_due = True
                self._say(now, Severity.NOTICE, event.text)
            elif event.kind == ExecutorEvent.HOME:
                self._move_home(event.value[0], event.value[1])
            elif event.kind == ExecutorEvent.NOTE:
                self._say(now, Severity.WARNING if event.warning else Severity.INFO, event.text)
            elif event.kind == ExecutorEvent.SKIPPED:
                self._say(now, Severity.WARNING, event.text)
            elif event.kind == ExecutorEvent.SPEED:
                # A mission item owns the speed now: leaving AUTO does not undo it.
                self._auto_speed_saved_mps = None
                self._say(now, Severity.INFO, event.text)
            elif event.kind == ExecutorEvent.JUMP:
                self._say(now, Severity.INFO, event.text)


def build_estimator(
    params: ParameterStore, frame: LocalFrame, year: float | None = None
) -> PoseEstimator:
    """The estimator ``AHRS_EKF_TYPE`` selects, configured from ``params``.

    The vehicle and ``rover replay`` both build theirs here, so that a replay runs
    exactly the vehicle's estimator. ``year`` (decimal) dates the world magnetic
    model's declination; unknown on the vehicle, a log's start time in a replay.
    """
    if params["AHRS_EKF_TYPE"] == 0:
        return ComplementaryPose(frame, ComplementaryConfig.from_params(params, frame, year))
    return Ekf(frame, EkfConfig.from_params(params, frame, year))
