"""The three sensor kinds end to end: simulate, a lockstep and a real-time bench of processes, estimate,
and the refusals when plant and TCU disagree about the kind."""
import json
import re
import subprocess
import sys

import can
import numpy as np
import pytest
from scipy import integrate

from shiftbench.dbc import contract, unwrap
from shiftbench.dbc.enums import DEFAULT_SENSOR_KIND, SENSOR_KINDS
from shiftbench.errors import ParameterError
from shiftbench.plant.node import CONSUMES, PlantNode
from shiftbench.plant.sensors import SensorParams
from shiftbench.port import Port
from shiftbench.tcu.calibration import Calibration
from shiftbench.tcu.node import TcuNode, consumed_frames
from shiftbench.tools.logs.analysis import run_description, shift_rows
from shiftbench.tools.running.children import Child
from shiftbench.tools.cli import main
from shiftbench.tools.running.lockstep import run_lockstep
from shiftbench.tools.logs.reading import read_log
from shiftbench.tools.running.scenario import load_setup
from shiftbench.tools.running.simulation import simulate

CLI = [sys.executable, "-m", "shiftbench.tools.cli"]
C = contract()
OTHER_KINDS = [k for k in SENSOR_KINDS if k != DEFAULT_SENSOR_KIND]   # the default kind runs in test_nodes.py


def _kind_frames(decoded):
    """The plant control frames in a log (every kind's sensor frames are candidates)."""
    return {n for n in decoded.messages if C.spec(n).group == "Control" and C.spec(n).host == "PLANT"}


@pytest.fixture(scope="module")
def simulated(tmp_path_factory):
    """One simulate run per kind, logged."""
    out = {}
    for kind in SENSOR_KINDS:
        log = tmp_path_factory.mktemp(kind) / "simulate.blf"
        out[kind] = simulate(load_setup(sensor_kind=kind), log=log), read_log(log)
    return out


@pytest.mark.parametrize("kind", SENSOR_KINDS)
def test_simulate_runs_every_kind_and_its_log_says_which(simulated, kind):
    result, decoded = simulated[kind]
    assert result.metrics["complete"], result.metrics
    assert decoded.sensor_kind == kind
    assert _kind_frames(decoded) == set(C.sensor_frames(kind))          # that kind's frames and no other's
    assert decoded.missed_cycles == 0 and decoded.health()["rejected"] == {}
    description = run_description(decoded)
    assert SensorParams.from_summary(description["plant"]["SensorParams"]).kind == kind
    assert Calibration.from_summary(description["tcu"]["Calibration"]).sensor_kind == kind
    # the TCU measured the shafts: its last speed is the plant's within its kind's error (a sample at the
    # cycle instant for noisy speed, else the mean over the cycle before it)
    k, per = len(result.measured) - 1, result.setup.scenario.timing(C)[1]
    w = result.truth["w_2"]
    true = w[k * per] if kind == "noisy-speed" else np.mean(w[(k - 1) * per:k * per + 1])
    assert abs(result.measured[-1, 1] - true) < {"edge-time": 0.05, "pulse-count": 6.0, "noisy-speed": 2.5}[kind]


@pytest.mark.parametrize("kind", SENSOR_KINDS)
def test_the_engine_controller_reports_each_cycles_mean_engine_speed_in_every_kind(simulated, kind):
    """EcmEngineStatus of cycle k: EngineSpeed is the plant's engine speed averaged over the cycle before k (the
    crank angle's step), not its value at the instant; EngineTorque the torque the plant applied in that cycle."""
    result, decoded = simulated[kind]
    per = result.setup.scenario.timing(C)[1]
    ecm = decoded.messages["EcmEngineStatus"]
    k = unwrap(ecm["PlantCycle"].astype(np.int64))[1:]
    w_e, T_e = result.truth["w_e"], result.truth["T_e"]
    mean = np.array([integrate.simpson(w_e[(j - 1) * per:j * per + 1], dx=1.0) / per for j in k])
    assert np.abs(ecm["EngineSpeed"][1:] - mean).max() < 0.002       # measured 0.0005: the 0.001 rad/s rounding
    assert np.abs(ecm["EngineSpeed"][1:] - w_e[k * per]).max() > 0.5  # nor the instant's (1.66 rad/s off, measured)
    assert np.abs(ecm["EngineTorque"][1:] - T_e[k * per]).max() <= 0.0625


@pytest.mark.parametrize("kind", SENSOR_KINDS)
def test_the_tcu_reads_the_engine_speed_from_the_engine_controller_in_every_kind(kind):
    """The TCU's engine speed is the engine controller's CAN value (not a measurement of its own), whatever its
    speed sensors: each cycle's ``Measurements.w_e`` is the plant's mean engine speed of that cycle, to 0.001 rad/s."""
    buses = [can.Bus(interface="virtual", channel=f"engine-speed-{kind}", receive_own_messages=False) for _ in range(2)]
    try:
        plant = PlantNode(Port(buses[0], CONSUMES), sensors=SensorParams(kind=kind))
        tcu = TcuNode(Port(buses[1], consumed_frames("sensor")), quality="torque", estimator="sensor",
                      calibration=Calibration.for_kind(kind))
        sent, read = [plant.engine_speed], []   # what the plant sends for cycle k, what the TCU took from it

        def after_cycle():
            read.append(tcu.last[0].w_e)
            sent.append(plant.engine_speed)
        run_lockstep(plant, [tcu], 40, after_cycle=after_cycle)
    finally:
        for bus in buses:
            bus.shutdown()
    sent = np.array(sent[:len(read)])
    assert np.abs(np.array(read) - sent).max() <= 0.0005 + 1e-9 and np.ptp(sent) > 5.0, (sent, read)


def _bench(tmp_path, *args, timeout=180):
    log = tmp_path / "bench.blf"
    proc = subprocess.run(CLI + ["bench", "--log", str(log), *args], capture_output=True, text=True, timeout=timeout)
    return proc, read_log(log)


@pytest.mark.parametrize("kind", OTHER_KINDS)
def test_a_lockstep_bench_forwards_the_kind_and_equals_simulate(hub, tmp_path, simulated, kind):
    proc, decoded = _bench(tmp_path, "--interface", "remote", "--channel", hub, "--sensors", kind)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert decoded.sensor_kind == kind
    alone = simulated[kind][1].truth
    for name in alone.dtype.names:
        assert np.array_equal(alone[name], decoded.truth[name], equal_nan=True), name


@pytest.mark.parametrize("kind", OTHER_KINDS)
def test_a_realtime_bench_runs_and_shifts_with_every_kind(hub, tmp_path, kind):
    """Real time at any machine load: it runs to the end and the shift completes; misses are not counted here
    (3.4 s: room for late commands delaying the lock, as in test_nodes.py)."""
    proc, decoded = _bench(tmp_path, "--interface", "remote", "--channel", hub, "--mode", "realtime",
                           "--duration", "3.4", "--sensors", kind)
    out = proc.stdout + proc.stderr
    assert proc.returncode in (0, 3), out      # 3: the plant flagged the TCU lost for three cycles under load
    assert decoded.sensor_kind == kind and re.search(r"^plant: \d+ cycles, .* 0 rejected", proc.stdout, re.M), out
    # the shift completes unless a stall of the machine sent the plant towards its fail-safe state
    failsafe = re.search(r"to the fail-safe state \((\d+) cycles ramping to or in it\)", proc.stdout)
    assert shift_rows(decoded, "bench")[0]["complete"] or failsafe and int(failsafe.group(1)) > 0, out


@pytest.mark.parametrize("kind", SENSOR_KINDS)
def test_estimate_runs_an_example_on_every_kind(tmp_path, capsys, kind):
    log = tmp_path / "ex53.blf"
    assert main(["estimate", "--example", "5.3", "--sensors", kind, "--log", str(log), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["sensors"] == kind == read_log(log).sensor_kind
    # the direct difference shows what each kind resolves: 69-tooth counts 256 rad/s^2 RMS, noise 39,
    # edge periods 10 (measured)
    assert result["direct"]["rms"] < {"pulse-count": 400.0, "noisy-speed": 60.0, "edge-time": 20.0}[kind]
    assert result["direct"]["rms"] > {"pulse-count": 150.0, "noisy-speed": 25.0, "edge-time": 0.0}[kind]


def test_a_mismatched_set_up_is_refused_before_it_runs(tmp_path, capsys):
    scenario = tmp_path / "s.toml"
    scenario.write_text('[sensors]\nkind = "pulse-count"\n')
    for command in ("simulate", "bench"):
        log = tmp_path / f"{command}.blf"
        assert main([command, "--scenario", str(scenario), "--log", str(log)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "pulse-count ([sensors] kind)" in err[0] and "expects edge-time" in err[0], err
        assert "--sensors" in err[0] and not log.exists()
    # --sensors sets both: the same file runs
    assert main(["simulate", "--scenario", str(scenario), "--sensors", "pulse-count", "--duration", "1.2",
                 "--log", str(tmp_path / "ok.blf")]) == 1          # 1: too short for a complete shift
    assert read_log(tmp_path / "ok.blf").sensor_kind == "pulse-count"


def test_the_tcu_refuses_frames_of_another_kind(hub):
    """In process, one clear ParameterError; as a process, one line and exit code 2 (the plant then loses it)."""
    buses = [can.Bus(interface="virtual", channel="kinds-disagree", receive_own_messages=False) for _ in range(2)]
    try:
        plant = PlantNode(Port(buses[0], CONSUMES), sensors=SensorParams(kind="noisy-speed"))
        tcu = TcuNode(Port(buses[1], consumed_frames("baseline-a")), estimator="baseline-a")
        with pytest.raises(ParameterError, match="PlantSpeeds frames are noisy-speed sensors, but the TCU's "
                                                 "calibration expects edge-time"):
            run_lockstep(plant, [tcu], 3)
    finally:
        for bus in buses:
            bus.shutdown()
    node = ["--interface", "remote", "--channel", hub]
    tcu = Child("tcu", ["tcu", *node])
    try:
        tcu.wait_for("^tcu: ready", 30)
        plant = subprocess.run(CLI + ["plant", *node, "--sensors", "pulse-count", "--timeout", "2"],
                               capture_output=True, text=True, timeout=60)
        assert tcu.proc.wait(30) == 2
    finally:
        tcu.stop()
    assert plant.returncode == 3
    errors = [line for line in tcu.lines if "error" in line]
    assert errors == ["shiftbench tcu: error: PlantPulses frames are pulse-count sensors, but the TCU's calibration "
                      "expects edge-time (Calibration.sensor_kind; --sensors sets plant and TCU alike)"], tcu.lines
    assert not any("Traceback" in line for line in tcu.lines)
