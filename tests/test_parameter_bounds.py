"""Parameters (issue 13): every one typed and ranged; absurd values refused in one line before anything runs.

The property test drives random values of every key of every parameter set through validation: each
is refused with one line naming it, or a short run with it completes with finite results.  Runs are
bounded by counts checked before they start (cycles, truth samples, integration substeps), so the
test asserts those counts, never a wall time.
"""
import dataclasses
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from shiftbench.errors import ParameterError
from shiftbench.params import kind_of, range_text
from shiftbench.plant import PlantParams
from shiftbench.plant.openloop import OpenLoopSchedule, simulate_open_loop
from shiftbench.plant.params import MAX_SUBSTEPS_PER_SECOND, STABLE_STEP
from shiftbench.plant.sensors import SensorParams
from shiftbench.tcu.acceleration import AccelerationEstimator, EstimatorParams
from shiftbench.tcu.calibration import Calibration
from shiftbench.tcu.nn import NNConfig, NNTorqueEstimator, ShiftRecord, TorqueNetworks, train
from shiftbench.tools.cli import main
from shiftbench.tools.running.drive import DriveParams
from shiftbench.tools.running.scenario import MAX_CYCLES, MAX_TRUTH_SAMPLES, Scenario, make_setup
from shiftbench.tools.running.simulation import simulate
from shiftbench.dbc import contract

SETS = (PlantParams, SensorParams, Calibration, EstimatorParams, NNConfig, OpenLoopSchedule, Scenario, DriveParams)
TABLE = {PlantParams: "plant", SensorParams: "sensors", Calibration: "tcu", Scenario: "scenario"}


def numeric(f):
    return kind_of(f) in (int, float)


@pytest.mark.parametrize("cls", SETS, ids=lambda c: c.__name__)
def test_every_numeric_parameter_has_a_closed_range_that_holds_its_default(cls):
    for f in dataclasses.fields(cls):
        if not numeric(f):
            continue
        text = range_text(f)
        assert text.startswith(("(", "[")) and text.endswith("]"), (f.name, text)   # bounded on both sides
        if f.default is not None:
            cls(**{f.name: f.default})


# the values of the issue, each in the table that sets it, and what the one line must say
ABSURD = [
    ("plant", "M_h", "1e-300", "PlantParams.M_h = 1e-300 kg is outside its range [100, 100000]"),
    ("plant", "max_substep", "1e-9", "PlantParams.max_substep = 1e-09 s is outside its range"),
    ("plant", "mu_1_slope", "-1", "PlantParams.mu_1_slope = -1 1/(rad/s) is outside its range [0, 0.001]"),
    ("plant", "I_e", "true", "PlantParams.I_e = True is not a number"),
    ("plant", "max_substep", "0.01", "PlantParams.max_substep = 0.01 s is too long for the input-shaft mode"),
    ("plant", "v_reg", "0.001", "PlantParams: the tire slip mode decays at up to"),
    ("tcu", "P_max", "true", "Calibration.P_max = True is not a number"),
    ("tcu", "lock_cycles", "2.5", "Calibration.lock_cycles = 2.5 must be a whole number"),
    ("tcu", "speed_window", "2.5", "Calibration.speed_window = 2.5 must be a whole number"),
    ("sensors", "teeth_input", "1e12", "SensorParams.teeth_input = 1000000000000.0 1/rev is outside its range"),
    ("sensors", "teeth_input", "10000\n[scenario]\nspeed = 60", "SensorParams.teeth_input = 10000 counts 47"),
    ("scenario", "loop_time", "1e-9", "Scenario.loop_time = 1e-09 s is outside its range [0.001, 0.1]"),
    ("scenario", "duration", "1e300", "Scenario.duration = 1e+300 s is outside its range (0, 3600]"),
    ("scenario", "speed", "1e300", "Scenario.speed = 1e+300 m/s is outside its range [0, 60]"),
    ("scenario", "truth_per_cycle", "1e9", "Scenario.truth_per_cycle = 1000000000.0 is outside its range [1, 64]"),
    ("scenario", "truth_per_cycle", "2.5", "Scenario.truth_per_cycle = 2.5 must be a whole number"),
    ("scenario", "truth", '"no"', "Scenario.truth = 'no' must be true or false"),
]


@pytest.mark.parametrize("table, key, value, says", ABSURD, ids=[f"{k}={v.split()[0]}" for _, k, v, _ in ABSURD])
def test_an_absurd_value_is_refused_in_one_line_before_the_run(tmp_path, capsys, table, key, value, says):
    path = tmp_path / "s.toml"
    path.write_text(f"[{table}]\n{key} = {value}\n")
    log = tmp_path / "never.blf"
    assert main(["simulate", "--scenario", str(path), "--log", str(log)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and says in err[0], err
    assert not log.exists()   # refused before anything was written


def values_for(f):
    """Random values for a field: of its type near and beyond its range, of other types, absurd sizes."""
    absurd = st.sampled_from([0, -1, 1e-300, 1e-9, 1e9, 1e12, 1e300, -1e300, math.inf, math.nan, 2.5])
    other = st.one_of(st.booleans(), st.text(max_size=5), st.none())
    if not numeric(f):
        return st.one_of(other, absurd, st.just(f.default))
    lo, hi = (float(x) for x in range_text(f).strip("([]").split(", "))
    inside = st.floats(lo, hi)
    if kind_of(f) is int:
        inside = st.integers(int(math.ceil(lo)), int(min(hi, 2 ** 40)))
    span = hi - lo
    near = st.floats(lo - 0.1 * span, hi + 0.1 * span, allow_nan=False)
    return st.one_of(inside, inside, near, absurd, other)


def field_and_value(cls):
    return st.sampled_from([f for f in dataclasses.fields(cls)]).flatmap(
        lambda f: st.tuples(st.just(f.name), values_for(f)))


def made(cls, name, value, **others):
    """The set with ``name = value`` (and ``others``), or None when refused (in one line naming the set)."""
    try:
        return cls(**{**others, name: value})
    except ParameterError as exc:
        text = str(exc)
        assert "\n" not in text and (f"{cls.__name__}.{name}" in text or text.startswith(cls.__name__)), text
        return None


def finite(truth):
    return all(np.all(np.isfinite(truth[n])) for n in truth.dtype.names)


SHORT = dict(duration=0.4, t_shift=0.1)   # a short run: the count checks bound the rest


def run_closed_loop(setup):
    """A short closed-loop run of a setup; its counts were checked when the setup was made."""
    sc = setup.scenario
    dt, per, cycles, _ = sc.timing(contract())
    assert cycles <= MAX_CYCLES and cycles * per <= MAX_TRUTH_SAMPLES
    assert setup.plant.tire_rate() / STABLE_STEP <= MAX_SUBSTEPS_PER_SECOND
    short = sc.replace(duration=min(sc.duration, SHORT["duration"]), t_shift=min(sc.t_shift, SHORT["t_shift"]))
    if short.duration <= short.t_shift or round(short.duration / dt) < 1:
        short = short.replace(duration=short.t_shift + dt * 4)
    try:
        result = simulate(make_setup(short, setup.plant, setup.sensors, setup.calibration))
    except ParameterError as exc:   # a rule of the whole setup (e.g. the pulse rate at this speed)
        assert "\n" not in str(exc)
        return
    assert finite(result.truth) and np.all(np.isfinite(result.commands))


# derandomized: the same examples in every run of the suite (no luck); found failures stay found
PROPERTY = settings(max_examples=120, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow])


@pytest.mark.parametrize("cls", [PlantParams, SensorParams, Calibration, Scenario], ids=lambda c: c.__name__)
@PROPERTY
@given(data=st.data())
def test_every_closed_loop_parameter_is_refused_or_runs(cls, data):
    name, value = data.draw(field_and_value(cls))
    params = made(cls, name, value, **(SHORT if cls is Scenario else {}))   # a short scenario around the value
    if params is None:
        return
    sets = {"scenario": Scenario(**SHORT), "plant": None, "sensors": None, "calibration": None}
    key = {PlantParams: "plant", SensorParams: "sensors", Calibration: "calibration", Scenario: "scenario"}[cls]
    sets[key] = params
    try:
        setup = make_setup(sets["scenario"], sets["plant"], sets["sensors"], sets["calibration"])
    except ParameterError as exc:
        assert "\n" not in str(exc)
        return
    run_closed_loop(setup)


@PROPERTY
@given(data=st.data())
def test_every_open_loop_parameter_is_refused_or_runs(data):
    name, value = data.draw(field_and_value(OpenLoopSchedule))
    schedule = made(OpenLoopSchedule, name, value)
    if schedule is None:
        return
    try:
        truth = simulate_open_loop(PlantParams(), schedule, 8.0, 0.5, contract().loop_time, 4)
    except ParameterError as exc:   # refused at the start, e.g. a hold pressure that cannot hold first gear
        assert "\n" not in str(exc)
        return
    assert finite(truth)


@PROPERTY
@given(data=st.data())
def test_every_estimator_parameter_is_refused_or_runs(data):
    name, value = data.draw(field_and_value(EstimatorParams))
    params = made(EstimatorParams, name, value)
    if params is not None:
        est = AccelerationEstimator(params, contract().loop_time)
        t = np.arange(60) * contract().loop_time
        out = [est.update(s) for s in 100 + 5 * t + 0.3 * np.sin(40 * t)]
        assert np.all(np.isfinite(out))


@pytest.fixture(scope="module")
def test_shift(open_loop_shift):
    _, schedule, truth = open_loop_shift
    rows = truth[::4]
    return ShiftRecord(dt=contract().loop_time, w_e=rows["w_e"], w_1=rows["w_1"], w_2=rows["w_2"], w_wf=rows["w_wf"],
                       P_c1=rows["P_c1"], P_c2=rows["P_c2"], T_e=rows["T_e"], t_shift=schedule.t_shift)


@settings(max_examples=20, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_every_nn_parameter_is_refused_or_trains(test_shift, data):
    name, value = data.draw(field_and_value(NNConfig))
    config = made(NNConfig, name, value)
    if config is None:
        return
    nets = TorqueNetworks(config)
    try:
        train(test_shift, nets, epochs=2)
    except ParameterError as exc:   # the test shift's stages as these Checks see them
        assert "\n" not in str(exc)
    est = NNTorqueEstimator(nets, test_shift.dt)
    for k in range(0, len(test_shift.w_1), 10):
        out = est.update(test_shift.w_e[k], test_shift.w_1[k], test_shift.w_2[k], test_shift.w_wf[k],
                         test_shift.P_c1[k], test_shift.P_c2[k], test_shift.T_e[k])
        assert all(np.isfinite(v) for v in out.values() if v is not None)
