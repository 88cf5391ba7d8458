"""The GUIDED watchdog (GUID_TIMEOUT): a streamed setpoint not refreshed in time stops."""

from __future__ import annotations

from dataclasses import dataclass

from autopilot import mavlink_enums as mav
from autopilot.failsafes.action import Action, Do
from autopilot.parameters import ParameterStore, ParamSpec, real_param
from autopilot.records import fast_init

#: The GUIDED watchdog's parameter.
GUIDED_PARAMS: tuple[ParamSpec, ...] = (
    real_param(
        "GUID_TIMEOUT",
        1.0,
        "s",
        0.1,
        10.0,
        "A streamed GUIDED position or velocity not refreshed for this long stops the vehicle.",
    ),
)


@dataclass(frozen=True, slots=True, kw_only=True)
class GuidedWatchdogConfig:
    #: How long (s) a streamed setpoint stands without a refresh.
    timeout_s: float

    @classmethod
    def from_params(cls, params: ParameterStore) -> GuidedWatchdogConfig:
        return cls(timeout_s=params["GUID_TIMEOUT"])


@fast_init
@dataclass(frozen=True, slots=True, kw_only=True)
class GuidedWatchdogInputs:
    #: The vehicle is in GUIDED.
    in_guided: bool


class GuidedWatchdog:
    """A streamed guided target, velocity or heading older than GUID_TIMEOUT stops the
    vehicle until the next one (a WARNING; not a failsafe: it never changes the mode)."""

    def __init__(self, config: GuidedWatchdogConfig) -> None:
        self.config = config
        #: When the streamed setpoint was last refreshed (None: none is streamed).
        self.stream_s: float | None = None

    def configure(self, params: ParameterStore) -> None:
        self.config = GuidedWatchdogConfig.from_params(params)

    def note_setpoint(self, now: float, *, streamed: bool) -> None:
        """A new guided setpoint at ``now``: watched when streamed, else it stands."""
        self.stream_s = now if streamed else None

    def check(self, now: float, inputs: GuidedWatchdogInputs) -> Action | None:
        since = self.stream_s
        if since is None or not inputs.in_guided:
            return None
        if now - since <= self.config.timeout_s:
            return None
        self.stream_s = None
        return Action(
            text="Guided setpoint timeout, stopping", severity=mav.MavSeverity.WARNING, do=Do.STOP
        )
