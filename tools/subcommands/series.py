"""shiftbench series: N consecutive 1-2 upshifts in one CAN session, the TCU learning from shift to shift.

Between shifts a test-cell reset (BenchReset) puts the plant back in quasi-steady
first gear at the scenario's speed, with that shift's true fill time and
friction ([plant] dt_c2_drift, mu_2_drift or the lists dt_c2_shifts, ...),
while the TCU keeps its adaptation memory (--adapt; --adaptation FILE: read at
start, written back at the end).  Runs in lockstep in one process over the
virtual bus (deterministic), or with --bench on a bench of processes (the hub,
--mode realtime).  Prints one row per shift -- the shift-quality metrics, the
fill time the TCU ran with, detected and learned, the plant's true one -- as a
table or --json, and draws dip ratio and fill times against the shift number
(--figure).
"""
from __future__ import annotations

import contextlib
import json
import math
import sys

from ..running.runargs import (add_adaptation_argument, adaptation_from_args, add_bench_arguments, add_setup_arguments,
                               prepare_run, setup_from_args)

FIELDS = ("sensors", "profile", "strategy", "quality", "estimator", "nn_weights", "fill_time_error", "duration", "t_shift",
          "speed", "loop_time", "truth", "torque_sensor", "shifts", "adapt", "gearbox", "shift", "engine", "pedal",
          "grade", "mass")


def add_arguments(p):
    add_setup_arguments(p, FIELDS)
    add_adaptation_argument(p)
    p.add_argument("--log", default="series.blf", help="CAN log file, any python-can format (default: %(default)s)")
    p.add_argument("--figure", default="series.png", metavar="PNG",
                   help="dip ratio and fill times against the shift number (default: %(default)s; '' for none)")
    p.add_argument("--json", action="store_true", help="print the rows as JSON")
    add_bench_arguments(p, "run hub, TCU and plant as processes (see shiftbench bench)")


#: (heading, row key, width, decimals; None: text)
COLUMNS = (("shift", "shift", 5, 0), ("dip", "torque_phase_dip_ratio", 6, 3), ("overshoot", "overshoot_ratio", 9, 3),
           ("shift s", "shift_time_s", 7, 3), ("fill used", "fill_time_used", 9, 4),
           ("detected", "fill_time_detected", 8, 4), ("pressure", "fill_time_pressure", 8, 3),
           ("learned", "fill_time_learned", 7, 4), ("true", "fill_time_true", 6, 4),
           ("friction", "friction_learned", 8, 3), ("outcome", "outcome", 11, None))


def _cell(value, width, decimals):
    if value is None:
        return f"{'-':>{width}}"
    return f"{value:<{width}}" if decimals is None else f"{value:>{width}.{decimals}f}"


def run(args):
    from ...dbc import contract
    setup = setup_from_args(args)
    sc = setup.scenario
    dt, _, cycles, _ = sc.timing(contract())
    if args.bench:
        # the bench's and its nodes' lines go to stderr with --json: stdout is the JSON document alone
        with contextlib.redirect_stdout(sys.stderr if args.json else sys.stdout):
            rows, code, saved = _on_bench(args, setup, dt * cycles * sc.shifts)
    else:
        rows, code, saved = _in_process(args, setup, dt, cycles * sc.shifts)
    figure = None
    if args.figure:
        from ..running.series import series_figure
        title = (f"{sc.strategy}, fill-time error {setup.fill_time_error:+.3g} s, "
                 f"adaptation {'on' if sc.adapt else 'off'}")
        figure = series_figure(rows, args.figure, title)
    complete = all(r["complete"] for r in rows)
    if args.json:
        json.dump({"scenario": sc.values(), "fill_time_error": setup.fill_time_error, "log": args.log,
                   "figure": figure, "rows": [_json(r) for r in rows], "adaptation": saved}, sys.stdout, indent=2)
        print()
        return code or (0 if complete else 1)
    print(f"series: {sc.shifts} x {sc.strategy} ({sc.quality}, estimator {sc.estimator}), fill-time error "
          f"{setup.fill_time_error:+.3g} s, adaptation {'on' if sc.adapt else 'off'} -> {args.log}"
          + (f", {figure}" if figure else ""))
    print(("  " + "  ".join(f"{head:<{w}}" if d is None else f"{head:>{w}}" for head, _, w, d in COLUMNS)).rstrip())
    for r in rows:
        line = "  " + "  ".join(_cell(r.get(key), w, d) for _, key, w, d in COLUMNS)
        print(line.rstrip() + (f"  ({r['reason']})" if not r["complete"] else ""))
    return code or (0 if complete else 1)


def _json(row):
    return {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in row.items()}


def _in_process(args, setup, dt, cycles):
    from tqdm import tqdm

    from ..running.series import run_series
    _, files = prepare_run(args, setup, args.log)
    adaptation = adaptation_from_args(args, setup, dt)
    with tqdm(total=cycles, unit="cycle", disable=None, leave=False, file=sys.stderr) as bar:
        result = run_series(setup, adaptation, log=args.log, progress=bar.update, files=files)
    if not args.json:
        print("  " + result.plant_summary.line())
        print("  " + result.tcu_summary.line())
    saved = result.adaptation.save()
    if saved and not args.json:
        print(f"  tcu: {saved}")
    return result.rows, None, saved


def _on_bench(args, setup, simulated):
    from ..logs.reading import read_log
    from ..running.series import rows_from_log
    from . import bench
    if args.timeout is None:
        args.timeout = 60.0 + 2.0 * simulated
    _, children = bench.run_bench(args, setup)
    code = bench.report_children(children)
    saved = next((line for c in children for line in c.lines if "adaptation written" in line), None)
    # the log, not the bench's recording: the resets and requests the bench sent itself are only in the log
    return rows_from_log(read_log(args.log)), code, saved
