"""Sensor models behind the board boundary: GPS, IMU (gyro, accelerometer, compass), encoders.

:class:`SensorSuite` turns the truth state into the samples the board would report, with
the errors of a :class:`SensorProfile` (``ideal``, ``consumer``, ``field``), tilted on
sloping ground, and the GPS faults a test or scenario switches (outage, walk, freeze).
Randomness comes from the seeded generator handed in. See docs/architecture.md (the
simulated sensors) and docs/scenarios.md (sensor profiles).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, replace

import numpy as np

from autopilot.geodesy import LocalFrame
from autopilot.magnetic import DEFAULT_YEAR, field
from autopilot.messages import GpsFixType, GpsSample, ImuSample, SensorSample, WheelSample
from autopilot.orientation import ROTATIONS, board_rotation
from sitl.noise import NormalStream, gauss_markov
from sitl.physics import Truth

GRAVITY_MPS2 = 9.80665
_ZEROS_10 = [0.0] * 10
#: Horizontal and vertical magnetic field (gauss): mid-latitude magnitudes.
FIELD_H_GA = 0.20
FIELD_Z_GA = 0.45
#: No soft iron: the identity, row by row.
IDENTITY_3X3 = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
#: Gauss per nanotesla (the World Magnetic Model's unit).


@dataclass(frozen=True, slots=True, kw_only=True)
class SensorProfile:
    """Error figures of a sensor suite (one sigma unless stated).

    The fields not obvious from their names:

    Attributes
    ----------
    gps_velocity : bool
        Whether the receiver reports a velocity; False: ``velocity_valid`` False and
        zero velocity fields (an NMEA GGA-only set-up, a 2.5 Hz SBAS puck).
    gps_reports_accuracy : bool
        Whether the receiver reports its horizontal accuracy (``h_acc_m``, as u-blox's
        hAcc): honestly, the one-sigma of its white noise and drift together; False:
        0, none reported (NMEA).
    board_orientation : int
        How the board is mounted, as an ``AHRS_ORIENTATION`` option (ArduPilot's
        rotations): its IMU and compass report in the board's own axes.
    gps_antenna_m : tuple of 2 float
        Where the GPS antenna sits in the body frame (forward, right; m), as ArduPilot's
        SIM_GPS1_POS_X/Y: its fixes are the antenna's position, and its velocity the
        antenna's, which swings as the vehicle turns.
    accel_bias_mps2 : tuple of 3 float
        A constant body-frame accelerometer offset (a sensor mounted a degree off level
        reads g·sin(1°) ≈ 0.17 m/s² forward).
    mag_offset_ga : float
        Magnitude of a hard-iron offset in a direction drawn from the generator.
    mag_hard_iron_ga : tuple of 3 float
        A constant body-frame hard-iron offset (gauss), added to the above.
    mag_soft_iron : tuple of 9 float
        Soft-iron matrix S, row-major: the compass reads S·b for the true body field b.
    mag_declination_deg : float
        Declination D: the horizontal field points D east of true north.
    mag_declination_from_location : bool
        Take D, and the field's strength, from the World Magnetic Model at the frame's
        origin on ``mag_model_year`` instead (``mag_declination_deg`` is then ignored).
    mag_model_year : float
        Decimal year at which the model is evaluated (a fixed date: no clock is read).
    """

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
    gps_velocity: bool = True
    gps_reports_accuracy: bool = False
    gps_antenna_m: tuple[float, float] = (0.0, 0.0)
    board_orientation: int = 0
    accel_bias_mps2: tuple[float, float, float] = (0.0, 0.0, 0.0)
    mag_hard_iron_ga: tuple[float, float, float] = (0.0, 0.0, 0.0)
    mag_soft_iron: tuple[float, ...] = IDENTITY_3X3
    mag_declination_deg: float = 0.0
    mag_declination_from_location: bool = True
    mag_model_year: float = DEFAULT_YEAR

    def __post_init__(self) -> None:
        for name in ("gps_antenna_m", "accel_bias_mps2", "mag_hard_iron_ga", "mag_soft_iron"):
            value = getattr(self, name)
            size = {"mag_soft_iron": 9, "gps_antenna_m": 2}.get(name, 3)
            if len(value) != size or not all(math.isfinite(v) for v in value):
                raise ValueError(f"{name} must be {size} finite numbers, got {value!r}")
        for name in ("gps_rate_hz", "imu_rate_hz", "wheel_rate_hz"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be positive, got {value!r}")
        if self.board_orientation not in ROTATIONS:
            raise ValueError(
                f"board_orientation must be one of {sorted(ROTATIONS)}, got "
                f"{self.board_orientation!r}"
            )
        if not math.isfinite(self.mag_declination_deg):
            raise ValueError(f"mag_declination_deg must be finite, got {self.mag_declination_deg}")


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
    gps_reports_accuracy=True,
)

# The consumer kit with errors as large as real recordings show: GPS fixes about 1.4 m
# off at random and 1.4 m slowly (horizontal RMS of each), later; an accelerometer
# mounted 1.2° nose down; a gyro bias of 0.5 °/s; a compass that reads the real field
# of its location with iron worth about ±17° of heading-dependent error.
_FIELD = replace(
    _CONSUMER,
    name="field",
    gps_noise_m=1.0,
    gps_drift_m=1.0,
    gps_drift_tau_s=200.0,
    gps_latency_s=0.15,
    gps_vel_noise_mps=0.15,
    gyro_noise_radps=0.005,
    gyro_bias_radps=math.radians(0.5),
    gyro_bias_walk_radps_per_rts=0.0003,
    accel_noise_mps2=0.1,
    accel_bias_mps2=(0.2, -0.05, 0.1),
    mag_noise_ga=0.004,
    mag_hard_iron_ga=(0.035, -0.02, 0.05),
    mag_soft_iron=(1.08, 0.06, 0.0, 0.06, 0.92, 0.0, 0.0, 0.0, 1.0),
    mag_declination_from_location=True,
)

PROFILES: dict[str, SensorProfile] = {
    "ideal": SensorProfile(name="ideal"),
    "consumer": _CONSUMER,
    # The same kit with white GPS noise only: the slow drift, which no other sensor
    # can observe, is left out so that what filtering gains shows by itself.
    "consumer_white": replace(_CONSUMER, name="consumer_white", gps_drift_m=0.0),
    "field": _FIELD,
}


def magnetic_field(
    lat_deg: float, lon_deg: float, alt_m: float, decimal_year: float
) -> tuple[float, float, float]:
    """The World Magnetic Model at a place and date (:func:`autopilot.magnetic.field`).

    Returns
    -------
    declination_deg : float
        D, degrees east of true north.
    horizontal_ga, down_ga : float
        The field's horizontal and downward strength in gauss.
    """
    declination, horizontal, down = field(lat_deg, lon_deg, decimal_year, alt_m)
    return math.degrees(declination), horizontal, down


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
        self._h_acc_m = math.hypot(p.gps_noise_m, p.gps_drift_m) if p.gps_reports_accuracy else 0.0
        self._drift_e = float(rng.normal(0.0, p.gps_drift_m)) if p.gps_drift_m else 0.0
        if p.mag_declination_from_location:
            o = frame.origin
            declination_deg, self._field_h_ga, self._field_z_ga = magnetic_field(
                o.lat_deg, o.lon_deg, o.alt_m, p.mag_model_year
            )
        else:
            declination_deg, self._field_h_ga, self._field_z_ga = (
                p.mag_declination_deg,
                FIELD_H_GA,
                FIELD_Z_GA,
            )
        #: The declination the compass sees (rad, east of true north).
        self.declination_rad = math.radians(declination_deg)
        # Level, undistorted, unbiased: the original sample, computed the original way
        # (the field turned by the declination).
        self._plain = (
            p.mag_soft_iron == IDENTITY_3X3
            and not any(p.mag_hard_iron_ga)
            and not any(p.accel_bias_mps2)
        )
        #: The board's mounting: the body's samples turned into its axes (None: level,
        #: X forward).
        self._board = board_rotation(p.board_orientation)
        self._next_gps_s = 0.0
        self._next_imu_s = 0.0
        self._next_wheel_s = 0.0
        # What every sample needs from the (frozen) profile, looked up once.
        self._imu_period_s = 1.0 / p.imu_rate_hz
        self._wheel_period_s = 1.0 / p.wheel_rate_hz
        self._gps_period_s = 1.0 / p.gps_rate_hz
        self._ticks_per_m = p.wheel_ticks_per_m
        self._last_gps_s = 0.0
        self._gps_queue: deque[GpsSample] = deque()
        self._gps_enabled = True
        self._walk_mps = (0.0, 0.0)
        self._walk_since_s: float | None = None
        self._gps_frozen = False
        self._last_fix: GpsSample | None = None
        self._frozen_fix: GpsSample | None = None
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

    def set_gps_frozen(self, frozen: bool) -> None:
        """Freeze the GPS (True): every fix due repeats the last solution it made before,
        with a 3D fix, while the vehicle drives on; False: back to real fixes.

        Frozen fixes keep the receiver's rate and latency. Fixes already made before the
        switch are delivered as they were.
        """
        self._gps_frozen = bool(frozen)
        self._frozen_fix = None

    def samples(self, truth: Truth) -> list[SensorSample]:
        """Every sample due at ``truth.time_s``.

        The IMU's and the encoders' samples of this instant come first, then any
        GPS fix whose delivery time has come (stamped with that time, which with
        a control rate that does not divide the GPS period can be a little older).
        """
        now = truth.time_s
        out: list[SensorSample] = []
        due = now + 1e-9
        if due >= self._next_imu_s:
            self._next_imu_s += self._imu_period_s
            imu = self._imu(truth)
            board = self._board
            out.append(imu if board is None else board.imu(imu, inverse=True))
        if due >= self._next_wheel_s:
            self._next_wheel_s += self._wheel_period_s
            out.append(self._wheels(truth))
        if due >= self._next_gps_s:
            self._next_gps_s += self._gps_period_s
            if self._gps_enabled:
                fix = self._gps(truth)
                if self._gps_frozen:
                    if self._frozen_fix is None:
                        self._frozen_fix = self._last_fix or fix
                    fix = replace(self._frozen_fix, time_s=fix.time_s)
                else:
                    self._last_fix = fix
                self._gps_queue.append(fix)
        while self._gps_queue and self._gps_queue[0].time_s <= due:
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
            phi, q = gauss_markov(dt, p.gps_drift_m, p.gps_drift_tau_s)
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
        down = -self._alt_m + self.frame.origin.alt_m
        if truth.d_m:
            down += truth.d_m
        c, s = math.cos(truth.yaw_rad), math.sin(truth.yaw_rad)
        x, y = p.gps_antenna_m
        # The antenna's offset turned to the heading, and the offset's swing (ω × r).
        off_n, off_e = x * c - y * s, x * s + y * c
        swing_n, swing_e = -truth.yaw_rate_radps * off_e, truth.yaw_rate_radps * off_n
        lat, lon, alt = self.frame.to_geodetic(n + off_n, e + off_e, down)
        if p.gps_velocity:
            vel_n = truth.speed_mps * c + swing_n + walk_n + self._noise(p.gps_vel_noise_mps)
            vel_e = truth.speed_mps * s + swing_e + walk_e + self._noise(p.gps_vel_noise_mps)
        else:
            vel_n = vel_e = 0.0
        return GpsSample(
            time_s=truth.time_s + p.gps_latency_s,
            fix_type=GpsFixType.FIX_3D,
            lat_deg=lat,
            lon_deg=lon,
            alt_m=alt,
            vel_n_mps=vel_n,
            vel_e_mps=vel_e,
            hdop=0.8 if p.gps_noise_m else 0.5,
            satellites=12,
            velocity_valid=p.gps_velocity,
            h_acc_m=self._h_acc_m,
        )

    def _imu(self, truth: Truth) -> ImuSample:
        p = self.profile
        # One draw of all ten at once: this runs at the control rate.
        d = self._noise_stream.standard(10) if self._imu_noisy else _ZEROS_10
        d0, d1, d2, d3, d4, d5, d6, d7, d8, d9 = d
        gyro_bias = self._gyro_bias + self._bias_walk * d0
        self._gyro_bias = gyro_bias
        if (
            not self._plain
            or truth.pitch_rad
            or truth.roll_rad
            or truth.pitch_rate_radps
            or truth.roll_rate_radps
        ):
            return self._tilted_imu(truth, d)
        heading = truth.yaw_rad - self.declination_rad
        c, s = math.cos(heading), math.sin(heading)
        h, z = self._field_h_ga, self._field_z_ga
        # Magnetic-north-pointing field seen in body axes (forward, right, down).
        g, a, m = p.gyro_noise_radps, p.accel_noise_mps2, p.mag_noise_ga
        yaw_rate = truth.yaw_rate_radps
        offset_x, offset_y = self._mag_offset
        return ImuSample(
            time_s=truth.time_s,
            gyro_x_radps=g * d1,
            gyro_y_radps=g * d2,
            gyro_z_radps=yaw_rate + gyro_bias + g * d3,
            accel_x_mps2=truth.accel_fwd_mps2 + a * d4,
            accel_y_mps2=truth.speed_mps * yaw_rate + a * d5,
            accel_z_mps2=-GRAVITY_MPS2 + a * d6,
            mag_x_ga=h * c + offset_x + m * d7,
            mag_y_ga=-h * s + offset_y + m * d8,
            mag_z_ga=z + m * d9,
        )

    def _tilted_imu(self, truth: Truth, d: list[float]) -> ImuSample:
        """The IMU on sloping ground, with declination, iron and accelerometer offsets.

        ``d`` holds this sample's ten standard normal draws, used as in :meth:`_imu`.
        """
        p = self.profile
        g, a, m = p.gyro_noise_radps, p.accel_noise_mps2, p.mag_noise_ga
        cp, sp = math.cos(truth.pitch_rad), math.sin(truth.pitch_rad)
        cr, sr = math.cos(truth.roll_rad), math.sin(truth.roll_rad)
        yaw_rate = truth.yaw_rate_radps
        # Body rates from the Z-Y-X Euler rates.
        rate_x = truth.roll_rate_radps - yaw_rate * sp
        rate_y = truth.pitch_rate_radps * cr + yaw_rate * sr * cp
        rate_z = -truth.pitch_rate_radps * sr + yaw_rate * cr * cp
        bias_x, bias_y, bias_z = p.accel_bias_mps2
        # The earth's field in the heading frame (forward and right, level; down), then
        # through pitch and roll into the body, then the soft and hard iron.
        heading = truth.yaw_rad - self.declination_rad
        hx = self._field_h_ga * math.cos(heading)
        hy = -self._field_h_ga * math.sin(heading)
        hz = self._field_z_ga
        x1, z1 = cp * hx - sp * hz, sp * hx + cp * hz
        bx, by, bz = x1, cr * hy + sr * z1, -sr * hy + cr * z1
        s = p.mag_soft_iron
        iron_x, iron_y, iron_z = p.mag_hard_iron_ga
        return ImuSample(
            time_s=truth.time_s,
            gyro_x_radps=rate_x + g * d[1],
            gyro_y_radps=rate_y + g * d[2],
            gyro_z_radps=rate_z + self._gyro_bias + g * d[3],
            accel_x_mps2=truth.accel_fwd_mps2 + GRAVITY_MPS2 * sp + bias_x + a * d[4],
            accel_y_mps2=truth.speed_mps * yaw_rate - GRAVITY_MPS2 * sr * cp + bias_y + a * d[5],
            accel_z_mps2=-GRAVITY_MPS2 * cr * cp + bias_z + a * d[6],
            mag_x_ga=s[0] * bx + s[1] * by + s[2] * bz + iron_x + self._mag_offset[0] + m * d[7],
            mag_y_ga=s[3] * bx + s[4] * by + s[5] * bz + iron_y + self._mag_offset[1] + m * d[8],
            mag_z_ga=s[6] * bx + s[7] * by + s[8] * bz + iron_z + m * d[9],
        )

    def _wheels(self, truth: Truth) -> WheelSample:
        ticks = self._ticks_per_m
        left, right = truth.left_wheel_m, truth.right_wheel_m
        if ticks > 0.0:
            left = math.floor(left * ticks) / ticks
            right = math.floor(right * ticks) / ticks
        return WheelSample(time_s=truth.time_s, left_m=left, right_m=right)
