"""Sweep speed: runs per second of the same runs in this process, on a 1-worker and a 2-worker LocalCluster.

    python benchmarks/bench_sweep.py [--samples 40] [--repeats 3] [--spec examples/fill-time.toml]

The runs are those of the example SPEC (the fill-time comparison, three
strategies) with fewer samples, each a 1-2 shift run to lock + 0.4 s; every
path is :func:`shiftbench.tools.sweep.run_sweep` writing its Parquet results.
The two clusters are started once (their start-up, the workers' warm-up
included, is reported apart) and the runs repeated in interleaved rounds, so
that every executor meets the same load; each rate is the median over the
rounds and excludes start-up.  Also reported: the memory of every worker, the
wall time one Dask task adds (the same runs at one run per task against the
default batches) and the sweep size below which Dask's start-up costs more
than the second worker gains.  Target (README "Speed and known limits"): 2
workers >= 1.6x the serial rate (efficiency 0.8).
"""
import argparse
import dataclasses
import json
import os
import statistics
import tempfile
from pathlib import Path

from shiftbench.tools.sweep import _Dask, _Serial, load_spec, read_results, run_sweep

ROOT = Path(__file__).resolve().parents[1]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--spec", default=str(ROOT / "examples" / "fill-time.toml"))
    ap.add_argument("--samples", type=int, default=40, help="points per strategy (default %(default)s)")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    spec = dataclasses.replace(load_spec(args.spec), samples=args.samples)
    load = os.getloadavg()
    serial_start = _Serial().start_s
    clusters = {n: _Dask(workers=n) for n in (1, 2)}
    cases = {"serial": {"workers": 0}, "local_cluster_1_worker": {"scheduler": clusters[1].address},
             "local_cluster_2_workers": {"scheduler": clusters[2].address},
             "local_cluster_2_workers_one_run_per_task": {"scheduler": clusters[2].address, "batch": 1}}
    rates = {case: [] for case in cases}
    sessions, per_run = {}, {case: [] for case in cases}
    try:
        with tempfile.TemporaryDirectory() as tmp:
            for r in range(args.repeats):
                for case, executor in cases.items():
                    out = Path(tmp) / f"{case}-{r}"
                    sessions[case] = run_sweep(spec, out, **executor)["session"]
                    rates[case].append(sessions[case]["runs_per_s"])
                    per_run[case] += read_results(out)["wall_s"]
        memory = {n: {w: round(mb, 1) for w, mb in c.memory_mb().items()} for n, c in clusters.items()}
    finally:
        for c in clusters.values():
            c.close()
    rate = {case: statistics.median(v) for case, v in rates.items()}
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
        "start_up_s": {"serial_warm_up": serial_start, **{f"local_cluster_{n}": c.start_s for n, c in clusters.items()}},
        "memory_mb_per_worker": memory,
        "one_worker_over_serial": rate["local_cluster_1_worker"] / rate["serial"],
        "two_workers_over_serial": rate["local_cluster_2_workers"] / rate["serial"],
        "two_workers_over_one_worker": rate["local_cluster_2_workers"] / rate["local_cluster_1_worker"],
        "efficiency_two_workers": rate["local_cluster_2_workers"] / rate["serial"] / 2,
        "wall_ms_per_extra_task_two_workers": task_ms,
        "sweep_runs_where_dask_start_up_pays":
            (clusters[2].start_s - serial_start) / gain_per_run if gain_per_run > 0 else None,
        "target": {"two_workers_over_serial": 1.6},
    }, indent=2))


if __name__ == "__main__":
    main()
