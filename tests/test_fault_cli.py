"""Faults and SecOC from the command line (issue 15): simulate --faults, a real-time bench --faults over the hub,
analyze listing injected against detected faults, keys from a file or the environment, one line for mistakes."""
from __future__ import annotations

import json
import pathlib
import subprocess
import sys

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
    for argv, starts in [(["--secoc", "on"], "shiftbench simulate: error: SecOC needs a key"),
                         (["--secoc", "on", "--secoc-key-env", "SB_NO_SUCH_VARIABLE"], "shiftbench simulate: error"),
                         (["--secoc", "on", "--secoc-key", str(tmp_path / "none")], "shiftbench simulate: error")]:
        assert main(["simulate", "--log", str(tmp_path / "x.blf"), *argv]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith(starts.split(":")[0]) and "error" in err[0], err


def test_simulate_secoc_on_with_a_key_from_the_environment(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("SB_TEST_SECOC_KEY", KEY)
    faults = tmp_path / "forge.toml"
    faults.write_text(FORGE)
    log = tmp_path / "on.blf"
    assert main(["simulate", "--secoc", "on", "--secoc-key-env", "SB_TEST_SECOC_KEY", "--faults", str(faults),
                 "--duration", "2.2", "--log", str(log)]) == 0
    code, f, shifts = analyzed(capsys, log, "--secoc-key-env", "SB_TEST_SECOC_KEY")
    forged = by_message(f, "Forge")["TcuPressureCmd"]
    assert code == 0 and shifts[0]["complete"]
    assert forged["frames"] == forged["detected"] == 51 and set(forged["evidence"]) == {"secoc_mac"}
    # without the key the log still reads, the MACs are not verified, and says so
    code, f, _ = analyzed(capsys, log)
    assert code == 0 and f["secoc"]["TcuPressureCmdSecured"]["mac_verified"] is None
    # a wrong key: every genuine frame fails too
    monkeypatch.setenv("SB_TEST_SECOC_KEY", "ff" * 16)
    _, f, _ = analyzed(capsys, log, "--secoc-key-env", "SB_TEST_SECOC_KEY")
    rejected = f["rejects"]["TcuPressureCmd"]
    assert rejected["secoc_mac"] > 0 and sum(rejected.values()) == f["secoc"]["TcuPressureCmdSecured"]["frames"]


@pytest.fixture(scope="module")
def realtime(tmp_path_factory):
    """Real-time benches over the hub with the forging intruder: SecOC off and on (the key from a file)."""
    tmp = tmp_path_factory.mktemp("rt")
    # the example's sensor-frame loss (not its command loss: under load, real time loses commands of its own, and
    # three in a row are a lost TCU to the plant, issue 13's monitor, whatever the fault plan)
    (tmp / "forge.toml").write_text(FORGE + f"""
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
    if secoc == "on":   # every forged frame rejected (a genuine frame never fails its MAC; a late one may fail freshness)
        assert forged["detected"] >= forged["frames"] and set(forged["evidence"]) <= {"secoc_mac", "secoc_freshness"}
        assert forged["evidence"].get("secoc_mac", 0) <= forged["frames"]
    else:               # a correct E2E CRC and the next counter: the contract cannot tell them from the TCU's
        assert forged["detected"] == 0 and f["secoc"] == {}
