"""Tracking accuracy with ideal sensors at 2 m/s: look-ahead law vs a pure-pursuit baseline.

Run: ``python -m bench.tracking``. For each frame, on the complementary filter and on
the EKF, both trackers drive ``square_ideal``; printed: the straight-leg cross-track
RMS (target ≤ 0.02 m for both frames) and maximum, and the whole-run RMS. The
baseline and the straight-leg window are in docs/benches.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from autopilot.tracker import LookAheadTracker, Pose2D, TrackerConfig, TrackerOutput
from autopilot.vehicle_model import Ackermann, VehicleModel
from sitl.runner import LockstepRun
from sitl.scenario import Scenario, load_scenario
from sitl.scenarios import bundled

SETTLE_M = 10.0
END_M = 5.0
TARGET_RMS_M = 0.02


class PurePursuit(LookAheadTracker):
    """Pure pursuit on the leg; speed handling inherited from the look-ahead tracker."""

    def __init__(
        self, model: VehicleModel, config: TrackerConfig, lookahead_m: float = 2.0
    ) -> None:
        super().__init__(model, config)
        self.lookahead_m = lookahead_m

    def update(self, pose: Pose2D, dt_s: float) -> TrackerOutput:
        base = super().update(pose, dt_s)  # reference speed, progress and telemetry
        leg = self.leg
        assert leg is not None
        ux, uy = math.cos(base.leg_bearing_rad), math.sin(base.leg_bearing_rad)
        length = math.hypot(leg.dest_n_m - leg.origin_n_m, leg.dest_e_m - leg.origin_e_m)
        s_goal = min(base.along_m + self.lookahead_m, length)
        gn = leg.origin_n_m + s_goal * ux - pose.n_m
        ge = leg.origin_e_m + s_goal * uy - pose.e_m
        if s_goal >= length and math.hypot(gn, ge) < 0.05:
            return replace(base, speed_mps=0.0, yaw_rate_radps=0.0)
        alpha = math.atan2(ge, gn) - pose.yaw_rad
        alpha = (alpha + math.pi) % (2.0 * math.pi) - math.pi
        dist = max(math.hypot(gn, ge), 1e-6)
        v = max(base.speed_mps, 0.0) if abs(alpha) < math.pi / 2 else 0.0
        if v == 0.0 and not isinstance(self.model, Ackermann):
            w = math.copysign(self.model.turn_rate_max_radps, alpha)
        else:
            v = max(v, 0.3)
            w = v * 2.0 * math.sin(alpha) / dist
        v, w = self.model.saturate(v, w)
        return replace(base, speed_mps=v, yaw_rate_radps=w)


@dataclass(frozen=True, slots=True)
class Figures:
    straight_rms_m: float
    straight_max_m: float
    run_rms_m: float
    duration_s: float
    completed: bool


def drive(scenario: Scenario, baseline: bool) -> Figures:
    sim = LockstepRun(scenario)
    vehicle = sim.vehicle
    if baseline:
        vehicle.tracker = PurePursuit(vehicle.model, vehicle.tracker_config())
    log = sim.run()
    # The true position against the active leg, as the runner logs it.
    on_leg = np.isfinite(log["xtrack_m"])
    xt, along, length = (log[c][on_leg] for c in ("xtrack_m", "along_m", "leg_length_m"))
    straight = xt[(along > SETTLE_M) & (along < length - END_M)]
    return Figures(
        straight_rms_m=float(np.sqrt(np.mean(straight**2))),
        straight_max_m=float(np.max(np.abs(straight))),
        run_rms_m=float(np.sqrt(np.mean(xt**2))),
        duration_s=log.duration_s,
        completed=log.completed,
    )


def main() -> None:
    base = load_scenario(bundled()["square_ideal"])
    frames: dict[str, VehicleModel] = {
        "differential": base.model,
        "ackermann": Ackermann(),
    }
    print(
        f"50 m square, ideal sensors, 2 m/s; straight legs: {SETTLE_M:g} m after the start "
        f"to {END_M:g} m before the end"
    )
    print(
        f"{'frame':<13}{'pose from':<15}{'tracker':<15}{'straight RMS':>13}{'straight max':>13}"
        f"{'run RMS':>10}{'time':>8}  done  vs target"
    )
    # The complementary filter is exact on ideal sensors, so it shows the law alone;
    # the EKF (the default) adds its own millimetres.
    sources = {"complementary": 0.0, "ekf": 3.0}
    for name, model in frames.items():
        for source, ekf_type in sources.items():
            scenario = replace(base, model=model, params={**base.params, "AHRS_EKF_TYPE": ekf_type})
            ours = drive(scenario, baseline=False)
            pp = drive(scenario, baseline=True)
            for label, f in (("look-ahead", ours), ("pure pursuit", pp)):
                print(
                    f"{name:<13}{source:<15}{label:<15}{f.straight_rms_m * 1000:>10.2f} mm"
                    f"{f.straight_max_m * 1000:>10.2f} mm{f.run_rms_m:>8.3f} m"
                    f"{f.duration_s:>7.1f}s  {'yes' if f.completed else 'NO ':<4}"
                    f"  {f.straight_rms_m / TARGET_RMS_M:.3f}"
                )
            ratio = pp.straight_rms_m / max(ours.straight_rms_m, 1e-12)
            print(f"{'':<28}pure pursuit / look-ahead straight-leg RMS: {ratio:.1f}x")


if __name__ == "__main__":
    main()
