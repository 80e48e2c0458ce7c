"""The TCU's fault memory: monitors of what it receives, DTC-like entries, the safe-state reaction.

Bus-free: the TCU node feeds :meth:`Safety.update` once per control cycle with
what the cycle showed (which frames were fresh, how many corrupt frames of each
message arrived, the measurements, its previous commands).  Monitors
(``Calibration`` holds their thresholds):

* **frame lost** (code ``0x1000 | frame ID``): a frame without a fresh valid copy
  for k consecutive cycles, k = max(1, round(``frame_timeout`` / its
  ``GenMsgCycleTime``)) from the DBC, or in ``loss_limit`` of the last
  ``error_window`` cycles (a loss rate that starves the estimators and controllers
  even without a long gap); it passes a cycle only when its window holds no loss;
* **frame errors** (``0x2000 | frame ID``): at least ``error_limit`` corrupt frames
  of a watched message, the plant's (E2E WRONGCRC, a wrong length or frame format,
  a value out of range, a SecOC failure) within the last ``error_window`` cycles.  A repeated or out-of-
  sequence frame (E2E REPEATED, WRONGSEQUENCE) is not corrupt (AUTOSAR's E2E state
  machine counts only errors): what it costs is a missing fresh frame, which the
  loss monitor sees;
* **implausible speed** (``0x3001`` w_1, ``0x3002`` w_2, ``0x3003`` w_wf): a speed
  that changed between two fresh readings by more than ``max_shaft_accel`` times
  the time between them plus two pulse quanta (2 pi/(teeth dt) each);
* **implausible pressure** (``0x3011`` P_c1, ``0x3012`` P_c2): a pressure sensor
  more than ``pressure_tolerance`` away from the TCU's model of its actuator under
  its own commands (eqs. 20-21 with the calibrated constants, the on-coming from
  the end of the fill its sensor shows) for ``pressure_cycles`` consecutive
  cycles: commands the plant did not get, or got from someone else;
* **shift timeout** (``0x4001``): the supervisor's ``shift_timeout``.

An entry is set on the first failed cycle (count + 1, first and last cycle) and
heals after ``heal_cycles`` consecutive passed cycles of its monitor (a monitor
that cannot judge a cycle, e.g. without a fresh pressure frame, neither fails
nor passes it).  While any entry is active the strategy reacts
(:class:`~shiftbench.dbc.enums.SafeState`): a request is refused, a shift in its
fill or torque phase returns to the old gear, one in its speed phase completes
the lock with the on-coming at full pressure, a finished one holds its gear.
"""
from __future__ import annotations

import collections
import dataclasses
import enum
import math

from ..gearbox import EXHAUSTED_PRESSURE, EXHAUSTED_RATE

__all__ = ["Monitor", "dtc", "Entry", "FaultMemory", "PressureModel", "Safety", "IMPLAUSIBLE", "SHIFT_TIMEOUT",
           "describe_code"]


class Monitor(enum.IntEnum):
    """The high nibble of a fault code."""

    FrameLost = 1
    FrameErrors = 2
    Implausible = 3
    Supervisor = 4


def dtc(monitor: Monitor, which: int) -> int:
    """A fault code: the monitor in the high nibble, a frame ID or a signal number below."""
    return (int(monitor) << 12) | which


#: the implausible-signal codes' low bits
IMPLAUSIBLE = {"w_1": 0x01, "w_2": 0x02, "w_wf": 0x03, "P_c1": 0x11, "P_c2": 0x12}
SHIFT_TIMEOUT = dtc(Monitor.Supervisor, 1)


def describe_code(code: int, frame_names=None) -> str:
    """A fault code in words (``frame_names``: frame ID -> message name, for the frame monitors)."""
    monitor, which = code >> 12, code & 0xFFF
    names = frame_names or {}
    if monitor == Monitor.FrameLost:
        return f"{names.get(which, f'0x{which:03X}')} lost"
    if monitor == Monitor.FrameErrors:
        return f"{names.get(which, f'0x{which:03X}')} corrupt frames above the limit"
    if monitor == Monitor.Implausible:
        signal = next((s for s, w in IMPLAUSIBLE.items() if w == which), f"signal {which}")
        return f"{signal} implausible"
    if code == SHIFT_TIMEOUT:
        return "shift timeout"
    return f"code 0x{code:04X}"


@dataclasses.dataclass
class Entry:
    """One fault-memory entry: code, first and last cycle, occurrences, active now."""

    code: int
    first: int
    last: int
    count: int = 1
    active: bool = True
    passes: int = 0      # consecutive passed cycles while active (heals at heal_cycles)


class FaultMemory:
    """DTC-like entries by code; :attr:`changed` lists the codes whose entry changed in the last update."""

    def __init__(self, heal_cycles: int):
        self.heal_cycles = heal_cycles
        self.entries: dict[int, Entry] = {}
        self.changed: list[int] = []

    def update(self, cycle: int, failed, passed):
        """One cycle of the monitors: codes that ``failed`` and codes that ``passed`` (the rest were not judged)."""
        self.changed = []
        for code in failed:
            e = self.entries.get(code)
            if e is None:
                self.entries[code] = Entry(code, cycle, cycle)
                self.changed.append(code)
            elif not e.active:
                e.active, e.count, e.last, e.passes = True, e.count + 1, cycle, 0
                self.changed.append(code)
            else:
                e.last, e.passes = cycle, 0
        for code in passed if self.entries else ():   # no entry yet (a fault-free run): nothing to heal
            e = self.entries.get(code)
            if e is not None and e.active and code not in failed:
                e.passes += 1
                if e.passes >= self.heal_cycles:
                    e.active = False
                    self.changed.append(code)

    @property
    def active(self) -> list[int]:
        return [code for code, e in self.entries.items() if e.active]


class PressureModel:
    """The TCU's model of the clutch pressures under its own commands (eqs. 20, 21; calibrated constants).

    ``step(P_d1, P_d2)`` advances one cycle with the command the plant applied over it.
    Off-going: the first-order lag ``tau_c1``.  On-coming: the second-order actuator
    (``omega_n``, ``zeta``) from rest at the end of the fill; the fill time is what the
    TCU is least sure of (the fill-time error), so the model starts at the end of the
    fill its sensor shows (:meth:`filled`: the first reading above zero after a fill
    command), with the state of a second-order system that left rest tau before it.
    """

    SUBSTEPS = 16

    def __init__(self, tau_c1, omega_n, zeta, dt, P_c1=0.0, refill=False):
        self.tau, self.wn, self.zeta, self.dt = tau_c1, omega_n, zeta, dt
        self.refill = refill       # an exhausted on-coming fills again (the gearbox's refill)
        self.P_c1, self.P_c2, self.dP_c2 = P_c1, 0.0, 0.0
        self.filling = False       # a fill command came; the sensor shows no pressure yet
        self.filled = False

    def step(self, P_d1, P_d2):
        self.P_c1 += (1.0 - math.exp(-self.dt / self.tau)) * (P_d1 - self.P_c1)
        if not self.filled:
            self.filling = self.filling or P_d2 > 0.0
            self._P_d2 = P_d2
            return max(self.P_c1, 0.0), 0.0
        h = self.dt / self.SUBSTEPS
        wn, z = self.wn, self.zeta
        for _ in range(self.SUBSTEPS):
            # semi-implicit Euler: stable, and accurate to a fraction of a kPa at 1 ms for w_n = 50 rad/s
            self.dP_c2 += h * (wn * wn * (P_d2 - self.P_c2) - 2.0 * z * wn * self.dP_c2)
            self.P_c2 += h * self.dP_c2
        if (self.refill and P_d2 <= 0.0 and abs(self.P_c2) < EXHAUSTED_PRESSURE
                and abs(self.dP_c2) < EXHAUSTED_RATE):   # drained: its next command fills it again
            self.P_c2 = self.dP_c2 = 0.0
            self.filled = self.filling = False
        return max(self.P_c1, 0.0), max(self.P_c2, 0.0)

    def reseat(self, P_c1: float, P_c2: float):
        """The slots were loaded with other elements (a pair switch) at pressures ``P_c1``, ``P_c2`` (kPa), at
        rest: a slot element with pressure is filled, an exhausted one (the off-going's lag leaves it a
        vanishing pressure, below :data:`EXHAUSTED_PRESSURE`) fills again at its next command."""
        drained = self.refill and P_c2 < EXHAUSTED_PRESSURE
        self.P_c1, self.P_c2, self.dP_c2 = P_c1, 0.0 if drained else P_c2, 0.0
        self.filled, self.filling = not drained and P_c2 > 0.0, False

    def sensed(self, P_c2: float):
        """The on-coming sensor's reading this cycle: the first one above zero after a fill command ends the fill.

        Near rest the response to the command P_d2 is P = w_n^2 P_d2 tau^2 / 2, so the
        reading P gives tau = sqrt(2 P/(w_n^2 P_d2)) and the rate w_n^2 P_d2 tau.
        """
        if self.filled or not self.filling or P_c2 <= 0.0 or self._P_d2 <= 0.0:
            return
        tau = min(math.sqrt(2.0 * P_c2 / (self.wn ** 2 * self._P_d2)), self.dt)
        self.filled, self.P_c2, self.dP_c2 = True, P_c2, self.wn ** 2 * self._P_d2 * tau


class Safety:
    """The monitors and the fault memory of one TCU.

    ``cal``: the calibration; ``dt``: the loop time, s; ``frames``: plant frame name ->
    (frame ID, cycle time s) of the frames whose loss is watched; ``watched``: message
    name -> frame ID of the messages whose corrupt frames are counted (the TCU's inputs); ``refill``: the
    gearbox's (an exhausted on-coming must fill again, :class:`PressureModel`).
    """

    def __init__(self, cal, dt: float, frames: dict, watched: dict, refill: bool = False):
        self.cal, self.dt, self.refill = cal, dt, refill
        self.frames = frames
        self.watched = watched
        self.limit = {name: max(1, round(cal.frame_timeout / (period or dt))) for name, (_, period) in frames.items()}
        self.missing = {name: 0 for name in frames}
        self.losses = {name: collections.deque(maxlen=cal.error_window) for name in frames}
        self.errors = {name: collections.deque(maxlen=cal.error_window) for name in watched}
        self.memory = FaultMemory(cal.heal_cycles)
        self.restart(step=False)
        self._quanta = [2.0 * math.pi / (teeth * dt) for teeth in (cal.teeth_input, cal.teeth_output, cal.teeth_wheel)]
        # the codes of each monitor, made once (update runs every cycle)
        self._lost_codes = {name: dtc(Monitor.FrameLost, frame_id) for name, (frame_id, _) in frames.items()}
        self._error_codes = {name: dtc(Monitor.FrameErrors, frame_id) for name, frame_id in watched.items()}
        self._implausible = {name: dtc(Monitor.Implausible, which) for name, which in IMPLAUSIBLE.items()}

    def restart(self, step: bool = True):
        """Start the monitors that compare with earlier cycles afresh (a test-cell reset, ``BenchReset``, puts
        the powertrain in first gear at once: a speed step and pressures no command explains); the fault
        memory stays."""
        cal = self.cal
        self.pressure = PressureModel(cal.tau_c1, cal.omega_n, cal.zeta, self.dt, cal.P_hold, self.refill)
        self._speeds = None        # (cycle, w_1, w_2, w_wf) of the last fresh pulse reading
        # the first reading after a step spans it (a period over edges, or counts, from both sides): no reference
        self._straddled = step
        self._off = {"P_c1": 0, "P_c2": 0}

    def update(self, cycle: int, fresh: dict, corrupt: dict, meas, applied, pulses_fresh: bool,
               pressures_fresh: bool, skipped: int = 0) -> list[int]:
        """One cycle; returns the codes whose entries changed (to be reported).

        ``fresh``: plant frame name -> a fresh valid frame this cycle; ``corrupt``:
        message name -> corrupt frames since the last cycle; ``applied``: the command
        the TCU sent for the previous cycle (what the plant integrated since) or None;
        ``pulses_fresh``/``pressures_fresh``: the speeds and pressures of ``meas`` are
        from this cycle's frames; ``skipped``: plant cycles since the last TCU cycle
        that brought no frame at all (the TCU did not run them).
        """
        failed, passed = set(), set()
        loss_limit, error_limit = self.cal.loss_limit, self.cal.error_limit
        for name, code in self._lost_codes.items():
            lost = not fresh.get(name)
            # cycles the TCU did not run lost every frame: an outage that ended with this cycle still happened
            outage = self.missing[name] + skipped + lost
            self.missing[name] = outage if lost else 0
            window = self.losses[name]
            if skipped:
                window.extend([1] * min(skipped, window.maxlen))
            window.append(int(lost))
            if outage >= self.limit[name] or sum(window) >= loss_limit:
                failed.add(code)
            elif not any(window):
                passed.add(code)
        for name, code in self._error_codes.items():
            window = self.errors[name]
            window.append(corrupt.get(name, 0))
            (failed if sum(window) >= error_limit else passed).add(code)
        self._speed_checks(cycle, meas, pulses_fresh, failed, passed)
        if applied is not None:
            for _ in range(skipped):
                self.pressure.step(*applied)
            expected = self.pressure.step(*applied)
            if pressures_fresh:
                self.pressure.sensed(meas.P_c2)
                for i, name in enumerate(("P_c1", "P_c2")):
                    off = abs(getattr(meas, name) - expected[i]) > self.cal.pressure_tolerance
                    self._off[name] = self._off[name] + 1 if off else 0
                    code = self._implausible[name]
                    (failed if self._off[name] >= self.cal.pressure_cycles else passed).add(code)
        passed.add(SHIFT_TIMEOUT)
        self.memory.update(cycle, failed, passed)
        return self.memory.changed

    def supervisor_timeout(self, cycle: int) -> list[int]:
        """The supervisor aborted a shift that did not lock in time; returns the codes whose entries changed."""
        self.memory.update(cycle, {SHIFT_TIMEOUT}, ())
        return self.memory.changed

    def _any(self, names):
        entries = self.memory.entries
        return any(self._implausible[n] in entries and entries[self._implausible[n]].active for n in names)

    def pressure_off(self) -> bool:
        """A pressure sensor disagrees with the model of the commands (its entry is active)."""
        return self._any(("P_c1", "P_c2"))

    def speed_off(self) -> bool:
        """A shaft speed jumped beyond physics (its entry is active)."""
        return self._any(("w_1", "w_2", "w_wf"))

    def _speed_checks(self, cycle, meas, pulses_fresh, failed, passed):
        if not pulses_fresh:
            return
        now = (cycle, meas.w_1, meas.w_2, meas.w_wf)
        if self._straddled:
            self._straddled = False
            return
        last, self._speeds = self._speeds, now
        if last is None or cycle - last[0] > 1:
            return          # a speed over a longer interval is not comparable with the last one
        for i, name in enumerate(("w_1", "w_2", "w_wf")):
            bound = self.cal.max_shaft_accel * self.dt + 2.0 * self._quanta[i]
            code = self._implausible[name]
            (failed if abs(now[i + 1] - last[i + 1]) > bound else passed).add(code)

    @property
    def active(self) -> list[int]:
        return self.memory.active
