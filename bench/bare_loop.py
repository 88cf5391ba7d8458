"""The bare reference loop: a scenario's board and physics with a filterpy EKF and a
look-ahead controller, nothing else; what ``rover sim``'s loop is held against.

Run: ``python -m bench.bare_loop [SCENARIO]`` (default ``route_1km_sonar``). Prints
its cycles, wall time, µs per cycle, real-time factor, waypoints reached and
collisions.

See docs/benches.md, "python -m bench.bare_loop".
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import predict, update
from numpy.typing import NDArray

from autopilot.messages import GpsFixType, GpsSample, ImuSample
from sitl.runner import build_board, build_vehicle, planned_path, scenario_params
from sitl.scenario import Scenario, load_scenario
from sitl.scenarios import bundled

#: Look-ahead distance of the controller along the leg (m).
LOOKAHEAD_M = 3.0
#: Process noise densities: yaw (rad/√s) and speed (m/s/√s); position follows them.
YAW_NOISE_RADPS = 0.01
SPEED_NOISE_MPS2 = 0.2
#: Floors of the GPS noise in the filter's R, for the ideal profile (m, m/s).
GPS_POS_FLOOR_M = 0.1
GPS_VEL_FLOOR_MPS = 0.05
#: Initial uncertainty: position (m), yaw (rad), speed (m/s).
P0_DIAG = (4.0, 4.0, 0.3**2, 0.1)
H_POS = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])


@dataclass(frozen=True, slots=True, kw_only=True)
class BareResult:
    """One bare run: its cost and whether it drove the whole route."""

    cycles: int
    wall_s: float
    simulated_s: float
    waypoints_reached: int
    waypoints: int
    collisions: int
    #: Where the vehicle really was at the end (north, east m) and the last waypoint.
    end_true_ne_m: tuple[float, float]
    last_waypoint_ne_m: tuple[float, float]

    @property
    def us_per_cycle(self) -> float:
        return 1e6 * self.wall_s / self.cycles

    @property
    def realtime_factor(self) -> float:
        return self.simulated_s / self.wall_s

    @property
    def drove_route(self) -> bool:
        """Every waypoint was reached (within WP_RADIUS of the estimate)."""
        return self.waypoints_reached == self.waypoints


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def run_bare(scenario: Scenario) -> BareResult:
    """Drive ``scenario``'s waypoints with the bare loop (see the module doc); the wall
    time covers the loop only, not the set-up."""
    # The vehicle is built only for build_board's frame and planned_path: never stepped.
    vehicle = build_vehicle(scenario)
    board = build_board(scenario, vehicle)
    frame, model, profile = vehicle.frame, scenario.model, scenario.profile
    path = planned_path(vehicle, scenario.mission)
    targets = [(float(n), float(e)) for n, e in path]
    radius_m = scenario_params(scenario)["WP_RADIUS"]
    speed_mps = scenario_params(scenario)["WP_SPEED"]
    alt_m = frame.origin.alt_m
    pos_var = max(profile.gps_noise_m**2 + profile.gps_drift_m**2, GPS_POS_FLOOR_M**2)
    vel_var = max(profile.gps_vel_noise_mps**2, GPS_VEL_FLOOR_MPS**2)
    r_pos = np.diag([pos_var, pos_var])
    r_full = np.diag([pos_var, pos_var, vel_var, vel_var])
    eye4 = np.eye(4)
    q_density = np.diag([0.0, 0.0, YAW_NOISE_RADPS**2, SPEED_NOISE_MPS2**2])
    dt = 1.0 / scenario.control_rate_hz
    steps = math.ceil(scenario.time_limit_s / dt)

    x: NDArray[np.float64] = np.zeros(4)
    P: NDArray[np.float64] = np.diag(P0_DIAG)
    last_imu_s: float | None = None
    yaw_set = False
    seq = 1  # targets[seq] is the waypoint driven to, from targets[seq - 1]
    cycles = 0
    now = 0.0

    start = time.perf_counter()
    for k in range(steps + 1):
        now = k * dt
        cycles += 1
        for sample in board.samples():
            if isinstance(sample, ImuSample):
                if not yaw_set:
                    x[2] = math.atan2(-sample.mag_y_ga, sample.mag_x_ga)
                    yaw_set = True
                if last_imu_s is not None:
                    h = sample.time_s - last_imu_s
                    yaw, v = float(x[2]), float(x[3])
                    c, s = math.cos(yaw), math.sin(yaw)
                    F = np.array(
                        [
                            [1.0, 0.0, -v * s * h, c * h],
                            [0.0, 1.0, v * c * h, s * h],
                            [0.0, 0.0, 1.0, 0.0],
                            [0.0, 0.0, 0.0, 1.0],
                        ]
                    )
                    fx = x + np.array(
                        [v * c * h, v * s * h, sample.gyro_z_radps * h, sample.accel_x_mps2 * h]
                    )
                    Q = q_density * h
                    # filterpy's x' = F·x + B·u: u = f(x) - F·x makes it the EKF's f(x).
                    x, P = predict(x, P, F, Q, u=fx - F @ x, B=eye4)
                last_imu_s = sample.time_s
            elif isinstance(sample, GpsSample) and sample.fix_type >= GpsFixType.FIX_3D:
                n, e, _ = frame.to_ned(sample.lat_deg, sample.lon_deg, alt_m)
                if sample.velocity_valid:
                    yaw, v = float(x[2]), float(x[3])
                    c, s = math.cos(yaw), math.sin(yaw)
                    H = np.array(
                        [
                            [1.0, 0.0, 0.0, 0.0],
                            [0.0, 1.0, 0.0, 0.0],
                            [0.0, 0.0, -v * s, c],
                            [0.0, 0.0, v * c, s],
                        ]
                    )
                    # filterpy's residual is z - H·x: shifted so that it is z - h(x).
                    hx = np.array([x[0], x[1], v * c, v * s])
                    z = np.array([n, e, sample.vel_n_mps, sample.vel_e_mps]) - hx + H @ x
                    x, P = update(x, P, z, r_full, H)
                else:
                    x, P = update(x, P, np.array([n, e]), r_pos, H_POS)
        board.battery_sample()
        n_est, e_est, yaw_est = float(x[0]), float(x[1]), float(x[2])
        wn, we = targets[seq]
        if math.hypot(wn - n_est, we - e_est) <= radius_m:
            seq += 1
            if seq == len(targets):
                break
            wn, we = targets[seq]
        # The look-ahead point: LOOKAHEAD_M along the leg past the estimate's projection.
        an, ae = targets[seq - 1]
        ln, le = wn - an, we - ae
        length = math.hypot(ln, le)
        along = ((n_est - an) * ln + (e_est - ae) * le) / length if length > 0.0 else 0.0
        t = min(1.0, (along + LOOKAHEAD_M) / length) if length > 0.0 else 1.0
        pn, pe = an + t * ln - n_est, ae + t * le - e_est
        alpha = _wrap(math.atan2(pe, pn) - yaw_est)
        distance = max(math.hypot(pn, pe), 0.5)
        v_cmd = speed_mps * max(math.cos(alpha), 0.2)
        w_cmd = 2.0 * speed_mps * math.sin(alpha) / distance
        board.apply(model.mix(v_cmd, w_cmd, now))
        board.advance(dt)
    wall_s = time.perf_counter() - start
    return BareResult(
        cycles=cycles,
        wall_s=wall_s,
        simulated_s=now,
        waypoints_reached=seq - 1,
        waypoints=len(targets) - 1,
        collisions=board.collisions,
        end_true_ne_m=(board.kinematics.n_m, board.kinematics.e_m),
        last_waypoint_ne_m=targets[-1],
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.bare_loop", description=__doc__)
    parser.add_argument("scenario", nargs="?", default="route_1km_sonar")
    args = parser.parse_args(argv)
    result = run_bare(load_scenario(bundled()[args.scenario]))
    print(
        f"{args.scenario}: {result.cycles} cycles, {result.wall_s:.2f} s wall, "
        f"{result.us_per_cycle:.1f} µs/cycle, {result.realtime_factor:.0f}× real time; "
        f"waypoints {result.waypoints_reached}/{result.waypoints}, "
        f"collisions {result.collisions}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
