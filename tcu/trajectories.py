"""Desired trajectories of the shift (Figs. 3.2, 3.3) from the TCU's nominal model.

Quasi-steady gear (converter locked, both shafts twisted but not twisting faster,
road load ``F_L`` constant over the shift): with clutch ``i`` carrying ``T_c``,
chapter 2 gives

    J_eng dw_1 = T_e - T_c                       (engine + upstream, eqs. 2, 4)
    J_veh dw_2 = T_c / R_i - R_d h_f F_L          (downstream + wheels + mass, eqs. 11, 15-18)

with ``dw_2 = R_i dw_1`` in gear ``i``, so the output acceleration is
``A_o = (T_e/R_i - R_d h_f F_L) / (J_veh + J_eng/R_i^2)`` and the output torque
``T_s = (T_c/R_i - I_2 A_o)/R_d``.  The TCU learns ``F_L`` from the quality
indicator at shift start (first gear) and predicts the second-gear value, the
thesis's "target quality indicator value" (§3.2.1 c, §3.2.2, §3.2.3).

Speed phase: the on-coming slip ``s = w_1 - w_2/R_2`` is taken from its value
``s0`` at trigger #3 to ``-lock_margin`` in ``speed_time`` along a smooth
trapezoid of slip rate (half-cosine edges of ``speed_edge * speed_time``), and a
slip-error correction ``slip_gain (s - s_d)`` keeps the plan honest under model
error.  The closing rate ``rho = -ds/dt`` needs the inertia torque
``J_eng (rho - A_o/R_2)`` on top of ``T_e`` (both clutches slipping, C1 empty),
so that

    A_od = A_end + G_A rho,   G_A = (J_eng/R_2) / (J_veh + J_eng/R_2^2)

and the torque-based variant's ``T_sd`` follows from the same balance.  A plan of
``levels`` (Figs. 3.2/3.3 as printed: the end level from the gear ratio and the level
at shift start, and a desired shift time) has neither the edges nor the correction:
one closing rate ``(s0 + lock_margin)/speed_time``, so one level of ``A_od`` over
``speed_time``, then ``A_end``.
"""
from __future__ import annotations

import dataclasses
import math

from .calibration import Calibration

# The desired slip ends slightly past zero so that the clutch surely crosses and locks.
LOCK_MARGIN = 1.0  # rad/s


def effective_inertia(cal: Calibration, gear: int) -> float:
    """Inertia referred to w_2 in gear ``gear`` with the converter locked, kg m^2."""
    r = cal.gear_ratio(gear)
    return cal.J_vehicle + cal.J_engine / r**2


def quasi_steady_A_o(cal: Calibration, gear: int, T_e: float, load: float) -> float:
    """Output acceleration dw_2/dt (rad/s^2) in gear ``gear`` under T_e (N m) and road load (N)."""
    r = cal.gear_ratio(gear)
    return (T_e / r - cal.R_d * cal.h_f * load) / effective_inertia(cal, gear)


def quasi_steady_T_s(cal: Calibration, gear: int, T_e: float, load: float) -> float:
    """Output shaft torque (N m) in gear ``gear`` under T_e and road load."""
    r = cal.gear_ratio(gear)
    A = quasi_steady_A_o(cal, gear, T_e, load)
    T_c = T_e - cal.J_engine * A / r
    return (T_c / r - cal.I_2 * A) / cal.R_d


def load_from_A_o(cal: Calibration, gear: int, T_e: float, A_o: float) -> float:
    """Road load F_L (N) that explains a measured quasi-steady output acceleration."""
    r = cal.gear_ratio(gear)
    return (T_e / r - effective_inertia(cal, gear) * A_o) / (cal.R_d * cal.h_f)


def load_from_T_s(cal: Calibration, gear: int, T_e: float, T_s: float) -> float:
    """Road load F_L (N) that explains a measured quasi-steady output torque (T_s is affine in F_L)."""
    at0 = quasi_steady_T_s(cal, gear, T_e, 0.0)
    at1 = quasi_steady_T_s(cal, gear, T_e, 1.0)
    return (T_s - at0) / (at1 - at0)


def slip_rate_shape(x: float, edge: float) -> float:
    """Unit-mean slip-rate profile on x in [0, 1]: half-cosine rise and fall over ``edge``, flat between."""
    if x <= 0.0 or x >= 1.0:
        return 0.0
    c = 1.0 / (1.0 - edge)
    if edge > 0.0 and x < edge:
        return c * 0.5 * (1.0 - math.cos(math.pi * x / edge))
    if edge > 0.0 and x > 1.0 - edge:
        return c * 0.5 * (1.0 - math.cos(math.pi * (1.0 - x) / edge))
    return c


def slip_shape_integral(x: float, edge: float) -> float:
    """Integral of :func:`slip_rate_shape` from 0 to x (0 at x <= 0, 1 at x >= 1)."""
    if x <= 0.0:
        return 0.0
    if x >= 1.0:
        return 1.0
    c = 1.0 / (1.0 - edge)

    def rise(u):  # integral of the rising edge from 0 to u <= edge
        return c * 0.5 * (u - edge / math.pi * math.sin(math.pi * u / edge)) if edge > 0.0 else 0.0

    if x < edge:
        return rise(x)
    if x <= 1.0 - edge:
        return rise(edge) + c * (x - edge)
    return 1.0 - rise(1.0 - x)


@dataclasses.dataclass
class Desired:
    """Desired values at one instant of the speed phase."""

    rho: float     # rad/s^2, desired closing rate of the on-coming slip (-ds/dt)
    s_d: float     # rad/s, desired on-coming slip
    A_od: float    # rad/s^2, desired output acceleration
    T_sd: float    # N m, desired output shaft torque
    T_c2d: float   # N m, on-coming torque the plan needs


@dataclasses.dataclass
class SpeedPlan:
    """The desired speed-phase trajectory started at ``t_start`` from on-coming slip ``s0``."""

    cal: Calibration
    t_start: float
    s0: float
    load: float    # N, road load learnt at shift start
    levels: bool = False   # Figs. 3.2/3.3's levels: no edges (speed_edge 0), no correction (slip_gain 0)

    def slip(self, t: float) -> tuple[float, float]:
        """Desired slip s_d (rad/s) and closing rate rho_d = -ds_d/dt (rad/s^2) at time t."""
        T = self.cal.speed_time
        edge = 0.0 if self.levels else self.cal.speed_edge
        x = (t - self.t_start) / T
        span = self.s0 + LOCK_MARGIN
        s_d = self.s0 - span * slip_shape_integral(x, edge)
        return s_d, span / T * slip_rate_shape(x, edge)

    def desired(self, t: float, s: float, T_e: float, t_s: float | None = None) -> Desired:
        """Desired trajectory at time t given the on-coming slip s measured at time t_s (default t) and T_e."""
        cal = self.cal
        s_d, rho_d = self.slip(t)
        s_ref = s_d if t_s is None else self.slip(t_s)[0]
        rho = rho_d + (0.0 if self.levels else cal.slip_gain) * (s - s_ref)
        A_end = quasi_steady_A_o(cal, 2, T_e, self.load)
        G_A = (cal.J_engine / cal.R_2) / effective_inertia(cal, 2)
        A_od = A_end + G_A * rho
        T_c2d = T_e + cal.J_engine * (rho - A_od / cal.R_2)
        T_sd = (T_c2d / cal.R_2 - cal.I_2 * A_od) / cal.R_d
        return Desired(rho, s_d, A_od, T_sd, T_c2d)
