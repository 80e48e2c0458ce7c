"""Acceleration estimators in the closed loop over CAN (Figs. 6.1-6.3).

The acceleration-based hybrid runs on the TCU from its speed sensors only, at the
16 ms loop, with the sensor kind's calibration and estimator presets.  The thesis's
claims are defined once in ``shiftbench.tools.thesis.reproduce`` (``shiftbench reproduce``
reports them); each claim x case x reading (profile, and on noisy speed the noise reading,
over sensor seeds 0-4: it holds at 4 of them) is one test here, a missed one a strict
xfail whose reason gives the measured numbers:

* Fig. 6.1 under ``noisy-speed`` (Example 5.1's noise and presets, the thesis's set-up)
  and under ``edge-time`` (69-tooth wheels timed at 1 us, Scheme A with K_p = 10): Schemes
  A and B keep the true-acceleration run's dip and overshoot within 0.1;
* Figs. 6.2 / 6.3 under ``noisy-speed``: the base-lines of Example 5.1 degrade the shift.

On 69-tooth pulse counts (below) the estimators cannot resolve the triggers at all: the
quality drop is far below the estimates' own spread before the shift (std 11-22 rad/s^2
for the schemes and the 5 rad/s baseline, 147 for the 80 rad/s one; one count of a
69-tooth wheel in 16 ms is 356 rad/s^2), so triggers #1 and #2 fire in the request cycle
with every estimator and the torque phase is carried by the off-going hold floor and
trigger #3 (the counted slip angle): the same shift whatever the estimator.
"""
import numpy as np
import pytest

from conftest import claim_cases
from shiftbench.tcu import trajectories as tj
from shiftbench.tcu.acceleration import make_estimator
from shiftbench.tcu.calibration import Calibration
from shiftbench.tools.thesis.estimation import log_speeds
from shiftbench.tools.logs.reading import read_log
from shiftbench.tools.thesis.reproduce import claim
from shiftbench.tools.running.scenario import load_setup
from shiftbench.tools.running.simulation import simulate

FILL_ERRORS = (0.0, 0.1, -0.1)
ESTIMATORS = ("true", "scheme-a", "scheme-b", "baseline-a", "baseline-b")
# the slowest of these shifts locks 1.3 s after the 0.5 s request: 2.3 s leaves t_lock + 0.4 s in the log
DURATION = 2.3

_NOISE_FIRES_THE_TRIGGERS = (
    "Example 5.1's printed thresholds (Scheme B: max_e 2, max_fuz 4 rad/s^2) sit below the filtered noise of 0.22 "
    "(rad/s)^2 at 16 ms: Scheme B's bandwidth adapter runs at 112 rad/s on average, the estimate's pre-shift std is "
    "16 rad/s^2 against the 7.3 rad/s^2 trigger span, the noise the estimates let through fires triggers #1/#2 "
    "before the torque transfer (in the request cycle at some seeds) and the off-going's hold floor carries the "
    "torque phase -- a shallower dip than the ideal run's, the verdict moving with the seed.  With the thresholds "
    "raised above the noise (max_e 20-80 rad/s^2) Scheme B is smooth but lags: dip 0.26 below the ideal run's at "
    "+0.1 s (measured)")
_THE_ESTIMATES_LAG = (
    "at 0.22 rpm^2 (0.0024 (rad/s)^2) no noise fires the triggers early: the estimates' lag does (Example 5.1's "
    "presets, a 5 rad/s base-line corrected at K_p 5 and Scheme B near its small band): triggers #1/#2 fire two "
    "cycles after the true-acceleration run's, and in the late fill the torque phase dips deeper")
_THE_THESIS_IDEAL_IS_NOT = (
    "the thesis profile's own true-acceleration run is not the ideal shift the claim compares with: the raw true "
    "A_o dips at the on-coming's torque onset (the driveline twist), trigger #2 fires and releases the off-going "
    "to zero, the engine flares, and eq. (27) at the 16 ms loop follows the rising output torque (docs/thesis-"
    "profile.md); the estimates' runs part from it by more than 0.1 in dip or overshoot")
_SEEDS_FIRE = "; the noise fires the triggers differently at each seed"


def _thesis(measured, why=_THE_THESIS_IDEAL_IS_NOT):
    return f"measured {measured}: {why}"


#: the claims' cases the bench misses: (claim, case, reading) -> the measured numbers and why
MISSED = {
    ("6.1/noisy-speed", "scheme-a, fill -0.1 s", "shipped, 0.22 (rad/s)^2"): (
        "measured: holds at seed 0 only (dip +0.033 against the true-acceleration run); at seeds 1-4 dip +0.135 to "
        "+0.137, overshoot within 0.031: " + _NOISE_FIRES_THE_TRIGGERS),
    ("6.1/noisy-speed", "scheme-a, fill +0.0 s", "shipped, 0.22 (rad/s)^2"): (
        "measured: holds at seed 0 only (dip -0.009); at seeds 1-4 dip +0.116 to +0.130: " + _NOISE_FIRES_THE_TRIGGERS),
    ("6.1/noisy-speed", "scheme-b, fill -0.1 s", "shipped, 0.22 (rad/s)^2"): (
        "measured: holds at seeds 1, 3 (dip -0.022, +0.085); at seeds 0, 2, 4 dip +0.120 to +0.136: "
        + _NOISE_FIRES_THE_TRIGGERS),
    ("6.1/noisy-speed", "scheme-b, fill +0.0 s", "shipped, 0.22 (rad/s)^2"): (
        "measured: holds at seed 3 only (dip +0.066); at seeds 0-2, 4 dip +0.113 to +0.132: "
        + _NOISE_FIRES_THE_TRIGGERS),
    ("6.1/noisy-speed", "scheme-a, fill +0.1 s", "shipped, 0.22 rpm^2"): (
        "measured: at every seed dip 0.890 against the true-acceleration run's 1.004 (-0.114), overshoot within "
        "0.002: " + _THE_ESTIMATES_LAG),
    ("6.1/noisy-speed", "scheme-b, fill +0.1 s", "shipped, 0.22 rpm^2"): (
        "measured: holds at seeds 1, 4 (dip -0.041, -0.040); at seeds 0, 2, 3 dip -0.114: " + _THE_ESTIMATES_LAG),
    **{("6.1/noisy-speed", f"{est}, fill {fe}", reading): _thesis(measured, _THE_THESIS_IDEAL_IS_NOT + _SEEDS_FIRE)
       for est, fe, reading, measured in (
           ("scheme-a", "-0.1 s", "thesis, 0.22 (rad/s)^2", "at 0 of 5 seeds; seed 0: dip -0.074 (true A_o 0.429), "
                                                           "overshoot 4.262 (true A_o 2.124)"),
           ("scheme-a", "+0.0 s", "thesis, 0.22 (rad/s)^2", "at 1 of 5 seeds (3); seed 0: dip -0.086 (true A_o "
                                                           "0.856), overshoot 4.273 (2.755)"),
           ("scheme-a", "+0.1 s", "thesis, 0.22 (rad/s)^2", "at 0 of 5 seeds; seed 0: dip -0.086 (true A_o 1.059), "
                                                           "overshoot 4.262 (2.686)"),
           ("scheme-b", "-0.1 s", "thesis, 0.22 (rad/s)^2", "at 1 of 5 seeds (4); seed 0: dip -0.085 (true A_o "
                                                           "0.429), overshoot 4.256 (2.124)"),
           ("scheme-b", "+0.0 s", "thesis, 0.22 (rad/s)^2", "at 1 of 5 seeds (3); seed 0: dip -0.085 (true A_o "
                                                           "0.856), overshoot 4.247 (2.755)"),
           ("scheme-b", "+0.1 s", "thesis, 0.22 (rad/s)^2", "at 0 of 5 seeds; seed 0: dip -0.085 (true A_o 1.059), "
                                                           "overshoot 4.265 (2.686)"),
           ("scheme-a", "-0.1 s", "thesis, 0.22 rpm^2", "at 0 of 5 seeds; seed 0: dip 0.574 (true A_o 0.424, +0.150), "
                                                       "overshoot 2.932 (2.567, +0.365)"),
           ("scheme-a", "+0.0 s", "thesis, 0.22 rpm^2", "at 0 of 5 seeds; seed 0: dip 0.986 (true A_o 0.857, +0.129), "
                                                       "overshoot 1.605 (2.612, -1.006)"),
           ("scheme-a", "+0.1 s", "thesis, 0.22 rpm^2", "at 0 of 5 seeds; seed 0: dip 0.961 (true A_o 1.080, -0.120)"),
           ("scheme-b", "-0.1 s", "thesis, 0.22 rpm^2", "at 0 of 5 seeds; seed 0: dip 0.575 (true A_o 0.424, +0.151), "
                                                       "overshoot 2.955 (2.567, +0.388)"),
           ("scheme-b", "+0.0 s", "thesis, 0.22 rpm^2", "at 0 of 5 seeds; seed 0: dip 0.984 (true A_o 0.857, +0.127), "
                                                       "overshoot 1.663 (2.612, -0.949)"),
           ("scheme-b", "+0.1 s", "thesis, 0.22 rpm^2", "at 0 of 5 seeds; seed 0: dip 0.960 (true A_o 1.080, -0.121)"),
       )},
    **{("6.1/edge-time", f"{est}, fill {fe}", "thesis"): _thesis(measured) for est, fe, measured in (
        ("scheme-a", "-0.1 s", "dip 0.503 (true A_o 0.422, +0.082), overshoot 3.285 (2.855, +0.430)"),
        ("scheme-a", "+0.0 s", "dip 0.968 (true A_o 0.854, +0.114), overshoot 2.585 (2.810, -0.225)"),
        ("scheme-a", "+0.1 s", "dip 0.968 (true A_o 1.088, -0.120)"),
        ("scheme-b", "-0.1 s", "dip 0.505 (true A_o 0.422, +0.083), overshoot 3.239 (2.855, +0.384)"),
        ("scheme-b", "+0.0 s", "dip 0.979 (true A_o 0.854, +0.124), overshoot 1.921 (2.810, -0.890)"),
        ("scheme-b", "+0.1 s", "dip 0.967 (true A_o 1.088, -0.121)"))},
    ("6.3/noisy-speed", "any fill case", "shipped, 0.22 (rad/s)^2"): (
        "measured at 0 of 5 seeds; seed 0 (fill -0.1 / 0 / +0.1 s): dip higher by 0.137 / 0.128 / 0.037, overshoot "
        "lower by 0.035 / 0.019 / 0.001, shift shorter by 0.092 / 0.056 / 0.000 s than the true-acceleration run: "
        "the 80 rad/s base-line's noise (pre-shift std 18 rad/s^2) fires triggers #1/#2 in the request cycle and "
        "the off-going's hold floor carries the torque phase, a better dip; the speed phase's integral sliding law "
        "averages the noise out.  Under the thesis profile (trigger #2 releases to zero) the claim holds"),
    ("6.3/noisy-speed", "any fill case", "shipped, 0.22 rpm^2"): (
        "measured at 0 of 5 seeds; seed 0: dip lower by at most 0.042, overshoot and shift within 0.016: at 0.0024 "
        "(rad/s)^2 the 80 rad/s base-line's noise is a tenth of its (rad/s)^2 level (std ~1.9 rad/s^2, under the "
        "7.3 rad/s^2 span), so the hybrid on it shifts like the true run.  Under the thesis profile the claim holds"),
}


@pytest.mark.parametrize("key, label, reading", list(claim_cases(("6.1/noisy-speed", "6.1/edge-time"), MISSED)))
def test_fig_6_1_the_schemes_keep_the_ideal_dip_and_overshoot(claims_matrix, key, label, reading):
    outcome = claim(key).evaluate(claims_matrix, label, reading)
    assert outcome.met, outcome.measured


@pytest.mark.parametrize("key, label, reading", list(claim_cases(("6.2/noisy-speed", "6.3/noisy-speed"), MISSED)))
def test_fig_6_2_6_3_the_baselines_degrade_the_shift(claims_matrix, key, label, reading):
    """In at least one fill case the dip is >= 0.15 lower, the overshoot >= 0.15 higher or the shift >= 0.15 s longer."""
    outcome = claim(key).evaluate(claims_matrix, label, reading)
    assert outcome.met, outcome.measured


def test_the_noisy_base_line_fires_the_triggers_in_the_request_cycle(tmp_path):
    """Why Fig. 6.3 (and Scheme B's Fig. 6.1) miss on noisy speed: the 80 rad/s base-line's noise exceeds the span."""
    log = tmp_path / "baseline-b.blf"
    setup = load_setup(estimator="baseline-b", duration=1.0, sensor_kind="noisy-speed")
    dt = simulate(setup, log=log).loop_time
    status = read_log(log).messages["TcuStatus"]
    k = int(round(setup.scenario.t_shift / dt))
    assert np.flatnonzero(status["Trigger1"])[0] - k <= 1 and np.flatnonzero(status["Trigger2"])[0] - k <= 1


@pytest.fixture(scope="module")
def pulse_runs():
    """The 5 quality sources x 3 fill cases on 69-tooth pulse counts."""
    return {(est, fe): simulate(load_setup(estimator=est, fill_time_error=fe, duration=DURATION,
                                           sensor_kind="pulse-count")).metrics
            for est in ESTIMATORS for fe in FILL_ERRORS}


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
    assert np.allclose(fz["FilterBandwidth"][done], [r.c for r in rec], atol=0.5)   # its 1 rad/s LSB: 200 rad/s fits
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
    T_e = float(np.mean(d.messages["EcmEngineStatus"]["EngineTorque"]))
    load = tj.load_from_A_o(cal, 1, T_e, float(np.mean(d.messages["TruthAcceleration"]["A_o"][:4 * k])))
    span = tj.quasi_steady_A_o(cal, 1, T_e, load) - tj.quasi_steady_A_o(cal, 2, T_e, load)
    pre = control["QualityAccel"][k - round(cal.q0_window / dt):k]
    assert 5.0 < span < 10.0                       # 7.3 rad/s^2
    assert np.std(pre) > span                      # measured 11-147 rad/s^2
    fired = np.nonzero(status["Trigger2"])[0]
    assert len(fired) and fired[0] - k <= 4        # trigger #2 within 4 cycles of the request
