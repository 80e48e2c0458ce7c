"""Reference solution of the plant with scipy's ``solve_ivp`` (Radau), for accuracy checks.

Same right-hand side (any gearbox pair, road load) and the same lock-up and fill logic as the compiled kernel
(:func:`.model.event_values`, :func:`.model.apply_event`), but each mode is
integrated by an implicit adaptive solver with events located to machine
precision.  Slow; used by the accuracy test and the speed benchmark only.
"""
from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

from . import model as m
from .powertrain import PlantState
from .truth import N_TRUTH, TRUTH_DTYPE


def _event(index, z, p, P_d1, P_d2, T_e):
    dy = np.empty(m.N_Y)
    q = np.empty(m.N_Q)
    g = np.empty(4)

    def fn(t, y):
        m._evaluate(y, z, p, P_d1, P_d2, T_e, dy, q)
        m.event_values(y, z, p, q, g)
        return g[index]

    fn.terminal = True
    fn.direction = -1
    return fn


def reference_step(state: PlantState, P_d1, P_d2, dt, samples=1, T_e=None, rtol=1e-9, atol=1e-9):
    """Like :func:`.powertrain.step` (same arguments and result), solved by Radau."""
    y, z, p = state.y, state.z, state.p
    T_e = state.params.T_e if T_e is None else float(T_e)
    out = np.empty((samples, N_TRUTH))
    dy = np.empty(m.N_Y)
    q = np.empty(m.N_Q)

    def rhs(t, yy):
        d = np.empty(m.N_Y)
        m._evaluate(yy, z, p, P_d1, P_d2, T_e, d, q)
        return d

    m.exhaust(y, z, p, P_d1, P_d2)
    m.start_fill(z, p, P_d1, P_d2)
    sample_dt = dt / samples
    for s in range(samples):
        t = 0.0
        while sample_dt - t > 1e-12 * sample_dt:
            m.end_fill(z)
            t_stop = min(sample_dt, t + m.fill_left(z, np.inf))
            events = [_event(e, z, p, P_d1, P_d2, T_e) for e in range(4)]
            sol = solve_ivp(rhs, (t, t_stop), y, method="Radau", rtol=rtol, atol=atol, events=events)
            if not sol.success:
                raise RuntimeError(f"reference solver failed at t = {z[m.Z_T] + t}: {sol.message}")
            fired = [(te[0], e) for e, te in enumerate(sol.t_events) if len(te)]
            if fired:
                t_new, event = min(fired)
                y[:] = sol.y_events[event][0]
            else:
                t_new, event = sol.t[-1], None
            advanced = t_new - t
            z[m.Z_T] += advanced
            m.count_fill(z, advanced)
            t = t_new
            if event is None:
                y[:] = sol.y[:, -1]
            else:
                m.apply_event(y, z, p, P_d1, P_d2, T_e, event, dy, q)
        m.end_fill(z)
        m.write_truth(y, z, p, P_d1, P_d2, T_e, out[s], dy, q)
    return out.view(TRUTH_DTYPE).reshape(samples)
