"""Acceleration estimators of chapter 5 on plant data (Examples 5.1, 5.2, 5.3), and the scores of docs/estimation.md.

The thesis's claims about the examples are one test per claim, example and preset (the printed one, and the
retuned one where the printed one does not give the claim) and scoring (the fair one, the default verdict, and
the earlier one); a claim the bench misses is a strict xfail whose reason gives the measured numbers
(``python -m shiftbench.tools.thesis.estimation`` prints them all).
"""
import math

import numpy as np
import pytest

from shiftbench.dbc import contract
from shiftbench.params import ParameterError
from shiftbench.tcu.acceleration import (
    ESTIMATOR_NAMES, PRESETS, AccelerationEstimator, EstimatorParams, make_estimator, memberships,
)
from shiftbench.tools.thesis.estimation import (
    CLAIMS, EARLIER, FAIR, LITTLE_DISTORTION, MUCH_LESS_DISTORTION, RETUNED, SMOOTH, SPLIT_HZ, ExampleData,
    band_split, error_stats, evaluate_example, example_data, judge, judge_claims, lag_of, pulse_count_speeds,
    run_estimator, score_estimate, scored_window,
)

DT = contract().loop_time    # the TCU loop time the estimators run at


@pytest.fixture(scope="module")
def ex51():
    return example_data("5.1", seed=0)


@pytest.fixture(scope="module")
def ex52():
    return example_data("5.2")


@pytest.fixture(scope="module")
def ex53():
    return example_data("5.3")


@pytest.fixture(scope="module")
def examples(ex51, ex52, ex53):
    return {"5.1": ex51, "5.2": ex52, "5.3": ex53}


def test_memberships_partition_and_shape():
    p1, p2, p3 = 0.2, 0.5, 0.8
    for x in np.linspace(0, 1.5, 61):
        S, M, B = memberships(x, p1, p2, p3)
        assert math.isclose(S + M + B, 1.0)
        assert min(S, M, B) >= 0
    assert memberships(0.1, p1, p2, p3) == (1.0, 0.0, 0.0)
    assert memberships(p2, p1, p2, p3) == (0.0, 1.0, 0.0)
    assert memberships(2.0, p1, p2, p3) == (0.0, 0.0, 1.0)


def test_baseline_is_exact_zoh_filter_of_the_difference():
    dt, a = DT, 5.0
    est = AccelerationEstimator(EstimatorParams(scheme="baseline", baseline_bw=a), dt)
    # constant acceleration: every difference equals it, so the filter holds it exactly
    speeds = 10.0 + 3.0 * dt * np.arange(50)
    out = run_estimator(est, speeds)
    assert np.allclose(out[1:], 3.0)
    # a step of the difference after the start-up: the response is 1 - exp(-a k dt), the exact discretisation
    z = 20
    speeds = np.concatenate([np.zeros(z), dt * np.arange(1, 40)])
    out = run_estimator(est, speeds)
    k = np.arange(1, 40)
    assert np.allclose(out[z:], 1 - np.exp(-a * dt * k))


def test_start_up_is_the_running_mean_of_the_differences():
    dt, a = DT, 5.0
    rng = np.random.default_rng(4)
    speeds = np.cumsum(rng.normal(0.0, 1.0, 40))
    d = np.diff(speeds) / dt
    out = run_estimator(AccelerationEstimator(EstimatorParams(scheme="baseline", baseline_bw=a), dt), speeds)
    n_mean = int(1.0 / (1.0 - math.exp(-a * dt)))     # the running mean remembers less than the filter
    assert np.allclose(out[1:n_mean + 1], np.cumsum(d[:n_mean]) / np.arange(1, n_mean + 1))
    phi = math.exp(-a * dt)
    assert np.allclose(out[n_mean + 1:], phi * out[n_mean:-1] + (1 - phi) * d[n_mean:])


def test_direct_difference_and_reset():
    est = make_estimator("direct", dt=0.01)
    assert est.update(5.0) == 0.0
    assert est.update(5.2) == pytest.approx(20.0)
    est.reset()
    assert est.update(7.0) == 0.0          # no memory of the 5.2 before the reset
    assert est.update(7.1) == pytest.approx(10.0)


def test_state_record_and_reset_reproduce(ex51):
    est = make_estimator("5.1-A", DT)
    first = run_estimator(est, ex51.speed[:80])
    rec = est.record
    assert rec.A_hat == first[-1] and rec.e == pytest.approx(rec.x1 - rec.x2)
    assert rec.mem_S + rec.mem_M + rec.mem_B == pytest.approx(1.0)
    again = run_estimator(est, ex51.speed[:80])   # run_estimator resets first
    assert np.array_equal(first, again)


def test_scheme_a_control_follows_previous_fuzzy_error(ex51):
    """u_k = -K_p fuzzy(e_{k-1}) - K_D (fuzzy(e_{k-1}) - fuzzy(e_{k-2}))/dt (eq. 42)."""
    est = make_estimator("5.3-A", DT)
    p = est.params
    fz = [0.0, 0.0]
    est.update(ex51.speed[0])
    for w in ex51.speed[1:120]:
        est.update(w)
        r = est.record
        assert r.u == pytest.approx(-p.K_p * fz[-1] - p.K_D * (fz[-1] - fz[-2]) / est.dt)
        assert r.A_hat == pytest.approx(r.A_tilde + r.u)
        fz.append(r.fuzzy_e)


def test_scheme_b_bandwidth_between_its_bands(ex51):
    est = make_estimator("5.1-B", DT)
    p = est.params
    cs = []
    for w in ex51.speed:
        est.update(w)
        cs.append(est.record.c)
    cs = np.array(cs)
    assert cs.min() >= p.band_small - 1e-9 and cs.max() <= p.band_big + 1e-9
    assert cs.max() > cs.min()     # it adapts


def test_example_5_1_scheme_a_reduces_max_error(ex51):
    r = evaluate_example("5.1", "A", data=ex51)
    assert r["scheme"]["max"] < r["baseline"]["max"]


def test_pulse_count_speed_resolution():
    teeth, dt = 16, DT
    w = 40.0
    angles = w * dt * np.arange(1, 200)
    speeds = pulse_count_speeds(angles, teeth, dt)
    q = 2 * np.pi / (teeth * dt)
    assert np.allclose(speeds / q, np.round(speeds / q))          # whole pulses per cycle
    assert abs(speeds[1:].mean() - w) < q / len(speeds) * 2       # unbiased on average
    # a 16-bit counter wrap is invisible: the same speeds 10,000 revolutions on
    assert np.allclose(pulse_count_speeds(angles + 2 * np.pi * 10_000, teeth, dt), speeds)


def test_quantised_16_teeth_both_schemes_beat_direct_by_3x(ex52):
    direct = error_stats(run_estimator(make_estimator("direct", DT), ex52.speed), ex52.A_true, ex52.scored)
    for name in ("scheme-a", "scheme-b"):
        est = make_estimator(name, DT, kind=ex52.kind)     # the TCU's presets for the example's pulse counts
        stats = error_stats(run_estimator(est, ex52.speed), ex52.A_true, ex52.scored)
        assert 3 * stats["rms"] <= direct["rms"], (name, stats, direct)


def test_testcell_examples_sweep_the_thesis_speed_ranges(ex52, ex53):
    rpm = ex52.w_2 * 60 / (2 * np.pi)
    assert rpm.min() < 60 and 400 < rpm.max() < 470
    rpm = ex53.w_2 * 60 / (2 * np.pi)
    assert rpm.min() < 170 and 740 < rpm.max() < 800


def test_every_preset_is_valid_and_factory_names():
    for name in ESTIMATOR_NAMES:
        assert isinstance(make_estimator(name, DT), AccelerationEstimator)
    assert len([k for k in PRESETS if k[:3] in ("5.1", "5.2", "5.3")]) >= 12
    with pytest.raises(ParameterError, match="unknown acceleration estimator"):
        make_estimator("kalman", DT)
    with pytest.raises(ParameterError, match="e_p1 < e_p2"):
        EstimatorParams(e_p1=0.6)
    with pytest.raises(ParameterError, match="scheme"):
        EstimatorParams(scheme="C")


def test_example_5_2_printed_scheme_b_is_noise_driven_on_16_teeth(ex52):
    """Why scheme-b uses pulse-B: the printed thresholds sit inside the quantisation noise."""
    direct = error_stats(run_estimator(make_estimator("direct", DT), ex52.speed), ex52.A_true, ex52.scored)
    printed = error_stats(run_estimator(make_estimator("5.2-B", DT), ex52.speed), ex52.A_true, ex52.scored)
    ratio = direct["rms"] / printed["rms"]
    assert 1.5 < ratio < 3.0, ratio        # measured 2.3


# --- the scores: noise and distortion apart (docs/estimation.md) --------------------------------------------------

def test_band_split_separates_a_slow_and_a_fast_sine_without_moving_them():
    t = np.arange(200) * DT
    slow, fast = 3.0 * np.sin(2 * np.pi * 1.0 * t), 2.0 * np.sin(2 * np.pi * 15.0 * t)
    low, high = band_split(slow + fast, DT)
    assert np.allclose(low + high, slow + fast, rtol=0, atol=1e-12)

    def rms(x):
        return np.sqrt(np.mean(x ** 2))
    # 1 Hz and 15 Hz are a factor 5 and 3 from the 5 Hz split of the 8th-order (forward + backward) Butterworth;
    # within a 5 Hz period of the window's ends the filter's start-up shows (Gustafsson's initial conditions)
    inside = slice(13, -13)
    assert rms((low - slow)[inside]) < 0.005 * 3.0 and rms(low - slow) < 0.04 * 3.0
    assert rms((high - fast)[inside]) < 0.005 * 3.0 and rms(high - fast) < 0.04 * 3.0
    assert lag_of(low, slow, DT) == 0.0          # zero phase
    with pytest.raises(ParameterError, match="Nyquist"):
        band_split(slow, DT, f_c=0.5 / DT)


def test_lag_of_resolves_delays_between_cycles_and_tells_a_lead():
    t = np.arange(200) * DT
    pulse = lambda tau: np.exp(-(((t - 1.6) - tau) / 0.08) ** 2)    # a smooth transient, like a torque phase
    assert lag_of(pulse(0.037), pulse(0.0), DT) == pytest.approx(0.037, abs=0.001)     # 2.3 cycles late
    assert lag_of(pulse(-0.020), pulse(0.0), DT) == pytest.approx(-0.020, abs=0.001)   # leads
    for f, tau in ((0.8, 0.0513), (2.0, 0.08)):       # sines: a delay under half a period
        w = 2 * np.pi * f
        assert lag_of(np.sin(w * (t - tau)), np.sin(w * t), DT) == pytest.approx(tau, abs=0.003)


def _sine_example(f, amplitude=50.0, duration=4.0):
    """Speeds whose differences are exactly A_k = amplitude sin(w k dt): the direct difference is the truth."""
    k = np.arange(int(round(duration / DT)))
    A = amplitude * np.sin(2 * np.pi * f * k * DT)
    speeds = 20.0 + DT * np.cumsum(A)
    return speeds, A, k * DT >= 1.0


def test_a_first_order_base_line_lags_and_attenuates_as_its_transfer_function_says():
    """The 5 rad/s base-line y_k = phi y_(k-1) + (1 - phi) d_k on a 1 Hz acceleration: H(e^(i w dt)) gives the lag
    arg(H)/w and the low-pass error |H - 1| A/sqrt(2); no noise."""
    f, a = 1.0, PRESETS["5.1-baseline-a"].baseline_bw
    speeds, A, scored = _sine_example(f)
    est = run_estimator(make_estimator("5.1-baseline-a", DT), speeds)
    r = score_estimate(est[scored], A[scored], DT)
    w, phi = 2 * np.pi * f, math.exp(-a * DT)
    H = (1 - phi) / (1 - phi * np.exp(-1j * w * DT))
    # 135 ms; the correlation peak of a steady sine moves by a few ms with the window's ends (130 ms measured)
    assert r["lag_ms"] == pytest.approx(1000 * -np.angle(H) / w, abs=6.0)
    assert r["lowpass_rms"] == pytest.approx(abs(H - 1) * 50.0 / math.sqrt(2), rel=0.03)
    assert r["noise"] < 0.02 * 50.0        # only the split's start-up at the window's ends (0.51 measured)
    direct = score_estimate(run_estimator(make_estimator("direct", DT), speeds)[scored], A[scored], DT)
    # the direct difference is the truth here: no distortion, and the truth's own high part as its noise
    assert direct["lag_ms"] == 0.0 and direct["lowpass_rms"] < 1e-9
    assert direct["noise"] == pytest.approx(np.sqrt(np.mean(band_split(A[scored], DT)[1] ** 2)), rel=1e-9)


def test_white_noise_is_scored_as_noise_above_the_split_and_low_pass_error_below():
    """Estimate = truth + white noise of std 10: the share of its variance above 5 Hz is 1 - 2 f_c dt = 0.84."""
    t = np.arange(400) * DT
    truth = 30.0 * np.sin(2 * np.pi * 0.7 * t)
    noise = np.random.default_rng(5).normal(0.0, 10.0, len(t))
    r = score_estimate(truth + noise, truth, DT)
    share = 2 * SPLIT_HZ * DT
    assert r["noise"] == pytest.approx(10.0 * math.sqrt(1 - share), rel=0.1)
    assert r["lowpass_rms"] == pytest.approx(10.0 * math.sqrt(share), rel=0.25)
    assert abs(r["lag_ms"]) < 1000 * DT     # noise moves the correlation peak by less than a cycle (6 ms)


def test_scored_window_refuses_missing_cycles(ex52):
    import dataclasses
    window = scored_window(ex52)
    assert np.all(ex52.t[window] >= 1.0) and np.all(np.diff(np.rint(ex52.t[window] / DT)) == 1)
    cut = np.ones(len(ex52.t), bool)
    cut[window.start + 10] = False
    gap = dataclasses.replace(ex52, **{f.name: getattr(ex52, f.name)[cut] for f in dataclasses.fields(ex52)
                                      if isinstance(getattr(ex52, f.name), np.ndarray)})
    with pytest.raises(ParameterError, match="not consecutive"):
        scored_window(gap)


# --- the thesis's claims about Examples 5.1-5.3 (docs/estimation.md) ----------------------------------------------

def test_claims_are_the_thesis_sentences_two_per_example_and_scheme():
    assert len(CLAIMS) == 12
    for example in ("5.1", "5.2", "5.3"):
        for scheme in ("A", "B"):
            props = [c.prop for c in CLAIMS if (c.example, c.scheme) == (example, scheme)]
            assert props == [SMOOTH, MUCH_LESS_DISTORTION if scheme == "A" else LITTLE_DISTORTION]
    said = {c.name: c for c in CLAIMS}
    assert said["5.1-B smooth"].versus == "baseline" and "smooth acceleration signals (comparing to baseline)" in \
        said["5.1-B smooth"].statement
    assert said["5.2-A smooth"].versus == "direct" and "direct finite difference" in said["5.2-A smooth"].statement
    assert all(c.versus == "baseline" for c in CLAIMS if c.prop != SMOOTH)


def _judged(scheme, versus, example="5.3", name="B", delay=0.0):
    """A result of evaluate_example's shape with the given scores for the scheme and for both compared estimates."""
    return {"example": example, "scheme_name": name, "dt": 0.016, "truth": {"delay_lowpass_rms": delay},
            "scheme": {"preset": "x", **scheme}, "baseline": versus, "direct": versus}


def test_judge_applies_each_bound_to_the_numbers_it_is_given():
    result = _judged
    little = next(c for c in CLAIMS if c.name == "5.3-B little distortion")
    base = {"noise": 100.0, "lowpass_rms": 10.0, "lag_ms": -20.0}
    v = judge(little, result({"noise": 1.0, "lowpass_rms": 20.0, "lag_ms": 52.0}, base), EARLIER)
    assert v["met"] and [c["bound"] for c in v["checks"]] == [20.0, 52.0]   # 2 x 10; |-20| + 2 cycles of 16 ms
    v = judge(little, result({"noise": 1.0, "lowpass_rms": 20.0, "lag_ms": -52.5}, base), EARLIER)
    assert not v["met"] and "lag 52.5 ms > 52.0 ms" in v["measured"]         # a lead counts as a lag
    much = next(c for c in CLAIMS if c.name == "5.3-A much less distortion")
    v = judge(much, result({"noise": 1.0, "lowpass_rms": 5.0, "lag_ms": 10.0}, base, name="A"), EARLIER)
    assert v["met"] and [c["bound"] for c in v["checks"]] == [5.0, 10.0]
    smooth = next(c for c in CLAIMS if c.name == "5.3-A smooth")
    assert not judge(smooth, result({"noise": 50.1, "lowpass_rms": 0.0, "lag_ms": 0.0}, base, name="A"),
                     EARLIER)["met"]


def test_fair_judge_bounds_little_distortion_by_the_base_line_plus_two_cycles_of_the_truth():
    """The fair scoring judges the excesses; an undistorted base-line (lowpass_excess 0) still leaves Scheme B the
    truth's own error two cycles late, where the earlier scoring's 2 x 0 would leave nothing."""
    little = next(c for c in CLAIMS if c.name == "5.2-B little distortion")
    base = {"noise": 1137.0, "noise_excess": 1136.8, "lowpass_rms": 17.0, "lowpass_excess": 0.0, "lag_ms": -10.0}
    scheme = {"noise": 104.2, "noise_excess": 101.9, "lowpass_rms": 23.8, "lowpass_excess": 16.7, "lag_ms": 34.0}
    v = judge(little, _judged(scheme, base, example="5.2", delay=16.9))
    assert v["scoring"] == FAIR and v["met"]
    assert [(c["measure"], c["bound"]) for c in v["checks"]] == [("lowpass_excess", 16.9), ("lag_ms", 42.0)]
    assert "low-pass excess 16.7 <= 16.9 (baseline's 0.0 + the truth's 16.9 when 2 cycles late)" in v["measured"]
    assert not judge(little, _judged(scheme, base, example="5.2", delay=16.6))["met"]
    # smooth and much less distortion: the earlier factors on the excesses
    smooth = next(c for c in CLAIMS if c.name == "5.2-B smooth")
    v = judge(smooth, _judged(scheme, {**base, "noise_excess": 203.7}, example="5.2"))
    assert not v["met"] and v["checks"][0]["bound"] == pytest.approx(101.85)
    much = next(c for c in CLAIMS if c.name == "5.2-A much less distortion")
    v = judge(much, _judged({**scheme, "lag_ms": 5.0}, {**base, "lowpass_excess": 33.4}, example="5.2", name="A"))
    assert v["met"] and [c["bound"] for c in v["checks"]] == [16.7, 5.0]
    with pytest.raises(ParameterError, match="unknown scoring 'raw'"):
        judge(smooth, _judged(scheme, base), "raw")


def _exact_example(A, speed_noise=None):
    """ExampleData whose speeds difference to exactly A (the direct difference is the truth), plus ``speed_noise``."""
    k = np.arange(len(A))
    speed = 20.0 + DT * np.cumsum(A) + (0.0 if speed_noise is None else speed_noise)
    nan = np.full(len(A), np.nan)
    return ExampleData(t=k * DT, speed=speed, A_true=np.asarray(A, float), A_o=nan, T_s=nan, w_2=nan,
                       scored=k * DT >= 1.0, dt=DT, kind="noisy-speed")


def test_fair_scores_take_out_the_truth_s_high_part_and_the_direct_difference_s_low_pass_error():
    """A truth of 1 Hz and 10 Hz that the direct difference recovers exactly: the earlier noise of the direct
    difference is the truth's 10 Hz part, its noise_excess 0; every low-pass error is all excess (the direct's is 0);
    the truth two cycles late is off by 2 sin(pi f 2 dt) x its 1 Hz RMS (within the split's start-up at the ends of
    the 7 s window: 1.4 % measured)."""
    t = np.arange(int(round(8.0 / DT))) * DT
    A = 30.0 * np.sin(2 * np.pi * 1.0 * t) + 10.0 * np.sin(2 * np.pi * 10.0 * t)
    r = evaluate_example("5.1", "A", data=_exact_example(A))
    assert r["direct"]["noise"] == pytest.approx(10.0 / math.sqrt(2), rel=0.03)      # 10 Hz passes the split
    assert r["direct"]["noise"] == pytest.approx(r["truth"]["noise"], rel=1e-9)
    assert r["direct"]["noise_excess"] < 1e-5 and r["direct"]["lowpass_excess"] == 0.0
    for role in ("baseline", "scheme"):
        assert r[role]["lowpass_excess"] == pytest.approx(r[role]["lowpass_rms"], rel=1e-6)
        assert r[role]["noise_excess"] == pytest.approx(math.sqrt(max(0.0, r[role]["noise"] ** 2
                                                                     - r["truth"]["noise"] ** 2)))
    assert r["baseline"]["noise_excess"] == 0.0          # the 5 rad/s base-line is smoother than the truth: clamped
    assert r["truth"]["delay_lowpass_rms"] == pytest.approx(2 * math.sin(np.pi * 2 * DT) * 30.0 / math.sqrt(2),
                                                            rel=0.02)
    assert r["claims"] == judge_claims(r, FAIR) and r["claims_earlier"] == judge_claims(r, EARLIER)
    assert [c["scoring"] for c in r["claims"] + r["claims_earlier"]] == [FAIR, FAIR, EARLIER, EARLIER]


def test_noise_on_the_speed_is_all_low_pass_excess_of_nothing_but_the_direct_difference_keeps():
    """White noise of std 0.05 rad/s on the speeds of a smooth truth: the direct difference's noise_excess is the
    differenced noise above 5 Hz (a share 1 - f_c/f_N + sin(2 pi f_c dt)/(2 pi dt f_N) = 0.993 of its variance
    2 sigma^2/dt^2), and its low-pass error, all sensor, is taken out of every role's."""
    t = np.arange(int(round(4.0 / DT))) * DT
    A = 30.0 * np.sin(2 * np.pi * 1.0 * t)
    sigma = 0.05
    noise = np.random.default_rng(7).normal(0.0, sigma, len(t))
    r = evaluate_example("5.1", "A", data=_exact_example(A, noise))
    f_n = 0.5 / DT
    share = 1 - SPLIT_HZ / f_n + math.sin(2 * np.pi * SPLIT_HZ * DT) / (2 * np.pi * DT * f_n)
    assert r["direct"]["noise_excess"] == pytest.approx(math.sqrt(2 * share) * sigma / DT, rel=0.1)
    # the rest lies below 5 Hz, some 30 degrees of freedom in the 3 s window
    assert r["direct"]["lowpass_rms"] == pytest.approx(math.sqrt(2 * (1 - share)) * sigma / DT, rel=0.25)
    assert r["direct"]["lowpass_excess"] == 0.0
    b = r["baseline"]
    assert b["lowpass_excess"] == pytest.approx(math.sqrt(b["lowpass_rms"] ** 2 - r["direct"]["lowpass_rms"] ** 2))


#: (claim, preset) -> why the claim is missed under the earlier scoring, with the numbers measured (seed 0, split at
#: 5 Hz)
MISSED = {
    ("5.1-A much less distortion", "5.1-A"):
        "low-pass error 10.9 > 8.4 (0.5 x the 5 rad/s base-line's 16.8), lag 29 ms > 28.5 ms: K_p = 5 makes the "
        "base-line's 5 rad/s about a(1 + K_p) = 30 rad/s; K_p 8-12 halve the distortion but raise the noise above "
        "half the direct difference's; the best of the 432 Scheme A variants of docs/estimation.md meets both "
        "bounds by 0.3-5 % at seeds 0-4 and misses them at 4 of seeds 5-11: the trade-off's edge, no retune",
    ("5.1-B smooth", "5.1-B"):
        "noise 26.2 > 14.5 (0.5 x the 80 rad/s base-line's 29.0): the noise alone drives |e| far above max_e = 2 "
        "rad/s^2 and the adapter sits at its 200 rad/s big band in 68 % of the cycles; thresholds raised above "
        "the noise halve the noise only by doubling the low-pass error",
    ("5.1-B little distortion", "5.1-B"):
        "low-pass error 8.2 > 7.7 (2 x the base-line's 3.8); lag 6 ms, within its bound",
    ("5.2-A much less distortion", "5.2-A"):
        "low-pass error 19.5 > 10.4 (0.5 x the base-line's 20.9), lag 34 ms > 20.5 ms: the 16-tooth "
        "quantisation noise below 5 Hz is itself 17.0 (the direct difference's low-pass error); none of the 432 "
        "Scheme A variants of docs/estimation.md gets below 18.7",
    ("5.2-B little distortion", "5.2-B"):
        "low-pass error 110.8 > 34.1 (2 x the direct difference's 17.0): the printed max_e/max_fuz sit inside "
        "the quantisation noise and the adapter switches bands on it (pulse-B meets the claim)",
    ("5.3-A much less distortion", "5.3-A"):
        "low-pass error 16.0 > 8.8 (0.5 x the base-line's 17.6), lag 50 ms > 34 ms: the 69-tooth quantisation "
        "noise below 5 Hz is itself 8.4 (the direct difference's low-pass error); no smooth one of the 432 "
        "Scheme A variants of docs/estimation.md gets below 11.9",
    ("5.3-B little distortion", "5.3-B"):
        "low-pass error 48.3 > 17.2 (2 x the 80 rad/s base-line's 8.6): the printed max_e/max_fuz sit inside "
        "the quantisation noise, the adapter switches bands on it and biases the estimate (5.3-B-retuned meets "
        "the claim)",
}


#: (claim, preset) -> why the claim is missed under the fair scoring (the default verdict), with the numbers
#: measured (seed 0, split at 5 Hz; docs/estimation.md, "Results")
MISSED_FAIR = {
    ("5.1-A much less distortion", "5.1-A"):
        "low-pass excess 10.5 > 8.2 (0.5 x the 5 rad/s base-line's 16.5), lag 29 ms > 28.5 ms: the noisy speed "
        "puts only 3.1 into the direct difference's low-pass error, so the fair scoring changes little; missed at "
        "each of seeds 0-11",
    ("5.1-B smooth", "5.1-B"):
        "noise excess 17.6 > 10.8 (0.5 x the 80 rad/s base-line's 21.5): the noise drives the adapter to its "
        "200 rad/s big band as under the earlier scoring; missed at each of seeds 0-11",
    ("5.2-A much less distortion", "5.2-A"):
        "low-pass excess 9.5 > 6.0 (0.5 x the 5 rad/s base-line's 12.1), lag 34 ms > 20.5 ms: taking the sensor's "
        "17.0 out halves the scheme's excess and the base-line's alike (the narrow base-line's is understated, "
        "docs/estimation.md), and the lag bound alone misses",
    ("5.2-B little distortion", "5.2-B"):
        "low-pass excess 109.5 > 16.2 (the direct difference's 0.0 + the truth's 16.2 when 2 cycles late): the "
        "printed max_e/max_fuz sit inside the quantisation noise and the adapter switches bands on it",
    ("5.2-B little distortion", "pulse-B"):
        "low-pass excess 16.7 > 16.2 (the direct difference's 0.0 + the truth's 16.2 when 2 cycles late), lag "
        "34 ms <= 42 ms: the retune rests in its 10 rad/s small band (97 % of the scored cycles), a fixed filter "
        "34 ms late, and its excess is about what that lag alone costs (the truth 32 ms late is 16.2 off, 34 ms "
        "late about 17); the earlier scoring's 2 x 17.0 of sensor noise gave it the room",
    ("5.3-A much less distortion", "5.3-A"):
        "low-pass excess 13.7 > 7.7 (0.5 x the 5 rad/s base-line's 15.5), lag 50 ms > 34 ms: both bounds missed "
        "with the 69-tooth noise taken out",
    ("5.3-B little distortion", "5.3-B"):
        "low-pass excess 47.6 > 13.8 (the 80 rad/s base-line's 2.0 + the truth's 11.8 when 2 cycles late): the "
        "printed max_e/max_fuz sit inside the quantisation noise and the adapter biases the estimate",
}


def _claim_cases(missed):
    for claim in CLAIMS:
        retuned = RETUNED.get((claim.example, claim.scheme))
        for preset in (None,) + ((retuned,) if retuned else ()):
            name = preset or f"{claim.example}-{claim.scheme}"
            why = missed.get((claim.name, name))
            yield pytest.param(claim, preset, id=f"{claim.name.replace(' ', '-')}-{name}",
                               marks=pytest.mark.xfail(strict=True, reason=why) if why else ())


@pytest.mark.parametrize("claim, preset", list(_claim_cases(MISSED_FAIR)))
def test_thesis_claim_fair(examples, claim, preset):
    """One claim of §5.3 about one example, with the printed preset or the retuned one, under the fair scoring: the
    default verdict (docs/estimation.md, "The fair scores")."""
    r = evaluate_example(claim.example, claim.scheme, data=examples[claim.example], preset=preset)
    verdict = next(v for v in r["claims"] if v["claim"] == claim.prop)
    assert verdict["scoring"] == FAIR
    assert verdict["met"], verdict["measured"]


@pytest.mark.parametrize("claim, preset", list(_claim_cases(MISSED)))
def test_thesis_claim(examples, claim, preset):
    """One claim of §5.3 about one example, with the printed preset or the retuned one, under the earlier scoring
    (docs/estimation.md)."""
    r = evaluate_example(claim.example, claim.scheme, data=examples[claim.example], preset=preset)
    verdict = next(v for v in r["claims_earlier"] if v["claim"] == claim.prop)
    assert verdict["met"], verdict["measured"]


def test_the_retuned_5_3_b_rests_in_its_small_band_and_the_printed_one_switches_on_the_noise(ex53):
    """Why 5.3-B-retuned: above the 69-tooth noise the adapter stays at its small band; the printed thresholds
    switch it on the noise alone (before the shift)."""
    def bands(name):
        est = make_estimator(name, DT)
        out = []
        for w in ex53.speed:
            est.update(w)
            out.append(est.record.c)
        return np.array(out)[ex53.scored]
    retuned = bands("5.3-B-retuned")
    assert np.all(retuned == PRESETS["5.3-B-retuned"].band_small)
    printed = bands("5.3-B")
    before_shift = ex53.t[ex53.scored] < 2.0       # testcell.toml: the open-loop shift of Example 5.3 at 2.0 s
    assert np.mean(printed[before_shift] > PRESETS["5.3-B"].band_medium) > 0.5      # 0.74 measured
