"""The seed report's angle/bias Kalman filter (section V.B), as a pure class.

:class:`AngleBiasKalman` (configured by :class:`AngleBiasConfig`) integrates a gyro rate
into an angle and corrects it with an absolute angle, estimating the gyro's bias; it is
the textbook linear Kalman filter (the tests check it against filterpy's). Plain floats,
no I/O, no clock. The model, the covariance update and the invariants are in
docs/estimation.md (the seed's angle/bias filter).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from autopilot.parameters import ParameterStore

_isfinite = math.isfinite


def _wrap_deg(angle_deg: float) -> float:
    """``angle_deg`` wrapped into [-180, 180)."""
    if -180.0 <= angle_deg < 180.0 or not _isfinite(angle_deg):
        # A non-finite value passes through, for update's finiteness check to reject.
        return angle_deg
    # IEEE remainder is exact (x − 360·n, n the nearest integer to x/360), so no
    # rounding can push the result out of range; only +180 itself needs moving.
    wrapped = math.remainder(angle_deg, 360.0)
    return -180.0 if wrapped == 180.0 else wrapped


@dataclass(frozen=True, slots=True, kw_only=True)
class AngleBiasConfig:
    """Noise parameters of :class:`AngleBiasKalman` (the report's values by default).

    Parameters
    ----------
    q_angle : float
        Process noise of the angle per second, Q_angle (deg²/s); Q₀₀ = q_angle·dt.
    q_bias : float
        Process noise of the gyro bias per second, Q_bias ((deg/s)²/s);
        Q₁₁ = q_bias·dt.
    r_measure : float
        Variance of the angle measurement, R_measure (deg²).
    """

    q_angle: float = 0.001
    q_bias: float = 0.0001
    r_measure: float = 0.11

    def __post_init__(self) -> None:
        for name, value in (("q_angle", self.q_angle), ("q_bias", self.q_bias)):
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
        if not (math.isfinite(self.r_measure) and self.r_measure > 0.0):
            raise ValueError(f"r_measure must be finite and > 0, got {self.r_measure!r}")

    @classmethod
    def from_params(cls, store: ParameterStore) -> AngleBiasConfig:
        """SEED_Q_ANGLE, SEED_Q_BIAS and SEED_R_MEASURE from ``store``."""
        return cls(
            q_angle=store["SEED_Q_ANGLE"],
            q_bias=store["SEED_Q_BIAS"],
            r_measure=store["SEED_R_MEASURE"],
        )


class AngleBiasKalman:
    """Angle and gyro-bias estimate from a rate and an angle measurement.

    Parameters
    ----------
    config : AngleBiasConfig, optional
        Noise parameters; the report's values when omitted.
    wrap : bool
        Treat the angle as a heading: wrap the innovation and the angle into
        [-180, 180).

    Attributes
    ----------
    angle_deg : float
        Estimated angle, x₀ (deg).
    bias_degps : float
        Estimated gyro bias, x₁ (deg/s).
    rate_degps : float
        The last rate less the bias estimated before that update (deg/s), as
        TKJ's ``getRate``; 0 before the first update.
    P : tuple of tuple of float
        A copy of the 2×2 state covariance (deg², deg²/s; (deg/s)²).
    rejected : int
        Number of updates refused (non-finite input, dt ≤ 0, overflow).
    """

    __slots__ = (
        "_angle",
        "_bias",
        "_p00",
        "_p01",
        "_p10",
        "_p11",
        "_q_angle",
        "_q_bias",
        "_r_measure",
        "_rate",
        "_rejected",
        "_wrap",
        "config",
    )

    def __init__(self, config: AngleBiasConfig | None = None, *, wrap: bool = False) -> None:
        self.config = config if config is not None else AngleBiasConfig()
        self._q_angle = self.config.q_angle
        self._q_bias = self.config.q_bias
        self._r_measure = self.config.r_measure
        self._wrap = wrap
        self._angle = 0.0
        self._bias = 0.0
        self._rate = 0.0
        self._p00 = 0.0
        self._p01 = 0.0
        self._p10 = 0.0
        self._p11 = 0.0
        self._rejected = 0

    @property
    def wrap(self) -> bool:
        return self._wrap

    @property
    def angle_deg(self) -> float:
        return self._angle

    @property
    def bias_degps(self) -> float:
        return self._bias

    @property
    def rate_degps(self) -> float:
        return self._rate

    @property
    def P(self) -> tuple[tuple[float, float], tuple[float, float]]:  # noqa: N802 (textbook P)
        return ((self._p00, self._p01), (self._p10, self._p11))

    @property
    def rejected(self) -> int:
        return self._rejected

    def set_angle(self, angle_deg: float) -> None:
        """Set the start angle (deg), as TKJ's ``setAngle``; P and the bias are kept.

        Raises ``ValueError`` for a non-finite angle: this is a set-up call, and
        silently keeping 0 would hide the mistake.
        """
        if not _isfinite(angle_deg):
            raise ValueError(f"angle_deg must be finite, got {angle_deg!r}")
        angle = float(angle_deg)
        self._angle = _wrap_deg(angle) if self._wrap else angle

    def update(self, new_angle_deg: float, new_rate_degps: float, dt_s: float) -> float:
        """Predict with the rate over ``dt_s``, correct with the angle; return the angle.

        This is TKJ's ``getAngle``. ``new_angle_deg`` is z (deg),
        ``new_rate_degps`` is u (deg/s), ``dt_s`` is the step (s).
        """
        if not (
            dt_s > 0.0
            and _isfinite(dt_s)
            and _isfinite(new_angle_deg)
            and _isfinite(new_rate_degps)
        ):
            self._rejected += 1
            return self._angle

        # Predict: x = Fx + Bu, P = FPFᵀ + Q.
        bias = self._bias
        rate = new_rate_degps - bias
        angle = self._angle + dt_s * rate
        p11 = self._p11
        p00 = self._p00 + dt_s * (dt_s * p11 - self._p01 - self._p10 + self._q_angle)
        p01 = self._p01 - dt_s * p11
        p10 = self._p10 - dt_s * p11
        p11 += self._q_bias * dt_s

        # Correct: S = P₀₀ + R, K = P[:, 0]/S; the covariance lines read only
        # the prior P (the temporaries the report's transcription lacks).
        s = p00 + self._r_measure
        k0 = p00 / s
        k1 = p10 / s
        y = new_angle_deg - angle
        wrap = self._wrap
        # The range tests inline _wrap_deg's fast path; a call would cost ~10 % of an update.
        if wrap and not -180.0 <= y < 180.0:
            y = _wrap_deg(y)
        angle += k0 * y
        bias += k1 * y
        if wrap and not -180.0 <= angle < 180.0:
            angle = _wrap_deg(angle)
        n00 = p00 - k0 * p00
        n01 = p01 - k0 * p01
        n10 = p10 - k1 * p00
        n11 = p11 - k1 * p01

        # The correction only shrinks P, and the predicted P is finite when n00 is,
        # so n01, n10, n11 are checked as cheap insurance at the float range's edge.
        if not (
            _isfinite(angle)
            and _isfinite(bias)
            and _isfinite(n00)
            and _isfinite(n01)
            and _isfinite(n10)
            and _isfinite(n11)
        ):
            self._rejected += 1
            return self._angle

        self._angle = angle
        self._bias = bias
        self._rate = rate
        self._p00 = n00
        self._p01 = n01
        self._p10 = n10
        self._p11 = n11
        return angle
