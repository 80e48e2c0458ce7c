"""The TCU shift strategies: the hybrid rule-based/sliding controller (§3.2) and Schemes I, II (§6.2).

A strategy runs a 1-2 power-on upshift.  It is called once per control cycle
with the cycle's :class:`~.signals.Measurements` and the quality indicator from
the selected source (``A_o`` = dw_2/dt in rad/s^2 for ``quality='accel'``,
``T_s`` in N m for ``'torque'``) and answers pressure commands and a status.
It knows the plant only through its calibration.

One class per controller, all behind :data:`STRATEGIES` and :func:`make_strategy`::

    ShiftStrategy        request, supervisor (time-out, lock), the cycle, shared helpers
      Hybrid             §3.2.1: rule-based fill and torque phase, triggers #1-#3
        HybridAccel      §3.2.3: speed phase on S = A_o - A_od (eqs. 26-27)
        HybridTorque     §3.2.2: multiple-surface speed phase on T_s (eqs. 22-25)
      Scheme             §6.2: fill for the calibrated time, sliding speed phase on w_2
        SchemeI          the speed phase straight from the fill end
        SchemeII         first a torque phase holding the off-going slip at zero

Signs: in first gear ``w_2 = R_1 w_1`` with ``R_1 < R_2``, so the on-coming slip
``s = w_1 - w_2/R_2`` is positive and the on-coming torque ``T_c2 > 0``
decelerates ``w_1``; the off-going slip ``w_1 - w_2/R_1`` turns negative when the
speed phase starts and positive on an engine flare.

Sensing (what the TCU node gives over CAN): speeds and shaft angles from the speed
sensors of the calibration's kind (:mod:`.speed`).  The coarsest, 69-tooth pulse counts
per 16 ms cycle (quantum 5.7 rad/s, 16 rad/s on ``w_2/R_1``), are far coarser than the
slips the rules act on, so slips, the input acceleration and Schemes I/II's output speed
come from the cumulative shaft angles (:class:`ShaftAngles`), and the angle thresholds
sit above two pulse quanta -- above the edge-time and noisy-speed angle errors too, so
one calibration serves every kind: trigger #3 is the
off-going slip angle ``theta_1 - theta_2/R_1`` leaving its value at shift start by
``slip_angle``; the on-coming lock is its slip angle ``theta_1 - theta_2/R_2`` standing
still over ``lock_cycles``; windowed slips feed the speed-phase plan at their own age.

The speed-phase laws are derived from the chapter-2 model in the docstrings of the
classes that apply them (the desired trajectories in :mod:`.trajectories`).  Where the
shipped controllers depart from the printed text a calibration switch selects the printed
behaviour (``Calibration.profile = "thesis"`` selects it everywhere; docs/thesis-profile.md):
``release_at_trigger_2``, ``ramp_from_trigger_1``, ``accel_law``, ``torque_law``,
``mssc_gains``, ``speed_target``, ``scheme_start``; ``quality_tau`` = 0 is the unfiltered
indicator.
"""
from __future__ import annotations

import abc
import collections
import math

from ..dbc.enums import FaultFlag, SafeState, TorqueRequestType
from ..errors import ParameterError
from ..gearbox import NEUTRAL
from . import trajectories as tj
from .calibration import Calibration
from .mssc import design
from .quality import QUALITIES
from .signals import Commands, Measurements, ShiftPhase, ShiftStatus

__all__ = ["ShiftStrategy", "Hybrid", "HybridAccel", "HybridTorque", "Scheme", "SchemeI", "SchemeII",
           "SynchronisingShift", "PowerOnDownshift", "CoastDownshift", "CoastUpshift", "STRATEGIES", "make_strategy",
           "SHIFT_TYPES", "POWER_ON_UPSHIFT", "shift_type", "make_shift"]

_SHIFTING = (ShiftPhase.FILL, ShiftPhase.TORQUE, ShiftPhase.SPEED)


class ShaftAngles:
    """Recent cumulative shaft angles (rad) from the speed sensors, for windowed speeds and slips.

    The coarsest sensors are pulse counts: a pulse-count speed is the mean over one cycle and its quantum is
    2 pi/(teeth dt) (5.7 rad/s at 69 teeth, 16 ms; 16 rad/s on w_2/R_1), far above the
    slips the strategies act on.  Angles are exact to one tooth (2 pi/teeth), so a slip
    angle such as theta_1 - theta_2/R_1 stays constant to within a few quanta while a
    clutch is locked, and an n-cycle difference gives a speed with an n times finer
    quantum (lag n/2 cycles).  Edge-time angles are exact to the capture timer (and the
    wheel's pitch errors), noisy-speed ones integrate the noise.
    """

    def __init__(self, R_1: float, R_2: float, dt: float, depth: int):
        self.R_1, self.R_2, self.dt = R_1, R_2, dt
        self._hist = collections.deque(maxlen=depth + 1)

    def push(self, meas: Measurements):
        self._hist.append((meas.theta_1, meas.theta_2))

    def input(self, back: int = 0) -> float:
        """theta_1, rad, ``back`` cycles ago (the oldest kept when history is short)."""
        return self._at(back)[0]

    def slip_angles(self, back: int = 0) -> tuple[float, float]:
        """Off-going theta_1 - theta_2/R_1 and on-coming theta_1 - theta_2/R_2, rad (the pair's R_1, R_2 now: a new
        pair changes them, the history stays)."""
        theta_1, theta_2 = self._at(back)
        return theta_1 - theta_2 / self.R_1, theta_1 - theta_2 / self.R_2

    def slips(self, n: int) -> tuple[float, float]:
        """Mean off-going and on-coming slips (rad/s) over the last n cycles (refer to n/2 cycles ago)."""
        n = min(n, len(self._hist) - 1)
        if n < 1:
            return 0.0, 0.0
        (p1, p2), (q1, q2) = self.slip_angles(), self.slip_angles(n)
        return (p1 - q1) / (n * self.dt), (p2 - q2) / (n * self.dt)

    def output_speed(self, n: int) -> float:
        """Mean w_2 (rad/s) over the last n cycles (refers to n/2 cycles ago)."""
        n = min(n, len(self._hist) - 1)
        return (self._at(0)[1] - self._at(n)[1]) / (n * self.dt) if n >= 1 else 0.0

    def input_accel(self, n: int) -> float:
        """dw_1/dt (rad/s^2): second difference of theta_1 over two n-cycle windows (refers to n cycles ago)."""
        n = min(n, (len(self._hist) - 1) // 2)
        if n < 1:
            return 0.0
        return (self.input() - 2.0 * self.input(n) + self.input(2 * n)) / (n * self.dt) ** 2

    def output_accel(self, n: int) -> float:
        """dw_2/dt (rad/s^2): second difference of theta_2 over two n-cycle windows (refers to n cycles ago)."""
        n = min(n, (len(self._hist) - 1) // 2)
        if n < 1:
            return 0.0
        return (self._at(0)[1] - 2.0 * self._at(n)[1] + self._at(2 * n)[1]) / (n * self.dt) ** 2

    def slip_range(self, n: int, slot: int = 1) -> float:
        """Spread (rad) of slip angle ``slot`` (0: theta_1 - theta_2/R_1, 1: theta_1 - theta_2/R_2) over the
        last n cycles (inf with less history)."""
        if len(self._hist) <= n:
            return math.inf
        phi = [self.slip_angles(k)[slot] for k in range(n + 1)]
        return max(phi) - min(phi)

    def _at(self, back):
        h = self._hist
        return h[max(len(h) - 1 - back, 0)]


def sat(x: float) -> float:
    """Saturation function: x clipped to [-1, 1] (replaces sgn, Slotine and Li)."""
    return max(-1.0, min(1.0, x))


class ShiftStrategy(abc.ABC):
    """A controller of one shift of the gear pair (``low_gear``, ``low_gear`` + 1) on quality indicator ``quality``
    (one of QUALITIES), loop time in s.

    The calibration is the pair's (its R_1, A_1, mu_1 the low gear's element, commanded by P_d1;
    R_2, A_2, mu_2 the high gear's, P_d2); ``direction`` says which way the class shifts: an
    upshift (+1, the thesis's 1-2 for ``low_gear`` 1) starts in the low gear, a downshift (-1)
    in the high one.

    What every strategy shares: the request, the shift supervisor (on-coming lock,
    ``shift_timeout`` abort), the cycle of :meth:`update`, the shaft-angle slips and the
    torque/pressure conversions.  A subclass names itself (``name``, its key in
    :data:`STRATEGIES`) and drives the shift in :meth:`_control`; state that lives for one
    shift starts in :meth:`_start` (t0), state of the speed phase in :meth:`_start_speed_phase`.
    """

    name: str
    #: +1: the class shifts the pair up (low -> high gear), -1: down
    direction = +1
    #: the speed plan is Figs. 3.2/3.3's levels (the hybrid with speed_target = levels)
    _levels = False
    #: the adaptation learns the on-coming's fill and friction from the class's shifts
    adapts = True

    def __init__(self, cal: Calibration, loop_time: float, quality: str, low_gear: int = 1):
        if not loop_time > 0:
            raise ParameterError(f"loop time {loop_time!r} s must be > 0")
        self.cal, self.dt, self.quality_kind = cal, float(loop_time), quality
        self.low, self.high = low_gear, low_gear + 1
        self.from_gear, self.to_gear = (self.low, self.high) if self.direction > 0 else (self.high, self.low)
        # slot (0: the low gear's element, 1: the high gear's) of the off-going and of the on-coming element
        self._off = 0 if self.direction > 0 else 1
        self._on = 1 - self._off
        self.status = ShiftStatus(gear=self.from_gear, target_gear=self.from_gear)
        self.angles = ShaftAngles(cal.R_1, cal.R_2, self.dt,
                                  max(2 * cal.accel_window, cal.speed_window, cal.lock_cycles, cal.output_window))
        self._P_d1, self._P_d2 = self._holding(self.from_gear)
        # quality indicator over the last q0_window s in gear: the level "at the beginning of the
        # shift" (§3.2.1 c) as a mean, not one noisy sample of an estimator
        self._q_recent = collections.deque(maxlen=max(1, round(cal.q0_window / self.dt)))
        self._pending = False   # a request accepted: the shift starts (t0) in the next update
        self.t0 = None          # s, start of the current or last shift
        self._aborted_as = SafeState.OldGear   # the reaction of the last abort (phase FAULT)

    def take_over(self, old: "ShiftStrategy"):
        """Continue from ``old`` (another pair or shift type, in the gear it is in): its shaft-angle history
        (read with this pair's ratios), its pre-shift quality samples, its fault bits."""
        self.angles._hist = old.angles._hist
        self._q_recent.extend(old._q_recent)
        self.status.fault = old.status.fault

    # ------------------------------------------------------------------ requests
    def request_shift(self, target_gear: int, meas: Measurements, faults=()):
        """Accept the class's shift of its pair when in its old gear, idle and without an active fault; returns
        (accepted, reason).

        ``faults``: the codes of the active fault-memory entries (:mod:`.safety`).
        """
        st = self.status
        if st.phase in _SHIFTING:
            return False, f"shift {st.gear}-{st.target_gear} in progress"
        if faults:
            return False, f"fault active ({', '.join(f'0x{c:04X}' for c in faults)}): no shift"
        if st.gear != self.from_gear or target_gear != self.to_gear:
            kind = "upshift" if self.direction > 0 else "downshift"
            return False, (f"only the {self.from_gear}-{self.to_gear} {kind} is implemented (in gear {st.gear}, "
                           f"requested {target_gear})")
        self._pending = True
        st.target_gear = self.to_gear
        st.fault &= ~FaultFlag.ShiftTimeout
        return True, "accepted"

    # ------------------------------------------------------------------ cycle
    def update(self, meas: Measurements, quality: float | None, faults=()):
        """One control cycle: pressure commands (kPa) and status for measurements ``meas``.

        ``faults``: the codes of the active fault-memory entries; while there are any, a
        shift under way goes to its safe state (:meth:`_abort`) and none starts.
        """
        cal, st = self.cal, self.status
        if quality is not None and not math.isfinite(quality):
            quality = None
        self.angles.push(meas)
        self._dw1 = self.angles.input_accel(cal.accel_window)
        st.trigger_1 = st.trigger_2 = st.trigger_3 = False
        if st.phase in (ShiftPhase.IDLE, ShiftPhase.DONE) and quality is not None:
            self._q_recent.append(quality)
        if self._pending:
            self._start(meas, self._q0_of(quality))
        if st.phase in _SHIFTING:
            self._control(meas, quality)
            if st.phase in self._lock_phases:
                self._check_lock(meas)
            if st.phase != ShiftPhase.DONE and meas.t - self.t0 > cal.shift_timeout:
                self._abort(FaultFlag.ShiftTimeout)
            elif faults and st.phase in _SHIFTING:
                self._abort()
        st.safe_state = int(self._reaction(bool(faults)))
        kind, T = (self._intervention(meas) if st.phase in _SHIFTING and cal.torque_cut > 0.0
                   and not st.intervention_lost else (TorqueRequestType.None_, 0.0))
        st.request_type, st.torque_request = int(kind), T
        if st.phase in (ShiftPhase.IDLE, ShiftPhase.DONE, ShiftPhase.FAULT):
            self._P_d1, self._P_d2 = self._holding(st.gear)
        st.quality = float(quality) if quality is not None else 0.0
        self._P_d1 = min(max(self._P_d1, 0.0), cal.P_max)
        self._P_d2 = min(max(self._P_d2, 0.0), cal.P_max)
        return Commands(self._P_d1, self._P_d2), ShiftStatus(**vars(st))

    #: the shift phase in which the class asks the engine controller for torque, and how (torque_cut > 0)
    _intervene_in = (ShiftPhase.SPEED, TorqueRequestType.FastReduction)

    def _intervention(self, meas):
        """(TorqueRequestType, N m) asked of the engine controller this cycle: ``torque_cut`` of the driver's
        torque at shift start off, in the class's phase (a power-on upshift's speed phase: less torque for the
        on-coming to absorb; its laws use the engine torque the controller reports, so they follow)."""
        phase, kind = self._intervene_in
        if self.status.phase != phase:
            return TorqueRequestType.None_, 0.0
        return kind, (1.0 - self.cal.torque_cut) * self._T_e0

    def refuse_intervention(self):
        """The engine controller denied or timed out the request: clutch pressure alone for the rest of the
        shift (``intervention_lost``; a new shift asks again)."""
        self.status.intervention_lost = True

    def _holding(self, gear):
        """The commands (P_d1, P_d2) that hold gear ``gear`` of the pair, kPa."""
        return (self.cal.P_hold, 0.0) if gear == self.low else (0.0, self.cal.P_full)

    #: phases in which the supervisor watches for the on-coming lock
    _lock_phases = (ShiftPhase.SPEED,)

    @abc.abstractmethod
    def _control(self, meas: Measurements, quality: float | None):
        """One cycle of the fill, torque or speed phase: set ``_P_d1``, ``_P_d2`` and the status."""

    def _q0_of(self, quality):
        """The quality level at shift start: the pre-shift mean (the current value without history)."""
        if self._q_recent:
            return sum(self._q_recent) / len(self._q_recent)
        return quality

    def _start(self, meas, q0):
        """t0 (§3.2.1 a): learn the road load and the target quality indicator, start the fill."""
        cal, st = self.cal, self.status
        self._pending = False
        self.t0 = meas.t
        self._T_e0 = meas.T_e   # N m, the driver's torque at shift start (what an intervention cuts)
        st.intervention_lost = False
        self._t1 = meas.t + cal.fill_time   # s, calibrated end of the fill (t1)
        n = cal.speed_window
        # rad, the off-going slip angle at shift start (a mean: pulses jitter): has it slipped since?
        self._phi1_ref = sum(self.angles.slip_angles(k)[self._off] for k in range(n + 1)) / (n + 1)
        self._learn(meas, q0)
        st.phase = ShiftPhase.FILL
        st.desired = self.q_target

    def _learn(self, meas, q0):
        """Road load ``load`` (N) and the initial and target output accelerations ``q0``, ``q_target``.

        From the indicator's pre-shift level ``q0`` when it is A_o; otherwise from the
        measured input acceleration (w_2 = R_1 w_1 in first gear).
        """
        cal = self.cal
        A_o = q0 if self.quality_kind == "accel" else None
        self.load = tj.load_from_A_o(cal, 1, meas.T_e, A_o if A_o is not None else cal.R_1 * self._dw1)
        self.q0 = A_o if A_o is not None else tj.quasi_steady_A_o(cal, 1, meas.T_e, self.load)
        self.q_target = tj.quasi_steady_A_o(cal, 2, meas.T_e, self.load)

    # ------------------------------------------------------------------ supervisor
    def _start_speed_phase(self, meas, delay=0.0):
        """The speed phase: its plan from the on-coming slip now, starting ``delay`` s later."""
        _, s2 = self._slips()
        self.plan = tj.SpeedPlan(self.cal, meas.t + delay - self._slip_time_lag, s2, self.load, self._levels)
        self.status.phase = ShiftPhase.SPEED
        self._Tc2_prev = self._P_d2 * self.cal.A_2 * self.cal.mu_2

    def _check_lock(self, meas):
        """On-coming lock: its slip angle (theta_1 - theta_2/R_2 in an upshift) stops changing (spread over
        lock_cycles)."""
        if self.angles.slip_range(self.cal.lock_cycles, self._on) <= self.cal.lock_angle:
            st = self.status
            st.phase, st.gear = ShiftPhase.DONE, self.to_gear

    def _off_going_slipped(self) -> bool:
        """The off-going slip angle (theta_1 - theta_2/R_1 in an upshift) has left its value at shift start
        (trigger #3's test)."""
        return abs(self.angles.slip_angles()[self._off] - self._phi1_ref) > self.cal.slip_angle

    def _abort(self, flag=FaultFlag(0)):
        """The shift's safe state: before the off-going slips, back to the old gear; after, force the lock.

        Until the off-going slips (trigger #3's test on the shaft angles, whatever the phase
        says: the plant may have done something else while commands were lost) it still carries
        the input torque and re-applying it is a tie-up the engine pulls through; once it slips,
        re-engaging first gear would flare the engine, so the on-coming goes to full pressure
        instead.  Called on a shift time-out (``flag`` ShiftTimeout) and while a fault-memory
        entry is active.
        """
        st = self.status
        lock = st.phase == ShiftPhase.SPEED or self._off_going_slipped()
        self._aborted_as = SafeState.ForceLock if lock else SafeState.OldGear
        st.gear = self.to_gear if lock else self.from_gear
        st.target_gear = st.gear
        st.phase = ShiftPhase.FAULT
        st.fault |= flag

    def _reaction(self, faulted: bool) -> SafeState:
        """What the TCU does about faults now: the reaction of an aborted shift, else refuse or hold."""
        st = self.status
        if st.phase == ShiftPhase.FAULT:
            return self._aborted_as
        if not faulted:
            return SafeState.NoFault
        return SafeState.RefuseShift if st.phase == ShiftPhase.IDLE else SafeState.HoldGear

    # ------------------------------------------------------------------ helpers
    def _slips(self):
        """Off-going slip w_1 - w_2/R_1 and on-coming slip w_1 - w_2/R_2 (rad/s), means over speed_window cycles."""
        return self.angles.slips(self.cal.speed_window)

    @property
    def _slip_time_lag(self):
        """Age (s) of the windowed slips: half the window."""
        return 0.5 * self.cal.speed_window * self.dt

    def _desired(self, meas):
        """The speed plan's desired values now, corrected by the on-coming slip at its own age."""
        _, s2 = self._slips()
        return self.plan.desired(meas.t, s2, meas.T_e, meas.t - self._slip_time_lag)

    def _T_in(self, meas):
        """Torque (N m) the engine side delivers to the clutches: T_e less its inertia torque."""
        return meas.T_e - self.cal.J_engine * self._dw1

    # slot 0 is the low gear's element (P_d1, A_1, mu_1), slot 1 the high gear's (P_d2, A_2, mu_2)
    def _gain(self, slot):
        """Torque per pressure A mu of element ``slot``, N m/kPa."""
        return self.cal.A_1 * self.cal.mu_1 if slot == 0 else self.cal.A_2 * self.cal.mu_2

    def _capacity(self, meas, slot):
        """Torque capacity (N m) of element ``slot`` at the pressure its sensor shows: P A mu."""
        cal = self.cal
        return max(meas.P_c1, 0.0) * cal.A_1 * cal.mu_1 if slot == 0 else max(meas.P_c2, 0.0) * cal.A_2 * cal.mu_2

    def _slip_torque(self, meas, slot, slips):
        """Signed torque (N m) of element ``slot`` while it slips (capacity x slip direction; 0 when it does not)."""
        if abs(slips[slot]) < self.cal.slip_detect:
            return 0.0
        return math.copysign(self._capacity(meas, slot), slips[slot])

    def _T_c1(self, meas):
        """Off-going torque estimate from its pressure sensor while it slips (capacity x slip direction)."""
        return self._slip_torque(meas, 0, self._slips())

    def _hold(self, meas, slot, extra=0.0, T_in=None):
        """Pressure (kPa) that keeps element ``slot`` locked carrying the input torque ``T_in`` (default
        :meth:`_T_in`) less ``extra`` (N m, the other element's part): hold_margin x its torque over A mu."""
        T_in = self._T_in(meas) if T_in is None else T_in
        return self.cal.hold_margin * max(T_in - extra, 0.0) / self._gain(slot)

    def _hold_floor(self, meas):
        """Off-going pressure that keeps its slip at zero: margin x (T_in - T_c2) / (A_1 mu_1), kPa."""
        return self._hold(meas, 0, self._capacity(meas, 1))

    def _off_ramp(self, t, rate):
        """Off-going pressure (kPa) ramping down at ``rate`` (kPa/s) from ``_off_start`` at ``_off_t``."""
        return self._off_start - rate * (t - self._off_t)

    def _command_torque(self, T_c2, rate):
        """On-coming pressure command (kPa) for torque T_c2 changing at ``rate`` (N m/s): actuator lead 2 zeta/w_n."""
        cal = self.cal
        lead = 2.0 * cal.zeta / cal.omega_n
        return (T_c2 + lead * rate) / (cal.A_2 * cal.mu_2)

    def _rate_of(self, T_c2):
        """Backward difference (N m/s) of an on-coming torque against the previous cycle's."""
        prev, self._Tc2_prev = self._Tc2_prev, T_c2
        return (T_c2 - prev) / self.dt


class Hybrid(ShiftStrategy):
    """The hybrid controller (§3.2): the rule-based fill and torque phase of §3.2.1, then sliding control.

    (a) t0: the off-going ramps down at ``off_rate``; (b) the on-coming fills at ``P_fill``
    until t1, then ramps at ``on_rate`` up to the estimated lock-up pressure (:meth:`_lock_bound`:
    ``P_lock_bound``, or more for a larger engine torque); the quality indicator's drop
    from its initial level towards the target, as a fraction of initial - target, fires
    (c) trigger #1: the on-coming carries torque (an early fill starts its ramp now, unless
    ``ramp_from_trigger_1`` is off), the off-going ramps at ``off_rate_fast``, and (d)
    trigger #2: the off-going is released (down to the pressure that holds it locked, until
    it slips; with ``release_at_trigger_2`` to zero at once, as printed, that floor holding
    only between triggers #1 and #2, "its slippage is limited to a zero value");
    (e) trigger #3, the off-going slipping, starts the speed phase of the subclass.  The
    indicator, the trigger fractions and the speed-phase law are the subclass's.
    """

    name = "hybrid"

    @property
    def _levels(self):
        return self.cal.speed_target == "levels"

    def _start(self, meas, q0):
        super()._start(meas, q0)
        self._off_start, self._off_t = self._P_d1, meas.t
        self._fast = False

    def _control(self, meas, quality):
        st = self.status
        if st.phase in (ShiftPhase.FILL, ShiftPhase.TORQUE):
            self._rules(meas, quality)
        if st.phase == ShiftPhase.SPEED:
            self._P_d1 = 0.0
            self._speed_phase(meas, quality)

    def _rules(self, meas, quality):
        """The fill and torque phase, §3.2.1 (b)-(e)."""
        cal, st = self.cal, self.status
        t = meas.t
        if t >= self._t1 and st.phase == ShiftPhase.FILL:
            st.phase = ShiftPhase.TORQUE
        # (b)-(d) on-coming: fill pressure, then a ramp from t1 bounded at the lock-up pressure.
        if st.phase == ShiftPhase.FILL:
            self._P_d2 = cal.P_fill
        else:
            self._P_d2 = min(cal.P_fill + cal.on_rate * (t - self._t1), self._lock_bound(meas))
        # (c), (d): the indicator's drop as a fraction of initial - target.
        q = self._trigger_quality(quality)
        span = self.q0 - self.q_target
        drop = (self.q0 - q) / span if (q is not None and span != 0.0) else 0.0
        tr1, tr2 = self._triggers()
        if not self._fast and drop >= tr1:
            self._fast = True
            st.trigger_1 = True
            self._off_start, self._off_t = self._P_d1, t
            if st.phase == ShiftPhase.FILL and cal.ramp_from_trigger_1:
                # The on-coming carries torque already: it filled early, so its ramp starts now.
                st.phase, self._t1 = ShiftPhase.TORQUE, t
        if self._fast and self._off_start > 0.0 and drop >= tr2:
            st.trigger_2 = True
            self._off_start = 0.0
        rate = cal.off_rate_fast if self._fast else cal.off_rate
        ramp = self._off_ramp(t, rate) if self._off_start > 0.0 else 0.0
        if cal.release_at_trigger_2:
            # (c), (d) as printed: zero slip from trigger #1, the command zero from trigger #2 (t3)
            self._P_d1 = max(ramp, self._hold_floor(meas)) if self._fast and self._off_start > 0.0 else ramp
        else:
            # Until the off-going slips it never drops below the pressure that keeps it locked
            # against the measured on-coming torque, even after trigger #2: a quality indicator
            # that dips at the on-coming torque onset must not release it into a flare.
            self._P_d1 = max(ramp, self._hold_floor(meas))
        # (e): the off-going slip angle leaving its value at shift start.
        if self._off_going_slipped():
            st.trigger_3 = True
            self._P_d1 = 0.0
            self._start_speed_phase(meas)

    def _lock_bound(self, meas):
        """The on-coming's upper bound in the torque phase (kPa): the estimated pressure that locks it up (§3.2.1),
        i.e. that lets it carry the input torque alone.

        ``P_lock_bound`` is that estimate at the calibration's torque; for a larger engine torque T_e (N m, as
        the engine controller reports it) it is ``lock_margin`` T_e/(A_2 mu_2): held below the input torque,
        the on-coming would leave the off-going carrying the rest, whose hold floor keeps it locked, and
        trigger #3 would never come.  At Table 4.1's 102.7 N m the bound is ``P_lock_bound`` itself
        (1.05 T_e/(A_2 mu_2) = 105 kPa).
        """
        return max(self.cal.P_lock_bound, self.cal.lock_margin * meas.T_e / self._gain(1))

    def _trigger_quality(self, quality):
        """The indicator the triggers compare (None when there is none this cycle)."""
        return quality

    @abc.abstractmethod
    def _triggers(self) -> tuple[float, float]:
        """Drops (fractions of initial - target) that fire triggers #1 and #2."""

    @abc.abstractmethod
    def _speed_phase(self, meas, quality):
        """One cycle of the sliding speed phase: ``_P_d2`` and the status."""


class HybridAccel(Hybrid):
    """The acceleration-based hybrid (§3.2.3): triggers and speed phase on A_o.

    Speed-phase law (eqs. 26-27 rederived): with C1 released, eq. (11) gives
    ``I_2 A_o = T_c2/R_2 + T_c1/R_1 - R_d (T_s + T_fd)``, so with ``S = A_o - A_od``
    ``dS/dt = (dT_c2/R_2 + dT_c1/R_1 - R_d (dT_s + dT_fd))/I_2 - dA_od/dt`` and the sliding
    condition ``S dS/dt <= -alpha_3 |S|`` (26) holds for
    ``dT_c2/dt = R_2 [I_2 dA_od/dt + R_d (dT_s + dT_fd) - I_2 alpha_3 sat(S/phi_3) - dT_c1/dt / R_1]``
    (27 corrected: the printed ``R_d (A_o - A_od)`` is ``R_d dT_s``).  The equivalent part
    (all but the switching term) is the rate of the torque that holds ``A_o = A_od``; at the
    16 ms loop the output-shaft twist has settled (its modes are 37 and 385 rad/s), so that
    torque is the quasi-static ``T_c2d`` of :class:`.trajectories.SpeedPlan`.  The law is
    therefore ``T_c2 = T_c2d - (R_2/R_1) T_c1 - integral R_2 I_2 alpha_3 sat(S/phi_3) dt``.
    Integrating the equivalent rate itself with the full inertia fails at this loop time:
    the true A_o responds to a T_c2 step with the bare ``I_2`` first (360 times the
    quasi-static gain) and the loop oscillates at the Nyquist rate.  The command passes
    through the inverse of the actuator's first-order lag ``2 zeta/w_n`` (eq. 21).

    ``accel_law = "eq-27"`` runs (27) as printed instead: the rate above integrated from the
    on-coming torque commanded at trigger #3, each cycle's change of its terms measured --
    ``dT_s`` as ``K_s2`` times the change of the twist angle ``R_d theta_2 - theta_wf`` (15),
    ``T_fd = C_t (R_d w_2 - w_wf)`` from the speeds, ``T_c1`` from its pressure sensor,
    ``I_2 dA_od`` from the plan -- and the command ``P_d2 = T_c2/(A_2 mu_2)`` without a lead.
    """

    def _start(self, meas, q0):
        super()._start(meas, q0)
        self._q_filt = None

    def _triggers(self):
        return self.cal.trigger_1, self.cal.trigger_2

    def _trigger_quality(self, A_o):
        """First-order low-pass of A_o for the triggers.

        The output acceleration leads the output torque: at the on-coming clutch's
        torque onset the driveline twist accelerates and A_o dips far below its
        quasi-static value for about 0.1 s (more than the whole initial - target
        span), which would fire trigger #2 at once; the filter keeps that onset
        visible for trigger #1 but not as a completed torque transfer.  (The twist
        rate cannot be removed from 69-tooth pulse counts: the twist is under two teeth
        of the wheel ring.)  Trigger #2 releases the off-going only down to the hold
        floor, so an early trigger #2 cannot cause a flare.  ``quality_tau`` = 0: no
        filter, the triggers compare the indicator itself (§3.2.1).
        """
        if A_o is None:
            return self._q_filt
        if self._q_filt is None or self.cal.quality_tau == 0.0:   # no filter: the indicator itself
            self._q_filt = A_o
        else:
            w = self.dt / (self.cal.quality_tau + self.dt)
            self._q_filt += w * (A_o - self._q_filt)
        return self._q_filt

    def _start_speed_phase(self, meas, delay=0.0):
        super()._start_speed_phase(meas, delay)
        self._u = 0.0   # N m, the integrated switching term
        self._T_c2 = self._Tc2_prev   # N m, eq. (27)'s integrated on-coming torque, from its command now
        self._terms = None   # eq. (27): (A_od, twist angle, T_fd, T_c1) of the previous cycle

    def _speed_phase(self, meas, A_o):
        cal, st = self.cal, self.status
        d = self._desired(meas)
        S = (A_o if A_o is not None else d.A_od) - d.A_od
        T_max = cal.P_max * cal.A_2 * cal.mu_2
        if cal.accel_law == "eq-27":
            self._P_d2 = self._eq_27(meas, d, S, T_max) / (cal.A_2 * cal.mu_2)
        else:
            # Switching term of (27), I_2 alpha_3 sat(S/phi_3), integrated: the correction of the
            # equivalent control T_c2d for model error and disturbances.
            self._u -= self.dt * cal.R_2 * cal.I_2 * cal.alpha_3 * sat(S / cal.phi_3)
            self._u = min(max(self._u, -T_max), T_max)
            T_c2 = d.T_c2d - cal.R_2 / cal.R_1 * self._T_c1(meas) + self._u
            self._P_d2 = self._command_torque(T_c2, self._rate_of(T_c2))
        st.desired, st.S_1 = d.A_od, S

    def _eq_27(self, meas, d, S, T_max):
        """On-coming torque (N m) of eq. (27) as printed, integrated over this cycle.

        ``dT_c2 = R_2 [I_2 dA_od + R_d dT_s + R_d dT_fd - I_2 alpha_3 sat(S/phi_3) dt - dT_c1/R_1]``
        with each term's change since the previous cycle; kept within what the clutch can
        carry (0 .. P_max A_2 mu_2) so that the integral does not wind up at a command limit.
        """
        cal = self.cal
        terms = (d.A_od, cal.R_d * meas.theta_2 - meas.theta_wf, cal.C_t * (cal.R_d * meas.w_2 - meas.w_wf),
                 self._T_c1(meas))
        if self._terms is not None:
            dA_od, d_twist, dT_fd, dT_c1 = (now - last for now, last in zip(terms, self._terms))
            self._T_c2 += cal.R_2 * (cal.I_2 * dA_od + cal.R_d * (cal.K_s2 * d_twist + dT_fd) - dT_c1 / cal.R_1)
        self._terms = terms
        self._T_c2 -= self.dt * cal.R_2 * cal.I_2 * cal.alpha_3 * sat(S / cal.phi_3)
        self._T_c2 = min(max(self._T_c2, 0.0), T_max)
        return self._T_c2


class HybridTorque(Hybrid):
    """The torque-based hybrid (§3.2.2): triggers and multiple-surface sliding speed phase on T_s.

    Speed-phase law (eqs. 22-25, appendix B): ``S_1 = T_s - T_sd`` with
    ``dT_s = K_s2 (R_d w_2 - w_wf)`` (15) gives the desired output speed
    ``w_2d = (dT_sd - k_1 sat(S_1/delta_1) + K_s2 w_wf)/(K_s2 R_d)`` (23);
    ``S_2 = w_2 - w_2d`` with ``I_2 dw_2 = T_c2/R_2 + T_c1/R_1 - R_d (T_s + T_fd)`` (11)
    gives ``T_c2 = R_2 [R_d T_s + R_d T_fd(w_2d) + I_2 (dw_2d - k_2 sat(S_2/delta_2)) - T_c1/R_1]`` (25).
    The damping torque is evaluated at the desired speed, ``T_fd(w_2d) = C_t (R_d w_2d - w_wf)``:
    cancelling the measured one through a 16 ms hold would need ``k_2/delta_2 > R_d^2 C_t/I_2``
    (420 1/s) against (B.9) ``k_2/delta_2 <= 1/dt`` (62.5 1/s); left in place it adds the
    plant's own damping ``-R_d^2 C_t S_2/I_2`` to dS_2/dt.  Gains and layers come from
    :func:`.mssc.design`: the middle of each discrete gain range (appendix B), or with
    ``mssc_gains = "continuous"`` the continuous law §3.2.2 says the thesis simulated -- the
    smallest gains of the sliding conditions (22), (24), the lower ends of (B.4)/(B.6),
    without the loop-time bounds (B.9), on the same layers.

    ``torque_law = "eq-25"`` runs (23) and (25) as printed instead: ``w_2d`` of (23) with the
    measured ``w_wf``, ``dw_2d`` its cycle difference, ``S_2 = w_2 - w_2d`` and
    ``T_fd = C_t (R_d w_2 - w_wf)`` from the measured speeds, and ``R_d T_s`` the measured one.
    """

    def __init__(self, cal: Calibration, loop_time: float, quality: str, low_gear: int = 1):
        super().__init__(cal, loop_time, quality, low_gear)
        self.mssc = design(self.dt, [cal.B_1, cal.B_2], [cal.C_1, cal.C_2], [cal.K_s2 * cal.R_d], cal.delta_1)
        self.gains = self.mssc.k if cal.mssc_gains == "discrete" else self.mssc.k_min

    def _learn(self, meas, q0):
        """Road load and the initial and target output torques from T_s at shift start (the nominal one without)."""
        cal = self.cal
        T_s0 = q0 if q0 is not None else tj.quasi_steady_T_s(cal, 1, meas.T_e, 0.0)
        self.load = tj.load_from_T_s(cal, 1, meas.T_e, T_s0)
        self.q0 = T_s0
        self.q_target = tj.quasi_steady_T_s(cal, 2, meas.T_e, self.load)

    def _triggers(self):
        return self.cal.trigger_1_torque, self.cal.trigger_2_torque

    def _start_speed_phase(self, meas, delay=0.0):
        super()._start_speed_phase(meas, delay)
        self._last_desired = None   # (T_sd, v, T_s) of the previous cycle, for backward differences
        self._last_w2d = None       # eq. (25): w_2d of the previous cycle, rad/s

    def _speed_phase(self, meas, T_s):
        cal, st, mssc = self.cal, self.status, self.mssc
        d = self._desired(meas)
        T_s = T_s if T_s is not None else d.T_sd
        S1 = T_s - d.T_sd
        last = self._last_desired
        dT_sd = 0.0 if last is None else (d.T_sd - last[0]) / self.dt
        k1, k2 = self.gains
        if cal.torque_law == "eq-25":
            self._last_desired = (d.T_sd, 0.0, T_s)
            self._P_d2 = self._eq_25(meas, d, T_s, S1, dT_sd) / (cal.A_2 * cal.mu_2)
            return
        # w_2d = v + w_wf/R_d (23) with the desired twist-rate part v; S_2 = w_2 - w_2d = z/R_d - v
        # takes the twist rate z = R_d w_2 - w_wf from the torque sensor (15), whose cycle change
        # resolves z to 1e-3 rad/s where pulse-count speeds have 2 rad/s quanta on w_wf/R_d.
        v = (dT_sd - k1 * sat(S1 / mssc.delta[0])) / (cal.K_s2 * cal.R_d)
        dv = 0.0 if last is None else (v - last[1]) / self.dt
        self._last_desired = (d.T_sd, v, T_s)
        z = 0.0 if last is None else (T_s - last[2]) / (cal.K_s2 * self.dt)
        S2 = z / cal.R_d - v
        # dw_2d = dv/dt + (dw_wf/dt)/R_d; the wheel follows the output shaft, dw_wf/dt/R_d ~ A_od.
        dw2d = dv + d.A_od
        T_c1 = self._T_c1(meas)
        T_fd = cal.C_t * cal.R_d * v
        T_c2 = cal.R_2 * (cal.R_d * (d.T_sd + T_fd) + cal.I_2 * (dw2d - k2 * sat(S2 / mssc.delta[1])) - T_c1 / cal.R_1)
        self._P_d2 = self._command_torque(T_c2, 0.0)
        st.desired, st.w_2d, st.S_1, st.S_2 = d.T_sd, v + meas.w_wf / cal.R_d, S1, S2

    def _eq_25(self, meas, d, T_s, S1, dT_sd):
        """On-coming torque (N m) of eqs. (23), (25) as printed, sgn replaced by sat."""
        cal, st, mssc = self.cal, self.status, self.mssc
        k1, k2 = self.gains
        w_2d = (dT_sd - k1 * sat(S1 / mssc.delta[0]) + cal.K_s2 * meas.w_wf) / (cal.K_s2 * cal.R_d)   # (23)
        dw_2d = 0.0 if self._last_w2d is None else (w_2d - self._last_w2d) / self.dt
        self._last_w2d = w_2d
        S2 = meas.w_2 - w_2d
        T_fd = cal.C_t * (cal.R_d * meas.w_2 - meas.w_wf)
        st.desired, st.w_2d, st.S_1, st.S_2 = d.T_sd, w_2d, S1, S2
        return cal.R_2 * (cal.R_d * (T_s + T_fd) + cal.I_2 * (dw_2d - k2 * sat(S2 / mssc.delta[1]))
                          - self._T_c1(meas) / cal.R_1)


class Scheme(ShiftStrategy):
    """Schemes I and II (§6.2): fill for the calibrated fill time, then on-coming feedback control.

    No trigger watches the torque transfer, so a fill-time error goes uncorrected (the
    point of the comparison with the hybrid); the quality indicator serves only the road
    load at t0.  Speed phase: sliding control of the output speed ``S = w_2 - w_2d`` with
    ``dw_2d = A_od`` on the vehicle-side balance of :mod:`.trajectories` (eqs. 11, 15-18),
    ``J_veh dw_2 = T_c2/R_2 + T_c1/R_1 - R_d h_f F_L``, so that
    ``T_c2 = R_2 [J_veh (A_od - lambda phi sat(S/phi)) + R_d h_f F_L - T_c1/R_1]``.

    ``scheme_start``: the off-going's part of the scheme begins at the calibrated fill end
    (``fill-end``) or, as §6.2 prints it, "at the beginning of the shift" (``shift-start``:
    :meth:`_release` during the fill); the on-coming's control starts at the fill end either way
    (the schemes assume it filled when their control starts).
    """

    def _control(self, meas, quality):
        st = self.status
        if st.phase == ShiftPhase.FILL:
            self._P_d2 = self.cal.P_fill
            if self.cal.scheme_start == "shift-start":
                self._release(meas)
            if meas.t < self._t1:
                return
            # The on-coming clutch is assumed filled: start the feedback control.
            self._end_fill(meas)
        if st.phase == ShiftPhase.SPEED:
            self._speed_phase(meas)

    @abc.abstractmethod
    def _release(self, meas):
        """The off-going command of a fill cycle when the scheme's off-going part starts at t0 (§6.2)."""

    @abc.abstractmethod
    def _end_fill(self, meas):
        """The calibrated fill time is over: start the scheme's torque or speed phase."""

    def _start_speed_phase(self, meas, delay=0.0):
        super()._start_speed_phase(meas, delay)
        self._w2d = self.angles.output_speed(self.cal.output_window)   # rad/s, integrated from A_od

    def _speed_phase(self, meas):
        cal, st = self.cal, self.status
        self._P_d1 = 0.0
        d = self._desired(meas)
        # The windowed w_2 is the mean over output_window cycles: compare it with w_2d as long ago.
        lag = 0.5 * cal.output_window * self.dt
        S = self.angles.output_speed(cal.output_window) - (self._w2d - lag * d.A_od)
        T_c1 = self._T_c1(meas)
        T_ff = cal.R_2 * (cal.J_vehicle * d.A_od + cal.R_d * cal.h_f * self.load - T_c1 / cal.R_1)
        T_c2 = T_ff - cal.R_2 * cal.J_vehicle * cal.scheme_lambda * cal.scheme_phi * sat(S / cal.scheme_phi)
        # Actuator lead on the trajectory part only: differentiating the feedback would amplify
        # the output-speed quantum into the command.
        self._P_d2 = self._command_torque(T_c2, self._rate_of(T_ff))
        st.desired, st.w_2d, st.S_1 = d.A_od, self._w2d, S
        self._w2d += self.dt * d.A_od


class SchemeI(Scheme):
    """Control Scheme I (§6.2, after Cho and Hedrick 1989): the off-going drops at once (at the fill end, or
    with ``scheme_start = "shift-start"`` at shift start).

    The plan holds the start slip for ``scheme_torque_time`` while the on-coming takes over
    the torque, then follows the speed-phase profile.
    """

    name = "scheme1"

    def _release(self, meas):
        self._P_d1 = 0.0

    def _end_fill(self, meas):
        self._start_speed_phase(meas, self.cal.scheme_torque_time)


class SchemeII(Scheme):
    """Control Scheme II (§6.2, after Glitzenstein and Hedrick 1991): a torque phase before the speed phase.

    From the fill end the off-going ramps down at ``scheme2_off_rate`` while the on-coming
    holds the off-going slip ``S = w_1 - w_2/R_1`` at zero on the engine-side balance
    ``T_c1 + T_c2 = T_in = T_e - J_eng dw_1`` (eqs. 2, 4), the off-going carrying its commanded
    capacity over ``hold_margin``:
    ``T_c2 = max(T_in - A_1 mu_1 P_d1/hold_margin, T_fill) + J_eng lambda phi sat(S/phi)``.
    When the off-going command reaches zero, the speed phase of :class:`Scheme` starts (at the
    fill end, if the ramp that began at shift start got there during the fill).
    """

    name = "scheme2"

    def _start(self, meas, q0):
        super()._start(meas, q0)
        self._off_start, self._off_t = self._P_d1, meas.t   # the ramp from t0, with scheme_start = shift-start

    def _release(self, meas):
        self._P_d1 = max(self._off_ramp(meas.t, self.cal.scheme2_off_rate), 0.0)

    def _end_fill(self, meas):
        if self.cal.scheme_start == "fill-end":
            self._off_start, self._off_t = self._P_d1, meas.t
        self._Tc2_prev = self._P_d2 * self.cal.A_2 * self.cal.mu_2
        self.status.phase = ShiftPhase.TORQUE

    def _control(self, meas, quality):
        if self.status.phase != ShiftPhase.TORQUE:
            super()._control(meas, quality)
        # Not elif: the torque phase runs in the cycle the fill ends (the speed phase from the next).
        if self.status.phase == ShiftPhase.TORQUE:
            self._torque_phase(meas)

    def _torque_phase(self, meas):
        cal, st = self.cal, self.status
        self._P_d1 = max(self._off_ramp(meas.t, cal.scheme2_off_rate), 0.0)
        # The off-going pressure follows its command with lag tau_c1: use the command to anticipate.
        cap1 = self._P_d1 * cal.A_1 * cal.mu_1
        S, _ = self._slips()
        T_fill = cal.P_fill * cal.A_2 * cal.mu_2
        T_c2 = (max(self._T_in(meas) - cap1 / cal.hold_margin, T_fill)
                + cal.J_engine * cal.scheme_lambda * cal.scheme_phi * sat(S / cal.scheme_phi))
        self._P_d2 = self._command_torque(T_c2, self._rate_of(T_c2))
        st.S_1, st.desired = S, 0.0
        if self._P_d1 <= 0.0:
            st.trigger_2 = True
            self._start_speed_phase(meas)


class SynchronisingShift(ShiftStrategy):
    """What the power-on downshift and both coast shifts share: a speed phase in which one slipping element
    (``_control_slot``) carries the torque that takes the input speed along a plan to the new gear's
    synchronous speed, and the on-coming's engagement there.

    Engine side with the converter locked (eqs. 2, 4, 12): ``J_eng dw_1 = T_e - T_c1 - T_c2``,
    each ``T_ci`` signed, positive when it decelerates ``w_1`` (slip ``w_1 - w_2/R_i`` > 0).  The
    plan takes the on-coming slip ``s = w_1 - w_2/R_on`` from its value ``s_0`` at the start of
    the speed phase to zero in ``sync_time`` (the half-cosine edges of ``speed_edge``, as the
    upshift's plan), so that the input needs ``dw_1d = ds_d/dt + A_o/R_on + sync_gain (s_d - s)``
    (``A_o`` from the output-shaft angle, ``s`` the windowed slip compared with the plan as long
    ago); the controlled element carries ``T_c = T_e - J_eng dw_1d - T_other`` (the other's torque
    from its pressure sensor while it slips), commanded as ``|T_c|/(A mu)`` when it has the sign
    ``_control_sign`` the element's slip gives it in this shift (a slipping clutch's torque has
    its slip's sign), else zero.  Where the engine's own torque moves the input (``_engine_driven``:
    the power-on downshift) the plan takes at least as long as that torque needs,
    ``sync_torque_share`` of it spent on the inertia at the plan's peak rate.  Once the on-coming slip is within ``sync_band``, the on-coming
    ramps up at ``on_rate`` to its holding pressure and an off-going element carries only what
    the on-coming's capacity (its pressure sensor) cannot, falling at ``release_rate`` at most.  A controlled
    on-coming never goes below ``P_kiss``: it stays filled for its engagement.
    """

    _lock_phases = (ShiftPhase.SPEED, ShiftPhase.TORQUE)
    _control_slot: int   # 0: the low gear's element (P_d1), 1: the high gear's (P_d2)
    _control_sign: int   # sign of the controlled element's torque in this shift
    _engine_driven = True   # the engine's torque, not the controlled element, moves the input along the plan

    def _learn(self, meas, q0):
        """No quality-indicator targets: the speed phase follows the slip plan."""
        self.load = self.q0 = self.q_target = 0.0

    def _start(self, meas, q0):
        super()._start(meas, q0)
        cal = self.cal
        self._t1 = meas.t + (cal.fill_time if self._on == 1 else cal.fill_time_1)   # s, the on-coming's fill end
        self._off_start, self._off_t = self._command(self._off), meas.t   # the off-going's ramp (_off_ramp)
        self._engaging = False

    # --- element helpers: slot 0 is the low gear's element (P_d1), slot 1 the high gear's (P_d2)
    def _command(self, slot):
        return self._P_d1 if slot == 0 else self._P_d2

    def _set(self, slot, P):
        if slot == 0:
            self._P_d1 = P
        else:
            self._P_d2 = P

    def _hold(self, meas, slot, extra=0.0, T_in=None):
        """As the upshift's, against the input torque's magnitude (a coast shift's is negative)."""
        return super()._hold(meas, slot, extra, abs(self._T_in(meas)) if T_in is None else T_in)

    def _check_lock(self, meas):
        if self._engaging:
            super()._check_lock(meas)

    # --- the fill phase
    def _fill(self, meas) -> bool:
        """One cycle of the fill: the on-coming (slot ``_on``) at ``P_fill``, the off-going (slot ``_off``) down from
        its holding pressure at ``off_rate_fast`` to the pressure that keeps it locked (``hold_margin`` x the input
        torque's magnitude over its A mu), kPa.  True once the off-going is down there."""
        cal = self.cal
        self._set(self._on, cal.P_fill)
        floor = self._hold(meas, self._off)
        self._set(self._off, max(self._off_ramp(meas.t, cal.off_rate_fast), floor))
        return self._command(self._off) <= floor

    # --- the speed phase
    def _start_sync(self, meas):
        """The speed phase: the plan from the on-coming slip now (at the windowed slip's age)."""
        cal = self.cal
        self._s0 = self._slips()[self._on]
        self._t_sync = meas.t - self._slip_time_lag
        self._T_sync = cal.sync_time
        if self._engine_driven:
            peak = tj.slip_rate_shape(0.5, cal.speed_edge)   # the unit-mean profile's largest rate
            drive = cal.sync_torque_share * max(abs(meas.T_e), 1e-3)
            self._T_sync = max(cal.sync_time, peak * cal.J_engine * abs(self._s0) / drive)
        self.status.phase = ShiftPhase.SPEED

    def _plan(self, t):
        """Desired on-coming slip s_d (rad/s) and its rate (rad/s^2) at time t."""
        cal = self.cal
        x = (t - self._t_sync) / self._T_sync
        return (self._s0 * (1.0 - tj.slip_shape_integral(x, cal.speed_edge)),
                -self._s0 / self._T_sync * tj.slip_rate_shape(x, cal.speed_edge))

    def _needed_torque(self, meas, slips):
        """The clutch torque (N m, signed) the input needs this cycle to follow the plan."""
        cal, st = self.cal, self.status
        s = slips[self._on]
        s_d, ds_d = self._plan(meas.t)
        s_ref = self._plan(meas.t - self._slip_time_lag)[0]
        R_on = cal.R_1 if self._on == 0 else cal.R_2
        dw1_d = ds_d + self.angles.output_accel(cal.accel_window) / R_on + cal.sync_gain * (s_ref - s)
        st.desired, st.S_1 = s_d, s - s_ref
        return meas.T_e - cal.J_engine * dw1_d

    def _synchronise(self, meas):
        """One cycle of the speed phase: the controlled element's command; starts the engagement at synchronism."""
        slips = self._slips()
        c = self._control_slot
        T_c = self._needed_torque(meas, slips) - self._slip_torque(meas, 1 - c, slips)
        if abs(slips[self._on]) <= self.cal.sync_band or slips[self._on] * self._s0 < 0.0:
            self._engaging = True   # the controlled element keeps last cycle's command: _engage takes it on
            self._engage_from = self._command(self._on), meas.t
            self.status.trigger_3 = True
            return
        # an on-coming the plan needs nothing from stays at the kiss pressure: at zero it would exhaust and have to
        # fill again just when synchronism comes (a coast downshift whose input the idle controller lifts by itself)
        floor = self.cal.P_kiss if c == self._on else 0.0
        self._set(c, max(max(self._control_sign * T_c, 0.0) / self._gain(c), floor))

    def _engage(self, meas):
        """At synchronism: the on-coming ramps to its holding pressure; an off-going one carries what it cannot."""
        cal = self.cal
        P_on, t_on = self._engage_from
        full = cal.P_hold if self._on == 0 else cal.P_full
        self._set(self._on, min(P_on + cal.on_rate * (meas.t - t_on), full))
        if self._control_slot == self._off:
            slips = self._slips()
            capacity = self._capacity(meas, self._on)
            T_off = max(self._control_sign * self._needed_torque(meas, slips) - capacity, 0.0)
            P_off = min(T_off / self._gain(self._off), self._command(self._off) - cal.release_rate * self.dt)
            self._set(self._off, max(P_off, 0.0))


class PowerOnDownshift(SynchronisingShift):
    """Power-on downshift g+1 -> g: release the off-going under engine torque until the input reaches gear g's
    synchronous speed, then engage the on-coming at synchronism.

    FILL: the on-coming (P_d1) fills at ``P_fill`` for ``fill_time_1`` while the off-going
    (P_d2) comes down from its holding pressure at ``off_rate_fast`` to the pressure that keeps it
    locked (``hold_margin``); SPEED: the off-going slips, carrying what the plan leaves of the
    engine torque (the rest accelerates the input); TORQUE, from synchronism: the on-coming takes
    the torque over and the off-going is released; DONE at the on-coming's lock.
    """

    name = "power-on-down"
    direction = -1
    _control_slot, _control_sign = 1, +1

    def _intervention(self, meas):
        """The flare limit: at most (1 - torque_cut) of the driver's torque from the second half of the plan's
        slip on, while the input nears synchronism and the on-coming takes the torque over (the engine has
        less to flare with)."""
        st = self.status
        closing = st.phase == ShiftPhase.TORQUE or (
            st.phase == ShiftPhase.SPEED and abs(self._plan(meas.t)[0]) <= 0.5 * abs(self._s0))
        if not closing:
            return TorqueRequestType.None_, 0.0
        return TorqueRequestType.Limit, (1.0 - self.cal.torque_cut) * self._T_e0

    def _control(self, meas, quality):
        st = self.status
        if st.phase == ShiftPhase.FILL:
            if self._fill(meas) and meas.t >= self._t1:
                self._start_sync(meas)
        if st.phase == ShiftPhase.SPEED:
            self._synchronise(meas)
            if self._engaging:
                st.phase = ShiftPhase.TORQUE
        if st.phase == ShiftPhase.TORQUE:
            self._engage(meas)


class CoastDownshift(SynchronisingShift):
    """Coast downshift g+1 -> g: the on-coming pulls the input up, so the torque phase comes first.

    FILL: the on-coming (P_d1) fills for ``fill_time_1``, the off-going (P_d2) comes down to the
    pressure that keeps it locked against the engine's drag torque; TORQUE: the on-coming ramps at
    ``on_rate`` and takes the drag torque over, the off-going keeping only what the on-coming's
    capacity does not carry, until that is nothing; SPEED: the on-coming alone, slipping, carries
    what the plan needs to pull the input up to gear g's synchronous speed, then ramps to its
    holding pressure; DONE at its lock.
    """

    name = "coast-down"
    direction = -1
    _control_slot, _control_sign = 0, -1
    _engine_driven = False
    _intervene_in = (None, TorqueRequestType.None_)   # the engine drags: nothing to take off

    def _control(self, meas, quality):
        cal, st = self.cal, self.status
        if st.phase == ShiftPhase.FILL:
            self._fill(meas)   # the torque phase starts at the fill's end, the off-going at its floor or not
            if meas.t >= self._t1:
                st.phase, self._t_torque = ShiftPhase.TORQUE, meas.t
        if st.phase == ShiftPhase.TORQUE:
            self._P_d1 = cal.P_fill + cal.on_rate * (meas.t - self._t_torque)
            capacity = self._capacity(meas, 0)
            self._P_d2 = min(self._hold(meas, 1, capacity), self._P_d2)
            if self._P_d2 <= 0.0 or self._off_going_slipped():
                self._P_d2 = 0.0
                st.trigger_2 = True
                self._start_sync(meas)
        if st.phase == ShiftPhase.SPEED:
            self._P_d2 = 0.0
            if self._engaging:
                self._engage(meas)
            else:
                self._synchronise(meas)


class CoastUpshift(SynchronisingShift):
    """Coast upshift g -> g+1: release the off-going; the engine's drag takes the input down by itself.

    FILL: the on-coming (P_d2) fills for ``fill_time``, the off-going (P_d1) comes down to the
    pressure that keeps it locked against the drag torque; SPEED: the off-going is released at
    ``release_rate``, the input falls under the drag torque (and what the on-coming carries at its
    fill pressure) with no plan to follow -- holding it back would only take longer; TORQUE, from
    synchronism: the on-coming ramps up and takes the drag torque; DONE at its lock.  The driver back on
    the pedal in the speed phase (engine torque above ``coast_torque``: the input would flare away from
    synchronism) turns it into a controlled one: from then on the on-coming carries what the plan from the
    slip then needs (``_synchronise``), as in a power-on upshift's inertia phase.
    """

    name = "coast-up"
    _control_slot, _control_sign = 1, +1
    _engine_driven = False   # no plan: the drag takes the input down as fast as it does
    _intervene_in = (None, TorqueRequestType.None_)
    _powered = False         # the driver came back on the pedal in the speed phase: the on-coming follows a plan

    def _control(self, meas, quality):
        cal, st = self.cal, self.status
        if st.phase == ShiftPhase.FILL:
            if self._fill(meas) and meas.t >= self._t1:
                self._start_sync(meas)
        if st.phase == ShiftPhase.SPEED:
            self._P_d1 = max(self._P_d1 - cal.release_rate * self.dt, 0.0)
            if not self._powered and meas.T_e > cal.coast_torque:   # power on again: plan from here
                self._powered = True
                self._start_sync(meas)
            if self._powered:
                self._synchronise(meas)
            elif abs(s2 := self._slips()[1]) <= cal.sync_band or s2 * self._s0 < 0.0:
                self._engaging = True
                self._engage_from = self._P_d2, meas.t
                st.trigger_3 = True
            if self._engaging:
                st.phase = ShiftPhase.TORQUE
        if st.phase == ShiftPhase.TORQUE:
            self._P_d1 = 0.0
            self._engage(meas)


class RollingEngagement(SynchronisingShift):
    """The lever back from N to D or M while the car rolls: gear ``gear``'s element of the pair (``low_gear``,
    ``low_gear`` + 1) engages from open, the gear train in neutral before it -- a shift with no off-going element.

    FILL: the element refills at the kiss command for its believed fill time (no fill pulse, as the garage
    shifts); SPEED: it alone, slipping, carries what the plan needs to take the input from where the engine has
    it (idling, or revved by the pedal) to the gear's synchronous speed in ``sync_time`` -- pulled up against
    the engine's drag, or held back against its torque, the sign its slip gives it -- then ramps to its holding
    pressure at synchronism (the downshifts' engagement); DONE at its lock, in gear ``gear``.  Until then the
    status's gear is neutral (0); aborted before the speed phase, it goes back to neutral (both elements open).
    No torque request: the engine is the load, not the source.
    """

    name = "engage"
    adapts = False   # from neutral, with the engine as the load: no shift type's observable
    _engine_driven = False
    _intervene_in = (None, TorqueRequestType.None_)

    def __init__(self, cal: Calibration, loop_time: float, quality: str, low_gear: int, gear: int):
        if gear not in (low_gear, low_gear + 1):
            raise ParameterError(f"gear {gear} is not one of the pair ({low_gear}, {low_gear + 1})")
        self.direction = -1 if gear == low_gear else +1   # the class's shift ends in ``gear``: its to_gear
        super().__init__(cal, loop_time, quality, low_gear)
        self.from_gear = NEUTRAL
        self._control_slot = self._on
        self._P_d1 = self._P_d2 = 0.0
        self.status.gear = NEUTRAL
        self.status.target_gear = gear
        self.status.phase = ShiftPhase.FILL   # under way from the hand-over on: no shift is scheduled meanwhile
        self._pending = True

    def _holding(self, gear):
        return (0.0, 0.0) if gear == NEUTRAL else super()._holding(gear)

    def _control(self, meas, quality):
        st = self.status
        self._set(self._off, 0.0)
        if st.phase == ShiftPhase.FILL:
            self._set(self._on, self.cal.P_kiss)
            if meas.t >= self._t1:
                self._start_sync(meas)
                self._control_sign = 1 if self._s0 > 0.0 else -1
        if st.phase == ShiftPhase.SPEED:
            if self._engaging:
                self._engage(meas)
            else:
                self._synchronise(meas)


#: strategy name -> quality indicator -> class.  The hybrid is a different controller on each
#: indicator; the schemes run on either (it serves only their road load at t0).
STRATEGIES = {
    "hybrid": {"accel": HybridAccel, "torque": HybridTorque},
    "scheme1": dict.fromkeys(QUALITIES, SchemeI),
    "scheme2": dict.fromkeys(QUALITIES, SchemeII),
}
POWER_ON_UPSHIFT = "power-on-up"
#: shift type -> the class that runs it; the power-on upshift's is the run's strategy (STRATEGIES)
SHIFT_TYPES = {POWER_ON_UPSHIFT: None,
               **{cls.name: cls for cls in (PowerOnDownshift, CoastDownshift, CoastUpshift)}}


def shift_type(gear: int, target_gear: int, T_e: float, cal: Calibration) -> str:
    """The type of the single-step shift ``gear`` -> ``target_gear`` under engine torque ``T_e`` (N m): coast at or
    below ``cal.coast_torque``, else power-on."""
    up = target_gear > gear
    if T_e > cal.coast_torque:
        return POWER_ON_UPSHIFT if up else PowerOnDownshift.name
    return CoastUpshift.name if up else CoastDownshift.name


def make_strategy(name: str, quality: str, calibration: Calibration, loop_time: float,
                  low_gear: int = 1) -> ShiftStrategy:
    """The strategy ``name`` (a key of :data:`STRATEGIES`) on quality indicator ``quality`` ('accel', 'torque').

    ``loop_time`` (s) is the caller's: the TCU node's cycle, the DBC's 16 ms unless configured.
    ``low_gear``: the lower gear g of the pair (g, g+1) it shifts, ``calibration`` that pair's.
    """
    if name not in STRATEGIES:
        raise ParameterError(f"unknown strategy {name!r} (choose from {', '.join(STRATEGIES)})")
    if quality not in QUALITIES:
        raise ParameterError(f"unknown quality indicator {quality!r} (choose from {', '.join(QUALITIES)})")
    return STRATEGIES[name][quality](calibration, loop_time, quality, low_gear)


def make_shift(kind: str, strategy: str, quality: str, calibration: Calibration, loop_time: float,
               low_gear: int = 1) -> ShiftStrategy:
    """The controller of one shift of type ``kind`` (a key of :data:`SHIFT_TYPES`) of the pair (``low_gear``,
    ``low_gear`` + 1): for a power-on upshift the upshift strategy ``strategy`` (:func:`make_strategy`)."""
    if kind not in SHIFT_TYPES:
        raise ParameterError(f"unknown shift type {kind!r} (choose from {', '.join(SHIFT_TYPES)})")
    if kind == POWER_ON_UPSHIFT:
        return make_strategy(strategy, quality, calibration, loop_time, low_gear)
    return SHIFT_TYPES[kind](calibration, loop_time, quality, low_gear)
