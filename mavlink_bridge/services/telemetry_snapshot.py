"""The vehicle's state as telemetry reports it: the snapshot records and their builder.

:class:`TelemetrySnapshot` and its parts are small frozen records in SI units, made once
per control cycle and read by the encoders (:mod:`mavlink_bridge.services.telemetry_messages`);
:class:`SnapshotBuilder` is the one translation from the vehicle (its estimate, last
control output and the board's samples) to them. What each field means and when a
sensor counts as healthy: docs/architecture.md, Telemetry.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

from autopilot.estimator import EstimatorHealth
from autopilot.geodesy import GeoPoint
from autopilot.mavlink_enums import EkfStatusFlags, MissionState
from autopilot.messages import (
    ActuatorSetpoint,
    BatterySample,
    GpsFixType,
    GpsSample,
    ImuSample,
    RangeSample,
    SensorSample,
)
from autopilot.modes import AUTOPILOT_MODES, ManualInput, ModeNumber
from autopilot.sonar_ring import SonarMount, SonarRing
from mavlink_bridge.wire.fields import clamp_f32

if TYPE_CHECKING:
    from autopilot.vehicle import Vehicle, VehicleOutput

__all__ = [
    "SENSOR_ABSENT",
    "SENSOR_OK",
    "STALE_S",
    "EkfSnapshot",
    "MissionProgress",
    "NavSnapshot",
    "SensorHealth",
    "SensorState",
    "SimTruth",
    "SnapshotBuilder",
    "SonarReading",
    "TelemetrySnapshot",
    "ekf_snapshot",
]


@dataclass(frozen=True, slots=True, kw_only=True)
class SensorState:
    """One subsystem as SYS_STATUS reports it: fitted, in use, working."""

    present: bool = False
    enabled: bool = False
    healthy: bool = False


SENSOR_ABSENT = SensorState()
SENSOR_OK = SensorState(present=True, enabled=True, healthy=True)


@dataclass(frozen=True, slots=True, kw_only=True)
class SensorHealth:
    """The SYS_STATUS sensor bits (see ``telemetry_messages.sys_status_sensor_bits``).

    ``ahrs`` is the estimator (``EstimatorHealth.healthy``); ``proximity`` the sonar
    ring; ``geofence`` the fence, healthy whenever it is not breached, even when there
    is none (as ArduPilot reports it: MAVProxy says "fence breach" when the bit is
    clear); ``logging`` the state directory (present while one is in use, unhealthy
    while a store has failed and none succeeded since); ``prearm_ok`` whether the
    arming checks pass now (QGroundControl's "Ready To Fly", MAVSDK's ``is_armable``).
    """

    gyro: SensorState = SENSOR_ABSENT
    accel: SensorState = SENSOR_ABSENT
    mag: SensorState = SENSOR_ABSENT
    gps: SensorState = SENSOR_ABSENT
    ahrs: SensorState = SENSOR_ABSENT
    battery: SensorState = SENSOR_ABSENT
    proximity: SensorState = SENSOR_ABSENT
    geofence: SensorState = SENSOR_ABSENT
    logging: SensorState = SENSOR_ABSENT
    prearm_ok: bool = False


@dataclass(frozen=True, slots=True, kw_only=True)
class SonarReading:
    """One sonar of the ring and its latest reading (``time_s`` None: none yet).

    ``echo`` False: nothing within range (``distance_m`` is then the maximum).
    """

    mount: SonarMount
    time_s: float | None = None
    distance_m: float = math.nan
    echo: bool = False


@dataclass(frozen=True, slots=True, kw_only=True)
class NavSnapshot:
    """What the navigator is doing, in autonomous modes (NAV_CONTROLLER_OUTPUT).

    Bearings clockwise from north: ``nav_bearing_rad`` the heading steered for,
    ``target_bearing_rad`` the bearing to the waypoint; ``wp_dist_m`` the distance to it;
    ``xtrack_m`` the distance from the current leg, positive to the left of it (ArduPilot's
    sign); ``speed_error_mps`` target minus actual speed (ArduPilot Rover's aspd_error);
    ``target`` where the vehicle is going (the leg's destination; POSITION_TARGET_GLOBAL_INT).
    """

    nav_bearing_rad: float
    target_bearing_rad: float
    wp_dist_m: float
    xtrack_m: float
    speed_error_mps: float
    target: GeoPoint | None = None


@dataclass(frozen=True, slots=True, kw_only=True)
class MissionProgress:
    """MISSION_CURRENT: the active item, the item count (home excluded), MISSION_STATE.

    ``mission_state``: 0 UNKNOWN, 1 NO_MISSION, 2 NOT_STARTED, 3 ACTIVE, 4 PAUSED,
    5 COMPLETE (MAVSDK takes 5 as finished). ``mission_mode`` 1 while AUTO runs the
    mission. ``mission_id`` is kept for when the dialect carries it (pymavlink 2.4.50's
    MISSION_CURRENT has no such field yet).
    """

    seq: int = 0
    total: int = 0
    mission_state: int = MissionState.UNKNOWN
    mission_mode: int = 0
    mission_id: int = 0


@dataclass(frozen=True, slots=True, kw_only=True)
class EkfSnapshot:
    """EKF_STATUS_REPORT: EKF_STATUS_FLAGS bits and innovation test ratios (>= 1: rejected)."""

    flags: int = int(EkfStatusFlags.UNINITIALIZED)
    velocity_ratio: float = 0.0
    pos_horiz_ratio: float = 0.0
    pos_vert_ratio: float = 0.0
    compass_ratio: float = 0.0
    terrain_ratio: float = 0.0


@dataclass(frozen=True, slots=True, kw_only=True)
class SimTruth:
    """Where a simulated vehicle really is (SIMSTATE, SIM_STATE): never on a real one.

    WGS84 position (altitude AMSL), Z-Y-X Euler angles of the body's forward-right-down
    axes (rad; yaw clockwise from north), NED velocity (m/s), and what a perfect IMU
    would read in the body frame: specific force (m/s², -g on z at rest) and rates (rad/s).
    """

    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    vn_mps: float
    ve_mps: float
    vd_mps: float
    accel_x_mps2: float
    accel_y_mps2: float
    accel_z_mps2: float
    gyro_x_radps: float
    gyro_y_radps: float
    gyro_z_radps: float


@dataclass(frozen=True, slots=True, kw_only=True)
class TelemetrySnapshot:
    """The vehicle as telemetry reports it this control cycle, in SI units.

    The estimate: ``lat_deg``/``lon_deg``/``alt_amsl_m``/``relative_alt_m`` (NaN with no
    position; ``position_valid`` says whether there is one), the local NED position
    ``n_m``/``e_m``/``d_m`` and velocity ``vn_mps``/``ve_mps``/``vd_mps``, heading
    ``yaw_rad`` clockwise from north and its rate. ``throttle_pct`` -100...100
    (negative in reverse). ``gps`` the latest fix, ``home`` the home position (altitude
    AMSL, as the mission's home item), ``battery`` the latest measurement, ``nav`` the
    navigator (None outside autonomous modes), ``sonars`` the ring with each sonar's
    latest reading (empty without a ring). ``armed`` is in none of these messages
    (the HEARTBEAT carries it); it keeps the snapshot a whole picture of the vehicle.
    ``imu`` the board's latest IMU sample, ``setpoint`` what the vehicle commands the
    motors this cycle, ``manual`` the pilot's sticks while they are fresh (None: no
    manual input), ``truth`` the simulator's truth (None on a real vehicle).
    """

    time_boot_s: float
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    relative_alt_m: float
    position_valid: bool
    n_m: float
    e_m: float
    d_m: float
    vn_mps: float
    ve_mps: float
    vd_mps: float
    yaw_rad: float
    yaw_rate_radps: float
    ground_speed_mps: float
    throttle_pct: float
    gps: GpsSample | None = None
    home: GeoPoint | None = None
    battery: BatterySample | None = None
    sensors: SensorHealth = SensorHealth()
    nav: NavSnapshot | None = None
    mission: MissionProgress = MissionProgress()
    ekf: EkfSnapshot = EkfSnapshot()
    armed: bool = False
    sonars: tuple[SonarReading, ...] = ()
    imu: ImuSample | None = None
    setpoint: ActuatorSetpoint | None = None
    manual: ManualInput | None = None
    truth: SimTruth | None = None


#: The EKF_STATUS_FLAGS ekf_snapshot sets, as plain ints (converted once: an enum member
#: costs about 0.1 µs a lookup on CPython 3.11, and every snapshot needs them).
_EKF_BITS = tuple(
    int(flag)
    for flag in (
        EkfStatusFlags.ATTITUDE,
        EkfStatusFlags.VELOCITY_HORIZ | EkfStatusFlags.VELOCITY_VERT,
        EkfStatusFlags.POS_HORIZ_REL,
        EkfStatusFlags.POS_HORIZ_ABS | EkfStatusFlags.POS_VERT_ABS,
        EkfStatusFlags.UNINITIALIZED,
        EkfStatusFlags.GPS_GLITCHING,
    )
)


def ekf_snapshot(health: EstimatorHealth) -> EkfSnapshot:
    """EKF_STATUS_REPORT's flags and ratios from the estimator's health.

    Flags: ATTITUDE (1) with the heading, VELOCITY_HORIZ (2) with the velocity,
    POS_HORIZ_REL (8) and POS_HORIZ_ABS (16) with the positions, UNINITIALIZED (1024)
    before the first pose, GPS_GLITCHING (32768) while GPS is rejected. A ground rover's
    vertical state is the ground's: VELOCITY_VERT (4) goes with the horizontal velocity
    and POS_VERT_ABS (32) with the absolute position (its height comes from GPS).
    Ratios: velocity, horizontal position and compass from the last innovation tests
    (NaN, no test yet, becomes 0); the filter has no vertical or terrain states (0).
    """
    attitude, velocity, pos_rel, pos_abs, uninitialized, gps_glitching = _EKF_BITS
    flags = 0
    if health.attitude_ok:
        flags |= attitude
    if health.velocity_ok:
        flags |= velocity
    if health.pos_rel_ok:
        flags |= pos_rel
    if health.pos_abs_ok:
        flags |= pos_abs
    if not health.initialized:
        flags |= uninitialized
    if health.gps_glitch:
        flags |= gps_glitching
    return EkfSnapshot(
        flags=flags,
        velocity_ratio=clamp_f32(health.vel_test_ratio),
        pos_horiz_ratio=clamp_f32(health.pos_test_ratio),
        pos_vert_ratio=0.0,
        compass_ratio=clamp_f32(health.yaw_test_ratio),
        terrain_ratio=0.0,
    )


# ---------------------------------------------------------------------------------------
# The builder.


#: A sensor that has not reported for this long is reported unhealthy.
STALE_S = 1.0
#: NAV_CONTROLLER_OUTPUT only in these, as ArduPilot Rover (``is_autopilot_mode``).
_AUTONOMOUS = AUTOPILOT_MODES
_PRESENT_UNHEALTHY = SensorState(present=True, enabled=True, healthy=False)


def _state(last_s: float | None, now: float, ok: bool = True) -> SensorState:
    if last_s is None:
        return SENSOR_ABSENT
    return SENSOR_OK if ok and now - last_s <= STALE_S else _PRESENT_UNHEALTHY


class SnapshotBuilder:
    def __init__(self, ring: SonarRing | None = None) -> None:
        self.ring = ring
        #: The simulator's truth at a time (None: a real vehicle, or no truth then).
        self.truth: Callable[[float], SimTruth | None] | None = None
        self._imu: ImuSample | None = None
        self._ranges: dict[int, RangeSample] = {}
        self._sonar_ids = frozenset(m.sensor_id for m in ring.mounts) if ring else frozenset()
        #: RangeSamples of sensors the ring has not (dropped).
        self.unknown_sonar_samples = 0
        self._imu_s: float | None = None
        self._gps_s: float | None = None
        self._yaw_rate_radps = 0.0
        self._battery: BatterySample | None = None

    def note_samples(self, samples: Sequence[SensorSample], battery: BatterySample | None) -> None:
        for sample in samples:
            if isinstance(sample, ImuSample):
                self._imu_s = sample.time_s
                self._imu = sample
                if math.isfinite(sample.gyro_z_radps):
                    self._yaw_rate_radps = sample.gyro_z_radps
            elif isinstance(sample, GpsSample):
                self._gps_s = sample.time_s
            elif isinstance(sample, RangeSample):
                if sample.sensor_id in self._sonar_ids:
                    self._ranges[sample.sensor_id] = sample
                else:
                    self.unknown_sonar_samples += 1
        if battery is not None:
            self._battery = battery

    @property
    def battery(self) -> BatterySample | None:
        return self._battery

    def sonar_readings(self) -> tuple[SonarReading, ...]:
        """The ring's sonars with their latest readings (empty without a ring)."""
        if self.ring is None:
            return ()
        out = []
        for mount in self.ring.mounts:
            r = self._ranges.get(mount.sensor_id)
            if r is None:
                out.append(SonarReading(mount=mount))
            else:
                out.append(
                    SonarReading(mount=mount, time_s=r.time_s, distance_m=r.distance_m, echo=r.echo)
                )
        return tuple(out)

    def proximity(self, vehicle: object, now: float) -> SensorState:
        """SYS_STATUS PROXIMITY: the ring present, every sonar fresh and plausible."""
        if self.ring is None:
            return SENSOR_ABSENT
        healthy = True
        for mount in self.ring.mounts:
            r = self._ranges.get(mount.sensor_id)
            if (
                r is None
                or not now - r.time_s <= STALE_S
                or not mount.min_m - 1e-6 <= r.distance_m <= mount.max_m + 1e-6
            ):
                healthy = False
                break
        verdict = _vehicle_verdict(getattr(vehicle, "sonar_health", None))
        if verdict is False:
            healthy = False
        return SensorState(present=True, enabled=True, healthy=healthy)

    def snapshot(
        self,
        vehicle: Vehicle,
        output: VehicleOutput,
        home: GeoPoint,
        now: float,
        *,
        health: EstimatorHealth | None = None,
    ) -> TelemetrySnapshot:
        """The snapshot at ``now``; ``health`` the estimator's at ``now``, if known already."""
        estimator = vehicle.estimator
        pose = vehicle.pose
        valid = vehicle.position_valid
        if health is None:
            health = estimator.health(now)
        if valid:
            lat, lon, alt = vehicle.frame.to_geodetic(pose.n_m, pose.e_m, 0.0)
        else:
            lat = lon = alt = math.nan
        gps = estimator.last_gps
        fix_ok = gps is not None and gps.fix_type >= GpsFixType.FIX_3D
        model = vehicle.model
        throttle = 100.0 * output.speed_cmd_mps / model.speed_max_mps
        nav = None
        tracked = output.nav
        if tracked is not None and output.mode in _AUTONOMOUS:
            leg = vehicle.tracker.leg
            xtrack, wp_dist = -tracked.xtrack_m, tracked.wp_dist_m
            bearing = tracked.target_bearing_rad
            target = None
            if leg is not None:
                t_lat, t_lon, t_alt = vehicle.frame.to_geodetic(leg.dest_n_m, leg.dest_e_m, 0.0)
                target = GeoPoint(lat_deg=t_lat, lon_deg=t_lon, alt_m=t_alt)
                right_m, _ = leg.offsets(pose.n_m, pose.e_m)
                xtrack = -right_m
                dn, de = leg.dest_n_m - pose.n_m, leg.dest_e_m - pose.e_m
                wp_dist = math.hypot(dn, de)
                bearing = math.atan2(de, dn)
            nav = NavSnapshot(
                nav_bearing_rad=math.atan2(tracked.ref_e_m - pose.e_m, tracked.ref_n_m - pose.n_m),
                target_bearing_rad=bearing,
                wp_dist_m=wp_dist,
                xtrack_m=xtrack,
                speed_error_mps=output.speed_cmd_mps - pose.speed_mps,
                target=target,
            )
        manual = vehicle.manual_input
        if manual is not None and not now - manual.time_s <= STALE_S:
            manual = None
        truth = self.truth(now) if self.truth is not None else None
        mission = vehicle.mission
        imu = _state(self._imu_s, now)
        battery = self._battery
        return TelemetrySnapshot(
            time_boot_s=now,
            lat_deg=lat,
            lon_deg=lon,
            alt_amsl_m=alt,
            relative_alt_m=alt - home.alt_m,
            position_valid=valid,
            n_m=pose.n_m,
            e_m=pose.e_m,
            d_m=0.0,
            vn_mps=pose.speed_mps * math.cos(pose.yaw_rad),
            ve_mps=pose.speed_mps * math.sin(pose.yaw_rad),
            vd_mps=0.0,
            yaw_rad=pose.yaw_rad,
            yaw_rate_radps=self._yaw_rate_radps,
            ground_speed_mps=abs(pose.speed_mps),
            throttle_pct=max(-100.0, min(100.0, throttle)),
            gps=gps,
            home=home,
            battery=battery,
            sensors=SensorHealth(
                gyro=imu,
                accel=imu,
                mag=imu,
                gps=_state(self._gps_s, now, fix_ok),
                ahrs=SensorState(present=True, enabled=True, healthy=health.healthy),
                battery=SENSOR_ABSENT if battery is None else _state(battery.time_s, now),
                geofence=SensorState(
                    present=vehicle.fence is not None,
                    enabled=vehicle.fence is not None and bool(vehicle.params["FENCE_ENABLE"]),
                    healthy=vehicle.fence_breach is None,
                ),
                proximity=self.proximity(vehicle, now),
                logging=SensorState(
                    present=vehicle.has_storage,
                    enabled=vehicle.has_storage,
                    healthy=vehicle.has_storage and vehicle.storage_fault is None,
                ),
                prearm_ok=vehicle.armed or vehicle.prearm_failure() is None,
            ),
            nav=nav,
            mission=MissionProgress(
                seq=vehicle.mission_current_seq,
                total=max(0, len(mission) - 1),
                mission_state=vehicle.mission_state,
                mission_mode=1 if output.mode == ModeNumber.AUTO else 0,
            ),
            ekf=ekf_snapshot(health),
            armed=output.armed,
            sonars=self.sonar_readings(),
            imu=self._imu,
            setpoint=output.setpoint,
            manual=manual,
            truth=truth,
        )


def _vehicle_verdict(value: object) -> bool | None:
    """The vehicle's own sonar verdict, if it has one it can be read as (None: none)."""
    if value is None:
        return None
    if callable(value):
        value = value()
    if isinstance(value, bool):
        return value
    if isinstance(value, Mapping):
        return all(_one_ok(v) for v in value.values())
    return _one_ok(value)


def _one_ok(value: object) -> bool:
    if isinstance(value, bool):
        return value
    healthy = getattr(value, "healthy", None)
    return bool(healthy) if healthy is not None else True
