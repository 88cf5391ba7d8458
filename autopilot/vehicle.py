"""The vehicle: modes, arming, mission execution, tracking and mixing in one pure step.

Theory of operation
-------------------
:class:`Vehicle` owns the state a ground station sees (mode, armed, home, the
mission) and runs one control cycle per :meth:`step`: the sensor samples that
arrived since the last cycle update the pose; the active mode turns the pose
(and the mission, or a guided target, or the sticks) into a
:class:`~autopilot.modes.ModeCommand`; a nav directive becomes a leg for the
tracker, whose speed and yaw-rate command the frame's mixer turns into the
actuator setpoint for the board. Disarmed, the setpoint is always "stopped".

Changing mode or arming goes through :meth:`set_mode` and :meth:`arm`, which
refuse with a reason (``PreArm: …`` for arming, as ArduPilot words it) and
leave the state unchanged on refusal. Messages for the pilot are queued as
:class:`StatusText` and taken by the caller. Nothing here reads a clock:
``now`` comes in with every call.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from enum import IntEnum

from autopilot.ekf import Ekf, EkfConfig
from autopilot.estimator import PoseEstimator
from autopilot.executor import DriveTo, ExecutorConfig, ExecutorEvent, HoldAt, MissionExecutor
from autopilot.geodesy import GeoPoint, LocalFrame
from autopilot.messages import ActuatorSetpoint, GpsFixType, SensorSample
from autopilot.mission import Mission
from autopilot.modes import (
    ManualInput,
    Mode,
    ModeCommand,
    ModeNumber,
    make_modes,
)
from autopilot.parameters import ParameterStore, default_store
from autopilot.pose import ComplementaryConfig, ComplementaryPose
from autopilot.seed_kalman import AngleBiasConfig
from autopilot.tracker import (
    Leg,
    LookAheadTracker,
    Pose2D,
    Tracker,
    TrackerConfig,
    TrackerOutput,
)
from autopilot.vehicle_model import Ackermann, VehicleModel


class Severity(IntEnum):
    """MAV_SEVERITY values."""

    EMERGENCY = 0
    ALERT = 1
    CRITICAL = 2
    ERROR = 3
    WARNING = 4
    NOTICE = 5
    INFO = 6
    DEBUG = 7


@dataclass(frozen=True, slots=True, kw_only=True)
class StatusText:
    time_s: float
    severity: Severity
    text: str


class ArmingRefusedError(Exception):
    """Arming was refused; the message is the ``PreArm: …`` text for the pilot."""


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


class Vehicle:
    """The autopilot's vehicle state machine around the pure control pipeline."""

    def __init__(
        self,
        model: VehicleModel,
        home: GeoPoint,
        params: ParameterStore | None = None,
        mission: Mission | None = None,
    ) -> None:
        self.model = model
        self.params = params or default_store()
        self.frame = LocalFrame(home)
        self.estimator: PoseEstimator = self.make_estimator()
        self._failsafe_dr = False
        self.tracker: Tracker = LookAheadTracker(model, self.tracker_config())
        self._modes = make_modes()
        self._mode: Mode = self._modes[ModeNumber.HOLD]
        self.armed = False
        self._home_ne = (0.0, 0.0)
        self._mission = Mission()
        self._executor: MissionExecutor | None = None
        self._guided_target: tuple[float, float] | None = None
        self._manual: ManualInput | None = None
        self._directive: DriveTo | HoldAt | None = None
        self._texts: list[StatusText] = []
        self._last_step_s: float | None = None
        #: The latest ``now`` any call brought: what "current" means for the checks.
        self._now_s = 0.0
        self.mission_complete = False
        self._restart_mission = False
        self.reached: list[int] = []
        if mission is not None:
            self.set_mission(mission)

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
        if self._mode.number == ModeNumber.AUTO and self._executor is not None:
            return self._executor.speed_mps
        return self._default_speed()

    @property
    def accept_radius_m(self) -> float:
        return self.params["WP_RADIUS"]

    @property
    def guided_target_ne_m(self) -> tuple[float, float] | None:
        return self._guided_target

    @property
    def manual_input(self) -> ManualInput | None:
        return self._manual

    # -- state -----------------------------------------------------------------

    @property
    def mode(self) -> ModeNumber:
        return self._mode.number

    @property
    def mission(self) -> Mission:
        return self._mission

    def make_estimator(self) -> PoseEstimator:
        """The estimator ``AHRS_EKF_TYPE`` selects, configured from the parameters."""
        p = self.params
        if p["AHRS_EKF_TYPE"] == 0:
            seed = AngleBiasConfig(
                q_angle=p["SEED_Q_ANGLE"], q_bias=p["SEED_Q_BIAS"], r_measure=p["SEED_R_MEASURE"]
            )
            config = ComplementaryConfig(heading_filter=seed if p["SEED_HDG_KF"] else None)
            return ComplementaryPose(self.frame, config)
        return Ekf(
            self.frame,
            EkfConfig(
                gps_pos_noise_m=p["EK3_POSNE_M_NSE"],
                gps_vel_noise_mps=p["EK3_VELNE_M_NSE"],
                yaw_noise_rad=p["EK3_YAW_M_NSE"],
                wheel_speed_noise_mps=p["EK3_WENC_VERR"],
                gyro_noise_radps=p["EK3_GYRO_P_NSE"],
                accel_noise_mps2=p["EK3_ACC_P_NSE"],
                gyro_bias_walk_radps2=p["EK3_GBIAS_P_NSE"],
                pos_gate=p["EK3_POS_I_GATE"] / 100.0,
                vel_gate=p["EK3_VEL_I_GATE"] / 100.0,
                yaw_gate=p["EK3_YAW_I_GATE"] / 100.0,
                gps_delay_s=p["GPS_DELAY_MS"] / 1000.0,
                tau_output_s=p["EK3_TAU_OUTPUT"] / 100.0,
                use_compass=p["EK3_SRC1_YAW"] == 1,
            ),
        )

    def tracker_config(self) -> TrackerConfig:
        p = self.params
        return TrackerConfig(
            lookahead_m=p["TRK_LOOKAHEAD"],
            gain_per_s=p["TRK_GAIN"],
            accel_max_mps2=p["TRK_ACCEL"],
            turn_speed_mps=p["TRK_TURN_SPEED"],
            allow_reverse=bool(p["TRK_REVERSE"]),
        )

    def _default_speed(self) -> float:
        wp_speed = self.params["WP_SPEED"]
        return wp_speed if wp_speed > 0.0 else self.params["CRUISE_SPEED"]

    def take_status_texts(self) -> list[StatusText]:
        texts, self._texts = self._texts, []
        return texts

    def _say(self, now: float, severity: Severity, text: str) -> None:
        self._texts.append(StatusText(time_s=now, severity=severity, text=text))

    # -- commands ----------------------------------------------------------------

    def set_mission(self, mission: Mission) -> None:
        """Replace the mission; AUTO restarts it from the first item at the next step."""
        self._mission = mission
        self._executor = MissionExecutor(
            mission=mission,
            frame=self.frame,
            config=ExecutorConfig(
                accept_radius_m=self.params["WP_RADIUS"],
                speed_mps=self._default_speed(),
                lookahead_m=self.params["TRK_LOOKAHEAD"],
            ),
            home_n_m=self._home_ne[0],
            home_e_m=self._home_ne[1],
        )
        self.mission_complete = False
        self._directive = None
        # A new executor has not started; in AUTO the next step starts it (no ``now`` here).
        self._restart_mission = self._mode.number == ModeNumber.AUTO

    def set_mode(self, number: ModeNumber, now: float) -> None:
        """Switch mode or raise :class:`ModeRefusedError` (the old mode stays in force)."""
        self._now_s = max(self._now_s, now)
        new = self._modes[number]
        if new is self._mode:
            return
        new.enter(self, now)
        self._mode.exit(self, now)
        self._mode = new
        self._directive = None
        self.tracker.clear()
        if number == ModeNumber.GUIDED:
            # As ArduPilot: entering GUIDED stops until a new target arrives.
            self._guided_target = None
        if number == ModeNumber.AUTO:
            self._start_mission(now)

    def _start_mission(self, now: float) -> None:
        self._restart_mission = False
        if self._executor is not None:
            self.mission_complete = False
            self._executor.start(now, self.pose)
            self._drain_executor_events(now)

    def arm(self, now: float, force: bool = False) -> None:
        """Arm, or raise :class:`ArmingRefusedError` with the ``PreArm:`` reason."""
        if self.armed:
            return
        self._now_s = max(self._now_s, now)
        if not force:
            reason = self.prearm_failure()
            if reason is not None:
                raise ArmingRefusedError(f"PreArm: {reason}")
        self.armed = True
        self._say(now, Severity.INFO, "Arming motors")

    def disarm(self, now: float) -> None:
        if self.armed:
            self.armed = False
            self._say(now, Severity.INFO, "Disarming motors")

    def prearm_failure(self) -> str | None:
        """The first failing arming check, or ``None`` when all pass."""
        if not self._mode.allows_arming:
            return f"Mode {self._mode.number.name} does not allow arming"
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
        return None

    def set_guided_target(self, n_m: float, e_m: float) -> None:
        if not (math.isfinite(n_m) and math.isfinite(e_m)):
            raise ValueError("guided target must be finite")
        self._guided_target = (n_m, e_m)

    def set_manual_input(self, sticks: ManualInput) -> None:
        self._manual = sticks

    # -- the control cycle -------------------------------------------------------

    def handle_samples(self, samples: Iterable[SensorSample]) -> None:
        for sample in samples:
            self.estimator.handle(sample)

    def step(self, now: float) -> VehicleOutput:
        dt = 0.0 if self._last_step_s is None else max(0.0, now - self._last_step_s)
        self._last_step_s = now
        self._now_s = max(self._now_s, now)
        self._estimator_checks(now)
        if not self.armed:
            # Nothing moves, and nothing progresses: the leg restarts when armed.
            self._directive = None
            self.tracker.clear()
            return self._output(now, 0.0, 0.0, None)
        if self._restart_mission and self._mode.number == ModeNumber.AUTO:
            self._start_mission(now)
        command: ModeCommand = self._mode.update(self, now)
        self._drain_executor_events(now)
        if self.mission_complete and self._mode.number == ModeNumber.AUTO:
            self.set_mode(ModeNumber.HOLD, now)
            command = self._mode.update(self, now)
        v, w = 0.0, 0.0
        nav: TrackerOutput | None = None
        if command.manual is not None:
            v, w = self._manual_to_command(command.manual)
        elif isinstance(command.directive, DriveTo):
            directive = command.directive
            if directive != self._directive or self.tracker.leg is None:
                self._directive = directive
                self.tracker.set_leg(
                    Leg(
                        origin_n_m=directive.origin_n_m,
                        origin_e_m=directive.origin_e_m,
                        dest_n_m=directive.dest_n_m,
                        dest_e_m=directive.dest_e_m,
                        speed_mps=directive.speed_mps,
                        stop_at_end=directive.stop_at_end,
                        next_bearing_rad=directive.next_bearing_rad,
                    ),
                    self.pose,
                )
            if dt > 0.0:
                nav = self.tracker.update(self.pose, dt)
                v, w = nav.speed_mps, nav.yaw_rate_radps
        else:
            self._directive = command.directive
            self.tracker.clear()
        return self._output(now, v, w, nav)

    def _output(self, now: float, v: float, w: float, nav: TrackerOutput | None) -> VehicleOutput:
        return VehicleOutput(
            time_s=now,
            setpoint=self.model.mix(v, w, now),
            speed_cmd_mps=v,
            yaw_rate_cmd_radps=w,
            nav=nav,
            mode=self._mode.number,
            armed=self.armed,
        )

    def _estimator_checks(self, now: float) -> None:
        """Announce the estimator's events; HOLD when the position can no longer be trusted."""
        est = self.estimator
        est.note_time(now)
        for event in est.take_events():
            self._say(now, Severity.WARNING if event.warning else Severity.INFO, event.text)
        valid = self.position_valid
        if valid:
            self._failsafe_dr = False
            return
        if self._failsafe_dr or not self._mode.requires_position:
            return
        self._failsafe_dr = True
        since = est.gps_age_s(now)
        self._say(now, Severity.CRITICAL, f"Failsafe: no GPS for {since:.0f} s, HOLD")
        self.set_mode(ModeNumber.HOLD, now)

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
            if event.kind == ExecutorEvent.REACHED:
                self.reached.append(event.seq)
                self._say(now, Severity.INFO, event.text)
            elif event.kind == ExecutorEvent.COMPLETE:
                self.mission_complete = True
                self._say(now, Severity.INFO, event.text)
            elif event.kind == ExecutorEvent.HOME:
                self._home_ne = (event.value[0], event.value[1])
                self._say(now, Severity.INFO, event.text)
            elif event.kind == ExecutorEvent.SKIPPED:
                self._say(now, Severity.WARNING, event.text)
            elif event.kind in (ExecutorEvent.SPEED, ExecutorEvent.JUMP):
                self._say(now, Severity.INFO, event.text)
