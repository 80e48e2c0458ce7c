"""The bench's driver: ``BenchDriver`` frames, one per plant cycle, with constant inputs or from a driver model.

A bench drives with fixed inputs (:class:`ConstantDriver`: pedal 1.0, the thesis's constant engine
torque, the brake released and the lever in D) or follows a drive cycle (:class:`CycleDriver`, whose
pedal and brake come from :class:`PreviewDriver` each cycle). Each frame names the plant cycle its
values hold from (``AtCycle``), so that receivers apply a driver's inputs at the same cycle in lockstep
and in real time.

**The driver model** (:class:`PreviewDriver`, bus-free) is a preview PI controller on speed error, as
a chassis-dynamometer driver follows the trace on the driver's aid ahead of the car: at time t it
looks ``look_ahead`` seconds ahead on the cycle and acts on

* the previewed speed error e = v_ref(t + T_p) - v (m/s), proportional ``k_p`` and integral ``k_i``
  (the integral held while the output is saturated: no wind-up, and reset at standstill);
* the previewed acceleration a_ref = (v_ref(t + T_p) - v_ref(t)) / T_p (m/s^2), fed forward with ``k_ff``.

The sum u (1) is the pedal when positive and, times ``brake_gain``, the brake when negative; between
``-coast_band`` and 0 neither is pressed (the car coasts on its drag). Standing with the cycle at 0 now
and ahead, the driver holds the brake at ``brake_hold`` with the pedal released. The look-ahead of
1 s covers the lag from pedal to wheel torque (engine, a shift's torque phase) and is the time
tolerance WLTP grants (±1 s); :func:`~.cycles.trace_error` measures the result against the legal
band of the trace (±2 km/h, ±1 s).
"""
from __future__ import annotations

import dataclasses

from ...dbc.enums import Lever
from ...port import Port

__all__ = ["PreviewDriver", "ConstantDriver", "CycleDriver"]


@dataclasses.dataclass
class PreviewDriver:
    """The driver model of this module's docstring on ``cycle`` (a :class:`~.cycles.Cycle`).

    Gains: ``k_p`` (1 per m/s), ``k_i`` (1 per m), ``k_ff`` (1 per m/s^2); ``look_ahead`` T_p (s);
    ``brake_gain`` (1), ``coast_band`` (1), ``brake_hold`` (1, at standstill).
    """

    cycle: object
    look_ahead: float = 0.5
    k_p: float = 0.6
    k_i: float = 0.05
    k_ff: float = 0.10
    brake_gain: float = 1.0
    coast_band: float = 0.02
    brake_hold: float = 0.3
    integral: float = 0.0   # m, the integral of the previewed speed error

    def step(self, t: float, v: float, dt: float) -> tuple[float, float]:
        """Pedal and brake (0..1) at time ``t`` (s) for vehicle speed ``v`` (m/s); ``dt`` (s) since the last step."""
        # the look-ahead stops at the trace's end (a window of a cycle goes on at its last speed)
        now, ahead = float(self.cycle.speed_at(t)), float(self.cycle.speed_at(min(t + self.look_ahead,
                                                                                   self.cycle.time[-1])))
        if now == 0.0 and ahead == 0.0 and v < 0.5:
            self.integral = 0.0
            return 0.0, self.brake_hold
        error = ahead - v
        u = self.k_ff * (ahead - now) / self.look_ahead + self.k_p * error + self.k_i * self.integral
        saturated = (u >= 1.0 and error > 0) or (u * self.brake_gain <= -1.0 and error < 0)
        if not saturated:
            self.integral += error * dt
        if u >= 0:
            return min(u, 1.0), 0.0
        if u > -self.coast_band:
            return 0.0, 0.0
        return 0.0, min((-u - self.coast_band) * self.brake_gain, 1.0)


class ConstantDriver:
    """Sends ``BenchDriver`` on ``port`` once per plant cycle: ``pedal`` and ``brake`` (0..1), ``lever``.

    ``cycle()``: the newest plant cycle (unwrapped) the bench knows of, for :meth:`service` (a lockstep
    controller); a bench that reads its bus itself calls :meth:`send` with the cycle it saw.
    """

    def __init__(self, port: Port, cycle, pedal: float = 1.0, brake: float = 0.0, lever: Lever = Lever.D):
        self.port, self.cycle = port, cycle
        self.values = {"Pedal": pedal, "Brake": brake, "Lever": int(lever), "TipUp": 0, "TipDown": 0}
        self.sent = None   # the cycle of the last frame sent

    def inputs(self, k: int) -> None:
        """Set the inputs of plant cycle ``k`` in :attr:`values` before its frame goes out (constant: nothing)."""

    def send(self, k: int) -> bool:
        """Send the frame of plant cycle ``k`` (unwrapped) unless it went out already; True when it did."""
        if k < 0 or k == self.sent:
            return False
        self.inputs(k)
        self.sent = k
        self.port.send("BenchDriver", {**self.values, "AtCycle": k % 65536})
        return True

    def service(self, timeout: float = 0.0) -> bool:
        """As a lockstep controller: hear what is queued (the SecOC sessions the frames must carry), then send the
        current cycle's frame."""
        self.port.recv(0.0)
        return self.send(self.cycle())


class CycleDriver(ConstantDriver):
    """:class:`ConstantDriver` whose pedal and brake come from ``model`` (a :class:`PreviewDriver`) each cycle.

    ``speed()``: the vehicle speed (m/s) the driver sees at the current cycle (the car's, as a driver sees
    the road: not a CAN signal); ``loop_time``: the plant cycle (s), cycle k at t = k * loop_time.
    """

    def __init__(self, port: Port, cycle, model: PreviewDriver, speed, loop_time: float, lever: Lever = Lever.D):
        super().__init__(port, cycle, 0.0, model.brake_hold, lever)
        self.model, self.speed, self.loop_time = model, speed, loop_time
        self.pedal_brake = (0.0, model.brake_hold)   # the inputs last sent

    def inputs(self, k: int) -> None:
        dt = self.loop_time if self.sent is None else (k - self.sent) * self.loop_time
        self.pedal_brake = self.model.step(k * self.loop_time, self.speed(), dt)
        self.values["Pedal"], self.values["Brake"] = self.pedal_brake
