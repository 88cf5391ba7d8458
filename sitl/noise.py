"""Cheap scalar draws from a seeded generator, for the simulator's inner loop.

Drawing one scalar at a time from numpy costs microseconds; the simulator
needs a dozen per step. :class:`NormalStream` draws standard normals in blocks
and hands them out as Python floats, with the same seeded reproducibility.
"""

from __future__ import annotations

import math

import numpy as np


class NormalStream:
    def __init__(self, rng: np.random.Generator, block: int = 8192) -> None:
        self.rng = rng
        self._block = block
        self._values: list[float] = []
        self._index = 0

    def normal(self, sigma: float) -> float:
        """One N(0, sigma²) draw (0.0 without drawing when sigma is 0)."""
        if sigma <= 0.0:
            return 0.0
        if self._index >= len(self._values):
            self._values = self.rng.standard_normal(self._block).tolist()
            self._index = 0
        value = self._values[self._index]
        self._index += 1
        return sigma * value

    def standard(self, count: int) -> list[float]:
        """``count`` N(0, 1) draws at once (the same stream as :meth:`normal`)."""
        end = self._index + count
        if end > len(self._values):
            rest = self._values[self._index :]
            self._values = rest + self.rng.standard_normal(self._block).tolist()
            self._index, end = 0, count
        values = self._values[self._index : end]
        self._index = end
        return values


def gauss_markov(dt: float, sigma: float, tau: float) -> tuple[float, float]:
    """One step of a first-order Gauss–Markov process of steady sigma ``sigma`` and
    time constant ``tau``: x' = phi·x + q·N(0, 1); returns (phi, q)."""
    phi = math.exp(-dt / tau)
    return phi, sigma * math.sqrt(1.0 - phi * phi)
