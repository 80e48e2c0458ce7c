"""shiftbench plant-run: the plant model alone through an open-loop 1-2 upshift.

Writes the truth time series (4 ms samples) to CSV and prints the key facts:
gear ratio before and after, vehicle acceleration extremes, shift time,
mode switches and the energy-balance residual.
"""
from __future__ import annotations

import json
import sys

import numpy as np

from ...dbc.params import ParameterError
from ...plant import PlantParams, energy_residual, initial_state, step
from ...plant.model import TRUTH_DTYPE, TRUTH_FIELDS
from ...plant.openloop import OpenLoopSchedule
from ..errors import UserError


def add_subparser(sub):
    p = sub.add_parser("plant-run", help="open-loop 1-2 upshift of the plant model alone, truth to CSV",
                       description=__doc__.split("\n\n")[1])
    p.add_argument("--out", default="plant-run.csv", help="CSV file for the truth series (default: %(default)s)")
    p.add_argument("--params", metavar="TOML", help="plant parameters, table [plant] (default: Table 4.1)")
    p.add_argument("--speed", type=float, default=8.0, help="initial vehicle speed, m/s (default: %(default)s)")
    p.add_argument("--duration", type=float, default=2.5, help="simulated time, s (default: %(default)s)")
    p.add_argument("--loop-time", type=float, default=0.016, help="command interval, s (default: %(default)s)")
    p.add_argument("--samples", type=int, default=4, help="truth samples per interval (default: %(default)s)")
    p.add_argument("--json", action="store_true", help="print the facts as JSON")
    p.set_defaults(func=run)


def simulate_open_loop(params, schedule, speed, duration, loop_time, samples):
    """Truth rows of the open-loop shift (structured array, TRUTH_FIELDS)."""
    state = initial_state(params, V=speed, P_c1=schedule.P_hold)
    n = int(round(duration / loop_time))
    rows = np.empty(n * samples, dtype=TRUTH_DTYPE)
    for k in range(n):
        P_d1, P_d2 = schedule.commands(k * loop_time)
        rows[k * samples:(k + 1) * samples] = step(state, P_d1, P_d2, loop_time, samples)
    return rows


def shift_facts(truth, params, t_shift):
    """The numbers plant-run prints, from a truth record."""
    before = truth[truth["t"] <= t_shift]
    lock_2 = np.flatnonzero(truth["lock_2"] > 0.5)
    facts = {
        "gear_ratio_before": float(np.mean(before["w_2"] / before["w_1"])),
        "gear_ratio_after": float(truth["w_2"][-1] / truth["w_1"][-1]),
        "R_1": params.R_1,
        "R_2": params.R_2,
        "a_min": float(truth["a_v"].min()),
        "a_max": float(truth["a_v"].max()),
        "shift_time_s": float(truth["t"][lock_2[0]] - t_shift) if lock_2.size else None,
        "mode_switches": int(truth["mode_switches"][-1]),
    }
    residual, fraction = energy_residual(truth)
    facts["engine_work_j"] = float(truth["W_engine"][-1] - truth["W_engine"][0])
    facts["energy_residual_j"] = float(residual)
    facts["energy_residual_pct"] = float(100 * fraction)
    return facts


def run(args):
    try:
        params = PlantParams.from_toml(args.params) if args.params else PlantParams()
        schedule = OpenLoopSchedule()
        if args.duration <= schedule.t_shift or args.loop_time <= 0 or args.samples < 1:
            raise ParameterError("need --duration > 0.5 s (the shift starts at 0.5 s), --loop-time > 0, --samples >= 1")
        truth = simulate_open_loop(params, schedule, args.speed, args.duration, args.loop_time, args.samples)
    except ParameterError as exc:
        raise UserError(str(exc)) from None
    try:
        np.savetxt(args.out, truth.view((np.float64, len(TRUTH_FIELDS))), delimiter=",",
                   header=",".join(TRUTH_FIELDS), comments="", fmt="%.10g")
    except OSError as exc:
        raise UserError(f"cannot write {args.out}: {exc.strerror}") from None
    facts = shift_facts(truth, params, schedule.t_shift)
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
