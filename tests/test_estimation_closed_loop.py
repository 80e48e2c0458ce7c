"""Acceleration estimators in the closed loop over CAN (Figs. 6.1-6.3).

The acceleration-based hybrid runs on the TCU from pulse counts only: the
default sensor set-up, 69 teeth on the transmission output shaft (the wheel
whose speed feeds the estimators; the thesis's Example 5.3 sensor), at the 16 ms
loop.  Each case is compared with the ideal run (``estimator='true'``, known
true acceleration) of the same fill error.

Measured: at 69 teeth the estimators cannot resolve the torque-phase triggers
at all.  The quality drop the triggers act on, initial - target = 7.3 rad/s^2,
is far below the estimates' own spread before the shift (std 11-22 rad/s^2 for
the schemes and the 5 rad/s baseline, 147 for the 80 rad/s one; one count of a
69-tooth wheel in 16 ms is 356 rad/s^2), so triggers #1 and #2 fire in the
request cycle with every estimator and the torque phase is carried by the
off-going hold floor and trigger #3 (the counted slip angle): the same shift
whatever the estimator.  Each thesis claim is one test per case; a claim the
bench misses is a strict xfail whose reason gives the measured numbers.
"""
import numpy as np
import pytest

from shiftbench.tcu import trajectories as tj
from shiftbench.tcu.acceleration import make_estimator
from shiftbench.tcu.calibration import Calibration
from shiftbench.tcu.speed import PulseSpeed
from shiftbench.tools.logs import read_log
from shiftbench.tools.scenario import Scenario
from shiftbench.tools.simulation import simulate

FILL_ERRORS = (0.0, 0.1, -0.1)
ESTIMATORS = ("true", "scheme-a", "scheme-b", "baseline-a", "baseline-b")
# the slowest of these shifts locks 1.26 s after the 0.5 s request: 3 s leaves t_lock + 0.4 s in the log
DURATION = 3.0
WHY = "at 69 teeth the estimate's noise fires triggers #1/#2 at the request, the true A_o 0.2-0.4 s later"

# Fig. 6.1 measured |dip - dip_true| for the cases outside 0.1 (estimator, fill error)
FIG_6_1_MISSED = {
    ("scheme-a", 0.0): 0.113, ("scheme-a", -0.1): 0.133,
    ("scheme-b", 0.0): 0.114, ("scheme-b", -0.1): 0.131,
}
# Figs. 6.2/6.3 measured (dip lower, overshoot higher, shift longer) than the ideal run, per fill 0 / +0.1 / -0.1
FIG_6_2_6_3_MEASURED = {
    "baseline-a": "dip lower by -0.114/-0.032/-0.133, overshoot higher by -0.017/+0.002/-0.025, "
                  "shift longer by -0.048/+0.004/-0.112 s",
    "baseline-b": "dip lower by -0.111/-0.040/-0.129, overshoot higher by -0.028/+0.013/+0.012, "
                  "shift longer by -0.092/-0.044/-0.160 s",
}


@pytest.fixture(scope="module")
def runs():
    return {(est, fe): simulate(Scenario(estimator=est, fill_time_error=fe, duration=DURATION)).metrics
            for est in ESTIMATORS for fe in FILL_ERRORS}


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
    pytest.param(b, marks=pytest.mark.xfail(strict=True, reason=f"measured {FIG_6_2_6_3_MEASURED[b]}: {WHY}"))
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
def test_the_hybrid_is_insensitive_to_the_estimator_choice(runs, fe):
    """What the closed loop shows instead of Figs. 6.2/6.3: every estimator gives the same shift."""
    estimated = [runs[est, fe] for est in ESTIMATORS if est != "true"]
    # spreads measured (fill 0 / +0.1 / -0.1): dip 0.004/0.029/0.004, speed-phase overshoot 0.025/0.026/0.037,
    # shift time 0.048/0.056/0.052 s
    for metric, spread in (("torque_phase_dip_ratio", 0.05), ("overshoot_ratio", 0.05), ("shift_time_s", 0.1)):
        values = [m[metric] for m in estimated]
        assert max(values) - min(values) <= spread, (metric, values)


def test_scheme_state_is_on_the_status_frames(tmp_path):
    """The log alone redraws the estimator: rerun it on the logged pulse counts and compare."""
    log = tmp_path / "scheme-b.blf"
    simulate(Scenario(estimator="scheme-b", duration=1.2), log=log)
    d = read_log(log)
    est, fz = d.messages["TcuEstimator"], d.messages["TcuFuzzy"]
    quality = d.messages["TcuControl"]["QualityAccel"]
    pulses = d.messages["PlantPulses"]
    speed = PulseSpeed(Calibration().teeth_output, d.loop_time)
    w = [speed.update(int(n), int(k)) for n, k in zip(pulses["PulsesOutputShaft"], pulses["PlantCycle"])]
    again = make_estimator("scheme-b", d.loop_time)
    rec = []
    for v in w[1:len(quality)]:
        again.update(v)
        rec.append(again.record)
    n = len(rec)
    assert n > 60
    # the estimate on the bus is the quality indicator the strategy used, and the bus-free rerun
    assert np.allclose(est["AccelEstimate"][1:n + 1], quality[1:n + 1], atol=0.011)
    assert np.allclose(est["AccelEstimate"][1:n + 1], [r.A_hat for r in rec], atol=0.006)
    assert np.allclose(est["EstimatorError"][1:n + 1], [r.e for r in rec], atol=0.006)
    assert np.allclose(fz["FilterBandwidth"][1:n + 1], [r.c for r in rec], atol=0.25)
    assert np.allclose(fz["MembershipSmall"][1:n + 1], [r.mem_S for r in rec], atol=0.0021)
    members = fz["MembershipSmall"] + fz["MembershipMedium"] + fz["MembershipBig"]
    assert np.allclose(members[1:], 1.0, atol=0.013)


@pytest.mark.parametrize("est", ["scheme-a", "scheme-b", "baseline-a", "baseline-b"])
def test_pulse_count_noise_hides_the_trigger_span_and_fires_the_triggers_at_once(tmp_path, est):
    """Why the estimators all shift alike at 69 teeth: their pre-shift spread exceeds the trigger span."""
    log = tmp_path / f"{est}.blf"
    sc = Scenario(estimator=est, duration=1.0)
    dt = simulate(sc, log=log).loop_time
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
