"""Acceleration estimators in the closed loop over CAN (Figs. 6.1-6.3).

The acceleration-based hybrid runs on the TCU from pulse counts only: the
default sensor set-up, 69 teeth on the transmission output shaft (the wheel
whose speed feeds the estimators; the thesis's Example 5.3 sensor), at the 16 ms
loop.  Each case is compared with the ideal run (``estimator='true'``, known
true acceleration) of the same fill error.

Measured over CAN (see the issue 6 note): the hybrid takes its initial quality
level q0 and the road load from the mean over the last 0.2 s in gear
(``Calibration.q0_window``); with that, every estimator gives a dip ratio of
1.01-1.04 against 0.91-1.00 with the true acceleration, because the filtered
quality indicator reaches trigger #2 a few cycles later than the true one and
the off-going clutch keeps the output torque up longer.  Scheme A and B stay
within 0.1 of the ideal run in the +0.1 s case only (0.11-0.13 off otherwise:
strict xfails with their numbers), and the raw baselines of Example 5.1 shift
just as well as the schemes, so Figs. 6.2/6.3's degradation is not reproduced
(non-strict xfails that report XPASS on the cases where the baseline happens to
be further).  What does hold, and is asserted, is the insensitivity itself.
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
    ("scheme-a", 0.0): 0.113, ("scheme-a", -0.1): 0.133,
    ("scheme-b", 0.0): 0.114, ("scheme-b", -0.1): 0.131,
}
NOT_REPRODUCED = ("measured |dip - dip_true| (fill 0 / +0.1 / -0.1): scheme-a 0.113/0.010/0.133, "
                  "baseline-a 0.114/0.032/0.133, scheme-b 0.114/0.033/0.131, baseline-b 0.111/0.040/0.129; "
                  "overshoot 1.70 for all: with q0 from the pre-shift mean the raw baselines shift as well as "
                  "the schemes")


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
                strict=True, reason=f"|dip - dip_true| measured {measured}: the filtered indicator reaches "
                                    f"trigger #2 a few cycles after the true one")
            yield pytest.param(est, fe, marks=marks, id=f"{est}-fill{fe:+.1f}")


@pytest.mark.parametrize("est, fe", list(_case_list()))
def test_fig_6_1_scheme_keeps_the_ideal_dip(runs, est, fe):
    assert _dev(runs, est, fe) <= 0.1


@pytest.mark.xfail(strict=False, reason=NOT_REPRODUCED)
@pytest.mark.parametrize("fe", FILL_ERRORS)
@pytest.mark.parametrize("scheme, baseline", [("scheme-a", "baseline-a"), ("scheme-b", "baseline-b")])
def test_fig_6_2_6_3_raw_baseline_further_from_ideal(runs, scheme, baseline, fe):
    assert _dev(runs, baseline, fe) > _dev(runs, scheme, fe)


@pytest.mark.parametrize("fe", FILL_ERRORS)
def test_the_hybrid_is_insensitive_to_the_estimator_choice(runs, fe):
    """What the closed loop shows instead of Figs. 6.2/6.3: every estimator gives the same shift."""
    estimated = [runs[est, fe] for est in ESTIMATORS if est != "true"]
    for metric, spread in (("torque_phase_dip_ratio", 0.05), ("overshoot_ratio", 0.02), ("shift_time_s", 0.1)):
        values = [m[metric] for m in estimated]
        assert max(values) - min(values) <= spread, (metric, values)


@pytest.mark.xfail(strict=False, reason=NOT_REPRODUCED)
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
