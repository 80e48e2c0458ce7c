"""The TCU shift strategies: the hybrid rule-based/sliding controller (§3.2) and Schemes I, II (§6.2).

One :class:`ShiftStrategy` runs a 1-2 power-on upshift.  It is called once per
control cycle with the cycle's :class:`~.signals.Measurements` and the quality
indicator from the selected source (``A_o`` = dw_2/dt in rad/s^2 for
``quality='accel'``, ``T_s`` in N m for ``'torque'``) and answers pressure
commands and a status.  It knows the plant only through its calibration.

Signs: in first gear ``w_2 = R_1 w_1`` with ``R_1 < R_2``, so the on-coming slip
``s = w_1 - w_2/R_2`` is positive and the on-coming torque ``T_c2 > 0``
decelerates ``w_1``; the off-going slip ``w_1 - w_2/R_1`` turns negative when the
speed phase starts and positive on an engine flare.

Sensing (what the TCU node gives over CAN): speeds are 69-tooth pulse counts per
16 ms cycle (quantum 5.7 rad/s, 16 rad/s on ``w_2/R_1``), far coarser than the slips
the rules act on, so slips, the input acceleration and Schemes I/II's output speed
come from the cumulative shaft angles (:class:`ShaftAngles`): trigger #3 is the
off-going slip angle ``theta_1 - theta_2/R_1`` leaving its value at shift start by
``slip_angle``; the on-coming lock is its slip angle ``theta_1 - theta_2/R_2`` standing
still over ``lock_cycles``; windowed slips feed the speed-phase plan at their own age.

Speed-phase laws (derived from the chapter-2 model; see also :mod:`.trajectories`):

* acceleration-based hybrid (§3.2.3, eqs. 26-27): with C1 released, eq. (11) gives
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
* torque-based hybrid (§3.2.2, eqs. 22-25, appendix B): ``S_1 = T_s - T_sd`` with
  ``dT_s = K_s2 (R_d w_2 - w_wf)`` (15) gives the desired output speed
  ``w_2d = (dT_sd - k_1 sat(S_1/delta_1) + K_s2 w_wf)/(K_s2 R_d)`` (23);
  ``S_2 = w_2 - w_2d`` with ``I_2 dw_2 = T_c2/R_2 + T_c1/R_1 - R_d (T_s + T_fd)`` (11)
  gives ``T_c2 = R_2 [R_d T_s + R_d T_fd(w_2d) + I_2 (dw_2d - k_2 sat(S_2/delta_2)) - T_c1/R_1]`` (25).
  The damping torque is evaluated at the desired speed, ``T_fd(w_2d) = C_t (R_d w_2d - w_wf)``:
  cancelling the measured one through a 16 ms hold would need ``k_2/delta_2 > R_d^2 C_t/I_2``
  (420 1/s) against (B.9) ``k_2/delta_2 <= 1/dt`` (62.5 1/s); left in place it adds the
  plant's own damping ``-R_d^2 C_t S_2/I_2`` to dS_2/dt.  Gains and layers come from
  :func:`.mssc.design`.
* Schemes I/II: sliding control of the output speed ``S = w_2 - w_2d`` with
  ``dw_2d = A_od`` and the same reduced output balance:
  ``T_c2 = R_2 [J_veh (A_od - lambda phi sat(S/phi)) + R_d h_f F_L - T_c1/R_1]``.
"""
from __future__ import annotations

import collections
import math

from ..dbc.enums import FaultFlag
from ..errors import ParameterError
from . import trajectories as tj
from .calibration import Calibration
from .mssc import design
from .quality import QUALITIES
from .signals import Commands, Measurements, ShiftPhase, ShiftStatus

STRATEGIES = ("hybrid", "scheme1", "scheme2")

__all__ = ["ShiftStrategy", "make_strategy", "STRATEGIES"]


class ShaftAngles:
    """Recent cumulative shaft angles (rad) from the pulse counters, for windowed speeds and slips.

    A pulse-count speed is the mean over one cycle and its quantum is
    2 pi/(teeth dt) (5.7 rad/s at 69 teeth, 16 ms; 16 rad/s on w_2/R_1), far above the
    slips the strategies act on.  Angles are exact to one tooth (2 pi/teeth), so a slip
    angle such as theta_1 - theta_2/R_1 stays constant to within a few quanta while a
    clutch is locked, and an n-cycle difference gives a speed with an n times finer
    quantum (lag n/2 cycles).
    """

    def __init__(self, R_1: float, R_2: float, dt: float, depth: int):
        self.R_1, self.R_2, self.dt = R_1, R_2, dt
        self._hist = collections.deque(maxlen=depth + 1)

    def push(self, meas: Measurements):
        self._hist.append((meas.theta_1, meas.theta_2 / self.R_1, meas.theta_2 / self.R_2, meas.theta_2))

    def input(self, back: int = 0) -> float:
        """theta_1, rad, ``back`` cycles ago (the oldest kept when history is short)."""
        return self._at(back)[0]

    def slip_angles(self, back: int = 0) -> tuple[float, float]:
        """Off-going theta_1 - theta_2/R_1 and on-coming theta_1 - theta_2/R_2, rad."""
        a, b, c, _ = self._at(back)
        return a - b, a - c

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
        return (self._at(0)[3] - self._at(n)[3]) / (n * self.dt) if n >= 1 else 0.0

    def input_accel(self, n: int) -> float:
        """dw_1/dt (rad/s^2): second difference of theta_1 over two n-cycle windows (refers to n cycles ago)."""
        n = min(n, (len(self._hist) - 1) // 2)
        if n < 1:
            return 0.0
        return (self.input() - 2.0 * self.input(n) + self.input(2 * n)) / (n * self.dt) ** 2

    def on_coming_range(self, n: int) -> float:
        """Spread (rad) of the on-coming slip angle over the last n cycles (inf with less history)."""
        if len(self._hist) <= n:
            return math.inf
        phi = [self.slip_angles(k)[1] for k in range(n + 1)]
        return max(phi) - min(phi)

    def _at(self, back):
        h = self._hist
        return h[max(len(h) - 1 - back, 0)]


def sat(x: float) -> float:
    """Saturation function: x clipped to [-1, 1] (replaces sgn, Slotine and Li)."""
    return max(-1.0, min(1.0, x))


class ShiftStrategy:
    """A 1-2 upshift controller: ``name`` in STRATEGIES, ``quality`` in QUALITIES, loop time in s."""

    def __init__(self, cal: Calibration, loop_time: float, name: str = "hybrid", quality: str = "accel"):
        if name not in STRATEGIES:
            raise ParameterError(f"unknown strategy {name!r} (choose from {', '.join(STRATEGIES)})")
        if quality not in QUALITIES:
            raise ParameterError(f"unknown quality indicator {quality!r} (choose from {', '.join(QUALITIES)})")
        if not loop_time > 0:
            raise ParameterError(f"loop time {loop_time!r} s must be > 0")
        self.cal, self.dt, self.name, self.quality_kind = cal, float(loop_time), name, quality
        self.status = ShiftStatus()
        self.mssc = None
        if name == "hybrid" and quality == "torque":
            self.mssc = design(self.dt, [cal.B_1, cal.B_2], [cal.C_1, cal.C_2], [cal.K_s2 * cal.R_d], cal.delta_1)
        self.angles = ShaftAngles(cal.R_1, cal.R_2, self.dt,
                                  max(2 * cal.accel_window, cal.speed_window, cal.lock_cycles, cal.output_window))
        self._P_d1 = cal.P_hold
        self._P_d2 = 0.0
        # quality indicator over the last q0_window s in gear: the level "at the beginning of the
        # shift" (§3.2.1 c) as a mean, not one noisy sample of an estimator
        self._q_recent = collections.deque(maxlen=max(1, round(cal.q0_window / self.dt)))
        self._reset_shift()

    # ------------------------------------------------------------------ requests
    def request_shift(self, target_gear: int, meas: Measurements):
        """Accept a 1-2 upshift when in first gear and idle; returns (accepted, reason)."""
        st = self.status
        if st.phase in (ShiftPhase.FILL, ShiftPhase.TORQUE, ShiftPhase.SPEED):
            return False, f"shift {st.gear}-{st.target_gear} in progress"
        if st.gear != 1 or target_gear != 2:
            return False, f"only the 1-2 upshift is implemented (in gear {st.gear}, requested {target_gear})"
        self._reset_shift()
        self._pending = True
        st.target_gear = 2
        st.fault &= ~FaultFlag.ShiftTimeout
        return True, "accepted"

    def _reset_shift(self):
        self._pending = False
        self.t0 = self._t1 = None
        self.q0 = self.q_target = self.load = None
        self.plan = None
        self._off_start = self._off_t = None
        self._phi1_ref = None     # rad, off-going slip angle at shift start (trigger #3)
        self._fast = False
        self._q_filt = None
        self._u = 0.0             # integrated switching correction of the accel-based law, N m
        self._last_desired = None  # (T_sd, v, T_s) of the previous cycle for backward differences
        self._w2d = 0.0
        self._Tc2_prev = None

    # ------------------------------------------------------------------ cycle
    def update(self, meas: Measurements, quality: float | None):
        """One control cycle: pressure commands (kPa) and status for measurements ``meas``."""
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
        if st.phase in (ShiftPhase.FILL, ShiftPhase.TORQUE, ShiftPhase.SPEED):
            if self.name == "hybrid":
                self._hybrid(meas, quality)
            else:
                self._scheme(meas)
            if st.phase == ShiftPhase.SPEED:
                self._check_lock(meas)
            if st.phase != ShiftPhase.DONE and meas.t - self.t0 > cal.shift_timeout:
                self._abort()
        if st.phase in (ShiftPhase.IDLE, ShiftPhase.DONE, ShiftPhase.FAULT):
            self._P_d1, self._P_d2 = (cal.P_hold, 0.0) if st.gear == 1 else (0.0, cal.P_full)
        st.quality = float(quality) if quality is not None else 0.0
        self._P_d1 = min(max(self._P_d1, 0.0), cal.P_max)
        self._P_d2 = min(max(self._P_d2, 0.0), cal.P_max)
        return Commands(self._P_d1, self._P_d2), ShiftStatus(**vars(st))

    def _q0_of(self, quality):
        """The quality level at shift start: the pre-shift mean (the current value without history)."""
        if self._q_recent:
            return sum(self._q_recent) / len(self._q_recent)
        return quality

    def _start(self, meas, quality):
        """t0 (§3.2.1 a): learn the road load and the target quality indicator, start the fill."""
        cal, st = self.cal, self.status
        self._pending = False
        self.t0 = meas.t
        self._t1 = meas.t + cal.fill_time   # s, calibrated end of the fill (t1)
        if self.quality_kind == "accel" or self.name != "hybrid":
            a0 = quality if (quality is not None and self.quality_kind == "accel") else None
            self.load = tj.load_from_A_o(cal, 1, meas.T_e, a0) if a0 is not None else self._load_from_speeds(meas)
            self.q0 = a0 if a0 is not None else tj.quasi_steady_A_o(cal, 1, meas.T_e, self.load)
            self.q_target = tj.quasi_steady_A_o(cal, 2, meas.T_e, self.load)
        else:
            T_s0 = quality if quality is not None else tj.quasi_steady_T_s(cal, 1, meas.T_e, 0.0)
            self.load = tj.load_from_T_s(cal, 1, meas.T_e, T_s0)
            self.q0 = T_s0
            self.q_target = tj.quasi_steady_T_s(cal, 2, meas.T_e, self.load)
        self._off_start, self._off_t = self._P_d1, meas.t
        n = cal.speed_window
        self._phi1_ref = sum(self.angles.slip_angles(k)[0] for k in range(n + 1)) / (n + 1)
        st.phase = ShiftPhase.FILL
        st.desired = self.q_target

    def _load_from_speeds(self, meas):
        """Road load from the measured input acceleration (schemes that use no quality indicator)."""
        return tj.load_from_A_o(self.cal, 1, meas.T_e, self.cal.R_1 * self._dw1)

    # ------------------------------------------------------------------ helpers
    def _slips(self):
        """Off-going slip w_1 - w_2/R_1 and on-coming slip w_1 - w_2/R_2 (rad/s), means over speed_window cycles."""
        return self.angles.slips(self.cal.speed_window)

    @property
    def _slip_time_lag(self):
        """Age (s) of the windowed slips: half the window."""
        return 0.5 * self.cal.speed_window * self.dt

    def _desired(self, t, s2, T_e):
        return self.plan.desired(t, s2, T_e, t - self._slip_time_lag)

    def _T_c1(self, meas):
        """Off-going torque estimate from its pressure sensor while it slips (capacity x slip direction)."""
        s1, _ = self._slips()
        if abs(s1) < self.cal.slip_detect:
            return 0.0
        return math.copysign(max(meas.P_c1, 0.0) * self.cal.A_1 * self.cal.mu_1, s1)

    def _hold_floor(self, meas):
        """Off-going pressure that keeps its slip at zero: margin x (T_in - T_c2) / (A_1 mu_1), kPa."""
        cal = self.cal
        T_in = meas.T_e - cal.J_engine * self._dw1
        T_c2 = max(meas.P_c2, 0.0) * cal.A_2 * cal.mu_2
        return cal.hold_margin * max(T_in - T_c2, 0.0) / (cal.A_1 * cal.mu_1)

    def _filter_quality(self, quality):
        """First-order low-pass of the quality indicator for the triggers.

        The output acceleration leads the output torque: at the on-coming clutch's
        torque onset the driveline twist accelerates and A_o dips far below its
        quasi-static value for about 0.1 s (more than the whole initial - target
        span), which would fire trigger #2 at once; the filter keeps that onset
        visible for trigger #1 but not as a completed torque transfer.  (The twist
        rate cannot be removed from pulse counts: the twist is under two teeth of
        the wheel ring.)  Trigger #2 releases the off-going only down to the hold
        floor, so an early trigger #2 cannot cause a flare.
        """
        if quality is None:
            return self._q_filt
        if self._q_filt is None:
            self._q_filt = quality
        else:
            w = self.dt / (self.cal.quality_tau + self.dt)
            self._q_filt += w * (quality - self._q_filt)
        return self._q_filt

    def _off_ramp(self, t, rate):
        return self._off_start - rate * (t - self._off_t)

    def _command_torque(self, T_c2, rate):
        """On-coming pressure command (kPa) for torque T_c2 changing at ``rate`` (N m/s): actuator lead 2 zeta/w_n."""
        cal = self.cal
        lead = 2.0 * cal.zeta / cal.omega_n
        return (T_c2 + lead * rate) / (cal.A_2 * cal.mu_2)

    def _start_speed_phase(self, meas, delay=0.0):
        _, s2 = self._slips()
        self.plan = tj.SpeedPlan(self.cal, meas.t + delay - self._slip_time_lag, s2, self.load)
        self.status.phase = ShiftPhase.SPEED
        self._u = 0.0
        self._Tc2_prev = self._P_d2 * self.cal.A_2 * self.cal.mu_2
        self._last_desired = None
        self._w2d = self.angles.output_speed(self.cal.output_window)

    def _check_lock(self, meas):
        """On-coming lock: its slip angle theta_1 - theta_2/R_2 stops changing (spread over lock_cycles)."""
        if self.angles.on_coming_range(self.cal.lock_cycles) <= self.cal.lock_angle:
            st = self.status
            st.phase, st.gear = ShiftPhase.DONE, 2

    def _abort(self):
        """Shift time-out: before the off-going slips, back to first gear; after, force the lock.

        Until trigger #3 the off-going still carries the input torque and re-applying it is
        a tie-up the engine pulls through; once the speed phase started, re-engaging first gear
        would flare the engine, so the on-coming goes to full pressure instead.
        """
        st = self.status
        st.gear = 2 if st.phase == ShiftPhase.SPEED else 1
        st.target_gear = st.gear
        st.phase = ShiftPhase.FAULT
        st.fault |= FaultFlag.ShiftTimeout

    def _rate_of(self, T_c2):
        prev, self._Tc2_prev = self._Tc2_prev, T_c2
        return 0.0 if prev is None else (T_c2 - prev) / self.dt

    # ------------------------------------------------------------------ hybrid
    def _hybrid(self, meas, quality):
        cal, st = self.cal, self.status
        t = meas.t
        if st.phase in (ShiftPhase.FILL, ShiftPhase.TORQUE):
            if t >= self._t1 and st.phase == ShiftPhase.FILL:
                st.phase = ShiftPhase.TORQUE
            t1 = self._t1
            # On-coming: fill pressure, then a ramp from t1 bounded at the lock-up pressure (b)-(d).
            if st.phase == ShiftPhase.FILL:
                self._P_d2 = cal.P_fill
            else:
                self._P_d2 = min(cal.P_fill + cal.on_rate * (t - t1), cal.P_lock_bound)
            # Quality-indicator triggers (c), (d): drop as a fraction of initial - target.
            q = self._filter_quality(quality) if self.quality_kind == "accel" else quality
            span = self.q0 - self.q_target
            drop = (self.q0 - q) / span if (q is not None and span != 0.0) else 0.0
            tr1, tr2 = (cal.trigger_1, cal.trigger_2) if self.quality_kind == "accel" else (cal.trigger_1_torque, cal.trigger_2_torque)
            if not self._fast and drop >= tr1:
                self._fast = True
                st.trigger_1 = True
                self._off_start, self._off_t = self._P_d1, t
                if st.phase == ShiftPhase.FILL:
                    # The on-coming carries torque already: it filled early, so its ramp starts now.
                    st.phase, self._t1 = ShiftPhase.TORQUE, t
            if self._fast and self._off_start > 0.0 and drop >= tr2:
                st.trigger_2 = True
                self._off_start = 0.0
            # Until the off-going slips it never drops below the pressure that keeps it locked
            # against the measured on-coming torque, even after trigger #2: a quality indicator
            # that dips at the on-coming torque onset must not release it into a flare.
            rate = cal.off_rate_fast if self._fast else cal.off_rate
            ramp = self._off_ramp(t, rate) if self._off_start > 0.0 else 0.0
            self._P_d1 = max(ramp, self._hold_floor(meas))
            st.desired = self.q_target
            # Trigger #3 (e): off-going slip detected as its slip angle leaving the start value.
            if abs(self.angles.slip_angles()[0] - self._phi1_ref) > cal.slip_angle:
                st.trigger_3 = True
                self._P_d1 = 0.0
                self._start_speed_phase(meas)
        if st.phase == ShiftPhase.SPEED:
            self._P_d1 = 0.0
            if self.quality_kind == "accel":
                self._speed_accel(meas, quality)
            else:
                self._speed_torque(meas, quality)

    def _speed_accel(self, meas, A_o):
        """Acceleration-based sliding control of the speed phase (§3.2.3, eqs. 26-27 rederived)."""
        cal, st = self.cal, self.status
        _, s2 = self._slips()
        d = self._desired(meas.t, s2, meas.T_e)
        S = (A_o if A_o is not None else d.A_od) - d.A_od
        # Switching term of (27), I_2 alpha_3 sat(S/phi_3), integrated: the correction of the
        # equivalent control T_c2d for model error and disturbances.
        self._u -= self.dt * cal.R_2 * cal.I_2 * cal.alpha_3 * sat(S / cal.phi_3)
        T_max = cal.P_max * cal.A_2 * cal.mu_2
        self._u = min(max(self._u, -T_max), T_max)
        T_c2 = d.T_c2d - cal.R_2 / cal.R_1 * self._T_c1(meas) + self._u
        self._P_d2 = self._command_torque(T_c2, self._rate_of(T_c2))
        st.desired, st.S_1, st.S_2, st.w_2d = d.A_od, S, 0.0, 0.0

    def _speed_torque(self, meas, T_s):
        """Torque-based multiple-surface sliding control of the speed phase (§3.2.2, eqs. 22-25)."""
        cal, st, mssc = self.cal, self.status, self.mssc
        _, s2 = self._slips()
        d = self._desired(meas.t, s2, meas.T_e)
        T_s = T_s if T_s is not None else d.T_sd
        S1 = T_s - d.T_sd
        last = self._last_desired
        dT_sd = 0.0 if last is None else (d.T_sd - last[0]) / self.dt
        k1, k2 = mssc.k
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

    # ------------------------------------------------------------------ schemes
    def _scheme(self, meas):
        """Schemes I and II: fill for the calibrated fill time, then on-coming feedback control (§6.2)."""
        cal, st = self.cal, self.status
        t = meas.t
        if st.phase == ShiftPhase.FILL:
            self._P_d2 = cal.P_fill
            if t < self.t0 + cal.fill_time:
                return
            # The on-coming clutch is assumed filled: start the feedback control.
            self._off_start, self._off_t = self._P_d1, t
            self._Tc2_prev = self._P_d2 * cal.A_2 * cal.mu_2
            if self.name == "scheme1":
                self._start_speed_phase(meas, cal.scheme_torque_time)
            else:
                st.phase = ShiftPhase.TORQUE
        s1, _ = self._slips()
        if st.phase == ShiftPhase.TORQUE:
            # Scheme II: ramp the off-going down, on-coming holds zero off-going slip.
            self._P_d1 = max(self._off_ramp(t, cal.scheme2_off_rate), 0.0)
            T_in = meas.T_e - cal.J_engine * self._dw1
            # The off-going pressure follows its command with lag tau_c1: use the command to anticipate.
            cap1 = self._P_d1 * cal.A_1 * cal.mu_1
            S = s1
            T_fill = cal.P_fill * cal.A_2 * cal.mu_2
            T_c2 = max(T_in - cap1 / cal.hold_margin, T_fill) + cal.J_engine * cal.scheme_lambda * cal.scheme_phi * sat(S / cal.scheme_phi)
            self._P_d2 = self._command_torque(T_c2, self._rate_of(T_c2))
            st.S_1, st.desired = S, 0.0
            if self._P_d1 <= 0.0:
                st.trigger_2 = True
                self._start_speed_phase(meas)
            return
        # Speed control of w_2 (Scheme I from the fill end, Scheme II after the off-going release).
        self._P_d1 = 0.0
        _, s2 = self._slips()
        d = self._desired(t, s2, meas.T_e)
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


def make_strategy(name: str, quality: str, calibration: Calibration, loop_time: float) -> ShiftStrategy:
    """The strategy ``name`` ('hybrid', 'scheme1', 'scheme2') on quality indicator ``quality`` ('accel', 'torque').

    ``loop_time`` (s) is the caller's: the TCU node's cycle, the DBC's 16 ms unless configured.
    """
    return ShiftStrategy(calibration, loop_time, name, quality)
