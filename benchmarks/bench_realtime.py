"""Real-time bench across processes, per transport: missed cycles and latency percentiles over N cycles.

Runs ``shiftbench bench --mode realtime`` for ``--cycles`` plant cycles (default 5,000: 80 s at 16 ms)
over each transport available here and prints one JSON object per transport and a summary:

* ``hub``: the python-can-remote hub the bench serves on 127.0.0.1;
* ``udp_multicast``: python-can's UDP multicast interface, inside a network namespace that has only
  loopback (``unshare --net`` as root, the group routed to ``lo``), so no datagram leaves the machine;
  skipped, with the reason, where no such namespace can be made;
* ``vcan``: SocketCAN ``vcan0``, where the kernel has it (skipped otherwise).

Each transport's numbers come from the nodes' own summary lines: the plant's missed commands and
cycle-start jitter, the TCU's rx->tx latency.  The ratio against the hub in the same run is the
comparison (absolute numbers move with the machine's load).

    python benchmarks/bench_realtime.py [--cycles 5000] [--transports hub,udp_multicast,vcan]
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

CLI = [sys.executable, "-m", "shiftbench.tools.cli"]
NETNS = "ip link set lo up && ip link set lo multicast on && ip route add 239.0.0.0/8 dev lo && exec \"$@\""
PLANT = re.compile(r"^plant: (?P<cycles>\d+) cycles, .*?(?P<missed>\d+) deadline misses.*?"
                   r"cycle jitter p50/p99/max (?P<j50>[\d.]+)/(?P<j99>[\d.]+)/(?P<jmax>[\d.]+) ms", re.M)
TCU = re.compile(r"^tcu: \d+ cycles, .*?rx->tx p50/p99/max (?P<l50>[\d.]+)/(?P<l99>[\d.]+)/(?P<lmax>[\d.]+) ms",
                 re.M)


def available(transport):
    """None if the transport can be measured here, else why not."""
    if transport == "udp_multicast":
        if os.geteuid() != 0 or not shutil.which("unshare") or not shutil.which("ip"):
            return "needs root, unshare and ip for a loopback-only network namespace"
        if subprocess.run(["unshare", "--net", "true"], capture_output=True).returncode:
            return "unshare --net is not permitted here"
    if transport == "vcan" and not os.path.exists("/sys/class/net/vcan0"):
        return "no vcan0 (sudo ip link add dev vcan0 type vcan && sudo ip link set up vcan0)"
    return None


def measure(transport, cycles, loop_time=0.016):
    log = os.path.join(tempfile.mkdtemp(), f"{transport}.blf")
    args = ["bench", "--mode", "realtime", "--duration", f"{cycles * loop_time:.6f}", "--log", log,
            "--timeout", str(cycles * loop_time + 120)]
    if transport == "udp_multicast":
        argv = ["unshare", "--net", "sh", "-c", NETNS, "sh", *CLI, *args, "--interface", "udp_multicast"]
    elif transport == "vcan":
        argv = [*CLI, *args, "--interface", "socketcan", "--channel", "vcan0"]
    else:
        argv = [*CLI, *args]
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=cycles * loop_time + 300)
    out = proc.stdout + proc.stderr
    plant, tcu = PLANT.search(out), TCU.search(out)
    if plant is None or tcu is None:
        return {"transport": transport, "error": out.strip().splitlines()[-3:]}
    return {"transport": transport, "cycles": int(plant["cycles"]), "missed_cycles": int(plant["missed"]),
            "jitter_ms": {k: float(plant[f"j{k}"]) for k in ("50", "99", "max")},
            "tcu_rx_tx_ms": {k: float(tcu[f"l{k}"]) for k in ("50", "99", "max")},
            "tcu_lost": "TCU LOST" in out, "exit_code": proc.returncode}


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--cycles", type=int, default=5000)
    p.add_argument("--transports", default="hub,udp_multicast,vcan")
    args = p.parse_args()
    results = []
    for transport in args.transports.split(","):
        why = available(transport)
        result = {"transport": transport, "skipped": why} if why else measure(transport, args.cycles)
        print(json.dumps(result), flush=True)
        results.append(result)
    hub = next((r for r in results if r["transport"] == "hub" and "missed_cycles" in r), None)
    summary = {r["transport"]: r.get("missed_cycles") for r in results}
    if hub:
        summary["tcu_rx_tx_p99_vs_hub"] = {r["transport"]: r["tcu_rx_tx_ms"]["99"] / hub["tcu_rx_tx_ms"]["99"]
                                           for r in results if "tcu_rx_tx_ms" in r and hub["tcu_rx_tx_ms"]["99"]}
    print(json.dumps({"missed_cycles": summary, "cycles": args.cycles}))


if __name__ == "__main__":
    main()
