"""Extended Kalman filter for a ground rover: GPS, gyro, compass and wheel odometry.

Theory of operation
-------------------
State x = [n, e, ψ, v, b, s]: position north and east (m), yaw from north
clockwise (rad), forward speed (m/s), gyro bias (rad/s) and the wheel
odometry's scale error (the wheels turn (1 + s) times as far as the ground
moves). P is its covariance.

Predict the state at every IMU sample (the control rate), with the gyro and the
forward accelerometer as inputs (ω = gyro − b, v̇ = accel_x)::

    ψ' = ψ + ω·dt,  n' = n + v·cos(ψ + ω·dt/2)·dt,  e' = e + v·sin(ψ + ω·dt/2)·dt,
    v' = v + a·dt,  b' = b,  s' = s

and the covariance every ``COV_INTERVAL_S`` (and before every update) over
the accumulated time, with F its Jacobian and Q from the gyro noise, the acceleration noise (which
also absorbs wheel slip and terrain), the bias and scale random walks and a
small position random walk. Updates, each a filterpy Joseph-form update:

- GPS position and velocity. The receiver's solution is ``GPS_DELAY_MS``
  old when it arrives, so its innovation is taken against the state of that
  moment, kept in a short history, and the correction applied to the present.
  Velocity gives speed and, when moving, heading.
- Compass heading ψ_m = atan2(−m_y, m_x), with the residual wrapped into
  [-π, π). A compass whose reading stays bit-for-bit the same while the gyro
  says the vehicle turned is stuck and is no longer fused.
- Wheel speed v·(1 + s), the encoders' distance over the fusion interval.

Measurements are fused in epochs: each GPS fix (5 Hz), or every ``EPOCH_S``
when none comes, stacks the fresh GPS position and velocity, the compass
heading and the wheel speed into one filterpy update, which costs one call
where four separate ones would cost four and adds no error (their noises are
independent). Each kind is gated on its own, as in ArduPilot's EKF3: its
test ratio Σ innovation² / (gate² · Σ S) must be below 1, and a rejected
kind is left out of the update.
A GPS glitch (a jump) is rejected and announced; GPS rejected for longer
than ``GLITCH_RESET_S`` is a real offset: the position is reset to GPS and
that is announced too.

What the vehicle steers on is the output pose: the state plus an offset that
absorbs every position correction and decays with time constant
``EK3_TAU_OUTPUT``, so that a correction (a GPS fix after dead reckoning, a
reset) moves the output smoothly instead of making the tracker lurch.

Bad samples (a NaN or infinity in any field, a GPS without a 3D fix, a
GPS timestamp far ahead of the IMU's clock) are counted in ``rejected`` and
never reach the state. A saturated gyro is used clamped to its range with its
noise inflated; an acceleration beyond the accelerometer's range is dropped.
When every speed measurement has been rejected for ``SPEED_RESET_S`` the
speed itself is wrong and is reset to the measured one. A step whose result
is not finite is undone. The filter never returns NaN.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import predict as kf_predict
from filterpy.kalman import update as kf_update
from numpy.typing import NDArray

from autopilot.angles import wrap_pi
from autopilot.estimator import EstimatorEvent, EstimatorHealth
from autopilot.geodesy import LocalFrame
from autopilot.messages import (
    GpsSample,
    ImuSample,
    SensorSample,
    WheelSample,
    is_finite,
    usable_fix,
)
from autopilot.tracker import Pose2D

N, E, YAW, V, BIAS, SCALE = range(6)
#: Interval of the covariance prediction (the state is predicted at every IMU sample).
COV_INTERVAL_S = 0.1
#: Longest gap between fusion epochs when no GPS fix arrives to start one.
EPOCH_S = 0.2
GLITCH_RESET_S = 3.0
#: How long a GPS fix may be late before it no longer counts as "recent".
GPS_RECENT_S = 1.0
#: Gyro readings beyond this are saturated (a MEMS gyro's ±2000 °/s range).
GYRO_RANGE_RADPS = math.radians(2000.0)
#: Forward acceleration beyond this (a MEMS accelerometer's ±16 g) is not a reading.
ACCEL_RANGE_MPS2 = 16.0 * 9.80665
#: A GPS fix stamped further ahead of the IMU's clock than this is a clock fault
#: (accepted, it would hold off every GPS-age check until the clock caught up).
MAX_FUTURE_S = 10.0
#: Speed measurements rejected for this long mean the speed state is wrong: reset it.
SPEED_RESET_S = 1.0
HISTORY_S = 1.0
STUCK_COMPASS_TURN_RAD = math.radians(10.0)

Vector = NDArray[np.float64]
Matrix = NDArray[np.float64]


@dataclass(frozen=True, slots=True, kw_only=True)
class EkfConfig:
    """Noise figures and gates (one sigma; filled from the EK3_ parameters).

    Attributes
    ----------
    gps_pos_noise_m, gps_vel_noise_mps : float
        GPS position and velocity measurement noise.
    yaw_noise_rad : float
        Compass heading measurement noise.
    wheel_speed_noise_mps : float
        Wheel speed measurement noise.
    gyro_noise_radps, accel_noise_mps2 : float
        Process noise of the inputs.
    gyro_bias_walk_radps2, scale_walk_per_s : float
        Random walk rates of the bias and the odometry scale.
    pos_walk_mps : float
        Position random walk (unmodelled sideways slip).
    pos_gate, vel_gate, yaw_gate : float
        Innovation gates in standard deviations.
    gps_delay_s : float
        Age of a GPS solution when it arrives.
    tau_output_s : float
        Time constant of the output smoothing (0: none).
    use_compass : bool
        Fuse the compass; otherwise the heading is aligned from GPS course.
    """

    gps_pos_noise_m: float = 0.7
    gps_vel_noise_mps: float = 0.3
    yaw_noise_rad: float = 0.05
    wheel_speed_noise_mps: float = 0.1
    gyro_noise_radps: float = 0.01
    accel_noise_mps2: float = 0.5
    gyro_bias_walk_radps2: float = 0.0005
    scale_walk_per_s: float = 0.0005
    pos_walk_mps: float = 0.02
    pos_gate: float = 5.0
    vel_gate: float = 5.0
    yaw_gate: float = 3.0
    gps_delay_s: float = 0.1
    tau_output_s: float = 1.0
    use_compass: bool = True

    def __post_init__(self) -> None:
        for name in self.__dataclass_fields__:
            value = getattr(self, name)
            if isinstance(value, bool):
                continue
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be a non-negative number, got {value}")
        for name in ("gps_pos_noise_m", "gps_vel_noise_mps", "yaw_noise_rad", "pos_gate"):
            if getattr(self, name) <= 0.0:
                raise ValueError(f"{name} must be positive")


#: A past state: time (s), n (m), e (m), yaw (rad), speed (m/s).
_Past = tuple[float, float, float, float, float]


class Ekf:
    """The rover EKF; feed it samples with :meth:`handle`, read :attr:`pose`."""

    name = "ekf"

    def __init__(self, frame: LocalFrame, config: EkfConfig | None = None) -> None:
        self.frame = frame
        self.config = config or EkfConfig()
        self.x: Vector = np.zeros(6)
        self.P: Matrix = np.diag([4.0, 4.0, 0.04, 0.25, 1e-4, 2.5e-3])
        self._F: Matrix = np.eye(6)
        self._Q: Matrix = np.zeros((6, 6))
        self._q_key: tuple[float, bool] | None = None
        self._cov_dt = 0.0
        self._cov_saturated = False
        self.initialized = False
        self.yaw_valid = False
        self.position_valid = False
        self.rejected = 0
        self.last_gps: GpsSample | None = None
        self._events: list[EstimatorEvent] = []
        self._history: deque[_Past] = deque()
        self._last_imu_s: float | None = None
        self._now_s = 0.0
        self._mag_yaw: float | None = None
        self._last_mag: tuple[float, float] | None = None
        self._stuck_turn_rad = 0.0
        self.compass_stuck = False
        self._next_epoch_s = 0.0
        self._wheel_ref: WheelSample | None = None
        self._wheel_last: WheelSample | None = None
        self._offset_n = 0.0
        self._offset_e = 0.0
        self._last_gps_fused_s = -math.inf
        self._glitch_since_s: float | None = None
        self._gps_lost_announced = False
        self.pos_test_ratio = 0.0
        self.vel_test_ratio = 0.0
        self.yaw_test_ratio = 0.0
        self.gyro_saturated = 0
        self.accel_saturated = 0
        self.updates = 0
        self._mag_fresh = False
        self._speed_rejected_since_s: float | None = None
        self._pose: Pose2D | None = None  # the output pose, built when first asked for

    # -- the estimator interface ------------------------------------------------

    @property
    def pose(self) -> Pose2D:
        """The output pose: the state plus the decaying correction offset."""
        pose = self._pose
        if pose is None:
            n, e, yaw, v = self.x[:4].tolist()
            pose = Pose2D(n_m=n + self._offset_n, e_m=e + self._offset_e, yaw_rad=yaw, speed_mps=v)
            self._pose = pose
        return pose

    def gps_age_s(self, now: float) -> float:
        """Time since a GPS position was last fused (inf before the first)."""
        return now - self._last_gps_fused_s

    def test_ratios(self) -> tuple[float, float, float]:
        return self.pos_test_ratio, self.vel_test_ratio, self.yaw_test_ratio

    def take_events(self) -> list[EstimatorEvent]:
        events, self._events = self._events, []
        return events

    def health(self, now: float) -> EstimatorHealth:
        since_gps = self.gps_age_s(now)
        return EstimatorHealth(
            initialized=self.initialized,
            attitude_ok=self.yaw_valid and self.yaw_test_ratio < 1.0,
            velocity_ok=self.initialized and since_gps < 5.0 * GPS_RECENT_S,
            pos_rel_ok=self.initialized,
            pos_abs_ok=self.initialized and since_gps <= GPS_RECENT_S,
            gps_glitch=self._glitch_since_s is not None,
            compass_ok=self.config.use_compass and not self.compass_stuck,
            pos_test_ratio=self.pos_test_ratio,
            vel_test_ratio=self.vel_test_ratio,
            yaw_test_ratio=self.yaw_test_ratio,
            pos_var_m2=float(self.P[N, N] + self.P[E, E]),
            yaw_var_rad2=float(self.P[YAW, YAW]),
            time_since_gps_s=since_gps,
        )

    def reset_pose(self, n_m: float, e_m: float, yaw_rad: float) -> None:
        """Put the estimate at a known pose (a surveyed start), speed and history cleared."""
        if not all(math.isfinite(v) for v in (n_m, e_m, yaw_rad)):
            raise ValueError("pose must be finite")
        self.x[N], self.x[E], self.x[YAW], self.x[V] = n_m, e_m, wrap_pi(yaw_rad), 0.0
        self._offset_n = self._offset_e = 0.0
        self._history.clear()
        self._pose = None
        self.initialized = self.yaw_valid = self.position_valid = True

    def handle(self, sample: SensorSample) -> None:
        if isinstance(sample, ImuSample):
            self.handle_imu(sample)
        elif isinstance(sample, WheelSample):
            self.handle_wheels(sample)
        elif isinstance(sample, GpsSample):
            self.handle_gps(sample)
        # Range samples are for obstacle avoidance, not for the pose.

    # -- prediction -------------------------------------------------------------

    def handle_imu(self, s: ImuSample) -> None:
        # Every field, used or not: a sample with a broken field is not trusted at all.
        if not is_finite(s):
            self.rejected += 1
            return
        accel = s.accel_x_mps2
        if abs(accel) > ACCEL_RANGE_MPS2:
            # Beyond any MEMS accelerometer's range: no information, only noise.
            self.accel_saturated += 1
            self.rejected += 1
            accel = 0.0
        gyro = s.gyro_z_radps
        saturated = abs(gyro) >= GYRO_RANGE_RADPS
        if saturated:
            self.gyro_saturated += 1
            self.rejected += 1
            gyro = math.copysign(GYRO_RANGE_RADPS, gyro)
        last = self._last_imu_s
        self._last_imu_s = s.time_s
        self._now_s = max(self._now_s, s.time_s)
        if s.mag_x_ga != 0.0 or s.mag_y_ga != 0.0:
            self._observe_compass(s, gyro - float(self.x[BIAS]), last)
        if not self.initialized:
            # The heading may come after the first fix: start from that fix if it is fresh.
            fix = self.last_gps
            if fix is not None and self._mag_yaw is not None and s.time_s - fix.time_s < 1.0:
                n, e, _ = self.frame.to_ned(fix.lat_deg, fix.lon_deg, fix.alt_m)
                self._initialise(fix, n, e)
            return
        if last is not None and 0.0 < s.time_s - last <= 0.5:
            self._predict(s.time_s - last, gyro, accel, saturated)
        # Without GPS, compass and wheels are still fused at the epoch rate.
        if s.time_s + 1e-9 >= self._next_epoch_s:
            self._fuse_epoch(s.time_s, None)

    def _predict(self, dt: float, gyro: float, accel: float, saturated: bool) -> None:
        """State prediction for one IMU step; the covariance follows every COV_INTERVAL_S."""
        cfg = self.config
        n, e, yaw, v, bias, _ = self.x.tolist()
        w = gyro - bias
        heading = yaw + 0.5 * w * dt
        c, sn = math.cos(heading), math.sin(heading)
        new_n = n + v * c * dt
        new_e = e + v * sn * dt
        new_yaw = wrap_pi(yaw + w * dt)
        new_v = v + accel * dt
        if not math.isfinite(new_n + new_e + new_yaw + new_v):
            self.rejected += 1
            return
        x = self.x
        x[N], x[E], x[YAW], x[V] = new_n, new_e, new_yaw, new_v
        self._pose = None
        self._cov_dt += dt
        self._cov_saturated = self._cov_saturated or saturated
        if self._cov_dt >= COV_INTERVAL_S:
            self._predict_covariance()
        if cfg.tau_output_s > 0.0:
            decay = math.exp(-dt / cfg.tau_output_s)
            self._offset_n *= decay
            self._offset_e *= decay
        else:
            self._offset_n = self._offset_e = 0.0
        history = self._history
        history.append((self._now_s, new_n, new_e, new_yaw, new_v))
        while history[0][0] < self._now_s - HISTORY_S:
            history.popleft()

    def _predict_covariance(self) -> None:
        """P = F P Fᵀ + Q over the time accumulated since the last covariance step.

        F is taken at the current state for the whole interval (as ArduPilot's
        EKF does with its accumulated IMU deltas); at 0.1 s and rover speeds the
        difference from stepping it every sample is far below the noise.
        """
        dt = self._cov_dt
        if dt <= 0.0:
            return
        _, _, yaw, v, _, _ = self.x.tolist()
        c, sn = math.cos(yaw), math.sin(yaw)
        F = self._F
        F[N, YAW] = -v * sn * dt
        F[N, V] = c * dt
        F[N, BIAS] = 0.5 * v * sn * dt * dt
        F[E, YAW] = v * c * dt
        F[E, V] = sn * dt
        F[E, BIAS] = -0.5 * v * c * dt * dt
        F[YAW, BIAS] = -dt
        Q = self._process_noise(round(dt, 6), self._cov_saturated)
        _, self.P = kf_predict(self.x, self.P, F, Q)
        self._cov_dt = 0.0
        self._cov_saturated = False

    def _process_noise(self, dt: float, saturated: bool) -> Matrix:
        """Q for a step of ``dt`` (cached: the control rate makes dt nearly constant)."""
        key = (dt, saturated)
        if key == self._q_key:
            return self._Q
        cfg = self.config
        Q = np.zeros((6, 6))
        gyro_var = cfg.gyro_noise_radps**2 * (1e4 if saturated else 1.0)
        Q[N, N] = Q[E, E] = cfg.pos_walk_mps**2 * dt
        Q[YAW, YAW] = gyro_var * dt * dt
        Q[V, V] = cfg.accel_noise_mps2**2 * dt * dt
        Q[BIAS, BIAS] = cfg.gyro_bias_walk_radps2**2 * dt
        Q[SCALE, SCALE] = cfg.scale_walk_per_s**2 * dt
        self._Q, self._q_key = Q, key
        return Q

    # -- measurement updates -----------------------------------------------------

    def _fuse_epoch(self, now: float, gps: tuple[GpsSample, float, float] | None) -> None:
        """Fuse every fresh measurement in one gated update (see the module docstring)."""
        # While fixes come, they start the epochs; the timer only covers their absence.
        self._next_epoch_s = now + (1.5 * EPOCH_S if gps is not None else EPOCH_S)
        self._predict_covariance()
        cfg = self.config
        _, _, yaw0, v0, _, scale0 = self.x.tolist()
        rows: list[tuple[str, list[tuple[int, float]], float, float]] = []
        past: _Past | None = None
        if gps is not None:
            fix, gps_n, gps_e = gps
            past = self._state_at(fix.time_s - cfg.gps_delay_s)
            _, past_n, past_e, past_yaw, past_v = past
            pos_var = cfg.gps_pos_noise_m**2
            rows.append(("pos", [(N, 1.0)], gps_n - past_n, pos_var))
            rows.append(("pos", [(E, 1.0)], gps_e - past_e, pos_var))
            c, sn = math.cos(past_yaw), math.sin(past_yaw)
            vel_var = cfg.gps_vel_noise_mps**2
            rows.append(("vel", [(YAW, -past_v * sn), (V, c)], fix.vel_n_mps - past_v * c, vel_var))
            rows.append(("vel", [(YAW, past_v * c), (V, sn)], fix.vel_e_mps - past_v * sn, vel_var))
        mag_yaw = self._mag_yaw
        if cfg.use_compass and not self.compass_stuck and self._mag_fresh and mag_yaw is not None:
            # Each reading once: fusing it twice would claim twice its information.
            self._mag_fresh = False
            rows.append(("yaw", [(YAW, 1.0)], wrap_pi(mag_yaw - yaw0), cfg.yaw_noise_rad**2))
        wheel = self._wheel_speed()
        if wheel is not None:
            rows.append(
                (
                    "wheel",
                    [(V, 1.0 + scale0), (SCALE, v0)],
                    wheel - v0 * (1.0 + scale0),
                    cfg.wheel_speed_noise_mps**2,
                )
            )
        if not rows:
            return
        m = len(rows)
        H = np.zeros((m, 6))
        y = np.empty(m)
        R = np.zeros((m, m))
        for i, (_, entries, innovation, variance) in enumerate(rows):
            for j, value in entries:
                H[i, j] = value
            y[i] = innovation
            R[i, i] = variance
        S_diag = ((H @ self.P) * H).sum(axis=1) + R.diagonal()
        gates = {
            "pos": cfg.pos_gate,
            "vel": cfg.vel_gate,
            "yaw": cfg.yaw_gate,
            "wheel": cfg.vel_gate,
        }
        keep: list[int] = []
        ratios: dict[str, float] = {}
        y_list, s_list = y.tolist(), S_diag.tolist()
        for kind, gate in gates.items():
            idx = [i for i, row in enumerate(rows) if row[0] == kind]
            if not idx:
                continue
            # Products, not powers, and no division by zero: a huge innovation or a
            # degenerate covariance gives inf or NaN (refused below), never an error.
            spread = gate * gate * sum(s_list[i] for i in idx)
            squares = sum(y_list[i] * y_list[i] for i in idx)
            ratio = squares / spread if spread != 0.0 else math.inf
            if not math.isfinite(ratio):
                self.rejected += 1
                continue
            ratios[kind] = ratio
            if ratio < 1.0:
                keep.extend(idx)
        if len(keep) == m:
            self._apply(y, H, R)
        elif keep:
            self._apply(y[keep], H[keep], R[np.ix_(keep, keep)])
        self._check_speed(now, ratios, gps[0] if gps is not None else None, wheel)
        if "pos" in ratios:
            self.pos_test_ratio = ratios["pos"]
        if "vel" in ratios:
            self.vel_test_ratio = ratios["vel"]
        if "yaw" in ratios:
            self.yaw_test_ratio = ratios["yaw"]
        if gps is not None and past is not None:
            if ratios.get("pos", 1.0) < 1.0:
                self._gps_accepted(gps[0].time_s)
            else:
                self._gps_rejected(gps[0].time_s, gps[1] - past[1], gps[2] - past[2])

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
        if fix is not None:
            speed = math.hypot(fix.vel_n_mps, fix.vel_e_mps)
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

    def _apply(self, y: Vector, H: Matrix, R: Matrix) -> None:
        """One filterpy (Joseph form) update with residual y; every position correction
        goes to the output offset so the output moves smoothly."""
        z = y + H @ self.x
        try:
            new_x, new_P = kf_update(self.x, self.P, z, R, H)
        except np.linalg.LinAlgError:
            self.rejected += 1
            return
        # A NaN anywhere in P reaches its sum; x is checked element by element.
        if not (all(map(math.isfinite, new_x.tolist())) and math.isfinite(float(new_P.sum()))):
            self.rejected += 1
            return
        new_x[YAW] = wrap_pi(float(new_x[YAW]))
        self._offset_n -= float(new_x[N] - self.x[N])
        self._offset_e -= float(new_x[E] - self.x[E])
        self.x, self.P = new_x, new_P
        self._pose = None
        self.updates += 1

    def _observe_compass(self, s: ImuSample, gyro: float, last: float | None) -> None:
        reading = (s.mag_x_ga, s.mag_y_ga)
        if reading == self._last_mag and last is not None:
            self._stuck_turn_rad += abs(gyro) * max(0.0, s.time_s - last)
            if self._stuck_turn_rad > STUCK_COMPASS_TURN_RAD and not self.compass_stuck:
                self.compass_stuck = True
                self._say("EKF: compass stuck, no longer used", warning=True)
        else:
            self._stuck_turn_rad = 0.0
            if self.compass_stuck:
                self.compass_stuck = False
                self._say("EKF: compass reading again")
        self._last_mag = reading
        self._mag_yaw = math.atan2(-s.mag_y_ga, s.mag_x_ga)
        self._mag_fresh = True

    def handle_wheels(self, s: WheelSample) -> None:
        if not is_finite(s):
            self.rejected += 1
            return
        if self._wheel_ref is None or s.time_s < self._wheel_ref.time_s:
            self._wheel_ref = s
        self._wheel_last = s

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
        self.last_gps = s
        n, e, _ = self.frame.to_ned(s.lat_deg, s.lon_deg, s.alt_m)
        if not self.initialized:
            self._initialise(s, n, e)
            return
        self._fuse_epoch(s.time_s, (s, n, e))
        if not self.yaw_valid and not self.config.use_compass:
            self._align_from_course(s)

    def _initialise(self, s: GpsSample, n: float, e: float) -> None:
        cfg = self.config
        if cfg.use_compass:
            if self._mag_yaw is None:
                return
            yaw = self._mag_yaw
        else:
            speed = math.hypot(s.vel_n_mps, s.vel_e_mps)
            yaw = math.atan2(s.vel_e_mps, s.vel_n_mps) if speed > 1.0 else 0.0
            self.yaw_valid = speed > 1.0
        if cfg.use_compass:
            self.yaw_valid = True
        self.x[:] = 0.0
        self.x[N], self.x[E], self.x[YAW] = n, e, wrap_pi(yaw)
        # Moving already: start at the GPS speed (only forward driving is assumed).
        self.x[V] = math.hypot(s.vel_n_mps, s.vel_e_mps) if self.yaw_valid else 0.0
        self.P = np.diag([cfg.gps_pos_noise_m**2, cfg.gps_pos_noise_m**2, 0.04, 0.25, 1e-4, 2.5e-3])
        self.initialized = True
        self.position_valid = True
        self._pose = None
        self._last_gps_fused_s = s.time_s
        self._say("EKF: origin set, position aligned")

    def _align_from_course(self, s: GpsSample) -> None:
        speed = math.hypot(s.vel_n_mps, s.vel_e_mps)
        if speed <= 1.0:
            return
        self.x[YAW] = math.atan2(s.vel_e_mps, s.vel_n_mps)
        self.x[V] = speed
        self.P[YAW, :] = self.P[:, YAW] = 0.0
        self.P[YAW, YAW] = 0.01
        self._pose = None
        self.yaw_valid = True
        self._say("EKF: heading aligned from GPS course")

    def _gps_accepted(self, now: float) -> None:
        if self._glitch_since_s is not None:
            self._say("EKF: GPS glitch cleared")
        if self._gps_lost_announced:
            self._say("EKF: GPS position fused again")
        self._glitch_since_s = None
        self._gps_lost_announced = False
        self._last_gps_fused_s = now

    def _gps_rejected(self, now: float, dn: float, de: float) -> None:
        if self._glitch_since_s is None:
            self._glitch_since_s = now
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
            self.P[i, i] = self.config.gps_pos_noise_m**2
        self._history.clear()
        self._pose = None
        self._glitch_since_s = None
        self.pos_test_ratio = 0.0
        self._last_gps_fused_s = now
        fix = self.last_gps
        if fix is not None:
            self._set_speed(math.hypot(fix.vel_n_mps, fix.vel_e_mps))
        self._say(f"EKF: position reset to GPS ({math.hypot(dn, de):.3g} m)", warning=True)

    def _state_at(self, t: float) -> _Past:
        """The predicted state at time ``t`` (the newest one not after it)."""
        best: _Past | None = None
        for past in self._history:
            if past[0] <= t + 1e-9:
                best = past
            else:
                break
        if best is None:
            n, e, yaw, v = self.x[:4].tolist()
            return (t, n, e, yaw, v)
        return best

    def note_time(self, now: float) -> None:
        """Let the filter know the time (announces a GPS loss once, as it starts)."""
        if (
            self.initialized
            and not self._gps_lost_announced
            and now - self._last_gps_fused_s >= GPS_RECENT_S
        ):
            self._gps_lost_announced = True
            self._say("EKF: GPS lost, dead reckoning", warning=True)

    def _say(self, text: str, *, warning: bool = False) -> None:
        self._events.append(EstimatorEvent(time_s=self._now_s, text=text, warning=warning))
