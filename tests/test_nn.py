"""Neural-network torque estimator of chapter 4 on a simulated test shift."""
import numpy as np
import pytest

from shiftbench.params import ParameterError
from shiftbench.tcu import nn
from shiftbench.tools.thesis.estimation import nn_shift_record, record_cycles, shift_record_from_log


@pytest.fixture(scope="module")
def shift():
    """The bus-free test shift: exact interval means every 4 ms, the NN test shift's first-gear tip-in."""
    return nn_shift_record()


@pytest.fixture(scope="module")
def trained(shift):
    rec, _ = shift
    nets = nn.TorqueNetworks(nn.NNConfig(), seed=1)
    return nets, nn.train(rec, nets)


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


# E after 10 epochs and after all of them (nn.EPOCHS), as fractions of the untrained E, per stage: measured
# 0.034 / 0.0006 (stage 1), 0.0041 / 0.0016 (stage 2), 0.31 / 0.30 (stage 3).  (That E never rises is
# the bold driver's rule, which undoes a worse step: not something to test on its output.)
TRAINING_FRACTIONS = {1: (0.1, 0.005), 2: (0.02, 0.01), 3: (0.5, 0.4)}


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


# Figs. 4.6-4.8: the torque each stage's training is shown to estimate, one case each, and how much of its
# untrained RMS error is left (measured: T_i 18.5 -> 1.3 N m, T_s 139.6 -> 11.8 N m of a 344 N m swing, T_c2
# 16.0 -> 4.8 N m with NN5 at 1.01 N m/kPa against the plant's 1.03, T_c1 58.3 -> 34.0 N m).  T_c1 stays
# coarse: in this open-loop shift the off-going clutch drags backwards in the speed phase (T_c1 < 0), which
# eq. (33) with its positive coefficient cannot carry.
@pytest.mark.parametrize("stage, torque, left", [
    pytest.param(1, "T_i", 0.15, id="fig-4.6-T_i"),     # measured 0.071
    pytest.param(1, "T_s", 0.15, id="fig-4.6-T_s"),     # measured 0.085
    pytest.param(2, "T_c2", 0.5, id="fig-4.7-T_c2"),    # measured 0.30
    pytest.param(3, "T_c1", 0.9, id="fig-4.8-T_c1"),    # measured 0.58
])
def test_training_lowers_the_torque_estimation_error(shift, trained, stage, torque, left):
    nets, result = trained
    rec, _ = shift
    untrained = nn.TorqueNetworks(nn.NNConfig(), seed=1)           # the trained fixture's start
    start = nn.train(rec, untrained.copy(), epochs=0)              # its initial torques T_i(0), T_s(0)
    window = result.windows[stage]
    before = _torque_rms(shift, untrained, start, stage, window, torque)
    after = _torque_rms(shift, nets, result, stage, window, torque)
    assert after < left * before, (before, after)


def test_checks_find_the_stages_in_order(shift, trained):
    rec, rows = shift
    _, result = trained
    w = result.windows
    assert w[1][1] <= w[2][0] < w[2][1] == w[3][0] < w[3][1]
    # Check 2 = the off-going clutch has started to slip; the speed phase ends at on-coming lock
    k_slip, k_lock = w[3]
    assert rows["lock_1"][k_slip - 5] == 1 and rows["lock_1"][k_slip + 1] == 0
    assert abs(int(np.argmax(rows["lock_2"] > 0)) - k_lock) <= 3


def test_retrain_keeps_the_better_weights(shift):
    """After a regular shift (here one at 9 m/s), each stage keeps the old or the new networks, whichever set is
    no worse on any stage (§4.2.3)."""
    rec, _ = shift
    nets = nn.TorqueNetworks(nn.NNConfig(), seed=1)
    nn.train(rec, nets, epochs=150)
    regular, _ = nn_shift_record(V0=9.0)
    best, res2 = nn.retrain(regular, nets, epochs=20)
    after = nn.stage_errors(regular, best, res2)
    old_on_new = nn.stage_errors(regular, nets, res2)
    whole = nets.copy()
    nn.train(regular, whole, epochs=20)             # what retrain trained: the new set, every stage
    new_on_new = nn.stage_errors(regular, whole, res2)
    # the choice matters here: the new set is worse than the old on stage 2 (measured 1.009 of the old E)
    assert new_on_new[2] > old_on_new[2]
    for stage in (1, 2, 3):
        assert after[stage] <= old_on_new[stage] * (1 + 1e-12)
    # and what is kept improves stage 3 (measured 0.939 of the old weights' E; the new set's stage 1, 0.50,
    # would raise stage 2's)
    assert after[3] < 0.97 * old_on_new[3], (after, old_on_new)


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
    # the first-gear estimate follows the tip-in's 344 N m swing of T_s (measured: 18.4 N m max, 11.9 RMS)
    first = slice(1, trained[1].windows[1][1])
    err = np.array(T_s[first]) - rows["T_s"][first]
    assert np.abs(err).max() < 0.1 * np.ptp(rows["T_s"][first]) and _rms(err) < 0.05 * np.ptp(rows["T_s"][first])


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
import math  # noqa: E402

from conftest import claim_cases  # noqa: E402
from scipy import optimize  # noqa: E402

from shiftbench.dbc import contract  # noqa: E402
from shiftbench.dbc.enums import SENSOR_KINDS  # noqa: E402
from shiftbench.plant.params import PlantParams  # noqa: E402
from shiftbench.plant.sensors import SensorParams  # noqa: E402
from shiftbench.tcu.calibration import Calibration  # noqa: E402
from shiftbench.tcu.quality import make_source  # noqa: E402
from shiftbench.tools.logs.reading import read_log  # noqa: E402
from shiftbench.tools.thesis.reproduce import claim, eq_30_error, nn_stiffness  # noqa: E402
from shiftbench.tools.running.scenario import Scenario, load_setup, make_setup  # noqa: E402
from shiftbench.tools.running.simulation import simulate  # noqa: E402

KIND = "edge-time"      # the default sensors, on which the chapter-4 claims are made


def test_nn_train_from_logs_lowers_the_first_gear_error(claims_matrix):
    decoded = read_log(claims_matrix.test_shift(KIND))
    rec = shift_record_from_log(decoded, (69, 69, 69))
    # the engine speed of eq. (29) is the engine controller's, each cycle's mean (to its 0.001 rad/s)
    truth = decoded.truth
    k = record_cycles(decoded, (69, 69, 69))
    mean = [np.trapezoid(truth["w_e"][4 * (j - 1):4 * j + 1]) / 4 for j in k]   # its 4 ms truth, at 0.02 rad/s
    assert np.abs(rec.w_e - mean).max() < 0.02         # measured 0.0105
    result = nn.train(rec, nn.TorqueNetworks(nn.NNConfig(), seed=0), epochs=20)
    E = np.array(result.history[1])
    assert E[10] < 0.15 * E[0] and E[-1] < 0.1 * E[0], E     # measured 0.070 and 0.063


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
    # the edge-time angles at the cycle instants give the twist itself (measured 1.1 / 0.30 N m of a 446 N m swing)
    edges = errors["edge-time"]
    assert np.abs(edges).max() < 0.01 * span and _rms(edges) < 0.002 * span
    assert 0.15 * span < _rms(errors["noisy-speed"]) < 0.6 * span            # measured 188 N m


def _constant(nets, name, value):
    """Make network ``name`` output ``value`` everywhere."""
    scale = nets.config.out_scale(name)
    nets.weights[f"{name}_V"] = np.zeros_like(nets.weights[f"{name}_V"])
    nets.weights[f"{name}_W"] = np.zeros(nets.config.hidden + 1)
    nets.weights[f"{name}_W"][-1] = math.log(value / scale / (1 - value / scale))


def _joint_stiffness_of_least_E(rec, printed):
    """The factor s on both plant stiffnesses (NN1 = s K_s1, NN2 = s K_s2, NN3 = C_e, NN4 = C_t) at which E of
    stage 1 is least, the best constant torque offset given: with the stage equations as tcu/nn.py evaluates them,
    or as printed on the samples (the torques of sample k from the samples before it, the twist rates of k)."""
    p = PlantParams()
    cfg = nn.NNConfig()
    k = int(round(rec.t_shift / rec.dt))

    def E(scale):
        if printed:
            d1, d2 = rec.w_e - rec.w_1, cfg.R_d * rec.w_2 - rec.w_wf
            before = lambda d: np.concatenate([[0.0], np.cumsum(d)[:-1]]) * rec.dt   # noqa: E731
            F = scale * p.K_s1 * before(d1) + p.C_e * d1 - cfg.R_1 * cfg.R_d * (scale * p.K_s2 * before(d2) + p.C_t * d2)
            r = (np.diff(rec.w_1) - rec.dt / (cfg.I_1 + cfg.I_2 * cfg.R_1**2) * F[:-1])[:k]
        else:
            nets = nn.TorqueNetworks(cfg)
            for name, value in (("NN1", scale * p.K_s1), ("NN2", scale * p.K_s2), ("NN3", p.C_e), ("NN4", p.C_t)):
                _constant(nets, name, value)
            pred, targets, _, _ = nn._predict(rec, nets, (0.0, 0.0), 1)
            r = (targets - pred)[:k, 0]
        return float(np.sum((r - r.mean()) ** 2))
    return optimize.minimize_scalar(E, bounds=(0.5, 1.5), method="bounded", options={"xatol": 1e-4}).x


@pytest.mark.parametrize("dt, printed, measured", [(0.016, True, 0.781), (0.016, False, 0.990),
                                                   (0.004, True, 0.951), (0.004, False, 1.000)])
def test_the_stage_equations_on_interval_means_put_least_E_at_the_plant(dt, printed, measured):
    """The stage-1 bias's cause, on exact interval means of the bus-free tip-in: as printed, eqs. (29)-(35) are a
    model of point samples, and on the interval means a TCU measures E is least at 0.78 of the plant's stiffnesses
    at 16 ms (0.95 at 4 ms); with the torques at the instant between the two intervals (tcu/nn.py) at 0.99
    (1.000)."""
    rec, _ = nn_shift_record(dt=dt, samples=1, duration=0.6)
    assert _joint_stiffness_of_least_E(rec, printed) == pytest.approx(measured, abs=0.005)


#: the kinds whose speeds cannot give NN2 within 5 % of K_s2, measured (tools/thesis/nn_shifts.NN_TEST_SHIFT, the
#: two test shifts, nn-train's training)
MISSED_STIFFNESS = {
    "noisy-speed": "measured: NN2 at 2 N m/rad.  The white noise of 0.22 (rad/s)^2 on w_2 and w_wf gives the first "
                   "gear's twist rate R_d w_2 - w_wf an RMS of 0.43 rad/s against the edge-time speeds' 0.21 (the tip-in's "
                   "own); eq. (30) integrates it to a random walk (188 N m RMS with NN2 = K_s2 exactly, against a 440 N m "
                   "swing of T_s), and E of stage 1 is least with no stiffness at all",
    "pulse-count": "measured: NN2 at 874 N m/rad.  The tip-in twists the output shaft by 0.055 rad, 0.6 of a tooth of the "
                   "69-tooth wheel ring (0.091 rad); its twist rate from counts has an RMS of 2.0 rad/s against the tip-in's "
                   "0.21, and eq. (30) with NN2 = K_s2 exactly misses T_s by 204 N m RMS",
}


@pytest.mark.parametrize("kind", [pytest.param(k, marks=pytest.mark.xfail(strict=True, reason=MISSED_STIFFNESS[k]))
                                  if k in MISSED_STIFFNESS else k for k in SENSOR_KINDS])
def test_stage_1_identifies_the_output_shaft_stiffness_within_5_percent(claims_matrix, kind):
    """NN2 as nn-train trains it on the kind's two test shifts, over the first gear: within 5 % of the plant's K_s2
    (edge-time measured 6211 N m/rad, 0.998; seeds 1-3 of the untrained networks stop at 5486-5596 after the same
    training: stage 1's E is flat along the joint scale of NN1 and NN2, docs/nn.md)."""
    cal = Calibration.for_kind(kind)
    rec = shift_record_from_log(read_log(claims_matrix.test_shift(kind)), cal.teeth)
    assert nn_stiffness(claims_matrix.networks(kind), rec) == pytest.approx(PlantParams().K_s2, rel=0.05)


def test_a_steady_first_gear_identifies_no_stiffness(claims_matrix):
    """Without its tip-in the test shift does not twist the shafts: nothing for stage 1 to identify (measured NN2 at
    554 N m/rad, 0.09 of K_s2)."""
    steady = shift_record_from_log(read_log(claims_matrix.test_shift(KIND, tip_in=False)), (69, 69, 69))
    assert nn_stiffness(claims_matrix.networks(KIND, tip_in=False), steady) < 0.2 * PlantParams().K_s2


#: Fig. 4.9 measured (shiftbench reproduce): the hybrid on the NN's T_s locks by itself, shift 1.344 s, dip 0.823
#: against the torque sensor's 0.823 (seeds 1-4 of the untrained networks: dips 0.792-0.823, each locked by itself)
MISSED_4_9 = {}


@pytest.mark.parametrize("key, label, reading", list(claim_cases(("4.9/edge-time",), MISSED_4_9)))
def test_fig_4_9_the_nn_hybrid_keeps_the_sensor_shift(claims_matrix, key, label, reading):
    """Under the thesis profile it holds (measured: locked by the hybrid itself, shift 1.024 s, dip 0.693 against
    the sensor's 0.833): eq. (25) takes S_2 from the measured speeds, not from the NN's T_s change."""
    outcome = claim(key).evaluate(claims_matrix, label, reading)
    assert outcome.met, outcome.measured
