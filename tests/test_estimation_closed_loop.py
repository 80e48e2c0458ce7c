"""Acceleration estimators in the closed loop over CAN (Figs. 6.1-6.3).

The acceleration-based hybrid runs on the TCU from its speed sensors only, at
the 16 ms loop: the default edge-time sensors (69 teeth on the transmission
output shaft, the wheel whose speed feeds the estimators), and for the claims
about 69-tooth pulse counts the ``pulse-count`` sensors.  Each case is compared
with the ideal run (``estimator='true'``, known true acceleration) of the same
fill error.

Measured on edge-time speeds: the estimates are smooth (pre-shift std 0.02-0.3
rad/s^2 against the 7.3 rad/s^2 quality drop the triggers act on) but lag, so
triggers #1/#2 fire 50-110 ms after the ideal run's and the on-coming clutch
takes the torque late: a deeper dip.  The estimator presets were designed for
16-tooth pulse counts (Scheme A's correction stays in its dead zone and its
shift is its 5 rad/s base-line's).  On 69-tooth pulse counts the estimators cannot
resolve the triggers at all: the quality drop is far below the estimates' own
spread before the shift (std 11-22 rad/s^2 for the schemes and the 5 rad/s
baseline, 147 for the 80 rad/s one; one count of a 69-tooth wheel in 16 ms is
356 rad/s^2), so triggers #1 and #2 fire in the request cycle with every
estimator and the torque phase is carried by the off-going hold floor and
trigger #3 (the counted slip angle): the same shift whatever the estimator.
Each thesis claim is one test per case; a claim the bench misses is a strict
xfail whose reason gives the measured numbers.
"""
import numpy as np
import pytest

from shiftbench.tcu import trajectories as tj
from shiftbench.tcu.acceleration import make_estimator
from shiftbench.tcu.calibration import Calibration
from shiftbench.tools.estimation import log_speeds
from shiftbench.tools.logs import read_log
from shiftbench.tools.scenario import load_setup
from shiftbench.tools.simulation import simulate

FILL_ERRORS = (0.0, 0.1, -0.1)
ESTIMATORS = ("true", "scheme-a", "scheme-b", "baseline-a", "baseline-b")
# the slowest of these shifts locks 1.26 s after the 0.5 s request: 3 s leaves t_lock + 0.4 s in the log
DURATION = 3.0
WHY = ("on edge-time speeds the estimate lags: triggers #1/#2 fire 50-110 ms after the true A_o run's, the "
       "on-coming takes the torque late (presets designed for 16-tooth pulse counts)")

# Fig. 6.1 measured |dip - dip_true| for the cases outside 0.1 (estimator, fill error), default sensors
FIG_6_1_MISSED = {
    ("scheme-a", 0.0): 0.164, ("scheme-a", 0.1): 0.324,
    ("scheme-b", 0.1): 0.255,
}
# Figs. 6.2/6.3 measured (dip lower, overshoot higher, shift longer) than the ideal run, per fill 0 / +0.1 / -0.1,
# for the claims missed (baseline-a's dip is 0.164/0.372 lower at fill 0/+0.1: met)
FIG_6_2_6_3_MISSED = {
    "baseline-b": "dip lower by +0.010/+0.109/+0.001, overshoot higher by -0.002/+0.000/+0.002, "
                  "shift longer by -0.000/+0.016/+0.016 s",
}
WHY_6_3 = ("the 80 rad/s base-line follows the edge-time speed closely: triggers #1/#2 within 30 ms of the ideal "
           "run's")


def _runs(kind):
    return {(est, fe): simulate(load_setup(estimator=est, fill_time_error=fe, duration=DURATION,
                                           sensor_kind=kind)).metrics
            for est in ESTIMATORS for fe in FILL_ERRORS}


@pytest.fixture(scope="module")
def runs():
    """The 5 quality sources x 3 fill cases on the default sensors."""
    return _runs(None)


@pytest.fixture(scope="module")
def pulse_runs():
    """The same on 69-tooth pulse counts."""
    return _runs("pulse-count")


def _dev(runs, est, fe, metric="torque_phase_dip_ratio"):
    m, ideal = runs[est, fe], runs["true", fe]
    assert m["complete"] and ideal["complete"], (m, ideal)
    return abs(m[metric] - ideal[metric])


def _fig_6_1_cases():
    for est in ("scheme-a", "scheme-b"):
        for fe in FILL_ERRORS:
            measured = FIG_6_1_MISSED.get((est, fe))
            marks = () if measured is None else pytest.mark.xfail(
                strict=True, reason=f"|dip - dip_true| measured {measured}: {WHY}")
            yield pytest.param(est, fe, marks=marks, id=f"{est}-fill{fe:+.1f}")


@pytest.mark.parametrize("est, fe", list(_fig_6_1_cases()))
def test_fig_6_1_scheme_keeps_the_ideal_dip_and_overshoot(runs, est, fe):
    assert _dev(runs, est, fe) <= 0.1
    assert _dev(runs, est, fe, "overshoot_ratio") <= 0.1


@pytest.mark.parametrize("baseline", [
    pytest.param(b, marks=() if b not in FIG_6_2_6_3_MISSED else pytest.mark.xfail(
        strict=True, reason=f"measured {FIG_6_2_6_3_MISSED[b]}: {WHY_6_3}"))
    for b in ("baseline-a", "baseline-b")])
def test_fig_6_2_6_3_the_baseline_degrades_the_shift(runs, baseline):
    """In at least one fill case the dip is >= 0.15 lower, the overshoot >= 0.15 higher or the shift >= 0.15 s longer."""
    def degraded(fe):
        m, ideal = runs[baseline, fe], runs["true", fe]
        return (ideal["torque_phase_dip_ratio"] - m["torque_phase_dip_ratio"] >= 0.15
                or m["overshoot_ratio"] - ideal["overshoot_ratio"] >= 0.15
                or m["shift_time_s"] - ideal["shift_time_s"] >= 0.15)
    assert any(degraded(fe) for fe in FILL_ERRORS)


@pytest.mark.parametrize("fe", FILL_ERRORS)
def test_on_pulse_counts_the_hybrid_is_insensitive_to_the_estimator_choice(pulse_runs, fe):
    """What the closed loop shows on 69-tooth pulse counts instead of Figs. 6.2/6.3: every estimator gives the
    same shift."""
    estimated = [pulse_runs[est, fe] for est in ESTIMATORS if est != "true"]
    # spreads measured (fill 0 / +0.1 / -0.1): dip 0.004/0.029/0.004, speed-phase overshoot 0.025/0.026/0.037,
    # shift time 0.048/0.056/0.052 s
    for metric, spread in (("torque_phase_dip_ratio", 0.05), ("overshoot_ratio", 0.05), ("shift_time_s", 0.1)):
        values = [m[metric] for m in estimated]
        assert max(values) - min(values) <= spread, (metric, values)


@pytest.mark.parametrize("kind", [None, "pulse-count", "noisy-speed"])
def test_scheme_state_is_on_the_status_frames(tmp_path, kind):
    """The log alone redraws the estimator: rerun it on the logged speed sensors and compare."""
    log = tmp_path / "scheme-b.blf"
    simulate(load_setup(estimator="scheme-b", duration=1.2, sensor_kind=kind), log=log)
    d = read_log(log)
    est, fz = d.messages["TcuEstimator"], d.messages["TcuFuzzy"]
    quality = d.messages["TcuControl"]["QualityAccel"]
    w = log_speeds(d, Calibration().teeth)[1][:, 1]
    first = int(np.argmax(np.isfinite(w)))   # the TCU's estimator starts with the first measured speed
    assert first == (0 if kind == "noisy-speed" else 1)
    again = make_estimator("scheme-b", d.loop_time, kind=d.sensor_kind)
    rec = []
    for v in w[first:len(quality)]:
        again.update(v)
        rec.append(again.record)
    n = len(rec)
    assert n > 60
    done = slice(first, first + n)
    # the estimate on the bus is the quality indicator the strategy used, and the bus-free rerun
    assert np.allclose(est["AccelEstimate"][done], quality[done], atol=0.011)
    assert np.allclose(est["AccelEstimate"][done], [r.A_hat for r in rec], atol=0.006)
    assert np.allclose(est["EstimatorError"][done], [r.e for r in rec], atol=0.006)
    assert np.allclose(fz["FilterBandwidth"][done], [r.c for r in rec], atol=0.25)
    assert np.allclose(fz["MembershipSmall"][done], [r.mem_S for r in rec], atol=0.0021)
    members = fz["MembershipSmall"] + fz["MembershipMedium"] + fz["MembershipBig"]
    assert np.allclose(members[first:], 1.0, atol=0.013)


@pytest.mark.parametrize("est", ["scheme-a", "scheme-b", "baseline-a", "baseline-b"])
def test_pulse_count_noise_hides_the_trigger_span_and_fires_the_triggers_at_once(tmp_path, est):
    """Why the estimators all shift alike on 69-tooth pulse counts: their pre-shift spread exceeds the trigger span."""
    log = tmp_path / f"{est}.blf"
    setup = load_setup(estimator=est, duration=1.0, sensor_kind="pulse-count")
    sc = setup.scenario
    dt = simulate(setup, log=log).loop_time
    d = read_log(log)
    control, status = d.messages["TcuControl"], d.messages["TcuStatus"]
    k = int(round(sc.t_shift / dt))
    cal = Calibration()
    T_e = float(np.mean(d.messages["PlantEngineHydraulics"]["EngineTorque"]))
    load = tj.load_from_A_o(cal, 1, T_e, float(np.mean(d.messages["TruthAcceleration"]["A_o"][:4 * k])))
    span = tj.quasi_steady_A_o(cal, 1, T_e, load) - tj.quasi_steady_A_o(cal, 2, T_e, load)
    pre = control["QualityAccel"][k - round(cal.q0_window / dt):k]
    assert 5.0 < span < 10.0                       # 7.3 rad/s^2
    assert np.std(pre) > span                      # measured 11-147 rad/s^2
    fired = np.nonzero(status["Trigger2"])[0]
    assert len(fired) and fired[0] - k <= 4        # trigger #2 within 4 cycles of the request
