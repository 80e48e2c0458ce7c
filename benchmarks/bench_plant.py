"""Plant model speed: simulated seconds per wall second, beside the Radau reference.

    python benchmarks/bench_plant.py [--seconds 10] [--repeat 3]

Prints JSON.  Both run the open-loop 1-2 upshift of ``plant-run`` (16 ms command
interval, 4 ms truth samples); the ratio kernel/reference is machine-independent
and the accuracy line says what the speed buys.  Target (README "Speed and
known limits"): >= 500x the Radau reference (rtol 1e-9) in the same run, at
< 0.1 % max speed error against it.
"""
import argparse
import json
import time

import numpy as np

from shiftbench.dbc import contract
from shiftbench.plant import PlantParams, initial_state, step
from shiftbench.plant.openloop import OpenLoopSchedule
from shiftbench.plant.reference import reference_step

SPEEDS = ("w_e", "w_1", "w_2", "w_wf", "w_wr")


def run(stepper, seconds, params, schedule, samples=4):
    loop_time = contract().loop_time
    state = initial_state(params, V=8.0, P_c1=schedule.P_hold)
    n = int(round(seconds / loop_time))
    commands = [schedule.commands(k * loop_time) for k in range(n)]
    out = []
    start = time.perf_counter()
    for P_d1, P_d2 in commands:
        out.append(stepper(state, P_d1, P_d2, loop_time, samples))
    wall = time.perf_counter() - start
    return wall, np.concatenate(out)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="simulated seconds for the kernel")
    ap.add_argument("--reference-seconds", type=float, default=2.0, help="simulated seconds for Radau")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    params, schedule = PlantParams(), OpenLoopSchedule()
    run(step, 0.1, params, schedule)  # compile / load the numba cache outside the timing
    kernel = min(run(step, args.seconds, params, schedule)[0] for _ in range(args.repeat))
    ref_wall, ref = run(reference_step, args.reference_seconds, params, schedule)
    _, fast = run(step, args.reference_seconds, params, schedule)
    error = max(float(np.max(np.abs(fast[k] - ref[k]) / np.abs(ref[k]))) for k in SPEEDS)
    result = {
        "benchmark": "plant_model",
        "kernel_realtime_factor": args.seconds / kernel,
        "reference_realtime_factor": args.reference_seconds / ref_wall,
        "kernel_over_reference": (args.seconds / kernel) / (args.reference_seconds / ref_wall),
        "max_speed_error_vs_reference": error,
        "target_kernel_over_reference": 500.0,
        "target_max_speed_error": 1e-3,
    }
    result["meets_targets"] = result["kernel_over_reference"] >= 500.0 and error < 1e-3
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
