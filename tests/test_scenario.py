"""One owner per parameter (docs/parameters.md) and provenance inside every log (docs/contract.md)."""
import json
import subprocess
import sys

import can
import numpy as np
import pytest
from conftest import cli_in_a_fresh_interpreter

from shiftbench.dbc import contract
from shiftbench.errors import ParameterError
from shiftbench.plant import PlantParams
from shiftbench.tcu.calibration import Calibration
from shiftbench.tools.logs.analysis import plant_ratios, run_description, shift_rows
from shiftbench.tools.cli import main
from shiftbench.tools.logs.reading import read_log
from shiftbench.tools.logs.metrics import shift_metrics
from shiftbench.tools.running.scenario import Scenario, load_setup, make_setup, true_fill_time
from shiftbench.tools.running.simulation import simulate

CLI = [sys.executable, "-m", "shiftbench.tools.cli"]
CAL = Calibration()
DURATION = 2.2     # the slowest of these shifts locks 1.3 s after the 0.5 s request; t_lock + 0.4 s fits


def measured_fill_time(truth):
    """The on-coming fill time the plant ran with: first fill command to filled, from the truth frames."""
    t, phase = truth["t"], truth["fill_phase"]
    start, end = t[np.flatnonzero(phase >= 1)[0]], t[np.flatnonzero(phase >= 2)[0]]
    # fill_phase is sampled every truth interval: the fill starts in the interval before its first sample
    return end - start


def write(path, text):
    path.write_text(text)
    return path


def test_the_true_fill_time_is_the_calibrations_plus_the_error():
    assert true_fill_time(PlantParams(), CAL, 0.1).dt_c2 == pytest.approx(CAL.fill_time + 0.1)
    assert true_fill_time(PlantParams(), CAL, None).dt_c2 == CAL.fill_time
    assert true_fill_time(PlantParams(dt_c2=0.2), CAL, None).dt_c2 == 0.2       # e = 0.2 - 0.3
    assert true_fill_time(PlantParams(), Calibration(fill_time=0.35), None).dt_c2 == 0.35
    with pytest.raises(ParameterError, match="sets both the plant's fill time"):
        true_fill_time(PlantParams(dt_c2=0.2), CAL, 0.1)
    with pytest.raises(ParameterError, match=r"fill-time error -5 s makes the true fill time negative"):
        true_fill_time(PlantParams(), CAL, -5.0)
    assert make_setup(plant=PlantParams(dt_c2=0.2)).fill_time_error == pytest.approx(-0.1)


@pytest.mark.parametrize("case", ["error", "plant"])
def test_simulate_runs_with_the_fill_time_it_was_given(tmp_path, case):
    """simulate used to overwrite a [plant] dt_c2 with calibration + error (0.3 s whatever was asked)."""
    if case == "plant":
        scenario = write(tmp_path / "s.toml", f"[scenario]\nduration = {DURATION}\n[plant]\ndt_c2 = 0.2\n")
        setup, want = load_setup(scenario), 0.2
    else:
        setup, want = load_setup(None, duration=DURATION, fill_time_error=0.1), CAL.fill_time + 0.1
    result = simulate(setup)
    dt = contract().truth_sample_time
    assert abs(measured_fill_time(result.truth) - want) <= dt + 1e-9
    assert result.setup.fill_time_error == pytest.approx(want - CAL.fill_time)


@pytest.mark.parametrize("case", ["error", "plant"])
def test_a_lockstep_bench_runs_with_the_fill_time_it_was_given(tmp_path, case):
    """bench (starting its own hub) forwards the scenario to both children: it runs what simulate runs,
    bit for bit, with the fill time it was given."""
    log = tmp_path / "bench.blf"
    calibration = write(tmp_path / "cal.toml", "[tcu]\nP_fill = 42.0\n")
    if case == "plant":
        scenario = write(tmp_path / "s.toml", "[plant]\ndt_c2 = 0.2\n")
        args, want = ["--scenario", str(scenario)], 0.2
        setup = load_setup(scenario, duration=DURATION, calibration_file=calibration)
    else:
        args, want = ["--fill-time-error", "0.1"], CAL.fill_time + 0.1
        setup = load_setup(None, duration=DURATION, fill_time_error=0.1, calibration_file=calibration)
    args += ["--calibration", str(calibration)]
    proc = subprocess.run(CLI + ["bench", "--log", str(log), "--duration", str(DURATION), *args],
                          capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    decoded = read_log(log)
    assert abs(measured_fill_time(decoded.truth) - want) <= decoded.truth_dt + 1e-9
    description = run_description(decoded)
    assert description["fill_time_error"] == pytest.approx(want - CAL.fill_time)
    assert description["tcu"]["Calibration"]["set"] == {"P_fill": 42.0}      # the TCU child got it too
    alone = read_log(simulate(setup, log=tmp_path / "simulate.blf").log).truth
    assert alone.dtype == decoded.truth.dtype and len(alone) == len(decoded.truth)
    for name in alone.dtype.names:
        assert np.array_equal(alone[name], decoded.truth[name], equal_nan=True), name


def test_a_run_that_cannot_shift_within_its_duration_is_refused_before_it_starts(tmp_path):
    """--fill-time-error 5 ran, found no shift and overwrote simulate.blf (issue 20).  The limit comes from the
    run: the fill (request 0.5 s + true fill time 0.3 + 5 s) must end 0.4 s (the metrics' t_lock + 0.4 s)
    before the duration (2.6 s) does; every command that runs a plant refuses it, before any log is opened."""
    log = tmp_path / "old.blf"
    log.write_bytes(b"a log from before")
    series = write(tmp_path / "series.toml", "[plant]\ndt_c2_shifts = [0.3, 2.0, 0.3]\n")
    argvs = [[command, "--fill-time-error", "5", "--log", str(log)] for command in ("simulate", "bench", "plant")]
    argvs += [["series", "--shifts", "3", "--scenario", str(series), "--log", str(log), "--figure", ""],
              ["simulate", "--duration", "1.1", "--log", str(log)],
              ["simulate", "--t-shift", "2.0", "--fill-time-error", "0.1", "--log", str(log)]]
    says = ["filled at 5.8 s", "filled at 5.8 s", "filled at 5.8 s", "shift 2 of the series: the on-coming clutch is "
            "filled at 2.5 s", "filled at 0.8 s", "filled at 2.4 s"]
    limits = ["at least 6.2 s or a fill-time error of at most +1.4 s"] * 3 + [
        "at least 2.9 s", "at least 1.2 s", "at least 2.8 s or a fill-time error of at most -0.1 s"]
    for argv, said, limit, (code, out, err) in zip(argvs, says, limits, cli_in_a_fresh_interpreter(argvs)):
        lines = err.strip().splitlines()
        assert code == 2 and len(lines) == 1 and said in lines[0] and lines[0].endswith(limit), (argv, err)
        assert "within duration" in lines[0] and not out.strip(), (argv, out)
    assert log.read_bytes() == b"a log from before"
    # at the limit the run starts (and ends without a complete shift: the lock needs time after the fill)
    assert main(["simulate", "--fill-time-error", "1.4", "--log", str(log)]) == 1


def test_setting_the_fill_time_twice_is_refused_with_one_line(tmp_path, capsys):
    scenario = write(tmp_path / "s.toml", "[plant]\ndt_c2 = 0.2\n")
    assert main(["simulate", "--scenario", str(scenario), "--fill-time-error", "0.1", "--log",
                 str(tmp_path / "x.blf")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "sets both the plant's fill time (dt_c2 = 0.2 s) and a fill-time error" in err[0]


@pytest.mark.parametrize("text, says", [
    ("[simulat]\nstrategy = 'scheme1'\n", "unknown table(s) [simulat]"),
    ("[scenario]\nstrategi = 'scheme1'\n", "unknown parameter(s) strategi"),
    ("[plant]\nI_e = true\n", "PlantParams.I_e = True is not a number"),
    ("[scenario]\ntruth = 'no'\n", "Scenario.truth = 'no' must be true or false"),
    ("[tcu]\nlock_cycles = 2.5\n", "Calibration.lock_cycles = 2.5 must be a whole number"),
])
def test_a_bad_scenario_file_is_refused_naming_what_is_wrong(tmp_path, capsys, text, says):
    scenario = write(tmp_path / "s.toml", text)
    assert main(["simulate", "--scenario", str(scenario), "--log", str(tmp_path / "x.blf")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and says in err[0], err


@pytest.fixture(scope="module")
def scenario_log(tmp_path_factory):
    """simulate --scenario S.toml --log run.blf, with a fill-time error and a changed calibration."""
    d = tmp_path_factory.mktemp("prov")
    scenario = write(d / "S.toml", f"[scenario]\nstrategy = 'scheme2'\nfill_time_error = 0.05\nduration = {DURATION}\n"
                                   "[tcu]\nP_fill = 42.0\n[sensors]\nseed = 7\n")
    log = d / "run.blf"
    assert main(["simulate", "--scenario", str(scenario), "--log", str(log)]) == 0
    return d, log


@pytest.mark.parametrize("suffix", [".asc", ".trc", ".csv", ".log"])
def test_provenance_survives_conversion_to_every_format(scenario_log, suffix, capsys):
    """BLF -> ASC/TRC/CSV/candump with python-can: analyze of the copy says what produced it."""
    d, log = scenario_log
    copy = d / f"run.blf{suffix}"
    with can.LogReader(str(log)) as reader, can.Logger(str(copy)) as writer:
        for msg in reader:
            writer.on_message_received(msg)
    capsys.readouterr()
    assert main(["analyze", str(copy), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    prov = out["provenance"][str(copy)]
    assert prov == run_description(read_log(log))
    assert prov["fill_time_error"] == pytest.approx(0.05)
    assert prov["shiftbench"] == __import__("shiftbench").__version__
    assert prov["scenario"]["strategy"] == "scheme2"
    assert prov["tcu"]["Calibration"]["set"] == {"P_fill": 42.0}
    assert prov["plant"]["SensorParams"]["set"] == {"seed": 7}
    assert prov["plant"]["PlantParams"]["set"] == {"dt_c2": pytest.approx(CAL.fill_time + 0.05)}
    assert main(["analyze", str(copy)]) == 0
    text = capsys.readouterr().out
    assert f"shiftbench {prov['shiftbench']}" in text and "fill-time error +0.05 s" in text


def test_the_tcus_first_command_is_not_queued_behind_its_provenance(scenario_log):
    """The plant sends its provenance before the sensors of cycle 0, the TCU right after its first command:
    a real-time plant waits one cycle for that command, which ~40 provenance frames in front of it had
    made late in every real-time run (the plant reported cycle 0 as a deadline miss)."""
    _, log = scenario_log
    ids = {contract().spec(n).frame_id: n for n in ("PlantProvenance", "TcuProvenance", "TcuPressureCmd")}
    with can.LogReader(str(log)) as reader:
        order = [ids[m.arbitration_id] for m in reader if m.arbitration_id in ids]
    first_command, first_tcu = order.index("TcuPressureCmd"), order.index("TcuProvenance")
    assert order.index("PlantProvenance") < first_command < first_tcu
    assert set(order[first_tcu:first_tcu + 20]) == {"TcuProvenance"}     # one burst, once


def _without(log, names, out):
    """A copy of ``log`` without the frames of the messages ``names`` (an older or foreign log)."""
    ids = {contract().spec(n).frame_id for n in names}
    with can.LogReader(str(log)) as reader, can.Logger(str(out)) as writer:
        for msg in reader:
            if msg.arbitration_id not in ids:
                writer.on_message_received(msg)
    return out


def test_a_log_without_provenance_still_analyses(scenario_log):
    d, log = scenario_log
    bare = read_log(_without(log, ("BenchProvenance", "PlantProvenance", "TcuProvenance"), d / "bare.blf"))
    assert run_description(bare) is None
    full = read_log(log)
    # ratios measured from the logged speeds (0.02 rad/s resolution): 3e-7 and 1.2e-6 off
    assert plant_ratios(bare) == (pytest.approx(PlantParams().R_1, abs=3e-6), pytest.approx(PlantParams().R_2,
                                                                                                abs=1e-5), "truth")
    (measured,), (known,) = shift_rows(bare, "x"), shift_rows(full, "x")
    assert measured.keys() == known.keys() and measured["complete"]
    for key, value in known.items():   # measured 9e-5 relative at most (the off-going clutch energy)
        assert measured[key] == (pytest.approx(value, rel=3e-4) if isinstance(value, float) else value), key


def test_metrics_from_truth_use_the_plants_own_gear_ratios(tmp_path):
    """A plant whose first gear differs from the TCU's belief: flare and clutch energies use the plant's R_1."""
    plant = PlantParams(R_1=0.37)
    result = simulate(Scenario(strategy="scheme1", fill_time_error=0.1, duration=DURATION), plant_params=plant,
                      log=tmp_path / "r.blf")
    decoded = read_log(tmp_path / "r.blf")
    assert plant_ratios(decoded) == (0.37, plant.R_2, "provenance")
    row = shift_rows(decoded, "r")[0]
    own = shift_metrics(decoded.truth, row["t_cmd"], 0.37, plant.R_2)
    believed = shift_metrics(decoded.truth, row["t_cmd"], CAL.R_1, CAL.R_2)
    assert row["engine_flare_rpm"] == pytest.approx(own["engine_flare_rpm"])
    assert row["clutch_energy_1_j"] == pytest.approx(own["clutch_energy_1_j"])
    # with the calibration's ratio the flare would read 250 rpm instead of the plant's 316 (measured)
    assert abs(believed["engine_flare_rpm"] - own["engine_flare_rpm"]) > 30
    assert result.metrics["engine_flare_rpm"] == pytest.approx(own["engine_flare_rpm"], abs=1.0)


def test_analyze_reports_what_the_tcu_frames_show_without_truth(tmp_path, capsys):
    log = tmp_path / "nt.blf"
    simulate(Scenario(estimator="scheme-a", truth=False, duration=DURATION), log=log)
    capsys.readouterr()
    assert main(["analyze", str(log), "--json"]) == 1
    row = json.loads(capsys.readouterr().out)["shifts"][0]
    assert not row["complete"] and "need the plant's truth" in row["reason"]
    tcu = row["tcu"]
    dt = contract().loop_time
    assert tcu["t_cmd"] == pytest.approx(round(0.5 / dt) * dt)
    assert tcu["outcome"] == "done" and 0.8 < tcu["tcu_shift_time_s"] < 1.5
    assert tcu["t_trigger_1"] <= tcu["t_trigger_3"] <= tcu["t_speed"] < tcu["t_done"]
    assert main(["analyze", str(log)]) == 1
    assert "(TcuStatus): request" in capsys.readouterr().out


# --- one calibration and one estimator preset table per sensor kind -------------------------------
from shiftbench.dbc.enums import DEFAULT_SENSOR_KIND, SENSOR_KINDS  # noqa: E402
from shiftbench.params import read_toml  # noqa: E402
from shiftbench.tcu.acceleration import ESTIMATOR_NAMES, ESTIMATOR_PRESETS, PRESETS  # noqa: E402
from shiftbench.tcu.calibration import KIND_TOML  # noqa: E402


def test_every_sensor_kind_has_its_calibration_and_presets():
    assert set(KIND_TOML) | {DEFAULT_SENSOR_KIND} == set(SENSOR_KINDS) == set(ESTIMATOR_PRESETS)
    assert Calibration.for_kind() == Calibration() == Calibration.from_toml()
    for kind in SENSOR_KINDS:
        cal = Calibration.for_kind(kind)
        assert cal.sensor_kind == kind
        assert set(ESTIMATOR_PRESETS[kind]) == set(ESTIMATOR_NAMES)
        assert all(p in PRESETS for p in ESTIMATOR_PRESETS[kind].values())
        assert load_setup(sensor_kind=kind).calibration == cal       # --sensors KIND picks it
    for kind, path in KIND_TOML.items():
        table = read_toml(path)["tcu"]
        assert table["sensor_kind"] == kind
        # an override file holds only what the kind changes (docs/parameters.md lists these)
        assert set(table) == {"sensor_kind", "quality_tau", "trigger_2"}
        assert Calibration.for_kind(kind).non_default() == table


def test_a_calibration_file_is_laid_over_the_shipped_calibration_of_the_runs_kind(tmp_path, capsys):
    path = tmp_path / "mine.toml"
    path.write_text("[tcu]\nslip_angle = 0.8\n")
    for kind in SENSOR_KINDS:
        cal = load_setup(calibration_file=path, sensor_kind=kind).calibration
        assert cal == Calibration.for_kind(kind).replace(slip_angle=0.8)
    # the file's own kind, without --sensors; the plant's [sensors] kind never chooses the TCU's calibration
    path.write_text('[tcu]\nsensor_kind = "noisy-speed"\nslip_angle = 0.8\n')
    scenario = tmp_path / "s.toml"
    scenario.write_text('[sensors]\nkind = "noisy-speed"\n')
    setup = load_setup(scenario, calibration_file=path)
    assert setup.calibration == Calibration.for_kind("noisy-speed").replace(slip_angle=0.8)
    scenario.write_text('[sensors]\nkind = "pulse-count"\n')
    with pytest.raises(ParameterError, match="expects edge-time"):
        load_setup(scenario)
    # a scenario's [tcu] table alike, and a bad key still named
    scenario.write_text('[tcu]\nsensor_kind = "pulse-count"\ntrigger_1 = 0.7\n[sensors]\nkind = "pulse-count"\n')
    assert load_setup(scenario).calibration == Calibration.for_kind("pulse-count").replace(trigger_1=0.7)
    path.write_text("[tcu]\nno_such = 1\n")
    assert main(["simulate", "--calibration", str(path), "--sensors", "noisy-speed", "--duration", "0.6",
                 "--log", str(tmp_path / "x.blf")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no_such" in err[0], err
