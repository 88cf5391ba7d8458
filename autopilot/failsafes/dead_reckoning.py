"""The dead-reckoning failsafe: no GPS for FS_DR_TIMEOUT (or no heading) in a mode that
needs a position holds the rover."""

from __future__ import annotations

from dataclasses import dataclass

from autopilot.failsafes.action import Action, Do
from autopilot.parameters import ParameterStore
from autopilot.records import fast_init


@dataclass(frozen=True, slots=True, kw_only=True)
class DeadReckoningConfig:
    #: How long (s) a position without GPS is trusted.
    timeout_s: float

    @classmethod
    def from_params(cls, params: ParameterStore) -> DeadReckoningConfig:
        return cls(timeout_s=params["FS_DR_TIMEOUT"])


@fast_init
@dataclass(frozen=True, slots=True, kw_only=True)
class DeadReckoningInputs:
    #: The position is trusted now (see :meth:`DeadReckoningFailsafe.trusts`).
    position_valid: bool
    #: The mode in force needs a position.
    requires_position: bool
    #: Time since GPS was last used (s), for the text.
    gps_age_s: float
    #: The estimator has a heading (a position without one is not trusted either).
    heading_valid: bool = True


class DeadReckoningFailsafe:
    """HOLD once the position is no longer trusted in a mode that needs one. Its end is
    not announced here: the estimator says when it fuses GPS again."""

    def __init__(self, config: DeadReckoningConfig) -> None:
        self.config = config
        self.active = False

    def configure(self, params: ParameterStore) -> None:
        self.config = DeadReckoningConfig.from_params(params)

    def trusts(self, gps_age_s: float) -> bool:
        """Whether a valid estimate ``gps_age_s`` after its last GPS is still trusted."""
        return gps_age_s <= self.config.timeout_s

    def check(self, now: float, inputs: DeadReckoningInputs) -> Action | None:
        if inputs.position_valid:
            self.active = False
            return None
        if self.active or not inputs.requires_position:
            return None
        self.active = True
        if self.trusts(inputs.gps_age_s):
            why = "no heading" if not inputs.heading_valid else "position lost"
        else:
            why = f"no GPS for {inputs.gps_age_s:.0f} s"
        return Action(text=f"Failsafe: {why}", do=Do.HOLD)
