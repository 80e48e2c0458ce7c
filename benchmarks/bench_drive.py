"""Long lockstep runs: simulated seconds per wall second of a drive-length closed loop, over the plant alone.

    python benchmarks/bench_drive.py [--seconds 60] [--repeats 3]

Prints JSON. A drive is one long lockstep run: this benchmark runs ``simulate`` (plant and TCU over
the in-process bus, edge-time sensors, a BLF log) for ``--seconds`` simulated seconds without truth
frames and with truth frames logged (the TCU on its Scheme A estimator, so it reads no truth), and
the latter again with python-can's own BLF writer in place of shiftbench's block writer (what the
writer saves, in the same run); and the plant model alone over the same simulated time (30 times per
measurement, as ``bench_closed_loop``), interleaved with them, every other round in reverse order.
Each figure is the median over ``--repeats`` rounds. ``wltc_wall_seconds_*`` is the 1,800 s of a WLTC at that speed. Targets
(docs/benchmarks.md): without truth >= 1/15 of the plant alone, with truth logged >= 1/30.
"""
import argparse
import json
import os
import statistics
import tempfile
from pathlib import Path

import can

from bench_closed_loop import closed_loop, plant_alone
from shiftbench.tools.running import canbus

#: case -> (Scenario fields, the BLF writer class)
CASES = {
    "without_truth": ({"truth": False, "estimator": "scheme-a"}, canbus.BlockBLFWriter),
    "with_truth_logged": ({"estimator": "scheme-a"}, canbus.BlockBLFWriter),
    "with_truth_logged_python_can_blf_writer": ({"estimator": "scheme-a"}, can.BLFWriter),
}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    speeds = {case: [] for case in CASES}
    alone, frames = [], {}
    block = canbus.BlockBLFWriter
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "drive.blf"
        closed_loop(1.0, log)   # numba cache and imports outside the timing
        try:
            for round_ in range(args.repeats):
                # every other round in reverse: a case run right after another measured slower in fixed order
                for case, (fields, writer) in list(CASES.items())[::-1 if round_ % 2 else 1]:
                    canbus.BlockBLFWriter = writer   # what FlushingLogger opens for a .blf
                    speed, result = closed_loop(args.seconds, log, **fields)
                    speeds[case].append(speed)
                    frames[case] = (result.plant_summary.frames_sent + result.tcu_summary.frames_sent) / args.seconds
                alone.append(plant_alone(args.seconds))
        finally:
            canbus.BlockBLFWriter = block
    median = {case: statistics.median(values) for case, values in speeds.items()}
    plant = statistics.median(alone)
    print(json.dumps({
        "benchmark": "drive_lockstep",
        "simulated_seconds": args.seconds,
        "repeats": args.repeats,
        "load_average_1min": os.getloadavg()[0],
        **{f"{case}_realtime_factor": value for case, value in median.items()},
        "plant_alone_realtime_factor": plant,
        **{f"{case}_over_plant_alone": value / plant for case, value in median.items()},
        **{f"wltc_wall_seconds_{case}": 1800.0 / value for case, value in median.items()},
        "block_writer_speedup_with_truth": median["with_truth_logged"] / median["with_truth_logged_python_can_blf_writer"],
        "frames_per_simulated_second": frames,
        "targets_over_plant_alone": {"with_truth_logged": 1 / 30, "without_truth": 1 / 15},
    }, indent=2))


if __name__ == "__main__":
    main()
