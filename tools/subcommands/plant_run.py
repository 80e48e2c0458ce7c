"""shiftbench plant-run: the plant model alone through an open-loop 1-2 upshift.

Writes the truth time series (4 ms samples) to CSV and prints the key facts:
gear ratio before and after, vehicle acceleration extremes, shift time,
mode switches and the energy-balance residual.
"""
from __future__ import annotations

import json
import sys


def add_arguments(p):
    p.add_argument("--out", default="plant-run.csv", help="CSV file for the truth series (default: %(default)s)")
    p.add_argument("--params", metavar="TOML", help="plant parameters, table [plant] (default: Table 4.1)")
    p.add_argument("--speed", type=float, default=8.0, help="initial vehicle speed, m/s (default: %(default)s)")
    p.add_argument("--duration", type=float, default=2.5, help="simulated time, s (default: %(default)s)")
    p.add_argument("--loop-time", type=float, help="command interval, s (default: the DBC's cycle time, 0.016)")
    p.add_argument("--samples", type=int, default=4, help="truth samples per interval (default: %(default)s)")
    p.add_argument("--json", action="store_true", help="print the facts as JSON")


def run(args):
    import numpy as np

    from ...dbc.spec import contract
    from ...errors import UsageError
    from ...plant import PlantParams
    from ...plant.openloop import OpenLoopSchedule, open_loop_facts, simulate_open_loop
    from ...plant.truth import TRUTH_FIELDS
    params = PlantParams.from_toml(args.params) if args.params else PlantParams()
    schedule = OpenLoopSchedule()
    loop_time = args.loop_time or contract().loop_time
    if args.duration <= schedule.t_shift or loop_time <= 0 or args.samples < 1:
        raise UsageError("need --duration > 0.5 s (the shift starts at 0.5 s), --loop-time > 0, --samples >= 1")
    truth = simulate_open_loop(params, schedule, args.speed, args.duration, loop_time, args.samples)
    try:
        np.savetxt(args.out, truth.view((np.float64, len(TRUTH_FIELDS))), delimiter=",",
                   header=",".join(TRUTH_FIELDS), comments="", fmt="%.10g")
    except OSError as exc:
        raise UsageError(f"cannot write {args.out}: {exc.strerror}") from None
    facts = open_loop_facts(truth, params, schedule.t_shift)
    if args.json:
        json.dump(facts, sys.stdout, indent=2)
        print()
        return 0
    shift = f"{facts['shift_time_s']:.3f} s" if facts["shift_time_s"] is not None else "not completed"
    print(f"open-loop 1-2 upshift, {args.duration:g} s simulated, truth -> {args.out} ({len(truth)} rows)")
    print(f"  gear ratio w2/w1   before {facts['gear_ratio_before']:.6f} (R_1 = {params.R_1})"
          f"   after {facts['gear_ratio_after']:.6f} (R_2 = {params.R_2})")
    print(f"  vehicle accel      min {facts['a_min']:.3f}  max {facts['a_max']:.3f} m/s^2")
    print(f"  shift time         {shift} (shift start to on-coming lock-up), {facts['mode_switches']} mode switches")
    print(f"  energy balance     residual {facts['energy_residual_j']:.3g} J = {facts['energy_residual_pct']:.2g} %"
          f" of {facts['engine_work_j']:.0f} J engine work")
    return 0
