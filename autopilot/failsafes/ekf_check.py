"""The EKF failsafe (FS_EKF_ACTION), as ArduPilot Rover's ekf_check."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from autopilot.failsafes.action import Action, Do, announce, cleared
from autopilot.parameters import ParameterStore, ParamSpec, ParamType, real_param
from autopilot.records import fast_init

#: The EKF check's parameters (ArduPilot Rover's ekf_check).
EKF_CHECK_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec(
        name="FS_EKF_ACTION",
        type=ParamType.INT8,
        default=1,
        units="",
        min=0,
        max=2,
        description=(
            "EKF failsafe: while armed, two of the estimator's position, velocity and "
            "heading test ratios at FS_EKF_THRESH or above for a second (ArduPilot's "
            "count, up at 10 Hz while over, down while not) is announced, and HOLD "
            "in a mode that needs a position."
        ),
        values=((0, "disabled"), (1, "HOLD"), (2, "report only")),
    ),
    real_param(
        "FS_EKF_THRESH",
        0.8,
        "",
        0.1,
        10.0,
        "Test ratio at which the EKF failsafe counts a measurement kind as bad "
        "(0.6 strict, 0.8 default, 1.0 relaxed).",
    ),
)


#: The count runs at this period (s) and fires at EKF_CHECK_COUNT (a second).
EKF_CHECK_PERIOD_S = 0.1
EKF_CHECK_COUNT = 10


@dataclass(frozen=True, slots=True, kw_only=True)
class EkfCheckConfig:
    #: FS_EKF_ACTION: 0 off, 1 HOLD (in a mode that needs a position), 2 only announced.
    action: int
    #: A test ratio at or above this counts as bad.
    threshold: float

    @classmethod
    def from_params(cls, params: ParameterStore) -> EkfCheckConfig:
        return cls(action=int(params["FS_EKF_ACTION"]), threshold=params["FS_EKF_THRESH"])


@fast_init
@dataclass(frozen=True, slots=True, kw_only=True)
class EkfCheckInputs:
    armed: bool
    requires_position: bool
    #: The estimator's (position, velocity, heading) test ratios; NaN counts as good.
    test_ratios: Iterable[float]


class EkfCheck:
    """While armed, at 10 Hz, a count goes up while two test ratios are at the threshold
    or above and down while not; the failsafe starts at EKF_CHECK_COUNT, ends at 0."""

    def __init__(self, config: EkfCheckConfig) -> None:
        self.config = config
        self.count = 0
        #: When the count is next due (None: at once).
        self.due_s: float | None = None
        self.active = False

    def configure(self, params: ParameterStore) -> None:
        self.config = EkfCheckConfig.from_params(params)

    def check(self, now: float, inputs: EkfCheckInputs) -> Action | None:
        action = self.config.action
        if action == 0 or not inputs.armed:
            self.count = 0
            self.due_s = None
            if self.active:
                self.active = False
                return cleared("EKF failsafe cleared")
            return None
        due = self.due_s
        if due is not None and now < due - 1e-9:
            return None
        self.due_s = now + EKF_CHECK_PERIOD_S
        threshold = self.config.threshold
        over = 0
        for r in inputs.test_ratios:
            if r >= threshold:  # NaN: not
                over += 1
        if over >= 2:
            self.count = min(EKF_CHECK_COUNT, self.count + 1)
        else:
            self.count = max(0, self.count - 1)
        if not self.active and self.count >= EKF_CHECK_COUNT:
            self.active = True
            if action == 1 and inputs.requires_position:
                return Action(text="EKF failsafe", do=Do.HOLD)
            return announce("EKF failsafe")
        if self.active and self.count == 0:
            self.active = False
            return cleared("EKF failsafe cleared")
        return None
