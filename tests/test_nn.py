"""Neural-network torque estimator of chapter 4 on a simulated test shift."""
import numpy as np
import pytest

from shiftbench.params import ParameterError
from shiftbench.tcu import nn
from shiftbench.tools.estimation import nn_shift_record, shift_record_from_log


@pytest.fixture(scope="module")
def shift():
    return nn_shift_record()


@pytest.fixture(scope="module")
def trained(shift):
    rec, _ = shift
    nets = nn.TorqueNetworks(nn.NNConfig(), seed=1)
    return nets, nn.train(rec, nets, epochs=150)


def test_gradient_matches_central_differences(shift):
    rec, _ = shift
    nets = nn.TorqueNetworks(nn.NNConfig(), seed=3)
    offsets = nn.initial_torques(nets.config, rec.T_e[0], (rec.w_1[1] - rec.w_1[0]) / rec.dt)
    for stage, window in ((1, (0, 120)), (2, (150, 260)), (3, (260, 380))):
        E, grads = nn._error_and_grad(rec, nets, offsets, stage, window, stage == 1)
        for key in grads:
            if key in ("T_i0", "T_s0"):
                continue
            W = nets.weights[key]
            idx = tuple(i // 2 for i in W.shape)
            h = 1e-5 * max(1.0, abs(W[idx]))
            W[idx] += h
            Ep = nn._error_and_grad(rec, nets, offsets, stage, window, False)[0]
            W[idx] -= 2 * h
            Em = nn._error_and_grad(rec, nets, offsets, stage, window, False)[0]
            W[idx] += h
            num = (Ep - Em) / (2 * h)
            # measured: within 4.2e-6 (relative) of the central differences, every stage and weight
            assert grads[key][idx] == pytest.approx(num, rel=2e-5, abs=1e-9 * max(1.0, E)), (stage, key)


def test_initial_torques_match_the_quasi_steady_plant(shift):
    rec, rows = shift
    T_i0, T_s0 = nn.initial_torques(nn.NNConfig(), rec.T_e[0], (rec.w_1[1] - rec.w_1[0]) / rec.dt)
    assert T_i0 == pytest.approx(rows["T_i"][0], rel=5e-7)     # measured 1.1e-7
    assert T_s0 == pytest.approx(rows["T_s"][0], rel=5e-7)     # measured 1.4e-7


# E after 10 epochs and after all 150, as fractions of the untrained E, per stage: measured
# 0.053 / 0.042 (stage 1), 0.016 / 0.010 (stage 2), 0.78 / 0.72 (stage 3).  (That E never rises is
# the bold driver's rule, which undoes a worse step: not something to test on its output.)
TRAINING_FRACTIONS = {1: (0.15, 0.1), 2: (0.05, 0.03), 3: (0.85, 0.8)}


def test_training_error_falls_in_every_stage(trained):
    _, result = trained
    for stage, (early, final) in TRAINING_FRACTIONS.items():
        E = np.array(result.history[stage])
        assert E[10] < early * E[0], (stage, E[:11])     # progress in the first epochs
        assert E[-1] < final * E[0], (stage, E[0], E[-1])


def _torque_rms(shift, nets, result, stage, window, torque):
    """RMS error of one torque of ``stage``'s equations against the record's truth over ``window``."""
    rec, rows = shift
    T = nn._predict(rec, nets, result.offsets, stage)[2][torque]
    a, b = window
    return float(np.sqrt(np.mean((T[a:b] - rows[torque][a:b]) ** 2)))


# Figs. 4.6-4.8: the torque each stage's training is shown to estimate, one case each.
@pytest.mark.parametrize("stage, torque", [
    pytest.param(1, "T_i", id="fig-4.6-T_i"),      # measured 9.27 -> 7.38 N m (0.80)
    pytest.param(1, "T_s", id="fig-4.6-T_s", marks=pytest.mark.xfail(raises=AssertionError, reason=(
        "measured: the T_s RMS error goes 70.4 -> 69.9 N m (a 172 N m swing): stage 1 moves NN2 from 2333 to "
        "2364 N m/rad against the plant's K_s2 = 6221 while its E falls 24x"))),
    pytest.param(2, "T_c2", id="fig-4.7-T_c2", marks=pytest.mark.xfail(raises=AssertionError, reason=(
        "measured: training raises the T_c2 RMS error from 16.3 to 61.4 N m (a 180 N m swing): NN5 falls from "
        "1.19 to 0.57 N m/kPa against the plant's 1.04 while E falls 96x, fitting w_1 with stage 1's T_s "
        "(NN2 at 0.38 K_s2)"))),
    pytest.param(3, "T_c1", id="fig-4.8-T_c1"),    # measured 60.4 -> 50.0 N m (0.83)
])
def test_training_lowers_the_torque_estimation_error(shift, trained, stage, torque):
    nets, result = trained
    rec, _ = shift
    untrained = nn.TorqueNetworks(nn.NNConfig(), seed=1)           # the trained fixture's start
    start = nn.train(rec, untrained.copy(), epochs=0)              # its initial torques T_i(0), T_s(0)
    window = result.windows[stage]
    before = _torque_rms(shift, untrained, start, stage, window, torque)
    after = _torque_rms(shift, nets, result, stage, window, torque)
    assert after < 0.9 * before, (before, after)


def test_checks_find_the_stages_in_order(shift, trained):
    rec, rows = shift
    _, result = trained
    w = result.windows
    assert w[1][1] <= w[2][0] < w[2][1] == w[3][0] < w[3][1]
    # Check 2 = the off-going clutch has started to slip; the speed phase ends at on-coming lock
    k_slip, k_lock = w[3]
    assert rows["lock_1"][k_slip - 5] == 1 and rows["lock_1"][k_slip + 1] == 0
    assert abs(int(np.argmax(rows["lock_2"] > 0)) - k_lock) <= 3


def test_retrain_keeps_the_better_weights(shift, trained):
    rec, _ = shift
    nets, _ = trained
    best, res2 = nn.retrain(rec, nets, epochs=20)
    after = nn.stage_errors(rec, best, res2)
    old_on_new = nn.stage_errors(rec, nets, res2)
    whole = nets.copy()
    nn.train(rec, whole, epochs=20)                 # what retrain trained: the new set, every stage
    new_on_new = nn.stage_errors(rec, whole, res2)
    # the choice matters here: the new set is worse than the old on stage 2 (measured 1.866 vs 1.857)
    assert new_on_new[2] > old_on_new[2]
    for stage in (1, 2, 3):
        assert after[stage] <= old_on_new[stage] * (1 + 1e-12)
    # and what is kept improves stages 2 and 3 (measured 0.959 and 0.972 of the old weights' E)
    assert after[2] < 0.98 * old_on_new[2] and after[3] < 0.99 * old_on_new[3], (after, old_on_new)


def test_weights_round_trip_and_online_estimator(tmp_path, shift, trained):
    rec, rows = shift
    nets, _ = trained
    path = tmp_path / "nn.npz"
    nn.save_weights(path, nets)
    loaded = nn.load_weights(path)
    for k, v in nets.weights.items():
        assert np.array_equal(loaded.weights[k], v)
    est = nn.NNTorqueEstimator(loaded, rec.dt)
    T_s = [est.update(rec.w_e[k], rec.w_1[k], rec.w_2[k], rec.w_wf[k], rec.P_c1[k], rec.P_c2[k], rec.T_e[k])["T_s"]
           for k in range(len(rec.w_1))]
    # the first-gear estimate is within 15 % of the first-gear torque level (measured 12.9 %)
    err = np.abs(np.array(T_s[1:100]) - rows["T_s"][1:100])
    assert err.max() < 0.15 * rows["T_s"][1:100].mean()


def test_bad_weights_file_is_one_clear_error(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(ParameterError, match="not an NN weights file"):
        nn.load_weights(bad)
    with pytest.raises(ParameterError, match="no such NN weights file"):
        nn.load_weights(tmp_path / "missing.npz")
    nets = nn.TorqueNetworks(nn.NNConfig(hidden=4))
    nets.weights["NN3_W"] = np.zeros(2)
    nn.save_weights(tmp_path / "short.npz", nets)
    with pytest.raises(ParameterError, match="NN3"):
        nn.load_weights(tmp_path / "short.npz")


# --- the NN in the TCU, trained from test-shift logs over CAN ------------------------------------
import dataclasses  # noqa: E402
import math  # noqa: E402

from conftest import claim_cases  # noqa: E402
from shiftbench.dbc import contract  # noqa: E402
from shiftbench.plant.sensors import SensorParams  # noqa: E402
from shiftbench.tcu.calibration import Calibration  # noqa: E402
from shiftbench.tcu.quality import make_source  # noqa: E402
from shiftbench.tools.logs import read_log  # noqa: E402
from shiftbench.tools.reproduce import claim, eq_30_error, nn_stiffness  # noqa: E402
from shiftbench.tools.scenario import Scenario, load_setup, make_setup  # noqa: E402
from shiftbench.tools.simulation import simulate  # noqa: E402

KIND = "edge-time"      # the default sensors, on which the chapter-4 claims are made


def test_nn_train_from_logs_lowers_the_first_gear_error(claims_matrix):
    rec = shift_record_from_log(read_log(claims_matrix.test_shift(KIND)), (69, 69, 69))
    assert rec.w_e is None                          # the bus has no engine speed: T_i follows T_e
    result = nn.train(rec, nn.TorqueNetworks(nn.NNConfig(), seed=0), epochs=20)
    E = np.array(result.history[1])
    assert E[10] < 0.5 * E[0] and E[-1] < 0.4 * E[0], E     # measured 0.38 and 0.32


def test_tcu_runs_the_nn_and_logs_its_torques(tmp_path, claims_matrix):
    log = tmp_path / "nn.blf"
    simulate(load_setup(quality="torque", estimator="nn", nn_weights=claims_matrix.nn_weights(KIND), duration=1.2),
             log=log)
    decoded = read_log(log)
    est = decoded.messages["TcuTorqueEstimate"]
    quality = decoded.messages["TcuControl"]["QualityTorque"]
    # the T_s estimate is the quality indicator, sent twice at the same 0.1 N m scale (measured: 0 apart)
    assert len(est["T_s_est"]) == len(quality) > 0
    assert np.array_equal(est["T_s_est"], quality)


def test_nn_needs_weights():
    with pytest.raises(ParameterError, match="needs trained weights"):
        make_source("nn", "torque", contract().loop_time)
    with pytest.raises(ParameterError, match="no such NN weights file"):
        make_source("nn", "torque", contract().loop_time, nn_weights="/nonexistent.npz")


def _pulse_count_test_shift(path, teeth):
    wheels = dict(teeth_input=teeth, teeth_output=teeth, teeth_wheel=teeth)
    cal = Calibration.for_kind("pulse-count").replace(**wheels)
    simulate(make_setup(Scenario(quality="torque", estimator="sensor"), calibration=cal,
                        sensors=SensorParams(kind="pulse-count", **wheels)), log=path)
    return read_log(path), cal


def _rms(e):
    return float(np.sqrt(np.mean(e**2)))


def test_eq_30_resolves_the_output_torque_only_with_fine_speed_sensors(tmp_path, claims_matrix):
    """Why Fig. 4.9 is out of reach on 69-tooth pulse counts: the twist angle behind eq. (30) is under two teeth.

    Even the plant's own stiffness cannot make T_s from 69-tooth counts (a tooth of the wheel
    ring is 0.091 rad of twist, 566 N m); 1024-line encoders resolve it (thesis §4.4 (d)), and so do
    the default edge times of the same 69-tooth wheels; the noisy speeds' integrated noise is a
    random walk of the twist (the test shifts of shiftbench reproduce's table).
    """
    err69, T_s = eq_30_error(*_pulse_count_test_shift(tmp_path / "pulses.blf", 69))
    err1024, _ = eq_30_error(*_pulse_count_test_shift(tmp_path / "encoders.blf", 1024))
    span = np.ptp(T_s)
    errors = {kind: eq_30_error(read_log(claims_matrix.test_shift(kind)), Calibration.for_kind(kind))[0]
              for kind in ("edge-time", "noisy-speed")}
    assert span > 300.0                                      # 863 -> 508 N m through the shift
    assert _rms(err69) > 0.5 * span                          # measured 283 N m (266 on the tip-in test shift)
    assert np.abs(err1024).max() < 0.15 * span and _rms(err1024) < 0.1 * span   # measured 43 / 23 N m
    edges = errors["edge-time"]
    assert np.abs(edges).max() < 0.25 * span and _rms(edges) < 0.15 * span   # measured 66 / 44 N m
    assert 0.15 * span < _rms(errors["noisy-speed"]) < 0.6 * span            # measured 172 N m


def _stage_1_error(rec, K):
    """E of stage 1 (eq. 35) with NN2 = K (N m/rad) and NN4 = C_t everywhere, the best T_s(0)."""
    cfg = nn.NNConfig()
    nets = nn.TorqueNetworks(cfg)
    for name, value, scale in (("NN2", K, cfg.scale_K2), ("NN4", 186.63, cfg.scale_C2)):
        nets.weights[f"{name}_V"] = np.zeros_like(nets.weights[f"{name}_V"])
        nets.weights[f"{name}_W"] = np.zeros(cfg.hidden + 1)
        nets.weights[f"{name}_W"][-1] = math.log(value / scale / (1 - value / scale))
    k = int(round(rec.t_shift / rec.dt))
    start = nn.initial_torques(cfg, rec.T_e[0], nn.start_acceleration(rec.w_1[:cfg.start_cycles], rec.dt))
    base = nn._predict(rec, nets, start, 1)
    step = nn._predict(rec, nets, (start[0], start[1] + 1.0), 1)
    r, g = (base[0] - base[1])[:k, 0], (step[0] - base[0])[:k, 0]
    return float(np.sum((r - np.dot(g, r) / np.dot(g, g) * g) ** 2))


def test_a_first_gear_tip_in_identifies_the_stiffness_with_the_input_torque_from_t_e(claims_matrix):
    """Why NN2 came out at ~500 N m/rad, and what identifies it (tools/estimation.NN_TEST_SHIFT).

    A steady first gear does not twist the shafts: nothing to identify.  The tip-in's transient does, if
    T_i follows the reported engine torque: E of stage 1 is then lowest near the plant's stiffness
    (measured at 4500 of 6221 N m/rad on edge-time speeds at 16 ms); with omega_1 standing in for the
    missing engine speed, eq. (29) freezes T_i and E is lowest at the softest NN2.
    """
    rec = shift_record_from_log(read_log(claims_matrix.test_shift(KIND)), (69, 69, 69))
    frozen = dataclasses.replace(rec, w_e=rec.w_1)
    Ks = (500, 1000, 2000, 4000, 6221, 8000, 12000)
    from_T_e = [_stage_1_error(rec, K) for K in Ks]
    from_w_1 = [_stage_1_error(frozen, K) for K in Ks]
    assert Ks[int(np.argmin(from_T_e))] == 4000 and from_T_e[4] < 0.5 * from_T_e[0]    # measured 0.41
    assert Ks[int(np.argmin(from_w_1))] <= 1000 and from_w_1[4] > 5 * from_w_1[0]       # measured 12.8
    # and the training (nn-train's) finds it: NN2 over the first gear, steady against tip-in test shifts
    steady = shift_record_from_log(read_log(claims_matrix.test_shift(KIND, tip_in=False)), (69, 69, 69))
    K_steady = nn_stiffness(claims_matrix.networks(KIND, tip_in=False), steady)
    K_tip_in = nn_stiffness(claims_matrix.networks(KIND), rec)
    assert K_steady < 0.2 * 6221 and 0.7 * 6221 < K_tip_in < 1.1 * 6221, (K_steady, K_tip_in)   # measured 318, 5168


#: Fig. 4.9 measured (shiftbench reproduce) and why it misses
MISSED_4_9 = {("4.9/edge-time", "trained on the tip-in test shifts"): (
    "measured: the supervisor forces the lock at the 2.5 s shift timeout (shift 2.548 s, dip 0.705 against the "
    "torque sensor's 0.823).  Stage 1 identifies NN2 at 5168 N m/rad on the tip-in test shifts (318 from steady "
    "first gears; the plant's 6221), but eq. (30) integrates the network's stiffness, which varies with the twist "
    "rate outside the first gear's range: T_s_hat ends the speed phase 180 N m above the truth and the multiple-"
    "surface speed phase never lets the on-coming lock (with NN2 = K_s2 exactly the shift locks by itself, dip "
    "0.739).  Thesis §4.4 (c): a 16 ms loop under-samples the 65 Hz output-shaft mode the recurrence integrates")}


@pytest.mark.parametrize("key, label", list(claim_cases(("4.9/edge-time",), MISSED_4_9)))
def test_fig_4_9_the_nn_hybrid_keeps_the_sensor_shift(claims_matrix, key, label):
    outcome = claim(key).evaluate(claims_matrix, label)
    assert outcome.met, outcome.measured
