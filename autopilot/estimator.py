"""What every pose estimator offers the vehicle: the pose, its health, and its events.

:class:`EstimatorHealth` is what EKF_STATUS_REPORT, ESTIMATOR_STATUS and the SYS_STATUS
AHRS bit report, whichever estimator ``AHRS_EKF_TYPE`` chose; ``ESTIMATOR_PARAMS`` are
both estimators' parameters and :func:`declination_of` the declination they add to the
compass. See docs/architecture.md (what every estimator offers) and docs/estimation.md.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from autopilot.geodesy import LocalFrame
from autopilot.magnetic import declination_rad
from autopilot.messages import GpsSample, SensorSample
from autopilot.orientation import ROTATIONS
from autopilot.parameters import ParameterStore, ParamSpec, ParamType, enum_param, real_param
from autopilot.tracker import Pose2D

#: The pose estimators' parameters (the EKF's EK3_*, the complementary filter's SEED_*)
#: and the dead-reckoning limit.
ESTIMATOR_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec(
        name="AHRS_EKF_TYPE",
        type=ParamType.INT8,
        default=3,
        units="",
        min=0,
        max=3,
        description="Pose estimator the vehicle steers on.",
        values=((0, "complementary filter"), (3, "EKF")),
    ),
    real_param("EK3_POSNE_M_NSE", 0.7, "m", 0.1, 10.0, "GPS horizontal position noise (1 sigma)."),
    real_param(
        "EK3_VELNE_M_NSE", 0.3, "m/s", 0.05, 5.0, "GPS horizontal velocity noise (1 sigma)."
    ),
    real_param(
        "EK3_YAW_M_NSE",
        0.1,
        "rad",
        0.05,
        1.0,
        "Compass heading noise (1 sigma) after the deviation the EKF learns.",
    ),
    real_param("EK3_WENC_VERR", 0.1, "m/s", 0.01, 1.0, "Wheel encoder speed noise (1 sigma)."),
    real_param("EK3_GYRO_P_NSE", 0.015, "rad/s", 0.0001, 0.1, "Gyro noise in the prediction."),
    real_param("EK3_ACC_P_NSE", 0.5, "m/s/s", 0.01, 5.0, "Forward acceleration process noise."),
    real_param("EK3_GBIAS_P_NSE", 0.0005, "rad/s/s", 0.0, 0.01, "Gyro bias random walk."),
    real_param(
        "EK3_ABIAS_P_NSE",
        0.05,
        "m/s/s/s",
        0.00001,
        0.2,
        "Random walk of the forward accelerometer's bias, which also takes up gravity "
        "on a slope (g times the sine of the pitch).",
    ),
    ParamSpec(
        name="EK3_POS_I_GATE",
        type=ParamType.INT16,
        default=500,
        units="",
        min=100,
        max=1000,
        description="GPS position innovation gate in hundredths of a standard deviation.",
    ),
    ParamSpec(
        name="EK3_VEL_I_GATE",
        type=ParamType.INT16,
        default=500,
        units="",
        min=100,
        max=1000,
        description="Velocity (GPS, wheel) innovation gate in hundredths of a standard deviation.",
    ),
    ParamSpec(
        name="EK3_YAW_I_GATE",
        type=ParamType.INT16,
        default=300,
        units="",
        min=100,
        max=1000,
        description="Compass heading innovation gate in hundredths of a standard deviation.",
    ),
    ParamSpec(
        name="EK3_TAU_OUTPUT",
        type=ParamType.INT16,
        default=100,
        units="cs",
        min=0,
        max=500,
        description=(
            "Time constant with which a position reset, or the first fix after dead "
            "reckoning, reaches the output (0: at once)."
        ),
    ),
    ParamSpec(
        name="EK3_SRC1_YAW",
        type=ParamType.INT8,
        default=1,
        units="",
        min=1,
        max=8,
        description=(
            "Heading source: the compass, or the GPS course (aligned once moving). 8 is "
            "ArduPilot's number for a heading from the motion (its GSF) with no compass; "
            "the GPS reports no yaw of its own, so 2 is the GPS course too."
        ),
        values=((1, "compass"), (2, "GPS course"), (8, "GSF: the GPS course")),
    ),
    ParamSpec(
        name="GPS1_DELAY_MS",
        type=ParamType.INT16,
        default=100,
        units="ms",
        min=0,
        max=500,
        description="How old a GPS solution is when it arrives.",
    ),
    enum_param(
        "AHRS_ORIENTATION",
        ParamType.INT8,
        0,
        "How the board is mounted: its IMU's and compass's readings are turned by this "
        "rotation (ArduPilot's, named in the order applied) into the body frame.",
        tuple((number, label) for number, (label, *_) in ROTATIONS.items()),
    ),
    real_param(
        "GPS1_POS_X",
        0.0,
        "m",
        -5.0,
        5.0,
        "The GPS antenna's position ahead of the body origin (negative: behind it). "
        "The EKF moves each fix and its velocity from the antenna to the origin.",
    ),
    real_param(
        "GPS1_POS_Y",
        0.0,
        "m",
        -5.0,
        5.0,
        "The GPS antenna's position right of the body origin (negative: left of it).",
    ),
    real_param(
        "COMPASS_DEC",
        0.0,
        "rad",
        -3.142,
        3.142,
        "Magnetic declination, added to the compass heading when COMPASS_AUTODEC is 0.",
    ),
    ParamSpec(
        name="COMPASS_AUTODEC",
        type=ParamType.INT8,
        default=1,
        units="",
        min=0,
        max=1,
        description="Declination from the world magnetic model at the EKF's origin (else "
        "COMPASS_DEC).",
        values=((0, "Disabled"), (1, "Enabled")),
    ),
    real_param(
        "FS_DR_TIMEOUT",
        15.0,
        "s",
        1.0,
        300.0,
        "Dead reckoning without GPS for this long stops the vehicle (HOLD).",
    ),
    ParamSpec(
        name="SEED_HDG_KF",
        type=ParamType.INT8,
        default=0,
        units="",
        min=0,
        max=1,
        description="With AHRS_EKF_TYPE 0: heading from the seed's angle/bias Kalman filter.",
        values=((0, "compass blend"), (1, "angle/bias Kalman filter")),
    ),
    real_param("SEED_Q_ANGLE", 0.001, "deg*deg/s", 0.0, 10.0, "Seed filter: angle process noise."),
    real_param("SEED_Q_BIAS", 0.0001, "deg*deg/s^3", 0.0, 10.0, "Seed filter: bias process noise."),
    real_param("SEED_R_MEASURE", 0.11, "deg*deg", 1e-6, 1000.0, "Seed filter: compass noise."),
)


def declination_of(params: ParameterStore, frame: LocalFrame, year: float | None = None) -> float:
    """``COMPASS_DEC``, or with ``COMPASS_AUTODEC`` the world magnetic model's at the
    frame's origin on ``year`` (decimal; the model's current epoch when unknown)."""
    if params["COMPASS_AUTODEC"]:
        return declination_rad(frame.origin.lat_deg, frame.origin.lon_deg, year)
    return params["COMPASS_DEC"]


@dataclass(frozen=True, slots=True, kw_only=True)
class EstimatorHealth:
    """A snapshot of the estimator's solution quality.

    Attributes
    ----------
    initialized : bool
        A position and a heading have been set.
    attitude_ok, velocity_ok : bool
        Heading and horizontal velocity are usable.
    pos_rel_ok, pos_abs_ok : bool
        Horizontal position usable relative to the start (dead reckoning) and
        absolutely (GPS fused recently).
    gps_glitch : bool
        GPS position measurements are currently being rejected.
    compass_ok : bool
        The compass is being fused (not stuck, not rejected for long).
    pos_test_ratio, vel_test_ratio, yaw_test_ratio : float
        Last normalised innovation test ratios (innovation² / (gate² · S)).
    pos_var_m2, yaw_var_rad2 : float
        Horizontal position variance (sum of north and east), heading variance.
    time_since_gps_s : float
        Since the last GPS position was accepted (inf before the first one).
    upright : bool
        The IMU reads gravity downward, as a board reporting forward, right, down
        does (False: it is mounted upside down, and every turn reads mirrored).
    gyro_ok : bool
        The gyro turns the way the GPS course does (False: its axis is reversed).
    mounting_ok : bool
        The accelerometer feels the vehicle's acceleration along its own axes, and the
        compass's heading is not turned about against the wheels (False: the board is
        mounted turned about z from what AHRS_ORIENTATION says).
    """

    initialized: bool = False
    attitude_ok: bool = False
    velocity_ok: bool = False
    pos_rel_ok: bool = False
    pos_abs_ok: bool = False
    gps_glitch: bool = False
    compass_ok: bool = False
    pos_test_ratio: float = 0.0
    vel_test_ratio: float = 0.0
    yaw_test_ratio: float = 0.0
    pos_var_m2: float = 0.0
    yaw_var_rad2: float = 0.0
    time_since_gps_s: float = float("inf")
    upright: bool = True
    gyro_ok: bool = True
    mounting_ok: bool = True

    @property
    def healthy(self) -> bool:
        """Good enough to arm on and to steer on (the SYS_STATUS AHRS health bit)."""
        return (
            self.initialized
            and self.attitude_ok
            and self.pos_abs_ok
            and self.pos_test_ratio < 1.0
            and self.yaw_test_ratio < 1.0
        )

    def problem(self) -> str | None:
        """Why the estimate is not healthy, in words for a ``PreArm:`` message."""
        if not self.upright:
            return "IMU upside down: gravity reads up"
        if not self.gyro_ok:
            return "Gyro turns against the GPS course"
        if not self.mounting_ok:
            return "Board turned: check AHRS_ORIENTATION"
        if not self.initialized:
            return "EKF not initialised"
        if not self.attitude_ok:
            return "EKF heading not aligned"
        if not self.pos_abs_ok:
            return "EKF has no GPS position"
        if self.pos_test_ratio >= 1.0 or self.gps_glitch:
            return "EKF GPS position rejected"
        if self.yaw_test_ratio >= 1.0:
            return "EKF compass rejected"
        return None


#: A GPS position counts as recent for at least this long (s): within it the position
#: is absolute, beyond it the estimate dead-reckons.
GPS_RECENT_S = 1.0
#: A gap between fixes longer than this is a loss, not the receiver's period (s).
GPS_PERIOD_MAX_S = 1.5


class GpsPeriod:
    """The receiver's fix period, learned from the gaps between its fixes, and how long
    a fix stays recent: ``GPS_RECENT_S``, or two periods of a receiver slower than
    2 Hz (a 1 Hz module's fix is recent for 2 s, not "lost" before each next one).

    Gaps longer than ``GPS_PERIOD_MAX_S`` are losses and are not learned; until a
    gap has been learned, a fix stays recent for ``GPS_PERIOD_MAX_S``.
    """

    __slots__ = ("_last_s", "period_s", "recent_s")

    def __init__(self) -> None:
        self._last_s: float | None = None
        #: The mean gap between fixes (s); 0 until two fixes have come.
        self.period_s = 0.0
        self.recent_s = GPS_PERIOD_MAX_S

    def observe(self, time_s: float) -> None:
        """A fix at ``time_s`` (the receiver's own stamps, in order)."""
        last, self._last_s = self._last_s, time_s
        if last is None:
            return
        gap = time_s - last
        if not 0.0 < gap <= GPS_PERIOD_MAX_S:
            return
        period = self.period_s
        self.period_s = period = gap if period == 0.0 else period + 0.2 * (gap - period)
        self.recent_s = max(GPS_RECENT_S, 2.0 * period)


@dataclass(frozen=True, slots=True, kw_only=True)
class EstimatorEvent:
    """Something the pilot is told (a STATUSTEXT): a glitch, a reset, a loss."""

    time_s: float
    text: str
    warning: bool = False


class PoseEstimator(Protocol):
    """The interface the vehicle, the runner and telemetry use."""

    #: What it is, for reports: "ekf", "complementary" or "seed".
    name: str

    @property
    def pose(self) -> Pose2D: ...
    @property
    def position_valid(self) -> bool: ...
    @property
    def yaw_valid(self) -> bool: ...
    @property
    def last_gps(self) -> GpsSample | None: ...
    @property
    def rejected(self) -> int: ...
    def handle(self, sample: SensorSample) -> None: ...
    def health(self, now: float) -> EstimatorHealth: ...
    def take_events(self) -> list[EstimatorEvent]: ...
    def reset_pose(self, n_m: float, e_m: float, yaw_rad: float) -> None: ...
    def note_time(self, now: float) -> None: ...
    def gps_age_s(self, now: float) -> float: ...
    def test_ratios(self) -> tuple[float, float, float]:
        """The last (position, velocity, heading) innovation test ratios; NaN if none."""
        ...
