"""Physical parameters of the powertrain of chapter 2, with the Table 4.1 defaults.

Units are SI throughout, pressure in kPa: with ``A_i`` = 6.045 (Table 4.1 prints
"m^3"; read it as area x effective radius in units that make ``T = P*A*mu``
come out in N*m for P in kPa) a clutch at 100 kPa carries about 103 N*m, the
size of the first-gear input torque.  ``omega_n`` is Table 4.1's 8 Hz in rad/s.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..gearbox import Gearbox, load_gearbox
from ..params import ParameterError, ParameterSet, kind_of, param

__all__ = ["PlantParams", "ParameterError", "STABLE_STEP", "MAX_SUBSTEPS_PER_SECOND"]

#: the two-speed gearbox of Table 4.1 (plant/gearboxes/two-speed.toml): the owner of the defaults of
#: PlantParams' gearbox fields (R_1 ... dt_c2), which PlantParams.gearbox() turns back into a Gearbox
TWO_SPEED = load_gearbox("two-speed")
_C1, _C2 = (TWO_SPEED.element(name) for name in TWO_SPEED.pair(1))

#: the kernel's substep is at most STABLE_STEP tire slip time constants (RK4 is stable for real
#: eigenvalues down to -2.785/h)
STABLE_STEP = 2.0
#: |h lambda| RK4 keeps stable for the oscillatory modes (2.83 on the imaginary axis, 2.785 on the real one)
RK4_LIMIT = 2.5
#: worst-case integration substeps per simulated second a parameter set may need (10x Table 4.1's)
MAX_SUBSTEPS_PER_SECOND = 1e6


@dataclasses.dataclass(frozen=True)
class PlantParams(ParameterSet):
    """Parameters of the powertrain model (Table 4.1 unless noted); TOML table ``[plant]``."""

    TOML_TABLE = "plant"

    I_e: float = param(0.1995, "kg m^2", "positive", "engine + torque-converter pump inertia", lo=0.01, hi=10)
    I_1: float = param(TWO_SPEED.I_1, "kg m^2", "positive", "transmission upstream inertia", lo=0.001, hi=10)
    I_2: float = param(TWO_SPEED.I_2, "kg m^2", "positive", "transmission downstream inertia", lo=0.001, hi=10)
    I_wf: float = param(0.8822, "kg m^2", "positive", "front (driven) wheel inertia", lo=0.05, hi=50)
    I_wr: float = param(0.8822, "kg m^2", "positive", "rear (undriven) wheel inertia", lo=0.05, hi=50)
    K_s1: float = param(1399.0, "N m/rad", "positive", "input shaft (locked converter) stiffness", lo=10, hi=1000000.0)
    K_s2: float = param(6221.0, "N m/rad", "positive", "output shaft / driveline stiffness", lo=10, hi=1000000.0)
    C_e: float = param(41.97, "N m s/rad", "nonnegative", "upstream damping, T_fu = C_e (w_e - w_1)", lo=0, hi=10000.0)
    C_t: float = param(186.63, "N m s/rad", "nonnegative", "downstream damping, T_fd = C_t (R_d w_2 - w_wf)", lo=0, hi=10000.0)
    M_h: float = param(1644.0, "kg", "positive", "vehicle mass", lo=100, hi=100000.0)
    h_f: float = param(0.31, "m", "positive", "front wheel ground-to-axle height", lo=0.1, hi=1.5)
    h_r: float = param(0.315, "m", "positive", "rear wheel ground-to-axle height", lo=0.1, hi=1.5)
    k_1: float = param(178000.0, "N", "positive", "front tire force per unit slip ratio", lo=1000.0, hi=10000000.0)
    k_2: float = param(178000.0, "N", "positive", "rear tire force per unit slip ratio", lo=1000.0, hi=10000000.0)
    k_3: float = param(0.38079, "N/(m/s)^2", "nonnegative", "aerodynamic drag coefficient, F_a = k_3 V^2 + k_4", lo=0, hi=10)
    k_4: float = param(110.5825, "N", "nonnegative", "constant road load in F_a", lo=0, hi=5000)
    R_1: float = param(TWO_SPEED.ratios[0], "-", "positive", "first gear speed ratio (w_2 = R_1 w_1 when C1 is locked)", lo=0.05, hi=5)
    R_2: float = param(TWO_SPEED.ratios[1], "-", "positive", "second gear speed ratio (w_2 = R_2 w_1 when C2 is locked)", lo=0.05, hi=5)
    R_d: float = param(TWO_SPEED.final_drive, "-", "positive", "final drive speed ratio (wheel side turns at R_d w_2)", lo=0.05, hi=5)
    A_1: float = param(_C1.A, "N m/kPa", "positive", "off-going clutch area x effective radius", lo=0.1, hi=100)
    A_2: float = param(_C2.A, "N m/kPa", "positive", "on-coming clutch area x effective radius", lo=0.1, hi=100)
    mu_1_static: float = param(_C1.mu_static, "-", "positive", "off-going friction coefficient at zero slip", lo=0.01, hi=1)
    mu_1_slope: float = param(_C1.mu_slope, "1/(rad/s)", "finite", "off-going friction slope with |slip|", lo=0, hi=0.001)
    mu_2_static: float = param(_C2.mu_static, "-", "positive", "on-coming friction coefficient at zero slip", lo=0.01, hi=1)
    mu_2_slope: float = param(_C2.mu_slope, "1/(rad/s)", "finite", "on-coming friction slope with |slip|", lo=0, hi=0.001)
    tau_c1: float = param(_C1.tau, "s", "positive", "off-going actuator time constant (eq. 20)", lo=0.001, hi=1)
    omega_n: float = param(_C2.omega_n, "rad/s", "positive", "on-coming actuator natural frequency (eq. 21)", lo=1, hi=1000)
    zeta: float = param(_C2.zeta, "-", "positive", "on-coming actuator damping ratio (eq. 21)", lo=0.05, hi=5)
    dt_c2: float = param(_C2.fill_time, "s", "nonnegative", "on-coming hydraulic fill time (eq. 21)", lo=0, hi=10)
    T_e: float = param(102.721, "N m", "finite", "engine indicated torque (no engine control)", lo=-100, hi=400)
    v_reg: float = param(0.1, "m/s", "positive", "tire-law regularisation speed near standstill", lo=0.001, hi=10)
    max_substep: float = param(1e-3, "s", "positive", "largest integration substep of the fixed-step kernel", lo=1e-05, hi=0.01)
    # --- the hydraulics without a valid command (plant/failsafe.py; not used by the kernel)
    command_hold: float = param(0.1, "s", "nonnegative", "a missing or rejected command: the last valid one is held "
                                "this long", lo=0, hi=10)
    failsafe_rate: float = param(1000.0, "kPa/s", "positive", "then both commands ramp to the fail-safe state at this "
                                 "rate", lo=1, hi=100000.0)
    P_failsafe: float = param(250.0, "kPa", "positive", "fail-safe state: line pressure on the clutch that held the "
                              "larger command (the other exhausts)", lo=1, hi=2000)

    # --- drift over a series of shifts (shiftbench series): the truth of shift n is for_shift(n)
    dt_c2_drift: float = param(0.0, "s/shift", "finite", "series: change of the fill time dt_c2 from one shift to the "
                               "next", lo=-0.5, hi=0.5)
    mu_1_drift: float = param(0.0, "1/shift", "finite", "series: change of mu_1_static from one shift to the next",
                              lo=-0.05, hi=0.05)
    mu_2_drift: float = param(0.0, "1/shift", "finite", "series: change of mu_2_static from one shift to the next "
                              "(a wearing on-coming clutch)", lo=-0.05, hi=0.05)
    dt_c2_shifts: tuple = param((), "s", "nonnegative", "series: the fill time of each shift, first to last (replaces "
                                "dt_c2 and its drift)", lo=0, hi=10)
    mu_1_shifts: tuple = param((), "-", "positive", "series: mu_1_static of each shift (replaces it and its drift)",
                               lo=0.01, hi=1)
    mu_2_shifts: tuple = param((), "-", "positive", "series: mu_2_static of each shift (replaces it and its drift)",
                               lo=0.01, hi=1)

    def check(self):
        if self.R_1 == self.R_2:
            raise ParameterError("PlantParams.R_1 and R_2 must differ (one gear per clutch)")
        for name, drift, listed in SERIES_DRIFT:
            if getattr(self, drift) and getattr(self, listed):
                raise ParameterError(f"PlantParams sets both {drift} and {listed}: give a drift per shift or a list "
                                     f"of values of {name}, not both")
        # the kernel's loop is bounded before it runs: its substep at worst, and stability at max_substep
        rate = self.tire_rate()
        if rate / STABLE_STEP > MAX_SUBSTEPS_PER_SECOND:
            raise ParameterError(
                f"PlantParams: the tire slip mode decays at up to {rate:.3g} 1/s near standstill "
                f"(k_i/v_reg (h_i^2/I_w + 1/M_h)), which needs {rate / STABLE_STEP:.3g} integration substeps per "
                f"simulated second (at most {MAX_SUBSTEPS_PER_SECOND:.0e}): raise v_reg or M_h, or lower k_1/k_2")
        for mode, r in self.mode_rates().items():
            if self.max_substep * r > RK4_LIMIT:
                raise ParameterError(
                    f"PlantParams.max_substep = {self.max_substep:g} s is too long for the {mode} "
                    f"(rate {r:.3g} 1/s): RK4 is stable up to {RK4_LIMIT / r:.3g} s")

    def gearbox(self) -> Gearbox:
        """The two-speed gearbox of these parameters: two-speed.toml with this set's R_1 ... dt_c2.

        The plant's default gearbox; a thesis run's truth (a [plant] table, a series' drift) changes it here.
        """
        C1 = _C1.replace(capacity=self.A_1, mu_static=self.mu_1_static, mu_slope=self.mu_1_slope, tau=self.tau_c1)
        C2 = _C2.replace(capacity=self.A_2, mu_static=self.mu_2_static, mu_slope=self.mu_2_slope,
                         omega_n=self.omega_n, zeta=self.zeta, fill_time=self.dt_c2)
        return TWO_SPEED.replace(ratios=(self.R_1, self.R_2), final_drive=self.R_d, I_1=self.I_1, I_2=self.I_2,
                                 elements=(C1, C2))

    def tire_rate(self):
        """Largest slip decay rate of the tires, 1/s: at standstill, where the regularised law is stiffest.

        ``k (h^2/I_w + 1/M_h) / sqrt((h w)^2 + v_reg^2)`` (the ``Q_LAMBDA`` of ``model._evaluate``) is
        largest at w = 0; the kernel's substep is ``min(max_substep, STABLE_STEP / rate)``.
        """
        return max(self.k_1 * (self.h_f ** 2 / self.I_wf + 1 / self.M_h),
                   self.k_2 * (self.h_r ** 2 / self.I_wr + 1 / self.M_h)) / self.v_reg

    def mode_rates(self):
        """Upper bounds of |eigenvalue| (1/s) of the modes the substep is not adapted to.

        Each shaft, with the smallest inertias on either side (both clutches slipping):
        natural frequency sqrt(K/I) plus damping rate C/I, with 1/I = 1/I_a + 1/I_b referred
        to the shaft (eqs. 2-6); the actuators' 1/tau_c1 and omega_n (1 + 2 zeta) (eqs. 20, 21).
        """
        inv_1 = 1 / self.I_e + 1 / self.I_1
        inv_2 = self.R_d ** 2 / self.I_2 + 1 / self.I_wf
        return {"input-shaft mode": math.sqrt(self.K_s1 * inv_1) + self.C_e * inv_1,
                "output-shaft mode": math.sqrt(self.K_s2 * inv_2) + self.C_t * inv_2,
                "off-going actuator": 1 / self.tau_c1,
                "on-coming actuator": self.omega_n * (1 + 2 * self.zeta)}

    def as_array(self):
        """The numeric parameters packed in field order, for the compiled kernels (see ``P_*`` indices)."""
        return np.array([float(getattr(self, f.name)) for f in _KERNEL_FIELDS])

    def for_shift(self, n: int) -> "PlantParams":
        """The truth of shift ``n`` (0: the first) of a series: each drifting value moved ``n`` drifts, or listed.

        ``dt_c2``, ``mu_1_static`` and ``mu_2_static`` are the values of the first shift (the fill-time rule
        of the scenario sets dt_c2, ``tools.scenario.true_fill_time``); ``*_drift`` adds its change per
        shift, ``*_shifts`` lists the value of every shift instead.  A list shorter than the series, or a
        drift that leaves a value's range, is a :class:`ParameterError` naming the shift.
        """
        changes = {}
        for name, drift, listed in SERIES_DRIFT:
            values = getattr(self, listed)
            if values:
                if n >= len(values):
                    raise ParameterError(f"PlantParams.{listed} lists {len(values)} shift(s): no value for shift {n + 1}")
                changes[name] = values[n]
            elif getattr(self, drift):
                changes[name] = getattr(self, name) + n * getattr(self, drift)
        if not changes:
            return self
        try:
            return self.replace(**changes)
        except ParameterError as exc:
            raise ParameterError(f"shift {n + 1} of the series: {exc}") from None


#: (value, its drift per shift, its list per shift) of the parameters that may change over a series
SERIES_DRIFT = (("dt_c2", "dt_c2_drift", "dt_c2_shifts"), ("mu_1_static", "mu_1_drift", "mu_1_shifts"),
                ("mu_2_static", "mu_2_drift", "mu_2_shifts"))
# The kernel's parameters: the numeric ones (the lists of a series are not).  Indices into
# PlantParams.as_array(), generated from the field order so they never drift.
_KERNEL_FIELDS = [f for f in dataclasses.fields(PlantParams) if kind_of(f) is not tuple]
for _i, _f in enumerate(_KERNEL_FIELDS):
    globals()[f"P_{_f.name}"] = _i
N_PARAMS = len(_KERNEL_FIELDS)
