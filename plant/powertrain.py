"""Bus-free API of the powertrain model: a state, its quasi-steady start, and a step.

>>> params = PlantParams()
>>> state = initial_state(params, V=8.0)
>>> truth = step(state, P_d1=250.0, P_d2=0.0, dt=0.016, samples=4)
>>> truth["V"]          # four 4 ms truth samples
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import fsolve

from . import model as m
from .params import ParameterError, PlantParams
from .truth import N_TRUTH, TRUTH_DTYPE

__all__ = ["PlantState", "initial_state", "step", "energy_residual", "gear_ratio"]


class PlantState:
    """Continuous state ``y`` and discrete state ``z`` of the model (see :mod:`.model`)."""

    __slots__ = ("params", "p", "y", "z")

    def __init__(self, params: PlantParams, y, z):
        self.params = params
        self.p = params.as_array()
        self.y = np.asarray(y, dtype=float)
        self.z = np.asarray(z, dtype=float)

    def copy(self):
        return PlantState(self.params, self.y.copy(), self.z.copy())

    @property
    def t(self):
        """Simulated time since the initial state, s."""
        return float(self.z[m.Z_T])

    @property
    def lock_1(self):
        return bool(self.z[m.Z_LOCK1])

    @property
    def lock_2(self):
        return bool(self.z[m.Z_LOCK2])

    @property
    def gear(self):
        """1 or 2 while a clutch is locked, 0 while both slip."""
        return 1 if self.lock_1 else 2 if self.lock_2 else 0

    @property
    def shaft_angles(self):
        """Angles (rad) of the input shaft, the transmission output and the driven wheel."""
        return self.y[m.Y_TH1:m.Y_THWF + 1]


def _tire_force(k, v_wheel, V, v_reg):
    return k * (v_wheel - V) / np.sqrt(v_wheel**2 + v_reg**2)


def initial_state(params: PlantParams, V=8.0, P_c1=250.0, T_e=None) -> PlantState:
    """Quasi-steady first-gear state at vehicle speed ``V`` (m/s), eq. (4) mode.

    C1 locked with pressure ``P_c1`` (kPa), on-coming clutch empty.  Shaft twists
    and tire slips are those of steady acceleration under ``T_e``: every inertia
    accelerates as the kinematics demand (dw_e = dw_1, dw_2 = R_1 dw_1,
    dw_wf = R_d dw_2, constant tire slip ratios) and the shaft torques do not
    change (w_e = w_1, w_wf = R_d w_2).
    """
    if not V > 0:
        raise ParameterError(f"initial vehicle speed V = {V!r} m/s must be > 0")
    p = params
    T_e = p.T_e if T_e is None else T_e
    J1 = p.I_1 + p.I_2 * p.R_1**2

    def residual(u):
        T_i, T_s, vf, vr = u
        F_rf = _tire_force(p.k_1, vf, V, p.v_reg)
        F_rr = _tire_force(p.k_2, vr, V, p.v_reg)
        F_a = p.k_3 * V * abs(V) + p.k_4 * V / np.sqrt(V**2 + p.v_reg**2)
        a = (F_rf + F_rr - F_a) / p.M_h
        dw1 = (T_i - p.R_1 * p.R_d * T_s) / J1
        dw_e = (T_e - T_i) / p.I_e
        dw_wf = (T_s - p.h_f * F_rf) / p.I_wf
        dw_wr = -p.h_r * F_rr / p.I_wr
        return [
            (dw_e - dw1),
            (dw_wf - p.R_d * p.R_1 * dw1),
            (p.h_f * dw_wf - a * vf / V),
            (p.h_r * dw_wr - a * vr / V),
        ]

    T_s0 = T_e / (p.R_1 * p.R_d)
    u, info, ok, msg = fsolve(residual, [T_e, T_s0, V * 1.001, V], full_output=True, xtol=1e-13)
    if ok != 1:
        raise ParameterError(f"no quasi-steady first-gear state at V = {V} m/s: {' '.join(msg.split())}")
    T_i, T_s, vf, vr = u
    w_wf = vf / p.h_f
    w_2 = w_wf / p.R_d
    w_1 = w_2 / p.R_1
    y = np.zeros(m.N_Y)
    y[[m.Y_WE, m.Y_W1, m.Y_W2, m.Y_WWF, m.Y_WWR, m.Y_TI, m.Y_TS, m.Y_V, m.Y_PC1]] = (
        w_1, w_1, w_2, w_wf, vr / p.h_r, T_i, T_s, V, P_c1)
    z = np.zeros(m.N_Z)
    z[m.Z_LOCK1] = 1.0
    z[m.Z_DIR1] = 1.0
    z[m.Z_DIR2] = 1.0 if w_1 - w_2 / p.R_2 >= 0 else -1.0  # > 0 for an upshift (R_1 < R_2)
    state = PlantState(params, y, z)
    _, q = m.derivatives(state.y, state.z, state.p, P_c1, 0.0, T_e)
    if abs(q[m.Q_TC1]) > q[m.Q_CAP1]:
        need = abs(q[m.Q_TC1]) / (p.A_1 * p.mu_1_static)
        raise ParameterError(f"off-going pressure P_c1 = {P_c1} kPa cannot hold first gear: need >= {need:.1f} kPa")
    return state


def step(state: PlantState, P_d1: float, P_d2: float, dt: float, samples: int = 1, T_e=None, angles=None):
    """Advance ``state`` in place by ``dt`` seconds under constant pressure commands (kPa).

    Returns ``samples`` truth rows (a numpy structured array with the fields of
    :data:`TRUTH_FIELDS`) taken at equal intervals, the last at the end of ``dt``.
    ``angles``: an optional (samples, 3) float array that receives the shaft angles
    (rad, :attr:`PlantState.shaft_angles`) at the same instants.
    """
    out = np.empty((samples, N_TRUTH))
    if angles is None:
        angles = np.empty((samples, 3))
    T_e = state.params.T_e if T_e is None else float(T_e)
    m.advance(state.y, state.z, state.p, float(P_d1), float(P_d2), T_e, float(dt), int(samples), out, angles)
    return out.view(TRUTH_DTYPE).reshape(samples)


def energy_residual(truth):
    """Energy balance residual over a truth record, J, and as a fraction of engine work.

    engine work - (change of kinetic + spring energy) - (damper + clutch + tire + road-load losses).
    """
    first, last = truth[0], truth[-1]
    stored = (last["E_kinetic"] + last["E_spring"]) - (first["E_kinetic"] + first["E_spring"])
    losses = sum(last[k] - first[k] for k in ("E_damper", "E_clutch_1", "E_clutch_2", "E_tire", "E_aero"))
    work = last["W_engine"] - first["W_engine"]
    residual = work - stored - losses
    return residual, residual / work


def gear_ratio(truth):
    """Speed ratio w_2 / w_1 of each truth row."""
    return truth["w_2"] / truth["w_1"]
