"""shiftbench mssc-design: boundary layers and gain ranges of the discrete multiple-surface sliding control (appendix B).

Given the loop time, bounds B1-B3 and C_i per surface, the coupling gains g_i
and the desired regulation bound delta_1, computes the boundary layers and
admissible gains, or says which condition fails and by how much.
"""
from __future__ import annotations

import json

from ...tcu.mssc import design
from ...errors import UsageError


def _triple(text):
    try:
        parts = [float(x) for x in text.split(",")]
    except ValueError:
        raise UsageError(f"--bounds {text!r}: expected B1,B2,B3 (three numbers)") from None
    if len(parts) != 3:
        raise UsageError(f"--bounds {text!r}: expected B1,B2,B3 (three numbers)")
    return tuple(parts)


def add_arguments(p):
    p.add_argument("--loop-time", type=float, help="control loop time, s (default: the DBC's cycle time, 0.016)")
    p.add_argument("--bounds", action="append", required=True, metavar="B1,B2,B3",
                   help="bounds of one surface (repeat per surface, first surface first)")
    p.add_argument("--C", action="append", type=float, required=True, dest="C",
                   help="relative control-gain uncertainty C_i < 1 (repeat per surface)")
    p.add_argument("--g", action="append", type=float, default=[], dest="g",
                   help="coupling gain |g_i| of surface i+1 into i (repeat m-1 times)")
    p.add_argument("--delta-1", type=float, required=True, help="desired bound of |S_1|")
    p.add_argument("--json", action="store_true", help="print the design as JSON")


def run(args):
    B = [_triple(b) for b in args.bounds]
    if len(args.C) != len(B) or len(args.g) != len(B) - 1:
        raise UsageError(f"{len(B)} surfaces need {len(B)} --C and {len(B) - 1} --g values "
                        f"(got {len(args.C)} and {len(args.g)})")
    if args.loop_time is None:
        from ...dbc import contract
        args.loop_time = contract().loop_time
    d = design(args.loop_time, B, args.C, args.g, args.delta_1)
    if args.json:
        print(json.dumps({"loop_time": d.dt, "delta": d.delta, "delta_min": d.delta_min,
                          "k_min": d.k_min, "k_max": d.k_max, "k": d.k}))
        return 0
    print(f"loop time {d.dt:g} s")
    for i, (dl, dm, lo, hi, k) in enumerate(zip(d.delta, d.delta_min, d.k_min, d.k_max, d.k), start=1):
        print(f"surface {i}: delta = {dl:.6g} (min {dm:.6g})  k in ({lo:.6g}, {hi:.6g}]  design k = {k:.6g}")
    return 0
