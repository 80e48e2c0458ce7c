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

from ..params import ParameterError, ParameterSet, param

__all__ = ["PlantParams", "ParameterError"]


@dataclasses.dataclass(frozen=True)
class PlantParams(ParameterSet):
    """Parameters of the powertrain model (Table 4.1 unless noted); TOML table ``[plant]``."""

    TOML_TABLE = "plant"

    I_e: float = param(0.1995, "kg m^2", "positive", "engine + torque-converter pump inertia")
    I_1: float = param(0.05623, "kg m^2", "positive", "transmission upstream inertia")
    I_2: float = param(0.03668, "kg m^2", "positive", "transmission downstream inertia")
    I_wf: float = param(0.8822, "kg m^2", "positive", "front (driven) wheel inertia")
    I_wr: float = param(0.8822, "kg m^2", "positive", "rear (undriven) wheel inertia")
    K_s1: float = param(1399.0, "N m/rad", "positive", "input shaft (locked converter) stiffness")
    K_s2: float = param(6221.0, "N m/rad", "positive", "output shaft / driveline stiffness")
    C_e: float = param(41.97, "N m s/rad", "nonnegative", "upstream damping, T_fu = C_e (w_e - w_1)")
    C_t: float = param(186.63, "N m s/rad", "nonnegative", "downstream damping, T_fd = C_t (R_d w_2 - w_wf)")
    M_h: float = param(1644.0, "kg", "positive", "vehicle mass")
    h_f: float = param(0.31, "m", "positive", "front wheel ground-to-axle height")
    h_r: float = param(0.315, "m", "positive", "rear wheel ground-to-axle height")
    k_1: float = param(178000.0, "N", "positive", "front tire force per unit slip ratio")
    k_2: float = param(178000.0, "N", "positive", "rear tire force per unit slip ratio")
    k_3: float = param(0.38079, "N/(m/s)^2", "nonnegative", "aerodynamic drag coefficient, F_a = k_3 V^2 + k_4")
    k_4: float = param(110.5825, "N", "nonnegative", "constant road load in F_a")
    R_1: float = param(0.3609, "-", "positive", "first gear speed ratio (w_2 = R_1 w_1 when C1 is locked)")
    R_2: float = param(0.6481, "-", "positive", "second gear speed ratio (w_2 = R_2 w_1 when C2 is locked)")
    R_d: float = param(0.288, "-", "positive", "final drive speed ratio (wheel side turns at R_d w_2)")
    A_1: float = param(6.045, "N m/kPa", "positive", "off-going clutch area x effective radius")
    A_2: float = param(6.045, "N m/kPa", "positive", "on-coming clutch area x effective radius")
    mu_1_static: float = param(0.17, "-", "positive", "off-going friction coefficient at zero slip")
    mu_1_slope: float = param(1e-5, "1/(rad/s)", "finite", "off-going friction slope with |slip|")
    mu_2_static: float = param(0.17, "-", "positive", "on-coming friction coefficient at zero slip")
    mu_2_slope: float = param(1e-5, "1/(rad/s)", "finite", "on-coming friction slope with |slip|")
    tau_c1: float = param(0.025, "s", "positive", "off-going actuator time constant (eq. 20)")
    omega_n: float = param(2 * math.pi * 8.0, "rad/s", "positive", "on-coming actuator natural frequency (eq. 21)")
    zeta: float = param(0.7, "-", "positive", "on-coming actuator damping ratio (eq. 21)")
    dt_c2: float = param(0.3, "s", "nonnegative", "on-coming hydraulic fill time (eq. 21)")
    T_e: float = param(102.721, "N m", "finite", "engine indicated torque (no engine control)")
    v_reg: float = param(0.1, "m/s", "positive", "tire-law regularisation speed near standstill")
    max_substep: float = param(1e-3, "s", "positive", "largest integration substep of the fixed-step kernel")

    def check(self):
        if self.R_1 == self.R_2:
            raise ParameterError("PlantParams.R_1 and R_2 must differ (one gear per clutch)")

    def as_array(self):
        """The parameters packed in field order, for the compiled kernels (see ``P_*`` indices)."""
        return np.array([float(getattr(self, f.name)) for f in dataclasses.fields(self)])


# Indices into PlantParams.as_array(), generated from the field order so they never drift.
for _i, _f in enumerate(dataclasses.fields(PlantParams)):
    globals()[f"P_{_f.name}"] = _i
N_PARAMS = len(dataclasses.fields(PlantParams))
