"""Real-time bench across processes, per transport and scheduling policy, with a CPU-burning load beside it.

Runs ``shiftbench bench --mode realtime`` for ``--cycles`` plant cycles (default 5,000: 80 s at 16 ms)
over each transport available here, once with normal scheduling (``--rt-priority 0``) and once with the
real-time policy (SCHED_FIFO, the default priorities: plant 20, bench/hub 18, TCU 15), while ``--burners``
processes (default 2) burn a CPU each beside it at normal priority; they are stopped at the end.  Prints one
JSON object per run, then a table:

* ``hub``: the python-can-remote hub the bench serves on 127.0.0.1;
* ``udp_multicast``: python-can's UDP multicast interface bound to loopback, inside a network namespace
  of its own with only loopback up (``unshare --net`` as root), so no datagram leaves the machine;
  skipped, with the reason, where no such namespace can be made;
* ``vcan``: SocketCAN ``vcan0``, where the kernel has it (skipped otherwise, with the reason).

Each run's numbers come from the nodes' own summary lines: the plant's missed commands (its deadline
misses, and of them those in cycles it overran itself: its sensor frames sent after the deadline, after a
stall) and cycle-start jitter, the TCU's rx->tx latency (last plant frame in -> command out), and the
TCU's longest gap in the plant's cycles; the load average is the machine's (1 min) at the end of the run.
Which process stalled, and whether it was the machine: a probe thread of this process sleeps 1 ms at a time
under SCHED_FIFO 30 (above every node) and reports its longest wake-up delay (``probe_max_ms``), and the
CPU time the hypervisor took from this VM during the run is read from /proc/stat (``steal_ms``, and
``steal_burst_ms``: the most taken from one CPU within 0.2 s).  A plant whose jitter max matches the
probe's was stalled with the whole machine; a stall of one process with a steal burst of the same length
and a quiet probe was a vCPU taken away from under it.

    python benchmarks/bench_realtime.py [--cycles 5000] [--transports hub,udp_multicast,vcan]
                                        [--policies normal,fifo] [--burners 2]
"""
from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import threading
import time

CLI = [sys.executable, "-m", "shiftbench.tools.cli"]
NETNS = "ip link set lo up && exec \"$@\""
PLANT = re.compile(r"^plant: (?P<cycles>\d+) cycles, .*?(?P<missed>\d+) deadline misses.*?"
                   r"cycle jitter p50/p99/max (?P<j50>[\d.]+)/(?P<j99>[\d.]+)/(?P<jmax>[\d.]+) ms", re.M)
OVERRUN = re.compile(r"^plant: .*?, (\d+) of them in cycles it overran", re.M)
FIRST_MISSED = re.compile(r"^plant: .*? deadline misses \(cycles ([\d, ]+)", re.M)
TCU = re.compile(r"^tcu: \d+ cycles, .*?rx->tx p50/p99/max (?P<l50>[\d.]+)/(?P<l99>[\d.]+)/(?P<lmax>[\d.]+) ms",
                 re.M)
TCU_GAP = re.compile(r"^tcu: no plant cycle for (\d+) ms", re.M)
POLICIES = {"normal": ["--rt-priority", "0"], "fifo": []}
BURN = "while True: pass"
PROBE_PRIORITY = 30


class Probe(threading.Thread):
    """A SCHED_FIFO thread that sleeps 1 ms at a time: the longest delay beyond it; and the VM's steal time,
    in all and the most taken from one CPU within 0.2 s (a vCPU the hypervisor descheduled: whatever ran on
    it, a process holding its interpreter lock among them, stalled meanwhile)."""

    def __init__(self):
        super().__init__(daemon=True)
        self.running, self.worst = True, 0.0
        self.steal0 = self.window = _steal()
        self.burst = 0
        self.start()

    def run(self):
        try:
            os.sched_setscheduler(threading.get_native_id(), os.SCHED_FIFO, os.sched_param(PROBE_PRIORITY))
        except OSError:   # no permission: the probe then measures what a normal task sees
            pass
        last = started = time.monotonic()
        while self.running:
            time.sleep(0.001)
            now = time.monotonic()
            self.worst = max(self.worst, now - last - 0.001)
            last = now
            if now - started >= 0.2:
                steal = _steal()
                self.burst = max([self.burst] + [b - a for a, b in zip(self.window, steal)])
                self.window, started = steal, now

    def stop(self):
        self.running = False
        self.join()
        tick = 1000 // os.sysconf("SC_CLK_TCK")
        return {"probe_max_ms": round(1e3 * self.worst, 2),
                "steal_ms": sum(b - a for a, b in zip(self.steal0, _steal())) * tick, "steal_burst_ms": self.burst * tick}


def _steal():
    """CPU ticks the hypervisor took from each CPU of this machine so far (/proc/stat)."""
    with open("/proc/stat") as fh:
        return [int(line.split()[8]) for line in fh if line.startswith("cpu") and line[3].isdigit()]


def available(transport):
    """None if the transport can be measured here, else why not."""
    if transport == "udp_multicast":
        if os.geteuid() != 0 or not shutil.which("unshare") or not shutil.which("ip"):
            return "needs root, unshare and ip for a network namespace of its own"
        if subprocess.run(["unshare", "--net", "true"], capture_output=True).returncode:
            return "unshare --net is not permitted here"
    if transport == "vcan" and not os.path.exists("/sys/class/net/vcan0"):
        return "no vcan0 (sudo modprobe -a can-raw vcan; sudo ip link add dev vcan0 type vcan; sudo ip link set up vcan0)"
    return None


def measure(transport, policy, cycles, loop_time=0.016):
    with tempfile.TemporaryDirectory() as folder:
        return _measure(transport, policy, cycles, loop_time, os.path.join(folder, "rt.blf"))


def _measure(transport, policy, cycles, loop_time, log):
    args = ["bench", "--mode", "realtime", "--duration", f"{cycles * loop_time:.6f}", "--log", log,
            "--timeout", str(cycles * loop_time + 120), *POLICIES[policy]]
    if transport == "udp_multicast":
        argv = ["unshare", "--net", "sh", "-c", NETNS, "sh", *CLI, *args, "--interface", "udp_multicast"]
    elif transport == "vcan":
        argv = [*CLI, *args, "--interface", "socketcan", "--channel", "vcan0"]
    else:
        argv = [*CLI, *args]
    probe = Probe()
    try:
        proc = subprocess.run(argv, capture_output=True, text=True, timeout=cycles * loop_time + 300)
    finally:
        machine = probe.stop()
    out = proc.stdout + proc.stderr
    load = os.getloadavg()[0]
    plant, tcu = PLANT.search(out), TCU.search(out)
    if plant is None or tcu is None:
        return {"transport": transport, "policy": policy, "error": out.strip().splitlines()[-3:], "load": load,
                **machine}
    return {"transport": transport, "policy": policy, "cycles": int(plant["cycles"]),
            "missed_cycles": int(plant["missed"]),
            "of_them_overrun": int(OVERRUN.search(out)[1]) if OVERRUN.search(out) else 0,
            "first_missed": [int(k) for k in re.findall(r"\d+", FIRST_MISSED.search(out)[1])]
            if FIRST_MISSED.search(out) else [],
            "jitter_ms": {k: float(plant[f"j{k}"]) for k in ("50", "99", "max")},
            "tcu_rx_tx_ms": {k: float(tcu[f"l{k}"]) for k in ("50", "99", "max")},
            "tcu_longest_gap_ms": max(map(int, TCU_GAP.findall(out)), default=0),
            "not_real_time": [line for line in out.splitlines() if "real-time scheduling not taken" in line],
            "tcu_lost": "TCU LOST" in out, "exit_code": proc.returncode, "load": load, **machine}


def table(results):
    lines = [f"{'transport':14s} {'policy':7s} {'missed':>12s} {'overrun':>7s} {'rx->tx p99':>10s} {'jitter max':>10s} "
             f"{'TCU gap':>8s} {'probe max':>10s} {'steal':>8s} {'burst':>7s} {'load':>5s}  note"]
    for r in results:
        head = f"{r['transport']:14s} {r.get('policy', '-'):7s}"
        if "skipped" in r:
            lines.append(f"{head} skipped: {r['skipped']}")
        elif "error" in r:
            lines.append(f"{head} failed: {' / '.join(r['error'])}")
        else:
            note = "TCU lost" if r["tcu_lost"] else ""
            lines.append(f"{head} {r['missed_cycles']:>5d} of {r['cycles']:<5d} {r['of_them_overrun']:>7d} "
                         f"{r['tcu_rx_tx_ms']['99']:>7.2f} ms "
                         f"{r['jitter_ms']['max']:>7.2f} ms {r['tcu_longest_gap_ms']:>5d} ms "
                         f"{r['probe_max_ms']:>7.2f} ms {r['steal_ms']:>5d} ms {r['steal_burst_ms']:>4d} ms "
                         f"{r['load']:>5.2f}  {note}")
    return "\n".join(lines)


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--cycles", type=int, default=5000)
    p.add_argument("--transports", default="hub,udp_multicast,vcan")
    p.add_argument("--policies", default="normal,fifo")
    p.add_argument("--burners", type=int, default=2, help="CPU-burning processes beside the bench (default: 2)")
    args = p.parse_args()
    burners = [subprocess.Popen([sys.executable, "-c", BURN]) for _ in range(args.burners)]
    results = []
    try:
        for transport in args.transports.split(","):
            why = available(transport)
            if why:
                results.append({"transport": transport, "skipped": why})
                print(json.dumps(results[-1]), flush=True)
                continue
            for policy in args.policies.split(","):
                results.append(measure(transport, policy, args.cycles))
                print(json.dumps(results[-1]), flush=True)
    finally:
        for burner in burners:
            burner.kill()
            burner.wait()
    print(json.dumps({"cycles": args.cycles, "burners": args.burners,
                      "missed_cycles": {f"{r['transport']}/{r['policy']}": r["missed_cycles"]
                                        for r in results if "missed_cycles" in r}}))
    print(table(results))


if __name__ == "__main__":
    main()
