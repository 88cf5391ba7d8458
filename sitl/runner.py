"""The lockstep runner: autopilot and simulated board stepped together on simulated time.

:class:`LockstepRun` runs a scenario's mission cycle by cycle, with a scripted operator,
the scenario's GPS outages and freezes, and logs every cycle into a :class:`RunLog`;
:func:`build_vehicle` and :func:`build_board` make its two halves. See
docs/architecture.md (the lockstep runner).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from autopilot.mission import MavCmd, Mission
from autopilot.modes import ModeNumber, ModeRefusedError
from autopilot.parameters import ParameterStore, default_store
from autopilot.tracker import Leg
from autopilot.vehicle import ArmingRefusedError, Vehicle
from sitl.board import SimulatedBoard
from sitl.scenario import FIELDS, Scenario

ARM_AFTER_S = 0.5
ARM_GIVE_UP_S = 20.0
SETTLE_AFTER_COMPLETE_S = 1.0

#: Columns of the per-cycle log, in order (also the CSV header, where the yaw columns
#: are in degrees and named ``*_yaw_deg``).
LOG_COLUMNS = (
    "time_s",
    "true_n_m",
    "true_e_m",
    "true_yaw_rad",
    "true_speed_mps",
    "true_yaw_rate_radps",
    "est_n_m",
    "est_e_m",
    "est_yaw_rad",
    "speed_cmd_mps",
    "yaw_rate_cmd_radps",
    "xtrack_m",
    "along_m",
    "leg_length_m",
    "est_xtrack_m",
    "mode",
    "armed",
    "clearance_m",
    "pos_test_ratio",
    "vel_test_ratio",
    "yaw_test_ratio",
)
#: One log row as the loop packs it into the table (native doubles, the table's layout).
_ROW = struct.Struct(f"{len(LOG_COLUMNS)}d")
#: Most rows allocated at once; a longer run's table grows by doubling.
_MAX_ALLOCATED_ROWS = 1 << 20


@dataclass(frozen=True, slots=True, kw_only=True)
class RunLog:
    """What happened, cycle by cycle (``columns`` maps a name of LOG_COLUMNS to its array)."""

    columns: dict[str, NDArray[np.float64]]
    completed: bool
    collisions: int
    waypoints_reached: int
    gps_errors_m: NDArray[np.float64]
    planned_ne_m: NDArray[np.float64]
    status_texts: tuple[str, ...]
    duration_s: float
    pose_source: str

    def __getitem__(self, name: str) -> NDArray[np.float64]:
        return self.columns[name]


def scenario_overrides(scenario: Scenario) -> dict[str, float]:
    """What the scenario sets over the parameters' defaults."""
    # A user configures the receiver's known latency; by default the profile's.
    values = {"GPS1_DELAY_MS": float(round(scenario.profile.gps_latency_s * 1000.0))}
    # And where the antenna and the board are mounted, when not at the origin or level.
    profile = scenario.profile
    if any(profile.gps_antenna_m):
        values["GPS1_POS_X"], values["GPS1_POS_Y"] = profile.gps_antenna_m
    if profile.board_orientation:
        values["AHRS_ORIENTATION"] = float(profile.board_orientation)
    values.update(scenario.params)
    if scenario.speed_mps is not None:
        values["WP_SPEED"] = scenario.speed_mps
    return values


def scenario_params(scenario: Scenario) -> ParameterStore:
    """The defaults with what the scenario sets on top."""
    params = default_store()
    params.update(scenario_overrides(scenario))
    return params


def build_vehicle(scenario: Scenario) -> Vehicle:
    return Vehicle(
        scenario.model,
        scenario.home,
        scenario_params(scenario),
        scenario.mission,
        sonar_ring=scenario.sonar.ring if scenario.sonar is not None else None,
    )


def build_board(scenario: Scenario, vehicle: Vehicle) -> SimulatedBoard:
    rng = np.random.default_rng(scenario.seed)
    return SimulatedBoard(
        scenario.model,
        scenario.world,
        vehicle.frame,
        scenario.profile,
        rng,
        physics=scenario.physics,
        start_yaw_rad=scenario.start_heading_rad,
        sonar=scenario.sonar,
        battery=scenario.battery,
    )


def planned_path(vehicle: Vehicle, mission: Mission) -> NDArray[np.float64]:
    """Home followed by every positional nav item, in NED metres."""
    points = [(0.0, 0.0)]
    for item in mission.items[1:]:
        if item.is_nav and item.has_position:
            n, e, _ = vehicle.frame.to_ned(item.x, item.y, 0.0)
            points.append((n, e))
        elif item.command == MavCmd.NAV_RETURN_TO_LAUNCH:
            points.append((0.0, 0.0))
    return np.array(points, dtype=float)


class Windows:
    """Whether a time is inside any of some (start, length) windows (start <= t < start +
    length), for times that never go back.

    The windows are scanned again only once the time has reached one of their edges: in
    between, the answer cannot change.
    """

    def __init__(self, windows: Sequence[tuple[float, float]]) -> None:
        self.windows = tuple(windows)
        #: Edges not reached yet, the next one last.
        self._edges = sorted({e for start, length in self.windows for e in (start, start + length)})
        self._edges.reverse()
        self._inside = False
        self._looked = False

    def inside(self, now: float) -> bool:
        edges = self._edges
        if self._looked and not (edges and now >= edges[-1]):
            return self._inside
        while edges and now >= edges[-1]:
            edges.pop()
        self._looked = True
        self._inside = any(start <= now < start + length for start, length in self.windows)
        return self._inside


def _is_waypoint(mission: Mission, seq: int) -> bool:
    """A reached item that is a place (a waypoint, a loiter point or home), not a delay."""
    item = mission.items[seq]
    return item.has_position or item.command == MavCmd.NAV_RETURN_TO_LAUNCH


class LockstepRun:
    """One scenario, ready to :meth:`run`."""

    def __init__(self, scenario: Scenario) -> None:
        # load_scenario keeps these in FIELDS' ranges; a Scenario built in code (a
        # dataclasses.replace) is checked here, before ceil() or range() can overflow.
        limit = FIELDS["run.time_limit_s"]
        if not (math.isfinite(scenario.time_limit_s) and limit.admits(scenario.time_limit_s)):
            raise ValueError(f"time_limit_s must be {limit.text()}, got {scenario.time_limit_s}")
        rate = FIELDS["run.control_rate_hz"]
        if not (math.isfinite(scenario.control_rate_hz) and rate.admits(scenario.control_rate_hz)):
            raise ValueError(
                f"control_rate_hz must be {rate.text()}, got {scenario.control_rate_hz}"
            )
        self.scenario = scenario
        self.vehicle = build_vehicle(scenario)
        self.board = build_board(scenario, self.vehicle)

    def run(self) -> RunLog:
        scenario = self.scenario
        vehicle, board = self.vehicle, self.board
        dt = 1.0 / scenario.control_rate_hz
        steps = math.ceil(scenario.time_limit_s / dt)
        table = np.empty((min(steps + 1, _MAX_ALLOCATED_ROWS), len(LOG_COLUMNS)))
        capacity = table.shape[0]
        buffer = table.data.cast("B")
        pack, row_bytes = _ROW.pack_into, _ROW.size
        rows = 0
        texts: list[str] = []
        started = False
        done_at: float | None = None
        now = 0.0
        outages = Windows(scenario.gps_outages) if scenario.gps_outages else None
        gps_on = True
        freezes = Windows(scenario.gps_freezes) if scenario.gps_freezes else None
        gps_frozen = False
        sensors = board.sensors
        samples, battery_sample, apply, advance = (
            board.samples,
            board.battery_sample,
            board.apply,
            board.advance,
        )
        handle_samples, handle_battery, step = (
            vehicle.handle_samples,
            vehicle.handle_battery,
            vehicle.step,
        )
        truth = board.kinematics  # read in place: a snapshot per cycle costs time
        # The leg's offsets are Leg.offsets' arithmetic with its per-leg part kept (a leg
        # lasts hundreds of cycles): the same values, without two hypot calls a cycle.
        kept_leg: Leg | None = None
        leg_on = leg_oe = leg_ux = leg_uy = 0.0
        leg_length = math.nan
        leg_degenerate = True
        for k in range(steps + 1):
            now = k * dt
            if outages is not None:
                lost = outages.inside(now)
                if lost == gps_on:
                    gps_on = not lost
                    sensors.set_gps_enabled(gps_on)
                    texts.append(f"{now:9.2f} simulated GPS {'on' if gps_on else 'off'}")
            if freezes is not None:
                frozen = freezes.inside(now)
                if frozen != gps_frozen:
                    gps_frozen = frozen
                    sensors.set_gps_frozen(frozen)
                    state = "frozen" if frozen else "unfrozen"
                    texts.append(f"{now:9.2f} simulated GPS {state}")
            handle_samples(samples())
            battery = battery_sample()
            if battery is not None:
                handle_battery(battery)
            if not started and now >= ARM_AFTER_S:
                started = self._try_start(now, texts)
                if not started and now >= ARM_GIVE_UP_S:
                    break
            out = step(now)
            apply(out.setpoint)
            for text in vehicle.take_status_texts():
                texts.append(f"{text.time_s:9.2f} {text.text}")
            estimator = vehicle.estimator
            pose = estimator.pose
            true_n, true_e = truth.n_m, truth.e_m
            # Unpacked here: a call with the row's values spelled out takes no tuple of
            # them all, as one with *test_ratios() does.
            pos_ratio, vel_ratio, yaw_ratio = estimator.test_ratios()
            nav = out.nav
            leg = vehicle.tracker.leg if nav is not None else None
            if leg is None:
                xtrack = along = length = math.nan
            else:
                if leg is not kept_leg:
                    kept_leg = leg
                    leg_on, leg_oe = leg.origin_n_m, leg.origin_e_m
                    dn, de = leg.dest_n_m - leg_on, leg.dest_e_m - leg_oe
                    leg_length = math.hypot(dn, de)
                    leg_degenerate = leg_length <= 1e-9
                    if not leg_degenerate:
                        leg_ux, leg_uy = dn / leg_length, de / leg_length
                length = leg_length
                if leg_degenerate:
                    xtrack = along = 0.0
                else:
                    rn, re = true_n - leg_on, true_e - leg_oe
                    xtrack, along = leg_ux * re - leg_uy * rn, leg_ux * rn + leg_uy * re
            if rows == capacity:
                grown = np.empty((2 * rows, len(LOG_COLUMNS)))
                grown[:rows] = table  # the new half stays untouched (no memory yet)
                table, buffer = grown, grown.data.cast("B")
                capacity = grown.shape[0]
            pack(
                buffer,
                rows * row_bytes,
                now,
                true_n,
                true_e,
                truth.yaw_rad,
                truth.speed_mps,
                truth.yaw_rate_radps,
                pose.n_m,
                pose.e_m,
                pose.yaw_rad,
                out.speed_cmd_mps,
                out.yaw_rate_cmd_radps,
                xtrack,
                along,
                length,
                nav.xtrack_m if nav is not None else math.nan,
                out.mode,
                1.0 if out.armed else 0.0,
                board.last_clearance_m,
                pos_ratio,
                vel_ratio,
                yaw_ratio,
            )
            rows += 1
            if vehicle.mission_complete and done_at is None:
                done_at = now
            if done_at is not None and now - done_at >= SETTLE_AFTER_COMPLETE_S:
                break
            advance(dt)
        # The rows used, in a table of their own (the rest was never written).
        table = table[:rows].copy()
        columns = {name: table[:, i] for i, name in enumerate(LOG_COLUMNS)}
        return RunLog(
            columns=columns,
            completed=vehicle.mission_complete,
            collisions=board.collisions,
            waypoints_reached=sum(
                1 for seq in vehicle.reached if _is_waypoint(vehicle.mission, seq)
            ),
            gps_errors_m=np.array(sensors.gps_errors_m, dtype=float),
            planned_ne_m=planned_path(vehicle, scenario.mission),
            status_texts=tuple(texts),
            duration_s=now,
            pose_source=vehicle.estimator.name,
        )

    def _try_start(self, now: float, texts: list[str]) -> bool:
        vehicle = self.vehicle
        try:
            vehicle.set_mode(ModeNumber.AUTO, now)
            vehicle.arm(now)
        except (ModeRefusedError, ArmingRefusedError) as exc:
            if int(now * 10) % 20 == 0:
                texts.append(f"{now:9.2f} waiting: {exc}")
            return False
        return True
