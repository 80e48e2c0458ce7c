"""The thesis's closed-loop claims (chapters 4 and 6) over CAN per sensor kind, and ``shiftbench reproduce``.

One place defines every claim (:data:`CLAIMS`): the thesis's statement, the
bench's criterion, the sensor kind, its cases and the runs each case needs.  The
tests (``tests/test_estimation_closed_loop.py``, ``test_strategies.py``,
``test_nn.py``) are thin wrappers over :meth:`Claim.evaluate`, one test per claim
and case; :func:`reproduce` evaluates them all, writes the CAN logs, the figures
and ``report.md``; the table of thesis results in docs/results.md is :func:`summary_table`
of the same outcomes (a test compares them).

Every run is a lockstep ``simulate`` over python-can's virtual bus, the TCU seeing
the plant through the DBC's frames of the run's sensor kind, with the kind's own
calibration and estimator presets (:meth:`~shiftbench.tcu.calibration.Calibration.for_kind`,
:data:`~shiftbench.tcu.acceleration.ESTIMATOR_PRESETS`); the metrics are the plant
truth's (docs/metrics.md).  A :class:`Matrix` runs each distinct run once and
keeps its result, so the claims sharing a run (the true-acceleration runs) share
its numbers.  Runs last :data:`DURATION` (the slowest shift of the matrix locks
1.32 s after the 0.5 s request and the metrics need t_lock + 0.4 s); the NN run and
the runs of Fig. 4.9 with it last :data:`~.nn_shifts.NN_DURATION`, long enough for the
supervisor's abort at 3.0 s to show; the thesis profile's runs last
:data:`THESIS_DURATION` (its shifts may last until the supervisor forces the lock).

The matrix (docs/thesis-profile.md): every claim is evaluated under each
:class:`Reading` -- the profile (``shipped``, ``thesis``) and, for a sensor kind with
noise, each reading of Example 5.1's noise (:data:`NOISE_READINGS`) -- and a claim on
noisy speed at every seed of :data:`SEEDS`: it *holds* when it holds at
:data:`HOLDS_AT` of them.  The readings and seeds are the claim's (its kind's), so a
claim defined once is evaluated in every column.
"""
from __future__ import annotations

import dataclasses
import json
import os
import tempfile
import time
from typing import Callable

import numpy as np

from ...dbc.enums import DEFAULT_SENSOR_KIND, SENSOR_KINDS
from ...plant.sensors import NOISE_PRESETS
from ...tcu.calibration import DEFAULT_PROFILE, PROFILES
from ...tcu.signals import ShiftPhase
from .nn_shifts import NN_DURATION, NN_TEST_FILLS

__all__ = ["Run", "Reading", "Result", "Matrix", "Claim", "Outcome", "CLAIMS", "claim", "FILL_ERRORS", "DURATION",
           "NN_DURATION", "THESIS_DURATION", "NOISE_READINGS", "SEEDS", "HOLDS_AT", "readings_of", "seeds_of",
           "summary_table", "in_words", "eq_30_error", "nn_stiffness", "reproduce", "update_doc", "DOC_BEGIN",
           "DOC_END"]

FILL_ERRORS = (-0.1, 0.0, 0.1)
DURATION = 2.3        # s
#: s, the thesis profile's runs: its shifts may last until the supervisor forces the lock (3.0 s), and a forced
#: lock after a flare of 1,400 rpm takes longer than the NN's (measured: 3.2 s), then t_lock + 0.4 s
THESIS_DURATION = 4.0
DIP, OVER, SHIFT = "torque_phase_dip_ratio", "overshoot_ratio", "shift_time_s"
#: Example 5.1's "covariance 0.22", read as (rad/s)^2 (the shipped default's variance) and as rpm^2
NOISE_READINGS = tuple(NOISE_PRESETS)
#: the sensor seeds of a claim on noisy speed, and at how many of them it must hold
SEEDS = (0, 1, 2, 3, 4)
HOLDS_AT = 4


@dataclasses.dataclass(frozen=True)
class Reading:
    """One column of the matrix: the TCU's profile and, on a sensor kind with noise, its reading of the noise."""

    profile: str = DEFAULT_PROFILE
    noise: str = ""             # a NOISE_PRESETS name, or "" (a kind without noise)

    @property
    def label(self) -> str:
        return self.profile + (f", {self.noise}" if self.noise else "")


def readings_of(kind: str) -> tuple:
    """The readings a claim on sensor kind ``kind`` is evaluated under: each profile x each noise reading."""
    noises = NOISE_READINGS if kind == "noisy-speed" else ("",)
    return tuple(Reading(p, n) for p in PROFILES for n in noises)


def seeds_of(kind: str) -> tuple:
    """The sensor seeds of a claim on ``kind``: every seed of :data:`SEEDS` where the sensors are random."""
    return SEEDS if kind == "noisy-speed" else (0,)


@dataclasses.dataclass(frozen=True)
class Run:
    """One closed-loop 1-2 upshift of the matrix."""

    kind: str = DEFAULT_SENSOR_KIND
    strategy: str = "hybrid"
    quality: str = "accel"
    estimator: str = "true"
    fill: float = 0.0           # s, fill-time error
    duration: float = DURATION
    profile: str = DEFAULT_PROFILE
    noise: str = ""             # the plant's [sensors] noise preset ("": the kind's default)
    seed: int = 0               # the plant's sensor seed

    def kwargs(self) -> dict:
        """Scenario keywords (and ``sensors`` for a kind other than the default, ``profile``, ``noise``, ``seed``
        where given), as the figure specs take them (:func:`~..logs.figures.run_slug`)."""
        kw = {"strategy": self.strategy, "quality": self.quality, "estimator": self.estimator,
              "fill_time_error": self.fill, "duration": self.duration}
        extra = {"sensors": self.kind if self.kind != DEFAULT_SENSOR_KIND else None,
                 "profile": self.profile if self.profile != DEFAULT_PROFILE else None,
                 "noise": self.noise, "seed": self.seed}
        return {**kw, **{k: v for k, v in extra.items() if v}}

    def under(self, reading: Reading, seed: int = 0) -> "Run":
        """This run under ``reading`` at sensor ``seed`` (the thesis profile's at least :data:`THESIS_DURATION`)."""
        duration = max(self.duration, THESIS_DURATION) if reading.profile != DEFAULT_PROFILE else self.duration
        return dataclasses.replace(self, profile=reading.profile, noise=reading.noise, seed=seed, duration=duration)

    @property
    def slug(self) -> str:
        from ..logs.figures import run_slug
        return run_slug(self.kwargs())


def _nn(kind=DEFAULT_SENSOR_KIND):
    return Run(kind, quality="torque", estimator="nn", duration=NN_DURATION)


@dataclasses.dataclass
class Result:
    metrics: dict               # shift_metrics of the run's truth
    aborted: bool               # the TCU's supervisor aborted the shift (ShiftPhase FAULT)
    log: str | None             # the CAN log, when written


class Matrix:
    """Closed-loop runs, each simulated once on first use (``matrix[run]``).

    ``log_dir``: where the NN's test shifts and weights go (a temporary directory when
    None), and with ``write_logs`` every run's CAN log (``<slug>.blf``).
    """

    def __init__(self, log_dir=None, write_logs=False):
        self._tmp = tempfile.TemporaryDirectory(prefix="shiftbench-claims-") if log_dir is None else None
        self.log_dir = os.fspath(log_dir) if log_dir is not None else self._tmp.name
        self.write_logs = write_logs
        self.results: dict[Run, Result] = {}
        self._nn = {}

    def __getitem__(self, run: Run) -> Result:
        if run not in self.results:
            from ..logs.figures import run_setup
            from ..running.simulation import simulate
            kw = run.kwargs()
            if run.estimator == "nn":
                kw["nn_weights"] = self.nn_weights(run.kind)
            log = os.path.join(self.log_dir, run.slug + ".blf") if self.write_logs else None
            # without a log (the figures' source) a run may end once its shift is measured: the same metrics and
            # abort (measured on every run of the matrix), a quarter less time
            r = simulate(run_setup(kw), log=log, stop_after_shift=log is None)
            self.results[run] = Result(r.metrics, bool(np.any(r.phase == ShiftPhase.FAULT)), log)
        return self.results[run]

    def test_shift(self, kind: str, fill: float = 0.0, tip_in: bool = True) -> str:
        """The CAN log of the NN's test shift (:data:`~.nn_shifts.NN_TEST_SHIFT`; without its tip-in: a steady
        first gear) under sensor kind ``kind``."""
        from .nn_shifts import nn_test_shift, nn_test_shift_name
        key = ("log", kind, fill, tip_in)
        if key not in self._nn:
            path = os.path.join(self.log_dir, nn_test_shift_name(kind, fill, tip_in) + ".blf")
            nn_test_shift(path, kind, fill_time_error=fill, **({} if tip_in else {"tip_in": 0.0}))
            self._nn[key] = path
        return self._nn[key]

    def networks(self, kind: str, tip_in: bool = True):
        """NN1-NN6 trained on the test shifts (:data:`~.nn_shifts.NN_TEST_FILLS`) as ``nn-train`` does."""
        from .nn_shifts import train_nn_on_test_shifts
        key = ("nets", kind, tip_in)
        if key not in self._nn:
            logs = [self.test_shift(kind, fe, tip_in) for fe in NN_TEST_FILLS]
            self._nn[key] = train_nn_on_test_shifts(logs, kind)
        return self._nn[key]

    def nn_weights(self, kind: str) -> str:
        """The weights file of :meth:`networks` (tip-in test shifts)."""
        from ...tcu.nn import save_weights
        key = ("weights", kind)
        if key not in self._nn:
            path = os.path.join(self.log_dir, f"nn-weights-{kind}.npz")
            save_weights(path, self.networks(kind))
            self._nn[key] = path
        return self._nn[key]


@dataclasses.dataclass(frozen=True)
class Outcome:
    claim: str                  # Claim.key
    case: str                   # the case's label
    met: bool                   # at one seed: met; over seeds: met at HOLDS_AT of them or more
    measured: str               # the numbers, in words
    numbers: dict               # the same, as numbers (over seeds: {"seeds_met": [...], "by_seed": {seed: ...}})
    profile: str = DEFAULT_PROFILE
    noise: str = ""
    seeds_met: int | None = None   # over seeds: at how many the claim holds
    seeds: int = 1

    @property
    def reading(self) -> Reading:
        return Reading(self.profile, self.noise)


@dataclasses.dataclass(frozen=True)
class Case:
    """One case of a claim: the runs it compares (role -> Run) and what else its check takes."""

    label: str
    runs: tuple                 # ((role, Run), ...)
    params: tuple = ()          # ((name, value), ...) for the check


@dataclasses.dataclass(frozen=True)
class Claim:
    """One thesis claim under one sensor kind: ``check({role: Result}, **params)`` -> (met, measured text, numbers)."""

    key: str                    # e.g. "6.1/noisy-speed"
    figures: str                # the thesis figure it is about
    statement: str              # the thesis's words
    criterion: str              # what the bench checks
    kind: str
    cases: tuple                # (Case, ...)
    check: Callable
    figure_runs: tuple = ()     # ((legend label, Run), ...) of the figure drawn next to it

    def case(self, label: str) -> Case:
        return next(c for c in self.cases if c.label == label)

    @property
    def readings(self) -> tuple:
        """The columns of the matrix this claim is evaluated in (:func:`readings_of` its kind)."""
        return readings_of(self.kind)

    @property
    def seeds(self) -> tuple:
        return seeds_of(self.kind)

    def evaluate(self, matrix: Matrix, label: str, reading: Reading | None = None) -> Outcome:
        """The outcome of case ``label`` under ``reading`` (default: the first, shipped), over the claim's seeds."""
        reading = reading or self.readings[0]
        case = self.case(label)
        per_seed = {seed: self.check({role: matrix[run.under(reading, seed)] for role, run in case.runs},
                                     **dict(case.params)) for seed in self.seeds}
        common = dict(profile=reading.profile, noise=reading.noise)
        if len(per_seed) == 1:
            (met, text, numbers), = per_seed.values()
            return Outcome(self.key, label, bool(met), text, numbers, **common)
        met = [seed for seed, (ok, _, _) in per_seed.items() if ok]
        text = (f"holds at {len(met)} of {len(per_seed)} seeds ({', '.join(map(str, met)) or 'none'}); "
                f"seed {self.seeds[0]}: {per_seed[self.seeds[0]][1]}")
        numbers = {"seeds_met": met, "by_seed": {seed: n for seed, (_, _, n) in per_seed.items()}}
        return Outcome(self.key, label, len(met) >= HOLDS_AT, text, numbers, seeds_met=len(met),
                       seeds=len(per_seed), **common)

    def outcomes(self, matrix: Matrix, readings=None) -> list:
        """Every case under every reading (``readings``: those of the claim's, default all)."""
        return [self.evaluate(matrix, c.label, r) for c in self.cases for r in readings or self.readings]

    @property
    def labels(self):
        return [c.label for c in self.cases]

    def runs(self, readings=None):
        """Every run of the claim's cases under every reading and seed, and of its figures at seed 0, each once."""
        readings = readings or self.readings
        cases = [r.under(reading, seed) for c in self.cases for _, r in c.runs for reading in readings
                 for seed in self.seeds]
        return list(dict.fromkeys(cases + [r for reading in readings for _, r in self.figure_runs_under(reading)]))

    def figure_runs_under(self, reading: Reading):
        """((legend label, Run), ...) of the claim's figure under ``reading`` (seed 0)."""
        return tuple((label, r.under(reading)) for label, r in self.figure_runs)


def _fill(fe):
    return f"fill {fe:+.1f} s"


def _incomplete(res):
    """(False, text, {}) for the first run of ``res`` (role -> Result) without a complete shift, else None."""
    for role, r in res.items():
        if not r.metrics["complete"]:
            name = " ".join(f"{x:+.1f} s" if isinstance(x, float) else str(x) for x in (role if isinstance(role, tuple) else (role,)))
            return False, f"{name}: no complete shift ({r.metrics['reason']})", {}
    return None


# --- Fig. 6.1: the schemes keep the ideal shift -------------------------------------------------------

def _near_ideal(res):
    bad = _incomplete(res)
    if bad:
        return bad
    m, ideal = res["estimate"].metrics, res["true A_o"].metrics
    d_dip, d_over = m[DIP] - ideal[DIP], m[OVER] - ideal[OVER]
    numbers = {"dip": m[DIP], "dip_true": ideal[DIP], "overshoot": m[OVER], "overshoot_true": ideal[OVER]}
    text = (f"dip {m[DIP]:.3f} (true A_o {ideal[DIP]:.3f}, {d_dip:+.3f}), overshoot {m[OVER]:.3f} "
            f"(true A_o {ideal[OVER]:.3f}, {d_over:+.3f})")
    return abs(d_dip) <= 0.1 and abs(d_over) <= 0.1, text, numbers


def _fig_6_1(kind):
    return Claim(
        f"6.1/{kind}", "6.1",
        "It is shown that the performance of the Hybrid controller using estimated transmission output "
        "acceleration are very close to that using the true transmission output acceleration signals.",
        "the acceleration-based hybrid with Estimation Scheme A and with Scheme B: dip and overshoot ratios "
        "within 0.1 of the true-acceleration run of the same fill case",
        kind, tuple(Case(f"{est}, {_fill(fe)}", (("estimate", Run(kind, estimator=est, fill=fe)),
                                                 ("true A_o", Run(kind, fill=fe))))
                    for est in ("scheme-a", "scheme-b") for fe in FILL_ERRORS), _near_ideal,
        (("true acceleration A_o (ideal case)", Run(kind)), ("Estimation Scheme A", Run(kind, estimator="scheme-a")),
         ("Estimation Scheme B", Run(kind, estimator="scheme-b"))))


# --- Figs. 6.2, 6.3: the base-lines degrade it --------------------------------------------------------

def _degrades(res):
    bad = _incomplete(res)
    if bad:
        return bad
    numbers = {}
    for fe in FILL_ERRORS:
        m, ideal = res["base-line", fe].metrics, res["true A_o", fe].metrics
        numbers[fe] = {"dip_lower": ideal[DIP] - m[DIP], "overshoot_higher": m[OVER] - ideal[OVER],
                       "shift_longer_s": m[SHIFT] - ideal[SHIFT]}
    met = any(v >= 0.15 for d in numbers.values() for v in d.values())

    def row(what):
        return " / ".join(f"{numbers[fe][what]:+.3f}" for fe in FILL_ERRORS)
    text = (f"fill {' / '.join(f'{fe:+.1f}' for fe in FILL_ERRORS)} s against the true-acceleration run: dip lower "
            f"by {row('dip_lower')}, overshoot higher by {row('overshoot_higher')}, shift longer by "
            f"{row('shift_longer_s')} s")
    return met, text, numbers


def _fig_6_2_6_3(kind, number, estimator, name):
    runs = tuple(((role, fe), Run(kind, estimator=est, fill=fe)) for fe in FILL_ERRORS
                 for role, est in (("base-line", estimator), ("true A_o", "true")))
    return Claim(
        f"{number}/{kind}", number,
        "To further understand the merits of using these two estimation schemes, shift controls are performed "
        "using the base-line estimation in Example 5.1. As shown in Figure 6.2 and Figure 6.3, the performance "
        "degrade significantly when these base-line signals are used.",
        f"the hybrid on {name} (Example 5.1's): in at least one fill case the dip >= 0.15 lower, or the overshoot "
        ">= 0.15 higher, or the shift >= 0.15 s longer than the true-acceleration run",
        kind, (Case("any fill case", runs),), _degrades,
        (("true acceleration A_o (ideal case)", Run(kind)), (name, Run(kind, estimator=estimator))))


# --- Figs. 6.4-6.8: the strategies compared (the realistic closed loop: Scheme A on edge times) --------

def _similar_at_ideal_fill(res):
    bad = _incomplete(res)
    if bad:
        return bad
    dips, overs = [r.metrics[DIP] for r in res.values()], [r.metrics[OVER] for r in res.values()]
    spread = {"dip_spread": max(dips) - min(dips), "overshoot_spread": max(overs) - min(overs)}
    text = (f"{' / '.join(res)}: dip {' / '.join(f'{v:.3f}' for v in dips)} (spread "
            f"{spread['dip_spread']:.3f}), overshoot {' / '.join(f'{v:.3f}' for v in overs)} (spread "
            f"{spread['overshoot_spread']:.3f})")
    return spread["dip_spread"] <= 0.15 and spread["overshoot_spread"] <= 0.15, text, {
        **spread, "dips": dips, "overshoots": overs}


def _scheme_degrades(res):
    bad = _incomplete(res)
    if bad:
        return bad
    dips = {fe: r.metrics[DIP] for fe, r in res.items()}
    text = (f"dip at fill {' / '.join(f'{fe:+.1f}' for fe in dips)} s: "
            f"{' / '.join(f'{d:.3f}' for d in dips.values())}")
    return any(dips[fe] < 0.5 for fe in (-0.1, 0.1)), text, {"dips": dips}


def _hybrid_consistent(res):
    bad = _incomplete(res)
    if bad:
        return bad
    m, own = res["fill case"].metrics, res["no fill-time error"].metrics
    d_over, d_shift = m[OVER] - own[OVER], m[SHIFT] - own[SHIFT]
    aborted = [role for role, r in res.items() if r.aborted]
    text = ((f"the supervisor forced the lock ({' and '.join(dict.fromkeys(aborted))}): " if aborted else "")
            + f"dip {m[DIP]:.3f}, overshoot {m[OVER]:.3f} ({d_over:+.3f} against the ideal fill's), shift "
            f"{m[SHIFT]:.3f} s ({d_shift:+.3f} s)")
    return not aborted and m[DIP] >= 0.8 and abs(d_over) <= 0.15 and abs(d_shift) <= 0.15, text, {
        "dip": m[DIP], "overshoot": m[OVER], "shift_time_s": m[SHIFT], "overshoot_vs_ideal_fill": d_over,
        "shift_vs_ideal_fill_s": d_shift, "aborted": aborted}


_SCHEMES_QUOTE = ("Under these conditions, the system performance is obviously degraded when Control Scheme I or "
                  "Control Scheme II is used (Figures 6.5, 6.6). As shown in Figure 6.5 and 6.6, the vehicle "
                  "accelerations drop to a level of less than 50% of that after the shift during the torque phase.")
_STRATEGY_NAMES = {"scheme1": "Control Scheme I", "scheme2": "Control Scheme II", "hybrid": "Hybrid approach"}


def _fills_of(kind, strategy, estimator):
    from ..logs.figures import fill_case_label
    return tuple((fill_case_label(fe), Run(kind, strategy, estimator=estimator, fill=fe)) for fe in FILL_ERRORS)


def _figs_6_4_6_8(kind, estimator="scheme-a"):
    at_ideal = tuple((_STRATEGY_NAMES[s], Run(kind, s, estimator=estimator)) for s in ("scheme1", "scheme2", "hybrid"))
    claims = [Claim(
        f"6.4/{kind}", "6.4",
        "Without fill time uncertainties (ideal case), the vehicle accelerations resulted from the different "
        "algorithms are illustrated in Figure 6.4. It is shown that the torque phase drop and the speed phase "
        "overshoot (indication of shift quality) are similar for all control laws.",
        "no fill-time error, Scheme A as the quality source: the dip ratios of Scheme I, Scheme II and the hybrid "
        "within 0.15 of each other, and their overshoot ratios", kind,
        (Case("no fill-time error", at_ideal),), _similar_at_ideal_fill, at_ideal)]
    for number, strategy in (("6.5", "scheme1"), ("6.6", "scheme2")):
        fills = _fills_of(kind, strategy, estimator)
        claims.append(Claim(
            f"{number}/{kind}", number, _SCHEMES_QUOTE,
            f"{_STRATEGY_NAMES[strategy]} (Scheme A as the quality source of its road load): dip ratio below 0.5 "
            "in at least one fill case of +-0.1 s", kind,
            (Case("fill -0.1 s or +0.1 s", tuple((r.fill, r) for _, r in fills)),), _scheme_degrades, fills))
    for number, est, name in (("6.7", "scheme-a", "Estimation Scheme A"), ("6.8", "scheme-b", "Estimation Scheme B")):
        claims.append(Claim(
            f"{number}/{kind}", number,
            "However, the Hybrid Rule-Based Sliding Control still produces consistent and acceptable shift quality "
            "(Figure 6.7, 6.8).",
            f"the hybrid with {name}: dip ratio >= 0.8, overshoot ratio and shift time within 0.15 (s) of its own "
            "run without fill-time error, neither shift aborted by the supervisor", kind,
            tuple(Case(_fill(fe), (("fill case", Run(kind, estimator=est, fill=fe)),
                                   ("no fill-time error", Run(kind, estimator=est)))) for fe in FILL_ERRORS),
            _hybrid_consistent, _fills_of(kind, "hybrid", est)))
    return claims


# --- Fig. 4.9: the NN's torque in the torque-based hybrid -----------------------------------------------

def _nn_keeps_the_sensor_shift(res):
    nn, sensor = res["NN"], res["torque sensor"]
    bad = _incomplete({"torque sensor": sensor})
    if bad:
        return bad
    m = nn.metrics
    numbers = {"aborted": nn.aborted, "complete": m["complete"], "dip_sensor": sensor.metrics[DIP], "dip": m.get(DIP)}
    if not m["complete"]:
        return False, f"no complete shift ({m['reason']}); torque sensor dip {sensor.metrics[DIP]:.3f}", numbers
    how = "the supervisor forced the lock (shift timeout)" if nn.aborted else "locked by the hybrid itself"
    text = (f"{how}: shift {m[SHIFT]:.3f} s, dip {m[DIP]:.3f} (torque sensor {sensor.metrics[DIP]:.3f}, "
            f"{m[DIP] - sensor.metrics[DIP]:+.3f})")
    return not nn.aborted and abs(m[DIP] - sensor.metrics[DIP]) <= 0.15, text, numbers


def _fig_4_9(kind):
    # as long as the NN's run, so that the figure's three traces end together (measured: the same metrics as at 2.3 s)
    sensor = Run(kind, quality="torque", estimator="sensor", duration=NN_DURATION)
    return Claim(
        f"4.9/{kind}", "4.9",
        "A shift conducted by the Hybrid approach controller combined with the Artificial Neural Network "
        "estimator after training is simulated. ... It is shown that the performance is close to the ideal case "
        "with perfect knowledge of the torque signals.",
        "the torque-based hybrid on the NN's T_s (trained as nn-train does on two test shifts with a first-gear "
        "tip-in, tools/thesis/nn_shifts.NN_TEST_SHIFT) completes the shift by itself (no supervisor abort) with the "
        "dip within 0.15 of the torque-sensor run", kind,
        (Case("trained on the tip-in test shifts", (("NN", _nn(kind)), ("torque sensor", sensor))),),
        _nn_keeps_the_sensor_shift,
        (("ideal (true torque)", Run(kind, quality="torque", duration=NN_DURATION)),
         ("output-shaft torque sensor", sensor), ("neural-network estimator", _nn(kind))))


CLAIMS = (
    _fig_6_1("noisy-speed"), _fig_6_1("edge-time"),
    _fig_6_2_6_3("noisy-speed", "6.2", "baseline-a", "the base-line estimate of Scheme A (5 rad/s)"),
    _fig_6_2_6_3("noisy-speed", "6.3", "baseline-b", "the base-line estimate of Scheme B (80 rad/s)"),
    *_figs_6_4_6_8("edge-time"),
    _fig_4_9("edge-time"),
)


def claim(key: str) -> Claim:
    """The claim of :data:`CLAIMS` named ``key`` (e.g. ``"6.1/edge-time"``)."""
    return select([key])[0]


def select(keys=None):
    """The claims named by ``keys`` (a claim key, or a figure number for all its kinds); all when None."""
    if not keys:
        return list(CLAIMS)
    unknown = [k for k in keys if not any(k in (c.key, c.figures) for c in CLAIMS)]
    if unknown:
        from ...errors import UsageError
        raise UsageError(f"unknown claim(s) {', '.join(unknown)}: choose from {', '.join(c.key for c in CLAIMS)} "
                         f"or a figure number")
    return [c for c in CLAIMS if c.key in keys or c.figures in keys]


# --- measurements that are reported, not claims ---------------------------------------------------------

def eq_30_error(decoded, cal):
    """Eq. (30) with f_n2 = the calibration's K_s2 exactly, on a test-shift log's measured speeds.

    T̂_s(k) = T_s(0) + K_s2 ΔT Σ (R_d ω_2 - ω_wf), started from the true T_s: what the
    sensor kind's twist resolves, without the network.  Returns (error N m per cycle,
    true T_s N m per cycle) against the log's truth.
    """
    from ...dbc import contract
    from .estimation import record_cycles, shift_record_from_log
    rec = shift_record_from_log(decoded, cal.teeth)
    cycles = record_cycles(decoded, cal.teeth)
    ts = decoded.messages["TruthShaftTorques"]
    per_cycle = max(1, round(decoded.loop_time / contract().truth_sample_time))
    T_true = np.interp(cycles * per_cycle, ts["SampleIndex"].astype(int), ts["T_s"])
    twist = np.cumsum(cal.R_d * rec.w_2 - rec.w_wf) * rec.dt
    return T_true[0] + cal.K_s2 * (twist - twist[0]) - T_true, T_true


def nn_stiffness(nets, rec) -> float:
    """NN2's output-shaft stiffness (N m/rad), the mean over the first-gear samples of test shift ``rec``."""
    from ...tcu.nn import _signals
    k_shift = max(1, int(round(rec.t_shift / rec.dt)))
    sig = {k: v[:k_shift] for k, v in _signals(rec, nets.config).items()}
    return float(np.mean(nets.forward("NN2", sig)))


def measurements(matrix: Matrix, kinds=SENSOR_KINDS, examples=True, progress=None) -> dict:
    """Eq. (30)'s T_s error per sensor kind, NN2 from steady and tip-in test shifts, Examples 5.1-5.3."""
    from ...tcu.calibration import Calibration
    from .estimation import EXAMPLES, evaluate_example, example_data, shift_record_from_log
    from ..logs.reading import read_log
    out = {"eq_30": {}, "nn_stiffness": {}, "examples": {}}
    for kind in kinds:
        cal = Calibration.for_kind(kind)
        err, T_s = eq_30_error(read_log(matrix.test_shift(kind), progress=False), cal)
        out["eq_30"][kind] = {"rms": float(np.sqrt(np.mean(err**2))), "max": float(np.max(np.abs(err))),
                              "T_s_swing": float(np.ptp(T_s))}
        _tick(progress)
    cal = Calibration.for_kind(DEFAULT_SENSOR_KIND)
    for tip_in in (False, True):
        rec = shift_record_from_log(read_log(matrix.test_shift(DEFAULT_SENSOR_KIND, tip_in=tip_in), progress=False),
                                    cal.teeth)
        out["nn_stiffness"]["tip-in" if tip_in else "steady first gear"] = nn_stiffness(
            matrix.networks(DEFAULT_SENSOR_KIND, tip_in), rec)
        _tick(progress)
    out["nn_stiffness"]["plant K_s2"] = cal.K_s2
    if examples:
        for ex in EXAMPLES:
            data = example_data(ex, log=os.path.join(matrix.log_dir, f"example-{ex}.blf"))
            out["examples"][ex] = {scheme: evaluate_example(ex, scheme, data=data) for scheme in ("A", "B")}
            _tick(progress)
    return out


def _tick(progress):
    if progress is not None:
        progress(1)


# --- the report --------------------------------------------------------------------------------------

DOC_BEGIN = "<!-- reproduce: summary (written by shiftbench reproduce --doc; tests check it) -->"
DOC_END = "<!-- reproduce: end -->"


def _verdict(o) -> str:
    met = "yes" if o.met else "**no**"
    return met if o.seeds_met is None else f"{met} ({o.seeds_met}/{o.seeds})"


def in_words(outcomes) -> str:
    """Under which readings one claim case holds, in words (``outcomes``: the case's, one per reading)."""
    held = [o.reading for o in outcomes if o.met]
    every = [o.reading for o in outcomes]
    if len(held) == len(every):
        return "holds under every profile and reading"
    if not held:
        return "holds under no profile and reading"
    profiles, noises = {r.profile for r in every}, {r.noise for r in every}
    for profile in profiles:
        if held == [r for r in every if r.profile == profile]:
            return f"holds only under the {profile} profile" + (" (either noise reading)" if len(noises) > 1 else "")
    for noise in noises:
        if held == [r for r in every if r.noise == noise]:
            return f"holds only with the noise read as {noise} (either profile)"
    return "holds only under " + " and ".join(r.label for r in held)


def summary_table(outcomes) -> str:
    """Markdown: the verdicts (one row per claim and case: per profile, per noise reading on noisy speed, and in
    words), then the measured numbers (one row per claim, case and reading)."""
    by_key = {c.key: c for c in CLAIMS}
    cases = {}
    for o in outcomes:
        cases.setdefault((o.claim, o.case), []).append(o)
    profiles = list(dict.fromkeys(o.profile for o in outcomes))
    lines = ["| thesis figure | sensor kind | case | " + " | ".join(profiles) + " | in words |",
             "|---|---|---|" + "---|" * (len(profiles) + 1)]
    for (key, label), os_ in cases.items():
        c = by_key[key]
        cells = [" · ".join((f"{o.noise}: " if o.noise else "") + _verdict(o) for o in os_ if o.profile == p)
                 for p in profiles]
        lines.append(f"| {c.figures} | {c.kind} | {label} | " + " | ".join(cells) + f" | {in_words(os_)} |")
    lines += ["", "| thesis figure | sensor kind | case | profile | noise | measured | met |",
              "|---|---|---|---|---|---|---|"]
    for o in outcomes:
        c = by_key[o.claim]
        lines.append(f"| {c.figures} | {c.kind} | {o.case} | {o.profile} | {o.noise or '-'} | {o.measured} | "
                     f"{_verdict(o)} |")
    return "\n".join(lines)


def _presets_table(kinds=SENSOR_KINDS) -> str:
    from ...tcu.acceleration import ESTIMATOR_NAMES, ESTIMATOR_PRESETS
    from ...tcu.calibration import Calibration
    lines = ["| sensor kind | " + " | ".join(ESTIMATOR_NAMES) + " | quality_tau | trigger_2 |",
             "|---|" + "---|" * (len(ESTIMATOR_NAMES) + 2)]
    for kind in kinds:
        cal = Calibration.for_kind(kind)
        lines.append(f"| {kind} | " + " | ".join(f"`{ESTIMATOR_PRESETS[kind][n]}`" for n in ESTIMATOR_NAMES)
                     + f" | {cal.quality_tau:g} s | {cal.trigger_2:g} |")
    return "\n".join(lines)


def _example_lines(examples) -> list:
    lines = []
    for ex, schemes in examples.items():
        for scheme, r in schemes.items():
            cells = []
            for role, v in r.items():
                if isinstance(v, dict) and "preset" in v:
                    nums = ", ".join(f"{k} {x:.3g}" for k, x in v.items() if isinstance(x, (int, float))
                                     and not isinstance(x, bool))
                    cells.append(f"{role} (`{v['preset']}`): {nums}")
            lines.append(f"| {ex} | {scheme} | " + "<br>".join(cells) + " |")
    return lines


def write_report(path, claims, outcomes, measured, figures, wall_s, runs):
    """``report.md``: the summary, the presets and calibrations, each claim with its figures, the measurements."""
    from ... import __version__
    pngs = {e["number"]: e for e in figures if e.get("png")}
    lines = ["# The thesis's closed-loop claims, reproduced over CAN", "",
             f"shiftbench {__version__}: {runs} closed-loop runs in lockstep over python-can's virtual bus, each "
             f"with the TCU reading the plant through the DBC frames of its sensor kind, the kind's own "
             f"calibration and estimator presets; metrics from the plant's truth (docs/metrics.md). "
             f"Wall time {wall_s:.0f} s. Every CAN log is in this directory (`shiftbench analyze LOG`).", "",
             f"Each claim under each profile (shipped: the calibrated controllers; thesis: as printed, "
             f"docs/thesis-profile.md) and, on noisy speed, each reading of Example 5.1's noise "
             f"({' and '.join(NOISE_READINGS)}); a claim on noisy speed is run at the sensor seeds "
             f"{', '.join(map(str, SEEDS))} and holds when it holds at {HOLDS_AT} of them or more.", "",
             "## Summary", "", summary_table(outcomes), "",
             "## Estimator presets and calibration per sensor kind", "",
             "Presets: `tcu/acceleration.py` `ESTIMATOR_PRESETS`; calibrations: `tcu/calibration.toml` (edge-time) "
             "and `tcu/calibration-<kind>.toml` (docs/parameters.md, \"One calibration per sensor kind\"); the "
             "thesis profile's values over them (docs/thesis-profile.md).", "",
             _presets_table(), "", "## The claims", ""]
    by_claim = {}
    for o in outcomes:
        by_claim.setdefault(o.claim, []).append(o)
    for c in claims:
        lines += [f"### Fig. {c.figures}, {c.kind} sensors", "", f"> {c.statement}", "",
                  f"Checked: {c.criterion}.", "", "| case | profile | noise | measured | met |",
                  "|---|---|---|---|---|"]
        lines += [f"| {o.case} | {o.profile} | {o.noise or '-'} | {o.measured} | {_verdict(o)} |"
                  for o in by_claim.get(c.key, [])]
        for reading in dict.fromkeys(o.reading for o in by_claim.get(c.key, [])):
            fig = pngs.get(_figure_number(c, reading))
            if fig:
                lines += ["", f"![Figure {c.figures} ({c.kind}, {reading.label})]({fig['png']})", "",
                          f"Logs ({reading.label}): "
                          + ", ".join(f"{legend}: `{log}`" for legend, log in zip(fig["legends"], fig["logs"]))]
        lines.append("")
    if measured:
        lines += ["## Measurements", "", "### Eq. (30) with the plant's stiffness, per sensor kind", "",
                  "T_s integrated from the measured twist rate of the NN's test shift with f_n2 = K_s2 exactly, "
                  "started from the true T_s: what each kind's speeds resolve, without the network.", "",
                  "| sensor kind | T_s error RMS (N m) | max (N m) | T_s swing (N m) |", "|---|---|---|---|"]
        lines += [f"| {k} | {v['rms']:.0f} | {v['max']:.0f} | {v['T_s_swing']:.0f} |" for k, v in measured["eq_30"].items()]
        s = measured["nn_stiffness"]
        lines += ["", "### NN stage 1: the output-shaft stiffness it identifies (edge-time)", "",
                  "| test shift | NN2 (N m/rad) |", "|---|---|"]
        lines += [f"| {k} | {v:.0f} |" for k, v in s.items()]
        if measured["examples"]:
            lines += ["", "### Examples 5.1-5.3 (`tools/estimation.evaluate_example`, scored from their CAN logs)", "",
                      "| example | scheme | scores (rad/s²) |", "|---|---|---|"]
            lines += _example_lines(measured["examples"])
        lines.append("")
    drawn = {_figure_number(c, r) for c in claims for r in c.readings}
    other = [e for e in figures if e.get("png") and e["number"] not in drawn]
    if other:
        lines += ["## Further figures", ""] + [f"* Fig. {e['number']}: [{e['png']}]({e['png']}) — {e['caption']}"
                                               for e in other] + [""]
    with open(path, "w", encoding="utf-8") as fh:
        fh.write("\n".join(lines))


def _figure_number(c: Claim, reading: Reading) -> str:
    """The number of a figure drawn next to claim ``c``: the thesis's number, the sensor kind, the reading."""
    from ..logs.figures import noise_tag
    return "-".join([c.figures, c.kind] + ([reading.profile] if reading.profile != DEFAULT_PROFILE else [])
                    + ([noise_tag(reading.noise)] if reading.noise else []))


def figure_specs(claims, profiles=None):
    """[(FigureSpec, [Run, ...]), ...]: the thesis's figure of each claim under each of its readings (of
    ``profiles``, default all) drawn from the claim's runs at seed 0, and the pressures (Figs. 6.9, 6.10) of the
    runs of Figs. 6.7, 6.8."""
    from ..logs.figures import figure_spec
    out = {}
    for c in claims:
        for reading in _readings(c, profiles):
            runs = c.figure_runs_under(reading)
            if runs and _figure_number(c, reading) not in out:
                out[_figure_number(c, reading)] = (c.figures, runs, c.kind, reading)
            if c.figures in ("6.7", "6.8"):
                number = {"6.7": "6.9", "6.8": "6.10"}[c.figures]
                out[_figure_number(dataclasses.replace(c, figures=number), reading)] = (number, runs, c.kind, reading)
    specs = []
    for number, (thesis, runs, kind, reading) in out.items():
        spec = dataclasses.replace(figure_spec(thesis), number=number,
                                   runs=tuple((label, r.kwargs()) for label, r in runs),
                                   note=f"{kind} sensors, the kind's calibration and estimator presets; "
                                        f"{reading.label}")
        specs.append((spec, [r for _, r in runs]))
    return specs


def _readings(c: Claim, profiles=None) -> tuple:
    """The readings of claim ``c`` of the ``profiles`` (default all)."""
    return tuple(r for r in c.readings if profiles is None or r.profile in profiles)


def _plan(keys=None, profiles=None):
    claims = select(keys)
    specs = figure_specs(claims, profiles)
    runs = list(dict.fromkeys([r for c in claims for r in c.runs(_readings(c, profiles))]
                              + [r for _, rs in specs for r in rs]))
    return claims, specs, runs


def steps(keys=None, examples=True, profiles=None) -> int:
    """How many times :func:`reproduce` calls its ``progress``: each run, measurement and figure log read."""
    _, specs, runs = _plan(keys, profiles)
    n = len(runs) + len({r.slug for _, rs in specs for r in rs})
    if keys is None:
        from .estimation import EXAMPLES
        n += len(SENSOR_KINDS) + 2 + (len(EXAMPLES) if examples else 0)
    return n


def reproduce(out_dir, keys=None, examples=True, progress=None, profiles=None) -> dict:
    """Evaluate the claims (all, or those of ``keys``) with CAN logs, figures and ``report.md`` in ``out_dir``.

    Under every reading of each claim (``profiles``: only those profiles' readings).  With
    all claims the measurements are made too (eq. (30) per kind, the NN's stiffness,
    Examples 5.1-5.3 unless ``examples`` is False).  ``progress(n)`` is called after each
    step (:func:`steps` of them).  Returns the JSON-able result: outcomes, measurements,
    figures, summary table, wall time.
    """
    from ..logs.figures import make_figures
    t0 = time.monotonic()
    os.makedirs(out_dir, exist_ok=True)
    claims, specs, runs = _plan(keys, profiles)
    matrix = Matrix(out_dir, write_logs=True)
    for run in runs:
        matrix[run]
        _tick(progress)
    outcomes = [o for c in claims for o in c.outcomes(matrix, _readings(c, profiles))]
    measured = measurements(matrix, examples=examples, progress=progress) if keys is None else None
    figures = make_figures(out_dir, [s for s, _ in specs], progress=progress,
                           done={r.slug: res.log for r, res in matrix.results.items()})
    wall = time.monotonic() - t0
    write_report(os.path.join(out_dir, "report.md"), claims, outcomes, measured, figures, wall, len(matrix.results))
    return {"outcomes": [dataclasses.asdict(o) for o in outcomes], "measurements": measured,
            "figures": [{k: e[k] for k in ("number", "png", "logs")} for e in figures if e.get("png")],
            "summary": summary_table(outcomes), "wall_s": wall, "runs": len(matrix.results),
            "report": os.path.join(out_dir, "report.md")}


def update_doc(path, summary: str, begin: str = DOC_BEGIN, end: str = DOC_END):
    """Replace the block between ``begin`` and ``end`` (default :data:`DOC_BEGIN`, :data:`DOC_END`) of
    ``path`` with ``summary``."""
    from ...errors import UsageError
    with open(path, encoding="utf-8") as fh:
        text = fh.read()
    if begin not in text or end not in text:
        raise UsageError(f"{path}: no '{begin}' ... '{end}' block to write the summary into")
    head, rest = text.split(begin, 1)
    _, tail = rest.split(end, 1)
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(f"{head}{begin}\n{summary}\n{end}{tail}")


def doc_summary(path, begin: str = DOC_BEGIN, end: str = DOC_END) -> str:
    """The block of a file between ``begin`` and ``end`` (what :func:`update_doc` wrote)."""
    with open(path, encoding="utf-8") as fh:
        text = fh.read()
    return text.split(begin, 1)[1].split(end, 1)[0].strip()


def to_json(result) -> str:
    return json.dumps(result, default=float)
