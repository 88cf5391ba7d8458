"""The board's mounting (``AHRS_ORIENTATION``): ArduPilot's rotations of the IMU and the
compass into the body frame.

A board mounted otherwise than level with its X axis forward reports its samples in
its own axes; :class:`BoardRotation` turns them into the body's (forward, right, down)
as ArduPilot's ``Vector3::rotate`` does: v_body = R v_board, R the rotation of the
option's roll, pitch and yaw (applied as ArduPilot's ``Matrix3::from_euler``). See
docs/estimation.md (the board's mounting).
"""

from __future__ import annotations

import math
from dataclasses import replace

from autopilot.messages import ImuSample, SensorSample

#: ArduPilot's AHRS_ORIENTATION options: number → (its label, roll, pitch, yaw in
#: degrees). 41 (pitch 7°) is not one of its parameter's values, nor are the custom
#: rotations (100-102).
ROTATIONS: dict[int, tuple[str, float, float, float]] = {
    0: ("None", 0.0, 0.0, 0.0),
    1: ("Yaw45", 0.0, 0.0, 45.0),
    2: ("Yaw90", 0.0, 0.0, 90.0),
    3: ("Yaw135", 0.0, 0.0, 135.0),
    4: ("Yaw180", 0.0, 0.0, 180.0),
    5: ("Yaw225", 0.0, 0.0, 225.0),
    6: ("Yaw270", 0.0, 0.0, 270.0),
    7: ("Yaw315", 0.0, 0.0, 315.0),
    8: ("Roll180", 180.0, 0.0, 0.0),
    9: ("Yaw45Roll180", 180.0, 0.0, 45.0),
    10: ("Yaw90Roll180", 180.0, 0.0, 90.0),
    11: ("Yaw135Roll180", 180.0, 0.0, 135.0),
    12: ("Pitch180", 0.0, 180.0, 0.0),
    13: ("Yaw225Roll180", 180.0, 0.0, 225.0),
    14: ("Yaw270Roll180", 180.0, 0.0, 270.0),
    15: ("Yaw315Roll180", 180.0, 0.0, 315.0),
    16: ("Roll90", 90.0, 0.0, 0.0),
    17: ("Yaw45Roll90", 90.0, 0.0, 45.0),
    18: ("Yaw90Roll90", 90.0, 0.0, 90.0),
    19: ("Yaw135Roll90", 90.0, 0.0, 135.0),
    20: ("Roll270", 270.0, 0.0, 0.0),
    21: ("Yaw45Roll270", 270.0, 0.0, 45.0),
    22: ("Yaw90Roll270", 270.0, 0.0, 90.0),
    23: ("Yaw135Roll270", 270.0, 0.0, 135.0),
    24: ("Pitch90", 0.0, 90.0, 0.0),
    25: ("Pitch270", 0.0, 270.0, 0.0),
    26: ("Yaw90Pitch180", 0.0, 180.0, 90.0),
    27: ("Yaw270Pitch180", 0.0, 180.0, 270.0),
    28: ("Pitch90Roll90", 90.0, 90.0, 0.0),
    29: ("Pitch90Roll180", 180.0, 90.0, 0.0),
    30: ("Pitch90Roll270", 270.0, 90.0, 0.0),
    31: ("Pitch180Roll90", 90.0, 180.0, 0.0),
    32: ("Pitch180Roll270", 270.0, 180.0, 0.0),
    33: ("Pitch270Roll90", 90.0, 270.0, 0.0),
    34: ("Pitch270Roll180", 180.0, 270.0, 0.0),
    35: ("Pitch270Roll270", 270.0, 270.0, 0.0),
    36: ("Yaw90Pitch180Roll90", 90.0, 180.0, 90.0),
    37: ("Yaw270Roll90", 90.0, 0.0, 270.0),
    38: ("Yaw293Pitch68Roll180", 90.0, 68.8, 293.3),
    39: ("Pitch315", 0.0, 315.0, 0.0),
    40: ("Pitch315Roll90", 90.0, 315.0, 0.0),
    42: ("Roll45", 45.0, 0.0, 0.0),
    43: ("Roll315", 315.0, 0.0, 0.0),
}


def _cos_sin(degrees: float) -> tuple[float, float]:
    """cos and sin of ``degrees``, exact at the quarter turns (no 6e-17 for 0)."""
    quarter, rest = divmod(degrees, 90.0)
    if rest == 0.0:
        return ((1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0))[int(quarter) % 4]
    a = math.radians(degrees)
    return math.cos(a), math.sin(a)


class BoardRotation:
    """Turns a board's samples into the body frame (one ``AHRS_ORIENTATION`` option)."""

    def __init__(self, number: int) -> None:
        if number not in ROTATIONS:
            raise ValueError(f"AHRS_ORIENTATION {number} is not one of {sorted(ROTATIONS)}")
        self.number = number
        _, roll, pitch, yaw = ROTATIONS[number]
        cr, sr = _cos_sin(roll)
        cp, sp = _cos_sin(pitch)
        cy, sy = _cos_sin(yaw)
        #: R, row by row: the body's axes in the board's.
        self.matrix = (
            (cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy),
            (cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy),
            (-sp, sr * cp, cr * cp),
        )

    def turn(self, x: float, y: float, z: float) -> tuple[float, float, float]:
        """R (x, y, z): a board vector in body axes."""
        (a, b, c), (d, e, f), (g, h, i) = self.matrix
        return a * x + b * y + c * z, d * x + e * y + f * z, g * x + h * y + i * z

    def back(self, x: float, y: float, z: float) -> tuple[float, float, float]:
        """Rᵀ (x, y, z): a body vector in the board's axes (how a board so mounted
        reads it)."""
        (a, b, c), (d, e, f), (g, h, i) = self.matrix
        return a * x + d * y + g * z, b * x + e * y + h * z, c * x + f * y + i * z

    def imu(self, s: ImuSample, *, inverse: bool = False) -> ImuSample:
        """``s``'s gyro, accelerometer and compass in body axes (``inverse``: from body
        axes into the board's)."""
        turn = self.back if inverse else self.turn
        gx, gy, gz = turn(s.gyro_x_radps, s.gyro_y_radps, s.gyro_z_radps)
        ax, ay, az = turn(s.accel_x_mps2, s.accel_y_mps2, s.accel_z_mps2)
        mx, my, mz = turn(s.mag_x_ga, s.mag_y_ga, s.mag_z_ga)
        return replace(
            s,
            gyro_x_radps=gx,
            gyro_y_radps=gy,
            gyro_z_radps=gz,
            accel_x_mps2=ax,
            accel_y_mps2=ay,
            accel_z_mps2=az,
            mag_x_ga=mx,
            mag_y_ga=my,
            mag_z_ga=mz,
        )

    def samples(self, samples: list[SensorSample]) -> list[SensorSample]:
        """``samples`` with every IMU sample in body axes (the others as they are)."""
        imu = self.imu
        return [imu(s) if isinstance(s, ImuSample) else s for s in samples]


def board_rotation(number: float) -> BoardRotation | None:
    """The rotation of ``AHRS_ORIENTATION`` ``number``; None for 0, a board mounted level
    with its X axis forward."""
    if number == 0:
        return None
    return BoardRotation(int(number))
