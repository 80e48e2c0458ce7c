"""The chapter-2 powertrain model: energy, kinematics, accuracy, start, fill delay, parameters."""
import math

import numpy as np
import pytest

from shiftbench.dbc import contract
from shiftbench.errors import ParameterError
from shiftbench.plant import PlantParams, energy_residual, initial_state, step
from shiftbench.plant import model as m
from shiftbench.plant.openloop import OpenLoopSchedule
from shiftbench.plant.reference import reference_step

DT = contract().loop_time                                   # the plant cycle
SAMPLES = round(DT / contract().truth_sample_time)          # truth samples per cycle


def test_energy_balance_over_a_full_shift(open_loop_shift):
    params, schedule, truth = open_loop_shift
    residual, fraction = energy_residual(truth)
    work = truth["W_engine"][-1] - truth["W_engine"][0]
    assert work > 1e4  # a real shift was driven
    # every loss term took part, so the balance is not trivially satisfied
    for loss in ("E_damper", "E_clutch_1", "E_clutch_2", "E_tire", "E_aero"):
        assert truth[loss][-1] - truth[loss][0] > 1.0, loss
    # The issue asks for < 0.5 %; the kernel integrates the power terms beside the states, so
    # the balance closes to round-off (measured 1.9e-10) and a much tighter bound catches a wrong torque term.
    assert abs(fraction) < 1e-9


def test_clutch_losses_match_their_definition(open_loop_shift):
    """E_clutch_i accumulates |T_ci * slip_i| (the metric's clutch energy), here from the samples."""
    params, _, truth = open_loop_shift
    # the trapezoid over 4 ms samples against the kernel's own integral: measured 6.7e-4 apart
    # (C1, whose slip starts and ends inside the shift) and 9.1e-6 (C2)
    for i, R, rel in ((1, params.R_1, 2e-3), (2, params.R_2, 3e-5)):
        slip = truth["w_1"] - truth["w_2"] / R
        power = np.abs(truth[f"T_c{i}"] * slip)
        trapezoid = np.sum(0.5 * (power[1:] + power[:-1]) * np.diff(truth["t"]))
        booked = truth[f"E_clutch_{i}"][-1] - truth[f"E_clutch_{i}"][0]
        assert booked == pytest.approx(trapezoid, rel=rel), i


def test_gear_ratios_before_and_after_and_no_chatter(open_loop_shift):
    params, schedule, truth = open_loop_shift
    before = truth[truth["t"] <= schedule.t_shift]
    after = truth[truth["lock_2"] > 0.5]
    assert np.all(before["lock_1"] == 1) and np.all(before["lock_2"] == 0)
    # (measured 0: the lock projects the state onto the constraint exactly)
    assert np.max(np.abs(before["w_2"] / before["w_1"] - params.R_1)) < 1e-12
    assert len(after) > 100 and np.all(after["lock_1"] == 0)
    assert np.max(np.abs(after["w_2"] / after["w_1"] - params.R_2)) < 1e-12
    # one unlock of the off-going clutch, one lock of the on-coming: no chatter
    assert truth["mode_switches"][-1] == 2
    # once locked, the on-coming clutch stays locked to the end
    first = np.flatnonzero(truth["lock_2"] > 0.5)[0]
    assert np.all(truth["lock_2"][first:] == 1)


def test_the_shift_passes_through_the_upshift_cases(open_loop_shift):
    """Case 1 (C1 locked, T_c2 != 0), case 5 (both slip), case 2 (C2 locked, T_c1 != 0)."""
    params, _, truth = open_loop_shift
    case1 = (truth["lock_1"] == 1) & (truth["T_c2"] > 1.0)
    case5 = (truth["lock_1"] == 0) & (truth["lock_2"] == 0)
    case2 = (truth["lock_2"] == 1) & (np.abs(truth["T_c1"]) > 1e-3)
    # truth samples in each case: measured 70, 76 and 16 (0.28 s, 0.30 s, 64 ms)
    assert case1.sum() > 35 and case5.sum() > 38 and case2.sum() > 8
    # in the torque phase the off-going clutch is driven into tie-up (negative torque) before it slips
    assert truth["T_c1"][case1].min() < 0
    # during the speed phase the off-going slip is negative: the input shaft falls below w_2/R_1
    assert np.all(truth["w_1"][case5] < truth["w_2"][case5] / params.R_1)


def test_accuracy_against_radau_reference():
    params = PlantParams()
    schedule = OpenLoopSchedule()
    fast = initial_state(params, V=8.0, P_c1=schedule.P_hold)
    ref = fast.copy()
    errors = []
    for k in range(int(round(2.0 / DT))):
        P_d1, P_d2 = schedule.commands(k * DT)
        a = step(fast, P_d1, P_d2, DT, SAMPLES)
        b = reference_step(ref, P_d1, P_d2, DT, SAMPLES, rtol=1e-9)
        for name in ("w_e", "w_1", "w_2", "w_wf", "w_wr"):
            errors.append(np.max(np.abs(a[name] - b[name]) / np.abs(b[name])))
    assert fast.lock_2 and ref.lock_2  # both completed the shift
    assert max(errors) < 5e-5          # measured 2.0e-5 (w_e); the benchmark's target is 1e-3


def test_quasi_steady_start_is_consistent_with_the_kinematics():
    params = PlantParams()
    for V in (3.0, 8.0, 20.0):
        state = initial_state(params, V=V)
        dy, q = m.derivatives(state.y, state.z, state.p, 250.0, 0.0, params.T_e)
        dw_e, dw1, dw2, dwf, dwr = dy[[m.Y_WE, m.Y_W1, m.Y_W2, m.Y_WWF, m.Y_WWR]]
        assert dw1 > 0
        # measured at most 3.2e-15, 2.6e-12, 2.6e-12 and 7.9e-13 (relative) over the three speeds
        assert dw_e == pytest.approx(dw1, rel=1e-14)
        assert dw2 == pytest.approx(params.R_1 * dw1, rel=1e-12)
        assert dwf == pytest.approx(params.R_d * dw2, rel=1e-11)
        # constant tire slip ratios: wheel and vehicle accelerate in proportion to their speeds
        y = state.y
        assert dwf / y[m.Y_WWF] == pytest.approx(dy[m.Y_V] / V, rel=1e-11)
        assert dwr / y[m.Y_WWR] == pytest.approx(dy[m.Y_V] / V, rel=3e-12)
        # the shafts neither wind up nor unwind
        assert abs(dy[m.Y_TI]) < 1e-9 * abs(y[m.Y_TI]) * params.K_s1
        assert abs(dy[m.Y_TS]) < 1e-9 * abs(y[m.Y_TS]) * params.K_s2


def test_quasi_steady_start_stays_quasi_steady():
    """A second of first gear from the start shows no shaft oscillation."""
    params = PlantParams()
    state = initial_state(params, V=8.0)
    truth = np.concatenate([step(state, 250.0, 0.0, DT, SAMPLES) for _ in range(60)])
    accel = np.diff(truth["w_1"]) / np.diff(truth["t"])
    assert np.std(accel) < 1e-3 * np.mean(accel) + 1e-3      # measured 0.049 rad/s^2 of a 50 mean
    assert np.ptp(truth["T_i"]) < 0.1  # N m, only the slow drift as road load grows (measured 0.032)


def _second_order_step(t, params, P_d2):
    """Unit-step response of eq. (21) from rest (zeta < 1)."""
    z, wn = params.zeta, params.omega_n
    wd = wn * math.sqrt(1 - z * z)
    return P_d2 * (1 - np.exp(-z * wn * t) * (np.cos(wd * t) + z / math.sqrt(1 - z * z) * np.sin(wd * t)))


@pytest.mark.parametrize("dt_c2", [0.3, 0.2, 0.4, 0.2937])
def test_fill_delay_holds_the_on_coming_pressure_at_zero_for_exactly_dt_c2(dt_c2):
    params = PlantParams(dt_c2=dt_c2)
    state = initial_state(params, V=8.0)
    rows = [step(state, 250.0, 0.0, DT, SAMPLES) for _ in range(5)]
    t_fill = state.t
    rows += [step(state, 250.0, 40.0, DT, SAMPLES) for _ in range(40)]
    truth = np.concatenate(rows)
    tau = truth["t"] - t_fill
    waiting = tau <= dt_c2 + 1e-12
    assert np.all(truth["P_c2"][waiting] == 0.0) and np.all(truth["dP_c2"][waiting] == 0.0)
    assert np.all(truth["fill_phase"][(tau > 0) & (tau < dt_c2 - 1e-9)] == m.FILL_FILLING)
    # after the delay the actuator follows the second-order step response from rest, started at
    # exactly t_fill + dt_c2 (a start 1 ms off would change P_c2 by several kPa here)
    filled = ~waiting
    expected = _second_order_step(tau[filled] - dt_c2, params, 40.0)
    assert np.max(np.abs(truth["P_c2"][filled] - expected)) < 1e-6     # measured 7.6e-7 kPa
    assert np.all(truth["fill_phase"][filled] == m.FILL_DONE)


def test_an_early_off_going_release_flares_the_engine():
    """Off-going dropped with nothing on the on-coming: C1 unlocks with positive slip (flare)."""
    params = PlantParams()
    state = initial_state(params, V=8.0)
    truth = np.concatenate([step(state, 0.0, 0.0, DT, SAMPLES) for _ in range(30)])
    slipping = truth["lock_1"] == 0
    assert slipping.any() and truth["mode_switches"][-1] == 1
    slip = truth["w_1"] - truth["w_2"] / params.R_1
    assert np.all(slip[slipping] >= 0) and slip[-1] > 100.0    # measured 177 rad/s after 0.48 s
    assert abs(energy_residual(truth)[1]) < 3e-9               # measured 1.0e-9


@pytest.mark.parametrize("name,value", [("I_e", -0.2), ("R_1", 0.0), ("K_s2", float("nan")),
                                        ("M_h", float("inf")), ("zeta", 0.0)])
def test_invalid_parameters_are_rejected_naming_the_parameter(name, value):
    with pytest.raises(ParameterError, match=name):
        PlantParams(**{name: value})


def test_equal_gear_ratios_are_rejected():
    with pytest.raises(ParameterError, match="R_1 and R_2"):
        PlantParams(R_1=0.5, R_2=0.5)


def test_toml_parameters(tmp_path):
    good = tmp_path / "plant.toml"
    good.write_text("[plant]\nM_h = 1800\ndt_c2 = 0.25\n")
    params = PlantParams.from_toml(good)
    assert params.M_h == 1800.0 and params.dt_c2 == 0.25 and params.R_1 == 0.3609
    bad = tmp_path / "bad.toml"
    bad.write_text("[plant]\nMh = 1800\n")
    with pytest.raises(ParameterError, match="unknown parameter.*Mh"):
        PlantParams.from_toml(bad)
    bad.write_text("[plant]\nM_h = 'heavy'\n")
    with pytest.raises(ParameterError, match="M_h"):
        PlantParams.from_toml(bad)
    bad.write_text("[plant\n")
    with pytest.raises(ParameterError, match="not valid TOML"):
        PlantParams.from_toml(bad)


def test_initial_pressure_must_hold_first_gear():
    with pytest.raises(ParameterError, match="cannot hold first gear"):
        initial_state(PlantParams(), V=8.0, P_c1=20.0)
