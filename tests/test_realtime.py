"""Real-time scheduling of a bench's processes (issue 20): SCHED_FIFO on every thread with locked memory, off
with --rt-priority 0, one line and a working run where the policy is not permitted or throttling is off.

How many cycles a loaded machine misses with and without the policy is the benchmark's number
(benchmarks/bench_realtime.py), never a test's.
"""
import os
import pathlib
import re
import resource
import shutil
import signal
import subprocess
import sys

import pytest
from conftest import children_of, wait_until

from shiftbench.dbc import contract
from shiftbench.files import partial_name
from shiftbench.tools.running.noderun import RT_PRIORITY

CLI = [sys.executable, "-m", "shiftbench.tools.cli"]
LINUX_ROOT = sys.platform.startswith("linux") and os.geteuid() == 0
needs_root = pytest.mark.skipif(not LINUX_ROOT, reason="SCHED_FIFO and mlockall need root (CAP_SYS_NICE, CAP_IPC_LOCK)")


def threads(pid):
    """(policy, real-time priority) of each thread of process ``pid`` (/proc/PID/task/TID/stat fields 41, 40)."""
    out = []
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            fields = open(f"/proc/{pid}/task/{tid}/stat").read().rsplit(")", 1)[1].split()
        except OSError:   # a thread that ended meanwhile
            continue
        out.append((int(fields[38]), int(fields[37])))
    return out


def memory_kb(pid):
    """VmSize and VmLck of process ``pid`` in kB."""
    out = {}
    for line in open(f"/proc/{pid}/status"):
        key, value = line.split(":", 1)
        if key in ("VmSize", "VmLck"):
            out[key] = int(value.split()[0])
    return out


def hub_sessions(port):
    """Connections the hub on 127.0.0.1:``port`` has accepted and holds (its side, /proc/net/tcp)."""
    established = "01"
    rows = [line.split() for line in open("/proc/net/tcp").read().splitlines()[1:]]
    return sum(1 for r in rows if r[1] == f"0100007F:{port:04X}" and r[3] == established)


def node_of(pid):
    words = open(f"/proc/{pid}/cmdline").read().split("\0")
    return next(w for w in words if w in ("plant", "tcu"))


@needs_root
@pytest.mark.parametrize("priority", [None, "0"])
def test_every_thread_of_a_real_time_bench_is_sched_fifo_at_its_priority_with_its_memory_locked(tmp_path, priority):
    """Plant 20, TCU 15, the bench's process (the hub's threads, the recorder) 18, the threads started before
    the policy (the hub's, a transport's) too; ``--rt-priority 0``: every thread of the three normal, nothing
    locked."""
    log = tmp_path / "rt.blf"
    partial = pathlib.Path(partial_name(log))   # where the frames go until the bench stops
    bench = subprocess.Popen(CLI + ["bench", "--mode", "realtime", "--duration", "120", "--log", str(log)]
                             + (["--rt-priority", priority] if priority else []),
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        # the plant cycles and the bench records (its loop, which starts after the bench's own policy)
        assert wait_until(lambda: len(children_of(bench.pid)) == 2 and partial.exists()
                          and partial.stat().st_size > 20_000, 120)
        processes = {node_of(pid): pid for pid in children_of(bench.pid)} | {"bench": bench.pid}
        seen = {name: (threads(pid), memory_kb(pid)) for name, pid in processes.items()}
        hub_port = int(re.search(r"ws://127\.0\.0\.1:(\d+)/", open(f"/proc/{processes['tcu']}/cmdline").read())[1])
        sessions = hub_sessions(hub_port)
    finally:
        bench.send_signal(signal.SIGINT)
        out, _ = bench.communicate(timeout=60)
    assert "Traceback" not in out, out
    for name, (each, memory) in seen.items():
        if priority == "0":
            assert each and all(t == (os.SCHED_OTHER, 0) for t in each), (name, each)
            assert memory["VmLck"] == 0, (name, memory)
        else:
            assert len(each) >= 2 and all(t == (os.SCHED_FIFO, RT_PRIORITY[name]) for t in each), (name, each)
            # all of it but the kernel's own mappings (vvar, vdso: tens of kB) is locked
            assert memory["VmLck"] >= memory["VmSize"] - 1024, (name, memory)
    assert len(seen["bench"][0]) >= 5   # the hub's threads: its server's, two per client (TCU, plant)
    # the bench records from the hub's channel in its own process, not as a client of its own hub
    assert sessions == 2, sessions


def go_realtime_in(preamble, priority=5, wrapper=()):
    """Run noderun.go_realtime(priority) in a fresh interpreter (after ``preamble``): (taken, policy, VmLck kB,
    what it printed on stderr)."""
    code = (f"{preamble}\nimport os\nfrom shiftbench.tools.running import noderun\n"
            f"taken = noderun.go_realtime({priority}, 'node')\n"
            "lock = next(int(l.split()[1]) for l in open('/proc/self/status') if l.startswith('VmLck'))\n"
            "print(taken, os.sched_getscheduler(0), lock)")
    proc = subprocess.run([*wrapper, sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    taken, policy, lock = proc.stdout.split()
    return taken == "True", int(policy), int(lock), proc.stderr


@needs_root
def test_with_the_kernels_rt_throttling_off_a_node_says_so_and_runs_with_normal_scheduling(tmp_path):
    """A busy loop under SCHED_FIFO without throttling would keep a CPU from every other task: refused."""
    runtime = tmp_path / "sched_rt_runtime_us"
    runtime.write_text("-1\n")
    taken, policy, lock, err = go_realtime_in(f"from shiftbench.tools.running import noderun\n"
                                              f"noderun.RT_RUNTIME = {str(runtime)!r}")
    assert (taken, policy, lock) == (False, os.SCHED_OTHER, 0)
    assert err.splitlines() == [f"node: real-time scheduling not taken (the kernel's real-time throttling is off "
                                f"({runtime} = -1), so a node in a busy loop would keep a CPU from every other "
                                f"task): running with normal scheduling"]


@pytest.mark.skipif(not LINUX_ROOT or shutil.which("setpriv") is None, reason="needs root and setpriv (util-linux) "
                                                                               "to drop capabilities")
def test_without_cap_ipc_lock_the_policy_is_taken_and_one_line_says_memory_is_not_locked():
    taken, policy, lock, err = go_realtime_in("", wrapper=("setpriv", "--bounding-set=-ipc_lock", "--"))
    assert (taken, policy, lock) == (True, os.SCHED_FIFO, 0)
    [line] = err.splitlines()
    assert line.startswith("node: SCHED_FIFO priority 5, memory not locked (mlockall: Cannot allocate memory; "), line


@pytest.mark.skipif(not LINUX_ROOT or shutil.which("setpriv") is None, reason="needs root and setpriv (util-linux) "
                                                                               "to drop capabilities")
def test_a_real_time_bench_without_the_permission_says_so_once_per_process_and_runs(tmp_path):
    """No CAP_SYS_NICE (RLIMIT_RTPRIO is 0 here): each of plant, TCU and bench says it in one line, the run
    goes on with normal scheduling (whether a loaded machine then loses the TCU is the benchmark's matter)."""
    duration = 2.4
    proc = subprocess.run(["setpriv", "--bounding-set=-sys_nice,-ipc_lock", "--", *CLI, "bench", "--mode", "realtime",
                           "--duration", str(duration), "--log", str(tmp_path / "rt.blf")],
                          capture_output=True, text=True, timeout=180)
    out = proc.stdout + proc.stderr
    assert "Traceback" not in out, out
    rtprio = resource.getrlimit(resource.RLIMIT_RTPRIO)[0]
    for who in ("plant", "tcu", "bench"):
        lines = [line for line in out.splitlines() if line.startswith(f"{who}: real-time scheduling not taken")]
        assert lines == [f"{who}: real-time scheduling not taken (SCHED_FIFO priority {RT_PRIORITY[who]}: Operation "
                         f"not permitted; it needs root, CAP_SYS_NICE or RLIMIT_RTPRIO >= {RT_PRIORITY[who]} "
                         f"(ulimit -r: {rtprio})): running with normal scheduling"], out
    cycles = round(duration / contract().loop_time)
    assert re.search(rf"^plant: {cycles} cycles, ", out, re.M), out     # ran to the end on the clock
    assert proc.returncode in (0, 3), out


# ------------------------------------------------------------------- loops that sleep in every cycle
def test_a_tcu_missing_a_frame_it_has_no_value_for_waits_for_frames_and_does_not_spin():
    """The first cycle with a plant frame lost: nothing stands in for it, so the cycle cannot be answered.
    Each pass of the TCU's loop then waits for frames (one loop time), never polls in a busy loop (which,
    under SCHED_FIFO, would keep a CPU until the next frame)."""
    import argparse
    import time

    import can

    from shiftbench.plant.node import CONSUMES as PLANT_CONSUMES
    from shiftbench.plant.node import PlantNode
    from shiftbench.port import Port
    from shiftbench.tcu.node import TcuNode, consumed_frames
    from shiftbench.tools.faults.layer import FaultBus, FaultLayer, FaultPlan
    from shiftbench.tools.subcommands.tcu import serve
    c = contract()
    lost = c.sensor_frames("edge-time")[1]
    plan = FaultPlan.from_mapping({"seed": 1, "lost": {"kind": "drop", "message": lost}})
    channel = f"spin-{os.getpid()}"
    plant_bus = FaultBus(can.Bus(interface="virtual", channel=channel), FaultLayer(plan, "PLANT", c, c.loop_time))
    tcu_bus = can.Bus(interface="virtual", channel=channel)
    try:
        plant = PlantNode(Port(plant_bus, PLANT_CONSUMES), truth=False)
        tcu = TcuNode(Port(tcu_bus, consumed_frames("direct")), estimator="direct", log=lambda *_: None,
                      partial_wait=0.25 * c.loop_time)
        plant.start()                     # cycle 0 without one of its frames
        passes = 10
        calls = iter(range(passes + 1))
        start = time.monotonic()
        serve(tcu, argparse.Namespace(idle_exit=None), lambda: next(calls) == passes)
        elapsed = time.monotonic() - start
    finally:
        plant_bus.shutdown()
        tcu_bus.shutdown()
    assert tcu.summary.cycles == 0
    # a wait never ends early: every pass but the first (which waited a quarter cycle) waited one loop time
    assert elapsed >= (passes - 1) * c.loop_time, elapsed


def test_a_flood_of_frames_it_rejects_does_not_hold_a_receive_past_its_timeout():
    """A babbling node (or any flood of frames a node rejects) must not keep a real-time cycle from its
    deadline: the receive ends when its timeout has run out, with the rest of the flood still queued."""
    import can

    from shiftbench.port import Port
    channel = f"flood-{os.getpid()}"
    node_bus, flooder = (can.Bus(interface="virtual", channel=channel) for _ in range(2))
    try:
        port = Port(node_bus, ("TcuPressureCmd",))
        for _ in range(20_000):
            flooder.send(can.Message(arbitration_id=0x000, data=bytes(8), is_extended_id=False))
        assert port.recv(0.01) is None
        assert node_bus.recv(0) is not None      # not all of it was read
    finally:
        node_bus.shutdown()
        flooder.shutdown()


@needs_root
def test_a_node_stuck_in_a_busy_loop_goes_back_to_normal_scheduling_after_a_second():
    """RLIMIT_RTTIME: a second of CPU under SCHED_FIFO without sleeping is a busy loop, not a cycle; the
    process gives its CPUs back (normal scheduling) and says so in one line."""
    from shiftbench.tools.running.noderun import RT_TIME_LIMIT
    code = ("import os, time\nfrom shiftbench.tools.running.noderun import go_realtime\n"
            "assert go_realtime(5, 'node')\n"
            "start = time.thread_time()\n"
            "while os.sched_getscheduler(0) == os.SCHED_FIFO and time.thread_time() - start < 10: pass\n"
            "print(os.sched_getscheduler(0), time.thread_time() - start)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    policy, busy = proc.stdout.split()
    assert int(policy) == os.SCHED_OTHER
    # demoted at the soft limit (counted from the policy's start: go_realtime's own mlockall is in it), never
    # killed at the hard one
    assert RT_TIME_LIMIT[0] / 1e6 - 0.2 <= float(busy) < RT_TIME_LIMIT[1] / 1e6, busy
    assert proc.stderr.splitlines() == ["node: a thread ran 1 s under SCHED_FIFO priority 5 without sleeping "
                                        "(a busy loop): back to normal scheduling"]


def test_a_gap_in_the_plants_cycles_is_measured_between_the_cycles_the_tcu_answered():
    """One gap, one deadline miss, its length from the last cycle answered before it: it was measured from
    the last pass of the TCU's loop, which lasts as long as frames keep coming (a 100 ms stall of the
    machine was reported as "no plant cycle for 23991 ms")."""
    import time

    import can

    from shiftbench.plant.node import CONSUMES as PLANT_CONSUMES
    from shiftbench.plant.node import PlantNode
    from shiftbench.port import Port
    from shiftbench.tcu.node import TcuNode, consumed_frames
    c = contract()
    channel = f"gap-{os.getpid()}"
    plant_bus, tcu_bus = (can.Bus(interface="virtual", channel=channel) for _ in range(2))
    said = []
    try:
        plant = PlantNode(Port(plant_bus, PLANT_CONSUMES), truth=False)
        tcu = TcuNode(Port(tcu_bus, consumed_frames("direct")), estimator="direct", log=said.append,
                      gap_after=3 * c.loop_time)
        plant.start()
        assert tcu.service(0.5) == 1
        time.sleep(0.1)                    # the plant silent for 6 cycles
        for _ in range(300):               # then 300 cycles at once: the TCU's loop takes them in one pass
            plant.integrate(250.0, 0.0)
        assert tcu.service(0.0) == 300
    finally:
        plant_bus.shutdown()
        tcu_bus.shutdown()
    [line] = said
    gap = float(re.fullmatch(r"tcu: no plant cycle for (\d+) ms before cycle 1", line)[1])
    assert gap >= 100 and tcu.summary.deadline_misses == 1, (line, tcu.summary.deadline_misses)


def test_cycles_the_plant_overran_itself_are_not_the_tcus_misses():
    """A plant that cannot keep its clock (here a 10 µs cycle: one pass of its Python code alone takes longer) sends
    each cycle's sensor frames after that cycle's deadline: no TCU could answer in time.  Those misses are the
    plant's (overrun_misses) and never flag the TCU as lost; a 100 ms stall of the machine made the plant
    run through ~6 such cycles and blame the TCU ("TCU lost ... TCU silent", exit code 3)."""
    import can

    from shiftbench.plant.node import CONSUMES as PLANT_CONSUMES
    from shiftbench.plant.node import PlantNode
    from shiftbench.port import Port
    bus = can.Bus(interface="virtual", channel=f"overrun-{os.getpid()}")
    lost = []
    try:
        plant = PlantNode(Port(bus, PLANT_CONSUMES), truth=False, loop_time=1e-5)
        summary = plant.run_realtime(50, on_lost=lambda cycle, why: lost.append(cycle))
    finally:
        bus.shutdown()
    assert summary.missed_commands == 50                 # no TCU on this bus
    # every cycle but the first (its frames went out at the start of the clock) was overrun
    assert summary.overrun_misses == 49 and not summary.tcu_lost and not lost, summary
    assert "49 of them in cycles it overran (sensor frames sent after the deadline)" in summary.line()
