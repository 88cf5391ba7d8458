"""A simulated battery: a LiPo pack drained by the motors, measured by the board.

The current is an idle draw plus a part proportional to the commanded effort (the
larger of the two actuator fractions), integrated into the charge consumed; the
voltage is the open-circuit voltage of the state of charge (linear between full and
empty per cell, which is close enough for a 1 Hz indicator) less the internal
resistance's drop. Deterministic: no noise, so runs stay exactly repeatable.

A scenario (``[battery]``) may start the pack part-drained (``start_remaining_pct``)
or drain it faster than its capacity would (``drain_scale``, a multiplier of the
current's effect on the charge, not of the current reported), so that a battery
failsafe is reached within a short run; a test may also take charge out at once
(:meth:`SimulatedBattery.discharge`, a failing cell).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from autopilot.messages import BatterySample


@dataclass(frozen=True, slots=True, kw_only=True)
class BatteryConfig:
    cells: int = 3
    capacity_mah: float = 5000.0
    full_cell_v: float = 4.2
    empty_cell_v: float = 3.3
    resistance_ohm: float = 0.05
    idle_current_a: float = 0.4
    full_effort_current_a: float = 12.0
    period_s: float = 0.5
    #: Charge left at power-on (percent of ``capacity_mah``).
    start_remaining_pct: float = 100.0
    #: How much faster than real the charge is drawn (1: as the current says).
    drain_scale: float = 1.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.start_remaining_pct <= 100.0:
            raise ValueError("start_remaining_pct must be in [0, 100]")
        if not (math.isfinite(self.drain_scale) and self.drain_scale > 0.0):
            raise ValueError("drain_scale must be positive")
        if not (math.isfinite(self.capacity_mah) and self.capacity_mah > 0.0):
            raise ValueError("capacity_mah must be positive")


class SimulatedBattery:
    def __init__(self, config: BatteryConfig | None = None) -> None:
        self.config = config or BatteryConfig()
        c = self.config
        self.consumed_mah = c.capacity_mah * (1.0 - c.start_remaining_pct / 100.0)
        self.current_a = self.config.idle_current_a
        self._due_s = 0.0

    def drain(self, effort: float, dt_s: float) -> None:
        """Draw current for ``dt_s`` at ``effort`` (0 idle … 1 full power)."""
        c = self.config
        self.current_a = c.idle_current_a + min(1.0, abs(effort)) * c.full_effort_current_a
        self.consumed_mah += self.current_a * dt_s / 3.6 * c.drain_scale

    def discharge(self, mah: float) -> None:
        """Take ``mah`` out of the pack at once (a fault: a cell failing)."""
        self.consumed_mah = min(self.config.capacity_mah, self.consumed_mah + max(0.0, mah))

    @property
    def remaining_pct(self) -> float:
        return max(0.0, 100.0 * (1.0 - self.consumed_mah / self.config.capacity_mah))

    @property
    def voltage_v(self) -> float:
        c = self.config
        cell = c.empty_cell_v + (c.full_cell_v - c.empty_cell_v) * self.remaining_pct / 100.0
        return max(0.0, c.cells * cell - self.current_a * c.resistance_ohm)

    def sample(self, now: float) -> BatterySample | None:
        """The board's measurement when one is due (every ``period_s``), else None."""
        if now < self._due_s:
            return None
        self._due_s = now + self.config.period_s
        return BatterySample(
            time_s=now,
            voltage_v=self.voltage_v,
            current_a=self.current_a,
            consumed_mah=self.consumed_mah,
            remaining_pct=self.remaining_pct,
        )
