"""Obstacle avoidance over generated worlds: the vehicle beside two baselines.

Run: ``python -m bench.avoidance [--worlds N] [--scenario NAME] [--workers N]``. For each
frame, the scenario's mission through N generated worlds, driven by the vehicle's own
avoidance, a stop-and-wait and a BendyRuler-style baseline; printed: missions completed
(target ≥ 98 %), collisions (0) and median extra path over the obstacle-free run
(≤ 20 %). The baselines, what counts as completed and the campaign behind the drives
are in docs/benches.md.
"""

from __future__ import annotations

import argparse
import importlib.util
import itertools
import json
import math
import statistics
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from autopilot.parameters import default_store
from autopilot.vehicle import Vehicle, VehicleOutput
from autopilot.vehicle_model import Ackermann, DifferentialDrive, VehicleModel
from sitl.board import SimulatedBoard
from sitl.runner import LockstepRun, RunLog
from sitl.scenario import Scenario, load_scenario
from sitl.scenarios import bundled
from sitl.sensors import PROFILES
from sitl.sonar import default_sonar
from sitl.world import Footprint, World
from sitl.worldgen import WorldGenConfig, generate_world_for_mission, mission_path_ne

DEFAULT_SCENARIO = "square_ideal"
OBSTACLES_PER_100M = 12.0
STOP_M = 1.0
LOOKAHEAD_M = 3.0
SENSE_RANGE_M = 4.0
MARGIN_M = 0.3
STEP_DEG = 5.0
#: Twice the consumer GPS's horizontal RMS error, on top of the acceptance radius.
GPS_ALLOWANCE_M = 2.0
TURN_GAIN = 2.0
BACK_OUT_S = 1.5
BACK_OUT_MPS = -0.3
GUARD_S = 0.4
GUARD_CLEARANCE_M = 0.05
CONTROLLERS = ("vehicle", "stop-and-wait", "bendy-ruler")


# ---------------------------------------------------------------------------------------
# Ray probes of the true world


class RayProbe:
    """Free distance along rays from a point, to obstacles inflated by ``inflate_m``.

    Circles and polygon vertices are discs of their radius plus ``inflate_m``; polygon
    edges are pushed out by ``inflate_m`` and count when a ray enters through them, so a
    ray's free distance is how far a disc of radius ``inflate_m`` can travel along it.
    """

    def __init__(self, world: World, inflate_m: float) -> None:
        discs = [(c.n_m, c.e_m, c.radius_m + inflate_m) for c in world.circles]
        seg_a: list[tuple[float, float]] = []
        seg_b: list[tuple[float, float]] = []
        normals: list[tuple[float, float]] = []
        for poly in world.polygons:
            discs.extend((n, e, inflate_m) for n, e in poly.points)
            for (n1, e1), (n2, e2) in poly.edges():
                length = math.hypot(n2 - n1, e2 - e1)
                if length == 0.0:
                    continue
                # The edge's outward unit normal, then the edge pushed out along it.
                nn, ne = -(e2 - e1) / length, (n2 - n1) / length
                mid = (0.5 * (n1 + n2) + 1e-6 * nn, 0.5 * (e1 + e2) + 1e-6 * ne)
                if poly.contains(mid):
                    nn, ne = -nn, -ne
                normals.append((nn, ne))
                seg_a.append((n1 + inflate_m * nn, e1 + inflate_m * ne))
                seg_b.append((n2 + inflate_m * nn, e2 + inflate_m * ne))
        self.inflate_m = inflate_m
        self.discs = np.array(discs, dtype=float).reshape(-1, 3)
        self.seg_a = np.array(seg_a, dtype=float).reshape(-1, 2)
        self.seg_b = np.array(seg_b, dtype=float).reshape(-1, 2)
        self.normals = np.array(normals, dtype=float).reshape(-1, 2)
        self.raw_a = np.array(
            [p for poly in world.polygons for p, _ in poly.edges()], dtype=float
        ).reshape(-1, 2)
        self.raw_b = np.array(
            [q for poly in world.polygons for _, q in poly.edges()], dtype=float
        ).reshape(-1, 2)

    def free_m(
        self, n_m: float, e_m: float, bearings_rad: NDArray[np.float64], range_m: float
    ) -> NDArray[np.float64]:
        """Free distance (m, capped at ``range_m``) along each bearing from (n, e)."""
        u = np.stack([np.cos(bearings_rad), np.sin(bearings_rad)], axis=1)  # (B, 2)
        free = np.full(bearings_rad.shape, range_m)
        p = np.array([n_m, e_m])
        if self.discs.shape[0]:
            d = self.discs[:, :2] - p  # (K, 2)
            r = self.discs[:, 2]
            dist = np.hypot(d[:, 0], d[:, 1])
            near = dist - r < range_m
            if np.any(near):
                d, r, dist = d[near], r[near], dist[near]
                proj = u @ d.T  # (B, K)
                perp2 = dist**2 - proj**2
                inside = dist < r
                hit = (perp2 < r**2) & ((proj > 0.0) | inside)
                t = proj - np.sqrt(np.maximum(r**2 - perp2, 0.0))
                t = np.where(inside, np.where(proj > 0.0, 0.0, range_m), t)
                t = np.where(hit & (t >= 0.0), t, range_m)
                free = np.minimum(free, np.min(t, axis=1))
        if self.seg_a.shape[0]:
            q = self.seg_a - p
            v = self.seg_b - self.seg_a  # (M, 2)
            denom = u[:, :1] * v[:, 1] - u[:, 1:] * v[:, 0]  # (B, M)
            qxv = q[:, 0] * v[:, 1] - q[:, 1] * v[:, 0]  # (M,)
            qxu = q[:, 0][None, :] * u[:, 1:] - q[:, 1][None, :] * u[:, :1]  # (B, M)
            with np.errstate(divide="ignore", invalid="ignore"):
                t = qxv[None, :] / denom
                s = qxu / denom
            entering = (u @ self.normals.T) < 0.0  # (B, M): crossing a face from outside
            hit = entering & (np.abs(denom) > 1e-12) & (t >= 0.0) & (s >= 0.0) & (s <= 1.0)
            free = np.minimum(free, np.min(np.where(hit, t, range_m), axis=1))
            # Already within the inflation of an edge: blocked towards it.
            a, b = self.raw_a, self.raw_b
            ab = b - a
            denom2 = np.maximum(np.sum(ab * ab, axis=1), 1e-12)
            w = np.clip(np.sum((p - a) * ab, axis=1) / denom2, 0.0, 1.0)
            closest = a + w[:, None] * ab - p  # (E, 2)
            close = np.hypot(closest[:, 0], closest[:, 1]) < self.inflate_m
            if np.any(close):
                towards = (u @ closest[close].T) > 0.0
                free = np.where(np.any(towards, axis=1), 0.0, free)
        result: NDArray[np.float64] = np.maximum(free, 0.0)
        return result


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


# ---------------------------------------------------------------------------------------
# The bench-local baselines: wrappers around the Vehicle's output


class Baseline:
    """Rewrites the Vehicle's (speed, turn rate) while it follows a leg near obstacles."""

    def __init__(self, vehicle: Vehicle, board: SimulatedBoard, world: World) -> None:
        self.vehicle = vehicle
        self.board = board
        self.model: VehicleModel = vehicle.model
        self.footprint = Footprint.of(vehicle.model)
        self.probe = RayProbe(world, 0.5 * vehicle.model.width_m + MARGIN_M)
        self.half_length_m = 0.5 * vehicle.model.length_m
        self.world = world

    def sensed(self, body_angles_rad: NDArray[np.float64]) -> NDArray[np.float64]:
        """Free distance ahead of the vehicle's front along body-frame angles (m)."""
        k = self.board.kinematics
        cn, ce = self.footprint.centre(k.n_m, k.e_m, k.yaw_rad)
        free = self.probe.free_m(cn, ce, body_angles_rad + k.yaw_rad, SENSE_RANGE_M)
        return free - self.half_length_m

    def wrap(self, step: Callable[[float], VehicleOutput]) -> Callable[[float], VehicleOutput]:
        def wrapped(now: float) -> VehicleOutput:
            out = step(now)
            if not out.armed or out.nav is None:
                return out
            v, w = self.model.saturate(
                *self.command(now, out.speed_cmd_mps, out.yaw_rate_cmd_radps)
            )
            if not self.safe(v, w):
                v, w = 0.0, 0.0
                for candidate in self.blocked(now):
                    cv, cw = self.model.saturate(*candidate)
                    if self.safe(cv, cw):
                        v, w = cv, cw
                        break
            if (v, w) == (out.speed_cmd_mps, out.yaw_rate_cmd_radps):
                return out
            return replace(
                out,
                setpoint=self.model.mix(v, w, now),
                speed_cmd_mps=v,
                yaw_rate_cmd_radps=w,
            )

        return wrapped

    def safe(self, v_mps: float, w_radps: float) -> bool:
        """Whether the footprint keeps ``GUARD_CLEARANCE_M`` over the next ``GUARD_S``."""
        if v_mps == 0.0 and w_radps == 0.0:
            return True
        k = self.board.kinematics
        for t in (0.5 * GUARD_S, GUARD_S):
            yaw = k.yaw_rad + w_radps * t
            mid = k.yaw_rad + 0.5 * w_radps * t
            n = k.n_m + v_mps * t * math.cos(mid)
            e = k.e_m + v_mps * t * math.sin(mid)
            if self.world.clearance(self.footprint, n, e, yaw, 1.0) < GUARD_CLEARANCE_M:
                return False
        return True

    def blocked(self, now: float) -> list[tuple[float, float]]:
        """What to try, in order, instead of a command that would bring the vehicle into
        contact (a stop when none is safe)."""
        return []

    def command(self, now: float, v_mps: float, w_radps: float) -> tuple[float, float]:
        raise NotImplementedError


class StopAndWait(Baseline):
    """Stop while something is within ``STOP_M`` ahead; carry on when it has gone."""

    def command(self, now: float, v_mps: float, w_radps: float) -> tuple[float, float]:
        ahead = float(self.sensed(np.zeros(1))[0])
        if v_mps > 0.0 and ahead < STOP_M:
            return 0.0, 0.0
        return v_mps, w_radps


class BendyRuler(Baseline):
    """Probe bearings around the one to the destination; steer for the nearest clear one."""

    def __init__(self, vehicle: Vehicle, board: SimulatedBoard, world: World) -> None:
        super().__init__(vehicle, board, world)
        steps = int(180.0 / STEP_DEG)
        self.offsets_rad = np.radians(STEP_DEG * np.arange(-steps, steps + 1, dtype=float))
        self.last_side = 1.0
        self.backing_until_s = -math.inf
        self.back_turn_radps = 0.0

    def command(self, now: float, v_mps: float, w_radps: float) -> tuple[float, float]:
        if now < self.backing_until_s:
            # Reversing with the wheels turned away from the clear bearing swings the nose
            # towards it (a negative speed flips the sign of the turn for a given steer).
            return BACK_OUT_MPS, self.back_turn_radps
        leg = self.vehicle.tracker.leg
        if leg is None:
            return v_mps, w_radps
        pose = self.vehicle.pose
        dn, de = leg.dest_n_m - pose.n_m, leg.dest_e_m - pose.e_m
        to_goal_m = math.hypot(dn, de)
        goal = _wrap(math.atan2(de, dn) - pose.yaw_rad)
        need = min(LOOKAHEAD_M, max(to_goal_m - self.half_length_m, 0.5))
        angles = goal + self.offsets_rad
        free = self.sensed(angles)
        ahead = float(self.sensed(np.zeros(1))[0])
        centre = len(self.offsets_rad) // 2
        if free[centre] >= need and ahead >= need:
            return v_mps, w_radps  # the way to the destination is clear: the vehicle drives
        # Nearest clear bearing, ties to the side chosen last (no left-right dithering).
        order = np.lexsort((-self.last_side * self.offsets_rad, np.abs(self.offsets_rad)))
        clear = [int(i) for i in order if free[i] >= need]
        speed = max(v_mps, 0.5)
        if not clear:
            best = int(np.argmax(free))
            turn = math.copysign(self.model.turn_rate_max_radps, _wrap(float(angles[best])))
            if isinstance(self.model, Ackermann):
                return self._back_out(now, turn)
            return 0.0, turn
        chosen = clear[0]
        offset = float(self.offsets_rad[chosen])
        if offset != 0.0:
            self.last_side = math.copysign(1.0, offset)
        err = _wrap(float(angles[chosen]))
        slow = max(0.0, min(1.0, ahead / LOOKAHEAD_M))
        v = speed * max(math.cos(err), 0.0) * max(slow, 0.2)
        if isinstance(self.model, DifferentialDrive) and abs(err) > math.radians(60.0):
            v = 0.0
        elif isinstance(self.model, Ackermann):
            # A car cannot turn on the spot: too close for its turning circle, back out.
            if ahead < min(self.model.min_turn_radius_m, LOOKAHEAD_M) * abs(math.sin(err)):
                return self._back_out(now, math.copysign(self.model.turn_rate_max_radps, err))
            v = max(v, 0.3)
        return v, TURN_GAIN * err

    def blocked(self, now: float) -> list[tuple[float, float]]:
        turn = self.last_side * self.model.turn_rate_max_radps
        if isinstance(self.model, Ackermann):
            self._back_out(now, turn)
            return [(BACK_OUT_MPS, turn), (BACK_OUT_MPS, 0.0), (BACK_OUT_MPS, -turn)]
        return [(0.0, turn), (0.0, -turn), (BACK_OUT_MPS, 0.0)]

    def _back_out(self, now: float, turn_radps: float) -> tuple[float, float]:
        self.backing_until_s = now + BACK_OUT_S
        self.back_turn_radps = turn_radps
        return BACK_OUT_MPS, turn_radps


# ---------------------------------------------------------------------------------------
# The harness


@dataclass(frozen=True, slots=True, kw_only=True)
class Outcome:
    completed: bool
    collisions: int
    path_length_m: float
    duration_s: float


def _path_length(log: RunLog) -> float:
    n, e = log["true_n_m"], log["true_e_m"]
    return float(np.sum(np.hypot(np.diff(n), np.diff(e)))) if n.size > 1 else 0.0


def with_sonar(scenario: Scenario, controller: str) -> Scenario:
    """Every run carries the sonar ring; only the vehicle column steers by it.

    The baselines probe the true world themselves, so the vehicle's own avoidance is off
    (OA_TYPE 0) under them: they are driven through exactly the same vehicle otherwise.
    """
    if scenario.sonar is None:
        scenario = replace(scenario, sonar=default_sonar(scenario.model))
    if controller != "vehicle":
        scenario = replace(scenario, params={**scenario.params, "OA_TYPE": 0.0})
    return scenario


def drive(scenario: Scenario, controller: str) -> Outcome:
    sim = LockstepRun(with_sonar(scenario, controller))
    vehicle = sim.vehicle
    if controller != "vehicle":
        kind = StopAndWait if controller == "stop-and-wait" else BendyRuler
        baseline = kind(vehicle, sim.board, scenario.world)
        # Instance attribute over the method: the runner calls vehicle.step(now).
        setattr(vehicle, "step", baseline.wrap(vehicle.step))  # noqa: B010
    log = sim.run()
    last_n, last_e = log.planned_ne_m[-1]
    final = math.hypot(float(log["true_n_m"][-1]) - last_n, float(log["true_e_m"][-1]) - last_e)
    arrived_m = vehicle.params["WP_RADIUS"] + GPS_ALLOWANCE_M
    return Outcome(
        completed=log.completed and final <= arrived_m,
        collisions=log.collisions,
        path_length_m=_path_length(log),
        duration_s=log.duration_s,
    )


@dataclass(frozen=True, slots=True, kw_only=True)
class Row:
    frame: str
    controller: str
    runs: int
    completed_pct: float
    collisions: int
    worlds_hit: int
    median_extra_pct: float


def vehicle_avoidance(scenario: Scenario) -> str:
    """Whether the Vehicle the runner builds for ``scenario`` avoids obstacles, and why not."""
    if importlib.util.find_spec("autopilot.avoidance") is None:
        return "unavailable (no autopilot/avoidance.py)"
    vehicle = LockstepRun(with_sonar(scenario, "vehicle")).vehicle
    if getattr(vehicle, "avoidance", None) is None:
        return "unavailable (the runner builds the vehicle without a sonar ring)"
    names = [p for p in default_store().as_dict() if p.startswith(("OA_", "AVOID_"))]
    return f"active ({len(names)} OA_/AVOID_ parameters)"


def frames() -> dict[str, VehicleModel]:
    return {"differential": DifferentialDrive(), "ackermann": Ackermann()}


def world_scenario(
    empty: Scenario, free: Outcome, seed: int, obstacles_per_100m: float = OBSTACLES_PER_100M
) -> Scenario:
    """``empty`` in generated world ``seed`` (also its sensor-noise seed), with a time
    limit of twice the obstacle-free run's time plus 30 s."""
    path = mission_path_ne(empty.mission, empty.home)
    length = float(sum(math.dist(a, b) for a, b in itertools.pairwise(path)))
    config = WorldGenConfig(count=max(1, round(obstacles_per_100m * length / 100.0)))
    world = generate_world_for_mission(empty.mission, empty.home, seed, config)
    return replace(empty, world=world, time_limit_s=2.0 * free.duration_s + 30.0, seed=seed)


def extra_path_pct(outcome: Outcome, free: Outcome) -> float:
    return 100.0 * (outcome.path_length_m / free.path_length_m - 1.0)


#: The obstacle-free runs a worker has driven, by what they depend on.
_FREE: dict[str, Outcome] = {}


def check_runner_value(key: str, value: object) -> None:
    """A ``runner.*`` value :func:`campaign_run` takes, or ValueError (one line)."""
    if key == "runner.controller":
        if value not in CONTROLLERS:
            raise ValueError(f"{value!r} is not one of {', '.join(CONTROLLERS)}")
    elif key == "runner.obstacles_per_100m":
        if isinstance(value, bool) or not isinstance(value, int | float) or not value > 0:
            raise ValueError(f"must be a positive number, got {value!r}")
    else:
        raise ValueError(
            "the avoidance bench's keys are runner.controller and runner.obstacles_per_100m"
        )


def campaign_run(scenario: Scenario, spec: Mapping[str, Any]) -> dict[str, Any]:
    """A campaign runner (``[campaign] runner = "bench.avoidance:campaign_run"``).

    One cell of the bench's table: the campaign's scenario (its frame, sensors,
    parameters) emptied of obstacles, in generated world ``replicate`` (the bench's
    worlds 0…N-1 are a campaign's ``runs = N``), driven by ``runner.controller``
    (``vehicle``, the default, ``stop-and-wait`` or ``bendy-ruler``) with
    ``runner.obstacles_per_100m`` (default :data:`OBSTACLES_PER_100M`). The metrics
    are the bench's: completed, collisions, path length, extra path against the
    obstacle-free run (seed 0, driven once per worker and scenario), time.
    """
    values = {**spec["set"], **spec["point"], **spec["draws"]}
    controller = values.get("runner.controller", "vehicle")
    density = values.get("runner.obstacles_per_100m", OBSTACLES_PER_100M)
    for key, value in (("runner.controller", controller), ("runner.obstacles_per_100m", density)):
        try:
            check_runner_value(key, value)
        except ValueError as exc:
            raise ValueError(f"{key}: {exc}") from None
    empty = replace(scenario, world=World(), seed=0)
    own = {k: v for k, v in values.items() if not k.startswith("runner.")}
    key = json.dumps([spec["scenario_sha256"], own], sort_keys=True)
    free = _FREE.get(key)
    if free is None:
        free = _FREE[key] = drive(empty, "vehicle")
    outcome = drive(world_scenario(empty, free, int(spec["replicate"]), float(density)), controller)
    ok = outcome.completed and outcome.collisions == 0
    return {
        "completed": outcome.completed,
        "collisions": outcome.collisions,
        "path_length_m": outcome.path_length_m,
        "free_path_length_m": free.path_length_m,
        "extra_path_pct": extra_path_pct(outcome, free) if ok else math.nan,
        "duration_s": outcome.duration_s,
    }


def run(
    worlds: int,
    scenario_name: str = DEFAULT_SCENARIO,
    controllers: Sequence[str] = CONTROLLERS,
    obstacles_per_100m: float = OBSTACLES_PER_100M,
) -> list[Row]:
    base = load_scenario(bundled()[scenario_name])
    base = replace(base, profile=PROFILES["consumer"], world=World())
    rows: list[Row] = []
    for frame, model in frames().items():
        empty = replace(base, model=model, seed=0)
        free = drive(empty, "vehicle")
        results: dict[str, list[Outcome]] = {c: [] for c in controllers}
        for seed in range(worlds):
            scenario = world_scenario(empty, free, seed, obstacles_per_100m)
            for controller in controllers:
                results[controller].append(drive(scenario, controller))
        for controller, outcomes in results.items():
            done = [o for o in outcomes if o.completed and o.collisions == 0]
            extra = [extra_path_pct(o, free) for o in done]
            rows.append(
                Row(
                    frame=frame,
                    controller=controller,
                    runs=len(outcomes),
                    completed_pct=100.0 * sum(o.completed for o in outcomes) / len(outcomes),
                    collisions=sum(o.collisions for o in outcomes),
                    worlds_hit=sum(o.collisions > 0 for o in outcomes),
                    median_extra_pct=statistics.median(extra) if extra else math.nan,
                )
            )
    return rows


#: ``--workers``'s default: on 2 cores, 4 worlds ran 1.6 to 1.8 times as fast on a
#: LocalCluster of 2 workers as in a plain loop (its start is seconds of minutes).
DEFAULT_WORKERS = 2
#: The campaign of this bench (``rover campaign bench/campaigns/avoidance.toml``).
CAMPAIGN = Path(__file__).resolve().parent / "campaigns" / "avoidance.toml"


def run_on_cluster(
    worlds: int,
    workers: int,
    scenario_name: str = DEFAULT_SCENARIO,
    controllers: Sequence[str] = CONTROLLERS,
) -> list[Row]:
    """:func:`run`'s table from :data:`CAMPAIGN` on a LocalCluster of ``workers``: the
    same drives (:func:`campaign_run`), each a run of the campaign."""
    from campaign.local import load_with, run_rows

    campaign = load_with(
        CAMPAIGN,
        {"runs": worlds, "scenarios": [scenario_name]},
        {"runner.controller": list(controllers)},
    )
    (results,) = run_rows([campaign], workers)
    failed = [r for r in results if r["status"] != "ok"]
    if failed:
        raise RuntimeError(f"{len(failed)} run(s) failed, the first: {failed[0]['error']}")
    rows: list[Row] = []
    for frame in frames():
        for controller in controllers:
            cell = [
                r
                for r in results
                if r["vehicle.frame"] == frame and r["runner.controller"] == controller
            ]
            extra = [
                float(r["extra_path_pct"]) for r in cell if not math.isnan(r["extra_path_pct"])
            ]
            rows.append(
                Row(
                    frame=frame,
                    controller=controller,
                    runs=len(cell),
                    completed_pct=100.0 * sum(bool(r["completed"]) for r in cell) / len(cell),
                    collisions=sum(int(r["collisions"]) for r in cell),
                    worlds_hit=sum(int(r["collisions"]) > 0 for r in cell),
                    median_extra_pct=statistics.median(extra) if extra else math.nan,
                )
            )
    return rows


def report(rows: Sequence[Row]) -> list[str]:
    lines = [
        f"{'frame':<14}{'controller':<15}{'runs':>5}{'completed':>11}{'collisions':>12}"
        f"{'worlds hit':>12}{'median extra path':>19}",
    ]
    for r in rows:
        extra = "n/a" if math.isnan(r.median_extra_pct) else f"{r.median_extra_pct:.1f} %"
        lines.append(
            f"{r.frame:<14}{r.controller:<15}{r.runs:>5}{r.completed_pct:>9.1f} %"
            f"{r.collisions:>12}{r.worlds_hit:>12}{extra:>19}"
        )
    by_key = {(r.frame, r.controller): r for r in rows}
    for frame in dict.fromkeys(r.frame for r in rows):
        ours = by_key.get((frame, "vehicle"))
        for other in ("stop-and-wait", "bendy-ruler"):
            theirs = by_key.get((frame, other))
            if ours is None or theirs is None:
                continue
            points = ours.completed_pct - theirs.completed_pct
            lines.append(
                f"{frame:<14}vehicle - {other}: completed {points:+.1f} points,"
                f" collisions {ours.collisions - theirs.collisions:+d}"
            )
    lines.append("targets: completed >= 98 %, 0 collisions, median extra path <= 20 %")
    return lines


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--worlds", type=int, default=100, help="generated worlds per frame")
    parser.add_argument("--scenario", default=DEFAULT_SCENARIO, help="bundled scenario name")
    parser.add_argument(
        "--workers",
        type=int,
        default=DEFAULT_WORKERS,
        help="run the drives as the campaign bench/campaigns/avoidance.toml on a Dask "
        f"LocalCluster of N workers (default {DEFAULT_WORKERS}; 0: a plain loop in this "
        "process)",
    )
    args = parser.parse_args(argv)
    if args.worlds < 1:
        parser.error("--worlds must be at least 1")
    if args.workers < 0:
        parser.error("--workers must be 0 (a plain loop) or more")
    base = load_scenario(bundled()[args.scenario])
    print(f"vehicle avoidance: {vehicle_avoidance(replace(base, profile=PROFILES['consumer']))}")
    print(
        f"{args.worlds} generated worlds per frame around the mission of {args.scenario!r}, "
        f"consumer sensors; baselines sense the true world within {SENSE_RANGE_M:g} m"
    )
    if args.workers:
        rows = run_on_cluster(args.worlds, args.workers, args.scenario)
    else:
        rows = run(args.worlds, args.scenario)
    for line in report(rows):
        print(line)


if __name__ == "__main__":
    main()
