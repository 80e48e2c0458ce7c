"""Log analysis speed: frames per second of ``read_log`` end to end on a >= 1 M-frame BLF log.

    python benchmarks/bench_decode.py [--seconds 400] [--log PATH]

Writes (or reuses, with --log) a BLF log of one long simulated drive with
truth frames (about 2,620 frames per simulated second), then times in the
same run: our reader (python-can BLF reader + per-ID vectorised decode, E2E
checks, truth join, health) and the naive loop (python-can reader + one
cantools ``decode_message`` per frame).  Prints JSON.  Target (a ratio in
one run): >= 3x the naive loop.
"""
import argparse
import json
import os
import tempfile
import time

import can

from shiftbench.dbc import contract
from shiftbench.tools.logs.reading import read_log
from shiftbench.tools.running.scenario import Scenario
from shiftbench.tools.running.simulation import simulate


def naive(path):
    db = contract().db
    n = 0
    start = time.perf_counter()
    with can.BLFReader(path) as reader:
        for msg in reader:
            try:
                db.decode_message(msg.arbitration_id, msg.data)
            except KeyError:   # unknown frame ID
                pass
            n += 1
    return n, time.perf_counter() - start


def ours(path):
    start = time.perf_counter()
    decoded = read_log(path, progress=False)
    return decoded, time.perf_counter() - start


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=400.0, help="simulated seconds of the log (default 400)")
    ap.add_argument("--log", help="BLF log to use (written first if it does not exist)")
    ap.add_argument("--repeat", type=int, default=3, help="best of N timings (default 3)")
    args = ap.parse_args()
    path = args.log or os.path.join(tempfile.gettempdir(), f"shiftbench-bench-{args.seconds:g}s.blf")
    if not os.path.exists(path):
        t0 = time.perf_counter()
        simulate(Scenario(duration=args.seconds), log=path)
        print(f"wrote {path} in {time.perf_counter() - t0:.1f} s", flush=True)
    best_ours = min((ours(path) for _ in range(args.repeat)), key=lambda r: r[1])
    best_naive = min((naive(path) for _ in range(args.repeat)), key=lambda r: r[1])
    decoded, t_ours = best_ours
    n, t_naive = best_naive
    assert n == decoded.frames
    out = {
        "log": path, "frames": n, "simulated_s": decoded.sim_duration_s,
        "ours_s": round(t_ours, 3), "ours_frames_per_s": round(n / t_ours),
        "naive_s": round(t_naive, 3), "naive_frames_per_s": round(n / t_naive),
        "speedup_vs_naive": round(t_naive / t_ours, 2),
        "target_speedup_vs_naive": 3.0,
    }
    out["meets_targets"] = out["speedup_vs_naive"] >= 3.0
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
