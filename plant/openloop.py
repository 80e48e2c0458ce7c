"""Fixed open-loop pressure schedules: the 1-2 upshift of ``plant-run`` and the model tests, and one
shift of each type on any single-step pair of an N-speed gearbox (the N-speed tests and benchmark).

No feedback: the off-going command ramps from the hold pressure to zero while
the on-coming element gets a fill command and then a ramp to its lock-up pressure.
The closed-loop strategies live in the TCU.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from ..params import ParameterSet, param
from .powertrain import energy_residual, initial_state, set_pair, step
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


#: coast: the engine's drag torque (N m) with the pedal released (no engine model: a constant)
COAST_TORQUE = -30.0
#: a shift of each type on a pair, open loop: (upshift, engine torque (None: PlantParams.T_e), schedule).
#: Power-on upshift: the 1-2 schedule above.  Coast upshift: the off-going element released at once,
#: the input falls by itself onto the on-coming element's speed.  Power-on downshift: the off-going
#: released, the engine torque drives the input up to the lower gear, where the on-coming engages.
#: Coast downshift: torque phase first, the on-coming element pulls the input up.
SHIFT_TYPES = {
    "power-on upshift": (True, None, OpenLoopSchedule(P_lock=400.0, rate_on=1000.0)),
    "coast upshift": (True, COAST_TORQUE, OpenLoopSchedule(t_off=0.0, rate_off=3000.0, P_fill=20.0, t_ramp=0.3,
                                                           rate_on=400.0)),
    "power-on downshift": (False, None, OpenLoopSchedule(t_off=0.0, rate_off=1000.0, P_fill=20.0, t_ramp=0.35,
                                                         rate_on=400.0)),
    "coast downshift": (False, COAST_TORQUE, OpenLoopSchedule(t_off=0.35, rate_off=1000.0, P_fill=30.0,
                                                              t_ramp=0.25, rate_on=600.0)),
}


def pair_shift(params, gearbox, lower, kind, speed):
    """(initial state, engine torque N m, commands) of one open-loop shift of ``kind`` (a :data:`SHIFT_TYPES`
    key) on the pair (lower, lower + 1); ``commands(t)`` gives the slots' (P_d1, P_d2) in kPa at t (s).

    Starts quasi-steady in the gear the shift leaves (lower for an upshift, lower + 1 for a downshift) with
    the pair loaded.
    """
    upshift, T_e, schedule = SHIFT_TYPES[kind]
    T_e = params.T_e if T_e is None else T_e
    state = initial_state(params, V=speed, P_c1=schedule.P_hold, T_e=T_e, gearbox=gearbox,
                          gear=lower if upshift else lower + 1)
    set_pair(state, lower)

    def commands(t):
        P_off, P_on = schedule.commands(t)
        return (P_off, P_on) if upshift else (P_on, P_off)
    return state, T_e, commands


def simulate_pair_shift(params, gearbox, lower, kind, speed, duration, loop_time, samples, stepper=step):
    """Truth rows and final state of :func:`pair_shift`'s shift over ``duration`` s; ``stepper`` is
    :func:`.powertrain.step` or the Radau reference (same arguments)."""
    state, T_e, commands = pair_shift(params, gearbox, lower, kind, speed)
    n = int(round(duration / loop_time))
    rows = np.empty(n * samples, dtype=TRUTH_DTYPE)
    for k in range(n):
        rows[k * samples:(k + 1) * samples] = stepper(state, *commands(k * loop_time), loop_time, samples, T_e=T_e)
    return rows, state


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
