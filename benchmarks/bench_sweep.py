"""Sweep speed: runs per second of the same runs in this process, on a 1-worker and a 2-worker LocalCluster.

    python benchmarks/bench_sweep.py [--samples 40] [--repeats 3] [--spec examples/fill-time.toml]

The runs are those of the example SPEC (the fill-time comparison, three
strategies) with fewer samples, each a 1-2 shift run to lock + 0.4 s; every
path is :func:`shiftbench.tools.running.sweep.run_sweep` writing its Parquet results.
Each round runs the executors one right after the other, so that the ratios
of one round meet the same load: this process without Dask (``--workers 0``,
no Dask thread alive in it), then a new LocalCluster of 1 and of 2 workers per
run, as ``shiftbench sweep`` starts one; rates exclude the start-up (the
cluster and the workers' warm-up, reported apart), rates and ratios are
medians over the rounds (ratios taken within each round).  Also reported: the memory of every worker, the
wall time one Dask task adds (the same runs at one run per task against the
default batches) and the sweep size below which Dask's start-up costs more
than the second worker gains.  Target (docs/benchmarks.md "Speed and known limits"): 2
workers >= 1.6x the serial rate (efficiency 0.8).
"""
import argparse
import dataclasses
import json
import os
import statistics
import tempfile
from pathlib import Path

from shiftbench.tools.running.sweep import load_spec, read_results, run_sweep

ROOT = Path(__file__).resolve().parents[1]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--spec", default=str(ROOT / "examples" / "fill-time.toml"))
    ap.add_argument("--samples", type=int, default=40, help="points per strategy (default %(default)s)")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    spec = dataclasses.replace(load_spec(args.spec), samples=args.samples)
    load = os.getloadavg()
    cases = {"serial": {"workers": 0}, "local_cluster_1_worker": {"workers": 1},
             "local_cluster_2_workers": {"workers": 2},
             "local_cluster_2_workers_one_run_per_task": {"workers": 2, "batch": 1}}
    rates, starts = {case: [] for case in cases}, {case: [] for case in cases}
    sessions, per_run = {}, {case: [] for case in cases}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.repeats):
            for case, executor in cases.items():
                out = Path(tmp) / f"{case}-{r}"
                sessions[case] = run_sweep(spec, out, **executor)["session"]
                rates[case].append(sessions[case]["runs_per_s"])
                starts[case].append(sessions[case]["dask_start_s"])
                per_run[case] += read_results(out)["wall_s"]
    memory = {case: {w: round(mb, 1) for w, mb in sessions[case]["memory_mb"].items()} for case in cases}
    rate = {case: statistics.median(v) for case, v in rates.items()}

    def ratio(a, b):
        return statistics.median(x / y for x, y in zip(rates[a], rates[b]))

    runs = sessions["serial"]["runs"]
    batched = sessions["local_cluster_2_workers"]["batch"]
    tasks = {"batched": -(-runs // batched), "single": runs}
    # with both workers busy, the wall time per run each extra task adds
    task_ms = 2e3 * (runs / rate["local_cluster_2_workers_one_run_per_task"] - runs / rate["local_cluster_2_workers"]) \
        / (tasks["single"] - tasks["batched"])
    gain_per_run = 1 / rate["serial"] - 1 / rate["local_cluster_2_workers"]
    print(json.dumps({
        "benchmark": "sweep",
        "spec": args.spec, "runs": runs, "repeats": args.repeats, "batch": batched,
        "load_average_before": load, "load_average_after": os.getloadavg(),
        "runs_per_s": rate, "runs_per_s_each_round": rates,
        "shifts_per_min": {case: 60 * v for case, v in rate.items()},
        "median_run_wall_ms": {case: 1e3 * statistics.median(v) for case, v in per_run.items()},
        "start_up_s": {case: statistics.median(v) for case, v in starts.items()},
        "memory_mb_per_worker": memory,
        "one_worker_over_serial": ratio("local_cluster_1_worker", "serial"),
        "two_workers_over_serial": ratio("local_cluster_2_workers", "serial"),
        "two_workers_over_one_worker": ratio("local_cluster_2_workers", "local_cluster_1_worker"),
        "efficiency_two_workers": ratio("local_cluster_2_workers", "serial") / 2,
        "wall_ms_per_extra_task_two_workers": task_ms,
        "sweep_runs_where_dask_start_up_pays":
            (statistics.median(starts["local_cluster_2_workers"]) - statistics.median(starts["serial"])) / gain_per_run
            if gain_per_run > 0 else None,
        "target": {"two_workers_over_serial": 1.6},
    }, indent=2))


if __name__ == "__main__":
    main()
