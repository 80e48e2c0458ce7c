"""Data and scoring for the acceleration-estimation examples of §5.3 (Examples 5.1-5.3).

Example 5.1 is the chapter-2 model's output speed sampled every ΔT with white
noise of variance 0.22 (rad/s)^2, produced bus-free: the bus has no model of
an additive speed noise.  Examples 5.2 and 5.3 used test-cell data that is not
available; they are emulated like any bench run: the plant node on the
test-cell configuration ``plant/testcell.toml`` (flywheel-like load, output
toothed wheel of the example's teeth) in lockstep over python-can's ``virtual``
bus with an :class:`OpenLoopCommander` that answers each cycle with the fixed
open-loop schedule sweeping the output speed over the example's range; every
frame is logged and the example is scored from the log alone
(:func:`example_data_from_log`).  Errors are always against the plant's true
output acceleration over the same cycle (its mean over the cycle, see
:func:`example_data`).
"""
from __future__ import annotations

import dataclasses
import os
import tempfile
from importlib import resources

import numpy as np

from ..dbc import contract, counter_delta, unwrap
from ..params import ParameterError, read_toml
from ..port import Port
from ..plant import PlantParams, initial_state, step
from ..plant.node import CONSUMES as PLANT_CONSUMES
from ..plant.node import PlantNode
from ..plant.openloop import OpenLoopSchedule
from ..plant.sensors import SensorParams, ToothedWheel
from ..tcu.acceleration import AccelerationEstimator, PRESETS
from ..tcu.calibration import Calibration
from ..tcu.nn import NNConfig, ShiftRecord, TorqueNetworks, retrain, train
from ..tcu.speed import PulseSpeed
from .canbus import open_log
from .lockstep import VirtualBuses, run_lockstep
from .logs import read_log

__all__ = ["ExampleData", "example_data", "example_data_from_log", "run_example_on_bus", "OpenLoopCommander",
           "pulse_count_speeds", "counter_speeds", "error_stats", "run_estimator", "evaluate_example",
           "EXAMPLES", "TESTCELL_TOML"]

EXAMPLES = ("5.1", "5.2", "5.3")
NOISE_VARIANCE_5_1 = 0.22   # (rad/s)^2, Example 5.1
TESTCELL_TOML = "testcell.toml"
SCORED_FROM = 1.0           # s: a 5 rad/s filter has settled to e^-5 after 1 s


@dataclasses.dataclass
class ExampleData:
    """One example's record at the loop time: measured speed, true acceleration, evaluation mask."""

    t: np.ndarray         # s, end of each cycle
    speed: np.ndarray     # rad/s, measured output speed (noisy or pulse-count)
    clean: np.ndarray     # rad/s, the same measurement without noise (= speed for pulse counts)
    A_true: np.ndarray    # rad/s^2, true acceleration over each cycle (see example_data)
    A_o: np.ndarray       # rad/s^2, the plant's instantaneous A_o at the sample instants
    T_s: np.ndarray       # N m, true output-shaft torque (the test cell's torque meter)
    w_2: np.ndarray       # rad/s, true output speed
    scored: np.ndarray    # bool, samples after the estimators' start-up transient
    dt: float
    log: str | None = None   # the CAN log the record was read from (Examples 5.2, 5.3)


def counter_speeds(counters, cycles, teeth, dt):
    """Speeds (rad/s) from 16-bit pulse counters latched at plant ``cycles``, through the TCU's :class:`PulseSpeed`.

    One speed per reading after the first (the mean over the cycles since the previous reading).
    """
    speed = PulseSpeed(teeth, dt)
    return np.array([speed.update(int(n), int(k)) for n, k in zip(counters, cycles)][1:], dtype=float)


def pulse_count_speeds(angles, teeth, dt):
    """Speeds (rad/s) from toothed-wheel pulses counted per cycle (§5.3.2), as the TCU gets them.

    ``angles``: cumulative shaft angle (rad) at the end of each cycle.  The
    plant's :class:`ToothedWheel` latches the 16-bit counter and the TCU's
    :class:`PulseSpeed` turns counter differences into speeds: the bench's one
    conversion path.  The first sample has no predecessor and gets the second one's value.
    """
    wheel = ToothedWheel(teeth)
    counters = [wheel.read(theta) for theta in angles]
    out = counter_speeds(counters, range(len(counters)), teeth, dt)
    return np.concatenate([out[:1], out]) if len(out) else np.zeros(len(counters))


def _simulate(params, V0, schedule, duration, dt):
    state = initial_state(params, V=V0)
    n = int(round(duration / dt))
    rows = np.empty(n, dtype=None if n == 0 else step(state.copy(), *schedule.commands(0.0), dt=dt).dtype)
    for k in range(n):
        rows[k] = step(state, *schedule.commands(k * dt), dt=dt, samples=1)[-1]
    return rows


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

    Listens to ``PlantPulses`` (the first frame the plant sends for cycle k) and
    sends ``TcuPressureCmd`` = ``schedule.commands(k dt)`` echoing k, through the
    contract like the TCU.  No feedback, no estimator: the pressure trace of a
    test-cell run.
    """

    def __init__(self, port: Port, schedule: OpenLoopSchedule, loop_time: float):
        self.port = port
        self.schedule = schedule
        self.loop_time = loop_time
        self.cycle = None      # unwrapped cycle of the last answer
        self._raw = None

    def service(self, timeout: float) -> bool:
        """Answer the next ``PlantPulses`` frame within ``timeout`` s; True when a command went out."""
        frame = self.port.recv(timeout)
        if frame is None:
            return False
        raw = int(frame.signals["PlantCycle"])
        self.cycle = raw if self.cycle is None else self.cycle + counter_delta(raw, self._raw)
        self._raw = raw
        P_d1, P_d2 = self.schedule.commands(self.cycle * self.loop_time)
        self.port.send("TcuPressureCmd", {"P_d1": P_d1, "P_d2": P_d2, "CycleEcho": raw})
        return True


def _testcell_run(example):
    """(PlantParams, V0 m/s, duration s, OpenLoopSchedule, teeth) of Example 5.2 or 5.3."""
    params, run = testcell_config(example)
    try:
        schedule = OpenLoopSchedule(**{k: float(v) for k, v in run.get("schedule", {}).items()},
                                    t_shift=float(run["t_shift"]))
        return params, float(run["V0"]), float(run["duration"]), schedule, int(run["teeth"])
    except (KeyError, TypeError, ValueError) as exc:
        raise ParameterError(f"{TESTCELL_TOML} [example_{example.replace('.', '_')}]: {exc}") from None



def run_example_on_bus(example: str, log: str | os.PathLike, dt: float | None = None):
    """Run Example 5.2 or 5.3 over CAN in lockstep and write every frame to ``log`` (any python-can format).

    The plant node (test-cell parameters, output wheel of the example's teeth)
    and an :class:`OpenLoopCommander` share one ``virtual`` channel; truth frames
    go to a second one nobody reads.  ``dt``: the loop time (default: the
    contract's).  Returns the plant's summary.
    """
    if example not in EXAMPLES[1:]:
        raise ParameterError(f"example {example!r} has no CAN run (known: {', '.join(EXAMPLES[1:])})")
    params, V0, duration, schedule, teeth = _testcell_run(example)
    logger = open_log(log)
    try:
        with VirtualBuses("estimate") as buses:
            plant = PlantNode(Port(buses.bus(), PLANT_CONSUMES, truth_bus=buses.bus("truth"), tap=logger), params,
                              SensorParams(teeth_output=teeth), dt, None, V0, schedule.P_hold)
            commander = OpenLoopCommander(Port(buses.bus(), ("PlantPulses",), tap=logger), schedule, plant.loop_time)
            return run_lockstep(plant, [commander], int(round(duration / plant.loop_time)))
    finally:
        logger.stop()


def example_data_from_log(decoded, teeth: int, log: str | None = None) -> ExampleData:
    """An example's record from a decoded log alone (:func:`shiftbench.tools.logs.read_log` output).

    Measured speed: ``PulsesOutputShaft`` of ``PlantPulses`` through
    :class:`PulseSpeed` (``teeth`` per revolution), one sample per cycle k from
    k = 1 on, the mean over [(k-1) dt, k dt].  Truth: the truth rows at the cycle
    ends, A_true = (w_2(k dt) - w_2((k-1) dt)) / dt over the same interval (see
    :func:`example_data`).  Cycles whose truth rows are missing are not scored.  The loop
    time and truth interval are the log's own (:attr:`Decoded.loop_time`, :attr:`Decoded.truth_dt`).
    """
    dt, truth_dt = decoded.loop_time, decoded.truth_dt
    pulses = decoded.messages.get("PlantPulses")
    truth = decoded.truth
    if pulses is None or truth is None:
        raise ParameterError("log has no PlantPulses or no truth frames: not an estimation-example log")
    cycles = unwrap(pulses["PlantCycle"].astype(np.int64))
    speed = counter_speeds(pulses["PulsesOutputShaft"], cycles, teeth, dt)
    k = cycles[1:]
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
    scored = (t >= SCORED_FROM) & np.isfinite(A_true)
    return ExampleData(t=t, speed=speed, clean=speed, A_true=A_true, A_o=at("A_o", k * per),
                       T_s=at("T_s", k * per), w_2=w_end, scored=scored, dt=dt, log=log)


def example_data(example: str, seed: int = 0, dt: float | None = None,
                 log: str | os.PathLike | None = None) -> ExampleData:
    """The measured speed and truth of Example 5.1 (bus-free, seeded), 5.2 or 5.3 (over CAN, from the log).

    ``log``: where Examples 5.2/5.3 write their CAN log (a temporary file when None);
    ``dt``: the loop time (default: the contract's).
    """
    dt = dt or contract().loop_time
    if example not in EXAMPLES:
        raise ParameterError(f"unknown example {example!r} (known: {', '.join(EXAMPLES)})")
    if example != "5.1":
        teeth = _testcell_run(example)[-1]
        if log is not None:
            run_example_on_bus(example, log, dt)
            return example_data_from_log(read_log(log), teeth, log=os.fspath(log))
        with tempfile.TemporaryDirectory() as tmp:
            path = os.path.join(tmp, f"example-{example}.blf")
            run_example_on_bus(example, path, dt)
            return example_data_from_log(read_log(path), teeth)
    params, V0, duration, t_shift = PlantParams(), 8.0, 3.5, 1.5
    rows = _simulate(params, V0, OpenLoopSchedule(t_shift=t_shift), duration, dt)
    noise = np.random.default_rng(seed).normal(0.0, np.sqrt(NOISE_VARIANCE_5_1), len(rows))
    clean = rows["w_2"].copy()
    # The reference is A_o averaged over each cycle, (w_2(t_k) - w_2(t_k-1)) / dt from truth:
    # after clutch events A_o rings at the output shaft's ~65 Hz (sqrt(K_s2/I_2)), above the
    # 31 Hz Nyquist rate of the 16 ms loop, so its point samples alias.
    w_2 = rows["w_2"]
    A_true = np.diff(w_2, prepend=w_2[0] - rows["A_o"][0] * dt) / dt
    return ExampleData(t=rows["t"], speed=clean + noise, clean=clean, A_true=A_true, A_o=rows["A_o"],
                       T_s=rows["T_s"], w_2=w_2, scored=rows["t"] >= SCORED_FROM, dt=dt)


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


def evaluate_example(example: str, scheme: str = "A", seed: int = 0, data: ExampleData | None = None) -> dict:
    """Max and RMS error of the example's base-line, the direct difference and the scheme.

    ``noise_rms`` (Example 5.1 only) is the RMS of (estimate on the noisy speed
    - estimate on the clean speed): the part of the output the noise causes.
    """
    scheme = scheme.upper()
    if scheme not in ("A", "B"):
        raise ParameterError(f"unknown scheme {scheme!r} (known: A, B)")
    data = example_data(example, seed) if data is None else data
    names = {"baseline": f"{example}-baseline-{scheme.lower()}", "direct": "direct", "scheme": f"{example}-{scheme}"}
    out = {"example": example, "scheme_name": scheme}
    for role, preset in names.items():
        est = AccelerationEstimator(PRESETS[preset], data.dt)
        estimate = run_estimator(est, data.speed)
        stats = error_stats(estimate, data.A_true, data.scored)
        if example == "5.1":
            clean = run_estimator(est, data.clean)
            stats["noise_rms"] = error_stats(estimate, clean, data.scored)["rms"]
        out[role] = {"preset": preset, **stats}
    return out


def nn_shift_record(params: PlantParams | None = None, V0: float = 8.0, t_shift: float = 0.5,
                    duration: float = 1.8, dt: float | None = None, samples: int = 4, T_e_step: float = 0.85):
    """A test shift for the NN estimator: the open-loop 1-2 upshift recorded at dt/samples.

    The engine torque starts at ``T_e_step`` times its nominal value and steps to
    nominal at t = 0.1 s: a first-gear transient that twists the shafts, without
    which stage 1 has nothing to identify stiffness and damping from.  The test
    cell's DAQ gives the engine speed ω_e and exact shaft speeds (the thesis
    trains on simulated speeds, §4.3).  Returns (ShiftRecord, truth rows).
    """
    params = PlantParams() if params is None else params
    dt = dt or contract().loop_time
    T_e0 = params.T_e * T_e_step
    state = initial_state(params, V=V0, T_e=T_e0)
    schedule = OpenLoopSchedule(t_shift=t_shift)
    rows = np.concatenate([step(state, *schedule.commands(k * dt), dt=dt, samples=samples,
                                T_e=T_e0 if k * dt < 0.1 else params.T_e)
                           for k in range(int(round(duration / dt)))])
    rec = ShiftRecord(dt=dt / samples, w_e=rows["w_e"], w_1=rows["w_1"], w_2=rows["w_2"], w_wf=rows["w_wf"],
                      P_c1=rows["P_c1"], P_c2=rows["P_c2"], T_e=rows["T_e"], t_shift=t_shift)
    return rec, rows


def _plant_cycles(messages, names):
    """Plant cycles present in every message of ``names``, and each message's rows of them."""
    cycles = {n: messages[n]["PlantCycle"].astype(np.int64) for n in names}
    common = cycles[names[0]]
    for n in names[1:]:
        common = np.intersect1d(common, cycles[n])
    return common, {n: np.searchsorted(cycles[n], common) for n in names}


def record_cycles(decoded):
    """The plant cycle of each sample of :func:`shift_record_from_log`'s record (its time is cycle x dt)."""
    common, _ = _plant_cycles(decoded.messages, ("PlantPulses", "PlantWheelTorque", "PlantEngineHydraulics"))
    return common[1:]


def shift_record_from_log(decoded, teeth):
    """A :class:`~shiftbench.tcu.nn.ShiftRecord` from a decoded test-shift log, TCU-side signals only.

    ``decoded``: :func:`shiftbench.tools.logs.read_log` output.  Speeds come from the
    pulse counters (teeth of input shaft, output shaft, driven wheel) through
    :class:`PulseSpeed`, as the TCU sees them; engine torque and clutch pressures
    from ``PlantEngineHydraulics``; the shift instant from ``BenchShiftRequest``.
    No truth is read.  ω_e is not on the bus: the record uses ω_1 for it (locked
    converter, see :mod:`shiftbench.tcu.nn`).  The loop time is the log's own.
    """
    loop_time = decoded.loop_time
    m = decoded.messages
    need = ("PlantPulses", "PlantWheelTorque", "PlantEngineHydraulics", "BenchShiftRequest")
    missing = [n for n in need if n not in m]
    if missing:
        raise ParameterError(f"log has no {', '.join(missing)} frames: not a test-shift log")
    common, rows = _plant_cycles(m, need[:3])
    counters = (m["PlantPulses"]["PulsesInputShaft"][rows["PlantPulses"]],
                m["PlantPulses"]["PulsesOutputShaft"][rows["PlantPulses"]],
                m["PlantWheelTorque"]["PulsesDrivenWheel"][rows["PlantWheelTorque"]])
    speeds = [counter_speeds(c, common, n, loop_time) for n, c in zip(teeth, counters)]
    eng = {k: m["PlantEngineHydraulics"][k][rows["PlantEngineHydraulics"]][1:]
           for k in ("EngineTorque", "PressureC1", "PressureC2")}
    # the pulse-count speed of cycle k is the mean over the cycle ending at k: half a cycle old
    t_shift = (float(m["BenchShiftRequest"]["AtCycle"][0]) - float(common[1])) * loop_time
    w_1, w_2, w_wf = speeds
    return ShiftRecord(dt=loop_time, w_e=w_1, w_1=w_1, w_2=w_2, w_wf=w_wf, P_c1=eng["PressureC1"],
                       P_c2=eng["PressureC2"], T_e=eng["EngineTorque"], t_shift=t_shift)


def fresh_networks(cal: Calibration, seed: int = 0) -> TorqueNetworks:
    """Untrained NN1-NN6 for the TCU's pulse-count speeds: Checks at the calibration's tooth quanta."""
    return TorqueNetworks(NNConfig.for_pulse_counts(cal.teeth_input, cal.teeth_output), seed=seed)


def train_nn_on_logs(paths, cal=None, nets=None, epochs=150, seed=0):
    """Train NN1-NN6 on test-shift logs, as the TCU would see them (``shiftbench nn-train``).

    The first log trains fresh networks (unless ``nets`` are given), every further
    one retrains keeping the better weights per stage (§4.2.3).  Returns the
    networks and, per log, the stage errors E before and after and the stage windows.
    """
    cal = cal or Calibration()
    fresh = nets is None
    nets = nets or fresh_networks(cal, seed)
    summary = []
    for i, path in enumerate(paths):
        rec = shift_record_from_log(read_log(path), (cal.teeth_input, cal.teeth_output, cal.teeth_wheel))
        if i == 0 and fresh:
            result = train(rec, nets, epochs)
        else:
            nets, result = retrain(rec, nets, epochs)
        summary.append({"log": str(path), "E": {s: [h[0], h[-1]] for s, h in result.history.items()},
                        "windows": result.windows})
    return nets, summary
