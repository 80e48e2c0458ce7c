"""shiftbench estimate: Examples 5.1-5.3 -- base-line, direct difference and Scheme A/B against truth."""
from __future__ import annotations

import json

import numpy as np

from ...dbc.params import ParameterError
from ..errors import UserError
from ..estimation import EXAMPLES, evaluate_example, example_data

NOTE = ("example data produced bus-free (plant model stepped in-process, speed measured as in the "
        "example; not a CAN run): errors against the plant's true output acceleration averaged over each cycle")


def add_subparser(sub):
    p = sub.add_parser("estimate", help="run an acceleration-estimation example (5.1, 5.2, 5.3)",
                       description="Run Example 5.1, 5.2 or 5.3 and print the max and RMS error of the base-line, "
                                   "the direct difference and the scheme against the true acceleration. " + NOTE + ".")
    p.add_argument("--example", required=True, choices=EXAMPLES)
    p.add_argument("--scheme", default="A", type=str.upper, choices=("A", "B"))
    p.add_argument("--seed", type=int, default=0, help="noise seed (Example 5.1)")
    p.add_argument("--log", metavar="CSV", help="write the example's samples and estimates (CSV)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=run)


def run(args):
    try:
        data = example_data(args.example, args.seed)
        result = evaluate_example(args.example, args.scheme, args.seed, data=data, with_estimates=True)
    except ParameterError as exc:
        raise UserError(str(exc)) from None
    estimates = result.pop("estimates")
    if args.log:
        cols = {"t": data.t, "speed": data.speed, "A_true": data.A_true, "A_o": data.A_o, **estimates}
        try:
            np.savetxt(args.log, np.column_stack(list(cols.values())), delimiter=",", header=",".join(cols),
                       comments="", fmt="%.6g")
        except OSError as exc:
            raise UserError(f"{args.log}: {exc.strerror}") from None
    result["note"] = NOTE
    if args.json:
        print(json.dumps(result))
        return 0
    print(f"estimate: Example {args.example}, Scheme {args.scheme} ({NOTE})")
    for role in ("baseline", "direct", "scheme"):
        r = result[role]
        extra = f", noise RMS {r['noise_rms']:.3f}" if "noise_rms" in r else ""
        print(f"  {role:8s} {r['preset']:16s} max {r['max']:9.3f}  RMS {r['rms']:9.3f} rad/s^2{extra}")
    if args.log:
        print(f"estimate: wrote {args.log}")
    return 0
