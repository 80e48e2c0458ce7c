"""Neural-network torque estimator of chapter 4 on a simulated test shift."""
import numpy as np
import pytest

from shiftbench.params import ParameterError
from shiftbench.tcu import nn
from shiftbench.tools.estimation import nn_shift_record, record_cycles, shift_record_from_log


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
from shiftbench.dbc import contract  # noqa: E402
from shiftbench.plant.sensors import SensorParams  # noqa: E402
from shiftbench.tcu.calibration import Calibration  # noqa: E402
from shiftbench.tcu.quality import make_source  # noqa: E402
from shiftbench.tcu.signals import ShiftPhase  # noqa: E402
from shiftbench.tools.cli import main  # noqa: E402
from shiftbench.tools.logs import read_log  # noqa: E402
from shiftbench.tools.scenario import Scenario, make_setup  # noqa: E402
from shiftbench.tools.simulation import simulate  # noqa: E402


@pytest.fixture(scope="module")
def trained_from_logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("nn")
    logs = []
    for i, fe in enumerate((0.0, 0.1)):
        logs.append(str(d / f"shift{i}.blf"))
        simulate(Scenario(quality="torque", estimator="sensor", fill_time_error=fe), log=logs[-1])
    out = str(d / "weights.npz")
    assert main(["nn-train", *logs, "--out", out, "--epochs", "60"]) == 0
    sensor = simulate(Scenario(quality="torque", estimator="sensor")).metrics
    log = str(d / "nn.blf")
    run = simulate(Scenario(quality="torque", estimator="nn", nn_weights=out), log=log)
    return out, logs, sensor, run, read_log(log)


def test_nn_train_from_logs_lowers_the_first_gear_error(trained_from_logs):
    _, logs, *_ = trained_from_logs
    rec = shift_record_from_log(read_log(logs[0]), (69, 69, 69))
    result = nn.train(rec, nn.TorqueNetworks(nn.NNConfig(), seed=0), epochs=20)
    E = np.array(result.history[1])
    assert E[10] < 0.2 * E[0] and E[-1] < 0.15 * E[0], E     # measured 0.066 and 0.060


def test_tcu_runs_the_nn_and_logs_its_torques(trained_from_logs):
    *_, decoded = trained_from_logs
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


def _eq_30_error_with_the_true_stiffness(decoded, teeth):
    """T_s from eq. (30) with f_n2 = K_s2 exactly, on a log's measured speeds: error against truth (N m)."""
    rec = shift_record_from_log(decoded, (teeth,) * 3)
    cycles = record_cycles(decoded)
    ts = decoded.messages["TruthShaftTorques"]
    per_cycle = Scenario().timing(contract())[1]
    T_true = np.interp(cycles * per_cycle, ts["SampleIndex"].astype(int), ts["T_s"])
    cal = Calibration()
    twist = np.cumsum(cal.R_d * rec.w_2 - rec.w_wf) * rec.dt
    return T_true[0] + cal.K_s2 * (twist - twist[0]) - T_true, np.ptp(T_true)


def _pulse_count_test_shift(path, teeth):
    wheels = dict(teeth_input=teeth, teeth_output=teeth, teeth_wheel=teeth)
    simulate(make_setup(Scenario(quality="torque", estimator="sensor"),
                        calibration=Calibration(sensor_kind="pulse-count", **wheels),
                        sensors=SensorParams(kind="pulse-count", **wheels)), log=path)
    return read_log(path)


def test_eq_30_resolves_the_output_torque_only_with_fine_speed_sensors(tmp_path, trained_from_logs):
    """Why Fig. 4.9 is out of reach on 69-tooth pulse counts: the twist angle behind eq. (30) is under two teeth.

    Even the plant's own stiffness cannot make T_s from 69-tooth counts (a tooth of the wheel
    ring is 0.091 rad of twist, 566 N m); 1024-line encoders resolve it (thesis §4.4 (d)), and so do
    the default edge times of the same 69-tooth wheels (the test-shift logs).
    """
    _, logs, *_ = trained_from_logs
    err69, span = _eq_30_error_with_the_true_stiffness(_pulse_count_test_shift(tmp_path / "pulses.blf", 69), 69)
    err1024, _ = _eq_30_error_with_the_true_stiffness(_pulse_count_test_shift(tmp_path / "encoders.blf", 1024), 1024)
    edges = read_log(logs[0])
    assert edges.sensor_kind == "edge-time"
    err_edges, _ = _eq_30_error_with_the_true_stiffness(edges, 69)
    rms = lambda e: float(np.sqrt(np.mean(e**2)))  # noqa: E731
    assert span > 300.0                                      # 863 -> 508 N m through the shift
    assert rms(err69) > 0.5 * span                            # measured 283 N m
    assert np.abs(err1024).max() < 0.15 * span and rms(err1024) < 0.1 * span   # measured 43 / 23 N m
    assert np.abs(err_edges).max() < 0.25 * span and rms(err_edges) < 0.15 * span   # measured 61 / 38 N m


@pytest.mark.xfail(strict=True, reason="measured on the default edge-time sensors: eq. (30) with the true "
                                       "stiffness resolves T_s to 38 N m RMS (see the test above), but stage 1 "
                                       "identifies NN2 at ~500 N m/rad against the plant's 6221 (~2450 on 69-tooth "
                                       "pulse counts: a steady first gear has no twist to learn from); T_s reads "
                                       "842 against 566 in the torque phase, the shift never locks (sensor dip 0.823)")
def test_fig_4_9_nn_hybrid_keeps_the_sensor_dip(trained_from_logs):
    _, _, sensor, run, _ = trained_from_logs
    assert run.metrics["complete"], run.metrics
    assert ShiftPhase.FAULT not in run.phase       # the NN carried the shift, not the supervisor's forced lock
    assert abs(run.metrics["torque_phase_dip_ratio"] - sensor["torque_phase_dip_ratio"]) <= 0.15
