"""The TCU's 16 ms cycle with a UDS tester polling it: compute time and rx->tx latency, with and without.

Runs a real-time bench of processes on a hub of its own (``shiftbench hub``, ``tcu --mode realtime``,
``plant --mode realtime`` for ``--duration`` s with a 1-2 upshift requested at 0.5 s), ``--repeats`` times
without a tester and as often with one: a thread of this process with udsoncan's client over can-isotp on
the hub that reads six identifiers (gear, shift phase, two speeds, two pressures: a 29-byte multi-frame
response) every ``--poll`` s (default 0.01).  The runs alternate, so that the machine's load falls on both
alike.  The numbers are the TCU's own summary line (compute = strategy + estimator per cycle; rx->tx =
last plant frame in -> command out) and the tester's requests, failures and response time.  Prints one JSON
object per run, then the medians and the ratios with/without.

    python benchmarks/bench_diag.py [--duration 30] [--repeats 2] [--poll 0.01]
"""
from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import threading
import time

import can

from shiftbench.dbc.diagnostics import identifiers
from shiftbench.tools.running.children import Child
from shiftbench.tools.running.tester import open_tester

TCU = re.compile(r"^tcu: (?P<cycles>\d+) cycles, .*?compute p50/p99/max (?P<c50>[\d.]+)/(?P<c99>[\d.]+)/"
                 r"(?P<cmax>[\d.]+) ms, rx->tx p50/p99/max (?P<l50>[\d.]+)/(?P<l99>[\d.]+)/(?P<lmax>[\d.]+) ms")
POLLED = ("Gear", "ShiftPhase", "InputShaftSpeed", "OutputShaftSpeed", "PressureC1", "PressureC2")


class Tester(threading.Thread):
    """Reads POLLED every ``poll`` s until stopped; counts requests, failures and response times."""

    def __init__(self, url, poll):
        super().__init__(daemon=True)
        self.url, self.poll, self.running = url, poll, True
        self.requests, self.failures, self.times = 0, 0, []
        self.start()

    def run(self):
        ids = identifiers()
        dids = [ids.by_name(n).id for n in POLLED]
        bus = can.Bus(interface="remote", channel=self.url,
                      can_filters=[{"can_id": ids.response, "can_mask": 0x7FF, "extended": False}])
        try:
            with open_tester(bus, ids, timeout=1.0) as client:
                next_at = time.monotonic()
                while self.running:
                    t0 = time.monotonic()
                    try:
                        client.read_data_by_identifier(dids)
                        self.times.append(time.monotonic() - t0)
                    except Exception:   # a timeout or a broken transfer under load: counted, polling goes on
                        self.failures += 1
                    self.requests += 1
                    next_at += self.poll
                    time.sleep(max(0.0, next_at - time.monotonic()))
        finally:
            bus.shutdown()

    def stop(self):
        self.running = False
        self.join()
        ms = sorted(1e3 * t for t in self.times)
        return {"requests": self.requests, "failures": self.failures,
                "response_ms_p50": round(statistics.median(ms), 2) if ms else None,
                "response_ms_p99": round(ms[int(0.99 * (len(ms) - 1))], 2) if ms else None}


def measure(duration, tester_poll):
    hub = Child("hub", ["hub", "--port", "0"])
    tcu = plant = None
    try:
        url = hub.wait_for(r"listening on (ws://127\.0\.0\.1:\d+/)", 60).group(1)
        bus = ["--interface", "remote", "--channel", url]
        tcu = Child("tcu", ["tcu", *bus, "--mode", "realtime", "--idle-exit", "1", "--rt-priority", "0"])
        tcu.wait_for("^tcu: ready", 120)
        request = Child("request", ["request", *bus, "--at-cycle", "31", "--listen", "0.1"])
        request.wait_for("", 30)
        request.stop(30)
        tester = Tester(url, tester_poll) if tester_poll else None
        plant = Child("plant", ["plant", *bus, "--mode", "realtime", "--duration", str(duration),
                                "--rt-priority", "0"])
        plant.wait_for("^plant: \\d+ cycles", duration + 120)
        polled = tester.stop() if tester else {}
        tcu.wait_for("^tcu: \\d+ cycles", 30)
    finally:
        for child in (plant, tcu, hub):
            if child is not None:
                child.stop()
    m = next(filter(None, map(TCU.match, tcu.lines)))
    return {"tester": bool(tester_poll), "poll_s": tester_poll, "cycles": int(m["cycles"]),
            "compute_ms": {k: float(m[f"c{k}"]) for k in ("50", "99", "max")},
            "rx_tx_ms": {k: float(m[f"l{k}"]) for k in ("50", "99", "max")}, **polled,
            "diag_line": tcu.last("tcu: diagnostics"), "load": os.getloadavg()[0]}


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--duration", type=float, default=30.0, help="plant seconds per run (default: %(default)s)")
    p.add_argument("--repeats", type=int, default=2, help="runs with and without a tester each (default: %(default)s)")
    p.add_argument("--poll", type=float, default=0.01, help="tester period, s (default: %(default)s)")
    args = p.parse_args()
    runs = []
    for _ in range(args.repeats):
        for poll in (0.0, args.poll):
            runs.append(measure(args.duration, poll))
            print(json.dumps(runs[-1]), flush=True)
    summary = {}
    for key in ("compute_ms", "rx_tx_ms"):
        for q in ("50", "99"):
            without = statistics.median(r[key][q] for r in runs if not r["tester"])
            with_ = statistics.median(r[key][q] for r in runs if r["tester"])
            summary[f"{key}_p{q}"] = {"without": without, "with": with_, "ratio": round(with_ / without, 3)}
    print(json.dumps({"duration_s": args.duration, "repeats": args.repeats, "poll_s": args.poll, **summary}))


if __name__ == "__main__":
    main()
