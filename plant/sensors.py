"""Toothed-wheel speed sensors: the pulse counts a real TCU sees (thesis §5.3, Fig. 5.7).

A magnetic pick-up produces one pulse per tooth edge passing it.  The plant
integrates each shaft's angle (``PlantState.shaft_angles``); a sensor counts
the edges that lie between its start angle and the current angle, so the
sub-tooth phase carries over from cycle to cycle by construction and no pulse
is lost or invented over any run length.  The bus sees a free-running 16-bit
counter of those pulses.

Optional imperfections, both seeded:

* tooth-pitch error: each tooth's edge sits ``delta_i * pitch`` off its ideal
  place (``delta_i`` normal with std ``pitch_error``, fixed per tooth, clipped
  to +-0.45 so teeth keep their order): a once-per-revolution pattern in the
  counts;
* edge jitter: the edge times scatter with std ``jitter`` (s), which moves an
  edge close to the latch instant into the neighbouring cycle (the latched
  angle is off by ``omega * jitter * N(0, 1)``); counts never run backwards
  while the shaft turns forward.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..params import ParameterError, ParameterSet, param

__all__ = ["ToothedWheel", "SensorParams", "ShaftSensors", "COUNTER_BITS"]

COUNTER_BITS = 16
_TWO_PI = 2.0 * math.pi


class ToothedWheel:
    """One pick-up over a wheel with ``teeth`` teeth per revolution."""

    def __init__(self, teeth: int, theta0: float = 0.0, pitch_error: float = 0.0, jitter: float = 0.0,
                 seed=None):
        if int(teeth) != teeth or teeth < 1:
            raise ParameterError(f"teeth = {teeth!r} must be a whole number >= 1")
        if not (pitch_error >= 0 and jitter >= 0):
            raise ParameterError(f"pitch_error = {pitch_error!r} and jitter = {jitter!r} s must be >= 0")
        self.teeth = int(teeth)
        self.theta0 = float(theta0)
        self.jitter = float(jitter)
        self._rng = np.random.default_rng(seed)
        delta = np.clip(self._rng.normal(0.0, pitch_error, self.teeth), -0.45, 0.45) if pitch_error else np.zeros(self.teeth)
        # edges of one revolution, measured from the start angle; the start lies mid-tooth
        self._edges = (np.arange(self.teeth) + 0.5 + delta) * (_TWO_PI / self.teeth)
        self._last = 0

    def pulses(self, theta: float) -> int:
        """Edges passed between the start angle and ``theta`` (rad): the unwrapped pulse count."""
        phi = theta - self.theta0
        revs = math.floor(phi / _TWO_PI)
        return revs * self.teeth + int(np.searchsorted(self._edges, phi - revs * _TWO_PI, side="right"))

    def read(self, theta: float, omega: float = 0.0) -> int:
        """Latch the counter at shaft angle ``theta`` (rad) and speed ``omega`` (rad/s): the 16-bit bus value."""
        if self.jitter:
            count = self.pulses(theta + omega * self.jitter * self._rng.standard_normal())
            count = max(count, self._last) if omega >= 0 else min(count, self._last)
        else:
            count = self.pulses(theta)
        self._last = count
        return count % (1 << COUNTER_BITS)


@dataclasses.dataclass(frozen=True)
class SensorParams(ParameterSet):
    """Speed sensors of the plant (teeth: Examples 5.2 / 5.3 use 16 and 69 on the output shaft)."""

    TOML_TABLE = "sensors"

    teeth_input: int = param(69, "1/rev", "count", "teeth of the transmission input shaft (w_1) wheel", lo=1, hi=10000)
    teeth_output: int = param(69, "1/rev", "count", "teeth of the transmission output shaft (w_2) wheel", lo=1, hi=10000)
    teeth_wheel: int = param(69, "1/rev", "count", "teeth of the driven wheel (w_wf) tone ring", lo=1, hi=10000)
    pitch_error: float = param(0.0, "pitch", "nonnegative", "std of each tooth's edge position, fraction of a pitch", lo=0, hi=0.5)
    jitter: float = param(0.0, "s", "nonnegative", "std of the edge timing jitter", lo=0, hi=0.001)
    seed: int = param(0, "", "index", "seed of pitch errors and jitter", lo=0, hi=4294967295)



class ShaftSensors:
    """The three pick-ups of the plant: input shaft, transmission output, driven wheel."""

    def __init__(self, params: SensorParams, angles):
        teeth = (params.teeth_input, params.teeth_output, params.teeth_wheel)
        self.wheels = tuple(
            ToothedWheel(n, theta0, params.pitch_error, params.jitter, seed=(int(params.seed), i))
            for i, (n, theta0) in enumerate(zip(teeth, angles)))

    def read(self, angles, speeds):
        """16-bit counters (input, output, wheel) at shaft ``angles`` (rad) and ``speeds`` (rad/s)."""
        return tuple(w.read(float(a), float(s)) for w, a, s in zip(self.wheels, angles, speeds))
