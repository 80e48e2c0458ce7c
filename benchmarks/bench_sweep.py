"""Sweep speed: runs per second of the same runs in this process, on a 1-worker and a 2-worker LocalCluster.

    python benchmarks/bench_sweep.py [--samples 40] [--spec examples/fill-time.toml]

The runs are those of the example SPEC (the fill-time comparison, three
strategies) with fewer samples, each a 1-2 shift run to lock + 0.4 s; every
path is :func:`shiftbench.tools.sweep.run_sweep` writing its Parquet results.
Rates exclude each executor's start-up (cluster, worker warm-up), which is
reported apart, with the memory of every worker, the cost of one Dask task
(from the same runs at one run per task) and the sweep size below which
Dask's start-up costs more than the second worker gains.  Target (README
"Speed and known limits"): 2 workers >= 1.6x the serial rate (efficiency 0.8).
"""
import argparse
import dataclasses
import json
import os
import tempfile
import time
from pathlib import Path

from shiftbench.tools.sweep import load_spec, run_sweep

ROOT = Path(__file__).resolve().parents[1]


def measure(spec, out, **executor):
    start = time.perf_counter()
    summary = run_sweep(spec, out, **executor)
    s = summary["session"]
    return {"runs": s["runs"], "failed": s["failed"], "batch": s["batch"], "wall_s": s["wall_s"],
            "runs_per_s": s["runs_per_s"], "shifts_per_min": s["shifts_per_min"],
            "start_s": s["dask_start_s"], "total_s": time.perf_counter() - start,
            "memory_mb": {k: round(v, 1) for k, v in s["memory_mb"].items()}}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--spec", default=str(ROOT / "examples" / "fill-time.toml"))
    ap.add_argument("--samples", type=int, default=40, help="points per strategy (default %(default)s)")
    args = ap.parse_args()
    spec = dataclasses.replace(load_spec(args.spec), samples=args.samples)
    load = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        serial = measure(spec, Path(tmp) / "serial", workers=0)
        one = measure(spec, Path(tmp) / "one", workers=1)
        two = measure(spec, Path(tmp) / "two", workers=2)
        per_task = measure(spec, Path(tmp) / "two-single", workers=2, batch=1)
    tasks = {"batched": -(-two["runs"] // two["batch"]), "single": per_task["runs"]}
    # wall time a task adds with both cores busy, x 2 cores: the CPU one task costs (scheduler, client, worker)
    task_cpu_ms = 2e3 * (per_task["wall_s"] - two["wall_s"]) / (tasks["single"] - tasks["batched"])
    gain_per_run = 1 / serial["runs_per_s"] - 1 / two["runs_per_s"]
    print(json.dumps({
        "benchmark": "sweep",
        "spec": args.spec, "runs": serial["runs"], "load_average_before": load, "load_average_after": os.getloadavg(),
        "serial": serial, "local_cluster_1_worker": one, "local_cluster_2_workers": two,
        "local_cluster_2_workers_one_run_per_task": per_task,
        "one_worker_over_serial": one["runs_per_s"] / serial["runs_per_s"],
        "two_workers_over_serial": two["runs_per_s"] / serial["runs_per_s"],
        "two_workers_over_one_worker": two["runs_per_s"] / one["runs_per_s"],
        "efficiency_two_workers": two["runs_per_s"] / serial["runs_per_s"] / 2,
        "dask_task_cpu_ms": task_cpu_ms,
        "sweep_runs_where_dask_start_up_pays": (two["start_s"] - serial["start_s"]) / gain_per_run if gain_per_run > 0 else None,
        "target": {"two_workers_over_serial": 1.6},
    }, indent=2))


if __name__ == "__main__":
    main()
