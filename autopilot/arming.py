"""The pre-arm checks: the first reason (``PreArm: ...`` without the prefix) a vehicle
must not be armed now, in ArduPilot's order and words where it has them."""

from __future__ import annotations

from autopilot.estimator import PoseEstimator
from autopilot.failsafes.battery import BatteryFailsafe, BatteryLevel
from autopilot.failsafes.board_link import BoardLinkFailsafe
from autopilot.failsafes.fence import FenceFailsafe
from autopilot.messages import GpsFixType
from autopilot.mission import Mission
from autopilot.modes import Mode, ModeNumber


class ArmingRefusedError(Exception):
    """Arming was refused; the message is the ``PreArm: …`` text for the pilot."""


def prearm_failure(
    now: float,
    *,
    storage_fault: str | None,
    last_sample_s: float | None,
    board: BoardLinkFailsafe,
    mode: Mode,
    estimator: PoseEstimator,
    position_valid: bool,
    mission: Mission,
    fence: FenceFailsafe,
    battery: BatteryFailsafe,
) -> str | None:
    """The first failing arming check at ``now``, or ``None`` when all pass.

    ``storage_fault`` is why the vehicle's state could not be stored (a vehicle that
    cannot remember its changes is not armed), ``last_sample_s`` when the board last
    sent a sample, ``position_valid`` whether the vehicle trusts its position.
    """
    if storage_fault is not None:
        return f"Storage failed: {storage_fault}"
    if last_sample_s is None:
        return "Board not connected"
    if board.silent(now, last_sample_s):
        return "Board link lost"
    if not mode.allows_arming:
        return "Mode not armable"  # ArduPilot's words (RTL, SMART_RTL)
    gps = estimator.last_gps
    if gps is None or gps.fix_type < GpsFixType.FIX_3D:
        return "GPS: no 3D fix"
    # The estimator's own reason first: it says what is missing.
    problem = estimator.health(now).problem()
    if problem is not None:
        return problem
    if not position_valid:
        return "Position estimate not ready"
    if mode.number == ModeNumber.AUTO and not mission.has_nav_items():
        return "Mission has no navigation items"
    if fence.fence is not None and fence.config.enable:
        reason = fence.outside(estimator.pose)
        if reason is not None:
            return f"Fence breached: {reason}"
    return battery_prearm_failure(battery)


def battery_prearm_failure(battery: BatteryFailsafe) -> str | None:
    """AP_BattMonitor's arming checks, in its order."""
    c = battery.config
    if battery.level != BatteryLevel.NONE:
        return "Battery failsafe"
    b = battery.sample
    if b is not None:
        if c.arm_volt > 0.0 and b.voltage_v < c.arm_volt:
            return "Battery 1 below minimum arming voltage"
        left_mah = c.capacity_mah - b.consumed_mah
        if c.arm_mah > 0 and left_mah < c.arm_mah:
            return "Battery 1 below minimum arming capacity"
        names = (
            "low voltage failsafe",
            "low capacity failsafe",
            "critical voltage failsafe",
            "critical capacity failsafe",
        )
        for name, on in zip(names, battery.conditions(), strict=True):
            if on:
                return f"Battery 1 {name}"
    if 0.0 < c.low_mah < c.crt_mah:
        return "Battery 1 capacity failsafe critical > low"
    if 0.0 < c.low_volt < c.crt_volt:
        return "Battery 1 voltage failsafe critical > low"
    return None
