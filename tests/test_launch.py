"""Launch from standstill and stop again (issue 23, docs/drive.md): first gear's element as the launch clutch.

Lockstep over the in-process bus: the plant (standstill start, the map engine idling on the engine
controller's idle-speed controller), the TCU with its launch control on, and a driver sending
``BenchDriver`` (pedal) each cycle; the wheel brake is the plant's (:meth:`PlantNode.set_brake`).
Bounds of the issue: the car reaches 5 m/s with the element locked, the engine never below 0.8 x
idle, standing on the brake with the pedal released the car does not creep and the engine idles,
and the clutch energy of a launch is what physics says: with the engine held at the launch speed and
the output side accelerating from rest to it, the element turns half of what the engine delivers
through it into heat.
"""
import numpy as np
import pytest

from shiftbench.dbc import contract
from shiftbench.dbc.enums import Lever
from shiftbench.errors import ParameterError
from shiftbench.gearbox import REVERSE, load_gearbox
from shiftbench.plant import PlantParams
from shiftbench.plant import model as m
from shiftbench.plant.engine import RPM, EngineParams
from shiftbench.plant.node import CONSUMES as PLANT_CONSUMES
from shiftbench.plant.node import PlantNode
from shiftbench.plant.powertrain import initial_state, standstill_state, step
from shiftbench.port import Port
from shiftbench.tcu.calibration import Calibration
from shiftbench.tcu.launch import LaunchControl, LaunchState
from shiftbench.tcu.node import TcuNode, consumed_frames
from shiftbench.tcu.transmission import Transmission
from shiftbench.tools.running.driver import ConstantDriver
from shiftbench.tools.running.lockstep import VirtualBuses, run_lockstep
from shiftbench.tcu.signals import Measurements, ShiftPhase
from shiftbench.tools.cli import main
from shiftbench.tools.running.scenario import Scenario, make_setup, setup_from_tables

C = contract()
DT = C.loop_time
SIX = load_gearbox("six-speed")
MAP = EngineParams(mode="map")
IDLE = MAP.idle_speed * RPM   # rad/s
CAL = Calibration()
BRAKE = 1500.0   # N m at the wheels: a driver holding the car (2.9 m/s^2 from speed)
T_PRESS = 1.0    # s, the driver releases the brake and presses the pedal


def drive(profile, seconds, gearbox=SIX, trace=None):
    """Plant and TCU (launch on) from standstill; ``profile(t)`` -> (pedal, wheel brake N m[, lever]) (lever D
    unless given).  Returns the truth and, per cycle, the launch controller's state; ``trace`` (a list) receives per
    cycle the TCU's (status gear, active pair, measured w_2) and the plant's (pair, true w_2 at the cycle's end)."""
    box = dict(gearbox=gearbox) if gearbox is not None else {}
    pedal0, brake0, *_ = profile(0.0)
    with VirtualBuses("launch") as buses:
        plant = PlantNode(Port(buses.bus(), PLANT_CONSUMES, truth_bus=buses.bus("truth")), PlantParams(), None, DT,
                          None, 0.0, CAL.P_hold, engine=MAP, pedal=pedal0, brake=brake0, **box)
        tcu = TcuNode(Port(buses.bus(), consumed_frames("sensor")), "hybrid", "torque", "sensor", CAL, DT,
                      shift_types=True, launch=True, standing=True, **box)
        driver = ConstantDriver(Port(buses.bus(), ()), lambda: plant.cycle, pedal=pedal0)

        class Bench:
            def service(self, timeout):
                pedal, brake, *lever = profile(plant.cycle * DT)
                driver.values["Pedal"] = pedal
                driver.values["Lever"] = int(lever[0] if lever else Lever.D)
                if brake != plant.brake:
                    plant.set_brake(brake)
                driver.service(timeout)

        truth, states = [plant.last_truth], []

        def record():
            truth.append(plant.last_truth)
            states.append(tcu.strategy.launch.state)
            if trace is not None:
                meas, _, status = tcu.last
                trace.append((status.gear, tcu.strategy.active_pair, meas.w_2, plant.state.pair,
                              float(plant.last_truth["w_2"][-1])))

        run_lockstep(plant, [Bench(), tcu], round(seconds / DT), record)
        assert not tcu.summary.faults and not tcu.refused   # the launch is no fault and asks for no shift
        assert plant.state.slots[0] == (gearbox or PlantParams().gearbox()).pair(1)[0]   # the launch element: slot 1
    return np.concatenate(truth), np.array(states)


def launch(pedal):
    return lambda t: (0.0, BRAKE) if t < T_PRESS else (pedal, 0.0)


@pytest.fixture(scope="module", params=[0.3, 0.8])
def launched(request):
    pedal = request.param
    return pedal, *drive(launch(pedal), {0.3: 10.0, 0.8: 4.0}[pedal])


def test_standing_on_the_brake_the_car_does_not_creep_and_the_engine_idles(launched):
    _, truth, states = launched
    held = truth[truth["t"] < T_PRESS]
    assert np.max(np.abs(held["V"])) < 0.01                           # m/s: held, not creeping
    assert np.all(held["lock_1"] == 0) and np.max(held["P_c1"]) < 1.05 * CAL.P_kiss   # open at kiss pressure
    idling = held[held["t"] > 0.3]
    assert np.max(np.abs(idling["w_e"] - IDLE)) < 30 * RPM            # within 30 rpm of idle
    assert np.all(states[:round(T_PRESS / DT) - 1] == LaunchState.KISS)


def test_the_car_launches_to_5_m_s_with_the_element_locked_and_no_stall(launched):
    pedal, truth, states = launched
    k5 = np.argmax(truth["V"] >= 5.0)
    assert truth["V"][k5] >= 5.0 and truth["lock_1"][k5] == 1
    assert states[-1] == LaunchState.LOCKED
    assert np.min(truth["w_e"]) > 0.8 * IDLE
    # one lock, kept: the element does not chatter after closing
    lock = truth["lock_1"]
    assert np.count_nonzero(np.diff(lock) != 0) == 1
    # while it slips the engine holds the launch speed the pedal asks for (after the engine has come up to it)
    t_lock = truth["t"][np.argmax(lock == 1)]
    target = LaunchControl(CAL, DT).target(pedal)
    slipping = truth[(truth["t"] > T_PRESS + 1.0) & (truth["t"] < t_lock - 0.1)]
    assert np.max(np.abs(slipping["w_e"] - target)) < 0.1 * target


def test_the_launch_clutch_energy_is_half_what_the_engine_delivers_through_it(launched):
    """Engine held at w_L, output side from rest to w_L under the element's torque T_c over t_slip: the element
    passes T_c w_L t_slip and turns half of it into heat.  What the engine delivers through it is its work less
    what the engine side (I_e + I_1) stored speeding up to w_L and the damper lost."""
    _, truth, _ = launched
    i0 = np.argmax(truth["t"] >= T_PRESS)
    i1 = np.argmax(truth["lock_1"] == 1)
    a, b = truth[i0], truth[i1]
    E_clutch = b["E_clutch_1"] - a["E_clutch_1"]
    J = PlantParams().I_e + SIX.I_1
    through = (b["W_engine"] - a["W_engine"]) - 0.5 * J * (b["w_e"] ** 2 - a["w_e"] ** 2) - (b["E_damper"] - a["E_damper"])
    assert E_clutch > 1e3                              # J: a launch's heat, not the kiss drag's
    assert 0.45 < E_clutch / through < 0.55


def test_slowing_to_a_stop_the_element_opens_and_the_engine_keeps_idling():
    t_brake = 3.2   # s: launched at pedal 0.8, locked above 5 m/s by then
    truth, states = drive(lambda t: (0.0, BRAKE) if t < T_PRESS else (0.8, 0.0) if t < t_brake else (0.0, BRAKE),
                          9.0)
    at_brake = truth[np.argmax(truth["t"] >= t_brake)]
    assert at_brake["V"] > 5.0 and at_brake["lock_1"] == 1
    after = truth[truth["t"] >= t_brake]
    stopped = after[after["t"] > 7.0]
    assert np.max(np.abs(stopped["V"])) < 0.01 and np.all(stopped["lock_1"] == 0)
    assert np.min(after["w_e"]) > 0.8 * IDLE
    assert np.max(np.abs(stopped["w_e"] - IDLE)) < 100 * RPM
    k_open = np.argmax((after["lock_1"] == 0))
    assert after["w_1"][k_open] > IDLE                 # opened before the input fell to idle
    assert states[-1] == LaunchState.KISS


def test_the_two_speed_launches_on_c1():
    truth, states = drive(launch(0.5), 7.0, gearbox=None)
    k5 = np.argmax(truth["V"] >= 5.0)
    assert truth["V"][k5] >= 5.0 and states[-1] == LaunchState.LOCKED and truth["lock_1"][-1] == 1
    assert np.min(truth["w_e"]) > 0.8 * IDLE


# --- bus-free pieces -------------------------------------------------------------------------------------------
def test_standstill_state():
    s = initial_state(PlantParams(), V=0.0, gearbox=SIX, w_idle=IDLE, T_brake=BRAKE)
    assert s.y[m.Y_WE] == s.y[m.Y_W1] == IDLE and not s.y[m.Y_W2] and not s.y[m.Y_V] and not s.y[m.Y_PC1]
    assert s.gear == 0 and s.pair == 1 and s.z[m.Z_FILL1] == m.FILL_DONE and s.z[m.Z_FILL2] == m.FILL_NONE
    truth = step(s, CAL.P_kiss, 0.0, 1.0, 4, T_e=0.0)   # no engine torque, the kiss drag only: it stays
    assert np.max(np.abs(truth["V"])) < 1e-3 and abs(truth["w_e"][-1] - IDLE) < 0.02 * IDLE
    with pytest.raises(ParameterError, match="standstill start, which needs the engine's idle speed"):
        initial_state(PlantParams(), V=0.0)
    with pytest.raises(ParameterError, match="first gear"):
        initial_state(PlantParams(), V=0.0, gearbox=SIX, gear=2, w_idle=IDLE)


def test_a_standstill_start_needs_the_map_engine(tmp_path, capsys):
    with VirtualBuses("launch-refused") as buses:
        with pytest.raises(ParameterError, match="needs the map engine"):
            PlantNode(Port(buses.bus(), PLANT_CONSUMES), PlantParams(), None, DT, speed=0.0)
    with pytest.raises(ParameterError, match="needs the map engine"):
        make_setup(Scenario(speed=0.0))
    with pytest.raises(ParameterError, match=r"give 0 \(a standstill start\) or at least 0.5"):
        Scenario(speed=0.2)
    assert make_setup(Scenario(speed=0.0, gearbox="six-speed")).engine.is_map   # a gearbox file: the map engine
    assert setup_from_tables({"scenario": {"speed": 0.0}, "engine": {"mode": "map"}}).engine.is_map
    assert main(["simulate", "--speed", "0", "--log", str(tmp_path / "never.blf")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "needs the map engine" in err[0]


def meas(w_1, w_2, T_e=0.0):
    return Measurements(cycle=0, t=0.0, w_1=w_1, w_2=w_2, w_wf=0.0, T_e=T_e, w_e=w_1, P_c1=0.0, P_c2=0.0)


def test_launch_control_states():
    cal = CAL.for_pair(SIX, 1)
    lc = LaunchControl(cal, DT)
    assert lc.update(2 * cal.launch_open_speed, 2 * cal.launch_open_speed * cal.R_1, 50.0, 0.5) is None   # locked
    assert lc.update(IDLE, 0.0, 0.0, 0.0) == cal.P_kiss and lc.state == LaunchState.KISS
    P = lc.update(IDLE, 0.0, 30.0, 0.5)   # engine below the launch speed: less than the engine torque
    assert lc.state == LaunchState.SLIP and cal.P_kiss <= P < 30.0 / (cal.A_1 * cal.mu_1)
    w = lc.target(0.5)
    assert lc.update(w + 20.0, 0.0, 30.0, 0.5) > 30.0 / (cal.A_1 * cal.mu_1)   # above it: more
    for _ in range(cal.launch_lock_cycles - 1):
        assert lc.update(w, (w - 1.0) * cal.R_1, 30.0, 0.5) is not None
    assert lc.update(w, (w - 1.0) * cal.R_1, 30.0, 0.5) is None and lc.engaged
    transmission = Transmission("hybrid", "accel", CAL, DT, gearbox=SIX, shift_types=True, launch=True)
    transmission.launch.update(IDLE, 0.0, 0.0, 0.0)
    accepted, reason = transmission.request_shift(2, meas(IDLE, 0.0))
    assert not accepted and reason.startswith("launching")
    with pytest.raises(ParameterError, match="launch_speed_min"):
        Calibration(launch_open_speed=130.0)


@pytest.mark.parametrize("first_rpm, ready", [(1400.0, True), (1600.0, False)])
def test_a_2_1_near_a_stop_goes_to_first_gears_kiss_point_instead(first_rpm, ready):
    """Below launch_ready_speed (1500 rpm of first gear's input) the 2-1 is no shift: second's element is commanded
    off and first's to its kiss point, the launch control in KISS (a press of the pedal launches from there); above
    it the 2-1 is the coast downshift it was."""
    cal = CAL.for_pair(SIX, 1)
    transmission = Transmission("hybrid", "accel", CAL, DT, gearbox=SIX, gear=2, shift_types=True, launch=True)
    w_2 = first_rpm * RPM * cal.R_1
    here = meas(w_2 / cal.R_2, w_2, T_e=-10.0)
    transmission.update(here, None)
    accepted, _ = transmission.request_shift(1, here)
    commands, status = transmission.update(here, None)
    assert accepted and transmission.active_pair == 1
    if ready:
        assert (status.gear, status.phase) == (1, ShiftPhase.IDLE) and transmission.launch.state == LaunchState.KISS
        assert (commands.P_d1, commands.P_d2) == (cal.P_kiss, 0.0)
        # the pedal: a launch from the rolling car, the engine (785 rpm) below first gear's output side (1400 rpm):
        # it comes up on its own torque, the element stays at kiss and does not close across the slip
        for _ in range(2 * cal.launch_lock_cycles):
            P = transmission.update(here, None, pedal=0.3)[0].P_d1
        assert transmission.launch.state == LaunchState.SLIP and P == cal.P_kiss
    else:
        assert (status.gear, status.target_gear, status.phase) == (2, 1, ShiftPhase.FILL)
        assert transmission.current.name == "coast-down" and transmission.launch.engaged


def garage(t):
    """N until 1 s, D (the garage shift N -> D), N at 2.5 s, R at 3.5 s (N -> R), D at 5 s (R -> D), braked at idle
    until the pedal (0.8) at 6.5 s."""
    lever = Lever.N if t < 1.0 else Lever.D if t < 2.5 else Lever.N if t < 3.5 else Lever.R if t < 5.0 else Lever.D
    return (0.0, BRAKE, lever) if t < 6.5 else (0.8, 0.0, lever)


GARAGE_TRACE = []


@pytest.fixture(scope="module")
def garaged():
    GARAGE_TRACE.clear()
    return drive(garage, 9.0, trace=GARAGE_TRACE)


def kiss_output_torque(gear):
    """N m on the output shaft of the launch element D at its kiss pressure in ``gear`` (1 or REVERSE)."""
    D = SIX.element("D")
    return CAL.P_kiss * D.A * D.mu_static / (SIX.ratio(gear) * SIX.final_drive)


@pytest.mark.parametrize("t_lever, gear", [(1.0, 1), (3.5, REVERSE)], ids=["N-D", "N-R"])
def test_the_garage_shifts_n_to_d_and_n_to_r_engage_the_launch_element_without_a_shock(garaged, t_lever, gear):
    """Braked at idle, pedal 0: the exhausted launch element (D, in first gear with A held, in reverse with B held)
    refills over its fill time (0.25 s) at the kiss command and rises to the kiss pressure.  Bounds (docs/metrics.md,
    "Garage engagement"): engaged within the fill time + 4 / (zeta omega_n) of the actuator + two cycles for the
    lever's frame and the command (0.40 s); the output torque never above its steady level by more than the
    actuator's overshoot at zeta 0.7 (4.6 %: ratio <= 1.1); the car does not move (< 1 cm/s); the engine idles
    (within 30 rpm).  In reverse the output torque is negative: the car is held from rolling backwards."""
    from shiftbench.tools.logs.metrics import garage_metrics
    truth, states = garaged
    g = garage_metrics(truth, t_lever, t_lever + 1.0)
    D = SIX.element("D")
    assert g["steady_output_torque"] == pytest.approx(kiss_output_torque(gear), rel=0.01)   # measured 3.78, -3.08 N m
    assert D.fill_time < g["garage_time_s"] <= D.fill_time + 4 / (D.zeta * D.omega_n) + 2 * DT   # measured 0.37 s
    assert g["garage_shock_ratio"] <= 1.1 and g["creep_speed"] < 0.01          # measured 1.00, 0.0002 m/s
    window = truth[(truth["t"] >= t_lever) & (truth["t"] <= t_lever + 1.0)]
    assert np.max(np.abs(window["w_e"] - IDLE)) < 30 * RPM
    k = round(t_lever / DT)
    assert states[k - 2] == LaunchState.NEUTRAL
    gears, pairs, _, plant_pairs, _ = zip(*GARAGE_TRACE[k + 2:k + 60])
    assert set(gears) == {gear} and set(pairs) == set(plant_pairs) == {1 if gear == 1 else REVERSE}


def test_the_garage_shift_r_to_d_keeps_the_launch_element_filled(garaged):
    """R -> D at kiss: the element shared by reverse and first gear stays filled (commanded at kiss throughout), the
    held element swaps (B for A) and the output torque turns from reverse's kiss torque to first's within the
    actuator's settling, 4 / (zeta omega_n) + two cycles (0.13 s), without overshoot."""
    from shiftbench.tools.logs.metrics import garage_metrics
    truth, states = garaged
    g = garage_metrics(truth, 5.0, 6.0)
    D = SIX.element("D")
    assert g["steady_output_torque"] == pytest.approx(kiss_output_torque(1), rel=0.01)
    assert g["garage_time_s"] <= 4 / (D.zeta * D.omega_n) + 2 * DT            # measured 0.10 s
    assert g["garage_shock_ratio"] <= 1.1 and g["creep_speed"] < 0.01
    part = truth[(truth["t"] >= 5.0) & (truth["t"] <= 6.0)]
    assert np.min(part["P_c1"]) > 0.5 * CAL.P_kiss                             # never exhausted: no refill
    k = round(5.0 / DT)
    assert GARAGE_TRACE[k - 2][1] == REVERSE and GARAGE_TRACE[k + 2][1] == 1 and states[k + 2] == LaunchState.KISS


def test_in_neutral_the_element_is_open_and_the_car_stands(garaged):
    """P and N open first gear's element; D -> N at 2.5 s exhausts it within a tenth of a second; after the garage
    shifts a press of the pedal launches forwards."""
    truth, states = garaged
    for lo, hi in ((0.0, 1.0), (2.6, 3.5)):
        part = truth[(truth["t"] > lo) & (truth["t"] <= hi)]
        assert np.max(part["P_c1"]) < 0.5 and np.max(np.abs(part["T_c1"])) < 0.01 * CAL.P_kiss * SIX.element("D").A
        assert np.max(np.abs(part["V"])) < 0.01
    assert np.all(states[round(2.6 / DT):round(3.5 / DT) - 1] == LaunchState.NEUTRAL)
    assert states[-1] == LaunchState.LOCKED and truth["V"][-1] > 2.0


def test_reverse_launches_the_car_backwards_on_the_launch_element():
    """Lever R from standstill, braked, then the pedal at 0.5: reverse's launch control slips D (B held) at the
    launch speed, the car accelerates backwards and the element closes once at reverse's speed ratio
    w_2/w_1 = -1/3.403; the energy balance closes; the TCU measures the output turning backwards (edge-time sensor
    counting down) and reports reverse."""
    from shiftbench.plant.powertrain import energy_residual
    trace = []
    truth, _ = drive(lambda t: (0.0, BRAKE, Lever.R) if t < T_PRESS else (0.5, 0.0, Lever.R), 7.0, trace=trace)
    assert truth["V"][-1] < -5.0                                                # measured -7.9 m/s
    lock = truth["lock_1"]
    assert np.count_nonzero(np.diff(lock) != 0) == 1 and lock[-1] == 1
    locked = truth[lock == 1]
    assert np.max(np.abs(locked["w_2"] / locked["w_1"] - SIX.ratio(REVERSE))) < 1e-9
    assert SIX.ratio(REVERSE) == pytest.approx(-1 / 3.403)
    assert abs(energy_residual(truth)[1]) < 1e-9                                # measured 8e-13
    assert np.min(truth["w_e"]) > 0.8 * IDLE
    gears, pairs, w_2, plant_pairs, true_w2 = (np.array(c) for c in zip(*trace))
    assert np.all(gears[5:] == REVERSE) and np.all(pairs[5:] == REVERSE) and np.all(plant_pairs[5:] == REVERSE)
    # the measured output speed follows the truth backwards (the sensors' frame of a cycle is the next one's input)
    late = slice(round(3.0 / DT), None)
    error = np.abs(w_2[late][1:] - true_w2[late][:-1])
    assert np.max(error) < 0.02 * np.max(np.abs(true_w2[late]))


def test_reverse_engages_only_at_standstill_and_from_first_gears_neutral():
    """Rolling (|w_2| above the reverse speed) the lever at R is neutral; at rest the reverse pair loads with the
    launch element at kiss, the status says reverse; a shift request is refused; lever D leaves it for first
    gear's kiss."""
    transmission = Transmission("hybrid", "accel", CAL, DT, gearbox=SIX, shift_types=True, launch=True,
                                standing=True)
    rolling = meas(IDLE, 5.0)
    commands, status = transmission.update(rolling, None, neutral=True, reverse=True)
    assert (status.gear, transmission.active_pair, commands.P_d1) == (0, 1, 0.0) and not transmission.in_reverse
    commands, status = transmission.update(meas(IDLE, 0.0), None, neutral=True, reverse=True)
    assert (status.gear, status.target_gear, transmission.active_pair) == (REVERSE, REVERSE, REVERSE)
    assert (commands.P_d1, commands.P_d2) == (CAL.P_kiss, 0.0)
    accepted, reason = transmission.request_shift(1, meas(IDLE, 0.0))
    assert not accepted
    commands, status = transmission.update(meas(IDLE, 0.0), None)
    assert (status.gear, transmission.active_pair, commands.P_d1) == (1, 1, CAL.P_kiss) and not transmission.in_reverse
    # the two-speed has no reverse: R stays neutral
    two = Transmission("hybrid", "accel", CAL, DT, shift_types=True, launch=True, standing=True)
    _, status = two.update(meas(IDLE, 0.0), None, neutral=True, reverse=True)
    assert (status.gear, two.active_pair, two.reverse) == (0, 1, None)


def test_the_transmission_reports_neutral_while_the_lever_is_at_p_n_or_r():
    transmission = Transmission("hybrid", "accel", CAL, DT, gearbox=SIX, shift_types=True, launch=True)
    commands, status = transmission.update(meas(IDLE, 0.0), None, neutral=True)
    assert (status.gear, status.target_gear, commands.P_d1, commands.P_d2) == (0, 0, 0.0, 0.0)
    accepted, reason = transmission.request_shift(2, meas(IDLE, 0.0))
    assert not accepted and reason.startswith("launching: first gear's element is neutral")
    commands, status = transmission.update(meas(IDLE, 0.0), None)
    assert (status.gear, commands.P_d1, transmission.launch.state) == (1, CAL.P_kiss, LaunchState.KISS)


@pytest.mark.parametrize("true_fill", [0.15, 0.25, 0.35])
def test_a_fill_pulse_past_the_true_fill_is_the_engagement_shock_the_kiss_command_avoids(true_fill):
    """Open loop on the plant (braked at rest, engine at idle speed with no torque): D exhausted, then either the
    kiss command alone (the garage shift) or a fill pulse at P_fill for the believed 0.25 s first.  The plant's fill
    time does not depend on the command (eq. (21)), so the pulse gains nothing; where the true fill is shorter (the
    fill-time error -0.1 s) or equal (the pulse ends on a cycle after it) its pressure reaches the filled element."""
    from shiftbench.tools.logs.metrics import garage_metrics
    box = SIX.replace(elements=tuple(e.replace(fill_time=true_fill) if e.name == "D" else e for e in SIX.elements))

    def engage(pulse):
        state = standstill_state(PlantParams(), IDLE, box, 1, 0.0, BRAKE)
        step(state, 0.0, 0.0, DT, 4, T_e=0.0)   # the element exhausts
        t0, rows = state.t, []
        for _ in range(60):
            P = CAL.P_fill if pulse and state.t - t0 < 0.25 else CAL.P_kiss
            rows.append(step(state, P, 0.0, DT, 4, T_e=0.0))
        rows = np.concatenate(rows)
        return garage_metrics(rows, t0, rows["t"][-1])

    kiss, pulse = engage(False), engage(True)
    assert kiss["garage_shock_ratio"] <= 1.1 and kiss["creep_speed"] < 1e-3          # measured 1.00, 0.0002 m/s
    assert kiss["garage_time_s"] == pytest.approx(true_fill + 0.1, abs=0.02)           # measured fill + 0.098 s
    # measured ratio 193 (0.15 s), 18 (0.25 s), 1.0 (0.35 s: the pulse ends before the fill does)
    assert pulse["garage_shock_ratio"] > 10 if true_fill <= 0.25 else pulse["garage_shock_ratio"] <= 1.1
