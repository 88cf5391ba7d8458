"""The ArduPilot Rover parameters ground stations expect and this vehicle does not use.

QGroundControl's Rover setup pages read them and report "missing parameters" without
them; each says plainly whether it does anything here, and none is read by the vehicle.
"""

from __future__ import annotations

from autopilot.modes import ROVER_MODE_NAMES
from autopilot.parameters import (
    ParamSpec,
    ParamType,
    enum_param,
    fixed_param,
    int_param,
    real_param,
)

_NO_EFFECT = "Accepted for ground-station compatibility; no effect on this vehicle"
_NO_RC = f"{_NO_EFFECT}: it has no RC receiver."
_OFF_ON = ((0, "Disabled"), (1, "Enabled"))


#: What ArduPilot's SITL starts with (``Tools/autotest/default_params/rover.parm``) instead
#: of the firmware defaults: a simulated (or factory-set) board has nothing to calibrate,
#: and QGroundControl takes RC1-4 at 1100/1900 and three zero accelerometer offsets for
#: "never calibrated" and opens its setup view at every connection.
SITL_RC_MIN_PWM = 1000
SITL_RC_MAX_PWM = 2000
SITL_ACCEL_OFFSET_MPS2 = 0.001


def _rc_channel(n: int) -> tuple[ParamSpec, ...]:
    """RCn_MIN/TRIM/MAX/REVERSED as ArduPilot's RC_Channel declares them (SITL's range)."""
    low, high = SITL_RC_MIN_PWM, SITL_RC_MAX_PWM
    return (
        int_param(f"RC{n}_MIN", ParamType.INT16, low, "PWM", 800, 2200, f"RC{n} minimum. {_NO_RC}"),
        int_param(f"RC{n}_TRIM", ParamType.INT16, 1500, "PWM", 800, 2200, f"RC{n} trim. {_NO_RC}"),
        int_param(
            f"RC{n}_MAX", ParamType.INT16, high, "PWM", 800, 2200, f"RC{n} maximum. {_NO_RC}"
        ),
        enum_param(
            f"RC{n}_REVERSED",
            ParamType.INT8,
            0,
            f"RC{n} reversed. {_NO_RC}",
            ((0, "Normal"), (1, "Reversed")),
        ),
    )


def _compass(suffix: str, index: str) -> tuple[ParamSpec, ...]:
    """COMPASS_DEV_ID, COMPASS_USE and the offsets of ArduPilot compass ``index``."""
    return (
        fixed_param(
            f"COMPASS_DEV_ID{suffix}",
            ParamType.INT32,
            0,
            "",
            f"ArduPilot's device id of compass {index}, set by its driver (0: none). The "
            "board's magnetometer reaches the estimator in its sensor samples, through no "
            "ArduPilot compass driver.",
            "no compass driver",
        ),
        enum_param(
            f"COMPASS_USE{suffix}",
            ParamType.INT8,
            1,
            f"Use compass {index} for yaw. {_NO_EFFECT}: EK3_SRC1_YAW chooses the heading source.",
            _OFF_ON,
        ),
        *(
            real_param(
                f"COMPASS_OFS{suffix}_{axis}",
                0.0,
                "mGauss",
                -400.0,
                400.0,
                f"Compass {index} {axis} offset. {_NO_EFFECT}: offsets are not applied.",
            )
            for axis in "XYZ"
        ),
    )


#: What QGroundControl's ArduPilot Rover setup pages read (Frame, Radio, Flight Modes,
#: Sensors, Power, Safety) and this vehicle does not use, so that QGroundControl
#: reports no missing parameter and its pages show ArduPilot's values. Fixed where
#: accepting another value would promise behaviour the vehicle does not have.
GCS_COMPAT_PARAMS: tuple[ParamSpec, ...] = (
    # Safety page.
    fixed_param(
        "ARMING_CHECK",
        ParamType.INT32,
        1,
        "",
        "ArduPilot arming-check bitmask; 1 is all checks. This vehicle always runs all of "
        "its arming checks (a forced arm skips them).",
        "all checks always run",
        "All",
    ),
    enum_param(
        "FS_THR_ENABLE",
        ParamType.INT8,
        1,
        f"Throttle (RC loss) failsafe. {_NO_RC}",
        ((0, "Disabled"), (1, "Enabled"), (2, "Enabled Continue with Mission in Auto")),
    ),
    int_param(
        "FS_THR_VALUE",
        ParamType.INT16,
        910,
        "",
        910,
        1100,
        f"Throttle PWM below which the throttle failsafe triggers. {_NO_RC}",
    ),
    fixed_param(
        "FS_CRASH_CHECK",
        ParamType.INT8,
        0,
        "",
        "What a detected crash does.",
        "no crash detection",
        "Disabled",
    ),
    # Flight Modes page (the mode switch).
    int_param(
        "MODE_CH",
        ParamType.INT8,
        8,
        "",
        0,
        16,
        f"RC channel of the mode switch. {_NO_RC}",
    ),
    *(
        enum_param(
            f"MODE{n}",
            ParamType.INT8,
            0,
            f"Mode for position {n} of the RC mode switch. {_NO_RC}",
            ROVER_MODE_NAMES,
        )
        for n in range(1, 7)
    ),
    *(
        int_param(
            f"RC{n}_OPTION",
            ParamType.INT16,
            0,
            "",
            0,
            307,
            f"Function of RC channel {n} (0: do nothing). {_NO_RC}",
        )
        for n in range(6, 17)
    ),
    # Radio page: the stick channels and their calibration.
    *(
        int_param(
            f"RCMAP_{axis}",
            ParamType.INT8,
            channel,
            "",
            1,
            16,
            f"RC channel of the {axis.lower()} input. {_NO_RC}",
        )
        for axis, channel in (("ROLL", 1), ("PITCH", 2), ("THROTTLE", 3), ("YAW", 4))
    ),
    *(spec for n in range(1, 5) for spec in _rc_channel(n)),
    # Sensors page (AHRS_ORIENTATION, which it also shows, is the estimator's).
    *_compass("", "1"),
    *_compass("2", "2"),
    *_compass("3", "3"),
    *(
        real_param(
            f"INS_ACCOFFS_{axis}",
            SITL_ACCEL_OFFSET_MPS2,
            "m/s/s",
            -3.5,
            3.5,
            f"Accelerometer {axis} offset. {_NO_EFFECT}: offsets are not applied.",
        )
        for axis in "XYZ"
    ),
    # Power page: how the battery monitor is wired (the board measures it).
    int_param(
        "BATT_VOLT_PIN",
        ParamType.INT8,
        -1,
        "",
        -1,
        127,
        f"Analog pin of the voltage sensor (-1: none). {_NO_EFFECT}: the board scales its "
        "own readings.",
    ),
    int_param(
        "BATT_CURR_PIN",
        ParamType.INT8,
        -1,
        "",
        -1,
        127,
        f"Analog pin of the current sensor (-1: none). {_NO_EFFECT}: the board scales its "
        "own readings.",
    ),
    real_param(
        "BATT_VOLT_MULT",
        10.1,
        "",
        0.0,
        1000.0,
        f"Voltage sensor multiplier. {_NO_EFFECT}: the board scales its own readings.",
    ),
    real_param(
        "BATT_AMP_PERVLT",
        17.0,
        "A/V",
        0.0,
        1000.0,
        f"Current sensor amps per volt. {_NO_EFFECT}: the board scales its own readings.",
    ),
    real_param(
        "BATT_AMP_OFFSET",
        0.0,
        "V",
        -10.0,
        10.0,
        f"Current sensor offset. {_NO_EFFECT}: the board scales its own readings.",
    ),
)
