"""The vehicle: modes, arming, the mission, home, GUIDED, tracking and mixing in one pure step.

:class:`Vehicle` owns what a ground station sees (mode, armed, home, the mission, the
fence, the failsafes) and runs one control cycle per :meth:`Vehicle.step`: samples to
the estimator, failsafes, the active mode, the tracker, avoidance and the mixer.
A refused command (:class:`~autopilot.modes.ModeRefusedError`,
:class:`ArmingRefusedError`, :class:`CommandRefusedError`) leaves the state unchanged;
:func:`build_estimator` builds the estimator the parameters choose. Nothing here reads a
clock. See docs/architecture.md (the vehicle).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from enum import IntEnum
from typing import Any

from autopilot import mavlink_enums as mav
from autopilot.arming import ArmingRefusedError as ArmingRefusedError
from autopilot.arming import prearm_failure
from autopilot.avoidance import (
    Avoidance,
    AvoidanceConfig,
    AvoidanceOutput,
    AvoidState,
    SonarHealth,
)
from autopilot.ekf import Ekf, EkfConfig
from autopilot.estimator import EstimatorEvent, PoseEstimator
from autopilot.executor import (
    DriveTo,
    ExecutorConfig,
    ExecutorEvent,
    HoldAt,
    MissionExecutor,
    waypoint_speed_mps,
)
from autopilot.failsafes import Action, BatteryLevel, Do, FailsafeAction, Failsafes
from autopilot.failsafes.battery import BATTERY_CHECK_PERIOD_S, BatteryInputs
from autopilot.failsafes.board_link import BoardLinkInputs
from autopilot.failsafes.dead_reckoning import DeadReckoningInputs
from autopilot.failsafes.ekf_check import EkfCheckInputs
from autopilot.failsafes.fence import FenceInputs
from autopilot.failsafes.ground_station import GroundStationInputs
from autopilot.failsafes.guided import GuidedWatchdogInputs
from autopilot.fence import Fence
from autopilot.geodesy import GeoPoint, LocalFrame
from autopilot.messages import (
    ActuatorSetpoint,
    BatterySample,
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
from autopilot.orientation import board_rotation
from autopilot.parameters import ParameterStore, default_store
from autopilot.pose import ComplementaryConfig, ComplementaryPose
from autopilot.records import fast_init, fast_maker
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
#: No sample for this long (s): the pose is stale, and the last command made on a pose
#: with a sample at most FRESH_POSE_S old holds (the board sends 50 samples a second).
POSE_STALE_S = 0.05
FRESH_POSE_S = 0.025
#: Sticks older than this (s) are centred (ArduPilot's RC_OVERRIDE_TIME default).
MANUAL_TIMEOUT_S = 3.0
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


class MissionDone(IntEnum):
    """MIS_DONE_BEHAVE values (ArduPilot Rover's)."""

    HOLD = 0
    LOITER = 1
    ACRO = 2
    MANUAL = 3


@fast_init
@dataclass(frozen=True, slots=True, kw_only=True)
class StatusText:
    time_s: float
    severity: Severity
    text: str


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


#: VehicleOutput from every field, made the faster way: step makes one every cycle.
_make_output = fast_maker(VehicleOutput)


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
        #: The failsafes, each with its state (configured again by _read_params).
        self.failsafes = Failsafes.from_params(self.params)
        self._read_params()
        self.frame = LocalFrame(home)
        self.estimator: PoseEstimator = self.make_estimator()
        #: How the board is mounted (AHRS_ORIENTATION, read at start as the estimator's
        #: parameters are): its IMU samples are turned into the body frame.
        self.board_rotation = board_rotation(self.params["AHRS_ORIENTATION"])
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
        # The board's samples.
        self._last_sample_s: float | None = None
        #: The last output made on a pose with a sample at most FRESH_POSE_S old.
        self._fresh_output: VehicleOutput | None = None
        self._first_sample_s: float | None = None
        # SMART_RTL's path (oldest first) while armed; None: not recording (full, or off).
        self._srtl_path: list[tuple[float, float]] | None = None
        self._srtl_full = False
        # SIMPLE's frame: the heading at arming.
        self._simple_heading_rad = 0.0
        self._mission_done_due = False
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
        # Dead reckoning is trusted only for so long (FS_DR_TIMEOUT, as the store has it now).
        p = self.params
        if p.version != self._params_version or p is not self._params_read:
            self._read_params()  # _sync_params()
        return self.failsafes.dead_reckoning.trusts(est.gps_age_s(self._now_s))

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
        return self.failsafes.fence.fence

    @property
    def fence_breach(self) -> str | None:
        """Why the vehicle is outside the fence (FENCE_ENABLE on), or ``None``."""
        self._sync_params()
        fence = self.failsafes.fence
        return fence.breach if fence.config.enable else None

    @property
    def active_failsafes(self) -> tuple[str, ...]:
        """The failsafes active now, among "board", "gcs", "position", "ekf", "fence", "battery"."""
        fs = self.failsafes
        active = (
            ("board", fs.board.active),
            ("gcs", fs.gcs.active),
            ("position", fs.dead_reckoning.active),
            ("ekf", fs.ekf.active),
            ("fence", self.fence_breach is not None),
            ("battery", fs.battery.active),
        )
        return tuple(name for name, on in active if on)

    @property
    def failsafe_active(self) -> bool:
        """Any failsafe active now (the heartbeat's system_status 5)."""
        # active_failsafes without its tuples: the node asks this after every frame.
        fs = self.failsafes
        return (
            fs.board.active
            or fs.gcs.active
            or fs.dead_reckoning.active
            or fs.ekf.active
            or self.fence_breach is not None
            or fs.battery.active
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
        from the next cycle. The estimator (AHRS_EKF_TYPE, EK3_*, GPS1_DELAY_MS, GPS1_POS_*)
        and the board's mounting (AHRS_ORIENTATION) are taken when the vehicle is built
        and stay: a reboot applies those. Everything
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
        self.failsafes.configure(p)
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
            self.failsafes.guided.note_setpoint(now, streamed=False)
        if number == ModeNumber.AUTO:
            self._start_mission(now)

    def _start_mission(self, now: float) -> None:
        """Start or resume the mission on entering AUTO.

        Where it starts: docs/architecture.md, the vehicle (Mission).
        """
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
        self._sync_params()
        fs = self.failsafes
        return prearm_failure(
            self._now_s,
            storage_fault=self.storage_fault,
            last_sample_s=self._last_sample_s,
            board=fs.board,
            mode=self._mode,
            estimator=self.estimator,
            position_valid=self.position_valid,
            mission=self._mission,
            fence=fs.fence,
            battery=fs.battery,
        )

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
        self.failsafes.guided.note_setpoint(now, streamed=streamed)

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
        self.failsafes.guided.note_setpoint(now, streamed=True)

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
        self.failsafes.guided.note_setpoint(now, streamed=True)

    def _check_guided(self) -> None:
        if self._mode.number != ModeNumber.GUIDED:
            raise CommandRefusedError(f"Guided setpoints need GUIDED, not {self._mode.number.name}")

    def set_manual_input(self, sticks: ManualInput) -> None:
        self._manual = sticks

    # -- fence and ground station ------------------------------------------------------

    def set_fence(self, plan: Mission) -> Fence:
        """Use the fence a plan describes (an empty plan: none); raises MissionError."""
        fence = Fence.from_mission(plan, self.frame)
        watched = fence if plan.items else None
        self.failsafes.fence.set_fence(watched)
        if self.avoidance is not None:
            self.avoidance.fence = watched
        return fence

    def note_gcs_heartbeat(self, sysid: int, now: float) -> None:
        """A ground station's heartbeat (the GCS failsafe watches MAV_GCS_SYSID's)."""
        self.failsafes.gcs.note_heartbeat(sysid, now)

    @property
    def ignored_gcs_heartbeats(self) -> int:
        """GCS heartbeats refused (a system id outside 1-255, or a time that is not finite)."""
        return self.failsafes.gcs.ignored

    # -- the control cycle -------------------------------------------------------

    def handle_samples(
        self, samples: Sequence[SensorSample], now: float | None = None
    ) -> Sequence[SensorSample]:
        """Feed the estimator; any sample also proves the board link alive.

        The link is alive as of ``now`` when given, else of the newest sample's time.
        Returns the samples as taken: the IMU's turned into the body frame when the
        board is mounted otherwise (AHRS_ORIENTATION), else ``samples`` themselves.
        """
        rotation = self.board_rotation
        if rotation is not None:
            samples = rotation.samples(list(samples))
        # The newest finite time: -inf while there is none (NaN and ±inf never count).
        latest = -math.inf
        ranges: list[RangeSample] | None = None
        estimator = self.estimator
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
                estimator.handle(sample)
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
            # Placed with the pose the estimator has now, after this batch's other samples;
            # position_valid written out (about one cycle in three has a range).
            pose: Pose2D | None = None
            if estimator.position_valid and estimator.yaw_valid:
                p = self.params
                if p.version != self._params_version or p is not self._params_read:
                    self._read_params()  # _sync_params()
                if self.failsafes.dead_reckoning.trusts(estimator.gps_age_s(self._now_s)):
                    pose = estimator.pose
            for r in ranges:
                avoidance.handle_range(r, pose)
        return samples

    def handle_battery(self, sample: BatterySample) -> None:
        """The board's battery measurement (the battery failsafe judges the latest)."""
        self.failsafes.battery.handle(sample)

    @property
    def ignored_battery_samples(self) -> int:
        """Battery measurements refused (a number that is not finite, or negative)."""
        return self.failsafes.battery.ignored

    @property
    def battery(self) -> BatterySample | None:
        """The latest battery measurement accepted (None before the first)."""
        return self.failsafes.battery.sample

    @property
    def battery_level(self) -> BatteryLevel:
        """The battery failsafe level reached since start-up."""
        return self.failsafes.battery.level

    def step(self, now: float) -> VehicleOutput:
        # Every cycle: the parameters are kept attributes (read again when the store
        # changes), the pose and its validity are read once, and the checks with nothing
        # to do are skipped by their callers rather than called.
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
        valid = self._check_failsafes(now)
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
        executor = self._executor
        if executor is not None:
            events = executor.take_events()  # _drain_executor_events, its usual empty case
            if events:
                self._executor_events(now, events)
        if self._mission_done_due:
            self._mission_done_due = False
            if self._mission_done(now):
                command = self._mode.update(self, now)
        if command.say is not None:
            self._say(now, Severity.INFO, command.say)
        return self._follow(now, command, pose, dt)

    def _check_failsafes(self, now: float) -> bool:
        """Check the failsafes in Failsafes' order and take their actions; each is skipped
        while it has nothing to do. Returns :attr:`position_valid` for the cycle."""
        # Each test of "nothing to do" is the one its check would make first, made here
        # because it is the answer nearly every cycle.
        fs = self.failsafes
        action: Action | None
        board = fs.board
        last_sample = self._last_sample_s
        if board.active or (
            last_sample is not None and now - last_sample > board.config.timeout_s
        ):  # else: the link is and was alive
            action = board.check(now, BoardLinkInputs(last_sample_s=last_sample, armed=self.armed))
            if action is not None:
                self._take(now, action)
        # The estimator's events and the dead-reckoning failsafe.
        est = self.estimator
        est.note_time(now)
        events = est.take_events()
        if events:
            self._estimator_events(now, events)
        dr = fs.dead_reckoning
        # position_valid, with the configuration kept (dr.trusts, inline).
        valid = (
            est.position_valid
            and est.yaw_valid
            and est.gps_age_s(self._now_s) <= dr.config.timeout_s
        )
        if not valid or dr.active:  # else: nothing for the failsafe to do
            self._dead_reckoning_check(now, valid)
        ekf = fs.ekf
        due = ekf.due_s
        if due is None or not now < due - 1e-9 or not self.armed or ekf.config.action == 0:
            inputs = EkfCheckInputs(
                armed=self.armed,
                requires_position=self._mode.requires_position,
                test_ratios=self.estimator.test_ratios(),
            )
            action = ekf.check(now, inputs)
            if action is not None:
                self._take(now, action)
        gcs = fs.gcs
        if gcs.heard_s or gcs.active:  # no heartbeat ever heard: nothing to do
            in_auto = self._mode.number == ModeNumber.AUTO
            action = gcs.check(now, GroundStationInputs(armed=self.armed, in_auto=in_auto))
            if action is not None:
                self._take(now, action)
        fence = fs.fence
        if fence.config.enable or fence.breach is not None:  # else: nothing to judge
            pose_now = self.estimator.pose if valid else None
            action = fence.check(now, FenceInputs(armed=self.armed, pose=pose_now))
            if action is not None:
                self._take(now, action)
        battery = fs.battery
        checked = battery.checked_s
        if not (
            self.armed
            and battery.sample is not None
            and checked is not None
            and 0.0 <= now - checked < BATTERY_CHECK_PERIOD_S
        ):  # else: judged less than a period ago
            action = battery.check(now, BatteryInputs(armed=self.armed))
            if action is not None:
                self._take(now, action)
        guided = fs.guided
        if guided.stream_s is not None:
            in_guided = self._mode.number == ModeNumber.GUIDED
            action = guided.check(now, GuidedWatchdogInputs(in_guided=in_guided))
            if action is not None:
                self._take(now, action)
        return valid

    def _follow(self, now: float, command: ModeCommand, pose: Pose2D, dt: float) -> VehicleOutput:
        """The armed cycle's output for the mode's ``command``: the sticks, a speed and turn
        rate, or a leg for the tracker (and the avoidance), on ``pose``, ``dt`` after the
        last cycle."""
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
            last_sample = self._last_sample_s
            # No sample for POSE_STALE_S (asked first: the answer nearly every cycle is no).
            if (
                last_sample is not None
                and now - last_sample > POSE_STALE_S
                and not new_leg
                and prev is not None
                and prev.nav is not None
            ):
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
                avoidance = self.avoidance
                if avoidance is not None and self._mode_avoids and self._oa_type == 1:
                    if tracker.leg is not None and avoidance.idle:
                        # _avoid's answer on open ground (nearly every cycle), made here.
                        avoidance.note_progress(now, (nav.along_m, nav.xtrack_m, nav.wp_dist_m))
                    else:
                        avoid = self._avoid(now, nav, v, w, pose)
                        if avoid is not None:
                            leg = tracker.leg
                            if avoid.state != AvoidState.CLEAR and leg is not None:
                                # Off the leg on a detour: the reference (which would wait
                                # for the vehicle where it left) rejoins abreast of it, so
                                # the leg resumes from there once clear.
                                tracker.set_leg(leg, pose)
                            return self._output(
                                now, avoid.speed_mps, avoid.yaw_rate_radps, nav, avoid
                            )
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
        out = _make_output(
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

    def _take(self, now: float, action: Action) -> None:
        """Do what a failsafe's ``action`` says, then say its text with what it led to."""
        do = action.do
        outcome: str | None = None
        if do is Do.HOLD:
            self.set_mode(ModeNumber.HOLD, now)
            outcome = ModeNumber.HOLD.name
        elif do is Do.MODE:
            outcome = self._failsafe_action(action.mode_action, now)
        elif do is Do.DISARM:
            self.disarm(now)
            outcome = "disarmed"
        elif do is Do.STOP:
            self._guided_target = None
            self._guided_velocity = None
            self._guided_yaw = None
        text = action.text if outcome is None else f"{action.text}, {outcome}"
        self._say(now, Severity(action.severity), text)

    def _estimator_events(self, now: float, events: list[EstimatorEvent]) -> None:
        """Announce the estimator's ``events``."""
        for event in events:
            self._say(now, Severity.WARNING if event.warning else Severity.INFO, event.text)

    def _dead_reckoning_check(self, now: float, valid: bool) -> None:
        """Run the dead-reckoning failsafe on this cycle's :attr:`position_valid`."""
        inputs = DeadReckoningInputs(
            position_valid=valid,
            requires_position=self._mode.requires_position,
            gps_age_s=self.estimator.gps_age_s(now),
            heading_valid=self.estimator.yaw_valid,
        )
        action = self.failsafes.dead_reckoning.check(now, inputs)
        if action is not None:
            self._take(now, action)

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
        if self._executor is not None:
            self._executor_events(now, self._executor.take_events())

    def _executor_events(self, now: float, events: list[ExecutorEvent]) -> None:
        """Take up the executor's ``events``, in order."""
        for event in events:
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
