"""The plant's speed sensors, in the three sensor kinds of the contract (docs/contract.md, "Sensor kinds").

Three pick-ups watch the transmission input shaft (w_1), the transmission
output shaft (w_2) and the driven wheel (w_wf).  What they put on the bus
depends on :attr:`SensorParams.kind`:

* ``edge-time`` (the default; what production TCUs use): a toothed wheel whose
  edges are counted by a free-running 16-bit counter and time-stamped by an
  input-capture timer (resolution ``timer_resolution``, 1 us by default).  Each
  cycle's frame carries the counter and the capture time of the most recent
  edge.  The edge times are found between the kernel's samples (every 4 ms,
  angle and speed at both ends) by inverting the cubic Hermite interpolant of
  the shaft angle (:func:`hermite_time`), which is exact to well under the 1 us
  timer resolution (``tests/test_sensors.py`` measures it against 0.25 ms samples);
* ``pulse-count``: the counter alone (:class:`ToothedWheel.read`);
* ``noisy-speed`` (thesis Example 5.1): the shaft speeds at the cycle instant
  with seeded additive white noise of variance ``noise_input``,
  ``noise_output``, ``noise_wheel`` ((rad/s)^2; 0.22 on w_2 as in Example 5.1,
  the same on the other two shafts: one sensor quality on every shaft), or of
  a ``noise`` preset (:data:`NOISE_PRESETS`: Example 5.1's "covariance 0.22"
  read as (rad/s)^2 or as rpm^2) on the shafts of ``noise_shafts`` (``all``,
  or ``output``: w_2 only, as Example 5.1 adds it; the other two read exactly).

:data:`SENSOR_PRESETS` holds the sensor part of each profile (docs/thesis-profile.md):
the values a run of that profile gives the keys its ``[sensors]`` table leaves unset.

A toothed wheel counts the edges between its start angle and the current angle
(the plant integrates each shaft's angle, ``PlantState.shaft_angles``), so the
sub-tooth phase carries over from cycle to cycle by construction and no pulse
is lost or invented over any run length.  Optional imperfections, both seeded:

* tooth-pitch error: each tooth's edge sits ``delta_i * pitch`` off its ideal
  place (``delta_i`` normal with std ``pitch_error``, fixed per tooth, clipped
  to +-0.45 so teeth keep their order): a once-per-revolution pattern in the
  counts and edge times;
* edge jitter: edge times scatter with std ``jitter`` (s).  Pulse counts: an
  edge close to the latch instant moves into the neighbouring cycle (the
  latched angle is off by ``omega * jitter * N(0, 1)``), counts never run
  backwards while the shaft turns forward.  Edge times: each edge's capture
  time is its true time + ``jitter * N(0, 1)``; an edge captured after the
  latch instant is counted in the next cycle (the plant cannot see the future,
  so an edge just after the latch whose jitter is negative is counted late too).
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..dbc.enums import CAPTURE_BITS, CAPTURE_LSB, DEFAULT_SENSOR_KIND, PICKUPS, SENSOR_KINDS
from ..params import ParameterError, ParameterSet, param

__all__ = ["ToothedWheel", "EdgeCapture", "SensorParams", "PulseCountSensors", "EdgeTimeSensors",
           "NoisySpeedSensors", "make_sensors", "hermite_time", "COUNTER_BITS", "NOISE_PRESETS", "NOISE_SHAFTS",
           "SENSOR_PRESETS"]

COUNTER_BITS = 16
_TWO_PI = 2.0 * math.pi
#: Example 5.1's "white noise with covariance 0.22 added to the transmission output angular velocity",
#: in both readings: preset -> variance, (rad/s)^2.  0.22 rpm^2 = 0.22 (2 pi/60)^2 (rad/s)^2.
NOISE_PRESETS = {"0.22 (rad/s)^2": 0.22, "0.22 rpm^2": 0.22 * (_TWO_PI / 60.0) ** 2}
#: noise_shafts -> which of (w_1, w_2, w_wf) carry the noise
NOISE_SHAFTS = {"all": (True, True, True), "output": (False, True, False)}
#: profile -> the sensor keys it sets (those a run's [sensors] table does not give):
#: thesis, Example 5.1's noise on w_2 only
SENSOR_PRESETS = {"shipped": {}, "thesis": {"noise_shafts": "output"}}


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
        self.rng = np.random.default_rng(seed)
        delta = np.clip(self.rng.normal(0.0, pitch_error, self.teeth), -0.45, 0.45) if pitch_error else np.zeros(self.teeth)
        # edges of one revolution, measured from the start angle; the start lies mid-tooth
        self._edges = (np.arange(self.teeth) + 0.5 + delta) * (_TWO_PI / self.teeth)
        self._last = 0

    def pulses(self, theta):
        """Edges passed between the start angle and ``theta`` (rad, scalar or array): the unwrapped pulse count."""
        phi = np.asarray(theta, dtype=float) - self.theta0
        revs = np.floor(phi / _TWO_PI)
        # the array's own searchsorted: np.searchsorted's dispatch costs as much as the search, 3 calls a cycle
        count = revs.astype(np.int64) * self.teeth + self._edges.searchsorted(phi - revs * _TWO_PI, side="right")
        return int(count) if count.ndim == 0 else count

    def edge_angle(self, n: int) -> float:
        """Shaft angle (rad) of the n-th edge: ``pulses(edge_angle(n)) == n``."""
        revs, i = divmod(int(n) - 1, self.teeth)
        return self.theta0 + revs * _TWO_PI + float(self._edges[i])

    def read(self, theta: float, omega: float = 0.0) -> int:
        """Latch the counter at shaft angle ``theta`` (rad) and speed ``omega`` (rad/s): the 16-bit bus value."""
        if self.jitter:
            count = self.pulses(theta + omega * self.jitter * self.rng.standard_normal())
            count = max(count, self._last) if omega >= 0 else min(count, self._last)
        else:
            count = self.pulses(theta)
        self._last = count
        return count % (1 << COUNTER_BITS)


def hermite_time(phi, t0, t1, theta0, theta1, omega0, omega1):
    """Time in [t0, t1] (s) at which the cubic Hermite interpolant of the angle reaches ``phi`` (rad).

    The interpolant matches the angles ``theta0``, ``theta1`` and their rates
    ``omega0``, ``omega1`` (rad/s) at both ends; ``phi`` lies in (theta0, theta1].
    Newton's method from the chord, kept inside the bracket by bisection.
    """
    h = t1 - t0
    a, b = h * omega0, h * omega1
    lo, hi = 0.0, 1.0
    s = (phi - theta0) / (theta1 - theta0)
    for _ in range(30):
        s2, s3 = s * s, s * s * s
        f = (theta0 * (2 * s3 - 3 * s2 + 1) + a * (s3 - 2 * s2 + s) + theta1 * (3 * s2 - 2 * s3)
             + b * (s3 - s2) - phi)
        if f > 0.0:
            hi = s
        else:
            lo = s
        df = theta0 * (6 * s2 - 6 * s) + a * (3 * s2 - 4 * s + 1) + theta1 * (6 * s - 6 * s2) + b * (3 * s2 - 2 * s)
        new = s - f / df if df > 0.0 else 0.5 * (lo + hi)
        if not lo <= new <= hi:
            new = 0.5 * (lo + hi)
        if abs(new - s) < 1e-13:
            s = new
            break
        s = new
    return t0 + s * h


class EdgeCapture:
    """A toothed-wheel pick-up with an input-capture timer: the counter and the time of the most recent edge.

    :meth:`latch` takes the samples of one cycle (times, angles, speeds; the
    first row is the previous latch instant, the last this one) and returns the
    16-bit counter and the capture register (a 20-bit count of microseconds, the
    timer's value at the edge floored to ``resolution``).  Only the newest edges
    are timed: those the register can show.
    """

    def __init__(self, wheel: ToothedWheel, resolution: float, t: float, theta: float, omega: float,
                 edge_search=hermite_time):
        self.wheel = wheel
        self.resolution = resolution
        self.edge_search = edge_search   # hermite_time, or the same function compiled (the plant node's)
        self.count = wheel.pulses(theta)
        self._times = {}   # edge index -> capture time (s) of the newest edges timed
        # before the start: the last edge extrapolated back at the start speed (turning backwards, the one above)
        back = ((theta - wheel.edge_angle(self.count)) / omega if omega > 0 else
                (theta - wheel.edge_angle(self.count + 1)) / omega if omega < 0 else 0.0)
        self.capture = self._captured(self.count, t - back)

    def _captured(self, n, t_true):
        """Capture time (s) of edge ``n`` at true time ``t_true``, its jitter drawn once per edge."""
        if n not in self._times:
            jitter = self._jitter()
            self._times = {k: v for k, v in self._times.items() if k >= n - 2}
            self._times[n] = t_true + jitter
        return self._times[n]

    def _jitter(self):
        """One edge's capture-time jitter (s), seeded."""
        return self.wheel.jitter * self.wheel.rng.standard_normal() if self.wheel.jitter else 0.0

    def _edge_time(self, n, t, theta, omega, counts):
        """True time (s) of edge ``n``, which the samples passed: Hermite inversion in its sample interval."""
        j = int(counts.searchsorted(n, side="left"))
        if j == 0:   # passed before this cycle: timed then
            return None
        return self.edge_search(self.wheel.edge_angle(n), t[j - 1], t[j], theta[j - 1], theta[j], omega[j - 1],
                                omega[j])

    def _edge_time_backwards(self, n, t, theta, omega, counts):
        """True time (s) at which the shaft turning backwards passed edge ``n`` (its count fell below ``n``): the
        forward inversion on the mirrored angles."""
        crossed = np.flatnonzero((counts[1:] < n) & (counts[:-1] >= n))
        if not crossed.size:
            return None
        j = int(crossed[-1]) + 1
        return self.edge_search(-self.wheel.edge_angle(n), t[j - 1], t[j], -theta[j - 1], -theta[j], -omega[j - 1],
                                -omega[j])

    def latch(self, t, theta, omega):
        """(16-bit counter, capture register in 1-us LSBs mod 2^20) at the last sample ``t[-1]``."""
        counts = self.wheel.pulses(theta)
        n = int(counts[-1])
        t_latch = t[-1]
        while n > self.count:
            if n in self._times:
                captured = self._times[n]
            else:
                t_true = self._edge_time(n, t, theta, omega, counts)
                if t_true is None:
                    break
                captured = self._captured(n, t_true)
            if captured <= t_latch:
                self.capture = captured
                self.count = n
                break
            n -= 1
        if n < self.count:   # turning backwards (reverse): the counter follows, the newest edge passed is timed
            self._times = {}
            t_true = self._edge_time_backwards(n + 1, t, theta, omega, counts)
            if t_true is not None:
                self.capture = min(t_true + self._jitter(), t_latch)
            self.count = n
        ticks = math.floor(self.capture / self.resolution + 1e-9) * self.resolution / CAPTURE_LSB
        return self.count % (1 << COUNTER_BITS), int(round(ticks)) % (1 << CAPTURE_BITS)


@dataclasses.dataclass(frozen=True)
class SensorParams(ParameterSet):
    """Speed sensors of the plant (teeth: Examples 5.2 / 5.3 use 16 and 69 on the output shaft)."""

    TOML_TABLE = "sensors"

    kind: str = param(DEFAULT_SENSOR_KIND, check=None,
                      doc=f"sensor kind on the bus: {', '.join(SENSOR_KINDS)} (docs/contract.md)")
    teeth_input: int = param(69, "1/rev", "count", "teeth of the transmission input shaft (w_1) wheel", lo=1, hi=10000)
    teeth_output: int = param(69, "1/rev", "count", "teeth of the transmission output shaft (w_2) wheel", lo=1, hi=10000)
    teeth_wheel: int = param(69, "1/rev", "count", "teeth of the driven wheel (w_wf) tone ring", lo=1, hi=10000)
    pitch_error: float = param(0.0, "pitch", "nonnegative", "std of each tooth's edge position, fraction of a pitch", lo=0, hi=0.5)
    jitter: float = param(0.0, "s", "nonnegative", "std of the edge timing jitter", lo=0, hi=0.001)
    timer_resolution: float = param(1e-6, "s", "positive", "edge-time: resolution of the input-capture timer "
                                    "(a whole multiple of the bus's 1 us LSB)", lo=1e-6, hi=1e-3)
    noise_input: float = param(0.22, "(rad/s)^2", "nonnegative", "noisy-speed: variance of the white noise on w_1",
                               lo=0, hi=100)
    noise_output: float = param(0.22, "(rad/s)^2", "nonnegative",
                                "noisy-speed: variance of the white noise on w_2 (Example 5.1: 0.22)", lo=0, hi=100)
    noise_wheel: float = param(0.22, "(rad/s)^2", "nonnegative", "noisy-speed: variance of the white noise on w_wf",
                               lo=0, hi=100)
    noise: str = param("", check=None, doc=f"noisy-speed: a preset of the noise variance on every noisy shaft, "
                                           f"{' or '.join(repr(n) for n in NOISE_PRESETS)} (Example 5.1's two "
                                           f"readings; '': noise_input, noise_output, noise_wheel as given)")
    noise_shafts: str = param("all", check=None, doc="noisy-speed: the shafts with noise, all (one sensor quality on "
                                                     "every shaft) or output (w_2 only, as Example 5.1)")
    seed: int = param(0, "", "index", "seed of pitch errors, jitter and speed noise", lo=0, hi=4294967295)

    def check(self):
        if self.kind not in SENSOR_KINDS:
            raise ParameterError(f"SensorParams.kind = {self.kind!r}: choose from {', '.join(SENSOR_KINDS)}")
        if self.noise and self.noise not in NOISE_PRESETS:
            raise ParameterError(f"SensorParams.noise = {self.noise!r}: choose from "
                                 f"{', '.join(repr(n) for n in NOISE_PRESETS)} (or give the variances)")
        if self.noise_shafts not in NOISE_SHAFTS:
            raise ParameterError(f"SensorParams.noise_shafts = {self.noise_shafts!r}: choose from "
                                 f"{', '.join(NOISE_SHAFTS)}")
        # a variance changed from its default is a variance given
        variances = [f.name for f in dataclasses.fields(self)
                     if f.name in ("noise_input", "noise_output", "noise_wheel") and getattr(self, f.name) != f.default]
        if self.noise and variances:
            raise ParameterError(f"SensorParams sets both noise = {self.noise!r} and {', '.join(variances)}: give "
                                 f"the preset or the variances")
        quiet = [name for name, on in zip(("noise_input", "noise_output", "noise_wheel"),
                                          NOISE_SHAFTS[self.noise_shafts]) if not on and name in variances]
        if quiet:
            raise ParameterError(f"SensorParams.noise_shafts = {self.noise_shafts!r} leaves the shaft of "
                                 f"{', '.join(quiet)} without noise, yet {' and '.join(quiet)} is set: give one of them")
        lsbs = self.timer_resolution / CAPTURE_LSB
        if abs(lsbs - round(lsbs)) > 1e-9 * lsbs or round(lsbs) < 1:
            raise ParameterError(f"SensorParams.timer_resolution = {self.timer_resolution!r} s must be a whole "
                                 f"multiple of the bus's capture-time LSB ({CAPTURE_LSB:g} s)")

    @property
    def teeth(self):
        """Teeth of the (input shaft, output shaft, driven wheel) wheels."""
        return self.teeth_input, self.teeth_output, self.teeth_wheel

    @property
    def noise_variances(self):
        """Variances ((rad/s)^2) of the noise on (w_1, w_2, w_wf): the preset's or the given ones, on noise_shafts."""
        given = (self.noise_input, self.noise_output, self.noise_wheel)
        if self.noise:
            given = (NOISE_PRESETS[self.noise],) * 3
        return tuple(v if on else 0.0 for v, on in zip(given, NOISE_SHAFTS[self.noise_shafts]))


def _wheels(params, angles):
    return [ToothedWheel(n, float(theta0), params.pitch_error, params.jitter, seed=(int(params.seed), i))
            for i, (n, theta0) in enumerate(zip(params.teeth, angles))]


class PulseCountSensors:
    """Sensor kind ``pulse-count``: the three 16-bit pulse counters."""

    def __init__(self, params: SensorParams, t0, angles, speeds):
        self.wheels = _wheels(params, angles)

    def read(self, t, angles, speeds) -> dict:
        """Bus signals at the last sample of the cycle's ``t`` (s), ``angles`` (rad) and ``speeds`` (rad/s) rows."""
        return {f"Pulses{name}": w.read(float(a), float(s))
                for name, w, a, s in zip(PICKUPS, self.wheels, angles[-1], speeds[-1])}


class EdgeTimeSensors:
    """Sensor kind ``edge-time``: per pick-up the pulse counter and the capture time of its latest edge."""

    def __init__(self, params: SensorParams, t0, angles, speeds, edge_search=hermite_time):
        self.pickups = [EdgeCapture(w, params.timer_resolution, t0, float(a), float(s), edge_search)
                        for w, a, s in zip(_wheels(params, angles), angles, speeds)]

    def read(self, t, angles, speeds) -> dict:
        """Bus signals latched at ``t[-1]`` from the cycle's sample rows (first row: the previous latch)."""
        out = {}
        for i, (name, pickup) in enumerate(zip(PICKUPS, self.pickups)):
            out[f"Pulses{name}"], out[f"EdgeTime{name}"] = pickup.latch(t, angles[:, i], speeds[:, i])
        return out


class NoisySpeedSensors:
    """Sensor kind ``noisy-speed``: the shaft speeds at the cycle instant plus seeded white noise (Example 5.1)."""

    def __init__(self, params: SensorParams, t0, angles, speeds):
        self.std = np.sqrt(params.noise_variances)
        self.rng = np.random.default_rng((int(params.seed), 3))

    def read(self, t, angles, speeds) -> dict:
        noisy = np.asarray(speeds[-1], dtype=float) + self.std * self.rng.standard_normal(3)
        return {f"Speed{name}": float(w) for name, w in zip(PICKUPS, noisy)}


_KINDS = {"edge-time": EdgeTimeSensors, "pulse-count": PulseCountSensors, "noisy-speed": NoisySpeedSensors}


def make_sensors(params: SensorParams, t0: float, angles, speeds, edge_search=hermite_time):
    """The sensors of ``params.kind``, started at time ``t0`` (s) with the shaft ``angles`` (rad) and ``speeds``.

    ``edge_search``: the edge-time sensors' :func:`hermite_time`, or the same function compiled
    (``model.hermite_time_compiled``: the same operations, bit for bit, 50 times faster).
    """
    kind = _KINDS[params.kind]
    extra = {"edge_search": edge_search} if kind is EdgeTimeSensors else {}
    return kind(params, t0, np.asarray(angles, dtype=float), np.asarray(speeds, dtype=float), **extra)
