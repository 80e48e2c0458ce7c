"""Sweeps: a SPEC checked before anything runs, the real closed loop per run, results that survive
interruption and resume, and the same table on any number of Dask workers."""
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import assert_every_axis_has_its_unit, assert_one_legend_clear_of_the_axes
from shiftbench.dbc import contract
from shiftbench.errors import ParameterError
from shiftbench.tools.cli import main
from shiftbench.tools.logs.reading import read_log
from shiftbench.tools.logs.metrics import METRIC_NAMES
from shiftbench.tools.logs.analysis import run_description, shift_rows
from shiftbench.tools.running.scenario import load_setup
from shiftbench.tools.running.simulation import simulate
from shiftbench.tools.running.sweep import design, load_spec, read_results, run_sweep
from shiftbench.tools.running.sweep_report import plt, report_figures

CLI = [sys.executable, "-m", "shiftbench.tools.cli"]
ROOT = Path(__file__).resolve().parents[1]
# the slowest of these shifts locks ~1.3 s after the 0.5 s request: 2.4 s leaves t_lock + 0.4 s
SPEC = """
[scenario]
duration = 2.4
[sweep]
name = "small"
seed = 7
samples = 3
[sweep.axes]
"scenario.strategy" = ["hybrid", "scheme1"]
"scenario.fill_time_error" = { uniform = [-0.1, 0.1] }
"""


def write(path, text):
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def spec_file(tmp_path_factory):
    return write(tmp_path_factory.mktemp("spec") / "small.toml", SPEC)


def _table(out):
    """The results table without the columns a run's wall clock decides."""
    return {k: v for k, v in read_results(out).items() if k != "wall_s"}


def _same(a, b):
    assert a.keys() == b.keys()
    for key in a:
        for x, y in zip(a[key], b[key]):
            assert x == y or isinstance(x, float) and math.isnan(x) and math.isnan(y), key
        assert len(a[key]) == len(b[key])


@pytest.mark.parametrize("axes, says", [
    ('"plant.mu_2_statc" = [0.17]', "PlantParams has no parameter 'mu_2_statc'"),
    ('"road.grade" = [4]', "axis 'road.grade' must be table.key"),
    # the engine is a table of its own now: its axes are EngineParams' keys
    ('"engine.T_e" = [150]', "axis 'engine.T_e': EngineParams has no parameter 'T_e'"),
    ('"scenario.strategy" = []', "axis scenario.strategy is empty"),
    ('"plant.T_e" = { range = [200, 100, 10] }', "axis plant.T_e is empty"),
    ('"plant.M_h" = { normal = [1600, 0] }', "axis plant.M_h: normal std 0 must be > 0"),
    ('"plant.M_h" = { gamma = [1, 2] }', "unknown kind 'gamma'"),
    ('"plant.M_h" = [1600, -3]', "PlantParams.M_h = -3 kg must be > 0"),
    ('"plant.M_h" = { normal = [10, 100] }', "kg is outside its range"),   # a drawn value, named with its run
    ('"sensors.teeth_output" = [69, 0.5]', "SensorParams.teeth_output = 0.5 must be a whole number"),
    ('"scenario.strategy" = ["hybrid", "scheme3"]', "Scenario.strategy = 'scheme3'"),
    ('"plant.dt_c2" = [0.2]', "sets both the plant's fill time"),
])
def test_a_bad_spec_is_one_line_naming_the_key_before_any_run(tmp_path, capsys, axes, says):
    base = "[scenario]\nfill_time_error = 0.0\n" if "dt_c2" in axes else ""
    spec = write(tmp_path / "bad.toml", f"{base}[sweep]\nsamples = 20\n[sweep.axes]\n{axes}\n")
    out = tmp_path / "out"
    assert main(["sweep", str(spec), "--out", str(out), "--workers", "0"]) == 2
    err = capsys.readouterr().err
    assert says in err and len(err.strip().splitlines()) == 1, err
    assert not out.exists()


@pytest.mark.parametrize("sweep, says", [
    ("[sweep]\n", "no axes"),
    ("[sweep]\nsampling = \"grid\"\n[sweep.axes]\n\"plant.M_h\" = { uniform = [1, 2] }\n", "grid"),
    ("[sweep]\nsamples = 0\n[sweep.axes]\n\"plant.M_h\" = [1600]\n", "samples (0) must be >= 1"),
    ("[sweep]\nrepeats = 3\n[sweep.axes]\n\"plant.M_h\" = [1600]\n", "unknown key(s) repeats"),
    ("[scenario]\nduration = 2\n", "no [sweep] table"),
    ("[sweep]\n[sweep.axes]\n\"plant.M_h\" = [1600]\n[tcuu]\nx = 1\n", "unknown table(s) [tcuu]"),
])
def test_a_bad_sweep_table_is_one_line(tmp_path, capsys, sweep, says):
    spec = write(tmp_path / "bad.toml", sweep)
    assert main(["sweep", str(spec), "--out", str(tmp_path / "out"), "--workers", "0"]) == 2
    err = capsys.readouterr().err
    assert says in err and len(err.strip().splitlines()) == 1, err


@pytest.mark.parametrize("sweep, says", [
    ('samples = 10000000\n[sweep.axes]\n"plant.M_h" = { uniform = [1500, 1700] }',
     "samples = 10000000 makes 10000000 runs, more than 100000"),
    ('samples = 1000000000\n[sweep.axes]\n"plant.M_h" = { uniform = [1500, 1700] }',
     "samples = 1000000000 makes 1000000000 runs"),
    ('sampling = "grid"\n[sweep.axes]\n"plant.T_e" = { range = [56, 300, 1] }\n'
     '"plant.M_h" = { range = [1000, 60999, 1] }', "245 x 60000 listed values makes 14700000 runs"),
    ('samples = 100\n[sweep.axes]\n"scenario.strategy" = ["hybrid", "scheme1", "scheme2"]\n'
     '"plant.M_h" = { range = [1400, 1800, 1] }', "3 x 401 listed values x 100 samples makes 120300 runs"),
    ('[sweep.axes]\n"plant.M_h" = { range = [1000, 2000, 1e-6] }', "makes 1000000001 runs"),
])
def test_a_design_of_too_many_runs_is_refused_before_it_is_built(tmp_path, capsys, sweep, says):
    """10^7-10^9 samples or a 14.7-million-run grid hung or died with MemoryError: refused in one line,
    before a sample is drawn or a value listed, with the option that allows it."""
    spec = write(tmp_path / "big.toml", "[sweep]\n" + sweep + "\n")
    assert main(["sweep", str(spec), "--out", str(tmp_path / "out"), "--workers", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and says in err[0] and "give --max-runs" in err[0], err
    assert not (tmp_path / "out").exists()


def test_max_runs_sets_the_cap(spec_file, tmp_path, capsys):
    assert len(design(load_spec(spec_file))) == 6
    assert main(["sweep", str(spec_file), "--out", str(tmp_path / "out"), "--workers", "0", "--max-runs", "5"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "makes 6 runs, more than 5" in err[0] and "--max-runs 6" in err[0], err
    assert len(design(load_spec(spec_file, max_runs=6))) == 6
    big = write(tmp_path / "big.toml", '[sweep]\nsamples = 150000\n[sweep.axes]\n"plant.M_h" = { uniform = [1500, 1700] }\n')
    assert load_spec(big, max_runs=150_000).samples == 150_000


@pytest.mark.parametrize("name", ["../../x", "a/b", "..", "a\\\\b"])
def test_a_sweep_name_with_a_path_is_refused(tmp_path, monkeypatch, capsys, name):
    """name = "../../x" wrote the results outside the folder the sweep was started in."""
    here = tmp_path / "a" / "b" / "c"
    here.mkdir(parents=True)
    monkeypatch.chdir(here)
    spec = write(here / "named.toml", f'[scenario]\nduration = 0.6\nt_shift = 0.3\n[sweep]\nname = "{name}"\n'
                                      f'[sweep.axes]\n"scenario.strategy" = ["hybrid"]\n')
    assert main(["sweep", str(spec), "--workers", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "without a path separator or '..'" in err[0], err
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["a", "b", "c", "named.toml"]


def test_the_design_crosses_lists_with_seeded_draws_shared_by_every_combination(tmp_path, spec_file):
    runs = design(load_spec(spec_file))
    assert [r.run for r in runs] == list(range(6))
    assert [r.values["scenario.strategy"] for r in runs] == ["hybrid"] * 3 + ["scheme1"] * 3
    errors = [r.values["scenario.fill_time_error"] for r in runs]
    assert errors[:3] == errors[3:] and len(set(errors[:3])) == 3 and all(-0.1 <= e <= 0.1 for e in errors)
    seeds = [r.setup.sensors.seed for r in runs]
    assert seeds[:3] == seeds[3:] and len(set(seeds)) == 3
    for r in runs:   # the plant's true fill time is the calibration's + e; ideal estimator: truth frames
        assert r.setup.fill_time_error == pytest.approx(r.values["scenario.fill_time_error"], abs=1e-12)
        assert r.setup.scenario.truth
    assert [r.values for r in design(load_spec(spec_file))] == [r.values for r in runs]
    other = write(tmp_path / "other.toml", SPEC.replace("seed = 7", "seed = 8"))
    assert [r.values for r in design(load_spec(other))] != [r.values for r in runs]
    # a Latin hypercube puts one draw in each of n equal strata; a whole-number axis is rounded; an
    # estimator that does not read truth runs without truth frames
    lhs = write(tmp_path / "lhs.toml", "[scenario]\nestimator = \"scheme-a\"\n[sweep]\nsampling = \"lhs\"\n"
                "samples = 10\n[sweep.axes]\n\"scenario.fill_time_error\" = { uniform = [-0.1, 0.1] }\n"
                "\"sensors.teeth_output\" = { uniform = [16, 69] }\n")
    runs = design(load_spec(lhs))
    strata = np.floor((np.array([r.values["scenario.fill_time_error"] for r in runs]) + 0.1) / 0.02)
    assert sorted(strata) == list(range(10))
    assert all(isinstance(r.setup.sensors.teeth_output, int) for r in runs)
    assert not any(r.setup.scenario.truth for r in runs)
    # a sensor kind axis sets the plant's sensors and the TCU's calibration alike, as --sensors KIND does
    kinds = write(tmp_path / "kinds.toml", "[sweep]\nsampling = \"grid\"\n[sweep.axes]\n"
                  "\"sensors.kind\" = [\"edge-time\", \"pulse-count\", \"noisy-speed\"]\n")
    runs = design(load_spec(kinds))
    assert [(r.setup.sensors.kind, r.setup.calibration.sensor_kind) for r in runs] == \
        [("edge-time",) * 2, ("pulse-count",) * 2, ("noisy-speed",) * 2]
    assert [r.setup.calibration for r in runs] == [load_setup(sensor_kind=r.setup.sensors.kind).calibration
                                                   for r in runs]   # the shipped calibration of each kind


def test_a_sweep_runs_the_closed_loop_keeps_logs_and_resumes(tmp_path, spec_file, capsys):
    out = tmp_path / "sw"
    assert main(["sweep", str(spec_file), "--out", str(out), "--workers", "0", "--keep-logs"]) == 0
    printed = capsys.readouterr().out
    assert "6 of 6 runs" in printed and "hybrid" in printed
    table = read_results(out)
    assert table["run"] == list(range(6)) and set(table["status"]) == {"complete"}
    runs = design(load_spec(spec_file), keep_logs=True)
    a_v = next(s for spec in contract().messages for s in spec.message.signals if s.name == "a_v")
    for i in (0, 4):
        # the row is the closed loop's own metrics, those of the whole duration
        whole = simulate(runs[i].setup).metrics
        for name in METRIC_NAMES:
            assert table[name][i] == whole[name], name
        # the kept log alone (truth and provenance frames) gives the same shift
        decoded = read_log(out / table["log"][i])
        assert run_description(decoded)["fill_time_error"] == pytest.approx(table["scenario.fill_time_error"][i],
                                                                            abs=1e-12)
        (m,) = shift_rows(decoded, "kept")
        for name in ("t_cmd", "t_slip", "t_lock"):
            assert m[name] == pytest.approx(table[name][i], abs=1e-9), name
        # ratios of accelerations quantised to the DBC resolution of a_v
        tolerance = 4 * a_v.scale / abs(table["a_post"][i])
        assert m["torque_phase_dip_ratio"] == pytest.approx(table["torque_phase_dip_ratio"][i], abs=tolerance)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["runs_done"] == 6 and summary["groups"]["hybrid"]["shifts"] == 3
    # a rerun finds every run done; another SPEC into the same directory is refused
    assert main(["sweep", str(spec_file), "--out", str(out), "--workers", "0"]) == 0
    assert "nothing to run" in capsys.readouterr().out
    _same(_table(out), {k: v for k, v in table.items() if k != "wall_s"})
    other = write(tmp_path / "other.toml", SPEC.replace("samples = 3", "samples = 4"))
    assert main(["sweep", str(other), "--out", str(out), "--workers", "0"]) == 2
    assert "holds the results of another SPEC" in capsys.readouterr().err
    # the report: a figure per kind and a table row per strategy
    assert main(["sweep-report", str(out)]) == 0
    report = (out / "report.md").read_text()
    for png in ("distributions.png", "bad-shares.png", "vs-scenario-fill_time_error.png"):
        assert f"report/{png}" in report and (out / "report" / png).stat().st_size > 10_000
    # each figure: a unit on every axis (the fill-time error's in s), a legend only below the axes
    figures = report_figures(read_results(out), json.loads((out / "sweep.json").read_text()))
    assert sorted(figures) == ["bad-shares.png", "distributions.png", "vs-scenario-fill_time_error.png"]
    for png, fig in figures.items():
        assert_every_axis_has_its_unit(fig)
        if png != "bad-shares.png":   # its bars are named on their axis: no legend
            assert_one_legend_clear_of_the_axes(fig)
    assert {ax.get_xlabel() for ax in figures["vs-scenario-fill_time_error.png"].axes} == {
        "scenario.fill_time_error (s)"}
    plt.close("all")
    for name, g in summary["groups"].items():
        assert f"| {name} | {g['shifts']} | {g['bad']} ({g['bad_dip']} / {g['bad_no_lock']} / {g['bad_abort']}) |" \
            in report
    assert main(["sweep-report", str(tmp_path)]) == 2
    assert "not a sweep directory" in capsys.readouterr().err


def test_runs_that_raise_time_out_or_abort_are_rows(tmp_path):
    """A plant that cannot hold first gear raises at its start; a run past its wall-time limit stops there;
    a shift the supervisor aborts (here before trigger #3: the TCU went back to first gear, so the
    on-coming clutch never locks) is a bad shift, counted as an abort — none of them ends the sweep.

    (At 120 N m the hybrid ramps its on-coming to the pressure that carries the engine torque, ``lock_margin``,
    and locks 0.85 s after the request: a 0.6 s supervisor time-out no longer aborts it, 0.55 s does.)"""
    spec = write(tmp_path / "faults.toml", "[scenario]\nduration = 3.5\n[sweep]\nsampling = \"grid\"\n"
                 "[sweep.axes]\n\"plant.T_e\" = [120.0, 400.0]\n\"tcu.shift_timeout\" = [2.5, 0.55]\n")
    summary = run_sweep(load_spec(spec), tmp_path / "sw", workers=0)
    table = read_results(tmp_path / "sw")
    assert table["plant.T_e"] == [120.0, 120.0, 400.0, 400.0]
    assert table["status"] == ["complete", "incomplete", "failed", "failed"]
    assert table["reason"][1] == "the on-coming clutch never locked for good after t_slip"
    assert all("ParameterError: pressure P_c1 = 250.0 kPa cannot hold first gear" in r for r in table["reason"][2:])
    assert table["tcu_outcome"][:2] == ["done", "fault"]
    g = summary["groups"]["hybrid"]
    assert (g["shifts"], g["failed"], g["bad"], g["bad_abort"]) == (2, 2, 1, 1)
    limited = write(tmp_path / "limited.toml", spec.read_text().replace("[sweep]\n", "[sweep]\ntimeout = 1e-6\n"))
    run_sweep(load_spec(limited), tmp_path / "limited", workers=0)
    reasons = read_results(tmp_path / "limited")["reason"]
    assert sum("TimeLimit: wall-time limit of 1e-06 s exceeded" in r for r in reasons) == 2   # the T_e = 120 runs


def test_csv_results_resume_after_a_line_cut_by_a_kill(tmp_path, spec_file):
    out = tmp_path / "csv"
    run_sweep(load_spec(spec_file), out, workers=0, fmt="csv")
    whole = _table(out)
    path = out / "results.csv"
    text = path.read_text()
    path.write_text(text[:text.rstrip("\n").rfind("\n") + 40])     # the last row cut in the middle
    assert read_results(out)["run"] == list(range(5))
    summary = run_sweep(load_spec(spec_file), out, workers=0, fmt="csv")
    assert summary["session"]["runs"] == 1
    _same(_table(out), whole)
    with pytest.raises(Exception, match="holds csv results: resume with --format csv"):
        run_sweep(load_spec(spec_file), out, workers=0, fmt="parquet")


def test_ctrl_c_leaves_every_finished_row_readable_and_the_rerun_resumes(tmp_path):
    """Ctrl-C (SIGINT to the process group, as a terminal sends it) to a sweep on a local Dask cluster: it
    stops with every finished row in its results, exit code 130 and no traceback from any process; the
    same sweep run again skips them (interrupted again, here after its first batch)."""
    spec = write(tmp_path / "long.toml", SPEC.replace("samples = 3", "samples = 1000"))   # 2,000 runs: minutes
    out = tmp_path / "sw"
    proc = subprocess.Popen(CLI + ["sweep", str(spec), "--out", str(out), "--workers", "1", "--batch", "2"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while not list((out / "results").glob("*.parquet")) and time.monotonic() < deadline:
            time.sleep(0.2)
        seen = read_results(out)["run"]
        assert seen, "no results part within 120 s"
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130 and "rerun the same command to resume" in err and "Traceback" not in err, err
    first = read_results(out)
    assert set(seen) <= set(first["run"]) and 0 < len(first["run"]) < 2000
    assert set(first["status"]) == {"complete"}
    assert json.loads((out / "summary.json").read_text())["session"]["interrupted"]

    def stop(rows, total):
        assert total == 2000 - len(first["run"])
        raise KeyboardInterrupt
    with pytest.raises(KeyboardInterrupt):
        run_sweep(load_spec(spec), out, workers=0, batch=3, progress=stop)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["session"]["runs_skipped"] == len(first["run"]) and summary["session"]["runs"] == 3
    second = read_results(out)
    assert len(second["run"]) == len(first["run"]) + 3 == len(set(second["run"]))
    keep = [second["run"].index(r) for r in first["run"]]
    assert [second["t_lock"][i] for i in keep] == first["t_lock"]


def _dask_cli(name):
    path = Path(sys.executable).with_name("dask")
    return [str(path), name] if path.exists() else [sys.executable, "-m", f"distributed.cli.dask_{name}"]


def test_the_same_seed_gives_the_same_table_on_one_worker_two_workers_and_a_cluster(tmp_path, spec_file):
    """In this process, on a local cluster of one and of two workers, and on a scheduler with two workers
    started as processes (the `dask scheduler` / `dask worker` commands of the README)."""
    spec = load_spec(spec_file)
    run_sweep(spec, tmp_path / "serial", workers=0)
    reference = _table(tmp_path / "serial")
    for n in (1, 2):
        summary = run_sweep(spec, tmp_path / f"local{n}", workers=n)
        assert summary["session"]["workers"] == n and len(summary["session"]["memory_mb"]) == n
        _same(_table(tmp_path / f"local{n}"), reference)
    address_file = tmp_path / "scheduler.json"
    env = {**os.environ, "DASK_DISTRIBUTED__WORKER__DAEMON": "False"}
    scheduler = subprocess.Popen(_dask_cli("scheduler") + ["--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                                                           "--scheduler-file", str(address_file)],
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    workers = None
    try:
        deadline, address = time.monotonic() + 60, None
        while address is None and time.monotonic() < deadline:
            try:   # Dask writes the file in place: it may be seen empty or half written
                address = json.loads(address_file.read_text())["address"]
            except (FileNotFoundError, json.JSONDecodeError, KeyError):
                time.sleep(0.2)
        assert address is not None, "no scheduler file within 60 s"
        assert address.startswith("tcp://127.0.0.1:")
        workers = subprocess.Popen(_dask_cli("worker") + [address, "--nworkers", "2", "--nthreads", "1", "--host",
                                                          "127.0.0.1", "--no-dashboard"],
                                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
        summary = run_sweep(spec, tmp_path / "cluster", scheduler=address)
        assert summary["session"]["scheduler"] == address
        _same(_table(tmp_path / "cluster"), reference)
    finally:
        for proc in (workers, scheduler):
            if proc is not None:
                proc.terminate()
                try:
                    proc.wait(30)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()


def test_the_example_spec_is_the_thesis_fill_time_comparison():
    spec = load_spec(ROOT / "examples" / "fill-time.toml")
    axes = {a.key: a for a in spec.axes}
    assert axes["scenario.strategy"].params == ("hybrid", "scheme1", "scheme2")
    assert (axes["scenario.fill_time_error"].kind, axes["scenario.fill_time_error"].params) == ("uniform", (-0.1, 0.1))
    assert spec.samples == 200 and len(design(spec)) == 600


def test_a_specs_faults_table_is_injected_in_every_run(tmp_path):
    """A SPEC's [faults] table is part of every run's setup, as a scenario file's is for simulate: 20 % of
    the sensor frames lost trips the TCU's loss-rate monitor, which refuses the shift (or aborts it); the
    same SPEC without the table shifts, with no fault."""
    base = ("[scenario]\nduration = 2.4\n[sweep]\nsampling = \"grid\"\n"
            "[sweep.axes]\n\"scenario.strategy\" = [\"hybrid\", \"scheme1\"]\n")
    faults = ("[faults]\nseed = 1\n[faults.sensor_loss]\nkind = \"drop\"\np = 0.2\nmessage = \""
              + " ".join(contract().sensor_frames(load_setup(None).sensors.kind)) + "\"\n")
    run_sweep(load_spec(write(tmp_path / "clean.toml", base)), tmp_path / "clean", workers=0)
    clean = read_results(tmp_path / "clean")
    assert clean["status"] == ["complete"] * 2 and clean["safe_state"] == ["NoFault"] * 2
    assert clean["faults_injected"] == [0, 0]
    run_sweep(load_spec(write(tmp_path / "lossy.toml", base + faults)), tmp_path / "lossy", workers=0)
    lossy = read_results(tmp_path / "lossy")
    assert all(n > 0.1 * 5 * 2.4 / contract().loop_time for n in lossy["faults_injected"]), lossy["faults_injected"]
    assert lossy["status"] == ["incomplete"] * 2
    assert all(s in ("RefuseShift", "OldGear", "HoldGear") for s in lossy["safe_state"]), lossy["safe_state"]
    # --faults FILE: the same table from a file of its own gives the same rows; twice is refused
    spec = load_spec(tmp_path / "clean.toml", faults_file=write(tmp_path / "drop20.toml", faults))
    run_sweep(spec, tmp_path / "from-file", workers=0)
    from_file = read_results(tmp_path / "from-file")
    for key in ("faults_injected", "safe_state", "status", "tcu_outcome"):
        assert from_file[key] == lossy[key], key
    with pytest.raises(ParameterError, match="give the faults once"):
        load_spec(tmp_path / "lossy.toml", faults_file=tmp_path / "drop20.toml")
