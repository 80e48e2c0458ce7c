"""``shiftbench estimate``: Examples 5.1-5.3 run over CAN, scored from their log alone."""
import json

import numpy as np
import pytest

from shiftbench.dbc import contract, unwrap
from shiftbench.tcu.acceleration import make_estimator
from shiftbench.tcu.speed import PulseSpeed
from shiftbench.tools.cli import main
from shiftbench.tools.logs import read_log

DT, TRUTH_DT = contract().loop_time, contract().truth_sample_time
TEETH_5_2 = 16          # Example 5.2's output-shaft wheel


def _rescore(path, example, scheme):
    """Max/RMS errors recomputed here from the log: the measured output speed (Example 5.2: PulseSpeed on the
    counter; 5.1: the noisy speed itself) against the truth w_2 at the cycle ends."""
    d = read_log(path)
    if example == "5.2":
        frame = d.messages["PlantPulses"]
        ps = PulseSpeed(TEETH_5_2, DT)
        speeds = [ps.update(int(n), int(k)) for n, k in zip(frame["PulsesOutputShaft"], frame["PlantCycle"])][1:]
    else:
        frame = d.messages["PlantSpeeds"]
        speeds = frame["SpeedOutputShaft"][1:]
    cycles = unwrap(frame["PlantCycle"].astype(np.int64))
    k = cycles[1:]
    n = np.rint(d.truth["t"] / TRUTH_DT).astype(np.int64)
    w_2 = dict(zip(n.tolist(), d.truth["w_2"]))
    per = round(DT / TRUTH_DT)
    A_true = np.array([(w_2[c * per] - w_2[(c - 1) * per]) / DT for c in k])
    mask = k * DT >= 1.0
    out = {}
    for role, name in (("baseline", f"{example}-baseline-{scheme.lower()}"), ("direct", "direct"),
                       ("scheme", f"{example}-{scheme}")):
        est = make_estimator(name, DT)
        err = (np.array([est.update(w) for w in speeds]) - A_true)[mask]
        out[role] = (np.max(np.abs(err)), np.sqrt(np.mean(err**2)))
    return d, out


def test_example_5_2_runs_over_can_and_scores_from_its_log(tmp_path, capsys):
    log = tmp_path / "ex52.blf"
    assert main(["estimate", "--example", "5.2", "--scheme", "A", "--log", str(log), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert log.exists() and result["log"] == str(log)
    decoded, expected = _rescore(log, "5.2", "A")
    assert decoded.missed_cycles == 0 and not decoded.rejected
    # the commander answered every cycle over the contract
    assert len(decoded.messages["TcuPressureCmd"]["CycleEcho"]) == len(decoded.messages["PlantPulses"]["PlantCycle"]) - 1
    for role, (mx, rms) in expected.items():
        assert result[role]["max"] == pytest.approx(mx, rel=1e-12), role
        assert result[role]["rms"] == pytest.approx(rms, rel=1e-12), role
    # 16 teeth at 16 ms: the direct difference is quantised to 2 pi / (16 dt^2) ~ 1500 rad/s^2 steps
    assert result["scheme"]["rms"] < result["direct"]["rms"] / 3


def test_bad_example_is_one_line_exit_2(capsys):
    assert main(["estimate", "--example", "5.9"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "5.9" in err[0] and "Traceback" not in err[0]


def test_example_5_1_runs_the_noisy_speed_sensor_over_can(tmp_path, capsys):
    """Example 5.1 over CAN: the plant publishes w_2 + white noise of variance 0.22 (rad/s)^2; scored from the log."""
    log = tmp_path / "ex51.blf"
    assert main(["estimate", "--example", "5.1", "--scheme", "B", "--log", str(log), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    decoded, expected = _rescore(log, "5.1", "B")
    assert decoded.sensor_kind == result["sensors"] == "noisy-speed"
    assert decoded.missed_cycles == 0 and not decoded.rejected
    for role, (mx, rms) in expected.items():
        assert result[role]["max"] == pytest.approx(mx, rel=1e-12), role
        assert result[role]["rms"] == pytest.approx(rms, rel=1e-12), role
    # the noise on the bus: its variance is Example 5.1's within 4 standard errors of a variance estimate
    speeds = decoded.messages["PlantSpeeds"]
    k = unwrap(speeds["PlantCycle"].astype(np.int64))
    n = np.rint(decoded.truth["t"] / TRUTH_DT).astype(np.int64)
    w_2 = dict(zip(n.tolist(), decoded.truth["w_2"]))
    noise = speeds["SpeedOutputShaft"] - np.array([w_2[c * round(DT / TRUTH_DT)] for c in k])
    assert abs(np.var(noise) - 0.22) < 4 * 0.22 * np.sqrt(2 / len(noise)) and abs(np.mean(noise)) < 0.1
    assert "noise_rms" in result["scheme"]
