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
from ..tcu.speed import PulseSpeed, ShaftSpeeds
from .canbus import open_log
from .lockstep import VirtualBuses, run_lockstep
from .logs import read_log

__all__ = ["ExampleData", "example_data", "example_data_from_log", "run_example_on_bus", "OpenLoopCommander",
           "pulse_count_speeds", "log_speeds", "error_stats", "run_estimator", "evaluate_example",
           "example_sensors", "EXAMPLES", "TESTCELL_TOML", "NN_TEST_SHIFT", "nn_test_shift"]

EXAMPLES = ("5.1", "5.2", "5.3")
TESTCELL_TOML = "testcell.toml"
SCORED_FROM = 1.0           # s: a 5 rad/s filter has settled to e^-5 after 1 s
#: Example 5.1: the chapter-2 model (Table 4.1) from 8 m/s, the open-loop upshift at 1.5 s, 3.5 s long
EXAMPLE_5_1 = {"V0": 8.0, "t_shift": 1.5, "duration": 3.5}


@dataclasses.dataclass
class ExampleData:
    """One example's record at the loop time: measured speed, true acceleration, evaluation mask."""

    t: np.ndarray         # s, end of each cycle
    speed: np.ndarray     # rad/s, measured output speed (the TCU's, from the log's speed sensor)
    clean: np.ndarray     # rad/s, the same measurement without noise (noisy-speed: the true w_2; else = speed)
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

    Listens to ``PlantEngineHydraulics`` (sent every cycle whatever the sensor
    kind) and sends ``TcuPressureCmd`` = ``schedule.commands(k dt)`` echoing k,
    through the contract like the TCU.  No feedback, no estimator: the pressure
    trace of a test-cell run.
    """

    FRAME = "PlantEngineHydraulics"

    def __init__(self, port: Port, schedule: OpenLoopSchedule, loop_time: float):
        self.port = port
        self.schedule = schedule
        self.loop_time = loop_time
        self.cycle = None      # unwrapped cycle of the last answer
        self._raw = None

    def service(self, timeout: float) -> bool:
        """Answer the next ``PlantEngineHydraulics`` frame within ``timeout`` s; True when a command went out."""
        frame = self.port.recv(timeout)
        if frame is None:
            return False
        raw = int(frame.signals["PlantCycle"])
        self.cycle = raw if self.cycle is None else self.cycle + counter_delta(raw, self._raw)
        self._raw = raw
        P_d1, P_d2 = self.schedule.commands(self.cycle * self.loop_time)
        self.port.send("TcuPressureCmd", {"P_d1": P_d1, "P_d2": P_d2, "CycleEcho": raw})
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
    """An example's record from a decoded log alone (:func:`shiftbench.tools.logs.read_log` output).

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
    kind = decoded.sensor_kind
    return ExampleData(t=t, speed=speed, clean=w_end if kind == "noisy-speed" else speed, A_true=A_true,
                       A_o=at("A_o", k * per), T_s=at("T_s", k * per), w_2=w_end, scored=scored, dt=dt, kind=kind,
                       log=log)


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


def evaluate_example(example: str, scheme: str = "A", seed: int = 0, data: ExampleData | None = None) -> dict:
    """Max and RMS error of the example's base-line, the direct difference and the scheme.

    ``noise_rms`` (noisy-speed measurements, e.g. Example 5.1) is the RMS of (estimate on the
    noisy speed - estimate on the clean speed): the part of the output the noise causes.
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
        if data.kind == "noisy-speed":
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


def record_cycles(decoded):
    """The plant cycle of each sample of :func:`shift_record_from_log`'s record (its time is cycle x dt)."""
    return _plant_cycles(decoded.messages, _cycle_frames(decoded)[1])[0][1:]


def shift_record_from_log(decoded, teeth):
    """A :class:`~shiftbench.tcu.nn.ShiftRecord` from a decoded test-shift log, TCU-side signals only.

    ``decoded``: :func:`shiftbench.tools.logs.read_log` output.  Speeds come from the
    speed sensors of the log's kind (teeth of input shaft, output shaft, driven wheel)
    through the TCU's front end (:func:`log_speeds`), as the TCU sees them; engine
    torque and clutch pressures from ``PlantEngineHydraulics``; the shift instant from
    ``BenchShiftRequest``.  No truth is read.  ω_e is not on the bus: the record has none
    (``w_e`` None; T̂_i follows the reported engine torque, see :mod:`shiftbench.tcu.nn`).  The loop
    time is the log's own.
    """
    loop_time = decoded.loop_time
    m = decoded.messages
    if "BenchShiftRequest" not in m:
        raise ParameterError("log has no BenchShiftRequest frames: not a test-shift log")
    _, names = _cycle_frames(decoded)
    common, rows = _plant_cycles(m, names)
    _, speeds, _ = log_speeds(decoded, teeth)
    eng = {k: m["PlantEngineHydraulics"][k][rows["PlantEngineHydraulics"]][1:]
           for k in ("EngineTorque", "PressureC1", "PressureC2")}
    # the speed of cycle k is a mean over the cycle ending at k (pulse counts, edge periods): half a cycle old
    t_shift = (float(m["BenchShiftRequest"]["AtCycle"][0]) - float(common[1])) * loop_time
    w_1, w_2, w_wf = speeds[1:].T
    return ShiftRecord(dt=loop_time, w_e=None, w_1=w_1, w_2=w_2, w_wf=w_wf, P_c1=eng["PressureC1"],
                       P_c2=eng["PressureC2"], T_e=eng["EngineTorque"], t_shift=t_shift)


#: The NN's test shift (§4.2.3: "test shifts are conducted and the measured speed signals are used as
#: training signals"): the torque-sensor hybrid with a first-gear tip-in, the engine torque stepping from
#: 0.85 T_e to T_e at 0.1 s.  Its transient twists the driveline, from which stage 1 identifies the
#: output-shaft stiffness (NN2); a steady first gear does not twist the shafts (measured on edge-time
#: speeds, two test shifts at fill errors 0 and +0.1 s, nn-train's 150 epochs: NN2 at 318 N m/rad from
#: steady first gears, 5168 from the tip-ins, against the plant's 6221).
NN_TEST_SHIFT = {"quality": "torque", "estimator": "sensor", "tip_in": 0.15, "tip_in_time": 0.1}


def nn_test_shift(log, sensor_kind: str | None = None, **overrides):
    """Simulate the NN's test shift (:data:`NN_TEST_SHIFT`, Scenario ``overrides`` over it) into CAN log ``log``."""
    from .scenario import load_setup
    from .simulation import simulate
    return simulate(load_setup(sensor_kind=sensor_kind, **{**NN_TEST_SHIFT, **overrides}), log=log)


def fresh_networks(cal: Calibration, seed: int = 0) -> TorqueNetworks:
    """Untrained NN1-NN6 for the TCU's speeds: Checks for the calibration's sensor kind and teeth."""
    return TorqueNetworks(NNConfig.for_sensors(cal.sensor_kind, cal.teeth_input, cal.teeth_output), seed=seed)


def train_nn_on_logs(paths, cal=None, nets=None, epochs=150, seed=0):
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
