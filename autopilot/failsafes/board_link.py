"""The board-link failsafe: no sensor sample for FS_BOARD_TIMEOUT holds an armed rover."""

from __future__ import annotations

from dataclasses import dataclass

from autopilot.failsafes.action import Action, Do, announce, cleared
from autopilot.parameters import ParameterStore, ParamSpec, real_param
from autopilot.records import fast_init

#: The board-link failsafe's parameter.
BOARD_LINK_PARAMS: tuple[ParamSpec, ...] = (
    real_param(
        "FS_BOARD_TIMEOUT",
        1.0,
        "s",
        0.1,
        10.0,
        "No sensor sample from the board for this long is a failsafe: HOLD while armed.",
    ),
)


@dataclass(frozen=True, slots=True, kw_only=True)
class BoardLinkConfig:
    #: Silence (s) after the last sensor sample that is a lost link.
    timeout_s: float

    @classmethod
    def from_params(cls, params: ParameterStore) -> BoardLinkConfig:
        return cls(timeout_s=params["FS_BOARD_TIMEOUT"])


@fast_init
@dataclass(frozen=True, slots=True, kw_only=True)
class BoardLinkInputs:
    #: When the last sensor sample came (None: the board was never heard).
    last_sample_s: float | None
    armed: bool


class BoardLinkFailsafe:
    """Lost when no sample has come for FS_BOARD_TIMEOUT; HOLD if armed, else only said."""

    def __init__(self, config: BoardLinkConfig) -> None:
        self.config = config
        #: The link is lost (and was announced).
        self.active = False

    def configure(self, params: ParameterStore) -> None:
        self.config = BoardLinkConfig.from_params(params)

    def silent(self, now: float, last_sample_s: float) -> bool:
        """Whether a link last heard at ``last_sample_s`` is lost at ``now``."""
        return now - last_sample_s > self.config.timeout_s

    def check(self, now: float, inputs: BoardLinkInputs) -> Action | None:
        last = inputs.last_sample_s
        if last is None:
            return None  # never connected: the arming check says so
        lost = now - last > self.config.timeout_s
        if lost and not self.active:
            self.active = True
            if inputs.armed:
                return Action(text="Failsafe: board link lost", do=Do.HOLD)
            return announce("Failsafe: board link lost")
        if not lost and self.active:
            self.active = False
            return cleared("Failsafe cleared: board link restored")
        return None
