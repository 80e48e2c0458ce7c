"""Data and scoring for the acceleration-estimation examples of §5.3 (Examples 5.1-5.3).

Example 5.1 is the chapter-2 model's output speed sampled every ΔT with white
noise of variance 0.22 (rad/s)^2.  Examples 5.2 and 5.3 used test-cell data
that is not available; they are emulated with the plant on the test-cell
configuration ``plant/testcell.toml`` (flywheel-like load, open-loop schedule
sweeping the output speed over the example's range) and a toothed-wheel pulse
count of the output shaft.  Errors are always against the plant's true output
acceleration at the same instant (its mean over the cycle, see :func:`example_data`).
"""
from __future__ import annotations

import dataclasses
from importlib import resources

import numpy as np

from ..dbc.params import ParameterError, read_toml
from ..plant import PlantParams, initial_state, step
from ..plant.openloop import OpenLoopSchedule
from ..plant.sensors import ToothedWheel
from ..tcu.acceleration import AccelerationEstimator, PRESETS
from ..tcu.speed import PulseSpeed

__all__ = ["ExampleData", "example_data", "pulse_count_speeds", "error_stats", "run_estimator",
           "evaluate_example", "EXAMPLES", "TESTCELL_TOML"]

EXAMPLES = ("5.1", "5.2", "5.3")
NOISE_VARIANCE_5_1 = 0.22   # (rad/s)^2, Example 5.1
TESTCELL_TOML = "testcell.toml"


@dataclasses.dataclass
class ExampleData:
    """One example's record at the loop time: measured speed, true acceleration, evaluation mask."""

    t: np.ndarray         # s
    speed: np.ndarray     # rad/s, measured output speed (noisy or pulse-count)
    clean: np.ndarray     # rad/s, the same measurement without noise (= speed for pulse counts)
    A_true: np.ndarray    # rad/s^2, true acceleration over each cycle (see example_data)
    A_o: np.ndarray       # rad/s^2, the plant's instantaneous A_o at the sample instants
    T_s: np.ndarray       # N m, true output-shaft torque (the test cell's torque meter)
    w_2: np.ndarray       # rad/s, true output speed
    scored: np.ndarray    # bool, samples after the estimators' start-up transient
    dt: float


def pulse_count_speeds(angles, teeth, dt):
    """Speeds (rad/s) from toothed-wheel pulses counted per cycle (§5.3.2), as the TCU gets them.

    ``angles``: cumulative shaft angle (rad) at the end of each cycle.  The
    plant's :class:`ToothedWheel` latches the 16-bit counter and the TCU's
    :class:`PulseSpeed` turns counter differences into speeds: the bench's one
    conversion path.  The first sample has no predecessor and gets the second one's value.
    """
    wheel, speed = ToothedWheel(teeth), PulseSpeed(teeth, dt)
    out = np.array([speed.update(wheel.read(theta), k) or 0.0 for k, theta in enumerate(angles)])
    if len(out) > 1:
        out[0] = out[1]
    return out


def _simulate(params, V0, schedule, duration, dt):
    state = initial_state(params, V=V0)
    n = int(round(duration / dt))
    rows = np.empty(n, dtype=None if n == 0 else step(state.copy(), *schedule.commands(0.0), dt=dt).dtype)
    angles = np.empty(n)
    for k in range(n):
        rows[k] = step(state, *schedule.commands(k * dt), dt=dt, samples=1)[-1]
        angles[k] = state.shaft_angles[1]
    return rows, angles


def testcell_config(example):
    """(PlantParams, run table) of the test-cell file for Example 5.2 or 5.3."""
    path = resources.files("shiftbench.plant").joinpath(TESTCELL_TOML)
    data = read_toml(path)
    run = data.get(f"example_{example.replace('.', '_')}")
    if not isinstance(run, dict):
        raise ParameterError(f"{path}: no [example_{example.replace('.', '_')}] table")
    return PlantParams.from_toml(path), run


def example_data(example: str, seed: int = 0, dt: float = 0.016) -> ExampleData:
    """The measured speed and truth of Example 5.1, 5.2 or 5.3 (seeded)."""
    if example not in EXAMPLES:
        raise ParameterError(f"unknown example {example!r} (known: {', '.join(EXAMPLES)})")
    if example == "5.1":
        params, V0, duration, t_shift, teeth = PlantParams(), 8.0, 3.5, 1.5, None
        schedule = OpenLoopSchedule(t_shift=t_shift)
    else:
        params, run = testcell_config(example)
        V0, duration, t_shift, teeth = float(run["V0"]), float(run["duration"]), float(run["t_shift"]), int(run["teeth"])
        schedule = OpenLoopSchedule(**{k: float(v) for k, v in run.get("schedule", {}).items()}, t_shift=t_shift)
    rows, angles = _simulate(params, V0, schedule, duration, dt)
    if teeth is None:
        noise = np.random.default_rng(seed).normal(0.0, np.sqrt(NOISE_VARIANCE_5_1), len(rows))
        clean = rows["w_2"].copy()
        speed = clean + noise
    else:
        speed = clean = pulse_count_speeds(angles, teeth, dt)
    # The reference is A_o averaged over each cycle, (w_2(t_k) - w_2(t_k-1)) / dt from truth:
    # after clutch events A_o rings at the output shaft's ~65 Hz (sqrt(K_s2/I_2)), above the
    # 31 Hz Nyquist rate of the 16 ms loop, so its point samples alias.
    w_2 = rows["w_2"]
    A_true = np.diff(w_2, prepend=w_2[0] - rows["A_o"][0] * dt) / dt
    # a 5 rad/s filter has settled to e^-5 after 1 s
    scored = rows["t"] >= 1.0
    return ExampleData(t=rows["t"], speed=speed, clean=clean, A_true=A_true, A_o=rows["A_o"], T_s=rows["T_s"],
                       w_2=w_2, scored=scored, dt=dt)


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


def evaluate_example(example: str, scheme: str = "A", seed: int = 0, data: ExampleData | None = None,
                     with_estimates: bool = False) -> dict:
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
    estimates = {}
    for role, preset in names.items():
        est = AccelerationEstimator(PRESETS[preset], data.dt)
        estimate = run_estimator(est, data.speed)
        stats = error_stats(estimate, data.A_true, data.scored)
        if example == "5.1":
            clean = run_estimator(est, data.clean)
            stats["noise_rms"] = error_stats(estimate, clean, data.scored)["rms"]
        out[role] = {"preset": preset, **stats}
        estimates[role] = estimate
    if with_estimates:
        out["estimates"] = estimates   # rad/s^2 per sample, by role
    return out


def nn_shift_record(params: PlantParams | None = None, V0: float = 8.0, t_shift: float = 0.5,
                    duration: float = 1.8, dt: float = 0.016, samples: int = 4, T_e_step: float = 0.85):
    """A test shift for the NN estimator: the open-loop 1-2 upshift recorded at dt/samples.

    The engine torque starts at ``T_e_step`` times its nominal value and steps to
    nominal at t = 0.1 s: a first-gear transient that twists the shafts, without
    which stage 1 has nothing to identify stiffness and damping from.  The test
    cell's DAQ gives the engine speed ω_e and exact shaft speeds (the thesis
    trains on simulated speeds, §4.3).  Returns (ShiftRecord, truth rows).
    """
    from ..tcu.nn import ShiftRecord

    params = PlantParams() if params is None else params
    T_e0 = params.T_e * T_e_step
    state = initial_state(params, V=V0, T_e=T_e0)
    schedule = OpenLoopSchedule(t_shift=t_shift)
    rows = np.concatenate([step(state, *schedule.commands(k * dt), dt=dt, samples=samples,
                                T_e=T_e0 if k * dt < 0.1 else params.T_e)
                           for k in range(int(round(duration / dt)))])
    rec = ShiftRecord(dt=dt / samples, w_e=rows["w_e"], w_1=rows["w_1"], w_2=rows["w_2"], w_wf=rows["w_wf"],
                      P_c1=rows["P_c1"], P_c2=rows["P_c2"], T_e=rows["T_e"], t_shift=t_shift)
    return rec, rows


def shift_record_from_log(decoded, teeth=(69, 69, 69), loop_time=0.016):
    """A :class:`~shiftbench.tcu.nn.ShiftRecord` from a decoded test-shift log, TCU-side signals only.

    ``decoded``: :func:`shiftbench.tools.logs.read_log` output.  Speeds come from the
    pulse counters (teeth of input shaft, output shaft, driven wheel) through
    :class:`PulseSpeed`, as the TCU sees them; engine torque and clutch pressures
    from ``PlantEngineHydraulics``; the shift instant from ``BenchShiftRequest``.
    No truth is read.  ω_e is not on the bus: the record uses ω_1 for it (locked
    converter, see :mod:`shiftbench.tcu.nn`).
    """
    from ..tcu.nn import ShiftRecord

    m = decoded.messages
    need = ("PlantPulses", "PlantWheelTorque", "PlantEngineHydraulics", "BenchShiftRequest")
    missing = [n for n in need if n not in m]
    if missing:
        raise ParameterError(f"log has no {', '.join(missing)} frames: not a test-shift log")
    cycles = {n: m[n]["PlantCycle"].astype(np.int64) for n in need[:3]}
    common = np.intersect1d(np.intersect1d(cycles[need[0]], cycles[need[1]]), cycles[need[2]])
    rows = {n: np.searchsorted(cycles[n], common) for n in need[:3]}
    counters = (m["PlantPulses"]["PulsesInputShaft"][rows["PlantPulses"]],
                m["PlantPulses"]["PulsesOutputShaft"][rows["PlantPulses"]],
                m["PlantWheelTorque"]["PulsesDrivenWheel"][rows["PlantWheelTorque"]])
    speeds = []
    for n, c in zip(teeth, counters):
        ps = PulseSpeed(n, loop_time)
        speeds.append(np.array([ps.update(int(v), int(k)) or 0.0 for v, k in zip(c, common)])[1:])
    eng = {k: m["PlantEngineHydraulics"][k][rows["PlantEngineHydraulics"]][1:]
           for k in ("EngineTorque", "PressureC1", "PressureC2")}
    # the pulse-count speed of cycle k is the mean over the cycle ending at k: half a cycle old
    t_shift = (float(m["BenchShiftRequest"]["AtCycle"][0]) - float(common[1])) * loop_time
    w_1, w_2, w_wf = speeds
    return ShiftRecord(dt=loop_time, w_e=w_1, w_1=w_1, w_2=w_2, w_wf=w_wf, P_c1=eng["PressureC1"],
                       P_c2=eng["PressureC2"], T_e=eng["EngineTorque"], t_shift=t_shift)
