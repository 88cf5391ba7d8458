"""The vehicle's state as a telemetry snapshot: the one translation from core to telemetry.

:class:`SnapshotBuilder` reads the :class:`~autopilot.vehicle.Vehicle`, its last control
output, and the board's samples as they pass, and fills a
:class:`~mavlink_bridge.telemetry_service.TelemetrySnapshot` in SI units. Health follows
what really arrives: the IMU (gyro, accelerometer, compass) and the GPS are present once
they have reported, and healthy while they keep reporting (a sensor silent for
``STALE_S`` is unhealthy); the AHRS is the estimator's own verdict; the geofence is
healthy unless breached (present once a fence is loaded, enabled with FENCE_ENABLE);
LOGGING is the state directory (present and enabled while the vehicle stores its state,
unhealthy from a failed store until one succeeds, as ArduPilot reports a failing log);
PREARM_CHECK is healthy exactly when the arming checks pass, so "Ready To Fly" in
QGroundControl and ``is_armable`` in MAVSDK mean what arming would do.

Sonars. Given the ring (``ring``), the builder keeps each sonar's latest reading
(``RangeSample``; samples of sensors not in the ring are dropped and counted in
``unknown_sonar_samples``) and hands the ring with its readings to telemetry
(``TelemetrySnapshot.sonars``: DISTANCE_SENSOR, OBSTACLE_DISTANCE). PROXIMITY is present
and enabled with a ring, and healthy while every sonar has reported within ``STALE_S``
with a plausible value (finite, within the sensor's min...max) and, if the vehicle has
a ``sonar_health`` verdict (its own stuck detection), that verdict is good: a bool, or a
mapping of sensor id to a bool or to a record with a ``healthy`` attribute.

Navigation (NAV_CONTROLLER_OUTPUT) as ArduPilot Rover reports it, from the estimate the
other messages report (not the tracker's own figures, which belong to the pose it
stepped on): ``xtrack_m`` the estimated position's distance from the current leg's line
(origin to destination), positive to the *left* of the direction of travel, as
ArduPilot's ``AR_WPNav::calc_crosstrack_error`` signs it; ``wp_dist_m`` the distance to
the leg's destination and ``target_bearing_rad`` the bearing to it (its ``wp_bearing``);
``nav_bearing_rad`` the heading the vehicle steers for (its ``nav_bearing``: here the
bearing to the tracker's reference point).

The rest: the board's latest IMU sample (RAW_IMU), this cycle's motor commands
(SERVO_OUTPUT_RAW, RC_CHANNELS_SCALED), the pilot's manual input while it is at most
``STALE_S`` old (RC_CHANNELS), and, in a simulator, its truth (``truth``: a callable
handed in by the simulator side, asked with the snapshot's time; it returns None when
it has no truth of that instant).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping

from autopilot.estimator import EstimatorHealth
from autopilot.geodesy import GeoPoint
from autopilot.messages import (
    BatterySample,
    GpsFixType,
    GpsSample,
    ImuSample,
    RangeSample,
    SensorSample,
)
from autopilot.modes import AUTOPILOT_MODES, ModeNumber
from autopilot.sonar_ring import SonarRing
from autopilot.vehicle import Vehicle, VehicleOutput
from mavlink_bridge.telemetry_service import (
    SENSOR_ABSENT,
    SENSOR_OK,
    MissionProgress,
    NavSnapshot,
    SensorHealth,
    SensorState,
    SimTruth,
    SonarReading,
    TelemetrySnapshot,
    ekf_snapshot,
)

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

    def note_samples(self, samples: list[SensorSample], battery: BatterySample | None) -> None:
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
        """SYS_STATUS PROXIMITY (see the module doc)."""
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
