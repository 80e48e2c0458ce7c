"""Acceleration estimators in the closed loop over CAN (Figs. 6.1-6.3).

The acceleration-based hybrid runs on the TCU from pulse counts only: the
default sensor set-up, 69 teeth on the transmission output shaft (the wheel
whose speed feeds the estimators; the thesis's Example 5.3 sensor), at the 16 ms
loop.  Each case is compared with the ideal run (``estimator='true'``, known
true acceleration) of the same fill error.

Measured (see the report of issue 6): Scheme A (preset 5.2-A) stays within 0.1 of
the ideal dip only with +0.1 s fill error; Scheme B and the other cases are
strict xfails with their numbers.  The cause is the quality indicator's noise
floor, not the estimators' lag: a pulse-count difference of a 69-tooth wheel at
16 ms is quantised to 356 rad/s^2, and any estimator fast enough for the
torque phase (bandwidth >= 5 rad/s) keeps 10-25 rad/s^2 RMS of it, while the
hybrid's triggers act on 20 % / 80 % of a 7.3 rad/s^2 initial - target span and
take the initial value q0 from the single cycle of the request.  Both are in
tcu/strategies.py (not retuned here).
"""
import numpy as np
import pytest

from shiftbench.tcu.acceleration import make_estimator
from shiftbench.tcu.calibration import Calibration
from shiftbench.tcu.speed import PulseSpeed
from shiftbench.tools.logs import read_log
from shiftbench.tools.simulation import Scenario, simulate

FILL_ERRORS = (0.0, 0.1, -0.1)
ESTIMATORS = ("true", "scheme-a", "scheme-b", "baseline-a", "baseline-b")
# baseline-a (5 rad/s) locks 0.5 s later than the ideal run: 3 s leaves t_lock + 0.4 s in the log
DURATION = 3.0

# |dip - dip_true| measured for the cases outside 0.1 (estimator, fill error): value
OUT_OF_REACH = {
    ("scheme-a", 0.0): 0.114, ("scheme-a", -0.1): 0.131,
    ("scheme-b", 0.0): 0.320, ("scheme-b", 0.1): 0.488, ("scheme-b", -0.1): 0.211,
}


@pytest.fixture(scope="module")
def runs():
    return {(est, fe): simulate(Scenario(estimator=est, fill_time_error=fe, duration=DURATION)).metrics
            for est in ESTIMATORS for fe in FILL_ERRORS}


def _dev(runs, est, fe, metric="torque_phase_dip_ratio"):
    m, ideal = runs[est, fe], runs["true", fe]
    assert m["complete"] and ideal["complete"], (m, ideal)
    return abs(m[metric] - ideal[metric])


def _case_list():
    for est in ("scheme-a", "scheme-b"):
        for fe in FILL_ERRORS:
            measured = OUT_OF_REACH.get((est, fe))
            marks = () if measured is None else pytest.mark.xfail(
                strict=True, reason=f"|dip - dip_true| measured {measured}: quality-indicator noise vs triggers")
            yield pytest.param(est, fe, marks=marks, id=f"{est}-fill{fe:+.1f}")


@pytest.mark.parametrize("est, fe", list(_case_list()))
def test_fig_6_1_scheme_keeps_the_ideal_dip(runs, est, fe):
    assert _dev(runs, est, fe) <= 0.1


@pytest.mark.parametrize("fe", FILL_ERRORS)
@pytest.mark.parametrize("scheme, baseline", [("scheme-a", "baseline-a"), ("scheme-b", "baseline-b")])
def test_fig_6_2_6_3_raw_baseline_further_from_ideal(runs, scheme, baseline, fe):
    assert _dev(runs, baseline, fe) > _dev(runs, scheme, fe)


@pytest.mark.parametrize("fe", FILL_ERRORS)
def test_fig_6_3_scheme_b_removes_the_baseline_speed_phase_overshoot(runs, fe):
    # the 80 rad/s filtered difference feeds its noise into the speed-phase sliding control
    assert _dev(runs, "baseline-b", fe, "overshoot_ratio") > 5 * _dev(runs, "scheme-b", fe, "overshoot_ratio")


def test_scheme_state_is_on_the_status_frames(tmp_path):
    """The log alone redraws the estimator: rerun it on the logged pulse counts and compare."""
    log = tmp_path / "scheme-b.blf"
    simulate(Scenario(estimator="scheme-b", duration=1.2), log=log)
    d = read_log(log)
    est, fz = d.messages["TcuEstimator"], d.messages["TcuFuzzy"]
    quality = d.messages["TcuControl"]["QualityAccel"]
    pulses = d.messages["PlantPulses"]
    speed = PulseSpeed(Calibration().teeth_output, 0.016)
    w = [speed.update(int(n), int(k)) for n, k in zip(pulses["PulsesOutputShaft"], pulses["PlantCycle"])]
    again = make_estimator("scheme-b")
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
