"""What the TCU algorithms see and say, independent of any bus.

The TCU node fills a :class:`Measurements` each cycle from CAN frames only
(speed sensors -> speeds and shaft angles, the engine controller's engine speed
and torque, torque sensor, pressure sensors); the strategies and estimators are
plain functions of these records and their own state, and answer with :class:`Commands` and a :class:`ShiftStatus` that the
node puts on the bus.
"""
from __future__ import annotations

import dataclasses

from ..dbc.enums import ShiftPhase

__all__ = ["Measurements", "Commands", "ShiftStatus", "ShiftPhase"]


@dataclasses.dataclass
class Measurements:
    """One control cycle's inputs, as the TCU received them.

    ``truth_*`` fields are filled only in the explicitly named ideal modes
    (``--estimator true``: the thesis's "known true acceleration/torque");
    otherwise they are ``None`` and the algorithms must not need them.
    """

    cycle: int                 # plant cycle counter (unwrapped)
    t: float                   # s, cycle * loop time
    w_1: float                 # rad/s, transmission input speed from its speed sensor
    w_2: float                 # rad/s, transmission output speed, likewise
    w_wf: float                # rad/s, driven wheel speed, likewise
    T_e: float                 # N m, engine torque reported by the engine controller
    w_e: float                 # rad/s, engine speed reported by the engine controller (mean over the cycle)
    P_c1: float                # kPa, off-going pressure sensor
    P_c2: float                # kPa, on-coming pressure sensor
    T_s: float | None = None   # N m, output-shaft torque sensor (None when switched off)
    theta_1: float = 0.0       # rad, input-shaft angle at the cycle instant since the TCU started
    theta_2: float = 0.0       # rad, output-shaft angle, likewise
    theta_wf: float = 0.0      # rad, driven-wheel angle, likewise
    truth_A_o: float | None = None   # rad/s^2, true transmission output acceleration (ideal mode)
    truth_T_s: float | None = None   # N m, true output-shaft torque (ideal mode)


@dataclasses.dataclass
class Commands:
    """Pressure commands to the plant, kPa."""

    P_d1: float
    P_d2: float


@dataclasses.dataclass
class ShiftStatus:
    """What the strategy reports each cycle (TCU status frames)."""

    gear: int = 1
    target_gear: int = 1
    phase: ShiftPhase = ShiftPhase.IDLE
    trigger_1: bool = False    # quality indicator dropped by the first percentage (§3.2.1 c)
    trigger_2: bool = False    # ... by the second percentage (§3.2.1 d)
    trigger_3: bool = False    # off-going slip detected (§3.2.1 e)
    quality: float = 0.0       # the quality indicator used (A_o in rad/s^2 or T_s in N m)
    desired: float = 0.0       # desired trajectory A_od or T_sd
    w_2d: float = 0.0          # rad/s, desired output speed (torque-based MSSC, eq. 23)
    S_1: float = 0.0           # first sliding surface
    S_2: float = 0.0           # second sliding surface
    fault: int = 0             # fault flags (bit field, see the DBC value table)
    safe_state: int = 0        # the reaction to an active fault (SafeState value table)
    torque_request: float = 0.0   # N m, the engine torque requested of the engine controller (TcuTorqueRequest)
    request_type: int = 0         # TorqueRequestType of that request (NONE: the driver's demand)
    intervention_lost: bool = False   # the engine controller denied or timed out this shift's request
