"""Start-up: ``shiftbench --version`` (and ``--help``) beside ``cantools --version``, in one run.

    python benchmarks/bench_startup.py [--repeat 7]

Runs the commands in turn, A B A B ..., as fresh processes and prints JSON with
the median wall time of each and the ratio pair by pair.  Target: shiftbench's
start-up no slower than cantools' (ratio <= 1).  What keeps it there is that
the command line imports a subcommand only when it runs (tools/cli.py); a test
checks that ``--version`` loads neither python-can nor cantools, numpy,
matplotlib or numba.
"""
import argparse
import json
import shutil
import statistics
import subprocess
import sys
import time


def wall(cmd):
    start = time.perf_counter()
    subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=True)
    return time.perf_counter() - start


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=7)
    args = ap.parse_args()
    cantools = shutil.which("cantools") or sys.exit("cantools is not on PATH")
    ours = [sys.executable, "-m", "shiftbench.tools.cli"]
    pairs = {"--version": ([*ours, "--version"], [cantools, "--version"]),
             "--help": ([*ours, "--help"], [cantools, "--help"])}
    out = {"benchmark": "startup", "repeat": args.repeat}
    for name, (a, b) in pairs.items():
        wall(a), wall(b)   # warm the file cache
        times_a, times_b = [], []
        for _ in range(args.repeat):
            times_a.append(wall(a))
            times_b.append(wall(b))
        ratios = [x / y for x, y in zip(times_a, times_b)]
        out[name] = {"shiftbench_median_s": statistics.median(times_a), "cantools_median_s": statistics.median(times_b),
                     "ratio_median": statistics.median(ratios), "ratio_max": max(ratios)}
    out["target_ratio"] = 1.0
    out["meets_target"] = all(out[k]["ratio_median"] <= 1.0 for k in pairs)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
