"""``shiftbench estimate``: Examples 5.1-5.3 run over CAN, scored from their log alone (docs/estimation.md)."""
import json

import numpy as np
import pytest

from shiftbench.dbc import contract, unwrap
from shiftbench.tcu.acceleration import make_estimator
from shiftbench.tcu.speed import PulseSpeed
from shiftbench.tools.cli import main
from shiftbench.tools.thesis.estimation import band_split, score_estimate
from shiftbench.tools.logs.reading import read_log

DT, TRUTH_DT = contract().loop_time, contract().truth_sample_time
TEETH_5_2 = 16          # Example 5.2's output-shaft wheel


def _rescore(path, example, scheme, preset=None):
    """The scores recomputed here from the log: the measured output speed (Example 5.2: PulseSpeed on the
    counter; 5.1: the noisy speed itself) against the truth w_2 at the cycle ends, from 1 s on; the fair scores
    from them: the noise beyond the truth's high part, the low-pass error beyond the direct difference's."""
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
                       ("scheme", preset or f"{example}-{scheme}")):
        est = make_estimator(name, DT)
        out[role] = score_estimate(np.array([est.update(w) for w in speeds])[mask], A_true[mask], DT)
    truth_noise = np.sqrt(np.mean(band_split(A_true[mask], DT)[1] ** 2))
    for r in out.values():
        r["noise_excess"] = np.sqrt(max(0.0, r["noise"] ** 2 - truth_noise ** 2))
        r["lowpass_excess"] = np.sqrt(max(0.0, r["lowpass_rms"] ** 2 - out["direct"]["lowpass_rms"] ** 2))
    return d, out


def _assert_scores(result, expected):
    for role, scores in expected.items():
        for key, value in scores.items():
            assert result[role][key] == pytest.approx(value, rel=1e-12, abs=1e-12), (role, key)


def test_example_5_2_runs_over_can_and_scores_from_its_log(tmp_path, capsys):
    log = tmp_path / "ex52.blf"
    assert main(["estimate", "--example", "5.2", "--scheme", "A", "--log", str(log), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert log.exists() and result["log"] == str(log) and result["scoring"] == "fair"
    decoded, expected = _rescore(log, "5.2", "A")
    assert decoded.missed_cycles == 0 and not decoded.rejected
    # the commander answered every cycle over the contract
    assert len(decoded.messages["TcuPressureCmd"]["CycleEcho"]) == len(decoded.messages["PlantPulses"]["PlantCycle"]) - 1
    _assert_scores(result, expected)
    # 16 teeth at 16 ms: the direct difference is quantised to 2 pi / (16 dt^2) ~ 1500 rad/s^2 steps
    assert result["scheme"]["rms"] < result["direct"]["rms"] / 3
    # the thesis's two claims about it, judged on these numbers: smooth against the direct difference
    assert [c["claim"] for c in result["claims"]] == ["smooth", "much less distortion"]
    smooth = result["claims"][0]
    assert smooth["met"] and result["scheme"]["noise_excess"] <= 0.5 * result["direct"]["noise_excess"]
    earlier = result["claims_earlier"][0]
    assert earlier["met"] and result["scheme"]["noise"] <= 0.5 * result["direct"]["noise"]
    assert [c["scoring"] for c in result["claims"] + result["claims_earlier"]] == ["fair"] * 2 + ["earlier"] * 2
    assert result["split_hz"] == 5.0 and result["scored_s"][0] >= 1.0


def test_a_retuned_preset_is_scored_against_the_thesis_base_line(tmp_path, capsys):
    """--preset pulse-B: Example 5.2's Scheme B claims with the 16-tooth retune (docs/estimation.md); text output."""
    log = tmp_path / "ex52.blf"
    assert main(["estimate", "--example", "5.2", "--scheme", "B", "--preset", "pulse-B", "--log", str(log)]) == 0
    text = capsys.readouterr().out
    assert "pulse-B" in text and "5.2-baseline-b" in text
    assert "claims judged on the fair scoring" in text
    assert main(["estimate", "--example", "5.2", "--scheme", "B", "--preset", "pulse-B", "--log", str(log),
                 "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    _assert_scores(result, _rescore(log, "5.2", "B", preset="pulse-B")[1])
    # the text gives the fair scoring's verdicts; the retune meets both claims under the earlier one
    for c in result["claims"]:
        assert f"claim {c['claim']} (against the base-line): {'met' if c['met'] else 'NOT met'} -- " \
               f"{c['measured']}" in text
    assert all(c["met"] for c in result["claims_earlier"]) and result["scheme"]["preset"] == "pulse-B"
    # under the fair scoring its distortion is just over what two cycles of lag cost (docs/estimation.md, "Results")
    assert [c["met"] for c in result["claims"]] == [True, False]
    assert "low-pass excess 16.7 > 16.2" in result["claims"][1]["measured"]


@pytest.mark.parametrize("argv, word", [(["--preset", "kalman"], "kalman"), (["--split-hz", "40"], "40"),
                                        (["--split-hz", "0"], "band split")])
def test_bad_preset_or_split_is_one_line_before_any_run(tmp_path, capsys, argv, word):
    log = tmp_path / "never.blf"
    assert main(["estimate", "--example", "5.2", "--log", str(log), *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and word in err[0] and "Traceback" not in err[0]
    assert not log.exists()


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
    _assert_scores(result, expected)
    # the noise on the bus: its variance is Example 5.1's within 4 standard errors of a variance estimate
    speeds = decoded.messages["PlantSpeeds"]
    k = unwrap(speeds["PlantCycle"].astype(np.int64))
    n = np.rint(decoded.truth["t"] / TRUTH_DT).astype(np.int64)
    w_2 = dict(zip(n.tolist(), decoded.truth["w_2"]))
    noise = speeds["SpeedOutputShaft"] - np.array([w_2[c * round(DT / TRUTH_DT)] for c in k])
    assert abs(np.var(noise) - 0.22) < 4 * 0.22 * np.sqrt(2 / len(noise)) and abs(np.mean(noise)) < 0.1
    assert [c["claim"] for c in result["claims"]] == ["smooth", "little distortion"]
    assert result["claims"][0]["versus"] == "baseline"      # "smooth acceleration signals (comparing to baseline)"
