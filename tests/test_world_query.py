"""``World.clearance_query``: the answer of ``World.clearance``, bit for bit, along a path.

The query sets obstacles far beyond the horizon aside until the footprint has moved far
enough; along random drives through random worlds (near and far obstacles, contact, both
footprint kinds, jumps) every answer must be exactly the one ``World.clearance`` gives.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable

import numpy as np
import pytest

from sitl.world import SET_ASIDE_M, Circle, Footprint, Polygon, World

pytestmark = pytest.mark.slow


def random_world(rng: np.random.Generator, size_m: float, count: int) -> World:
    circles = [
        Circle(
            n_m=float(rng.uniform(-size_m, size_m)),
            e_m=float(rng.uniform(-size_m, size_m)),
            radius_m=float(rng.uniform(0.1, 3.0)),
        )
        for _ in range(count)
    ]
    polygons = []
    for _ in range(count // 2):
        cn, ce = rng.uniform(-size_m, size_m, 2)
        sides = int(rng.integers(3, 7))
        angles = np.sort(rng.uniform(0.0, 2.0 * math.pi, sides))
        radii = rng.uniform(0.5, 4.0, sides)
        points = tuple(
            (float(cn + r * math.cos(a)), float(ce + r * math.sin(a)))
            for a, r in zip(angles, radii, strict=True)
        )
        polygons.append(Polygon(points))
    return World(circles, polygons)


def bits(x: float) -> bytes:
    return struct.pack("d", x)


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize(
    "footprint",
    [
        Footprint(length_m=0.6, width_m=0.45),
        Footprint(length_m=1.2, width_m=0.7, forward_offset_m=0.4),
    ],
    ids=["differential", "ackermann"],
)
def test_a_query_answers_as_the_world_does_along_a_drive(seed: int, footprint: Footprint) -> None:
    rng = np.random.default_rng(seed)
    world = random_world(rng, size_m=50.0, count=40)
    horizon = 10.0
    query = world.clearance_query(footprint, horizon)
    n, e, yaw = 0.0, 0.0, 0.0
    contacts = set_aside = 0
    for step in range(4000):
        if step % 997 == 0:  # a jump, as after a reset: far beyond the set-aside distance
            n, e = (float(v) for v in rng.uniform(-70.0, 70.0, 2))
        yaw += float(rng.normal(0.0, 0.05))
        speed = float(rng.uniform(0.0, 0.2))
        n += speed * math.cos(yaw)
        e += speed * math.sin(yaw)
        expected = world.clearance(footprint, n, e, yaw, horizon)
        got = query(n, e, yaw)
        assert bits(got) == bits(expected), (step, n, e, yaw)
        contacts += expected <= 0.0
        set_aside += len(query._circles) + len(query._polygons) < 40 + 20
    assert contacts > 0, "the drive never touched an obstacle: the test tests too little"
    assert set_aside > 1000, "the query never set an obstacle aside"


def test_an_obstacle_just_inside_the_set_aside_distance_is_kept() -> None:
    footprint = Footprint(length_m=0.6, width_m=0.4)
    horizon = 10.0
    edge = horizon + footprint.half_diagonal_m + SET_ASIDE_M
    world = World([Circle(n_m=edge + 1.0 - 1e-9, e_m=0.0, radius_m=1.0)])
    query = world.clearance_query(footprint, horizon)
    assert query(0.0, 0.0, 0.0) == horizon
    assert len(query._circles) == 1
    # Driving straight at it: answers stay the world's until the obstacle is in reach.
    for i in range(1, 400):
        n = 0.05 * i
        assert bits(query(n, 0.0, 0.0)) == bits(world.clearance(footprint, n, 0.0, 0.0, horizon))


def outcome(ask: Callable[..., float], *args: object) -> object:
    try:
        return bits(ask(*args))
    except ValueError as exc:
        return str(exc)


def test_a_pose_that_is_not_a_number_is_answered_as_the_world_answers_it() -> None:
    world = random_world(np.random.default_rng(9), size_m=20.0, count=6)
    footprint = Footprint(length_m=0.6, width_m=0.4)
    query = world.clearance_query(footprint, 10.0)
    query(0.0, 0.0, 0.0)
    poses = ((math.nan, 0.0, 0.0), (0.0, 0.0, math.nan), (1.0, 1.0, 0.0), (math.inf, 0.0, 0.0))
    for n, e, yaw in poses:
        expected = outcome(world.clearance, footprint, n, e, yaw, 10.0)
        assert outcome(query, n, e, yaw) == expected
