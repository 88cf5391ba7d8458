"""What every pose estimator offers the vehicle: the pose, its health, and its events.

Theory of operation
-------------------
The vehicle steers on one estimator, chosen by ``AHRS_EKF_TYPE`` as in
ArduPilot: 3 is the EKF (:mod:`autopilot.ekf`, the default), 0 the
complementary filter (:mod:`autopilot.pose`, ArduPilot's DCM slot). Both take
the same sensor samples and answer the same questions, so modes, arming
checks, failsafes and telemetry never need to know which one runs.

:class:`EstimatorHealth` carries what EKF_STATUS_REPORT, ESTIMATOR_STATUS and
the SYS_STATUS AHRS bit report: solution flags, normalised innovation test
ratios (≥ 1 means the last measurement of that kind was rejected), variances
and the time since the last GPS fix was fused.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from autopilot.messages import GpsSample, SensorSample
from autopilot.tracker import Pose2D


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
