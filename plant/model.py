"""The chapter-2 powertrain: state equations, clutch lock-up logic, actuators.

State vector ``y`` (the 11 model states of §2.1, then integrated bookkeeping):

====  ==========  =====================================================
 idx  name        meaning
====  ==========  =====================================================
  0   w_e         engine speed, rad/s
  1   w_1         transmission upstream speed, rad/s
  2   w_2         transmission downstream speed, rad/s
  3   w_wf        front (driven) wheel speed, rad/s
  4   w_wr        rear (undriven) wheel speed, rad/s
  5   T_i         input shaft torque, N m
  6   T_s         output shaft torque, N m
  7   V           vehicle speed, m/s
  8   P_c1        slot-1 element pressure, kPa (the thesis's off-going clutch C1)
  9   P_c2        slot-2 element pressure, kPa (the on-coming clutch C2)
 10   dP_c2       its rate, kPa/s
 11   W_engine    engine work  integral T_e w_e dt, J
 12   E_damper    damper loss  integral T_fu (w_e - w_1) + T_fd (R_d w_2 - w_wf) dt
 13   E_clutch_i  slip losses integral T_ci (w_1 - w_2/R_i) dt: slot 1 at index 13, slot 2 at 14
 15   E_tire      tire slip loss integral F_rf (h_f w_wf - V) + F_rr (h_r w_wr - V) dt
 16   E_aero      road-load loss integral F_a V + F_g V + T_bf w_wf + T_br w_wr dt (aero, rolling, grade, brakes)
 17   theta_1     shaft angles, rad (the toothed wheels): theta_1, theta_2, theta_wf at 17-19
 20   theta_e     engine (crank) angle, rad: the engine controller's mean engine speed per cycle
 21   dP_c1       slot-1 pressure rate, kPa/s (a second-order slot-1 actuator)
====  ==========  =====================================================

Slots (docs/gearbox.md, "The reduction"): the kernel is the chapter-2 model of one single-step pair
(g, g+1) of an N-speed gearbox.  Slot 1 is the element engaged in g only (C1 of the thesis), slot 2 the
one engaged in g+1 only (C2); R_1 := R_g, R_2 := R_{g+1}.  Each slot has its own actuator (first or
second order) and fill state, read from the kernel block of ``p`` (from ``S1`` and ``S2``, the
``SLOT_FIELDS``, after the PlantParams values; :func:`shiftbench.plant.powertrain.kernel_parameters`), so either slot may be the
on-coming one.  With the two-speed gearbox of Table 4.1 the operations are those of chapter 2.

Discrete state ``z``: lock flags of slots 1/2, the direction (+1/-1) in which a
slipping element transmits torque, the fill phase of the slot-2 actuator
(0 = no fill command yet, 1 = filling, 2 = filled), its fill time left, a
count of lock/unlock switches, time, and the fill phase and fill time left of slot 1.

Equations (derived from the free-body diagrams; the printed ones have typos,
see docs/modelling.md):

* engine, locked converter (2)-(3):   I_e dw_e = T_e - T_i - T_fu,  dT_i = K_s1 (w_e - w_1)
* both clutches slipping (11)-(13):   I_1 dw_1 = T_i + T_fu - T_c1 - T_c2
                                      I_2 dw_2 = T_c1/R_1 + T_c2/R_2 - R_d (T_s + T_fd)
* clutch i locked (4), (7), (9), (10): (I_1 + I_2 R_i^2) dw_1 = T_i + T_fu - (1 - R_i/R_j) T_cj
  - R_i R_d (T_s + T_fd),  w_2 = R_i w_1, with the torque it must carry
  T_ci^0 = T_i + T_fu - T_cj - I_1 dw_1  (replaces (5), (8), (14), which omit the damping torques)
* driveline (15)-(18):  dT_s = K_s2 (R_d w_2 - w_wf),  I_wf dw_wf = T_s + T_fd - h_f F_rf,
  I_wr dw_wr = -h_r F_rr,  M_h dV = F_rf + F_rr - F_a,
  with the road load of grade and brakes: M_h dV gets - F_g = - M_h g sin(atan(grade)) and each wheel
  - T_b,i h_i w_i / sqrt((h_i w_i)^2 + v_reg^2) (regularised at standstill as the tire law)
* tire law (19), regularised:  F = k (h w - V) / sqrt((h w)^2 + v_reg^2).  Away from standstill
  this is k (1 - V/(h w)) to a relative 0.5 (v_reg/(h w))^2 (8e-5 at 8 m/s); at h w -> 0 it stays
  finite and smooth.  The road load is F_a = k_3 V |V| + k_4 V/sqrt(V^2 + v_reg^2) for the same
  reason.
* friction:  T_ci = max(P_ci, 0) A_i (mu_i,static + mu_i,slope |w_1 - w_2/R_i|) * direction
* actuators (20)-(21), per slot, first order tau dP_ci = P_di - P_ci or second order
  ddP_ci = w_n^2 (P_di - P_ci) - 2 zeta w_n dP_ci; after the slot's fill time has elapsed since the
  first P_di > 0, before it P_ci = dP_ci = 0 (Table 4.1: C1 first order, filled; C2 second order).

Lock-up logic (§2.2) runs on events: a slipping clutch whose slip crosses zero locks if the
torque it would have to carry does not exceed its static capacity (the state is then projected
onto w_2 = R_i w_1 conserving angular momentum, the impact energy booked as that clutch's slip
loss); otherwise its torque reverses.  A locked clutch unlocks when |T_ci^0| exceeds its capacity
and then slips in the direction of T_ci^0, so lock and unlock cannot chatter.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..gearbox import EXHAUSTED_PRESSURE, EXHAUSTED_RATE
from . import params as _p
from .sensors import hermite_time

N_Y = 22
N_Z = 10
(Y_WE, Y_W1, Y_W2, Y_WWF, Y_WWR, Y_TI, Y_TS, Y_V, Y_PC1, Y_PC2, Y_DPC2,
 Y_WENG, Y_EDAMP, Y_ECL1, Y_ECL2, Y_ETIRE, Y_EAERO, Y_TH1, Y_TH2, Y_THWF, Y_THE, Y_DPC1) = range(N_Y)
Z_LOCK1, Z_LOCK2, Z_DIR1, Z_DIR2, Z_FILL2, Z_FILL2_LEFT, Z_SWITCHES, Z_T, Z_FILL1, Z_FILL1_LEFT = range(N_Z)
FILL_NONE, FILL_FILLING, FILL_DONE = 0, 1, 2

# Derived quantities written by _evaluate into q.
N_Q = 10
Q_TC1, Q_TC2, Q_CAP1, Q_CAP2, Q_TFU, Q_TFD, Q_FRF, Q_FRR, Q_FA, Q_LAMBDA = range(N_Q)

# Events located inside a substep.
EV_NONE, EV_UNLOCK1, EV_UNLOCK2, EV_CROSS1, EV_CROSS2 = -1, 0, 1, 2, 3

I_e, I_wf, I_wr = _p.P_I_e, _p.P_I_wf, _p.P_I_wr
K_s1, K_s2, C_e, C_t, M_h = _p.P_K_s1, _p.P_K_s2, _p.P_C_e, _p.P_C_t, _p.P_M_h
h_f, h_r, k_1, k_2, k_3, k_4 = _p.P_h_f, _p.P_h_r, _p.P_k_1, _p.P_k_2, _p.P_k_3, _p.P_k_4
V_REG, H_MAX = _p.P_v_reg, _p.P_max_substep
# The kernel block after the PlantParams values (powertrain.kernel_parameters): the gearbox's inertias
# and final drive, the road load, then per slot its element and actuator (SLOT_FIELDS from S1 / S2).
(I_1, I_2, R_d, F_GRADE, T_BRAKE_F, T_BRAKE_R, REFILL) = range(_p.N_PARAMS, _p.N_PARAMS + 7)
SLOT_FIELDS = ("R", "A", "mu_static", "mu_slope", "order", "tau", "omega_n", "zeta", "fill_time")
S1 = _p.N_PARAMS + 7
S2 = S1 + len(SLOT_FIELDS)
_R, _A, _MUS, _MUK, _ORDER, _TAU, _WN, _ZETA, _FILL = range(len(SLOT_FIELDS))
R_1, R_2 = S1 + _R, S2 + _R

# the substep is kept at STABLE_STEP tire slip time constants (see PlantParams.check)
STABLE_STEP = _p.STABLE_STEP
# A physical shift has a handful of events; this many within one truth sample is a Zeno loop.
MAX_EVENTS = 1000


@njit(cache=True)
def _actuator(p, slot, fill, P_d, P, dP):
    """(dP/dt, d(dP/dt)/dt) of the actuator of ``slot`` (S1 / S2): eq. (20) or (21), frozen until filled."""
    if fill != FILL_DONE:
        return 0.0, 0.0
    if p[slot + _ORDER] == 1.0:
        return (P_d - P) / p[slot + _TAU], 0.0
    wn = p[slot + _WN]
    return dP, wn * wn * (P_d - P) - 2.0 * p[slot + _ZETA] * wn * dP


@njit(cache=True)
def _evaluate(y, z, p, P_d1, P_d2, T_e, dy, q):
    """Right-hand side dy = f(y) for the current mode z, and derived quantities q."""
    w_e, w1, w2, wwf, wwr = y[Y_WE], y[Y_W1], y[Y_W2], y[Y_WWF], y[Y_WWR]
    Ti, Ts, V, Pc1, Pc2, dPc1, dPc2 = y[Y_TI], y[Y_TS], y[Y_V], y[Y_PC1], y[Y_PC2], y[Y_DPC1], y[Y_DPC2]
    r1, r2, rd = p[R_1], p[R_2], p[R_d]

    T_fu = p[C_e] * (w_e - w1)
    T_fd = p[C_t] * (rd * w2 - wwf)
    slip1 = w1 - w2 / r1
    slip2 = w1 - w2 / r2
    cap1 = max(Pc1, 0.0) * p[S1 + _A] * (p[S1 + _MUS] + p[S1 + _MUK] * abs(slip1))
    cap2 = max(Pc2, 0.0) * p[S2 + _A] * (p[S2 + _MUS] + p[S2 + _MUK] * abs(slip2))

    vf = wwf * p[h_f]
    vr = wwr * p[h_r]
    den_f = math.sqrt(vf * vf + p[V_REG] * p[V_REG])
    den_r = math.sqrt(vr * vr + p[V_REG] * p[V_REG])
    F_rf = p[k_1] * (vf - V) / den_f
    F_rr = p[k_2] * (vr - V) / den_r
    F_a = p[k_3] * V * abs(V) + p[k_4] * V / math.sqrt(V * V + p[V_REG] * p[V_REG])
    # brakes regularised at standstill as the tire law (0 without brakes: the chapter-2 operations)
    T_bf = p[T_BRAKE_F] * vf / den_f
    T_br = p[T_BRAKE_R] * vr / den_r

    lock1 = z[Z_LOCK1] > 0.5
    lock2 = z[Z_LOCK2] > 0.5
    if lock1:
        T_c2 = cap2 * z[Z_DIR2]
        dw1 = (Ti + T_fu - T_c2 * (1.0 - r1 / r2) - r1 * rd * (Ts + T_fd)) / (p[I_1] + p[I_2] * r1 * r1)
        dw2 = r1 * dw1
        T_c1 = Ti + T_fu - T_c2 - p[I_1] * dw1
    elif lock2:
        T_c1 = cap1 * z[Z_DIR1]
        dw1 = (Ti + T_fu - T_c1 * (1.0 - r2 / r1) - r2 * rd * (Ts + T_fd)) / (p[I_1] + p[I_2] * r2 * r2)
        dw2 = r2 * dw1
        T_c2 = Ti + T_fu - T_c1 - p[I_1] * dw1
    else:
        T_c1 = cap1 * z[Z_DIR1]
        T_c2 = cap2 * z[Z_DIR2]
        dw1 = (Ti + T_fu - T_c1 - T_c2) / p[I_1]
        dw2 = (T_c1 / r1 + T_c2 / r2 - rd * (Ts + T_fd)) / p[I_2]

    dy[Y_WE] = (T_e - Ti - T_fu) / p[I_e]
    dy[Y_W1] = dw1
    dy[Y_W2] = dw2
    dy[Y_WWF] = (Ts + T_fd - p[h_f] * F_rf - T_bf) / p[I_wf]
    dy[Y_WWR] = (-p[h_r] * F_rr - T_br) / p[I_wr]
    dy[Y_TI] = p[K_s1] * (w_e - w1)
    dy[Y_TS] = p[K_s2] * (rd * w2 - wwf)
    dy[Y_V] = (F_rf + F_rr - F_a - p[F_GRADE]) / p[M_h]
    dy[Y_PC1], dy[Y_DPC1] = _actuator(p, S1, z[Z_FILL1], P_d1, Pc1, dPc1)
    dy[Y_PC2], dy[Y_DPC2] = _actuator(p, S2, z[Z_FILL2], P_d2, Pc2, dPc2)
    dy[Y_WENG] = T_e * w_e
    dy[Y_EDAMP] = T_fu * (w_e - w1) + T_fd * (rd * w2 - wwf)
    dy[Y_ECL1] = 0.0 if lock1 else T_c1 * slip1
    dy[Y_ECL2] = 0.0 if lock2 else T_c2 * slip2
    dy[Y_ETIRE] = F_rf * (vf - V) + F_rr * (vr - V)
    dy[Y_EAERO] = F_a * V + (p[F_GRADE] * V + T_bf * wwf + T_br * wwr)
    dy[Y_TH1] = w1
    dy[Y_TH2] = w2
    dy[Y_THWF] = wwf
    dy[Y_THE] = w_e

    q[Q_TC1] = T_c1
    q[Q_TC2] = T_c2
    q[Q_CAP1] = cap1
    q[Q_CAP2] = cap2
    q[Q_TFU] = T_fu
    q[Q_TFD] = T_fd
    q[Q_FRF] = F_rf
    q[Q_FRR] = F_rr
    q[Q_FA] = F_a
    # Slip-velocity decay rate of the stiffer tire: the eigenvalue that limits the explicit step.
    lam_f = p[k_1] / den_f * (p[h_f] * p[h_f] / p[I_wf] + 1.0 / p[M_h])
    lam_r = p[k_2] / den_r * (p[h_r] * p[h_r] / p[I_wr] + 1.0 / p[M_h])
    q[Q_LAMBDA] = max(lam_f, lam_r)


@njit(cache=True)
def _rk4(y0, k1, z, p, P_d1, P_d2, T_e, h, y1, k2, k3, k4, tmp, q):
    """One classical Runge-Kutta step of size h from y0 (with k1 = f(y0)) into y1, mode z frozen."""
    n = y0.shape[0]
    for i in range(n):
        tmp[i] = y0[i] + 0.5 * h * k1[i]
    _evaluate(tmp, z, p, P_d1, P_d2, T_e, k2, q)
    for i in range(n):
        tmp[i] = y0[i] + 0.5 * h * k2[i]
    _evaluate(tmp, z, p, P_d1, P_d2, T_e, k3, q)
    for i in range(n):
        tmp[i] = y0[i] + h * k3[i]
    _evaluate(tmp, z, p, P_d1, P_d2, T_e, k4, q)
    for i in range(n):
        y1[i] = y0[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
    if z[Z_LOCK1] > 0.5:
        y1[Y_W2] = p[R_1] * y1[Y_W1]
    elif z[Z_LOCK2] > 0.5:
        y1[Y_W2] = p[R_2] * y1[Y_W1]


@njit(cache=True)
def event_values(y, z, p, q, g):
    """Event functions of mode z at y (q from _evaluate at y), each firing on a crossing from >= 0 to < 0.

    Locked clutch i (EV_UNLOCKi): capacity - |T_ci^0|.  Slipping clutch i (EV_CROSSi):
    slip_i * direction_i.  Inactive events are +1.
    """
    g[EV_UNLOCK1] = q[Q_CAP1] - abs(q[Q_TC1]) if z[Z_LOCK1] > 0.5 else 1.0
    g[EV_UNLOCK2] = q[Q_CAP2] - abs(q[Q_TC2]) if z[Z_LOCK2] > 0.5 else 1.0
    g[EV_CROSS1] = (y[Y_W1] - y[Y_W2] / p[R_1]) * z[Z_DIR1] if z[Z_LOCK1] < 0.5 else 1.0
    g[EV_CROSS2] = (y[Y_W1] - y[Y_W2] / p[R_2]) * z[Z_DIR2] if z[Z_LOCK2] < 0.5 else 1.0


@njit(cache=True)
def kinetic_energy(y, p):
    """Kinetic energy of all inertias and the vehicle, J."""
    return 0.5 * (p[I_e] * y[Y_WE] ** 2 + p[I_1] * y[Y_W1] ** 2 + p[I_2] * y[Y_W2] ** 2
                  + p[I_wf] * y[Y_WWF] ** 2 + p[I_wr] * y[Y_WWR] ** 2 + p[M_h] * y[Y_V] ** 2)


@njit(cache=True)
def spring_energy(y, p):
    """Potential energy of the two shaft springs, J."""
    return 0.5 * (y[Y_TI] ** 2 / p[K_s1] + y[Y_TS] ** 2 / p[K_s2])


@njit(cache=True)
def apply_event(y, z, p, P_d1, P_d2, T_e, event, dy, q):
    """Carry out the mode transition of ``event`` at state y (in place). Returns 1 on a lock/unlock."""
    _evaluate(y, z, p, P_d1, P_d2, T_e, dy, q)
    if event == EV_UNLOCK1:
        z[Z_LOCK1] = 0.0
        z[Z_DIR1] = 1.0 if q[Q_TC1] >= 0.0 else -1.0
        z[Z_SWITCHES] += 1.0
        return 1
    if event == EV_UNLOCK2:
        z[Z_LOCK2] = 0.0
        z[Z_DIR2] = 1.0 if q[Q_TC2] >= 0.0 else -1.0
        z[Z_SWITCHES] += 1.0
        return 1
    # A slipping clutch reached zero slip: lock if it can carry the torque locking demands.
    i = 1 if event == EV_CROSS1 else 2
    other_locked = z[Z_LOCK2] > 0.5 if i == 1 else z[Z_LOCK1] > 0.5
    if not other_locked:
        r = p[R_1] if i == 1 else p[R_2]
        trial = y.copy()
        w1 = (p[I_1] * y[Y_W1] + r * p[I_2] * y[Y_W2]) / (p[I_1] + r * r * p[I_2])
        trial[Y_W1] = w1
        trial[Y_W2] = r * w1
        zt = z.copy()
        zt[Z_LOCK1 if i == 1 else Z_LOCK2] = 1.0
        _evaluate(trial, zt, p, P_d1, P_d2, T_e, dy, q)
        required = abs(q[Q_TC1] if i == 1 else q[Q_TC2])
        capacity = q[Q_CAP1] if i == 1 else q[Q_CAP2]
        if required <= capacity:
            loss = kinetic_energy(y, p) - kinetic_energy(trial, p)
            y[Y_W1] = trial[Y_W1]
            y[Y_W2] = trial[Y_W2]
            y[Y_ECL1 if i == 1 else Y_ECL2] += loss
            z[Z_LOCK1 if i == 1 else Z_LOCK2] = 1.0
            z[Z_SWITCHES] += 1.0
            return 1
    z[Z_DIR1 if i == 1 else Z_DIR2] *= -1.0
    return 0


@njit(cache=True)
def _locate(y, k1, z, p, P_d1, P_d2, T_e, event, g_lo, g_hi, h_guess, h_hi, y1, k2, k3, k4, tmp, q, dy, gm):
    """Substep length that ends just past the event's zero crossing (g < 0), with that state in y1.

    Secant iterations on the bracket [0, h_hi] starting from the linear
    interpolant h_guess.  Ending past the crossing keeps the new mode consistent:
    an unlocked clutch starts slipping in the direction of its torque, a locked
    one is projected from a slip of the new sign, so the same event cannot fire
    again at once (no chatter).
    """
    lo, hi = 0.0, h_hi
    h = h_guess
    last = h_hi
    for _ in range(4):
        _rk4(y, k1, z, p, P_d1, P_d2, T_e, h, y1, k2, k3, k4, tmp, q)
        last = h
        _evaluate(y1, z, p, P_d1, P_d2, T_e, dy, q)
        event_values(y1, z, p, q, gm)
        g = gm[event]
        if g < 0.0:
            hi, g_hi = h, g
        else:
            lo, g_lo = h, g
        if hi - lo <= 1e-9 * h_hi:
            break
        h = lo + (hi - lo) * g_lo / (g_lo - g_hi)
        if not (lo < h < hi):
            h = 0.5 * (lo + hi)
    if last != hi:
        _rk4(y, k1, z, p, P_d1, P_d2, T_e, hi, y1, k2, k3, k4, tmp, q)
    return hi


@njit(cache=True)
def exhaust(y, z, p, P_d1, P_d2):
    """A filled slot element with a fill time, no command and its pressure gone is exhausted (in place): its
    next command starts a new fill.  Not in a gearbox without ``refill`` (the thesis's two-speed: eq. (21)'s
    fill time counts once, from the first command)."""
    if p[REFILL] == 0.0:
        return
    for slot, P_d, iy, idy, fill, left in ((S1, P_d1, Y_PC1, Y_DPC1, Z_FILL1, Z_FILL1_LEFT),
                                           (S2, P_d2, Y_PC2, Y_DPC2, Z_FILL2, Z_FILL2_LEFT)):
        if (P_d <= 0.0 and z[fill] == FILL_DONE and p[slot + _FILL] > 0.0
                and abs(y[iy]) < EXHAUSTED_PRESSURE and abs(y[idy]) < EXHAUSTED_RATE):
            y[iy] = 0.0
            y[idy] = 0.0
            z[fill] = FILL_NONE
            z[left] = 0.0


@njit(cache=True)
def start_fill(z, p, P_d1, P_d2):
    """A slot whose element is unfilled starts filling at its first command > 0 (eq. 21's fill time)."""
    if z[Z_FILL1] == FILL_NONE and P_d1 > 0.0:
        z[Z_FILL1] = FILL_FILLING
        z[Z_FILL1_LEFT] = p[S1 + _FILL]
    if z[Z_FILL2] == FILL_NONE and P_d2 > 0.0:
        z[Z_FILL2] = FILL_FILLING
        z[Z_FILL2_LEFT] = p[S2 + _FILL]


@njit(cache=True)
def end_fill(z):
    """Mark a slot whose fill time has run out as filled; True if one did."""
    ended = False
    for fill, left in ((Z_FILL1, Z_FILL1_LEFT), (Z_FILL2, Z_FILL2_LEFT)):
        if z[fill] == FILL_FILLING and z[left] <= 1e-12:
            z[fill] = FILL_DONE
            z[left] = 0.0
            ended = True
    return ended


@njit(cache=True)
def fill_left(z, h):
    """The step h, shortened to end where a filling slot's fill time runs out."""
    if z[Z_FILL1] == FILL_FILLING:
        h = min(h, z[Z_FILL1_LEFT])
    if z[Z_FILL2] == FILL_FILLING:
        h = min(h, z[Z_FILL2_LEFT])
    return h


@njit(cache=True)
def count_fill(z, h):
    """Count a step of h off the fill time of each filling slot."""
    if z[Z_FILL1] == FILL_FILLING:
        z[Z_FILL1_LEFT] -= h
    if z[Z_FILL2] == FILL_FILLING:
        z[Z_FILL2_LEFT] -= h


@njit(cache=True)
def advance(y, z, p, P_d1, P_d2, T_e, dt, n_samples, out, angles):
    """Advance (y, z) by dt under constant commands, writing n_samples truth rows into out.

    ``angles`` (n_samples x 3) receives the shaft angles theta_1, theta_2, theta_wf (rad) at the
    same instants: with the speeds of the truth rows they are what the toothed-wheel sensors
    interpolate their edge times from.

    Fixed-step RK4 whose substep is limited by ``max_substep`` and by the tire
    slip time constant (the stiffest mode); the end of the fill delay and every
    lock/unlock event are hit exactly by shortening the substep (events located
    by secant iteration, see _locate).  The derivative at the end of a substep
    is reused as the first stage of the next.
    """
    n = y.shape[0]
    k1 = np.empty(n)
    k2 = np.empty(n)
    k3 = np.empty(n)
    k4 = np.empty(n)
    kn = np.empty(n)
    tmp = np.empty(n)
    y1 = np.empty(n)
    q = np.empty(N_Q)
    g0 = np.empty(4)
    g1 = np.empty(4)
    gm = np.empty(4)
    sample_dt = dt / n_samples
    exhaust(y, z, p, P_d1, P_d2)
    start_fill(z, p, P_d1, P_d2)
    fresh = True
    for s in range(n_samples):
        left = sample_dt
        events = 0
        while left > 1e-12 * sample_dt:
            if end_fill(z):
                fresh = True
            if fresh:
                _evaluate(y, z, p, P_d1, P_d2, T_e, k1, q)
                event_values(y, z, p, q, g0)
                lam = q[Q_LAMBDA]
                fresh = False
            h = min(left, p[H_MAX], STABLE_STEP / lam)
            h = min(h, fill_left(z, h))
            _rk4(y, k1, z, p, P_d1, P_d2, T_e, h, y1, k2, k3, k4, tmp, q)
            _evaluate(y1, z, p, P_d1, P_d2, T_e, kn, q)
            event_values(y1, z, p, q, g1)
            event = EV_NONE
            frac = 1.0
            for e in range(4):
                if g1[e] < 0.0 and g0[e] >= 0.0:
                    th = g0[e] / (g0[e] - g1[e])
                    if th < frac:
                        frac = th
                        event = e
            if event != EV_NONE:
                h = _locate(y, k1, z, p, P_d1, P_d2, T_e, event, g0[event], g1[event], frac * h, h,
                            y1, k2, k3, k4, tmp, q, kn, gm)
            for i in range(n):
                y[i] = y1[i]
            left -= h
            z[Z_T] += h
            count_fill(z, h)
            if event != EV_NONE:
                apply_event(y, z, p, P_d1, P_d2, T_e, event, kn, q)
                fresh = True
                events += 1
                if events > MAX_EVENTS:
                    raise RuntimeError("plant model: clutch lock/unlock events chatter within one sample; "
                                       "the parameters or commands are inconsistent")
            else:
                for i in range(n):
                    k1[i] = kn[i]
                for e in range(4):
                    g0[e] = g1[e]
                lam = q[Q_LAMBDA]
        if end_fill(z):
            fresh = True
        write_truth(y, z, p, P_d1, P_d2, T_e, out[s], kn, q)
        for i in range(3):
            angles[s, i] = y[Y_TH1 + i]




@njit(cache=True)
def write_truth(y, z, p, P_d1, P_d2, T_e, row, dy, q):
    """Fill one truth row (TRUTH_FIELDS order) from the state."""
    _evaluate(y, z, p, P_d1, P_d2, T_e, dy, q)
    row[0] = z[Z_T]
    for i in range(11):
        row[1 + i] = y[i]
    row[12] = q[Q_TC1]
    row[13] = q[Q_TC2]
    row[14] = z[Z_LOCK1]
    row[15] = z[Z_LOCK2]
    row[16] = dy[Y_V]
    row[17] = dy[Y_W2]
    row[18] = T_e
    row[19] = P_d1
    row[20] = P_d2
    row[21] = z[Z_FILL2]
    row[22] = y[Y_WENG]
    row[23] = kinetic_energy(y, p)
    row[24] = spring_energy(y, p)
    row[25] = y[Y_EDAMP]
    row[26] = y[Y_ECL1]
    row[27] = y[Y_ECL2]
    row[28] = y[Y_ETIRE]
    row[29] = y[Y_EAERO]
    row[30] = z[Z_SWITCHES]


def derivatives(y, z, p, P_d1, P_d2, T_e):
    """dy/dt and the derived quantities q (Q_* indices) at (y, z): for tests and the reference solver."""
    dy = np.empty(N_Y)
    q = np.empty(N_Q)
    _evaluate(y, z, p, P_d1, P_d2, T_e, dy, q)
    return dy, q


#: the edge-time sensors' edge search (:func:`.sensors.hermite_time`) compiled: the same operations in the
#: same order, so the same times bit for bit (tests/test_sensors.py), without a Python call per Newton step
hermite_time_compiled = njit(cache=True)(hermite_time)
