"""Sensor models behind the board boundary: GPS, IMU (gyro, accelerometer, compass), encoders.

Theory of operation
-------------------
Each model turns the truth state into the sample the board would report, with
the errors of a :class:`SensorProfile`: ``ideal`` is the truth itself (GPS at
10 Hz with no latency); ``consumer`` is a cheap rover's kit: GPS at 5 Hz with
white noise of about 1 m plus a slow first-order Gauss–Markov drift and
about 100 ms latency; a gyro with white noise and a constant-plus-random-walk
bias; a compass with white noise and a hard-iron offset; encoders that count
whole ticks (wheel slip comes from the physics); its sonars read with about 1 cm
of white noise (the ring itself is ``sitl.sonar``). All randomness comes from the
seeded generator handed in; nothing here reads a clock.

Faults, switched at any time by a test or a scenario: a GPS outage
(:meth:`SensorSuite.set_gps_enabled`), and a GPS that walks off
(:meth:`SensorSuite.set_gps_walk`): from the next fix on, the position it reports moves
away from the truth at a set velocity, and the velocity it reports carries that
velocity too, as a spoofed or multipath-locked receiver's does. Neither draws from the
generator, so switching one changes no other sensor's noise.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, replace

import numpy as np

from autopilot.geodesy import LocalFrame
from autopilot.messages import GpsFixType, GpsSample, ImuSample, SensorSample, WheelSample
from sitl.noise import NormalStream
from sitl.physics import Truth

GRAVITY_MPS2 = 9.80665
_ZEROS_10 = [0.0] * 10
#: Horizontal and vertical magnetic field (gauss): mid-latitude magnitudes.
FIELD_H_GA = 0.20
FIELD_Z_GA = 0.45


@dataclass(frozen=True, slots=True, kw_only=True)
class SensorProfile:
    """Error figures of a sensor suite (one sigma unless stated)."""

    name: str
    gps_rate_hz: float = 10.0
    gps_latency_s: float = 0.0
    gps_noise_m: float = 0.0
    gps_drift_m: float = 0.0
    gps_drift_tau_s: float = 120.0
    gps_vel_noise_mps: float = 0.0
    imu_rate_hz: float = 50.0
    gyro_noise_radps: float = 0.0
    gyro_bias_radps: float = 0.0
    gyro_bias_walk_radps_per_rts: float = 0.0
    accel_noise_mps2: float = 0.0
    mag_noise_ga: float = 0.0
    mag_offset_ga: float = 0.0
    wheel_rate_hz: float = 50.0
    wheel_ticks_per_m: float = 0.0  # 0: no quantisation
    #: White noise of a sonar reading (m), unless the sonar configuration sets its own.
    sonar_noise_m: float = 0.0


_CONSUMER = SensorProfile(
    name="consumer",
    gps_rate_hz=5.0,
    gps_latency_s=0.1,
    gps_noise_m=0.7,
    gps_drift_m=0.5,
    gps_drift_tau_s=120.0,
    gps_vel_noise_mps=0.1,
    gyro_noise_radps=0.003,
    gyro_bias_radps=0.005,
    gyro_bias_walk_radps_per_rts=0.0002,
    accel_noise_mps2=0.05,
    mag_noise_ga=0.003,
    mag_offset_ga=0.004,
    wheel_ticks_per_m=500.0,
    sonar_noise_m=0.01,
)

PROFILES: dict[str, SensorProfile] = {
    "ideal": SensorProfile(name="ideal"),
    "consumer": _CONSUMER,
    # The same kit with white GPS noise only: the slow drift, which no other sensor
    # can observe, is left out so that what filtering gains shows by itself.
    "consumer_white": replace(_CONSUMER, name="consumer_white", gps_drift_m=0.0),
}


class SensorSuite:
    """Produces the board's sensor samples from the truth, on each sensor's own schedule."""

    def __init__(
        self, profile: SensorProfile, frame: LocalFrame, rng: np.random.Generator, alt_m: float
    ) -> None:
        self.profile = profile
        self.frame = frame
        self._noise_stream = NormalStream(rng)
        p = profile
        self._bias_walk = p.gyro_bias_walk_radps_per_rts / math.sqrt(p.imu_rate_hz)
        sigmas = (self._bias_walk, p.gyro_noise_radps, p.accel_noise_mps2, p.mag_noise_ga)
        self._imu_noisy = any(v > 0.0 for v in sigmas)
        self._alt_m = alt_m
        self._gyro_bias = float(rng.normal(0.0, p.gyro_bias_radps)) if p.gyro_bias_radps else 0.0
        angle = float(rng.uniform(0.0, 2.0 * math.pi))
        self._mag_offset = (p.mag_offset_ga * math.cos(angle), p.mag_offset_ga * math.sin(angle))
        self._drift_n = float(rng.normal(0.0, p.gps_drift_m)) if p.gps_drift_m else 0.0
        self._drift_e = float(rng.normal(0.0, p.gps_drift_m)) if p.gps_drift_m else 0.0
        self._next_gps_s = 0.0
        self._next_imu_s = 0.0
        self._next_wheel_s = 0.0
        self._last_gps_s = 0.0
        self._gps_queue: deque[GpsSample] = deque()
        self._gps_enabled = True
        self._walk_mps = (0.0, 0.0)
        self._walk_since_s: float | None = None
        #: GPS fixes sent, with the true position at delivery (for the metrics).
        self.gps_errors_m: list[float] = []
        #: Whether to keep :attr:`gps_errors_m`: a run's metrics need them, a board that
        #: runs for hours (``rover sitl``, ``rover board``) must not grow with them.
        self.record_errors = True

    def set_gps_enabled(self, enabled: bool) -> None:
        """Simulate a GPS outage (no fixes at all while disabled).

        Fixes still in the receiver's latency when the outage starts are lost too.
        """
        self._gps_enabled = enabled
        if not enabled:
            self._gps_queue.clear()

    def set_gps_walk(self, vn_mps: float, ve_mps: float) -> None:
        """Make the GPS walk off at (vn, ve) from its next fix (0, 0: back to the truth)."""
        if not (math.isfinite(vn_mps) and math.isfinite(ve_mps)):
            raise ValueError("the walk's velocity must be finite")
        self._walk_mps = (float(vn_mps), float(ve_mps))
        self._walk_since_s = None

    def samples(self, truth: Truth) -> list[SensorSample]:
        """Every sample due at ``truth.time_s``.

        The IMU's and the encoders' samples of this instant come first, then any
        GPS fix whose delivery time has come (stamped with that time, which with
        a control rate that does not divide the GPS period can be a little older).
        """
        now = truth.time_s
        out: list[SensorSample] = []
        p = self.profile
        eps = 1e-9
        if now + eps >= self._next_imu_s:
            self._next_imu_s += 1.0 / p.imu_rate_hz
            out.append(self._imu(truth))
        if now + eps >= self._next_wheel_s:
            self._next_wheel_s += 1.0 / p.wheel_rate_hz
            out.append(self._wheels(truth))
        if now + eps >= self._next_gps_s:
            self._next_gps_s += 1.0 / p.gps_rate_hz
            if self._gps_enabled:
                self._gps_queue.append(self._gps(truth))
        while self._gps_queue and self._gps_queue[0].time_s <= now + eps:
            fix = self._gps_queue.popleft()
            if self.record_errors:
                n, e, _ = self.frame.to_ned(fix.lat_deg, fix.lon_deg, fix.alt_m)
                self.gps_errors_m.append(math.hypot(n - truth.n_m, e - truth.e_m))
            out.append(fix)
        return out

    def _noise(self, sigma: float) -> float:
        return self._noise_stream.normal(sigma)

    def _gps(self, truth: Truth) -> GpsSample:
        p = self.profile
        dt = truth.time_s - self._last_gps_s
        self._last_gps_s = truth.time_s
        if p.gps_drift_m > 0.0 and dt > 0.0:
            phi = math.exp(-dt / p.gps_drift_tau_s)
            q = p.gps_drift_m * math.sqrt(1.0 - phi * phi)
            self._drift_n = phi * self._drift_n + self._noise(q)
            self._drift_e = phi * self._drift_e + self._noise(q)
        n = truth.n_m + self._drift_n + self._noise(p.gps_noise_m)
        e = truth.e_m + self._drift_e + self._noise(p.gps_noise_m)
        walk_n, walk_e = self._walk_mps
        if walk_n or walk_e:
            if self._walk_since_s is None:
                self._walk_since_s = truth.time_s
            walked_s = truth.time_s - self._walk_since_s
            n += walk_n * walked_s
            e += walk_e * walked_s
        lat, lon, alt = self.frame.to_geodetic(n, e, -self._alt_m + self.frame.origin.alt_m)
        c, s = math.cos(truth.yaw_rad), math.sin(truth.yaw_rad)
        return GpsSample(
            time_s=truth.time_s + p.gps_latency_s,
            fix_type=GpsFixType.FIX_3D,
            lat_deg=lat,
            lon_deg=lon,
            alt_m=alt,
            vel_n_mps=truth.speed_mps * c + walk_n + self._noise(p.gps_vel_noise_mps),
            vel_e_mps=truth.speed_mps * s + walk_e + self._noise(p.gps_vel_noise_mps),
            hdop=0.8 if p.gps_noise_m else 0.5,
            satellites=12,
        )

    def _imu(self, truth: Truth) -> ImuSample:
        p = self.profile
        # One draw of all ten at once: this runs at the control rate.
        d = self._noise_stream.standard(10) if self._imu_noisy else _ZEROS_10
        self._gyro_bias += self._bias_walk * d[0]
        c, s = math.cos(truth.yaw_rad), math.sin(truth.yaw_rad)
        # North-pointing field seen in body axes (forward, right, down).
        g, a, m = p.gyro_noise_radps, p.accel_noise_mps2, p.mag_noise_ga
        return ImuSample(
            time_s=truth.time_s,
            gyro_x_radps=g * d[1],
            gyro_y_radps=g * d[2],
            gyro_z_radps=truth.yaw_rate_radps + self._gyro_bias + g * d[3],
            accel_x_mps2=truth.accel_fwd_mps2 + a * d[4],
            accel_y_mps2=truth.speed_mps * truth.yaw_rate_radps + a * d[5],
            accel_z_mps2=-GRAVITY_MPS2 + a * d[6],
            mag_x_ga=FIELD_H_GA * c + self._mag_offset[0] + m * d[7],
            mag_y_ga=-FIELD_H_GA * s + self._mag_offset[1] + m * d[8],
            mag_z_ga=FIELD_Z_GA + m * d[9],
        )

    def _wheels(self, truth: Truth) -> WheelSample:
        ticks = self.profile.wheel_ticks_per_m
        left, right = truth.left_wheel_m, truth.right_wheel_m
        if ticks > 0.0:
            left = math.floor(left * ticks) / ticks
            right = math.floor(right * ticks) / ticks
        return WheelSample(time_s=truth.time_s, left_m=left, right_m=right)
