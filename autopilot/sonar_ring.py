"""Where the sonars sit and look: the ring's geometry, shared by the simulator and the autopilot.

A :class:`SonarMount` is one ultrasonic sensor on the body (position, axis, cone,
range); a :class:`SonarRing` is the geometry both the board's simulator and the
companion take, since the board reports only distances. See docs/architecture.md (the sonar
ring's geometry).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

#: HC-SR04: the nearest echo inside about 15° (full angle), from 2 cm.
HC_SR04_CONE_RAD = math.radians(15.0)
HC_SR04_MIN_M = 0.02
#: The practical maximum most rovers configure (the sensor itself claims 4 m).
DEFAULT_MAX_M = 2.0


@dataclass(frozen=True, slots=True, kw_only=True)
class SonarMount:
    sensor_id: int
    forward_m: float
    right_m: float
    yaw_rad: float
    cone_rad: float = HC_SR04_CONE_RAD
    min_m: float = HC_SR04_MIN_M
    max_m: float = DEFAULT_MAX_M

    def __post_init__(self) -> None:
        if not 0 <= self.sensor_id <= 255:
            raise ValueError(f"sonar id {self.sensor_id} outside 0-255")
        numbers = (self.forward_m, self.right_m, self.yaw_rad, self.cone_rad)
        if not all(math.isfinite(v) for v in numbers):
            raise ValueError(f"sonar {self.sensor_id}: position and direction must be finite")
        if not 0.0 < self.cone_rad < math.pi:
            raise ValueError(f"sonar {self.sensor_id}: cone must be in (0, 180) degrees")
        if not 0.0 <= self.min_m < self.max_m or not math.isfinite(self.max_m):
            raise ValueError(f"sonar {self.sensor_id}: range must satisfy 0 <= min < max")

    @property
    def orientation(self) -> int:
        """MAV_SENSOR_ORIENTATION 0-7: the nearest multiple of 45° clockwise from forward."""
        return round(math.degrees(self.yaw_rad) / 45.0) % 8


@dataclass(frozen=True, slots=True, kw_only=True)
class SonarRing:
    mounts: tuple[SonarMount, ...]
    _by_id: dict[int, SonarMount] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        ids = [m.sensor_id for m in self.mounts]
        if len(set(ids)) != len(ids):
            raise ValueError(f"sonar ids must be unique: {ids}")
        # Looked up for every reading: a dict, not a scan (frozen, hence object.__setattr__).
        object.__setattr__(self, "_by_id", {m.sensor_id: m for m in self.mounts})

    def mount(self, sensor_id: int) -> SonarMount | None:
        return self._by_id.get(sensor_id)


def default_ring(length_m: float, width_m: float, max_m: float = DEFAULT_MAX_M) -> SonarRing:
    """Seven sonars on the front half of a ``length_m`` x ``width_m`` body.

    At 0°, ±30° and ±60° on the front bumper and ±90° on the sides at the front
    axle line: the front and both sides covered, as the seed robot's ring.
    """
    half_l, half_w = length_m / 2.0, width_m / 2.0
    front = [
        SonarMount(
            sensor_id=i,
            forward_m=half_l,
            right_m=half_w * math.sin(math.radians(a)) * 0.9,
            yaw_rad=math.radians(a),
            max_m=max_m,
        )
        for i, a in enumerate((-60.0, -30.0, 0.0, 30.0, 60.0))
    ]
    sides = [
        SonarMount(
            sensor_id=5, forward_m=half_l * 0.5, right_m=-half_w, yaw_rad=-math.pi / 2, max_m=max_m
        ),
        SonarMount(
            sensor_id=6, forward_m=half_l * 0.5, right_m=half_w, yaw_rad=math.pi / 2, max_m=max_m
        ),
    ]
    return SonarRing(mounts=(*front, *sides))
