"""The sonar ring sets far obstacles aside between firings: the readings must be the ones
it gives when it looks at every obstacle at every firing (``SET_ASIDE_M`` infinite)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.messages import RangeSample
from autopilot.vehicle_model import DifferentialDrive
from sitl import sonar as sonar_module
from sitl.physics import TruthState
from sitl.sonar import SimulatedSonars, SonarConfig, default_sonar
from sitl.world import Circle, Polygon, World


def random_world(rng: np.random.Generator) -> World:
    circles = [
        Circle(n_m=float(n), e_m=float(e), radius_m=float(r))
        for n, e, r in zip(
            rng.uniform(-40, 40, 30),
            rng.uniform(-40, 40, 30),
            rng.uniform(0.2, 2.0, 30),
            strict=True,
        )
    ]
    polygons = []
    for cn, ce in rng.uniform(-30, 30, (12, 2)):
        w, h = rng.uniform(0.5, 4.0, 2)
        polygons.append(Polygon(((cn, ce), (cn + w, ce), (cn + w, ce + h), (cn, ce + h))))
    return World(circles, polygons)


def drive(config: SonarConfig, world: World, seed: int) -> list[RangeSample]:
    rng = np.random.default_rng(seed)
    sonars = SimulatedSonars(config, world, np.random.default_rng(100 + seed), noise_m=0.01)
    n = e = yaw = 0.0
    out: list[RangeSample] = []
    for k in range(6000):
        if k % 1500 == 0:
            n, e = (float(v) for v in rng.uniform(-30, 30, 2))
        yaw += float(rng.normal(0.0, 0.05))
        n += 0.04 * math.cos(yaw)
        e += 0.04 * math.sin(yaw)
        truth = TruthState(
            time_s=k * 0.02,
            n_m=n,
            e_m=e,
            yaw_rad=yaw,
            speed_mps=2.0,
            yaw_rate_radps=0.0,
            accel_fwd_mps2=0.0,
            left_wheel_m=0.0,
            right_wheel_m=0.0,
        )
        out.extend(sonars.samples(truth))
    return out


@pytest.mark.parametrize("seed", range(3))
def test_readings_are_those_of_a_ring_that_looks_at_everything(
    seed: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    world = random_world(np.random.default_rng(seed))
    config = default_sonar(DifferentialDrive())
    with monkeypatch.context() as patch:
        patch.setattr(sonar_module, "SET_ASIDE_M", math.inf)
        everything = drive(config, world, seed)
    readings = drive(config, world, seed)
    assert readings == everything
    echoes = sum(r.echo for r in readings)
    assert 100 < echoes < len(readings) - 100, "echoes and open ground both"
