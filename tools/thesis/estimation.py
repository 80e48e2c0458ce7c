"""Data and scoring for the acceleration-estimation examples of §5.3 (Examples 5.1-5.3).

Every example is run like any bench run and scored from its CAN log alone
(:func:`example_data_from_log`): the plant node in lockstep over python-can's
``virtual`` bus with an :class:`OpenLoopCommander` that answers each cycle with
the fixed open-loop 1-2 upshift.  Example 5.1 is the chapter-2 model (Table
4.1, 8 m/s) with the ``noisy-speed`` sensors: the output speed with white noise
of variance 0.22 (rad/s)^2 (``SensorParams.noise_output``) on the bus.
Examples 5.2 and 5.3 used test-cell data that is not available; they are
emulated on the test-cell configuration ``plant/testcell.toml`` (flywheel-like
load) with the ``pulse-count`` sensors of the thesis's test cell, an output
toothed wheel of the example's teeth, the open-loop schedule sweeping the output
speed over the example's range.  Any example can run on another sensor kind
(``sensors``).  Errors are always against the plant's true output acceleration
over the same cycle (its mean over the cycle, see :func:`example_data_from_log`).

Scores (docs/estimation.md): noise and distortion apart.  :func:`score_estimate`
splits an estimate and the truth at :data:`SPLIT_HZ` with a zero-phase
Butterworth (:func:`band_split`): ``noise`` is the RMS of the estimate's high
part, the distortion is ``lowpass_rms`` (its low part's error) and ``lag_ms``
(:func:`lag_of`, by cross-correlation).  :func:`evaluate_example` adds the fair
scores: ``noise_excess`` and ``lowpass_excess``, what an estimate shows beyond
the truth's own high part and beyond the direct difference's low-pass error
(the sensor's part).  :data:`CLAIMS` are the thesis's sentences about Examples
5.1-5.3, :func:`judge` decides each from the scores of one of :data:`SCORINGS`:
:data:`FAIR` (the default verdict) or :data:`EARLIER` (the raw scores, kept
beside it); :data:`RETUNED` names the presets that give a claim the printed one
does not (under the earlier scoring).  ``python -m shiftbench.tools.thesis.estimation``
prints the claims table of both scorings.
"""
from __future__ import annotations

import dataclasses
import os
import tempfile
from importlib import resources

import numpy as np
from scipy import signal
from scipy.interpolate import CubicSpline

from ...dbc import contract, counter_delta, unwrap
from ...params import ParameterError, read_toml
from ...port import Port
from ...plant import PlantParams, initial_state, step
from ...plant.node import CONSUMES as PLANT_CONSUMES
from ...plant.node import PlantNode
from ...plant.openloop import OpenLoopSchedule
from ...plant.sensors import SensorParams, ToothedWheel
from ...tcu.acceleration import AccelerationEstimator, PRESETS
from ...tcu.calibration import Calibration
from ...tcu.nn import EPOCHS, NNConfig, ShiftRecord, TorqueNetworks, mean_speeds, retrain, train
from ...tcu.speed import PulseSpeed, ShaftSpeeds
from ..running.canbus import open_log
from ..running.lockstep import VirtualBuses, run_lockstep
from ..logs.reading import read_log

__all__ = ["ExampleData", "example_data", "example_data_from_log", "run_example_on_bus", "OpenLoopCommander",
           "pulse_count_speeds", "log_speeds", "error_stats", "run_estimator", "evaluate_example", "evaluate_log",
           "example_sensors", "example_roles", "example_estimates", "band_split", "lag_of", "score_estimate",
           "check_split", "scored_window", "Claim", "CLAIMS", "RETUNED", "judge", "judge_claims", "claim_results",
           "claims_table", "FAIR", "EARLIER", "SCORINGS", "VERDICTS", "check_scoring",
           "EXAMPLES", "TESTCELL_TOML", "SPLIT_HZ"]

EXAMPLES = ("5.1", "5.2", "5.3")
TESTCELL_TOML = "testcell.toml"
SCORED_FROM = 1.0           # s: a 5 rad/s filter has settled to e^-5 after 1 s
#: Example 5.1: the chapter-2 model (Table 4.1) from 8 m/s, the open-loop upshift at 1.5 s, 3.5 s long
EXAMPLE_5_1 = {"V0": 8.0, "t_shift": 1.5, "duration": 3.5}

# The scores (docs/estimation.md): noise and distortion apart, split at SPLIT_HZ
SPLIT_HZ = 5.0          # Hz: the signal band; a torque phase (~0.2 s) is the fastest thing the TCU must follow
SPLIT_ORDER = 4         # Butterworth order of the split, run forward and backward (zero phase)
MAX_LAG = 0.5           # s: the lag is searched within +-0.5 s
LAG_UPSAMPLING = 16     # the low parts are interpolated 16x finer for the lag: 1 ms at the 16 ms loop

# The claims of §5.3, as properties of the scheme's estimate against another estimate (docs/estimation.md)
SMOOTH, MUCH_LESS_DISTORTION, LITTLE_DISTORTION = "smooth", "much less distortion", "little distortion"
SMOOTH_RATIO = 0.5      # smooth: at most half the noise of the estimate compared with
MUCH_LESS_RATIO = 0.5   # much less distortion: at most half the base-line's low-pass error and |lag|
LITTLE_RATIO = 2.0      # little distortion: at most twice the base-line's low-pass error ...
LITTLE_LAG_CYCLES = 2   # ... and at most two loop cycles more |lag| than the base-line's (fair: and what they cost)
# The two scorings the claims are judged on (docs/estimation.md): FAIR is the default verdict
FAIR = "fair"           # what the estimate adds to the truth's own high part and to the sensor's low-pass error
EARLIER = "earlier"     # the raw noise and low-pass error, as first scored
SCORINGS = (FAIR, EARLIER)
#: the key of each scoring's verdicts in :func:`evaluate_example`'s result
VERDICTS = {FAIR: "claims", EARLIER: "claims_earlier"}
#: each scoring's (noise, low-pass error) measures: the claims' and the table's
MEASURED = {FAIR: ("noise_excess", "lowpass_excess"), EARLIER: ("noise", "lowpass_rms")}


@dataclasses.dataclass(frozen=True)
class Claim:
    """One claim of §5.3: the scheme's estimate has ``prop`` compared with the ``versus`` estimate."""

    example: str
    scheme: str
    prop: str         # SMOOTH, MUCH_LESS_DISTORTION or LITTLE_DISTORTION
    versus: str       # the role compared with: "direct" (the direct difference) or "baseline"
    statement: str    # the thesis's sentence

    @property
    def name(self) -> str:
        return f"{self.example}-{self.scheme} {self.prop}"


def _claims():
    said = {
        ("5.1", "A"): "smooth acceleration signals with much less distortion (comparing to baseline)",
        ("5.1", "B"): "smooth acceleration signals (comparing to baseline) with little distortion",
        ("5.2", "A"): "smooth (comparing to the estimation using direct finite difference) acceleration signals "
                      "with much less distortion (comparing to the baseline)",
        ("5.2", "B"): "smooth acceleration signals with little distortion",
        ("5.3", "A"): "smooth (comparing to the estimation using the finite difference method) acceleration "
                      "signals with much less distortion (comparing to the baseline)",
        ("5.3", "B"): "smooth (comparing to the estimation using the direct finite difference method) "
                      "acceleration signals with little distortion",
    }
    # smooth against what the sentence names; Scheme A's "smooth" without a comparison is against the direct
    # difference (the thesis's figures 5.9, 5.18 show it so); Example 5.2's Scheme B base-line is the direct
    # difference itself
    smooth_versus = {("5.1", "B"): "baseline", ("5.2", "B"): "baseline"}
    for (example, scheme), statement in said.items():
        statement = f"Example {example}, Scheme {scheme}: the proposed scheme can derive {statement}"
        yield Claim(example, scheme, SMOOTH, smooth_versus.get((example, scheme), "direct"), statement)
        yield Claim(example, scheme, MUCH_LESS_DISTORTION if scheme == "A" else LITTLE_DISTORTION, "baseline",
                    statement)


#: every claim of §5.3 about Examples 5.1-5.3, two per example and scheme
CLAIMS = tuple(_claims())
#: (example, scheme) -> the preset that gave the thesis's claims where the printed one does not, under the earlier
#: scoring (docs/estimation.md; under the fair one pulse-B misses 5.2-B's little distortion)
RETUNED = {("5.2", "B"): "pulse-B", ("5.3", "B"): "5.3-B-retuned"}


def check_scoring(scoring: str) -> str:
    """``scoring`` if it is one of :data:`SCORINGS` (ParameterError if not)."""
    if scoring not in SCORINGS:
        raise ParameterError(f"unknown scoring {scoring!r} (known: {', '.join(SCORINGS)})")
    return scoring


_MEASURES = {"noise": "noise", "lowpass_rms": "low-pass error", "lag_ms": "lag", "noise_excess": "noise excess",
             "lowpass_excess": "low-pass excess"}


def _bounds(prop: str, result: dict, scoring: str) -> list:
    """[(measure, factor, added, what is added)] of a claim: met when value <= factor x the compared one's + added.

    The measures of ``scoring`` (docs/estimation.md): :data:`EARLIER` the raw
    noise and low-pass error, :data:`FAIR` their excesses and, for little
    distortion, the truth's own low-pass error two loop cycles late added to
    the base-line's instead of a factor of two.  The lag bounds are the same in both.
    """
    noise, lowpass = MEASURED[check_scoring(scoring)]
    two_cycles = 1000.0 * LITTLE_LAG_CYCLES * result["dt"]   # ms
    lag = {MUCH_LESS_DISTORTION: ("lag_ms", MUCH_LESS_RATIO, 0.0, ""),
           LITTLE_DISTORTION: ("lag_ms", 1.0, two_cycles, f"{two_cycles:g} ms")}
    if scoring == EARLIER:
        little = (LITTLE_RATIO, 0.0, "")
    else:
        delay = result["truth"]["delay_lowpass_rms"]
        little = (1.0, delay, f"the truth's {delay:.1f} when {LITTLE_LAG_CYCLES} cycles late")
    return {SMOOTH: [(noise, SMOOTH_RATIO, 0.0, "")],
            MUCH_LESS_DISTORTION: [(lowpass, MUCH_LESS_RATIO, 0.0, ""), lag[MUCH_LESS_DISTORTION]],
            LITTLE_DISTORTION: [(lowpass, *little), lag[LITTLE_DISTORTION]]}[prop]


def judge(claim: Claim, result: dict, scoring: str = FAIR) -> dict:
    """The verdict on ``claim`` from :func:`evaluate_example`'s ``result`` under ``scoring``: met, and each bound
    with its numbers.

    ``checks``: per measure the scheme's value, the compared estimate's (``of``)
    and the bound, lags by magnitude (a lead distorts as a lag does); ``measured``
    says it in one line, e.g. ``noise 95.1 <= 568.5 (0.5 x direct's 1137.0)``.
    """
    s, v = result["scheme"], result[claim.versus]
    checks, said = [], []
    for measure, factor, extra, extra_said in _bounds(claim.prop, result, scoring):
        value, of = abs(s[measure]), abs(v[measure])
        bound = factor * of + extra
        checks.append({"measure": measure, "value": value, "of": of, "bound": bound, "met": bool(value <= bound)})
        unit = " ms" if measure == "lag_ms" else ""
        rule = (f"{factor:g} x " if factor != 1.0 else "") + f"{claim.versus}'s {of:.1f}{unit}" + \
            (f" + {extra_said}" if extra else "")
        said.append(f"{_MEASURES[measure]} {value:.1f}{unit} {'<=' if value <= bound else '>'} {bound:.1f}{unit} "
                    f"({rule})")
    return {"claim": claim.prop, "versus": claim.versus, "statement": claim.statement, "scheme": s["preset"],
            "scoring": scoring, "met": all(c["met"] for c in checks), "checks": checks, "measured": "; ".join(said)}


def judge_claims(result: dict, scoring: str = FAIR) -> list:
    """The verdicts (:func:`judge` under ``scoring``) on every claim about ``result``'s example and scheme."""
    return [judge(c, result, scoring) for c in CLAIMS
            if (c.example, c.scheme) == (result["example"], result["scheme_name"])]


@dataclasses.dataclass
class ExampleData:
    """One example's record at the loop time: measured speed, true acceleration, evaluation mask."""

    t: np.ndarray         # s, end of each cycle
    speed: np.ndarray     # rad/s, measured output speed (the TCU's, from the log's speed sensor)
    A_true: np.ndarray    # rad/s^2, true acceleration over each cycle (see example_data)
    A_o: np.ndarray       # rad/s^2, the plant's instantaneous A_o at the sample instants
    T_s: np.ndarray       # N m, true output-shaft torque (the test cell's torque meter)
    w_2: np.ndarray       # rad/s, true output speed
    scored: np.ndarray    # bool, samples after the estimators' start-up transient
    dt: float
    kind: str             # the sensor kind of the measurement
    log: str | None = None   # the CAN log the record was read from


def pulse_count_speeds(angles, teeth, dt):
    """Speeds (rad/s) from toothed-wheel pulses counted per cycle (§5.3.2), as the TCU gets them, bus-free.

    ``angles``: cumulative shaft angle (rad) at the end of each cycle.  The
    plant's :class:`ToothedWheel` latches the 16-bit counter and the TCU's
    :class:`PulseSpeed` turns counter differences into speeds: the bench's one
    conversion path.  The first sample has no predecessor and gets the second one's value.
    """
    wheel, speed = ToothedWheel(teeth), PulseSpeed(teeth, dt)
    out = np.array([speed.update(wheel.read(theta), k) for k, theta in enumerate(angles)][1:], dtype=float)
    return np.concatenate([out[:1], out]) if len(out) else np.zeros(len(angles))


def _plant_cycles(messages, names):
    """Unwrapped plant cycles present in every message of ``names``, and each message's rows of them."""
    cycles = {n: unwrap(messages[n]["PlantCycle"].astype(np.int64)) for n in names}
    common = cycles[names[0]]
    for n in names[1:]:
        common = np.intersect1d(common, cycles[n])
    return common, {n: np.searchsorted(cycles[n], common) for n in names}


def _cycle_frames(decoded):
    """The plant frames of one cycle in a log of its sensor kind (ParameterError for a log without)."""
    kind = decoded.sensor_kind
    if kind is None:
        raise ParameterError("log has no speed-sensor frames of one sensor kind (edge-time, pulse-count or "
                             "noisy-speed): not a plant log")
    names = contract().sensor_frames(kind)
    missing = [n for n in names if n not in decoded.messages]
    if missing:
        raise ParameterError(f"{kind} log without {', '.join(missing)} frames")
    return kind, names


def log_speeds(decoded, teeth):
    """The TCU's speed front end rerun on a decoded log: (cycles, speeds, angles).

    The log's sensor kind (:attr:`~.decode.Decoded.sensor_kind`) selects the
    front end (:class:`~shiftbench.tcu.speed.ShaftSpeeds`), ``teeth`` are the
    (input shaft, output shaft, driven wheel) wheels as the TCU believes them.  One
    row per plant cycle whose frames are all in the log (unwrapped ``cycles``);
    ``speeds`` and ``angles`` are (n, 3) arrays in rad/s and rad (w_1, w_2, w_wf),
    the speeds NaN until the front end has one.  The loop time is the log's own.
    """
    kind, names = _cycle_frames(decoded)
    m = decoded.messages
    common, rows = _plant_cycles(m, names)
    front = ShaftSpeeds(kind, teeth, decoded.loop_time)
    columns = {sig: m[n][sig][rows[n]] for n in names for sig in sum(front.signals, ()) if sig in m[n]}
    speeds, angles = np.full((len(common), 3), np.nan), np.empty((len(common), 3))
    for i, k in enumerate(common):
        w = front.update({sig: col[i] for sig, col in columns.items()}, int(k))
        speeds[i] = [np.nan if v is None else v for v in w]
        angles[i] = front.angles
    return common, speeds, angles


def testcell_config(example):
    """(PlantParams, run table) of the test-cell file for Example 5.2 or 5.3."""
    path = resources.files("shiftbench.plant").joinpath(TESTCELL_TOML)
    data = read_toml(path)
    run = data.get(f"example_{example.replace('.', '_')}")
    if not isinstance(run, dict):
        raise ParameterError(f"{path}: no [example_{example.replace('.', '_')}] table")
    return PlantParams.from_toml(path), run


class OpenLoopCommander:
    """The bench's open-loop pressure source: answers each plant cycle with the fixed schedule.

    Listens to ``PlantPressures`` (sent every cycle whatever the sensor
    kind) and sends ``TcuPressureCmd`` = ``schedule.commands(k dt)`` echoing k,
    through the contract like the TCU.  No feedback, no estimator: the pressure
    trace of a test-cell run.
    """

    FRAME = "PlantPressures"

    def __init__(self, port: Port, schedule: OpenLoopSchedule, loop_time: float):
        self.port = port
        self.schedule = schedule
        self.loop_time = loop_time
        self.cycle = None      # unwrapped cycle of the last answer
        self._raw = None

    def service(self, timeout: float) -> bool:
        """Answer the next ``PlantPressures`` frame within ``timeout`` s; True when a command went out."""
        frame = self.port.recv(timeout)
        if frame is None:
            return False
        raw = int(frame.signals["PlantCycle"])
        self.cycle = raw if self.cycle is None else self.cycle + counter_delta(raw, self._raw)
        self._raw = raw
        P_d1, P_d2 = self.schedule.commands(self.cycle * self.loop_time)
        self.port.send("TcuPressureCmd", {"P_d1": P_d1, "P_d2": P_d2, "ActivePair": 1, "CycleEcho": raw})   # the two-speed's pair (1, 2)
        return True


def _example_run(example):
    """(PlantParams, V0 m/s, duration s, OpenLoopSchedule, output-shaft teeth) of an example."""
    if example not in EXAMPLES:
        raise ParameterError(f"unknown example {example!r} (known: {', '.join(EXAMPLES)})")
    if example == "5.1":
        return (PlantParams(), EXAMPLE_5_1["V0"], EXAMPLE_5_1["duration"],
                OpenLoopSchedule(t_shift=EXAMPLE_5_1["t_shift"]), SensorParams().teeth_output)
    params, run = testcell_config(example)
    try:
        schedule = OpenLoopSchedule(**{k: float(v) for k, v in run.get("schedule", {}).items()},
                                    t_shift=float(run["t_shift"]))
        return params, float(run["V0"]), float(run["duration"]), schedule, int(run["teeth"])
    except (KeyError, TypeError, ValueError) as exc:
        raise ParameterError(f"{TESTCELL_TOML} [example_{example.replace('.', '_')}]: {exc}") from None


def example_sensors(example: str, seed: int = 0, kind: str | None = None) -> SensorParams:
    """The plant sensors of an example: Example 5.1 noisy-speed, 5.2/5.3 the test cell's pulse counts.

    ``kind`` runs the example on another sensor kind (same wheels, same seed).
    """
    teeth = _example_run(example)[-1]
    own = "noisy-speed" if example == "5.1" else "pulse-count"
    return SensorParams(kind=kind or own, teeth_output=teeth, seed=seed)


def run_example_on_bus(example: str, log: str | os.PathLike, dt: float | None = None,
                       sensors: SensorParams | None = None):
    """Run an example over CAN in lockstep and write every frame to ``log`` (any python-can format).

    The plant node (the example's parameters and ``sensors``, default
    :func:`example_sensors`) and an :class:`OpenLoopCommander` share one
    ``virtual`` channel; truth frames go to a second one nobody reads.  ``dt``:
    the loop time (default: the contract's).  Returns the plant's summary.
    """
    params, V0, duration, schedule, _ = _example_run(example)
    sensors = sensors or example_sensors(example)
    logger = open_log(log)
    try:
        with VirtualBuses("estimate") as buses:
            plant = PlantNode(Port(buses.bus(), PLANT_CONSUMES, truth_bus=buses.bus("truth"), tap=logger), params,
                              sensors, dt, None, V0, schedule.P_hold)
            commander = OpenLoopCommander(Port(buses.bus(), (OpenLoopCommander.FRAME,), tap=logger), schedule,
                                          plant.loop_time)
            return run_lockstep(plant, [commander], int(round(duration / plant.loop_time)))
    finally:
        logger.stop()


def example_data_from_log(decoded, teeth: int, log: str | None = None) -> ExampleData:
    """An example's record from a decoded log alone (:func:`shiftbench.tools.logs.reading.read_log` output).

    Measured speed: the output shaft's speed through the TCU's front end of the
    log's sensor kind (:func:`log_speeds`, ``teeth`` on the output wheel), one
    sample per cycle k from k = 1 or the first cycle with a speed on (pulse counts:
    the mean over [(k-1) dt, k dt]; edge times: the mean between the last edges;
    noisy speed: the sample at k dt).
    Truth: the truth rows at the cycle ends, A_true = (w_2(k dt) - w_2((k-1) dt)) / dt
    over the same interval: after clutch events A_o rings at the output shaft's
    ~65 Hz (sqrt(K_s2/I_2)), above the 31 Hz Nyquist rate of the 16 ms loop, so its
    point samples alias.  Cycles whose truth rows are missing are not scored.  The loop
    time and truth interval are the log's own (:attr:`Decoded.loop_time`, :attr:`Decoded.truth_dt`).
    """
    dt, truth_dt = decoded.loop_time, decoded.truth_dt
    truth = decoded.truth
    if truth is None:
        raise ParameterError("log has no truth frames: not an estimation-example log")
    cycles, speeds, _ = log_speeds(decoded, SensorParams(teeth_output=teeth).teeth)
    # from the first measured speed on (k >= 1): an edge-time wheel at low speed needs two edges first
    first = max(1, int(np.argmax(np.isfinite(speeds[:, 1]))))
    k, speed = cycles[first:], speeds[first:, 1]
    per = int(round(dt / truth_dt))
    n0 = int(round(truth["t"][0] / truth_dt))

    def at(field, n):
        rows = n - n0
        ok = (rows >= 0) & (rows < len(truth))
        out = np.full(len(n), np.nan)
        out[ok] = truth[field][rows[ok]]
        return out

    w_end = at("w_2", k * per)
    A_true = (w_end - at("w_2", (k - 1) * per)) / dt
    t = k * dt
    scored = (t >= SCORED_FROM) & np.isfinite(A_true) & np.isfinite(speed)
    return ExampleData(t=t, speed=speed, A_true=A_true, A_o=at("A_o", k * per), T_s=at("T_s", k * per), w_2=w_end,
                       scored=scored, dt=dt, kind=decoded.sensor_kind, log=log)


def example_data(example: str, seed: int = 0, dt: float | None = None, log: str | os.PathLike | None = None,
                 kind: str | None = None) -> ExampleData:
    """The measured speed and truth of an example, run over CAN (:func:`run_example_on_bus`) and read from its log.

    ``log``: where the CAN log goes (a temporary file when None); ``dt``: the loop time
    (default: the contract's); ``seed``: the sensors' seed (Example 5.1's noise);
    ``kind``: another sensor kind than the example's own (:func:`example_sensors`).
    """
    sensors = example_sensors(example, seed, kind)
    if log is not None:
        run_example_on_bus(example, log, dt, sensors)
        return example_data_from_log(read_log(log), sensors.teeth_output, log=os.fspath(log))
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, f"example-{example}.blf")
        run_example_on_bus(example, path, dt, sensors)
        return example_data_from_log(read_log(path), sensors.teeth_output)


def run_estimator(estimator: AccelerationEstimator, speeds) -> np.ndarray:
    """Estimates (rad/s^2) of a fresh run of ``estimator`` over ``speeds``."""
    estimator.reset()
    return np.array([estimator.update(w) for w in speeds])


def error_stats(estimate, truth, mask=None):
    """{'max': max |error|, 'rms': RMS error} over ``mask``, rad/s^2."""
    err = np.asarray(estimate) - np.asarray(truth)
    if mask is not None:
        err = err[mask]
    return {"max": float(np.max(np.abs(err))), "rms": float(np.sqrt(np.mean(err**2)))}


def _rms(x):
    return float(np.sqrt(np.mean(np.square(x))))


def _excess(value: float, ideal: float) -> float:
    """What an RMS ``value`` holds beyond an uncorrelated part of RMS ``ideal``: sqrt(max(0, value^2 - ideal^2))."""
    return float(np.sqrt(max(0.0, value ** 2 - ideal ** 2)))


def check_split(f_c: float, dt: float) -> float:
    """``f_c`` (Hz) if it is a band split for samples every ``dt`` s, strictly between 0 and the Nyquist rate."""
    if not 0 < f_c < 0.5 / dt:
        raise ParameterError(f"band split {f_c!r} Hz must be in (0, {0.5 / dt:g}) Hz (0 to the Nyquist rate of "
                             f"the {dt * 1000:g} ms loop)")
    return f_c


def band_split(x, dt: float, f_c: float = SPLIT_HZ):
    """(low, high) parts of ``x`` sampled every ``dt`` s, split at ``f_c`` Hz (docs/estimation.md).

    ``low``: a Butterworth low-pass of order :data:`SPLIT_ORDER` run forward and
    backward (``scipy.signal.filtfilt``, Gustafsson's initial conditions at both
    ends): zero phase, so the split itself moves nothing in time; ``high = x - low``.
    """
    b, a = signal.butter(SPLIT_ORDER, check_split(f_c, dt), fs=1.0 / dt)
    x = np.asarray(x, dtype=float)
    low = signal.filtfilt(b, a, x, method="gust")
    return low, x - low


def lag_of(x, y, dt: float, max_lag: float = MAX_LAG) -> float:
    """How late ``x`` follows ``y`` (s; negative: it leads; both sampled every ``dt`` s): the peak of their
    cross-correlation.

    Both means removed, both interpolated :data:`LAG_UPSAMPLING` times finer
    (``scipy.interpolate.CubicSpline``; meant for the band-limited low parts of
    :func:`band_split`, a dozen samples per period at 5 Hz and 16 ms), the peak of
    ``scipy.signal.correlate`` searched within +-``max_lag`` s (``correlation_lags``).
    """
    if len(x) != len(y):
        raise ParameterError(f"lag of {len(x)} samples behind {len(y)}: the two must be sampled alike")
    t = np.arange(len(x)) * dt
    fine = np.arange((len(x) - 1) * LAG_UPSAMPLING + 1) * (dt / LAG_UPSAMPLING)
    x, y = (CubicSpline(t, np.asarray(v, float) - np.mean(v))(fine) for v in (x, y))
    lags = signal.correlation_lags(len(x), len(y)) * (dt / LAG_UPSAMPLING)
    c = signal.correlate(x, y)
    inside = np.abs(lags) <= max_lag
    return float(lags[inside][np.argmax(c[inside])])


def score_estimate(estimate, truth, dt: float, f_c: float = SPLIT_HZ) -> dict:
    """Noise and distortion of an acceleration ``estimate`` against ``truth`` apart (rad/s^2, docs/estimation.md).

    * ``noise``: RMS of the estimate's high part (:func:`band_split` at ``f_c``): how rough it is;
    * ``lowpass_rms``: RMS of (low part of the estimate - low part of the truth): its error in the signal band;
    * ``lag_ms``: how late its low part follows the truth's (:func:`lag_of`), ms;
    * ``max``, ``rms``: of the whole error, noise and distortion together.

    ``estimate`` and ``truth`` are one sample per cycle of ``dt`` s without gaps.
    """
    estimate, truth = np.asarray(estimate, float), np.asarray(truth, float)
    low, high = band_split(estimate, dt, f_c)
    low_true, _ = band_split(truth, dt, f_c)
    return {**error_stats(estimate, truth), "noise": _rms(high), "lowpass_rms": _rms(low - low_true),
            "lag_ms": 1000.0 * lag_of(low, low_true, dt)}


def scored_window(data: ExampleData) -> slice:
    """The samples of ``data`` that are scored, as one run of consecutive cycles (ParameterError if not)."""
    idx = np.flatnonzero(data.scored)
    if not len(idx):
        raise ParameterError(f"no scored samples (from {SCORED_FROM} s, with truth and a measured speed)")
    window = slice(int(idx[0]), int(idx[-1]) + 1)
    cycles = np.rint(data.t[window] / data.dt)
    if len(idx) != len(cycles) or np.any(np.diff(cycles) != 1):
        raise ParameterError("the scored samples are not consecutive cycles (cycles missing from the log): "
                             "the band split needs one sample per cycle")
    return window


def example_roles(example: str, scheme: str, preset: str | None = None) -> dict:
    """{role: preset name} of an example's comparison: its Scheme's base-line, the direct difference, the scheme.

    ``preset``: another preset for the scheme (e.g. one retuned for the example's
    sensor, :data:`RETUNED`); the base-line and the direct difference stay the thesis's.
    """
    if example not in EXAMPLES:
        raise ParameterError(f"unknown example {example!r} (known: {', '.join(EXAMPLES)})")
    scheme = scheme.upper()
    if scheme not in ("A", "B"):
        raise ParameterError(f"unknown scheme {scheme!r} (known: A, B)")
    if preset is not None and preset not in PRESETS:
        raise ParameterError(f"unknown estimator preset {preset!r} (known: {', '.join(sorted(PRESETS))})")
    return {"baseline": f"{example}-baseline-{scheme.lower()}", "direct": "direct",
            "scheme": preset or f"{example}-{scheme}"}


def example_estimates(data: ExampleData, roles: dict) -> dict:
    """{role: estimate (rad/s^2) of a fresh run of that role's preset over the example's measured speeds}."""
    return {role: run_estimator(AccelerationEstimator(PRESETS[name], data.dt), data.speed)
            for role, name in roles.items()}


def evaluate_example(example: str, scheme: str = "A", seed: int = 0, data: ExampleData | None = None,
                     preset: str | None = None, f_c: float = SPLIT_HZ) -> dict:
    """The example's base-line, direct difference and scheme scored against the truth, and the thesis's claims.

    Every role gets :func:`score_estimate`'s numbers over the scored window
    (:func:`scored_window`) and the fair scores (rad/s^2, docs/estimation.md):
    ``noise_excess``, its noise beyond the truth's own, and ``lowpass_excess``, its
    low-pass error beyond the direct difference's.  ``truth`` holds what a perfect
    estimate would show (its own ``noise``), the RMS of the truth's low part about
    its mean (the signal the low-pass errors compare with) and ``delay_lowpass_rms``,
    the low-pass error of the truth itself :data:`LITTLE_LAG_CYCLES` cycles late.
    ``claims``: the verdict on each claim of the thesis about this example and
    scheme under the :data:`FAIR` scoring (:func:`judge_claims`), ``claims_earlier``
    under the :data:`EARLIER` one.  ``preset``: see :func:`example_roles`; ``f_c``:
    the band split, Hz.
    """
    roles = example_roles(example, scheme, preset)
    data = example_data(example, seed) if data is None else data
    window = scored_window(data)
    truth = data.A_true[window]
    low_true, high_true = band_split(truth, data.dt, f_c)
    out = {"example": example, "scheme_name": scheme.upper(), "split_hz": f_c, "dt": data.dt,
           "scored_s": [float(data.t[window][0]), float(data.t[window][-1])],
           "truth": {"noise": _rms(high_true), "lowpass_std": float(np.std(low_true)),
                     "delay_lowpass_rms": _rms(low_true[LITTLE_LAG_CYCLES:] - low_true[:-LITTLE_LAG_CYCLES])}}
    for role, estimate in example_estimates(data, roles).items():
        out[role] = {"preset": roles[role], **score_estimate(estimate[window], truth, data.dt, f_c)}
    for role in roles:
        out[role].update(noise_excess=_excess(out[role]["noise"], out["truth"]["noise"]),
                         lowpass_excess=_excess(out[role]["lowpass_rms"], out["direct"]["lowpass_rms"]))
    for scoring, key in VERDICTS.items():
        out[key] = judge_claims(out, scoring)
    return out


def evaluate_log(decoded, example: str, scheme: str, preset: str | None = None, f_c: float = SPLIT_HZ):
    """(ExampleData, {role: estimate}, :func:`evaluate_example` result) of an example's decoded CAN log.

    The output wheel's teeth are the example's (:func:`example_sensors`).
    """
    data = example_data_from_log(decoded, example_sensors(example).teeth_output)
    estimates = example_estimates(data, example_roles(example, scheme, preset))
    return data, estimates, evaluate_example(example, scheme, data=data, preset=preset, f_c=f_c)


def claim_results(seed: int = 0, f_c: float = SPLIT_HZ, data: dict | None = None) -> list:
    """:func:`evaluate_example` of every example and scheme with the printed preset, and with the retuned one
    where :data:`RETUNED` names one.  ``data``: {example: ExampleData} already run (else each is run over CAN)."""
    data = dict(data or {})
    out = []
    for example in EXAMPLES:
        if example not in data:
            data[example] = example_data(example, seed)
        for scheme in ("A", "B"):
            for preset in (None,) + ((RETUNED[example, scheme],) if (example, scheme) in RETUNED else ()):
                out.append(evaluate_example(example, scheme, data=data[example], preset=preset, f_c=f_c))
    return out


def claims_table(results: list, scoring: str = FAIR) -> str:
    """The markdown table of :func:`claim_results` under ``scoring``: per example, scheme and preset the scores the
    verdicts use and the verdicts."""
    noise, lowpass = MEASURED[check_scoring(scoring)]
    lines = [f"| example | scheme | preset | {_MEASURES[noise]}: scheme / direct / base-line | {_MEASURES[lowpass]}: "
             "scheme / base-line | lag ms: scheme / base-line | claims (thesis) | measured |",
             "|---|---|---|---|---|---|---|---|"]
    for r in results:
        s, d, b = r["scheme"], r["direct"], r["baseline"]
        verdicts = r[VERDICTS[scoring]]
        claims = "<br>".join(f"{c['claim']} (vs {c['versus']}): {'**met**' if c['met'] else 'not met'}"
                             for c in verdicts)
        measured = "<br>".join(c["measured"] for c in verdicts)
        lines.append(f"| {r['example']} | {r['scheme_name']} | {s['preset']} | {s[noise]:.1f} / {d[noise]:.1f} / "
                     f"{b[noise]:.1f} | {s[lowpass]:.1f} / {b[lowpass]:.1f} | {s['lag_ms']:.0f} / "
                     f"{b['lag_ms']:.0f} | {claims} | {measured} |")
    return "\n".join(lines)


def nn_shift_record(params: PlantParams | None = None, V0: float = 8.0, t_shift: float = 0.5,
                    duration: float = 1.8, dt: float | None = None, samples: int = 4, tip_in: float | None = None):
    """A test shift for the NN estimator: the open-loop 1-2 upshift recorded at dt/samples.

    The engine torque starts at 1 - ``tip_in`` times its nominal value and steps to nominal
    at the NN test shift's tip-in time (default: the tip-in of :data:`~.nn_shifts.NN_TEST_SHIFT`): a
    first-gear transient that twists the shafts, without which stage 1 has nothing to
    identify stiffness and damping from.  The test cell's DAQ gives the speeds as exact means
    over each sample interval (from the shaft and crank angles; the thesis trains on simulated
    speeds, §4.3).  Returns (ShiftRecord, truth rows at the sample instants).
    """
    from .nn_shifts import NN_TEST_SHIFT
    params = PlantParams() if params is None else params
    dt = dt or contract().loop_time
    tip_in = NN_TEST_SHIFT["tip_in"] if tip_in is None else tip_in
    T_e0 = params.T_e * (1.0 - tip_in)
    state = initial_state(params, V=V0, T_e=T_e0)
    schedule = OpenLoopSchedule(t_shift=t_shift)
    h = dt / samples
    angles = [np.append(state.shaft_angles, state.engine_angle)]
    rows = []
    for k in range(int(round(duration / dt))):
        T_e = T_e0 if k * dt < NN_TEST_SHIFT["tip_in_time"] - 1e-9 else params.T_e
        for _ in range(samples):
            rows.append(step(state, *schedule.commands(k * dt), dt=h, T_e=T_e))
            angles.append(np.append(state.shaft_angles, state.engine_angle))
    rows = np.concatenate(rows)
    w_1, w_2, w_wf, w_e = mean_speeds(np.array(angles[1:]), np.array(angles[:-1]), h).T
    rec = ShiftRecord(dt=h, w_e=w_e, w_1=w_1, w_2=w_2, w_wf=w_wf, P_c1=rows["P_c1"], P_c2=rows["P_c2"],
                      T_e=rows["T_e"], t_shift=t_shift)
    return rec, rows


def _record_rows(decoded, teeth):
    """(cycles, rows, angles, start) of a test-shift log's record: the cycles with every plant frame, each
    message's rows of them, the TCU's shaft angles (rad) and the first row of the record."""
    _, names = _cycle_frames(decoded)
    common, rows = _plant_cycles(decoded.messages, names)
    _, speeds, angles = log_speeds(decoded, teeth)
    # a mean needs the angles at both ends, each with the speeds known (an edge-time angle extrapolates by them)
    start = int(np.argmax(np.all(np.isfinite(speeds), axis=1))) + 1
    if start >= len(common) - 1:
        raise ParameterError("test-shift log without two cycles of speeds")
    return common, rows, angles, start


def record_cycles(decoded, teeth):
    """The plant cycle of each sample of :func:`shift_record_from_log`'s record (its time is cycle x dt)."""
    common, _, _, start = _record_rows(decoded, teeth)
    return common[start:]


def shift_record_from_log(decoded, teeth):
    """A :class:`~shiftbench.tcu.nn.ShiftRecord` from a decoded test-shift log, TCU-side signals only.

    ``decoded``: :func:`shiftbench.tools.logs.reading.read_log` output.  Shaft speeds are the
    mean over each cycle, from the shaft angles of the log's speed sensors (teeth of input
    shaft, output shaft, driven wheel) through the TCU's front end (:func:`log_speeds`,
    :func:`~shiftbench.tcu.nn.mean_speeds`), as the TCU's NN estimator sees them, from the
    first cycle whose start already had speeds; the engine speed and torque from the engine
    controller's ``EcmEngineStatus``, the clutch pressures from ``PlantPressures``; the shift
    instant from ``BenchShiftRequest``.  No truth is read.  The loop time is the log's own.
    """
    loop_time = decoded.loop_time
    m = decoded.messages
    if "BenchShiftRequest" not in m:
        raise ParameterError("log has no BenchShiftRequest frames: not a test-shift log")
    common, rows, angles, start = _record_rows(decoded, teeth)
    frame = {sig: m[name][sig][rows[name]][start:] for name, sig in (
        ("EcmEngineStatus", "EngineSpeed"), ("EcmEngineStatus", "EngineTorque"),
        ("PlantPressures", "PressureC1"), ("PlantPressures", "PressureC2"))}
    w_1, w_2, w_wf = mean_speeds(angles[start:], angles[start - 1:-1], loop_time).T
    t_shift = (float(m["BenchShiftRequest"]["AtCycle"][0]) - float(common[start])) * loop_time
    return ShiftRecord(dt=loop_time, w_e=frame["EngineSpeed"], w_1=w_1, w_2=w_2, w_wf=w_wf,
                       P_c1=frame["PressureC1"], P_c2=frame["PressureC2"], T_e=frame["EngineTorque"], t_shift=t_shift)


def fresh_networks(cal: Calibration, seed: int = 0) -> TorqueNetworks:
    """Untrained NN1-NN6 for the TCU's speeds: Checks for the calibration's sensor kind and teeth."""
    return TorqueNetworks(NNConfig.for_sensors(cal.sensor_kind, cal.teeth_input, cal.teeth_output), seed=seed)


def train_nn_on_logs(paths, cal=None, nets=None, epochs=EPOCHS, seed=0):
    """Train NN1-NN6 on test-shift logs, as the TCU would see them (``shiftbench nn-train``).

    The first log trains fresh networks (unless ``nets`` are given), every further
    one retrains keeping the better weights per stage (§4.2.3).  Every log must be of
    the calibration's sensor kind (the TCU that uses the networks sees those speeds).
    Returns the networks and, per log, the stage errors E before and after and the stage windows.
    """
    cal = cal or Calibration()
    fresh = nets is None
    nets = nets or fresh_networks(cal, seed)
    summary = []
    for i, path in enumerate(paths):
        decoded = read_log(path)
        if decoded.sensor_kind != cal.sensor_kind:
            raise ParameterError(f"{path}: a log of {decoded.sensor_kind} sensors, but the calibration expects "
                                 f"{cal.sensor_kind} (Calibration.sensor_kind; --sensors sets it)")
        rec = shift_record_from_log(decoded, cal.teeth)
        if i == 0 and fresh:
            result = train(rec, nets, epochs)
        else:
            nets, result = retrain(rec, nets, epochs)
        summary.append({"log": str(path), "E": {s: [h[0], h[-1]] for s, h in result.history.items()},
                        "windows": result.windows})
    return nets, summary


#: the heading of each scoring's table in :func:`main`'s output
SCORING_TITLES = {FAIR: "Fair scoring (the default verdict; docs/estimation.md, \"The fair scores\")",
                  EARLIER: "Earlier scoring (the raw scores; docs/estimation.md, \"The claims and their bounds\")"}


def main(argv=None):
    """``python -m shiftbench.tools.thesis.estimation``: the claims tables of docs/estimation.md, the fair scoring's
    and the earlier one's (Examples 5.1-5.3 over CAN)."""
    import argparse
    parser = argparse.ArgumentParser(prog="python -m shiftbench.tools.thesis.estimation", description=main.__doc__)
    parser.add_argument("--seed", type=int, default=0, help="sensor seed (Example 5.1's noise)")
    parser.add_argument("--split-hz", type=float, default=SPLIT_HZ, help="band split, Hz")
    args = parser.parse_args(argv)
    results = claim_results(args.seed, args.split_hz)
    print("\n\n".join(f"{SCORING_TITLES[scoring]}\n\n{claims_table(results, scoring)}" for scoring in SCORINGS))


if __name__ == "__main__":
    main()
