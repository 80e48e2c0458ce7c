"""A fixed open-loop pressure schedule for a 1-2 upshift (used by ``plant-run`` and the model tests).

No feedback: the off-going command ramps from the hold pressure to zero while
the on-coming clutch gets a fill pulse and then a ramp to its lock-up pressure.
The closed-loop strategies live in the TCU.
"""
from __future__ import annotations

import dataclasses

from ..dbc.params import ParameterSet, param


@dataclasses.dataclass(frozen=True)
class OpenLoopSchedule(ParameterSet):
    t_shift: float = param(0.5, "s", "nonnegative", "shift start")
    P_hold: float = param(250.0, "kPa", "positive", "off-going hold pressure in first gear")
    P_fill: float = param(30.0, "kPa", "nonnegative", "on-coming fill command")
    t_ramp: float = param(0.3, "s", "nonnegative", "on-coming ramp start after the shift start")
    P_lock: float = param(220.0, "kPa", "positive", "on-coming final pressure")
    rate_on: float = param(600.0, "kPa/s", "positive", "on-coming ramp rate")
    rate_off: float = param(600.0, "kPa/s", "positive", "off-going ramp-down rate")
    t_off: float = param(0.3, "s", "nonnegative", "off-going ramp start after the shift start")

    def commands(self, t):
        """(P_d1, P_d2) in kPa at time t (s)."""
        tau = t - self.t_shift
        if tau < 0:
            return self.P_hold, 0.0
        P_d1 = max(0.0, self.P_hold - self.rate_off * max(0.0, tau - self.t_off))
        if tau < self.t_ramp:
            return P_d1, self.P_fill
        return P_d1, min(self.P_lock, self.P_fill + self.rate_on * (tau - self.t_ramp))
