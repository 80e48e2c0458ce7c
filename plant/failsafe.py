"""What the plant's hydraulics do without a valid command: hold, then ramp to the fail-safe state.

A clutch-to-clutch transmission's valve body turns the TCU's pressure commands
into clutch pressures through solenoid valves.  Without electrical control (a
TCU that is silent, commands lost on the bus or rejected by their checks) the
solenoids go to their de-energised state: normally-high valves give line
pressure, normally-low ones exhaust, and the hydraulic circuit is designed so
that this leaves the transmission in a drivable "limp-home" gear instead of
neutral (an engine flare) or a tie-up.  Many valve bodies latch the range that
was engaged when control was lost, so that losing control at speed never forces
a downshift.

What the plant models (one cycle at a time, :class:`CommandWatch`):

* a valid command for the cycle is applied as it is (and ends any outage);
* without one the last valid command is held for ``PlantParams.command_hold``
  (the actuators keep following the stale set points, as a valve driver does until
  its command times out);
* then both commands ramp at ``failsafe_rate`` to the fail-safe state: the clutch
  that held the larger command goes to line pressure ``P_failsafe``, the other to
  0 (the latch keeps the gear that carried the torque: the old gear early in a
  shift, the new one once the on-coming has taken over).
"""
from __future__ import annotations

from ..dbc.enums import CommandState

__all__ = ["CommandWatch", "CommandState"]


class CommandWatch:
    """The plant's command watchdog: ``update(command or None)`` once per cycle -> (P_d1, P_d2) to apply, kPa.

    ``hold`` s, ``rate`` kPa/s, ``P_failsafe`` kPa (the ``PlantParams`` fields), ``dt`` the cycle in s;
    ``command`` the command applied before the first cycle.
    """

    def __init__(self, hold: float, rate: float, P_failsafe: float, dt: float, command):
        self.hold, self.rate, self.P_failsafe, self.dt = hold, rate, P_failsafe, dt
        self.last = tuple(command)        # the last valid command
        self.applied = tuple(command)
        self.state = CommandState.Fresh
        self.stale = 0                    # cycles without a valid command
        self._target = None

    def update(self, command=None):
        if command is not None:
            self.last = self.applied = (float(command[0]), float(command[1]))
            self.state, self.stale, self._target = CommandState.Fresh, 0, None
            return self.applied
        self.stale += 1
        if self.stale * self.dt <= self.hold + 1e-12:
            self.state = CommandState.Held
            return self.applied
        if self._target is None:
            P_1, P_2 = self.last
            self._target = (self.P_failsafe, 0.0) if P_1 >= P_2 else (0.0, self.P_failsafe)
        step = self.rate * self.dt
        self.applied = tuple(p + max(-step, min(step, goal - p)) for p, goal in zip(self.applied, self._target))
        self.state = CommandState.FailSafe if self.applied == self._target else CommandState.Ramp
        return self.applied
