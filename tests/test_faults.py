"""Nodes and processes under faults (issue 13): a killed bench, a dead TCU, a hub that goes away, frames
the TCU must not take for plant faults, a TCU whose frames are all rejected, udp_multicast in a namespace."""
import os
import pathlib
import re
import shutil
import signal
import socket
import subprocess
import sys
import time

import can
import pytest
from conftest import children_of, wait_until

from shiftbench.dbc import contract
from shiftbench.dbc.enums import DEFAULT_SENSOR_KIND, FaultFlag
from shiftbench.errors import PeerLost
from shiftbench.files import partial_name
from shiftbench.plant.node import CONSUMES as PLANT_CONSUMES
from shiftbench.plant.node import PlantNode
from shiftbench.port import Port
from shiftbench.tcu.node import TcuNode, consumed_frames
from shiftbench.tools.running.children import Child
from shiftbench.tools.running.lockstep import VirtualBuses, run_lockstep
from shiftbench.tools.logs.reading import read_log

C = contract()
PLANT_FRAME = C.sensor_frames(DEFAULT_SENSOR_KIND)[0]   # a frame of every plant cycle under the default sensors
CLI = [sys.executable, "-m", "shiftbench.tools.cli"]


def alive(pid):
    try:
        return open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def test_a_killed_bench_leaves_no_child_and_its_blf_up_to_the_last_second(tmp_path):
    log = tmp_path / "bench.blf"
    log.write_bytes(b"an earlier run's log")
    partial = pathlib.Path(partial_name(log))   # where the frames go until the bench stops
    bench = subprocess.Popen(CLI + ["bench", "--duration", "600", "--log", str(log)],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        # running: both nodes started, and the writer's flushes (once a second) have put ~1,000 frames on disk
        assert wait_until(lambda: len(children_of(bench.pid)) == 2 and partial.exists()
                          and partial.stat().st_size > 20_000)
        nodes = children_of(bench.pid)
        bench.send_signal(signal.SIGKILL)
        bench.wait(10)
    finally:
        if bench.poll() is None:
            bench.kill()
    assert wait_until(lambda: not any(alive(p) for p in nodes), 30), [p for p in nodes if alive(p)]
    assert log.read_bytes() == b"an earlier run's log"     # never replaced by an unfinished one
    decoded = read_log(partial)
    assert decoded.frames > 0 and decoded.damage.startswith("truncated")   # exit 3, what was written decoded
    # the loss window: what the last flush (every second) had not yet written
    assert PLANT_FRAME in decoded.messages                     # the run itself, not only the bench's first frames


def test_a_dead_tcu_is_reported_and_the_plants_exit_code_passed_on(tmp_path):
    log = tmp_path / "bench.blf"
    bench = subprocess.Popen(CLI + ["bench", "--duration", "600", "--log", str(log)], stdout=subprocess.PIPE,
                             stderr=subprocess.STDOUT, text=True)
    try:
        partial = pathlib.Path(partial_name(log))
        assert wait_until(lambda: len(children_of(bench.pid)) == 2 and partial.exists()
                          and partial.stat().st_size > 20_000)
        tcu = next(p for p in children_of(bench.pid) if " tcu " in open(f"/proc/{p}/cmdline").read().replace("\0", " "))
        os.kill(tcu, signal.SIGKILL)
        out, _ = bench.communicate(timeout=60)
    finally:
        if bench.poll() is None:
            bench.kill()
    assert bench.returncode == 3, out                    # the plant's code for a lost TCU
    assert "bench: tcu killed by SIGKILL while the plant runs" in out, out
    assert re.search(r"^shiftbench plant: error: plant: no TcuPressureCmd echoing cycle \d+ .*TCU silent", out, re.M)
    assert "bench: plant exited with code 3" in out and "Traceback" not in out


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_a_hub_that_goes_away_is_one_line_and_the_summary(tmp_path, mode):
    """Lockstep: each node says so in one line after its summary and exits 3.  Real time: the hub comes
    back on the same port within the nodes' --reconnect bound, both reconnect and count the gap."""
    port = free_port()
    hub = Child("hub", ["hub", "--port", str(port)])
    url = hub.wait_for(r"listening on (ws://\S+)", 30).group(1)
    # real time: the hub's restart (an interpreter start-up) may take seconds on a loaded machine
    node = ["--interface", "remote", "--channel", url, "--mode", mode] + \
        (["--reconnect", "60"] if mode == "realtime" else [])
    tcu = Child("tcu", ["tcu", *node, "--idle-exit", "3"])   # its idle clock stops while the hub is down
    plant = None
    try:
        tcu.wait_for("^tcu: ready", 30)
        plant = Child("plant", ["plant", *node, "--duration", "30" if mode == "lockstep" else "8"])
        plant.wait_for("^plant: ready", 30)
        time.sleep(1.0)                              # cycles are running
        hub.proc.send_signal(signal.SIGKILL)
        hub.proc.wait(10)
        if mode == "realtime":
            time.sleep(0.5)
            hub = Child("hub", ["hub", "--port", str(port)])
            hub.wait_for("listening on", 30)
        codes = {c.name: c.proc.wait(60) for c in (plant, tcu)}
    finally:
        for c in (plant, tcu, hub):
            if c is not None:
                c.stop()
    for c in (plant, tcu):
        text = "\n".join(c.lines)
        assert "Traceback" not in text, text
        if mode == "lockstep":
            assert codes[c.name] == 3, text
            summary = next(i for i, line in enumerate(c.lines) if re.match(rf"{c.name}: \d+ cycles", line))
            assert re.match(rf"shiftbench {c.name}: error: the bus failed", c.lines[summary + 1]), text
        else:
            assert re.search(rf"^{c.name}: \d+ cycles, .*transport lost and back 1x \(\d+ ms\)", text, re.M), text
    if mode == "realtime":
        cycles = round(8 / C.loop_time)
        assert f"plant: {cycles} cycles," in "\n".join(plant.lines)   # ran to the end across the gap


def test_the_bench_recorder_reconnects_after_a_hub_restart_and_the_log_counts_the_gap(tmp_path):
    """Real time over a hub of its own process: the nodes reconnect and so does the bench's recorder; its log
    goes on to the plant's last cycle, and its health has the gap (the BenchRecordingGap frame) and the plant
    cycles it could not record (it kept 6,050 of ~16,600 frames, and said nothing, before)."""
    from shiftbench.tools.logs.report import health_line
    port = free_port()
    hub = Child("hub", ["hub", "--port", str(port)])
    url = hub.wait_for(r"listening on (ws://\S+)", 30).group(1)
    log = tmp_path / "bench.blf"
    duration = 20.0   # the plant's clock runs on while the hub restarts (an interpreter start-up, seconds if loaded)
    bench = subprocess.Popen(CLI + ["bench", "--interface", "remote", "--channel", url, "--mode", "realtime",
                                    "--reconnect", "60", "--duration", str(duration), "--log", str(log)],
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    partial = pathlib.Path(partial_name(log))   # where the frames go until the bench stops
    try:
        assert wait_until(lambda: partial.exists() and partial.stat().st_size > 20_000, 120)   # cycles are recorded
        hub.proc.send_signal(signal.SIGKILL)
        hub.proc.wait(10)
        time.sleep(0.5)
        hub = Child("hub", ["hub", "--port", str(port)])
        hub.wait_for("listening on", 30)
        out, _ = bench.communicate(timeout=180)
    finally:
        if bench.poll() is None:
            bench.kill()
            bench.wait()
        hub.stop()
    assert "Traceback" not in out, out
    assert re.search(r"^bench: the bench bus is back after \d+ ms; recording again$", out, re.M), out
    assert re.search(r"^plant: \d+ cycles, .*transport lost and back 1x", out, re.M), out
    decoded = read_log(log)
    [gap] = decoded.health()["recording_gaps"]
    assert gap["ms"] > 0 and gap["cycles_not_recorded"] > 0, gap
    # recorded to the end: the plant's last cycle is in the log (sensor frames of the cycle after the last)
    cycles = round(duration / C.loop_time)
    recorded = decoded.messages["PlantPressures"]["PlantCycle"]
    assert recorded.max() == cycles, (recorded.max(), out)
    # the cycles the log lacks are those of the gap (the plant kept its clock without a bus meanwhile), and
    # at most those the plant itself did not send: its deadline misses, and what it held back while its own
    # transport was still down after the recorder was back (each unsent cycle is at least one unsent frame)
    plant_line = next(line for line in out.splitlines() if re.match(r"plant: \d+ cycles", line))
    own = int(re.search(r"(\d+) deadline misses", plant_line).group(1))
    unsent = re.search(r"(\d+) frames unsent", plant_line)
    own += int(unsent.group(1)) if unsent else 0
    assert gap["cycles_not_recorded"] <= decoded.missed_cycles <= gap["cycles_not_recorded"] + own, \
        (decoded.missed_cycles, gap, plant_line)
    said = (f"recorder off the bus and back 1x ({gap['ms']} ms), {gap['cycles_not_recorded']} plant cycles not "
            f"recorded")
    assert f"bench: {said}" in out and said in health_line("bench.blf", decoded.health()), out


def tcu_bench(extra_frames):
    """Run a plant and TCU in lockstep for 20 cycles; ``extra_frames(k)`` frames are sent to the TCU after
    cycle k.  Returns the FaultFlags of each TCU cycle."""
    faults = []
    with VirtualBuses("faults") as buses:
        plant = PlantNode(Port(buses.bus(), PLANT_CONSUMES), truth=False)
        tcu = TcuNode(Port(buses.bus(), consumed_frames("direct")), estimator="direct", log=lambda *_: None)
        intruder = buses.bus()

        def after():
            for msg in extra_frames(plant.cycle):
                intruder.send(msg)
            faults.append(FaultFlag(tcu._faults))
        run_lockstep(plant, [tcu], 20, after)
    return faults


def test_frames_of_other_ids_are_no_plant_frame_fault():
    pulses = C.spec(PLANT_FRAME)
    unknown = [can.Message(arbitration_id=0x7E8, data=bytes(8), is_extended_id=False)] * 50   # a flood
    other = [can.Message(arbitration_id=C.spec("TruthSpeeds1").frame_id, data=bytes(8), is_extended_id=False)]
    extended = [can.Message(arbitration_id=pulses.frame_id, data=bytes(8), is_extended_id=True)]
    faults = tcu_bench(lambda k: unknown + other + extended if 5 <= k < 10 else [])
    assert all(not f & FaultFlag.plant_frame() for f in faults), faults


def test_a_wrong_length_plant_frame_is_invalid_not_an_e2e_error_and_clears():
    pulses = C.spec(PLANT_FRAME)
    short = can.Message(arbitration_id=pulses.frame_id, data=bytes(pulses.length - 2), is_extended_id=False)
    faults = tcu_bench(lambda k: [short] if k == 8 else [])
    flagged = [k for k, f in enumerate(faults) if f & FaultFlag.PlantFrameInvalid]
    assert len(flagged) == 1 and flagged[0] in (8, 9), faults   # the cycle that saw it, and only that one
    assert all(not f & FaultFlag.PlantFrameE2E for f in faults)


def test_a_tcu_whose_commands_are_all_rejected_is_not_called_silent():
    """A stuck alive counter: the first command is taken, every later one is a repetition (E2E REPEATED)."""
    with VirtualBuses("stuck") as buses:
        plant = PlantNode(Port(buses.bus(), PLANT_CONSUMES), truth=False)
        tcu = Port(buses.bus(), ())
        for echo in (0, 1, 1, 1):
            tcu.sender.counters["TcuPressureCmd"] = 3       # never advances
            tcu.send("TcuPressureCmd", {"P_d1": 250.0, "P_d2": 0.0, "ActivePair": 1, "CycleEcho": echo})
        with pytest.raises(PeerLost) as err:
            plant.run_lockstep(5, timeout=0.3)
    assert ("no TcuPressureCmd echoing cycle 1 within 0.3 s (the TCU is sending, but its TcuPressureCmd frames "
            "are rejected (3 e2e_repeated)") in str(err.value)


def netns_available():
    if not sys.platform.startswith("linux") or os.geteuid() != 0 or shutil.which("unshare") is None \
            or shutil.which("ip") is None:
        return False
    return subprocess.run(["unshare", "--net", "true"], capture_output=True).returncode == 0


#: a network namespace with nothing but loopback (as the host's: no multicast flag, no route): no datagram leaves
NETNS = "ip link set lo up && exec \"$@\""
#: ... and a veth pair standing for the LAN, the default route through it (where python-can joins a group)
WITH_LAN = ("ip link set lo up && ip link add lan0 type veth peer name lan1 && ip link set lan0 up && "
            "ip link set lan1 up && ip addr add 10.99.0.1/24 dev lan0 && ip route add default via 10.99.0.2 && "
            "exec \"$@\"")


def in_loopback_namespace(argv, setup=NETNS, **kwargs):
    return subprocess.run(["unshare", "--net", "sh", "-c", setup, "sh", *argv], **kwargs)


_MEMBERSHIPS = r"""
import can, json, socket
from shiftbench.tools.running.canbus import open_bus

def joined():
    # /proc/net/igmp: per interface, the groups joined (little-endian hex); 239.74.163.2 is 02A34AEF
    out, device = {}, None
    for line in open("/proc/net/igmp").read().splitlines()[1:]:
        if not line.startswith((" ", "\t")):
            device = line.split()[1]
        elif "02A34AEF" in line:
            out[device] = True
    return sorted(out)

a, b = (open_bus({"interface": "udp_multicast"}) for _ in range(2))
a.send(can.Message(arbitration_id=0x123, data=bytes(8), is_extended_id=False))
doc = {"heard": b.recv(5.0) is not None, "joined": joined(), "info": a.channel_info,
       "bound": a._multicast._socket.getsockopt(socket.SOL_SOCKET, socket.SO_BINDTODEVICE, 16).rstrip(b"\0").decode()}
a.shutdown(); b.shutdown()
lan = open_bus({"interface": "udp_multicast", "multicast_interface": "lan0"})
doc["lan"] = joined()
lan.shutdown()
print(json.dumps(doc))
"""


@pytest.mark.skipif(not netns_available(), reason="needs root and unshare --net (a network namespace of its own keeps "
                                                  "multicast on this machine)")
def test_udp_multicast_is_bound_and_joined_on_loopback_not_where_the_default_route_goes():
    """python-can binds on every interface and joins its group on the default route's (the LAN: frames leave
    with TTL 1); shiftbench's udp_multicast bus is bound to loopback and joins there, unless
    ``multicast_interface`` names another."""
    import json
    proc = in_loopback_namespace([sys.executable, "-c", _MEMBERSHIPS], WITH_LAN, capture_output=True, text=True,
                                 timeout=60)
    if "lan0" not in proc.stdout and "veth" in proc.stderr.lower():
        pytest.skip(f"no veth pair in a network namespace here: {proc.stderr.strip()}")
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert doc == {"heard": True, "joined": ["lo"], "bound": "lo", "info": "udp_multicast 239.74.163.2 on lo",
                   "lan": ["lan0"]}


def test_a_bench_hands_the_multicast_interface_to_its_nodes():
    from shiftbench.tools.running.canbus import bus_argv
    assert bus_argv({"interface": "udp_multicast", "multicast_interface": "lan0"}) == [
        "--interface", "udp_multicast", "--bus-kwargs", "multicast_interface=lan0"]


@pytest.mark.skipif(not netns_available(), reason="needs root and unshare --net (a loopback-only network namespace "
                                                  "keeps multicast on this machine)")
def test_a_realtime_bench_over_udp_multicast_runs_and_shifts(tmp_path):
    log = tmp_path / "udp.blf"
    proc = in_loopback_namespace(CLI + ["bench", "--interface", "udp_multicast", "--mode", "realtime",
                                        "--duration", "3.4", "--log", str(log)],
                                 capture_output=True, text=True, timeout=120)
    out = proc.stdout + proc.stderr
    assert "Traceback" not in out
    cycles = round(3.4 / C.loop_time)
    assert f"plant: {cycles} cycles," in out, out          # ran to the end on the clock
    tcu = re.search(r"^tcu: (\d+) cycles, (\d+) frames sent, (\d+) received", out, re.M)
    plant = re.search(r"^plant: \d+ cycles, (\d+) frames sent, (\d+) received", out, re.M)
    # every node hears the others' frames and none of its own (udp_multicast loops them back)
    assert int(tcu.group(3)) <= int(plant.group(1)) + 40 and int(plant.group(2)) <= int(tcu.group(2)), out
    decoded = read_log(log)
    assert decoded.frames > 0 and decoded.damage is None
    assert proc.returncode in (0, 3), out                  # 3 when load made the plant lose the TCU
    assert re.search(r"^  shift_time_s +\d", out, re.M), out   # the shift completed and was analysed


def test_stopping_a_hub_shuts_down_the_bus_of_every_session_still_open():
    """A bench stopped by Ctrl-C stops its hub with clients still connected: their sessions' virtual
    buses must be shut down then, not left to the garbage collector ("VirtualBus was not properly
    shut down" on the bench's last line)."""
    import can
    from shiftbench.tools.running.hub import start_hub, stop_hub
    server = start_hub(port=0, channel="test-stop-hub")
    client = can.Bus(interface="remote", channel=server.url)
    try:
        deadline = time.monotonic() + 30
        while not server.clients and time.monotonic() < deadline:
            time.sleep(0.01)
        sessions = list(server.clients)
        assert len(sessions) == 1
        stop_hub(server)
        assert all(s.bus._is_shutdown for s in sessions)
    finally:
        client.shutdown()


def test_a_client_killed_while_frames_reach_it_leaves_no_bus_on_the_hub():
    """A client that vanishes while the hub forwards it frames ends the session's sender thread with an
    OSError before python-can-remote shuts the session's virtual bus down: the bus stayed on the hub's
    channel, queueing every frame for no reader (memory of a long-running hub), and was "not properly
    shut down" at exit.  Killed three times under a flood: every session's bus is shut down as soon as
    the session ends, with the hub still running."""
    import threading
    from shiftbench.tools.running.hub import start_hub, stop_hub
    server = start_hub(port=0, channel="test-killed-client")
    sender = can.Bus(interface="remote", channel=server.url)
    deadline = time.monotonic() + 30   # the hub lists a session a moment after answering its bus request:
    while not server.clients and time.monotonic() < deadline:   # the sender's first, or a client's looks like two
        time.sleep(0.01)
    assert len(server.clients) == 1
    flooding = threading.Event()
    flooding.set()

    def flood():
        while flooding.is_set():
            sender.send(can.Message(arbitration_id=0x123, data=bytes(8)))
            time.sleep(0.0005)

    flooder = threading.Thread(target=flood, daemon=True)
    flooder.start()
    ended = []
    try:
        for _ in range(3):
            before = list(server.clients)
            client = subprocess.Popen([sys.executable, "-c",
                                       "import can, sys\n"
                                       f"bus = can.Bus(interface='remote', channel='{server.url}')\n"
                                       "print('ready', flush=True)\n"
                                       "while True: bus.recv(0.1)\n"],
                                      stdout=subprocess.PIPE, text=True)
            try:
                assert client.stdout.readline().strip() == "ready"
                deadline = time.monotonic() + 30     # the hub lists a session after answering its bus request
                while not [s for s in server.clients if s not in before] and time.monotonic() < deadline:
                    time.sleep(0.01)
                session, = [s for s in server.clients if s not in before]
                time.sleep(0.2)                   # frames are being forwarded to it
            finally:
                client.kill()
                client.wait(30)
            deadline = time.monotonic() + 30
            while session in server.clients and time.monotonic() < deadline:
                time.sleep(0.01)
            assert session not in server.clients
            ended.append(session)
        assert [s.bus._is_shutdown for s in ended] == [True, True, True]
    finally:
        flooding.clear()
        flooder.join(10)
        sender.shutdown()
        stop_hub(server)
