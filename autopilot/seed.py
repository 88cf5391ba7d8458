"""Seed mode: the course report's segmented Ackermann simulation, reproduced exactly.

:func:`run_seed` reproduces the report's MATLAB listings ``Ack_Steer`` and
``Robot_Path_Ack`` step for step and returns a :class:`SeedResult`; its quirks are the
specification and are kept on purpose. Pure: no I/O, no clock, numpy only. The model,
the segmentation and every kept quirk are in docs/architecture.md (seed mode).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

__all__ = ["BREAK_TOLERANCE", "GAIN", "MAX_STEPS_PER_SEGMENT", "SeedResult", "run_seed"]

FloatArray = npt.NDArray[np.float64]

#: Gain matrix ``K`` of Listing 1 ("Problem Statement").
GAIN: FloatArray = np.array([[0.5, 0.0], [0.0, 0.5]])
GAIN.flags.writeable = False
#: A segment ends when ``max(abs(E))`` is below this (Listing 1).
BREAK_TOLERANCE = 0.001
#: Largest ``horizon_s / dt`` accepted (bounds the memory of one segment).
MAX_STEPS_PER_SEGMENT = 1_000_000


@dataclass(frozen=True, slots=True, kw_only=True)
class SeedResult:
    """Outcome of :func:`run_seed` (``[P, Ph, t] = Robot_Path_Ack(...)`` plus ``j``).

    Attributes
    ----------
    steps : int
        The final MATLAB loop index ``j``; every array below has ``steps`` rows.
    P : ndarray, shape (steps, 3)
        Robot states ``x, y, θ`` (metres, metres, radians).
    Ph : ndarray, shape (steps, 2)
        Look-ahead points ``x_h, y_h``.
    t_s : ndarray, shape (steps,)
        Time stamps ``dt*(1:j)`` in seconds (the first row is at ``dt``).
    converged : bool
        Every segment stopped on the ``max|E| < 0.001`` test (none ran out of
        horizon).

    The arrays are read-only.
    """

    steps: int
    P: FloatArray
    Ph: FloatArray
    t_s: FloatArray
    converged: bool

    @property
    def final(self) -> FloatArray:
        """``P(j,:)``: the last state ``x, y, θ``."""
        return np.asarray(self.P[-1], dtype=np.float64)

    @property
    def final_h(self) -> FloatArray:
        """``Ph(j,:)``: the last look-ahead point ``x_h, y_h``."""
        return np.asarray(self.Ph[-1], dtype=np.float64)

    @property
    def path_length_m(self) -> float:
        """Sum of the Euclidean distances between consecutive ``(x, y)`` rows of ``P``."""
        with np.errstate(all="ignore"):
            steps = np.hypot(np.diff(self.P[:, 0]), np.diff(self.P[:, 1]))
            return float(np.sum(steps))


def _check_pose(name: str, pose: tuple[float, float, float]) -> tuple[float, float, float]:
    try:
        values = tuple(float(v) for v in pose)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be three numbers (x, y, theta), got {pose!r}") from None
    if len(values) != 3:
        raise ValueError(f"{name} must be three numbers (x, y, theta), got {len(values)}")
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"{name} must be finite numbers, got {values!r}")
    return values[0], values[1], values[2]


def _check_number(name: str, value: float) -> float:
    if isinstance(value, bool):
        raise ValueError(f"{name} must be a number, got {value!r}")
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(number):
        raise ValueError(f"{name} must be finite, got {number!r}")
    return number


def _matlab_linspace(d1: float, d2: float, n: int) -> list[float]:
    """MATLAB's ``linspace(d1, d2, n)`` for ``n >= 2``, with its rounding and end point."""
    n1 = n - 1
    with np.errstate(all="ignore"):
        c = (d2 - d1) * (n1 - 1)
        if math.isinf(c):
            if math.isinf(d2 - d1):  # opposite signs overflow
                y = [d1 + (d2 / n1) * k - (d1 / n1) * k for k in range(n)]
            else:
                y = [d1 + k * ((d2 - d1) / n1) for k in range(n)]
        else:
            y = [d1 + (k * (d2 - d1)) / n1 for k in range(n)]
    if d1 == d2:
        return [d1] * n
    y[-1] = d2
    return y


def _matlab_colon_length(a: float, d: float, b: float) -> int:
    """``length(a:d:b)`` for finite ``a``, ``b`` and ``d > 0``, with MATLAB's tolerance."""
    if b < a:
        return 0
    tol = 2.0 * np.finfo(np.float64).eps * max(abs(a), abs(b))
    if a == math.floor(a) and d == 1.0:
        n = math.floor(b) - int(a)
    elif a == math.floor(a) and d == math.floor(d):
        n = math.floor((b - a) / d)
    else:
        n = math.floor((b - a) / d + 0.5)  # MATLAB round(): half away from zero
        if a + n * d - b > tol:
            n -= 1
    return int(n) + 1


def _matlab_max_abs(e0: float, e1: float) -> float:
    """``max(abs([e0; e1]))``: MATLAB's ``max`` skips NaN unless all are NaN."""
    finite_or_inf = [abs(e) for e in (e0, e1) if not math.isnan(e)]
    return max(finite_or_inf) if finite_or_inf else math.nan


def _inv(R: FloatArray) -> FloatArray:
    """``inv(R)``; an exactly singular matrix gives all-Inf, as MATLAB's ``inv`` does."""
    try:
        return np.asarray(np.linalg.inv(R), dtype=np.float64)
    except np.linalg.LinAlgError:  # unreachable for finite θ and h ≠ 0 (det R = h)
        return np.full((2, 2), np.inf)


def run_seed(
    start: tuple[float, float, float],
    goal: tuple[float, float, float],
    segments: int = 20,
    h: float = 0.05,
    dt: float = 0.1,
    horizon_s: float = 200.0,
) -> SeedResult:
    """Run ``Robot_Path_Ack(start, goal)`` with ``NP = segments`` and return its outcome.

    Parameters
    ----------
    start : (x, y, θ)
        Initial pose ``P_in``; its θ is the initial heading.
    goal : (x, y, θ)
        Final pose ``P_fi``; only ``x, y`` matter (the listing never reads the
        final θ), but all three must be finite.
    segments : int
        ``NP``, the number of linearly spaced points including start and goal
        (so ``segments - 1`` runs of ``Ack_Steer``); at least 2.
    h : float
        Look-ahead distance in metres; must be non-zero (``R`` is singular for
        ``h = 0``).
    dt : float
        Euler time step in seconds (used both by ``Ack_Steer`` and for ``t``).
    horizon_s : float
        Per-segment horizon: ``t = 0:dt:horizon_s``, the loop runs
        ``length(t) + 1`` times at most.

    Raises
    ------
    ValueError
        If an argument is out of range or not a finite number.
    """
    x0, y0, th0 = _check_pose("start", start)
    xg, yg, thg = _check_pose("goal", goal)
    if isinstance(segments, bool) or not isinstance(segments, int | np.integer):
        raise ValueError(f"segments must be an integer, got {segments!r}")
    NP = int(segments)
    if NP < 2:
        raise ValueError(f"segments must be at least 2 (start and goal), got {NP}")
    h = _check_number("h", h)
    if h == 0.0:
        raise ValueError("h must be non-zero: R is invertible only for h != 0")
    dt = _check_number("dt", dt)
    if dt <= 0.0:
        raise ValueError(f"dt must be positive, got {dt!r}")
    horizon_s = _check_number("horizon_s", horizon_s)
    if horizon_s < 0.0:
        raise ValueError(f"horizon_s must be non-negative, got {horizon_s!r}")
    if horizon_s / dt > MAX_STEPS_PER_SEGMENT:
        raise ValueError(
            f"horizon_s / dt must be at most {MAX_STEPS_PER_SEGMENT} steps per segment, "
            f"got {horizon_s / dt:.6g}"
        )

    with np.errstate(all="ignore"):
        return _robot_path_ack((x0, y0, th0), (xg, yg, thg), NP, h, dt, horizon_s)


def _robot_path_ack(
    P_in: tuple[float, float, float],
    P_fi: tuple[float, float, float],
    NP: int,
    h: float,
    dt: float,
    horizon_s: float,
) -> SeedResult:
    # Pvec(:,i) = linspace(P_in(i), P_fi(i), NP); only x and y of rows 2..NP
    # are ever read (as the targets Pr), row 1 is the start pose.
    xs = _matlab_linspace(P_in[0], P_fi[0], NP)
    ys = _matlab_linspace(P_in[1], P_fi[1], NP)
    n_t = _matlab_colon_length(0.0, dt, horizon_s)  # length(t)

    # Shared trajectory buffers. A segment starting at MATLAB row j1 writes at
    # most rows j1 .. j1+n_t+1 (the last one is the P(j+1) that is trimmed).
    capacity = 2 + min(NP - 1, 64) * n_t
    P = np.zeros((capacity, 3))
    Ph = np.zeros((capacity, 2))
    K = GAIN

    j1 = 1
    j = j1
    converged = True
    for i in range(NP - 1):
        need = j1 + n_t + 1  # rows, MATLAB-numbered, this segment may touch
        if need > P.shape[0]:
            new_capacity = max(need, 2 * P.shape[0])
            P = np.concatenate([P, np.zeros((new_capacity - P.shape[0], 3))])
            Ph = np.concatenate([Ph, np.zeros((new_capacity - Ph.shape[0], 2))])
        if i == 0:
            # P(j1,:) = Pin. For later segments Pin = Pvec(i,:) = P(end,:) of the
            # previous run, which is already row j1: the assignment is a no-op.
            P[0] = P_in
        xr = xs[i + 1]
        yr = ys[i + 1]

        broke = False
        for jj in range(j1, j1 + n_t + 1):  # for j = j1:j1+length(t)
            j = jj
            r = j - 1  # 0-based row of MATLAB row j
            x = P[r, 0]
            y = P[r, 1]
            th = P[r, 2]
            Ph[r, 0] = x + h * np.cos(th)
            Ph[r, 1] = y + h * np.sin(th)
            E = np.array([Ph[r, 0] - xr, Ph[r, 1] - yr])
            R = np.array(
                [
                    [np.cos(th), -h * np.sin(th)],
                    [np.sin(th), h * np.cos(th)],
                ]
            )
            A = ((-_inv(R)) @ K) @ E
            v = A[0]
            w = A[1]
            P[r + 1, 0] = v * np.cos(th) * dt + x
            P[r + 1, 1] = v * np.sin(th) * dt + y
            P[r + 1, 2] = w * dt + th
            if _matlab_max_abs(float(E[0]), float(E[1])) < BREAK_TOLERANCE:
                broke = True
                break
        # P = P(1:end-1,:): P had j+1 rows, keeps j; Ph has j rows.
        converged = converged and broke
        j1 = j

    steps = j
    P_out = P[:steps].copy()
    Ph_out = Ph[:steps].copy()
    t_s = dt * np.arange(1, steps + 1, dtype=np.float64)
    for array in (P_out, Ph_out, t_s):
        array.flags.writeable = False
    return SeedResult(steps=steps, P=P_out, Ph=Ph_out, t_s=t_s, converged=converged)
