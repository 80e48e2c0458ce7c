"""Launch from standstill, bus-free: first gear's element as the launch clutch (docs/drive.md).

The plant has no torque converter, so the car starts on the first-gear element that the 1-2
upshift releases (slot 1 of the pair (1, 2): the six-speed's brake D, the two-speed's C1).
:class:`LaunchControl` commands its pressure P_d1 (kPa) while first gear is the TCU's gear and no
shift is under way, in four states (:class:`LaunchState`):

* ``KISS``: the element at its kiss pressure ``P_kiss`` (filled, its torque too small to move the
  car held on its brake); the engine idles on the engine controller's idle-speed controller.
* ``SLIP`` (the pedal pressed): the element's torque holds the input (= engine) speed w_1 at the
  launch speed ``w_L = launch_speed_min + pedal (launch_speed_max - launch_speed_min)``::

      e    = w_1 - max(w_L, w_2/R_1)                     (rad/s)
      T_c  = T_e + k_p e + k_i ∫ e dt                    (N m, T_e: the engine controller's torque)
      P_d1 = T_c / (A_1 mu_1)                            (kPa, within P_kiss .. P_hold)

  With T_c = T_e the engine speed stands still; the feedback takes the engine to w_L (at the
  closed loop's time constant (I_e + I_1) / k_p) and removes the model error (the engine torque
  reported a cycle late, the damper, the friction's slope).  The integral stops while P_d1 is at a
  bound in the error's direction (no wind-up).  The car accelerates on T_c until the element's
  output side w_2/R_1 reaches the engine: its slip ``|w_1 - w_2/R_1|`` below ``launch_lock_slip``
  for ``launch_lock_cycles`` cycles (and w_2/R_1 above ``launch_open_speed + launch_lock_slip``)
  closes it to ``P_hold``.  The pedal released while slipping opens it to kiss.  Pressed while the car
  still rolls faster than w_L in first (launch-ready on a stop's approach, below), the engine comes up
  to the output side on its own torque, the element at kiss, and the element closes at synchronism.
* ``LOCKED``: first gear engaged, the commands are the shift strategy's (P_hold).  An input speed
  below ``launch_open_speed`` (the car slowing to a stop, or lugging uphill) opens the element
  again -- to kiss with the pedal released, to ``SLIP`` with it pressed -- before the engine falls
  to its idle speed: no stall.

* ``NEUTRAL`` (the lever at P, N or R; reverse then engages from here at standstill, on its own launch
  control: :class:`~.transmission.Transmission`): the element is commanded 0 and exhausts.  The garage
  shift N -> D takes it to ``KISS`` (to ``SLIP`` with the pedal pressed): the exhausted element refills at
  the kiss command over its fill time, carrying nothing, and then rises to the kiss pressure (the
  actuator's second order, no overshoot to speak of) -- a controlled engagement with no fill pulse, since
  the plant's fill time does not depend on the command (eq. (21)) and a pulse held past the true fill
  would carry its pressure into the filled element (the engagement shock; docs/shift-types.md measures
  both).

A 2-1 asked for near a stop (first gear's input speed w_2/R_1 below ``launch_ready_speed``) is no shift:
the transmission lets second gear's element go and calls :meth:`LaunchControl.ready`, which opens first
gear's element to ``KISS`` without locking it (a lock there would open again within about a shift's time).

It starts ``KISS`` on a standstill start (the plant's standstill state has the element open) and
``LOCKED`` on the move (first gear engaged, as before); an input speed not measured yet (the first
cycle, before the sensor's first edges) never opens it: read as 0 it would open a car rolling in
first, which then slips and locks again -- a launch that did not happen.  Inputs are
what the TCU measures on the bus: the speed sensors' w_1 and w_2, the engine controller's torque
(``EcmEngineStatus``) and the driver's pedal (``BenchDriver``).
"""
from __future__ import annotations

import enum

from .calibration import Calibration

__all__ = ["LaunchControl", "LaunchState"]


class LaunchState(enum.IntEnum):
    LOCKED = 0   # first gear engaged: the strategy's commands
    KISS = 1     # element open at its kiss pressure
    SLIP = 2     # element slipping under launch control
    NEUTRAL = 3  # lever P, N or R: the element exhausted


class LaunchControl:
    """The launch element's controller on ``cal`` (the calibration of the pair (1, 2): its R_1, A_1, mu_1) at loop
    time ``loop_time`` s; ``standing``: the car starts from standstill (the element open at kiss), else on the move
    (first gear engaged)."""

    def __init__(self, cal: Calibration, loop_time: float, standing: bool = False):
        self.cal, self.dt = cal, loop_time
        self.state = LaunchState.KISS if standing else LaunchState.LOCKED
        self.integral = 0.0   # N m, k_i times the integrated speed error
        self._closing = 0     # cycles the slip has been below launch_lock_slip
        self.P_d1 = cal.P_hold

    @property
    def engaged(self) -> bool:
        """First gear is engaged (no launch under way)."""
        return self.state == LaunchState.LOCKED

    def target(self, pedal: float) -> float:
        """Launch speed w_L (rad/s) at ``pedal`` (0 .. 1)."""
        c = self.cal
        return c.launch_speed_min + min(max(pedal, 0.0), 1.0) * (c.launch_speed_max - c.launch_speed_min)

    def update(self, w_1: float, w_2: float, T_e: float, pedal: float, measured: bool = True,
               neutral: bool = False) -> float | None:
        """One cycle: input and output speed (rad/s), the engine torque (N m), the pedal (0 .. 1), whether the input
        speed has been measured yet, the lever in a neutral position (``neutral``: P, N, or R); returns P_d1 (kPa),
        or None when first gear is engaged (the strategy's commands hold)."""
        c = self.cal
        if neutral:
            self.state, self.integral, self._closing = LaunchState.NEUTRAL, 0.0, 0
            self.P_d1 = 0.0
            return self.P_d1
        if self.state == LaunchState.NEUTRAL:   # the garage shift N -> D: the element refills to kiss
            self._open(pedal)
        if self.state == LaunchState.LOCKED:
            if w_1 >= c.launch_open_speed or not measured:
                return None
            self._open(pedal)
        elif self.state == LaunchState.KISS and pedal > 0.0:
            self._open(pedal)
        elif self.state == LaunchState.SLIP and pedal <= 0.0:
            self._open(pedal)
        if self.state == LaunchState.KISS:
            self.P_d1 = c.P_kiss
            return self.P_d1
        slip, w_out = w_1 - w_2 / c.R_1, w_2 / c.R_1
        self._closing = self._closing + 1 if abs(slip) < c.launch_lock_slip and \
            w_out > c.launch_open_speed + c.launch_lock_slip else 0
        if self._closing >= c.launch_lock_cycles:
            self.state = LaunchState.LOCKED
            return None
        # rolling (launch-ready on a stop's approach) with the output side above w_L: the engine comes up to it
        # on its own torque, the element at kiss, and closes at synchronism -- not dragged up by a closing element
        e = w_1 - max(self.target(pedal), w_out)
        gain = c.A_1 * c.mu_1   # N m/kPa
        P = (T_e + c.launch_kp * e + self.integral) / gain
        P_lo, P_hi = c.P_kiss, c.P_hold
        if not ((P <= P_lo and e < 0) or (P >= P_hi and e > 0)):
            self.integral += c.launch_ki * e * self.dt
        self.P_d1 = min(max(P, P_lo), P_hi)
        return self.P_d1

    def ready(self):
        """Open the element to its kiss point (launch-ready) from wherever it is: the car nearly at rest in second,
        first gear to be launched rather than locked (:class:`~.transmission.Transmission`)."""
        self._open(0.0)

    def _open(self, pedal: float):
        """Open the element: to slip control on the pedal, else to kiss."""
        self.state = LaunchState.SLIP if pedal > 0.0 else LaunchState.KISS
        self.integral = 0.0
        self._closing = 0
