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

import dataclasses

from ..dbc.enums import CommandState

__all__ = ["CommandWatch", "CommandState", "Outages"]

_FAIL_SAFE = (CommandState.Ramp, CommandState.FailSafe)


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


@dataclasses.dataclass
class Outages:
    """The watchdog's outages, counted from its state changes (the ``PlantCommandState`` frames).

    The one count behind the plant's summary line and ``analyze``: ``outages``, the times the
    plant lost its valid command (Fresh to Held, or at once to the ramp when nothing is held);
    ``longest``, the longest of them in cycles (one still going at the end counts to the end);
    ``to_failsafe``, the outages that outlasted ``command_hold`` and went on to the fail-safe
    state (ramping to it, or in it at once when the commands were there already);
    ``failsafe_cycles``, the cycles spent ramping to or in the fail-safe state.
    """

    outages: int = 0
    longest: int = 0
    to_failsafe: int = 0
    failsafe_cycles: int = 0

    @classmethod
    def from_changes(cls, changes, end: int) -> "Outages":
        """From ``changes``, (cycle, state) of each change in order; ``end``: the cycle after the last one run."""
        out = cls()
        state, lost_at, failing_at = CommandState.Fresh, None, None
        for cycle, new in changes:
            new = CommandState(int(new))
            if state == CommandState.Fresh and new != CommandState.Fresh:
                out.outages, lost_at = out.outages + 1, cycle
            if new in _FAIL_SAFE and state not in _FAIL_SAFE:
                out.to_failsafe, failing_at = out.to_failsafe + 1, cycle
            if new == CommandState.Fresh and lost_at is not None:
                out.longest, lost_at = max(out.longest, cycle - lost_at), None
            if new not in _FAIL_SAFE and failing_at is not None:
                out.failsafe_cycles, failing_at = out.failsafe_cycles + cycle - failing_at, None
            state = new
        if lost_at is not None:
            out.longest = max(out.longest, end - lost_at)
        if failing_at is not None:
            out.failsafe_cycles += end - failing_at
        return out

    def text(self) -> str:
        return (f"{self.outages} command outages (longest {self.longest} cycles), {self.to_failsafe} to the fail-safe "
                f"state ({self.failsafe_cycles} cycles ramping to or in it)")
