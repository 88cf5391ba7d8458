"""The fence failsafe (FENCE_ENABLE): a breach that starts while armed takes FENCE_ACTION."""

from __future__ import annotations

from dataclasses import dataclass

from autopilot.failsafes.action import Action, Do, cleared
from autopilot.fence import Fence
from autopilot.parameters import ParameterStore, ParamSpec, ParamType, real_param
from autopilot.records import fast_init
from autopilot.tracker import Pose2D

FENCE_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec(
        name="FENCE_ENABLE",
        type=ParamType.INT8,
        default=0,
        units="",
        min=0,
        max=1,
        description="Check the uploaded fence: a breach while armed takes FENCE_ACTION.",
        values=((0, "disabled"), (1, "enabled")),
    ),
    ParamSpec(
        name="FENCE_ACTION",
        type=ParamType.INT8,
        default=1,
        units="",
        min=0,
        max=4,
        description=(
            "What a fence breach does (arming is refused outside the fence whatever it is). "
            "SmartRTL (3, 4) falls back to the next choice without a recorded path."
        ),
        values=(
            (0, "report only"),
            (1, "RTL or HOLD"),
            (2, "HOLD"),
            (3, "SmartRTL or RTL or HOLD"),
            (4, "SmartRTL or HOLD"),
        ),
    ),
    real_param(
        "FENCE_MARGIN",
        2.0,
        "m",
        0.0,
        10.0,
        "Coming this close to leaving an inclusion zone or entering an exclusion zone is a breach.",
    ),
)


#: A breach clears only this far (m) inside the FENCE_MARGIN boundary.
FENCE_CLEAR_M = 1.0


@dataclass(frozen=True, slots=True, kw_only=True)
class FenceConfig:
    enable: bool
    #: How far (m) inside the fence a breach starts.
    margin_m: float
    #: FENCE_ACTION, a :class:`~autopilot.failsafes.action.FailsafeAction` value.
    action: int

    @classmethod
    def from_params(cls, params: ParameterStore) -> FenceConfig:
        return cls(
            enable=bool(params["FENCE_ENABLE"]),
            margin_m=params["FENCE_MARGIN"],
            action=int(params["FENCE_ACTION"]),
        )


@fast_init
@dataclass(frozen=True, slots=True, kw_only=True)
class FenceInputs:
    armed: bool
    #: Where the vehicle is; None while the position is not valid (the verdict stands).
    pose: Pose2D | None


class FenceFailsafe:
    """The breach is tracked armed or not, as ArduPilot does; one that starts while armed
    takes FENCE_ACTION. It ends FENCE_CLEAR_M inside the boundary, so a vehicle stopped on
    it does not breach again at every wobble of the estimate."""

    def __init__(self, config: FenceConfig) -> None:
        self.config = config
        #: The fence uploaded (None: none).
        self.fence: Fence | None = None
        #: Why the vehicle is outside, or None.
        self.breach: str | None = None
        #: The breach was announced (its end is, too).
        self.announced = False

    def configure(self, params: ParameterStore) -> None:
        self.config = FenceConfig.from_params(params)

    def set_fence(self, fence: Fence | None) -> None:
        """Watch ``fence`` (None: no fence); any breach of the old one is forgotten."""
        self.fence = fence
        self.breach = None
        self.announced = False

    @property
    def active(self) -> bool:
        return self.config.enable and self.breach is not None

    def outside(self, pose: Pose2D) -> str | None:
        """Why ``pose`` is outside the fence when one is enabled, else None."""
        fence = self.fence
        if not self.config.enable or fence is None:
            return None
        return fence.breach(pose.n_m, pose.e_m, self.config.margin_m)

    def check(self, now: float, inputs: FenceInputs) -> Action | None:
        fence = self.fence
        if not self.config.enable or fence is None:
            self.breach = None
            self.announced = False
            return None
        pose = inputs.pose
        if pose is None:
            return None  # where we are is unknown: the last verdict stands
        margin = self.config.margin_m
        reason = fence.breach(pose.n_m, pose.e_m, margin)
        # Hysteresis: a vehicle stopped on the line must not breach again at every
        # wobble of the estimate. A breach clears only once well back inside.
        if (
            reason is None
            and self.breach is not None
            and fence.breach(pose.n_m, pose.e_m, margin + FENCE_CLEAR_M) is not None
        ):
            return None
        if reason is None:
            said = self.breach is not None and self.announced
            self.breach = None
            self.announced = False
            return cleared("Fence breach cleared") if said else None
        new = self.breach is None
        self.breach = reason
        if not (new and inputs.armed):
            return None
        self.announced = True
        return Action(text=f"Fence breach: {reason}", do=Do.MODE, mode_action=self.config.action)
