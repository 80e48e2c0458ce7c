"""Drive-sweep speed: a 24-drive sweep (4 cycles x 6 calibrations) on a 1-worker and a 2-worker LocalCluster.

    python benchmarks/bench_drive_sweep.py [--end 40] [--repeats 1]

Each drive is a window of its cycle from 0 to ``--end`` s (a launch from standstill and the first shifts:
the windows keep the benchmark within minutes), on the six-speed with the shipped schedule and calibration but
for the six calibrations: shift lines x 0.9 / 1.0 / 1.15 (``drive.line_scale``) crossed with the TCU's torque
intervention off and at 0.3 (``tcu.torque_cut``).  Both paths are
:func:`shiftbench.tools.running.sweep.run_sweep` writing its Parquet results, one right after the other in each
round so that their ratio meets the same load; rates exclude the start-up (the cluster and the workers' warm-up,
reported apart); the ratio is the median over the rounds of each round's.  Target (issue 23): 2 workers >= 1.6x
a single worker.  The machine's load average before and after is printed beside the figures.
"""
import argparse
import json
import os
import statistics
import tempfile
from pathlib import Path

from shiftbench.tools.running.sweep import load_spec, read_results, run_sweep

CYCLES = ("wltc3b", "udds", "us06", "hwfet")
SPEC = """
[drive]
start = 0
end = {end}
[sweep]
name = "drive-bench"
sampling = "grid"
[sweep.axes]
"drive.cycle" = {cycles}
"drive.line_scale" = [0.9, 1.0, 1.15]
"tcu.torque_cut" = [0.0, 0.3]
"""


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--end", type=float, default=40.0, help="each drive's window 0 .. END s (default %(default)s)")
    ap.add_argument("--repeats", type=int, default=1)
    args = ap.parse_args()
    load = os.getloadavg()
    cases = {"local_cluster_1_worker": 1, "local_cluster_2_workers": 2}
    rates = {case: [] for case in cases}
    sessions, drives = {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "drive-bench.toml"
        path.write_text(SPEC.format(end=args.end, cycles=json.dumps(list(CYCLES))))
        spec = load_spec(path)
        for r in range(args.repeats):
            for case, workers in cases.items():
                out = Path(tmp) / f"{case}-{r}"
                session = run_sweep(spec, out, workers=workers)["session"]
                sessions.setdefault(case, []).append(session)
                rates[case].append(session["runs_per_s"])
                table = read_results(out)
                assert table["status"].count("complete") == len(table["run"]), table["reason"]
                drives[case] = table
    one, two = drives["local_cluster_1_worker"], drives["local_cluster_2_workers"]
    same = all(x == y or x != x and y != y for c in one if c != "wall_s" for x, y in zip(one[c], two[c]))  # NaN
    ratios = [b / a for a, b in zip(rates["local_cluster_1_worker"], rates["local_cluster_2_workers"])]
    print(json.dumps({
        "benchmark": "drive_sweep",
        "drives": len(one["run"]), "cycles": list(CYCLES), "window_s": [0.0, args.end], "calibrations": 6,
        "simulated_s": args.end * len(one["run"]), "repeats": args.repeats,
        "load_average_before": load, "load_average_after": os.getloadavg(),
        "drives_per_min": {case: 60 * statistics.median(v) for case, v in rates.items()},
        "wall_s": {case: [round(s["wall_s"], 2) for s in v] for case, v in sessions.items()},
        "start_up_s": {case: [round(s["dask_start_s"], 2) for s in v] for case, v in sessions.items()},
        "batch": sessions["local_cluster_2_workers"][0]["batch"],
        "median_drive_wall_s": {case: statistics.median(t["wall_s"]) for case, t in drives.items()},
        "two_workers_over_one_worker": statistics.median(ratios), "each_round": ratios,
        "same_rows_on_both": same,
        "target": {"two_workers_over_one_worker": 1.6},
    }, indent=2))


if __name__ == "__main__":
    main()
