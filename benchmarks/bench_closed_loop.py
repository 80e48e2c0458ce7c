"""Closed-loop speed: simulated seconds per wall second of ``simulate`` (lockstep over the in-process bus).

    python benchmarks/bench_closed_loop.py [--seconds 10] [--repeats 5]

Prints JSON: simulate with truth frames (ideal mode, TCU reads A_o from truth),
with truth frames only logged (Scheme A estimator) and without truth frames
(Scheme A), all writing a BLF log; without truth frames and without a log (a
sweep's run), on the shared in-process bus and on python-can's virtual bus;
without truth frames (with a log) per sensor kind, as a ratio to the
pulse-count run (what the edge times and the Hermite edge search cost); and
the plant model alone over the same scenario, interleaved with them in the
same run.  The default sensors are edge-time.  Each figure is the median over
``--repeats`` rounds (each plant-alone measurement runs the scenario 30 times,
about as long as a closed-loop measurement).  The ratios to the plant alone say
what the bus and the nodes cost.  Targets (ratios in one run, docs/benchmarks.md "Speed and
known limits"): without truth frames >= 1/15 of the plant alone, with truth
logged >= 1/30.
"""
import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

from shiftbench.dbc import contract
from shiftbench.dbc.enums import SENSOR_KINDS
from shiftbench.plant import PlantParams, initial_state, step
from shiftbench.plant.openloop import OpenLoopSchedule
from shiftbench.tools.running.scenario import load_setup
from shiftbench.tools.running.simulation import simulate

_PLAIN = {"truth": False, "estimator": "scheme-a"}
#: case -> (Scenario fields, written to a BLF log, in-process bus, sensor kind: None for the default)
CASES = {
    "with_truth": ({}, True, "shared", None),
    "with_truth_logged_not_read": ({"estimator": "scheme-a"}, True, "shared", None),
    "without_truth": (_PLAIN, True, "shared", None),
    "without_truth_no_log": (_PLAIN, False, "shared", None),
    "without_truth_no_log_virtual_bus": (_PLAIN, False, "virtual", None),
    **{f"without_truth_{kind}": (_PLAIN, True, "shared", kind) for kind in SENSOR_KINDS},
}


def plant_alone(seconds, repeats=30):
    """Simulated s per wall s of the plant model over the scenario, from its initial state ``repeats`` times
    in one measurement (as long as a closed-loop one: a burst of 10 ms would dodge the load the others meet)."""
    loop_time = contract().loop_time
    schedule = OpenLoopSchedule()
    states = [initial_state(PlantParams(), V=8.0, P_c1=schedule.P_hold) for _ in range(repeats)]
    commands = [schedule.commands(k * loop_time) for k in range(int(round(seconds / loop_time)))]
    start = time.perf_counter()
    for state in states:
        for P_d1, P_d2 in commands:
            step(state, P_d1, P_d2, loop_time, 4)
    return repeats * seconds / (time.perf_counter() - start)


def closed_loop(seconds, log, interface="shared", kind=None, **scenario):
    setup = load_setup(duration=seconds, sensor_kind=kind, **scenario)
    start = time.perf_counter()
    result = simulate(setup, log=log, interface=interface)
    wall = time.perf_counter() - start
    return seconds / wall, result


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    speeds = {case: [] for case in CASES}
    alone = []
    frames = {}
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "bench.blf"
        closed_loop(1.0, log)   # warm the numba cache and imports outside the timing
        for _ in range(args.repeats):
            for case, (fields, logged, interface, kind) in CASES.items():
                speed, result = closed_loop(args.seconds, log if logged else None, interface, kind, **fields)
                speeds[case].append(speed)
                frames[case] = (result.plant_summary.frames_sent + result.tcu_summary.frames_sent) / args.seconds
            alone.append(plant_alone(args.seconds))
    median = {case: statistics.median(values) for case, values in speeds.items()}
    plant = statistics.median(alone)
    print(json.dumps({
        "benchmark": "closed_loop_simulate",
        "simulated_seconds": args.seconds,
        "repeats": args.repeats,
        **{f"{case}_realtime_factor": value for case, value in median.items()},
        "plant_alone_realtime_factor": plant,
        **{f"{case}_over_plant_alone": value / plant for case, value in median.items()},
        "frames_per_simulated_second": frames,
        "targets_over_plant_alone": {"with_truth_logged_not_read": 1 / 30, "without_truth": 1 / 15},
        "without_truth_per_sensor_kind_over_pulse_count":
            {kind: median[f"without_truth_{kind}"] / median["without_truth_pulse-count"] for kind in SENSOR_KINDS},
    }, indent=2))


if __name__ == "__main__":
    main()
