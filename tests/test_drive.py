"""``shiftbench drive``: a car over a drive cycle in lockstep (docs/drive.md) -- the driver model on pedal and
brake, the TCU's shift schedule choosing every shift, the six-speed plant with its engine controller.

The drives here are windows of HWFET (the highway cycle: the car rolls all along), so that they run without the
launch from standstill; each asserts what the report says against what the run did."""
import argparse
import math
import os

import numpy as np
import pyarrow.parquet as pq
import pytest

from shiftbench.gearbox import load_gearbox
from shiftbench.plant.engine import RPM, EngineParams
from shiftbench.tcu.adaptation import Adaptation, load_memory
from shiftbench.tcu.calibration import Calibration
from shiftbench.tcu.safety import PressureModel
from shiftbench.tcu.schedule import load_schedule
from shiftbench.tools.cli import main
from shiftbench.tools.logs.analysis import shift_rows
from shiftbench.tools.logs.reading import read_log
from shiftbench.tools.running.cycles import load_cycle, read_cycle_csv
from shiftbench.tools.running.drive import (BRAKE_FORCE, DIP_MIN_ACCEL, FUEL_DENSITY, drive, drive_from_log,
                                            drive_launches, drive_report, drive_shifts)
from shiftbench.tools.running.drive_figures import (FIGURES, operating_points_figure, page_name,
                                                    shift_quality_figure, trace_figure, worst_shift_page,
                                                    write_drive_figures)
from shiftbench.tools.subcommands import drive as drive_command

SCHEDULE = load_schedule("six-speed")
SIX = load_gearbox("six-speed")


def setup_of(cycle, *argv):
    parser = argparse.ArgumentParser()
    drive_command.add_arguments(parser)
    return drive_command.drive_setup(parser.parse_args(["--cycle", "x", *argv]), cycle, SCHEDULE)


@pytest.fixture(scope="module")
def highway(tmp_path_factory):
    """50 s of HWFET from 10 s on (three upshifts), logged."""
    cycle = load_cycle("hwfet").window(10, 60)
    log = tmp_path_factory.mktemp("drive") / "hwfet.blf"
    said = []
    result = drive(cycle, setup_of(cycle), SCHEDULE, log=log, say=said.append)
    return result, drive_shifts(result), log, said


def test_the_car_keeps_to_the_cycle_and_every_shift_is_the_schedules(highway):
    result, shifts, _, said = highway
    report = drive_report(result, shifts)
    assert report["trace"]["outside_s"] == 0 and report["trace"]["rms_kmh"] < 1.0, report["trace"]
    assert report["aborted"] == report["unfinished"] == report["safe_state_cycles"] == 0, report
    assert report["fault_memory"] == {} and said == []
    # the gears the TCU reported step by the shifts, one gear at a time, up on a highway's acceleration
    changes = [(int(a), int(b)) for a, b in zip(result.gear[:-1], result.gear[1:]) if a != b]
    assert changes == [(s["from"], s["to"]) for s in shifts[:-1]] and len(changes) >= 2
    assert all(s["type"] == "power-on-up" and s["to"] == s["from"] + 1 for s in shifts)
    # the 4-5 starts 0.45 s before the window's end: cut by it, every other one done
    assert [s["outcome"] for s in shifts] == ["done"] * (len(shifts) - 1) + ["cut"] and report["cut_by_the_end"] == 1
    # the car drove the cycle's distance: 797 m in 50 s
    assert report["distance_km"] == pytest.approx(result.cycle.distance / 1e3, rel=5e-3)


def test_the_report_books_each_shifts_clutch_energy_on_its_elements_and_the_fuel_burnt(highway):
    result, shifts, _, _ = highway
    report = drive_report(result, shifts)
    box = load_gearbox("six-speed")
    done = [s for s in shifts if s["outcome"] == "done"]
    for s in done:   # each upshift's energy on the elements of its pair: off-going, on-coming
        assert set(s["energy_j"]) == set(box.pair(s["from"])), s
        assert s["energy_j"][box.pair(s["from"])[1]] > 100.0   # the on-coming slips through the speed phase
    totals = {}
    for s in shifts:
        for name, e in s["energy_j"].items():
            totals[name] = totals.get(name, 0.0) + e
    assert report["clutch_energy_j"] == {k: round(v, 1) for k, v in sorted(totals.items())}
    # fuel: the plant's Willans line over the drive; a 1644 kg car at 57 km/h on average, accelerating
    assert report["fuel_l_per_100km"] == pytest.approx(result.fuel_kg / FUEL_DENSITY / report["distance_km"] * 100,
                                                       rel=1e-3)
    assert 3.0 < report["fuel_l_per_100km"] < 12.0, report["fuel_l_per_100km"]


def test_the_drive_figures_show_the_run(highway, tmp_path):
    result, shifts, _, _ = highway
    trace = trace_figure(result)
    car = trace.axes[0].lines[-1]
    np.testing.assert_array_equal(car.get_ydata(), result.v * 3.6)
    np.testing.assert_array_equal(trace.axes[1].lines[0].get_ydata(), result.gear)
    quality = shift_quality_figure(shifts)
    (ax,) = quality.axes
    assert sum(p.get_height() for p in ax.patches) == sum(
        s["type"] == "power-on-up" and s.get("torque_phase_dip_ratio") is not None for s in shifts)
    engine = result.setup.engine
    points = operating_points_figure(result, engine).axes[0].collections[-1].get_offsets()
    fired = result.truth["T_e"] > 0
    assert len(points) == fired.sum()
    # the map's contours are the Willans line's BSFC: 2000 rpm, 100 N m
    w = 2000 / 60 * 2 * np.pi
    assert engine.fuel_rate(100.0, w) / (100.0 * w) * 3.6e9 == pytest.approx(260, abs=15)
    paths = write_drive_figures(result, shifts, tmp_path / "fig")
    assert [p.rsplit("/", 1)[1] for p in paths] == list(FIGURES) and all((tmp_path / "fig" / n).stat().st_size > 10_000
                                                                         for n in FIGURES)


def test_the_worst_shift_of_each_type_has_its_detail_page_on_its_window_of_the_drive_log(highway, tmp_path):
    """The report's worst power-on upshift (the lowest judged dip ratio) and its page window: 0.5 s before its
    t_cmd to 0.6 s after its t_lock; the page -- the shift matrix's, on that window of the drive's log -- draws
    speeds, pressures, torques, the torque request and its acknowledgement over exactly that window."""
    result, shifts, log, _ = highway
    report = drive_report(result, shifts)
    worst = report["worst_shift"]
    assert list(worst) == ["power-on-up"]   # a highway's acceleration: upshifts only
    (w,) = worst.values()
    judged = [s for s in shifts if s["type"] == "power-on-up" and s.get("a_post", 0) >= DIP_MIN_ACCEL]
    row = min(judged, key=lambda s: s["torque_phase_dip_ratio"])
    assert (w["t_cmd"], w["from"], w["to"], w["torque_phase_dip_ratio"]) == (
        row["t_cmd"], row["from"], row["to"], row["torque_phase_dip_ratio"])
    assert w["window"] == [round(row["t_cmd"] - 0.5, 3), round(row["t_lock"] + 0.6, 3)]
    assert row["t_end"] is None or row["t_end"] >= row["t_lock"] + 0.6   # the next shift starts after it
    paths = write_drive_figures(result, shifts, tmp_path, worst)
    assert [os.path.basename(p) for p in paths] == [*FIGURES, page_name("power-on-up")]
    assert (tmp_path / page_name("power-on-up")).stat().st_size > 10_000
    page = worst_shift_page(read_log(log), "power-on-up", w, "hwfet")
    t0, t1 = w["window"]
    drawn = {line.get_gid().split("|", 1)[1]: line for ax in page.axes for line in ax.lines
             if line.get_gid() and not line.get_gid().startswith(("request", "trigger"))}
    assert {"TruthSpeeds1.w_e", "TruthPressures.P_c2", "TruthClutchTorques.T_c2", "TcuTorqueRequest.RequestedTorque",
            "EcmTorqueStatus.AckCounter"} <= set(drawn), sorted(drawn)
    for name, line in drawn.items():   # each signal over the window, sampled to its ends (4 ms truth, 16 ms cycle)
        x = np.asarray(line.get_xdata(), dtype=float)
        assert t0 - 1e-9 <= x.min() <= t0 + 0.016 and t1 - 0.016 <= x.max() <= t1 + 1e-9, (name, x.min(), x.max())
    truth = result.truth[(result.truth["t"] >= t0 - 1e-9) & (result.truth["t"] <= t1 + 1e-9)]
    np.testing.assert_allclose(drawn["TruthSpeeds1.w_e"].get_ydata(), truth["w_e"], atol=0.05)   # the log's rounding
    requests = [float(line.get_gid().split("|")[1]) for line in page.axes[0].lines
                if (line.get_gid() or "").startswith("request")]
    assert requests == [pytest.approx(w["t_cmd"], abs=1e-9)]   # the one shift request inside: its own
    from matplotlib import pyplot
    pyplot.close(page)


def test_analyze_of_the_drive_log_finds_the_same_shifts(highway):
    result, shifts, log, _ = highway
    rows = [r for r in shift_rows(read_log(log), "hwfet") if r["complete"]]
    shifts = [s for s in shifts if s["outcome"] == "done"]
    assert [(r["shift_type"], r["gears"]) for r in rows] == [(s["type"], f"{s['from']}-{s['to']}") for s in shifts]
    for r, s in zip(rows, shifts):
        assert r["t_cmd"] == pytest.approx(s["t_cmd"], abs=1e-9)
        assert r["clutch_energy_2_j"] == pytest.approx(s["clutch_energy_2_j"], rel=1e-2)


def test_a_drive_from_standstill_launches_on_first_gears_element_and_books_its_energy(tmp_path):
    """HWFET's first 30 s: standing, then away on the launch control (tcu/launch.py), up through the gears; the
    report read back from the drive's log (drive_from_log, as a bench's drive is reported) is the same report."""
    cycle = load_cycle("hwfet").window(0, 30)
    setup = setup_of(cycle)
    assert setup.scenario.speed == 0 and setup.scenario.gears[0] == 1
    result = drive(cycle, setup, SCHEDULE, log=tmp_path / "standstill.blf")
    report = drive_report(result)
    logged = drive_from_log(read_log(tmp_path / "standstill.blf"), cycle, setup)
    np.testing.assert_array_equal(logged.launching, result.launching)   # the launch control's, from its commands
    for name in ("gear", "target", "phase"):
        np.testing.assert_array_equal(getattr(logged, name), getattr(result, name))
    np.testing.assert_allclose(logged.v, result.v, atol=1e-3)           # TruthSpeeds2.V: 2 mm/s steps
    np.testing.assert_allclose(logged.pedal, result.pedal, atol=5e-4)   # BenchDriver.Pedal: 0.001 steps
    assert_same_report(drive_report(logged), report)
    assert report["trace"]["outside_s"] == 0, report["trace"]
    assert report["aborted"] == report["safe_state_cycles"] == 0 and report["fault_memory"] == {}, report
    (launch,) = drive_launches(result)
    D = load_gearbox("six-speed").pair(1)[0]
    assert launch["element"] == D and launch["locked"] and launch["t_end"] < 5.0 and launch["speed_end"] > 1.0, launch
    # the slip of the launch heats its element: kJ, as a first-gear shift's on-coming (measured 14.9 kJ)
    assert 1e3 < launch["energy_j"] < 3e4 and report["clutch_energy_j"][D] >= round(launch["energy_j"], 1)
    assert report["launches"] == 1 and report["shifts_by_type"].get("power-on-up", 0) >= 2


def assert_same_report(got, want, rel=2e-3):
    """Two reports of one drive, one read from its log (its signals rounded to their DBC steps): equal but for
    the measured values, each within ``rel``."""
    assert got.keys() == want.keys()
    for key in want:
        if key == "adaptation":   # the TCU's memory, in its process (TcuAdaptation frames do not name the element)
            assert got[key] is None
            continue
        if key in ("clutch_energy_j", "trace", "worst_shift", "worst_dip", "fuel_kg", "fuel_l_per_100km",
                   "launch_energy_j", "distance_km", "shifts_per_km", "worst_sync_error_rpm"):
            assert _close(got[key], want[key], rel), (key, got[key], want[key])
        else:
            assert got[key] == want[key], (key, got[key], want[key])


def _close(a, b, rel):
    if isinstance(b, dict):
        return a.keys() == b.keys() and all(_close(a[k], b[k], rel) for k in b)
    if isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_close(x, y, rel) for x, y in zip(a, b))
    if isinstance(b, float):
        return a == pytest.approx(b, rel=rel, abs=0.02)
    return a == b


def test_a_drive_on_a_bench_of_processes_in_lockstep(tmp_path, capsys):
    """HWFET's first 20 s on a bench of processes (the hub, the TCU and the plant as processes, the driver in the
    bench's): the launch and the upshifts of the same drive in one process, within the band; the bench's driver
    applies its pedal a cycle or so later than in one process, so the figures are close, not equal."""
    log = tmp_path / "bench.blf"
    assert main(["drive", "--cycle", "hwfet", "--from", "0", "--to", "20", "--bench", "--log", str(log),
                 "--json"]) == 0
    import json
    report = json.loads(capsys.readouterr().out)
    cycle = load_cycle("hwfet").window(0, 20)
    here = drive_report(drive(cycle, setup_of(cycle), SCHEDULE))
    assert report["trace"]["outside_s"] == 0 and report["aborted"] == report["safe_state_cycles"] == 0, report
    assert report["fault_memory"] == {} and report["launches"] == here["launches"] == 1
    assert report["shifts_by_type"] == here["shifts_by_type"] and report["shifts"] >= 2, (report, here)
    assert [w["from"] for w in report["worst_shift"].values()] == [w["from"] for w in here["worst_shift"].values()]
    assert report["distance_km"] == pytest.approx(here["distance_km"], rel=0.05)
    assert report["duration_s"] == here["duration_s"] == 20.0
    decoded = read_log(log)
    assert decoded.damage is None and decoded.truth is not None and "BenchDriver" in decoded.messages


def test_a_drive_on_a_bench_in_real_time_completes_with_its_log(tmp_path, capsys):
    """HWFET's first 10 s in real time (10 s of wall time): what holds whatever the machine's load -- the run
    completes over the whole window and its log reads back to the drive report.  (At load 7 on two cores the
    plant lost the TCU for up to 188 cycles, ran to its fail-safe state and exited 3, six of seven shifts
    aborted; so neither the band nor the shifts are asserted.)"""
    log = tmp_path / "realtime.blf"
    code = main(["drive", "--cycle", "hwfet", "--from", "0", "--to", "10", "--bench", "--mode", "realtime",
                 "--rt-priority", "0", "--log", str(log), "--json"])
    import json
    report = json.loads(capsys.readouterr().out)
    assert code in (0, 1, 3), code   # 1: outside the band or a safe state; 3: the plant lost the TCU for a while
    assert report["duration_s"] == 10.0 and report["distance_km"] > 0, report
    decoded = read_log(log)
    assert decoded.damage is None and decoded.truth["t"][-1] == pytest.approx(10.0, abs=0.02)
    cycle = load_cycle("hwfet").window(0, 10)
    again = drive_report(drive_from_log(decoded, cycle, setup_of(cycle)))
    assert again["shifts"] == report["shifts"] and again["trace"] == report["trace"]


def test_the_brake_pedal_brakes_the_car_through_the_plant():
    """A cycle that slows from 80 to 40 km/h in 8 s (1.4 m/s^2, beyond what drag and engine braking give): the
    driver brakes, the plant's brakes take the car down with the trace, and the TCU downshifts on the way."""
    text = "time_s,speed_kmh\n0,80\n4,80\n12,40\n20,40\n"
    cycle = read_cycle_csv(text, "brake")
    result = drive(cycle, setup_of(cycle), SCHEDULE)
    report = drive_report(result)
    assert report["trace"]["outside_s"] == 0, report["trace"]
    assert result.brake.max() > 0.1   # the driver's brake pedal was used
    braking = result.brake > 0.1
    decel = -np.gradient(result.v, result.t)
    # with the brake on, the car slows by more than the brake force alone would make it (drag adds), and less
    # than brake force plus drag at 80 km/h can (so the brake is the plant's, not a stand-in)
    M = result.setup.plant.M_h
    assert np.all(decel[braking][5:-5] > 0)
    assert np.max(decel[braking]) < (BRAKE_FORCE * result.brake.max() + 800.0) / M * 1.2
    assert any(s["type"].endswith("down") for s in drive_shifts(result)), drive_shifts(result)


def test_the_drive_command_writes_its_log_its_rows_and_a_json_report(tmp_path, capsys):
    log, rows = tmp_path / "d.blf", tmp_path / "d.parquet"
    assert main(["drive", "--cycle", "hwfet", "--from", "10", "--to", "25", "--log", str(log),
                 "--shifts-out", str(rows), "--json"]) == 0
    import json
    report = json.loads(capsys.readouterr().out)
    table = pq.read_table(rows).to_pylist()
    assert len(table) == report["shifts"] >= 1
    assert table[0]["type"] == "power-on-up" and table[0]["outcome"] == "done"
    assert read_log(log).truth is not None


@pytest.mark.parametrize("argv, says", [
    (["--cycle", "nope"], "unknown drive cycle 'nope'"),
    (["--cycle", "hwfet", "--from", "10", "--to", "5"], "a window 10 .. 5 s"),
    (["--cycle", "hwfet", "--from", "10", "--shifts-out", "x.txt"], "give a .csv or .parquet file"),
    (["--cycle", "hwfet", "--from", "10", "--schedule", "nope"], "nope"),
    (["--cycle", "hwfet", "--from", "10", "--adaptation", "m.json"], "needs --adapt"),
    (["--cycle", "hwfet", "--fill-time-error=-0.22"], "makes the true fill time of element A negative"),
    (["--cycle", "hwfet", "--from", "10", "--mode", "realtime"], "give --bench too"),
    (["--cycle", "hwfet", "--from", "10", "--bench", "--no-truth", "--estimator", "direct"],
     "which --no-truth turns off"),
    (["--cycle", "hwfet", "--from", "10", "--bench", "--interface", "virtual"], "cannot carry a bench of processes"),
])
def test_a_bad_drive_is_one_line_and_exit_2(argv, says, capsys, tmp_path):
    assert main(["drive", *argv, "--log", str(tmp_path / "x.blf")]) == 2
    err = capsys.readouterr().err
    assert says in err and err.count("\n") == 1 and "Traceback" not in err


def test_a_window_is_a_cycle_of_its_own_from_time_0():
    whole = load_cycle("hwfet")
    part = whole.window(10.5, 60)
    assert part.time[0] == 0 and part.duration == pytest.approx(49.5)
    assert part.speed_at(0.0) == pytest.approx(whole.speed_at(10.5))
    assert part.distance == pytest.approx(
        np.trapezoid(whole.speed_at(np.linspace(10.5, 60, 100001)), dx=49.5 / 100000), rel=1e-6)


def test_the_tcus_pressure_model_refills_an_exhausted_element_only_in_a_gearbox_that_refills():
    for refill in (True, False):
        model = PressureModel(0.025, 50.0, 0.7, 0.016, refill=refill)
        model.reseat(250.0, 100.0)
        for _ in range(60):   # released: the pressure decays to nothing
            model.step(250.0, 0.0)
        assert model.filled is (not refill)
        # a pair switch hands slot 2 an element whose first-order lag left it a vanishing pressure
        model.reseat(250.0, 1e-6)
        assert model.filled is (not refill)


def test_a_drive_stopped_by_ctrl_c_leaves_a_readable_log(tmp_path):
    """KeyboardInterrupt in the middle of a drive (as Ctrl-C raises it): the log is stopped and reads back to the
    cycle the drive reached."""
    cycle = load_cycle("hwfet").window(10, 60)
    log, seen = tmp_path / "cut.blf", [0]

    def progress(n):
        seen[0] += n
        if seen[0] == 300:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        drive(cycle, setup_of(cycle), SCHEDULE, log=log, progress=progress)
    decoded = read_log(log)
    assert decoded.truth is not None and decoded.truth["t"][-1] == pytest.approx(300 * 0.016, abs=0.02)


def test_near_a_stop_the_schedules_2_1_ends_at_first_gears_kiss_point_without_a_shift():
    """WLTC 3b's approach to its stop at 446 s: the schedule asks 2-1 at 3.2 m/s (the engine-speed floor in second,
    first gear's input at 1430 rpm, below launch_ready_speed's 1500).  No 2-1 runs: second's element lets go and the
    launch control holds first's at its kiss point (launch-ready) down to the stop -- before, the 2-1 locked first
    and the launch control opened it again 0.7 s later.  The 3-2 before it is done, its metrics up to that moment."""
    cycle = load_cycle("wltc3b").window(425, 450)
    result = drive(cycle, setup_of(cycle), SCHEDULE)
    *_, last = drive_shifts(result)
    assert (last["from"], last["to"], last["type"], last["outcome"]) == (3, 2, "coast-down", "done")
    assert last["complete"] and last["sync_error_rpm"] <= 50
    (launch,) = [x for x in drive_launches(result) if x["t_start"] > last["t_cmd"]]
    assert not launch["locked"]                                  # the drive ends at rest, open at kiss
    ready = np.argmax(result.launching & (result.t > last["t_cmd"]))   # the first cycle launch-ready
    assert 2.5 < result.v[ready] < 3.5 and result.gear[ready] == 1   # measured 3.21 m/s
    truth = result.truth[result.truth["t"] > launch["t_start"] + 0.1]
    # first's element at its kiss point carries at most its kiss torque (it sticks for 8 ms as its slip crosses zero,
    # the output side slowing through the idling engine's speed), second's none: the car coasts to the stop
    kiss = Calibration().P_kiss * SIX.element("D").A * SIX.element("D").mu_static
    assert np.max(truth["P_c1"]) < 1.05 * Calibration().P_kiss and np.max(np.abs(truth["T_c1"])) <= 1.05 * kiss
    assert np.all(truth["lock_2"] == 0) and np.count_nonzero(truth["lock_1"]) <= 3
    assert np.min(truth["w_e"]) > 0.8 * EngineParams(mode="map").idle_speed * RPM   # measured 772 rpm
    assert np.max(np.abs(result.v[-30:])) < 0.01                 # stopped


# ------------------------------------------------------------------------------- adaptation over a drive
#: elements' detection band (s): the series' (tests/test_series.py EPS)
EPS = 0.020


@pytest.fixture(scope="module")
def adapting():
    """140 s of WLTC class 3b from 60 s on (12 shifts: 4 power-on up, 3 coast up -- under 10 N m of engine
    torque, docs/metrics.md --, 1 power-on down, 4 coast down; the 2-1s coasting to a stop are launch-ready,
    not shifts), every element of the plant filling 80 ms late, and early, the TCU learning across the drive."""
    cycle = load_cycle("wltc3b").window(60, 200)
    out = {}
    for error in (0.08, -0.08):
        setup = setup_of(cycle, "--adapt", f"--fill-time-error={error}")
        result = drive(cycle, setup, SCHEDULE, adaptation=Adaptation(setup.calibration, 0.016, True,
                                                                     gearbox=setup.belief))
        out[error] = result, drive_shifts(result)
    return out


@pytest.mark.parametrize("error", [0.08, -0.08])
def test_a_drive_learns_each_elements_fill_time_from_its_real_shifts(adapting, error):
    """No test-cell reset: the schedule's shifts one after the other, up and down, power-on and coast, each
    learned on its on-coming element.  Measured: every one of the 12 learned; offsets +65.6 / +83.3 / +40.0 ms
    (B 4 events, C 7, D 1) at +80 ms."""
    result, shifts = adapting[error]
    report = drive_report(result, shifts)
    assert report["trace"]["outside_s"] == 0 and report["aborted"] == report["safe_state_cycles"] == 0, report
    assert [s["adapt_outcome"] for s in shifts] == ["learned"] * len(shifts) and len(shifts) >= 10
    assert {s["type"] for s in shifts} == {"power-on-up", "power-on-down", "coast-up", "coast-down"}
    box = result.setup.belief
    for s in shifts:   # each detection against its element's true fill time
        assert abs(s["fill_time_detected"] - (box.element(s["adapt_element"]).fill_time + error)) <= EPS, s
    memory = report["adaptation"]["elements"]
    assert set(memory) == {s["adapt_element"] for s in shifts} == {"B", "C", "D"}
    gain = result.setup.calibration.adapt_gain
    for name, cell in memory.items():
        n = cell["learned"]
        assert n == cell["shifts"] == sum(s["adapt_element"] == name for s in shifts) >= (1 if name == "D" else 3)
        assert cell["calibrated_s"] == box.element(name).fill_time and cell["outcomes"] == {}
        # each event takes adapt_gain of the detected error: after n of them (1 - (1 - gain)^n) of the way to the
        # truth, within the detection band (D: one 2-1 in the window -- the coast 2-1s at a stop are launch-ready)
        left = (1.0 - gain) ** n * abs(error)
        assert math.copysign(1.0, error) * cell["offset_s"] >= abs(error) - left - EPS, cell
        assert abs(cell["offset_s"] - error) <= left + EPS, cell


def test_the_drive_command_keeps_the_memory_in_its_file_and_reports_it(tmp_path, capsys):
    """--adapt --adaptation FILE as series and tcu have it: read at start, written at the end; the report
    (--json and text) ends with the memory per element."""
    import json
    memory, log = tmp_path / "memory.json", tmp_path / "d.blf"
    argv = ["drive", "--cycle", "wltc3b", "--from", "60", "--to", "100", "--adapt", "--adaptation", str(memory),
            "--fill-time-error", "0.08", "--log", str(log)]
    assert main([*argv, "--json"]) == 0
    first = json.loads(capsys.readouterr().out)
    cells = first["adaptation"]["elements"]
    assert {k: v["learned"] for k, v in cells.items()} == {"C": 2, "B": 1}   # no 2-1 in 60-100 s: D not learned
    assert first["adaptation_file"].startswith(f"adaptation written to {memory}")
    setup = setup_of(load_cycle("wltc3b").window(60, 100))
    saved, why, _ = load_memory(memory, setup.calibration, setup.belief)
    assert why is None and {k: round(v.fill_time, 6) for k, v in saved.items()} == \
        {k: v["fill_time_s"] for k, v in cells.items()}
    assert main(argv) == 0   # the second drive starts from what the first learned
    out = capsys.readouterr().out
    assert f"adaptation on, memory from {memory}:" in out
    second = load_memory(memory, setup.calibration, setup.belief)[0]
    assert {k: v.shifts for k, v in second.items()} == {"C": 4, "B": 2}
    c = cells["C"]
    assert f"C: fill time {second['C'].fill_time:.4f} s" in out and second["C"].fill_time > c["fill_time_s"] - EPS


def test_a_rolling_start_counts_no_launch_until_the_car_stops_and_starts_again():
    """Windows of WLTC 3b that start on the move in first gear.  15 s on (2.75 m/s, the input above the element's
    opening speed): the TCU's first cycle, before the input sensor's first edges, read the input as 0 and opened
    first gear's element (the old report: one launch, 0 .. 0.048 s); now the element stays locked.  535 s on
    (0.89 m/s, the input at 400 rpm, below the opening speed): the element opens and slips the car away without
    a stop -- no launch.  525 s on: the car stops at 530 s and starts again -- one launch."""
    def launches(start, end):
        cycle = load_cycle("wltc3b").window(start, end)
        result = drive(cycle, setup_of(cycle), SCHEDULE)
        assert result.setup.scenario.speed > 0.5 and result.setup.scenario.gears[0] == 1
        report = drive_report(result)
        assert report["trace"]["outside_s"] == 0, report["trace"]
        return result, drive_launches(result), report["launches"]

    result, openings, counted = launches(15, 25)
    assert openings == [] and counted == 0 and not result.launching.any()
    result, (opening,), counted = launches(535, 545)
    assert opening["locked"] and not opening["from_rest"] and counted == 0
    assert opening["t_start"] < 0.05 and result.v.min() > 0.8   # opened at once, the car rolling all along
    result, (opening,), counted = launches(525, 545)
    assert opening["locked"] and opening["from_rest"] and counted == 1
    assert result.v.min() < 0.05 and opening["t_start"] < 5.0 < opening["t_end"]   # the stop at 530 s inside it


def test_the_launch_control_starts_open_at_standstill_and_never_opens_on_an_unmeasured_input():
    from shiftbench.tcu.calibration import Calibration
    from shiftbench.tcu.launch import LaunchControl, LaunchState
    cal = Calibration()
    assert LaunchControl(cal, 0.016, standing=True).state == LaunchState.KISS
    rolling = LaunchControl(cal, 0.016)
    assert rolling.update(0.0, 0.0, 50.0, 0.3, measured=False) is None and rolling.engaged
    assert rolling.update(0.0, 0.0, 50.0, 0.3) is not None and rolling.state == LaunchState.SLIP


def test_analyze_gives_a_drive_logs_report_as_drive_does(tmp_path, capsys):
    """analyze LOG of a drive's log: the per-drive report rebuilt from the log (its cycle window and scenario
    from the provenance), the same report as drive's own but for the log's rounding; a cycle of one's own needs
    its CSV (one line, exit 2)."""
    import json
    log = tmp_path / "d.blf"
    assert main(["drive", "--cycle", "hwfet", "--to", "30", "--log", str(log), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert main(["analyze", str(log), "--json"]) == 0
    (logged,) = json.loads(capsys.readouterr().out)["drives"].values()
    assert logged["cycle"] == "hwfet[0-30s]" and logged["shifts"] == report["shifts"] >= 3
    assert_same_report(logged, {k: report[k] for k in logged})
    assert main(["analyze", str(log)]) == 0
    assert "drive: hwfet[0-30s], 30 s" in capsys.readouterr().out
    own = tmp_path / "mine.csv"
    own.write_text("time_s,speed_kmh\n0,0\n10,20\n20,20\n30,0\n")
    log2 = tmp_path / "mine.blf"
    main(["drive", "--cycle", str(own), "--log", str(log2)])
    capsys.readouterr()
    kept = own.read_text()
    own.unlink()   # the log names the cycle by its file
    assert main(["analyze", str(log2)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "a cycle of your own: give its CSV" in err[0], err
    (tmp_path / "moved.csv").write_text(kept)
    assert main(["analyze", str(log2), "--cycle", str(tmp_path / "moved.csv"), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["drives"]
