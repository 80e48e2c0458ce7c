"""Shaft speeds and angles from the speed-sensor signals on the bus, for each sensor kind (thesis §5.3).

One class per sensor kind, each turning one pick-up's signals of successive
cycles into a speed (rad/s) and a shaft angle at the cycle instant (rad,
relative to the first reading); :class:`ShaftSpeeds` runs the three pick-ups of
one kind from a cycle's signals.  Counter, capture-timer and cycle wrap-around
are removed with the contract's :func:`counter_delta`, so a wrap is invisible,
and missed frames widen the interval.

* ``pulse-count`` (:class:`PulseSpeed`): the count over a cycle is the mean
  speed over that cycle, ``w = 2 pi dN / (teeth dt)``; the angle is the count
  (exact to one tooth pitch).
* ``edge-time`` (:class:`EdgeSpeed`): speed by period over the edges since the
  last edge seen, ``w = 2 pi dN / (teeth (tau_k - tau_prev))`` (the mean speed
  between the two edges, quantised only by the capture timer); the angle at the
  cycle instant is extrapolated from the last edge, ``2 pi N/teeth + w (t_k -
  tau_k)``, at most one pitch.  A cycle without a new edge (low speed) keeps the
  window open until the next edge, and bounds the speed by one pitch over the
  time since the last edge, ``min(w, 2 pi/(teeth (t_k - tau_k)))``: the fastest
  speed that would not have produced an edge yet, so the estimate falls towards
  zero as 1/t when the shaft stops.  Turning backwards (reverse) the counter counts
  down and the edges are timed as well: the same period, negative.
* ``noisy-speed`` (:class:`SampledSpeed`): the speed is the signal itself; the
  angle integrates it with the trapezoidal rule.
"""
from __future__ import annotations

import math

from ..dbc.counters import counter_delta
from ..dbc.enums import CAPTURE_BITS, CAPTURE_LSB, PICKUPS, SENSOR_SIGNALS

__all__ = ["PulseSpeed", "EdgeSpeed", "SampledSpeed", "ShaftSpeeds"]

_TWO_PI = 2.0 * math.pi
_CAPTURE_WRAP = (1 << CAPTURE_BITS) * CAPTURE_LSB   # s


class _Cycles:
    """The unwrapped plant cycle of successive readings, and the cycles between the last two."""

    __slots__ = ("k", "raw", "step")

    def __init__(self):
        self.k = None
        self.raw = None
        self.step = 0

    def update(self, cycle):
        self.step = 0 if self.k is None else counter_delta(cycle, self.raw)
        self.k = int(cycle) if self.k is None else self.k + self.step
        self.raw = int(cycle)


class _ToothWheel:
    """What every pick-up of a toothed wheel keeps: ``teeth`` per revolution, the plant cycle time ``dt`` (s),
    the last 16-bit counter, the cycles, the speed (rad/s) and the unwrapped pulse count ``pulses``."""

    __slots__ = ("teeth", "dt", "count", "cycles", "speed", "pulses")

    def __init__(self, teeth: int, dt: float, pulses):
        if teeth < 1 or not dt > 0:
            raise ValueError(f"teeth = {teeth!r} must be >= 1 and dt = {dt!r} s > 0")
        self.teeth = teeth
        self.dt = dt
        self.count = None
        self.cycles = _Cycles()
        self.speed = None
        self.pulses = pulses


class PulseSpeed(_ToothWheel):
    """Mean speed (rad/s) of one shaft between successive counter readings (sensor kind ``pulse-count``).

    ``teeth``: teeth per revolution of its wheel; ``dt``: plant cycle time, s.
    """

    __slots__ = ()

    def __init__(self, teeth: int, dt: float):
        super().__init__(teeth, dt, None)   # pulses: the first reading's raw count, then unwrapped from it

    def update(self, counter: int, cycle: int) -> float | None:
        """Speed over the cycles since the last reading (``None`` before two readings).

        ``counter``: 16-bit pulse counter; ``cycle``: plant cycle counter (raw or
        unwrapped) of the frame that carried it.
        """
        self.cycles.update(cycle)
        if self.count is None:
            self.pulses = int(counter)
        else:
            pulses = counter_delta(counter, self.count)
            self.pulses += pulses
            if self.cycles.step > 0:
                self.speed = _TWO_PI * pulses / (self.teeth * self.cycles.step * self.dt)
        self.count = int(counter)
        return self.speed

    @property
    def angle(self) -> float:
        """Shaft angle (rad) from the unwrapped pulse count (exact to one tooth pitch)."""
        return _TWO_PI * self.pulses / self.teeth


class EdgeSpeed(_ToothWheel):
    """Speed by period over tooth edges and the angle at the cycle instant (sensor kind ``edge-time``).

    ``teeth``: teeth per revolution; ``dt``: plant cycle time, s.  The capture
    timer reads ``k dt`` at the latch instant of cycle k (docs/contract.md), so
    a capture value c (us) is the edge time ``k dt - ((k dt - c) mod 2^20 us)``: unambiguous while
    the edge is less than one wrap (1.05 s) old, which it is whenever the counter moved since
    the previous frame received.
    """

    __slots__ = ("edge_t", "t")

    def __init__(self, teeth: int, dt: float):
        super().__init__(teeth, dt, 0)   # pulses: edges since the first reading
        self.edge_t = None     # s, time of the last edge
        self.t = None          # s, the latch instant of the last reading

    def update(self, counter: int, capture: int, cycle: int) -> float | None:
        """Speed after the reading (``None`` before the second edge seen).

        ``counter``: 16-bit pulse counter; ``capture``: its capture register (us, 20 bit);
        ``cycle``: plant cycle counter (raw or unwrapped) of the frame that carried them.
        """
        self.cycles.update(cycle)
        self.t = self.cycles.k * self.dt
        # the edge lies before the latch instant, less than one timer wrap
        edge_t = self.t - (self.t - capture * CAPTURE_LSB) % _CAPTURE_WRAP
        if self.count is None:
            self.edge_t = edge_t
        else:
            edges = counter_delta(counter, self.count)
            self.pulses += edges
            if edges > 0:
                if edge_t > self.edge_t:
                    self.speed = _TWO_PI * edges / (self.teeth * (edge_t - self.edge_t))
                self.edge_t = edge_t
            elif edges < 0:   # turning backwards (reverse): the period back to the last edge, negative
                if edge_t > self.edge_t:
                    self.speed = _TWO_PI * edges / (self.teeth * (edge_t - self.edge_t))
                self.edge_t = edge_t
            elif self.speed is not None and self.t > self.edge_t:
                bound = _TWO_PI / (self.teeth * (self.t - self.edge_t))
                self.speed = max(min(self.speed, bound), -bound)
        self.count = int(counter)
        return self.speed

    @property
    def angle(self) -> float:
        """Shaft angle (rad) at the last latch instant: the last edge's, extrapolated at most one pitch."""
        pitch = _TWO_PI / self.teeth
        ahead = 0.0 if self.speed is None else min(max(self.speed, 0.0) * (self.t - self.edge_t), pitch)
        return pitch * self.pulses + ahead


class SampledSpeed:
    """A measured speed sampled at the cycle instant (sensor kind ``noisy-speed``); the angle integrates it."""

    __slots__ = ("dt", "cycles", "speed", "angle")

    def __init__(self, dt: float):
        if not dt > 0:
            raise ValueError(f"dt = {dt!r} s must be > 0")
        self.dt = dt
        self.cycles = _Cycles()
        self.speed = None
        self.angle = 0.0

    def update(self, speed: float, cycle: int) -> float:
        """The speed (rad/s) of this reading; the angle advances by the trapezoid since the last one."""
        self.cycles.update(cycle)
        if self.speed is not None:
            self.angle += 0.5 * (speed + self.speed) * self.cycles.step * self.dt
        self.speed = float(speed)
        return self.speed


class ShaftSpeeds:
    """The three pick-ups (w_1, w_2, w_wf) of one sensor kind, updated from one cycle's signals.

    ``kind``: the sensor kind; ``teeth``: teeth of the three wheels (unused by
    ``noisy-speed``); ``dt``: plant cycle time, s.
    """

    def __init__(self, kind: str, teeth, dt: float):
        if kind not in SENSOR_SIGNALS:
            raise ValueError(f"unknown sensor kind {kind!r}")
        self.kind = kind
        if kind == "noisy-speed":
            self.sensors = tuple(SampledSpeed(dt) for _ in PICKUPS)
        else:
            cls = EdgeSpeed if kind == "edge-time" else PulseSpeed
            self.sensors = tuple(cls(n, dt) for n in teeth)
        self.signals = tuple(tuple(prefix + p for prefix in SENSOR_SIGNALS[kind]) for p in PICKUPS)
        self._cycle = None   # the raw cycle of the last update

    def update(self, signals: dict, cycle: int, fresh=None):
        """Speeds (rad/s, None where not known yet) after the cycle's ``signals`` (name -> value).

        ``fresh``: the names of the signals that came this cycle (None: all).  A pick-up whose
        signals did not (its frame lost) is not updated: it keeps its speed, and its angle runs
        on at that speed (:attr:`angles`; a held angle would read as a standstill).
        """
        self._cycle = cycle
        for s, names in zip(self.sensors, self.signals):
            if fresh is None or all(n in fresh for n in names):
                s.update(*(signals[n] for n in names), cycle)
        return [s.speed for s in self.sensors]

    @property
    def angles(self):
        """Shaft angles (rad) at the last cycle instant (a pick-up not read then: run on at its speed)."""
        return [s.angle if s.cycles.raw is None else
                s.angle + (s.speed or 0.0) * s.dt * counter_delta(self._cycle, s.cycles.raw) for s in self.sensors]

    @property
    def ready(self) -> bool:
        """True once the output shaft has a speed (a speed of 0 before would start an estimator with a step)."""
        return self.sensors[1].speed is not None
