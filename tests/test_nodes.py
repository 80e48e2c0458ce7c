"""Plant and TCU as CAN nodes: in-process lockstep, separate processes over the hub and vcan, failures."""
import os
import pathlib
import re
import signal
import subprocess
import sys
import time

import can
import numpy as np
import pytest
from conftest import cli_in_a_fresh_interpreter

from shiftbench.dbc import contract
from shiftbench.dbc.enums import DEFAULT_SENSOR_KIND
from shiftbench.port import Port
from shiftbench.errors import PeerLost
from shiftbench.files import partial_name
from shiftbench.plant.node import CONSUMES, PlantNode
from shiftbench.tcu.calibration import Calibration
from shiftbench.tcu.node import TRUTH_FRAMES, TcuNode, consumed_frames
from shiftbench.tools.cli import main
from shiftbench.tools.running.children import Child
from shiftbench.tools.logs.decode import FrameTable, decode_frames
from shiftbench.tools.logs.analysis import shift_rows
from shiftbench.tools.running.lockstep import run_lockstep
from shiftbench.tools.logs.reading import read_log
from shiftbench.tools.logs.metrics import METRIC_NAMES, tcu_shifts
from shiftbench.tools.running.scenario import Scenario
from shiftbench.tools.running.simulation import simulate

CLI = [sys.executable, "-m", "shiftbench.tools.cli"]
HAS_VCAN = os.path.exists("/sys/class/net/vcan0")
C = contract()
# loop time, truth samples per cycle, cycles and the shift request's cycle of the default scenario
DT, PER_CYCLE, CYCLES, K_SHIFT = Scenario().timing(C)


def resolution(message, signal):
    """The DBC scale of one signal (a physical value survives the log to half of it)."""
    return C.spec(message).message.get_signal_by_name(signal).scale


@pytest.fixture(scope="module")
def simulated(tmp_path_factory):
    log = tmp_path_factory.mktemp("sim") / "simulate.blf"
    return simulate(Scenario(), log=log), read_log(log)


def run_bench(tmp_path, *args, timeout=180):
    log = tmp_path / "bench.blf"
    proc = subprocess.run(CLI + ["bench", "--log", str(log), *args], capture_output=True, text=True, timeout=timeout)
    return proc, log


def assert_same_truth(a, b):
    assert a.dtype.names == b.dtype.names
    assert len(a) == len(b) == CYCLES * PER_CYCLE + 1   # the initial sample, then each cycle's
    for name in a.dtype.names:
        assert np.array_equal(a[name], b[name], equal_nan=True), name


def test_simulate_runs_the_nodes_in_lockstep_and_logs_every_frame(simulated):
    result, decoded = simulated
    assert result.plant_summary.rejected == 0 and result.tcu_summary.rejected == 0
    assert result.plant_summary.cycles == CYCLES
    assert decoded.health()["unknown_ids"] == {} and decoded.health()["rejected"] == {}
    assert decoded.missed_cycles == 0
    # the log holds what the plant computed, to the DBC resolution of each signal
    # (measured 0.00999 and 0.000499: the rounding uses the whole half step)
    assert np.max(np.abs(decoded.truth["w_1"] - result.truth["w_1"])) <= resolution("TruthSpeeds1", "w_1") / 2 + 1e-9
    assert np.max(np.abs(decoded.truth["a_v"] - result.truth["a_v"])) <= resolution("TruthShaftTorques", "a_v") / 2 + 1e-9
    # every command the plant applied is the one the TCU sent for that cycle: the plant applies the
    # decoded command, and truth logs it at the same 0.05 kPa scale, so the two are equal (measured: 0 apart)
    cmds = decoded.messages["TcuPressureCmd"]
    applied = decoded.messages["TruthCommandsModes"]
    per_cycle = applied["P_d1"][PER_CYCLE::PER_CYCLE]   # the last truth sample of each cycle
    assert len(per_cycle) == CYCLES and len(cmds["P_d1"]) >= CYCLES
    assert np.array_equal(per_cycle, cmds["P_d1"][:CYCLES])


def test_cross_process_lockstep_over_the_hub_equals_simulate_bit_for_bit(hub, tmp_path, simulated):
    proc, log = run_bench(tmp_path, "--interface", "remote", "--channel", hub)
    assert f"plant: {CYCLES} cycles," in proc.stdout, proc.stdout + proc.stderr
    # the TCU was stopped with SIGTERM by the bench and still reported its summary; it answered the
    # sensor frames of the plant's final state too (cycle CYCLES), which the plant never integrates
    assert re.search(rf"^tcu: {CYCLES + 1} cycles, \d+ frames sent, \d+ received, 0 rejected, 0 deadline misses, "
                     r"compute", proc.stdout, re.M), proc.stdout
    assert_same_truth(read_log(log).truth, simulated[1].truth)


def _scenario_options(command):
    """The dests of ``command``'s options that set a Scenario field (or the sensor kind of both nodes)."""
    from shiftbench.tools.cli import build_parser
    from shiftbench.tools.running.runargs import OPTIONS
    sub = next(a for a in build_parser(command)._actions if a.dest == "command").choices[command]
    return {a.dest for a in sub._actions if a.dest in OPTIONS}


#: a non-default value of every scenario option bench takes, in runs where each changes what plant or TCU do:
#: the production-sensor bench of issue 20; the torque-based hybrid on the NN with a first-gear tip-in and
#: other timing; another strategy under the thesis profile (its scheme starts at shift start)
BENCH_RUNS = (
    {"estimator": ["--estimator", "scheme-a"], "truth": ["--no-truth"], "sensors": ["--sensors", "pulse-count"],
     "torque_sensor": ["--no-torque-sensor"], "speed": ["--speed", "9"],
     "fill_time_error": ["--fill-time-error", "0.1"]},
    {"quality": ["--quality", "torque"], "estimator": ["--estimator", "nn"], "nn_weights": ["--nn-weights", "{nn}"],
     "tip_in": ["--tip-in", "0.15"], "t_shift": ["--t-shift", "0.4"], "duration": ["--duration", "2.0"],
     "loop_time": ["--loop-time", "0.012"]},
    {"strategy": ["--strategy", "scheme1"], "profile": ["--profile", "thesis"]},
    # a power-on downshift of the six-speed under the map engine, uphill with a tow load
    {"gearbox": ["--gearbox", "six-speed"], "shift": ["--shift", "3-2"], "pedal": ["--pedal", "0.8"],
     "engine": ["--engine", "map"], "grade": ["--grade", "4"], "mass": ["--mass", "2100"], "speed": ["--speed", "15"]},
)


def test_every_scenario_option_bench_takes_is_in_a_bench_run():
    """The runs below cover every scenario option of bench's parser (a new option needs a value here)."""
    covered = set().union(*BENCH_RUNS)
    assert covered == _scenario_options("bench") == _scenario_options("simulate")


def assert_same_frames(bench_log, simulate_log):
    """Every plant and TCU message of the two logs, signal by signal, bit for bit (the bench's TCU also
    answers the plant's final state, which the plant never integrates: one cycle more of its frames)."""
    ours, theirs = read_log(bench_log).messages, read_log(simulate_log).messages
    names = {n for n in theirs if C.by_name[n].host in ("PLANT", "TCU")}
    assert names == {n for n in ours if C.by_name[n].host in ("PLANT", "TCU")}
    for name in sorted(names):
        n = len(theirs[name]["_timestamp"])
        assert len(ours[name]["_timestamp"]) - n in ((0, 1) if C.by_name[name].sender == "TCU" else (0,)), name
        for sig, values in theirs[name].items():
            if sig != "_timestamp":
                assert np.array_equal(values, ours[name][sig][:n], equal_nan=True), (name, sig)


@pytest.mark.parametrize("run", range(len(BENCH_RUNS)))
def test_every_scenario_option_reaches_both_nodes_of_a_lockstep_bench(hub, tmp_path, run):
    """bench forwarded --no-truth but not --estimator to the plant, which refused the scenario (issue 20):
    a lockstep bench with these options sends what simulate with the same options sends, frame for frame."""
    from shiftbench.tcu.nn import NNConfig, TorqueNetworks, save_weights
    nn = tmp_path / "nn.npz"
    save_weights(nn, TorqueNetworks(NNConfig()))   # untrained: what matters is that both runs use them
    argv = [token.format(nn=nn) for tokens in BENCH_RUNS[run].values() for token in tokens]
    proc, log = run_bench(tmp_path, "--interface", "remote", "--channel", hub, *argv)
    assert "bench: plant exited with code 0" in proc.stdout, proc.stdout + proc.stderr
    # the frames the bench says it recorded are those analyze counts in its log (it left out its own: issue 20)
    assert int(re.search(r"^bench: (\d+) frames recorded", proc.stdout, re.M).group(1)) == read_log(log).frames
    alone = tmp_path / "simulate.blf"
    assert main(["simulate", *argv, "--log", str(alone)]) in (0, 1)
    assert_same_frames(log, alone)


def test_a_realtime_production_sensor_bench_runs_and_shifts(hub, tmp_path):
    """bench --mode realtime --estimator scheme-a --no-truth (issue 20): what holds at any load is that both
    nodes run it, and the TCU completes the shift unless a stall made either node miss a cycle (a stall of
    ~100 ms trips the TCU's frame-loss monitor, which aborts the shift, before the plant's 0.1 s command hold
    ends: seen once in a suite at load 4; before the request it refuses the shift: seen at load 4.4 with the
    engine controller's frames on the bus)."""
    proc, log = run_bench(tmp_path, "--interface", "remote", "--channel", hub, "--mode", "realtime",
                          "--duration", "3.4", "--estimator", "scheme-a", "--no-truth")
    out = proc.stdout + proc.stderr
    # 1: no metrics without truth; 3: the plant lost the TCU for three cycles under load
    assert proc.returncode in (0, 1, 3) and not re.search(r"^shiftbench \w+: error", out, re.M), out
    line = PLANT_LINE.search(proc.stdout)
    assert line and int(line["cycles"]) == Scenario(duration=3.4).timing(C)[2], out
    decoded = read_log(log)
    assert decoded.truth is None and "TruthSpeeds1" not in decoded.messages
    shifts = tcu_shifts(decoded.tcu)
    tcu_misses = re.search(r"^tcu: \d+ cycles, .*? (\d+) deadline misses", proc.stdout, re.M)
    assert tcu_misses, out
    stalled = int(line["misses"]) > 0 or int(tcu_misses.group(1)) > 0
    # a stall before the request trips the frame-loss monitor and the TCU refuses the shift (RefuseShift)
    assert len(shifts) == 1 or (stalled and not shifts and "RefuseShift" in out), out
    assert stalled or shifts[0]["outcome"] == "done", (shifts, out)


@pytest.mark.skipif(not HAS_VCAN, reason="no SocketCAN vcan0 on this kernel (ip link add dev vcan0 type vcan)")
def test_cross_process_lockstep_on_vcan_equals_simulate(tmp_path, simulated):
    proc, log = run_bench(tmp_path, "--interface", "socketcan", "--channel", "vcan0")
    assert f"plant: {CYCLES} cycles," in proc.stdout, proc.stdout + proc.stderr
    assert_same_truth(read_log(log).truth, simulated[1].truth)


# The plant's summary line: counts, the first missed cycles, late commands, cycle jitter, TCU lost.
PLANT_LINE = re.compile(r"^plant: (?P<cycles>\d+) cycles, \d+ frames sent, \d+ received, (?P<rejected>\d+) rejected, "
                        r"(?P<misses>\d+) deadline misses(?: \(cycles [\d, .]+\))?"
                        r"(?:, (?P<overrun>\d+) of them in cycles it overran \(sensor frames sent after the deadline\))?"
                        r"(?:, (?P<late>\d+) late commands)?"
                        r"(?:, (?P<outages>\d+) command outages \(longest \d+ cycles\), \d+ to the fail-safe state "
                        r"\((?P<failsafe>\d+) cycles ramping to or in it\))?, "
                        r"cycle jitter p50/p99/max (?P<p50>[\d.]+)/(?P<p99>[\d.]+)/(?P<max>[\d.]+) ms"
                        r"(?P<lost>, TCU LOST)?$", re.M)


def test_realtime_over_the_hub_runs_to_the_end_and_reports_its_jitter(hub, tmp_path):
    """What holds at any machine load; how many deadlines are missed is a benchmark's number, not a test's.

    3.4 s, not the scenario's 2.6 s: the lockstep shift locks at 1.70 s and a_post needs 0.4 s after
    that; the 1.3 s left are for late commands (the plant then applies the previous one) delaying the
    lock (measured: none did, 1-2 misses at cycles 0-1 with three busy loops on the two cores).
    """
    duration = 3.4
    proc, log = run_bench(tmp_path, "--interface", "remote", "--channel", hub, "--mode", "realtime",
                          "--duration", str(duration))
    out = proc.stdout + proc.stderr
    line = PLANT_LINE.search(proc.stdout)
    assert line, out
    _, _, cycles, _ = Scenario(duration=duration).timing(C)
    assert int(line["cycles"]) == cycles, out          # ran to the end on the clock, misses or not
    assert int(line["rejected"]) == 0, out              # the hub is TCP: nothing arrives damaged
    assert int(line["misses"]) <= cycles and int(line["late"] or 0) <= cycles, out
    p50, p99, worst = float(line["p50"]), float(line["p99"]), float(line["max"])
    assert 0.0 <= p50 <= p99 <= worst, out
    # exit code 3 exactly when the plant lost the TCU (3 cycles in a row without a command)
    assert proc.returncode == (3 if line["lost"] else 0), out
    # the TCU counts a gap in the plant's cycles as a deadline miss, not the plant's end: every miss it
    # counts is a gap it reported while the plant was cycling (load may cause some)
    tcu = re.search(r"^tcu: \d+ cycles, .*?(\d+) deadline misses", proc.stdout, re.M)
    assert tcu and int(tcu.group(1)) == proc.stdout.count("tcu: no plant cycle for"), out
    # a node without a log of its own has its acceptance filter: the hub forwards the TCU the frames it
    # consumes (the sensor frames, the two truth frames of the ideal mode, the plant's command states, the
    # driver's BenchDriver, the request), not the plant's other truth frames (41 frames a cycle before, 13 now)
    received = int(re.search(r"^tcu: \d+ cycles, \d+ frames sent, (\d+) received", proc.stdout, re.M)[1])
    per_cycle = len(C.sensor_frames(DEFAULT_SENSOR_KIND)) + len(TRUTH_FRAMES) * PER_CYCLE + 1   # + BenchDriver
    assert received <= (cycles + 1) * (per_cycle + 1) + 2, out
    # the shift completed, and the bench's report is the shift of the log it wrote; unless a stall of the
    # machine kept the TCU's commands away for longer than the plant holds one (it then ramps towards the
    # fail-safe state, which may keep the shift from locking: said, and what the plant line shows)
    row = shift_rows(read_log(log), str(log))[0]
    if int(line["failsafe"] or 0):
        assert re.search(r"^bench: plant: \d+ command outages", proc.stdout, re.M), out
        return
    assert row["complete"], (row, out)
    assert "no complete shift" not in proc.stdout, out
    for name in METRIC_NAMES:
        printed = re.search(rf"^  {name} +(\S+)$", proc.stdout, re.M)
        assert printed and float(printed.group(1)) == pytest.approx(row[name], abs=5e-5), (name, out)


@pytest.mark.parametrize("shift, pedal, speed", [("4-3", "0.3", "21.1"), ("2-3", "0", "10.9")])
def test_six_speed_shifts_run_in_real_time(hub, tmp_path, shift, pedal, speed):
    """A power-on downshift and a coast upshift of the six-speed on a real-time bench of processes: each node
    runs them, and the shift completes (its type and gears in the log) unless a stall of the machine made a
    node miss a cycle (as the real-time production-sensor bench above)."""
    proc, log = run_bench(tmp_path, "--interface", "remote", "--channel", hub, "--mode", "realtime", "--duration",
                          "3.5", "--gearbox", "six-speed", "--shift", shift, "--pedal", pedal, "--speed", speed)
    out = proc.stdout + proc.stderr
    assert proc.returncode in (0, 1, 3) and not re.search(r"^shiftbench \w+: error", out, re.M), out
    line = PLANT_LINE.search(proc.stdout)
    assert line and int(line["cycles"]) == Scenario(duration=3.5).timing(C)[2], out
    (row,) = shift_rows(read_log(log), str(log))
    tcu_misses = re.search(r"^tcu: \d+ cycles, .*? (\d+) deadline misses", proc.stdout, re.M)
    stalled = int(line["misses"]) > 0 or int(tcu_misses.group(1)) > 0
    assert (row["complete"] and row["gears"] == shift) or stalled, (row, out)
    if row["complete"]:
        assert row["shift_type"] == ("power-on-down" if pedal != "0" else "coast-up")


def _wait_cycles(bus, listeners, cycle, timeout=30):
    """Record frames until a plant frame of ``cycle`` or later passed."""
    pulses = C.spec("PlantPressures")   # sent every cycle under every sensor kind
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        msg = bus.recv(0.5)
        if msg is None:
            continue
        for listener in listeners:
            listener.on_message_received(msg)
        if msg.arbitration_id == pulses.frame_id and pulses.message.decode(msg.data)["PlantCycle"] >= cycle:
            return
    raise AssertionError(f"the bench never reached cycle {cycle}")


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_killing_the_tcu_mid_shift(hub, tmp_path, mode):
    log = tmp_path / "killed.log"
    bus = can.Bus(interface="remote", channel=hub)
    table = FrameTable()
    logger = can.Logger(str(log))
    node = ["--interface", "remote", "--channel", hub, "--mode", mode]
    tcu = Child("tcu", ["tcu", *node])
    tcu.wait_for("^tcu: ready", 30)
    sender = Port(bus, ())
    sender.send("BenchShiftRequest", {"TargetGear": 2, "RequestCounter": 1, "AtCycle": K_SHIFT})
    # lockstep runs as fast as the nodes: a long run, so that the kill comes before its end even when this
    # reader lags behind the bench
    duration = 2.0 if mode == "realtime" else 20.0
    plant = Child("plant", ["plant", *node, "--duration", str(duration), "--timeout", "1.0"])
    # mid-shift: halfway through the on-coming clutch's fill
    k_kill = K_SHIFT + round(Calibration().fill_time / 2 / DT)
    try:
        _wait_cycles(bus, (table, logger), k_kill)
        tcu.proc.send_signal(signal.SIGKILL)
        tcu.proc.wait(10)
        t_kill = time.monotonic()
        while time.monotonic() - t_kill < 30:
            msg = bus.recv(0.5)
            if msg is not None:
                table.on_message_received(msg)
                logger.on_message_received(msg)
            elif plant.proc.poll() is not None:   # the plant ended and every frame it sent is read
                break
        code = plant.proc.wait(5)
    finally:
        logger.stop()
        plant.stop()
        tcu.stop()
        bus.shutdown()
    decoded = decode_frames(table)
    last_echo = int(decoded.messages["TcuPressureCmd"]["CycleEcho"].max())
    output = "\n".join(plant.lines)
    assert code == 3, output
    if mode == "lockstep":
        # the plant cannot advance without commands: it stops at the first unanswered cycle
        # (the one after the last command the TCU sent: every frame sent before the kill arrives over TCP)
        stuck = int(re.search(r"echoing cycle (\d+)", output).group(1))
        assert stuck == last_echo + 1, output
    else:
        # three cycles without a command flag the TCU lost (earlier, if a loaded machine delayed commands)
        lost = int(re.search(r"TCU lost at cycle (\d+)", output).group(1))
        assert lost - last_echo <= 3, output
        cycles = Scenario(duration=duration).timing(C)[2]
        assert f"plant: {cycles} cycles," in output   # kept running on the last command to the end
    # the log written so far is readable and decodes up to the kill
    assert read_log(log).truth["t"].max() >= k_kill * DT - 1e-9


def test_a_bus_that_does_not_exist_fails_with_one_clear_line():
    cases = [(["--interface", "socketcan", "--channel", "nosuch0"], "cannot open"),
             (["--interface", "remote", "--channel", "ws://127.0.0.1:9/"], "cannot open"),
             (["--interface", "nosuchinterface"], "argument -i/--interface: invalid choice")]
    argvs = [[node, *bus] for node in ("plant", "tcu") for bus, _ in cases]
    for argv, says, (code, out, err) in zip(argvs, [s for _ in "pt" for _, s in cases], cli_in_a_fresh_interpreter(argvs)):
        lines = err.strip().splitlines()
        assert code == 2 and len(lines) == 1 and lines[0].startswith(f"shiftbench {argv[0]}: error: {says}"), (argv, err)
        assert "Traceback" not in out + err


def test_lockstep_timeout_names_the_node_and_the_cycle():
    bus = can.Bus(interface="virtual", channel="lonely-plant", receive_own_messages=False)
    try:
        node = PlantNode(Port(bus, CONSUMES))
        with pytest.raises(PeerLost, match="no TcuPressureCmd for cycle 0"):
            node.run_lockstep(10, timeout=0.3)
    finally:
        bus.shutdown()


def test_the_tcu_reads_truth_only_in_the_ideal_mode():
    assert not set(TRUTH_FRAMES) & set(consumed_frames("baseline-a"))
    assert not set(TRUTH_FRAMES) & set(consumed_frames("sensor"))
    assert set(TRUTH_FRAMES) <= set(consumed_frames("true"))
    # truth and control frames on one bus: a non-ideal TCU lets every truth frame pass unread
    plant_bus, tcu_bus, tap = (can.Bus(interface="virtual", channel="one-bus", receive_own_messages=False)
                               for _ in range(3))
    try:
        plant = PlantNode(Port(plant_bus, CONSUMES))
        tcu = TcuNode(Port(tcu_bus, consumed_frames("baseline-a")), estimator="baseline-a")
        cycles = 20
        run_lockstep(plant, [tcu], cycles)
        assert tcu.service(0.0) == 1          # the sensor frames of the final state
        heard = []
        while (msg := tap.recv(0.0)) is not None:
            heard.append(C.by_id[msg.arbitration_id])
        accepted = set(tcu.port.receiver.accepted)
        assert accepted == set(C.sensor_frames(DEFAULT_SENSOR_KIND))
        # the truth on the bus, from the contract: each truth message once per its cycle time, for the
        # initial sample and every cycle (7 x 4 + 8 x 1 frames a cycle); all of it ignored, none rejected
        truth = [spec for spec in C.messages if spec.group == "Truth"]
        expected = sum(1 + cycles * round(C.loop_time / spec.cycle_time) for spec in truth)
        from_plant = [spec for spec in heard if spec.host == "PLANT"]
        assert sum(spec.group == "Truth" for spec in from_plant) == expected
        unread = [spec for spec in from_plant if spec.name not in accepted]
        assert tcu.port.receiver.ignored == len(unread) and tcu.port.rejected() == 0
        assert {spec.name for spec in unread} == {spec.name for spec in truth} | {"PlantProvenance"}
    finally:
        for bus in (plant_bus, tcu_bus, tap):
            bus.shutdown()


@pytest.mark.parametrize("suffix", [".log", ".asc", ".csv"])
def test_a_runner_killed_mid_run_leaves_a_readable_log(tmp_path, suffix):
    """SIGKILL to the writer: the text formats are flushed every second, so the log reads up to there
    (under its partial name: the run did not finish)."""
    log = tmp_path / f"killed{suffix}"
    partial = pathlib.Path(partial_name(log))
    proc = subprocess.Popen(CLI + ["simulate", "--duration", "60", "--log", str(log)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 60
    while (not partial.exists() or partial.stat().st_size < 200_000) and time.monotonic() < deadline:
        time.sleep(0.2)
    proc.kill()
    proc.wait(10)
    assert not log.exists()
    decoded = read_log(partial)
    assert decoded.truth is not None and decoded.truth["t"].max() > 0.5
    assert decoded.rejected == {}
