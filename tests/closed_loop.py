"""In-process closed loop of a TCU strategy and the plant model, no bus (test harness).

Lockstep as on the bus: the plant publishes cycle k (the last 4 ms truth row of
the previous cycle, ideal sensing), the strategy answers, and the plant
integrates cycle k with that answer.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from shiftbench.plant import PlantParams, initial_state, step
from shiftbench.tcu.calibration import Calibration
from shiftbench.tcu.signals import Measurements, ShiftPhase
from shiftbench.tcu.strategies import make_strategy

TRUE_FILL_TIME = 0.3


@dataclasses.dataclass
class Run:
    truth: np.ndarray          # structured array of plant truth rows (4 ms)
    status: list               # ShiftStatus per cycle
    t_cycle: np.ndarray        # s, time of each control cycle
    t_cmd: float               # s, shift request accepted
    strategy: object
    rejected: list             # (t, reason) of rejected requests

    def status_array(self, name):
        return np.array([float(getattr(s, name)) for s in self.status])


def measurements(row, cycle, t, source):
    """Measurements of one truth row; truth fields only for the 'true' quality source."""
    return Measurements(
        cycle=cycle, t=t, w_1=row["w_1"], w_2=row["w_2"], w_wf=row["w_wf"], T_e=row["T_e"],
        P_c1=row["P_c1"], P_c2=row["P_c2"], T_s=row["T_s"],
        truth_A_o=row["A_o"] if source == "true" else None,
        truth_T_s=row["T_s"] if source == "true" else None)


def quality_of(meas, kind, source):
    if source == "true":
        return meas.truth_A_o if kind == "accel" else meas.truth_T_s
    if source == "sensor" and kind == "torque":
        return meas.T_s
    raise ValueError(f"no quality source {source!r} for {kind}")


def run(strategy="hybrid", quality="accel", source="true", fill_error=0.0, cal=None, plant=None,
        loop_time=0.016, t_request=0.5, t_after=0.6, t_max=5.0, extra_requests=(), V=8.0):
    """Closed-loop 1-2 upshift; ``extra_requests``: (time, target gear) requests made besides the shift."""
    cal = cal or Calibration()
    params = (plant or PlantParams()).replace(dt_c2=TRUE_FILL_TIME + fill_error)
    state = initial_state(params, V=V, P_c1=cal.P_hold)
    tcu = make_strategy(strategy, quality, cal, loop_time)
    rows = [step(state, cal.P_hold, 0.0, loop_time, 4)]
    status, times, rejected = [], [], []
    requests = sorted([(t_request, 2, True)] + [(t, g, False) for t, g in extra_requests])
    t_cmd, t_done, cycle = None, None, 1
    while True:
        t = cycle * loop_time
        meas = measurements(rows[-1][-1], cycle, t, source)
        while requests and requests[0][0] <= t + 1e-9:
            _, gear, main = requests.pop(0)
            ok, reason = tcu.request_shift(gear, meas)
            if ok and main:
                t_cmd = t
            elif not ok:
                rejected.append((t, reason))
        cmd, st = tcu.update(meas, quality_of(meas, quality, source))
        status.append(st)
        times.append(t)
        rows.append(step(state, cmd.P_d1, cmd.P_d2, loop_time, 4))
        cycle += 1
        if t_done is None and st.phase == ShiftPhase.DONE:
            t_done = t
        if (t_done is not None and t >= t_done + t_after and not requests) or t >= t_max:
            break
    return Run(np.concatenate(rows), status, np.array(times), t_cmd, tcu, rejected)
