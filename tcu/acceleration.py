"""Transmission output acceleration from measured speed (chapter 5, appendix C).

All estimators take one measured output speed per control cycle (rad/s, e.g.
a toothed wheel's edge period or pulse count over the last cycle) and return an
acceleration estimate in rad/s^2.

Signal flow (Figs. 5.1 and 5.2, Theorem C.1)
--------------------------------------------
``v + w`` is the measured speed (true speed v, noise w) and ``d`` its finite
difference.  Two augmented first-order low-pass filters ``g = a/(s + a)`` give

* ``x2 = g * d``           -- the standard filtered finite difference of the measurement,
* ``x1 = g * Â``           -- the same filter applied to the estimate,
* ``e  = x1 - x2 = g * (Â - d/dt(v + w))``, i.e. ``ė = -a e + a [Â - v̇ - ẇ]`` (C.1).

``e`` is large only when ``Â`` is far from the true acceleration (Remark 5.1).
The base-line estimate ``Ã`` is a filtered finite difference of bandwidth
``baseline_bw`` (or the direct difference, ``baseline_bw = 0``).

* Scheme A (Fig. 5.1): ``Â = Ã + u`` with ``u = -K_p fuzzy(e) - K_D d fuzzy(e)/dt``
  (eqs. 41, 42).  ``fuzzy(e) = (S w_S + M w_M + B w_B) e`` (eq. 40) with the
  memberships of ``|e|/max_e`` (eq. 39, Fig. 5.3).  In the small-error dead
  zone ``u = 0``; outside it the loop closes and, for ``fuzzy(e) = e``, turns
  the ``a`` filtered difference into one of bandwidth ``a (1 + K_p)``.
* Scheme B (Fig. 5.2): ``Â = f(c) * Ã`` with ``f(c) = c/(s + c)`` whose
  bandwidth ``c = S band_S + M band_M + B band_B`` (eq. 44) follows the
  memberships of ``|fuzzy(e)|/max_fuz`` (eq. 43): narrow while the error is
  small, wide when the filter distorts.

Discretisation at the loop time ΔT
-----------------------------------
``d_k = (ω_k - ω_{k-1}) / ΔT``.  Every first-order filter ``b/(s + b)`` is
discretised exactly for an input held over the cycle that ends at sample k
(zero-order hold of the pulse-count average): ``y_k = φ y_{k-1} + (1 - φ) x_k``
with ``φ = exp(-b ΔT)``; Scheme B recomputes ``φ`` from the adapted ``c`` each
cycle.  Because ``x1_k`` needs ``Â_k``, the feedback uses the previous cycle's
``fuzzy(e)`` -- exactly the delayed control of Remark 5.2, whose ``K_D`` term
is a backward difference of ``fuzzy(e)`` over one cycle.

The first call only stores the speed (no difference exists yet) and returns 0.
Start-up: the n-th sample a filter sees enters with gain ``max(1 - φ, 1/n)``,
so each filter is the running mean of its input until that mean's memory
(n cycles) reaches the filter's own (about ``1/(b ΔT)`` cycles), then the
exact discretisation above.  A pulse-count difference is quantised to
``2π/(teeth ΔT²)`` (356 rad/s² for 69 teeth at 16 ms): a filter started from the
first difference alone carries that quantum for several time constants, the
running mean only its n-th part (the least-squares start for a constant input).  Nothing in
the state depends on the gear, so the estimate runs through a shift
unchanged; :meth:`AccelerationEstimator.reset` returns to the initial state.
"""
from __future__ import annotations

import dataclasses
import math

from ..dbc.enums import DEFAULT_SENSOR_KIND
from ..params import ParameterError, ParameterSet, param

__all__ = [
    "EstimatorParams", "AccelerationEstimator", "AccelRecord", "memberships",
    "PRESETS", "ESTIMATOR_NAMES", "make_estimator",
]

SCHEMES = ("direct", "baseline", "A", "B")


def memberships(x: float, p1: float, p2: float, p3: float) -> tuple[float, float, float]:
    """Small/Medium/Big memberships of a normalised magnitude ``x`` >= 0 (Fig. 5.3).

    Read from the figure's breakpoints: Small is 1 up to ``p1`` and falls
    linearly to 0 at ``p2``; Medium rises from 0 at ``p1`` to 1 at ``p2`` and
    falls to 0 at ``p3``; Big rises from 0 at ``p2`` to 1 at ``p3`` and stays 1
    beyond.  The three always sum to 1.
    """
    if x <= p1:
        return 1.0, 0.0, 0.0
    if x <= p2:
        m = (x - p1) / (p2 - p1)
        return 1.0 - m, m, 0.0
    if x <= p3:
        b = (x - p2) / (p3 - p2)
        return 0.0, 1.0 - b, b
    return 0.0, 0.0, 1.0


@dataclasses.dataclass(frozen=True)
class EstimatorParams(ParameterSet):
    """One acceleration estimator calibration (a preset of Examples 5.1-5.3 or a TOML table)."""

    scheme: str = param("A", "", None, "direct | baseline | A | B")
    baseline_bw: float = param(5.0, "rad/s", "nonnegative", "base-line filtered difference bandwidth (0: direct difference)", lo=0, hi=10000.0)
    g_bw: float = param(5.0, "rad/s", "positive", "augmented filter g = a/(s + a), bandwidth a", lo=0.001, hi=10000.0)
    e_p1: float = param(0.2, "-", "positive", "fuzzy(e) membership breakpoint p1 on |e|/max_e", lo=0.001, hi=10)
    e_p2: float = param(0.5, "-", "positive", "fuzzy(e) membership breakpoint p2", lo=0.001, hi=10)
    e_p3: float = param(0.8, "-", "positive", "fuzzy(e) membership breakpoint p3", lo=0.001, hi=10)
    e_max: float = param(2.0, "rad/s^2", "positive", "max_e normalising |e|", lo=0.001, hi=10000.0)
    w_small: float = param(0.0, "-", "nonnegative", "small weighting (eq. 40)", lo=0, hi=10)
    w_medium: float = param(0.5, "-", "nonnegative", "medium weighting", lo=0, hi=10)
    w_big: float = param(1.0, "-", "nonnegative", "big weighting", lo=0, hi=10)
    K_p: float = param(5.0, "-", "nonnegative", "Scheme A proportional gain (eq. 41)", lo=0, hi=10000.0)
    K_D: float = param(0.0, "s", "nonnegative", "Scheme A derivative gain (eq. 42, Remark 5.2)", lo=0, hi=100)
    c_p1: float = param(0.3, "-", "positive", "bandwidth adapter breakpoint p1 on |fuzzy(e)|/max_fuz", lo=0.001, hi=10)
    c_p2: float = param(0.5, "-", "positive", "bandwidth adapter breakpoint p2", lo=0.001, hi=10)
    c_p3: float = param(0.9, "-", "positive", "bandwidth adapter breakpoint p3", lo=0.001, hi=10)
    c_max: float = param(4.0, "rad/s^2", "positive", "max_fuz normalising |fuzzy(e)|", lo=0.001, hi=10000.0)
    band_small: float = param(10.0, "rad/s", "positive", "Scheme B small band (eq. 44)", lo=0.001, hi=10000.0)
    band_medium: float = param(40.0, "rad/s", "positive", "Scheme B medium band", lo=0.001, hi=10000.0)
    band_big: float = param(200.0, "rad/s", "positive", "Scheme B big band", lo=0.001, hi=10000.0)

    TOML_TABLE = "estimator"

    def check(self):
        if self.scheme not in SCHEMES:
            raise ParameterError(f"EstimatorParams.scheme = {self.scheme!r} must be one of {', '.join(SCHEMES)}")
        for prefix in ("e", "c"):
            p1, p2, p3 = (getattr(self, f"{prefix}_p{i}") for i in (1, 2, 3))
            if not p1 < p2 < p3:
                raise ParameterError(f"EstimatorParams.{prefix}_p1 < {prefix}_p2 < {prefix}_p3 must hold "
                                     f"(got {p1}, {p2}, {p3})")



def _preset(**kw):
    return EstimatorParams(**kw)


# Examples 5.1-5.3.  Example 5.2's Scheme A base-line is "a narrow bandwidth
# (below 1 Hz) low pass filter": 5 rad/s (0.8 Hz), as in Examples 5.1 and 5.3.
PRESETS: dict[str, EstimatorParams] = {
    "5.1-baseline-a": _preset(scheme="baseline", baseline_bw=5.0),
    "5.1-baseline-b": _preset(scheme="baseline", baseline_bw=80.0),
    "direct": _preset(scheme="direct", baseline_bw=0.0),
    "5.1-A": _preset(scheme="A", baseline_bw=5.0, g_bw=5.0, e_p1=0.2, e_p2=0.5, e_p3=0.8, e_max=2.0,
                     w_small=0.0, w_medium=0.5, w_big=1.0, K_p=5.0),
    "5.1-B": _preset(scheme="B", baseline_bw=80.0, g_bw=10.0, e_p1=0.2, e_p2=0.5, e_p3=0.8, e_max=2.0,
                     w_small=0.0, w_medium=0.5, w_big=1.0,
                     c_p1=0.3, c_p2=0.5, c_p3=0.9, c_max=4.0, band_small=10.0, band_medium=40.0, band_big=200.0),
    "5.2-A": _preset(scheme="A", baseline_bw=5.0, g_bw=5.0, e_p1=0.3, e_p2=0.5, e_p3=0.9, e_max=20.0,
                     w_small=0.0, w_medium=0.5, w_big=1.0, K_p=2.0),
    "5.2-B": _preset(scheme="B", baseline_bw=0.0, g_bw=5.0, e_p1=0.3, e_p2=0.5, e_p3=0.9, e_max=20.0,
                     w_small=0.0, w_medium=0.5, w_big=1.0,
                     c_p1=0.3, c_p2=0.5, c_p3=0.9, c_max=10.0, band_small=10.0, band_medium=15.0, band_big=50.0),
    "5.3-A": _preset(scheme="A", baseline_bw=5.0, g_bw=5.0, e_p1=0.3, e_p2=0.5, e_p3=0.9, e_max=50.0,
                     w_small=0.1, w_medium=0.5, w_big=1.0, K_p=5.0, K_D=0.08),
    "5.3-B": _preset(scheme="B", baseline_bw=80.0, g_bw=10.0, e_p1=0.2, e_p2=0.5, e_p3=0.8, e_max=100.0,
                     w_small=0.1, w_medium=0.5, w_big=1.0,
                     c_p1=0.3, c_p2=0.5, c_p3=0.9, c_max=10.0, band_small=10.0, band_medium=50.0, band_big=100.0),
}
# Example 5.2's Scheme B with max_e / max_fuz raised above the filtered pulse-count
# noise of a 16-tooth output wheel at 16 ms (|e| from the 5 rad/s g filter peaks
# near 200 rad/s^2 there), following §5.2.2 (c): "fuzzy(e) is defined by
# considering the level of the filtered high frequency noise".  Measured on the
# Example 5.2 data: with the printed thresholds, or max_e up to ~400 rad/s^2, the
# quantisation noise alone drives the adapter to its big band and the RMS error is
# only 2.3-2.5x below the direct difference's; from max_e = 450 the adapter leaves
# its small band rarely (c <= 15 rad/s) and the ratio is 10x.  The adapter is
# bistable in between: the thresholds must sit clear above the noise.
PRESETS["pulse-B"] = PRESETS["5.2-B"].replace(e_max=450.0, c_max=200.0)
# Example 5.3's Scheme B retuned the same way for its 69-tooth wheel: the largest |e| the quantisation
# noise makes in the Example 5.3 run is 48 rad/s^2 (71 with the printed 10 rad/s small band), far beyond the
# printed Small region (|e| < 0.2 x 100 rad/s^2), so the printed adapter switches bands on the noise and
# biases the estimate (low-pass error 48 rad/s^2, docs/estimation.md).  max_e = 300 puts the Small region
# (< 60 rad/s^2) above the noise, max_fuz keeps the printed max_fuz/max_e = 0.1; the adapter then rests in its
# small band, and the printed 10 rad/s lags the shift by 52 ms (more than the 80 rad/s base-line's 17 ms + 2
# cycles): the small band is widened to 30 rad/s, whose noise is still a sixth of the direct difference's.
PRESETS["5.3-B-retuned"] = PRESETS["5.3-B"].replace(e_max=300.0, c_max=30.0, band_small=30.0)
PRESETS["5.2-baseline-a"] = PRESETS["5.1-baseline-a"]
PRESETS["5.2-baseline-b"] = PRESETS["direct"]
PRESETS["5.3-baseline-a"] = PRESETS["5.1-baseline-a"]
PRESETS["5.3-baseline-b"] = PRESETS["5.1-baseline-b"]

# Scheme A for edge-time speeds: Example 5.1's design (the 5 rad/s base-line, g = 5/(s + 5), max_e = 2)
# with K_p = 10.  Edge periods leave ~0.3 rad/s^2 RMS on a direct difference, so |e| is signal, not
# noise, and the printed thresholds suit them; what the 16 ms loop changes is the gain.  Outside the
# dead zone fuzzy(e) = e and the correction loop's pole is phi_g - (1 - phi_g) K_p (phi_g = exp(-a dT)
# = 0.923): 0.54 with the printed K_p = 5, a 39 rad/s loop whose triggers fire two cycles after the
# ideal run's in the under-filled shift (dip 0.13-0.20 below it, measured); 0.15 with K_p = 10, which
# also meets (C.36) better (K_p |fuzzy(e)| must cover the base-line's distortion, tens of rad/s^2 in
# the torque phase) and stays below the loop's stability bound (1 + phi_g)/(1 - phi_g) = 25.
PRESETS["edge-A"] = PRESETS["5.1-A"].replace(K_p=10.0)

_BASELINES = {"baseline-a": "5.1-baseline-a", "baseline-b": "5.1-baseline-b", "direct": "direct"}
#: sensor kind -> TCU estimator name -> preset name (a key of PRESETS).  One table per kind, never
#: per fill case; the closed-loop claims each serves are measured in tests/test_estimation_closed_loop.py.
#: * noisy-speed: Example 5.1's own presets, the thesis's chapter-6 set-up (its printed Scheme B
#:   thresholds sit below the filtered noise, so its adapter stays at its big band).
#: * edge-time: Example 5.1's Scheme B (thresholds above the edge-time noise) and its Scheme A with
#:   the gain for the 16 ms loop (``edge-A``, above).
#: * pulse-count: the presets designed for a toothed wheel counted at 16 ms (Example 5.2's 16-tooth
#:   sensor, the coarsest of the bench's wheels; Scheme B's thresholds raised above the count noise,
#:   ``pulse-B``): the Example 5.1 thresholds (max_e = 2 rad/s^2) sit far below pulse-count noise.
ESTIMATOR_PRESETS = {
    "noisy-speed": {**_BASELINES, "scheme-a": "5.1-A", "scheme-b": "5.1-B"},
    "edge-time": {**_BASELINES, "scheme-a": "edge-A", "scheme-b": "5.1-B"},
    "pulse-count": {**_BASELINES, "scheme-a": "5.2-A", "scheme-b": "pulse-B"},
}
ESTIMATOR_NAMES = tuple(ESTIMATOR_PRESETS[DEFAULT_SENSOR_KIND])


@dataclasses.dataclass(frozen=True)
class AccelRecord:
    """Internal state after one update, for the TCU status frames (units rad/s^2 unless noted)."""

    A_hat: float = 0.0      # estimate Â
    A_tilde: float = 0.0    # base-line estimate Ã
    x1: float = 0.0         # g * Â
    x2: float = 0.0         # g * (finite difference of the measured speed)
    e: float = 0.0          # augmented error x1 - x2
    fuzzy_e: float = 0.0    # fuzzy(e), eq. (40)
    mem_S: float = 1.0      # memberships of |e|/max_e
    mem_M: float = 0.0
    mem_B: float = 0.0
    u: float = 0.0          # Scheme A control
    c: float = 0.0          # rad/s, Scheme B adapted bandwidth of f (0 for the other schemes)


def _phi(bandwidth, dt):
    return math.exp(-bandwidth * dt)


class AccelerationEstimator:
    """Baseline, direct difference, Scheme A or Scheme B, one :meth:`update` per control cycle.

    ``params``: an :class:`EstimatorParams`; ``dt``: loop time ΔT in s.
    """

    def __init__(self, params: EstimatorParams, dt: float):
        if not dt > 0:
            raise ParameterError(f"estimator loop time dt = {dt!r} s must be > 0")
        self.params = params
        self.dt = float(dt)
        p = params
        self._phi_base = _phi(p.baseline_bw, dt) if p.baseline_bw > 0 else 0.0
        self._phi_g = _phi(p.g_bw, dt)
        self.reset()

    def reset(self):
        """Forget all history: the next update starts a new estimate."""
        self._w_prev = None
        self._A_tilde = self._x1 = self._x2 = self._A_f = 0.0
        self._fz_prev = self._fz_prev2 = 0.0
        self._n = 0                # differences seen, for the running-mean start
        self._record = AccelRecord(c=self.params.band_small if self.params.scheme == "B" else 0.0)

    @property
    def record(self) -> AccelRecord:
        """The internal state after the last update (read-only)."""
        return self._record

    @property
    def value(self) -> float:
        """The last estimate Â, rad/s^2."""
        return self._record.A_hat

    def _fuzzy(self, e):
        p = self.params
        S, M, B = memberships(abs(e) / p.e_max, p.e_p1, p.e_p2, p.e_p3)
        return (S * p.w_small + M * p.w_medium + B * p.w_big) * e, S, M, B

    def update(self, speed: float) -> float:
        """Take this cycle's measured speed (rad/s), return the acceleration estimate (rad/s^2)."""
        speed = float(speed)
        if self._w_prev is None:
            self._w_prev = speed
            return 0.0
        p, dt = self.params, self.dt
        d = (speed - self._w_prev) / dt
        self._w_prev = speed
        self._n += 1
        inv_n = 1.0 / self._n

        def lp(y, x, phi):
            # exact ZOH first-order step; the running mean while it remembers less than the filter
            return y + max(1.0 - phi, inv_n) * (x - y)

        self._A_tilde = lp(self._A_tilde, d, self._phi_base)
        if p.scheme in ("direct", "baseline"):
            self._record = AccelRecord(A_hat=self._A_tilde, A_tilde=self._A_tilde)
            return self._A_tilde
        self._x2 = lp(self._x2, d, self._phi_g)
        u = c = 0.0
        if p.scheme == "A":
            u = -p.K_p * self._fz_prev - p.K_D * (self._fz_prev - self._fz_prev2) / dt
            A_hat = self._A_tilde + u
        else:
            S, M, B = memberships(abs(self._fz_prev) / p.c_max, p.c_p1, p.c_p2, p.c_p3)
            c = S * p.band_small + M * p.band_medium + B * p.band_big
            self._A_f = lp(self._A_f, self._A_tilde, _phi(c, dt))
            A_hat = self._A_f
        self._x1 = lp(self._x1, A_hat, self._phi_g)
        e = self._x1 - self._x2
        fz, S, M, B = self._fuzzy(e)
        self._fz_prev2, self._fz_prev = self._fz_prev, fz
        self._record = AccelRecord(A_hat=A_hat, A_tilde=self._A_tilde, x1=self._x1, x2=self._x2, e=e,
                                   fuzzy_e=fz, mem_S=S, mem_M=M, mem_B=B, u=u, c=c)
        return A_hat


def make_estimator(name: str, dt: float, params: EstimatorParams | None = None,
                   kind: str = DEFAULT_SENSOR_KIND) -> AccelerationEstimator:
    """The estimator behind a TCU ``--estimator`` name (its preset for sensor kind ``kind``) or a preset name.

    ``params`` overrides the preset (e.g. from a TOML calibration).
    """
    preset = ESTIMATOR_PRESETS[kind].get(name, name)
    if params is None:
        if preset not in PRESETS:
            known = ", ".join(ESTIMATOR_NAMES + tuple(sorted(PRESETS)))
            raise ParameterError(f"unknown acceleration estimator {name!r} (known: {known})")
        params = PRESETS[preset]
    return AccelerationEstimator(params, dt)
