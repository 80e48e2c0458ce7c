"""The TCU's transmission: the gear it is in and, for each requested single-step shift, the strategy of its type.

A :class:`Transmission` stands where a single strategy stood (the TCU node calls
``request_shift``, ``update``, reads ``status``, sets ``cal``): it holds the strategy of the
current or last shift and, when a shift is requested that this strategy does not run (another
pair or direction, a coast shift), builds the one that does
(:func:`~.strategies.make_shift`, its type from :func:`~.strategies.shift_type`) on the pair's
calibration, handing over the shaft-angle history, the pre-shift quality samples and the fault
bits.  With one requested 1-2 power-on upshift from first gear the strategy built first runs it
(the thesis's runs are unchanged).  With ``launch`` on, first gear's element is also the launch
clutch (:class:`~.launch.LaunchControl`): in first gear without a shift under way the launch
controller sets its pressure while it is open or slipping, and no shift starts until it has
locked; a 2-1 asked for near a stop (first gear's input below ``launch_ready_speed``) goes to first
gear's kiss point instead (launch-ready).  With a gearbox that has a reverse, the lever at R at standstill
engages it: the reverse pair (:meth:`shiftbench.gearbox.Gearbox.pair_gears`) in place of the pair (1, 2), its
own element launching the car backwards as first gear's does forwards (:attr:`reverse`, the garage shifts
N -> R and R -> N/D).  In any other gear the lever at P or N (or R while rolling) opens the gear at speed
(rolling neutral) and back at D or M the gear the schedule names for the speed engages from open
(:class:`~.strategies.RollingEngagement`).  Bus-free.
"""
from __future__ import annotations

from ..errors import ParameterError
from ..gearbox import EXHAUSTED_PRESSURE, NEUTRAL, REVERSE
from .calibration import Calibration
from .launch import LaunchControl, LaunchState
from .signals import Commands, ShiftPhase
from .strategies import POWER_ON_UPSHIFT, RollingEngagement, ShiftStrategy, make_shift, make_strategy, shift_type

__all__ = ["Transmission"]


class Transmission:
    """Gear and shift strategies of an N-speed TCU.

    ``strategy``, ``quality``: the power-on upshift strategy and its quality indicator
    (:func:`~.strategies.make_strategy`); ``cal``: the calibration, of the pair (1, 2) of the
    two-speed; ``gearbox``: the TCU's belief of an N-speed gearbox (a :class:`shiftbench.gearbox.Gearbox`,
    each pair's calibration :meth:`.Calibration.for_pair`; None: the two-speed of ``cal`` itself);
    ``gear``: the initial gear, held on the pair (gear, gear+1) ((gear-1, gear) in the top gear, as
    the plant starts);
    ``shift_types``: run every shift type (off: only the upshift strategy's 1-2, as the thesis);
    ``calibrate``: g -> the calibration a shift of the pair (g, g+1) starts with (the adaptation's,
    :meth:`.adaptation.Adaptation.calibration`: each element's learned values in its slot; default the
    pair's as calibrated); ``launch``: first gear's element launches the car from standstill and opens as it
    stops (:attr:`launch`, a :class:`~.launch.LaunchControl` on the pair (1, 2)'s calibration; off: held in
    first gear whatever the speed, as the thesis); ``standing``: the launch control's start is at standstill (its
    element open), not on the move; ``reverse_speed`` (rad/s): with ``launch`` and a gearbox with a reverse, reverse
    engages only with the output speed |w_2| below it (the shift schedule's ``reverse_speed``).
    :attr:`active_pair` is the pair whose elements P_d1/P_d2 command (``TcuPressureCmd.ActivePair``): the lower gear
    g of the pair (g, g+1), or ``REVERSE``.
    """

    def __init__(self, strategy: str, quality: str, cal: Calibration, loop_time: float, gearbox=None,
                 gear: int = 1, shift_types: bool = False, calibrate=None, launch: bool = False,
                 standing: bool = False, reverse_speed: float = 1.0):
        gears = 2 if gearbox is None else gearbox.top
        if not 1 <= gear <= gears:
            raise ParameterError(f"initial gear {gear!r}: choose from 1..{gears}")
        self.strategy_name, self.quality, self.loop_time, self.gears = strategy, quality, loop_time, gears
        self.shift_types = shift_types
        self.gearbox = gearbox
        self.cal = cal
        self._calibrate = calibrate
        low = min(gear, gears - 1)
        self.current: ShiftStrategy = make_strategy(strategy, quality, self._pair_calibration(low), loop_time, low)
        if gear != self.current.status.gear:   # in the high gear of the first pair: hold it
            self.current.status.gear = self.current.status.target_gear = gear
        self.launch = LaunchControl(self._pair_calibration(1), loop_time, standing) if launch else None
        #: reverse's launch control, on the reverse pair's calibration (None without launch or without a reverse); it
        #: measures the output speed as reverse turns it, -w_2
        self.reverse = None
        if launch and gearbox is not None and gearbox.reverse_ratio is not None:
            self.reverse = LaunchControl(cal.for_pair(gearbox, REVERSE), loop_time, standing=True)
            self.reverse.state = LaunchState.NEUTRAL
        self.reverse_speed = reverse_speed
        self.in_reverse = False   # the reverse pair is loaded (engaged, engaging, or opening to leave)
        self._rolling = None      # in neutral at speed: the gear it left

    @property
    def rolling_neutral(self) -> bool:
        """The lever has opened a gear at speed (no launch control of it): no shift starts until it is back."""
        return self._rolling is not None

    @property
    def launching(self) -> bool:
        """The launch element is open or slipping (first gear not engaged yet)."""
        return self.launch is not None and not self.launch.engaged

    def _pair_calibration(self, g):
        if self._calibrate is not None:
            return self._calibrate(g)
        return self.cal if self.gearbox is None else self.cal.for_pair(self.gearbox, g)

    @property
    def name(self) -> str:
        return self.strategy_name

    @property
    def status(self):
        return self.current.status

    @property
    def gear(self) -> int:
        return self.current.status.gear

    @property
    def active_pair(self) -> int:
        """Lower gear g of the pair (g, g+1) whose elements the commands P_d1, P_d2 are for (``REVERSE``: the reverse
        pair)."""
        return REVERSE if self.in_reverse else self.current.low

    def request_shift(self, target_gear: int, meas, faults=()):
        """Accept a single-step shift to ``target_gear``; returns (accepted, reason) as a strategy's.

        Without ``shift_types`` the current strategy decides alone (the upshift strategy of the
        pair (1, 2): the thesis's one shift)."""
        st = self.current.status
        if self.launching:
            return False, f"launching: first gear's element is {self.launch.state.name.lower()}, not engaged yet"
        if self.rolling_neutral:
            return False, "neutral: the lever is not at D or M"
        if not self.shift_types or st.phase.active or faults:
            # the calibration (the adaptation's) for the shift it may start
            self.current.cal = self._pair_calibration(self.current.low)
            return self.current.request_shift(target_gear, meas, faults)   # it says why not
        if abs(target_gear - st.gear) != 1 or not 1 <= target_gear <= self.gears:
            return False, (f"only single-step shifts within gears 1..{self.gears} (in gear {st.gear}, "
                           f"requested {target_gear})")
        if self.launch is not None and (st.gear, target_gear) == (2, 1) and \
                meas.w_2 / self.launch.cal.R_1 < self.launch.cal.launch_ready_speed:
            self._ready_to_launch()
            return True, "launch-ready: first gear's element at its kiss point, no 2-1 at a stop"
        kind = shift_type(st.gear, target_gear, meas.T_e, self.cal)
        low = min(st.gear, target_gear)
        cal = self._pair_calibration(low)
        old = self.current
        if (old.low, old.to_gear, old.name) == (low, target_gear,
                                             self.strategy_name if kind == POWER_ON_UPSHIFT else kind):
            old.cal = cal
        else:
            self._hand_over(make_shift(kind, self.strategy_name, self.quality, cal, self.loop_time, low))
        return self.current.request_shift(target_gear, meas, faults)

    def _ready_to_launch(self):
        """Near a stop in second: first gear held on the pair (1, 2) -- second's element commanded off -- with its
        element open at the kiss point (launch-ready, :meth:`.launch.LaunchControl.ready`) instead of a 2-1."""
        self._hand_over(make_strategy(self.strategy_name, self.quality, self._pair_calibration(1), self.loop_time, 1))
        self.launch.ready()

    def _hand_over(self, new: ShiftStrategy):
        """Make ``new`` the current strategy, continuing from the old one."""
        new.take_over(self.current)
        self.current = new

    def update(self, meas, quality, faults=(), pedal: float = 0.0, input_measured: bool = True,
               neutral: bool = False, reverse: bool = False, drive_gear: int | None = None):
        """One cycle: the strategy's commands and status, the launch element's pressure instead of first gear's
        holding one while it launches (``pedal``: the driver's, 0 .. 1; ``input_measured``: ``meas.w_1`` is a
        measured speed, not the 0 before the sensor's first edges); ``neutral`` (the lever at P, N or R) in first gear
        opens it (:attr:`.launch.LaunchState.NEUTRAL`, the status's gear then neutral, 0) until the lever is back at D
        or M (the garage shift N -> D), in another gear it opens that gear (:meth:`_rolling_neutral`: back at D or M
        ``drive_gear`` engages, default the gear it left); ``reverse`` (the lever at R) engages reverse
        (:meth:`_reverse`)."""
        commands, status = self.current.update(meas, quality, faults)
        if self.reverse is not None and self._reverse(meas, status, reverse):
            lc = self.reverse
            P_d1 = lc.update(meas.w_1, -meas.w_2, meas.T_e, pedal, input_measured, not reverse)
            status.gear = status.target_gear = REVERSE if reverse else NEUTRAL
            return Commands(lc.cal.P_hold if P_d1 is None else P_d1, 0.0), status
        idle = status.phase in (ShiftPhase.IDLE, ShiftPhase.DONE)
        first = self.launch is not None and self.current.low == 1 and status.gear == 1 and idle   # the launch's
        if not first and self._rolling_neutral(meas, status, neutral and idle, drive_gear):
            status.gear = status.target_gear = NEUTRAL
            return Commands(0.0, 0.0), status
        if first:
            P_d1 = self.launch.update(meas.w_1, meas.w_2, meas.T_e, pedal, input_measured, neutral)
            if P_d1 is not None:
                commands = Commands(P_d1, commands.P_d2)
            if self.launch.state == LaunchState.NEUTRAL:
                status.gear = status.target_gear = NEUTRAL
        return commands, status

    def _rolling_neutral(self, meas, status, neutral: bool, gear: int | None) -> bool:
        """Whether the gear train stays open this cycle (both commands 0): the lever at P or N in a gear without a
        shift under way opens it, whatever the speed; back at D or M the gear ``gear`` (default the one it left)
        engages from open (:class:`~.strategies.RollingEngagement`, from the next cycle).  On another pair the
        switch waits until both elements read open (below ``EXHAUSTED_PRESSURE``): the plant loads a pair in
        neutral only then (docs/gearbox.md)."""
        if self._rolling is None:
            if not (neutral and status.gear >= 1):
                return False
            self._rolling = status.gear
        if neutral:
            return True
        gear = self._rolling if gear is None else gear
        low = min(gear, self.gears - 1)
        if low != self.current.low and max(meas.P_c1, meas.P_c2) >= EXHAUSTED_PRESSURE:
            return True
        if self.launch is not None and gear == 1 and \
                meas.w_2 / self.launch.cal.R_1 < self.launch.cal.launch_ready_speed:
            # near a stop first gear's launch control takes the car from neutral (launch-ready, as a 2-1 there):
            # pulled to first gear's speed the engine would stall
            self._hand_over(make_strategy(self.strategy_name, self.quality, self._pair_calibration(1),
                                          self.loop_time, 1))
            self.launch.state = LaunchState.NEUTRAL
        else:
            self._hand_over(RollingEngagement(self._pair_calibration(low), self.loop_time, self.quality, low, gear))
        self._rolling = None
        return True

    def _reverse(self, meas, status, reverse: bool) -> bool:
        """Whether the reverse pair is loaded this cycle (:attr:`in_reverse`), entering or leaving it.

        It is entered with the lever at R from first gear not engaged (its launch element open at kiss, or
        exhausted in neutral: measured below ``EXHAUSTED_PRESSURE``), no shift under way and the output at
        standstill (|w_2| <= ``reverse_speed``); reverse's launch control then takes the shared element from where
        it is to kiss (N -> R: it refills, as in N -> D).  It is left with the lever elsewhere once that element is
        open again (commanded 0 until it is below ``EXHAUSTED_PRESSURE``), first gear's launch control in neutral
        (R -> D: it goes on to kiss from there).  The plant switches the pair in neutral (docs/gearbox.md)."""
        open_ = meas.P_c1 < EXHAUSTED_PRESSURE
        if not self.in_reverse:
            if reverse and open_ and abs(meas.w_2) <= self.reverse_speed and self.current.low == 1 and \
                    status.gear == 1 and status.phase in (ShiftPhase.IDLE, ShiftPhase.DONE) and \
                    self.launch.state != LaunchState.LOCKED:
                self.in_reverse = True
                self.reverse.state = LaunchState.NEUTRAL
            return self.in_reverse
        if not reverse and open_:
            self.in_reverse = False
            self.reverse.state = self.launch.state = LaunchState.NEUTRAL
        return self.in_reverse
