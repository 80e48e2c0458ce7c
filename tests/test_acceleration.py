"""Acceleration estimators of chapter 5 on plant data (Examples 5.1, 5.2, 5.3)."""
import math

import numpy as np
import pytest

from shiftbench.dbc import contract
from shiftbench.params import ParameterError
from shiftbench.tcu.acceleration import (
    ESTIMATOR_NAMES, PRESETS, AccelerationEstimator, EstimatorParams, make_estimator, memberships,
)
from shiftbench.tools.estimation import (
    error_stats, evaluate_example, example_data, pulse_count_speeds, run_estimator,
)

DT = contract().loop_time    # the TCU loop time the estimators run at


@pytest.fixture(scope="module")
def ex51():
    return example_data("5.1", seed=0)


@pytest.fixture(scope="module")
def ex52():
    return example_data("5.2")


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


def test_example_5_1_scheme_b_less_noise_bounded_distortion(ex51):
    r = evaluate_example("5.1", "B", data=ex51)
    assert r["scheme"]["noise_rms"] < r["baseline"]["noise_rms"]
    assert r["scheme"]["max"] <= 1.5 * r["baseline"]["max"]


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


def test_testcell_examples_sweep_the_thesis_speed_ranges(ex52):
    rpm = ex52.w_2 * 60 / (2 * np.pi)
    assert rpm.min() < 60 and 400 < rpm.max() < 470
    ex53 = example_data("5.3")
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
