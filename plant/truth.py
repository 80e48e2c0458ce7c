"""The plant's truth channels (its DAQ): one row per truth sample, written by the kernel.

Kept apart from the kernel so that the log tools can name the fields without
compiling it.  ``a_v`` is the vehicle acceleration dV/dt (m/s^2), ``A_o`` the
transmission output angular acceleration dw_2/dt (rad/s^2, the thesis's "known
true acceleration"), ``fill_phase`` 0/1/2 (no fill command yet / filling / filled).
"""
import numpy as np

TRUTH_FIELDS = (
    "t", "w_e", "w_1", "w_2", "w_wf", "w_wr", "T_i", "T_s", "V", "P_c1", "P_c2", "dP_c2",
    "T_c1", "T_c2", "lock_1", "lock_2", "a_v", "A_o", "T_e", "P_d1", "P_d2", "fill_phase",
    "W_engine", "E_kinetic", "E_spring", "E_damper", "E_clutch_1", "E_clutch_2", "E_tire", "E_aero",
    "mode_switches",
)
N_TRUTH = len(TRUTH_FIELDS)
TRUTH_DTYPE = np.dtype([(name, np.float64) for name in TRUTH_FIELDS])
