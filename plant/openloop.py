"""A fixed open-loop pressure schedule for a 1-2 upshift (used by ``plant-run`` and the model tests).

No feedback: the off-going command ramps from the hold pressure to zero while
the on-coming clutch gets a fill pulse and then a ramp to its lock-up pressure.
The closed-loop strategies live in the TCU.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from ..params import ParameterSet, param
from .powertrain import energy_residual, initial_state, step
from .truth import TRUTH_DTYPE


@dataclasses.dataclass(frozen=True)
class OpenLoopSchedule(ParameterSet):
    t_shift: float = param(0.5, "s", "nonnegative", "shift start", lo=0, hi=3600)
    P_hold: float = param(250.0, "kPa", "positive", "off-going hold pressure in first gear", lo=1, hi=2000)
    P_fill: float = param(30.0, "kPa", "nonnegative", "on-coming fill command", lo=0, hi=2000)
    t_ramp: float = param(0.3, "s", "nonnegative", "on-coming ramp start after the shift start", lo=0, hi=60)
    P_lock: float = param(220.0, "kPa", "positive", "on-coming final pressure", lo=1, hi=2000)
    rate_on: float = param(600.0, "kPa/s", "positive", "on-coming ramp rate", lo=1, hi=100000.0)
    rate_off: float = param(600.0, "kPa/s", "positive", "off-going ramp-down rate", lo=1, hi=100000.0)
    t_off: float = param(0.3, "s", "nonnegative", "off-going ramp start after the shift start", lo=0, hi=60)

    def commands(self, t):
        """(P_d1, P_d2) in kPa at time t (s)."""
        tau = t - self.t_shift
        if tau < 0:
            return self.P_hold, 0.0
        P_d1 = max(0.0, self.P_hold - self.rate_off * max(0.0, tau - self.t_off))
        if tau < self.t_ramp:
            return P_d1, self.P_fill
        return P_d1, min(self.P_lock, self.P_fill + self.rate_on * (tau - self.t_ramp))


def simulate_open_loop(params, schedule, speed, duration, loop_time, samples):
    """Truth rows of the open-loop shift (structured array, TRUTH_FIELDS)."""
    state = initial_state(params, V=speed, P_c1=schedule.P_hold)
    n = int(round(duration / loop_time))
    rows = np.empty(n * samples, dtype=TRUTH_DTYPE)
    for k in range(n):
        P_d1, P_d2 = schedule.commands(k * loop_time)
        rows[k * samples:(k + 1) * samples] = step(state, P_d1, P_d2, loop_time, samples)
    return rows


def open_loop_facts(truth, params, t_shift):
    """The numbers plant-run prints, from a truth record."""
    before = truth[truth["t"] <= t_shift]
    lock_2 = np.flatnonzero(truth["lock_2"] > 0.5)
    facts = {
        "gear_ratio_before": float(np.mean(before["w_2"] / before["w_1"])),
        "gear_ratio_after": float(truth["w_2"][-1] / truth["w_1"][-1]),
        "R_1": params.R_1,
        "R_2": params.R_2,
        "a_min": float(truth["a_v"].min()),
        "a_max": float(truth["a_v"].max()),
        "shift_time_s": float(truth["t"][lock_2[0]] - t_shift) if lock_2.size else None,
        "mode_switches": int(truth["mode_switches"][-1]),
    }
    residual, fraction = energy_residual(truth)
    facts["engine_work_j"] = float(truth["W_engine"][-1] - truth["W_engine"][0])
    facts["energy_residual_j"] = float(residual)
    facts["energy_residual_pct"] = float(100 * fraction)
    return facts
