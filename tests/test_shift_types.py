"""Every shift type in lockstep over the in-process bus: the TCU node (every shift type on) against the plant.

The plant here is the thesis's two-speed (Table 4.1): its pair (1, 2) is one instance of any
single-step shift, so a 2-1 downshift follows a 1-2 upshift in the same run; power-on runs
under Table 4.1's constant engine torque, coast runs under a constant drag torque.  Bounds
(the issue's): the shift completes, the input stays within 200 rpm of the synchronous speeds
(no flare), no tie-up (both elements above 20 % of the holding pressure for more than 50 ms),
a downshift's on-coming engages within 50 rpm of synchronism.
"""
import math

import numpy as np
import pytest

from shiftbench.dbc import contract
from shiftbench.gearbox import load_gearbox
from shiftbench.plant import PlantParams
from shiftbench.plant.node import CONSUMES as PLANT_CONSUMES
from shiftbench.plant.node import PlantNode
from shiftbench.port import Port
from shiftbench.dbc.enums import AdaptOutcome
from shiftbench.tcu.adaptation import Adaptation
from shiftbench.tcu.calibration import Calibration
from shiftbench.tcu.node import TcuNode, consumed_frames
from shiftbench.params import read_toml
from shiftbench.tcu.schedule import SCHEDULE_DIR, load_schedule, schedule_from_mapping
from shiftbench.tcu.signals import Measurements, ShiftPhase
from shiftbench.tcu.strategies import SHIFT_TYPES, make_shift, shift_type
from shiftbench.tcu.transmission import Transmission
from shiftbench.tools.logs.metrics import shift_metrics
from shiftbench.tools.running.lockstep import VirtualBuses, run_lockstep
from shiftbench.tools.running.simulation import send_shift_request

CAL = Calibration()
C = contract()
DT = C.loop_time
RPM = 60 / (2 * math.pi)
DRAG = -20.0   # N m, the engine's torque with the pedal released (coast)


SIX = load_gearbox("six-speed")


def run(requests, T_e=None, seconds=6.0, gearbox=None, gear=1, speed=8.0, cal=CAL, on_cycle=None, schedule=None,
        plant_gearbox=None, adaptation=None):
    """Plant and TCU in lockstep; ``requests``: {time s: target gear}.  Returns (truth, phases, gears, log,
    engagements: the times the TCU started an on-coming's engagement at synchronism).

    ``gearbox`` "six-speed": plant and TCU on it, in ``gear`` (the TCU's ActivePair switches the plant's pair);
    ``plant_gearbox``: the plant's instead (the TCU still believes the file).  ``adaptation``: the TCU's.
    ``on_cycle(tcu)`` after each cycle.
    """
    params = PlantParams() if T_e is None else PlantParams(T_e=T_e)
    at = {round(t / DT): g for t, g in requests.items()}
    said = []

    class Bench:
        def __init__(self, port, plant):
            self.port, self.plant, self.sent = port, plant, 0

        def service(self, timeout):
            gear = at.get(self.plant.cycle)
            if gear is not None:
                self.sent += 1
                send_shift_request(self.port, self.plant.cycle, self.sent, gear)

    with VirtualBuses("shift-types") as buses:
        six = dict(gearbox=plant_gearbox or SIX, gear=gear) if gearbox == "six-speed" else {}
        plant = PlantNode(Port(buses.bus(), PLANT_CONSUMES, truth_bus=buses.bus("truth")), params, None,
                          DT, None, speed, CAL.P_hold, **six)
        if six:   # the TCU's belief: the same file; its ActivePair switches the plant's pair
            six = dict(gearbox=SIX, gear=gear)
        tcu = TcuNode(Port(buses.bus(), consumed_frames("sensor")), "hybrid", "torque", "sensor", cal, DT,
                      log=said.append, shift_types=True, schedule=schedule, adaptation=adaptation, **six)
        bench = Bench(Port(buses.bus(), ()), plant)
        truth, phases, gears, engagements = [plant.last_truth], [], [], []

        def record():
            if tcu.last[2].trigger_3:
                engagements.append(plant.cycle * DT)
            phases.append(int(tcu.last[2].phase))
            if on_cycle is not None:
                on_cycle(tcu)
            gears.append(tcu.last[2].gear)
            truth.append(plant.last_truth)

        run_lockstep(plant, [bench, tcu], round(seconds / DT), record)
    return np.concatenate(truth), np.array(phases), np.array(gears), said, np.array(engagements)


TWO_SPEED_CAPACITY = (CAL.P_hold * CAL.A_1 * CAL.mu_1, CAL.P_full * CAL.A_2 * CAL.mu_2)   # N m at holding pressure


def shift_figures(truth, t_start, t_end, engaged_at=None, R=(PlantParams().R_1, PlantParams().R_2),
                  capacity=TWO_SPEED_CAPACITY, off_slot=None):
    """Flare (rpm above the higher / below the lower synchronous speed) and tie-up (s) of one shift; for a downshift
    (``engaged_at``: the time the TCU started the on-coming's engagement) the sync error (rpm): the on-coming's
    slip then if it had not locked yet, or how far the input went past its synchronous speed, the larger.

    Tie-up: the longest time both elements carry more than 20 % of their capacity at holding pressure
    (``capacity``, N m) while the off-going one (``off_slot`` 1 or 2; default 1 for an upshift, 2 for a
    downshift) slips -- not the torque phase's handover from a locked off-going element, but two elements
    fighting across a slip."""
    w = (truth["t"] >= t_start) & (truth["t"] <= t_end)
    w_1, sync_low, sync_high = truth["w_1"][w], truth["w_2"][w] / R[0], truth["w_2"][w] / R[1]
    flare = max(0.0, float(np.max(w_1 - sync_low)), float(np.max(sync_high - w_1))) * RPM
    off_slot = off_slot or (2 if engaged_at is not None else 1)
    both = ((np.abs(truth["T_c1"][w]) > 0.2 * capacity[0]) & (np.abs(truth["T_c2"][w]) > 0.2 * capacity[1])
            & (truth[f"lock_{off_slot}"][w] == 0))
    longest = run_ = 0
    for b in both:
        run_ = run_ + 1 if b else 0
        longest = max(longest, run_)
    dt_truth = float(np.median(np.diff(truth["t"])))
    out = {"flare_rpm": flare, "tie_up_s": longest * dt_truth}
    if engaged_at is not None:
        k = np.searchsorted(truth["t"], engaged_at)
        locked = truth["lock_1"][k] == 1
        slip = 0.0 if locked else abs(float(truth["w_1"][k] - truth["w_2"][k] / R[0]))
        out["sync_error_rpm"] = max(slip * RPM, max(0.0, float(np.max(w_1 - sync_low))) * RPM)
        out["locked_before_engagement"] = bool(locked)
    return out


def shift_window(phases, gears, first_cycle, target):
    """(start, end) times (s) of the shift requested at cycle ``first_cycle``: until the TCU's DONE in ``target``."""
    active = np.nonzero((np.arange(len(phases)) >= first_cycle) & np.isin(phases, (1, 2, 3)))[0]
    assert active.size, "the shift never started"
    done = np.nonzero((np.arange(len(phases)) > active[0]) & (phases == int(ShiftPhase.DONE)) & (gears == target))[0]
    assert done.size, f"the shift never completed (phases {sorted(set(phases[active[0]:]))})"
    return (active[0] + 1) * DT, (done[0] + 1) * DT


def test_shift_types_are_chosen_by_direction_and_engine_torque():
    assert shift_type(2, 3, 50.0, CAL) == "power-on-up"
    assert shift_type(3, 2, 50.0, CAL) == "power-on-down"
    assert shift_type(3, 2, -5.0, CAL) == "coast-down"
    assert shift_type(2, 3, 0.0, CAL) == "coast-up"
    assert shift_type(2, 3, 10.0, CAL.replace(coast_torque=15.0)) == "coast-up"
    for kind in SHIFT_TYPES:
        s = make_shift(kind, "hybrid", "accel", CAL, DT, 3)
        assert (s.low, s.high, s.status.gear) == (3, 4, 3 if kind.endswith("up") else 4)


def test_the_tcu_believes_the_gearbox_file_pair_by_pair():
    assert CAL.for_pair(load_gearbox("two-speed"), 1) == CAL     # Table 4.1's pair is the calibration itself
    B, E = SIX.element("B"), SIX.element("E")                      # 3 = A+B, 4 = A+E: B off, E on
    c = CAL.for_pair(SIX, 3)
    assert (c.R_1, c.R_2, c.R_d) == (1 / 1.521, 1 / 1.143, 1 / 3.46)
    assert (c.A_1, c.mu_1, c.A_2, c.mu_2) == (B.A, B.mu_static, E.A, E.mu_static) == (4.8, 0.13, 4.48, 0.13)
    assert (c.fill_time_1, c.fill_time, c.omega_n, c.zeta) == (0.2, 0.2, E.omega_n, E.zeta)
    assert c.tau_c1 == pytest.approx(2 * 0.7 / (2 * math.pi * 8))  # B's second-order actuator as a lag
    assert c.P_lock_bound == pytest.approx(110 * 6.045 * 0.17 / (4.48 * 0.13))
    assert c.speed_time == CAL.speed_time and c.M_h == CAL.M_h


@pytest.mark.parametrize("pair, T_e, bound", [
    (1, 102.75, CAL.P_lock_bound),        # the thesis's pair at Table 4.1's 102.7 N m (as EngineTorque, 0.125 N m)
    (3, 35.0, 110 * 6.045 * 0.17 / (4.48 * 0.13)),   # 3-4 at pedal 0.3: the pair's P_lock_bound, 113 N m on E
    (3, 137.0, 1.05 * 137.0 / (4.48 * 0.13)),        # 3-4 at pedal 0.8: E takes 1.05 x the engine's torque
])
def test_the_power_on_upshifts_on_coming_ramps_to_the_pressure_that_carries_the_engine_torque(pair, T_e, bound):
    """The hybrid's torque-phase ramp stops at the larger of P_lock_bound and lock_margin T_e/(A_2 mu_2): a
    bound below the input torque would leave the off-going locked carrying the rest (issue 22's 2-3 ... 5-6)."""
    cal = CAL if pair == 1 else CAL.for_pair(SIX, pair)
    s = make_shift("power-on-up", "hybrid", "accel", cal, DT, pair)
    w_1 = 280.0   # rad/s, locked in the low gear: no slip, so no trigger #3; a constant A_o fires no trigger
    for k in range(80):
        t = k * DT
        meas = Measurements(cycle=k, t=t, w_1=w_1, w_2=cal.R_1 * w_1, w_wf=cal.R_1 * w_1 / cal.R_d, T_e=T_e,
                            w_e=w_1, P_c1=CAL.P_hold, P_c2=0.0, theta_1=w_1 * t, theta_2=cal.R_1 * w_1 * t)
        if k == 5:
            assert s.request_shift(pair + 1, meas)[0]
        commands, status = s.update(meas, 1.0)
    assert status.phase == ShiftPhase.TORQUE and commands.P_d2 == pytest.approx(bound, rel=1e-12)
    if pair == 1:
        assert commands.P_d2 == CAL.P_lock_bound   # the thesis's runs: its bound itself, bit for bit


def test_without_shift_types_the_tcu_runs_only_its_upshift():
    t = Transmission("hybrid", "accel", CAL, DT, gear=2)
    accepted, reason = t.request_shift(1, None)
    assert not accepted and "only the 1-2 upshift" in reason and "in gear 2" in reason


@pytest.fixture(scope="module")
def power_on():
    """1-2 power-on upshift (the hybrid) at 0.5 s, 2-1 power-on downshift at 3 s, Table 4.1's engine torque."""
    return run({0.5: 2, 3.0: 1}, seconds=5.0)


@pytest.fixture(scope="module")
def coast():
    """1-2 coast upshift at 0.5 s, 2-1 coast downshift at 3.5 s, drag torque."""
    return run({0.5: 2, 3.5: 1}, T_e=DRAG, seconds=6.0)


def engagement(engagements, t0, t1):
    inside = engagements[(engagements >= t0) & (engagements <= t1)]
    assert inside.size == 1, engagements
    return inside[0]


def test_power_on_downshift(power_on):
    truth, phases, gears, said, engagements = power_on
    assert not said, said
    t0, t1 = shift_window(phases, gears, round(3.0 / DT), 1)
    m = shift_figures(truth, t0, t1 + 0.3, engagement(engagements, t0, t1))
    assert truth["lock_1"][-1] == 1 and truth["lock_2"][-1] == 0
    assert t1 - t0 < 1.0
    assert m["flare_rpm"] <= 200 and m["tie_up_s"] <= 0.05 and m["sync_error_rpm"] <= 50, m


def test_coast_upshift(coast):
    truth, phases, gears, said, _ = coast
    assert not said, said
    t0, t1 = shift_window(phases, gears, round(0.5 / DT), 2)
    m = shift_figures(truth, t0, t1 + 0.3)
    assert truth["lock_2"][np.searchsorted(truth["t"], 3.4)] == 1
    assert m["flare_rpm"] <= 200 and m["tie_up_s"] <= 0.05, m


def test_coast_downshift(coast):
    truth, phases, gears, said, engagements = coast
    t0, t1 = shift_window(phases, gears, round(3.5 / DT), 1)
    m = shift_figures(truth, t0, t1 + 0.3, engagement(engagements, t0, t1))
    assert truth["lock_1"][-1] == 1 and truth["lock_2"][-1] == 0
    assert m["flare_rpm"] <= 200 and m["tie_up_s"] <= 0.05 and m["sync_error_rpm"] <= 50, m


#: shift type -> (engine torque N m: None for Table 4.1's, upshift?)
TYPES = {"power-on-up": (None, True), "power-on-down": (None, False), "coast-up": (DRAG, True),
         "coast-down": (DRAG, False)}


def six_speed_shift(kind, low):
    """One shift of ``kind`` on the six-speed's pair (low, low + 1), requested at 0.5 s with the input at 2500 rpm
    in the low gear (upshift) or 1800 rpm in the high one (downshift); its figures and duration."""
    T_e, up = TYPES[kind]
    start, target = (low, low + 1) if up else (low + 1, low)
    w_1 = (2500 if up else 1800) / RPM
    speed = w_1 * SIX.ratio(start) * SIX.final_drive * PlantParams().h_f
    truth, phases, gears, said, engagements = run({0.5: target}, T_e=T_e, seconds=3.5, gearbox="six-speed",
                                                  gear=start, speed=speed)
    assert not said, said
    t0, t1 = shift_window(phases, gears, round(0.5 / DT), target)
    R = (SIX.ratio(low), SIX.ratio(low + 1))
    capacity = tuple(CAL.P_hold * e.A * e.mu_static for e in map(SIX.element, SIX.pair(low)))
    m = shift_figures(truth, t0, t1 + 0.3, None if up else engagement(engagements, t0, t1), R, capacity)
    locked = truth[f"lock_{1 if target == low else 2}"][-1] == 1
    if kind == "power-on-up":   # the thesis's metrics of an upshift (docs/metrics.md) on the pair's ratios
        m["dip"] = shift_metrics(truth, 0.5, *R)["torque_phase_dip_ratio"]
    return {**m, "time_s": t1 - t0, "locked": bool(locked)}


@pytest.mark.parametrize("low", range(1, 6))
@pytest.mark.parametrize("kind", TYPES)
def test_every_shift_of_the_six_speed(kind, low):
    m = six_speed_shift(kind, low)
    assert m["locked"] and m["time_s"] < 1.5, m
    assert m["flare_rpm"] <= 200 and m["tie_up_s"] <= 0.05, m
    if kind == "power-on-up":
        assert m["dip"] >= 0.7, m
    if kind.endswith("down"):
        assert m["sync_error_rpm"] <= 50, m


def test_the_tcu_runs_its_schedule_on_the_six_speed():
    """Table 4.1's constant engine torque accelerates the car from 4 m/s in first at pedal 0.3: the schedule
    shifts up one gear at a time, each shift started once the output speed passed its up line."""
    schedule = load_schedule("six-speed")
    said, started = [], []
    with VirtualBuses("schedule") as buses:
        plant = PlantNode(Port(buses.bus(), PLANT_CONSUMES, truth_bus=buses.bus("truth")), PlantParams(), None,
                          DT, None, 4.0, CAL.P_hold, gearbox=SIX, gear=1)
        tcu = TcuNode(Port(buses.bus(), consumed_frames("sensor")), "hybrid", "torque", "sensor", CAL, DT,
                      log=said.append, gearbox=SIX, schedule=schedule)
        tcu.driver["Pedal"] = 0.3   # what BenchDriver would say
        phase = [ShiftPhase.IDLE]

        def record():
            meas, _, st = tcu.last
            if st.phase == ShiftPhase.FILL and phase[-1] != ShiftPhase.FILL:
                started.append((st.gear, st.target_gear, meas.w_2))
            phase.append(st.phase)

        run_lockstep(plant, [tcu], round(14.0 / DT), record)
    assert not said, said
    assert [(g, t) for g, t, _ in started] == [(g, g + 1) for g in range(1, len(started) + 1)]
    assert len(started) >= 3
    for g, _, w_2 in started:   # measured in the cycle the shift started: at most one cycle past the line
        assert schedule.up_speed(g, 0.3) < w_2 < schedule.up_speed(g, 0.3) + 2.0
    assert tcu.provenance()["ShiftSchedule"]["sha256"] == schedule.summary()["sha256"]


def test_the_tcu_runs_its_schedule_up_and_kicks_down():
    """The two-speed under a schedule: the 1-2 upshift once w_2 passes the line, a kick-down 2-1 when the
    pedal goes to 1, the 1-2 again at the full-pedal line (in lockstep, the driver's inputs set as BenchDriver
    would)."""
    schedule = two_speed_schedule()
    said, started = [], []
    with VirtualBuses("schedule") as buses:
        plant = PlantNode(Port(buses.bus(), PLANT_CONSUMES, truth_bus=buses.bus("truth")), PlantParams(), None,
                          DT, None, 8.0, CAL.P_hold)
        tcu = TcuNode(Port(buses.bus(), consumed_frames("sensor")), "hybrid", "torque", "sensor", CAL, DT,
                      log=said.append, schedule=schedule)
        tcu.driver["Pedal"] = 0.3
        phase = [ShiftPhase.IDLE]

        def record():
            meas, _, st = tcu.last
            if st.phase.active and not phase[-1].active:
                started.append((round(meas.t, 3), st.gear, st.target_gear, meas.w_2))
            phase.append(st.phase)
            if plant.cycle == round(3.0 / DT):
                tcu.driver["Pedal"] = 1.0

        run_lockstep(plant, [tcu], round(6.5 / DT), record)
    assert not said, said
    assert [(g, t) for _, g, t, _ in started] == [(1, 2), (2, 1), (1, 2)], started
    for (_, _, _, w_2), pedal in zip(started[::2], (0.3, 1.0)):
        line = schedule.up_speed(1, pedal)        # 111.5 and 150 rad/s
        assert line < w_2 < line + 2.0            # one cycle past the line at most
    assert abs(started[1][0] - round(3.0 / DT) * DT) <= DT + 1e-9   # the kick-down at once
    assert tcu.last[2].gear == 2 and phase[-1] == ShiftPhase.DONE


def two_speed_schedule():
    table = {**read_toml(SCHEDULE_DIR / "six-speed.toml")["schedule"], "gears": 2, "pedal": [0.0, 1.0],
             "up": {"1": [95.0, 150.0]}, "down": {"1": [50.0, 100.0]}, "limp_home": [1]}
    return schedule_from_mapping(table, "two-speed test schedule")


def test_a_request_for_a_gear_the_gearbox_lacks_is_refused_in_one_line():
    *_, said, _ = run({0.1: 7}, seconds=0.2, schedule=two_speed_schedule())   # before the schedule's 1-2
    assert len(said) == 1 and said[0].endswith(": only single-step shifts within gears 1..2 (in gear 1, "
                                               "requested 7)"), said


def test_torque_intervention_requests_and_its_fallback():
    """torque_cut > 0: a fast reduction to (1 - cut) T_e in the power-on upshift's speed phase, a limit in the
    closing half of the power-on downshift's, none in coast shifts or between shifts; refused, clutch pressure
    alone."""
    cal = CAL.replace(torque_cut=0.3)
    T_e = PlantParams().T_e
    seen = {}

    def record(tcu):
        st = tcu.last[2]
        seen.setdefault((st.target_gear, int(st.phase)), set()).add((st.request_type, round(st.torque_request, 6)))

    *_, said, _ = run({0.5: 2, 3.0: 1}, seconds=5.0, cal=cal, on_cycle=record)
    # Table 4.1's constant engine can do nothing: its controller denies each shift's first request, and
    # the TCU goes on on clutch pressure alone, once per shift (the up- and the downshift)
    assert len(said) == 2 and all("torque request denied" in line and "clutch pressure alone" in line
                                  for line in said), said
    (fast,) = {r for r in seen[(2, int(ShiftPhase.SPEED))] if r[0] != 0}
    # FAST in the upshift's speed phase, 0.7 of T_e as the bus carries it, then none once denied
    assert fast[0] == 2 and fast[1] == pytest.approx(0.7 * T_e, abs=0.05)
    assert seen[(2, int(ShiftPhase.SPEED))] == {fast, (0, 0.0)}
    assert seen[(2, int(ShiftPhase.FILL))] == seen[(2, int(ShiftPhase.TORQUE))] == {(0, 0.0)}
    # the downshift's speed phase: none in its first half, then the LIMIT (denied in its turn)
    assert seen[(1, int(ShiftPhase.SPEED))] == {(0, 0.0), (1, fast[1])}
    assert all(v == {(0, 0.0)} for (_, phase), v in seen.items() if phase in (0, 4))
    # the engine controller says no: no request for the rest of that shift, the shift runs on
    s = make_shift("power-on-up", "hybrid", "accel", cal, DT)
    s.status.phase = ShiftPhase.SPEED
    s._T_e0 = T_e
    assert s._intervention(None) == (2, 0.7 * T_e)
    s.refuse_intervention()
    assert s.status.intervention_lost
    for kind in ("coast-up", "coast-down"):
        c = make_shift(kind, "hybrid", "accel", cal, DT)
        c._T_e0 = -20.0
        for phase in (ShiftPhase.FILL, ShiftPhase.TORQUE, ShiftPhase.SPEED):
            c.status.phase = phase
            assert c._intervention(None) == (0, 0.0)


def test_the_adaptation_learns_each_element_apart_on_the_six_speed():
    """The memory was one cell, the two-speed's 1-2 shift: on the six-speed the pair's fill time from the gearbox
    file replaced what was learned, and the observer ran on the two-speed's ratios.  Here the plant's brake C (the
    1-2's on-coming) fills 80 ms later than the gearbox file says, clutch B (the 2-3's) as it says: C's cell
    learns the error, B's stays; the 3-2 downshift, onto C, fills for C's learned time and learns C again (before,
    downshifts were not evaluated)."""
    late = SIX.replace(elements=tuple(e.replace(fill_time=e.fill_time + 0.08) if e.name == "C" else e
                                      for e in SIX.elements))
    adaptation = Adaptation(CAL, DT, True, gearbox=SIX)
    evaluated, downshift_fill = [], set()

    def record(tcu):
        a, shift = tcu.adaptation, tcu.strategy.current
        if a.outcome != AdaptOutcome.NONE and (not evaluated or evaluated[-1][2] is not a.estimate):
            evaluated.append((a.element, a.outcome, a.estimate))
        if shift.direction < 0 and shift.status.phase.active:
            downshift_fill.add(shift.cal.fill_time_1)

    speed = 2500 / RPM * SIX.ratio(1) * SIX.final_drive * PlantParams().h_f
    *_, said, _ = run({0.5: 2, 2.5: 3, 4.5: 2}, seconds=6.5, gearbox="six-speed", speed=speed, plant_gearbox=late,
                      adaptation=adaptation, on_cycle=record)
    assert not said, said
    assert [(e, o) for e, o, _ in evaluated] == [("C", AdaptOutcome.LEARNED), ("B", AdaptOutcome.LEARNED),
                                                  ("C", AdaptOutcome.LEARNED)], evaluated
    (_, _, on_c), (_, _, on_b), (_, _, down) = evaluated
    # detected against the truth: C fills 0.33 s, B 0.20 s (measured 0.326, 0.198; the 3-2 onto C 0.343: within the detection band of 20 ms)
    assert on_c.fill_time == pytest.approx(0.33, abs=0.01) and on_b.fill_time == pytest.approx(0.20, abs=0.01)
    assert down.fill_time == pytest.approx(0.33, abs=0.02)
    c, b = adaptation.memory["C"], adaptation.memory["B"]
    assert (c.shifts, b.shifts) == (2, 1)
    after_1_2 = 0.25 + CAL.adapt_gain * (on_c.fill_time - 0.25)
    # each element's values in whichever slot it takes: C is slot 2 of the pair (1, 2), slot 1 of (2, 3)
    assert list(downshift_fill) == [pytest.approx(after_1_2, abs=1e-12)]
    assert c.fill_time == pytest.approx(after_1_2 + CAL.adapt_gain * (down.fill_time - after_1_2), abs=1e-12)
    assert c.fill_time > 0.30 and abs(b.fill_time - 0.20) < 0.005
    assert adaptation.calibration(1).fill_time == c.fill_time and adaptation.calibration(2).fill_time == b.fill_time
    assert adaptation.calibration(2).mu_1 == SIX.element("C").mu_static * c.friction


def test_the_two_speeds_2_1_learns_c1_on_its_first_order_actuator():
    """The two-speed's C1 is Table 4.1's first-order element with no fill time: the 2-1 power-on downshift's fit
    runs on eq. (20) and finds the fill end at the shift's start (measured 0.003 s, friction factor 0.994)."""
    adaptation = Adaptation(CAL, DT, True)
    evaluated = []

    def record(tcu):
        a = tcu.adaptation
        if a.outcome != AdaptOutcome.NONE and (not evaluated or evaluated[-1][2] is not a.estimate):
            evaluated.append((a.element, a.outcome, a.estimate))

    *_, said, _ = run({0.5: 2, 3.0: 1}, seconds=5.0, adaptation=adaptation, on_cycle=record)
    assert not said, said
    assert [(e, o) for e, o, _ in evaluated] == [("C2", AdaptOutcome.LEARNED), ("C1", AdaptOutcome.LEARNED)]
    down = evaluated[1][2]
    assert adaptation.oncoming(1, -1).actuator == ("first-order", CAL.tau_c1)
    assert 0.0 <= down.fill_time <= 0.01 and abs(down.friction - 1.0) < 0.05, down
    assert adaptation.memory["C1"].fill_time == pytest.approx(0.5 * down.fill_time, abs=1e-12)


@pytest.mark.parametrize("pair", range(1, 6))
def test_every_element_holds_its_gear_with_table_4_1s_capacity(pair):
    """P_hold and P_full are a torque capacity, Table 4.1's clutch's 257 N m at 250 kPa: each of the six-speed's
    elements gets the pressure of that capacity (at 250 kPa itself B and E hold 146-156 N m, below the 2-litre
    engine's full-load torque: fifth slipped at full load in the US06)."""
    c = CAL.for_pair(SIX, pair)
    table = CAL.P_hold * CAL.A_1 * CAL.mu_1
    for P, gain in ((c.P_hold, c.A_1 * c.mu_1), (c.P_full, c.A_2 * c.mu_2)):
        # Table 4.1's capacity, or as near as the largest command gives (B, E: 400 kPa)
        assert P == pytest.approx(min(table / gain, CAL.P_max), rel=1e-12)
        assert P * gain > 1.15 * 196.0   # the map engine's full-load peak, with a margin


def test_fifth_gear_holds_the_full_load_torque_until_its_upshift():
    """The six-speed in fifth at full pedal: its elements stay locked until the 5-6 request at 0.5 s."""
    from shiftbench.tools.running.scenario import Scenario, make_setup
    from shiftbench.tools.running.shift_matrix import start_speed
    from shiftbench.tools.running.simulation import simulate
    setup = make_setup(Scenario(gearbox="six-speed", shift="5-6", pedal=1.0, speed=start_speed(SIX, "5-6", 1.0),
                                duration=0.6))
    truth = simulate(setup).truth
    before = truth["t"] < 0.5
    assert truth["T_e"][before].max() > 170.0               # full load: more than B holds at 250 kPa (156 N m)
    assert truth["lock_1"][before].min() == 1.0


def test_the_idle_controllers_torque_at_a_stop_is_no_power():
    """A shift under the few N m the idle-speed controller gives at a stop (7 N m in the US06) is a coast shift."""
    assert shift_type(2, 1, 7.0, CAL) == "coast-down" and shift_type(2, 3, 7.0, CAL) == "coast-up"
    assert shift_type(2, 1, 10.5, CAL) == "power-on-down"


def test_a_coast_upshift_with_the_driver_back_on_the_pedal_takes_the_input_down_with_its_on_coming():
    """Change of mind: in a coast upshift's speed phase the engine torque comes back (the driver on the pedal);
    the on-coming then carries what the plan needs instead of waiting at its fill pressure for a synchronism the
    engine drives away from (the US06's 2-3 at 55.6 s flared to the rev limiter and timed out)."""
    s = make_shift("coast-up", "hybrid", "accel", CAL, DT, 1)
    w_1, T_e, pressures, phases = 200.0, DRAG, [], []
    for k in range(60):
        t = k * DT
        if phases and phases[-1] == ShiftPhase.SPEED and T_e == DRAG:
            T_e, tip = 100.0, k   # back on the pedal
        meas = Measurements(cycle=k, t=t, w_1=w_1, w_2=CAL.R_1 * 200.0, w_wf=CAL.R_1 * 200.0 / CAL.R_d, T_e=T_e,
                            w_e=w_1, P_c1=CAL.P_hold, P_c2=0.0, theta_1=w_1 * t, theta_2=CAL.R_1 * 200.0 * t)
        if k == 2:
            assert s.request_shift(2, meas)[0]
        commands, status = s.update(meas, 1.0)
        pressures.append(commands.P_d2)
        phases.append(status.phase)
    assert T_e == 100.0, "the speed phase never came"
    # the input still at the low gear's speed, the engine pushing: the on-coming takes more than the engine's torque
    assert min(pressures[tip + 2:]) > 100.0 / (CAL.A_2 * CAL.mu_2) > CAL.P_fill
