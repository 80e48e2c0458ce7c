"""Closed-loop speed: simulated seconds per wall second of ``simulate`` (lockstep over the virtual bus).

    python benchmarks/bench_closed_loop.py [--seconds 10]

Prints JSON: simulate with truth frames (ideal mode, TCU reads A_o from truth),
with truth frames only logged (Scheme A estimator) and without truth frames
(Scheme A), all writing a BLF log,
and the plant model alone over the same scenario in the same run; the ratios
to the plant alone say what the bus and the nodes cost.  Targets (ratios in one
run, README "Speed and known limits"): without truth frames >= 1/15 of the plant
alone, with truth logged >= 1/30.  The default sensors are edge-time; the run
without truth frames is repeated with each sensor kind, as a ratio to the
pulse-count run (what the edge times and the Hermite edge search cost).
"""
import argparse
import json
import tempfile
import time
from pathlib import Path

from shiftbench.dbc import contract
from shiftbench.dbc.enums import SENSOR_KINDS
from shiftbench.plant import PlantParams, initial_state, step
from shiftbench.plant.openloop import OpenLoopSchedule
from shiftbench.tools.scenario import load_setup
from shiftbench.tools.simulation import simulate


def plant_alone(seconds):
    loop_time = contract().loop_time
    schedule = OpenLoopSchedule()
    state = initial_state(PlantParams(), V=8.0, P_c1=schedule.P_hold)
    commands = [schedule.commands(k * loop_time) for k in range(int(round(seconds / loop_time)))]
    start = time.perf_counter()
    for P_d1, P_d2 in commands:
        step(state, P_d1, P_d2, loop_time, 4)
    return seconds / (time.perf_counter() - start)


def closed_loop(seconds, log, kind=None, **scenario):
    setup = load_setup(duration=seconds, sensor_kind=kind, **scenario)
    start = time.perf_counter()
    result = simulate(setup, log=log)
    wall = time.perf_counter() - start
    return seconds / wall, result


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "bench.blf"
        closed_loop(1.0, log)   # warm the numba cache and imports outside the timing
        with_truth, r1 = closed_loop(args.seconds, log)
        frames_truth = r1.plant_summary.frames_sent + r1.tcu_summary.frames_sent
        logged_truth, _ = closed_loop(args.seconds, log, estimator="scheme-a")
        without_truth, r2 = closed_loop(args.seconds, log, truth=False, estimator="scheme-a")
        frames_plain = r2.plant_summary.frames_sent + r2.tcu_summary.frames_sent
        kinds = {kind: closed_loop(args.seconds, log, kind, truth=False, estimator="scheme-a")[0]
                 for kind in SENSOR_KINDS}
    alone = plant_alone(args.seconds)
    print(json.dumps({
        "benchmark": "closed_loop_simulate",
        "simulated_seconds": args.seconds,
        "with_truth_realtime_factor": with_truth,
        "with_truth_logged_not_read_realtime_factor": logged_truth,
        "without_truth_realtime_factor": without_truth,
        "plant_alone_realtime_factor": alone,
        "with_truth_over_plant_alone": with_truth / alone,
        "with_truth_logged_over_plant_alone": logged_truth / alone,
        "without_truth_over_plant_alone": without_truth / alone,
        "frames_per_simulated_second": {"with_truth": frames_truth / args.seconds,
                                        "without_truth": frames_plain / args.seconds},
        "targets_over_plant_alone": {"with_truth_logged": 1 / 30, "without_truth": 1 / 15},
        "without_truth_realtime_factor_per_sensor_kind": kinds,
        "without_truth_per_sensor_kind_over_pulse_count": {k: v / kinds["pulse-count"] for k, v in kinds.items()},
    }, indent=2))


if __name__ == "__main__":
    main()
