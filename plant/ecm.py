"""The engine controller (ECM), bus-free: the driver's demand, the TCU's torque requests, the torque it sets.

Once per plant cycle (loop time dt) :meth:`Ecm.update` takes the engine speed,
the accelerator pedal and the TCU's newest torque request (or none, when its
frame did not come) and returns the brake torque the engine delivers over the
next cycle, with what ``EcmTorqueStatus`` reports (:class:`EcmStatus`).

* **Driver demand** (map engine): the pedal is the relative air charge the driver
  asks for, ``T_d = pedal (T_full + T_f) - T_f`` (:meth:`EngineParams.torque`);
  with the pedal released below ``idle_speed + idle_band`` the idle-speed
  controller (PI on the speed error, anti-windup by clamping) asks for what holds
  the idle speed, above it the overrun fuel cut leaves ``-T_f``.
* **Two torque paths**: the air path (throttle, manifold filling) reaches its
  target with the time constant ``tau_air``; the spark path (ignition retard, then
  fuel cut) caps the torque of the air charge and follows its target with the
  firing interval as time constant, so that a fast reduction is complete (to 2 %)
  within one combustion cycle (two revolutions).
* **Requests** (``TorqueRequestType``): *Limit* caps the torque at the requested
  value (both paths: the air target too), *FastReduction* takes it there by the
  spark path with the air held at the driver's demand (the torque comes back at
  once when released), *SlowReduction* by the air path, *None* goes back to the
  demand.  Every target lies in what the engine can do now: at least ``-T_f`` (the
  floor: every cylinder's fuel cut), at most the full-load torque (``-T_f`` above
  the rev limiter).  A request is **denied** (state Denied, the demand applies)
  when nothing can control the torque (the constant engine) or when reducing it
  would stall the engine (the idle-speed controller holds it); a request whose
  frames stop coming for ``request_timeout`` cycles **times out** (state TimedOut,
  back to the demand) until the TCU sends a new one or none.
* **Acknowledgement**: ``AckCounter`` is the RequestCounter of the newest request
  taken (applied or denied).

The constant engine (``mode = "constant"``) delivers the torque it is given
(``T_constant``: Table 4.1's T_e, or the plant's tip-in) whatever happens.
"""
from __future__ import annotations

import dataclasses
import math

from ..dbc.enums import InterventionState, TorqueRequestType
from .engine import RPM, EngineParams

__all__ = ["Ecm", "EcmStatus", "TorqueRequest"]


@dataclasses.dataclass(frozen=True)
class TorqueRequest:
    """The TCU's torque request as ``TcuTorqueRequest`` carries it."""

    kind: TorqueRequestType = TorqueRequestType.None_
    torque: float = 0.0      # N m
    counter: int = 0


@dataclasses.dataclass(frozen=True)
class EcmStatus:
    """What one cycle of the ECM decided: the torque the engine delivers and ``EcmTorqueStatus``'s values."""

    T_e: float               # N m, brake torque over the next cycle
    demand: float            # N m, the driver's demand (with the idle-speed controller's share)
    pedal: float             # 0 .. 1
    state: InterventionState
    ack: int                 # RequestCounter of the newest request taken
    T_min: float             # N m, the lowest torque reachable now
    T_max: float             # N m, the highest


_REDUCTION = {TorqueRequestType.Limit: InterventionState.Limit, TorqueRequestType.FastReduction: InterventionState.Fast,
              TorqueRequestType.SlowReduction: InterventionState.Slow}


class Ecm:
    """The engine controller of ``engine`` at loop time ``loop_time`` s; ``T_e0``: the torque it starts at (N m)."""

    def __init__(self, engine: EngineParams, loop_time: float, T_e0: float = 0.0):
        self.engine, self.loop_time = engine, loop_time
        self.T_air = self.T_e = T_e0   # N m: torque of the air charge, and delivered (spark path)
        self.idle_integral = 0.0       # N m, the idle-speed controller's integral part
        self.request = TorqueRequest()  # the request being applied
        self.state = InterventionState.None_
        self.ack = 0
        self.silent = 0                # cycles since the last request frame
        self.timed_out = None          # RequestCounter of the request that timed out (None: none did)

    def limits(self, w: float) -> tuple:
        """(lowest, highest) brake torque the engine can deliver at speed ``w``, N m."""
        e = self.engine
        floor = -e.friction(w)
        return floor, (floor if w > e.speed_max * RPM else e.full_load(w))

    def demand(self, pedal: float, w: float) -> tuple:
        """(the driver's demand N m, whether the idle-speed controller sets it) at ``pedal`` and speed ``w``; runs
        the idle-speed controller one cycle."""
        e = self.engine
        pedal_demand = e.torque(pedal, w)
        w_idle = e.idle_speed * RPM
        if pedal > 0.0 or w > (e.idle_speed + e.idle_band) * RPM:
            self.idle_integral = 0.0
            return pedal_demand, False
        error = w_idle - w
        self.idle_integral = min(max(self.idle_integral + e.idle_ki * error * self.loop_time, 0.0), e.idle_torque_max)
        idle = min(max(e.idle_kp * error + self.idle_integral, 0.0), e.idle_torque_max)
        return max(pedal_demand, idle), idle > pedal_demand

    def take(self, request: TorqueRequest | None):
        """The TCU's request of this cycle (None: its frame did not come)."""
        if request is None:
            self.silent += 1
            if self.request.kind != TorqueRequestType.None_ and self.silent >= self.engine.request_timeout:
                self.timed_out = self.request.counter
                self.request = TorqueRequest(counter=self.request.counter)
            return
        self.silent = 0
        if request.kind != TorqueRequestType.None_ and request.counter == self.timed_out:
            return   # the request that timed out, coming again late: not taken again
        self.timed_out = None
        self.request, self.ack = request, request.counter

    def update(self, w: float, pedal: float, request: TorqueRequest | None, T_constant: float = 0.0) -> EcmStatus:
        """One cycle at engine speed ``w`` (rad/s) and ``pedal`` (0 .. 1) with the TCU's ``request`` (None: no
        frame this cycle); ``T_constant``: the constant engine's torque (N m)."""
        self.take(request)
        kind = self.request.kind
        timed_out = self.timed_out is not None
        if not self.engine.is_map:
            self.T_air = self.T_e = T_constant
            self.state = InterventionState.TimedOut if timed_out else (
                InterventionState.None_ if kind == TorqueRequestType.None_ else InterventionState.Denied)
            return EcmStatus(T_constant, T_constant, pedal, self.state, self.ack, T_constant, T_constant)
        T_min, T_max = self.limits(w)
        demand, idling = self.demand(pedal, w)
        demand = min(max(demand, T_min), T_max)
        target = min(max(self.request.torque, T_min), T_max)
        if kind == TorqueRequestType.None_:
            state = InterventionState.TimedOut if timed_out else InterventionState.None_
        elif idling:
            state = InterventionState.Denied   # a reduction would stall the engine
        else:
            state = _REDUCTION[kind]
        air, cap = demand, math.inf
        if state == InterventionState.Limit:
            air = cap = min(demand, target)
        elif state == InterventionState.Fast:
            cap = min(demand, target)
        elif state == InterventionState.Slow:
            air = min(demand, target)
        dt = self.loop_time
        self.T_air += (air - self.T_air) * -math.expm1(-dt / self.engine.tau_air)
        goal = min(self.T_air, cap)
        self.T_e += (goal - self.T_e) * -math.expm1(-dt / self.engine.firing_interval(w))
        self.T_e = min(max(self.T_e, T_min), T_max)
        self.state = state
        return EcmStatus(self.T_e, demand, pedal, state, self.ack, T_min, T_max)
