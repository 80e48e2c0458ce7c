"""The selector lever at speed (docs/shift-types.md, "Garage shifts"): N opens the gear the car rolls in, and back at
D the gear the schedule names for the speed engages from open (``RollingEngagement``).

Lockstep over the in-process bus: the six-speed plant on the move (the map engine, no brakes), the TCU with its
schedule and launch control, a driver holding the pedal and moving the lever (D until 1 s, N until 3 s, D after).
The physics of the engagement: with the car's inertia far above the engine's, the element takes the engine (and
input) from its neutral speed to the gear's synchronous speed and turns into heat what that costs, 1/2 J dw^2
with J = I_e + I_1 (the engine's own torque adds or takes a little).
"""
import numpy as np
import pytest

from shiftbench.dbc import contract
from shiftbench.dbc.enums import Lever
from shiftbench.gearbox import NEUTRAL, load_gearbox
from shiftbench.plant import PlantParams
from shiftbench.plant.engine import RPM, EngineParams
from shiftbench.plant.node import CONSUMES as PLANT_CONSUMES
from shiftbench.plant.node import PlantNode
from shiftbench.port import Port
from shiftbench.tcu.calibration import Calibration
from shiftbench.tcu.node import TcuNode, consumed_frames
from shiftbench.tcu.schedule import load_schedule
from shiftbench.tcu.signals import Measurements, ShiftPhase
from shiftbench.tcu.transmission import Transmission
from shiftbench.tools.running.driver import ConstantDriver
from shiftbench.tools.running.lockstep import VirtualBuses, run_lockstep

C = contract()
DT = C.loop_time
SIX = load_gearbox("six-speed")
CAL = Calibration()
T_N, T_D = 1.0, 3.0   # s: the lever to N, back to D


def roll(speed, gear, pedal, seconds=4.5):
    """Plant and TCU on the move in ``gear`` at ``speed`` (m/s), ``pedal`` held; the lever D, N at T_N, D at T_D.
    Returns the truth and, per cycle, (t, status gear, status phase, strategy name, plant gear)."""
    low = min(gear, SIX.top - 1)
    pair = CAL.for_pair(SIX, low)
    hold = pair.P_hold if gear == low else pair.P_full
    with VirtualBuses("lever") as buses:
        plant = PlantNode(Port(buses.bus(), PLANT_CONSUMES, truth_bus=buses.bus("truth")), PlantParams(), None, DT,
                          None, speed, hold, engine=EngineParams(mode="map"), pedal=pedal, gearbox=SIX, gear=gear)
        tcu = TcuNode(Port(buses.bus(), consumed_frames("sensor")), "hybrid", "torque", "sensor", CAL, DT,
                      gearbox=SIX, gear=gear, schedule=load_schedule("six-speed"), launch=True)
        driver = ConstantDriver(Port(buses.bus(), ()), lambda: plant.cycle, pedal=pedal)

        class Lever_:
            def service(self, timeout):
                t = plant.cycle * DT
                driver.values["Lever"] = int(Lever.N if T_N <= t < T_D else Lever.D)
                driver.service(timeout)

        truth, trace = [plant.last_truth], []

        def record():
            truth.append(plant.last_truth)
            _, _, status = tcu.last
            trace.append((plant.cycle * DT, status.gear, status.phase, tcu.strategy.current.name, plant.state.gear))

        run_lockstep(plant, [Lever_(), tcu], round(seconds / DT), record)
        assert not tcu.summary.faults and not tcu.refused and plant.port.rejected() == 0
        # the adaptation (detecting) judged every shift and not the engagement from neutral
        shifts = sum(1 for a, b in zip(trace, trace[1:]) if not a[2].active and b[2].active and b[3] != "engage")
        assert sum(tcu.adaptation.tally.values()) == shifts
    return np.concatenate(truth), trace


@pytest.mark.parametrize("speed, gear, engaged", [(20.0, 4, 5), (30.0, 6, 6), (10.0, 3, 3)],
                         ids=["4th-20m/s", "6th-30m/s", "3rd-10m/s"])
def test_neutral_at_speed_opens_the_gear_and_d_engages_the_scheduled_one(speed, gear, engaged):
    """Pedal released: N (after the shift under way, if any) opens the gear, the engine falls towards idle; D
    engages the schedule's gear of the speed, its element pulling the engine up to synchronism: locked within its
    believed fill time + sync_time + 0.1 s (measured 0.60-0.66 s), its heat 1/2 J dw^2 within 10 % (measured
    0.2-4.6 %), the other element of the pair never commanded."""
    truth, trace = roll(speed, gear, 0.0)
    t = truth["t"]
    neutral = [row for row in trace if T_N + 0.3 <= row[0] < T_D]
    assert {row[1] for row in neutral} == {NEUTRAL} and {row[4] for row in neutral} == {NEUTRAL}
    part = truth[(t > T_N + 0.5) & (t < T_D)]
    assert np.max(np.abs(part["T_c1"])) < 0.5 and np.max(np.abs(part["T_c2"])) < 0.5   # open: no torque
    engaging = [row for row in trace if row[0] >= T_D and row[3] == "engage"]
    t_lock = next(row[0] for row in engaging if row[1] == engaged)
    assert all(row[1] == engaged and row[4] == engaged for row in trace if row[0] >= t_lock + DT)
    low = min(engaged, SIX.top - 1)
    cal = CAL.for_pair(SIX, low)
    fill = cal.fill_time_1 if engaged == low else cal.fill_time
    assert t_lock - T_D <= fill + cal.sync_time + 0.1
    window = truth[(t >= T_D) & (t <= t_lock + 0.3)]
    slot = "E_clutch_1" if engaged == low else "E_clutch_2"
    other = "E_clutch_2" if engaged == low else "E_clutch_1"
    heat = window[slot][-1] - window[slot][0]
    at = lambda ti: truth[np.argmin(np.abs(t - ti))]
    dw = at(t_lock)["w_1"] - at(T_D)["w_1"]
    assert dw > 300 * RPM                                                       # pulled up: measured 465-1060 rpm
    assert heat == pytest.approx(0.5 * (CAL.I_e + CAL.I_1) * dw**2, rel=0.10)
    assert window[other][-1] - window[other][0] == 0.0


def test_with_the_pedal_the_engine_revs_in_neutral_and_the_element_holds_it_back():
    """Pedal 0.2 in neutral: the engine revs up free (to 3000 rpm); back at D the element slips the other way,
    taking it down to fifth's synchronous speed, and locks."""
    truth, trace = roll(20.0, 4, 0.2)
    t = truth["t"]
    revved = truth[(t > T_D - 0.1) & (t < T_D)]["w_e"].max()
    t_lock = next(row[0] for row in trace if row[0] >= T_D and row[3] == "engage" and row[1] == 5)
    after = truth[np.argmin(np.abs(t - t_lock))]
    assert revved > after["w_1"] + 500 * RPM and after["lock_1"] == 1
    assert t_lock - T_D <= CAL.for_pair(SIX, 5).fill_time_1 + CAL.sync_time + 0.1


def meas(w_1, w_2, P=0.0):
    return Measurements(cycle=0, t=0.0, w_1=w_1, w_2=w_2, w_wf=0.0, T_e=0.0, w_e=w_1, P_c1=P, P_c2=P)


def test_the_transmission_opens_a_gear_only_between_shifts_and_refuses_shifts_in_neutral():
    transmission = Transmission("hybrid", "accel", CAL, DT, gearbox=SIX, gear=3, shift_types=True, launch=True)
    here = meas(250.0, 250.0 * SIX.ratio(3), P=300.0)
    transmission.update(here, None)
    assert transmission.request_shift(4, here)[0]
    commands, status = transmission.update(here, None, neutral=True)   # a shift under way: it goes on
    assert status.phase == ShiftPhase.FILL and not transmission.rolling_neutral
    two = Transmission("hybrid", "accel", CAL, DT, gearbox=SIX, gear=3, shift_types=True, launch=True)
    commands, status = two.update(here, None, neutral=True)
    assert two.rolling_neutral and (status.gear, commands.P_d1, commands.P_d2) == (NEUTRAL, 0.0, 0.0)
    accepted, reason = two.request_shift(4, here)
    assert not accepted and reason.startswith("neutral")
    # back at D on another pair: it waits until both elements read open, then engages from the next cycle
    commands, _ = two.update(here, None, drive_gear=5)
    assert two.rolling_neutral and (commands.P_d1, commands.P_d2) == (0.0, 0.0)
    two.update(meas(250.0, 250.0 * SIX.ratio(3)), None, drive_gear=5)
    assert not two.rolling_neutral and two.current.name == "engage" and two.active_pair == 5
    commands, status = two.update(meas(250.0, 250.0 * SIX.ratio(3)), None)
    assert (status.gear, status.target_gear, status.phase) == (NEUTRAL, 5, ShiftPhase.FILL)
    assert (commands.P_d1, commands.P_d2) == (CAL.P_kiss, 0.0)


def test_an_engagement_from_neutral_is_no_shift_of_a_log():
    """``analyze`` finds shifts where the TCU's phase leaves rest; one that leaves it in neutral (Gear 0) is the
    engagement from neutral, not a single-step shift, and is left out of both accounts."""
    from shiftbench.tools.logs.metrics import find_shifts, tcu_shifts
    phase = [0, 1, 3, 4, 4, 4, 1, 3, 4, 4]
    gear = [4, 4, 4, 5, 0, 0, 0, 0, 5, 5]   # 4-5, N at the 5th cycle, the engagement into 5 from the 7th
    t = [0.016 * k for k in range(len(phase))]
    tcu = {"t": t, "ShiftPhase": phase, "Gear": gear, **{f"Trigger{k}": [0] * len(t) for k in (1, 2, 3)},
           "FaultFlags": [0] * len(t)}
    assert find_shifts(phase=phase, t_phase=t) == [t[1], t[6]]
    assert find_shifts(phase=phase, t_phase=t, gear=gear) == [t[1]]
    assert [s["t_cmd"] for s in tcu_shifts(tcu)] == [t[1]]
