"""Shaft speeds from the free-running 16-bit pulse counters on the bus (thesis §5.3).

The pick-up's pulse count over a cycle is the shaft's mean speed over that
cycle: ``w = 2 pi * dN / (teeth * dt)``.  Counter and cycle wrap-around are
removed with the contract's :func:`counter_delta`, so a wrap is invisible.
"""
from __future__ import annotations

import math

from ..dbc.counters import counter_delta

__all__ = ["PulseSpeed"]


class PulseSpeed:
    """Mean speed (rad/s) of one shaft between successive counter readings.

    ``teeth``: teeth per revolution of its wheel; ``dt``: plant cycle time, s.
    """

    __slots__ = ("teeth", "dt", "count", "cycle", "speed", "pulses")

    def __init__(self, teeth: int, dt: float):
        if teeth < 1 or not dt > 0:
            raise ValueError(f"teeth = {teeth!r} must be >= 1 and dt = {dt!r} s > 0")
        self.teeth = teeth
        self.dt = dt
        self.count = None
        self.cycle = None
        self.speed = None
        self.pulses = None   # unwrapped pulse count since the first reading (its raw value)

    def update(self, counter: int, cycle: int) -> float | None:
        """Speed over the cycles since the last reading (``None`` before two readings).

        ``counter``: 16-bit pulse counter; ``cycle``: plant cycle counter (raw or
        unwrapped) of the frame that carried it.  Missed frames widen the interval.
        """
        if self.count is None:
            self.pulses = int(counter)
        else:
            pulses = counter_delta(counter, self.count)
            self.pulses += pulses
            cycles = counter_delta(cycle, self.cycle)
            if cycles > 0:
                self.speed = 2.0 * math.pi * pulses / (self.teeth * cycles * self.dt)
        self.count = int(counter)
        self.cycle = int(cycle)
        return self.speed

    @property
    def angle(self) -> float:
        """Shaft angle (rad) from the unwrapped pulse count (exact to one tooth pitch)."""
        return 2.0 * math.pi * self.pulses / self.teeth
