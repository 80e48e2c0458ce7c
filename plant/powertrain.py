"""Bus-free API of the powertrain model: a state, its quasi-steady start, and a step.

>>> params = PlantParams()
>>> state = initial_state(params, V=8.0)
>>> truth = step(state, P_d1=250.0, P_d2=0.0, dt=0.016, samples=4)
>>> truth["V"]          # four 4 ms truth samples
"""
from __future__ import annotations

import math

import numpy as np
from scipy.optimize import fsolve

from . import model as m
from ..gearbox import EXHAUSTED_PRESSURE, NEUTRAL, REVERSE, Gearbox
from .params import RK4_LIMIT, ParameterError, PlantParams
from .truth import N_TRUTH, TRUTH_DTYPE

__all__ = ["PlantState", "initial_state", "standstill_state", "step", "set_pair", "set_brake", "kernel_parameters",
           "energy_residual", "gear_ratio", "grade_force", "BRAKE_FRONT_SHARE"]

#: standard gravity, m/s^2
G = 9.80665
#: share of the wheel brake torque on the front axle (a typical passenger car's brake balance)
BRAKE_FRONT_SHARE = 0.7
#: rad/s^2 and m/s^2: the largest residual of the quasi-steady balance (:func:`initial_state`) that is accepted as
#: solved when fsolve's step tolerance is not met (round-off of accelerations of order 100 rad/s^2 is ~1e-12)
STEADY_RESIDUAL = 1e-9


def grade_force(M_h: float, grade: float) -> float:
    """Downhill force of the grade on the vehicle, N: ``M_h g sin(atan(grade / 100))``, grade in per cent."""
    return M_h * G * math.sin(math.atan(grade / 100.0)) if grade else 0.0


def kernel_parameters(params: PlantParams, gearbox: Gearbox, pair: int, grade: float = 0.0,
                      T_brake: float = 0.0) -> np.ndarray:
    """The kernel's parameter vector: PlantParams, then the block of :mod:`.model` (gearbox, road, slots).

    Slot 1 is the element of ``gearbox.pair(pair)`` engaged in gear ``pair`` only, slot 2 the one of gear
    ``pair + 1`` (of the reverse pair: R's own element, at R's negative speed ratio, and its partner's,
    :meth:`~shiftbench.gearbox.Gearbox.pair_gears`); ``grade`` in per cent (uphill > 0), ``T_brake`` the wheel
    brake torque, N m, split :data:`BRAKE_FRONT_SHARE` to the front axle.
    """
    block = [gearbox.I_1, gearbox.I_2, gearbox.final_drive, grade_force(params.M_h, grade),
             T_brake * BRAKE_FRONT_SHARE, T_brake * (1.0 - BRAKE_FRONT_SHARE), float(gearbox.refill)]
    for ratio, name in zip((gearbox.ratio(g) for g in gearbox.pair_gears(pair)), gearbox.pair(pair)):
        e = gearbox.element(name)
        block += [ratio, e.A, e.mu_static, e.mu_slope, float(e.order), e.tau or 0.0, e.omega_n or 0.0,
                  e.zeta or 0.0, e.fill_time]
    return np.concatenate([params.as_array(), block])


class PlantState:
    """Continuous state ``y`` and discrete state ``z`` of the model (see :mod:`.model`), on one pair.

    ``gearbox`` (default: the two-speed gearbox of ``params``, :meth:`PlantParams.gearbox`) and the lower
    gear ``pair`` of the single-step pair in the slots; ``elements``: the pressure state
    ``(P, dP, fill phase, fill time left)`` of every element not in a slot (held ones at line pressure).
    """

    __slots__ = ("params", "gearbox", "pair", "grade", "T_brake", "elements", "p", "y", "z")

    def __init__(self, params: PlantParams, y, z, gearbox: Gearbox | None = None, pair: int = 1,
                 grade: float = 0.0, T_brake: float = 0.0, elements: dict | None = None):
        self.params = params
        self.gearbox = gearbox or params.gearbox()
        self.pair = pair
        self.grade, self.T_brake = float(grade), float(T_brake)
        self.elements = dict(elements or {})
        self.p = kernel_parameters(params, self.gearbox, pair, grade, T_brake)
        self.y = np.asarray(y, dtype=float)
        self.z = np.asarray(z, dtype=float)

    def copy(self):
        return PlantState(self.params, self.y.copy(), self.z.copy(), self.gearbox, self.pair, self.grade,
                          self.T_brake, self.elements)

    @property
    def slots(self) -> tuple:
        """Names of the elements in slot 1 and slot 2."""
        return self.gearbox.pair(self.pair)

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
        """The engaged gear (1-based position in the gearbox, or ``REVERSE``), 0 while both slots slip."""
        if not (self.lock_1 or self.lock_2):
            return NEUTRAL
        return self.gearbox.pair_gears(self.pair)[0 if self.lock_1 else 1]

    @property
    def shaft_angles(self):
        """Angles (rad) of the input shaft, the transmission output and the driven wheel."""
        return self.y[m.Y_TH1:m.Y_THWF + 1]

    @property
    def engine_angle(self):
        """Engine (crank) angle, rad."""
        return float(self.y[m.Y_THE])


def _tire_force(k, v_wheel, V, v_reg):
    return k * (v_wheel - V) / np.sqrt(v_wheel**2 + v_reg**2)


def initial_state(params: PlantParams, V=8.0, P_c1=250.0, T_e=None, gearbox: Gearbox | None = None, gear: int = 1,
                  grade: float = 0.0, T_brake: float = 0.0, w_idle: float | None = None) -> PlantState:
    """Quasi-steady state in ``gear`` (default first) at vehicle speed ``V`` (m/s), eq. (4) mode.

    The gear's slot element is locked with pressure ``P_c1`` (kPa; C1 in the two-speed's first gear), the
    other slot empty; the pair is (gear, gear + 1), (gear - 1, gear) in the top gear.  Shaft twists and
    tire slips are those of steady acceleration under ``T_e`` against the road load (``grade`` per cent,
    ``T_brake`` N m at the wheels): every inertia accelerates as the kinematics demand (dw_e = dw_1,
    dw_2 = R_g dw_1, dw_wf = R_d dw_2, constant tire slip ratios) and the shaft torques do not
    change (w_e = w_1, w_wf = R_d w_2).

    ``V = 0`` with the engine's idle speed ``w_idle`` (rad/s) is a standstill start
    (:func:`standstill_state`; ``P_c1`` and ``T_e`` do not apply).
    """
    if V == 0 and w_idle is not None:
        return standstill_state(params, w_idle, gearbox, gear, grade, T_brake)
    if not V > 0:
        raise ParameterError(f"initial vehicle speed V = {V!r} m/s must be > 0 (0: a standstill start, which needs "
                             f"the engine's idle speed)")
    p = params
    gearbox = _checked_gearbox(params, gearbox, gear)
    pair = min(gear, gearbox.top - 1)
    locked = 1 if gear == pair else 2
    kp = kernel_parameters(params, gearbox, pair, grade, T_brake)
    T_e = p.T_e if T_e is None else T_e
    R_g, R_d = gearbox.ratio(gear), gearbox.final_drive
    J1 = gearbox.I_1 + gearbox.I_2 * R_g**2
    F_g, T_bf, T_br = kp[m.F_GRADE], kp[m.T_BRAKE_F], kp[m.T_BRAKE_R]

    def residual(u):
        T_i, T_s, vf, vr = u
        F_rf = _tire_force(p.k_1, vf, V, p.v_reg)
        F_rr = _tire_force(p.k_2, vr, V, p.v_reg)
        F_a = p.k_3 * V * abs(V) + p.k_4 * V / np.sqrt(V**2 + p.v_reg**2)
        a = (F_rf + F_rr - F_a - F_g) / p.M_h
        dw1 = (T_i - R_g * R_d * T_s) / J1
        dw_e = (T_e - T_i) / p.I_e
        dw_wf = (T_s - p.h_f * F_rf - T_bf * vf / np.sqrt(vf**2 + p.v_reg**2)) / p.I_wf
        dw_wr = (-p.h_r * F_rr - T_br * vr / np.sqrt(vr**2 + p.v_reg**2)) / p.I_wr
        return [
            (dw_e - dw1),
            (dw_wf - R_d * R_g * dw1),
            (p.h_f * dw_wf - a * vf / V),
            (p.h_r * dw_wr - a * vr / V),
        ]

    T_s0 = T_e / (R_g * R_d)
    u, info, ok, msg = fsolve(residual, [T_e, T_s0, V * 1.001, V], full_output=True, xtol=1e-13)
    # xtol = 1e-13 asks more than round-off allows where the slips are small (engine torque near the road load):
    # fsolve then stops short of it at a point that solves the balance all the same
    if ok != 1 and not np.max(np.abs(residual(u))) <= STEADY_RESIDUAL:
        raise ParameterError(f"no quasi-steady state in gear {gear} at V = {V} m/s: {' '.join(msg.split())}")
    T_i, T_s, vf, vr = u
    w_wf = vf / p.h_f
    w_2 = w_wf / R_d
    w_1 = w_2 / R_g
    y = np.zeros(m.N_Y)
    y[[m.Y_WE, m.Y_W1, m.Y_W2, m.Y_WWF, m.Y_WWR, m.Y_TI, m.Y_TS, m.Y_V, m.Y_PC1 if locked == 1 else m.Y_PC2]] = (
        w_1, w_1, w_2, w_wf, vr / p.h_r, T_i, T_s, V, P_c1)
    z = np.zeros(m.N_Z)
    z[m.Z_LOCK1 if locked == 1 else m.Z_LOCK2] = 1.0
    z[m.Z_FILL1 if locked == 1 else m.Z_FILL2] = m.FILL_DONE
    z[m.Z_DIR1] = 1.0
    z[m.Z_DIR2] = 1.0
    open_ratio = kp[m.R_2 if locked == 1 else m.R_1]
    # > 0 for an upshift (slot 2 the faster gear)
    z[m.Z_DIR2 if locked == 1 else m.Z_DIR1] = 1.0 if w_1 - w_2 / open_ratio >= 0 else -1.0
    state = PlantState(params, y, z, gearbox, pair, grade, T_brake, _parked(gearbox, pair))
    P_d = (P_c1, 0.0) if locked == 1 else (0.0, P_c1)
    _, q = m.derivatives(state.y, state.z, state.p, *P_d, T_e)
    torque, capacity = (q[m.Q_TC1], q[m.Q_CAP1]) if locked == 1 else (q[m.Q_TC2], q[m.Q_CAP2])
    if abs(torque) > capacity:
        e = gearbox.element(state.slots[locked - 1])
        need = abs(torque) / (e.A * e.mu_static)
        raise ParameterError(f"pressure P_c1 = {P_c1} kPa cannot hold {'first gear' if gear == 1 else f'gear {gear}'} ({e.name}): need >= {need:.1f} kPa")
    return state


def _checked_gearbox(params: PlantParams, gearbox: Gearbox | None, gear: int) -> Gearbox:
    """The gearbox of a start (default: the two-speed of ``params``), refused if ``gear`` is not one of its gears or an
    element's actuator is too fast for the kernel's substep."""
    gearbox = gearbox or params.gearbox()
    if not (isinstance(gear, int) and 1 <= gear <= gearbox.top):
        raise ParameterError(f"initial gear {gear!r} is not one of 1..{gearbox.top} of gearbox {gearbox.name!r}")
    for e in gearbox.elements:   # as PlantParams.check does for the two-speed's actuators
        rate = 1 / e.tau if e.order == 1 else e.omega_n * (1 + 2 * e.zeta)
        if params.max_substep * rate > RK4_LIMIT:
            raise ParameterError(f"gearbox {gearbox.name!r} element {e.name}: its actuator (rate {rate:.3g} 1/s) needs "
                                 f"PlantParams.max_substep <= {RK4_LIMIT / rate:.3g} s (RK4 stability), not "
                                 f"{params.max_substep:g} s")
    return gearbox


def standstill_state(params: PlantParams, w_idle: float, gearbox: Gearbox | None = None, gear: int = 1,
                     grade: float = 0.0, T_brake: float = 0.0) -> PlantState:
    """The car at rest in first gear with the engine idling at ``w_idle`` (rad/s): a standstill start.

    Slot 1 (the first-gear element the 1-2 upshift releases, the launch clutch: docs/drive.md) is filled at zero
    pressure and open (unlocked, slipping at w_1 - w_2/R_1 = w_idle), slot 2 empty; engine and input shaft turn at
    ``w_idle`` with no torque between them (nothing loads the input), the output shaft, the wheels and the car are at
    rest and both shafts untwisted.  Steady under zero engine brake torque on a level road without brakes; a
    grade (per cent) is held by the brakes (``T_brake``, N m at the wheels) through the kernel's regularised brake
    and tire laws (:mod:`.model`), as a car held on the brake creeps at a speed of order ``v_reg``.
    """
    if not (math.isfinite(w_idle) and w_idle > 0):
        raise ParameterError(f"idle speed {w_idle!r} rad/s of a standstill start must be > 0")
    gearbox = _checked_gearbox(params, gearbox, gear)
    if gear != 1:
        raise ParameterError(f"a standstill start is in first gear (its element the launch clutch), not gear {gear}")
    y = np.zeros(m.N_Y)
    y[m.Y_WE] = y[m.Y_W1] = w_idle
    z = np.zeros(m.N_Z)
    z[m.Z_FILL1] = m.FILL_DONE
    z[m.Z_DIR1] = z[m.Z_DIR2] = 1.0   # both slip forward: w_1 > w_2 / R_i = 0
    return PlantState(params, y, z, gearbox, 1, grade, T_brake, _parked(gearbox, 1))


def _parked(gearbox: Gearbox, pair: int) -> dict:
    """Pressure states of the elements outside the slots of ``pair``: held at line pressure, or exhausted."""
    held = gearbox.held(pair)
    return {e.name: (gearbox.line_pressure, 0.0, m.FILL_DONE, 0.0) if e.name in held else (0.0, 0.0, m.FILL_NONE, 0.0)
            for e in gearbox.elements if e.name not in gearbox.pair(pair)}


#: (pressure, its rate, fill phase, fill time left) of slot 1 and slot 2 in y / z
_SLOT_STATE = ((m.Y_PC1, m.Y_DPC1, m.Z_FILL1, m.Z_FILL1_LEFT), (m.Y_PC2, m.Y_DPC2, m.Z_FILL2, m.Z_FILL2_LEFT))


def set_pair(state: PlantState, pair: int):
    """Load the pair ``pair`` (the single-step pair (pair, pair + 1), or the reverse pair) into the slots of
    ``state`` (in place).

    The switch happens in a gear of both pairs (the elements of the engaged gear stay engaged), or in neutral:
    no gear engaged and every slot element that leaves the slots exhausted (below ``EXHAUSTED_PRESSURE``: the
    gear train is open whatever the held elements do, as for N -> R and R -> N on first gear's and reverse's
    shared launch element).  Naming a pair without the engaged gear, or a switch in the middle of a shift (an
    element that would leave carrying pressure), is a :class:`ParameterError` and changes nothing.  A new slot
    element takes its pressure state: an old slot element's as it was, a held one's line pressure (filled) --
    exhausted in neutral, where the held element it was lets go as the new pair's is applied -- and an exhausted
    one's none (it must fill again).  Outside the new slots every element engaged in both gears of the new pair is
    held at line pressure and every other one exhausted.  A slot is locked if its gear is the engaged one (the gear
    stays engaged when it is in the new pair); a slipping slot transmits torque in the direction of its slip.
    """
    box = state.gearbox
    if pair == state.pair:
        return
    gears = box.pair_gears(pair)   # a ParameterError for a gear without a pair
    gear = state.gear
    y, z = state.y, state.z
    old = [(y[iy], y[idy], z[fill], z[left]) for iy, idy, fill, left in _SLOT_STATE]
    neutral = gear == NEUTRAL
    if neutral:
        pressed = [name for name, (P, *_) in zip(state.slots, old)
                   if name not in box.pair(pair) and abs(P) >= EXHAUSTED_PRESSURE]
        if pressed:
            raise ParameterError(f"pair {_pair_name(box, pair)} cannot be loaded in the middle of a shift (no gear "
                                 f"engaged, {', '.join(pressed)} still under pressure)")
    elif gear not in gears:
        raise ParameterError(f"pair {_pair_name(box, pair)} cannot be loaded in gear {gear}: it is not one of its "
                             f"gears")
    line = (box.line_pressure, 0.0, m.FILL_DONE, 0.0)
    for source, (iy, idy, fill, left) in zip(box.slot_sources(state.pair, pair, neutral), _SLOT_STATE):
        y[iy], y[idy], z[fill], z[left] = (old[source] if source in (0, 1) else line if source == "held"
                                           else (0.0, 0.0, m.FILL_NONE, 0.0))
    state.elements = _parked(box, pair)
    state.pair = pair
    state.p = kernel_parameters(state.params, box, pair, state.grade, state.T_brake)
    for i, (lock, direction) in enumerate(((m.Z_LOCK1, m.Z_DIR1), (m.Z_LOCK2, m.Z_DIR2))):
        z[lock] = 1.0 if not neutral and gear == gears[i] else 0.0
        if not z[lock]:
            z[direction] = 1.0 if y[m.Y_W1] - y[m.Y_W2] / state.p[(m.R_1, m.R_2)[i]] >= 0 else -1.0


def _pair_name(box: Gearbox, pair: int) -> str:
    low, high = box.pair_gears(pair)
    return f"(R, {high})" if low == REVERSE else f"({low}, {high})"


def set_brake(state: PlantState, T_brake: float):
    """Apply the wheel brake torque ``T_brake`` (N m, both axles, split :data:`BRAKE_FRONT_SHARE` to the front) from
    the next step on."""
    state.T_brake = float(T_brake)
    state.p[m.T_BRAKE_F] = T_brake * BRAKE_FRONT_SHARE
    state.p[m.T_BRAKE_R] = T_brake * (1.0 - BRAKE_FRONT_SHARE)


def step(state: PlantState, P_d1: float, P_d2: float, dt: float, samples: int = 1, T_e=None, angles=None):
    """Advance ``state`` in place by ``dt`` seconds under constant pressure commands (kPa) of the two slots.

    Returns ``samples`` truth rows (a numpy structured array with the fields of
    :data:`TRUTH_FIELDS`) taken at equal intervals, the last at the end of ``dt``.
    ``angles``: an optional (samples, 3) float array that receives the shaft angles
    (rad, :attr:`PlantState.shaft_angles`) at the same instants.  A slot element without command
    whose pressure is gone is exhausted first (:func:`.model.exhaust`).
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
