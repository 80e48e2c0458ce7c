"""Series of shifts and shift-to-shift adaptation of the fill time (issue 16), in lockstep.

Every series runs N 1-2 upshifts in one CAN session (``tools/series.run_series``):
a test-cell reset (``BenchReset``) puts the plant back in quasi-steady first gear
before each shift while the TCU keeps its adaptation memory.  The TCU learns from
speeds, engine torque and its own commands only (``tcu/adaptation.py``); the tests
compare what it detects with the plant's true fill time and the on-coming
pressure sensor.  Each series is run once per module and shared by its tests.
"""
import json
import math
import os
from importlib import resources

import numpy as np
import pytest

from conftest import assert_every_axis_has_its_unit, assert_one_legend_clear_of_the_axes
from shiftbench.dbc import contract
from shiftbench.dbc.enums import DEFAULT_SENSOR_KIND
from shiftbench.errors import UsageError
from shiftbench.params import ParameterError
from shiftbench.plant import PlantParams
from shiftbench.plant.sensors import SensorParams
from shiftbench.gearbox import load_gearbox
from shiftbench.tcu.adaptation import FILE_FORMAT, Adaptation, Learned, _checksum, load_memory, save_memory
from shiftbench.tcu.calibration import Calibration
from shiftbench.tools.logs.analysis import shift_rows
from shiftbench.tools.cli import main
from shiftbench.tools.logs.reading import read_log
from shiftbench.tools.running.scenario import Scenario, make_setup
from shiftbench.tools.logs.figures import plt
from shiftbench.tools.running.series import run_series, schedule, series_plot

CAL = Calibration()
SIX = load_gearbox("six-speed")
C = contract()
DT = C.loop_time
SHIFTS = 20
#: shifts a scheme may take to reach dip >= 0.8 (issue 16)
CONVERGE = 5
#: detection error (s) the robustness envelope allows: the fill-end fit's error bound that
#: test_fill_end_from_speeds_matches_the_truth_and_the_pressure_sensor asserts (measured at most 19 ms,
#: on the first shift of a +0.1 s series, whose torque phase the late fill spoils)
EPS = 0.020


@pytest.fixture(scope="module")
def series(tmp_path_factory):
    """``series(name, **scenario)``: the result of a lockstep series, run once per module for each name."""
    done = {}
    folder = tmp_path_factory.mktemp("series")

    def run(name, plant=None, sensors=None, calibration=None, adaptation=None, **scenario):
        if name not in done:
            setup = make_setup(Scenario(**scenario), plant, sensors, calibration)
            done[name] = run_series(setup, adaptation, log=folder / f"{name}.blf")
        return done[name]
    return run


def constant(series, strategy, error, adapt):
    shifts = SHIFTS if adapt else 3   # without adaptation every shift of a series is the same one
    return series(f"{strategy}{error:+}{'-adapt' if adapt else ''}", strategy=strategy, fill_time_error=error,
                  shifts=shifts, adapt=adapt)


def column(rows, key):
    return np.array([np.nan if r.get(key) is None else r[key] for r in rows], dtype=float)


CASES = [(s, e) for s in ("scheme1", "scheme2") for e in (0.1, -0.1)]


# ------------------------------------------------------------------------------- constant fill-time error
@pytest.mark.parametrize("strategy, error", CASES)
def test_adaptation_recovers_the_dip_within_5_shifts_and_keeps_it(series, strategy, error):
    rows = constant(series, strategy, error, True).rows
    dip = column(rows, "torque_phase_dip_ratio")
    assert len(rows) == SHIFTS and all(r["complete"] for r in rows)
    first = int(np.flatnonzero(dip >= 0.8)[0]) + 1
    assert first <= CONVERGE, f"dip >= 0.8 first at shift {first}: {np.round(dip, 3)}"
    assert np.all(dip[first - 1:] >= 0.8), f"dip after shift {first}: {np.round(dip[first - 1:], 3)}"


@pytest.mark.parametrize("strategy, error", CASES)
def test_learned_fill_time_is_within_20_ms_of_the_true_one_after_convergence(series, strategy, error):
    rows = constant(series, strategy, error, True).rows
    gap = column(rows, "fill_time_learned")[CONVERGE - 1:] - column(rows, "fill_time_true")[CONVERGE - 1:]
    assert np.all(np.abs(gap) <= 0.020), f"learned - true after shift {CONVERGE} (ms): {np.round(1e3 * gap, 1)}"
    assert all(r["outcome"] == "learned" for r in rows)


NO_ADAPT = [pytest.param(s, e, marks=pytest.mark.xfail(reason=why, strict=True)) if why else (s, e)
            for (s, e), why in zip(CASES, (
                None, "measured: Scheme I at e = -0.1 s keeps dip 0.856 without adaptation (an early fill only "
                      "steepens the torque phase; issue 5: both schemes are above 0.8 at -0.1 s)",
                None, "measured: Scheme II at e = -0.1 s keeps dip 1.001 without adaptation (issue 5)"))]


@pytest.mark.parametrize("strategy, error", NO_ADAPT)
def test_without_adaptation_the_dip_stays_below_one_half(series, strategy, error):
    result = constant(series, strategy, error, False)
    dip = column(result.rows, "torque_phase_dip_ratio")
    assert all(r["fill_time_used"] == CAL.fill_time and r["outcome"] == "frozen" for r in result.rows)
    assert result.adaptation.learned == Learned(CAL.fill_time)
    assert np.all(dip < 0.5), f"dip without adaptation: {np.round(dip, 3)}"


def test_fill_end_from_speeds_matches_the_truth_and_the_pressure_sensor(series):
    """The TCU's detection (speeds, engine torque, its commands) against truth and the pressure it does not use."""
    for strategy, error in CASES:
        rows = constant(series, strategy, error, True).rows
        detected, true = column(rows, "fill_time_detected"), column(rows, "fill_time_true")
        pressure = column(rows, "fill_time_pressure")
        miss = np.round(1e3 * (detected - true), 1)
        assert np.all(np.abs(detected - true) <= EPS), (strategy, error, miss)
        assert np.all(np.abs(detected - true)[CONVERGE - 1:] <= 0.010), (strategy, error, miss)
        # the sensor reads above zero in the first cycle after the true fill end
        assert np.all((pressure > true) & (pressure <= true + DT + 1e-9)), (strategy, error, pressure)


# ------------------------------------------------------------------------------- drifting fill time
@pytest.fixture(scope="module")
def drifting(tmp_path_factory):
    """The README's drift recipe, ``series --scenario examples/drift.toml``: the shipped example itself."""
    from shiftbench.tools.running.scenario import load_setup
    setup = load_setup(resources.files("shiftbench.examples") / "drift.toml")
    return run_series(setup, None, log=tmp_path_factory.mktemp("drift") / "drift.blf")


def test_the_drift_recipe_runs_the_series_it_describes():
    """``series --scenario drift.toml`` with the README's drift ran one shift (the default --shifts 1, issue 20):
    the recipe's file is shipped (shiftbench examples copies it) and holds the 60 shifts and the adaptation."""
    from shiftbench.tools.cli import build_parser
    from shiftbench.tools.running.runargs import setup_from_args
    path = resources.files("shiftbench.examples") / "drift.toml"
    setup = setup_from_args(build_parser("series").parse_args(["series", "--scenario", str(path)]))
    sc = setup.scenario
    assert (sc.shifts, sc.adapt, sc.strategy) == (60, True, "hybrid")
    assert setup.plant.for_shift(0).dt_c2 == 0.30 and setup.plant.for_shift(59).dt_c2 == pytest.approx(0.45)


def test_drifting_fill_time_is_tracked_within_30_ms_after_5_shifts(drifting):
    rows = drifting.rows
    true = column(rows, "fill_time_true")
    assert true[0] == pytest.approx(0.30) and true[-1] == pytest.approx(0.45)
    lag = column(rows, "fill_time_used")[CONVERGE:] - true[CONVERGE:]
    assert np.all(np.abs(lag) <= 0.030), f"fill time used - true (ms): {np.round(1e3 * lag, 1)}"


def test_the_hybrid_with_adaptation_keeps_its_dip_through_the_drift(drifting):
    dip = column(drifting.rows, "torque_phase_dip_ratio")
    assert len(dip) == 60 and np.all(dip >= 0.8), f"dip: min {np.nanmin(dip):.3f} at shift {np.nanargmin(dip) + 1}"


def test_the_learned_friction_follows_a_wearing_on_coming_clutch(series):
    """mu_2 falls by 0.003 per shift (1.8 % of mu_2 per shift): the friction factor follows with the law's lag."""
    rows = series("wear", plant=PlantParams(mu_2_drift=-0.003), strategy="scheme2", shifts=6, adapt=True).rows
    learned, true = column(rows, "friction_learned"), column(rows, "friction_true")
    d = true[0] - true[1]
    assert np.all(np.diff(learned) < 0)
    # lag d (1 - gamma) / gamma plus the fit's friction bias (measured +0.009 to +0.019)
    lag = learned[2:] - true[2:]
    assert np.all((lag > 0) & (lag <= d * (1 - CAL.adapt_gain) / CAL.adapt_gain + 0.025)), np.round(lag, 4)
    assert np.all(column(rows, "torque_phase_dip_ratio") >= 0.8)


# ------------------------------------------------------------------------------- robustness
def envelope(rows, e0):
    """The bound the learning law guarantees (tcu/adaptation.py): |x_n - t_f| <= (1 - gamma)^k |e_0| + EPS,
    k the shifts learned so far, while the detection error stays within EPS."""
    k = np.cumsum([r["outcome"] == "learned" for r in rows])
    return (1.0 - CAL.adapt_gain) ** k * abs(e0) + EPS


@pytest.mark.parametrize("seed", (1, 2, 3))
def test_edge_time_sensors_with_pitch_errors_and_jitter_never_diverge(series, seed):
    sensors = SensorParams(pitch_error=0.01, jitter=5e-6, seed=seed)
    rows = series(f"edge-{seed}", sensors=sensors, strategy="scheme2", fill_time_error=0.1, shifts=10,
                  adapt=True).rows
    learned, true = column(rows, "fill_time_learned"), column(rows, "fill_time_true")
    steps = np.diff(np.concatenate([[CAL.fill_time], learned]))
    assert np.all(np.abs(steps) <= CAL.adapt_step + 1e-12)
    assert np.all(np.abs(learned - true) <= envelope(rows, 0.1)), np.round(1e3 * (learned - true), 1)
    assert sum(r["outcome"] == "learned" for r in rows) >= 8   # they do learn: few refused as implausible


@pytest.mark.parametrize("seed", (1, 2, 3))
def test_noisy_speed_sensors_are_refused_and_leave_the_memory_alone(series, seed):
    """Example 5.1's speed noise integrates to 10-30 N m on the observer: every shift is implausible."""
    sensors = SensorParams(kind="noisy-speed", seed=seed)
    result = series(f"noisy-{seed}", sensors=sensors, calibration=Calibration.for_kind("noisy-speed"),
                    strategy="scheme2", fill_time_error=0.1, shifts=3, adapt=True)
    assert [r["outcome"] for r in result.rows] == ["implausible"] * 3
    assert "noise" in result.adaptation.estimate.problem
    assert result.adaptation.learned == Learned(CAL.fill_time)


@pytest.fixture(scope="module")
def aborted(series):
    """Shift 3 of 5 cannot fill before the supervisor's time-out (2 s fill, 1.8 s time-out): it aborts."""
    return series("abort", plant=PlantParams(dt_c2_shifts=(0.4, 0.4, 2.0, 0.4, 0.4)),
                  calibration=Calibration(shift_timeout=1.8), strategy="scheme2", shifts=5, adapt=True)


def test_an_aborted_shift_leaves_the_memory_unchanged(aborted):
    rows = aborted.rows
    assert [r["outcome"] for r in rows] == ["learned", "learned", "aborted", "learned", "learned"]
    assert rows[2]["fill_time_learned"] == rows[1]["fill_time_learned"] == rows[3]["fill_time_used"]
    assert aborted.adaptation.learned.shifts == 4
    # and the series goes on learning after it
    assert rows[4]["fill_time_learned"] > rows[2]["fill_time_learned"]


def test_a_series_injects_its_faults_as_simulate_does(tmp_path):
    """``series --faults FILE`` ran without them in one process (only a bench of processes injected them)."""
    from shiftbench.tools.faults.layer import FaultPlan, annotations
    k = schedule(Scenario(), C)[0].at_cycle
    plan = FaultPlan.from_mapping({"seed": 1, "lost": {"kind": "drop", "message": "TcuPressureCmd",
                                                      "start": k * DT, "stop": (k + 3) * DT}})
    result = run_series(make_setup(Scenario(shifts=1), faults=plan), log=tmp_path / "s.blf")
    assert result.plant_summary.missed_cycles == [k, k + 1, k + 2]
    assert [(row[2], row[3]) for row in annotations(read_log(tmp_path / "s.blf"))] == [
        (C.spec("TcuPressureCmd").frame_id, cycle) for cycle in (k, k + 1, k + 2)]


#: shift 2's request cycle of a default 3-shift series (K = 162 cycles per shift, the request 31 after the reset)
SHIFT_2 = schedule(Scenario(shifts=3), C)[2].at_cycle


@pytest.mark.parametrize("lost, message", [
    ("commands", "TcuPressureCmd"),              # the plant runs them on its last command (Held)
    ("sensors", C.sensor_frames(DEFAULT_SENSOR_KIND)[1]),   # the TCU answers with stand-ins for a pick-up
])
def test_a_shift_with_missed_cycles_is_not_learned_from(lost, message):
    """The first 3 cycles of shift 2 missed: the commands lost on the bus (so the plant runs them on the
    pre-shift command: the same condition as late commands in real time, said the same way by its
    PlantCommandState), or a speed-sensor frame lost (the TCU's angles stand in).  Before, shift 2 was
    learned from (the commands lost: detected 0.430 s against a true 0.400 s, 0.401 s without the loss;
    learned 0.3855 s instead of 0.3710 s).  Now: outcome MISSED, the memory as shift 1 left it, shift 3
    learned again."""
    from shiftbench.tools.faults.layer import FaultPlan
    plan = FaultPlan.from_mapping({"seed": 1, "missed": {"kind": "drop", "message": message,
                                                         "start": SHIFT_2 * DT, "stop": (SHIFT_2 + 3) * DT}})
    result = run_series(make_setup(Scenario(strategy="scheme2", fill_time_error=0.1, shifts=3, adapt=True),
                                   faults=plan))
    rows = result.rows
    assert [r["outcome"] for r in rows] == ["learned", "missed", "learned"], rows
    assert rows[1]["fill_time_learned"] == rows[0]["fill_time_learned"] == rows[2]["fill_time_used"]
    assert rows[1]["fill_time_detected"] is None
    assert result.adaptation.learned.shifts == 2
    assert rows[2]["fill_time_learned"] > rows[1]["fill_time_learned"]
    if lost == "commands":   # the faults acted: three cycles without a command
        assert result.plant_summary.missed_cycles == [SHIFT_2, SHIFT_2 + 1, SHIFT_2 + 2]


def test_analyze_finds_every_shift_of_a_series_log_also_after_an_abort(aborted):
    decoded = read_log(aborted.log)
    found = shift_rows(decoded, "abort")
    assert len(found) == 5
    assert [r["complete"] for r in found] == [r["complete"] for r in aborted.rows] == [True, True, False, True, True]
    for mine, theirs in zip(aborted.rows, found):
        if mine["complete"]:   # the log's truth is at its DBC resolution, the run's at full precision
            assert theirs["torque_phase_dip_ratio"] == pytest.approx(mine["torque_phase_dip_ratio"], abs=2e-3)
    # the adaptation is on a status frame every cycle and in the TCU's provenance
    assert decoded.messages["TcuAdaptation"]["_t"].size == decoded.messages["TcuStatus"]["_t"].size
    described = decoded.provenance["tcu"][-1]["adaptation"]
    assert described["enabled"] is True and described["memory"]["C2"]["fill_time"] == CAL.fill_time


def test_rows_from_the_log_are_the_rows_of_the_run(aborted):
    from shiftbench.tools.running.series import rows_from_log
    again = rows_from_log(read_log(aborted.log))
    assert [r["outcome"] for r in again] == [r["outcome"] for r in aborted.rows]
    for key in ("fill_time_used", "fill_time_detected", "fill_time_learned", "fill_time_true"):
        assert column(again, key) == pytest.approx(column(aborted.rows, key), abs=1e-4, nan_ok=True), key


# ------------------------------------------------------------------------------- schedule and drift parameters
def test_the_schedule_resets_before_every_shift_but_the_first():
    sc = Scenario(shifts=3)
    _, _, K, k_shift = sc.timing(C)
    assert [(e.kind, e.at_cycle, e.shift) for e in schedule(sc, C)] == [
        ("request", k_shift, 0), ("reset", K, 1), ("request", K + k_shift, 1), ("reset", 2 * K, 2),
        ("request", 2 * K + k_shift, 2)]


def test_plant_drift_per_shift_and_lists():
    p = PlantParams(dt_c2=0.3, dt_c2_drift=0.01, mu_2_drift=-0.001)
    assert p.for_shift(0) == p
    assert p.for_shift(5).dt_c2 == pytest.approx(0.35) and p.for_shift(5).mu_2_static == pytest.approx(
        p.mu_2_static - 0.005)
    listed = PlantParams(dt_c2_shifts=(0.3, 0.5))
    assert listed.for_shift(1).dt_c2 == 0.5
    with pytest.raises(ParameterError, match="no value for shift 3"):
        listed.for_shift(2)
    with pytest.raises(ParameterError, match="both dt_c2_drift and dt_c2_shifts"):
        PlantParams(dt_c2_drift=0.01, dt_c2_shifts=(0.3,))
    with pytest.raises(ParameterError, match="shift 101"):
        PlantParams(dt_c2=0.3, dt_c2_drift=-0.01).for_shift(100)


# ------------------------------------------------------------------------------- the adaptation file
def test_the_adaptation_file_round_trips(tmp_path):
    path = tmp_path / "adapt.json"
    memory = {"C2": Learned(0.3712345678901, 1.0321, 7)}
    save_memory(path, memory, CAL)
    loaded, why, writable = load_memory(path, CAL)
    assert (loaded, why, writable) == (memory, None, True)
    adaptation = Adaptation.from_file(CAL, DT, True, path)
    assert adaptation.note is None and adaptation.calibration().fill_time == 0.3712345678901
    assert adaptation.describe()["memory"]["C2"] == {"fill_time": 0.3712345678901, "friction": 1.0321, "shifts": 7}


def _refusal(path):
    adaptation = Adaptation.from_file(CAL, DT, True, path)
    assert adaptation.learned == Learned(CAL.fill_time) and adaptation.calibration() == CAL
    return adaptation


@pytest.mark.parametrize("change, says, writable", [
    (lambda doc: doc["elements"]["C2"].update(fill_time=0.35), "corrupt: its checksum", True),
    (lambda doc: doc.update(version=99), "foreign: format version 99", True),
    (lambda doc: doc.update(format="other"), "not a shiftbench adaptation file", False),
])
def test_a_corrupt_or_foreign_file_is_refused_and_the_tcu_starts_from_its_calibration(tmp_path, change, says,
                                                                                       writable):
    path = tmp_path / "adapt.json"
    save_memory(path, {"C2": Learned(0.37, 1.0, 3)}, CAL)
    doc = json.loads(path.read_text())
    change(doc)
    path.write_text(json.dumps(doc))
    adaptation = _refusal(path)
    assert says in adaptation.note and "\n" not in adaptation.note
    assert adaptation.writable is writable


def test_a_file_learned_with_another_calibration_or_not_json_is_refused(tmp_path):
    path = tmp_path / "adapt.json"
    save_memory(path, {"C2": Learned(0.37, 1.0, 3)}, CAL.replace(fill_time=0.31))
    assert "another calibration" in _refusal(path).note
    path.write_bytes(b"\x00\xff not json")
    assert "not a shiftbench adaptation file" in _refusal(path).note


def test_a_version_1_file_is_read_as_the_two_speeds_c2_and_is_foreign_to_another_gearbox(tmp_path):
    """Format version 1 held one cell, the 1-2 shift; the memory is per element now (version 2)."""
    path = tmp_path / "adapt.json"
    body = {"format": FILE_FORMAT, "version": 1, "calibration_sha256": CAL.summary()["sha256"],
            "shifts": {"1-2": {"fill_time": 0.37, "friction": 1.02, "shifts": 3}}}
    path.write_text(json.dumps({**body, "checksum": _checksum(body)}))
    two = Adaptation.from_file(CAL, DT, True, path)
    assert two.note is None and two.memory == {"C2": Learned(0.37, 1.02, 3)}
    assert two.calibration() == CAL.replace(fill_time=0.37, mu_2=CAL.mu_2 * 1.02)
    six = Adaptation.from_file(CAL, DT, True, path, gearbox=SIX)
    assert "foreign: format version 1 holds the two-speed's 1-2 shift" in six.note and "\n" not in six.note
    assert six.memory == {"C": Learned(0.25)} and six.writable   # the six-speed's 1-2 on-coming, as calibrated
    assert six.save().endswith("C fill time 0.2500 s, friction x1.000, 0 shifts learned")
    doc = json.loads(path.read_text())
    assert (doc["version"], doc["gearbox"], list(doc["elements"])) == (2, "six-speed", ["C"])
    # a version-2 file of one gearbox is foreign to another; an element the gearbox lacks is refused
    assert "learned on gearbox 'six-speed', this TCU runs 'two-speed'" in _refusal(path).note
    save_memory(path, {"C2": Learned(0.3), "X": Learned(0.3)}, CAL)
    assert "foreign: gearbox 'two-speed' has no element 'X'" in _refusal(path).note


def test_series_cli_reads_and_writes_the_memory_and_refuses_a_bad_file_in_one_line(tmp_path, capsys):
    memory = tmp_path / "adapt.json"
    base = ["series", "--shifts", "1", "--strategy", "scheme2", "--fill-time-error", "0.1", "--adapt",
            "--adaptation", str(memory), "--log", str(tmp_path / "s.blf"), "--figure", str(tmp_path / "s.png")]
    assert main(base) == 0
    first = json.loads(memory.read_text())["elements"]["C2"]
    capsys.readouterr()
    assert first["shifts"] == 1 and CAL.fill_time < first["fill_time"] < 0.4
    assert main(base + ["--json"]) == 0
    assert json.loads(capsys.readouterr().out)["rows"][0]["fill_time_used"] == pytest.approx(first["fill_time"])
    second = json.loads(memory.read_text())["elements"]["C2"]
    assert second["shifts"] == 2 and first["fill_time"] < second["fill_time"] < 0.4
    memory.write_text(memory.read_text().replace('"shifts": 2', '"shifts": 3'))
    capsys.readouterr()
    assert main(base) == 0
    out = capsys.readouterr().out
    refused = [line for line in out.splitlines() if "refused" in line]
    assert len(refused) == 1 and "corrupt" in refused[0] and "Traceback" not in out
    assert json.loads(memory.read_text())["elements"]["C2"]["shifts"] == 1   # started afresh from the calibration
    assert (tmp_path / "s.png").stat().st_size > 0


def test_the_series_figure_has_one_legend_clear_of_its_panels_and_units_on_its_axes():
    """The dip legend sat on the 0.8 line and the dip ratio had no unit (docs/figures/series-*.png)."""
    rows = [{"shift": k, "torque_phase_dip_ratio": dip, "fill_time_true": 0.4, "fill_time_used": used,
             "fill_time_detected": 0.39, "fill_time_pressure": None}
            for k, (dip, used) in enumerate(((0.45, 0.3), (1.06, 0.34), (0.81, 0.37)), 1)]
    fig = series_plot(rows, "scheme2, fill-time error +0.1 s, adaptation on")
    legend = assert_one_legend_clear_of_the_axes(fig)
    assert [t.get_text() for t in legend.get_texts()][:2] == ["torque-phase dip ratio", "dip ratio 0.8"]
    assert_every_axis_has_its_unit(fig)
    assert [ax.get_ylabel() for ax in fig.axes] == ["dip ratio min a / a_post (-)", "fill time (ms)"]
    plt.close(fig)


def test_adaptation_file_without_adapt_is_a_usage_error(tmp_path, capsys):
    assert main(["series", "--shifts", "1", "--adaptation", str(tmp_path / "a.json"),
                 "--log", str(tmp_path / "s.blf")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "needs --adapt" in err[0]


def _series_cli(tmp_path, memory):
    return ["series", "--shifts", "1", "--strategy", "scheme2", "--fill-time-error", "0.1", "--adapt",
            "--adaptation", str(memory), "--log", str(tmp_path / "s.blf"), "--figure", ""]


def test_a_file_with_an_infinite_number_is_refused_as_corrupt(tmp_path, capsys):
    """"shifts": Infinity (a correct checksum over it) gave an OverflowError traceback."""
    memory = tmp_path / "adapt.json"
    save_memory(memory, {"C2": Learned(0.37, 1.0, 3)}, CAL)
    doc = json.loads(memory.read_text())
    doc["elements"]["C2"]["shifts"] = math.inf
    doc["checksum"] = _checksum({k: v for k, v in doc.items() if k != "checksum"})
    memory.write_text(json.dumps(doc))
    assert "Infinity" in memory.read_text()
    assert main(_series_cli(tmp_path, memory)) == 0
    out, err = capsys.readouterr()
    refused = [line for line in out.splitlines() if "refused" in line]
    assert len(refused) == 1 and "corrupt: no valid element values" in refused[0] and not err
    assert json.loads(memory.read_text())["elements"]["C2"]["shifts"] == 1   # learned afresh, written back


def test_an_adaptation_file_that_cannot_be_written_back_is_refused_before_the_run(tmp_path, capsys):
    """A missing folder was found only after the whole run, and the learned memory was lost."""
    log = tmp_path / "s.blf"
    for memory, says in ((tmp_path / "nowhere" / "adapt.json", "no such directory"),
                         (tmp_path, "is a directory")):
        assert main(_series_cli(tmp_path, memory)) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("shiftbench series: error: --adaptation") and says in err[0], err
        assert not log.exists()   # refused before the run


def test_a_folder_gone_by_the_end_is_one_line_with_the_learned_values(tmp_path):
    folder = tmp_path / "memory"
    folder.mkdir()
    adaptation = Adaptation.from_file(CAL, DT, True, folder / "adapt.json")
    adaptation.memory["C2"] = Learned(0.3456, 1.01, 4)
    folder.rmdir()
    with pytest.raises(UsageError, match=r"adaptation not written to .*: C2 fill time 0\.3456 s, friction x1\.010, "
                                         r"4 shifts learned"):
        adaptation.save()


def test_an_adaptation_file_named_by_a_link_is_written_through_it(tmp_path, capsys):
    """The symbolic link was replaced by a plain file."""
    target, link = tmp_path / "store" / "adapt.json", tmp_path / "adapt.json"
    target.parent.mkdir()
    link.symlink_to(target)
    assert main(_series_cli(tmp_path, link)) == 0
    assert link.is_symlink() and os.readlink(link) == str(target)
    assert json.loads(target.read_text())["elements"]["C2"]["shifts"] == 1


# ------------------------------------------------------------------------------- over a bench of processes
def test_a_real_time_bench_series_runs_and_adapts(tmp_path, capsys):
    """Real time on the loopback hub: no deadline counts; the TCU learned what it reported, towards the truth."""
    memory = tmp_path / "adapt.json"
    main(["series", "--bench", "--mode", "realtime", "--shifts", "2", "--strategy", "scheme2",
          "--fill-time-error", "0.1", "--adapt", "--adaptation", str(memory), "--log", str(tmp_path / "rt.blf"),
          "--figure", "", "--json"])
    captured = capsys.readouterr()
    doc = json.loads(captured.out)
    rows, saved = doc["rows"], json.loads(memory.read_text())["elements"]["C2"]
    assert [r["shift"] for r in rows] == [1, 2]
    assert saved["fill_time"] == pytest.approx(rows[-1]["fill_time_learned"], abs=1e-4)
    assert saved["shifts"] == sum(r["outcome"] == "learned" for r in rows)
    assert rows[0]["fill_time_used"] == CAL.fill_time
    # towards the truth: a shift is learned from only when no cycle of it was missed (a stall of a loaded
    # machine around a fill end, the plant running on the previous command, is outcome "missed")
    assert all(r["outcome"] in ("learned", "missed") for r in rows), rows
    for r in rows:
        if r["outcome"] == "learned":
            assert r["fill_time_used"] < r["fill_time_learned"] <= 0.4 + EPS, captured.err


@pytest.mark.parametrize("kind", ["edge-time", "pulse-count"])
def test_a_test_cell_reset_is_not_a_fault(series, kind):
    """A clean series leaves the TCU's fault memory empty: the reset steps the shaft speeds at once, and a
    speed measured over the cycle of the step (edge periods, pulse counts) straddles it, so it is no
    reference for the speed-jump monitor (it was an implausible-w_1 entry at every reset)."""
    if kind == DEFAULT_SENSOR_KIND:
        result = constant(series, "scheme2", 0.1, True)
    else:
        result = series(f"clean-{kind}", strategy="scheme2", fill_time_error=0.1, shifts=3, adapt=True,
                        sensors=SensorParams(kind=kind), calibration=Calibration.for_kind(kind))
    assert all(r["complete"] for r in result.rows)
    assert result.tcu_summary.faults == {}


# ------------------------------------------------------------------------------- the six-speed's other shift types
def learns_its_on_coming(result, element, nominal, error):
    """Every shift of ``result`` learned from, each detection within EPS of the truth (``nominal + error``), the
    on-coming's pressure sensor above zero in the first cycle after it, and after 5 shifts ``element``'s cell at
    least 60 ms towards the truth and within EPS of it."""
    rows, true = result.rows, nominal + error
    assert [r["outcome"] for r in rows] == ["learned"] * 5, rows
    assert column(rows, "fill_time_true") == pytest.approx([true] * 5)
    detected = column(rows, "fill_time_detected")
    assert np.all(np.abs(detected - true) <= EPS), detected
    pressure = column(rows, "fill_time_pressure")
    assert np.all((pressure > true) & (pressure <= true + DT)), pressure
    # each shift fills for what the one before it learned
    assert column(rows, "fill_time_used")[1:] == pytest.approx(column(rows, "fill_time_learned")[:-1], abs=1e-6)
    cell = result.adaptation.memory[element]
    assert cell.shifts == 5
    assert math.copysign(1.0, error) * (cell.fill_time - nominal) >= 0.06 and abs(cell.fill_time - true) <= EPS, cell


@pytest.mark.parametrize("pedal, error", [(0.8, 0.08), (0.8, -0.08), (0.0, 0.08), (0.0, -0.08)])
def test_a_downshift_series_learns_its_on_coming_elements_fill_time(series, pedal, error):
    """The six-speed's 3-2, power-on (pedal 0.8) and coast (pedal 0), onto brake C (0.25 s as calibrated) filling
    80 ms late or early in the plant.  Downshifts were refused as implausible; now every one is learned from
    (measured after 5 shifts: learned 0.3412 / 0.1835 s power-on, 0.3284 / 0.1723 s coast; the power-on
    detections lie 0-18 ms late, the coast ones within 6 ms)."""
    result = series(f"six-3-2-{pedal}{error:+}", gearbox="six-speed", shift="3-2", pedal=pedal, speed=12.0,
                    fill_time_error=error, shifts=5, adapt=True)
    assert set(result.adaptation.memory) == {"C"}
    learns_its_on_coming(result, "C", 0.25, error)


@pytest.mark.parametrize("error", [
    pytest.param(0.08, marks=pytest.mark.xfail(strict=True, reason=(
        "measured: the coast 2-3 onto B filling 80 ms late is detected 3-22 ms early (0.277, 0.263, 0.259, 0.258, "
        "0.261 s for 0.28 s) with a friction factor falling to 0.89, the fill end falling in the off-going's release "
        "(before it, at -80 ms, within 4 ms); B learns 0.2587 s after 5 shifts, 21 ms short")), id="late"),
    pytest.param(-0.08, id="early"),
])
def test_a_coast_upshift_series_learns_its_on_coming_elements_fill_time(series, error):
    """The six-speed's coast 2-3 onto clutch B (0.20 s as calibrated) filling 80 ms late or early in the plant
    (early: detected 2-4 ms early, learned 0.1187 s for 0.12 s)."""
    result = series(f"six-2-3-coast{error:+}", gearbox="six-speed", shift="2-3", pedal=0.0, speed=10.0,
                    fill_time_error=error, shifts=5, adapt=True)
    learns_its_on_coming(result, "B", 0.20, error)
