"""Faults and SecOC from the command line (issue 15): simulate --faults, a real-time bench --faults over the hub,
analyze listing injected against detected faults, keys from a file or the environment, one line for mistakes."""
from __future__ import annotations

import collections
import json
import pathlib
import subprocess
import sys

import numpy as np
import pytest

from shiftbench.dbc import contract
from shiftbench.dbc.enums import DEFAULT_SENSOR_KIND
from shiftbench.tools.cli import main

CLI = [sys.executable, "-m", "shiftbench.tools.cli"]
EXAMPLE = pathlib.Path(__file__).resolve().parents[1] / "examples" / "faults-drop5.toml"
#: the sensor frames of the default sensor kind (what a default plant sends)
SENSORS = contract().sensor_frames(DEFAULT_SENSOR_KIND)
KEY = "000102030405060708090a0b0c0d0e0f"
FORGE = """[faults]
seed = 3
[faults.forged]
kind = "forge"
message = "TcuPressureCmd"
start = 0.64
stop = 1.456
values = { P_d1 = 400.0, P_d2 = 400.0 }
"""

#: with SecOC on, the intruder also forges the plant's session announcement twice and three test-cell resets (the
#: bare frame, a correct CRC: what anyone who knows the DBC sends; and the secured ones, without the key)
ATTACKS = """
[faults.sessions]
kind = "forge"
message = "PlantSecOCSession"
start = 1.0
stop = 1.032
values = { Session = 0x0123456789AB }
[faults.reset]
kind = "forge"
id = 0x121
start = 1.0
stop = 1.048
values = { AtCycle = 0, ShiftIndex = 0, ResetCounter = 1 }
[faults.reset_secured]
kind = "forge"
message = "BenchReset"
start = 1.0
stop = 1.048
values = { AtCycle = 0, ShiftIndex = 0, ResetCounter = 1 }
"""


def analyzed(capsys, log, *args):
    """analyze --json of one log: (exit code, its fault summary, its shift rows)."""
    capsys.readouterr()
    code = main(["analyze", "--json", *args, str(log)])
    data = json.loads(capsys.readouterr().out)
    return code, data["faults"][str(log)], data["shifts"]


def by_message(summary, kind):
    return {r["message"]: r for r in summary["injected"] if r["kind"] == kind}


def test_simulate_with_the_example_faults_and_analyze_lists_injected_against_detected(tmp_path, capsys):
    log = tmp_path / "drop5.blf"
    assert main(["simulate", "--faults", str(EXAMPLE), "--duration", "2.2", "--log", str(log)]) == 0
    out = capsys.readouterr().out
    assert "injected:" in out
    code, faults, shifts = analyzed(capsys, log)
    assert code == 0 and shifts[0]["complete"]
    drops = by_message(faults, "Drop")
    assert set(drops) == set(SENSORS) | {"TcuPressureCmd"}
    # lockstep: every dropped frame is one the receiver missed, no more, no fewer
    for name, r in drops.items():
        assert r["frames"] > 0 and r["detected"] == r["frames"] - r["after_end"], (name, r)
    assert faults["plant_commands"]["outages"] >= 1
    # the text report says the same in one line per fault
    assert main(["analyze", str(log)]) == 0
    text = capsys.readouterr().out
    r = drops["TcuPressureCmd"]
    assert f"injected {r['frames']} drop on TcuPressureCmd (tcu) -> detected {r['detected']}" in text


def test_secoc_needs_a_key_and_bad_keys_get_one_line(tmp_path, capsys):
    half = tmp_path / "half.hex"
    half.write_text(KEY[:16])   # half a key: as many characters as a raw key has bytes
    for argv, starts in [(["--secoc", "on"], "shiftbench simulate: error: SecOC needs a key"),
                         (["--secoc", "on", "--secoc-key-env", "SB_NO_SUCH_VARIABLE"], "shiftbench simulate: error"),
                         (["--secoc", "on", "--secoc-key", str(tmp_path / "none")], "shiftbench simulate: error"),
                         (["--secoc", "on", "--secoc-key", str(half)], "shiftbench simulate: error")]:
        assert main(["simulate", "--log", str(tmp_path / "x.blf"), *argv]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith(starts.split(":")[0]) and "error" in err[0], err
    # a key file others may read: taken, and said in one warning line
    key = tmp_path / "open.hex"
    key.write_text(KEY)
    key.chmod(0o644)
    assert main(["analyze", "--secoc-key", str(key), str(EXAMPLE)]) == 2   # (the key is fine; a TOML is no log)
    err = capsys.readouterr().err.strip().splitlines()
    assert err[0] == f"shiftbench analyze: warning: --secoc-key {key}: the key file is open to others (mode 0644); " \
        f"a SecOC key should be readable by its owner only: chmod 600 {key}" and len(err) == 2, err


@pytest.mark.parametrize("table, says", [
    ('message = "TcuPressureCmd"\nvalues = { P_d3 = 400.0 }', "values.P_d3: TcuPressureCmd has no such signal"),
    ('message = "TcuPressureCmd"\nvalues = { CRC = 0 }', "values.CRC: TcuPressureCmd has no such signal"),
    ('message = "TcuPresureCmd"\nvalues = { P_d1 = 400.0 }', "message = TcuPresureCmd: no such message"),
    ('id = 0x7AB\nvalues = { P_d1 = 400.0 }', "id = 0x7AB: no message of the contract has it"),
])
def test_a_forge_the_contract_cannot_carry_is_one_line(tmp_path, capsys, table, says):
    """A forged value naming a signal the message does not have was ignored silently."""
    faults = tmp_path / "forge.toml"
    faults.write_text(f"[faults.forged]\nkind = \"forge\"\n{table}\n")
    assert main(["simulate", "--faults", str(faults), "--duration", "0.8"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("shiftbench simulate: error: ") and says in err[0], err


def test_simulate_secoc_on_with_a_key_from_the_environment(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("SB_TEST_SECOC_KEY", KEY)
    faults = tmp_path / "forge.toml"
    faults.write_text(FORGE)
    log = tmp_path / "on.blf"
    assert main(["simulate", "--secoc", "on", "--secoc-key-env", "SB_TEST_SECOC_KEY", "--faults", str(faults),
                 "--duration", "2.2", "--log", str(log)]) == 0
    # the 51 forged frames fail their MAC: said, and a non-zero exit (4) however complete the shift
    code, f, shifts = analyzed(capsys, log, "--secoc-key-env", "SB_TEST_SECOC_KEY")
    forged = by_message(f, "Forge")["TcuPressureCmd"]
    assert code == 4 and shifts[0]["complete"]
    assert forged["frames"] == forged["detected"] == 51 and set(forged["evidence"]) == {"secoc_mac"}
    secured = f["secoc"]["TcuPressureCmdSecured"]
    assert (secured["frames"], secured["verified"], secured["failed"]) == (138 + 51, 138, 51)
    assert f["secoc_key"]["match"] and f["secoc_key"]["log"] == [f["secoc_key"]["given"]]
    # without the key the log still reads, the MACs are not verified, and says so
    code, f, _ = analyzed(capsys, log)
    assert code == 0 and f["secoc"]["TcuPressureCmdSecured"]["mac_verified"] is None and f["secoc_key"] == {}
    assert main(["analyze", str(log)]) == 0
    assert "189 TcuPressureCmdSecured frames, MACs not verified (no key" in capsys.readouterr().out


def test_analyze_with_the_wrong_key_says_so_and_fails(tmp_path, capsys):
    """A wrong key printed "MACs verified" and exit 0, byte for byte what the right key printed: the 162 rejects
    were in --json only.  It now says how many verified and failed, names the log's key fingerprint against the
    given one, and exits 4; the right key on a run without forgery verifies every frame and exits 0."""
    right, wrong = tmp_path / "right.hex", tmp_path / "wrong.hex"
    right.write_text(KEY)
    wrong.write_text("ff" * 16)
    log = tmp_path / "clean.blf"
    assert main(["simulate", "--secoc", "on", "--secoc-key", str(right), "--duration", "2.2", "--log", str(log)]) == 0
    capsys.readouterr()
    assert main(["analyze", "--secoc-key", str(right), str(log)]) == 0
    text = capsys.readouterr().out
    assert "138 TcuPressureCmdSecured frames, 138 verified, 0 failed" in text and "not with --secoc-key" not in text
    assert main(["analyze", "--secoc-key", str(wrong), str(log)]) == 4
    text = capsys.readouterr().out
    assert "138 TcuPressureCmdSecured frames, 0 verified, 138 failed" in text
    code, f, _ = analyzed(capsys, log, "--secoc-key", str(wrong))
    key = f["secoc_key"]
    assert code == 4 and not key["match"] and key["given"] not in key["log"] and len(key["log"]) == 1
    assert f"secured with the SecOC key {key['log'][0]} (its provenance), not with --secoc-key's {key['given']}" \
        in text
    assert f["rejects"]["TcuPressureCmd"] == {"secoc_mac": 138}


@pytest.fixture(scope="module")
def realtime(tmp_path_factory):
    """Real-time benches over the hub with the forging intruder: SecOC off and on (the key from a file)."""
    tmp = tmp_path_factory.mktemp("rt")
    # the example's sensor-frame loss (not its command loss: under load, real time loses commands of its own, and
    # three in a row are a lost TCU to the plant, issue 13's monitor, whatever the fault plan)
    (tmp / "forge.toml").write_text(FORGE + ATTACKS + f"""
[faults.sensor_loss]
kind = "drop"
message = "{' '.join(SENSORS)}"
p = 0.05
""")
    (tmp / "key.hex").write_text(KEY + "\n")
    out = {}
    for secoc in ("off", "on"):
        log = tmp / f"{secoc}.blf"
        proc = subprocess.run(CLI + ["bench", "--mode", "realtime", "--duration", "2.4", "--faults",
                                     str(tmp / "forge.toml"), "--secoc", secoc, "--secoc-key", str(tmp / "key.hex"),
                                     "--log", str(log)], capture_output=True, text=True, timeout=180)
        out[secoc] = proc, log
    return tmp, out


@pytest.mark.parametrize("secoc", ["off", "on"])
def test_a_realtime_bench_with_faults_reports_injected_against_detected(realtime, secoc, capsys):
    tmp, runs = realtime
    proc, log = runs[secoc]
    # 0/1: a complete shift or not; 3: a lost peer, which real time on a loaded machine can produce (a stalled
    # node's commands arrive late); what is asserted below is read from the log and holds whatever the timing
    assert proc.returncode in (0, 1, 3) and "Traceback" not in proc.stderr, proc.stderr
    assert "bench: injected" in proc.stdout and "intrude: " in proc.stdout
    _, f, _ = analyzed(capsys, log, "--secoc-key", str(tmp / "key.hex"))
    drops = by_message(f, "Drop")
    assert set(drops) == set(SENSORS)
    # real time may lose more frames than were dropped (a late frame is missing too), never fewer
    for name, r in drops.items():
        assert r["frames"] > 0 and r["detected"] >= r["frames"] - r["after_end"], (name, r)
    forged = by_message(f, "Forge")["TcuPressureCmd"]
    assert forged["frames"] > 0
    from shiftbench.tools.logs.reading import read_log
    truth = read_log(log).truth
    drop = float(np.diff(truth["V"]).min())    # the forged test-cell reset: the vehicle back at 8 m/s at once
    resets = [r for r in f["injected"] if r["message"] == "BenchReset"]
    if secoc == "on":   # every forged frame rejected (a genuine frame never fails its MAC; a late one may fail freshness)
        assert forged["detected"] >= forged["frames"] and set(forged["evidence"]) <= {"secoc_mac", "secoc_freshness"}
        assert forged["evidence"].get("secoc_mac", 0) <= forged["frames"]
        sessions = by_message(f, "Forge")["PlantSecOCSession"]
        assert sessions["frames"] == sessions["detected"] == 2
        assert sum(r["frames"] for r in resets) == 9 and resets[0]["detected"] == 9 and drop > -0.1, (resets, drop)
    else:               # a correct E2E CRC and the next counter: the contract cannot tell them from the TCU's
        assert forged["detected"] == 0 and f["secoc"] == {}
        assert sum(r["frames"] for r in resets) == 6 and drop < -1.0, (resets, drop)   # both faults: the bare frame


def _injections_and_request(log, key=None):
    """A log's injections (kind, host, frame ID, cycle, count), the first TCU cycle echoing the shift request, and
    (with the key) its fault summary."""
    from shiftbench.tools.faults.layer import annotations
    from shiftbench.tools.logs.analysis import fault_summary
    from shiftbench.tools.logs.reading import read_log
    decoded = read_log(log, secoc_key=key)
    echoed = decoded.tcu["RequestEcho"] > 0
    return [row[:5] for row in annotations(decoded)], int(decoded.tcu["CycleEcho"][echoed.argmax()]), \
        fault_summary(decoded)


@pytest.mark.parametrize("secoc", ["off", "on"])
def test_faults_mean_the_same_in_a_lockstep_bench_and_in_simulate(tmp_path, secoc):
    """The bench's intruder forged 5 frames where simulate's forged 50, and its shift came late: the lockstep
    plant ran ahead of an intruder (and a request) that were not on the bus yet.  The same fault file now gives
    the same injections, cycle for cycle, and the request at the same cycle.  With SecOC on, two forged session
    announcements ended a lockstep bench (plant exit 3 after 2 s) and three forged resets put the plant back in
    first gear: now every forged frame is refused and counted, and the shift completes in both."""
    faults = tmp_path / "forge.toml"
    faults.write_text(FORGE + (ATTACKS if secoc == "on" else ""))
    (tmp_path / "key.hex").write_text(KEY)
    (tmp_path / "key.hex").chmod(0o600)
    ran = {}
    for command in ("simulate", "bench"):
        log = tmp_path / f"{command}.blf"
        proc = subprocess.run(CLI + [command, "--duration", "2.4", "--faults", str(faults), "--secoc", secoc,
                                     "--secoc-key", str(tmp_path / "key.hex"), "--log", str(log)],
                              capture_output=True, text=True, timeout=300)
        out = proc.stdout + proc.stderr
        assert proc.returncode == (0 if secoc == "on" else 1) and "Traceback" not in out, out
        ran[command] = _injections_and_request(log, bytes.fromhex(KEY) if secoc == "on" else None)
    (injected, request, _), (bench_injected, bench_request, summary) = ran["simulate"], ran["bench"]
    commands = [r for r in injected if r[2] == contract().spec("TcuPressureCmd" if secoc == "off" else
                                                              "TcuPressureCmdSecured").frame_id]
    assert len(commands) == 51 and {r[3] for r in commands} == set(range(40, 91))
    assert request == 31 and (bench_injected, bench_request) == (injected, request)
    assert len(injected) == (51 if secoc == "off" else 51 + 2 + 3 * 3)
    if secoc == "on":   # every forged frame refused where it arrived, and counted: nothing of it in the shift
        frames, detected = collections.Counter(), {}
        for r in summary["injected"]:   # (a row per frame ID: the bare reset and its two secured PDUs)
            frames[r["message"]] += r["frames"]
            detected[r["message"]] = r["detected"]
        assert {m: (n, detected[m]) for m, n in frames.items()} == {
            "TcuPressureCmd": (51, 51), "PlantSecOCSession": (2, 2), "BenchReset": (9, 9)}
        assert all(s["failed"] == (51 if name == "TcuPressureCmdSecured" else 3 if name.startswith("BenchReset")
                                   else 0) for name, s in summary["secoc"].items()), summary["secoc"]
        assert "bench: plant exited with code 0" in proc.stdout and "bench: plant exited with code 3" not in out
