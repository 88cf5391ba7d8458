"""Pose from the sensors: a complementary filter over GPS, gyro, compass and odometry.

:class:`ComplementaryPose` (configured by :class:`ComplementaryConfig`) dead-reckons
between fixes and pulls yaw and position towards the compass and GPS by fixed fractions;
the seed report's fallback pose source. See docs/architecture.md (the complementary filter) and
docs/estimation.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from autopilot.angles import wrap_pi
from autopilot.estimator import EstimatorEvent, EstimatorHealth, GpsPeriod, declination_of
from autopilot.geodesy import LocalFrame
from autopilot.messages import (
    GpsSample,
    ImuSample,
    SensorSample,
    WheelSample,
    is_finite,
    usable_fix,
)
from autopilot.parameters import ParameterStore
from autopilot.seed_kalman import AngleBiasConfig, AngleBiasKalman
from autopilot.tracker import Pose2D


@dataclass(frozen=True, slots=True, kw_only=True)
class ComplementaryConfig:
    """Blend fractions per sample: 0 ignores the absolute sensor, 1 trusts it alone.

    ``heading_filter`` replaces the fixed compass blend with the seed report's
    two-state angle/bias Kalman filter (gyro rate in, compass heading as the
    measurement), which also learns the gyro bias.
    """

    gps_gain: float = 0.1
    compass_gain: float = 0.05
    heading_filter: AngleBiasConfig | None = None
    #: Magnetic declination added to the compass heading (rad, east positive).
    declination_rad: float = 0.0

    @classmethod
    def from_params(
        cls, store: ParameterStore, frame: LocalFrame, year: float | None = None
    ) -> ComplementaryConfig:
        """SEED_HDG_KF (and the seed filter's SEED_*) from ``store``, the declination as
        :func:`~autopilot.estimator.declination_of` gives it."""
        seed = AngleBiasConfig.from_params(store) if store["SEED_HDG_KF"] else None
        return cls(heading_filter=seed, declination_rad=declination_of(store, frame, year))


class ComplementaryPose:
    """Dead reckoning corrected by GPS and compass."""

    def __init__(self, frame: LocalFrame, config: ComplementaryConfig | None = None) -> None:
        self.frame = frame
        self.config = config or ComplementaryConfig()
        self.n_m = 0.0
        self.e_m = 0.0
        self.yaw_rad = 0.0
        self.speed_mps = 0.0
        self.position_valid = False
        self.yaw_valid = False
        self.rejected = 0
        self.last_gps: GpsSample | None = None
        self._last_imu_s: float | None = None
        self._last_wheels: WheelSample | None = None
        hf = self.config.heading_filter
        self._heading_kf = None if hf is None else AngleBiasKalman(hf, wrap=True)
        self.name = "complementary" if hf is None else "seed"
        self._yaw_at_last_wheels_rad = 0.0
        self._gps_period = GpsPeriod()

    @property
    def pose(self) -> Pose2D:
        return Pose2D(n_m=self.n_m, e_m=self.e_m, yaw_rad=self.yaw_rad, speed_mps=self.speed_mps)

    def health(self, now: float) -> EstimatorHealth:
        """No innovations to test: valid inputs are trusted, recent GPS is required."""
        since_gps = self.gps_age_s(now)
        valid = self.position_valid and self.yaw_valid
        return EstimatorHealth(
            initialized=valid,
            attitude_ok=self.yaw_valid,
            velocity_ok=valid,
            pos_rel_ok=valid,
            pos_abs_ok=valid and since_gps < self._gps_period.recent_s,
            compass_ok=self.yaw_valid,
            time_since_gps_s=since_gps,
        )

    def gps_age_s(self, now: float) -> float:
        gps = self.last_gps
        return math.inf if gps is None else now - gps.time_s

    def test_ratios(self) -> tuple[float, float, float]:
        return math.nan, math.nan, math.nan  # it tests no innovations

    def take_events(self) -> list[EstimatorEvent]:
        return []

    def note_time(self, now: float) -> None:
        return None

    def reset_pose(self, n_m: float, e_m: float, yaw_rad: float) -> None:
        if not all(math.isfinite(v) for v in (n_m, e_m, yaw_rad)):
            raise ValueError("pose must be finite")
        self.n_m, self.e_m, self.yaw_rad = n_m, e_m, wrap_pi(yaw_rad)
        self.position_valid = self.yaw_valid = True

    def handle(self, sample: SensorSample) -> None:
        if isinstance(sample, ImuSample):
            self.handle_imu(sample)
        elif isinstance(sample, WheelSample):
            self.handle_wheels(sample)
        elif isinstance(sample, GpsSample):
            self.handle_gps(sample)
        # Range samples are for obstacle avoidance, not for the pose.

    def handle_imu(self, s: ImuSample) -> None:
        if not is_finite(s):
            self.rejected += 1
            return
        mag_yaw = math.atan2(-s.mag_y_ga, s.mag_x_ga) + self.config.declination_rad
        kf = self._heading_kf
        if kf is not None:
            self._filter_heading(kf, s, mag_yaw)
            return
        if self._last_imu_s is not None and s.time_s > self._last_imu_s:
            self.yaw_rad = wrap_pi(self.yaw_rad + s.gyro_z_radps * (s.time_s - self._last_imu_s))
        self._last_imu_s = s.time_s
        if not self.yaw_valid:
            self.yaw_rad = wrap_pi(mag_yaw)
            self.yaw_valid = True
        else:
            err = wrap_pi(mag_yaw - self.yaw_rad)
            self.yaw_rad = wrap_pi(self.yaw_rad + self.config.compass_gain * err)

    def _filter_heading(self, kf: AngleBiasKalman, s: ImuSample, mag_yaw: float) -> None:
        """The seed's filter works in degrees, as the report's Arduino code does."""
        last = self._last_imu_s
        self._last_imu_s = s.time_s
        if not self.yaw_valid or last is None or s.time_s <= last:
            if not self.yaw_valid:
                kf.set_angle(math.degrees(mag_yaw))
                self.yaw_rad = wrap_pi(mag_yaw)
                self.yaw_valid = True
            return
        angle = kf.update(math.degrees(mag_yaw), math.degrees(s.gyro_z_radps), s.time_s - last)
        self.yaw_rad = wrap_pi(math.radians(angle))

    def handle_wheels(self, s: WheelSample) -> None:
        if not is_finite(s):
            self.rejected += 1
            return
        last = self._last_wheels
        yaw_before = self._yaw_at_last_wheels_rad
        self._last_wheels = s
        self._yaw_at_last_wheels_rad = self.yaw_rad
        if last is None or s.time_s <= last.time_s:
            return
        dist = 0.5 * ((s.left_m - last.left_m) + (s.right_m - last.right_m))
        self.speed_mps = dist / (s.time_s - last.time_s)
        # Along the mid-step yaw, the chord of an arc: the end yaw would skew every step.
        heading = yaw_before + 0.5 * wrap_pi(self.yaw_rad - yaw_before)
        self.n_m += dist * math.cos(heading)
        self.e_m += dist * math.sin(heading)

    def handle_gps(self, s: GpsSample) -> None:
        if not usable_fix(s):
            self.rejected += 1
            return
        self.last_gps = s
        self._gps_period.observe(s.time_s)
        n, e, _ = self.frame.to_ned(s.lat_deg, s.lon_deg, s.alt_m)
        if not self.position_valid:
            self.n_m, self.e_m = n, e
            self.position_valid = True
            return
        k = self.config.gps_gain
        self.n_m += k * (n - self.n_m)
        self.e_m += k * (e - self.e_m)
