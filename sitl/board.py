"""The simulated board: what the real board does, driven by the simulated world.

:class:`SimulatedBoard` latches setpoints (with its own watchdog), moves the vehicle
through the physics among solid obstacles, counts collisions and reports the sensors',
sonars' and battery's samples; :class:`LinkFaults` and :class:`FaultyWire` cut the wire
to the companion for the failsafe trials. See docs/architecture.md (the simulated board).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from autopilot.geodesy import LocalFrame
from autopilot.messages import (
    ActuatorSetpoint,
    BatterySample,
    SensorSample,
    ThrottleSteeringCommand,
    WheelCommand,
)
from autopilot.vehicle_model import VehicleModel
from sitl.battery import BatteryConfig, SimulatedBattery
from sitl.physics import Kinematics, PhysicsConfig, TruthState
from sitl.sensors import SensorProfile, SensorSuite
from sitl.sonar import SimulatedSonars, SonarConfig
from sitl.world import Footprint, World

#: Clearances beyond this are not resolved (metrics report at most this): what matters
#: is how close the vehicle came, and a shorter horizon skips most obstacles at once.
CLEARANCE_HORIZON_M = 10.0
#: How much further away than where a contact stopped it the vehicle must get to end it.
CONTACT_RELEASE_M = 0.05


@dataclass(slots=True)
class LinkFaults:
    """The state of the wire between the companion and the board (set at any time)."""

    #: The companion hears nothing from the board.
    reports_lost: bool = False
    #: The board hears nothing from the companion.
    commands_lost: bool = False


class SimulatedBoard:
    def __init__(
        self,
        model: VehicleModel,
        world: World,
        frame: LocalFrame,
        profile: SensorProfile,
        rng: np.random.Generator,
        *,
        physics: PhysicsConfig | None = None,
        start_yaw_rad: float = 0.0,
        watchdog_s: float = 0.5,
        sonar: SonarConfig | None = None,
        battery: BatteryConfig | None = None,
    ) -> None:
        self.model = model
        self.world = world
        self.kinematics = Kinematics(model, physics or PhysicsConfig(), rng, yaw_rad=start_yaw_rad)
        self.sensors = SensorSuite(profile, frame, rng, frame.origin.alt_m)
        self.footprint = Footprint.of(model)
        self.watchdog_s = watchdog_s
        self._last_command_s: float | None = None
        self.collisions = 0
        self._in_contact = False
        self._release_above_m = 0.0
        self.watchdog_trips = 0
        self._watchdog_tripped = False
        #: Footprint-to-obstacle distance after the last step (inf in an empty world;
        #: zero or negative when that step made contact and was undone).
        self.last_clearance_m = math.inf
        self._world_empty = world.empty
        self._clearance_query = world.clearance_query(self.footprint, CLEARANCE_HORIZON_M)
        self._clearance_here_m = self.clearance()
        self.battery = SimulatedBattery(battery)
        self.link = LinkFaults()
        self._effort = 0.0
        self.sonars: SimulatedSonars | None = None
        if sonar is not None:
            self.sonars = SimulatedSonars(
                sonar, world, rng.spawn(1)[0], noise_m=profile.sonar_noise_m
            )

    @property
    def time_s(self) -> float:
        return self.kinematics.time_s

    def truth(self) -> TruthState:
        return self.kinematics.truth()

    def apply(self, setpoint: ActuatorSetpoint) -> None:
        if self.link.commands_lost:
            return
        self.kinematics.apply(setpoint)
        self._effort = _effort(setpoint)
        self._last_command_s = self.kinematics.time_s
        self._watchdog_tripped = False

    def advance(self, dt_s: float) -> None:
        """Move the world on by ``dt_s``."""
        k = self.kinematics
        last = self._last_command_s
        if (last is None or k.time_s - last > self.watchdog_s) and not self._watchdog_tripped:
            self._watchdog_tripped = True
            if last is not None:
                self.watchdog_trips += 1
            k.apply(None)
            self._effort = 0.0
        self.battery.drain(self._effort, dt_s)
        n_m, e_m, yaw_rad = k.n_m, k.e_m, k.yaw_rad
        k.step(dt_s)
        if self._world_empty:
            return
        clearance = self._clearance_query(k.n_m, k.e_m, k.yaw_rad)
        self.last_clearance_m = clearance
        if clearance <= 0.0:
            if not self._in_contact:
                self.collisions += 1
                self._in_contact = True
                self._release_above_m = self._clearance_here_m + CONTACT_RELEASE_M
            k.undo_motion(n_m, e_m, yaw_rad)
        else:
            self._clearance_here_m = clearance
            if clearance > self._release_above_m:
                self._in_contact = False

    def clearance(self) -> float:
        """Footprint-to-obstacle distance where the vehicle is now (inf in an empty world)."""
        k = self.kinematics
        if self._world_empty:
            return math.inf
        return self._clearance_query(k.n_m, k.e_m, k.yaw_rad)

    def samples(self) -> list[SensorSample]:
        """The samples due now, the sonars' after the others'; none while reports are lost."""
        out = self.sensors.samples(self.kinematics)
        if self.sonars is not None:
            out.extend(self.sonars.samples(self.kinematics))
        return [] if self.link.reports_lost else out

    def battery_sample(self) -> BatterySample | None:
        """The battery measurement, when one is due."""
        sample = self.battery.sample(self.kinematics.time_s)
        return None if self.link.reports_lost else sample

    def take_texts(self) -> list[tuple[int, str]]:
        """The in-process board has nothing to say: its faults show in its samples."""
        return []


def _effort(setpoint: ActuatorSetpoint) -> float:
    if isinstance(setpoint, WheelCommand):
        return max(abs(setpoint.left_norm), abs(setpoint.right_norm))
    if isinstance(setpoint, ThrottleSteeringCommand):
        return abs(setpoint.throttle_norm)
    return 0.0
