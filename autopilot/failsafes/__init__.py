"""The failsafes the vehicle checks every cycle, one module each, and the types they share.

Each failsafe owns its state and a frozen configuration built by ``from_params``, and
answers ``check(now, inputs)`` with an :class:`Action` (what to do and what to say) or
``None``. :class:`Failsafes` holds one vehicle's, in the order it checks them; the
vehicle takes every action in one place. docs/architecture.md describes each.
"""

from __future__ import annotations

from collections.abc import Iterator

from autopilot.failsafes.action import Action, Do, FailsafeAction
from autopilot.failsafes.battery import BatteryAction, BatteryConfig, BatteryFailsafe, BatteryLevel
from autopilot.failsafes.board_link import BoardLinkConfig, BoardLinkFailsafe
from autopilot.failsafes.dead_reckoning import DeadReckoningConfig, DeadReckoningFailsafe
from autopilot.failsafes.ekf_check import EkfCheck, EkfCheckConfig
from autopilot.failsafes.fence import FenceConfig, FenceFailsafe
from autopilot.failsafes.ground_station import (
    GcsFailsafe,
    GroundStationConfig,
    GroundStationFailsafe,
)
from autopilot.failsafes.guided import GuidedWatchdog, GuidedWatchdogConfig
from autopilot.parameters import ParameterStore

__all__ = [
    "Action",
    "BatteryAction",
    "BatteryFailsafe",
    "BatteryLevel",
    "BoardLinkFailsafe",
    "DeadReckoningFailsafe",
    "Do",
    "EkfCheck",
    "FailsafeAction",
    "Failsafes",
    "FenceFailsafe",
    "GcsFailsafe",
    "GroundStationFailsafe",
    "GuidedWatchdog",
]


class Failsafes:
    """One vehicle's failsafes, in the order :meth:`Vehicle.step` checks them."""

    __slots__ = ("battery", "board", "dead_reckoning", "ekf", "fence", "gcs", "guided")

    def __init__(
        self,
        *,
        board: BoardLinkFailsafe,
        dead_reckoning: DeadReckoningFailsafe,
        ekf: EkfCheck,
        gcs: GroundStationFailsafe,
        fence: FenceFailsafe,
        battery: BatteryFailsafe,
        guided: GuidedWatchdog,
    ) -> None:
        self.board = board
        self.dead_reckoning = dead_reckoning
        self.ekf = ekf
        self.gcs = gcs
        self.fence = fence
        self.battery = battery
        self.guided = guided

    def __iter__(
        self,
    ) -> Iterator[
        BoardLinkFailsafe
        | DeadReckoningFailsafe
        | EkfCheck
        | GroundStationFailsafe
        | FenceFailsafe
        | BatteryFailsafe
        | GuidedWatchdog
    ]:
        """The failsafes in the order they are checked."""
        return iter(
            (
                self.board,
                self.dead_reckoning,
                self.ekf,
                self.gcs,
                self.fence,
                self.battery,
                self.guided,
            )
        )

    @classmethod
    def from_params(cls, params: ParameterStore) -> Failsafes:
        return cls(
            board=BoardLinkFailsafe(BoardLinkConfig.from_params(params)),
            dead_reckoning=DeadReckoningFailsafe(DeadReckoningConfig.from_params(params)),
            ekf=EkfCheck(EkfCheckConfig.from_params(params)),
            gcs=GroundStationFailsafe(GroundStationConfig.from_params(params)),
            fence=FenceFailsafe(FenceConfig.from_params(params)),
            battery=BatteryFailsafe(BatteryConfig.from_params(params)),
            guided=GuidedWatchdog(GuidedWatchdogConfig.from_params(params)),
        )

    def configure(self, params: ParameterStore) -> None:
        """Build every configuration again from ``params`` (their state stays)."""
        for failsafe in self:
            failsafe.configure(params)
