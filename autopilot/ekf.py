"""Extended Kalman filter for a ground rover: GPS, gyro, accelerometer, compass, wheels.

:class:`Ekf` (configured by :class:`EkfConfig`) predicts at every IMU sample and fuses
GPS position and velocity, the compass through its learned deviation curve, the wheel
speed and, at a standstill, the gyro bias in epochs, each gated with ArduPilot's test
ratio; it rejects glitched, frozen and walking GPS and a stuck or wrong compass. The
estimator selected by AHRS_EKF_TYPE 3. See docs/estimation.md (the EKF).
"""

from __future__ import annotations

import cmath
import math
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from operator import add, itemgetter
from typing import Any, Literal, cast

import numpy as np
from numpy.typing import NDArray

from autopilot.angles import wrap_pi
from autopilot.estimator import (
    EstimatorEvent,
    EstimatorHealth,
    GpsPeriod,
    declination_of,
)
from autopilot.filterpy_kf import Q_continuous_white_noise
from autopilot.filterpy_kf import predict as kf_predict
from autopilot.filterpy_kf import update as kf_update
from autopilot.geodesy import LocalFrame
from autopilot.messages import (
    GpsSample,
    ImuSample,
    SensorSample,
    WheelSample,
    imu_is_finite,
    usable_fix,
    wheel_is_finite,
)
from autopilot.parameters import ParameterStore
from autopilot.records import fast_maker
from autopilot.tracker import Pose2D

N, E, YAW, V, BIAS, SCALE, ABIAS, DEV0, DEV1, DEV2, DEV3, DEV4 = range(12)
STATES = 12
#: Interval of the covariance prediction (the state is predicted at every IMU sample).
COV_INTERVAL_S = 0.1
#: Longest gap between fusion epochs when no GPS fix arrives to start one.
EPOCH_S = 0.2
GLITCH_RESET_S = 3.0
#: Gyro readings beyond this are saturated (a MEMS gyro's ±2000 °/s range).
GYRO_RANGE_RADPS = math.radians(2000.0)
#: Forward acceleration beyond this (a MEMS accelerometer's ±16 g) is not a reading.
ACCEL_RANGE_MPS2 = 16.0 * 9.80665
#: The vertical specific force's running mean takes this share of each IMU sample
#: (about a second at 50 Hz); above +UPSIDE_DOWN_MPS2 (body z is down: a level board
#: reads -g) the board is upside down, and upright again below -UPSIDE_DOWN_MPS2.
GRAVITY_MEAN_GAIN = 0.02
UPSIDE_DOWN_MPS2 = 0.5 * 9.80665
#: The gyro judged against the GPS course over a turn between two straights: one of
#: GYRO_TURN_MIN_RAD to GYRO_TURN_MAX_RAD (a U-turn reads the same either way round),
#: within GYRO_TURN_SPAN_S, the gyro's turn within GYRO_TURN_SHARE of the course's or of
#: its opposite; GYRO_AGAINST_TURNS opposite in a row and it turns the wrong way.
GYRO_TURN_MIN_RAD = math.radians(45.0)
GYRO_TURN_MAX_RAD = math.radians(135.0)
GYRO_TURN_SPAN_S = 60.0
GYRO_TURN_SHARE = 0.3
GYRO_AGAINST_TURNS = 2
#: The board's mounting judged from the horizontal specific force against the body's
#: acceleration (the speed's change, and the turn's centripetal v·ω) at each epoch:
#: their covariance over about MOUNT_MEMORY_S, once the acceleration's variance summed
#: over time reaches MOUNT_EXCITATION and the two agree to MOUNT_COHERENCE, gives the
#: angle the accelerometer's axes are turned by, up to a half turn; beyond
#: MOUNT_TURNED_RAD the board is mounted a quarter turn off (AHRS_ORIENTATION's steps
#: are 45°), within MOUNT_LEVEL_RAD it is not.
MOUNT_MEMORY_S = 60.0
MOUNT_EXCITATION = 1.0
MOUNT_COHERENCE = 0.6
MOUNT_TURNED_RAD = math.radians(60.0)
MOUNT_LEVEL_RAD = math.radians(30.0)
#: A judgement needs this much time (s) in the sums: two or three epochs agree as well
#: as any.
MOUNT_MIN_S = 1.0
#: Speeds beyond this (m/s) are no ground vehicle's: not judged by.
MOUNT_SPEED_MAX_MPS = 100.0
#: The mounting's time-weighted sums: weight, Σf, Σr, Σf·r̄, Σ|f|², Σ|r|².
_MountSums = tuple[float, complex, complex, complex, float, float]
#: A GPS fix stamped further ahead of the IMU's clock than this is a clock fault.
MAX_FUTURE_S = 10.0
#: The longest IMU step predicted as it stands; a silent IMU of up to
#: ``IMU_GAP_MAX_S`` is bridged (see :meth:`Ekf._bridge`), a longer one is not.
IMU_STEP_MAX_S = 0.5
IMU_GAP_MAX_S = 5.0
#: Speed measurements rejected for this long mean the speed state is wrong: reset it.
SPEED_RESET_S = 1.0
HISTORY_S = 1.0
STUCK_COMPASS_TURN_RAD = math.radians(10.0)
#: A compass whose heading fails its gate this long while moving is rejected; one
#: that passes again this long while moving is taken back.
COMPASS_REJECT_S = 10.0
#: Standing still (neither wheel turned over an epoch of at least this many IMU
#: samples), the gyro's mean is its bias, known no better than this (rad/s).
STILL_MIN_SAMPLES = 3
STILL_RATE_FLOOR_RADPS = 2e-4
#: The compass against the GPS course: one check per ``COURSE_CHECK_S`` on a
#: straight; rejected when ``COMPASS_COURSE_BAD`` of the last
#: ``COMPASS_COURSE_CHECKS`` are off by more than ``COMPASS_COURSE_RAD`` (its
#: learned deviation taken out), taken back when none of them is.
COURSE_CHECK_S = 1.0
#: The least noise a GPS course is fused with as a heading.
COURSE_NOISE_MIN_RAD = math.radians(2.0)
COMPASS_COURSE_CHECKS = 10
#: The compass's error beyond its learned deviation, learned from its misses against
#: the GPS course over the last ``COMPASS_MISS_CHECKS`` checks (at least
#: ``COMPASS_MISS_MIN``): the heading variance is kept at least that while the compass
#: is fused, since a slowly changing error is not averaged away by fusing it often.
COMPASS_MISS_CHECKS = 30
COMPASS_MISS_MIN = 5
COMPASS_COURSE_BAD = 7
COMPASS_COURSE_RAD = math.radians(15.0)
#: The most error the compass is learned to have: half the miss that counts against it.
COMPASS_ERROR_MAX_RAD = 0.5 * COMPASS_COURSE_RAD
#: Moving, for the compass check and the course alignment (m/s).
MOVING_MPS = 1.0
#: A repeated GPS position is frozen once the vehicle has moved this far since it,
#: counting only the speed beyond ``STALE_SPEED_SIGMAS`` of its own uncertainty (a car
#: without wheel odometry, standing, is not "driving" on the noise of its speed).
STALE_TRAVEL_M = 1.0
STALE_SPEED_SIGMAS = 2.0
#: Course alignment: fixes over at least this long and this far (and ten GPS noise
#: sigmas), with the gyro turning less than ``ALIGN_TURN_RAD`` and both halves'
#: courses agreeing within ``ALIGN_AGREE_RAD``.
ALIGN_SPAN_S = 1.5
ALIGN_WINDOW_S = 10.0
ALIGN_DISTANCE_M = 3.0
ALIGN_NOISE_LENGTHS = 10.0
ALIGN_TURN_RAD = math.radians(4.0)
ALIGN_AGREE_RAD = math.radians(6.0)
ALIGN_MIN_FIXES = 4
#: The wheels say which way the vehicle travels while their last move is this recent (s).
WHEEL_DIRECTION_S = 1.0
#: Wheels slip (spin on a stand, in mud) while their speed is off the receiver's by
#: more than ``WHEEL_SLIP_MPS`` and ``WHEEL_SLIP_SHARE`` of it, on average over the last
#: ``WHEEL_SLIP_EPOCHS``; not judged for ``WHEEL_SLIP_HOLD_S`` (no GPS velocity), they are
#: used again.
WHEEL_SLIP_MPS = 0.3
WHEEL_SLIP_SHARE = 0.2
WHEEL_SLIP_EPOCHS = 10
WHEEL_SLIP_HOLD_S = 2.0
#: Without wheels or a compass, the accelerometer says which way: the speed it integrates
#: follows the GPS speed along a straight (forward) or mirrors it (reverse), fitted to
#: ``DIRECTION_SIGMAS`` of its error and within a factor ``DIRECTION_SCALE`` (see
#: Ekf._accel_felt). What it said holds until the vehicle stands (slower than
#: ``STANDING_MPS``), where it may turn about.
DIRECTION_SIGMAS = 3.0
DIRECTION_SCALE = 1.4
STANDING_MPS = 0.3
#: Fixes over which the mean GPS innovation is tested (a GPS walking off).
SEQUENCE_FIXES = 15
#: Fixes over which the GPS noise is learned, the fixes it is first used after, and the
#: least noise it may reach (m).
GPS_NOISE_FIXES = 50
GPS_NOISE_MIN_FIXES = 10
GPS_NOISE_FLOOR_M = 0.05
#: A receiver's reported accuracy is held as ArduPilot's EKF3 holds it: an envelope
#: that takes each larger report at once and decays with this time constant, at most
#: ``GPS_ACCURACY_MAX_M``.
GPS_ACCURACY_TAU_S = 5.0
GPS_ACCURACY_MAX_M = 100.0
#: Prior uncertainty of the accelerometer bias (m/s²) and the compass deviation (rad).
ABIAS_SIGMA_MPS2 = 0.3
#: The speed's standard deviation at the first fix of a receiver that reports no
#: velocity (m/s): nothing has measured it, and the vehicle may be driving already.
UNKNOWN_SPEED_SIGMA_MPS = 3.0
#: The acceleration (m/s², as white noise per √s) the fixes' own velocity filter allows
#: before the heading is known: a ground vehicle's, which nothing measures in the north
#: and east axes until the heading turns the accelerometer's into them.
FIX_ACCEL_SIGMA_MPS2 = 1.0
DEV_SIGMA_RAD = (0.15, 0.1, 0.1, 0.05, 0.05)

Vector = NDArray[np.float64]
Matrix = NDArray[np.float64]
#: The fixes' velocity filter (n, e, vn, ve) measures the position.
_FIX_H = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])
_FIRST, _SECOND, _FOURTH = itemgetter(0), itemgetter(1), itemgetter(3)


@dataclass(frozen=True, slots=True, kw_only=True)
class EkfConfig:
    """Noise figures and gates (one sigma; filled from the EK3_ parameters).

    Attributes
    ----------
    gps_pos_noise_m, gps_vel_noise_mps : float
        GPS position and velocity measurement noise.
    yaw_noise_rad : float
        Compass heading measurement noise (after the learned deviation).
    wheel_speed_noise_mps : float
        Wheel speed measurement noise.
    gyro_noise_radps, accel_noise_mps2 : float
        Process noise of the inputs (per ``COV_INTERVAL_S``).
    gyro_bias_walk_radps2, accel_bias_walk_mps3, scale_walk_per_s : float
        Random walk rates of the gyro bias, the accelerometer bias (slopes
        change as the vehicle drives) and the odometry scale.
    deviation_walk_radps : float
        Random walk of the compass deviation (iron moves, loads change).
    pos_walk_mps : float
        Position random walk in every direction: the receiver's slow wander, which
        a standing vehicle's estimate follows (moving, the slip walk adds to it
        across the heading).
    slip_walk_s : float
        Sideways random walk of the position per m/s of speed ((m/√s) per m/s): the
        sideways motion (slip, crab, a GNSS track that wanders across the road) of a
        vehicle whose state moves only along its heading. None at a standstill.
    pos_gate, vel_gate, yaw_gate : float
        Innovation gates in standard deviations.
    gps_delay_s : float
        Age of a GPS solution when it arrives.
    gps_antenna_m : tuple[float, float]
        Where the GPS antenna sits in the body frame (forward, right; m): each fix and
        its velocity are moved from there to the body origin.
    tau_output_s : float
        Time constant with which a reset's step reaches the output (0: at once).
    use_compass : bool
        Fuse the compass; otherwise the heading is aligned from the GPS course.
    declination_rad : float
        Magnetic declination added to the compass heading (east positive).
    """

    gps_pos_noise_m: float = 0.7
    gps_vel_noise_mps: float = 0.3
    yaw_noise_rad: float = 0.1
    wheel_speed_noise_mps: float = 0.1
    gyro_noise_radps: float = 0.015
    accel_noise_mps2: float = 0.5
    gyro_bias_walk_radps2: float = 0.0005
    accel_bias_walk_mps3: float = 0.05
    scale_walk_per_s: float = 0.0005
    deviation_walk_radps: float = 0.003
    pos_walk_mps: float = 0.03
    slip_walk_s: float = 0.04
    pos_gate: float = 5.0
    vel_gate: float = 5.0
    yaw_gate: float = 3.0
    gps_delay_s: float = 0.1
    gps_antenna_m: tuple[float, float] = (0.0, 0.0)
    tau_output_s: float = 1.0
    use_compass: bool = True
    declination_rad: float = 0.0

    def __post_init__(self) -> None:
        for name in self.__dataclass_fields__:
            value = getattr(self, name)
            if isinstance(value, bool):
                continue
            if name == "gps_antenna_m":
                if len(value) != 2 or not all(math.isfinite(v) for v in value):
                    raise ValueError(f"gps_antenna_m must be two finite numbers, got {value!r}")
                continue
            if name == "declination_rad":
                if not (math.isfinite(value) and abs(value) <= math.pi):
                    raise ValueError(f"declination_rad must be within ±π, got {value}")
                continue
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be a non-negative number, got {value}")
        for name in ("gps_pos_noise_m", "gps_vel_noise_mps", "yaw_noise_rad", "pos_gate"):
            if getattr(self, name) <= 0.0:
                raise ValueError(f"{name} must be positive")

    @classmethod
    def from_params(
        cls, store: ParameterStore, frame: LocalFrame, year: float | None = None
    ) -> EkfConfig:
        """EK3_*, GPS1_DELAY_MS and GPS1_POS_X/Y from ``store``, the declination as
        :func:`~autopilot.estimator.declination_of` gives it."""
        return cls(
            gps_pos_noise_m=store["EK3_POSNE_M_NSE"],
            gps_vel_noise_mps=store["EK3_VELNE_M_NSE"],
            yaw_noise_rad=store["EK3_YAW_M_NSE"],
            wheel_speed_noise_mps=store["EK3_WENC_VERR"],
            gyro_noise_radps=store["EK3_GYRO_P_NSE"],
            accel_noise_mps2=store["EK3_ACC_P_NSE"],
            gyro_bias_walk_radps2=store["EK3_GBIAS_P_NSE"],
            accel_bias_walk_mps3=store["EK3_ABIAS_P_NSE"],
            pos_gate=store["EK3_POS_I_GATE"] / 100.0,
            vel_gate=store["EK3_VEL_I_GATE"] / 100.0,
            yaw_gate=store["EK3_YAW_I_GATE"] / 100.0,
            gps_delay_s=store["GPS1_DELAY_MS"] / 1000.0,
            gps_antenna_m=(store["GPS1_POS_X"], store["GPS1_POS_Y"]),
            tau_output_s=store["EK3_TAU_OUTPUT"] / 100.0,
            use_compass=store["EK3_SRC1_YAW"] == 1,
            declination_rad=declination_of(store, frame, year),
        )


#: A past state: time (s), n (m), e (m), yaw (rad), speed (m/s).
_Past = tuple[float, float, float, float, float]
#: A fix for the course alignment: time (s), n, e (m), gyro heading (rad, unwrapped), the
#: forward acceleration integrated once (m/s) and twice (m), from any start (see
#: Ekf._accel_felt), and the way the vehicle travelled (+1 forward, -1 in reverse: see
#: Ekf._direction).
_CourseFix = tuple[float, float, float, float, float, float, float]
#: The recent innovations of one kind (north, east) and their spreads, as three deques.
_Window = tuple[deque[float], ...]
#: Pose2D from every field, made the faster way: the output pose is new every IMU sample.
_make_pose = fast_maker(Pose2D)


class Ekf:
    """The rover EKF; feed it samples with :meth:`handle`, read :attr:`pose`."""

    name = "ekf"

    def __init__(self, frame: LocalFrame, config: EkfConfig | None = None) -> None:
        self.frame = frame
        self.config = config or EkfConfig()
        self._x: Vector = np.zeros(STATES)
        # The state's first entries (n, e, ψ, v, b, s, a_b) as floats for the IMU-rate
        # prediction, None once anything else may write _x. The prediction writes only
        # here; _x_behind says that _x's n, e, ψ, v are still to be brought up to them.
        self._head: list[float] | None = None
        self._x_behind = False
        self.P: Matrix = self._initial_cov(2.0)
        self._F: Matrix = np.eye(STATES)
        self._q_cache: dict[tuple[float, bool], Matrix] = {}
        self._cov_dt = 0.0
        self._cov_saturated = False
        self.initialized = False
        self.yaw_valid = False
        self.position_valid = False
        self.rejected = 0
        self.last_gps: GpsSample | None = None
        self._gps_period = GpsPeriod()
        self._events: list[EstimatorEvent] = []
        self._history: deque[_Past] = deque()
        # The corrections updates made to the state, each with its time: a state in the
        # history from before one lacks it (see _state_at).
        self._corrections: deque[_Past] = deque()
        self._last_imu_s: float | None = None
        self._last_gyro = 0.0  # the last gyro reading used (rad/s)
        # The vertical specific force's running mean (m/s²) and what it says.
        self._gravity_z: float | None = None
        self._upside_down = False
        # The last straight's course heading, the gyro's heading then, and when (see
        # _judge_gyro); the turns since in a row the gyro made against the course.
        self._straight: tuple[float, float, float] | None = None
        self._turns_against = 0
        self._gyro_against = False
        antenna = self.config.gps_antenna_m
        #: The GPS antenna's place in the body frame (GPS1_POS_X/Y), None at the origin.
        self._antenna: tuple[float, float] | None = antenna if any(antenna) else None
        self._now_s = 0.0
        #: The last compass reading (x, y: gauss); its heading is worked out when used.
        self._last_mag: tuple[float, float] | None = None
        self._stuck_turn_rad = 0.0
        self.compass_stuck = False
        # The compass is rejected by its gate failing for long, or by the GPS course.
        self._gate_rejected = False
        self._course_rejected = False
        self._compass_bad_since_s: float | None = None
        self._compass_good_since_s: float | None = None
        self._next_epoch_s = 0.0
        # The raw gyro readings since the last epoch: their sum, sum of squares, count.
        self._gyro_sum = 0.0
        self._gyro_sq = 0.0
        self._gyro_n = 0
        # The forward and right specific force summed since the last epoch, and their
        # count; the last epoch's (time, speed, mean force, centripetal acceleration);
        # the time-weighted sums of the mounting's covariance (see _judge_mounting).
        self._accel_sx = self._accel_sy = 0.0
        self._accel_n = 0
        self._mount_last: tuple[float, float, complex, float] | None = None
        self._mount_fix: tuple[float, float, float] | None = None  # the last fix: t, n, e
        self._mount_sums: _MountSums = (0.0, 0j, 0j, 0j, 0.0, 0.0)
        self._mount_turned = False
        # The compass's heading judged turned about against the wheels (see _wheels_slip):
        # the board (or compass) a half turn off, which the mounting check cannot tell.
        self._turned_about = False
        self._wheel_ref: WheelSample | None = None
        self._wheel_last: WheelSample | None = None
        # The wheels' speed less the GPS speed at the last epochs, whether they slip, and
        # when they were last judged (see _wheels_slip).
        self._slip_misses: deque[float] = deque(maxlen=WHEEL_SLIP_EPOCHS)
        self._slip_alongs: deque[float] = deque(maxlen=WHEEL_SLIP_EPOCHS)  # the GPS's
        #: Why the wheels were last judged off the GPS: "slipping", "backwards" or "".
        self._slip_kind = ""
        self._wheels_slipping = False
        #: The accelerometer felt the vehicle drive off the other way the wheels did:
        #: encoders that count backwards (see _course), left out until it agrees.
        self._wheels_backwards = False
        self._slip_checked_s = -math.inf
        # The way the wheels last moved (+1 forward, -1 in reverse, 0 never) and when.
        self._wheel_direction = 0.0
        self._wheel_moved_s = -math.inf
        # The forward acceleration integrated once and twice, the two over the last
        # HISTORY_S (time, once, twice) for the fixes' times, and the way it last said
        # the vehicle travels (0: not since it last stood).
        self._imu_speed = 0.0
        self._imu_distance = 0.0
        self._imu_history: deque[tuple[float, float, float]] = deque()
        # The receiver's velocity and the speed state at the last fix (see _stop), and
        # whether the course's fixes begin where the vehicle stood.
        self._stop_from: tuple[tuple[float, float] | None, float] = (None, math.nan)
        self._course_from_stop = False
        self._accel_direction = 0.0
        self._offset_n = 0.0
        self._offset_e = 0.0
        self._decay_dt, self._decay = 0.0, 1.0  # the output offset's decay over a step
        self._last_gps_fused_s = -math.inf
        self._smooth_until_s = -math.inf
        self._glitch_since_s: float | None = None
        self._gps_lost_announced = False
        self.pos_test_ratio = 0.0
        self.vel_test_ratio = 0.0
        self.yaw_test_ratio = 0.0
        self.gyro_saturated = 0
        #: Silences of the IMU carried over by :meth:`_bridge`, and where the last
        #: bridge ended (a silence can be bridged in parts, up to each fix in it).
        self.imu_gaps = 0
        self._bridged_to_s = math.nan
        self.accel_saturated = 0
        self.updates = 0
        #: GPS glitches announced, position resets, frozen-GPS episodes.
        self.glitches = 0
        self.resets = 0
        self.gps_stale_events = 0
        self._mag_fresh = False
        self._speed_rejected_since_s: float | None = None
        self._pose: Pose2D | None = None  # the output pose, built when first asked for
        # Frozen-GPS detection: the last position reported and the travel since.
        self._fix_latlon: tuple[float, float] | None = None
        self._travel_m = 0.0
        #: STALE_SPEED_SIGMAS of the speed's standard deviation (m/s), as of the last
        #: covariance step or update.
        self._speed_doubt = 0.0
        self._gps_stale = False
        # The GPS position noise, learned from the innovations (see _learn_gps_noise).
        self._pos_var_m2 = self.config.gps_pos_noise_m**2
        self._inn2_mean = self._pos_var_m2
        self._hph_mean = 0.0
        # ... and from the change of the innovation from one fix to the next, which an
        # error of the state's that lasts longer than a fix leaves out.
        self._step_mean = self._pos_var_m2
        self._last_innovation: tuple[float, float] | None = None
        self._noise_fixes = 0
        self._noise_steps = 0
        # Before the heading is known, a receiver without velocity: the fixes' own
        # constant-velocity filter (n, e, vn, ve), its last fix's time (see _fix_velocity).
        self._cv_x: Vector | None = None
        self._cv_P: Matrix = np.zeros((4, 4))
        self._cv_s = 0.0
        # The receiver's reported accuracy (m), as an envelope (see _track_accuracy).
        self._accuracy_m = 0.0
        self._accuracy_s: float | None = None
        # Course alignment: recent fixes with the gyro's heading at each.
        self._gyro_heading = 0.0
        self._course_fixes: deque[_CourseFix] = deque()
        self._course_velocities: deque[tuple[float, float] | None] = deque()
        # The last SEQUENCE_FIXES innovations (north, east) and spreads ΣS of the fixes
        # that passed, one deque of floats each: summed at every fix.
        self._pos_window: _Window = tuple(deque(maxlen=SEQUENCE_FIXES) for _ in range(3))
        self._vel_window: _Window = tuple(deque(maxlen=SEQUENCE_FIXES) for _ in range(3))
        self._next_course_s = -math.inf
        self._course_row: tuple[float, float] | None = None
        #: How far the compass was off the course at the last checks (rad).
        self._compass_checks: deque[float] = deque(maxlen=COMPASS_COURSE_CHECKS)
        # (miss², the course's own variance) of the recent checks, and the heading
        # variance they leave the compass (rad²; 0 until learned).
        self._compass_misses: deque[tuple[float, float]] = deque(maxlen=COMPASS_MISS_CHECKS)
        self._compass_floor_var = 0.0
        #: The handler of each kind of sample the pose uses, by the sample's class: what
        #: :meth:`handle` looks a sample up in, and a caller routing samples may too.
        self.handlers: Mapping[type, Callable[[Any], None]] = {
            ImuSample: self.handle_imu,
            WheelSample: self.handle_wheels,
            GpsSample: self.handle_gps,
        }

    def _initial_cov(self, pos_sigma_m: float) -> Matrix:
        d0, d1, d2, d3, d4 = DEV_SIGMA_RAD
        return np.diag(
            [
                pos_sigma_m**2,
                pos_sigma_m**2,
                0.04,
                0.25,
                1e-4,
                2.5e-3,
                ABIAS_SIGMA_MPS2**2,
                d0 * d0,
                d1 * d1,
                d2 * d2,
                d3 * d3,
                d4 * d4,
            ]
        )

    @property
    def x(self) -> Vector:
        """The state vector [n, e, yaw, v, gyro bias, wheel scale, accel bias, d0..d4], shape (12,).

        The units and the compass deviation d0..d4: docs/estimation.md, the EKF.
        """
        x = self._synced_x()
        self._head = None  # whoever has the array may write to it
        return x

    @x.setter
    def x(self, value: Vector) -> None:
        self._x = value
        self._head = None
        self._x_behind = False

    def _state_head(self) -> list[float]:
        head = self._head
        if head is None:
            head = self._head = self._x[: ABIAS + 1].tolist()
        return head

    def _synced_x(self) -> Vector:
        """The state vector with the predictions since it was last written."""
        x = self._x
        if self._x_behind:
            assert self._head is not None
            x[: V + 1] = self._head[: V + 1]
            self._x_behind = False
        return x

    # -- the estimator interface ------------------------------------------------

    @property
    def pose(self) -> Pose2D:
        """The output pose: the state plus the decaying correction offset."""
        pose = self._pose
        if pose is None:  # built once per change of the state (every IMU sample, each update)
            head = self._head
            if head is None:
                head = self._state_head()
            pose = self._pose = _make_pose(
                n_m=head[N] + self._offset_n,
                e_m=head[E] + self._offset_e,
                yaw_rad=head[YAW],
                speed_mps=head[V],
            )
        return pose

    def gps_age_s(self, now: float) -> float:
        """Time since a GPS position was last fused (inf before the first)."""
        return now - self._last_gps_fused_s

    def test_ratios(self) -> tuple[float, float, float]:
        return self.pos_test_ratio, self.vel_test_ratio, self.yaw_test_ratio

    def take_events(self) -> list[EstimatorEvent]:
        events, self._events = self._events, []
        return events

    @property
    def compass_rejected(self) -> bool:
        """The compass disagrees with where GPS shows the vehicle going, or is on a board
        judged mounted turned (not fused)."""
        return self._gate_rejected or self._course_rejected or self._mount_turned

    @property
    def compass_in_use(self) -> bool:
        return self.config.use_compass and not (self.compass_stuck or self.compass_rejected)

    def health(self, now: float) -> EstimatorHealth:
        since_gps = self.gps_age_s(now)
        recent = self._gps_period.recent_s
        return EstimatorHealth(
            initialized=self.initialized,
            attitude_ok=self.yaw_valid and self.yaw_test_ratio < 1.0,
            velocity_ok=self.initialized and since_gps < 5.0 * recent,
            pos_rel_ok=self.initialized,
            pos_abs_ok=self.initialized and since_gps <= recent,
            gps_glitch=self._glitch_since_s is not None,
            compass_ok=self.compass_in_use,
            pos_test_ratio=self.pos_test_ratio,
            vel_test_ratio=self.vel_test_ratio,
            yaw_test_ratio=self.yaw_test_ratio,
            pos_var_m2=float(self.P[N, N] + self.P[E, E]),
            yaw_var_rad2=float(self.P[YAW, YAW]),
            time_since_gps_s=since_gps,
            upright=not self._upside_down,
            gyro_ok=not self._gyro_against,
            mounting_ok=not self._mount_turned,
        )

    def reset_pose(self, n_m: float, e_m: float, yaw_rad: float) -> None:
        """Put the estimate at a known pose (a surveyed start), speed and history cleared."""
        if not all(math.isfinite(v) for v in (n_m, e_m, yaw_rad)):
            raise ValueError("pose must be finite")
        self.x[N], self.x[E], self.x[YAW], self.x[V] = n_m, e_m, wrap_pi(yaw_rad), 0.0
        self._offset_n = self._offset_e = 0.0
        self._forget_history()
        self._pose = None
        self.initialized = self.yaw_valid = self.position_valid = True

    def handle(self, sample: SensorSample) -> None:
        handler = self.handlers.get(type(sample))
        if handler is not None:
            handler(sample)
        elif isinstance(sample, ImuSample):  # a subclass of one of the kinds
            self.handle_imu(sample)
        elif isinstance(sample, WheelSample):
            self.handle_wheels(sample)
        elif isinstance(sample, GpsSample):
            self.handle_gps(sample)
        # Range samples are for obstacle avoidance, not for the pose.

    # -- prediction -------------------------------------------------------------

    def handle_imu(self, s: ImuSample) -> None:
        # Every field, used or not: a sample with a broken field is not trusted at all.
        if not imu_is_finite(s):
            self.rejected += 1
            return
        gravity = self._gravity_z
        if gravity is None:  # the first sample: a board at rest reads gravity alone
            gravity = s.accel_z_mps2
        else:
            gravity += (s.accel_z_mps2 - gravity) * GRAVITY_MEAN_GAIN
        self._gravity_z = gravity
        if (gravity > UPSIDE_DOWN_MPS2) if not self._upside_down else (gravity < -UPSIDE_DOWN_MPS2):
            self._turned_over()
        accel = s.accel_x_mps2
        if abs(accel) > ACCEL_RANGE_MPS2:
            # Beyond any MEMS accelerometer's range: no information, only noise.
            self.accel_saturated += 1
            self.rejected += 1
            accel = float(self.x[ABIAS])
        else:
            if abs(s.accel_y_mps2) <= ACCEL_RANGE_MPS2:
                self._accel_sx += accel
                self._accel_sy += s.accel_y_mps2
                self._accel_n += 1
            if self._mount_turned:  # its forward axis is not the body's: no speed from it
                accel = float(self.x[ABIAS])
        gyro = s.gyro_z_radps
        saturated = abs(gyro) >= GYRO_RANGE_RADPS
        if saturated:
            self.gyro_saturated += 1
            self.rejected += 1
            gyro = math.copysign(GYRO_RANGE_RADPS, gyro)
        last = self._last_imu_s
        t = self._last_imu_s = s.time_s
        self._last_gyro = gyro
        if t > self._now_s:
            self._now_s = t
        if s.mag_x_ga != 0.0 or s.mag_y_ga != 0.0:
            self._observe_compass(s, gyro, last)
        if not self.initialized:
            # The heading may come after the first fix: start from that fix if it is fresh.
            fix = self.last_gps
            if fix is not None and self._last_mag is not None and s.time_s - fix.time_s < 1.0:
                n, e, _ = self.frame.to_ned(fix.lat_deg, fix.lon_deg, fix.alt_m)
                self._initialise(fix, n, e)
            return
        if last is not None:
            gap = t - last
            if 0.0 < gap <= IMU_STEP_MAX_S:
                self._predict(gap, gyro, accel, saturated)
            elif IMU_STEP_MAX_S < gap <= IMU_GAP_MAX_S:
                self._bridge(last, t, gyro)
        # Without GPS, compass and wheels are still fused at the epoch rate.
        if t + 1e-9 >= self._next_epoch_s:
            self._fuse_epoch(t, None)

    def _turned_over(self) -> None:
        """The IMU's gravity has changed sides: say so (the board must report forward,
        right, down; mounted upside down its gyro turns every turn the other way)."""
        self._upside_down = not self._upside_down
        if self._upside_down:
            self._say(
                "EKF: IMU reads gravity upward: the board is upside down (it must "
                "report forward, right, down)",
                warning=True,
            )
        else:
            self._say("EKF: IMU reads gravity downward again")

    def _bridge(self, start_s: float, end_s: float, gyro: float) -> None:
        """Carry the state over a silent IMU (a logger's or a serial link's drop-out) from
        ``start_s`` to ``end_s``: at the speed it had, turning at ``gyro``, in steps of at
        most ``COV_INTERVAL_S``, each kept in the history at its own time, the covariance
        growing with the time."""
        gap = end_s - start_s
        steps = math.ceil(gap / COV_INTERVAL_S)
        step = gap / steps
        hold = self._state_head()[ABIAS]  # the forward acceleration that keeps the speed
        now = self._now_s
        for i in range(1, steps + 1):
            self._now_s = start_s + i * step
            self._predict(step, gyro, hold, False)
        self._now_s = max(now, end_s)
        self._last_imu_s = end_s
        if start_s != self._bridged_to_s:  # not the same silence carried on
            self.imu_gaps += 1
        self._bridged_to_s = end_s

    def _predict(self, dt: float, gyro: float, accel: float, saturated: bool) -> None:
        """State prediction for one IMU step; the covariance follows every COV_INTERVAL_S.

        It runs at the IMU rate, so on the floats of :meth:`_state_head`, not numpy's.
        """
        head = self._head
        if head is None:
            head = self._state_head()
        n, e, yaw, v, bias, _, abias = head
        w = gyro - bias
        heading = yaw + 0.5 * w * dt
        c, sn = math.cos(heading), math.sin(heading)
        if self.yaw_valid:
            new_n = n + v * c * dt
            new_e = e + v * sn * dt
        elif carry := self._carry(abs(v) + math.sqrt(max(float(self.P[V, V]), 0.0))):
            # No heading yet, but the fixes' velocity needs none.
            new_n, new_e = n + carry[0] * dt, e + carry[1] * dt
        else:  # no heading yet: no direction to carry the position in
            new_n, new_e = n, e
        turn = w * dt  # the same product twice: once for the state, once for the gyro's sum
        new_yaw = yaw + turn
        if not -math.pi <= new_yaw < math.pi:
            new_yaw = wrap_pi(new_yaw)
        new_v = v + (accel - abias) * dt
        if not math.isfinite(new_n + new_e + new_yaw + new_v):
            self.rejected += 1
            return
        head[N : V + 1] = new_n, new_e, new_yaw, new_v  # (the state's first four, in order)
        self._x_behind = True
        self._gyro_heading += turn
        self._gyro_sum += gyro
        self._gyro_sq += gyro * gyro
        self._gyro_n += 1
        sure = abs(v) - self._speed_doubt
        if sure > 0.0:
            self._travel_m += sure * dt
        self._pose = None
        cov_dt = self._cov_dt = self._cov_dt + dt
        if saturated:
            self._cov_saturated = True
        if cov_dt >= COV_INTERVAL_S:
            self._predict_covariance()
        if self._offset_n or self._offset_e:
            tau = self.config.tau_output_s
            if tau > 0.0:
                if dt != self._decay_dt:  # the IMU's step: nearly always the last one
                    self._decay_dt, self._decay = dt, math.exp(-dt / tau)
                decay = self._decay
                self._offset_n *= decay
                self._offset_e *= decay
            else:
                self._offset_n = self._offset_e = 0.0
        now = self._now_s
        history = self._history
        history.append((now, new_n, new_e, new_yaw, new_v))
        cutoff = now - HISTORY_S
        while history[0][0] < cutoff:
            history.popleft()
        # The accelerometer's integrals, its bias left in (a slope in time over a
        # straight, fitted there: see _accel_felt).
        speed = self._imu_speed = self._imu_speed + accel * dt
        distance = self._imu_distance = self._imu_distance + speed * dt
        integrals = self._imu_history
        integrals.append((now, speed, distance))
        while integrals[0][0] < cutoff:
            integrals.popleft()

    def _predict_covariance(self) -> None:
        """P = F P Fᵀ + Q over the time accumulated since the last covariance step.

        F is taken at the current state for the whole interval (as ArduPilot's
        EKF does with its accumulated IMU deltas); at 0.1 s and rover speeds the
        difference from stepping it every sample is far below the noise.
        """
        dt = self._cov_dt
        if dt <= 0.0:
            return
        _, _, yaw, v = self._state_head()[:4]
        F = self._F
        if self.yaw_valid:
            c, sn = math.cos(yaw), math.sin(yaw)
        else:  # the position is not carried by the speed (_predict): F's rows say so
            c = sn = 0.0
        F[N, YAW] = -v * sn * dt
        F[N, V] = c * dt
        F[N, BIAS] = 0.5 * v * sn * dt * dt
        F[N, ABIAS] = -0.5 * c * dt * dt
        F[E, YAW] = v * c * dt
        F[E, V] = sn * dt
        F[E, BIAS] = -0.5 * v * c * dt * dt
        F[E, ABIAS] = -0.5 * sn * dt * dt
        F[YAW, BIAS] = -dt
        F[V, ABIAS] = -dt
        Q = self._process_noise(round(dt, 6), self._cov_saturated)
        # The state was predicted sample by sample: of filterpy's result only P is used
        # (F x, which is not, from _x as it stands).
        _, P = kf_predict(self._x, self.P, F, Q)
        if not self.yaw_valid:
            # Not carried along a heading that is not known, the position may have gone
            # as far as the speed (and its doubt) reaches, in any direction: the fixes
            # place it until the GPS course gives the heading. Carried at the fixes'
            # velocity (see _carry), as far as that velocity's noise.
            held = abs(v) + math.sqrt(max(float(P[V, V]), 0.0))
            carry = self._carry(held)
            reach = (carry[2] if carry else held) * dt
            P[N, N] += reach * reach
            P[E, E] += reach * reach
        elif slip := self.config.slip_walk_s * v:
            # Across the heading only, growing with the speed: slip, crab and a track
            # that wanders sideways move the position across, never along.
            q = slip * slip * dt
            across = q * c * sn
            P[N, N] += q * sn * sn
            P[E, E] += q * c * c
            P[N, E] -= across
            P[E, N] -= across
        self.P = P
        self._note_speed_doubt()
        self._cov_dt = 0.0
        self._cov_saturated = False

    def _note_speed_doubt(self) -> None:
        var = float(self.P[V, V])
        self._speed_doubt = STALE_SPEED_SIGMAS * math.sqrt(var) if var > 0.0 else 0.0

    def _process_noise(self, dt: float, saturated: bool) -> Matrix:
        """Q for a step of ``dt`` (cached: the control rate gives dt a few values).

        The input noises are given per ``COV_INTERVAL_S`` and grow linearly with
        the time (white noise integrated), so Q does not depend on the IMU rate.
        """
        key = (dt, saturated)
        cache = self._q_cache
        Q = cache.get(key)
        if Q is not None:
            return Q
        if len(cache) >= 32:  # an irregular clock: do not grow without bound
            cache.clear()
        cfg = self.config
        Q = np.zeros((STATES, STATES))
        gyro_var = cfg.gyro_noise_radps**2 * (1e4 if saturated else 1.0)
        Q[N, N] = Q[E, E] = cfg.pos_walk_mps**2 * dt
        Q[YAW, YAW] = gyro_var * dt * COV_INTERVAL_S
        Q[V, V] = cfg.accel_noise_mps2**2 * dt * COV_INTERVAL_S
        Q[BIAS, BIAS] = cfg.gyro_bias_walk_radps2**2 * dt
        Q[SCALE, SCALE] = cfg.scale_walk_per_s**2 * dt
        Q[ABIAS, ABIAS] = cfg.accel_bias_walk_mps3**2 * dt
        for i in range(DEV0, DEV4 + 1):
            Q[i, i] = cfg.deviation_walk_radps**2 * dt
        cache[key] = Q
        return Q

    # -- measurement updates -----------------------------------------------------

    def _fuse_epoch(self, now: float, gps: tuple[GpsSample, float, float] | None) -> None:
        """Fuse every fresh measurement in one gated update (docs/estimation.md, the EKF)."""
        # While fixes come, they start the epochs; the timer only covers their absence.
        self._next_epoch_s = now + (1.5 * EPOCH_S if gps is not None else EPOCH_S)
        self._predict_covariance()
        cfg = self.config
        _, _, yaw0, v0, _, scale0, _ = self._state_head()
        # The measurement rows in order: H's entries (row, column, value), each row's
        # innovation and noise variance, and the rows of each kind of measurement.
        entries: list[tuple[int, int, float]] = []
        innovations: list[float] = []
        variances: list[float] = []
        kinds: dict[str, list[int]] = {}
        past: _Past | None = None
        if gps is not None:
            fix, gps_n, gps_e = gps
            past = self._state_at(fix.time_s - cfg.gps_delay_s)
            _, past_n, past_e, past_yaw, past_v = past
            pos_var = self._gps_var_m2()
            # The position's rows come first (see _learn_gps_noise below).
            entries += ((0, N, 1.0), (1, E, 1.0))
            innovations += (gps_n - past_n, gps_e - past_e)
            variances += (pos_var, pos_var)
            kinds["pos"] = [0, 1]
            if fix.velocity_valid:
                c, sn = math.cos(past_yaw), math.sin(past_yaw)
                vel_var = cfg.gps_vel_noise_mps**2
                entries += ((2, YAW, -past_v * sn), (2, V, c), (3, YAW, past_v * c), (3, V, sn))
                innovations += (fix.vel_n_mps - past_v * c, fix.vel_e_mps - past_v * sn)
                variances += (vel_var, vel_var)
                kinds["vel"] = [2, 3]
        course = self._course_row
        if gps is not None and course is not None:
            self._course_row = None
            i = len(innovations)
            entries.append((i, YAW, 1.0))
            innovations.append(wrap_pi(course[0] - yaw0))
            variances.append(course[1] ** 2)
            kinds["course"] = [i]
        mag_yaw = self._mag_yaw()
        compass_row = False
        if (
            cfg.use_compass
            and not self.compass_stuck
            and self._mag_fresh
            and mag_yaw is not None
            and self.yaw_valid
        ):
            # Each reading once: fusing it twice would claim twice its information.
            self._mag_fresh = False
            d0, d1, d2, d3, d4 = self._x[DEV0 : DEV4 + 1].tolist()
            cy, sy = math.cos(yaw0), math.sin(yaw0)
            c2, s2 = cy * cy - sy * sy, 2.0 * sy * cy
            predicted = yaw0 + d0 + d1 * cy + d2 * sy + d3 * c2 + d4 * s2
            slope = 1.0 - d1 * sy + d2 * cy - 2.0 * d3 * s2 + 2.0 * d4 * c2
            i = len(innovations)
            entries += (
                (i, YAW, slope),
                (i, DEV0, 1.0),
                (i, DEV1, cy),
                (i, DEV2, sy),
                (i, DEV3, c2),
                (i, DEV4, s2),
            )
            innovations.append(wrap_pi(mag_yaw - predicted))
            variances.append(cfg.yaw_noise_rad**2)
            kinds["yaw"] = [i]
            compass_row = True
        still = self._wheels_still()
        wheel = self._wheel_speed()
        count = self._gyro_n
        self._judge_mounting(now, wheel, gps)
        if still and count >= STILL_MIN_SAMPLES:
            # Wheels that have not turned at all: the vehicle is not turning either, so
            # the gyro's mean over the epoch is its bias, as precise as the readings'
            # own scatter says (and no more than STILL_RATE_FLOOR_RADPS).
            mean = self._gyro_sum / count
            scatter = max(0.0, self._gyro_sq / count - mean * mean) / (count - 1)
            i = len(innovations)
            entries.append((i, BIAS, 1.0))
            innovations.append(mean - self._state_head()[BIAS])
            variances.append(max(scatter, STILL_RATE_FLOOR_RADPS**2))
            kinds["still"] = [i]
        self._gyro_sum = self._gyro_sq = 0.0
        self._gyro_n = 0
        if wheel is not None:
            if gps is not None and gps[0].velocity_valid and self.yaw_valid:
                slipping = self._wheels_slip(now, wheel / (1.0 + scale0), gps[0], yaw0)
            else:  # not judged now: as last judged, for a while
                slipping = self._wheels_unjudged(now)
            if slipping or self._wheels_backwards:
                wheel = None  # turning without carrying the vehicle: no speed measured
        if wheel is not None:
            i = len(innovations)
            entries += ((i, V, 1.0 + scale0), (i, SCALE, v0))
            innovations.append(wheel - v0 * (1.0 + scale0))
            variances.append(cfg.wheel_speed_noise_mps**2)
            kinds["wheel"] = [i]
        m = len(innovations)
        if not m:
            return
        H = np.zeros((m, STATES))
        for i, j, value in entries:
            H[i, j] = value
        y = np.array(innovations)
        R = np.zeros((m, m))
        R.flat[:: m + 1] = variances
        # diag(H P Hᵀ) (ndarray.sum's reduction) + diag(R): the innovation variances.
        # (ndarray.dot is BLAS's product as @ is, with less of numpy's overhead.)
        hph = np.add.reduce(H.dot(self.P) * H, axis=1).tolist()
        gates = (
            ("pos", cfg.pos_gate),
            ("vel", cfg.vel_gate),
            ("yaw", cfg.yaw_gate),
            ("course", cfg.yaw_gate),
            ("wheel", cfg.vel_gate),
            ("still", cfg.yaw_gate),
        )
        keep: list[int] = []
        ratios: dict[str, float] = {}
        y_list = y.tolist()
        s_list = list(map(add, hph, variances))
        gate_s = list(s_list)
        if gps is not None:
            # The gate stays as wide as EK3_POSNE_M_NSE makes it, whatever noise was
            # learned: an RTK receiver's occasional decimetre jumps are not glitches.
            widen = max(0.0, cfg.gps_pos_noise_m**2 - self._gps_var_m2())
            gate_s[0] += widen
            gate_s[1] += widen
        compass_rejected = self.compass_rejected
        for kind, gate in gates:
            idx = kinds.get(kind)
            if idx is None:
                continue
            # Products, not powers, and no division by zero: a huge innovation or a
            # degenerate covariance gives inf or NaN (refused below), never an error.
            # A kind has one row or two (the sums as sum() would add them from 0).
            if len(idx) == 2:
                a, b = idx
                spread = gate * gate * (gate_s[a] + gate_s[b])
                squares = y_list[a] * y_list[a] + y_list[b] * y_list[b]
            else:
                (a,) = idx
                spread = gate * gate * gate_s[a]
                squares = y_list[a] * y_list[a]
            ratio = squares / spread if spread != 0.0 else math.inf
            if not math.isfinite(ratio):
                self.rejected += 1
                continue
            ratios[kind] = ratio
            if ratio < 1.0 and not (kind == "yaw" and compass_rejected):
                keep += idx
        if gps is not None:
            ratios.update(self._sequence_ratios(kinds, y_list, gate_s, ratios))
        # The fixes that settle dead reckoning or a reset (for a few EK3_TAU_OUTPUT
        # after them) move the output smoothly; those of steady driving at once.
        if gps is not None and now - self._last_gps_fused_s > self._gps_period.recent_s:
            self._smooth_until_s = now + 3.0 * cfg.tau_output_s
        smooth = gps is not None and now < self._smooth_until_s
        if len(keep) == m:
            self._apply(y, H, R, smooth)
        elif keep:
            self._apply(y[keep], H[keep], np.diag(R.diagonal()[keep]), smooth)
        if compass_row and self.compass_in_use and self.P[YAW, YAW] < self._compass_floor_var:
            # A compass error that lasts many readings is not averaged away by fusing
            # each of them: the heading stays as uncertain as the compass has shown
            # itself to be (a larger diagonal keeps P positive semi-definite).
            self.P[YAW, YAW] = self._compass_floor_var
        self._check_speed(now, ratios, gps[0] if gps is not None else None, wheel)
        if "pos" in ratios:
            self.pos_test_ratio = max(ratios["pos"], ratios.get("pos_seq", 0.0))
        if "vel" in ratios:
            self.vel_test_ratio = max(ratios["vel"], ratios.get("vel_seq", 0.0))
        if "yaw" in ratios:
            self.yaw_test_ratio = ratios["yaw"]
            if compass_row:
                self._judge_compass(now, ratios["yaw"])
        if gps is not None and past is not None:
            if ratios.get("pos", 1.0) < 1.0:
                self._learn_gps_noise(y_list[:2], s_list[:2], pos_var)
                self._gps_accepted(gps[0].time_s)
            else:
                self._gps_rejected(gps[0].time_s, gps[1] - past[1], gps[2] - past[2])

    def _sequence_ratios(
        self,
        kinds: dict[str, list[int]],
        y: list[float],
        spreads: list[float],
        ratios: dict[str, float],
    ) -> dict[str, float]:
        """Test ratios of the mean GPS innovation over the last ``SEQUENCE_FIXES`` fixes.

        A GPS that walks off steadily (spoofed, or locked on a reflection) is
        followed fix by fix, each innovation small; their mean is not, against
        its own spread ΣS/N². Only fixes that passed their own gate count (a glitch
        is already rejected and reported). Reported in the position and velocity
        test ratios (what the EKF failsafe watches); fusion is not changed by it.
        """
        # Every fix: each window is three deques of floats, summed as they stand (the same
        # sums, in the same order, as of the tuples' fields).
        out: dict[str, float] = {}
        cfg = self.config
        for kind, key, window, gate in (
            ("pos", "pos_seq", self._pos_window, cfg.pos_gate),
            ("vel", "vel_seq", self._vel_window, cfg.vel_gate),
        ):
            idx = kinds.get(kind)
            if idx is None or len(idx) != 2 or not ratios.get(kind, 1.0) < 1.0:
                continue
            a, b = idx
            first, second, spreads_w = window
            first.append(y[a])
            second.append(y[b])
            spreads_w.append(spreads[a] + spreads[b])
            n = len(first)
            if n < SEQUENCE_FIXES:
                continue
            mean_0 = sum(first) / n
            mean_1 = sum(second) / n
            spread = sum(spreads_w) / (n * n)
            if spread > 0.0:
                out[key] = (mean_0 * mean_0 + mean_1 * mean_1) / (gate * gate * spread)
        return out

    def _learn_gps_noise(
        self, innovations: list[float], spreads: list[float], r_now: float
    ) -> None:
        """Adapt the GPS position noise to the receiver's (innovation-based).

        E[y²] = H P Hᵀ + R for a filter whose R is right, so R is estimated as the
        mean squared innovation less the mean predicted spread: the mean of every
        fix for the first ``GPS_NOISE_FIXES``, over about as many after them, and
        used from the ``GPS_NOISE_MIN_FIXES``-th fix on. It only goes down from
        ``EK3_POSNE_M_NSE``: a receiver demonstrably better than that (RTK) is
        followed closely instead of being smoothed into a metre of lag, and a worse
        one never widens the gate.
        ``r_now`` is the noise the fix was fused with.

        A state that is off for longer than a fix (a GPS velocity a little late on
        its positions, a model's bias) makes every innovation large, and R learned
        from them grows: the positions then weigh less and the state goes further
        off. Half the mean square of the innovation's change from one fix to the
        next leaves such an error out (white noise: 2R); R is the lesser of the two.
        """
        y_n, y_e = innovations
        inn2 = 0.5 * (y_n * y_n + y_e * y_e)
        hph = 0.5 * (spreads[0] + spreads[1]) - r_now
        # A running mean, then a moving one: the first fix's weight is not left to the
        # starting value, which would hold an RTK receiver's noise near the parameter's
        # for hundreds of fixes.
        fixes = self._noise_fixes = self._noise_fixes + 1
        a = 1.0 / min(fixes, GPS_NOISE_FIXES)
        self._inn2_mean += a * (inn2 - self._inn2_mean)
        self._hph_mean += a * (hph - self._hph_mean)
        last = self._last_innovation
        self._last_innovation = (y_n, y_e)
        if last is not None:
            steps = self._noise_steps = self._noise_steps + 1
            d_n, d_e = y_n - last[0], y_e - last[1]
            b = 1.0 / min(steps, GPS_NOISE_FIXES)
            self._step_mean += b * (0.25 * (d_n * d_n + d_e * d_e) - self._step_mean)
        if fixes < GPS_NOISE_MIN_FIXES or self._noise_steps < GPS_NOISE_MIN_FIXES - 1:
            return
        ceiling = self.config.gps_pos_noise_m**2
        floor = min(GPS_NOISE_FLOOR_M**2, ceiling)
        learned = min(self._inn2_mean - self._hph_mean, self._step_mean)
        self._pos_var_m2 = min(ceiling, max(floor, learned))

    def _judge_compass(self, now: float, ratio: float) -> None:
        """Reject a compass that disagrees with the moving vehicle's track for long."""
        moving = (
            abs(self._state_head()[V]) > MOVING_MPS
            and self.gps_age_s(now) <= self._gps_period.recent_s
        )
        if not moving:
            return
        if ratio >= 1.0:
            self._compass_good_since_s = None
            if self._compass_bad_since_s is None:
                self._compass_bad_since_s = now
            elif not self._gate_rejected and now - self._compass_bad_since_s >= COMPASS_REJECT_S:
                self._gate_rejected = True
                self._compass_misses.clear()
                self._compass_floor_var = 0.0
                self._say("EKF: compass heading rejected for 10 s, not used", warning=True)
                self._course_fixes.clear()
                self._course_velocities.clear()
        else:
            self._compass_bad_since_s = None
            if self._compass_good_since_s is None:
                self._compass_good_since_s = now
            elif self._gate_rejected and now - self._compass_good_since_s >= COMPASS_REJECT_S:
                self._gate_rejected = False
                self._say("EKF: compass heading consistent again, in use")

    def _check_speed(
        self, now: float, ratios: dict[str, float], fix: GpsSample | None, wheel: float | None
    ) -> None:
        """Reset the speed when every speed measurement has been rejected for too long."""
        tested = [ratios[k] for k in ("vel", "wheel") if k in ratios]
        if not tested:
            return
        if min(tested) < 1.0:
            self._speed_rejected_since_s = None
            return
        if self._speed_rejected_since_s is None:
            self._speed_rejected_since_s = now
            return
        if now - self._speed_rejected_since_s < SPEED_RESET_S:
            return
        if fix is not None and fix.velocity_valid:
            speed = self._gps_speed(fix)
        elif wheel is not None:
            speed = wheel / (1.0 + float(self.x[SCALE]))
        else:
            return
        self._set_speed(speed)
        self._speed_rejected_since_s = None
        self._say(f"EKF: speed reset to {speed:.1f} m/s", warning=True)

    def _set_speed(self, speed: float) -> None:
        self.x[V] = speed
        self.P[V, :] = self.P[:, V] = 0.0
        self.P[V, V] = self.config.gps_vel_noise_mps**2
        self._pose = None

    def _apply(self, y: Vector, H: Matrix, R: Matrix, smooth: bool) -> None:
        """One filterpy (Joseph form) update with residual y. With ``smooth`` the
        position correction goes to the output offset, so the output moves smoothly."""
        x = self._synced_x()
        z = y + H.dot(x)
        try:
            new_x, new_P = kf_update(x, self.P, z, R, H)
        except np.linalg.LinAlgError:
            self.rejected += 1
            return
        # A NaN anywhere in P reaches its sum; x is checked element by element.
        values = new_x.tolist()
        if not (all(map(math.isfinite, values)) and math.isfinite(np.add.reduce(new_P, None))):
            self.rejected += 1
            return
        new_x[YAW] = values[YAW] = wrap_pi(values[YAW])
        n0, e0, yaw0, v0 = self._state_head()[:4]
        now = self._now_s
        corrections = self._corrections
        corrections.append(
            (now, values[N] - n0, values[E] - e0, wrap_pi(values[YAW] - yaw0), values[V] - v0)
        )
        while corrections[0][0] < now - HISTORY_S:
            corrections.popleft()
        if smooth:
            self._offset_n -= values[N] - n0
            self._offset_e -= values[E] - e0
        self._x, self.P = new_x, new_P
        self._note_speed_doubt()
        self._head = values[: ABIAS + 1]
        self._x_behind = False
        self._pose = None
        self.updates += 1

    def _observe_compass(self, s: ImuSample, gyro: float, last: float | None) -> None:
        """A compass is stuck when its reading repeats while the (bias-corrected) gyro turns."""
        reading = (s.mag_x_ga, s.mag_y_ga)
        if reading == self._last_mag and last is not None:
            turn_radps = gyro - self._state_head()[BIAS]
            self._stuck_turn_rad += abs(turn_radps) * max(0.0, s.time_s - last)
            if self._stuck_turn_rad > STUCK_COMPASS_TURN_RAD and not self.compass_stuck:
                self.compass_stuck = True
                self._say("EKF: compass stuck, no longer used", warning=True)
        else:
            self._stuck_turn_rad = 0.0
            if self.compass_stuck:
                self.compass_stuck = False
                self._say("EKF: compass reading again")
        self._last_mag = reading
        self._mag_fresh = True

    def _mag_yaw(self) -> float | None:
        """The heading of the last compass reading, declination applied (rad)."""
        reading = self._last_mag
        if reading is None:
            return None
        mag_x, mag_y = reading
        return wrap_pi(math.atan2(-mag_y, mag_x) + self.config.declination_rad)

    def handle_wheels(self, s: WheelSample) -> None:
        if not wheel_is_finite(s):
            self.rejected += 1
            return
        if self._wheel_ref is None or s.time_s < self._wheel_ref.time_s:
            self._wheel_ref = s
        last = self._wheel_last
        if last is not None and s.time_s > last.time_s:
            moved = (s.left_m - last.left_m) + (s.right_m - last.right_m)
            if moved:  # turning on the spot, or standing, says nothing of the way
                self._wheel_direction = 1.0 if moved > 0.0 else -1.0
                self._wheel_moved_s = s.time_s
        self._wheel_last = s

    def _direction(self, t: float, velocity: tuple[float, float] | None = None) -> float:
        """The way the vehicle travels along its heading at ``t``: +1 forward, -1 in
        reverse. A GPS course is the way it travels, its heading only when forward.

        The wheels say so while they turn, unless judged slipping or counting backwards
        (see _wheels_slip, _judge_wheels_way). Without them, with the heading known from
        a compass in use: the side of it a GPS ``velocity`` (north, east) is on, else the
        sign of the speed (which the positions and the accelerometer move). Without a
        compass either, the heading may be the course's own: the accelerometer as it
        last said since the vehicle stood (see _accel_felt), else forward, the way
        vehicles mostly drive (a course driven in reverse is then taken for forward).
        """
        if not (self._wheels_slipping or self._wheels_backwards) and (
            wheels := self._wheels_way(t)
        ):
            return wheels
        if not (self.yaw_valid and self.compass_in_use):
            return self._accel_direction or 1.0
        if velocity is not None:
            yaw = self._state_head()[YAW]
            along = velocity[0] * math.cos(yaw) + velocity[1] * math.sin(yaw)
        else:
            along = self._state_head()[V]
        return -1.0 if along < 0.0 else 1.0

    def _wheels_slip(self, now: float, wheel: float, fix: GpsSample, yaw: float) -> bool:
        """Judge the wheels against the receiver's velocity: slipping while their speed
        (the scale taken out) has been off the GPS speed along the heading by more than
        ``WHEEL_SLIP_MPS`` and ``WHEEL_SLIP_SHARE`` of it, on average over the last
        ``WHEEL_SLIP_EPOCHS`` (at least half of them). Each reading alone passes its
        gate at a standstill with the wheels spinning at 1 m/s on a stand, and the
        scale state took the difference in: 2.5 times the true speed, which a later
        outage drove on. Announced as it starts and ends, and as counting backwards
        where their speed is the GPS's turned about (encoders wired the wrong way round,
        which made every straight a reverse one). With both standing nothing is judged.
        """
        along = fix.vel_n_mps * math.cos(yaw) + fix.vel_e_mps * math.sin(yaw)
        misses, alongs = self._slip_misses, self._slip_alongs
        if now - self._slip_checked_s > WHEEL_SLIP_HOLD_S:
            misses.clear()  # from before a gap in the GPS velocity: judged afresh
            alongs.clear()
        misses.append(wheel - along)
        alongs.append(along)
        self._slip_checked_s = now
        if len(misses) >= WHEEL_SLIP_EPOCHS // 2:
            mean = sum(misses) / len(misses)
            gps = sum(alongs) / len(alongs)
            wheels = mean + gps
            if abs(gps) <= WHEEL_SLIP_MPS and abs(wheels) <= WHEEL_SLIP_MPS:
                return self._wheels_slipping  # standing: nothing to judge them by
            slipping = abs(mean) > max(WHEEL_SLIP_MPS, WHEEL_SLIP_SHARE * abs(along))
            self._wheels_slipping = slipping
            # The GPS's speed turned about: encoders wired (or mounted) backwards.
            turned = abs(wheels + gps) <= WHEEL_SLIP_SHARE * abs(gps)
            backwards = abs(gps) > WHEEL_SLIP_MPS and turned
            if backwards and wheels > 0.0 and self.compass_in_use:
                # The wheels drive forward where GPS, along the compass's heading, goes
                # backwards: that heading turned about (a board or compass mounted a
                # half turn off) is likelier than wheels counting backwards in reverse.
                self._turned_about = self._mount_turned = True
                self._say(
                    f"EKF: compass heading turned about ({wheels:+.1f} m/s forward on the "
                    f"wheels where GPS says {gps:+.1f}): check AHRS_ORIENTATION, not used",
                    warning=True,
                )
                self._forget_heading()
                misses.clear()
                alongs.clear()
                self._wheels_slipping = False
                self._slip_kind = ""
                return False
            kind = ("backwards" if backwards else "slipping") if slipping else ""
            if kind != self._slip_kind:
                self._slip_kind = kind
                if kind == "backwards":
                    self._say(
                        f"EKF: wheels count backwards ({wheels:+.1f} m/s where GPS says "
                        f"{gps:+.1f}): check the encoders, or a compass turned about "
                        "(AHRS_ORIENTATION), not used",
                        warning=True,
                    )
                elif kind:
                    self._say(
                        f"EKF: wheels slipping ({mean:+.1f} m/s against GPS), not used",
                        warning=True,
                    )
                else:
                    self._say("EKF: wheels agree with GPS again, in use")
        return self._wheels_slipping

    def _wheels_unjudged(self, now: float) -> bool:
        """Whether wheels judged slipping are still left out at ``now``, when there is no
        GPS velocity to judge them against: for ``WHEEL_SLIP_HOLD_S`` after the last
        judgement, then used again (announced) and judged afresh when it comes back."""
        if not self._wheels_slipping:
            return False
        if now - self._slip_checked_s <= WHEEL_SLIP_HOLD_S:
            return True
        self._wheels_slipping = False
        self._slip_kind = ""
        self._slip_misses.clear()
        self._slip_alongs.clear()
        self._say("EKF: wheels in use again, no GPS velocity to judge them by")
        return False

    def _wheels_way(self, t: float) -> float:
        """The way the wheels last moved (+1, -1) while that is recent at ``t``, else 0."""
        return self._wheel_direction if t - self._wheel_moved_s <= WHEEL_DIRECTION_S else 0.0

    def _gps_speed(self, fix: GpsSample) -> float:
        """The speed a fix's velocity gives, signed the way the vehicle travels."""
        velocity = (fix.vel_n_mps, fix.vel_e_mps)
        return self._direction(fix.time_s, velocity) * math.hypot(*velocity)

    def _wheels_still(self) -> bool:
        """Neither wheel has moved since the last epoch (over a usable interval)."""
        ref, last = self._wheel_ref, self._wheel_last
        if ref is None or last is None or not 0.0 < last.time_s - ref.time_s <= 1.0:
            return False
        return last.left_m == ref.left_m and last.right_m == ref.right_m

    def _wheel_speed(self) -> float | None:
        """Mean wheel speed since the last epoch (None without a usable interval)."""
        ref, last = self._wheel_ref, self._wheel_last
        if ref is None or last is None:
            return None
        self._wheel_ref = last
        dt = last.time_s - ref.time_s
        if not 0.0 < dt <= 1.0:
            return None
        return 0.5 * ((last.left_m - ref.left_m) + (last.right_m - ref.right_m)) / dt

    def handle_gps(self, s: GpsSample) -> None:
        if not usable_fix(s) or (self.initialized and s.time_s > self._now_s + MAX_FUTURE_S):
            self.rejected += 1
            return
        if self._is_stale(s):
            if self.initialized:
                self._fuse_epoch(s.time_s, None)
            return
        self.last_gps = s
        self._gps_period.observe(s.time_s)
        self._track_accuracy(s)
        n, e, _ = self.frame.to_ned(s.lat_deg, s.lon_deg, s.alt_m)
        if not self.initialized:
            self._initialise(s, n, e)
            if self.initialized:
                self._fix_velocity(s, n, e)
            return
        last = self._last_imu_s
        if (
            last is not None
            and s.time_s - self.config.gps_delay_s - last > COV_INTERVAL_S
            and s.time_s - last <= IMU_GAP_MAX_S
        ):
            # The IMU has gone silent before the fix was taken: the state is carried to
            # the fix before it is fused, not fused as it was when the IMU stopped.
            self._bridge(last, s.time_s, self._last_gyro)
        if self._antenna is not None and self.yaw_valid:
            _, _, _, yaw, _ = self._state_at(s.time_s - self.config.gps_delay_s)
            s, n, e = self._at_origin(s, n, e, yaw, self._last_gyro - self._state_head()[BIAS])
        self._use_course(s, n, e)
        self._fix_velocity(s, n, e)
        self._fuse_epoch(s.time_s, (s, n, e))

    def _at_origin(
        self, s: GpsSample, n: float, e: float, yaw: float, rate: float
    ) -> tuple[GpsSample, float, float]:
        """The fix at ``n``, ``e`` moved from the antenna to the body origin, as ArduPilot's
        EKF3 moves it: by the antenna's offset turned to the heading ``yaw``, and its
        velocity by the offset's own while the vehicle turns at ``rate`` (ω × r)."""
        assert self._antenna is not None
        x, y = self._antenna
        c, sn = math.cos(yaw), math.sin(yaw)
        off_n, off_e = x * c - y * sn, x * sn + y * c
        if s.velocity_valid:
            s = replace(
                s, vel_n_mps=s.vel_n_mps + rate * off_e, vel_e_mps=s.vel_e_mps - rate * off_n
            )
        return s, n - off_n, e - off_e

    def _track_accuracy(self, s: GpsSample) -> None:
        """Follow the receiver's reported horizontal accuracy, as ArduPilot's EKF3 does.

        The report enters an envelope that takes a larger one at once and decays
        with ``GPS_ACCURACY_TAU_S`` (each fix's report is a snapshot of a noise
        whose errors last seconds); a fix without one clears it.
        """
        last, self._accuracy_s = self._accuracy_s, s.time_s
        accuracy = s.h_acc_m
        if not (accuracy > 0.0 and math.isfinite(accuracy)):
            self._accuracy_m = 0.0
            return
        if last is not None:
            self._accuracy_m *= 1.0 - min(1.0, max(0.0, (s.time_s - last) / GPS_ACCURACY_TAU_S))
        self._accuracy_m = min(GPS_ACCURACY_MAX_M, max(self._accuracy_m, accuracy))

    def _carry(self, held_mps: float) -> tuple[float, float, float] | None:
        """Before the heading is known: the velocity (north, east m/s) the fixes give
        while they are recent, and its noise (m/s), the receiver's own or else that of
        the fixes' motion (see _fix_velocity); None where holding the position leaves
        it less in doubt, its reach ``held_mps`` (a standing vehicle's wheels say so)."""
        fix = self.last_gps
        if fix is None or self._now_s - fix.time_s > self._gps_period.recent_s:
            return None
        if fix.velocity_valid:
            carry = (fix.vel_n_mps, fix.vel_e_mps, self.config.gps_vel_noise_mps)
        elif (x := self._cv_x) is not None:
            P = self._cv_P
            carry = (float(x[2]), float(x[3]), math.sqrt(0.5 * float(P[2, 2] + P[3, 3])))
        else:
            return None
        return carry if carry[2] < held_mps else None

    def _fix_velocity(self, s: GpsSample, n: float, e: float) -> None:
        """Follow a receiver without velocity's fixes with a constant-velocity filter
        while the heading is not known, for the velocity that carries the position."""
        if self.yaw_valid or s.velocity_valid:
            self._cv_x = None
            return
        r = self._gps_var_m2()
        x = self._cv_x
        if x is None:
            self._cv_x = np.array([n, e, 0.0, 0.0])
            self._cv_P = np.diag([r, r, UNKNOWN_SPEED_SIGMA_MPS**2, UNKNOWN_SPEED_SIGMA_MPS**2])
            self._cv_s = s.time_s
            return
        dt = max(0.0, s.time_s - self._cv_s)
        self._cv_s = s.time_s
        F = np.eye(4)
        F[0, 2] = F[1, 3] = dt
        # White acceleration, both axes: the state is ordered (n, e, vn, ve).
        Q = Q_continuous_white_noise(
            dim=2, dt=dt, spectral_density=FIX_ACCEL_SIGMA_MPS2**2, block_size=2, order_by_dim=False
        )
        x, P = kf_predict(x, self._cv_P, F, Q)
        z = np.array([n, e])
        R = np.eye(2) * r
        y = z - x[:2]
        gate = self.config.pos_gate
        try:
            inside = float(y @ np.linalg.solve(P[:2, :2] + R, y)) < gate * gate
        except np.linalg.LinAlgError:
            inside = False
        if inside:  # a jump the position's own gate would refuse gives no velocity
            x, P = kf_update(x, P, z, R, _FIX_H)
        self._cv_x, self._cv_P = x, P

    def _gps_var_m2(self) -> float:
        """The GPS position noise a fix is fused with (m²): the learned noise, raised
        to the receiver's reported accuracy when it reports one."""
        accuracy = self._accuracy_m
        return max(self._pos_var_m2, accuracy * accuracy)

    def _is_stale(self, s: GpsSample) -> bool:
        """A position repeated while the vehicle moved on is a frozen receiver's."""
        latlon = (s.lat_deg, s.lon_deg)
        if latlon != self._fix_latlon:
            self._fix_latlon = latlon
            self._travel_m = 0.0
            if self._gps_stale:
                self._gps_stale = False
                self._say("EKF: GPS position moving again")
            return False
        if self._gps_stale:
            return True
        if self.initialized and self._travel_m > STALE_TRAVEL_M:
            self._gps_stale = True
            self.gps_stale_events += 1
            self._say(
                f"EKF: GPS frozen ({self._travel_m:.1f} m driven, same position), not fused",
                warning=True,
            )
            return True
        return False

    def _initialise(self, s: GpsSample, n: float, e: float) -> None:
        cfg = self.config
        if cfg.use_compass:
            mag_yaw = self._mag_yaw()
            if mag_yaw is None:
                return
            yaw = mag_yaw
            self.yaw_valid = True
        else:
            yaw = 0.0
        if self._antenna is not None and self.yaw_valid:
            s, n, e = self._at_origin(s, n, e, yaw, self._last_gyro)
        self.x[:] = 0.0
        self.x[N], self.x[E], self.x[YAW] = n, e, wrap_pi(yaw)
        # Moving already with a heading: start at the GPS speed, the way it travels.
        moving = self.yaw_valid and s.velocity_valid
        self.x[V] = self._gps_speed(s) if moving else 0.0
        self.P = self._initial_cov(max(cfg.gps_pos_noise_m, self._accuracy_m))
        if not s.velocity_valid:
            # Standing or driving: the next fixes say which, the sooner the wider this is.
            self.P[V, V] = UNKNOWN_SPEED_SIGMA_MPS**2
        if not self.yaw_valid:
            self.P[YAW, YAW] = math.pi**2
        self.initialized = True
        self.position_valid = True
        self._pose = None
        self._last_gps_fused_s = s.time_s
        self._course_fixes.clear()
        self._course_velocities.clear()
        self._say("EKF: origin set, position aligned")

    def _course(self, s: GpsSample, n: float, e: float) -> tuple[float, float, float] | None:
        """The heading now that the GPS course gives (rad), its noise (rad) and the
        speed (negative in reverse), once consistent on a straight.

        The fixes of the straight that ends now (at most ``ALIGN_WINDOW_S``, none
        from before the gyro last turned more than ``ALIGN_TURN_RAD`` or the vehicle
        last changed the way it travels) must span ``ALIGN_SPAN_S`` and a distance
        long against the GPS noise, and the courses of their two halves must agree.
        The course is the receiver's velocity when it reports one, else the chord;
        either points along the mean heading over the fixes (the other way in
        reverse), which the gyro brings to now. Every fix enters the window; the
        course is evaluated at most once per ``COURSE_CHECK_S``.
        """
        velocity = (s.vel_n_mps, s.vel_e_mps) if s.velocity_valid else None
        direction = self._enter_course_fix(s, n, e, velocity)
        fixes, velocities = self._course_fixes, self._course_velocities
        g_now = self._gyro_heading
        if s.time_s < self._next_course_s or len(fixes) < ALIGN_MIN_FIXES:
            return None
        t0, n0, e0, *_ = fixes[0]
        t1, n1, e1, *_ = fixes[-1]
        half = len(fixes) // 2
        mid = fixes[half]
        distance = math.hypot(n1 - n0, e1 - e0)
        gps_var = self._gps_var_m2()
        needed = max(ALIGN_DISTANCE_M, ALIGN_NOISE_LENGTHS * math.sqrt(gps_var))
        if t1 - t0 < ALIGN_SPAN_S or distance < needed:
            return None
        if None not in velocities:  # (a C loop: this runs at every COURSE_CHECK_S)
            known = cast("deque[tuple[float, float]]", velocities)
            vn: list[float] = list(map(_FIRST, known))
            ve: list[float] = list(map(_SECOND, known))
            first = math.atan2(sum(ve[:half]), sum(vn[:half]))
            second = math.atan2(sum(ve[half:]), sum(vn[half:]))
            course = math.atan2(sum(ve), sum(vn))
            speed = math.hypot(vn[-1], ve[-1])
            noise = self.config.gps_vel_noise_mps / max(speed * math.sqrt(len(vn)), 1e-3)
        else:
            first = math.atan2(mid[2] - e0, mid[1] - n0)
            second = math.atan2(e1 - mid[2], n1 - mid[1])
            course = math.atan2(e1 - e0, n1 - n0)
            speed = distance / (t1 - t0)
            noise = math.sqrt(2.0 * gps_var) / distance
        if abs(wrap_pi(first - second)) > ALIGN_AGREE_RAD:
            return None
        if self._course_from_stop and not self._mount_turned:
            # Driven off from a standstill: the acceleration is in the window. (Over a
            # straight of steady driving a changing slope could pass for one.)
            felt = self._accel_felt(fixes, course, velocities)
            if felt:
                self._judge_wheels_way(felt, s.time_s)
                self._accel_direction = felt
                direction = self._direction(s.time_s, velocity)
        # The fixes are fused as positions too: the course counts at half its weight.
        noise = max(COURSE_NOISE_MIN_RAD, 2.0 * noise)
        # The chord (or the mean velocity) points along the mean heading over the fixes,
        # or straight against it in reverse.
        g_mean = sum(map(_FOURTH, fixes)) / len(fixes)
        if direction < 0.0:
            course += math.pi
        return wrap_pi(course + (g_now - g_mean)), noise, direction * speed

    def _judge_wheels_way(self, felt: float, t: float) -> None:
        """Set the wheels' way at ``t`` against the way the accelerometer ``felt`` the
        vehicle drive off: the other way, they count backwards (wired or mounted so),
        and say nothing of the speed or the way until a drive-off where they agree.
        Only the accelerometer can tell it without a compass: the GPS course driven
        the wheels' way round is a heading turned about, with which they agree."""
        wheels = self._wheels_way(t)
        if not wheels or (wheels != felt) == self._wheels_backwards:
            return
        self._wheels_backwards = not self._wheels_backwards
        if self._wheels_backwards:
            self._say(
                "EKF: wheels count backwards against the accelerometer: check the "
                "encoders, not used",
                warning=True,
            )
        else:
            self._say("EKF: wheels agree with the accelerometer again, in use")

    def _enter_course_fix(
        self, s: GpsSample, n: float, e: float, velocity: tuple[float, float] | None
    ) -> float:
        """Add fix ``s`` (at ``n``, ``e``; the receiver's ``velocity``) to the course's
        window and drop the fixes from before the straight that ends with it; the way
        the vehicle travels (see _direction)."""
        fixes = self._course_fixes
        velocities = self._course_velocities
        stop = self._stop(s, velocity)
        last: _CourseFix | None = None
        last_velocity: tuple[float, float] | None = None
        if stop:
            # It may drive off either way, and a straight starts again: from the last
            # fix when it turned about between them (the acceleration felt is in there).
            self._accel_direction = 0.0
            self._course_from_stop = True
            if fixes and stop == "turned":
                last, last_velocity = fixes[-1], velocities[-1]
            fixes.clear()
            velocities.clear()
        direction = self._direction(s.time_s, velocity)
        if last is not None:
            fixes.append((*last[:6], direction))
            velocities.append(last_velocity)
        fixes.append((s.time_s, n, e, self._gyro_heading, *self._integrals_at(s), direction))
        velocities.append(velocity)
        g_now = self._gyro_heading
        while fixes and (
            fixes[0][0] < s.time_s - ALIGN_WINDOW_S
            or abs(fixes[0][3] - g_now) > ALIGN_TURN_RAD
            or fixes[0][6] != direction
        ):
            fixes.popleft()
            velocities.popleft()
            self._course_from_stop = False
        return direction

    @staticmethod
    def _accel_felt(
        fixes: deque[_CourseFix],
        course: float,
        velocities: deque[tuple[float, float] | None],
    ) -> float:
        """The way the accelerometer says the vehicle travelled along a straight's
        fixes: +1 forward, -1 in reverse, 0 when it cannot tell.

        The speed along the straight is a + b·t + k·I(t), I the forward acceleration's
        integral and k its sign: +1 forward, -1 in reverse (a the unknown start, b
        the accelerometer's bias and a steady slope's pull). With the receiver's
        velocities that is fitted to their speeds; else the distance driven,
        c + a·t + b·t²/2 + k·D(t) with D the double integral, to the fixes' positions
        along the course. The least-squares k counts where it is ``DIRECTION_SIGMAS``
        of its own error from 0 and within a factor ``DIRECTION_SCALE`` of ±1: a slope
        that changes under the vehicle can pass for a gentle acceleration, seldom for
        one of the size the GPS saw. At a steady speed I is constant (D a line) and
        nothing is told.
        """
        # Relative to the first fix (the integrals run from the log's start).
        t0, n0, e0, _, i0, d0, _ = fixes[0]
        if None not in velocities:
            known = cast("deque[tuple[float, float]]", velocities)
            # Along the way it goes now: a speed through a standstill keeps its sign.
            vn1, ve1 = known[-1]
            now = math.hypot(vn1, ve1)
            if now <= 0.0:
                return 0.0
            y = np.array([(vn * vn1 + ve * ve1) / now for vn, ve in known])
            X = np.array([(1.0, t - t0, i - i0) for t, _, _, _, i, _, _ in fixes])
        else:
            c, sn = math.cos(course), math.sin(course)
            y = np.array([(n - n0) * c + (e - e0) * sn for _, n, e, *_ in fixes])
            X = np.array([(1.0, t - t0, (t - t0) ** 2, d - d0) for t, _, _, _, _, d, _ in fixes])
        coef, residual, rank, _ = np.linalg.lstsq(X, y, rcond=None)
        columns = X.shape[1]
        if rank < columns or len(y) <= columns or not len(residual):
            return 0.0
        k = float(coef[-1])
        var = float(residual[0]) / (len(y) - columns) * float(np.linalg.inv(X.T @ X)[-1, -1])
        if not (
            1.0 / DIRECTION_SCALE <= abs(k) <= DIRECTION_SCALE
            and k * k >= DIRECTION_SIGMAS**2 * var
        ):
            return 0.0
        return 1.0 if k > 0.0 else -1.0

    def _integrals_at(self, s: GpsSample) -> tuple[float, float]:
        """The accelerometer's integrals (once, twice) when fix ``s`` was taken, a GPS
        delay before it came (the newest kept then, else the oldest)."""
        taken = s.time_s - self.config.gps_delay_s + 1e-9
        integrals = self._imu_history
        for t, speed, distance in reversed(integrals):
            if t <= taken:
                return speed, distance
        if integrals:
            return integrals[0][1], integrals[0][2]
        return self._imu_speed, self._imu_distance

    def _stop(
        self, s: GpsSample, velocity: tuple[float, float] | None
    ) -> Literal["stands", "turned"] | None:
        """Whether the vehicle stands at fix ``s`` ("stands"), went through a standstill
        since the last fix ("turned": its velocity, the receiver's or the speed
        state's, turned about), or neither (None).

        How fast it moves: the receiver's ``velocity``, else the speed state once the
        heading is known, else the fixes' own velocity (see _fix_velocity).
        """
        v = self._state_head()[V] if self.yaw_valid else math.nan
        last_velocity, last_v = self._stop_from
        self._stop_from = velocity, v
        if velocity is not None:
            if math.hypot(*velocity) < STANDING_MPS:
                return "stands"
            # Moving at both fixes, the other way now (not a standing receiver's noise).
            if (
                last_velocity is not None
                and math.hypot(*last_velocity) >= STANDING_MPS
                and velocity[0] * last_velocity[0] + velocity[1] * last_velocity[1] < 0.0
            ):
                return "turned"
            return None
        if self.yaw_valid:
            if abs(v) < STANDING_MPS:
                return "stands"
            return "turned" if v * last_v < 0.0 else None
        cv = self._cv_x
        standing = cv is not None and math.hypot(float(cv[2]), float(cv[3])) < STANDING_MPS
        return "stands" if standing else None

    def _use_course(self, s: GpsSample, n: float, e: float) -> None:
        """Check the compass against the course, and align from it where needed."""
        found = self._course(s, n, e)
        if found is None:
            return
        self._next_course_s = s.time_s + COURSE_CHECK_S
        yaw, noise, speed = found
        self._judge_gyro(s.time_s, yaw)
        if self.config.use_compass and self._last_mag is not None and not self.compass_stuck:
            miss = self._judge_compass_course(s.time_s, yaw)
            # The course's own noise (the fused figure is doubled: see _course).
            self._learn_compass_error(miss, 0.5 * noise)
        if self.yaw_valid:
            # A heading measurement in this fix's epoch: it keeps the compass's learned
            # deviation honest.
            self._course_row = (yaw, noise)
        if self.config.use_compass and not self.compass_rejected and self.yaw_valid:
            return
        changed = abs(wrap_pi(yaw - float(self.x[YAW])))
        spread = math.sqrt(float(self.P[YAW, YAW]) + noise * noise)
        if self.yaw_valid and changed < 3.0 * spread:
            return  # consistent with the course, its noise and all: nothing to align
        self.x[YAW] = yaw
        self.x[V] = speed
        for i in (YAW, V):
            self.P[i, :] = self.P[:, i] = 0.0
        self.P[YAW, YAW] = math.radians(3.0) ** 2
        self.P[V, V] = self.config.gps_vel_noise_mps**2
        self._forget_history()
        self._pose = None
        self.yaw_valid = True
        self._say("EKF: heading aligned from GPS course")

    def _judge_mounting(
        self, now: float, wheel: float | None, gps: tuple[GpsSample, float, float] | None
    ) -> None:
        """Judge the board's mounting at an epoch, before its gyro sums are cleared.

        A ground vehicle's horizontal specific force in its own axes is its speed's
        change forward and the turn's centripetal v·ω to the right (a complex number
        r = v̇ + i·v·ω); a board turned by ψ about its z axis reads f = r·e^(-iψ). The
        epochs' covariance of f with r (their means over the memory taken out: a tilted
        board's or a slope's gravity) gives ψ, and its coherence how well one explains
        the other, and ψ is known up to a half turn only. The speed is the wheels',
        else the receiver's velocity, else its fixes'. A board judged turned (a quarter
        turn) is announced and refuses arming; its forward axis no longer drives the
        speed, its compass is left out and the heading the compass gave is forgotten
        (until the GPS course gives one). Cleared by a judgement within MOUNT_LEVEL_RAD.
        """
        n, count = self._accel_n, self._gyro_n
        if not n or not count:
            return
        f = complex(self._accel_sx / n, self._accel_sy / n)
        self._accel_sx = self._accel_sy = 0.0
        self._accel_n = 0
        if wheel is not None:
            v = wheel
        elif gps is not None and gps[0].velocity_valid:
            v = math.hypot(gps[0].vel_n_mps, gps[0].vel_e_mps)
        elif gps is not None and (last_fix := self._mount_fix) is not None:
            # A receiver without velocity: the fixes' own (never the state's, which the
            # accelerometer being judged drives).
            t0, n0, e0 = last_fix
            dt_fix = now - t0
            v = math.hypot(gps[1] - n0, gps[2] - e0) / dt_fix if 0.0 < dt_fix <= 1.0 else math.nan
        else:
            v = math.nan
        self._mount_fix = (now, gps[1], gps[2]) if gps is not None else None
        if not abs(v) <= MOUNT_SPEED_MAX_MPS:  # none, or no vehicle's
            self._mount_last = None
            return
        centripetal = v * self._gyro_sum / count
        last, self._mount_last = self._mount_last, (now, v, f, centripetal)
        if last is None or not 0.0 < now - last[0] <= 1.0:
            return
        # Between the two epochs: the speed's change over the interval, the mean of
        # their forces and turns.
        dt = now - last[0]
        r = complex((v - last[1]) / dt, 0.5 * (centripetal + last[3]))
        f = 0.5 * (f + last[2])
        w, sf, sr, sfr, sff, srr = self._mount_sums
        keep = math.exp(-dt / MOUNT_MEMORY_S)
        w = keep * w + dt
        sf = keep * sf + dt * f
        sr = keep * sr + dt * r
        sfr = keep * sfr + dt * f * r.conjugate()
        sff = keep * sff + dt * (f.real * f.real + f.imag * f.imag)
        srr = keep * srr + dt * (r.real * r.real + r.imag * r.imag)
        self._mount_sums = (w, sf, sr, sfr, sff, srr)
        cov = sfr - sf * sr.conjugate() / w
        var_f = sff - (sf.real * sf.real + sf.imag * sf.imag) / w
        var_r = srr - (sr.real * sr.real + sr.imag * sr.imag) / w
        if w < MOUNT_MIN_S or var_r < MOUNT_EXCITATION or var_f <= 0.0:
            return
        if abs(cov) < MOUNT_COHERENCE * math.sqrt(var_f * var_r):
            return
        # f = r·e^(-iψ): the covariance's phase is -ψ, known only up to a half turn: a
        # board turned about reads as wheels counting backwards, or as driving in
        # reverse on a speed without its sign (those are judged against the GPS course).
        turned = wrap_pi(-2.0 * cmath.phase(cov)) / 2.0
        if not self._mount_turned and abs(turned) > MOUNT_TURNED_RAD:
            from_compass = self.yaw_valid and self.compass_in_use
            deg = math.degrees(turned)
            self._mount_turned = True
            self._say(
                f"EKF: accelerometer reads the vehicle's acceleration turned {deg:+.0f} or "
                f"{deg - math.copysign(180.0, deg):+.0f} deg: check AHRS_ORIENTATION and the "
                "IMU's axes",
                warning=True,
            )
            if from_compass:
                # The compass on the same board was turned as much: judged by its
                # heading the wheels would seem to count backwards.
                self._forget_heading()
        elif self._mount_turned and abs(turned) < MOUNT_LEVEL_RAD and not self._turned_about:
            self._mount_turned = False
            self._say("EKF: accelerometer reads the vehicle's acceleration straight again")

    def _forget_heading(self) -> None:
        """No heading: the one the state has came from a compass judged turned."""
        self.yaw_valid = False
        self.P[YAW, :] = self.P[:, YAW] = 0.0
        self.P[YAW, YAW] = math.pi**2
        self._forget_history()
        self._pose = None

    def _judge_gyro(self, now: float, heading: float) -> None:
        """Judge the gyro's turn against the GPS course's between two straights, the
        last one's ``heading`` (from the course) now: a gyro whose axis is the wrong way
        round turns every turn the other way, and the heading follows it between the
        straights. Announced, and a pre-arm failure, after GYRO_AGAINST_TURNS such turns
        in a row; cleared by a turn the right way."""
        gyro = self._gyro_heading
        last, self._straight = self._straight, (heading, gyro, now)
        if last is None or now - last[2] > GYRO_TURN_SPAN_S:
            return
        course = wrap_pi(heading - last[0])
        size = abs(course)
        if not GYRO_TURN_MIN_RAD <= size <= GYRO_TURN_MAX_RAD:
            if size < GYRO_TURN_MIN_RAD:
                self._straight = (last[0], last[1], now)  # the same straight, or near
            return
        turned = gyro - last[1]
        if abs(wrap_pi(turned + course)) <= GYRO_TURN_SHARE * size:
            self._turns_against += 1
            if self._turns_against >= GYRO_AGAINST_TURNS and not self._gyro_against:
                self._gyro_against = True
                self._say(
                    f"EKF: gyro turned {math.degrees(turned):+.0f} deg where the GPS course "
                    f"turned {math.degrees(course):+.0f}: check the IMU's axes (z down)",
                    warning=True,
                )
        elif abs(wrap_pi(turned - course)) <= GYRO_TURN_SHARE * size:
            self._turns_against = 0
            if self._gyro_against:
                self._gyro_against = False
                self._say("EKF: gyro turns with the GPS course again")

    def _judge_compass_course(self, now: float, course: float) -> float:
        """Reject a compass whose heading, deviation and all, keeps disagreeing with the
        GPS course on straights; take it back once it keeps agreeing. Returns how far
        it is off the course (rad)."""
        x = self.x
        mag_yaw = self._mag_yaw()
        assert mag_yaw is not None
        d0, d1, d2, d3, d4 = x[DEV0 : DEV4 + 1].tolist()
        c, sn = math.cos(course), math.sin(course)
        deviation = d0 + d1 * c + d2 * sn + d3 * (c * c - sn * sn) + d4 * 2.0 * sn * c
        miss = abs(wrap_pi(mag_yaw - deviation - course))
        checks = self._compass_checks
        checks.append(miss)
        if len(checks) < checks.maxlen:  # type: ignore[operator]
            return miss
        bad = sum(1 for m in checks if m > COMPASS_COURSE_RAD)
        if not self._course_rejected and bad >= COMPASS_COURSE_BAD:
            self._course_rejected = True
            # Its misses were a faulty compass's, not the error of one in use.
            self._compass_misses.clear()
            self._compass_floor_var = 0.0
            self._say(
                f"EKF: compass {math.degrees(sorted(checks)[len(checks) // 2]):.0f} deg off the "
                "GPS course, not used",
                warning=True,
            )
        elif self._course_rejected and bad == 0:
            self._course_rejected = False
            self._say("EKF: compass agrees with GPS course again, in use")
        return miss

    def _learn_compass_error(self, miss: float, course_noise: float) -> None:
        """Learn the compass's error beyond its deviation curve from its misses against
        the GPS course: their mean square less the course's own variance, at most
        ``COMPASS_ERROR_MAX_RAD``: a compass further off is a fault for the course
        check to judge, and a wider heading would let its readings through the gate."""
        misses = self._compass_misses
        misses.append((miss * miss, course_noise * course_noise))
        if len(misses) < COMPASS_MISS_MIN:
            return
        n = len(misses)
        learned = sum(m for m, _ in misses) / n - sum(q for _, q in misses) / n
        self._compass_floor_var = min(COMPASS_ERROR_MAX_RAD**2, max(0.0, learned))

    def _gps_accepted(self, now: float) -> None:
        if self._glitch_since_s is not None:
            self._say("EKF: GPS glitch cleared")
        if self._gps_lost_announced:
            self._say("EKF: GPS position fused again")
        self._glitch_since_s = None
        self._gps_lost_announced = False
        self._last_gps_fused_s = now

    def _gps_rejected(self, now: float, dn: float, de: float) -> None:
        self._last_innovation = None  # the next fused fix's change is not from this one
        if self._glitch_since_s is None:
            self._glitch_since_s = now
            self.glitches += 1
            self._say(f"EKF: GPS glitch, {math.hypot(dn, de):.3g} m jump rejected", warning=True)
            return
        if now - self._glitch_since_s < GLITCH_RESET_S:
            return
        # Rejected for this long: the receiver is right and the estimate is off.
        self.x[N] += dn
        self.x[E] += de
        self._offset_n -= dn
        self._offset_e -= de
        for i in (N, E):
            self.P[i, :] = self.P[:, i] = 0.0
            self.P[i, i] = max(self.config.gps_pos_noise_m, self._accuracy_m) ** 2
        self._forget_history()
        for window in (*self._pos_window, *self._vel_window):
            window.clear()
        self._pose = None
        self._glitch_since_s = None
        self.pos_test_ratio = 0.0
        self._last_gps_fused_s = now
        self.resets += 1
        self._smooth_until_s = now + 3.0 * self.config.tau_output_s
        fix = self.last_gps
        if fix is not None and fix.velocity_valid:
            self._set_speed(self._gps_speed(fix))
        self._say(f"EKF: position reset to GPS ({math.hypot(dn, de):.3g} m)", warning=True)

    def _state_at(self, t: float) -> _Past:
        """The predicted state at time ``t``: linearly between the two IMU samples about
        it (a 25 Hz IMU's sample can be 20 ms from a fix's time, 0.1 m at 5 m/s), with
        the corrections made since each of them.

        A state kept from before an update lacks its correction: fused against it, a
        fix a GPS delay longer than the fixes' period would correct the state again
        for what the last fix already did, and from a delay of about two periods the
        corrections grow instead of settling.
        """
        # From the newest: the history's times only grow, and t is a GPS delay ago.
        limit = t + 1e-9
        newer: _Past | None = None
        for past in reversed(self._history):
            if past[0] <= limit:
                if newer is None or past[0] >= t - 1e-9:
                    return self._corrected(past)
                t0, n0, e0, yaw0, v0 = self._corrected(past)
                t1, n1, e1, yaw1, v1 = self._corrected(newer)
                f = (t - t0) / (t1 - t0)
                yaw = wrap_pi(yaw0 + f * wrap_pi(yaw1 - yaw0))
                return (t, n0 + f * (n1 - n0), e0 + f * (e1 - e0), yaw, v0 + f * (v1 - v0))
            newer = past
        n, e, yaw, v = self._state_head()[:4]
        return (t, n, e, yaw, v)

    def _corrected(self, past: _Past) -> _Past:
        """``past`` with every correction made at or after its time (the update that
        follows a prediction comes after its state was kept)."""
        t, n, e, yaw, v = past
        corrected = False
        for made, dn, de, dyaw, dv in reversed(self._corrections):
            if made < t:
                break
            n, e, yaw, v = n + dn, e + de, yaw + dyaw, v + dv
            corrected = True
        return (t, n, e, wrap_pi(yaw), v) if corrected else past

    def _forget_history(self) -> None:
        """After a reset or an alignment: no kept state, correction or fixes' velocity
        describes the state as it now is."""
        self._history.clear()
        self._corrections.clear()
        self._cv_x = None

    def note_time(self, now: float) -> None:
        """Let the filter know the time (announces a GPS loss once, as it starts)."""
        if (
            self.initialized
            and not self._gps_lost_announced
            and now - self._last_gps_fused_s >= self._gps_period.recent_s
        ):
            self._gps_lost_announced = True
            self._last_innovation = None
            self._say("EKF: GPS lost, dead reckoning", warning=True)

    def _say(self, text: str, *, warning: bool = False) -> None:
        self._events.append(EstimatorEvent(time_s=self._now_s, text=text, warning=warning))
