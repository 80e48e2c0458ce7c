"""Every README command tried as a new user would: one line and an exit code for every mistake, no tracebacks,
and a bench started by hand that ends in a log analyze reads."""
import gzip
import io
import os
import pathlib
import re
import signal
import subprocess
import sys
import time

import can
import pytest

from conftest import cli_in_a_fresh_interpreter
from shiftbench.dbc import contract
from shiftbench.files import partial_name
from shiftbench.tools.running.children import Child
from shiftbench.tools.cli import main
from shiftbench.tools.running.scenario import Scenario
from shiftbench.tools.running.simulation import simulate

CLI = [sys.executable, "-m", "shiftbench.tools.cli"]


def one_line(capsys, starts):
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(starts), err
    return err[0]


@pytest.mark.parametrize("argv, says", [
    (["estimate", "--example", "5.1", "--seed", "-1"], "--seed -1: must be >= 0"),
    (["hub", "--port", "70000"], "--port 70000: a TCP port is 0..65535"),
    (["bench", "--interface", "virtual"], "a python-can virtual bus lives inside one process"),
    (["bench", "--duration", "0"], "Scenario.duration = 0.0 s must be > 0"),
    (["plant", "--duration", "0"], "Scenario.duration = 0.0 s must be > 0"),
    (["simulate", "--fill-time-error", "-0.5"], "fill-time error -0.5 s makes the true fill time negative"),
    (["simulate", "--estimator", "bogus"], "estimator 'bogus' is not a quality-indicator source"),
    (["simulate", "--estimator", "sensor"], "estimator 'sensor' gives the torque quality indicator, not accel"),
    (["tcu", "--idle-exit", "0"], "--idle-exit 0: must be > 0 s"),
    (["request", "--at-cycle", "70000"], "--at-cycle 70000: must be a plant cycle"),
])
def test_a_mistake_is_one_line_and_exit_2(capsys, tmp_path, argv, says):
    command = argv[0]
    assert main(argv + (["--log", str(tmp_path / "x.blf")] if command == "simulate" else [])) == 2
    line = one_line(capsys, f"shiftbench {command}: error: ")
    assert says in line and "PlantParams.dt_c2" not in line


def _af_can():
    import socket
    try:
        socket.socket(socket.PF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
        return True
    except OSError:
        return False


@pytest.mark.skipif(os.path.exists("/sys/class/net/vcan0"), reason="vcan0 exists: nothing is missing")
def test_socketcan_without_vcan_names_what_is_missing_and_the_two_ip_link_lines(tmp_path):
    """Not python-can's "[Errno 97] Address family not supported by protocol" alone."""
    argvs = [["bench", "--interface", "socketcan", "--channel", "vcan0", "--log", str(tmp_path / "b.blf")],
             ["plant", "--interface", "socketcan", "--channel", "vcan0"]]
    steps = "sudo ip link add dev vcan0 type vcan; sudo ip link set up vcan0"
    missing = ("no CAN interface vcan0 (sudo modprobe vcan): " if _af_can() else
               "this kernel has no SocketCAN (address family AF_CAN not supported): it needs the modules can-raw "
               "and vcan (sudo modprobe -a can-raw vcan; a kernel built without them cannot), then ")
    for argv, (code, out, err) in zip(argvs, cli_in_a_fresh_interpreter(argvs)):
        what = "bench bus" if argv[0] == "bench" else "plant bus"
        assert code == 2 and err.splitlines() == [
            f"shiftbench {argv[0]}: error: cannot open {what} (interface=socketcan, channel=vcan0): {missing}{steps}"], err


def test_busload_over_the_limit_exits_1(capsys):
    from shiftbench.dbc import group_loads
    from shiftbench.dbc.enums import SENSOR_KINDS
    assert main(["busload"]) == 0
    capsys.readouterr()
    # at 250 kbit/s every control set (with the engine controller's and the driver's frames) is over 20 %
    over = {kind: group_loads(kind, 250_000)["Control"] for kind in SENSOR_KINDS}
    assert all(load > 0.2 for load in over.values())
    assert main(["busload", "--bitrate", "250000"]) == 1
    out = capsys.readouterr().out
    for kind, load in over.items():
        assert f"busload: over the limit: the {kind} control set is {load * 100:.2f} % > 20 %" in out
    assert out.count("over the limit") == len(over)
    assert main(["busload", "--bitrate", "250000", "--sensors", "pulse-count"]) == 1
    assert capsys.readouterr().out.count("over the limit") == 1
    assert main(["busload", "--sensors", "pulse-count"]) == 0


@pytest.mark.parametrize("what", ["gzip", "asc", "blf"])
def test_stdin_that_is_not_candump_text_says_what_it_is(tmp_path, capsys, monkeypatch, what):
    log = tmp_path / "run.blf"
    simulate(Scenario(duration=0.6), log=log)
    data = log.read_bytes()
    if what == "asc":
        asc = tmp_path / "run.asc"
        with can.LogReader(str(log)) as reader, can.Logger(str(asc)) as writer:
            for msg in reader:
                writer.on_message_received(msg)
        data = asc.read_bytes()
    elif what == "gzip":
        data = gzip.compress(data)
    monkeypatch.setattr(sys, "stdin", io.TextIOWrapper(io.BufferedReader(io.BytesIO(data))))
    capsys.readouterr()
    assert main(["analyze", "-"]) == 2
    line = one_line(capsys, "shiftbench analyze: error: stdin: expected candump -L lines, got ")
    assert {"gzip": "gzip", "asc": "an ASC log", "blf": "a BLF file"}[what] in line


@pytest.mark.parametrize("suffix", [".asc", ".log", ".csv", ".trc", ".blf"])
@pytest.mark.parametrize("content", ["", "no log at all\n"])
def test_an_empty_or_plain_text_log_is_not_a_log_for_every_command(tmp_path, capsys, suffix, content):
    if suffix == ".blf" and content:
        content = "LOGG"   # a BLF signature and nothing else
    log = tmp_path / f"empty{suffix}"
    log.write_text(content)
    for command in (["analyze", str(log)], ["plot", str(log), "--signals", "a_v"],
                    ["export", str(log), "--to", "csv", "--out", str(tmp_path / "x.csv")]):
        assert main(command) == 2, command
        one_line(capsys, f"shiftbench {command[0]}: error: {log}: ")


def test_mf4_without_asammdf_names_the_extra(tmp_path):
    """A plain `pip install .` has no asammdf: every command that meets an MF4 says which extra to install."""
    (tmp_path / "run.mf4").write_bytes(b"MDF     4.10    ")
    argvs = [["simulate", "--duration", "1.2", "--log", f"{tmp_path}/x.mf4"],
             ["estimate", "--example", "5.2", "--log", f"{tmp_path}/x.mf4"],
             ["analyze", f"{tmp_path}/run.mf4"],
             ["bench", "--log", f"{tmp_path}/x.mf4"]]
    for argv, (code, out, err) in zip(argvs, cli_in_a_fresh_interpreter(argvs, "import sys; sys.modules['asammdf'] = None\n")):
        assert code == 2 and "pip install 'shiftbench[mf4]'" in err and "Traceback" not in err, (argv, err)
        assert len(err.strip().splitlines()) == 1, (argv, err)


def test_ctrl_c_during_bench_stops_everything_without_a_traceback(tmp_path):
    log = tmp_path / "bench.blf"
    proc = subprocess.Popen(CLI + ["bench", "--log", str(log), "--duration", "30", "--mode", "realtime"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 90
        partial = pathlib.Path(partial_name(log))   # the log's name while it is written
        while (not partial.exists() or partial.stat().st_size < 2000) and time.monotonic() < deadline:
            time.sleep(0.2)
        time.sleep(1.0)           # mid-run: the plant is cycling
        os.killpg(proc.pid, signal.SIGINT)   # what Ctrl-C in a terminal does: the whole process group
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130, out + err
    assert "Traceback" not in out + err and err.strip().splitlines()[-1] == "shiftbench bench: interrupted", err
    assert log.exists() and not partial.exists()   # a clean stop: the log of what ran is moved to its name


def test_plant_without_a_tcu_gives_up_after_its_timeout(hub):
    start = time.monotonic()
    proc = subprocess.run(CLI + ["plant", "--interface", "remote", "--channel", hub, "--timeout", "1"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 3, proc.stdout + proc.stderr
    assert "no TcuPressureCmd for cycle 0 within 1 s" in proc.stderr
    # it used to wait 30 s; start-up of the interpreter and its imports is the rest
    assert time.monotonic() - start < 25


def test_a_bench_started_by_hand_shifts_and_logs(hub, tmp_path, capsys):
    """The README's three-terminal recipe: hub, tcu --log, request, plant --log, then analyze the logs."""
    bus = ["--interface", "remote", "--channel", hub]
    tcu_log, plant_log = tmp_path / "tcu.blf", tmp_path / "plant.blf"
    tcu = Child("tcu", ["tcu", *bus, "--log", str(tcu_log), "--idle-exit", "1"])
    try:
        tcu.wait_for("^tcu: ready", 30)
        request = subprocess.run(CLI + ["request", *bus, "--gear", "2", "--at-cycle", "31"],
                                 capture_output=True, text=True, timeout=60)
        assert request.returncode == 0 and "request 1) sent" in request.stdout, request.stdout + request.stderr
        plant = subprocess.run(CLI + ["plant", *bus, "--log", str(plant_log), "--duration", "2.2"],
                               capture_output=True, text=True, timeout=120)
        assert plant.returncode == 0, plant.stdout + plant.stderr
        assert tcu.proc.wait(30) == 0    # --idle-exit: it stops by itself 1 s after the last plant cycle
    finally:
        tcu.stop()
    summary = tcu.last("tcu: ")
    cycles = Scenario(duration=2.2).timing(contract())[2]
    assert re.match(rf"tcu: {cycles + 1} cycles, .* 0 deadline misses", summary), summary
    for log in (plant_log, tcu_log):
        assert main(["analyze", str(log)]) == 0
        out = capsys.readouterr().out
        assert re.search(rf"{re.escape(str(log))}\s+1\s+0\.496", out), out


def test_the_tcu_idle_exit_waits_for_the_plant_to_start(hub):
    """--idle-exit counts from the last plant cycle, not from start-up."""
    tcu = Child("tcu", ["tcu", "--interface", "remote", "--channel", hub, "--idle-exit", "0.5"])
    try:
        tcu.wait_for("^tcu: ready", 30)
        time.sleep(2.0)
        assert tcu.proc.poll() is None   # no plant yet: still waiting
    finally:
        assert tcu.stop() == 0
    assert re.match(r"tcu: 0 cycles", tcu.last("tcu: ")), tcu.lines
