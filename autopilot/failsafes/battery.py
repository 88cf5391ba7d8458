"""The battery failsafe: ArduPilot's AP_BattMonitor levels with Rover's actions."""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

from autopilot.failsafes.action import Action, Do, FailsafeAction, announce
from autopilot.messages import BatterySample
from autopilot.parameters import (
    ParameterStore,
    ParamSpec,
    ParamType,
    enum_param,
    fixed_param,
    int_param,
    real_param,
)
from autopilot.records import fast_init

#: ArduPilot Rover's failsafe actions (FailsafeAction), as the battery failsafe takes them.
_ROVER_FS_ACTIONS = (
    (0, "None"),
    (1, "RTL"),
    (2, "Hold"),
    (3, "SmartRTL"),
    (4, "SmartRTL or Hold"),
    (5, "Terminate"),
)


#: The main battery, as the board measures it.
BATTERY_PARAMS: tuple[ParamSpec, ...] = (
    fixed_param(
        "BATT_MONITOR",
        ParamType.INT8,
        4,
        "",
        "How the main battery is monitored: the board measures pack voltage and current "
        "and reports them (BATTERY_STATUS) with the charge remaining.",
        "the board measures it",
        "Analog Voltage and Current",
    ),
    int_param(
        "BATT_CAPACITY",
        ParamType.INT32,
        5000,
        "mAh",
        0,
        1_000_000,
        "Capacity of the main pack when full (the simulated pack holds 5000 mAh). "
        "The battery failsafe's capacity levels (BATT_LOW_MAH, BATT_CRT_MAH, "
        "BATT_ARM_MAH) count from it, less the charge the board reports drawn.",
    ),
    real_param(
        "BATT_ARM_VOLT",
        0.0,
        "V",
        0.0,
        100.0,
        "Arming is refused while the pack voltage is below this (0: no check).",
    ),
    int_param(
        "BATT_ARM_MAH",
        ParamType.INT32,
        0,
        "mAh",
        0,
        1_000_000,
        "Arming is refused while less than this is left of BATT_CAPACITY (0: no check).",
    ),
    real_param(
        "BATT_LOW_VOLT",
        0.0,
        "V",
        0.0,
        100.0,
        "Low battery: the pack voltage below this for BATT_LOW_TIMER while armed takes "
        "BATT_FS_LOW_ACT (0: off).",
    ),
    real_param(
        "BATT_CRT_VOLT",
        0.0,
        "V",
        0.0,
        100.0,
        "Critical battery: the pack voltage below this for BATT_LOW_TIMER while armed "
        "takes BATT_FS_CRT_ACT (0: off).",
    ),
    int_param(
        "BATT_LOW_TIMER",
        ParamType.INT8,
        10,
        "s",
        0,
        120,
        "How long the voltage must stay below BATT_LOW_VOLT or BATT_CRT_VOLT to count, "
        "so that sag under load is no failsafe (0: voltage never triggers one).",
    ),
    real_param(
        "BATT_LOW_MAH",
        0.0,
        "mAh",
        0.0,
        1_000_000.0,
        "Low battery: less than this left of BATT_CAPACITY while armed takes "
        "BATT_FS_LOW_ACT at once (0: off).",
    ),
    real_param(
        "BATT_CRT_MAH",
        0.0,
        "mAh",
        0.0,
        1_000_000.0,
        "Critical battery: less than this left of BATT_CAPACITY while armed takes "
        "BATT_FS_CRT_ACT at once (0: off).",
    ),
    enum_param(
        "BATT_FS_LOW_ACT",
        ParamType.INT8,
        0,
        "What a low battery does (announced whatever it is). A failsafe level, once "
        "reached, lasts until reboot and refuses arming; an action is taken only if it "
        "ranks at least as high as one already taken (Terminate, Hold, RTL, SmartRTL or "
        "Hold, SmartRTL). SmartRTL falls back to RTL (3) or Hold (4) without a recorded "
        "path; Terminate disarms.",
        _ROVER_FS_ACTIONS,
    ),
    enum_param(
        "BATT_FS_CRT_ACT",
        ParamType.INT8,
        0,
        "What a critical battery does; as BATT_FS_LOW_ACT.",
        _ROVER_FS_ACTIONS,
    ),
)


#: How often the levels are judged (s; AP_BattMonitor: 10 Hz).
BATTERY_CHECK_PERIOD_S = 0.1


class BatteryAction(IntEnum):
    """BATT_FS_LOW_ACT and BATT_FS_CRT_ACT values (ArduPilot Rover's FailsafeAction)."""

    NONE = 0
    RTL = 1
    HOLD = 2
    SMARTRTL = 3
    SMARTRTL_HOLD = 4
    TERMINATE = 5


#: ArduPilot Rover's battery failsafe priorities, highest first: an action is taken
#: only if it ranks at least as high as the last one taken.
BATTERY_ACTION_PRIORITY = (
    BatteryAction.TERMINATE,
    BatteryAction.HOLD,
    BatteryAction.RTL,
    BatteryAction.SMARTRTL_HOLD,
    BatteryAction.SMARTRTL,
    BatteryAction.NONE,
)

#: The mode actions the battery's actions take (Terminate disarms instead).
_MODE_ACTIONS = {
    BatteryAction.NONE: FailsafeAction.NONE,
    BatteryAction.RTL: FailsafeAction.RTL,
    BatteryAction.HOLD: FailsafeAction.HOLD,
    BatteryAction.SMARTRTL: FailsafeAction.SMARTRTL_OR_RTL,
    BatteryAction.SMARTRTL_HOLD: FailsafeAction.SMARTRTL_OR_HOLD,
}


class BatteryLevel(IntEnum):
    """How far the battery failsafe has gone (AP_BattMonitor's Failsafe, in order)."""

    NONE = 0
    LOW = 1
    CRITICAL = 2


@dataclass(frozen=True, slots=True, kw_only=True)
class BatteryConfig:
    """The BATT_* limits; a limit of 0 is off."""

    capacity_mah: float
    low_volt: float
    low_mah: float
    crt_volt: float
    crt_mah: float
    #: How long (s) the voltage must stay below a limit to count.
    low_timer_s: float
    #: BATT_FS_LOW_ACT and BATT_FS_CRT_ACT (:class:`BatteryAction` values).
    low_action: int
    crt_action: int
    #: The arming limits (see :mod:`autopilot.arming`).
    arm_volt: float
    arm_mah: float

    @classmethod
    def from_params(cls, params: ParameterStore) -> BatteryConfig:
        p = params
        return cls(
            capacity_mah=p["BATT_CAPACITY"],
            low_volt=p["BATT_LOW_VOLT"],
            low_mah=p["BATT_LOW_MAH"],
            crt_volt=p["BATT_CRT_VOLT"],
            crt_mah=p["BATT_CRT_MAH"],
            low_timer_s=p["BATT_LOW_TIMER"],
            low_action=int(p["BATT_FS_LOW_ACT"]),
            crt_action=int(p["BATT_FS_CRT_ACT"]),
            arm_volt=p["BATT_ARM_VOLT"],
            arm_mah=p["BATT_ARM_MAH"],
        )


@fast_init
@dataclass(frozen=True, slots=True, kw_only=True)
class BatteryInputs:
    armed: bool


class BatteryFailsafe:
    """From the board's latest measurement, judged only while armed: *critical* is the
    voltage below BATT_CRT_VOLT for longer than BATT_LOW_TIMER or less than BATT_CRT_MAH
    left of BATT_CAPACITY; *low* the same with the LOW limits. A level is announced once
    and lasts until reboot; its action is taken only if it ranks at least as high as the
    one already taken (BATTERY_ACTION_PRIORITY)."""

    def __init__(self, config: BatteryConfig) -> None:
        self.config = config
        #: The latest measurement accepted (None before the first).
        self.sample: BatterySample | None = None
        self.level = BatteryLevel.NONE
        #: The rank in BATTERY_ACTION_PRIORITY of the last action taken.
        self.priority: int | None = None
        #: Since when the voltage has been below the low and the critical limit.
        self.low_volt_since_s: float | None = None
        self.crit_volt_since_s: float | None = None
        #: When the levels were last judged.
        self.checked_s: float | None = None
        #: Measurements refused (a number that is not finite, or negative).
        self.ignored = 0

    def configure(self, params: ParameterStore) -> None:
        self.config = BatteryConfig.from_params(params)

    @property
    def active(self) -> bool:
        return self.level != BatteryLevel.NONE

    def handle(self, sample: BatterySample) -> None:
        """Keep ``sample`` as the latest measurement; a bad one is counted and dropped."""
        numbers = (sample.time_s, sample.voltage_v, sample.current_a, sample.consumed_mah)
        if not all(isinstance(x, int | float) and math.isfinite(x) for x in numbers) or (
            sample.voltage_v < 0.0 or sample.consumed_mah < 0.0
        ):
            self.ignored += 1
            return
        self.sample = sample

    def conditions(self) -> tuple[bool, bool, bool, bool]:
        """(low voltage, low capacity, critical voltage, critical capacity) as measured now."""
        b = self.sample
        if b is None:
            return False, False, False, False
        c = self.config
        volts = b.voltage_v
        left_mah = c.capacity_mah - b.consumed_mah
        # Each limit counts only when set (> 0), and a voltage only when measured (> 0).
        measured = volts > 0.0
        low_volt, crt_volt, low_mah, crt_mah = c.low_volt, c.crt_volt, c.low_mah, c.crt_mah
        return (
            measured and low_volt > 0.0 and volts < low_volt,
            low_mah > 0.0 and left_mah < low_mah,
            measured and crt_volt > 0.0 and volts < crt_volt,
            crt_mah > 0.0 and left_mah < crt_mah,
        )

    def check(self, now: float, inputs: BatteryInputs) -> Action | None:
        b = self.sample
        if not inputs.armed or b is None:
            # ArduPilot judges (and times) the levels only while armed.
            self.low_volt_since_s = self.crit_volt_since_s = None
            return None
        checked = self.checked_s
        if checked is not None and 0.0 <= now - checked < BATTERY_CHECK_PERIOD_S:
            return None
        self.checked_s = now
        low_v, low_c, crit_v, crit_c = self.conditions()
        timer_s = self.config.low_timer_s
        self.crit_volt_since_s, crit_v_long = _below(self.crit_volt_since_s, crit_v, now, timer_s)
        self.low_volt_since_s, low_v_long = _below(self.low_volt_since_s, low_v, now, timer_s)
        if crit_v_long or crit_c:
            level = BatteryLevel.CRITICAL
        elif low_v_long or low_c:
            level = BatteryLevel.LOW
        else:
            return None
        if level <= self.level:
            return None
        self.level = level
        critical = level == BatteryLevel.CRITICAL
        action = BatteryAction(self.config.crt_action if critical else self.config.low_action)
        text = (
            f"Battery 1 is {'critical' if critical else 'low'} {b.voltage_v:.2f}V "
            f"used {b.consumed_mah:.0f} mAh"
        )
        priority = BATTERY_ACTION_PRIORITY.index(action)
        if self.priority is not None and priority > self.priority:
            return announce(text)  # a higher-ranked action was taken already
        self.priority = priority
        if action == BatteryAction.TERMINATE:
            return Action(text=text, do=Do.DISARM)
        return Action(text=text, do=Do.MODE, mode_action=_MODE_ACTIONS[action])


def _below(
    since_s: float | None, below: bool, now: float, timer_s: float
) -> tuple[float | None, bool]:
    """How long a voltage has been below its limit: (since when, or None when it is not;
    whether that lasted beyond the timer, when the timer is set: > 0)."""
    if not below:
        return None, False
    if since_s is None:
        return now, False
    return since_s, timer_s > 0.0 and now - since_s > timer_s
