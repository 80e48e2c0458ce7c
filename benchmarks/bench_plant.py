"""Plant model speed: simulated seconds per wall second, beside the Radau reference.

    python benchmarks/bench_plant.py [--seconds 10] [--repeat 3]

Prints JSON.  Both run the open-loop 1-2 upshift of ``plant-run`` (16 ms command
interval, 4 ms truth samples), and then each shift type of the six-speed on its pair 2-3
(``openloop.SHIFT_TYPES``); the ratio kernel/reference is machine-independent
and the accuracy line says what the speed buys.  Target (docs/benchmarks.md "Speed and
known limits"): >= 500x the Radau reference (rtol 1e-9) in the same run, at
< 0.1 % max speed error against it.
"""
import argparse
import json
import time

import numpy as np

from shiftbench.dbc import contract
from shiftbench.plant import PlantParams, initial_state, step
from shiftbench.gearbox import load_gearbox
from shiftbench.plant.openloop import SHIFT_TYPES, OpenLoopSchedule, pair_shift
from shiftbench.plant.reference import reference_step

SPEEDS = ("w_e", "w_1", "w_2", "w_wf", "w_wr")


def run(stepper, seconds, state, T_e, commands, samples=4):
    """(wall s, truth) of ``seconds`` of open-loop commands from ``state``; only the stepping is timed."""
    loop_time = contract().loop_time
    n = int(round(seconds / loop_time))
    commands = [commands(k * loop_time) for k in range(n)]
    out = []
    start = time.perf_counter()
    for P_d1, P_d2 in commands:
        out.append(stepper(state, P_d1, P_d2, loop_time, samples, T_e=T_e))
    wall = time.perf_counter() - start
    return wall, np.concatenate(out)


def thesis_shift(params, schedule):
    """The 1-2 upshift of plant-run: (state, T_e, commands)."""
    return initial_state(params, V=8.0, P_c1=schedule.P_hold), None, schedule.commands


def measure(start, seconds, reference_seconds, repeat):
    """Kernel and Radau on the shift ``start()`` sets up: their realtime factors and the speed error."""
    run(step, 0.1, *start())  # compile / load the numba cache outside the timing
    kernel = min(run(step, seconds, *start())[0] for _ in range(repeat))
    ref_wall, ref = run(reference_step, reference_seconds, *start())
    _, fast = run(step, reference_seconds, *start())
    error = max(float(np.max(np.abs(fast[k] - ref[k]) / np.abs(ref[k]))) for k in SPEEDS)
    return {"kernel_realtime_factor": seconds / kernel, "reference_realtime_factor": reference_seconds / ref_wall,
            "kernel_over_reference": (seconds / kernel) / (reference_seconds / ref_wall),
            "max_speed_error_vs_reference": error}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="simulated seconds for the kernel")
    ap.add_argument("--reference-seconds", type=float, default=2.0, help="simulated seconds for Radau")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    params, schedule = PlantParams(), OpenLoopSchedule()
    result = {"benchmark": "plant_model",
              **measure(lambda: thesis_shift(params, schedule), args.seconds, args.reference_seconds, args.repeat),
              "target_kernel_over_reference": 500.0, "target_max_speed_error": 1e-3}
    six = load_gearbox("six-speed")
    result["six_speed"] = {kind: measure(lambda: pair_shift(params, six, 2, kind, 8.0), args.seconds,
                                         args.reference_seconds, args.repeat) for kind in SHIFT_TYPES}
    result["meets_targets"] = all(r["kernel_over_reference"] >= 500.0 and r["max_speed_error_vs_reference"] < 1e-3
                                  for r in [result, *result["six_speed"].values()])
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
