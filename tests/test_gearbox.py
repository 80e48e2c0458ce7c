"""The N-speed gearbox: its file format and checks, the reduction to the chapter-2 model for any pair,
energy and Radau agreement on a shift of each type of the six-speed (docs/gearbox.md)."""
import math

import numpy as np
import pytest

from shiftbench.errors import ParameterError
from shiftbench.gearbox import REVERSE, load_gearbox, shipped_gearboxes
from shiftbench.plant import PlantParams

SIX = """
[gearbox]
name = "test"
gears = ["1", "2", "3"]
gear_ratios = [3.0, 2.0, 1.0]
final_drive_ratio = 3.5
[gearbox.engaged]
1 = ["A", "D"]
2 = ["A", "C"]
3 = ["A", "B"]
[gearbox.elements.A]
capacity = 6.0
omega_n = 50.0
zeta = 0.7
[gearbox.elements.B]
capacity = 6.0
omega_n = 50.0
zeta = 0.7
[gearbox.elements.C]
kind = "brake"
area = 0.01
radius = 0.1
plates = 3
omega_n = 50.0
zeta = 0.7
fill_time = 0.2
[gearbox.elements.D]
kind = "brake"
capacity = 6.0
actuator = "first-order"
tau = 0.03
"""


@pytest.fixture(scope="module")
def six():
    return load_gearbox("six-speed")


def _write(tmp_path, text):
    path = tmp_path / "box.toml"
    path.write_text(text)
    return path


def test_shipped_gearboxes_load_and_the_two_speed_is_table_4_1():
    assert set(shipped_gearboxes()) >= {"two-speed", "six-speed"}
    two = load_gearbox("two-speed")
    p = PlantParams()
    assert two == p.gearbox()
    assert (two.ratios, two.final_drive, two.pair(1)) == ((0.3609, 0.6481), 0.288, ("C1", "C2"))
    C1, C2 = two.elements
    assert (C1.A, C1.mu_static, C1.tau, C1.order, C1.fill_time) == (6.045, 0.17, 0.025, 1, 0.0)
    assert (C2.A, C2.omega_n, C2.zeta, C2.order, C2.fill_time) == (6.045, 2 * math.pi * 8.0, 0.7, 2, 0.3)


def test_six_speed_is_the_lepelletier_matrix_with_the_6hp26_ratios():
    six = load_gearbox("six-speed")
    assert six.gears == tuple("123456")
    assert [round(1 / r, 3) for r in six.ratios] == [4.171, 2.340, 1.521, 1.143, 0.867, 0.691]
    assert round(1 / six.reverse_ratio, 3) == 3.403
    assert {e.name: e.kind for e in six.elements} == {"A": "clutch", "B": "clutch", "E": "clutch",
                                                      "C": "brake", "D": "brake"}
    assert [six.pair(g) for g in range(1, 6)] == [("D", "C"), ("C", "B"), ("B", "E"), ("A", "B"), ("B", "C")]
    assert [six.held(g) for g in range(1, 6)] == [("A",), ("A",), ("A",), ("E",), ("E",)]
    assert six.engaged["R"] == ("B", "D")
    # the geometry gives A = area radius 2 plates 1000: element D 0.01 m^2, 0.1 m, 5 plates
    assert six.element("D").A == pytest.approx(10.0, rel=1e-12)


def test_the_provenance_summary_gives_the_gearbox_back(six):
    for box in (six, load_gearbox("two-speed")):
        assert type(box).from_summary(box.summary()) == box
    assert six.summary()["sha256"] != load_gearbox("two-speed").summary()["sha256"]


def test_a_user_file_loads_with_geometry_and_either_actuator(tmp_path):
    box = load_gearbox(_write(tmp_path, SIX))
    assert box.ratios == pytest.approx((1 / 3, 1 / 2, 1.0))
    assert box.element("C").A == pytest.approx(6.0)
    assert box.element("D").order == 1 and box.element("A").order == 2
    assert box.pair(2) == ("C", "B")
    with pytest.raises(ParameterError, match="top gear"):
        box.pair(3)


@pytest.mark.parametrize("change,message", [
    (("3 = [\"A\", \"B\"]", "3 = [\"B\", \"D\"]"), "the shift 2-3 must swap exactly one element"),
    (("3 = [\"A\", \"B\"]", "3 = [\"A\", \"B\", \"D\"]"), "the shift 2-3 must swap exactly one element"),
    (("3 = [\"A\", \"B\"]", "3 = [\"A\", \"D\"]"), "gears 1 and 3 engage the same elements"),
    (("gear_ratios = [3.0, 2.0, 1.0]", "gear_ratios = [3.0, 1.0, 2.0]"), "speed ratios must increase"),
    (("gears = [\"1\", \"2\", \"3\"]", "gears = [\"1\", \"1\", \"3\"]"), "has a name twice"),
    (("3 = [\"A\", \"B\"]", "3 = [\"A\", \"X\"]"), "engaged.3 names unknown element"),
    (("final_drive_ratio = 3.5", "final_drive_ratio = 3.5\nfinal_drive = 0.3"), "not both"),
    (("tau = 0.03", "tau = 0.03\nomega_n = 40.0"), "omega_n belongs to the other actuator"),
    (("kind = \"brake\"\ncapacity", "kind = \"band\"\ncapacity"), "kind = 'band' must be one of"),
    (("plates = 3", ""), "give capacity, or area, radius and plates"),
    (("capacity = 6.0\nactuator", "capacity = 6.0\nmu_static = 2.0\nactuator"), "mu_static = 2.0"),
    (("[gearbox.elements.A]", "[gearbox.elements.A]\nradius_typo = 1"), "unknown parameter"),
])
def test_bad_files_are_refused_in_one_line_naming_the_key(tmp_path, change, message):
    old, new = change
    assert old in SIX
    with pytest.raises(ParameterError, match=message) as err:
        load_gearbox(_write(tmp_path, SIX.replace(old, new, 1)))
    assert "\n" not in str(err.value)


def test_unknown_names_and_tables_are_refused(tmp_path):
    with pytest.raises(ParameterError, match="neither a shipped gearbox"):
        load_gearbox("seven-speed")
    with pytest.raises(ParameterError, match=r"unknown table\(s\) \[gear\]"):
        load_gearbox(_write(tmp_path, SIX.replace("[gearbox]", "[gear]", 1)))


# --- the reduction in the plant ---------------------------------------------------------------------------
from shiftbench.dbc import contract  # noqa: E402
from shiftbench.plant import initial_state, step  # noqa: E402
from shiftbench.plant.powertrain import standstill_state  # noqa: E402
from shiftbench.plant import model as m  # noqa: E402
from shiftbench.plant.openloop import SHIFT_TYPES, OpenLoopSchedule, simulate_open_loop, simulate_pair_shift  # noqa: E402
from shiftbench.plant.powertrain import energy_residual, grade_force, set_pair  # noqa: E402
from shiftbench.plant.reference import reference_step  # noqa: E402

DT = contract().loop_time
SAMPLES = round(DT / contract().truth_sample_time)
SPEEDS = ("w_e", "w_1", "w_2", "w_wf", "w_wr")


def test_a_six_speed_pair_is_the_chapter_2_model_with_its_numbers(six):
    """Pair 2-3 with the thesis's actuator kinds (slot 1 first order, filled) runs bit-identical to
    PlantParams with R_1 := R_2, R_2 := R_3 and the elements' capacities, friction and actuators."""
    off, on = (six.element(name) for name in six.pair(2))
    off = off.replace(actuator="first-order", tau=0.025, omega_n=None, zeta=None, fill_time=0.0)
    box = six.replace(elements=tuple(off if e.name == off.name else e for e in six.elements))
    chapter_2 = PlantParams(R_1=six.ratios[1], R_2=six.ratios[2], R_d=six.final_drive, I_1=six.I_1, I_2=six.I_2,
                            A_1=off.A, mu_1_static=off.mu_static, mu_1_slope=off.mu_slope, tau_c1=off.tau,
                            A_2=on.A, mu_2_static=on.mu_static, mu_2_slope=on.mu_slope, omega_n=on.omega_n,
                            zeta=on.zeta, dt_c2=on.fill_time)
    pair, state = simulate_pair_shift(PlantParams(), box, 2, "power-on upshift", 8.0, 1.5, DT, SAMPLES)
    two, _ = simulate_pair_shift(chapter_2, None, 1, "power-on upshift", 8.0, 1.5, DT, SAMPLES)
    assert state.slots == ("C", "B") and state.gear == 3   # the shift completed
    assert pair.tobytes() == two.tobytes()


def test_the_default_gearbox_is_the_thesis_open_loop_shift():
    """The two-speed file given explicitly and PlantParams alone: the same truth, byte for byte."""
    params, schedule = PlantParams(), OpenLoopSchedule()
    thesis = simulate_open_loop(params, schedule, 8.0, 1.5, DT, SAMPLES)
    shift, _ = simulate_pair_shift(params, load_gearbox("two-speed"), 1, "power-on upshift", 8.0, 1.5, DT, SAMPLES)
    ref, _ = simulate_pair_shift(params, None, 1, "power-on upshift", 8.0, 1.5, DT, SAMPLES)
    assert shift.tobytes() == ref.tobytes()
    assert thesis["lock_2"][-1] == 1 and len(thesis) == len(shift)


@pytest.fixture(scope="module")
def six_speed_shifts(six):
    """Each shift type on pair 2-3 (element A held) at 8 m/s, by the kernel and by Radau."""
    out = {}
    for kind in SHIFT_TYPES:
        fast, fast_state = simulate_pair_shift(PlantParams(), six, 2, kind, 8.0, 1.5, DT, SAMPLES)
        ref, ref_state = simulate_pair_shift(PlantParams(), six, 2, kind, 8.0, 1.5, DT, SAMPLES,
                                             stepper=reference_step)
        out[kind] = fast, fast_state, ref, ref_state
    return out


@pytest.mark.parametrize("kind", list(SHIFT_TYPES))
def test_each_shift_type_completes_and_agrees_with_radau(six_speed_shifts, kind):
    fast, fast_state, ref, ref_state = six_speed_shifts[kind]
    upshift = SHIFT_TYPES[kind][0]
    target = 3 if upshift else 2
    assert fast_state.gear == ref_state.gear == target
    assert fast["mode_switches"][-1] == ref["mode_switches"][-1] >= 2   # the off-going let go, the on-coming locked
    # speed error against Radau (rtol 1e-9): measured at most 3.8e-5 (power-on up), 3.8e-6 (coast up),
    # 2.7e-5 (power-on down), 2.8e-5 (coast down); the bound is 1e-3
    error = max(float(np.max(np.abs(fast[k] - ref[k]) / np.abs(ref[k]))) for k in SPEEDS)
    assert error < 1e-4
    # the input speed went the way of the shift type: down onto the higher gear, up onto the lower one
    ratio = fast_state.gearbox.ratio(target)
    assert fast["w_1"][-1] == pytest.approx(fast["w_2"][-1] / ratio, rel=1e-12)
    assert (fast["w_1"][-1] < fast["w_1"][0]) == upshift


@pytest.mark.parametrize("kind", list(SHIFT_TYPES))
def test_energy_balance_closes_for_each_shift_type(six_speed_shifts, kind):
    fast = six_speed_shifts[kind][0]
    residual, fraction = energy_residual(fast)
    # both elements slipped and lost energy: the balance is not trivially satisfied
    # (measured 0.81 J, the coast upshift's off-going element, to 4530 J)
    assert fast["E_clutch_1"][-1] > 0.5 and fast["E_clutch_2"][-1] > 0.5
    # of the engine work (negative in coast: the drag): measured at most 6.7e-10; of the clutch energy 3.5e-8
    assert abs(fraction) < 1e-8
    assert abs(residual / (fast["E_clutch_1"][-1] + fast["E_clutch_2"][-1])) < 1e-6


def test_pair_switching_moves_each_element_state_and_an_exhausted_element_fills_again(six):
    _, state = simulate_pair_shift(PlantParams(), six, 2, "power-on upshift", 8.0, 1.5, DT, SAMPLES)
    P_B = state.y[m.Y_PC2]
    assert state.slots == ("C", "B") and state.gear == 3 and P_B > 390   # B at its lock pressure 400 kPa
    set_pair(state, 3)
    assert state.slots == ("B", "E") and state.gear == 3 and state.lock_1 and not state.lock_2
    assert state.y[m.Y_PC1] == P_B and state.z[m.Z_FILL1] == m.FILL_DONE
    assert (state.y[m.Y_PC2], state.z[m.Z_FILL2]) == (0.0, m.FILL_NONE)          # E was exhausted
    assert state.elements == {"A": (600.0, 0.0, m.FILL_DONE, 0.0),              # held at line pressure
                              "C": (0.0, 0.0, m.FILL_NONE, 0.0), "D": (0.0, 0.0, m.FILL_NONE, 0.0)}
    # the kernel now runs the pair 3-4: slot 1 locks w_2 = R_3 w_1, slot 2 slips against R_4
    assert state.p[m.R_1] == six.ratio(3) and state.p[m.R_2] == six.ratio(4)
    t0 = state.t
    rows = np.concatenate([step(state, P_B, 30.0, DT, SAMPLES) for _ in range(int(round(0.4 / DT)))])
    filling = rows["t"] - t0 < six.element("E").fill_time - 1e-9
    # no torque until E's fill time has run out (0.2 s), then it carries
    assert np.all(rows["T_c2"][filling] == 0.0) and np.all(rows["fill_phase"][filling] == m.FILL_FILLING)
    assert rows["T_c2"][-1] > 1.0 and rows["fill_phase"][-1] == m.FILL_DONE


def test_a_pair_without_the_engaged_gear_is_refused(six):
    state = initial_state(PlantParams(), V=8.0, gearbox=six, gear=3)
    assert state.slots == ("B", "E") and state.gear == 3
    with pytest.raises(ParameterError, match=r"pair \(4, 5\) cannot be loaded in gear 3"):
        set_pair(state, 4)
    with pytest.raises(ParameterError, match="top gear"):
        set_pair(state, 6)
    assert state.slots == ("B", "E") and state.gear == 3
    top = initial_state(PlantParams(), V=20.0, gearbox=six, gear=6)
    assert top.slots == ("B", "C") and top.lock_2 and top.gear == 6


def test_the_reverse_pair_is_r_with_third_and_loads_in_neutral_unless_an_element_leaves_under_pressure():
    """Reverse R = B + D swaps one element with third (A + B): the pair (R, 3), slot 1 D (first gear's launch
    element too), slot 2 A, B held; it loads with no gear engaged, the held A entering exhausted, and is refused while
    an element that would leave the slots still carries pressure (the middle of a shift)."""
    box = load_gearbox("six-speed")
    assert box.reverse_partner == 3 and box.pair_gears(REVERSE) == (REVERSE, 3)
    assert box.pair(REVERSE) == ("D", "A") and box.held(REVERSE) == ("B",) and box.ratio(REVERSE) == -1 / 3.403
    assert box.slot_sources(1, REVERSE) == (0, "held")
    assert box.slot_sources(1, REVERSE, neutral=True) == (0, "exhausted")
    with pytest.raises(ParameterError, match="no reverse"):
        load_gearbox("two-speed").pair(REVERSE)
    state = standstill_state(PlantParams(), 80.0, box)
    assert state.gear == 0 and state.elements["A"][0] == box.line_pressure
    set_pair(state, REVERSE)
    assert state.slots == ("D", "A") and state.gear == 0 and state.p[m.R_1] == box.ratio(REVERSE)
    assert (state.y[m.Y_PC2], state.z[m.Z_FILL2]) == (0.0, m.FILL_NONE)
    assert state.elements["B"] == (box.line_pressure, 0.0, m.FILL_DONE, 0.0) and state.elements["C"][0] == 0.0
    state.y[m.Y_PC2] = 50.0
    with pytest.raises(ParameterError, match=r"pair \(1, 2\) cannot be loaded in the middle of a shift"):
        set_pair(state, 1)
    state.y[m.Y_PC2] = 0.0
    set_pair(state, 1)
    assert state.slots == ("D", "C") and state.elements["A"][0] == box.line_pressure


def test_an_actuator_too_fast_for_the_substep_is_refused(six):
    fast = six.element("B").replace(omega_n=900.0, zeta=2.0)
    box = six.replace(elements=tuple(fast if e.name == "B" else e for e in six.elements))
    with pytest.raises(ParameterError, match=r"element B: its actuator \(rate 4.5e\+03 1/s\) needs "
                                             r"PlantParams.max_substep <= 0.000556 s"):
        initial_state(PlantParams(), V=8.0, gearbox=box, gear=2)
    initial_state(PlantParams(max_substep=5e-4), V=8.0, gearbox=box, gear=2)


@pytest.mark.parametrize("refill", [True, False])
def test_an_exhausted_clutch_fills_again_before_it_carries_unless_its_fill_counts_once(refill):
    """The two-speed C2: filled, exhausted (command 0, pressure gone), commanded again: a new fill time, in a
    gearbox with ``refill``; the thesis's two-speed (``refill = false``, eq. (21)'s fill counted from the first
    command) follows the new command at once, as the thesis's Scheme II restart does."""
    params = PlantParams()
    assert params.gearbox().refill is False
    state = initial_state(params, V=8.0, gearbox=params.gearbox().replace(refill=refill))
    run = lambda P_d2, seconds: np.concatenate([step(state, 250.0, P_d2, DT, SAMPLES)
                                                for _ in range(int(round(seconds / DT)))])
    first = run(30.0, 0.5)
    assert first["P_c2"][-1] == pytest.approx(30.0, abs=0.5)
    gone = run(0.0, 0.5)
    assert abs(gone["P_c2"][-1]) < 0.01
    t0 = state.t
    again = run(30.0, 0.5)
    filling = again["t"] - t0 < params.dt_c2 - 1e-9
    if refill:
        assert np.all(again["P_c2"][filling] == 0.0) and np.all(again["T_c2"][filling] == 0.0)
    else:
        assert again["P_c2"][filling][-1] > 20.0
    assert again["P_c2"][-1] > 20.0


def test_grade_slows_the_quasi_steady_start_by_its_force_over_the_equivalent_mass():
    params = PlantParams()
    flat = initial_state(params, V=8.0)
    hill = initial_state(params, V=8.0, grade=10.0)
    a = lambda s: m.derivatives(s.y, s.z, s.p, 250.0, 0.0, params.T_e)[0][m.Y_V]
    F_g = grade_force(params.M_h, 10.0)
    assert F_g == pytest.approx(params.M_h * 9.80665 * 0.1 / math.sqrt(1.01), rel=1e-12)
    p = params
    M_eq = (p.M_h + p.I_wf / p.h_f**2 + p.I_wr / p.h_r**2 + p.I_2 / (p.h_f * p.R_d)**2
            + (p.I_1 + p.I_e) / (p.h_f * p.R_d * p.R_1)**2)
    # measured 2.0e-3 apart: the tire slips (the driven wheel turns ~0.3 % faster than V/h_f) are not in M_eq
    assert a(flat) - a(hill) == pytest.approx(F_g / M_eq, rel=4e-3)
    assert a(flat) - a(hill) < F_g / p.M_h


def test_a_quasi_steady_start_near_zero_acceleration_is_found_and_steady(six):
    """Sixth at 35 N m (the 2-litre map at pedal 0.3) is near the road load: the tire slips are ~0.15 %, fsolve stops
    short of its step tolerance (round-off) at a point that solves the balance; it is taken, and it is steady."""
    params = PlantParams()
    for rpm in range(1600, 3001, 200):
        V = rpm / (60 / (2 * math.pi)) * six.ratio(6) * six.final_drive * params.h_f
        state = initial_state(params, V=V, P_c1=600.0, T_e=35.0, gearbox=six, gear=6)
        d, _ = m.derivatives(state.y, state.z, state.p, 0.0, 600.0, 35.0)
        # engine and input turn together, the output at R_6 times the input, the shafts' torques constant
        assert d[m.Y_WE] == pytest.approx(d[m.Y_W1], abs=1e-9)
        assert d[m.Y_W2] == pytest.approx(six.ratio(6) * d[m.Y_W1], abs=1e-9)
        assert abs(d[m.Y_TI]) < 1e-6 and abs(d[m.Y_TS]) < 1e-6, rpm
        assert -0.3 < d[m.Y_V] < 0, rpm   # measured -0.012 (1600 rpm) to -0.28 m/s^2 (3000 rpm): the road load wins


def test_road_load_energy_closes_and_the_brakes_hold_the_car_at_standstill():
    params = PlantParams()
    state = initial_state(params, V=2.0, T_e=0.0, grade=-3.0, T_brake=1500.0)
    rows = np.concatenate([step(state, 250.0, 0.0, DT, SAMPLES, T_e=0.0) for _ in range(int(round(3.0 / DT)))])
    # the car stops downhill against the brakes and stays, creeping as the regularised law allows: the brake
    # torque T_b v / sqrt(v^2 + v_reg^2) balances the grade's F_g h at v = v_reg x / sqrt(1 - x^2), x = F_g h / T_b
    assert rows["V"][0] < 2.0 and np.all(rows["V"] > 0)
    x = abs(grade_force(params.M_h, -3.0)) * params.h_f / 1500.0
    creep = params.v_reg * x / math.sqrt(1 - x * x)
    assert rows["V"][-1] == pytest.approx(creep, rel=0.02)     # measured 0.0100 m/s, 0.6 % above
    assert np.all(np.abs(rows["V"][-60:] - creep) < 0.05 * creep)
    with np.errstate(divide="ignore"):   # no engine work to compare with
        residual, _ = energy_residual(rows)
    assert abs(residual) < 1e-9 * rows["E_kinetic"][0]        # measured 1.5e-14 of it


# --- the plant node on an N-speed gearbox (lockstep over the in-process shared bus) -----------------------
from shiftbench.dbc.enums import RejectReason  # noqa: E402
from shiftbench.plant.node import CONSUMES, PlantNode  # noqa: E402
from shiftbench.plant.openloop import pair_shift  # noqa: E402
from shiftbench.port import Port  # noqa: E402
from shiftbench.tools.running.lockstep import VirtualBuses, run_lockstep  # noqa: E402


class OpenLoopTcu:
    """A TCU that answers each plant cycle's PlantPressures with an open-loop schedule's TcuPressureCmd on the
    pair ``pair`` (its ActivePair), or with ``hold`` (P_d1, P_d2) once set."""

    def __init__(self, port, commands, pair):
        self.port, self.commands, self.pair, self.hold, self.pressures = port, commands, pair, None, {}

    def service(self, timeout):
        while (frame := self.port.recv(timeout)) is not None:
            k = int(frame.signals["PlantCycle"])
            self.pressures[k] = frame.signals["PressureC1"], frame.signals["PressureC2"]
            P_d1, P_d2 = self.hold or self.commands(k * DT)
            self.port.send("TcuPressureCmd", {"P_d1": P_d1, "P_d2": P_d2, "CycleEcho": k, "ActivePair": self.pair})


def test_the_plant_node_runs_a_six_speed_shift_and_switches_the_pair_on_active_pair(six):
    _, T_e, commands = pair_shift(PlantParams(), six, 2, "power-on upshift", 8.0)
    direct, _ = simulate_pair_shift(PlantParams(), six, 2, "power-on upshift", 8.0, 1.5, DT, SAMPLES)
    with VirtualBuses("i22-plant-node") as buses:
        plant = PlantNode(Port(buses.bus(), CONSUMES), gearbox=six, gear=2, truth=False)
        tcu = OpenLoopTcu(Port(buses.bus(), ("PlantPressures",)), commands, pair=2)
        rows = []
        run = lambda seconds: run_lockstep(plant, [tcu], int(round(seconds / DT)),
                                           after_cycle=lambda: rows.append(plant.last_truth))
        run(1.5)
        truth = np.concatenate(rows)
        state = plant.state
        # the node is the model: the same shift (its commands quantised to the DBC's 0.05 kPa on the way)
        assert state.slots == ("C", "B") and state.gear == 3
        for name in SPEEDS:
            assert np.max(np.abs(truth[name] - direct[name]) / np.abs(direct[name])) < 1e-5, name
        # the pressure sensors report the slots: C and B, at the cycle's start
        k = int(round(1.0 / DT))
        assert tcu.pressures[k] == pytest.approx((max(direct["P_c1"][k * SAMPLES - 1], 0), direct["P_c2"][k * SAMPLES - 1]),
                                                 abs=0.25)   # PressureC1/C2 resolution 0.5 kPa
        # ActivePair 3: B moves to slot 1 at its pressure, E (exhausted) is slot 2
        P_B = float(state.y[m.Y_PC2])
        tcu.pair, tcu.hold = 3, (P_B, 0.0)
        run(0.1)
        assert plant.state.slots == ("B", "E") and plant.state.gear == 3
        assert plant.state.y[m.Y_PC1] == pytest.approx(P_B, abs=0.05) and plant.state.y[m.Y_PC2] == 0.0
        assert tcu.pressures[plant.cycle - 1][0] == pytest.approx(P_B, abs=0.25)
        assert plant.port.rejected() == 0
        # a pair without the engaged gear is refused as out of range: the slots stay
        for refused in (5, 1):
            tcu.pair = refused
            run(0.032)
            assert plant.state.slots == ("B", "E") and plant.state.gear == 3
        assert plant.port.receiver.rejects["TcuPressureCmd"][RejectReason.RANGE] == 4   # 2 cycles each
        # the reverse pair (R, 3) holds third too: A (held) in slot 2 at line pressure and locked, D exhausted
        tcu.pair, tcu.hold = 15, (0.0, six.line_pressure)
        run(0.032)
        assert plant.state.slots == ("D", "A") and plant.state.gear == 3 and plant.state.lock_2
        assert plant.state.y[m.Y_PC2] == pytest.approx(six.line_pressure, abs=0.05)
        tcu.pair, tcu.hold = 3, (P_B, 0.0)
        run(0.032)
        assert plant.state.slots == ("B", "E") and plant.state.gear == 3
        # neutral (0): both slots exhausted, the gear lets go
        tcu.pair = 0
        run(0.3)
        assert plant.state.gear == 0 and plant.state.y[m.Y_PC1] < 1.0
