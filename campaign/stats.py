"""The statistics of the reports: means and rates with 95 % intervals, differences.

Theory of operation
-------------------
Normal-approximation intervals, stated once here: the mean of a metric over runs
with ``mean ± z·s/√n``; a rate (completion) with Wilson's score interval, which
stays inside [0, 1] and is honest at 0 % or 100 %; the difference of two campaigns'
means with Welch's standard error (unpaired) or the standard error of the per-pair
differences (paired: the same scenario, point and seed in both), and of two rates
with Newcombe's hybrid score interval. ``z`` is 1.96 (95 %). Missing values (a failed
run's metrics, NaN) are left out of every figure; a figure of no value is NaN.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Z95 = 1.959963984540054


@dataclass(frozen=True, slots=True, kw_only=True)
class Estimate:
    value: float
    low: float
    high: float
    n: int


def finite(values: NDArray[np.float64]) -> NDArray[np.float64]:
    return values[np.isfinite(values)]


def mean(values: NDArray[np.float64]) -> Estimate:
    x = finite(values)
    n = int(x.size)
    if n == 0:
        return Estimate(value=math.nan, low=math.nan, high=math.nan, n=0)
    m = float(np.mean(x))
    half = Z95 * float(np.std(x, ddof=1)) / math.sqrt(n) if n > 1 else math.nan
    return Estimate(value=m, low=m - half, high=m + half, n=n)


def wilson(successes: int, n: int) -> Estimate:
    """A rate ``successes / n`` with Wilson's 95 % score interval."""
    if n == 0:
        return Estimate(value=math.nan, low=math.nan, high=math.nan, n=0)
    p = successes / n
    z2 = Z95 * Z95
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = Z95 * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / (1 + z2 / n)
    low, high = max(0.0, centre - half), min(1.0, centre + half)
    return Estimate(value=p, low=min(low, p), high=max(high, p), n=n)


def rate(values: NDArray[np.float64]) -> Estimate:
    """The share of true values (1.0) among the finite ones."""
    x = finite(values)
    return wilson(int(np.count_nonzero(x > 0.5)), int(x.size))


def mean_difference(a: NDArray[np.float64], b: NDArray[np.float64]) -> Estimate:
    """``mean(b) - mean(a)``, unpaired (Welch's standard error)."""
    x, y = finite(a), finite(b)
    if x.size < 2 or y.size < 2:
        return Estimate(value=math.nan, low=math.nan, high=math.nan, n=0)
    d = float(np.mean(y) - np.mean(x))
    se = math.sqrt(float(np.var(x, ddof=1)) / x.size + float(np.var(y, ddof=1)) / y.size)
    return Estimate(value=d, low=d - Z95 * se, high=d + Z95 * se, n=int(min(x.size, y.size)))


def paired_difference(a: NDArray[np.float64], b: NDArray[np.float64]) -> Estimate:
    """``mean(b - a)`` over the pairs where both are finite."""
    keep = np.isfinite(a) & np.isfinite(b)
    d = b[keep] - a[keep]
    if d.size < 2:
        return Estimate(value=math.nan, low=math.nan, high=math.nan, n=int(d.size))
    m = float(np.mean(d))
    half = Z95 * float(np.std(d, ddof=1)) / math.sqrt(d.size)
    return Estimate(value=m, low=m - half, high=m + half, n=int(d.size))


def rate_difference(a: NDArray[np.float64], b: NDArray[np.float64]) -> Estimate:
    """``rate(b) - rate(a)`` with Newcombe's hybrid score interval (method 10)."""
    ra, rb = rate(a), rate(b)
    if ra.n == 0 or rb.n == 0:
        return Estimate(value=math.nan, low=math.nan, high=math.nan, n=0)
    d = rb.value - ra.value
    low = d - math.sqrt((rb.value - rb.low) ** 2 + (ra.high - ra.value) ** 2)
    high = d + math.sqrt((rb.high - rb.value) ** 2 + (ra.value - ra.low) ** 2)
    return Estimate(value=d, low=low, high=high, n=min(ra.n, rb.n))


def verdict(difference: Estimate, *, higher_is_better: bool) -> str:
    """``better``/``worse`` when the interval of ``b - a`` excludes 0, else ``no evidence``."""
    if not (math.isfinite(difference.low) and math.isfinite(difference.high)):
        return "no evidence"
    if difference.low > 0.0:
        return "better" if higher_is_better else "worse"
    if difference.high < 0.0:
        return "worse" if higher_is_better else "better"
    return "no evidence"
