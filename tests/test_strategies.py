"""Scenario tests of the shift strategies over CAN (issue 5), through ``simulate``; Figs. 6.4-6.8.

Plant and TCU nodes run in lockstep over python-can's virtual bus; the TCU sees
speeds only through the default edge-time sensors (69-tooth wheels: pulse
counters and edge capture times, turned into speeds by period and shaft angles
at the cycle instant), torques and pressures at their DBC resolution.  Scenario: 1-2 power-on
upshift from quasi-steady first gear at 8 m/s, true fill time 0.3 s + e with the
TCU calibrated for 0.3 s, one calibration for every case.  Metrics come from the
plant's truth frames; controller-side signals are decoded from the CAN log.

The thesis's claims of Figs. 6.4-6.8 are checked as ``shiftbench reproduce`` states
them (``shiftbench.tools.thesis.reproduce``): on the default edge-time sensors with Estimation
Scheme A as the quality source, the realistic closed loop (the ideal true-acceleration
runs are the matrix below).
"""
import can
import numpy as np
import pytest

from conftest import claim_cases
from shiftbench.dbc import contract
from shiftbench.dbc.enums import FaultFlag
from shiftbench.params import ParameterError
from shiftbench.port import Port
from shiftbench.plant import PlantParams
from shiftbench.plant.node import CONSUMES as PLANT_CONSUMES
from shiftbench.plant.node import PlantNode
from shiftbench.tcu.calibration import Calibration
from shiftbench.tcu.mssc import design
from shiftbench.tcu.node import TcuNode, consumed_frames
from shiftbench.tcu.signals import ShiftPhase
from shiftbench.tcu.strategies import make_strategy
from shiftbench.tools.logs.reading import read_log
from shiftbench.tools.logs.metrics import shift_metrics
from shiftbench.tools.thesis.reproduce import claim
from shiftbench.tools.running.lockstep import VirtualBuses, run_lockstep
from shiftbench.tools.running.scenario import Scenario
from shiftbench.tools.running.simulation import send_shift_request, simulate

CAL = Calibration()
C = contract()
FILL = (0.0, 0.1, -0.1)
STRATS = ("hybrid", "scheme1", "scheme2")
LOGGED = {("hybrid", 0.0), ("hybrid-torque", 0.0)}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The 3 x 3 matrix (strategy x fill error, true A_o) plus the torque-sensor hybrid, once per session."""
    logs = tmp_path_factory.mktemp("logs")
    out = {}
    cases = [((s, e), Scenario(strategy=s, fill_time_error=e)) for s in STRATS for e in FILL]
    cases.append((("hybrid-torque", 0.0), Scenario(strategy="hybrid", quality="torque", estimator="sensor")))
    for key, sc in cases:
        log = logs / f"{key[0]}.asc" if key in LOGGED else None
        out[key] = simulate(sc, log=log)
    return out


@pytest.fixture(scope="module")
def table(runs):
    return {k: r.metrics for k, r in runs.items()}


def decode_tcu(log):
    """Per-cycle TcuStatus and TcuControl signals (dict name -> array) decoded from a CAN log."""
    db = contract().db
    wanted = {db.get_message_by_name(n).frame_id: n for n in ("TcuStatus", "TcuControl")}
    rows = {n: [] for n in wanted.values()}
    with can.LogReader(log) as reader:
        for msg in reader:
            name = wanted.get(msg.arbitration_id)
            if name is not None:
                rows[name].append(db.decode_message(msg.arbitration_id, msg.data, decode_choices=False))
    n = min(len(v) for v in rows.values())
    return {k: np.array([float(r[k]) for r in rows[name][:n]])
            for name in rows for k in rows[name][0] if all(k in r for r in rows[name][:n])}


def test_every_run_completes_in_second_gear_with_the_off_going_empty(runs, table):
    for key, r in runs.items():
        assert table[key]["complete"], (key, table[key])
        last = r.truth[-5:]
        assert np.all(last["lock_2"] == 1.0) and np.all(last["lock_1"] == 0.0), key
        assert np.all(np.abs(last["P_c1"]) < 0.5) and r.commands[-1, 0] == 0.0, key
        assert r.phase[-1] == ShiftPhase.DONE, key
        for name in r.truth.dtype.names:
            assert np.all(np.isfinite(r.truth[name])), (key, name)


def test_ideal_fill_all_strategies_keep_the_torque_phase_dip_small(table):
    for s in STRATS:
        assert table[(s, 0.0)]["torque_phase_dip_ratio"] >= 0.8, (s, table[(s, 0.0)])


def test_ideal_fill_overshoot_ratios_agree_within_0_15(table):
    overs = [table[(s, 0.0)]["overshoot_ratio"] for s in STRATS]
    assert max(overs) - min(overs) <= 0.15, overs


def test_ideal_fill_dip_ratios_agree_within_0_15(table):
    # measured on edge-time sensors: hybrid 0.923, Scheme I 0.893, Scheme II 1.023 (spread 0.130); on 69-tooth
    # pulse counts 0.927 / 0.807 / 1.017 (spread 0.21: Scheme I's output speed from 8-cycle angle windows)
    dips = [table[(s, 0.0)]["torque_phase_dip_ratio"] for s in STRATS]
    assert max(dips) - min(dips) <= 0.15, dips


def test_schemes_degrade_under_fill_time_error(table):
    for s in ("scheme1", "scheme2"):
        worst = min(table[(s, e)]["torque_phase_dip_ratio"] for e in (0.1, -0.1))
        assert worst < 0.5, (s, worst)


def test_hybrid_is_insensitive_to_fill_time_error(table):
    ideal = table[("hybrid", 0.0)]
    assert ideal["overshoot_ratio"] <= 1.8
    for e in (0.1, -0.1):
        m = table[("hybrid", e)]
        assert m["torque_phase_dip_ratio"] >= 0.8, (e, m)
        assert abs(m["overshoot_ratio"] - ideal["overshoot_ratio"]) <= 0.15, (e, m)
        assert abs(m["shift_time_s"] - ideal["shift_time_s"]) <= 0.15, (e, m)


def test_torque_based_hybrid_with_torque_sensor_meets_the_ideal_bounds(table):
    m = table[("hybrid-torque", 0.0)]
    assert m["torque_phase_dip_ratio"] >= 0.8 and m["overshoot_ratio"] <= 1.8, m
    assert abs(m["overshoot_ratio"] - table[("hybrid", 0.0)]["overshoot_ratio"]) <= 0.15


#: Figs. 6.4-6.8 on edge times with Scheme A (the schemes' road load from it): under the shipped profile every
#: case met, measured (shiftbench reproduce) hybrid dip 0.912 / 0.908 / 0.964 at fill -0.1 / 0 / +0.1 s; Scheme
#: I's 0.856 / 0.894 / -0.008, Scheme II's 1.001 / 1.023 / 0.452
FIGS_6_4_6_8 = ("6.4/edge-time", "6.5/edge-time", "6.6/edge-time", "6.7/edge-time", "6.8/edge-time")
_THESIS_HYBRID = (
    "the thesis profile's hybrid (docs/thesis-profile.md): at the ideal fill eq. (27) at the 16 ms loop tracks "
    "A_od from below and the supervisor forces the lock at the 2.5 s time-out; at -0.1 s the raw indicator's dip at "
    "the torque onset fires trigger #2, the off-going released to zero flares the engine; at +0.1 s the shift "
    "locks by itself, 0.7 s before the ideal fill's forced lock")
#: the cases the bench misses: (claim, case, reading) -> the measured numbers and why
MISSED = {
    ("6.4/edge-time", "no fill-time error", "thesis"): (
        "measured: Scheme I / Scheme II / hybrid dip -0.090 / -0.090 / 0.968 (spread 1.058), overshoot 2.142 / "
        "2.007 / 2.585: §6.2's schemes from shift start (scheme_start) drop the off-going while the on-coming "
        "fills, a 0.3 s neutral with an engine flare of 1,064 / 872 rpm, and the hybrid's shift is forced to lock "
        "by the supervisor (eq. (27)); the claim holds under the shipped profile"),
    **{(key, f"fill {fe}", "thesis"): f"measured: {measured}: {_THESIS_HYBRID}" for key, fe, measured in (
        ("6.7/edge-time", "-0.1 s", "dip 0.503, overshoot 3.285 (+0.700 against the ideal fill's), shift 0.744 s "
                                    "(-1.824 s; the ideal fill's forced)"),
        ("6.7/edge-time", "+0.0 s", "the supervisor forced the lock: dip 0.968, overshoot 2.585, shift 2.568 s"),
        ("6.7/edge-time", "+0.1 s", "dip 0.968, overshoot 1.333 (-1.252), shift 1.840 s (-0.728 s)"),
        ("6.8/edge-time", "-0.1 s", "dip 0.505, overshoot 3.239 (+1.319 against the ideal fill's), shift 0.752 s "
                                    "(-1.792 s; the ideal fill's forced)"),
        ("6.8/edge-time", "+0.0 s", "the supervisor forced the lock: dip 0.979, overshoot 1.921, shift 2.544 s"),
        ("6.8/edge-time", "+0.1 s", "dip 0.967, overshoot 1.353 (-0.568), shift 1.796 s (-0.748 s)"))},
}


@pytest.mark.parametrize("key, label, reading", list(claim_cases(FIGS_6_4_6_8, MISSED)))
def test_figs_6_4_6_8_with_scheme_a_on_edge_times(claims_matrix, key, label, reading):
    outcome = claim(key).evaluate(claims_matrix, label, reading)
    assert outcome.met, outcome.measured


def test_hybrid_triggers_fire_in_order_and_hand_over_to_the_speed_phase(runs):
    r = runs[("hybrid", 0.0)]
    tcu = decode_tcu(r.log)
    t = np.arange(tcu["Trigger1"].size) * r.loop_time
    times = [t[tcu[f"Trigger{i}"] > 0][0] for i in (1, 2, 3)]
    assert times[0] < times[1] < times[2]
    assert tcu["ShiftPhase"][np.searchsorted(t, times[2])] == ShiftPhase.SPEED
    # trigger #3 is the off-going slip seen in the shaft angles: truth shows C1 released by then,
    # and at most 0.1 s earlier (the delay of the slip angle growing to slip_angle)
    released = r.truth["t"][np.flatnonzero(r.truth["lock_1"] == 0.0)[0]]
    assert released <= times[2] + 1e-9 and times[2] - released <= 0.1, (released, times[2])


def test_on_coming_lock_is_detected_from_the_shaft_angles_soon_after_the_true_lock(runs, table):
    for key, r in runs.items():
        done = r.t_cycle[np.flatnonzero(r.phase == ShiftPhase.DONE)[0]]
        t_lock = table[key]["t_lock"]
        assert -0.05 <= done - t_lock <= 0.1, (key, t_lock, done)


def _outside_layer_decrease(S, layer, dt):
    """Samples outside the layer and those among them moving towards it (S dS/dt <= 0, discrete)."""
    S = np.asarray(S)
    out = np.abs(S[:-1]) > layer
    rate = (S[1:] - S[:-1]) / dt
    return out, (S[:-1] * rate) <= 0.0


def test_acceleration_sliding_surface_is_attractive(runs):
    """S = A_o - A_od: outside phi_3 it mostly shrinks; after reaching it stays mostly inside the layer."""
    tcu = decode_tcu(runs[("hybrid", 0.0)].log)
    speed = tcu["ShiftPhase"] == ShiftPhase.SPEED
    S = tcu["S_1Accel"][speed]
    t = np.arange(speed.size)[speed] * C.loop_time
    inside = np.abs(S[t > t[0] + 0.15]) <= CAL.phi_3
    assert inside.mean() >= 0.6, inside.mean()
    out, ok = _outside_layer_decrease(S, CAL.phi_3, C.loop_time)
    assert ok[out].mean() >= 0.5, (out.sum(), ok[out].mean())


def test_torque_sliding_surfaces_are_attractive(runs):
    d = design(C.loop_time, [CAL.B_1, CAL.B_2], [CAL.C_1, CAL.C_2], [CAL.K_s2 * CAL.R_d], CAL.delta_1)
    tcu = decode_tcu(runs[("hybrid-torque", 0.0)].log)
    speed = tcu["ShiftPhase"] == ShiftPhase.SPEED
    t = np.arange(speed.size)[speed] * C.loop_time
    S1 = tcu["S_1Torque"][speed]
    assert (np.abs(S1[t > t[0] + 0.15]) <= d.delta[0]).mean() >= 0.9
    out, ok = _outside_layer_decrease(S1, d.delta[0], C.loop_time)
    assert out.sum() == 0 or ok[out].mean() >= 0.6


def test_requests_in_the_wrong_gear_or_during_a_shift_are_rejected_and_reported():
    """Bench requests over the bus: gear 3 in first gear, gear 2 during the shift and in second gear."""
    dt = C.loop_time
    k_shift, cycles = round(0.5 / dt), round(3.2 / dt)
    requests = {15: 3, k_shift: 2, 45: 2, cycles - 10: 2}   # at cycle -> target gear
    reported = []

    class Bench:
        """Sends each request at its cycle, as the next new request (request counters 1, 2, ...)."""

        def __init__(self, port, plant):
            self.port, self.plant, self.sent = port, plant, 0

        def service(self, timeout):
            gear = requests.get(self.plant.cycle)
            if gear is not None:
                self.sent += 1
                send_shift_request(self.port, self.plant.cycle, self.sent, gear)

    with VirtualBuses("requests") as buses:
        plant = PlantNode(Port(buses.bus(), PLANT_CONSUMES, truth_bus=buses.bus("truth")), PlantParams(), None,
                          dt, None, 8.0, CAL.P_hold)
        tcu = TcuNode(Port(buses.bus(), consumed_frames("sensor")), "hybrid", "torque", "sensor", CAL, dt,
                      log=reported.append)
        bench = Bench(Port(buses.bus(), ()), plant)
        truth, phases = [plant.last_truth], []

        def record():
            phases.append(tcu.last[2].phase)
            truth.append(plant.last_truth)

        run_lockstep(plant, [bench, tcu], cycles, record)
    assert len(reported) == 3, reported
    assert "rejected" in reported[0] and "requested 3" in reported[0]
    assert "in progress" in reported[1]
    assert "in gear 2" in reported[2]
    assert phases[-1] == ShiftPhase.DONE and tcu.last[2].gear == 2
    assert shift_metrics(np.concatenate(truth), k_shift * dt, CAL.R_1, CAL.R_2)["complete"]


def test_make_strategy_validates_names():
    with pytest.raises(ParameterError, match="unknown strategy"):
        make_strategy("scheme3", "accel", CAL, C.loop_time)
    with pytest.raises(ParameterError, match="quality"):
        make_strategy("hybrid", "jerk", CAL, C.loop_time)
    with pytest.raises(ParameterError, match="loop time"):
        make_strategy("hybrid", "accel", CAL, 0.0)


def test_calibration_toml_is_the_documented_default_and_rejects_bad_values(tmp_path):
    assert Calibration.from_toml() == Calibration()
    bad = tmp_path / "bad.toml"
    bad.write_text("[tcu]\nspeed_time = -1.0\n")
    with pytest.raises(ParameterError, match="speed_time"):
        Calibration.from_toml(bad)
    bad.write_text("[tcu]\nno_such = 1.0\n")
    with pytest.raises(ParameterError, match="no_such"):
        Calibration.from_toml(bad)


def _timeout_run(tmp_path, scenario, calibration=CAL):
    log = tmp_path / "timeout.blf"
    run = simulate(scenario, calibration=calibration, log=log)
    return run, read_log(log).messages["TcuStatus"]


def test_shift_that_never_reaches_the_speed_phase_times_out_back_to_first_gear(tmp_path):
    # the on-coming fills 3 s late: no torque transfer, the off-going's hold floor keeps first gear
    sc = Scenario(fill_time_error=3.0, duration=3.5)
    run, status = _timeout_run(tmp_path, sc)
    k_abort = int(np.argmax(run.phase == ShiftPhase.FAULT))
    assert run.phase[-1] == ShiftPhase.FAULT and status["Gear"][-1] == 1
    assert abs(run.t_cycle[k_abort] - (sc.t_shift + CAL.shift_timeout)) <= 0.02
    assert int(status["FaultFlags"][-1]) & int(FaultFlag.ShiftTimeout)
    assert not int(status["FaultFlags"][k_abort - 2]) & int(FaultFlag.ShiftTimeout)
    assert np.all(run.commands[k_abort:] == (CAL.P_hold, 0.0))
    tr = run.truth
    assert np.all(tr["lock_1"] == 1) and np.all(tr["T_c2"] == 0.0)
    assert np.allclose(tr["w_2"][-1] / tr["w_1"][-1], CAL.R_1, rtol=1e-3)


def test_speed_phase_that_outlasts_the_timeout_is_forced_to_lock(tmp_path):
    # a calibration asking for a 4 s speed phase: the supervisor ends it at 2.5 s
    cal = CAL.replace(speed_time=4.0)
    sc = Scenario(duration=3.6)
    run, status = _timeout_run(tmp_path, sc, cal)
    k_abort = int(np.argmax(run.phase == ShiftPhase.FAULT))
    assert k_abort > 0 and ShiftPhase.SPEED in set(run.phase[:k_abort])
    t_abort = run.t_cycle[k_abort]
    assert abs(t_abort - (sc.t_shift + cal.shift_timeout)) <= 0.02
    assert status["Gear"][-1] == 2 and int(status["FaultFlags"][-1]) & int(FaultFlag.ShiftTimeout)
    assert np.all(run.commands[k_abort:] == (0.0, cal.P_full))
    tr = run.truth
    after = tr["t"] > t_abort + 0.4
    assert np.all(tr["lock_2"][after] == 1)
    assert np.allclose(tr["w_2"][-1] / tr["w_1"][-1], cal.R_2, rtol=1e-3)
