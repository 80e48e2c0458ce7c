"""Every single-step shift of the six-speed as a scenario (simulate's lockstep over the in-process bus, the engine
controller's 2-litre map engine, the TCU's shift types), measured by docs/metrics.md, against the shift bounds:
the shift completes, no flare over 200 rpm, no tie-up (both elements above 20 % of their capacity at holding
pressure for more than 50 ms), a torque-phase dip ratio of at least 0.7 in power-on upshifts, a synchronisation
error of at most 50 rpm in downshifts.  A bound out of reach is a strict xfail with the numbers measured."""
import pytest

from shiftbench.errors import ParameterError
from shiftbench.gearbox import load_gearbox
from shiftbench.plant import PlantParams
from shiftbench.tools.cli import main
from shiftbench.tools.logs.analysis import shift_rows
from shiftbench.tools.logs.reading import read_log
from shiftbench.tools.running.scenario import Scenario, load_setup, make_setup
from shiftbench.tools.running.shift_matrix import MatrixRun, measure
from shiftbench.tools.running.simulation import simulate

SIX = load_gearbox("six-speed")


SHIFTS = [f"{g}-{g + 1}" for g in range(1, 6)] + [f"{g + 1}-{g}" for g in range(1, 6)]
#: measured out of reach: (pedal, shift) -> why
OUT_OF_REACH = {}


def expected(pedal, shift):
    why = OUT_OF_REACH.get((pedal, shift))
    return pytest.param(pedal, shift, marks=pytest.mark.xfail(strict=True, reason=why, raises=AssertionError)) if why \
        else (pedal, shift)


@pytest.mark.parametrize("pedal, shift", [expected(p, s) for p in (0.8, 0.3, 0.0) for s in SHIFTS])
def test_every_shift_of_the_six_speed_in_lockstep(pedal, shift):
    """The matrix's run of the shift (the hybrid for a power-on upshift, fill-time error 0, its start speed)."""
    run = MatrixRun(shift, pedal, 0.0, "hybrid" if MatrixRun(shift, pedal, 0.0, "").up and pedal else "")
    row = measure("six-speed", run)
    assert row["complete"], row
    start, target = (int(g) for g in shift.split("-"))
    assert row["type"] == f"{'power-on' if pedal else 'coast'}-{'up' if target > start else 'down'}"
    assert row["engine_flare_rpm"] <= 200 and row["tie_up_s"] <= 0.05, row
    if row["type"] == "power-on-up":
        assert row["torque_phase_dip_ratio"] >= 0.7, row
    if target < start:
        assert row["sync_error_rpm"] <= 50, row


def test_a_shift_names_its_type_gears_and_elements_in_its_log(tmp_path):
    """analyze of a six-speed log: the shift found, its type and elements from TruthGearbox, its metrics on the
    pair's ratios (those simulate measured in-process, within the frames' resolution)."""
    log = tmp_path / "3-2.blf"
    r = simulate(load_setup(gearbox="six-speed", shift="3-2", pedal=0.8, speed=15.0), log=log)
    (row,) = shift_rows(read_log(log), "x")
    # 3 = A+B, 2 = A+C: B lets go, C comes on
    assert (row["shift_type"], row["gears"], row["off_element"], row["on_element"]) == ("power-on-down", "3-2", "B", "C")
    for name in ("t_cmd", "t_slip", "t_lock"):
        assert row[name] == pytest.approx(r.metrics[name], abs=1e-9), name
    assert row["clutch_energy_2_j"] == pytest.approx(r.metrics["clutch_energy_2_j"], rel=1e-2)
    assert main(["analyze", str(log)]) == 0


def plant_frames_only(log, out):
    """A copy of ``log`` (python-can) with the plant's frames only: its truth, sensors and provenance, no TCU status
    (whose phase gives t_cmd), no bench request."""
    import can
    from shiftbench.dbc import contract
    by_id = contract().by_id
    with can.BLFReader(str(log)) as reader, can.BLFWriter(str(out)) as writer:
        for msg in reader:
            spec = by_id.get(msg.arbitration_id)
            if spec is not None and spec.host == "PLANT":
                writer.on_message_received(msg)
    return out


@pytest.mark.parametrize("shift, pedal", [("6-5", 0.8), ("6-5", 0.0), ("3-2", 0.8)])
def test_a_downshift_is_found_in_a_log_of_truth_frames_only(tmp_path, shift, pedal):
    """Without the TCU's status the shift starts come from the truth (docs/metrics.md): 6-5 runs on the pair (5, 6)
    the plant holds sixth on, so its on-coming's fill command is slot 1's rising from zero (the upshifts' rule, slot
    2's, found none); 3-2 loads the pair (2, 3), the old gear's element moving from slot 1 to slot 2.  The shift,
    its t_cmd and every metric as with the TCU's status."""
    log = tmp_path / "full.blf"
    measure("six-speed", MatrixRun(shift, pedal, 0.0, ""), log=log)
    full = read_log(log)
    truth_only = read_log(plant_frames_only(log, tmp_path / "truth-only.blf"))
    assert truth_only.tcu is None and "BenchShiftRequest" not in truth_only.messages and not truth_only.damage
    (want,) = shift_rows(full, "x")
    (got,) = shift_rows(truth_only, "x")
    assert want["complete"] and want["gears"] == shift
    assert {k: v for k, v in got.items() if k != "tcu"} == {k: v for k, v in want.items() if k != "tcu"}


def test_the_six_speed_scenario_gives_plant_and_tcu_each_their_own_gearbox():
    setup = make_setup(Scenario(gearbox="six-speed", shift="3-2", fill_time_error=0.1, pedal=0.3, mass=2000.0))
    # 3-2 engages C: the plant's C fills 0.1 s slower than the TCU believes, every other element as the file says
    assert setup.gearbox.element("C").fill_time == pytest.approx(setup.belief.element("C").fill_time + 0.1)
    assert all(setup.gearbox.element(e.name) == e for e in setup.belief.elements if e.name != "C")
    assert setup.fill_time_error == pytest.approx(0.1) and setup.plant.M_h == 2000.0 and setup.engine.is_map
    assert setup.shift_ratios() == (SIX.ratio(2), SIX.ratio(3)) and not setup.thesis_shift
    # the thesis's run: no gearbox file, the constant engine, its TCU without shift types
    thesis = make_setup()
    assert (thesis.gearbox, thesis.belief, thesis.engine.is_map, thesis.thesis_shift) == (None, None, False, True)


@pytest.mark.parametrize("argv, says", [
    (["--shift", "1-3"], "Scenario.shift = '1-3': give a single-step shift FROM-TO"),
    (["--shift", "3-2"], "the two-speed gearbox has gears 1 and 2"),
    (["--gearbox", "six-speed", "--shift", "6-7"], "gearbox 'six-speed' has gears 1..6"),
    (["--pedal", "0.5"], "Table 4.1's constant engine has no pedal"),
    (["--gearbox", "six-speed", "--shift", "2-3", "--fill-time-error", "-0.3"], "true fill time of element B negative"),
    (["--gearbox", "no-such-box"], "neither a shipped gearbox"),
    (["--gearbox", "six-speed", "--engine", "constant", "--pedal", "0"], "constant engine has no pedal"),
])
def test_a_bad_shift_scenario_is_one_line_and_exit_2(argv, says, capsys, tmp_path):
    assert main(["simulate", *argv, "--log", str(tmp_path / "x.blf")]) == 2
    err = capsys.readouterr().err
    assert says in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "x.blf").exists()


def test_mass_is_the_plants_once():
    with pytest.raises(ParameterError, match="sets both the plant's M_h = 1800 kg and mass = 2000 kg"):
        make_setup(Scenario(mass=2000.0), PlantParams(M_h=1800.0))


def test_a_sweep_crosses_gearboxes_and_shifts(tmp_path, capsys):
    """The axes scenario.gearbox and scenario.shift (any scenario key is an axis): each run measured on its pair."""
    from shiftbench.tools.running.sweep import read_results
    spec = tmp_path / "shifts.toml"
    spec.write_text('[scenario]\nspeed = 12.0\npedal = 0.3\nduration = 3.0\n[sweep]\nname = "shifts"\n'
                    'sampling = "grid"\n[sweep.axes]\n"scenario.gearbox" = ["six-speed"]\n'
                    '"scenario.shift" = ["2-3", "3-2"]\n')
    assert main(["sweep", str(spec), "--out", str(tmp_path / "out"), "--workers", "0"]) == 0
    table = read_results(tmp_path / "out")
    assert table["scenario.shift"] == ["2-3", "3-2"] and set(table["status"]) == {"complete"}
    alone = simulate(load_setup(gearbox="six-speed", shift="3-2", pedal=0.3, speed=12.0, duration=3.0)).metrics
    assert table["sync_error_rpm"][1] == alone["sync_error_rpm"] and table["shift_time_s"][1] == alone["shift_time_s"]


def test_a_series_repeats_a_six_speed_shift_after_each_reset():
    """Each test-cell reset puts plant and TCU back in the shift's start gear: the same 3-4, measured on its pair."""
    from shiftbench.tools.running.series import run_series
    result = run_series(make_setup(Scenario(gearbox="six-speed", shift="3-4", pedal=0.3, speed=13.1, shifts=2)))
    first, second = result.rows
    assert first["complete"] and second["complete"], result.rows
    assert second["shift_time_s"] == pytest.approx(first["shift_time_s"], abs=1e-9) == pytest.approx(1.020)
